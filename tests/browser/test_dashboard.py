"""The operator dashboard in headless chromium against the real console (simulated rig)."""

from __future__ import annotations

import json
import time

import httpx
import pytest
from browser_support import SCREENSHOTS, PageRecord, Server, bring_to_idle, open_page, settle
from playwright.sync_api import Page, expect

pytestmark = pytest.mark.browser

JS = "window.countersteer"


def wait_for_mode(api: httpx.Client, mode: str, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if api.get("/api/status").json()["mode"] == mode:
            return True
        time.sleep(0.05)
    return False


def counter(page: Page, expr: str) -> float:
    return float(page.evaluate(f"{JS}.{expr}"))


def wait_more(page: Page, expr: str, than: float, timeout_ms: int = 5000) -> None:
    page.wait_for_function(f"{JS}.{expr} > {than}", timeout=timeout_ms)


def test_dashboard_loads_and_plots_update_pause_window_and_cursor_values(
    page: Page, record: PageRecord
) -> None:
    expect(page.locator("#mode")).to_have_text("IDLE", timeout=5000)
    expect(page.locator("#rig")).to_have_text("simulated")
    expect(page.locator("#rate")).to_contain_text("Hz")
    expect(page.locator("#lateness")).to_contain_text("ms")
    expect(page.locator("#estop")).to_contain_text("Esc")
    # θ_h/δ, bike state, motor, rider torque, lateness
    assert page.locator(".plot .uplot").count() == 5
    expect(page.locator("#params-provenance")).to_contain_text("source:")
    expect(page.locator("#gains-kp")).not_to_have_value("")
    expect(page.locator("#latency")).to_contain_text("ms", timeout=3000)
    # Nothing was asked of the internet (the fixture asserts it again after the test).
    assert record.external_requests == []

    wait_more(page, "plots.samplesSeen", 50)
    seen = counter(page, "plots.samplesSeen")
    redraws = counter(page, "plots.redraws")
    wait_more(page, "plots.samplesSeen", seen + 20)
    wait_more(page, "plots.redraws", redraws + 5)
    # Decimation 2: every other seq of the loop reaches the plots, none twice, none lost.
    steps = page.evaluate(
        f"""() => {{ const q = {JS}.plots.data.seq.filter(x => x !== null).slice(-40);
            return q.slice(1).map((x, i) => x - q[i]); }}"""
    )
    assert len(steps) >= 20 and set(steps) == {2}, steps
    # Pause: data keeps arriving, the charts stop redrawing.
    page.click("#pause")
    expect(page.locator("#pause")).to_have_text("Resume")
    paused_at = counter(page, "plots.redraws")
    time.sleep(0.5)
    assert counter(page, "plots.redraws") == paused_at
    page.click("#pause")
    wait_more(page, "plots.redraws", paused_at)
    # Window length: the x range of every chart follows the selection.
    page.select_option("#window", "10")
    page.wait_for_timeout(300)
    spans = page.evaluate(
        f"{JS}.plots.charts.map(c => c.chart.scales.x.max - c.chart.scales.x.min)"
    )
    assert spans == pytest.approx([10.0] * 5, abs=1e-9)
    # Values under the cursor: hovering one chart fills every legend (cursor synced).
    page.hover("#plot-steer .u-over", position={"x": 400, "y": 40})
    page.wait_for_timeout(200)
    for plot in ("plot-steer", "plot-bike", "plot-motor", "plot-torque", "plot-timing"):
        value = page.locator(f"#{plot} .u-legend .u-series").nth(1).locator(".u-value")
        text = value.inner_text()
        assert text != "—" and float(text) == float(text), f"{plot} legend shows {text!r}"


def test_arm_runs_and_disarm_idles(page: Page, api: httpx.Client) -> None:
    bring_to_idle(api)
    expect(page.locator("#arm")).to_be_enabled(timeout=3000)
    page.evaluate(f"{JS}.statusBar.modesSeen = []")
    page.click("#arm")
    expect(page.locator("#message")).to_contain_text("armed", timeout=3000)
    page.wait_for_function(f"{JS}.statusBar.modesSeen.includes('RUN')", timeout=3000)
    expect(page.locator("#disarm")).to_be_enabled()
    expect(page.locator("#arm")).to_be_disabled()
    page.click("#disarm")
    expect(page.locator("#mode")).to_have_text("IDLE", timeout=3000)
    assert api.get("/api/status").json()["mode"] == "IDLE"


def test_invalid_gain_shows_its_error_and_changes_nothing(page: Page, api: httpx.Client) -> None:
    for bad in ("-5", "abc"):  # below the schema's minimum; not a number
        check_gain_refused(page, api, bad)


def check_gain_refused(page: Page, api: httpx.Client, bad: str) -> None:
    before = api.get("/api/gains").json()
    kp = page.locator("#gains-kp")
    expect(kp).not_to_have_value("")
    assert float(kp.input_value()) == pytest.approx(before["kp"], rel=1e-6)
    page.fill("#gains-kp", bad)
    page.click("#gains-apply")
    error = page.locator("#gains-kp-error")
    expect(error).not_to_be_empty(timeout=3000)
    expect(page.locator("#gains-kp")).to_have_class("invalid")
    expect(page.locator("#gains-form-error")).to_contain_text("kp")
    # Nothing changed in the backend, and the form shows the gain really in use again.
    after = api.get("/api/gains").json()
    assert after == before
    page.wait_for_function("document.getElementById('gains-kp').value !== " + json.dumps(bad))
    assert float(kp.input_value()) == pytest.approx(before["kp"], rel=1e-6)
    assert page.locator("#gains-ki-error").inner_text() == ""


def test_speed_and_rider_errors_show_next_to_their_fields(page: Page, api: httpx.Client) -> None:
    speed_before = api.get("/api/status").json()["speed_m_s"]
    page.fill("#speed-speed_m_s", "-3")
    page.click("#speed-apply")
    expect(page.locator("#speed-speed_m_s-error")).not_to_be_empty(timeout=3000)
    assert api.get("/api/status").json()["speed_m_s"] == speed_before
    page.select_option("#rider-profile", "step")
    page.fill("#rider-torque_nm", "500")  # beyond the schema's ±50 N m
    page.click("#rider-apply")
    expect(page.locator("#rider-torque_nm-error")).not_to_be_empty(timeout=3000)
    expect(page.locator("#rider-profile")).not_to_have_class("invalid")
    # A valid speed goes through and the status bar follows.
    page.fill("#speed-speed_m_s", "15")
    page.click("#speed-apply")
    expect(page.locator("#speed")).to_have_text("15.0 m/s", timeout=3000)
    expect(page.locator("#speed-speed_m_s-error")).to_be_empty()
    api.put("/api/speed", json={"speed_m_s": speed_before})


def test_recording_starts_stops_lists_and_downloads(page: Page, api: httpx.Client) -> None:
    page.click("summary:has-text('Recordings')")
    page.fill("#rec-name", "browser-test")
    page.click("#rec-start")
    expect(page.locator("#rec-active")).to_contain_text("recording", timeout=3000)
    expect(page.locator("#rec-stop")).to_be_enabled(timeout=3000)
    page.wait_for_timeout(600)
    page.click("#rec-stop")
    row = page.locator("#rec-list tr[data-recording]").first
    expect(row).to_be_visible(timeout=3000)
    rec_id = row.get_attribute("data-recording")
    assert rec_id and "browser-test" in rec_id
    href = row.locator("a", has_text="RUN.csv").get_attribute("href")
    csv = api.get(href)
    assert csv.status_code == 200 and csv.text.count("\n") > 10  # header + some rows
    assert api.get(row.locator("a", has_text="sidecar").get_attribute("href")).status_code == 200


def test_estop_from_the_keyboard_with_focus_in_a_field(page: Page, api: httpx.Client) -> None:
    bring_to_idle(api)
    page.click("#arm")
    page.wait_for_function(f"{JS}.statusBar.modesSeen.includes('RUN')", timeout=3000)
    page.focus("#gains-kd")  # typing in a form must not swallow the e-stop key
    page.keyboard.press("Escape")
    expect(page.locator("#mode")).to_have_text("ESTOP", timeout=2000)
    # the badge switches on the local action (issue 15 item 3), before the server has
    # answered the e-stop request: the server's own mode is waited for, not read at once
    assert wait_for_mode(api, "ESTOP", timeout_s=2.0), api.get("/api/status").json()["mode"]
    expect(page.locator("#fault")).to_be_visible()
    expect(page.locator("#fault-code")).not_to_be_empty()
    expect(page.locator("#fault-remedy")).not_to_be_empty()
    page.screenshot(path=str(_shot("estop_fault_banner")))
    expect(page.locator("#reset")).to_be_enabled(timeout=3000)
    page.click("#reset")
    expect(page.locator("#mode")).to_have_text("IDLE", timeout=3000)
    expect(page.locator("#fault")).to_be_hidden()


@pytest.mark.slow
def test_identification_runs_shows_results_and_applies(page: Page, api: httpx.Client) -> None:
    page.click("#ident-overrides summary")
    # A short run (the paper's 60 s chirp + validations take 92 s): same path, less waiting.
    for name, value in {
        "duration_s": "5",
        "validation_chirp_duration_s": "2",
        "validation_rectangle_period_s": "0.5",
        "validation_rectangle_duration_s": "1",
    }.items():
        page.fill(f"#ident-{name}", value)
    bring_to_idle(api)
    page.click("#ident-start")
    expect(page.locator("#ident-state")).to_contain_text("running", timeout=3000)
    expect(page.locator("#mode")).to_have_text("IDENTIFY", timeout=3000)
    page.wait_for_function("document.getElementById('ident-progress').value > 0.05", timeout=5000)
    expect(page.locator("#ident-state")).to_contain_text("done", timeout=45000)
    rows = page.locator("#ident-results tr[data-method]")
    expect(rows).to_have_count(3)
    for method in ("adaptive", "lsq", "output-error"):
        expect(page.locator(f"#ident-results tr[data-method='{method}']")).to_contain_text("±")
    expect(page.locator("#ident-val-chirp .uplot")).to_have_count(1)
    expect(page.locator("#ident-val-rect .uplot")).to_have_count(1)
    # every cell says why it is or is not well determined; the validation NRMSE beside them
    for cell in page.locator("#ident-results td[data-param]").all():
        assert cell.locator(".reason").inner_text().strip(), cell.inner_text()
    expect(page.locator("#ident-results tr[data-method='lsq'] td.nrmse")).to_contain_text("%")
    page.select_option("#ident-method", "lsq")
    lsq_row = page.locator("#ident-results tr[data-method='lsq']")
    doubtful = lsq_row.locator("td.poor").count() > 0
    before = api.get("/api/parameters").json()["provenance"]
    page.click("#ident-apply")
    if doubtful:  # a set that is not well determined needs a second, explicit click
        expect(page.locator("#ident-confirm")).to_be_visible(timeout=2000)
        expect(page.locator("#ident-confirm")).to_contain_text("not well determined")
        page.screenshot(path=str(_shot("identification_confirm")), full_page=True)
        page.click("#ident-confirm-cancel")
        expect(page.locator("#ident-confirm")).to_be_hidden()
        assert api.get("/api/parameters").json()["provenance"] == before  # nothing applied
        page.click("#ident-apply")
        page.click("#ident-confirm-apply")
    else:
        expect(page.locator("#ident-confirm")).to_be_hidden()
    expect(page.locator("#params-provenance")).to_contain_text("identification", timeout=3000)
    expect(page.locator("#params-provenance")).to_contain_text("lsq")
    prov = api.get("/api/parameters").json()["provenance"]
    assert prov["source"] == "identification" and prov["method"] == "lsq"
    # issue 13: the applied set's friction by direction and delay are shown with it
    applied = api.get("/api/parameters").json()
    for key in ("coulomb_pos_nm", "coulomb_neg_nm"):
        expect(page.locator(f"#params-table tr[data-param='{key}']")).to_contain_text(
            f"{applied[key]:.4g}"[:4]
        )
    expect(page.locator("#params-table tr[data-param='delay_ms']")).to_contain_text("ms")


@pytest.mark.slow
def test_viser_view_connects_and_the_estop_key_works_with_focus_in_it(
    page_3d: Page, record: PageRecord, api: httpx.Client
) -> None:
    page = page_3d
    status = api.get("/api/status").json()
    frame = page.locator("#viser-frame")
    expect(frame).to_be_visible(timeout=5000)
    # on the other loopback name: another site, so viser's WebGL gets a process of its own
    expected = status["viser_url"].replace("127.0.0.1", "localhost").rstrip("/")
    # software WebGL (headless): half the pixel ratio, a quarter of the pixels to rasterize
    software = page.evaluate(f"{JS}.panels.viewer.software")
    assert frame.get_attribute("src") == (expected + "/?fixedDpr=0.5" if software else expected)
    # "its own window" is the dashboard in its 3D layout (status bar, e-stop, lease), not viser
    assert (page.locator("#viser-open").get_attribute("href") or "").endswith("/?view=3d")
    inner = page.frame_locator("#viser-frame")
    expect(inner.locator("canvas").first).to_be_visible(timeout=15000)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and not any("Connected!" in m for m in record.console):
        page.wait_for_timeout(100)
    assert any("Connected!" in m for m in record.console), record.console[-10:]
    # Focus into the 3D view (what a click on it does). The page takes the focus back, else
    # the e-stop key would go to viser's document; then the key works.
    bring_to_idle(api)
    page.evaluate("document.getElementById('viser-frame').focus()")
    page.wait_for_function(
        "document.activeElement !== document.getElementById('viser-frame')", timeout=20000
    )
    page.keyboard.press("Escape")
    page.wait_for_function(f"{JS}.statusBar.estopsRequested === 1", timeout=5000)
    assert wait_for_mode(api, "ESTOP"), "the key reached the page but the console is not in ESTOP"
    expect(page.locator("#mode")).to_have_text("ESTOP", timeout=10000)
    page.click("#reset")
    expect(page.locator("#mode")).to_have_text("IDLE", timeout=5000)


def test_3d_view_starts_hidden_when_webgl_renders_in_software(
    browser, server: Server, record: PageRecord
) -> None:
    """Headless chromium renders WebGL with SwiftShader: no operator choice → view hidden."""
    context = browser.new_context(viewport={"width": 1600, "height": 1250})
    try:
        pg = context.new_page()
        pg.on("pageerror", lambda e: record.errors.append(str(e)))
        pg.goto(f"{server.url}/")
        pg.wait_for_function(f"{JS} && {JS}.panels.viewer.url !== null", timeout=10000)
        assert pg.evaluate(f"{JS}.panels.viewer.software") is True
        expect(pg.locator("#viser-frame")).to_be_hidden()
        expect(pg.locator("#viser-note")).to_contain_text("software")
        expect(pg.locator("#viser-open")).to_be_visible()
        pg.check("#viser-show")  # the operator's choice wins, and is remembered
        expect(pg.locator("#viser-frame")).to_be_visible()
        assert pg.evaluate("localStorage.getItem('countersteer.view3d')") == "on"
    finally:
        context.close()
    assert not record.errors


def test_stale_when_samples_stop_while_the_socket_stays_open(
    browser, server: Server, record: PageRecord
) -> None:
    """A stream that still sends status but no samples is stale too (> 0.5 s without data)."""
    api = httpx.Client(base_url=server.url, timeout=5)
    bring_to_idle(api)
    context = browser.new_context(viewport={"width": 1600, "height": 1250})
    context.add_init_script("localStorage.setItem('countersteer.view3d', 'off')")
    drop = {"samples": False}

    def relay(ws) -> None:  # type: ignore[no-untyped-def]
        upstream = ws.connect_to_server()

        def forward(message: str | bytes) -> None:
            if drop["samples"] and json.loads(message).get("type") == "samples":
                return
            ws.send(message)

        upstream.on_message(forward)

    context.route_web_socket("**/api/stream*", relay)
    pg = context.new_page()
    pg.on("pageerror", lambda e: record.errors.append(str(e)))
    try:
        pg.goto(f"{server.url}/")
        pg.wait_for_function(f"{JS} && {JS}.plots.samplesSeen > 10", timeout=10000)
        expect(pg.locator("#stale")).to_be_hidden()
        drop["samples"] = True
        expect(pg.locator("#stale")).to_be_visible(timeout=2000)
        expect(pg.locator("#stale")).to_contain_text("no data for")
        assert pg.evaluate(f"{JS}.stream.open")
        pg.screenshot(path=str(_shot("stale_samples_stopped")), full_page=True)
        drop["samples"] = False
        expect(pg.locator("#stale")).to_be_hidden(timeout=3000)
    finally:
        context.close()
        api.close()
    assert not record.errors


@pytest.mark.slow
def test_reconnects_after_the_backend_restarts(browser, tmp_path, record: PageRecord) -> None:
    """Kill the console under the page: STALE at once; start it again: data flows again."""
    import os

    if os.environ.get("COUNTERSTEER_BROWSER_TEST_URL"):
        pytest.skip("needs a console of its own")
    srv = Server(data_dir=tmp_path)
    srv.start()
    settle(srv)
    context = None
    try:
        context, pg = open_page(browser, srv.url, record)
        pg.wait_for_function(f"{JS} && {JS}.plots.samplesSeen > 10", timeout=10000)
        viser_before = pg.locator("#viser-frame").get_attribute("src")
        srv.stop()
        expect(pg.locator("#stale")).to_be_visible(timeout=2000)
        expect(pg.locator("#stale")).to_contain_text("disconnected")
        # disconnected is shown as such: no stale mode on the badge, commands disabled
        expect(pg.locator("#mode")).to_have_text("DISCONNECTED", timeout=2000)
        for button in ("#arm", "#disarm", "#reset", "#bike-reset", "#gains-apply", "#speed-apply"):
            expect(pg.locator(button)).to_be_disabled()
        expect(pg.locator("#estop")).to_be_enabled()  # it says "not delivered" if it fails
        pg.screenshot(path=str(_shot("backend_down")), full_page=True)
        srv.start()  # same ports
        expect(pg.locator("#stale")).to_be_hidden(timeout=15000)
        seen = counter(pg, "plots.samplesSeen")
        wait_more(pg, "plots.samplesSeen", seen + 10)
        # The new loop's seq starts again at 0: the plots were cleared, not mixed.
        assert pg.evaluate(f"{JS}.plots.data.t[0]") < 30.0
        expect(pg.locator("#mode")).not_to_have_text("—")
        expect(pg.locator("#mode")).not_to_have_text("DISCONNECTED")
        expect(pg.locator("#gains-apply")).to_be_enabled(timeout=5000)
        assert pg.locator("#viser-frame").get_attribute("src") == viser_before
        pg.screenshot(path=str(_shot("backend_restarted")), full_page=True)
    finally:
        if context is not None:
            context.close()
        srv.stop()
    assert not [e for e in record.errors], record.errors


def _shot(name: str):  # type: ignore[no-untyped-def]
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    return SCREENSHOTS / f"{name}.png"
