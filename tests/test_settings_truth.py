"""One truth for settings: concurrent writes are serialized, reads show what the loop runs, and a
command that timed out is cancelled, never applied later.

The timeout tests run on the lockstep rig with the loop held still (no ticks while the console
waits, a zero wait): no sleeps. The concurrency test runs the threaded console as served.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
from fastapi.testclient import TestClient
from lockstep import lockstep_console
from lockstep import run_ticks as run

from backend.api import create_app
from backend.console import Console, ConsoleError
from backend.control.blocks import ObserverConfig, observer_poles
from backend.control.parameters import ParameterSet, Provenance
from backend.control.telemetry import Mode
from backend.settings import load_settings


@pytest.fixture
def console(make_lockstep):
    c = make_lockstep(real_watchdogs=True)
    run(c, 10)
    return c


def stall(c: Console) -> None:
    """The loop takes no command while the console waits, and the console waits zero."""
    c.lockstep_periods_per_command = 0
    c.command_timeout_s = 0.0


def unstall(c: Console) -> None:
    c.lockstep_periods_per_command = 50
    c.command_timeout_s = 1.5


def other_parameters(c: Console) -> ParameterSet:
    p = c.parameters
    return ParameterSet(
        inertia_kg_m2=p.inertia_kg_m2 * 1.1,
        viscous_nm_s_per_rad=p.viscous_nm_s_per_rad,
        coulomb_nm=p.coulomb_nm,
        provenance=Provenance(source="table1", run_id=None, method=None, applied_at="now"),
    )


@pytest.mark.parametrize("what", ["gains", "speed", "observer", "parameters", "arm"])
def test_a_timed_out_command_is_cancelled_and_never_applied(console, what):
    design, applied = console.runtime.design, console.runtime.applied
    saved = console.param_store.load()
    stall(console)
    with pytest.raises(ConsoleError) as exc:
        if what == "gains":
            console.set_gains(kp=console.gains.kp * 0.9)
        elif what == "speed":
            console.set_speed(30.0)
        elif what == "observer":
            cfg = console.observer_config
            console.set_observer(ObserverConfig(cfg.kind, 0.3, cfg.overshoot, None))
        elif what == "parameters":
            console.apply_parameters(other_parameters(console))
        else:
            console.arm()
    assert exc.value.code == "loop_not_responding" and exc.value.status == 503
    assert "cancelled" in str(exc.value)
    unstall(console)
    run(console, 20)  # the loop runs on: the queued command must be skipped, not applied
    assert console.runtime.commands_cancelled == 1
    assert console.runtime.design is design and console.runtime.applied is applied
    assert console.runtime.status.mode is Mode.IDLE
    assert console.runtime.status.speed_m_s == design.bike.speed_m_s
    assert console.param_store.load() == saved  # a saved-then-not-swapped set is undone
    # and the console works again
    assert console.set_gains(kp=console.gains.kp * 0.9) == console.runtime.design.pid


def test_a_command_the_loop_took_is_answered_not_cancelled(console):
    """The loop took the command before the wait ran out: its outcome is the answer."""
    console.command_timeout_s = 0.0  # the lockstep driver still runs the loop first
    new = console.set_gains(kp=console.gains.kp * 0.8)
    assert console.runtime.design.pid == new and console.runtime.commands_cancelled == 0


def test_a_failed_parameter_save_changes_nothing_and_says_so(tmp_path):
    def full_disk(fd: int, data: bytes) -> int:
        raise OSError(28, "No space left on device")

    c = lockstep_console(tmp_path, real_watchdogs=True)
    try:
        run(c, 10)
        before_design, before = c.runtime.design, c.parameters
        c.param_store.save(before)
        paths = (c.param_store.path, c.param_store.history_path)
        files = {p.name: p.read_bytes() for p in paths}
        c.param_store._write = full_disk
        with pytest.raises(ConsoleError) as exc:
            c.apply_parameters(other_parameters(c))
        assert exc.value.code == "save_failed" and exc.value.status == 507
        assert "nothing changed" in str(exc.value) and "No space" in str(exc.value)
        run(c, 3)
        assert c.runtime.design is before_design and c.parameters is before
        assert {p.name: p.read_bytes() for p in paths} == files
        assert not c.param_store.path.with_suffix(".json.tmp").exists()
    finally:
        c.stop()


def test_short_writes_are_completed_and_a_stuck_write_leaves_no_torn_history(tmp_path):
    from backend.control.parameters import ParameterStore, table1

    written: list[int] = []

    def trickle(fd: int, data: bytes) -> int:  # 7 bytes per call: every write is short
        import os

        n = os.write(fd, bytes(data[:7]))
        written.append(n)
        return n

    store = ParameterStore(tmp_path, write=trickle)
    p = table1()
    store.save(p)
    assert store.load() == p and len(written) > 10
    history = store.history_path.read_bytes()

    calls = 0

    def dies_midway(fd: int, data: bytes) -> int:
        nonlocal calls
        calls += 1
        import os

        return os.write(fd, bytes(data[:5])) if calls < 3 else 0  # then nothing more fits

    store._write = dies_midway
    with pytest.raises(OSError):
        store.save(other := ParameterSet(**{**p.__dict__, "coulomb_nm": p.coulomb_nm * 2}))
    assert store.load() == p and store.load() != other
    assert store.history_path.read_bytes() == history


# ---------------------------------------------------------------------- concurrency, threaded
TRIALS = 30


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    settings = load_settings(
        paths={"data_dir": tmp_path_factory.mktemp("truth")},
        # shared CI machines stall threads: wide watchdogs, this tests the settings path
        rig={"simulated_stale_after_periods": 30, "sim_drive_watchdog_periods": 30},
    )
    console = Console(settings, with_viewer=False)
    with TestClient(create_app(console), base_url="http://127.0.0.1") as client:
        yield client, console


def test_concurrent_writes_leave_reads_equal_to_what_the_loop_runs(served):
    """Observer redesigns, gain, speed and parameter changes from threads at once, 30 times:
    after the writers join, GET /api/observer, /api/gains and /api/parameters describe the
    design the loop runs (its observer poles recomputed independently from the reported
    specification and parameters)."""
    client, console = served
    base = console.parameters
    for trial in range(TRIALS):
        settlings = [0.15 + 0.01 * ((trial + k) % 7) for k in range(3)]
        kps = [80.0 + trial + 5 * k for k in range(2)]
        barrier = threading.Barrier(7)
        params = ParameterSet(
            inertia_kg_m2=base.inertia_kg_m2 * (1.0 + 0.02 * (trial % 5)),
            viscous_nm_s_per_rad=base.viscous_nm_s_per_rad,
            coulomb_nm=base.coulomb_nm,
            provenance=Provenance(source="table1", run_id=None, method=None, applied_at="t"),
        )
        statuses: list[int] = []

        def put(
            path: str, body: dict, barrier: threading.Barrier = barrier, out: list = statuses
        ) -> None:
            barrier.wait(10.0)
            out.append(client.put(path, json=body).status_code)

        jobs = [("/api/observer", {"settling_time_s": ts}) for ts in settlings]
        jobs += [("/api/gains", {"kp": kp}) for kp in kps]
        jobs += [("/api/speed", {"speed_m_s": 20.0 + trial % 3})]

        def apply(p: ParameterSet = params, barrier: threading.Barrier = barrier) -> None:
            barrier.wait(10.0)
            console.apply_parameters(p)  # the identification "apply" path, minus the run

        threads = [threading.Thread(target=put, args=job) for job in jobs]
        threads.append(threading.Thread(target=apply))
        for t in threads:
            t.start()
        for t in threads:
            t.join(30.0)
        assert statuses == [200] * 6, statuses

        running = console.runtime.design
        obs = client.get("/api/observer").json()
        gains = client.get("/api/gains").json()
        assert obs["settling_time_s"] in settlings and gains["kp"] in kps
        assert gains["kp"] == running.pid.kp
        assert obs["kind"] == running.observer_kind
        reported = client.get("/api/parameters").json()
        assert reported["inertia_kg_m2"] == params.inertia_kg_m2  # the one parameter writer
        assert console.parameters.plant(console.rig_constants) == running.plant
        spec = ObserverConfig(obs["kind"], obs["settling_time_s"], obs["overshoot"], None)
        redesigned = console._design(console.parameters, console.gains, spec, 20.0)
        want = sorted(observer_poles(redesigned), key=lambda z: (z.real, z.imag))
        got = sorted(observer_poles(running), key=lambda z: (z.real, z.imag))
        assert np.allclose(want, got, rtol=0, atol=1e-12), (trial, obs["settling_time_s"])
        assert np.allclose(
            [complex(p["real"], p["imag"]) for p in obs["poles"]], observer_poles(running)
        )
        assert client.get("/api/status").json()["speed_m_s"] == running.bike.speed_m_s
