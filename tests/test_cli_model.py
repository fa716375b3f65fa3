"""``countersteer model``: JSON contract, text report, argument errors."""

import json

import pytest

from backend.cli import main
from backend.model_report import model_report
from backend.sharp_config import load_sharp_params

KEYS = {"speed_m_s", "eigenvalues", "yaw_zeros", "yaw_initial_accel_per_nm"}


def _run(argv):
    """Exit code of ``countersteer`` whether it returns or exits (argparse errors exit)."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def test_json_is_one_object_with_the_fixed_keys(capsys):
    assert _run(["model", "--speed", "20", "--json"]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    report = json.loads(out)  # the whole output is one JSON document
    assert set(report) == KEYS
    assert report["speed_m_s"] == 20.0
    assert all(set(e) == {"real", "imag", "mode"} for e in report["eigenvalues"])
    assert all(set(z) == {"real", "imag"} for z in report["yaw_zeros"])
    modes = [e["mode"] for e in report["eigenvalues"]]
    assert modes == ["capsize", "weave", "weave", "wobble", "wobble", "steer", "tyre lag",
                     "tyre lag", "yaw/heading"]  # fmt: skip
    capsize = report["eigenvalues"][0]
    assert capsize["real"] > 0.0 and capsize["imag"] == 0.0  # slightly unstable at 20 m/s
    rhp = [z["real"] for z in report["yaw_zeros"] if z["real"] > 20.0]
    assert rhp == [pytest.approx(80.84, abs=0.05)]
    assert report["yaw_initial_accel_per_nm"] == pytest.approx(-0.0552, abs=5e-4)


def test_json_equals_model_report(capsys):
    assert _run(["model", "--speed", "12.5", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report == model_report(load_sharp_params(), 12.5)


def test_text_report(capsys):
    assert _run(["model", "--speed", "20"]) == 0
    out = capsys.readouterr().out
    expected = (
        "mode", "real [1/s]", "freq [Hz]", "damping", "stable", "wobble", "Torque->yaw zeros",
        "-0.05516", "weave     at   5.938 m/s", "capsize   at  10.338 m/s",
        "Every mode stable: 5.938-10.338 m/s",
    )  # fmt: skip
    for fragment in expected:
        assert fragment in out


@pytest.mark.parametrize("speed", ["0", "-1", "abc", "nan", "inf", "-0.0"])
def test_bad_speed_exits_2_with_one_line(capsys, speed):
    assert _run(["model", f"--speed={speed}", "--json"]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert len(err.splitlines()) == 1 and "--speed" in err


def test_missing_speed_exits_2_with_one_line(capsys):
    assert _run(["model"]) == 2
    assert len(capsys.readouterr().err.splitlines()) == 1


def test_bad_config_file_exits_2_with_one_line(capsys, tmp_path):
    bad = tmp_path / "machine.toml"
    bad.write_text("[rear_frame]\nM_r_kg = 1\n")
    assert _run(["model", "--speed", "20", "--config", str(bad)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.splitlines()) == 1 and "missing" in err


@pytest.mark.parametrize("speed", [0.0, -3.0, float("nan")])
def test_model_report_refuses_bad_speed(speed):
    with pytest.raises(ValueError, match="speed"):
        model_report(load_sharp_params(), speed)
