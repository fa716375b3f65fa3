"""The operator deadman on the served console (simulated rig, shipped config: 0.5 s timeout).

Phase "hold": the Python client's heartbeat every timeout/4 keeps RUN going for ``--seconds``;
reported: heartbeat round trip p50/p99/max, the largest lease age the status showed, faults.
Phase "lapse" (``--trials`` times): arm, beat for 1 s, stop beating; reported: the lease age
the loop measured when it latched OPERATOR_LOST (from the fault's reason), the wall time from
the last heartbeat's answer to the FAULT seen over HTTP, and whether the first FAULT sample
commands 0 V. ``--cpu-hogs N`` runs N busy processes beside the server (a loaded machine).

    .venv/bin/python bench/bench_operator.py [--seconds 20] [--trials 5] [--cpu-hogs 0]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(data_dir: Path) -> tuple[subprocess.Popen[bytes], str]:
    port = free_port()
    env = {**os.environ, "COUNTERSTEER_PATHS__DATA_DIR": str(data_dir)}
    argv = [sys.executable, "-m", "backend", "serve", "--host", "127.0.0.1", "--port", str(port)]
    proc = subprocess.Popen(
        [*argv, "--no-viewer", "--log-level", "warning"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                return proc, url
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    proc.kill()
    raise RuntimeError("server did not start")


def to_idle(api: httpx.Client) -> None:
    for _ in range(100):
        st = api.get("/api/status").json()
        if st["mode"] == "IDLE":
            return
        api.post("/api/disarm" if st["mode"] in ("RUN", "IDENTIFY") else "/api/reset")
        time.sleep(0.1)
    raise RuntimeError("console did not return to IDLE")


class Beats:
    """Heartbeats every ``period_s`` from a thread, each round trip timed."""

    def __init__(self, url: str, period_s: float) -> None:
        self.http = httpx.Client(base_url=url, timeout=2.0)
        self.period_s = period_s
        self.rtt_s: list[float] = []
        self.last_answer = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def beat(self) -> None:
        t0 = time.monotonic()
        r = self.http.post("/api/operator/heartbeat", json={"holder": "bench"})
        t1 = time.monotonic()
        if r.status_code == 200:
            self.rtt_s.append(t1 - t0)
            self.last_answer = t1

    def _run(self) -> None:
        while not self._stop.is_set():
            with contextlib.suppress(httpx.HTTPError):  # a lost beat shows in the figures
                self.beat()
            self._stop.wait(self.period_s)

    def __enter__(self) -> Beats:
        self.beat()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.http.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--cpu-hogs", type=int, default=0)
    args = ap.parse_args(argv)

    hogs = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.cpu_hogs)
    ]
    lines: list[str] = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            proc, url = start_server(Path(tmp))
            api = httpx.Client(base_url=url, timeout=5)
            try:
                time.sleep(2.0)  # start-up settles
                to_idle(api)
                timeout_s = api.get("/api/status").json()["operator"]["timeout_s"]
                period_s = timeout_s / 4

                # ---- hold
                ages, modes = [], set()
                with Beats(url, period_s) as beats:
                    api.post("/api/arm").raise_for_status()
                    end = time.monotonic() + args.seconds
                    while time.monotonic() < end:
                        st = api.get("/api/status").json()
                        modes.add(st["mode"])
                        if st["operator"]["age_s"] is not None:
                            ages.append(st["operator"]["age_s"])
                        time.sleep(0.05)
                    hold_faults = [f["code"] for f in st["fault_history"]]
                rtt = np.array(beats.rtt_s) * 1e3
                lines += [
                    f"hold {args.seconds:g} s, timeout {timeout_s:g} s, beat every {period_s:g} s, "
                    f"cpu hogs {args.cpu_hogs}:",
                    f"  heartbeat round trip p50/p99/max: {np.percentile(rtt, 50):.1f} / "
                    f"{np.percentile(rtt, 99):.1f} / {rtt.max():.1f} ms ({rtt.size} beats)",
                    f"  largest lease age in /api/status: {max(ages):.3f} s; modes seen: "
                    f"{sorted(modes)}; faults latched: {hold_faults or 'none'}",
                ]

                # ---- lapse
                lines.append(
                    "lapse trials: loop-measured age at trip [s], last answer → FAULT seen [s], "
                    "first FAULT sample 0 V"
                )
                for trial in range(args.trials):
                    to_idle(api)
                    with Beats(url, period_s) as beats:
                        api.post("/api/arm").raise_for_status()
                        head = api.get("/api/status").json()["seq"]
                        time.sleep(1.0)
                    last = beats.last_answer
                    st = api.get("/api/status").json()
                    while st["mode"] == "RUN" and time.monotonic() - last < 10:
                        time.sleep(0.01)
                        st = api.get("/api/status").json()
                    seen = time.monotonic() - last
                    fault = st["fault"] or {}
                    m = re.search(r"for ([0-9.]+) s", fault.get("reason", ""))
                    samples = api.get(
                        "/api/telemetry", params={"since": head, "limit": 10000}
                    ).json()["samples"]
                    first = next((s for s in samples if s["mode"] == "FAULT"), None)
                    zero = first is not None and first["motor_voltage_v"] == 0.0
                    lines.append(
                        f"  trial {trial}: {fault.get('code')}, age {m.group(1) if m else '?'}, "
                        f"seen after {seen:.3f}, zero command {zero}"
                    )
            finally:
                api.close()
                proc.terminate()
                proc.wait(10)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    head = (
        f"# Operator deadman (bench/bench_operator.py)\n\n{time.strftime('%Y-%m-%d %H:%M')} "
        f"on {platform.node()} ({os.cpu_count()} cores, load average "
        f"{os.getloadavg()[0]:.1f})\n\n```\n"
    )
    text = head + "\n".join(lines) + "\n```\n"
    print(text)
    out = ROOT / "bench" / "results" / "operator.md"
    out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
