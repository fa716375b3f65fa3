"""A rig whose measurement is a sample late, with the delay designed in (issue 12's extra
sample; docs/haptic.md, "Delay designed in"). The identified command→measurement delay
(PARAMS.json ``delay_s``) goes into the torque estimators and the transparency controller
alike; oracles: the whole-loop analysis over the issue's grid (cross-checked against the rig
simulator's own latency in tests/test_haptic_analysis.py) and the nonlinear step."""

from __future__ import annotations

import pytest

from backend.control.blocks import FAST_TUNING, ROBUST_TUNING
from backend.report import haptic as hs
from backend.settings import load_settings

ONE_SAMPLE_S = 0.01  # at the shipped 100 Hz
STEP_RMS_TARGET, STEP_PEAK_TARGET_RAD = 0.05, 0.005  # the step target; robust: 2x


def test_one_sample_designed_in_holds_the_whole_grid():
    """J, β' ±30 %, hands (k, c, J_hand), 20 and 8 m/s, the rig a full sample late and the
    blocks told so: every one of the 648 points stable. Not told, 64 are not
    (tests/test_haptic_rates.py, bench/results/haptic.md)."""
    settings = load_settings(controller={"kind": "transparent"})
    grid = hs.robustness_grid(
        settings, "transparent", (20.0, 8.0), delays=(0,), designed_delay_s=ONE_SAMPLE_S
    )
    assert len(grid) == 648
    unstable = [p for p in grid if not p.stability.stable]
    assert not unstable, unstable[0]


@pytest.mark.parametrize("speed_m_s", [20.0, 8.0])
def test_one_sample_designed_in_keeps_the_step_within_twice_the_target(speed_m_s):
    """The nonlinear rig simulator measuring 10 ms late (its own sub-sample latency model),
    the blocks designed for it: the 10 N m step within 2x the issue's target."""
    settings = load_settings(controller={"kind": "transparent"})
    step = hs.step_case(settings, "transparent", speed_m_s, designed_delay_s=ONE_SAMPLE_S)
    assert step.stable
    assert step.rms_share <= 2 * STEP_RMS_TARGET
    assert step.peak_rad <= 2 * STEP_PEAK_TARGET_RAD
    # and the delay is really there: the same blocks without it designed in do worse
    blind = hs.step_case(settings, "transparent", speed_m_s, delay_samples=1)
    assert blind.rms_share > step.rms_share


# An unknown extra sample (docs/haptic.md, "An unknown extra sample"): the robust tuning
# designs every block for 9 ms more than identified; the rig is anywhere from as late as
# identified to one full sample later, and the blocks are not told which.
UNKNOWN_LATE_SAMPLES = (0.0, 0.25, 0.5, 0.75, 1.0)


def robust_settings(**changes: float):
    return hs.with_controller(
        load_settings(controller={"kind": "transparent"}), **{**ROBUST_TUNING, **changes}
    )


def test_the_robust_tuning_holds_the_whole_grid_up_to_a_sample_later_than_identified():
    """Every one of the 648 points stable at each rig delay from 0 to 10 ms later than
    identified. The margin is what does it: the same tuning designed for the identified delay
    (margin 0) loses points one sample late, and so does the shipped tuning (64)."""
    grid = hs.robustness_grid(
        robust_settings(), "transparent", (20.0, 8.0), delays=UNKNOWN_LATE_SAMPLES
    )
    assert len(grid) == 648 * len(UNKNOWN_LATE_SAMPLES)
    unstable = [p for p in grid if not p.stability.stable]
    assert not unstable, unstable[0]
    for settings in (robust_settings(delay_margin_s=0.0), load_settings()):
        late = hs.robustness_grid(settings, "transparent", (20.0, 8.0), delays=(1.0,))
        assert any(not p.stability.stable for p in late)


@pytest.mark.parametrize("speed_m_s", [20.0, 8.0])
@pytest.mark.parametrize("late_samples", [0, 1])
def test_the_robust_tuning_keeps_the_step_within_twice_the_target(speed_m_s, late_samples):
    """The nonlinear rig as late as identified (0) or one sample later (its own latency
    model: the encoder angle as reported, as the targets are), nobody told: the 10 N m step
    within 2x the issue's target, bounded. (By the bar's true angle the late peak is 10.9
    mrad, as 10.3 with the sample designed in: docs/haptic.md.)"""
    rig = hs.perturbed_rig(latency_s=late_samples * ONE_SAMPLE_S)
    step = hs.step_case(robust_settings(), "transparent", speed_m_s, rig=rig)
    assert step.stable
    assert step.rms_share <= 2 * STEP_RMS_TARGET
    assert step.peak_rad <= 2 * STEP_PEAK_TARGET_RAD


@pytest.mark.parametrize("speed_m_s", [20.0, 8.0])
@pytest.mark.parametrize(
    "tuning, designed_s, late_s",
    [
        ("shipped", 0.0025, 0.0),
        ("shipped", ONE_SAMPLE_S, 0.0),
        ("robust", 0.0, 0.0),
        ("robust", 0.0, ONE_SAMPLE_S),
    ],
)
def test_the_bar_at_rest_stays_still_with_a_late_measurement(speed_m_s, tuning, designed_s, late_s):
    """Hands off, nonlinear rig (static friction, encoder counts, current noise): θ_h
    oscillates < 1 mrad (the issue's rest target) with a delay designed in, and with the
    robust tuning on a rig as late as identified or a sample later. Before the DOB ignored
    innovations within half a count, the disturbance estimate random-walked while friction
    held the bar and this was a 5-26 mrad limit cycle."""
    settings = load_settings(controller={"kind": "transparent"})
    if tuning == "robust":
        settings = robust_settings()
    theta_pp, _ = hs.rest_case(
        settings, "transparent", speed_m_s, designed_delay_s=designed_s, late_s=late_s
    )
    assert theta_pp < 0.001


@pytest.mark.parametrize("speed_m_s", [20.0, 8.0])
def test_the_fast_tuning_meets_the_nominal_step_and_frequency_targets(speed_m_s):
    """The "fast" named tuning on the rig with the shipped constants: the 10 N m step within
    the issue's target (RMS ≤ 5 %, peak ≤ 5 mrad, τ̂ or the true torque to the bike) and
    θ_h/δ within ±1 dB / ±10° to 3 Hz; the price, one sample late nobody told, is the grid."""
    import numpy as np

    settings = hs.with_controller(load_settings(controller={"kind": "transparent"}), **FAST_TUNING)
    for truth in (False, True):
        step = hs.step_case(settings, "transparent", speed_m_s, bike_from_true_torque=truth)
        assert step.stable
        assert step.rms_share <= STEP_RMS_TARGET and step.peak_rad <= STEP_PEAK_TARGET_RAD
    f_hz = np.linspace(0.05, 6.0, 300)
    assert hs.bandwidth_hz(f_hz, hs.bode(settings, "transparent", speed_m_s, f_hz)) >= 3.0
