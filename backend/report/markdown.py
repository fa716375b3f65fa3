"""report.md: every figure with its caption, then the numbers, from :class:`ReportData`.

Pure text: no matplotlib, no clock, no file system, so the same data give the same bytes.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

from backend.report import studies as st
from core import identification as ident

FIGURE_FILES = (
    "fig03_sharp_step.png",
    "eigenvalues_vs_speed.png",
    "fig05_validation_chirp.png",
    "fig06_validation_rectangle.png",
    "adaptive_convergence.png",
    "fig08_estimators.png",
    "fig09_pid_tracking.png",
    "fig10_blocked_torque.png",
    "fig11_blocked_current.png",
    "fig12_blocked_angle.png",
    "transparency_bode.png",
    "transparency_robustness.png",
)
"""Every PNG the report writes, in the order report.md shows them."""

RAD_TO_DEG = 180.0 / math.pi


def _f(x: float, digits: int = 3) -> str:
    """Fixed-point number; ``–`` for nan, ``never`` for inf."""
    if isinstance(x, float) and math.isnan(x):
        return "–"
    if isinstance(x, float) and math.isinf(x):
        return "never"
    return f"{x:.{digits}f}"


def _g(x: float, digits: int = 4) -> str:
    """Significant-figure number, plain notation."""
    return f"{x:.{digits}g}"


def _complex(z: complex, digits: int = 3) -> str:
    if abs(z.imag) <= 1e-12 * max(1.0, abs(z)):
        return f"{z.real:.{digits}f}"
    return f"{z.real:.{digits}f} {'+' if z.imag >= 0 else '−'} {abs(z.imag):.{digits}f}j"


def _table(header: Sequence[str], rows: Iterable[Sequence[str]], align: str = "") -> list[str]:
    """A markdown table; ``align`` is one of ``l``/``r`` per column (default: first left)."""
    align = align or "l" + "r" * (len(header) - 1)
    marks = ["---" if a == "l" else "---:" for a in align]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(marks) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


# --------------------------------------------------------------------- figures


def captions(d: st.ReportData) -> dict[str, tuple[str, str]]:
    """``filename -> (title, caption)``."""
    step, cl, b = d.step, d.closed_loop, d.blocked
    tp, dp = step.steer_peak
    yaw_zero = st.sign_changes(step.time_s, step.yaw_rad)
    ident_run = d.identification.runs[st.IDENTIFICATION_RUN]
    lu = cl.metrics["Luenberger"]
    return {
        "fig03_sharp_step.png": (
            "Fig. 3 — Sharp (1971) motorcycle, 10 N m rider torque step at 20 m/s",
            f"Steer δ, roll φ and yaw ψ of the virtual motorcycle (core.sharp, exact ZOH at "
            f"{1e3 * step.dt:g} ms) after a {step.torque_nm:g} N m step from straight running; "
            f"left the whole {step.time_s[-1]:g} s, right the first 0.6 s. Positive torque turns "
            f"the handlebar right (SAE axes, z down). δ peaks at {RAD_TO_DEG * dp:.2f}° after "
            f"{1e3 * tp:.0f} ms; ψ starts the wrong way and changes sign at "
            + " and ".join(f"{t:.3f} s" for t in yaw_zero[:2])
            + ": counter-steering. Beyond ~1 s the roll leaves the small-angle range of the "
            "linear model (capsize is slightly unstable at 20 m/s).",
        ),
        "eigenvalues_vs_speed.png": (
            "Eigenvalues against speed (not a figure of the paper)",
            "Growth rate Re λ (top, and zoomed around 0) and damped frequency (bottom) of the "
            "eight roots of eq. (1), named at 20 m/s and followed by continuity "
            f"({d.sweep.speeds_m_s.size} speeds from {d.sweep.speeds_m_s[0]:g} to "
            f"{d.sweep.speeds_m_s[-1]:g} m/s). Dotted: the speeds where weave, capsize and "
            "wobble change stability; shaded: every mode stable.",
        ),
        "fig05_validation_chirp.png": (
            "Fig. 5 — validation on a chirp 0.1-4 Hz, 1 V",
            "Open-loop response of the simulated rig (stick-slip friction, 40000-count "
            "encoder) to the paper's validation chirp, against the models identified from "
            "the 0.1-2 Hz, 3 V chirp (output-error, the default, and the paper's adaptive "
            "gradient), each simulated from the same voltage with stick-slip friction. "
            "Velocity: the same 10 Hz state-variable filter on both angles. Zoom: the bar "
            "sticks at each reversal; events are located exactly, so nothing chatters "
            "(the paper's zoom shows chattering from its sign function).",
        ),
        "fig06_validation_rectangle.png": (
            "Fig. 6 — validation on a bipolar rectangle, 1 V",
            "As Fig. 5 for the 1 V bipolar rectangle (period 4 s, assumed: the paper gives "
            "none). 2.5 N m of drive against β_s = 1.73 N m: the bar runs at a constant "
            "0.055 rad/s and reverses without sticking.",
        ),
        "adaptive_convergence.png": (
            "Adaptive gradient (eq. 9): convergence",
            "The estimate of the adaptive law (sign corrected, normalized, gain K/k on pass "
            f"k) along its passes over the {len(ident_run) * ident_run.dt:g} s "
            "identification chirp, from the default start (Table 1 rounded) and from half "
            "and twice it, against the simulator's truth and the batch estimates. β'_eq and "
            "β_s converge within two passes; J_eq creeps towards the least-squares value, "
            "which is biased (the inertia torque is a few per cent of the viscous one at "
            "100 Hz): see the identification table.",
        ),
        "fig08_estimators.png": (
            "Fig. 8 — rider-torque estimates, 10 N m step, closed haptic loop",
            f"The console itself (lockstep simulated rig, RUN mode, {cl.speed_m_s:g} m/s) "
            f"while the virtual rider pushes {cl.step_nm:g} N m: the three estimates it runs "
            "every tick against the simulator's true torque. Grey: the simulated bar is "
            "stuck; blue band: ±β_s around the Luenberger estimate where the estimators take "
            "the bar as stuck (the rider torque is known only that well). The paper's 0.2 s / "
            f"5 % is met on the linear plant; here friction gives {lu.settling_s:.2f} s and "
            f"{100 * lu.overshoot:.1f} % (Luenberger).",
        ),
        "fig09_pid_tracking.png": (
            "Fig. 9 — PID tracking of δ by θ_h",
            "Same run as Fig. 8: the bike's steer angle δ (the reference, eq. 10) and the "
            "handlebar angle θ_h, their difference and the motor voltage. The rider's push "
            f"deflects the bar by up to {1e3 * np.max(np.abs(cl.tracking_error_rad)):.0f} mrad "
            "until the PID's integral takes it up; the plateau near 0.2 s is the bar stuck.",
        ),
        "fig10_blocked_torque.png": (
            "Fig. 10 — estimated rider torque, PWM 40 % / 5 V, bar blocked by the rider",
            "Section 5's experiment on the simulated rig: PWM 40 %, 5 V (period 1 s, "
            "assumed), the rider's grip a spring-damper (300 N m/rad, 3 N m s/rad) holding the "
            "bar, estimators replayed exactly as the console runs them. Where the bar comes "
            "to rest against the grip the friction is unknown within ±β_s (blue band): the "
            f"estimates sit at its centre, the truth at its edge ({b.duration_s:g} s shown).",
        ),
        "fig11_blocked_current.png": (
            "Fig. 11 — estimated vs measured motor current",
            "Same run. The Luenberger observer's estimate equals the measurement: its gain "
            "places the measured states' error poles at 0 (deadbeat), so the corrected "
            "estimate is the measurement; its one-step prediction (the a-priori estimate, "
            "i.e. the predictor form of eq. 20) shows what the model predicts. Kalman: "
            "filtered estimate.",
        ),
        "transparency_bode.png": (
            "θ_h/δ of the whole haptic loop (issue 12)",
            "Frequency response of the handlebar angle to the bike's steer angle for a rider "
            "torque input, from the whole loop as one linear system (core.haptic_analysis: bar, "
            "motor, torque estimator, bike, controller, exact ZOH); dots: rider-torque sines "
            "on the nonlinear rig simulator at 20 m/s. Green band: the ±1 dB / ±10° target up "
            "to 3 Hz. Solid 20 m/s, dotted 8 m/s.",
        ),
        "transparency_robustness.png": (
            "Robustness grid (issue 12)",
            "Largest closed-loop |z| once the held bike's own unstable modes are set aside, "
            "for J_eq and β'_eq × 0.7 or 1.3, hands 0 or 500 N m/rad, 0 or 10 N m s/rad, 0 or "
            "0.05 kg m² (the grid's corners; bench/results/haptic.md has the whole grid), at "
            "20 and 8 m/s, without (o) and with (x) one extra sample of measurement delay "
            "that the blocks do not know of, (+) with that sample designed into the "
            "estimator and the controller (the identified delay_s), and (^, transparent) the "
            "robust named tuning with the sample unknown (docs/haptic.md).",
        ),
        "fig12_blocked_angle.png": (
            "Fig. 12 — estimated vs measured handlebar angle",
            "As Fig. 11 for the angle (mrad). The prediction runs ahead at each PWM edge: the "
            "torque estimate lags the grip's, so the model expects more motion.",
        ),
    }


def _figures_section(d: st.ReportData) -> list[str]:
    lines = ["## Figures", ""]
    caps = captions(d)
    for name in FIGURE_FILES:
        title, caption = caps[name]
        lines += [f"### {title}", "", f"![{title}]({name})", "", f"`{name}`: {caption}", ""]
    return lines


# --------------------------------------------------------------------- numbers


def _sharp_section(d: st.ReportData) -> list[str]:
    f, sweep, step = d.facts, d.sweep, d.step
    lines = [
        "## Virtual motorcycle (Sharp 1971), paper section 3",
        "",
        f"### Modes at {f.speed_m_s:g} m/s",
        "",
    ]
    rows = []
    for m in f.modes:
        if m.imag < 0.0:
            continue  # one line per conjugate pair
        stable = {True: "yes", False: "**no**", None: "neutral"}[m.stable]
        tau = f"{1.0 / abs(m.real):.3f}" if m.real != 0.0 else "–"
        if m.imag == 0.0:
            rows.append([m.name, f"{m.real:.3f}", "–", "–", tau, stable])
        else:
            rows.append(
                [
                    m.name,
                    f"{m.real:.3f} ± {m.imag:.3f}j",
                    f"{m.frequency_hz:.3f}",
                    f"{m.damping_ratio:.3f}",
                    tau,
                    stable,
                ]
            )
    lines += _table(
        ["mode", "eigenvalue λ [1/s]", "frequency [Hz]", "damping ζ", "1/∣Re λ∣ [s]", "stable"],
        rows,
    )
    slow = ", ".join(f"{z:.3f}" for z in f.slow_rhp_zeros_rad_s) or "none"
    lines += [
        "",
        f"### Torque→yaw transfer function ψ/τ at {f.speed_m_s:g} m/s, next to the paper's",
        "",
        *_table(
            ["quantity", "paper", "this model"],
            [
                [
                    "right-half-plane zero of ψ/τ [rad/s]",
                    f"{st.PAPER_RHP_ZERO_RAD_S:.3f}",
                    f"{f.fast_rhp_zero_rad_s:.3f}",
                ],
                [
                    "leading numerator coefficient ψ̈(0⁺)/τ [rad/s² per N m]",
                    f"{st.PAPER_LEADING_COEFFICIENT:.3f}",
                    f"{f.leading_coefficient:.5f}",
                ],
                [
                    "degree of numerator / denominator (minimal)",
                    "4 / not printed",
                    f"{f.numerator_degree} / {f.denominator_degree}",
                ],
                ["the same zero at 15 m/s [rad/s]", "–", f"{f.fast_rhp_zero_15_m_s:.3f}"],
                ["other right-half-plane zeros [rad/s]", "none", slow],
                [
                    "RHP root of the printed numerator, as printed / with our leading coefficient",
                    f"{f.paper_polynomial_rhp_root:.3f} / {f.paper_polynomial_rhp_root_ours:.3f}",
                    "–",
                ],
            ],
            "lrr",
        ),
        "",
        "All zeros [1/s]: " + ", ".join(_complex(z, 3) for z in f.yaw_zeros) + ".",
        "",
        "The full model's minimal ψ/τ has degree 7 over 9, not the paper's printed quartic, so "
        "the printed numerator cannot be reproduced at 20 m/s; its fast zero matches ours at "
        "15 m/s. The leading coefficient depends on the mass matrix only (the same at every "
        "speed), and the paper's own 78.349 is the root of its polynomial with −0.0552 in "
        "place of the rounded −0.055 (docs/sharp-model.md).",
        "",
        "### Stability against speed",
        "",
    ]
    rows = [
        [c.mode, f"{c.speed_m_s:.3f}", f"{3.6 * c.speed_m_s:.1f}", "stable" if c.stable_above
         else "unstable"]
        for c in sweep.changes
    ]  # fmt: skip
    lines += _table(["mode", "stability change [m/s]", "[km/h]", "above it"], rows)
    spans = ", ".join(f"{lo:.3f}–{hi:.3f} m/s" for lo, hi in sweep.stable_ranges) or "none"
    tp, dp = step.steer_peak
    lines += [
        "",
        f"Within {sweep.speeds_m_s[0]:g}-{sweep.speeds_m_s[-1]:g} m/s every mode is stable only "
        f"in {spans}.",
        "",
        f"### Fig. 3 in numbers ({step.torque_nm:g} N m at {step.speed_m_s:g} m/s)",
        "",
        f"δ peaks at {RAD_TO_DEG * dp:+.3f}° at {tp:.3f} s; ψ changes sign at "
        + ", ".join(f"{t:.3f} s" for t in st.sign_changes(step.time_s, step.yaw_rad))
        + ".",
        "",
    ]
    rows = []
    for t in (0.02, 0.2, 1.0, 3.0):
        if t <= step.time_s[-1] + 1e-9:
            delta, phi, psi = step.at(t)
            rows.append(
                [
                    f"{t:g}",
                    f"{RAD_TO_DEG * delta:+.3f}",
                    f"{RAD_TO_DEG * phi:+.3f}",
                    f"{RAD_TO_DEG * psi:+.3f}",
                ]
            )
    lines += _table(["t [s]", "δ [deg]", "φ [deg]", "ψ [deg]"], rows)
    return [*lines, ""]


def _pm(value: float, std: float, digits: int) -> str:
    return f"{_g(value, digits)} ± {_g(std, 2)}" if math.isfinite(std) else _g(value, digits)


def _identification_section(d: st.ReportData) -> list[str]:
    s = d.identification
    report = s.report
    run = s.runs[st.IDENTIFICATION_RUN]
    truth = s.truth
    lines = [
        "## Identification, paper section 4.2 (Fig. 5, 6)",
        "",
        f"Simulated rig (Table 1 with config/rig.toml; stick-slip friction, inductance, "
        f"{d.sensors.encoder_counts_per_rev}-count encoder, {1e3 * d.sensors.current_noise_std_a:g}"
        f" mA current noise), hands off, open loop at {run.rate_hz:g} Hz. Identification run: "
        f"chirp 0.1-2 Hz, 3 V, {len(run) * run.dt:g} s (section 4.2; duration assumed). "
        "Validation (Fig. 5, 6): chirp 0.1-4 Hz, 1 V, 60 s, and bipolar rectangle 1 V, period "
        f"4 s, {st.RECTANGLE_DURATION_S:g} s. Seeds {s.seed}, {s.seed + 1}, {s.seed + 2}. "
        "Standard errors are 1σ (Newey-West); 'well determined': bias + 2σ + unconverged "
        "change < 2 % (core.identification). NRMSE = ‖y − ŷ‖/‖y − ȳ‖ of the model simulated "
        "from the validation voltage (0 = perfect).",
        "",
    ]
    header = [
        "method",
        "J_eq [kg m²]",
        "error",
        "β'_eq [N m s/rad]",
        "error",
        "β_s [N m]",
        "error",
        "well determined J / β' / β_s",
        "NRMSE angle Fig. 5 / 6",
        "NRMSE velocity Fig. 5 / 6",
    ]
    rows = [
        [
            "simulator truth",
            _g(truth[0]),
            "",
            _g(truth[1], 5),
            "",
            _g(truth[2]),
            "",
            "",
            "",
            "",
        ]
    ]
    for method, r in report.results.items():
        err = 100.0 * (r.p / truth - 1.0)
        flags = " / ".join("yes" if f else "no" for f in r.well_determined)
        checks = [s.validation[method].get(name) for name in st.VALIDATION_RUNS]
        angle = " / ".join(_f(c.nrmse_angle, 4) if c else "–" for c in checks)
        velocity = " / ".join(_f(c.nrmse_velocity, 4) if c else "–" for c in checks)
        name = f"{method} (default)" if method == report.default_method else method
        rows.append(
            [
                name,
                _pm(r.p[0], r.std[0], 4),
                f"{err[0]:+.2f} %",
                _pm(r.p[1], r.std[1], 5),
                f"{err[1]:+.2f} %",
                _pm(r.p[2], r.std[2], 4),
                f"{err[2]:+.2f} %",
                flags,
                angle,
                velocity,
            ]
        )
    lines += _table(header, rows, "lrrrrrrlrr")
    lines += [
        "",
        f"Model adequacy (output-error residual over the encoder floor q/√12; flags cleared "
        f"above {ident.MODEL_ADEQUACY_LIMIT:g}): {report.model_adequacy_ratio:.2f}.",
        "",
        "The adaptive gradient from other starts (same law, same run, "
        f"{report.results['adaptive'].fit.get('passes', '?')} passes), final estimate:",
        "",
    ]
    rows = []
    for factor, r in sorted(s.adaptive_from.items()):
        err = 100.0 * (r.p / truth - 1.0)
        rows.append(
            [f"{factor:g} × p0"]
            + [f"{_g(v, 4)} ({e:+.1f} %)" for v, e in zip(r.p, err, strict=True)]
            + [" / ".join(_g(abs(u), 2) for u in r.unconverged)]
        )
    lines += _table(["start", "J_eq", "β'_eq", "β_s", "move over the last pass J / β' / β_s"], rows)
    lines += [
        "",
        "β'_eq and β_s are determined by any method; J_eq only by the output-error fit, "
        "which simulates the angle instead of differentiating it (J_eq/β'_eq ≈ 3 ms is shorter "
        "than the 10 ms sample: the regression's inter-sample error biases it by 10-15 %, "
        "which its own standard error does not show and the self-check does).",
        "",
    ]
    return lines


def _estimator_rows(metrics: dict[str, st.EstimatorMetrics]) -> list[list[str]]:
    return [
        [
            name,
            _f(m.rms_nm),
            _f(m.rms_moving_nm),
            _f(m.rms_stuck_nm),
            _f(m.max_stuck_nm),
            _f(m.rms_beyond_band_nm),
            _f(m.jitter_nm),
            _f(m.settling_s, 2),
            _f(100.0 * m.overshoot, 1),
        ]
        for name, m in metrics.items()
    ]


def _estimators_section(d: st.ReportData) -> list[str]:
    cl, b, cfg = d.closed_loop, d.blocked, d.settings
    share = next(iter(cl.metrics.values())).stuck_share
    lines = [
        "## Rider-torque estimators, paper sections 4.3 and 5 (Fig. 8, 10-12)",
        "",
        f"Estimators as the console designs them (backend.control.blocks): Luenberger from "
        f"the {cfg.observer.settling_time_s:g} s / {100 * cfg.observer.overshoot:g} % "
        f"specification (eq. 18-20), Kalman with a rider-torque random walk of "
        f"{cfg.observer.torque_random_walk_nm_per_sqrt_s:g} N m/√s, direct eq. (17) on a "
        f"{cfg.direct.derivative_cutoff_hz:g} Hz state-variable filter; plant = Table 1, the "
        "simulator's truth, so what remains is friction, noise and lag.",
        "",
        f"### Fig. 8 scenario: {cl.step_nm:g} N m rider step, closed haptic loop at "
        f"{cl.speed_m_s:g} m/s",
        "",
        f"Errors in N m over the {cl.window_s:g} s after the step onset, against the true "
        "rider torque averaged over each sample. 'Stuck'/'moving' split by the simulator's "
        f"true state (stuck {100 * share:.0f} % of the window). 'Beyond band': "
        "RMS of max(|error| − band, 0), the error the estimator did not own up to with its "
        "±β_s band. 'Jitter': sqrt(mean(Δ²τ̂²)/6), the white-noise std of the estimate. "
        "Settling: 5 % band, from the step onset; overshoot relative to the step.",
        "",
        *_table(
            [
                "estimator",
                "RMS",
                "RMS moving",
                "RMS stuck",
                "max stuck",
                "RMS beyond band",
                "jitter",
                "settling [s]",
                "overshoot [%]",
            ],
            _estimator_rows(dict(cl.metrics)),
        ),
        "",
        "### Section 5 experiment: PWM 40 % / 5 V, bar blocked by the rider (Fig. 10-12)",
        "",
        f"Over {b.skip_s:g}-{b.duration_s:g} s (start-up left out). Torque in "
        "N m; 'stuck' is the estimators' own opinion (no encoder count in the window); the "
        "truth is then anywhere within ±β_s of the estimate.",
        "",
    ]
    w = b.window()
    rows = []
    for name in st.ESTIMATORS:
        err = (b.torque_nm[name] - b.true_torque_nm)[w]
        stuck = (b.band_nm[name] > 0.0)[w]
        rows.append(
            [
                name,
                _f(st.rms(err)),
                _f(st.rms(err[~stuck])),
                _f(st.rms(err[stuck])),
                _f(st.rms(st.beyond_band(err, b.band_nm[name][w]))),
                f"{100 * float(np.mean(stuck)):.0f} %",
            ]
        )
    lines += _table(
        ["estimator", "RMS", "RMS moving", "RMS stuck", "RMS beyond band", "stuck"], rows
    )
    lines += [
        "",
        "Angle and current estimates (Fig. 11, 12): RMS differences over the same window. "
        "'Estimate' is after the measurement update, 'prediction' before it (one step ahead).",
        "",
    ]
    rows = []
    for name in st.OBSERVERS:
        rows.append(
            [
                name,
                _f(1e3 * st.rms((b.angle_estimate_rad[name] - b.angle_rad)[w]), 4),
                _f(1e3 * st.rms((b.angle_estimate_rad[name] - b.true_angle_rad)[w]), 4),
                _f(1e3 * st.rms((b.angle_prediction_rad[name] - b.angle_rad)[w]), 4),
                _f(st.rms((b.current_estimate_a[name] - b.current_a)[w]), 4),
                _f(st.rms((b.current_estimate_a[name] - b.true_current_a)[w]), 4),
                _f(st.rms((b.current_prediction_a[name] - b.current_a)[w]), 4),
            ]
        )
    lines += _table(
        [
            "observer",
            "θ̂ − θ measured [mrad]",
            "θ̂ − θ true [mrad]",
            "prediction − θ measured [mrad]",
            "î − i measured [A]",
            "î − i true [A]",
            "prediction − i measured [A]",
        ],
        rows,
    )
    return [*lines, ""]


def _pid_section(d: st.ReportData) -> list[str]:
    cl = d.closed_loop
    g = cl.gains
    t = cl.time_s
    e = cl.tracking_error_rad
    after = (t >= 0.0) & (t <= cl.window_s + 1e-9)
    late = t >= 1.5
    before = t < 0.0
    k_max = int(np.argmax(np.where(after, np.abs(e), -1.0)))

    def poles(z: np.ndarray) -> str:
        ordered = sorted(z, key=lambda p: (-abs(p), -p.imag))
        return ", ".join(_complex(complex(p), 4) for p in ordered if p.imag >= -1e-12)

    z1 = cl.poles_one_delay
    dominant = max(abs(z1))
    lines = [
        "## Position PID, eq. (14)-(16) (Fig. 9)",
        "",
        f"Gains (config/countersteer.toml [pid]): K_p = {g.kp:g} V/rad, K_i = {g.ki:g} V/(rad s), "
        f"K_d = {g.kd:g} V s/rad, derivative filter {1e3 * g.derivative_filter_s:g} ms, "
        f"±{g.output_limit_v:g} V.",
        "",
        f"Closed-loop poles z of the linear loop at {1 / cl.dt:g} Hz (core.pid.closed_loop_poles,"
        " exact ZOH of eq. 12; conjugates shown once):",
        "",
        *_table(
            ["command delay", "poles z", "largest \\|z\\|", "slowest time constant [s]"],
            [
                [
                    f"{n} sample{'s' if n != 1 else ''}",
                    poles(z),
                    f"{max(abs(z)):.4f}",
                    f"{-cl.dt / math.log(max(abs(z))):.3f}",
                ]
                for n, z in ((1, z1), (0, cl.poles_no_delay))
            ],
            "llrr",
        ),
        "",
        f"Stable: {'yes' if dominant < 1.0 else 'NO'} (largest |z| = {dominant:.4f} with one "
        "sample of command delay, the conservative model of the CAN round trip).",
        "",
        f"Tracking in the Fig. 8/9 run (δ − θ_h, mrad): RMS {1e3 * st.rms(e[before]):.3f} in "
        f"the 0.5 s before the step; RMS {1e3 * st.rms(e[after]):.2f} over the {cl.window_s:g} s "
        f"after it, largest {1e3 * abs(e[k_max]):.1f} at {t[k_max]:.2f} s, largest after 1.5 s "
        f"{1e3 * float(np.max(np.abs(e[late]))):.2f}; at the end "
        f"{1e3 * abs(float(e[-1])):.3f}. Peak motor voltage "
        f"{float(np.max(np.abs(cl.voltage_v))):.2f} V.",
        "",
    ]
    return lines


def _transparency_section(d: st.ReportData) -> list[str]:
    t, h = d.closed_loop_transparent, d.haptic
    if t is None or h is None:
        return []
    rows = []
    for name, r in (("paper PID", d.closed_loop), ("transparent", t)):
        w = (r.time_s > 0) & (r.time_s <= r.window_s + 1e-9)
        e = r.tracking_error_rad
        swing = float(np.ptp(r.steer_ref_rad[w]))
        lu = r.metrics["Luenberger"]
        rows.append(
            [
                name,
                f"{1e3 * swing:.1f}",
                f"{100 * st.rms(e[w]) / swing:.1f} %",
                f"{1e3 * float(np.max(np.abs(e[w]))):.1f}",
                f"{lu.settling_s:.2f} s",
                f"{100 * lu.overshoot:.1f} %",
                f"{lu.stuck_share:.0%}",
            ]
        )
    bw_rows = [
        [kind, f"{speed:g} m/s", f"{bw:.2f} Hz"] for (kind, speed), bw in h.bandwidth_hz.items()
    ]
    grid_rows = []
    for kind, pts in h.grid.items():
        for case in dict.fromkeys(p.case for p in pts):
            sel = [p for p in pts if p.case == case]
            bad = sum(not p.stability.stable for p in sel)
            worst = max(p.stability.rig_radius for p in sel)
            grid_rows.append([kind, case, f"{bad}/{len(sel)}", f"{worst:.4f}"])
    return [
        "## Transparency controller (issue 12)",
        "",
        "docs/haptic.md: a disturbance observer cancels the rider's torque and the friction, "
        "and the exact discrete handlebar model is inverted so that θ_h lands on the bike's "
        "predicted δ; the paper's PID stays selectable as `paper`. Same run as Fig. 8/9 "
        f"({t.step_nm:g} N m at {t.speed_m_s:g} m/s), both controllers:",
        "",
        *_table(
            [
                "controller",
                "δ swing [mrad]",
                "RMS δ−θ_h / swing",
                "peak [mrad]",
                "Luenberger settling",
                "overshoot",
                "bar stuck",
            ],
            rows,
            "lrrrrrr",
        ),
        "",
        "How compensation changes the Fig. 8 comparison: the transparency controller holds "
        "the bar on δ, which moves slowly, so the bar spends more time stuck or crawling; "
        "there the rider torque is known only within ±β_s (the band of Fig. 8) and the "
        "Luenberger estimate wanders inside that band, which the paper's 0.2 s / 5 % figure "
        "does not allow for. Under the PID the rider's push moves the bar and the friction "
        "direction is known.",
        "",
        "Bandwidth of θ_h/δ (first frequency leaving ±1 dB / ±10°, linear loop):",
        "",
        *_table(["controller", "speed", "bandwidth"], bw_rows, "llr"),
        "",
        "Robustness grid (poles of the whole loop):",
        "",
        *_table(["controller", "measurement delay", "unstable", "worst radius"], grid_rows, "llrr"),
        "",
    ]


def _setup_section(d: st.ReportData) -> list[str]:
    cfg, hb, p = d.settings, d.sensors, d.plant
    return [
        "# Countersteer report: the paper's figures on this software",
        "",
        "Nehaoua et al., *Rider steer torque estimation for motorcycle riding simulator*, "
        "IFAC Mechatronics 2010, redone in simulation: the virtual motorcycle (core.sharp), "
        "the nonlinear rig simulator (core.rig_sim), the identification (core.identification), "
        "the estimators and the console's control loop, all with the shipped configuration. "
        "Deterministic: same configuration, same numbers (the simulator's sensor noise is "
        f"seeded, seed {hb.seed}).",
        "",
        "Command: `countersteer report --out DIR`. Configuration: config/countersteer.toml "
        f"(loop {cfg.loop.rate_hz:g} Hz), config/handlebar.toml (Table 1: J_eq = {p.J_eq:g} "
        f"kg m², β'_eq = {p.beta_eq_prime:g} N m s/rad, β_s = {p.beta_s:g} N m; sensors), "
        f"config/rig.toml (R = {p.R:g} Ω, L = {1e3 * p.L:g} mH, k_t = {p.k_t:g}, "
        f"k_e = {p.k_e:g}, N_1 = {p.N_1:g}), config/sharp1971.toml.",
        "",
        "Assumptions where the paper is silent: chirp durations 60 s, rectangle period 4 s, "
        "PWM period 1 s, the blocking grip 300 N m/rad and 3 N m s/rad; Fig. 8 and 9 come from "
        "one run of the closed haptic loop of Fig. 7 (the paper's Fig. 8/9 text: 'an input "
        "rider torque of 10 N m').",
        "",
    ]


def render(d: st.ReportData) -> str:
    """The whole report.md."""
    lines = [
        *_setup_section(d),
        *_figures_section(d),
        *_sharp_section(d),
        *_identification_section(d),
        *_estimators_section(d),
        *_pid_section(d),
        *_transparency_section(d),
    ]
    return "\n".join(lines).rstrip() + "\n"
