"""A rig a sample later than identified, nobody told (issue 12's unknown extra sample), end to
end through the API: the console's simulated rig at a corner of the issue's grid (β'_eq
×0.7, hand inertia 0.05 kg m², 20 m/s) measuring 10 ms late while the applied parameters
say 0. The shipped transparent tuning oscillates there until the drive trips on overcurrent
(the whole-loop analysis: |z| 1.042); the "robust" tuning of ``GET /api/controller``
``tunings`` (every block designed for 9 ms more than identified) rides it. The oracle is the
same run with the other tuning (docs/haptic.md, "An unknown extra sample"; the grid:
tests/test_haptic_delay.py)."""

from __future__ import annotations

from contextlib import contextmanager

import pytest
from fastapi.testclient import TestClient
from lockstep import lockstep_api, lockstep_console
from lockstep import run_ticks as ticks

from backend.console import Console, ConsoleError
from backend.control.blocks import ROBUST_TUNING
from backend.report.haptic import perturbed_rig
from core import haptic_analysis as ha

TOKEN = "t0ken-for-tests"
RIDER = {"profile": "sine", "torque_nm": 5.0, "frequency_hz": 1.0, "start_s": 0.0}
LATE_RIG = perturbed_rig(factor_beta=0.7, hands=ha.Hands(0.0, 0.0, 0.05), latency_s=0.010)


@contextmanager
def console_on(tmp_path, **settings_overrides):
    console = lockstep_console(
        tmp_path, rig_params=LATE_RIG, server={"token": TOKEN}, **settings_overrides
    )
    with lockstep_api(console, TOKEN) as client:
        yield client, console


def ride(client: TestClient, c: Console, seconds: float) -> str:
    """Arm, the rider's 1 Hz sine for ``seconds``; the mode at the end."""
    assert client.post("/api/arm").json()["mode"] == "RUN"
    ticks(c, round(1.5 / c.dt))
    assert client.put("/api/rider", json=RIDER).status_code == 200
    ticks(c, round(seconds / c.dt))
    return c.latest().mode


def test_the_robust_tuning_rides_a_rig_a_sample_later_than_identified(tmp_path):
    # the shipped tuning with the live delay check off: what the loop itself does (with the
    # check on, DELAY_MISMATCH stops it first: tests/test_api_delay_check.py)
    with console_on(tmp_path / "shipped", safety={"delay_check": False}) as (client, c):
        assert client.put("/api/controller", json={"kind": "transparent"}).status_code == 200
        assert client.get("/api/controller").json()["designed_delay_s"] == 0.0
        assert ride(client, c, 4.0) == "FAULT"
        fault = c.runtime.status.fault
        assert fault is not None and fault.code.value == "DRIVE_FAULT"  # overcurrent
    with console_on(tmp_path / "robust") as (client, c):
        robust = client.get("/api/controller").json()["tunings"]["robust"]
        assert robust == ROBUST_TUNING
        r = client.put("/api/controller", json={"kind": "transparent", **robust})
        assert r.status_code == 200, r.text
        view = r.json()
        assert view["delay_margin_s"] == pytest.approx(0.009)
        assert view["designed_delay_s"] == pytest.approx(0.009)  # identified 0 + the margin
        assert view["loop_radius"] < 1.0
        assert c.runtime.design.estimators.luenberger.delay_s == pytest.approx(0.009)
        sidecar = c.sidecar()["controller"]
        assert sidecar["delay_margin_s"] == pytest.approx(0.009)
        assert sidecar["designed_delay_s"] == pytest.approx(0.009)
        assert ride(client, c, 4.0) == "RUN"
        figure = client.get("/api/controller").json()["transparency"]
        assert figure["samples"] > 0 and figure["rms_rad"] < 0.25 * figure["swing_rad"]


def test_a_margin_the_loop_cannot_hold_is_refused_and_changes_nothing(tmp_path):
    """The margin alone with the shipped tuning: the loop on the rig as identified is
    unstable (the design then expects a measurement 9 ms later than it comes), so 422
    unstable_loop with the poles; the running design, estimators included, stays."""
    with console_on(tmp_path) as (client, c):
        assert client.put("/api/controller", json={"kind": "transparent"}).status_code == 200
        before = c.runtime.design
        r = client.put("/api/controller", json={"delay_margin_s": 0.009})
        assert r.status_code == 422, r.text
        assert r.json()["code"] == "unstable_loop" and r.json()["closed_loop_poles"]
        assert c.runtime.design is before
        view = client.get("/api/controller").json()
        assert view["delay_margin_s"] == 0.0 and view["designed_delay_s"] == 0.0
        assert client.put("/api/controller", json={"delay_margin_s": -0.001}).status_code == 422
        assert client.put("/api/controller", json={"delay_margin_s": 0.2}).status_code == 422
        assert c.runtime.design is before


def test_the_margin_from_the_config_and_across_a_parameter_set(tmp_path):
    """``[controller] delay_margin_s`` at start-up; a parameter set's identified delay is
    added to it, and the loop is checked at the identified delay."""
    from dataclasses import replace

    with console_on(tmp_path, controller={"kind": "transparent", **ROBUST_TUNING}) as (
        client,
        c,
    ):
        view = client.get("/api/controller").json()
        assert view["delay_margin_s"] == pytest.approx(0.009)
        assert view["designed_delay_s"] == pytest.approx(0.009)
        c.apply_parameters(replace(c.parameters, delay_s=0.002))
        view = client.get("/api/controller").json()
        assert view["designed_delay_s"] == pytest.approx(0.011)
        assert c.runtime.design.rig_delay_s == pytest.approx(0.002)
        with pytest.raises(ConsoleError):
            c.set_controller(delay_margin_s=float("nan"))
