"""docs/api.md's enums are the code's: every list of "## Enums" and the status example."""

from __future__ import annotations

import re
import typing
from pathlib import Path

import pytest

from backend.api.schemas import SimFaultBody
from backend.control.faults import FaultCode
from backend.control.telemetry import Mode
from backend.rig.base import DriveState, RigFaultCode
from backend.rig.codec import DRIVE_FRAMES, DRIVE_STATES
from backend.rig.registry import RIGS
from backend.rig.sim_drive import FaultKind

API_MD = Path(__file__).resolve().parents[1] / "docs" / "api.md"


def documented() -> dict[str, list[str]]:
    text = API_MD.read_text(encoding="utf-8")
    section = text.split("## Enums", 1)[1]
    out: dict[str, list[str]] = {}
    for item in re.split(r"\n- ", section)[1:]:
        name, _, values = item.partition(":")
        out[name.strip()] = re.findall(r"`([A-Za-z_]+)`", values.split("(")[0])
    return out


CODE = {
    "`mode`": [m.value for m in Mode],
    "`fault.code` / `fault_code`": [c.value for c in FaultCode],
    "`drive_state`": [s.value for s in DriveState],
    "`rig_kind`": list(RIGS.names()),
    "`POST /api/sim/faults` `kind`": [k.value for k in FaultKind],
    "`POST /api/sim/faults` `frames`": sorted(f.value for f in DRIVE_FRAMES),
}


@pytest.mark.parametrize("name", list(CODE))
def test_each_documented_enum_is_the_codes(name: str) -> None:
    assert documented()[name] == CODE[name]


def test_the_code_agrees_with_itself() -> None:
    assert [s.value for s in DriveState] == list(DRIVE_STATES)  # the DBC's value table
    assert list(typing.get_args(SimFaultBody.model_fields["kind"].annotation)) == [
        k.value for k in FaultKind
    ]


def test_the_status_example_lists_the_same_values() -> None:
    text = API_MD.read_text(encoding="utf-8")
    text = text[text.index("GET /api/status") :]  # the status example (other examples come first)
    for key, values in (
        ("mode", CODE["`mode`"]),
        ("rig_kind", CODE["`rig_kind`"]),
        ("drive_state", CODE["`drive_state`"]),
    ):
        found = re.search(rf'"{key}": "(\w+(?:\|\w+)+)"', text)  # the status example
        assert found is not None, key
        assert found.group(1).split("|") == values, key


def test_can_md_maps_every_rig_fault_as_the_loop_does() -> None:
    from backend.control.runtime import _RIG_FAULTS

    text = (API_MD.parent / "can.md").read_text(encoding="utf-8")
    table = text.split("## Faults: from the bus to the API", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| \w+ \| .* \| `(\w+)` \| `(\w+)` \|$", table, re.M)
    documented_map = {RigFaultCode(code.lower()): FaultCode(api) for code, api in rows}
    assert documented_map == _RIG_FAULTS
