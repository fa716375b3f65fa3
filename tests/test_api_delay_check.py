"""The live delay check end to end (core/delay_check.py in backend/control/runtime.py): the
console's simulated rig a sample later than the applied parameters say, nobody told.

Where the running loop is unstable so (the shipped transparent tuning at issue 12's grid
corner: β'_eq ×0.7, hand inertia 0.05 kg m², 20 m/s), the check stops the motor with
DELAY_MISMATCH a fraction of a second after the rider starts, while the bar is still within a
few mrad of δ. The oracle is the same run with the check off: the loop oscillates until the
drive trips on overcurrent, with a far larger error. Where the loop holds the late sample (the
robust tuning, the paper's PID) it is an event, not a fault. A rig as identified, ideal or
imperfect, is never a mismatch."""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import replace

import pytest
from fastapi.testclient import TestClient
from lockstep import lockstep_api, lockstep_console
from lockstep import run_ticks as ticks

from backend.console import Console
from backend.control.blocks import TUNINGS
from backend.control.telemetry import TelemetrySample
from backend.report.haptic import perturbed_rig
from backend.rig.sim_drive import default_sim_params
from core import haptic_analysis as ha
from core.rig_sim import RigImperfections, RigSimParams

TOKEN = "t0ken-for-tests"
RIDER = {"profile": "sine", "torque_nm": 5.0, "frequency_hz": 1.0, "start_s": 0.0}
LATE_CORNER = perturbed_rig(factor_beta=0.7, hands=ha.Hands(0.0, 0.0, 0.05), latency_s=0.010)


@contextmanager
def console_on(tmp_path, rig: RigSimParams | None, **settings):
    console = lockstep_console(tmp_path, rig_params=rig, server={"token": TOKEN}, **settings)
    with lockstep_api(console, TOKEN) as client:
        yield client, console


def ride(
    client: TestClient, c: Console, body: dict, seconds: float
) -> tuple[list[TelemetrySample], int]:
    """Controller ``body``, arm, the arm blend, then the rider's 1 Hz sine for ``seconds``
    (stopping early at a fault): the samples from the rider's start, and its seq."""
    r = client.put("/api/controller", json=body)
    assert r.status_code == 200, r.text
    assert client.post("/api/arm").json()["mode"] == "RUN"
    ticks(c, round(1.5 / c.dt))
    assert client.put("/api/rider", json=RIDER).status_code == 200
    start = c.latest().seq
    samples = []
    for _ in range(round(seconds / c.dt)):
        samples += ticks(c, 1)
        if samples[-1].mode != "RUN":
            break
    return samples, start


def peak_error_rad(samples: list[TelemetrySample]) -> float:
    return max(abs(s.steer_ref_rad - s.steer_angle_rad) for s in samples if s.mode == "RUN")


def events_of(client: TestClient, kind: str) -> list[dict]:
    return [e for e in client.get("/api/events").json()["events"] if e["kind"] == kind]


def test_a_late_sample_the_loop_cannot_hold_stops_the_motor_before_it_oscillates(tmp_path):
    shipped = {"kind": "transparent", **TUNINGS["shipped"]}
    with console_on(tmp_path / "checked", LATE_CORNER) as (client, c):
        samples, start = ride(client, c, shipped, 4.0)
        assert c.runtime.design.held_late_samples == ()  # the loop check: +1 is not held
        fault = c.runtime.status.fault
        assert samples[-1].mode == "FAULT" and fault is not None
        assert fault.code.value == "DELAY_MISMATCH", fault.reason
        stopped_after_s = (samples[-1].seq - start) * c.dt
        assert stopped_after_s <= 0.5
        checked_peak = peak_error_rad(samples)
        assert checked_peak < 0.005
        (event,) = events_of(client, "delay_mismatch")
        assert event["data"]["held"] is False
        assert event["data"]["offset_samples"] == 1
        assert event["data"]["measured_delay_s"] == pytest.approx(0.010)
        assert samples[-1].motor_voltage_v == 0.0  # the fault's zero, this very tick
        view = client.get("/api/controller").json()["delay_check"]
        assert view["enabled"] and view["identified_delay_s"] == 0.0
        sidecar = c.sidecar()["controller"]  # recordings say the check was on
        assert sidecar["delay_check"] is True and sidecar["held_late_samples"] == []
    with console_on(tmp_path / "unchecked", LATE_CORNER, safety={"delay_check": False}) as (
        client,
        c,
    ):
        samples, _ = ride(client, c, shipped, 4.0)
        assert c.sidecar()["controller"]["delay_check"] is False
        fault = c.runtime.status.fault
        assert fault is not None and fault.code.value == "DRIVE_FAULT"  # the overcurrent trip
        assert peak_error_rad(samples) > 4 * checked_peak
        assert events_of(client, "delay_mismatch") == []


def test_a_late_sample_the_loop_holds_is_told_and_ridden(tmp_path):
    """The robust tuning holds the sample: an event (held), no fault, the ride goes on."""
    with console_on(tmp_path, LATE_CORNER) as (client, c):
        samples, _ = ride(client, c, {"kind": "transparent", **TUNINGS["robust"]}, 4.0)
        assert samples[-1].mode == "RUN"
        assert 1 in c.runtime.design.held_late_samples
        (event,) = events_of(client, "delay_mismatch")
        assert event["data"]["held"] is True and event["data"]["offset_samples"] == 1
        view = client.get("/api/controller").json()["delay_check"]
        assert view["judged"] and view["measured_delay_s"] == pytest.approx(0.010)
        assert view["correlations"]["1"] > 0.95 > view["correlations"]["0"]
        assert 1 in view["held_late_samples"]


def test_the_paper_pid_on_a_late_rig_is_never_stopped_by_the_check(tmp_path):
    """The PID holds every candidate (the loop check: +1 and +2 stable). Its voltage is
    smooth, so the candidates correlate alike (≈ 0.90 / 0.96) and the mismatch is seldom
    confirmed: the check still measures the sample, and never faults."""
    with console_on(tmp_path, LATE_CORNER) as (client, c):
        samples, _ = ride(client, c, {"kind": "paper"}, 4.0)
        assert samples[-1].mode == "RUN"
        assert c.runtime.design.held_late_samples == (1, 2)
        assert all(e["data"]["held"] for e in events_of(client, "delay_mismatch"))
        view = client.get("/api/controller").json()["delay_check"]
        assert view["judged"] and view["measured_delay_s"] == pytest.approx(0.010)
        assert view["correlations"]["1"] > view["correlations"]["0"]


IMPERFECT_5MS = replace(
    default_sim_params(),
    imperfections=RigImperfections(
        measurement_latency_s=0.005,
        coulomb_pos_nm=1.9,
        coulomb_neg_nm=1.5,
        current_gain=1.1,
        current_offset_a=0.3,
    ),
)


@pytest.mark.parametrize("tuning", ["shipped", "fast", "robust", "paper"])
@pytest.mark.parametrize(
    ("rig", "identified_s"),
    [(None, 0.0), (IMPERFECT_5MS, 0.005)],
    ids=["default-rig", "imperfect-rig-5ms"],
)
def test_a_rig_as_identified_is_never_a_mismatch(tmp_path, tuning, rig, identified_s):
    body = {"kind": "paper"} if tuning == "paper" else {"kind": "transparent", **TUNINGS[tuning]}
    with console_on(tmp_path, rig) as (client, c):
        if identified_s:
            c.apply_parameters(replace(c.parameters, delay_s=identified_s))
        samples, _ = ride(client, c, body, 6.0)
        assert samples[-1].mode == "RUN"
        assert events_of(client, "delay_mismatch") == []
        view = client.get("/api/controller").json()["delay_check"]
        assert view["judged"] and view["measured_delay_s"] == pytest.approx(identified_s)
        assert view["identified_delay_s"] == pytest.approx(identified_s)


LATE_FRAMES = {"kind": "delay", "frames": ["DriveMeasurement"], "delay_periods": 1}


@pytest.mark.parametrize(
    ("tuning", "stopped"), [("shipped", True), ("robust", False)], ids=["shipped", "robust"]
)
def test_frames_that_start_coming_a_period_late_mid_ride(tmp_path, tuning, stopped):
    """The real-world cause, through the simulated drive's CAN path: from some moment on the
    drive's measurement frames arrive a period late (``POST /api/sim/faults`` delay 1), so each
    tick reads the previous period's sample. Shipped tuning: DELAY_MISMATCH within 0.5 s of the
    change; robust: an event and the ride goes on."""
    with console_on(tmp_path, None) as (client, c):
        samples, _ = ride(client, c, {"kind": "transparent", **TUNINGS[tuning]}, 1.0)
        assert samples[-1].mode == "RUN"
        assert client.post("/api/sim/faults", json=LATE_FRAMES).status_code == 200
        injected = c.latest().seq
        after = ticks(c, round(3.0 / c.dt))
        (event,) = events_of(client, "delay_mismatch")
        assert event["data"]["offset_samples"] == 1 and event["data"]["held"] is (not stopped)
        if stopped:
            fault = c.runtime.status.fault
            assert fault is not None and fault.code.value == "DELAY_MISMATCH"
            first_fault = next(s for s in after if s.mode == "FAULT")
            assert (first_fault.seq - injected) * c.dt <= 0.5
        else:
            assert after[-1].mode == "RUN"
