"""Haptic transparency of both controllers (issue 12): step, sines, chirp, robustness, rest.

Run: ``.venv/bin/python bench/bench_haptic.py`` — prints the tables and writes them to
``bench/results/haptic.md``. ``--delay-schedule`` prints only the scan of a tuning chosen by
the designed delay (docs/haptic.md). Everything runs on the nonlinear rig simulator with the shipped
constants (config/rig.toml, handlebar.toml, sharp1971.toml, countersteer.toml), the blocks
designed for the nominal plant exactly as the console designs them (backend/report/haptic.py),
except the pole grids, which close the whole loop as one linear system
(core/haptic_analysis.py; tests/test_haptic_analysis.py checks it against the simulation).

* Step: 10 N m rider step at rest, RMS and peak of δ − θ_h (encoder) over the 3 s after it,
  as the loop runs (the bike driven by the estimator's τ̂) and with the bike driven by the
  true rider torque (the controller alone). At 8 m/s the virtual bike falls (|φ| > 1 rad, a
  VIRTUAL_BIKE_FELL fault in the console) before 3 s: the window ends there.
* Sines 0.2–3 Hz (5 N m) on the nonlinear rig: θ_h/δ; the Bode bandwidth (first frequency
  leaving ±1 dB / ±10°) from the linear loop, a chirp through the linear loop as a check.
* Robustness: J_eq, β'_eq, β_s ±30 % (step on the nonlinear rig), one extra sample of
  measurement delay, the hands as spring–damper–inertia; poles over the full grid.
* Delay designed in: the rig measuring 0–20 ms late, the blocks designed for that delay or
  another (the identified ``delay_s``): pole grid, steps, bandwidth.
* Rest: hands off for 10 s, peak-to-peak of θ_h after the first second.
"""

from __future__ import annotations

import itertools
import math
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backend.control.blocks import ROBUST_TUNING, TUNINGS
from backend.report import haptic as hs
from backend.settings import Settings, load_settings
from core import haptic_analysis as ha

RESULTS = Path(__file__).resolve().parent / "results" / "haptic.md"
SPEEDS = (20.0, 8.0)
SWEEP_SPEEDS = (2.0, 4.0, 8.0, 20.0, 30.0, 40.0, 45.0, 50.0, 60.0)
# (horizon N, T_e, f_d, DOB order, velocity feedback κ, command smoothing α): the shipped
# design first, then the best of the scans (the last three: Nelder–Mead minima of the worst
# |z| with one extra sample over the coarse grid, /tmp scripts, docs/haptic.md)
TRADE_OFF = (
    (1, 0.005, 8.0, 2, 1.0, 0.0),
    (1, 0.005, 12.0, 1, 1.0, 0.0),
    (1, 0.01, 8.0, 2, 1.0, 0.0),
    (1, 0.0, 10.0, 2, 1.0, 0.0),
    (1, 0.0, 11.0, 2, 1.0, 0.0),
    (2, 0.0, 8.0, 2, 1.0, 0.0),
    (2, 0.0, 12.0, 1, 1.0, 0.0),
    (3, 0.005, 16.0, 1, 1.0, 0.0),
    (2, 0.0059, 12.1, 1, 0.47, 0.0),
    (1, 0.004, 9.6, 1, 0.9, 0.31),
    (2, 0.0179, 1.0, 1, 0.25, 0.0),
)


def pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def mrad(x: float) -> str:
    return f"{1e3 * x:.2f}"


def verdict(ok: bool) -> str:
    return "yes" if ok else "**no**"


def trade_off_rows(settings: Settings, rows: tuple[tuple[Any, ...], ...]) -> list[str]:
    """One table row per design of ``rows`` (see TRADE_OFF)."""
    lines = []
    f_hz = np.linspace(0.05, 6.0, 600)
    for n_h, te, fd, order, kappa, alpha in rows:
        tuned = settings.model_copy(
            update={
                "controller": settings.controller.model_copy(
                    update={
                        "horizon_samples": n_h,
                        "tracking_time_constant_s": te,
                        "dob_bandwidth_hz": fd,
                        "dob_order": order,
                        "velocity_feedback": kappa,
                        "command_smoothing": alpha,
                    }
                )
            }
        )
        r = hs.step_case(tuned, "transparent", 20.0)
        bws = [hs.bandwidth_hz(f_hz, hs.bode(tuned, "transparent", v, f_hz)) for v in SPEEDS]
        grid = hs.robustness_grid(tuned, "transparent", SPEEDS)
        bad0 = sum(not p.stability.stable for p in grid if p.delay_samples == 0)
        delayed = [p for p in grid if p.delay_samples == 1]
        bad1 = sum(not p.stability.stable for p in delayed)
        worst1 = max(p.stability.rig_radius for p in delayed)
        known = hs.robustness_grid(
            tuned, "transparent", SPEEDS, delays=(0,), designed_delay_s=1.0 / tuned.loop.rate_hz
        )
        bad_known = sum(not p.stability.stable for p in known)
        lines.append(
            f"| {n_h} | {te:g} | {fd:g} | {order} | {kappa:g} | {alpha:g} | "
            f"{pct(r.rms_share)} | {mrad(r.peak_rad)} | "
            f"{bws[0]:.2f} / {bws[1]:.2f} | {bad0} | {bad1} | {worst1:.4f} | {bad_known} |"
        )
    return lines


# (loop rate [Hz], inversion horizon N): the shipped tuning at the shipped rate, then faster
# loops (the same T_e, f_d, DOB order: continuous quantities) with the horizon they need
RATES = ((100.0, 1), (200.0, 1), (200.0, 2), (500.0, 1), (500.0, 3), (500.0, 5))


def rate_rows(settings: Settings) -> list[str]:
    """The transparent loop at other loop rates (issue 12's extra-sample target): pole grid
    with no, one, and 10 ms of extra measurement delay; the nonlinear step at 20 m/s without
    and with one extra sample; the linear bandwidth."""
    lines = []
    f_hz = np.linspace(0.05, 6.0, 300)
    for rate, n_h in RATES:
        tuned = settings.model_copy(
            update={
                "loop": settings.loop.model_copy(update={"rate_hz": rate}),
                "controller": settings.controller.model_copy(update={"horizon_samples": n_h}),
            }
        )
        ten_ms = round(0.010 * rate)
        delays = tuple(dict.fromkeys((0, 1, ten_ms)))
        grid = hs.robustness_grid(tuned, "transparent", SPEEDS, delays=delays)
        cells = []
        for d in (0, 1, ten_ms):
            pts = [p for p in grid if p.delay_samples == d]
            bad = sum(not p.stability.stable for p in pts)
            cells.append(f"{bad} ({max(p.stability.rig_radius for p in pts):.4f})")
        r0 = hs.step_case(tuned, "transparent", 20.0)
        r1 = hs.step_case(tuned, "transparent", 20.0, delay_samples=1)
        bounded = bounded_step(r1)
        bws = [hs.bandwidth_hz(f_hz, hs.bode(tuned, "transparent", v, f_hz)) for v in SPEEDS]
        chatter = float(np.sqrt(np.mean(np.diff(r0.trace.voltage_v) ** 2)))
        lines.append(
            f"| {rate:g} Hz | {n_h} ({1e3 * n_h / rate:g} ms) | {cells[0]} | {cells[1]} | "
            f"{cells[2]} | {pct(r0.rms_share)}, {mrad(r0.peak_rad)}, {chatter:.2f} V | "
            f"{verdict(bounded)}: {pct(r1.rms_share)}, {mrad(r1.peak_rad)} | "
            f"{bws[0]:.2f} / {bws[1]:.2f} |"
        )
    return lines


# (designed-in delay [ms], the rig's real delay [ms]): the blocks told the identified delay
# (PARAMS.json delay_s, as the console designs them) against a rig that late or not quite
DELAYS_MS = ((0, 0), (0, 10), (5, 5), (10, 10), (10, 8), (10, 12), (15, 15), (20, 20))


def delay_rows(settings: Settings) -> list[str]:
    """The shipped tuning on a late rig, the delay designed in or not: pole grid (648 points,
    the rig's delay), the nonlinear step at 20 and 8 m/s (the simulator's own sub-sample
    latency), bandwidth of the linear loop."""
    lines = []
    f_hz = np.linspace(0.05, 6.0, 300)
    dt = 1.0 / settings.loop.rate_hz
    for kind in KINDS_DELAY:
        for designed_ms, real_ms in DELAYS_MS:
            designed, real = 1e-3 * designed_ms, 1e-3 * real_ms
            extra = (real - designed) / dt
            grid = hs.robustness_grid(
                settings, kind, SPEEDS, delays=(extra,), designed_delay_s=designed
            )
            bad = sum(not p.stability.stable for p in grid)
            worst = max(p.stability.rig_radius for p in grid)
            steps = []
            for speed in SPEEDS:
                r = hs.step_case(
                    settings,
                    kind,
                    speed,
                    rig=hs.perturbed_rig(latency_s=real),
                    designed_delay_s=designed,
                )
                ok = bounded_step(r)
                steps.append(f"{verdict(ok)}: {pct(r.rms_share)}, {mrad(r.peak_rad)}")
            bws = []
            for speed in SPEEDS:
                loop, _ = hs.linear_loop(
                    settings, kind, speed, delay_samples=extra, designed_delay_s=designed
                )
                bws.append(hs.bandwidth_hz(f_hz, ha.frequency_response(loop, f_hz)))
            lines.append(
                f"| {kind} | {designed_ms:g} | {real_ms:g} | {bad} ({worst:.4f}) | {steps[0]} | "
                f"{steps[1]} | {bws[0]:.2f} / {bws[1]:.2f} |"
            )
    return lines


KINDS_DELAY = ("transparent", "paper")

# An unknown extra sample: the rig later than identified by this much, the blocks not told
UNKNOWN_LATE_MS = (0.0, 2.5, 5.0, 7.5, 10.0, 12.0)


def tunings(settings: Settings) -> dict[str, Settings]:
    """The named tunings (TUNINGS) and the robust one without its margin, by name."""
    named = {**TUNINGS, "robust, margin 0": {**ROBUST_TUNING, "delay_margin_s": 0.0}}
    order = ("shipped", "robust", "robust, margin 0", "fast")  # the tables' row order
    return {name: hs.with_controller(settings, **named[name]) for name in order}


def bounded_step(r: hs.StepResult) -> bool:
    """Below the trip angle, and the last second's δ − θ_h spans < 10 mrad (a limit cycle
    held by the drive's limits is not bounded)."""
    tail = r.trace.time_s > r.trace.time_s[-1] - 1.0
    spread = float(np.ptp((r.trace.steer_ref_rad - r.trace.steer_angle_rad)[tail]))
    return r.stable and spread < 0.010


def unknown_delay_rows(settings: Settings) -> list[str]:
    """Per tuning and per delay the rig has beyond the identified one (the blocks designed
    for the identified one + the tuning's margin): pole grid (648 points), the nonlinear
    step at 20 and 8 m/s (τ̂ feeds the bike; the worst peak with the bike driven by the true
    torque too), bandwidth of the linear loop."""
    lines = []
    f_hz = np.linspace(0.05, 6.0, 300)
    dt = 1.0 / settings.loop.rate_hz
    for name, tuned in tunings(settings).items():
        for late_ms in UNKNOWN_LATE_MS:
            late = 1e-3 * late_ms
            grid = hs.robustness_grid(tuned, "transparent", SPEEDS, delays=(late / dt,))
            bad = sum(not p.stability.stable for p in grid)
            worst = max(p.stability.rig_radius for p in grid)
            cells, true_peaks = [], []
            for speed in SPEEDS:
                rig = hs.perturbed_rig(latency_s=late)
                r = hs.step_case(tuned, "transparent", speed, rig=rig)
                t = hs.step_case(tuned, "transparent", speed, rig=rig, bike_from_true_torque=True)
                true_peaks.append(t.peak_rad)
                cells.append(f"{verdict(bounded_step(r))}: {pct(r.rms_share)}, {mrad(r.peak_rad)}")
            bws = []
            for speed in SPEEDS:
                loop, _ = hs.linear_loop(tuned, "transparent", speed, delay_samples=late / dt)
                bws.append(hs.bandwidth_hz(f_hz, ha.frequency_response(loop, f_hz)))
            lines.append(
                f"| {name} | {late_ms:g} | {bad} ({worst:.4f}) | {cells[0]} | {cells[1]} | "
                f"{mrad(max(true_peaks))} | {bws[0]:.2f} / {bws[1]:.2f} |"
            )
    return lines


def robust_shift_rows(settings: Settings) -> list[str]:
    """The robust tuning on rigs identified as late (its margin on top of the identified
    delay): pole grid with the rig as late as identified and 5 or 10 ms later."""
    tuned = hs.with_controller(settings, **ROBUST_TUNING)
    dt = 1.0 / settings.loop.rate_hz
    lines = []
    for identified_ms in (0.0, 2.5, 5.0):
        later = (0.0, 5.0, 10.0)
        grid = hs.robustness_grid(
            tuned,
            "transparent",
            SPEEDS,
            delays=tuple(1e-3 * ms / dt for ms in later),
            designed_delay_s=1e-3 * identified_ms,
        )
        cells = []
        for ms in later:
            pts = [p for p in grid if abs(p.delay_samples - 1e-3 * ms / dt) < 1e-9]
            bad = sum(not p.stability.stable for p in pts)
            cells.append(f"{bad} ({max(p.stability.rig_radius for p in pts):.4f})")
        lines.append(f"| {identified_ms:g} | " + " | ".join(cells) + " |")
    return lines


def robust_step_rows(settings: Settings) -> list[str]:
    """The shipped, robust and fast tunings' steps (20 m/s, τ̂ feeds the bike) with J_eq,
    β'_eq, β_s ±30 % (the 8 corners) and the hands of the step table, the rig as late as
    identified and one sample later: how many cases are bounded and within 2x, the worst RMS
    and peak."""
    cases: list[tuple[str, dict[str, Any]]] = []
    corners = list(itertools.product((0.7, 1.3), (0.7, 1.3), (0.7, 1.3)))
    hands = ((500.0, 0.0, 0.0), (500.0, 10.0, 0.05), (100.0, 5.0, 0.025), (0.0, 10.0, 0.05))
    hands += ((0.0, 0.0, 0.05),)
    lines = []
    named = [(n, t) for n, t in tunings(settings).items() if n in ("shipped", "robust", "fast")]
    for (name, tuned), late_ms in itertools.product(named, (0.0, 10.0)):
        late = 1e-3 * late_ms
        cases = [
            (
                f"J×{fj:g} β'×{fb:g} β_s×{fs:g}",
                {"rig": hs.perturbed_rig(fj, fb, fs, latency_s=late)},
            )
            for fj, fb, fs in corners
        ]
        cases += [
            (
                f"hands k={k:g} c={c:g} J={jh:g}",
                {
                    "hands": ha.Hands(k, c, jh),
                    "rig": hs.perturbed_rig(hands=ha.Hands(k, c, jh), latency_s=late),
                },
            )
            for k, c, jh in hands
        ]
        for group, members in (
            ("J, β', β_s ±30 % (8 corners)", cases[:8]),
            ("hands (5)", cases[8:]),
        ):
            results = [(n, hs.step_case(tuned, "transparent", 20.0, **kw)) for n, kw in members]
            bounded = sum(bounded_step(r) for _, r in results)
            within = sum(
                bounded_step(r) and r.rms_share <= 0.10 and r.peak_rad <= 0.010 for _, r in results
            )
            worst_rms = max(results, key=lambda nr: nr[1].rms_share)
            worst_peak = max(results, key=lambda nr: nr[1].peak_rad)
            lines.append(
                f"| {name} | {late_ms:g} | {group} | {bounded} | {within} | "
                f"{pct(worst_rms[1].rms_share)} ({worst_rms[0]}) | "
                f"{mrad(worst_peak[1].peak_rad)} ({worst_peak[0]}) |"
            )
    return lines


# the scan of a tuning chosen by the designed delay (docs/haptic.md): fastest first
SCHEDULE_DELAYS_MS = (0.0, 2.5, 5.0, 7.5, 10.0)
SCHEDULE_TUNINGS = tuple(itertools.product((11.0, 10.0, 9.0, 8.0), (0.0, 0.0025, 0.005)))


def schedule_rows(settings: Settings, tolerance_s: float = 0.001) -> list[str]:
    """Per designed delay, the fastest (f_d, T_e) of SCHEDULE_TUNINGS whose 648-point grid
    holds with the rig as late as designed and ``tolerance_s`` either way (not earlier than
    no delay), with its worst step of 20 / 8 m/s (τ̂ or the true torque to the bike) and its
    bandwidth. ``--delay-schedule``: printed, not part of the default run (about 2 min)."""
    lines = []
    f_hz = np.linspace(0.05, 6.0, 300)
    dt = 1.0 / settings.loop.rate_hz
    for designed_ms in SCHEDULE_DELAYS_MS:
        designed = 1e-3 * designed_ms
        row = f"| {designed_ms:g} | none of the scan | | | |"
        for fd, te in SCHEDULE_TUNINGS:
            tuned = settings.model_copy(
                update={
                    "controller": settings.controller.model_copy(
                        update={"tracking_time_constant_s": te, "dob_bandwidth_hz": fd}
                    )
                }
            )
            around = (designed - tolerance_s, designed, designed + tolerance_s)
            reals = [r for r in around if r >= 0.0]
            grid = hs.robustness_grid(
                tuned,
                "transparent",
                SPEEDS,
                delays=tuple((r - designed) / dt for r in reals),
                designed_delay_s=designed,
            )
            if any(not p.stability.stable for p in grid):
                continue
            steps = [
                hs.step_case(
                    tuned, "transparent", v, bike_from_true_torque=t, designed_delay_s=designed
                )
                for v in SPEEDS
                for t in (False, True)
            ]
            bws = [
                hs.bandwidth_hz(f_hz, hs.bode(tuned, "transparent", v, f_hz, designed))
                for v in SPEEDS
            ]
            peak, rms = max(r.peak_rad for r in steps), max(r.rms_share for r in steps)
            row = (
                f"| {designed_ms:g} | f_d {fd:g} Hz, T_e {1e3 * te:g} ms | {mrad(peak)} | "
                f"{pct(rms)} | {bws[0]:.2f} / {bws[1]:.2f} |"
            )
            break
        lines.append(row)
    return lines


def main() -> int:
    if "--trade-off-rows" in sys.argv[1:]:  # only the rows of TRADE_OFF[from:], printed
        start = int(sys.argv[sys.argv.index("--trade-off-rows") + 1])
        print("\n".join(trade_off_rows(load_settings(), TRADE_OFF[start:])))
        return 0
    if "--unknown-delay" in sys.argv[1:]:  # only the robust tuning's tables, printed
        print("\n".join(unknown_delay_rows(load_settings())))
        print("\n".join(robust_step_rows(load_settings())))
        print("\n".join(robust_shift_rows(load_settings())))
        return 0
    if "--delay-schedule" in sys.argv[1:]:
        print(
            "| designed delay [ms] | fastest tuning holding ±1 ms | worst peak [mrad] | "
            "worst RMS | bandwidth 20 / 8 m/s [Hz] |\n|---|---|---|---|---|"
        )
        print("\n".join(schedule_rows(load_settings())))
        return 0
    settings = load_settings()
    t0 = time.perf_counter()
    lines = [
        "# Haptic transparency (issue 12)",
        "",
        f"`.venv/bin/python bench/bench_haptic.py` on {platform.machine()}, "
        f"Python {platform.python_version()}; controller settings: "
        f"`{settings.controller.model_dump()}`; PID: `{settings.pid.model_dump()}`.",
        "",
        "Targets: step RMS ≤ 5 % of δ's swing and peak ≤ 5 mrad; |θ_h/δ| within ±1 dB and "
        "±10° to 3 Hz; robust cases stable and within 2× the step target; rest < 1 mrad.",
        "",
        "## Step, 10 N m",
        "",
        "| controller | speed | bike from | window | δ swing [mrad] | RMS δ−θ_h | peak [mrad] "
        "| meets | τ̂ settling (5 %) | τ̂ overshoot |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for kind, speed, truth in itertools.product(hs.KINDS, SPEEDS, (False, True)):
        r = hs.step_case(settings, kind, speed, bike_from_true_torque=truth)
        ok = r.rms_share <= 0.05 and r.peak_rad <= 0.005
        lines.append(
            f"| {kind} | {speed:g} m/s | {'true τ' if truth else 'τ̂'} | {r.window_s:.2f} s | "
            f"{mrad(r.swing_rad)} | {pct(r.rms_share)} | {mrad(r.peak_rad)} | {verdict(ok)} | "
            f"{r.estimator_settling_s:.2f} s | {pct(r.estimator_overshoot)} |"
        )
    lines += [
        "",
        "## Frequency response θ_h/δ (rider-torque sines, 5 N m, nonlinear rig)",
        "",
        "| controller | speed | "
        + " | ".join(f"{f:g} Hz" for f in hs.SINE_FREQUENCIES_HZ)
        + " | bandwidth (linear loop) | chirp max dev. to 3 Hz |",
        "|---|---|" + "---|" * len(hs.SINE_FREQUENCIES_HZ) + "---|---|",
    ]
    grid_f = np.linspace(0.05, 10.0, 400)
    for kind, speed in itertools.product(hs.KINDS, SPEEDS):
        cells = []
        for f in hs.SINE_FREQUENCIES_HZ:
            z = hs.sine_case(settings, kind, speed, f)
            cells.append(f"{20 * math.log10(abs(z)):+.2f} dB {math.degrees(np.angle(z)):+.1f}°")
        bw = hs.bandwidth_hz(grid_f, hs.bode(settings, kind, speed, grid_f))
        fc, hc = hs.chirp_response(settings, kind, speed)
        m = fc <= 3.0
        dev_db = float(np.max(np.abs(20 * np.log10(np.abs(hc[m])))))
        dev_deg = float(np.max(np.abs(np.degrees(np.angle(hc[m])))))
        lines.append(
            f"| {kind} | {speed:g} m/s | "
            + " | ".join(cells)
            + f" | {'> 10' if math.isinf(bw) else f'{bw:.2f}'} Hz | "
            f"{dev_db:.2f} dB / {dev_deg:.1f}° |"
        )
    lines += [
        "",
        "## Robustness: step on the nonlinear rig (20 m/s, τ̂ feeds the bike)",
        "",
        "Target: stable and within 2× the step target (RMS ≤ 10 %, peak ≤ 10 mrad). *Bounded*: "
        "|θ_h| stayed below the trip angle and the last second's δ − θ_h spans < 10 mrad (a "
        "limit cycle held by the drive's limits is not bounded); stability proper: the pole "
        "grid below.",
        "",
        "| controller | case | bounded | RMS δ−θ_h | peak [mrad] | within 2× |",
        "|---|---|---|---|---|---|",
    ]
    cases: list[tuple[str, dict]] = []
    for fj, fb, fs in itertools.product((0.7, 1.3), (0.7, 1.3), (0.7, 1.3)):
        cases.append((f"J×{fj:g} β'×{fb:g} β_s×{fs:g}", {"rig": hs.perturbed_rig(fj, fb, fs)}))
    cases.append(("extra delay 1 sample", {"delay_samples": 1}))
    for k, c, jh in (
        (500.0, 0.0, 0.0),
        (500.0, 10.0, 0.05),
        (100.0, 5.0, 0.025),
        (0.0, 10.0, 0.05),
        (0.0, 0.0, 0.05),
    ):
        cases.append((f"hands k={k:g} c={c:g} J={jh:g}", {"hands": ha.Hands(k, c, jh)}))
    for kind in hs.KINDS:
        for name, kw in cases:
            r = hs.step_case(settings, kind, 20.0, **kw)
            bounded = bounded_step(r)
            ok = bounded and r.rms_share <= 0.10 and r.peak_rad <= 0.010
            lines.append(
                f"| {kind} | {name} | {verdict(bounded)} | {pct(r.rms_share)} | "
                f"{mrad(r.peak_rad)} | {verdict(ok)} |"
            )
    lines += [
        "",
        "## Robustness: closed-loop poles over the grid (linear loop)",
        "",
        "J_eq, β'_eq × {0.7, 1, 1.3}; hands k ∈ {0, 100, 250, 500} N m/rad, c ∈ {0, 5, 10} "
        "N m s/rad, J_hand ∈ {0, 0.025, 0.05} kg m²; 20 and 8 m/s. *Stable*: no unstable mode "
        "beyond those of the bike held by the same hands with a perfect bar "
        "(core.haptic_analysis.loop_stability); radius: largest |z| once those are set aside.",
        "",
        "| controller | extra delay | points | unstable | worst radius | worst case |",
        "|---|---|---|---|---|---|",
    ]
    for kind in hs.KINDS:
        grid = hs.robustness_grid(settings, kind, SPEEDS)
        for d in (0, 1):
            pts = [p for p in grid if p.delay_samples == d]
            bad = [p for p in pts if not p.stability.stable]
            worst = max(pts, key=lambda p: p.stability.rig_radius)
            h = worst.hands
            lines.append(
                f"| {kind} | {d} | {len(pts)} | {len(bad)} | {worst.stability.rig_radius:.4f} | "
                f"{worst.speed_m_s:g} m/s, J×{worst.factor_j:g}, β'×{worst.factor_beta:g}, "
                f"k={h.stiffness_nm_per_rad:g}, c={h.damping_nm_s_per_rad:g}, "
                f"J_h={h.inertia_kg_m2:g} |"
            )
    lines += [
        "",
        "## Speed sweep: the whole loop over the hands grid (nominal plant, no extra delay)",
        "",
        "What PUT /api/speed (and /api/vehicle) now checks before it changes the bike: a speed "
        "at which any hands of the grid make the running loop unstable is refused (422 "
        "`unstable_loop` with the poles).",
        "",
        "| controller | speed [m/s] | unstable hands (of 36) | worst radius |",
        "|---|---|---|---|",
    ]
    for kind in hs.KINDS:
        for speed in SWEEP_SPEEDS:
            blocks = hs.loop_blocks(settings, kind, speed)
            verdicts = []
            for k, c, jh in itertools.product(hs.HAND_STIFFNESS, hs.HAND_DAMPING, hs.HAND_INERTIA):
                loop, ideal = hs.linear_loop(
                    settings, kind, speed, hands=ha.Hands(k, c, jh), blocks=blocks
                )
                verdicts.append(ha.loop_stability(loop, ideal))
            bad = sum(not v.stable for v in verdicts)
            radius = max(v.rig_radius for v in verdicts)
            lines.append(f"| {kind} | {speed:g} | {bad} | {radius:.4f} |")
    lines += [
        "",
        "## Design trade-off (transparent): performance against the extra-delay margin",
        "",
        "N: the inversion's horizon (`horizon_samples`), T_e, f_d, DOB order, κ "
        "(`velocity_feedback`), α (`command_smoothing`). Step at 20 m/s "
        "(nonlinear rig, τ̂ feeds the bike); bandwidth from the linear loop; pole grid as above "
        "(648 points per delay; the last column: the rig one sample late and the blocks "
        "designed for it). The first row is the shipped design.",
        "",
        "| N | T_e [s] | f_d [Hz] | order | κ | α | RMS 20 m/s | peak [mrad] | bandwidth "
        "20 / 8 m/s [Hz] | unstable, no delay | unstable, +1 sample | worst radius, +1 sample | "
        "unstable, 1 sample designed in |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += trade_off_rows(settings, TRADE_OFF)
    lines += [
        "",
        "## Loop rate (transparent): the extra sample at 100, 200 and 500 Hz",
        "",
        "The shipped tuning (T_e, f_d and the DOB order are continuous quantities) at other "
        "loop rates, with the horizon N each rate needs: N = 1 inverts the sampled plant in "
        "one step, which cancels its sampling zero, and above 100 Hz that zero lies outside "
        "the unit circle (an alternating mode at the Nyquist rate). Pole grid as above: "
        "unstable points of 648 (worst radius) with no extra delay, one extra sample (1/rate) "
        "and 10 ms extra. Steps: nonlinear rig, 20 m/s, τ̂ feeds the bike, RMS and peak "
        "[mrad], and the command's sample-to-sample change RMS Δu (the alternating mode shows "
        "there: the bar filters it out of the angle); with one extra sample, whether it "
        "stayed bounded.",
        "",
        "| rate | N | unstable, no delay | unstable, +1 sample | unstable, +10 ms | step, Δu | "
        "step, +1 sample | bandwidth 20 / 8 m/s [Hz] |",
        "|---|---|---|---|---|---|---|---|",
        *rate_rows(settings),
    ]
    lines += [
        "",
        "The three rows with κ or α ≠ their defaults are Nelder–Mead minima of the worst |z| "
        "with one extra sample (the first two with f_d ≥ 1 Hz, the third at the 1 Hz bound). "
        "No design of this table (each designed for the identified delay) is stable over the "
        "whole grid with the extra sample unknown to it; designed in: the next table; a "
        'design for more than identified: the table "An unknown extra sample".',
    ]
    lines += [
        "",
        "## Delay designed in: a rig whose measurement is late, and told so",
        "",
        "The identified command→measurement delay (PARAMS.json `delay_s`) is designed into the "
        "torque estimators and the transparency controller alike (its DOB runs on the "
        "measurement's clock, an exact state predictor brings it to the tick). Shipped tuning; "
        "rows: the delay the blocks are designed for and the rig's real one (the simulator's "
        "sub-sample latency; the pole grid's fractional delay line). Pole grid over the 648 "
        "points at the real delay: unstable (worst radius). Steps: nonlinear rig, τ̂ feeds "
        "the bike, bounded or not, RMS, peak [mrad] (of δ − θ_h as the encoder reports it, "
        "late on a late rig). Bandwidth of the linear loop (the bar's true angle at the tick "
        "against δ).",
        "",
        "| controller | designed [ms] | real [ms] | unstable of 648 | step 20 m/s | "
        "step 8 m/s | bandwidth 20 / 8 m/s [Hz] |",
        "|---|---|---|---|---|---|---|",
        *delay_rows(settings),
    ]
    lines += [
        "",
        "## An unknown extra sample: the robust tuning",
        "",
        "The rig measures later than its identified delay and the blocks are not told. The "
        "robust tuning (`GET /api/controller` `tunings`, docs/haptic.md) designs every block "
        f"for more than identified: `{ROBUST_TUNING}`. Rows: the tuning and how much later "
        "than identified the rig measures. Pole grid over the 648 points: unstable (worst "
        "radius). Steps: nonlinear rig, τ̂ feeds the bike, bounded or not, RMS, peak [mrad] "
        "(δ − θ_h as the encoder reports it); the worst peak of both speeds with the bike "
        "driven by the true torque. Bandwidth of the linear loop.",
        "",
        "| tuning | rig later by [ms] | unstable of 648 | step 20 m/s | step 8 m/s | "
        "peak, true τ to the bike | bandwidth 20 / 8 m/s [Hz] |",
        "|---|---|---|---|---|---|---|",
        *unknown_delay_rows(settings),
        "",
        "Steps at 20 m/s on the perturbed nonlinear rig, as late as identified (0) and one "
        "sample later (10 ms), nobody told: cases bounded, within 2× the step target (RMS ≤ "
        "10 %, peak ≤ 10 mrad), the worst.",
        "",
        "| tuning | rig later by [ms] | cases | bounded | within 2× | worst RMS | "
        "worst peak [mrad] |",
        "|---|---|---|---|---|---|---|",
        *robust_step_rows(settings),
        "",
        "The robust tuning on a rig identified as late (the margin on top of the identified "
        "delay; the console checks the loop at the identified delay and refuses what does not "
        "hold there): unstable of 648 (worst radius).",
        "",
        "| identified [ms] | as identified | 5 ms later | 10 ms later |",
        "|---|---|---|---|",
        *robust_shift_rows(settings),
    ]
    lines += [
        "",
        "## Rest: hands off, 10 s",
        "",
        "| controller | speed | θ_h peak-to-peak [mrad] | (θ_h − δ) p-p [mrad] | < 1 mrad |",
        "|---|---|---|---|---|",
    ]
    robust, fast = tunings(settings)["robust"], tunings(settings)["fast"]
    rest = [(kind, kind, settings, 0.0, 0.0) for kind in hs.KINDS]
    rest += [
        ("transparent, 10 ms designed in (rig 10 ms late)", "transparent", settings, 0.01, 0.0),
        ("transparent, robust tuning", "transparent", robust, 0.0, 0.0),
        ("transparent, robust tuning, rig 10 ms later", "transparent", robust, 0.0, 0.01),
        ("transparent, fast tuning", "transparent", fast, 0.0, 0.0),
    ]
    for (label, kind, tuned, designed, late), speed in itertools.product(rest, SPEEDS):
        theta_pp, err_pp = hs.rest_case(tuned, kind, speed, designed_delay_s=designed, late_s=late)
        lines.append(
            f"| {label} | {speed:g} m/s | {mrad(theta_pp)} | {mrad(err_pp)} | "
            f"{verdict(theta_pp < 0.001)} |"
        )
    lines += ["", f"Total {time.perf_counter() - t0:.0f} s (wall, shared machine)."]
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
