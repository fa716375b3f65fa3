"""Simulated rig runs laid out in the RUN.csv convention (``countersteer simulate``, the report's
studies and the identification bench use it)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from core.rider import RiderProfile
    from core.rig_sim import RigSimParams


def simulate_run_columns(
    rig_sim_params: RigSimParams,
    voltage_v: np.ndarray,
    rider: RiderProfile,
    dt: float,
    seed: int,
) -> dict[str, np.ndarray]:
    """Run ``core.rig_sim.simulate`` and lay its samples out in the RUN.csv convention.

    ``core.rig_sim`` reports each sample at the END of its interval; RUN.csv rows hold the
    measurement at ``time_s`` and the voltage applied after it. One 0 V sample is simulated
    first (the bar at rest), so row ``k`` = measurement at the end of simulated interval ``k``
    plus the applied voltage, rider and friction torque of interval ``k + 1``. The rider
    profile's times are shifted by ``dt`` by the caller (``countersteer simulate`` does).
    """
    from core.rig_sim import simulate

    voltage_v = np.asarray(voltage_v, dtype=float)
    n = voltage_v.size
    out = simulate(rig_sim_params, np.concatenate([[0.0], voltage_v]), rider, dt, seed)
    return {
        "time_s": np.arange(n) * dt,
        "voltage_v": voltage_v.copy(),  # what the controller commanded (and would log)
        "voltage_applied_v": out["voltage_v"][1:],  # the drive's, after saturation
        "angle_rad": out["angle_rad"][:n],
        "current_a": out["current_a"][:n],
        "rider_torque_true_nm": out["rider_torque_nm"][1:],
        "friction_torque_true_nm": out["friction_torque_nm"][1:],
        "true_angle_rad": out["true_angle_rad"][:n],
        "true_velocity_rad_s": out["true_omega_rad_s"][:n],
        "true_current_a": out["true_current_a"][:n],
        "stuck": out["stuck"][:n],
        "voltage_command_v": voltage_v.copy(),
    }
