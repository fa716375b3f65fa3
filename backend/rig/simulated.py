"""The simulated rig: a :class:`CanRig` and a :class:`SimDrive` on a private virtual CAN bus.

Everything the control loop sees goes through the real CAN path (DBC, counters, CRCs,
plausibility), so a simulated run exercises the code a real rig runs. Two ways to run it:

* ``lockstep=True`` (what ``countersteer serve`` uses): no threads at all; the caller runs one
  drive period with :meth:`advance` (capability STEPPING) and the rig's clock, with every
  watchdog and timeout on it, is the simulation clock (:meth:`now_ns`). The control loop steps
  it once per tick, so a stalled host delays the simulation and never trips it; a test goes
  ``rig.advance(); loop.tick(); rig.advance(); ...`` with no sleeps and reproducible results.
* threaded (``lockstep=False``): a :class:`SimDriveThread` steps the drive at its period in
  real time on the wall clock, as a drive on its own would (bench/bench_can.py).
"""

from __future__ import annotations

import itertools
import math
import uuid
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import can

from backend.rig.base import (
    DriveStatus,
    FaultInjector,
    RiderControl,
    Rig,
    RigCapability,
    RigFault,
    RigMeasurement,
    RigReading,
    Stepper,
    TrafficCapture,
)
from backend.rig.can_rig import CanRig, CanRigConfig
from backend.rig.codec import Codec
from backend.rig.sim_drive import (
    FaultInjection,
    SimDrive,
    SimDriveConfig,
    SimDriveThread,
    default_sim_params,
)
from core.rider import BikeView, RiderProfile
from core.rig_sim import RigSample, RigSimParams

_instances = itertools.count()


class SimulatedRig(Rig, RiderControl, FaultInjector, Stepper):
    """A simulated handlebar rig behind a virtual CAN bus (see the module docstring).

    Parameters
    ----------
    params
        The simulated rig; :func:`~backend.rig.sim_drive.default_sim_params` if None.
    lockstep
        No threads; :meth:`advance` runs the drive.
    rider
        The initial virtual rider (hands off).
    drive_config
        Period, status rate, watchdog, seed of the simulated drive.
    rig_config
        Console-side limits; interface and channel are replaced by a private virtual channel.
        By default the plausibility limits follow ``params`` (current ±1.5 × the drive limit,
        commands saturated at the supply).
    log_path
        Record the raw traffic (``.log``/``.blf``), as a real rig would.
    """

    kind = "simulated"

    def __init__(
        self,
        params: RigSimParams | None = None,
        *,
        lockstep: bool = False,
        rider: RiderProfile | None = None,
        drive_config: SimDriveConfig | None = None,
        rig_config: CanRigConfig | None = None,
        log_path: Path | str | None = None,
    ) -> None:
        self.params = params or default_sim_params()
        self.lockstep = lockstep
        # Ends in letters: python-can's BLF writer reads a name's trailing digits as its 16-bit
        # channel number, and a random hex tail like "…-30751873" overflowed it (log lost).
        self.channel = f"countersteer-sim-{next(_instances)}-{uuid.uuid4().hex[:8]}-virtual"
        if rig_config is None:
            rig_config = CanRigConfig(
                current_limit_a=1.5 * self.params.current_limit_a,
                voltage_limit_v=self.params.voltage_limit_v,
            )
        rig_config = replace(
            rig_config,
            interface="virtual",
            channel=self.channel,
            log_path=log_path if log_path is not None else rig_config.log_path,
        )
        codec = Codec(rig_config.dbc_path)
        drive_bus = can.Bus(interface="virtual", channel=self.channel)
        self.drive = SimDrive(drive_bus, self.params, drive_config, rider=rider, codec=codec)
        console_bus = can.Bus(interface="virtual", channel=self.channel)
        clock = (lambda: self.drive.time_ns) if lockstep else None
        try:
            self.can = CanRig(
                rig_config,
                bus=console_bus,
                codec=codec,
                truth_lookup=self.drive.truth_for_payload,
                **({"clock_ns": clock} if clock else {}),
            )
        except Exception:
            self.drive.close()
            console_bus.shutdown()
            raise
        self.thread: SimDriveThread | None = None
        if not lockstep:
            self.thread = SimDriveThread(self.drive, name=f"sim-drive-{self.channel}")
            self.thread.start()
        self._closed = False
        caps = {
            RigCapability.RIDER,
            RigCapability.FAULT_INJECTION,
            RigCapability.BUS_STATE,
            RigCapability.GROUND_TRUTH,
            RigCapability.TRAFFIC_LOG,
        }
        if lockstep:
            caps.add(RigCapability.STEPPING)
        self.capabilities = frozenset(caps)

    # ---- the Rig interface (the CAN path)
    def read(self) -> RigReading:
        return self.can.read()

    @property
    def rider(self) -> RiderControl:
        return self

    @property
    def fault_injector(self) -> FaultInjector:
        return self

    @property
    def stepper(self) -> Stepper | None:
        return self if self.lockstep else None

    @property
    def traffic(self) -> TrafficCapture:
        return self.can

    # ---- one-question helpers (each drains; the loop uses read())
    def read_latest(self) -> RigMeasurement | None:
        return self.can.read_latest()

    def drive_status(self) -> DriveStatus | None:
        return self.can.drive_status()

    def write_command(self, voltage_v: float, enable: bool) -> None:
        self.can.write_command(voltage_v, enable)

    def send_heartbeat(self, mode: str) -> None:
        self.can.send_heartbeat(mode)

    def send_estop(self) -> None:
        self.can.send_estop()

    def poll_faults(self) -> list[RigFault]:
        return self.can.poll_faults()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.thread is not None:
            self.thread.stop()
        self.can.close()
        self.drive.close()

    @property
    def bus_state(self) -> str:
        """The console-side controller state: "active" | "error_passive" | "bus_off"."""
        return self.can.bus_state

    # ---- simulation controls
    def advance(self, periods: int = 1) -> RigSample:
        """Lockstep only: run the drive for ``periods`` periods; return the last true sample."""
        if not self.lockstep:
            raise RuntimeError("advance() needs SimulatedRig(lockstep=True)")
        if isinstance(periods, bool) or not isinstance(periods, int) or periods < 1:
            raise ValueError(f"periods must be a positive integer, got {periods!r}")
        sample = None
        for _ in range(periods):
            sample = self.drive.step()
        assert sample is not None
        return sample

    def now_ns(self) -> int:
        """The rig's clock: simulation time in lockstep, ``perf_counter_ns`` otherwise."""
        return self.can.now_ns()

    @property
    def period_s(self) -> float:
        """The drive period."""
        return self.drive.config.period_s

    def set_rider(self, profile: RiderProfile) -> None:
        """Switch the virtual rider now (``start_s`` counts from now; "blocked" holds here)."""
        self.drive.set_rider(profile)

    def set_bike_source(self, source: Callable[[], BikeView | None] | None) -> None:
        """Where the balancing virtual rider sees the virtual bike (the console's loop)."""
        self.drive.set_bike_source(source)

    def inject(self, injection: FaultInjection) -> None:
        """Inject a fault into the drive's side of the bus (thread-safe)."""
        self.drive.inject(injection)

    def clear_injections(self) -> None:
        """Remove every injected fault."""
        self.drive.clear_injections()

    @property
    def true_rider_torque_nm(self) -> float | None:
        """The true rider torque of the drive's latest period (ground truth, not on the bus)."""
        torque = self.drive.true_rider_torque_nm
        return None if torque is None or not math.isfinite(torque) else torque
