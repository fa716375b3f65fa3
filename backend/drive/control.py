"""The reference drive's control API: JSON lines over TCP on loopback.

One request per line, one answer per line; nothing else is accepted (a browser's HTTP request
is not a JSON object and is answered with an error and the connection closed)::

    {"op": "status"}
    {"op": "rider", "profile": "step", "torque_nm": 5.0}       # core.rider.RiderProfile fields
    {"op": "inject", "kind": "drop", "frames": ["DriveMeasurement"], "count": 3}
    {"op": "clear"}

Answers are ``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``. Lines are capped at
:data:`MAX_LINE_BYTES`; the server binds loopback only.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import socket
import socketserver
import threading
from typing import Any

from backend.rig.codec import FrameName
from backend.rig.sim_drive import FaultInjection, SimDrive
from core.rider import RiderProfile

log = logging.getLogger(__name__)

MAX_LINE_BYTES = 4096
_RIDER_FIELDS = {f.name for f in dataclasses.fields(RiderProfile)} - {"kind", "hold_angle_rad"}


class ControlError(ValueError):
    """A request that cannot be carried out (the answer's ``error``)."""


def handle_request(drive: SimDrive, request: object) -> dict[str, Any]:
    """Carry out one decoded request against ``drive``; the answer as a dict."""
    if not isinstance(request, dict):
        raise ControlError("a request is a JSON object")
    op = request.get("op")
    if op == "status":
        sample = drive.last_sample
        return {
            "ok": True,
            "state": drive.drive_state,
            "period_index": drive.period_index,
            "angle_rad": sample.angle_rad if sample else 0.0,
            "current_a": sample.current_a if sample else 0.0,
            "applied_voltage_v": drive.applied_voltage_v,
            "rider": drive.rider.kind,
            "true_rider_torque_nm": drive.true_rider_torque_nm,
            "last_heartbeat_mode": drive.last_heartbeat_mode,
        }
    if op == "rider":
        kind = request.get("profile")
        extra = {k: v for k, v in request.items() if k not in ("op", "profile")}
        unknown = sorted(set(extra) - _RIDER_FIELDS)
        if not isinstance(kind, str) or unknown:
            raise ControlError(f"rider needs 'profile' and fields of {sorted(_RIDER_FIELDS)}")
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in extra.values()):
            raise ControlError("rider fields are numbers")
        try:
            drive.set_rider(RiderProfile(kind=kind, **extra))
        except (TypeError, ValueError) as exc:
            raise ControlError(str(exc)) from None
        return {"ok": True, "rider": kind}
    if op == "inject":
        try:
            injection = FaultInjection(
                kind=request.get("kind"),  # type: ignore[arg-type]
                frames=tuple(FrameName(f) for f in request.get("frames", ["DriveMeasurement"])),
                count=request.get("count"),
                delay_periods=int(request.get("delay_periods", 5)),
            )
            drive.inject(injection)
        except (TypeError, ValueError) as exc:
            raise ControlError(str(exc)) from None
        return {"ok": True, "injected": injection.kind.value}
    if op == "clear":
        drive.clear_injections()
        return {"ok": True}
    raise ControlError(f"unknown op {op!r}: status, rider, inject, clear")


class ControlServer:
    """Serves :func:`handle_request` on ``127.0.0.1:port`` (0: any free port) in a thread."""

    def __init__(self, drive: SimDrive, port: int = 0) -> None:
        self.drive = drive

        class Handler(socketserver.StreamRequestHandler):
            def handle(inner) -> None:  # noqa: N805 (the handler's own instance)
                while True:
                    line = inner.rfile.readline(MAX_LINE_BYTES + 1)
                    if not line:
                        return
                    if len(line) > MAX_LINE_BYTES:
                        inner._answer({"ok": False, "error": "line too long"})
                        return
                    try:
                        answer = handle_request(drive, json.loads(line))
                    except (ControlError, json.JSONDecodeError, UnicodeDecodeError) as exc:
                        inner._answer({"ok": False, "error": str(exc)})
                        if not line.lstrip().startswith(b"{"):
                            return  # not our protocol (an HTTP request, say): hang up
                        continue
                    inner._answer(answer)

            def _answer(inner, answer: dict[str, Any]) -> None:  # noqa: N805
                inner.wfile.write(json.dumps(answer).encode() + b"\n")

        class Server(socketserver.ThreadingTCPServer):
            daemon_threads = True
            allow_reuse_address = True

        self._server = Server(("127.0.0.1", port), Handler)
        self.port: int = self._server.server_address[1]
        self._thread = threading.Thread(
            target=self._server.serve_forever, name="drive-control", daemon=True
        )

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()


class DriveControlClient:
    """A small client of :class:`ControlServer` (tests, scripts)."""

    def __init__(self, port: int, host: str = "127.0.0.1", timeout_s: float = 10.0) -> None:
        self._sock = socket.create_connection((host, port), timeout=timeout_s)
        self._file = self._sock.makefile("rwb")

    def call(self, op: str, **fields: Any) -> dict[str, Any]:
        self._file.write(json.dumps({"op": op, **fields}).encode() + b"\n")
        self._file.flush()
        answer: dict[str, Any] = json.loads(self._file.readline())
        if not answer.get("ok"):
            raise ControlError(answer.get("error", "refused"))
        return answer

    def close(self) -> None:
        self._file.close()
        self._sock.close()
