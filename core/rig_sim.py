"""Nonlinear simulator of the real rig: handlebar + belt + DC motor with stick–slip (eq. 3–6).

What it models
--------------
The electrical and mechanical dynamics of eq. (6) / (11), state ``[θ̇_h, i, θ_h]`` as in
eq. (12), with

* dry friction ``β_s`` with true stick–slip: at rest the bar stays stuck (``θ̇_h = 0`` exactly,
  static friction cancels the drive) while ``|N_1 k_t i + τ_h| ≤ β_s``; it breaks away when
  the net driving torque exceeds ``β_s``; moving, the friction is ``β_s sign(θ̇_h)``;
* the rider's torque ``τ_h`` from a :class:`core.rider.RiderProfile`;
* the drive: voltage saturation at ``±voltage_limit_v`` and a current limit (see below);
* the sensors: an incremental encoder and a noisy, quantized current sensor.

How it integrates
-----------------
The command voltage is held over the sample ``dt`` (ZOH, as a drive does). Inside, the sample
is cut into ``n = ceil(dt / internal_dt_s)`` internal steps; per internal step the rider torque
is evaluated once and held, and the linear part of eq. (12) is advanced by its *exact* ZOH
transition (precomputed, never ``expm`` per step). The dry friction is piecewise constant
between events, so between events the solution is exact. Two events end a piece:

* moving: ``θ̇_h`` reaches 0 (the friction would change sign);
* stuck: ``|N_1 k_t i + τ_h|`` exceeds ``β_s`` while the current rises (break-away).

An event inside an internal step is located by bisection on the exact trajectory, using
precomputed transitions over ``internal_dt / 2^j`` (``j = 0 … 20``): the event time is found to
``internal_dt / 2^20`` (0.24 ns at 0.25 ms) with only matrix–vector products. At a velocity
zero the velocity is set to exactly 0 and the stick/slip decision is taken again, so a reversal
either sticks or reverses cleanly, never chatters. (Assumed: at most one event of each kind per
piece, true for time constants ≥ 1 ms against a 0.25 ms step.)

With ``β_s = 0`` no events exist and the simulator is the exact discrete linear model.

Drive current limit
-------------------
An ideal cycle-by-cycle limiter: over every integration piece the applied voltage is the
command, saturated at ``±voltage_limit_v``, then folded back to the range that keeps the current
at the end of the piece within ``±current_limit_a`` (the end current is affine in the held
voltage, so the range is exact), then saturated again (the supply wins if the back-EMF is too
large for the limit to be held). The reported ``voltage_v`` is the mean applied voltage.

Sensors
-------
Encoder: ``angle = q · round(θ_h / q)``, ``q = 2π / counts_per_rev`` (round to the nearest
count: the zero-mean choice, error uniform in ``±q/2``). Current:
``i_meas = r · round((i + n) / r)``, ``n ~ N(0, σ²)`` from the ``rng`` passed in, ``r`` the
resolution (0 = no quantization); its standard deviation is ``sqrt(σ² + r²/12)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Protocol

import numpy as np

from core.discretize import zoh
from core.handlebar import HandlebarParams, nominal_model
from core.rider import RiderProfile, rider_torque

__all__ = [
    "BISECTION_LEVELS",
    "RigSample",
    "RigSimParams",
    "RigSimState",
    "SimulatorConstants",
    "rig_initial_state",
    "rig_sim_params_from_config",
    "rig_step",
    "simulate",
]

BISECTION_LEVELS = 20
"""Events are located to ``internal_dt / 2**BISECTION_LEVELS``."""


@dataclass(frozen=True)
class RigSimParams:
    """The simulated rig: plant, sensors, drive limits and the internal step.

    Attributes
    ----------
    plant : HandlebarParams
        ``J_eq, β_eq, β_s, R, L, k_t, k_e, N_1`` (eq. 6).
    encoder_counts_per_rev : int
        Encoder counts per handlebar revolution.
    current_noise_std_a : float
        Current sensor white noise, 1 sigma [A].
    current_resolution_a : float
        Current sensor quantum [A]; 0 means no quantization.
    voltage_limit_v : float
        Drive supply: applied voltage saturates at ``±`` this [V].
    current_limit_a : float
        Drive current limit [A].
    internal_dt_s : float
        Internal step [s]; ``L/R ≈ 1 ms``, so 0.25 ms keeps the held rider torque accurate.
    """

    plant: HandlebarParams
    encoder_counts_per_rev: int
    current_noise_std_a: float
    current_resolution_a: float
    voltage_limit_v: float
    current_limit_a: float
    internal_dt_s: float = 2.5e-4

    def __post_init__(self) -> None:
        if not isinstance(self.plant, HandlebarParams):
            raise ValueError(f"plant must be a HandlebarParams, got {type(self.plant).__name__}")
        counts = self.encoder_counts_per_rev
        if isinstance(counts, bool) or not isinstance(counts, int | np.integer) or counts < 1:
            raise ValueError(f"encoder_counts_per_rev must be a positive integer, got {counts!r}")
        for name in ("current_noise_std_a", "current_resolution_a"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be non-negative and finite, got {value!r}")
        for name in ("voltage_limit_v", "current_limit_a", "internal_dt_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        _kernel(self.plant, float(self.internal_dt_s))  # design at configuration time

    @property
    def encoder_quantum_rad(self) -> float:
        """One encoder count, ``2π / counts_per_rev`` [rad]."""
        return 2.0 * math.pi / self.encoder_counts_per_rev


@dataclass(frozen=True)
class RigSimState:
    """True state of the rig at ``time_s``; ``stuck``: at rest and held by static friction."""

    time_s: float
    theta_rad: float
    omega_rad_s: float
    current_a: float
    stuck: bool

    def __post_init__(self) -> None:
        if not (
            math.isfinite(self.time_s)
            and math.isfinite(self.theta_rad)
            and math.isfinite(self.omega_rad_s)
            and math.isfinite(self.current_a)
        ):
            raise ValueError(f"RigSimState must be finite, got {self!r}")


@dataclass(frozen=True)
class RigSample:
    """What one sample of length ``dt`` produced, at its END (``time_s``)."""

    time_s: float
    angle_rad: float  # encoder: quantized to counts_per_rev
    current_a: float  # sensor: + white noise, quantized
    voltage_v: float  # applied (after saturation / current limiting), mean over the sample
    true_angle_rad: float
    true_omega_rad_s: float
    true_current_a: float
    rider_torque_nm: float  # true rider torque, mean over the sample
    friction_torque_nm: float  # τ_sp of eq. (11) (acts as -τ_sp), mean over the sample
    stuck: bool


class SimulatorConstants(Protocol):
    """The sensor and drive constants :func:`rig_sim_params_from_config` reads.

    ``backend.rigfile.HandlebarConfig`` has them; core does not import backend. Read-only.
    """

    @property
    def encoder_counts_per_rev(self) -> int: ...
    @property
    def current_noise_std_a(self) -> float: ...
    @property
    def current_resolution_a(self) -> float: ...
    @property
    def voltage_limit_v(self) -> float: ...
    @property
    def current_limit_a(self) -> float: ...


def rig_sim_params_from_config(
    plant: HandlebarParams, cfg: SimulatorConstants, *, internal_dt_s: float = 2.5e-4
) -> RigSimParams:
    """:class:`RigSimParams` from a plant and any object with the simulator constants."""
    return RigSimParams(
        plant=plant,
        encoder_counts_per_rev=int(cfg.encoder_counts_per_rev),
        current_noise_std_a=float(cfg.current_noise_std_a),
        current_resolution_a=float(cfg.current_resolution_a),
        voltage_limit_v=float(cfg.voltage_limit_v),
        current_limit_a=float(cfg.current_limit_a),
        internal_dt_s=float(internal_dt_s),
    )


def rig_initial_state(theta_rad: float = 0.0) -> RigSimState:
    """At rest at ``theta_rad``, no current, time 0."""
    return RigSimState(time_s=0.0, theta_rad=theta_rad, omega_rad_s=0.0, current_a=0.0, stuck=True)


# --- Precomputed transitions -------------------------------------------------------------


@dataclass(frozen=True)
class _Kernel:
    """Exact transitions over ``h / 2^j``, ``j = 0 … BISECTION_LEVELS`` (index j), as floats.

    ``slip[j]``: the 15 non-trivial entries of ``Ad, Bd`` of eq. (12) (rows ω, i, θ; columns
    ``ω, i`` of ``Ad`` and ``τ_h, u, τ_sp`` of ``Bd``). ``stuck[j]``: ``(e, 1 - e, m)`` with
    ``e = exp(-R τ / L)`` and ``m = (1 - e) L / (R τ)`` (mean of the current transient).
    """

    h: float
    slip: tuple[tuple[float, ...], ...]
    stuck: tuple[tuple[float, float, float], ...]


@lru_cache(maxsize=64)
def _kernel(plant: HandlebarParams, h: float) -> _Kernel:
    A_n, B_n = nominal_model(plant)
    slip, stuck = [], []
    for j in range(BISECTION_LEVELS + 1):
        tau = h / 2 ** (BISECTION_LEVELS - j)
        Ad, Bd = zoh(A_n, B_n, tau)
        slip.append(tuple(float(v) for row in np.hstack([Ad[:, :2], Bd]) for v in row))
        x = plant.R * tau / plant.L
        one_minus_e = -math.expm1(-x)  # exact for the tiny pieces, where 1 - exp(-x) is not
        stuck.append((1.0 - one_minus_e, one_minus_e, one_minus_e / x))
    return _Kernel(h=h, slip=tuple(slip), stuck=tuple(stuck))


@lru_cache(maxsize=64)
def _kernel_for(plant: HandlebarParams, internal_dt_s: float, dt: float) -> tuple[int, _Kernel]:
    """``(n, kernel)``: ``n`` internal steps of ``h = dt / n ≤ internal_dt_s``."""
    n = max(1, math.ceil(dt / internal_dt_s * (1.0 - 1e-12)))
    h = dt / n
    if abs(h - internal_dt_s) <= 1e-12 * internal_dt_s:
        h = internal_dt_s  # reuse the kernel built at construction
    return n, _kernel(plant, h)


# --- One sample --------------------------------------------------------------------------


def rig_step(
    p: RigSimParams,
    s: RigSimState,
    voltage_v: float,
    rider: RiderProfile,
    dt: float,
    rng: np.random.Generator,
) -> tuple[RigSimState, RigSample]:
    """Advance the rig by one sample ``dt`` with ``voltage_v`` held; return state and sample.

    Parameters
    ----------
    p : RigSimParams
        The rig.
    s : RigSimState
        State at the start of the sample.
    voltage_v : float
        Commanded motor voltage [V], held over the sample (saturated, current-limited).
    rider : RiderProfile
        The virtual rider; evaluated once per internal step.
    dt : float
        Sample length [s].
    rng : numpy.random.Generator
        Source of the current-sensor noise (one normal draw per sample).

    Returns
    -------
    (RigSimState, RigSample)
        The state at ``s.time_s + dt`` and what the sensors read then.

    Notes
    -----
    Between events, eq. (11)-(12) with ``τ_sp = β_s sign(θ̇_h)`` held is integrated exactly;
    stuck, ``θ̇_h = 0`` and ``L di/dt + R i = u`` (eq. 6 at rest). See the module docstring.
    """
    voltage_v = float(voltage_v)
    if not math.isfinite(voltage_v):
        raise ValueError(f"voltage_v must be finite, got {voltage_v!r}")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
    if not isinstance(rider, RiderProfile):
        raise ValueError(f"rider must be a RiderProfile, got {type(rider).__name__}")
    plant = p.plant
    n, kern = _kernel_for(plant, p.internal_dt_s, float(dt))
    h = kern.h
    # The grip torque is held per internal step (explicit): keep it well resolved.
    if rider.kind == "blocked" and (
        math.sqrt(rider.stiffness_nm_per_rad / plant.J_eq) * h > 0.5
        or rider.damping_nm_s_per_rad / plant.J_eq * h > 0.5
    ):
        raise ValueError(
            "blocked rider too stiff for the internal step: need sqrt(k/J_eq)·h ≤ 0.5 and "
            f"c/J_eq·h ≤ 0.5 (h = {h:.3g} s); lower internal_dt_s"
        )

    beta_s = plant.beta_s
    nkt = plant.N_1 * plant.k_t
    R = plant.R
    vmax = p.voltage_limit_v
    imax = p.current_limit_a
    u_cmd = min(max(voltage_v, -vmax), vmax)
    slip_tab, stuck_tab = kern.slip, kern.stuck
    full = 1 << BISECTION_LEVELS

    omega, i, theta = s.omega_rad_s, s.current_a, s.theta_rad
    t0 = s.time_s
    # Integrals over the sample, in ticks of h / 2^BISECTION_LEVELS.
    rider_int = friction_int = voltage_int = 0.0
    tau_h = 0.0
    for k in range(n):
        tau_h = rider_torque(rider, t0 + k * h, theta, omega)
        remaining = full
        level = BISECTION_LEVELS
        searching = False
        while remaining > 0:
            j = min(level, remaining.bit_length() - 1)
            ticks = 1 << j
            if omega == 0.0:
                net = nkt * i + tau_h
                stuck = beta_s > 0.0 and abs(net) <= beta_s
                direction = 1.0 if net >= 0.0 else -1.0
            else:
                stuck = False
                direction = 1.0 if omega > 0.0 else -1.0
            if stuck:
                e, one_minus_e, m = stuck_tab[j]
                # Current limit: i_end = e i + (1 - e) u / R must stay within ±imax.
                lo = R * (-imax - e * i) / one_minus_e
                hi = R * (imax - e * i) / one_minus_e
                u = min(max(min(max(u_cmd, lo), hi), -vmax), vmax)
                i_ss = u / R
                i_new = e * i + one_minus_e * i_ss
                event = abs(nkt * i_new + tau_h) > beta_s  # break-away inside this piece
                if not event or j == 0:
                    friction_int += (nkt * (i_ss + (i - i_ss) * m) + tau_h) * ticks
                    i = i_new
            else:
                a00, a01, b00, b01, b02, a10, a11, b10, b11, b12, a20, a21, b20, b21, b22 = (
                    slip_tab[j]
                )
                tau_sp = beta_s * direction
                i_free = a10 * omega + a11 * i + b10 * tau_h + b12 * tau_sp
                lo = (-imax - i_free) / b11
                hi = (imax - i_free) / b11
                u = min(max(min(max(u_cmd, lo), hi), -vmax), vmax)
                omega_new = a00 * omega + a01 * i + b00 * tau_h + b01 * u + b02 * tau_sp
                event = beta_s > 0.0 and omega_new * direction <= 0.0  # velocity zero inside
                if not event or j == 0:
                    theta += a20 * omega + a21 * i + b20 * tau_h + b21 * u + b22 * tau_sp
                    i = i_free + b11 * u
                    omega = 0.0 if event else omega_new
                    friction_int += tau_sp * ticks
            if event and j > 0:
                searching = True  # reject: the event lies within these ticks, halve
                level = j - 1
                continue
            rider_int += tau_h * ticks
            voltage_int += u * ticks
            remaining -= ticks
            if event:  # located to one tick: decide stick or slip afresh, full pieces again
                searching = False
                level = BISECTION_LEVELS
            elif searching:
                level = j - 1
                if level < 0:
                    searching = False
                    level = BISECTION_LEVELS

    stuck_end = omega == 0.0 and abs(nkt * i + tau_h) <= beta_s
    t1 = t0 + dt
    q = 2.0 * math.pi / p.encoder_counts_per_rev
    noisy = i + p.current_noise_std_a * float(rng.standard_normal())
    r = p.current_resolution_a
    per_sample = 1.0 / (n * full)
    sample = RigSample(
        time_s=t1,
        angle_rad=q * math.floor(theta / q + 0.5),
        current_a=r * math.floor(noisy / r + 0.5) if r > 0.0 else noisy,
        voltage_v=voltage_int * per_sample,
        true_angle_rad=theta,
        true_omega_rad_s=omega,
        true_current_a=i,
        rider_torque_nm=rider_int * per_sample,
        friction_torque_nm=friction_int * per_sample,
        stuck=stuck_end,
    )
    state = RigSimState(time_s=t1, theta_rad=theta, omega_rad_s=omega, current_a=i, stuck=stuck_end)
    return state, sample


_SAMPLE_FIELDS = (
    "time_s",
    "angle_rad",
    "current_a",
    "voltage_v",
    "true_angle_rad",
    "true_omega_rad_s",
    "true_current_a",
    "rider_torque_nm",
    "friction_torque_nm",
    "stuck",
)


def simulate(
    p: RigSimParams,
    voltage_v: np.ndarray,
    rider: RiderProfile,
    dt: float,
    seed: int,
    theta0_rad: float = 0.0,
) -> dict[str, np.ndarray]:
    """Open-loop run: ``voltage_v[k]`` held over ``[k dt, (k+1) dt)``, from rest at ``theta0``.

    Returns
    -------
    dict[str, numpy.ndarray]
        ``"voltage_command_v"`` (the input) and one array per :class:`RigSample` field, entry
        ``k`` being the sample at the END of interval ``k`` (``time_s[k] = (k+1) dt``).
        ``stuck`` is boolean, the rest float. Same ``seed`` → identical arrays.
    """
    voltage = np.asarray(voltage_v, dtype=float)
    if voltage.ndim != 1:
        raise ValueError(f"voltage_v must be one-dimensional, got shape {voltage.shape}")
    if not np.all(np.isfinite(voltage)):
        raise ValueError("voltage_v must be finite")
    rng = np.random.default_rng(seed)
    state = rig_initial_state(float(theta0_rad))
    out = {name: np.empty(voltage.size) for name in _SAMPLE_FIELDS}
    out["stuck"] = np.empty(voltage.size, dtype=bool)
    for k, u in enumerate(voltage.tolist()):
        state, sample = rig_step(p, state, u, rider, dt, rng)
        for name in _SAMPLE_FIELDS:
            out[name][k] = getattr(sample, name)
    out["voltage_command_v"] = voltage.copy()
    return out
