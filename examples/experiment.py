"""A whole experiment over HTTP, as a script would run it.

identification run → apply → arm → 10 N m rider step (simulated rig) → download the recording →
print the rider-torque estimate's settling time and overshoot against the step. The script
holds the operator lease (``cs.lease()``) throughout: if it dies, the motor stops by itself.

    .venv/bin/python examples/experiment.py --url http://127.0.0.1:8000 [--token T] [--quick]
"""

from __future__ import annotations

import argparse
import csv
import io
import itertools
import math
import sys
import time

from backend.client import CountersteerClient


def step_metrics(
    time_s: list[float], value: list[float], t0: float, final: float, band: float = 0.05
) -> tuple[float, float]:
    """Settling time (last exit from ±band·final) after t0 and overshoot (fraction of final)."""
    pts = [(t - t0, v) for t, v in zip(time_s, value, strict=True) if t >= t0 and math.isfinite(v)]
    if not pts:
        return math.nan, math.nan
    settle = 0.0
    for t, v in pts:
        if abs(v - final) > band * abs(final):
            settle = t
    peak = max(v for _, v in pts) if final > 0 else min(v for _, v in pts)
    return settle, max(0.0, (peak - final) / final)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000")
    ap.add_argument("--token")
    ap.add_argument("--torque-nm", type=float, default=10.0)
    ap.add_argument("--quick", action="store_true", help="short identification (tests)")
    args = ap.parse_args(argv)

    # the lease: RUN and IDENTIFY need a live operator; this script is one while it runs
    with (
        CountersteerClient(args.url, token=args.token, timeout_s=30.0) as cs,
        cs.lease("experiment"),
    ):
        st = cs.status()
        print(f"console: {st['mode']} on the {st['rig_kind']} rig at {st['rate_hz']} Hz")
        if st["mode"] in ("FAULT", "ESTOP"):
            cs.reset()
        settings = (
            {
                "duration_s": 8.0,
                "validation_chirp_duration_s": 2.0,
                "validation_rectangle_duration_s": 2.0,
            }
            if args.quick
            else {}
        )
        run = cs.start_identification(**settings)
        print(f"identification {run['run_id']}: {run['duration_s']:.0f} s of excitation")
        run = cs.wait_identification(run["run_id"])
        if run["state"] != "done":
            print(f"identification ended {run['state']}: {run['error']}", file=sys.stderr)
            return 1
        res = run["result"]
        best = res["methods"][res["default_method"]]
        print(
            f"identified ({res['default_method']}): J_eq={best['inertia_kg_m2']:.4g} "
            f"β'_eq={best['viscous_nm_s_per_rad']:.4g} β_s={best['coulomb_nm']:.4g}"
        )
        cs.apply_identification(run["run_id"])

        cs.set_rider("hands_off")
        st = cs.status()
        if st["mode"] != "IDLE":  # say why instead of a bare 409 from arm
            fault = st["fault"] or {}
            print(
                f"cannot arm: {st['mode']} {fault.get('code')}: {fault.get('reason')}",
                file=sys.stderr,
            )
            return 1
        cs.arm()
        rec = cs.start_recording(name="step")
        time.sleep(1.0)
        t_step = cs.status()["time_s"]
        cs.set_rider("step", torque_nm=args.torque_nm)
        time.sleep(3.0)
        rec = cs.stop_recording()
        cs.disarm()
        cs.set_rider("hands_off")

        text = cs.download_recording(rec["recording_id"])
        rows = list(csv.DictReader(io.StringIO(text)))
        t = [float(r["time_s"]) for r in rows]
        est = [float(r["rider_torque_nm"]) if r["rider_torque_nm"] else math.nan for r in rows]
        seqs = [int(r["seq"]) for r in rows]
        contiguous = all(b == a + 1 for a, b in itertools.pairwise(seqs))
        settle, overshoot = step_metrics(t, est, t_step, args.torque_nm)
        print(f"recording {rec['recording_id']}: {len(rows)} rows, seq contiguous: {contiguous}")
        print(
            f"rider torque estimate for a {args.torque_nm:g} N m step: "
            f"settling (5 %) {settle:.3f} s, overshoot {100 * overshoot:.1f} %"
        )
        return 0 if contiguous else 1


if __name__ == "__main__":
    raise SystemExit(main())
