"""The operator deadman's lease: the dashboard and the Python client renew it (RUN and
IDENTIFY stop with OPERATOR_LOST when it lapses; see backend/control/operator.py)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from pydantic import Field

from backend.api import schemas as sc
from backend.api.deps import get_console, require_token
from backend.api.guard import ARRIVED_NS_KEY

router = APIRouter(tags=["commands"])


class HeartbeatBody(sc.Body):
    holder: str = Field(
        "operator",
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_.:@-]{0,63}$",
        description="who holds the lease (shown in the status)",
        examples=["dashboard"],
    )


class OperatorLeaseView(sc.View):
    """The lease after this heartbeat (also ``operator`` in GET /api/status)."""

    alive: bool
    age_s: float | None = Field(description="since the last heartbeat; null: never")
    timeout_s: float = Field(description="safety.operator_timeout_s: beat well within it")
    holder: str | None
    heartbeats: int


@router.post(
    "/api/operator/heartbeat",
    response_model=OperatorLeaseView,
    responses=sc.error_responses(401, 422),
)
async def heartbeat(request: Request, body: HeartbeatBody | None = None) -> dict[str, Any]:
    """Renew the operator lease: RUN and IDENTIFY need one renewed within
    ``timeout_s`` (default 0.5 s; beat every ``timeout_s / 5``)."""
    # On the event loop itself, its dependencies called inline: a sync route (or dependency)
    # waits for a worker thread and the GIL first, measured up to 0.4 s on a loaded host
    # while the lease lapsed (bench/results/sim_load_deadman.md). Nothing here blocks.
    require_token(request)
    console = get_console(request)
    arrived = request.scope.get(ARRIVED_NS_KEY)
    return console.heartbeat(
        body.holder if body else "operator",
        arrived_ns=arrived if isinstance(arrived, int) else None,
    ).as_dict()
