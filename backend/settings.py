"""Service configuration: `config/countersteer.toml`, overridden by COUNTERSTEER_* variables."""

from __future__ import annotations

import os
from pathlib import Path

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
)
from pydantic_settings import SettingsError as PydanticSettingsError

from backend.paths import config_dir


def _one_of(kind: str, name: str, names: tuple[str, ...]) -> str:
    """``name`` if registered, else the error listing the registered names."""
    if name not in names:
        quoted = [repr(n) for n in names]
        known = ", ".join(quoted[:-1]) + " or " + quoted[-1] if len(quoted) > 1 else quoted[0]
        raise ValueError(f"unknown {kind} {name!r}: input should be {known}")
    return name


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class LoopSettings(_Section):
    rate_hz: float = Field(100.0, gt=0.0, le=2000.0)
    switch_interval_s: float = Field(0.0005, gt=0.0, le=0.1)
    # SCHED_FIFO for the loop thread (refused without CAP_SYS_NICE: logged, normal priority)
    realtime_priority: int = Field(50, ge=0, le=99)
    telemetry_ring_size: int = Field(30000, ge=100, le=10_000_000)


CanOptionValue = str | int | float | bool


class RigSettings(_Section):
    kind: str = "simulated"  # a name of backend.rig.registry.RIGS
    can_interface: str = "virtual"
    can_channel: str = "countersteer"
    can_bitrate: int = Field(500000, gt=0)
    # passed to can.Bus, checked against what the interface accepts (backend/rig/bus_options.py)
    can_options: dict[str, CanOptionValue] = {}
    stale_after_periods: int = Field(3, ge=1, le=100)
    simulated_stale_after_periods: int = Field(25, ge=1, le=100)
    sim_drive_watchdog_periods: int = Field(25, ge=1, le=100)
    status_stale_after_periods: int = Field(3, ge=1, le=100)  # DriveStatus periods (100 ms)
    traffic_log: Path | None = None  # raw CAN traffic: .log (candump), .blf or .asc
    traffic_log_max_bytes: int = Field(50_000_000, ge=4096)  # rotated beyond this size

    @field_validator("kind")
    @classmethod
    def _known_kind(cls, kind: str) -> str:
        from backend.rig.registry import RIGS

        if kind not in RIGS:
            names = [repr(n) for n in RIGS.names()]
            known = ", ".join(names[:-1]) + " or " + names[-1] if len(names) > 1 else names[0]
            raise ValueError(f"unknown rig {kind!r}: input should be {known}")
        return kind

    @field_validator("traffic_log")
    @classmethod
    def _log_suffix(cls, path: Path | None) -> Path | None:
        if path is not None and path.suffix.lower() not in (".log", ".blf", ".asc"):
            raise ValueError("traffic_log must end in .log (candump), .blf or .asc")
        return path

    @property
    def stale_periods(self) -> int:
        """The sensor watchdog in force for this rig kind."""
        return (
            self.stale_after_periods if self.kind == "can" else self.simulated_stale_after_periods
        )


class BikeSettings(_Section):
    vehicle: str = "sharp1971"  # a name of core.vehicle.VEHICLES
    speed_m_s: float = Field(20.0, gt=0.0)
    min_speed_m_s: float = Field(2.0, gt=0.0)
    max_speed_m_s: float = Field(60.0, gt=0.0)
    roll_limit_rad: float = Field(1.0, gt=0.0, le=1.5)

    @field_validator("vehicle")
    @classmethod
    def _known_vehicle(cls, vehicle: str) -> str:
        from core.vehicle import VEHICLES

        return _one_of("vehicle", vehicle, VEHICLES.names())

    @model_validator(mode="after")
    def _range(self) -> BikeSettings:
        if not self.min_speed_m_s <= self.speed_m_s <= self.max_speed_m_s:
            raise ValueError("speed_m_s must lie within [min_speed_m_s, max_speed_m_s]")
        return self


class PidSettings(_Section):
    kp: float = Field(100.0, ge=0.0)
    ki: float = Field(200.0, ge=0.0)
    kd: float = Field(0.5, ge=0.0)
    derivative_filter_s: float = Field(0.005, gt=0.0)
    output_limit_v: float = Field(24.0, gt=0.0)


class ControllerSettings(_Section):
    """[controller]: which position controller drives the bar (core.controllers) and the
    transparency controller's tuning (core.transparency, docs/haptic.md)."""

    kind: str = "paper"  # a controller of core.controllers.CONTROLLERS

    @field_validator("kind")
    @classmethod
    def _known_kind(cls, kind: str) -> str:
        from core.controllers import CONTROLLERS  # read when validated: settings stay light

        return _one_of("controller", kind, CONTROLLERS.names())

    tracking_time_constant_s: float = Field(0.005, ge=0.0, le=1.0)
    dob_bandwidth_hz: float = Field(8.0, gt=0.0, le=50.0)
    dob_order: int = Field(2, ge=1, le=2)
    output_limit_v: float = Field(24.0, gt=0.0)
    horizon_samples: int = Field(1, ge=1, le=10)
    velocity_feedback: float = Field(1.0, ge=0.0, le=3.0)
    command_smoothing: float = Field(0.0, ge=0.0, lt=1.0)
    # every block (torque estimators too) designed for the identified delay + this margin
    delay_margin_s: float = Field(0.0, ge=0.0, le=0.05)


class ObserverSettings(_Section):
    kind: str = "luenberger"  # an observer of core.estimators.ESTIMATORS

    @field_validator("kind")
    @classmethod
    def _known_kind(cls, kind: str) -> str:
        from core.estimators import OBSERVER_KINDS  # read when validated: settings stay light

        return _one_of("observer", kind, OBSERVER_KINDS)

    settling_time_s: float = Field(0.2, gt=0.0)
    overshoot: float = Field(0.05, gt=0.0, lt=1.0)
    torque_random_walk_nm_per_sqrt_s: float = Field(2.0, gt=0.0)


class DirectSettings(_Section):
    derivative_cutoff_hz: float = Field(5.0, gt=0.0)


class SafetySettings(_Section):
    voltage_limit_v: float = Field(24.0, gt=0.0)
    slew_rate_v_per_s: float = Field(2400.0, gt=0.0)
    current_trip_a: float = Field(22.0, gt=0.0)
    steer_soft_limit_rad: float = Field(0.6, gt=0.0)
    steer_trip_rad: float = Field(0.8, gt=0.0)
    steer_velocity_trip_rad_s: float = Field(12.0, gt=0.0)
    arm_blend_s: float = Field(1.0, ge=0.0)
    operator_timeout_s: float = Field(0.5, gt=0.0, le=60.0)
    # the live check of the identified delay (core/delay_check.py): a rig later or earlier
    # by a whole sample than the loop holds is a DELAY_MISMATCH fault (docs/haptic.md)
    delay_check: bool = True

    @model_validator(mode="after")
    def _limits(self) -> SafetySettings:
        if self.steer_soft_limit_rad >= self.steer_trip_rad:
            raise ValueError("steer_soft_limit_rad must be below steer_trip_rad")
        return self


class IdentificationSettings(_Section):
    f0_hz: float = Field(0.1, gt=0.0)
    f1_hz: float = Field(2.0, gt=0.0)
    amplitude_v: float = Field(3.0, gt=0.0)
    duration_s: float = Field(60.0, gt=0.0)
    validation_chirp_f1_hz: float = Field(4.0, gt=0.0)
    validation_amplitude_v: float = Field(1.0, gt=0.0)
    validation_chirp_duration_s: float = Field(20.0, ge=0.0)
    validation_rectangle_period_s: float = Field(4.0, gt=0.0)
    validation_rectangle_duration_s: float = Field(12.0, ge=0.0)
    centering_kp_v_per_rad: float = Field(4.0, ge=0.0)

    @model_validator(mode="after")
    def _sweeps_upward(self) -> IdentificationSettings:
        if not (self.f1_hz > self.f0_hz and self.validation_chirp_f1_hz > self.f0_hz):
            raise ValueError("the chirps sweep upward: f1_hz and validation_chirp_f1_hz > f0_hz")
        return self


class ServerSettings(_Section):
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    viser_port: int = Field(8080, ge=0, le=65535)
    token: str | None = None
    cors_origins: list[str] = []
    # -- safety of the web side (docs: README "Safety")
    allowed_hosts: list[str] = []  # Host names served besides the bound host and loopback
    estop_port: int = Field(0, ge=0, le=65535)  # dedicated e-stop listener; 0: any free port
    max_body_bytes: int = Field(65536, ge=1024, le=16 * 1024 * 1024)
    max_connections: int = Field(1024, ge=8)  # lowered to fit RLIMIT_NOFILE at start
    max_stream_clients: int = Field(64, ge=1)
    header_timeout_s: float = Field(5.0, gt=0.0, le=300.0)  # request line + headers
    body_timeout_s: float = Field(5.0, gt=0.0, le=300.0)  # the whole body
    shutdown_timeout_s: float = Field(1.0, ge=0.0, le=2.0)  # graceful HTTP close (exit ≤ 3 s)


class PathSettings(_Section):
    data_dir: Path = Path("data")


class Settings(BaseSettings):
    """All service settings. Sections mirror ``config/countersteer.toml``."""

    model_config = SettingsConfigDict(
        env_prefix="COUNTERSTEER_",
        env_nested_delimiter="__",
        extra="forbid",
        frozen=True,
    )

    loop: LoopSettings = LoopSettings()
    rig: RigSettings = RigSettings()
    bike: BikeSettings = BikeSettings()
    pid: PidSettings = PidSettings()
    controller: ControllerSettings = ControllerSettings()
    observer: ObserverSettings = ObserverSettings()
    direct: DirectSettings = DirectSettings()
    safety: SafetySettings = SafetySettings()
    identification: IdentificationSettings = IdentificationSettings()
    server: ServerSettings = ServerSettings()
    paths: PathSettings = PathSettings()

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        # Precedence: explicit arguments, then environment, then the TOML file.
        sources: list[PydanticBaseSettingsSource] = [init_settings, env_settings]
        if settings_cls.model_config.get("toml_file"):
            sources.append(TomlConfigSettingsSource(settings_cls))
        return tuple(sources)


class SettingsError(Exception):
    """Invalid configuration: the message names the file or variable and the field."""


# COUNTERSTEER_* variables that are not settings fields (paths, test switches, the image).
_OTHER_VARIABLES = {
    "COUNTERSTEER_CONFIG_DIR",
    "COUNTERSTEER_VENV",
    "COUNTERSTEER_TOKEN",
    "COUNTERSTEER_REQUIRE_BROWSER",
    "COUNTERSTEER_BROWSER_TEST_URL",
    "COUNTERSTEER_CAN_CHANNEL",
    "COUNTERSTEER_CAN_INTERFACE",
    "COUNTERSTEER_CAN_REAL_DRIVE",
}


def _check_variable_names(environ: dict[str, str]) -> None:
    """A misspelt variable must not be ignored silently (COUNTERSTEER_RIG_KIND=can would
    otherwise start the simulated rig)."""
    sections = Settings.model_fields
    for name in sorted(environ):
        if not name.startswith("COUNTERSTEER_") or name in _OTHER_VARIABLES:
            continue
        rest = name.removeprefix("COUNTERSTEER_").lower()
        section, sep, key = rest.partition("__")
        model = sections.get(section)
        fields = model.annotation.model_fields if model is not None else {}  # type: ignore[union-attr]
        key, _, sub = key.partition("__")  # a key of a table setting: RIG__CAN_OPTIONS__HOST
        ok = bool(sep) and key in fields and (not sub or _is_table(fields[key].annotation))
        if not ok:
            field = f"{section}.{key}" if sep else rest
            raise SettingsError(
                f"{field}: no such setting (${name}; expected COUNTERSTEER_<SECTION>__<KEY>, e.g. "
                "COUNTERSTEER_RIG__KIND; sections: " + ", ".join(sections) + ")"
            )


def _is_table(annotation: object) -> bool:
    return getattr(annotation, "__origin__", None) is dict


def default_settings_file() -> Path:
    return config_dir() / "countersteer.toml"


def load_settings(path: str | Path | None = None, **overrides: object) -> Settings:
    """Load settings from ``path`` (default ``config/countersteer.toml``) and the environment.

    Raises :class:`SettingsError` with one line per bad field, naming its source.
    """
    import tomllib

    file = Path(path) if path is not None else default_settings_file()
    if not file.is_file():
        raise SettingsError(f"{file}: configuration file not found")
    try:
        tomllib.loads(file.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SettingsError(f"{file}: not valid TOML: {exc}") from None
    _check_variable_names(dict(os.environ))
    bound = type(
        "FileSettings", (Settings,), {"model_config": {**Settings.model_config, "toml_file": file}}
    )
    try:
        return bound(**overrides)
    except PydanticSettingsError as exc:  # e.g. a list variable that is not JSON
        raise SettingsError(
            f"invalid configuration: {exc} (list and object values of COUNTERSTEER_* variables "
            """must be JSON, e.g. COUNTERSTEER_SERVER__CORS_ORIGINS='["http://x"]')"""
        ) from None
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            field = ".".join(str(p) for p in err["loc"])
            env = "COUNTERSTEER_" + "__".join(str(p).upper() for p in err["loc"])
            lines.append(f"{field}: {err['msg']} (set in {file} or ${env})")
        raise SettingsError("invalid configuration: " + "; ".join(lines)) from None
