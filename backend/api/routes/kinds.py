"""The kinds an operator can choose (from the registries) and the virtual bike's vehicle."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from backend.api import schemas as sc
from backend.api.deps import AUTH, ConsoleDep
from backend.kinds import kinds_listing

router = APIRouter(tags=["kinds"])


@router.get("/api/kinds", response_model=sc.Kinds)
def get_kinds() -> dict[str, Any]:
    """Observers, estimators, rider profiles, vehicles and rigs: names, labels, defaults (the
    dashboard's choices; the same names the settings and the other endpoints accept)."""
    return kinds_listing()


@router.put(
    "/api/vehicle",
    response_model=sc.VehicleView,
    dependencies=AUTH,
    responses=sc.error_responses(401, 409, 422, 503),
)
def put_vehicle(console: ConsoleDep, body: sc.VehicleBody) -> dict[str, Any]:
    """Switch the virtual bike (disarmed only: its state restarts upright); the speed is kept,
    clamped to the new vehicle's range."""
    name, speed = console.set_vehicle(body.vehicle)
    return {"vehicle": name, "speed_m_s": speed}
