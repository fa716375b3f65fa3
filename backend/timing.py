"""Periodic threads at absolute deadlines, with lateness, compute time and ros2_control-style
overruns. Used by the control loop and by the simulated drive."""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import threadpoolctl

log = logging.getLogger(__name__)

# Set by the user, these win over single_threaded_blas().
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_threaded_blas() -> str:
    """One BLAS/OpenMP thread for the whole process, unless the environment sets a count.

    Every matrix here is small (the whole-loop check's are ≤ 40 × 40): a BLAS thread pool
    never speeds them up, and under load its spinning threads take the cores the control
    thread needs. Measured with two busy cores on the 2-core CI machine: the slowest API
    request of the schema fuzz (a PUT /api/controller, whose whole-loop checks run on the web
    side) took 2.15 s with OpenBLAS's default threads and 0.15 s with one (docs/reliability.md).
    Returns what was done, for the log."""
    chosen = [v for v in BLAS_THREAD_VARIABLES if v in os.environ]
    if chosen:
        return f"BLAS threads left to the environment ({', '.join(chosen)})"
    threadpoolctl.threadpool_limits(limits=1)
    return "BLAS limited to one thread"


@dataclass(frozen=True)
class TimingFigures:
    """Loop timing over the recent window (seconds) and counters since start."""

    rate_hz: float
    ticks: int
    overruns: int  # ticks that ended after the next deadline
    missed_cycles: int  # deadlines skipped because of overruns (never caught up in a burst)
    lateness_p50_s: float
    lateness_p99_s: float
    lateness_max_s: float
    compute_p50_s: float
    compute_p99_s: float
    compute_max_s: float
    window_ticks: int

    def as_dict(self) -> dict[str, float | int]:
        return dict(self.__dict__)


class TimingWindow:
    """Rolling window of per-tick lateness and compute time. Written by the loop thread only."""

    def __init__(self, rate_hz: float, window: int = 6000) -> None:
        self.rate_hz = rate_hz
        self._lateness = np.zeros(window)
        self._compute = np.zeros(window)
        self._n = 0
        self.ticks = 0
        self.overruns = 0
        self.missed_cycles = 0
        self.lateness_max_s = 0.0
        self.compute_max_s = 0.0

    def record(self, lateness_s: float, compute_s: float) -> None:
        i = self._n % self._lateness.size
        self._lateness[i] = lateness_s
        self._compute[i] = compute_s
        self._n += 1
        self.ticks += 1
        self.lateness_max_s = max(self.lateness_max_s, lateness_s)
        self.compute_max_s = max(self.compute_max_s, compute_s)

    def figures(self) -> TimingFigures:
        n = min(self._n, self._lateness.size)
        lat = self._lateness[:n].copy() if n else np.zeros(1)
        comp = self._compute[:n].copy() if n else np.zeros(1)
        return TimingFigures(
            rate_hz=self.rate_hz,
            ticks=self.ticks,
            overruns=self.overruns,
            missed_cycles=self.missed_cycles,
            lateness_p50_s=float(np.percentile(lat, 50)),
            lateness_p99_s=float(np.percentile(lat, 99)),
            lateness_max_s=self.lateness_max_s,
            compute_p50_s=float(np.percentile(comp, 50)),
            compute_p99_s=float(np.percentile(comp, 99)),
            compute_max_s=self.compute_max_s,
            window_ticks=n,
        )


def enter_realtime(priority: int, what: str) -> str | None:
    """SCHED_FIFO ``priority`` for the calling thread only (Linux applies it per thread): other
    processes on the machine can no longer delay it. Needs root or CAP_SYS_NICE; ``priority``
    0 does nothing. Returns why it was refused (logged), else None."""
    if priority <= 0:
        return None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:
        error = f"SCHED_FIFO {priority} refused: {exc}"
        log.warning("%s stays at normal priority: %s", what, error)
        return error
    return None


class PeriodicThread:
    """Calls ``tick(deadline_ns, lateness_ns)`` at absolute deadlines ``t0 + k·period``.

    Sleeps to each deadline (no busy-wait: it would starve the web threads of the GIL). When a
    tick ends after the next deadline the missed deadlines are skipped, not run in a burst, and
    counted in ``timing`` (overruns, missed cycles), as ros2_control's manager does.

    ``clock_ns`` and ``sleep_s`` are injectable so that a test owns time: with a fake clock that
    only ``sleep_s`` advances, the deadlines and the tick count are exact.
    """

    def __init__(
        self,
        name: str,
        rate_hz: float,
        tick: Callable[[int, int], None],
        timing: TimingWindow,
        clock_ns: Callable[[], int] = time.perf_counter_ns,
        realtime_priority: int = 0,
        sleep_s: Callable[[float], None] = time.sleep,
    ) -> None:
        self.period_ns = round(1e9 / rate_hz)
        self.realtime_priority = realtime_priority
        self.realtime_error: str | None = None
        self._tick = tick
        self._timing = timing
        self._clock_ns = clock_ns
        self._sleep_s = sleep_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _enter_realtime(self) -> None:
        self.realtime_error = enter_realtime(self.realtime_priority, "control loop")

    def _run(self) -> None:
        self._enter_realtime()
        period = self.period_ns
        deadline = self._clock_ns() + period
        while not self._stop.is_set():
            remaining = deadline - self._clock_ns()
            if remaining > 0:
                self._sleep_s(remaining / 1e9)
            wake = self._clock_ns()
            lateness = max(0, wake - deadline)
            self._tick(deadline, lateness)
            end = self._clock_ns()
            self._timing.record(lateness / 1e9, (end - wake) / 1e9)
            deadline += period
            if end > deadline:  # overrun: skip the deadlines already passed
                missed = (end - deadline) // period + 1
                self._timing.overruns += 1
                self._timing.missed_cycles += int(missed)
                deadline += missed * period
