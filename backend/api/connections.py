"""Connection limits of the served HTTP port (uvicorn's h11 protocol, guarded).

uvicorn accepts every connection and waits for a request line for as long as the client likes:
20 000 idle or trickling connections (slowloris) used up the file descriptors. Here:

* at most ``max_connections`` open; at the cap the oldest connection that has not started a
  request is closed to make room, if it has waited ``MIN_IDLE_S`` at least and fewer than
  ``EVICTIONS_PER_S`` were closed this second (an idle flood
  cannot lock out the operator, and a connection just accepted has the time to send its
  request even while thousands more arrive in the same accept batch); else the new
  connection is closed at once and accepting pauses for ``ACCEPT_PAUSE_S`` (the kernel's
  backlog holds or drops what comes meanwhile: a connect storm costs this process nothing
  while it waits, instead of an accept, a task and an abort each);
* a request line and headers must be complete within ``header_timeout_s`` of the connection
  opening (or of the previous response on a kept-alive connection);
* :func:`raise_fd_limit` lifts ``RLIMIT_NOFILE`` soft → hard at start and
  :func:`connection_budget` keeps the cap well below it (the loop, CAN, viser, recordings and
  the e-stop listener need descriptors too).
"""

from __future__ import annotations

import asyncio
import logging
import resource
import socket
from collections import OrderedDict
from typing import Any, ClassVar

from uvicorn.protocols.http.h11_impl import H11Protocol

log = logging.getLogger(__name__)

FD_RESERVE = 256  # descriptors kept for everything but the HTTP port's connections
MIN_IDLE_S = 0.5  # an idle connection younger than this is not closed to make room
ACCEPT_PAUSE_S = 0.1  # at the cap with nothing to close: accept nothing for this long
EVICTIONS_PER_S = 100  # at most this many idle connections closed a second to make room


def raise_fd_limit() -> tuple[int, int]:
    """Soft ``RLIMIT_NOFILE`` to the hard limit; returns (soft, hard) after."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    target = hard if hard != resource.RLIM_INFINITY else max(soft, 65536)
    if soft < target:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
            soft = target
        except (ValueError, OSError) as exc:
            log.warning("cannot raise RLIMIT_NOFILE to %d: %s", target, exc)
    return soft, hard


def connection_budget(configured: int, fd_soft_limit: int) -> int:
    """The configured cap, lowered to leave ``FD_RESERVE`` descriptors (and at least 8)."""
    return max(8, min(configured, (fd_soft_limit - FD_RESERVE) // 2))


class GuardedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol with a connection cap and a header deadline (set by
    :func:`guarded_protocol`)."""

    max_connections: ClassVar[int] = 1024
    header_timeout_s: ClassVar[float] = 5.0
    stats: ClassVar[dict[str, int]] = {}
    # connections waiting for a request, oldest first (set by guarded_protocol, per server)
    idle: ClassVar[OrderedDict[GuardedH11Protocol, None]] = OrderedDict()
    listen_socket: ClassVar[socket.socket | None] = None
    accept_paused: ClassVar[list[bool]] = [False]
    eviction_window: ClassVar[list[float]] = [0.0, 0]  # [start of this second, evictions]

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._refused = False
        self._header_timer: asyncio.TimerHandle | None = None
        self._waiting_since_cycle: object = None
        self._armed_at = 0.0

    # -- the cap
    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        if len(self.connections) >= self.max_connections and not self._evict_idle():
            self._refused = True
            self.stats["refused"] = self.stats.get("refused", 0) + 1
            transport.abort()
            self._pause_accepting()
            return
        super().connection_made(transport)
        self._arm_header_deadline()

    def _evict_idle(self) -> bool:
        if not self.idle:
            return False
        oldest = next(iter(self.idle))
        now = self.loop.time()
        if now - oldest._armed_at < MIN_IDLE_S:
            return False
        window = self.eviction_window
        if now - window[0] >= 1.0:
            window[0], window[1] = now, 0
        if window[1] >= EVICTIONS_PER_S:
            return False  # a reconnect storm: refuse (and pause) instead of churning
        window[1] += 1
        del self.idle[oldest]
        self.stats["evicted"] = self.stats.get("evicted", 0) + 1
        oldest._close_idle()
        return True

    def _close_idle(self) -> None:
        self.connections.discard(self)  # counted out now, not when the loop gets to it
        self._disarm()
        self.transport.abort()

    def _pause_accepting(self) -> None:
        """Stop taking connections off the listening socket for ``ACCEPT_PAUSE_S``.

        asyncio has no public pause for a server: this takes the listening socket's reader
        out of the selector and puts the same callback back later (CPython's selector event
        loop). Anything unexpected: no pause, the refusal above still holds."""
        sock = self.listen_socket
        if sock is None or self.accept_paused[0]:
            return
        loop = self.loop
        try:
            fd = sock.fileno()
            handle = loop._selector.get_key(fd).data[0]  # type: ignore[attr-defined]
            callback, args = handle._callback, handle._args
            loop._remove_reader(fd)  # type: ignore[attr-defined]
        except (AttributeError, KeyError, ValueError, OSError):
            return
        self.accept_paused[0] = True
        self.stats["accept_pauses"] = self.stats.get("accept_pauses", 0) + 1

        def resume() -> None:
            self.accept_paused[0] = False
            if sock.fileno() != -1:  # not closed by a shutdown meanwhile
                loop._add_reader(fd, callback, *args)  # type: ignore[attr-defined]

        loop.call_later(ACCEPT_PAUSE_S, resume)

    # -- the header deadline
    def _arm_header_deadline(self) -> None:
        self._waiting_since_cycle = self.cycle
        self._armed_at = self.loop.time()
        if self._header_timer is not None:
            self._header_timer.cancel()
        self._header_timer = self.loop.call_later(self.header_timeout_s, self._header_deadline)
        self.idle[self] = None
        self.idle.move_to_end(self)

    def _disarm(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None
        self.idle.pop(self, None)

    def _header_deadline(self) -> None:
        self._header_timer = None
        self.idle.pop(self, None)
        if self.cycle is self._waiting_since_cycle and self.transport is not None:
            self.stats["header_timeouts"] = self.stats.get("header_timeouts", 0) + 1
            self.connections.discard(self)
            self.transport.abort()

    def data_received(self, data: bytes) -> None:
        if self._refused:
            return
        super().data_received(data)
        started = self.cycle is not self._waiting_since_cycle
        upgraded = self.transport.get_protocol() is not self  # now a WebSocket
        if self._header_timer is not None and (started or upgraded):
            self._disarm()

    def on_response_complete(self) -> None:
        # armed against the finished cycle first: a pipelined request that the parent starts
        # right away is a new cycle, so it cancels nothing and is not timed out
        self._arm_header_deadline()
        super().on_response_complete()
        if self.transport.is_closing():
            self._disarm()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        if self._refused:
            return
        super().connection_lost(exc)


def guarded_protocol(
    max_connections: int, header_timeout_s: float, listen_socket: socket.socket | None = None
) -> type[GuardedH11Protocol]:
    """A protocol class for ``uvicorn.Config(http=...)`` with these limits (accepting from
    ``listen_socket`` pauses at the cap)."""
    return type(
        "GuardedH11Protocol",
        (GuardedH11Protocol,),
        {
            "max_connections": max_connections,
            "header_timeout_s": header_timeout_s,
            "stats": {"refused": 0, "evicted": 0, "header_timeouts": 0},
            "idle": OrderedDict(),
            "listen_socket": listen_socket,
            "accept_paused": [False],
            "eviction_window": [0.0, 0],
        },
    )
