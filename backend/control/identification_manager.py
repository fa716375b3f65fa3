"""Identification runs as the operator sees them: start, progress, abort, result, apply.

One run at a time. The loop plays the plan (backend.control.identification_runs) and hands the
capture back through :meth:`IdentificationManager.on_capture`, which only enqueues it: the three
methods and the validation run in this manager's worker thread.

Runs persist across restarts: each run is written to ``<data dir>/identification/<run_id>.json``
(atomically, by the worker and the operator's thread, never the loop) when it starts, ends and
is applied; the manager reads them back at start. A run that was still running or analysing
when the process stopped comes back as ``failed`` ("interrupted by a restart").
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import threading
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from backend.control import commands as cmd
from backend.control.identification_runs import IdentificationCapture, build_plan
from backend.control.parameters import ParameterSet, Provenance, now_iso

if TYPE_CHECKING:
    from backend.console import Console

log = logging.getLogger(__name__)
RUNS_DIR = "identification"
_SAVED_FIELDS = (
    "run_id", "started_at", "duration_s", "request", "state", "error", "result",
    "recording_id", "applied",
)  # fmt: skip


@dataclass
class RunRecord:
    run_id: str
    started_at: str
    duration_s: float
    request: dict[str, Any]
    state: str = "running"  # running | analyzing | done | aborted | failed
    error: str | None = None
    result: dict[str, Any] | None = None
    recording_id: str | None = None
    applied: bool = False
    ended: threading.Event = field(default_factory=threading.Event, repr=False)

    def as_dict(self, progress: float | None) -> dict[str, Any]:
        return {
            "run_id": self.run_id,
            "state": self.state,
            "progress": progress,
            "started_at": self.started_at,
            "duration_s": self.duration_s,
            "request": self.request,
            "error": self.error,
            "result": self.result,
            "recording_id": self.recording_id,
            "applied": self.applied,
        }


def _finite(obj: Any) -> Any:
    """JSON has no NaN/inf: non-finite floats become null (as the API shows them)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


class IdentificationManager:
    def __init__(self, console: Console) -> None:
        self._console = console
        self._runs: dict[str, RunRecord] = {}
        self._dir = Path(console.data_dir) / RUNS_DIR
        self._load()
        self._active: str | None = None
        self._lock = threading.Lock()
        self._work: queue.SimpleQueue[IdentificationCapture | None] = queue.SimpleQueue()
        self._worker = threading.Thread(target=self._run_worker, name="identification", daemon=True)
        self._worker.start()

    # ------------------------------------------------------------------ operator side
    def start(self, **overrides: Any) -> RunRecord:
        from backend.console import ConsoleError

        c = self._console
        with self._lock:
            if self._active is not None:
                raise ConsoleError("identification_active", f"run {self._active} is active")
            try:
                cfg = c.settings.identification.model_validate(
                    {**c.settings.identification.model_dump(), **overrides}
                )
            except ValueError as exc:
                raise ConsoleError("validation_error", str(exc), 422) from None
            plan = build_plan(cfg, c.settings.loop.rate_hz)
            mode = c.runtime.status.mode.value
            if mode != "IDLE":  # refuse before touching the rider (the loop re-checks too)
                raise ConsoleError(
                    "not_idle", f"identification needs IDLE, the console is in {mode}"
                )
            c.require_operator("identification")
            if c.rig.kind == "simulated":
                from core.rider import RiderProfile

                c.set_rider(RiderProfile(kind="hands_off"))  # the paper: rider torque zero
            c._run(cmd.StartIdentification(plan=plan))
            rec = RunRecord(
                run_id=plan.run_id,
                # to the microsecond: runs started within one second keep their order on reload
                started_at=datetime.now(UTC).isoformat(timespec="microseconds"),
                duration_s=plan.duration_s,
                request=plan.request,
            )
            try:
                rec.recording_id = c.recorder.start(
                    name=f"ident-{plan.run_id}", reason=f"identification:{plan.run_id}"
                ).recording_id
            except Exception as exc:  # a manual recording is running: the run goes on
                log.warning("identification %s not recorded: %s", plan.run_id, exc)
            self._runs[plan.run_id] = rec
            self._active = plan.run_id
            self._save(rec)
            return rec

    def get(self, run_id: str) -> RunRecord:
        from backend.console import ConsoleError

        rec = self._runs.get(run_id)
        if rec is None:
            raise ConsoleError("not_found", f"no identification run {run_id!r}", 404)
        return rec

    def progress(self, run_id: str) -> float | None:
        rec = self.get(run_id)
        if rec.state != "running":
            return 1.0 if rec.state in ("done", "analyzing") else None
        status = self._console.runtime.status
        return status.identification_progress if status.identification_run_id == run_id else 0.0

    def list(self) -> list[RunRecord]:
        return list(self._runs.values())

    def abort(self, run_id: str) -> None:
        from backend.console import ConsoleError

        rec = self.get(run_id)
        if rec.state != "running":
            raise ConsoleError("not_active", f"run {run_id} is {rec.state}, not running")
        self._console._run(cmd.AbortIdentification(run_id=run_id))

    def apply(self, run_id: str, method: str | None = None) -> ParameterSet:
        from backend.console import ConsoleError

        rec = self.get(run_id)
        if rec.state != "done" or rec.result is None:
            raise ConsoleError("not_done", f"run {run_id} is {rec.state}: nothing to apply")
        method = method or rec.result["default_method"]
        values = rec.result["methods"].get(method)
        if values is None:
            raise ConsoleError("unknown_method", f"run {run_id} has no method {method!r}", 422)
        try:
            params = ParameterSet(
                inertia_kg_m2=values["inertia_kg_m2"],
                viscous_nm_s_per_rad=values["viscous_nm_s_per_rad"],
                coulomb_nm=values["coulomb_nm"],
                provenance=Provenance(
                    source="identification", run_id=run_id, method=method, applied_at=now_iso()
                ),
                # issue 13: the live estimators get the delay and friction by direction too
                # (a run recorded before them has neither: symmetric β_s, no delay)
                coulomb_pos_nm=values.get("coulomb_pos_nm"),
                coulomb_neg_nm=values.get("coulomb_neg_nm"),
                delay_s=float(values.get("delay_s") or 0.0),
            )
        except ValueError as exc:  # e.g. a method's negative J: refused, nothing changes
            raise ConsoleError("bad_parameters", f"run {run_id}, {method}: {exc}", 422) from None
        self._console.apply_parameters(params)
        rec.applied = True
        self._save(rec)
        return params

    def wait(self, run_id: str, timeout_s: float | None = None) -> RunRecord:
        """Block until the run has ended (done, aborted or failed); for scripts and tests."""
        rec = self.get(run_id)
        rec.ended.wait(timeout_s)
        return rec

    def close(self) -> None:
        self._work.put(None)
        self._worker.join(5.0)

    # ------------------------------------------------------------------ loop side
    def on_capture(self, capture: IdentificationCapture) -> None:
        """Called from the control thread: never blocks."""
        self._work.put(capture)

    def _run_worker(self) -> None:
        from backend.control.identification_analysis import analyse_capture

        while True:
            cap = self._work.get()
            if cap is None:
                return
            rec = self._runs.get(cap.run_id)
            if rec is None:  # the loop knew a run this manager did not start (tests)
                continue
            self._stop_recording(rec, cap.aborted)
            if cap.aborted:
                rec.state, rec.error = "aborted", cap.aborted
                self._active = None
                self._save(rec)
                rec.ended.set()
                continue
            rec.state = "analyzing"
            try:
                rec.result = analyse_capture(cap, self._console.rig_constants)
                rec.state = "done"
            except Exception as exc:
                log.exception("identification %s analysis failed", cap.run_id)
                rec.state, rec.error = "failed", f"{type(exc).__name__}: {exc}"
            finally:
                self._active = None
                self._save(rec)
                rec.ended.set()

    # ------------------------------------------------------------------ persistence
    def _save(self, rec: RunRecord) -> None:
        """Write the run (atomic rename). A failure is logged and said in the run's error."""
        try:
            self._dir.mkdir(parents=True, exist_ok=True)
            data = _finite({k: getattr(rec, k) for k in _SAVED_FIELDS})
            path = self._dir / f"{rec.run_id}.json"
            tmp = path.with_suffix(".json.tmp")
            tmp.write_text(json.dumps(data, allow_nan=False, default=str), encoding="utf-8")
            os.replace(tmp, path)
        except (OSError, TypeError, ValueError) as exc:
            log.error("identification %s not saved: %s", rec.run_id, exc)
            if rec.error is None:
                rec.error = f"not saved to {self._dir}: {exc}"

    def _load(self) -> None:
        """The runs of earlier sessions, oldest first (a file that cannot be read is logged)."""
        if not self._dir.is_dir():
            return
        loaded = []
        for path in self._dir.glob("*.json"):
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
                rec = RunRecord(**{k: data[k] for k in _SAVED_FIELDS if k in data})
            except (OSError, ValueError, TypeError) as exc:
                log.error("identification run %s unreadable: %s", path.name, exc)
                continue
            if rec.state in ("running", "analyzing"):
                rec.state, rec.error = "failed", "interrupted by a restart"
            rec.ended.set()
            loaded.append(rec)
        for rec in sorted(loaded, key=lambda r: r.started_at):
            self._runs[rec.run_id] = rec

    def _stop_recording(self, rec: RunRecord, aborted: str | None = None) -> None:
        active = self._console.recorder.active
        if active is not None and active.recording_id == rec.recording_id:
            # how it ended, for the sidecar: the run's end, a fault, an e-stop, the operator
            ended = "identification_done"
            if aborted:
                ended = aborted.split(":")[0].replace("emergency stop", "estop").replace(" ", "_")
            try:
                self._console.recorder.stop(ended)
            except Exception:
                log.exception("stopping the recording of %s", rec.run_id)
