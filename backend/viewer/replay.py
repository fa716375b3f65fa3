"""A recording shown in the 3D view: the dashboard's scrubber picks a time, the view draws
the recording's row at that time instead of the live telemetry, until the replay is closed.

The shape is the live view's: the API thread builds one immutable :class:`ReplayFrame` and
stores it (one reference assignment); the viewer's publisher thread reads that snapshot on
its next wake-up and draws it. Neither the control thread nor the API thread touches viser.
"""

from __future__ import annotations

import bisect
import csv
import io
import math
import threading
from dataclasses import dataclass
from pathlib import Path

from backend.control.recorder import COLUMNS
from backend.control.telemetry import TELEMETRY_FIELDS, TelemetrySample
from backend.errors import CountersteerError

# the RUN.csv interchange names of the telemetry fields they carry (backend/control/recorder.py)
_CSV_TO_FIELD = {
    "voltage_v": "motor_voltage_v",
    "angle_rad": "steer_angle_rad",
    "current_a": "motor_current_a",
}
_TEXT_FIELDS = ("mode", "fault_code")
_BOOL_FIELDS = ("stuck",)
_INT_FIELDS = ("seq",)


class ReplayError(CountersteerError):
    """A recording that cannot be shown (unreadable, empty, not a RUN.csv of this console)."""


@dataclass(frozen=True)
class ReplayFrame:
    """One row of a recording, as the 3D view draws it."""

    recording_id: str
    row: int  # 0-based data row
    rows: int  # data rows in the recording
    sample: TelemetrySample
    label: str  # the text over the bike

    def as_dict(self) -> dict[str, object]:
        return {
            "recording_id": self.recording_id,
            "row": self.row,
            "rows": self.rows,
            "time_s": self.sample.time_s,
            "seq": self.sample.seq,
            "sample": self.sample.as_dict(),
        }


def _value(name: str, cell: str) -> object:
    if name in _TEXT_FIELDS:
        return cell or None
    if name in _BOOL_FIELDS:
        return cell == "1"
    if cell == "":
        return None if name == "rider_torque_true_nm" else math.nan
    if name in _INT_FIELDS:
        return int(cell)
    return float(cell)


class _Loaded:
    """A recording's complete rows (a row still being written is left out), parsed lazily."""

    def __init__(self, recording_id: str, path: Path, size: int, text: str) -> None:
        self.recording_id = recording_id
        self.path = path
        self.size = size
        lines = text.splitlines(keepends=True)
        if lines and not lines[-1].endswith("\n"):
            lines.pop()  # a row still being written
        reader = csv.reader(io.StringIO("".join(lines)))
        header = next(reader, None)
        if header is None or tuple(header[: len(COLUMNS)]) != COLUMNS:
            raise ReplayError(
                "not_a_recording", f"{recording_id}: not a RUN.csv of this console", 422
            )
        self.rows = [r for r in reader if r]
        if not self.rows:
            raise ReplayError("empty_recording", f"{recording_id} has no rows yet", 409)
        try:
            self.times = [float(r[0]) for r in self.rows]
        except (ValueError, IndexError):
            raise ReplayError("not_a_recording", f"{recording_id}: bad time_s", 422) from None
        self._index = {name: COLUMNS.index(name) for name in COLUMNS}

    def row_at(self, time_s: float) -> int:
        """The row drawn at ``time_s``: the last one at or before it (the first if earlier)."""
        return max(0, bisect.bisect_right(self.times, time_s) - 1)

    def sample(self, k: int) -> TelemetrySample:
        cells = self.rows[k]
        values: dict[str, object] = {}
        for name in COLUMNS:
            field = _CSV_TO_FIELD.get(name, name)
            cell = cells[self._index[name]] if self._index[name] < len(cells) else ""
            try:
                values[field] = _value(field, cell)
            except ValueError:
                raise ReplayError(
                    "not_a_recording", f"{self.recording_id}: row {k + 1}, {name}={cell!r}", 422
                ) from None
        return TelemetrySample(**{f: values[f] for f in TELEMETRY_FIELDS})  # type: ignore[arg-type]


class ViewerReplay:
    """What the 3D view shows instead of the live telemetry: None (live) or one frame.

    ``show`` and ``close`` run on API threads (serialized by a lock of their own); ``frame``
    is the publisher's read of the current snapshot, one attribute load.
    """

    def __init__(self) -> None:
        self._frame: ReplayFrame | None = None
        self._lock = threading.Lock()
        self._loaded: _Loaded | None = None  # the last recording read (scrubbing re-reads none)

    def frame(self) -> ReplayFrame | None:
        return self._frame

    def show(self, recording_id: str, csv_path: Path, time_s: float) -> ReplayFrame:
        """Draw ``recording_id``'s row at ``time_s`` (s, the recording's ``time_s``)."""
        if not math.isfinite(time_s):
            raise ReplayError("validation_error", "time_s must be a finite number", 422)
        with self._lock:
            loaded = self._load(recording_id, csv_path)
            k = loaded.row_at(time_s)
            sample = loaded.sample(k)
            frame = ReplayFrame(
                recording_id=recording_id,
                row=k,
                rows=len(loaded.rows),
                sample=sample,
                label=f"REPLAY {recording_id}  t {sample.time_s:.2f} s",
            )
            self._frame = frame
            return frame

    def close(self) -> None:
        """Back to the live telemetry."""
        with self._lock:
            self._frame = None

    def _load(self, recording_id: str, path: Path) -> _Loaded:
        try:
            size = path.stat().st_size
            cached = self._loaded
            if (
                cached is not None
                and cached.recording_id == recording_id
                and cached.path == path
                and cached.size == size
            ):
                return cached
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ReplayError("not_found", f"{recording_id} has no RUN.csv (yet)", 404) from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ReplayError("unreadable", f"{recording_id}: {exc}", 422) from None
        self._loaded = _Loaded(recording_id, path, size, text)
        return self._loaded
