"""Handlebar + double pulley-belt + DC motor: the restitution system of paper section 4.1.

Symbols follow the paper. ``tau_h`` is the rider's torque on the handlebar (eq. 11; eq. 12
calls the same input ``τ_d``, a slip of notation), ``u`` the motor voltage, ``i`` the motor
current, ``θ_h`` the handlebar angle, ``τ_sp = β_s sign(θ̇_h)`` the dry-friction torque.

Sign convention: positive rider torque, positive voltage and positive current all turn the
handlebar towards positive ``θ_h``, the same direction as a positive steer angle ``δ`` of the
Sharp model (core.sharp).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from core.discretize import zoh


def _back_emf_damping(*, R: float, k_t: float, k_e: float, N_1: float) -> float:
    return N_1**2 * k_t * k_e / R  # eq. (7), seen at the handlebar


@dataclass(frozen=True)
class MotorConstants:
    """The motor and belt constants ``R, L, k_t, k_e, N_1`` (SI): the one record of them.

    A RIG.toml holds them (``backend.rigfile.RigConstants.motor``), the plant carries them
    (``HandlebarParams.motor``), the identification assumes them known; the derived figures of
    eq. (7) are written here only.
    """

    R: float  # armature resistance [Ω]
    L: float  # armature inductance [H]
    k_t: float  # torque constant, motor side [N m/A]
    k_e: float  # back-EMF constant, motor side [V s/rad]
    N_1: float  # pulley-belt ratio θ_m = N_1 θ_h (eq. 6)

    def __post_init__(self) -> None:
        for name in ("R", "L", "k_t", "k_e", "N_1"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(
                    f"MotorConstants.{name} must be positive and finite, got {value!r}"
                )

    @property
    def torque_per_volt(self) -> float:
        """Static torque per volt, inductance neglected: ``N_1 k_t / R`` [N m/V] (eq. 7)."""
        return self.N_1 * self.k_t / self.R

    @property
    def back_emf_damping(self) -> float:
        """``N_1² k_t k_e / R`` [N m s/rad], the part of ``β'_eq`` due to the motor (eq. 7)."""
        return _back_emf_damping(R=self.R, k_t=self.k_t, k_e=self.k_e, N_1=self.N_1)

    @property
    def electrical_time_constant_s(self) -> float:
        """``L / R`` [s]: about 1 ms, shorter than the 10 ms sample, hence exact ZOH."""
        return self.L / self.R

    @classmethod
    def of(cls, plant: HandlebarParams) -> MotorConstants:
        """The motor constants of a plant."""
        return plant.motor

    def plant(self, p: Sequence[float] | np.ndarray) -> HandlebarParams:
        """The plant with ``p = [J_eq, β'_eq, β_s]`` (raises if ``β'_eq`` < back-EMF damping)."""
        return HandlebarParams.from_identified(
            J_eq=float(p[0]),
            beta_eq_prime=float(p[1]),
            beta_s=float(p[2]),
            R=self.R,
            L=self.L,
            k_t=self.k_t,
            k_e=self.k_e,
            N_1=self.N_1,
        )


@dataclass(frozen=True)
class HandlebarParams:
    """Physical constants of the handlebar-belt-motor system, all handlebar side unless noted.

    Attributes
    ----------
    J_eq : float
        Equivalent inertia ``J_h + N_1² J_m`` [kg m²] (eq. 6).
    beta_eq : float
        Mechanical viscous damping ``β_v,h + N_1² β_m`` [N m s/rad] (eq. 6), *without* the
        back-EMF damping; see ``beta_eq_prime``.
    beta_s : float
        Dry (Coulomb) friction torque [N m] (eq. 5).
    R : float
        Motor armature resistance [Ω].
    L : float
        Motor armature inductance [H].
    k_t : float
        Motor torque constant, motor side [N m/A].
    k_e : float
        Motor back-EMF constant, motor side [V s/rad].
    N_1 : float
        Pulley-belt ratio, ``θ_m = N_1 θ_h`` (eq. 6).
    """

    J_eq: float
    beta_eq: float
    beta_s: float
    R: float
    L: float
    k_t: float
    k_e: float
    N_1: float

    def __post_init__(self) -> None:
        for name in ("J_eq", "R", "L", "k_t", "k_e", "N_1"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(
                    f"HandlebarParams.{name} must be positive and finite, got {value!r}"
                )
        for name in ("beta_eq", "beta_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(
                    f"HandlebarParams.{name} must be non-negative and finite, got {value!r}"
                )

    @cached_property
    def motor(self) -> MotorConstants:
        """The motor and belt constants of this plant (the derived figures live there)."""
        return MotorConstants(R=self.R, L=self.L, k_t=self.k_t, k_e=self.k_e, N_1=self.N_1)

    @property
    def back_emf_damping(self) -> float:
        """Electrical damping ``N_1² k_t k_e / R`` [N m s/rad] seen at the handlebar (eq. 7)."""
        return self.motor.back_emf_damping

    @property
    def beta_eq_prime(self) -> float:
        """``β'_eq = β_eq + N_1² k_t k_e / R`` [N m s/rad]: what eq. (7)-(9) identify."""
        return self.beta_eq + self.back_emf_damping

    @property
    def torque_per_volt(self) -> float:
        """Static torque per volt, inductance neglected: ``N_1 k_t / R`` (eq. 7)."""
        return self.motor.torque_per_volt

    @property
    def electrical_time_constant_s(self) -> float:
        """``L / R`` [s]: about 1 ms, shorter than the 10 ms sample, hence exact ZOH."""
        return self.motor.electrical_time_constant_s

    @classmethod
    def from_identified(
        cls,
        *,
        J_eq: float,
        beta_eq_prime: float,
        beta_s: float,
        R: float,
        L: float,
        k_t: float,
        k_e: float,
        N_1: float,
    ) -> HandlebarParams:
        """Build from identified ``[J_eq, β'_eq, β_s]`` (eq. 8) and the motor constants.

        Raises ``ValueError`` when ``β'_eq`` is smaller than the back-EMF damping alone, which
        would leave a negative mechanical damping: the motor constants and the identified value
        disagree.
        """
        back_emf = _back_emf_damping(R=R, k_t=k_t, k_e=k_e, N_1=N_1)
        beta_eq = beta_eq_prime - back_emf
        if beta_eq < 0.0:
            raise ValueError(
                f"identified viscous damping β'_eq = {beta_eq_prime:.4g} N m s/rad is below the "
                f"back-EMF damping N_1² k_t k_e / R = {back_emf:.4g}: check R, k_t, k_e, N_1"
            )
        return cls(J_eq=J_eq, beta_eq=beta_eq, beta_s=beta_s, R=R, L=L, k_t=k_t, k_e=k_e, N_1=N_1)

    @cached_property
    def nominal_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A_n, B_n)`` of eq. (12)-(13); see :func:`nominal_model`."""
        return nominal_model(self)


def nominal_model(p: HandlebarParams) -> tuple[np.ndarray, np.ndarray]:
    """Continuous nominal model ``G_n`` of eq. (12)-(13).

    State ``X_n = [θ̇_h, i, θ_h]`` (rad/s, A, rad), inputs ``U = [τ_h, u, τ_sp]``
    (N m, V, N m), exactly the paper's ordering.
    """
    A_n = np.array(
        [
            [-p.beta_eq / p.J_eq, p.N_1 * p.k_t / p.J_eq, 0.0],  # eq. 11, mechanical
            [-p.N_1 * p.k_e / p.L, -p.R / p.L, 0.0],  # eq. 11, electrical
            [1.0, 0.0, 0.0],
        ]
    )
    B_n = np.array(
        [
            [1.0 / p.J_eq, 0.0, -1.0 / p.J_eq],
            [0.0, 1.0 / p.L, 0.0],
            [0.0, 0.0, 0.0],
        ]
    )
    return A_n, B_n


# Indices into X_n and U, so callers never hard-code positions.
X_OMEGA, X_CURRENT, X_THETA = 0, 1, 2
U_RIDER, U_VOLTAGE, U_FRICTION = 0, 1, 2


@dataclass(frozen=True)
class DiscreteHandlebar:
    """Exact ZOH discretization of eq. (12) at sample time ``dt``: ``x⁺ = Ad x + Bd U``."""

    params: HandlebarParams
    dt: float
    Ad: np.ndarray
    Bd: np.ndarray


def discretize(p: HandlebarParams, dt: float) -> DiscreteHandlebar:
    """Exact zero-order-hold discretization of eq. (12) (``L/R`` < ``dt``: Euler would diverge)."""
    A_n, B_n = p.nominal_matrices
    Ad, Bd = zoh(A_n, B_n, dt)
    return DiscreteHandlebar(params=p, dt=dt, Ad=Ad, Bd=Bd)


def step(
    model: DiscreteHandlebar, x: np.ndarray, tau_h: float, u: float, tau_sp: float
) -> np.ndarray:
    """One sample of the linear model with all three inputs held over the sample (eq. 12)."""
    return model.Ad @ x + model.Bd @ np.array([tau_h, u, tau_sp])


def voltage_to_angle_tf(p: HandlebarParams) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop ``θ_h(s)/U(s)`` of eq. (15) without the controller, as (num, den) in s.

    ``θ_h/U = N_1 k_t / (s [(J_eq s + β_eq)(L s + R) + N_1² k_t k_e])``; eq. (15) prints the
    same polynomial divided by ``N_1 k_t`` (its ``J_eq R + β_eq L`` middle term is ours too).
    """
    gain = p.N_1 * p.k_t
    den = np.polymul(np.polymul([p.J_eq, p.beta_eq], [p.L, p.R]), [1.0]) + np.array(
        [0.0, 0.0, p.N_1**2 * p.k_t * p.k_e]
    )
    den = np.polymul(den, [1.0, 0.0])
    return np.array([gain]), den
