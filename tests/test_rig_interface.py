"""The rig interface: declared capabilities, typed drive faults, one drain per tick, the rig
registry and the python-can options of ``[rig.can_options]``."""

from __future__ import annotations

import ast
from pathlib import Path

import can
import pytest

from backend.console import Console
from backend.rig.base import DriveFault, DriveStatus, RigCapability
from backend.rig.bus_options import BusOptionsError, check_options, interface_options
from backend.rig.can_rig import CanRig, CanRigConfig, RigOpenError, bus_arguments
from backend.rig.codec import DriveFaultFlag, drive_faults
from backend.rig.registry import RIGS, make_rig
from backend.rig.simulated import SimulatedRig
from backend.settings import Settings, SettingsError, load_settings

ROOT = Path(__file__).resolve().parents[1]


def _sub_interfaces(rig) -> dict[RigCapability, object]:
    return {
        RigCapability.RIDER: rig.rider,
        RigCapability.FAULT_INJECTION: rig.fault_injector,
        RigCapability.STEPPING: rig.stepper,
        RigCapability.TRAFFIC_LOG: rig.traffic,
    }


@pytest.mark.parametrize("lockstep", [True, False])
def test_simulated_rig_declares_what_it_gives(lockstep: bool) -> None:
    rig = SimulatedRig(lockstep=lockstep)
    try:
        for cap, sub in _sub_interfaces(rig).items():
            assert (cap in rig.capabilities) == (sub is not None), cap
        assert (RigCapability.STEPPING in rig.capabilities) is lockstep
        assert RigCapability.GROUND_TRUTH in rig.capabilities
    finally:
        rig.close()


def test_can_rig_has_no_simulation_capabilities() -> None:
    rig = CanRig(CanRigConfig(channel="iface-test"))
    try:
        subs = _sub_interfaces(rig)
        for cap, sub in subs.items():
            assert (cap in rig.capabilities) == (sub is not None), cap
        assert rig.rider is None and rig.fault_injector is None and rig.stepper is None
        assert rig.read().bus_state == "active"
    finally:
        rig.close()


def test_the_loop_sources_probe_nothing_and_know_no_can_bits() -> None:
    for rel in ("backend/control/runtime.py", "backend/console.py"):
        text = (ROOT / rel).read_text(encoding="utf-8")
        tree = ast.parse(text)
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) in (
                "hasattr",
                "getattr",
            ):
                target = ast.unparse(node.args[0])
                assert "rig" not in target, f"{rel}: {ast.unparse(node)}"
        assert "type: ignore[attr-defined]" not in text, rel
    runtime = ast.parse((ROOT / "backend/control/runtime.py").read_text(encoding="utf-8"))
    imported = {
        alias.name
        for node in ast.walk(runtime)
        if isinstance(node, ast.ImportFrom)
        for alias in node.names
    }
    assert "DriveFaultFlag" not in imported
    assert not any(
        isinstance(n, ast.ImportFrom) and n.module == "backend.rig.codec" for n in ast.walk(runtime)
    )


def test_drive_faults_are_typed_from_the_bits() -> None:
    flags = DriveFaultFlag.OVERCURRENT | DriveFaultFlag.COMMAND_RANGE
    assert drive_faults(int(flags)) == {DriveFault.OVERCURRENT, DriveFault.COMMAND_RANGE}
    assert drive_faults(0) == frozenset()
    assert drive_faults(0x80) == {DriveFault.UNKNOWN}
    ok = DriveStatus("enabled", True, False, int(flags), 0, faults=drive_faults(int(flags)))
    assert not ok.in_fault  # at the current limit, a dropped command: not a failed drive
    internal = DriveStatus("enabled", True, False, 0x10, 0, faults=drive_faults(0x10))
    assert internal.in_fault
    assert DriveStatus("unknown(7)", False, False, 0, 0).in_fault  # unknown state: fail safe
    assert DriveStatus("enabled", True, False, 0x80, 0, faults=drive_faults(0x80)).in_fault


def test_one_drain_of_the_bus_per_tick() -> None:
    console = Console(Settings(), lockstep=True, with_viewer=False)
    rig = console.rig
    assert isinstance(rig, SimulatedRig)
    drains = 0
    real = rig.can._drain

    def counting() -> None:
        nonlocal drains
        drains += 1
        real()

    rig.can._drain = counting  # type: ignore[method-assign]
    try:
        ticks = 0
        for _ in range(30):
            rig.advance()
            console.runtime.tick()
            ticks += 1
        console.heartbeat()  # the operator is present (arm needs a live lease)
        console.arm()  # commands are taken inside ticks: still one drain each
        console.reset()
        assert ticks == 30 and drains == console.runtime._seq  # every tick, one drain
    finally:
        console.stop()


def test_registry_lists_the_rigs_the_settings_accept() -> None:
    assert RIGS.names() == ("simulated", "can")
    assert RIGS.default == Settings().rig.kind
    for name in RIGS.names():
        assert Settings(rig={"kind": name}).rig.kind == name
    with pytest.raises(ValueError, match="unknown rig 'serial'"):
        Settings(rig={"kind": "serial"})
    rig = make_rig(Settings())
    try:
        assert rig.kind == "simulated" and rig.stepper is not None
    finally:
        rig.close()


# ---- [rig.can_options]
def test_can_options_are_checked_against_the_interface() -> None:
    assert "host" in interface_options("socketcand").types
    assert check_options("socketcand", {"host": "127.0.0.1", "port": "29536"}) == {
        "host": "127.0.0.1",
        "port": 29536,  # an environment string becomes the interface's int
    }
    assert check_options("virtual", {"rx_queue_size": "16"}) == {"rx_queue_size": 16}
    with pytest.raises(BusOptionsError, match=r"hots: not an option .*socketcand.* host"):
        check_options("socketcand", {"hots": "127.0.0.1"})
    with pytest.raises(BusOptionsError, match=r"rig\.can_channel"):
        check_options("virtual", {"channel": "x"})
    with pytest.raises(BusOptionsError, match="expected bool"):
        check_options("socketcand", {"tcp_tune": "maybe"})
    with pytest.raises(BusOptionsError, match="unknown python-can interface 'nosuch'"):
        check_options("nosuch", {"a": 1})


def test_a_bad_option_refuses_to_open_and_names_it() -> None:
    config = CanRigConfig(interface="virtual", channel="opts", bus_kwargs={"bogus": 1})
    with pytest.raises(RigOpenError, match=r"rig\.can_options: bogus"):
        CanRig(config)
    good = CanRigConfig(interface="virtual", channel="opts", bus_kwargs={"rx_queue_size": 64})
    assert bus_arguments(good)["rx_queue_size"] == 64
    CanRig(good).close()


def test_can_options_from_file_and_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = tmp_path / "countersteer.toml"
    cfg.write_text(
        '[rig]\nkind = "can"\ncan_interface = "socketcand"\ncan_channel = "can0"\n'
        '[rig.can_options]\nhost = "10.0.0.2"\nport = 29536\n',
        encoding="utf-8",
    )
    s = load_settings(cfg)
    assert s.rig.can_options == {"host": "10.0.0.2", "port": 29536}
    monkeypatch.setenv("COUNTERSTEER_RIG__CAN_OPTIONS__HOST", "127.0.0.1")
    assert load_settings(cfg).rig.can_options["host"] == "127.0.0.1"
    monkeypatch.delenv("COUNTERSTEER_RIG__CAN_OPTIONS__HOST")
    monkeypatch.setenv("COUNTERSTEER_RIG__CAN_OPTIONS", '{"host": "h", "port": 1}')
    assert load_settings(cfg).rig.can_options == {"host": "h", "port": 1}
    monkeypatch.setenv("COUNTERSTEER_RIG__CAN_OPTION", "{}")
    with pytest.raises(SettingsError, match=r"rig\.can_option: no such setting"):
        load_settings(cfg)


def test_python_cans_own_config_is_merged(monkeypatch: pytest.MonkeyPatch) -> None:
    """``CAN_CONFIG`` (python-can's environment) supplies what the settings do not."""
    monkeypatch.setenv("CAN_CONFIG", '{"rx_queue_size": 7}')
    bus = can.Bus(interface="virtual", channel="merged", **bus_arguments(CanRigConfig()))
    try:
        assert bus.queue.maxsize == 7  # type: ignore[attr-defined]
    finally:
        bus.shutdown()
