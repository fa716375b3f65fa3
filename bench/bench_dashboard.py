"""E-stop feedback in the dashboard: press → ESTOP on screen, and → confirmed by the console.

One ``countersteer serve`` (simulated rig) and Debian's chromium (headless, software WebGL),
the 3D view hidden and shown, ``--presses`` clicks each from IDLE (the bike at rest: the 3D
view drawn once) and from RUN (the bike moving under a rider's 2 N m, 0.5 Hz sine: the 3D view
draws every frame). "Shown" is the first animation frame after the badge says ESTOP (the
frame that paints it), from the press event's timestamp; "confirmed" is when the first ESTOP
sample (or status) reached the page.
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


def long_tasks_ms(probe: dict) -> float:
    """How much of the press → frame interval the page's long tasks took (their overlap)."""
    return sum(
        max(0.0, min(start + length, probe["shown"]) - max(start, probe["pressed"]))
        for start, length, _ in probe["longTasks"]
    )


def long_task_owners(probe: dict) -> str:
    """Whose the overlapping long tasks were (the page itself, or one of its frames)."""
    owners = {
        whose
        for start, length, whose in probe["longTasks"]
        if min(start + length, probe["shown"]) > max(start, probe["pressed"])
    }
    return ", ".join(sorted(owners)) or "none"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presses", type=int, default=20)
    args = ap.parse_args()
    if not CHROMIUM.exists():
        print(f"{CHROMIUM} missing", file=sys.stderr)
        return 2
    from playwright.sync_api import sync_playwright

    lines = []
    worst: list[tuple[str, dict]] = []  # each case's slowest press, split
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
                    probes: list[dict] = []
                    shown, confirmed = measure_estop(
                        page, api, args.presses, from_run=from_run, probes=probes
                    )
                    label = ("3D view shown" if view3d else "3D view hidden") + (
                        ", from RUN" if from_run else ", from IDLE"
                    )
                    lines.append(row(f"{label}: press → ESTOP on screen", shown))
                    lines.append(row(f"{label}: press → confirmed by a sample", confirmed))
                    worst.append((label, max(probes, key=lambda p: p["shown"] - p["pressed"])))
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
            "Each case's slowest press, split: press → the page's pointerdown listener ran "
            "(the main thread was busy), → the badge switched (the click handler), → the "
            "next frame; and the main-thread long tasks (> 50 ms) overlapping the press.",
            "",
            "| case | on screen | before the listener | to the switch | to the frame | "
            "long tasks |",
            "|---|---|---|---|---|---|",
            *(
                f"| {label} | {p['shown'] - p['pressed']:.0f} | "
                f"{p['handled'] - p['pressed']:.0f} | {p['switched'] - p['handled']:.0f} | "
                f"{p['shown'] - p['switched']:.0f} | {long_tasks_ms(p):.0f} "
                f"({long_task_owners(p)}) |"
                for label, p in worst
            ),
            "",
        ]
    )
    print(text)
    out = HERE / "results" / "dashboard.md"
    out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
