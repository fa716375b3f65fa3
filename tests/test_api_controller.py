"""GET/PUT /api/controller (issue 12): kinds from the registry, refused unstable tunings with
the whole loop's poles, switching kind, the live transparency figure, the sidecar."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from lockstep import lockstep_console, run_ticks

from backend.api import create_app
from backend.api.routes.controller import transparency_figure
from backend.console import Console
from backend.settings import load_settings
from core.rider import RiderProfile

TOKEN = "s3cret-token"


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = load_settings(
        paths={"data_dir": tmp_path_factory.mktemp("data")},
        server={"token": TOKEN},
        rig={"simulated_stale_after_periods": 30, "sim_drive_watchdog_periods": 30},
        safety={"operator_timeout_s": 2.0},
    )
    console = Console(settings, with_viewer=False)
    app = create_app(console)
    with TestClient(app, base_url="http://127.0.0.1") as c:
        c.headers["Authorization"] = f"Bearer {TOKEN}"
        deadline = time.monotonic() + 5.0
        while c.get("/api/status").json()["seq"] < 10 and time.monotonic() < deadline:
            time.sleep(0.02)
        yield c


def test_get_lists_the_registry_and_a_stable_loop(client):
    body = client.get("/api/controller").json()
    assert body["kind"] == "paper"  # the shipped default (docs/haptic.md says why)
    assert [k["name"] for k in body["kinds"]] == ["paper", "transparent"]
    assert body["loop_radius"] < 1.0 and body["closed_loop_poles"]
    assert body["stiffness_v_per_rad"] > 400.0  # stiffer than the PID's 100 V/rad
    assert body["transparency"]["window_s"] > 0


def test_unstable_tuning_is_refused_with_the_poles_and_nothing_changes(client):
    before = client.get("/api/controller").json()
    too_fast = {"kind": "transparent", "dob_bandwidth_hz": 30.0, "tracking_time_constant_s": 0}
    r = client.put("/api/controller", json=too_fast)
    assert r.status_code == 422
    body = r.json()
    assert body["code"] == "unstable_loop"
    assert max(p["abs"] for p in body["closed_loop_poles"]) > 1.0
    after = client.get("/api/controller").json()
    assert after["dob_bandwidth_hz"] == before["dob_bandwidth_hz"]
    assert after["kind"] == before["kind"]


def test_bad_bodies_are_validation_errors(client):
    for bad in (
        {"kind": "magic"},
        {"dob_order": 3},
        {"dob_bandwidth_hz": -1},
        {"nope": 1},
        {"velocity_feedback": 3.5},
        {"command_smoothing": 1.0},
    ):
        r = client.put("/api/controller", json=bad)
        assert r.status_code == 422 and r.json()["code"] == "validation_error", bad


def test_switch_kind_and_back(client):
    r = client.put("/api/controller", json={"kind": "paper"})
    assert r.status_code == 200 and r.json()["kind"] == "paper"
    assert client.app.state.console.runtime.design.controller_kind == "paper"
    assert client.app.state.console.sidecar()["controller"]["kind"] == "paper"
    r = client.put("/api/controller", json={"kind": "transparent", "dob_bandwidth_hz": 7.0})
    assert r.status_code == 200 and r.json()["dob_bandwidth_hz"] == 7.0
    assert r.json()["kind"] == "transparent"
    r = client.put("/api/controller", json={"velocity_feedback": 1.2, "command_smoothing": 0.1})
    assert r.status_code == 200
    assert (r.json()["velocity_feedback"], r.json()["command_smoothing"]) == (1.2, 0.1)
    gains = client.app.state.console.runtime.design.bank.transparency.gains
    assert (gains.velocity_feedback, gains.command_smoothing) == (1.2, 0.1)
    client.put(
        "/api/controller",
        json={
            "kind": "paper",
            "dob_bandwidth_hz": 8.0,
            "velocity_feedback": 1.0,
            "command_smoothing": 0.0,
        },
    )


def test_live_transparency_figure_reads_the_ring_in_run(tmp_path):
    """Lockstep console in RUN under a rider step: the figure is the RMS of δ − θ_h over the
    RUN samples of the window, computed from the ring on the reader's side."""
    console = lockstep_console(tmp_path, controller={"kind": "transparent"})
    try:
        run_ticks(console, 20, operator=False)
        assert transparency_figure(console).samples == 0  # IDLE: nothing to say
        console.heartbeat("test")
        console.arm()
        console.set_rider(RiderProfile("step", torque_nm=10.0))
        run_ticks(console, 300)
        fig = transparency_figure(console, window_s=2.0)
        ring = console.runtime.ring
        samples = ring.read_since(ring.latest().seq - 200, limit=200).samples
        err = [s.steer_ref_rad - s.steer_angle_rad for s in samples if s.mode == "RUN"]
        assert fig.samples == len(err) == 200
        assert fig.rms_rad == pytest.approx(math.sqrt(np.mean(np.square(err))))
        assert fig.rms_rad < 0.05 * fig.swing_rad + 1e-3  # transparent: a few % of the swing
    finally:
        console.stop()


def test_a_speed_that_would_destabilise_the_loop_is_refused_with_the_poles(tmp_path):
    """PUT /api/speed runs the whole-loop check like a gain change: the bike is part of the
    loop. At 60 m/s the weave, seen by the bike through the estimator's lag, grows with a stiff
    grip for both controllers (bench/results/haptic.md, speed sweep); 30 m/s holds."""
    settings = load_settings(paths={"data_dir": tmp_path}, controller={"kind": "transparent"})
    console = Console(settings, lockstep=True, with_viewer=False)
    try:
        with TestClient(create_app(console), base_url="http://127.0.0.1") as c:
            for kind in ("transparent", "paper"):
                assert c.put("/api/controller", json={"kind": kind}).status_code == 200
                before = console.runtime.design
                r = c.put("/api/speed", json={"speed_m_s": 60.0})
                assert r.status_code == 422, r.text
                body = r.json()
                assert body["code"] == "unstable_loop" and "60 m/s" in body["message"]
                radii = [p["abs"] for p in body["closed_loop_poles"]]
                assert max(radii) > 1.0
                assert console.runtime.design is before  # nothing changed
                assert console.runtime.design.bike.speed_m_s == 20.0
                r = c.put("/api/speed", json={"speed_m_s": 30.0})
                assert r.status_code == 200 and r.json() == {"speed_m_s": 30.0}
                assert console.runtime.design.bike.speed_m_s == 30.0
                assert console.loop_verdict().stable
                assert c.put("/api/speed", json={"speed_m_s": 20.0}).status_code == 200
            # a vehicle switch changes the bike too: the bicycle at 5 m/s (inside its own
            # self-stable range) with the transparent controller and a stiff grip
            # oscillates (|z| 1.03), refused the same way. (At 8 m/s it did with the
            # Luenberger pair at 0.23 of the spec; at 0.17 that loop is stable.)
            assert c.put("/api/controller", json={"kind": "transparent"}).status_code == 200
            assert c.put("/api/speed", json={"speed_m_s": 5.0}).status_code == 200
            r = c.put("/api/vehicle", json={"vehicle": "whipple"})
            assert r.status_code == 422 and r.json()["code"] == "unstable_loop", r.text
            assert console.vehicle_name == "sharp1971"
            assert console.runtime.design.bike.vehicle == "sharp1971"
    finally:
        console.stop()


def test_arming_a_configured_speed_whose_loop_is_unstable_is_refused(tmp_path):
    """Issue 12: the start-up speed is not a change, so no change check refused it; the
    console says so at start-up (an event, the log) and refuses to arm (409 unstable_loop,
    with the poles) until the speed is changed; then it arms."""
    settings = load_settings(paths={"data_dir": tmp_path}, bike={"speed_m_s": 60.0})
    console = Console(settings, lockstep=True, with_viewer=False)
    try:
        console.start()
        events = [e for e in console.events.since(-1) if e.kind == "unstable_loop"]
        assert len(events) == 1 and "60 m/s" in events[0].text
        with TestClient(create_app(console), base_url="http://127.0.0.1") as c:
            assert c.post("/api/operator/heartbeat", json={"holder": "test"}).status_code == 200
            r = c.post("/api/arm")
            assert r.status_code == 409, r.text
            body = r.json()
            assert body["code"] == "unstable_loop" and "60 m/s" in body["message"]
            assert max(p["abs"] for p in body["closed_loop_poles"]) > 1.0
            run_ticks(console, 5)
            assert console.runtime.status.mode.value == "IDLE"  # nothing armed
            assert c.put("/api/speed", json={"speed_m_s": 20.0}).status_code == 200
            console.heartbeat("test")
            assert c.post("/api/arm").status_code == 200
            run_ticks(console, 5)
            assert console.runtime.status.mode.value == "RUN"
    finally:
        console.stop()
