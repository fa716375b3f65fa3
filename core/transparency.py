"""Transparency controller: the handlebar renders the bike's steer angle (issue 12).

The paper's PID (eq. 14-16) treats the rider's torque as an unknown disturbance that a soft
spring (``K_p`` ≈ 250 N m/rad at the bar) and a slow integral must fight, so the rider pushes
the bar where the bike would not go. Here the controller *knows* the handlebar model (eq. 11-13)
and inverts it, sample by sample, with exact ZOH:

1. **Disturbance observer (DOB).** The handlebar state is augmented with a lumped external
   torque ``d = τ_h − τ_sp`` (rider plus dry friction, held over the sample) and estimated from
   the measured angle and current with the paper's own observer structure (eq. 18-20, built by
   :func:`core.observer.design_luenberger` from the same plant matrices, with no friction model:
   the friction is *part of* ``d``), but with poles much faster than the 0.2 s torque estimator.
2. **One-step model inversion (feed-forward + feedback).** With ``x̂ = [θ̂_h, î, θ̂̇_h, d̂]``
   after the measurement of tick ``k``, the exact discrete model predicts

       θ_{k+1} = a_θ · x̂_k + b_θ u_k          (a_θ: the θ row of Ad, d held; b_θ = ∂θ_{k+1}/∂u_k)

   and ``u_k`` is chosen so that the prediction lands on

       θ*_{k+1} = δ_{k+1|k} − λ (δ_k − θ̂_k),    λ = exp(−dt / T_e)

   where ``δ_{k+1|k}`` is the bike model's one-step prediction (eq. 1, 10, rider torque held).
   Hence ``e_{k+1} = λ e_k`` for the nominal plant. Unfolded, ``u_k`` is the discrete,
   exact form of the continuous feed-forward ``u = R/(N_1 k_t)·(J_eq δ̈ + β_eq δ̇ − d̂) +
   k_e N_1 δ̇ + L di/dt`` (reference motion through the motor model, the rider torque and
   friction cancelled through ``d̂``) plus a stiff feedback ``(1 − λ)/b_θ`` [V/rad] on the
   tracking error (≈ 1000 N m/rad at the bar for the shipped constants, four times the PID).

The controller outputs a voltage like the PID: the runtime's clamp, slew limit and trips act
on it the same way, and the DOB is fed the voltage *really applied* (after the clamp and slew),
so a saturated command cannot wind it up. Closed-loop poles with the bar, motor, torque
estimator, bike and the rider's hands: :mod:`core.haptic_analysis`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from core import observer as ob
from core.discretize import delay_split, delayed_hold, zoh
from core.handlebar import HandlebarParams

__all__ = [
    "TransparencyController",
    "TransparencyGains",
    "TransparencyState",
    "default_transparency_gains",
    "design_transparency",
    "transparency_initial_state",
    "transparency_step",
]


MAX_HORIZON_SAMPLES = 10


@dataclass(frozen=True)
class TransparencyGains:
    """Tuning of the transparency controller.

    Attributes
    ----------
    tracking_time_constant_s : float
        ``T_e``: the nominal tracking error decays as ``e^{−t/T_e}`` (``λ = e^{−dt/T_e}`` per
        sample); 0 is deadbeat [s].
    dob_bandwidth_hz : float
        ``f_d``: the DOB's unmeasured-state error poles are a Butterworth pattern of radius
        ``2π f_d`` mapped by ``z = e^{s dt}`` [Hz].
    dob_order : int
        Disturbance model: 1 = constant (``ḋ = 0``), 2 = ramp (``d̈ = 0``, one more state: the
        estimate then follows a ramping rider torque without lag).
    output_limit_v : float
        The controller's own output clamp ``±`` this [V] (the runtime clamps again).
    horizon_samples : int
        ``N``: the inversion aims the bar ``N`` samples ahead with the voltage held over them
        (1 = the one-step inversion). A longer horizon asks less of one sample: a softer,
        better-damped loop that tolerates a sample of unmodelled delay (docs/haptic.md).
    velocity_feedback : float
        ``κ``: the inversion's implicit feedback on the bar's velocity error relative to the
        exact (deadbeat) one, 0..3 (1 = the exact inversion, today's behaviour). The inversion
        cancels ``a_ω θ̂̇`` whole; ``κ ≠ 1`` adds ``(1 − κ) a_ω (θ̂̇ − δ̇)``: less (κ < 1) or
        more (κ > 1) damping of the velocity error than deadbeat. Explored against one extra
        sample of delay (bench/results/haptic.md, docs/haptic.md) [-].
    """

    tracking_time_constant_s: float
    dob_bandwidth_hz: float
    dob_order: int
    output_limit_v: float
    horizon_samples: int = 1
    velocity_feedback: float = 1.0
    command_smoothing: float = 0.0

    def __post_init__(self) -> None:
        for name in ("tracking_time_constant_s", "dob_bandwidth_hz", "output_limit_v"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"TransparencyGains.{name} must be a number, got {value!r}")
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(
                    f"TransparencyGains.{name} must be non-negative and finite, got {value!r}"
                )
        if self.output_limit_v == 0.0 or self.dob_bandwidth_hz == 0.0:
            raise ValueError("TransparencyGains.output_limit_v and dob_bandwidth_hz must be > 0")
        if self.dob_order not in (1, 2) or isinstance(self.dob_order, bool):
            raise ValueError(f"TransparencyGains.dob_order must be 1 or 2, got {self.dob_order!r}")
        h = self.horizon_samples
        if isinstance(h, bool) or not isinstance(h, int) or not 1 <= h <= MAX_HORIZON_SAMPLES:
            raise ValueError(
                f"TransparencyGains.horizon_samples must be an integer 1..{MAX_HORIZON_SAMPLES}, "
                f"got {h!r}"
            )
        a = self.command_smoothing
        if isinstance(a, bool) or not isinstance(a, int | float) or not 0.0 <= a < 1.0:
            raise ValueError(
                f"TransparencyGains.command_smoothing must be a number in [0, 1), got {a!r}"
            )
        k = self.velocity_feedback
        if isinstance(k, bool) or not isinstance(k, int | float) or not 0.0 <= k <= 3.0:
            raise ValueError(
                f"TransparencyGains.velocity_feedback must be a number in [0, 3], got {k!r}"
            )

    def as_dict(self) -> dict[str, float]:
        return {
            "tracking_time_constant_s": self.tracking_time_constant_s,
            "dob_bandwidth_hz": self.dob_bandwidth_hz,
            "dob_order": self.dob_order,
            "output_limit_v": self.output_limit_v,
            "horizon_samples": self.horizon_samples,
            "velocity_feedback": self.velocity_feedback,
            "command_smoothing": self.command_smoothing,
        }


def default_transparency_gains() -> TransparencyGains:
    """The shipped design (bench/results/haptic.md)."""
    return TransparencyGains(
        tracking_time_constant_s=0.005,
        dob_bandwidth_hz=8.0,
        dob_order=2,
        output_limit_v=24.0,
    )


# DOB state z = [θ_h, i, θ̇_h, d, ḋ]: the observer's order (core.observer), then the lumped
# disturbance and (order 2) its rate.
Z_THETA, Z_CURRENT, Z_OMEGA, Z_DIST, Z_DIST_RATE = 0, 1, 2, 3, 4


@dataclass(frozen=True, eq=False)
class TransparencyController:
    """A designed controller: the DOB and the inversion coefficients. Immutable.

    Attributes
    ----------
    gains : TransparencyGains
    plant : HandlebarParams
        The nominal plant it was designed for.
    dt : float
        Sample time [s].
    Ad, bd : ndarray
        Exact ZOH of the DOB model (``n = 3 + dob_order`` states), voltage column ``bd``.
    C : ndarray, shape (2, n)
        Measured ``[θ_h, i]``.
    gain : ndarray, shape (n, 2)
        Current-form DOB gain ``M``.
    poles : ndarray
        Designed DOB error poles ``eig((I − M C) Ad)``.
    decay : float
        ``λ`` [-].
    theta_row_ahead : ndarray, shape (n,)
        ``a_N``: the θ row of ``Ad^N`` (``N`` the horizon): ``θ_{k+N} = a_N · ẑ_k + b_N u_k``
        with ``u`` held over the ``N`` samples.
    theta_per_volt_ahead : float
        ``b_N = e_θ · Σ_{j<N} Ad^j b_d`` [rad/V].
    deadband_rad : float
        Commanded one-sample moves smaller than this are dropped, and so is this much of the
        DOB's angle innovation (half an encoder count: the encoder cannot see either) [rad].
    delay_s : float
        ``d``: the command→measurement delay designed in (the identified ``delay_s``); the
        DOB runs on the measurement's clock and a state predictor brings its estimate to the
        tick (a Smith predictor on the state) [s].
    voltage_early, voltage_late : ndarray, shape (n,)
        The DOB's time update with the measurement ``d = m dt + f dt`` late: the column of
        ``u_{k−m−2}`` and of ``u_{k−m−1}`` (``0`` and ``b_d`` without delay).
    predict_state : ndarray, shape (n, n)
        ``Φ(d)``: from the measurement's time ``t_k − d`` to the tick ``t_k``.
    predict_voltages : ndarray, shape (n, m + 1)
        The columns of ``u_{k−1}, …, u_{k−m−1}`` over ``[t_k − d, t_k)``.
    """

    gains: TransparencyGains
    plant: HandlebarParams
    dt: float
    Ad: np.ndarray
    bd: np.ndarray
    C: np.ndarray
    gain: np.ndarray
    poles: np.ndarray
    decay: float
    theta_row_ahead: np.ndarray
    theta_per_volt_ahead: float
    voltage_early: np.ndarray
    voltage_late: np.ndarray
    predict_state: np.ndarray
    predict_voltages: np.ndarray
    deadband_rad: float = 0.0
    delay_s: float = 0.0

    @property
    def delay_samples(self) -> int:
        """``m``: whole samples of the designed delay."""
        return int(self.predict_voltages.shape[1]) - 1

    @property
    def theta_per_volt(self) -> float:
        """``b_θ = ∂θ_{k+1}/∂u_k`` [rad/V]."""
        return float(self.bd[Z_THETA])

    @property
    def horizon_samples(self) -> int:
        return self.gains.horizon_samples

    @property
    def stiffness_v_per_rad(self) -> float:
        """Feedback on the tracking error, ``(1 − λ^N)/b_N`` [V/rad]."""
        return (1.0 - self.decay**self.horizon_samples) / self.theta_per_volt_ahead


def dob_model(plant: HandlebarParams, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous ``(A, b_u, C)`` of the DOB: eq. (18)-(19)'s augmented model with the rider
    torque read as the lumped ``d = τ_h − τ_sp`` and, for ``order = 2``, ``ḋ`` as a state."""
    A_o, B_o, C_o = ob.augmented_model(plant)
    n = 3 + order
    A = np.zeros((n, n))
    A[:4, :4] = A_o
    if order == 2:
        A[Z_DIST, Z_DIST_RATE] = 1.0
    b_u = np.zeros(n)
    b_u[:4] = B_o[:, 0]
    C = np.zeros((2, n))
    C[:, :4] = C_o
    return A, b_u, C


def _butterworth(n: int) -> np.ndarray:
    """Unit-radius Butterworth poles, exact conjugate pairs (``place_poles`` checks them)."""
    poles: list[complex] = []
    for k in range(n // 2):
        p = complex(np.exp(1j * np.pi * (2 * k + n + 1) / (2 * n)))
        poles += [p, p.conjugate()]
    if n % 2:
        poles.append(-1.0 + 0.0j)
    return np.array(poles)


MAX_DELAY_S = 0.1


def design_transparency(
    plant: HandlebarParams,
    dt: float,
    gains: TransparencyGains,
    deadband_rad: float = 0.0,
    delay_s: float = 0.0,
) -> TransparencyController:
    """Design the DOB and the inversion for ``plant`` at ``dt``, the measurement ``delay_s``
    late. Raises ValueError on an impossible specification.

    Notes
    -----
    Same structure as the paper-observer design (core.observer.design_luenberger): the measured
    angle and current are taken as measured (their error poles at 0) and the unmeasured states
    ``u = [θ̇_h, d (, ḋ)]`` are corrected from the angle innovation, ``e_u⁺ = (A_uu − m A_θu)
    e_u``: a single-output placement of a Butterworth pattern of radius ``2π f_d``.

    With a delay ``d = m dt + f dt`` the DOB estimates the state at ``t_k − d`` (driven by the
    voltage as late as the data, exact fractional ZOH as in :func:`core.observer.with_delay`;
    same gain and error poles), and the inversion starts from its exact prediction to ``t_k``
    with the voltages applied since: ``z(t_k) = Φ(d) ẑ + Φ(m dt) Γ(f dt) u_{k−m−1} +
    Σ_{j=1..m} Φ((j−1) dt) Γ(dt) u_{k−j}``. The disturbance is extrapolated over ``d`` by the
    DOB's own model (held, or ramping with order 2).
    """
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
    if (
        isinstance(delay_s, bool)
        or not isinstance(delay_s, int | float)
        or not (math.isfinite(delay_s) and 0.0 <= delay_s <= MAX_DELAY_S)
    ):
        raise ValueError(f"delay_s must be a number in [0, {MAX_DELAY_S}] s, got {delay_s!r}")
    A, b_u, C = dob_model(plant, gains.dob_order)
    Ad, Bd = zoh(A, b_u, dt)  # exact for u and d held (order 1) or d ramping (order 2)
    n = A.shape[0]
    unmeasured = list(range(2, n))
    s_poles = 2.0 * math.pi * gains.dob_bandwidth_hz * _butterworth(len(unmeasured))
    z_poles = np.exp(s_poles * dt)
    A_uu = Ad[np.ix_(unmeasured, unmeasured)]
    a_theta_u = Ad[np.ix_([Z_THETA], unmeasured)]
    m = signal.place_poles(A_uu.T, a_theta_u.T, z_poles).gain_matrix.T
    M = np.zeros((n, 2))
    M[Z_THETA, 0] = 1.0
    M[Z_CURRENT, 1] = 1.0
    M[unmeasured, 0] = m[:, 0]
    poles = np.linalg.eigvals((np.eye(n) - M @ C) @ Ad)
    if np.any(np.abs(poles) >= 1.0):
        raise ValueError(f"DOB error poles outside the unit circle: {poles}")
    decay = (
        0.0
        if gains.tracking_time_constant_s == 0.0
        else math.exp(-dt / gains.tracking_time_constant_s)
    )
    bd = Bd[:, 0]
    if not bd[Z_THETA] > 0.0:
        raise ValueError("the plant does not move the handlebar with voltage over one sample")
    # N samples ahead, u held: θ_{k+N} = e_θ Ad^N ẑ + e_θ Σ_{j<N} Ad^j b_d u (exact, same ZOH)
    power, reach = np.eye(n), np.zeros(n)
    for _ in range(gains.horizon_samples):
        reach = reach + power @ bd
        power = Ad @ power
    theta_row_ahead = np.array(power[Z_THETA])
    early, late, predict_state, predict_voltages = _delay_columns(A, b_u, Ad, bd, dt, delay_s)
    for arr in (Ad, bd, C, M, theta_row_ahead, early, late, predict_state, predict_voltages):
        arr.flags.writeable = False
    return TransparencyController(
        gains=gains,
        plant=plant,
        dt=float(dt),
        Ad=Ad,
        bd=bd,
        C=C,
        gain=M,
        poles=np.sort_complex(poles.astype(complex)),
        decay=decay,
        theta_row_ahead=theta_row_ahead,
        theta_per_volt_ahead=float(reach[Z_THETA]),
        deadband_rad=float(deadband_rad),
        delay_s=float(delay_s),
        voltage_early=early,
        voltage_late=late,
        predict_state=predict_state,
        predict_voltages=predict_voltages,
    )


def _delay_columns(
    A: np.ndarray, b_u: np.ndarray, Ad: np.ndarray, bd: np.ndarray, dt: float, delay_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The DOB's delayed time update and the predictor to the tick (see design_transparency)."""
    n = Ad.shape[0]
    whole, frac = delay_split(delay_s, dt)
    b_early, b_late = delayed_hold(A, b_u, dt, frac)  # the same columns as the estimators'
    early, late = b_early[:, 0], b_late[:, 0]
    if frac == 0.0:
        part_state, part_input = np.eye(n), np.zeros(n)  # Φ(0), Γ(0)
    else:
        part_state, part_gamma = zoh(A, b_u, frac * dt)  # Φ(f dt), Γ(f dt)
        part_input = part_gamma[:, 0]
    columns = np.zeros((n, whole + 1))
    power = np.eye(n)  # Φ((j−1) dt) for u_{k−j}
    for j in range(1, whole + 1):
        columns[:, j - 1] = power @ bd
        power = Ad @ power
    columns[:, whole] = power @ part_input  # Φ(m dt) Γ(f dt) for u_{k−m−1}
    predict_state = power @ part_state  # Φ(m dt) Φ(f dt) = Φ(d)
    return early, late, predict_state, columns


@dataclass(frozen=True, eq=False)
class TransparencyState:
    """Controller memory: the DOB estimate ``ẑ = [θ̂_h, î, θ̂̇_h, d̂ (, ḋ̂)]`` after a sample
    (of the state at the measurement's time ``t_k − d``) and the voltages applied before the
    last one, newest first ``(u_{k−2}, …, u_{k−m−2})`` (the delay line; ``m + 1`` of them)."""

    z_hat: np.ndarray
    voltages_v: tuple[float, ...] = (0.0,)


@dataclass(frozen=True)
class TransparencyOutputs:
    """What the controller computed at one sample (telemetry, tests)."""

    voltage_v: float
    disturbance_nm: float  # d̂ = τ̂_h − τ_sp, lumped
    velocity_rad_s: float  # θ̂̇_h of the DOB


def transparency_initial_state(
    c: TransparencyController, angle_rad: float, current_a: float
) -> TransparencyState:
    """At rest on the current measurement, no disturbance known, no voltage applied before."""
    z = np.zeros(c.Ad.shape[0])
    z[Z_THETA], z[Z_CURRENT] = angle_rad, current_a
    return TransparencyState(z, (0.0,) * (c.delay_samples + 1))


def transparency_step(
    c: TransparencyController,
    s: TransparencyState,
    reference_rad: float,
    reference_next_rad: float,
    angle_rad: float,
    current_a: float,
    voltage_prev_v: float,
) -> tuple[TransparencyState, TransparencyOutputs]:
    """One sample: DOB update with the measurement, then the one-step inversion.

    Parameters
    ----------
    reference_rad : float
        ``δ_k``, the reference at this sample [rad].
    reference_next_rad : float
        ``δ_{k+1|k}``, its one-step prediction (bike model, torque held) [rad].
    angle_rad, current_a : float
        Measured ``θ_h`` and ``i`` at this sample.
    voltage_prev_v : float
        The voltage really applied over the elapsed sample (after clamp and slew) [V].

    Notes
    -----
    ``ẑ_k = z̄ + M (y − C z̄)``, ``z̄ = Ad ẑ_{k−1} + b_d u_{k−1}`` (eq. 18-20, current form),
    the angle innovation moved towards 0 by ``deadband_rad`` (0 within it);
    ``u_k = sat([θ* − a_N · ẑ_k] / b_N)`` (horizon ``N``; ``N = 1``: ``a_1`` the θ row of
    ``Ad``, ``b_1 = b_θ``), with ``θ* = δ_{k+N|k} − λ^N (δ_k − θ̂_k)`` moved towards ``θ̂_k``
    by ``deadband_rad`` (0 within it); ``δ_{k+N|k} = δ_k + N (δ_{k+1|k} − δ_k)`` (exact for
    ``N = 1``; the bike's motion is slow against ``N`` samples). With ``κ < 1``
    (``velocity_feedback``) ``(1 − κ) a_ω (θ̂̇_k − δ̇_k)`` is added to the bracket, ``a_ω`` the
    velocity entry of ``a_N`` and ``δ̇_k = (δ_{k+1|k} − δ_k)/dt`` the reference's rate.
    """
    m = c.delay_samples
    history = (float(voltage_prev_v), *s.voltages_v)  # u_{k−1}, u_{k−2}, …, u_{k−m−2}
    z_bar = c.Ad @ s.z_hat + c.voltage_early * history[m + 1] + c.voltage_late * history[m]
    # An angle innovation within half an encoder count carries no information (the encoder
    # cannot tell): learning from it lets the disturbance estimate random-walk while static
    # friction holds the bar (any d̂ then balances), which a late measurement's predictor
    # excites into a hands-off limit cycle (5-26 mrad with a delay designed in). Only the part
    # beyond the count's half is innovation (a set-membership update of a quantized angle).
    innovation = np.array([angle_rad, current_a]) - c.C @ z_bar
    r = float(innovation[0])
    innovation[0] = math.copysign(max(abs(r) - c.deadband_rad, 0.0), r)
    z_hat = z_bar + c.gain @ innovation
    # the measurement's time t_k − d → the tick t_k, with the voltages applied since (exact)
    z_now = c.predict_state @ z_hat + c.predict_voltages @ np.array(history[: m + 1])
    N = c.horizon_samples
    ahead = reference_rad + N * (reference_next_rad - reference_rad)
    target = ahead - c.decay**N * (reference_rad - z_now[Z_THETA])
    # Below the encoder's resolution the error is not observable: acting on it would only
    # integrate noise into the motor current while static friction holds the bar (and the
    # torque estimate would read that current as a rider torque, steering the bike).
    step = target - z_now[Z_THETA]
    target = z_now[Z_THETA] + math.copysign(max(abs(step) - c.deadband_rad, 0.0), step)
    kept = _velocity_error_weight(c)
    reference_rate = (reference_next_rad - reference_rad) / c.dt
    unsaturated = (
        target - float(c.theta_row_ahead @ z_now) + kept * (z_now[Z_OMEGA] - reference_rate)
    ) / c.theta_per_volt_ahead
    alpha = c.gains.command_smoothing
    unsaturated = alpha * voltage_prev_v + (1.0 - alpha) * unsaturated
    limit = c.gains.output_limit_v
    voltage = min(max(unsaturated, -limit), limit)
    return TransparencyState(z_hat, history[: m + 1]), TransparencyOutputs(
        voltage_v=float(voltage),
        disturbance_nm=float(z_now[Z_DIST]),
        velocity_rad_s=float(z_now[Z_OMEGA]),
    )


def _velocity_error_weight(c: TransparencyController) -> float:
    """``(1 − κ) a_ω``: the part of the inversion's velocity term given back [rad/(rad/s)]."""
    return (1.0 - c.gains.velocity_feedback) * float(c.theta_row_ahead[Z_OMEGA])


def linear_realization(
    c: TransparencyController,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(A_c, B_c, C_c, D_c)`` of the unsaturated controller (see :mod:`core.haptic_analysis`).

    ``ξ_k = A_c ξ_{k−1} + B_c v_k``, ``u_k = C_c ξ_{k−1} + D_c v_k``, ``ξ = [ẑ, u_{k−1}, …,
    u_{k−m−1}]`` (the DOB state and the delay line), ``v = [θ_h, i, u_{k−1}, δ_k, δ_{k+1|k}]``.
    Derived from the formulas of :func:`transparency_step`, not from running it (tests compare
    the two).
    """
    n, m = c.Ad.shape[0], c.delay_samples
    nx = n + m + 1
    width = nx + 5  # every quantity of the tick as a row over [ξ_{k−1}, v_k]
    history = np.zeros((m + 2, width))  # u_{k−1}, u_{k−2}, …, u_{k−m−2}
    history[0, nx + 2] = 1.0
    for j in range(1, m + 2):
        history[j, n + j - 1] = 1.0
    z_prev = np.zeros((n, width))
    z_prev[:, :n] = np.eye(n)
    y = np.zeros((2, width))
    y[0, nx], y[1, nx + 1] = 1.0, 1.0
    z_bar = (
        c.Ad @ z_prev
        + np.outer(c.voltage_early, history[m + 1])
        + np.outer(c.voltage_late, history[m])
    )
    z_hat = (np.eye(n) - c.gain @ c.C) @ z_bar + c.gain @ y
    z_now = c.predict_state @ z_hat + c.predict_voltages @ history[: m + 1]
    N, b_N, lam_N = c.horizon_samples, c.theta_per_volt_ahead, c.decay**c.horizon_samples
    g = -np.array(c.theta_row_ahead, dtype=float)
    g[Z_THETA] += lam_N
    kept = _velocity_error_weight(c)
    g[Z_OMEGA] += kept
    g /= b_N
    u = (g @ z_now).reshape(1, width)
    u[0, nx + 3] += (1.0 - N - lam_N) / b_N
    u[0, nx + 4] += N / b_N
    u[0, nx + 3] += kept / (c.dt * b_N)  # − kept · δ̇_k, δ̇_k = (δ_{k+1|k} − δ_k)/dt
    u[0, nx + 4] -= kept / (c.dt * b_N)
    alpha = c.gains.command_smoothing  # u_k = α u_{k−1} + (1 − α) u_inv
    u = (1.0 - alpha) * u
    u[0, nx + 2] += alpha
    xi = np.vstack([z_hat, history[: m + 1]])
    return xi[:, :nx], xi[:, nx:], u[:, :nx], u[:, nx:]
