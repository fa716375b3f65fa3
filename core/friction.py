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
from dataclasses import dataclass, replace

import numpy as np

STUCK = 0

# One count of the shipped 40000-count encoder [rad], and per 3-sample window at 100 Hz [rad/s].
_DEFAULT_COUNT_RAD = 2.0 * math.pi / 40000
_DEFAULT_COUNT_SPEED = _DEFAULT_COUNT_RAD / (3 * 0.01)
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
    count_rad: float = _DEFAULT_COUNT_RAD  # one encoder count (the stop predictor's unit)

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
        if not (math.isfinite(self.count_rad) and self.count_rad > 0.0):
            raise ValueError(f"count_rad must be positive and finite, got {self.count_rad!r}")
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
            count_rad=2.0 * math.pi / counts_per_rev,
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


# --- What the rider torque does while the bar is stopped -----------------------------------


@dataclass(frozen=True)
class StopPredictor:
    """The rider-torque estimate while the handlebar is stopped, inside the friction band.

    While the bar sticks, angle and current say only that the rider torque is inside the
    band ``[c − b, c + b]`` around the torque that holds the bar (``c``: the observer's
    equilibrium torque, ``b = (f₊ + f₋)/2``). The filter, fed the band's centre as friction,
    relaxes to ``c``. What the torque does inside the band depends on what stopped the bar:

    * **the drive is commanding** (``|u| > idle_voltage_v``): a controller holds the bar and
      the balance follows the drive: the filter's estimate (the centre) is reported;
    * **the drive is idle, and was idle for ``idle_settle_s`` before the last count**: only
      the rider moves the bar, and it stops because the rider's torque is on its way through
      the band, a reversal (a 3 Hz, 5 N m sine crosses ±1.7 N m in about 40 ms, about the
      detector's 30 ms window). From the last encoder count on, the estimate continues the
      filter's least-squares trend over ``trend_window_s`` before that count, clipped to
      the band;
    * **the drive is idle but was commanding shortly before the count** (a PWM edge against
      a gripping hand): the bar was moved by the drive and stopped against the rider, whose
      torque is what it was: the estimate at the last count is held, clipped to the band.

    "Stopped" is decided sooner than the friction detector's "stuck" (which alone sets the
    filter's friction input and the band): no count for ``gap_factor`` times the last
    interval between counts, and at least ``gap_min_s``. The prediction is an output only:
    the filter runs on as before, so nothing feeds back into it or into the detector.

    Attributes
    ----------
    gap_factor : float
        Stopped after this many of the last count interval without a count.
    gap_min_s : float
        ... and at least this long [s].
    trend_window_s : float
        The slope of the estimate is fitted over this window before the last count [s].
    idle_voltage_v : float
        The drive is idle while the held voltage is within ±this [V].
    idle_settle_s : float
        The trend is continued only when the drive had been idle this long at the last
        count; a shorter idle time holds the estimate instead [s].
    """

    gap_factor: float = 2.0
    gap_min_s: float = 0.01
    trend_window_s: float = 0.02
    idle_voltage_v: float = 0.05
    idle_settle_s: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "gap_factor",
            "gap_min_s",
            "trend_window_s",
            "idle_voltage_v",
            "idle_settle_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be non-negative and finite, got {value!r}")
        if self.gap_factor < 1.0:
            raise ValueError(f"gap_factor must be at least 1, got {self.gap_factor!r}")

    def trend_samples(self, dt: float) -> int:
        """``M``: samples in the trend window (at least 2, so a slope exists)."""
        return max(2, round(self.trend_window_s / dt))

    def gap_min_samples(self, dt: float) -> int:
        """``gap_min_s`` in samples (at least one)."""
        return max(1, math.ceil(self.gap_min_s / dt - 1e-9))

    def settle_samples(self, dt: float) -> int:
        """``idle_settle_s`` in samples: idle this many samples, the drive has settled."""
        return math.ceil(self.idle_settle_s / dt - 1e-9)


@dataclass(frozen=True)
class StopPredictorState:
    """Samples since the last encoder count, the interval before it, and the estimate then.

    Attributes
    ----------
    count_angle_rad : float
        The angle at the last count (a count: a move of at least half a count from it).
    since_count : int
        Samples since that count.
    last_interval : int
        Samples between the last two counts (0: none seen yet).
    idle_samples : int
        Consecutive samples, up to this one, with the drive idle.
    anchor_torque_nm : float or None
        The estimate at the last count (None before the first: at start-up nothing is known
        of the torque and the filter's estimate is reported).
    anchor_slope_nm_per_s : float
        Its trend then (0: held).
    recent : tuple of float
        The filter's estimate over the last ``M + 1`` samples, oldest first, for the trend.
    """

    count_angle_rad: float
    since_count: int
    last_interval: int
    idle_samples: int
    anchor_torque_nm: float | None
    anchor_slope_nm_per_s: float
    recent: tuple[float, ...]


def stop_predictor_initial_state(
    p: StopPredictor, angle_rad: float, torque_nm: float, dt: float
) -> StopPredictorState:
    """At rest on ``angle_rad`` with estimate ``torque_nm``: no count seen yet, no anchor,
    and the drive idle for ``idle_settle_s`` (an estimator starts with the drive off: the
    voltage before the first sample is taken as 0)."""
    return StopPredictorState(
        count_angle_rad=float(angle_rad),
        since_count=0,
        last_interval=0,
        idle_samples=p.settle_samples(dt),
        anchor_torque_nm=None,
        anchor_slope_nm_per_s=0.0,
        recent=(float(torque_nm),) * (p.trend_samples(dt) + 1),
    )


def _slope(values: np.ndarray, dt: float) -> float:
    """Least-squares slope of equally spaced samples [per s]."""
    centred = np.arange(values.size) - 0.5 * (values.size - 1)
    return float(centred @ values / (centred @ centred) / dt)


def stop_predictor_step(
    p: StopPredictor,
    s: StopPredictorState,
    *,
    count_rad: float,
    angle_rad: float,
    filtered_nm: float,
    centre_nm: float,
    half_band_nm: float,
    stuck: bool,
    voltage_v: float,
    dt: float,
) -> tuple[StopPredictorState, float]:
    """Take this sample's angle, held voltage and the filter's estimate; return the estimate
    to report.

    Notes
    -----
    A count (``|θ − θ_count| ≥ count/2``) re-anchors: ``τ_a = τ̂_filter`` and ``r`` = its
    least-squares slope over the last ``M + 1`` samples if the drive has been idle for
    ``idle_settle_s``, else 0; the filter's estimate is reported. Otherwise, when the
    detector says stuck or no count came for ``max(gap_factor · interval, gap_min_s)``, and
    the drive is idle, the report is ``clip(τ_a + r (t − t_a), c − b, c + b)``. Before the
    first count, or with the drive commanding, the filter's estimate. Non-finite inputs give
    a NaN estimate and leave the state as it was (the caller re-initializes).
    """
    inputs = (angle_rad, filtered_nm, centre_nm, half_band_nm, voltage_v)
    if not all(math.isfinite(v) for v in inputs):
        return s, math.nan
    recent = (*s.recent[1:], float(filtered_nm))
    idle = abs(voltage_v) <= p.idle_voltage_v
    idle_samples = s.idle_samples + 1 if idle else 0
    if abs(angle_rad - s.count_angle_rad) >= 0.5 * count_rad:
        settled = idle_samples >= p.settle_samples(dt)
        state = StopPredictorState(
            count_angle_rad=float(angle_rad),
            since_count=0,
            last_interval=s.since_count + 1,
            idle_samples=idle_samples,
            anchor_torque_nm=float(filtered_nm),
            anchor_slope_nm_per_s=_slope(np.array(recent), dt) if settled else 0.0,
            recent=recent,
        )
        return state, float(filtered_nm)
    since = s.since_count + 1
    state = replace(s, since_count=since, idle_samples=idle_samples, recent=recent)
    stopped = stuck or (
        s.last_interval > 0 and since >= max(p.gap_factor * s.last_interval, p.gap_min_samples(dt))
    )
    if not stopped or not idle or s.anchor_torque_nm is None:
        return state, float(filtered_nm)
    predicted = s.anchor_torque_nm + s.anchor_slope_nm_per_s * since * dt
    return state, float(min(max(predicted, centre_nm - half_band_nm), centre_nm + half_band_nm))
