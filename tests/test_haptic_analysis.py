"""The whole-loop linear system (core.haptic_analysis) against the tick-by-tick simulation on
the nonlinear rig simulator (core.haptic_sim): two methods that must agree where the rig is
linear, and whose stability verdicts must agree where it is not."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from backend.sharp_config import load_sharp_params
from core import controllers as ctl
from core import friction as fr
from core import haptic, pid, sharp
from core import haptic_analysis as ha
from core import observer as ob
from core import transparency as tr
from core.haptic_sim import LoopBlocks, simulate_loop
from core.rider import RiderProfile
from core.rig_sim import RigImperfections, RigSimParams

DT = 0.01
PLANT = ob.HandlebarParams.from_identified(
    J_eq=0.0415, beta_eq_prime=13.956, beta_s=1.734, R=0.4, L=0.4e-3, k_t=0.1, k_e=0.1, N_1=10.0
)
LINEAR = replace(PLANT, beta_s=0.0)
SHARP = load_sharp_params()


UNSATURATED = replace(tr.default_transparency_gains(), output_limit_v=1e6)
UNSATURATED_PID = replace(pid.default_gains(), output_limit_v=1e6)


def _blocks(plant, kind, speed=20.0, gains=None, pid_gains=None):
    """The blocks as the console designs them; linear tests lift the output limits."""
    bank = ctl.design_bank(kind, plant, DT, pid_gains or UNSATURATED_PID, gains or UNSATURATED)
    return LoopBlocks(
        estimator=ob.design_luenberger(plant, DT, friction=fr.FrictionParams(plant.beta_s)),
        bank=bank,
        bike=sharp.discretize(SHARP, speed, DT),
        haptic=haptic.HapticParams(soft_limit_rad=10.0, blend_s=0.0, roll_limit_rad=10.0),
        voltage_limit_v=1e6,
        slew_rate_v_per_s=1e9,
    )


def _loop(plant, blocks, **kwargs):  # type: ignore[no-untyped-def]
    """The whole loop of ``blocks`` on ``plant`` at DT (kwargs: hands, delays)."""
    return ha.closed_loop(
        plant=plant,
        estimator=blocks.estimator,
        bike=blocks.bike,
        controller=ctl.realization(blocks.bank, DT),
        dt=DT,
        **kwargs,
    )


def _linear_rig(plant, internal_dt_s=2.5e-4):
    """The simulator with nothing nonlinear left: no friction, no noise, no quantization that
    matters (1e12 counts), limits out of reach."""
    return RigSimParams(
        plant=plant,
        encoder_counts_per_rev=10**12,
        current_noise_std_a=0.0,
        current_resolution_a=0.0,
        voltage_limit_v=1e6,
        current_limit_a=1e6,
        internal_dt_s=internal_dt_s,
    )


def _linear_trajectory(loop: ha.ClosedLoop, torque: np.ndarray, s0: np.ndarray):
    """θ and δ as recorded per tick: S_k = M S_{k−1} + b τ_{k+1} (the linear tick k sees the
    plant one sample later than the simulator's tick k: see the module docstring)."""
    s = s0
    theta, delta = [], []
    for k in range(torque.size - 1):
        theta.append(loop.theta_row @ s)
        s = loop.M @ s + loop.b * torque[k + 1]
        delta.append(loop.delta_row @ s)
    return np.array(theta), np.array(delta)


@pytest.mark.parametrize("kind", ["transparent", "paper"])
@pytest.mark.parametrize("delay", [0, 1])
def test_linear_loop_equals_tick_by_tick_simulation(kind, delay):
    """Rider-torque step on the linear rig: the matrix model and the real blocks run on the
    simulator give the same θ_h and δ at every tick (to rounding)."""
    blocks = _blocks(LINEAR, kind)
    _step_agrees(blocks, _linear_rig(LINEAR), delay, sim_delay_samples=delay)


def _step_agrees(  # type: ignore[no-untyped-def]
    blocks, rig, loop_delay_samples, *, sim_delay_samples=0, angle="steer_angle_rad", atol=1e-9
) -> None:
    """A 10 N m rider step: the simulator on ``rig`` and the matrix loop (measurement
    ``loop_delay_samples`` late) give the same θ_h (``angle`` of the trace) and δ per tick."""
    n = 150
    rider = RiderProfile("step", torque_nm=10.0, start_s=0.05)
    trace = simulate_loop(rig, blocks, rider, n, DT, delay_samples=sim_delay_samples)
    loop = _loop(LINEAR, blocks, delay_samples=loop_delay_samples)
    torque = np.array([10.0 if k >= 5 else 0.0 for k in range(n + 1)])
    theta, delta = _linear_trajectory(loop, torque, np.zeros(loop.M.shape[0]))
    # an unstable loop (the transparent one with an extra delay) grows into the reference
    # clamp (10 rad here): compare while everything is linear
    m = int(np.argmax(np.abs(trace.steer_ref_rad) > 1.0)) or n - 1
    angles = getattr(trace, angle)
    scale = np.max(np.abs(angles[:m]))
    assert scale > 1e-3 and m > 50
    np.testing.assert_allclose(angles[:m], theta[:m], atol=atol * scale)
    np.testing.assert_allclose(trace.steer_ref_rad[:m], delta[:m], atol=atol * scale)


@pytest.mark.parametrize(
    ("kind", "designed_s", "late_s"),
    [
        ("transparent", 0.004, 0.004),
        ("transparent", 0.01, 0.01),
        ("transparent", 0.013, 0.013),
        ("transparent", 0.01, 0.004),
        ("paper", 0.006, 0.006),
    ],
)
def test_a_late_measurement_and_a_delay_aware_design_agree_with_the_simulator(
    kind, designed_s, late_s
):
    """The rig simulator's own sub-sample measurement latency (``measurement_latency_s``)
    against the matrix model's fractional delay line; the estimator and the transparency
    controller designed for ``designed_s`` (their delay lines are part of the loop)."""
    blocks = _blocks(LINEAR, kind)
    c = blocks.bank.transparency
    blocks = replace(
        blocks,
        estimator=ob.with_delay(blocks.estimator, designed_s),
        bank=replace(
            blocks.bank,
            transparency=tr.design_transparency(LINEAR, DT, c.gains, delay_s=designed_s),
        ),
    )
    rig = replace(_linear_rig(LINEAR), imperfections=RigImperfections(measurement_latency_s=late_s))
    # the loop's θ row is the plant's angle at the tick; the trace's encoder angle is late
    _step_agrees(blocks, rig, late_s / DT, angle="true_angle_rad", atol=1e-8)


def test_hands_as_spring_damper_inertia_agree_with_the_simulator():
    """Hands (k, c) as the simulator's `blocked` grip around θ_hold, J_hand added to J_eq: the
    same as the linear loop with the hands in its rig model and the exogenous k θ_hold.
    The grip is explicit per internal step in the simulator, so agreement is to O(h)."""
    k, c, jh, hold = 300.0, 5.0, 0.03, 0.01
    blocks = _blocks(LINEAR, "transparent")
    sim_plant = replace(LINEAR, J_eq=LINEAR.J_eq + jh)
    rider = RiderProfile(
        "blocked", stiffness_nm_per_rad=k, damping_nm_s_per_rad=c, hold_angle_rad=hold
    )
    n = 120
    trace = simulate_loop(_linear_rig(sim_plant, 2.5e-5), blocks, rider, n, DT)
    hands = ha.Hands(k, c, jh)
    loop = _loop(LINEAR, blocks, hands=hands)
    torque = np.full(n + 1, k * hold)
    s0 = loop.b * torque[0]  # the first period, from rest with u = 0
    theta, delta = _linear_trajectory(loop, torque, s0)
    scale = np.max(np.abs(trace.steer_angle_rad))
    assert scale > 1e-3
    np.testing.assert_allclose(trace.steer_angle_rad[: n - 1], theta[: n - 1], atol=2e-3 * scale)
    np.testing.assert_allclose(trace.steer_ref_rad[: n - 1], delta[: n - 1], atol=2e-3 * scale)


def test_ideal_poles_without_hands_are_the_bikes():
    bike = sharp.discretize(SHARP, 20.0, DT)
    np.testing.assert_allclose(
        np.sort_complex(ha.ideal_poles(bike)),
        np.sort_complex(np.linalg.eigvals(bike.Ad[:8, :8])),
        atol=1e-9,
    )


def test_unstable_verdict_agrees_with_the_nonlinear_simulator():
    """A DOB far too fast for an extra sample of delay: the poles say unstable with a growth
    rate ln|z|/dt, and on the nonlinear rig (friction, sensors, limits) the oscillation grows;
    the shipped design with no extra delay is stable and stays small."""
    fast = tr.TransparencyGains(0.0, 15.0, 2, 24.0)
    blocks = _blocks(PLANT, "transparent", gains=fast, pid_gains=pid.default_gains())
    loop = _loop(PLANT, blocks, delay_samples=1)
    verdict = ha.loop_stability(loop, ha.ideal_poles(blocks.bike))
    assert not verdict.stable and verdict.rig_radius > 1.2
    rig = RigSimParams(PLANT, 40000, 0.015, 0.01, 24.0, 20.0)
    rider = RiderProfile("step", torque_nm=2.0, start_s=0.05)
    bad = simulate_loop(rig, blocks, rider, 200, DT, delay_samples=1)
    late = bad.steer_angle_rad[100:200] - np.mean(bad.steer_angle_rad[100:200])
    assert np.ptp(late) > 0.02  # a sustained oscillation, held only by the drive's limits
    # (saturated, it oscillates slower than the linear pole: the frequency is checked on the
    # linear rig, test_growth_rate_of_the_linear_rig_matches_the_largest_pole)
    good_blocks = _blocks(
        PLANT, "transparent", gains=tr.default_transparency_gains(), pid_gains=pid.default_gains()
    )
    good = ha.loop_stability(
        _loop(PLANT, good_blocks),
        ha.ideal_poles(good_blocks.bike),
    )
    assert good.stable
    ok = simulate_loop(rig, good_blocks, rider, 200, DT)
    assert np.max(np.abs(ok.steer_angle_rad - ok.steer_ref_rad)[50:]) < 0.005


def test_growth_rate_of_the_linear_rig_matches_the_largest_pole():
    """Unstable loop on the linear rig: the envelope grows per tick by the largest |z|."""
    fast = tr.TransparencyGains(0.0, 15.0, 2, 1e6)
    blocks = _blocks(LINEAR, "transparent", gains=fast)
    loop = _loop(LINEAR, blocks, delay_samples=1)
    radius = ha.loop_stability(loop, ha.ideal_poles(blocks.bike)).rig_radius
    rider = RiderProfile("step", torque_nm=1e-9, start_s=0.05)  # long before any limit
    trace = simulate_loop(_linear_rig(LINEAR), blocks, rider, 160, DT, delay_samples=1)
    env = np.abs(trace.voltage_v)
    assert np.max(env[:60]) < 1e5  # nothing reached a limit
    # a growing oscillation v_k = A r^k cos(ωk + φ) has v_k² − v_{k−1} v_{k+1} = A² r^{2k} sin²ω
    # exactly: its log is a line of slope 2 ln r (fitted where the largest mode dominates)
    v = trace.voltage_v
    k = np.arange(30, 58)
    e = v[k] ** 2 - v[k - 1] * v[k + 1]
    slope = np.polyfit(k, np.log(e), 1)[0]
    assert math.exp(slope / 2.0) == pytest.approx(radius, rel=5e-3)
    worst = max(ha.loop_stability(loop, ha.ideal_poles(blocks.bike)).poles, key=abs)
    k = np.arange(20, 60)
    late = trace.voltage_v[20:60] / radius ** (k - 20)  # the growth taken out
    f_sim = np.fft.rfftfreq(600, DT)[int(np.argmax(np.abs(np.fft.rfft(late, 600))))]
    assert f_sim == pytest.approx(abs(np.angle(worst)) / (2.0 * np.pi * DT), rel=0.05)


def test_delay_read_by_nobody_leaves_the_poles_of_the_undelayed_loop():
    """``delayed=()``: the delay line is filled but read by no block, so the loop's poles are
    those of the loop without delay plus the line's own (at 0); each path alone changes them."""
    blocks = _blocks(LINEAR, "transparent")
    base = np.sort_complex(_loop(LINEAR, blocks).poles)
    unread = _loop(LINEAR, blocks, delay_samples=1, delayed=())
    poles = unread.poles
    nonzero = np.sort_complex(poles[np.abs(poles) > 1e-9])
    np.testing.assert_allclose(nonzero, base[np.abs(base) > 1e-9], atol=1e-8)
    for path in (("estimator",), ("controller",)):
        one = np.sort_complex(_loop(LINEAR, blocks, delay_samples=1, delayed=path).poles)
        assert not np.allclose(one, np.sort_complex(poles), atol=1e-6)
    with pytest.raises(ValueError, match="delayed"):
        _loop(LINEAR, blocks, delay_samples=1, delayed=("bike",))
