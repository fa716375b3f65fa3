"""Analysis of the Sharp (1971) model: named modes, mode tracking, stability speeds, yaw zeros.

Pure functions of :class:`core.sharp.SharpParams` and the forward speed; nothing here runs in
the control loop.

Mode names
----------
The eight eigenvalues of eq. (1) are named at the reference speed
``REFERENCE_SPEED_M_S`` (20 m/s, the paper's speed), where the standard machine shows two
oscillatory pairs and four real roots, and the names are then carried to any other speed by
*continuity* (small speed steps, each eigenvalue matched to the nearest prediction), never by
sorting by size. At the reference speed:

* ``wobble``  the oscillatory pair of highest frequency (front frame shimmy, ~9 Hz);
* ``weave``   the other oscillatory pair (roll-yaw-steer, 0.3-3.5 Hz);
* ``capsize`` the real root nearest zero (slow roll divergence or convergence);
* ``steer``   the fastest real root (steer with the front tyre lag and the damper);
* ``tyre lag`` the two remaining real roots: rear tyre relaxation with sideslip; below about
  17 m/s they merge into a lightly damped pair near 41 rad/s (the machine swaying on its tyres'
  lateral compliance);
* ``yaw/heading`` the zero root of the appended yaw angle ``ψ`` (a heading changes nothing).

These rules target Sharp-like machines; another machine at the reference speed may need other
names (the rules still name every root, with extra pairs called ``oscillatory``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import eigvals, hessenberg, matrix_balance
from scipy.optimize import brentq, linear_sum_assignment

from core.sharp import N_DYNAMIC, N_STATES, PSI, SharpParams, continuous_model

REFERENCE_SPEED_M_S = 20.0
MODE_ORDER = ("capsize", "weave", "wobble", "steer", "tyre lag", "oscillatory", "yaw/heading")
_MAX_STEP_M_S = 0.25  # tracking step, also at most 2 % of the speed
_REL_STEP = 0.02


@dataclass(frozen=True)
class Mode:
    """One eigenvalue ``λ`` [1/s] of the linear model and the name of its mode."""

    name: str
    eigenvalue: complex

    @property
    def real(self) -> float:
        """Growth rate [1/s]: negative decays."""
        return float(self.eigenvalue.real)

    @property
    def imag(self) -> float:
        """Damped angular frequency [rad/s] (signed; conjugates come in pairs)."""
        return float(self.eigenvalue.imag)

    @property
    def frequency_hz(self) -> float:
        """Damped frequency ``|Im λ| / 2π`` [Hz]."""
        return abs(self.imag) / (2.0 * math.pi)

    @property
    def damping_ratio(self) -> float:
        """``ζ = -Re λ / |λ|``; ``nan`` for the zero root."""
        magnitude = abs(self.eigenvalue)
        return -self.real / magnitude if magnitude > 0.0 else math.nan

    @property
    def stable(self) -> bool | None:
        """``True`` if decaying, ``False`` if growing, ``None`` for a zero root (neutral)."""
        if self.eigenvalue == 0:
            return None
        return self.real < 0.0


def dynamic_eigenvalues(p: SharpParams, speed_m_s: float) -> np.ndarray:
    """The eight eigenvalues of eq. (1) at one speed [1/s], unordered."""
    A, _ = continuous_model(p, speed_m_s)
    return np.linalg.eigvals(A[:N_DYNAMIC, :N_DYNAMIC])


def _reference_names(lams: np.ndarray) -> list[str]:
    names = [""] * len(lams)
    tol = 1e-9 * max(1.0, float(np.max(np.abs(lams))))
    pairs = sorted((i for i, lam in enumerate(lams) if lam.imag > tol), key=lambda i: -lams[i].imag)
    reals = sorted(
        (i for i, lam in enumerate(lams) if abs(lam.imag) <= tol), key=lambda i: abs(lams[i])
    )
    pair_names = ["wobble", "weave"] + ["oscillatory"] * max(0, len(pairs) - 2)
    for i, name in zip(pairs, pair_names, strict=True):
        names[i] = name
        partner = int(np.argmin(np.abs(lams - np.conj(lams[i]))))
        names[partner] = name
    for rank, i in enumerate(reals):
        if rank == 0:
            names[i] = "capsize"
        elif rank == len(reals) - 1:
            names[i] = "steer"
        else:
            names[i] = "tyre lag"
    return names


def _match(prediction: np.ndarray, current: np.ndarray) -> np.ndarray:
    """``current`` reordered so that entry i continues ``prediction[i]``."""
    cost = np.abs(prediction[:, None] - current[None, :])
    _, cols = linear_sum_assignment(cost)
    return current[cols]


def _track(p: SharpParams, start_speed: float, start: np.ndarray, end_speed: float) -> np.ndarray:
    """Carry the ordered eigenvalues ``start`` (at ``start_speed``) to ``end_speed``."""
    u, lam, prev_u, prev_lam = start_speed, start, None, None
    while u != end_speed:
        h = min(_MAX_STEP_M_S, _REL_STEP * u)
        nxt = end_speed if abs(end_speed - u) <= h else u + math.copysign(h, end_speed - u)
        # Linear extrapolation sharpens the match where two roots pass close by.
        if prev_lam is None or prev_u is None:
            prediction = lam
        else:
            prediction = lam + (lam - prev_lam) * (nxt - u) / (u - prev_u)
        prev_u, prev_lam = u, lam
        lam = _match(prediction, dynamic_eigenvalues(p, nxt))
        u = nxt
    return lam


def _reference(p: SharpParams) -> tuple[np.ndarray, list[str]]:
    lams = dynamic_eigenvalues(p, REFERENCE_SPEED_M_S)
    return lams, _reference_names(lams)


def track_modes(p: SharpParams, speeds_m_s: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]]:
    """Eigenvalues over a range of speeds, each column one mode followed by continuity.

    Parameters
    ----------
    p : SharpParams
    speeds_m_s : array_like
        Positive speeds [m/s], any order.

    Returns
    -------
    eigenvalues : ndarray, shape (len(speeds), 8), complex
        Row i holds the eight roots at ``speeds_m_s[i]``; column j is the same mode at every
        speed.
    names : tuple of str
        The mode name of each column.
    """
    speeds = np.asarray(speeds_m_s, dtype=float).ravel()
    if speeds.size == 0 or not np.all(np.isfinite(speeds)) or np.any(speeds <= 0.0):
        raise ValueError("speeds must be a non-empty array of positive finite m/s")
    ref, names = _reference(p)
    out = np.empty((speeds.size, N_DYNAMIC), dtype=complex)
    order = np.argsort(speeds)
    up = [i for i in order if speeds[i] >= REFERENCE_SPEED_M_S]
    down = [i for i in order[::-1] if speeds[i] < REFERENCE_SPEED_M_S]
    for chain in (up, down):
        u, lam = REFERENCE_SPEED_M_S, ref
        for i in chain:
            lam = _track(p, u, lam, float(speeds[i]))
            u = float(speeds[i])
            out[i] = lam
    return out, tuple(names)


def _sort_key(mode: Mode) -> tuple[int, float, float]:
    return (MODE_ORDER.index(mode.name), -mode.imag, -mode.real)


def named_modes(p: SharpParams, speed_m_s: float) -> tuple[Mode, ...]:
    """All nine eigenvalues at one speed with their mode names (see the module docstring).

    Sorted by mode (``MODE_ORDER``), the positive-frequency member of a pair first; the last
    entry is the zero root of the yaw angle, ``yaw/heading``.
    """
    lams, names = track_modes(p, np.array([speed_m_s]))
    modes = [Mode(name, complex(lam)) for name, lam in zip(names, lams[0], strict=True)]
    modes.append(Mode("yaw/heading", 0j))
    return tuple(sorted(modes, key=_sort_key))


def _mode_growth(lams: np.ndarray, names: tuple[str, ...], mode: str) -> float:
    return max(float(lam.real) for lam, name in zip(lams, names, strict=True) if name == mode)


def stability_changes(
    p: SharpParams, speed_min_m_s: float = 0.5, speed_max_m_s: float = 60.0
) -> dict[str, tuple[float, ...]]:
    """Speeds [m/s] at which each mode's growth rate crosses zero, per mode name.

    The tracked growth rate (largest real part among the mode's roots) is sampled on a grid
    of at most ``0.25`` m/s and every sign change is refined by Brent's method on the root
    followed by continuity from the grid point below.
    """
    if not (0.0 < speed_min_m_s < speed_max_m_s and math.isfinite(speed_max_m_s)):
        raise ValueError("need 0 < speed_min_m_s < speed_max_m_s < inf")
    n = max(2, math.ceil((speed_max_m_s - speed_min_m_s) / _MAX_STEP_M_S) + 1)
    grid = np.linspace(speed_min_m_s, speed_max_m_s, n)
    lams, names = track_modes(p, grid)
    changes: dict[str, list[float]] = {name: [] for name in dict.fromkeys(names)}
    for mode in changes:
        growth = np.array([_mode_growth(row, names, mode) for row in lams])
        for i in np.flatnonzero(np.sign(growth[:-1]) * np.sign(growth[1:]) < 0.0):
            lo, hi, base = float(grid[i]), float(grid[i + 1]), lams[i]

            def growth_at(
                u: float, lo: float = lo, base: np.ndarray = base, mode: str = mode
            ) -> float:
                return _mode_growth(_track(p, lo, base, u), names, mode)

            changes[mode].append(brentq(growth_at, lo, hi, xtol=1e-10, rtol=1e-12))
    return {mode: tuple(speeds) for mode, speeds in changes.items()}


def stable_speed_ranges(
    p: SharpParams, speed_min_m_s: float = 0.5, speed_max_m_s: float = 60.0
) -> list[tuple[float, float]]:
    """Speed intervals [m/s] within the given range where every root has ``Re λ < 0``."""
    edges = sorted(
        {speed_min_m_s, speed_max_m_s}
        | {
            u
            for speeds in stability_changes(p, speed_min_m_s, speed_max_m_s).values()
            for u in speeds
        }
    )
    ranges: list[tuple[float, float]] = []
    for lo, hi in itertools.pairwise(edges):
        if np.all(dynamic_eigenvalues(p, 0.5 * (lo + hi)).real < 0.0):
            if ranges and ranges[-1][1] == lo:
                ranges[-1] = (ranges[-1][0], hi)
            else:
                ranges.append((lo, hi))
    return ranges


def _staircase(
    A: np.ndarray, b: np.ndarray, c: np.ndarray, tol: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Controllable part of a SISO system by an orthogonal Hessenberg staircase."""
    n = A.shape[0]
    beta = np.linalg.norm(b)
    if beta == 0.0:
        return A[:0, :0], b[:0], c[:, :0]
    # Householder reflector taking b to ±|b| e1; Hessenberg reduction then keeps e1 fixed.
    v = b[:, 0].copy()
    v[0] += math.copysign(beta, v[0] if v[0] != 0 else 1.0)
    Q0 = np.eye(n) - 2.0 * np.outer(v, v) / (v @ v)
    H, Q = hessenberg(Q0.T @ A @ Q0, calc_q=True)
    T = Q0 @ Q
    b2 = T.T @ b
    c2 = c @ T
    scale = max(float(np.linalg.norm(A)), 1.0)
    k = n
    for i in range(1, n):
        if abs(H[i, i - 1]) <= tol * scale:
            k = i
            break
    return H[:k, :k], b2[:k], c2[:, :k]


def minimal_realization(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, tol: float = 1e-10
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimal realization of a single-input single-output system ``(A, B, C)``.

    Notes
    -----
    The state is first balanced (diagonal similarity, so tyre forces in N and angles in rad
    weigh alike), then the uncontrollable part is removed by an orthogonal staircase
    (Householder on ``B``, then Hessenberg reduction: the first negligible subdiagonal entry
    ends the controllable subspace), then the unobservable part by the same on the dual.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float).reshape(-1, 1)
    C = np.asarray(C, dtype=float).reshape(1, -1)
    _, (scale, _) = matrix_balance(A, permute=False, separate=True)
    A = A * scale[None, :] / scale[:, None]
    B = B / scale[:, None]
    C = C * scale[None, :]
    Ac, Bc, Cc = _staircase(A, B, C, tol)
    Ao, Co_t, Bo_t = _staircase(Ac.T, Cc.T, Bc.T, tol)
    return Ao.T, Bo_t.T, Co_t.T


def first_markov_parameter(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, rtol: float = 1e-9
) -> tuple[int, float]:
    """First nonzero Markov parameter ``C A^(r-1) B`` and the relative degree ``r``.

    For a transfer function ``(b_0 s^(n-r) + ...) / (s^n + ...)`` this is ``b_0``; for a unit
    step input it is the initial value of the ``r``-th derivative of the output.
    """
    A = np.asarray(A, dtype=float)
    x = np.asarray(B, dtype=float).reshape(-1)
    C = np.asarray(C, dtype=float).reshape(-1)
    scale = np.linalg.norm(C) * np.linalg.norm(x)
    normA = max(float(np.linalg.norm(A)), 1.0)
    for r in range(1, A.shape[0] + 1):
        value = float(C @ x)
        if abs(value) > rtol * scale:
            return r, value
        x = A @ x
        scale *= normA
    raise ValueError("the transfer function is identically zero")


def _yaw_system(p: SharpParams, speed_m_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    A, B = continuous_model(p, speed_m_s)
    C = np.zeros((1, N_STATES))
    C[0, PSI] = 1.0
    return A, B, C


def yaw_initial_accel_per_nm(p: SharpParams) -> float:
    """Initial yaw acceleration per unit rider torque [rad/s² per N m].

    The first nonzero Markov parameter of torque→yaw angle (relative degree 2, independent of
    speed): the paper's leading numerator coefficient, printed as -0.055 (eq. after Fig. 3).
    Negative: the rider's torque on the handlebar yaws the rear frame the other way.
    """
    r, value = first_markov_parameter(*_yaw_system(p, REFERENCE_SPEED_M_S))
    if r != 2:
        raise ArithmeticError(f"torque→yaw relative degree {r}, expected 2")
    return value


def yaw_zeros(p: SharpParams, speed_m_s: float) -> np.ndarray:
    """Zeros of the minimal torque→yaw-angle transfer function [1/s], by increasing real part.

    Notes
    -----
    Finite generalized eigenvalues of the Rosenbrock pencil ``([[A, B], [C, 0]], diag(I, 0))``
    of the minimal realization; a SISO system of order ``n`` and relative degree ``r`` has
    ``n - r`` of them.
    """
    Am, Bm, Cm = minimal_realization(*_yaw_system(p, speed_m_s))
    n = Am.shape[0]
    r, _ = first_markov_parameter(Am, Bm, Cm)
    S = np.block([[Am, Bm], [Cm, np.zeros((1, 1))]])
    E = np.zeros((n + 1, n + 1))
    E[:n, :n] = np.eye(n)
    z = eigvals(S, E)
    z = z[np.isfinite(z)]
    z = z[np.argsort(np.abs(z))][: n - r]  # the rest are the pencil's infinite roots
    return _tidy_roots(z)


def _tidy_roots(z: np.ndarray) -> np.ndarray:
    """Real roots made exactly real, pairs exactly conjugate; by real part, +imag first."""
    tol = 1e-9 * np.maximum(np.abs(z), 1.0)
    real = np.sort(z[np.abs(z.imag) <= tol].real)
    upper = z[z.imag > tol]
    upper = upper[np.argsort(upper.real)]
    out = [complex(x) for x in real]
    for w in upper:
        out += [complex(w), complex(w).conjugate()]
    return np.array(sorted(out, key=lambda w: (w.real, -w.imag)), dtype=complex)


def yaw_transfer_function(p: SharpParams, speed_m_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Minimal ``ψ(s)/τ(s)`` [rad per N m] as ``(num, den)``, highest power first, monic den.

    ``num = b_0 Π (s - z_i)`` with ``b_0`` the first Markov parameter and ``z_i`` the zeros of
    :func:`yaw_zeros`; ``den`` has the eigenvalues of the minimal realization as roots.
    """
    Am, Bm, Cm = minimal_realization(*_yaw_system(p, speed_m_s))
    _, b0 = first_markov_parameter(Am, Bm, Cm)
    num = b0 * np.real(np.poly(yaw_zeros(p, speed_m_s)))
    poles = np.linalg.eigvals(Am)
    poles[np.abs(poles) <= 1e-9 * np.linalg.norm(Am)] = 0.0  # ψ's integrator, exactly
    den = np.real(np.poly(_tidy_roots(poles)))
    return num, den
