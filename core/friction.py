"""Dry-friction direction for the rider-torque estimators: ``τ_sp = β_s sign(θ̇_h)`` (eq. 11).

Both estimators (the observer of eq. 18-20 and the direct formula of eq. 17) take the dry
friction as a *known* input. ``sign(θ̇_h)`` is ill-defined where it matters most: near zero
velocity an estimated velocity dithers around zero and a plain ``sign`` chatters between
``±β_s`` (paper, Fig. 5). Here the direction is a three-state machine with a deadband and
hysteresis::

    stuck (0)  --|ω| > ω_on-->  moving (sign ω)  --|ω| < ω_off-->  stuck (0)

and ``ω`` is the *encoder's* mean velocity over the last ``N`` samples,
``(θ_k − θ_{k−N}) / (N dt)``: kinematic evidence of motion that no estimator's friction input
can influence. Deciding on an observer's own velocity closes a loop instead: switching
``τ_sp`` by ``β_s`` moves the velocity estimate by about ``β_s/β'_eq`` = 0.12 rad/s, across
any practical deadband, and the direction chatters.

Why a window of ``N = 3`` samples: under PID hold the bar creeps at a count every few samples,
with the full ``β_s`` acting against the creep; a one-sample difference reads most of those
samples as "no motion". Three samples keep the delay at about one sample and catch the creep
(bench/bench_estimation.py). Default thresholds, for the 40000-count encoder at 100 Hz
(:meth:`FrictionParams.for_encoder`): stuck when no count moved within the window, moving from
3 counts within it.

While stuck the friction torque is whatever holds the handlebar, anywhere in ``[−β_s, β_s]``,
so the estimators feed ``τ_sp = 0`` (the centre of that interval) and report the rider torque
as known only within ``±β_s``: ``stuck=True``, ``band_nm = β_s``. While moving the model's
``β_s sign(θ̇_h)`` is used and the band is 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

STUCK = 0

# One count of the shipped 40000-count encoder per 3-sample window at 100 Hz [rad/s].
_DEFAULT_COUNT_SPEED = 2.0 * math.pi / 40000 / (3 * 0.01)
WINDOW_S = 0.03
"""The motion window as a time (3 samples at 100 Hz): at any rate the detector then
decides on the same velocities and the same time span (issue 13: at 1 kHz a 3-sample window
read a bar moving at 0.09 rad/s as stuck)."""


@dataclass(frozen=True)
class FrictionParams:
    """Dry friction and the encoder motion detector that decides its direction.

    Attributes
    ----------
    beta_s : float
        Dry (Coulomb) friction torque ``β_s`` [N m] (eq. 5).
    omega_on_rad_s : float
        ``ω_on``: window speed above which a stuck handlebar counts as moving [rad/s].
    omega_off_rad_s : float
        ``ω_off`` (< ``ω_on``): window speed below which a moving one counts as stuck [rad/s].
    window_samples : int
        ``N``: the encoder's motion is taken over the last ``N`` samples.
    """

    beta_s: float
    omega_on_rad_s: float = 2.5 * _DEFAULT_COUNT_SPEED  # 0.0131: from 3 counts per window
    omega_off_rad_s: float = 0.5 * _DEFAULT_COUNT_SPEED  # 0.0026: no count in the window
    window_samples: int = 3
    coulomb_pos_nm: float | None = None  # dry friction turning positive; None: beta_s
    coulomb_neg_nm: float | None = None  # turning negative; None: beta_s

    def __post_init__(self) -> None:
        if not (math.isfinite(self.beta_s) and self.beta_s >= 0.0):
            raise ValueError(f"beta_s must be non-negative and finite, got {self.beta_s!r}")
        if not (math.isfinite(self.omega_off_rad_s) and self.omega_off_rad_s >= 0.0):
            raise ValueError(
                f"omega_off_rad_s must be non-negative and finite, got {self.omega_off_rad_s!r}"
            )
        if not (math.isfinite(self.omega_on_rad_s) and self.omega_on_rad_s > self.omega_off_rad_s):
            raise ValueError(
                f"omega_on_rad_s ({self.omega_on_rad_s!r}) must be finite and above "
                f"omega_off_rad_s ({self.omega_off_rad_s!r}): the gap is the hysteresis"
            )
        n = self.window_samples
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"window_samples must be a positive integer, got {n!r}")
        for name in ("coulomb_pos_nm", "coulomb_neg_nm"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be non-negative and finite, got {value!r}")

    @property
    def friction_nm(self) -> tuple[float, float]:
        """``(f₊, f₋)``: dry friction turning positive and negative [N m]."""
        pos = self.beta_s if self.coulomb_pos_nm is None else self.coulomb_pos_nm
        neg = self.beta_s if self.coulomb_neg_nm is None else self.coulomb_neg_nm
        return float(pos), float(neg)

    @classmethod
    def for_encoder(
        cls,
        beta_s: float,
        counts_per_rev: int,
        dt: float,
        *,
        window_samples: int | None = None,
        on_counts: float = 2.5,
        off_counts: float = 0.5,
        coulomb_pos_nm: float | None = None,
        coulomb_neg_nm: float | None = None,
    ) -> FrictionParams:
        """Thresholds in encoder counts per window: moving from ``on_counts``, stuck below
        ``off_counts`` (defaults: 3 counts or more, and none). The window is
        :data:`WINDOW_S` long (``window_samples`` overrides), so the velocity thresholds and
        the time to decide do not depend on the sample rate."""
        if not (counts_per_rev > 0 and math.isfinite(dt) and dt > 0.0):
            raise ValueError("counts_per_rev and dt must be positive")
        if window_samples is None:
            window_samples = max(3, round(WINDOW_S / dt))
        per_count = 2.0 * math.pi / counts_per_rev / (window_samples * dt)
        return cls(
            beta_s=beta_s,
            omega_on_rad_s=on_counts * per_count,
            omega_off_rad_s=off_counts * per_count,
            window_samples=window_samples,
            coulomb_pos_nm=coulomb_pos_nm,
            coulomb_neg_nm=coulomb_neg_nm,
        )


@dataclass(frozen=True)
class FrictionState:
    """Direction over the last sample (-1, +1 moving, 0 stuck) and the last ``N`` angles."""

    direction: int
    recent_angles_rad: tuple[float, ...]


@dataclass(frozen=True)
class FrictionOutput:
    """Friction over the elapsed sample and what it implies for the torque estimate.

    Attributes
    ----------
    tau_sp_nm : float
        ``τ_sp`` fed to the estimator [N m]: ``β_s · direction`` (0 while stuck).
    stuck : bool
        The handlebar is taken as stuck: the friction torque is unknown in ``[−β_s, β_s]``.
    band_nm : float
        Half-width of the interval the rider torque is known in [N m]: ``β_s`` stuck, else 0.
    """

    tau_sp_nm: float
    stuck: bool
    band_nm: float


def next_direction(p: FrictionParams, direction: int, omega_rad_s: float) -> int:
    """New direction (-1, 0 = stuck, +1) given the window velocity ``ω`` [rad/s].

    Notes
    -----
    Stuck → moving when ``|ω| > ω_on``; moving → stuck when ``|ω| < ω_off``; otherwise a
    moving handlebar takes the sign of ``ω`` (a reversal faster than the deadband). A
    non-finite ``ω`` gives stuck.
    """
    speed = abs(omega_rad_s)
    if not math.isfinite(speed):
        return STUCK  # a bad measurement says nothing about the direction
    if direction == STUCK:
        return (1 if omega_rad_s > 0.0 else -1) if speed > p.omega_on_rad_s else STUCK
    if speed < p.omega_off_rad_s:
        return STUCK
    return 1 if omega_rad_s > 0.0 else -1


def friction_output(p: FrictionParams, direction: int) -> FrictionOutput:
    """``τ_sp = β_s · direction`` (eq. 11) and the band it leaves on the rider torque.

    With asymmetric friction: ``f₊`` moving positive, ``−f₋`` negative; stuck, the static
    friction is anywhere in ``[−f₋, f₊]``: its centre ``(f₊ − f₋)/2`` is fed, ±``(f₊ + f₋)/2``
    is the band.
    """
    stuck = direction == STUCK
    pos, neg = p.friction_nm
    moving_tau = pos if direction > 0 else -neg
    tau_sp = 0.5 * (pos - neg) if stuck else moving_tau
    return FrictionOutput(
        tau_sp_nm=tau_sp,
        stuck=stuck,
        band_nm=0.5 * (pos + neg) if stuck else 0.0,
    )


def friction_initial_state(p: FrictionParams, angle_rad: float) -> FrictionState:
    """At rest on ``angle_rad``: stuck, the window filled with that angle."""
    return FrictionState(direction=STUCK, recent_angles_rad=(float(angle_rad),) * p.window_samples)


def friction_step(
    p: FrictionParams, s: FrictionState, angle_rad: float, dt: float
) -> tuple[FrictionState, FrictionOutput]:
    """Take the measured angle of this sample; return the friction over the elapsed sample.

    Notes
    -----
    ``ω = (θ_k − θ_{k−N}) / (N dt)``, ``d_k = next_direction(d_{k−1}, ω)``,
    ``τ_sp = β_s d_k``.
    """
    omega = (angle_rad - s.recent_angles_rad[0]) / (p.window_samples * dt)
    direction = next_direction(p, s.direction, omega)
    state = FrictionState(
        direction=direction, recent_angles_rad=(*s.recent_angles_rad[1:], float(angle_rad))
    )
    return state, friction_output(p, direction)


def replay_directions(p: FrictionParams, angle_rad: np.ndarray, dt: float) -> np.ndarray:
    """:func:`friction_step`'s directions over a whole angle record, from rest on ``angle[0]``.

    Returns
    -------
    ndarray of int, shape (n,)
        The direction at each sample (the hysteresis is sequential; the window is not).
    """
    theta = np.asarray(angle_rad, dtype=float)
    n = p.window_samples
    padded = np.concatenate([np.full(n, theta[0]), theta])
    omega = (padded[n:] - padded[:-n]) / (n * dt)
    out = np.empty(theta.shape, dtype=int)
    direction = STUCK
    for k, w in enumerate(omega.tolist()):
        direction = next_direction(p, direction, w)
        out[k] = direction
    return out
