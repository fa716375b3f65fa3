"""The event log: ordering, bounds, the file and the log written off the loop, and the events
the console emits (lockstep rig, no threads, no sleeps)."""

from __future__ import annotations

import json
import logging
import threading

import pytest
from lockstep import run_ticks as run

from backend.console import ConsoleError
from backend.control.events import EVENTS_FILE, EventLog
from backend.rig.sim_drive import FaultInjection, FaultKind
from core.rider import RiderProfile


def test_append_never_writes_the_file_the_writer_does(tmp_path):
    ev = EventLog(tmp_path)
    ev.append("arm", "armed", 1.0)
    assert not (tmp_path / EVENTS_FILE).exists()  # the appending thread did no I/O
    assert ev.flush() == 1
    lines = (tmp_path / EVENTS_FILE).read_text().splitlines()
    assert [json.loads(x)["kind"] for x in lines] == ["arm"]
    assert ev.flush() == 0  # nothing twice


def test_since_and_bounded_ring(tmp_path):
    ev = EventLog(tmp_path, capacity=5)
    for i in range(8):
        ev.append("gains", f"g{i}", float(i))
    assert [e.seq for e in ev.since()] == [3, 4, 5, 6, 7]
    assert [e.text for e in ev.since(5)] == ["g6", "g7"]
    assert [e.seq for e in ev.since(-1, limit=2)] == [6, 7]
    ev.flush()
    # the file keeps everything, the ring only the newest
    assert len((tmp_path / EVENTS_FILE).read_text().splitlines()) == 8


def test_unknown_kind_refused():
    with pytest.raises(ValueError, match="unknown event kind"):
        EventLog(None).append("explosion", "?", 0.0)


def test_concurrent_appends_keep_every_event_once(tmp_path):
    ev = EventLog(tmp_path, capacity=10_000)

    def writer(k):
        for i in range(500):
            ev.append("speed", f"{k}-{i}", 0.0)

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    ev.flush()
    seqs = [json.loads(x)["seq"] for x in (tmp_path / EVENTS_FILE).read_text().splitlines()]
    assert sorted(seqs) == list(range(2000))
    assert [e.seq for e in ev.since()] == list(range(2000))


def test_write_failure_is_said_and_retried(tmp_path, caplog):
    target = tmp_path / "missing-dir"
    ev = EventLog(target)
    ev.append("estop", "E-STOP", 2.0)
    with caplog.at_level(logging.ERROR, logger="countersteer.events"):
        ev.flush()
    assert ev.write_errors == 1 and ev.last_write_error
    assert any("cannot write" in r.message for r in caplog.records)
    target.mkdir()
    ev.append("reset", "reset", 3.0)
    ev.flush()
    kinds = [json.loads(x)["kind"] for x in (target / EVENTS_FILE).read_text().splitlines()]
    assert kinds == ["estop", "reset"]  # the first one was kept, not lost


def test_faults_and_estops_reach_the_servers_log_as_warnings(caplog):
    ev = EventLog(None)
    ev.append("fault", "SENSOR_STALE: no new measurement", 1.0, code="SENSOR_STALE")
    with caplog.at_level(logging.INFO, logger="countersteer.events"):
        ev.flush()
    rec = caplog.records[-1]
    assert rec.levelno == logging.WARNING and "SENSOR_STALE" in rec.getMessage()


# --- what the console emits ------------------------------------------------------------------


@pytest.fixture
def console(make_lockstep):
    c = make_lockstep()
    c.heartbeat("test")  # the operator is present (RUN and IDENTIFY need a live lease)
    return c


def test_console_operations_are_events_at_their_control_time(console, tmp_path):
    run(console, 10)
    console.arm()
    run(console, 10)
    console.set_gains(kp=90.0)
    console.set_speed(15.0)
    console.set_rider(RiderProfile("step", torque_nm=2.0, balance=True))
    console.estop()
    run(console, 2)
    console.reset()
    console.rig.inject(FaultInjection(kind=FaultKind.NAN_VALUE, count=1))
    run(console, 3)
    console.reset_bike()
    kinds = [e.kind for e in console.events.since()]
    assert kinds == [
        "operator_connect", "arm", "gains", "speed", "rider", "estop", "reset", "fault",
        "reset", "bike_reset",
    ]  # fmt: skip
    fault = next(e for e in console.events.since() if e.kind == "fault")
    assert fault.data["code"] == "SENSOR_NON_FINITE" and "SENSOR_NON_FINITE" in fault.text
    times = [e.time_s for e in console.events.since()]
    assert times == sorted(times) and times[1] > 0.0  # the connect came at t = 0
    console.stop()  # flushes
    lines = (tmp_path / EVENTS_FILE).read_text().splitlines()
    assert [json.loads(x)["kind"] for x in lines] == kinds


def test_refused_operations_are_not_events(console):
    run(console, 5)
    with pytest.raises(ConsoleError):
        console.set_speed(-3.0)
    with pytest.raises(ConsoleError):
        console.set_gains(kp=-5.0)
    assert [e.kind for e in console.events.since()] == ["operator_connect"]


def test_identification_start_and_end(console):
    run(console, 5)
    rec = console.identification.start(duration_s=5.0)
    run(console, 20)
    console.disarm()
    kinds = [(e.kind, e.data.get("run_id")) for e in console.events.since()]
    assert ("identification_start", rec.run_id) in kinds
    assert ("identification_end", rec.run_id) in kinds


def test_operator_connect_and_lost(console):
    """The lease lapsing is an event in any mode (and in RUN also the OPERATOR_LOST fault)."""
    run(console, 5)
    console.arm()
    timeout_ticks = round(console.settings.safety.operator_timeout_s / console.dt)
    for _ in range(timeout_ticks + 5):  # no heartbeats
        console.rig.advance()
        console.runtime.tick()
    console.heartbeat("second-operator")
    kinds = [e.kind for e in console.events.since()]
    assert kinds[:2] == ["operator_connect", "arm"]
    lost = kinds.index("operator_lost")
    assert "fault" in kinds[lost - 1 : lost + 2]  # OPERATOR_LOST latched at the same tick
    assert kinds[-1] == "operator_connect"
    assert console.events.since()[-1].data["holder"] == "second-operator"
    fault = next(e for e in console.events.since() if e.kind == "fault")
    assert fault.data["code"] == "OPERATOR_LOST"
