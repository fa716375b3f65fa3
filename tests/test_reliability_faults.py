"""Faults end to end through the simulated rig's fault injection (POST/DELETE /api/sim/faults).

For every injectable fault, while the console runs the haptic loop with a rider pushing (so
the motor command is not zero): the console lands in the right FAULT, its motor command is
zero in the tick that detects it and the drive applies zero from the next period on, the
fault shows in /api/status (code, reason, remedy, history) and /metrics, it does not clear on
its own once the cause is gone, and reset clears it only then: while the cause persists a
condition fault refuses the reset (409 cause_present) and an event fault comes straight back.

Two layers: lockstep (tick-exact figures: detection and zeroing latency in periods, default
watchdogs) and the real served process (threaded loop, real time).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from test_reliability_server import ServedConsole, wait_for

from backend.api import create_app
from backend.console import Console
from backend.settings import load_settings

MEASUREMENT, STATUS = "DriveMeasurement", "DriveStatus"
# reset refused while the cause holds
CONDITION = {"SENSOR_STALE", "BUS_OFF", "BUS_ERROR_PASSIVE", "DRIVE_FAULT"}
RIDER = {"profile": "sine", "torque_nm": 3.0, "frequency_hz": 0.5}


@dataclass(frozen=True)
class Expect:
    kind: str
    frames: tuple[str, ...]
    code: str | None  # None: tolerated by design, no fault
    max_detect_periods: int  # from the first affected period to the FAULT
    max_zero_periods: int = 1  # from the FAULT tick to the drive applying 0 V

    @property
    def id(self) -> str:
        return f"{self.kind}-{'+'.join(f.removeprefix('Drive') for f in self.frames)}"


EXPECTATIONS = [
    # measurement frames (the API's default)
    Expect("drop", (MEASUREMENT,), "SENSOR_STALE", 4),  # stale_after_periods = 3
    Expect("delay", (MEASUREMENT,), "SENSOR_STALE", 4),  # 5 periods late: stale first
    Expect("duplicate", (MEASUREMENT,), "FRAME_COUNTER", 1),
    Expect("freeze_counter", (MEASUREMENT,), "FRAME_COUNTER", 1),
    Expect("corrupt_checksum", (MEASUREMENT,), "FRAME_CHECKSUM", 1),
    Expect("nan_value", (MEASUREMENT,), "SENSOR_NON_FINITE", 1),
    Expect("out_of_range", (MEASUREMENT,), "SENSOR_IMPLAUSIBLE", 1),
    # the bus and the drive
    # bus-off: no command reaches the drive; its own watchdog zeroes the output
    Expect("bus_off", (MEASUREMENT,), "BUS_OFF", 1, max_zero_periods=3),
    Expect("error_passive", (MEASUREMENT,), "BUS_ERROR_PASSIVE", 1),
    Expect("drive_fault", (MEASUREMENT,), "DRIVE_FAULT", 10),  # DriveStatus every 10 periods
    # status frames (every 10 periods; stale after 350 ms)
    Expect("drop", (STATUS,), "SENSOR_STALE", 36),
    Expect("delay", (STATUS,), None, 100),  # 50 ms late is within the status timeout
    Expect("duplicate", (STATUS,), "FRAME_COUNTER", 10),
    Expect("freeze_counter", (STATUS,), "FRAME_COUNTER", 10),
    Expect("corrupt_checksum", (STATUS,), "FRAME_CHECKSUM", 10),
]

KNOWN: dict[str, str] = {}  # reproduced defects (strict xfail); all fixed so far


def _param(e: Expect) -> Any:
    marks = [pytest.mark.xfail(strict=True, reason=KNOWN[e.id])] if e.id in KNOWN else []
    return pytest.param(e, id=e.id, marks=marks)


def metric(text: str, name: str, **labels: str) -> float | None:
    lab = ",".join(f'{k}="{v}"' for k, v in labels.items())
    pattern = rf"^{re.escape(name)}{re.escape('{' + lab + '}') if lab else ''} (\S+)$"
    m = re.search(pattern, text, re.M)
    return float(m.group(1)) if m else None


# ---------------------------------------------------------------------- lockstep
class Rig:
    """A lockstep console behind its app: HTTP for every operator action, ticks by hand."""

    def __init__(self, data_dir: Path) -> None:
        # lockstep has no stalls: the real rig's 3-period watchdogs, on the simulated rig
        settings = load_settings(
            paths={"data_dir": data_dir},
            rig={"simulated_stale_after_periods": 3, "sim_drive_watchdog_periods": 3},
        )
        self.console = Console(settings, lockstep=True, with_viewer=False)
        self.console.start()
        self.client = TestClient(
            create_app(self.console, manage_lifecycle=False), base_url="http://127.0.0.1"
        ).__enter__()
        self.tick(20)

    def tick(self, n: int = 1) -> Any:
        sample = None
        for _ in range(n):
            self.console.heartbeat("test")  # the operator is present (the deadman's lease)
            self.console.rig.advance()
            sample = self.console.runtime.tick()
        return sample

    @property
    def mode(self) -> str:
        return self.console.runtime.status.mode.value

    def run_with_rider(self) -> Any:
        assert self.client.post("/api/arm").json()["mode"] == "RUN"
        assert self.client.put("/api/rider", json=RIDER).status_code == 200
        sample = self.tick(50)
        assert self.mode == "RUN" and sample.motor_voltage_v != 0.0
        return sample

    def close(self) -> None:
        self.client.__exit__(None, None, None)
        self.console.stop()


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path / "data")
    yield r
    r.close()


@pytest.mark.parametrize("e", [_param(e) for e in EXPECTATIONS])
def test_fault_lands_zeroes_the_motor_shows_and_clears_only_by_reset(rig, e, record_property):
    rig.run_with_rider()
    c = rig.client
    r = c.post("/api/sim/faults", json={"kind": e.kind, "frames": list(e.frames)})
    assert r.status_code == 200, r.text

    # ---- lands in the right FAULT, command zero in the detecting tick
    detect = None
    for k in range(1, e.max_detect_periods + 1):
        sample = rig.tick()
        if rig.mode != "RUN":
            detect = k
            break
    if e.code is None:
        rig.tick(100)
        assert rig.mode == "RUN", rig.console.runtime.status.fault
        record_property(f"{e.id}", "tolerated")
        return
    assert detect is not None, f"no fault within {e.max_detect_periods} periods"
    assert rig.mode == "FAULT"
    assert sample.fault_code == e.code, sample.fault_code
    assert sample.motor_voltage_v == 0.0  # the command written in the detecting tick
    zero = None
    for k in range(1, e.max_zero_periods + 1):
        rig.console.rig.advance()  # the drive's next period applies that command
        rig.console.runtime.tick()
        if rig.console.rig.drive.applied_voltage_v == 0.0:
            zero = k
            break
    assert zero is not None, "drive still drives"
    record_property(f"{e.id}_detect_periods", detect)
    record_property(f"{e.id}_drive_zero_periods", zero)

    # ---- shows in status and metrics
    st = c.get("/api/status").json()
    assert st["mode"] == "FAULT" and st["fault"]["code"] == e.code
    assert st["fault"]["reason"] and st["fault"]["remedy"] and st["fault"]["mode_before"] == "RUN"
    assert st["fault_history"][-1]["code"] == e.code
    text = c.get("/metrics").text
    assert metric(text, "countersteer_faults_total", code=e.code) >= 1
    assert metric(text, "countersteer_mode", mode="FAULT") == 1
    assert metric(text, "countersteer_mode", mode="RUN") == 0

    # ---- while the cause persists the console does not stay out of FAULT
    r = c.post("/api/reset")
    if e.code in CONDITION:
        assert r.status_code == 409 and r.json()["code"] == "cause_present", r.text
    else:
        assert r.status_code == 200, r.text
    for _ in range(e.max_detect_periods + 2):
        rig.tick()
        if rig.mode == "FAULT":
            break
    assert rig.mode == "FAULT", "left FAULT while the cause persists"

    # ---- the cause gone: still FAULT (no self-clearing), reset → IDLE, stays IDLE, re-arms
    assert c.delete("/api/sim/faults").json() == {"ok": True}
    rig.tick(50)  # delayed frames drain, the drive reports its recovery
    assert rig.mode == "FAULT"
    r = c.post("/api/reset")
    assert r.status_code == 200 and r.json()["mode"] == "IDLE", r.text
    history = len(c.get("/api/status").json()["fault_history"])
    rig.tick(50)
    st = c.get("/api/status").json()
    assert st["mode"] == "IDLE" and len(st["fault_history"]) == history, st["fault"]
    assert c.post("/api/arm").json()["mode"] == "RUN"


def test_estop_on_top_of_a_held_fault_does_not_hide_it(rig):
    rig.run_with_rider()
    c = rig.client
    c.post("/api/sim/faults", json={"kind": "drive_fault"})
    rig.tick(12)
    assert rig.mode == "FAULT"
    assert c.post("/api/estop").status_code == 200
    rig.tick()
    assert rig.mode == "ESTOP"
    rig.tick(20)
    r = c.post("/api/reset")
    rig.tick(20)
    # the drive is still in fault: the console must not be IDLE (or armable)
    assert not (r.status_code == 200 and rig.mode == "IDLE"), "reset hid the drive fault"
    assert c.post("/api/arm").status_code == 409


def test_estop_zeroes_the_motor_within_one_period_from_any_mode(rig):
    c = rig.client
    rig.run_with_rider()
    assert c.post("/api/estop").json()["mode"] == "ESTOP"
    sample = rig.tick()
    assert sample.mode == "ESTOP" and sample.motor_voltage_v == 0.0
    rig.console.rig.advance()
    assert rig.console.rig.drive.applied_voltage_v == 0.0
    assert rig.console.rig.drive.drive_state == "estop"  # the drive latched it too
    assert c.get("/api/status").json()["fault"]["code"] == "ESTOP"
    assert metric(c.get("/metrics").text, "countersteer_faults_total", code="ESTOP") >= 1


# ---------------------------------------------------------------------- the served process
# A delay of 5 periods hides under the served console's widened 30-period watchdog: lockstep only.
SERVED = [
    e
    for e in EXPECTATIONS
    if e.frames == (MEASUREMENT,) and e.id not in KNOWN and e.kind != "delay"
]


def _served_param(e: Expect) -> Any:
    return pytest.param(e, id=e.id)


@pytest.fixture(scope="module")
def served_console(tmp_path_factory):
    srv = ServedConsole(tmp_path_factory.mktemp("served") / "data")
    yield srv
    srv.stop()


@pytest.mark.slow
@pytest.mark.parametrize("e", [_served_param(e) for e in SERVED])
def test_fault_end_to_end_on_the_served_console(served_console, e):
    """The same faults through a real `countersteer serve` (threaded loop, real time, watchdogs
    widened to 30 periods for a shared machine): code, zero command from the first FAULT
    sample on, status, metrics, reset refused while a condition holds (an event fault comes
    back), clear + reset → IDLE."""
    srv = served_console

    def reset_to_idle() -> bool:
        srv.delete("/api/sim/faults")
        srv.post("/api/reset")
        return srv.status()["mode"] == "IDLE"

    wait_for(reset_to_idle, 5.0, 0.1)  # whatever the previous case left
    assert srv.post("/api/arm").json()["mode"] == "RUN", e
    assert srv.put("/api/rider", json=RIDER).status_code == 200
    head = srv.status()["seq"]
    wait_for(lambda: srv.status()["seq"] > head + 20)  # the rider is pushing: command ≠ 0
    assert srv.post("/api/sim/faults", json={"kind": e.kind}).status_code == 200
    st = srv.wait_mode("FAULT", 5.0)
    assert st["fault"]["code"] == e.code, (e, st["fault"])
    read = srv.get("/api/telemetry", params={"since": head, "limit": 10000}).json()
    samples = read["samples"]
    seq = [s["seq"] for s in samples]
    assert read["gap"] == 0 and seq == list(range(seq[0], seq[0] + len(seq))), "a hole"
    first = next(i for i, s in enumerate(samples) if s["mode"] == "FAULT")
    before, at = samples[first - 1], samples[first]
    assert before["mode"] == "RUN" and before["motor_voltage_v"] != 0.0
    assert at["fault_code"] == e.code
    assert all(s["motor_voltage_v"] == 0.0 for s in samples[first:]), "command not zero"
    text = srv.get("/metrics").text
    assert metric(text, "countersteer_faults_total", code=e.code) >= 1
    assert metric(text, "countersteer_mode", mode="FAULT") == 1
    r = srv.post("/api/reset")
    if e.code in CONDITION:
        assert r.status_code == 409 and r.json()["code"] == "cause_present", r.text
    srv.wait_mode("FAULT", 2.0)  # refused, or accepted and the persisting cause came back
    assert srv.delete("/api/sim/faults").status_code == 200
    wait_for(reset_to_idle, 5.0, 0.1)
