"""The report's figures: one builder per figure, data in (:mod:`backend.report.studies`),
a matplotlib ``Figure`` out, drawn on the Agg canvas (no pyplot, no display, no global state).

Importing this module needs matplotlib (the ``report`` extra); nothing else in the project
imports it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from backend.report import studies as st

DPI = 110
WIDTH_IN = 10.0
COLORS = {
    "truth": "black",
    "measured": "black",
    "Luenberger": "tab:blue",
    "direct": "tab:orange",
    "Kalman": "tab:green",
    "output-error": "tab:red",
    "adaptive": "tab:purple",
    "lsq": "tab:brown",
    "prediction": "tab:cyan",
}
MODE_COLORS = {
    "capsize": "tab:red",
    "weave": "tab:blue",
    "wobble": "tab:green",
    "steer": "tab:purple",
    "tyre lag": "tab:orange",
    "oscillatory": "tab:gray",
}
STUCK_SHADE: dict[str, Any] = {"color": "0.85", "linewidth": 0}
RAD_TO_DEG = 180.0 / np.pi


def _whole_and(zoom: np.ndarray) -> tuple[slice | np.ndarray, slice | np.ndarray]:
    """The selections of a two-column figure: every sample, then the zoom's."""
    return slice(None), zoom


def _figure(rows: int, height_in: float, *, cols: int = 1, sharex: bool | Literal["col"] = True):
    fig = Figure(figsize=(WIDTH_IN, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharex=sharex, squeeze=False)
    for ax in axes.flat:
        ax.grid(True, linewidth=0.5, alpha=0.6)
    return fig, axes


def _shade(ax: Axes, t: np.ndarray, mask: np.ndarray, label: str | None = None) -> None:
    """Grey bands where ``mask`` holds (each sample covers the period ending at it)."""
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    dt = float(t[1] - t[0]) if t.size > 1 else 0.0
    for n, (a, b) in enumerate(zip(edges[::2], edges[1::2], strict=True)):
        ax.axvspan(t[a] - dt, t[b - 1], label=label if n == 0 else None, **STUCK_SHADE)


# ----------------------------------------------------------------------- Sharp


def sharp_step_figure(d: st.SharpStep) -> Figure:
    """Paper Fig. 3: δ, φ, ψ after the step, whole run and the first 0.6 s."""
    fig, axes = _figure(3, 8.0, cols=2, sharex="col")
    series = (
        ("steer angle δ [deg]", d.steer_rad),
        ("roll angle φ [deg]", d.roll_rad),
        ("yaw angle ψ [deg]", d.yaw_rad),
    )
    zoom = d.time_s <= 0.6 + 1e-12
    for row, (label, y) in enumerate(series):
        for col, sel in enumerate(_whole_and(zoom)):
            ax = axes[row, col]
            ax.plot(d.time_s[sel], RAD_TO_DEG * y[sel], color="tab:blue")
            ax.axhline(0.0, color="0.3", linewidth=0.8)
            if col == 0:
                ax.set_ylabel(label)
    for n, t in enumerate(st.sign_changes(d.time_s[zoom], d.yaw_rad[zoom])):
        axes[2, 1].plot(t, 0.0, "o", color="tab:red")
        axes[2, 1].annotate(
            f"ψ = 0 at {t:.3f} s",
            (t, 0.0),
            textcoords="offset points",
            xytext=(6, 8) if n == 0 else (-6, -16),
            ha="left" if n == 0 else "right",
        )
    tp, dp = d.steer_peak
    axes[0, 1].plot(tp, RAD_TO_DEG * dp, "o", color="tab:red")
    axes[0, 1].annotate(
        f"peak {RAD_TO_DEG * dp:.2f}° at {tp:.3f} s",
        (tp, RAD_TO_DEG * dp),
        textcoords="offset points",
        xytext=(8, -4),
    )
    axes[0, 0].set_title(f"whole run ({d.time_s[-1]:.0f} s)")
    axes[0, 1].set_title("first 0.6 s: counter-steering")
    for ax in axes[-1]:
        ax.set_xlabel("time since the torque step [s]")
    fig.suptitle(
        f"Fig. 3 (paper): Sharp (1971) motorcycle at {d.speed_m_s:g} m/s, "
        f"{d.torque_nm:g} N m rider torque step from straight running"
    )
    return fig


def eigenvalue_figure(d: st.SpeedSweep) -> Figure:
    """Eigenvalues against speed (not a figure of the paper; Sharp 1971 tabulates them)."""
    fig, axes = _figure(3, 9.0)
    ax_re, ax_zoom, ax_f = axes[:, 0]
    labelled: set[str] = set()
    for j, name in enumerate(d.names):
        lam = d.eigenvalues[:, j]
        color = MODE_COLORS.get(name, "tab:gray")
        label = None if name in labelled else name
        labelled.add(name)
        ax_re.plot(d.speeds_m_s, lam.real, color=color, label=label)
        ax_zoom.plot(d.speeds_m_s, lam.real, color=color)
        freq = np.where(lam.imag > 0.0, lam.imag / (2.0 * np.pi), np.nan)
        ax_f.plot(d.speeds_m_s, freq, color=color)
    for ax in (ax_re, ax_zoom):
        ax.axhline(0.0, color="0.2", linewidth=0.9)
    ax_re.set_ylim(-30.0, 10.0)
    ax_zoom.set_ylim(-1.0, 1.0)
    for mode in ("weave", "capsize", "wobble"):
        for u in d.stability_changes.get(mode, ()):
            for ax in axes[:, 0]:
                ax.axvline(u, color=MODE_COLORS[mode], linestyle=":", linewidth=1.2)
            left = mode != "capsize"  # weave and wobble: text left of their line
            ax_zoom.annotate(
                f"{mode} {u:.2f} m/s",
                (u, 0.0),
                textcoords="offset points",
                xytext=(-4, 30) if left else (4, -16),
                ha="right" if left else "left",
                color=MODE_COLORS[mode],
            )
    for ax in axes[:, 0]:
        ax.axvline(st.PAPER_SPEED_M_S, color="0.4", linestyle="--", linewidth=0.9)
    ax_re.annotate(
        "paper's 20 m/s", (st.PAPER_SPEED_M_S, 10.0), textcoords="offset points", xytext=(4, -12)
    )
    for lo, hi in d.stable_ranges:
        ax_zoom.axvspan(lo, hi, color="tab:green", alpha=0.12, label="every mode stable")
    ax_re.set_ylabel("growth rate Re λ [1/s]")
    ax_zoom.set_ylabel("Re λ [1/s], zoom")
    ax_f.set_ylabel("damped frequency Im λ/2π [Hz]")
    ax_f.set_xlabel("forward speed [m/s]")
    ax_f.legend(*ax_re.get_legend_handles_labels(), loc="center right", ncols=2, fontsize=9)
    ax_zoom.legend(loc="lower right", fontsize=9)
    ax_re.set_title(
        "steer and tyre-lag roots below −30 1/s are cut off (values at 20 m/s in "
        "report.md); dotted: stability changes"
    )
    fig.suptitle("Eigenvalues of the Sharp (1971) model against speed (beyond the paper)")
    return fig


# ------------------------------------------------------------- identification


def _validation_figure(
    d: st.IdentificationStudy, run: str, title: str, zoom: tuple[float, float], zoom_note: str
) -> Figure:
    data = d.runs[run]
    methods = [m for m in ("output-error", "adaptive") if d.validation.get(m, {}).get(run)]
    first = d.validation[methods[0]][run]
    assert first is not None
    t = first.time_s
    fig = Figure(figsize=(WIDTH_IN, 10.0), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(4, 1, height_ratios=(0.7, 1.0, 1.0, 1.0))
    ax_u = fig.add_subplot(grid[0])
    ax_th = fig.add_subplot(grid[1], sharex=ax_u)
    ax_w = fig.add_subplot(grid[2], sharex=ax_u)
    ax_z = fig.add_subplot(grid[3])
    for ax in (ax_u, ax_th, ax_w, ax_z):
        ax.grid(True, linewidth=0.5, alpha=0.6)
    ax_u.step(t, data.voltage_v, where="post", color="0.3", linewidth=0.8)
    ax_u.set_ylabel("voltage u [V]")
    ax_th.plot(t, first.angle_measured_rad, color=COLORS["measured"], label="simulated rig")
    ax_w.plot(t, first.velocity_measured_rad_s, color=COLORS["measured"], label="simulated rig")
    sel = (t >= zoom[0]) & (t <= zoom[1])
    ax_z.plot(
        t[sel],
        first.velocity_measured_rad_s[sel],
        color=COLORS["measured"],
        marker=".",
        markersize=3,
        label="simulated rig",
    )
    for method in methods:
        v = d.validation[method][run]
        assert v is not None
        label = f"model, {method} (NRMSE angle {v.nrmse_angle:.3f})"
        style: dict[str, Any] = {"color": COLORS[method], "linewidth": 1.0, "linestyle": "--"}
        ax_th.plot(t, v.angle_simulated_rad, label=label, **style)
        ax_w.plot(t, v.velocity_simulated_rad_s, label=f"model, {method}", **style)
        ax_z.plot(t[sel], v.velocity_simulated_rad_s[sel], label=f"model, {method}", **style)
    ax_th.set_ylabel("angle θ_h [rad]")
    ax_w.set_ylabel(f"velocity θ̇_h [rad/s]\n(SVF {first.cutoff_hz:g} Hz)")
    ax_z.set_ylabel("θ̇_h [rad/s], zoom")
    ax_z.set_xlabel("time [s]")
    ax_w.set_xlabel("time [s]")
    ax_z.set_title(f"zoom {zoom[0]:g}-{zoom[1]:g} s: {zoom_note}")
    lo, hi = ax_th.get_ylim()
    ax_th.set_ylim(lo, hi + 0.3 * (hi - lo))  # headroom: the legend goes above the curves
    ax_th.legend(loc="upper center", ncols=3, fontsize=9)
    ax_z.legend(loc="upper right", fontsize=9)
    fig.suptitle(title)
    return fig


def validation_chirp_figure(d: st.IdentificationStudy) -> Figure:
    """Paper Fig. 5: the chirp 0.1-4 Hz, 1 V; simulated rig vs the identified models."""
    return _validation_figure(
        d,
        "validation_chirp",
        "Fig. 5 (paper): validation, chirp 0.1-4 Hz, 1 V, open loop: simulated rig vs "
        "identified model (eq. 5)",
        (4.0, 8.0),
        "the bar sticks at each reversal; events located exactly, no chattering",
    )


def validation_rectangle_figure(d: st.IdentificationStudy) -> Figure:
    """Paper Fig. 6: the bipolar rectangle, 1 V."""
    return _validation_figure(
        d,
        "validation_rectangle",
        "Fig. 6 (paper): validation, bipolar rectangle 1 V (period 4 s), open loop: "
        "simulated rig vs identified model",
        (1.8, 2.6),
        "reversal without sticking (overshoot: the 10 Hz SVF; ripple: encoder counts)",
    )


def adaptive_convergence_figure(d: st.IdentificationStudy) -> Figure:
    """The adaptive gradient's estimate along its passes over the identification run."""
    adaptive = d.report.results["adaptive"]
    history = adaptive.history
    assert history is not None
    fig, axes = _figure(3, 8.0)
    names = ("inertia J_eq [kg m²]", "viscous β'_eq [N m s/rad]", "dry friction β_s [N m]")
    passes = int(adaptive.fit.get("passes", 1))
    per_pass = history.time_s.size // passes  # each pass restarts its clock at k · span
    span = float(history.time_s[per_pass]) if passes > 1 else float(history.time_s[-1])
    for j, ax in enumerate(axes[:, 0]):
        for n, (factor, result) in enumerate(sorted(d.adaptive_from.items())):
            other = result.history
            assert other is not None
            ax.plot(
                other.time_s,
                other.p[:, j],
                color=("tab:olive", "tab:pink", "tab:gray")[n % 3],
                linewidth=0.9,
                label=f"adaptive from {factor:g} × p0",
            )
        ax.plot(
            history.time_s,
            history.p[:, j],
            color=COLORS["adaptive"],
            label="adaptive, eq. 9, from p0 (Table 1 rounded)",
        )
        ax.axhline(d.truth[j], color="black", linestyle="--", label="simulator truth (Table 1)")
        if "lsq" in d.report.results:
            ax.axhline(
                d.report.results["lsq"].p[j], color=COLORS["lsq"], linestyle=":", label="lsq"
            )
        if "output-error" in d.report.results:
            ax.axhline(
                d.report.results["output-error"].p[j],
                color=COLORS["output-error"],
                linestyle="-.",
                label="output-error",
            )
        for k in range(1, passes):
            ax.axvline(k * span, color="0.6", linewidth=0.8)
        ax.set_ylabel(names[j])
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside lower center", ncols=3)
    axes[-1, 0].set_xlabel(
        f"adaptation time [s]: {passes} passes over the {span:.1f} s regression (the run after "
        "the filter start-up), gain K/k on pass k"
    )
    fig.suptitle(
        "Adaptive gradient (eq. 9, sign corrected, normalized): convergence on the "
        "identification chirp 0.1-2 Hz, 3 V"
    )
    return fig


# ------------------------------------------------------------------ estimators


def estimators_figure(d: st.ClosedLoopRun) -> Figure:
    """Paper Fig. 8: the three estimates of the rider torque against the truth."""
    fig, axes = _figure(2, 8.0, cols=2, sharex="col")
    zoom = (d.time_s >= -0.1) & (d.time_s <= 0.6)
    for col, sel in enumerate(_whole_and(zoom)):
        ax, ax_e = axes[:, col]
        t = d.time_s[sel]
        _shade(ax, t, d.true_stuck[sel], "bar stuck (simulator)")
        _shade(ax_e, t, d.true_stuck[sel])
        lu = d.estimates_nm["Luenberger"][sel]
        band = d.band_nm[sel]
        ax.fill_between(
            t, lu - band, lu + band, where=band > 0, step="pre", color="tab:blue", alpha=0.15,
            label="±β_s: what a stuck bar leaves open",
        )  # fmt: skip
        ax.plot(t, d.true_torque_nm[sel], color=COLORS["truth"], linewidth=2.0, label="true τ_h")
        for name in st.ESTIMATORS:
            m = d.metrics[name]
            ax.plot(
                t,
                d.estimates_nm[name][sel],
                color=COLORS[name],
                linewidth=1.2,
                label=f"{name}: settles {m.settling_s:.2f} s, overshoot {100 * m.overshoot:.1f} %",
            )
            ax_e.plot(t, d.estimates_nm[name][sel] - d.true_torque_nm[sel], color=COLORS[name])
        tol = 0.05 * d.step_nm
        ax.axhspan(d.step_nm - tol, d.step_nm + tol, color="tab:green", alpha=0.1, label="±5 %")
        ax_e.axhline(0.0, color="0.3", linewidth=0.8)
        ax_e.set_xlabel("time since the rider's step [s]")
    axes[0, 0].set_ylabel("rider torque [N m]")
    axes[1, 0].set_ylabel("estimate − truth [N m]")
    axes[0, 0].set_title(f"−0.5 to {d.window_s:g} s (the numbers' window starts at 0)")
    axes[0, 1].set_title("zoom −0.1 to 0.6 s")
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside lower center", ncols=3)
    fig.suptitle(
        f"Fig. 8 (paper): rider-torque estimates, {d.step_nm:g} N m step, closed haptic loop "
        f"(console, simulated rig, {d.speed_m_s:g} m/s)\nLuenberger = eq. 18-20 (0.2 s / 5 % "
        "spec), direct = eq. 17 on filtered derivatives, Kalman = same model, DARE gain"
    )
    return fig


def pid_tracking_figure(d: st.ClosedLoopRun, t: st.ClosedLoopRun | None = None) -> Figure:
    """Paper Fig. 9: δ and θ_h, their difference and the motor voltage; with ``t``, the same
    run under the transparency controller beside the paper's PID."""
    runs = [("paper PID", d, "tab:red")] + ([("transparent", t, "tab:green")] if t else [])
    fig, axes = _figure(3, 8.0)
    ax, ax_e, ax_u = axes[:, 0]
    for name, r, color in runs:
        ax.plot(
            r.time_s,
            RAD_TO_DEG * r.steer_ref_rad,
            color=color,
            linewidth=2.5,
            alpha=0.35,
            label=f"δ (bike), {name}",
        )
        ax.plot(
            r.time_s,
            RAD_TO_DEG * r.steer_angle_rad,
            color=color,
            linestyle="--",
            label=f"θ_h (encoder), {name}",
        )
        w = (r.time_s > 0) & (r.time_s <= r.window_s + 1e-9)
        e = r.tracking_error_rad
        swing = float(np.ptp(r.steer_ref_rad[w]))
        ax_e.plot(
            r.time_s,
            1e3 * e,
            color=color,
            label=f"{name}: RMS {100 * st.rms(e[w]) / swing:.1f} % of δ's swing, "
            f"peak {1e3 * float(np.max(np.abs(e[w]))):.1f} mrad",
        )
        ax_u.plot(r.time_s, r.voltage_v, color=color)
    ax_e.axhline(0.0, color="0.3", linewidth=0.8)
    ax.set_ylabel("steer angle [deg]")
    ax_e.set_ylabel("δ − θ_h [mrad]")
    ax_u.set_ylabel("motor voltage u [V]")
    ax_u.set_xlabel("time since the rider's step [s]")
    ax.legend(loc="lower left", fontsize=8)
    ax_e.legend(loc="upper right", fontsize=8)
    g = d.gains
    ax.set_title(
        f"PID K_p = {g.kp:g} V/rad, K_i = {g.ki:g} V/(rad s), K_d = {g.kd:g} V s/rad, "
        f"T_f = {1e3 * g.derivative_filter_s:g} ms; rider pushes {d.step_nm:g} N m at t = 0",
        fontsize=9,
    )
    fig.suptitle(
        f"Fig. 9 (paper): handlebar θ_h tracking the bike's δ ({d.speed_m_s:g} m/s)\n"
        "paper PID vs transparency controller, same run"
    )
    return fig


def bode_figure(h: Any) -> Figure:
    """θ_h/δ of the whole loop (linear), both controllers and speeds; the nonlinear rig's
    sine points; the ±1 dB / ±10° band to 3 Hz."""
    fig, axes = _figure(2, 7.0)
    ax_m, ax_p = axes[:, 0]
    styles = {"transparent": "tab:green", "paper": "tab:red"}
    for (kind, speed), resp in h.bode.items():
        ls = "-" if speed == h.speeds[0] else ":"
        bw = h.bandwidth_hz[(kind, speed)]
        ax_m.semilogx(
            h.frequency_hz,
            20 * np.log10(np.abs(resp)),
            color=styles[kind],
            linestyle=ls,
            label=f"{kind}, {speed:g} m/s (bandwidth {bw:.2f} Hz)",
        )
        ax_p.semilogx(h.frequency_hz, np.degrees(np.angle(resp)), color=styles[kind], linestyle=ls)
    for (kind, speed), pts in h.sines.items():
        ax_m.semilogx(
            h.sine_hz,
            20 * np.log10(np.abs(pts)),
            "o",
            color=styles[kind],
            label=f"{kind}, {speed:g} m/s: sines on the nonlinear rig",
        )
        ax_p.semilogx(h.sine_hz, np.degrees(np.angle(pts)), "o", color=styles[kind])
    for ax, bound in ((ax_m, 1.0), (ax_p, 10.0)):
        ax.axhspan(
            -bound, bound, xmax=np.log10(3.0 / 0.1) / np.log10(100.0), color="tab:green", alpha=0.1
        )
        ax.axvline(3.0, color="0.5", linewidth=0.8)
    ax_m.set_ylabel("|θ_h/δ| [dB]")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("frequency of the rider's torque [Hz]")
    ax_m.legend(fontsize=8)
    fig.suptitle("θ_h/δ of the whole haptic loop (bar, motor, estimator, bike, controller)")
    return fig


def robustness_figure(h: Any) -> Figure:
    """Largest |z| beyond the held bike's own modes over the grid, per controller and delay."""
    fig, axes = _figure(1, 5.0, cols=2, sharex=False)
    for col, kind in enumerate(("transparent", "paper")):
        ax = axes[0, col]
        pts = h.grid[kind]
        cases = list(dict.fromkeys(p.case for p in pts))  # no delay, unknown, designed in
        for case, marker in zip(cases, ("o", "x", "+", "^")[: len(cases)], strict=True):
            sel = [p for p in pts if p.case == case]
            k = [p.hands.stiffness_nm_per_rad + 8 * p.hands.damping_nm_s_per_rad for p in sel]
            r = [p.stability.rig_radius for p in sel]
            bad = sum(not p.stability.stable for p in sel)
            ax.scatter(
                k,
                r,
                marker=marker,
                s=12,
                alpha=0.6,
                label=f"{case}: {bad}/{len(sel)} unstable",
            )
        ax.axhline(1.0, color="tab:red", linewidth=1.0)
        ax.set_title(kind)
        ax.set_xlabel("hand stiffness k + 8·c (jitter by damping) [N m/rad]")
        ax.set_ylabel("largest |z| (rig modes)")
        ax.legend(fontsize=8)
    fig.suptitle("Robustness grid: J_eq, β'_eq ±30 %, hands k, c, J_hand, 20 and 8 m/s")
    return fig


def blocked_torque_figure(d: st.BlockedRun) -> Figure:
    """Paper Fig. 10: estimated rider torque while the rider blocks the PWM-driven bar."""
    fig = Figure(figsize=(WIDTH_IN, 7.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax_u, ax = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": (0.6, 1.0)})
    for a in (ax_u, ax):
        a.grid(True, linewidth=0.5, alpha=0.6)
    ax_u.step(d.time_s, d.voltage_v, where="post", color="0.3")
    ax_u.set_ylabel("voltage u [V]")
    lu, band = d.torque_nm["Luenberger"], d.band_nm["Luenberger"]
    ax.fill_between(
        d.time_s, lu - band, lu + band, where=band > 0, step="pre", color="tab:blue", alpha=0.15,
        label="±β_s around Luenberger: the bar does not move, friction unknown",
    )  # fmt: skip
    ax.plot(d.time_s, d.true_torque_nm, color=COLORS["truth"], linewidth=2.0, label="true τ_h")
    w = d.window()
    for name in st.ESTIMATORS:
        err = st.rms((d.torque_nm[name] - d.true_torque_nm)[w])
        ax.plot(
            d.time_s,
            d.torque_nm[name],
            color=COLORS[name],
            linewidth=1.0,
            label=f"{name} (RMS error {err:.2f} N m)",
        )
    ax.set_ylabel("rider torque [N m]")
    ax.set_xlabel("time [s]")
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncols=2)
    ax.set_title("the grip −k θ_h − c θ̇_h (300 N m/rad, 3 N m s/rad) holds the bar")
    fig.suptitle(
        "Fig. 10 (paper): estimated rider torque, PWM 40 % / 5 V (period 1 s), handlebar "
        "blocked by the rider (simulated rig)"
    )
    return fig


def _measured_vs_estimated(
    d: st.BlockedRun,
    measured: np.ndarray,
    true: np.ndarray,
    posterior: dict,
    prediction: dict,
    scale: float,
    unit: str,
    quantity: str,
    title: str,
    zoom: tuple[float, float],
) -> Figure:
    fig, axes = _figure(2, 7.5, sharex=False)
    in_zoom = (d.time_s >= zoom[0]) & (d.time_s <= zoom[1])
    for ax, sel in zip(axes[:, 0], _whole_and(in_zoom), strict=True):
        t = d.time_s[sel]
        ax.plot(t, scale * measured[sel], color="black", linewidth=1.8, label="measured")
        ax.plot(t, scale * true[sel], color="0.55", linewidth=1.0, label="true (simulator)")
        ax.plot(
            t,
            scale * posterior["Kalman"][sel],
            color=COLORS["Kalman"],
            linestyle="--",
            label="Kalman, estimate",
        )
        ax.plot(
            t,
            scale * posterior["Luenberger"][sel],
            color=COLORS["Luenberger"],
            linestyle=":",
            label="Luenberger, estimate (= measured: deadbeat on the measured states)",
        )
        ax.plot(
            t,
            scale * prediction["Luenberger"][sel],
            color=COLORS["prediction"],
            marker=".",
            markersize=3,
            linewidth=0.8,
            label="Luenberger, one-step prediction (eq. 20)",
        )
        ax.set_ylabel(f"{quantity} [{unit}]")
        ax.set_xlabel("time [s]")
    axes[1, 0].set_title(f"zoom {zoom[0]:g}-{zoom[1]:g} s")
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside lower center", ncols=2)
    fig.suptitle(title)
    return fig


def blocked_current_figure(d: st.BlockedRun) -> Figure:
    """Paper Fig. 11: estimated vs measured motor current."""
    return _measured_vs_estimated(
        d,
        d.current_a,
        d.true_current_a,
        dict(d.current_estimate_a),
        dict(d.current_prediction_a),
        1.0,
        "A",
        "motor current i",
        "Fig. 11 (paper): estimated vs measured motor current, PWM 40 % / 5 V, bar blocked",
        (1.9, 2.5),
    )


def blocked_angle_figure(d: st.BlockedRun) -> Figure:
    """Paper Fig. 12: estimated vs measured handlebar angle."""
    return _measured_vs_estimated(
        d,
        d.angle_rad,
        d.true_angle_rad,
        dict(d.angle_estimate_rad),
        dict(d.angle_prediction_rad),
        1e3,
        "mrad",
        "handlebar angle θ_h",
        "Fig. 12 (paper): estimated vs measured handlebar angle, PWM 40 % / 5 V, bar blocked",
        (1.9, 2.5),
    )


# ------------------------------------------------------------------- catalogue


@dataclass(frozen=True)
class FigureBuilder:
    """A figure's file name and how to draw it from the report's data."""

    filename: str
    draw: Callable[[st.ReportData], Figure]


FIGURES: tuple[FigureBuilder, ...] = (
    FigureBuilder("fig03_sharp_step.png", lambda r: sharp_step_figure(r.step)),
    FigureBuilder("eigenvalues_vs_speed.png", lambda r: eigenvalue_figure(r.sweep)),
    FigureBuilder(
        "fig05_validation_chirp.png", lambda r: validation_chirp_figure(r.identification)
    ),
    FigureBuilder(
        "fig06_validation_rectangle.png", lambda r: validation_rectangle_figure(r.identification)
    ),
    FigureBuilder(
        "adaptive_convergence.png", lambda r: adaptive_convergence_figure(r.identification)
    ),
    FigureBuilder("fig08_estimators.png", lambda r: estimators_figure(r.closed_loop)),
    FigureBuilder(
        "fig09_pid_tracking.png",
        lambda r: pid_tracking_figure(r.closed_loop, r.closed_loop_transparent),
    ),
    FigureBuilder("fig10_blocked_torque.png", lambda r: blocked_torque_figure(r.blocked)),
    FigureBuilder("fig11_blocked_current.png", lambda r: blocked_current_figure(r.blocked)),
    FigureBuilder("fig12_blocked_angle.png", lambda r: blocked_angle_figure(r.blocked)),
    FigureBuilder("transparency_bode.png", lambda r: bode_figure(r.haptic)),
    FigureBuilder("transparency_robustness.png", lambda r: robustness_figure(r.haptic)),
)


def save(fig: Figure, path: Path) -> None:
    """PNG at :data:`DPI`, no timestamp in the metadata (same data, same bytes)."""
    fig.savefig(path, format="png", dpi=DPI, metadata={"Software": None})
