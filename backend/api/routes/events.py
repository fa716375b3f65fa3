"""The event log: faults, e-stops, arm/disarm, changes, runs and recordings, in order."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query

from backend.api import schemas as sc
from backend.api.deps import ConsoleDep

router = APIRouter(tags=["events"])


@router.get("/api/events", response_model=sc.Events, responses=sc.error_responses(422))
def events(
    console: ConsoleDep,
    since: Annotated[int, Query(ge=-1, description="return events with seq > since")] = -1,
    limit: Annotated[int, Query(ge=1, le=2000, description="at most this many, newest")] = 500,
) -> dict[str, Any]:
    """Events after a sequence number (control time, kind, one line of text, details)."""
    log = console.events
    return {
        "events": [e.as_dict() for e in log.since(since, limit)],
        "head_seq": log.head_seq,
        "write_errors": log.write_errors,
        "last_write_error": log.last_write_error,
    }
