"""Identification runs survive a restart: written to the data directory, read back, applied."""

from __future__ import annotations

import json

from lockstep import lockstep_console
from lockstep import run_ticks as run

from backend.control.identification_manager import RUNS_DIR


def console_at(data):
    c = lockstep_console(data)
    c.heartbeat("test")  # the operator is present (IDENTIFY needs a live lease)
    return c


def test_runs_persist_across_a_restart_and_apply_after_it(tmp_path):
    c = console_at(tmp_path)
    try:
        run(c, 10)
        rec = c.identification.start(
            duration_s=5.0, validation_chirp_duration_s=1.0, validation_rectangle_duration_s=1.0
        )
        run(c, round(rec.duration_s / c.dt) + 5)
        done = c.identification.wait(rec.run_id, timeout_s=60.0)
        assert done.state == "done", done.error
        aborted = c.identification.start(duration_s=5.0)
        run(c, 20)
        c.identification.abort(aborted.run_id)
        c.identification.wait(aborted.run_id, timeout_s=10.0)
        expected = done.as_dict(1.0)
    finally:
        c.stop()
    assert (tmp_path / RUNS_DIR / f"{rec.run_id}.json").is_file()

    c2 = console_at(tmp_path)  # "restart": a new console on the same data directory
    try:
        runs = {r.run_id: r for r in c2.identification.list()}
        assert list(runs) == [rec.run_id, aborted.run_id]  # oldest first
        assert runs[aborted.run_id].state == "aborted"
        back = runs[rec.run_id]
        assert back.state == "done"
        assert json.dumps(back.result, sort_keys=True) == json.dumps(
            expected["result"], sort_keys=True
        )
        run(c2, 5)
        params = c2.identification.apply(rec.run_id, "lsq")
        assert params.provenance.run_id == rec.run_id
        assert json.loads((tmp_path / RUNS_DIR / f"{rec.run_id}.json").read_text())["applied"]
    finally:
        c2.stop()


def test_a_run_cut_by_a_restart_comes_back_failed_and_a_bad_file_is_skipped(tmp_path):
    folder = tmp_path / RUNS_DIR
    folder.mkdir(parents=True)
    (folder / "abc.json").write_text(
        json.dumps(
            {
                "run_id": "abc",
                "started_at": "2026-01-01T00:00:00+00:00",
                "duration_s": 92.0,
                "request": {},
                "state": "running",
            }
        )
    )
    (folder / "broken.json").write_text("{not json")
    c = console_at(tmp_path)
    try:
        runs = c.identification.list()
        assert [r.run_id for r in runs] == ["abc"]
        assert runs[0].state == "failed" and "restart" in runs[0].error
    finally:
        c.stop()
