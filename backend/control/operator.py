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

    def beat(self, holder: str = "operator") -> LeaseView:
        """Renew the lease now. ``holder`` names who holds it (shown in the status)."""
        if not _HOLDER_RE.match(holder):
            raise ValueError("holder: 1-64 of letters, digits, '_', '.', ':', '@', '-'")
        self._last = (self.clock_ns(), holder)
        self._heartbeats += 1
        return self.view()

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
    experiment's lease; errors are counted and retried, never raised into the thread)."""

    def __init__(self, beat: Callable[[], object], period_s: float, name: str = "heartbeat"):
        self._beat = beat
        self.period_s = period_s
        self.errors = 0
        self.last_error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> HeartbeatThread:
        self._thread.start()
        return self

    def _run(self) -> None:
        while True:
            try:
                self._beat()
            except Exception as exc:  # the server answers again later, or the lease lapses
                self.errors += 1
                self.last_error = exc
            if self._stop.wait(self.period_s):
                return

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(5.0)

    def __enter__(self) -> HeartbeatThread:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
