"""Recent samples from the ring, and the live stream."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, WebSocket
from fastapi.responses import JSONResponse

from backend.api import schemas as sc
from backend.api.deps import ConsoleDep
from backend.api.stream_hub import StreamHub

router = APIRouter(tags=["telemetry"])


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
async def stream(ws: WebSocket, decimation: int = 1, since: int | None = None) -> None:
    """Push samples (every ``decimation``-th seq) with their sequence numbers, status, and
    events (the newest ones at connect, then each new one).

    One broadcast for all clients (``StreamHub``); a client that falls ~2 s behind is closed
    with 1013, and past ``server.max_stream_clients`` a new one is refused."""
    if decimation < 1 or decimation > 1000:
        await ws.close(code=1008, reason="decimation must be within 1..1000")
        return
    hub: StreamHub = ws.app.state.stream_hub
    if len(hub.clients) >= hub.max_clients:
        hub.refused_full += 1
        await ws.close(code=1013, reason="too many stream clients")
        return
    await ws.accept()
    client = hub.join(ws, decimation, since)
    if client is None:
        await ws.close(code=1013, reason="too many stream clients")
        return
    await hub.serve(client)
