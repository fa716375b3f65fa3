"""Identification on imperfect rigs (issue 13): the issue's conditions as oracles.

Each run is the simulated rig (core.rig_sim) with one imperfection of issue 13's table, the
truth being the simulator's own constants. Targets (issue 13): latency J within 5 %, β' and
β_s within 1 %, delay within 1 ms; friction by direction within 3 %, J within 5 %; the 12 V
clipped run within 5 %. Everywhere: a parameter flagged well determined is within 3 of its
stated σ (the adequacy gate and the honest σ together). Runs are 30 s (the paper's 60 s
chirp compressed) to keep the suite short; bench/bench_identification.py has the 60 s runs
and the Monte Carlo coverage with many repeats.
"""

import numpy as np
import pytest

from backend.simulation_runs import simulate_run_columns
from core import identification as ide
from core import signals
from core.handlebar import HandlebarParams
from core.rider import RiderProfile
from core.rig_sim import RigImperfections, RigSimParams

MOTOR = dict(R=0.4, L=4e-4, k_t=0.1, k_e=0.1, N_1=10.0)
PLANT = HandlebarParams.from_identified(J_eq=0.0415, beta_eq_prime=13.956, beta_s=1.734, **MOTOR)
RIG = ide.MotorConstants.of(PLANT)
Q = 2 * np.pi / 40000


def run_of(rate_hz=100.0, duration_s=30.0, amplitude_v=3.0, vlim=24.0, seed=1, **imperfect):
    dt = 1.0 / rate_hz
    t = np.arange(round(duration_s * rate_hz)) * dt
    u = signals.chirp(t, f0_hz=0.1, f1_hz=2.0, duration_s=duration_s, amplitude_v=amplitude_v)
    sim = RigSimParams(
        plant=PLANT,
        encoder_counts_per_rev=40000,
        current_noise_std_a=0.015,
        current_resolution_a=0.01,
        voltage_limit_v=vlim,
        current_limit_a=100.0,
        imperfections=RigImperfections(**imperfect),
    )
    cols = simulate_run_columns(sim, u, RiderProfile("hands_off"), dt, seed)
    run = ide.SyntheticRun(
        cols["time_s"], cols["voltage_v"], cols["angle_rad"], cols["current_a"], rate_hz
    )
    return run, cols["voltage_applied_v"]


def truth(pos=PLANT.beta_s, neg=PLANT.beta_s, delay=0.0):
    return {
        "J_eq": PLANT.J_eq,
        "beta_eq_prime": PLANT.beta_eq_prime,
        "beta_s": 0.5 * (pos + neg),
        "coulomb_pos": pos,
        "coulomb_neg": neg,
        "delay": delay,
    }


def estimates(r: ide.MethodResult) -> dict[str, tuple[float, float, bool]]:
    """name → (value, stated σ, well determined)."""
    pos_std, neg_std = r.coulomb_std_nm()
    flags = dict(zip(("J_eq", "beta_eq_prime", "beta_s"), r.well_determined, strict=True))
    flags.update({f"coulomb_{k}": r.extra_well_determined[f"coulomb_{k}"] for k in ("pos", "neg")})
    flags["delay"] = r.extra_well_determined["delay"]
    return {
        "J_eq": (r.p[0], r.std[0], flags["J_eq"]),
        "beta_eq_prime": (r.p[1], r.std[1], flags["beta_eq_prime"]),
        "beta_s": (r.p[2], r.std[2], flags["beta_s"]),
        "coulomb_pos": (r.coulomb_pos_nm, pos_std, flags["coulomb_pos"]),
        "coulomb_neg": (r.coulomb_neg_nm, neg_std, flags["coulomb_neg"]),
        "delay": (r.delay_s, r.extra_std[1], flags["delay"]),
    }


def assert_never_certified_beyond_3_sigma(result: ide.MethodResult, true: dict) -> None:
    for name, (value, std, flag) in estimates(result).items():
        if flag:
            assert abs(value - true[name]) <= 3.0 * std, (name, value, true[name], std)
        else:
            assert result.reasons[name]  # every flag that is down says why


def rel(value, true):
    return abs(value / true - 1.0)


@pytest.mark.parametrize(("rate_hz", "delay_s"), [(100.0, 0.002), (100.0, 0.010), (200.0, 0.005)])
def test_latency_is_identified_with_the_parameters(rate_hz, delay_s):
    # the paper's 60 s chirp: with the delay free, J's signature needs the whole sweep
    run, _ = run_of(
        rate_hz=rate_hz,
        duration_s=60.0 if rate_hz == 100.0 else 30.0,
        measurement_latency_s=delay_s,
    )
    r = ide.identify_all(run, RIG, methods=("output-error",)).results["output-error"]
    assert rel(r.p[0], PLANT.J_eq) < 0.05, r.p
    assert rel(r.p[1], PLANT.beta_eq_prime) < 0.01 and rel(r.p[2], PLANT.beta_s) < 0.01, r.p
    assert abs(r.delay_s - delay_s) < 1e-3, r.delay_s
    assert_never_certified_beyond_3_sigma(r, truth(delay=delay_s))


def test_friction_by_direction_each_within_3_percent():
    run, _ = run_of(coulomb_pos_nm=1.9, coulomb_neg_nm=1.5)
    report = ide.identify_all(run, RIG, methods=("lsq", "output-error"))
    r = report.results["output-error"]
    assert rel(r.coulomb_pos_nm, 1.9) < 0.03 and rel(r.coulomb_neg_nm, 1.5) < 0.03
    assert rel(r.p[0], PLANT.J_eq) < 0.05
    assert r.p[2] == pytest.approx(0.5 * (r.coulomb_pos_nm + r.coulomb_neg_nm))  # the mean
    for result in report.results.values():
        assert_never_certified_beyond_3_sigma(result, truth(1.9, 1.5))


@pytest.mark.parametrize("log_has_applied_voltage", [True, False])
def test_12_volt_clip_is_detected_reported_and_fitted_around(log_has_applied_voltage):
    run, applied = run_of(amplitude_v=16.0, vlim=12.0)
    report = ide.identify_all(
        run,
        RIG,
        methods=("output-error",),
        applied_voltage_v=applied if log_has_applied_voltage else None,
    )
    sat = report.saturation
    assert sat.samples > 0.2 * run.voltage_v.size
    assert sat.level_v == pytest.approx(12.0, rel=0.02)
    assert sat.source == ("applied voltage" if log_has_applied_voltage else "model residual")
    r = report.results["output-error"]
    assert r.fit["saturated_samples"] == sat.samples
    for k, true in enumerate((PLANT.J_eq, PLANT.beta_eq_prime, PLANT.beta_s)):
        assert rel(r.p[k], true) < 0.05, r.p
    assert_never_certified_beyond_3_sigma(r, truth())
    if not log_has_applied_voltage:  # the clip level is a guess: nothing certified
        assert not any(r.well_determined)
        assert "voltage_applied_v" in r.reasons["J_eq"]


def test_interpolating_sensor_jitter_keeps_the_adequacy_gate_on_with_10_ms_latency():
    """Issue 13: an unquantized angle (1e-7 rad jitter) turned the gate off (null) and a
    10 ms latency run was certified with J +349 %."""
    run, _ = run_of(angle_sensor="analog", angle_noise_std_rad=1e-7, measurement_latency_s=0.01)
    report = ide.identify_all(run, RIG, methods=("output-error",))
    assert np.isfinite(report.model_adequacy_ratio)
    assert report.noise_floor_rad == pytest.approx(1e-7, rel=0.3)
    r = report.results["output-error"]
    assert abs(r.delay_s - 0.01) < 1e-3 and rel(r.p[0], PLANT.J_eq) < 0.05
    assert_never_certified_beyond_3_sigma(r, truth(delay=0.01))


def test_white_noise_of_one_quantum_does_not_clear_every_flag():
    """Issue 13: angle noise of one encoder quantum cleared every flag although the fit was
    within 0.02 %: the floor now includes the residual's white part."""
    run, _ = run_of(angle_noise_std_rad=Q)
    report = ide.identify_all(run, RIG, methods=("output-error",))
    assert report.model_adequacy_ratio < ide.MODEL_ADEQUACY_LIMIT
    r = report.results["output-error"]
    assert rel(r.p[1], PLANT.beta_eq_prime) < 0.01 and rel(r.p[2], PLANT.beta_s) < 0.01
    assert any(r.well_determined)
    assert_never_certified_beyond_3_sigma(r, truth())


def test_small_monte_carlo_of_the_stated_sigma():
    """Two repeats (noise seed and encoder phase) of a 5 ms, 1.9/1.5 N m rig: of the 12
    (repeat, parameter) pairs at most one may lie outside 3 σ (a 95 % coverage gives 0.6 on
    average); bench/bench_identification.py runs the many-repeat version."""
    outside = 0
    for seed, phase in ((2, 0.3), (3, 0.7)):
        run, _ = run_of(
            seed=seed,
            encoder_phase=phase,
            measurement_latency_s=0.005,
            coulomb_pos_nm=1.9,
            coulomb_neg_nm=1.5,
        )
        r = ide.identify_all(run, RIG, methods=("output-error",)).results["output-error"]
        true = truth(1.9, 1.5, 0.005)
        outside += sum(abs(v - true[name]) > 3.0 * s for name, (v, s, _) in estimates(r).items())
    assert outside <= 1
