"""Latency and jitter of the threaded simulated rig over the virtual CAN bus.

Two runs, each a console thread against absolute deadlines and the simulated drive in its own
thread (both at 100 Hz, unsynchronised, as with a real drive):

* ``loop``: the console ticks at 100 Hz like the control loop (read, command, heartbeat);
  the round trip is "command written" → "first measurement that applied it, seen by a tick";
  it includes up to one drive period (waiting for the drive's step) and up to one loop period
  (waiting for the loop's next read), so 0–20 ms is expected.
* ``poll``: the console polls every 0.5 ms: the same round trip without the loop's wait, and the
  one-way delivery drive → console (drive's send → console's receipt; ± the 0.5 ms poll).

* ``two-process``: ``countersteer drive`` in its own process on python-can's socketcand client
  and the socketcand stand-in of tests/socketcand_server.py (loopback TCP), this process the
  console: voltage steps (±1.5 V for 100 ms, then 200 ms disabled) every 300 ms; the round
  trip is "step command sent"
  → "first measurement whose current answers it (|i| > 0.5 A)", polled every 0.5 ms. No side
  channel crosses the processes: the answer is read off the physics.

Usage: ``.venv/bin/python bench/bench_can.py [--seconds 10]``; prints a table and writes
``bench/results/can.md``. Figures from a shared machine are noisy: read them as magnitudes.
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np

from backend.rig.can_rig import CanRig, CanRigConfig
from backend.rig.codec import MeasurementFrame
from backend.rig.simulated import SimulatedRig

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).resolve().parent / "results" / "can.md"
sys.path.insert(0, str(ROOT / "tests"))
from socketcand_server import SocketcandServer  # noqa: E402  (the test's bus, on purpose)

STEP_V = 1.5
ANSWER_A = 0.5  # the current one period after a 1.5 V step is ~3 A; noise ~10 mA


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def two_process(seconds: float) -> dict:
    """The round trip across two processes (see the module docstring)."""
    with SocketcandServer() as server:
        options = {"host": "127.0.0.1", "port": server.port, "tcp_tune": True}
        drive = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "backend",
                "drive",
                "--interface",
                "socketcand",
                "--channel",
                "can0",
                "--control-port",
                str(_free_port()),
                *[f"--option={k}={v}" for k, v in options.items()],
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert drive.stdout is not None
        drive.stdout.readline()
        rig = CanRig(
            CanRigConfig(
                interface="socketcand",
                channel="can0",
                bus_kwargs=options,
                measurement_timeout_s=None,
                status_timeout_s=None,
            )
        )
        round_trips: list[float] = []
        faults: Counter[str] = Counter()
        try:
            period_ns = 10_000_000
            deadline = time.perf_counter_ns()
            end = deadline + round(seconds * 1e9)
            k = 0
            voltage, sign = 0.0, 1.0
            step_sent_ns: int | None = None
            last_index = 0
            while deadline < end:
                phase = k % 30
                if phase == 0:
                    voltage, sign = sign * STEP_V, -sign
                    step_sent_ns = time.perf_counter_ns()
                elif phase == 10:
                    voltage = 0.0
                # rest phases disabled: each step is a re-arm edge, so a watchdog trip from a
                # stall of this process costs one step, not the rest of the run
                rig.write_command(voltage, phase < 10)
                if k % 10 == 0:
                    rig.send_heartbeat("RUN")
                deadline += period_ns
                while (now := time.perf_counter_ns()) < deadline:
                    m = rig.read_latest()
                    if m is not None and m.sample_index != last_index:
                        last_index = m.sample_index
                        answered = abs(m.current_a) > ANSWER_A and m.current_a * voltage > 0
                        if step_sent_ns is not None and answered:
                            round_trips.append((m.rx_time_ns - step_sent_ns) / 1e6)
                            step_sent_ns = None
                    time.sleep(min(0.0005, max(0.0, (deadline - now) / 1e9)))
                k += 1
            for f in rig.poll_faults():
                faults[f.code.value] += 1
        finally:
            rig.write_command(0.0, False)
            rig.close()
            drive.terminate()
            drive.wait(timeout=20)
    return {"round_trip_ms": np.array(round_trips), "faults": dict(faults)}


def run(seconds: float, poll_s: float | None) -> dict:
    """One run; ``poll_s`` None: 100 Hz loop ticks, else poll at that interval."""
    rig = SimulatedRig()
    period = rig.period_s
    sends: dict[int, int] = {}  # command counter → perf_counter_ns of the latest send with it
    round_trips_ms: list[float] = []
    delivery_ms: list[float] = []
    tick_lateness_ms: list[float] = []
    faults: Counter[str] = Counter()
    seen_commands: set[tuple[int, int]] = set()
    stop = threading.Event()

    def console() -> None:
        counter = 0
        last_index = 0
        next_cmd = time.perf_counter()
        deadline = time.perf_counter()
        interval = poll_s if poll_s is not None else period
        k = 0
        while not stop.is_set():
            now = time.perf_counter()
            if poll_s is None:
                tick_lateness_ms.append((now - deadline) * 1e3)
            m = rig.read_latest()
            if m is not None and m.sample_index != last_index:
                last_index = m.sample_index
                info = rig.drive.published_info(_payload(rig, m))
                if info is not None:
                    if poll_s is not None:
                        delivery_ms.append((m.rx_time_ns - info.publish_time_ns) / 1e6)
                    c = info.command_counter
                    if c is not None and c in sends:
                        key = (c, sends[c])
                        if key not in seen_commands:  # first measurement that applied it
                            seen_commands.add(key)
                            round_trips_ms.append((m.rx_time_ns - sends[c]) / 1e6)
            if now >= next_cmd:  # commands at 100 Hz in both runs
                rig.write_command(1.0 + 0.001 * (k % 100), True)
                sends[counter] = time.perf_counter_ns()
                counter = (counter + 1) % 16
                if k % 10 == 0:
                    rig.send_heartbeat("RUN")
                k += 1
                next_cmd += period
            for f in rig.poll_faults():
                faults[str(f.code)] += 1
            deadline += interval
            late = time.perf_counter() - deadline
            if late > interval:  # skip missed ticks, as the loop does
                deadline += (late // interval) * interval
            stop.wait(max(0.0, deadline - time.perf_counter()))

    thread = threading.Thread(target=console, name="bench-console")
    thread.start()
    stop.wait(seconds)
    stop.set()
    thread.join()
    drive_thread = rig.thread
    assert drive_thread is not None
    steps = np.diff(np.array(drive_thread.step_start_ns)) / 1e6
    result = {
        "round_trip_ms": np.array(round_trips_ms),
        "delivery_ms": np.array(delivery_ms),
        "drive_jitter_ms": np.abs(steps - period * 1e3),
        "tick_lateness_ms": np.array(tick_lateness_ms),
        "drive_overruns": drive_thread.overruns,
        "drive_steps": drive_thread.steps,
        "faults": dict(faults),
    }
    rig.close()
    return result


def baseline(seconds: float, period_s: float = 0.01) -> np.ndarray:
    """Lateness of a bare sleep loop: what the machine itself allows right now."""
    lateness = []
    deadline = time.perf_counter()
    end = deadline + seconds
    while deadline < end:
        deadline += period_s
        time.sleep(max(0.0, deadline - time.perf_counter()))
        lateness.append((time.perf_counter() - deadline) * 1e3)
    return np.array(lateness)


def _payload(rig: SimulatedRig, m) -> bytes:
    """The payload of the frame ``m`` came from: re-encoded (the codec is deterministic)."""
    return bytes(
        rig.can.codec.encode(
            MeasurementFrame(angle_rad=m.angle_rad, current_a=m.current_a, counter=m.counter),
            strict=False,
        ).data
    )


def stats(x: np.ndarray) -> str:
    if x.size == 0:
        return "| – | – | – | – | 0 |"
    p50, p99 = np.percentile(x, [50, 99])
    return f"| {p50:.3f} | {p99:.3f} | {x.max():.3f} | {x.mean():.3f} | {x.size} |"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="length of the loop run")
    parser.add_argument("--poll-seconds", type=float, default=3.0, help="length of the poll run")
    parser.add_argument(
        "--two-process-seconds", type=float, default=30.0, help="length of the two-process run"
    )
    parser.add_argument(
        "--switch-interval",
        type=float,
        default=0.0005,
        help="sys.setswitchinterval, as the service sets it (loop.switch_interval_s)",
    )
    args = parser.parse_args(argv)
    sys.setswitchinterval(args.switch_interval)
    bare = baseline(3.0)
    loop = run(args.seconds, None)
    poll = run(args.poll_seconds, 0.0005)
    logging.getLogger("can.interfaces.socketcand").setLevel(logging.ERROR)  # split TCP reads
    across = two_process(args.two_process_seconds)
    load = os.getloadavg()
    lines = [
        "# CAN rig latency and jitter (simulated drive: threaded on the virtual bus, and as a "
        "process over socketcand; 100 Hz)",
        "",
        f"`bench/bench_can.py --seconds {args.seconds:g} --poll-seconds {args.poll_seconds:g}"
        f" --two-process-seconds {args.two_process_seconds:g}"
        f" --switch-interval {args.switch_interval:g}` — Python {platform.python_version()}, "
        f"{os.cpu_count()} CPUs, "
        f"load average {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} at the end.",
        "",
        "| quantity (ms) | p50 | p99 | max | mean | n |",
        "|---|---|---|---|---|---|",
        *(
            f"| {label} {stats(values)}"
            for label, values in (
                ("baseline: bare 100 Hz sleep loop lateness, 3 s, no rig", bare),
                ("round trip, 100 Hz loop (command → applied → read)", loop["round_trip_ms"]),
                ("loop tick lateness (console thread)", loop["tick_lateness_ms"]),
                ("drive step jitter, loop run (abs(interval − 10 ms))", loop["drive_jitter_ms"]),
                ("round trip, 0.5 ms poll (command → applied → received)", poll["round_trip_ms"]),
                ("delivery drive → console, 0.5 ms poll", poll["delivery_ms"]),
                ("drive step jitter, poll run", poll["drive_jitter_ms"]),
                (
                    "round trip across two processes (socketcand, loopback TCP): "
                    "step command → first measurement answering it",
                    across["round_trip_ms"],
                ),
            )
        ),
        "",
        f"Drive overruns (whole periods skipped): loop run {loop['drive_overruns']} of "
        f"{loop['drive_steps']} steps, poll run {poll['drive_overruns']} of {poll['drive_steps']}.",
        f"Faults seen by the console: loop run {loop['faults'] or 'none'}, "
        f"poll run {poll['faults'] or 'none'}, two-process run {across['faults'] or 'none'}.",
        "",
        "The loop round trip is bounded below by the drive's period phase and the loop's read "
        "phase (0–20 ms by construction); the transport itself is the delivery row. Across "
        "processes the round trip holds the drive's period phase (0–10 ms) plus the TCP relay "
        "both ways.",
    ]
    text = "\n".join(lines) + "\n"
    sys.stdout.write(text)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
