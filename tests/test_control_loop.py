"""The control service driven tick by tick on the lockstep simulated rig (no threads, no sleeps).

Each step of the world is ``rig.advance()`` (the drive applies the last command for one period
and publishes a measurement) followed by ``runtime.tick()`` (the console reads, estimates,
controls and sends). The oracle for the torque estimates is the simulator's true rider torque.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from lockstep import run_ticks as run

from backend.console import Console, ConsoleError
from backend.control.telemetry import Mode
from backend.rig.sim_drive import FaultInjection, FaultKind
from backend.settings import load_settings
from core.rider import RiderProfile


@pytest.fixture
def console(make_lockstep):
    return make_lockstep(real_watchdogs=True)


def test_starts_idle_with_zero_command(console):
    samples = run(console, 20)
    assert all(s.mode == "IDLE" for s in samples)
    assert all(s.motor_voltage_v == 0.0 for s in samples)
    assert [s.seq for s in samples] == list(range(20))
    assert console.rig.drive.applied_voltage_v == 0.0


@pytest.fixture
def paper_console(make_lockstep):
    return make_lockstep(controller={"kind": "paper"})


def test_paper_fig8_fig9_rider_step(paper_console):
    """10 N m rider step in RUN under the paper's PID: the observer converges to it, the
    handlebar tracks δ (the transparency controller: tests/test_transparency.py)."""
    console = paper_console
    assert console.runtime.design.controller_kind == "paper"
    run(console, 20)
    assert console.arm() == ("armed", "RUN")
    run(console, 150)  # the arm blend (1 s) is over
    console.set_rider(RiderProfile(kind="step", torque_nm=10.0))
    samples = run(console, 300)
    t = np.array([s.time_s for s in samples])
    tau_hat = np.array([s.rider_torque_nm for s in samples])
    tau_true = np.array([s.rider_torque_true_nm for s in samples])
    theta = np.array([s.steer_angle_rad for s in samples])
    ref = np.array([s.steer_ref_rad for s in samples])
    assert all(s.mode == "RUN" for s in samples)
    assert np.allclose(tau_true[-100:], 10.0)
    t_step = t[np.argmax(tau_true > 5.0)]
    # Fig. 8: past the 0.2 s settling specification the estimate stays within 5 % of 10 N m
    after = t > t_step + 0.4
    assert np.max(np.abs(tau_hat[after] - 10.0)) < 0.5
    # Fig. 9: the rider's push moves the virtual bike, and the handlebar follows its δ once the
    # PID's integrator has taken up the rider's torque (~1 s at the default gains)
    assert np.max(np.abs(ref)) > 0.005, "the rider's torque must steer the virtual bike"
    late = t > t_step + 1.5
    assert np.max(np.abs(theta - ref)[late]) < 0.005
    assert np.max(np.abs(theta - ref)) < 0.06  # the push deflects the bar a few hundredths


def test_speed_change_between_ticks_keeps_state(console):
    run(console, 5)
    assert console.set_speed(30.0) == 30.0
    s = run(console, 1)[0]
    assert s.speed_m_s == 30.0
    with pytest.raises(ConsoleError) as exc:
        console.set_speed(-1.0)
    assert exc.value.status == 422


@pytest.mark.parametrize("mode", ["IDLE", "RUN", "IDENTIFY", "FAULT"])
def test_estop_from_every_mode_within_one_period(console, mode):
    run(console, 10)
    if mode == "RUN":
        console.arm()
    elif mode == "IDENTIFY":
        console.identification.start(duration_s=5.0)
    elif mode == "FAULT":
        console.rig.inject(FaultInjection(kind=FaultKind.NAN_VALUE, count=1))
    run(console, 3)
    assert console.runtime.status.mode.value == mode
    console.estop()
    console.rig.advance()
    s = console.runtime.tick()  # the very next tick
    assert s.mode == "ESTOP"
    assert s.motor_voltage_v == 0.0
    console.rig.advance()
    assert console.rig.drive.applied_voltage_v == 0.0
    assert console.rig.drive.drive_state in ("estop", "disabled")
    # latched until reset, and reset returns to IDLE
    assert run(console, 5)[-1].mode == "ESTOP"
    console.reset()
    assert console.runtime.status.mode is Mode.IDLE


@pytest.mark.parametrize(
    ("kind", "code"),
    [
        (FaultKind.NAN_VALUE, "SENSOR_NON_FINITE"),
        (FaultKind.OUT_OF_RANGE, "SENSOR_IMPLAUSIBLE"),
        (FaultKind.CORRUPT_CHECKSUM, "FRAME_CHECKSUM"),
        (FaultKind.FREEZE_COUNTER, "FRAME_COUNTER"),
        (FaultKind.BUS_OFF, "BUS_OFF"),
        (FaultKind.DRIVE_FAULT, "DRIVE_FAULT"),
    ],
)
def test_each_fault_trips_to_zero_command_within_one_period(console, kind, code):
    run(console, 10)
    console.arm()
    run(console, 20)
    console.rig.inject(FaultInjection(kind=kind))
    samples = run(console, 3 if kind is not FaultKind.DRIVE_FAULT else 15)
    tripped = [s for s in samples if s.mode == "FAULT"]
    assert tripped, f"{kind} did not trip"
    first = tripped[0]
    assert first.motor_voltage_v == 0.0  # the tick that detects it already sends zero
    assert console.runtime.status.fault.code.value in (code, "SENSOR_STALE")
    assert console.runtime.status.fault.remedy


def test_stale_sensor_trips_and_reset_waits_for_the_cause(console):
    run(console, 10)
    console.arm()
    run(console, 10)
    console.rig.inject(FaultInjection(kind=FaultKind.DROP))
    samples = run(console, 6)
    assert samples[-1].mode == "FAULT"
    n_ok = next(i for i, s in enumerate(samples) if s.mode == "FAULT")
    assert n_ok <= console.settings.rig.stale_periods + 1
    with pytest.raises(ConsoleError) as exc:
        console.reset()  # frames still dropped: the cause is present
    assert exc.value.code == "cause_present"
    console.rig.clear_injections()
    run(console, 3)
    console.reset()
    assert console.runtime.status.mode is Mode.IDLE


def test_refused_gains_change_nothing(console):
    run(console, 5)
    before = console.gains
    with pytest.raises(ConsoleError) as exc:
        console.set_gains(kp=1e5)
    assert exc.value.code == "unstable_gains"
    assert exc.value.extra["closed_loop_poles"]
    assert console.gains == before and console.runtime.design.pid == before


def test_gain_change_is_bumpless_while_running(console):
    run(console, 10)
    console.arm()
    console.set_rider(RiderProfile(kind="step", torque_nm=5.0))
    before = run(console, 100)[-1].motor_voltage_v
    console.set_gains(kp=console.gains.kp * 1.5)
    after = run(console, 1)[0].motor_voltage_v
    assert abs(after - before) < 1.0


def test_identification_run_recovers_and_applies(console):
    """A full (shortened) run: the well-excited parameters come back, applying them works."""
    run(console, 10)
    rec = console.identification.start(
        duration_s=30.0, validation_chirp_duration_s=6.0, validation_rectangle_duration_s=4.0
    )
    n = round(rec.duration_s / console.dt) + 5
    run(console, n)
    assert console.runtime.status.mode is Mode.IDLE
    rec = console.identification.wait(rec.run_id, timeout_s=60.0)
    assert rec.state == "done", rec.error
    res = rec.result
    truth = console.rig.params.plant
    best = res["methods"][res["default_method"]]
    assert best["viscous_nm_s_per_rad"] == pytest.approx(truth.beta_eq_prime, rel=0.02)
    assert best["coulomb_nm"] == pytest.approx(truth.beta_s, rel=0.02)
    params = console.identification.apply(rec.run_id)
    assert console.parameters == params
    assert console.param_store.load() == params
    assert params.provenance.run_id == rec.run_id
    s = run(console, 2)[-1]
    assert math.isfinite(s.rider_torque_nm)


def test_switching_the_active_observer_restarts_nothing(console, tmp_path):
    """Both observers run every tick: switching the active one keeps both estimates going, as
    on a twin console that did not switch (the switch changes the bike's input, so the
    two loops part by one tick of different voltage, and a stuck bar leaves the estimate
    free within ±β_s: 1 N m; a restart would be ~5 N m off)."""
    from backend.control.blocks import ObserverConfig

    twin = Console(
        load_settings(
            paths={"data_dir": tmp_path / "twin"},
            rig={"simulated_stale_after_periods": 3, "sim_drive_watchdog_periods": 3},
        ),
        lockstep=True,
        with_viewer=False,
    )
    try:
        for c in (console, twin):
            run(c, 10)
            c.arm()
            c.set_rider(RiderProfile(kind="step", torque_nm=5.0))
            run(c, 100)
        cfg = console.observer_config
        console.set_observer(
            ObserverConfig("kalman", cfg.settling_time_s, cfg.overshoot, cfg.poles)
        )
        twin.set_observer(twin.observer_config)  # same number of ticks, no switch
        after, same = run(console, 1)[0], run(twin, 1)[0]
    finally:
        twin.stop()
    assert console.runtime.design.observer_kind == "kalman"
    assert after.rider_torque_nm == after.rider_torque_kalman_nm
    assert abs(after.rider_torque_luenberger_nm - same.rider_torque_luenberger_nm) < 1.0
    assert abs(after.rider_torque_kalman_nm - same.rider_torque_kalman_nm) < 1.0
    assert abs(after.rider_torque_kalman_nm - 5.0) < 2.0  # converged, not restarted
    with pytest.raises(ConsoleError):
        console.set_observer(ObserverConfig("magic", 0.2, 0.05, None))
