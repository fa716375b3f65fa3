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


def parse_gap_metrics(text: str, name: str) -> dict[str, dict[str, float]]:
    """holder -> {le: cumulative count, "max": s} from a /metrics heartbeat histogram."""
    out: dict[str, dict[str, float]] = {}
    for line in text.splitlines():
        for suffix in ("_bucket{", "_max{"):
            if line.startswith(name + suffix):
                labels, value = line.split("{", 1)[1].split("} ")
                holder = labels.split('holder="')[1].split('"')[0]
                key = labels.split('le="')[1].split('"')[0] if suffix == "_bucket{" else "max"
                out.setdefault(holder, {})[key] = float(value)
    return out


def gap_rows(name: str, cumulative: dict[str, float]) -> str:
    les = [k for k in cumulative if k != "max"]
    total = cumulative[les[-1]] if les else 0
    over = {lim: total - cumulative.get(lim, total) for lim in ("0.15", "0.25", "0.5", "1")}
    return (
        f"| {name} | {total:.0f} | {over['0.15']:.0f} | {over['0.25']:.0f} | "
        f"{over['0.5']:.0f} | {over['1']:.0f} | {1e3 * cumulative.get('max', 0.0):.0f} |"
    )


def histogram_cumulative(h: dict[str, object]) -> dict[str, float]:
    out: dict[str, float] = {}
    c = 0
    for upper, n in zip(h["le_s"], h["counts"], strict=True):  # type: ignore[call-overload]
        c += n
        out["+Inf" if upper is None else f"{upper:g}"] = c
    out["max"] = float(h["max_s"])  # type: ignore[arg-type]
    return out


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
    ap.add_argument(
        "--dashboards-only", nargs=2, metavar=("URL", "VISER_PORT"), help=argparse.SUPPRESS
    )
    args = ap.parse_args()
    if args.dashboards_only:  # the child process of the 5 simulated dashboards
        url, viser_port = args.dashboards_only
        asyncio.run(dashboards(url, int(viser_port), time.monotonic() + 10_000))
        return 0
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
        # the 5 dashboards are other processes (as browsers are), not threads beside the lease
        # thread: in one process their JSON parsing held the GIL the lease's beats needed
        dash = subprocess.Popen(
            [sys.executable, __file__, "--dashboards-only", srv.url, str(srv.viser_port)],
            cwd=ROOT,
        )
        t_all = time.monotonic()
        try:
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
            metrics = api.get("/metrics").text
            server_gaps = parse_gap_metrics(metrics, "countersteer_operator_heartbeat_gap_seconds")
            server_waits = parse_gap_metrics(
                metrics, "countersteer_operator_heartbeat_wait_seconds"
            )
            beats = operator._lease
            client_gaps = (
                {
                    "send intervals": beats.send_gaps.as_dict(),
                    "round trip": beats.round_trips.as_dict(),
                    "timer wake-up lateness": beats.wake_lateness.as_dict(),
                }
                if beats is not None
                else {}
            )
            lease.__exit__(None, None, None)
            operator.close()
            api.close()
        finally:
            stop.set()
            stall_thread.join(timeout=5) if stall_thread.is_alive() else None
            for h in [*hogs, dash]:
                h.kill()
                h.wait()
            os.kill(srv.proc.pid, signal.SIGCONT)
            srv.stop()
    finished = sum(1 for r in rows if r[1] == "done")
    lines = [
        "# Simulated rig under load and host stalls (bench/bench_sim_load.py)",
        "",
        f"{platform.node()}, {os.cpu_count()} CPUs, load average at the end "
        f"{os.getloadavg()[0]:.1f}; 2 CPU hogs, 5 dashboards (stream decimation 2 + viser, "
        "in a process of their own), "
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
    lines += [
        "",
        "Heartbeat intervals of the operator lease (server: as they arrived, "
        "`countersteer_operator_heartbeat_gap_seconds` in /metrics; client: the bench's lease "
        "thread, between the starts of its beats and each beat's round trip):",
        "",
        "| where | intervals | > 150 ms | > 250 ms | > 500 ms | > 1 s | max ms |",
        "|---|---|---|---|---|---|---|",
        *[gap_rows(f"server arrivals, {h}", g) for h, g in sorted(server_gaps.items())],
        *[gap_rows(f"server wait loop→lease, {h}", g) for h, g in sorted(server_waits.items())],
        *[gap_rows(f"client {k}", histogram_cumulative(h)) for k, h in client_gaps.items()],
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(args.results)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    return 0 if finished == len(rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
