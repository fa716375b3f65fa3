"""``countersteer drive-check``: the conformance check of a drive on a python-can bus (the
rules of docs/can.md "What the drive must do"), pass/fail per rule. Exit 0 when all pass.

No person at the bar: the check applies ±2 V for 0.3 s and 1 V otherwise, and leaves the drive
disabled. Run it on a freshly powered drive (rule 6 judges the state before any command) and
with the console stopped (only the drive and the checker on the bus)."""

from __future__ import annotations

import argparse

from backend.cli.drive import add_bus_arguments, parse_options

NAME = "drive-check"
HELP = "check a drive on a python-can bus against the CAN contract, pass/fail per rule"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--period-ms", type=float, default=10.0, help="command period (default 10)")


def run(args: argparse.Namespace) -> int:
    from backend.cli import UsageError
    from backend.drive.check import DriveChecker, WallClockLink, format_verdicts
    from backend.rig.can_rig import CanRigConfig, RigOpenError, open_bus

    if not args.period_ms > 0:
        raise UsageError("--period-ms must be positive")
    try:
        bus = open_bus(
            CanRigConfig(
                interface=args.interface,
                channel=args.channel,
                bitrate=args.bitrate,
                bus_kwargs=parse_options(args.option),
            )
        )
    except RigOpenError as exc:
        raise UsageError(str(exc)) from None
    print(f"drive-check on {args.interface} {args.channel}, command period {args.period_ms:g} ms")
    try:
        verdicts = DriveChecker(WallClockLink(bus, args.period_ms / 1e3)).check()
    finally:
        bus.shutdown()
    print(format_verdicts(verdicts), flush=True)
    return 0 if all(v.passed for v in verdicts) else 1
