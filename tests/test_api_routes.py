"""The API's shape: one router per resource, every route with a response model and its error
statuses documented, one exception base for every refusal."""

from __future__ import annotations

import pytest

from backend.api import create_app
from backend.console import Console, ConsoleError
from backend.control.commands import CommandRefusedError
from backend.control.parameters import ParameterStoreError
from backend.errors import CountersteerError
from backend.settings import load_settings


@pytest.fixture(scope="module")
def spec(tmp_path_factory):
    settings = load_settings(paths={"data_dir": tmp_path_factory.mktemp("d")})
    console = Console(settings, lockstep=True, with_viewer=False)
    try:
        yield create_app(console, manage_lifecycle=False).openapi()
    finally:
        console.stop()


def _operations(spec):
    for path, item in spec["paths"].items():
        for method, op in item.items():
            yield method.upper(), path, op


def test_every_route_documents_its_success_body(spec):
    ops = list(_operations(spec))
    assert len(ops) >= 28  # every HTTP route (the stream is a WebSocket)
    for method, path, op in ops:
        ok = [s for s in op["responses"] if s.startswith("2")]
        assert ok, (method, path)
        content = op["responses"][ok[0]]["content"]
        schema = next(iter(content.values()))["schema"]
        assert schema and schema != {}, (method, path, "no response model")


def test_every_error_status_is_documented_in_the_error_contract(spec):
    error_ref = "#/components/schemas/ErrorBody"
    validation_ref = "#/components/schemas/ValidationErrorBody"
    for method, path, op in _operations(spec):
        for status, resp in op["responses"].items():
            if path == "/healthz":
                continue  # its 503 is the health body itself (ok: false)
            if status.startswith(("4", "5")):
                want = validation_ref if status == "422" else error_ref
                assert resp["content"]["application/json"]["schema"]["$ref"] == want, (
                    method,
                    path,
                    status,
                )
        if method != "GET" and path != "/api/estop":
            assert "401" in op["responses"], (method, path, "token refusal undocumented")


def test_no_framework_error_body_is_documented(spec):
    assert "HTTPValidationError" not in spec["components"]["schemas"]
    assert "HTTPValidationError" not in str(spec["paths"])


def test_speed_schema_carries_the_configured_range(spec):
    speed = spec["components"]["schemas"]["SpeedBody"]["properties"]["speed_m_s"]
    bike = load_settings().bike
    assert (speed["minimum"], speed["maximum"]) == (bike.min_speed_m_s, bike.max_speed_m_s)


@pytest.mark.parametrize(
    ("exc", "status"),
    [
        (ConsoleError("not_idle", "x"), 409),
        (CommandRefusedError("not_idle", "x"), 409),
        (ParameterStoreError("bad file"), 500),
    ],
)
def test_refusals_derive_from_the_one_base(exc, status):
    assert isinstance(exc, CountersteerError)
    assert exc.status == status and exc.code and str(exc)
