"""The haptic loop of paper Fig. 7, one sample: rider torque → bike → controller → voltage.

The torque estimate comes in (core.observer / core.direct run in every mode, so they are not
part of this block); the vehicle (:mod:`core.vehicle`: Sharp's model, eq. 1, 10, or the
Whipple bicycle) turns it into the reference steer angle δ and rate δ̇; the active position
controller (core.controllers: the paper's PID, eq. 14–16, or the transparency controller of
issue 12) drives the handlebar towards δ. The bike model also gives the one-step prediction
``δ_{k+1|k}`` (torque held) that the transparency controller inverts the handlebar model for.
On arming, the reference starts at the measured handlebar angle and blends linearly into δ, so
arming never jerks the bar; a controller switch while riding restarts that blend.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from core import controllers as ctl
from core import pid as pid_mod
from core import transparency as tr
from core import vehicle as vh


@dataclass(frozen=True)
class HapticParams:
    soft_limit_rad: float  # the reference is clamped to ±this
    blend_s: float  # on arm, the reference blends from θ_h to δ over this time
    roll_limit_rad: float  # |φ| beyond this: the virtual bike has fallen


@dataclass(frozen=True)
class HapticState:
    bike_x: np.ndarray  # the vehicle's state (Sharp: [v, δ, φ, Y_r, Y_f, ψ̇, δ̇, φ̇, ψ])
    controller: ctl.ControllerState
    blend_offset_rad: float  # θ_h − δ at arm time (or at a controller switch)
    time_since_arm_s: float  # since the blend started


@dataclass(frozen=True)
class HapticOutputs:
    delta_rad: float  # δ of the model
    delta_dot_rad_s: float  # δ̇
    steer_ref_rad: float  # what the controller follows: blended, clamped δ
    steer_ref_next_rad: float  # its one-step prediction δ_{k+1|k}, blended, clamped
    disturbance_nm: float  # the transparency controller's d̂ = τ_h − τ_sp
    roll_rad: float
    yaw_rad: float
    yaw_rate_rad_s: float
    lateral_velocity_m_s: float
    fallen: bool


def haptic_initial(
    theta_rad: float, current_a: float, bank: ctl.ControllerBank, bike: vh.DiscreteVehicle
) -> HapticState:
    """Bike upright and straight (the equilibrium), reference starting at the measured angle."""
    x0 = vh.initial_state(bike)
    return HapticState(
        bike_x=x0,
        controller=ctl.controller_initial(bank, theta_rad, current_a),
        blend_offset_rad=theta_rad,
        time_since_arm_s=0.0,
    )


def reset_bike(s: HapticState, theta_rad: float, bike: vh.DiscreteVehicle) -> HapticState:
    """The bike upright and straight again, the reference blending from the bar's angle; the
    controller keeps its state (its disturbance estimate still holds the rider's torque)."""
    return HapticState(
        bike_x=vh.initial_state(bike),
        controller=s.controller,
        blend_offset_rad=theta_rad,
        time_since_arm_s=0.0,
    )


def restart_blend(s: HapticState, theta_rad: float, bike: vh.DiscreteVehicle) -> HapticState:
    """The reference blends again from the bar's angle into δ, as on arming (a controller
    switch while riding): the new controller starts with no tracking error instead of
    pulling the bar onto δ within a sample, whatever error the old one left."""
    delta = float(vh.outputs(bike, s.bike_x).steer_angle_rad)
    return replace(s, blend_offset_rad=theta_rad - delta, time_since_arm_s=0.0)


def _reference(p: HapticParams, delta: float, offset: float, t: float) -> float:
    w = 0.0 if p.blend_s <= 0.0 else max(0.0, 1.0 - t / p.blend_s)
    return min(max(delta + w * offset, -p.soft_limit_rad), p.soft_limit_rad)


def haptic_step(
    p: HapticParams,
    bank: ctl.ControllerBank,
    bike: vh.DiscreteVehicle,
    s: HapticState,
    tau_hat_nm: float,
    theta_rad: float,
    current_a: float,
    voltage_prev_v: float,
    dt: float,
) -> tuple[HapticState, float, HapticOutputs]:
    """One sample of Fig. 7 given the rider-torque estimate and the measurements.

    ``voltage_prev_v`` is the voltage really applied over the elapsed sample (after the
    runtime's clamp and slew). Returns the new state, the motor voltage and the outputs.
    """
    x = vh.step(bike, s.bike_x, tau_hat_nm)  # eq. (1), exact ZOH at the loop rate
    y = vh.outputs(bike, x)
    delta, delta_dot = y.steer_angle_rad, y.steer_rate_rad_s  # eq. (10)
    x_next = vh.step(bike, x, tau_hat_nm)  # one-step prediction, torque held
    delta_next = vh.outputs(bike, x_next).steer_angle_rad
    t = s.time_since_arm_s + dt
    ref = _reference(p, float(delta), s.blend_offset_rad, t)
    ref_next = _reference(p, float(delta_next), s.blend_offset_rad, t + dt)
    c_state, c_out = ctl.controller_step(
        bank, s.controller, ref, ref_next, theta_rad, current_a, voltage_prev_v, dt
    )
    roll = y.roll_rad
    out = HapticOutputs(
        delta_rad=float(delta),
        delta_dot_rad_s=float(delta_dot),
        steer_ref_rad=float(ref),
        steer_ref_next_rad=float(ref_next),
        disturbance_nm=c_out.disturbance_nm,
        roll_rad=roll,
        yaw_rad=y.yaw_rad,
        yaw_rate_rad_s=y.yaw_rate_rad_s,
        lateral_velocity_m_s=y.lateral_velocity_m_s,
        fallen=abs(roll) > p.roll_limit_rad,
    )
    return HapticState(x, c_state, s.blend_offset_rad, t), c_out.voltage_v, out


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
    pid_state = pid_mod.pid_retune(old, new, s.controller.pid, float(delta), theta_rad, dt=dt)
    return replace(s, controller=replace(s.controller, pid=pid_state))


def redesign_transparency(
    s: HapticState, bank: ctl.ControllerBank, theta_rad: float, current_a: float
) -> HapticState:
    """A new transparency design: its observer restarts at the measurement, carrying d̂ over
    (so the compensation does not drop for the observer's settling time)."""
    old = s.controller.transparency.z_hat
    fresh = tr.transparency_initial_state(bank.transparency, theta_rad, current_a)
    z = np.array(fresh.z_hat)
    z[tr.Z_DIST] = old[tr.Z_DIST]
    return replace(s, controller=replace(s.controller, transparency=replace(fresh, z_hat=z)))
