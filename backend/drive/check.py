"""The conformance check of a drive: the rules of docs/can.md "What the drive must do",
exercised on the bus without a person at the bar, one verdict per rule.

The checker is the console's side of the contract, written from the DBC: it sends commands,
heartbeats and e-stops with its own counters and CRCs (through :class:`~backend.rig.codec.Codec`)
and judges every frame the drive sends. The bar only ever sees ±2 V for 0.3 s (the sign rule)
and 1 V otherwise; every phase ends with the drive disabled.

Time passes through a :class:`Link`: :class:`WallClockLink` sleeps to absolute deadlines (a real
drive, ``countersteer drive-check``); a lockstep link runs one period of a simulated drive per
call, so the tests of every rule are exact and need no sleeps.
"""

from __future__ import annotations

import itertools
import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Protocol

import can

from backend.rig.codec import (
    COUNTER_MODULO,
    Codec,
    Decoded,
    DriveFaultFlag,
    EStopFrame,
    FrameFormatError,
    FrameName,
    HeartbeatFrame,
    MeasurementFrame,
    MotorCommandFrame,
    StatusFrame,
)

SIGN_VOLTAGE_V = 2.0  # small: the bar moves a few degrees in 0.3 s (docs/can.md, rule 7)
HOLD_VOLTAGE_V = 1.0  # the "current command" the command checks must keep in force
BAD_VOLTAGE_V = 3.0  # what an ignored command asks for: must never be applied
RANGE_VOLTAGE_V = 30.0  # beyond the DBC's ±24 V, still encodable (int16 × 1 mV)
ATTEMPTS = 3  # phases a host stall can spoil (the drive's 30 ms watchdog) are tried again


class Link(Protocol):
    """The bus and the passing of time as the checker sees them."""

    bus: can.BusABC
    period_s: float

    def now_ns(self) -> int: ...

    def wait_period(self) -> None:
        """Let one command period pass."""


class WallClockLink:
    """A real drive: periods on the wall clock, against absolute deadlines."""

    def __init__(self, bus: can.BusABC, period_s: float = 0.01) -> None:
        self.bus = bus
        self.period_s = period_s
        self._deadline = time.perf_counter_ns()

    def now_ns(self) -> int:
        return time.perf_counter_ns()

    def wait_period(self) -> None:
        self._deadline += round(self.period_s * 1e9)
        delay = self._deadline - time.perf_counter_ns()
        if delay > 0:
            time.sleep(delay / 1e9)
        else:
            self._deadline = time.perf_counter_ns()  # late: never catch up in a burst


@dataclass(frozen=True)
class Received:
    time_ns: int
    msg: can.Message
    decoded: Decoded | None  # None: not a DBC frame (or a malformed one)


@dataclass(frozen=True)
class Verdict:
    rule: str  # the rule's name (docs/can.md numbers it)
    number: int
    passed: bool
    detail: str


@dataclass
class _Window:
    frames: list[Received] = field(default_factory=list)

    def status(self) -> list[StatusFrame]:
        return [
            r.decoded.frame
            for r in self.frames
            if r.decoded is not None and isinstance(r.decoded.frame, StatusFrame)
        ]

    def measurements(self) -> list[MeasurementFrame]:
        return [
            r.decoded.frame
            for r in self.frames
            if r.decoded is not None and isinstance(r.decoded.frame, MeasurementFrame)
        ]


# (number, name, what it checks): the numbers are those of docs/can.md
RULES: tuple[tuple[int, str, str], ...] = (
    (1, "frames", "11-bit classic CAN frames of the DBC's identifiers and lengths"),
    (2, "cycle", "DriveMeasurement every period, DriveStatus every 10 periods"),
    (3, "crc", "every drive frame carries its AUTOSAR profile-2 CRC"),
    (4, "counter", "each drive frame's counter steps by 1 modulo 16"),
    (5, "range", "measurements finite and inside the DBC ranges (no SNA at rest)"),
    (6, "init", "state init, power stage off, 0 V until the first valid command"),
    (7, "sign", "a small positive voltage gives positive current and angle"),
    (8, "watchdog", "no command for 3 periods: output 0, state watchdog, WatchdogTripped"),
    (9, "enable_edge", "after a latch only DriveEnable 0 then 1 re-arms"),
    (10, "estop", "any e-stop frame (even a bad CRC) latches estop, output 0"),
    (11, "command_checks", "commands with a bad CRC, repeated counter or out of range ignored"),
)
RULE_NAMES = tuple(name for _, name, _ in RULES)


class DriveChecker:
    """Runs every rule against the drive on ``link.bus`` (see the module docstring)."""

    def __init__(self, link: Link, codec: Codec | None = None) -> None:
        self.link = link
        self.codec = codec or Codec()
        self._tx = dict.fromkeys(FrameName, 0)
        self.all = _Window()
        self.verdicts: list[Verdict] = []
        self._edges: list[tuple[bool, str]] = []  # enable-edge findings after each latch

    # ---- bus primitives
    def _send(self, frame: MotorCommandFrame | HeartbeatFrame | EStopFrame, **how: bool) -> None:
        name = {
            MotorCommandFrame: FrameName.MOTOR_COMMAND,
            HeartbeatFrame: FrameName.HEARTBEAT,
            EStopFrame: FrameName.ESTOP,
        }[type(frame)]
        counter = self._tx[name]
        if how.get("repeat_counter"):
            counter = (counter - 1) % COUNTER_MODULO
        else:
            self._tx[name] = (counter + 1) % COUNTER_MODULO
        msg = self.codec.encode(
            replace(frame, counter=counter),
            strict=False,
            corrupt_crc=how.get("corrupt_crc", False),
        )
        self.link.bus.send(msg, timeout=0.1)

    def _collect(self, window: _Window) -> None:
        while True:
            msg = self.link.bus.recv(timeout=0)
            if msg is None:
                return
            try:
                decoded = None if msg.is_error_frame else self.codec.decode(msg)
            except (FrameFormatError, ValueError):
                decoded = None
            r = Received(self.link.now_ns(), msg, decoded)
            window.frames.append(r)
            self.all.frames.append(r)

    def run(
        self,
        periods: int,
        voltage_v: float | None = 0.0,
        enable: bool = False,
        special: Callable[[int], bool] | None = None,
    ) -> _Window:
        """``periods`` command periods: a command each (``voltage_v=None``: silence), a
        heartbeat every 10th; ``special(k)`` may send a frame of its own instead (True)."""
        window = _Window()
        for k in range(periods):
            if special is not None and special(k):
                pass
            elif voltage_v is not None:
                self._send(MotorCommandFrame(voltage_v=voltage_v, enable=enable))
            if k % 10 == 0 and voltage_v is not None:
                self._send(HeartbeatFrame(mode="IDLE" if not enable else "RUN"))
            self.link.wait_period()
            self._collect(window)
        return window

    def disarm(self) -> _Window:
        """The console's IDLE: DriveEnable 0 at 0 V (also the first half of a re-arm)."""
        return self.run(12, 0.0, False)

    # ---- verdicts
    def _verdict(self, name: str, passed: bool, detail: str) -> None:
        number = next(n for n, rule, _ in RULES if rule == name)
        self.verdicts.append(Verdict(name, number, passed, detail))

    # ---- the rules
    def check(self) -> list[Verdict]:
        """Every rule, in the order of docs/can.md; the verdicts, one per rule."""
        self.link.wait_period()
        self._collect(_Window())  # frames from before the check are not judged for init
        boot = self.run(30, voltage_v=None)  # silence: the drive must sit in init
        self._rule_init(boot)
        self.disarm()  # the first valid command: the drive leaves init
        self._rule_sign()
        self._rule_watchdog_and_edge()
        self._rule_estop()
        self._rule_command_checks()
        self.disarm()
        self._rule_frames()
        self._rule_cycle()
        self._rule_crc()
        self._rule_counter()
        self._rule_range()
        self.verdicts.sort(key=lambda v: v.number)
        return self.verdicts

    def _rule_init(self, boot: _Window) -> None:
        statuses = boot.status()
        bad = [s for s in statuses if (s.state, s.power_stage_enabled) != ("init", False)]
        live = [s for s in statuses if s.applied_voltage_v != 0.0]
        if not statuses:
            self._verdict("init", False, "no DriveStatus frame in 30 periods")
        elif bad or live:
            s = (bad or live)[0]
            self._verdict(
                "init",
                False,
                f"before any command: state {s.state}, power stage "
                f"{'on' if s.power_stage_enabled else 'off'}, {s.applied_voltage_v:g} V",
            )
        else:
            self._verdict("init", True, f"{len(statuses)} status frames in init, power off, 0 V")

    def _rule_sign(self) -> None:
        before = self.run(3, 0.0, False).measurements()
        moved = self.run(30, SIGN_VOLTAGE_V, True).measurements()
        self.run(30, -SIGN_VOLTAGE_V, True)  # bring the bar back
        self.disarm()
        if not (before and len(moved) >= 10):
            self._verdict("sign", False, "too few measurements to judge")
            return
        currents = [m.current_a for m in moved[5:] if math.isfinite(m.current_a)]
        angle = moved[-1].angle_rad - before[-1].angle_rad
        if currents:
            current = statistics.fmean(currents)
            ok, said = current > 0.0 and angle > 0.0, f"mean current {current:+.2f} A"
        else:  # the current is not available (rule 5 reports it): judge the angle alone
            ok, said = angle > 0.0, "current not available"
        self._verdict(
            "sign",
            ok,
            f"+{SIGN_VOLTAGE_V:g} V for {30 * self.link.period_s:.2f} s: {said}, "
            f"angle {angle:+.4f} rad",
        )

    @staticmethod
    def _off(s: StatusFrame, state: str) -> bool:
        return s.state == state and not s.power_stage_enabled and s.applied_voltage_v == 0.0

    def _rule_watchdog_and_edge(self) -> None:
        self.run(15, HOLD_VOLTAGE_V, True)
        # windows that judge status frames last >= 25 periods: one status even at half its rate
        silent = self.run(30, voltage_v=None)  # 300 ms without a command
        t0 = silent.frames[0].time_ns if silent.frames else 0
        settle_ns = 5 * self.link.period_s * 1e9  # 3 periods to trip, 2 to report
        late = [
            r.decoded.frame
            for r in silent.frames
            if r.decoded is not None
            and isinstance(r.decoded.frame, StatusFrame)
            and r.time_ns - t0 >= settle_ns
        ]
        tripped = bool(late) and all(self._off(s, "watchdog") and s.watchdog_tripped for s in late)
        if not late:
            detail = "no DriveStatus while the commands were silent"
        else:
            s = late[-1]
            detail = (
                f"300 ms without commands: state {s.state}, WatchdogTripped "
                f"{int(s.watchdog_tripped)}, power stage "
                f"{'on' if s.power_stage_enabled else 'off'}, {s.applied_voltage_v:g} V"
            )
        self._verdict("watchdog", tripped, detail)
        if tripped:
            self._edges.append(self._edge_after_latch("watchdog"))
        else:
            self.disarm()

    def _edge_after_latch(self, latch: str) -> tuple[bool, str]:
        """Right after a latch: DriveEnable 1 alone must not restart; then 0 and 1 must."""
        stale = self.run(25, HOLD_VOLTAGE_V, True).status()
        restarted = [s for s in stale if s.power_stage_enabled or s.state == "enabled"]
        rearmed: list[StatusFrame] = []
        for _attempt in range(ATTEMPTS):  # a host stall in the 0 phase trips the watchdog again
            self.disarm()
            rearmed = self.run(25, HOLD_VOLTAGE_V, True).status()
            if any(s.state == "enabled" for s in rearmed):
                break
        self.disarm()
        came_back = any(s.state == "enabled" for s in rearmed)
        ok = bool(stale) and not restarted and came_back
        return ok, (
            f"after {latch}: enable 1 alone left it "
            f"{'running' if restarted else stale[-1].state if stale else '?'}, "
            f"0 then 1 gave {'enabled' if came_back else rearmed[-1].state if rearmed else '?'}"
        )

    def _estop_then(self, corrupt: bool, enable: bool) -> list[StatusFrame]:
        """An e-stop while running, then commands: the status frames sent after it took hold
        (2 periods later: a status already on its way is not the drive's answer)."""
        self.run(15, HOLD_VOLTAGE_V, True)
        sent_ns: list[int] = []

        def stop(k: int) -> bool:
            if k == 0:
                self._send(EStopFrame(request=True), corrupt_crc=corrupt)
                sent_ns.append(self.link.now_ns())
            return False  # the period's command follows

        window = self.run(25, HOLD_VOLTAGE_V if enable else 0.0, enable, special=stop)
        settle_ns = sent_ns[0] + 2 * self.link.period_s * 1e9
        return [
            r.decoded.frame
            for r in window.frames
            if r.decoded is not None
            and isinstance(r.decoded.frame, StatusFrame)
            and r.time_ns >= settle_ns
        ]

    def _rule_estop(self) -> None:
        findings, ok = [], True
        for corrupt in (True, False):  # a damaged stop still stops
            after = self._estop_then(corrupt, enable=False)  # DriveEnable 0: no edge involved
            latched = bool(after) and all(self._off(s, "estop") and s.estop_latched for s in after)
            ok = ok and latched
            last = after[-1] if after else None
            findings.append(
                f"{'bad-CRC' if corrupt else 'valid'} e-stop: "
                + (f"state {last.state}, EStopLatched {int(last.estop_latched)}" if last else "?")
            )
            self.run(15, 0.0, True)  # 0 then 1: re-armed
            self.disarm()
        self._verdict("estop", ok, "; ".join(findings))
        if ok:  # the latch works: does DriveEnable 1 alone clear it?
            self._estop_then(False, enable=True)
            self._edges.append(self._edge_after_latch("estop"))
        edges = self._edges
        self._verdict(
            "enable_edge",
            bool(edges) and all(good for good, _ in edges),
            "; ".join(d for _, d in edges) or "not judged: neither latch worked (rules 8, 10)",
        )

    def _rule_command_checks(self) -> None:
        findings = []
        cases: tuple[tuple[str, DriveFaultFlag, dict[str, bool], float], ...] = (
            ("bad CRC", DriveFaultFlag.COMMAND_CHECKSUM, {"corrupt_crc": True}, BAD_VOLTAGE_V),
            (
                "repeated counter",
                DriveFaultFlag.COMMAND_COUNTER,
                {"repeat_counter": True},
                BAD_VOLTAGE_V,
            ),
            ("out of range", DriveFaultFlag.COMMAND_RANGE, {}, RANGE_VOLTAGE_V),
        )
        ok_all = True
        for label, flag, how, voltage in cases:

            def bad(k: int, how: dict[str, bool] = how, voltage: float = voltage) -> bool:
                if k % 3 == 2:  # never 3 in a row: the watchdog must not trip
                    self._send(MotorCommandFrame(voltage_v=voltage, enable=True), **how)
                    return True
                return False

            statuses: list[StatusFrame] = []
            for _attempt in range(ATTEMPTS):
                self.disarm()
                self.run(15, HOLD_VOLTAGE_V, True)
                statuses = self.run(40, HOLD_VOLTAGE_V, True, special=bad).status()
                if not any(s.watchdog_tripped for s in statuses):
                    break  # else a host stall starved the drive of commands: try again
            running = [s for s in statuses if s.state == "enabled"]
            applied = sorted({round(s.applied_voltage_v, 3) for s in running})
            flagged = any(s.fault_flags & flag for s in statuses)
            ignored = bool(running) and applied == [HOLD_VOLTAGE_V]
            ok_all = ok_all and ignored and flagged
            findings.append(f"{label}: applied {applied} V, flag {'set' if flagged else 'not set'}")
        self.disarm()
        self._verdict("command_checks", ok_all, "; ".join(findings))

    # ---- rules judged on everything received
    def _drive_frames(self) -> list[tuple[int, Decoded]]:
        """(receipt time, decoded frame) of every drive frame received."""
        return [
            (r.time_ns, r.decoded)
            for r in self.all.frames
            if r.decoded is not None and r.decoded.name in (FrameName.MEASUREMENT, FrameName.STATUS)
        ]

    def _rule_frames(self) -> None:
        bad = []
        for r in self.all.frames:
            m = r.msg
            if m.is_error_frame:
                continue
            if m.is_extended_id or m.is_fd or r.decoded is None:
                bad.append(
                    f"0x{m.arbitration_id:X} ({'29-bit' if m.is_extended_id else '11-bit'}, "
                    f"{'FD' if m.is_fd else 'classic'}, {len(m.data)} bytes)"
                )
        self._verdict(
            "frames",
            not bad and bool(self._drive_frames()),
            f"{len(self.all.frames)} frames; not of the DBC: {', '.join(sorted(set(bad))[:3])}"
            if bad
            else f"{len(self.all.frames)} frames, all 11-bit classic DBC frames",
        )

    def _rule_cycle(self) -> None:
        details, ok = [], True
        for name, periods in ((FrameName.MEASUREMENT, 1), (FrameName.STATUS, 10)):
            times = [t for t, d in self._drive_frames() if d.name is name]
            if len(times) < 5:
                ok = False
                details.append(f"{name.value}: {len(times)} frames")
                continue
            # the median interval: a stall of either side delays some frames, not the cycle
            mean_s = statistics.median(b - a for a, b in itertools.pairwise(times)) / 1e9
            expected = periods * self.link.period_s
            good = abs(mean_s - expected) <= 0.2 * expected
            ok = ok and good
            details.append(
                f"{name.value} every {mean_s * 1e3:.1f} ms (expected {expected * 1e3:g})"
            )
        self._verdict("cycle", ok, "; ".join(details))

    def _rule_crc(self) -> None:
        frames = self._drive_frames()
        bad = [d for _, d in frames if not d.crc_ok]
        self._verdict(
            "crc",
            bool(frames) and not bad,
            f"{len(bad)} of {len(frames)} drive frames with a wrong CRC",
        )

    def _rule_counter(self) -> None:
        faults = 0
        total = 0
        for name in (FrameName.MEASUREMENT, FrameName.STATUS):
            counters = [d.counter for _, d in self._drive_frames() if d.name is name]
            total += max(0, len(counters) - 1)
            faults += sum(
                1 for a, b in itertools.pairwise(counters) if (b - a) % COUNTER_MODULO != 1
            )
        self._verdict(
            "counter", total > 0 and faults == 0, f"{faults} of {total} counter steps not +1"
        )

    def _rule_range(self) -> None:
        def limits(signal_name: str) -> tuple[float, float]:
            signal = self.codec.message(FrameName.MEASUREMENT).get_signal_by_name(signal_name)
            assert signal.minimum is not None and signal.maximum is not None  # the DBC gives both
            return float(signal.minimum), float(signal.maximum)

        angle, current = limits("HandlebarAngle"), limits("MotorCurrent")
        out = 0
        ms = self.all.measurements()
        for m in ms:
            inside = (angle[0] <= m.angle_rad <= angle[1]) and (
                current[0] <= m.current_a <= current[1]
            )  # NaN compares False: non-finite and SNA are outside too
            out += not inside
        self._verdict(
            "range",
            bool(ms) and out == 0,
            f"{out} of {len(ms)} measurements non-finite, SNA or outside the DBC range",
        )


def format_verdicts(verdicts: list[Verdict]) -> str:
    """One line per rule: ``R8  watchdog ......... pass  (detail)``."""
    lines = []
    for v in verdicts:
        dots = "." * max(2, 16 - len(v.rule))
        lines.append(f"R{v.number:<2} {v.rule} {dots} {'pass' if v.passed else 'FAIL'}  {v.detail}")
    passed = sum(v.passed for v in verdicts)
    lines.append(f"{passed} of {len(verdicts)} rules pass")
    return "\n".join(lines)
