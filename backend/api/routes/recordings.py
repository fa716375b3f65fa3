"""Recordings of every telemetry sample (RUN.csv + its JSON sidecar)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from fastapi.responses import FileResponse

from backend.api import schemas as sc
from backend.api.deps import AUTH, ConsoleDep

router = APIRouter(tags=["recordings"])


@router.get("/api/recordings", response_model=sc.RecordingList)
def recordings(console: ConsoleDep) -> dict[str, Any]:
    """Recordings in the data directory, newest last."""
    return {"recordings": [r.as_dict() for r in console.recorder.list()]}


@router.post(
    "/api/recordings/start",
    response_model=sc.Recording,
    dependencies=AUTH,
    responses=sc.error_responses(401, 409, 422, 507),
)
def start_recording(console: ConsoleDep, body: sc.RecordingStart | None = None) -> dict[str, Any]:
    """Start recording every telemetry sample to RUN.csv + RUN.json."""
    info = console.recorder.start(name=body.name if body else None)
    console.events.append(
        "recording_start",
        f"recording {info.recording_id} started",
        console.runtime.status.time_s,
        recording_id=info.recording_id,
    )
    return info.as_dict()


@router.post(
    "/api/recordings/stop",
    response_model=sc.Recording,
    dependencies=AUTH,
    responses=sc.error_responses(401, 409, 507),
)
def stop_recording(console: ConsoleDep) -> dict[str, Any]:
    """Stop the active recording; every sample up to now is on disk when this returns."""
    info = console.recorder.stop()
    console.events.append(
        "recording_stop",
        f"recording {info.recording_id} stopped: {info.rows} rows",
        console.runtime.status.time_s,
        recording_id=info.recording_id,
    )
    return info.as_dict()


@router.get(
    "/api/recordings/{recording_id}/run.csv",
    response_class=FileResponse,
    responses={
        200: {"content": {"text/csv": {"schema": {"type": "string"}}}},
        **sc.error_responses(404),
    },
)
def download_csv(console: ConsoleDep, recording_id: str) -> FileResponse:
    """The recording in the RUN.csv interchange format."""
    info = console.recorder.get(recording_id)
    return FileResponse(info.csv_path, media_type="text/csv", filename=f"{recording_id}.csv")


@router.get(
    "/api/recordings/{recording_id}/sidecar.json",
    response_class=FileResponse,
    responses={
        200: {"content": {"application/json": {"schema": {"type": "object"}}}},
        **sc.error_responses(404),
    },
)
def download_sidecar(console: ConsoleDep, recording_id: str) -> FileResponse:
    """The recording's JSON sidecar (config, rig constants, parameters, version)."""
    info = console.recorder.get(recording_id)
    return FileResponse(
        info.sidecar_path, media_type="application/json", filename=f"{recording_id}.json"
    )
