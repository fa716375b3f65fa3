"""One list per kind: a small, typed registry of named implementations.

Each kind of block that an operator can choose (estimators, controllers, rider profiles, rigs,
vehicles) is written once, as entries of a :class:`Registry`; the settings, the API's enums and
the dashboard's choices read the names and descriptions from it, so adding an implementation is
one module plus one ``register`` call. Pure data: no I/O, no threads.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")


class UnknownKindError(LookupError):
    """A name that is not registered; the message lists the registered ones."""

    def __init__(self, kind: str, name: str, known: tuple[str, ...]) -> None:
        super().__init__(f"unknown {kind} {name!r}; known: {', '.join(known) or '(none)'}")
        self.kind = kind
        self.name = name
        self.known = known


@dataclass(frozen=True)
class Entry(Generic[T]):
    """A registered implementation: its public name, a label and one sentence for people."""

    name: str
    label: str
    description: str
    value: T


class Registry(Generic[T]):
    """Named implementations of one kind, in registration order (the first is the default)."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._entries: dict[str, Entry[T]] = {}

    def register(self, name: str, value: T, *, label: str, description: str) -> T:
        if not name or name != name.strip() or not name.replace("_", "").replace("-", "").isalnum():
            raise ValueError(f"{self.kind} name {name!r}: letters, digits, '_' or '-' only")
        if name in self._entries:
            raise ValueError(f"{self.kind} {name!r} is registered twice")
        self._entries[name] = Entry(name=name, label=label, description=description, value=value)
        return value

    def get(self, name: str) -> T:
        return self.entry(name).value

    def entry(self, name: str) -> Entry[T]:
        try:
            return self._entries[name]
        except KeyError:
            raise UnknownKindError(self.kind, name, self.names()) from None

    def names(self) -> tuple[str, ...]:
        return tuple(self._entries)

    def entries(self) -> tuple[Entry[T], ...]:
        return tuple(self._entries.values())

    @property
    def default(self) -> str:
        if not self._entries:
            raise LookupError(f"no {self.kind} is registered")
        return next(iter(self._entries))

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[Entry[T]]:
        return iter(self.entries())

    def __len__(self) -> int:
        return len(self._entries)
