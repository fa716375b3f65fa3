"""The haptic loop of paper Fig. 7, one sample: rider torque → bike model → PID → voltage.

The torque estimate comes in (core.observer / core.direct run in every mode, so they are not
part of this block); the vehicle (:mod:`core.vehicle`: Sharp's model, eq. 1, 10, or the
Whipple bicycle) turns it into the reference steer angle δ and rate δ̇; the PID (eq. 14–16)
drives the handlebar towards δ. On arming, the reference starts at the measured handlebar angle
and blends linearly into δ, so arming never jerks the bar.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core import pid as pid_mod
from core import vehicle as vh


@dataclass(frozen=True)
class HapticParams:
    soft_limit_rad: float  # the reference is clamped to ±this
    blend_s: float  # on arm, the reference blends from θ_h to δ over this time
    roll_limit_rad: float  # |φ| beyond this: the virtual bike has fallen


@dataclass(frozen=True)
class HapticState:
    bike_x: np.ndarray  # the vehicle's state (Sharp: [v, δ, φ, Y_r, Y_f, ψ̇, δ̇, φ̇, ψ])
    pid: pid_mod.PidState
    blend_offset_rad: float  # θ_h − δ at arm time
    time_since_arm_s: float


@dataclass(frozen=True)
class HapticOutputs:
    delta_rad: float  # δ of the model
    delta_dot_rad_s: float  # δ̇
    steer_ref_rad: float  # what the PID follows: blended, clamped δ
    roll_rad: float
    yaw_rad: float
    yaw_rate_rad_s: float
    lateral_velocity_m_s: float
    fallen: bool


def haptic_initial(theta_rad: float, bike: vh.DiscreteVehicle) -> HapticState:
    """Bike upright and straight (the equilibrium), reference starting at the measured angle."""
    x0 = vh.initial_state(bike)
    return HapticState(
        bike_x=x0,
        pid=pid_mod.pid_initial_state(theta_rad),
        blend_offset_rad=theta_rad,
        time_since_arm_s=0.0,
    )


def haptic_step(
    p: HapticParams,
    gains: pid_mod.PidGains,
    bike: vh.DiscreteVehicle,
    s: HapticState,
    tau_hat_nm: float,
    theta_rad: float,
    dt: float,
) -> tuple[HapticState, float, HapticOutputs]:
    """One sample of Fig. 7 given the rider-torque estimate and the measured angle.

    Returns the new state, the motor voltage and the outputs for telemetry.
    """
    x = vh.step(bike, s.bike_x, tau_hat_nm)  # eq. (1), exact ZOH at the loop rate
    y = vh.outputs(bike, x)
    delta, delta_dot = y.steer_angle_rad, y.steer_rate_rad_s  # eq. (10)
    t = s.time_since_arm_s + dt
    w = 0.0 if p.blend_s <= 0.0 else max(0.0, 1.0 - t / p.blend_s)
    ref = delta + w * s.blend_offset_rad
    ref = min(max(ref, -p.soft_limit_rad), p.soft_limit_rad)
    pid_state, voltage = pid_mod.pid_step(gains, s.pid, ref, theta_rad, dt)  # eq. (14)
    roll = y.roll_rad
    out = HapticOutputs(
        delta_rad=float(delta),
        delta_dot_rad_s=float(delta_dot),
        steer_ref_rad=float(ref),
        roll_rad=roll,
        yaw_rad=y.yaw_rad,
        yaw_rate_rad_s=y.yaw_rate_rad_s,
        lateral_velocity_m_s=y.lateral_velocity_m_s,
        fallen=abs(roll) > p.roll_limit_rad,
    )
    return HapticState(x, pid_state, s.blend_offset_rad, t), voltage, out


def retune(
    s: HapticState,
    old: pid_mod.PidGains,
    new: pid_mod.PidGains,
    theta_rad: float,
    dt: float,
    *,
    bike: vh.DiscreteVehicle,
) -> HapticState:
    """Bumpless PID gain change (the integrator is shifted so the output is continuous)."""
    delta = vh.outputs(bike, s.bike_x).steer_angle_rad
    pid_state = pid_mod.pid_retune(old, new, s.pid, float(delta), theta_rad, dt=dt)
    return HapticState(s.bike_x, pid_state, s.blend_offset_rad, s.time_since_arm_s)
