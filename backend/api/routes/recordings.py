"""Recordings of every telemetry sample (RUN.csv + its JSON sidecar)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from fastapi import APIRouter
from fastapi.responses import StreamingResponse

from backend.api import schemas as sc
from backend.api.deps import AUTH, ConsoleDep
from backend.console import ConsoleError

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
    console.event(
        "recording_start", f"recording {info.recording_id} started", recording_id=info.recording_id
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
    console.event(
        "recording_stop",
        f"recording {info.recording_id} stopped: {info.rows} rows",
        recording_id=info.recording_id,
    )
    return info.as_dict()


@router.get(
    "/api/recordings/{recording_id}/run.csv",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/csv": {"schema": {"type": "string"}}}},
        **sc.error_responses(404),
    },
)
def download_csv(console: ConsoleDep, recording_id: str) -> StreamingResponse:
    """The recording in the RUN.csv interchange format (of a running recording: the rows
    complete when asked)."""
    info = console.recorder.get(recording_id)
    return file_snapshot(info.csv_path, "text/csv", f"{recording_id}.csv", whole_lines=True)


@router.get(
    "/api/recordings/{recording_id}/sidecar.json",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"application/json": {"schema": {"type": "object"}}}},
        **sc.error_responses(404),
    },
)
def download_sidecar(console: ConsoleDep, recording_id: str) -> StreamingResponse:
    """The recording's JSON sidecar (config, rig constants, parameters, version)."""
    info = console.recorder.get(recording_id)
    return file_snapshot(info.sidecar_path, "application/json", f"{recording_id}.json")


CHUNK_BYTES = 256 * 1024


def file_snapshot(
    path: Path, media_type: str, filename: str, *, whole_lines: bool = False
) -> StreamingResponse:
    """The file as it is now: its size taken once (a recording still being written grows
    while it is sent; a FileResponse then sends more than its Content-Length, a 500), cut
    after the last complete line with ``whole_lines``."""
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed by the with below
    except FileNotFoundError:
        raise ConsoleError("not_found", f"{path.name} does not exist (yet)", 404) from None
    with f:
        size = os.fstat(f.fileno()).st_size
        if whole_lines and size:
            tail_start = max(0, size - CHUNK_BYTES)
            f.seek(tail_start)
            tail = f.read(size - tail_start)
            cut = tail.rfind(b"\n")
            size = tail_start + cut + 1 if cut >= 0 else tail_start

    def chunks() -> Iterator[bytes]:
        with open(path, "rb") as f:
            left = size
            while left > 0:
                data = f.read(min(CHUNK_BYTES, left))
                if not data:
                    break
                left -= len(data)
                yield data

    return StreamingResponse(
        chunks(),
        media_type=media_type,
        headers={
            "Content-Length": str(size),
            "Content-Disposition": f'attachment; filename="{filename}"',
        },
    )
