"""Request and response bodies. Units in field names; examples feed the OpenAPI page."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ErrorBody(BaseModel):
    code: str = Field(examples=["not_idle"])
    message: str = Field(examples=["arm needs IDLE, the console is in FAULT"])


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
    kind: Literal["luenberger", "kalman"] | None = None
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
    profile: Literal["hands_off", "step", "sine", "ramp", "blocked"] = Field(examples=["step"])
    torque_nm: float = Field(0.0, ge=-50.0, le=50.0, allow_inf_nan=False, examples=[10.0])
    start_s: float = Field(0.0, ge=0.0, allow_inf_nan=False)
    frequency_hz: float = Field(0.5, gt=0.0, le=20.0, allow_inf_nan=False)
    ramp_rate_nm_per_s: float = Field(5.0, gt=0.0, le=1000.0, allow_inf_nan=False)
    # The simulated hand must stay resolvable by the simulator's 0.25 ms internal step.
    stiffness_nm_per_rad: float = Field(300.0, ge=0.0, le=5000.0, allow_inf_nan=False)
    damping_nm_s_per_rad: float = Field(3.0, ge=0.0, le=50.0, allow_inf_nan=False)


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
        default_factory=lambda: ["DriveMeasurement"]  # type: ignore[arg-type]  # a Literal list
    )
    count: int | None = Field(
        None, ge=1, le=100000, description="frames affected; null: until cleared"
    )
    delay_periods: int = Field(5, ge=1, le=1000)
