"""The vehicle interface: what the haptic loop, the balancing rider, the viewer, the report and
the API need from a virtual bike, and the registry of the vehicles (``bike.vehicle``).

A vehicle is a linear model at constant forward speed, driven by the rider's steer torque ``τ``
[N m] (positive turns the handlebar towards positive ``δ``):

* ``continuous_model(params, speed) -> (A, B)`` on its own state ``x`` (the first
  ``n_dynamic`` entries feed back; the rest, such as the yaw angle, only integrate);
* ``discretize(params, speed, dt)`` -> a :class:`DiscreteVehicle`, exact ZOH (never Euler):
  ``x⁺ = Ad x + Bd τ``, outputs ``y = C x`` in the order of :data:`OUTPUTS`;
* the stability figures: eigenvalues of the dynamics at a speed.

Registered: ``sharp1971`` (core.sharp: Sharp's motorcycle, the paper's) and ``whipple``
(core.whipple: the Meijaard et al. 2007 benchmark bicycle). Pure numerics: no I/O (the backend
loads the parameters).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np

from core import sharp, whipple
from core.registry import Registry

__all__ = [
    "OUTPUTS",
    "VEHICLES",
    "DiscreteVehicle",
    "VehicleKind",
    "VehicleOutputs",
    "discretize",
    "initial_state",
    "outputs",
    "step",
]

# The rows of every vehicle's output matrix C.
OUTPUTS = (
    "steer_angle_rad",  # δ: the reference of the handlebar position loop (eq. 10)
    "steer_rate_rad_s",  # δ̇
    "roll_rad",  # φ
    "yaw_rad",  # ψ
    "yaw_rate_rad_s",  # ψ̇
    "lateral_velocity_m_s",  # of the vehicle's reference point, in the yawing frame
)


class DiscreteVehicle(Protocol):
    """A vehicle at one speed and sample time (read-only members)."""

    @property
    def vehicle(self) -> str: ...  # its registry name
    @property
    def params(self) -> Any: ...
    @property
    def speed_m_s(self) -> float: ...
    @property
    def dt(self) -> float: ...
    @property
    def Ad(self) -> np.ndarray: ...
    @property
    def Bd(self) -> np.ndarray: ...  # (n, 1): the steer-torque column
    @property
    def C(self) -> np.ndarray: ...  # (len(OUTPUTS), n)
    @property
    def n_dynamic(self) -> int: ...


class VehicleOutputs(NamedTuple):
    steer_angle_rad: float
    steer_rate_rad_s: float
    roll_rad: float
    yaw_rad: float
    yaw_rate_rad_s: float
    lateral_velocity_m_s: float


@dataclass(frozen=True)
class VehicleKind:
    """One vehicle: its model functions, its default parameters and its speed range."""

    continuous_model: Callable[[Any, float], tuple[np.ndarray, np.ndarray]]
    discretize: Callable[[Any, float, float], DiscreteVehicle]
    n_dynamic: int
    min_speed_m_s: float
    max_speed_m_s: float
    default_params: Callable[[], Any] | None  # None: the backend loads them from config/
    # rows of C over the dynamic states for the balancing rider's weights: roll, roll rate, yaw rate
    balance_rows: Callable[[Any, float], np.ndarray]

    def eigenvalues(self, params: Any, speed_m_s: float) -> np.ndarray:
        """Eigenvalues [1/s] of the dynamics (the integrating states left out)."""
        A, _ = self.continuous_model(params, speed_m_s)
        n = self.n_dynamic
        return np.linalg.eigvals(A[:n, :n])


def _sharp_balance_rows(p: sharp.SharpParams, speed_m_s: float) -> np.ndarray:
    rows = np.zeros((3, sharp.N_DYNAMIC))
    rows[0, sharp.PHI] = rows[1, sharp.PHI_RATE] = rows[2, sharp.YAW_RATE] = 1.0
    return rows


def _whipple_balance_rows(p: whipple.WhippleParams, speed_m_s: float) -> np.ndarray:
    A, _ = whipple.continuous_model(p, speed_m_s)
    rows = np.zeros((3, whipple.N_DYNAMIC))
    rows[0, whipple.PHI] = rows[1, whipple.PHI_RATE] = 1.0
    rows[2] = A[whipple.PSI, : whipple.N_DYNAMIC]  # ψ̇ from δ and δ̇
    return rows


VEHICLES: Registry[VehicleKind] = Registry("vehicle")
VEHICLES.register(
    "sharp1971",
    VehicleKind(
        continuous_model=sharp.continuous_model,
        discretize=sharp.discretize,
        n_dynamic=sharp.N_DYNAMIC,
        min_speed_m_s=sharp.MIN_SPEED_M_S,
        max_speed_m_s=sharp.MAX_SPEED_M_S,
        default_params=None,  # config/sharp1971.toml (backend.sharp_config)
        balance_rows=_sharp_balance_rows,
    ),
    label="Sharp 1971 motorcycle",
    description="the paper's virtual motorcycle: Sharp's four-freedom model with tyre relaxation",
)
VEHICLES.register(
    "whipple",
    VehicleKind(
        continuous_model=whipple.continuous_model,
        discretize=whipple.discretize,
        n_dynamic=whipple.N_DYNAMIC,
        min_speed_m_s=whipple.MIN_SPEED_M_S,
        max_speed_m_s=whipple.MAX_SPEED_M_S,
        default_params=whipple.WhippleParams,
        balance_rows=_whipple_balance_rows,
    ),
    label="Whipple–Carvallo bicycle",
    description="the Meijaard et al. (2007) benchmark bicycle: knife-edge wheels, no tyre slip",
)


def discretize(vehicle: str, params: Any, speed_m_s: float, dt: float) -> DiscreteVehicle:
    """The registered ``vehicle`` at ``speed_m_s`` and ``dt``, exact ZOH (cached per vehicle)."""
    return VEHICLES.get(vehicle).discretize(params, speed_m_s, dt)


def step(model: DiscreteVehicle, x: np.ndarray, tau_nm: float) -> np.ndarray:
    """One sample with the rider torque ``τ`` [N m] held over it; returns the new state."""
    return model.Ad @ x + model.Bd[:, 0] * tau_nm


def initial_state(model: DiscreteVehicle) -> np.ndarray:
    """Upright straight running: every state zero."""
    return np.zeros(model.Ad.shape[0])


def outputs(model: DiscreteVehicle, x: np.ndarray) -> VehicleOutputs:
    """``y = C x`` as named floats (:data:`OUTPUTS`)."""
    return VehicleOutputs(*(float(v) for v in model.C @ x))
