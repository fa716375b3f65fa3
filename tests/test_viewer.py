"""The viser 3D view: kinematics against rotation matrices, the publisher against live viser."""

from __future__ import annotations

import math
import socket
import threading
import time
import urllib.request
from dataclasses import replace

import numpy as np
import pytest
import viser
from ports import free_port
from websockets.sync.client import connect

from backend.control.telemetry import TELEMETRY_FIELDS, TelemetrySample
from backend.sharp_config import load_sharp_params
from backend.viewer import BikeGeometry, BikeViewer, bike_pose
from backend.viewer.geometry import torque_arrow_length_m
from backend.viewer.server import readout_text

G = BikeGeometry.from_sharp(load_sharp_params())  # config/sharp1971.toml


# -- independent rotation oracles ---------------------------------------------------------------


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def quat_to_matrix(wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = (float(v) for v in wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def pose(**kw: float | None):
    args: dict[str, float | None] = dict(
        yaw_rad=0.0, roll_rad=0.0, steer_ref_rad=0.0, steer_angle_rad=0.0, rider_torque_nm=0.0
    )
    args.update(kw)
    return bike_pose(G, **args)


def world_from_rear(p, point: np.ndarray) -> np.ndarray:
    """A point of the rear frame in the world, through /bike (yaw) and /bike/rear (roll)."""
    return quat_to_matrix(p.bike_wxyz) @ quat_to_matrix(p.rear_wxyz) @ point


def rear_from_steer_child(child_wxyz: np.ndarray, point: np.ndarray) -> np.ndarray:
    """A point of /steer/<child> in the rear frame (child rotated about the steering axis)."""
    R_steer = quat_to_matrix(G.steer_wxyz)
    return G.steer_origin_m + R_steer @ quat_to_matrix(child_wxyz) @ point


# -- geometry -----------------------------------------------------------------------------------


def test_geometry_is_sharps_standard_machine() -> None:
    # The reference table (shared/reference/sharp1971-parameters.md), imperial → SI.
    ft = 0.3048
    assert G.a_m == pytest.approx(3.112 * ft, abs=1e-4)
    assert G.b_m == pytest.approx(1.574 * ft, abs=1e-4)
    assert G.trail_m == pytest.approx(0.38 * ft, abs=1e-4)
    assert G.h_m == pytest.approx(2.02 * ft, abs=1e-4)
    assert G.front_wheel_radius_m == G.rear_wheel_radius_m == pytest.approx(ft)
    assert G.caster_rad == pytest.approx(0.4715, abs=1e-4)  # Sharp: 0.4715 rad (27.0°)


def test_steering_axis_matches_sharps_definitions() -> None:
    eps = G.caster_rad
    axis = quat_to_matrix(G.steer_wxyz) @ np.array([0.0, 0.0, 1.0])
    # Tilted back from vertical by the caster angle.
    np.testing.assert_allclose(axis, [-math.sin(eps), 0.0, math.cos(eps)], atol=1e-12)
    # A (the origin, on the ground) lies a = 0.9485 m from the axis, perpendicular to it.
    o = G.steer_origin_m
    dist_A = np.linalg.norm(np.cross(-o, axis))
    assert dist_A == pytest.approx(G.a_m, abs=1e-12)
    # The front contact point lies the normal trail t = 0.1158 m from the axis.
    contact = np.array([G.front_contact_x_m, 0.0, 0.0])
    assert np.linalg.norm(np.cross(contact - o, axis)) == pytest.approx(G.trail_m, abs=1e-12)
    # ... and behind the axis' ground point (positive trail).
    assert G.front_contact_x_m < G.steer_axis_ground_x_m
    # Wheelbase b + (a − t)/cos ε: 1.414 m (the brief's "a + b ≈ 1.43" neglects caster).
    assert G.wheelbase_m == pytest.approx(G.b_m + (G.a_m - G.trail_m) / math.cos(eps), abs=1e-12)
    assert 1.40 < G.wheelbase_m < 1.43
    # The same from the model's own geometry (core.sharp derives it independently).
    p = load_sharp_params()
    assert G.front_contact_x_m == pytest.approx(p.x_f, abs=1e-12)
    assert G.wheelbase_m == pytest.approx(p.wheelbase, abs=1e-12)


def test_front_wheel_touches_the_ground_at_the_contact_point() -> None:
    centre = rear_from_steer_child(pose().front_wxyz, np.array([G.fork_offset_m, 0.0, 0.0]))
    np.testing.assert_allclose(
        centre, [G.front_contact_x_m, 0.0, G.front_wheel_radius_m], atol=1e-12
    )


def test_handlebar_height_upright() -> None:
    bar = rear_from_steer_child(pose().bar_wxyz, np.array([0.0, 0.0, G.bar_height_on_axis_m]))
    assert bar[2] == pytest.approx(0.95, abs=1e-12)


def test_bad_geometry_is_refused() -> None:
    with pytest.raises(ValueError, match="a_m"):
        replace(G, a_m=-1.0)
    with pytest.raises(ValueError, match="caster_rad"):
        replace(G, caster_rad=math.radians(80))
    with pytest.raises(ValueError, match="h_m"):
        replace(G, h_m=float("nan"))


# -- pose: Sharp's signs (x forward, y right, z down) drawn in a z-up scene ---------------------


@pytest.mark.parametrize("phi", [0.1, -0.3, 0.7])
def test_positive_roll_leans_right(phi: float) -> None:
    cg = world_from_rear(pose(roll_rad=phi), np.array([0.0, 0.0, G.h_m]))
    # Right is −y in the z-up scene: the mass centre moves h sin φ right and drops h(1 − cos φ).
    np.testing.assert_allclose(cg, [0.0, -G.h_m * math.sin(phi), G.h_m * math.cos(phi)], atol=1e-12)


@pytest.mark.parametrize("psi", [0.2, -1.0, 3.0])
def test_positive_yaw_turns_right(psi: float) -> None:
    nose = world_from_rear(pose(yaw_rad=psi), np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(nose, rot_z(-psi) @ [1.0, 0.0, 0.0], atol=1e-12)
    if 0 < psi < math.pi:
        assert nose[1] < 0.0  # heading towards the right


def test_positive_steer_turns_front_wheel_right_and_keeps_its_contact_on_the_axis_circle() -> None:
    delta = 0.3
    p = pose(steer_ref_rad=delta)
    ahead = rear_from_steer_child(p.front_wxyz, np.array([G.fork_offset_m + 0.3, 0.0, 0.0]))
    centre = rear_from_steer_child(p.front_wxyz, np.array([G.fork_offset_m, 0.0, 0.0]))
    assert (ahead - centre)[1] < 0.0  # the wheel's front points right (−y)
    # Rotating about the steering axis keeps the distance to it.
    axis = quat_to_matrix(G.steer_wxyz) @ [0.0, 0.0, 1.0]
    d = np.linalg.norm(np.cross(centre - G.steer_origin_m, axis))
    assert d == pytest.approx(G.fork_offset_m, abs=1e-12)
    # Independent oracle: the same rotation as a product of matrices.
    expected = G.steer_origin_m + rot_y(-G.caster_rad) @ rot_z(-delta) @ [G.fork_offset_m, 0, 0]
    np.testing.assert_allclose(centre, expected, atol=1e-12)


def test_bar_follows_measured_angle_and_ghost_the_reference() -> None:
    p = pose(steer_angle_rad=0.1, steer_ref_rad=0.4)
    grip = G.right_grip_in_bar_m
    bar_grip = quat_to_matrix(p.bar_wxyz) @ grip
    ghost_grip = quat_to_matrix(p.ghost_wxyz) @ grip
    np.testing.assert_allclose(bar_grip, rot_z(-0.1) @ grip, atol=1e-12)
    np.testing.assert_allclose(ghost_grip, rot_z(-0.4) @ grip, atol=1e-12)
    assert (
        bar_grip[0] < 0.0 and ghost_grip[0] < bar_grip[0]
    )  # steering right pulls the right grip back
    np.testing.assert_allclose(p.front_wxyz, p.ghost_wxyz)  # the front frame steers with δ


@pytest.mark.parametrize("torque", [10.0, -4.0])
def test_torque_arrow_points_the_way_the_rider_pushes(torque: float) -> None:
    p = pose(rider_torque_nm=torque)
    start, end = p.torque_arrow_m[0]
    np.testing.assert_allclose(start, G.right_grip_in_bar_m)
    # Positive torque steers right: the right grip is pushed back (−x), sqrt-scaled.
    length = 0.2 * math.sqrt(abs(torque))
    np.testing.assert_allclose(end - start, [-math.copysign(length, torque), 0, 0], atol=1e-12)
    assert p.torque_arrow_visible


def test_torque_arrow_is_readable_at_1_nm_and_grows_monotonically() -> None:
    # 1 N m: at least a fifth of a metre (the issue: 3 cm was unreadable); 10 N m still < 1 m
    assert torque_arrow_length_m(1.0) >= 0.2
    assert torque_arrow_length_m(10.0) < 1.0
    lengths = [torque_arrow_length_m(t) for t in (0.1, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0)]
    assert lengths == sorted(lengths)
    assert torque_arrow_length_m(-3.0) == -torque_arrow_length_m(3.0)


def test_nulls_draw_as_upright_and_tiny_torque_hides_the_arrow() -> None:
    p = bike_pose(
        G, yaw_rad=None, roll_rad=float("nan"), steer_ref_rad=None, steer_angle_rad=None,
        rider_torque_nm=None,
    )  # fmt: skip
    for q in (p.bike_wxyz, p.rear_wxyz, p.front_wxyz, p.bar_wxyz, p.ghost_wxyz):
        np.testing.assert_allclose(q, [1, 0, 0, 0], atol=1e-15)
    assert not p.torque_arrow_visible
    assert not pose(rider_torque_nm=0.01).torque_arrow_visible


# -- the live viser server and its publisher ----------------------------------------------------


def make_sample(seq: int, **kw: object) -> TelemetrySample:
    values: dict[str, object] = {name: 0.0 for name in TELEMETRY_FIELDS}
    values.update(
        seq=seq, time_s=seq * 0.01, mode="RUN", fault_code=None, stuck=False,
        rider_torque_true_nm=None, speed_m_s=20.0,
    )  # fmt: skip
    values.update(kw)
    return TelemetrySample(**values)  # type: ignore[arg-type]


class Source:
    """A fake telemetry source that records which threads call it."""

    def __init__(self) -> None:
        self.sample: TelemetrySample | None = None
        self.callers: set[str] = set()
        self.calls = 0

    def __call__(self) -> TelemetrySample | None:
        self.callers.add(threading.current_thread().name)
        self.calls += 1
        return self.sample


def wait_until(cond, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


@pytest.fixture
def viewer():
    source = Source()
    v = BikeViewer(source, rate_hz=60.0)
    port = v.start("127.0.0.1", free_port())
    try:
        yield v, source, port
    finally:
        v.stop()


def test_serves_the_page_and_publishes_only_new_samples(viewer) -> None:
    v, source, port = viewer
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5) as r:
        assert r.status == 200
        assert b"<html" in r.read(2000).lower()
    # No sample yet: every wake-up is skipped.
    assert wait_until(lambda: v.stats().frames_skipped >= 3)
    assert v.stats().frames_published == 0
    # A new seq, waited for until drawn: each one is published once, whatever the load.
    for seq in range(1, 40):
        source.sample = make_sample(seq, roll_rad=0.01 * seq, rider_torque_nm=3.0)
        assert wait_until(lambda seq=seq: v.stats().last_seq == seq)
    published = v.stats().frames_published
    assert published >= 5
    assert published == 39
    # Same seq again: nothing more is published, the skip counter moves instead.
    skipped = v.stats().frames_skipped
    assert wait_until(lambda: v.stats().frames_skipped >= skipped + 5)
    assert v.stats().frames_published == published
    # The source was called from the publisher thread only.
    assert source.callers == {"viser-publisher"}


def test_a_websocket_client_connects_and_receives_the_scene(viewer) -> None:
    v, source, port = viewer
    source.sample = make_sample(1)
    with connect(
        f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], open_timeout=5
    ) as ws:
        first = ws.recv(timeout=5)
        assert isinstance(first, bytes) and len(first) > 0  # msgpack scene messages
    assert wait_until(lambda: v.stats().frames_published >= 1)


def test_reports_the_port_viser_actually_took() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        asked = taken.getsockname()[1]
        v = BikeViewer(lambda: None)
        try:
            got = v.start("127.0.0.1", asked)
            assert got != asked  # viser moved on silently
            assert v.port == got and v.url("127.0.0.1") == f"http://127.0.0.1:{got}"
            with urllib.request.urlopen(f"http://127.0.0.1:{got}/", timeout=5) as r:
                assert r.status == 200
        finally:
            v.stop()


def test_stops_cleanly_and_frees_the_port() -> None:
    v = BikeViewer(lambda: make_sample(1))
    port = v.start("127.0.0.1", free_port())
    assert wait_until(lambda: v.stats().frames_published >= 1)
    v.stop()
    assert not v.stats().publisher_alive
    assert v.port is None
    with socket.socket() as s:
        assert s.connect_ex(("127.0.0.1", port)) != 0  # nobody listens any more
    v.stop()  # twice is harmless


def test_a_failing_source_does_not_kill_the_publisher() -> None:
    calls = {"n": 0}

    def flaky() -> TelemetrySample | None:
        calls["n"] += 1
        if calls["n"] % 2:
            raise RuntimeError("ring not ready")
        return make_sample(calls["n"], roll_rad=0.001 * calls["n"])  # a new picture each time

    v = BikeViewer(flaky, rate_hz=100.0)
    v.start("127.0.0.1", free_port())
    try:
        assert wait_until(lambda: v.stats().frames_published >= 3)
        assert v.stats().publisher_alive
    finally:
        v.stop()


def test_bad_rate_is_refused_and_start_twice_is_refused() -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        BikeViewer(lambda: None, rate_hz=0.0)
    v = BikeViewer(lambda: None)
    v.start("127.0.0.1", free_port())
    try:
        with pytest.raises(RuntimeError, match="already"):
            v.start("127.0.0.1", free_port())
    finally:
        v.stop()


def test_readout_names_the_angles_in_degrees() -> None:
    text = readout_text(
        make_sample(1, steer_angle_rad=math.radians(3.0), steer_ref_rad=math.radians(-2.0),
                    rider_torque_nm=1.25)
    )  # fmt: skip
    assert "θ_h +3.0°" in text and "δ -2.0°" in text and "+1.25 N m" in text


class SteppedTime:
    """Time owned by the test: the clock moves only when the publisher sleeps.

    The first sleep waits for :attr:`go` (so hooks are installed before any frame); a sleep that
    would pass ``until_s`` sets :attr:`done` and parks until :attr:`release`.
    """

    def __init__(self, until_s: float) -> None:
        self.now_ns = 0
        self.until_ns = round(until_s * 1e9)
        self.go = threading.Event()
        self.done = threading.Event()
        self.release = threading.Event()

    def clock_ns(self) -> int:
        return self.now_ns

    def sleep(self, seconds: float) -> None:
        assert self.go.wait(10.0)
        target = self.now_ns + round(seconds * 1e9)
        if target > self.until_ns:
            self.done.set()
            self.release.wait(10.0)
            return
        self.now_ns = target


def test_publishes_at_most_the_rate_and_each_frame_in_one_atomic_block() -> None:
    seq = {"n": 0}

    def fresh() -> TelemetrySample:  # a new picture at every call: never a reason to skip
        seq["n"] += 1
        return make_sample(seq["n"], roll_rad=0.001 * seq["n"])

    clock = SteppedTime(until_s=1.0)
    v = BikeViewer(fresh, rate_hz=30.0, clock_ns=clock.clock_ns, sleep_s=clock.sleep)
    v.start("127.0.0.1", free_port())
    try:
        server = v._server
        assert server is not None
        real_atomic = server.atomic
        blocks = {"n": 0}

        def counting_atomic():  # type: ignore[no-untyped-def]
            blocks["n"] += 1
            return real_atomic()

        server.atomic = counting_atomic  # type: ignore[method-assign]
        start = v.stats().frames_published  # the publisher waits for `go`: nothing yet
        clock.go.set()
        assert clock.done.wait(10.0)
        frames = v.stats().frames_published - start
        elapsed = clock.now_ns / 1e9
        block_count = blocks["n"]
    finally:
        clock.release.set()
        v.stop()
    # Absolute deadlines at 30 Hz: never more than one frame per period (+1 at the edges).
    assert frames <= 30.0 * elapsed + 1
    assert frames >= 10
    assert start == 0 and frames == 30  # deadlines k/30 s for k = 1..30 within the second
    assert block_count >= frames  # one server.atomic() per published frame
    assert block_count <= frames + 1
    assert block_count == frames


@pytest.mark.parametrize("angle_deg", [179.7, -120.0, 95.0])
def test_a_bar_past_90_degrees_does_not_look_like_a_straight_one(angle_deg: float) -> None:
    """The bar tube alone is symmetric (179.7° ≈ 0° to the eye); its pointer is not."""
    tip = G.bar_pointer_tip_in_bar_m
    straight = quat_to_matrix(pose(steer_angle_rad=0.0).bar_wxyz) @ tip
    wound = quat_to_matrix(pose(steer_angle_rad=math.radians(angle_deg)).bar_wxyz) @ tip
    assert straight[0] > 0.1  # forward at 0°
    assert wound[0] < 0.0  # beyond ±90° it points backwards: visibly turned round


def test_a_new_sample_that_looks_the_same_is_not_sent_again(viewer) -> None:
    """A bike at rest: new seqs, the same picture. Re-sending it would make every browser render
    a frame (software WebGL: the CPU the dashboard's e-stop feedback needs)."""
    v, source, _port = viewer
    source.sample = make_sample(1, roll_rad=0.1, rider_torque_nm=2.0)
    assert wait_until(lambda: v.stats().last_seq == 1)
    published = v.stats().frames_published
    for seq in range(2, 12):  # tiny differences below what the label or the pose can show
        source.sample = make_sample(seq, roll_rad=0.1 + 1e-7 * seq, rider_torque_nm=2.0)
        assert wait_until(lambda seq=seq: v.stats().last_seq == seq)
    assert v.stats().frames_published == published
    source.sample = make_sample(12, roll_rad=0.2, rider_torque_nm=2.0)  # a visible change
    assert wait_until(lambda: v.stats().last_seq == 12)
    assert v.stats().frames_published == published + 1


def test_a_torque_jittering_around_zero_does_not_flip_the_label() -> None:
    """At rest the estimate jitters by a few mN m around zero: "-0.00" against "+0.00" made a
    new label, and so a frame in every browser, at the publisher's full rate (measured: 30
    frames/s in IDLE with nobody touching anything; software WebGL then took the CPU the
    e-stop's feedback needs)."""
    plus, minus = make_sample(1, rider_torque_nm=0.003), make_sample(2, rider_torque_nm=-0.003)
    assert readout_text(plus) == readout_text(minus)
    assert "τ̂ +0.00 N m" in readout_text(minus)
    assert "φ +0.0°" in readout_text(make_sample(3, roll_rad=-1e-4))
    assert "τ̂ -0.01 N m" in readout_text(make_sample(4, rider_torque_nm=-0.006))  # still signed


def test_a_bike_at_rest_with_a_jittering_estimate_is_drawn_once(viewer) -> None:
    v, source, _port = viewer
    source.sample = make_sample(1, mode="IDLE", rider_torque_nm=0.002)
    assert wait_until(lambda: v.stats().last_seq == 1)
    published = v.stats().frames_published
    for seq in range(2, 12):
        source.sample = make_sample(seq, mode="IDLE", rider_torque_nm=0.004 * (-1) ** seq)
        assert wait_until(lambda seq=seq: v.stats().last_seq == seq)
    assert v.stats().frames_published == published
