"""``countersteer serve``: the console (loop, API, dashboard, 3D view) on the simulated rig by
default, or on the CAN rig named in the config.

SIGINT/SIGTERM stop the motor first: the e-stop is latched (the loop takes it at its next tick)
and confirmed, or the zero command is written directly, before the HTTP server starts its
graceful shutdown (``server.shutdown_timeout_s``); the process exits within 3 s whatever
requests or WebSockets are open. Beside the HTTP port runs the dedicated e-stop listener
(``backend.api.estop_listener``); its address is printed, reported in ``/api/status``
(``estop_url``) and written to ``DATA_DIR/serve.json`` for ``countersteer estop``.
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import json
import logging
import os
import secrets
import signal
import socket
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from backend.console import Console

NAME = "serve"
HELP = "run the console: control loop, REST API, dashboard and 3D view"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", help="bind address (default from config: 127.0.0.1)")
    p.add_argument("--port", type=int, help="HTTP port (default from config: 8000)")
    p.add_argument("--viser-port", type=int, help="3D view port (default from config: 8080)")
    p.add_argument(
        "--estop-port", type=int, help="e-stop listener port (default from config: 0, any free)"
    )
    p.add_argument("--config", help="settings file (default config/countersteer.toml)")
    p.add_argument("--no-viewer", action="store_true", help="do not start the viser 3D view")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _bind(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    sock.set_inheritable(True)
    return sock


def run(args: argparse.Namespace) -> int:
    from backend.cli import UsageError
    from backend.settings import SettingsError, load_settings

    for name in ("port", "viser_port", "estop_port"):
        value = getattr(args, name)
        if value is not None and not 0 <= value <= 65535:
            raise UsageError(f"--{name.replace('_', '-')} must be within 0..65535")
    overrides = {}
    try:
        settings = load_settings(args.config)
    except SettingsError as exc:
        raise UsageError(str(exc)) from None
    server = settings.server.model_dump()
    if args.host:
        server["host"] = args.host
    if args.port is not None:
        server["port"] = args.port
    if args.viser_port is not None:
        server["viser_port"] = args.viser_port
    if args.estop_port is not None:
        server["estop_port"] = args.estop_port
    generated = None
    if not _is_loopback(server["host"]) and not server.get("token"):
        # Jupyter-style: never expose an unauthenticated motor to the network.
        generated = secrets.token_urlsafe(24)
        server["token"] = generated
    overrides["server"] = server
    try:
        settings = load_settings(args.config, **overrides)
    except SettingsError as exc:
        raise UsageError(str(exc)) from None

    import uvicorn

    from backend.api import create_app
    from backend.api.connections import connection_budget, guarded_protocol, raise_fd_limit
    from backend.api.estop_listener import EStopListener
    from backend.console import Console

    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    s = settings.server
    # Bind before anything starts: a second console started by mistake must stop here, before
    # its rig and loop exist (on a CAN rig its commands would reach the running console's bus).
    try:
        sock = _bind(s.host, s.port)
    except OSError as exc:
        raise UsageError(f"cannot listen on {s.host}:{s.port}: {exc.strerror or exc}") from None
    try:
        estop_sock = _bind(s.host, s.estop_port)
    except OSError as exc:
        sock.close()
        raise UsageError(
            f"cannot listen for e-stops on {s.host}:{s.estop_port}: {exc.strerror or exc}"
        ) from None
    fd_soft, fd_hard = raise_fd_limit()
    max_connections = connection_budget(s.max_connections, fd_soft)
    try:
        console = Console(settings, with_viewer=not args.no_viewer)
    except Exception as exc:  # a bad data dir, parameters file or rig: say it in one line
        sock.close()
        estop_sock.close()
        raise UsageError(f"cannot start the console: {exc}") from None
    app = create_app(console)
    # one below the loop's SCHED_FIFO priority (0 = normal scheduling, as the loop)
    listener = EStopListener(
        console, estop_sock, realtime_priority=max(0, settings.loop.realtime_priority - 1)
    )
    listener.start()  # before the loop's first tick: the stop works from the start
    app.state.estop_port = listener.port
    port = sock.getsockname()[1]
    estop_url = f"http://{s.host}:{listener.port}/estop"
    serve_file = _write_serve_file(console, f"http://{s.host}:{port}", estop_url)

    class _Server(uvicorn.Server):
        stopping = False

        def startup_banner(self) -> None:
            print(f"Countersteer {settings.rig.kind} rig, loop at {settings.loop.rate_hz:g} Hz")
            print(f"  dashboard: http://{s.host}:{port}/")
            print(f"  API docs:  http://{s.host}:{port}/docs")
            print(f"  e-stop:    POST {estop_url}  (or: countersteer estop)")
            if console.viser_port is not None:
                print(f"  3D view:   http://{s.host}:{console.viser_port}/")
            if generated:
                print(f"  token (printed once): {generated}")
            print(
                f"  limits: {max_connections} connections (RLIMIT_NOFILE {fd_soft}/{fd_hard}), "
                f"{s.max_stream_clients} stream clients, bodies ≤ {s.max_body_bytes} B"
            )
            sys.stdout.flush()

        async def startup(self, sockets: list[socket.socket] | None = None) -> None:
            await super().startup(sockets)
            self.startup_banner()

        def handle_exit(self, sig: int, frame: Any) -> None:
            # the motor first, before uvicorn waits for any connection
            if not self.stopping:
                self.stopping = True
                stop_motor_for_shutdown(console, signal.Signals(sig).name)
                _exit_guard(console, EXIT_DEADLINE_S)
            super().handle_exit(sig, frame)

    protocol = guarded_protocol(max_connections, s.header_timeout_s, sock)
    app.state.connection_stats = protocol.stats  # refused, evicted, timeouts (for /metrics)
    config = uvicorn.Config(
        app,
        host=s.host,
        port=s.port,
        log_level=args.log_level,
        lifespan="on",
        http=protocol,
        backlog=128,  # what waits beyond it, the kernel drops (the client retries)
        timeout_graceful_shutdown=s.shutdown_timeout_s,  # type: ignore[arg-type]  # a float works
        timeout_keep_alive=5,
        h11_max_incomplete_event_size=16 * 1024,  # request line + headers
        ws_max_size=s.max_body_bytes,
        ws_ping_interval=5.0,
        ws_ping_timeout=5.0,
    )
    uvicorn_server = _Server(config)
    # SIGTERM (docker stop, systemd) takes the same path as SIGINT: the e-stop, uvicorn's
    # shutdown, the lifespan stops the console, then the signal re-raised as KeyboardInterrupt.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        with contextlib.suppress(KeyboardInterrupt):
            uvicorn_server.run(sockets=[sock])
    finally:
        console.estop()
        console.stop()  # again if the lifespan did (safe twice), or first on a forced exit
        listener.stop()
        _remove_serve_file(serve_file)
    print("Countersteer stopped: motor command zero, recording closed.", flush=True)
    return 0


EXIT_DEADLINE_S = 2.8  # the process is gone within 3 s of the signal, whatever hangs
CONFIRM_PERIODS = 5  # the loop must show ESTOP within this many periods, else zero it directly


def stop_motor_for_shutdown(console: Console, why: str) -> None:
    """Latch the e-stop and wait (a few periods at most) for the loop to show it; a loop that
    does not answer gets the zero command written straight to the rig."""
    runtime = console.runtime
    after = runtime.status.seq
    console.estop()
    deadline = time.monotonic() + CONFIRM_PERIODS * console.dt
    while time.monotonic() < deadline:
        st = runtime.status
        if st.mode.value == "ESTOP" and st.seq > after:
            print(
                f"{why}: e-stop latched at tick {st.seq} (signal after tick {after}): motor "
                "command zero; shutting down",
                flush=True,
            )
            return
        time.sleep(console.dt / 10)
    with contextlib.suppress(Exception):
        console.rig.send_estop()
        console.rig.write_command(0.0, False)
    print(
        f"{why}: the loop did not show ESTOP within {CONFIRM_PERIODS} periods: zero command "
        "and ConsoleEStop written directly; shutting down",
        flush=True,
    )


def _exit_guard(console: Console, after_s: float) -> None:
    """Exit the process ``after_s`` from now if the shutdown is still running (motor zero)."""

    def fire() -> None:
        with contextlib.suppress(Exception):
            console.rig.send_estop()
            console.rig.write_command(0.0, False)
        print(
            f"shutdown still running {after_s:g} s after the signal: exiting now "
            "(motor command zero)",
            flush=True,
        )
        os._exit(0)

    timer = threading.Timer(after_s, fire)
    timer.daemon = True
    timer.start()


def _write_serve_file(console: Console, url: str, estop_url: str) -> Path | None:
    """DATA_DIR/serve.json: where this console answers (read by ``countersteer estop``)."""
    from backend.runio import write_text_atomic

    path = console.data_dir / "serve.json"
    info = {"pid": os.getpid(), "url": url, "estop_url": estop_url}
    try:
        write_text_atomic(path, json.dumps(info) + "\n")
    except OSError as exc:
        logging.getLogger(__name__).warning("cannot write %s: %s", path, exc)
        return None
    return path


def _remove_serve_file(path: Path | None) -> None:
    if path is None:
        return
    with contextlib.suppress(OSError, ValueError):
        if json.loads(path.read_text(encoding="utf-8")).get("pid") == os.getpid():
            path.unlink()
