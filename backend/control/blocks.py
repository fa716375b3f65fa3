"""The designed blocks the loop runs, bundled, and the estimator bank.

Designs (pole placement, DARE, ZOH) happen here, at configuration time and in the caller's
thread; the loop only calls the pure ``*_step`` functions of core/ on what is bundled.
Every estimator of ``core.estimators.ESTIMATORS`` runs every tick, so switching observer kind
is bumpless and all of them can be compared live.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from backend.rigfile import HandlebarConfig
from core import controllers as ctl
from core import delay_check as dc
from core import friction as fr
from core import haptic_analysis as ha
from core import observer as ob
from core import pid
from core import transparency as tr
from core import vehicle as vh
from core.estimators import ESTIMATORS, OBSERVER_KINDS, EstimatorContext
from core.handlebar import HandlebarParams

if TYPE_CHECKING:
    from backend.settings import Settings

MAX_MARGIN_S = 0.05  # a delay margin beyond this is not a rig's unknown latency


def check_delay_margin(margin_s: object) -> float:
    """``margin_s`` as a delay margin [s], or ValueError saying why not."""
    if (
        isinstance(margin_s, bool)
        or not isinstance(margin_s, int | float)
        or not 0.0 <= margin_s <= MAX_MARGIN_S  # also refuses NaN
    ):
        raise ValueError(f"delay_margin_s must be in [0, {MAX_MARGIN_S:g}] s, got {margin_s!r}")
    return float(margin_s)


@dataclass(frozen=True)
class ObserverConfig:
    kind: str  # one of core.estimators.OBSERVER_KINDS: which estimate feeds the bike
    settling_time_s: float
    overshoot: float
    poles: tuple[complex, ...] | None  # explicit discrete Luenberger poles, else from the spec

    def as_dict(self) -> dict[str, object]:
        return {
            "kind": self.kind,
            "settling_time_s": self.settling_time_s,
            "overshoot": self.overshoot,
            "explicit_poles": None
            if self.poles is None
            else [{"real": p.real, "imag": p.imag} for p in self.poles],
        }


@dataclass(frozen=True)
class EstimatorBank:
    """Every registered rider-torque estimator, designed, by name; run together every sample."""

    designed: Mapping[str, Any]

    def __getitem__(self, name: str) -> Any:
        return self.designed[name]

    @property
    def luenberger(self) -> ob.TorqueObserver:
        return self.designed["luenberger"]

    @property
    def kalman(self) -> ob.TorqueObserver:
        return self.designed["kalman"]

    @property
    def direct(self) -> Any:
        return self.designed["direct"]


@dataclass(frozen=True)
class ControlDesign:
    dt: float
    plant: HandlebarParams
    observer_kind: str
    estimators: EstimatorBank
    pid: pid.PidGains
    bike: vh.DiscreteVehicle
    controllers: ctl.ControllerBank | None = None  # None: the paper's PID, default tuning
    # designed for the identified delay plus this margin: a command path up to a sample later
    # than identified (docs/haptic.md, "An unknown extra sample") [s]
    delay_margin_s: float = 0.0
    # whole samples later (earlier: < 0) than identified that the loop check holds, besides
    # the identified delay itself: a live delay check that finds the rig at one of these is
    # told, not faulted (docs/haptic.md, "A live check of the delay"); with_held_delays fills it
    held_late_samples: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        check_delay_margin(self.delay_margin_s)
        # One source of truth for the PID gains: `replace(design, pid=...)` keeps the bank
        # in step (the console changes gains that way).
        bank = self.controllers
        if bank is None:
            bank = ctl.design_bank(
                "paper",
                self.plant,
                self.dt,
                self.pid,
                tr.default_transparency_gains(),
                delay_s=self.delay_s,
            )
        elif bank.pid != self.pid:
            bank = replace(bank, pid=self.pid)
        object.__setattr__(self, "controllers", bank)

    @property
    def bank(self) -> ctl.ControllerBank:
        assert self.controllers is not None  # filled in __post_init__
        return self.controllers

    @property
    def delay_s(self) -> float:
        """The command→measurement delay every block is designed for: the identified one plus
        ``delay_margin_s``."""
        return float(self.estimators.luenberger.delay_s)

    @property
    def rig_delay_s(self) -> float:
        """The rig's identified delay: how late the loop check takes the measurement to be."""
        return max(0.0, self.delay_s - self.delay_margin_s)

    @property
    def controller_kind(self) -> str:
        return self.bank.kind


# Named tunings of the transparency controller, as [controller] settings (GET /api/controller
# ``tunings``; docs/haptic.md, bench/results/haptic.md). Each meets targets of issue 12 the
# others miss; none meets all. "shipped": the default, holds the grid with the identified
# delay designed in. "fast": T_e 0, f_d 11 Hz: every nominal step and frequency target
# (peak ≤ 5 mrad, ±1 dB / ±10° to 3 Hz), but fragile to delay. "robust": every block designed
# for 9 ms more than identified, f_d 8.2 Hz, T_e 9 ms, κ 0.9: stable over the grid with the
# rig up to one sample (10 ms) later than identified, at a cost in bandwidth.
SHIPPED_TUNING: dict[str, float] = {
    **tr.default_transparency_gains().as_dict(),
    "delay_margin_s": 0.0,
}
FAST_TUNING: dict[str, float] = {
    **SHIPPED_TUNING,
    "tracking_time_constant_s": 0.0,
    "dob_bandwidth_hz": 11.0,
}
ROBUST_TUNING: dict[str, float] = {
    **SHIPPED_TUNING,
    "tracking_time_constant_s": 0.009,
    "dob_bandwidth_hz": 8.2,
    "velocity_feedback": 0.9,
    "delay_margin_s": 0.009,
}
TUNINGS: dict[str, dict[str, float]] = {
    "shipped": SHIPPED_TUNING,
    "fast": FAST_TUNING,
    "robust": ROBUST_TUNING,
}


def controller_from_settings(settings: Any) -> tuple[str, tr.TransparencyGains]:
    """``[controller]`` of the settings: the active kind and the transparency tuning."""
    c = settings.controller
    gains = tr.TransparencyGains(
        tracking_time_constant_s=c.tracking_time_constant_s,
        dob_bandwidth_hz=c.dob_bandwidth_hz,
        dob_order=c.dob_order,
        output_limit_v=c.output_limit_v,
        horizon_samples=c.horizon_samples,
        velocity_feedback=c.velocity_feedback,
        command_smoothing=c.command_smoothing,
    )
    return c.kind, gains


def build_estimators(
    *,
    plant: HandlebarParams,
    dt: float,
    observer: ObserverConfig,
    sensors: HandlebarConfig,
    torque_random_walk_nm_per_sqrt_s: float,
    direct_cutoff_hz: float,
    coulomb_nm: tuple[float, float] | None = None,
    delay_s: float = 0.0,
    predict_while_stopped: bool | None = None,
) -> EstimatorBank:
    """Every registered estimator exactly as the console runs them (the offline
    ``countersteer estimate`` uses this too, so its columns equal the live ones).
    ``coulomb_nm``: identified ``(f₊, f₋)`` (default ``β_s`` both); ``delay_s``: the
    identified command→measurement delay (PARAMS.json), designed into both observers;
    ``predict_while_stopped``: the observers' stop predictor (None: their default).
    Raises ValueError on an impossible specification."""
    spec = ob.ObserverSpec(settling_time_s=observer.settling_time_s, overshoot=observer.overshoot)
    poles = None if observer.poles is None else np.asarray(observer.poles, dtype=complex)
    # The friction-direction detector works in encoder counts per window: scale it to this
    # encoder and this rate (the defaults assume 40000 counts at 100 Hz).
    pos, neg = coulomb_nm if coulomb_nm is not None else (None, None)
    friction = fr.FrictionParams.for_encoder(
        plant.beta_s,
        sensors.encoder_counts_per_rev,
        dt,
        coulomb_pos_nm=pos,
        coulomb_neg_nm=neg,
    )
    angle_std, current_std = ob.measurement_noise_std(
        sensors.encoder_counts_per_rev, sensors.current_noise_std_a, sensors.current_resolution_a
    )
    context = EstimatorContext(
        plant=plant,
        dt=dt,
        spec=spec,
        poles=poles,
        friction=friction,
        angle_noise_std_rad=angle_std,
        current_noise_std_a=current_std,
        torque_random_walk_nm_per_sqrt_s=torque_random_walk_nm_per_sqrt_s,
        direct_cutoff_hz=direct_cutoff_hz,
        delay_s=delay_s,
        predict_while_stopped=predict_while_stopped,
    )
    return EstimatorBank({e.name: e.value.design(context) for e in ESTIMATORS})


def estimators_from_settings(
    settings: Settings,
    *,
    plant: HandlebarParams,
    dt: float,
    sensors: HandlebarConfig,
    coulomb_nm: tuple[float, float] | None = None,
    delay_s: float = 0.0,
    predict_while_stopped: bool | None = None,
) -> EstimatorBank:
    """:func:`build_estimators` with the estimator settings of ``settings`` ([observer]:
    the specification and the Kalman's random walk; [direct]: the cutoff), as the console
    designs them. The observers' design does not depend on ``[observer] kind`` (every
    registered estimator is built; the kind picks the one that feeds the bike)."""
    obs = settings.observer
    return build_estimators(
        plant=plant,
        dt=dt,
        observer=ObserverConfig(obs.kind, obs.settling_time_s, obs.overshoot, None),
        sensors=sensors,
        torque_random_walk_nm_per_sqrt_s=obs.torque_random_walk_nm_per_sqrt_s,
        direct_cutoff_hz=settings.direct.derivative_cutoff_hz,
        coulomb_nm=coulomb_nm,
        delay_s=delay_s,
        predict_while_stopped=predict_while_stopped,
    )


def build_design(
    *,
    plant: HandlebarParams,
    dt: float,
    gains: pid.PidGains,
    observer: ObserverConfig,
    bike: vh.DiscreteVehicle,
    sensors: HandlebarConfig,
    torque_random_walk_nm_per_sqrt_s: float,
    direct_cutoff_hz: float,
    coulomb_nm: tuple[float, float] | None = None,
    delay_s: float = 0.0,
    controller_kind: str = "paper",
    transparency_gains: tr.TransparencyGains | None = None,
    delay_margin_s: float = 0.0,
) -> ControlDesign:
    """Design every block for ``plant`` at ``dt``; ``coulomb_nm`` ``(f₊, f₋)`` go to the
    estimators (:func:`build_estimators`); the estimators and the controllers are designed for
    the identified ``delay_s`` plus ``delay_margin_s`` (all of them: a torque estimator and a
    controller that assume different delays fight, docs/haptic.md design item 4). Raises
    ValueError on an impossible spec."""
    designed_s = delay_s + check_delay_margin(delay_margin_s)
    if observer.kind not in OBSERVER_KINDS:
        raise ValueError(
            f"unknown observer kind {observer.kind!r}; known: {', '.join(OBSERVER_KINDS)}"
        )
    estimators = build_estimators(
        plant=plant,
        dt=dt,
        observer=observer,
        sensors=sensors,
        torque_random_walk_nm_per_sqrt_s=torque_random_walk_nm_per_sqrt_s,
        direct_cutoff_hz=direct_cutoff_hz,
        coulomb_nm=coulomb_nm,
        delay_s=designed_s,
    )
    return ControlDesign(
        dt=dt,
        plant=plant,
        observer_kind=observer.kind,
        estimators=estimators,
        pid=gains,
        bike=bike,
        controllers=ctl.design_bank(
            controller_kind,
            plant,
            dt,
            gains,
            transparency_gains or tr.default_transparency_gains(),
            encoder_quantum_rad=2.0 * math.pi / sensors.encoder_counts_per_rev,
            delay_s=designed_s,
        ),
        delay_margin_s=delay_margin_s,
    )


def observer_poles(design: ControlDesign) -> list[complex]:
    kind = ESTIMATORS.get(design.observer_kind)
    if kind.error_poles is None:
        return []
    return [complex(p) for p in kind.error_poles(design.estimators[design.observer_kind])]


@dataclass(frozen=True)
class EstimatorState:
    """Each estimator's state, by name."""

    states: Mapping[str, Any]

    @property
    def luenberger(self) -> ob.ObserverState:
        return self.states["luenberger"]

    @property
    def kalman(self) -> ob.ObserverState:
        return self.states["kalman"]

    @property
    def direct(self) -> Any:
        return self.states["direct"]


@dataclass(frozen=True)
class Estimates:
    """Each estimator's output on one sample, by name."""

    by_name: Mapping[str, ob.TorqueEstimate]

    @property
    def luenberger(self) -> ob.TorqueEstimate:
        return self.by_name["luenberger"]

    @property
    def kalman(self) -> ob.TorqueEstimate:
        return self.by_name["kalman"]

    @property
    def direct(self) -> ob.TorqueEstimate:
        return self.by_name["direct"]

    def _pick(self, kind: str) -> ob.TorqueEstimate:
        try:
            return self.by_name[kind]
        except KeyError:  # never another estimator in its place
            raise ValueError(
                f"no estimate named {kind!r}; known: {', '.join(self.by_name)}"
            ) from None

    def active(self, kind: str) -> float:
        return self._pick(kind).rider_torque_nm

    def band(self, kind: str) -> float:
        return self._pick(kind).band_nm

    def stuck(self, kind: str) -> bool:
        return self._pick(kind).stuck

    def observer_angle(self, kind: str) -> float:
        return self._pick(kind).angle_rad

    def observer_current(self, kind: str) -> float:
        return self._pick(kind).current_a

    @property
    def velocity_rad_s(self) -> float:
        """θ̇_h for the safety checks: the Luenberger observer's (the paper's)."""
        return self.luenberger.velocity_rad_s

    @property
    def finite(self) -> bool:
        return all(
            math.isfinite(e.rider_torque_nm) and math.isfinite(e.velocity_rad_s)
            for e in self.by_name.values()
        )


def estimators_initial(
    bank: EstimatorBank, angle_rad: float, current_a: float, torque_nm: float = 0.0
) -> EstimatorState:
    """At rest on the first measurement (``torque_nm`` carries an estimate over a redesign)."""
    return EstimatorState(
        {e.name: e.value.initial(bank[e.name], angle_rad, current_a, torque_nm) for e in ESTIMATORS}
    )


def estimators_step(
    bank: EstimatorBank,
    s: EstimatorState,
    voltage_v: float,
    angle_rad: float,
    current_a: float,
) -> tuple[EstimatorState, Estimates]:
    """Every estimator on one sample; ``voltage_v`` is the one held over the last period."""
    states: dict[str, Any] = {}
    estimates: dict[str, ob.TorqueEstimate] = {}
    for e in ESTIMATORS:
        states[e.name], estimates[e.name] = e.value.step(
            bank[e.name], s.states[e.name], voltage_v, angle_rad, current_a
        )
    return EstimatorState(states), Estimates(estimates)


# The hands the loop must stay stable with (issue 12's grid: stiffness, damping, inertia).
HANDS_GRID = tuple(
    ha.Hands(k, c, j)
    for k in (0.0, 100.0, 250.0, 500.0)
    for c in (0.0, 5.0, 10.0)
    for j in (0.0, 0.025, 0.05)
)


def loop_stability(
    design: ControlDesign, hands: tuple[ha.Hands, ...] = HANDS_GRID, *, late_s: float = 0.0
) -> ha.LoopStability:
    """The whole loop as the design would run it — active controller with its feed-forward,
    active torque estimator, bike at its speed — on the nominal plant measured as late as
    identified (``rig_delay_s``: without the design's margin, no extra), for every hand
    impedance of ``hands``: the
    least stable verdict (core.haptic_analysis). What a gain, observer or controller change
    must keep stable."""
    est = design.estimators[design.observer_kind]
    controller = ctl.realization(design.bank, design.dt)
    worst: ha.LoopStability | None = None
    for h in hands or (ha.Hands(),):
        loop = ha.closed_loop(
            plant=design.plant,
            estimator=est,
            bike=design.bike,
            controller=controller,
            dt=design.dt,
            hands=h,
            delay_samples=(design.rig_delay_s + late_s) / design.dt,
        )
        verdict = ha.loop_stability(loop, ha.ideal_poles(design.bike, h))
        if worst is None or (worst.stable, -worst.rig_radius) > (
            verdict.stable,
            -verdict.rig_radius,
        ):
            worst = verdict
    assert worst is not None
    return worst


def with_held_delays(design: ControlDesign) -> ControlDesign:
    """``design`` with ``held_late_samples``: the candidate offsets of the live delay check
    (core.delay_check) at which the whole loop, on the nominal plant and every hand of the
    grid, is stable with the rig that many samples later than identified."""

    def holds(offset: int) -> bool:
        try:
            return loop_stability(design, late_s=offset * design.dt).stable
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            return False  # a loop that cannot be analysed there is not held there

    held = tuple(
        j
        for j in dc.CANDIDATE_OFFSETS
        if j != 0 and design.rig_delay_s + j * design.dt >= -1e-12 and holds(j)
    )
    return replace(design, held_late_samples=held)


def design_bank_like(
    design: ControlDesign, kind: str, gains: tr.TransparencyGains
) -> ctl.ControllerBank:
    """A controller bank for ``design``'s plant and rate with another kind or tuning (the
    encoder's deadband carried over). Raises ValueError / UnknownKindError."""
    old = design.bank.transparency
    return ctl.ControllerBank(
        kind=kind,
        pid=design.pid,
        transparency=tr.design_transparency(
            design.plant, design.dt, gains, deadband_rad=old.deadband_rad, delay_s=old.delay_s
        ),
    )
