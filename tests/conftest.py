"""Shared test helpers: pytest puts this directory on sys.path, so ``from ports import
free_port`` and ``from lockstep import run_ticks`` work from tests/ and tests/browser/ alike."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from ports import free_port as _free_port


@pytest.fixture
def free_port() -> Callable[[], int]:
    """A factory of free 127.0.0.1 ports."""
    return _free_port


@pytest.fixture
def make_lockstep(tmp_path: Path) -> Iterator[Callable[..., Any]]:
    """A factory of lockstep consoles (``lockstep.lockstep_console``; the data directory
    defaults to the test's ``tmp_path``), each stopped after the test."""
    from lockstep import lockstep_console

    made: list[Any] = []

    def make(data_dir: Path | None = None, **kwargs: Any) -> Any:
        console = lockstep_console(tmp_path if data_dir is None else data_dir, **kwargs)
        made.append(console)
        return console

    yield make
    for console in made:
        console.stop()
