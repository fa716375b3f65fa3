"""Accuracy of the three rider-torque estimators: direct (eq. 17), Luenberger (eq. 18-20), Kalman.

Run: ``.venv/bin/python bench/bench_estimation.py`` — prints the tables and writes them to
``bench/results/estimation.md``.

Every estimator replays the SAME runs of the nonlinear rig simulator (core.rig_sim: stick-slip
friction, 40000-count encoder, 15 mA current noise, 10 mA quantum, drive limits) through its
online step function, exactly as the console runs it (start at rest on the first sample, the
voltage of the previous period as input). The error is ``τ̂_h[k] − τ_h[k]`` with ``τ_h[k]``
the true rider torque averaged over the sample ending at ``k``; "stuck" and "moving" split the
samples by the simulator's TRUE state, so the split is not the estimators' own opinion.

Scenarios (none chosen to flatter any estimator):

* ``step, open loop``: 10 N m rider step at 0.5 s, motor voltage 0 (the bar turns freely).
* ``step, PID hold``: the paper's Fig. 8: PID holds θ_h = 0, 10 N m rider step at 0.5 s.
* ``sine, open loop``: rider 5 N m at 0.5 Hz, voltage 0: stick-slip at every reversal.
* ``sine, PID tracking``: PID tracks a 0.1 rad 0.5 Hz reference, rider 3 N m at 0.3 Hz.
* ``blocked + PWM``: section 5's experiment: 40 % / 5 V PWM (1 s period), bar blocked by the
  rider's grip (300 N m/rad, 3 N m s/rad).
* ``chirp, hands off``: the identification chirp (0.1-2 Hz, 3 V): any estimate is an error.

A last table gives the linear, noise-free 10 N m step (β_s = 0): the specification check.
The naive row (backward differences, plain ``sign``) is eq. (17) as the paper's Fig. 8 seems to
compute it; it is a reference, not something the console runs.
"""

from __future__ import annotations

import dataclasses
import math
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backend.rigfile import default_plant, load_handlebar_toml
from backend.settings import load_settings
from core import direct as dr
from core import handlebar as hb
from core import observer as ob
from core.pid import default_gains, pid_initial_state, pid_step
from core.rider import RiderProfile
from core.rig_sim import RigSimParams, rig_initial_state, rig_step
from core.signals import chirp, pwm

# Everything from the shipped config, so the bench measures what the console runs.
PLANT = default_plant()
_SENSORS = load_handlebar_toml()
_SETTINGS = load_settings()
DT = 1.0 / _SETTINGS.loop.rate_hz
ENCODER_COUNTS = _SENSORS.encoder_counts_per_rev
CURRENT_NOISE_A, CURRENT_RESOLUTION_A = _SENSORS.current_noise_std_a, _SENSORS.current_resolution_a
KALMAN_Q = _SETTINGS.observer.torque_random_walk_nm_per_sqrt_s
CONSOLE_DIRECT_CUTOFF_HZ = _SETTINGS.direct.derivative_cutoff_hz
SEED = 2010


def rig(plant: hb.HandlebarParams = PLANT, noisy: bool = True) -> RigSimParams:
    return RigSimParams(
        plant=plant,
        encoder_counts_per_rev=ENCODER_COUNTS if noisy else 2**40,
        current_noise_std_a=CURRENT_NOISE_A if noisy else 0.0,
        current_resolution_a=CURRENT_RESOLUTION_A if noisy else 0.0,
        voltage_limit_v=24.0,
        current_limit_a=20.0,
    )


@dataclass(frozen=True)
class Run:
    """One run in RUN.csv convention: row k measured at t_k, ``voltage_v[k]`` held after it."""

    name: str
    time_s: np.ndarray
    voltage_v: np.ndarray
    angle_rad: np.ndarray
    current_a: np.ndarray
    true_torque_nm: np.ndarray
    true_stuck: np.ndarray
    step_time_s: float | None = None
    step_nm: float | None = None


def simulate_run(
    name: str,
    duration_s: float,
    rider: RiderProfile,
    voltage: Callable[[float, float], float],
    *,
    p: RigSimParams | None = None,
    pid_reference: Callable[[float], float] | None = None,
    step: tuple[float, float] | None = None,
) -> Run:
    """Open loop (``voltage(t, θ)``) or closed loop (PID on ``pid_reference(t)``)."""
    p = p if p is not None else rig()
    rng = np.random.default_rng(SEED)
    n = round(duration_s / DT) + 1
    state = rig_initial_state(0.0)
    q = p.encoder_quantum_rad
    angle = q * math.floor(0.0 / q + 0.5)
    current = 0.0
    gains = default_gains()
    pid = pid_initial_state(angle)
    rows = {k: np.empty(n) for k in ("t", "u", "th", "i", "tau", "stuck")}
    tau_true, stuck = 0.0, True
    for k in range(n):
        t = k * DT
        if pid_reference is not None:
            pid, u = pid_step(gains, pid, pid_reference(t), angle, DT)
        else:
            u = voltage(t, angle)
        for key, value in zip(
            ("t", "u", "th", "i", "tau", "stuck"),
            (t, u, angle, current, tau_true, stuck),
            strict=True,
        ):
            rows[key][k] = value
        state, sample = rig_step(p, state, u, rider, DT, rng)
        angle, current = sample.angle_rad, sample.current_a
        tau_true, stuck = sample.rider_torque_nm, sample.stuck
    return Run(
        name=name,
        time_s=rows["t"],
        voltage_v=rows["u"],
        angle_rad=rows["th"],
        current_a=rows["i"],
        true_torque_nm=rows["tau"],
        true_stuck=rows["stuck"].astype(bool),
        step_time_s=None if step is None else step[0],
        step_nm=None if step is None else step[1],
    )


def scenarios() -> list[Run]:
    zero = lambda t, th: 0.0  # noqa: E731
    return [
        simulate_run(
            "step, open loop",
            2.0,
            RiderProfile("step", torque_nm=10.0, start_s=0.5),
            zero,
            step=(0.5, 10.0),
        ),
        simulate_run(
            "step, PID hold (Fig. 8)",
            2.0,
            RiderProfile("step", torque_nm=10.0, start_s=0.5),
            zero,
            pid_reference=lambda t: 0.0,
            step=(0.5, 10.0),
        ),
        simulate_run(
            "sine, open loop",
            6.0,
            RiderProfile("sine", torque_nm=5.0, frequency_hz=0.5, start_s=0.5),
            zero,
        ),
        simulate_run(
            "sine, PID tracking",
            6.0,
            RiderProfile("sine", torque_nm=3.0, frequency_hz=0.3, start_s=0.5),
            zero,
            pid_reference=lambda t: 0.1 * math.sin(2 * math.pi * 0.5 * t),
        ),
        simulate_run(
            "blocked + PWM 40 %/5 V",
            6.0,
            RiderProfile("blocked", start_s=0.0),
            lambda t, th: float(pwm(t)),
        ),
        simulate_run(
            "chirp 3 V, hands off",
            20.0,
            RiderProfile("hands_off"),
            lambda t, th: float(chirp(t, f0_hz=0.1, f1_hz=2.0, amplitude_v=3.0, duration_s=20.0)),
        ),
    ]


def estimators(plant: hb.HandlebarParams = PLANT) -> dict[str, Callable[[Run], dict]]:
    """name → replay(run) through the online step functions (what the console runs)."""
    angle_std, current_std = ob.measurement_noise_std(
        ENCODER_COUNTS, CURRENT_NOISE_A, CURRENT_RESOLUTION_A
    )
    luenberger = ob.design_luenberger(plant, DT)
    kalman = ob.design_kalman(
        plant,
        DT,
        angle_noise_std_rad=angle_std,
        current_noise_std_a=current_std,
        torque_random_walk_nm_per_sqrt_s=KALMAN_Q,
    )
    kalman_fast = ob.design_kalman(
        plant,
        DT,
        angle_noise_std_rad=angle_std,
        current_noise_std_a=current_std,
        torque_random_walk_nm_per_sqrt_s=KALMAN_Q * 10,
    )
    direct = dr.design_direct(plant, DT)
    direct_fast = dr.design_direct(plant, DT, CONSOLE_DIRECT_CUTOFF_HZ)

    def observer(obs):
        return lambda r: ob.observer_replay(obs, r.voltage_v, r.angle_rad, r.current_a)

    def direct_stepped(d):
        def replay(r: Run) -> dict:
            s = dr.direct_initial_state(d, r.angle_rad[0], r.current_a[0])
            out = np.empty(len(r.time_s))
            band = np.empty(len(r.time_s))
            for k in range(len(r.time_s)):
                s, e = dr.direct_step(d, s, r.angle_rad[k], r.current_a[k])
                out[k], band[k] = e.rider_torque_nm, e.band_nm
            return {"rider_torque_nm": out, "band_nm": band}

        return replay

    def naive(r: Run) -> dict:
        """Eq. (17) with backward differences and a plain sign: what the paper's Fig. 8
        compares against (no filter, no deadband)."""
        th = np.concatenate([[r.angle_rad[0]] * 2, r.angle_rad])
        omega = (th[2:] - th[1:-1]) / DT
        alpha = (th[2:] - 2 * th[1:-1] + th[:-2]) / DT**2
        tau = (
            plant.J_eq * alpha
            + plant.beta_eq * omega
            + plant.beta_s * np.sign(omega)
            - plant.N_1 * plant.k_t * r.current_a
        )
        return {"rider_torque_nm": tau, "band_nm": np.zeros_like(tau)}

    return {
        "direct, backward differences + sign (naive)": naive,
        f"direct, SVF {direct.svf.cutoff_hz:.1f} Hz (matched)": direct_stepped(direct),
        f"direct, SVF {CONSOLE_DIRECT_CUTOFF_HZ:.0f} Hz": direct_stepped(direct_fast),
        "Luenberger (paper spec)": observer(luenberger),
        f"Kalman, q = {KALMAN_Q:g} N m/√s": observer(kalman),
        f"Kalman, q = {KALMAN_Q * 10:g} N m/√s": observer(kalman_fast),
    }


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


def metrics(run: Run, est: dict) -> dict[str, float]:
    tau_hat = est["rider_torque_nm"]
    err = tau_hat - run.true_torque_nm
    skip = run.time_s >= 0.3  # the start-up transient is not what the table is about
    stuck = run.true_stuck & skip
    moving = ~run.true_stuck & skip
    out = {
        "rms": _rms(err[skip]),
        "rms_moving": _rms(err[moving]),
        "rms_stuck": _rms(err[stuck]),
        "max_stuck": float(np.max(np.abs(err[stuck]))) if stuck.any() else math.nan,
        "contained": float(np.mean(np.abs(err[stuck]) <= est["band_nm"][stuck] + 0.05))
        if stuck.any()
        else math.nan,
        # white-noise std from the second difference (var Δ²x = 6σ² for white x): smooth
        # estimates score low, chattering or noisy ones high (edges of the truth add a little)
        "jitter": float(np.sqrt(np.mean(np.diff(tau_hat[skip], 2) ** 2) / 6.0)),
        "settling": math.nan,
        "overshoot": math.nan,
    }
    if run.step_time_s is not None:
        after = run.time_s >= run.step_time_s - 1e-9
        before = run.true_torque_nm[run.time_s < run.step_time_s - 1e-9]
        base = float(np.mean(tau_hat[(run.time_s < run.step_time_s) & skip]))
        assert np.all(before == 0.0)
        out["settling"], out["overshoot"] = ob.response_metrics(
            run.time_s[after] - run.step_time_s, tau_hat[after] - base, run.step_nm, band=0.05
        )
    return out


def _fmt(x: float, digits: int = 3) -> str:
    if math.isnan(x):
        return "–"
    if math.isinf(x):
        return "never"
    return f"{x:.{digits}f}"


def linear_step_table() -> list[str]:
    plant = dataclasses.replace(PLANT, beta_s=0.0)
    p = rig(plant, noisy=False)
    run = simulate_run(
        "linear step",
        1.5,
        RiderProfile("step", torque_nm=10.0, start_s=0.5),
        lambda t, th: 0.0,
        p=p,
        step=(0.5, 10.0),
    )
    lines = [
        "| estimator | settling 5 % [s] | settling 2 % [s] | overshoot [%] |",
        "|---|---:|---:|---:|",
    ]
    for name, replay in estimators(plant).items():
        est = replay(run)
        after = run.time_s >= 0.5 - 1e-9
        t, y = run.time_s[after] - 0.5, est["rider_torque_nm"][after]
        s5, overshoot = ob.response_metrics(t, y, 10.0, band=0.05)
        s2, _ = ob.response_metrics(t, y, 10.0, band=0.02)
        lines.append(f"| {name} | {_fmt(s5, 2)} | {_fmt(s2, 2)} | {_fmt(100 * overshoot, 1)} |")
    return lines


def _bank(dt: float, **kwargs):
    from backend.control.blocks import estimators_from_settings

    return estimators_from_settings(_SETTINGS, plant=PLANT, dt=dt, sensors=_SENSORS, **kwargs)


def _bank_replay(
    rate_hz, duration_s, rider, voltage_v=0.0, imperfections=None, true_direction=False, **kwargs
):
    """The console's estimator bank and the rig, tick by tick (as the live loop runs them).

    ``true_direction``: a diagnostic: the friction detector's direction replaced by the
    simulator's true one (stuck, or the sign of the true velocity) at every sample."""
    import contextlib
    from unittest import mock

    from backend.control.blocks import estimators_initial, estimators_step
    from core import friction as fr
    from core.rider import rider_torque
    from core.rig_sim import RigImperfections

    truth_now = {"direction": 0}
    detector = fr.friction_step

    def told(p, s, angle_rad, dt):  # the detector's window, the simulator's direction
        state, _ = detector(p, s, angle_rad, dt)
        d = truth_now["direction"]
        return dataclasses.replace(state, direction=d), fr.friction_output(p, d)

    dt = 1.0 / rate_hz
    p = dataclasses.replace(rig(), imperfections=imperfections or RigImperfections())
    b = _bank(dt, **kwargs)
    rng = np.random.default_rng(SEED)
    state = rig_initial_state()
    est_state = estimators_initial(b, 0.0, 0.0)
    n = round(duration_s * rate_hz)
    names = ("luenberger", "kalman", "direct")
    out = {k: np.empty(n) for k in ("t", "truth", "instant", "stuck", *names)}
    held = 0.0
    patch = (
        mock.patch.object(fr, "friction_step", told) if true_direction else contextlib.nullcontext()
    )
    with patch:
        for k in range(n):
            state, sample = rig_step(p, state, voltage_v, rider, dt, rng)
            moving = 1 if sample.true_omega_rad_s > 0.0 else -1
            truth_now["direction"] = 0 if sample.stuck else moving
            est_state, est = estimators_step(b, est_state, held, sample.angle_rad, sample.current_a)
            held = voltage_v
            out["t"][k], out["truth"][k] = sample.time_s, sample.rider_torque_nm
            out["instant"][k] = rider_torque(
                rider, sample.time_s, sample.true_angle_rad, sample.true_omega_rad_s
            )
            out["stuck"][k] = est.luenberger.stuck
            for name in names:
                out[name][k] = getattr(est, name).rider_torque_nm
    return out


def issue13_rows() -> list[str]:
    """Rates, a fast rider, and an imperfect rig with the bank designed with and without
    the identified delay and friction by direction (issue 13)."""
    from core.rig_sim import RigImperfections

    def rms(out, name, truth="truth"):
        keep = out["t"] >= 0.5
        return _rms(out[name][keep] - out[truth][keep])

    sine3 = RiderProfile("sine", torque_nm=5.0, frequency_hz=3.0, start_s=0.2)
    u_slow = (PLANT.beta_s + 0.05 * PLANT.beta_eq_prime) / PLANT.torque_per_volt
    lines = [
        "| case | rate | Luenberger (default) | Kalman | direct 5 Hz | stuck flagged |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for label, truth, told in (
        ("vs the mean over the sample", "truth", False),
        ("vs the torque at the sample's time", "instant", False),
        ("vs the torque at the sample's time, detector told the true direction", "instant", True),
    ):
        for rate in (100.0, 200.0, 1000.0):
            out = _bank_replay(rate, 3.0, sine3, true_direction=told)
            lines.append(
                f"| rider sine 3 Hz, 5 N m: RMS {label} | {rate:g} Hz | "
                f"{rms(out, 'luenberger', truth):.3f} | {rms(out, 'kalman', truth):.3f} | "
                f"{rms(out, 'direct', truth):.3f} | – |"
            )
    for rate in (100.0, 200.0, 1000.0):
        out = _bank_replay(rate, 2.0, RiderProfile("hands_off"), voltage_v=u_slow)
        stuck = float(np.mean(out["stuck"][out["t"] >= 0.5]))
        lines.append(
            f"| bar moving steadily at 0.05 rad/s | {rate:g} Hz | – | – | – | {100 * stuck:.0f} % |"
        )
    imp = RigImperfections(measurement_latency_s=0.005, coulomb_pos_nm=1.9, coulomb_neg_nm=1.5)
    sine1 = RiderProfile("sine", torque_nm=5.0, frequency_hz=1.0, start_s=0.2)
    for label, kwargs in (
        ("5 ms, 1.9/1.5 N m rig; bank ignores both", {}),
        (
            "5 ms, 1.9/1.5 N m rig; bank with delay_s, coulomb_pos/neg",
            {"coulomb_nm": (1.9, 1.5), "delay_s": 0.005},
        ),
    ):
        out = _bank_replay(100.0, 4.0, sine1, imperfections=imp, **kwargs)
        lines.append(
            f"| {label}: RMS, sine 1 Hz | 100 Hz | {rms(out, 'luenberger'):.3f} | "
            f"{rms(out, 'kalman'):.3f} | {rms(out, 'direct'):.3f} | – |"
        )
    return lines


def rate_lag_rows() -> list[str]:
    """Why the 3 Hz rider sine is tracked worse at higher rates (issue 13 item 6): the designed
    observers on the linear plant (no friction, no noise), driven by ``τ_h = cos ωt`` in its
    exact steady state; gain and lag of τ̂_h at 3 Hz, and the RMS error of a 5 N m sine
    against the instantaneous torque and against its mean over the last sample (the rig
    simulator's ``rider_torque_nm``, dt/2 old)."""
    w = 2.0 * math.pi * 3.0
    lines = [
        "| estimator | rate | gain | lag [ms] | RMS vs τ(t_k) | RMS vs mean over the sample |",
        "|---|---|---:|---:|---:|---:|",
    ]
    A_o, _, _ = ob.augmented_model(PLANT)
    X = np.linalg.solve(1j * w * np.eye(3) - A_o[:3, :3], A_o[:3, 3])
    for name in ("luenberger", "kalman"):
        for rate in (100.0, 200.0, 1000.0):
            dt = 1.0 / rate
            obs = _bank(dt)[name]
            x_hat = np.zeros(4)
            t_all, est = [], []
            for k in range(1, round(4.0 / dt) + 1):
                y = np.real(X[:2] * np.exp(1j * w * k * dt))
                x_bar = obs.Ad @ x_hat
                x_hat = x_bar + obs.gain @ (y - obs.C @ x_bar)
                if k * dt > 1.0:
                    t_all.append(k * dt)
                    est.append(x_hat[3])
            t, e = np.array(t_all), np.array(est)
            c = np.linalg.lstsq(np.c_[np.cos(w * t), np.sin(w * t)], e, rcond=None)[0]
            h = complex(c[0], -c[1])
            inst = np.cos(w * t)
            mean = (np.sin(w * t) - np.sin(w * (t - dt))) / (w * dt)
            lines.append(
                f"| {name} | {rate:g} Hz | {abs(h):.3f} | {-1e3 * np.angle(h) / w:.1f} | "
                f"{5 * _rms(e - inst):.3f} | {5 * _rms(e - mean):.3f} |"
            )
    return lines


def main() -> int:
    started = time.perf_counter()
    runs = scenarios()
    names = list(estimators())
    replays = estimators()
    lines = [
        "# Rider-torque estimation: direct (eq. 17) vs Luenberger (eq. 18-20) vs Kalman",
        "",
        f"Python {platform.python_version()}, numpy {np.__version__}. "
        "Command: `.venv/bin/python bench/bench_estimation.py`. Nonlinear rig simulator with "
        "the shipped constants (Table 1, config/rig.toml, config/handlebar.toml), seed "
        f"{SEED}, 100 Hz. Errors in N m; the first 0.3 s are left out. 'stuck'/'moving' split "
        "by the simulator's true state. 'in band': fraction of truly stuck samples with "
        "|error| ≤ band + 0.05 N m. 'jitter': sqrt(mean(Δ²τ̂²)/6), the std of the estimate's "
        "white noise. Settling (5 % band) and overshoot on the steps, relative to the "
        "estimate before the step.",
        "",
        "| scenario | estimator | RMS | RMS moving | RMS stuck | max stuck | in band "
        "| jitter | settling [s] | overshoot [%] |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for run in runs:
        stuck_share = float(np.mean(run.true_stuck[run.time_s >= 0.3]))
        for name in names:
            m = metrics(run, replays[name](run))
            lines.append(
                f"| {run.name} ({100 * stuck_share:.0f} % stuck) | {name} | {_fmt(m['rms'])} "
                f"| {_fmt(m['rms_moving'])} | {_fmt(m['rms_stuck'])} | {_fmt(m['max_stuck'])} "
                f"| {_fmt(m['contained'], 2)} | {_fmt(m['jitter'])} | {_fmt(m['settling'], 2)} "
                f"| {_fmt(100 * m['overshoot'], 1)} |"
            )
    lines += [
        "",
        "## Issue 13: rates, a fast rider, an imperfect rig (the console's estimator bank)",
        "",
        f"Observer designed at {ob.ObserverSpec().settling_margin:g} of the 0.2 s bound "
        "(ObserverSpec.settling_margin), its pair placed by its lag at each rate "
        "(observer.spec_to_poles), breakaway clamp and stop predictor on. RMS in "
        "N m after 0.5 s, against the rig's mean torque over the sample (dt/2 old: it credits "
        "a coarse rate) and against the torque at the sample's own time (the same truth at "
        "every rate); the last three rows are a diagnostic, the friction detector's direction "
        "replaced by the simulator's. 'stuck flagged': share of samples the Luenberger calls "
        "stuck.",
        "",
        *issue13_rows(),
        "",
        "The lag at every rate (issue 13 item 6): the same designs on the linear plant, "
        "noise- and friction-free, in steady state at 3 Hz. The Luenberger's pair is placed "
        "so that τ̂ lags a slow torque by the continuous design's 2ζ/ω_n at each rate (the "
        "earlier pair, settling one sample early, lagged 11.2 / 13.0 / 14.3 ms); the Kalman's "
        "speed comes from its noise model.",
        "",
        *rate_lag_rows(),
    ]
    lines += [
        "",
        "## Specification check: linear plant (β_s = 0), noise-free, 10 N m step, open loop",
        "",
        *linear_step_table(),
        "",
        f"Total bench time {time.perf_counter() - started:.1f} s.",
    ]
    text = "\n".join(lines) + "\n"
    sys.stdout.write(text)
    out = Path(__file__).resolve().parent / "results" / "estimation.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
