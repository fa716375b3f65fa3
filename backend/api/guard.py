"""The request guard: a pure ASGI middleware that decides about a request from its headers,
before any body is read or any route runs.

In order:

1. ``POST /api/estop`` is taken at once (``Console.estop()`` sets the flag the loop reads at its
   next tick): no token, no Host or Origin check, no body read. Stopping is always allowed.
2. ``Host`` must be the bound host, ``localhost``, ``127.0.0.1``/``::1`` or one of
   ``server.allowed_hosts`` (DNS rebinding): else 400 ``bad_host``.
3. WebSocket upgrades: an ``Origin`` must be this console's own (or in ``server.cors_origins``):
   else refused (HTTP 403 from the server).
4. State changes (every method but GET/HEAD/OPTIONS): a browser's request (it carries ``Origin``
   or ``Sec-Fetch-Site``) must be same-origin (403 ``cross_site``) and say it is the console's
   own call: ``Content-Type: application/json`` or ``X-Countersteer-Request: 1`` (415); any
   other body type is refused from anyone (415: a form or ``text/plain`` is what a cross-site
   page can send without asking). Then the bearer token (401), compared as bytes.
5. Bodies: ``Content-Length`` over ``server.max_body_bytes`` is refused (413) unread; a body is
   read whole, capped (413) and within ``server.body_timeout_s`` (408), before the route sees it.

Every response carries ``frame-ancestors 'none'``, ``X-Frame-Options: DENY``, ``nosniff`` and
``Cross-Origin-Resource-Policy: same-origin``.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import time
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

from backend.console import Console
from backend.errors import CountersteerError

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

ESTOP_PATH = "/api/estop"
ARRIVED_NS_KEY = "countersteer.arrived_ns"  # scope key: time.monotonic_ns() at the guard
HEARTBEAT_PATH = "/api/operator/heartbeat"
CUSTOM_HEADER = b"x-countersteer-request"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
SECURITY_HEADERS = (
    (b"content-security-policy", b"frame-ancestors 'none'"),
    (b"x-frame-options", b"DENY"),
    (b"x-content-type-options", b"nosniff"),
    (b"cross-origin-resource-policy", b"same-origin"),
    (b"referrer-policy", b"no-referrer"),
)
_WILDCARD_BINDS = ("0.0.0.0", "::", "")


class Refusal(CountersteerError):  # noqa: N818 - a refusal, not an error of ours
    """A request refused from its headers (answered by the guard, in the error contract)."""

    def __init__(self, status: int, code: str, message: str) -> None:
        super().__init__(code, message, status)


def host_name(host_header: str) -> str:
    """``127.0.0.1:8000`` → ``127.0.0.1``; ``[::1]:8000`` → ``::1``; lower case."""
    h = host_header.strip().lower()
    if h.startswith("["):
        return h[1:].split("]", 1)[0]
    return h.rsplit(":", 1)[0] if h.count(":") == 1 else h


class RequestGuard:
    def __init__(
        self, app: ASGIApp, console: Console, refused: dict[str, int] | None = None
    ) -> None:
        self.app = app
        self.console = console
        s = console.settings.server
        hosts = {"localhost", "127.0.0.1", "::1", *(h.lower() for h in s.allowed_hosts)}
        if s.host not in _WILDCARD_BINDS:
            hosts.add(s.host.lower())
        self.allowed_hosts = frozenset(hosts)
        self.cors_origins = frozenset(o.rstrip("/").lower() for o in s.cors_origins)
        self.token = None if s.token is None else s.token.encode("utf-8")
        self.max_body_bytes = s.max_body_bytes
        self.body_timeout_s = s.body_timeout_s
        self.refused: dict[str, int] = {} if refused is None else refused  # by code

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        # when the event loop took the request up (the operator lease measures its own wait)
        scope[ARRIVED_NS_KEY] = time.monotonic_ns()
        send = _with_security_headers(send) if kind == "http" else send
        headers = _headers(scope)
        try:
            if kind == "http" and scope["method"] == "POST" and scope["path"] == ESTOP_PATH:
                self.console.estop()
                await _json(
                    send,
                    200,
                    {"ok": True, "mode": "ESTOP", "message": "emergency stop requested"},
                )
                return
            host = headers.get(b"host", b"").decode("latin-1")
            if host_name(host) not in self.allowed_hosts:
                raise Refusal(
                    400,
                    "bad_host",
                    f"Host {host!r} is not served here (add it to server.allowed_hosts)",
                )
            if kind == "websocket":
                self._check_origin(scope, headers, host)
                await self.app(scope, receive, send)
                return
            if scope["method"] in SAFE_METHODS:
                await self._pass_body(scope, receive, send, headers, reads_body=False)
                return
            self._check_state_change(scope, headers, host)
            if scope["path"] == HEARTBEAT_PATH and scope["method"] == "POST":
                # authorized: a live operator lease dates from now, not from when the body
                # and the route get their turn on a loaded host (OperatorLease.extend)
                self.console.operator.extend(scope[ARRIVED_NS_KEY])
            await self._pass_body(scope, receive, send, headers, reads_body=True)
        except Refusal as r:
            self.refused[r.code] = self.refused.get(r.code, 0) + 1
            if kind == "websocket":
                await send({"type": "websocket.close", "code": 1008, "reason": r.code})
            else:
                # a refused body is never read: the connection goes, not its bytes through h11
                close = r.status in (400, 408, 413) or _declares_body(headers)
                await _json(send, r.status, {"code": r.code, "message": str(r)}, close=close)

    # ------------------------------------------------------------------ checks
    def _same_origin(self, scope: Scope, origin: str, host: str) -> bool:
        scheme = {"ws": "http", "wss": "https"}.get(scope["scheme"], scope["scheme"])
        o = origin.rstrip("/").lower()
        return o == f"{scheme}://{host.lower()}" or o in self.cors_origins

    def _check_origin(self, scope: Scope, headers: dict[bytes, bytes], host: str) -> None:
        origin = headers.get(b"origin")
        if origin is not None and not self._same_origin(scope, origin.decode("latin-1"), host):
            raise Refusal(403, "cross_site", "cross-origin WebSocket refused")

    def _check_state_change(self, scope: Scope, headers: dict[bytes, bytes], host: str) -> None:
        origin = headers.get(b"origin")
        site = headers.get(b"sec-fetch-site")
        if origin is not None and not self._same_origin(scope, origin.decode("latin-1"), host):
            raise Refusal(403, "cross_site", "cross-site request refused")
        listed = origin is not None and origin.decode("latin-1").rstrip("/").lower() in (
            self.cors_origins
        )
        if site is not None and site not in (b"same-origin", b"none") and not listed:
            raise Refusal(403, "cross_site", f"cross-site request refused ({site.decode()})")
        ctype = headers.get(b"content-type", b"").split(b";", 1)[0].strip().lower()
        has_body = _declares_body(headers)
        if ctype and ctype != b"application/json":
            raise Refusal(415, "json_required", "state changes take application/json bodies")
        if has_body and not ctype:
            raise Refusal(415, "json_required", "a body needs Content-Type: application/json")
        browser = origin is not None or site is not None
        if browser and not ctype and headers.get(CUSTOM_HEADER) != b"1":
            raise Refusal(
                415,
                "json_required",
                "a browser's state change needs Content-Type: application/json or "
                "X-Countersteer-Request: 1",
            )
        if self.token is not None:
            scheme, _, value = headers.get(b"authorization", b"").partition(b" ")
            if scheme.lower() != b"bearer" or not hmac.compare_digest(value.strip(), self.token):
                raise Refusal(401, "unauthorized", "missing or wrong bearer token")

    # ------------------------------------------------------------------ bodies
    async def _pass_body(
        self,
        scope: Scope,
        receive: Receive,
        send: Send,
        headers: dict[bytes, bytes],
        *,
        reads_body: bool,
    ) -> None:
        length = headers.get(b"content-length")
        if length is not None:
            try:
                n = int(length)
            except ValueError:
                raise Refusal(400, "bad_request", "Content-Length is not a number") from None
            if n > self.max_body_bytes:
                raise Refusal(
                    413, "body_too_large", f"bodies are limited to {self.max_body_bytes} bytes"
                )
        chunked = b"transfer-encoding" in headers
        if not (reads_body or chunked) or (length in (None, b"0") and not chunked):
            await self.app(scope, receive, send)
            return
        body = await self._read_body(receive)
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _read_body(self, receive: Receive) -> bytes:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.body_timeout_s
        chunks: list[bytes] = []
        size = 0
        while True:
            try:
                message = await asyncio.wait_for(receive(), timeout=deadline - loop.time())
            except TimeoutError:
                raise Refusal(
                    408, "body_timeout", f"the body took longer than {self.body_timeout_s:g} s"
                ) from None
            if message["type"] == "http.disconnect":
                raise Refusal(400, "bad_request", "the client went away")
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_body_bytes:
                raise Refusal(
                    413, "body_too_large", f"bodies are limited to {self.max_body_bytes} bytes"
                )
            chunks.append(chunk)
            if not message.get("more_body", False):
                return b"".join(chunks)


def _declares_body(headers: dict[bytes, bytes]) -> bool:
    return b"transfer-encoding" in headers or headers.get(b"content-length", b"0") not in (
        b"0",
        b"",
    )


def _headers(scope: Scope) -> dict[bytes, bytes]:
    out: dict[bytes, bytes] = {}
    for k, v in scope.get("headers", ()):
        out.setdefault(k.lower(), v)  # the first of a repeated header
    return out


def _with_security_headers(send: Send) -> Send:
    async def wrapped(message: Message) -> None:
        if message["type"] == "http.response.start":
            have = {k.lower() for k, _ in message.get("headers", ())}
            extra = [(k, v) for k, v in SECURITY_HEADERS if k not in have]
            message["headers"] = [*message.get("headers", ()), *extra]
        await send(message)

    return wrapped


async def _json(send: Send, status: int, body: dict[str, Any], close: bool = False) -> None:
    payload = json.dumps(body).encode()
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(payload)).encode()),
        (b"cache-control", b"no-store"),
    ]
    if close:
        headers.append((b"connection", b"close"))
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": payload})
