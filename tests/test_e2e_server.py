"""End to end: the real `countersteer serve` process, the example experiment script against it,
then a clean stop on SIGINT (exit 0, recording closed)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from ports import free_port

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def server(tmp_path):
    port = free_port()
    env = {
        **os.environ,
        "COUNTERSTEER_PATHS__DATA_DIR": str(tmp_path),
        # shared machines stall threads for tens of ms: widen the watchdogs for this test
        "COUNTERSTEER_RIG__SIMULATED_STALE_AFTER_PERIODS": "100",
        "COUNTERSTEER_RIG__SIM_DRIVE_WATCHDOG_PERIODS": "100",
        # and the operator deadman: the example's heartbeat thread stalls with the machine
        "COUNTERSTEER_SAFETY__OPERATOR_TIMEOUT_S": "3",
    }
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "backend",
            "serve",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--no-viewer",
            "--log-level",
            "warning",
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                break
        except httpx.HTTPError:
            time.sleep(0.1)
    else:
        proc.kill()
        pytest.fail(f"server did not start: {proc.communicate()[0]}")
    yield url, proc, tmp_path
    if proc.poll() is None:
        proc.kill()
        proc.wait()


@pytest.mark.slow
def test_example_experiment_against_the_real_server(server):
    url, proc, data = server
    r = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "experiment.py"), "--url", url, "--quick"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "settling (5 %)" in r.stdout and "seq contiguous: True" in r.stdout
    # a recording left running is closed by a clean stop
    httpx.post(f"{url}/api/recordings/start", json={"name": "left-open"}).raise_for_status()
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out
    assert "dashboard: http://127.0.0.1:" in out  # the banner printed the URL
    sides = [json.loads(p.read_text()) for p in data.glob("recordings/*/RUN.json")]
    assert sides and all(s["complete"] for s in sides)
    assert (data / "parameters.json").is_file()  # the experiment applied an identification
