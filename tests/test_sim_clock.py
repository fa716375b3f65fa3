"""The simulated rig runs on the simulation's clock: a stalled host delays it, never trips it.
The real (CAN) rig keeps its wall-clock watchdogs, and the status timeout follows the config.

No sleeps: a host stall is what the loop thread sees after one, a deadline (and lateness) that
jumps by 400 ms; a wall clock is an injected counter that jumps with it.
"""

from __future__ import annotations

import can
import pytest

from backend.console import Console
from backend.control import commands as cmd
from backend.control.telemetry import Mode
from backend.rig.base import RigFaultCode
from backend.rig.can_rig import CanRig, CanRigConfig
from backend.rig.registry import make_rig
from backend.rig.sim_drive import SimDrive, SimDriveConfig
from backend.settings import load_settings
from core.rider import RiderProfile

PERIOD_NS = 10_000_000
STALL_NS = 400_000_000


def _submit(console: Console, command: cmd.Command) -> None:
    console.runtime.submit(command)


def test_a_400_ms_host_stall_delays_the_simulated_rig_and_trips_nothing(tmp_path) -> None:
    # the real rig's tight watchdogs (3 periods) on the simulated one: the stall is 40 periods
    settings = load_settings(
        paths={"data_dir": tmp_path},
        rig={"simulated_stale_after_periods": 3, "sim_drive_watchdog_periods": 3},
        bike={"speed_m_s": 8.0},  # inside Sharp's stable range: the rider cannot capsize it
        safety={"operator_timeout_s": 60.0},  # the deadman is wall-clock: not under test here
    )
    console = Console(settings, with_viewer=False)  # threaded console, its thread not started
    rt = console.runtime
    sim = console.rig
    assert sim.stepper is not None
    try:
        deadline = 0
        sim.rider.set_rider(RiderProfile(kind="sine", torque_nm=2.0, frequency_hz=0.5))
        for k in range(400):
            stalled = k in (150, 151, 260)  # two stalls in a row, then another
            deadline += PERIOD_NS + (STALL_NS if stalled else 0)
            if k == 100:
                console.heartbeat()
                _submit(console, cmd.Arm())
            rt._timed_tick(deadline, STALL_NS if stalled else 0)  # what PeriodicThread calls
        sim_time_s = sim.now_ns() / 1e9
        assert rt.status.mode is Mode.RUN, rt.status.fault
        assert rt.fault_counts == {}
        assert list(rt.fault_history) == []
        # the simulation went one period per tick: the stalls delayed it, it did not jump
        assert sim_time_s == pytest.approx(400 * PERIOD_NS / 1e9)
        assert rt.status.time_s == pytest.approx(399 * PERIOD_NS / 1e9)
    finally:
        console.stop()


def test_the_can_rig_keeps_its_wall_clock_watchdogs() -> None:
    """The same stall against a drive that runs on (the injected) wall clock: SENSOR_STALE."""
    wall = {"ns": 0}
    channel = "wall-clock-stall"
    drive = SimDrive(can.Bus(interface="virtual", channel=channel), config=SimDriveConfig())
    rig = CanRig(CanRigConfig(channel=channel), clock_ns=lambda: wall["ns"])
    try:
        for _ in range(50):
            wall["ns"] += PERIOD_NS
            drive.step()
            rig.write_command(0.0, False)
            assert rig.read().faults == ()
        wall["ns"] += STALL_NS  # the console stalled; the drive's frames were not read
        codes = [f.code for f in rig.read().faults]
        assert RigFaultCode.STALE_FRAME in codes
    finally:
        rig.close()
        drive.close()


@pytest.mark.parametrize("kind", ["simulated", "can"])
def test_the_status_timeout_follows_the_config(kind: str) -> None:
    rig_settings = {"kind": kind, "status_stale_after_periods": 5}
    if kind == "can":
        rig_settings |= {"can_interface": "virtual", "can_channel": "status-timeout"}
    rig = make_rig(load_settings(rig=rig_settings))
    try:
        config = rig.can.config if kind == "simulated" else rig.config  # type: ignore[attr-defined]
        assert config.status_timeout_s == pytest.approx(0.55)  # (5 + 0.5) × 100 ms
    finally:
        rig.close()
