"""Loads against a served console, and the e-stop probe, for bench_safety.py and the safety
tests (tests/test_safety_server.py runs them at reduced scale).

Every load has ``start()`` (returns once the load is established, bounded), ``stop()`` and
``stats()``; all of them speak only to 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import contextlib
import http.client
import json
import multiprocessing
import resource
import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlsplit


def wait_until(
    predicate: Callable[[], Any], timeout_s: float, what: str, poll_s: float = 0.02
) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what}: not within {timeout_s} s")
        time.sleep(poll_s)


def raise_own_fd_limit() -> int:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < hard:
        resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    return resource.getrlimit(resource.RLIMIT_NOFILE)[0]


# ---------------------------------------------------------------------- the e-stop probe
@dataclass
class EStopResult:
    ok: bool
    round_trip_s: float
    ticks_to_estop: int | None
    status: int
    body: dict[str, Any]


def estop_once(estop_url: str, timeout_s: float = 5.0) -> EStopResult:
    """POST the e-stop listener; the round trip is from before the connect to the last byte."""
    u = urlsplit(estop_url)
    t0 = time.perf_counter()
    try:
        conn = http.client.HTTPConnection(u.hostname, u.port, timeout=timeout_s)
        conn.request("POST", u.path or "/estop")
        r = conn.getresponse()
        raw = r.read()
        status = r.status
        conn.close()
    except OSError as exc:
        return EStopResult(False, time.perf_counter() - t0, None, 0, {"error": repr(exc)})
    rtt = time.perf_counter() - t0
    try:
        body = json.loads(raw)
    except ValueError:
        body = {}
    return EStopResult(status == 200, rtt, body.get("ticks_to_estop"), status, body)


def _probe_worker(conn: Any) -> None:
    """The probe process: one e-stop per URL received, its result sent back."""
    while True:
        url = conn.recv()
        if url is None:
            return
        conn.send(estop_once(url))


class EStopProbe:
    """:func:`estop_once` from a process of its own: the loads' generators (200 WebSocket
    readers, 32 REST threads) share this process's GIL, and a probe waiting for it would time
    them, not the console."""

    def __init__(self) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_probe_worker, args=(child,), daemon=True)
        self._proc.start()

    def estop(self, estop_url: str, timeout_s: float = 10.0) -> EStopResult:
        self._conn.send(estop_url)
        if not self._conn.poll(timeout_s):
            return EStopResult(False, timeout_s, None, 0, {"error": "probe process silent"})
        result: EStopResult = self._conn.recv()
        return result

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._conn.send(None)
        self._proc.join(5)
        if self._proc.is_alive():
            self._proc.kill()


# ---------------------------------------------------------------------- stream clients
class StreamClients:
    """``n`` WebSocket clients on /api/stream, each reading everything (one asyncio thread)."""

    def __init__(self, base_url: str, n: int, decimation: int = 1) -> None:
        u = urlsplit(base_url)
        self.url = f"ws://{u.netloc}/api/stream?decimation={decimation}"
        self.origin = f"http://{u.netloc}"
        self.n = n
        self.connected = 0
        self.refused = 0
        self.messages = 0
        self.receiving: set[int] = set()
        self._stop: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread = threading.Thread(target=self._run, name="stream-clients", daemon=True)

    def _run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        tasks = [asyncio.create_task(self._client(i)) for i in range(self.n)]
        await self._stop.wait()
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    async def _client(self, i: int) -> None:
        import websockets

        try:
            async with websockets.connect(
                self.url, origin=self.origin, max_size=None, open_timeout=30
            ) as ws:
                self.connected += 1
                async for _ in ws:
                    self.messages += 1
                    self.receiving.add(i)
        except asyncio.CancelledError:
            raise
        except Exception:
            self.refused += 1

    def start(self, timeout_s: float = 60.0) -> None:
        self._thread.start()
        wait_until(
            lambda: len(self.receiving) + self.refused >= self.n,
            timeout_s,
            f"{self.n} stream clients connected",
        )

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10)

    def stats(self) -> dict[str, Any]:
        return {
            "clients": self.n,
            "receiving": len(self.receiving),
            "refused_or_dropped": self.refused,
            "messages": self.messages,
        }


# ---------------------------------------------------------------------- half-open connections
def _half_open_worker(
    host: str, port: int, n: int, ready: Any, stop: Any, counts: Any, trickle_s: float
) -> None:
    """Hold ``n`` connections that never finish their headers; once a second, reopen those
    the server closed (what slowloris does: the attack is the held sockets, not a connect
    storm that would only measure how the two processes share the CPU)."""
    raise_own_fd_limit()
    sel = selectors.DefaultSelector()
    partial = b"GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: "

    def open_one() -> None:
        s = socket.socket()
        s.setblocking(False)
        with contextlib.suppress(BlockingIOError):
            s.connect((host, port))
        sel.register(s, selectors.EVENT_READ | selectors.EVENT_WRITE, data="connecting")

    for _ in range(n):
        try:
            open_one()
        except OSError:
            break
    ready.set()
    last_trickle = last_reopen = time.monotonic()
    lost = 0
    while not stop.is_set():
        for key, events in sel.select(timeout=0.2):
            s = key.fileobj
            assert isinstance(s, socket.socket)
            if key.data == "connecting" and events & selectors.EVENT_WRITE:
                try:
                    s.send(partial)
                    sel.modify(s, selectors.EVENT_READ, data="held")
                    counts[0] += 1
                except OSError:
                    sel.unregister(s)
                    s.close()
                    counts[1] += 1
                    lost += 1
                continue
            if events & selectors.EVENT_READ:  # the server closed (or answered)
                with contextlib.suppress(OSError):
                    s.recv(4096)
                sel.unregister(s)
                s.close()
                counts[1] += 1
                lost += 1
        now = time.monotonic()
        if lost and now - last_reopen > 1.0:
            last_reopen = now
            for _ in range(lost):
                with contextlib.suppress(OSError):
                    open_one()
            lost = 0
        if trickle_s and now - last_trickle > trickle_s:  # slowloris: a byte now and then
            last_trickle = now
            for key in list(sel.get_map().values()):
                if key.data == "held":
                    with contextlib.suppress(OSError):
                        key.fileobj.send(b"a")  # type: ignore[union-attr]
    for key in list(sel.get_map().values()):
        key.fileobj.close()  # type: ignore[union-attr]


class HalfOpen:
    """``n`` connections that send part of a request and hold (slowloris), in worker
    processes of ``per_process`` each (a process has a limited number of descriptors)."""

    def __init__(
        self, base_url: str, n: int, per_process: int = 8000, trickle_s: float = 2.0
    ) -> None:
        u = urlsplit(base_url)
        self.host, self.port, self.n = u.hostname or "127.0.0.1", int(u.port or 80), n
        ctx = multiprocessing.get_context("fork")
        self._stop = ctx.Event()
        self._counts = [ctx.Array("l", 2) for _ in range(0, n, per_process)]
        self._ready = [ctx.Event() for _ in self._counts]
        sizes = [min(per_process, n - i) for i in range(0, n, per_process)]
        self._procs = [
            ctx.Process(
                target=_half_open_worker,
                args=(self.host, self.port, size, ready, self._stop, counts, trickle_s),
                daemon=True,
            )
            for size, ready, counts in zip(sizes, self._ready, self._counts, strict=True)
        ]

    def start(self, timeout_s: float = 240.0) -> None:
        for p in self._procs:
            p.start()
        for r in self._ready:
            if not r.wait(timeout_s):
                raise TimeoutError("half-open workers did not start")
        wait_until(lambda: self.stats()["sent_partial"] >= min(self.n, 1000), timeout_s, "held")

    def stop(self) -> None:
        self._stop.set()
        for p in self._procs:
            p.join(10)
            if p.is_alive():
                p.kill()

    def stats(self) -> dict[str, Any]:
        return {
            "connections": self.n,
            "sent_partial": sum(c[0] for c in self._counts),
            "closed_by_server": sum(c[1] for c in self._counts),
        }


# ---------------------------------------------------------------------- REST flood
class RestFlood:
    """``threads`` threads, each as fast as it can: status, gains, telemetry, and a PUT of the
    gains the console already has (a real state-changing request, nothing changes)."""

    def __init__(self, base_url: str, threads: int, token: str | None = None) -> None:
        self.base_url, self.n = base_url, threads
        self.headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.requests = 0
        self.errors = 0
        self.by_status: dict[int, int] = {}
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._threads = [
            threading.Thread(target=self._run, name=f"rest-{i}", daemon=True)
            for i in range(threads)
        ]

    def _run(self) -> None:
        import httpx

        with httpx.Client(base_url=self.base_url, headers=self.headers, timeout=10) as c:
            kp = None
            i = 0
            while not self._stop.is_set():
                i += 1
                try:
                    if i % 4 == 0 and kp is not None:
                        r = c.put("/api/gains", json={"kp": kp})
                    elif i % 4 == 1:
                        r = c.get("/api/gains")
                        if r.status_code == 200:
                            kp = r.json()["kp"]
                    elif i % 4 == 2:
                        r = c.get("/api/telemetry", params={"limit": 100})
                    else:
                        r = c.get("/api/status")
                    with self._lock:
                        self.requests += 1
                        self.by_status[r.status_code] = self.by_status.get(r.status_code, 0) + 1
                except httpx.HTTPError:
                    with self._lock:
                        self.errors += 1

    def start(self, timeout_s: float = 30.0) -> None:
        for t in self._threads:
            t.start()
        wait_until(lambda: self.requests >= 4 * self.n, timeout_s, "REST flood running")

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(15)

    def stats(self) -> dict[str, Any]:
        return {
            "threads": self.n,
            "requests": self.requests,
            "errors": self.errors,
            "by_status": dict(self.by_status),
        }


# ---------------------------------------------------------------------- big bodies
@dataclass
class BigBodies:
    """A ``size``-byte JSON body to PUT /api/gains every ``period_s`` (no token, as an
    attacker would; and with the token when given), sent for as long as the server reads."""

    base_url: str
    size: int = 10 * 1024 * 1024
    period_s: float = 1.0
    token: str | None = None
    sent: int = 0
    answers: dict[str, int] = field(default_factory=dict)
    bytes_accepted: int = 0
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def post_one(self) -> str:
        u = urlsplit(self.base_url)
        body = b'{"kp": ' + b"1" * (self.size - 8) + b"}"
        auth = f"Authorization: Bearer {self.token}\r\n" if self.token else ""
        head = (
            f"PUT /api/gains HTTP/1.1\r\nHost: {u.netloc}\r\nContent-Type: application/json\r\n"
            f"{auth}Content-Length: {len(body)}\r\nConnection: close\r\n\r\n"
        ).encode()
        s = socket.create_connection((u.hostname, u.port), timeout=10)
        answer = "no answer"
        try:
            s.sendall(head)
            view = memoryview(body)
            while view:
                try:
                    n = s.send(view[:65536])
                except (BrokenPipeError, ConnectionResetError):
                    break
                self.bytes_accepted += n
                view = view[n:]
                if len(view) < len(body) - 1024 * 1024:  # a megabyte in and no answer: read
                    s.settimeout(0.0)
                    with contextlib.suppress(BlockingIOError, OSError):
                        if s.recv(1, socket.MSG_PEEK):
                            break
                    s.settimeout(10)
            s.settimeout(10)
            with contextlib.suppress(OSError):
                line = s.recv(4096).split(b"\r\n", 1)[0].decode("latin-1")
                answer = line.split(" ", 2)[1] if line.startswith("HTTP/") else "reset"
        finally:
            s.close()
        self.sent += 1
        self.answers[answer] = self.answers.get(answer, 0) + 1
        return answer

    def _run(self) -> None:
        while not self._stop.is_set():
            t0 = time.monotonic()
            with contextlib.suppress(OSError):
                self.post_one()
            self._stop.wait(max(0.0, self.period_s - (time.monotonic() - t0)))

    def start(self, timeout_s: float = 30.0) -> None:
        self._thread = threading.Thread(target=self._run, name="big-bodies", daemon=True)
        self._thread.start()
        wait_until(lambda: self.sent >= 1, timeout_s, "first big body")

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(30)

    def stats(self) -> dict[str, Any]:
        return {
            "size_bytes": self.size,
            "sent": self.sent,
            "answers": dict(self.answers),
            "bytes_the_server_took": self.bytes_accepted,
        }
