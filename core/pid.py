"""Discrete PID position controller of the handlebar, eq. (14)–(16).

The motor is position-controlled so that ``θ_h`` follows the reference ``δ`` of the bike
model, ``|δ - θ_h| ≈ ε`` (eq. 14), with the paper's ``C(s) = K_p + K_i / s + K_d s``. The
discrete form, at sample ``k`` with ``e_k = δ_k - θ_k``::

    P_k = K_p e_k
    D_k = a D_{k-1} - K_d (1 - a) / dt · (θ_k - θ_{k-1}),   a = exp(-dt / T_f)
    u_k = sat(P_k + I_k + D_k)                               (output limit ±u_max)
    I_{k+1} = I_k + K_i dt e_k      (skipped while saturated the same way: anti-windup)

* The integral is the exact ZOH discretization of ``K_i / s`` (error held over the sample);
  its state is the integral *term* in volts, so a change of ``K_i`` does not bump the output.
* The derivative acts on the measurement (no kick on reference steps) through the low-pass
  ``K_d s / (T_f s + 1)``, discretized exactly for a measurement that is linear between
  samples (first-order-hold / ramp-invariant): a ramp of slope ``ω`` gives exactly
  ``-K_d ω`` in steady state (the ZOH-equivalent would give ``-K_d ω (dt/T_f)/(1 - a)``),
  and unlike Tustin it cannot ring at Nyquist. ``T_f = 0`` is the plain backward difference.
* Anti-windup by conditional integration: the integral is frozen while the unsaturated output
  is beyond a limit and the error would push it further; the integral term itself is also
  kept within ``±u_max``.

:func:`closed_loop_poles` gives the discrete poles of this controller around the exact ZOH of
eq. (12), with a one-sample command delay by default (see its Notes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.handlebar import U_VOLTAGE, X_THETA, HandlebarParams, discretize

__all__ = [
    "PidGains",
    "PidState",
    "closed_loop_poles",
    "default_gains",
    "is_stable",
    "pid_initial_state",
    "pid_retune",
    "pid_step",
]


@dataclass(frozen=True)
class PidGains:
    """PID gains of eq. (15)-(16) plus the derivative filter and the output limit.

    Attributes
    ----------
    kp : float
        ``K_p`` [V/rad].
    ki : float
        ``K_i`` [V/(rad s)].
    kd : float
        ``K_d`` [V s/rad].
    derivative_filter_s : float
        ``T_f``, time constant of the derivative low-pass [s]; 0 = unfiltered.
    output_limit_v : float
        ``u_max``: the output saturates at ``±`` this [V].
    """

    kp: float
    ki: float
    kd: float
    derivative_filter_s: float
    output_limit_v: float

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "derivative_filter_s", "output_limit_v"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"PidGains.{name} must be a number, got {value!r}")
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"PidGains.{name} must be non-negative and finite, got {value!r}")
        if self.output_limit_v == 0.0:
            raise ValueError("PidGains.output_limit_v must be positive")


@dataclass(frozen=True)
class PidState:
    """Controller memory between samples.

    Attributes
    ----------
    integral_v : float
        The integral term ``I_k`` [V] to be used at the next sample.
    derivative_v : float
        The filtered derivative term ``D_{k-1}`` [V] of the last sample.
    prev_measurement_rad : float
        ``θ_{k-1}`` [rad].
    """

    integral_v: float
    derivative_v: float
    prev_measurement_rad: float


def pid_initial_state(measurement_rad: float) -> PidState:
    """Fresh state at the current angle: no integral, no derivative kick on the first sample."""
    return PidState(integral_v=0.0, derivative_v=0.0, prev_measurement_rad=float(measurement_rad))


def _derivative_coefficients(g: PidGains, dt: float) -> tuple[float, float]:
    """``(a, c)`` of ``D_k = a D_{k-1} - c (θ_k - θ_{k-1})``: ``a = e^{-dt/T_f}``,
    ``c = K_d (1 - a) / dt`` (ramp-invariant discretization of ``K_d s / (T_f s + 1)``)."""
    if g.derivative_filter_s == 0.0:
        return 0.0, g.kd / dt
    x = dt / g.derivative_filter_s
    return math.exp(-x), g.kd * -math.expm1(-x) / dt


def _check_dt(dt: float) -> None:
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")


def _check_finite(**values: float) -> None:
    for name, value in values.items():
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value!r}")


def pid_step(
    g: PidGains, s: PidState, reference_rad: float, measurement_rad: float, dt: float
) -> tuple[PidState, float]:
    """One controller sample: ``(new state, voltage [V])`` for reference ``δ`` and ``θ_h``.

    Notes
    -----
    ``u_k = sat(K_p e_k + I_k + D_k)`` with ``e_k = δ_k - θ_k``, the derivative on ``θ_h``
    through ``K_d s / (T_f s + 1)`` (ramp-invariant), ``I_{k+1} = I_k + K_i dt e_k`` unless
    that would deepen a saturation (eq. 14-16; see the module docstring).
    """
    _check_dt(dt)
    _check_finite(reference_rad=reference_rad, measurement_rad=measurement_rad)
    a, c = _derivative_coefficients(g, dt)
    error = reference_rad - measurement_rad
    derivative = a * s.derivative_v - c * (measurement_rad - s.prev_measurement_rad)
    unsaturated = g.kp * error + s.integral_v + derivative
    limit = g.output_limit_v
    voltage = min(max(unsaturated, -limit), limit)
    increment = g.ki * dt * error
    if (unsaturated > limit and increment > 0.0) or (unsaturated < -limit and increment < 0.0):
        increment = 0.0  # conditional integration: do not wind up into the saturation
    integral = min(max(s.integral_v + increment, -limit), limit)
    return PidState(integral, derivative, float(measurement_rad)), voltage


def pid_retune(
    old: PidGains,
    new: PidGains,
    s: PidState,
    reference_rad: float,
    measurement_rad: float,
    dt: float | None = None,
) -> PidState:
    """State for the new gains such that the output does not jump at the change (bumpless).

    The filtered derivative is kept (its term rescaled by ``K_d,new / K_d,old``; lost if
    ``K_d,old = 0``) and the integral term absorbs the rest, so that:

    * with ``dt``: ``pid_step(new, s', δ, θ, dt)`` gives exactly the voltage
      ``pid_step(old, s, δ, θ, dt)`` would have given (call it at the sample of the change,
      before the step), unless the new output limit is lower than that voltage;
    * without ``dt``: the instantaneous output ``sat(K_p e + I + D)`` at ``(δ, θ)`` with the
      stored derivative term is preserved (call it after the step of the change).

    Notes
    -----
    ``I' = sat_new(u_old) - K_p,new e - D'``, bounded by ``±u_max,new``; a saturated old output
    therefore hands over an unwound integral.
    """
    _check_finite(reference_rad=reference_rad, measurement_rad=measurement_rad)
    scale = new.kd / old.kd if old.kd > 0.0 else 0.0
    derivative_new = s.derivative_v * scale
    error = reference_rad - measurement_rad
    if dt is None:
        u_old = old.kp * error + s.integral_v + s.derivative_v
        d_new_used = derivative_new
    else:
        _check_dt(dt)
        dy = measurement_rad - s.prev_measurement_rad
        a_o, c_o = _derivative_coefficients(old, dt)
        a_n, c_n = _derivative_coefficients(new, dt)
        u_old = old.kp * error + s.integral_v + a_o * s.derivative_v - c_o * dy
        d_new_used = a_n * derivative_new - c_n * dy
    u_old = min(max(u_old, -old.output_limit_v), old.output_limit_v)
    target = min(max(u_old, -new.output_limit_v), new.output_limit_v)
    integral = target - new.kp * error - d_new_used
    integral = min(max(integral, -new.output_limit_v), new.output_limit_v)
    return PidState(integral, derivative_new, s.prev_measurement_rad)


def closed_loop_poles(
    plant: HandlebarParams, g: PidGains, dt: float, delay_samples: int = 1
) -> np.ndarray:
    """Discrete-time poles ``z`` of the linear loop: exact ZOH of eq. (12) + this PID.

    Parameters
    ----------
    plant : HandlebarParams
        The handlebar (voltage input, angle output; rider torque and friction are inputs that
        do not move the poles).
    g : PidGains
        Controller gains; the output limit is ignored (linear analysis).
    dt : float
        Sample time [s].
    delay_samples : int
        Whole samples between the measurement of ``θ_k`` and the start of the voltage
        computed from it.

    Returns
    -------
    numpy.ndarray
        Complex poles, ``3 + [K_i > 0] + [K_d > 0] + delay_samples`` of them.

    Notes
    -----
    Closed loop ``X_{k+1} = M X_k`` with ``X = [θ̇_h, i, θ_h, I, σ, u_{k-1} … u_{k-d}]``, where
    ``σ_k = a D_{k-1} + c θ_{k-1}`` is the minimal state of the derivative filter
    (``D_k = σ_k - c θ_k``, ``σ_{k+1} = a σ_k + c (1 - a) θ_k``). States of unused terms
    (``K_i = 0``, ``K_d = 0``) are left out: they are not excited and would only add the
    modes ``z = 1`` and ``z = a``.

    Why one sample of delay by default: on the rig, the command computed from the sample
    taken at tick ``k`` reaches the drive only after the computation and the CAN transport,
    so during the first part of the interval the previous command still acts. Modelling this
    fractional delay as a whole sample is the conservative bound (the phase lag of the real
    loop is smaller), and it is exact for a drive that latches commands at the next tick.
    """
    _check_dt(dt)
    if isinstance(delay_samples, bool) or not isinstance(delay_samples, int | np.integer):
        raise ValueError(f"delay_samples must be an integer, got {delay_samples!r}")
    if delay_samples < 0:
        raise ValueError(f"delay_samples must be non-negative, got {delay_samples!r}")
    d = int(delay_samples)
    model = discretize(plant, dt)
    Ad = model.Ad
    bd = model.Bd[:, U_VOLTAGE]
    C = np.zeros(3)
    C[X_THETA] = 1.0
    a, c = _derivative_coefficients(g, dt)
    has_i, has_d = g.ki > 0.0, g.kd > 0.0
    n_x, n_c = 3, int(has_i) + int(has_d)
    n = n_x + n_c + d
    i_idx = n_x if has_i else None
    s_idx = n_x + int(has_i) if has_d else None
    # Controller output u_k = F X_k (reference 0).
    F = np.zeros(n)
    F[:n_x] = -(g.kp + c) * C
    if i_idx is not None:
        F[i_idx] = 1.0
    if s_idx is not None:
        F[s_idx] = 1.0
    M = np.zeros((n, n))
    M[:n_x, :n_x] = Ad
    if d == 0:
        M[:n_x, :] += np.outer(bd, F)
    else:
        M[:n_x, n_x + n_c + d - 1] = bd  # the oldest command acts now
        M[n_x + n_c, :] = F  # newest command enters the delay line
        for m in range(1, d):
            M[n_x + n_c + m, n_x + n_c + m - 1] = 1.0
    if i_idx is not None:
        M[i_idx, :n_x] = -g.ki * dt * C
        M[i_idx, i_idx] = 1.0
    if s_idx is not None:
        M[s_idx, :n_x] = c * (1.0 - a) * C
        M[s_idx, s_idx] = a
    return np.linalg.eigvals(M)


def is_stable(poles: np.ndarray, margin: float = 0.0) -> bool:
    """All ``|z| < 1 - margin``."""
    poles = np.asarray(poles)
    if not (math.isfinite(margin) and 0.0 <= margin < 1.0):
        raise ValueError(f"margin must be within [0, 1), got {margin!r}")
    return bool(np.all(np.abs(poles) < 1.0 - margin))


def default_gains() -> PidGains:
    """The default design for the configured plant at 100 Hz (docs/rig-simulator.md).

    ``K_p = 100 V/rad, K_i = 200 V/(rad s), K_d = 0.5 V s/rad, T_f = 5 ms, ±24 V``: about
    18 rad/s crossover with 69° phase margin and 13 dB gain margin (one-sample delay);
    10–90 % rise 0.07 s, overshoot ≈ 10 % on a reference step; a 10 N m rider torque step
    deflects the bar by 0.036 rad at most, the integral removes it (poles in the docs).
    """
    return PidGains(kp=100.0, ki=200.0, kd=0.5, derivative_filter_s=0.005, output_limit_v=24.0)


def linear_realization(
    g: PidGains, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(A_c, B_c, C_c, D_c)`` of the unsaturated PID (see :mod:`core.haptic_analysis`).

    ``ξ_k = A_c ξ_{k−1} + B_c v_k``, ``u_k = C_c ξ_{k−1} + D_c v_k`` with
    ``ξ_k = [I_{k+1}, σ_{k+1}]`` (the integral term and the derivative filter's minimal state
    of :func:`closed_loop_poles`) and ``v = [θ_h, i, u_{k−1}, δ_k, δ_{k+1|k}]``: eq. (14)-(16),
    ``u_k = K_p (δ_k − θ_k) + I_k + σ_k − c θ_k``. As in :func:`closed_loop_poles`, the state
    of an unused term (``K_i = 0``, ``K_d = 0``) is left out: it would only add ``z = 1`` or
    ``z = a`` modes that nothing excites.
    """
    _check_dt(dt)
    a, c = _derivative_coefficients(g, dt)
    rows_a, rows_b = [], []
    if g.ki > 0.0:
        rows_a.append([1.0, 0.0])
        b = np.zeros(5)
        b[0], b[3] = -g.ki * dt, g.ki * dt
        rows_b.append(b)
    if g.kd > 0.0:
        rows_a.append([0.0, a])
        b = np.zeros(5)
        b[0] = c * (1.0 - a)
        rows_b.append(b)
    keep = [j for j, used in enumerate((g.ki > 0.0, g.kd > 0.0)) if used]
    n = len(keep)
    A = np.array(rows_a, dtype=float).reshape(n, 2)[:, keep] if n else np.zeros((0, 0))
    B = np.array(rows_b, dtype=float).reshape(n, 5)
    C = np.ones((1, n))
    D = np.zeros((1, 5))
    D[0, 0], D[0, 3] = -(g.kp + c), g.kp
    return A, B, C, D
