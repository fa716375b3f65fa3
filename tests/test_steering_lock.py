"""The simulated rig's steering lock: a mechanical end stop, checked against the lock-free run."""

import dataclasses
import math

import numpy as np
import pytest

from core import handlebar as hb
from core.rider import RiderProfile
from core.rig_sim import RigSimParams, rig_initial_state, rig_step, simulate

PLANT = hb.HandlebarParams.from_identified(
    J_eq=0.0415, beta_eq_prime=13.956, beta_s=1.734, R=0.4, L=0.4e-3, k_t=0.1, k_e=0.1, N_1=10.0
)
DT = 0.01
LOCK = math.radians(34.0)


def rig(plant=PLANT, lock=LOCK):
    return RigSimParams(
        plant=plant,
        encoder_counts_per_rev=2**40,
        current_noise_std_a=0.0,
        current_resolution_a=0.0,
        voltage_limit_v=24.0,
        current_limit_a=20.0,
        steering_lock_rad=lock,
    )


@pytest.mark.parametrize("torque", [10.0, -10.0])
@pytest.mark.parametrize("plant", [PLANT, dataclasses.replace(PLANT, beta_s=0.0)])
def test_pushed_bar_stops_dead_at_the_lock_and_matches_the_free_run_until_then(torque, plant):
    push = RiderProfile("step", torque_nm=torque)
    volts = np.zeros(300)
    free = simulate(rig(plant, lock=math.inf), volts, push, DT, seed=1)
    locked = simulate(rig(plant), volts, push, DT, seed=1)
    # the oracle: the free run passes the lock; until then the two runs are the same
    k = int(np.argmax(np.abs(free["true_angle_rad"]) > LOCK))
    assert k > 0 and abs(free["true_angle_rad"][-1]) > 2 * LOCK
    np.testing.assert_allclose(locked["true_angle_rad"][:k], free["true_angle_rad"][:k], atol=1e-12)
    # from the sample that reaches it on, the bar rests on the stop, exactly
    after = locked["true_angle_rad"][k:]
    assert np.all(after == math.copysign(LOCK, torque))
    assert np.all(locked["true_omega_rad_s"][k:] == 0.0)
    assert np.all(locked["stuck"][k + 1 :])
    assert np.max(np.abs(locked["true_angle_rad"])) <= LOCK


def test_bar_leaves_the_stop_when_the_torque_turns_inwards_beyond_friction():
    p = rig()
    rng = np.random.default_rng(0)
    s = rig_initial_state(LOCK)  # resting on the right-hand stop
    # outward push and an inward one below β_s: held by the stop / by friction
    for torque in (10.0, -0.5 * PLANT.beta_s):
        s, sample = rig_step(p, s, 0.0, RiderProfile("step", torque_nm=torque), DT, rng)
        assert sample.true_angle_rad == LOCK and sample.stuck
    # inward beyond β_s: it moves back towards the centre
    s, sample = rig_step(p, s, 0.0, RiderProfile("step", torque_nm=-10.0), DT, rng)
    assert sample.true_angle_rad < LOCK and sample.true_omega_rad_s < 0.0


def test_offset_torque_adds_to_the_profile():
    p = rig(lock=math.inf)
    a = simulate(p, np.zeros(50), RiderProfile("step", torque_nm=5.0), DT, seed=3)
    rng = np.random.default_rng(3)
    s = rig_initial_state()
    angles = []
    for _ in range(50):
        s, sample = rig_step(p, s, 0.0, RiderProfile("step", torque_nm=2.0), DT, rng, offset_nm=3.0)
        angles.append(sample.true_angle_rad)
    np.testing.assert_allclose(angles, a["true_angle_rad"], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("lock", [0.0, -1.0, float("nan"), True])
def test_bad_lock_raises(lock):
    with pytest.raises(ValueError, match="steering_lock_rad"):
        rig(lock=lock)


def test_shipped_config_has_a_34_degree_lock_inside_the_soft_limit():
    from backend.rig.sim_drive import default_sim_params

    assert default_sim_params().steering_lock_rad == pytest.approx(LOCK)
    from backend.settings import load_settings

    assert default_sim_params().steering_lock_rad < load_settings().safety.steer_soft_limit_rad
