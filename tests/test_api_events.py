"""GET /api/events, the events on the stream, POST /api/bike/reset (threaded console)."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.console import Console
from backend.control.operator import HeartbeatThread
from backend.settings import load_settings


def wait_for(predicate, timeout_s=5.0, poll_s=0.02):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll_s)
    raise AssertionError("condition not met in time")


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    data = tmp_path_factory.mktemp("data")
    settings = load_settings(
        paths={"data_dir": data},
        rig={"simulated_stale_after_periods": 30, "sim_drive_watchdog_periods": 30},
    )
    console = Console(settings, with_viewer=False)
    console.heartbeat("test")  # an operator holds the lease (RUN needs one)
    with (
        TestClient(create_app(console), base_url="http://127.0.0.1") as c,
        HeartbeatThread(lambda: console.heartbeat("test"), period_s=0.05),
    ):
        wait_for(lambda: c.get("/api/status").json()["seq"] > 10)
        yield c


@pytest.fixture(autouse=True)
def idle(client):
    """From IDLE: a host stall can latch SENSOR_STALE on the threaded simulated rig (issue 15
    item 1, not this file's subject); reset it once its cause is gone."""

    def reset_to_idle():
        mode = client.get("/api/status").json()["mode"]
        if mode in ("RUN", "IDENTIFY"):
            client.post("/api/disarm")
        elif mode in ("FAULT", "ESTOP"):
            client.post("/api/reset")
        return client.get("/api/status").json()["mode"] == "IDLE"

    wait_for(reset_to_idle)


def test_events_since_and_the_stream(client):
    head = client.get("/api/events").json()["head_seq"]
    assert client.post("/api/arm").json()["mode"] == "RUN"
    client.post("/api/estop")
    wait_for(lambda: client.get("/api/status").json()["mode"] == "ESTOP")
    body = wait_for(
        lambda: (
            (b := client.get(f"/api/events?since={head}").json())["events"]
            and len(b["events"]) >= 2
            and b
        )
    )
    kinds = [e["kind"] for e in body["events"]]
    assert kinds[:2] == ["arm", "estop"], body
    assert all(e["seq"] > head for e in body["events"])
    assert body["write_errors"] == 0
    with client.websocket_connect("ws://127.0.0.1/api/stream") as ws:
        streamed: list[str] = []
        for _ in range(60):  # the newest events at connect, then each new one
            msg = ws.receive_json()
            if msg["type"] == "events":
                streamed += [e["kind"] for e in msg["events"]]
            if "estop" in streamed:
                break
        assert "estop" in streamed, streamed
    # reset-bike from ESTOP: IDLE again, and that is an event too
    r = client.post("/api/bike/reset").json()
    assert r["mode"] == "IDLE"
    kinds = [e["kind"] for e in client.get("/api/events?since=-1").json()["events"]]
    assert kinds[-2:] == ["reset", "bike_reset"]


def test_events_query_validated(client):
    assert client.get("/api/events?since=-5").status_code == 422
    assert client.get("/api/events?limit=0").status_code == 422


def test_recording_start_stop_are_events(client):
    head = client.get("/api/events").json()["head_seq"]
    rec = client.post("/api/recordings/start", json={}).json()
    client.post("/api/recordings/stop")
    events = client.get(f"/api/events?since={head}").json()["events"]
    assert [(e["kind"], e["data"]["recording_id"]) for e in events] == [
        ("recording_start", rec["recording_id"]),
        ("recording_stop", rec["recording_id"]),
    ]
