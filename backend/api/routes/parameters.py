"""The applied handlebar parameters and the virtual motorcycle's model."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query

from backend.api import schemas as sc
from backend.api.deps import ConsoleDep
from backend.model_report import model_report
from core.sharp import MAX_SPEED_M_S, MIN_SPEED_M_S

router = APIRouter(tags=["parameters"])


@router.get("/api/parameters", response_model=sc.Parameters)
def parameters(console: ConsoleDep) -> dict[str, Any]:
    """The applied handlebar parameters (J_eq, β'_eq, β_s) with provenance and rig constants."""
    return console.parameters.as_dict(console.rig_constants)


@router.get("/api/model", response_model=sc.ModelReport, responses=sc.error_responses(422))
def model(
    console: ConsoleDep,
    speed: Annotated[float, Query(ge=MIN_SPEED_M_S, le=MAX_SPEED_M_S, allow_inf_nan=False)] = 20.0,
) -> dict[str, Any]:
    """Eigen-analysis of the Sharp 1971 model at a speed (named modes, yaw zeros)."""
    return model_report(console.sharp_params, speed)
