"""Rider-torque observers (eq. 18-20) and the friction direction: oracles, not snapshots."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import signal
from scipy.integrate import quad_vec
from scipy.linalg import expm

from core import friction as fr
from core import handlebar as hb
from core import observer as ob

PAPER = hb.HandlebarParams.from_identified(
    J_eq=0.0415, beta_eq_prime=13.956, beta_s=1.734, R=0.4, L=0.4e-3, k_t=0.1, k_e=0.1, N_1=10.0
)
LINEAR = dataclasses.replace(PAPER, beta_s=0.0)  # no dry friction
DT = 0.01
ANGLE_STD, CURRENT_STD = ob.measurement_noise_std(40000, 0.015, 0.01)


def linear_run(p, tau_h, u, dt=DT, x0=(0.0, 0.0, 0.0), tau_sp=None):
    """Exact discrete linear plant (eq. 12): inputs held over each sample; samples at t_k.

    ``u[k]`` and ``tau_h[k]`` act over ``[t_k, t_k+1)`` (RUN.csv convention). Returns the
    measured angle, current and the true velocity at each sample.
    """
    model = hb.discretize(p, dt)
    n = len(u)
    tau_sp = np.zeros(n) if tau_sp is None else tau_sp
    x = np.array(x0, dtype=float)
    theta, current, omega = np.empty(n), np.empty(n), np.empty(n)
    for k in range(n):
        omega[k], current[k], theta[k] = x[hb.X_OMEGA], x[hb.X_CURRENT], x[hb.X_THETA]
        x = hb.step(model, x, tau_h[k], u[k], tau_sp[k])
    return theta, current, omega


def torque_step_response(obs, k0=10, n=120, level=10.0, p=LINEAR, noise=None):
    """τ̂ after a ``level`` N m rider-torque step at sample k0 (hands-off, zero voltage)."""
    tau = np.where(np.arange(n) >= k0, level, 0.0)
    theta, current, _ = linear_run(p, tau, np.zeros(n), dt=obs.dt)
    if noise is not None:
        rng = np.random.default_rng(noise)
        q = 2 * np.pi / 40000
        theta = np.round(theta / q) * q
        current = np.round((current + rng.normal(0.0, 0.015, n)) / 0.01) * 0.01
    est = ob.observer_replay(obs, np.zeros(n), theta, current)
    t = (np.arange(n) - k0) * obs.dt
    return t[k0:], est["rider_torque_nm"][k0:]


# ----------------------------------------------------------------------------- the model


def test_augmented_model_is_eq_18_built_from_the_plant():
    """Independent oracle: eq. (11) written out by hand in the observer's state order."""
    p = PAPER
    A_o, B_o, C_o = ob.augmented_model(p)
    expected_A = np.array(
        [
            [0.0, 0.0, 1.0, 0.0],  # θ̇_h
            [0.0, -p.R / p.L, -p.N_1 * p.k_e / p.L, 0.0],  # L di/dt = u − R i − k_e N_1 θ̇_h
            [0.0, p.N_1 * p.k_t / p.J_eq, -p.beta_eq / p.J_eq, 1.0 / p.J_eq],  # eq. 11
            [0.0, 0.0, 0.0, 0.0],  # τ̇_h = 0
        ]
    )
    expected_B = np.array([[0.0, 0.0], [1.0 / p.L, 0.0], [0.0, -1.0 / p.J_eq], [0.0, 0.0]])
    np.testing.assert_allclose(A_o, expected_A, rtol=1e-15)
    np.testing.assert_allclose(B_o, expected_B, rtol=1e-15)
    np.testing.assert_array_equal(C_o, [[1, 0, 0, 0], [0, 1, 0, 0]])
    # (A_o, C_o) observable: the paper's rank condition
    obsv = np.vstack([C_o @ np.linalg.matrix_power(A_o, k) for k in range(4)])
    assert np.linalg.matrix_rank(obsv) == 4


def test_discretization_is_exact_zoh():
    obs = ob.design_luenberger(PAPER, DT)
    A_o, B_o, C_o = ob.augmented_model(PAPER)
    Ad, Bd, *_ = signal.cont2discrete((A_o, B_o, C_o, np.zeros((2, 2))), DT, method="zoh")
    np.testing.assert_allclose(obs.Ad, Ad, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(obs.Bd, Bd, rtol=1e-10, atol=1e-13)


def test_observer_model_predicts_the_plant_exactly():
    """With the true state and torque, the observer's time update equals the plant's step."""
    obs = ob.design_luenberger(PAPER, DT)
    x_n = np.array([0.7, -2.0, 0.1])  # [θ̇, i, θ]
    tau, u, tau_sp = 3.0, 4.0, PAPER.beta_s
    x_next = hb.step(hb.discretize(PAPER, DT), x_n, tau, u, tau_sp)
    x_o = np.array([x_n[2], x_n[1], x_n[0], tau])
    x_o_next = obs.Ad @ x_o + obs.Bd @ np.array([u, tau_sp])
    np.testing.assert_allclose(x_o_next, [x_next[2], x_next[1], x_next[0], tau], rtol=1e-12)


# ----------------------------------------------------------------------------- the poles


def test_spec_maps_to_the_textbook_second_order_pair():
    spec = ob.ObserverSpec()
    zeta = spec.damping_ratio
    # ζ from the design overshoot (80 % of 5 %): M = exp(−πζ/√(1−ζ²))
    assert math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)) == pytest.approx(0.04, rel=1e-12)
    poles = ob.spec_to_poles(spec, DT, LINEAR)
    s = np.log(poles[:2]) / DT
    assert -s[0].real / abs(s[0]) == pytest.approx(zeta, rel=1e-12)
    sigma = -s[0].real
    # the continuous pair's 2 % envelope at the design time: 0.17 of the spec's 0.2 s
    assert spec.design_settling_time_s(DT) == pytest.approx(0.034)
    sigma_c = spec.decay_rate(DT)
    assert math.exp(-sigma_c * 0.034) / math.sqrt(1 - zeta**2) == pytest.approx(0.02)
    assert spec.lag_s(DT) == pytest.approx(2 * zeta / (sigma_c / zeta))  # 2ζ/ω_n
    assert sigma >= 20.0  # field notes: ζω_n ≥ 20 s⁻¹ for 0.2 s
    np.testing.assert_array_equal(poles[2:], [0.0, 0.0])


def _simulated_lag_s(obs, frequency_hz: float) -> float:
    """The lag of τ̂ behind τ_h = cos ωt, measured as an experiment would: the exact linear
    plant (zero voltage, no friction) driven by the sine, sampled, fed to the observer; the
    phase of the estimate fitted after the transient. Independent of ob.torque_lag_s."""
    w = 2 * math.pi * frequency_hz
    model = hb.discretize(LINEAR, obs.dt / 50)  # the sine held over steps 50x finer
    n = round(6.0 / frequency_hz / obs.dt)
    x = np.zeros(3)
    theta, current = np.empty(n), np.empty(n)
    for k in range(n):
        for j in range(50):
            t_mid = (k + (j + 0.5) / 50) * obs.dt
            x = hb.step(model, x, math.cos(w * t_mid), 0.0, 0.0)
        theta[k], current[k] = x[hb.X_THETA], x[hb.X_CURRENT]
    est = ob.observer_replay(obs, np.zeros(n), theta, current)["rider_torque_nm"]
    t = (np.arange(n) + 1) * obs.dt
    keep = t > 3.0 / frequency_hz
    c = np.linalg.lstsq(np.c_[np.cos(w * t), np.sin(w * t)][keep], est[keep], rcond=None)[0]
    return math.atan2(c[1], c[0]) / w


@pytest.mark.parametrize("dt", [0.01, 0.005, 0.001])
def test_the_pair_gives_the_specs_lag_at_every_rate(dt):
    """Issue 13 item 6: the design is rate-invariant in what a rider feels, the lag of τ̂
    behind a slow torque: the continuous-time design's 2ζ/ω_n at 100 Hz, 200 Hz and 1 kHz
    (an experiment on the plant, against the design's own computation)."""
    spec = ob.ObserverSpec()
    obs = ob.design_luenberger(LINEAR, dt, spec)
    target = spec.lag_s(0.01)
    assert ob.torque_lag_s(LINEAR, obs.Ad, obs.gain, dt, 0.3) == pytest.approx(target, rel=2e-3)
    # a 0.3 Hz sine through the plant: its lag is the low-frequency one within 0.2 %
    assert _simulated_lag_s(obs, 0.3) == pytest.approx(target, rel=5e-3)


@pytest.mark.parametrize(
    "dt, spec",
    [
        (0.01, ob.ObserverSpec()),
        (0.005, ob.ObserverSpec()),
        (0.001, ob.ObserverSpec()),
        (0.01, ob.ObserverSpec(settling_time_s=0.5, overshoot=0.02)),
        (0.01, ob.ObserverSpec(settling_time_s=0.1, overshoot=0.1, settling_band=0.05)),
    ],
)
def test_error_poles_are_the_designed_ones_and_the_spec_is_met(dt, spec):
    obs = ob.design_luenberger(LINEAR, dt, spec)
    np.testing.assert_allclose(
        ob.error_poles(obs), np.sort_complex(ob.spec_to_poles(spec, dt, LINEAR)), atol=1e-9
    )
    np.testing.assert_allclose(ob.error_poles(obs), obs.poles, atol=1e-9)
    n = round(max(1.0, 6.0 * spec.settling_time_s) / dt)
    t, tau_hat = torque_step_response(obs, k0=5, n=n)
    settling, overshoot = ob.response_metrics(t, tau_hat, 10.0, band=spec.settling_band)
    assert settling <= spec.settling_time_s + 1e-9
    assert overshoot < spec.overshoot
    assert tau_hat[-1] == pytest.approx(10.0, abs=1e-6)


def test_spec_met_with_sensor_noise_in_the_5_percent_band():
    """Quantized encoder and noisy current: 2 % is not testable, 5 % is (field notes)."""
    obs = ob.design_luenberger(LINEAR, DT)
    for seed in range(3):
        t, tau_hat = torque_step_response(obs, noise=seed, n=150)
        settling, overshoot = ob.response_metrics(t, tau_hat, 10.0, band=0.05)
        assert settling <= 0.2
        assert overshoot < 0.05
        # noise after settling, mostly the encoder's quantum: 0.083 N m with the pair at 0.17
        # of the spec (0.049 at 0.23, before issue 13's 3 Hz sine asked for a faster one);
        # the bound is 1 % of the step, a fifth of the 5 % band
        assert np.std(tau_hat[-60:]) < 0.1


def test_error_from_an_initial_error_decays_as_the_designed_pair():
    """After the two deadbeat steps the error lives on the dominant pair's eigenvectors and
    its modal amplitude shrinks by exactly |z₁| per sample."""
    obs = ob.design_luenberger(LINEAR, DT)
    F = (np.eye(4) - obs.gain @ obs.C) @ obs.Ad
    w, V = np.linalg.eig(F)
    pair = np.argsort(-np.abs(w))[:2]
    radius = np.abs(w[pair[0]])
    assert radius == pytest.approx(max(abs(obs.poles)), rel=1e-12)
    e = np.array([0.01, 0.5, 2.0, -5.0])
    e = F @ (F @ e)
    amplitudes = []
    for _ in range(30):
        c = np.linalg.solve(V, e)
        np.testing.assert_allclose(np.delete(c, pair), 0.0, atol=1e-9 * np.abs(c).max())
        amplitudes.append(np.abs(c[pair]))
        e = F @ e
    ratios = np.array(amplitudes[1:]) / np.array(amplitudes[:-1])
    np.testing.assert_allclose(ratios, radius, rtol=1e-9)
    # the measured states are exact after every update (deadbeat): the gain's structure
    e = (np.eye(4) - obs.gain @ obs.C) @ (obs.Ad @ np.array([0.01, 0.5, 2.0, -5.0]))
    np.testing.assert_allclose(e[:2], 0.0, atol=1e-15)


def test_two_explicit_poles_are_the_dominant_pair():
    pair = np.array([0.8 + 0.1j, 0.8 - 0.1j])
    obs = ob.design_luenberger(PAPER, DT, poles=pair)
    np.testing.assert_allclose(ob.error_poles(obs), np.sort_complex([*pair, 0, 0]), atol=1e-9)
    assert obs.spec is None


def test_four_explicit_poles_are_placed_with_place_poles():
    poles = np.array([0.7 + 0.2j, 0.7 - 0.2j, 0.3, 0.1])
    obs = ob.design_luenberger(PAPER, DT, poles=poles)
    np.testing.assert_allclose(ob.error_poles(obs), np.sort_complex(poles), atol=1e-8)
    assert "place_poles" in obs.structure


def test_current_form_equals_predictor_form_of_eq_20():
    """The priors of the online observer obey eq. (20) discretized:
    x̄(k+1) = (Ad − L_o C) x̄(k) + Bd U'(k) + L_o y(k), with L_o = Ad M. (The friction
    events set the torque state after the update, outside eq. 20: tested on their own.)"""
    obs = ob.design_luenberger(PAPER, DT, breakaway_clamp=False)
    rng = np.random.default_rng(1)
    L = obs.predictor_gain
    s = ob.ObserverState(
        x_hat=rng.normal(size=4),
        friction=fr.FrictionState(direction=1, recent_angles_rad=(0.0, 0.0, 0.0)),
    )
    priors, inputs, outputs = [], [], []
    for angle in (0.0, 0.0, 0.0, 0.3, 0.3, 0.7, 0.7, 0.7, 0.7):
        u, y = rng.normal(), np.array([angle, rng.normal()])
        x_prev = s.x_hat
        s, _ = ob.observer_step(obs, s, u, *y)
        U = np.array([u, PAPER.beta_s * s.friction.direction])  # held over the sample
        priors.append(obs.Ad @ x_prev + obs.Bd @ U)
        inputs.append(U)
        outputs.append(y)
    assert {abs(U[1]) for U in inputs} == {0.0, PAPER.beta_s}  # both friction cases occurred
    for k in range(len(priors) - 1):
        U_next = inputs[k + 1]
        expected = (obs.Ad - L @ obs.C) @ priors[k] + obs.Bd @ U_next + L @ outputs[k]
        np.testing.assert_allclose(priors[k + 1], expected, rtol=1e-10, atol=1e-10)


def test_error_poles_agree_with_the_predictor_form():
    obs = ob.design_luenberger(PAPER, DT)
    predictor = np.linalg.eigvals(obs.Ad - obs.predictor_gain @ obs.C)
    np.testing.assert_allclose(np.sort_complex(predictor), ob.error_poles(obs), atol=1e-9)


@pytest.mark.parametrize(
    "poles, match",
    [
        ([1.0, 0.5, 0.2, 0.1], "inside the unit circle"),
        ([0.5, 0.5, 0.5, 0.1], "repeated 3 times"),
        ([0.5, 0.4, 0.3], "expected 4 poles"),
        ([0.5 + 0.1j, 0.5 + 0.1j, 0.3, 0.1], "conjugate"),
        ([np.nan, 0.5, 0.3, 0.1], "inside the unit circle"),
    ],
)
def test_bad_explicit_poles_are_refused(poles, match):
    with pytest.raises(ValueError, match=match):
        ob.design_luenberger(PAPER, DT, poles=np.array(poles))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"settling_time_s": 0.0},
        {"settling_time_s": float("nan")},
        {"overshoot": 0.0},
        {"overshoot": 1.5},
        {"settling_band": 0.0},
        {"overshoot_margin": 1.2},
    ],
)
def test_bad_spec_is_refused(kwargs):
    with pytest.raises(ValueError):
        ob.ObserverSpec(**kwargs)


def test_settling_time_below_two_samples_is_refused():
    with pytest.raises(ValueError, match="two samples"):
        ob.design_luenberger(PAPER, DT, ob.ObserverSpec(settling_time_s=0.015))


@pytest.mark.parametrize("dt", [0.0, -0.01, float("inf")])
def test_bad_dt_is_refused(dt):
    with pytest.raises(ValueError, match="dt"):
        ob.design_luenberger(PAPER, dt)


def test_friction_must_agree_with_the_plant():
    with pytest.raises(ValueError, match="beta_s"):
        ob.design_luenberger(PAPER, DT, friction=fr.FrictionParams(beta_s=1.0))


# ----------------------------------------------------------------------------- estimation


def test_tau_converges_to_the_true_torque_on_a_linear_noise_free_run():
    """Arbitrary voltage, a constant rider torque: τ̂ → τ exactly, whatever the initial error."""
    n = 150
    rng = np.random.default_rng(3)
    u = np.repeat(rng.uniform(-3.0, 3.0, n // 10), 10)
    tau = np.full(n, -4.2)
    theta, current, omega = linear_run(LINEAR, tau, u, x0=(1.5, 2.0, 0.3))
    obs = ob.design_luenberger(LINEAR, DT)
    est = ob.observer_replay(obs, u, theta, current)
    np.testing.assert_allclose(est["rider_torque_nm"][-30:], -4.2, atol=1e-9)
    np.testing.assert_allclose(est["velocity_rad_s"][-30:], omega[-30:], atol=1e-9)
    np.testing.assert_allclose(est["angle_rad"], theta, atol=1e-12)  # measured states deadbeat


def test_tau_converges_with_known_dry_friction_while_moving():
    """β_s > 0: a torque big enough to keep the bar moving one way; the friction is known."""
    n = 150
    tau = np.full(n, 8.0)
    u = np.zeros(n)
    # the truth: τ_sp = β_s (moving forward from the second sample on)
    theta, current, omega = linear_run(PAPER, tau, u, tau_sp=np.full(n, PAPER.beta_s))
    assert np.all(omega[1:] > 0.1)
    obs = ob.design_luenberger(PAPER, DT)
    est = ob.observer_replay(obs, u, theta, current)
    assert not est["stuck"][-100:].any()
    np.testing.assert_allclose(est["rider_torque_nm"][-30:], 8.0, atol=1e-6)
    np.testing.assert_array_equal(est["band_nm"][-100:], 0.0)


def test_blocked_handlebar_reports_the_band_centre():
    """Bar held still against the motor: τ_h + N_1 k_t i − τ_f = 0 with |τ_f| ≤ β_s."""
    n = 100
    current = np.full(n, 3.0)  # the motor pushes 3 N m; the rider holds
    theta = np.full(n, 0.2)
    u = np.full(n, 3.0 * PAPER.R)  # steady current at zero speed
    obs = ob.design_luenberger(PAPER, DT)
    est = ob.observer_replay(obs, u, theta, current)
    assert est["stuck"].all()
    np.testing.assert_allclose(est["band_nm"], PAPER.beta_s)
    centre = -PAPER.N_1 * PAPER.k_t * 3.0
    np.testing.assert_allclose(est["rider_torque_nm"][-20:], centre, atol=1e-6)


def test_the_breakaway_clamp_is_on_only_where_stuck_says_where_the_torque_is():
    assert ob.design_luenberger(PAPER, DT).breakaway_clamp  # 1.73 N m ≫ β' ω_on = 0.15
    assert not ob.design_luenberger(LINEAR, DT).breakaway_clamp  # no dry friction
    kalman = {"angle_noise_std_rad": ANGLE_STD, "current_noise_std_a": CURRENT_STD}
    assert ob.design_kalman(
        PAPER, DT, torque_random_walk_nm_per_sqrt_s=20.0, **kalman
    ).breakaway_clamp
    assert not ob.design_kalman(
        LINEAR, DT, torque_random_walk_nm_per_sqrt_s=20.0, **kalman
    ).breakaway_clamp


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_breaking_away_the_estimate_is_at_least_at_the_edge(sign):
    """Coulomb: on the first moving sample the rider torque is at least β_s beyond the
    holding torque, on the side of the motion; an estimate already beyond it is kept."""
    obs = ob.design_luenberger(PAPER, DT)
    unclamped = ob.design_luenberger(PAPER, DT, breakaway_clamp=False)
    quantum = 2 * math.pi / 40000
    s0 = ob.observer_initial_state(unclamped, 0.0, 0.0)
    _, free = ob.observer_step(unclamped, s0, 0.0, sign * 3 * quantum, 0.0)
    assert free.rider_torque_nm * sign < PAPER.beta_s  # the filter alone is still inside
    for start_torque in (0.0, sign * 6.0):
        # at rest, stuck (the initial state), the estimate where it was; then moving
        s = ob.observer_initial_state(obs, 0.0, 0.0, torque_nm=start_torque)
        _, est = ob.observer_step(obs, s, 0.0, sign * 3 * quantum, 0.0)
        s_free = ob.observer_initial_state(unclamped, 0.0, 0.0, torque_nm=start_torque)
        _, est_free = ob.observer_step(unclamped, s_free, 0.0, sign * 3 * quantum, 0.0)
        assert not est.stuck
        if abs(start_torque) < PAPER.beta_s:
            assert est.rider_torque_nm == pytest.approx(sign * PAPER.beta_s, abs=1e-12)  # i = 0
        else:  # beyond the edge already: the update's own value, not pulled back
            assert est.rider_torque_nm == est_free.rider_torque_nm
            assert est.rider_torque_nm * sign > PAPER.beta_s


def test_step_does_not_mutate_its_state_and_nan_does_not_raise():
    obs = ob.design_luenberger(PAPER, DT)
    s0 = ob.observer_initial_state(obs, 0.1, 0.5, torque_nm=2.0)
    np.testing.assert_array_equal(s0.x_hat, [0.1, 0.5, 0.0, 2.0])
    before = s0.x_hat.copy()
    s1, est = ob.observer_step(obs, s0, 1.0, 0.11, 0.4)
    np.testing.assert_array_equal(s0.x_hat, before)
    with pytest.raises(ValueError):
        s0.x_hat[0] = 3.0  # read-only
    _, est = ob.observer_step(obs, s1, 1.0, float("nan"), 0.4)
    assert math.isnan(est.rider_torque_nm) and est.stuck
    _, est = ob.observer_step(obs, s1, float("nan"), 0.11, 0.4)
    assert math.isnan(est.rider_torque_nm)


def test_replay_equals_the_online_steps():
    obs = ob.design_luenberger(PAPER, DT)
    rng = np.random.default_rng(5)
    n = 50
    u, th, cur = rng.normal(size=n), np.cumsum(rng.normal(0, 0.01, n)), rng.normal(size=n)
    est = ob.observer_replay(obs, u, th, cur)
    s = ob.observer_initial_state(obs, th[0], cur[0])
    for k in range(n):
        s, e = ob.observer_step(obs, s, u[k - 1] if k else 0.0, th[k], cur[k])
        assert e.rider_torque_nm == est["rider_torque_nm"][k]
        assert e.stuck == est["stuck"][k]


# ----------------------------------------------------------------------------- Kalman


def kalman(q=20.0, **kwargs):
    return ob.design_kalman(
        PAPER,
        DT,
        angle_noise_std_rad=ANGLE_STD,
        current_noise_std_a=CURRENT_STD,
        torque_random_walk_nm_per_sqrt_s=q,
        **kwargs,
    )


def test_measurement_noise_from_the_sensor_constants():
    q = 2 * math.pi / 40000
    assert pytest.approx(q / math.sqrt(12)) == ANGLE_STD
    assert pytest.approx(math.sqrt(0.015**2 + 0.01**2 / 12)) == CURRENT_STD


@pytest.mark.parametrize("q, vq", [(20.0, 0.0), (1.0, 0.5)])
def test_kalman_covariance_satisfies_the_dare_and_gain_is_optimal(q, vq):
    k = kalman(q, velocity_random_walk_rad_per_s_sqrt_s=vq)
    A, C, Q, R, P = k.Ad, k.C, k.process_noise, k.measurement_noise, k.covariance
    S = C @ P @ C.T + R
    residual = A @ P @ A.T - A @ P @ C.T @ np.linalg.solve(S, C @ P @ A.T) + Q - P
    assert np.abs(residual).max() <= 1e-9 * np.abs(P).max()
    np.testing.assert_allclose(k.gain, P @ C.T @ np.linalg.inv(S), rtol=1e-10)
    assert np.all(np.linalg.eigvalsh(P) > -1e-18)
    assert np.all(np.abs(ob.error_poles(k)) < 1.0)
    np.testing.assert_allclose(ob.error_poles(k), k.poles, atol=1e-12)


def test_kalman_process_noise_is_the_exact_integral():
    """Van Loan's block exponential against numerical quadrature of e^{As} G Qc Gᵀ e^{Aᵀs}."""
    k = kalman(20.0, velocity_random_walk_rad_per_s_sqrt_s=0.5)
    A_o, _, _ = ob.augmented_model(PAPER)
    G = np.zeros((4, 2))
    G[2, 0] = G[3, 1] = 1.0
    Qc = np.diag([0.5**2, 20.0**2])
    integrand = lambda s: expm(A_o * s) @ G @ Qc @ G.T @ expm(A_o.T * s)  # noqa: E731
    Q, _ = quad_vec(integrand, 0.0, DT, epsabs=1e-14, epsrel=1e-10)
    np.testing.assert_allclose(k.process_noise, Q, rtol=1e-7, atol=1e-14)


def test_kalman_error_covariance_matches_monte_carlo():
    """Simulate the filter's own model (random-walk torque, white noise): the empirical
    a-posteriori error covariance matches (I − M C) P from the DARE."""
    q = 20.0
    k = kalman(q, friction=fr.FrictionParams(PAPER.beta_s, 1e9, 1e8))  # friction never on
    rng = np.random.default_rng(11)
    n = 20000
    Q, R = k.process_noise, k.measurement_noise
    Lq = np.linalg.cholesky(Q + 1e-30 * np.eye(4))
    x = np.zeros(4)
    s = ob.observer_initial_state(k, 0.0, 0.0)
    errors = np.empty((n, 4))
    u = rng.uniform(-2, 2, n)
    for i in range(n):
        y = k.C @ x + rng.normal(0, np.sqrt(np.diag(R)))
        s, _ = ob.observer_step(k, s, u[i - 1] if i else 0.0, y[0], y[1])
        errors[i] = x - s.x_hat
        x = k.Ad @ x + k.Bd @ np.array([u[i], 0.0]) + Lq @ rng.normal(size=4)
    empirical = np.cov(errors[1000:].T)
    predicted = (np.eye(4) - k.gain @ k.C) @ k.covariance
    std_e, std_p = np.sqrt(np.diag(empirical)), np.sqrt(np.diag(predicted))
    np.testing.assert_allclose(std_e, std_p, rtol=0.05)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"angle_noise_std_rad": 0.0}, "angle_noise_std_rad"),
        ({"current_noise_std_a": -1.0}, "current_noise_std_a"),
        ({"torque_random_walk_nm_per_sqrt_s": float("nan")}, "torque_random_walk"),
    ],
)
def test_kalman_bad_noise_is_refused(kwargs, match):
    args = {
        "angle_noise_std_rad": ANGLE_STD,
        "current_noise_std_a": CURRENT_STD,
        "torque_random_walk_nm_per_sqrt_s": 20.0,
        **kwargs,
    }
    with pytest.raises(ValueError, match=match):
        ob.design_kalman(PAPER, DT, **args)


def test_kalman_converges_to_a_constant_torque_noise_free():
    n = 100
    u = np.repeat(np.random.default_rng(2).uniform(-3, 3, 10), 10)
    theta, current, _ = linear_run(LINEAR, np.full(n, 6.0), u)
    k = ob.design_kalman(
        LINEAR,
        DT,
        angle_noise_std_rad=ANGLE_STD,
        current_noise_std_a=CURRENT_STD,
        torque_random_walk_nm_per_sqrt_s=20.0,
    )
    est = ob.observer_replay(k, u, theta, current)
    np.testing.assert_allclose(est["rider_torque_nm"][-30:], 6.0, atol=1e-8)


# ----------------------------------------------------------------------------- friction


def test_direction_has_deadband_and_hysteresis():
    p = fr.FrictionParams(beta_s=1.7, omega_on_rad_s=0.05, omega_off_rad_s=0.02)
    omegas = [0.0, 0.04, 0.06, 0.03, 0.01, -0.03, -0.051, -0.03, -0.019, 0.2, -0.2, np.nan]
    expected = [0, 0, 1, 1, 0, 0, -1, -1, 0, 1, -1, 0]
    d, got = fr.STUCK, []
    for w in omegas:
        d = fr.next_direction(p, d, w)
        got.append(d)
    assert got == expected
    out = fr.friction_output(p, 0)
    assert out.stuck and out.band_nm == 1.7 and out.tau_sp_nm == 0.0
    out = fr.friction_output(p, -1)
    assert not out.stuck and out.band_nm == 0.0 and out.tau_sp_nm == -1.7


def test_encoder_window_counts():
    """Defaults: stuck when no count moved in the last 3 samples, moving from 3 counts."""
    q, dt = 2 * np.pi / 40000, 0.01
    p = fr.FrictionParams(beta_s=1.7)
    assert p == fr.FrictionParams.for_encoder(1.7, 40000, dt)
    counts = [0, 0, 1, 2, 3, 4, 4, 4, 4, 5, 5, 5, 5, 2, 2]
    #  window Δ: 0  0  1  2  3  3  2  1  0  1  1  1  0 -3 -3
    expected = [0, 0, 0, 0, 1, 1, 1, 1, 0, 0, 0, 0, 0, -1, -1]
    angles = q * np.array(counts, dtype=float)
    np.testing.assert_array_equal(fr.replay_directions(p, angles, dt), expected)
    s, got = fr.friction_initial_state(p, angles[0]), []
    for a in angles:
        s, out = fr.friction_step(p, s, a, dt)
        got.append(s.direction)
        assert out.stuck == (s.direction == 0)
    assert got == expected


@pytest.mark.parametrize(
    "kwargs",
    [
        {"beta_s": -1.0},
        {"beta_s": 1.0, "omega_on_rad_s": 0.01, "omega_off_rad_s": 0.02},
        {"beta_s": 1.0, "window_samples": 0},
    ],
)
def test_bad_friction_params_are_refused(kwargs):
    with pytest.raises(ValueError):
        fr.FrictionParams(**kwargs)


def test_response_metrics_on_an_analytic_second_order_step():
    zeta, wn = 0.5, 20.0
    t = np.linspace(0, 2, 40001)
    _, y = signal.step(([wn**2], [1, 2 * zeta * wn, wn**2]), T=t)
    settling, overshoot = ob.response_metrics(t, y, 1.0, band=0.02)
    assert overshoot == pytest.approx(math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), rel=1e-4)
    assert settling < math.log(1 / (0.02 * math.sqrt(1 - zeta**2))) / (zeta * wn)
