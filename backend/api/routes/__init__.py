"""One router per resource; ``create_app`` includes them all."""

from backend.api.routes import (
    commands,
    control,
    controller,
    events,
    identification,
    kinds,
    operator,
    parameters,
    recordings,
    sim,
    system,
    telemetry,
    viewer,
)

ROUTERS = (
    system.router,
    telemetry.router,
    commands.router,
    operator.router,
    control.router,
    controller.router,
    sim.router,
    identification.router,
    parameters.router,
    recordings.router,
    events.router,
    kinds.router,
    viewer.router,
)

__all__ = ["ROUTERS"]
