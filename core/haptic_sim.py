"""Tick-by-tick simulation of the haptic loop on the nonlinear rig simulator (pure, no threads).

The independent method beside :mod:`core.haptic_analysis`: the same blocks the console runs
(torque estimator, bike, controller, then the clamp and slew of the runtime's safety stage) on
:func:`core.rig_sim.rig_step` (stick–slip friction, drive limits, encoder and current sensor),
one sample at a time, in the order of backend/control/runtime.py. Used by the tests (the two
methods must agree where the rig is linear) and by bench/bench_haptic.py.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from core import controllers as ctl
from core import haptic
from core import observer as ob
from core import vehicle as vh
from core.rider import RiderProfile
from core.rig_sim import RigSimParams, rig_initial_state, rig_step

__all__ = ["LoopBlocks", "LoopTrace", "simulate_loop"]


@dataclass(frozen=True, eq=False)
class LoopBlocks:
    """What the console runs in RUN, designed for the *nominal* plant."""

    estimator: ob.TorqueObserver  # the active rider-torque estimator, feeds the bike
    bank: ctl.ControllerBank
    bike: vh.DiscreteVehicle
    haptic: haptic.HapticParams
    voltage_limit_v: float  # safety stage: clamp
    slew_rate_v_per_s: float  # safety stage: slew


@dataclass(frozen=True, eq=False)
class LoopTrace:
    """One row per tick ``k`` (the telemetry's alignment: θ_h at ``t_k``, δ computed at ``k``)."""

    time_s: np.ndarray
    steer_angle_rad: np.ndarray  # encoder θ_h
    true_angle_rad: np.ndarray
    steer_ref_rad: np.ndarray  # δ (clamped; no blend)
    voltage_v: np.ndarray  # after the safety stage
    rider_torque_true_nm: np.ndarray  # mean over the period ending at the tick
    rider_torque_hat_nm: np.ndarray  # the estimator's τ̂
    disturbance_nm: np.ndarray  # the transparency controller's d̂
    roll_rad: np.ndarray
    stuck: np.ndarray


def simulate_loop(
    rig: RigSimParams,
    blocks: LoopBlocks,
    rider: RiderProfile,
    n_ticks: int,
    dt: float,
    *,
    delay_samples: int = 0,
    bike_from_true_torque: bool = False,
    rng: np.random.Generator | None = None,
) -> LoopTrace:
    """Run ``n_ticks`` ticks from rest (armed at ``t = 0``, no arm blend).

    ``delay_samples`` holds the measurement back that many ticks (an extra transport delay
    the blocks were not designed for). ``bike_from_true_torque`` drives the bike with the
    simulator's true rider torque instead of ``τ̂`` (the controller alone, estimator aside).
    """
    if delay_samples < 0:
        raise ValueError(f"delay_samples must be non-negative, got {delay_samples!r}")
    rng = rng if rng is not None else np.random.default_rng(0)
    state = rig_initial_state(0.0)
    est_state = ob.observer_initial_state(blocks.estimator, 0.0, 0.0)
    h_state = haptic.haptic_initial(0.0, 0.0, blocks.bank, blocks.bike)
    line: deque[tuple[float, float]] = deque([(0.0, 0.0)] * delay_samples)
    u_prev = 0.0
    cols = {
        k: np.empty(n_ticks)
        for k in (
            "time_s",
            "steer_angle_rad",
            "true_angle_rad",
            "steer_ref_rad",
            "voltage_v",
            "rider_torque_true_nm",
            "rider_torque_hat_nm",
            "disturbance_nm",
            "roll_rad",
        )
    }
    stuck = np.zeros(n_ticks, dtype=bool)
    step = blocks.slew_rate_v_per_s * dt
    lim = blocks.voltage_limit_v
    for k in range(n_ticks):
        state, sample = rig_step(rig, state, u_prev, rider, dt, rng)
        line.append((sample.angle_rad, sample.current_a))
        angle, current = line.popleft()
        est_state, est = ob.observer_step(blocks.estimator, est_state, u_prev, angle, current)
        tau = sample.rider_torque_nm if bike_from_true_torque else est.rider_torque_nm
        h_state, u, out = haptic.haptic_step(
            blocks.haptic, blocks.bank, blocks.bike, h_state, tau, angle, current, u_prev, dt
        )
        u = min(max(u, -lim), lim)
        u = min(max(u, u_prev - step), u_prev + step)
        cols["time_s"][k] = sample.time_s
        cols["steer_angle_rad"][k] = sample.angle_rad
        cols["true_angle_rad"][k] = sample.true_angle_rad
        cols["steer_ref_rad"][k] = out.steer_ref_rad
        cols["voltage_v"][k] = u
        cols["rider_torque_true_nm"][k] = sample.rider_torque_nm
        cols["rider_torque_hat_nm"][k] = est.rider_torque_nm
        cols["disturbance_nm"][k] = out.disturbance_nm
        cols["roll_rad"][k] = out.roll_rad
        stuck[k] = state.stuck
        u_prev = u
    return LoopTrace(stuck=stuck, **cols)
