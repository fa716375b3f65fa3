"""One event log of what happened: faults, e-stops, arm/disarm, changes, runs, recordings.

Any thread appends (the control loop included); nothing in :meth:`EventLog.append` blocks or
touches a file: it takes a sequence number from ``itertools.count`` and appends to two
``collections.deque`` (each a single atomic operation under the GIL, so no lock is taken on the
loop's side). A writer thread (``event-writer``) drains the pending queue every
``flush_period_s`` into ``events.jsonl`` in the data directory (one JSON object a line) and the
server's log (faults and e-stops as warnings). Readers (``GET /api/events``, the stream) copy
the bounded ring of recent events.

A failure to write the file is logged, counted in :attr:`EventLog.write_errors` and shown in the
status; the unwritten events (up to ``capacity``) are retried at the next flush, and they stay
in the ring for readers whatever happens to the file.
"""

from __future__ import annotations

import itertools
import json
import logging
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any, NamedTuple

log = logging.getLogger("countersteer.events")

EVENTS_FILE = "events.jsonl"
# Event kinds (the "kind" field): one word each, the frontend colours markers by them.
KINDS = (
    "fault",
    "estop",
    "arm",
    "disarm",
    "reset",
    "bike_reset",
    "gains",
    "observer",
    "controller",
    "speed",
    "vehicle",
    "parameters",
    "rider",
    "identification_start",
    "identification_end",
    "recording_start",
    "recording_stop",
    "operator_connect",
    "operator_lost",
    "unstable_loop",
    "delay_mismatch",
)
_WARN = frozenset({"fault", "estop", "operator_lost", "unstable_loop", "delay_mismatch"})


class Event(NamedTuple):
    seq: int  # contiguous from 0 for the life of the log
    time_s: float  # control time (the plots' time axis)
    wall_time_s: float  # Unix time, for the file and the log
    kind: str  # one of KINDS
    text: str  # one line for people
    data: dict[str, Any]  # machine-readable details (e.g. the fault code)

    def as_dict(self) -> dict[str, Any]:
        return {
            "seq": self.seq,
            "time_s": self.time_s,
            "wall_time_s": self.wall_time_s,
            "kind": self.kind,
            "text": self.text,
            **({"data": self.data} if self.data else {}),
        }


class EventLog:
    """Thread-safe, non-blocking append; a bounded ring for readers; a writer thread for files.

    Parameters
    ----------
    data_dir
        Where ``events.jsonl`` goes; None: memory and the server's log only.
    capacity
        Events kept for readers.
    flush_period_s
        How often the writer drains the pending events.
    """

    def __init__(
        self, data_dir: Path | str | None, *, capacity: int = 2000, flush_period_s: float = 0.1
    ) -> None:
        if capacity < 1:
            raise ValueError("event capacity must be at least 1")
        self.path = Path(data_dir) / EVENTS_FILE if data_dir is not None else None
        self.capacity = capacity
        self.flush_period_s = flush_period_s
        self._seq = itertools.count()
        self._ring: deque[Event] = deque(maxlen=capacity)
        self._pending: deque[Event] = deque()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.write_errors = 0
        self.last_write_error: str | None = None
        self.written = 0
        self._newest = -1
        self._unwritten: list[Event] = []  # the writer's own: retried on the next flush

    # ------------------------------------------------------------------ any thread
    def append(self, kind: str, text: str, time_s: float, /, **data: Any) -> Event:
        """Record one event now. Never blocks, never raises on a known kind."""
        if kind not in KINDS:
            raise ValueError(f"unknown event kind {kind!r}; known: {', '.join(KINDS)}")
        event = Event(next(self._seq), float(time_s), time.time(), kind, text, data)
        self._ring.append(event)
        self._pending.append(event)
        self._newest = max(self._newest, event.seq)  # a racing append is re-read next time
        return event

    def since(self, seq: int = -1, limit: int | None = None) -> list[Event]:
        """Events with ``seq`` above the given one, oldest first (at most ``limit``, newest)."""
        if seq >= self._newest:
            return []  # the common case of a poll: nothing new, no copy
        # tuple(deque) runs in C under the GIL: a consistent copy while others append
        out = sorted((e for e in tuple(self._ring) if e.seq > seq), key=lambda e: e.seq)
        return out if limit is None else out[-limit:] if limit > 0 else []

    @property
    def head_seq(self) -> int:
        """The newest event's seq (-1 before the first)."""
        return self._newest

    # ------------------------------------------------------------------ the writer
    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="event-writer", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the writer after writing everything pending. Idempotent."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.flush()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(self.flush_period_s)
            self._wake.clear()
            self.flush()

    def flush(self) -> int:
        """Write the pending events to the log and the file (the writer's job; tests call it)."""
        batch: list[Event] = []
        while True:
            try:
                batch.append(self._pending.popleft())
            except IndexError:
                break
        if not batch:
            return 0
        batch.sort(key=lambda e: e.seq)
        for e in batch:
            log.log(
                logging.WARNING if e.kind in _WARN else logging.INFO,
                "event %d t=%.2f s %s: %s",
                e.seq,
                e.time_s,
                e.kind,
                e.text,
            )
        if self.path is not None:
            todo = self._unwritten + batch
            try:
                with self.path.open("a", encoding="utf-8") as f:
                    f.write("".join(json.dumps(e.as_dict(), default=str) + "\n" for e in todo))
                self.written += len(todo)
                self._unwritten = []
                self.last_write_error = None
            except OSError as exc:
                self.write_errors += 1
                if self.last_write_error is None:
                    log.error("events: cannot write %s: %s (kept, retried)", self.path, exc)
                self.last_write_error = f"{type(exc).__name__}: {exc}"
                self._unwritten = todo[-self.capacity :]  # bounded: the oldest go first
        return len(batch)
