"""The rig over CAN: python-can for the bus, the DBC codec, the console receive checks.

Receiving runs in the caller's thread: :meth:`CanRig.read` drains the bus ONCE with
``recv(timeout=0)`` until it is empty (bounded per call) and returns a
:class:`~backend.rig.base.RigReading`. There is no receive thread, so there is no thread that
could die silently (python-can's ``Notifier`` stops for good when a listener raises), no lock
between the loop and a receiver, and a lockstep test is deterministic. The cost: a frame is
timestamped when the loop takes it (``rx_time_ns``), at most one loop period after it arrived.

Commands are sent by the loop itself, one frame per call, never with ``send_periodic``: the
kernel's broadcast manager would keep repeating the last command if Python hung, which defeats
the drive's watchdog.

Raw traffic (both directions) can be recorded with python-can's writers (``.log`` is candump
format, ``.blf`` Vector binary; ``.asc``/``.csv`` also work), rotated by size if asked, and
further captures can be opened while running (a recording's ``CAN.log``). Every frame is stamped
with the rig's clock (the time the receive checks used; epoch-based), so a replay through
:func:`replay_log` takes exactly the decisions the live rig took, even when the run was on
simulated time. Frames go through a queue to a writer thread: the control thread does no file
I/O.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import can

from backend.rig.base import (
    BusState,
    DriveStatus,
    Rig,
    RigCapability,
    RigFault,
    RigFaultCode,
    RigMeasurement,
    RigReading,
    TrafficCapture,
)
from backend.rig.bus_options import BusOptionsError, check_options
from backend.rig.codec import (
    COUNTER_MODULO,
    Codec,
    EStopFrame,
    Frame,
    FrameName,
    HeartbeatFrame,
    MotorCommandFrame,
    frame_name,
)
from backend.rig.receiver import ConsoleReceiver, ReceiverLimits

log = logging.getLogger(__name__)

LOG_SUFFIXES = (".log", ".blf", ".asc", ".csv")  # python-can writers that round-trip data


class RigOpenError(RuntimeError):
    """The CAN interface could not be opened (wrong interface name, channel down, ...)."""


@dataclass(frozen=True)
class CanRigConfig:
    """Where the bus is and what the console accepts from it.

    ``interface`` is any python-can interface: ``virtual`` (default, in-process, for tests and
    the simulated rig) or ``socketcan`` with ``channel="can0"`` on a real rig (set the bitrate
    with ``ip link``; see docs/can.md). ``bitrate`` is passed to interfaces that set it
    themselves.
    """

    interface: str = "virtual"
    channel: str = "countersteer"
    bitrate: int = 500_000
    dbc_path: Path | str | None = None  # None: config/countersteer.dbc
    angle_limit_rad: float = math.pi  # plausibility of θ_h
    current_limit_a: float = 30.0  # plausibility of i: 1.5 × the 20 A drive limit
    voltage_limit_v: float = 24.0  # commands are saturated here before encoding
    max_counter_jump: int = 1  # counter steps accepted without a COUNTER_ERROR
    measurement_timeout_s: float | None = 0.035  # STALE_FRAME after this silence (3.5 periods)
    status_timeout_s: float | None = 0.35
    report_unknown_frames: bool = True  # False on a bus shared with other nodes
    log_path: Path | str | None = None  # record raw traffic (.log / .blf / .asc / .csv)
    log_max_bytes: int | None = None  # rotate the traffic log beyond this size (None: never)
    max_frames_per_drain: int = 1000  # a flooded bus cannot stall one loop tick for long
    bus_kwargs: dict[str, Any] = field(default_factory=dict)  # options for can.Bus (checked)

    def __post_init__(self) -> None:
        if not self.interface or not str(self.channel):
            raise ValueError("interface and channel must be non-empty")
        if self.bitrate <= 0:
            raise ValueError(f"bitrate must be positive, got {self.bitrate}")
        if not (math.isfinite(self.voltage_limit_v) and self.voltage_limit_v > 0.0):
            raise ValueError(f"voltage_limit_v must be positive, got {self.voltage_limit_v!r}")
        if self.max_frames_per_drain < 1:
            raise ValueError("max_frames_per_drain must be at least 1")
        if self.log_max_bytes is not None and self.log_max_bytes < 4096:
            raise ValueError(f"log_max_bytes must be at least 4096, got {self.log_max_bytes}")
        if self.log_path is not None and Path(self.log_path).suffix.lower() not in LOG_SUFFIXES:
            raise ValueError(
                f"log_path must end in one of {', '.join(LOG_SUFFIXES)}, got {self.log_path}"
            )
        self.limits()  # validates the plausibility fields

    def limits(self) -> ReceiverLimits:
        """The receive-path limits of this configuration."""
        return ReceiverLimits(
            angle_limit_rad=self.angle_limit_rad,
            current_limit_a=self.current_limit_a,
            max_counter_jump=self.max_counter_jump,
            measurement_timeout_s=self.measurement_timeout_s,
            status_timeout_s=self.status_timeout_s,
            report_unknown_frames=self.report_unknown_frames,
        )


def bus_arguments(config: CanRigConfig) -> dict[str, Any]:
    """The keyword arguments ``can.Bus`` gets for ``config`` (options checked against the
    interface; raises :class:`RigOpenError` naming a bad one)."""
    try:
        options = check_options(config.interface, dict(config.bus_kwargs))
    except BusOptionsError as exc:
        raise RigOpenError(f"rig.can_options: {exc}") from None
    kwargs: dict[str, Any] = {"receive_own_messages": False, **options}
    if config.interface not in ("virtual", "socketcan", "socketcand", "udp_multicast"):
        kwargs.setdefault("bitrate", config.bitrate)  # those set no bitrate (`ip link` does)
    return kwargs


SOCKETCAND_HANDSHAKE_ATTEMPTS = 3


def _coalesced_socketcand_handshake(config: CanRigConfig, exc: BaseException) -> bool:
    """python-can's socketcand client compares a whole ``recv`` with ``< ok >``: on a busy
    bus the daemon's first frame can arrive in the same read (``'< ok >< frame …'``), and the
    open fails though nothing is wrong. A new connection is then worth another try."""
    text = str(exc)
    return (
        config.interface == "socketcand"
        and isinstance(exc, can.CanError)
        and text.startswith("Expected '< ok >' got: '< ok ><")
    )


def open_bus(config: CanRigConfig) -> can.BusABC:
    """Open the python-can bus of ``config``; raise :class:`RigOpenError` with the reason.

    python-can's own configuration (``CAN_CONFIG``, ``~/.canrc``, ``can.ini``) is merged by
    ``can.Bus`` for anything not given here, unless ``ignore_config = true`` is an option.
    A socketcand handshake that only failed because a frame came with its ``< ok >`` is
    retried (up to :data:`SOCKETCAND_HANDSHAKE_ATTEMPTS` connections).
    """
    kwargs = bus_arguments(config)
    attempts = 1
    while True:
        try:
            return can.Bus(interface=config.interface, channel=config.channel, **kwargs)
        except (
            can.CanError,
            OSError,
            ValueError,
            ImportError,
            NotImplementedError,
            TypeError,
        ) as exc:
            if attempts < SOCKETCAND_HANDSHAKE_ATTEMPTS and _coalesced_socketcand_handshake(
                config, exc
            ):
                attempts += 1
                log.warning("socketcand handshake met a frame (%s); connecting again", exc)
                continue
            raise RigOpenError(
                f"cannot open CAN interface {config.interface!r} channel {config.channel!r}: {exc}"
            ) from exc


class TrafficLog:
    """Raw CAN traffic to a python-can writer, in a writer thread (no file I/O for the caller).

    A failing writer (disk full) stops the recording, sets :attr:`error` and logs it; it never
    reaches the control loop.
    """

    def __init__(
        self, path: Path | str, max_queued: int = 100_000, max_bytes: int | None = None
    ) -> None:
        self.path = Path(path)
        self.error: str | None = None
        self.written = 0
        self.dropped = 0
        try:
            self._writer: can.Listener = (
                can.SizedRotatingLogger(str(self.path), max_bytes=max_bytes)
                if max_bytes
                else can.Logger(str(self.path))
            )
        except (OSError, ValueError) as exc:
            raise ValueError(f"{self.path}: cannot open CAN log: {exc}") from exc
        self._queue: queue.Queue[can.Message | None] = queue.Queue(max_queued)
        self._thread = threading.Thread(
            target=self._run, name=f"can-log-{self.path.name}", daemon=True
        )
        self._thread.start()

    def put(self, msg: can.Message) -> None:
        """Queue one frame; never blocks (a full queue drops and counts the frame)."""
        if self.error is not None:
            return
        try:
            self._queue.put_nowait(msg)
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        while True:
            msg = self._queue.get()
            if msg is None:
                return
            if self.error is not None:
                continue
            try:
                self._writer.on_message_received(msg)
                self.written += 1
            except Exception as exc:  # any writer failure ends the recording, not the thread
                self.error = f"{type(exc).__name__}: {exc}"
                log.error("CAN log %s failed, recording stopped: %s", self.path, self.error)

    def close(self, timeout_s: float = 5.0) -> None:
        """Write what is queued, then close the file."""
        if not self._thread.is_alive():
            return
        self._queue.put(None)
        self._thread.join(timeout_s)
        try:
            self._writer.stop()
        except Exception as exc:
            self.error = self.error or f"{type(exc).__name__}: {exc}"
            log.error("CAN log %s could not be closed: %s", self.path, exc)


class CanRig(Rig, TrafficCapture):
    """The rig on a python-can bus, encoded through the DBC.

    Parameters
    ----------
    config
        Interface, channel, limits, optional traffic log.
    bus
        An already open bus to use instead of opening ``config``'s (tests; the rig then owns
        it and shuts it down on :meth:`close`).
    clock_ns
        The receive and fault clock; ``time.perf_counter_ns`` by default (a lockstep simulation
        passes its simulated clock).
    truth_lookup
        Simulated rig only: measurement payload → true rider torque (side channel).
    """

    kind = "can"
    capabilities = frozenset({RigCapability.BUS_STATE, RigCapability.TRAFFIC_LOG})

    def __init__(
        self,
        config: CanRigConfig | None = None,
        *,
        bus: can.BusABC | None = None,
        clock_ns: Callable[[], int] = time.perf_counter_ns,
        truth_lookup: Callable[[bytes], float | None] | None = None,
        codec: Codec | None = None,
    ) -> None:
        self.config = config or CanRigConfig()
        self.codec = codec or Codec(self.config.dbc_path)
        self._clock_ns = clock_ns
        self._receiver = ConsoleReceiver(
            self.codec, self.config.limits(), start_ns=clock_ns(), truth_lookup=truth_lookup
        )
        self._tx_counter = dict.fromkeys(FrameName, 0)
        # The loop is the one intended caller; if an API thread calls too, a receive already in
        # progress is not waited for (try-lock), and a send waits only for another send.
        self._rx_lock = threading.Lock()
        self._tx_lock = threading.Lock()
        self._closed = False
        self.frames_sent = 0
        self.frames_received = 0
        signal = self.codec.message(FrameName.MOTOR_COMMAND).get_signal_by_name("VoltageCommand")
        limit = self.config.voltage_limit_v  # saturation, as the drive would; within the DBC
        self._voltage_range = (
            max(-limit, float(signal.minimum if signal.minimum is not None else -limit)),
            min(limit, float(signal.maximum if signal.maximum is not None else limit)),
        )
        # log stamps: the rig's clock, moved to the epoch so the files read as dates
        # (a whole number of ms: a stamp of the simulation's 10 ms grid stays exact in every
        # format, so a replay meets the same timeouts at the same instants)
        self._epoch_offset_ns = (time.time_ns() - clock_ns()) // 1_000_000 * 1_000_000
        self._traffic_log = (
            TrafficLog(self.config.log_path, max_bytes=self.config.log_max_bytes)
            if self.config.log_path
            else None
        )
        self._captures: dict[Path, TrafficLog] = {}
        self._taps: tuple[TrafficLog, ...] = (self._traffic_log,) if self._traffic_log else ()
        try:
            self._bus = bus if bus is not None else open_bus(self.config)
        except RigOpenError:
            if self._traffic_log is not None:
                self._traffic_log.close()
            raise

    # ---- the Rig interface
    def read(self) -> RigReading:
        self._drain()
        return RigReading(
            measurement=self._receiver.latest,
            status=self._receiver.status,
            faults=tuple(self._receiver.drain_faults()),
            bus_state=self._receiver.bus_state,
        )

    # ---- one-question helpers for tools and tests (each drains; the loop uses read())
    def read_latest(self) -> RigMeasurement | None:
        """The newest accepted measurement (faults stay queued for :meth:`poll_faults`)."""
        self._drain()
        return self._receiver.latest

    def drive_status(self) -> DriveStatus | None:
        """The newest drive status (faults stay queued)."""
        self._drain()
        return self._receiver.status

    def poll_faults(self) -> list[RigFault]:
        """Faults detected since the last call (the queue is drained)."""
        self._drain()
        return self._receiver.drain_faults()

    def write_command(self, voltage_v: float, enable: bool) -> None:
        try:
            voltage = float(voltage_v)
            if not math.isfinite(voltage):
                self._fault(
                    RigFaultCode.NON_FINITE_VALUE,
                    f"voltage command {voltage_v!r}: sent 0 V with the drive disabled",
                )
                voltage, enable = 0.0, False
            voltage = min(max(voltage, self._voltage_range[0]), self._voltage_range[1])
            self._send(MotorCommandFrame(voltage_v=voltage, enable=bool(enable)))
        except Exception as exc:  # never raise into the loop
            self._fault(RigFaultCode.SEND_ERROR, f"motor command not sent: {exc!r}")

    def send_heartbeat(self, mode: str) -> None:
        try:
            self._send(HeartbeatFrame(mode=str(mode).upper()))
        except Exception as exc:
            self._fault(RigFaultCode.SEND_ERROR, f"heartbeat not sent: {exc!r}")

    def send_estop(self) -> None:
        for _attempt in range(2):  # one retry: an e-stop is worth a second try at once
            try:
                if self._send(EStopFrame(request=True)):
                    return
            except Exception as exc:
                self._fault(RigFaultCode.SEND_ERROR, f"e-stop not sent: {exc!r}")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._bus.shutdown()
        except Exception as exc:
            log.warning("CAN bus shutdown failed: %s", exc)
        for tap in self._taps:
            tap.close()
        self._taps = ()

    # ---- capability TRAFFIC_LOG
    @property
    def traffic(self) -> TrafficCapture:
        return self

    def start_capture(self, path: Path) -> None:
        path = Path(path)
        if path.suffix.lower() not in LOG_SUFFIXES:
            raise ValueError(f"{path}: a CAN log must end in one of {', '.join(LOG_SUFFIXES)}")
        with self._tx_lock:
            if path in self._captures:
                raise ValueError(f"{path}: already capturing")
            tap = TrafficLog(path)
            self._captures[path] = tap
            self._taps = (*self._taps, tap)  # copy on write: the loop iterates without a lock

    def stop_capture(self, path: Path) -> str | None:
        with self._tx_lock:
            tap = self._captures.pop(Path(path), None)
            if tap is None:
                return None
            self._taps = tuple(t for t in self._taps if t is not tap)
        tap.close()
        return tap.error

    # ---- extras
    @property
    def bus_state(self) -> BusState:
        """Controller state seen in error frames."""
        return self._receiver.bus_state

    @property
    def traffic_log(self) -> TrafficLog | None:
        """The raw-traffic recorder, if ``log_path`` was given."""
        return self._traffic_log

    def now_ns(self) -> int:
        """The rig's clock (the one ``rx_time_ns`` and fault times use)."""
        return self._clock_ns()

    # ---- internals
    def _fault(self, code: RigFaultCode, detail: str) -> None:
        self._receiver.fault(code, detail, self._clock_ns())

    def _send(self, frame: Frame) -> bool:
        if self._closed:
            self._fault(RigFaultCode.SEND_ERROR, f"{type(frame).__name__} not sent: rig closed")
            return False
        name = frame_name(frame)
        with self._tx_lock:
            counter = self._tx_counter[name]
            msg = self.codec.encode(replace(frame, counter=counter))
            msg.timestamp = self._stamp(self._clock_ns())
            msg.is_rx = False
            msg.channel = self.config.channel
            try:
                self._bus.send(msg, timeout=0)  # never block the loop: full TX queue = fault
            except can.CanError as exc:
                self._fault(RigFaultCode.SEND_ERROR, f"{name.value} not sent: {exc}")
                return False
            self._tx_counter[name] = (counter + 1) % COUNTER_MODULO
            self.frames_sent += 1
        for tap in self._taps:
            tap.put(msg)
        return True

    def _stamp(self, now_ns: int) -> float:
        return (now_ns + self._epoch_offset_ns) / 1e9

    def _drain(self) -> None:
        if self._closed or not self._rx_lock.acquire(blocking=False):
            return
        try:
            self._drain_locked()
        finally:
            self._rx_lock.release()

    def _drain_locked(self) -> None:
        now_ns = self._clock_ns()
        for _ in range(self.config.max_frames_per_drain):
            try:
                msg = self._bus.recv(timeout=0)
            except Exception as exc:  # CanOperationError, OSError on bus-off, ...: typed, go on
                self._fault(RigFaultCode.RECEIVE_ERROR, f"receive failed: {exc!r}")
                break
            if msg is None:
                break
            self.frames_received += 1
            if self._taps:
                msg.timestamp = self._stamp(now_ns)  # the time the checks below use
                for tap in self._taps:
                    tap.put(msg)
            try:
                self._receiver.handle(msg, now_ns)
            except Exception as exc:  # a decoder bug must not take the loop down
                self._fault(
                    RigFaultCode.RECEIVE_ERROR,
                    f"frame 0x{msg.arbitration_id:X} could not be decoded: {exc!r}",
                )
        self._receiver.check_timeouts(now_ns)


# ---- replay
@dataclass(frozen=True)
class ReplayResult:
    """A recorded log decoded through the console's receive path.

    Times are the log's timestamps in ns (the rig's clock of the recording, epoch-based).
    """

    measurements: list[RigMeasurement]
    statuses: list[DriveStatus]
    commands: list[tuple[int, MotorCommandFrame]]  # (time_ns, command) sent by the console
    faults: list[RigFault]


def replay_log_detailed(path: Path | str, config: CanRigConfig | None = None) -> ReplayResult:
    """Decode a ``.log``/``.blf``/``.asc``/``.csv`` recording with the live checks."""
    config = config or CanRigConfig()
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such CAN log")
    codec = Codec(config.dbc_path)
    receiver: ConsoleReceiver | None = None
    measurements: list[RigMeasurement] = []
    statuses: list[DriveStatus] = []
    commands: list[tuple[int, MotorCommandFrame]] = []
    faults: list[RigFault] = []
    for msg in can.LogReader(str(path)):
        # µs: the resolution the writers keep (a float epoch stamp carries ~0.2 µs of noise)
        now_ns = round(msg.timestamp * 1e6) * 1000
        if receiver is None:
            receiver = ConsoleReceiver(codec, config.limits(), start_ns=now_ns)
        if codec.name_of_message(msg) is FrameName.MOTOR_COMMAND:
            decoded = codec.decode(msg)
            if decoded is not None and isinstance(decoded.frame, MotorCommandFrame):
                commands.append((now_ns, decoded.frame))
        receiver.check_timeouts(now_ns)
        accepted = receiver.handle(msg, now_ns)
        if isinstance(accepted, RigMeasurement):
            measurements.append(accepted)
        elif isinstance(accepted, DriveStatus):
            statuses.append(accepted)
        faults.extend(receiver.drain_faults())
    return ReplayResult(measurements, statuses, commands, faults)


def replay_log(path: Path | str, config: CanRigConfig | None = None) -> list[RigMeasurement]:
    """The accepted measurements of a recorded log, decoded exactly as the live rig does."""
    return replay_log_detailed(path, config).measurements
