"""The 3D view: a recording replayed in it at the dashboard's scrubber time, or the live view."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from pydantic import Field

from backend.api import schemas as sc
from backend.api.deps import AUTH, ConsoleDep

router = APIRouter(tags=["viewer"])


class ReplayBody(sc.Body):
    recording_id: str = Field(
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$",
        description="a recording of GET /api/recordings",
        examples=["run-20261217-211500"],
    )
    time_s: float = Field(
        ge=-1e9,
        le=1e9,
        description="the recording's time_s to show: its last row at or before it",
        examples=[12.5],
    )


class ReplayView(sc.View):
    """The row the 3D view draws (its publisher draws it on its next frame, ~30 Hz)."""

    recording_id: str
    row: int = Field(description="0-based data row of the recording")
    rows: int
    time_s: float = Field(description="that row's time_s")
    seq: int
    sample: dict[str, Any] = Field(description="the row as a telemetry sample (GET /api/telemetry)")


class ViewerView(sc.View):
    running: bool = Field(description="the 3D view is served (not --no-viewer)")
    replay: ReplayView | None = Field(description="the recording shown; null: live telemetry")
    frames_published: int
    last_seq: int | None = Field(description="seq of the last sample drawn (live or replayed)")


@router.get("/api/viewer", response_model=ViewerView)
def viewer(console: ConsoleDep) -> dict[str, Any]:
    """What the 3D view shows: the live telemetry or a recording's row."""
    frame = console.viewer_replay.frame()
    stats = console.viewer.stats() if console.viewer is not None else None
    return {
        "running": console.viewer is not None,
        "replay": frame.as_dict() if frame is not None else None,
        "frames_published": stats.frames_published if stats else 0,
        "last_seq": stats.last_seq if stats else None,
    }


@router.put(
    "/api/viewer/replay",
    response_model=ReplayView,
    dependencies=AUTH,
    responses=sc.error_responses(401, 404, 409, 422),
)
def show_replay(console: ConsoleDep, body: ReplayBody) -> dict[str, Any]:
    """Show a recording's row at ``time_s`` in the 3D view instead of the live telemetry
    (the dashboard's scrubber); DELETE goes back to live."""
    return console.show_recording_in_viewer(body.recording_id, body.time_s)


@router.delete(
    "/api/viewer/replay",
    response_model=sc.Ok,
    dependencies=AUTH,
    responses=sc.error_responses(401),
)
def close_replay(console: ConsoleDep) -> dict[str, Any]:
    """The 3D view back to the live telemetry (nothing replayed: nothing changes)."""
    console.close_viewer_replay()
    return {"ok": True}
