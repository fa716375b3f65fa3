"""``countersteer report``: the figures and report.md, their numbers against independent
computations, bad targets, a missing matplotlib, atomic installation, determinism."""

from __future__ import annotations

import math
import struct
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from backend.cli import main
from backend.report import build, markdown
from backend.report import studies as st
from backend.rigfile import default_plant, load_handlebar_toml
from backend.settings import load_settings
from backend.sharp_config import load_sharp_params
from core import observer as ob
from core import pid, sharp
from core import sharp_analysis as sa

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _run(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse errors
        return int(exc.code)


# ------------------------------------------------------------------ the full command


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """One real run of the command into a directory that does not exist yet (nor its parent).

    The data the command computed are kept (a spy on ``build.load_inputs``) for the tests of
    the installation step.
    """
    root = tmp_path_factory.mktemp("report")
    out = root / "nested" / "report"
    captured = {}
    real = build.load_inputs

    def spy(*args, **kwargs):
        captured["data"] = real(*args, **kwargs)
        return captured["data"]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(build, "load_inputs", spy)
        started = time.perf_counter()
        code = _run(["report", "--out", str(out)])
        elapsed = time.perf_counter() - started
    assert code == 0
    return {"out": out, "root": root, "elapsed_s": elapsed, "data": captured["data"]}


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_SIGNATURE, f"{path.name} is not a PNG"
    assert head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def _row(report: str, label: str, after: str = "") -> list[str]:
    """Cells of the first markdown table row whose first cell is ``label``, after the line
    starting with ``after``."""
    lines = report.splitlines()
    if after:
        lines = lines[next(i for i, line in enumerate(lines) if line.startswith(after)) :]
    for line in lines:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("|") and cells[0] == label:
            return cells
    raise AssertionError(f"no table row {label!r} in report.md")


def _number(cell: str) -> float:
    return float(cell.replace("−", "-").split()[0])


@pytest.mark.slow
def test_command_writes_every_figure_as_a_sensible_png(generated):
    from matplotlib.image import imread

    from backend.report.figures import FIGURES

    out = generated["out"]
    # (how long it takes is the bench's business, not an assertion on a loaded machine)
    expected = {f.filename for f in FIGURES}
    assert {p.name for p in out.iterdir()} == expected | {"report.md"}
    # no build directory left beside the target
    assert [p.name for p in out.parent.iterdir()] == ["report"]
    for name in sorted(expected):
        path = out / name
        width, height = _png_size(path)
        assert 800 <= width <= 2500 and 500 <= height <= 2500, (name, width, height)
        assert path.stat().st_size > 30_000, name  # a drawn figure, not an empty canvas
        pixels = imread(path)[..., :3]
        ink = np.mean(np.any(pixels < 0.5, axis=-1))  # share of dark pixels: curves, text
        assert 0.005 < ink < 0.5, (name, ink)


@pytest.mark.slow
def test_report_shows_every_figure_with_a_caption(generated):
    report = (generated["out"] / "report.md").read_text(encoding="utf-8")
    assert len(markdown.FIGURE_FILES) == 12
    for name in markdown.FIGURE_FILES:
        assert f"]({name})" in report, name
        caption = next(line for line in report.splitlines() if line.startswith(f"`{name}`: "))
        assert len(caption) > 100, name
    for figure in ("Fig. 3", "Fig. 5", "Fig. 6", "Fig. 8", "Fig. 9", "Fig. 10", "Fig. 11"):
        assert f"### {figure} —" in report


@pytest.mark.slow
def test_report_numbers_agree_with_independent_computations(generated):
    report = (generated["out"] / "report.md").read_text(encoding="utf-8")
    p = load_sharp_params()
    # the right-half-plane zero and leading coefficient, next to the paper's
    zeros = sa.yaw_zeros(p, 20.0)
    rhp = max(z.real for z in zeros if z.real > 0.0 and abs(z.imag) < 1e-9)
    cells = _row(report, "right-half-plane zero of ψ/τ [rad/s]")
    assert _number(cells[1]) == 78.349
    assert _number(cells[2]) == pytest.approx(rhp, abs=5e-4)
    cells = _row(report, "leading numerator coefficient ψ̈(0⁺)/τ [rad/s² per N m]")
    assert _number(cells[1]) == -0.055
    assert _number(cells[2]) == pytest.approx(sa.yaw_initial_accel_per_nm(p), abs=5e-6)
    # weave and capsize stability changes
    changes = sa.stability_changes(p, 0.5, 60.0)
    for mode in ("weave", "capsize"):
        (speed,) = changes[mode]
        cells = _row(report, mode, after="### Stability against speed")
        assert _number(cells[1]) == pytest.approx(speed, abs=5e-4)
    # the capsize eigenvalue at 20 m/s
    capsize = next(m for m in sa.named_modes(p, 20.0) if m.name == "capsize")
    assert _number(_row(report, "capsize")[1]) == pytest.approx(capsize.real, abs=5e-4)
    # identification against the simulator's truth (Table 1)
    plant = default_plant()
    truth = _row(report, "simulator truth")
    assert _number(truth[1]) == pytest.approx(plant.J_eq, rel=1e-3)
    assert _number(truth[3]) == pytest.approx(plant.beta_eq_prime, rel=1e-4)
    for method in ("adaptive", "lsq", "output-error (default)"):
        cells = _row(report, method)
        j, beta = _number(cells[1]), _number(cells[3])
        assert _number(cells[2]) == pytest.approx(100 * (j / plant.J_eq - 1), abs=0.02)
        assert _number(cells[4]) == pytest.approx(100 * (beta / plant.beta_eq_prime - 1), abs=0.02)
    # PID poles of the configured gains
    settings = load_settings()
    gains = pid.PidGains(**settings.pid.model_dump())
    poles = pid.closed_loop_poles(plant, gains, 1.0 / settings.loop.rate_hz)
    assert _number(_row(report, "1 sample")[2]) == pytest.approx(max(abs(poles)), abs=5e-5)
    # the robustness grid's corners: one sample unknown to the transparent loop loses some,
    # one sample designed in none, nor one unknown to the robust tuning (the whole grid:
    # tests/test_haptic_delay.py)
    grid = report[report.index("Robustness grid (poles of the whole loop)") :]
    rows = {
        tuple(c.strip() for c in line.strip().strip("|").split("|")[:2]): line
        for line in grid.splitlines()[:16]
        if line.startswith("| transparent")
    }
    assert "| 0/64 |" in rows[("transparent", "extra delay 0")]
    assert "| 0/64 |" not in rows[("transparent", "extra delay 1")]
    assert "| 0/64 |" in rows[("transparent", "10 ms designed in")]
    assert "| 0/64 |" in rows[("transparent", "robust tuning, extra delay 1")]  # unknown to it
    # the three estimators, each with finite figures
    for name in st.ESTIMATORS:
        cells = _row(report, name)
        assert all(math.isfinite(_number(c)) for c in cells[1:4]), cells


@pytest.mark.slow
def test_failed_write_leaves_the_target_as_it_was(generated, tmp_path, monkeypatch):
    from backend.report import figures

    target = tmp_path / "existing"
    target.mkdir()
    (target / "notes.txt").write_text("mine", encoding="utf-8")
    (target / "report.md").write_text("old", encoding="utf-8")
    calls = []
    real_save = figures.save

    def failing_save(fig, path):
        calls.append(path.name)
        if len(calls) == 3:
            raise OSError(28, "No space left on device", str(path))
        real_save(fig, path)

    monkeypatch.setattr(figures, "save", failing_save)
    with pytest.raises(OSError):
        build.write_report(target, generated["data"])
    assert sorted(p.name for p in target.iterdir()) == ["notes.txt", "report.md"]
    assert (target / "report.md").read_text(encoding="utf-8") == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["existing"]  # build dir removed


# ------------------------------------------------------------------ bad input, fast


def _one_line_error(capsys) -> str:
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    return lines[0]


def test_out_that_is_a_file_exits_2_and_writes_nothing(tmp_path, capsys):
    target = tmp_path / "report.md"
    target.write_text("keep me", encoding="utf-8")
    assert _run(["report", "--out", str(target)]) == 2
    line = _one_line_error(capsys)
    assert "not a directory" in line and str(target) in line
    assert target.read_text(encoding="utf-8") == "keep me"
    assert [p.name for p in tmp_path.iterdir()] == ["report.md"]


def test_out_under_a_file_exits_2(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x", encoding="utf-8")
    assert _run(["report", "--out", str(blocker / "sub" / "dir")]) == 2
    assert "is not a directory" in _one_line_error(capsys)
    assert [p.name for p in tmp_path.iterdir()] == ["file"]


def test_missing_out_is_a_usage_error(capsys):
    assert _run(["report"]) == 2
    assert "--out" in capsys.readouterr().err


def test_missing_matplotlib_says_so_and_exits_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    target = tmp_path / "out"
    assert _run(["report", "--out", str(target)]) == 2
    assert "matplotlib" in _one_line_error(capsys)
    assert not target.exists()


# ------------------------------------------------------------------ pieces, fast


def test_install_into_a_new_or_an_existing_directory(tmp_path):
    def staged(name: str) -> Path:
        b = tmp_path / name
        b.mkdir()
        for f in ("a.png", "report.md"):
            (b / f).write_text(f"new {f}", encoding="utf-8")
        return b

    fresh = tmp_path / "fresh"
    build._install(staged(".b1"), fresh, ("a.png", "report.md"))
    assert sorted(p.name for p in fresh.iterdir()) == ["a.png", "report.md"]
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "a.png").write_text("old", encoding="utf-8")
    (existing / "notes.txt").write_text("mine", encoding="utf-8")
    build._install(staged(".b2"), existing, ("a.png", "report.md"))
    assert (existing / "a.png").read_text(encoding="utf-8") == "new a.png"
    assert (existing / "notes.txt").read_text(encoding="utf-8") == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["existing", "fresh"]


def test_figure_catalogues_agree():
    from backend.report.figures import FIGURES

    assert tuple(f.filename for f in FIGURES) == markdown.FIGURE_FILES


def test_sign_changes_of_a_sine_are_its_zeros():
    t = np.linspace(0.0, 3.0, 301)
    found = st.sign_changes(t, np.sin(np.pi * t + 0.1))
    assert found == pytest.approx([(k * np.pi - 0.1) / np.pi for k in (1, 2, 3)], abs=2e-5)


def test_estimator_metrics_of_a_first_order_response():
    """Settling of 10 (1 − e^{−t/T}) in the 5 % band is T ln 20; no overshoot; RMS analytic."""
    dt, T = 1e-3, 0.05
    t = np.arange(-0.2, 2.0, dt)
    truth = np.where(t > 0.0, 10.0, 0.0)
    est = np.where(t > 0.0, 10.0 * (1.0 - np.exp(-np.maximum(t, 0.0) / T)), 0.0)
    stuck = (t > 0.5) & (t < 1.0)
    m = st.estimator_metrics(t, truth, est, stuck, np.zeros_like(t), 10.0, 1.5)
    assert m.settling_s == pytest.approx(T * math.log(20.0), abs=dt)
    assert m.overshoot == 0.0
    rms = 10.0 * math.sqrt(T / 2.0 / 1.5)  # ∫ (10 e^{−t/T})² dt over the 1.5 s window
    assert m.rms_nm == pytest.approx(rms, rel=0.02)
    assert m.rms_stuck_nm < 1e-3 and m.stuck_share == pytest.approx(0.5 / 1.5, abs=0.01)
    assert m.rms_beyond_band_nm == pytest.approx(m.rms_nm)
    # a band as wide as the error hides all of it
    band = np.abs(est - truth)
    assert st.estimator_metrics(t, truth, est, stuck, band, 10.0, 1.5).rms_beyond_band_nm == 0.0


def test_observer_prior_is_what_the_observer_corrects():
    """x̂ = x̄ + M (y − C x̄) with x̄ from observer_prior reproduces observer_step."""
    plant = default_plant()
    obs = ob.design_luenberger(plant, 0.01)
    rng = np.random.default_rng(1)
    s = ob.observer_initial_state(obs, 0.0, 0.0)
    clamped = 0
    for k in range(200):
        u = 3.0 * math.sin(0.1 * k)
        theta, current = 0.002 * k + 1e-4 * rng.standard_normal(), rng.standard_normal()
        prior = st.observer_prior(obs, s, u, theta)
        breaking_away = s.friction.direction == 0
        s, est = ob.observer_step(obs, s, u, theta, current)
        breaking_away &= not est.stuck
        expected = prior + obs.gain @ (np.array([theta, current]) - obs.C @ prior)
        if breaking_away and obs.breakaway_clamp:  # the torque may be clamped to the edge
            clamped += 1
            np.testing.assert_allclose(s.x_hat[:3], expected[:3], rtol=1e-12, atol=1e-12)
        else:
            np.testing.assert_allclose(s.x_hat, expected, rtol=1e-12, atol=1e-12)
    assert clamped <= 2  # the ramp breaks away once (a noisy start may flicker once more)


def test_sharp_step_equals_the_matrix_exponential_solution():
    """x(t) = ∫₀ᵗ e^{A s} ds B τ, from the block exponential [[A, B], [0, 0]]."""
    p = load_sharp_params()
    d = st.sharp_step(p, duration_s=1.0, dt=1e-3)
    A, B = sharp.continuous_model(p, 20.0)
    M = np.zeros((10, 10))
    M[:9, :9], M[:9, 9:] = A, B
    for t in (0.06, 0.5, 1.0):
        x = expm(M * t)[:9, 9] * 10.0
        got = d.at(t)
        np.testing.assert_allclose(got, x[[sharp.DELTA, sharp.PHI, sharp.PSI]], atol=1e-9)


def test_seeded_runs_repeat_exactly():
    settings = load_settings(rig={"kind": "simulated"})
    first, second = st.closed_loop_step(settings), st.closed_loop_step(settings)
    for name in st.ESTIMATORS:
        np.testing.assert_array_equal(first.estimates_nm[name], second.estimates_nm[name])
    np.testing.assert_array_equal(first.steer_angle_rad, second.steer_angle_rad)
    a = st.blocked_pwm(first.design, default_plant(), load_handlebar_toml(), duration_s=1.0)
    b = st.blocked_pwm(first.design, default_plant(), load_handlebar_toml(), duration_s=1.0)
    np.testing.assert_array_equal(a.current_a, b.current_a)
    np.testing.assert_array_equal(a.torque_nm["Kalman"], b.torque_nm["Kalman"])
