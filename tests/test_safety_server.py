"""Safety of the person at the handlebar, against the real ``countersteer serve`` process (issue
11): the e-stop gets through every load, SIGTERM stops the motor before anything else, requests
never stall the loop, the connection limits hold. The loads of bench/bench_safety.py at reduced
scale, on 127.0.0.1 only.

What is asserted are counts: ticks from the request to ESTOP (from the listener's answer and
the telemetry), modes, faults latched, connections closed. The only time bounds are the ones
that are the requirement (exit within 3 s of SIGTERM) or loose backstops.
"""

from __future__ import annotations

import contextlib
import json
import signal
import socket
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from test_reliability_server import ServedConsole, wait_for

from bench.safety_loads import BigBodies, HalfOpen, RestFlood, StreamClients, estop_once

STABLE_SPEED = {"speed_m_s": 8.0}  # hands-off the virtual bike stays up at 8 m/s (README)
LOOSE_ROUND_TRIP_S = 2.0  # backstop only; bench/bench_safety.py measures the ≤ 100 ms p99


def faults_except_estop(srv: ServedConsole, since_time_s: float) -> list[str]:
    history = srv.status()["fault_history"]
    return [f["code"] for f in history if f["code"] != "ESTOP" and f["time_s"] >= since_time_s]


def to_run(srv: ServedConsole) -> float:
    """IDLE → RUN at a stable speed; returns the loop time when RUN began."""
    st = srv.status()
    if st["mode"] in ("FAULT", "ESTOP"):
        assert srv.post("/api/reset").status_code == 200, srv.status()["fault"]
    assert srv.put("/api/speed", json=STABLE_SPEED).status_code == 200
    r = srv.post("/api/arm")
    assert r.status_code == 200, r.text
    return srv.wait_mode("RUN")["time_s"]


def assert_estop_taken(srv: ServedConsole, estop_url: str) -> None:
    result = estop_once(estop_url)
    assert result.ok, result
    assert result.ticks_to_estop is not None and 1 <= result.ticks_to_estop <= 2, result.body
    assert result.round_trip_s < LOOSE_ROUND_TRIP_S
    # and the telemetry agrees: the first ESTOP tick, motor command zero
    after = result.body["requested_after_seq"]
    # fresh connections: under a flood the cap closes idle kept-alive ones (ours too) and
    # refuses new ones until an idle one is old enough to make room
    telemetry = wait_for(
        lambda: _answers(f"{srv.url}/api/telemetry", params={"since": after, "limit": 5}), 30
    )
    samples = telemetry.json()["samples"]
    first = next(s for s in samples if s["mode"] == "ESTOP")
    assert first["seq"] == result.body["estop_seq"] and first["motor_voltage_v"] == 0.0
    assert all(s["mode"] == "RUN" for s in samples if s["seq"] < first["seq"])


SHARED_TOKEN = "tok"
SHARED_ENV = {
    "COUNTERSTEER_SERVER__TOKEN": SHARED_TOKEN,
    "COUNTERSTEER_SERVER__MAX_CONNECTIONS": "128",
    "COUNTERSTEER_SERVER__HEADER_TIMEOUT_S": "0.5",
    # the floods here also starve the test's operator heartbeats: the deadman (tested on its
    # own in test_operator_deadman.py) must not be what ends RUN in these tests
    "COUNTERSTEER_SAFETY__OPERATOR_TIMEOUT_S": "60",
}


class _GetsRetryARefusal(httpx.Client):
    """GETs that try again after a reset. At its connection cap the server refuses a new
    connection by aborting it before reading a byte (by design, and what these floods test),
    so a GET that met one was never served; it failed once in CI right after a flood test
    (`GET /api/status`: "Connection reset by peer" on a fresh connection)."""

    def get(self, url: Any, **kw: Any) -> httpx.Response:  # type: ignore[override]
        for _ in range(4):
            try:
                return super().get(url, **kw)
            except (httpx.ReadError, httpx.RemoteProtocolError):
                time.sleep(0.2)
        return super().get(url, **kw)  # the fifth: its error is the test's


@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    """One console for the load, limit and CLI tests (each brings it back to RUN itself)."""
    srv = ServedConsole(
        tmp_path_factory.mktemp("shared") / "data", env=SHARED_ENV, token=SHARED_TOKEN
    )
    # no kept-alive connections: the floods here close idle ones, and a pooled one reused
    # after that is a reset, not an answer
    srv.client.close()
    srv.client = _GetsRetryARefusal(
        base_url=srv.url,
        headers=srv.headers,
        timeout=10.0,
        limits=httpx.Limits(max_keepalive_connections=0),
    )
    try:
        yield srv
    finally:
        if srv.proc.poll() is None:
            srv.stop()


@pytest.fixture
def served_console(tmp_path):
    started: list[ServedConsole] = []

    def start(**env: str) -> ServedConsole:
        srv = ServedConsole(tmp_path / f"data{len(started)}", env=env)
        started.append(srv)
        return srv

    yield start
    for srv in started:
        if srv.proc.poll() is None:
            srv.kill()


def _answers(url: str, **kw: object) -> httpx.Response | None:
    """A fresh connection's 200 (one refused at the cap is a reset: None, try again)."""
    try:
        r = httpx.get(url, timeout=10, **kw)  # type: ignore[arg-type]
    except httpx.HTTPError:
        return None
    return r if r.status_code == 200 else None


def _estop_url(srv: ServedConsole) -> str:
    url = srv.status()["estop_url"]
    served = json.loads((srv.data_dir / "serve.json").read_text())
    assert served["estop_url"] == url and served["pid"] == srv.proc.pid
    return url


# ---------------------------------------------------------------------- 1. e-stop under load
@pytest.mark.slow
def test_estop_gets_through_stream_clients(shared):
    srv = shared
    url = _estop_url(srv)
    to_run(srv)
    load = StreamClients(srv.url, 40)
    load.start()
    try:
        assert load.stats()["receiving"] == 40
        assert_estop_taken(srv, url)
    finally:
        load.stop()


@pytest.mark.slow
def test_estop_gets_through_half_open_connections_and_rest_still_answers(shared):
    srv = shared
    url = _estop_url(srv)
    to_run(srv)
    load = HalfOpen(srv.url, 1500, trickle_s=0.0)
    load.start()
    try:
        assert_estop_taken(srv, url)
        # beyond the cap the oldest idle connection makes room: the API still answers
        wait_for(lambda: _answers(f"{srv.url}/healthz"), 30)
        # and nothing beyond it is kept: every connection past the cap is closed (refused at
        # once, evicted, or timed out after its 0.5 s header deadline), however late
        wait_for(lambda: load.stats()["closed_by_server"] >= 1500 - 128, 60)
    finally:
        load.stop()


@pytest.mark.slow
def test_estop_gets_through_a_rest_flood(shared):
    srv = shared
    url = _estop_url(srv)
    to_run(srv)
    load = RestFlood(srv.url, 8, token=SHARED_TOKEN)
    load.start()
    try:
        assert_estop_taken(srv, url)
    finally:
        load.stop()
    assert load.stats()["errors"] == 0


@pytest.mark.slow
def test_big_bodies_are_refused_unread_and_latch_no_fault(shared):
    """Issue 11 item 4: 10 MB bodies (no token, then with it) are 401/413 before a byte of
    them is parsed; the loop keeps running in RUN with no fault, and the e-stop gets through."""
    srv = shared
    url = _estop_url(srv)
    t_run = to_run(srv)
    seq0 = srv.status()["seq"]
    anonymous = BigBodies(srv.url, period_s=0.0)
    authorized = BigBodies(srv.url, period_s=0.0, token=SHARED_TOKEN)
    answers = [anonymous.post_one() for _ in range(3)] + [authorized.post_one() for _ in range(3)]
    assert answers == ["401"] * 3 + ["413"] * 3, answers
    st = srv.status()
    assert st["mode"] == "RUN" and st["seq"] > seq0
    assert faults_except_estop(srv, t_run) == []
    assert_estop_taken(srv, url)


# ---------------------------------------------------------------------- 3. SIGTERM
def _trickled_put(srv: ServedConsole) -> socket.socket:
    """A PUT whose body never finishes (the request that kept uvicorn waiting 38 s)."""
    s = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
    s.sendall(
        b"PUT /api/gains HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
        b'Content-Length: 60000\r\n\r\n{"kp": '
    )
    return s


@pytest.mark.slow
def test_sigterm_stops_the_motor_first_and_exits_within_3_s(served_console):
    srv = served_console(COUNTERSTEER_SERVER__BODY_TIMEOUT_S="60")  # the body would wait long
    to_run(srv)
    rec = srv.post("/api/recordings/start", json={"name": "sigterm"}).json()
    stream = StreamClients(srv.url, 3)
    stream.start()
    trickle = _trickled_put(srv)
    wait_for(lambda: srv.get("/api/recordings").json()["recordings"][-1]["rows"] > 20)
    assert srv.status()["mode"] == "RUN"
    try:
        t0 = time.monotonic()
        srv.proc.send_signal(signal.SIGTERM)
        srv.proc.wait(10)
        exit_s = time.monotonic() - t0
    finally:
        trickle.close()
        stream.stop()
    out = srv.output()
    assert exit_s <= 3.0, (exit_s, out)
    # the e-stop was latched within a period of the signal, before uvicorn's shutdown began
    line = next(ln for ln in out.splitlines() if ln.startswith("SIGTERM: e-stop latched"))
    at, after = (int(w) for w in line.replace(")", " ").split() if w.isdigit())
    assert 1 <= at - after <= 2, line
    assert out.index("SIGTERM: e-stop latched") < out.index("Shutting down")
    # the recording: RUN until the signal, then ESTOP at 0 V to its last row
    csv = (srv.data_dir / "recordings" / rec["recording_id"] / "RUN.csv").read_text()
    header, *rows = [r.split(",") for r in csv.strip().splitlines()]
    mode, volts, seq = header.index("mode"), header.index("motor_voltage_v"), header.index("seq")
    last = rows[-1]
    assert last[mode] == "ESTOP" and float(last[volts]) == 0.0
    assert all(r[mode] == "RUN" for r in rows if int(r[seq]) <= after)
    assert all(float(r[volts]) == 0.0 for r in rows if int(r[seq]) >= at)
    assert not (srv.data_dir / "serve.json").exists()


# ---------------------------------------------------------------------- 4. connection limits
@pytest.mark.slow
def test_a_request_that_never_finishes_its_headers_is_closed(shared):
    srv = shared  # header deadline 0.5 s
    s = socket.create_connection(("127.0.0.1", srv.port), timeout=20)
    s.sendall(b"GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # and never the blank line
    try:
        assert s.recv(4096) == b""  # closed by the server, not by our 20 s timeout
    finally:
        s.close()
    assert srv.get("/healthz").status_code == 200


@pytest.mark.slow
def test_idle_connections_beyond_the_cap_make_room_for_real_requests(shared):
    srv = shared  # at most 128 connections
    idle = [socket.create_connection(("127.0.0.1", srv.port), timeout=5) for _ in range(300)]
    try:
        for _ in range(5):
            wait_for(lambda: _answers(f"{srv.url}/api/status"), 30)
        closed = 0
        for s in idle:
            s.settimeout(5)
            with contextlib.suppress(TimeoutError):
                closed += s.recv(1) == b""
        assert closed >= 300 - 128
    finally:
        for s in idle:
            s.close()


# ---------------------------------------------------------------------- the CLI
@pytest.mark.slow
def test_countersteer_estop_stops_a_running_console(shared):
    import os
    import subprocess
    import sys

    srv = shared
    to_run(srv)
    env = {**os.environ, "COUNTERSTEER_PATHS__DATA_DIR": str(srv.data_dir)}
    done = subprocess.run(
        [sys.executable, "-m", "backend", "estop"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.startswith("stopped: http://127.0.0.1:")
    assert srv.status()["mode"] == "ESTOP"
