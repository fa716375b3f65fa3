"""``countersteer estimate``: round trips, equality with the online estimators, bad input."""

from __future__ import annotations

import csv
import shutil

import numpy as np
import pytest

from backend import runio
from backend.cli import main
from backend.paths import config_dir
from backend.rigfile import default_plant, load_handlebar_toml
from backend.settings import load_settings
from core import direct as dr
from core import observer as ob
from core.rider import RiderProfile
from core.rig_sim import rig_sim_params_from_config, simulate

COLUMNS = [
    "time_s",
    "rider_torque_nm",
    "rider_torque_direct_nm",
    "rider_torque_kalman_nm",
    "stuck",
    "rider_torque_band_nm",
]
DT = 0.01


def params_file(path, viscous=13.956):
    values = runio.ParamsEstimate(
        inertia_kg_m2=0.0415,
        viscous_nm_s_per_rad=viscous,
        coulomb_nm=1.734,
        inertia_std_kg_m2=None,
        viscous_std_nm_s_per_rad=None,
        coulomb_std_nm=None,
        well_determined={"inertia_kg_m2": True, "viscous_nm_s_per_rad": True, "coulomb_nm": True},
    )
    runio.write_params_json(path, runio.ParamsFile(method="lsq", values=values))
    return path


@pytest.fixture
def files(tmp_path):
    """A RUN.csv written here from the nonlinear simulator (rider sine, small voltage)."""
    plant = default_plant()
    sim_params = rig_sim_params_from_config(plant, load_handlebar_toml())
    n = 250
    t = np.arange(n) * DT
    voltage = 0.8 * np.sin(2 * np.pi * 1.3 * t)
    rider = RiderProfile("sine", torque_nm=4.0, frequency_hz=0.8)
    sim = simulate(sim_params, voltage, rider, DT, seed=3)
    run = tmp_path / "run.csv"
    runio.write_run_csv(
        run,
        {
            "time_s": t,
            "voltage_v": np.concatenate([voltage[1:], [0.0]]),  # held after each row
            "angle_rad": np.concatenate([[0.0], sim["angle_rad"][:-1]]),
            "current_a": np.concatenate([[0.0], sim["current_a"][:-1]]),
        },
    )
    rig = tmp_path / "rig.toml"
    shutil.copy(config_dir() / "rig.toml", rig)
    return {"run": run, "rig": rig, "params": params_file(tmp_path / "params.json")}


def estimate(files, *extra, out=None):
    argv = ["estimate", str(files["run"]), "--rig", str(files["rig"]), "--params"]
    argv += [str(files["params"])]
    if out is not None:
        argv += ["--out", str(out)]
    return main([*argv, *extra])


def read_est(path):
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    header, body = rows[0], rows[1:]
    return header, {name: np.array([float(r[i]) for r in body]) for i, name in enumerate(header)}


def test_round_trip_equals_the_online_estimators(files, tmp_path, capsys):
    out = tmp_path / "est.csv"
    assert estimate(files, out=out) == 0
    assert "wrote" in capsys.readouterr().out
    header, est = read_est(out)
    assert header == COLUMNS
    run = runio.read_run_csv(files["run"], rate_hz=100.0)
    assert len(est["time_s"]) == len(run)
    np.testing.assert_array_equal(est["time_s"], run.time_s)

    # the same designs the console builds from its settings, stepped from the same start
    plant, sensors, settings = default_plant(), load_handlebar_toml(), load_settings()
    spec = ob.ObserverSpec(
        settling_time_s=settings.observer.settling_time_s, overshoot=settings.observer.overshoot
    )
    angle_std, current_std = ob.measurement_noise_std(
        sensors.encoder_counts_per_rev, sensors.current_noise_std_a, sensors.current_resolution_a
    )
    lu = ob.design_luenberger(plant, DT, spec)
    ka = ob.design_kalman(
        plant,
        DT,
        angle_noise_std_rad=angle_std,
        current_noise_std_a=current_std,
        torque_random_walk_nm_per_sqrt_s=settings.observer.torque_random_walk_nm_per_sqrt_s,
    )
    di = dr.design_direct(plant, DT, cutoff_hz=settings.direct.derivative_cutoff_hz)
    s_lu = ob.observer_initial_state(lu, run.angle_rad[0], run.current_a[0])
    s_ka = ob.observer_initial_state(ka, run.angle_rad[0], run.current_a[0])
    s_di = dr.direct_initial_state(di, run.angle_rad[0], run.current_a[0])
    for k in range(len(run)):
        u = run.voltage_v[k - 1] if k else 0.0  # the console's voltage of the last period
        s_lu, e_lu = ob.observer_step(lu, s_lu, u, run.angle_rad[k], run.current_a[k])
        s_ka, e_ka = ob.observer_step(ka, s_ka, u, run.angle_rad[k], run.current_a[k])
        s_di, e_di = dr.direct_step(di, s_di, run.angle_rad[k], run.current_a[k])
        assert est["rider_torque_nm"][k] == e_lu.rider_torque_nm  # exact: same code, repr
        assert est["rider_torque_kalman_nm"][k] == e_ka.rider_torque_nm
        assert est["rider_torque_direct_nm"][k] == e_di.rider_torque_nm
        assert est["stuck"][k] == float(e_lu.stuck)
        assert est["rider_torque_band_nm"][k] == e_lu.band_nm
    # the run does stick and slip, so the stuck column is exercised both ways
    assert 0 < est["stuck"].sum() < len(run)
    assert set(np.unique(est["rider_torque_band_nm"])) == {0.0, plant.beta_s}
    # the vectorized direct replay agrees with the stepped one
    vec = dr.direct_replay(di, run.angle_rad, run.current_a)
    np.testing.assert_allclose(est["rider_torque_direct_nm"], vec["rider_torque_nm"], atol=1e-9)


def test_standard_output_when_no_out(files, capsys):
    assert estimate(files) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    assert lines[0] == ",".join(COLUMNS)
    assert len(lines) == 1 + 250


def test_observer_flags_change_the_observer_only(files, tmp_path):
    base, slow = tmp_path / "base.csv", tmp_path / "slow.csv"
    assert estimate(files, out=base) == 0
    assert estimate(files, "--settling-time", "0.6", "--overshoot", "0.02", out=slow) == 0
    _, a = read_est(base)
    _, b = read_est(slow)
    assert not np.allclose(a["rider_torque_nm"], b["rider_torque_nm"])
    np.testing.assert_array_equal(a["rider_torque_direct_nm"], b["rider_torque_direct_nm"])
    np.testing.assert_array_equal(a["rider_torque_kalman_nm"], b["rider_torque_kalman_nm"])
    # the slower observer is smoother
    assert np.std(np.diff(b["rider_torque_nm"])) < np.std(np.diff(a["rider_torque_nm"]))


def test_round_trip_with_countersteer_simulate(tmp_path, capsys):
    pytest.importorskip("backend.cli.simulate", reason="countersteer simulate not in this build")
    run = tmp_path / "step.csv"
    assert main(["simulate", "--scenario", "step", "--duration", "3", "--out", str(run)]) == 0
    rig = tmp_path / "step.rig.toml"
    assert rig.is_file()
    out = tmp_path / "est.csv"
    files = {"run": run, "rig": rig, "params": params_file(tmp_path / "params.json")}
    assert estimate(files, out=out) == 0
    capsys.readouterr()
    _, est = read_est(out)
    data = runio.read_run_csv(run)
    assert len(est["time_s"]) == len(data)
    # the simulator's truth in row k is the torque over [t_k, t_k+1): what row k+1 estimates
    truth = np.concatenate([[0.0], data.extras["rider_torque_true_nm"][:-1]])
    step_row = int(np.argmax(truth > 5.0))
    # 0.4 s after the step the bar slides, moving, until the steering lock stops it (then
    # the lock holds the rider's torque, which no estimator can see)
    from backend.rigfile import load_handlebar_toml

    lock = load_handlebar_toml().steering_lock_rad
    free = np.abs(data.extras["true_angle_rad"]) < 0.98 * lock
    settled = (np.arange(len(truth)) >= step_row + 40) & free
    assert settled.sum() > 20
    for name in ("rider_torque_nm", "rider_torque_direct_nm", "rider_torque_kalman_nm"):
        error = est[name][settled] - truth[settled]
        assert np.sqrt(np.mean(error**2)) < 0.3  # N m
        # before the step the bar is stuck: the truth (0) lies within the reported band
        before = slice(0, step_row - 1)
        assert np.all(np.abs(est[name][before]) <= est["rider_torque_band_nm"][before])
    # the observer and the direct estimate are smooth; the Kalman with the console's
    # q = 20 N m/√s is not (about 0.5 N m of jitter, bench/results/estimation.md)
    for name in ("rider_torque_nm", "rider_torque_direct_nm"):
        np.testing.assert_allclose(est[name][settled], truth[settled], atol=0.3)
    assert est["stuck"][: step_row - 1].all() and not est["stuck"][settled].any()


# ----------------------------------------------------------------------------- bad input


def run_lines(path):
    return path.read_text(encoding="utf-8").splitlines()


def write_lines(path, lines):
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _drop_current_column(lines):
    return [",".join(c for i, c in enumerate(line.split(",")) if i != 3) for line in lines]


def _cell(lines, row, col, value):
    cells = lines[row].split(",")
    cells[col] = value
    lines = list(lines)
    lines[row] = ",".join(cells)
    return lines


BAD_RUNS = {
    "missing column": (_drop_current_column, "missing required column(s) current_a", 1),
    "non-numeric": (lambda ls: _cell(ls, 5, 2, "abc"), "not a number", 6),
    "NaN": (lambda ls: _cell(ls, 7, 3, "nan"), "not a finite number", 8),
    "time not increasing": (lambda ls: _cell(ls, 10, 0, "0.05"), "time_s must increase", 11),
    "empty": (lambda ls: [], "empty file", 1),
    "header only": (lambda ls: ls[:1], "header only", 1),
}


@pytest.mark.parametrize("case", sorted(BAD_RUNS))
def test_bad_run_csv_is_one_line_exit_2_nothing_written(files, tmp_path, capsys, case):
    mutate, problem, line = BAD_RUNS[case]
    write_lines(files["run"], mutate(run_lines(files["run"])))
    out = tmp_path / "est.csv"
    assert estimate(files, out=out) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert f"{files['run']}:{line}:" in err[0] and problem in err[0]
    assert not out.exists()


def test_wrong_rate_is_refused(files, tmp_path, capsys):
    text = files["rig"].read_text(encoding="utf-8").replace("rate_hz = 100.0", "rate_hz = 200.0")
    files["rig"].write_text(text, encoding="utf-8")
    out = tmp_path / "est.csv"
    out.write_text("keep me\n", encoding="utf-8")
    assert estimate(files, out=out) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "wrong rate" in err[0] and str(files["run"]) in err[0]
    assert out.read_text(encoding="utf-8") == "keep me\n"  # untouched


def test_unknown_key_in_rig_toml(files, tmp_path, capsys):
    text = files["rig"].read_text(encoding="utf-8")
    files["rig"].write_text(text.replace("[motor]", "[motor]\nresistance = 0.4"), encoding="utf-8")
    assert estimate(files, out=tmp_path / "est.csv") == 2
    err = capsys.readouterr().err.strip()
    assert "unknown key 'resistance' in [motor]" in err and str(files["rig"]) in err
    assert not (tmp_path / "est.csv").exists()


def test_unknown_key_in_params_json(files, tmp_path, capsys):
    text = files["params"].read_text(encoding="utf-8")
    files["params"].write_text(text.replace('"fit"', '"fits"'), encoding="utf-8")
    assert estimate(files, out=tmp_path / "est.csv") == 2
    err = capsys.readouterr().err.strip()
    assert "unknown key 'fits'" in err and str(files["params"]) in err


def test_params_below_the_back_emf_damping(files, tmp_path, capsys):
    params_file(files["params"], viscous=1.0)
    assert estimate(files, out=tmp_path / "est.csv") == 2
    err = capsys.readouterr().err.strip()
    assert str(files["params"]) in err and "back-EMF" in err


@pytest.mark.parametrize(
    "flags, problem",
    [
        (["--settling-time", "-1"], "--settling-time must be a positive number"),
        (["--overshoot", "nan"], "--overshoot must be a positive number"),
        (["--settling-time", "0.015"], "two samples"),
        (["--overshoot", "1.5"], "overshoot must be in (0, 1)"),
        (["--direct-cutoff", "80"], "Nyquist"),
    ],
)
def test_bad_flags(files, tmp_path, capsys, flags, problem):
    assert estimate(files, *flags, out=tmp_path / "est.csv") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and problem in err[0]
    assert not (tmp_path / "est.csv").exists()


def test_missing_files(files, tmp_path, capsys):
    files["run"] = tmp_path / "nope.csv"
    assert estimate(files, out=tmp_path / "est.csv") == 2
    assert "nope.csv: file not found" in capsys.readouterr().err
