"""``countersteer serve``: the console (loop, API, dashboard, 3D view) on the simulated rig by
default, or on the CAN rig named in the config. Stops cleanly on SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import logging
import secrets
import signal
import socket
import sys

NAME = "serve"
HELP = "run the console: control loop, REST API, dashboard and 3D view"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", help="bind address (default from config: 127.0.0.1)")
    p.add_argument("--port", type=int, help="HTTP port (default from config: 8000)")
    p.add_argument("--viser-port", type=int, help="3D view port (default from config: 8080)")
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

    for name in ("port", "viser_port"):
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
        console = Console(settings, with_viewer=not args.no_viewer)
    except Exception as exc:  # a bad data dir, parameters file or rig: say it in one line
        sock.close()
        raise UsageError(f"cannot start the console: {exc}") from None
    app = create_app(console)

    class _Server(uvicorn.Server):
        def startup_banner(self) -> None:
            port = self.servers[0].sockets[0].getsockname()[1] if self.servers else s.port
            print(f"Countersteer {settings.rig.kind} rig, loop at {settings.loop.rate_hz:g} Hz")
            print(f"  dashboard: http://{s.host}:{port}/")
            print(f"  API docs:  http://{s.host}:{port}/docs")
            if console.viser_port is not None:
                print(f"  3D view:   http://{s.host}:{console.viser_port}/")
            if generated:
                print(f"  token (printed once): {generated}")
            sys.stdout.flush()

        async def startup(self, sockets: list[socket.socket] | None = None) -> None:
            await super().startup(sockets)
            self.startup_banner()

    config = uvicorn.Config(app, host=s.host, port=s.port, log_level=args.log_level, lifespan="on")
    uvicorn_server = _Server(config)
    # SIGTERM (docker stop, systemd) takes the same clean path as SIGINT: uvicorn shuts down,
    # the lifespan stops the console, then re-raises the signal as KeyboardInterrupt.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    with contextlib.suppress(KeyboardInterrupt):
        uvicorn_server.run(sockets=[sock])
    print("Countersteer stopped: motor command zero, recording closed.", flush=True)
    return 0
