"""The conformance check against the reference drive, in lockstep (exact, no sleeps): the
reference drive passes every rule, and a drive with one rule broken fails exactly that rule.
The drive's control API refuses what it does not understand."""

from __future__ import annotations

import json
import socket

import can
import pytest

from backend.drive.check import RULE_NAMES, DriveChecker, format_verdicts
from backend.drive.control import ControlError, ControlServer, DriveControlClient, handle_request
from backend.rig.sim_drive import DriveDefect, FaultKind, SimDrive, SimDriveConfig


class LockstepLink:
    """One drive period per ``wait_period``; the clock is the drive's simulation time."""

    def __init__(self, drive: SimDrive, bus: can.BusABC) -> None:
        self.drive, self.bus, self.period_s = drive, bus, drive.config.period_s

    def now_ns(self) -> int:
        return self.drive.time_ns

    def wait_period(self) -> None:
        self.drive.step()


def _check(defects: frozenset[DriveDefect], channel: str):
    drive = SimDrive(
        can.Bus(interface="virtual", channel=channel), config=SimDriveConfig(defects=defects)
    )
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        return DriveChecker(LockstepLink(drive, bus)).check()
    finally:
        bus.shutdown()
        drive.close()


def test_the_rules_and_the_defects_name_each_other() -> None:
    assert set(RULE_NAMES) == {"frames"} | {d.value for d in DriveDefect}


def test_the_reference_drive_passes_every_rule() -> None:
    verdicts = _check(frozenset(), "check-reference")
    assert [v.rule for v in verdicts] == list(RULE_NAMES)
    assert all(v.passed for v in verdicts), format_verdicts(verdicts)
    assert format_verdicts(verdicts).endswith(f"{len(RULE_NAMES)} of {len(RULE_NAMES)} rules pass")


@pytest.mark.parametrize("defect", list(DriveDefect))
def test_a_drive_with_one_rule_broken_fails_exactly_that_rule(defect: DriveDefect) -> None:
    verdicts = _check(frozenset({defect}), f"check-{defect}")
    failed = [v.rule for v in verdicts if not v.passed]
    assert failed == [defect.value], format_verdicts(verdicts)


# ---- the control API
@pytest.fixture
def drive():
    d = SimDrive(can.Bus(interface="virtual", channel="control-api"), config=SimDriveConfig())
    yield d
    d.close()


def test_control_requests(drive: SimDrive) -> None:
    assert handle_request(drive, {"op": "status"})["state"] == "init"
    assert handle_request(drive, {"op": "rider", "profile": "step", "torque_nm": 5.0})["ok"]
    assert drive.rider.kind == "step" and drive.rider.torque_nm == 5.0
    handle_request(drive, {"op": "inject", "kind": "drop", "count": 2})
    assert [a.injection.kind for a in drive._active] == [FaultKind.DROP]
    handle_request(drive, {"op": "clear"})
    assert drive._active == []


@pytest.mark.parametrize(
    "request_",
    [
        [],
        {"op": "reboot"},
        {"op": "rider", "profile": "step", "torque_nm": "lots"},
        {"op": "rider", "profile": "step", "hold_angle_rad": 1.0},
        {"op": "rider", "profile": "nosuch"},
        {"op": "inject", "kind": "nosuch"},
        {"op": "inject", "kind": "drop", "frames": ["ConsoleEStop"]},
        {"op": "inject", "kind": "drop", "count": 0},
    ],
)
def test_bad_control_requests_are_refused_and_change_nothing(drive, request_) -> None:
    before = (drive.rider, list(drive._active))
    with pytest.raises(ControlError):
        handle_request(drive, request_)
    assert (drive.rider, list(drive._active)) == before


def test_error_passive_cannot_be_forged_on_a_shared_bus() -> None:
    d = SimDrive(
        can.Bus(interface="virtual", channel="shared"),
        config=SimDriveConfig(controller_error_frames=False),
    )
    try:
        with pytest.raises(ControlError, match="error_passive"):
            handle_request(d, {"op": "inject", "kind": "error_passive"})
    finally:
        d.close()


def test_control_server_over_tcp_hangs_up_on_http(drive: SimDrive) -> None:
    server = ControlServer(drive)
    server.start()
    try:
        client = DriveControlClient(server.port)
        assert client.call("status")["state"] == "init"
        with pytest.raises(ControlError, match="unknown op"):
            client.call("format_disk")
        assert client.call("status")["ok"]  # a refused request keeps the connection
        client.close()
        with socket.create_connection(("127.0.0.1", server.port), timeout=5) as s:
            s.sendall(b"POST /inject HTTP/1.1\r\nHost: x\r\n\r\n")
            answer = json.loads(s.makefile("rb").readline())
            assert answer["ok"] is False
            assert s.recv(1) == b""  # closed: not our protocol
    finally:
        server.close()
