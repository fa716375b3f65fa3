"""Transparency controller (issue 12): analytic error decay, disturbance observer, linear
realizations against the step functions, registry, and the console in RUN on the sim rig."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.settings import load_settings
from core import controllers as ctl
from core import handlebar as hb
from core import pid
from core import transparency as tr
from core.registry import UnknownKindError

PLANT = hb.HandlebarParams.from_identified(
    J_eq=0.0415, beta_eq_prime=13.956, beta_s=1.734, R=0.4, L=0.4e-3, k_t=0.1, k_e=0.1, N_1=10.0
)
LINEAR = hb.HandlebarParams(**{**PLANT.__dict__, "beta_s": 0.0})
DT = 0.01


def _run_linear(c, reference, torque, n, preview=True):
    """transparency_step on the exact ZOH of eq. (12) (no friction), voltage held one period."""
    model = hb.discretize(LINEAR, DT)
    x = np.zeros(3)
    s = tr.transparency_initial_state(c, 0.0, 0.0)
    u = 0.0
    theta, d_hat = [], []
    for k in range(n):
        x = hb.step(model, x, tau_h=torque(k), u=u, tau_sp=0.0)
        s, out = tr.transparency_step(
            c, s, reference(k), reference(k + int(preview)), x[hb.X_THETA], x[hb.X_CURRENT], u
        )
        u = out.voltage_v
        theta.append(x[hb.X_THETA])
        d_hat.append(out.disturbance_nm)
    return np.array(theta), np.array(d_hat)


@pytest.mark.parametrize("order", [1, 2])
def test_tracking_error_decays_by_lambda_per_sample_once_the_dob_has_converged(order):
    """Nominal plant, constant rider torque: after the DOB has settled, an unforeseen reference
    step's error obeys e_{k+1} = λ e_k exactly (the design equation), λ = exp(−dt/T_e);
    foreseen (the bike's one-step preview), the bar lands on it in one sample."""
    gains = tr.TransparencyGains(0.02, 8.0, order, 1e6)
    c = tr.design_transparency(LINEAR, DT, gains)
    ref = lambda k: 0.0 if k < 200 else 0.01  # noqa: E731
    theta, _ = _run_linear(c, ref, lambda k: 7.0, 260)
    np.testing.assert_allclose(theta[200:], 0.01, rtol=1e-9)
    theta, d_hat = _run_linear(c, ref, lambda k: 7.0, 260, preview=False)
    assert d_hat[199] == pytest.approx(7.0, abs=1e-9)  # the DOB knows the rider torque
    assert abs(theta[199]) < 1e-9  # and the bar stays on the reference against it
    e = 0.01 - theta[200:230]  # θ_200 is before the new reference acts
    np.testing.assert_allclose(e[1:] / e[:-1], np.exp(-DT / 0.02), rtol=1e-6)


def _run_late(c, reference, torque, n, late_substeps, substeps=10, preview=True):
    """transparency_step on the linear plant whose angle and current are measured
    ``late_substeps · dt/substeps`` late (exact ZOH on the sub-step grid; voltage and rider
    torque held one period): an independent simulation of the delay the design assumes."""
    h = DT / substeps
    model = hb.discretize(LINEAR, h)
    x = np.zeros(3)
    past = [x] * (late_substeps + 1)  # plant states on the sub-step grid, newest last
    s = tr.transparency_initial_state(c, 0.0, 0.0)
    u = 0.0
    theta = []
    for k in range(n):
        for _ in range(substeps):
            x = hb.step(model, x, tau_h=torque(k), u=u, tau_sp=0.0)
            past = [*past[1:], x]
        seen = past[0]  # the state late_substeps sub-steps before t_k
        s, out = tr.transparency_step(
            c,
            s,
            reference(k),
            reference(k + int(preview)),
            seen[hb.X_THETA],
            seen[hb.X_CURRENT],
            u,
        )
        u = out.voltage_v
        theta.append(x[hb.X_THETA])
    return np.array(theta)


@pytest.mark.parametrize("late_substeps", [0, 4, 10, 13, 25])
@pytest.mark.parametrize("order", [1, 2])
def test_a_designed_delay_is_predicted_away_exactly(order, late_substeps):
    """Measurement d late (whole samples or a fraction), the design told d: once the DOB has
    the constant rider torque, a foreseen reference step is still landed in one sample and an
    unforeseen one decays by λ per sample: the state predictor brings the late estimate to the
    tick exactly (the bar's true angle is checked, not the controller's belief)."""
    delay_s = late_substeps * DT / 10
    c = tr.design_transparency(
        LINEAR, DT, tr.TransparencyGains(0.02, 8.0, order, 1e6), delay_s=delay_s
    )
    ref = lambda k: 0.0 if k < 200 else 0.01  # noqa: E731
    theta = _run_late(c, ref, lambda k: 7.0, 260, late_substeps)
    np.testing.assert_allclose(theta[200:], 0.01, rtol=1e-8)
    theta = _run_late(c, ref, lambda k: 7.0, 260, late_substeps, preview=False)
    assert abs(theta[199]) < 1e-9
    e = 0.01 - theta[200:230]
    np.testing.assert_allclose(e[1:] / e[:-1], np.exp(-DT / 0.02), rtol=1e-6)


def test_an_undesigned_delay_breaks_the_one_sample_landing():
    """The oracle above can fail: the same late measurement with the delay not designed in
    misses the foreseen reference."""
    c = tr.design_transparency(LINEAR, DT, tr.TransparencyGains(0.02, 8.0, 2, 1e6))
    ref = lambda k: 0.0 if k < 200 else 0.01  # noqa: E731
    theta = _run_late(c, ref, lambda k: 7.0, 260, 10)
    assert np.max(np.abs(theta[200:] - 0.01)) > 1e-4


def test_ramp_torque_needs_the_second_order_dob():
    """A ramping rider torque: the order-2 DOB tracks it without lag (the bar holds the
    reference); order 1 lags by a constant and leaves a standing error. The torque is a
    staircase (held over each sample), which a ramp model reads as the ramp through its
    mid-points: half a step ahead."""
    ramp = lambda k: 0.05 * k  # noqa: E731  N m per sample
    for order, tol in ((2, 1e-3), (1, None)):
        c = tr.design_transparency(LINEAR, DT, tr.TransparencyGains(0.01, 8.0, order, 1e6))
        theta, d_hat = _run_linear(c, lambda k: 0.0, ramp, 400)
        lag = ramp(399) - d_hat[-1]
        if tol is not None:
            assert abs(lag + 0.5 * 0.05) < tol and np.max(np.abs(theta[-50:])) < 1e-8
        else:
            assert lag > 0.1 and np.min(np.abs(theta[-50:])) > 1e-4  # a standing error


@pytest.mark.parametrize("horizon", [2, 3])
def test_horizon_n_voltage_lands_the_bar_n_samples_ahead(horizon):
    """Horizon N: the voltage chosen at the tick of an unforeseen reference step, held N
    samples on the exact ZOH of eq. (12) from the bar's true state (DOB converged on the
    rider's 7 N m), puts θ on r − λ^N (r − θ_k) exactly: the design equation."""
    c = tr.design_transparency(LINEAR, DT, tr.TransparencyGains(0.02, 8.0, 2, 1e6, horizon))
    model = hb.discretize(LINEAR, DT)
    x = np.zeros(3)
    s = tr.transparency_initial_state(c, 0.0, 0.0)
    u = 0.0
    r = 0.01
    for k in range(201):
        x = hb.step(model, x, tau_h=7.0, u=u, tau_sp=0.0)
        ref = 0.0 if k < 200 else r
        s, out = tr.transparency_step(c, s, ref, ref, x[hb.X_THETA], x[hb.X_CURRENT], u)
        u = out.voltage_v
    theta_k = x[hb.X_THETA]
    for _ in range(horizon):
        x = hb.step(model, x, tau_h=7.0, u=u, tau_sp=0.0)
    lam_n = np.exp(-horizon * DT / 0.02)
    assert x[hb.X_THETA] == pytest.approx(r - lam_n * (r - theta_k), abs=1e-9)
    assert c.stiffness_v_per_rad == pytest.approx((1 - lam_n) / c.theta_per_volt_ahead)


@pytest.mark.parametrize(
    ("horizon", "velocity_feedback", "smoothing", "delay_s"),
    [
        (1, 1.0, 0.0, 0.0),
        (2, 1.0, 0.0, 0.0),
        (3, 1.0, 0.0, 0.0),
        (1, 0.3, 0.0, 0.0),
        (2, 1.7, 0.4, 0.0),
        (1, 1.2, 0.6, 0.0),
        (1, 1.0, 0.0, 0.004),
        (1, 1.0, 0.0, 0.01),
        (2, 1.0, 0.0, 0.017),
        (1, 1.2, 0.3, 0.025),
    ],
)
def test_linear_realization_equals_the_step_function(
    horizon, velocity_feedback, smoothing, delay_s
):
    rng = np.random.default_rng(1)
    gains = tr.TransparencyGains(0.005, 8.0, 2, 1e9, horizon, velocity_feedback, smoothing)
    c = tr.design_transparency(PLANT, DT, gains, delay_s=delay_s)
    assert c.delay_samples == int(delay_s / DT + 1e-9)
    A, B, C, D = tr.linear_realization(c)
    s = tr.transparency_initial_state(c, 0.0, 0.0)
    xi = np.concatenate([s.z_hat, s.voltages_v])
    for _ in range(50):
        v = rng.normal(scale=[0.01, 1.0, 1.0, 0.01, 0.01])  # unsaturated: limit 1e9 V
        s, out = tr.transparency_step(c, s, v[3], v[4], v[0], v[1], v[2])
        u_lin = float((C @ xi + D @ v)[0])
        xi = A @ xi + B @ v
        np.testing.assert_allclose(xi, np.concatenate([s.z_hat, s.voltages_v]), atol=1e-12)
        assert out.voltage_v == pytest.approx(u_lin, rel=1e-9, abs=1e-9)


def test_pid_linear_realization_equals_pid_step():
    rng = np.random.default_rng(2)
    g = pid.PidGains(kp=100.0, ki=200.0, kd=0.5, derivative_filter_s=0.005, output_limit_v=1e9)
    A, B, C, D = pid.linear_realization(g, DT)
    s = pid.pid_initial_state(0.0)
    xi = np.zeros(2)  # [I_1, σ_1] after the initial state (θ_{-1} = 0)
    for _ in range(50):
        v = rng.normal(scale=[0.01, 1.0, 1.0, 0.01, 0.01])
        s, u = pid.pid_step(g, s, v[3], v[0], DT)
        u_lin = float((C @ xi + D @ v)[0])
        xi = A @ xi + B @ v
        assert u == pytest.approx(u_lin, rel=1e-9, abs=1e-9)
        assert xi[0] == pytest.approx(s.integral_v, rel=1e-9, abs=1e-12)


def test_gains_are_validated():
    for bad in (0, 11, 1.5, True):
        with pytest.raises(ValueError, match="horizon_samples"):
            tr.TransparencyGains(0.01, 8.0, 2, 24.0, bad)
    with pytest.raises(ValueError, match="dob_order"):
        tr.TransparencyGains(0.01, 8.0, 3, 24.0)
    for bad in (-0.1, 3.5, math.nan, True):
        with pytest.raises(ValueError, match="velocity_feedback"):
            tr.TransparencyGains(0.01, 8.0, 2, 24.0, 1, bad)
    for bad in (-0.1, 1.0, math.inf, True):
        with pytest.raises(ValueError, match="command_smoothing"):
            tr.TransparencyGains(0.01, 8.0, 2, 24.0, 1, 1.0, bad)
    with pytest.raises(ValueError, match="non-negative"):
        tr.TransparencyGains(-0.01, 8.0, 2, 24.0)
    with pytest.raises(ValueError, match="must be > 0"):
        tr.TransparencyGains(0.01, 0.0, 2, 24.0)
    with pytest.raises(ValueError, match=r"outside the unit circle|place"):
        tr.design_transparency(PLANT, DT, tr.TransparencyGains(0.01, 1e4, 2, 24.0))


def test_registry_lists_both_kinds_and_refuses_unknown():
    assert ctl.CONTROLLERS.names() == ("paper", "transparent")
    assert ctl.CONTROLLERS.default == "paper" == load_settings().controller.kind
    with pytest.raises(UnknownKindError, match="known: paper, transparent"):
        ctl.design_bank("magic", PLANT, DT, pid.default_gains(), tr.default_transparency_gains())


def test_inactive_pid_tracks_the_applied_voltage_for_a_bumpless_switch():
    """While the transparency controller drives, the PID's output follows the applied voltage,
    so a switch to `paper` starts from the voltage being applied (no jump)."""
    model = hb.discretize(LINEAR, DT)
    bank = ctl.design_bank(
        "transparent", LINEAR, DT, pid.default_gains(), tr.default_transparency_gains()
    )
    paper = ctl.ControllerBank("paper", bank.pid, bank.transparency)
    x, s, u = np.zeros(3), ctl.controller_initial(bank, 0.0, 0.0), 0.0
    for k in range(100):
        x = hb.step(model, x, tau_h=5.0, u=u, tau_sp=0.0)
        ref = 0.002 * np.sin(0.1 * k)
        s, out = ctl.controller_step(bank, s, ref, ref, x[2], x[1], u, DT)
        u = out.voltage_v
    x = hb.step(model, x, tau_h=5.0, u=u, tau_sp=0.0)
    ref = 0.002 * np.sin(0.1 * 100)
    _, as_transparent = ctl.controller_step(bank, s, ref, ref, x[2], x[1], u, DT)
    _, as_paper = ctl.controller_step(paper, s, ref, ref, x[2], x[1], u, DT)
    assert abs(u) > 1.0  # it is holding the rider's torque
    assert abs(as_paper.voltage_v - u) < 0.2 * abs(u)
    assert abs(as_transparent.voltage_v - u) < 0.2 * abs(u)
