"""Traffic logs of ``serve`` (``rig.traffic_log``, rotated by size) and the raw CAN log of each
recording (``CAN.log`` beside RUN.csv): stamped with the rig's clock, so the replay takes the
live decisions at the live times (staleness included) whatever the machine's load; readable by
``can.LogReader``, ``cantools decode`` and the console's replay."""

from __future__ import annotations

import csv
import itertools
import json
import subprocess
import sys
from pathlib import Path

import can
import pytest

from backend.console import Console
from backend.paths import config_dir
from backend.rig.base import RigFaultCode
from backend.rig.can_rig import CanRigConfig, replay_log, replay_log_detailed
from backend.rig.sim_drive import FaultInjection, FaultKind, SimDriveConfig
from backend.rig.simulated import SimulatedRig
from backend.settings import load_settings
from core.rider import RiderProfile

CONFIG = CanRigConfig(measurement_timeout_s=0.035, status_timeout_s=0.35)


def _session(path: Path) -> tuple[list, list]:
    rig = SimulatedRig(
        lockstep=True,
        rider=RiderProfile(kind="sine", torque_nm=2.0, frequency_hz=1.0),
        drive_config=SimDriveConfig(seed=3),
        rig_config=CONFIG,
        log_path=path,
    )
    live, faults = [], []
    try:
        for k in range(150):
            if k == 40:
                rig.inject(FaultInjection(FaultKind.DROP, count=6))  # 60 ms: STALE_FRAME
            if k == 90:
                rig.inject(FaultInjection(FaultKind.CORRUPT_CHECKSUM, count=1))
            if k == 100:  # statuses stop for 0.5 s: the status timeout
                rig.inject(FaultInjection(FaultKind.DROP, frames=("DriveStatus",), count=5))
            rig.write_command(0.5, True)
            rig.advance()
            reading = rig.read()
            if reading.measurement is not None and (
                not live or reading.measurement.sample_index != live[-1].sample_index
            ):
                live.append(reading.measurement)
            faults += reading.faults
    finally:
        rig.close()
    return live, faults


@pytest.mark.parametrize("suffix", [".log", ".blf", ".asc"])
def test_replay_takes_the_live_decisions_at_the_live_times(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"run{suffix}"
    live, live_faults = _session(path)
    replay = replay_log_detailed(path, CONFIG)  # the live limits, staleness included
    codes = [f.code for f in live_faults]
    assert RigFaultCode.STALE_FRAME in codes and RigFaultCode.CHECKSUM_ERROR in codes
    assert [f.code for f in replay.faults] == codes
    resolution_ns = 1_000_000 if suffix == ".asc" else 1_000  # .asc keeps ms, others µs
    offset = replay.faults[0].time_ns - live_faults[0].time_ns  # the epoch of the rig clock
    for lf, rf in zip(live_faults, replay.faults, strict=True):
        assert abs((rf.time_ns - offset) - lf.time_ns) <= resolution_ns
    replayed = [(m.angle_rad, m.current_a, m.counter) for m in replay.measurements]
    assert replayed == [(m.angle_rad, m.current_a, m.counter) for m in live]
    # the stamps are simulation time: frames of one period are one period apart, exactly
    stamps = [m.timestamp for m in can.LogReader(str(path)) if m.arbitration_id == 0x180]
    steps = {round((b - a) * 1e3, 2) for a, b in itertools.pairwise(stamps)}
    assert steps <= {10.0, 0.0} | {10.0 * k for k in range(2, 8)}  # drops leave whole periods


def _console(tmp_path: Path, **rig: object) -> Console:
    settings = load_settings(paths={"data_dir": tmp_path / "data"}, rig=rig)
    return Console(settings, lockstep=True, with_viewer=False)


def test_serve_writes_a_rotated_traffic_log(tmp_path: Path) -> None:
    base = tmp_path / "can" / "traffic.log"  # the folder is made by the rig
    console = _console(tmp_path, traffic_log=str(base), traffic_log_max_bytes=4096)
    try:
        for _ in range(300):
            console.rig.advance()
            console.runtime.tick()
    finally:
        console.stop()
    files = sorted(base.parent.glob("*.log"))
    assert len(files) > 3  # ~50 bytes a frame, 4 KiB a file
    frames = [m for f in files for m in can.LogReader(str(f))]
    ids = {m.arbitration_id for m in frames}
    assert ids == {0x100, 0x180, 0x200, 0x280}
    assert sum(m.arbitration_id == 0x180 for m in frames) == 300  # no frame lost in rotation


def test_each_recording_carries_its_raw_can_log(tmp_path: Path) -> None:
    console = _console(tmp_path)
    try:
        for _ in range(20):
            console.rig.advance()
            console.runtime.tick()
        info = console.recorder.start(name="canlog")
        for _ in range(120):
            console.rig.advance()
            console.runtime.tick()
        info = console.recorder.stop()
    finally:
        console.stop()
    folder = info.csv_path.parent
    can_log = folder / "CAN.log"
    sidecar = json.loads(info.sidecar_path.read_text())
    assert sidecar["can_log"] == "CAN.log" and sidecar["can_log_error"] is None
    with info.csv_path.open() as f:
        rows = list(csv.DictReader(f))
    measured = replay_log(can_log)
    assert len(measured) == len(rows) == 120
    assert [float(r["steer_angle_rad"]) for r in rows] == pytest.approx(
        [m.angle_rad for m in measured], abs=1e-9
    )
    decoded = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", str(config_dir() / "countersteer.dbc")],
        stdin=can_log.open(),
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    assert decoded.count("DriveMeasurement(") == 120
    assert "HandlebarAngle:" in decoded and "ConsoleMotorCommand(" in decoded


def test_a_can_log_that_cannot_be_written_is_said(tmp_path: Path, monkeypatch) -> None:
    console = _console(tmp_path)
    try:

        def refuse(path: Path) -> None:
            raise OSError(28, "No space left on device")

        monkeypatch.setattr(console.rig.can, "start_capture", refuse)
        info = console.recorder.start(name="nocan")
        console.rig.advance()
        console.runtime.tick()
        info = console.recorder.stop()
    finally:
        console.stop()
    sidecar = json.loads(info.sidecar_path.read_text())
    assert sidecar["can_log"] is None
    assert "No space left" in sidecar["can_log_error"]
    assert info.rows == 1  # the telemetry was recorded all the same
