"""Consecutive paper identification runs on the simulated rig of a loaded, stalling host.

Starts the real ``countersteer serve`` (simulated rig: drive stepped by the loop on the
simulation's clock), puts 2 CPU hogs beside it and 5 dashboards on it (a stream client at the
dashboard's decimation + a viser client each), freezes the server process for 400 ms every
``--stall-every`` seconds (SIGSTOP/SIGCONT: a real host stall, worse than any load), and runs
the paper's identification (section 4.2 chirp + validation, 92 s of simulated time) ``--runs``
times in a row. A run counts as finished when it ends ``done``; any fault is listed.

    .venv/bin/python bench/bench_sim_load.py [--runs 3] [--stall-every 10]

Prints a table and writes bench/results/sim_load.md.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import platform
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backend.client import CountersteerClient
from bench.bench_loop import Scenario, Server, stream_client, viser_client

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results" / "sim_load.md"


def stall_forever(pid: int, every_s: float, stall_s: float, stop: threading.Event, n: list[int]):
    if every_s <= 0:
        return  # no stalls
    while not stop.wait(every_s):
        os.kill(pid, signal.SIGSTOP)
        time.sleep(stall_s)
        os.kill(pid, signal.SIGCONT)
        n[0] += 1


async def dashboards(url: str, viser_port: int, stop_at: float) -> None:
    gaps: list[int] = []
    received: list[int] = []
    tasks = [stream_client(url, 2, stop_at, gaps) for _ in range(5)]
    tasks += [viser_client(viser_port, stop_at, received) for _ in range(5)]
    await asyncio.gather(*tasks, return_exceptions=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--stall-every", type=float, default=10.0, help="s between 400 ms stalls")
    ap.add_argument("--stall-ms", type=float, default=400.0)
    ap.add_argument(
        "--operator-timeout",
        type=float,
        help="safety.operator_timeout_s of the server (default: the config's 0.5 s). The "
        "deadman runs on the wall clock by design: a frozen server outlasts it",
    )
    ap.add_argument("--results", default=str(RESULTS), help="where to write the table")
    args = ap.parse_args()
    if args.operator_timeout is not None:
        os.environ["COUNTERSTEER_SAFETY__OPERATOR_TIMEOUT_S"] = str(args.operator_timeout)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        srv = Server(Scenario("sim-load", 100.0, viewer=True), Path(tmp))
        hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
        stop = threading.Event()
        stalls = [0]
        stall_thread = threading.Thread(
            target=stall_forever,
            args=(srv.proc.pid, args.stall_every, args.stall_ms / 1e3, stop, stalls),
            daemon=True,
        )
        dash_stop = time.monotonic() + 10_000
        dash = threading.Thread(
            target=lambda: asyncio.run(dashboards(srv.url, srv.viser_port, dash_stop)),
            daemon=True,
        )
        t_all = time.monotonic()
        try:
            dash.start()
            time.sleep(2.0)
            stall_thread.start()
            api = httpx.Client(
                base_url=srv.url, timeout=30, headers={"X-Countersteer-Request": "1"}
            )
            operator = CountersteerClient(srv.url)  # IDENTIFY needs a live operator lease
            lease = operator.lease("bench-sim-load")
            lease.__enter__()
            for k in range(args.runs):
                status = api.get("/api/status").json()
                if status["mode"] != "IDLE":
                    api.post("/api/reset")
                t0 = time.monotonic()
                stalls0 = stalls[0]
                r = api.post("/api/identification", json={})
                if r.status_code != 202:
                    rows.append((k + 1, "refused", r.text[:80], 0.0, 0, "-"))
                    continue
                run_id = r.json()["run_id"]
                state = "running"
                while state in ("running", "analyzing"):
                    time.sleep(1.0)
                    info = api.get(f"/api/identification/{run_id}").json()
                    state = info["state"]
                st = api.get("/api/status").json()
                faults = ", ".join(f["code"] for f in st["fault_history"]) or "none"
                rows.append(
                    (
                        k + 1,
                        state,
                        info.get("error") or "",
                        time.monotonic() - t0,
                        stalls[0] - stalls0,
                        faults,
                    )
                )
                print(rows[-1], flush=True)
            timing = api.get("/api/status").json()["timing"]
            lease.__exit__(None, None, None)
            operator.close()
            api.close()
        finally:
            stop.set()
            stall_thread.join(timeout=5) if stall_thread.is_alive() else None
            for h in hogs:
                h.kill()
                h.wait()
            os.kill(srv.proc.pid, signal.SIGCONT)
            srv.stop()
    finished = sum(1 for r in rows if r[1] == "done")
    lines = [
        "# Simulated rig under load and host stalls (bench/bench_sim_load.py)",
        "",
        f"{platform.node()}, {os.cpu_count()} CPUs, load average at the end "
        f"{os.getloadavg()[0]:.1f}; 2 CPU hogs, 5 dashboards (stream decimation 2 + viser), "
        + (
            f"the server frozen {args.stall_ms:.0f} ms every {args.stall_every:g} s"
            if args.stall_every > 0
            else "no forced stalls"
        )
        + (
            f", operator deadman {args.operator_timeout:g} s."
            if args.operator_timeout is not None
            else ", operator deadman as configured (0.5 s)."
        ),
        "",
        f"`bench/bench_sim_load.py --runs {args.runs} --stall-every {args.stall_every:g}"
        + (
            f" --operator-timeout {args.operator_timeout:g}`"
            if args.operator_timeout is not None
            else "`"
        ),
        "",
        "| run | state | error | wall s | 400 ms stalls | faults since start |",
        "|---|---|---|---|---|---|",
        *[f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:.0f} | {r[4]} | {r[5]} |" for r in rows],
        "",
        f"**{finished} of {len(rows)} consecutive identification runs finished** in "
        f"{time.monotonic() - t_all:.0f} s; loop: {timing['ticks']} ticks, "
        f"{timing['missed_cycles']} missed cycles (the stalls), lateness p99 "
        f"{1e3 * timing['lateness_p99_s']:.1f} ms, max {1e3 * timing['lateness_max_s']:.0f} ms.",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(args.results)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    return 0 if finished == len(rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
