"""Identification (core.identification): paper section 4.2 on simulated rigs, against the truth.

Data come from the nonlinear rig simulator (core.rig_sim: stick-slip, inductance, 40 000
counts/rev encoder, 15 mA current noise) through the RUN.csv layout of ``countersteer
simulate``; the truth is the simulator's plant.
"""

import json
import math

import numpy as np
import pytest

from backend.runio import RunData
from backend.simulation_runs import simulate_run_columns
from core import identification as ide
from core import signals
from core.handlebar import HandlebarParams, discretize
from core.rider import RiderProfile
from core.rig_sim import RigSimParams
from core.rig_sim import simulate as rig_simulate

MOTOR = dict(R=0.4, L=4e-4, k_t=0.1, k_e=0.1, N_1=10.0)
TABLE1 = dict(J_eq=0.0415, beta_eq_prime=13.956, beta_s=1.734)


def _plant(**overrides):
    values = {**TABLE1, **MOTOR, **overrides}
    return HandlebarParams.from_identified(**values)


def _truth(plant):
    return np.array([plant.J_eq, plant.beta_eq_prime, plant.beta_s])


def _run(plant, voltage_fn, duration_s, rate_hz=100.0, noisy=True, seed=1):
    """A hands-off run of the simulated rig in RUN.csv layout; noise-free = true angle."""
    dt = 1.0 / rate_hz
    t = np.arange(round(duration_s * rate_hz)) * dt
    sim = RigSimParams(
        plant=plant,
        encoder_counts_per_rev=40000,
        current_noise_std_a=0.015 if noisy else 0.0,
        current_resolution_a=0.01 if noisy else 0.0,
        voltage_limit_v=24.0,
        current_limit_a=20.0,
    )
    cols = simulate_run_columns(sim, voltage_fn(t), RiderProfile("hands_off"), dt, seed)
    angle = cols["angle_rad"] if noisy else cols["true_angle_rad"]
    current = cols["current_a"] if noisy else cols["true_current_a"]
    return RunData(
        time_s=cols["time_s"],
        voltage_v=cols["voltage_v"],
        angle_rad=angle,
        current_a=current,
        rate_hz=rate_hz,
        extras={"true_velocity_rad_s": cols["true_velocity_rad_s"]},
    )


def _paper_chirp(t):  # section 4.2: 0.1-2 Hz, 3 V, 60 s
    return signals.chirp(t, f0_hz=0.1, f1_hz=2.0, duration_s=60.0, amplitude_v=3.0)


def _rel_err(result, plant):
    return result.p / _truth(plant) - 1.0


@pytest.fixture(scope="module")
def paper():
    plant = _plant()
    run = _run(plant, _paper_chirp, 60.0)
    report = ide.identify_all(run, ide.MotorConstants.of(plant))
    return plant, run, report


# ------------------------------------------------------------------------ model & helpers


def test_motor_constants_match_config_comment():
    motor = ide.MotorConstants(**MOTOR)
    assert motor.torque_per_volt == pytest.approx(2.5)
    assert motor.back_emf_damping == pytest.approx(2.5)
    assert ide.MotorConstants.of(_plant()) == motor
    with pytest.raises(ValueError, match="positive"):
        ide.MotorConstants(**{**MOTOR, "R": 0.0})


def test_model_simulation_equals_exact_linear_model_without_friction():
    plant = _plant(beta_s=0.0)
    dt = 0.01
    u = _paper_chirp(np.arange(1500) * dt)
    sim = ide.simulate_model(plant, u, dt)
    model = discretize(plant, dt)
    x = np.zeros(3)
    theta = []
    for uk in u:
        theta.append(x[2])
        x = model.Ad @ x + model.Bd @ np.array([0.0, uk, 0.0])
    np.testing.assert_allclose(sim.angle_rad, theta, atol=1e-9)  # angles ~0.1 rad


def test_model_simulation_equals_rig_simulator_with_stick_slip():
    """Two implementations of eq. (6) with stick-slip: ours (for the fit) and core.rig_sim."""
    plant = _plant()
    dt = 0.01
    u = _paper_chirp(np.arange(2000) * dt)
    sim = ide.simulate_model(plant, u, dt)
    ideal = RigSimParams(
        plant=plant,
        encoder_counts_per_rev=1 << 40,
        current_noise_std_a=0.0,
        current_resolution_a=0.0,
        voltage_limit_v=1e9,
        current_limit_a=1e9,
    )
    ref = rig_simulate(ideal, u, RiderProfile("hands_off"), dt, seed=0)
    theta_ref = np.concatenate([[0.0], ref["true_angle_rad"][:-1]])
    stuck_ref = np.concatenate([[True], ref["stuck"][:-1]])
    assert 0.05 < stuck_ref.mean() < 0.5  # the test does exercise sticking
    np.testing.assert_allclose(sim.angle_rad, theta_ref, atol=1e-7)
    assert np.mean(sim.stuck == stuck_ref) > 0.999


def test_nrmse_definition():
    y = np.sin(np.linspace(0, 10, 200))
    assert ide.nrmse(y, y) == 0.0
    assert ide.nrmse(y, np.full_like(y, y.mean())) == pytest.approx(1.0)
    assert ide.nrmse(y, 1.1 * y) == pytest.approx(
        0.1 * np.linalg.norm(y) / np.linalg.norm(y - y.mean())
    )
    assert ide.nrmse(np.ones(5), np.zeros(5)) == math.inf


# ------------------------------------------------------------------ the regression (eq. 7-8)


@pytest.mark.parametrize("include_inductance", [True, False])
def test_lsq_on_linear_data_inductance_term_is_the_analytic_inertia_shift(include_inductance):
    """Noise-free, no dry friction: the regression is exact but for the inductance.

    Neglecting L (paper eq. 7) identifies J_eq + β_eq L/R (first order in L/R): +28 % here.
    """
    plant = _plant(beta_s=0.0)
    run = _run(plant, _paper_chirp, 20.0, noisy=False)
    options = ide.RegressorOptions(include_inductance=include_inductance)
    result = ide.lsq_fit(ide.build_regressor(run, ide.MotorConstants.of(plant), options))
    shift = 0.0 if include_inductance else plant.beta_eq * plant.L / plant.R
    assert result.p[0] == pytest.approx(plant.J_eq + shift, rel=0.01)
    assert result.p[1] == pytest.approx(plant.beta_eq_prime, rel=1e-3)
    assert abs(result.p[2]) < 1e-3


def test_paper_case_lsq_and_output_error_recover_damping_and_friction(paper):
    plant, _, report = paper
    for method in ("lsq", "output-error"):
        err = _rel_err(report.results[method], plant)
        assert abs(err[1]) < 0.02, (method, err)
        assert abs(err[2]) < 0.02, (method, err)
        assert report.results[method].well_determined[1:] == (True, True)


def test_paper_case_inertia_is_accurate_or_flagged(paper):
    """J_eq: every method either gets it within 2 % or flags it poorly determined."""
    plant, _, report = paper
    for method, result in report.results.items():
        err = _rel_err(result, plant)
        for k in range(3):
            if result.well_determined[k]:
                assert abs(err[k]) < 0.02, (method, k, err)
    # The filtered regression at 100 Hz is biased on J_eq by the inter-sample error at the
    # friction events, and says so; its naive standard error alone would not.
    lsq = report.results["lsq"]
    assert abs(_rel_err(lsq, plant)[0]) > 0.05
    assert lsq.well_determined[0] is False
    # the statistical standard error alone is misleadingly small; the reported one (with the
    # self-check bias) covers the error
    assert lsq.fit["statistical_std_J_eq"] < 0.02 * lsq.p[0]
    assert abs(lsq.p[0] - plant.J_eq) < 3.0 * lsq.std[0]


def test_self_check_predicts_the_regression_bias(paper):
    plant, _, report = paper
    lsq = report.results["lsq"]
    actual = lsq.p - _truth(plant)
    np.testing.assert_array_less(np.abs(lsq.self_check_bias - actual), 0.05 * _truth(plant))


def test_well_excited_inertia_is_flagged_well_determined_and_accurate():
    """Small damping (J_eq/β'_eq = 14 ms > dt) and small dry friction: J_eq well excited."""
    plant = _plant(beta_eq_prime=3.0, beta_s=0.3)
    chirp = lambda t: signals.chirp(t, f0_hz=0.1, f1_hz=2.0, duration_s=20.0, amplitude_v=3.0)  # noqa: E731
    run = _run(plant, chirp, 20.0)
    report = ide.identify_all(run, ide.MotorConstants.of(plant), methods=("lsq", "output-error"))
    for method in ("lsq", "output-error"):
        result = report.results[method]
        assert result.well_determined == (True, True, True), method
        np.testing.assert_array_less(np.abs(_rel_err(result, plant)), 0.02)


def test_output_error_with_the_papers_model_shows_the_inductance_bias():
    plant = _plant()
    run = _run(plant, _paper_chirp, 30.0, noisy=False)
    motor = ide.MotorConstants.of(plant)
    paper_model = ide.output_error_fit(
        run,
        motor,
        _truth(plant),
        ide.OutputErrorOptions(include_inductance=False),
        fit_delay=False,  # a free delay would take up the L/R lag (next assertion)
    )
    assert paper_model.p[0] == pytest.approx(
        plant.J_eq + plant.beta_eq * plant.L / plant.R, rel=0.03
    )
    # with the delay free, the neglected L/R = 1 ms lag shows as about that much delay
    free = ide.output_error_fit(
        run, motor, _truth(plant), ide.OutputErrorOptions(include_inductance=False)
    )
    assert 0.0002 < free.delay_s < 0.002
    full = ide.output_error_fit(run, motor, 1.2 * _truth(plant), fit_delay=False)
    np.testing.assert_allclose(full.p, _truth(plant), rtol=1e-4)


def test_well_determined_flag_logic_both_ways():
    p = np.array([0.04, 14.0, 1.7])
    ok = ide.well_determined(p, 0.001 * p, 0.005 * p, np.zeros(3))
    assert ok == (True, True, True)
    # each ingredient alone can push the budget over 2 %
    assert ide.well_determined(p, np.array([0.011, 0, 0]) * p, np.zeros(3), np.zeros(3))[0] is False
    assert (
        ide.well_determined(p, np.zeros(3), np.array([-0.021, 0, 0]) * p, np.zeros(3))[0] is False
    )
    assert ide.well_determined(p, np.zeros(3), np.zeros(3), np.array([0, 0.03, 0]) * p)[1] is False
    assert ide.well_determined(p, np.zeros(3), np.full(3, np.nan), np.zeros(3)) == (False,) * 3
    assert ide.well_determined(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)) == (False,) * 3


# ------------------------------------------------------------------ adaptive gradient (eq. 9)


def _exact_regression(seed=5, n=3000, dt=0.01):
    """Noise-free linear data: a regressor from a smooth random signal, τ_ref = Φ p exactly."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    omega = np.convolve(rng.normal(size=n), np.ones(20) / 20, mode="same") * 3.0
    alpha = np.gradient(omega, dt)
    sgn = np.tanh(omega / 0.05)
    phi = np.column_stack([alpha, omega, sgn])
    p_true = np.array([0.0415, 13.956, 1.734])
    reg = ide.Regressor(
        time_s=t,
        phi=phi,
        tau_ref=phi @ p_true,
        moving_fraction=1.0,
        cutoff_hz=2.0,
        velocity_deadband_rad_s=0.0,
        dt=dt,
    )
    return reg, p_true


def test_adaptive_gradient_converges_to_lsq_on_noise_free_linear_data():
    reg, p_true = _exact_regression()
    lsq = ide.lsq_fit(reg)
    np.testing.assert_allclose(lsq.p, p_true, rtol=1e-9)
    adaptive = ide.adaptive_fit(reg, passes=6)
    np.testing.assert_allclose(adaptive.p, lsq.p, rtol=1e-3)
    history = adaptive.history
    assert history.p.shape[1] == 3 and history.time_s.size == history.p.shape[0]
    assert np.all(np.diff(history.time_s) > 0)
    error = np.abs(history.p / p_true - 1.0).max(axis=1)
    assert error[-1] < 1e-3 < error[0]  # it moved from p0 to the answer


def test_adaptive_gradient_tracks_lsq_on_the_paper_run(paper):
    _, _, report = paper
    adaptive, lsq = report.results["adaptive"], report.results["lsq"]
    np.testing.assert_allclose(adaptive.p[1:], lsq.p[1:], rtol=0.01)


def test_papers_printed_sign_of_eq9_diverges():
    """ṗ = −K Φᵀ(τ_ref − Φ p) as printed is gradient ascent on C_f; ours descends."""
    reg, p_true = _exact_regression()
    base = ide.default_adaptive_params((0.04, 14.0, 1.7))
    wide = ide.AdaptiveGradientParams(
        gain_matrix=base.gain_matrix,
        p0=p_true * 1.05,
        lower_bounds=np.array([1e-6, -1e6, -1e6]),
        upper_bounds=np.array([1e6, 1e6, 1e6]),
    )
    printed = ide.AdaptiveGradientParams(**{**wide.__dict__, "descent": False})

    def cost(params, steps=300):
        state = ide.adaptive_initial_state(params)
        for k in range(steps):
            state = ide.adaptive_step(params, state, reg.phi[k], reg.tau_ref[k], reg.dt)
        r = reg.tau_ref - reg.phi @ state.p
        return float(np.mean(r**2))

    start = float(np.mean((reg.tau_ref - reg.phi @ wide.p0) ** 2))
    assert cost(wide) < 0.1 * start
    assert cost(printed) > 100 * start


def test_adaptive_step_is_normalized_and_projected():
    params = ide.AdaptiveGradientParams(
        gain_matrix=np.eye(3) * 1e6,  # absurd gain: Euler would explode
        p0=np.array([0.04, 14.0, 1.7]),
        lower_bounds=np.array([1e-6, 0.0, 0.0]),
        upper_bounds=np.array([10.0, 1e3, 1e2]),
    )
    state = ide.adaptive_initial_state(params)
    phi = np.array([50.0, 0.4, 1.0])
    e0 = 15.0 - phi @ state.p
    new = ide.adaptive_step(params, state, phi, 15.0, 0.01)
    g = 0.01 * params.gain_matrix @ phi
    assert np.all(new.p > params.lower_bounds)  # no projection in this step
    assert 15.0 - phi @ new.p == pytest.approx(e0 / (1 + phi @ g), rel=1e-6)
    assert new.samples == 1
    # a step that would make J_eq negative stops at the bound
    down = ide.adaptive_step(params, state, np.array([1e3, 0.0, 0.0]), -1e6, 0.01)
    assert down.p[0] == params.lower_bounds[0]
    euler = ide.AdaptiveGradientParams(**{**params.__dict__, "normalized": False})
    blown = ide.adaptive_step(euler, state, phi, 15.0, 0.01)
    assert abs(15.0 - phi @ blown.p) > 100 * abs(e0)


def test_adaptive_params_are_validated():
    base = ide.default_adaptive_params()
    with pytest.raises(ValueError, match="positive definite"):
        ide.AdaptiveGradientParams(**{**base.__dict__, "gain_matrix": -np.eye(3)})
    with pytest.raises(ValueError, match="lower_bounds"):
        ide.AdaptiveGradientParams(**{**base.__dict__, "lower_bounds": np.zeros(3)})


# ------------------------------------------------------------------- validation (Fig. 5, 6)


def test_validation_on_the_papers_validation_signals(paper):
    plant, _, report = paper
    motor = ide.MotorConstants.of(plant)
    identified = motor.plant(report.best.p)
    chirp = _run(
        plant, lambda t: signals.chirp(t, f1_hz=4.0, duration_s=30.0, amplitude_v=1.0), 30.0
    )
    rect = _run(plant, lambda t: signals.bipolar_rectangle(t, amplitude_v=1.0), 16.0)
    wrong = motor.plant(report.best.p * np.array([1.0, 1.0, 1.3]))
    for run in (chirp, rect):
        good = ide.validate(identified, run)
        assert good.nrmse_angle < 0.02
        assert good.nrmse_velocity < 0.1
        bad = ide.validate(wrong, run)
        assert bad.nrmse_angle > 5 * good.nrmse_angle
    # the velocity compared is the filtered encoder velocity: close to the truth
    v = ide.validate(identified, rect)
    truth = rect.extras["true_velocity_rad_s"]
    assert ide.nrmse(truth, v.velocity_measured_rad_s) < 0.3


def test_identify_all_interface(paper):
    plant, run, report = paper
    assert list(report.results) == ["adaptive", "lsq", "output-error"]
    assert report.default_method == "output-error" and report.best is report.results["output-error"]
    assert report.rate_hz == pytest.approx(100.0) and report.duration_s == pytest.approx(60.0)
    text = json.dumps([ide.result_to_jsonable(r) for r in report.results.values()], allow_nan=False)
    assert "self_check_bias" in text
    only = ide.identify_all(run, ide.MotorConstants.of(plant), methods=("lsq",))
    assert list(only.results) == ["lsq"] and only.default_method == "lsq"
    np.testing.assert_allclose(only.results["lsq"].p, report.results["lsq"].p)
    with pytest.raises(ValueError, match="methods"):
        ide.identify_all(run, ide.MotorConstants.of(plant), methods=("magic",))


def test_identify_all_runs_validation_segments():
    plant = _plant()
    chirp = lambda t: signals.chirp(t, f1_hz=2.0, duration_s=20.0, amplitude_v=3.0)  # noqa: E731
    run = _run(plant, chirp, 20.0)
    rect = _run(plant, lambda t: signals.bipolar_rectangle(t, amplitude_v=1.0), 8.0)
    report = ide.identify_all(
        run, ide.MotorConstants.of(plant), methods=("lsq",), validation={"rectangle": rect}
    )
    assert set(report.validation) == {"rectangle"}
    assert report.validation["rectangle"].nrmse_angle < 0.05
    assert ide.validation_to_jsonable(report.validation["rectangle"])["samples"] == 800


def test_too_short_or_bad_runs_raise():
    plant = _plant()
    short = _run(plant, _paper_chirp, 0.2)
    with pytest.raises(ValueError, match="too short"):
        ide.build_regressor(short, ide.MotorConstants.of(plant))
    with pytest.raises(ValueError, match="at least 10"):
        ide.build_regressor(_run(plant, _paper_chirp, 0.05), ide.MotorConstants.of(plant))


def test_one_sample_latency_is_identified_not_mistaken_for_inertia(paper):
    """A one-sample angle delay (e.g. CAN latency) used to be J +350 %; the delay is now a
    parameter of the output-error model (issue 13): identified, and the rest stays right."""
    plant, run, report = paper
    assert report.model_adequacy_ratio == pytest.approx(1.0, abs=0.2)
    delayed = RunData(
        time_s=run.time_s,
        voltage_v=run.voltage_v,
        angle_rad=np.concatenate([run.angle_rad[:1], run.angle_rad[:-1]]),
        current_a=run.current_a,
        rate_hz=run.rate_hz,
    )
    motor = ide.MotorConstants.of(plant)
    late = ide.identify_all(delayed, motor, methods=("output-error",)).results["output-error"]
    assert late.delay_s == pytest.approx(0.01, abs=1e-3)
    err = _rel_err(late, plant)
    assert abs(err[0]) < 0.05 and np.all(np.abs(err[1:]) < 0.01), err
    for k in range(3):  # never certified beyond 3 σ
        assert not late.well_determined[k] or abs(err[k] * _truth(plant)[k]) <= 3 * late.std[k]


def test_unmodelled_spring_is_caught_by_the_residual_over_the_noise_floor():
    """A weak spring on the bar (a cable, a hand) is a rig the model does not describe. The
    self-check cannot see it (it simulates the model); the output-error residual over the
    data's noise floor can: every flag is cleared, with the reason."""
    plant = _plant()
    dt = 0.01
    t = np.arange(3000) * dt
    sim = RigSimParams(
        plant=plant,
        encoder_counts_per_rev=40000,
        current_noise_std_a=0.015,
        current_resolution_a=0.01,
        voltage_limit_v=24.0,
        current_limit_a=20.0,
    )
    u = signals.chirp(t, f0_hz=0.1, f1_hz=2.0, duration_s=30.0, amplitude_v=3.0)
    spring = RiderProfile("blocked", stiffness_nm_per_rad=3.0, damping_nm_s_per_rad=0.0)
    cols = simulate_run_columns(sim, u, spring, dt, 1)
    run = RunData(
        time_s=cols["time_s"],
        voltage_v=cols["voltage_v"],
        angle_rad=cols["angle_rad"],
        current_a=cols["current_a"],
        rate_hz=100.0,
    )
    report = ide.identify_all(run, ide.MotorConstants.of(plant), methods=("lsq", "output-error"))
    assert report.model_adequacy_ratio > ide.MODEL_ADEQUACY_LIMIT
    for result in report.results.values():
        assert result.well_determined == (False, False, False)
        assert not any(result.extra_well_determined.values())
        assert all("model inadequate" in why for why in result.reasons.values())
        assert result.fit["model_adequacy_ratio"] == report.model_adequacy_ratio
