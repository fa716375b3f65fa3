"""Nonlinear rig simulator: oracles from the linear model, analytic results, a hybrid ODE."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from core import handlebar as hb
from core.rider import RiderProfile
from core.rig_sim import (
    RigSimParams,
    RigSimState,
    rig_initial_state,
    rig_sim_params_from_config,
    rig_step,
    simulate,
)

PLANT = hb.HandlebarParams.from_identified(
    J_eq=0.0415, beta_eq_prime=13.956, beta_s=1.734, R=0.4, L=0.4e-3, k_t=0.1, k_e=0.1, N_1=10.0
)
FRICTIONLESS = dataclasses.replace(PLANT, beta_s=0.0)
DT = 0.01
HANDS_OFF = RiderProfile("hands_off")


def rig(plant=PLANT, noise=0.0, resolution=0.0, counts=2**40, vlim=24.0, ilim=20.0, **kw):
    return RigSimParams(
        plant=plant,
        encoder_counts_per_rev=counts,
        current_noise_std_a=noise,
        current_resolution_a=resolution,
        voltage_limit_v=vlim,
        current_limit_a=ilim,
        **kw,
    )


def states(out):
    return np.column_stack([out["true_omega_rad_s"], out["true_current_a"], out["true_angle_rad"]])


# --- Oracle 1: with β_s = 0 the simulator is the exact discrete linear model --------------


def test_frictionless_simulator_equals_exact_discrete_linear_model():
    rng = np.random.default_rng(7)
    volts = rng.uniform(-3.0, 3.0, 150)
    # Step rider torque from sample 50 on (start just before the boundary: robust to the
    # float accumulation of time).
    rider = RiderProfile("step", torque_nm=2.0, start_s=0.5 - 1e-9)
    out = simulate(rig(FRICTIONLESS), volts, rider, DT, seed=1)

    model = hb.discretize(FRICTIONLESS, DT)
    x = np.zeros(3)
    expected = []
    for k, u in enumerate(volts):
        x = hb.step(model, x, tau_h=2.0 if k >= 50 else 0.0, u=u, tau_sp=0.0)
        expected.append(x)
    expected = np.array(expected)
    np.testing.assert_allclose(states(out), expected, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(out["time_s"], DT * np.arange(1, 151), rtol=1e-12)
    np.testing.assert_allclose(out["voltage_v"], volts, rtol=1e-12)
    np.testing.assert_allclose(out["rider_torque_nm"], np.where(np.arange(150) >= 50, 2.0, 0.0))
    assert np.all(out["friction_torque_nm"] == 0.0)


def test_internal_step_that_does_not_divide_dt_is_still_exact_without_friction():
    p = rig(FRICTIONLESS, internal_dt_s=3e-4)  # 0.01 / 3e-4 is not an integer
    out = simulate(p, np.full(20, 2.0), HANDS_OFF, DT, seed=0)
    model = hb.discretize(FRICTIONLESS, DT)
    x = np.zeros(3)
    for _ in range(20):
        x = hb.step(model, x, 0.0, 2.0, 0.0)
    np.testing.assert_allclose(states(out)[-1], x, rtol=1e-9)


# --- Analytic steady state, sticking and break-away ---------------------------------------


@pytest.mark.parametrize("u", [3.0, -2.0, 1.0])
def test_steady_velocity_under_constant_voltage_is_analytic(u):
    out = simulate(rig(), np.full(100, u), HANDS_OFF, DT, seed=0)
    expected = math.copysign(
        (PLANT.torque_per_volt * abs(u) - PLANT.beta_s) / PLANT.beta_eq_prime, u
    )
    assert out["true_omega_rad_s"][-1] == pytest.approx(expected, rel=1e-9)
    assert out["friction_torque_nm"][-1] == pytest.approx(math.copysign(PLANT.beta_s, u))
    assert not out["stuck"][-1]


def test_rider_torque_above_friction_gives_the_analytic_speed_at_zero_volts():
    # The drive holds 0 V: the back-EMF still damps through R, hence β'_eq.
    rider = RiderProfile("step", torque_nm=5.0)
    out = simulate(rig(), np.zeros(100), rider, DT, seed=0)
    expected = (5.0 - PLANT.beta_s) / PLANT.beta_eq_prime
    assert out["true_omega_rad_s"][-1] == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize(
    "u, rider_nm, rider_start_s",
    # |2.5 u + τ| ≤ 1.734; in the last case the rider's 2.7 N m comes once the current is
    # established (applied together with the voltage, it would break away while i rises).
    [(0.6, 0.0, 0.0), (-0.69, 0.0, 0.0), (0.0, 1.7, 0.0), (0.4, 0.7, 0.0), (-0.4, 2.7, 0.1)],
)
def test_sticks_exactly_when_the_driving_torque_is_below_beta_s(u, rider_nm, rider_start_s):
    rider = RiderProfile("step", torque_nm=rider_nm, start_s=rider_start_s)
    out = simulate(rig(), np.full(100, u), rider, DT, seed=0)
    assert np.all(out["true_angle_rad"] == 0.0)
    assert np.all(out["true_omega_rad_s"] == 0.0)
    assert np.all(out["stuck"][5:])
    # Static friction balances motor + rider torque; the current is the RL steady state.
    assert out["true_current_a"][-1] == pytest.approx(u / PLANT.R, rel=1e-12, abs=1e-15)
    net = PLANT.N_1 * PLANT.k_t * u / PLANT.R + rider_nm
    assert out["friction_torque_nm"][-1] == pytest.approx(net, abs=1e-12)


@pytest.mark.parametrize("u, rider_nm", [(0.8, 0.0), (-0.75, 0.0), (0.4, 0.8), (0.0, 1.8)])
def test_breaks_away_when_the_driving_torque_exceeds_beta_s(u, rider_nm):
    rider = RiderProfile("step", torque_nm=rider_nm)
    out = simulate(rig(), np.full(50, u), rider, DT, seed=0)
    net = PLANT.torque_per_volt * u + rider_nm
    assert abs(net) > PLANT.beta_s
    assert np.sign(out["true_angle_rad"][-1]) == np.sign(net)
    assert not out["stuck"][-1]
    expected = (net - math.copysign(PLANT.beta_s, net)) / PLANT.beta_eq_prime
    assert out["true_omega_rad_s"][-1] == pytest.approx(expected, rel=1e-6)


def test_break_away_instant_and_motion_match_the_analytic_current_rise():
    """From rest, 0.8 V: stuck until N_1 k_t i(t*) = β_s, then eq. (11) with τ_sp = +β_s."""
    u = 0.8
    nkt = PLANT.N_1 * PLANT.k_t
    t_star = -(PLANT.L / PLANT.R) * math.log(1.0 - PLANT.beta_s * PLANT.R / (nkt * u))
    i_star = PLANT.beta_s / nkt
    A, B = PLANT.nominal_matrices
    U = np.array([0.0, u, PLANT.beta_s])
    sol = solve_ivp(
        lambda t, x: A @ x + B @ U,
        (t_star, DT),
        [0.0, i_star, 0.0],
        rtol=1e-12,
        atol=1e-14,
        method="Radau",
    )
    state, sample = rig_step(rig(), rig_initial_state(), u, HANDS_OFF, DT, np.random.default_rng())
    np.testing.assert_allclose(
        [state.omega_rad_s, state.current_a, state.theta_rad], sol.y[:, -1], rtol=1e-6
    )
    # Mean friction over the sample: static part (= N_1 k_t i) before t*, β_s after.
    i_mean_stuck = (
        u
        / PLANT.R
        * (1 - (PLANT.L / PLANT.R) / t_star * (1 - math.exp(-t_star * PLANT.R / PLANT.L)))
    )
    mean = (nkt * i_mean_stuck * t_star + PLANT.beta_s * (DT - t_star)) / DT
    assert sample.friction_torque_nm == pytest.approx(mean, rel=1e-6)


def test_coasting_bar_stops_where_the_ode_says_and_stays_stuck():
    """u = 0 from 1 rad/s: stops at the ω = 0 event of the ODE, then sticks (no reversal)."""
    A, B = PLANT.nominal_matrices
    U = np.array([0.0, 0.0, PLANT.beta_s])

    def stop(t, x):
        return x[0]

    stop.terminal, stop.direction = True, -1
    sol = solve_ivp(
        lambda t, x: A @ x + B @ U,
        (0, 1.0),
        [1.0, 0.0, 0.0],
        events=stop,
        rtol=1e-12,
        atol=1e-14,
        method="Radau",
    )
    t_stop = sol.t_events[0][0]
    theta_stop, i_stop = sol.y_events[0][0][2], sol.y_events[0][0][1]
    assert abs(PLANT.N_1 * PLANT.k_t * i_stop) < PLANT.beta_s  # so it must stick

    p = rig()
    s = RigSimState(time_s=0.0, theta_rad=0.0, omega_rad_s=1.0, current_a=0.0, stuck=False)
    rng = np.random.default_rng()
    omegas, thetas, times = [], [], []
    for _ in range(100):
        s, _ = rig_step(p, s, 0.0, HANDS_OFF, 1e-3, rng)
        omegas.append(s.omega_rad_s)
        thetas.append(s.theta_rad)
        times.append(s.time_s)
    omegas, thetas, times = map(np.array, (omegas, thetas, times))
    first_rest = np.argmax(omegas == 0.0)
    assert times[first_rest - 1] < t_stop <= times[first_rest]
    assert np.all(omegas[first_rest:] == 0.0)  # stays stuck: no chattering back
    assert np.all(omegas[:first_rest] > 0.0)  # never moved backwards
    np.testing.assert_allclose(thetas[first_rest:], theta_stop, rtol=1e-8)
    assert s.stuck


def test_coast_down_is_dissipative():
    """Energy sanity: friction does negative work, kinetic energy never grows."""
    p = rig()
    s = RigSimState(time_s=0.0, theta_rad=0.0, omega_rad_s=-2.0, current_a=0.0, stuck=False)
    rng = np.random.default_rng()
    energy, power = [], []
    for _ in range(60):
        s, sample = rig_step(p, s, 0.0, HANDS_OFF, 1e-3, rng)
        energy.append(0.5 * PLANT.J_eq * s.omega_rad_s**2 + 0.5 * PLANT.L * s.current_a**2)
        power.append(sample.friction_torque_nm * s.omega_rad_s)
    assert np.all(np.diff(energy) <= 1e-15)
    assert np.all(np.array(power) >= 0.0)
    assert energy[-1] == 0.0 or energy[-1] < 1e-12


# --- Oracle 2: an independent hybrid ODE integration of stick-slip ------------------------


def hybrid_reference(plant, volts, dt):
    """Stick-slip by solve_ivp with events: slip modes ±1 (event ω = 0), stuck (event on the
    break-away torque). Independent of the simulator's bisection and precomputed steps."""
    A, B = plant.nominal_matrices
    nkt, bs = plant.N_1 * plant.k_t, plant.beta_s
    x, t, out, forced = np.zeros(3), 0.0, [], None
    for u in volts:
        t_end = t + dt
        while t < t_end - 1e-14:
            if forced is not None:
                mode, forced = forced, None
            elif x[0] == 0.0:
                net = nkt * x[1]
                mode = 0 if abs(net) <= bs else int(np.sign(net))
            else:
                mode = int(np.sign(x[0]))
            if mode == 0:

                def f(_t, y, u=u):
                    return [0.0, (u - plant.R * y[1]) / plant.L, 0.0]

                def ev(_t, y):
                    return abs(nkt * y[1]) - bs

                ev.direction = 1
            else:
                U = np.array([0.0, u, bs * mode])

                def f(_t, y, U=U):
                    return A @ y + B @ U

                def ev(_t, y):
                    return y[0]

                ev.direction = -mode
            ev.terminal = True
            sol = solve_ivp(f, (t, t_end), x, events=ev, rtol=1e-11, atol=1e-13, method="DOP853")
            if sol.status == 1:
                t, x = sol.t_events[0][0], sol.y_events[0][0].copy()
                if mode == 0:
                    forced = int(np.sign(nkt * x[1]))
                else:
                    x[0] = 0.0
            else:
                t, x = t_end, sol.y[:, -1].copy()
        t = t_end
        out.append(x.copy())
    return np.array(out)


@pytest.mark.parametrize(
    "amplitude_v, frequency_hz, n",
    [(1.0, 1.0, 150), (3.0, 2.0, 100)],  # sticks at each reversal / reverses without sticking
)
def test_stick_slip_equals_an_independent_hybrid_ode_integration(amplitude_v, frequency_hz, n):
    t = DT * np.arange(n)
    volts = amplitude_v * np.sin(2 * np.pi * frequency_hz * t)
    out = simulate(rig(), volts, HANDS_OFF, DT, seed=0)
    ref = hybrid_reference(PLANT, volts, DT)
    np.testing.assert_allclose(states(out), ref, atol=2e-8)


def test_reversal_does_not_chatter():
    """A 1 V, 0.5 Hz sine (peak 2.5 N m vs β_s = 1.734 N m), sampled at 1 ms so no flip can
    hide: one sign change per reversal, and each reversal passes through one stuck interval
    bounded by the quasi-static instants 2.5 |sin(π t)| = β_s (mechanical lag ~3 ms)."""
    dt = 1e-3
    t = dt * np.arange(6000)
    out = simulate(rig(), np.sin(2 * np.pi * 0.5 * t), HANDS_OFF, dt, seed=0)
    w = out["true_omega_rad_s"]
    moving = w[w != 0.0]
    assert np.count_nonzero(np.diff(np.sign(moving))) == 5  # reversals at t = 1, ..., 5 s
    stuck = out["stuck"].astype(int)
    t_end = out["time_s"]
    breakaways = t_end[1:][np.diff(stuck) == -1]
    stops = t_end[1:][np.diff(stuck) == 1]
    phase = math.asin(PLANT.beta_s / PLANT.torque_per_volt) / math.pi  # 0.244
    # Break-away after the instant: the held voltage lags ≤ 1 ms, the current L/R = 1 ms
    # behind it, and a sample reports at its end (≤ 1 ms).
    lag = breakaways - (np.arange(6) + phase)
    assert np.all((lag > 0.0) & (lag <= 3 * dt))
    # Stop: a little after the torque falls below β_s (J/β'_eq = 3 ms).
    assert np.all((stops >= np.arange(6) + 1 - phase) & (stops <= np.arange(6) + 1 - phase + 0.01))


# --- Sensors ------------------------------------------------------------------------------


def test_encoder_quantization_step_is_two_pi_over_counts():
    p = rig(counts=40000)
    q = 2 * math.pi / 40000
    out = simulate(p, np.full(200, 0.8), HANDS_OFF, DT, seed=0)  # slow motion: many counts
    angle, true = out["angle_rad"], out["true_angle_rad"]
    np.testing.assert_allclose(angle / q, np.round(angle / q), atol=1e-9)
    assert np.all(np.abs(angle - true) <= q / 2 + 1e-15)  # rounding, not floor
    levels = np.unique(angle)
    assert np.min(np.diff(levels)) == pytest.approx(q, rel=1e-9)
    assert p.encoder_quantum_rad == pytest.approx(q)


def test_current_noise_std_matches_config_within_sampling_error():
    sigma, res, n = 0.015, 0.01, 8000
    out = simulate(rig(noise=sigma, resolution=res), np.full(n, 0.5), HANDS_OFF, DT, seed=3)
    err = out["current_a"] - out["true_current_a"]
    # Sheppard: quantization adds res²/12; std of a sample std is σ/sqrt(2n).
    expected = math.sqrt(sigma**2 + res**2 / 12)
    assert np.std(err) == pytest.approx(expected, abs=5 * expected / math.sqrt(2 * n))
    assert abs(np.mean(err)) < 5 * expected / math.sqrt(n)
    np.testing.assert_allclose(out["current_a"] / res, np.round(out["current_a"] / res), atol=1e-9)


def test_same_seed_same_run_other_seed_other_noise():
    p = rig(noise=0.015, resolution=0.01, counts=40000)
    volts = 3 * np.sin(np.linspace(0, 10, 200))
    a = simulate(p, volts, HANDS_OFF, DT, seed=42)
    b = simulate(p, volts, HANDS_OFF, DT, seed=42)
    c = simulate(p, volts, HANDS_OFF, DT, seed=43)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    assert not np.array_equal(a["current_a"], c["current_a"])
    np.testing.assert_array_equal(a["true_angle_rad"], c["true_angle_rad"])


# --- Drive limits -------------------------------------------------------------------------


def test_voltage_saturates_and_current_limit_holds_against_a_blocking_rider():
    rider = RiderProfile("blocked", stiffness_nm_per_rad=300.0, damping_nm_s_per_rad=3.0)
    p = rig(vlim=24.0, ilim=20.0)
    rng = np.random.default_rng()
    s = rig_initial_state()
    s, sample = rig_step(p, s, 100.0, rider, 1e-4, rng)
    assert sample.voltage_v == pytest.approx(24.0)  # saturated, limit not reached yet
    for _ in range(300):
        s, sample = rig_step(p, s, 100.0, rider, DT, rng)
        assert abs(s.current_a) <= 20.0 * (1 + 1e-12)
        assert abs(sample.voltage_v) <= 24.0
    # Held at the limit: 20 A through R plus the (vanishing) back-EMF, spring balances torque.
    assert s.current_a == pytest.approx(20.0, rel=1e-9)
    assert sample.voltage_v == pytest.approx(20.0 * PLANT.R, rel=1e-3)
    theta_eq = (PLANT.N_1 * PLANT.k_t * 20.0 - PLANT.beta_s) / 300.0
    assert s.theta_rad == pytest.approx(theta_eq, rel=1e-3)


def test_current_limit_holds_when_reversing_at_full_voltage():
    volts = np.where(np.arange(200) % 100 < 50, 24.0, -24.0)
    out = simulate(rig(), volts, HANDS_OFF, DT, seed=0)
    assert np.max(np.abs(out["true_current_a"])) <= 20.0 * (1 + 1e-12)
    assert np.max(np.abs(out["voltage_v"])) <= 24.0


# --- Configuration and bad input ----------------------------------------------------------


def test_params_from_the_shipped_config():
    from backend.rigfile import default_plant, load_handlebar_toml

    p = rig_sim_params_from_config(default_plant(), load_handlebar_toml())
    assert p.encoder_counts_per_rev == 40000
    assert p.current_noise_std_a == 0.015 and p.current_resolution_a == 0.01
    assert p.voltage_limit_v == 24.0 and p.current_limit_a == 20.0
    assert p.plant.beta_eq_prime == pytest.approx(13.956)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"counts": 0},
        {"counts": 1.5},
        {"noise": -0.1},
        {"resolution": float("nan")},
        {"vlim": 0.0},
        {"ilim": -1.0},
        {"internal_dt_s": 0.0},
    ],
)
def test_bad_params_raise(kwargs):
    with pytest.raises(ValueError):
        rig(**kwargs)


@pytest.mark.parametrize(
    "voltage, dt, rider",
    [
        (float("nan"), DT, HANDS_OFF),
        (1.0, 0.0, HANDS_OFF),
        (1.0, -DT, HANDS_OFF),
        (1.0, float("inf"), HANDS_OFF),
        (1.0, DT, "hands_off"),
        (1.0, DT, RiderProfile("blocked", stiffness_nm_per_rad=1e7)),
    ],
)
def test_bad_step_input_raises_and_consumes_no_noise(voltage, dt, rider):
    rng = np.random.default_rng(5)
    before = rng.bit_generator.state
    with pytest.raises(ValueError):
        rig_step(rig(noise=0.01), rig_initial_state(), voltage, rider, dt, rng)
    assert rng.bit_generator.state == before


def test_simulate_rejects_bad_arrays():
    with pytest.raises(ValueError):
        simulate(rig(), np.zeros((3, 2)), HANDS_OFF, DT, seed=0)
    with pytest.raises(ValueError):
        simulate(rig(), np.array([0.0, np.nan]), HANDS_OFF, DT, seed=0)


# --- Imperfections (issue 13, item 8) -----------------------------------------------------


def test_sub_sample_latency_equals_a_finer_run_of_the_ideal_rig():
    """Oracle: the 100 Hz rig with 2.5 ms latency reports θ(t_k − 2.5 ms), which a 400 Hz run
    of the ideal rig (same held voltage) has on its own grid."""
    from core.rig_sim import RigImperfections

    rng = np.random.default_rng(3)
    volts = rng.uniform(-3.0, 3.0, 60)
    late = rig(imperfections=RigImperfections(measurement_latency_s=0.0025))
    out = simulate(late, volts, HANDS_OFF, DT, seed=1)
    fine = simulate(rig(), np.repeat(volts, 4), HANDS_OFF, DT / 4, seed=1)
    # sample k of the 100 Hz run ends at (k+1) dt; 2.5 ms before is fine sample 4k + 2
    expected = fine["true_angle_rad"][2::4]
    np.testing.assert_allclose(out["angle_rad"], expected, atol=1e-9)
    np.testing.assert_allclose(out["true_angle_rad"], fine["true_angle_rad"][3::4], atol=1e-9)


def test_asymmetric_friction_gives_the_analytic_steady_velocities():
    from core.rig_sim import RigImperfections

    imp = RigImperfections(coulomb_pos_nm=1.9, coulomb_neg_nm=1.5, torque_offset_nm=0.3)
    for u in (3.0, -3.0):
        out = simulate(rig(imperfections=imp), np.full(300, u), HANDS_OFF, DT, seed=0)
        friction = 1.9 if u > 0 else -1.5
        expected = (PLANT.torque_per_volt * u - friction + 0.3) / PLANT.beta_eq_prime
        assert out["true_omega_rad_s"][-1] == pytest.approx(expected, rel=1e-9)


def test_current_sensor_gain_and_offset_and_float32_analog_angle():
    from core.rig_sim import RigImperfections

    imp = RigImperfections(
        current_gain=1.05, current_offset_a=0.2, angle_sensor="analog", angle_float32=True
    )
    out = simulate(rig(counts=40000, imperfections=imp), np.full(50, 2.0), HANDS_OFF, DT, seed=0)
    np.testing.assert_allclose(out["current_a"], 1.05 * out["true_current_a"] + 0.2, atol=1e-12)
    np.testing.assert_array_equal(out["angle_rad"], out["true_angle_rad"].astype(np.float32))


def test_voltage_clip_reports_the_applied_voltage():
    out = simulate(rig(vlim=12.0, ilim=100.0), np.full(20, 15.0), HANDS_OFF, DT, seed=0)
    np.testing.assert_allclose(out["voltage_v"], 12.0)
    np.testing.assert_allclose(out["voltage_command_v"], 15.0)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"measurement_latency_s": -0.001},
        {"measurement_latency_s": 0.2},
        {"coulomb_pos_nm": -1.0},
        {"current_gain": 0.0},
        {"angle_sensor": "resolver"},
        {"encoder_phase": 1.0},
    ],
)
def test_bad_imperfections_raise(kwargs):
    from core.rig_sim import RigImperfections

    with pytest.raises(ValueError):
        RigImperfections(**kwargs)
