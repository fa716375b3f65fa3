"""Helpers of the browser tests: the console as a subprocess, a guarded page, back to IDLE."""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
from ports import free_port

REPO = Path(__file__).resolve().parents[2]
CHROMIUM = Path("/usr/bin/chromium")
UPLOT = REPO / "frontend" / "node_modules" / "uplot" / "dist" / "uPlot.esm.js"
SCREENSHOTS = REPO / "artifacts" / "screenshots"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--disable-sync",
    "--disable-quic",
]
STARTUP_TIMEOUT_S = 30.0
# These tests are about the dashboard, not the loop's real-time margin (the control-loop tests
# and bench/ own that). With chromium on the same 2 cores, and other jobs on a shared machine,
# single ticks 100–300 ms late were seen here, and the default 3-period stale/watchdog limits
# (30 ms) latched faults that are no test's subject. 50 periods (0.5 s) keep both checks armed.
# The same for the operator deadman: the page's heartbeats (every 125 ms) are timers of a
# renderer that chromium's own load delays here by up to ~0.5 s; the deadman has its own tests
# (tests/test_operator_deadman.py), the dashboard's get 2 s.
TEST_CONSOLE_ENV = {
    "COUNTERSTEER_RIG__SIMULATED_STALE_AFTER_PERIODS": "50",
    "COUNTERSTEER_RIG__SIM_DRIVE_WATCHDOG_PERIODS": "50",
    # the page's heartbeats stall with chromium on a loaded 2-core machine: a 2 s deadman here
    # (the deadman itself is tested tick by tick in tests/test_operator_deadman.py)
    "COUNTERSTEER_SAFETY__OPERATOR_TIMEOUT_S": "2",
}


def _missing(what: str) -> None:
    if os.environ.get("COUNTERSTEER_REQUIRE_BROWSER") == "1":
        pytest.fail(f"{what} (COUNTERSTEER_REQUIRE_BROWSER=1: browser tests must run)")
    pytest.skip(what)


@dataclass
class Server:
    """One ``countersteer serve`` subprocess on free ports with its own data directory."""

    data_dir: Path
    port: int = field(default_factory=free_port)
    viser_port: int = field(default_factory=free_port)
    proc: subprocess.Popen[bytes] | None = None
    log_path: Path | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> None:
        env = {**os.environ, "COUNTERSTEER_PATHS__DATA_DIR": str(self.data_dir), **TEST_CONSOLE_ENV}
        self.log_path = self.data_dir / f"serve-{self.port}.log"
        log = self.log_path.open("ab")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "backend",
                "serve",
                "--host",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--viser-port",
                str(self.viser_port),
                "--log-level",
                "warning",
            ],
            cwd=REPO,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"countersteer serve exited {self.proc.returncode}:\n{self.log()}"
                )
            try:
                if httpx.get(f"{self.url}/healthz", timeout=1.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        self.stop()
        raise RuntimeError(
            f"countersteer serve not healthy in {STARTUP_TIMEOUT_S} s:\n{self.log()}"
        )

    def stop(self) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self.proc = None

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")[-4000:] if self.log_path else ""


def require_tools() -> None:
    if not CHROMIUM.exists():
        _missing(f"{CHROMIUM} not installed (apt-get install chromium)")
    if not UPLOT.exists():
        _missing("frontend/node_modules missing: run `npm ci` in frontend/ (make does)")


@dataclass
class PageRecord:
    """What a page did that a test may want to assert on."""

    external_requests: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    console: list[str] = field(default_factory=list)


OFF_MACHINE = re.compile(
    r"^(?!(?:https?|wss?)://(?:127\.0\.0\.1|localhost)(?::\d+)?(?:/|$)|data:|blob:)"
)
"""URLs that are not this machine's (nor inline data): the ones the guard refuses."""


def open_page(browser, base_url: str, record: PageRecord, *, view3d: bool = False):  # type: ignore[no-untyped-def]
    """A fresh context (own storage) that refuses and records any request off this machine.

    The 3D view is switched on or off explicitly (the operator's checkbox, kept in
    localStorage): headless chromium renders WebGL in software, which takes a core, and the
    dashboard would otherwise decide by itself (off for software rendering).
    """
    # With the 3D view, a narrower page: software WebGL's cost grows with the iframe's pixels.
    width = 1100 if view3d else 1600
    context = browser.new_context(viewport={"width": width, "height": 1250})
    choice = "on" if view3d else "off"
    # the page only: the init script runs in every frame, and the 3D view's (another site)
    # may not touch storage
    context.add_init_script(
        f"if (window === window.top) localStorage.setItem('countersteer.view3d', '{choice}')"
    )

    def guard(route) -> None:  # type: ignore[no-untyped-def]
        record.external_requests.append(route.request.url)
        route.abort()

    # Only requests off this machine are intercepted (the pattern is matched in Playwright's
    # driver). An intercepted request waits for this handler, which the sync API runs only
    # while the test is inside a Playwright call: with "**/*", every request of the page,
    # its heartbeats included, stalled while a test slept or polled the server with httpx,
    # and the lease lapsed (the "3D window stops beating" of issue 15 was this).
    context.route(OFF_MACHINE, guard)
    page = context.new_page()
    page.on("pageerror", lambda e: record.errors.append(str(e)))
    page.on("console", lambda m: record.console.append(f"{m.type}: {m.text}"))
    page.goto(f"{base_url}/")
    return context, page


def bring_to_idle(api: httpx.Client, timeout_s: float = 5.0) -> None:
    """Whatever an earlier test left: stop identification, disarm, reset a latch."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        st = api.get("/api/status").json()
        mode = st["mode"]
        if mode == "IDLE":
            return
        if st.get("identification"):
            api.post(f"/api/identification/{st['identification']['run_id']}/abort")
        elif mode in ("RUN", "IDENTIFY"):
            api.post("/api/disarm")
        elif mode in ("FAULT", "ESTOP"):
            api.post("/api/reset")
        time.sleep(0.1)
    raise AssertionError(f"console did not return to IDLE: {api.get('/api/status').json()['mode']}")


def settle(server: Server, control_time_s: float = 2.0, timeout_s: float = 10.0) -> None:
    """Let a fresh console run ``control_time_s`` of control time, then bring it to IDLE.

    A console that has just started may latch a start-up fault (a late first tick while
    Python imports and threads start); the tests begin from a settled, IDLE console.
    """
    with httpx.Client(base_url=server.url, timeout=5) as api:
        deadline = time.monotonic() + timeout_s
        while api.get("/api/status").json()["time_s"] < control_time_s:
            if time.monotonic() > deadline:
                raise AssertionError(f"console ran less than {control_time_s} s in {timeout_s} s")
            time.sleep(0.1)
        bring_to_idle(api)


# --- e-stop feedback latency (the browser test and bench/bench_dashboard.py) -----------------

# Armed before each press: the press's event timestamp, and the first animation frame after the
# badge says ESTOP (the frame that paints it), both on the page's performance.now() clock.
ESTOP_PROBE_JS = """() => {
  // pressed: the pointerdown's timestamp; handled: when the page's pointerdown listener ran
  // (the main thread's delay before it); switched: the badge changed; shown: the next frame.
  // longTasks: [start, duration, whose] of main-thread tasks over 50 ms from the probe on
  // (whose: "self", or a frame of the page: "cross-origin-descendant" is the 3D view).
  const w = (window.__estopProbe = {
    pressed: null, handled: null, switched: null, shown: null, longTasks: [],
  });
  new PerformanceObserver((list) => {
    for (const e of list.getEntries()) w.longTasks.push([e.startTime, e.duration, e.name]);
  }).observe({ type: "longtask" });
  window.addEventListener("pointerdown", (ev) => {
    if (ev.target.closest("#estop")) { w.pressed = ev.timeStamp; w.handled = performance.now(); }
  }, { capture: true, once: true });
  const badge = document.getElementById("mode");
  const obs = new MutationObserver(() => {
    if (badge.textContent === "ESTOP" && w.shown === null) {
      obs.disconnect();
      w.switched = performance.now();
      requestAnimationFrame(() => { w.shown = performance.now(); });
    }
  });
  obs.observe(badge, { childList: true, characterData: true, subtree: true });
}"""


MOVING_RIDER = {"profile": "sine", "torque_nm": 2.0, "frequency_hz": 0.5}


def measure_estop(  # type: ignore[no-untyped-def]
    page, api: httpx.Client, presses: int, *, from_run: bool = False, probes=None
) -> tuple[list[float], list[float]]:
    """Click the e-stop ``presses`` times (from IDLE each time, or from RUN with ``from_run``:
    the bike moving under MOVING_RIDER, the 3D view drawing every frame): the ms from the press
    to the frame showing ESTOP, and to the console's confirmation (the first ESTOP sample or
    status). ``probes``: a list that gets each press's probe (its split, ESTOP_PROBE_JS)."""
    shown: list[float] = []
    confirmed: list[float] = []
    start = "RUN" if from_run else "IDLE"
    for _ in range(presses):
        bring_to_idle(api)
        if from_run:  # the page holds the operator lease
            api.post("/api/arm", headers={"X-Countersteer-Request": "1"})
            # the bike under way: a rider's sine moves it, so the 3D view draws every frame
            # (a bike at rest is drawn once)
            api.put("/api/rider", json=MOVING_RIDER, headers={"X-Countersteer-Request": "1"})
        page.wait_for_function(
            f"document.getElementById('mode').textContent === '{start}' && "
            "window.countersteer.statusBar.estopPending === null",
            timeout=15000,
        )
        if from_run:
            page.wait_for_timeout(500)  # the bike under way
        page.evaluate(ESTOP_PROBE_JS)
        box = page.locator("#estop").bounding_box()
        assert box is not None
        page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        page.mouse.down()
        page.mouse.up()
        page.wait_for_function("window.__estopProbe.shown !== null", timeout=15000)
        probe = page.evaluate("window.__estopProbe")
        shown.append(probe["shown"] - probe["pressed"])
        if probes is not None:
            probes.append(probe)
        page.wait_for_function(
            "window.countersteer.statusBar.estopTimes.at(-1)[2] !== null", timeout=15000
        )
        t = page.evaluate("window.countersteer.statusBar.estopTimes.at(-1)")
        confirmed.append(t[2] - t[0])
    if from_run:
        hands_off = {"profile": "hands_off"}
        api.put("/api/rider", json=hands_off, headers={"X-Countersteer-Request": "1"})
    bring_to_idle(api)
    return shown, confirmed


def percentile(values: list[float], q: float) -> float:
    """Nearest-rank percentile (q in 0..100)."""
    ordered = sorted(values)
    k = max(0, min(len(ordered) - 1, math.ceil(q / 100 * len(ordered)) - 1))
    return ordered[k]
