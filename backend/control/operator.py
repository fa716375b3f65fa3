"""The operator deadman: RUN and IDENTIFY need a live lease, kept alive by heartbeats.

A heartbeat (the dashboard, the Python client) is one attribute store of a clock reading,
atomic under the GIL: the web side never waits on the loop and the loop never waits on the
web side. The control loop judges the lease's age on every tick against the same clock, so a
starved web server (heartbeats stop arriving) ends in a safe state by the loop's own doing.
In lockstep the clock is injected (the tick count times the period): no sleeps in tests.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

_HOLDER_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.:@-]{0,63}$")

# upper bounds (s) of the heartbeat gap histogram's buckets; the last one is +inf
GAP_BUCKETS_S = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.75, 1.0, 2.0, float("inf"))
MAX_GAP_HOLDERS = 16  # holders are named by clients: cap what is kept per name
# a host stall of the loop is credited to the operator up to this many timeouts (0.5 s → 2 s):
# host freezes of up to 1 s were measured under load; the bound keeps a stop in sight
STALL_CREDIT_TIMEOUTS = 4


class GapHistogram:
    """Counts of intervals (ns) per bucket of ``GAP_BUCKETS_S``, with the largest seen: where a
    lease's beats come late is measured, not guessed (README "Safety", docs/dashboard.md)."""

    def __init__(self) -> None:
        self.counts = [0] * len(GAP_BUCKETS_S)
        self.max_s = 0.0
        self.total = 0

    def add(self, gap_ns: int) -> None:
        gap_s = gap_ns / 1e9
        for k, upper in enumerate(GAP_BUCKETS_S):
            if gap_s <= upper:
                self.counts[k] += 1
                break
        self.total += 1
        self.max_s = max(self.max_s, gap_s)

    def over(self, limit_s: float) -> int:
        """How many intervals exceeded ``limit_s`` (at bucket resolution: ``limit_s`` must be
        one of the bucket bounds)."""
        k = GAP_BUCKETS_S.index(limit_s)
        return sum(self.counts[k + 1 :])

    def as_dict(self) -> dict[str, object]:
        return {
            "le_s": [b if b != float("inf") else None for b in GAP_BUCKETS_S],
            "counts": list(self.counts),
            "total": self.total,
            "max_s": self.max_s,
        }


@dataclass(frozen=True)
class LeaseView:
    """The lease as the API shows it."""

    alive: bool
    age_s: float | None  # since the last heartbeat; None: never beaten
    timeout_s: float
    holder: str | None
    heartbeats: int

    def as_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


class OperatorLease:
    def __init__(self, timeout_s: float, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        if not timeout_s > 0.0:
            raise ValueError("the operator timeout must be positive")
        self.timeout_s = float(timeout_s)
        self._timeout_ns = round(timeout_s * 1e9)
        self.clock_ns = clock_ns
        self._last: tuple[int, str] | None = None  # (clock ns, holder): replaced whole
        self._heartbeats = 0
        # per holder: its last beat and the histogram of the intervals between its beats, as
        # the server saw them arrive (the web side's own lock: the loop never takes it)
        self._prev_judged_ns: int | None = None  # the loop's judgement (judge), its thread only
        self._credit_since_ns: int | None = None
        self._stall_credit_ns = 0
        self._gaps_lock = threading.Lock()
        self._holder_last_ns: dict[str, int] = {}
        self._gaps: dict[str, GapHistogram] = {}
        self._waits: dict[str, GapHistogram] = {}

    def beat(self, holder: str = "operator", arrived_ns: int | None = None) -> LeaseView:
        """Renew the lease now. ``holder`` names who holds it (shown in the status);
        ``arrived_ns`` (same clock) is when the web server took the request up: the wait from
        there to here is measured."""
        if not _HOLDER_RE.match(holder):
            raise ValueError("holder: 1-64 of letters, digits, '_', '.', ':', '@', '-'")
        now = self.clock_ns()
        if arrived_ns is not None and self.clock_ns is not time.monotonic_ns:
            arrived_ns = None  # another clock (lockstep): the web server's stamp means nothing
        # The operator was alive when the request arrived: the lease dates from then, not from
        # when a worker thread got the GIL (measured: up to 155 ms later on a loaded host).
        stamp = now if arrived_ns is None else min(now, arrived_ns)
        with self._gaps_lock:
            last = self._last
            if last is None or stamp >= last[0]:  # two beats racing: the later arrival wins
                self._last = (stamp, holder)
            self._heartbeats += 1
            self._count_gap(holder, stamp, now)
        return self.view()

    def extend(self, arrived_ns: int) -> bool:
        """Extend a *live* lease to ``arrived_ns`` (same clock): the request guard's call for
        an authorized heartbeat the moment its headers are in, before its body is read and
        the route runs (measured: up to 0.2 s later on a loaded host, enough to lapse). A
        lapsed or never-held lease is not renewed here: only the route's :meth:`beat`
        starts one (and says so as an event). True if extended."""
        if self.clock_ns is not time.monotonic_ns:
            return False  # another clock (lockstep): the guard's stamp means nothing here
        with self._gaps_lock:
            last = self._last
            if last is None or not self.alive(arrived_ns) or arrived_ns <= last[0]:
                return False
            self._last = (arrived_ns, last[1])
            return True

    def _count_gap(self, holder: str, stamp_ns: int, now_ns: int) -> None:
        last = self._holder_last_ns.get(holder)
        if last is None and len(self._holder_last_ns) >= MAX_GAP_HOLDERS:
            return  # a flood of made-up names is not measured
        self._holder_last_ns[holder] = max(stamp_ns, last or stamp_ns)
        if last is not None:
            self._gaps.setdefault(holder, GapHistogram()).add(max(0, stamp_ns - last))
        self._waits.setdefault(holder, GapHistogram()).add(now_ns - stamp_ns)

    def gap_histograms(self) -> dict[str, dict[str, object]]:
        """Per holder, the intervals between its heartbeats as they arrived here."""
        with self._gaps_lock:
            return {h: g.as_dict() for h, g in self._gaps.items()}

    def wait_histograms(self) -> dict[str, dict[str, object]]:
        """Per holder, each heartbeat's wait from the web server's event loop taking it up to
        the lease being renewed (worker threads, the GIL)."""
        with self._gaps_lock:
            return {h: g.as_dict() for h, g in self._waits.items()}

    def judge(self, period_ns: int) -> bool:
        """The control loop's judgement, once per tick (the loop thread only): is the lease
        alive? Time in which the loop itself could not run (a host stall: the gap since its
        previous judgement beyond one period) is not counted against the operator, since no
        heartbeat could be taken up in it either, and the loop could not drive the motor
        in it; that credit restarts with every new beat and is capped at
        ``STALL_CREDIT_TIMEOUTS`` timeouts. So a starved web server beside a running loop
        still stops the motor after ``timeout_s`` of the loop running; a stalled host, at
        most that cap later (measured: the whole host frozen 0.6-1.0 s at a time under load
        on this 2-core VM, bench/results/sim_load_deadman.md)."""
        now = self.clock_ns()
        prev, self._prev_judged_ns = self._prev_judged_ns, now
        last = self._last
        if last is None:
            return False
        if last[0] != self._credit_since_ns:  # a new beat: what stalled before it is moot
            self._credit_since_ns = last[0]
            self._stall_credit_ns = 0
        if prev is not None and now - prev > 2 * period_ns:
            stalled = now - max(prev, last[0]) - period_ns
            if stalled > 0:
                cap = STALL_CREDIT_TIMEOUTS * self._timeout_ns
                self._stall_credit_ns = min(cap, self._stall_credit_ns + stalled)
        return now - last[0] - self._stall_credit_ns <= self._timeout_ns

    @property
    def stall_credit_s(self) -> float:
        """Host-stall time the loop's last judgement did not count (see :meth:`judge`)."""
        return self._stall_credit_ns / 1e9

    def age_ns(self, now_ns: int | None = None) -> int | None:
        last = self._last
        if last is None:
            return None
        return (self.clock_ns() if now_ns is None else now_ns) - last[0]

    def alive(self, now_ns: int | None = None) -> bool:
        age = self.age_ns(now_ns)
        return age is not None and age <= self._timeout_ns

    def refusal(self, what: str) -> str:
        """The sentence of a refused arm or identification start."""
        return (
            f"{what} needs a live operator: no heartbeat within {self.timeout_s:g} s "
            "(POST /api/operator/heartbeat; the dashboard and the Python client's lease send it)"
        )

    def view(self) -> LeaseView:
        last = self._last
        age = self.age_ns()
        return LeaseView(
            alive=age is not None and age <= self._timeout_ns,
            age_s=None if age is None else age / 1e9,
            timeout_s=self.timeout_s,
            holder=None if last is None else last[1],
            heartbeats=self._heartbeats,
        )


class HeartbeatThread:
    """Calls ``beat`` every ``period_s`` in a daemon thread until stopped (a scripted
    experiment's lease; errors are counted and retried, never raised into the thread). What
    it measured (``send_gaps``, ``round_trips``, ``wake_lateness``) says where beats came late."""

    def __init__(self, beat: Callable[[], object], period_s: float, name: str = "heartbeat"):
        self._beat = beat
        self.period_s = period_s
        self.errors = 0
        self.last_error: BaseException | None = None
        # measured on the sender's side: intervals between the starts of its beats (the
        # sender's own scheduling) and each beat's round trip (the transport and the server)
        self.send_gaps = GapHistogram()
        self.round_trips = GapHistogram()
        self.wake_lateness = GapHistogram()  # how late its timer woke it (the sender's host)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> HeartbeatThread:
        self._thread.start()
        return self

    def _run(self) -> None:
        # A fixed cadence (each beat due ``period_s`` after the previous one was due, not after
        # its answer): a slow round trip delays the next beat by its excess only, never by
        # a round trip plus a period. A cadence fallen behind restarts from now (no bursts).
        period_ns = round(self.period_s * 1e9)
        last_start: int | None = None
        due = time.monotonic_ns()
        while True:
            start = time.monotonic_ns()
            if last_start is not None:
                self.send_gaps.add(start - last_start)
                self.wake_lateness.add(max(0, start - due))
            last_start = start
            try:
                self._beat()
            except Exception as exc:  # the server answers again later, or the lease lapses
                self.errors += 1
                self.last_error = exc
            done = time.monotonic_ns()
            self.round_trips.add(done - start)
            due = max(due + period_ns, done)
            if self._stop.wait(max(0.0, (due - done) / 1e9)):
                return

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(5.0)

    def __enter__(self) -> HeartbeatThread:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
