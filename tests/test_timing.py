"""PeriodicThread on time the test owns: exact deadlines, no burst after a stall."""

from __future__ import annotations

import itertools
import threading

from backend.timing import PeriodicThread, TimingWindow


class FakeTime:
    """A clock that moves only when the thread sleeps (or a tick says it took time)."""

    def __init__(self) -> None:
        self.now_ns = 0

    def clock_ns(self) -> int:
        return self.now_ns

    def sleep(self, seconds: float) -> None:
        self.now_ns += round(seconds * 1e9)


def run_ticks(n: int, rate_hz: float, tick_cost_ns: dict[int, int] | None = None):
    time_ = FakeTime()
    deadlines: list[int] = []
    wakes: list[int] = []
    done = threading.Event()
    timing = TimingWindow(rate_hz)
    costs = tick_cost_ns or {}

    def tick(deadline_ns: int, lateness_ns: int) -> None:
        deadlines.append(deadline_ns)
        wakes.append(time_.now_ns)
        time_.now_ns += costs.get(len(deadlines), 0)
        if len(deadlines) >= n:
            thread._stop.set()  # stop from inside: no tick after the n-th
            done.set()

    thread = PeriodicThread("fake", rate_hz, tick, timing, clock_ns=time_.clock_ns,
                            sleep_s=time_.sleep)  # fmt: skip
    thread.start()
    assert done.wait(10.0)
    thread.stop()
    return deadlines, wakes, timing


def test_deadlines_are_absolute_and_exact() -> None:
    deadlines, wakes, timing = run_ticks(100, 30.0)
    period = round(1e9 / 30.0)
    assert deadlines == [k * period for k in range(1, 101)]
    assert wakes == deadlines  # the fake sleep is exact: zero lateness
    # At most the rate: within T seconds no more than rate·T + 1 ticks.
    assert sum(d <= 1e9 for d in deadlines) == 30
    assert timing.ticks == 100 and timing.overruns == 0 and timing.missed_cycles == 0


def test_a_stall_skips_deadlines_instead_of_bursting() -> None:
    period = round(1e9 / 100.0)
    # Tick 5 takes 2.5 periods: the deadlines it covered are skipped, counted, never run late.
    deadlines, _wakes, timing = run_ticks(10, 100.0, {5: int(2.5 * period)})
    assert deadlines[:5] == [k * period for k in range(1, 6)]
    assert deadlines[5] == 8 * period  # 6 and 7 were missed
    assert all(b - a >= period for a, b in itertools.pairwise(deadlines))
    assert timing.overruns == 1 and timing.missed_cycles == 2


def test_enter_realtime_asks_fifo_for_the_calling_thread_and_says_why_when_refused(monkeypatch):
    import os

    from backend import timing

    calls = []
    monkeypatch.setattr(
        os,
        "sched_setscheduler",
        lambda pid, policy, p: calls.append((pid, policy, p.sched_priority)),
    )
    assert timing.enter_realtime(0, "x") is None and calls == []  # 0: normal scheduling
    assert timing.enter_realtime(49, "x") is None
    assert calls == [(0, os.SCHED_FIFO, 49)]  # pid 0: the calling thread

    def refuse(*_):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    assert (
        timing.enter_realtime(49, "x") == "SCHED_FIFO 49 refused: [Errno 1] Operation not permitted"
    )


def test_the_estop_listener_thread_asks_its_own_priority(monkeypatch, make_lockstep):
    import socket

    from backend.api import estop_listener

    asked = []
    ready = threading.Event()

    def record(priority, what):
        asked.append((priority, what, threading.current_thread().name))
        ready.set()
        return "refused here"

    monkeypatch.setattr(estop_listener, "enter_realtime", record)
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    listener = estop_listener.EStopListener(make_lockstep(), sock, realtime_priority=49)
    listener.start()
    try:
        assert ready.wait(10)
    finally:
        listener.stop()
    assert asked == [(49, "e-stop listener", "estop-listener")]
    assert listener.realtime_error == "refused here"


def test_the_console_runs_blas_on_one_thread(tmp_path, monkeypatch):
    """A BLAS thread pool spins against the control thread under load (backend/timing.py):
    after a console is built, every BLAS library of the process has one thread, unless the
    environment set a count (then it is left alone)."""
    import threadpoolctl
    from lockstep import lockstep_console

    from backend import timing

    for name in timing.BLAS_THREAD_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    with threadpoolctl.threadpool_limits(limits=2):  # as a multi-threaded default would be
        console = lockstep_console(tmp_path)
        try:
            blas = [i for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"]
            assert blas and all(i["num_threads"] == 1 for i in blas)
        finally:
            console.stop()
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    assert "left to the environment" in timing.single_threaded_blas()
