"""Rider-torque observers (paper section 4.3, eq. 18-20): Luenberger and steady-state Kalman.

The rider torque ``τ_h`` is appended to the plant state as an unknown constant (``τ̇_h = 0``)
and estimated from the measured angle and current. The augmented model is *built from* the
plant matrices of :func:`core.handlebar.nominal_model` (eq. 12-13), never restated:

    X_o = [θ_h, i, θ̇_h, τ_h]      (the paper prints θ̂_h twice; the third is the velocity)
    U'  = [u, τ_sp]                measured y = [θ_h, i] = C_o X_o

    A_o = [[P A_n Pᵀ, P b_τ],      B_o = [[P B_n,{u,τ_sp}],      C_o = [[1, 0, 0, 0],
           [0,        0  ]]              [0             ]]             [0, 1, 0, 0]]

with ``P`` the permutation ``[θ̇_h, i, θ_h] → [θ_h, i, θ̇_h]`` and ``b_τ`` the rider-torque
column of ``B_n``. ``(A_o, B_o)`` is discretized exactly (ZOH) at the sample time: a rider torque
constant over the sample *is* the ``τ̇_h = 0`` model, so nothing is approximated.

Form: **current (filtered)**. The control loop needs the estimate at the same tick, from the
measurement of that tick, so each sample runs

    x̄   = Ad x̂⁻ + Bd [u⁻, τ_sp⁻]          (time update over the elapsed sample, eq. 18)
    x̂   = x̄ + M (y − C_o x̄)              (measurement update)

where ``u⁻`` is the voltage held over the elapsed sample and ``τ_sp⁻`` the friction over it,
decided from the encoder's motion up to this sample (see :mod:`core.friction`). The error obeys
``e⁺ = (I − M C_o) Ad e``, whose eigenvalues equal those of the predictor form ``Ad − L_o C_o``
of eq. (20) with ``L_o = Ad M`` (:attr:`TorqueObserver.predictor_gain`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from scipy import optimize, signal
from scipy.linalg import expm, solve_discrete_are

from core import friction as fr
from core.discretize import delay_split, delayed_hold, zoh
from core.handlebar import (
    U_FRICTION,
    U_RIDER,
    U_VOLTAGE,
    X_CURRENT,
    X_OMEGA,
    X_THETA,
    HandlebarParams,
)

# Indices into the observer state X_o = [θ_h, i, θ̇_h, τ_h] (paper's order, eq. 19).
O_THETA, O_CURRENT, O_OMEGA, O_TORQUE = 0, 1, 2, 3
_MEASURED = [O_THETA, O_CURRENT]
_UNMEASURED = [O_OMEGA, O_TORQUE]

ObserverKind = Literal["luenberger", "kalman"]


@dataclass(frozen=True)
class ObserverSpec:
    """Time-domain specification of the rider-torque estimate (paper: 0.2 s, < 5 %).

    Attributes
    ----------
    settling_time_s : float
        The torque estimate stays within ``settling_band`` of a rider-torque step after this
        time [s].
    overshoot : float
        Largest allowed overshoot of the torque estimate, as a fraction of the step.
    settling_band : float
        Band of the settling time, fraction of the step (0.02: the stricter 2 % band; a design
        that meets it meets the 5 % band with room to spare).
    overshoot_margin : float
        The dominant pair is designed for ``overshoot_margin · overshoot``: the four-pole
        discrete response peaks a little above the continuous second-order formula (5.01 % at
        exactly ζ(5 %)), and model error adds to it.
    settling_margin : float
        The dominant pair is designed to settle in ``settling_margin · settling_time_s`` (at
        least three samples): the spec is a bound, and a rider's 3 Hz input needs a faster
        estimate than one that just makes it (issue 13: 3 Hz, 5 N m sine, RMS error 3.0 N m
        designed at the bound, 0.9 at 0.3 of it; its noise 0.05 → 0.14 N m, bench). 0.23
        keeps the 100 Hz pair of the earlier design (σ 85 s⁻¹, which took ``T_d − dt``) now
        that the pair is placed by its lag at every rate (:func:`spec_to_poles`).
    """

    settling_time_s: float = 0.2
    overshoot: float = 0.05
    settling_band: float = 0.02
    overshoot_margin: float = 0.8
    settling_margin: float = 0.17

    def __post_init__(self) -> None:
        if not (math.isfinite(self.settling_time_s) and self.settling_time_s > 0.0):
            raise ValueError(f"settling_time_s must be positive, got {self.settling_time_s!r}")
        if not (math.isfinite(self.overshoot) and 0.0 < self.overshoot < 1.0):
            raise ValueError(f"overshoot must be in (0, 1), got {self.overshoot!r}")
        if not (math.isfinite(self.settling_band) and 0.0 < self.settling_band < 1.0):
            raise ValueError(f"settling_band must be in (0, 1), got {self.settling_band!r}")
        if not (math.isfinite(self.overshoot_margin) and 0.0 < self.overshoot_margin <= 1.0):
            raise ValueError(f"overshoot_margin must be in (0, 1], got {self.overshoot_margin!r}")
        if not (math.isfinite(self.settling_margin) and 0.0 < self.settling_margin <= 1.0):
            raise ValueError(f"settling_margin must be in (0, 1], got {self.settling_margin!r}")

    def design_settling_time_s(self, dt: float) -> float:
        """What the poles are placed for: ``settling_margin · T_s``, at least three samples
        (never more than ``T_s``)."""
        return min(self.settling_time_s, max(self.settling_margin * self.settling_time_s, 3 * dt))

    @property
    def damping_ratio(self) -> float:
        """``ζ = −ln M / sqrt(π² + ln² M)`` with ``M = overshoot_margin · overshoot``."""
        log_m = math.log(self.overshoot_margin * self.overshoot)
        return -log_m / math.sqrt(math.pi**2 + log_m**2)

    def decay_rate(self, dt: float) -> float:
        """``σ = ζ ω_n`` [1/s] of the continuous-time pair whose envelope
        ``e^{−σt} / sqrt(1 − ζ²)`` reaches ``settling_band`` at the design time ``T_d``
        (:meth:`design_settling_time_s`; ``dt`` only sets its three-sample floor)."""
        if self.settling_time_s <= 2.0 * dt:
            raise ValueError(
                f"settling_time_s = {self.settling_time_s:g} s is not above two samples "
                f"(dt = {dt:g} s)"
            )
        zeta = self.damping_ratio
        return math.log(1.0 / (self.settling_band * math.sqrt(1.0 - zeta**2))) / (
            self.design_settling_time_s(dt)
        )

    def lag_s(self, dt: float) -> float:
        """``L = 2ζ/ω_n = 2ζ²/σ`` [s]: how far the continuous-time observer with this pair
        lags a slow rider torque (``τ̂/τ = ω_n²/(s² + 2ζω_n s + ω_n²)``). The sampled
        design is placed to have exactly this lag at any rate (:func:`spec_to_poles`)."""
        return 2.0 * self.damping_ratio**2 / self.decay_rate(dt)


def _pair(zeta: float, sigma: float, dt: float) -> np.ndarray:
    """``[z₁, z̄₁]``, ``z₁ = e^{s₁ dt}``, ``s₁ = −σ + j σ sqrt(1 − ζ²)/ζ``."""
    z1 = np.exp(complex(-sigma, sigma * math.sqrt(1.0 - zeta**2) / zeta) * dt)
    return np.array([z1, np.conj(z1)], dtype=complex)


def _angle_innovation_gain(Ad: np.ndarray, pair: np.ndarray) -> np.ndarray:
    """Current-form gain ``M`` with the measured states deadbeat and velocity and torque
    corrected from the angle innovation, the error's other two poles at ``pair``
    (:func:`design_luenberger`, Notes)."""
    A_uu = Ad[np.ix_(_UNMEASURED, _UNMEASURED)]
    a_theta_u = Ad[np.ix_([O_THETA], _UNMEASURED)]
    m = signal.place_poles(A_uu.T, a_theta_u.T, pair).gain_matrix.T  # (2, 1)
    M = np.zeros((4, 2))
    M[O_THETA, 0] = 1.0
    M[O_CURRENT, 1] = 1.0
    M[_UNMEASURED, 0] = m[:, 0]
    return M


def torque_lag_s(
    plant: HandlebarParams, Ad: np.ndarray, gain: np.ndarray, dt: float, frequency_hz: float
) -> float:
    """How far ``τ̂_h`` lags the rider torque ``τ_h = cos 2πft`` [s], exactly: the sampled
    steady state of the continuous plant fed to the observer (noise- and friction-free).

    Notes
    -----
    ``X(jω) = (jω − A)⁻¹ b_τ`` is the plant's response, ``Y = C X`` its samples;
    ``x̂_k = F x̂_{k−1} + M y_k`` with ``F = (I − M C) Ad`` gives ``X̂ = (I − F e^{−jωT})⁻¹ M Y``;
    the lag is ``−arg X̂_τ / ω``, against the torque at the sample's own time.
    """
    A_o, _, C_o = augmented_model(plant)
    w = 2.0 * math.pi * frequency_hz
    x = np.linalg.solve(1j * w * np.eye(3) - A_o[:3, :3], A_o[:3, O_TORQUE])
    y = C_o[:, :3] @ x
    F = (np.eye(4) - gain @ C_o) @ Ad
    x_hat = np.linalg.solve(np.eye(4) - F * np.exp(-1j * w * dt), gain @ y)
    return float(-np.angle(x_hat[O_TORQUE]) / w)


def spec_to_poles(spec: ObserverSpec, dt: float, plant: HandlebarParams) -> np.ndarray:
    """Discrete error poles for ``spec``: the dominant pair, placed by its lag; two at 0.

    Parameters
    ----------
    spec : ObserverSpec
    dt : float
        Sample time ``T`` [s].
    plant : HandlebarParams
        The model the observer runs (the lag of a sampled design depends on it).

    Returns
    -------
    ndarray of complex, shape (4,)
        ``[z₁, z̄₁, 0, 0]``.

    Notes
    -----
    The pair has the spec's ``ζ`` (overshoot) and a decay ``σ`` chosen so that ``τ̂_h`` lags a
    slow rider torque by :meth:`ObserverSpec.lag_s` — the lag of the continuous-time design,
    a property of the spec alone — at this sample rate (a root of :func:`torque_lag_s` in
    ``σ``). The same ``s``-plane poles sampled at 100 Hz lag 1.2 ms less than at 1 kHz, and
    a pair that settles one sample earlier (the earlier rule) 3 ms less: either way a
    faster rate tracked a rider's 3 Hz input worse (issue 13 item 6). Where the lag cannot
    be reached (a spec near the sample rate), the fastest pair tried is used. The other two
    poles are real and as fast as a sampled observer can be: ``z = 0`` (deadbeat), one per
    measured state (multiplicity 2 = rank C, the most :func:`scipy.signal.place_poles`
    accepts).
    """
    _check_dt(dt)
    zeta = spec.damping_ratio
    target = spec.lag_s(dt)
    sigma_c = spec.decay_rate(dt)
    Ad, _ = zoh(*augmented_model(plant)[:2], dt)
    probe_hz = 0.02 / (2.0 * math.pi * target)  # phase 0.02 rad: the low-frequency lag

    def excess(sigma: float) -> float:
        gain = _angle_innovation_gain(Ad, _pair(zeta, sigma, dt))
        return torque_lag_s(plant, Ad, gain, dt, probe_hz) - target

    lo, hi = 0.25 * sigma_c, min(8.0 * sigma_c, 4.0 / dt)  # |z₁| ≥ e⁻⁴ at the fast end
    if excess(hi) > 0.0:
        sigma = hi  # the lag is out of reach at this rate: the fastest pair tried
    elif excess(lo) < 0.0:
        sigma = lo
    else:
        sigma = optimize.brentq(excess, lo, hi, xtol=1e-9 * sigma_c, rtol=1e-12)
    return np.concatenate([_pair(zeta, sigma, dt), [0.0, 0.0]]).astype(complex)


@dataclass(frozen=True, eq=False)
class TorqueObserver:
    """A designed rider-torque observer: model, gain and friction logic. Immutable.

    Attributes
    ----------
    kind : {"luenberger", "kalman"}
    plant : HandlebarParams
    dt : float
        Sample time [s].
    Ad, Bd : ndarray, shape (4, 4), (4, 2)
        Exact ZOH of the augmented model ``(A_o, B_o)``; inputs ``[u, τ_sp]``.
    C : ndarray, shape (2, 4)
        ``C_o`` of eq. (19).
    gain : ndarray, shape (4, 2)
        Current-form gain ``M`` (measurement update ``x̂ = x̄ + M (y − C x̄)``).
    poles : ndarray of complex, shape (4,)
        Designed discrete error poles ``eig((I − M C) Ad)``.
    friction : FrictionParams
        ``β_s`` and the direction detector's thresholds.
    structure : str
        How the gain was obtained (see :func:`design_luenberger`, :func:`design_kalman`).
    spec : ObserverSpec or None
        The specification the poles come from (None for explicit poles and Kalman).
    covariance : ndarray, shape (4, 4), or None
        Kalman only: the a-priori steady-state covariance ``P`` solving the DARE.
    process_noise, measurement_noise : ndarray or None
        Kalman only: discrete ``Q`` (4×4) and ``R`` (2×2).
    breakaway_clamp : bool
        On the sample the friction detector first sees motion after a stick, ``τ̂_h`` is
        kept at least at the edge the bar broke away at, on the side of the motion
        (:func:`observer_step`; Coulomb: the net torque just exceeded ``f₊`` or ``f₋``).
        The filtered estimate is then often still inside the band and has to catch up.
    stop_predictor : StopPredictor or None
        While the bar is stopped the reported ``τ̂_h`` continues the estimate's trend at the
        last encoder count, inside the friction band (:class:`core.friction.StopPredictor`);
        None: the filter's estimate is reported throughout.
    equilibrium_torque : tuple of float
        ``(c_i, c_sp)``: the rider torque that holds the bar still is ``c_i i + c_sp τ_sp``
        (from ``A_o``, ``B_o``: no acceleration at zero velocity).
    """

    kind: ObserverKind
    plant: HandlebarParams
    dt: float
    Ad: np.ndarray
    Bd: np.ndarray
    C: np.ndarray
    gain: np.ndarray
    poles: np.ndarray
    friction: fr.FrictionParams
    structure: str
    spec: ObserverSpec | None = None
    covariance: np.ndarray | None = field(default=None, repr=False)
    process_noise: np.ndarray | None = field(default=None, repr=False)
    measurement_noise: np.ndarray | None = field(default=None, repr=False)
    delay_s: float = 0.0
    delay_samples: int = 0
    voltage_early: np.ndarray = field(default_factory=lambda: np.zeros(4), repr=False)
    voltage_late: np.ndarray | None = field(default=None, repr=False)
    breakaway_clamp: bool = False
    equilibrium_torque: tuple[float, float] = (0.0, 0.0)
    stop_predictor: fr.StopPredictor | None = None

    @property
    def voltage_columns(self) -> tuple[np.ndarray, np.ndarray]:
        """``(b_early, b_late)``: the voltage input over a measurement interval is
        ``u_{k−m−2}`` for ``f dt`` then ``u_{k−m−1}`` (``d = m dt + f dt``, see
        :func:`with_delay`); without delay ``(0, Bd[:, 0])``."""
        late = self.Bd[:, 0] if self.voltage_late is None else self.voltage_late
        return self.voltage_early, late

    @property
    def predictor_gain(self) -> np.ndarray:
        """``L_o = Ad M``: the gain of the equivalent predictor form ``Ad − L_o C`` (eq. 20)."""
        return self.Ad @ self.gain


@dataclass(frozen=True, eq=False)
class ObserverState:
    """Observer state after a sample.

    Attributes
    ----------
    x_hat : ndarray, shape (4,)
        ``X̂_o = [θ̂_h, î, θ̂̇_h, τ̂_h]`` given the measurements up to this sample (rad, A,
        rad/s, N m). Read-only.
    friction : FrictionState
        Friction direction over the last sample and the encoder window (core.friction).
    """

    x_hat: np.ndarray
    friction: fr.FrictionState
    voltages_v: tuple[float, ...] = (0.0, 0.0)  # held voltages, oldest first (delay line)
    stop: fr.StopPredictorState | None = None  # the stop predictor's (None: it is off)

    def __post_init__(self) -> None:
        x = np.array(self.x_hat, dtype=float).reshape(4)
        x.flags.writeable = False
        object.__setattr__(self, "x_hat", x)


@dataclass(frozen=True)
class TorqueEstimate:
    """What an estimator says at one sample (SI units).

    Attributes
    ----------
    rider_torque_nm : float
        ``τ̂_h`` [N m], the centre of the interval the rider torque is known in.
    band_nm : float
        Half-width of that interval [N m]: ``β_s`` while the handlebar sticks (the friction
        torque is anywhere in ``[−β_s, β_s]``), 0 while it moves.
    stuck : bool
        The handlebar is taken as stuck at this sample.
    angle_rad, current_a, velocity_rad_s : float
        The estimator's ``θ̂_h``, ``î``, ``θ̂̇_h``.
    """

    rider_torque_nm: float
    band_nm: float
    stuck: bool
    angle_rad: float
    current_a: float
    velocity_rad_s: float


def _check_dt(dt: float) -> None:
    if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")


def augmented_model(plant: HandlebarParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous ``(A_o, B_o, C_o)`` of eq. (18)-(19), assembled from ``nominal_model``.

    Returns
    -------
    A_o : ndarray, shape (4, 4)
        State ``[θ_h, i, θ̇_h, τ_h]``, with ``τ̇_h = 0``.
    B_o : ndarray, shape (4, 2)
        Inputs ``[u, τ_sp]``.
    C_o : ndarray, shape (2, 4)
        Outputs ``[θ_h, i]``.
    """
    A_n, B_n = plant.nominal_matrices
    order = [X_THETA, X_CURRENT, X_OMEGA]  # X_n = [θ̇, i, θ] → X_o's first three
    A_o = np.zeros((4, 4))
    A_o[:3, :3] = A_n[np.ix_(order, order)]
    A_o[:3, O_TORQUE] = B_n[order, U_RIDER]  # τ_h enters as a state; τ̇_h = 0 (last row 0)
    B_o = np.zeros((4, 2))
    B_o[:3, :] = B_n[np.ix_(order, [U_VOLTAGE, U_FRICTION])]
    C_o = np.zeros((2, 4))
    C_o[0, O_THETA] = 1.0
    C_o[1, O_CURRENT] = 1.0
    return A_o, B_o, C_o


def equilibrium_torque(plant: HandlebarParams) -> tuple[float, float]:
    """``(c_i, c_sp)`` with ``τ_h = c_i i + c_sp τ_sp`` the rider torque that gives the
    handlebar no acceleration at rest (the velocity row of ``A_o``, ``B_o``)."""
    A_o, B_o, _ = augmented_model(plant)
    per_torque = A_o[O_OMEGA, O_TORQUE]
    return (
        float(-A_o[O_OMEGA, O_CURRENT] / per_torque),
        float(-B_o[O_OMEGA, 1] / per_torque),
    )


def _dry_friction_dominates(
    plant: HandlebarParams, friction: fr.FrictionParams, requested: bool | None
) -> bool:
    """The default of the breakaway clamp and of the stop predictor: on when the dry
    friction exceeds the viscous torque the direction detector cannot see
    (``min(f₊, f₋) > β' ω_on``); ``requested`` overrides."""
    if requested is not None:
        return bool(requested)
    return min(friction.friction_nm) > plant.beta_eq_prime * friction.omega_on_rad_s


def _stop_predictor(
    plant: HandlebarParams, friction: fr.FrictionParams, requested: bool | None
) -> fr.StopPredictor | None:
    return fr.StopPredictor() if _dry_friction_dominates(plant, friction, requested) else None


def _check_poles(poles: np.ndarray, n: int) -> np.ndarray:
    poles = np.asarray(poles, dtype=complex).reshape(-1)
    if poles.size != n:
        raise ValueError(f"expected {n} poles, got {poles.size}")
    if not np.all(np.isfinite(poles)) or np.any(np.abs(poles) >= 1.0):
        raise ValueError(f"discrete observer poles must lie inside the unit circle, got {poles}")
    if not np.allclose(np.sort_complex(poles), np.sort_complex(np.conj(poles)), atol=1e-12):
        raise ValueError(f"complex poles must come in conjugate pairs, got {poles}")
    for z in poles:
        repeats = int(np.sum(np.abs(poles - z) < 1e-9))
        if repeats > 2:
            raise ValueError(
                f"pole {z:.6g} is repeated {repeats} times; with two measurements (rank C = 2) "
                "pole placement can repeat a pole at most twice: spread them slightly"
            )
    return poles


def _default_friction(plant: HandlebarParams, friction: fr.FrictionParams | None):
    if friction is None:
        return fr.FrictionParams(beta_s=plant.beta_s)
    if not math.isclose(friction.beta_s, plant.beta_s, rel_tol=1e-12, abs_tol=1e-15):
        raise ValueError(
            f"friction.beta_s = {friction.beta_s!r} differs from plant.beta_s = {plant.beta_s!r}"
        )
    return friction


def design_luenberger(
    plant: HandlebarParams,
    dt: float,
    spec: ObserverSpec | None = None,
    poles: np.ndarray | None = None,
    *,
    friction: fr.FrictionParams | None = None,
    breakaway_clamp: bool | None = None,
    predict_while_stopped: bool | None = None,
) -> TorqueObserver:
    """Luenberger observer of eq. (18)-(20), poles placed in discrete time.

    Parameters
    ----------
    plant : HandlebarParams
    dt : float
        Sample time [s].
    spec : ObserverSpec, optional
        Settling time and overshoot (default: the paper's 0.2 s, < 5 %). Ignored if ``poles``.
    poles : array_like of complex, optional
        Explicit discrete poles: two (the dominant pair; the other two are put at 0 as for a
        spec) or four (placed as given with :func:`scipy.signal.place_poles`).
    friction : FrictionParams, optional
        Direction-detector thresholds (default: ``FrictionParams(plant.beta_s)``).
    breakaway_clamp : bool, optional
        See :attr:`TorqueObserver.breakaway_clamp`. Default: on when the dry friction
        exceeds the viscous torque the detector cannot see (``min(f₊, f₋) > β' ω_on``): only
        then does "stuck, then moving" say where the rider torque is (with no dry friction a
        bar the detector calls still may be turning slowly under a viscous torque).
    predict_while_stopped : bool, optional
        Report the :class:`core.friction.StopPredictor`'s estimate while the bar is stopped
        (:attr:`TorqueObserver.stop_predictor`). Default: on under the same condition as
        ``breakaway_clamp`` (without dry friction a stopped bar has no band to predict in).

    Returns
    -------
    TorqueObserver

    Notes
    -----
    With two measurements the gain ``M`` (4×2) has eight entries for four poles; the freedom
    is resolved by structure when the measured states' poles are at 0 (spec, or two explicit
    poles): ``M = [[1, 0], [0, 1], [m_ω, 0], [m_τ, 0]]`` — the measured angle and current are
    taken as measured, and the velocity and torque are corrected from the *angle* innovation
    only. Then ``e = [0, 0, e_u]`` after each update and
    ``e_u⁺ = (Ad_uu − m Ad_θu) e_u`` with ``u = [θ̇_h, τ_h]``: a single-output placement
    with a unique ``m``. Why the angle only: ``θ̇ = ω`` is exact kinematics, whereas reading the
    velocity from the current's back-EMF leans on ``R`` and ``k_e``; and it halves the noise of
    ``τ̂_h`` compared with letting ``place_poles`` pick the eigenvectors of the full problem.
    Four explicit poles go to ``place_poles`` on the pair ``(Ad, C Ad)`` (current form).
    """
    _check_dt(dt)
    friction = _default_friction(plant, friction)
    A_o, B_o, C_o = augmented_model(plant)
    Ad, Bd = zoh(A_o, B_o, dt)  # eq. 18, exact for held u, τ_sp and a constant τ_h
    if poles is None or np.asarray(poles).size == 2:
        if poles is None:
            spec = spec if spec is not None else ObserverSpec()
            pair = spec_to_poles(spec, dt, plant)[:2]
        else:
            spec = None
            pair = _check_poles(poles, 2)
        designed = _check_poles(np.concatenate([pair, [0.0, 0.0]]), 4)
        M = _angle_innovation_gain(Ad, pair)
        structure = "measured states deadbeat; velocity and torque from the angle innovation"
    else:
        spec = None
        designed = _check_poles(poles, 4)
        M = signal.place_poles(Ad.T, (C_o @ Ad).T, designed).gain_matrix.T
        structure = "scipy.signal.place_poles (YT) on (Ad, C Ad)"
    return TorqueObserver(
        kind="luenberger",
        plant=plant,
        dt=float(dt),
        Ad=Ad,
        Bd=Bd,
        C=C_o,
        gain=M,
        poles=np.sort_complex(designed),
        friction=friction,
        structure=structure,
        spec=spec,
        breakaway_clamp=_dry_friction_dominates(plant, friction, breakaway_clamp),
        equilibrium_torque=equilibrium_torque(plant),
        stop_predictor=_stop_predictor(plant, friction, predict_while_stopped),
    )


def measurement_noise_std(
    encoder_counts_per_rev: float, current_noise_std_a: float, current_resolution_a: float
) -> tuple[float, float]:
    """Standard deviations of the angle and current measurements from the sensor constants.

    Returns
    -------
    angle_std_rad, current_std_a : float
        ``q/√12`` with ``q = 2π/counts`` (uniform quantization error), and
        ``sqrt(σ_i² + r_i²/12)`` (white noise plus the sensor's own quantum ``r_i``).
    """
    if not (encoder_counts_per_rev > 0 and current_noise_std_a >= 0 and current_resolution_a >= 0):
        raise ValueError("sensor constants must be positive (counts) and non-negative (noise)")
    q = 2.0 * math.pi / encoder_counts_per_rev
    return q / math.sqrt(12.0), math.sqrt(current_noise_std_a**2 + current_resolution_a**2 / 12.0)


def _discrete_process_noise(A: np.ndarray, G: np.ndarray, Qc: np.ndarray, dt: float) -> np.ndarray:
    """``Q_d = ∫₀ᵀ e^{Aτ} G Q_c Gᵀ e^{Aᵀτ} dτ`` exactly (Van Loan's block exponential)."""
    n = A.shape[0]
    blk = np.zeros((2 * n, 2 * n))
    blk[:n, :n] = -A
    blk[:n, n:] = G @ Qc @ G.T
    blk[n:, n:] = A.T
    E = expm(blk * dt)
    Q = E[n:, n:].T @ E[:n, n:]
    return 0.5 * (Q + Q.T)


def design_kalman(
    plant: HandlebarParams,
    dt: float,
    *,
    angle_noise_std_rad: float,
    current_noise_std_a: float,
    torque_random_walk_nm_per_sqrt_s: float,
    velocity_random_walk_rad_per_s_sqrt_s: float = 0.0,
    friction: fr.FrictionParams | None = None,
    breakaway_clamp: bool | None = None,
    predict_while_stopped: bool | None = None,
) -> TorqueObserver:
    """Steady-state Kalman filter on the same augmented model (the step beyond the paper).

    Parameters
    ----------
    plant : HandlebarParams
    dt : float
        Sample time [s].
    angle_noise_std_rad, current_noise_std_a : float
        Measurement noise std (see :func:`measurement_noise_std`), > 0.
    torque_random_walk_nm_per_sqrt_s : float
        Intensity ``q_τ`` of the rider-torque random walk ``τ̇_h = w``, ``E[w w] = q_τ² δ``
        [N m/√s], > 0: the larger, the faster and noisier the estimate.
    velocity_random_walk_rad_per_s_sqrt_s : float
        Optional white acceleration noise on ``θ̇_h`` [rad/s/√s] for unmodelled torques.
    friction : FrictionParams, optional
    breakaway_clamp, predict_while_stopped : bool, optional
        As :func:`design_luenberger`'s.

    Returns
    -------
    TorqueObserver
        ``kind="kalman"``, ``covariance`` the a-priori ``P``.

    Notes
    -----
    ``P = Ad P Adᵀ − Ad P Cᵀ (C P Cᵀ + R)⁻¹ C P Adᵀ + Q`` (DARE,
    :func:`scipy.linalg.solve_discrete_are`), ``Q`` the exact discretization of the continuous
    noise, ``R = diag(σ_θ², σ_i²)``. Current-form gain ``M = P Cᵀ (C P Cᵀ + R)⁻¹``.
    """
    _check_dt(dt)
    for name, value, strict in (
        ("angle_noise_std_rad", angle_noise_std_rad, True),
        ("current_noise_std_a", current_noise_std_a, True),
        ("torque_random_walk_nm_per_sqrt_s", torque_random_walk_nm_per_sqrt_s, True),
        ("velocity_random_walk_rad_per_s_sqrt_s", velocity_random_walk_rad_per_s_sqrt_s, False),
    ):
        if not (math.isfinite(value) and (value > 0.0 if strict else value >= 0.0)):
            raise ValueError(
                f"{name} must be {'positive' if strict else 'non-negative'}, got {value!r}"
            )
    friction = _default_friction(plant, friction)
    A_o, B_o, C_o = augmented_model(plant)
    Ad, Bd = zoh(A_o, B_o, dt)
    Qc = np.diag([velocity_random_walk_rad_per_s_sqrt_s**2, torque_random_walk_nm_per_sqrt_s**2])
    G = np.zeros((4, 2))
    G[O_OMEGA, 0] = 1.0
    G[O_TORQUE, 1] = 1.0
    Q = _discrete_process_noise(A_o, G, Qc, dt)
    R = np.diag([angle_noise_std_rad**2, current_noise_std_a**2])
    P = solve_discrete_are(Ad.T, C_o.T, Q, R)  # filter DARE = control DARE of the dual
    P = 0.5 * (P + P.T)
    M = P @ C_o.T @ np.linalg.inv(C_o @ P @ C_o.T + R)
    poles = np.linalg.eigvals((np.eye(4) - M @ C_o) @ Ad)
    return TorqueObserver(
        kind="kalman",
        plant=plant,
        dt=float(dt),
        Ad=Ad,
        Bd=Bd,
        C=C_o,
        gain=M,
        poles=np.sort_complex(poles.astype(complex)),
        friction=friction,
        structure="steady-state Kalman gain from the DARE",
        covariance=P,
        process_noise=Q,
        measurement_noise=R,
        breakaway_clamp=_dry_friction_dominates(plant, friction, breakaway_clamp),
        equilibrium_torque=equilibrium_torque(plant),
        stop_predictor=_stop_predictor(plant, friction, predict_while_stopped),
    )


def with_delay(obs: TorqueObserver, delay_s: float) -> TorqueObserver:
    """The observer for angle and current measured ``d`` late (command→measurement delay).

    Delay-aware design, exact: on the measurement's clock the plant is driven by the voltage
    delayed by ``d`` (and the rider torque too: the estimate is ``τ_h(t − d)``, as late as
    the data). With ``d = m dt + f dt`` the delayed held voltage changes inside the sample,
    so its column of ``Bd`` splits into ``Φ((1−f)dt) Γ(f dt)`` for ``u_{k−m−2}`` and
    ``Γ((1−f)dt)`` for ``u_{k−m−1}`` (exact fractional-delay ZOH). The gain and the error
    poles are the undelayed design's: the delay only moves the known input.
    """
    if not (math.isfinite(delay_s) and 0.0 <= delay_s <= 0.1):
        raise ValueError(f"delay_s must be in [0, 0.1] s, got {delay_s!r}")
    whole, frac = delay_split(delay_s, obs.dt)
    A_o, B_o, _ = augmented_model(obs.plant)
    b_early, b_late = delayed_hold(A_o, B_o, obs.dt, frac)
    early, late = b_early[:, 0], b_late[:, 0]
    return replace(
        obs, delay_s=float(delay_s), delay_samples=whole, voltage_early=early, voltage_late=late
    )


def error_poles(obs: TorqueObserver) -> np.ndarray:
    """Eigenvalues of the error dynamics ``(I − M C) Ad`` (= ``eig(Ad − L_o C)``), sorted."""
    F = (np.eye(4) - obs.gain @ obs.C) @ obs.Ad
    return np.sort_complex(np.linalg.eigvals(F).astype(complex))


def observer_initial_state(
    obs: TorqueObserver, angle_rad: float, current_a: float, torque_nm: float = 0.0
) -> ObserverState:
    """At rest on the first measurement: ``X̂_o = [θ_h, i, 0, τ_h0]``, friction direction stuck.

    The first measurement then goes through :func:`observer_step` like every other one, with
    the voltage held before it (0 at start-up). ``torque_nm`` carries a previous estimate over
    when a new design is swapped in.
    """
    predictor = obs.stop_predictor
    return ObserverState(
        x_hat=np.array([angle_rad, current_a, 0.0, torque_nm], dtype=float),
        friction=fr.friction_initial_state(obs.friction, angle_rad),
        voltages_v=(0.0,) * (obs.delay_samples + 2),
        stop=None
        if predictor is None
        else fr.stop_predictor_initial_state(predictor, angle_rad, torque_nm, obs.dt),
    )


def observer_step(
    obs: TorqueObserver, s: ObserverState, voltage_v: float, angle_rad: float, current_a: float
) -> tuple[ObserverState, TorqueEstimate]:
    """One sample: friction direction, time update over the elapsed sample, measurement update.

    Parameters
    ----------
    obs : TorqueObserver
    s : ObserverState
        State after the previous sample.
    voltage_v : float
        Voltage ``u`` held over the elapsed sample (the command sent at the previous tick) [V].
    angle_rad, current_a : float
        Measurements at this sample.

    Returns
    -------
    ObserverState, TorqueEstimate

    Notes
    -----
    The encoder's own motion up to this sample decides the friction direction ``d`` over the
    elapsed sample (window, deadband and hysteresis: :func:`core.friction.friction_step`);
    ``x̄ = Ad x̂⁻ + Bd [u, β_s d]`` (eq. 18, with ``τ_sp = β_s sign θ̇_h`` of eq. 11, 0 while
    stuck); ``x̂ = x̄ + M([θ_h, i] − C x̄)``. The direction never depends on the observer's own
    velocity, so the friction input cannot feed back into its own switching (the chattering
    of the paper's Fig. 5). With ``obs.breakaway_clamp``, on the first moving sample after a
    stick the torque state is kept at least at the rider torque that holds the bar against
    the edge it broke away at, ``c_i i + c_sp τ_sp``, on the side of the motion. Non-finite
    inputs give non-finite estimates (the caller re-initializes); nothing raises per tick.
    """
    friction, out = fr.friction_step(obs.friction, s.friction, angle_rad, obs.dt)
    voltages = (*s.voltages_v[1:], float(voltage_v))  # delay line: u_{k-m-2} ... u_{k-1}
    early, late = obs.voltage_columns
    x_bar = (
        obs.Ad @ s.x_hat
        + early * voltages[0]
        + late * voltages[1]
        + obs.Bd[:, 1] * out.tau_sp_nm  # eq. 18
    )
    innovation = np.array([angle_rad, current_a]) - obs.C @ x_bar
    x_hat = x_bar + obs.gain @ innovation
    if obs.breakaway_clamp and not out.stuck and s.friction.direction == fr.STUCK:
        # Coulomb: breaking away, the rider torque is at least the one that holds the bar
        # against the band's edge in the direction of motion (τ_sp is that edge now)
        c_i, c_sp = obs.equilibrium_torque
        edge = c_i * x_hat[O_CURRENT] + c_sp * out.tau_sp_nm
        if friction.direction > 0:
            x_hat[O_TORQUE] = max(x_hat[O_TORQUE], edge)
        else:
            x_hat[O_TORQUE] = min(x_hat[O_TORQUE], edge)
    reported, stop = float(x_hat[O_TORQUE]), s.stop
    if obs.stop_predictor is not None and stop is not None:
        c_i, c_sp = obs.equilibrium_torque
        pos, neg = obs.friction.friction_nm
        stop, reported = fr.stop_predictor_step(
            obs.stop_predictor,
            stop,
            count_rad=obs.friction.count_rad,
            angle_rad=angle_rad,
            filtered_nm=reported,
            centre_nm=c_i * x_hat[O_CURRENT] + c_sp * 0.5 * (pos - neg),
            half_band_nm=abs(c_sp) * 0.5 * (pos + neg),
            stuck=out.stuck,
            voltage_v=voltage_v,
            dt=obs.dt,
        )
    estimate = TorqueEstimate(
        rider_torque_nm=reported,
        band_nm=out.band_nm,
        stuck=out.stuck,
        angle_rad=float(x_hat[O_THETA]),
        current_a=float(x_hat[O_CURRENT]),
        velocity_rad_s=float(x_hat[O_OMEGA]),
    )
    return ObserverState(x_hat=x_hat, friction=friction, voltages_v=voltages, stop=stop), estimate


def observer_replay(
    obs: TorqueObserver,
    voltage_v: np.ndarray,
    angle_rad: np.ndarray,
    current_a: np.ndarray,
) -> dict[str, np.ndarray]:
    """Run the online observer over a record, exactly as the live loop does.

    Parameters
    ----------
    voltage_v : array_like, shape (n,)
        RUN.csv convention: ``voltage_v[k]`` is commanded at sample ``k`` and held until
        ``k + 1``. Sample ``k``'s update therefore uses ``voltage_v[k - 1]``, and 0 for the
        first sample, as the live loop does at start-up.
    angle_rad, current_a : array_like, shape (n,)
        Measurements.

    Returns
    -------
    dict of ndarray, shape (n,)
        ``rider_torque_nm``, ``band_nm``, ``stuck`` (bool), ``angle_rad``, ``current_a``,
        ``velocity_rad_s``: the :class:`TorqueEstimate` fields per sample, starting from
        :func:`observer_initial_state` on the first measurement.
    """
    u = np.asarray(voltage_v, dtype=float)
    th = np.asarray(angle_rad, dtype=float)
    cur = np.asarray(current_a, dtype=float)
    if not (u.ndim == th.ndim == cur.ndim == 1 and u.size == th.size == cur.size > 0):
        raise ValueError("voltage, angle and current must be non-empty 1-D arrays of one length")
    names = ("rider_torque_nm", "band_nm", "stuck", "angle_rad", "current_a", "velocity_rad_s")
    out = {name: np.empty(th.size) for name in names}
    u_held = np.concatenate([[0.0], u[:-1]])  # voltage over the sample ending at k
    s = observer_initial_state(obs, th[0], cur[0])
    for k in range(th.size):
        s, est = observer_step(obs, s, u_held[k], th[k], cur[k])
        for name in names:
            out[name][k] = getattr(est, name)
    out["stuck"] = out["stuck"].astype(bool)
    return out


def response_metrics(
    time_s: np.ndarray, response: np.ndarray, final: float, band: float = 0.05
) -> tuple[float, float]:
    """Settling time and overshoot of a step response.

    Parameters
    ----------
    time_s : array_like
        Time since the step [s].
    response : array_like
        The response; starts at 0, should settle at ``final`` (≠ 0).
    band : float
        Settling band, fraction of ``|final|``.

    Returns
    -------
    settling_time_s : float
        Time of the first sample after which ``|response − final| ≤ band·|final|`` for good
        (``inf`` if the last sample is outside the band).
    overshoot : float
        ``max(0, max(sign(final)·(response − final)) / |final|)``.
    """
    t = np.asarray(time_s, dtype=float)
    y = np.asarray(response, dtype=float)
    outside = np.nonzero(np.abs(y - final) > band * abs(final))[0]
    if outside.size == 0:
        settling = float(t[0])
    elif outside[-1] == y.size - 1:
        settling = math.inf
    else:
        settling = float(t[outside[-1] + 1])
    overshoot = max(0.0, float(np.max(np.sign(final) * (y - final))) / abs(final))
    return settling, overshoot
