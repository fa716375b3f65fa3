"""The report's computations: the data of every figure and every number, without matplotlib.

Each study is one function returning a frozen dataclass of arrays and figures; nothing here
draws or writes files. Every run is deterministic: the simulated rig draws its sensor noise from
the seed of ``config/handlebar.toml`` (the identification's validation runs from the next two
seeds, so their noise is independent of the identification run's).

Studies
-------
:func:`sharp_step`
    Paper Fig. 3: the virtual motorcycle's steer, roll and yaw after a 10 N m rider step.
:func:`sharp_sweep`, :func:`sharp_facts`
    Eigenvalues against speed, stability changes; the modes, the torque→yaw zeros and the
    leading numerator coefficient at 20 m/s next to the paper's.
:func:`identification_study`
    Section 4.2 and Fig. 5-6: the three identification methods on a simulated chirp run,
    each validated on the Fig. 5 chirp and the Fig. 6 rectangle; the adaptive law's history.
:func:`closed_loop_step`
    Fig. 8-9: the console itself (lockstep simulated rig, RUN mode) under a 10 N m rider step:
    the three estimates against the true torque, and the PID tracking δ.
:func:`blocked_pwm`
    Fig. 10-12: section 5's experiment (40 % / 5 V PWM, handlebar blocked by the rider) on the
    simulator, replayed through the console's estimator bank.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from backend.control.blocks import (
    ControlDesign,
    estimators_initial,
    estimators_step,
)
from backend.control.identification_analysis import motor_constants
from backend.control.telemetry import TelemetrySample
from backend.rigfile import HandlebarConfig, RigConstants
from backend.runio import RunData
from backend.settings import Settings
from backend.simulation_runs import simulate_run_columns
from core import friction as fr
from core import identification as ident
from core import observer as ob
from core import pid, sharp, signals
from core import sharp_analysis as sa
from core.handlebar import HandlebarParams
from core.rider import RiderProfile
from core.rig_sim import RigSample, rig_sim_params_from_config

# The paper's numbers (section 3, section 5).
PAPER_SPEED_M_S = 20.0
PAPER_STEP_TORQUE_NM = 10.0
PAPER_RHP_ZERO_RAD_S = 78.349
PAPER_LEADING_COEFFICIENT = -0.055
PAPER_YAW_NUMERATOR = (-0.055, -3.13, 239.4, 2.64e4, 4.58e4)  # printed after Fig. 3

ESTIMATORS = ("Luenberger", "direct", "Kalman")
OBSERVERS = ("Luenberger", "Kalman")


def rms(x: np.ndarray) -> float:
    """Root mean square; ``nan`` for an empty array."""
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


def sign_changes(time_s: np.ndarray, y: np.ndarray) -> list[float]:
    """Times where ``y`` changes sign, by linear interpolation between samples (exact zeros
    at the first sample are not counted)."""
    t = np.asarray(time_s, dtype=float)
    y = np.asarray(y, dtype=float)
    out = []
    for k in np.flatnonzero(np.sign(y[:-1]) * np.sign(y[1:]) < 0.0):
        out.append(float(t[k] - y[k] * (t[k + 1] - t[k]) / (y[k + 1] - y[k])))
    return out


# ----------------------------------------------------------------------- Sharp, Fig. 3


@dataclass(frozen=True, eq=False)
class SharpStep:
    """Response of the virtual motorcycle to a rider-torque step from straight running."""

    speed_m_s: float
    torque_nm: float
    dt: float
    time_s: np.ndarray
    steer_rad: np.ndarray  # δ
    roll_rad: np.ndarray  # φ
    yaw_rad: np.ndarray  # ψ

    @property
    def steer_peak(self) -> tuple[float, float]:
        """``(time [s], δ [rad])`` of the largest positive steer angle."""
        k = int(np.argmax(self.steer_rad))
        return float(self.time_s[k]), float(self.steer_rad[k])

    def at(self, t_s: float) -> tuple[float, float, float]:
        """``(δ, φ, ψ)`` [rad] at the sample nearest ``t_s``."""
        k = int(np.argmin(np.abs(self.time_s - t_s)))
        return float(self.steer_rad[k]), float(self.roll_rad[k]), float(self.yaw_rad[k])


def sharp_step(
    p: sharp.SharpParams,
    speed_m_s: float = PAPER_SPEED_M_S,
    torque_nm: float = PAPER_STEP_TORQUE_NM,
    duration_s: float = 3.0,
    dt: float = 1e-3,
) -> SharpStep:
    """Fig. 3: ``core.sharp``'s exact ZOH model stepped with a constant rider torque.

    A constant input is exactly a zero-order hold, so the samples are exact.
    """
    model = sharp.discretize(p, speed_m_s, dt)
    n = round(duration_s / dt)
    x = sharp.initial_state()
    states = np.empty((n + 1, sharp.N_STATES))
    states[0] = x
    for k in range(n):
        x = sharp.step(model, x, torque_nm)
        states[k + 1] = x
    return SharpStep(
        speed_m_s=float(speed_m_s),
        torque_nm=float(torque_nm),
        dt=float(dt),
        time_s=np.arange(n + 1) * dt,
        steer_rad=states[:, sharp.DELTA],
        roll_rad=states[:, sharp.PHI],
        yaw_rad=states[:, sharp.PSI],
    )


@dataclass(frozen=True)
class StabilityChange:
    """A mode's growth rate crosses zero at ``speed_m_s``; ``stable_above`` just faster."""

    mode: str
    speed_m_s: float
    stable_above: bool


@dataclass(frozen=True, eq=False)
class SpeedSweep:
    """Eigenvalues of eq. (1) over speed, each column one mode followed by continuity."""

    speeds_m_s: np.ndarray
    eigenvalues: np.ndarray  # (n_speeds, 8), complex [1/s]
    names: tuple[str, ...]  # mode of each column
    stability_changes: Mapping[str, tuple[float, ...]]  # mode -> speeds [m/s]
    stable_ranges: tuple[tuple[float, float], ...]  # every mode stable [m/s]
    changes: tuple[StabilityChange, ...]  # weave, capsize, wobble, in that order


def sharp_sweep(
    p: sharp.SharpParams, speed_min_m_s: float = 0.5, speed_max_m_s: float = 60.0, n: int = 600
) -> SpeedSweep:
    """Modes tracked over ``[speed_min, speed_max]`` and where each crosses the imaginary axis."""
    speeds = np.linspace(speed_min_m_s, speed_max_m_s, n)
    lams, names = sa.track_modes(p, speeds)
    crossings = sa.stability_changes(p, speed_min_m_s, speed_max_m_s)
    changes = []
    for mode in ("weave", "capsize", "wobble"):
        for u in crossings.get(mode, ()):
            above = [m.real for m in sa.named_modes(p, u * 1.001) if m.name == mode]
            changes.append(StabilityChange(mode, float(u), max(above) < 0.0))
    return SpeedSweep(
        speeds_m_s=speeds,
        eigenvalues=lams,
        names=names,
        stability_changes=crossings,
        stable_ranges=tuple(sa.stable_speed_ranges(p, speed_min_m_s, speed_max_m_s)),
        changes=tuple(changes),
    )


@dataclass(frozen=True, eq=False)
class SharpFacts:
    """The paper's checkable numbers of section 3, from ``core.sharp_analysis``."""

    speed_m_s: float
    modes: tuple[sa.Mode, ...]
    yaw_zeros: np.ndarray  # [1/s]
    leading_coefficient: float  # ψ̈(0⁺)/τ [rad/s² per N m]
    numerator_degree: int
    denominator_degree: int
    fast_rhp_zero_rad_s: float  # the zero the paper quotes (78.349)
    slow_rhp_zeros_rad_s: tuple[float, ...]  # other right-half-plane zeros
    fast_rhp_zero_15_m_s: float  # the same zero at 15 m/s
    paper_polynomial_rhp_root: float  # root of the printed numerator as printed
    paper_polynomial_rhp_root_ours: float  # ... with our leading coefficient in its place


def _largest_positive_real(z: np.ndarray) -> float:
    real = [w.real for w in z if abs(w.imag) <= 1e-9 * max(1.0, abs(w)) and w.real > 0.0]
    if not real:
        raise ArithmeticError("no right-half-plane real zero")
    return float(max(real))


def sharp_facts(p: sharp.SharpParams, speed_m_s: float = PAPER_SPEED_M_S) -> SharpFacts:
    """Modes, torque→yaw zeros and leading coefficient at ``speed_m_s``, and the paper's."""
    zeros = sa.yaw_zeros(p, speed_m_s)
    num, den = sa.yaw_transfer_function(p, speed_m_s)
    fast = _largest_positive_real(zeros)
    slow = tuple(
        float(w.real)
        for w in zeros
        if abs(w.imag) <= 1e-9 * max(1.0, abs(w)) and 0.0 < w.real < fast
    )
    leading = sa.yaw_initial_accel_per_nm(p)
    printed = np.array(PAPER_YAW_NUMERATOR)
    ours = printed.copy()
    ours[0] = leading
    return SharpFacts(
        speed_m_s=float(speed_m_s),
        modes=sa.named_modes(p, speed_m_s),
        yaw_zeros=zeros,
        leading_coefficient=leading,
        numerator_degree=len(num) - 1,
        denominator_degree=len(den) - 1,
        fast_rhp_zero_rad_s=fast,
        slow_rhp_zeros_rad_s=slow,
        fast_rhp_zero_15_m_s=_largest_positive_real(sa.yaw_zeros(p, 15.0)),
        paper_polynomial_rhp_root=_largest_positive_real(np.roots(printed)),
        paper_polynomial_rhp_root_ours=_largest_positive_real(np.roots(ours)),
    )


# ------------------------------------------------------------ identification, Fig. 5-6


@dataclass(frozen=True, eq=False)
class IdentificationStudy:
    """Section 4.2 on the simulator: three methods, truth, validation of each (Fig. 5-6).

    ``validation[method][run]`` is ``None`` when the method's estimate is not a valid plant
    (``β'_eq`` below the back-EMF damping).
    """

    truth: np.ndarray  # [J_eq, β'_eq, β_s] of the simulated rig
    runs: Mapping[str, RunData]  # "identification", "validation_chirp", "validation_rectangle"
    report: ident.IdentificationReport
    validation: Mapping[str, Mapping[str, ident.ValidationResult | None]]
    seed: int
    adaptive_from: Mapping[float, ident.MethodResult]  # start p0 × factor -> result


ADAPTIVE_START_FACTORS = (0.5, 2.0)  # extra starts of eq. (9), relative to its default p0


IDENTIFICATION_RUN = "identification"
VALIDATION_RUNS = ("validation_chirp", "validation_rectangle")
RECTANGLE_DURATION_S = 20.0  # five periods of the 4 s rectangle


def _simulated_run(
    plant: HandlebarParams, sensors: HandlebarConfig, voltage: np.ndarray, dt: float, seed: int
) -> RunData:
    sim = rig_sim_params_from_config(plant, sensors)
    cols = simulate_run_columns(sim, voltage, RiderProfile("hands_off"), dt, seed)
    return RunData(
        time_s=cols["time_s"],
        voltage_v=cols["voltage_v"],
        angle_rad=cols["angle_rad"],
        current_a=cols["current_a"],
        rate_hz=1.0 / dt,
        source="simulated",
    )


def identification_study(
    plant: HandlebarParams, sensors: HandlebarConfig, rig: RigConstants, rate_hz: float
) -> IdentificationStudy:
    """Simulate the paper's identification and validation runs, identify, validate.

    Runs (hands off, open loop): the identification chirp 0.1-2 Hz, 3 V, 60 s (section 4.2);
    the validation chirp 0.1-4 Hz, 1 V, 60 s (Fig. 5); the bipolar rectangle 1 V, period 4 s,
    20 s (Fig. 6). Every method is validated, as the console does
    (``backend.control.identification_analysis``).
    """
    dt = 1.0 / rate_hz
    seed = sensors.seed
    specs: dict[str, tuple[signals.SignalSpec, float]] = {
        IDENTIFICATION_RUN: (signals.IDENTIFICATION_CHIRP, signals.IDENTIFICATION_CHIRP.duration_s),
        "validation_chirp": (signals.VALIDATION_CHIRP, signals.VALIDATION_CHIRP.duration_s),
        "validation_rectangle": (signals.VALIDATION_RECTANGLE, RECTANGLE_DURATION_S),
    }
    runs = {}
    for offset, (name, (spec, duration)) in enumerate(specs.items()):
        t = np.arange(round(duration / dt)) * dt
        runs[name] = _simulated_run(
            plant, sensors, np.asarray(signals.evaluate(spec, t)), dt, seed + offset
        )
    motor = motor_constants(rig)
    options = ident.IdentificationOptions()
    report = ident.identify_all(runs[IDENTIFICATION_RUN], motor, options=options)
    # The adaptive law from far starts too: convergence, not just staying near a good guess.
    regression = ident.build_regressor(runs[IDENTIFICATION_RUN], motor, options.regressor)
    law = options.adaptive if options.adaptive is not None else ident.default_adaptive_params()
    adaptive_from = {
        factor: ident.adaptive_fit(
            regression, replace(law, p0=factor * law.p0), passes=options.adaptive_passes
        )
        for factor in ADAPTIVE_START_FACTORS
    }
    validation: dict[str, dict[str, ident.ValidationResult | None]] = {}
    for method, result in report.results.items():
        try:
            model = motor.plant(result.p)
        except ValueError:
            validation[method] = dict.fromkeys(VALIDATION_RUNS)
            continue
        validation[method] = {name: ident.validate(model, runs[name]) for name in VALIDATION_RUNS}
    return IdentificationStudy(
        truth=np.array([plant.J_eq, plant.beta_eq_prime, plant.beta_s]),
        runs=runs,
        report=report,
        validation=validation,
        seed=seed,
        adaptive_from=adaptive_from,
    )


# ------------------------------------------------------------------ estimators, Fig. 8-9


@dataclass(frozen=True)
class EstimatorMetrics:
    """One estimate against the true rider torque over a window after a step (N m, s)."""

    rms_nm: float
    rms_moving_nm: float
    rms_stuck_nm: float
    max_stuck_nm: float
    settling_s: float  # 5 % band, from the step onset (inf: never)
    overshoot: float  # fraction of the step
    stuck_share: float  # of the window, by the simulator's true state
    rms_beyond_band_nm: float  # error beyond the ±β_s the estimator reports while stuck
    jitter_nm: float  # white-noise std of the estimate, sqrt(mean(Δ²τ̂²)/6)


def jitter(x: np.ndarray) -> float:
    """White-noise standard deviation from the second difference (``var Δ²x = 6σ²`` for white
    ``x``): smooth estimates score low, noisy or chattering ones high."""
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(np.diff(x, 2) ** 2) / 6.0)) if x.size > 2 else math.nan


def beyond_band(error_nm: np.ndarray, band_nm: np.ndarray) -> np.ndarray:
    """``max(|error| − band, 0)``: the part of an error the estimator did not own up to."""
    return np.maximum(np.abs(error_nm) - np.asarray(band_nm, dtype=float), 0.0)


def estimator_metrics(
    time_s: np.ndarray,
    truth_nm: np.ndarray,
    estimate_nm: np.ndarray,
    true_stuck: np.ndarray,
    band_nm: np.ndarray,
    step_nm: float,
    window_s: float,
) -> EstimatorMetrics:
    """Errors over ``0 ≤ t ≤ window_s`` (``t`` from the step onset); settling and overshoot
    of the estimate relative to its mean before the step (as bench/bench_estimation.py)."""
    t = np.asarray(time_s, dtype=float)
    est = np.asarray(estimate_nm, dtype=float)
    err = est - np.asarray(truth_nm, dtype=float)
    stuck = np.asarray(true_stuck, dtype=bool)
    inside = (t >= -1e-9) & (t <= window_s + 1e-9)
    before = t < -1e-9
    base = float(np.mean(est[before])) if before.any() else 0.0
    settling, overshoot = ob.response_metrics(t[inside], est[inside] - base, step_nm, band=0.05)
    s_in, m_in = inside & stuck, inside & ~stuck
    return EstimatorMetrics(
        rms_nm=rms(err[inside]),
        rms_moving_nm=rms(err[m_in]),
        rms_stuck_nm=rms(err[s_in]),
        max_stuck_nm=float(np.max(np.abs(err[s_in]))) if s_in.any() else math.nan,
        settling_s=settling,
        overshoot=overshoot,
        stuck_share=float(np.mean(stuck[inside])),
        rms_beyond_band_nm=rms(beyond_band(err, band_nm)[inside]),
        jitter_nm=jitter(est[inside]),
    )


@dataclass(frozen=True, eq=False)
class ClosedLoopRun:
    """The console in RUN mode under a rider-torque step (paper Fig. 7, 8, 9).

    Time is relative to the step onset (the start of the first period with rider torque).
    """

    time_s: np.ndarray
    dt: float
    speed_m_s: float
    step_nm: float
    window_s: float
    true_torque_nm: np.ndarray  # mean over the period ending at each sample
    estimates_nm: Mapping[str, np.ndarray]  # ESTIMATORS
    true_stuck: np.ndarray  # the simulator's state at each sample
    band_nm: np.ndarray  # ±β_s while the estimators take the bar as stuck (same detector)
    steer_ref_rad: np.ndarray  # δ (the blend is over, no clamp reached)
    steer_angle_rad: np.ndarray  # θ_h, encoder
    roll_rad: np.ndarray
    voltage_v: np.ndarray
    design: ControlDesign
    gains: pid.PidGains
    poles_one_delay: np.ndarray  # closed-loop z of the PID, one sample of command delay
    poles_no_delay: np.ndarray
    metrics: Mapping[str, EstimatorMetrics]

    @property
    def tracking_error_rad(self) -> np.ndarray:
        """``δ − θ_h`` at each sample [rad]."""
        return self.steer_ref_rad - self.steer_angle_rad


class ClosedLoopError(RuntimeError):
    """The console left RUN mode during the report's closed-loop run."""


def closed_loop_step(
    settings: Settings,
    step_nm: float = PAPER_STEP_TORQUE_NM,
    window_s: float = 3.0,
    lead_s: float = 0.5,
    controller_kind: str | None = None,
) -> ClosedLoopRun:
    """Run the console tick by tick (lockstep simulated rig, no threads, no viewer).

    Idle 0.2 s, arm, wait for the arm blend plus ``lead_s``, then the rider pushes
    ``step_nm`` for ``window_s``. Recorded from ``lead_s`` before the step. The console's
    data directory is a temporary one, so its parameters are Table 1 (the simulator's truth).
    Raises :class:`ClosedLoopError` if the loop leaves RUN mode (a fault).
    """
    from backend.console import Console  # the service stack: import only when used

    if controller_kind is not None:
        settings = settings.model_copy(
            update={"controller": settings.controller.model_copy(update={"kind": controller_kind})}
        )
    dt = 1.0 / settings.loop.rate_hz
    with tempfile.TemporaryDirectory(prefix="countersteer-report-") as data_dir:
        bound = settings.model_copy(
            update={"paths": settings.paths.model_copy(update={"data_dir": data_dir})}
        )
        console = Console(bound, lockstep=True, with_viewer=False)
        stepper = console.rig.stepper
        assert stepper is not None  # a lockstep console is refused without one
        try:

            def tick() -> tuple[TelemetrySample, RigSample]:
                console.heartbeat("report")  # this script is the operator: it holds the lease
                truth = stepper.advance()  # the drive does not move again within the tick
                return console.runtime.tick(), truth

            for _ in range(round(0.2 / dt)):
                tick()
            console.arm()
            for _ in range(math.ceil(settings.safety.arm_blend_s / dt) + 5):
                tick()
            console.set_rider(RiderProfile("step", torque_nm=step_nm, start_s=lead_s))
            recorded = [tick() for _ in range(round((lead_s + window_s) / dt) + 1)]
            design = console.runtime.design
            gains = console.gains
            plant = console.plant
        finally:
            console.stop()

    samples = [s for s, _ in recorded]
    bad = [s for s in samples if s.mode != "RUN"]
    if bad:
        raise ClosedLoopError(
            f"the console left RUN mode at t = {bad[0].time_s:.2f} s "
            f"(mode {bad[0].mode}, fault {bad[0].fault_code})"
        )

    def column(name: str) -> np.ndarray:
        return np.array([getattr(s, name) for s in samples], dtype=float)

    t_abs = column("time_s")
    truth = column("rider_torque_true_nm")
    first = int(np.argmax(truth > 0.5 * step_nm))
    t = t_abs - (t_abs[first] - dt)  # the torque acts from the start of that period
    estimates = {
        "Luenberger": column("rider_torque_luenberger_nm"),
        "direct": column("rider_torque_direct_nm"),
        "Kalman": column("rider_torque_kalman_nm"),
    }
    stuck = np.array([truth_sample.stuck for _, truth_sample in recorded], dtype=bool)
    band = column("rider_torque_band_nm")
    metrics = {
        name: estimator_metrics(t, truth, est, stuck, band, step_nm, window_s)
        for name, est in estimates.items()
    }
    return ClosedLoopRun(
        time_s=t,
        dt=dt,
        speed_m_s=float(design.bike.speed_m_s),
        step_nm=float(step_nm),
        window_s=float(window_s),
        true_torque_nm=truth,
        estimates_nm=estimates,
        true_stuck=stuck,
        band_nm=band,
        steer_ref_rad=column("steer_ref_rad"),
        steer_angle_rad=column("steer_angle_rad"),
        roll_rad=column("roll_rad"),
        voltage_v=column("motor_voltage_v"),
        design=design,
        gains=gains,
        poles_one_delay=pid.closed_loop_poles(plant, gains, dt, delay_samples=1),
        poles_no_delay=pid.closed_loop_poles(plant, gains, dt, delay_samples=0),
        metrics=metrics,
    )


# ------------------------------------------------------------ blocked PWM, Fig. 10-12


def observer_prior(
    obs: ob.TorqueObserver, s: ob.ObserverState, voltage_v: float, angle_rad: float
) -> np.ndarray:
    """The a-priori estimate ``x̄ = Ad x̂⁻ + Bd [u, τ_sp]`` that :func:`core.observer.
    observer_step` corrects with the measurement at ``angle_rad``: the one-step prediction
    of the predictor form (eq. 20)."""
    _, out = fr.friction_step(obs.friction, s.friction, angle_rad, obs.dt)
    return obs.Ad @ s.x_hat + obs.Bd @ np.array([voltage_v, out.tau_sp_nm])


@dataclass(frozen=True, eq=False)
class BlockedRun:
    """Section 5's experiment on the simulator, through the console's estimators.

    Row ``k`` is the measurement at ``time_s[k]``; ``true_torque_nm[k]`` the mean rider torque
    over the period ending there (what the estimate at ``k`` can have seen).
    """

    time_s: np.ndarray
    voltage_v: np.ndarray  # commanded, held over the period after each row
    angle_rad: np.ndarray  # encoder
    current_a: np.ndarray  # sensor
    true_angle_rad: np.ndarray
    true_current_a: np.ndarray
    true_torque_nm: np.ndarray
    true_stuck: np.ndarray
    torque_nm: Mapping[str, np.ndarray]  # ESTIMATORS
    band_nm: Mapping[str, np.ndarray]  # ESTIMATORS: ±β_s where each takes the bar as stuck
    angle_estimate_rad: Mapping[str, np.ndarray]  # OBSERVERS, after the measurement update
    current_estimate_a: Mapping[str, np.ndarray]
    angle_prediction_rad: Mapping[str, np.ndarray]  # OBSERVERS, before it (eq. 20)
    current_prediction_a: Mapping[str, np.ndarray]
    skip_s: float  # start-up left out of the figures' numbers

    @property
    def duration_s(self) -> float:
        """Length of the run [s]."""
        return float(self.time_s.size * (self.time_s[1] - self.time_s[0]))

    def window(self) -> np.ndarray:
        """Samples the numbers are taken over (after the start-up)."""
        return self.time_s >= self.skip_s - 1e-9


def blocked_pwm(
    design: ControlDesign,
    plant: HandlebarParams,
    sensors: HandlebarConfig,
    duration_s: float = 5.0,
    skip_s: float = 0.3,
) -> BlockedRun:
    """PWM 40 %, 5 V, period 1 s (``signals.OBSERVER_PWM``) into the simulated rig with the
    rider's grip blocking the bar (``RiderProfile("blocked")``: 300 N m/rad, 3 N m s/rad),
    estimators replayed exactly as the console runs them (``estimators_step``, the voltage
    of the previous period as input, at rest on the first sample)."""
    dt = design.dt
    n = round(duration_s / dt)
    t = np.arange(n) * dt
    voltage = np.asarray(signals.evaluate(signals.OBSERVER_PWM, t), dtype=float)
    sim = rig_sim_params_from_config(plant, sensors)
    # RUN.csv rows run one period behind the simulation (countersteer simulate does the same).
    cols = simulate_run_columns(sim, voltage, RiderProfile("blocked", start_s=dt), dt, sensors.seed)
    angle, current = cols["angle_rad"], cols["current_a"]
    torque = {name: np.empty(n) for name in ESTIMATORS}
    band = {name: np.empty(n) for name in ESTIMATORS}
    angle_post = {name: np.empty(n) for name in OBSERVERS}
    current_post = {name: np.empty(n) for name in OBSERVERS}
    angle_prior = {name: np.empty(n) for name in OBSERVERS}
    current_prior = {name: np.empty(n) for name in OBSERVERS}
    bank = design.estimators
    observers = {"Luenberger": bank.luenberger, "Kalman": bank.kalman}
    state = estimators_initial(bank, float(angle[0]), float(current[0]))
    held = 0.0  # the voltage over the period ending at row k: row k-1's (0 before the run)
    for k in range(n):
        th, i = float(angle[k]), float(current[k])
        priors = {
            "Luenberger": observer_prior(observers["Luenberger"], state.luenberger, held, th),
            "Kalman": observer_prior(observers["Kalman"], state.kalman, held, th),
        }
        state, est = estimators_step(bank, state, held, th, i)
        for name, e in (
            ("Luenberger", est.luenberger),
            ("direct", est.direct),
            ("Kalman", est.kalman),
        ):
            torque[name][k] = e.rider_torque_nm
            band[name][k] = e.band_nm
        for name, e in (("Luenberger", est.luenberger), ("Kalman", est.kalman)):
            angle_post[name][k] = e.angle_rad
            current_post[name][k] = e.current_a
            angle_prior[name][k] = priors[name][ob.O_THETA]
            current_prior[name][k] = priors[name][ob.O_CURRENT]
        held = float(voltage[k])
    truth = np.concatenate([[0.0], cols["rider_torque_true_nm"][:-1]])
    return BlockedRun(
        time_s=t,
        voltage_v=voltage,
        angle_rad=angle,
        current_a=current,
        true_angle_rad=cols["true_angle_rad"],
        true_current_a=cols["true_current_a"],
        true_torque_nm=truth,
        true_stuck=cols["stuck"].astype(bool),
        torque_nm=torque,
        band_nm=band,
        angle_estimate_rad=angle_post,
        current_estimate_a=current_post,
        angle_prediction_rad=angle_prior,
        current_prediction_a=current_prior,
        skip_s=float(skip_s),
    )


# ------------------------------------------------------------------------- everything


@dataclass(frozen=True, eq=False)
class ReportData:
    """Every study of the report."""

    settings: Settings
    plant: HandlebarParams
    sensors: HandlebarConfig
    sharp_params: sharp.SharpParams
    step: SharpStep
    sweep: SpeedSweep
    facts: SharpFacts
    identification: IdentificationStudy
    closed_loop: ClosedLoopRun  # the paper's PID (Fig. 8, 9 as in the paper)
    blocked: BlockedRun
    closed_loop_transparent: ClosedLoopRun | None = None  # same run, transparency controller
    haptic: Any = None  # backend.report.haptic.HapticStudy: Bode, robustness grid


def compute_report_data(
    settings: Settings,
    sharp_params: sharp.SharpParams,
    plant: HandlebarParams,
    sensors: HandlebarConfig,
    rig: RigConstants,
) -> ReportData:
    """Run every study (10-20 s on a 2-core machine)."""
    from backend.report import haptic as hs  # imports the console's blocks

    closed = closed_loop_step(settings, controller_kind="paper")
    transparent = closed_loop_step(settings, controller_kind="transparent")
    return ReportData(
        settings=settings,
        plant=plant,
        sensors=sensors,
        sharp_params=sharp_params,
        step=sharp_step(sharp_params),
        sweep=sharp_sweep(sharp_params),
        facts=sharp_facts(sharp_params),
        identification=identification_study(plant, sensors, rig, settings.loop.rate_hz),
        closed_loop=closed,
        blocked=blocked_pwm(closed.design, plant, sensors),
        closed_loop_transparent=transparent,
        haptic=hs.haptic_study(settings),
    )
