"""The request guard (backend/api/guard.py), in process: what is refused from the headers alone,
before a body is read or a route runs, and that the console's own calls still get through.

The console runs in lockstep (no loop thread): a refused request must leave it exactly as it
was, and an accepted one is seen by ticking it."""

from __future__ import annotations

import asyncio
import concurrent.futures
import json

import pytest
from fastapi.testclient import TestClient
from lockstep import run_ticks
from starlette.websockets import WebSocketDisconnect

from backend.api import create_app
from backend.console import Console
from backend.settings import load_settings

TOKEN = "guard-token"
BASE = "http://127.0.0.1:8000"
SAME_ORIGIN = {"Origin": BASE, "Sec-Fetch-Site": "same-origin"}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    settings = load_settings(
        paths={"data_dir": tmp_path_factory.mktemp("d")},
        server={"token": TOKEN, "allowed_hosts": ["console.lab"], "body_timeout_s": 0.2},
        safety={"operator_timeout_s": 60.0},  # the deadman is tested on its own
    )
    console = Console(settings, lockstep=True, with_viewer=False)
    console.start()
    app = create_app(console, manage_lifecycle=False)
    with TestClient(app, base_url=BASE) as client:
        client.headers["Authorization"] = f"Bearer {TOKEN}"
        yield console, app, client
    console.stop()


def _tick(console: Console, n: int = 3) -> None:
    run_ticks(console, n, operator=False)  # the lease is the tests' own business here


@pytest.fixture
def idle(world):
    console, _app, _client = world
    _tick(console, 5)
    if console.runtime.status.mode.value != "IDLE":
        console.reset()
    assert console.runtime.status.mode.value == "IDLE"
    console.heartbeat("test")  # an operator is present: arming is the guard's call, not the lease's
    return world


def _asgi(app, method: str, path: str, headers: dict[str, str], chunks=None, hang=False):
    """Call the app directly; the body's ``receive`` records whether anyone asked for it."""
    asked: list[int] = []
    sent: list[dict] = []
    parts = list(chunks or [])

    async def receive():
        asked.append(1)
        if hang:
            await asyncio.Event().wait()  # a client that never sends its body
        if parts:
            body = parts.pop(0)
            return {"type": "http.request", "body": body, "more_body": bool(parts)}
        return {"type": "http.disconnect"}

    async def send(message):
        sent.append(message)

    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": method,
        "scheme": "http",
        "path": path,
        "raw_path": path.encode(),
        "query_string": b"",
        "root_path": "",
        "headers": [(k.lower().encode(), v.encode("latin-1")) for k, v in headers.items()],
        "client": ("127.0.0.1", 5000),
        "server": ("127.0.0.1", 8000),
        "state": {},
    }
    # on a loop of its own thread: the session's Playwright keeps one running in this one
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        pool.submit(asyncio.run, app(scope, receive, send)).result()
    start = next(m for m in sent if m["type"] == "http.response.start")
    body = b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body")
    return start["status"], json.loads(body or b"null"), bool(asked), dict(start["headers"])


# ---------------------------------------------------------------------- Host (DNS rebinding)
@pytest.mark.parametrize("host", ["evil.example", "evil.example:8000", "192.168.1.5:8000", ""])
def test_a_foreign_host_is_refused_even_for_reads(idle, host):
    _, _, client = idle
    r = client.get("/api/status", headers={"Host": host})
    assert r.status_code == 400 and r.json()["code"] == "bad_host"


@pytest.mark.parametrize("host", ["127.0.0.1:8000", "localhost:8000", "[::1]:8000", "console.lab"])
def test_loopback_and_configured_hosts_are_served(idle, host):
    _, _, client = idle
    assert client.get("/api/status", headers={"Host": host}).status_code == 200


# ---------------------------------------------------------------------- cross-site
def test_a_cross_site_form_post_cannot_arm(idle):
    console, _, client = idle
    r = client.post(
        "/api/arm",
        headers={
            "Origin": "http://evil.example",
            "Sec-Fetch-Site": "cross-site",
            "Content-Type": "application/x-www-form-urlencoded",
        },
        content=b"",
    )
    assert r.status_code == 403 and r.json()["code"] == "cross_site"
    _tick(console)
    assert console.runtime.status.mode.value == "IDLE"


@pytest.mark.parametrize(
    "headers",
    [
        {"Origin": "http://localhost:9999"},  # another port is another origin
        {"Origin": "null"},  # sandboxed frames, file: pages
        {"Sec-Fetch-Site": "same-site"},  # 127.0.0.1:other-port is the same site
        {"Sec-Fetch-Site": "cross-site"},
    ],
)
def test_any_other_origin_is_refused(idle, headers):
    console, _, client = idle
    r = client.post("/api/arm", headers={**headers, "X-Countersteer-Request": "1"})
    assert r.status_code == 403, r.text
    _tick(console)
    assert console.runtime.status.mode.value == "IDLE"


@pytest.mark.parametrize(
    "ctype", ["text/plain", "application/x-www-form-urlencoded", "multipart/form-data; boundary=x"]
)
def test_simple_request_body_types_are_refused_from_anyone(idle, ctype):
    console, _, client = idle
    r = client.put("/api/gains", headers={"Content-Type": ctype}, content=b'{"kp": 90}')
    assert r.status_code == 415 and r.json()["code"] == "json_required"
    assert console.gains.kp != 90


def test_a_browser_state_change_needs_json_or_the_custom_header(idle):
    _console, _, client = idle
    assert client.post("/api/arm", headers=SAME_ORIGIN).status_code == 415  # a bare POST
    ok = client.post("/api/arm", headers={**SAME_ORIGIN, "X-Countersteer-Request": "1"})
    assert ok.status_code == 200 and ok.json()["mode"] == "RUN"  # the dashboard's own call
    assert client.post("/api/disarm", headers=SAME_ORIGIN, json={}).status_code in (200, 422)


def test_scripts_without_origin_still_work(idle):
    _, _, client = idle
    assert client.post("/api/arm").status_code == 200  # curl, the Python client
    assert client.post("/api/disarm").status_code == 200


# ---------------------------------------------------------------------- token, before the body
def test_the_token_is_checked_before_the_body_is_read(idle):
    _, app, _ = idle
    status, body, asked, _ = _asgi(
        app,
        "PUT",
        "/api/gains",
        {"host": "127.0.0.1", "content-type": "application/json", "content-length": "11"},
        chunks=[b'{"kp": 90}'],
    )
    assert (status, body["code"], asked) == (401, "unauthorized", False)


@pytest.mark.parametrize("value", ["Bearer tökén", "Bearer \u00ff\u00fe", "Bearer " + "x" * 5000])
def test_odd_tokens_are_401_not_500(idle, value):
    _, app, _ = idle
    status, body, _, _ = _asgi(
        app, "POST", "/api/arm", {"host": "127.0.0.1", "authorization": value}
    )
    assert (status, body["code"]) == (401, "unauthorized")


def test_a_declared_huge_body_is_refused_unread(idle):
    _, app, _ = idle
    headers = {
        "host": "127.0.0.1",
        "content-type": "application/json",
        "content-length": str(10 * 1024 * 1024),
        "authorization": f"Bearer {TOKEN}",
    }
    status, body, asked, _ = _asgi(app, "PUT", "/api/gains", headers, chunks=[b"{" * 1024])
    assert (status, body["code"], asked) == (413, "body_too_large", False)


def test_a_chunked_body_over_the_cap_is_cut_off(idle):
    _console, app, _ = idle
    headers = {
        "host": "127.0.0.1",
        "content-type": "application/json",
        "transfer-encoding": "chunked",
        "authorization": f"Bearer {TOKEN}",
    }
    chunks = [b" " * 16384] * 10  # 160 KiB > 64 KiB, never a complete body
    status, body, _, _ = _asgi(app, "PUT", "/api/gains", headers, chunks=chunks)
    assert (status, body["code"]) == (413, "body_too_large")


def test_a_body_that_never_arrives_times_out(idle):
    _, app, _ = idle
    headers = {
        "host": "127.0.0.1",
        "content-type": "application/json",
        "content-length": "20",
        "authorization": f"Bearer {TOKEN}",
    }
    status, body, _, _ = _asgi(app, "PUT", "/api/gains", headers, hang=True)
    assert (status, body["code"]) == (408, "body_timeout")


# ---------------------------------------------------------------------- the e-stop, always
def test_estop_needs_nothing_and_reads_nothing(idle):
    console, app, _ = idle
    console.arm()
    headers = {
        "host": "evil.example",
        "origin": "http://evil.example",
        "content-type": "text/plain",
        "content-length": str(10 * 1024 * 1024),
    }
    status, body, asked, _ = _asgi(app, "POST", "/api/estop", headers)
    assert (status, body["mode"], asked) == (200, "ESTOP", False)
    _tick(console, 1)
    assert console.runtime.status.mode.value == "ESTOP"


# ---------------------------------------------------------------------- WebSockets
def test_a_foreign_origin_websocket_is_refused(idle):
    _, _, client = idle
    with (
        pytest.raises(WebSocketDisconnect) as exc,
        client.websocket_connect(
            "ws://127.0.0.1:8000/api/stream", headers={"Origin": "http://evil.example"}
        ) as ws,
    ):
        ws.receive_json()
    assert exc.value.code == 1008


def test_a_same_origin_websocket_streams(idle):
    _, _, client = idle
    with client.websocket_connect("ws://127.0.0.1:8000/api/stream", headers={"Origin": BASE}) as ws:
        assert ws.receive_json()["type"] == "status"


# ---------------------------------------------------------------------- framing, docs
@pytest.mark.parametrize("path", ["/api/status", "/nowhere", "/ui/"])
def test_every_response_forbids_framing(idle, path):
    _, _, client = idle
    r = client.get(path)
    assert r.headers["content-security-policy"] == "frame-ancestors 'none'"
    assert r.headers["x-frame-options"] == "DENY"
    assert r.headers["x-content-type-options"] == "nosniff"
    assert r.headers["cross-origin-resource-policy"] == "same-origin"
    bad = client.get(path, headers={"Host": "evil.example"})
    assert bad.headers["x-frame-options"] == "DENY"


def test_swagger_ui_is_served_locally_and_redoc_is_off(idle):
    _, _, client = idle
    html = client.get("/docs").text
    assert "/vendor/swagger-ui/swagger-ui-bundle.js" in html
    assert "cdn" not in html.lower() and "https://" not in html
    assert client.get("/vendor/swagger-ui/swagger-ui-bundle.js").status_code == 200
    assert client.get("/redoc").status_code == 404


def test_trace_is_405_with_every_method_of_the_path(idle):
    _, _, client = idle
    r = client.request("TRACE", "/api/gains")
    assert r.status_code == 405
    assert set(r.headers["allow"].split(", ")) == {"GET", "PUT"}
