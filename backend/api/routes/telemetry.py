"""Recent samples from the ring, and the live stream."""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, Query, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse

from backend.api import schemas as sc
from backend.api.deps import ConsoleDep
from backend.api.views import status_dict

router = APIRouter(tags=["telemetry"])

STREAM_PERIOD_S = 0.04  # 25 batches a second
STATUS_EVERY = 12  # a status message every ~0.5 s on the stream
EVENTS_AT_CONNECT = 200  # the newest events a new client gets first (markers on its plots)


@router.get("/api/telemetry", response_model=sc.Telemetry, responses=sc.error_responses(422))
def telemetry(
    console: ConsoleDep,
    since: Annotated[int, Query(ge=-1, description="return samples with seq > since")] = -1,
    limit: Annotated[int, Query(ge=1, le=10000)] = 1000,
) -> JSONResponse:
    """Samples after a sequence number, from the ring; ``gap`` counts samples already gone."""
    read = console.runtime.ring.read_since(since, limit)
    # returned as is (documented by the model, not validated through it: up to 10 000 samples)
    return JSONResponse(
        {
            "samples": [s.as_dict() for s in read.samples],
            "gap": read.gap,
            "head_seq": read.head_seq,
            "oldest_seq": read.oldest_seq,
        }
    )


@router.websocket("/api/stream")
async def stream(
    ws: WebSocket, console: ConsoleDep, decimation: int = 1, since: int | None = None
) -> None:
    """Push samples (every ``decimation``-th seq) with their sequence numbers, status, and
    events (the newest ones at connect, then each new one)."""
    if decimation < 1 or decimation > 1000:
        await ws.close(code=1008, reason="decimation must be within 1..1000")
        return
    await ws.accept()
    state = ws.app.state
    state.stream_clients += 1
    ring = console.runtime.ring
    last = ring.head_seq if since is None else since
    events = console.events
    last_event = -1
    n = 0
    try:
        while True:
            new_events = events.since(last_event, None if n else EVENTS_AT_CONNECT)
            if new_events:
                last_event = new_events[-1].seq
                await ws.send_json({"type": "events", "events": [e.as_dict() for e in new_events]})
            read = ring.read_since(last, 5000)
            if read.samples:
                last = read.samples[-1].seq
                out = [s.as_dict() for s in read.samples if s.seq % decimation == 0]
                if out or read.gap:
                    await ws.send_json(
                        {
                            "type": "samples",
                            "samples": out,
                            "gap": read.gap,
                            "head_seq": read.head_seq,
                        }
                    )
            if n % STATUS_EVERY == 0:
                await ws.send_json({"type": "status", **status_dict(console, ws.url.hostname)})
            n += 1
            await asyncio.sleep(STREAM_PERIOD_S)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        state.stream_clients -= 1
