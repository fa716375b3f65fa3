"""The gains panel's controller block (issue 12): kind and tuning from GET /api/controller, a
refused unstable tuning shown with its poles and nothing changed, the live figure."""

from __future__ import annotations

import httpx
import pytest
from playwright.sync_api import Page, expect

pytestmark = pytest.mark.browser


def test_controller_kind_refusal_and_live_figure(page: Page, api: httpx.Client) -> None:
    before = api.get("/api/controller").json()
    expect(page.locator("#controller-kind")).to_have_value(before["kind"])
    # IDLE: the figure says there is nothing to measure (tests/test_api_controller.py checks
    # the figure itself in RUN)
    expect(page.locator("#controller-transparency")).to_contain_text("not in RUN", timeout=5000)
    expect(page.locator("#controller-loop")).to_contain_text("largest |z|")
    delay_ms = 1e3 * before["designed_delay_s"]
    expect(page.locator("#controller-loop")).to_contain_text(f"{delay_ms:.1f} ms late")
    # the live delay check (docs/haptic.md): judged in RUN only
    identified_ms = 1e3 * before["delay_check"]["identified_delay_s"]
    expect(page.locator("#controller-delay-check")).to_contain_text(
        f"identified {identified_ms:.1f} ms; not judged"
    )
    page.select_option("#controller-kind", "transparent")  # checked as it would drive
    page.fill("#controller-dob_bandwidth_hz", "30")
    page.fill("#controller-tracking_time_constant_s", "0")
    page.click("#controller-apply")
    expect(page.locator("#controller-form-error")).to_contain_text("unstable", timeout=10000)
    expect(page.locator("#controller-form-error")).to_contain_text("largest |z|")
    after = api.get("/api/controller").json()
    assert after["dob_bandwidth_hz"] == before["dob_bandwidth_hz"]
    assert after["kind"] == before["kind"]
    expect(page.locator("#controller-dob_bandwidth_hz")).to_have_value(
        f"{before['dob_bandwidth_hz']:g}", timeout=10000
    )


def test_a_named_tuning_fills_the_form_and_apply_sends_it(page: Page, api: httpx.Client) -> None:
    """The "robust" button (GET /api/controller tunings) fills the form, Apply sends it
    through the same check, and the loop line says the margin; "shipped" puts it back."""
    tunings = api.get("/api/controller").json()["tunings"]
    expect(page.locator("#controller-tuning-robust")).to_be_visible(timeout=5000)
    page.click("#controller-tuning-robust")
    expect(page.locator("#controller-kind")).to_have_value("transparent")
    margin = tunings["robust"]["delay_margin_s"]
    expect(page.locator("#controller-delay_margin_s")).to_have_value(f"{margin:g}")
    page.click("#controller-apply")
    expect(page.locator("#controller-loop")).to_contain_text(
        f"margin {1e3 * margin:.1f} ms", timeout=10000
    )
    after = api.get("/api/controller").json()
    assert after["kind"] == "transparent"
    assert after["delay_margin_s"] == margin
    assert after["dob_bandwidth_hz"] == tunings["robust"]["dob_bandwidth_hz"]
    page.click("#controller-tuning-shipped")
    page.select_option("#controller-kind", "paper")
    page.click("#controller-apply")
    expect(page.locator("#controller-loop")).not_to_contain_text("margin", timeout=10000)
    restored = api.get("/api/controller").json()
    assert restored["kind"] == "paper" and restored["delay_margin_s"] == 0.0
