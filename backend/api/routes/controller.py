"""The handlebar position controller: kind (paper PID or transparency), tuning, loop poles,
and the live transparency figure (issue 12)."""

from __future__ import annotations

import math
from typing import Any, Literal

from fastapi import APIRouter
from pydantic import BaseModel, Field

from backend.api import schemas as sc
from backend.api.deps import AUTH, ConsoleDep
from backend.api.views import poles_list
from backend.console import Console
from backend.control.blocks import TUNINGS
from core.controllers import CONTROLLERS

router = APIRouter(tags=["control"])
_CHANGE_ERRORS = sc.error_responses(401, 409, 422, 503)
TRANSPARENCY_WINDOW_S = 5.0  # the live figure's window


class ControllerKindView(BaseModel):
    name: str
    label: str
    description: str


class Transparency(BaseModel):
    """RMS of δ − θ_h over the last seconds in RUN, from the telemetry ring (not the tick)."""

    window_s: float
    samples: int
    rms_rad: float | None
    swing_rad: float | None = Field(description="peak-to-peak of δ over the same window")


class DelayCheck(BaseModel):
    """The live check of the identified delay (core/delay_check.py; docs/haptic.md): which
    sample of voltage the measured current follows, judged in RUN."""

    enabled: bool = Field(description="[safety] delay_check")
    identified_delay_s: float = Field(description="the applied parameters' delay_s [s]")
    held_late_samples: list[int] = Field(
        description="whole samples from the identified delay (besides 0) at which the running "
        "loop is stable: found there, the rig is an event; elsewhere a DELAY_MISMATCH fault"
    )
    judged: bool = Field(description="enough voltage change in the window to tell samples apart")
    measured_delay_s: float | None = Field(
        description="the candidate delay the current follows best (while judged) [s]"
    )
    correlations: dict[str, float] = Field(
        description="correlation per candidate, by its offset in samples from the identified"
    )
    excitation_v: float = Field(description="RMS of the voltage's change over the window [V]")


class ControllerView(sc.View):
    kind: Literal["transparent", "paper"]
    kinds: list[ControllerKindView]
    tracking_time_constant_s: float
    dob_bandwidth_hz: float
    dob_order: int
    output_limit_v: float
    horizon_samples: int = Field(description="the inversion's horizon N [samples]")
    velocity_feedback: float = Field(
        1.0, description="κ: velocity-error feedback relative to the exact inversion's"
    )
    command_smoothing: float = Field(0.0, description="α: u_k = α u_{k−1} + (1 − α) u_inversion")
    stiffness_v_per_rad: float = Field(description="transparency: feedback on δ − θ_h")
    delay_margin_s: float = Field(
        description="designed in beyond the identified delay: for a command path up to a "
        "sample later than identified (docs/haptic.md) [s]"
    )
    designed_delay_s: float = Field(
        description="the command→measurement delay designed into the controller and the "
        "torque estimators: the applied parameters' identified delay_s + delay_margin_s [s]"
    )
    closed_loop_poles: list[sc.Pole] = Field(
        description="the whole loop: controller, torque estimator, bike (nominal plant, "
        "measured as late as identified: designed_delay_s − delay_margin_s)"
    )
    loop_radius: float = Field(description="largest |z| beyond the bike's own modes")
    transparency: Transparency
    delay_check: DelayCheck
    tunings: dict[str, dict[str, float]] = Field(
        description="named transparency tunings (PUT any of them as the body): 'shipped', "
        "'fast' (the nominal step and frequency targets, fragile to delay) and 'robust' (a rig "
        "up to one sample later than identified, less bandwidth); docs/haptic.md"
    )


class ControllerUpdate(sc.Body):
    """Any subset: the kind and/or the transparency controller's tuning."""

    kind: Literal["transparent", "paper"] | None = None
    tracking_time_constant_s: float | None = Field(None, ge=0.0, le=1.0, allow_inf_nan=False)
    dob_bandwidth_hz: float | None = Field(None, gt=0.0, le=50.0, allow_inf_nan=False)
    dob_order: sc.json_int(1, 2) | None = Field(  # type: ignore[valid-type]
        None, description="1: constant, 2: ramp"
    )
    output_limit_v: float | None = Field(None, gt=0.0, le=1000.0, allow_inf_nan=False)
    horizon_samples: sc.json_int(1, 10) | None = Field(  # type: ignore[valid-type]
        None, description="inversion horizon N"
    )
    velocity_feedback: float | None = Field(
        None, ge=0.0, le=3.0, allow_inf_nan=False, description="κ: velocity feedback, 1 = exact"
    )
    command_smoothing: float | None = Field(
        None, ge=0.0, lt=1.0, allow_inf_nan=False, description="α: command low-pass"
    )
    delay_margin_s: float | None = Field(
        None,
        ge=0.0,
        le=0.05,
        allow_inf_nan=False,
        description="delay designed in beyond the identified one (redesigns the estimators)",
    )


def transparency_figure(console: Console, window_s: float = TRANSPARENCY_WINDOW_S) -> Transparency:
    """Read the ring's last ``window_s`` (samples in RUN only) on the web side."""
    ring = console.runtime.ring
    latest = ring.latest()
    if latest is None:
        return Transparency(window_s=window_s, samples=0, rms_rad=None, swing_rad=None)
    n = max(1, round(window_s * console.settings.loop.rate_hz))
    read = ring.read_since(latest.seq - n, limit=n)
    pairs = [
        (s.steer_ref_rad, s.steer_angle_rad)
        for s in read.samples
        if s.mode == "RUN" and math.isfinite(s.steer_ref_rad) and math.isfinite(s.steer_angle_rad)
    ]
    if not pairs:
        return Transparency(window_s=window_s, samples=0, rms_rad=None, swing_rad=None)
    err2 = sum((r - a) ** 2 for r, a in pairs) / len(pairs)
    refs = [r for r, _ in pairs]
    return Transparency(
        window_s=window_s,
        samples=len(pairs),
        rms_rad=math.sqrt(err2),
        swing_rad=max(refs) - min(refs),
    )


def controller_dict(console: Console) -> dict[str, Any]:
    design = console.runtime.design
    verdict = console.loop_verdict()
    return {
        "kind": design.controller_kind,
        "kinds": [
            {"name": e.name, "label": e.label, "description": e.description} for e in CONTROLLERS
        ],
        **console.transparency_gains.as_dict(),
        "stiffness_v_per_rad": design.bank.transparency.stiffness_v_per_rad,
        "delay_margin_s": design.delay_margin_s,
        "designed_delay_s": design.delay_s,
        "closed_loop_poles": poles_list(list(verdict.poles)),
        "loop_radius": verdict.rig_radius,
        "transparency": transparency_figure(console).model_dump(),
        "delay_check": delay_check_dict(console),
        "tunings": TUNINGS,
    }


def delay_check_dict(console: Console) -> dict[str, Any]:
    runtime = console.runtime
    design = runtime.design
    verdict = runtime.delay_verdict  # one read of an immutable value the loop replaces
    judged = verdict is not None and verdict.judged
    return {
        "enabled": console.settings.safety.delay_check,
        "identified_delay_s": design.rig_delay_s,
        "held_late_samples": list(design.held_late_samples),
        "judged": judged,
        "measured_delay_s": verdict.measured_delay_s if verdict is not None and judged else None,
        "correlations": (
            {}
            if verdict is None
            else {str(j): c for j, c in zip(verdict.offsets, verdict.correlations, strict=True)}
        ),
        "excitation_v": 0.0 if verdict is None else verdict.excitation_v,
    }


@router.get("/api/controller", response_model=ControllerView)
def get_controller(console: ConsoleDep) -> dict[str, Any]:
    """Active position controller, its tuning, the whole loop's poles, live transparency."""
    return controller_dict(console)


@router.put(
    "/api/controller", response_model=ControllerView, dependencies=AUTH, responses=_CHANGE_ERRORS
)
def put_controller(console: ConsoleDep, body: ControllerUpdate) -> dict[str, Any]:
    """Switch kind and/or retune; an unstable loop is refused (422 with the poles), nothing
    changes."""
    console.set_controller(**body.model_dump(exclude_none=True))
    return controller_dict(console)
