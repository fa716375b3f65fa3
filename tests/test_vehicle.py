"""The vehicle interface, proved by a second vehicle: the Whipple–Carvallo benchmark bicycle.

Oracles: the matrices and eigenvalues Meijaard et al. (2007) publish (transcribed in
test_sharp_model.py), eigenvalues of the published matrices at other speeds (an independent
computation: ours starts from the physical parameters), the exact-ZOH identity
``eig(Ad) = exp(eig(A) dt)``, and the loop run tick by tick on the lockstep rig.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from lockstep import run_ticks as run
from scipy.linalg import expm
from scipy.optimize import brentq
from test_sharp_model import (
    BENCH_C1,
    BENCH_CAPSIZE_SPEED,
    BENCH_EIG_5,
    BENCH_K0,
    BENCH_K2,
    BENCH_M,
    BENCH_WEAVE_SPEED,
    _benchmark_eigenvalues,
)

from backend.console import Console, ConsoleError
from backend.kinds import kinds_listing
from backend.settings import SettingsError, load_settings
from backend.sharp_config import load_sharp_params
from core import sharp, whipple
from core import vehicle as vh
from core.rider import RiderProfile, balancing_closed_loop, design_balancing_rider

BENCH = whipple.WhippleParams()
DT = 0.01


def test_matrices_from_the_physical_parameters_equal_the_published_ones():
    m = whipple.benchmark_matrices(BENCH)
    for ours, published in ((m.M, BENCH_M), (m.C1, BENCH_C1), (m.K0, BENCH_K0), (m.K2, BENCH_K2)):
        np.testing.assert_allclose(ours, published, rtol=1e-12, atol=1e-12)


def test_eigenvalues_at_5_m_s_equal_the_published_ones():
    ours = np.sort_complex(whipple.eigenvalues(BENCH, 5.0))
    np.testing.assert_allclose(ours, np.sort_complex(BENCH_EIG_5), atol=1e-9)


@pytest.mark.parametrize("speed", [0.5, 1.0, 3.0, 4.5, 6.0, 7.0, 10.0])
def test_eigenvalues_equal_the_published_matrices_at_other_speeds(speed):
    ours = np.sort_complex(vh.VEHICLES.get("whipple").eigenvalues(BENCH, speed))
    np.testing.assert_allclose(ours, _benchmark_eigenvalues(speed), atol=1e-9)


def test_weave_and_capsize_speeds_equal_the_published_ones():
    def weave(v):
        return max(z.real for z in whipple.eigenvalues(BENCH, v) if abs(z.imag) > 1e-9)

    def capsize(v):
        return min((z.real for z in whipple.eigenvalues(BENCH, v) if abs(z.imag) <= 1e-9), key=abs)

    assert brentq(weave, 4.0, 4.6, xtol=1e-10) == pytest.approx(BENCH_WEAVE_SPEED, abs=1e-5)
    assert brentq(capsize, 5.5, 6.5, xtol=1e-10) == pytest.approx(BENCH_CAPSIZE_SPEED, abs=1e-5)


@pytest.mark.parametrize("name", ["sharp1971", "whipple"])
def test_every_vehicle_is_discretized_exactly(name):
    params = load_sharp_params() if name == "sharp1971" else BENCH
    kind = vh.VEHICLES.get(name)
    A, B = kind.continuous_model(params, 5.0)
    model = vh.discretize(name, params, 5.0, DT)
    assert model.vehicle == name and model.C.shape == (len(vh.OUTPUTS), A.shape[0])
    # ZOH: Ad = e^{A dt}, Bd = ∫ e^{A s} ds B (the block exponential, computed independently)
    np.testing.assert_allclose(model.Ad, expm(A * DT), atol=1e-12)
    n = A.shape[0]
    big = np.zeros((n + 1, n + 1))
    big[:n, :n], big[:n, n:] = A, B
    np.testing.assert_allclose(model.Bd, expm(big * DT)[:n, n:], atol=1e-12)
    lam_d = np.sort_complex(np.linalg.eigvals(model.Ad[: kind.n_dynamic, : kind.n_dynamic]))
    lam_c = np.sort_complex(np.exp(kind.eigenvalues(params, 5.0) * DT))
    np.testing.assert_allclose(lam_d, lam_c, atol=1e-10)


def test_whipple_yaw_follows_the_no_slip_kinematics():
    """ψ̇ = (v δ + c δ̇) cos λ / w, and ψ integrates it: check against a steer-only motion."""
    model = whipple.discretize(BENCH, 5.0, DT)
    x = np.zeros(whipple.N_STATES)
    x[whipple.DELTA], x[whipple.DELTA_RATE] = 0.02, 0.1
    y = vh.outputs(model, x)
    cl = math.cos(BENCH.lam)
    assert y.yaw_rate_rad_s == pytest.approx((5.0 * 0.02 + BENCH.c * 0.1) * cl / BENCH.w)
    assert y.steer_angle_rad == 0.02 and y.steer_rate_rad_s == 0.1
    assert y.lateral_velocity_m_s == 0.0  # the rear contact cannot slip sideways


def test_the_balancing_rider_holds_the_bicycle_above_the_capsize_speed():
    open_loop = whipple.eigenvalues(BENCH, 8.0)
    assert max(z.real for z in open_loop) > 0.0  # capsize: the bicycle alone falls slowly
    rider = design_balancing_rider(BENCH, 8.0, vehicle="whipple")
    assert rider.gain.shape == (whipple.N_DYNAMIC,)
    assert max(z.real for z in balancing_closed_loop(BENCH, rider)) < 0.0


def test_the_registry_lists_both_vehicles_for_settings_api_and_dashboard():
    listing = kinds_listing()
    assert [c["name"] for c in listing["vehicles"]["choices"]] == ["sharp1971", "whipple"]
    assert listing["vehicles"]["default"] == "sharp1971"
    assert [c["name"] for c in listing["observers"]["choices"]] == ["luenberger", "kalman"]
    with pytest.raises(
        SettingsError,
        match=r"bike\.vehicle: .*unknown vehicle 'tandem': input should be 'sharp1971' or 'whip",
    ):
        load_settings(bike={"vehicle": "tandem"})


# The benchmark's own 5 m/s is refused for riding: with stiff hands (k ≥ 250 N m/rad) the
# paper loop oscillates there (|z| 1.018, the whole-loop check; arm refuses it like PUT
# /api/speed does). 8 m/s holds over the whole hand grid (|z| 0.987).
BICYCLE_SPEED = 8.0


@pytest.fixture
def bicycle(make_lockstep):
    return make_lockstep(
        real_watchdogs=True, bike={"vehicle": "whipple", "speed_m_s": BICYCLE_SPEED}
    )


def test_haptic_loop_runs_the_bicycle_tick_by_tick(bicycle):
    """Fig. 7 with the bicycle, tick by tick: a 2 N m rider step (above the bar's 1.7 N m dry
    friction) steers it into a lean, the bar follows δ.

    Oracle: an independent simulation of the benchmark's published matrices (eq. 5.3), exact
    ZOH, driven by the estimates the loop logged: its φ and δ equal the loop's telemetry.
    """
    c = bicycle
    assert c.runtime.design.bike.vehicle == "whipple"
    run(c, 20)
    before_arm = c.runtime.ring.latest().seq
    assert c.arm() == ("armed", "RUN")
    run(c, 120)  # past the 1 s arm blend
    c.set_rider(RiderProfile(kind="step", torque_nm=2.0))
    run(c, 150)  # 1.5 s: leaning in, still short of the roll limit
    samples = [s for s in c.runtime.ring.read_since(before_arm).samples if s.mode == "RUN"]
    assert len(samples) >= 270
    A = np.block(
        [[np.zeros((2, 2)), np.eye(2)],
         [-np.linalg.solve(BENCH_M, 9.81 * BENCH_K0 + BICYCLE_SPEED**2 * BENCH_K2),
          -np.linalg.solve(BENCH_M, BICYCLE_SPEED * BENCH_C1)]]
    )  # fmt: skip
    B = np.concatenate([[0.0, 0.0], np.linalg.solve(BENCH_M, [0.0, 1.0])])
    big = np.zeros((5, 5))
    big[:4, :4], big[:4, 4] = A, B
    E = expm(big * DT)
    Ad, Bd = E[:4, :4], E[:4, 4]
    x = np.zeros(4)  # armed upright and straight
    roll, delta = [], []
    for s in samples:
        x = Ad @ x + Bd * s.rider_torque_nm  # the estimate held over the tick
        roll.append(x[0])
        delta.append(x[1])
    np.testing.assert_allclose([s.roll_rad for s in samples], roll, rtol=0, atol=1e-9)
    t = np.array([s.time_s for s in samples])
    blended = t - t[0] > c.settings.safety.arm_blend_s + 0.05
    ref = np.array([s.steer_ref_rad for s in samples])
    np.testing.assert_allclose(ref[blended], np.array(delta)[blended], rtol=0, atol=1e-9)
    # the push steers the bicycle; the estimate finds the 2 N m within the Fig. 8 test's bound
    assert np.max(np.abs(ref[-30:])) > 0.1
    assert all(s.rider_torque_true_nm == pytest.approx(2.0) for s in samples[-30:])
    assert np.mean([s.rider_torque_nm for s in samples[-30:]]) == pytest.approx(2.0, abs=0.5)
    # the bar follows δ while it swings by ~0.3 rad: the push deflects it a few hundredths
    theta = np.array([s.steer_angle_rad for s in samples])
    assert np.max(np.abs(theta - ref)) < 0.06


def test_a_hard_push_lays_the_bicycle_down_and_the_loop_says_so(bicycle):
    """2 N m held: the bicycle countersteers into an ever deeper lean (linear model) until the
    roll limit latches VIRTUAL_BIKE_FELL and the motor command goes to zero."""
    c = bicycle
    run(c, 20)
    c.arm()
    run(c, 120)
    c.set_rider(RiderProfile(kind="step", torque_nm=2.0))
    samples = run(c, 400)
    fallen = [s for s in samples if s.mode == "FAULT"]
    assert fallen and fallen[0].fault_code == "VIRTUAL_BIKE_FELL"
    running = [s for s in samples if s.mode == "RUN"]
    assert running[-1].roll_rad < -0.9  # leaning left under a push to the right: countersteer
    assert all(s.motor_voltage_v == 0.0 for s in fallen[1:])


def test_vehicle_switch_refused_while_armed_and_eigenvalues_follow_the_speed(bicycle):
    c = bicycle
    run(c, 20)
    c.arm()
    run(c, 5)
    with pytest.raises(Exception, match="disarmed"):
        c.set_vehicle("sharp1971")
    assert c.runtime.design.bike.vehicle == "whipple" and c.vehicle_name == "whipple"
    c.disarm()
    run(c, 2)
    applied = []
    for speed in (2.0, 4.5, 6.0, 8.0):
        before = c.runtime.design.bike
        try:
            c.set_speed(speed)
        except ConsoleError as exc:
            # the whole-loop check (issue 12): with a stiff grip the paper's loop oscillates
            # on the slow bicycle; refused, nothing changed; the model it refused is checked
            assert exc.code == "unstable_loop", exc
            assert c.runtime.design.bike is before
            model = c._bike("whipple", speed)
        else:
            run(c, 1)
            model = c.runtime.design.bike
            applied.append(speed)
        lam = np.log(np.linalg.eigvals(model.Ad[:4, :4]).astype(complex)) / DT
        np.testing.assert_allclose(np.sort_complex(lam), _benchmark_eigenvalues(speed), atol=1e-6)
    assert 8.0 in applied
    with pytest.raises(ConsoleError, match="within"):
        c.set_speed(40.0)  # beyond the bicycle model's 30 m/s
    assert c.set_vehicle("sharp1971") == ("sharp1971", 8.0)
    run(c, 1)
    assert isinstance(c.runtime.design.bike, sharp.DiscreteSharp)
    assert c.vehicle_name == "sharp1971"


def test_the_api_lists_the_kinds_and_switches_the_vehicle(tmp_path):
    from fastapi.testclient import TestClient

    from backend.api import create_app
    from core.rider import RIDERS

    console = Console(load_settings(paths={"data_dir": tmp_path}), lockstep=True, with_viewer=False)
    with TestClient(create_app(console), base_url="http://127.0.0.1") as c:
        kinds = c.get("/api/kinds").json()
        assert [k["name"] for k in kinds["vehicles"]["choices"]] == ["sharp1971", "whipple"]
        assert [k["name"] for k in kinds["riders"]["choices"]] == list(RIDERS.names())
        assert kinds["estimators"]["default"] == "luenberger"
        assert c.get("/api/status").json()["vehicle"] == "sharp1971"
        r = c.put("/api/vehicle", json={"vehicle": "whipple"})
        assert r.status_code == 200, r.text
        assert r.json() == {"vehicle": "whipple", "speed_m_s": 20.0}
        assert c.get("/api/status").json()["vehicle"] == "whipple"
        bad = c.put("/api/vehicle", json={"vehicle": "tandem"})
        assert bad.status_code == 422 and c.get("/api/status").json()["vehicle"] == "whipple"
        assert c.put("/api/speed", json={"speed_m_s": 45.0}).status_code == 422  # bicycle: ≤ 30
        schemas = c.get("/openapi.json").json()["components"]["schemas"]
        assert schemas["VehicleBody"]["properties"]["vehicle"]["enum"] == ["sharp1971", "whipple"]
        assert schemas["RiderBody"]["properties"]["profile"]["enum"] == list(RIDERS.names())
        kind = schemas["ObserverUpdate"]["properties"]["kind"]["anyOf"][0]
        assert kind["enum"] == ["luenberger", "kalman"]
    console.stop()


def test_the_viewer_draws_the_bicycle_from_its_parameters():
    from backend.viewer import BikeGeometry

    g = BikeGeometry.of_vehicle("whipple", BENCH)
    assert g.wheelbase_m == pytest.approx(BENCH.w)  # rear contact to front contact
    assert g.caster_rad == BENCH.lam and g.front_wheel_radius_m == BENCH.r_F
    assert g.steer_axis_ground_x_m - g.front_contact_x_m == pytest.approx(BENCH.c)  # trail
    sharp_g = BikeGeometry.of_vehicle("sharp1971", load_sharp_params())
    assert sharp_g == BikeGeometry.from_sharp(load_sharp_params())
