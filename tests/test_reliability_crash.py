"""Crash safety: SIGKILL the served console during a recording and during an identification run.

On restart: the partial recording is readable (whole rows, contiguous ``seq``, accepted by the
offline RUN.csv reader), the applied parameters are the last ones applied, and the console
comes up in IDLE. SIGKILL runs no handler: whatever is on disk is what the process had
written, which is what a power cut short of the page cache would leave too.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import time
from pathlib import Path
from typing import Any

import pytest
from test_reliability_server import ServedConsole, wait_for

from backend.control.parameters import ParameterStore
from backend.control.recorder import COLUMNS
from backend.inputerror import InputError
from backend.runio import read_run_csv

RIDER = {"profile": "sine", "torque_nm": 3.0, "frequency_hz": 0.5}
SHORT_IDENT = {
    "duration_s": 5.0,
    "validation_chirp_duration_s": 0.0,
    "validation_rectangle_duration_s": 0.0,
}


def check_partial_recording(folder: Path) -> dict[str, Any]:
    """What a reader finds in a recording whose writer was killed: returns figures."""
    text = (folder / "RUN.csv").read_text()
    assert text.endswith("\n"), "a torn last row"
    rows = list(csv.reader(io.StringIO(text)))
    assert tuple(rows[0]) == COLUMNS
    assert all(len(r) == len(COLUMNS) for r in rows[1:]), "a short row"
    seq_col = rows[0].index("seq")
    seq = [int(r[seq_col]) for r in rows[1:]]
    assert seq == list(range(seq[0], seq[0] + len(seq))), "seq not contiguous"
    side = json.loads((folder / "RUN.json").read_text())
    assert side["complete"] is False  # a reader can tell it was interrupted
    assert side["columns"] == list(COLUMNS)
    try:
        run = read_run_csv(folder / "RUN.csv")  # the offline tools' strict reader
        rate = run.rate_hz
    except InputError as exc:
        # the strict reader refuses a skipped deadline (a real time gap) by design: only that
        times = [float(r[0]) for r in rows[1:]]
        steps = [b - a for a, b in itertools.pairwise(times)]
        assert "gap" in str(exc) and max(steps) > 1.25 * min(steps), exc
        rate = None
    return {"rows": len(seq), "first_seq": seq[0], "rate_hz": rate}


def recording_folder(data: Path, rec_id: str) -> Path:
    return data / "recordings" / rec_id


@pytest.mark.slow
def test_sigkill_during_a_recording_leaves_it_readable_and_restarts_idle(tmp_path, record_property):
    data = tmp_path / "data"
    srv = ServedConsole(data)
    try:
        assert srv.post("/api/arm").json()["mode"] == "RUN"
        assert srv.put("/api/rider", json=RIDER).status_code == 200
        rec = srv.post("/api/recordings/start", json={"name": "crash"}).json()
        rows_seen = wait_for(
            lambda: (r := srv.get("/api/recordings").json()["recordings"][-1]["rows"]) > 150 and r
        )
    finally:
        srv.kill()
    figures = check_partial_recording(recording_folder(data, rec["recording_id"]))
    assert figures["rows"] >= rows_seen  # every row reported written was on disk
    record_property("recording_rows_after_kill", figures["rows"])

    t0 = time.monotonic()
    srv = ServedConsole(data)
    try:
        record_property("restart_to_healthy_s", round(time.monotonic() - t0, 2))
        st = srv.status()
        assert st["mode"] == "IDLE" and st["fault"] is None and st["recording"] is None
        listed = {r["recording_id"]: r for r in srv.get("/api/recordings").json()["recordings"]}
        assert listed[rec["recording_id"]]["active"] is False
        served_csv = srv.get(f"/api/recordings/{rec['recording_id']}/run.csv")
        assert served_csv.status_code == 200
        assert (
            served_csv.text == (recording_folder(data, rec["recording_id"]) / "RUN.csv").read_text()
        )
        # the data dir is usable: a new recording next to the broken one
        new = srv.post("/api/recordings/start", json={"name": "after"}).json()
        wait_for(lambda: srv.get("/api/recordings").json()["recordings"][-1]["rows"] > 5)
        done = srv.post("/api/recordings/stop").json()
        assert done["rows"] > 5 and done["recording_id"] == new["recording_id"]
    finally:
        srv.stop()


@pytest.mark.slow
def test_interrupted_recording_is_listed_with_its_real_rows(tmp_path):
    data = tmp_path / "data"
    srv = ServedConsole(data)
    try:
        rec = srv.post("/api/recordings/start", json={"name": "crash"}).json()
        wait_for(lambda: srv.get("/api/recordings").json()["recordings"][-1]["rows"] > 50)
    finally:
        srv.kill()
    rows = check_partial_recording(recording_folder(data, rec["recording_id"]))["rows"]
    srv = ServedConsole(data)
    try:
        listed = {r["recording_id"]: r for r in srv.get("/api/recordings").json()["recordings"]}
        assert listed[rec["recording_id"]]["rows"] == rows
    finally:
        srv.stop()


def _parameters(srv: ServedConsole) -> dict[str, Any]:
    return dict(srv.get("/api/parameters").json())  # every key: f± and the delay too


@pytest.mark.slow
def test_sigkill_during_identification_keeps_the_last_applied_parameters(tmp_path, record_property):
    data = tmp_path / "data"
    srv = ServedConsole(data)
    try:
        run = srv.post("/api/identification", json=SHORT_IDENT).json()
        done = wait_for(
            lambda: (
                (r := srv.get(f"/api/identification/{run['run_id']}").json())["state"]
                in ("done", "failed", "aborted")
                and r
            ),
            timeout_s=60.0,
            poll_s=0.2,
        )
        assert done["state"] == "done", done["error"]
        url = f"/api/identification/{run['run_id']}/apply"
        first = srv.post(url, json={"method": "lsq"}).json()["parameters"]
        last = srv.post(url, json={"method": "output-error"}).json()["parameters"]
        assert first["inertia_kg_m2"] != last["inertia_kg_m2"]  # two different sets applied
        applied = _parameters(srv)
        assert applied["provenance"]["method"] == "output-error"
        # a second run, killed half way
        run2 = srv.post("/api/identification", json={"duration_s": 30.0}).json()
        wait_for(lambda: srv.status()["mode"] == "IDENTIFY")
        wait_for(
            lambda: (
                (p := srv.get(f"/api/identification/{run2['run_id']}").json()["progress"])
                and p > 0.05
            ),
            timeout_s=20.0,
        )
        ident_rec = srv.get(f"/api/identification/{run2['run_id']}").json()["recording_id"]
    finally:
        srv.kill()

    store = ParameterStore(data)
    on_disk = store.load()
    assert on_disk is not None and on_disk.provenance.method == "output-error"
    assert on_disk.as_dict() == {k: applied[k] for k in on_disk.as_dict()}
    history = [json.loads(line) for line in store.history_path.read_text().splitlines()]
    assert len(history) == 2 and history[-1] == on_disk.as_dict()
    assert ident_rec is not None
    figures = check_partial_recording(recording_folder(data, ident_rec))
    record_property("identification_rows_after_kill", figures["rows"])

    srv = ServedConsole(data)
    try:
        st = srv.status()
        assert st["mode"] == "IDLE" and st["identification"] is None and st["fault"] is None
        assert _parameters(srv) == applied  # values and provenance, as last applied
        runs = srv.get("/api/identification").json()["runs"]
        assert all(r["state"] != "running" for r in runs)
        assert srv.post("/api/arm").json()["mode"] == "RUN"  # usable at once
    finally:
        srv.stop()


def test_a_parameter_write_cut_before_its_rename_leaves_the_previous_set(tmp_path):
    """The window SIGKILL can hit inside ParameterStore.save: the temp file is written (or half
    written) but not yet renamed. The next start must read the previous set."""
    from backend.console import Console
    from backend.control.parameters import table1
    from backend.settings import load_settings

    store = ParameterStore(tmp_path)
    previous = table1()
    store.save(previous)
    store.path.with_suffix(".json.tmp").write_text('{"inertia_kg_m2": 0.05, "visc')  # torn
    console = Console(load_settings(paths={"data_dir": tmp_path}), lockstep=True, with_viewer=False)
    try:
        assert console.parameters.as_dict() == previous.as_dict()
        assert console.runtime.status.mode.value == "IDLE"
    finally:
        console.stop()
