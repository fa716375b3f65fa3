"""Encode and decode the rig's CAN frames through ``config/countersteer.dbc``.

Every frame is protected end to end with AUTOSAR E2E profile 2 (cantools' helper
:func:`cantools.autosar.end_to_end.compute_profile2_crc`): a CRC-8H2F in byte 0 over bytes
1..DLC-1 followed by the frame's data ID, and a 4-bit rolling counter in the low nibble of byte 1.
A DBC carries no AUTOSAR E2E properties, so each frame's data ID lives in the DBC attribute
``E2EDataID`` and is used for every counter value (a constant DataIDList).

The codec is stateless: it turns typed frames into :class:`can.Message` and back. Counter
sequencing and plausibility are the receiver's job (``backend.rig.receiver``); cantools decoding
does not range-check, so nothing decoded here is trusted yet.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools
from cantools.autosar.end_to_end import compute_profile2_crc
from cantools.database.can import Message as DbcMessage
from cantools.database.namedsignalvalue import NamedSignalValue

from backend.paths import config_dir
from backend.rig.base import DriveFault

COUNTER_MODULO = 16  # profile 2: 4-bit counter


class FrameName(enum.StrEnum):
    """The frames of ``countersteer.dbc`` (message names)."""

    ESTOP = "ConsoleEStop"
    MOTOR_COMMAND = "ConsoleMotorCommand"
    MEASUREMENT = "DriveMeasurement"
    STATUS = "DriveStatus"
    HEARTBEAT = "ConsoleHeartbeat"


CONSOLE_FRAMES = frozenset({FrameName.ESTOP, FrameName.MOTOR_COMMAND, FrameName.HEARTBEAT})
DRIVE_FRAMES = frozenset({FrameName.MEASUREMENT, FrameName.STATUS})


class DriveFaultFlag(enum.IntFlag):
    """Bits of ``DriveStatus.FaultFlags`` (conditions of the last status period)."""

    OVERCURRENT = 0x01  # the drive is at its current limit
    COMMAND_CHECKSUM = 0x02  # a command frame with a bad CRC was dropped
    COMMAND_COUNTER = 0x04  # a command frame was repeated (dropped) or commands were lost
    COMMAND_RANGE = 0x08  # a command outside the DBC range was dropped
    INTERNAL_ERROR = 0x10  # the drive itself failed (output zero)
    ESTOP_CHECKSUM = 0x20  # an e-stop frame with a bad CRC was received (and still obeyed)


# The one place the bits meet the typed faults the loop sees.
DRIVE_FAULT_OF_FLAG: dict[DriveFaultFlag, DriveFault] = {
    DriveFaultFlag.OVERCURRENT: DriveFault.OVERCURRENT,
    DriveFaultFlag.COMMAND_CHECKSUM: DriveFault.COMMAND_CHECKSUM,
    DriveFaultFlag.COMMAND_COUNTER: DriveFault.COMMAND_COUNTER,
    DriveFaultFlag.COMMAND_RANGE: DriveFault.COMMAND_RANGE,
    DriveFaultFlag.INTERNAL_ERROR: DriveFault.INTERNAL_ERROR,
    DriveFaultFlag.ESTOP_CHECKSUM: DriveFault.ESTOP_CHECKSUM,
}


def drive_faults(flags: int) -> frozenset[DriveFault]:
    """The typed faults of a ``FaultFlags`` byte (an unknown bit is ``DriveFault.UNKNOWN``)."""
    out = {fault for bit, fault in DRIVE_FAULT_OF_FLAG.items() if flags & bit}
    if flags & ~sum(DRIVE_FAULT_OF_FLAG):
        out.add(DriveFault.UNKNOWN)
    return frozenset(out)


DRIVE_STATES = ("init", "disabled", "enabled", "estop", "watchdog", "fault")
HOST_MODES = ("IDLE", "RUN", "IDENTIFY", "FAULT", "ESTOP", "OTHER")


@dataclass(frozen=True)
class EStopFrame:
    """Console → drive: stop now."""

    request: bool = True
    counter: int = 0


@dataclass(frozen=True)
class MotorCommandFrame:
    """Console → drive: motor terminal voltage ``u`` and the enable bit."""

    voltage_v: float
    enable: bool
    counter: int = 0


@dataclass(frozen=True)
class MeasurementFrame:
    """Drive → console: handlebar angle θ_h and motor current i, sampled together."""

    angle_rad: float
    current_a: float  # NaN ⇔ "signal not available" on the bus
    counter: int = 0


@dataclass(frozen=True)
class StatusFrame:
    """Drive → console: status and heartbeat."""

    state: str
    power_stage_enabled: bool
    watchdog_tripped: bool
    estop_latched: bool
    fault_flags: int
    applied_voltage_v: float
    counter: int = 0


@dataclass(frozen=True)
class HeartbeatFrame:
    """Console → drive: the console's operating mode."""

    mode: str
    counter: int = 0


Frame = EStopFrame | MotorCommandFrame | MeasurementFrame | StatusFrame | HeartbeatFrame

_FRAME_NAMES: dict[type, FrameName] = {
    EStopFrame: FrameName.ESTOP,
    MotorCommandFrame: FrameName.MOTOR_COMMAND,
    MeasurementFrame: FrameName.MEASUREMENT,
    StatusFrame: FrameName.STATUS,
    HeartbeatFrame: FrameName.HEARTBEAT,
}


def frame_name(frame: Frame) -> FrameName:
    """The DBC message that carries ``frame``."""
    return _FRAME_NAMES[type(frame)]


class FrameFormatError(ValueError):
    """A frame whose identifier is in the DBC but whose length is not."""


@dataclass(frozen=True)
class Decoded:
    """One decoded frame: the typed content and its end-to-end check."""

    name: FrameName
    frame: Frame
    counter: int
    crc_ok: bool


def default_dbc_path() -> Path:
    """``config/countersteer.dbc`` (or under ``$COUNTERSTEER_CONFIG_DIR``)."""
    return config_dir() / "countersteer.dbc"


def _crc_signal(name: FrameName) -> str:
    return {
        FrameName.ESTOP: "EStopCrc",
        FrameName.MOTOR_COMMAND: "MotorCommandCrc",
        FrameName.MEASUREMENT: "MeasurementCrc",
        FrameName.STATUS: "StatusCrc",
        FrameName.HEARTBEAT: "HeartbeatCrc",
    }[name]


def _counter_signal(name: FrameName) -> str:
    return _crc_signal(name).removesuffix("Crc") + "Counter"


class Codec:
    """The DBC with the end-to-end protection applied: typed frame ⇄ :class:`can.Message`.

    Parameters
    ----------
    dbc_path
        The DBC to load; ``config/countersteer.dbc`` by default. Raises ``ValueError`` if a
        frame of :class:`FrameName` is missing or has no ``E2EDataID`` attribute.
    """

    def __init__(self, dbc_path: str | Path | None = None) -> None:
        path = Path(dbc_path) if dbc_path is not None else default_dbc_path()
        try:
            db = cantools.database.load_file(str(path), strict=True)
        except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
            raise ValueError(f"{path}: cannot load DBC: {exc}") from None
        if not isinstance(db, cantools.database.can.Database):
            raise ValueError(f"{path}: not a CAN database (a DBC is expected)")
        self.db = db
        self._messages: dict[FrameName, DbcMessage] = {}
        self._data_ids: dict[FrameName, int] = {}
        self._by_id: dict[int, FrameName] = {}
        for name in FrameName:
            try:
                message = self.db.get_message_by_name(name.value)
            except KeyError:
                raise ValueError(f"{path}: frame {name.value} missing") from None
            attribute = message.dbc.attributes.get("E2EDataID") if message.dbc else None
            if attribute is None:
                raise ValueError(f"{path}: frame {name.value} has no E2EDataID attribute")
            self._messages[name] = message
            self._data_ids[name] = int(attribute.value)
            self._by_id[message.frame_id] = name

    def message(self, name: FrameName) -> DbcMessage:
        """The cantools message of ``name``."""
        return self._messages[name]

    def frame_id(self, name: FrameName) -> int:
        """The CAN identifier of ``name``."""
        return self._messages[name].frame_id

    def name_of(self, arbitration_id: int, is_extended_id: bool = False) -> FrameName | None:
        """The frame with this identifier, or None if the DBC does not define it."""
        name = self._by_id.get(arbitration_id)
        if name is None or self._messages[name].is_extended_frame != is_extended_id:
            return None  # an 11-bit and a 29-bit identifier are different frames
        return name

    def name_of_message(self, msg: can.Message) -> FrameName | None:
        """The DBC frame ``msg`` is (None for error, remote and unknown frames)."""
        if msg.is_error_frame or msg.is_remote_frame:
            return None
        return self.name_of(msg.arbitration_id, msg.is_extended_id)

    def cycle_time_s(self, name: FrameName) -> float | None:
        """The DBC cycle time (``GenMsgCycleTime``) of ``name`` in seconds, None if event-sent."""
        ms = self._messages[name].cycle_time
        return ms / 1000.0 if ms else None

    def crc(self, name: FrameName, payload: bytes) -> int:
        """The profile-2 CRC of ``payload`` (byte 0 is ignored) with this frame's data ID."""
        crc = compute_profile2_crc(bytes(payload), self._data_ids[name])
        assert crc is not None  # every frame of the DBC has at least 2 bytes
        return crc

    # ---- encoding
    def encode(
        self, frame: Frame, *, strict: bool = True, corrupt_crc: bool = False
    ) -> can.Message:
        """Encode ``frame`` with its counter and CRC.

        ``strict=True`` raises :class:`cantools.database.EncodeError` for a value outside the
        DBC range. ``strict=False`` sends what it is given (a drive reports what it measures;
        the receiver judges it), saturating integer signals at their raw width so an
        out-of-range value cannot wrap around. ``corrupt_crc`` inverts the CRC (fault
        injection).
        """
        name = _FRAME_NAMES[type(frame)]
        message = self._messages[name]
        if not 0 <= frame.counter < COUNTER_MODULO:
            raise ValueError(f"counter must lie in 0..15, got {frame.counter}")
        signals = self._signals_of(frame)
        signals[_crc_signal(name)] = 0
        signals[_counter_signal(name)] = frame.counter
        if not strict:
            signals = {k: self._saturate(message, k, v) for k, v in signals.items()}
        payload = bytearray(message.encode(signals, strict=strict, scaling=True))
        payload[0] = self.crc(name, payload) ^ (0xFF if corrupt_crc else 0x00)
        return can.Message(
            arbitration_id=message.frame_id,
            is_extended_id=message.is_extended_frame,
            data=bytes(payload),
        )

    @staticmethod
    def _signals_of(frame: Frame) -> dict[str, Any]:
        match frame:
            case EStopFrame():
                return {"EStopRequest": int(frame.request)}
            case MotorCommandFrame():
                return {"DriveEnable": int(frame.enable), "VoltageCommand": frame.voltage_v}
            case MeasurementFrame():
                current: Any = frame.current_a if math.isfinite(frame.current_a) else "SNA"
                return {"HandlebarAngle": frame.angle_rad, "MotorCurrent": current}
            case StatusFrame():
                return {
                    "DriveState": frame.state,
                    "PowerStageEnabled": int(frame.power_stage_enabled),
                    "WatchdogTripped": int(frame.watchdog_tripped),
                    "EStopLatched": int(frame.estop_latched),
                    "FaultFlags": int(frame.fault_flags),
                    "AppliedVoltage": frame.applied_voltage_v,
                }
            case HeartbeatFrame():
                mode = frame.mode if frame.mode in HOST_MODES else "OTHER"
                return {"HostMode": mode}
        raise TypeError(f"not a frame: {frame!r}")

    @staticmethod
    def _saturate(message: DbcMessage, signal_name: str, value: Any) -> Any:
        signal = message.get_signal_by_name(signal_name)
        if signal.is_float or isinstance(value, str) or not math.isfinite(float(value)):
            return value
        bits = signal.length
        lo, hi = (
            (-(1 << (bits - 1)), (1 << (bits - 1)) - 1)
            if signal.is_signed
            else (0, (1 << bits) - 1)
        )
        scale, offset = float(signal.scale), float(signal.offset)
        bounds = sorted((lo * scale + offset, hi * scale + offset))
        return min(max(float(value), bounds[0]), bounds[1])

    # ---- decoding
    def decode(self, msg: can.Message) -> Decoded | None:
        """Decode one received frame; None if its identifier is not in the DBC.

        Raises :class:`FrameFormatError` for a DBC identifier with the wrong length.
        Values are NOT range-checked (cantools does not either).
        """
        name = self.name_of_message(msg)
        if name is None:
            return None
        message = self._messages[name]
        data = bytes(msg.data)
        if len(data) != message.length:
            raise FrameFormatError(
                f"{name.value}: {len(data)} bytes, the DBC says {message.length}"
            )
        decoded = message.decode(data, decode_choices=True, scaling=True)
        if not isinstance(decoded, dict):  # container frames only; the DBC has none
            raise FrameFormatError(f"{name.value}: not a plain signal frame")
        values: dict[str, Any] = decoded
        counter = int(values[_counter_signal(name)])
        crc_ok = data[0] == self.crc(name, data)
        return Decoded(
            name=name, frame=self._frame_of(name, values, counter), counter=counter, crc_ok=crc_ok
        )

    @staticmethod
    def _frame_of(name: FrameName, v: dict[str, Any], counter: int) -> Frame:
        def number(x: Any) -> float:
            return math.nan if isinstance(x, NamedSignalValue) else float(x)

        def label(x: Any) -> str:
            return str(x.name) if isinstance(x, NamedSignalValue) else f"unknown({int(x)})"

        match name:
            case FrameName.ESTOP:
                return EStopFrame(request=bool(v["EStopRequest"]), counter=counter)
            case FrameName.MOTOR_COMMAND:
                return MotorCommandFrame(
                    voltage_v=number(v["VoltageCommand"]),
                    enable=bool(v["DriveEnable"]),
                    counter=counter,
                )
            case FrameName.MEASUREMENT:
                return MeasurementFrame(
                    angle_rad=number(v["HandlebarAngle"]),
                    current_a=number(v["MotorCurrent"]),  # "SNA" → NaN
                    counter=counter,
                )
            case FrameName.STATUS:
                return StatusFrame(
                    state=label(v["DriveState"]),
                    power_stage_enabled=bool(v["PowerStageEnabled"]),
                    watchdog_tripped=bool(v["WatchdogTripped"]),
                    estop_latched=bool(v["EStopLatched"]),
                    fault_flags=int(v["FaultFlags"]),
                    applied_voltage_v=number(v["AppliedVoltage"]),
                    counter=counter,
                )
            case FrameName.HEARTBEAT:
                return HeartbeatFrame(mode=label(v["HostMode"]), counter=counter)
        raise AssertionError(name)
