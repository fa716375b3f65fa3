"""Exact zero-order-hold discretization, shared by every linear block."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretization of ``x' = A x + B u`` over one sample ``dt``.

    Notes
    -----
    Uses the block-matrix exponential ``expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]]``,
    which is exact for inputs held constant over the sample and needs no inverse of ``A``
    (``A`` is singular here: the angle integrates the velocity).
    """
    if dt <= 0.0 or not np.isfinite(dt):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float)
    if B.ndim == 1:
        B = B.reshape(-1, 1)
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * dt)
    return E[:n, :n], E[:n, n:]


def delay_split(delay_s: float, dt: float) -> tuple[int, float]:
    """``d = m dt + f dt``: the whole samples ``m`` and the fraction ``f`` in ``[0, 1)`` of a
    delay (a fraction below 1e-9 is 0: a whole number of samples stays whole)."""
    whole = int(np.floor(delay_s / dt + 1e-12))
    fraction = max(delay_s / dt - whole, 0.0)
    return whole, 0.0 if fraction < 1e-9 else fraction


def delayed_hold(
    A: np.ndarray, B: np.ndarray, dt: float, fraction: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(B_early, B_late)``: over one sample, an input held per sample and delayed by a
    fraction ``f`` of it is the older value for ``f dt``, then the newer one, so (exact)
    ``x⁺ = Ad x + B_early u_older + B_late u_newer`` with ``B_early = Φ((1−f)dt) Γ(f dt)``,
    ``B_late = Γ((1−f)dt)``; ``f = 0``: ``(0, Bd)``."""
    if fraction == 0.0:
        _, Bd = zoh(A, B, dt)
        return np.zeros_like(Bd), Bd
    _, gamma_part = zoh(A, B, fraction * dt)
    phi_rest, gamma_rest = zoh(A, B, (1.0 - fraction) * dt)
    return phi_rest @ gamma_part, gamma_rest
