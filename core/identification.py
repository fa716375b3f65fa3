"""Identification of ``p = [J_eq, β'_eq, β_s]`` (paper section 4.2, eq. 7-9) and validation.

Three estimators share one data set (a voltage-driven run, rider hands off):

``adaptive``
    The paper's adaptive gradient (eq. 9) on the linear regression of eq. (8), run over the
    recorded samples (normalized, projected; :func:`adaptive_step`).
``lsq``
    Batch least squares on the same regression, with standard errors (:func:`lsq_fit`).
``output-error``
    Simulate the plant with stick-slip friction from the recorded voltage and fit the
    measured *angle* (no differentiation), :func:`output_error_fit`.

The regression (eq. 7-8)
------------------------
``J_eq θ̈_h + β'_eq θ̇_h + β_s sign(θ̇_h) = τ_ref``, ``τ_ref = (N_1 k_t / R) u``, i.e.
``Φ p = τ_ref`` with ``Φ = [θ̈_h, θ̇_h, sign(θ̇_h)]``. Paper slips, and what we do:

* eq. (8) and (9) print ``k_t/R u`` without ``N_1``; eq. (7) and the definition of
  ``τ_ref`` have it. We use ``N_1 k_t / R`` (dimensionally the handlebar torque).
* eq. (9) prints ``ṗ = −K Φᵀ (τ_ref − Φ p)``. For ``C_f = ½ (τ_ref − Φ p)²``,
  ``∂C_f/∂p = −Φᵀ (τ_ref − Φ p)``, so descent is ``ṗ = +K Φᵀ (τ_ref − Φ p)``; the printed
  sign is gradient *ascent* and diverges (``tests/test_identification.py`` shows it).
* eq. (7) neglects the inductance. With ``L/R = 1 ms`` against ``J_eq/β_eq ≈ 3.6 ms`` this
  biases ``J_eq`` by ``+β_eq L/R`` (+28 % with Table 1 and config/rig.toml). ``L`` is a known
  rig constant, so by default (``include_inductance=True``) the regression keeps it exactly:
  eliminating ``i`` from eq. (6) gives
  ``J θ̈ + β' θ̇ + β_s sgn = N_1 k_t/R · F_e u + (N_1² k_t k_e / R) (1 − F_e) θ̇`` with
  ``F_e = 1/(1 + s L/R)``: the same ``Φ`` and ``p``, a corrected target. ``L → 0`` gives
  eq. (7) back.

Derivatives and delays: every signal is passed through the same state-variable filter
``H(s) = ω_c²/(s² + 2ζω_c s + ω_c²)`` (:mod:`core.derivatives`), so the filtered equation
holds with the filter's delay on both sides. ``u`` is held by the drive, so its filter is the
exact ZOH one; ``θ_h`` and ``sign(θ̇_h)`` are samples, so theirs is the triangle-hold one
(the ZOH staircase of a sampled signal lags by ``dt/2``, which would bias ``J_eq`` by
``−β'_eq dt/2``, more than ``J_eq`` itself at 100 Hz).

Sign and stiction: ``sign(θ̇_h)`` comes from a central-difference velocity with a deadband of
one encoder count per two samples (a count of jitter is not motion; the central difference
is centred on the sample, so it adds no delay; online this costs one sample of latency). While
the bar is stuck (inside the deadband) the dry friction is *static*: it equals the drive
torque, not ``β_s sign``. Masking both sides with the moving indicator ``m`` keeps the
equation exact: ``J θ̈ + β' θ̇ + β_s sgn(θ̇) m = m τ_ref`` (stuck, ``θ̇ = θ̈ = 0`` and both
sides vanish).

What 100 Hz data can determine: ``β'_eq`` and ``β_s`` to a fraction of a per cent, by every
method. ``J_eq`` is weakly excited: ``J_eq/β'_eq ≈ 3 ms`` is shorter than the 10 ms sample and
the inertial torque is ~4 % of the viscous one at the chirp's 2 Hz. The regression methods
cannot resolve it (their inter-sample error at the friction events biases it by 10-18 %);
the output-error fit can when its model is the rig's, which a residual at the encoder's noise
floor confirms and a larger one refutes. Each result carries a ``well_determined`` flag per
parameter (:func:`well_determined`, :data:`MODEL_ADEQUACY_LIMIT`); docs/identification.md
has the figures.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
from scipy import optimize, signal

from core.derivatives import design_svf, filter_signal, triangle_hold
from core.discretize import delay_split, delayed_hold, zoh
from core.handlebar import HandlebarParams, MotorConstants, nominal_model

PARAMETER_NAMES = ("J_eq", "beta_eq_prime", "beta_s")
PARAMETER_UNITS = ("kg m²", "N m s/rad", "N m")
METHODS = ("adaptive", "lsq", "output-error")
DEFAULT_METHOD = "output-error"

# A parameter is well determined when its error budget is below 2 % of its value (the accuracy
# the identification is asked to deliver):
#     |self-check bias| + 2 standard errors + |unconverged change|  <  2 % |p_j|
#   * the standard error covers noise (Newey-West: the residuals are correlated);
#   * the self-check bias (:func:`self_check`: the method rerun on data simulated from its own
#     estimate, same voltage, same encoder quantum) covers the method's approximations. The
#     standard error alone assumes the equation is exact; it is not for the filtered
#     regression at 100 Hz, whose inter-sample error at every friction event biases J_eq by
#     10-15 % while its standard error says 0.5 %. The self-check exposes that;
#   * the unconverged change (adaptive law: the move over its last pass; output error: nan if
#     the optimizer did not converge) covers an iteration stopped early.
WELL_DETERMINED_REL_ERROR = 0.02
# The self-check cannot see a rig that differs from the model (a measurement delay, another
# friction law): it simulates the model. What can: the output-error residual against the
# encoder's own noise floor q/√12. With the model right it is ~1 (measured 0.99 on the
# simulated rig); a one-sample angle delay gives 4.6. Above this ratio no parameter is
# reported well determined, whatever the method.
MODEL_ADEQUACY_LIMIT = 3.0
MODEL_MISMATCH_REL_STD = 1e-3
"""A floor on every reported σ of ``J_eq, β'_eq, β_s, f±`` (relative, 1 σ, in quadrature):
how closely the model reproduces a rig integrated apart from it. Measured by
bench/bench_identification.py's Monte Carlo against core.rig_sim: output-error's β_s scatters
by 0.08 % over noise seeds and encoder phases whatever the excitation, where on a strongly
excited run (the 12 V clipped chirp) its curvature σ and self-check give 0.02 %: the truth
was within 3 σ in 21 % of the repeats. Neither the Newey-West σ nor the self-check (which
simulates with the model itself) can see this."""


# ----------------------------------------------------------------------------- inputs


ParamVector = Sequence[float] | np.ndarray  # p = [J_eq, β'_eq, β_s, ...]


class SampledRun(Protocol):
    """What a run must provide (``backend.runio.RunData`` does).

    ``voltage_v[k]`` held over ``[t_k, t_k + 1/rate_hz)``; ``angle_rad[k]``, ``current_a[k]``
    measured at ``t_k``. Uniform sampling at ``rate_hz``. Members are read-only (properties), so
    frozen dataclasses and NamedTuples satisfy it.
    """

    @property
    def time_s(self) -> np.ndarray: ...
    @property
    def voltage_v(self) -> np.ndarray: ...
    @property
    def angle_rad(self) -> np.ndarray: ...
    @property
    def current_a(self) -> np.ndarray: ...
    @property
    def rate_hz(self) -> float: ...


def _arrays(run: SampledRun) -> tuple[np.ndarray, np.ndarray, float]:
    u = np.asarray(run.voltage_v, dtype=float)
    theta = np.asarray(run.angle_rad, dtype=float)
    if u.ndim != 1 or u.shape != theta.shape:
        raise ValueError("voltage_v and angle_rad must be 1-D arrays of one length")
    if u.size < 10:
        raise ValueError(f"a run needs at least 10 samples, got {u.size}")
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(theta))):
        raise ValueError("voltage_v and angle_rad must be finite")
    rate = float(run.rate_hz)
    if not (math.isfinite(rate) and rate > 0.0):
        raise ValueError(f"rate_hz must be positive, got {rate!r}")
    return u, theta, 1.0 / rate


# -------------------------------------------------------------------------- regression


@dataclass(frozen=True)
class RegressorOptions:
    """How the regression of eq. (8) is built from a run.

    Attributes
    ----------
    cutoff_hz : float or None
        SVF natural frequency [Hz]; ``None``: ``rate_hz / 50`` (2 Hz at 100 Hz). The filter
        acts on both sides, so it need not pass the excitation band; lower is less noise and
        less inter-sample error (``∝ (ω_c dt)²``), higher weighs the inertia more.
    zeta : float
        SVF damping ratio.
    velocity_deadband_rad_s : float or None
        ``|θ̇| ≤`` this counts as stuck; ``None``: one angle quantum over two samples,
        ``q / (2 dt)``, with ``q`` the smallest non-zero angle step in the run.
    include_inductance : bool
        Keep the motor inductance in the target (see module docstring); ``False`` is the
        paper's eq. (7) exactly.
    settle_s : float or None
        Samples before this time are dropped (filter start-up); ``None``: ``6/(ζω_c)``.
    delay_s : float
        Command→measurement delay [s]: the voltage is delayed by it (sub-sample exact, the
        held voltage changing inside the sample) before it enters the target.
    asymmetric_friction : bool
        Add the column ``H[m]`` (moving indicator): dry friction ``β_s sgn + Δ_s`` while
        moving, i.e. ``f₊ = β_s + Δ_s``, ``f₋ = β_s − Δ_s`` (a constant torque offset is the
        same thing while moving, and while stuck too: it only shifts the static band).
    exclude : ndarray of bool or None
        Samples to leave out of the fit (saturated drive), by sample index.
    """

    cutoff_hz: float | None = None
    zeta: float = 0.7071
    velocity_deadband_rad_s: float | None = None
    include_inductance: bool = True
    settle_s: float | None = None
    delay_s: float = 0.0
    asymmetric_friction: bool = True
    exclude: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class Regressor:
    """Filtered regression ``phi @ p ≈ tau_ref`` on the kept samples.

    Attributes
    ----------
    time_s : ndarray, shape (n,)
        Times of the kept samples [s] (``k dt``).
    phi : ndarray, shape (n, 3) or (n, 4)
        ``H[θ̈_h], H[θ̇_h], H[sign(θ̇_h) m]`` [rad/s², rad/s, 1], and ``H[m]`` with
        asymmetric friction.
    tau_ref : ndarray, shape (n,)
        Filtered target torque [N m].
    moving_fraction : float
        Share of all samples outside the velocity deadband.
    cutoff_hz, velocity_deadband_rad_s, dt : float
        The values used.
    """

    time_s: np.ndarray
    phi: np.ndarray
    tau_ref: np.ndarray
    moving_fraction: float
    cutoff_hz: float
    velocity_deadband_rad_s: float
    dt: float


def angle_quantum(theta: np.ndarray) -> float:
    """Smallest non-zero step between consecutive angles [rad] (the encoder count, if any)."""
    steps = np.abs(np.diff(np.asarray(theta, dtype=float)))
    steps = steps[steps > 0.0]
    return float(steps.min()) if steps.size else 0.0


SIGN_HALF_BASELINE_S = 0.01
"""Half-width of the centred difference giving ``sign(θ̇_h)``: one sample at 100 Hz, more at
higher rates so that one encoder count of jitter stays a small velocity."""


def _central_velocity(theta: np.ndarray, dt: float, half: int) -> np.ndarray:
    """``(θ_{k+h} − θ_{k−h}) / (2 h dt)``, one-sided (shorter) at the ends: centred, no lag."""
    n = theta.size
    idx = np.arange(n)
    hi = np.minimum(idx + half, n - 1)
    lo = np.maximum(idx - half, 0)
    return (theta[hi] - theta[lo]) / ((hi - lo) * dt)


def _lfilter_ss(Ad: np.ndarray, b_prev: np.ndarray, b_now: np.ndarray, y: np.ndarray) -> np.ndarray:
    """First state of ``x_k = Ad x_{k-1} + b_prev y_{k-1} + b_now y_k`` from rest at zero."""
    n = Ad.shape[0]
    B = (Ad @ b_now + b_prev).reshape(n, 1)
    C = np.eye(n)[:1]
    num, den = signal.ss2tf(Ad, B, C, b_now[:1].reshape(1, 1))
    return signal.lfilter(num[0], den, y)


def _delayed_zoh_filter(
    A: np.ndarray, B: np.ndarray, dt: float, u: np.ndarray, m_held: np.ndarray, delay_s: float
) -> np.ndarray:
    """First state of ``ẋ = A x + B (m̄ u)(t − d)``, sampled, the input held per sample.

    With ``d = m dt + f dt``: over the sample ``[t_k, t_{k+1})`` the delayed input is
    ``v_{k−m−1}`` for ``f dt``, then ``v_{k−m}``, so
    ``x_{k+1} = Φ(dt) x_k + Φ((1−f)dt) Γ(f dt) v_{k−m−1} + Γ((1−f)dt) v_{k−m}``: exact.
    The moving mask ``m̄`` stays on the measurement's clock (it is the measured motion).
    """
    if not (math.isfinite(delay_s) and delay_s >= 0.0):
        raise ValueError(f"delay_s must be >= 0, got {delay_s!r}")
    n_states = A.shape[0]
    Ad, Bd = zoh(A, B, dt)
    whole, frac = delay_split(delay_s, dt)
    u_late = np.concatenate([np.zeros(whole), u])[: u.size]  # u_{k-m}
    if frac == 0.0:
        return _lfilter_ss(Ad, Bd[:, 0], np.zeros(n_states), u_late * m_held)
    B_early, B_late = delayed_hold(A, B, dt, frac)
    b_early, b_late = B_early[:, 0], B_late[:, 0]
    u_early = np.concatenate([[0.0], u_late[:-1]])  # u_{k-m-1}
    # x_{k+1} = Ad x_k + b_early ue_k + b_late ul_k, as x_k = Ad x_{k-1} + b_prev y_{k-1} ...
    return _lfilter_ss(Ad, b_early, np.zeros(n_states), u_early * m_held) + _lfilter_ss(
        Ad, b_late, np.zeros(n_states), u_late * m_held
    )


def build_regressor(
    run: SampledRun, motor: MotorConstants, options: RegressorOptions = RegressorOptions()
) -> Regressor:
    """Build the filtered regression of eq. (7)-(8) from a voltage-driven run.

    Notes
    -----
    ``Φ_k = [s²H θ, sH θ, H(m sgn θ̇)](t_k)`` (triangle hold on the samples) and
    ``τ_ref,k = (N_1 k_t/R) (H F_e [m̄ u])(t_k) + b_emf (L/R) (F_e s²H θ)(t_k)``, the first
    term exact for the held voltage (ZOH of the cascade ``H F_e``), ``m̄_k = (m_k + m_{k+1})/2``
    the moving indicator averaged over the held interval (the same inter-sample weight the
    triangle hold gives ``m sgn``), ``b_emf = N_1² k_t k_e / R``. Eq. (7): ``F_e = 1``.
    """
    u, theta, dt = _arrays(run)
    n = u.size
    cutoff = options.cutoff_hz if options.cutoff_hz is not None else 0.02 / dt
    svf = design_svf(cutoff, dt, zeta=options.zeta, hold="foh")
    w, z = svf.omega_c, svf.zeta

    half = max(1, round(SIGN_HALF_BASELINE_S / dt))
    velocity = _central_velocity(theta, dt, half)
    if options.velocity_deadband_rad_s is not None:
        deadband = float(options.velocity_deadband_rad_s)
        if not (math.isfinite(deadband) and deadband >= 0.0):
            raise ValueError(f"velocity_deadband_rad_s must be >= 0, got {deadband!r}")
    else:
        deadband = angle_quantum(theta) / (2.0 * half * dt)
    moving = np.abs(velocity) > deadband * (1.0 + 1e-9)
    m = moving.astype(float)
    sgn = np.sign(velocity) * m
    m_held = 0.5 * (m + np.append(m[1:], m[-1]))

    _, dtheta_f, ddtheta_f = filter_signal(svf, theta)
    sgn_f, _, _ = filter_signal(svf, sgn)

    tau_e = motor.electrical_time_constant_s
    if options.include_inductance:
        # H F_e in one exact ZOH: states [y_f, ẏ_f, F_e u]
        A = np.array([[0.0, 1.0, 0.0], [-w * w, -2 * z * w, w * w], [0.0, 0.0, -1.0 / tau_e]])
        B = np.array([0.0, 0.0, 1.0 / tau_e])
    else:
        A = np.array([[0.0, 1.0], [-w * w, -2 * z * w]])
        B = np.array([0.0, w * w])
    tau_ref = motor.torque_per_volt * _delayed_zoh_filter(A, B, dt, u, m_held, options.delay_s)
    if options.include_inductance:
        Ae, be_prev, be_now = triangle_hold(np.array([[-1.0 / tau_e]]), np.array([1.0 / tau_e]), dt)
        tau_ref = tau_ref + motor.back_emf_damping * tau_e * _lfilter_ss(
            Ae, be_prev, be_now, ddtheta_f
        )

    settle = options.settle_s if options.settle_s is not None else 6.0 / (z * w)
    keep = np.arange(n) * dt >= settle
    if options.exclude is not None:
        # a left-out sample spoils the filtered signals over the filter's memory
        bad = np.convolve(
            np.asarray(options.exclude, dtype=float), np.ones(max(1, round(settle / dt))), "full"
        )[:n]
        keep &= bad == 0.0
    if keep.sum() < 10:
        raise ValueError(
            f"run too short: {n * dt:.3g} s leaves fewer than 10 samples after the filter's "
            f"{settle:.3g} s settling time"
        )
    columns = [ddtheta_f, dtheta_f, sgn_f]
    if options.asymmetric_friction:
        columns.append(filter_signal(svf, m)[0])
    phi = np.column_stack(columns)[keep]
    return Regressor(
        time_s=(np.arange(n) * dt)[keep],
        phi=phi,
        tau_ref=tau_ref[keep],
        moving_fraction=float(m.mean()),
        cutoff_hz=float(cutoff),
        velocity_deadband_rad_s=float(deadband),
        dt=dt,
    )


# ------------------------------------------------------------------------------ results


@dataclass(frozen=True, eq=False)
class ConvergenceHistory:
    """The adaptive estimate along the run: ``p[k]`` after the sample at ``time_s[k]``."""

    time_s: np.ndarray
    p: np.ndarray  # shape (m, 3)


@dataclass(frozen=True, eq=False)
class MethodResult:
    """One method's estimate of ``p = [J_eq, β'_eq, β_s]`` (eq. 8), the friction asymmetry
    and the command→measurement delay.

    Attributes
    ----------
    method : str
        ``"adaptive" | "lsq" | "output-error"``.
    p : ndarray, shape (3,)
        ``[J_eq (kg m²), β'_eq (N m s/rad, back-EMF included), β_s (N m)]``.
    std : ndarray, shape (3,)
        1-σ standard errors (``nan``: not available).
    self_check_bias : ndarray, shape (3,)
        Bias the self-check measured, same units as ``p`` (``nan``: not checked).
    unconverged : ndarray, shape (3,)
        How far the iteration may still be from its limit, same units as ``p`` (0: closed
        form; ``nan``: did not converge).
    well_determined : tuple of bool
        Per parameter (see :func:`well_determined`).
    fit : dict
        Fit quality figures (floats, ints).
    history : ConvergenceHistory or None
        Adaptive method only.
    asymmetry_nm : float
        ``Δ_s``: ``f₊ = β_s + Δ_s`` turning positive, ``f₋ = β_s − Δ_s`` negative [N m]
        (``β_s`` is their mean). A constant torque offset is indistinguishable from it.
    delay_s : float
        Command→measurement delay used [s] (fitted when ``delay_fitted``).
    extra_std, extra_bias : ndarray, shape (2,)
        1-σ and self-check bias of ``[Δ_s, delay_s]``.
    friction_cov : ndarray, shape (2, 2)
        Covariance of ``[β_s, Δ_s]`` (for the σ of ``f₊, f₋``).
    extra_well_determined : dict
        ``"coulomb_pos"``, ``"coulomb_neg"``, ``"delay"`` → bool.
    reasons : dict
        Parameter name (``J_eq``, ``beta_eq_prime``, ``beta_s``, ``coulomb_pos``,
        ``coulomb_neg``, ``delay``) → why it is not well determined (absent: it is).
    """

    method: str
    p: np.ndarray
    std: np.ndarray
    self_check_bias: np.ndarray
    unconverged: np.ndarray
    well_determined: tuple[bool, bool, bool]
    fit: Mapping[str, Any]  # floats, ints, bools and the saturation source's name
    history: ConvergenceHistory | None = None
    asymmetry_nm: float = 0.0
    delay_s: float = 0.0
    extra_std: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    extra_bias: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    friction_cov: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan))
    delay_fitted: bool = False
    extra_well_determined: Mapping[str, bool] = field(default_factory=dict)
    reasons: Mapping[str, str] = field(default_factory=dict)

    @property
    def coulomb_pos_nm(self) -> float:
        """``f₊ = β_s + Δ_s``: dry friction turning positive [N m]."""
        return float(self.p[2] + self.asymmetry_nm)

    @property
    def coulomb_neg_nm(self) -> float:
        """``f₋ = β_s − Δ_s``: dry friction turning negative [N m]."""
        return float(self.p[2] - self.asymmetry_nm)

    def coulomb_std_nm(self) -> tuple[float, float]:
        """1-σ of ``f₊, f₋`` from the covariance of ``[β_s, Δ_s]``."""
        c = self.friction_cov
        pos = c[0, 0] + c[1, 1] + 2.0 * c[0, 1]
        neg = c[0, 0] + c[1, 1] - 2.0 * c[0, 1]
        return float(math.sqrt(max(pos, 0.0))), float(math.sqrt(max(neg, 0.0)))

    @property
    def J_eq(self) -> float:
        return float(self.p[0])

    @property
    def beta_eq_prime(self) -> float:
        return float(self.p[1])

    @property
    def beta_s(self) -> float:
        return float(self.p[2])


def error_budget(result: MethodResult) -> np.ndarray:
    """``|self-check bias| + 2 std + |unconverged|`` per parameter (``nan`` if any is missing)."""
    return np.abs(result.self_check_bias) + 2.0 * result.std + np.abs(result.unconverged)


def well_determined(
    p: np.ndarray, std: np.ndarray, self_check_bias: np.ndarray, unconverged: np.ndarray
) -> tuple[bool, bool, bool]:
    """The flag per parameter: ``|bias| + 2 std + |unconverged| < 2 % |p|``.

    Not checked (``nan`` bias), no standard error, not converged, or a zero estimate: not
    well determined.
    """
    budget = np.abs(self_check_bias) + 2.0 * np.asarray(std) + np.abs(unconverged)
    flags = [
        bool(np.isfinite(b) and abs(v) > 0.0 and b < WELL_DETERMINED_REL_ERROR * abs(v))
        for v, b in zip(np.asarray(p, dtype=float), budget, strict=True)
    ]
    return flags[0], flags[1], flags[2]


_UNCHECKED = np.full(3, np.nan)


def _hac_lag(r: np.ndarray) -> int:
    """Bandwidth for the Newey-West estimate: where the residual autocorrelation fades."""
    r = r - r.mean()
    n = r.size
    spec = np.fft.rfft(r, 2 * n)
    acf = np.fft.irfft(spec * np.conj(spec))[:n]
    acf = acf / acf[0] if acf[0] > 0 else acf
    below = np.flatnonzero(acf < 0.05)
    first = int(below[0]) if below.size else n
    return int(min(max(2 * first, 1), n // 4))


def _sandwich_covariance(G: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, int]:
    """Newey-West (Bartlett) covariance of least squares with correlated residuals.

    Notes
    -----
    ``cov = (GᵀG)⁻¹ S (GᵀG)⁻¹``, ``S = Σ_|l|≤L w_l Σ_k (g_k r_k)(g_{k-l} r_{k-l})ᵀ``,
    ``w_l = 1 − |l|/(L+1)``. With white residuals it reduces to ``σ² (GᵀG)⁻¹``.
    """
    lag = _hac_lag(r)
    scores = G * r[:, None]
    S = scores.T @ scores
    for lag_k in range(1, lag + 1):
        weight = 1.0 - lag_k / (lag + 1.0)
        C = scores[lag_k:].T @ scores[:-lag_k]
        S += weight * (C + C.T)
    info_inv = np.linalg.pinv(G.T @ G)
    return info_inv @ S @ info_inv, lag


def _naive_std(G: np.ndarray, r: np.ndarray) -> np.ndarray:
    dof = max(G.shape[0] - G.shape[1], 1)
    sigma2 = float(r @ r) / dof
    return np.sqrt(np.abs(np.diag(sigma2 * np.linalg.pinv(G.T @ G))))


# ---------------------------------------------------------------------------------- LSQ


def lsq_fit(reg: Regressor) -> MethodResult:
    """Batch least squares ``min ‖τ_ref − Φ p‖²`` on the filtered regression (eq. 8).

    Standard errors: ``σ² (ΦᵀΦ)⁻¹`` with ``σ²`` the residual variance is valid for white
    residuals only; the filtered residuals are correlated over the filter's memory, so the
    reported ``std`` is the Newey-West sandwich (``fit["naive_std_*"]`` keeps the textbook
    one for comparison). With the asymmetry column the fourth coefficient is ``Δ_s``.
    """
    scale = np.sqrt(np.mean(reg.phi**2, axis=0))
    scale[scale == 0.0] = 1.0
    q, *_ = np.linalg.lstsq(reg.phi / scale, reg.tau_ref, rcond=None)
    p_all = q / scale
    r = reg.tau_ref - reg.phi @ p_all
    cov, lag = _sandwich_covariance(reg.phi, r)
    std_all = np.sqrt(np.abs(np.diag(cov)))
    naive = _naive_std(reg.phi, r)
    p, std = p_all[:3], std_all[:3]
    unconverged = np.zeros(3)  # closed form
    fit: dict[str, float] = {
        "residual_rms_nm": float(np.sqrt(np.mean(r**2))),
        "target_rms_nm": float(np.sqrt(np.mean(reg.tau_ref**2))),
        "r_squared": float(1.0 - (r @ r) / max(float(reg.tau_ref @ reg.tau_ref), 1e-300)),
        "samples": int(reg.tau_ref.size),
        "hac_lag_samples": int(lag),
        "cutoff_hz": reg.cutoff_hz,
        "moving_fraction": reg.moving_fraction,
    }
    for name, s_ in zip(PARAMETER_NAMES, naive, strict=False):
        fit[f"naive_std_{name}"] = float(s_)
    return MethodResult(
        method="lsq",
        p=p,
        std=std,
        self_check_bias=_UNCHECKED,
        unconverged=unconverged,
        well_determined=well_determined(p, std, _UNCHECKED, unconverged),
        fit=fit,
        **_asymmetry_fields(p_all, cov),
    )


def _asymmetry_fields(p_all: np.ndarray, cov: np.ndarray) -> dict[str, Any]:
    """``asymmetry_nm``, its std and the ``[β_s, Δ_s]`` covariance from a 3- or 4-vector."""
    if p_all.size < 4:
        c = np.zeros((2, 2))
        c[0, 0] = cov[2, 2]
        return {"asymmetry_nm": 0.0, "extra_std": np.array([0.0, np.nan]), "friction_cov": c}
    return {
        "asymmetry_nm": float(p_all[3]),
        "extra_std": np.array([math.sqrt(abs(cov[3, 3])), np.nan]),
        "friction_cov": cov[np.ix_([2, 3], [2, 3])].copy(),
    }


# --------------------------------------------------------------------- adaptive (eq. 9)


@dataclass(frozen=True, eq=False)
class AdaptiveGradientParams:
    """The adaptive gradient law of eq. (9), corrected sign, normalized, projected.

    Attributes
    ----------
    gain_matrix : ndarray, shape (3, 3)
        ``K`` of eq. (9), symmetric positive definite [units of p² / (N² m² s)].
    p0 : ndarray, shape (3,)
        Initial estimate.
    lower_bounds, upper_bounds : ndarray, shape (3,)
        Projection box; ``lower_bounds[0] > 0`` keeps ``J_eq`` positive.
    descent : bool
        ``True``: ``ṗ = +K Φᵀ e`` (gradient descent on ``C_f``). ``False``: the sign printed
        in eq. (9), kept only to show that it diverges.
    normalized : bool
        Divide the step by ``1 + dt ΦKΦᵀ`` (see :func:`adaptive_step`).
    """

    gain_matrix: np.ndarray
    p0: np.ndarray
    lower_bounds: np.ndarray
    upper_bounds: np.ndarray
    descent: bool = True
    normalized: bool = True

    def __post_init__(self) -> None:
        K = np.asarray(self.gain_matrix, dtype=float)
        n = K.shape[0] if K.ndim == 2 else 0
        if (
            n not in (3, 4)
            or K.shape != (n, n)
            or not np.allclose(K, K.T)
            or np.any(np.linalg.eigvalsh(K) <= 0)
        ):
            raise ValueError("gain_matrix must be a symmetric positive definite 3x3 or 4x4 matrix")
        lo, hi, p0 = (
            np.asarray(v, dtype=float) for v in (self.lower_bounds, self.upper_bounds, self.p0)
        )
        if lo.shape != (n,) or hi.shape != (n,) or p0.shape != (n,):
            raise ValueError(f"p0, lower_bounds and upper_bounds must have {n} entries")
        if not (lo[0] > 0.0 and np.all(lo < hi)):
            raise ValueError("need 0 < lower_bounds[0] and lower_bounds < upper_bounds")


@dataclass(frozen=True, eq=False)
class AdaptiveState:
    """Current estimate ``p`` and the number of samples consumed."""

    p: np.ndarray
    samples: int = 0


def default_adaptive_params(
    p_scale: Sequence[float] = (0.04, 14.0, 1.7, 1.7), time_constant_s: float = 0.25
) -> AdaptiveGradientParams:
    """Defaults for eq. (9), in the units of ``p`` (config may override ``gain_matrix``).

    Parameters
    ----------
    p_scale : sequence of 3 floats
        Expected magnitudes of ``[J_eq, β'_eq, β_s]``; also the initial estimate ``p0``
        (Table 1 rounded).
    time_constant_s : float
        Adaptation time constant for unit torque excitation.

    Notes
    -----
    ``K = diag(p_scale²) / (T τ₀²)`` with ``τ₀ = 1 N m``: in relative units
    ``q_j = p_j / p_scale_j`` the law is isotropic, so each parameter adapts at a rate set by
    how much torque it explains (its excitation), not by its units. Bounds: ``J_eq`` in
    ``[10⁻⁶, 10]`` kg m², ``β'_eq`` in ``[0, 10³]``, ``β_s`` in ``[0, 10²]``.
    """
    s = np.asarray(p_scale, dtype=float)
    if s.shape not in ((3,), (4,)) or np.any(s <= 0):
        raise ValueError("p_scale must be three (or four, with the asymmetry) positive numbers")
    if not (math.isfinite(time_constant_s) and time_constant_s > 0.0):
        raise ValueError("time_constant_s must be positive")
    p0 = s.copy()
    lower, upper = [1e-6, 0.0, 0.0], [10.0, 1e3, 1e2]
    if s.size == 4:  # the asymmetry Δ_s starts at 0, either sign
        p0[3] = 0.0
        lower.append(-1e2)
        upper.append(1e2)
    return AdaptiveGradientParams(
        gain_matrix=np.diag(s**2) / time_constant_s,
        p0=p0,
        lower_bounds=np.array(lower),
        upper_bounds=np.array(upper),
    )


def adaptive_initial_state(params: AdaptiveGradientParams) -> AdaptiveState:
    """``p = p0`` projected onto the bounds."""
    p0 = np.clip(np.asarray(params.p0, dtype=float), params.lower_bounds, params.upper_bounds)
    return AdaptiveState(p=p0, samples=0)


def adaptive_step(
    params: AdaptiveGradientParams, state: AdaptiveState, phi: np.ndarray, tau_ref: float, dt: float
) -> AdaptiveState:
    """One sample of the adaptive gradient (eq. 9, sign corrected).

    Parameters
    ----------
    params : AdaptiveGradientParams
    state : AdaptiveState
    phi : ndarray, shape (3,)
        Regressor row ``Φ_k`` [rad/s², rad/s, 1].
    tau_ref : float
        Target torque ``τ_ref,k`` [N m].
    dt : float
        Sample time [s].

    Returns
    -------
    AdaptiveState

    Notes
    -----
    ``e = τ_ref − Φ p``; ``g = dt K Φᵀ``; ``p⁺ = Π(p ± g e / (1 + Φ g))``, ``+`` for descent.
    Integrating eq. (9) over one sample with ``Φ`` held is, to first order, ``p + g e``
    (Euler): that makes the a-posteriori error ``e (1 − Φ g)``, which diverges once
    ``Φ g > 2`` — large excitation or gain. Dividing by ``1 + Φ g`` gives
    ``e⁺ = e / (1 + Φ g)``: contracting for any gain and any excitation (the normalized
    gradient). ``Π`` clips to the bounds, the exact projection in the ``K`` metric for
    diagonal ``K``.
    """
    phi = np.asarray(phi, dtype=float)
    e = float(tau_ref) - float(phi @ state.p)
    g = dt * (params.gain_matrix @ phi)
    step = g * e
    if params.normalized:
        step = step / (1.0 + float(phi @ g))
    p = state.p + step if params.descent else state.p - step
    p = np.clip(p, params.lower_bounds, params.upper_bounds)
    return AdaptiveState(p=p, samples=state.samples + 1)


def adaptive_fit(
    reg: Regressor,
    params: AdaptiveGradientParams | None = None,
    passes: int = 6,
    history_every: int = 10,
) -> MethodResult:
    """Run :func:`adaptive_step` over the regression ``passes`` times (offline use of eq. 9).

    Pass ``k`` (1-based) uses the gain ``K / k``: a constant gain keeps the estimate
    wandering around the least-squares answer (the normalized gradient tracks, it does not
    average); a gain falling as ``1/k`` makes it settle there (stochastic approximation).
    ``unconverged`` is the move over the last pass. The standard errors are those of the
    regression at the final ``p`` (as in :func:`lsq_fit`): the law has no covariance of its
    own.
    """
    if passes < 1:
        raise ValueError(f"passes must be >= 1, got {passes}")
    if params is None:
        scales = (0.04, 14.0, 1.7, 1.7)[: reg.phi.shape[1]]
        params = default_adaptive_params(scales)
    if params.p0.size != reg.phi.shape[1]:
        raise ValueError(
            f"adaptive parameters have {params.p0.size} entries, the regression "
            f"{reg.phi.shape[1]} columns"
        )
    state = adaptive_initial_state(params)
    dt = reg.dt
    times, ps = [], []
    n = reg.tau_ref.size
    span = n * dt
    previous = state.p
    for k_pass in range(passes):
        previous = state.p
        gains = replace(params, gain_matrix=params.gain_matrix / (k_pass + 1))
        for k in range(n):
            state = adaptive_step(gains, state, reg.phi[k], reg.tau_ref[k], dt)
            if k % history_every == 0:
                times.append(k_pass * span + reg.time_s[k] - reg.time_s[0])
                ps.append(state.p)
    p_all = state.p
    unconverged = (p_all - previous)[:3]
    r = reg.tau_ref - reg.phi @ p_all
    cov, _ = _sandwich_covariance(reg.phi, r)
    p = p_all[:3]
    std = np.sqrt(np.abs(np.diag(cov)))[:3]
    fit = {
        "residual_rms_nm": float(np.sqrt(np.mean(r**2))),
        "r_squared": float(1.0 - (r @ r) / max(float(reg.tau_ref @ reg.tau_ref), 1e-300)),
        "samples": int(n),
        "passes": int(passes),
        "cutoff_hz": reg.cutoff_hz,
    }
    return MethodResult(
        method="adaptive",
        p=p,
        std=std,
        self_check_bias=_UNCHECKED,
        unconverged=unconverged,
        well_determined=well_determined(p, std, _UNCHECKED, unconverged),
        fit=fit,
        history=ConvergenceHistory(time_s=np.array(times), p=np.array(ps)[:, :3]),
        **_asymmetry_fields(p_all, cov),
    )


# ------------------------------------------------------------ plant simulation (OE, Fig. 5)


@dataclass(frozen=True, eq=False)
class ModelRun:
    """A simulated run: the state at each sample time ``t_k`` (before ``voltage_v[k]`` acts)."""

    angle_rad: np.ndarray
    omega_rad_s: np.ndarray
    current_a: np.ndarray
    stuck: np.ndarray


_LEVELS = 10  # events are bisected to h / 2**10, then placed by linear interpolation


def _tables(plant: HandlebarParams, h: float) -> tuple[list[tuple[float, ...]], list[float]]:
    """Exact transitions over ``h / 2^j``: moving (12 floats) and stuck (``exp(-R τ/L)``).

    One ``expm`` at the finest level, then doubling: ``Ad(2τ) = Ad(τ)²``,
    ``Bd(2τ) = Ad(τ) Bd(τ) + Bd(τ)`` (exact for held inputs).
    """
    A_n, B_n = nominal_model(plant)
    Ad, Bd = zoh(A_n, B_n[:, 1:], h / 2**_LEVELS)  # inputs [u, τ_sp]; no rider torque
    moving = []
    for _ in range(_LEVELS + 1):
        moving.append(tuple(float(v) for v in np.hstack([Ad[:, :2], Bd]).ravel()))
        Ad, Bd = Ad @ Ad, Ad @ Bd + Bd
    moving.reverse()  # index j: step h / 2^j
    stuck = [math.exp(-plant.R * h / 2**j / plant.L) for j in range(_LEVELS + 1)]
    return moving, stuck


def _advance(
    w: float,
    i: float,
    th: float,
    u: float,
    tables: tuple[list[tuple[float, ...]], list[float]],
    nkt: float,
    R: float,
    f_pos: float,
    f_neg: float,
) -> tuple[float, float, float]:
    """Advance ``(θ̇, i, θ)`` over one held-voltage piece (the tables' ``h``), stick-slip exact.

    Dry friction ``f_pos`` turning positive, ``f_neg`` turning negative: stuck while
    ``−f_neg ≤ N_1 k_t i ≤ f_pos``. An event (velocity zero, break-away) is bisected to
    ``h / 2^10`` and placed inside that piece by linear interpolation, which keeps the output
    continuous in the parameters (the output-error fit differentiates it numerically).
    """
    moving_tab, stuck_tab = tables
    has_friction = f_pos > 0.0 or f_neg > 0.0

    def mode(w: float, i: float) -> tuple[bool, float]:
        if w != 0.0:
            return False, (1.0 if w > 0.0 else -1.0)
        net = nkt * i
        if -f_neg <= net <= f_pos:
            return True, 0.0
        return False, (1.0 if net > 0.0 else -1.0)

    full = 1 << _LEVELS
    remaining, j, searching = full, 0, False
    while remaining > 0:
        chunk = full >> j
        while chunk > remaining:
            j += 1
            chunk >>= 1
        stuck_now, direction = mode(w, i)
        if stuck_now:
            e = stuck_tab[j]
            i_new = e * i + (1.0 - e) * u / R
            event = not (-f_neg <= nkt * i_new <= f_pos)
            w_new, th_new = 0.0, th
        else:
            a00, a01, b0u, b0s, a10, a11, b1u, b1s, a20, a21, b2u, b2s = moving_tab[j]
            ts = f_pos if direction > 0.0 else -f_neg
            w_new = a00 * w + a01 * i + b0u * u + b0s * ts
            i_new = a10 * w + a11 * i + b1u * u + b1s * ts
            th_new = th + a20 * w + a21 * i + b2u * u + b2s * ts
            event = has_friction and w_new * direction <= 0.0
        if event and j < _LEVELS:
            j += 1
            searching = True
            continue
        if not event:
            w, i, th = w_new, i_new, th_new
            remaining -= chunk
            if searching and j < _LEVELS:
                j += 1
            continue
        # The event lies inside this finest piece: place it by linear interpolation.
        row = moving_tab[j]
        if stuck_now:
            target = f_pos if nkt * i_new > 0.0 else -f_neg
            f = (target / nkt - i) / (i_new - i) if i_new != i else 1.0
            i = i + f * (i_new - i)
            direction = 1.0 if target > 0.0 else -1.0
            rest = 1.0 - f
            ts = f_pos if direction > 0.0 else -f_neg
            dw = row[1] * i + row[2] * u + row[3] * ts  # from w = 0
            di = row[5] * i + row[6] * u + row[7] * ts - i
            dth = row[9] * i + row[10] * u + row[11] * ts
            w = rest * dw
            i = i + rest * di
            th = th + rest * dth
            if w * direction < 0.0:
                w = 0.0
        else:
            f = w / (w - w_new) if w != w_new else 1.0
            i = i + f * (i_new - i)
            th = th + f * (th_new - th)
            rest = 1.0 - f
            stuck_after, direction = mode(0.0, i)
            w = 0.0
            if stuck_after:
                e = stuck_tab[j]
                i = i + rest * ((e - 1.0) * i + (1.0 - e) * u / R)
            else:
                ts = f_pos if direction > 0.0 else -f_neg
                dw = row[2] * u + row[1] * i + row[3] * ts
                di = row[5] * i + row[6] * u + row[7] * ts - i
                dth = row[9] * i + row[10] * u + row[11] * ts
                w = rest * dw
                i = i + rest * di
                th = th + rest * dth
                if w * direction < 0.0:
                    w = 0.0
        remaining -= chunk
        searching = False
        j = 0
    return w, i, th


def simulate_model(
    plant: HandlebarParams,
    voltage_v: np.ndarray,
    dt: float,
    theta0_rad: float = 0.0,
    omega0_rad_s: float = 0.0,
    current0_a: float = 0.0,
    *,
    coulomb_pos_nm: float | None = None,
    coulomb_neg_nm: float | None = None,
    delay_s: float = 0.0,
    held: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> ModelRun:
    """Simulate eq. (6) with stick-slip dry friction, voltage held per sample, rider hands off.

    ``held = (mask, angle, current)``: at the masked samples the bar is held by something the
    model does not have (an end stop): the state is set to the measured angle and current, at
    rest, and the simulation goes on from there.

    Parameters
    ----------
    plant : HandlebarParams
    voltage_v : ndarray, shape (n,)
        ``u_k`` held over ``[t_k, t_{k+1})`` [V] (0 before ``t_0``).
    dt : float
        Sample time [s].
    theta0_rad, omega0_rad_s, current0_a : float
        State at the first measurement.
    coulomb_pos_nm, coulomb_neg_nm : float, optional
        Dry friction turning positive / negative [N m] (default ``plant.beta_s`` both).
    delay_s : float
        Command→measurement delay ``d ≥ 0`` [s]: the states returned are those at
        ``t_k − d`` (sub-sample: each sample is advanced in two exact ZOH pieces, the voltage
        changing inside it).

    Returns
    -------
    ModelRun
        States at ``t_0 − d … t_{n-1} − d``.

    Notes
    -----
    Between friction events the linear part (eq. 12 with ``τ_sp`` held) is advanced by its
    exact ZOH transition; stuck, ``θ̇ = 0`` and ``L di/dt + R i = u`` exactly
    (:func:`_advance`). This is the model of ``core.rig_sim`` without sensors, drive limits
    and rider, built for speed (the fit calls it ~50-100 times). With ``d = m dt + f dt``
    (integer ``m``, ``0 ≤ f < 1``) the measurement interval ``[t_k − d, t_{k+1} − d)`` holds
    ``u_{k−m−1}`` for ``f dt``, then ``u_{k−m}``.
    """
    u_all = np.asarray(voltage_v, dtype=float)
    if not (math.isfinite(delay_s) and delay_s >= 0.0):
        raise ValueError(f"delay_s must be >= 0, got {delay_s!r}")
    f_pos = plant.beta_s if coulomb_pos_nm is None else float(coulomb_pos_nm)
    f_neg = plant.beta_s if coulomb_neg_nm is None else float(coulomb_neg_nm)
    if not (f_pos >= 0.0 and f_neg >= 0.0):
        raise ValueError("dry friction must be non-negative")
    whole = math.floor(delay_s / dt + 1e-12)
    frac = delay_s / dt - whole
    if frac < 1e-9:
        frac = 0.0
    nkt, R = plant.N_1 * plant.k_t, plant.R
    n = u_all.size
    # u seen over measurement interval k: u_{k-m-1} first (for f dt), then u_{k-m}
    padded = np.concatenate([np.zeros(whole + 1), u_all])
    u_late = padded[1 : n + 1].tolist()  # u_{k-m}
    u_early = padded[:n].tolist()  # u_{k-m-1}
    pieces: list[tuple[tuple[list[tuple[float, ...]], list[float]], str | None]]
    if frac == 0.0:
        pieces = [(_tables(plant, dt), None)]
    else:
        pieces = [(_tables(plant, frac * dt), "early"), (_tables(plant, (1.0 - frac) * dt), None)]
    out_theta = np.empty(n)
    out_omega = np.empty(n)
    out_i = np.empty(n)
    out_stuck = np.empty(n, dtype=bool)
    w, i, th = float(omega0_rad_s), float(current0_a), float(theta0_rad)
    has_friction = f_pos > 0.0 or f_neg > 0.0
    # fast path: the whole piece without an event (most pieces), inline; else _advance
    fast = [(tables, which, tables[0][0], tables[1][0]) for tables, which in pieces]
    for k in range(n):
        if held is not None and held[0][k]:
            th, w, i = float(held[1][k]), 0.0, float(held[2][k])
        out_theta[k], out_omega[k], out_i[k] = th, w, i
        out_stuck[k] = w == 0.0 and -f_neg <= nkt * i <= f_pos
        for tables, which, row, e in fast:
            u = u_early[k] if which == "early" else u_late[k]
            if w != 0.0:
                a00, a01, b0u, b0s, a10, a11, b1u, b1s, a20, a21, b2u, b2s = row
                ts = f_pos if w > 0.0 else -f_neg
                w_new = a00 * w + a01 * i + b0u * u + b0s * ts
                if not (has_friction and w_new * w <= 0.0):
                    i, th = (
                        a10 * w + a11 * i + b1u * u + b1s * ts,
                        (th + a20 * w + a21 * i + b2u * u + b2s * ts),
                    )
                    w = w_new
                    continue
            elif -f_neg <= nkt * i <= f_pos:
                i_new = e * i + (1.0 - e) * u / R
                if -f_neg <= nkt * i_new <= f_pos:
                    i = i_new
                    continue
            w, i, th = _advance(w, i, th, u, tables, nkt, R, f_pos, f_neg)
    return ModelRun(angle_rad=out_theta, omega_rad_s=out_omega, current_a=out_i, stuck=out_stuck)


def _initial_state(
    theta: np.ndarray, current: np.ndarray | None, dt: float
) -> tuple[float, float, float]:
    """``(θ_0, θ̇_0, i_0)`` for a simulation from the first samples (at rest if not moving)."""
    omega0 = (theta[1] - theta[0]) / dt if theta.size > 1 else 0.0
    deadband = angle_quantum(theta[: min(theta.size, 50)]) / dt
    if abs(omega0) <= deadband * (1.0 + 1e-9):
        omega0 = 0.0
    i0 = float(current[0]) if current is not None and current.size else 0.0
    return float(theta[0]), float(omega0), i0


def _plant_or_none(motor: MotorConstants, p: np.ndarray) -> HandlebarParams | None:
    try:
        return motor.plant(p)
    except ValueError:
        return None


@dataclass(frozen=True)
class OutputErrorOptions:
    """Output-error fit settings.

    Attributes
    ----------
    include_inductance : bool
        Simulate eq. (6) with ``L`` (default) or with ``L → 0`` (eq. 7, the paper's model).
    diff_step : float
        Relative finite-difference step of the Jacobian (events make the cost smooth only
        to ~1e-9 rad, so the step must be far above ``√eps``).
    max_nfev : int
        Cap on simulations.
    """

    include_inductance: bool = True
    diff_step: float = 1e-4
    max_nfev: int = 200
    xtol: float = 1e-8  # relative step of the scaled parameters at which the fit stops


def _oe_motor(motor: MotorConstants, include_inductance: bool) -> MotorConstants:
    # L → 0 as a 10⁻⁶ fraction: the exact ZOH stays exact, the current becomes algebraic.
    return motor if include_inductance else replace(motor, L=motor.L * 1e-6)


MAX_DELAY_S = 0.035
"""Largest command→measurement delay the fit considers [s] (the issue asks for 0-30 ms)."""
DELAY_GRID_S = tuple(0.005 * k for k in range(7))
"""Delays tried for the start of the output-error fit (``J_eq`` and the delay are nearly
interchangeable at low frequency, so a local fit from 0 would stop at ``d = 0``)."""


def _clean_p0(p0: Sequence[float] | np.ndarray) -> np.ndarray:
    """``[J, β', β_s, Δ_s, d]`` from a 3-, 4- or 5-vector (missing: 0)."""
    out = np.zeros(5)
    v = np.asarray(p0, dtype=float)
    out[: v.size] = v[:5]
    return out


def output_error_fit(
    run: SampledRun,
    motor: MotorConstants,
    p0: ParamVector,
    options: OutputErrorOptions = OutputErrorOptions(),
    *,
    fit_delay: bool = True,
    fit_asymmetry: bool = True,
    held_mask: np.ndarray | None = None,
    clip_level_v: float | None = None,
) -> MethodResult:
    """Fit ``[J_eq, β'_eq, f₊, f₋, d]`` so that :func:`simulate_model` driven by the recorded
    voltage reproduces the measured angle: ``min Σ (θ_meas,k − θ_sim,k(p))²``
    (``scipy.optimize.least_squares``); ``p0`` is ``[J, β', β_s, Δ_s, d]`` (3 to 5 entries).

    No derivative of the data is taken. Standard errors: Newey-West sandwich on the Jacobian
    (the angle residual is strongly correlated). ``β_s = (f₊ + f₋)/2``, ``Δ_s = (f₊ − f₋)/2``.
    ``clip_level_v``: the drive clips the recorded command at ``±V``; ``V`` (started there) is
    fitted too and reported in ``fit["clip_level_v"]``.
    """
    u, theta, dt = _arrays(run)
    current = np.asarray(run.current_a, dtype=float)
    sim_motor = _oe_motor(motor, options.include_inductance)
    start = _clean_p0(p0)
    J0 = max(start[0], 1e-5)
    b0 = max(start[1], sim_motor.back_emf_damping * 1.01)
    fp0 = max(start[2] + start[3], 1e-3)
    fn0 = max(start[2] - start[3], 1e-3)
    d0 = min(max(start[4], 0.0), MAX_DELAY_S) if fit_delay else max(start[4], 0.0)
    start_list = [J0, b0, fp0]
    lower_list = [1e-6, sim_motor.back_emf_damping * (1.0 + 1e-9), 0.0]
    upper_list = [np.inf, np.inf, np.inf]
    if fit_asymmetry:
        start_list.append(fn0)
        lower_list.append(0.0)
        upper_list.append(np.inf)
    fit_clip = clip_level_v is not None
    if clip_level_v is not None:  # before the delay, which stays last
        top = float(np.max(np.abs(u)))
        start_list.append(min(max(float(clip_level_v), 0.05 * top), top))
        lower_list.append(0.05 * top)
        upper_list.append(top * 1.001)
    if fit_delay:
        # fitted as d + dt: a relative finite-difference step then never vanishes at d = 0
        start_list.append(d0 + dt)
        lower_list.append(dt)
        upper_list.append(MAX_DELAY_S + dt)
    x_start = np.array(start_list)
    scale = np.abs(x_start)
    if fit_delay:
        scale[-1] = dt  # the delay's natural unit
    lower, upper = np.array(lower_list), np.array(upper_list)
    x0_state = _initial_state(theta, current, dt)
    held = None if held_mask is None or not held_mask.any() else (held_mask, theta, current)

    def unpack(q: np.ndarray) -> tuple[float, float, float, float, float]:
        J, b, fp = q[0], q[1], q[2]
        fn = q[3] if fit_asymmetry else fp
        d = q[-1] - dt if fit_delay else d0
        return J, b, fp, fn, d

    clip_index = (3 + int(fit_asymmetry)) if fit_clip else -1

    def residual(x: np.ndarray) -> np.ndarray:
        q_ = x * scale
        J, b, fp, fn, d = unpack(q_)
        plant = _plant_or_none(sim_motor, np.array([J, b, 0.5 * (fp + fn)]))
        if plant is None:
            return np.full(theta.size, 1e3)
        voltage = np.clip(u, -q_[clip_index], q_[clip_index]) if fit_clip else u
        sim = simulate_model(
            plant,
            voltage,
            dt,
            *x0_state,
            coulomb_pos_nm=fp,
            coulomb_neg_nm=fn,
            delay_s=d,
            held=held,
        )
        return sim.angle_rad - theta

    x0 = np.clip(x_start / scale, lower / scale, upper / scale)
    res = optimize.least_squares(
        residual,
        x0,
        bounds=(lower / scale, upper / scale),
        diff_step=options.diff_step,
        max_nfev=options.max_nfev,
        x_scale="jac",
        xtol=options.xtol,
    )
    q = res.x * scale
    r = res.fun
    # covariance in the scaled parameters (well conditioned), then back to units
    cov_scaled, lag = _sandwich_covariance(res.jac, r)
    cov_x = cov_scaled * np.outer(scale, scale)
    naive_x = _naive_std(res.jac, r) * scale
    # [J, β', f₊, f₋, d] → [J, β', β_s, Δ_s, d]
    k = q.size
    T = np.zeros((5, k))
    T[0, 0] = T[1, 1] = 1.0
    if fit_asymmetry:
        T[2, 2] = T[2, 3] = 0.5
        T[3, 2], T[3, 3] = 0.5, -0.5
    else:
        T[2, 2] = 1.0
    if fit_delay:
        T[4, k - 1] = 1.0
    cov = T @ cov_x @ T.T
    J, b, fp, fn, d = unpack(q)
    p = np.array([J, b, 0.5 * (fp + fn)])
    std_all = np.sqrt(np.abs(np.diag(cov)))
    std = std_all[:3]
    naive = np.sqrt(np.abs(np.diag(T @ np.diag(naive_x**2) @ T.T)))
    unconverged = np.zeros(3) if res.success else np.full(3, np.nan)
    fit: dict[str, float] = {
        "residual_rms_rad": float(np.sqrt(np.mean(r**2))),
        "nrmse_angle": nrmse(theta, theta + r),
        "samples": int(theta.size),
        "simulations": int(res.nfev),
        "converged": bool(res.success),
        "hac_lag_samples": int(lag),
        "white_noise_rad": _white_noise_std(r),
    }
    if fit_clip:
        fit["clip_level_v"] = float(q[clip_index])
    for name, s_ in zip(PARAMETER_NAMES, naive, strict=False):
        fit[f"naive_std_{name}"] = float(s_)
    return MethodResult(
        method="output-error",
        p=p,
        std=std,
        self_check_bias=_UNCHECKED,
        unconverged=unconverged,
        well_determined=well_determined(p, std, _UNCHECKED, unconverged),
        fit=fit,
        asymmetry_nm=float(0.5 * (fp - fn)),
        delay_s=float(d),
        extra_std=np.array(
            [std_all[3] if fit_asymmetry else 0.0, std_all[4] if fit_delay else np.nan]
        ),
        friction_cov=cov[np.ix_([2, 3], [2, 3])].copy(),
        delay_fitted=fit_delay,
    )


def _white_noise_std(r: np.ndarray) -> float:
    """The white part of a residual: ``sqrt(mean(Δ²r²)/6)`` (``var Δ²x = 6σ²`` for white x).

    A model error is smooth from sample to sample and hardly enters the second difference;
    sensor noise (quantization of a moving bar, analogue noise, float32 rounding) does.
    """
    d2 = np.diff(np.asarray(r, dtype=float), 2)
    return float(np.sqrt(np.mean(d2**2) / 6.0)) if d2.size else 0.0


# --------------------------------------------------------------------- validation (Fig. 5-6)


def nrmse(measured: np.ndarray, simulated: np.ndarray) -> float:
    """Normalized RMS error ``‖y − ŷ‖ / ‖y − mean(y)‖``.

    0 is a perfect match, 1 is no better than predicting the mean; ``100 (1 − NRMSE)`` is the
    "fit %" of system-identification tools. ``inf`` for a constant measurement.
    """
    y = np.asarray(measured, dtype=float)
    yhat = np.asarray(simulated, dtype=float)
    spread = float(np.linalg.norm(y - y.mean()))
    err = float(np.linalg.norm(y - yhat))
    if spread == 0.0:
        return 0.0 if err == 0.0 else math.inf
    return err / spread


@dataclass(frozen=True, eq=False)
class ValidationResult:
    """Measured vs simulated response of the identified model (paper Fig. 5-6).

    The velocity is compared after the same SVF (triangle hold, ``cutoff_hz``) on the
    measured and the simulated angle samples, so quantization noise is filtered alike and no
    filter delay enters the comparison.
    """

    time_s: np.ndarray
    angle_measured_rad: np.ndarray
    angle_simulated_rad: np.ndarray
    velocity_measured_rad_s: np.ndarray
    velocity_simulated_rad_s: np.ndarray
    nrmse_angle: float
    nrmse_velocity: float
    cutoff_hz: float


def validate(
    plant: HandlebarParams, data: SampledRun, cutoff_hz: float | None = None
) -> ValidationResult:
    """Simulate ``plant`` (:func:`simulate_model`) on ``data``'s voltage and compare.

    Parameters
    ----------
    plant : HandlebarParams
        Identified model (``MotorConstants.plant(p)``).
    data : SampledRun
        A validation run (paper: chirp 0.1-4 Hz 1 V, bipolar rectangle 1 V).
    cutoff_hz : float, optional
        SVF for the velocity; default ``rate_hz / 10`` (10 Hz at 100 Hz).
    """
    u, theta, dt = _arrays(data)
    current = np.asarray(data.current_a, dtype=float)
    sim = simulate_model(plant, u, dt, *_initial_state(theta, current, dt))
    cutoff = cutoff_hz if cutoff_hz is not None else 0.1 / dt
    svf = design_svf(cutoff, dt, hold="foh")
    v_meas = filter_signal(svf, theta)[1]
    v_sim = filter_signal(svf, sim.angle_rad)[1]
    return ValidationResult(
        time_s=np.arange(u.size) * dt,
        angle_measured_rad=theta,
        angle_simulated_rad=sim.angle_rad,
        velocity_measured_rad_s=v_meas,
        velocity_simulated_rad_s=v_sim,
        nrmse_angle=nrmse(theta, sim.angle_rad),
        nrmse_velocity=nrmse(v_meas, v_sim),
        cutoff_hz=float(cutoff),
    )


# --------------------------------------------------------------------------- self-check


@dataclass(frozen=True, eq=False)
class SyntheticRun:
    """A run simulated from a model (satisfies :class:`SampledRun`)."""

    time_s: np.ndarray
    voltage_v: np.ndarray
    angle_rad: np.ndarray
    current_a: np.ndarray
    rate_hz: float


def synthetic_run(
    run: SampledRun,
    motor: MotorConstants,
    p: Sequence[float] | np.ndarray,
    asymmetry_nm: float = 0.0,
    delay_s: float = 0.0,
    *,
    encoder_phase: float = 0.0,
    white_noise_rad: float = 0.0,
    seed: int = 0,
    held_mask: np.ndarray | None = None,
) -> SyntheticRun:
    """``run``'s voltage fed to the model ``p``; angle quantized like ``run``'s.

    The quantum is :func:`angle_quantum` of the recorded angle (the encoder count), applied
    as ``q · round(θ/q)``; no other noise is added (the self-check measures bias, not spread).
    """
    u, theta, dt = _arrays(run)
    current = np.asarray(run.current_a, dtype=float)
    sim = simulate_model(
        motor.plant(p),
        u,
        dt,
        *_initial_state(theta, current, dt),
        coulomb_pos_nm=float(p[2]) + asymmetry_nm,
        coulomb_neg_nm=max(float(p[2]) - asymmetry_nm, 0.0),
        delay_s=delay_s,
        held=None if held_mask is None or not held_mask.any() else (held_mask, theta, current),
    )
    q = angle_quantum(theta)
    # Only a coarse quantum is an encoder's; sub-nanoradian steps are float noise of clean data.
    angle = sim.angle_rad
    if white_noise_rad > 0.0:  # the sensor's own noise beyond its quantum, as measured
        angle = angle + white_noise_rad * np.random.default_rng(seed).standard_normal(angle.size)
    if q > 1e-9:
        phase = encoder_phase * q  # where the count boundaries lie
        angle = q * np.round((angle + phase) / q) - phase
    return SyntheticRun(
        time_s=np.arange(u.size) * dt,
        voltage_v=u.copy(),
        angle_rad=angle,
        current_a=sim.current_a,
        rate_hz=1.0 / dt,
    )


SELF_CHECK_DRAWS = ((0.0, 11), (1.0 / 3.0, 12), (2.0 / 3.0, 13))
"""(encoder phase in counts, noise seed) of the self-check's synthetic runs."""
SELF_CHECK_T_FACTOR = 3.182 / 3.0
"""Three draws estimate the spread: for ``±3 σ`` to hold the truth 95 % of the time the
spread is scaled by ``t_{0.975, 3 dof} / 3`` (Student's t with three draws)."""


def self_check(
    result: MethodResult,
    run: SampledRun,
    motor: MotorConstants,
    refit: Callable[[SampledRun], MethodResult],
    white_noise_rad: float = 0.0,
    held_mask: np.ndarray | None = None,
) -> MethodResult:
    """Measure the method's own bias and spread at its estimate (a parametric bootstrap).

    Simulates :func:`synthetic_run` from the estimate (same voltage, same encoder quantum at
    two count phases, the data's white sensor noise) for each of :data:`SELF_CHECK_DRAWS`,
    reruns the method (``refit``) on each and records the mean ``p_check − p`` as
    ``self_check_bias`` and the draws' RMS in ``fit["self_check_rms_*"]``: what the method
    gets wrong on data whose truth it knows, from its approximations (inter-sample error of
    the filtered regression, friction events, unconverged adaptation) and from the sensor
    (where the count boundaries fall). It cannot catch a rig that differs from the model
    (that is the adequacy gate's and the validation runs' job).
    """
    biases, extras = [], []
    for phase, seed in SELF_CHECK_DRAWS:
        try:
            synthetic = synthetic_run(
                run,
                motor,
                result.p,
                result.asymmetry_nm,
                result.delay_s,
                encoder_phase=phase,
                white_noise_rad=white_noise_rad,
                seed=seed,
                held_mask=held_mask,
            )
        except ValueError:  # the estimate is not a valid plant (β'_eq below back-EMF damping)
            return result
        check = refit(synthetic)
        biases.append(check.p - result.p)
        extras.append([check.asymmetry_nm - result.asymmetry_nm, check.delay_s - result.delay_s])
    biases_a, extras_a = np.array(biases), np.array(extras)
    bias, extra_bias = biases_a.mean(axis=0), extras_a.mean(axis=0)
    fit = dict(result.fit)
    for name, value in zip(PARAMETER_NAMES, np.sqrt(np.mean(biases_a**2, axis=0)), strict=True):
        fit[f"self_check_rms_{name}"] = float(value)
    fit["self_check_rms_asymmetry"] = float(np.sqrt(np.mean(extras_a[:, 0] ** 2)))
    fit["self_check_rms_delay"] = float(np.sqrt(np.mean(extras_a[:, 1] ** 2)))
    return replace(
        result,
        self_check_bias=bias,
        extra_bias=extra_bias,
        well_determined=well_determined(result.p, result.std, bias, result.unconverged),
        fit=fit,
    )


# ------------------------------------------------------------------------- all together


@dataclass(frozen=True)
class IdentificationOptions:
    """Settings of :func:`identify_all`; defaults suit the paper's 100 Hz, 3 V chirp."""

    regressor: RegressorOptions = RegressorOptions()
    output_error: OutputErrorOptions = OutputErrorOptions()
    adaptive: AdaptiveGradientParams | None = None
    adaptive_passes: int = 6
    self_check: bool = True
    fit_delay: bool = True
    fit_asymmetry: bool = True


DELAY_TOLERANCE_S = 0.001
"""The delay is well determined when its error budget is below 1 ms (the issue's accuracy)."""
MODEL_NUMERICAL_FLOOR_RAD = 1e-8
"""The model's own numerical accuracy (events placed to dt/1024): no residual is expected
below it, whatever the sensor."""
SATURATION_TOLERANCE = 1e-3


@dataclass(frozen=True, eq=False)
class SaturationReport:
    """Where the drive did not apply the commanded voltage, and what the fit used instead.

    ``source``: ``"applied voltage"`` (the log's ``voltage_applied_v``), ``"model residual"``
    (a clip level found by refitting) or ``"none"``. ``samples``: how many samples;
    ``level_v``: the largest applied |voltage| in them (``nan``: none). ``voltage_v``: the
    voltage the fit was driven with; ``mask``: the saturated samples.
    """

    source: str
    samples: int
    level_v: float
    voltage_v: np.ndarray
    mask: np.ndarray

    def describe(self) -> str:
        if self.samples == 0:
            return "no drive saturation found"
        return (
            f"drive saturated on {self.samples} samples at {self.level_v:.3g} V "
            f"(from the {self.source}); fitted with the applied voltage, those samples left "
            "out of the regressions"
        )


def detect_saturation(
    data: SampledRun,
    motor: MotorConstants,
    applied_voltage_v: np.ndarray | None = None,
    options: RegressorOptions = RegressorOptions(),
    delay_s: float = 0.0,
    held_mask: np.ndarray | None = None,
) -> SaturationReport:
    """Find the samples where the drive clipped (or current-limited) the command.

    With the drive's applied voltage in the log: where it differs from the command by more
    than 0.1 % (and 1 mV). Without it: the clip level ``V`` (30-95 % of ``max |u|``, a grid
    then a golden-section refinement) whose clipped command, with a least-squares fit on the
    unclipped samples, gives the smallest output-error residual, if that is less than half
    the unclipped one (a clip the model cannot otherwise explain). ``delay_s``: the delay
    both use.
    """
    u, theta, dt = _arrays(data)
    if applied_voltage_v is not None:
        applied = np.asarray(applied_voltage_v, dtype=float)
        if applied.shape != u.shape or not np.all(np.isfinite(applied)):
            raise ValueError("voltage_applied_v must be finite, one value per sample")
        mask = np.abs(applied - u) > SATURATION_TOLERANCE * np.maximum(np.abs(u), 1.0)
        level = float(np.max(np.abs(applied[mask]))) if mask.any() else math.nan
        return SaturationReport("applied voltage", int(mask.sum()), level, applied, mask)
    none = SaturationReport("none", 0, math.nan, u, np.zeros(u.size, dtype=bool))
    current = np.asarray(data.current_a, dtype=float)
    x0 = _initial_state(theta, current, dt)
    held = None if held_mask is None or not held_mask.any() else (held_mask, theta, current)

    def oe_rms(voltage: np.ndarray, exclude: np.ndarray | None) -> float:
        run = SyntheticRun(data.time_s, voltage, theta, current, 1.0 / dt)
        if held_mask is not None and held_mask.any():
            exclude = held_mask if exclude is None else (exclude | held_mask)
        try:
            reg_options = replace(options, exclude=exclude, delay_s=delay_s)
            fit = lsq_fit(build_regressor(run, motor, reg_options))
            plant = motor.plant(fit.p)
        except (ValueError, np.linalg.LinAlgError):
            return math.inf
        sim = simulate_model(
            plant,
            voltage,
            dt,
            *x0,
            coulomb_pos_nm=max(fit.coulomb_pos_nm, 0.0),
            coulomb_neg_nm=max(fit.coulomb_neg_nm, 0.0),
            delay_s=delay_s,
            held=held,
        )
        return float(np.sqrt(np.mean((sim.angle_rad - theta) ** 2)))

    magnitude = np.abs(u)
    top = float(magnitude.max())

    def clipped_rms(level: float) -> float:
        mask = magnitude > level * (1.0 + 1e-9)
        if level <= 0.0 or mask.sum() < max(3, u.size // 1000):
            return math.inf
        # the clipped command is the applied voltage if the level is right: no exclusion
        return oe_rms(np.clip(u, -level, level), None)

    base = oe_rms(u, None)
    grid = [top * f for f in np.arange(0.95, 0.29, -0.05)]
    values = [clipped_rms(level) for level in grid]
    k = int(np.argmin(values))
    if not math.isfinite(values[k]):
        return none
    lo, hi = grid[min(k + 1, len(grid) - 1)], grid[max(k - 1, 0)]
    golden = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    for _ in range(6):  # golden section between the grid neighbours of the best
        c1, c2 = b - golden * (b - a), a + golden * (b - a)
        if clipped_rms(c1) < clipped_rms(c2):
            b = c2
        else:
            a = c1
    best_level = 0.5 * (a + b)
    best = clipped_rms(best_level)
    if values[k] < best:
        best, best_level = values[k], grid[k]
    if not best < 0.5 * base:
        return none
    mask = magnitude > best_level * (1.0 + 1e-9)
    clipped = np.clip(u, -best_level, best_level)
    return SaturationReport("model residual", int(mask.sum()), best_level, clipped, mask)


@dataclass(frozen=True, eq=False)
class IdentificationReport:
    """Every method's result, and which one to apply.

    ``default_method`` is :data:`DEFAULT_METHOD` when it was run, else the first method run.
    ``model_adequacy_ratio``: output-error residual over the data's own noise floor
    (:func:`noise_floor_rad`); above :data:`MODEL_ADEQUACY_LIMIT` every flag is cleared.
    ``saturation``: what :func:`detect_saturation` found.
    """

    results: Mapping[str, MethodResult]
    default_method: str
    motor: MotorConstants
    rate_hz: float
    duration_s: float
    validation: Mapping[str, ValidationResult] = field(default_factory=dict)
    model_adequacy_ratio: float = math.nan
    saturation: SaturationReport | None = None
    noise_floor_rad: float = math.nan

    @property
    def best(self) -> MethodResult:
        return self.results[self.default_method]


def detect_end_stops(data: SampledRun, motor: MotorConstants, friction_nm: float) -> np.ndarray:
    """Samples where the bar is held at an end stop (a steering lock) the model does not have.

    Evidence: at the run's extreme angle (within two quanta), not moving over ±1 sample, the
    motor pushing outward harder than ``1.05 × friction_nm + 0.05`` N m (the largest dry
    friction, ``f₊`` or ``f₋``: friction alone could not hold it there), on at least three
    samples. Each such episode is extended over the neighbouring samples still at the
    extreme with the motor pushing outward at all, and the samples arriving and leaving.
    """
    _, theta, _ = _arrays(data)
    current = np.asarray(data.current_a, dtype=float)
    q = angle_quantum(theta)
    tol = max(2.0 * q, 1e-6)
    n = theta.size
    still = np.zeros(n, dtype=bool)
    still[1:-1] = np.abs(theta[2:] - theta[:-2]) <= tol
    torque = motor.N_1 * motor.k_t * current
    high = theta >= theta.max() - tol
    low = theta <= theta.min() + tol
    outward = (high & (torque > 0.0)) | (low & (torque < 0.0))
    limit = 1.05 * max(friction_nm, 0.0) + 0.05
    evidence = still & ((high & (torque > limit)) | (low & (torque < -limit)))
    if evidence.sum() < 3:
        return np.zeros(n, dtype=bool)
    candidate = (still & outward) | evidence
    held = evidence.copy()
    for _ in range(n):  # grow each episode through its contiguous candidates
        grown = held.copy()
        grown[1:] |= held[:-1] & candidate[1:]
        grown[:-1] |= held[1:] & candidate[:-1]
        if np.array_equal(grown, held):
            break
        held = grown
    extreme = high | low
    near = held.copy()
    near[1:] |= held[:-1]
    near[:-1] |= held[1:]
    return held | (near & extreme)


def noise_floor_rad(theta: np.ndarray, residual: np.ndarray) -> float:
    """What an adequate model's angle residual should be, for any angle sensor [rad].

    ``max(q/√12, white part of the residual, model floor)``: the encoder's rounding when the
    angle is quantized (``q`` its step), the residual's sample-to-sample white noise
    (:func:`_white_noise_std`: analogue noise, interpolation jitter, float32 rounding,
    quantization of a moving bar), and :data:`MODEL_NUMERICAL_FLOOR_RAD`. A model error is
    smooth, so it raises the residual but not this floor.
    """
    q = angle_quantum(theta)
    quantum = q / math.sqrt(12.0) if q > 1e-9 else 0.0
    return max(quantum, _white_noise_std(residual), MODEL_NUMERICAL_FLOOR_RAD)


def _delay_start(
    data: SampledRun,
    rig: MotorConstants,
    options: IdentificationOptions,
    exclude: np.ndarray,
    held_mask: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """``([J, β', β_s, Δ_s], d)`` to start the output-error fit from: for each delay of
    :data:`DELAY_GRID_S` the delay-aware least squares, then the one whose simulated angle is
    closest to the measured one."""
    u, theta, dt = _arrays(data)
    current = np.asarray(data.current_a, dtype=float)
    x0 = _initial_state(theta, current, dt)
    best: tuple[float, np.ndarray, float] | None = None
    grid = DELAY_GRID_S if options.fit_delay else (0.0,)
    if held_mask is not None:
        exclude = exclude | held_mask
    for d in grid:
        reg_options = replace(
            options.regressor,
            delay_s=d,
            asymmetric_friction=options.fit_asymmetry,
            exclude=exclude if exclude.any() else None,
        )
        try:
            fit = lsq_fit(build_regressor(data, rig, reg_options))
            plant = rig.plant(fit.p)
        except (ValueError, np.linalg.LinAlgError):
            continue
        sim = simulate_model(
            plant,
            u,
            dt,
            *x0,
            coulomb_pos_nm=max(fit.coulomb_pos_nm, 0.0),
            coulomb_neg_nm=max(fit.coulomb_neg_nm, 0.0),
            delay_s=d,
            held=None if held_mask is None or not held_mask.any() else (held_mask, theta, current),
        )
        cost = float(np.mean((sim.angle_rad - theta) ** 2))
        if best is None or cost < best[0]:
            best = (cost, np.array([*fit.p, fit.asymmetry_nm]), d)
    if best is None:
        return default_adaptive_params().p0, 0.0
    return best[1], best[2]


def identify_all(
    data: SampledRun,
    rig: MotorConstants,
    methods: Sequence[str] = METHODS,
    options: IdentificationOptions = IdentificationOptions(),
    validation: Mapping[str, SampledRun] | None = None,
    applied_voltage_v: np.ndarray | None = None,
) -> IdentificationReport:
    """Identify ``[J_eq, β'_eq, β_s]``, the friction asymmetry and the delay from a
    voltage-driven, hands-off run.

    Parameters
    ----------
    data : SampledRun
        The identification segment (paper: chirp 0.1-2 Hz, 3 V, 100 Hz).
    rig : MotorConstants
        ``R, L, k_t, k_e, N_1`` (RIG.toml).
    methods : sequence of str
        Any of ``"adaptive", "lsq", "output-error"``. The least-squares and output-error
        fits are always computed: the first is the output-error start, the second the
        model-adequacy test that gates every flag and the source of the delay the
        regressions use.
    options : IdentificationOptions
    validation : mapping of name to SampledRun, optional
        Validation segments; each is simulated with the default method's estimate.
    applied_voltage_v : ndarray, optional
        The drive's applied voltage, when the log has it (saturation detection).

    Returns
    -------
    IdentificationReport
    """
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"methods must be a non-empty subset of {METHODS}, got {list(methods)}")
    u, theta_all, dt = _arrays(data)
    current_all = np.asarray(data.current_a, dtype=float)
    no_saturation = SaturationReport("none", 0, math.nan, u, np.zeros(u.size, dtype=bool))
    if applied_voltage_v is not None:
        saturation = detect_saturation(data, rig, applied_voltage_v, options.regressor)
    else:
        saturation = no_saturation

    # An end stop holds the bar where the model would move it: find it (the regression needs
    # nothing, stuck samples are masked out of it; the simulation restarts from the data)
    # friction from the samples away from the extreme angles (an end stop's impacts would
    # spoil the regression)
    tol = max(2.0 * angle_quantum(theta_all), 1e-6)
    extremes = (theta_all >= theta_all.max() - tol) | (theta_all <= theta_all.min() + tol)
    try:
        first_lsq = lsq_fit(
            build_regressor(data, rig, replace(options.regressor, exclude=extremes))
        )
    except ValueError:  # too little left: take the whole run
        first_lsq = lsq_fit(build_regressor(data, rig, options.regressor))
    held_mask = detect_end_stops(data, rig, float(first_lsq.p[2]) + abs(first_lsq.asymmetry_nm))

    def fit_output_error(
        run: SampledRun, start: np.ndarray, delay0: float, clip: float | None = None
    ) -> MethodResult:
        return output_error_fit(
            run,
            rig,
            [*start[:4], delay0],
            options.output_error,
            fit_delay=options.fit_delay,
            fit_asymmetry=options.fit_asymmetry,
            held_mask=held_mask,
            clip_level_v=clip,
        )

    def first_fit(
        sat: SaturationReport,
    ) -> tuple[SampledRun, MethodResult, float, float, SaturationReport]:
        run = data
        if sat.samples:
            run = SyntheticRun(
                np.asarray(data.time_s, dtype=float), sat.voltage_v, theta_all, current_all, 1 / dt
            )
        start, delay0 = _delay_start(run, rig, options, sat.mask, held_mask)
        if sat.source == "model residual":  # the clip level is fitted with the rest
            oe = fit_output_error(data, start, delay0, clip=sat.level_v)
            level = float(oe.fit["clip_level_v"])
            mask = np.abs(u) > level * (1.0 + 1e-9)
            sat = SaturationReport(
                "model residual", int(mask.sum()), level, np.clip(u, -level, level), mask
            )
            run = SyntheticRun(
                np.asarray(data.time_s, dtype=float), sat.voltage_v, theta_all, current_all, 1 / dt
            )
        else:
            oe = fit_output_error(run, start, delay0)
        floor = noise_floor_rad(theta_all, _oe_residual(run, rig, oe, options, held_mask))
        return run, oe, floor, float(oe.fit["residual_rms_rad"] / floor), sat

    data, output_error, floor, adequacy, saturation = first_fit(saturation)
    if applied_voltage_v is None and adequacy > MODEL_ADEQUACY_LIMIT:
        # the model does not explain the run: is it a drive that clipped the command?
        found = detect_saturation(
            data, rig, None, options.regressor, output_error.delay_s, held_mask
        )
        if found.samples:
            candidate = first_fit(found)
            if candidate[3] < adequacy:
                data, output_error, floor, adequacy, saturation = candidate
    exclude = saturation.mask | held_mask
    q = angle_quantum(theta_all)
    measured_white = float(output_error.fit["white_noise_rad"])
    # sensor noise beyond what the quantum itself explains (analogue noise, jitter)
    white_noise = measured_white if measured_white > 1.2 * q / math.sqrt(12.0) else 0.0

    def regressor(run: SampledRun, delay_s: float) -> Regressor:
        reg_options = replace(
            options.regressor,
            delay_s=delay_s,
            asymmetric_friction=options.fit_asymmetry,
            exclude=exclude if exclude.any() else None,
        )
        return build_regressor(run, rig, reg_options)

    def with_delay(result: MethodResult, delay_s: float) -> MethodResult:
        return replace(result, delay_s=float(delay_s), delay_fitted=False)

    delay = output_error.delay_s

    def refit_lsq(run: SampledRun) -> MethodResult:
        return with_delay(lsq_fit(regressor(run, delay)), delay)

    def refit_adaptive(run: SampledRun) -> MethodResult:
        reg = regressor(run, delay)
        return with_delay(
            adaptive_fit(reg, options.adaptive, passes=options.adaptive_passes), delay
        )

    def refit_output_error(run: SampledRun) -> MethodResult:
        # the self-check's refits start at the answer: a looser stop is enough (1e-6 relative)
        seed = np.array([*output_error.p, output_error.asymmetry_nm])
        return output_error_fit(
            run,
            rig,
            [*seed[:4], output_error.delay_s],
            replace(options.output_error, xtol=1e-6),
            fit_delay=options.fit_delay,
            fit_asymmetry=options.fit_asymmetry,
            held_mask=held_mask,
        )

    refits: dict[str, Callable[[SampledRun], MethodResult]] = {
        "adaptive": refit_adaptive,
        "lsq": refit_lsq,
        "output-error": refit_output_error,
    }
    results: dict[str, MethodResult] = {}
    for method in METHODS:
        if method not in methods:
            continue
        result = output_error if method == "output-error" else refits[method](data)
        if options.self_check:
            result = self_check(result, data, rig, refits[method], white_noise, held_mask)
        result = replace(result, fit={**result.fit, "end_stop_samples": int(held_mask.sum())})
        results[method] = assess(result, adequacy, floor, saturation)
    ordered = {m: results[m] for m in METHODS if m in results}
    default = DEFAULT_METHOD if DEFAULT_METHOD in ordered else next(iter(ordered))
    checks: dict[str, ValidationResult] = {}
    plant = _plant_or_none(rig, ordered[default].p)
    if validation and plant is not None:
        checks = {name: validate(plant, run) for name, run in validation.items()}
    return IdentificationReport(
        results=ordered,
        default_method=default,
        motor=rig,
        rate_hz=1.0 / dt,
        duration_s=u.size * dt,
        validation=checks,
        model_adequacy_ratio=adequacy,
        saturation=saturation,
        noise_floor_rad=floor,
    )


def _oe_residual(
    data: SampledRun,
    rig: MotorConstants,
    result: MethodResult,
    options: IdentificationOptions,
    held_mask: np.ndarray | None = None,
) -> np.ndarray:
    """The output-error residual of ``result`` on ``data`` (simulated − measured angle)."""
    u, theta, dt = _arrays(data)
    current = np.asarray(data.current_a, dtype=float)
    motor = _oe_motor(rig, options.output_error.include_inductance)
    plant = _plant_or_none(motor, result.p)
    if plant is None:
        return np.zeros_like(theta)
    sim = simulate_model(
        plant,
        u,
        dt,
        *_initial_state(theta, current, dt),
        coulomb_pos_nm=max(result.coulomb_pos_nm, 0.0),
        coulomb_neg_nm=max(result.coulomb_neg_nm, 0.0),
        delay_s=result.delay_s,
        held=None if held_mask is None or not held_mask.any() else (held_mask, theta, current),
    )
    return sim.angle_rad - theta


EXTENDED_NAMES = ("J_eq", "beta_eq_prime", "beta_s", "coulomb_pos", "coulomb_neg", "delay")


def assess(
    result: MethodResult, adequacy: float, floor_rad: float, saturation: SaturationReport
) -> MethodResult:
    """Honest standard errors, and the well-determined flag of every parameter with its reason.

    * ``std`` becomes ``sqrt(σ_stat² + (t₃/3 · self-check rms)² + (MODEL_MISMATCH_REL_STD ·
      value)²)``: the statistical standard error (Newey-West) assumes the equation exact;
      the self-check measures how far the method is from that at this excitation, rate and
      sensor, the floor how far the model is from an independently integrated rig; all
      belong in its uncertainty (``fit["statistical_std_*"]`` keeps the first);
    * a parameter is well determined when ``|bias| + 2 σ_stat + |unconverged|`` is below 2 %
      of its value (1 ms for the delay), the delay was fitted by this method, and the model
      is adequate (output-error residual ≤ :data:`MODEL_ADEQUACY_LIMIT` × the noise floor).
    """
    stat = np.asarray(result.std, dtype=float)
    bias = np.asarray(result.self_check_bias, dtype=float)
    spread: np.ndarray = np.array(
        [result.fit.get(f"self_check_rms_{name}", math.nan) for name in PARAMETER_NAMES]
    )
    spread = SELF_CHECK_T_FACTOR * np.where(np.isfinite(spread), spread, 0.0)
    floor = MODEL_MISMATCH_REL_STD * np.abs(np.asarray(result.p, dtype=float))
    honest = np.sqrt(stat**2 + spread**2 + floor**2)
    fit = dict(result.fit)
    for name, value in zip(PARAMETER_NAMES, stat, strict=True):
        fit[f"statistical_std_{name}"] = float(value)
    fit["model_adequacy_ratio"] = adequacy
    fit["noise_floor_rad"] = floor_rad
    fit["saturated_samples"] = int(saturation.samples)
    fit["saturation_level_v"] = saturation.level_v
    fit["saturation_source"] = saturation.source
    fit["delay_fitted"] = bool(result.delay_fitted)

    reasons: dict[str, str] = {}
    values = {
        "J_eq": result.p[0],
        "beta_eq_prime": result.p[1],
        "beta_s": result.p[2],
        "coulomb_pos": result.coulomb_pos_nm,
        "coulomb_neg": result.coulomb_neg_nm,
        "delay": result.delay_s,
    }
    asym_bias, delay_bias = (float(v) for v in result.extra_bias)
    delay_std = float(result.extra_std[1])
    pos_std, neg_std = result.coulomb_std_nm()
    budgets = dict(zip(("J_eq", "beta_eq_prime", "beta_s"), error_budget(result), strict=True))
    conv = np.abs(result.unconverged)
    budgets["coulomb_pos"] = abs(bias[2] + asym_bias) + 2.0 * pos_std + conv[2]
    budgets["coulomb_neg"] = abs(bias[2] - asym_bias) + 2.0 * neg_std + conv[2]
    budgets["delay"] = abs(delay_bias) + 2.0 * delay_std
    inadequate = math.isfinite(adequacy) and adequacy > MODEL_ADEQUACY_LIMIT
    guessed_clip = saturation.source == "model residual" and saturation.samples > 0
    for name in EXTENDED_NAMES:
        value, budget = float(values[name]), float(budgets[name])
        if inadequate:
            reasons[name] = (
                f"model inadequate: the output-error residual is {adequacy:.3g} times the "
                f"data's noise floor {floor_rad:.3g} rad (limit {MODEL_ADEQUACY_LIMIT:g}); the "
                "rig does something the model does not"
            )
        elif guessed_clip:
            reasons[name] = (
                f"the drive saturated on {saturation.samples} samples and the log has no "
                f"applied voltage: the clip level ({saturation.level_v:.3g} V) was estimated "
                "from the residual and the parameters depend on it; log voltage_applied_v"
            )
        elif name == "delay" and not result.delay_fitted:
            reasons[name] = "not fitted by this method: the output-error fit's delay is used"
        elif not math.isfinite(budget):
            reasons[name] = "no error budget: self-check, standard error or convergence missing"
        elif name == "delay":
            if budget >= DELAY_TOLERANCE_S:
                reasons[name] = (
                    f"error budget {1e3 * budget:.3g} ms is not below "
                    f"{1e3 * DELAY_TOLERANCE_S:g} ms"
                )
        elif value <= 0.0:
            reasons[name] = "estimate is not positive"
        elif budget >= WELL_DETERMINED_REL_ERROR * abs(value):
            reasons[name] = (
                f"error budget {100 * budget / abs(value):.3g} % (|self-check bias| + 2 σ + "
                f"|unconverged|) is not below {100 * WELL_DETERMINED_REL_ERROR:g} %"
            )
    flags = tuple(name not in reasons for name in ("J_eq", "beta_eq_prime", "beta_s"))
    extra_flags = {name: name not in reasons for name in ("coulomb_pos", "coulomb_neg", "delay")}
    friction_spread = SELF_CHECK_T_FACTOR * np.array(
        [
            result.fit.get("self_check_rms_beta_s", 0.0),
            result.fit.get("self_check_rms_asymmetry", 0.0),
        ]
    )
    extra_honest = np.sqrt(
        np.asarray(result.extra_std, dtype=float) ** 2
        + friction_spread[1] ** 2 * np.array([1, 0])
        + (SELF_CHECK_T_FACTOR * result.fit.get("self_check_rms_delay", 0.0)) ** 2
        * np.array([0, 1])
    )
    friction_cov = np.asarray(result.friction_cov, dtype=float) + np.diag(
        friction_spread**2 + np.array([floor[2] ** 2, 0.0])  # f± = β_s ± Δ_s inherit β_s's
    )
    return replace(
        result,
        std=honest,
        extra_std=extra_honest,
        friction_cov=friction_cov,
        well_determined=flags,  # type: ignore[arg-type]
        extra_well_determined=extra_flags,
        reasons=reasons,
        fit=fit,
    )


def result_to_jsonable(result: MethodResult) -> dict[str, Any]:
    """A method's result as plain JSON values (no NaN: missing figures become ``None``)."""

    def clean(v: float) -> float | None:
        return float(v) if math.isfinite(v) else None

    out: dict[str, Any] = {
        "method": result.method,
        "p": {n: float(v) for n, v in zip(PARAMETER_NAMES, result.p, strict=True)},
        "std": {n: clean(v) for n, v in zip(PARAMETER_NAMES, result.std, strict=True)},
        "self_check_bias": {
            n: clean(v) for n, v in zip(PARAMETER_NAMES, result.self_check_bias, strict=True)
        },
        "unconverged": {
            n: clean(v) for n, v in zip(PARAMETER_NAMES, result.unconverged, strict=True)
        },
        "error_budget": {
            n: clean(v) for n, v in zip(PARAMETER_NAMES, error_budget(result), strict=True)
        },
        "well_determined": dict(zip(PARAMETER_NAMES, result.well_determined, strict=True)),
        "fit": {k: (clean(v) if isinstance(v, float) else v) for k, v in result.fit.items()},
    }
    if result.history is not None:
        out["history"] = {
            "time_s": result.history.time_s.tolist(),
            "p": result.history.p.tolist(),
        }
    return out


def validation_to_jsonable(v: ValidationResult) -> dict[str, Any]:
    """Validation figures (not the arrays) as plain JSON values."""
    return {
        "nrmse_angle": v.nrmse_angle if math.isfinite(v.nrmse_angle) else None,
        "nrmse_velocity": v.nrmse_velocity if math.isfinite(v.nrmse_velocity) else None,
        "velocity_cutoff_hz": v.cutoff_hz,
        "samples": int(v.time_s.size),
    }
