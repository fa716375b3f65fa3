"""Nothing recorded is lost silently: a full disk and short writes on an injected writer, the
strict reader on what is left, the error contract of stop, and how a recording ended (the zero
command as its last row on shutdown)."""

from __future__ import annotations

import errno
import json
import math
import os

import pytest
from lockstep import run_ticks as run

from backend.control.recorder import COLUMNS, Recorder, RecordingError, format_row
from backend.control.ring import SampleRing
from backend.control.telemetry import TELEMETRY_FIELDS, TelemetrySample
from backend.runio import read_run_csv


def sample(seq: int, voltage: float = 1.5) -> TelemetrySample:
    values = {f: 0.0 for f in TELEMETRY_FIELDS}
    values.update(
        seq=seq,
        time_s=seq * 0.01,
        steer_angle_rad=0.001 * seq,
        motor_current_a=0.1,
        motor_voltage_v=voltage,
        stuck=False,
        rider_torque_true_nm=None,
        mode="RUN",
        fault_code=None,
        rider_torque_direct_nm=math.nan,
    )
    return TelemetrySample(**values)


class Disk:
    """An injected ``os.write`` with a capacity: writes what still fits (a short write), then
    fails with ENOSPC; ``chunk`` caps every call (short writes with space to spare)."""

    def __init__(self, free_bytes: float = math.inf, chunk: int | None = None) -> None:
        self.free = free_bytes
        self.chunk = chunk
        self.calls = 0

    def __call__(self, fd: int, data: bytes) -> int:
        self.calls += 1
        if self.free <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        n = len(data)
        if self.chunk is not None:
            n = min(n, self.chunk)
        n = int(min(n, self.free))
        written = os.write(fd, bytes(data[:n]))
        self.free -= written
        return written


@pytest.fixture
def ring():
    return SampleRing(5000)


def recorder(ring, tmp_path, disk: Disk) -> Recorder:
    # poll_s large: the writer thread never runs on its own, the test drains (as it would)
    return Recorder(ring, tmp_path, sidecar=lambda: {"rig_kind": "test"}, poll_s=3600, write=disk)


def header_bytes() -> int:
    return len((",".join(COLUMNS) + "\n").encode())


def test_full_disk_fails_the_recording_visibly_and_keeps_whole_rows(tmp_path, ring):
    disk = Disk()
    rec = recorder(ring, tmp_path, disk)
    try:
        info = rec.start(name="full")
        rows = [format_row(sample(i)).encode() for i in range(200)]
        for i in range(200):
            ring.append(sample(i))
        # room for 57 whole rows and a torn part of the 58th: the oracle, from the rows' bytes
        disk.free = sum(len(r) for r in rows[:57]) + len(rows[57]) // 2
        rec._drain(rec._active)  # the writer thread's batch
        want_rows = 57

        st = rec.active
        assert st is not None and st.active is False
        assert st.failed["reason"] == "disk_full" and st.failed["rows_written"] == want_rows
        assert st.rows == want_rows and st.last_seq == want_rows - 1

        # the file: header + whole rows only, the torn row cut off; the strict reader reads it
        data = info.csv_path.read_bytes()
        assert data == (",".join(COLUMNS) + "\n").encode() + b"".join(rows[:want_rows])
        run = read_run_csv(info.csv_path, rate_hz=100.0)
        assert len(run) == want_rows
        assert run.extras["seq"].tolist() == list(range(want_rows))

        # the disk is still full: the sidecar could not say it yet, and says nothing false
        meta = json.loads(info.sidecar_path.read_text())
        assert meta["complete"] is False
        # space returns: the writer's retry writes the sidecar with the failure
        disk.free = math.inf
        rec._retry_sidecars()
        meta = json.loads(info.sidecar_path.read_text())
        assert meta["complete"] is False
        assert meta["failed"]["reason"] == "disk_full"
        assert meta["failed"]["rows_written"] == want_rows == meta["rows"]
        assert meta["ended"]["reason"] == "disk_full"
        assert meta["ended"]["last_command_v"] == 1.5

        # stop answers in the error contract, once; then there is nothing to stop
        with pytest.raises(RecordingError) as exc:
            rec.stop()
        err = exc.value
        assert err.code == "recording_failed" and err.status == 507
        assert f"{want_rows} complete rows" in str(err) and "disk_full" in str(err)
        assert err.extra["recording"]["failed"]["rows_written"] == want_rows
        with pytest.raises(RecordingError) as exc:
            rec.stop()
        assert exc.value.code == "not_recording" and exc.value.status == 409
        assert rec.active is None

        # a new recording works once there is space again, complete and contiguous
        info2 = rec.start(name="after")
        for i in range(200, 260):
            ring.append(sample(i))
        done = rec.stop()
        assert done.rows == 60 and done.failed is None
        run2 = read_run_csv(info2.csv_path, rate_hz=100.0)
        assert run2.extras["seq"].tolist() == list(range(200, 260))
        meta2 = json.loads(info2.sidecar_path.read_text())
        assert meta2["complete"] is True and meta2["ended"]["reason"] == "stopped"

        listed = {r.recording_id: r for r in rec.list()}
        assert listed[info.recording_id].reason.endswith("(failed: disk_full)")
        assert listed[info.recording_id].rows == want_rows
    finally:
        rec.close()


def test_a_full_disk_at_stop_is_said_by_stop(tmp_path, ring):
    disk = Disk()
    rec = recorder(ring, tmp_path, disk)
    try:
        info = rec.start()
        for i in range(30):
            ring.append(sample(i))
        disk.free = 0
        with pytest.raises(RecordingError) as exc:
            rec.stop()
        assert exc.value.code == "recording_failed" and exc.value.status == 507
        assert "no rows" in str(exc.value)
        assert info.csv_path.read_bytes() == (",".join(COLUMNS) + "\n").encode()
    finally:
        rec.close()


def test_short_writes_are_completed_never_merged(tmp_path, ring):
    disk = Disk(chunk=7)  # every write is short: 7 bytes a call
    rec = recorder(ring, tmp_path, disk)
    try:
        info = rec.start()
        for i in range(120):
            ring.append(sample(i))
        done = rec.stop()
    finally:
        rec.close()
    expected = (",".join(COLUMNS) + "\n").encode() + b"".join(
        format_row(sample(i)).encode() for i in range(120)
    )
    assert info.csv_path.read_bytes() == expected
    assert done.rows == 120 and done.failed is None and disk.calls > 100
    assert read_run_csv(info.csv_path, rate_hz=100.0).extras["seq"].tolist() == list(range(120))
    assert json.loads(info.sidecar_path.read_text())["complete"] is True


def test_a_start_without_space_is_refused_and_leaves_nothing(tmp_path, ring):
    disk = Disk(free_bytes=header_bytes() // 2)
    rec = recorder(ring, tmp_path, disk)
    try:
        with pytest.raises(RecordingError) as exc:
            rec.start(name="nospace")
        assert exc.value.code == "recording_failed" and exc.value.status == 507
        assert rec.active is None and rec.list() == []
        assert list((tmp_path / "recordings").iterdir()) == []
        disk.free = math.inf
        assert rec.start(name="nospace").active  # the same name is free again
    finally:
        rec.close()


# ---------------------------------------------------------------------- the console, lockstep
@pytest.fixture
def console(make_lockstep):
    return make_lockstep(real_watchdogs=True)


def test_api_stop_of_a_failed_recording_is_the_error_contract(console):
    from fastapi.testclient import TestClient

    from backend.api import create_app

    disk = Disk()
    console.recorder._write = disk
    run(console, 10)
    with TestClient(
        create_app(console, manage_lifecycle=False), base_url="http://127.0.0.1"
    ) as client:
        started = client.post("/api/recordings/start", json={"name": "api"})
        assert started.status_code == 200, started.text
        run(console, 50)
        disk.free = 3 * len(format_row(sample(0)))  # a few rows, then the disk is full
        console.recorder._drain(console.recorder._active)
        st = client.get("/api/status").json()["recording"]
        assert st["active"] is False and st["failed"]["reason"] == "disk_full"
        r = client.post("/api/recordings/stop")
        assert r.status_code == 507, r.text
        body = r.json()
        assert body["code"] == "recording_failed" and "complete rows" in body["message"]
        assert client.get("/api/status").json()["recording"] is None
        disk.free = math.inf
        assert client.post("/api/recordings/start", json={"name": "again"}).status_code == 200
        run(console, 5)
        assert client.post("/api/recordings/stop").json()["rows"] == 5


@pytest.mark.parametrize("mode", ["RUN", "IDLE"])
def test_shutdown_records_the_zero_command_last_and_says_how_it_ended(console, mode):
    run(console, 10)
    if mode == "RUN":
        console.arm()
        from core.rider import RiderProfile

        console.set_rider(RiderProfile(kind="step", torque_nm=5.0))
    info = console.recorder.start(name="shutdown")
    run(console, 60)
    console.stop("sigterm")
    run_data = read_run_csv(info.csv_path, rate_hz=100.0)
    voltage = run_data.voltage_v
    assert voltage[-1] == 0.0
    if mode == "RUN":
        assert voltage[-2] != 0.0  # driving until the e-stop's tick
        assert run_data.extras["mode"][-1] == "ESTOP"
    meta = json.loads(info.sidecar_path.read_text())
    assert meta["complete"] is True
    assert meta["ended"]["reason"] == "sigterm"
    assert meta["ended"]["last_command_v"] == 0.0
    assert meta["ended"]["last_seq"] == int(run_data.extras["seq"][-1])


@pytest.mark.slow
def test_sigterm_in_run_ends_the_open_recording_on_the_zero_command(tmp_path):
    """The served process in RUN with a recording gets SIGTERM: the recording's last row is the
    zero command (the e-stop's tick) and its sidecar says how it ended."""
    from test_reliability_server import ServedConsole, wait_for

    srv = ServedConsole(tmp_path / "data")
    try:
        wait_for(lambda: srv.post("/api/reset") and srv.status()["mode"] == "IDLE", 10.0, 0.2)
        assert srv.post("/api/arm").json()["mode"] == "RUN"
        assert srv.put("/api/rider", json={"profile": "step", "torque_nm": 5.0}).status_code == 200
        rec = srv.post("/api/recordings/start", json={"name": "sigterm"}).json()
        wait_for(lambda: srv.status()["recording"]["rows"] > 50, 10.0)
        assert srv.status()["mode"] == "RUN"
    finally:
        srv.stop()
    folder = srv.data_dir / "recordings" / rec["recording_id"]
    run = read_run_csv(folder / "RUN.csv", rate_hz=100.0)
    meta = json.loads((folder / "RUN.json").read_text())
    assert run.voltage_v[-1] == 0.0
    assert any(v != 0.0 for v in run.voltage_v[-60:-1])  # it was driving until then
    assert meta["complete"] is True
    assert meta["ended"]["reason"] in ("sigterm", "shutdown")
    assert meta["ended"]["last_command_v"] == 0.0
    assert meta["ended"]["last_seq"] == int(run.extras["seq"][-1])
