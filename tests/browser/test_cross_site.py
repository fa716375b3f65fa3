"""No cross-site control (issue 11 item 5), proved with a real Chromium page on another origin.

The console runs on http://127.0.0.1:P. The attacker's pages are served by a second server on
http://127.0.0.1:Q (another origin, the same site) and are opened as http://localhost:Q
(another site). A DNS-rebinding page is http://evil.test:P, resolved to 127.0.0.1 by Chromium's
``--host-resolver-rules``. Each attack must reach the console and be refused: the refusal
counters of /metrics must rise (an attack that never arrived proves nothing) while the mode
stays IDLE. A same-origin control shows the browser's own call does work.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import httpx
import pytest
from browser_support import CHROMIUM, CHROMIUM_ARGS, Server, bring_to_idle

ATTACKS: dict[str, str] = {}  # path → HTML, filled per test


class _Attacker(BaseHTTPRequestHandler):
    def do_GET(self) -> None:
        page = ATTACKS.get(self.path.split("?")[0], "<p>nothing</p>").encode()
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.send_header("Content-Length", str(len(page)))
        self.end_headers()
        self.wfile.write(page)

    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture(scope="module")
def attacker() -> Iterator[int]:
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), _Attacker)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        yield httpd.server_address[1]
    finally:
        httpd.shutdown()


@pytest.fixture
def api(server: Server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=10) as c:
        bring_to_idle(c)
        yield c


def seq_now(api: httpx.Client) -> int:
    return int(api.get("/api/status").json()["seq"])


def assert_never_armed(api: httpx.Client, since_seq: int) -> None:
    """No tick since ``since_seq`` ran the motor (a start-up FAULT of a loaded machine may
    latch meanwhile: that is not what these tests are about)."""
    samples = api.get("/api/telemetry", params={"since": since_seq, "limit": 10000}).json()
    modes = {s["mode"] for s in samples["samples"]}
    assert modes and not modes & {"RUN", "IDENTIFY"}, modes


def refused(api: httpx.Client, code: str) -> int:
    text = api.get("/metrics").text
    m = re.search(rf'countersteer_requests_refused_total{{code="{code}"}} (\d+)', text)
    return int(m.group(1)) if m else 0


def run_attack(browser, url: str, done_js: str, timeout_ms: int = 10000) -> object:  # type: ignore[no-untyped-def]
    context = browser.new_context()
    try:
        page = context.new_page()
        page.goto(url)
        return page.wait_for_function(done_js, timeout=timeout_ms).json_value()
    finally:
        context.close()


@pytest.mark.parametrize("attacker_host", ["localhost", "127.0.0.1"])
def test_a_cross_site_form_post_cannot_arm(browser, server, api, attacker, attacker_host):
    ATTACKS["/form"] = f"""
      <form method="POST" action="{server.url}/api/arm">
        <input name="a" value="1"></form>
      <script>document.forms[0].submit()</script>"""
    before, seq0 = refused(api, "cross_site"), seq_now(api)
    context = browser.new_context()
    try:
        page = context.new_page()
        with page.expect_navigation(url=f"{server.url}/api/arm"):
            page.goto(f"http://{attacker_host}:{attacker}/form")
        body = page.inner_text("body")
    finally:
        context.close()
    assert '"cross_site"' in body, body
    assert refused(api, "cross_site") == before + 1
    assert_never_armed(api, seq0)


@pytest.mark.parametrize(
    "init",
    [
        "{method: 'POST', mode: 'no-cors'}",
        "{method: 'POST', mode: 'no-cors', body: '{}', headers: {'Content-Type': 'text/plain'}}",
    ],
)
def test_a_no_cors_fetch_cannot_arm(browser, server, api, attacker, init):
    ATTACKS["/fetch"] = f"""<script>
      window.done = null;
      fetch("{server.url}/api/arm", {init}).then(
        (r) => {{ window.done = "answered " + r.type; }},
        (e) => {{ window.done = "failed " + e; }});
    </script>"""
    before, seq0 = refused(api, "cross_site"), seq_now(api)
    outcome = run_attack(browser, f"http://localhost:{attacker}/fetch", "window.done")
    # the page learns nothing: an opaque answer, or none at all (Cross-Origin-Resource-Policy
    # makes Chromium drop the refusal); that the request did arrive, the counter says
    assert outcome in ("answered opaque", "failed TypeError: Failed to fetch"), outcome
    assert refused(api, "cross_site") == before + 1
    assert_never_armed(api, seq0)


def test_a_foreign_origin_websocket_is_refused(browser, server, api, attacker):
    ws_url = server.url.replace("http://", "ws://") + "/api/stream"
    ATTACKS["/ws"] = f"""<script>
      window.done = null;
      const ws = new WebSocket("{ws_url}");
      ws.onopen = () => {{ window.done = "opened"; }};
      ws.onmessage = (m) => {{ window.done = "read " + m.data.slice(0, 40); }};
      ws.onclose = (e) => {{ window.done = window.done || "closed " + e.code; }};
    </script>"""
    before = refused(api, "cross_site")
    outcome = run_attack(browser, f"http://localhost:{attacker}/ws", "window.done")
    assert str(outcome).startswith("closed"), outcome
    assert refused(api, "cross_site") == before + 1


def test_a_rebound_host_is_refused(browser, server, api):
    """DNS rebinding: evil.test resolves to 127.0.0.1; its page may then talk to the console's
    port as its own origin, and only the Host header tells the two apart."""
    before, seq0 = refused(api, "bad_host"), seq_now(api)
    args = [*CHROMIUM_ARGS, "--host-resolver-rules=MAP evil.test 127.0.0.1"]
    # a second chromium of the same Playwright, with the rebinding resolver
    b = browser.browser_type.launch(executable_path=str(CHROMIUM), args=args)
    try:
        page = b.new_page()
        r = page.goto(f"http://evil.test:{server.port}/api/status")
        assert r is not None and r.status == 400
        assert '"bad_host"' in page.inner_text("body")
        status = page.evaluate(
            """async () => (await fetch("/api/arm", {method: "POST",
                 headers: {"Content-Type": "application/json"}, body: "{}"})).status"""
        )
        assert status == 400
    finally:
        b.close()
    assert refused(api, "bad_host") >= before + 2  # the page, the fetch (and a favicon)
    assert_never_armed(api, seq0)


def test_the_consoles_own_page_can_arm(browser, server, api):
    """The control: the same request from the console's own origin is accepted."""
    context = browser.new_context()
    try:
        page = context.new_page()
        page.goto(f"{server.url}/ui/")
        # RUN needs a live operator lease: this page's own heartbeat holds it once it beats.
        # On a loaded machine the 0.5 s lease may lapse between beat and arm (409
        # no_operator, the deadman doing its job): that is retried, any other answer is not.
        page.wait_for_function(
            "window.countersteer && window.countersteer.operator.lease?.alive", timeout=15000
        )
        answer = page.evaluate(
            """async () => {
                 for (let attempt = 0; ; attempt++) {
                   const r = await fetch("/api/arm", {method: "POST",
                     headers: {"X-Countersteer-Request": "1"}});
                   const body = await r.json();
                   if (r.status !== 409 || body.code !== "no_operator" || attempt >= 20)
                     return [r.status, body.mode ?? body.code];
                   await new Promise((done) => setTimeout(done, 100));
                 }
               }"""
        )
    finally:
        context.close()
    assert answer == [200, "RUN"]
    api.post("/api/disarm")
