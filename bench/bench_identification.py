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

import math
import os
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
from core.rig_sim import RigImperfections, RigSimParams

RESULTS = Path(__file__).resolve().parent / "results" / "identification.md"
MOTOR = dict(R=0.4, L=4e-4, k_t=0.1, k_e=0.1, N_1=10.0)
Q = 2 * np.pi / 40000


def plant(J=0.0415, beta_prime=13.956, beta_s=1.734) -> HandlebarParams:
    return HandlebarParams.from_identified(J_eq=J, beta_eq_prime=beta_prime, beta_s=beta_s, **MOTOR)


def make_run(
    p: HandlebarParams,
    duration_s: float,
    quantized: bool,
    seed: int = 1,
    amplitude_v: float = 3.0,
    rate_hz: float = 100.0,
    voltage_limit_v: float = 24.0,
    **imperfect: object,
) -> RunData:
    dt = 1.0 / rate_hz
    t = np.arange(round(duration_s / dt)) * dt
    u = signals.chirp(t, f0_hz=0.1, f1_hz=2.0, duration_s=duration_s, amplitude_v=amplitude_v)
    sim = RigSimParams(
        plant=p,
        encoder_counts_per_rev=40000,
        current_noise_std_a=0.015,
        current_resolution_a=0.01,
        voltage_limit_v=voltage_limit_v,
        current_limit_a=20.0 if voltage_limit_v >= 24.0 else 100.0,
        imperfections=RigImperfections(**imperfect),  # type: ignore[arg-type]
    )
    cols = simulate_run_columns(sim, u, RiderProfile("hands_off"), dt, seed)
    return RunData(
        time_s=cols["time_s"],
        voltage_v=cols["voltage_v"],
        angle_rad=cols["angle_rad"] if quantized else cols["true_angle_rad"],
        current_a=cols["current_a"] if quantized else cols["true_current_a"],
        rate_hz=rate_hz,
        extras={"voltage_applied_v": cols["voltage_applied_v"]},
    )


def pct(values: np.ndarray) -> str:
    return " / ".join(f"{100 * v:+.2f}" if np.isfinite(v) else "n/a" for v in values)


def flags(result: ide.MethodResult) -> str:
    return " ".join("yes" if f else "NO" for f in result.well_determined)


def method_rows(case: str, p: HandlebarParams, run: RunData, options=None) -> list[str]:
    truth = np.array([p.J_eq, p.beta_eq_prime, p.beta_s])
    motor = ide.MotorConstants.of(p)
    rows = []
    t0 = time.perf_counter()
    kwargs = {} if options is None else {"options": options}
    report = ide.identify_all(run, motor, **kwargs)
    elapsed = time.perf_counter() - t0
    for method in ide.METHODS:
        r = report.results[method]
        rows.append(
            f"| {case} | {method} | {pct(r.p / truth - 1)} | {pct(r.std / r.p)} | "
            f"{pct(r.self_check_bias / r.p)} | {flags(r)} | {elapsed:.2f} |"
        )
    return rows


NAMES = ("J_eq", "beta_eq_prime", "beta_s", "coulomb_pos", "coulomb_neg", "delay")
SHORT = ("J", "β'", "β_s", "f₊", "f₋", "d")


def estimates(r: ide.MethodResult) -> dict[str, tuple[float, float, bool]]:
    """name → (value, stated σ, well determined) for the six reported parameters."""
    pos_std, neg_std = r.coulomb_std_nm()
    wd = dict(zip(NAMES[:3], r.well_determined, strict=True))
    wd.update({k: bool(r.extra_well_determined.get(k, False)) for k in NAMES[3:]})
    return {
        "J_eq": (r.p[0], r.std[0], wd["J_eq"]),
        "beta_eq_prime": (r.p[1], r.std[1], wd["beta_eq_prime"]),
        "beta_s": (r.p[2], r.std[2], wd["beta_s"]),
        "coulomb_pos": (r.coulomb_pos_nm, pos_std, wd["coulomb_pos"]),
        "coulomb_neg": (r.coulomb_neg_nm, neg_std, wd["coulomb_neg"]),
        "delay": (r.delay_s, float(r.extra_std[1]), wd["delay"]),
    }


def truth_of(p: HandlebarParams, pos=None, neg=None, delay=0.0) -> dict[str, float]:
    pos = p.beta_s if pos is None else pos
    neg = p.beta_s if neg is None else neg
    return dict(
        zip(NAMES, (p.J_eq, p.beta_eq_prime, 0.5 * (pos + neg), pos, neg, delay), strict=True)
    )


def cell(name: str, value: float, std: float, true: float, flag: bool) -> str:
    """Error (relative %, the delay in ms) with the claimed σ, ✓ when certified; ✗! when
    certified and off by more than 3 σ (a defect)."""
    mark = ("✗!" if abs(value - true) > 3 * std else "✓") if flag else "·"
    if name == "delay":
        return f"{1e3 * (value - true):+.2f}±{1e3 * std:.2f} ms {mark}"
    return f"{100 * (value / true - 1):+.2f}±{100 * std / abs(true):.2f} {mark}"


def real_rig_rows() -> list[str]:
    """Issue 13's table, rerun: every method, error ± claimed σ per parameter, flags."""
    table1 = plant()
    cases = [
        ("ideal (paper run)", {}, {}),
        ("2 ms latency", {"measurement_latency_s": 0.002}, {}),
        ("5 ms latency", {"measurement_latency_s": 0.005}, {}),
        ("10 ms latency", {"measurement_latency_s": 0.010}, {}),
        ("one sample at 200 Hz", {"measurement_latency_s": 0.005}, {"rate_hz": 200.0}),
        ("one sample at 1 kHz", {"measurement_latency_s": 0.001}, {"rate_hz": 1000.0}),
        ("friction 1.9 / 1.5 N m", {"coulomb_pos_nm": 1.9, "coulomb_neg_nm": 1.5}, {}),
        ("friction ±1.5 % (1.76 / 1.708)", {"coulomb_pos_nm": 1.76, "coulomb_neg_nm": 1.708}, {}),
        ("12 V clip, log has applied voltage", {}, {"amplitude_v": 16.0, "voltage_limit_v": 12.0}),
        (
            "12 V clip, log holds the command only",
            {},
            {"amplitude_v": 16.0, "voltage_limit_v": 12.0, "drop_applied": True},
        ),
        (
            "analogue angle, jitter 1e-7 rad, 10 ms latency",
            {"angle_sensor": "analog", "angle_noise_std_rad": 1e-7, "measurement_latency_s": 0.01},
            {},
        ),
        ("angle white noise of one quantum", {"angle_noise_std_rad": Q}, {}),
        ("float32 angle", {"angle_float32": True}, {}),
    ]
    lines = [
        "| condition | method | " + " | ".join(SHORT) + " | saturation | adequacy | time s |",
        "|---|---|" + "---|" * len(SHORT) + "---|---|---|",
    ]
    for name, imperfect, run_kw in cases:
        run_kw = dict(run_kw)
        drop = run_kw.pop("drop_applied", False)
        duration = run_kw.pop("duration_s", 60.0)
        run = make_run(table1, duration, True, **run_kw, **imperfect)
        applied = None if drop else run.extras["voltage_applied_v"]
        t0 = time.perf_counter()
        report = ide.identify_all(run, ide.MotorConstants.of(table1), applied_voltage_v=applied)
        elapsed = time.perf_counter() - t0
        true = truth_of(
            table1,
            imperfect.get("coulomb_pos_nm"),
            imperfect.get("coulomb_neg_nm"),
            float(imperfect.get("measurement_latency_s", 0.0)),
        )
        sat = report.saturation
        sat_text = f"{sat.samples} at {sat.level_v:.3g} V ({sat.source})" if sat.samples else "–"
        for method, r in report.results.items():
            cells = [cell(k, *estimates(r)[k][:2], true[k], estimates(r)[k][2]) for k in NAMES]
            lines.append(
                f"| {name} | {method} | "
                + " | ".join(cells)
                + f" | {sat_text} | {report.model_adequacy_ratio:.2f} | {elapsed:.1f} |"
            )
        print(f"  {name}: {elapsed:.1f} s", flush=True)
    return lines


def coverage_rows(repeats: int) -> list[str]:
    """Monte Carlo: seeds and encoder phases; per method and parameter the share of repeats
    with the truth within 3 claimed σ, and how often a parameter was certified while off by
    more than 3 σ."""
    table1 = plant()
    conditions = [
        ("ideal", {}),
        (
            "5 ms latency, 1.9 / 1.5 N m",
            {"measurement_latency_s": 0.005, "coulomb_pos_nm": 1.9, "coulomb_neg_nm": 1.5},
        ),
    ]
    lines = [
        "| condition | method | "
        + " | ".join(f"{s} within 3σ" for s in SHORT)
        + " | certified beyond 3σ |",
        "|---|---|" + "---|" * len(SHORT) + "---|",
    ]
    rng = np.random.default_rng(13)
    for name, imperfect in conditions:
        inside = {m: {k: 0 for k in NAMES} for m in ide.METHODS}
        wrong = {m: 0 for m in ide.METHODS}
        true = truth_of(
            table1,
            imperfect.get("coulomb_pos_nm"),
            imperfect.get("coulomb_neg_nm"),
            float(imperfect.get("measurement_latency_s", 0.0)),
        )
        for k in range(repeats):
            phase = float(rng.uniform(0.0, 1.0))
            run = make_run(table1, 60.0, True, seed=100 + k, encoder_phase=phase, **imperfect)
            report = ide.identify_all(run, ide.MotorConstants.of(table1))
            for method, r in report.results.items():
                for key, (v, s, flag) in estimates(r).items():
                    ok = abs(v - true[key]) <= 3 * s
                    inside[method][key] += ok
                    wrong[method] += flag and not ok
            print(f"  coverage {name}: repeat {k + 1}/{repeats}", flush=True)
        for method in ide.METHODS:
            shares = [f"{100 * inside[method][key] / repeats:.0f} %" for key in NAMES]
            lines.append(f"| {name} | {method} | " + " | ".join(shares) + f" | {wrong[method]} |")
    return lines


# Issue 13 item 5: the conditions of its table that some method certifies, each a Monte Carlo
# over the noise seed and the encoder phase (`--coverage KEY N [FIRST]`, `--coverage-table`).
COVERAGE_CONDITIONS: dict[str, tuple[str, dict, dict]] = {
    "ideal": ("ideal (paper run)", {}, {}),
    "latency-friction": (
        "5 ms latency, 1.9 / 1.5 N m",
        {"measurement_latency_s": 0.005, "coulomb_pos_nm": 1.9, "coulomb_neg_nm": 1.5},
        {},
    ),
    "clip": (
        "12 V clip, log has applied voltage",
        {},
        {"amplitude_v": 16.0, "voltage_limit_v": 12.0},
    ),
    "white-quantum": ("angle white noise of one quantum", {"angle_noise_std_rad": Q}, {}),
    "analogue-10ms": (
        "analogue angle, jitter 1e-7 rad, 10 ms latency",
        {"angle_sensor": "analog", "angle_noise_std_rad": 1e-7, "measurement_latency_s": 0.01},
        {},
    ),
}
COVERAGE_DIR = RESULTS.parent / "identification_coverage"  # one JSONL per condition


def coverage_repeats(key: str, repeats: int, first: int = 0) -> None:
    """Append one JSON line per (repeat, method, parameter) to ``COVERAGE_DIR/<key>.jsonl``:
    value, claimed σ, flag and the truth, so an interrupted run keeps what it did."""
    import json

    name, imperfect, run_kw = COVERAGE_CONDITIONS[key]
    table1 = plant()
    true = truth_of(
        table1,
        imperfect.get("coulomb_pos_nm"),
        imperfect.get("coulomb_neg_nm"),
        float(imperfect.get("measurement_latency_s", 0.0)),
    )
    for k in range(first, first + repeats):
        # seed and encoder phase drawn per repeat, reproducible by (key, k)
        phase = float(np.random.default_rng([13, k]).uniform(0.0, 1.0))
        run = make_run(table1, 60.0, True, seed=100 + k, encoder_phase=phase, **run_kw, **imperfect)
        t0 = time.perf_counter()
        report = ide.identify_all(
            run, ide.MotorConstants.of(table1), applied_voltage_v=run.extras["voltage_applied_v"]
        )
        elapsed = time.perf_counter() - t0
        COVERAGE_DIR.mkdir(parents=True, exist_ok=True)
        with (COVERAGE_DIR / f"{key}.jsonl").open("a", encoding="utf-8") as out:
            for method, r in report.results.items():
                for param, (v, sd, flag) in estimates(r).items():
                    line = {
                        "condition": key,
                        "repeat": k,
                        "phase": phase,
                        "method": method,
                        "param": param,
                        "value": float(v),
                        "std": float(sd) if np.isfinite(sd) else None,
                        "flag": bool(flag),
                        "true": true[param],
                        "reason": r.reasons.get(param),
                        "model_floor": ide.MODEL_MISMATCH_REL_STD,  # in "std" already
                    }
                    out.write(json.dumps(line) + "\n")
        print(f"  coverage {name}: repeat {k + 1} ({elapsed:.1f} s)", flush=True)


def coverage_table(folder: Path = COVERAGE_DIR, floor: bool = True) -> list[str]:
    """Per condition, method and parameter: repeats, the share with the truth within 3 claimed
    σ, the share certified, and how many were certified while off by more than 3 σ."""
    import json
    from collections import defaultdict

    cells: dict[tuple[str, str, str], list[dict]] = defaultdict(list)
    by_repeat: dict[tuple[str, int, str], dict[str, dict]] = defaultdict(dict)
    for path in sorted(folder.glob("*.jsonl")):
        for text in path.read_text(encoding="utf-8").splitlines():
            d = json.loads(text)
            cells[(d["condition"], d["method"], d["param"])].append(d)
            by_repeat[(d["condition"], d["repeat"], d["method"])][d["param"]] = d
    if floor:
        # Repeats run before core.identification.MODEL_MISMATCH_REL_STD existed: their σ
        # with the floor is recomputed exactly as assess() now reports it (in quadrature,
        # relative to the value; f± relative to β_s).
        for params in by_repeat.values():
            for name, d in params.items():
                if "model_floor" in d or d["std"] is None or name == "delay":
                    continue
                ref = params["beta_s"]["value"] if name.startswith("coulomb") else d["value"]
                d["std"] = math.hypot(d["std"], ide.MODEL_MISMATCH_REL_STD * ref)
    lines = [
        "Per cell: truth within 3 claimed σ in % of the repeats (n) / certified in % of the "
        "repeats; **bold** below 95 % while certified at least once; `no σ` the method "
        "states none (its flag is down); ✗k: k repeats certified while off by more than 3 σ.",
        "",
        "| condition | method | n | " + " | ".join(SHORT) + " |",
        "|---|---|---|" + "---|" * len(SHORT),
    ]
    for key, (name, _, _) in COVERAGE_CONDITIONS.items():
        for method in ide.METHODS:
            rows = [cells.get((key, method, p), []) for p in NAMES]
            n = min((len(r) for r in rows), default=0)
            if n == 0:
                continue
            out = []
            for rs in rows:
                if all(d["std"] is None for d in rs):
                    out.append("no σ")
                    continue
                inside = sum(
                    d["std"] is not None and abs(d["value"] - d["true"]) <= 3 * d["std"] for d in rs
                )
                certified = sum(d["flag"] for d in rs)
                wrong = sum(
                    d["flag"] and (d["std"] is None or abs(d["value"] - d["true"]) > 3 * d["std"])
                    for d in rs
                )
                share = 100 * inside / len(rs)
                text = f"{share:.0f} % / {100 * certified / len(rs):.0f} %"
                if share < 95 and certified:
                    text = f"**{text}**"
                out.append(text + (f" ✗{wrong}" if wrong else ""))
            lines.append(f"| {name} | {method} | {n} | " + " | ".join(out) + " |")
    return lines


MC_HEADING = "## Monte Carlo coverage of the claimed σ"


def coverage_section() -> list[str]:
    return [
        f"{MC_HEADING} (issue 13 item 5)",
        "",
        "Every condition of issue 13's table that some method certifies, 60 s paper chirp, "
        "100 Hz, 40 000 counts: per repeat a new noise seed (100 + k) and encoder phase "
        "(uniform in one count). Run: `.venv/bin/python bench/bench_identification.py "
        "--coverage KEY N [FIRST]` (keys: " + ", ".join(COVERAGE_CONDITIONS) + "), one JSONL "
        "per condition in bench/results/identification_coverage/; table: `--coverage-table "
        "--write`. σ is the reported one, with core.identification.MODEL_MISMATCH_REL_STD "
        "(repeats run before it existed are recomputed with it; `--without-floor` shows "
        "them as they were). The tables above this section come from the last full run of "
        "this bench, before that floor: their σ lack it.",
        "",
        *coverage_table(),
    ]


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
    import sys

    args = sys.argv[1:]
    if args[:1] == ["--coverage"]:  # one condition's Monte Carlo, appended to the JSONL
        key, repeats = args[1], int(args[2]) if len(args) > 2 else 40
        first = int(args[3]) if len(args) > 3 else 0
        coverage_repeats(key, repeats, first)
        return 0
    if args[:1] == ["--coverage-table"]:
        table = coverage_table(floor="--without-floor" not in args)
        print("\n".join(table))
        if "--write" in args:  # the Monte Carlo section of RESULTS, the rest kept as it is
            text = RESULTS.read_text(encoding="utf-8")
            start = text.index(MC_HEADING)
            end = text.find("\n## ", start + len(MC_HEADING))
            section = "\n".join([*coverage_section(), ""])
            RESULTS.write_text(
                text[:start] + section + (text[end:] if end >= 0 else ""), encoding="utf-8"
            )
        return 0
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
    repeats = int(os.environ.get("BENCH_IDENT_REPEATS", "8"))
    lines += [
        "",
        "## Real rigs (issue 13)",
        "",
        "Each cell: error (relative %, the delay in ms) ± the claimed 1σ; ✓ certified (well "
        "determined), · not (each such flag carries its reason in PARAMS.json "
        "`not_well_determined_because`), ✗! certified while off by more than 3σ (a defect). "
        "Paper run (Table 1, 60 s chirp 0.1-2 Hz 3 V, 40 000 counts, 15 mA current noise) "
        "with one imperfection of core.rig_sim.RigImperfections each. The regressions (lsq, "
        "adaptive) take the delay from output-error (their d flag is down for that reason).",
        "",
        *real_rig_rows(),
        "",
        *(
            coverage_section()
            if any(COVERAGE_DIR.glob("*.jsonl"))
            else [
                f"{MC_HEADING} ({repeats} repeats: noise seed and encoder phase)",
                "",
                *coverage_rows(repeats),
            ]
        ),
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
