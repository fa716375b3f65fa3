"""A small stand-in for socketcand: a CAN bus that crosses processes over loopback TCP.

socketcand itself needs kernel SocketCAN; python-can's ``socketcand`` client only speaks its text
protocol, which this server implements for the client's raw mode: ``< hi >``, ``< open CH >`` →
``< ok >``, ``< rawmode >`` → ``< ok >``, then ``< send ID DLC B0 B1 .. >`` from a client is
delivered to every OTHER client of the same channel as ``< frame ID SECS.USECS HEX >`` (a CAN
node does not receive its own frames). Error frames cannot cross: the client sends them as data.

    python tests/socketcand_server.py --port 29536     # or SocketcandServer() in a test
"""

from __future__ import annotations

import argparse
import socket
import threading
import time


class SocketcandServer:
    """Threaded server on ``127.0.0.1:port`` (0: any free port; read :attr:`port`)."""

    def __init__(self, port: int = 0) -> None:
        self._listener = socket.create_server(("127.0.0.1", port))
        self.port: int = self._listener.getsockname()[1]
        self._lock = threading.Lock()
        self._clients: dict[socket.socket, str] = {}  # raw-mode clients and their channel
        self._stop = threading.Event()
        self.frames = 0
        self._thread = threading.Thread(target=self._accept, name="socketcand", daemon=True)

    def __enter__(self) -> SocketcandServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._listener.close()
        with self._lock:
            for s in list(self._clients):
                s.close()
            self._clients.clear()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        buffer = ""
        channel: str | None = None
        try:
            conn.sendall(b"< hi >")
            while not self._stop.is_set():
                data = conn.recv(4096)
                if not data:
                    return
                buffer += data.decode("ascii", errors="replace")
                while ">" in buffer:
                    start = buffer.find("<")
                    end = buffer.find(">")
                    if start == -1 or start > end:
                        buffer = buffer[end + 1 :]
                        continue
                    words = buffer[start + 1 : end].split()
                    buffer = buffer[end + 1 :]
                    if not words:
                        continue
                    if words[0] == "open" and len(words) == 2:
                        channel = words[1]
                        conn.sendall(b"< ok >")
                    elif words[0] == "rawmode" and channel is not None:
                        conn.sendall(b"< ok >")
                        with self._lock:
                            self._clients[conn] = channel
                    elif words[0] == "send" and channel is not None and len(words) >= 3:
                        self._deliver(conn, channel, words[1], words[3:])
                    else:
                        conn.sendall(b"< error unknown command >")
        except OSError:
            return
        finally:
            with self._lock:
                self._clients.pop(conn, None)
            conn.close()

    def _deliver(self, sender: socket.socket, channel: str, can_id: str, data: list[str]) -> None:
        payload = "".join(f"{int(b, 16):02X}" for b in data)
        now = time.time()
        line = f"< frame {can_id} {int(now)}.{int(now % 1 * 1e6):06d} {payload} >".encode()
        with self._lock:  # one writer at a time: lines of two senders never interleave
            self.frames += 1
            for s, ch in list(self._clients.items()):
                if ch != channel or s is sender:
                    continue
                try:
                    s.sendall(line)
                except OSError:
                    self._clients.pop(s, None)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, default=29536)
    args = ap.parse_args()
    server = SocketcandServer(args.port)
    print(f"socketcand stand-in on 127.0.0.1:{server.port}", flush=True)
    server.start()
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
