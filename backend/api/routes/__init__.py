"""One router per resource; ``create_app`` includes them all."""

from backend.api.routes import (
    commands,
    control,
    events,
    identification,
    kinds,
    operator,
    parameters,
    recordings,
    sim,
    system,
    telemetry,
)

ROUTERS = (
    system.router,
    telemetry.router,
    commands.router,
    operator.router,
    control.router,
    sim.router,
    identification.router,
    parameters.router,
    recordings.router,
    events.router,
    kinds.router,
)

__all__ = ["ROUTERS"]
