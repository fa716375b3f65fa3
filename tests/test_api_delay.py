"""A rig whose measurement is a sample late (10 ms), end to end through the API: the applied
parameter set's identified delay is designed into the transparency controller (and the torque
estimators), the console says so (``GET /api/controller`` ``designed_delay_s``), and the live
transparency figure the operator reads is better than with the delay left out. The oracle is
the same figure from the same rig with the delay not designed in (docs/haptic.md, "Delay
designed in"; the pole grid and the step: tests/test_haptic_delay.py)."""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import replace

import pytest
from fastapi.testclient import TestClient
from lockstep import lockstep_api, lockstep_console
from lockstep import run_ticks as ticks

from backend.console import Console
from backend.rig.sim_drive import default_sim_params
from core.rig_sim import RigImperfections

TOKEN = "t0ken-for-tests"
LATENCY_S = 0.010
RIDER = {"profile": "sine", "torque_nm": 5.0, "frequency_hz": 1.0, "start_s": 0.0}


@contextmanager
def console_on(tmp_path, latency_s: float, **settings):
    """The console on the simulated rig measuring ``latency_s`` late, with its API."""
    params = replace(
        default_sim_params(), imperfections=RigImperfections(measurement_latency_s=latency_s)
    )
    console = lockstep_console(tmp_path, rig_params=params, server={"token": TOKEN}, **settings)
    with lockstep_api(console, TOKEN) as client:
        yield client, console


def transparency_share(client: TestClient, c: Console, delay_s: float) -> tuple[float, dict]:
    """Apply the parameter set with ``delay_s`` (the identification's apply path, minus the
    run), ride the transparent controller with a 1 Hz, 5 N m rider sine for 4 s, and read the
    live figure: RMS of δ − θ_h over the window against δ's swing."""
    c.apply_parameters(replace(c.parameters, delay_s=delay_s))
    r = client.put("/api/controller", json={"kind": "transparent"})
    assert r.status_code == 200, r.text
    assert r.json()["designed_delay_s"] == pytest.approx(delay_s)
    assert c.sidecar()["controller"]["designed_delay_s"] == pytest.approx(delay_s)  # recordings
    r = client.post("/api/arm")
    assert r.status_code == 200 and r.json()["mode"] == "RUN", r.text
    ticks(c, round(1.5 / c.dt))  # the arm blend is over
    assert client.put("/api/rider", json=RIDER).status_code == 200
    ticks(c, round(4.0 / c.dt))
    view = client.get("/api/controller").json()
    assert c.latest().mode == "RUN"
    figure = view["transparency"]
    assert figure["samples"] > 0.5 * figure["window_s"] / c.dt
    client.put("/api/rider", json={"profile": "hands_off"})
    assert client.post("/api/disarm").status_code == 200
    ticks(c, round(1.0 / c.dt))
    return figure["rms_rad"] / figure["swing_rad"], view


def test_the_identified_delay_is_designed_into_the_live_controller(tmp_path):
    """Live transparency figure for a 1 Hz rider sine: the ideal rig 6.0 %; the rig 10 ms
    late with its delay designed in 8.0 %, left out 15.9 % (this run's figures)."""
    with console_on(tmp_path / "ideal", 0.0) as (client, c):
        ideal, _ = transparency_share(client, c, 0.0)
    # the blind ride is the oracle, on purpose: the live delay check would stop it
    # (DELAY_MISMATCH, tests/test_api_delay_check.py), so it is off for this comparison
    with console_on(tmp_path / "late", LATENCY_S, safety={"delay_check": False}) as (client, c):
        assert client.get("/api/controller").json()["designed_delay_s"] == 0.0
        aware, view = transparency_share(client, c, LATENCY_S)
        assert view["loop_radius"] < 1.0
        blind, _ = transparency_share(client, c, 0.0)
    assert aware < 0.6 * blind, (aware, blind)
    assert aware < 1.5 * ideal, (aware, ideal)


def test_a_delay_the_active_loop_cannot_hold_is_refused_and_changes_nothing(tmp_path):
    """40 ms designed in: the transparent loop is unstable on the nominal plant with some
    hands of the grid (|z| 1.10 at 20 m/s), so the parameter set is refused with the poles
    (409 unstable_loop) and the applied set, its file and the controller stay as they were;
    with the paper's PID driving, the same set is accepted."""
    from backend.console import ConsoleError

    with console_on(tmp_path, 0.0) as (client, c):
        assert client.put("/api/controller", json={"kind": "transparent"}).status_code == 200
        before = c.parameters
        saved = c.param_store.load()
        with pytest.raises(ConsoleError) as refused:
            c.apply_parameters(replace(before, delay_s=0.04))
        assert refused.value.code == "unstable_loop" and refused.value.status == 409
        assert refused.value.extra["closed_loop_poles"]
        assert c.parameters == before and c.param_store.load() == saved
        assert client.get("/api/controller").json()["designed_delay_s"] == 0.0
        assert client.put("/api/controller", json={"kind": "paper"}).status_code == 200
        c.apply_parameters(replace(before, delay_s=0.04))
        assert client.get("/api/parameters").json()["delay_s"] == pytest.approx(0.04)
        assert client.get("/api/controller").json()["designed_delay_s"] == pytest.approx(0.04)
