"""``countersteer identify``: simulate → identify round trip, and every bad input refused."""

import json
import subprocess
import sys

import pytest

from backend.cli import main
from backend.runio import METHODS, read_params_json

TABLE1 = {"inertia_kg_m2": 0.0415, "viscous_nm_s_per_rad": 13.956, "coulomb_nm": 1.734}


@pytest.fixture(scope="module")
def chirp_run(tmp_path_factory):
    """The paper's identification run: 60 s chirp 0.1-2 Hz, 3 V, at 100 Hz, from the simulator."""
    directory = tmp_path_factory.mktemp("chirp")
    out = directory / "RUN.csv"
    assert main(["simulate", "--scenario", "chirp", "--out", str(out)]) == 0
    return out, directory / "RUN.rig.toml"


def test_round_trip_all_methods(chirp_run, tmp_path, capsys):
    run, rig = chirp_run
    capsys.readouterr()
    params = tmp_path / "PARAMS.json"
    code = main(["identify", str(run), "--rig", str(rig), "--method", "all", "--out", str(params)])
    assert code == 0
    printed = capsys.readouterr().out
    assert printed == params.read_text()
    result = read_params_json(params)
    assert result.method == "output-error"
    assert set(result.methods) == set(METHODS)
    assert result.values == result.methods["output-error"]
    for name in ("lsq", "output-error"):
        est = result.methods[name]
        assert est.viscous_nm_s_per_rad == pytest.approx(TABLE1["viscous_nm_s_per_rad"], rel=0.02)
        assert est.coulomb_nm == pytest.approx(TABLE1["coulomb_nm"], rel=0.02)
    for est in result.methods.values():  # accurate, or flagged
        for key, truth in TABLE1.items():
            if est.well_determined[key]:
                assert getattr(est, key) == pytest.approx(truth, rel=0.02)
    assert result.methods["lsq"].well_determined["inertia_kg_m2"] is False
    obj = json.loads(printed)
    assert obj["fit"]["error_budget"]["inertia_kg_m2"] >= 0.0


def test_default_method_is_output_error_and_single_method_has_no_sub_objects(chirp_run, capsys):
    run, rig = chirp_run
    capsys.readouterr()
    assert main(["identify", str(run), "--rig", str(rig)]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["method"] == "output-error"
    assert not set(METHODS) & set(obj)
    assert main(["identify", str(run), "--rig", str(rig), "--method", "lsq"]) == 0
    assert json.loads(capsys.readouterr().out)["method"] == "lsq"


def test_console_script_entry_point(chirp_run, tmp_path):
    """The installed ``countersteer`` command: exit 2 and one line for a missing file."""
    _, rig = chirp_run
    proc = subprocess.run(
        [sys.executable, "-m", "backend", "identify", str(tmp_path / "no.csv"), "--rig", str(rig)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "no.csv" in proc.stderr and "not found" in proc.stderr
    assert proc.stdout == ""


def _base_lines(run):
    return run.read_text().splitlines()


def _mutations(lines):
    header = lines[0]
    cols = header.split(",")
    angle = cols.index("angle_rad")

    def with_cell(row, col, value):  # lines[row] is line row + 1 of the file
        cells = lines[row].split(",")
        cells[col] = value
        return [*lines[:row], ",".join(cells), *lines[row + 1 :]]

    dropped = [",".join(c for i, c in enumerate(line.split(",")) if i != angle) for line in lines]
    time_col = cols.index("time_s")
    return {
        "missing column": (dropped, 1, "missing required column"),
        "non-numeric": (with_cell(10, angle, "abc"), 11, "not a number"),
        "nan": (with_cell(11, angle, "nan"), 12, "not a finite number"),
        "inf": (with_cell(12, cols.index("voltage_v"), "-inf"), 13, "not a finite number"),
        "non-monotonic": (with_cell(20, time_col, "0.1"), 21, "time_s must increase"),
        "jitter": (with_cell(30, time_col, "0.2935"), 31, "jitter"),
        "ragged": ([*lines[:40], lines[40] + ",1", *lines[41:]], 41, "cells"),
        "header only": (lines[:1], 1, "header only"),
        "empty": ([], 1, "empty file"),
    }


@pytest.mark.parametrize(
    "case",
    [
        "missing column",
        "non-numeric",
        "nan",
        "inf",
        "non-monotonic",
        "jitter",
        "ragged",
        "header only",
        "empty",
    ],
)
def test_bad_run_csv_exit_2_one_line_with_file_and_line_nothing_written(
    chirp_run, tmp_path, capsys, case
):
    run, rig = chirp_run
    lines, line, problem = _mutations(_base_lines(run))[case]
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + ("\n" if lines else ""))
    out = tmp_path / "PARAMS.json"
    capsys.readouterr()
    code = main(["identify", str(bad), "--rig", str(rig), "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 2
    assert captured.out == ""
    assert captured.err.count("\n") == 1
    assert f"{bad}:{line}: " in captured.err and problem in captured.err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv"]


def test_wrong_rate_against_rig_toml(chirp_run, tmp_path, capsys):
    run, rig = chirp_run
    fast = tmp_path / "fast.toml"
    fast.write_text(rig.read_text().replace("rate_hz = 100.0", "rate_hz = 200.0"))
    out = tmp_path / "PARAMS.json"
    capsys.readouterr()
    assert main(["identify", str(run), "--rig", str(fast), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{run}:6001: wrong rate" in err and "rate_hz = 200" in err
    assert not out.exists()


def test_bad_rig_toml(chirp_run, tmp_path, capsys):
    run, rig = chirp_run
    bad = tmp_path / "bad.toml"
    bad.write_text(rig.read_text().replace("gear_ratio", "gear_ration"))
    out = tmp_path / "PARAMS.json"
    capsys.readouterr()
    assert main(["identify", str(run), "--rig", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:" in err and "unknown key 'gear_ration'" in err and err.count("\n") == 1
    assert not out.exists()


def test_a_run_that_never_moves_is_refused(tmp_path, capsys):
    still = tmp_path / "still.csv"
    assert main(["simulate", "--scenario", "step", "--torque-nm", "1", "--duration", "2",
                 "--out", str(still)]) == 0  # fmt: skip
    out = tmp_path / "PARAMS.json"
    capsys.readouterr()
    rig = tmp_path / "still.rig.toml"
    assert main(["identify", str(still), "--rig", str(rig), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(still) in err and "did not move" in err and err.count("\n") == 1
    assert not out.exists()


def test_unwritable_out_is_one_line(chirp_run, tmp_path, capsys):
    run, rig = chirp_run
    capsys.readouterr()
    assert main(["identify", str(run), "--rig", str(rig), "--out", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err


# --- issue 13, item 7: files users write by hand, never a file estimate refuses -------------


def test_identify_refuses_a_non_physical_result_and_writes_nothing(
    chirp_run, tmp_path, capsys, monkeypatch
):
    """`identify --method lsq --out` could write a negative J that `estimate` then refused."""
    import dataclasses

    from core import identification as ide

    real = ide.identify_all

    def negative_inertia(*args, **kwargs):
        report = real(*args, **kwargs)
        bad = {
            m: dataclasses.replace(r, p=r.p * [-1.0, 1.0, 1.0]) for m, r in report.results.items()
        }
        return dataclasses.replace(report, results=bad)

    monkeypatch.setattr(ide, "identify_all", negative_inertia)
    run, rig = chirp_run
    out = tmp_path / "P.json"
    capsys.readouterr()
    code = main(["identify", str(run), "--rig", str(rig), "--method", "lsq", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert "non-physical" in err and "np.float64" not in err


def test_hand_written_params_with_three_values_and_a_bom_are_accepted(tmp_path):
    path = tmp_path / "PARAMS.json"
    path.write_text("\ufeff" + json.dumps(TABLE1), encoding="utf-8")
    params = read_params_json(path)
    assert params.method == "manual"
    assert params.values.inertia_kg_m2 == 0.0415
    assert params.values.friction_nm() == (1.734, 1.734) and params.values.delay_s == 0.0
    extra = {**TABLE1, "coulomb_pos_nm": 1.9, "coulomb_neg_nm": 1.5, "delay_s": 0.005}
    path.write_text(json.dumps(extra), encoding="utf-8")
    values = read_params_json(path).values
    assert values.friction_nm() == (1.9, 1.5) and values.delay_s == 0.005


def test_run_csv_with_a_bom_and_plain_numbers_in_messages(chirp_run, tmp_path, capsys):
    from backend.runio import read_run_csv

    run, _ = chirp_run
    lines = run.read_text().splitlines()
    bom = tmp_path / "bom.csv"
    bom.write_text("\ufeff" + "\n".join(lines[:200]) + "\n", encoding="utf-8")
    assert len(read_run_csv(bom)) == 199
    cells = lines[5].split(",")
    cells[0] = lines[3].split(",")[0]  # time goes back
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join([*lines[:5], ",".join(cells), *lines[6:50]]) + "\n")
    with pytest.raises(Exception) as info:
        read_run_csv(bad)
    assert "np.float64" not in str(info.value) and "time_s must increase" in str(info.value)
