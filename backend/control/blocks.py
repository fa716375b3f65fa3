"""The designed blocks the loop runs, bundled, and the estimator bank.

Designs (pole placement, DARE, ZOH) happen here, at configuration time and in the caller's
thread; the loop only calls the pure ``*_step`` functions of core/ on what is bundled.
Both observers and the direct estimate run every tick, so switching observer kind is bumpless
and all three can be compared live.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from backend.rigfile import HandlebarConfig
from core import direct as dr
from core import friction as fr
from core import observer as ob
from core import pid, sharp
from core.handlebar import HandlebarParams


@dataclass(frozen=True)
class ObserverConfig:
    kind: str  # "luenberger" | "kalman": which estimate feeds the bike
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
    """The three rider-torque estimators, run together on every sample."""

    luenberger: ob.TorqueObserver
    kalman: ob.TorqueObserver
    direct: dr.DirectEstimator


@dataclass(frozen=True)
class ControlDesign:
    dt: float
    plant: HandlebarParams
    observer_kind: str
    estimators: EstimatorBank
    pid: pid.PidGains
    bike: sharp.DiscreteSharp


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
) -> EstimatorBank:
    """Luenberger, Kalman and direct estimators exactly as the console runs them (the offline
    ``countersteer estimate`` uses this too, so its columns equal the live ones).
    ``coulomb_nm``: identified ``(f₊, f₋)`` (default ``β_s`` both); ``delay_s``: the
    identified command→measurement delay (PARAMS.json), designed into both observers.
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
    luenberger = ob.design_luenberger(plant, dt, spec=spec, poles=poles, friction=friction)
    luenberger = ob.with_delay(luenberger, delay_s)
    angle_std, current_std = ob.measurement_noise_std(
        sensors.encoder_counts_per_rev, sensors.current_noise_std_a, sensors.current_resolution_a
    )
    kalman = ob.design_kalman(
        plant,
        dt,
        angle_noise_std_rad=angle_std,
        current_noise_std_a=current_std,
        torque_random_walk_nm_per_sqrt_s=torque_random_walk_nm_per_sqrt_s,
        friction=friction,
    )
    kalman = ob.with_delay(kalman, delay_s)
    direct = dr.design_direct(plant, dt, cutoff_hz=direct_cutoff_hz, friction=friction)
    return EstimatorBank(luenberger=luenberger, kalman=kalman, direct=direct)


def build_design(
    *,
    plant: HandlebarParams,
    dt: float,
    gains: pid.PidGains,
    observer: ObserverConfig,
    bike: sharp.DiscreteSharp,
    sensors: HandlebarConfig,
    torque_random_walk_nm_per_sqrt_s: float,
    direct_cutoff_hz: float,
) -> ControlDesign:
    """Design every block for ``plant`` at ``dt``. Raises ValueError on an impossible spec."""
    if observer.kind not in ("luenberger", "kalman"):
        raise ValueError(f"unknown observer kind {observer.kind!r}")
    estimators = build_estimators(
        plant=plant,
        dt=dt,
        observer=observer,
        sensors=sensors,
        torque_random_walk_nm_per_sqrt_s=torque_random_walk_nm_per_sqrt_s,
        direct_cutoff_hz=direct_cutoff_hz,
    )
    return ControlDesign(
        dt=dt,
        plant=plant,
        observer_kind=observer.kind,
        estimators=estimators,
        pid=gains,
        bike=bike,
    )


def observer_poles(design: ControlDesign) -> list[complex]:
    bank = design.estimators
    obs = bank.luenberger if design.observer_kind == "luenberger" else bank.kalman
    return [complex(p) for p in ob.error_poles(obs)]


@dataclass(frozen=True)
class EstimatorState:
    luenberger: ob.ObserverState
    kalman: ob.ObserverState
    direct: dr.DirectState


@dataclass(frozen=True)
class Estimates:
    luenberger: ob.TorqueEstimate
    kalman: ob.TorqueEstimate
    direct: ob.TorqueEstimate

    def _pick(self, kind: str) -> ob.TorqueEstimate:
        return self.luenberger if kind == "luenberger" else self.kalman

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
            for e in (self.luenberger, self.kalman, self.direct)
        )


def estimators_initial(
    bank: EstimatorBank, angle_rad: float, current_a: float, torque_nm: float = 0.0
) -> EstimatorState:
    """At rest on the first measurement (``torque_nm`` carries an estimate over a redesign)."""
    return EstimatorState(
        luenberger=ob.observer_initial_state(bank.luenberger, angle_rad, current_a, torque_nm),
        kalman=ob.observer_initial_state(bank.kalman, angle_rad, current_a, torque_nm),
        direct=dr.direct_initial_state(bank.direct, angle_rad, current_a),
    )


def estimators_step(
    bank: EstimatorBank,
    s: EstimatorState,
    voltage_v: float,
    angle_rad: float,
    current_a: float,
) -> tuple[EstimatorState, Estimates]:
    """All three estimators on one sample; ``voltage_v`` is the one held over the last period."""
    lu_s, lu = ob.observer_step(bank.luenberger, s.luenberger, voltage_v, angle_rad, current_a)
    ka_s, ka = ob.observer_step(bank.kalman, s.kalman, voltage_v, angle_rad, current_a)
    di_s, di = dr.direct_step(bank.direct, s.direct, angle_rad, current_a)
    return EstimatorState(lu_s, ka_s, di_s), Estimates(lu, ka, di)
