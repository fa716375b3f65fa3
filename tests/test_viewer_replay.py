"""A recording in the 3D view: the publisher draws the recording's row at the scrubber's time
(the row written by the recorder's own formatter, read back by the replay), and the live view
comes back when the replay closes. The publisher is the only thread that touches viser."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from ports import free_port

from backend.api import create_app
from backend.console import Console
from backend.control.recorder import COLUMNS, format_row
from backend.control.telemetry import TELEMETRY_FIELDS, TelemetrySample
from backend.errors import CountersteerError
from backend.settings import load_settings
from backend.viewer import BikeViewer, bike_pose
from backend.viewer.replay import ViewerReplay


def sample(seq: int) -> TelemetrySample:
    """Distinct values in every drawn field: a row mixed up with its neighbour shows."""
    values: dict[str, object] = {name: 0.001 * seq for name in TELEMETRY_FIELDS}
    values.update(
        seq=seq,
        time_s=100.0 + 0.01 * seq,
        roll_rad=0.2 * math.sin(0.05 * seq),
        yaw_rad=0.01 * seq,
        steer_ref_rad=0.3 * math.cos(0.07 * seq),
        steer_angle_rad=2.5 * math.sin(0.03 * seq),  # past ±90° too
        rider_torque_nm=4.0 * math.sin(0.02 * seq),
        mode="RUN" if seq % 3 else "IDENTIFY",
        fault_code=None,
        stuck=seq % 2 == 0,
        rider_torque_true_nm=None,
        speed_m_s=5.0,
    )
    return TelemetrySample(**values)  # type: ignore[arg-type]


def write_recording(path: Path, samples: list[TelemetrySample], tail: str = "") -> None:
    path.write_text(",".join(COLUMNS) + "\n" + "".join(map(format_row, samples)) + tail)


def wait_until(cond, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return bool(cond())


class Live:
    def __init__(self, s: TelemetrySample) -> None:
        self.sample = s
        self.callers: set[str] = set()

    def __call__(self) -> TelemetrySample:
        self.callers.add(threading.current_thread().name)
        return self.sample


def test_the_viewer_draws_the_recordings_row_at_the_scrubber_time_then_live_again(tmp_path):
    rows = [sample(k) for k in range(200)]
    csv_path = tmp_path / "run.csv"
    write_recording(csv_path, rows)
    live = Live(sample(5000))
    replay = ViewerReplay()
    v = BikeViewer(live, rate_hz=60.0, replay=replay.frame)
    v.start("127.0.0.1", free_port())
    try:
        assert wait_until(lambda: (d := v.drawn()) is not None and d[0] == live.sample)
        for t, k in ((100.505, 50), (100.5, 50), (101.99, 199), (0.0, 0), (1e6, 199)):
            frame = replay.show("rec-1", csv_path, t)
            assert frame.row == k and frame.rows == 200
            # the frame published is the row as recorded (the last at or before t)
            assert wait_until(lambda f=frame: v.drawn() is not None and v.drawn()[0] == f.sample)
            drawn, label = v.drawn()  # type: ignore[misc]
            assert drawn == rows[k] and "REPLAY rec-1" in label
            # and the scene's handles hold that row's pose (computed independently)
            want = bike_pose(
                v._geometry,
                yaw_rad=rows[k].yaw_rad,
                roll_rad=rows[k].roll_rad,
                steer_ref_rad=rows[k].steer_ref_rad,
                steer_angle_rad=rows[k].steer_angle_rad,
                rider_torque_nm=rows[k].rider_torque_nm,
            )
            np.testing.assert_allclose(v._bar.wxyz, want.bar_wxyz, atol=1e-6)
            np.testing.assert_allclose(v._ghost.wxyz, want.ghost_wxyz, atol=1e-6)
            np.testing.assert_allclose(v._bike.wxyz, want.bike_wxyz, atol=1e-6)
            np.testing.assert_allclose(v._rear.wxyz, want.rear_wxyz, atol=1e-6)
            assert v._arrow.visible == want.torque_arrow_visible
            if want.torque_arrow_visible:
                np.testing.assert_allclose(v._arrow.points, want.torque_arrow_m, atol=1e-6)
        # a still scrubber draws nothing more
        published = v.stats().frames_published
        skipped = v.stats().frames_skipped
        assert wait_until(lambda: v.stats().frames_skipped >= skipped + 3)
        assert v.stats().frames_published == published
        replay.close()  # live again, though the live sample did not change meanwhile
        assert wait_until(lambda: v.drawn() is not None and v.drawn()[0] == live.sample)
        assert "REPLAY" not in v.drawn()[1]  # type: ignore[index]
    finally:
        v.stop()
    assert live.callers == {"viser-publisher"}


def test_a_row_still_being_written_is_not_shown_and_bad_files_are_refused(tmp_path):
    rows = [sample(k) for k in range(10)]
    growing = tmp_path / "growing.csv"
    write_recording(growing, rows, tail="101.0,0.1,0.2")  # a torn last line
    replay = ViewerReplay()
    assert replay.show("g", growing, 1e9).row == 9
    write_recording(growing, [*rows, sample(10)])  # the row completed: the file read again
    assert replay.show("g", growing, 1e9).row == 10
    not_ours = tmp_path / "other.csv"
    not_ours.write_text("a,b\n1,2\n")
    empty = tmp_path / "empty.csv"
    empty.write_text(",".join(COLUMNS) + "\n")
    for path, code in (
        (not_ours, "not_a_recording"),
        (empty, "empty_recording"),
        (tmp_path / "missing.csv", "not_found"),
    ):
        with pytest.raises(CountersteerError) as exc:
            replay.show("x", path, 0.0)
        assert exc.value.code == code
    with pytest.raises(CountersteerError):
        replay.show("g", growing, math.nan)
    assert replay.frame() is not None and replay.frame().row == 10  # refusals change nothing


@pytest.fixture
def client(tmp_path):
    console = Console(load_settings(paths={"data_dir": tmp_path}), lockstep=True, with_viewer=False)
    with TestClient(create_app(console, manage_lifecycle=False), base_url="http://127.0.0.1") as c:
        yield c, console
    console.stop()


def test_the_api_refuses_bad_replays_and_says_what_is_shown(client):
    c, console = client
    assert c.get("/api/viewer").json() == {
        "running": False,
        "replay": None,
        "frames_published": 0,
        "last_seq": None,
    }
    r = c.put("/api/viewer/replay", json={"recording_id": "nope", "time_s": 1.0})
    assert r.status_code == 409 and r.json()["code"] == "viewer_off"
    for body in (
        {"recording_id": "../etc/passwd", "time_s": 1.0},
        {"recording_id": "a", "time_s": "1"},
        {"recording_id": "a"},
        {"recording_id": "a", "time_s": 1.0, "extra": 1},
    ):
        r = c.put("/api/viewer/replay", json=body)
        assert r.status_code == 422, (body, r.text)
    # a state change from a form (what a cross-site page can send) is refused by the guard
    r = c.request("DELETE", "/api/viewer/replay", headers={"Origin": "http://evil.example"})
    assert r.status_code == 403
    r = c.request("DELETE", "/api/viewer/replay", headers={"X-Countersteer-Request": "1"})
    assert r.status_code == 200 and r.json()["ok"] is True
    assert console.viewer_replay.frame() is None
