"""REST API on the simulated rig (threaded, as served): every endpoint, every error path."""

from __future__ import annotations

import itertools
import time

import pytest
from fastapi.testclient import TestClient

from backend.api import create_app
from backend.console import Console
from backend.control.operator import HeartbeatThread
from backend.settings import load_settings

TOKEN = "s3cret-token"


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
    # Shared CI machines stall threads for tens of ms; the watchdogs are widened here so the
    # API tests test the API (the watchdogs themselves are tested tick by tick elsewhere).
    settings = load_settings(
        paths={"data_dir": data},
        server={"token": TOKEN},
        rig={"simulated_stale_after_periods": 30, "sim_drive_watchdog_periods": 30},
        # and the operator deadman to 2 s (it is tested tick by tick in test_operator_deadman)
        safety={"operator_timeout_s": 2.0},
    )
    console = Console(settings, with_viewer=False)
    app = create_app(console)
    with TestClient(app, base_url="http://127.0.0.1") as c:
        c.headers["Authorization"] = f"Bearer {TOKEN}"
        wait_for(lambda: c.get("/api/status").json()["seq"] > 10)
        yield c


@pytest.fixture
def operator(client):
    """An operator holds the lease (RUN and IDENTIFY need one) for the test's duration."""
    console = client.app.state.console
    console.heartbeat("test")
    with HeartbeatThread(lambda: console.heartbeat("test"), period_s=0.05):
        yield


@pytest.fixture(autouse=True)
def idle(client):
    """Each test starts from IDLE with the rider hands-off."""
    st = client.get("/api/status").json()
    if st["mode"] in ("RUN", "IDENTIFY"):
        client.post("/api/disarm")
    client.put("/api/rider", json={"profile": "hands_off"})

    def idle_now() -> bool:
        # A reset is refused until fresh evidence arrives (a new frame after the fault), so it
        # is asked again until granted rather than once after a guessed delay.
        st = client.get("/api/status").json()
        if st["mode"] in ("FAULT", "ESTOP"):
            st = client.post("/api/reset").json()
        return st.get("mode") == "IDLE"

    wait_for(idle_now)


def test_health_and_status(client):
    assert client.get("/healthz").json() == {"ok": True, "loop_running": True}
    st = client.get("/api/status").json()
    assert st["mode"] == "IDLE" and st["rig_kind"] == "simulated" and st["rate_hz"] == 100.0
    assert st["speed_m_s"] == 20.0
    assert st["timing"]["ticks"] > 0
    assert st["parameters"]["provenance"]["source"] == "table1"
    assert st["gains"]["kp"] > 0


def test_telemetry_since_and_gap(client):
    r = client.get("/api/telemetry", params={"since": -1, "limit": 50}).json()
    seqs = [s["seq"] for s in r["samples"]]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert {
        "steer_angle_rad",
        "steer_ref_rad",
        "motor_current_a",
        "motor_voltage_v",
        "rider_torque_nm",
        "rider_torque_direct_nm",
        "rider_torque_true_nm",
        "roll_rad",
        "yaw_rad",
        "mode",
        "lateness_s",
        "time_s",
        "seq",
    } <= set(r["samples"][0])
    nxt = wait_for(
        lambda: client.get("/api/telemetry", params={"since": seqs[-1]}).json()["samples"]
    )
    assert nxt[0]["seq"] == seqs[-1] + 1
    assert client.get("/api/telemetry", params={"limit": 0}).status_code == 422


def test_stream_sequence_continuity(client):
    with client.websocket_connect("ws://127.0.0.1/api/stream?decimation=1") as ws:
        got: list[int] = []
        while len(got) < 60:
            msg = ws.receive_json()
            if msg["type"] == "samples":
                assert msg["gap"] == 0
                got += [s["seq"] for s in msg["samples"]]
    assert got == list(range(got[0], got[0] + len(got)))


def test_stream_decimation(client):
    with client.websocket_connect("ws://127.0.0.1/api/stream?decimation=5") as ws:
        seqs: list[int] = []
        while len(seqs) < 10:
            msg = ws.receive_json()
            if msg["type"] == "samples":
                seqs += [s["seq"] for s in msg["samples"]]
    assert all(s % 5 == 0 for s in seqs)
    assert all(b - a == 5 for a, b in itertools.pairwise(seqs))


def test_token_required_for_state_changes_but_not_estop(client):
    bare = {"Authorization": ""}
    assert client.post("/api/arm", headers=bare).status_code == 401
    assert client.put("/api/gains", json={"kp": 50}, headers=bare).status_code == 401
    assert client.post("/api/arm", headers={"Authorization": "Bearer wrong"}).status_code == 401
    assert client.get("/api/status", headers=bare).status_code == 200
    assert client.get("/api/status").json()["mode"] == "IDLE"  # nothing changed
    r = client.post("/api/estop", headers=bare)
    assert r.status_code == 200
    wait_for(lambda: client.get("/api/status").json()["mode"] == "ESTOP")
    assert client.post("/api/reset").json()["mode"] == "IDLE"


def test_arm_disarm_and_409(client, operator):
    r = client.post("/api/arm")
    assert r.status_code == 200 and r.json()["mode"] == "RUN"
    r = client.post("/api/identification")
    assert r.status_code == 409 and r.json()["code"] == "not_idle"
    assert client.post("/api/disarm").json()["mode"] == "IDLE"
    client.post("/api/estop")
    wait_for(lambda: client.get("/api/status").json()["mode"] == "ESTOP")
    r = client.post("/api/arm")
    assert r.status_code == 409 and r.json()["code"] == "not_idle" and r.json()["message"]


def test_speed(client):
    assert client.put("/api/speed", json={"speed_m_s": 25.0}).json() == {"speed_m_s": 25.0}
    wait_for(lambda: client.get("/api/status").json()["speed_m_s"] == 25.0)
    for bad in (0.0, -3.0, 1000.0, "fast"):
        r = client.put("/api/speed", json={"speed_m_s": bad})
        assert r.status_code == 422, bad
        assert r.json()["code"] in ("validation_error", "speed_out_of_range")
    assert client.get("/api/status").json()["speed_m_s"] == 25.0
    client.put("/api/speed", json={"speed_m_s": 20.0})


def test_gains_validation_and_refusal_change_nothing(client):
    before = client.get("/api/gains").json()
    assert all(abs(p["abs"]) < 1 for p in before["closed_loop_poles"])
    r = client.put("/api/gains", json={"kp": 1e5})
    assert r.status_code == 422
    body = r.json()
    assert body["code"] == "unstable_gains" and body["closed_loop_poles"]
    assert max(p["abs"] for p in body["closed_loop_poles"]) >= 1.0
    for bad in ({"kp": -1}, {"kd": "x"}, {"nope": 1}, {"derivative_filter_s": 0}):
        r = client.put("/api/gains", json=bad)
        assert r.status_code == 422 and r.json()["code"] == "validation_error", bad
        assert r.json()["errors"]
    assert client.get("/api/gains").json() == before
    r = client.put("/api/gains", json={"kp": before["kp"] * 0.8})
    assert r.status_code == 200 and r.json()["kp"] == pytest.approx(before["kp"] * 0.8)
    assert r.json()["ki"] == before["ki"]  # a subset leaves the rest
    client.put("/api/gains", json={"kp": before["kp"]})


def test_observer_switch_and_spec(client):
    o = client.get("/api/observer").json()
    assert o["kind"] == "luenberger" and len(o["poles"]) == 4
    assert all(p["abs"] < 1 for p in o["poles"])
    r = client.put("/api/observer", json={"kind": "kalman"})
    assert r.status_code == 200 and r.json()["kind"] == "kalman"
    r = client.put("/api/observer", json={"kind": "luenberger", "settling_time_s": 0.3})
    assert r.json()["settling_time_s"] == 0.3
    for bad in ({"kind": "magic"}, {"overshoot": 2.0}, {"settling_time_s": -1}):
        assert client.put("/api/observer", json=bad).status_code == 422
    r = client.put("/api/observer", json={"poles": [{"real": 1.5, "imag": 0}] * 4})
    assert r.status_code == 422
    assert client.get("/api/observer").json()["settling_time_s"] == 0.3
    client.put("/api/observer", json={"settling_time_s": 0.2})


def test_rider_profiles(client):
    r = client.put("/api/rider", json={"profile": "step", "torque_nm": 10.0})
    assert r.status_code == 200 and r.json()["profile"] == "step"
    wait_for(
        lambda: (
            (
                client.get("/api/telemetry", params={"since": -1, "limit": 10000}).json()[
                    "samples"
                ][-1]["rider_torque_true_nm"]
                or 0
            )
            > 9.9
        )
    )
    for body in (
        {"profile": "sine", "torque_nm": 3, "frequency_hz": 1},
        {"profile": "blocked"},
        {"profile": "ramp", "torque_nm": 5},
    ):
        assert client.put("/api/rider", json=body).status_code == 200
    assert client.put("/api/rider", json={"profile": "dance"}).status_code == 422
    assert client.put("/api/rider", json={"profile": "step", "torque_nm": 1e9}).status_code == 422


def test_model_and_parameters(client):
    m = client.get("/api/model", params={"speed": 20}).json()
    assert m["speed_m_s"] == 20 and m["eigenvalues"] and "yaw_zeros" in m
    assert client.get("/api/model", params={"speed": -1}).status_code == 422
    p = client.get("/api/parameters").json()
    assert p["inertia_kg_m2"] == 0.0415 and p["viscous_nm_s_per_rad"] == 13.956
    assert p["beta_eq_nm_s_per_rad"] == pytest.approx(13.956 - 2.5)


def test_recordings(client):
    r = client.post("/api/recordings/start", json={"name": "api-test"})
    assert r.status_code == 200
    rec_id = r.json()["recording_id"]
    assert client.post("/api/recordings/start").status_code == 409
    seq0 = client.get("/api/status").json()["seq"]  # 30 ticks recorded, however loaded the host
    wait_for(lambda: client.get("/api/status").json()["seq"] >= seq0 + 30)
    stopped = client.post("/api/recordings/stop").json()
    assert stopped["rows"] > 10 and stopped["gaps"] == 0
    assert client.post("/api/recordings/stop").status_code == 409
    listed = [x["recording_id"] for x in client.get("/api/recordings").json()["recordings"]]
    assert rec_id in listed
    csv_text = client.get(f"/api/recordings/{rec_id}/run.csv").text
    lines = csv_text.strip().splitlines()
    assert lines[0].startswith("time_s,voltage_v,angle_rad,current_a")
    assert len(lines) == stopped["rows"] + 1
    side = client.get(f"/api/recordings/{rec_id}/sidecar.json").json()
    assert side["complete"] and side["parameters"]["inertia_kg_m2"] == 0.0415
    assert client.get("/api/recordings/nope/run.csv").status_code == 404


def test_identification_conflicts_and_abort(client, operator):
    r = client.post("/api/identification", json={"duration_s": 30})
    assert r.status_code == 202
    run_id = r.json()["run_id"]
    assert client.post("/api/identification").status_code == 409
    wait_for(lambda: client.get(f"/api/identification/{run_id}").json()["progress"] > 0.01)
    assert client.get("/api/status").json()["mode"] == "IDENTIFY"
    assert client.post(f"/api/identification/{run_id}/apply").status_code == 409
    assert client.post(f"/api/identification/{run_id}/abort").json() == {"ok": True}
    wait_for(lambda: client.get(f"/api/identification/{run_id}").json()["state"] == "aborted")
    assert client.get("/api/status").json()["mode"] == "IDLE"
    assert client.get("/api/identification/nope").status_code == 404
    assert client.post("/api/identification", json={"amplitude_v": -1}).status_code == 422


def test_metrics(client):
    text = client.get("/metrics").text
    assert "countersteer_loop_ticks_total" in text
    assert 'countersteer_loop_lateness_seconds{quantile="0.99"}' in text
    assert 'countersteer_mode{mode="IDLE"} 1' in text
    assert "countersteer_faults_total" in text


def test_openapi_documents_units_and_examples(client):
    spec = client.get("/openapi.json").json()
    assert "/api/identification/{run_id}/apply" in spec["paths"]
    speed = spec["components"]["schemas"]["SpeedBody"]["properties"]["speed_m_s"]
    assert speed["examples"] == [20.0]


def test_sim_fault_injection_end_to_end(client, operator):
    """Injected NaN → FAULT with zero command, shown in status and metrics, reset only after
    the cause is gone."""
    client.post("/api/arm")
    r = client.post("/api/sim/faults", json={"kind": "nan_value"})
    assert r.status_code == 200
    st = wait_for(lambda: (s := client.get("/api/status").json())["mode"] == "FAULT" and s)
    assert st["fault"]["code"] == "SENSOR_NON_FINITE" and st["fault"]["remedy"]
    samples = client.get("/api/telemetry", params={"limit": 10000}).json()["samples"]
    first = next(s for s in samples if s["mode"] == "FAULT")
    assert first["motor_voltage_v"] == 0.0
    assert 'countersteer_faults_total{code="SENSOR_NON_FINITE"}' in client.get("/metrics").text
    assert client.post("/api/sim/faults", json={"kind": "nope"}).status_code == 422
    assert client.delete("/api/sim/faults").json() == {"ok": True}
    # Reset needs fresh evidence after the clear (a new measurement and status frame): until
    # then it is refused and changes nothing, so ask until it is granted.
    assert wait_for(lambda: client.post("/api/reset").json().get("mode") == "IDLE")
