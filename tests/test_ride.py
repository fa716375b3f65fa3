"""Riding the simulated rig by script: the balancing rider, the steering lock and reset-bike,
tick by tick on the lockstep rig (no threads, no sleeps)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from lockstep import run_ticks as run

from backend.console import ConsoleError
from backend.rig.sim_drive import FaultInjection, FaultKind
from core.rider import RiderProfile

LOCK = math.radians(34.0)


@pytest.fixture
def console(make_lockstep):
    c = make_lockstep()
    c.heartbeat("test")  # the operator is present (RUN needs a live lease)
    return c


@pytest.mark.parametrize(("speed_m_s", "seconds"), [(20.0, 120), (8.0, 30)])
def test_paper_step_rides_for_minutes_with_the_balancing_rider(console, speed_m_s, seconds):
    run(console, 20)
    if speed_m_s != console.settings.bike.speed_m_s:
        console.set_speed(speed_m_s)  # the rider is designed at the bike's speed
    assert console.arm() == ("armed", "RUN")
    run(console, 150)
    console.set_rider(RiderProfile(kind="step", torque_nm=10.0, balance=True))
    samples = run(console, round(seconds / console.dt))  # simulated time
    assert {s.mode for s in samples} == {"RUN"}, console.runtime.status.fault
    roll = np.array([s.roll_rad for s in samples])
    assert np.max(np.abs(roll)) < 0.1  # bounded far from the 1 rad fall
    # not a bike left alone: the push does lean it (the oracle below fails without a rider)
    assert np.max(np.abs(roll)) > 0.005
    assert np.all(np.isfinite([s.rider_torque_nm for s in samples]))
    assert np.max(np.abs([s.steer_angle_rad for s in samples])) < 0.1


def test_without_the_balancing_rider_the_step_falls_and_the_bar_stops_at_the_lock(console):
    run(console, 20)
    console.arm()
    run(console, 150)
    console.set_rider(RiderProfile(kind="step", torque_nm=10.0))
    samples = run(console, 1500)
    assert console.runtime.status.fault.code.value == "VIRTUAL_BIKE_FELL"
    angles = np.abs([s.steer_angle_rad for s in samples])
    assert np.max(angles) <= LOCK + 1e-3  # the encoder's count: never past the stop
    assert angles[-1] == pytest.approx(LOCK, abs=1e-3)  # the push holds it on the stop


def test_reset_bike_recovers_a_fall_and_arms_again_without_a_restart(console):
    run(console, 20)
    console.arm()
    run(console, 150)
    console.set_rider(RiderProfile(kind="step", torque_nm=10.0))
    run(console, 1500)
    assert console.runtime.status.mode.value == "FAULT"
    # the rider still pushes the bar onto its stop: nothing prevents a reset
    message, mode = console.reset_bike()
    assert mode == "IDLE" and "upright" in message
    console.set_rider(RiderProfile(kind="step", torque_nm=10.0, balance=True))
    assert console.arm() == ("armed", "RUN")
    samples = run(console, 3000)
    assert {s.mode for s in samples} == {"RUN"}
    assert np.max(np.abs([s.roll_rad for s in samples])) < 0.1


def test_reset_bike_in_run_puts_the_bike_upright(console):
    run(console, 20)
    console.arm()
    run(console, 150)
    console.set_rider(RiderProfile(kind="step", torque_nm=10.0))
    leaning = run(console, 150)[-1]
    assert abs(leaning.roll_rad) > 0.01
    assert console.reset_bike() == ("bike upright", "RUN")
    s = run(console, 1)[0]
    assert abs(s.roll_rad) < 1e-3 and abs(s.yaw_rate_rad_s) < 1e-2


def test_reset_bike_after_estop_and_refused_while_a_cause_holds(console):
    run(console, 20)
    console.arm()
    run(console, 20)
    console.estop()
    run(console, 3)
    assert console.reset_bike()[1] == "IDLE"
    assert console.arm()[1] == "RUN"
    console.rig.inject(FaultInjection(kind=FaultKind.DROP))
    run(console, 40)
    assert console.runtime.status.mode.value == "FAULT"
    with pytest.raises(ConsoleError) as exc:
        console.reset_bike()  # frames still dropped: refused, nothing changed
    assert exc.value.code == "cause_present"
    assert console.runtime.status.mode.value == "FAULT"
    console.rig.clear_injections()
    run(console, 15)
    assert console.reset_bike()[1] == "IDLE"
    assert console.arm()[1] == "RUN"
