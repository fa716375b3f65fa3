"""Two processes on a bus that crosses processes: ``countersteer drive`` and ``countersteer
serve`` (rig.kind = "can") or ``countersteer drive-check``, over python-can's socketcand client
and the socketcand stand-in of tests/socketcand_server.py on loopback.

Bounded: every wait has a deadline; nothing waits on a rate. The console's and the drive's
watchdogs are widened (0.5 s) so that a loaded machine's stalls do not latch a fault before the
injected one; what each injected fault must produce is fixed by docs/can.md's table.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from ports import free_port
from socketcand_server import SocketcandServer

from backend.drive.control import ControlError, DriveControlClient

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def bus_args(port: int) -> list[str]:
    return [
        "--interface",
        "socketcand",
        "--channel",
        "can0",
        "--option",
        "host=127.0.0.1",
        "--option",
        f"port={port}",
        "--option",
        "tcp_tune=true",
    ]


def wait_for(predicate, timeout_s: float, what: str, context=None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    said = f": {context()}" if context is not None else ""
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}{said}")


def start(args: list[str], env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "backend", *args],
        cwd=ROOT,
        env={**os.environ, **(env or {})},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def stop(proc: subprocess.Popen[str]) -> str:
    proc.terminate()
    try:
        out, _ = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out or ""


@pytest.fixture
def bus() -> Iterator[SocketcandServer]:
    with SocketcandServer() as server:
        yield server


def start_drive(bus: SocketcandServer, *extra: str) -> tuple[subprocess.Popen[str], int]:
    control = free_port()
    proc = start(["drive", *bus_args(bus.port), "--control-port", str(control), *extra])
    assert proc.stdout is not None
    line = wait_for(lambda: proc.stdout.readline(), 30, "the drive's banner")
    assert "reference drive on socketcand can0" in line, line
    assert f"control: 127.0.0.1:{control}" in proc.stdout.readline()
    return proc, control


def test_drive_check_passes_the_reference_drive_across_processes(bus) -> None:
    drive, _ = start_drive(bus)
    try:
        check = subprocess.run(
            [sys.executable, "-m", "backend", "drive-check", *bus_args(bus.port)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        stop(drive)
    assert "11 of 11 rules pass" in check.stdout, check.stdout + check.stderr
    assert check.returncode == 0
    assert len(re.findall(r"^R\d+ +\w+ \.+ pass", check.stdout, re.M)) == 11


def test_drive_check_fails_the_broken_rule_across_processes(bus) -> None:
    drive, _ = start_drive(bus, "--defect", "watchdog")
    try:
        check = subprocess.run(
            [sys.executable, "-m", "backend", "drive-check", *bus_args(bus.port)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        stop(drive)
    assert check.returncode == 1, check.stdout
    assert re.search(r"^R8 +watchdog \.+ FAIL", check.stdout, re.M), check.stdout


# Every injection of the drive side and the fault the console must latch (docs/can.md).
INJECTIONS = [
    ({"kind": "drop"}, "SENSOR_STALE"),
    ({"kind": "delay", "delay_periods": 80}, "SENSOR_STALE"),
    ({"kind": "duplicate"}, "FRAME_COUNTER"),
    ({"kind": "freeze_counter"}, "FRAME_COUNTER"),
    ({"kind": "corrupt_checksum"}, "FRAME_CHECKSUM"),
    ({"kind": "nan_value"}, "SENSOR_NON_FINITE"),
    ({"kind": "out_of_range"}, "SENSOR_IMPLAUSIBLE"),
    ({"kind": "bus_off"}, "SENSOR_STALE"),  # a shared bus: the drive goes silent
    ({"kind": "drive_fault"}, "DRIVE_FAULT"),
    ({"kind": "corrupt_checksum", "frames": ["DriveStatus"]}, "FRAME_CHECKSUM"),
]


def fault_counts(api: httpx.Client) -> dict[str, int]:
    text = api.get("/metrics").text
    return {
        m.group(1): int(float(m.group(2)))
        for m in re.finditer(r'^countersteer_faults_total\{code="(\w+)"\} (\S+)$', text, re.M)
    }


def test_serve_on_the_can_rig_closes_the_loop_with_the_drive_process(bus, tmp_path) -> None:
    drive, control_port = start_drive(bus, "--watchdog-periods", "50")
    port = free_port()
    env = {
        "COUNTERSTEER_RIG__KIND": "can",
        "COUNTERSTEER_RIG__CAN_INTERFACE": "socketcand",
        "COUNTERSTEER_RIG__CAN_CHANNEL": "can0",
        "COUNTERSTEER_RIG__CAN_OPTIONS": json.dumps(
            {"host": "127.0.0.1", "port": bus.port, "tcp_tune": True}
        ),
        "COUNTERSTEER_RIG__STALE_AFTER_PERIODS": "50",
        "COUNTERSTEER_RIG__STATUS_STALE_AFTER_PERIODS": "5",
        "COUNTERSTEER_BIKE__SPEED_M_S": "8.0",  # inside Sharp's stable range
        "COUNTERSTEER_PATHS__DATA_DIR": str(tmp_path),
        "COUNTERSTEER_LOOP__REALTIME_PRIORITY": "0",
        "COUNTERSTEER_SAFETY__OPERATOR_TIMEOUT_S": "60",  # a heartbeat before each arm
    }
    serve = start(["serve", "--no-viewer", "--port", str(port), "--log-level", "warning"], env)
    ctl = None
    try:
        api = httpx.Client(
            base_url=f"http://127.0.0.1:{port}",
            timeout=10,
            headers={"X-Countersteer-Request": "1"},  # a script's call, not a browser's
        )

        def arm() -> str:
            api.post("/api/operator/heartbeat", json={"holder": "two-process-test"})
            answer = api.post("/api/arm").json()
            assert "mode" in answer, answer
            return answer["mode"]

        def up() -> bool:
            if serve.poll() is not None:  # exited: say why, do not wait
                raise AssertionError(f"serve exited {serve.returncode}: {stop(serve)}")
            try:
                return api.get("/healthz").status_code == 200
            except httpx.HTTPError:
                return False

        wait_for(up, 90, "serve")
        ctl = DriveControlClient(control_port)
        status = wait_for(
            lambda: (s := api.get("/api/status").json())["drive_state"] and s, 10, "drive status"
        )
        assert status["rig_kind"] == "can"

        def settle() -> None:
            """Until the faults stop counting for 1 s: frames held back by a delay or a
            duplicate still arrive after the injection is cleared, as on a real bus."""
            last, quiet_since = fault_counts(api), time.monotonic()
            deadline = quiet_since + 20
            while time.monotonic() < deadline and time.monotonic() - quiet_since < 1.0:
                time.sleep(0.2)
                now = fault_counts(api)
                if now != last:
                    last, quiet_since = now, time.monotonic()

        def reset_to_idle() -> bool:
            if api.get("/api/status").json()["mode"] != "IDLE":
                api.post("/api/reset")
            return api.get("/api/status").json()["mode"] == "IDLE"

        # ---- the loop closes: a 5 N m rider step is estimated by the console
        wait_for(reset_to_idle, 10, "IDLE")
        assert arm() == "RUN"
        wait_for(
            lambda: ctl.call("status")["state"] == "enabled",
            5,
            "the drive enabled",
            lambda: (ctl.call("status"), api.get("/api/status").json()["fault"]),
        )
        time.sleep(1.5)  # the arm blend
        ctl.call("rider", profile="step", torque_nm=5.0)
        time.sleep(3.0)
        head = api.get("/api/status").json()["seq"]
        samples = api.get(f"/api/telemetry?since={head - 100}&limit=100").json()["samples"]
        estimate = sum(s["rider_torque_nm"] for s in samples) / len(samples)
        assert all(s["mode"] == "RUN" for s in samples)
        assert estimate == pytest.approx(5.0, rel=0.1), estimate
        ctl.call("rider", profile="hands_off")
        api.post("/api/disarm")

        # ---- every fault injected from the drive side latches its documented code
        for injection, code in INJECTIONS:
            wait_for(reset_to_idle, 15, f"IDLE before {injection}")
            assert arm() == "RUN", injection
            wait_for(
                lambda: ctl.call("status")["state"] == "enabled",
                5,
                "the drive enabled",
                lambda: (ctl.call("status"), api.get("/api/status").json()["fault"]),
            )
            before = fault_counts(api).get(code, 0)
            ctl.call("inject", **injection)
            wait_for(
                lambda code=code, before=before: fault_counts(api).get(code, 0) > before,
                15,
                f"{code} ← {injection}",
            )
            st = api.get("/api/status").json()
            assert st["mode"] == "FAULT", (injection, st["mode"])
            # the drive is no longer driving: the console's enable 0 (or its own watchdog)
            wait_for(lambda: ctl.call("status")["state"] != "enabled", 5, f"enable 0 ← {injection}")
            ctl.call("clear")
            settle()
        with pytest.raises(ControlError, match="error_passive"):
            ctl.call("inject", kind="error_passive")  # only a controller reports it
    finally:
        if ctl is not None:
            ctl.close()
        out = stop(serve)
        stop(drive)
    assert "Traceback" not in out, out
