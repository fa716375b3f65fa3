"""Rider-torque estimation at any rate, fast rider inputs, imperfect rigs (issue 13, items 1,
2 and 6): the console's estimator bank (backend.control.blocks.estimators_from_settings with the
shipped settings) on runs of the rig simulator, the simulator's truth as the oracle."""

import numpy as np
import pytest

from backend.control.blocks import (
    estimators_from_settings,
    estimators_initial,
    estimators_step,
)
from backend.rigfile import default_plant, load_handlebar_toml
from backend.settings import load_settings
from core.rider import RiderProfile, rider_torque
from core.rig_sim import RigImperfections, RigSimParams, rig_initial_state, rig_step

PLANT = default_plant()
SENSORS = load_handlebar_toml()
SETTINGS = load_settings()


def bank(dt, **kwargs):
    return estimators_from_settings(SETTINGS, plant=PLANT, dt=dt, sensors=SENSORS, **kwargs)


def replay(rate_hz, duration_s, rider, voltage_v=0.0, imperfections=None, **kw):
    """Run the rig and the bank together, tick by tick as the console does."""
    dt = 1.0 / rate_hz
    p = RigSimParams(
        plant=PLANT,
        encoder_counts_per_rev=SENSORS.encoder_counts_per_rev,
        current_noise_std_a=SENSORS.current_noise_std_a,
        current_resolution_a=SENSORS.current_resolution_a,
        voltage_limit_v=24.0,
        current_limit_a=20.0,
        imperfections=imperfections or RigImperfections(),
    )
    b = bank(dt, **kw)
    rng = np.random.default_rng(2010)
    state = rig_initial_state()
    est_state = estimators_initial(b, 0.0, 0.0)
    n = round(duration_s * rate_hz)
    names = ("t", "luenberger", "kalman", "direct", "truth", "instant", "stuck")
    out = {k: np.empty(n) for k in names}
    held = 0.0
    for k in range(n):
        state, sample = rig_step(p, state, voltage_v, rider, dt, rng)
        est_state, est = estimators_step(b, est_state, held, sample.angle_rad, sample.current_a)
        held = voltage_v
        out["t"][k] = sample.time_s
        out["luenberger"][k] = est.luenberger.rider_torque_nm
        out["kalman"][k] = est.kalman.rider_torque_nm
        out["direct"][k] = est.direct.rider_torque_nm
        out["truth"][k] = sample.rider_torque_nm  # the mean over the sample: dt/2 old
        out["instant"][k] = rider_torque(  # the torque at the sample's own time
            rider, sample.time_s, sample.true_angle_rad, sample.true_omega_rad_s
        )
        out["stuck"][k] = est.luenberger.stuck or est.kalman.stuck or est.direct.stuck
    return out


def rms_after(out, name, t0=0.5, truth="truth"):
    keep = out["t"] >= t0
    return float(np.sqrt(np.mean((out[name][keep] - out[truth][keep]) ** 2)))


@pytest.mark.parametrize("rate_hz", [200.0, 1000.0])
def test_a_steadily_moving_bar_is_never_flagged_stuck_at_high_rates(rate_hz):
    """Issue 13: at 1 kHz a bar moving at 0.09 rad/s was flagged stuck for a whole second
    (a 3-sample window is 3 ms there). The window is now 30 ms at every rate."""
    u = (PLANT.beta_s + 0.05 * PLANT.beta_eq_prime) / PLANT.torque_per_volt  # 0.05 rad/s
    out = replay(rate_hz, 2.0, RiderProfile("hands_off"), voltage_v=u)
    assert not out["stuck"][out["t"] >= 0.5].any()


RIDER_3HZ = RiderProfile("sine", torque_nm=5.0, frequency_hz=3.0, start_s=0.2)


def test_three_hertz_rider_sine_within_1_nm():
    """Issue 13: a 3 Hz, 5 N m rider sine: observer RMS 3.3 N m. The default estimator
    (Luenberger, its pair at 0.17 of the 0.2 s bound, the stop predictor on) within 1.0 N m
    at 100 Hz against the torque at the sample's own time (0.905; the issue's oracle: its
    Kalman 0.9 N m is ours against it) and against the rig's mean over the sample (0.64)."""
    out = replay(100.0, 3.0, RIDER_3HZ)
    assert rms_after(out, "luenberger", truth="instant") < 1.0
    assert rms_after(out, "luenberger") < 1.0


def test_three_hertz_rider_sine_no_worse_at_higher_rates():
    """Issue 13 item 6, against the one truth every rate shares, the torque at the sample's
    time (the mean over the last sample is dt/2 old: 5 ms of lag credited to 100 Hz only):
    0.905 / 0.883 / 0.908 N m at 100 Hz / 200 Hz / 1 kHz. 2 % is left for the noise of one
    seed per rate."""
    at = {
        rate: rms_after(replay(rate, 3.0, RIDER_3HZ), "luenberger", truth="instant")
        for rate in (100.0, 200.0, 1000.0)
    }
    assert at[100.0] < 1.0, at
    assert at[200.0] <= at[100.0] * 1.02, at
    assert at[1000.0] <= at[100.0] * 1.02, at


def test_the_stop_predictor_is_what_brings_the_sine_within_1_nm():
    """The same run with the predictor off (the filter relaxing to the band's centre while
    the bar is stopped) is above 1 N m at 100 Hz: the gain is the predictor's, not the
    faster pair's alone."""
    out = replay(100.0, 3.0, RIDER_3HZ, predict_while_stopped=False)
    assert rms_after(out, "luenberger", truth="instant") > 1.0


# The step spec (0.2 s in the 2 % band noise-free, < 5 %) at 100 Hz, 200 Hz and 1 kHz with
# the default design: tests/test_observer.py::test_error_poles_are_the_designed_ones_and_...


def test_estimators_use_the_identified_delay_and_friction_by_direction():
    """A rig 5 ms late with 1.9 / 1.5 N m friction: the bank designed with them (what
    `estimate` does with PARAMS.json's delay_s, coulomb_pos_nm, coulomb_neg_nm) beats the
    one that ignores them, on a rider sine."""
    rider = RiderProfile("sine", torque_nm=5.0, frequency_hz=1.0, start_s=0.2)
    imp = RigImperfections(measurement_latency_s=0.005, coulomb_pos_nm=1.9, coulomb_neg_nm=1.5)
    naive = replay(100.0, 4.0, rider, imperfections=imp)
    aware = replay(100.0, 4.0, rider, imperfections=imp, coulomb_nm=(1.9, 1.5), delay_s=0.005)
    for name in ("luenberger", "kalman"):
        assert rms_after(aware, name) < rms_after(naive, name), name
