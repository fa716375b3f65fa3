"""The transparent loop at other loop rates (issue 12, the extra-sample target; docs/haptic.md,
"Loop rate"). Oracles: the sampled plant's own zeros (scipy.signal.ss2tf of the exact ZOH),
and the console's whole-loop analysis over the issue's grid."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from backend.report import haptic as hs
from backend.rigfile import default_plant
from backend.settings import load_settings
from core import haptic_analysis as ha
from core.discretize import zoh
from core.handlebar import U_VOLTAGE, X_THETA


def at_rate(rate_hz: float, horizon: int):
    return load_settings(
        loop={"rate_hz": rate_hz},
        controller={"kind": "transparent", "horizon_samples": horizon},
    )


def sampling_zero(rate_hz: float) -> float:
    """The voltage → angle zero of the ZOH-sampled handlebar farthest from the origin (a
    relative-degree-3 plant sampled fast has one tending to −3.73)."""
    plant = default_plant()
    A, B = plant.nominal_matrices
    Ad, Bd = zoh(A, B, 1.0 / rate_hz)
    C = np.zeros((1, A.shape[0]))
    C[0, X_THETA] = 1.0
    num, _ = signal.ss2tf(Ad, Bd[:, [U_VOLTAGE]], C, np.zeros((1, 1)))
    zeros = np.roots(np.trim_zeros(num[0], "f"))
    return float(np.real(zeros[np.argmax(np.abs(zeros))]))


def test_the_sampling_zero_leaves_the_unit_circle_above_100_hz():
    assert -1.0 < sampling_zero(100.0) < 0.0
    assert sampling_zero(200.0) < -1.0
    assert sampling_zero(500.0) < -2.0


@pytest.mark.parametrize("rate_hz", [200.0, 500.0])
def test_a_one_step_inversion_puts_a_loop_pole_on_the_sampling_zero_and_is_refused(rate_hz):
    """N = 1 inverts the sampled plant in one step: it cancels the zero, so the loop gets a
    pole there (an alternating mode at the Nyquist rate), and the console's check refuses."""
    settings = at_rate(rate_hz, 1)
    loop, ideal = hs.linear_loop(settings, "transparent", 20.0)
    poles = np.linalg.eigvals(loop.M)
    zero = sampling_zero(rate_hz)
    assert np.min(np.abs(poles - zero)) < 1e-3 * abs(zero)
    assert not ha.loop_stability(loop, ideal).stable


def test_at_500_hz_a_three_sample_horizon_holds_the_whole_grid_with_an_extra_sample():
    """The issue's robustness grid (J, β' ±30 %, hands, 20 and 8 m/s) with no and with one
    extra sample of measurement delay (2 ms at 500 Hz): every point stable. At 100 Hz, where
    the extra sample is 10 ms, 64 of 648 are not (bench/results/haptic.md)."""
    grid = hs.robustness_grid(at_rate(500.0, 3), "transparent", (20.0, 8.0), delays=(0, 1))
    assert len(grid) == 2 * 648
    unstable = [p for p in grid if not p.stability.stable]
    assert not unstable, unstable[0]
    shipped = hs.robustness_grid(load_settings(), "transparent", (20.0, 8.0), delays=(1,))
    assert sum(not p.stability.stable for p in shipped) > 0
