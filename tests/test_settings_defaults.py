"""One source for every default: backend/settings.py. config/countersteer.toml only shows them.

Each ``# key = value`` line of the shipped file must equal the code's default (no drift), every
default must be shown there, and the shipped file sets nothing the code does not already say.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

from backend.paths import config_dir
from backend.settings import Settings, load_settings

SHIPPED = Path(config_dir()) / "countersteer.toml"
_SECTION = re.compile(r"^\[([a-z_.]+)\]")
_SHOWN = re.compile(r"^# ([a-z_0-9]+) = (.*)$")


def shown_defaults() -> dict[tuple[str, str], Any]:
    shown: dict[tuple[str, str], Any] = {}
    section = ""
    for line in SHIPPED.read_text(encoding="utf-8").splitlines():
        if m := _SECTION.match(line):
            section = m.group(1)
            if "." in section:  # a table of its own: [rig.can_options], empty by default
                parent, key = section.split(".", 1)
                shown[(parent, key)] = {}
        elif section and (m := _SHOWN.match(line)):
            key = m.group(1)
            shown[(section, key)] = tomllib.loads(f"{key} = {m.group(2)}")[key]
    return shown


def code_defaults() -> dict[tuple[str, str], Any]:
    out = {}
    for section, field in Settings.model_fields.items():
        model = field.annotation
        assert model is not None
        for key, f in model.model_fields.items():
            out[(section, key)] = f.get_default(call_default_factory=True)
    return out


def _same(shown: Any, default: Any) -> bool:
    if isinstance(default, Path):
        return Path(shown) == default
    if isinstance(default, bool) or isinstance(shown, bool):
        return shown is default
    return bool(shown == default)


def test_every_shown_value_is_the_code_default():
    code = code_defaults()
    shown = shown_defaults()
    assert shown, "no '# key = value' lines found"
    drift = {
        k: (v, code.get(k, "<no such setting>"))
        for k, v in shown.items()
        if code.get(k) is not None and not _same(v, code[k])
    }
    unknown = [k for k in shown if k not in code]
    assert not drift, f"config/countersteer.toml shows values the code does not use: {drift}"
    assert not unknown, f"config/countersteer.toml shows settings that do not exist: {unknown}"


def test_every_default_is_shown():
    shown = shown_defaults()
    missing = [k for k, v in code_defaults().items() if v is not None and k not in shown]
    assert not missing, f"defaults not shown in config/countersteer.toml: {missing}"


def test_the_shipped_file_sets_nothing_beyond_the_defaults():
    data = tomllib.loads(SHIPPED.read_text(encoding="utf-8"))
    # only headers (and the empty [rig.can_options] table): every key is a comment
    assert all(not v or all(not x for x in v.values()) for v in data.values()), data
    assert load_settings().model_dump() == Settings.model_validate({}).model_dump()
