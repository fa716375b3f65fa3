"""Mode changes (arm, disarm, e-stop, reset), the bike's speed and the virtual rider."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from backend.api import schemas as sc
from backend.api.deps import AUTH, ConsoleDep
from core.rider import RiderProfile

router = APIRouter(tags=["commands"])
# a refused command: wrong token, wrong mode, loop not answering
_REFUSALS = sc.error_responses(401, 409, 503)


def _result(outcome: tuple[str, str]) -> dict[str, Any]:
    message, mode = outcome
    return {"ok": True, "mode": mode, "message": message}


@router.post("/api/arm", response_model=sc.CommandResult, dependencies=AUTH, responses=_REFUSALS)
def arm(console: ConsoleDep) -> dict[str, Any]:
    """IDLE → RUN: the haptic loop of paper Fig. 7."""
    return _result(console.arm())


@router.post("/api/disarm", response_model=sc.CommandResult, dependencies=AUTH, responses=_REFUSALS)
def disarm(console: ConsoleDep) -> dict[str, Any]:
    """RUN or IDENTIFY → IDLE (motor command zero)."""
    return _result(console.disarm())


@router.post("/api/estop", response_model=sc.CommandResult)
def estop(console: ConsoleDep) -> dict[str, Any]:
    """Emergency stop from any state, within one loop period. Never needs a token."""
    console.estop()
    return {"ok": True, "mode": "ESTOP", "message": "emergency stop requested"}


@router.post("/api/reset", response_model=sc.CommandResult, dependencies=AUTH, responses=_REFUSALS)
def reset(console: ConsoleDep) -> dict[str, Any]:
    """Clear a latched FAULT or ESTOP once its cause is gone (→ IDLE)."""
    return _result(console.reset())


@router.post(
    "/api/bike/reset", response_model=sc.CommandResult, dependencies=AUTH, responses=_REFUSALS
)
def reset_bike(console: ConsoleDep) -> dict[str, Any]:
    """Virtual bike upright and straight; a latched FAULT/ESTOP whose cause is gone is reset
    too (→ IDLE); refused (409 cause_present, nothing changed) while the cause holds."""
    return _result(console.reset_bike())


@router.put(
    "/api/speed",
    response_model=sc.Speed,
    dependencies=AUTH,
    responses=sc.error_responses(401, 409, 422, 503),
)
def put_speed(console: ConsoleDep, body: sc.SpeedBody) -> dict[str, float]:
    """Forward speed of the virtual bike (the Sharp model is re-discretized)."""
    return {"speed_m_s": console.set_speed(body.speed_m_s)}


@router.put(
    "/api/rider",
    response_model=sc.RiderBody,
    dependencies=AUTH,
    responses=sc.error_responses(401, 409, 422, 503),
)
def put_rider(console: ConsoleDep, body: sc.RiderBody) -> dict[str, Any]:
    """The simulated rig's virtual rider (409 on a real rig)."""
    d = body.model_dump()
    console.set_rider(RiderProfile(kind=d.pop("profile"), **d))
    return body.model_dump()
