"""What routes depend on: the console the app was built around, and the token check."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends
from starlette.requests import HTTPConnection

from backend.console import Console, ConsoleError


def get_console(connection: HTTPConnection) -> Console:
    """The app's console (``create_app`` stores it; HTTP routes and WebSockets alike)."""
    console: Console = connection.app.state.console
    return console


ConsoleDep = Annotated[Console, Depends(get_console)]


def require_token(connection: HTTPConnection) -> None:
    """Bearer token check for every state-changing route but the e-stop (none configured:
    loopback only, see ``countersteer serve``)."""
    token = connection.app.state.console.settings.server.token
    if token is None:
        return
    header = connection.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    # bytes, not str: compare_digest refuses non-ASCII str (a 500 instead of a 401);
    # header values arrive latin-1 decoded, so latin-1 gives back the bytes sent
    if scheme.lower() != "bearer" or not hmac.compare_digest(
        value.strip().encode("latin-1"), token.encode("utf-8")
    ):
        raise ConsoleError("unauthorized", "missing or wrong bearer token", 401)


AUTH = [Depends(require_token)]
