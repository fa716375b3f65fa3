"""The PID gains and the rider-torque observer."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from backend.api import schemas as sc
from backend.api.deps import AUTH, ConsoleDep
from backend.api.views import gains_dict, observer_dict
from backend.control.blocks import ObserverConfig

router = APIRouter(tags=["control"])
_CHANGE_ERRORS = sc.error_responses(401, 409, 422, 503)


@router.get("/api/gains", response_model=sc.Gains)
def get_gains(console: ConsoleDep) -> dict[str, Any]:
    """PID gains of eq. (14)-(16) and the closed-loop poles they give."""
    return gains_dict(console)


@router.put("/api/gains", response_model=sc.Gains, dependencies=AUTH, responses=_CHANGE_ERRORS)
def put_gains(console: ConsoleDep, body: sc.GainsUpdate) -> dict[str, Any]:
    """Change any subset of the gains; unstable sets are refused (422) and nothing changes."""
    console.set_gains(**body.model_dump(exclude_none=True))
    return gains_dict(console)


@router.get("/api/observer", response_model=sc.ObserverView)
def get_observer(console: ConsoleDep) -> dict[str, Any]:
    """Active rider-torque observer and its discrete error poles."""
    return observer_dict(console)


@router.put(
    "/api/observer", response_model=sc.ObserverView, dependencies=AUTH, responses=_CHANGE_ERRORS
)
def put_observer(console: ConsoleDep, body: sc.ObserverUpdate) -> dict[str, Any]:
    """Switch Luenberger/Kalman or redesign from a spec or explicit poles (bumpless)."""
    cur = console.observer_config
    if body.poles is not None:
        poles = tuple(complex(p.real, p.imag) for p in body.poles)
    elif body.settling_time_s is not None or body.overshoot is not None:
        poles = None  # a new specification replaces explicit poles
    else:
        poles = cur.poles
    new = ObserverConfig(
        kind=body.kind or cur.kind,
        settling_time_s=body.settling_time_s or cur.settling_time_s,
        overshoot=body.overshoot or cur.overshoot,
        poles=poles,
    )
    console.set_observer(new)
    return observer_dict(console)
