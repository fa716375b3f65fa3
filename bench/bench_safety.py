"""The stop paths under load, at full scale (issue 11): does the e-stop get through?

Each load runs against its own ``countersteer serve`` (simulated rig, no viewer, the shipped
config but the token) from this process and its workers, separately:

* none (the reference run);
* 200 WebSocket stream clients reading every sample (shipped cap of 64 clients, and raised to
  256 so all 200 are served);
* 20 000 half-open connections (slowloris: a partial request, a byte every 2 s, reopened
  whenever the server closes one), from worker processes;
* 32 threads flooding REST (status, gains, telemetry, and PUT of the unchanged gains);
* a 10 MB JSON body every second (alternately without and with the token).

Under each, ``--trials`` times: RUN at 8 m/s (hands-off stable), then ``POST`` to the e-stop
listener; the round trip (connect to last byte) and the ticks from the request to the first
ESTOP tick (the listener's answer, checked against the telemetry), sent from a probe process of
its own (the loads' generators would otherwise hold the probe's GIL). Over the whole load: the
loop's lateness (p99 and worst, from every tick's ``lateness_s``) and the faults latched other
than the e-stops themselves. Last, SIGTERM during RUN with 20 stream clients, a recording and a
trickled PUT body open: ticks from the signal to ESTOP and the time to exit.

    .venv/bin/python bench/bench_safety.py [--trials 30] [--seconds 20] [--only NAME ...]

Prints a markdown table and writes bench/results/safety.md.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.safety_loads import (  # noqa: E402 - after the path
    BigBodies,
    EStopProbe,
    HalfOpen,
    RestFlood,
    StreamClients,
    raise_own_fd_limit,
    wait_until,
)

RESULTS = ROOT / "bench" / "results" / "safety.md"
TOKEN = "bench-token"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Served:
    def __init__(self, data_dir: Path, env: dict[str, str] | None = None) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_path = data_dir.parent / f"{data_dir.name}.log"
        full = {
            **os.environ,
            "COUNTERSTEER_PATHS__DATA_DIR": str(data_dir),
            "COUNTERSTEER_SERVER__TOKEN": TOKEN,
            # the operator deadman (RUN needs a heartbeat lease) is not this bench's subject:
            # a lease the loads starve for less than a minute must not end RUN
            "COUNTERSTEER_SAFETY__OPERATOR_TIMEOUT_S": "60",
            **(env or {}),
        }
        self._log = open(self.log_path, "w")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "backend", "serve", "--port", str(self.port), "--no-viewer"],
            cwd=ROOT,
            env=full,
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )
        # no kept-alive connections: the floods close idle ones
        self.api = httpx.Client(
            base_url=self.url,
            headers={"Authorization": f"Bearer {TOKEN}"},
            timeout=httpx.Timeout(20, connect=2),
            limits=httpx.Limits(max_keepalive_connections=0),
        )
        wait_until(self._healthy, 60, "console started", 0.2)
        self.estop_url = self.call("GET", "/api/status").json()["estop_url"]
        self._beating = threading.Event()
        self._beater = threading.Thread(target=self._beat, name="operator", daemon=True)
        self._beater.start()

    def _beat(self) -> None:
        """The operator's lease, renewed every 0.2 s (on fresh connections: floods close idle
        ones)."""
        while not self._beating.wait(0.2):
            with contextlib.suppress(httpx.HTTPError):
                self.api.post("/api/operator/heartbeat", json={"holder": "bench"}, timeout=2)

    def _healthy(self) -> bool:
        if self.proc.poll() is not None:
            raise RuntimeError(f"serve exited:\n{self.output()}")
        try:
            return self.api.get("/healthz", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    def call(self, method: str, path: str, **kw: Any) -> httpx.Response:
        """With retries: under a flood a connection may be refused or closed."""
        last: Exception | None = None
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            try:
                return self.api.request(method, path, **kw)
            except httpx.HTTPError as exc:
                last = exc
                time.sleep(0.05)
        raise RuntimeError(f"{method} {path}: {last}")

    def status(self) -> dict[str, Any]:
        return self.call("GET", "/api/status").json()

    def to_run(self) -> None:
        for _ in range(3):
            st = self.status()
            if st["mode"] == "RUN":
                return
            if st["mode"] in ("FAULT", "ESTOP"):
                self.call("POST", "/api/reset")
            elif st["mode"] == "IDLE":
                self.call("POST", "/api/arm")
            try:
                wait_until(lambda: self.status()["mode"] == "RUN", 5, "RUN", 0.02)
                return
            except TimeoutError:
                continue
        raise RuntimeError(f"cannot reach RUN: {self.status()['fault']}")

    def samples_since(self, seq: int) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        while True:
            r = self.call("GET", "/api/telemetry", params={"since": seq, "limit": 10000}).json()
            out += r["samples"]
            if not r["samples"] or r["samples"][-1]["seq"] >= r["head_seq"]:
                return out
            seq = r["samples"][-1]["seq"]

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self) -> None:
        self._beating.set()
        self._beater.join(5)
        self.api.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()


@dataclass
class Row:
    load: str
    detail: str = ""
    rtt_s: list[float] = field(default_factory=list)
    ticks: list[int] = field(default_factory=list)
    failed: int = 0
    arm_failures: int = 0  # RUN not reached (REST unreachable, or a fault held): not tried
    rearmed_paused: int = 0  # re-armed with the load lifted (then restored) before the e-stop
    lateness_p99_s: float = float("nan")
    lateness_max_s: float = float("nan")
    faults: dict[str, int] = field(default_factory=dict)
    load_stats: dict[str, Any] = field(default_factory=dict)


def _merge_stats(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Counters of a load restarted between trials, summed (other values: the latest)."""
    out = dict(a)
    for k, v in b.items():
        summed = isinstance(v, int) and isinstance(out.get(k), int) and k != "connections"
        out[k] = out[k] + v if summed else v
    return out


def quantile(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def measure(
    name: str,
    make_load: Any,
    trials: int,
    seconds: float,
    env: dict[str, str],
    probe: EStopProbe,
    rearm_paused: bool = False,
) -> Row:
    row = Row(name)
    with tempfile.TemporaryDirectory(prefix="bench-safety-") as tmp:
        srv = Served(Path(tmp) / "data", env)
        try:
            srv.call("PUT", "/api/speed", json={"speed_m_s": 8.0})
            time.sleep(2.0)  # let the start-up transient pass before the window opens
            st = srv.status()
            seq0, t0 = st["seq"], st["time_s"]
            srv.to_run()  # the first e-stop is under the load whatever REST can do then
            load = make_load(srv.url) if make_load else None
            if load is not None:
                load.start()
            try:
                end = time.monotonic() + seconds
                done = 0
                while done < trials or time.monotonic() < end:
                    if done:
                        try:
                            srv.to_run()
                        except RuntimeError:
                            if rearm_paused and load is not None:
                                # the load keeps REST out (slowloris at the cap: by design only
                                # the listener gets through): lift it, re-arm, bring it back
                                row.load_stats = _merge_stats(row.load_stats, load.stats())
                                load.stop()
                                srv.to_run()
                                load = make_load(srv.url)
                                load.start()
                                row.rearmed_paused += 1
                            else:
                                row.arm_failures += 1
                                done += 1
                                if row.arm_failures >= 3:
                                    break
                                continue
                    time.sleep(0.2)  # some RUN ticks under the load before the stop
                    res = probe.estop(srv.estop_url)
                    done += 1
                    if res.ok and res.ticks_to_estop is not None:
                        row.rtt_s.append(res.round_trip_s)
                        row.ticks.append(res.ticks_to_estop)
                    else:
                        row.failed += 1
            finally:
                if load is not None:
                    row.load_stats = _merge_stats(row.load_stats, load.stats())
                    load.stop()
            samples = srv.samples_since(seq0)
            late = [s["lateness_s"] for s in samples if s["lateness_s"] is not None]
            row.lateness_p99_s = quantile(late, 0.99)
            row.lateness_max_s = max(late) if late else float("nan")
            metrics = srv.call("GET", "/metrics").text
            row.load_stats["server"] = {
                ln.split("{", 1)[1].split("}")[0]: int(float(ln.rsplit(" ", 1)[1]))
                for ln in metrics.splitlines()
                if ln.startswith(("countersteer_connections_total", "countersteer_stream_"))
                and "{" in ln
            }
            for f in srv.status()["fault_history"]:
                if f["code"] != "ESTOP" and f["time_s"] >= t0:
                    row.faults[f["code"]] = row.faults.get(f["code"], 0) + 1
        finally:
            srv.stop()
    return row


@dataclass
class Paired:
    """Loop lateness with the 10 MB bodies on and off in alternating windows of one server run:
    the machine's load drifts between separate runs (the others' work on a shared host), so the
    issue's "within 1 ms of the same run without them" is judged window against window."""

    windows: int
    window_s: float
    on_s: list[float] = field(default_factory=list)
    off_s: list[float] = field(default_factory=list)
    answers: dict[str, int] = field(default_factory=dict)
    faults: dict[str, int] = field(default_factory=dict)

    def line(self) -> str:
        on, off = (1000 * quantile(v, 0.99) for v in (self.on_s, self.off_s))
        faults = ", ".join(f"{k} ×{v}" for k, v in self.faults.items()) or "none"
        return (
            f"Paired run ({self.windows} alternating {self.window_s:g} s windows, RUN at 8 m/s, "
            f"no e-stops): loop p99 lateness {on:.2f} ms with 10 MB bodies "
            f"({len(self.on_s)} ticks; answers {self.answers}) and {off:.2f} ms without "
            f"({len(self.off_s)} ticks): {on - off:+.2f} ms (issue 11 asks ≤ 1 ms); worst "
            f"{1000 * max(self.on_s, default=float('nan')):.1f} / "
            f"{1000 * max(self.off_s, default=float('nan')):.1f} ms; faults latched: {faults}."
        )


def measure_bodies_paired(windows: int, window_s: float) -> Paired:
    out = Paired(windows, window_s)
    with tempfile.TemporaryDirectory(prefix="bench-safety-") as tmp:
        srv = Served(Path(tmp) / "data")
        try:
            srv.call("PUT", "/api/speed", json={"speed_m_s": 8.0})
            time.sleep(2.0)
            st = srv.status()
            t0 = st["time_s"]
            srv.to_run()
            marks: list[tuple[int, bool]] = []
            for k in range(windows):
                on = k % 2 == 1
                marks.append((srv.status()["seq"], on))
                if not on:
                    time.sleep(window_s)
                    continue
                load = BigBodies(srv.url, token=TOKEN if k % 4 == 1 else None)
                load.start()
                time.sleep(window_s)
                load.stop()
                for answer, n in load.answers.items():
                    out.answers[answer] = out.answers.get(answer, 0) + n
            marks.append((srv.status()["seq"], False))
            samples = srv.samples_since(marks[0][0])
            for (first, on), (last, _) in itertools.pairwise(marks):
                late = [
                    s["lateness_s"]
                    for s in samples
                    if first <= s["seq"] < last and s["lateness_s"] is not None
                ]
                (out.on_s if on else out.off_s).extend(late)
            for f in srv.status()["fault_history"]:
                if f["time_s"] >= t0:
                    out.faults[f["code"]] = out.faults.get(f["code"], 0) + 1
        finally:
            srv.stop()
    return out


def measure_sigterm(trials: int) -> Row:
    row = Row("SIGTERM in RUN", "20 streams, a recording, a trickled PUT body open")
    exits: list[float] = []
    for _ in range(trials):
        with tempfile.TemporaryDirectory(prefix="bench-safety-") as tmp:
            srv = Served(Path(tmp) / "data", {"COUNTERSTEER_SERVER__BODY_TIMEOUT_S": "60"})
            srv.call("PUT", "/api/speed", json={"speed_m_s": 8.0})
            time.sleep(1.0)
            srv.to_run()
            srv.call("POST", "/api/recordings/start", json={})
            streams = StreamClients(srv.url, 20)
            streams.start()
            trickle = socket.create_connection(("127.0.0.1", srv.port))
            trickle.sendall(
                b"PUT /api/gains HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json"
                b"\r\nContent-Length: 60000\r\nAuthorization: Bearer "
                + TOKEN.encode()
                + b"\r\n\r\n{"
            )
            time.sleep(0.5)
            t0 = time.monotonic()
            srv.proc.send_signal(signal.SIGTERM)
            srv.proc.wait(10)
            exits.append(time.monotonic() - t0)
            trickle.close()
            streams.stop()
            out = srv.output()
            srv.stop()
            line = next((ln for ln in out.splitlines() if ln.startswith("SIGTERM: e-stop")), "")
            nums = [int(w) for w in line.replace(")", " ").split() if w.isdigit()]
            if len(nums) == 2:
                row.ticks.append(nums[0] - nums[1])
            else:
                row.failed += 1
    row.load_stats = {"exit_s": [round(e, 3) for e in exits]}
    row.rtt_s = exits  # shown as the "round trip" of this row: signal → process gone
    return row


LOADS: dict[str, tuple[str, Any, dict[str, str]]] = {
    "none": ("reference run", None, {}),
    "streams-200": ("200 clients, shipped cap 64", lambda u: StreamClients(u, 200), {}),
    "streams-200-cap256": (
        "200 clients, cap raised to 256",
        lambda u: StreamClients(u, 200),
        {"COUNTERSTEER_SERVER__MAX_STREAM_CLIENTS": "256"},
    ),
    "half-open-20000": ("20 000 slowloris connections", lambda u: HalfOpen(u, 20000), {}),
    "rest-32": ("32 threads flooding REST", lambda u: RestFlood(u, 32, token=TOKEN), {}),
    "bodies-10MB": (
        "10 MB body every second",
        lambda u: _AlternatingBodies(u),
        {},
    ),
}


class _AlternatingBodies:
    """10 MB every second, alternately as an anonymous client (401) and with the token (413)."""

    def __init__(self, url: str) -> None:
        self.loads = [BigBodies(url, period_s=2.0), BigBodies(url, period_s=2.0, token=TOKEN)]

    def start(self) -> None:
        self.loads[0].start()
        time.sleep(1.0)
        self.loads[1].start()

    def stop(self) -> None:
        for load in self.loads:
            load.stop()

    def stats(self) -> dict[str, Any]:
        return {
            "anonymous": self.loads[0].stats()["answers"],
            "token": self.loads[1].stats()["answers"],
        }


def table(rows: list[Row]) -> list[str]:
    lines = [
        "| load | detail | e-stops | round trip p50 / p99 / max [ms] | ticks request→ESTOP "
        "(max) | loop lateness p99 / worst [ms] | faults latched |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ms = [1000 * v for v in r.rtt_s]
        worst = max(ms, default=float("nan"))
        ticks = f"{max(r.ticks)} ({dict(sorted(_count(r.ticks).items()))})" if r.ticks else "-"
        faults = ", ".join(f"{k} ×{v}" for k, v in r.faults.items()) or "none"
        lines.append(
            f"| {r.load} | {r.detail} | {len(r.rtt_s)} ok, {r.failed} failed"
            f"{f', {r.arm_failures} trials not re-armed' if r.arm_failures else ''}"
            f"{f', {r.rearmed_paused} re-armed with the load lifted' if r.rearmed_paused else ''}"
            " | "
            f"{quantile(ms, 0.5):.1f} / {quantile(ms, 0.99):.1f} / {worst:.1f} | "
            f"{ticks} | {1000 * r.lateness_p99_s:.2f} / {1000 * r.lateness_max_s:.1f} | {faults} |"
        )
    return lines


def _count(values: list[int]) -> dict[int, int]:
    out: dict[int, int] = {}
    for v in values:
        out[v] = out.get(v, 0) + 1
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=30, help="e-stops per load (default 30)")
    ap.add_argument("--seconds", type=float, default=20.0, help="least time under each load")
    ap.add_argument("--sigterm-trials", type=int, default=3)
    ap.add_argument(
        "--only", nargs="*", help=f"loads among {', '.join(LOADS)}, bodies-paired, sigterm"
    )
    ap.add_argument("--paired-windows", type=int, default=10, help="on/off windows of 6 s")
    args = ap.parse_args()
    raise_own_fd_limit()
    probe = EStopProbe()  # e-stops sent from a process the loads' generators do not share
    rows: list[Row] = []
    for name, (detail, make, env) in LOADS.items():
        if args.only and name not in args.only:
            continue
        print(f"load {name} ...", flush=True)
        try:
            row = measure(
                name, make, args.trials, args.seconds, env, probe, name.startswith("half-open")
            )
        except Exception as exc:  # one load that cannot run must not lose the others' rows
            row = Row(name, load_stats={"error": f"{type(exc).__name__}: {exc}"})
        row.detail = detail
        rows.append(row)
        print("\n".join(table([row])[2:]), "\n   ", json.dumps(row.load_stats), flush=True)
    paired = None
    if not args.only or "bodies-paired" in args.only:
        print("bodies-paired ...", flush=True)
        paired = measure_bodies_paired(args.paired_windows, 6.0)
        print(paired.line(), flush=True)
    probe.close()
    if not args.only or "sigterm" in args.only:
        print("SIGTERM ...", flush=True)
        row = measure_sigterm(args.sigterm_trials)
        rows.append(row)
        print("\n".join(table([row])[2:]), "\n   ", json.dumps(row.load_stats), flush=True)
    ref = next((r for r in rows if r.load == "none"), None)
    bodies = next((r for r in rows if r.load == "bodies-10MB"), None)
    load1 = os.getloadavg()[0]
    out = [
        "# Safety: the stop paths under load (bench/bench_safety.py)",
        "",
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {platform.node()}, "
        f"{os.cpu_count()} cores, Python {platform.python_version()}; 1-min load average "
        f"{load1:.1f} at the end (the machine is shared: other jobs ran meanwhile). "
        f"{args.trials} e-stops per load, at least {args.seconds:g} s under each; simulated "
        "rig at 100 Hz, RUN at 8 m/s. Round trip: connect to the listener's last byte (the "
        "answer is sent once the loop shows ESTOP). Ticks: from the last tick completed when "
        "the request arrived to the first ESTOP tick (1 = the next tick). SIGTERM row: round "
        "trip = signal to process exit, ticks = signal to ESTOP.",
        "",
        *table(rows),
        "",
    ]
    if ref and bodies:
        diff = 1000 * (bodies.lateness_p99_s - ref.lateness_p99_s)
        out.append(
            f"Loop p99 lateness with 10 MB bodies minus the reference run: {diff:+.2f} ms "
            "(separate servers minutes apart: the host's load drifts between them; the paired "
            "run below is the measure)."
        )
        out.append("")
    if paired is not None:
        out.append(paired.line())
        out.append("")
    out.append("Load details (what the load generators saw):")
    out.append("")
    for r in rows:
        out.append(f"- {r.load}: `{json.dumps(r.load_stats)}`")
    text = "\n".join(out) + "\n"
    print(text)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    if args.only:  # a partial run: its rows go into the last full run's file, marked
        text = _merged_into(RESULTS.read_text() if RESULTS.exists() else text, rows)
    RESULTS.write_text(text)
    return 0


def _merged_into(previous: str, rows: list[Row]) -> str:
    """The previous results with the rows of ``rows`` replaced (or added), each marked with
    when it was rerun."""
    stamp = time.strftime("%H:%M UTC", time.gmtime())
    fresh = {r.load: line for r, line in zip(rows, table(rows)[2:], strict=True)}
    lines = previous.splitlines()
    for i, line in enumerate(lines):
        name = line.split("|")[1].strip() if line.startswith("| ") else None
        if name in fresh:
            cells = fresh.pop(name).split(" | ")
            cells[1] += f" (rerun {stamp}, load {os.getloadavg()[0]:.1f})"
            lines[i] = " | ".join(cells)
    last_row = max(i for i, line in enumerate(lines) if line.startswith("| "))
    for line in fresh.values():
        last_row += 1
        lines.insert(last_row, line)
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
