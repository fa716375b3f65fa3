"""The operator's day (issue 15): instant e-stop feedback, events on the plots, the bike-state
plot and per-chart fields, backfill, one time axis, recordings replayed with a scrubber, reset
bike, verdicts with reasons and a confirmation, and the layout at three screen sizes."""

from __future__ import annotations

import statistics
import time

import httpx
import pytest
from browser_support import SCREENSHOTS, bring_to_idle, measure_estop, percentile
from playwright.sync_api import Page, expect

pytestmark = pytest.mark.browser

JS = "window.countersteer"
# Loose bounds on a shared, loaded 2-core machine; the figures are in bench/results/dashboard.md
# (bench/bench_dashboard.py). The issue's target: ESTOP on screen ≤ 100 ms at p99.
ESTOP_SHOWN_MEDIAN_MS = 100.0
ESTOP_SHOWN_P99_MS = 300.0
# With the 3D view, software WebGL (SwiftShader) competes for the same 2 cores; measured
# p99 ≈ 0.9 s at load 20 (bench/results/dashboard.md): the bound only catches a regression
# to the old behaviour (seconds).
ESTOP_SHOWN_P99_3D_MS = 1500.0
PRESSES = 6


def _shot(page: Page, name: str) -> None:
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOTS / f"{name}.png"))


def test_estop_shows_at_once_and_the_samples_confirm_it(page: Page, api: httpx.Client) -> None:
    shown, confirmed = measure_estop(page, api, PRESSES)
    print(f"e-stop shown ms {shown}; confirmed ms {confirmed}")
    assert statistics.median(shown) <= ESTOP_SHOWN_MEDIAN_MS, shown
    assert percentile(shown, 99) <= ESTOP_SHOWN_P99_MS, shown
    # confirmed by the console (its samples), not only drawn locally (a sample can arrive
    # before the frame that paints the press: the two are not ordered)
    assert len(confirmed) == PRESSES and all(c > 0.0 for c in confirmed), confirmed
    assert statistics.median(confirmed) < 1000.0, confirmed


@pytest.mark.slow
def test_estop_shows_at_once_with_the_3d_view_shown(page_3d: Page, api: httpx.Client) -> None:
    page = page_3d
    expect(page.locator("#viser-frame")).to_be_visible(timeout=5000)
    expect(page.frame_locator("#viser-frame").locator("canvas").first).to_be_visible(timeout=15000)
    shown, confirmed = measure_estop(page, api, PRESSES)
    print(f"3D shown: e-stop shown ms {shown}; confirmed ms {confirmed}")
    page.uncheck("#viser-show")  # the teardown's full-page screenshot, without software WebGL
    assert statistics.median(shown) <= ESTOP_SHOWN_MEDIAN_MS, shown
    assert percentile(shown, 99) <= ESTOP_SHOWN_P99_3D_MS, shown


def test_events_are_markers_with_their_text(page: Page, api: httpx.Client) -> None:
    page.click("#arm")
    expect(page.locator("#mode")).to_have_text("RUN", timeout=3000)
    api.put("/api/gains", json={"kp": 95.0})
    before = api.get("/api/events").json()["head_seq"]
    page.keyboard.press("Escape")
    expect(page.locator("#mode")).to_have_text("ESTOP", timeout=2000)
    # this test's own e-stop event (the session's server keeps the earlier tests' events: an
    # older e-stop marker may sit under the reset that followed it)
    seq = _wait_event(api, "estop", since=before)
    estop = page.locator(f'#plot-steer .event-estop[data-seq="{seq}"]')
    expect(estop).to_be_attached(timeout=3000)
    steer_markers = page.locator("#plot-steer .event-marker")
    for kind in ("arm", "gains"):
        expect(page.locator(f"#plot-steer .event-{kind}").first).to_be_attached(timeout=3000)
    # one marker per event on every chart: counted in one script run, since the charts redraw
    # their markers on their own frames (a count taken chart by chart can fall between two)
    page.wait_for_function(
        "() => { const n = s => document.querySelectorAll(s + ' .event-marker').length;"
        " return n('#plot-steer') > 0 && n('#plot-steer') === n('#plot-timing'); }",
        timeout=3000,
    )
    assert steer_markers.count() > 0
    assert "E-STOP" in (estop.get_attribute("data-text") or "")
    api_events = api.get("/api/events").json()["events"]
    assert {"arm", "gains", "estop"} <= {e["kind"] for e in api_events}
    page.click("#pause")  # markers still: the test's pointer finds its target
    # the chart in the middle of the window, clear of the sticky status bar
    page.locator("#plot-steer").evaluate("el => el.scrollIntoView({block: 'center'})")
    estop.hover()
    tip = page.locator("#plot-steer .event-tip")
    expect(tip).to_be_visible(timeout=2000)
    expect(tip).to_contain_text("E-STOP")
    _shot(page, "event_marker_hover")
    page.click("#pause")
    page.click("#reset")
    expect(page.locator("#mode")).to_have_text("IDLE", timeout=3000)
    api.put("/api/gains", json={"kp": 100.0})


def test_bike_plot_any_field_one_time_axis_and_backfill(page: Page, api: httpx.Client) -> None:
    # backfilled on load from /api/telemetry: the plots did not start blank
    page.wait_for_function(f"{JS}.backfilled !== null", timeout=5000)
    assert page.evaluate(f"{JS}.backfilled") > 100
    expect(page.locator("#plot-bike .u-legend")).to_contain_text("roll")
    expect(page.locator("#plot-bike .u-legend")).to_contain_text("ψ̇")
    # one time axis: every chart's plot area has the same left edge and width
    boxes = page.evaluate(f"{JS}.plots.charts.map(c => [c.chart.bbox.left, c.chart.bbox.width])")
    assert len({tuple(b) for b in boxes}) == 1, boxes
    # any telemetry field on any chart
    page.select_option("#plot-motor-field", "lateral_velocity_m_s")
    expect(page.locator("#plot-motor .u-legend")).to_contain_text("lateral_velocity_m_s")
    boxes2 = page.evaluate(f"{JS}.plots.charts.map(c => [c.chart.bbox.left, c.chart.bbox.width])")
    assert boxes2 == boxes  # still aligned
    page.select_option("#plot-motor-field", "")
    expect(page.locator("#plot-motor .u-legend")).not_to_contain_text("lateral_velocity")


def test_recording_opens_in_the_plots_with_a_scrubber(page: Page, api: httpx.Client) -> None:
    rec = api.post("/api/recordings/start", json={"name": "replay-test"}).json()
    page.wait_for_timeout(1500)
    rec_end = api.get("/api/status").json()["seq"]
    api.post("/api/recordings/stop")
    page.click("summary:has-text('Recordings')")
    row = page.locator(f"#rec-list tr[data-recording='{rec['recording_id']}']")
    expect(row).to_be_visible(timeout=8000)
    row.locator("button.rec-open").click()
    expect(page.locator("#replay")).to_be_visible(timeout=10000)  # fetch + parse the CSV
    expect(page.locator("#replay-name")).to_contain_text(rec["recording_id"])
    x_max = page.evaluate(f"{JS}.plots.charts[0].chart.scales.x.max")
    # the 3D view shows the recording too: its last row, drawn by the viewer's publisher
    shown = _wait_viewer(api, lambda v: v["replay"] and v["last_seq"] == v["replay"]["seq"])
    assert shown["replay"]["recording_id"] == rec["recording_id"]
    assert shown["replay"]["row"] == shown["replay"]["rows"] - 1
    lo = float(page.locator("#scrub").get_attribute("min"))
    mid = (lo + x_max) / 2
    page.evaluate(
        "(v) => { const s = document.getElementById('scrub'); s.value = v;"
        " s.dispatchEvent(new Event('input')); }",
        mid,
    )
    after = page.evaluate(f"{JS}.plots.charts[0].chart.scales.x.max")
    assert after == pytest.approx(mid, abs=0.02)
    # the 3D view follows the scrubber: the recording's last row at or before it, found in the
    # recording's own times (a loaded machine's skipped deadline leaves a gap in them)
    # (at the scrubber's own value: a range input snaps what it is given to its 0.01 s step)
    at = page.evaluate("Number(document.getElementById('scrub').value)")
    rows_t = page.evaluate(f"{JS}.plots.data.t")
    expected = max(x for x in rows_t if x <= at + 1e-9)
    shown = _wait_viewer(
        api,
        lambda v: (
            v["replay"]
            and abs(v["replay"]["time_s"] - expected) < 1e-6
            and v["last_seq"] == v["replay"]["seq"]
        ),
        page=page,
    )
    assert shown["replay"]["sample"]["time_s"] == shown["replay"]["time_s"]
    # the recording's own samples are shown, not the live ones
    t = page.evaluate(f"{JS}.plots.data.t")
    assert t[0] == pytest.approx(lo, abs=1e-6) and t[-1] <= x_max + 1e-6
    page.evaluate("window.scrollTo(0, 0)")
    _shot(page, "recording_replay")
    page.click("#replay-live")
    expect(page.locator("#replay")).to_be_hidden()
    # and the 3D view is live again: newer samples than any in the recording are drawn
    live = _wait_viewer(api, lambda v: v["replay"] is None and (v["last_seq"] or 0) > rec_end)
    assert live["replay"] is None


def _wait_event(api: httpx.Client, kind: str, since: int, timeout_s: float = 3.0) -> int:
    """The seq of the first ``kind`` event after ``since`` (the log may take it a moment)."""
    deadline = time.monotonic() + timeout_s
    while True:
        events = api.get("/api/events", params={"since": since}).json()["events"]
        found = [e["seq"] for e in events if e["kind"] == kind]
        if found:
            return int(found[0])
        if time.monotonic() >= deadline:
            raise AssertionError(f"no {kind} event after seq {since}: {events}")
        time.sleep(0.05)


def _wait_viewer(
    api: httpx.Client, cond, timeout_s: float = 10.0, page: Page | None = None
) -> dict:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    v = api.get("/api/viewer").json()
    while not cond(v):
        if time.monotonic() >= deadline:
            # what the page sent and was answered (its failed attempts), next to what is shown
            sent = None
            if page is not None:
                sent = page.evaluate(
                    f"(({{pending, inFlight, shown, failures}}) => ({{pending, inFlight,"
                    f" shown: shown && shown.time_s, failures}}))({JS}.viewerReplay)"
                )
            raise AssertionError(f"viewer {v}; page's replay requests {sent}")
        time.sleep(0.05)
        v = api.get("/api/viewer").json()
    return v


def test_reset_bike_button_recovers_a_fall(page: Page, api: httpx.Client) -> None:
    bring_to_idle(api)
    page.click("#arm")
    expect(page.locator("#mode")).to_have_text("RUN", timeout=3000)
    api.put("/api/rider", json={"profile": "step", "torque_nm": 10.0, "balance": False})
    expect(page.locator("#mode")).to_have_text("FAULT", timeout=15000)
    expect(page.locator("#fault-code")).to_have_text("VIRTUAL_BIKE_FELL", timeout=3000)
    page.click("#bike-reset")
    expect(page.locator("#mode")).to_have_text("IDLE", timeout=3000)
    # the balancing rider rides the same push
    page.select_option("#rider-profile", "step")
    page.select_option("#rider-balance", "on")
    page.fill("#rider-torque_nm", "10")
    page.click("#rider-apply")
    expect(page.locator("#message")).to_contain_text("balancing", timeout=3000)
    page.click("#arm")
    expect(page.locator("#mode")).to_have_text("RUN", timeout=3000)
    page.wait_for_timeout(3000)
    st = api.get("/api/status").json()
    assert st["mode"] == "RUN", st["fault"]
    api.put("/api/rider", json={"profile": "hands_off"})
    page.click("#disarm")


def test_refusal_next_to_its_field_replaces_the_applied_message(page: Page) -> None:
    page.fill("#speed-speed_m_s", "15")
    page.click("#speed-apply")
    expect(page.locator("#message")).to_contain_text("speed set", timeout=3000)
    page.fill("#speed-speed_m_s", "100")  # beyond the configured 60 m/s: no errors[]
    page.click("#speed-apply")
    expect(page.locator("#speed-speed_m_s-error")).to_contain_text("speed", timeout=3000)
    expect(page.locator("#message")).not_to_contain_text("speed set")
    page.fill("#speed-speed_m_s", "20")
    page.click("#speed-apply")
    expect(page.locator("#message")).to_contain_text("speed set", timeout=3000)


@pytest.mark.parametrize("size", [(1600, 1000), (1280, 720), (1024, 768)])
def test_layout_at_three_sizes(browser, server, record, api, size) -> None:  # type: ignore[no-untyped-def]
    width, height = size
    context = browser.new_context(viewport={"width": width, "height": height})
    context.add_init_script("localStorage.setItem('countersteer.view3d', 'off')")
    pg = context.new_page()
    pg.on("pageerror", lambda e: record.errors.append(str(e)))
    try:
        pg.goto(f"{server.url}/")
        pg.wait_for_function(f"{JS} && {JS}.plots.samplesSeen > 20", timeout=10000)
        bring_to_idle(api)
        expect(pg.locator("#mode")).to_have_text("IDLE", timeout=5000)
        bar = pg.locator("#statusbar").bounding_box()
        assert bar is not None and bar["height"] <= 72, bar  # one row, never wrapped
        estop = pg.locator("#estop").bounding_box()
        assert estop is not None and estop["x"] + estop["width"] <= width
        pg.wait_for_timeout(400)
        _shot(pg, f"dashboard_{width}x{height}")
        # every chart reachable, the status bar and e-stop still on screen
        api.post("/api/estop")
        expect(pg.locator("#fault")).to_be_visible(timeout=3000)
        last = pg.locator("#plot-timing")
        last.scroll_into_view_if_needed()
        pg.wait_for_timeout(200)
        box = last.bounding_box()
        assert box is not None and box["y"] + box["height"] <= height + 1, box
        for sticky in ("#statusbar", "#estop", "#fault"):
            b = pg.locator(sticky).bounding_box()
            assert b is not None and 0 <= b["y"] < 140, (sticky, b)
        _shot(pg, f"dashboard_{width}x{height}_scrolled_estop")
        api.post("/api/reset")
    finally:
        context.close()
    assert not record.errors, record.errors
    time.sleep(0)
