"""Rig constants: the public ``RIG.toml`` format and the shipped ``config/handlebar.toml``.

``RIG.toml`` (README, "Offline tools") holds what the paper leaves out::

    [motor]
    resistance_ohm = ...            # R
    inductance_h = ...              # L
    torque_constant_nm_per_a = ...  # k_t, motor side
    back_emf_v_s_per_rad = ...      # k_e, motor side
    [transmission]
    gear_ratio = ...                # N_1
    [sampling]                      # optional
    rate_hz = ...

Every key is required except ``[sampling]``; unknown sections or keys are errors, so a typo
never silently falls back to a default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from backend.inputerror import InputError, line_of_key, read_toml
from backend.paths import config_dir
from core.handlebar import HandlebarParams, MotorConstants
from core.rider import BalanceWeights
from core.rig_sim import ANGLE_SENSORS, RigImperfections

_RIG_SCHEMA: dict[str, dict[str, bool]] = {  # section -> key -> required
    "motor": {
        "resistance_ohm": True,
        "inductance_h": True,
        "torque_constant_nm_per_a": True,
        "back_emf_v_s_per_rad": True,
    },
    "transmission": {"gear_ratio": True},
    "sampling": {"rate_hz": False},
}
_OPTIONAL_SECTIONS = {"sampling"}


@dataclass(frozen=True)
class RigConstants:
    """Motor and belt constants of one rig (SI), as read from a RIG.toml."""

    resistance_ohm: float
    inductance_h: float
    torque_constant_nm_per_a: float
    back_emf_v_s_per_rad: float
    gear_ratio: float
    rate_hz: float | None = None

    @property
    def motor(self) -> MotorConstants:
        """The same constants as the core record (RIG.toml keeps its file names)."""
        return MotorConstants(
            R=self.resistance_ohm,
            L=self.inductance_h,
            k_t=self.torque_constant_nm_per_a,
            k_e=self.back_emf_v_s_per_rad,
            N_1=self.gear_ratio,
        )

    def plant(
        self, *, inertia_kg_m2: float, viscous_nm_s_per_rad: float, coulomb_nm: float
    ) -> HandlebarParams:
        """The handlebar model from identified ``J_eq, β'_eq, β_s`` (eq. 8) and these constants."""
        return self.motor.plant([inertia_kg_m2, viscous_nm_s_per_rad, coulomb_nm])


def _positive(path: Path, text: str, section: str, key: str, value: object) -> float:
    line = line_of_key(text, key, section)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(path, f"[{section}] {key} must be a number, got {value!r}", line)
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise InputError(
            path, f"[{section}] {key} must be positive and finite, got {value!r}", line
        )
    return value


def load_rig_toml(path: str | Path) -> RigConstants:
    """Read a RIG.toml strictly; raise :class:`InputError` naming file, line and problem."""
    path = Path(path)
    text, data = read_toml(path)
    values: dict[str, float] = {}
    for section, content in data.items():
        if section not in _RIG_SCHEMA:
            raise InputError(path, f"unknown section [{section}]", line_of_key(text, "", section))
        if not isinstance(content, dict):
            raise InputError(path, f"{section} must be a [section]", line_of_key(text, section))
        for key, value in content.items():
            if key not in _RIG_SCHEMA[section]:
                raise InputError(
                    path, f"unknown key '{key}' in [{section}]", line_of_key(text, key, section)
                )
            values[key] = _positive(path, text, section, key, value)
    for section, keys in _RIG_SCHEMA.items():
        if section not in data and section not in _OPTIONAL_SECTIONS:
            raise InputError(path, f"missing section [{section}]")
        for key, required in keys.items():
            if required and key not in values:
                raise InputError(path, f"missing key '{key}' in [{section}]")
    return RigConstants(**values)


@dataclass(frozen=True)
class HandlebarConfig:
    """``config/handlebar.toml``: Table 1 and the simulated rig's sensor and drive constants."""

    inertia_kg_m2: float
    viscous_nm_s_per_rad: float
    coulomb_nm: float
    encoder_counts_per_rev: int
    current_noise_std_a: float
    current_resolution_a: float
    voltage_limit_v: float
    current_limit_a: float
    seed: int
    steering_lock_rad: float = math.inf  # [simulator] steering_lock_deg
    balancing_rider: BalanceWeights = field(default_factory=BalanceWeights)  # [balancing_rider]
    imperfections: RigImperfections | None = None  # [rig_imperfections]; None: ideal rig


# [rig_imperfections] of handlebar.toml: key -> kind ("float", "bool", "sensor"). Every key is
# optional (absent = the ideal rig's value); coulomb_pos_nm / coulomb_neg_nm absent = β_s.
IMPERFECTION_KEYS: dict[str, str] = {
    "measurement_latency_s": "float",
    "coulomb_pos_nm": "float",
    "coulomb_neg_nm": "float",
    "torque_offset_nm": "float",
    "current_offset_a": "float",
    "current_gain": "float",
    "angle_sensor": "sensor",
    "angle_noise_std_rad": "float",
    "angle_float32": "bool",
    "encoder_phase": "float",
}


def imperfections_from_mapping(
    values: dict[str, object], path: Path, text: str = "", section: str = "rig_imperfections"
) -> RigImperfections:
    """:class:`RigImperfections` from ``key = value`` pairs; any bad key or value is an
    :class:`InputError` naming the key (and its line when ``text`` is the file's)."""
    kwargs: dict[str, object] = {}
    for key, value in values.items():
        line = line_of_key(text, key, section) if text else None
        kind = IMPERFECTION_KEYS.get(key)
        if kind is None:
            raise InputError(
                path,
                f"unknown key '{key}' in [{section}] (known: {', '.join(IMPERFECTION_KEYS)})",
                line,
            )
        if kind == "bool":
            if not isinstance(value, bool):
                raise InputError(path, f"[{section}] {key} must be true or false", line)
        elif kind == "sensor":
            if value not in ANGLE_SENSORS:
                raise InputError(
                    path, f"[{section}] {key} must be one of {', '.join(ANGLE_SENSORS)}", line
                )
        elif isinstance(value, bool) or not isinstance(value, int | float):
            raise InputError(path, f"[{section}] {key} must be a number, got {value!r}", line)
        kwargs[key] = float(value) if kind == "float" else value
    try:
        return RigImperfections(**kwargs)  # type: ignore[arg-type]
    except ValueError as exc:
        raise InputError(path, f"[{section}] {exc}") from None


def load_handlebar_toml(path: str | Path | None = None) -> HandlebarConfig:
    """Read ``config/handlebar.toml`` (or ``path``); every key is required."""
    path = Path(path) if path is not None else config_dir() / "handlebar.toml"
    text, data = read_toml(path)
    try:
        t1, sim = data["table1"], data["simulator"]
        return HandlebarConfig(
            inertia_kg_m2=_positive(path, text, "table1", "inertia_kg_m2", t1["inertia_kg_m2"]),
            viscous_nm_s_per_rad=_positive(
                path, text, "table1", "viscous_nm_s_per_rad", t1["viscous_nm_s_per_rad"]
            ),
            coulomb_nm=_positive(path, text, "table1", "coulomb_nm", t1["coulomb_nm"]),
            encoder_counts_per_rev=int(
                _positive(
                    path, text, "simulator", "encoder_counts_per_rev", sim["encoder_counts_per_rev"]
                )
            ),
            current_noise_std_a=float(sim["current_noise_std_a"]),
            current_resolution_a=_positive(
                path, text, "simulator", "current_resolution_a", sim["current_resolution_a"]
            ),
            voltage_limit_v=_positive(
                path, text, "simulator", "voltage_limit_v", sim["voltage_limit_v"]
            ),
            current_limit_a=_positive(
                path, text, "simulator", "current_limit_a", sim["current_limit_a"]
            ),
            seed=int(sim["seed"]),
            steering_lock_rad=math.radians(
                _positive(path, text, "simulator", "steering_lock_deg", sim["steering_lock_deg"])
            ),
            balancing_rider=_balance_weights(path, text, data.get("balancing_rider", {})),
            imperfections=imperfections_from_mapping(
                dict(data.get("rig_imperfections", {})), path, text
            ),
        )
    except KeyError as exc:
        raise InputError(path, f"missing key {exc.args[0]!r}") from None


def _balance_weights(path: Path, text: str, table: dict[str, Any]) -> BalanceWeights:
    """``[balancing_rider]``: every key optional (BalanceWeights' documented defaults)."""
    known = {f.name for f in fields(BalanceWeights)}
    unknown = sorted(set(table) - known)
    if unknown:
        raise InputError(path, f"[balancing_rider]: unknown key {unknown[0]!r}")
    return BalanceWeights(
        **{k: _positive(path, text, "balancing_rider", k, v) for k, v in table.items()}
    )


def default_rig_constants() -> RigConstants:
    """The shipped ``config/rig.toml``."""
    return load_rig_toml(config_dir() / "rig.toml")


def default_plant() -> HandlebarParams:
    """Table 1 with the shipped rig constants: the set applied before any identification."""
    rig = default_rig_constants()
    hb = load_handlebar_toml()
    return rig.plant(
        inertia_kg_m2=hb.inertia_kg_m2,
        viscous_nm_s_per_rad=hb.viscous_nm_s_per_rad,
        coulomb_nm=hb.coulomb_nm,
    )
