"""Issue 13: the console's applied parameter set carries the identified delay and dry friction
by direction into the LIVE estimators, end to end through the API, on the simulated rig made
imperfect (5 ms latency, 1.9 / 1.5 N m friction). The oracle is the simulated rig's true
rider torque (telemetry ``rider_torque_true_nm``)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.api import create_app
from backend.console import Console
from backend.control.parameters import ParameterStore
from backend.rig.sim_drive import default_sim_params
from backend.rig.simulated import SimulatedRig
from backend.settings import load_settings
from core.rig_sim import RigImperfections

TOKEN = "t0ken-for-tests"
LATENCY_S = 0.005
F_POS, F_NEG = 1.9, 1.5
RIDER = {"profile": "sine", "torque_nm": 5.0, "frequency_hz": 1.0}


def ticks(c: Console, n: int) -> None:
    for _ in range(n):
        c.heartbeat("test")  # the operator is present (IDENTIFY needs a live lease)
        c.rig.advance()
        c.runtime.tick()


def rider_sine_rms(
    client: TestClient, c: Console, armed: bool, seconds: float = 3.0
) -> dict[str, float]:
    """RMS error of the live estimates against the rig's true torque, after the rider sine
    has run for 0.5 s: motor off (IDLE: only the friction by direction matters) or in RUN
    (the loop drives the motor: the command→measurement delay matters too)."""
    if armed:
        r = client.post("/api/arm")
        assert r.status_code == 200 and r.json()["mode"] == "RUN", r.text
        ticks(c, round(1.5 / c.dt))  # the arm blend (1 s) is over
    r = client.put("/api/rider", json={**RIDER, "start_s": 0.0})
    assert r.status_code == 200, r.text
    latest = c.latest()
    assert latest is not None
    n = round(seconds / c.dt)
    ticks(c, n)
    read = c.runtime.ring.read_since(latest.seq)
    assert read.gap == 0 and len(read.samples) == n
    keep = read.samples[round(0.5 / c.dt) :]
    truth = np.array([s.rider_torque_true_nm for s in keep])
    velocity = np.gradient(np.array([s.steer_angle_rad for s in keep]), c.dt)
    pos, neg = velocity > 0.05, velocity < -0.05
    assert pos.sum() > 50 and neg.sum() > 50  # the bar turns both ways
    out = {}
    for name in ("rider_torque_luenberger_nm", "rider_torque_kalman_nm"):
        error = np.array([getattr(s, name) for s in keep]) - truth
        out[name] = float(np.sqrt(np.mean(error**2)))
        # while the bar moves, friction by direction taken as symmetric β_s is a constant
        # torque offset (f₊ − f₋)/2 = 0.2 N m in the estimate, either way of motion
        moving = pos | neg
        out[name + " moving bias"] = abs(float(error[moving].mean()))
    assert {s.mode for s in keep} == {"RUN" if armed else "IDLE"}
    client.put("/api/rider", json={"profile": "hands_off"})
    if armed:
        assert client.post("/api/disarm").status_code == 200
    ticks(c, round(1.0 / c.dt))
    return out


@pytest.fixture
def imperfect(tmp_path):
    settings = load_settings(paths={"data_dir": tmp_path}, server={"token": TOKEN})
    params = replace(
        default_sim_params(),
        imperfections=RigImperfections(
            measurement_latency_s=LATENCY_S, coulomb_pos_nm=F_POS, coulomb_neg_nm=F_NEG
        ),
    )
    console = Console(
        settings, rig=SimulatedRig(params, lockstep=True), lockstep=True, with_viewer=False
    )
    with TestClient(create_app(console, manage_lifecycle=False), base_url="http://127.0.0.1") as c:
        c.headers["Authorization"] = f"Bearer {TOKEN}"
        try:
            yield c, console, tmp_path
        finally:
            console.stop()


def test_identified_delay_and_friction_reach_the_live_estimators(imperfect):
    client, c, data_dir = imperfect
    ticks(c, 10)
    r = client.post(
        "/api/identification",
        json={
            "duration_s": 12.0,
            "validation_chirp_duration_s": 1.0,
            "validation_rectangle_duration_s": 1.0,
        },
    )
    assert r.status_code == 202, r.text
    run_id, duration = r.json()["run_id"], r.json()["duration_s"]
    ticks(c, round(duration / c.dt) + 5)
    assert c.identification.wait(run_id, timeout_s=120.0).state == "done"
    result = client.get(f"/api/identification/{run_id}").json()["result"]
    oe = result["methods"]["output-error"]
    assert abs(oe["delay_s"] - LATENCY_S) < 1e-3, oe["delay_s"]

    r = client.post(f"/api/identification/{run_id}/apply", json={"method": "output-error"})
    assert r.status_code == 200, r.text
    got = client.get("/api/parameters").json()
    for key in ("inertia_kg_m2", "viscous_nm_s_per_rad", "coulomb_nm", "provenance"):
        assert key in got  # the keys of old stay
    assert abs(got["delay_s"] - LATENCY_S) < 1e-3, got
    assert abs(got["coulomb_pos_nm"] / F_POS - 1) < 0.05, got
    assert abs(got["coulomb_neg_nm"] / F_NEG - 1) < 0.05, got
    # persisted, and read back equal after a restart of the store
    assert ParameterStore(data_dir).load() == c.parameters
    assert c.parameters.delay_s == got["delay_s"]
    aware = {armed: rider_sine_rms(client, c, armed) for armed in (False, True)}

    # The same identified set without the delay and by-direction friction (what the console
    # applied before issue 13): the live estimates are worse.
    applied = c.parameters
    c.apply_parameters(
        replace(
            applied,
            delay_s=0.0,
            coulomb_pos_nm=applied.coulomb_nm,
            coulomb_neg_nm=applied.coulomb_nm,
        )
    )
    assert client.get("/api/parameters").json()["delay_s"] == 0.0
    naive = {armed: rider_sine_rms(client, c, armed) for armed in (False, True)}
    # The RMS of these sequential runs is not compared: they are different samples, and
    # with the stop predictor one run's spread exceeds the gain; on identical samples see
    # test_friction_by_direction_lowers_the_error_on_the_same_idle_samples.
    for armed in (False, True):
        for name in ("rider_torque_luenberger_nm", "rider_torque_kalman_nm"):
            bias = name + " moving bias"
            assert naive[armed][bias] > 0.25 * (F_POS - F_NEG), (armed, bias, naive)
            assert aware[armed][bias] < 0.1 * (F_POS - F_NEG), (armed, bias, aware)
    # In RUN the total RMS is not compared here: at 5 ms the delay term changes it by less
    # than one run's spread from the next (0.66 vs 0.65 N m); on identical samples, where it
    # matters, see test_the_delay_term_keeps_the_kalman_on_a_late_rig_in_run.


def record(tmp_path, latency_s: float, armed: bool, ticks_n: int = 600):
    """One run of a 1 Hz, 5 N m rider sine on a rig ``latency_s`` late with 1.9 / 1.5 N m
    friction, motor off (IDLE) or in RUN; the settings, the tick and the samples."""
    from core.rider import RiderProfile

    params = replace(
        default_sim_params(),
        imperfections=RigImperfections(
            measurement_latency_s=latency_s, coulomb_pos_nm=F_POS, coulomb_neg_nm=F_NEG
        ),
    )
    settings = load_settings(paths={"data_dir": tmp_path})
    c = Console(settings, rig=SimulatedRig(params, lockstep=True), lockstep=True, with_viewer=False)
    try:
        ticks(c, 20)
        if armed:
            c.arm()
            ticks(c, 150)
        c.set_rider(RiderProfile("sine", torque_nm=5.0, frequency_hz=1.0))
        start = c.latest().seq
        ticks(c, ticks_n)
        samples = c.runtime.ring.read_since(start, limit=10000).samples
    finally:
        c.stop()
    assert {s.mode for s in samples} == {"RUN" if armed else "IDLE"}
    assert len(samples) == ticks_n
    return settings, c.dt, samples


def replay_rms(settings, dt, samples, coulomb_nm, delay_s: float) -> dict[str, float]:
    """The live bank's observers, designed with ``coulomb_nm`` and ``delay_s``, replayed on
    ``samples`` (RUN.csv convention); RMS against the rig's true torque after 0.5 s."""
    from backend.control.blocks import (
        estimators_from_settings,
        estimators_initial,
        estimators_step,
    )
    from backend.rigfile import default_plant, load_handlebar_toml

    bank = estimators_from_settings(
        settings,
        plant=default_plant(),
        dt=dt,
        sensors=load_handlebar_toml(),
        coulomb_nm=coulomb_nm,
        delay_s=delay_s,
    )
    state = estimators_initial(bank, samples[0].steer_angle_rad, samples[0].motor_current_a)
    held, errors = 0.0, {"luenberger": [], "kalman": []}
    for k, s in enumerate(samples):
        state, est = estimators_step(bank, state, held, s.steer_angle_rad, s.motor_current_a)
        held = s.motor_voltage_v  # RUN.csv convention: held over the next period
        if k >= 50:
            for name, e in errors.items():
                e.append(getattr(est, name).rider_torque_nm - s.rider_torque_true_nm)
    return {name: float(np.sqrt(np.mean(np.square(e)))) for name, e in errors.items()}


def test_the_delay_term_keeps_the_kalman_on_a_late_rig_in_run(tmp_path):
    """One RUN on a rig 10 ms late with 1.9 / 1.5 N m friction, a 1 Hz rider sine; the banks
    with and without the identified delay replayed on the very same samples (the live
    bank's estimators, offline). Without it the Kalman reads the late response to its own
    command as a rider torque (RMS 1.12 N m); with it 0.69. The Luenberger, whose estimate is
    then of the torque 10 ms ago, gains nothing against the torque now (0.73 vs 0.68)."""
    latency = 0.010
    settings, dt, samples = record(tmp_path, latency, armed=True)
    with_delay = replay_rms(settings, dt, samples, (F_POS, F_NEG), latency)
    without = replay_rms(settings, dt, samples, (F_POS, F_NEG), 0.0)
    assert with_delay["kalman"] < 0.75 * without["kalman"], (with_delay, without)


def test_friction_by_direction_lowers_the_error_on_the_same_idle_samples(tmp_path):
    """Motor off on a rig 5 ms late with 1.9 / 1.5 N m friction: the banks designed with the
    identified friction by direction and without it (β_s both ways) replayed on the same
    samples: the aware one is better for both observers (0.50 / 0.39 N m against 0.52 /
    0.42, Luenberger / Kalman)."""
    settings, dt, samples = record(tmp_path, LATENCY_S, armed=False, ticks_n=300)
    mean = 0.5 * (F_POS + F_NEG)
    aware = replay_rms(settings, dt, samples, (F_POS, F_NEG), LATENCY_S)
    naive = replay_rms(settings, dt, samples, (mean, mean), 0.0)
    for name in ("luenberger", "kalman"):
        assert aware[name] < naive[name], (name, aware, naive)


def test_a_parameter_file_saved_before_issue_13_still_loads(tmp_path):
    (tmp_path / "parameters.json").write_text(
        json.dumps(
            {
                "inertia_kg_m2": 0.04,
                "viscous_nm_s_per_rad": 14.0,
                "coulomb_nm": 1.7,
                "provenance": {
                    "source": "identification",
                    "run_id": "r1",
                    "method": "lsq",
                    "applied_at": "2026-01-01T00:00:00+00:00",
                },
            }
        )
    )
    p = ParameterStore(tmp_path).load()
    assert p is not None
    assert p.friction_nm() == (1.7, 1.7) and p.delay_s == 0.0
    d = p.as_dict()
    assert (d["coulomb_pos_nm"], d["coulomb_neg_nm"], d["delay_s"]) == (1.7, 1.7, 0.0)


@pytest.mark.parametrize(
    "bad", [{"delay_s": -0.001}, {"delay_s": 0.5}, {"coulomb_pos_nm": 0.0}, {"coulomb_neg_nm": "x"}]
)
def test_a_saved_set_with_a_bad_new_key_is_refused_by_name(tmp_path, bad):
    from backend.control.parameters import ParameterStoreError

    body = {
        "inertia_kg_m2": 0.04,
        "viscous_nm_s_per_rad": 14.0,
        "coulomb_nm": 1.7,
        "provenance": {"source": "table1", "run_id": None, "method": None, "applied_at": "t"},
        **bad,
    }
    (tmp_path / "parameters.json").write_text(json.dumps(body))
    with pytest.raises(ParameterStoreError, match=next(iter(bad))):
        ParameterStore(tmp_path).load()
