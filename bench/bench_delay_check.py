"""The live delay check (core/delay_check.py) end to end on the console: what it stops, how
fast, and what it never stops.

Run: ``.venv/bin/python bench/bench_delay_check.py`` — prints the tables and writes them to
``bench/results/delay_check.md`` (``--false-alarms``: only that table, printed). Every run
is the real console (runtime, safety stage, loop check, events) on its lockstep simulated rig:
no threads, no wall clock, so the figures are the same on any machine (only the wall time line
differs).

* **A late rig, nobody told**: the applied parameters say 0 ms; the rig measures 10 or 20 ms
  late. The nominal rig and issue 12's grid corner (β'_eq ×0.7, hand inertia 0.05 kg m²),
  each tuning, two riders (a 1 Hz 5 N m sine; a 10 N m step). With the check, and with it off
  (``[safety] delay_check = false``): the outcome after 4 s, when the motor stopped after the
  rider's start, the peak of |δ − θ_h| and of |i| until then. "held": the offset is one the
  running loop is stable at (``held_late_samples``), so the check tells and does not stop.
* **An earlier rig**: identified 10 ms, the rig measures on time.
* **False alarms**: rigs as identified — ideal; asymmetric friction with a current sensor off
  in gain and offset and 5 ms latency (identified 5 ms); an analog angle sensor with noise; a
  rider's grip (blocking spring–damper); a fast, strong rider (10 N m, 3 Hz); a 20 N m, 2 Hz
  rider that drives the current into the drive's limit (a DRIVE_FAULT ends those runs) — 30 s
  each with every tuning: ``delay_mismatch`` events, faults, and how close the check came.
"""

from __future__ import annotations

import itertools
import math
import platform
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from backend.console import Console, ConsoleError
from backend.control.blocks import TUNINGS
from backend.report.haptic import perturbed_rig
from backend.rig.sim_drive import default_sim_params
from backend.rig.simulated import SimulatedRig
from backend.settings import load_settings
from core import haptic_analysis as ha
from core.rider import RiderProfile
from core.rig_sim import RigImperfections, RigSimParams

RESULTS = Path(__file__).resolve().parent / "results" / "delay_check.md"
BODIES: dict[str, dict[str, Any]] = {
    "shipped": {"kind": "transparent", **TUNINGS["shipped"]},
    "fast": {"kind": "transparent", **TUNINGS["fast"]},
    "robust": {"kind": "transparent", **TUNINGS["robust"]},
    "paper": {"kind": "paper"},
}
RIDERS = {
    "sine 5 N m 1 Hz": RiderProfile("sine", torque_nm=5.0, frequency_hz=1.0),
    "step 10 N m": RiderProfile("step", torque_nm=10.0),
}


@dataclass(frozen=True)
class Ride:
    outcome: str  # RUN, or the fault code
    stopped_after_s: float | None  # from the rider's start
    peak_error_rad: float
    peak_current_a: float
    events: int  # delay_mismatch events
    held: bool | None  # of the first delay_mismatch event
    longest_mismatch: int  # longest run of samples with a (not yet confirmed) mismatch


def ride(
    rig: RigSimParams,
    body: dict[str, Any],
    rider: RiderProfile,
    seconds: float,
    *,
    identified_s: float = 0.0,
    check: bool = True,
) -> Ride:
    with tempfile.TemporaryDirectory() as data:
        settings = load_settings(paths={"data_dir": data}, safety={"delay_check": check})
        console = Console(
            settings, rig=SimulatedRig(rig, lockstep=True), lockstep=True, with_viewer=False
        )
        try:
            return _ride(console, body, rider, seconds, identified_s)
        except ConsoleError as exc:  # the tuning is refused for this rig (the loop check)
            return Ride(f"refused ({exc.code})", None, math.nan, math.nan, 0, None, 0)
        finally:
            console.stop()


def _ride(
    c: Console, body: dict[str, Any], rider: RiderProfile, seconds: float, identified_s: float
) -> Ride:
    def ticks(n: int) -> list[Any]:
        out = []
        for _ in range(n):
            c.heartbeat("bench")
            c.rig.advance()
            out.append(c.runtime.tick())
        return out

    ticks(10)
    if identified_s:
        c.apply_parameters(replace(c.parameters, delay_s=identified_s))
    kind = body["kind"]
    c.set_controller(kind, **{k: v for k, v in body.items() if k != "kind"})
    c.heartbeat("bench")
    c.arm()
    ticks(round(1.5 / c.dt))
    c.set_rider(replace(rider, start_s=0.0))
    samples = []
    run = longest = 0
    for _ in range(round(seconds / c.dt)):
        samples += ticks(1)
        verdict = c.runtime.delay_verdict
        run = run + 1 if verdict is not None and verdict.mismatch else 0
        longest = max(longest, run)
        if samples[-1].mode != "RUN":
            break
    in_run = [s for s in samples if s.mode == "RUN"]
    last = samples[-1]
    events = [e for e in c.events.since(-1, 10_000) if e.kind == "delay_mismatch"]
    return Ride(
        outcome="RUN" if last.mode == "RUN" else str(last.fault_code or last.mode),
        stopped_after_s=None if last.mode == "RUN" else len(samples) * c.dt,
        peak_error_rad=max((abs(s.steer_ref_rad - s.steer_angle_rad) for s in in_run), default=0.0),
        peak_current_a=max((abs(s.motor_current_a) for s in in_run), default=0.0),
        events=len(events),
        held=bool(events[0].data.get("held")) if events else None,
        longest_mismatch=longest,
    )


def cell(r: Ride) -> str:
    if r.outcome.startswith("refused"):
        return r.outcome
    when = "" if r.stopped_after_s is None else f" at {r.stopped_after_s:.2f} s"
    return f"{r.outcome}{when}, {r.peak_error_rad * 1e3:.1f} mrad, {r.peak_current_a:.1f} A"


def with_and_without(
    rig: RigSimParams, body: dict[str, Any], rider: RiderProfile, *, identified_s: float = 0.0
) -> str:
    """The row's last cells: what the check told, the ride with it and the ride without."""
    checked = ride(rig, body, rider, 4.0, identified_s=identified_s)
    unchecked = ride(rig, body, rider, 4.0, identified_s=identified_s, check=False)
    told = "no" if checked.held is None else ("event (held)" if checked.held else "fault")
    return f"{told} | {cell(checked)} | {cell(unchecked)} |"


def late_rows() -> list[str]:
    rigs = {
        "nominal": lambda late: perturbed_rig(latency_s=late),
        "corner": lambda late: perturbed_rig(
            factor_beta=0.7, hands=ha.Hands(0.0, 0.0, 0.05), latency_s=late
        ),
    }
    lines = [
        "| rig | late | tuning | rider | told | with the check | check off |",
        "|---|---|---|---|---|---|---|",
    ]
    for (rig_name, make), late, (tuning, body), (rider_name, rider) in itertools.product(
        rigs.items(), (0.010, 0.020), BODIES.items(), RIDERS.items()
    ):
        lines.append(
            f"| {rig_name} | {late * 1e3:.0f} ms | {tuning} | {rider_name} | "
            + with_and_without(make(late), body, rider)
        )
        print(lines[-1], flush=True)
    return lines


def early_rows() -> list[str]:
    lines = [
        "| rig | tuning | rider | told | with the check | check off |",
        "|---|---|---|---|---|---|",
    ]
    for (tuning, body), (rider_name, rider) in itertools.product(BODIES.items(), RIDERS.items()):
        lines.append(
            f"| on time, identified 10 ms | {tuning} | {rider_name} | "
            + with_and_without(perturbed_rig(latency_s=0.0), body, rider, identified_s=0.010)
        )
        print(lines[-1], flush=True)
    return lines


def false_alarm_rows() -> list[str]:
    sim = default_sim_params()
    imperfect = replace(
        sim,
        imperfections=RigImperfections(
            measurement_latency_s=0.005,
            coulomb_pos_nm=1.9,
            coulomb_neg_nm=1.5,
            current_gain=1.1,
            current_offset_a=0.3,
        ),
    )
    analog = replace(
        sim,
        imperfections=RigImperfections(angle_sensor="analog", angle_noise_std_rad=2e-4),
    )
    cases: list[tuple[str, RigSimParams, float, RiderProfile]] = [
        ("ideal, sine 5 N m 1 Hz", sim, 0.0, RIDERS["sine 5 N m 1 Hz"]),
        ("asymmetric friction, current gain 1.1 offset 0.3 A, 5 ms (identified 5)", imperfect,
         0.005, RIDERS["sine 5 N m 1 Hz"]),
        ("analog angle, 0.2 mrad noise", analog, 0.0, RIDERS["sine 5 N m 1 Hz"]),
        ("a grip: blocking 300 N m/rad, 5 N m s/rad", sim, 0.0,
         RiderProfile("blocked", stiffness_nm_per_rad=300.0, damping_nm_s_per_rad=5.0)),
        ("10 N m, 3 Hz (fast, strong)", sim, 0.0,
         RiderProfile("sine", torque_nm=10.0, frequency_hz=3.0)),
        ("20 N m, 2 Hz (the drive's current limit)", sim, 0.0,
         RiderProfile("sine", torque_nm=20.0, frequency_hz=2.0)),
    ]  # fmt: skip
    lines = [
        "Each cell: `delay_mismatch` events, the outcome after 30 s, and the longest run of "
        "samples in which another candidate fitted clearly better (10 in a row confirm one).",
        "",
        "| rig as identified, 30 s | " + " | ".join(BODIES) + " |",
        "|---|" + "---|" * len(BODIES),
    ]
    for name, rig, identified, rider in cases:
        cells = []
        for body in BODIES.values():
            r = ride(rig, body, rider, 30.0, identified_s=identified)
            cells.append(
                r.outcome
                if r.outcome.startswith("refused")
                else f"{r.events} events, {r.outcome}, longest {r.longest_mismatch}"
            )
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    return lines


def main() -> int:
    if "--false-alarms" in sys.argv[1:]:  # only that table, printed
        print("\n".join(false_alarm_rows()))
        return 0
    t0 = time.perf_counter()
    lines = [
        "# The live delay check (bench/bench_delay_check.py)",
        "",
        f"Python {platform.python_version()} on {platform.machine()}; the console in lockstep "
        "on its simulated rig (figures independent of the machine). Cells: the outcome after "
        "4 s of the rider (RUN, or the fault, and when after the rider's start), the peak "
        "|δ − θ_h| and |i| while in RUN.",
        "",
        "## A late rig, nobody told (identified 0 ms)",
        "",
        *late_rows(),
        "",
        "## An earlier rig (identified 10 ms, on time)",
        "",
        *early_rows(),
        "",
        "## False alarms: rigs as identified",
        "",
        *false_alarm_rows(),
        "",
        f"Total {time.perf_counter() - t0:.0f} s (wall, shared machine).",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
