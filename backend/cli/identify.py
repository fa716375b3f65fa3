"""``countersteer identify``: ``[J_eq, β'_eq, β_s]`` from a RUN.csv, written as PARAMS.json.

The run must be voltage-driven with the rider's hands off (paper section 4.2: chirp 0.1-2 Hz,
3 V). Methods (core.identification): ``adaptive`` (eq. 9), ``lsq`` (eq. 8), ``output-error``
(simulate and fit the angle), or ``all``. The default is ``output-error``: it takes no
derivative of the quantized angle, its model keeps the stick-slip friction and the inductance
that the regression of eq. (7)-(8) can only approximate between samples, and its self-check
bias is the smallest (docs/identification.md has the figures).

The JSON goes to stdout and, with ``--out``, to that file (atomically). Any bad input: one
line on stderr naming the file, the line and the problem, exit code 2, nothing written.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from backend.rigfile import RigConstants
    from core.identification import MethodResult

NAME = "identify"
HELP = "identify J_eq, beta'_eq, beta_s from a voltage-driven RUN.csv; write PARAMS.json"
METHOD_CHOICES = ("adaptive", "lsq", "output-error", "all")
DEFAULT_METHOD = "output-error"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_csv", metavar="RUN.csv", help="the run (time_s, voltage_v, angle_rad, ...)")
    p.add_argument("--rig", required=True, metavar="RIG.toml", help="motor constants, sampling")
    p.add_argument(
        "--method",
        choices=METHOD_CHOICES,
        default=DEFAULT_METHOD,
        help=f"estimator (default {DEFAULT_METHOD}; all: every method, default at top level)",
    )
    p.add_argument("--out", metavar="PARAMS.json", help="also write the JSON to this file")


def run(args: argparse.Namespace) -> int:
    from backend.cli import UsageError
    from backend.inputerror import InputError
    from backend.rigfile import load_rig_toml
    from backend.runio import (
        motor_constants,
        params_from_report,
        params_json_text,
        read_run_csv,
        write_text_atomic,
    )
    from core.identification import METHODS, identify_all

    out = Path(args.out) if args.out else None
    if out is not None and out.is_dir():
        raise UsageError(f"--out {out} is a directory")
    try:
        rig = load_rig_toml(args.rig)
        data = read_run_csv(args.run_csv, rate_hz=rig.rate_hz)
    except InputError as exc:
        raise UsageError(str(exc)) from None
    if np.ptp(data.angle_rad) == 0.0:
        raise UsageError(
            f"{args.run_csv}: angle_rad never changes: the handlebar did not move, there is "
            "nothing to identify (drive it with a chirp, hands off)"
        )
    if not np.any(data.voltage_v):
        raise UsageError(f"{args.run_csv}: voltage_v is 0 throughout: not a voltage-driven run")
    methods = METHODS if args.method == "all" else (args.method,)
    applied = data.extras.get("voltage_applied_v")
    if applied is not None and applied.dtype.kind not in "fi":
        raise UsageError(f"{args.run_csv}: column voltage_applied_v must be numeric")
    try:
        report = identify_all(
            data, motor_constants(rig), methods=methods, applied_voltage_v=applied
        )
    except ValueError as exc:  # e.g. a run too short for the derivative filter
        raise UsageError(f"{args.run_csv}: {exc}") from None
    chosen = report.default_method if args.method == "all" else args.method
    best = report.results[chosen]
    problem = non_physical(best, rig)
    if problem:
        raise UsageError(
            f"{args.run_csv}: {chosen} gives a non-physical result ({problem}); nothing written "
            "(try --method output-error, or a longer or stronger excitation)"
        )
    params = params_from_report(report, args.method)
    kept = {}
    for name, est in params.methods.items():
        reason = non_physical(report.results[name], rig)
        if reason:
            print(
                f"identify: {name} left out of the file: non-physical ({reason})", file=sys.stderr
            )
        else:
            kept[name] = est
    params = dataclasses.replace(params, methods=kept)
    saturation = report.saturation
    if saturation is not None and saturation.samples:
        print(f"identify: {saturation.describe()}", file=sys.stderr)
    for key, why in params.values.not_well_determined_because.items():
        print(f"identify: {key} not well determined: {why}", file=sys.stderr)
    text = params_json_text(params)
    if out is not None:
        try:
            write_text_atomic(out, text)
        except OSError as exc:
            raise UsageError(f"cannot write {out}: {exc.strerror or exc}") from None
    print(text, end="")
    return 0


def non_physical(result: MethodResult, rig: RigConstants) -> str:
    """Why a result cannot be applied (``""``: it can): what ``estimate`` would refuse."""
    p = np.asarray(result.p, dtype=float)
    if not np.all(np.isfinite(p)) or not math.isfinite(result.delay_s):
        return "not finite"
    if p[0] <= 0.0:
        return f"inertia {float(p[0]):.4g} kg m² is not positive"
    if min(p[1], p[2], result.coulomb_pos_nm, result.coulomb_neg_nm) < 0.0:
        return "negative damping or friction"
    if not 0.0 <= result.delay_s <= 0.1:
        return f"delay {result.delay_s:.4g} s outside [0, 0.1] s"
    try:
        rig.plant(
            inertia_kg_m2=float(p[0]), viscous_nm_s_per_rad=float(p[1]), coulomb_nm=float(p[2])
        )
    except ValueError as exc:
        return str(exc)
    return ""
