"""The viser 3D view: Sharp's motorcycle, the handlebar at θ_h, a ghost at δ, the rider torque.

viser runs its own HTTP+websocket server on its own port (it cannot be mounted in FastAPI); the
dashboard embeds it in an iframe. One publisher thread (a ``PeriodicThread``) reads the newest
telemetry snapshot at about 30 Hz and applies a frame's updates inside ``server.atomic()``. It is
the only thread that touches the scene after start-up, and it never runs on the control thread:
each handle assignment takes a lock and allocates, which the control tick must not pay for.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import viser

from backend.control.telemetry import TelemetrySample
from backend.sharp_config import load_sharp_params
from backend.timing import PeriodicThread, TimingWindow
from backend.viewer.geometry import (
    BAR_HALF_WIDTH_M,
    BAR_POINTER_M,
    BikeGeometry,
    BikePose,
    bike_pose,
)
from backend.viewer.replay import ReplayFrame
from core.sharp import SharpParams

log = logging.getLogger(__name__)

PUBLISH_RATE_HZ = 30.0  # viser batches at ~60 Hz per client; 30 Hz looks smooth and costs half
STALE_AFTER_S = 0.5  # the dashboard's definition of stale, kept the same here

_FRAME = (90, 100, 120)
_RIDER = (60, 90, 160)
_TYRE = (30, 30, 30)
_FORK = (170, 170, 180)
_BAR = (220, 60, 40)
_GHOST = (60, 200, 90)
_TORQUE = (250, 190, 20)
_GRIP_RIGHT = (250, 250, 250)


@dataclass(frozen=True)
class ViewerStats:
    """What the publisher has done so far (read from any thread)."""

    frames_published: int  # frames sent to the scene
    frames_skipped: int  # wake-ups with no new sample (same seq, or none yet)
    last_seq: int | None  # seq of the last sample drawn
    publisher_alive: bool


class BikeViewer:
    """A viser server with the motorcycle scene and one publisher thread.

    The geometry is ``geometry``, or drawn from ``sharp_params`` (a ``core.sharp.SharpParams``),
    or ``config/sharp1971.toml`` by default.

    ``latest`` returns the newest telemetry sample (or None before the first); it is called only
    from the publisher thread, never from the caller's thread or the control thread.
    """

    def __init__(
        self,
        latest: Callable[[], TelemetrySample | None],
        geometry: BikeGeometry | None = None,
        *,
        sharp_params: SharpParams | None = None,
        rate_hz: float = PUBLISH_RATE_HZ,
        clock_ns: Callable[[], int] = time.perf_counter_ns,
        sleep_s: Callable[[float], None] = time.sleep,
        replay: Callable[[], ReplayFrame | None] | None = None,
    ) -> None:
        if not (math.isfinite(rate_hz) and 0.0 < rate_hz <= 120.0):
            raise ValueError(f"rate_hz must lie in (0, 120], got {rate_hz!r}")
        if geometry is not None and sharp_params is not None:
            raise ValueError("give either geometry or sharp_params, not both")
        self._latest = latest
        self._replay = replay  # a recording's frame shown instead of the live telemetry
        self._replay_drawn: ReplayFrame | None = None
        self._drawn: tuple[TelemetrySample, str] | None = None  # the last frame: sample, label
        self._picture: tuple[BikePose, str] | None = None  # what the scene shows (live)
        if geometry is None:
            geometry = BikeGeometry.from_sharp(
                sharp_params if sharp_params is not None else load_sharp_params()
            )
        self._geometry = geometry
        self._rate_hz = rate_hz
        self._clock_ns = clock_ns
        self._sleep_s = sleep_s
        self._server: viser.ViserServer | None = None
        self._thread: PeriodicThread | None = None
        self._lock = threading.Lock()  # guards the counters below
        self._published = 0
        self._skipped = 0
        self._last_seq: int | None = None
        self._errors = 0
        self._last_new_ns: int | None = None  # when the last new sample was drawn
        self._stale_shown = False

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self, host: str, port: int) -> int:
        """Start viser on ``host`` and the publisher; return the port viser actually took.

        viser silently moves to the next free port when ``port`` is taken, so callers must use
        the returned value (``server.get_port()``), not the one they asked for.
        """
        if self._server is not None:
            raise RuntimeError("BikeViewer already started")
        server = viser.ViserServer(host=host, port=port, label="Countersteer", verbose=False)
        try:
            server.gui.configure_theme(show_share_button=False, control_width="small")
            server.gui.main_panel.minimize()  # the dashboard's iframe is small: scene first
            self._build_scene(server)
        except BaseException:
            server.stop()
            raise
        self._server = server
        self._last_new_ns = self._clock_ns()
        self._stale_shown = False
        self._thread = PeriodicThread(
            "viser-publisher",
            self._rate_hz,
            self._publish_tick,
            TimingWindow(self._rate_hz, window=600),
            clock_ns=self._clock_ns,
            sleep_s=self._sleep_s,
        )
        self._thread.start()
        return server.get_port()

    def stop(self) -> None:
        """Stop the publisher, then viser. Safe to call twice."""
        if self._thread is not None:
            self._thread.stop(timeout_s=2.0)
            self._thread = None
        if self._server is not None:
            self._server.stop()
            self._server = None

    @property
    def port(self) -> int | None:
        return None if self._server is None else self._server.get_port()

    def url(self, host: str) -> str | None:
        """The address a browser on ``host`` uses (``host`` as the browser sees the machine)."""
        return None if self.port is None else f"http://{host}:{self.port}"

    def stats(self) -> ViewerStats:
        with self._lock:
            return ViewerStats(
                frames_published=self._published,
                frames_skipped=self._skipped,
                last_seq=self._last_seq,
                publisher_alive=self._thread is not None and self._thread.alive,
            )

    # -- scene -------------------------------------------------------------------------------

    def _build_scene(self, server: viser.ViserServer) -> None:
        g = self._geometry
        scene = server.scene
        scene.set_up_direction("+z")
        scene.add_grid("/ground", width=20.0, height=20.0, cell_size=0.5, section_size=2.0)
        # From behind and to the right of the rider: roll, steer and the bar all visible.
        server.initial_camera.position = (-2.6, -1.3, 1.5)
        server.initial_camera.look_at = (0.35, 0.0, 0.55)

        self._bike = scene.add_frame("/bike", show_axes=False)
        self._rear = scene.add_frame("/bike/rear", show_axes=False)
        rear_x = -g.b_m
        head = g.steer_origin_m + 0.3 * np.array(
            [-math.sin(g.caster_rad), 0.0, math.cos(g.caster_rad)]
        )
        # Rear frame: a beam from the rear axle to the steering head, plus an engine block at
        # the mass centre (A, height h) and the rider's torso above it.
        rear_axle = np.array([rear_x, 0.0, g.rear_wheel_radius_m])
        beam = head - rear_axle
        scene.add_box(
            "/bike/rear/beam",
            color=_FRAME,
            dimensions=(float(np.linalg.norm(beam)), 0.08, 0.08),
            position=(rear_axle + head) / 2.0,
            wxyz=viser.transforms.SO3.from_y_radians(-math.atan2(beam[2], beam[0])).wxyz,
        )
        scene.add_box(
            "/bike/rear/engine", color=_FRAME, dimensions=(0.6, 0.3, 0.3), position=(0.0, 0, g.h_m)
        )
        scene.add_box(
            "/bike/rear/rider",
            color=_RIDER,
            dimensions=(0.3, 0.4, 0.6),
            position=(-0.15, 0.0, g.h_m + 0.5),
            wxyz=viser.transforms.SO3.from_y_radians(0.35).wxyz,  # leaning towards the bar
        )
        scene.add_cylinder(
            "/bike/rear/wheel",
            radius=g.rear_wheel_radius_m,
            height=0.12,
            color=_TYRE,
            position=rear_axle,
            wxyz=viser.transforms.SO3.from_x_radians(math.pi / 2).wxyz,  # axle along y
        )
        self._label = scene.add_label(
            "/bike/rear/readout", "waiting for telemetry", position=(0.0, 0.0, g.h_m + 1.1)
        )

        scene.add_frame(  # fixed: the steering axis, tilted back by the caster
            "/bike/rear/steer", show_axes=False, position=g.steer_origin_m, wxyz=g.steer_wxyz
        )
        self._front = scene.add_frame("/bike/rear/steer/front", show_axes=False)
        fork_len = g.bar_height_on_axis_m
        scene.add_box(
            "/bike/rear/steer/front/fork",
            color=_FORK,
            dimensions=(0.05, 0.2, fork_len),
            position=(g.fork_offset_m / 2.0, 0.0, fork_len / 2.0),
        )
        scene.add_cylinder(
            "/bike/rear/steer/front/wheel",
            radius=g.front_wheel_radius_m,
            height=0.1,
            color=_TYRE,
            position=(g.fork_offset_m, 0.0, 0.0),
            wxyz=viser.transforms.SO3.from_x_radians(math.pi / 2).wxyz,
        )

        bar_z = g.bar_height_on_axis_m
        axle_y = viser.transforms.SO3.from_x_radians(math.pi / 2).wxyz
        self._bar = scene.add_frame("/bike/rear/steer/bar", show_axes=False)
        scene.add_cylinder(
            "/bike/rear/steer/bar/tube",
            radius=0.02,
            height=2 * BAR_HALF_WIDTH_M,
            color=_BAR,
            position=(0.0, 0.0, bar_z),
            wxyz=axle_y,
        )
        # Asymmetric on purpose: a forward pointer and a coloured right grip, so a bar wound
        # past ±90° (179.7°) does not look like one at 0°.
        scene.add_box(
            "/bike/rear/steer/bar/pointer",
            color=_BAR,
            dimensions=(BAR_POINTER_M, 0.03, 0.03),
            position=(BAR_POINTER_M / 2.0, 0.0, bar_z),
        )
        scene.add_box(
            "/bike/rear/steer/bar/right_grip",
            color=_GRIP_RIGHT,
            dimensions=(0.05, 0.12, 0.05),
            position=(0.0, -(BAR_HALF_WIDTH_M - 0.06), bar_z),
        )
        self._ghost = scene.add_frame("/bike/rear/steer/ghost", show_axes=False)
        scene.add_cylinder(
            "/bike/rear/steer/ghost/tube",
            radius=0.024,
            height=2 * BAR_HALF_WIDTH_M,
            color=_GHOST,
            opacity=0.35,
            position=(0.0, 0.0, bar_z),
            wxyz=axle_y,
        )
        pose = bike_pose(
            g, yaw_rad=0, roll_rad=0, steer_ref_rad=0, steer_angle_rad=0, rider_torque_nm=0
        )
        self._arrow = scene.add_arrows(
            "/bike/rear/steer/bar/torque",
            points=pose.torque_arrow_m,
            colors=_TORQUE,
            shaft_radius=0.012,
            head_radius=0.03,
            head_length=0.06,
            visible=False,
        )

    def _apply(self, pose: BikePose, text: str) -> None:
        assert self._server is not None
        with self._server.atomic():
            self._bike.wxyz = pose.bike_wxyz
            self._rear.wxyz = pose.rear_wxyz
            self._front.wxyz = pose.front_wxyz
            self._bar.wxyz = pose.bar_wxyz
            self._ghost.wxyz = pose.ghost_wxyz
            self._arrow.visible = pose.torque_arrow_visible
            if pose.torque_arrow_visible:
                self._arrow.points = pose.torque_arrow_m
            self._label.text = text

    # -- publisher ---------------------------------------------------------------------------

    def _publish_tick(self, _deadline_ns: int, _lateness_ns: int) -> None:
        self.publish_once()

    def drawn(self) -> tuple[TelemetrySample, str] | None:
        """The sample and the label of the last frame published (any thread)."""
        return self._drawn

    def publish_once(self) -> bool:
        """One wake-up of the publisher: draw the newest sample if it is new and looks
        different from what the scene shows (a new seq of a bike at rest is not sent again:
        ``last_seq`` moves, ``frames_skipped`` counts it); True if drawn.
        While a recording is replayed (``replay`` gives a frame) its frame is drawn instead,
        once per new frame; when the replay closes, the live sample is drawn again at once.

        The publisher thread calls this at absolute deadlines (``PeriodicThread``); a stall
        skips deadlines instead of bursting. Only one thread may call it at a time.
        """
        frame = self._replay() if self._replay is not None else None
        if frame is not None:
            return self._publish_replay(frame)
        if self._replay_drawn is not None:  # the replay closed: back to live, drawn anew
            self._replay_drawn = None
            with self._lock:
                self._last_seq = None
        try:
            sample = self._latest()
        except Exception:  # a broken source must not kill the view: count, log once, go on
            sample = None
            self._errors += 1
            if self._errors == 1:
                log.exception("telemetry source failed; the 3D view keeps the last frame")
        now_ns = self._clock_ns()
        if sample is None or sample.seq == self._last_seq:
            with self._lock:
                self._skipped += 1
            last_new = self._last_new_ns if self._last_new_ns is not None else now_ns
            if not self._stale_shown and (now_ns - last_new) / 1e9 > STALE_AFTER_S:
                self._label.text = "STALE: no new telemetry"
                self._stale_shown = True
            return False
        text = readout_text(sample)
        pose = self._pose_of(sample)
        if self._same_picture(pose, text):
            # a new sample that looks the same (a bike at rest): sending it would only make
            # every browser render a frame (software WebGL: CPU the dashboard's e-stop needs)
            self._drawn = (sample, text)
            self._last_new_ns = now_ns
            self._stale_shown = False
            with self._lock:
                self._skipped += 1
                self._last_seq = sample.seq
            return False
        self._apply(pose, text)
        self._picture = (pose, text)
        self._drawn = (sample, text)
        self._last_new_ns = now_ns
        self._stale_shown = False
        with self._lock:
            self._published += 1
            self._last_seq = sample.seq
        return True

    def _same_picture(self, pose: BikePose, text: str) -> bool:
        """The scene already shows this (angles within 1e-4 rad, the same label)."""
        if self._picture is None or self._stale_shown:
            return False
        old, old_text = self._picture
        shapes = ["bike_wxyz", "rear_wxyz", "front_wxyz", "bar_wxyz", "ghost_wxyz"]
        if pose.torque_arrow_visible:  # a hidden arrow's length is not seen
            shapes.append("torque_arrow_m")
        return (
            text == old_text
            and pose.torque_arrow_visible == old.torque_arrow_visible
            and all(
                np.allclose(getattr(pose, name), getattr(old, name), rtol=0.0, atol=1e-4)
                for name in shapes
            )
        )

    def _publish_replay(self, frame: ReplayFrame) -> bool:
        if frame is self._replay_drawn:
            with self._lock:
                self._skipped += 1
            return False
        text = f"{frame.label}\n{readout_text(frame.sample)}"
        self._apply(self._pose_of(frame.sample), text)
        self._replay_drawn = frame
        self._picture = None  # the live view redraws in full after the replay
        self._drawn = (frame.sample, text)
        self._last_new_ns = self._clock_ns()  # not stale: the recording is what is shown
        self._stale_shown = False
        with self._lock:
            self._published += 1
            self._last_seq = frame.sample.seq
        return True

    def _pose_of(self, s: TelemetrySample) -> BikePose:
        return bike_pose(
            self._geometry,
            yaw_rad=s.yaw_rad,
            roll_rad=s.roll_rad,
            steer_ref_rad=s.steer_ref_rad,
            steer_angle_rad=s.steer_angle_rad,
            rider_torque_nm=s.rider_torque_nm,
        )


def signed(x: float, digits: int) -> str:
    """``x`` with its sign to ``digits`` decimals; what rounds to zero is "+0.0…", never "-0.0…"
    (a value jittering around zero would otherwise flip the label, and every browser would
    render a new frame at the publisher's rate for nothing)."""
    value = round(x, digits) + 0.0  # −0.0 + 0.0 is +0.0
    return f"{value:+.{digits}f}"


def readout_text(s: TelemetrySample) -> str:
    """The label over the bike: mode, speed, θ_h vs δ, estimated rider torque."""

    def deg(x: float | None) -> str:
        return "—" if x is None or not math.isfinite(x) else f"{signed(math.degrees(x), 1)}°"

    torque = s.rider_torque_nm
    torque_txt = "—" if torque is None or not math.isfinite(torque) else f"{signed(torque, 2)} N m"
    return (
        f"{s.mode}  {s.speed_m_s:.1f} m/s\n"
        f"θ_h {deg(s.steer_angle_rad)}  δ {deg(s.steer_ref_rad)}\n"
        f"φ {deg(s.roll_rad)}  τ̂ {torque_txt}"
    )
