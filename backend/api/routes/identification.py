"""Chirp identification runs (paper section 4.2): start, follow, abort, apply."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from backend.api import schemas as sc
from backend.api.deps import AUTH, ConsoleDep

router = APIRouter(tags=["identification"])


@router.post(
    "/api/identification",
    status_code=202,
    response_model=sc.IdentificationStarted,
    dependencies=AUTH,
    responses=sc.error_responses(401, 409, 422, 503),
)
def start_identification(
    console: ConsoleDep, body: sc.IdentificationRequest | None = None
) -> dict[str, Any]:
    """Start a chirp identification run (paper section 4.2 defaults) from IDLE."""
    overrides = body.model_dump(exclude_none=True) if body else {}
    rec = console.identification.start(**overrides)
    return {"run_id": rec.run_id, "state": rec.state, "duration_s": rec.duration_s}


@router.get("/api/identification", response_model=sc.IdentificationList)
def list_identification(console: ConsoleDep) -> dict[str, Any]:
    """All runs of this session."""
    mgr = console.identification
    return {
        "runs": [
            {"run_id": r.run_id, "state": r.state, "progress": mgr.progress(r.run_id)}
            for r in mgr.list()
        ]
    }


@router.get(
    "/api/identification/{run_id}",
    response_model=sc.IdentificationRun,
    responses=sc.error_responses(404),
)
def get_identification(console: ConsoleDep, run_id: str) -> dict[str, Any]:
    """State, progress and result (three methods with validation) of one run."""
    mgr = console.identification
    rec = mgr.get(run_id)
    return rec.as_dict(mgr.progress(run_id))


@router.post(
    "/api/identification/{run_id}/abort",
    response_model=sc.Ok,
    dependencies=AUTH,
    responses=sc.error_responses(401, 404, 409, 503),
)
def abort_identification(console: ConsoleDep, run_id: str) -> dict[str, Any]:
    """Stop the excitation now (→ IDLE); the run ends as aborted."""
    console.identification.abort(run_id)
    return {"ok": True}


@router.post(
    "/api/identification/{run_id}/apply",
    response_model=sc.Applied,
    dependencies=AUTH,
    responses=sc.error_responses(401, 404, 409, 422, 503, 507),
)
def apply_identification(
    console: ConsoleDep, run_id: str, body: sc.ApplyRequest | None = None
) -> dict[str, Any]:
    """Apply a run's parameters: observers redesigned, the set saved with provenance."""
    params = console.identification.apply(run_id, body.method if body else None)
    return {"ok": True, "parameters": params.as_dict(console.rig_constants)}
