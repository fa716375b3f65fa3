"""Fault injection into the simulated drive (tests, training); simulated rig only."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from backend.api import schemas as sc
from backend.api.deps import AUTH, ConsoleDep

router = APIRouter(tags=["simulated rig"], dependencies=AUTH)


@router.post(
    "/api/sim/faults",
    response_model=sc.SimFaultInjected,
    responses=sc.error_responses(401, 409, 422),
)
def inject_fault(console: ConsoleDep, body: sc.SimFaultBody) -> dict[str, Any]:
    """Inject a fault into the simulated drive (409 on a real rig)."""
    console.inject_fault(body.kind, list(body.frames), body.count, body.delay_periods)
    return {"ok": True, "injected": body.model_dump()}


@router.delete("/api/sim/faults", response_model=sc.Ok, responses=sc.error_responses(401, 409))
def clear_faults(console: ConsoleDep) -> dict[str, Any]:
    """Remove every injected fault (the latched FAULT still needs a reset)."""
    console.clear_faults()
    return {"ok": True}
