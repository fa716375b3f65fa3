"""Recording telemetry to the interchange ``RUN.csv`` plus a JSON sidecar, crash-safe.

A writer thread reads the telemetry ring by sequence number (the control thread never touches
a file) and appends whole rows with one ``os.write`` per batch on an unbuffered descriptor, so a
process killed mid-run leaves complete lines up to the last batch; ``fsync`` about once a second.
A finished recording has contiguous ``seq``; a gap (the ring overtook the writer) is counted in
the sidecar, never hidden.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from backend import __version__
from backend.control.ring import SampleRing
from backend.control.telemetry import TELEMETRY_FIELDS, TelemetrySample

log = logging.getLogger(__name__)

# The four interchange columns first (README, RUN.csv), then every telemetry field.
REQUIRED_COLUMNS = ("time_s", "voltage_v", "angle_rad", "current_a")
COLUMNS: tuple[str, ...] = REQUIRED_COLUMNS + tuple(f for f in TELEMETRY_FIELDS if f != "time_s")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def _cell(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("nan" if math.isnan(value) else str(value))
    return str(value)


def format_row(s: TelemetrySample) -> str:
    head = (s.time_s, s.motor_voltage_v, s.steer_angle_rad, s.motor_current_a)
    rest = (getattr(s, f) for f in TELEMETRY_FIELDS if f != "time_s")
    return ",".join(_cell(v) for v in (*head, *rest)) + "\n"


@dataclass(frozen=True)
class RecordingInfo:
    recording_id: str
    csv_path: Path
    sidecar_path: Path
    started_at: str
    active: bool
    rows: int
    first_seq: int | None
    last_seq: int | None
    gaps: int
    reason: str  # "manual" | "identification:<run id>"

    def as_dict(self) -> dict[str, Any]:
        return {
            "recording_id": self.recording_id,
            "started_at": self.started_at,
            "active": self.active,
            "rows": self.rows,
            "first_seq": self.first_seq,
            "last_seq": self.last_seq,
            "gaps": self.gaps,
            "reason": self.reason,
        }


class _Active:
    def __init__(self, rec_id: str, folder: Path, reason: str, start_seq: int) -> None:
        self.rec_id = rec_id
        self.folder = folder
        self.reason = reason
        self.next_seq = start_seq
        self.first_seq: int | None = None
        self.last_seq: int | None = None
        self.rows = 0
        self.gaps = 0
        self.stop_seq: int | None = None
        self.started_at = datetime.now(UTC).isoformat(timespec="milliseconds")
        self.csv_path = folder / "RUN.csv"
        self.sidecar_path = folder / "RUN.json"
        self.extra: dict[str, Any] = {}  # what the hooks add to the sidecar
        self.fd = os.open(self.csv_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        os.write(self.fd, (",".join(COLUMNS) + "\n").encode())
        self.last_fsync = time.monotonic()


class Recorder:
    """Start/stop recordings of the telemetry ring under ``<data_dir>/recordings/<id>/``."""

    def __init__(
        self,
        ring: SampleRing[TelemetrySample],
        data_dir: Path,
        sidecar: Callable[[], dict[str, Any]],
        poll_s: float = 0.1,
        on_start: Callable[[Path], dict[str, Any]] | None = None,
        on_stop: Callable[[Path], dict[str, Any]] | None = None,
    ) -> None:
        # hooks beside RUN.csv (the raw CAN log): called with the folder, they return what the
        # sidecar says about it (a failure included)
        self._on_start = on_start
        self._on_stop = on_stop
        self._ring = ring
        self.folder = Path(data_dir) / "recordings"
        self.folder.mkdir(parents=True, exist_ok=True)
        self._sidecar = sidecar
        self._poll_s = poll_s
        self._lock = threading.Lock()  # web threads only; the control thread never takes it
        self._active: _Active | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ public
    def start(self, name: str | None = None, reason: str = "manual") -> RecordingInfo:
        with self._lock:
            if self._active is not None:
                raise RecordingError("recording_active", "a recording is already running")
            if name is not None and not _NAME_RE.match(name):
                raise RecordingError("bad_name", "name: letters, digits, '_', '-', '.', ≤ 64")
            stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
            rec_id = f"{stamp}-{name or uuid.uuid4().hex[:6]}"
            folder = self.folder / rec_id
            try:
                folder.mkdir(parents=False, exist_ok=False)
            except FileExistsError:
                raise RecordingError("exists", f"recording {rec_id} exists") from None
            active = _Active(rec_id, folder, reason, self._ring.head_seq + 1)
            if self._on_start is not None:
                active.extra = self._on_start(folder)
            self._write_sidecar(active, final=False)
            self._active = active
            return self._info(active, True)

    def stop(self) -> RecordingInfo:
        """Stop at the newest sample: everything up to it is written before this returns."""
        with self._lock:
            active = self._active
            if active is None:
                raise RecordingError("not_recording", "no recording is running")
            active.stop_seq = self._ring.head_seq
            self._drain(active)
            os.fsync(active.fd)
            os.close(active.fd)
            self._active = None
            if self._on_stop is not None:
                active.extra = {**active.extra, **self._on_stop(active.folder)}
            self._write_sidecar(active, final=True)
            return self._info(active, False)

    @property
    def active(self) -> RecordingInfo | None:
        a = self._active
        return self._info(a, True) if a else None

    def list(self) -> list[RecordingInfo]:
        out = []
        for folder in sorted(self.folder.iterdir()):
            side = folder / "RUN.json"
            if not side.is_file():
                continue
            try:
                meta = json.loads(side.read_text())
            except (OSError, json.JSONDecodeError):
                continue
            a = self._active
            if a is not None and a.rec_id == folder.name:
                out.append(self._info(a, True))
                continue
            rows, first, last = (
                meta.get("rows", 0) or 0,
                meta.get("first_seq"),
                meta.get("last_seq"),
            )
            if not meta.get("complete"):  # interrupted (crash): the CSV itself is the truth
                rows, first, last = _scan_csv(folder / "RUN.csv")
            out.append(
                RecordingInfo(
                    recording_id=folder.name,
                    csv_path=folder / "RUN.csv",
                    sidecar_path=side,
                    started_at=meta.get("started_at", ""),
                    active=False,
                    rows=int(rows),
                    first_seq=first,
                    last_seq=last,
                    gaps=int(meta.get("gaps", 0) or 0),
                    reason=meta.get("reason", "")
                    + ("" if meta.get("complete") else " (interrupted)"),
                )
            )
        return out

    def get(self, rec_id: str) -> RecordingInfo:
        for info in self.list():
            if info.recording_id == rec_id:
                return info
        raise RecordingError("not_found", f"no recording {rec_id!r}")

    def close(self) -> None:
        """Stop the writer; an active recording is stopped and closed cleanly first."""
        if self._active is not None:
            with contextlib.suppress(RecordingError):
                self.stop()
        self._stop.set()
        self._thread.join(2.0)

    # ------------------------------------------------------------------ writer thread
    def _run(self) -> None:
        while not self._stop.wait(self._poll_s):
            with self._lock:
                a = self._active
                if a is None:
                    continue
                try:
                    self._drain(a)
                    if time.monotonic() - a.last_fsync > 1.0:
                        os.fsync(a.fd)
                        a.last_fsync = time.monotonic()
                except OSError:
                    log.exception("recording %s: write failed", a.rec_id)

    def _drain(self, a: _Active) -> None:
        while True:
            read = self._ring.read_since(a.next_seq - 1, limit=2000)
            samples = read.samples
            if a.stop_seq is not None:
                samples = [s for s in samples if s.seq <= a.stop_seq]
            a.gaps += read.gap
            if not samples:
                return
            os.write(a.fd, "".join(format_row(s) for s in samples).encode())
            if a.first_seq is None:
                a.first_seq = samples[0].seq
            a.last_seq = samples[-1].seq
            a.rows += len(samples)
            a.next_seq = samples[-1].seq + 1
            if len(read.samples) < 2000 or (a.stop_seq is not None and a.last_seq >= a.stop_seq):
                return

    def _write_sidecar(self, a: _Active, final: bool) -> None:
        meta = {
            "recording_id": a.rec_id,
            "reason": a.reason,
            "started_at": a.started_at,
            "stopped_at": datetime.now(UTC).isoformat(timespec="milliseconds") if final else None,
            "complete": final,
            "software_version": __version__,
            "columns": list(COLUMNS),
            "rows": a.rows,
            "first_seq": a.first_seq,
            "last_seq": a.last_seq,
            "gaps": a.gaps,
            **self._sidecar(),
            **a.extra,
        }
        tmp = a.sidecar_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(meta, indent=2, default=str))
        os.replace(tmp, a.sidecar_path)

    def _info(self, a: _Active, active: bool) -> RecordingInfo:
        return RecordingInfo(
            recording_id=a.rec_id,
            csv_path=a.csv_path,
            sidecar_path=a.sidecar_path,
            started_at=a.started_at,
            active=active,
            rows=a.rows,
            first_seq=a.first_seq,
            last_seq=a.last_seq,
            gaps=a.gaps,
            reason=a.reason,
        )


def _scan_csv(path: Path) -> tuple[int, int | None, int | None]:
    """Rows and first/last seq of a recording's complete lines (a torn last line is ignored)."""
    try:
        lines = path.read_text(encoding="utf-8").split("\n")
    except OSError:
        return 0, None, None
    if not lines or not lines[0]:
        return 0, None, None
    seq_col = lines[0].split(",").index("seq")
    width = len(lines[0].split(","))
    seqs = []
    for line in lines[1:]:
        cells = line.split(",")
        if len(cells) != width:
            continue  # the empty tail after the last newline, or a torn line
        seqs.append(int(cells[seq_col]))
    return len(seqs), (seqs[0] if seqs else None), (seqs[-1] if seqs else None)


class RecordingError(Exception):
    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
