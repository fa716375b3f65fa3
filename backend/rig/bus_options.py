"""What a python-can interface accepts: the options of ``[rig.can_options]`` checked before
``can.Bus`` sees them.

python-can passes unknown keyword arguments through ``**kwargs`` and most interfaces ignore what
they do not know, so a misspelt ``hots = "..."`` would be dropped silently. An option is
accepted when the interface's bus class names it: a parameter of its ``__init__``, a
``:param name:`` of its docstring (where python-can documents what it reads from ``**kwargs``),
or one of the options python-can itself handles for every interface (:data:`GENERIC_OPTIONS`).
Strings (environment variables) are converted to the type the interface declares.
"""

from __future__ import annotations

import inspect
import re
import typing
from dataclasses import dataclass
from typing import Any

# Handled by can.Bus / can.util for every interface, or by BusABC itself.
GENERIC_OPTIONS = frozenset(
    {
        "bitrate",
        "data_bitrate",
        "fd",
        "timing",
        "can_filters",
        "receive_own_messages",
        "ignore_config",
        "config_context",
        "auto_reset",
        "state",
    }
)
# Types python-can itself gives these names (where an interface does not declare one).
_KNOWN_TYPES: dict[str, type] = {
    "bitrate": int,
    "data_bitrate": int,
    "fd": bool,
    "receive_own_messages": bool,
    "ignore_config": bool,
    "auto_reset": bool,
    "port": int,
    "host": str,
}
# Set by the rig itself: not an option.
RESERVED = frozenset({"interface", "channel", "bustype", "context"})

_PARAM_DOC = re.compile(r":param\s+(?:(\w[\w\[\], .|]*?)\s+)?(\w+)\s*:")


class BusOptionsError(ValueError):
    """An option the interface does not accept, or a value of the wrong type."""


@dataclass(frozen=True)
class InterfaceOptions:
    """The options one python-can interface accepts, with the type each declares (or None)."""

    interface: str
    types: dict[str, type | None]

    def names(self) -> tuple[str, ...]:
        return tuple(sorted(self.types))


def interfaces() -> tuple[str, ...]:
    """Every interface name python-can knows (installed or not)."""
    from can.interfaces import BACKENDS

    return tuple(sorted(BACKENDS))


def _declared_type(annotation: Any, default: Any) -> type | None:
    for candidate in (annotation, type(default) if default not in (None, inspect._empty) else None):
        if candidate in (bool, int, float, str):
            return candidate
        origin = typing.get_args(candidate)
        simple = [t for t in origin if t in (bool, int, float, str)]
        if len(simple) == 1:
            return simple[0]
    return None


def interface_options(interface: str) -> InterfaceOptions:
    """The options of ``interface``; raises :class:`BusOptionsError` if python-can does not
    know it, or cannot load it (a missing extra: the message says which)."""
    from can.interface import _get_class_for_interface

    if interface not in interfaces():
        raise BusOptionsError(
            f"unknown python-can interface {interface!r}; known: {', '.join(interfaces())}"
        )
    try:
        cls = _get_class_for_interface(interface)
    except Exception as exc:  # CanInterfaceNotImplementedError and import errors of the backend
        raise BusOptionsError(
            f"python-can interface {interface!r} cannot be loaded: {exc}"
        ) from None
    types: dict[str, type | None] = dict.fromkeys(GENERIC_OPTIONS)
    try:
        hints = typing.get_type_hints(cls.__init__)
    except Exception:  # unresolvable forward references: fall back to the defaults' types
        hints = {}
    for name, p in inspect.signature(cls.__init__).parameters.items():
        if name in ("self", "channel") or p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
            continue
        types[name] = _declared_type(hints.get(name, p.annotation), p.default)
    for type_name, name in _PARAM_DOC.findall(inspect.getdoc(cls.__init__) or ""):
        if name in ("self", "channel", "kwargs") or name in types:
            continue
        declared = {"int": int, "float": float, "bool": bool, "str": str}.get(type_name.strip())
        types[name] = declared
    return InterfaceOptions(interface, types)


def _convert(key: str, value: Any, declared: type | None) -> Any:
    if not isinstance(value, str) or declared in (None, str):
        return value
    text = value.strip()
    try:
        if declared is bool:
            lowered = text.lower()
            if lowered in ("1", "true", "yes", "on"):
                return True
            if lowered in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        assert declared is not None
        return declared(text)
    except ValueError:
        raise BusOptionsError(
            f"{key} = {value!r}: expected {declared.__name__ if declared else 'a value'}"
        ) from None


def check_options(interface: str, options: dict[str, Any]) -> dict[str, Any]:
    """``options`` checked against ``interface``: a new dict with strings converted.

    Raises :class:`BusOptionsError` naming the option and listing what the interface accepts.
    """
    if not options:
        return {}
    accepted = interface_options(interface)
    out: dict[str, Any] = {}
    for key, value in options.items():
        if key in RESERVED:
            raise BusOptionsError(
                f"{key}: set rig.can_interface / rig.can_channel instead of a can_option"
            )
        if key not in accepted.types:
            raise BusOptionsError(
                f"{key}: not an option of python-can interface {interface!r}; it accepts: "
                + ", ".join(accepted.names())
            )
        out[key] = _convert(key, value, accepted.types[key] or _KNOWN_TYPES.get(key))
    return out
