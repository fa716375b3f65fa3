"""E-stop feedback in the dashboard: press → ESTOP on screen, and → confirmed by the console.

One ``countersteer serve`` (simulated rig) and Debian's chromium (headless, software WebGL),
the 3D view hidden and shown, ``--presses`` clicks each from IDLE and from RUN (the bike
moving: the 3D view draws every frame). "Shown" is the
first animation frame after the badge says ESTOP (the frame that paints it), from the press
event's timestamp; "confirmed" is when the first ESTOP sample (or status) reached the page.
Prints a markdown table and writes bench/results/dashboard.md.

    .venv/bin/python bench/bench_dashboard.py [--presses 20]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
from pathlib import Path

import httpx

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests" / "browser"))
sys.path.insert(0, str(HERE.parent / "tests"))  # ports.py

from browser_support import (  # noqa: E402
    CHROMIUM,
    CHROMIUM_ARGS,
    PageRecord,
    Server,
    measure_estop,
    open_page,
    percentile,
    settle,
)


def row(name: str, values: list[float]) -> str:
    return (
        f"| {name} | {len(values)} | {statistics.median(values):.0f} | "
        f"{percentile(values, 90):.0f} | {percentile(values, 99):.0f} | {max(values):.0f} |"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presses", type=int, default=20)
    args = ap.parse_args()
    if not CHROMIUM.exists():
        print(f"{CHROMIUM} missing", file=sys.stderr)
        return 2
    from playwright.sync_api import sync_playwright

    lines = []
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        srv = Server(data_dir=Path(tmp))
        srv.start()
        try:
            settle(srv)
            api = httpx.Client(base_url=srv.url, timeout=5)
            for view3d in (False, True):
                record = PageRecord()
                context, page = open_page(browser, srv.url, record, view3d=view3d)
                page.wait_for_function("window.countersteer.plots.samplesSeen > 20", timeout=15000)
                if view3d:
                    page.frame_locator("#viser-frame").locator("canvas").first.wait_for(
                        timeout=20000
                    )
                    page.wait_for_timeout(3000)  # viser loaded and drawing
                for from_run in (False, True):
                    shown, confirmed = measure_estop(page, api, args.presses, from_run=from_run)
                    label = ("3D view shown" if view3d else "3D view hidden") + (
                        ", from RUN" if from_run else ", from IDLE"
                    )
                    lines.append(row(f"{label}: press → ESTOP on screen", shown))
                    lines.append(row(f"{label}: press → confirmed by a sample", confirmed))
                context.close()
            api.close()
        finally:
            srv.stop()
            browser.close()
    load = os.getloadavg()
    text = "\n".join(
        [
            "# Dashboard e-stop feedback",
            "",
            f"Command: `.venv/bin/python bench/bench_dashboard.py --presses {args.presses}`. "
            f"Headless Debian chromium ({CHROMIUM}), software WebGL, one `countersteer serve` "
            f"on the simulated rig, Python {platform.python_version()}, "
            f"{os.cpu_count()} CPUs, load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} "
            "(shared machine). Milliseconds; the page at 1600×1250 (3D hidden) or 1100×1250 "
            "(3D shown). 'On screen': the first animation frame after the badge switched (the "
            "badge switches in the press's own event handler); 'confirmed': the first ESTOP "
            "sample or status that reached the page.",
            "",
            "| case | presses | median | p90 | p99 | max |",
            "|---|---|---|---|---|---|",
            *lines,
            "",
        ]
    )
    print(text)
    out = HERE / "results" / "dashboard.md"
    out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
