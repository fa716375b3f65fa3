"""``countersteer estimate``: replay a RUN.csv through the console's three rider-torque estimators.

Writes one row per input row::

    time_s, rider_torque_nm, rider_torque_direct_nm, rider_torque_kalman_nm, stuck,
    rider_torque_band_nm

``rider_torque_nm`` is the Luenberger observer (eq. 18-20), ``rider_torque_direct_nm`` the
direct estimate (eq. 17), ``rider_torque_kalman_nm`` the steady-state Kalman filter; ``stuck``
(0/1) and ``rider_torque_band_nm`` say when the handlebar sticks and the rider torque is only
known within ±β_s. The columns come from the same online step functions the console runs each
tick, from the same start (at rest on the first row, 0 V before it; row ``k`` uses the voltage
of row ``k − 1``, the one held up to it), so they equal what the console shows for that run.

Plant: the RIG.toml motor constants with the PARAMS.json ``J_eq, β'_eq, β_s``. Estimator
settings default to the console's (config/countersteer.toml [observer] and [direct], shipped
with the paper's 0.2 s / 5 %); the Kalman's sensor noise comes from config/handlebar.toml.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from backend.control.blocks import EstimatorBank
    from backend.runio import RunData

NAME = "estimate"
HELP = "rider torque of a RUN.csv: observer (eq. 18-20), direct (eq. 17), Kalman"

COLUMNS = (
    "time_s",
    "rider_torque_nm",
    "rider_torque_direct_nm",
    "rider_torque_kalman_nm",
    "stuck",
    "rider_torque_band_nm",
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "run_csv", metavar="RUN.csv", help="the run: time_s, voltage_v, angle_rad, current_a"
    )
    p.add_argument("--rig", required=True, metavar="RIG.toml", help="motor constants (and rate)")
    p.add_argument(
        "--params", required=True, metavar="PARAMS.json", help="identified J_eq, β'_eq, β_s"
    )
    p.add_argument("--out", metavar="EST.csv", help="file to write (default: standard output)")
    p.add_argument(
        "--settling-time",
        type=float,
        metavar="S",
        help="observer settling time, 2 %% band [s] (default: console setting, paper 0.2)",
    )
    p.add_argument(
        "--overshoot",
        type=float,
        metavar="FRACTION",
        help="observer overshoot bound (default: console setting, paper 0.05)",
    )
    p.add_argument(
        "--torque-random-walk",
        type=float,
        metavar="NM_PER_SQRT_S",
        help="Kalman rider-torque random walk [N m/√s] (default: console setting)",
    )
    p.add_argument(
        "--direct-cutoff",
        type=float,
        metavar="HZ",
        help="SVF cutoff of the direct estimate [Hz] (default: console setting)",
    )


def _positive_or_none(name: str, value: float | None) -> None:
    from backend.cli import UsageError

    if value is not None and not (math.isfinite(value) and value > 0.0):
        raise UsageError(f"{name} must be a positive number, got {value}")


def replay(bank: EstimatorBank, run: RunData) -> dict[str, np.ndarray]:
    """The console's estimator bank over a run, tick by tick, with the console's step function
    (backend.control.blocks.estimators_step) and start (at rest, 0 V before the first row)."""
    from backend.control.blocks import estimators_initial, estimators_step

    angle, current, voltage = run.angle_rad, run.current_a, run.voltage_v
    n = len(angle)
    out = {name: np.empty(n) for name in COLUMNS}
    out["time_s"] = np.asarray(run.time_s, dtype=float).copy()
    stuck = np.empty(n, dtype=bool)
    state = estimators_initial(bank, float(angle[0]), float(current[0]))
    held = 0.0  # the voltage over the sample ending at row k: row k - 1's, 0 before the run
    for k in range(n):
        state, est = estimators_step(bank, state, held, float(angle[k]), float(current[k]))
        out["rider_torque_nm"][k] = est.luenberger.rider_torque_nm
        out["rider_torque_direct_nm"][k] = est.direct.rider_torque_nm
        out["rider_torque_kalman_nm"][k] = est.kalman.rider_torque_nm
        out["rider_torque_band_nm"][k] = est.luenberger.band_nm
        stuck[k] = est.luenberger.stuck
        held = float(voltage[k])
    out["stuck"] = stuck
    return out


def _csv_text(columns: dict[str, np.ndarray]) -> str:
    cells = []
    for name in COLUMNS:
        values = columns[name]
        if values.dtype == bool:
            cells.append(["1" if v else "0" for v in values.tolist()])
        else:
            cells.append([repr(float(v)) for v in values.tolist()])  # round-trips exactly
    rows = (",".join(row) for row in zip(*cells, strict=True))
    return ",".join(COLUMNS) + "\n" + "\n".join(rows) + "\n"


def run(args: argparse.Namespace) -> int:
    import sys

    from backend.cli import UsageError
    from backend.control.blocks import ObserverConfig, build_estimators
    from backend.inputerror import InputError
    from backend.rigfile import load_handlebar_toml, load_rig_toml
    from backend.runio import read_params_json, read_run_csv, write_text_atomic
    from backend.settings import SettingsError, load_settings

    for name, value in (
        ("--settling-time", args.settling_time),
        ("--overshoot", args.overshoot),
        ("--torque-random-walk", args.torque_random_walk),
        ("--direct-cutoff", args.direct_cutoff),
    ):
        _positive_or_none(name, value)
    out = Path(args.out) if args.out else None
    if out is not None and out.is_dir():
        raise UsageError(f"--out {out} is a directory")
    try:
        rig = load_rig_toml(args.rig)
        params = read_params_json(args.params)
        sensors = load_handlebar_toml()
        run_data = read_run_csv(args.run_csv, rate_hz=rig.rate_hz)
    except InputError as exc:
        raise UsageError(str(exc)) from None
    try:
        plant = rig.plant(**params.values.plant_kwargs())
    except ValueError as exc:  # β'_eq below this rig's back-EMF damping
        raise UsageError(f"{args.params}: {exc}") from None
    try:
        settings = load_settings()
    except SettingsError as exc:
        raise UsageError(str(exc)) from None

    dt = run_data.dt

    def chosen(flag: float | None, setting: float) -> float:
        return setting if flag is None else flag

    settling = chosen(args.settling_time, settings.observer.settling_time_s)
    overshoot = chosen(args.overshoot, settings.observer.overshoot)
    q = chosen(args.torque_random_walk, settings.observer.torque_random_walk_nm_per_sqrt_s)
    cutoff = chosen(args.direct_cutoff, settings.direct.derivative_cutoff_hz)
    try:
        bank = build_estimators(
            plant=plant,
            dt=dt,
            observer=ObserverConfig(
                kind="luenberger", settling_time_s=settling, overshoot=overshoot, poles=None
            ),
            sensors=sensors,
            torque_random_walk_nm_per_sqrt_s=q,
            direct_cutoff_hz=cutoff,
            coulomb_nm=params.values.friction_nm(),
            delay_s=params.values.delay_s,
        )
    except ValueError as exc:  # an impossible spec at this rate (e.g. cutoff above Nyquist)
        raise UsageError(f"cannot design the estimators at {1 / dt:g} Hz: {exc}") from None

    columns = replay(bank, run_data)
    text = _csv_text(columns)
    if out is None:
        sys.stdout.write(text)
        return 0
    try:
        write_text_atomic(out, text)
    except OSError as exc:
        raise UsageError(f"cannot write {exc.filename or out}: {exc.strerror or exc}") from None
    share = float(np.mean(columns["stuck"]))
    print(
        f"wrote {out}: {len(columns['time_s'])} rows at {1 / dt:g} Hz, "
        f"stuck {100 * share:.0f} % of the time (band ±{plant.beta_s:g} N m)"
    )
    return 0
