"""The rider-torque estimators, written once: one registry that the loop, the settings, the API
and the dashboard read.

Each entry says how to design the estimator from an :class:`EstimatorContext` (plant, sample
time, the observer specification, noise figures), how to start it and how to step it on one
sample, and whether it is an *observer* (error poles to show; selectable as the estimate that
feeds the bike). Every registered estimator runs on every tick, so switching is bumpless and all
of them can be compared live.

Adding an estimator = one core module with ``design/initial/step`` and one ``register`` call
below (docs/estimation.md, "Adding an estimator").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from core import direct as dr
from core import friction as fr
from core import observer as ob
from core.handlebar import HandlebarParams
from core.registry import Registry

__all__ = ["ESTIMATORS", "OBSERVER_KINDS", "EstimatorContext", "EstimatorKind"]


@dataclass(frozen=True)
class EstimatorContext:
    """Everything an estimator may be designed from (SI units)."""

    plant: HandlebarParams
    dt: float
    spec: ob.ObserverSpec  # settling time and overshoot of the error dynamics
    poles: np.ndarray | None  # explicit discrete Luenberger poles, else from ``spec``
    friction: fr.FrictionParams  # the friction-direction detector, scaled to the encoder
    angle_noise_std_rad: float
    current_noise_std_a: float
    torque_random_walk_nm_per_sqrt_s: float
    direct_cutoff_hz: float
    delay_s: float = 0.0  # identified command→measurement delay, designed into the observers
    predict_while_stopped: bool | None = None  # the observers' stop predictor (None: default)


@dataclass(frozen=True)
class EstimatorKind:
    """How to design, start and step one estimator (pure functions of core/)."""

    design: Callable[[EstimatorContext], Any]
    # (designed, angle_rad, current_a, torque_nm) -> state at rest on the first measurement
    initial: Callable[[Any, float, float, float], Any]
    # (designed, state, voltage_v held over the last period, angle_rad, current_a)
    step: Callable[[Any, Any, float, float, float], tuple[Any, ob.TorqueEstimate]]
    # error poles (z) of an observer; None: not an observer, not selectable to feed the bike
    error_poles: Callable[[Any], np.ndarray] | None = None

    @property
    def is_observer(self) -> bool:
        return self.error_poles is not None


ESTIMATORS: Registry[EstimatorKind] = Registry("estimator")

ESTIMATORS.register(
    "luenberger",
    EstimatorKind(
        design=lambda c: ob.with_delay(
            ob.design_luenberger(
                c.plant,
                c.dt,
                spec=c.spec,
                poles=c.poles,
                friction=c.friction,
                predict_while_stopped=c.predict_while_stopped,
            ),
            c.delay_s,
        ),
        initial=ob.observer_initial_state,
        step=ob.observer_step,
        error_poles=ob.error_poles,
    ),
    label="Luenberger",
    description="the paper's observer (eq. 18-20), poles from the settling time and overshoot",
)
ESTIMATORS.register(
    "kalman",
    EstimatorKind(
        design=lambda c: ob.with_delay(
            ob.design_kalman(
                c.plant,
                c.dt,
                angle_noise_std_rad=c.angle_noise_std_rad,
                current_noise_std_a=c.current_noise_std_a,
                torque_random_walk_nm_per_sqrt_s=c.torque_random_walk_nm_per_sqrt_s,
                friction=c.friction,
                predict_while_stopped=c.predict_while_stopped,
            ),
            c.delay_s,
        ),
        initial=ob.observer_initial_state,
        step=ob.observer_step,
        error_poles=ob.error_poles,
    ),
    label="Kalman",
    description="steady-state Kalman filter on the same augmented model (sensor noise, DARE)",
)
ESTIMATORS.register(
    "direct",
    EstimatorKind(
        design=lambda c: dr.design_direct(
            c.plant, c.dt, cutoff_hz=c.direct_cutoff_hz, friction=c.friction
        ),
        initial=lambda d, angle, current, _torque: dr.direct_initial_state(d, angle, current),
        step=lambda d, s, _voltage, angle, current: dr.direct_step(d, s, angle, current),
    ),
    label="direct (eq. 17)",
    description="the rider torque computed from filtered derivatives of angle and current",
)

# The estimators that can feed the bike (observer.kind): the observers, in registration order.
OBSERVER_KINDS: tuple[str, ...] = tuple(e.name for e in ESTIMATORS if e.value.is_observer)
