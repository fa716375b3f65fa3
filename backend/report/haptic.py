"""Haptic transparency studies (issue 12): step, sines, chirp, robustness grid, rest.

Shared by bench/bench_haptic.py (the table) and ``countersteer report`` (the figures). Every
case runs the blocks exactly as the console designs them (backend.control.blocks) for the
*nominal* plant, on the nonlinear rig simulator with the shipped constants
(core.haptic_sim.simulate_loop), or closes the loop as one linear system
(core.haptic_analysis) for poles and the frequency response.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from backend.control.blocks import TUNINGS, controller_from_settings, estimators_from_settings
from backend.rig.sim_drive import default_sim_params
from backend.rigfile import load_handlebar_toml
from backend.settings import Settings
from backend.sharp_config import load_sharp_params
from core import controllers as ctl
from core import haptic, pid, sharp
from core import haptic_analysis as ha
from core.handlebar import HandlebarParams
from core.haptic_sim import LoopBlocks, LoopTrace, simulate_loop
from core.observer import response_metrics
from core.rider import RiderProfile
from core.rig_sim import RigSimParams

KINDS = ("transparent", "paper")
STEP_NM = 10.0
LEAD_S = 0.5
WINDOW_S = 3.0
SINE_FREQUENCIES_HZ = (0.2, 0.5, 1.0, 2.0, 3.0)
SINE_NM = 5.0
# the robustness grid
PARAM_FACTORS = (0.7, 1.0, 1.3)
HAND_STIFFNESS = (0.0, 100.0, 250.0, 500.0)
HAND_DAMPING = (0.0, 5.0, 10.0)
HAND_INERTIA = (0.0, 0.025, 0.05)
GAIN_BOUND_DB = 1.0
PHASE_BOUND_DEG = 10.0


def with_controller(settings: Settings, **tuning: float) -> Settings:
    """``settings`` with ``[controller]`` values replaced (e.g. ``**ROBUST_TUNING``)."""
    return settings.model_copy(update={"controller": settings.controller.model_copy(update=tuning)})


def loop_blocks(
    settings: Settings, kind: str, speed_m_s: float, designed_delay_s: float = 0.0
) -> LoopBlocks:
    """The console's blocks for ``kind`` at ``speed_m_s``, designed for the nominal plant
    measured ``designed_delay_s`` late (as the console designs them for an identified delay)
    plus the settings' ``[controller] delay_margin_s``."""
    designed_delay_s += settings.controller.delay_margin_s
    sim = default_sim_params()
    plant = sim.plant
    dt = 1.0 / settings.loop.rate_hz
    bank_kind, tr_gains = controller_from_settings(settings)
    del bank_kind
    estimators = estimators_from_settings(
        settings, plant=plant, dt=dt, sensors=load_handlebar_toml(), delay_s=designed_delay_s
    )
    est = estimators.luenberger if settings.observer.kind == "luenberger" else estimators.kalman
    bank = ctl.design_bank(
        kind,
        plant,
        dt,
        pid.PidGains(**settings.pid.model_dump()),
        tr_gains,
        encoder_quantum_rad=sim.encoder_quantum_rad,
        delay_s=designed_delay_s,
    )
    return LoopBlocks(
        estimator=est,
        bank=bank,
        bike=sharp.discretize(load_sharp_params(), speed_m_s, dt),
        haptic=haptic.HapticParams(
            soft_limit_rad=settings.safety.steer_soft_limit_rad,
            blend_s=0.0,
            roll_limit_rad=settings.bike.roll_limit_rad,
        ),
        voltage_limit_v=settings.safety.voltage_limit_v,
        slew_rate_v_per_s=settings.safety.slew_rate_v_per_s,
    )


def perturbed_rig(
    factor_j: float = 1.0,
    factor_beta: float = 1.0,
    factor_beta_s: float = 1.0,
    hands: ha.Hands | None = None,
    latency_s: float = 0.0,
) -> RigSimParams:
    """The simulated rig with J_eq, β'_eq, β_s scaled (the blocks keep the nominal ones), the
    hands' inertia added to J_eq (their spring and damper act through the rider), and its
    angle and current measured ``latency_s`` late."""
    sim = default_sim_params()
    p = sim.plant
    hands = hands or ha.Hands()
    damping = p.beta_eq_prime * factor_beta - p.back_emf_damping
    plant = replace(
        p,
        J_eq=p.J_eq * factor_j + hands.inertia_kg_m2,
        beta_eq=damping,
        beta_s=p.beta_s * factor_beta_s,
    )
    internal = sim.internal_dt_s
    if hands.stiffness_nm_per_rad > 0.0:  # the grip is explicit per internal step: resolve it
        internal = min(internal, 0.2 * math.sqrt(plant.J_eq / hands.stiffness_nm_per_rad))
    imperfections = replace(sim.imperfections, measurement_latency_s=latency_s)
    return replace(sim, plant=plant, internal_dt_s=internal, imperfections=imperfections)


def step_rider(step_nm: float, hands: ha.Hands | None) -> tuple[RiderProfile, float]:
    """The rider's push as a profile; hands with a spring are the `blocked` grip around
    ``θ_hold = τ/k`` (``τ_h = τ − k θ − c θ̇``). A pure damper is added to the rig's β_eq
    instead (returned as the extra damping)."""
    if hands is None or hands.stiffness_nm_per_rad == 0.0:
        extra = 0.0 if hands is None else hands.damping_nm_s_per_rad
        return RiderProfile("step", torque_nm=step_nm, start_s=LEAD_S), extra
    k = hands.stiffness_nm_per_rad
    return (
        RiderProfile(
            "blocked",
            start_s=0.0,
            stiffness_nm_per_rad=k,
            damping_nm_s_per_rad=hands.damping_nm_s_per_rad,
            hold_angle_rad=step_nm / k,
        ),
        0.0,
    )


@dataclass(frozen=True)
class StepResult:
    kind: str
    speed_m_s: float
    window_s: float  # 3 s, or less when the virtual bike falls (|φ| > roll limit) before
    swing_rad: float
    rms_rad: float
    peak_rad: float
    stable: bool
    estimator_settling_s: float
    estimator_overshoot: float
    trace: LoopTrace

    @property
    def rms_share(self) -> float:
        return self.rms_rad / self.swing_rad if self.swing_rad > 0 else math.inf


def step_case(
    settings: Settings,
    kind: str,
    speed_m_s: float,
    *,
    rig: RigSimParams | None = None,
    hands: ha.Hands | None = None,
    delay_samples: int = 0,
    bike_from_true_torque: bool = False,
    step_nm: float = STEP_NM,
    designed_delay_s: float = 0.0,
) -> StepResult:
    """10 N m rider step after ``LEAD_S`` at rest; metrics over ``WINDOW_S`` after it.
    ``designed_delay_s``: the rig measures that late and the blocks are designed for it;
    ``delay_samples``: extra samples they are not."""
    dt = 1.0 / settings.loop.rate_hz
    blocks = loop_blocks(settings, kind, speed_m_s, designed_delay_s)
    rider, extra_damping = step_rider(step_nm, hands)
    rig = rig or perturbed_rig(hands=hands, latency_s=designed_delay_s)
    if extra_damping:
        rig = replace(rig, plant=replace(rig.plant, beta_eq=rig.plant.beta_eq + extra_damping))
    n = round((LEAD_S + WINDOW_S) / dt) + 1
    trace = simulate_loop(
        rig,
        blocks,
        rider,
        n,
        dt,
        delay_samples=delay_samples,
        bike_from_true_torque=bike_from_true_torque,
    )
    t = trace.time_s - LEAD_S
    if rider.kind == "blocked":  # the grip holds from t = 0: its "step" is the hold itself
        t = trace.time_s
    fell = np.nonzero(np.abs(trace.roll_rad) > settings.bike.roll_limit_rad)[0]
    t_end = min(WINDOW_S, float(t[fell[0]]) if fell.size else WINDOW_S)
    w = (t > 0.0) & (t <= t_end + 1e-9)
    err = trace.steer_ref_rad[w] - trace.steer_angle_rad[w]
    ref = trace.steer_ref_rad[w]
    finite = bool(np.all(np.isfinite(trace.steer_angle_rad)))
    trip = settings.safety.steer_trip_rad
    stable = finite and float(np.max(np.abs(trace.steer_angle_rad))) < trip
    settle, over = response_metrics(t[w], trace.rider_torque_hat_nm[w], step_nm)
    return StepResult(
        kind=kind,
        speed_m_s=speed_m_s,
        window_s=t_end,
        swing_rad=float(np.ptp(ref)) if ref.size else 0.0,
        rms_rad=float(np.sqrt(np.mean(err**2))) if err.size else math.nan,
        peak_rad=float(np.max(np.abs(err))) if err.size else math.nan,
        stable=stable,
        estimator_settling_s=settle,
        estimator_overshoot=over,
        trace=trace,
    )


def _fit(t: np.ndarray, y: np.ndarray, f: float) -> complex:
    """Least-squares phasor of ``y`` at ``f`` (with an offset and a drift term)."""
    w = 2.0 * math.pi * f
    X = np.column_stack([np.cos(w * t), np.sin(w * t), np.ones_like(t), t])
    a, b, _, _ = np.linalg.lstsq(X, y, rcond=None)[0]
    return complex(a, -b)


def sine_case(settings: Settings, kind: str, speed_m_s: float, f_hz: float) -> complex:
    """``θ_h/δ`` at ``f_hz`` from a rider-torque sine on the nonlinear rig (steady part)."""
    dt = 1.0 / settings.loop.rate_hz
    blocks = loop_blocks(settings, kind, speed_m_s)
    periods = max(4, math.ceil(2.0 * f_hz))
    settle = 1.0
    n = round((settle + periods / f_hz) / dt)
    rider = RiderProfile("sine", torque_nm=SINE_NM, frequency_hz=f_hz, start_s=0.0)
    trace = simulate_loop(perturbed_rig(), blocks, rider, n, dt)
    m = trace.time_s > settle
    t = trace.time_s[m]
    return _fit(t, trace.steer_angle_rad[m], f_hz) / _fit(t, trace.steer_ref_rad[m], f_hz)


def linear_loop(
    settings: Settings,
    kind: str,
    speed_m_s: float,
    *,
    plant: HandlebarParams | None = None,
    hands: ha.Hands | None = None,
    delay_samples: float = 0,
    blocks: LoopBlocks | None = None,
    designed_delay_s: float = 0.0,
) -> tuple[ha.ClosedLoop, np.ndarray]:
    """The whole loop as one linear system and the held bike's own poles (its reference).
    The rig measures ``designed_delay_s`` (known to the blocks) plus ``delay_samples`` late."""
    blocks = blocks or loop_blocks(settings, kind, speed_m_s, designed_delay_s)
    dt = 1.0 / settings.loop.rate_hz
    loop = ha.closed_loop(
        plant=plant or default_sim_params().plant,
        estimator=blocks.estimator,
        bike=blocks.bike,
        controller=ctl.realization(blocks.bank, dt),
        dt=dt,
        hands=hands,
        delay_samples=delay_samples + designed_delay_s / dt,
    )
    return loop, ha.ideal_poles(blocks.bike, hands)


def bode(
    settings: Settings,
    kind: str,
    speed_m_s: float,
    f_hz: np.ndarray,
    designed_delay_s: float = 0.0,
) -> np.ndarray:
    loop, _ = linear_loop(settings, kind, speed_m_s, designed_delay_s=designed_delay_s)
    return ha.frequency_response(loop, f_hz)


def bandwidth_hz(f_hz: np.ndarray, response: np.ndarray) -> float:
    """First frequency where ``|θ_h/δ|`` leaves ±1 dB or its phase ±10° (inf: never)."""
    gain = 20.0 * np.log10(np.abs(response))
    phase = np.degrees(np.angle(response))
    out = np.nonzero((np.abs(gain) > GAIN_BOUND_DB) | (np.abs(phase) > PHASE_BOUND_DEG))[0]
    return float(f_hz[out[0]]) if out.size else math.inf


def chirp_response(
    settings: Settings,
    kind: str,
    speed_m_s: float,
    f0: float = 0.1,
    f1: float = 5.0,
    duration_s: float = 40.0,
) -> tuple[np.ndarray, np.ndarray]:
    """``θ_h/δ`` from a rider-torque chirp through the linear loop in the time domain
    (empirical transfer function, Welch): a second method beside :func:`bode`. (The rig
    simulator's rider has no chirp profile.)"""
    from scipy import signal

    loop, _ = linear_loop(settings, kind, speed_m_s)
    dt = loop.dt
    t = np.arange(0.0, duration_s, dt)
    torque = SINE_NM * signal.chirp(t, f0, duration_s, f1, method="logarithmic")
    s = np.zeros(loop.M.shape[0])
    theta, delta = np.empty(t.size), np.empty(t.size)
    for k, tau in enumerate(torque):
        theta[k] = loop.theta_row @ s
        s = loop.M @ s + loop.b * tau
        delta[k] = loop.delta_row @ s
    nper = 1024
    f, p_dd = signal.csd(delta, delta, fs=1.0 / dt, nperseg=nper)
    _, p_dt = signal.csd(delta, theta, fs=1.0 / dt, nperseg=nper)
    keep = (f >= 0.2) & (f <= f1)
    return f[keep], (p_dt / p_dd)[keep]


@dataclass(frozen=True)
class GridPoint:
    speed_m_s: float
    factor_j: float
    factor_beta: float
    hands: ha.Hands
    delay_samples: float  # extra, on top of the designed-in delay (negative: less late)
    stability: ha.LoopStability
    designed_delay_s: float = 0.0  # the delay the blocks were designed for (the rig has it)
    tuning: str = ""  # a named tuning (backend.control.blocks.TUNINGS), "" for the settings'

    @property
    def case(self) -> str:
        """The delay case in words (the report's rows and legend)."""
        named = f"{self.tuning} tuning, " if self.tuning else ""
        if self.designed_delay_s > 0.0:
            extra = f" + {self.delay_samples:g} unknown" if self.delay_samples else ""
            return f"{named}{1e3 * self.designed_delay_s:g} ms designed in{extra}"
        return f"{named}extra delay {self.delay_samples:g}"


def robustness_grid(
    settings: Settings,
    kind: str,
    speeds: tuple[float, ...] = (20.0, 8.0),
    *,
    stiffness: tuple[float, ...] = HAND_STIFFNESS,
    damping: tuple[float, ...] = HAND_DAMPING,
    inertia: tuple[float, ...] = HAND_INERTIA,
    factors: tuple[float, ...] = PARAM_FACTORS,
    delays: tuple[float, ...] = (0, 1),
    designed_delay_s: float = 0.0,
    tuning: str = "",
) -> list[GridPoint]:
    """Poles over J_eq, β'_eq ±30 %, hands (k, c, J_hand) and ``delays`` extra samples of
    measurement delay (β_s is nonlinear: the nonlinear step cases cover it), the blocks
    designed for a rig that measures ``designed_delay_s`` late (the extra samples on top)."""
    nominal = default_sim_params().plant
    blocks = {speed: loop_blocks(settings, kind, speed, designed_delay_s) for speed in speeds}
    out = []
    for speed, fj, fb, k, c, jh, d in itertools.product(
        speeds, factors, factors, stiffness, damping, inertia, delays
    ):
        plant = replace(
            nominal,
            J_eq=nominal.J_eq * fj,
            beta_eq=nominal.beta_eq_prime * fb - nominal.back_emf_damping,
        )
        hands = ha.Hands(k, c, jh)
        loop, ideal = linear_loop(
            settings,
            kind,
            speed,
            plant=plant,
            hands=hands,
            delay_samples=d,
            blocks=blocks[speed],
            designed_delay_s=designed_delay_s,
        )
        out.append(
            GridPoint(
                speed, fj, fb, hands, d, ha.loop_stability(loop, ideal), designed_delay_s, tuning
            )
        )
    return out


def rest_case(
    settings: Settings,
    kind: str,
    speed_m_s: float,
    duration_s: float = 10.0,
    *,
    designed_delay_s: float = 0.0,
    late_s: float = 0.0,
) -> tuple[float, float]:
    """Hands off, bar still: peak-to-peak of θ_h (and of θ_h − δ) after the first second.
    The rig measures ``designed_delay_s`` late (the blocks know it) plus ``late_s`` (not)."""
    dt = 1.0 / settings.loop.rate_hz
    blocks = loop_blocks(settings, kind, speed_m_s, designed_delay_s)
    trace = simulate_loop(
        perturbed_rig(latency_s=designed_delay_s + late_s),
        blocks,
        RiderProfile("hands_off"),
        round(duration_s / dt),
        dt,
    )
    m = trace.time_s > 1.0
    return (
        float(np.ptp(trace.steer_angle_rad[m])),
        float(np.ptp((trace.steer_angle_rad - trace.steer_ref_rad)[m])),
    )


@dataclass(frozen=True, eq=False)
class HapticStudy:
    """What ``countersteer report`` shows of issue 12: the Bode plot of θ_h/δ (linear loop,
    both controllers, both speeds, with the nonlinear rig's sine points at 20 m/s) and the
    robustness grid's verdicts."""

    speeds: tuple[float, ...]
    frequency_hz: np.ndarray
    bode: dict[tuple[str, float], np.ndarray]  # (kind, speed) -> θ_h/δ
    bandwidth_hz: dict[tuple[str, float], float]
    sine_hz: tuple[float, ...]
    sines: dict[tuple[str, float], np.ndarray]  # nonlinear rig, (kind, speed) -> θ_h/δ
    grid: dict[str, list[GridPoint]]


def haptic_study(settings: Settings, speeds: tuple[float, ...] = (20.0, 8.0)) -> HapticStudy:
    f = np.geomspace(0.1, 10.0, 120)
    bode_ = {(k, v): bode(settings, k, v, f) for k in KINDS for v in speeds}
    sines = {
        (k, speeds[0]): np.array(
            [sine_case(settings, k, speeds[0], fq) for fq in SINE_FREQUENCIES_HZ]
        )
        for k in KINDS
    }
    return HapticStudy(
        speeds=speeds,
        frequency_hz=f,
        bode=bode_,
        bandwidth_hz={key: bandwidth_hz(f, h) for key, h in bode_.items()},
        sine_hz=SINE_FREQUENCIES_HZ,
        sines=sines,
        # the grid's corners (the bench runs the whole grid: bench/results/haptic.md): no
        # extra delay, one extra sample unknown to the blocks, one sample designed in, and
        # for the transparent loop the robust tuning with the sample unknown
        grid={
            k: [
                point
                for tuning, designed, delays in cases
                for point in robustness_grid(
                    with_controller(settings, **TUNINGS[tuning]) if tuning else settings,
                    k,
                    speeds,
                    stiffness=(0.0, 500.0),
                    damping=(0.0, 10.0),
                    inertia=(0.0, 0.05),
                    factors=(0.7, 1.3),
                    delays=delays,
                    designed_delay_s=designed,
                    tuning=tuning,
                )
            ]
            for k in KINDS
            for cases in [_grid_cases(settings, k)]
        },
    )


def _grid_cases(settings: Settings, kind: str) -> list[tuple[str, float, tuple[float, ...]]]:
    """(named tuning, designed delay, extra delays) of the report's robustness grid."""
    cases = [("", 0.0, (0.0, 1.0)), ("", 1.0 / settings.loop.rate_hz, (0.0,))]
    if kind == "transparent":
        cases.append(("robust", 0.0, (1.0,)))
    return cases
