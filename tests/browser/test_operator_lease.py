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


def test_a_blocked_main_thread_does_not_starve_the_lease(
    browser, server: Server, record: PageRecord, api: httpx.Client
) -> None:
    """The beats come from a Web Worker: the page's main thread blocked for longer than the
    deadman's timeout (a long task, software WebGL, plots) does not stop them, so RUN holds."""
    context, pg = open_page(browser, server.url, record)
    try:
        pg.wait_for_function(f"{JS} && {JS}.operator.lease && {JS}.operator.lease.alive")
        bring_to_idle(api)
        timeout_s = api.get("/api/status").json()["operator"]["timeout_s"]
        expect(pg.locator("#arm")).to_be_enabled(timeout=5000)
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
