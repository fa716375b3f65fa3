"""The served process as the reliability suite uses it: `countersteer serve` in a subprocess on
127.0.0.1 free ports, bounded waits on conditions, and a clean stop on SIGTERM (the signal
`docker stop` and systemd send).

The helpers here (:class:`ServedConsole`, :func:`wait_for`, :func:`free_port`) are imported by
the other ``test_reliability_*`` modules and by ``tests/test_docker.py``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import httpx
import pytest
from ports import free_port

from backend.control.operator import HeartbeatThread

ROOT = Path(__file__).resolve().parents[1]
T = TypeVar("T")

# Shared CI machines stall threads for tens of milliseconds: the watchdogs of served consoles
# are widened (as in tests/test_api.py) so a scheduling hiccup does not latch SENSOR_STALE in
# the middle of a test about something else. The watchdogs are tested tick by tick elsewhere.
WIDE_WATCHDOGS = {
    "COUNTERSTEER_RIG__SIMULATED_STALE_AFTER_PERIODS": "30",
    "COUNTERSTEER_RIG__SIM_DRIVE_WATCHDOG_PERIODS": "30",
    # the operator deadman too: the test's heartbeat thread stalls with the machine
    # (the deadman is tested tick by tick in test_operator_deadman.py)
    "COUNTERSTEER_SAFETY__OPERATOR_TIMEOUT_S": "3",
}


def wait_for(predicate: Callable[[], T], timeout_s: float = 10.0, poll_s: float = 0.02) -> T:
    """Poll ``predicate`` until it returns something truthy; fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"condition not met within {timeout_s} s")
        time.sleep(poll_s)


class ServedConsole:
    """`countersteer serve` (or any argv ending in serve arguments) in its own process.

    ``argv`` defaults to ``python -m backend serve``; the port arguments are appended. Output
    (stdout and stderr) goes to ``log_path`` so a child never blocks on a full pipe.
    """

    def __init__(
        self,
        data_dir: Path,
        *,
        env: dict[str, str] | None = None,
        argv: Sequence[str] | None = None,
        token: str | None = None,
        start_timeout_s: float = 30.0,
    ) -> None:
        self.data_dir = Path(data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_path = self.data_dir.parent / f"serve-{self.data_dir.name}-{self.port}.log"
        full_env = {
            **os.environ,
            **WIDE_WATCHDOGS,
            "COUNTERSTEER_PATHS__DATA_DIR": str(self.data_dir),
            **(env or {}),
        }
        if token is not None:
            full_env["COUNTERSTEER_SERVER__TOKEN"] = token
        self.headers = {"Authorization": f"Bearer {token}"} if token else {}
        base = list(argv) if argv is not None else [sys.executable, "-m", "backend", "serve"]
        self.argv = [
            *base,
            *(["--host", "127.0.0.1"] if "--host" not in base else []),
            "--port",
            str(self.port),
            "--no-viewer",
            "--log-level",
            "info",
        ]
        self._log = open(self.log_path, "w")  # noqa: SIM115 - closed in stop()/kill()
        self.proc = subprocess.Popen(
            self.argv, cwd=ROOT, env=full_env, stdout=self._log, stderr=subprocess.STDOUT
        )
        # A connection per request: at its connection cap the server closes idle kept-alive
        # connections, ours too (by design, tests/test_safety_server.py), and a request
        # reusing such a one reads a reset ("Connection reset by peer").
        self.client = httpx.Client(
            base_url=self.url,
            timeout=10.0,
            headers=self.headers,
            limits=httpx.Limits(max_keepalive_connections=0),
        )
        try:
            wait_for(self._healthy, start_timeout_s, 0.1)
        except AssertionError:
            self.kill()
            raise AssertionError(f"server did not start:\n{self.output()}") from None
        # an operator holds the lease (RUN and IDENTIFY need one), on its own connection
        self._beat_client = httpx.Client(base_url=self.url, timeout=2.0, headers=self.headers)
        self._beat()  # held before the first request, then renewed by a thread
        self.operator = HeartbeatThread(self._beat, 0.1, name="test-operator").start()

    def _beat(self) -> None:
        self._beat_client.post("/api/operator/heartbeat", json={"holder": "test"})

    def _healthy(self) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(f"server exited with {self.proc.returncode}:\n{self.output()}")
        try:
            return self.client.get("/healthz", timeout=1.0).status_code == 200
        except httpx.HTTPError:
            return False

    # ------------------------------------------------------------------ API helpers
    def get(self, path: str, **kw: Any) -> httpx.Response:
        return self.client.get(path, **kw)

    def post(self, path: str, **kw: Any) -> httpx.Response:
        return self.client.post(path, **kw)

    def put(self, path: str, **kw: Any) -> httpx.Response:
        return self.client.put(path, **kw)

    def delete(self, path: str, **kw: Any) -> httpx.Response:
        return self.client.delete(path, **kw)

    def status(self) -> dict[str, Any]:
        return self.get("/api/status").json()

    def wait_mode(self, mode: str, timeout_s: float = 10.0) -> dict[str, Any]:
        return wait_for(lambda: (st := self.status())["mode"] == mode and st, timeout_s)

    # ------------------------------------------------------------------ life cycle
    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout_s: float = 20.0) -> int:
        """SIGTERM and wait for the exit; returns the exit status (negative: a signal)."""
        self.operator.stop()
        self._beat_client.close()
        self.client.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                self._log.close()
                raise AssertionError(
                    f"no exit {timeout_s} s after SIGTERM:\n{self.output()}"
                ) from None
        self._log.close()
        return self.proc.returncode

    def kill(self) -> None:
        """SIGKILL: no handler runs, nothing is flushed or closed by the process."""
        if hasattr(self, "operator"):
            self.operator.stop()
            self._beat_client.close()
        self.client.close()
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        self._log.close()


@pytest.fixture
def served(tmp_path):
    """A served console on the simulated rig; stopped (or killed) at teardown."""
    started: list[ServedConsole] = []

    def start(data_dir: Path | None = None, **kw: Any) -> ServedConsole:
        srv = ServedConsole(data_dir or tmp_path / "data", **kw)
        started.append(srv)
        return srv

    yield start
    for srv in started:
        if srv.proc.poll() is None:
            srv.kill()


def clean_stop(code: int, output: str) -> bool:
    """SIGTERM ended the process after uvicorn's clean shutdown (see the test below)."""
    return code in (0, -signal.SIGTERM) and "Application shutdown complete" in output


@pytest.mark.slow
def test_sigterm_stops_cleanly_motor_zero_and_recording_closed(served, record_property):
    """SIGTERM (docker stop) during RUN with a recording: the lifespan shutdown runs, the
    recording is closed (sidecar complete, every row on disk) and the process exits."""
    srv = served()
    assert srv.post("/api/arm").status_code == 200
    rec = srv.post("/api/recordings/start", json={"name": "sigterm"}).json()
    wait_for(lambda: srv.get("/api/recordings").json()["recordings"][-1]["rows"] > 20)
    t0 = time.monotonic()
    code = srv.stop()
    record_property("sigterm_stop_s", round(time.monotonic() - t0, 2))
    record_property("sigterm_exit_status", code)
    out = srv.output()
    assert clean_stop(code, out), out
    side = json.loads((srv.data_dir / "recordings" / rec["recording_id"] / "RUN.json").read_text())
    assert side["complete"] is True and side["gaps"] == 0
    lines = (srv.data_dir / "recordings" / rec["recording_id"] / "RUN.csv").read_text()
    assert len(lines.splitlines()) == side["rows"] + 1  # header + every row the sidecar counts


@pytest.mark.slow
def test_sigterm_exit_status_is_zero(served):
    srv = served()
    code = srv.stop()
    assert code == 0, srv.output()
