"""``countersteer estop``: stop the motor of a running console when the dashboard cannot.

In order, until one is confirmed:

1. the console's dedicated e-stop listener (its own socket and thread, answered only once the
   loop shows ESTOP): ``--url``, else ``estop_url`` from ``DATA_DIR/serve.json`` (written by
   ``countersteer serve``);
2. ``POST /api/estop`` on the console's HTTP port (``url`` in the same file);
3. with ``--can`` (or when both fail on a CAN rig): ``ConsoleEStop`` frames straight onto the
   CAN bus of the config, which the drive obeys whatever the console does.

Exit 0 when a path confirmed the stop, 1 when none did (then use the drive's own e-stop input).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

NAME = "estop"
HELP = "emergency stop of a running console (listener, HTTP, or ConsoleEStop on the CAN bus)"
TIMEOUT_S = 1.0
CAN_REPEATS = 3  # the frame is sent this many times: one lost frame must not matter


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--url", help="the e-stop listener's URL (default: DATA_DIR/serve.json)")
    p.add_argument("--config", help="settings file (default config/countersteer.toml)")
    p.add_argument(
        "--can", action="store_true", help="also send ConsoleEStop on the config's CAN bus"
    )


def _post(url: str) -> tuple[bool, str]:
    import httpx

    try:
        r = httpx.post(url, timeout=TIMEOUT_S)
    except httpx.HTTPError as exc:
        return False, f"{url}: {type(exc).__name__}: {exc}"
    try:
        body: Any = r.json()
    except ValueError:
        body = {}
    message = body.get("message", r.text[:200]) if isinstance(body, dict) else r.text[:200]
    return r.status_code == 200, f"{url}: {r.status_code} {message}"


def _serve_file(data_dir: Path) -> dict[str, Any]:
    try:
        info = json.loads((data_dir / "serve.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return info if isinstance(info, dict) else {}


def _can_estop(settings: Any) -> tuple[bool, str]:
    if settings.rig.kind != "can":
        return False, "CAN: the simulated rig's bus is inside the console process"
    from backend.rig.can_rig import CanRigConfig, RigOpenError, open_bus
    from backend.rig.codec import Codec, EStopFrame

    r = settings.rig
    config = CanRigConfig(interface=r.can_interface, channel=r.can_channel, bitrate=r.can_bitrate)
    try:
        bus = open_bus(config)
    except RigOpenError as exc:
        return False, f"CAN: {exc}"
    try:
        codec = Codec()
        for counter in range(CAN_REPEATS):
            bus.send(codec.encode(EStopFrame(request=True, counter=counter)), timeout=0.1)
    except Exception as exc:  # python-can raises CanError and OS errors alike
        return False, f"CAN {r.can_interface}:{r.can_channel}: not sent: {exc}"
    finally:
        bus.shutdown()
    return True, f"CAN {r.can_interface}:{r.can_channel}: ConsoleEStop sent {CAN_REPEATS} times"


def run(args: argparse.Namespace) -> int:
    from backend.cli import UsageError
    from backend.settings import SettingsError, load_settings

    try:
        settings = load_settings(args.config)
    except SettingsError as exc:
        raise UsageError(str(exc)) from None
    info = _serve_file(Path(settings.paths.data_dir))
    urls = [u for u in (args.url or info.get("estop_url"),) if u]
    if info.get("url"):
        urls.append(f"{info['url']}/api/estop")
    confirmed = False
    for url in urls:
        ok, said = _post(url)
        print(("stopped: " if ok else "failed: ") + said, flush=True)
        if ok:
            confirmed = True
            break
    if not urls:
        print(f"no running console found ({settings.paths.data_dir}/serve.json); try --url")
    if args.can or (not confirmed and settings.rig.kind == "can"):
        ok, said = _can_estop(settings)
        print(("stopped: " if ok else "failed: ") + said, flush=True)
        confirmed = confirmed or ok
    if not confirmed:
        print("NOT CONFIRMED: use the drive's own e-stop input", flush=True)
    return 0 if confirmed else 1
