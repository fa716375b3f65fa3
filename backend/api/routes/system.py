"""Liveness, status and metrics."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, PlainTextResponse

from backend.api import schemas as sc
from backend.api.deps import ConsoleDep
from backend.api.views import metrics_text, status_dict

router = APIRouter(tags=["system"])


@router.get(
    "/healthz",
    response_model=sc.Health,
    responses={503: {"model": sc.Health, "description": "the control loop is not running"}},
)
def healthz(console: ConsoleDep) -> JSONResponse:
    """Liveness: the process answers and the control loop runs."""
    running = console.runtime.running or console.lockstep
    return JSONResponse(
        status_code=200 if running else 503, content={"ok": running, "loop_running": running}
    )


@router.get("/api/status", response_model=sc.Status)
def status(console: ConsoleDep, request: Request) -> dict[str, Any]:
    """Mode, fault, speed, rig kind, loop timing, applied parameters and gains."""
    return status_dict(console, request.url.hostname, request.app.state.estop_port)


@router.get(
    "/metrics",
    response_class=PlainTextResponse,
    responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}},
)
def metrics(console: ConsoleDep, request: Request) -> str:
    """Prometheus text format: loop lateness, overruns, faults, clients."""
    state = request.app.state
    return metrics_text(console, state.stream_hub, state.guard_refusals, state.connection_stats)
