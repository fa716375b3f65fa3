"""Raw traffic recorded with python-can's writers and replayed through the same receive path."""

from __future__ import annotations

import re
import threading
from pathlib import Path

import can
import pytest

from backend.rig.base import RigFaultCode
from backend.rig.can_rig import CanRig, CanRigConfig, replay_log, replay_log_detailed
from backend.rig.sim_drive import FaultInjection, FaultKind, SimDriveConfig, default_sim_params
from backend.rig.simulated import SimulatedRig
from core.rider import RiderProfile

PARAMS = default_sim_params()
# The recording runs on simulated (lockstep) time but python-can stamps the log with the wall
# clock, so its gaps are whatever the machine's load made them. The replay compares the frame
# checks (checksum, counter, value), not the timing: staleness is left out of it.
FRAME_CHECKS_ONLY = CanRigConfig(measurement_timeout_s=None, status_timeout_s=None)


def record(path: Path) -> tuple[list, list, list]:
    """A lockstep session with a few faults; returns live measurements, faults and commands."""
    rig = SimulatedRig(
        PARAMS,
        lockstep=True,
        rider=RiderProfile(kind="step", torque_nm=10.0, start_s=0.3),
        drive_config=SimDriveConfig(seed=5),
        log_path=path,
    )
    live, faults, commands = [], [], []
    try:
        for k in range(120):
            if k == 40:
                rig.inject(FaultInjection(FaultKind.CORRUPT_CHECKSUM, count=2))
            if k == 60:
                rig.inject(FaultInjection(FaultKind.NAN_VALUE, count=1))
            if k == 80:
                rig.inject(FaultInjection(FaultKind.DUPLICATE, count=1))
            voltage = round(0.02 * k - 1.0, 3)
            rig.write_command(voltage, True)
            commands.append(voltage)
            if k % 10 == 0:
                rig.send_heartbeat("RUN")
            rig.advance()
            m = rig.read_latest()
            if m is not None and (not live or m.sample_index != live[-1].sample_index):
                live.append(m)
            faults += rig.poll_faults()
    finally:
        rig.close()  # flushes the log
    return live, faults, commands


def key(m) -> tuple:
    return (m.angle_rad, m.current_a, m.counter, m.sample_index)


@pytest.mark.parametrize("suffix", [".log", ".blf", ".asc", ".csv"])
def test_replay_gives_the_same_decoded_samples(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"session{suffix}"
    live, live_faults, commands = record(path)
    assert len(live) > 100
    replayed = replay_log(path, FRAME_CHECKS_ONLY)
    assert [key(m) for m in replayed] == [key(m) for m in live]
    detailed = replay_log_detailed(path, FRAME_CHECKS_ONLY)
    # The same checks flag the same frames (times differ: log wall clock vs simulation clock).
    assert [f.code for f in detailed.faults] == [f.code for f in live_faults]
    assert {f.code for f in live_faults} == {
        RigFaultCode.CHECKSUM_ERROR,
        RigFaultCode.NON_FINITE_VALUE,
        RigFaultCode.COUNTER_ERROR,
    }
    assert [c.voltage_v for _, c in detailed.commands] == pytest.approx(commands)
    assert len(detailed.statuses) == 12


def test_candump_log_is_the_standard_text_format(tmp_path: Path) -> None:
    path = tmp_path / "session.log"
    record(path)
    lines = path.read_text().splitlines()
    assert lines
    frame = re.compile(r"^\(\d+\.\d{6}\) \S+ [0-9A-F]{3}#[0-9A-F]{2,16} [RT]$")
    assert all(frame.match(line) for line in lines), lines[:3]
    ids = {line.split()[2].split("#")[0] for line in lines}
    assert ids == {"100", "180", "200", "280"}  # command, measurement, status, heartbeat
    assert sum(line.endswith(" T") for line in lines) == 120 + 12  # commands + heartbeats


def test_logging_happens_off_the_calling_thread_and_a_failing_writer_is_contained(
    tmp_path: Path,
) -> None:
    channel = "test-log-writer-thread"
    other = can.Bus(interface="virtual", channel=channel)
    rig = CanRig(CanRigConfig(channel=channel, log_path=tmp_path / "t.log"))
    log = rig.traffic_log
    assert log is not None
    threads = []
    real_write = log._writer.on_message_received

    def spy(msg: can.Message) -> None:
        threads.append(threading.current_thread())
        if len(threads) >= 3:
            raise OSError(28, "No space left on device")
        real_write(msg)

    log._writer.on_message_received = spy
    try:
        for _ in range(10):
            rig.write_command(1.0, True)  # never raises, whatever the writer does
        rig.close()
    finally:
        other.shutdown()
    assert threads and all(t is not threading.main_thread() for t in threads)
    assert log.error is not None and "No space left" in log.error
    assert log.written == 2
    assert [f for f in rig.poll_faults() if f.code is RigFaultCode.SEND_ERROR] == []


def test_replay_errors_are_clear(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no such CAN log"):
        replay_log(tmp_path / "missing.log")


def test_the_simulated_channel_name_fits_a_blf_channel_number(tmp_path: Path) -> None:
    # BLF stores a channel as a 16-bit number taken from the name's trailing digits; a random
    # hex tail ending in many digits overflowed it and lost the recording now and then.
    names = []
    for _ in range(50):
        rig = SimulatedRig(PARAMS, lockstep=True)
        names.append(rig.channel)
        rig.close()
    assert all((can.util.channel2int(n) or 0) < 0xFFFF for n in names), names
