"""Shared test helpers: pytest puts this directory on sys.path, so ``from ports import
free_port`` works from tests/ and tests/browser/ alike."""

from __future__ import annotations

from collections.abc import Callable

import pytest
from ports import free_port as _free_port


@pytest.fixture
def free_port() -> Callable[[], int]:
    """A factory of free 127.0.0.1 ports."""
    return _free_port
