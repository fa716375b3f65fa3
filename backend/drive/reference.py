"""The reference drive as its own process: the simulated drive (handlebar physics of
:mod:`core.rig_sim`, virtual rider, fault injection) on any python-can bus, in real time.

This is the drive a vendor reads and tests against: it implements every rule of docs/can.md
"What the drive must do" (:mod:`backend.rig.sim_drive`), runs its period on the wall clock as
a real drive does, and takes its rider and injected faults over its control API
(:mod:`backend.drive.control`).
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from typing import Any

from backend.drive.control import ControlServer
from backend.rig.can_rig import CanRigConfig, open_bus
from backend.rig.sim_drive import DriveDefect, SimDrive, SimDriveConfig, SimDriveThread
from core.rider import RiderProfile

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReferenceDriveConfig:
    """Where the drive sits and how it behaves."""

    interface: str
    channel: str
    options: dict[str, Any] = field(default_factory=dict)  # checked like [rig.can_options]
    bitrate: int = 500_000
    period_s: float = 0.01
    watchdog_periods: int = 3
    seed: int | None = None
    control_port: int = 0  # 0: any free loopback port
    defects: frozenset[DriveDefect] = frozenset()


class ReferenceDrive:
    """Opens the bus, starts the drive thread and the control server; :meth:`close` ends both."""

    def __init__(self, config: ReferenceDriveConfig) -> None:
        self.config = config
        bus = open_bus(
            CanRigConfig(
                interface=config.interface,
                channel=config.channel,
                bitrate=config.bitrate,
                bus_kwargs=dict(config.options),
            )
        )
        self.drive = SimDrive(
            bus,
            config=SimDriveConfig(
                period_s=config.period_s,
                watchdog_periods=config.watchdog_periods,
                seed=config.seed,
                controller_error_frames=False,  # a shared bus: no forged controller states
                defects=config.defects,
            ),
            rider=RiderProfile(kind="hands_off"),
        )
        self.thread = SimDriveThread(self.drive, name="reference-drive")
        try:
            self.control = ControlServer(self.drive, config.control_port)
        except OSError:
            self.drive.close()
            raise
        self._closed = threading.Event()

    def start(self) -> None:
        self.thread.start()
        self.control.start()

    def close(self) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        self.control.close()
        self.thread.stop()
        self.drive.close()
