"""``countersteer model --speed V [--json]``: modes and torque→yaw zeros of the virtual motorcycle.

With ``--json`` the output is exactly one JSON object with fixed keys (scripts depend on them)::

    {"speed_m_s": V,
     "eigenvalues": [{"real": .., "imag": .., "mode": ".."}, ...],
     "yaw_zeros": [{"real": .., "imag": ..}, ...],
     "yaw_initial_accel_per_nm": ..}

:func:`backend.model_report.model_report` builds that dict, for the REST API as well.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from backend.cli import UsageError
from backend.inputerror import InputError
from backend.model_report import model_report
from backend.sharp_config import load_sharp_params
from core.sharp import MAX_SPEED_M_S, MIN_SPEED_M_S, SharpParams
from core.sharp_analysis import (
    named_modes,
    stability_changes,
    stable_speed_ranges,
    yaw_initial_accel_per_nm,
    yaw_zeros,
)

NAME = "model"
HELP = "eigenvalues (named modes) and torque-to-yaw zeros of the virtual motorcycle (Sharp 1971)"

# Range searched for the weave / capsize / wobble stability changes in the text report.
SCAN_MIN_M_S = 0.5
SCAN_MAX_M_S = 60.0


def _speed(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r} (m/s)") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a positive finite speed in m/s, got {text!r}")
    if not MIN_SPEED_M_S <= value <= MAX_SPEED_M_S:
        raise argparse.ArgumentTypeError(
            f"the model is valid within [{MIN_SPEED_M_S}, {MAX_SPEED_M_S}] m/s, got {text!r}"
        )
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--speed", type=_speed, required=True, metavar="V", help="forward speed in m/s (> 0)"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="TOML",
        help="machine parameters (default: config/sharp1971.toml)",
    )


def _stability_text(p: SharpParams) -> list[str]:
    lines = [f"Stability changes between {SCAN_MIN_M_S:g} and {SCAN_MAX_M_S:g} m/s:"]
    changes = stability_changes(p, SCAN_MIN_M_S, SCAN_MAX_M_S)
    for mode in ("weave", "capsize", "wobble", "steer", "tyre lag"):
        for speed in changes.get(mode, ()):
            above = [m for m in named_modes(p, speed * 1.001) if m.name == mode]
            verdict = "stable" if max(m.real for m in above) < 0.0 else "unstable"
            lines.append(
                f"  {mode:<9} at {speed:7.3f} m/s ({speed * 3.6:6.1f} km/h), {verdict} above"
            )
    ranges = stable_speed_ranges(p, SCAN_MIN_M_S, SCAN_MAX_M_S)
    spans = ", ".join(f"{lo:.3f}-{hi:.3f} m/s" for lo, hi in ranges) or "none"
    lines.append(f"Every mode stable: {spans}")
    return lines


def _text_report(p: SharpParams, speed_m_s: float) -> str:
    lines = [
        f"Sharp (1971) motorcycle at {speed_m_s:g} m/s ({speed_m_s * 3.6:.1f} km/h)",
        "",
        f"{'mode':<12} {'real [1/s]':>11} {'imag [rad/s]':>13} {'freq [Hz]':>10} "
        f"{'damping':>8}  stable",
    ]
    for m in named_modes(p, speed_m_s):
        zeta = "-" if math.isnan(m.damping_ratio) else f"{m.damping_ratio:8.3f}"
        stable = {True: "yes", False: "NO", None: "neutral"}[m.stable]
        lines.append(
            f"{m.name:<12} {m.real:11.4f} {m.imag:13.4f} {m.frequency_hz:10.3f} {zeta:>8}  {stable}"
        )
    zeros = ", ".join(
        f"{z.real:.3f}" if z.imag == 0 else f"{z.real:.3f}{z.imag:+.3f}j"
        for z in yaw_zeros(p, speed_m_s)
    )
    lines += [
        "",
        f"Torque->yaw zeros [1/s]: {zeros}",
        "  (a zero with positive real part is non-minimum-phase: the yaw starts the wrong way)",
        f"Leading numerator coefficient = initial yaw acceleration per N m: "
        f"{yaw_initial_accel_per_nm(p):.5f} rad/s^2/(N m)",
        "",
        *_stability_text(p),
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    try:
        p = load_sharp_params(args.config)
    except InputError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(json.dumps(model_report(p, args.speed)))
    else:
        print(_text_report(p, args.speed))
    return 0
