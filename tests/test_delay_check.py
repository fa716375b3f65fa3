"""The live delay check (core/delay_check.py) against the nonlinear rig simulator in open loop:
the oracle is the rig's own measurement latency. A rig whole samples later or earlier than
identified is found, at the offset it has; a rig as identified never is, with a current sensor
off in gain and offset, asymmetric friction, noise; within a sample it cannot tell (the
current settles in a few τ_e), and without voltage changes it judges nothing."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from backend.rig.sim_drive import default_sim_params
from core import delay_check as dc
from core.rider import RiderProfile
from core.rig_sim import RigImperfections, rig_initial_state, rig_step

DT = 0.01
BASE = default_sim_params()
IMPERFECT = {
    "current_gain": 1.15,
    "current_offset_a": 0.4,
    "coulomb_pos_nm": 1.9,
    "coulomb_neg_nm": 1.5,
}


def run(
    latency_s: float,
    identified_s: float,
    *,
    n: int = 200,
    amplitude_v: float = 1.0,
    seed: int = 0,
    rider: RiderProfile | None = None,
    **imperfections: float,
) -> tuple[list[dc.DelayVerdict], int | None]:
    """A random ±``amplitude_v`` voltage on the rig ``latency_s`` late, checked against
    ``identified_s``: the verdicts, and the first sample a mismatch was confirmed (or None)."""
    rig = replace(
        BASE,
        imperfections=RigImperfections(measurement_latency_s=latency_s, **imperfections),
    )
    rng = np.random.default_rng(seed)
    state = rig_initial_state()
    params = dc.delay_check_params(BASE.plant, DT, identified_s)
    check = dc.delay_check_initial(params)
    rider = rider or RiderProfile("hands_off")
    verdicts, first, u = [], None, 0.0
    for k in range(n):
        state, sample = rig_step(rig, state, u, rider, DT, rng)
        check, verdict = dc.delay_check_step(
            params, check, sample.voltage_v, sample.angle_rad, sample.current_a
        )
        verdicts.append(verdict)
        if verdict.confirmed and first is None:
            first = k
        # the next period's voltage: random signs, centred so the bar stays near zero
        u = amplitude_v * float(np.sign(rng.standard_normal())) - 4.0 * sample.angle_rad
    return verdicts, first


@pytest.mark.parametrize(
    ("latency_s", "identified_s", "offset"),
    [
        (0.010, 0.0, 1),
        (0.020, 0.0, 2),
        (0.0, 0.010, -1),
        (0.015, 0.005, 1),
        (0.025, 0.005, 2),
    ],
)
def test_a_rig_whole_samples_off_the_identified_delay_is_found_at_its_offset(
    latency_s, identified_s, offset
):
    verdicts, first = run(latency_s, identified_s)
    last = verdicts[-1]
    assert last.judged and last.confirmed and last.best_offset == offset
    assert last.measured_delay_s == pytest.approx(latency_s)
    assert last.correlation(offset) > 0.99 and last.correlation(0) < 0.5
    # a window (0.2 s) and the confirmation (10 samples) after the start, not more
    params = dc.delay_check_params(BASE.plant, DT, identified_s)
    assert first is not None and first <= params.window_samples + params.confirm_samples + 5


@pytest.mark.parametrize(("latency_s", "identified_s"), [(0.0, 0.0), (0.010, 0.010)])
@pytest.mark.parametrize("imperfect", [False, True], ids=["ideal", "imperfect"])
def test_a_rig_as_identified_is_never_a_mismatch(latency_s, identified_s, imperfect):
    verdicts, first = run(latency_s, identified_s, n=400, **(IMPERFECT if imperfect else {}))
    assert first is None and not any(v.mismatch for v in verdicts)
    assert verdicts[-1].judged and verdicts[-1].best_offset == 0
    assert verdicts[-1].correlation(0) > 0.99


def test_sensor_gain_offset_and_asymmetric_friction_do_not_hide_a_late_rig():
    verdicts, first = run(0.010, 0.0, **IMPERFECT)
    assert first is not None and verdicts[-1].best_offset == 1


def test_within_a_sample_it_cannot_tell_and_says_nothing():
    """4 ms late, identified 0: the current at t_k − 4 ms has settled to the same voltage as
    at t_k (6 ms after the switch, 15 τ_e): the same candidate, no mismatch."""
    verdicts, first = run(0.004, 0.0, n=300)
    assert first is None and verdicts[-1].best_offset == 0


def test_without_voltage_changes_nothing_is_judged():
    """A constant voltage (amplitude 0: only the weak centring term moves it) on a rig a
    sample late: too little excitation to tell candidates apart, so no verdict either way."""
    verdicts, first = run(0.010, 0.0, amplitude_v=0.0, n=300)
    assert first is None and not any(v.judged for v in verdicts)


def test_the_seen_voltage_is_the_current_at_the_late_instant():
    """The model the check correlates with, R i + k_e N_1 θ̇ = ũ(d), on a rig without current
    noise and with an analog angle: its residual at the true delay (also within a sample) is
    a tenth of the one a sample off, or less."""
    for latency_s in (0.0, 0.003, 0.010, 0.017):
        rig = replace(
            BASE,
            current_noise_std_a=0.0,
            current_resolution_a=0.0,
            imperfections=RigImperfections(measurement_latency_s=latency_s, angle_sensor="analog"),
        )
        params = dc.delay_check_params(BASE.plant, DT, latency_s)
        rng = np.random.default_rng(1)
        state, hist, angles, errors = rig_initial_state(), [], [], {0: [], 1: []}
        u = 0.0
        for _ in range(120):
            state, sample = rig_step(rig, state, u, RiderProfile("hands_off"), DT, rng)
            hist.insert(0, sample.voltage_v)
            angles.insert(0, sample.angle_rad)
            if len(hist) > 5:
                omega = (1.5 * angles[0] - 2.0 * angles[1] + 0.5 * angles[2]) / DT
                y = params.R * sample.current_a + params.back_emf_v_s_per_rad * omega
                for j in (0, 1):
                    seen = dc.seen_voltage_v(params, tuple(hist), latency_s + j * DT)
                    errors[j].append(abs(y - seen))
            u = float(np.sign(rng.standard_normal())) - 4.0 * sample.angle_rad
        assert np.mean(errors[0]) < 0.1 * np.mean(errors[1]), latency_s


def test_a_gap_takes_no_difference_across_it():
    params = dc.delay_check_params(BASE.plant, DT, 0.0)
    s = dc.delay_check_initial(params)
    for k in range(6):
        s, _ = dc.delay_check_step(params, s, 0.1 * k, 0.0, 0.2 * k)
    n = s.n
    s = dc.delay_check_skip(params, s, 1.0)
    assert s.y_prev is None and s.angles_rad == () and s.voltages_v[0] == 1.0
    s, _ = dc.delay_check_step(params, s, 1.1, 0.0, 2.0)
    assert s.n == n  # the first sample after the gap only restarts the chain


@pytest.mark.parametrize(
    "bad",
    [
        {"dt": 0.0},
        {"R": -1.0},
        {"delay_s": -0.001},
        {"delay_s": float("nan")},
        {"window_s": 0.0},
        {"min_correlation": 1.5},
        {"confirm_samples": 0},
    ],
)
def test_bad_parameters_are_refused(bad):
    good = {
        "dt": DT,
        "R": 0.4,
        "back_emf_v_s_per_rad": 1.0,
        "electrical_time_constant_s": 0.001,
        "delay_s": 0.0,
    }
    with pytest.raises(ValueError):
        dc.DelayCheckParams(**{**good, **bad})


def test_the_candidates_never_go_below_zero_delay():
    assert dc.delay_check_params(BASE.plant, DT, 0.0).offsets == (0, 1, 2)
    assert dc.delay_check_params(BASE.plant, DT, 0.004).offsets == (0, 1, 2)
    assert dc.delay_check_params(BASE.plant, DT, 0.012).offsets == (-1, 0, 1, 2)
