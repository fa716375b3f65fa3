"""The rig boundary the control loop talks to: one reading in, one command out.

A narrow interface, in the manner of python-can's ``BusABC``: every rig reads (:meth:`Rig.read`:
ONE drain of the bus per tick, giving the newest measurement, the newest drive status and the
faults since the last read), writes a command, a heartbeat and an e-stop, and closes. What only
some rigs can do is declared, never probed: :attr:`Rig.capabilities` names it and a typed
sub-interface gives it (:attr:`Rig.rider`, :attr:`Rig.fault_injector`, :attr:`Rig.stepper`,
:attr:`Rig.traffic`), ``None`` where the rig cannot.

The loop never blocks on the rig and the rig never raises into the loop: every problem becomes
a typed :class:`RigFault`, and what the drive reports about itself arrives as typed
:class:`DriveFault` values, never as the CAN frame's bit flags.
"""

from __future__ import annotations

import abc
import enum
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Callable

    from backend.rig.sim_drive import FaultInjection
    from core.rider import BikeView, RiderProfile
    from core.rig_sim import RigSample


class RigFaultCode(enum.StrEnum):
    """What went wrong at the rig boundary."""

    COUNTER_ERROR = "counter_error"  # rolling counter frozen, skipped or repeated
    CHECKSUM_ERROR = "checksum_error"  # end-to-end CRC mismatch
    IMPLAUSIBLE_VALUE = "implausible_value"  # decoded value outside the plausible range
    NON_FINITE_VALUE = "non_finite_value"  # NaN / inf decoded (float signal or bad scaling)
    STALE_FRAME = "stale_frame"  # an expected periodic frame did not arrive in time
    BUS_ERROR_PASSIVE = "bus_error_passive"  # controller error counters >= 128
    BUS_OFF = "bus_off"  # controller left the bus
    SEND_ERROR = "send_error"  # a frame could not be queued for transmission
    RECEIVE_ERROR = "receive_error"  # the receive path raised
    DRIVE_FAULT = "drive_fault"  # the drive reports a fault in its status frame
    DRIVE_WATCHDOG = "drive_watchdog"  # the drive's command watchdog tripped (output zeroed)
    UNKNOWN_FRAME = "unknown_frame"  # a frame whose id the DBC does not define, or bad length


class DriveFault(enum.StrEnum):
    """What the drive reports about itself (one status period), whatever the encoding."""

    OVERCURRENT = "overcurrent"  # at its current limit
    COMMAND_CHECKSUM = "command_checksum"  # a command with a bad CRC was ignored
    COMMAND_COUNTER = "command_counter"  # a command was repeated (ignored) or commands were lost
    COMMAND_RANGE = "command_range"  # a command outside the DBC range was ignored
    INTERNAL_ERROR = "internal_error"  # the drive itself failed: output zero
    ESTOP_CHECKSUM = "estop_checksum"  # an e-stop with a bad CRC arrived (and was obeyed)
    UNKNOWN = "unknown"  # a flag this software does not know (treated as a fault)


class DriveState(enum.StrEnum):
    """The drive's state machine (docs/can.md, "What the drive must do")."""

    INIT = "init"  # powered, no valid command seen yet
    DISABLED = "disabled"
    ENABLED = "enabled"
    ESTOP = "estop"  # latched
    WATCHDOG = "watchdog"  # latched
    FAULT = "fault"


class BusState(enum.StrEnum):
    """The console-side CAN controller state, from error frames."""

    ACTIVE = "active"
    ERROR_PASSIVE = "error_passive"
    BUS_OFF = "bus_off"


class RigCapability(enum.StrEnum):
    """What a rig can do beyond the narrow interface."""

    RIDER = "rider"  # a virtual rider can be chosen (:class:`RiderControl`)
    FAULT_INJECTION = "fault_injection"  # faults injected at the drive (:class:`FaultInjector`)
    STEPPING = "stepping"  # time moves only when stepped; the rig's clock is simulation time
    BUS_STATE = "bus_state"  # :attr:`RigReading.bus_state` reports the CAN controller state
    GROUND_TRUTH = "ground_truth"  # measurements carry the true rider torque
    TRAFFIC_LOG = "traffic_log"  # raw traffic can be captured to a file (:class:`TrafficCapture`)


_KNOWN_STATES = frozenset(s.value for s in DriveState)


@dataclass(frozen=True)
class RigFault:
    """One typed fault; ``time_ns`` is the rig's clock when it was detected."""

    code: RigFaultCode
    detail: str
    time_ns: int


@dataclass(frozen=True)
class RigMeasurement:
    """One accepted measurement frame, in SI units."""

    angle_rad: float  # handlebar angle θ_h
    current_a: float  # motor current i
    counter: int  # the frame's rolling counter (0..15)
    rx_time_ns: int  # the rig's clock at receipt
    sample_index: int  # increments per accepted measurement frame (local to this rig)
    true_rider_torque_nm: float | None = None  # simulated rig only (ground truth, not on the bus)


@dataclass(frozen=True)
class DriveStatus:
    """The drive's latest status/heartbeat frame."""

    state: str  # a DriveState value, or "unknown(N)" for a value the DBC does not name
    enabled: bool  # the power stage is driving the motor
    watchdog_tripped: bool  # commands stopped for the watchdog time: output forced to zero
    fault_flags: int  # the raw bits as received (logs); the loop reads ``faults``
    rx_time_ns: int  # the rig's clock at receipt
    estop_latched: bool = False  # an e-stop was received: output zero until re-armed
    applied_voltage_v: float = 0.0  # the voltage the drive applies this period
    faults: frozenset[DriveFault] = frozenset()  # what the drive reports, typed

    @property
    def in_fault(self) -> bool:
        """The drive itself failed (not merely at its current limit or after a dropped frame);
        a state this software does not know counts as failed."""
        return (
            self.state == DriveState.FAULT
            or self.state not in _KNOWN_STATES
            or DriveFault.INTERNAL_ERROR in self.faults
            or DriveFault.UNKNOWN in self.faults
        )


@dataclass(frozen=True)
class RigReading:
    """One drain of the rig: everything the loop needs for a tick."""

    measurement: RigMeasurement | None  # the newest accepted one (None before the first)
    status: DriveStatus | None  # the newest drive status (None before the first)
    faults: tuple[RigFault, ...]  # detected since the last read, oldest first
    bus_state: BusState | None = None  # None: the rig has no BUS_STATE capability


NO_READING = RigReading(measurement=None, status=None, faults=())


class RiderControl(abc.ABC):
    """Capability RIDER: the virtual rider at the simulated bar."""

    @abc.abstractmethod
    def set_rider(self, profile: RiderProfile) -> None:
        """Switch the rider now (``start_s`` counts from now)."""

    @abc.abstractmethod
    def set_bike_source(self, source: Callable[[], BikeView | None] | None) -> None:
        """Where a balancing rider sees the virtual bike (the console's loop), or None."""


class FaultInjector(abc.ABC):
    """Capability FAULT_INJECTION: break the drive's side of the bus on purpose."""

    @abc.abstractmethod
    def inject(self, injection: FaultInjection) -> None:
        """Add one fault (thread-safe)."""

    @abc.abstractmethod
    def clear_injections(self) -> None:
        """Remove every injected fault."""


class Stepper(abc.ABC):
    """Capability STEPPING: the rig's time advances only when stepped (simulation clock)."""

    @abc.abstractmethod
    def advance(self, periods: int = 1) -> RigSample:
        """Run the drive for ``periods`` periods; the simulated world's true state after them
        (the oracle of tests and the report: true rider torque, true angle)."""

    @abc.abstractmethod
    def now_ns(self) -> int:
        """Simulation time in ns."""


class TrafficCapture(abc.ABC):
    """Capability TRAFFIC_LOG: raw traffic, both directions, to extra files while running."""

    @abc.abstractmethod
    def start_capture(self, path: Path) -> None:
        """Record every frame from now on into ``path`` (suffix picks the format)."""

    @abc.abstractmethod
    def stop_capture(self, path: Path) -> str | None:
        """Stop the capture into ``path`` and close it; the error that stopped it, if any."""


class Rig(abc.ABC):
    """The handlebar rig as the control loop sees it (see the module docstring)."""

    kind: str  # a name of backend.rig.registry.RIGS
    capabilities: frozenset[RigCapability] = frozenset()

    @abc.abstractmethod
    def read(self) -> RigReading:
        """Drain the bus once: newest measurement and status, faults since the last read.
        Never blocks."""

    @abc.abstractmethod
    def write_command(self, voltage_v: float, enable: bool) -> None:
        """Send one motor voltage command. Never blocks, never raises (faults are queued)."""

    @abc.abstractmethod
    def send_heartbeat(self, mode: str) -> None:
        """Send the host heartbeat carrying the console's mode. Never blocks, never raises."""

    @abc.abstractmethod
    def send_estop(self) -> None:
        """Send the emergency stop (lowest CAN id). Always tries, never raises."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the bus and any threads. Idempotent."""

    # ---- optional capabilities: None unless declared in ``capabilities``
    @property
    def rider(self) -> RiderControl | None:
        return None

    @property
    def fault_injector(self) -> FaultInjector | None:
        return None

    @property
    def stepper(self) -> Stepper | None:
        return None

    @property
    def traffic(self) -> TrafficCapture | None:
        return None
