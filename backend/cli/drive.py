"""``countersteer drive``: the reference drive (simulated handlebar, virtual rider, fault
injection) as its own process on any python-can bus, until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from typing import Any

NAME = "drive"
HELP = "run the reference (simulated) drive on a python-can bus, with a control API"


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--interface", required=True, help="python-can interface, e.g. socketcan")
    p.add_argument("--channel", required=True, help="python-can channel, e.g. can0")
    p.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an option for can.Bus (repeatable), e.g. --option host=127.0.0.1 --option port=29536",
    )
    p.add_argument("--bitrate", type=int, default=500_000, help="for interfaces that set it")


def parse_options(items: list[str]) -> dict[str, Any]:
    """``["host=1.2.3.4", "port=29536"]`` → a dict (values converted by the interface's types)."""
    from backend.cli import UsageError

    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--option {item!r}: expected KEY=VALUE")
        out[key.strip()] = value
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--period-ms", type=float, default=10.0, help="drive period (default 10)")
    p.add_argument("--watchdog-periods", type=int, default=3, help="silent periods to trip (3)")
    p.add_argument("--seed", type=int, help="sensor-noise seed (default handlebar.toml's)")
    p.add_argument("--control-port", type=int, default=0, help="control API port (0: any free)")
    p.add_argument(
        "--defect",
        action="append",
        default=[],
        help="break one rule on purpose to see drive-check fail it (repeatable): "
        "cycle, crc, counter, range, init, sign, watchdog, enable_edge, estop, command_checks",
    )


def run(args: argparse.Namespace) -> int:
    from backend.cli import UsageError
    from backend.drive.reference import ReferenceDrive, ReferenceDriveConfig
    from backend.rig.can_rig import RigOpenError
    from backend.rig.sim_drive import DriveDefect

    if not 0 <= args.control_port <= 65535:
        raise UsageError("--control-port must be within 0..65535")
    if not (args.period_ms > 0 and args.watchdog_periods >= 1):
        raise UsageError("--period-ms must be positive and --watchdog-periods at least 1")
    try:
        defects = frozenset(DriveDefect(d) for d in args.defect)
    except ValueError as exc:
        raise UsageError(f"--defect: {exc}") from None
    config = ReferenceDriveConfig(
        interface=args.interface,
        channel=args.channel,
        options=parse_options(args.option),
        bitrate=args.bitrate,
        period_s=args.period_ms / 1e3,
        watchdog_periods=args.watchdog_periods,
        seed=args.seed,
        control_port=args.control_port,
        defects=defects,
    )
    try:
        drive = ReferenceDrive(config)
    except RigOpenError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"control port {args.control_port}: {exc.strerror or exc}") from None
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    drive.start()
    broken = f", defects: {', '.join(sorted(defects))}" if defects else ""
    print(
        f"Countersteer reference drive on {args.interface} {args.channel}, "
        f"period {args.period_ms:g} ms, watchdog {args.watchdog_periods} periods{broken}"
    )
    print(f"  control: 127.0.0.1:{drive.control.port}", flush=True)
    try:
        while not stop.wait(0.5):
            if not drive.thread.alive:
                sys.stderr.write("countersteer drive: the drive thread stopped\n")
                return 1
    finally:
        drive.close()
    print("Countersteer reference drive stopped.", flush=True)
    return 0
