"""Recording telemetry to the interchange ``RUN.csv`` plus a JSON sidecar, crash-safe.

A writer thread reads the telemetry ring by sequence number (the control thread never touches
a file) and appends whole rows with one ``os.write`` per batch on an unbuffered descriptor, so a
process killed mid-run leaves complete lines up to the last batch; ``fsync`` about once a second.
A finished recording has contiguous ``seq``; a gap (the ring overtook the writer) is counted in
the sidecar, never hidden.

A failed write (a full disk: ``ENOSPC``, a short write that cannot be completed, any I/O
error) ends the recording as *failed*: the file is cut back to its last complete row (never a
torn or merged row, so the strict reader reads it), the status and the sidecar say so
(``complete: false``, ``failed``: the reason and the rows written), ``stop`` answers in the
error contract, and the next recording starts afresh once there is space. A sidecar that
cannot be written is retried by the writer thread until it is. The sidecar's ``ended`` says
how a recording ended (``stopped``, ``sigterm``, ``shutdown``, ``fault``, ``disk_full``, ...)
and the last command it holds (``last_command_v``: 0.0 when the console stopped the motor).
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import math
import os
import re
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from backend import __version__
from backend.control.ring import SampleRing
from backend.control.telemetry import TELEMETRY_FIELDS, TelemetrySample
from backend.errors import CountersteerError

Writer = Callable[[int, bytes], int]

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
    failed: dict[str, Any] | None = None  # {"reason", "detail", "rows_written", "at"}
    ended: dict[str, Any] | None = None  # {"reason", "last_command_v", "last_mode", ...}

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
            "failed": self.failed,
            "ended": self.ended,
        }


class _PartialWriteError(OSError):
    """A write that stopped part way: ``written`` bytes of it reached the file."""

    def __init__(self, cause: OSError | None, written: int) -> None:
        if cause is None:  # no progress without an error: the disk is full
            super().__init__(errno.ENOSPC, "short write: no space left on device")
        else:
            super().__init__(cause.errno, cause.strerror or str(cause))
        self.written = written


def _write_all(write: Writer, fd: int, data: bytes) -> int:
    """Write ``data`` whole, completing short writes; returns the bytes written. A write that
    fails or makes no progress raises :class:`_PartialWriteError` (how much got out)."""
    done = 0
    view = memoryview(data)
    while done < len(data):
        try:
            n = write(fd, view[done:])
        except OSError as exc:
            raise _PartialWriteError(exc, done) from exc
        if n <= 0:
            raise _PartialWriteError(None, done)
        done += n
    return done


def _failure_reason(exc: OSError) -> str:
    return "disk_full" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else "write_error"


class _Active:
    def __init__(
        self, rec_id: str, folder: Path, reason: str, start_seq: int, write: Writer
    ) -> None:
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
        self.failed: dict[str, Any] | None = None
        self.ended: dict[str, Any] | None = None
        self.last_voltage_v: float | None = None
        self.last_mode: str | None = None
        self.extra: dict[str, Any] = {}  # what the hooks add to the sidecar
        self.fd: int | None = os.open(self.csv_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        header = (",".join(COLUMNS) + "\n").encode()
        try:
            _write_all(write, self.fd, header)
        except OSError:
            os.close(self.fd)
            raise
        self.size = len(header)  # bytes of complete rows: where a failed write is cut back to
        self.last_fsync = time.monotonic()


class Recorder:
    """Start/stop recordings of the telemetry ring under ``<data_dir>/recordings/<id>/``."""

    def __init__(
        self,
        ring: SampleRing[TelemetrySample],
        data_dir: Path,
        sidecar: Callable[[], dict[str, Any]],
        poll_s: float = 0.1,
        *,
        write: Writer = os.write,
        fsync: Callable[[int], None] = os.fsync,
        on_start: Callable[[Path], dict[str, Any]] | None = None,
        on_stop: Callable[[Path], dict[str, Any]] | None = None,
    ) -> None:
        # hooks beside RUN.csv (the raw CAN log): called with the folder, they return what the
        # sidecar says about it (a failure included)
        self._on_start = on_start
        self._on_stop = on_stop
        self._ring = ring
        self._write = write  # injectable: tests fail it with ENOSPC and short writes
        self._fsync = fsync
        self.folder = Path(data_dir) / "recordings"
        self.folder.mkdir(parents=True, exist_ok=True)
        self._sidecar = sidecar
        self._poll_s = poll_s
        self._lock = threading.Lock()  # web threads only; the control thread never takes it
        self._active: _Active | None = None
        self._failed: _Active | None = None  # failed, shown in the status until stopped
        self._unsaved: list[_Active] = []  # final sidecars still to write (disk full)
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
            self._retry_sidecars()
            self._failed = None  # it was said (status, sidecar); a new recording replaces it
            try:
                folder.mkdir(parents=False, exist_ok=False)
            except FileExistsError:
                raise RecordingError("exists", f"recording {rec_id} exists") from None
            try:
                active = _Active(rec_id, folder, reason, self._ring.head_seq + 1, self._write)
                if self._on_start is not None:
                    active.extra = self._on_start(folder)
                self._write_sidecar(active, final=False)
            except OSError as exc:
                with contextlib.suppress(OSError):
                    for f in folder.iterdir():
                        f.unlink()
                    folder.rmdir()
                raise RecordingError(
                    "recording_failed",
                    f"cannot start a recording in {self.folder}: {exc.strerror or exc}",
                    507,
                ) from None
            self._active = active
            return self._info(active, True)

    def stop(self, ended: str = "stopped") -> RecordingInfo:
        """Stop at the newest sample: everything up to it is written before this returns.
        ``ended`` goes to the sidecar (how it ended). A recording that failed is closed here
        and answered as an error (507 ``recording_failed``: what is on disk, and why)."""
        with self._lock:
            active = self._active
            if active is None:
                failed = self._failed
                if failed is None:
                    raise RecordingError("not_recording", "no recording is running")
                self._failed = None
                self._retry_sidecars()
                raise self._failure_error(failed)
            active.stop_seq = self._ring.head_seq
            self._drain(active)
            if active.failed is None:
                try:
                    self._fsync(active.fd)  # type: ignore[arg-type]
                except OSError as exc:
                    self._fail(active, exc)
            if active.failed is not None:
                self._failed = None
                raise self._failure_error(active)
            os.close(active.fd)  # type: ignore[arg-type]
            active.fd = None
            self._active = None
            active.ended = self._ended(active, ended)
            if self._on_stop is not None:
                active.extra = {**active.extra, **self._on_stop(active.folder)}
            try:
                self._write_sidecar(active, final=True)
            except OSError as exc:
                self._unsaved.append(active)
                raise RecordingError(
                    "sidecar_failed",
                    f"recording {active.rec_id}: all {active.rows} rows are in RUN.csv, but its "
                    f"sidecar could not be written ({exc.strerror or exc}); it is retried "
                    "until there is space",
                    507,
                    recording=self._info(active, False).as_dict(),
                ) from None
            return self._info(active, False)

    @property
    def active(self) -> RecordingInfo | None:
        """The running recording, or the one that failed (``failed`` set) until it is
        stopped or a new one starts."""
        a = self._active
        if a is not None:
            return self._info(a, True)
        f = self._failed
        return self._info(f, False) if f is not None else None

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
            failed = meta.get("failed")
            if failed:
                note = f" (failed: {failed.get('reason', '?')})"
            else:
                note = "" if meta.get("complete") else " (interrupted)"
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
                    reason=meta.get("reason", "") + note,
                    failed=failed or None,
                    ended=meta.get("ended"),
                )
            )
        return out

    def get(self, rec_id: str) -> RecordingInfo:
        for info in self.list():
            if info.recording_id == rec_id:
                return info
        raise RecordingError("not_found", f"no recording {rec_id!r}")

    def close(self, ended: str = "shutdown") -> None:
        """Stop the writer; an active recording is stopped and closed cleanly first (``ended``:
        why, for its sidecar)."""
        if self._active is not None:
            try:
                self.stop(ended)
            except RecordingError as exc:
                log.error("closing the recording: %s", exc)
        self._stop.set()
        self._thread.join(2.0)
        with self._lock:
            self._retry_sidecars()
        for a in self._unsaved:
            log.error("recording %s: sidecar never written (disk full?)", a.rec_id)

    # ------------------------------------------------------------------ writer thread
    def _run(self) -> None:
        while not self._stop.wait(self._poll_s):
            with self._lock:
                self._retry_sidecars()
                a = self._active
                if a is None:
                    continue
                self._drain(a)
                if a.failed is None and time.monotonic() - a.last_fsync > 1.0:
                    try:
                        self._fsync(a.fd)  # type: ignore[arg-type]
                    except OSError as exc:
                        self._fail(a, exc)
                    a.last_fsync = time.monotonic()

    def _drain(self, a: _Active) -> None:
        """Append the ring's new samples as whole rows; a failed write fails the recording."""
        while a.failed is None:
            read = self._ring.read_since(a.next_seq - 1, limit=2000)
            samples = read.samples
            if a.stop_seq is not None:
                samples = [s for s in samples if s.seq <= a.stop_seq]
            a.gaps += read.gap
            if not samples:
                return
            rows = [format_row(s).encode() for s in samples]
            try:
                _write_all(self._write, a.fd, b"".join(rows))  # type: ignore[arg-type]
                complete = len(rows)
            except OSError as exc:
                written = exc.written if isinstance(exc, _PartialWriteError) else 0
                complete, kept = 0, 0
                for r in rows:  # the rows that made it whole; a torn one is cut off
                    if kept + len(r) > written:
                        break
                    kept += len(r)
                    complete += 1
                self._account(a, samples[:complete], sum(len(r) for r in rows[:complete]))
                self._fail(a, exc)
                return
            self._account(a, samples, sum(len(r) for r in rows))
            if len(read.samples) < 2000 or (
                a.stop_seq is not None and a.last_seq is not None and a.last_seq >= a.stop_seq
            ):
                return

    @staticmethod
    def _account(a: _Active, samples: Sequence[TelemetrySample], nbytes: int) -> None:
        if not samples:
            return
        if a.first_seq is None:
            a.first_seq = samples[0].seq
        a.last_seq = samples[-1].seq
        a.rows += len(samples)
        a.next_seq = samples[-1].seq + 1
        a.size += nbytes
        a.last_voltage_v = samples[-1].motor_voltage_v
        a.last_mode = samples[-1].mode

    def _fail(self, a: _Active, exc: OSError) -> None:
        """The recording ends failed: cut back to its last complete row, closed, said."""
        reason = _failure_reason(exc)
        detail = exc.strerror or str(exc)
        log.error("recording %s failed (%s: %s) after %d rows", a.rec_id, reason, detail, a.rows)
        if a.fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(a.fd, a.size)  # a torn row never stays (truncating frees space)
            with contextlib.suppress(OSError):
                os.close(a.fd)
            a.fd = None
        a.failed = {
            "reason": reason,
            "detail": detail,
            "rows_written": a.rows,
            "last_seq": a.last_seq,
            "at": datetime.now(UTC).isoformat(timespec="milliseconds"),
        }
        a.ended = self._ended(a, reason)
        if self._active is a:
            self._active = None
            self._failed = a
        if self._on_stop is not None:  # the raw CAN log beside it ends with the recording
            try:
                a.extra = {**a.extra, **self._on_stop(a.folder)}
            except OSError as hook_exc:
                a.extra = {**a.extra, "can_log_error": str(hook_exc)}
        try:
            self._write_sidecar(a, final=True)
        except OSError:
            self._unsaved.append(a)  # retried by the writer thread until there is space

    def _failure_error(self, a: _Active) -> RecordingError:
        f = a.failed or {}
        where = (
            f"the file holds {a.rows} complete rows (seq {a.first_seq}..{a.last_seq})"
            if a.rows
            else "the file holds no rows"
        )
        return RecordingError(
            "recording_failed",
            f"recording {a.rec_id} failed: {f.get('reason')} ({f.get('detail')}); {where}, "
            "readable up to its last complete row; a new recording can start once there is "
            "space",
            507,
            recording=self._info(a, False).as_dict(),
        )

    @staticmethod
    def _ended(a: _Active, reason: str) -> dict[str, Any]:
        return {
            "reason": reason,
            "last_command_v": a.last_voltage_v,
            "last_mode": a.last_mode,
            "last_seq": a.last_seq,
        }

    def _retry_sidecars(self) -> None:
        for a in list(self._unsaved):
            try:
                self._write_sidecar(a, final=True)
            except OSError:
                return
            self._unsaved.remove(a)

    def _write_sidecar(self, a: _Active, final: bool) -> None:
        meta = {
            "recording_id": a.rec_id,
            "reason": a.reason,
            "started_at": a.started_at,
            "stopped_at": datetime.now(UTC).isoformat(timespec="milliseconds") if final else None,
            "complete": final and a.failed is None,
            "failed": a.failed,
            "ended": a.ended,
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
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            try:
                _write_all(self._write, fd, json.dumps(meta, indent=2, default=str).encode())
            finally:
                os.close(fd)
        except OSError:
            tmp.unlink(missing_ok=True)  # the previous sidecar stays whole
            raise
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
            failed=a.failed,
            ended=a.ended,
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


class RecordingError(CountersteerError):
    """A refused or failed recording operation (404 ``not_found``, 507 a failed write, else
    409), in the error contract."""

    def __init__(self, code: str, message: str, status: int | None = None, **extra: Any) -> None:
        if status is None:
            status = 404 if code == "not_found" else 409
        super().__init__(code, message, status, **extra)
