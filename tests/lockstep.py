"""The lockstep console of the tests: the simulated rig stepped by the test itself, tick by tick.

One period of the world is ``console.rig.advance()`` (the drive applies the last command for one
period and publishes a measurement) followed by ``console.runtime.tick()`` (the console reads,
estimates, controls and sends): no threads, no sleeps, no wall clock. The ``make_lockstep``
fixture of ``tests/conftest.py`` builds these consoles and stops them after the test.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from backend.console import Console
from backend.control.telemetry import TelemetrySample
from backend.settings import load_settings

# Lockstep has no host stalls, so the simulated rig can carry the real rig's 3-period watchdogs:
# tests of the stale/watchdog paths then trip on the same periods a CAN rig would.
REAL_RIG_WATCHDOGS: dict[str, object] = {
    "simulated_stale_after_periods": 3,
    "sim_drive_watchdog_periods": 3,
}


def lockstep_console(data_dir: Path, *, real_watchdogs: bool = False, **sections: Any) -> Console:
    """A console on the lockstep simulated rig; ``sections`` override config sections
    (``bike={"speed_m_s": 8.0}``), ``real_watchdogs`` adds :data:`REAL_RIG_WATCHDOGS`."""
    if real_watchdogs:
        sections["rig"] = {**REAL_RIG_WATCHDOGS, **sections.get("rig", {})}
    paths = {"data_dir": data_dir, **sections.pop("paths", {})}
    return Console(load_settings(paths=paths, **sections), lockstep=True, with_viewer=False)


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
