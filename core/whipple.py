"""The Whipple–Carvallo bicycle: the linearized benchmark of Meijaard, Papadopoulos, Ruina and
Schwab (Proc. R. Soc. A 463, 2007), a second vehicle behind :mod:`core.vehicle`.

Four rigid bodies (rear wheel R, rear frame B with the rider, front frame H, front wheel F),
knife-edge wheels rolling without slip, constant forward speed ``v``. Linearized about upright
straight running (eq. 5.3 of the paper):

    M q̈ + v C1 q̇ + (g K0 + v² K2) q = [T_φ, T_δ],   q = [φ, δ]

with ``M, C1, K0, K2`` from the physical parameters by the formulas of its Appendix A. The
rider's steer torque ``T_δ`` is the input ``τ``; ``T_φ = 0``. The yaw angle of the rear frame
follows from the no-slip constraint (linearized): ``ψ̇ = (v δ + c δ̇) cos λ / w``.

State ``x = [φ, δ, φ̇, δ̇, ψ]``; the first four are the dynamics, ``ψ`` integrates only.
Axes and signs (the benchmark's, SAE like Sharp's): ``x`` forward, ``y`` right, ``z`` down;
``φ`` leaning right, ``δ`` front wheel turned right, ``ψ`` heading turned right; ``τ`` positive
turns the handlebar towards positive ``δ``. The rear contact cannot slip sideways, so its
lateral velocity in the yawing frame is zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import lru_cache

import numpy as np

from core.discretize import zoh

PHI, DELTA, PHI_RATE, DELTA_RATE, PSI = 0, 1, 2, 3, 4
N_STATES = 5
N_DYNAMIC = 4
STATE_NAMES = ("phi", "delta", "phi_dot", "delta_dot", "psi")

# At walking pace the model still holds (no tyre 1/v terms), but the steer torque a rider needs
# grows without bound as v → 0; below 0.1 m/s nobody rides.
MIN_SPEED_M_S = 0.1
MAX_SPEED_M_S = 30.0


@dataclass(frozen=True)
class WhippleParams:
    """Meijaard et al. (2007), Table 1; the defaults are the benchmark bicycle (SI units).

    Positions in the SAE axes with the origin at the rear contact (``z`` down, so mass centres
    above the ground have negative ``z``); inertias about each body's mass centre.
    """

    w: float = 1.02  # wheelbase [m]
    c: float = 0.08  # trail [m]
    lam: float = math.pi / 10.0  # steer axis tilt from vertical λ [rad]
    g: float = 9.81  # gravity [m/s²]
    r_R: float = 0.3  # rear wheel radius [m]
    m_R: float = 2.0
    I_Rxx: float = 0.0603  # = I_Rzz
    I_Ryy: float = 0.12
    x_B: float = 0.3  # rear body (frame and rider) mass centre [m]
    z_B: float = -0.9
    m_B: float = 85.0
    I_Bxx: float = 9.2
    I_Bxz: float = 2.4
    I_Byy: float = 11.0
    I_Bzz: float = 2.8
    x_H: float = 0.9  # front frame (fork and handlebar) mass centre [m]
    z_H: float = -0.7
    m_H: float = 4.0
    I_Hxx: float = 0.05892
    I_Hxz: float = -0.00756
    I_Hyy: float = 0.06
    I_Hzz: float = 0.00708
    r_F: float = 0.35  # front wheel radius [m]
    m_F: float = 3.0
    I_Fxx: float = 0.1405  # = I_Fzz
    I_Fyy: float = 0.28

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"WhippleParams.{f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"WhippleParams.{f.name} must be finite, got {value!r}")
        for name in ("w", "g", "r_R", "r_F", "m_R", "m_B", "m_H", "m_F", "I_Ryy", "I_Fyy"):
            value = getattr(self, name)
            if value <= 0.0:
                raise ValueError(f"WhippleParams.{name} must be positive, got {value}")


@dataclass(frozen=True, eq=False)
class BenchmarkMatrices:
    """``M, C1, K0, K2`` of eq. (5.3), each 2x2 over ``q = [φ, δ]``."""

    M: np.ndarray
    C1: np.ndarray
    K0: np.ndarray
    K2: np.ndarray


def benchmark_matrices(p: WhippleParams) -> BenchmarkMatrices:
    """The coefficient matrices from the physical parameters (Meijaard et al. 2007, App. A)."""
    sl, cl = math.sin(p.lam), math.cos(p.lam)
    # whole bicycle T (rear wheel + rear body + front frame + front wheel), about the rear contact
    m_T = p.m_R + p.m_B + p.m_H + p.m_F
    x_T = (p.x_B * p.m_B + p.x_H * p.m_H + p.w * p.m_F) / m_T
    z_T = (-p.r_R * p.m_R + p.z_B * p.m_B + p.z_H * p.m_H - p.r_F * p.m_F) / m_T
    I_Txx = (
        p.I_Rxx + p.I_Bxx + p.I_Hxx + p.I_Fxx
        + p.m_R * p.r_R**2 + p.m_B * p.z_B**2 + p.m_H * p.z_H**2 + p.m_F * p.r_F**2
    )  # fmt: skip
    I_Txz = p.I_Bxz + p.I_Hxz - p.m_B * p.x_B * p.z_B - p.m_H * p.x_H * p.z_H + p.m_F * p.w * p.r_F
    I_Rzz, I_Fzz = p.I_Rxx, p.I_Fxx  # wheels: symmetric discs
    I_Tzz = I_Rzz + p.I_Bzz + p.I_Hzz + I_Fzz + p.m_B * p.x_B**2 + p.m_H * p.x_H**2 + p.m_F * p.w**2
    # front assembly A (front frame + front wheel), about its own mass centre
    m_A = p.m_H + p.m_F
    x_A = (p.x_H * p.m_H + p.w * p.m_F) / m_A
    z_A = (p.z_H * p.m_H - p.r_F * p.m_F) / m_A
    I_Axx = p.I_Hxx + p.I_Fxx + p.m_H * (p.z_H - z_A) ** 2 + p.m_F * (p.r_F + z_A) ** 2
    I_Axz = p.I_Hxz - p.m_H * (p.x_H - x_A) * (p.z_H - z_A) + p.m_F * (p.w - x_A) * (p.r_F + z_A)
    I_Azz = p.I_Hzz + I_Fzz + p.m_H * (p.x_H - x_A) ** 2 + p.m_F * (p.w - x_A) ** 2
    u_A = (x_A - p.w - p.c) * cl - z_A * sl  # ⟂ distance of A's mass centre from the steer axis
    I_All = m_A * u_A**2 + I_Axx * sl**2 + 2.0 * I_Axz * sl * cl + I_Azz * cl**2
    I_Alx = -m_A * u_A * z_A + I_Axx * sl + I_Axz * cl
    I_Alz = m_A * u_A * x_A + I_Axz * sl + I_Azz * cl
    mu = p.c / p.w * cl
    S_R, S_F = p.I_Ryy / p.r_R, p.I_Fyy / p.r_F  # gyrostatic coefficients
    S_T = S_R + S_F
    S_A = m_A * u_A + mu * m_T * x_T
    M_pd = I_Alx + mu * I_Txz
    M = np.array([[I_Txx, M_pd], [M_pd, I_All + 2 * mu * I_Alz + mu**2 * I_Tzz]])
    K0 = np.array([[m_T * z_T, -S_A], [-S_A, -S_A * sl]])
    K2 = np.array([[0.0, (S_T - m_T * z_T) * cl / p.w], [0.0, (S_A + S_F * sl) * cl / p.w]])
    C1 = np.array(
        [
            [0.0, mu * S_T + S_F * cl + I_Txz * cl / p.w - mu * m_T * z_T],
            [-(mu * S_T + S_F * cl), I_Alz * cl / p.w + mu * (S_A + I_Tzz * cl / p.w)],
        ]
    )
    return BenchmarkMatrices(M=M, C1=C1, K0=K0, K2=K2)


def _check_speed(speed_m_s: float) -> float:
    speed = float(speed_m_s)
    if not (math.isfinite(speed) and MIN_SPEED_M_S <= speed <= MAX_SPEED_M_S):
        raise ValueError(
            f"forward speed must be within [{MIN_SPEED_M_S}, {MAX_SPEED_M_S}] m/s, "
            f"got {speed_m_s!r}"
        )
    return speed


def continuous_model(p: WhippleParams, speed_m_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``ẋ = A x + B τ`` on ``x = [φ, δ, φ̇, δ̇, ψ]`` at forward speed ``v`` (eq. 5.3 + yaw)."""
    v = _check_speed(speed_m_s)
    m = benchmark_matrices(p)
    A = np.zeros((N_STATES, N_STATES))
    A[0:2, 2:4] = np.eye(2)
    A[2:4, 0:2] = -np.linalg.solve(m.M, p.g * m.K0 + v**2 * m.K2)
    A[2:4, 2:4] = -np.linalg.solve(m.M, v * m.C1)
    cl = math.cos(p.lam)
    A[PSI, DELTA] = v * cl / p.w  # linearized no-slip kinematics of the rear frame's heading
    A[PSI, DELTA_RATE] = p.c * cl / p.w
    B = np.zeros((N_STATES, 1))
    B[2:4, 0] = np.linalg.solve(m.M, np.array([0.0, 1.0]))  # T_δ = τ, T_φ = 0
    return A, B


def eigenvalues(p: WhippleParams, speed_m_s: float) -> np.ndarray:
    """The four eigenvalues of the dynamics [1/s] (the yaw angle adds only a zero)."""
    A, _ = continuous_model(p, speed_m_s)
    return np.linalg.eigvals(A[:N_DYNAMIC, :N_DYNAMIC])


# rows: steer angle, steer rate, roll, yaw, yaw rate, lateral velocity (the rear contact's: 0)
def _output_matrix(p: WhippleParams, speed_m_s: float) -> np.ndarray:
    A, _ = continuous_model(p, speed_m_s)
    C = np.zeros((6, N_STATES))
    C[0, DELTA] = 1.0
    C[1, DELTA_RATE] = 1.0
    C[2, PHI] = 1.0
    C[3, PSI] = 1.0
    C[4] = A[PSI]  # ψ̇ is a combination of δ and δ̇
    return C


@dataclass(frozen=True, eq=False)
class DiscreteWhipple:
    """Exact ZOH of :func:`continuous_model`: ``x⁺ = Ad x + Bd τ``; outputs ``y = C x``."""

    params: WhippleParams
    speed_m_s: float
    dt: float
    Ad: np.ndarray
    Bd: np.ndarray
    C: np.ndarray
    vehicle: str = "whipple"
    n_dynamic: int = N_DYNAMIC


@lru_cache(maxsize=256)
def _discretize_cached(p: WhippleParams, speed_m_s: float, dt: float) -> DiscreteWhipple:
    A, B = continuous_model(p, speed_m_s)
    Ad, Bd = zoh(A, B, dt)
    C = _output_matrix(p, speed_m_s)
    for a in (Ad, Bd, C):
        a.flags.writeable = False
    return DiscreteWhipple(params=p, speed_m_s=speed_m_s, dt=dt, Ad=Ad, Bd=Bd, C=C)


def discretize(p: WhippleParams, speed_m_s: float, dt: float) -> DiscreteWhipple:
    """Exact zero-order-hold model at speed ``v`` and sample time ``dt`` [s], cached."""
    speed = _check_speed(speed_m_s)
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
    return _discretize_cached(p, speed, dt)
