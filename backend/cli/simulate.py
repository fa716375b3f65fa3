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
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # imported lazily at run time: the CLI starts fast
    from core.rider import RiderProfile
    from core.rig_sim import RigSimParams

NAME = "simulate"
HELP = "simulate a rig run (open-loop voltage, virtual rider) and write it as RUN.csv"

DEFAULT_RATE_HZ = 100.0
MAX_DURATION_S = 3600.0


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


def simulate_run_columns(
    rig_sim_params: RigSimParams,
    voltage_v: np.ndarray,
    rider: RiderProfile,
    dt: float,
    seed: int,
) -> dict[str, np.ndarray]:
    """Run ``core.rig_sim.simulate`` and lay its samples out in the RUN.csv convention.

    ``core.rig_sim`` reports each sample at the END of its interval; RUN.csv rows hold the
    measurement at ``time_s`` and the voltage applied after it. One 0 V sample is simulated
    first (the bar at rest), so row ``k`` = measurement at the end of simulated interval ``k``
    plus the applied voltage, rider and friction torque of interval ``k + 1``. The rider
    profile's times are therefore shifted by ``dt`` by the caller (see :func:`run`).
    """
    from core.rig_sim import simulate

    voltage_v = np.asarray(voltage_v, dtype=float)
    n = voltage_v.size
    out = simulate(rig_sim_params, np.concatenate([[0.0], voltage_v]), rider, dt, seed)
    return {
        "time_s": np.arange(n) * dt,
        "voltage_v": out["voltage_v"][1:],
        "angle_rad": out["angle_rad"][:n],
        "current_a": out["current_a"][:n],
        "rider_torque_true_nm": out["rider_torque_nm"][1:],
        "friction_torque_true_nm": out["friction_torque_nm"][1:],
        "true_angle_rad": out["true_angle_rad"][:n],
        "true_velocity_rad_s": out["true_omega_rad_s"][:n],
        "true_current_a": out["true_current_a"][:n],
        "stuck": out["stuck"][:n],
        "voltage_command_v": voltage_v.copy(),
    }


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
    voltage = np.asarray(scenario.voltage(t, duration), dtype=float)
    rider = scenario.rider(float(args.torque_nm))
    rider = dc_replace(rider, start_s=rider.start_s + dt)  # simulated time runs dt ahead of rows
    sim_params = rig_sim_params_from_config(plant, table)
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
