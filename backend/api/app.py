"""FastAPI application: every operator action as an HTTP call, plus the live stream."""

from __future__ import annotations

import asyncio
import hmac
import math
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Annotated, Any

from fastapi import Depends, FastAPI, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from backend import __version__
from backend.api import schemas as sc
from backend.console import Console, ConsoleError
from backend.control.blocks import ObserverConfig
from backend.control.recorder import RecordingError
from backend.paths import REPO_ROOT
from core.rider import RiderProfile
from core.sharp import MAX_SPEED_M_S, MIN_SPEED_M_S

FRONTEND_DIR = REPO_ROOT / "frontend"
UPLOT_DIR = FRONTEND_DIR / "node_modules" / "uplot" / "dist"
STREAM_PERIOD_S = 0.04  # 25 batches a second
STATUS_EVERY = 12  # a status message every ~0.5 s on the stream


def _poles(values: list[complex]) -> list[dict[str, float]]:
    return [{"real": p.real, "imag": p.imag, "abs": abs(p)} for p in values]


def _error(status: int, code: str, message: str, **extra: Any) -> JSONResponse:
    body: dict[str, Any] = {"code": code, "message": message}
    for k, v in extra.items():
        body[k] = _poles(v) if k.endswith("poles") else v
    return JSONResponse(status_code=status, content=body)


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
                console.stop()

    app = FastAPI(
        title="Countersteer",
        version=__version__,
        summary="Force-feedback handlebar of a motorcycle riding simulator",
        lifespan=lifespan,
    )
    app.state.console = console
    app.state.stream_clients = 0
    token = console.settings.server.token
    if console.settings.server.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=console.settings.server.cors_origins,
            allow_methods=["*"],
            allow_headers=["*"],
        )

    def require_token(request: Request) -> None:
        if token is None:
            return
        header = request.headers.get("authorization", "")
        scheme, _, value = header.partition(" ")
        if scheme.lower() != "bearer" or not hmac.compare_digest(value.strip(), token):
            raise ConsoleError("unauthorized", "missing or wrong bearer token", 401)

    auth = [Depends(require_token)]  # every state-changing route but e-stop

    @app.exception_handler(ConsoleError)
    async def _console_error(request: Request, exc: ConsoleError) -> JSONResponse:
        return _error(exc.status, exc.code, str(exc), **exc.extra)

    @app.exception_handler(RecordingError)
    async def _recording_error(request: Request, exc: RecordingError) -> JSONResponse:
        return _error(404 if exc.code == "not_found" else 409, exc.code, str(exc))

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        # FastAPI's own errors (no route, unparsable body, wrong method) follow the contract too
        codes = {400: "bad_request", 404: "not_found", 405: "method_not_allowed"}
        return _error(exc.status_code, codes.get(exc.status_code, "http_error"), str(exc.detail))

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            {
                "field": ".".join(str(p) for p in e["loc"] if p not in ("body", "query")),
                "message": e["msg"],
            }
            for e in exc.errors()
        ]
        message = "; ".join(f"{e['field'] or 'body'}: {e['message']}" for e in errors)
        return _error(422, "validation_error", message, errors=errors)

    # ------------------------------------------------------------------ system
    @app.get("/healthz", response_model=sc.Health, tags=["system"])
    def healthz() -> JSONResponse:
        """Liveness: the process answers and the control loop runs."""
        running = console.runtime.running or console.lockstep
        return JSONResponse(
            status_code=200 if running else 503, content={"ok": running, "loop_running": running}
        )

    @app.get("/api/status", tags=["system"])
    def status(request: Request) -> dict[str, Any]:
        """Mode, fault, speed, rig kind, loop timing, applied parameters and gains."""
        return status_dict(console, request.url.hostname)

    @app.get("/metrics", response_class=PlainTextResponse, tags=["system"])
    def metrics() -> str:
        """Prometheus text format: loop lateness, overruns, faults, clients."""
        return metrics_text(console, app.state.stream_clients)

    # ------------------------------------------------------------------ telemetry
    @app.get("/api/telemetry", tags=["telemetry"])
    def telemetry(
        since: Annotated[int, Query(ge=-1, description="return samples with seq > since")] = -1,
        limit: Annotated[int, Query(ge=1, le=10000)] = 1000,
    ) -> dict[str, Any]:
        """Samples after a sequence number, from the ring; ``gap`` counts samples already gone."""
        read = console.runtime.ring.read_since(since, limit)
        return {
            "samples": [s.as_dict() for s in read.samples],
            "gap": read.gap,
            "head_seq": read.head_seq,
            "oldest_seq": read.oldest_seq,
        }

    @app.websocket("/api/stream")
    async def stream(ws: WebSocket, decimation: int = 1, since: int | None = None) -> None:
        """Push samples (every ``decimation``-th seq) with their sequence numbers, and status."""
        if decimation < 1 or decimation > 1000:
            await ws.close(code=1008, reason="decimation must be within 1..1000")
            return
        await ws.accept()
        app.state.stream_clients += 1
        ring = console.runtime.ring
        last = ring.head_seq if since is None else since
        n = 0
        try:
            while True:
                read = ring.read_since(last, 5000)
                if read.samples:
                    last = read.samples[-1].seq
                    out = [s.as_dict() for s in read.samples if s.seq % decimation == 0]
                    if out or read.gap:
                        await ws.send_json(
                            {
                                "type": "samples",
                                "samples": out,
                                "gap": read.gap,
                                "head_seq": read.head_seq,
                            }
                        )
                if n % STATUS_EVERY == 0:
                    await ws.send_json({"type": "status", **status_dict(console, ws.url.hostname)})
                n += 1
                await asyncio.sleep(STREAM_PERIOD_S)
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            app.state.stream_clients -= 1

    # ------------------------------------------------------------------ commands
    def _result(outcome: tuple[str, str]) -> dict[str, Any]:
        message, mode = outcome
        return {"ok": True, "mode": mode, "message": message}

    @app.post("/api/arm", response_model=sc.CommandResult, tags=["commands"], dependencies=auth)
    def arm() -> dict[str, Any]:
        """IDLE → RUN: the haptic loop of paper Fig. 7."""
        return _result(console.arm())

    @app.post("/api/disarm", response_model=sc.CommandResult, tags=["commands"], dependencies=auth)
    def disarm() -> dict[str, Any]:
        """RUN or IDENTIFY → IDLE (motor command zero)."""
        return _result(console.disarm())

    @app.post("/api/estop", response_model=sc.CommandResult, tags=["commands"])
    def estop() -> dict[str, Any]:
        """Emergency stop from any state, within one loop period. Never needs a token."""
        console.estop()
        return {"ok": True, "mode": "ESTOP", "message": "emergency stop requested"}

    @app.post("/api/reset", response_model=sc.CommandResult, tags=["commands"], dependencies=auth)
    def reset() -> dict[str, Any]:
        """Clear a latched FAULT or ESTOP once its cause is gone (→ IDLE)."""
        return _result(console.reset())

    @app.put("/api/speed", tags=["commands"], dependencies=auth)
    def put_speed(body: sc.SpeedBody) -> dict[str, float]:
        """Forward speed of the virtual bike (the Sharp model is re-discretized)."""
        return {"speed_m_s": console.set_speed(body.speed_m_s)}

    @app.get("/api/gains", response_model=sc.Gains, tags=["control"])
    def get_gains() -> dict[str, Any]:
        """PID gains of eq. (14)-(16) and the closed-loop poles they give."""
        return gains_dict(console)

    @app.put("/api/gains", response_model=sc.Gains, tags=["control"], dependencies=auth)
    def put_gains(body: sc.GainsUpdate) -> dict[str, Any]:
        """Change any subset of the gains; unstable sets are refused (422) and nothing changes."""
        console.set_gains(**body.model_dump(exclude_none=True))
        return gains_dict(console)

    @app.get("/api/observer", response_model=sc.ObserverView, tags=["control"])
    def get_observer() -> dict[str, Any]:
        """Active rider-torque observer and its discrete error poles."""
        return observer_dict(console)

    @app.put("/api/observer", response_model=sc.ObserverView, tags=["control"], dependencies=auth)
    def put_observer(body: sc.ObserverUpdate) -> dict[str, Any]:
        """Switch Luenberger/Kalman or redesign from a spec or explicit poles (bumpless)."""
        cur = console.observer_config
        if body.poles is not None:
            poles = tuple(complex(p.real, p.imag) for p in body.poles)
        elif body.settling_time_s is not None or body.overshoot is not None:
            poles = None  # a new specification replaces explicit poles
        else:
            poles = cur.poles
        new = ObserverConfig(
            kind=body.kind or cur.kind,
            settling_time_s=body.settling_time_s or cur.settling_time_s,
            overshoot=body.overshoot or cur.overshoot,
            poles=poles,
        )
        console.set_observer(new)
        return observer_dict(console)

    @app.put("/api/rider", tags=["commands"], dependencies=auth)
    def put_rider(body: sc.RiderBody) -> dict[str, Any]:
        """The simulated rig's virtual rider (409 on a real rig)."""
        d = body.model_dump()
        profile = RiderProfile(
            kind=d.pop("profile"),
            **d,
        )
        console.set_rider(profile)
        return body.model_dump()

    @app.post("/api/sim/faults", tags=["simulated rig"], dependencies=auth)
    def inject_fault(body: sc.SimFaultBody) -> dict[str, Any]:
        """Inject a fault into the simulated drive (409 on a real rig)."""
        console.inject_fault(body.kind, list(body.frames), body.count, body.delay_periods)
        return {"ok": True, "injected": body.model_dump()}

    @app.delete("/api/sim/faults", tags=["simulated rig"], dependencies=auth)
    def clear_faults() -> dict[str, Any]:
        """Remove every injected fault (the latched FAULT still needs a reset)."""
        console.clear_faults()
        return {"ok": True}

    # ------------------------------------------------------------------ identification
    @app.post(
        "/api/identification",
        status_code=202,
        response_model=sc.IdentificationStarted,
        tags=["identification"],
        dependencies=auth,
    )
    def start_identification(body: sc.IdentificationRequest | None = None) -> dict[str, Any]:
        """Start a chirp identification run (paper section 4.2 defaults) from IDLE."""
        overrides = body.model_dump(exclude_none=True) if body else {}
        rec = console.identification.start(**overrides)
        return {"run_id": rec.run_id, "state": rec.state, "duration_s": rec.duration_s}

    @app.get("/api/identification", tags=["identification"])
    def list_identification() -> dict[str, Any]:
        """All runs of this session."""
        mgr = console.identification
        return {
            "runs": [
                {"run_id": r.run_id, "state": r.state, "progress": mgr.progress(r.run_id)}
                for r in mgr.list()
            ]
        }

    @app.get("/api/identification/{run_id}", tags=["identification"])
    def get_identification(run_id: str) -> dict[str, Any]:
        """State, progress and result (three methods with validation) of one run."""
        mgr = console.identification
        rec = mgr.get(run_id)
        return rec.as_dict(mgr.progress(run_id))

    @app.post("/api/identification/{run_id}/abort", tags=["identification"], dependencies=auth)
    def abort_identification(run_id: str) -> dict[str, Any]:
        """Stop the excitation now (→ IDLE); the run ends as aborted."""
        console.identification.abort(run_id)
        return {"ok": True}

    @app.post("/api/identification/{run_id}/apply", tags=["identification"], dependencies=auth)
    def apply_identification(run_id: str, body: sc.ApplyRequest | None = None) -> dict[str, Any]:
        """Apply a run's parameters: observers redesigned, the set saved with provenance."""
        params = console.identification.apply(run_id, body.method if body else None)
        return {"ok": True, "parameters": params.as_dict(console.rig_constants)}

    # ------------------------------------------------------------------ parameters, model
    @app.get("/api/parameters", tags=["parameters"])
    def parameters() -> dict[str, Any]:
        """The applied handlebar parameters (J_eq, β'_eq, β_s) with provenance and rig constants."""
        return console.parameters.as_dict(console.rig_constants)

    @app.get("/api/model", tags=["parameters"])
    def model(
        speed: Annotated[
            float, Query(ge=MIN_SPEED_M_S, le=MAX_SPEED_M_S, allow_inf_nan=False)
        ] = 20.0,
    ) -> dict[str, Any]:
        """Eigen-analysis of the Sharp 1971 model at a speed (named modes, yaw zeros)."""
        from backend.cli.model import model_report

        return model_report(console.sharp_params, speed)

    # ------------------------------------------------------------------ recordings
    @app.get("/api/recordings", tags=["recordings"])
    def recordings() -> dict[str, Any]:
        """Recordings in the data directory, newest last."""
        return {"recordings": [r.as_dict() for r in console.recorder.list()]}

    @app.post("/api/recordings/start", tags=["recordings"], dependencies=auth)
    def start_recording(body: sc.RecordingStart | None = None) -> dict[str, Any]:
        """Start recording every telemetry sample to RUN.csv + RUN.json."""
        return console.recorder.start(name=body.name if body else None).as_dict()

    @app.post("/api/recordings/stop", tags=["recordings"], dependencies=auth)
    def stop_recording() -> dict[str, Any]:
        """Stop the active recording; every sample up to now is on disk when this returns."""
        return console.recorder.stop().as_dict()

    @app.get("/api/recordings/{recording_id}/run.csv", tags=["recordings"])
    def download_csv(recording_id: str) -> FileResponse:
        """The recording in the RUN.csv interchange format."""
        info = console.recorder.get(recording_id)
        return FileResponse(info.csv_path, media_type="text/csv", filename=f"{recording_id}.csv")

    @app.get("/api/recordings/{recording_id}/sidecar.json", tags=["recordings"])
    def download_sidecar(recording_id: str) -> FileResponse:
        """The recording's JSON sidecar (config, rig constants, parameters, version)."""
        info = console.recorder.get(recording_id)
        return FileResponse(
            info.sidecar_path, media_type="application/json", filename=f"{recording_id}.json"
        )

    # ------------------------------------------------------------------ the dashboard
    if UPLOT_DIR.is_dir():
        app.mount("/vendor/uplot", StaticFiles(directory=UPLOT_DIR), name="uplot")
    if (FRONTEND_DIR / "index.html").is_file():
        app.mount("/ui", StaticFiles(directory=FRONTEND_DIR, html=True), name="ui")

        @app.get("/", include_in_schema=False)
        def index() -> RedirectResponse:
            return RedirectResponse("/ui/")

    return app


# ---------------------------------------------------------------------- views
def gains_dict(console: Console) -> dict[str, Any]:
    g = console.gains
    poles = console.check_gains(g)
    return {**g.__dict__, "closed_loop_poles": _poles(poles)}


def observer_dict(console: Console) -> dict[str, Any]:
    c = console.observer_config
    return {
        "kind": c.kind,
        "settling_time_s": c.settling_time_s,
        "overshoot": c.overshoot,
        "poles": _poles(console.observer_poles()),
    }


def status_dict(console: Console, request_host: str | None = None) -> dict[str, Any]:
    st = console.runtime.status
    rt = console.runtime
    active = console.recorder.active
    host = console.settings.server.host
    if host in ("0.0.0.0", "::", "") and request_host:
        host = request_host  # bound to all interfaces: point the browser where it came from
    viser = f"http://{host}:{console.viser_port}" if console.viser_port is not None else None
    return {
        "mode": st.mode.value,
        "fault": st.fault.as_dict() if st.fault else None,
        "fault_history": [f.as_dict() for f in list(rt.fault_history)[-20:]],
        "speed_m_s": st.speed_m_s,
        "rig_kind": st.rig_kind,
        "rate_hz": st.rate_hz,
        "time_s": st.time_s,
        "seq": st.seq,
        "timing": rt.timing_figures().as_dict(),
        "observer": console.observer_config.as_dict(),
        "gains": console.gains.__dict__,
        "parameters": console.parameters.as_dict(console.rig_constants),
        "identification": (
            {"run_id": st.identification_run_id, "progress": st.identification_progress}
            if st.identification_run_id
            else None
        ),
        "recording": active.as_dict() if active else None,
        "drive_state": st.drive_state,
        "viser_url": viser,
        "viser_port": console.viser_port,
        "version": __version__,
    }


def metrics_text(console: Console, stream_clients: int) -> str:
    rt = console.runtime
    f = rt.timing_figures()
    st = rt.status
    lines = [
        "# HELP countersteer_loop_ticks_total Control ticks executed.",
        "# TYPE countersteer_loop_ticks_total counter",
        f"countersteer_loop_ticks_total {f.ticks}",
        "# HELP countersteer_loop_overruns_total Ticks that ended after the next deadline.",
        "# TYPE countersteer_loop_overruns_total counter",
        f"countersteer_loop_overruns_total {f.overruns}",
        "# HELP countersteer_loop_missed_cycles_total Deadlines skipped after overruns.",
        "# TYPE countersteer_loop_missed_cycles_total counter",
        f"countersteer_loop_missed_cycles_total {f.missed_cycles}",
        "# HELP countersteer_loop_lateness_seconds Tick wake-up lateness over the recent window.",
        "# TYPE countersteer_loop_lateness_seconds gauge",
        f'countersteer_loop_lateness_seconds{{quantile="0.5"}} {f.lateness_p50_s:.9f}',
        f'countersteer_loop_lateness_seconds{{quantile="0.99"}} {f.lateness_p99_s:.9f}',
        f'countersteer_loop_lateness_seconds{{quantile="1"}} {f.lateness_max_s:.9f}',
        "# HELP countersteer_loop_compute_seconds Tick compute time over the recent window.",
        "# TYPE countersteer_loop_compute_seconds gauge",
        f'countersteer_loop_compute_seconds{{quantile="0.5"}} {f.compute_p50_s:.9f}',
        f'countersteer_loop_compute_seconds{{quantile="0.99"}} {f.compute_p99_s:.9f}',
        f'countersteer_loop_compute_seconds{{quantile="1"}} {f.compute_max_s:.9f}',
        "# HELP countersteer_mode Current mode (1 for the active one).",
        "# TYPE countersteer_mode gauge",
    ]
    for m in ("IDLE", "RUN", "IDENTIFY", "FAULT", "ESTOP"):
        lines.append(f'countersteer_mode{{mode="{m}"}} {1 if st.mode.value == m else 0}')
    lines += [
        "# HELP countersteer_faults_total Faults detected, by code.",
        "# TYPE countersteer_faults_total counter",
    ]
    for code, count in sorted(rt.fault_counts.items()):
        lines.append(f'countersteer_faults_total{{code="{code}"}} {count}')
    lines += [
        "# HELP countersteer_stream_clients WebSocket stream clients connected.",
        "# TYPE countersteer_stream_clients gauge",
        f"countersteer_stream_clients {stream_clients}",
    ]
    latest = rt.ring.latest()
    if latest is not None and math.isfinite(latest.rider_torque_nm):
        lines += [
            "# HELP countersteer_rider_torque_nm Latest rider torque estimate.",
            "# TYPE countersteer_rider_torque_nm gauge",
            f"countersteer_rider_torque_nm {latest.rider_torque_nm:.6f}",
        ]
    return "\n".join(lines) + "\n"
