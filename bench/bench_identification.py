"""Identification accuracy per method against the simulator's truth, and the derivative costs.

Cases (all hands off, voltage driven, rig simulator core.rig_sim with stick-slip friction and
inductance; "quantized" = 40 000 counts/rev encoder and 15 mA current noise, "clean" = the true
angle):

* ``paper``: Table 1, 60 s chirp 0.1-2 Hz 3 V at 100 Hz (section 4.2), clean and quantized;
  quantized also at 2.5 and 3.5 V (the angle's only error is the encoder's rounding, which is
  deterministic: the current-noise seed does not change it);
* ``well-excited``: β'_eq = 3, β_s = 0.3 (J_eq/β'_eq = 14 ms > dt), 20 s chirp, quantized;
* ``paper model``: the paper's eq. (7) with the inductance neglected (quantized paper run);
* ``rig ≠ model``: the quantized paper run with the angle one sample late (a CAN latency the
  model does not have): what the self-check cannot see and the adequacy test does.

Per method: relative errors, relative standard errors, self-check bias, the well-determined
flags (J, β', β_s) and the wall time of ``identify_all`` for that method alone (its
self-check included, and the output-error fit every run makes for the adequacy test). Then the SVF
figures: low-frequency delay and the noise of ÿ_f caused by the encoder step.

Usage: ``.venv/bin/python bench/bench_identification.py``; prints the tables and writes
``bench/results/identification.md``. Times are from a shared machine: magnitudes.
"""

from __future__ import annotations

import platform
import time
from pathlib import Path

import numpy as np

from backend.runio import RunData
from backend.simulation_runs import simulate_run_columns
from core import identification as ide
from core import signals
from core.derivatives import design_svf, filter_signal, noise_gains
from core.handlebar import HandlebarParams
from core.rider import RiderProfile
from core.rig_sim import RigSimParams

RESULTS = Path(__file__).resolve().parent / "results" / "identification.md"
MOTOR = dict(R=0.4, L=4e-4, k_t=0.1, k_e=0.1, N_1=10.0)
Q = 2 * np.pi / 40000


def plant(J=0.0415, beta_prime=13.956, beta_s=1.734) -> HandlebarParams:
    return HandlebarParams.from_identified(J_eq=J, beta_eq_prime=beta_prime, beta_s=beta_s, **MOTOR)


def make_run(
    p: HandlebarParams, duration_s: float, quantized: bool, seed: int = 1, amplitude_v: float = 3.0
) -> RunData:
    dt = 0.01
    t = np.arange(round(duration_s / dt)) * dt
    u = signals.chirp(t, f0_hz=0.1, f1_hz=2.0, duration_s=duration_s, amplitude_v=amplitude_v)
    sim = RigSimParams(
        plant=p,
        encoder_counts_per_rev=40000,
        current_noise_std_a=0.015,
        current_resolution_a=0.01,
        voltage_limit_v=24.0,
        current_limit_a=20.0,
    )
    cols = simulate_run_columns(sim, u, RiderProfile("hands_off"), dt, seed)
    return RunData(
        time_s=cols["time_s"],
        voltage_v=cols["voltage_v"],
        angle_rad=cols["angle_rad"] if quantized else cols["true_angle_rad"],
        current_a=cols["current_a"] if quantized else cols["true_current_a"],
        rate_hz=100.0,
    )


def pct(values: np.ndarray) -> str:
    return " / ".join(f"{100 * v:+.2f}" if np.isfinite(v) else "n/a" for v in values)


def flags(result: ide.MethodResult) -> str:
    return " ".join("yes" if f else "NO" for f in result.well_determined)


def method_rows(case: str, p: HandlebarParams, run: RunData, options=None) -> list[str]:
    truth = np.array([p.J_eq, p.beta_eq_prime, p.beta_s])
    motor = ide.MotorConstants.of(p)
    rows = []
    for method in ide.METHODS:
        t0 = time.perf_counter()
        kwargs = {} if options is None else {"options": options}
        report = ide.identify_all(run, motor, methods=(method,), **kwargs)
        elapsed = time.perf_counter() - t0
        r = report.results[method]
        rows.append(
            f"| {case} | {method} | {pct(r.p / truth - 1)} | {pct(r.std / r.p)} | "
            f"{pct(r.self_check_bias / r.p)} | {flags(r)} | {elapsed:.2f} |"
        )
    return rows


def derivative_rows() -> list[str]:
    dt = 0.01
    rows = []
    rng = np.random.default_rng(0)
    t = np.arange(60000) * dt
    # a slowly wandering angle, many counts per sample, so the quantization error is white
    theta = np.cumsum(rng.normal(scale=0.02, size=t.size)) * 0.05
    quantized = Q * np.round(theta / Q)
    for cutoff in (2.0, 5.0, 10.0):
        f = design_svf(cutoff, dt, hold="foh")
        ddq = filter_signal(f, quantized)[2]
        ddt = filter_signal(f, theta)[2]
        measured = float(np.std((ddq - ddt)[500:]))
        predicted = noise_gains(f)[2] * Q / np.sqrt(12)
        velocity_noise = float(
            np.std((filter_signal(f, quantized)[1] - filter_signal(f, theta)[1])[500:])
        )
        rows.append(
            f"| {cutoff:g} | {1e3 * f.low_frequency_delay_s:.1f} | {noise_gains(f)[2]:.0f} | "
            f"{predicted:.4f} | {measured:.4f} | {velocity_noise:.5f} |"
        )
    return rows


def main() -> int:
    lines = [
        "# Identification benchmark",
        "",
        f"Python {platform.python_version()} on {platform.machine()}; "
        "`.venv/bin/python bench/bench_identification.py`.",
        "",
        "Columns: relative error of J_eq / β'_eq / β_s against the simulator's plant [%], "
        "relative standard error [%], self-check bias [%], well determined (J β' β_s), wall "
        "time of identify_all for the method alone (self-check and the adequacy output-error "
        "fit included) [s].",
        "",
        "| case | method | error % | std % | self-check bias % | well det. | time s |",
        "|---|---|---|---|---|---|---|",
    ]
    table1 = plant()
    lines += method_rows("paper, clean", table1, make_run(table1, 60.0, False, 1))
    for amplitude in (2.5, 3.0, 3.5):  # the angle's only noise is the (deterministic) encoder
        run = make_run(table1, 60.0, True, amplitude_v=amplitude)
        lines += method_rows(f"paper, quantized, {amplitude:g} V", table1, run)
    well = plant(beta_prime=3.0, beta_s=0.3)
    lines += method_rows("well-excited, quantized", well, make_run(well, 20.0, True, 1))
    paper_model = ide.IdentificationOptions(
        regressor=ide.RegressorOptions(include_inductance=False),
        output_error=ide.OutputErrorOptions(include_inductance=False),
    )
    lines += method_rows(
        "paper model (L neglected), quantized", table1, make_run(table1, 60.0, True, 1), paper_model
    )
    base = make_run(table1, 60.0, True)
    delayed = RunData(
        time_s=base.time_s,
        voltage_v=base.voltage_v,
        angle_rad=np.concatenate([base.angle_rad[:1], base.angle_rad[:-1]]),
        current_a=base.current_a,
        rate_hz=base.rate_hz,
    )
    lines += method_rows("rig ≠ model: angle 1 sample late, quantized", table1, delayed)
    motor = ide.MotorConstants.of(table1)
    adequacy = {
        "paper, quantized, 3 V": ide.identify_all(base, motor, ("lsq",)),
        "angle 1 sample late": ide.identify_all(delayed, motor, ("lsq",)),
    }
    lines += [
        "",
        "Model adequacy (output-error residual / encoder floor q/√12; flags cleared above "
        f"{ide.MODEL_ADEQUACY_LIMIT:g}): "
        + ", ".join(f"{k}: {r.model_adequacy_ratio:.2f}" for k, r in adequacy.items()),
    ]
    lines += [
        "",
        f"## State-variable filter (triangle hold, ζ = 0.7071, 100 Hz, encoder step {Q:.3e} rad)",
        "",
        "| cutoff Hz | delay 2ζ/ω_c ms | ÿ noise gain 1/s² | ÿ noise predicted rad/s² | "
        "ÿ noise measured rad/s² | ẏ noise measured rad/s |",
        "|---|---|---|---|---|---|",
        *derivative_rows(),
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
