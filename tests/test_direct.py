"""Direct estimate (eq. 17) and the observer-vs-direct comparison on the nonlinear rig."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import signal

from core import direct as dr
from core import friction as fr
from core import handlebar as hb
from core import observer as ob
from core.rider import RiderProfile
from core.rig_sim import RigSimParams, simulate

PAPER = hb.HandlebarParams.from_identified(
    J_eq=0.0415, beta_eq_prime=13.956, beta_s=1.734, R=0.4, L=0.4e-3, k_t=0.1, k_e=0.1, N_1=10.0
)
LINEAR = dataclasses.replace(PAPER, beta_s=0.0)
DT = 0.01


def linear_run(p, tau_h, u, dt=DT, tau_sp=None):
    """Exact discrete linear plant; inputs held over [t_k, t_k+1); samples at t_k."""
    model = hb.discretize(p, dt)
    n = len(u)
    tau_sp = np.zeros(n) if tau_sp is None else tau_sp
    x = np.zeros(3)
    theta, current = np.empty(n), np.empty(n)
    for k in range(n):
        current[k], theta[k] = x[hb.X_CURRENT], x[hb.X_THETA]
        x = hb.step(model, x, tau_h[k], u[k], tau_sp[k])
    return theta, current


def test_matched_cutoff_meets_the_observer_spec_on_a_step():
    """The SVF lags a slow torque like the observer (2ζ/ω_c = the spec's lag, measured on the
    observer itself), and its own step response meets the spec."""
    spec = ob.ObserverSpec()
    f_c = dr.matched_cutoff_hz(spec, DT)
    zeta = 0.7071
    obs = ob.design_luenberger(LINEAR, DT, spec)
    observer_lag = ob.torque_lag_s(LINEAR, obs.Ad, obs.gain, DT, 0.3)
    assert 2 * zeta / (2 * math.pi * f_c) == pytest.approx(observer_lag, rel=2e-3)  # 20.4 Hz
    d = dr.design_direct(LINEAR, DT, spec=spec)
    assert d.svf.cutoff_hz == pytest.approx(f_c)
    n, k0 = 150, 10
    tau = np.where(np.arange(n) >= k0, 10.0, 0.0)
    theta, current = linear_run(LINEAR, tau, np.zeros(n))
    est = dr.direct_replay(d, theta, current)
    t = (np.arange(n) - k0)[k0:] * DT
    settling, overshoot = ob.response_metrics(t, est["rider_torque_nm"][k0:], 10.0, band=0.02)
    assert settling <= spec.settling_time_s
    assert overshoot < spec.overshoot


def test_constant_torque_is_recovered_exactly_with_the_mechanical_damping():
    """Constant τ and voltage, no friction: θ becomes a ramp, i a constant, and eq. (17) with
    the MECHANICAL β_eq returns τ exactly. (With β'_eq the back-EMF damping would be counted
    twice: an error of N_1² k_t k_e / R · θ̇ = 2.5 θ̇ N m.)"""
    n = 300
    tau, u = np.full(n, 2.0), np.full(n, 3.0)
    theta, current = linear_run(LINEAR, tau, u)
    d = dr.design_direct(LINEAR, DT)
    est = dr.direct_replay(d, theta, current)
    np.testing.assert_allclose(est["rider_torque_nm"][-20:], 2.0, atol=1e-8)
    omega = est["velocity_rad_s"][-1]
    assert omega > 0.5  # the bar moves, so the damping matters
    wrong = est["rider_torque_nm"][-1] + LINEAR.back_emf_damping * omega
    assert abs(wrong - 2.0) > 1.0


def test_estimate_is_the_rider_torque_through_the_filter():
    """Linear plant, slowly varying rider torque and voltage: eq. (17) on the filtered signals
    equals H(s) applied to τ_h (the delays match).

    The one approximation is the triangle hold of the current: with the voltage held and
    L/R = 1 ms, the current jumps just after each sample and is nearly constant over the
    sample, so interpolating its samples linearly misplaces the motor torque by up to half a
    sample: ``N_1 k_t max|Δi| / 2``. That is the bound checked."""
    n = 600
    t = np.arange(n) * DT
    tau = 3.0 * np.sin(2 * np.pi * 0.7 * t) + 1.0
    u = 2.0 * np.sin(2 * np.pi * 0.4 * t)
    theta, current = linear_run(LINEAR, tau, u)
    d = dr.design_direct(LINEAR, DT)
    est = dr.direct_replay(d, theta, current)
    w = d.svf.omega_c
    H = signal.lti([w**2], [1.0, 2 * d.svf.zeta * w, w**2])
    _, through_h, _ = signal.lsim(H, tau, t, interp=False)  # τ[k] held over [t_k, t_k+1)
    err = est["rider_torque_nm"][100:] - through_h[100:]
    half_sample = LINEAR.N_1 * LINEAR.k_t * np.max(np.abs(np.diff(current))) / 2
    assert half_sample < 0.1  # N m, of a 3 N m amplitude
    assert np.max(np.abs(err)) <= half_sample
    # and the delay is right: shifting the oracle by one sample makes it clearly worse
    _, late, _ = signal.lsim(H, np.concatenate([[tau[0]], tau[:-1]]), t, interp=False)
    assert np.max(np.abs(est["rider_torque_nm"][100:] - late[100:])) > 2 * np.max(np.abs(err))


def test_known_friction_while_moving_is_removed():
    n = 300
    tau = np.full(n, 8.0)
    theta, current = linear_run(PAPER, tau, np.zeros(n), tau_sp=np.full(n, PAPER.beta_s))
    d = dr.design_direct(PAPER, DT)
    est = dr.direct_replay(d, theta, current)
    assert not est["stuck"][-200:].any()
    np.testing.assert_allclose(est["rider_torque_nm"][-20:], 8.0, atol=1e-6)


def test_blocked_handlebar_gives_the_band_centre():
    n = 100
    d = dr.design_direct(PAPER, DT)
    est = dr.direct_replay(d, np.full(n, 0.2), np.full(n, 3.0))
    assert est["stuck"].all()
    np.testing.assert_allclose(est["band_nm"], PAPER.beta_s)
    np.testing.assert_allclose(est["rider_torque_nm"], -PAPER.N_1 * PAPER.k_t * 3.0, atol=1e-9)


def nonlinear_run(rider, voltage, seed=7):
    p = RigSimParams(
        plant=PAPER,
        encoder_counts_per_rev=40000,
        current_noise_std_a=0.015,
        current_resolution_a=0.01,
        voltage_limit_v=24.0,
        current_limit_a=20.0,
    )
    sim = simulate(p, voltage, rider, DT, seed)
    # RUN.csv rows: the rest state at t = 0, then the samples; voltage_v[k] held after row k
    return {
        "voltage_v": np.concatenate([voltage, [0.0]]),
        "angle_rad": np.concatenate([[0.0], sim["angle_rad"]]),
        "current_a": np.concatenate([[0.0], sim["current_a"]]),
        "tau": np.concatenate([[0.0], sim["rider_torque_nm"]]),
        "stuck": np.concatenate([[True], sim["stuck"]]),
    }


def test_stepwise_equals_vectorized_replay_on_a_stick_slip_run():
    n = 400
    t = np.arange(n) * DT
    run = nonlinear_run(RiderProfile("sine", torque_nm=4.0, frequency_hz=0.6), 1.5 * np.sin(t))
    d = dr.design_direct(PAPER, DT)
    est = dr.direct_replay(d, run["angle_rad"], run["current_a"])
    s = dr.direct_initial_state(d, run["angle_rad"][0], run["current_a"][0])
    flips = np.count_nonzero(np.diff(est["stuck"].astype(int)))
    assert flips >= 4  # the run does stick and slip
    for k in range(len(run["angle_rad"])):
        s, e = dr.direct_step(d, s, run["angle_rad"][k], run["current_a"][k])
        assert e.stuck == est["stuck"][k]
        assert e.rider_torque_nm == pytest.approx(est["rider_torque_nm"][k], abs=1e-9)
        assert e.velocity_rad_s == pytest.approx(est["velocity_rad_s"][k], abs=1e-9)


def test_bad_design_inputs_are_refused():
    with pytest.raises(ValueError, match="Nyquist"):
        dr.design_direct(PAPER, DT, cutoff_hz=60.0)
    with pytest.raises(ValueError, match="beta_s"):
        dr.design_direct(PAPER, DT, friction=fr.FrictionParams(beta_s=0.5))
    with pytest.raises(ValueError, match="zeta"):
        dr.matched_cutoff_hz(ob.ObserverSpec(), DT, zeta=1.5)
    with pytest.raises(ValueError, match="non-empty"):
        dr.direct_replay(dr.design_direct(PAPER, DT), np.zeros(3), np.zeros(4))


# --------------------------------------------------------------- observer vs direct, same runs


def compare(run):
    """Errors of the Luenberger observer and the matched direct estimate on one run."""
    lu = ob.design_luenberger(PAPER, DT)
    d = dr.design_direct(PAPER, DT)
    obs = ob.observer_replay(lu, run["voltage_v"], run["angle_rad"], run["current_a"])
    dire = dr.direct_replay(d, run["angle_rad"], run["current_a"])
    return obs, dire


def rms(x):
    return float(np.sqrt(np.mean(x**2)))


def jitter(x):
    """White-noise std from the second difference (var Δ²x = 6σ²)."""
    return float(np.sqrt(np.mean(np.diff(x, 2) ** 2) / 6.0))


def test_observer_vs_direct_while_the_bar_moves_freely():
    """10 N m step, motor off: the bar slides (no sticking after the step). At equal bandwidth
    the two agree within a few per cent; neither is fundamentally better here."""
    n = 200
    run = nonlinear_run(RiderProfile("step", torque_nm=10.0, start_s=0.5), np.zeros(n))
    obs, dire = compare(run)
    late = slice(120, None)  # 0.7 s after the step: settled, moving
    assert not run["stuck"][late].any()
    e_obs = obs["rider_torque_nm"][late] - run["tau"][late]
    e_dir = dire["rider_torque_nm"][late] - run["tau"][late]
    # N m, of 10 N m (designed 3.3× faster than the 0.2 s bound since issue 13: more noise)
    assert rms(e_obs) < 0.1 and rms(e_dir) < 0.1
    # both smooth: the estimate's noise is far below the encoder's 0.2 N m per count-per-sample
    assert jitter(obs["rider_torque_nm"][late]) < 0.1
    assert jitter(dire["rider_torque_nm"][late]) < 0.1


def test_while_stuck_neither_estimator_beats_the_friction_band():
    """A 1 N m rider torque (< β_s) never moves the bar: the truth is unobservable within ±β_s.
    Both estimators report the band centre (−N_1 k_t i ≈ 0) and the band, so both are wrong
    by the whole 1 N m, and both stay inside the band they report."""
    n = 150
    run = nonlinear_run(RiderProfile("step", torque_nm=1.0, start_s=0.2), np.zeros(n))
    assert run["stuck"].all()
    obs, dire = compare(run)
    for est in (obs, dire):
        err = est["rider_torque_nm"][60:] - run["tau"][60:]
        assert est["stuck"][60:].all()
        assert np.all(np.abs(err) <= est["band_nm"][60:])
        assert rms(err) == pytest.approx(1.0, abs=0.05)


def test_observer_vs_direct_under_stick_slip():
    """Rider sine 5 N m at 0.5 Hz, motor off: the bar sticks at every reversal. Honest
    figures (see bench/bench_estimation.py): the errors concentrate within 0.25 s of sticking
    (about 5× the RMS elsewhere, for both); the observer, which continues its estimate's
    trend while the bar is stopped (core.friction.StopPredictor), is better than the direct
    estimate, which relaxes to the band's centre (0.41 and 0.50 N m; within 15 % of each
    other without the predictor); while truly stuck both errors stay within the band plus a
    little lag."""
    n = 600
    run = nonlinear_run(RiderProfile("sine", torque_nm=5.0, frequency_hz=0.5), np.zeros(n))
    obs, dire = compare(run)
    valid = np.arange(len(run["tau"])) >= 30
    stuck = run["stuck"]
    assert 0.1 < stuck[valid].mean() < 0.5
    near = np.convolve(stuck.astype(float), np.ones(51), mode="same") > 0  # ±0.25 s
    totals = {}
    for name, est in (("observer", obs), ("direct", dire)):
        err = est["rider_torque_nm"] - run["tau"]
        totals[name] = rms(err[valid])
        assert rms(err[valid & near]) > 3 * rms(err[valid & ~near])
        assert np.max(np.abs(err[valid & stuck])) < PAPER.beta_s + 0.2
    r_obs, r_dir = totals["observer"], totals["direct"]
    assert r_obs < r_dir
    plain = ob.design_luenberger(PAPER, DT, predict_while_stopped=False)
    est = ob.observer_replay(plain, run["voltage_v"], run["angle_rad"], run["current_a"])
    off = rms((est["rider_torque_nm"] - run["tau"])[valid])
    assert abs(off - r_dir) < 0.15 * max(off, r_dir)  # the same detector, the same ambiguity
    assert 0.3 < r_obs < 1.2  # the friction ambiguity, not noise, sets the level
