"""Where each part of the displayed motorcycle sits, from Sharp's geometry and one sample.

Pure numpy, no viser: the publisher turns a :class:`BikePose` into handle assignments, and the
tests check the kinematics against rotation matrices.

Axes. The scene is z-up (viser's default): x forward, y left, z up, origin on the ground under
the rear-frame mass centre (Sharp's point A). The telemetry angles follow Sharp's axes (x
forward, y right, z down): positive roll φ leans right, positive yaw ψ turns right, positive
steer δ (and θ_h, and rider torque) turns the handlebar to the right. A rotation about the
forward axis keeps its sign between the two frames; a rotation about a downward axis is a
negative rotation about the matching upward one (:data:`DOWN_TO_UP`).

Kinematic tree (children move with their parents)::

    /bike             yaw ψ about the vertical through A
      /rear           roll φ about the ground line (x axis)
        frame, rider, rear wheel
        /steer        fixed: on the steering axis, tilted back by the caster ε
          /front      steer δ about the steering axis: fork, front wheel
          /bar        θ_h measured: handlebar + rider-torque arrow
          /ghost      δ reference: translucent handlebar
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from viser import transforms as tf

from core.sharp import SharpParams
from core.whipple import WhippleParams

DOWN_TO_UP = -1.0  # sign of an angle about Sharp's downward z (or steer) axis, seen about up

BAR_HALF_WIDTH_M = 0.35  # handlebar grip to grip 0.7 m: a sports bike's bar
BAR_HEIGHT_M = 0.95  # handlebar above the ground, upright bike
# The rider-torque arrow grows as the square root of the torque: readable at 1 N m (0.2 m,
# two thirds of the bar's half width) and still on screen at the paper's 10 N m (0.63 m).
TORQUE_ARROW_M_AT_1NM = 0.2
TORQUE_ARROW_MIN_NM = 0.05  # below this the arrow is hidden (a zero-length arrow renders badly)
# The bar is drawn asymmetric (a forward pointer at its centre, the right grip coloured), so a
# bar wound past ±90° (e.g. 179.7°) never looks like one at 0°.
BAR_POINTER_M = 0.14


def torque_arrow_length_m(torque_nm: float) -> float:
    """Signed arrow length [m]: ``TORQUE_ARROW_M_AT_1NM · sign(τ) · sqrt(|τ| / 1 N m)``."""
    return math.copysign(TORQUE_ARROW_M_AT_1NM * math.sqrt(abs(torque_nm)), torque_nm)


@dataclass(frozen=True)
class BikeGeometry:
    """The motorcycle's geometry as drawn (SI): only what the picture needs, from Sharp's table.

    ``a_m``: perpendicular distance from A to the steering axis; ``b_m``: rear contact point
    behind A; ``trail_m``: normal trail (perpendicular to the steering axis); ``caster_rad``:
    steering axis tilted back from vertical; ``h_m``: rear-frame mass-centre height.
    """

    a_m: float
    b_m: float
    trail_m: float
    caster_rad: float
    front_wheel_radius_m: float
    rear_wheel_radius_m: float
    h_m: float

    def __post_init__(self) -> None:
        for name in ("a_m", "b_m", "trail_m", "front_wheel_radius_m", "rear_wheel_radius_m", "h_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"BikeGeometry.{name} must be positive and finite, got {value!r}")
        if not 0.0 <= self.caster_rad < math.pi / 3:
            raise ValueError(f"BikeGeometry.caster_rad must lie in [0, 60°), got {self.caster_rad}")

    @classmethod
    def from_sharp(cls, params: SharpParams) -> BikeGeometry:
        """From the virtual motorcycle's parameters (``config/sharp1971.toml``)."""
        return cls(
            a_m=float(params.a),
            b_m=float(params.b),
            trail_m=float(params.t_n),
            caster_rad=float(params.epsilon),
            front_wheel_radius_m=float(params.R_f),
            rear_wheel_radius_m=float(params.R_r),
            h_m=float(params.h),
        )

    @classmethod
    def from_whipple(cls, p: WhippleParams) -> BikeGeometry:
        """From the benchmark bicycle (Meijaard et al. 2007, Table 1): A under the rear body's
        mass centre, the steering axis meeting the ground ``w + c`` ahead of the rear contact."""
        return cls(
            a_m=float((p.w + p.c - p.x_B) * math.cos(p.lam)),
            b_m=float(p.x_B),
            trail_m=float(p.c * math.cos(p.lam)),
            caster_rad=float(p.lam),
            front_wheel_radius_m=float(p.r_F),
            rear_wheel_radius_m=float(p.r_R),
            h_m=float(-p.z_B),
        )

    @classmethod
    def of_vehicle(cls, vehicle: str, params: Any) -> BikeGeometry:
        """The geometry of a registered vehicle (core.vehicle.VEHICLES) from its parameters."""
        if vehicle == "whipple":
            return cls.from_whipple(params)
        return cls.from_sharp(params)

    @property
    def steer_axis_ground_x_m(self) -> float:
        """Where the steering axis meets the ground, ahead of A (A lies ``a`` from the axis)."""
        return self.a_m / math.cos(self.caster_rad)

    @property
    def front_contact_x_m(self) -> float:
        """Front contact point: the ground trail ``t / cos ε`` behind the axis' ground point."""
        return (self.a_m - self.trail_m) / math.cos(self.caster_rad)

    @property
    def wheelbase_m(self) -> float:
        return self.b_m + self.front_contact_x_m

    @property
    def fork_offset_m(self) -> float:
        """Front wheel centre ahead of the steering axis, perpendicular to it: R_f sin ε − t."""
        return self.front_wheel_radius_m * math.sin(self.caster_rad) - self.trail_m

    @property
    def steer_origin_m(self) -> np.ndarray:
        """The /steer frame origin: the axis point nearest the front wheel centre (rear frame)."""
        eps = self.caster_rad
        wheel_centre = np.array([self.front_contact_x_m, 0.0, self.front_wheel_radius_m])
        normal = np.array([math.cos(eps), 0.0, math.sin(eps)])  # ⟂ axis, pointing forward
        return wheel_centre - self.fork_offset_m * normal

    @property
    def steer_wxyz(self) -> np.ndarray:
        """/steer orientation: its z along the steering axis (up and back), x forward of it."""
        return tf.SO3.from_y_radians(-self.caster_rad).wxyz

    @property
    def bar_height_on_axis_m(self) -> float:
        """Distance along the steering axis from the /steer origin up to the handlebar."""
        return (BAR_HEIGHT_M - float(self.steer_origin_m[2])) / math.cos(self.caster_rad)

    @property
    def bar_pointer_tip_in_bar_m(self) -> np.ndarray:
        """Tip of the pointer on the bar's centre, forward (+x) of the bar at θ_h = 0."""
        return np.array([BAR_POINTER_M, 0.0, self.bar_height_on_axis_m])

    @property
    def right_grip_in_bar_m(self) -> np.ndarray:
        """Right grip end in the /bar frame (y is left, so the right grip is at −y)."""
        return np.array([0.0, -BAR_HALF_WIDTH_M, self.bar_height_on_axis_m])


@dataclass(frozen=True)
class BikePose:
    """Orientations (wxyz quaternions, parent ← child) of the moving nodes, and the arrow."""

    bike_wxyz: np.ndarray
    rear_wxyz: np.ndarray
    front_wxyz: np.ndarray
    bar_wxyz: np.ndarray
    ghost_wxyz: np.ndarray
    torque_arrow_m: np.ndarray  # (1, 2, 3): start and end in the /bar frame
    torque_arrow_visible: bool


def _finite(value: float | None) -> float:
    """Telemetry sends null for non-finite numbers: draw those as zero rather than fail."""
    if value is None or not math.isfinite(value):
        return 0.0
    return float(value)


def bike_pose(
    geometry: BikeGeometry,
    *,
    yaw_rad: float | None,
    roll_rad: float | None,
    steer_ref_rad: float | None,
    steer_angle_rad: float | None,
    rider_torque_nm: float | None,
) -> BikePose:
    """The pose of every moving node for one telemetry sample (Sharp's signs, see module doc).

    The front frame steers with the model's δ (``steer_ref_rad``); the solid handlebar shows the
    measured θ_h, the ghost the reference δ. The rider-torque arrow starts at the right grip and
    points the way the rider pushes it: positive torque steers right, which pulls the right grip
    back (−x of the bar frame), :func:`torque_arrow_length_m` long.
    """
    delta = _finite(steer_ref_rad)
    torque = _finite(rider_torque_nm)
    grip = geometry.right_grip_in_bar_m
    tip = grip + np.array([-torque_arrow_length_m(torque), 0.0, 0.0])
    return BikePose(
        bike_wxyz=tf.SO3.from_z_radians(DOWN_TO_UP * _finite(yaw_rad)).wxyz,
        rear_wxyz=tf.SO3.from_x_radians(_finite(roll_rad)).wxyz,
        front_wxyz=tf.SO3.from_z_radians(DOWN_TO_UP * delta).wxyz,
        bar_wxyz=tf.SO3.from_z_radians(DOWN_TO_UP * _finite(steer_angle_rad)).wxyz,
        ghost_wxyz=tf.SO3.from_z_radians(DOWN_TO_UP * delta).wxyz,
        torque_arrow_m=np.stack([grip, tip])[None, :, :],
        torque_arrow_visible=abs(torque) >= TORQUE_ARROW_MIN_NM,
    )
