"""The stop predictor (core.friction.StopPredictor): what the rider-torque estimate says
while the encoder shows no motion. Oracles: the rule written out by hand (anchor + slope ·
time, clipped to the band), and the observer's own estimate with the predictor off."""

import dataclasses
import math

import numpy as np
import pytest

from backend.rigfile import default_plant
from core import friction as fr
from core import observer as ob

DT = 0.01
COUNT = 2 * math.pi / 40000
P = fr.StopPredictor()


def run(angles, filtered, *, centre=0.0, half_band=1.7, stuck=None, voltage=None, dt=DT, p=P):
    s = fr.stop_predictor_initial_state(p, angles[0], filtered[0], dt)
    out = []
    for k, (a, f) in enumerate(zip(angles, filtered, strict=True)):
        s, r = fr.stop_predictor_step(
            p,
            s,
            count_rad=COUNT,
            angle_rad=a,
            filtered_nm=f,
            centre_nm=centre,
            half_band_nm=half_band,
            stuck=False if stuck is None else bool(stuck[k]),
            voltage_v=0.0 if voltage is None else float(voltage[k]),
            dt=dt,
        )
        out.append(r)
    return np.array(out)


def test_a_free_bar_that_stops_while_the_torque_falls_continues_the_trend_inside_the_band():
    """Drive idle since start-up, the bar moving a count per sample with the estimate falling
    at 50 N m/s, then stopped: from the last count on the report is τ_a − 50 (t − t_a), and
    never below the band's lower edge."""
    n_move, n_stop = 10, 30
    angles = np.concatenate([COUNT * np.arange(n_move), np.full(n_stop, COUNT * (n_move - 1))])
    filtered = 1.5 - 50.0 * DT * np.arange(n_move + n_stop)
    filtered[n_move:] = 1.0  # what the filter says after the stop does not matter
    got = run(angles, filtered)
    np.testing.assert_allclose(got[:n_move], filtered[:n_move])  # moving: the filter
    anchor = 1.5 - 50.0 * DT * (n_move - 1)
    since = np.arange(1, n_stop + 1)
    expected = np.clip(anchor - 50.0 * DT * since, -1.7, 1.7)
    gap = 2  # no count for 2 × the last interval (1 sample), at least 10 ms
    np.testing.assert_allclose(got[n_move : n_move + gap - 1], 1.0)  # not yet stopped
    np.testing.assert_allclose(got[n_move + gap - 1 :], expected[gap - 1 :], atol=1e-9)
    assert got[-1] == pytest.approx(-1.7)


def test_a_bar_the_drive_moved_just_before_it_stopped_keeps_its_estimate():
    """The drive commanded until 0.5 s before the last count (less than idle_settle_s): the
    bar was moved by the drive and stopped against the rider, whose torque is held at its
    value at the last count, whatever the filter's trend was."""
    n_move, n_stop = 60, 30
    angles = np.concatenate([COUNT * np.arange(n_move), np.full(n_stop, COUNT * (n_move - 1))])
    filtered = 1.5 - 5.0 * DT * np.arange(n_move + n_stop)
    voltage = np.zeros(n_move + n_stop)
    voltage[:10] = 3.0
    got = run(angles, filtered, voltage=voltage)
    assert abs(filtered[n_move - 1]) < 1.7  # inside the band: the hold is not a clip
    assert np.all(got[n_move + 1 :] == filtered[n_move - 1])


def test_while_the_drive_commands_the_filter_is_reported():
    """A controller holding the bar sets the balance: no prediction while |u| > idle."""
    n_move, n_stop = 10, 30
    angles = np.concatenate([COUNT * np.arange(n_move), np.full(n_stop, COUNT * (n_move - 1))])
    filtered = np.linspace(1.0, 0.0, n_move + n_stop)
    voltage = np.full(n_move + n_stop, 2.0)
    np.testing.assert_array_equal(run(angles, filtered, voltage=voltage), filtered)


def test_before_the_first_count_and_inside_a_gap_the_filter_is_reported():
    angles = np.zeros(50)
    filtered = np.linspace(0.0, 1.0, 50)
    np.testing.assert_array_equal(run(angles, filtered, stuck=np.ones(50)), filtered)


def test_the_estimate_is_clipped_to_the_band_around_the_holding_torque():
    """Clipped to ``[c − b, c + b]``, with ``c`` the torque that holds the bar."""
    angles = np.concatenate([COUNT * np.arange(0, 20, 2), np.full(10, COUNT * 18)])
    filtered = np.full(20, 5.0)
    got = run(angles, filtered, centre=2.0, half_band=1.0)
    assert np.all(got[11:] == 3.0)


def test_non_finite_inputs_give_nan_and_keep_the_state():
    s = fr.stop_predictor_initial_state(P, 0.0, 0.0, DT)
    kw = dict(count_rad=COUNT, centre_nm=0.0, half_band_nm=1.0, stuck=True, voltage_v=0.0, dt=DT)
    s2, r = fr.stop_predictor_step(P, s, angle_rad=math.nan, filtered_nm=0.0, **kw)
    assert math.isnan(r) and s2 == s


@pytest.mark.parametrize(
    "kwargs",
    [
        {"gap_factor": 0.5},
        {"gap_min_s": -1.0},
        {"trend_window_s": math.nan},
        {"idle_voltage_v": -0.1},
        {"idle_settle_s": math.inf},
    ],
)
def test_bad_parameters_are_refused(kwargs):
    with pytest.raises(ValueError):
        fr.StopPredictor(**kwargs)


def test_on_by_default_only_where_dry_friction_dominates():
    plant = default_plant()
    assert ob.design_luenberger(plant, DT).stop_predictor is not None
    no_dry = fr.FrictionParams(beta_s=0.0)
    frictionless = ob.design_luenberger(dataclasses.replace(plant, beta_s=0.0), DT, friction=no_dry)
    assert frictionless.stop_predictor is None
