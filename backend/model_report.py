"""The modes and torque→yaw zeros of the virtual motorcycle as one JSON-able dict (fixed keys):
``countersteer model --json`` prints it, ``GET /api/model`` returns it."""

from __future__ import annotations

import math
from typing import Any

from core.sharp import SharpParams
from core.sharp_analysis import named_modes, yaw_initial_accel_per_nm, yaw_zeros


def model_report(p: SharpParams, speed_m_s: float) -> dict[str, Any]:
    """The ``--json`` dict: named eigenvalues [1/s], yaw zeros [1/s], ``ψ̈(0⁺)/τ`` [rad/s²/N m]."""
    if not (math.isfinite(speed_m_s) and speed_m_s > 0.0):
        raise ValueError(f"speed must be a positive finite number of m/s, got {speed_m_s!r}")
    return {
        "speed_m_s": float(speed_m_s),
        "eigenvalues": [
            {"real": m.real, "imag": m.imag, "mode": m.name} for m in named_modes(p, speed_m_s)
        ],
        "yaw_zeros": [{"real": z.real, "imag": z.imag} for z in yaw_zeros(p, speed_m_s)],
        "yaw_initial_accel_per_nm": yaw_initial_accel_per_nm(p),
    }
