"""The registries' names as the settings' and the API's choices, and the listing of every kind.

Each kind is written once, in its registry (``core.estimators.ESTIMATORS``, ``core.rider.RIDERS``,
``core.vehicle.VEHICLES``, ``backend.rig.registry.RIGS``). The pydantic fields here are
``Literal`` types built from those names, so validation messages and the OpenAPI ``enum`` keep
the shape they had when the names were written by hand; :func:`kinds_listing` is what
``GET /api/kinds`` serves to the dashboard.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

from core.estimators import ESTIMATORS, OBSERVER_KINDS
from core.registry import Registry
from core.rider import RIDERS
from core.vehicle import VEHICLES

if TYPE_CHECKING:  # the checker sees plain strings; pydantic sees the registries' Literals
    ObserverKindName = str
    RiderKindName = str
    VehicleName = str
else:
    ObserverKindName = Literal[OBSERVER_KINDS]
    RiderKindName = Literal[RIDERS.names()]
    VehicleName = Literal[VEHICLES.names()]


def _listing(registry: Registry[Any], names: tuple[str, ...] | None = None) -> list[dict[str, str]]:
    return [
        {"name": e.name, "label": e.label, "description": e.description}
        for e in registry
        if names is None or e.name in names
    ]


def kinds_listing() -> dict[str, Any]:
    """Every kind an operator can choose, with its default: names, labels, descriptions."""
    from backend.rig.registry import RIGS

    return {
        "observers": {
            "default": OBSERVER_KINDS[0],
            "choices": _listing(ESTIMATORS, OBSERVER_KINDS),
        },
        "estimators": {"default": ESTIMATORS.default, "choices": _listing(ESTIMATORS)},
        "riders": {"default": RIDERS.default, "choices": _listing(RIDERS)},
        "vehicles": {"default": VEHICLES.default, "choices": _listing(VEHICLES)},
        "rigs": {"default": RIGS.default, "choices": _listing(RIGS)},
    }
