"""The lockstep console of the tests: the simulated rig stepped by the test itself, tick by tick.

One period of the world is ``console.rig.advance()`` (the drive applies the last command for one
period and publishes a measurement) followed by ``console.runtime.tick()`` (the console reads,
estimates, controls and sends): no threads, no sleeps, no wall clock. The ``make_lockstep``
fixture of ``tests/conftest.py`` builds these consoles and stops them after the test.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient

from backend.api import create_app
from backend.console import Console
from backend.control.telemetry import TelemetrySample
from backend.rig.simulated import SimulatedRig
from backend.settings import load_settings
from core.rig_sim import RigSimParams

# Lockstep has no host stalls, so the simulated rig can carry the real rig's 3-period watchdogs:
# tests of the stale/watchdog paths then trip on the same periods a CAN rig would.
REAL_RIG_WATCHDOGS: dict[str, object] = {
    "simulated_stale_after_periods": 3,
    "sim_drive_watchdog_periods": 3,
}


def lockstep_console(
    data_dir: Path,
    *,
    real_watchdogs: bool = False,
    rig_params: RigSimParams | None = None,
    **sections: Any,
) -> Console:
    """A console on the lockstep simulated rig; ``sections`` override config sections
    (``bike={"speed_m_s": 8.0}``), ``real_watchdogs`` adds :data:`REAL_RIG_WATCHDOGS`,
    ``rig_params`` replaces the simulated rig's own (an imperfect or perturbed rig)."""
    if real_watchdogs:
        sections["rig"] = {**REAL_RIG_WATCHDOGS, **sections.get("rig", {})}
    paths = {"data_dir": data_dir, **sections.pop("paths", {})}
    rig = None if rig_params is None else SimulatedRig(rig_params, lockstep=True)
    return Console(
        load_settings(paths=paths, **sections), rig=rig, lockstep=True, with_viewer=False
    )


@contextmanager
def lockstep_api(console: Console, token: str) -> Iterator[TestClient]:
    """The console's API as a client that carries ``token``; the console is stopped after.
    Ten periods are run first, so that there is a measurement."""
    app = create_app(console, manage_lifecycle=False)
    with TestClient(app, base_url="http://127.0.0.1") as client:
        client.headers["Authorization"] = f"Bearer {token}"
        try:
            run_ticks(console, 10)
            yield client
        finally:
            console.stop()


def run_ticks(console: Console, n: int, *, operator: bool = True) -> list[TelemetrySample]:
    """``n`` periods of the world. With ``operator`` a heartbeat precedes every tick: the operator
    is present (RUN and IDENTIFY need a live lease; deadman tests pass ``operator=False``)."""
    samples = []
    for _ in range(n):
        if operator:
            console.heartbeat("test")
        console.rig.advance()
        samples.append(console.runtime.tick())
    return samples
