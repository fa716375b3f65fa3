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

Steering lock
-------------
A real handlebar has a mechanical end stop at ``±steering_lock_rad`` (inelastic: the bar stops
dead there). Reaching it is a third event, located by the same bisection; the bar then rests
against the stop for as long as the net torque ``N_1 k_t i + τ_h`` pushes it outwards or
inwards by less than ``β_s`` (the stop takes any outward torque; its reaction is counted in
``friction_torque_nm``). ``inf`` (the default) means no lock.

Drive current limit
-------------------
An ideal cycle-by-cycle limiter: over every integration piece the applied voltage is the
command, saturated at ``±voltage_limit_v``, then folded back to the range that keeps the current
at the end of the piece within ``±current_limit_a`` (the end current is affine in the held
voltage, so the range is exact), then saturated again (the supply wins if the back-EMF is too
large for the limit to be held). The reported ``voltage_v`` is the mean applied voltage.

Imperfections (:class:`RigImperfections`, all off by default)
------------------------------------------------------------
What real rigs have and the ideal model does not, so that the identification and the
estimators can be tested against them:

* measurement latency ``d`` (0-30 ms, sub-sample): the angle and current reported at ``t_k``
  are those of ``t_k − d`` (a CAN frame built before it is sent). The true state at every
  internal step boundary is kept in :attr:`RigSimState.history`; the state at ``t_k − d`` is
  the cubic Hermite interpolant in ``θ`` (with ``θ̇``) and linear in ``i`` between the two
  boundaries around it: exact when ``d`` is a multiple of the internal step;
* asymmetric dry friction ``coulomb_pos_nm`` (moving ``θ̇ > 0``) / ``coulomb_neg_nm``, and a
  constant external ``torque_offset_nm`` (cable pull, unbalance);
* current sensor offset and gain error: ``i_meas = gain · i + offset`` (+ noise, quantum);
* angle sensor: the encoder (``q`` from ``encoder_counts_per_rev``, with a ``encoder_phase``
  fraction of a count for the count boundaries), or ``analog`` (no quantum, white noise
  ``angle_noise_std_rad``); ``angle_float32`` stores the reading as a float32.

Drive saturation is the voltage limit and current limit below; the sample's *applied*
voltage is reported (``RigSample.voltage_v``) beside the command.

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
    "MAX_LATENCY_S",
    "RigImperfections",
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

MAX_LATENCY_S = 0.1
"""Largest simulated measurement latency [s] (the history kept grows with it)."""

ANGLE_SENSORS = ("encoder", "analog")


@dataclass(frozen=True)
class RigImperfections:
    """What a real rig adds to the model; the defaults are the ideal rig (all off).

    Attributes
    ----------
    measurement_latency_s : float
        Angle and current reported at ``t_k`` were taken at ``t_k − d`` [s], ``0 ≤ d ≤ 0.1``.
    coulomb_pos_nm, coulomb_neg_nm : float or None
        Dry friction while turning positive / negative [N m]; ``None``: the plant's ``β_s``.
    torque_offset_nm : float
        Constant external torque on the handlebar [N m] (positive turns it positive).
    current_offset_a : float
        Current sensor offset [A].
    current_gain : float
        Current sensor gain (1: exact).
    angle_sensor : {"encoder", "analog"}
        Encoder (quantized to ``encoder_counts_per_rev``) or an analogue sensor (no quantum).
    angle_noise_std_rad : float
        White noise on the angle reading, 1 σ [rad] (interpolation jitter, analogue noise).
    angle_float32 : bool
        The reading travels as a float32.
    encoder_phase : float
        Where the count boundaries lie, as a fraction of a count in ``[0, 1)``.
    """

    measurement_latency_s: float = 0.0
    coulomb_pos_nm: float | None = None
    coulomb_neg_nm: float | None = None
    torque_offset_nm: float = 0.0
    current_offset_a: float = 0.0
    current_gain: float = 1.0
    angle_sensor: str = "encoder"
    angle_noise_std_rad: float = 0.0
    angle_float32: bool = False
    encoder_phase: float = 0.0

    def __post_init__(self) -> None:
        d = self.measurement_latency_s
        if not (math.isfinite(d) and 0.0 <= d <= MAX_LATENCY_S):
            raise ValueError(
                f"measurement_latency_s must be in [0, {MAX_LATENCY_S:g}] s, got {d!r}"
            )
        for name in ("coulomb_pos_nm", "coulomb_neg_nm"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be non-negative and finite, got {value!r}")
        for name in ("torque_offset_nm", "current_offset_a"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)!r}")
        if not (math.isfinite(self.current_gain) and self.current_gain > 0.0):
            raise ValueError(f"current_gain must be positive, got {self.current_gain!r}")
        if self.angle_sensor not in ANGLE_SENSORS:
            raise ValueError(
                f"angle_sensor must be one of {', '.join(ANGLE_SENSORS)}, got {self.angle_sensor!r}"
            )
        if not (math.isfinite(self.angle_noise_std_rad) and self.angle_noise_std_rad >= 0.0):
            raise ValueError(
                f"angle_noise_std_rad must be non-negative, got {self.angle_noise_std_rad!r}"
            )
        if not (math.isfinite(self.encoder_phase) and 0.0 <= self.encoder_phase < 1.0):
            raise ValueError(f"encoder_phase must be in [0, 1), got {self.encoder_phase!r}")

    def friction_nm(self, beta_s: float) -> tuple[float, float]:
        """``(f₊, f₋)``: dry friction turning positive and negative [N m]."""
        pos = beta_s if self.coulomb_pos_nm is None else self.coulomb_pos_nm
        neg = beta_s if self.coulomb_neg_nm is None else self.coulomb_neg_nm
        return float(pos), float(neg)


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
    steering_lock_rad : float
        Mechanical end stop at ``±`` this [rad]; ``inf``: none.
    imperfections : RigImperfections
        Latency, friction asymmetry, offsets, sensor kind (default: none).
    """

    plant: HandlebarParams
    encoder_counts_per_rev: int
    current_noise_std_a: float
    current_resolution_a: float
    voltage_limit_v: float
    current_limit_a: float
    internal_dt_s: float = 2.5e-4
    steering_lock_rad: float = math.inf
    imperfections: RigImperfections = RigImperfections()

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
        lock = self.steering_lock_rad
        if isinstance(lock, bool) or not isinstance(lock, int | float) or not lock > 0.0:
            raise ValueError(f"steering_lock_rad must be positive (inf: none), got {lock!r}")
        if not isinstance(self.imperfections, RigImperfections):
            raise ValueError("imperfections must be a RigImperfections")
        _kernel(self.plant, float(self.internal_dt_s))  # design at configuration time

    @property
    def encoder_quantum_rad(self) -> float:
        """One encoder count, ``2π / counts_per_rev`` [rad]."""
        return 2.0 * math.pi / self.encoder_counts_per_rev


@dataclass(frozen=True)
class RigSimState:
    """True state of the rig at ``time_s``; ``stuck``: at rest and held by static friction.

    ``history``: ``(t, θ, θ̇, i)`` at the internal step boundaries of the last
    ``measurement_latency_s`` (empty without latency), oldest first.
    """

    time_s: float
    theta_rad: float
    omega_rad_s: float
    current_a: float
    stuck: bool
    history: tuple[tuple[float, float, float, float], ...] = ()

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
    @property
    def imperfections(self) -> RigImperfections | None: ...  # None: the ideal rig


def rig_sim_params_from_config(
    plant: HandlebarParams, cfg: SimulatorConstants, *, internal_dt_s: float = 2.5e-4
) -> RigSimParams:
    """:class:`RigSimParams` from a plant and any object with the simulator constants.

    ``cfg.imperfections`` (``None``: the ideal rig) is taken over.
    """
    imperfections = cfg.imperfections
    return RigSimParams(
        plant=plant,
        encoder_counts_per_rev=int(cfg.encoder_counts_per_rev),
        current_noise_std_a=float(cfg.current_noise_std_a),
        current_resolution_a=float(cfg.current_resolution_a),
        voltage_limit_v=float(cfg.voltage_limit_v),
        current_limit_a=float(cfg.current_limit_a),
        internal_dt_s=float(internal_dt_s),
        imperfections=imperfections if imperfections is not None else RigImperfections(),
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
    offset_nm: float = 0.0,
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
    offset_nm : float
        Rider torque added to the profile's, held over the sample (the balancing rider,
        :func:`core.rider.balance_torque`) [N m].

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
    offset_nm = float(offset_nm)
    if not math.isfinite(offset_nm):
        raise ValueError(f"offset_nm must be finite, got {offset_nm!r}")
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

    imp = p.imperfections
    f_pos, f_neg = imp.friction_nm(plant.beta_s)  # dry friction turning + / −
    has_friction = f_pos > 0.0 or f_neg > 0.0
    offset = imp.torque_offset_nm
    latency = imp.measurement_latency_s
    lock = p.steering_lock_rad
    nkt = plant.N_1 * plant.k_t
    R = plant.R
    vmax = p.voltage_limit_v
    imax = p.current_limit_a
    u_cmd = min(max(voltage_v, -vmax), vmax)
    slip_tab, stuck_tab = kern.slip, kern.stuck
    full = 1 << BISECTION_LEVELS

    omega, i, theta = s.omega_rad_s, s.current_a, s.theta_rad
    t0 = s.time_s
    history = list(s.history) if latency > 0.0 else []
    if latency > 0.0 and not history:
        history.append((t0, theta, omega, i))
    # Integrals over the sample, in ticks of h / 2^BISECTION_LEVELS.
    rider_int = friction_int = voltage_int = 0.0
    tau_h = 0.0
    for k in range(n):
        tau_h = rider_torque(rider, t0 + k * h, theta, omega) + offset_nm
        tau_ext = tau_h + offset  # what acts on the bar besides motor and friction
        remaining = full
        level = BISECTION_LEVELS
        searching = False
        while remaining > 0:
            j = min(level, remaining.bit_length() - 1)
            ticks = 1 << j
            # against the end stop: +1 / -1, else 0 (the stop takes any outward torque)
            side = (1.0 if theta > 0.0 else -1.0) if abs(theta) >= lock else 0.0
            if omega == 0.0:
                net = nkt * i + tau_ext
                stuck = _held(net, side, f_pos, f_neg)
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
                net_new = nkt * i_new + tau_ext
                event = not _held(net_new, side, f_pos, f_neg)  # break-away in this piece
                if not event or j == 0:
                    friction_int += (nkt * (i_ss + (i - i_ss) * m) + tau_ext) * ticks
                    i = i_new
            else:
                a00, a01, b00, b01, b02, a10, a11, b10, b11, b12, a20, a21, b20, b21, b22 = (
                    slip_tab[j]
                )
                tau_sp = f_pos if direction > 0.0 else -f_neg
                i_free = a10 * omega + a11 * i + b10 * tau_ext + b12 * tau_sp
                lo = (-imax - i_free) / b11
                hi = (imax - i_free) / b11
                u = min(max(min(max(u_cmd, lo), hi), -vmax), vmax)
                omega_new = a00 * omega + a01 * i + b00 * tau_ext + b01 * u + b02 * tau_sp
                theta_new = theta + a20 * omega + a21 * i + b20 * tau_ext + b21 * u + b22 * tau_sp
                event = (has_friction and omega_new * direction <= 0.0) or (  # velocity zero
                    abs(theta_new) > lock and theta_new * direction > 0.0  # reaches the stop
                )
                if not event or j == 0:
                    if abs(theta_new) > lock and theta_new * direction > 0.0:
                        theta_new = math.copysign(lock, theta_new)  # the stop: dead, inelastic
                    theta = theta_new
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
        if latency > 0.0:
            history.append((t0 + (k + 1) * h, theta, omega, i))

    net_end = nkt * i + tau_h + offset
    side = (1.0 if theta > 0.0 else -1.0) if abs(theta) >= lock else 0.0
    stuck_end = omega == 0.0 and _held(net_end, side, f_pos, f_neg)
    t1 = t0 + dt
    if latency > 0.0:
        history = _trim_history(history, t1 - latency)
        theta_seen, current_seen = _delayed(history, t1 - latency)
    else:
        theta_seen, current_seen = theta, i
    noisy = imp.current_gain * current_seen + imp.current_offset_a
    noisy += p.current_noise_std_a * float(rng.standard_normal())
    r = p.current_resolution_a
    per_sample = 1.0 / (n * full)
    sample = RigSample(
        time_s=t1,
        angle_rad=_angle_reading(p, theta_seen, rng),
        current_a=r * math.floor(noisy / r + 0.5) if r > 0.0 else noisy,
        voltage_v=voltage_int * per_sample,
        true_angle_rad=theta,
        true_omega_rad_s=omega,
        true_current_a=i,
        rider_torque_nm=rider_int * per_sample,
        friction_torque_nm=friction_int * per_sample,
        stuck=stuck_end,
    )
    state = RigSimState(
        time_s=t1,
        theta_rad=theta,
        omega_rad_s=omega,
        current_a=i,
        stuck=stuck_end,
        history=tuple(history),
    )
    return state, sample


def _held(net_nm: float, side: float, f_pos: float, f_neg: float) -> bool:
    """At rest, does the bar stay put under the net torque ``net_nm``?

    Free (``side = 0``): while static friction can cancel it, ``-f_neg ≤ net ≤ f_pos`` (dry
    friction by direction of the break-away). Against the end stop at ``side = ±1``: the stop
    takes any outward torque, friction the inward one up to its level, i.e. ``net ≥ -f_neg`` on
    the positive stop and ``net ≤ f_pos`` on the negative one.
    """
    if side == 0.0:
        return (f_pos > 0.0 or f_neg > 0.0) and -f_neg <= net_nm <= f_pos
    return net_nm >= -f_neg if side > 0.0 else net_nm <= f_pos


def _trim_history(history: list, t_seen: float) -> list:
    """Keep the boundaries from the last one at or before ``t_seen`` on."""
    first = 0
    for k in range(len(history) - 1, -1, -1):
        if history[k][0] <= t_seen + 1e-12:
            first = k
            break
    return history[first:]


def _delayed(history: list, t_seen: float) -> tuple[float, float]:
    """``(θ, i)`` at ``t_seen``: cubic Hermite in ``θ`` (slopes ``θ̇``), linear in ``i``.

    Before the first boundary (the run's start) the bar was at rest in its initial state.
    """
    t_a, th_a, w_a, i_a = history[0]
    if t_seen <= t_a + 1e-12 or len(history) == 1:
        return th_a, i_a
    t_b, th_b, w_b, i_b = history[1]
    span = t_b - t_a
    x = min(max((t_seen - t_a) / span, 0.0), 1.0)
    h00 = (1.0 + 2.0 * x) * (1.0 - x) ** 2
    h10 = x * (1.0 - x) ** 2
    h01 = x * x * (3.0 - 2.0 * x)
    h11 = x * x * (x - 1.0)
    theta = h00 * th_a + h10 * span * w_a + h01 * th_b + h11 * span * w_b
    return theta, i_a + x * (i_b - i_a)


def _angle_reading(p: RigSimParams, theta: float, rng: np.random.Generator) -> float:
    """What the angle sensor reports for the true ``θ`` (encoder or analogue, see above)."""
    imp = p.imperfections
    if imp.angle_noise_std_rad > 0.0:
        theta = theta + imp.angle_noise_std_rad * float(rng.standard_normal())
    if imp.angle_sensor == "encoder":
        q = 2.0 * math.pi / p.encoder_counts_per_rev
        phase = imp.encoder_phase * q
        theta = q * math.floor((theta + phase) / q + 0.5) - phase
    if imp.angle_float32:
        theta = float(np.float32(theta))
    return theta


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
