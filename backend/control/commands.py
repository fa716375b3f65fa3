"""Commands from the web side to the control loop, applied whole between ticks.

Each command carries a ``Future`` the loop completes (result or exception); the web side may
wait on it, the loop never waits on the web side. Heavy work (observer design, discretization,
stability checks) is done by the caller *before* submitting, so the loop only swaps references.
"""

from __future__ import annotations

from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

from backend.errors import CountersteerError


class CommandRefusedError(CountersteerError):
    """The loop refused a command (409); ``code`` is machine-readable, ``str()`` the sentence."""


@dataclass
class Command:
    future: Future[Any] = field(default_factory=Future, init=False, repr=False, compare=False)
    mode_after: str | None = field(default=None, init=False, repr=False, compare=False)


@dataclass
class Arm(Command):
    pass


@dataclass
class Disarm(Command):
    pass


@dataclass
class Reset(Command):
    pass


@dataclass
class ResetBike(Command):
    """Virtual bike upright and straight; a latched FAULT/ESTOP is reset too if its cause is
    gone (refused, nothing changed, if it is not)."""


@dataclass
class SetSpeed(Command):
    speed_m_s: float
    bike_model: Any  # a core.vehicle.DiscreteVehicle, discretized by the caller
    held_late_samples: tuple[int, ...] = ()  # blocks.with_held_delays at the new speed


@dataclass
class ApplyDesign(Command):
    """Swap the designed blocks (gains, observer, plant) bumplessly."""

    design: Any  # backend.control.blocks.ControlDesign
    parameters: Any = None  # backend.control.parameters.ParameterSet when a new set is applied
    applied: Any = None  # backend.console.AppliedSettings: swapped with the design, one step


@dataclass
class SetRider(Command):
    profile: Any  # core.rider.RiderProfile


@dataclass
class StartIdentification(Command):
    plan: Any  # backend.control.identification_runs.IdentificationPlan


@dataclass
class AbortIdentification(Command):
    run_id: str
