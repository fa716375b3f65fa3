"""A rig whose measurement is a sample late, with the delay designed in (issue 12's extra
sample; docs/haptic.md, "Delay designed in"). The identified command→measurement delay
(PARAMS.json ``delay_s``) goes into the torque estimators and the transparency controller
alike; oracles: the whole-loop analysis over the issue's grid (cross-checked against the rig
simulator's own latency in tests/test_haptic_analysis.py) and the nonlinear step."""

from __future__ import annotations

import pytest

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
