"""Control-loop timing while the console serves: the figures behind issue 5/7/8's targets.

Each scenario starts the real ``countersteer serve`` (simulated rig) in its own process, loads
it from this process (so the load generator does not share the server's GIL), records for the
whole window, and reads the loop's own timing figures from /api/status at the end.

    .venv/bin/python bench/bench_loop.py [--seconds 60] [--only NAME ...]

Scenarios: idle at 100 and 500 Hz; "dashboards": 5 stream clients (decimation 2, the
dashboard's) + 5 viser clients, at 100 and 500 Hz, with the shipped GIL switch interval and with
Python's default; "load": 20 stream clients (every sample) + ~100 REST requests/s (issue 8).
Columns: loop lateness p50/p99/max, overruns and missed cycles, compute per tick, faults,
stream gaps (seq holes seen by clients), recording contiguity, server RSS growth.
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import io
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import viser
import websockets

from backend.client import CountersteerClient

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Scenario:
    name: str
    rate_hz: float
    streams: int = 0
    decimation: int = 1
    viser_clients: int = 0
    rest_per_s: float = 0.0
    switch_interval_s: float = 0.0005
    viewer: bool = True
    realtime_priority: int | None = None  # SCHED_FIFO priority; None: the config's (50)
    cpu_hogs: int = 0  # busy processes beside the server: a loaded machine
    retune_per_s: float = 0.0  # PUT /api/controller (kind paper ⇄ transparent): loop checks
    blas_threads: int | None = None  # OPENBLAS_NUM_THREADS; None: the console's own (one)


# Names without a suffix run the shipped config (loop on SCHED_FIFO); "-normal" forces normal
# priority, for comparison in the same run.
SCENARIOS = [
    Scenario("idle-100", 100.0, viewer=False),
    Scenario("idle-500", 500.0, viewer=False),
    Scenario("dashboards-100", 100.0, streams=5, decimation=2, viser_clients=5),
    Scenario(
        "dashboards-100-normal",
        100.0,
        streams=5,
        decimation=2,
        viser_clients=5,
        realtime_priority=0,
    ),
    Scenario(
        "dashboards-100-normal-gil5ms",
        100.0,
        streams=5,
        decimation=2,
        viser_clients=5,
        realtime_priority=0,
        switch_interval_s=0.005,
    ),
    Scenario("dashboards-500", 500.0, streams=5, decimation=2, viser_clients=5),
    Scenario("load-100", 100.0, streams=20, decimation=1, rest_per_s=100.0),
    Scenario(
        "load-100-normal", 100.0, streams=20, decimation=1, rest_per_s=100.0, realtime_priority=0
    ),
    Scenario("dashboards-100-2hogs", 100.0, streams=5, decimation=2, viser_clients=5, cpu_hogs=2),
    # controller changes while riding: each runs the whole-loop checks on the web side; the
    # "-blas2" twin lets OpenBLAS start its thread pool (the default before session 8)
    Scenario("retune-100-2hogs", 100.0, streams=5, decimation=2, cpu_hogs=2, retune_per_s=2.0),
    Scenario(
        "retune-100-2hogs-blas2",
        100.0,
        streams=5,
        decimation=2,
        cpu_hogs=2,
        retune_per_s=2.0,
        blas_threads=2,
    ),
    Scenario(
        "dashboards-100-2hogs-normal",
        100.0,
        streams=5,
        decimation=2,
        viser_clients=5,
        cpu_hogs=2,
        realtime_priority=0,
    ),
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


class Server:
    def __init__(self, sc: Scenario, data_dir: Path) -> None:
        self.port, self.viser_port = free_port(), free_port()
        env = {
            **os.environ,
            "COUNTERSTEER_LOOP__RATE_HZ": str(sc.rate_hz),
            "COUNTERSTEER_LOOP__SWITCH_INTERVAL_S": str(sc.switch_interval_s),
            "COUNTERSTEER_PATHS__DATA_DIR": str(data_dir),
        }
        if sc.realtime_priority is not None:
            env["COUNTERSTEER_LOOP__REALTIME_PRIORITY"] = str(sc.realtime_priority)
        if sc.blas_threads is not None:
            env["OPENBLAS_NUM_THREADS"] = str(sc.blas_threads)
        args = [
            sys.executable,
            "-m",
            "backend",
            "serve",
            "--host",
            "127.0.0.1",
            "--port",
            str(self.port),
            "--viser-port",
            str(self.viser_port),
            "--log-level",
            "warning",
        ]
        if not sc.viewer:
            args.append("--no-viewer")
        self.proc = subprocess.Popen(
            args, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        self.url = f"http://127.0.0.1:{self.port}"
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{self.url}/healthz", timeout=1).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        self.stop()
        raise RuntimeError("server did not start")

    def stop(self) -> str:
        self.proc.terminate()
        try:
            out, _ = self.proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        return out or ""


async def stream_client(url: str, decimation: int, stop: float, gaps: list[int]) -> None:
    async with websockets.connect(
        url.replace("http://", "ws://", 1) + f"/api/stream?decimation={decimation}", max_size=2**24
    ) as ws:
        last = None
        while time.monotonic() < stop:
            msg = json.loads(await ws.recv())
            if msg["type"] != "samples":
                continue
            for s in msg["samples"]:
                if last is not None and s["seq"] != last + decimation:
                    gaps.append(s["seq"] - last)
                last = s["seq"]


async def viser_client(port: int, stop: float, received: list[int]) -> None:
    async with websockets.connect(
        f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=2**26
    ) as ws:
        n = 0
        while time.monotonic() < stop:
            try:
                await asyncio.wait_for(ws.recv(), timeout=1.0)
                n += 1
            except TimeoutError:
                continue
        received.append(n)


async def rest_client(url: str, per_s: float, stop: float, errors: list[int]) -> None:
    paths = ["/api/status", "/api/telemetry?limit=100", "/healthz", "/metrics", "/api/gains"]
    async with httpx.AsyncClient(base_url=url, timeout=5) as client:
        k = 0
        period = 1.0 / per_s
        nxt = time.monotonic()
        while time.monotonic() < stop:
            r = await client.get(paths[k % len(paths)])
            if r.status_code >= 500:
                errors.append(r.status_code)
            k += 1
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))


async def retune_client(url: str, per_s: float, stop: float, errors: list[int]) -> None:
    """Switch the controller kind back and forth: every switch is checked on the whole loop
    (and at each candidate delay of the live delay check) before it is applied."""
    async with httpx.AsyncClient(base_url=url, timeout=10) as client:
        k = 0
        nxt = time.monotonic()
        while time.monotonic() < stop:
            kind = ("transparent", "paper")[k % 2]
            r = await client.put("/api/controller", json={"kind": kind})
            if r.status_code >= 500:
                errors.append(r.status_code)
            k += 1
            nxt += 1.0 / per_s
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))


async def drive(sc: Scenario, srv: Server, seconds: float) -> dict[str, object]:
    stop = time.monotonic() + seconds
    gaps: list[int] = []
    viser_msgs: list[int] = []
    errors: list[int] = []
    tasks = [stream_client(srv.url, sc.decimation, stop, gaps) for _ in range(sc.streams)]
    tasks += [viser_client(srv.viser_port, stop, viser_msgs) for _ in range(sc.viser_clients)]
    if sc.rest_per_s:
        tasks.append(rest_client(srv.url, sc.rest_per_s, stop, errors))
    if sc.retune_per_s:
        tasks.append(retune_client(srv.url, sc.retune_per_s, stop, errors))
    tasks.append(asyncio.sleep(seconds))
    await asyncio.gather(*tasks)
    return {"gaps": len(gaps), "viser_msgs": sum(viser_msgs), "errors_5xx": len(errors)}


def run(sc: Scenario, seconds: float) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as tmp:
        srv = Server(sc, Path(tmp))
        try:
            time.sleep(2.0)  # let the start-up settle before the window
            rss0 = rss_kib(srv.proc.pid)
            api = httpx.Client(base_url=srv.url, timeout=10)
            api.post("/api/reset")
            # 8 m/s: inside Sharp's stable range (5.9-10.3 m/s), so a scripted rider cannot
            # capsize the virtual bike during the window (at 20 m/s it would: capsize grows)
            api.put("/api/speed", json={"speed_m_s": 8.0})
            api.put("/api/rider", json={"profile": "sine", "torque_nm": 3.0, "frequency_hz": 0.5})
            # the operator's lease (RUN needs one): a heartbeat thread of its own, as a script
            operator = CountersteerClient(srv.url)
            with operator, operator.lease("bench"):
                api.post("/api/arm")
                hogs = [
                    subprocess.Popen([sys.executable, "-c", "while True: pass"])
                    for _ in range(sc.cpu_hogs)
                ]
                t_start = time.monotonic()
                rec = api.post("/api/recordings/start", json={"name": "bench"}).json()
                try:
                    load = asyncio.run(drive(sc, srv, seconds))
                finally:
                    for h in hogs:
                        h.kill()
                        h.wait()
                done = api.post("/api/recordings/stop").json()
            elapsed = time.monotonic() - t_start
            status = api.get("/api/status").json()
            rows = list(
                csv.DictReader(
                    io.StringIO(api.get(f"/api/recordings/{rec['recording_id']}/run.csv").text)
                )
            )
            seqs = [int(r["seq"]) for r in rows]
            contiguous = seqs == list(range(seqs[0], seqs[0] + len(seqs))) if seqs else False
            rss1 = rss_kib(srv.proc.pid)
            api.close()
        finally:
            srv.stop()
    t = status["timing"]
    return {
        "scenario": sc.name,
        "rate_hz": sc.rate_hz,
        "window_s": round(elapsed, 1),
        "ticks": t["ticks"],
        "lat_p50_ms": 1e3 * t["lateness_p50_s"],
        "lat_p99_ms": 1e3 * t["lateness_p99_s"],
        "lat_max_ms": 1e3 * t["lateness_max_s"],
        "overruns": t["overruns"],
        "missed": t["missed_cycles"],
        "compute_p50_ms": 1e3 * t["compute_p50_s"],
        "compute_p99_ms": 1e3 * t["compute_p99_s"],
        "faults": len(status["fault_history"]),
        "fault_codes": [f["code"] for f in status["fault_history"]],
        "mode_end": status["mode"],
        "stream_gaps": load["gaps"],
        "viser_msgs": load["viser_msgs"],
        "http_5xx": load["errors_5xx"],
        "rec_rows": done["rows"],
        "rec_contiguous": contiguous,
        "rss_growth_mib": (rss1 - rss0) / 1024,
    }


BARE_LOOP = """
import json, sys, threading, time
rate, seconds = float(sys.argv[1]), float(sys.argv[2])
period = round(1e9 / rate)
out = {}
def loop():
    lat, overruns, deadline = [], 0, time.perf_counter_ns() + period
    end = deadline + round(seconds * 1e9)
    while deadline < end:
        r = deadline - time.perf_counter_ns()
        if r > 0:
            time.sleep(r / 1e9)
        wake = time.perf_counter_ns()
        lat.append((wake - deadline) / 1e9)
        deadline += period
        if wake > deadline:
            overruns += 1
            deadline += ((wake - deadline) // period + 1) * period
    lat.sort()
    out.update(ticks=len(lat), p50=lat[len(lat) // 2], p99=lat[int(0.99 * len(lat))],
               max=lat[-1], overruns=overruns)
t = threading.Thread(target=loop)
t.start()
t.join()
print(json.dumps(out))
"""


def bare_loop(rate_hz: float, seconds: float) -> dict[str, object]:
    """The floor: a Python thread that only sleeps to absolute deadlines, in its own process."""
    r = subprocess.run(
        [sys.executable, "-c", BARE_LOOP, str(rate_hz), str(seconds)],
        capture_output=True,
        text=True,
        check=True,
    )
    b = json.loads(r.stdout)
    row: dict[str, object] = {k: "–" for k in COLUMNS}
    row.update(
        scenario=f"bare-thread-{rate_hz:g}",
        rate_hz=rate_hz,
        window_s=seconds,
        ticks=b["ticks"],
        lat_p50_ms=1e3 * b["p50"],
        lat_p99_ms=1e3 * b["p99"],
        lat_max_ms=1e3 * b["max"],
        overruns=b["overruns"],
    )
    return row


COLUMNS = (
    "scenario",
    "rate_hz",
    "window_s",
    "ticks",
    "lat_p50_ms",
    "lat_p99_ms",
    "lat_max_ms",
    "overruns",
    "missed",
    "compute_p50_ms",
    "compute_p99_ms",
    "faults",
    "fault_codes",
    "mode_end",
    "stream_gaps",
    "viser_msgs",
    "http_5xx",
    "rec_rows",
    "rec_contiguous",
    "rss_growth_mib",
)


def table(rows: list[dict[str, object]]) -> list[str]:
    cols = list(COLUMNS)
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = (
            (" ".join(v) or "–") if isinstance(v, list) else v
            for v in (r.get(c, "–") for c in cols)
        )
        out.append(
            "| " + " | ".join(f"{v:.2f}" if isinstance(v, float) else str(v) for v in cells) + " |"
        )
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--only", nargs="*")
    args = ap.parse_args()
    rows = []
    if not args.only or "bare" in args.only:
        # The machine's own floor, measured in the same run: compare every row with it.
        print("running the bare-thread baseline ...", file=sys.stderr, flush=True)
        rows.append(bare_loop(100.0, args.seconds))
        rows.append(bare_loop(500.0, args.seconds))
    for sc in SCENARIOS:
        if args.only and sc.name not in args.only:
            continue
        print(f"running {sc.name} for {args.seconds:g} s ...", file=sys.stderr, flush=True)
        rows.append(run(sc, args.seconds))
    lines = [
        "# Control loop timing while serving",
        "",
        f"Python {platform.python_version()}, {os.cpu_count()} cores, shared machine: figures "
        "are noisy, compare rows of one run. Command: "
        f"`.venv/bin/python bench/bench_loop.py --seconds {args.seconds:g}"
        + (f" --only {' '.join(args.only)}" if args.only else "")
        + "`. Target (issue 5): "
        "at 100 Hz zero overruns and p99 lateness under 1 ms while serving. The bare-thread "
        "rows are the machine's floor: a Python thread that does nothing but sleep to its "
        "deadlines, in its own process, measured in the same run.",
        "",
        *table(rows),
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    # a partial run (--only) never overwrites the full table
    out = ROOT / "bench" / "results" / ("loop_partial.md" if args.only else "loop.md")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
