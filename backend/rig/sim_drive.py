"""The simulated handlebar drive: the nonlinear rig simulator behind a CAN bus end.

:class:`SimDrive` behaves as the drive of ``config/countersteer.dbc`` does: it answers voltage
commands, publishes angle/current every period and its status every 10th, with rolling counters
and CRCs, and it implements the drive-side safety:

* **Watchdog**: once the first valid command has arrived, a period that ends with no valid
  command for ``watchdog_periods`` (3) periods in a row trips it: output zero, state
  ``"watchdog"``, ``WatchdogTripped=1`` in the status frame.
* **E-stop**: any frame on the e-stop identifier (even one with a bad CRC: a damaged stop still
  stops) latches output zero, state ``"estop"``.
* **Re-arm** (both latches): a valid command with ``DriveEnable=0`` followed by one with
  ``DriveEnable=1``, with no e-stop frame in between. A console that hung or stopped must
  consciously re-enable; a stale enable bit never restarts the motor.
* Commands with a bad CRC, a repeated counter or a voltage outside the DBC range are ignored
  and flagged (``DriveFaultFlag``) in the next status frame; flags describe the last status
  period, so they clear once the cause is gone.

:meth:`SimDrive.step` runs one period and never sleeps; :class:`SimDriveThread` calls it against
absolute deadlines. Faults are injected with :meth:`SimDrive.inject` (thread-safe, while
running). The true rider torque travels beside the bus (:meth:`SimDrive.published_info`).
"""

from __future__ import annotations

import enum
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import can
import numpy as np

from backend.rig.codec import (
    COUNTER_MODULO,
    DRIVE_FRAMES,
    Codec,
    DriveFaultFlag,
    EStopFrame,
    FrameName,
    HeartbeatFrame,
    MeasurementFrame,
    MotorCommandFrame,
    StatusFrame,
)
from backend.rig.receiver import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_ACTIVE,
    CAN_ERR_CRTL_RX_PASSIVE,
    CAN_ERR_CRTL_TX_PASSIVE,
    CAN_ERR_RESTARTED,
)
from backend.rigfile import default_plant, load_handlebar_toml
from backend.timing import PeriodicThread, TimingWindow
from core.rider import BikeView, RiderProfile, balance_torque, design_balancing_rider
from core.rig_sim import (
    RigSample,
    RigSimParams,
    RigSimState,
    rig_initial_state,
    rig_sim_params_from_config,
    rig_step,
)

log = logging.getLogger(__name__)

OUT_OF_RANGE_CURRENT_A = 32.0  # injected value: beyond the DBC's ±30 A, still encodable
MAX_SIDE_INFO = 4096  # published frames remembered for the side channel


def default_sim_params() -> RigSimParams:
    """The simulated rig of the shipped configuration (Table 1, config/rig.toml, handlebar.toml)
    with its steering lock: the console's simulated rig has the end stop a real handlebar has.
    The offline tools (``simulate``, the report) keep the lock-free simulator: their open-loop
    voltage scenarios (the paper's chirp) wind the bar past any lock, where the console's
    identification adds a centring term."""
    cfg = load_handlebar_toml()
    params = rig_sim_params_from_config(default_plant(), cfg)
    return replace(params, steering_lock_rad=cfg.steering_lock_rad)


def default_seed() -> int:
    """The sensor-noise seed of ``config/handlebar.toml``."""
    return load_handlebar_toml().seed


class FaultKind(enum.StrEnum):
    """What :meth:`SimDrive.inject` can break."""

    DROP = "drop"  # frames not sent (their counter is still used up, as if lost on the wire)
    DELAY = "delay"  # frames sent ``delay_periods`` periods late
    DUPLICATE = "duplicate"  # frames sent twice
    FREEZE_COUNTER = "freeze_counter"  # rolling counter stops
    CORRUPT_CHECKSUM = "corrupt_checksum"  # CRC inverted
    NAN_VALUE = "nan_value"  # angle sent as NaN (measurement frames only)
    OUT_OF_RANGE = "out_of_range"  # current sent as 32 A, beyond the DBC range (measurement)
    BUS_OFF = "bus_off"  # the controller reports bus-off and the drive leaves the bus
    ERROR_PASSIVE = "error_passive"  # the controller reports error-passive, keeps working
    DRIVE_FAULT = "drive_fault"  # the drive fails internally: output zero, state "fault"


_FRAME_KINDS = {
    FaultKind.DROP,
    FaultKind.DELAY,
    FaultKind.DUPLICATE,
    FaultKind.FREEZE_COUNTER,
    FaultKind.CORRUPT_CHECKSUM,
    FaultKind.NAN_VALUE,
    FaultKind.OUT_OF_RANGE,
}
_MEASUREMENT_ONLY = {FaultKind.NAN_VALUE, FaultKind.OUT_OF_RANGE}


@dataclass(frozen=True)
class FaultInjection:
    """One injected fault.

    ``frames``: the drive frames it affects (frame kinds only). ``count``: how many frames it
    affects before it expires (None: until :meth:`SimDrive.clear_injections`).
    """

    kind: FaultKind
    frames: tuple[FrameName, ...] = (FrameName.MEASUREMENT,)
    count: int | None = None
    delay_periods: int = 5

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", FaultKind(self.kind))
        try:
            frames = tuple(FrameName(f) for f in self.frames)
        except ValueError as exc:
            raise ValueError(f"FaultInjection.frames: {exc}") from None
        object.__setattr__(self, "frames", frames)
        if not frames or any(f not in DRIVE_FRAMES for f in frames):
            raise ValueError(
                f"FaultInjection.frames must name drive frames "
                f"({', '.join(sorted(DRIVE_FRAMES))}), got {self.frames!r}"
            )
        if self.kind in _MEASUREMENT_ONLY and frames != (FrameName.MEASUREMENT,):
            raise ValueError(f"{self.kind} applies to {FrameName.MEASUREMENT} only")
        if self.count is not None and (isinstance(self.count, bool) or self.count < 1):
            raise ValueError(f"FaultInjection.count must be >= 1 or None, got {self.count!r}")
        if self.delay_periods < 1:
            raise ValueError(f"delay_periods must be >= 1, got {self.delay_periods!r}")


@dataclass
class _Active:
    injection: FaultInjection
    remaining: int | None
    announced: bool = False


class DriveDefect(enum.StrEnum):
    """A rule of docs/can.md broken on purpose, to show what ``countersteer drive-check``
    reports (each defect breaks exactly the rule of the same name)."""

    CYCLE = "cycle"  # DriveStatus every 20 periods instead of 10
    CRC = "crc"  # frames protected with data ID 0 instead of the frame's E2EDataID
    COUNTER = "counter"  # the status counter steps by 2
    RANGE = "range"  # the current is always sent as "not available" (SNA)
    INIT = "init"  # power stage reported on before any command
    SIGN = "sign"  # the current sensor wired backwards (reported current negated)
    WATCHDOG = "watchdog"  # no command watchdog
    ENABLE_EDGE = "enable_edge"  # a latch is cleared by DriveEnable=1 alone
    ESTOP = "estop"  # an e-stop with a bad CRC is ignored, a good one is not latched
    COMMAND_CHECKS = "command_checks"  # commands with a bad CRC, repeated counter or range used


@dataclass(frozen=True)
class SimDriveConfig:
    """Timing and safety constants of the simulated drive."""

    period_s: float = 0.01  # 100 Hz, the paper's CAN rate (section 4.2)
    status_every_periods: int = 10  # status frame every 100 ms
    watchdog_periods: int = 3
    seed: int | None = None  # None: config/handlebar.toml's seed
    initial_angle_rad: float = 0.0
    # bus_off / error_passive injections as socketcan error frames: only on a private virtual
    # bus; on a shared bus a drive cannot forge its controller's state, bus_off goes silent
    controller_error_frames: bool = True
    defects: frozenset[DriveDefect] = frozenset()

    def __post_init__(self) -> None:
        object.__setattr__(self, "defects", frozenset(DriveDefect(d) for d in self.defects))
        if not (math.isfinite(self.period_s) and self.period_s > 0.0):
            raise ValueError(f"period_s must be positive, got {self.period_s!r}")
        if self.status_every_periods < 1 or self.watchdog_periods < 1:
            raise ValueError("status_every_periods and watchdog_periods must be >= 1")
        if not math.isfinite(self.initial_angle_rad):
            raise ValueError("initial_angle_rad must be finite")


@dataclass(frozen=True)
class PublishedInfo:
    """Side channel of one published measurement frame (not on the bus)."""

    true_rider_torque_nm: float  # mean over the period that ends at the sample
    command_counter: int | None  # counter of the command applied in that period
    publish_time_ns: int  # time.perf_counter_ns() when the frame was sent


@dataclass
class _Counters:
    tx: dict[FrameName, int] = field(default_factory=lambda: dict.fromkeys(DRIVE_FRAMES, 0))
    rx: dict[FrameName, int] = field(default_factory=dict)


class SimDrive:
    """The simulated drive on its own bus end (see the module docstring).

    Parameters
    ----------
    bus
        Its CAN bus end; the drive shuts it down on :meth:`close`.
    params
        The simulated rig (:func:`default_sim_params` if None).
    config
        Period, status rate, watchdog, seed.
    rider
        The initial virtual rider (hands off if None).
    codec
        The DBC codec.
    """

    def __init__(
        self,
        bus: can.BusABC,
        params: RigSimParams | None = None,
        config: SimDriveConfig | None = None,
        *,
        rider: RiderProfile | None = None,
        codec: Codec | None = None,
    ) -> None:
        self.bus = bus
        self.params = params or default_sim_params()
        self.config = config or SimDriveConfig()
        self.codec = codec or Codec()
        seed = self.config.seed if self.config.seed is not None else default_seed()
        self._rng = np.random.default_rng(seed)
        self._state: RigSimState = rig_initial_state(self.config.initial_angle_rad)
        self._rider = rider or RiderProfile(kind="hands_off")
        # The balancing rider (RiderProfile.balance) watches the virtual bike through this.
        self._bike_source: Callable[[], BikeView | None] | None = None
        self.balance_weights = load_handlebar_toml().balancing_rider
        self.period_index = 0
        self.last_sample: RigSample | None = None
        self._counters = _Counters()
        self._lock = threading.Lock()  # guards injections only (the API thread adds them)
        self._active: list[_Active] = []
        self._announce: list[can.Message] = []
        self._delayed: deque[tuple[int, can.Message]] = deque()
        self._side: dict[bytes, PublishedInfo] = {}
        self._side_order: deque[bytes] = deque()
        # drive logic
        self._command_voltage_v = 0.0
        self._command_counter: int | None = None
        self._enable = False
        self._commands_seen = False
        self._missed_periods = 0
        self._got_command = False
        self._latched: set[str] = set()  # {"estop", "watchdog"}
        self._rearm_ready = False
        self._flags = 0  # event flags of the current status period
        self._internal_error: str | None = None
        self.last_heartbeat_mode: str | None = None
        self.applied_voltage_v = 0.0
        self.step_errors = 0
        self.send_errors = 0

    # ---- configuration while running (thread-safe)
    def set_rider(self, profile: RiderProfile) -> None:
        """Switch the virtual rider now; its ``start_s`` counts from this moment.

        ``"blocked"`` holds the bar where it is now (``hold_angle_rad`` := current angle).
        """
        if not isinstance(profile, RiderProfile):
            raise ValueError(f"expected a RiderProfile, got {type(profile).__name__}")
        state = self._state
        if profile.kind == "blocked":
            profile = replace(profile, hold_angle_rad=state.theta_rad)
        self._rider = replace(profile, start_s=state.time_s + profile.start_s)

    @property
    def rider(self) -> RiderProfile:
        """The current rider profile (``start_s`` in simulation time)."""
        return self._rider

    def set_bike_source(self, source: Callable[[], BikeView | None] | None) -> None:
        """Where the balancing rider sees the virtual bike (None or a None view: no bike)."""
        self._bike_source = source

    def _balance_torque(self) -> float:
        """The balancing rider's torque for this period (0 without a bike to balance)."""
        if not self._rider.balance or self._bike_source is None:
            return 0.0
        view = self._bike_source()
        if view is None:
            return 0.0
        rider = design_balancing_rider(
            view.params, view.speed_m_s, self.balance_weights, view.vehicle
        )
        return balance_torque(rider, view.state)

    def inject(self, injection: FaultInjection) -> None:
        """Add one fault; it acts from the next period on."""
        if not isinstance(injection, FaultInjection):
            raise ValueError(f"expected a FaultInjection, got {type(injection).__name__}")
        if injection.kind is FaultKind.ERROR_PASSIVE and not self.config.controller_error_frames:
            raise ValueError(
                "error_passive needs the private virtual bus: on a real bus only the CAN "
                "controller reports its error state"
            )
        with self._lock:
            self._active.append(_Active(injection, injection.count))

    def clear_injections(self) -> None:
        """Remove every injected fault (a bus-off or error-passive drive reports recovery)."""
        with self._lock:
            for a in self._active:
                if a.announced and a.injection.kind is FaultKind.BUS_OFF:
                    self._announce.append(_error_frame(CAN_ERR_RESTARTED))
                elif a.announced and a.injection.kind is FaultKind.ERROR_PASSIVE:
                    self._announce.append(_error_frame(CAN_ERR_CRTL, ctrl=CAN_ERR_CRTL_ACTIVE))
            self._active.clear()

    # ---- observation
    @property
    def state(self) -> RigSimState:
        """The true simulator state."""
        return self._state

    @property
    def time_ns(self) -> int:
        """Simulation time in ns (periods × period): the clock of a lockstep rig."""
        return round(self.period_index * self.config.period_s * 1e9)

    @property
    def true_rider_torque_nm(self) -> float | None:
        """The true rider torque of the latest period (None before the first)."""
        return self.last_sample.rider_torque_nm if self.last_sample else None

    def published_info(self, payload: bytes) -> PublishedInfo | None:
        """The side-channel record of a measurement frame, looked up by its payload."""
        return self._side.get(bytes(payload))

    def truth_for_payload(self, payload: bytes) -> float | None:
        """The true rider torque of the measurement frame with this payload."""
        info = self._side.get(bytes(payload))
        return info.true_rider_torque_nm if info else None

    @property
    def drive_state(self) -> str:
        """``init | disabled | enabled | estop | watchdog | fault``."""
        if self._internal_error is not None or self._injected(FaultKind.DRIVE_FAULT):
            return "fault"
        if "estop" in self._latched:
            return "estop"
        if "watchdog" in self._latched:
            return "watchdog"
        if not self._commands_seen:
            return "init"
        return "enabled" if self._enable else "disabled"

    def _defect(self, defect: DriveDefect) -> bool:
        return defect in self.config.defects

    @property
    def output_enabled(self) -> bool:
        """Whether the power stage drives the motor this period."""
        return self.drive_state == "enabled"

    # ---- one period
    def step(self) -> RigSample:
        """Receive, decide the output, simulate one period, publish. Never sleeps."""
        with self._lock:
            active = [a for a in self._active if a.remaining is None or a.remaining > 0]
            self._active = active
            announce, self._announce = self._announce, []
        bus_off = any(a.injection.kind is FaultKind.BUS_OFF for a in active)
        for msg in announce:
            self._send_raw(msg)
        self._announce_injections(active)
        self._receive(discard=bus_off)
        self._watchdog()
        voltage = self._command_voltage_v if self.output_enabled else 0.0
        dt = self.config.period_s
        try:
            self._state, sample = rig_step(
                self.params,
                self._state,
                voltage,
                self._rider,
                dt,
                self._rng,
                offset_nm=self._balance_torque(),
            )
        except Exception as exc:  # a simulator failure is a drive fault, not a dead drive
            self.step_errors += 1
            self._internal_error = f"{type(exc).__name__}: {exc}"
            self._flags |= DriveFaultFlag.INTERNAL_ERROR
            log.error("simulated drive: step failed: %s", self._internal_error)
            self._state = replace(self._state, time_s=self._state.time_s + dt)
            sample = self.last_sample or _rest_sample(self._state)
            sample = replace(sample, time_s=self._state.time_s)
        self.applied_voltage_v = sample.voltage_v
        if abs(sample.true_current_a) >= self.params.current_limit_a * (1.0 - 1e-9):
            self._flags |= DriveFaultFlag.OVERCURRENT
        self.last_sample = sample
        self.period_index += 1
        self._release_delayed(bus_off)
        if not bus_off:
            self._publish_measurement(sample, active)
            every = self.config.status_every_periods * (
                2 if DriveDefect.CYCLE in self.config.defects else 1
            )
            if self.period_index % every == 0:
                self._publish_status(active)
        return sample

    def close(self) -> None:
        """Leave the bus."""
        try:
            self.bus.shutdown()
        except Exception as exc:
            log.warning("simulated drive: bus shutdown failed: %s", exc)

    # ---- receive side
    def _receive(self, *, discard: bool) -> None:
        got_command = False
        while True:
            try:
                msg = self.bus.recv(timeout=0)
            except Exception as exc:
                log.warning("simulated drive: receive failed: %s", exc)
                break
            if msg is None:
                break
            if discard or msg.is_error_frame:
                continue
            name = self.codec.name_of_message(msg)
            if name is FrameName.ESTOP:
                self._estop(msg)
                continue
            if name not in (FrameName.MOTOR_COMMAND, FrameName.HEARTBEAT):
                continue  # our own frames or strangers: not for us
            try:
                decoded = self.codec.decode(msg)
            except ValueError:
                self._flags |= DriveFaultFlag.COMMAND_RANGE
                continue
            assert decoded is not None
            lax = self._defect(DriveDefect.COMMAND_CHECKS)
            if not decoded.crc_ok and not lax:
                self._flags |= DriveFaultFlag.COMMAND_CHECKSUM
                continue
            last = self._counters.rx.get(name)
            self._counters.rx[name] = decoded.counter
            if last is not None and not lax:
                delta = (decoded.counter - last) % COUNTER_MODULO
                if delta != 1:
                    self._flags |= DriveFaultFlag.COMMAND_COUNTER
                if delta == 0:
                    continue  # a repeat is not a fresh command
            frame = decoded.frame
            if isinstance(frame, HeartbeatFrame):
                self.last_heartbeat_mode = frame.mode
                continue
            assert isinstance(frame, MotorCommandFrame)
            limit = self.codec.message(FrameName.MOTOR_COMMAND).get_signal_by_name("VoltageCommand")
            assert limit.minimum is not None and limit.maximum is not None
            if not (limit.minimum <= frame.voltage_v <= limit.maximum) and not lax:
                self._flags |= DriveFaultFlag.COMMAND_RANGE
                continue
            got_command = True
            self._command(frame)
        self._got_command = got_command

    def _estop(self, msg: can.Message) -> None:
        try:
            decoded = self.codec.decode(msg)
        except ValueError:
            decoded = None
        if decoded is None or not decoded.crc_ok:
            self._flags |= DriveFaultFlag.ESTOP_CHECKSUM
            if self._defect(DriveDefect.ESTOP):
                return
        elif isinstance(decoded.frame, EStopFrame) and not decoded.frame.request:
            return  # an intact "no stop" frame: nothing to do
        if self._defect(DriveDefect.ESTOP):
            self._enable = False  # stops for this period only: not latched
            return
        self._latched.add("estop")
        self._rearm_ready = False
        self._enable = False

    def _command(self, frame: MotorCommandFrame) -> None:
        self._commands_seen = True
        self._missed_periods = 0
        self._command_voltage_v = frame.voltage_v
        self._command_counter = frame.counter
        if not frame.enable:
            self._enable = False
            if self._latched:
                self._rearm_ready = True
        elif self._latched:
            if self._rearm_ready or self._defect(DriveDefect.ENABLE_EDGE):
                self._latched.clear()
                self._rearm_ready = False
                self._enable = True
        else:
            self._enable = True
        if self._internal_error is not None and not frame.enable:
            self._internal_error = None  # a simulator error clears with the enable bit low

    def _watchdog(self) -> None:
        if not self._commands_seen or self._got_command or self._defect(DriveDefect.WATCHDOG):
            return
        self._missed_periods += 1
        if self._missed_periods >= self.config.watchdog_periods and "watchdog" not in self._latched:
            self._latched.add("watchdog")
            self._rearm_ready = False
            self._enable = False

    # ---- transmit side
    def _injected(self, kind: FaultKind) -> bool:
        return any(a.injection.kind is kind for a in self._active)

    def _announce_injections(self, active: list[_Active]) -> None:
        for a in active:
            if a.announced:
                continue
            if not self.config.controller_error_frames:
                a.announced = True  # on a shared bus: bus_off is silence, no forged error frame
                continue
            if a.injection.kind is FaultKind.BUS_OFF:
                self._send_raw(_error_frame(CAN_ERR_BUSOFF))
            elif a.injection.kind is FaultKind.ERROR_PASSIVE:
                self._send_raw(
                    _error_frame(
                        CAN_ERR_CRTL,
                        ctrl=CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE,
                        tx_errors=128,
                    )
                )
            a.announced = True

    def _publish_measurement(self, sample: RigSample, active: list[_Active]) -> None:
        current = -sample.current_a if self._defect(DriveDefect.SIGN) else sample.current_a
        if self._defect(DriveDefect.RANGE):
            current = math.nan  # encoded as SNA
        frame = MeasurementFrame(angle_rad=sample.angle_rad, current_a=current)
        hits = self._hits(FrameName.MEASUREMENT, active)
        if FaultKind.NAN_VALUE in hits:
            frame = replace(frame, angle_rad=math.nan)
        if FaultKind.OUT_OF_RANGE in hits:
            frame = replace(frame, current_a=OUT_OF_RANGE_CURRENT_A)
        msg = self._encode(FrameName.MEASUREMENT, frame, hits)
        self._remember(
            bytes(msg.data),
            PublishedInfo(
                true_rider_torque_nm=sample.rider_torque_nm,
                command_counter=self._command_counter,
                publish_time_ns=time.perf_counter_ns(),
            ),
        )
        self._transmit(msg, hits)

    def _publish_status(self, active: list[_Active]) -> None:
        state = self.drive_state
        flags = self._flags
        if state == "fault":
            flags |= DriveFaultFlag.INTERNAL_ERROR
        frame = StatusFrame(
            state=state,
            power_stage_enabled=state == "enabled"
            or (state == "init" and self._defect(DriveDefect.INIT)),
            watchdog_tripped="watchdog" in self._latched,
            estop_latched="estop" in self._latched,
            fault_flags=int(flags),
            applied_voltage_v=self.applied_voltage_v,
        )
        self._flags = 0  # flags describe one status period
        hits = self._hits(FrameName.STATUS, active)
        self._transmit(self._encode(FrameName.STATUS, frame, hits), hits)

    def _hits(self, name: FrameName, active: list[_Active]) -> dict[FaultKind, _Active]:
        hits: dict[FaultKind, _Active] = {}
        for a in active:
            inj = a.injection
            if inj.kind in _FRAME_KINDS and name in inj.frames and a.remaining != 0:
                hits.setdefault(inj.kind, a)
        with self._lock:
            for a in hits.values():
                if a.remaining is not None:
                    a.remaining -= 1
        return hits

    def _encode(
        self,
        name: FrameName,
        frame: MeasurementFrame | StatusFrame,
        hits: dict[FaultKind, _Active],
    ) -> can.Message:
        counter = self._counters.tx[name]
        step = 2 if name is FrameName.STATUS and self._defect(DriveDefect.COUNTER) else 1
        if FaultKind.FREEZE_COUNTER in hits:
            counter = (counter - 1) % COUNTER_MODULO  # repeat the last one sent
        else:
            self._counters.tx[name] = (counter + step) % COUNTER_MODULO
        msg = self.codec.encode(
            replace(frame, counter=counter),
            strict=False,  # a drive reports what it measures; the console judges it
            corrupt_crc=FaultKind.CORRUPT_CHECKSUM in hits,
        )
        if self._defect(DriveDefect.CRC):
            from cantools.autosar.end_to_end import compute_profile2_crc

            data = bytearray(msg.data)
            data[0] = compute_profile2_crc(bytes(data), 0) or 0
            msg.data = data
        return msg

    def _transmit(self, msg: can.Message, hits: dict[FaultKind, _Active]) -> None:
        if FaultKind.DROP in hits:
            return
        if FaultKind.DELAY in hits:
            delay = hits[FaultKind.DELAY].injection.delay_periods
            self._delayed.append((self.period_index + delay, msg))
            return
        self._send_raw(msg)
        if FaultKind.DUPLICATE in hits:
            self._send_raw(msg)

    def _release_delayed(self, bus_off: bool) -> None:
        while self._delayed and self._delayed[0][0] <= self.period_index:
            _, msg = self._delayed.popleft()
            if not bus_off:
                self._send_raw(msg)

    def _send_raw(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg, timeout=0)
        except Exception as exc:  # a drive keeps running when its bus fails
            self.send_errors += 1
            log.warning("simulated drive: send failed: %s", exc)

    def _remember(self, payload: bytes, info: PublishedInfo) -> None:
        if payload not in self._side:
            self._side_order.append(payload)
        self._side[payload] = info
        while len(self._side_order) > MAX_SIDE_INFO:
            self._side.pop(self._side_order.popleft(), None)


def _error_frame(cls: int, *, ctrl: int = 0, tx_errors: int = 0, rx_errors: int = 0) -> can.Message:
    """An error frame as socketcan reports controller state (linux/can/error.h layout)."""
    data = bytearray(8)
    data[1] = ctrl
    data[6], data[7] = tx_errors, rx_errors
    return can.Message(arbitration_id=cls, is_error_frame=True, is_extended_id=False, data=data)


def _rest_sample(state: RigSimState) -> RigSample:
    return RigSample(
        time_s=state.time_s,
        angle_rad=state.theta_rad,
        current_a=state.current_a,
        voltage_v=0.0,
        true_angle_rad=state.theta_rad,
        true_omega_rad_s=state.omega_rad_s,
        true_current_a=state.current_a,
        rider_torque_nm=0.0,
        friction_torque_nm=0.0,
        stuck=state.stuck,
    )


class SimDriveThread:
    """Runs :meth:`SimDrive.step` every period on a :class:`backend.timing.PeriodicThread`
    (absolute deadlines; missed deadlines skipped, not caught up, and counted in
    :attr:`overruns`). An exception in a step is logged and counted (:attr:`errors`) and the
    thread goes on.
    """

    def __init__(self, drive: SimDrive, *, name: str = "sim-drive") -> None:
        self.drive = drive
        self.period_s = drive.config.period_s
        self.errors = 0
        self.steps = 0
        self.last_error: str | None = None
        self.step_start_ns: deque[int] = deque(maxlen=100_000)  # for jitter measurements
        self.timing = TimingWindow(1.0 / self.period_s)
        self._periodic = PeriodicThread(name, 1.0 / self.period_s, self._tick, self.timing)

    def start(self) -> None:
        """Start stepping."""
        self._periodic.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop and join (idempotent)."""
        self._periodic.stop(timeout_s)

    @property
    def alive(self) -> bool:
        """Whether the thread runs."""
        return self._periodic.alive

    @property
    def overruns(self) -> int:
        """Whole periods skipped because a step ended late."""
        return self.timing.missed_cycles

    def _tick(self, deadline_ns: int, lateness_ns: int) -> None:
        self.step_start_ns.append(time.perf_counter_ns())
        try:
            self.drive.step()
            self.steps += 1
        except Exception as exc:  # never die: count, log, keep the period
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            log.exception("simulated drive thread: step failed")
