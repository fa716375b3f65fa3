"""Request and response bodies. Units in field names; examples feed the OpenAPI page."""

from __future__ import annotations

from typing import Annotated, Any, Literal, get_type_hints

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, create_model

from backend.control.telemetry import TelemetrySample
from backend.kinds import ObserverKindName, RiderKindName, VehicleName


def _integral(value: Any) -> Any:
    # JSON Schema's "integer" includes 3.0; strict validation alone would refuse it
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def json_int(ge: int, le: int) -> Any:
    """An int field of a strict body that takes 3.0 as 3 (bounds first: pydantic documents
    them as minimum/maximum only in this order)."""
    return Annotated[int, Field(ge=ge, le=le), BeforeValidator(_integral)]


class Body(BaseModel):
    # strict: JSON false is not 0.0 and "1" is not 1 (the schema says number, so must we)
    model_config = ConfigDict(extra="forbid", strict=True)


class View(BaseModel):
    """A response whose documented fields are always there; fields added later pass through."""

    model_config = ConfigDict(extra="allow")


class ErrorBody(View):
    """The error contract: every 4xx/5xx answer. Some codes add fields (``errors`` for a
    validation error, ``closed_loop_poles`` for refused gains)."""

    code: str = Field(examples=["not_idle"])
    message: str = Field(examples=["arm needs IDLE, the console is in FAULT"])


class FieldError(BaseModel):
    field: str = Field(description="dotted path of the field; empty for the whole body")
    message: str


class ValidationErrorBody(ErrorBody):
    """422 ``validation_error``: one entry per refused field."""

    errors: list[FieldError] = Field(default_factory=list)


ERROR_WHEN = {
    400: "malformed request, or a Host this console does not serve",
    401: "missing or wrong bearer token",
    403: "cross-site request refused",
    408: "the body did not arrive in time",
    404: "no such resource",
    409: "refused in the console's current state",
    413: "request body over the size limit",
    415: "state changes need a JSON body",
    422: "a value out of range or of the wrong type; nothing changed",
    503: "the control loop did not answer in time",
    507: "a write to the data directory failed (e.g. disk full): what is on disk is said",
}


def error_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` for the error statuses a route can answer."""
    return {
        s: {"model": ValidationErrorBody if s == 422 else ErrorBody, "description": ERROR_WHEN[s]}
        for s in statuses
    }


class Ok(View):
    ok: bool = True


class Pole(BaseModel):
    real: float
    imag: float
    abs: float | None = None


class Health(BaseModel):
    ok: bool
    loop_running: bool


class CommandResult(BaseModel):
    ok: bool = True
    mode: str = Field(examples=["RUN"])
    message: str = Field(examples=["armed"])


class VehicleBody(Body):
    vehicle: VehicleName = Field(examples=["whipple"])


class VehicleView(BaseModel):
    vehicle: str
    speed_m_s: float


class KindChoice(BaseModel):
    name: str
    label: str
    description: str


class KindList(BaseModel):
    default: str
    choices: list[KindChoice]


class Kinds(BaseModel):
    observers: KindList
    estimators: KindList
    riders: KindList
    vehicles: KindList
    rigs: KindList


class SpeedBody(Body):
    speed_m_s: float = Field(gt=0.0, allow_inf_nan=False, examples=[20.0])


class GainsUpdate(Body):
    """Any subset of the PID gains of eq. (14)-(16)."""

    # Bounds far beyond any stable design (kp ≈ 550 V/rad is already unstable): they only
    # keep the stability analysis in floating-point range.
    kp: float | None = Field(None, ge=0.0, le=1e5, allow_inf_nan=False, examples=[100.0])
    ki: float | None = Field(None, ge=0.0, le=1e7, allow_inf_nan=False, examples=[200.0])
    kd: float | None = Field(None, ge=0.0, le=1e3, allow_inf_nan=False, examples=[0.5])
    derivative_filter_s: float | None = Field(None, gt=0.0, le=1.0, allow_inf_nan=False)
    output_limit_v: float | None = Field(None, gt=0.0, le=1000.0, allow_inf_nan=False)


class Gains(BaseModel):
    kp: float
    ki: float
    kd: float
    derivative_filter_s: float
    output_limit_v: float
    closed_loop_poles: list[Pole]


class PoleIn(Body):
    real: float = Field(allow_inf_nan=False)
    imag: float = Field(0.0, allow_inf_nan=False)


class ObserverUpdate(Body):
    kind: ObserverKindName | None = None
    settling_time_s: float | None = Field(
        None, gt=0.0, le=10.0, allow_inf_nan=False, examples=[0.2]
    )
    overshoot: float | None = Field(None, gt=0.0, lt=1.0, allow_inf_nan=False, examples=[0.05])
    poles: list[PoleIn] | None = Field(
        None, description="explicit discrete-time poles (z) of the Luenberger error dynamics"
    )


class ObserverView(BaseModel):
    kind: str
    settling_time_s: float
    overshoot: float
    poles: list[Pole]


class RiderBody(Body):
    profile: RiderKindName = Field(examples=["step"])
    torque_nm: float = Field(0.0, ge=-50.0, le=50.0, allow_inf_nan=False, examples=[10.0])
    start_s: float = Field(0.0, ge=0.0, allow_inf_nan=False)
    frequency_hz: float = Field(0.5, gt=0.0, le=20.0, allow_inf_nan=False)
    ramp_rate_nm_per_s: float = Field(5.0, gt=0.0, le=1000.0, allow_inf_nan=False)
    # The simulated hand must stay resolvable by the simulator's 0.25 ms internal step.
    stiffness_nm_per_rad: float = Field(300.0, ge=0.0, le=5000.0, allow_inf_nan=False)
    damping_nm_s_per_rad: float = Field(3.0, ge=0.0, le=50.0, allow_inf_nan=False)
    # A virtual rider who keeps the bike up (LQR on the Sharp model), the profile on top.
    balance: bool = False


class IdentificationRequest(Body):
    """Chirp settings; every field defaults to the paper's (section 4.2)."""

    f0_hz: float | None = Field(None, gt=0.0, le=20.0, allow_inf_nan=False, examples=[0.1])
    f1_hz: float | None = Field(None, gt=0.0, le=40.0, allow_inf_nan=False, examples=[2.0])
    amplitude_v: float | None = Field(None, gt=0.0, le=12.0, allow_inf_nan=False, examples=[3.0])
    duration_s: float | None = Field(None, ge=5.0, le=600.0, allow_inf_nan=False, examples=[60.0])
    validation_chirp_f1_hz: float | None = Field(None, gt=0.0, le=40.0, allow_inf_nan=False)
    validation_amplitude_v: float | None = Field(None, gt=0.0, le=12.0, allow_inf_nan=False)
    validation_chirp_duration_s: float | None = Field(None, ge=0.0, le=600.0, allow_inf_nan=False)
    validation_rectangle_period_s: float | None = Field(None, gt=0.0, le=60.0, allow_inf_nan=False)
    validation_rectangle_duration_s: float | None = Field(
        None, ge=0.0, le=600.0, allow_inf_nan=False
    )
    centering_kp_v_per_rad: float | None = Field(None, ge=0.0, le=100.0, allow_inf_nan=False)


class IdentificationStarted(BaseModel):
    run_id: str
    state: str
    duration_s: float


class ApplyRequest(Body):
    method: Literal["adaptive", "lsq", "output-error"] | None = None


class RecordingStart(Body):
    name: str | None = Field(
        None, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$", examples=["step10"]
    )


class SimFaultBody(Body):
    """A fault injected into the simulated drive (tests, training); simulated rig only."""

    kind: Literal[
        "drop",
        "delay",
        "duplicate",
        "freeze_counter",
        "corrupt_checksum",
        "nan_value",
        "out_of_range",
        "bus_off",
        "error_passive",
        "drive_fault",
    ] = Field(examples=["nan_value"])
    frames: list[Literal["DriveMeasurement", "DriveStatus"]] = Field(
        default_factory=lambda: ["DriveMeasurement"],  # type: ignore[arg-type]  # a Literal list
        min_length=1,
    )
    count: json_int(1, 100000) | None = Field(  # type: ignore[valid-type]
        None, description="frames affected; null: until cleared"
    )
    delay_periods: json_int(1, 1000) = 5  # type: ignore[valid-type]


# ---------------------------------------------------------------------- response views
class Fault(View):
    code: str = Field(examples=["SENSOR_STALE"])
    reason: str
    remedy: str
    time_s: float
    mode_before: str


class Timing(View):
    rate_hz: float
    ticks: int
    overruns: int
    missed_cycles: int
    lateness_p50_s: float
    lateness_p99_s: float
    lateness_max_s: float
    compute_p50_s: float
    compute_p99_s: float
    compute_max_s: float
    window_ticks: int


class ObserverConfigView(View):
    kind: str
    settling_time_s: float
    overshoot: float
    explicit_poles: list[Pole] | None


class PidGains(View):
    kp: float
    ki: float
    kd: float
    derivative_filter_s: float
    output_limit_v: float


class Provenance(View):
    source: str = Field(examples=["table1"])
    run_id: str | None
    method: str | None
    applied_at: str


class Parameters(View):
    """The applied handlebar parameters (paper Table 1 or an identification) and rig constants."""

    inertia_kg_m2: float
    viscous_nm_s_per_rad: float
    coulomb_nm: float  # β_s; the mean of the two below when friction is by direction
    coulomb_pos_nm: float  # f₊ (issue 13): dry friction turning positive
    coulomb_neg_nm: float  # f₋: turning negative
    delay_s: float  # the identified command→measurement delay, designed into the estimators
    provenance: Provenance
    beta_eq_nm_s_per_rad: float
    rig: dict[str, float]


class IdentificationProgress(View):
    run_id: str
    progress: float | None


class Recording(View):
    recording_id: str
    started_at: str
    active: bool
    rows: int
    first_seq: int | None
    last_seq: int | None
    gaps: int
    reason: str


class Status(View):
    mode: Literal["IDLE", "RUN", "IDENTIFY", "FAULT", "ESTOP"]
    fault: Fault | None
    fault_history: list[Fault]
    speed_m_s: float
    vehicle: str = Field("sharp1971", description="the virtual bike: a name of GET /api/kinds")
    rig_kind: str
    rate_hz: float
    time_s: float
    seq: int
    timing: Timing
    observer: ObserverConfigView
    gains: PidGains
    parameters: Parameters
    identification: IdentificationProgress | None
    recording: Recording | None
    drive_state: str | None
    viser_url: str | None
    viser_port: int | None
    estop_url: str | None = Field(
        None, description="POST here to e-stop through the dedicated listener (own thread)"
    )
    version: str


def _sample_field(annotation: Any) -> Any:
    # JSON has no NaN: a non-finite float is sent as null
    return ((annotation | None) if annotation is float else annotation, ...)


TelemetrySampleView: type[BaseModel] = create_model(
    "TelemetrySample",
    __base__=View,
    __doc__="One control tick (field names are public: scripts read them by name).",
    **{
        name: _sample_field(annotation)
        for name, annotation in get_type_hints(TelemetrySample).items()
    },
)


class Telemetry(View):
    samples: list[TelemetrySampleView]  # type: ignore[valid-type]
    gap: int = Field(description="samples asked for that the ring no longer holds")
    head_seq: int
    oldest_seq: int


class Speed(View):
    speed_m_s: float


class Event(View):
    seq: int
    time_s: float = Field(description="control time, the plots' time axis [s]")
    wall_time_s: float = Field(description="Unix time [s]")
    kind: str = Field(examples=["fault"])
    text: str = Field(examples=["SENSOR_STALE: no new measurement for 26 periods (0.260 s)"])
    data: dict[str, Any] | None = None


class Events(View):
    events: list[Event]
    head_seq: int
    write_errors: int = Field(description="failed writes of events.jsonl (retried)")
    last_write_error: str | None


class SimFaultInjected(View):
    ok: bool = True
    injected: SimFaultBody


class IdentificationSummary(View):
    run_id: str
    state: str
    progress: float | None


class IdentificationList(View):
    runs: list[IdentificationSummary]


class IdentificationRun(View):
    run_id: str
    state: Literal["running", "analyzing", "done", "aborted", "failed"]
    progress: float | None
    started_at: str
    duration_s: float
    request: dict[str, Any]
    error: str | None
    result: dict[str, Any] | None
    recording_id: str | None
    applied: bool


class Applied(View):
    ok: bool = True
    parameters: Parameters


class ModelEigenvalue(View):
    real: float
    imag: float
    mode: str


class ModelZero(View):
    real: float
    imag: float


class ModelReport(View):
    """Named eigenvalues [1/s], torque→yaw zeros [1/s] and ψ̈(0⁺)/τ [rad/s²/(N m)]."""

    speed_m_s: float
    eigenvalues: list[ModelEigenvalue]
    yaw_zeros: list[ModelZero]
    yaw_initial_accel_per_nm: float


class RecordingList(View):
    recordings: list[Recording]
