"""The rigs an operator can choose (``rig.kind``): one registry, read by the settings, the
console's ``make_rig`` and the API.

Each entry builds its rig from the settings; the heavy imports happen inside the factory, so
reading the list costs nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from core.registry import Registry

if TYPE_CHECKING:
    from backend.rig.base import Rig
    from backend.settings import Settings

RigFactory = Callable[["Settings"], "Rig"]

RIGS: Registry[RigFactory] = Registry("rig")


def _traffic_log(settings: Settings) -> Path | None:
    """``rig.traffic_log`` with its folder made (relative paths: from the working directory)."""
    path = settings.rig.traffic_log
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    return path


def _status_timeout_s(settings: Settings, status_period_s: float | None) -> float:
    periods = settings.rig.status_stale_after_periods
    return (periods + 0.5) * (status_period_s or 0.1)


def _simulated(settings: Settings) -> Rig:
    from backend.rig.can_rig import CanRigConfig
    from backend.rig.sim_drive import SimDriveConfig
    from backend.rig.simulated import SimulatedRig

    rs = settings.rig
    period = 1.0 / settings.loop.rate_hz
    drive = SimDriveConfig(period_s=period, watchdog_periods=rs.sim_drive_watchdog_periods)
    # the status frame comes every status_every_periods drive periods (the DBC's 100 ms at 100 Hz)
    status_period = drive.status_every_periods * period
    config = CanRigConfig(
        measurement_timeout_s=(rs.stale_periods + 0.5) * period,
        status_timeout_s=_status_timeout_s(settings, status_period),
        log_path=_traffic_log(settings),
        log_max_bytes=rs.traffic_log_max_bytes,
    )
    return SimulatedRig(lockstep=True, drive_config=drive, rig_config=config)


def _can(settings: Settings) -> Rig:
    from backend.rig.can_rig import CanRig, CanRigConfig
    from backend.rig.codec import Codec, FrameName

    rs = settings.rig
    period = 1.0 / settings.loop.rate_hz
    codec = Codec()
    return CanRig(
        CanRigConfig(
            interface=rs.can_interface,
            channel=rs.can_channel,
            bitrate=rs.can_bitrate,
            measurement_timeout_s=(rs.stale_periods + 0.5) * period,
            status_timeout_s=_status_timeout_s(settings, codec.cycle_time_s(FrameName.STATUS)),
            log_path=_traffic_log(settings),
            log_max_bytes=rs.traffic_log_max_bytes,
            bus_kwargs=dict(rs.can_options),
        ),
        codec=codec,
    )


RIGS.register(
    "simulated",
    _simulated,
    label="Simulated rig",
    description="The simulated drive (handlebar physics, virtual rider, fault injection) on a "
    "private virtual CAN bus, stepped by the control loop on the simulation's clock.",
)
RIGS.register(
    "can",
    _can,
    label="CAN rig",
    description="A drive on any python-can interface (rig.can_interface, rig.can_channel, "
    "[rig.can_options]); wall-clock watchdogs.",
)


def make_rig(settings: Settings) -> Rig:
    """The rig named by ``settings.rig.kind``."""
    return RIGS.get(settings.rig.kind)(settings)
