"""The virtual rider: a torque profile on the handlebar, as data plus one pure function.

The rider's torque ``τ_h`` (eq. 5, 11) is what the estimators must recover; in simulation it is
an input of :mod:`core.rig_sim`. Positive torque turns the handlebar towards positive ``θ_h``.

Kinds
-----
``hands_off``
    ``τ_h = 0``.
``step``
    ``τ_h = torque_nm`` from ``start_s`` on (the paper's 10 N m test, section 5, Fig. 8).
``sine``
    ``τ_h = torque_nm sin(2π f (t - start_s))`` from ``start_s`` on.
``ramp``
    ``τ_h`` rises at ``ramp_rate_nm_per_s`` from ``start_s`` and stays at ``torque_nm``
    (the ceiling, either sign).
``blocked``
    The experiment of section 5: the handlebar, driven by a 40 % / 5 V PWM, is *blocked by the
    rider*. The hands are a stiff spring-damper around ``hold_angle_rad``:
    ``τ_h = -k (θ_h - θ_hold) - c θ̇_h`` from ``start_s`` on (hands off before).

Before ``start_s`` every kind gives 0.

Balancing
---------
``balance=True`` adds a rider who keeps the virtual bike up: a steer-torque state feedback
``τ_b = -K x`` on the Sharp model's eight dynamic states (eq. 1; roll, roll rate, yaw rate,
steer, tyre forces...), ``K`` the continuous LQR gain at the bike's speed
(:func:`design_balancing_rider`). The profile's torque is added on top, so the paper's 10 N m
step becomes a steady turn instead of a fall. The balancing part is computed once per sample
from the bike state of the previous control tick (a rider watching the bike, 10 ms late) and
clamped to a human's strength; the simulated rig adds it to the profile
(:func:`core.rig_sim.rig_step`'s ``offset_nm``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np
from scipy.linalg import solve_continuous_are

from core.registry import Registry
from core.vehicle import VEHICLES

__all__ = [
    "RIDERS",
    "RIDER_KINDS",
    "BalanceWeights",
    "BalancingRider",
    "BikeView",
    "RiderProfile",
    "balance_torque",
    "balancing_closed_loop",
    "design_balancing_rider",
    "rider_torque",
]


@dataclass(frozen=True)
class RiderProfile:
    """One virtual rider (see the module docstring for each ``kind``).

    Attributes
    ----------
    kind : str
        ``"hands_off" | "step" | "sine" | "ramp" | "blocked"``.
    torque_nm : float
        Step level, sine amplitude, ramp ceiling [N m].
    start_s : float
        Time at which the profile starts acting [s] (simulation time).
    frequency_hz : float
        Sine frequency [Hz].
    ramp_rate_nm_per_s : float
        Ramp slope magnitude [N m/s]; the ramp heads towards the sign of ``torque_nm``.
    stiffness_nm_per_rad : float
        ``k`` of the blocking grip [N m/rad].
    damping_nm_s_per_rad : float
        ``c`` of the blocking grip [N m s/rad].
    hold_angle_rad : float
        ``θ_hold``, where the hands hold the bar [rad].
    balance : bool
        Add the balancing rider (module docstring) on top of the profile.
    """

    kind: str
    torque_nm: float = 0.0
    start_s: float = 0.0
    frequency_hz: float = 0.5
    ramp_rate_nm_per_s: float = 5.0
    stiffness_nm_per_rad: float = 300.0
    damping_nm_s_per_rad: float = 3.0
    hold_angle_rad: float = 0.0
    balance: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.balance, bool):
            raise ValueError(f"RiderProfile.balance must be a bool, got {self.balance!r}")
        if self.kind not in RIDERS:
            raise ValueError(f"unknown rider kind {self.kind!r}; expected one of {RIDER_KINDS}")
        for name in (
            "torque_nm",
            "start_s",
            "frequency_hz",
            "ramp_rate_nm_per_s",
            "stiffness_nm_per_rad",
            "damping_nm_s_per_rad",
            "hold_angle_rad",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"RiderProfile.{name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"RiderProfile.{name} must be finite, got {value!r}")
        for name in (
            "frequency_hz",
            "ramp_rate_nm_per_s",
            "stiffness_nm_per_rad",
            "damping_nm_s_per_rad",
        ):
            if getattr(self, name) < 0.0:
                raise ValueError(
                    f"RiderProfile.{name} must be non-negative, got {getattr(self, name)!r}"
                )


def rider_torque(profile: RiderProfile, t_s: float, theta_rad: float, omega_rad_s: float) -> float:
    """The rider's torque ``τ_h`` [N m] at time ``t_s`` [s], bar angle and speed (rad, rad/s).

    Pure and cheap (plain floats): :mod:`core.rig_sim` calls it once per internal step.
    """
    if t_s < profile.start_s:
        return 0.0
    return RIDERS.get(profile.kind)(profile, t_s - profile.start_s, theta_rad, omega_rad_s)


def _hands_off(p: RiderProfile, t_s: float, theta_rad: float, omega_rad_s: float) -> float:
    return 0.0


def _step(p: RiderProfile, t_s: float, theta_rad: float, omega_rad_s: float) -> float:
    return float(p.torque_nm)


def _sine(p: RiderProfile, t_s: float, theta_rad: float, omega_rad_s: float) -> float:
    return p.torque_nm * math.sin(2.0 * math.pi * p.frequency_hz * t_s)


def _ramp(p: RiderProfile, t_s: float, theta_rad: float, omega_rad_s: float) -> float:
    magnitude = min(p.ramp_rate_nm_per_s * t_s, abs(p.torque_nm))
    return math.copysign(magnitude, p.torque_nm)


def _blocked(p: RiderProfile, t_s: float, theta_rad: float, omega_rad_s: float) -> float:
    # a spring-damper grip (section 5)
    return -p.stiffness_nm_per_rad * (theta_rad - p.hold_angle_rad) - p.damping_nm_s_per_rad * (
        omega_rad_s
    )


# Each kind once: its torque law of (profile, time since start_s, θ_h, θ̇_h). The settings, the
# API's enum and the dashboard's choices read the names from here.
TorqueLaw = Callable[[RiderProfile, float, float, float], float]
RIDERS: Registry[TorqueLaw] = Registry("rider profile")
RIDERS.register("hands_off", _hands_off, label="hands off", description="τ_h = 0")
RIDERS.register("step", _step, label="step", description="τ_h = torque from start_s on (Fig. 8)")
RIDERS.register("sine", _sine, label="sine", description="τ_h = torque · sin(2π f (t − start_s))")
RIDERS.register(
    "ramp", _ramp, label="ramp", description="rises at the ramp rate to the torque, then holds"
)
RIDERS.register(
    "blocked",
    _blocked,
    label="blocked",
    description="the rider holds the bar: a stiff spring-damper at the hold angle (section 5)",
)
RIDER_KINDS: tuple[str, ...] = RIDERS.names()


# --- The balancing rider ------------------------------------------------------------------


@dataclass(frozen=True)
class BalanceWeights:
    """LQR weights of the balancing rider: each state's tolerated size, Bryson's rule.

    ``Q = diag(1/roll², 1/roll_rate², 1/yaw_rate²)`` on ``φ, φ̇, ψ̇``, ``R = 1/torque²``.
    Values are assumed (the paper has no rider model): see ``config/handlebar.toml``.
    """

    roll_rad: float = 0.02
    roll_rate_rad_s: float = 0.5
    yaw_rate_rad_s: float = 0.2
    torque_nm: float = 10.0
    max_torque_nm: float = 40.0  # a human's strength on the bar: the feedback saturates here

    def __post_init__(self) -> None:
        for name in ("roll_rad", "roll_rate_rad_s", "yaw_rate_rad_s", "torque_nm", "max_torque_nm"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"BalanceWeights.{name} must be a number, got {value!r}")
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"BalanceWeights.{name} must be positive, got {value!r}")


class BikeView(NamedTuple):
    """What the balancing rider sees of the virtual bike: the machine, its speed, its state."""

    params: Any  # the vehicle's parameters (core.sharp.SharpParams for "sharp1971")
    speed_m_s: float
    state: np.ndarray  # the vehicle's state (Sharp: [v, δ, φ, Y_r, Y_f, r, δ̇, φ̇, ψ])
    vehicle: str = "sharp1971"  # its name in core.vehicle.VEHICLES


@dataclass(frozen=True, eq=False)
class BalancingRider:
    """``τ_b = -K x[:n]`` (read-only ``gain`` over the vehicle's ``n`` dynamic states; 8 for
    Sharp's), saturated at ``±max_torque_nm``."""

    speed_m_s: float
    gain: np.ndarray
    max_torque_nm: float
    vehicle: str = "sharp1971"


@lru_cache(maxsize=128)
def design_balancing_rider(
    params: Any,
    speed_m_s: float,
    weights: BalanceWeights = BalanceWeights(),
    vehicle: str = "sharp1971",
) -> BalancingRider:
    """LQR state feedback on the vehicle's continuous model (Sharp: eq. 1) at ``speed_m_s``,
    cached.

    ``ẋ = A x + B τ`` with ``τ = -K x`` minimises ``∫ xᵀQx + Rτ² dt``, ``Q = Hᵀ W H`` with
    ``H`` the roll, roll-rate and yaw-rate rows over the dynamic states; one Riccati solve
    (~1 ms), so a speed change costs one design the first time only.
    """
    kind = VEHICLES.get(vehicle)
    A, B = kind.continuous_model(params, float(speed_m_s))
    n = kind.n_dynamic
    A, B = A[:n, :n], B[:n]
    H = kind.balance_rows(params, float(speed_m_s))
    w = np.array(
        [
            1.0 / weights.roll_rad**2,
            1.0 / weights.roll_rate_rad_s**2,
            1.0 / weights.yaw_rate_rad_s**2,
        ]
    )
    Q = H.T @ np.diag(w) @ H
    R = np.array([[1.0 / weights.torque_nm**2]])
    P = solve_continuous_are(A, B, Q, R)
    gain = np.linalg.solve(R, B.T @ P)[0]
    gain.flags.writeable = False
    return BalancingRider(
        speed_m_s=float(speed_m_s),
        gain=gain,
        max_torque_nm=weights.max_torque_nm,
        vehicle=vehicle,
    )


def balance_torque(rider: BalancingRider, bike_x: np.ndarray) -> float:
    """The balancing rider's torque [N m] for the vehicle state ``bike_x`` (Sharp: 9 or 8)."""
    tau = -float(rider.gain @ np.asarray(bike_x, dtype=float)[: rider.gain.size])
    if not math.isfinite(tau):
        return 0.0
    return min(max(tau, -rider.max_torque_nm), rider.max_torque_nm)


def balancing_closed_loop(
    params: Any, rider: BalancingRider, torque_lag_s: float = 0.0
) -> np.ndarray:
    """Eigenvalues [1/s] of the bike with the rider's feedback (no saturation).

    ``torque_lag_s > 0`` puts a first-order lag between the rider and the bike: the rider
    torque reaches the Sharp model through the torque observer (settling ~0.2 s, paper 4.3).
    """
    kind = VEHICLES.get(rider.vehicle)
    A, B = kind.continuous_model(params, rider.speed_m_s)
    n = kind.n_dynamic
    A, b = A[:n, :n], B[:n, 0]
    if torque_lag_s <= 0.0:
        return np.linalg.eigvals(A - np.outer(b, rider.gain))
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    M[:n, n] = b
    M[n, :n] = -rider.gain / torque_lag_s
    M[n, n] = -1.0 / torque_lag_s
    return np.linalg.eigvals(M)
