"""The dedicated e-stop listener: its own socket and its own thread, never the asyncio loop.

Whatever the web server is doing (hundreds of stream clients, a connection flood, huge bodies,
a graceful shutdown), an e-stop sent here is read by a thread that does nothing else.

Protocol (HTTP/1.1, so a browser ``fetch`` and ``curl`` both work): ``POST /estop`` (or
``/api/estop``), no body, no token: stopping is always allowed. The e-stop is requested the
moment the request line has been read (``Console.estop()`` only sets the flag the loop reads at
the start of its next tick); the answer waits until the loop shows ESTOP, so a 200 means the
motor command is zero and ``ConsoleEStop`` went out. It says which tick took it::

    {"ok": true, "mode": "ESTOP", "requested_after_seq": 1200, "estop_seq": 1201,
     "ticks_to_estop": 1, "message": "..."}

A 503 says the loop did not confirm in time (the request stays latched). Connections are capped;
at the cap the oldest connection that has not asked for anything is closed, so a flood of idle
connections cannot keep an e-stop out. ``Access-Control-Allow-Origin: *``: any page may stop.
"""

from __future__ import annotations

import contextlib
import json
import logging
import selectors
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from backend.console import Console
from backend.control.telemetry import Mode
from backend.timing import enter_realtime

log = logging.getLogger(__name__)

ESTOP_PATHS = (b"/estop", b"/api/estop")
MAX_REQUEST_BYTES = 8192
_CORS = (
    b"Access-Control-Allow-Origin: *\r\n"
    b"Access-Control-Allow-Methods: POST, OPTIONS\r\n"
    b"Access-Control-Allow-Private-Network: true\r\n"
    b"Access-Control-Max-Age: 600\r\n"
)


@dataclass
class _Conn:
    sock: socket.socket
    opened_s: float
    buf: bytearray = field(default_factory=bytearray)
    method: bytes | None = None
    path: bytes | None = None
    requested_after_seq: int | None = None  # set once this connection asked for the e-stop
    requested_s: float = 0.0
    headers_done: bool = False


class EStopListener:
    """Serve e-stop requests on ``sock`` (bound, not yet listening) in a daemon thread."""

    def __init__(
        self,
        console: Console,
        sock: socket.socket,
        *,
        max_connections: int = 64,
        io_timeout_s: float = 2.0,
        confirm_timeout_s: float = 0.5,
        clock: Any = time.monotonic,
        realtime_priority: int = 0,
    ) -> None:
        self._console = console
        # SCHED_FIFO for this thread (below the loop's): under host load a request that has
        # arrived is read at once, not after the other processes' time slices
        self.realtime_priority = realtime_priority
        self.realtime_error: str | None = None
        self._sock = sock
        self._max_connections = max_connections
        self._io_timeout_s = io_timeout_s
        self._confirm_timeout_s = confirm_timeout_s
        self._clock = clock
        self._conns: dict[socket.socket, _Conn] = {}  # insertion order: oldest first
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.requests = 0  # e-stops requested through this listener
        self.evicted = 0  # idle connections closed to make room

    @property
    def port(self) -> int:
        return int(self._sock.getsockname()[1])

    def start(self) -> None:
        self._sock.listen(128)
        self._sock.setblocking(False)
        self._thread = threading.Thread(target=self._serve, name="estop-listener", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for sock in list(self._conns):
            self._close(sock)
        self._sock.close()

    # ------------------------------------------------------------------ the thread
    def _serve(self) -> None:
        self.realtime_error = enter_realtime(self.realtime_priority, "e-stop listener")
        sel = selectors.DefaultSelector()
        sel.register(self._sock, selectors.EVENT_READ)
        try:
            while not self._stop.is_set():
                pending = any(c.requested_after_seq is not None for c in self._conns.values())
                for key, _ in sel.select(timeout=0.001 if pending else 0.2):
                    if key.fileobj is self._sock:
                        self._accept(sel)
                    else:
                        assert isinstance(key.fileobj, socket.socket)
                        self._read(sel, key.fileobj)
                self._answer_confirmed(sel)
                self._expire(sel)
        except Exception:  # never die silently: the operator relies on this path
            log.exception("e-stop listener failed")
        finally:
            sel.close()

    def _accept(self, sel: selectors.BaseSelector) -> None:
        while True:
            try:
                sock, _ = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # out of file descriptors: drop the oldest idle and go on
                log.warning("e-stop listener accept failed: %s", exc)
                if not self._evict_oldest_idle(sel):
                    return
                continue
            if len(self._conns) >= self._max_connections and not self._evict_oldest_idle(sel):
                sock.close()
                continue
            sock.setblocking(False)
            self._conns[sock] = _Conn(sock, self._clock())
            sel.register(sock, selectors.EVENT_READ)

    def _evict_oldest_idle(self, sel: selectors.BaseSelector) -> bool:
        for sock, conn in self._conns.items():
            if conn.requested_after_seq is None:
                self._close(sock, sel)
                self.evicted += 1
                return True
        return False

    def _read(self, sel: selectors.BaseSelector, sock: socket.socket) -> None:
        conn = self._conns.get(sock)
        if conn is None:
            return
        try:
            data = sock.recv(4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            if conn.requested_after_seq is None:
                self._close(sock, sel)
            else:  # asked and went away: the e-stop stands, nobody to answer
                conn.headers_done = True
            return
        if conn.headers_done:
            return  # a body or pipelined bytes: ignored, the answer closes the connection
        conn.buf += data
        if conn.method is None and b"\r\n" in conn.buf:
            line = bytes(conn.buf.split(b"\r\n", 1)[0])
            parts = line.split()
            conn.method = parts[0] if parts else b""
            conn.path = parts[1].split(b"?", 1)[0] if len(parts) > 1 else b""
            if conn.method == b"POST" and conn.path in ESTOP_PATHS:
                self._request(conn)  # now, not after the headers: nothing delays the stop
        if b"\r\n\r\n" in conn.buf:
            conn.headers_done = True
            if conn.requested_after_seq is None:
                self._answer_other(sel, conn)
        elif len(conn.buf) > MAX_REQUEST_BYTES:
            if conn.requested_after_seq is None:
                self._respond(sel, conn, 431, {"code": "headers_too_large", "message": "no"})
            else:
                conn.headers_done = True

    def _request(self, conn: _Conn) -> None:
        runtime = self._console.runtime
        conn.requested_after_seq = runtime.status.seq
        conn.requested_s = self._clock()
        self._console.estop()
        self.requests += 1

    def _answer_other(self, sel: selectors.BaseSelector, conn: _Conn) -> None:
        if conn.method == b"OPTIONS":
            self._respond(sel, conn, 204, None)
        elif conn.path in ESTOP_PATHS:
            self._respond(
                sel,
                conn,
                405,
                {"code": "method_not_allowed", "message": "POST to e-stop"},
                extra=b"Allow: POST, OPTIONS\r\n",
            )
        else:
            self._respond(
                sel, conn, 404, {"code": "not_found", "message": "this port only takes POST /estop"}
            )

    def _answer_confirmed(self, sel: selectors.BaseSelector) -> None:
        runtime = self._console.runtime
        status = runtime.status
        now = self._clock()
        for conn in list(self._conns.values()):
            after = conn.requested_after_seq
            if after is None:
                continue
            if status.mode is Mode.ESTOP and status.seq > after:
                estop_seq = _first_estop_seq(self._console, after)
                self._respond(
                    sel,
                    conn,
                    200,
                    {
                        "ok": True,
                        "mode": "ESTOP",
                        "message": "emergency stop: motor command zero, ConsoleEStop sent",
                        "requested_after_seq": after,
                        "estop_seq": estop_seq,
                        "ticks_to_estop": None if estop_seq is None else estop_seq - after,
                    },
                )
            elif now - conn.requested_s > self._confirm_timeout_s:
                self._respond(
                    sel,
                    conn,
                    503,
                    {
                        "ok": False,
                        "code": "loop_not_responding",
                        "message": "e-stop requested (latched for the next tick) but the loop "
                        "has not confirmed it",
                        "requested_after_seq": after,
                    },
                )

    def _expire(self, sel: selectors.BaseSelector) -> None:
        limit = self._clock() - self._io_timeout_s
        for sock, conn in list(self._conns.items()):
            if conn.opened_s >= limit:
                break  # oldest first: the rest are younger
            if conn.requested_after_seq is None:
                self._close(sock, sel)

    def _respond(
        self,
        sel: selectors.BaseSelector,
        conn: _Conn,
        status: int,
        body: dict[str, Any] | None,
        extra: bytes = b"",
    ) -> None:
        reason = {200: b"OK", 204: b"No Content", 404: b"Not Found", 405: b"Method Not Allowed"}
        payload = b"" if body is None else json.dumps(body).encode()
        head = (
            b"HTTP/1.1 %d %s\r\n" % (status, reason.get(status, b"Error"))
            + _CORS
            + extra
            + b"Cache-Control: no-store\r\nConnection: close\r\n"
            + (b"Content-Type: application/json\r\n" if body is not None else b"")
            + b"Content-Length: %d\r\n\r\n" % len(payload)
        )
        try:
            conn.sock.send(head + payload)  # small: fits the socket buffer in one send
            conn.sock.shutdown(socket.SHUT_WR)
            for _ in range(16):  # unread bytes would turn the close into a reset
                if not conn.sock.recv(65536):
                    break
        except OSError:
            pass
        self._close(conn.sock, sel)

    def _close(self, sock: socket.socket, sel: selectors.BaseSelector | None = None) -> None:
        self._conns.pop(sock, None)
        if sel is not None:
            with contextlib.suppress(KeyError, ValueError):
                sel.unregister(sock)
        with contextlib.suppress(OSError):
            sock.close()


def _first_estop_seq(console: Console, after_seq: int) -> int | None:
    """The seq of the first ESTOP tick after ``after_seq`` (from the telemetry ring)."""
    read = console.runtime.ring.read_since(after_seq, 64)
    for sample in read.samples:
        if sample.mode == Mode.ESTOP.value:
            return int(sample.seq)
    return None
