"""FastAPI application: every operator action as an HTTP call, plus the live stream.

``create_app(console)`` wires one router per resource (``backend.api.routes``) around a console
the routes receive as a dependency (``backend.api.deps.ConsoleDep``); every refusal is a
:class:`backend.errors.CountersteerError` turned into the ``{"code", "message"}`` contract by
one handler."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.openapi.utils import get_openapi
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from backend import __version__
from backend.api import schemas as sc
from backend.api.guard import RequestGuard
from backend.api.routes import ROUTERS
from backend.api.stream_hub import StreamHub
from backend.api.views import poles_list, status_dict
from backend.console import Console
from backend.errors import CountersteerError
from backend.paths import REPO_ROOT

FRONTEND_DIR = REPO_ROOT / "frontend"
UPLOT_DIR = FRONTEND_DIR / "node_modules" / "uplot" / "dist"
SWAGGER_DIR = FRONTEND_DIR / "node_modules" / "swagger-ui-dist"
# what the request guard may answer before a route runs (documented on every operation)
_GUARD_STATUSES = (400,)
_GUARD_STATE_CHANGE_STATUSES = (400, 401, 403, 408, 413, 415)
_FRAMEWORK_CODES = {400: "bad_request", 404: "not_found", 405: "method_not_allowed"}


def error_response(status: int, code: str, message: str, **extra: Any) -> JSONResponse:
    """The error contract: ``{"code", "message", ...extra}`` (poles as real/imag/abs)."""
    body: dict[str, Any] = {"code": code, "message": message}
    for k, v in extra.items():
        body[k] = poles_list(v) if k.endswith("poles") else v
    return JSONResponse(status_code=status, content=body)


async def _refusal(request: Request, exc: Exception) -> JSONResponse:
    """The one handler of every refusal (``CountersteerError`` and all that derive from it)."""
    assert isinstance(exc, CountersteerError)
    return error_response(exc.status, exc.code, str(exc), **exc.extra)


async def _http_error(request: Request, exc: Exception) -> JSONResponse:
    # FastAPI's own errors (no route, unparsable body, wrong method) follow the contract too
    assert isinstance(exc, StarletteHTTPException)
    code = _FRAMEWORK_CODES.get(exc.status_code, "http_error")
    response = error_response(exc.status_code, code, str(exc.detail))
    if exc.headers:
        response.headers.update(exc.headers)
    if exc.status_code == 405:
        # every method of the path, not only those of the first route that matched it
        response.headers["Allow"] = ", ".join(_allowed_methods(request))
    return response


def _allowed_methods(request: Request) -> list[str]:
    methods: set[str] = set()
    for path_regex, route_methods in request.app.state.route_methods:
        if path_regex.match(request.url.path):
            methods |= route_methods
    return sorted(methods)


async def _validation_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = [
        {
            "field": ".".join(str(p) for p in e["loc"] if p not in ("body", "query")),
            "message": e["msg"],
        }
        for e in exc.errors()
    ]
    message = "; ".join(f"{e['field'] or 'body'}: {e['message']}" for e in errors)
    return error_response(422, "validation_error", message, errors=errors)


def _validation_errors_in_the_contract(schema: dict[str, Any]) -> None:
    """FastAPI documents its own 422 body (``detail``); this app answers the error contract."""
    theirs = "#/components/schemas/HTTPValidationError"
    ours = "#/components/schemas/ValidationErrorBody"

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            if node.get("$ref") == theirs:
                node["$ref"] = ours
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)

    walk(schema["paths"])
    for name in ("HTTPValidationError", "ValidationError"):
        schema["components"]["schemas"].pop(name, None)


def _guard_responses(schema: dict[str, Any]) -> None:
    """The guard's refusals (backend/api/guard.py) on every operation they can reach."""
    ref = {"$ref": "#/components/schemas/ErrorBody"}
    for path, item in schema["paths"].items():
        for method, op in item.items():
            if path == "/api/estop":
                continue  # taken before any check
            statuses = _GUARD_STATUSES if method == "get" else _GUARD_STATE_CHANGE_STATUSES
            for status in statuses:
                op["responses"].setdefault(
                    str(status),
                    {
                        "description": sc.ERROR_WHEN[status],
                        "content": {"application/json": {"schema": ref}},
                    },
                )


def _openapi(app: FastAPI, console: Console) -> dict[str, Any]:
    """FastAPI's schema, with the configured speed range on PUT /api/speed (the console
    refuses anything outside it: the schema says so instead of a generic ``> 0``)."""
    if app.openapi_schema is None:
        schema = get_openapi(
            title=app.title, version=app.version, summary=app.summary, routes=app.routes
        )
        _validation_errors_in_the_contract(schema)
        _guard_responses(schema)
        speed = schema["components"]["schemas"]["SpeedBody"]["properties"]["speed_m_s"]
        speed.pop("exclusiveMinimum", None)
        speed["minimum"] = console.settings.bike.min_speed_m_s
        speed["maximum"] = console.settings.bike.max_speed_m_s
        app.openapi_schema = schema
    return app.openapi_schema


def create_app(console: Console, *, manage_lifecycle: bool = True) -> FastAPI:
    """Build the app around a console. With ``manage_lifecycle`` the app starts the console's
    threads on startup and stops them (motor zero, recording closed) on shutdown."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if manage_lifecycle:
            console.start()
        try:
            yield
        finally:
            if manage_lifecycle:
                console.estop()  # the motor stops first, whatever else shutdown waits for
            await app.state.stream_hub.close()
            if manage_lifecycle:
                console.stop()

    app = FastAPI(
        title="Countersteer",
        version=__version__,
        summary="Force-feedback handlebar of a motorcycle riding simulator",
        lifespan=lifespan,
        docs_url=None,  # served below from the local swagger-ui-dist, never from a CDN
        redoc_url=None,
    )
    app.state.console = console
    app.state.estop_port = None  # set by `countersteer serve` once its listener runs
    app.state.stream_hub = StreamHub(
        console.runtime.ring,
        lambda host: status_dict(console, host, app.state.estop_port),
        max_clients=console.settings.server.max_stream_clients,
        events=console.events,
    )
    if console.settings.server.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=console.settings.server.cors_origins,
            allow_methods=["*"],
            allow_headers=["*"],
        )
    # outermost: the guard decides from the headers, before any body is read
    app.state.guard_refusals = {}  # by code, counted by the guard (for /metrics)
    app.state.connection_stats = {}  # the served protocol's counters (countersteer serve)
    app.add_middleware(RequestGuard, console=console, refused=app.state.guard_refusals)
    app.add_exception_handler(CountersteerError, _refusal)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    for router in ROUTERS:
        app.include_router(router)
    # (path pattern, methods) of every route, for the Allow of a 405
    app.state.route_methods = [
        (route.path_regex, set(route.methods or ()))
        for router in ROUTERS
        for route in router.routes
        if isinstance(route, APIRoute)
    ]
    app.openapi = lambda: _openapi(app, console)  # type: ignore[method-assign]

    # the dashboard and the API page
    if (SWAGGER_DIR / "swagger-ui-bundle.js").is_file():
        app.mount("/vendor/swagger-ui", StaticFiles(directory=SWAGGER_DIR), name="swagger-ui")

        @app.get("/docs", include_in_schema=False)
        def docs() -> HTMLResponse:
            return get_swagger_ui_html(
                openapi_url="/openapi.json",
                title="Countersteer API",
                swagger_js_url="/vendor/swagger-ui/swagger-ui-bundle.js",
                swagger_css_url="/vendor/swagger-ui/swagger-ui.css",
                swagger_favicon_url="/vendor/swagger-ui/favicon-32x32.png",
                swagger_ui_parameters={"validatorUrl": None},  # no call to validator.swagger.io
            )

    if UPLOT_DIR.is_dir():
        app.mount("/vendor/uplot", StaticFiles(directory=UPLOT_DIR), name="uplot")
    if (FRONTEND_DIR / "index.html").is_file():
        app.mount("/ui", StaticFiles(directory=FRONTEND_DIR, html=True), name="ui")

        @app.get("/", include_in_schema=False)
        def index() -> RedirectResponse:
            return RedirectResponse("/ui/")

    return app
