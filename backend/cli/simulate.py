"""``countersteer simulate``: a run of the simulated rig, written as RUN.csv.

The rig simulator (core.rig_sim: stick-slip friction, inductance, quantized encoder, noisy
current sensor, drive limits) is driven open loop by a voltage signal, with a virtual rider
for the torque scenarios. Plant: the RIG.toml motor constants (``--rig``, default
config/rig.toml) with Table 1 and the sensor constants of config/handlebar.toml.

Without ``--rig`` the RIG.toml used is written beside the run (``RUN.rig.toml`` for
``RUN.csv``), so ``countersteer identify RUN.csv --rig RUN.rig.toml`` works on the result.

Rows follow the RUN.csv convention: the angle and current measured at ``time_s``, the voltage
applied over the following sample; the ground-truth columns are the true state at ``time_s``
(``true_*``, ``stuck``) and the mean rider and friction torque over the following sample
(``rider_torque_true_nm``, ``friction_torque_true_nm``).
"""

from __future__ import annotations

import argparse
import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from backend.simulation_runs import simulate_run_columns

if TYPE_CHECKING:
    from backend.rigfile import HandlebarConfig
    from core.rider import RiderProfile

NAME = "simulate"
HELP = "simulate a rig run (open-loop voltage, virtual rider) and write it as RUN.csv"

DEFAULT_RATE_HZ = 100.0
MAX_DURATION_S = 3600.0
SIMULATOR_KEYS = (
    "encoder_counts_per_rev",
    "current_noise_std_a",
    "current_resolution_a",
    "voltage_limit_v",
    "current_limit_a",
)


@dataclass(frozen=True)
class Scenario:
    """One named experiment: the voltage as a function of time and duration, and the rider."""

    help: str
    default_duration_s: float
    voltage: Callable[[np.ndarray, float], np.ndarray | float]  # (t, duration) -> V
    rider: Callable[[float], RiderProfile]  # torque_nm -> profile


def _scenarios() -> dict[str, Scenario]:
    from core import signals
    from core.rider import RiderProfile

    def zero(t: np.ndarray, duration: float) -> np.ndarray:
        return np.zeros_like(t)

    def hands_off(_torque: float) -> RiderProfile:
        return RiderProfile("hands_off")

    return {
        "chirp": Scenario(
            "identification chirp 0.1-2 Hz, 3 V over the whole duration (paper 4.2)",
            60.0,
            lambda t, d: signals.chirp(t, f0_hz=0.1, f1_hz=2.0, duration_s=d, amplitude_v=3.0),
            hands_off,
        ),
        "validation-chirp": Scenario(
            "validation chirp 0.1-4 Hz, 1 V (paper Fig. 5)",
            60.0,
            lambda t, d: signals.chirp(t, f0_hz=0.1, f1_hz=4.0, duration_s=d, amplitude_v=1.0),
            hands_off,
        ),
        "rectangle": Scenario(
            "bipolar rectangle 1 V, period 4 s (paper Fig. 6)",
            20.0,
            lambda t, d: signals.bipolar_rectangle(t, period_s=4.0, amplitude_v=1.0),
            hands_off,
        ),
        "step": Scenario(
            "rider torque step of --torque-nm at 1 s, motor at 0 V (paper section 5, Fig. 8)",
            5.0,
            zero,
            lambda torque: RiderProfile("step", torque_nm=torque, start_s=1.0),
        ),
        "sine": Scenario(
            "rider torque sine of amplitude --torque-nm at 0.5 Hz, motor at 0 V",
            10.0,
            zero,
            lambda torque: RiderProfile("sine", torque_nm=torque, frequency_hz=0.5),
        ),
        "pwm": Scenario(
            "PWM 40 %, 5 V, period 1 s, hands off (handlebar turning freely)",
            10.0,
            lambda t, d: signals.pwm(t, duty=0.4, amplitude_v=5.0, period_s=1.0),
            hands_off,
        ),
        "pwm-blocked": Scenario(
            "PWM 40 %, 5 V, period 1 s, the rider blocking the bar at 0 rad (paper section 5)",
            10.0,
            lambda t, d: signals.pwm(t, duty=0.4, amplitude_v=5.0, period_s=1.0),
            lambda _torque: RiderProfile("blocked"),
        ),
    }


SCENARIO_NAMES = (
    "chirp",
    "validation-chirp",
    "rectangle",
    "step",
    "sine",
    "pwm",
    "pwm-blocked",
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scenario",
        required=True,
        choices=SCENARIO_NAMES,
        help="chirp | validation-chirp | rectangle (voltage); step | sine (rider torque); "
        "pwm | pwm-blocked (paper section 5)",
    )
    p.add_argument("--duration", type=float, metavar="S", help="seconds (default per scenario)")
    p.add_argument("--out", required=True, metavar="RUN.csv", help="run file to write")
    p.add_argument(
        "--rig",
        metavar="RIG.toml",
        help="motor constants and sampling rate (default config/rig.toml, copied beside --out)",
    )
    p.add_argument("--seed", type=int, help="sensor noise seed (default config/handlebar.toml)")
    p.add_argument(
        "--torque-nm",
        type=float,
        default=10.0,
        help="rider torque of the step/sine scenarios [N m] (default 10, the paper's step)",
    )
    p.add_argument(
        "--voltage-gain",
        type=float,
        default=1.0,
        metavar="FACTOR",
        help="multiply the scenario's voltage (e.g. 5: a 15 V chirp, to drive into saturation)",
    )
    p.add_argument(
        "--rig-sim",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one simulated-rig constant of config/handlebar.toml, [simulator] "
        f"({', '.join(SIMULATOR_KEYS)}) or [rig_imperfections] (e.g. "
        "measurement_latency_s=0.005, coulomb_pos_nm=1.9, angle_sensor=analog); repeatable",
    )


def _override_value(text: str) -> bool | float | str:
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return float(text)
    except ValueError:
        return text.strip()


def apply_rig_sim_overrides(table: HandlebarConfig, overrides: list[str]) -> HandlebarConfig:
    """``table`` (a HandlebarConfig) with ``KEY=VALUE`` overrides of its simulated-rig
    constants; raises UsageError naming a bad key or value."""
    from dataclasses import asdict
    from dataclasses import replace as dc_replace

    from backend.cli import UsageError
    from backend.inputerror import InputError
    from backend.rigfile import IMPERFECTION_KEYS, imperfections_from_mapping
    from core.rig_sim import RigImperfections

    simulator: dict[str, Any] = {}  # HandlebarConfig fields, checked one by one below
    imperfect: dict[str, object] = {}
    for item in overrides:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--rig-sim {item!r}: expected KEY=VALUE")
        value = _override_value(raw)
        if key == "steering_lock_deg":  # the end stop, ± degrees; inf: none
            if isinstance(value, bool) or not isinstance(value, float) or not value > 0.0:
                raise UsageError(
                    f"--rig-sim steering_lock_deg must be > 0 (inf: none), got {raw!r}"
                )
            simulator["steering_lock_rad"] = math.radians(value)
        elif key in SIMULATOR_KEYS:
            floor_ok = key == "current_noise_std_a" and value == 0.0  # noise may be off
            bad = isinstance(value, bool) or not isinstance(value, float) or not value > 0.0
            if bad and not floor_ok:
                raise UsageError(f"--rig-sim {key} must be a positive number, got {raw!r}")
            number = float(value) if isinstance(value, float) else 0.0
            simulator[key] = int(number) if key == "encoder_counts_per_rev" else number
        elif key in IMPERFECTION_KEYS:
            imperfect[key] = value
        else:
            known = ", ".join((*SIMULATOR_KEYS, "steering_lock_deg", *IMPERFECTION_KEYS))
            raise UsageError(f"--rig-sim: unknown key {key!r} (known: {known})")
    if imperfect:
        base = table.imperfections or RigImperfections()
        merged = {k: v for k, v in asdict(base).items() if v is not None}
        merged.update(imperfect)
        try:
            simulator["imperfections"] = imperfections_from_mapping(
                merged, Path("--rig-sim"), section="rig_imperfections"
            )
        except InputError as exc:
            raise UsageError(str(exc)) from None
    return dc_replace(table, **simulator)  # type: ignore[arg-type]


def _rig_path_beside(out: Path) -> Path:
    return out.with_name(f"{out.stem}.rig.toml")


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace as dc_replace

    from backend.cli import UsageError
    from backend.inputerror import InputError
    from backend.paths import config_dir
    from backend.rigfile import load_handlebar_toml, load_rig_toml
    from backend.runio import write_run_csv, write_text_atomic
    from core.rig_sim import rig_sim_params_from_config

    scenario = _scenarios()[args.scenario]
    duration = scenario.default_duration_s if args.duration is None else float(args.duration)
    if not (math.isfinite(duration) and 0.0 < duration <= MAX_DURATION_S):
        raise UsageError(f"--duration must be in (0, {MAX_DURATION_S:g}] s, got {args.duration}")
    if not math.isfinite(args.torque_nm):
        raise UsageError(f"--torque-nm must be finite, got {args.torque_nm}")
    out = Path(args.out)
    if out.is_dir():
        raise UsageError(f"--out {out} is a directory")
    rig_path = Path(args.rig) if args.rig else config_dir() / "rig.toml"
    try:
        rig = load_rig_toml(rig_path)
        table = load_handlebar_toml()
        plant = rig.plant(
            inertia_kg_m2=table.inertia_kg_m2,
            viscous_nm_s_per_rad=table.viscous_nm_s_per_rad,
            coulomb_nm=table.coulomb_nm,
        )
    except InputError as exc:
        raise UsageError(str(exc)) from None
    except ValueError as exc:  # Table 1's β'_eq below this rig's back-EMF damping
        raise UsageError(f"{rig_path}: {exc}") from None
    seed = table.seed if args.seed is None else int(args.seed)
    if seed < 0:
        raise UsageError(f"--seed must be >= 0, got {seed}")
    rate_hz = rig.rate_hz if rig.rate_hz is not None else DEFAULT_RATE_HZ
    dt = 1.0 / rate_hz
    n = round(duration * rate_hz)
    if n < 2:
        raise UsageError(f"--duration {duration:g} s gives fewer than 2 samples at {rate_hz:g} Hz")
    t = np.arange(n) * dt
    if not math.isfinite(args.voltage_gain):
        raise UsageError(f"--voltage-gain must be finite, got {args.voltage_gain}")
    voltage = args.voltage_gain * np.asarray(scenario.voltage(t, duration), dtype=float)
    rider = scenario.rider(float(args.torque_nm))
    rider = dc_replace(rider, start_s=rider.start_s + dt)  # simulated time runs dt ahead of rows
    table = apply_rig_sim_overrides(table, args.rig_sim)
    try:
        sim_params = rig_sim_params_from_config(plant, table)
        # The paper's open-loop runs turn the bar through radians at 0.1 Hz: its bar had no
        # steering lock, nor do these runs unless --rig-sim steering_lock_deg=... asks for one.
        if any(o.partition("=")[0].strip() == "steering_lock_deg" for o in args.rig_sim):
            sim_params = dc_replace(sim_params, steering_lock_rad=table.steering_lock_rad)
    except ValueError as exc:
        raise UsageError(f"--rig-sim: {exc}") from None
    columns = simulate_run_columns(sim_params, voltage, rider, dt, seed)

    rig_copy = None if args.rig else _rig_path_beside(out)
    try:
        write_run_csv(out, columns)
        if rig_copy is not None:
            write_text_atomic(rig_copy, rig_path.read_text(encoding="utf-8"))
    except OSError as exc:
        with contextlib.suppress(OSError):
            out.unlink()
        raise UsageError(f"cannot write {exc.filename or out}: {exc.strerror or exc}") from None
    note = f" and {rig_copy}" if rig_copy is not None else ""
    print(
        f"wrote {out}{note}: {args.scenario}, {n} samples at {rate_hz:g} Hz "
        f"({duration:g} s), seed {seed}"
    )
    return 0
