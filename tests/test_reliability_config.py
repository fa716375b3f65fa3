"""Bad configuration files and environment values: each gives a clear start-up error.

``countersteer serve`` with one thing wrong — a settings file, a COUNTERSTEER_* variable, a rig
constants file, the DBC, the applied-parameters file, the data directory, a port — must exit
with status 2 and exactly one line on stderr that names the file (and line) or the variable and
the field, with no traceback, no thread left running and no file written to the data directory.

Most cases run ``backend.cli.main`` in-process (the start-up path up to uvicorn, which is
replaced by a tripwire so a case that wrongly starts fails at once); three representative ones
and the port-in-use case run the real process.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import subprocess
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from test_reliability_server import ROOT, ServedConsole

from backend.cli import main

GOOD_PARAMS = (
    '{"inertia_kg_m2": %s, "viscous_nm_s_per_rad": 13.9, "coulomb_nm": 1.7, "provenance": '
    '{"source": "identification", "run_id": "r", "method": "lsq", "applied_at": "t"}}'
)


@dataclass(frozen=True)
class Bad:
    name: str
    expect: tuple[str, ...]  # fragments the one error line must contain
    edit: Callable[[Path, Path], None] | None = None  # (config dir, data dir)
    env: tuple[tuple[str, str], ...] = ()
    args: tuple[str, ...] = ()


def replace_in(name: str, old: str, new: str) -> Callable[[Path, Path], None]:
    def edit(config: Path, data: Path) -> None:
        p = config / name
        text = p.read_text()
        assert old in text, f"{name} has no {old!r}"
        p.write_text(text.replace(old, new, 1))

    return edit


def write(name: str, text: str) -> Callable[[Path, Path], None]:
    def edit(config: Path, data: Path) -> None:
        (config / name).write_text(text)

    return edit


def remove(name: str) -> Callable[[Path, Path], None]:
    return lambda config, data: (config / name).unlink()


def data_file(name: str, text: str) -> Callable[[Path, Path], None]:
    def edit(config: Path, data: Path) -> None:
        data.mkdir()
        (data / name).write_text(text)

    return edit


CASES = [
    # ---- the settings file
    Bad(
        "toml-syntax",
        ("countersteer.toml", "not valid TOML"),
        write("countersteer.toml", "[loop\n"),
    ),
    Bad("toml-missing", ("countersteer.toml", "not found"), remove("countersteer.toml")),
    Bad(
        "config-arg-missing",
        ("nope.toml", "not found"),
        args=("--config", "/nonexistent/nope.toml"),
    ),
    Bad(
        "unknown-key",
        ("loop.rat_hz", "countersteer.toml"),
        replace_in("countersteer.toml", "# rate_hz = 100.0", "rate_hz = 100.0\nrat_hz = 5"),
    ),
    Bad(
        "unknown-section",
        ("nope", "countersteer.toml"),
        replace_in("countersteer.toml", "[loop]", "[nope]\nx = 1\n\n[loop]"),
    ),
    Bad(
        "wrong-type",
        ("loop.rate_hz", "valid number"),
        replace_in("countersteer.toml", "# rate_hz = 100.0", 'rate_hz = "fast"'),
    ),
    Bad(
        "out-of-range",
        ("loop.rate_hz", "greater than 0"),
        replace_in("countersteer.toml", "# rate_hz = 100.0", "rate_hz = 0"),
    ),
    Bad(
        "inconsistent-limits",
        ("steer_soft_limit_rad must be below steer_trip_rad",),
        replace_in(
            "countersteer.toml", "# steer_soft_limit_rad = 0.6", "steer_soft_limit_rad = 0.9"
        ),
    ),
    # ---- environment values
    Bad(
        "env-not-a-number",
        ("$COUNTERSTEER_LOOP__RATE_HZ", "loop.rate_hz"),
        env=(("COUNTERSTEER_LOOP__RATE_HZ", "abc"),),
    ),
    Bad("env-empty", ("$COUNTERSTEER_LOOP__RATE_HZ",), env=(("COUNTERSTEER_LOOP__RATE_HZ", ""),)),
    Bad(
        "env-enum",
        ("$COUNTERSTEER_RIG__KIND", "'simulated' or 'can'"),
        env=(("COUNTERSTEER_RIG__KIND", "serial"),),
    ),
    Bad("env-port", ("$COUNTERSTEER_SERVER__PORT",), env=(("COUNTERSTEER_SERVER__PORT", "70000"),)),
    Bad(
        "env-speed", ("speed_m_s must lie within",), env=(("COUNTERSTEER_BIKE__SPEED_M_S", "100"),)
    ),
    Bad(
        "env-key-typo",
        ("loop.rate", "$COUNTERSTEER_LOOP__RATE"),
        env=(("COUNTERSTEER_LOOP__RATE", "100"),),
    ),
    Bad(
        "env-config-dir",
        ("/nonexistent/countersteer.toml", "not found"),
        env=(("COUNTERSTEER_CONFIG_DIR", "/nonexistent"),),
    ),
    # ---- rig constants, DBC, virtual bike
    Bad("rig-syntax", ("rig.toml", "not valid TOML"), write("rig.toml", "[motor\n")),
    Bad(
        "rig-negative",
        ("rig.toml:", "resistance_ohm must be positive"),
        replace_in("rig.toml", "resistance_ohm = 0.4", "resistance_ohm = -0.4"),
    ),
    Bad(
        "rig-unknown-key",
        ("rig.toml:", "gear_ration"),
        replace_in("rig.toml", "gear_ratio = 10.0", "gear_ratio = 10.0\ngear_ration = 3"),
    ),
    Bad(
        "handlebar-missing-key",
        ("handlebar.toml", "inertia_kg_m2"),
        replace_in("handlebar.toml", "inertia_kg_m2 = 0.0415", "inertia_kgm2 = 0.0415"),
    ),
    Bad(
        "handlebar-string",
        ("handlebar.toml:", "coulomb_nm must be a number"),
        replace_in("handlebar.toml", "coulomb_nm = 1.734", 'coulomb_nm = "1.7"'),
    ),
    Bad("sharp-syntax", ("sharp1971.toml", "not valid TOML"), write("sharp1971.toml", "x = [1,\n")),
    Bad(
        "sharp-missing-key",
        ("sharp1971.toml", "M_f_kg"),
        replace_in("sharp1971.toml", "M_f_kg = 30.6472", "# M_f_kg removed"),
    ),
    Bad(
        "dbc-garbage",
        ("countersteer.dbc", "cannot load DBC"),
        write("countersteer.dbc", "garbage\n"),
    ),
    Bad("dbc-missing", ("countersteer.dbc",), remove("countersteer.dbc")),
    # ---- the data directory
    Bad(
        "params-corrupt",
        ("parameters.json", "unreadable parameter set"),
        data_file("parameters.json", "{"),
    ),
    Bad(
        "params-negative",
        ("parameters.json", "positive and finite"),
        data_file("parameters.json", GOOD_PARAMS % "-1"),
    ),
    Bad("data-dir-is-a-file", ("data",), lambda config, data: data.write_text("x")),
    # ---- arguments and the rig
    Bad("port-argument", ("--port", "0..65535"), args=("--port", "70000")),
    Bad(
        "can-interface-unknown",
        ("cannot open CAN interface", "nonesuch"),
        env=(("COUNTERSTEER_RIG__KIND", "can"), ("COUNTERSTEER_RIG__CAN_INTERFACE", "nonesuch")),
    ),
]

KNOWN: dict[str, str] = {}  # reproduced defects (strict xfail); all fixed so far
CASES += [
    Bad(
        "env-list-not-json",
        ("COUNTERSTEER_SERVER__CORS_ORIGINS",),
        env=(("COUNTERSTEER_SERVER__CORS_ORIGINS", "http://x"),),
    ),
    Bad("env-section-typo", ("COUNTERSTEER_RIG_KIND",), env=(("COUNTERSTEER_RIG_KIND", "can"),)),
]


class _StartedError(Exception):
    pass


def _tripwire(self, *args, **kwargs):  # replaces uvicorn.Server.run
    raise _StartedError("the console started despite the bad configuration")


def prepare(tmp_path: Path, case: Bad) -> tuple[Path, Path, dict[str, str]]:
    config = tmp_path / "config"
    shutil.copytree(ROOT / "config", config)
    data = tmp_path / "data"
    if case.edit:
        case.edit(config, data)
    env = {
        "COUNTERSTEER_CONFIG_DIR": str(config),
        "COUNTERSTEER_PATHS__DATA_DIR": str(data),
        **dict(case.env),
    }
    return config, data, env


def files_in(data: Path) -> set[Path]:
    return {p for p in data.rglob("*") if p.is_file()} if data.is_dir() else set()


def check_one_line(err: str, case: Bad) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("countersteer serve: error: "), err
    assert "Traceback" not in err
    for fragment in case.expect:
        assert fragment in lines[0], (fragment, lines[0])


@pytest.mark.parametrize(
    "case",
    [
        pytest.param(
            c,
            id=c.name,
            marks=[pytest.mark.xfail(strict=True, reason=KNOWN[c.name])] if c.name in KNOWN else [],
        )
        for c in CASES
    ],
)
def test_bad_configuration_gives_one_clear_line_and_changes_nothing(tmp_path, monkeypatch, case):
    import uvicorn

    _, data, env = prepare(tmp_path, case)
    for key in list(os.environ):
        if key.startswith("COUNTERSTEER_"):
            monkeypatch.delenv(key)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    monkeypatch.setattr(uvicorn.Server, "run", _tripwire)
    before_files = files_in(data)
    before_threads = set(threading.enumerate())
    err = io.StringIO()
    started = False
    with contextlib.redirect_stderr(err):
        try:
            code = main(["serve", "--no-viewer", "--port", "0", *case.args])
        except _StartedError:
            started, code = True, None
        except Exception as exc:  # an uncaught exception is a traceback for the operator
            pytest.fail(f"raised {type(exc).__name__}: {exc}")
    leaked = [t for t in set(threading.enumerate()) - before_threads if t.is_alive()]
    assert not started, "started"
    assert code == 2
    check_one_line(err.getvalue(), case)
    assert not leaked, leaked
    assert files_in(data) == before_files


@pytest.mark.slow
@pytest.mark.parametrize("name", ["toml-syntax", "env-not-a-number", "params-corrupt"])
def test_the_real_process_exits_2_with_one_line(tmp_path, name):
    case = next(c for c in CASES if c.name == name)
    _, _, env = prepare(tmp_path, case)
    clean = {k: v for k, v in os.environ.items() if not k.startswith("COUNTERSTEER_")}
    r = subprocess.run(
        [sys.executable, "-m", "backend", "serve", "--no-viewer", "--port", "0", *case.args],
        cwd=ROOT,
        env={**clean, **env},
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert r.returncode == 2, r.stdout + r.stderr
    check_one_line(r.stderr, case)
    assert r.stdout == ""


@pytest.mark.slow
def test_a_taken_port_is_a_clear_error_and_the_running_console_is_untouched(tmp_path):
    first = ServedConsole(tmp_path / "a")
    try:
        assert first.post("/api/arm").json()["mode"] == "RUN"
        env = {
            **{k: v for k, v in os.environ.items() if not k.startswith("COUNTERSTEER_")},
            "COUNTERSTEER_PATHS__DATA_DIR": str(tmp_path / "b"),
        }
        r = subprocess.run(
            [sys.executable, "-m", "backend", "serve", "--no-viewer", "--port", str(first.port)],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert r.returncode != 0
        assert "address already in use" in r.stderr.lower() + r.stdout
        st = first.status()
        assert first.get("/healthz").status_code == 200
        # untouched: nothing shared (own data dir, own virtual bus); only a CPU stall while the
        # second process starts could trip the first one's watchdog on a loaded machine
        assert st["mode"] == "RUN" or st["fault"]["code"] == "SENSOR_STALE", st["fault"]
    finally:
        first.stop()


@pytest.mark.slow
def test_a_taken_port_stops_serve_before_the_console_starts(tmp_path):
    first = ServedConsole(tmp_path / "a")
    try:
        env = {
            **{k: v for k, v in os.environ.items() if not k.startswith("COUNTERSTEER_")},
            "COUNTERSTEER_PATHS__DATA_DIR": str(tmp_path / "b"),
        }
        r = subprocess.run(
            [sys.executable, "-m", "backend", "serve", "--no-viewer", "--port", str(first.port)],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert "Application startup complete" not in r.stderr + r.stdout
    finally:
        first.stop()
