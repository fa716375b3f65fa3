"""The one base of every refusal the service reports to a user.

An error carries a machine-readable ``code``, a sentence (``str(exc)``), the HTTP ``status`` the
API answers with and optional ``extra`` fields (e.g. the closed-loop poles of refused gains). The
API handles this one base, once, in the ``{"code", "message", ...}`` error contract.
"""

from __future__ import annotations

from typing import Any


class CountersteerError(Exception):
    """A refused or failed operation, said in the error contract."""

    default_status = 409

    def __init__(self, code: str, message: str, status: int | None = None, **extra: Any) -> None:
        super().__init__(message)
        self.code = code
        self.status = self.default_status if status is None else status
        self.extra = extra

    @property
    def message(self) -> str:
        return str(self)
