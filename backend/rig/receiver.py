"""The console's receive path: one decoded frame at a time → checked measurement or typed fault.

The same :class:`ConsoleReceiver` serves the live bus (:class:`backend.rig.can_rig.CanRig`) and
the replay of a recorded log (:func:`backend.rig.can_rig.replay_log`), so a replayed log goes
through exactly the checks the live rig applies:

1. identifier in the DBC, right length (else ``UNKNOWN_FRAME``);
2. end-to-end CRC (``CHECKSUM_ERROR``; frame dropped);
3. rolling counter: a repeat is dropped (``COUNTER_ERROR``), a jump beyond ``max_counter_jump``
   is reported (``COUNTER_ERROR``) but the frame, fresh and intact, is used;
4. plausibility, because cantools does not range-check on decode: finite (``NON_FINITE_VALUE``)
   and within the configured angle and current limits (``IMPLAUSIBLE_VALUE``); frame dropped;
5. staleness of the periodic frames (``STALE_FRAME``, once per silence).

Error frames (socketcan reports controller state this way) become ``BUS_OFF`` /
``BUS_ERROR_PASSIVE`` / ``RECEIVE_ERROR`` / ``SEND_ERROR``; single protocol errors that CAN
retransmission corrects are only counted.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import can

from backend.rig.base import BusState, DriveStatus, RigFault, RigFaultCode, RigMeasurement
from backend.rig.codec import (
    CONSOLE_FRAMES,
    COUNTER_MODULO,
    Codec,
    DriveFaultFlag,
    FrameFormatError,
    FrameName,
    MeasurementFrame,
    StatusFrame,
    drive_faults,
)

# linux/can/error.h: error class in the identifier, details in the data bytes.
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CRTL_RX_OVERFLOW = 0x01  # data[1]
CAN_ERR_CRTL_TX_OVERFLOW = 0x02
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40

MAX_QUEUED_FAULTS = 512  # nobody polling must not grow memory without bound


@dataclass(frozen=True)
class ReceiverLimits:
    """Plausibility and timing limits of the receive path (SI)."""

    angle_limit_rad: float = math.pi  # |θ_h| above this is implausible
    current_limit_a: float = 30.0  # |i| above this is implausible (1.5 × the 20 A drive limit)
    max_counter_jump: int = 1  # counter steps accepted silently (1: every lost frame reported)
    measurement_timeout_s: float | None = 0.035  # 3.5 periods of 10 ms; None: not checked
    status_timeout_s: float | None = 0.35  # 3.5 periods of 100 ms; None: not checked
    report_unknown_frames: bool = True  # other nodes on a shared bus: set False

    def __post_init__(self) -> None:
        for name in ("angle_limit_rad", "current_limit_a"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        if not 1 <= self.max_counter_jump < COUNTER_MODULO:
            raise ValueError(f"max_counter_jump must lie in 1..15, got {self.max_counter_jump}")
        for name in ("measurement_timeout_s", "status_timeout_s"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be positive and finite or None, got {value!r}")


class ConsoleReceiver:
    """Checks every frame the console receives; keeps the latest accepted ones and the faults.

    Not thread-safe: one owner calls :meth:`handle` and :meth:`check_timeouts`.

    Parameters
    ----------
    codec
        The DBC codec.
    limits
        Plausibility and timing limits.
    start_ns
        Clock reading at start; staleness counts from here until the first frame.
    truth_lookup
        Simulated rig only: maps a measurement payload to the true rider torque.
    """

    def __init__(
        self,
        codec: Codec,
        limits: ReceiverLimits | None = None,
        *,
        start_ns: int = 0,
        truth_lookup: Callable[[bytes], float | None] | None = None,
    ) -> None:
        self.codec = codec
        self.limits = limits or ReceiverLimits()
        self._truth_lookup = truth_lookup
        self.latest: RigMeasurement | None = None
        self.status: DriveStatus | None = None
        self.bus_state = BusState.ACTIVE  # from error frames
        self.bus_error_count = 0  # error frames that raised no fault (corrected by CAN)
        self.dropped_faults = 0
        self._faults: deque[RigFault] = deque()
        self._last_counter: dict[FrameName, int] = {}
        self._last_rx_ns = {FrameName.MEASUREMENT: start_ns, FrameName.STATUS: start_ns}
        self._stale = {FrameName.MEASUREMENT: False, FrameName.STATUS: False}
        self._sample_index = 0
        self._prev_flags = 0
        self._prev_watchdog = False

    # ---- faults
    def fault(self, code: RigFaultCode, detail: str, time_ns: int) -> None:
        """Queue a fault (the oldest is dropped beyond :data:`MAX_QUEUED_FAULTS`)."""
        if len(self._faults) >= MAX_QUEUED_FAULTS:
            self._faults.popleft()
            self.dropped_faults += 1
        self._faults.append(RigFault(code=code, detail=detail, time_ns=time_ns))

    def drain_faults(self) -> list[RigFault]:
        """All queued faults, oldest first; the queue is emptied."""
        out = []
        while self._faults:  # popleft: safe against a concurrent append
            out.append(self._faults.popleft())
        return out

    # ---- frames
    def handle(self, msg: can.Message, now_ns: int) -> RigMeasurement | DriveStatus | None:
        """Check one received frame; return what it made current (None if nothing)."""
        if msg.is_error_frame:
            self._handle_error_frame(msg, now_ns)
            return None
        try:
            decoded = self.codec.decode(msg)
        except FrameFormatError as exc:
            self.fault(RigFaultCode.UNKNOWN_FRAME, str(exc), now_ns)
            return None
        if decoded is None:
            if self.limits.report_unknown_frames:
                self.fault(
                    RigFaultCode.UNKNOWN_FRAME,
                    f"identifier 0x{msg.arbitration_id:X} is not in the DBC",
                    now_ns,
                )
            return None
        if decoded.name in CONSOLE_FRAMES:
            return None  # our own direction (another console, or a replayed log's TX frames)
        name = decoded.name
        if not decoded.crc_ok:
            self.fault(RigFaultCode.CHECKSUM_ERROR, f"{name.value}: CRC mismatch", now_ns)
            return None
        if not self._counter_ok(name, decoded.counter, now_ns):
            return None
        if isinstance(decoded.frame, MeasurementFrame):
            return self._accept_measurement(msg, decoded.frame, now_ns)
        assert isinstance(decoded.frame, StatusFrame)
        return self._accept_status(decoded.frame, now_ns)

    def _counter_ok(self, name: FrameName, counter: int, now_ns: int) -> bool:
        last = self._last_counter.get(name)
        self._last_counter[name] = counter
        if last is None:
            return True
        delta = (counter - last) % COUNTER_MODULO
        if delta == 0:
            self.fault(
                RigFaultCode.COUNTER_ERROR,
                f"{name.value}: counter {counter} repeated (frozen counter or duplicate frame)",
                now_ns,
            )
            return False
        if delta > self.limits.max_counter_jump:
            self.fault(
                RigFaultCode.COUNTER_ERROR,
                f"{name.value}: counter {last} → {counter}, {delta - 1} frame(s) lost",
                now_ns,
            )
        return True

    def _accept_measurement(
        self, msg: can.Message, frame: MeasurementFrame, now_ns: int
    ) -> RigMeasurement | None:
        lim = self.limits
        if not (math.isfinite(frame.angle_rad) and math.isfinite(frame.current_a)):
            self.fault(
                RigFaultCode.NON_FINITE_VALUE,
                f"angle {frame.angle_rad} rad, current {frame.current_a} A",
                now_ns,
            )
            return None
        if abs(frame.angle_rad) > lim.angle_limit_rad:
            self.fault(
                RigFaultCode.IMPLAUSIBLE_VALUE,
                f"angle {frame.angle_rad:.4g} rad outside ±{lim.angle_limit_rad:.4g} rad",
                now_ns,
            )
            return None
        if abs(frame.current_a) > lim.current_limit_a:
            self.fault(
                RigFaultCode.IMPLAUSIBLE_VALUE,
                f"current {frame.current_a:.4g} A outside ±{lim.current_limit_a:.4g} A",
                now_ns,
            )
            return None
        self._sample_index += 1
        self._fresh(FrameName.MEASUREMENT, now_ns)
        truth = self._truth_lookup(bytes(msg.data)) if self._truth_lookup else None
        self.latest = RigMeasurement(
            angle_rad=frame.angle_rad,
            current_a=frame.current_a,
            counter=frame.counter,
            rx_time_ns=now_ns,
            sample_index=self._sample_index,
            true_rider_torque_nm=truth,
        )
        return self.latest

    def _accept_status(self, frame: StatusFrame, now_ns: int) -> DriveStatus:
        self._fresh(FrameName.STATUS, now_ns)
        if frame.watchdog_tripped and not self._prev_watchdog:
            self.fault(
                RigFaultCode.DRIVE_WATCHDOG,
                "drive watchdog tripped: no valid command within its watchdog time, output zero",
                now_ns,
            )
        new_flags = frame.fault_flags & ~self._prev_flags
        if new_flags:
            self.fault(RigFaultCode.DRIVE_FAULT, f"drive reports {_flag_names(new_flags)}", now_ns)
        if frame.state == "fault" and (self.status is None or self.status.state != "fault"):
            self.fault(RigFaultCode.DRIVE_FAULT, "drive in fault state", now_ns)
        self._prev_watchdog = frame.watchdog_tripped
        self._prev_flags = frame.fault_flags
        self.status = DriveStatus(
            state=frame.state,
            enabled=frame.power_stage_enabled,
            watchdog_tripped=frame.watchdog_tripped,
            fault_flags=frame.fault_flags,
            rx_time_ns=now_ns,
            estop_latched=frame.estop_latched,
            applied_voltage_v=frame.applied_voltage_v,
            faults=drive_faults(frame.fault_flags),
        )
        return self.status

    def _fresh(self, name: FrameName, now_ns: int) -> None:
        self._last_rx_ns[name] = now_ns
        self._stale[name] = False

    # ---- time
    def check_timeouts(self, now_ns: int) -> None:
        """Report ``STALE_FRAME`` once when a periodic frame has been silent too long."""
        timeouts = {
            FrameName.MEASUREMENT: self.limits.measurement_timeout_s,
            FrameName.STATUS: self.limits.status_timeout_s,
        }
        for name, timeout_s in timeouts.items():
            if timeout_s is None or self._stale[name]:
                continue
            age_s = (now_ns - self._last_rx_ns[name]) / 1e9
            if age_s > timeout_s:
                self._stale[name] = True
                self.fault(
                    RigFaultCode.STALE_FRAME,
                    f"no {name.value} for {age_s * 1e3:.1f} ms (timeout {timeout_s * 1e3:.0f} ms)",
                    now_ns,
                )

    # ---- controller state
    def _handle_error_frame(self, msg: can.Message, now_ns: int) -> None:
        cls = msg.arbitration_id
        data = bytes(msg.data) + bytes(8)
        ctrl = data[1] if cls & CAN_ERR_CRTL else 0
        raised = False
        if cls & CAN_ERR_BUSOFF:
            self.bus_state = BusState.BUS_OFF
            self.fault(RigFaultCode.BUS_OFF, "CAN controller is bus-off", now_ns)
            raised = True
        if ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
            if self.bus_state is not BusState.BUS_OFF:
                self.bus_state = BusState.ERROR_PASSIVE
            which = "RX" if ctrl & CAN_ERR_CRTL_RX_PASSIVE else ""
            which += "+TX" if ctrl & CAN_ERR_CRTL_TX_PASSIVE else ""
            self.fault(
                RigFaultCode.BUS_ERROR_PASSIVE,
                f"CAN controller error-passive ({which.strip('+')}), "
                f"TX errors {data[6]}, RX errors {data[7]}",
                now_ns,
            )
            raised = True
        if ctrl & (CAN_ERR_CRTL_RX_OVERFLOW | CAN_ERR_CRTL_TX_OVERFLOW):
            self.fault(RigFaultCode.RECEIVE_ERROR, "CAN controller buffer overflow", now_ns)
            raised = True
        if cls & CAN_ERR_TX_TIMEOUT:
            self.fault(RigFaultCode.SEND_ERROR, "CAN transmit timeout", now_ns)
            raised = True
        if cls & CAN_ERR_RESTARTED or ctrl & CAN_ERR_CRTL_ACTIVE:
            self.bus_state = BusState.ACTIVE  # information only: a raised fault stays raised
        if not raised:
            self.bus_error_count += 1  # protocol/ACK/arbitration: CAN retransmits


def _flag_names(flags: int) -> str:
    names = [f.name.lower() for f in DriveFaultFlag if f & flags and f.name]
    unknown = flags & ~sum(DriveFaultFlag)
    if unknown:
        names.append(f"unknown bits 0x{unknown:02X}")
    return ", ".join(names)
