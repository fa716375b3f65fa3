"""The dashboard holds the operator lease: it shows it, arms with it, and when the page goes
away (closed, as a crashed browser or a closed laptop) the console stops the motor itself."""

from __future__ import annotations

import time

import httpx
from browser_support import PageRecord, Server, bring_to_idle, open_page
from playwright.sync_api import expect

JS = "window.countersteer"


def test_the_page_holds_the_lease_and_closing_it_stops_the_motor(
    browser, server: Server, record: PageRecord, api: httpx.Client
) -> None:
    context, pg = open_page(browser, server.url, record)
    closed = False
    try:
        pg.wait_for_function(
            f"{JS} && {JS}.operator.lease && {JS}.operator.lease.alive", timeout=10000
        )
        bring_to_idle(api)
        lease = api.get("/api/status").json()["operator"]
        assert lease["alive"] and lease["holder"] == "dashboard"
        # the page beats five times per server timeout, from its Web Worker
        assert pg.evaluate(f"{JS}.operator.periodMs") == lease["timeout_s"] * 1000 / 5
        assert pg.evaluate(f"{JS}.operator.worker !== null")
        expect(pg.locator("#operator")).to_have_text("live")
        expect(pg.locator("#arm")).to_be_enabled(timeout=5000)
        pg.click("#arm")
        expect(pg.locator("#mode")).to_have_text("RUN", timeout=5000)
        context.close()  # the operator's page is gone: no more heartbeats, no request at all
        closed = True
        t0 = time.monotonic()
        deadline = t0 + lease["timeout_s"] + 10.0
        st = api.get("/api/status").json()
        while st["mode"] == "RUN" and time.monotonic() < deadline:
            time.sleep(0.05)
            st = api.get("/api/status").json()
        assert st["mode"] == "FAULT" and st["fault"]["code"] == "OPERATOR_LOST", st["fault"]
        assert time.monotonic() - t0 >= lease["timeout_s"] * 0.5  # not before its time
    finally:
        if not closed:
            context.close()
        bring_to_idle(api)
    assert not record.errors, record.errors


def _armable_page(browser, server: Server, record: PageRecord, api: httpx.Client):  # type: ignore[no-untyped-def]
    """A dashboard whose heartbeat holds the lease, the console IDLE, Arm enabled."""
    context, pg = open_page(browser, server.url, record)
    try:
        pg.wait_for_function(f"{JS} && {JS}.operator.lease && {JS}.operator.lease.alive")
        bring_to_idle(api)
        expect(pg.locator("#arm")).to_be_enabled(timeout=5000)
    except BaseException:
        context.close()
        raise
    return context, pg


def test_arm_waits_for_the_pages_own_lease(
    browser, server: Server, record: PageRecord, api: httpx.Client
) -> None:
    """Arm is enabled only while this page's heartbeat holds the lease (before its first
    answer, or hidden, the console would refuse it: 409 no_operator), and again at once when
    the page is back (its worker beats on the visibility change)."""
    context, pg = _armable_page(browser, server, record, api)
    try:
        visibility = """(state) => {
            Object.defineProperty(document, "visibilityState", {value: state, configurable: true});
            document.dispatchEvent(new Event("visibilitychange"));
        }"""
        pg.evaluate(visibility, "hidden")
        expect(pg.locator("#arm")).to_be_disabled(timeout=2000)
        assert "operator lease" in (pg.locator("#arm").get_attribute("title") or "")
        pg.evaluate(visibility, "visible")
        expect(pg.locator("#arm")).to_be_enabled(timeout=5000)
        pg.click("#arm")
        expect(pg.locator("#mode")).to_have_text("RUN", timeout=5000)
    finally:
        context.close()
        bring_to_idle(api)
    assert not record.errors, record.errors


def test_a_blocked_main_thread_does_not_starve_the_lease(
    browser, server: Server, record: PageRecord, api: httpx.Client
) -> None:
    """The beats come from a Web Worker: the page's main thread blocked for longer than the
    deadman's timeout (a long task, software WebGL, plots) does not stop them, so RUN holds."""
    context, pg = _armable_page(browser, server, record, api)
    try:
        timeout_s = api.get("/api/status").json()["operator"]["timeout_s"]
        pg.click("#arm")
        expect(pg.locator("#mode")).to_have_text("RUN", timeout=5000)
        before = api.get("/api/status").json()["operator"]["heartbeats"]
        block_ms = 1500 * timeout_s  # 1.5 timeouts with no main thread at all
        pg.evaluate(
            f"() => {{ const t = performance.now(); while (performance.now() - t < {block_ms}); }}"
        )
        st = api.get("/api/status").json()
        # a page timer would have sent nothing during the block; the worker beat on (its
        # cadence would give 7; 3 is the loose bound of a loaded machine)
        assert st["operator"]["heartbeats"] - before >= 3, st["operator"]
        assert st["mode"] == "RUN", st["fault"]
    finally:
        context.close()
        bring_to_idle(api)
    assert not record.errors, record.errors


HIDE = """() => {
  Object.defineProperty(document, "visibilityState", { configurable: true, get: () => "hidden" });
  document.dispatchEvent(new Event("visibilitychange"));
}"""


def test_the_3d_window_holds_the_lease_while_the_dashboard_tab_is_hidden(
    browser, server: Server, record: PageRecord, api: httpx.Client
) -> None:
    """A hidden dashboard drops the lease (its e-stop is not in front of the operator); the 3D
    view in a window of its own is the dashboard's 3D layout, with the status bar and the
    e-stop, and holds the lease itself. (Until the harness routed only off-machine requests,
    this failed in 2-3 of 5 runs: every request of the pages waited for the Python side's
    route handler, which does not run while the test sleeps; see open_page.)"""
    context, dash = open_page(browser, server.url, record)
    try:
        dash.wait_for_function(f"{JS} && {JS}.operator.lease && {JS}.operator.lease.alive")
        dash.wait_for_function(f"{JS}.panels.viewer.url !== null", timeout=10000)
        href = dash.locator("#viser-open").get_attribute("href")
        assert href is not None and href.endswith("/?view=3d")
        view = context.new_page()
        view.on("pageerror", lambda e: record.errors.append(str(e)))
        view.goto(f"{server.url}{href}")
        view.wait_for_function(f"{JS} && {JS}.operator.lease && {JS}.operator.lease.alive")
        expect(view.locator("#estop")).to_be_visible()
        expect(view.locator("#mode")).to_be_visible()
        expect(view.locator("#plots")).to_be_hidden()
        expect(view.locator("#viser-frame")).to_be_visible(timeout=10000)
        expect(view.locator("#viser-open")).to_be_hidden()
        timeout_s = api.get("/api/status").json()["operator"]["timeout_s"]
        # The 3D page's start (software WebGL) is not this test's subject: it begins once the
        # 3D page has beaten without a failure for a timeout (2.0-2.2 s measured, no failed
        # beat, idle and with two CPU hogs).
        _wait_beating_steadily(view, timeout_s)
        dash.evaluate(HIDE)
        sent = dash.evaluate(f"{JS}.operator.sent")
        time.sleep(2 * timeout_s)
        assert dash.evaluate(f"{JS}.operator.sent") <= sent + 1  # at most one in flight
        lease = api.get("/api/status").json()["operator"]
        probe = f"[{JS}.operator.sent, {JS}.operator.failed, {JS}.operator.lastFailure]"
        arrivals = [
            line
            for line in api.get("/metrics").text.splitlines()
            if "dashboard-3d" in line and ("_max" in line or "_count" in line)
        ]
        assert lease["alive"], (lease, view.evaluate(probe), arrivals)  # the 3D window's beats
        assert lease["holder"] == "dashboard-3d"
        view.evaluate(HIDE)  # both hidden: nobody holds it
        deadline = time.monotonic() + 2 * timeout_s + 10.0
        while api.get("/api/status").json()["operator"]["alive"]:
            assert time.monotonic() < deadline, "the lease outlived both pages being hidden"
            time.sleep(0.1)
    finally:
        context.close()
        bring_to_idle(api)
    assert not record.errors, record.errors


def _wait_beating_steadily(page, timeout_s: float, within_s: float = 30.0) -> None:  # type: ignore[no-untyped-def]
    """Until ``page``'s lease has beaten for ``timeout_s`` with answers and no failure."""
    probe = f"[{JS}.operator.sent, {JS}.operator.failed]"
    deadline = time.monotonic() + within_s
    sent0, failed0 = page.evaluate(probe)
    since = time.monotonic()
    while True:
        time.sleep(0.1)
        sent, failed = page.evaluate(probe)
        if failed != failed0:
            sent0, failed0, since = sent, failed, time.monotonic()
        elif time.monotonic() - since >= timeout_s and sent - sent0 >= 3:
            return
        assert time.monotonic() < deadline, (
            f"the page never beat steadily: {sent} sent, {failed} failed"
        )


def test_the_harness_refuses_requests_off_the_machine_and_not_the_consoles(
    browser, server: Server
) -> None:
    """The guard every browser test relies on ("nothing was asked of the internet") still
    catches an off-machine request, now that only such URLs are intercepted; the page's own
    requests meanwhile are not held by it (a heartbeat answers while the test sleeps)."""
    own = PageRecord()
    context, pg = open_page(browser, server.url, own)
    try:
        pg.wait_for_function(f"{JS} && {JS}.operator.lease && {JS}.operator.lease.alive")
        pg.evaluate("fetch('https://example.com/x').catch(() => null)")
        pg.wait_for_function("true")  # one round trip to Playwright: the handler has run
        deadline = time.monotonic() + 5.0
        while not own.external_requests:
            assert time.monotonic() < deadline, "the off-machine request was not intercepted"
            pg.wait_for_timeout(50)
        assert own.external_requests == ["https://example.com/x"]
        sent = pg.evaluate(f"{JS}.operator.sent")
        time.sleep(1.0)  # no Playwright call: an intercepted beat would wait here
        assert pg.evaluate(f"{JS}.operator.sent") > sent
        assert pg.evaluate(f"{JS}.operator.failed") == 0
    finally:
        context.close()
