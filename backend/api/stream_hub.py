"""The live stream's broadcaster: one reader of the ring for every ``/api/stream`` client.

Each batch (every ``period_s``) is read from the ring once, each sample is encoded to JSON
once, and one message per distinct decimation is built and handed to every client of that
decimation; a status message is built once per distinct request host. So N clients cost N
queue puts and N socket writes, not N encodings: 200 dashboards do not starve the event loop
(and with it the e-stop route) the way per-client encoding did.

Every client has a bounded queue (``queue_batches`` messages); a client that falls that far
behind is dropped (closed with 1013 "try again later"; the dashboard reconnects with ``since``
and is told the ``gap``). The number of clients is capped (``max_clients``): the next one is
refused before the WebSocket is accepted.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from starlette.websockets import WebSocket

from backend.control.events import EventLog
from backend.control.ring import SampleRing
from backend.control.telemetry import TelemetrySample

log = logging.getLogger(__name__)

STREAM_PERIOD_S = 0.04  # 25 batches a second
STATUS_EVERY = 12  # a status message every ~0.5 s
QUEUE_BATCHES = 50  # ~2 s of messages: a client further behind is dropped
CATCHUP_LIMIT = 5000  # samples sent to a client that connects with ``since``
EVENTS_AT_CONNECT = 200  # the newest events a new client gets first (markers on its plots)
_COMPACT: dict[str, Any] = {"separators": (",", ":")}


@dataclass(eq=False)
class StreamClient:
    ws: WebSocket
    decimation: int
    host: str | None
    queue: asyncio.Queue[str | None] = field(default_factory=lambda: asyncio.Queue(QUEUE_BATCHES))
    dropped: bool = False


def _events_message(events: list[Any]) -> str:
    return json.dumps({"type": "events", "events": [e.as_dict() for e in events]}, **_COMPACT)


def _samples_message(fragments: list[str], gap: int, head_seq: int) -> str:
    body = ",".join(fragments)
    return f'{{"type":"samples","samples":[{body}],"gap":{gap},"head_seq":{head_seq}}}'


class StreamHub:
    """Owned by the app; runs in its event loop (no locks: one thread touches it)."""

    def __init__(
        self,
        ring: SampleRing[TelemetrySample],
        status_view: Callable[[str | None], dict[str, Any]],
        *,
        max_clients: int,
        period_s: float = STREAM_PERIOD_S,
        status_every: int = STATUS_EVERY,
        events: EventLog | None = None,
        autostart: bool = True,
    ) -> None:
        self._ring = ring
        self._events = events
        self._last_event_seq = events.head_seq if events is not None else -1
        self._status_view = status_view
        self.max_clients = max_clients
        self.period_s = period_s
        self.status_every = status_every
        self.clients: set[StreamClient] = set()
        self.dropped_slow = 0
        self.refused_full = 0
        self.batches = 0
        self._last_seq = ring.head_seq
        self._task: asyncio.Task[None] | None = None
        self._autostart = autostart  # False: the caller runs publish_once (tests)

    # ------------------------------------------------------------------ clients
    def join(self, ws: WebSocket, decimation: int, since: int | None) -> StreamClient | None:
        """A new client (its first messages queued), or None when the hub is full."""
        if len(self.clients) >= self.max_clients:
            self.refused_full += 1
            return None
        if not self.clients:
            self._last_seq = self._ring.head_seq  # nobody listened: start from now
        client = StreamClient(ws, decimation, ws.url.hostname)
        client.queue.put_nowait(self._status_message(client.host))
        if self._events is not None:
            # the newest events up to where the broadcast stands; later ones come with it
            recent = [
                e
                for e in self._events.since(-1, EVENTS_AT_CONNECT)
                if e.seq <= self._last_event_seq
            ]
            if recent:
                client.queue.put_nowait(_events_message(recent))
        if since is not None and since < self._last_seq:
            # catch up to where the broadcast stands, encoded for this client alone
            read = self._ring.read_since(since, CATCHUP_LIMIT)
            frags = [
                json.dumps(s.as_dict(), **_COMPACT)
                for s in read.samples
                if s.seq <= self._last_seq and s.seq % decimation == 0
            ]
            if frags or read.gap:
                client.queue.put_nowait(_samples_message(frags, read.gap, self._last_seq))
        self.clients.add(client)
        if self._autostart and (self._task is None or self._task.done()):
            self._task = asyncio.get_running_loop().create_task(self._run(), name="stream-hub")
        return client

    async def serve(self, client: StreamClient) -> None:
        """Send the client's queue until it goes away or is dropped."""
        try:
            while True:
                message = await client.queue.get()
                if message is None:
                    break
                await client.ws.send_text(message)
        except Exception:  # the client went away (disconnect, reset, closed transport)
            pass
        finally:
            self.clients.discard(client)
        if client.dropped:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(client.ws.close(code=1013, reason="too slow"), 1.0)

    def _drop(self, client: StreamClient) -> None:
        client.dropped = True
        self.dropped_slow += 1
        self.clients.discard(client)
        while not client.queue.empty():
            client.queue.get_nowait()
        client.queue.put_nowait(None)

    # ------------------------------------------------------------------ the broadcast
    async def _run(self) -> None:
        while self.clients:
            try:
                self.publish_once()
            except Exception:  # a bad batch must not end the stream for everyone
                log.exception("stream batch failed")
            await asyncio.sleep(self.period_s)

    def publish_once(self) -> None:
        """Read what is new in the ring and queue it (and, every ``status_every`` batches,
        the status) for every client: each encoding done once."""
        messages: dict[Any, str | None] = {}
        read = self._ring.read_since(self._last_seq, CATCHUP_LIMIT)
        if read.samples:
            self._last_seq = read.samples[-1].seq
            frags = [(s.seq, json.dumps(s.as_dict(), **_COMPACT)) for s in read.samples]
            for d in {c.decimation for c in self.clients}:
                picked = [f for seq, f in frags if seq % d == 0]
                messages[d] = (
                    _samples_message(picked, read.gap, read.head_seq)
                    if picked or read.gap
                    else None
                )
        events_message = None
        if self._events is not None:
            new_events = self._events.since(self._last_event_seq)
            if new_events:
                self._last_event_seq = new_events[-1].seq
                events_message = _events_message(new_events)
        with_status = self.batches % self.status_every == 0
        statuses = (
            {h: self._status_message(h) for h in {c.host for c in self.clients}}
            if with_status
            else {}
        )
        self.batches += 1
        for client in list(self.clients):
            try:
                if events_message is not None:
                    client.queue.put_nowait(events_message)
                samples = messages.get(client.decimation)
                if samples is not None:
                    client.queue.put_nowait(samples)
                if with_status:
                    client.queue.put_nowait(statuses[client.host])
            except asyncio.QueueFull:
                self._drop(client)

    def _status_message(self, host: str | None) -> str:
        return json.dumps({"type": "status", **self._status_view(host)}, **_COMPACT)

    async def close(self) -> None:
        for client in list(self.clients):
            self.clients.discard(client)
            while not client.queue.empty():
                client.queue.get_nowait()
            client.queue.put_nowait(None)
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task
