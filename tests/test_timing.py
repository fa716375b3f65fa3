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
