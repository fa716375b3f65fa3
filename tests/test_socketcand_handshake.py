"""Opening a socketcand bus whose daemon sends a frame in the same read as its ``< ok >``
(a busy bus): python-can's client compares the whole read and fails; the console connects
again (the flake of tests/test_drive_two_process.py under load, and a real rig's start)."""

from __future__ import annotations

import socket
import threading

import pytest

from backend.rig.can_rig import (
    SOCKETCAND_HANDSHAKE_ATTEMPTS,
    CanRigConfig,
    RigOpenError,
    open_bus,
)


class HandshakeDaemon:
    """A socketcand stand-in: its first ``coalesced`` connections answer ``< open >`` with
    ``< ok >`` and a frame in one segment; the next ones shake hands properly."""

    def __init__(self, coalesced: int) -> None:
        self.coalesced = coalesced
        self.connections = 0
        self._listen = socket.create_server(("127.0.0.1", 0))
        self.port = self._listen.getsockname()[1]
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self._listen.accept()
            except OSError:
                return
            self.connections += 1
            with conn:
                conn.sendall(b"< hi >")
                conn.recv(256)  # < open can0 >
                if self.connections <= self.coalesced:
                    conn.sendall(b"< ok >< frame 180 1.000000 00 >")
                    continue
                conn.sendall(b"< ok >")
                conn.recv(256)  # < rawmode >
                conn.sendall(b"< ok >")
                conn.recv(256)  # held open until the client closes

    def close(self) -> None:
        self._listen.close()


def _config(port: int) -> CanRigConfig:
    return CanRigConfig(
        interface="socketcand", channel="can0", bus_kwargs={"host": "127.0.0.1", "port": port}
    )


def test_a_frame_with_the_ok_is_met_by_connecting_again() -> None:
    daemon = HandshakeDaemon(coalesced=1)
    try:
        bus = open_bus(_config(daemon.port))
        bus.shutdown()
        assert daemon.connections == 2
    finally:
        daemon.close()


def test_it_gives_up_after_a_few_connections_with_the_reason() -> None:
    daemon = HandshakeDaemon(coalesced=SOCKETCAND_HANDSHAKE_ATTEMPTS)
    try:
        with pytest.raises(RigOpenError, match="Expected '< ok >' got: '< ok >< frame"):
            open_bus(_config(daemon.port))
        assert daemon.connections == SOCKETCAND_HANDSHAKE_ATTEMPTS
    finally:
        daemon.close()
