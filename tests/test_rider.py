"""Virtual rider profiles: analytic torque values and validation."""

import math

import pytest

from core.rider import RiderProfile, rider_torque


def test_hands_off_is_zero_everywhere():
    p = RiderProfile("hands_off", torque_nm=10.0)
    assert rider_torque(p, 5.0, 1.0, 2.0) == 0.0


def test_step_is_the_papers_10_nm_after_start():
    p = RiderProfile("step", torque_nm=10.0, start_s=1.0)
    assert rider_torque(p, 0.999, 0.0, 0.0) == 0.0
    assert rider_torque(p, 1.0, 0.0, 0.0) == 10.0
    assert rider_torque(p, 100.0, 3.0, -2.0) == 10.0


def test_sine_starts_at_zero_phase_at_start():
    p = RiderProfile("sine", torque_nm=4.0, start_s=2.0, frequency_hz=0.25)
    assert rider_torque(p, 2.0, 0.0, 0.0) == pytest.approx(0.0)
    assert rider_torque(p, 3.0, 0.0, 0.0) == pytest.approx(4.0)
    assert rider_torque(p, 5.0, 0.0, 0.0) == pytest.approx(-4.0)


@pytest.mark.parametrize("level", [6.0, -6.0])
def test_ramp_rises_at_rate_then_holds_the_ceiling(level):
    p = RiderProfile("ramp", torque_nm=level, start_s=1.0, ramp_rate_nm_per_s=4.0)
    assert rider_torque(p, 1.0, 0, 0) == 0.0
    assert rider_torque(p, 2.0, 0, 0) == pytest.approx(math.copysign(4.0, level))
    assert rider_torque(p, 2.5, 0, 0) == pytest.approx(level)
    assert rider_torque(p, 50.0, 0, 0) == pytest.approx(level)


def test_blocked_is_a_spring_damper_around_the_hold_angle():
    p = RiderProfile(
        "blocked", stiffness_nm_per_rad=200.0, damping_nm_s_per_rad=2.0, hold_angle_rad=0.1
    )
    assert rider_torque(p, 0.0, 0.1, 0.0) == 0.0
    assert rider_torque(p, 0.0, 0.15, 0.0) == pytest.approx(-10.0)
    assert rider_torque(p, 0.0, 0.1, -3.0) == pytest.approx(6.0)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"kind": "juggling"},
        {"kind": "step", "torque_nm": float("nan")},
        {"kind": "step", "start_s": float("inf")},
        {"kind": "blocked", "stiffness_nm_per_rad": -1.0},
        {"kind": "blocked", "damping_nm_s_per_rad": -0.5},
        {"kind": "sine", "frequency_hz": -1.0},
        {"kind": "ramp", "ramp_rate_nm_per_s": -1.0},
        {"kind": "step", "torque_nm": "10"},
    ],
)
def test_bad_profiles_raise(kwargs):
    with pytest.raises(ValueError):
        RiderProfile(**kwargs)


# --- The balancing rider -------------------------------------------------------------------

import numpy as np  # noqa: E402

from backend.sharp_config import load_sharp_params  # noqa: E402
from core import sharp  # noqa: E402
from core.rider import (  # noqa: E402
    BalanceWeights,
    balance_torque,
    balancing_closed_loop,
    design_balancing_rider,
)

SHARP = load_sharp_params()


def test_the_bike_alone_capsizes_at_20_m_s():
    """The oracle's premise: without a rider Sharp's machine is unstable at the paper's speed."""
    A, _ = sharp.continuous_model(SHARP, 20.0)
    assert max(np.linalg.eigvals(A[:8, :8]).real) > 0.05


@pytest.mark.parametrize("speed", [8.0, 20.0])
@pytest.mark.parametrize("lag_s", [0.0, 0.05, 0.1])
def test_balancing_rider_stabilises_the_bike_with_observer_lag(speed, lag_s):
    rider = design_balancing_rider(SHARP, speed)
    eig = balancing_closed_loop(SHARP, rider, torque_lag_s=lag_s)
    assert max(eig.real) < -0.5, eig


@pytest.mark.parametrize("speed", [8.0, 20.0])
def test_a_constant_10_nm_push_becomes_a_gentle_steady_turn(speed):
    """Final value: x_ss = -(A - B K)⁻¹ B τ; the weights promise ~1° of roll for 10 N m."""
    rider = design_balancing_rider(SHARP, speed)
    A, B = sharp.continuous_model(SHARP, speed)
    Acl = A[:8, :8] - np.outer(B[:8, 0], rider.gain)
    x_ss = -np.linalg.solve(Acl, B[:8, 0] * 10.0)
    assert 0.0 < abs(x_ss[sharp.PHI]) < math.radians(2.0)
    # in the steady turn the rider's feedback takes up most of the push
    assert balance_torque(rider, x_ss) == pytest.approx(-float(rider.gain @ x_ss))
    assert abs(10.0 + balance_torque(rider, x_ss)) < 2.0


def test_balance_torque_saturates_at_the_riders_strength():
    rider = design_balancing_rider(SHARP, 20.0, BalanceWeights(max_torque_nm=15.0))
    x = np.zeros(9)
    x[sharp.PHI] = 1.0
    assert abs(balance_torque(rider, x)) == 15.0
    assert balance_torque(rider, np.zeros(9)) == 0.0


def test_design_is_cached_per_speed():
    assert design_balancing_rider(SHARP, 12.0) is design_balancing_rider(SHARP, 12.0)
    assert design_balancing_rider(SHARP, 12.0) is not design_balancing_rider(SHARP, 13.0)


@pytest.mark.parametrize("bad", [{"balance": 1}, {"balance": "yes"}])
def test_balance_must_be_a_bool(bad):
    with pytest.raises(ValueError, match="balance"):
        RiderProfile("step", **bad)


@pytest.mark.parametrize(
    "bad", [{"roll_rad": 0.0}, {"torque_nm": -1.0}, {"max_torque_nm": math.nan}]
)
def test_bad_weights_raise(bad):
    with pytest.raises(ValueError):
        BalanceWeights(**bad)
