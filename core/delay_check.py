"""Which sample of voltage the measured current follows: a live check of the identified delay.

Every block (torque estimators, transparency controller) is designed for the identified
command→measurement delay ``d`` (PARAMS.json ``delay_s``). A rig can be later than that: a
drive that builds its frame a period earlier, a CAN interface with more latency, a frame that
comes after the console's read. The transparent loop is not stable with every such sample
(issue 12's "one extra sample"), so the console must know when it happens, before the bar
oscillates.

The current tells it. The armature's time constant ``τ_e = L/R`` (1 ms) is much shorter than a
period (10 ms), so the current measured at ``t_k − d`` is, to ``e^{−dt/τ_e}``, the steady state
of the voltage active at that instant (eq. 2 with ``L di/dt ≈ 0``):

    R i(t_k − d) + k_e N_1 θ̇(t_k − d) = ũ_k(d),
    ũ_k(d) = (1 − w) u_{k−1−m} + w u_{k−2−m},   d = (m + f) dt,   w = e^{−(1−f) dt/τ_e}

(``u_j`` is the voltage applied over ``[t_j, t_{j+1})``; ``w`` is what is left of the previous
voltage's transient at the measurement instant). For the identified ``d`` and for ``d ± dt``,
``d + 2 dt`` the check correlates the changes ``Δy_k`` of ``y_k = R i_k + k_e N_1 θ̇_k`` (θ̇
from the measured angles) with ``Δũ_k(d_c)``, over an exponentially forgotten window. The
candidate the current follows correlates ≈ 1; a sample off, much less, as soon as the voltage
moves from sample to sample (a loop going unstable makes it move). Differences and a
normalized correlation make the verdict blind to a current sensor's offset and gain and to an
error in ``R``. Which delays *within* a sample the rig has it cannot tell (the current settles
in 3 τ_e): it judges whole samples.

Pure: an explicit state and a ``step``; the runtime (backend/control/runtime.py) decides what a
mismatch does (docs/haptic.md, "A live check of the delay").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from core.handlebar import HandlebarParams

__all__ = [
    "CANDIDATE_OFFSETS",
    "DelayCheckParams",
    "DelayCheckState",
    "DelayVerdict",
    "delay_check_initial",
    "delay_check_params",
    "delay_check_skip",
    "delay_check_step",
    "seen_voltage_v",
]

CANDIDATE_OFFSETS: tuple[int, ...] = (-1, 0, 1, 2)
"""Whole samples from the identified delay that the check tells apart (0: as identified)."""


@dataclass(frozen=True)
class DelayCheckParams:
    """``R``, ``k_e N_1`` and ``τ_e`` of the design's plant; ``delay_s`` the identified ``d``."""

    dt: float  # loop period [s]
    R: float  # armature resistance [Ω]
    back_emf_v_s_per_rad: float  # k_e N_1, at the bar [V s/rad]
    electrical_time_constant_s: float  # τ_e = L/R [s]
    delay_s: float  # identified command→measurement delay d [s]
    window_s: float = 0.1  # forgetting time constant of the correlation sums [s]
    min_excitation_v: float = 0.05  # RMS of Δũ below which nothing is judged [V]
    min_correlation: float = 0.95  # the candidate the current follows must correlate this well
    min_advantage: float = 0.05  # ... and this much better than the identified delay
    confirm_samples: int = 10  # consecutive samples of the same mismatch before it is confirmed

    def __post_init__(self) -> None:
        for name in ("dt", "R", "electrical_time_constant_s", "window_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0.0):
            raise ValueError(f"delay_s must be finite and >= 0, got {self.delay_s!r}")
        if not (math.isfinite(self.back_emf_v_s_per_rad) and self.back_emf_v_s_per_rad >= 0.0):
            raise ValueError(f"back_emf_v_s_per_rad must be >= 0, got {self.back_emf_v_s_per_rad}")
        if not 0.0 < self.min_correlation <= 1.0:
            raise ValueError(f"min_correlation must be in (0, 1], got {self.min_correlation!r}")
        if not (self.min_excitation_v >= 0.0 and self.min_advantage >= 0.0):
            raise ValueError("min_excitation_v and min_advantage must be >= 0")
        if self.confirm_samples < 1:
            raise ValueError(f"confirm_samples must be >= 1, got {self.confirm_samples!r}")

    @property
    def offsets(self) -> tuple[int, ...]:
        """The candidate offsets [samples] whose delay ``d + j dt`` is not negative."""
        return tuple(j for j in CANDIDATE_OFFSETS if self.delay_s + j * self.dt >= -1e-12)

    @property
    def forgetting(self) -> float:
        return math.exp(-self.dt / self.window_s)

    @property
    def window_samples(self) -> int:
        return max(3, round(self.window_s / self.dt))

    @property
    def history_length(self) -> int:
        """Voltages kept: enough for the latest candidate's previous voltage."""
        latest = self.delay_s + max(self.offsets) * self.dt
        return math.floor(latest / self.dt + 1e-9) + 2

    def candidate_delay_s(self, offset: int) -> float:
        return max(0.0, self.delay_s + offset * self.dt)


def delay_check_params(plant: HandlebarParams, dt: float, delay_s: float) -> DelayCheckParams:
    """The check for ``plant`` (its R, k_e N_1, L/R) at period ``dt`` and identified delay."""
    return DelayCheckParams(
        dt=dt,
        R=plant.R,
        back_emf_v_s_per_rad=plant.k_e * plant.N_1,
        electrical_time_constant_s=plant.electrical_time_constant_s,
        delay_s=delay_s,
    )


@dataclass(frozen=True)
class DelayCheckState:
    voltages_v: tuple[float, ...]  # u_{k−1}, u_{k−2}, ... applied, newest first
    angles_rad: tuple[float, ...]  # the last measured angles, newest first (≤ 3)
    y_prev: float | None  # R i + k_e N_1 θ̇ of the previous sample
    u_prev: tuple[float, ...] | None  # ũ of each candidate at the previous sample
    s_yy: float
    s_uu: tuple[float, ...]
    s_yu: tuple[float, ...]
    s_w: float  # the forgotten count of samples (for the RMS)
    n: int  # samples in the sums since the start
    mismatch_offset: int  # the offset of the running mismatch (0: none)
    mismatch_samples: int  # consecutive samples of it


@dataclass(frozen=True)
class DelayVerdict:
    judged: bool  # enough samples and excitation to tell the candidates apart
    excitation_v: float  # RMS of Δũ at the identified delay over the window
    correlations: tuple[float, ...]  # per candidate of ``offsets``
    offsets: tuple[int, ...]
    best_offset: int  # the candidate that correlates best (0 while not judged)
    mismatch: bool  # this sample: another candidate fits clearly better than the identified
    confirmed: bool  # the same mismatch for ``confirm_samples`` samples
    measured_delay_s: float  # the best candidate's delay [s]

    def correlation(self, offset: int) -> float:
        return self.correlations[self.offsets.index(offset)]


def delay_check_initial(p: DelayCheckParams) -> DelayCheckState:
    m = len(p.offsets)
    return DelayCheckState(
        voltages_v=(),
        angles_rad=(),
        y_prev=None,
        u_prev=None,
        s_yy=0.0,
        s_uu=(0.0,) * m,
        s_yu=(0.0,) * m,
        s_w=0.0,
        n=0,
        mismatch_offset=0,
        mismatch_samples=0,
    )


def seen_voltage_v(p: DelayCheckParams, voltages: tuple[float, ...], delay_s: float) -> float:
    """ũ(d): the voltage the current at ``t_k − d`` has settled to (module docstring)."""
    m = math.floor(delay_s / p.dt + 1e-9)
    f = delay_s / p.dt - m
    w = math.exp(-(1.0 - f) * p.dt / p.electrical_time_constant_s)
    return (1.0 - w) * voltages[m] + w * voltages[m + 1]


def delay_check_skip(p: DelayCheckParams, s: DelayCheckState, voltage_v: float) -> DelayCheckState:
    """A tick without a new measurement: the voltage applied is still history, but no
    difference is taken across the gap."""
    hist = (voltage_v, *s.voltages_v)[: p.history_length]
    return replace(s, voltages_v=hist, angles_rad=(), y_prev=None, u_prev=None)


def delay_check_step(
    p: DelayCheckParams,
    s: DelayCheckState,
    voltage_v: float,
    angle_rad: float,
    current_a: float,
) -> tuple[DelayCheckState, DelayVerdict]:
    """One new measurement (``angle_rad``, ``current_a`` at tick ``k``) and ``voltage_v``, the
    voltage applied over the period that ended at that tick (``u_{k−1}``)."""
    offsets = p.offsets
    hist = (voltage_v, *s.voltages_v)[: p.history_length]
    angles = (angle_rad, *s.angles_rad)[:3]
    y: float | None = None
    seen: tuple[float, ...] | None = None
    s_yy, s_uu, s_yu, s_w, n = s.s_yy, s.s_uu, s.s_yu, s.s_w, s.n
    if len(hist) == p.history_length and len(angles) == 3:
        # θ̇ at the measurement instant: the second-order backward difference
        omega = (1.5 * angles[0] - 2.0 * angles[1] + 0.5 * angles[2]) / p.dt
        y = p.R * current_a + p.back_emf_v_s_per_rad * omega
        seen = tuple(seen_voltage_v(p, hist, p.candidate_delay_s(j)) for j in offsets)
        if s.y_prev is not None and s.u_prev is not None:
            lam = p.forgetting
            dy = y - s.y_prev
            du = tuple(a - b for a, b in zip(seen, s.u_prev, strict=True))
            s_yy = lam * s_yy + dy * dy
            s_uu = tuple(lam * a + d * d for a, d in zip(s_uu, du, strict=True))
            s_yu = tuple(lam * a + dy * d for a, d in zip(s_yu, du, strict=True))
            s_w = lam * s_w + 1.0
            n += 1
    correlations = tuple(
        (c / math.sqrt(s_yy * uu)) if s_yy > 0.0 and uu > 0.0 else 0.0
        for c, uu in zip(s_yu, s_uu, strict=True)
    )
    identified = offsets.index(0)
    excitation = math.sqrt(s_uu[identified] / s_w) if s_w > 0.0 else 0.0
    judged = n >= p.window_samples and excitation >= p.min_excitation_v
    best = max(range(len(offsets)), key=lambda c: correlations[c]) if judged else identified
    mismatch = (
        judged
        and best != identified
        and correlations[best] >= p.min_correlation
        and correlations[best] - correlations[identified] >= p.min_advantage
    )
    best_offset = offsets[best]
    if mismatch:
        same = s.mismatch_offset == best_offset
        run = s.mismatch_samples + 1 if same else 1
        mismatch_offset = best_offset
    else:
        run, mismatch_offset = 0, 0
    state = DelayCheckState(
        voltages_v=hist,
        angles_rad=angles,
        y_prev=y,
        u_prev=seen,
        s_yy=s_yy,
        s_uu=s_uu,
        s_yu=s_yu,
        s_w=s_w,
        n=n,
        mismatch_offset=mismatch_offset,
        mismatch_samples=run,
    )
    verdict = DelayVerdict(
        judged=judged,
        excitation_v=excitation,
        correlations=correlations,
        offsets=offsets,
        best_offset=best_offset,
        mismatch=mismatch,
        confirmed=mismatch and run >= p.confirm_samples,
        measured_delay_s=p.candidate_delay_s(best_offset),
    )
    return state, verdict
