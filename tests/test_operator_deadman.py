"""The operator deadman, tick by tick on the lockstep simulated rig (no threads, no sleeps).

In lockstep the lease's clock is the loop's own time base (``seq · dt``), so the tick at which
the deadman must trip is known exactly: the first tick whose age since the last heartbeat
exceeds ``safety.operator_timeout_s``.
"""

from __future__ import annotations

import math

import pytest
from lockstep import run_ticks

from backend.console import Console, ConsoleError
from backend.control.operator import HeartbeatThread, OperatorLease
from backend.control.telemetry import Mode
from backend.settings import load_settings
from core.rider import RiderProfile


@pytest.fixture
def console(make_lockstep):
    return make_lockstep(real_watchdogs=True)


def run(c: Console, n: int, operator: bool) -> list:
    return run_ticks(c, n, operator=operator)  # this file says each time whether one is present


def periods_to_trip(c: Console) -> int:
    """Ticks after the last heartbeat's tick until the deadman trips: the first age > timeout."""
    return math.floor(c.settings.safety.operator_timeout_s / c.dt + 1e-9) + 1


def test_the_default_timeout_is_half_a_second_from_config(console):
    assert console.settings.safety.operator_timeout_s == 0.5
    assert console.operator.timeout_s == 0.5
    assert periods_to_trip(console) == 51  # 100 Hz: 50 periods of age still hold the lease


def test_idle_never_faults_for_lack_of_an_operator(console):
    samples = run(console, 300, operator=False)
    assert {s.mode for s in samples} == {"IDLE"}
    assert console.runtime.fault_counts.get("OPERATOR_LOST", 0) == 0


def test_arm_and_identification_without_a_lease_are_refused_and_change_nothing(console):
    run(console, 10, operator=False)
    rider_before = console.rig.drive.rider
    for start in (console.arm, lambda: console.identification.start(duration_s=5.0)):
        with pytest.raises(ConsoleError) as exc:
            start()
        assert exc.value.code == "no_operator"
        assert "heartbeat" in str(exc.value)
        assert console.runtime.status.mode is Mode.IDLE
    assert console.rig.drive.rider is rider_before  # refused before the rider is touched
    assert console.identification.list() == []
    # a heartbeat that has lapsed is no lease either
    console.heartbeat("test")
    run(console, periods_to_trip(console), operator=False)
    with pytest.raises(ConsoleError) as exc:
        console.arm()
    assert exc.value.code == "no_operator"


@pytest.mark.parametrize("mode", ["RUN", "IDENTIFY"])
def test_lost_operator_stops_the_motor_at_the_exact_tick(console, mode):
    run(console, 10, operator=True)
    if mode == "RUN":
        console.arm()
        console.set_rider(RiderProfile(kind="step", torque_nm=5.0))
    else:
        console.identification.start(duration_s=30.0)
    run(console, 120, operator=True)  # driving: the command is not zero
    console.heartbeat("test")  # the last heartbeat, stamped at this tick's time
    samples = run(console, periods_to_trip(console) + 5, operator=False)
    k = periods_to_trip(console)
    assert all(s.mode == mode for s in samples[:k]), "tripped before the timeout"
    assert any(s.motor_voltage_v != 0.0 for s in samples[:k])
    tripped = samples[k]
    assert tripped.mode == "FAULT" and tripped.fault_code == "OPERATOR_LOST"
    assert tripped.motor_voltage_v == 0.0  # the detecting tick already commands zero
    assert all(s.motor_voltage_v == 0.0 for s in samples[k:])
    console.rig.advance()
    assert console.rig.drive.applied_voltage_v == 0.0
    fault = console.runtime.status.fault
    assert fault.code == "OPERATOR_LOST" and fault.mode_before == mode
    assert "no operator heartbeat for 0.51" in fault.reason and "limit 0.5 s" in fault.reason
    assert "heartbeat" in fault.remedy
    if mode == "IDENTIFY":
        (rec,) = console.identification.list()
        rec = console.identification.wait(rec.run_id, timeout_s=10.0)
        assert rec.state == "aborted" and "OPERATOR_LOST" in (rec.error or "")


def test_heartbeats_keep_run_going_and_reset_then_rearm_needs_a_fresh_one(console):
    run(console, 10, operator=True)
    console.arm()
    # one heartbeat every 50 periods (exactly the timeout): never lost
    for _ in range(6):
        console.heartbeat("test")
        assert {s.mode for s in run(console, 50, operator=False)} == {"RUN"}
    run(console, 2, operator=False)
    assert console.runtime.status.fault.code == "OPERATOR_LOST"
    # reset goes to IDLE (IDLE needs nobody); the next arm needs a live lease again
    console.reset()
    assert console.runtime.status.mode is Mode.IDLE
    with pytest.raises(ConsoleError) as exc:
        console.arm()
    assert exc.value.code == "no_operator"
    console.heartbeat("test")
    assert console.arm() == ("armed", "RUN")


def test_estop_outranks_the_deadman(console):
    run(console, 10, operator=True)
    console.arm()
    console.estop()
    run(console, 100, operator=False)
    st = console.runtime.status
    assert st.mode is Mode.ESTOP and st.fault.code == "ESTOP"


# ---------------------------------------------------------------------- the lease itself
class FakeClock:
    def __init__(self) -> None:
        self.ns = 0

    def __call__(self) -> int:
        return self.ns


def test_lease_age_alive_and_view_on_an_injected_clock():
    clock = FakeClock()
    lease = OperatorLease(0.5, clock_ns=clock)
    assert not lease.alive() and lease.age_ns() is None
    assert lease.view().as_dict() == {
        "alive": False,
        "age_s": None,
        "timeout_s": 0.5,
        "holder": None,
        "heartbeats": 0,
    }
    clock.ns = 1_000_000_000
    view = lease.beat("dashboard")
    assert view.alive and view.age_s == 0.0 and view.holder == "dashboard"
    clock.ns += 500_000_000
    assert lease.alive()  # exactly the timeout still holds
    clock.ns += 1
    assert not lease.alive() and lease.view().age_s == pytest.approx(0.500000001)
    assert lease.view().heartbeats == 1


@pytest.mark.parametrize("holder", ["", "x" * 65, "a b", "ü", "<script>"])
def test_bad_holder_names_are_refused_and_renew_nothing(console, holder):
    with pytest.raises(ConsoleError) as exc:
        console.heartbeat(holder)
    assert exc.value.code == "validation_error" and exc.value.status == 422
    assert console.operator.view().heartbeats == 0


def test_heartbeat_thread_beats_until_stopped_and_counts_errors():
    import threading

    calls: list[int] = []
    five = threading.Event()

    def beat() -> None:
        calls.append(1)
        if len(calls) == 2:
            raise OSError("server away")
        if len(calls) >= 5:
            five.set()

    hb = HeartbeatThread(beat, period_s=0.0)
    with hb:
        assert five.wait(30.0)
    n = len(calls)
    assert hb.errors == 1 and isinstance(hb.last_error, OSError)
    assert len(calls) == n  # stopped: no more beats


# ---------------------------------------------------------------------- over HTTP
@pytest.fixture
def api(console):
    from fastapi.testclient import TestClient

    from backend.api import create_app

    run(console, 10, operator=False)
    with TestClient(
        create_app(console, manage_lifecycle=False), base_url="http://127.0.0.1"
    ) as client:
        yield client


def test_heartbeat_endpoint_renews_the_lease_and_status_shows_it(api, console):
    st = api.get("/api/status").json()
    assert st["operator"] == {
        "alive": False,
        "age_s": None,
        "timeout_s": 0.5,
        "holder": None,
        "heartbeats": 0,
    }
    r = api.post("/api/arm")
    assert r.status_code == 409 and r.json()["code"] == "no_operator", r.text
    r = api.post("/api/operator/heartbeat", json={"holder": "dashboard"})
    assert r.status_code == 200, r.text
    lease = r.json()
    assert lease["alive"] and lease["holder"] == "dashboard" and lease["timeout_s"] == 0.5
    assert api.post("/api/operator/heartbeat").json()["holder"] == "operator"  # body optional
    assert api.get("/api/status").json()["operator"]["heartbeats"] == 2
    assert api.post("/api/arm").json()["mode"] == "RUN"
    run(console, periods_to_trip(console), operator=False)
    st = api.get("/api/status").json()
    assert st["mode"] == "FAULT" and st["fault"]["code"] == "OPERATOR_LOST"
    assert st["operator"]["alive"] is False
    r = api.post("/api/operator/heartbeat", json={"holder": "not ok"})
    assert r.status_code == 422 and r.json()["code"] == "validation_error"


def test_heartbeat_needs_the_token_when_one_is_set(tmp_path):
    from fastapi.testclient import TestClient

    from backend.api import create_app

    settings = load_settings(paths={"data_dir": tmp_path}, server={"token": "t0ken"})
    c = Console(settings, lockstep=True, with_viewer=False)
    try:
        with TestClient(
            create_app(c, manage_lifecycle=False), base_url="http://127.0.0.1"
        ) as client:
            assert client.post("/api/operator/heartbeat").status_code == 401
            assert c.operator.view().heartbeats == 0
            ok = client.post("/api/operator/heartbeat", headers={"Authorization": "Bearer t0ken"})
            assert ok.status_code == 200 and ok.json()["alive"]
    finally:
        c.stop()


# ---------------------------------------------------------------------- the threaded loop
def test_the_threaded_loop_stops_a_lapsed_lease_by_itself(tmp_path):
    """The served shape (loop thread at real deadlines), the lease on an injected clock: once
    the clock passes the timeout with no heartbeat, the loop alone latches OPERATOR_LOST and
    commands zero; no request is needed (a starved web server ends safe)."""
    import threading

    settings = load_settings(
        paths={"data_dir": tmp_path},
        rig={"simulated_stale_after_periods": 30, "sim_drive_watchdog_periods": 30},
    )
    c = Console(settings, with_viewer=False)
    clock = FakeClock()
    c.operator.clock_ns = clock
    c.start()
    try:
        tripped = threading.Event()
        for _ in range(2000):  # the first measurement (bounded wait on a condition)
            if c.runtime.ring.latest() is not None:
                break
            tripped.wait(0.01)
        c.heartbeat("test")
        assert c.arm()[1] == "RUN"
        head = c.runtime.ring.head_seq
        # the lease's clock runs on with no heartbeat: nothing else happens on the web side.
        # It runs in steps under a period (one jump of 0.5 s would be a host stall of the
        # loop, which the deadman does not count against the operator: OperatorLease.judge)
        beat_ns = clock.ns
        for _ in range(4000):
            if c.runtime.status.mode is Mode.FAULT:
                tripped.set()
                break
            clock.ns += 2_000_000
            tripped.wait(0.002)
        assert tripped.is_set(), c.runtime.status
        # after the timeout, and at most the stall credit's cap later (a loaded host)
        from backend.control.operator import STALL_CREDIT_TIMEOUTS

        assert 0.5e9 < clock.ns - beat_ns <= (1 + STALL_CREDIT_TIMEOUTS) * 0.5e9 + 0.1e9
        assert c.runtime.status.fault.code == "OPERATOR_LOST"
        samples = c.runtime.ring.read_since(head, 10000).samples
        first = next(i for i, s in enumerate(samples) if s.mode == "FAULT")
        assert all(s.motor_voltage_v == 0.0 for s in samples[first:])
    finally:
        c.stop()


# ---------------------------------------------------------------------- the served process
@pytest.mark.slow
def test_served_console_stops_by_itself_when_the_heartbeats_stop(tmp_path):
    """`countersteer serve` in RUN with a recording: the test's operator stops beating (as a
    closed dashboard or a dead script would) and sends nothing else; the server's own loop
    latches OPERATOR_LOST and the recording shows the command at zero from that tick on."""
    from test_reliability_server import ServedConsole, wait_for

    srv = ServedConsole(tmp_path / "data")
    try:
        # a start-up stall on a loaded machine may have latched SENSOR_STALE: back to IDLE
        wait_for(lambda: srv.post("/api/reset") and srv.status()["mode"] == "IDLE", 10.0, 0.2)
        assert srv.post("/api/arm").json()["mode"] == "RUN"
        assert srv.put("/api/rider", json={"profile": "step", "torque_nm": 5.0}).status_code == 200
        rec = srv.post("/api/recordings/start", json={"name": "deadman"}).json()
        wait_for(lambda: srv.status()["recording"]["rows"] > 50, 10.0)
        srv.operator.stop()
        timeout_s = srv.status()["operator"]["timeout_s"]
        st = srv.wait_mode("FAULT", timeout_s + 10.0)
        assert st["fault"]["code"] == "OPERATOR_LOST", st["fault"]
        assert st["operator"]["alive"] is False
        done = srv.post("/api/recordings/stop").json()
        text = srv.get(f"/api/recordings/{rec['recording_id']}/run.csv").text
        rows = [line.split(",") for line in text.strip().split("\n")]
        header, rows = rows[0], rows[1:]
        mode, volt = header.index("mode"), header.index("voltage_v")
        first = next(i for i, r in enumerate(rows) if r[mode] == "FAULT")
        assert any(float(r[volt]) != 0.0 for r in rows[:first])
        assert all(float(r[volt]) == 0.0 for r in rows[first:])
        assert done["rows"] == len(rows)
    finally:
        srv.stop()


@pytest.mark.slow
def test_the_python_clients_lease_holds_run_and_lapses_when_released(tmp_path):
    """`CountersteerClient.lease()` keeps RUN going well past the timeout; after the block
    the beats stop and the served loop stops the motor by itself."""
    import time

    from test_reliability_server import ServedConsole, wait_for

    from backend.client import CountersteerClient

    # 1.5 s: long enough for this shared machine's stalls, short enough to outlast in the test
    srv = ServedConsole(tmp_path / "data", env={"COUNTERSTEER_SAFETY__OPERATOR_TIMEOUT_S": "1.5"})
    srv.operator.stop()  # the harness's own operator leaves: the client is the only one
    try:
        # a start-up stall on a loaded machine may have latched SENSOR_STALE: back to IDLE
        wait_for(lambda: srv.post("/api/reset") and srv.status()["mode"] == "IDLE", 10.0, 0.2)
        with CountersteerClient(srv.url) as cs:
            with pytest.raises(Exception) as exc:  # no lease yet (the harness's has lapsed)
                wait_for(lambda: not cs.status()["operator"]["alive"], 10.0)
                cs.arm()
            assert getattr(exc.value, "code", None) == "no_operator", (exc.value, cs.status())
            with cs.lease("script") as beats:
                assert beats.period_s == pytest.approx(1.5 / 5)  # five beats per timeout
                assert cs.arm()["mode"] == "RUN"
                t0 = time.monotonic()
                while time.monotonic() - t0 < 4.0:  # > 2 timeouts: the beats keep it alive
                    assert cs.status()["mode"] == "RUN"
                    time.sleep(0.2)
                assert cs.status()["operator"]["holder"] == "script"
            st = wait_for(lambda: (s := cs.status())["mode"] == "FAULT" and s, 10.0)
            assert st["fault"]["code"] == "OPERATOR_LOST"
    finally:
        srv.stop()


def test_a_heartbeat_dates_from_its_arrival_at_the_web_server():
    """The guard's stamp (same monotonic clock) dates the lease, not the worker thread's turn:
    a beat that waited 0.3 s for a thread leaves a lease 0.3 s old, measured as that wait."""
    import time

    lease = OperatorLease(0.5)
    arrived = time.monotonic_ns() - 300_000_000
    lease.beat("dash", arrived_ns=arrived)
    assert lease.age_ns() >= 300_000_000
    waits = lease.wait_histograms()["dash"]
    assert waits["total"] == 1 and waits["max_s"] >= 0.3
    # an older arrival racing in later never moves the lease back in time
    lease.beat("dash", arrived_ns=arrived + 100_000_000)
    lease.beat("other", arrived_ns=arrived)
    assert lease.view().holder == "dash"
    assert lease.gap_histograms()["dash"]["counts"][1] == 1  # 0.1 s apart: the (0.05, 0.1] bucket


def test_an_injected_clock_ignores_the_web_servers_stamp():
    now = [5_000_000_000]
    lease = OperatorLease(0.5, clock_ns=lambda: now[0])
    lease.beat("dash", arrived_ns=1)  # another clock's reading: meaningless here
    assert lease.age_ns() == 0


def test_heartbeat_gaps_are_counted_per_holder_and_made_up_names_are_capped():
    from backend.control.operator import GAP_BUCKETS_S, MAX_GAP_HOLDERS

    now = [0]
    lease = OperatorLease(0.5, clock_ns=lambda: now[0])
    for gap_ms in (100, 100, 600, 2500):
        now[0] += gap_ms * 1_000_000
        lease.beat("dash")
    g = lease.gap_histograms()["dash"]
    assert g["total"] == 3 and g["max_s"] == 2.5
    assert g["counts"][GAP_BUCKETS_S.index(0.1)] == 1  # the first beat has no interval
    assert g["counts"][GAP_BUCKETS_S.index(0.75)] == 1
    assert g["counts"][-1] == 1  # beyond 2 s
    for k in range(3 * MAX_GAP_HOLDERS):
        lease.beat(f"h{k}")
        lease.beat(f"h{k}")
    assert len(lease.gap_histograms()) <= MAX_GAP_HOLDERS


def test_metrics_show_the_heartbeat_histograms(console):
    from backend.api.views import operator_gap_lines

    console.heartbeat("dash")
    console.heartbeat("dash")
    lines = operator_gap_lines("x_gap_seconds", "help", console.operator.gap_histograms())
    assert 'x_gap_seconds_bucket{holder="dash",le="+Inf"} 1' in lines
    assert 'x_gap_seconds_count{holder="dash"} 1' in lines


MS = 1_000_000
PERIOD = 10 * MS


def judged(lease: OperatorLease, now: list[int], ticks: int) -> list[bool]:
    out = []
    for _ in range(ticks):
        now[0] += PERIOD
        out.append(lease.judge(PERIOD))
    return out


def test_a_running_loop_without_beats_trips_after_exactly_the_timeout():
    now = [0]
    lease = OperatorLease(0.5, clock_ns=lambda: now[0])
    lease.beat("dash")
    verdicts = judged(lease, now, 60)
    assert verdicts.index(False) == 50  # age 510 ms at the 51st tick: the first above 0.5 s
    assert lease.stall_credit_s == 0.0


def test_a_host_stall_of_the_loop_itself_is_not_counted_against_the_operator():
    from backend.control.operator import STALL_CREDIT_TIMEOUTS

    """The loop held 0.5 s (the whole process starved): the beats that arrived meanwhile
    wait in the socket. The first tick after the stall must not trip; without beats the
    deadman trips 0.5 s of running loop later, and the credit never exceeds its cap."""
    now = [0]
    lease = OperatorLease(0.5, clock_ns=lambda: now[0])
    lease.beat("dash")
    judged(lease, now, 5)  # 50 ms
    now[0] += 490 * MS  # the stall: the next tick 490 ms after the previous one
    assert lease.judge(PERIOD)  # 540 ms old, 480 ms of it beyond the period: a stall
    assert lease.stall_credit_s == pytest.approx(0.48)
    lease.beat("dash")  # the queued beat taken up: the credit starts again
    assert lease.judge(PERIOD) and lease.stall_credit_s == 0.0
    # no more beats: 0.5 s of running loop, then the stop
    verdicts = judged(lease, now, 60)
    assert verdicts.index(False) == 50
    # a host frozen for 1 s (measured under load) does not trip either
    now[0] += 1_000 * MS
    lease.beat("dash")
    judged(lease, now, 1)
    now[0] += 1_000 * MS
    assert lease.judge(PERIOD) and lease.stall_credit_s == pytest.approx(0.99)
    # stall after stall with nobody beating: the credit is capped
    lease2_now = [0]
    lease2 = OperatorLease(0.5, clock_ns=lambda: lease2_now[0])
    lease2.beat("dash")
    alive = True
    t_lost = None
    for _ in range(100):
        lease2_now[0] += 300 * MS  # a tick every 300 ms: the loop mostly stalled
        alive = lease2.judge(PERIOD)
        if not alive:
            t_lost = lease2_now[0]
            break
    assert not alive and t_lost is not None
    assert lease2.stall_credit_s == STALL_CREDIT_TIMEOUTS * 0.5
    # at most the cap past the plain deadman
    assert t_lost <= (0.5 + STALL_CREDIT_TIMEOUTS * 0.5) * 1e9 + 300 * MS


def test_the_guard_extends_only_a_live_lease():
    """An authorized heartbeat's headers extend a live lease at once; a lapsed or never-held
    lease is started only by the route (which names the holder and logs the connect)."""
    import time

    lease = OperatorLease(0.5)
    assert not lease.extend(time.monotonic_ns())  # never held
    lease.beat("dash", arrived_ns=time.monotonic_ns() - 400_000_000)  # 0.4 s old
    now = time.monotonic_ns()
    assert lease.extend(now)
    assert lease.view().holder == "dash" and lease.age_ns() < 400_000_000
    assert not lease.extend(now - 1)  # an older arrival never moves it back
    lapsed = OperatorLease(0.5)
    lapsed.beat("dash", arrived_ns=time.monotonic_ns() - 600_000_000)
    assert not lapsed.extend(time.monotonic_ns()) and not lapsed.alive()
    assert not OperatorLease(0.5, clock_ns=lambda: 0).extend(time.monotonic_ns())  # lockstep
