"""The public interchange files of the offline tools: ``RUN.csv`` and ``PARAMS.json``.

``RUN.csv`` (one run of a rig, logged or simulated)
    A header row, then one row per sample. Required columns::

        time_s      sample time [s], strictly increasing, uniform spacing
        voltage_v   motor voltage commanded at time_s and held until the next row [V]
        angle_rad   handlebar-side steer angle measured at time_s [rad]
        current_a   motor current measured at time_s [A]

    Any other column is kept as an extra (numeric if every cell parses as a number, text
    otherwise) and ignored by ``identify``. Cells of the required columns must be finite
    numbers. The sample spacing must agree with ``RIG.toml [sampling] rate_hz`` (when given)
    within :data:`RATE_TOLERANCE` on average, and every single interval must be within
    :data:`JITTER_TOLERANCE` of the nominal period.

``PARAMS.json`` (the result of ``countersteer identify``)
    See :func:`params_to_jsonable` for the layout. Reading is strict: unknown or missing keys
    are errors.

Every problem with an input file raises :class:`backend.inputerror.InputError` naming the
file, the line and the problem; nothing is returned half-read.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backend.inputerror import InputError
from backend.rigfile import RigConstants
from core.identification import IdentificationReport, MethodResult, MotorConstants, error_budget

REQUIRED_COLUMNS = ("time_s", "voltage_v", "angle_rad", "current_a")

# The mean sample spacing may differ from 1/rate_hz by this fraction: a wrong rate (a 200 Hz
# log declared 100 Hz) is off by 50 % or more, a PC clock by far less than 1 %.
RATE_TOLERANCE = 0.01
# Any single interval may differ from the nominal period by this fraction. The identification
# assumes uniform samples with the voltage held over each; logging jitter of a quarter period
# (2.5 ms at 100 Hz) still leaves that assumption good to a few per cent of one sample.
JITTER_TOLERANCE = 0.25


@dataclass(frozen=True, eq=False)
class RunData:
    """One run: uniformly sampled voltage (held), angle and current (sampled), SI units.

    ``voltage_v[k]`` is applied over ``[time_s[k], time_s[k+1])``; ``angle_rad[k]`` and
    ``current_a[k]`` are measured at ``time_s[k]``. ``extras`` holds every other column.
    """

    time_s: np.ndarray
    voltage_v: np.ndarray
    angle_rad: np.ndarray
    current_a: np.ndarray
    rate_hz: float
    extras: Mapping[str, np.ndarray] = field(default_factory=dict)
    source: str = "<memory>"

    def __post_init__(self) -> None:
        n = len(self.time_s)
        for name in ("voltage_v", "angle_rad", "current_a"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"RunData.{name} has {len(getattr(self, name))} samples, not {n}")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ValueError(f"RunData.rate_hz must be positive, got {self.rate_hz!r}")

    @property
    def dt(self) -> float:
        """Nominal sample time ``1/rate_hz`` [s]."""
        return 1.0 / self.rate_hz

    def __len__(self) -> int:
        return len(self.time_s)

    def columns(self) -> dict[str, np.ndarray]:
        """All columns, required first, ready for :func:`write_run_csv`."""
        out = {name: getattr(self, name) for name in REQUIRED_COLUMNS}
        out.update(self.extras)
        return out


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8-sig")  # a UTF-8 BOM (spreadsheets) is dropped
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except IsADirectoryError:
        raise InputError(path, "is a directory, not a file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read: {exc}") from None


def _rows(path: Path, text: str) -> Iterator[tuple[int, list[str]]]:
    """(line number, cells) of each non-blank CSV row."""
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        for row in reader:
            if not row or all(not cell.strip() for cell in row):
                continue  # a blank line (the usual trailing one included)
            yield reader.line_num, [cell.strip() for cell in row]
    except csv.Error as exc:
        raise InputError(path, f"not valid CSV: {exc}", reader.line_num) from None


def _parse_number(path: Path, line: int, column: str, cell: str) -> float:
    try:
        value = float(cell)
    except ValueError:
        shown = cell if cell else "(empty)"
        raise InputError(path, f"column '{column}': not a number: {shown!r}", line) from None
    if not math.isfinite(value):
        raise InputError(path, f"column '{column}': {cell!r} is not a finite number", line)
    return value


def read_run_csv(path: str | Path, rate_hz: float | None = None) -> RunData:
    """Read a RUN.csv strictly.

    Parameters
    ----------
    path : str or Path
    rate_hz : float, optional
        The rig's sampling rate (``RIG.toml [sampling] rate_hz``). When omitted, the rate is
        the mean rate of the file, and only the jitter is checked.

    Raises
    ------
    InputError
        Empty file, header only, missing or duplicate column, ragged row, non-numeric or
        non-finite cell, non-increasing time, wrong rate, jitter beyond tolerance.
    """
    path = Path(path)
    if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ValueError(f"rate_hz must be positive and finite, got {rate_hz!r}")
    text = _read_text(path)
    rows = _rows(path, text)
    try:
        header_line, header = next(rows)
    except StopIteration:
        raise InputError(path, "empty file: expected a header row", 1) from None
    for name in header:
        if not name:
            raise InputError(path, "header has an empty column name", header_line)
    duplicates = sorted({name for name in header if header.count(name) > 1})
    if duplicates:
        raise InputError(path, f"duplicate column(s) {', '.join(duplicates)}", header_line)
    missing = [name for name in REQUIRED_COLUMNS if name not in header]
    if missing:
        raise InputError(
            path,
            f"missing required column(s) {', '.join(missing)} "
            f"(required: {', '.join(REQUIRED_COLUMNS)})",
            header_line,
        )
    index = {name: header.index(name) for name in header}
    required: dict[str, list[float]] = {name: [] for name in REQUIRED_COLUMNS}
    extra_cells: dict[str, list[str]] = {name: [] for name in header if name not in required}
    lines: list[int] = []
    for line, cells in rows:
        if len(cells) != len(header):
            raise InputError(
                path, f"row has {len(cells)} cells, the header has {len(header)}", line
            )
        for name, values in required.items():
            values.append(_parse_number(path, line, name, cells[index[name]]))
        for name, texts in extra_cells.items():
            texts.append(cells[index[name]])
        lines.append(line)
    if not lines:
        raise InputError(path, "header only: no data rows", header_line)
    if len(lines) < 2:
        raise InputError(path, "only one data row: at least two samples are needed", lines[0])

    time_s = np.array(required["time_s"])
    rate = _check_time(path, time_s, lines, rate_hz)
    extras = {name: _extra_array(cells) for name, cells in extra_cells.items()}
    return RunData(
        time_s=time_s,
        voltage_v=np.array(required["voltage_v"]),
        angle_rad=np.array(required["angle_rad"]),
        current_a=np.array(required["current_a"]),
        rate_hz=rate,
        extras=extras,
        source=str(path),
    )


def _check_time(path: Path, time_s: np.ndarray, lines: list[int], rate_hz: float | None) -> float:
    """Check increasing, uniform time; return the rate to use [Hz]."""
    intervals = np.diff(time_s)
    bad = np.flatnonzero(intervals <= 0.0)
    if bad.size:
        k = int(bad[0]) + 1
        raise InputError(
            path,
            f"time_s must increase: {float(time_s[k])!r} follows {float(time_s[k - 1])!r}",
            lines[k],
        )
    mean_period = (time_s[-1] - time_s[0]) / (len(time_s) - 1)
    if rate_hz is not None:
        period = 1.0 / rate_hz
        if abs(mean_period - period) > RATE_TOLERANCE * period:
            raise InputError(
                path,
                f"wrong rate: mean sample spacing {mean_period * 1e3:.4g} ms "
                f"({1.0 / mean_period:.4g} Hz), but RIG.toml [sampling] rate_hz = {rate_hz:g} "
                f"expects {period * 1e3:.4g} ms (tolerance {RATE_TOLERANCE:.0%})",
                lines[-1],
            )
    else:
        period = mean_period
    deviation = np.abs(intervals - period)
    jittery = np.flatnonzero(deviation > JITTER_TOLERANCE * period)
    if jittery.size:
        k = int(jittery[0]) + 1
        raise InputError(
            path,
            f"sample interval {intervals[k - 1] * 1e3:.4g} ms differs from the period "
            f"{period * 1e3:.4g} ms by more than {JITTER_TOLERANCE:.0%} (jitter or a gap)",
            lines[k],
        )
    return float(rate_hz) if rate_hz is not None else float(1.0 / mean_period)


def _extra_array(cells: list[str]) -> np.ndarray:
    try:
        return np.array([float(cell) for cell in cells])
    except ValueError:
        return np.array(cells, dtype=str)


def _format_column(name: str, values: np.ndarray) -> list[str]:
    if values.dtype == bool:
        return ["1" if v else "0" for v in values.tolist()]
    if np.issubdtype(values.dtype, np.integer):
        return [str(v) for v in values.tolist()]
    if np.issubdtype(values.dtype, np.floating):
        return [repr(v) for v in values.tolist()]  # shortest text that round-trips exactly
    return [str(v) for v in values.tolist()]


def write_text_atomic(path: Path, text: str) -> None:
    """Write to a temporary file beside ``path``, then rename: never a partial file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_run_csv(
    path: str | Path, columns: Mapping[str, Any], order: Sequence[str] | None = None
) -> None:
    """Write a RUN.csv atomically.

    Parameters
    ----------
    path : str or Path
    columns : mapping of column name to 1-D array
        Must contain the required columns, all of one length; the required ones finite.
    order : sequence of str, optional
        Column order; default: the required columns, then the others in mapping order.

    Raises
    ------
    ValueError
        Missing required column, unequal lengths, non-finite required value, bad ``order``.
    """
    arrays = {name: np.asarray(values) for name, values in columns.items()}
    missing = [name for name in REQUIRED_COLUMNS if name not in arrays]
    if missing:
        raise ValueError(f"write_run_csv: missing required column(s) {', '.join(missing)}")
    if order is None:
        order = [*REQUIRED_COLUMNS, *(n for n in arrays if n not in REQUIRED_COLUMNS)]
    if sorted(order) != sorted(arrays):
        raise ValueError("write_run_csv: order must name every column exactly once")
    lengths = {name: arrays[name].shape for name in order}
    n = len(arrays["time_s"])
    for name, shape in lengths.items():
        if shape != (n,):
            raise ValueError(f"write_run_csv: column {name!r} has shape {shape}, expected ({n},)")
        if "," in name or not name.strip():
            raise ValueError(f"write_run_csv: bad column name {name!r}")
    for name in REQUIRED_COLUMNS:
        if not np.all(np.isfinite(arrays[name].astype(float))):
            raise ValueError(f"write_run_csv: column {name!r} has non-finite values")
    cells = [_format_column(name, arrays[name]) for name in order]
    body = "\n".join(",".join(row) for row in zip(*cells, strict=True))
    write_text_atomic(Path(path), ",".join(order) + "\n" + body + ("\n" if n else ""))


# --------------------------------------------------------------------------- PARAMS.json

PARAMS_FORMAT = "countersteer-params/1"
METHODS = ("adaptive", "lsq", "output-error")
MANUAL_METHOD = "manual"  # a hand-written file (values only)
VALUE_KEYS = ("inertia_kg_m2", "viscous_nm_s_per_rad", "coulomb_nm")
STD_KEYS = ("inertia_std_kg_m2", "viscous_std_nm_s_per_rad", "coulomb_std_nm")
# Added by issue 13 (optional on reading; old readers ignore nothing they did not know):
# dry friction by direction (coulomb_nm is their mean), the command→measurement delay.
EXTRA_VALUE_KEYS = ("coulomb_pos_nm", "coulomb_neg_nm", "delay_s")
EXTRA_STD_KEYS = ("coulomb_pos_std_nm", "coulomb_neg_std_nm", "delay_std_s")
FLAG_KEYS = (*VALUE_KEYS, *EXTRA_VALUE_KEYS)
REASONS_KEY = "not_well_determined_because"
_ESTIMATE_KEYS = (*VALUE_KEYS, *STD_KEYS, "well_determined", "fit")
_OPTIONAL_KEYS = (*EXTRA_VALUE_KEYS, *EXTRA_STD_KEYS, REASONS_KEY)
_TOP_KEYS = ("format", "method", *_ESTIMATE_KEYS)
# core.identification's parameter names → PARAMS.json value keys
_CORE_TO_KEY = {
    "J_eq": "inertia_kg_m2",
    "beta_eq_prime": "viscous_nm_s_per_rad",
    "beta_s": "coulomb_nm",
    "coulomb_pos": "coulomb_pos_nm",
    "coulomb_neg": "coulomb_neg_nm",
    "delay": "delay_s",
}


@dataclass(frozen=True)
class ParamsEstimate:
    """One method's identified ``[J_eq, β'_eq, β_s]`` (eq. 8) with 1-σ standard errors.

    ``viscous_nm_s_per_rad`` is ``β'_eq``: back-EMF damping included (eq. 7). A standard
    error is ``None`` when the method cannot give one (singular information). ``fit`` holds
    the method's fit figures (free-form JSON values).
    """

    inertia_kg_m2: float
    viscous_nm_s_per_rad: float
    coulomb_nm: float
    inertia_std_kg_m2: float | None
    viscous_std_nm_s_per_rad: float | None
    coulomb_std_nm: float | None
    well_determined: Mapping[str, bool]
    fit: Mapping[str, Any] = field(default_factory=dict)
    coulomb_pos_nm: float | None = None  # None: coulomb_nm (symmetric)
    coulomb_neg_nm: float | None = None
    delay_s: float = 0.0
    coulomb_pos_std_nm: float | None = None
    coulomb_neg_std_nm: float | None = None
    delay_std_s: float | None = None
    not_well_determined_because: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # one normal form: friction by direction defaults to the mean, missing flags are false
        if self.coulomb_pos_nm is None:
            object.__setattr__(self, "coulomb_pos_nm", float(self.coulomb_nm))
        if self.coulomb_neg_nm is None:
            object.__setattr__(self, "coulomb_neg_nm", float(self.coulomb_nm))
        flags = {key: bool(self.well_determined.get(key, False)) for key in FLAG_KEYS}
        object.__setattr__(self, "well_determined", flags)

    def plant_kwargs(self) -> dict[str, float]:
        """Keyword arguments of ``RigConstants.plant(...)``."""
        return {key: getattr(self, key) for key in VALUE_KEYS}

    def friction_nm(self) -> tuple[float, float]:
        """``(f₊, f₋)``: dry friction turning positive and negative [N m]."""
        pos = self.coulomb_nm if self.coulomb_pos_nm is None else self.coulomb_pos_nm
        neg = self.coulomb_nm if self.coulomb_neg_nm is None else self.coulomb_neg_nm
        return float(pos), float(neg)


@dataclass(frozen=True)
class ParamsFile:
    """A PARAMS.json: the chosen method's values, and every method's when run with ``all``."""

    method: str
    values: ParamsEstimate
    methods: Mapping[str, ParamsEstimate] = field(default_factory=dict)


def _finite_or_none(value: float | None) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return float(value)


def estimate_to_jsonable(est: ParamsEstimate) -> dict[str, Any]:
    out: dict[str, Any] = {key: float(getattr(est, key)) for key in VALUE_KEYS}
    out.update({key: _finite_or_none(getattr(est, key)) for key in STD_KEYS})
    pos, neg = est.friction_nm()
    out["coulomb_pos_nm"], out["coulomb_neg_nm"] = pos, neg
    out["delay_s"] = float(est.delay_s)
    out.update({key: _finite_or_none(getattr(est, key)) for key in EXTRA_STD_KEYS})
    out["well_determined"] = {key: bool(est.well_determined.get(key, False)) for key in FLAG_KEYS}
    out[REASONS_KEY] = {
        key: str(est.not_well_determined_because[key])
        for key in FLAG_KEYS
        if key in est.not_well_determined_because
    }
    out["fit"] = dict(est.fit)
    return out


def params_to_jsonable(params: ParamsFile) -> dict[str, Any]:
    """The PARAMS.json object.

    Layout::

        {"format": "countersteer-params/1",
         "method": "output-error",                 # whose values are at the top level
         "inertia_kg_m2": J_eq, "viscous_nm_s_per_rad": β'_eq, "coulomb_nm": β_s,
         "inertia_std_kg_m2": σ_J, "viscous_std_nm_s_per_rad": σ_β', "coulomb_std_nm": σ_βs,
         "well_determined": {"inertia_kg_m2": false, "viscous_nm_s_per_rad": true,
                             "coulomb_nm": true},
         "fit": {...},
         "adaptive": {same keys but format/method}, "lsq": {...}, "output-error": {...}}

    The per-method objects are present only for ``--method all``. Standard errors are
    ``null`` when unavailable.
    """
    out: dict[str, Any] = {"format": PARAMS_FORMAT, "method": params.method}
    out.update(estimate_to_jsonable(params.values))
    for name in METHODS:
        if name in params.methods:
            out[name] = estimate_to_jsonable(params.methods[name])
    return out


def _json_dumps(obj: Any) -> str:
    return json.dumps(obj, indent=2, allow_nan=False) + "\n"


def params_json_text(params: ParamsFile) -> str:
    """The exact text :func:`write_params_json` writes."""
    return _json_dumps(params_to_jsonable(params))


def write_params_json(path: str | Path, params: ParamsFile) -> None:
    """Write a PARAMS.json atomically."""
    write_text_atomic(Path(path), params_json_text(params))


def _json_line(text: str, key: str) -> int | None:
    needle = json.dumps(key)
    pos = text.find(needle)
    return text.count("\n", 0, pos) + 1 if pos >= 0 else None


def _estimate_from_json(
    path: Path,
    text: str,
    obj: Any,
    where: str,
    allowed: Sequence[str],
    required: Sequence[str] = _ESTIMATE_KEYS,
) -> ParamsEstimate:
    if not isinstance(obj, dict):
        raise InputError(path, f"{where} must be a JSON object", _json_line(text, where))
    unknown = [key for key in obj if key not in allowed]
    if unknown:
        raise InputError(
            path, f"unknown key {unknown[0]!r} in {where}", _json_line(text, unknown[0])
        )
    missing = [key for key in required if key not in obj]
    if missing:
        raise InputError(path, f"missing key {missing[0]!r} in {where}")

    def optional(key: str, *, positive: bool) -> float | None:
        return None if obj.get(key) is None else number(key, positive=positive)

    def number(key: str, *, positive: bool) -> float:
        value = obj.get(key)
        ok = (
            isinstance(value, int | float)
            and not isinstance(value, bool)
            and math.isfinite(value)
            and (value > 0.0 if positive else value >= 0.0)
        )
        nullable = key not in VALUE_KEYS
        if not ok:
            kind = "a positive" if positive else "a non-negative"
            extra = " or null" if nullable else ""
            raise InputError(
                path,
                f"{where}: {key} must be {kind} finite number{extra}, got {_plain(value)}",
                _json_line(text, key),
            )
        return float(value)  # type: ignore[arg-type]

    well = obj.get("well_determined", {})
    if (
        not isinstance(well, dict)
        or any(key not in FLAG_KEYS for key in well)
        or ("well_determined" in required and any(key not in well for key in VALUE_KEYS))
        or not all(isinstance(v, bool) for v in well.values())
    ):
        raise InputError(
            path,
            f"{where}: well_determined must map {', '.join(VALUE_KEYS)} (and optionally "
            f"{', '.join(EXTRA_VALUE_KEYS)}) to true/false",
            _json_line(text, "well_determined"),
        )
    fit = obj.get("fit", {})
    if not isinstance(fit, dict):
        raise InputError(path, f"{where}: fit must be a JSON object", _json_line(text, "fit"))
    reasons = obj.get(REASONS_KEY, {})
    if not isinstance(reasons, dict) or not all(
        key in FLAG_KEYS and isinstance(v, str) for key, v in reasons.items()
    ):
        raise InputError(
            path,
            f"{where}: {REASONS_KEY} must map parameter keys to text",
            _json_line(text, REASONS_KEY),
        )
    delay = optional("delay_s", positive=False)
    if delay is not None and delay > 0.1:
        raise InputError(
            path,
            f"{where}: delay_s must be at most 0.1 s, got {_plain(delay)}",
            _json_line(text, "delay_s"),
        )
    return ParamsEstimate(
        inertia_kg_m2=number("inertia_kg_m2", positive=True),
        viscous_nm_s_per_rad=number("viscous_nm_s_per_rad", positive=False),
        coulomb_nm=number("coulomb_nm", positive=False),
        inertia_std_kg_m2=optional("inertia_std_kg_m2", positive=False),
        viscous_std_nm_s_per_rad=optional("viscous_std_nm_s_per_rad", positive=False),
        coulomb_std_nm=optional("coulomb_std_nm", positive=False),
        well_determined={key: bool(well.get(key, False)) for key in FLAG_KEYS},
        fit=dict(fit),
        coulomb_pos_nm=optional("coulomb_pos_nm", positive=False),
        coulomb_neg_nm=optional("coulomb_neg_nm", positive=False),
        delay_s=delay if delay is not None else 0.0,
        coulomb_pos_std_nm=optional("coulomb_pos_std_nm", positive=False),
        coulomb_neg_std_nm=optional("coulomb_neg_std_nm", positive=False),
        delay_std_s=optional("delay_std_s", positive=False),
        not_well_determined_because=dict(reasons),
    )


def _plain(value: Any) -> str:
    """A value for a message: plain numbers (never ``np.float64(...)``), JSON otherwise."""
    if isinstance(value, bool) or value is None:
        return json.dumps(value)
    if isinstance(value, int | float | np.floating | np.integer):
        return f"{float(value):.6g}"
    return repr(value)


def read_params_json(path: str | Path) -> ParamsFile:
    """Read a PARAMS.json (see :func:`params_to_jsonable` for the layout).

    Strict about what is there (unknown keys, wrong types, non-physical values are errors),
    lenient about what a person leaves out: a hand-written file with just
    ``inertia_kg_m2``, ``viscous_nm_s_per_rad``, ``coulomb_nm`` (optionally
    ``coulomb_pos_nm``, ``coulomb_neg_nm``, ``delay_s``, the standard errors) is accepted,
    ``method`` then defaults to ``"manual"`` and ``format`` may be left out.
    """
    path = Path(path)
    text = _read_text(path)
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(path, f"not valid JSON: {exc.msg}", exc.lineno) from None
    if not isinstance(obj, dict):
        raise InputError(path, "must be a JSON object", 1)
    if "format" in obj and obj.get("format") != PARAMS_FORMAT:
        raise InputError(
            path,
            f"format must be {PARAMS_FORMAT!r}, got {obj.get('format')!r}",
            _json_line(text, "format"),
        )
    method = obj.get("method", MANUAL_METHOD)
    if method not in (*METHODS, MANUAL_METHOD):
        raise InputError(
            path,
            f"method must be one of {', '.join((*METHODS, MANUAL_METHOD))}, got {method!r}",
            _json_line(text, "method"),
        )
    # an identify-written file (it has a format) keeps its full layout; a hand-written one
    # needs only the three values
    written = "format" in obj and method != MANUAL_METHOD
    top = {key: value for key, value in obj.items() if key not in METHODS}
    values = _estimate_from_json(
        path,
        text,
        top,
        "the top level",
        (*_TOP_KEYS, *_OPTIONAL_KEYS),
        required=_ESTIMATE_KEYS if written else VALUE_KEYS,
    )
    methods = {
        name: _estimate_from_json(path, text, obj[name], name, (*_ESTIMATE_KEYS, *_OPTIONAL_KEYS))
        for name in METHODS
        if name in obj
    }
    return ParamsFile(method=method, values=values, methods=methods)


# ------------------------------------------------------- identification report → PARAMS.json


def motor_constants(rig: RigConstants) -> MotorConstants:
    """The identification's view of a RIG.toml."""
    return rig.motor


def _json_value(value: Any) -> Any:
    if isinstance(value, bool | int | str) or value is None:
        return value
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer | np.bool_):
        return value.item()
    return str(value)


def estimate_from_result(result: MethodResult) -> ParamsEstimate:
    """One method's :class:`core.identification.MethodResult` in PARAMS.json terms.

    ``fit`` gets the method's fit figures and, per parameter (keys with units), the
    self-check bias, the unconverged change and the error budget behind ``well_determined``.
    """
    std = [_finite_or_none(float(s)) for s in result.std]
    fit: dict[str, Any] = {key: _json_value(v) for key, v in result.fit.items()}
    for name, values in (
        ("self_check_bias", result.self_check_bias),
        ("unconverged", result.unconverged),
        ("error_budget", error_budget(result)),
    ):
        fit[name] = {key: _json_value(float(v)) for key, v in zip(VALUE_KEYS, values, strict=True)}
    fit["self_check_bias"]["asymmetry_nm"] = _json_value(float(result.extra_bias[0]))
    fit["self_check_bias"]["delay_s"] = _json_value(float(result.extra_bias[1]))
    pos_std, neg_std = result.coulomb_std_nm()
    flags = dict(zip(VALUE_KEYS, result.well_determined, strict=True))
    flags["coulomb_pos_nm"] = bool(result.extra_well_determined.get("coulomb_pos", False))
    flags["coulomb_neg_nm"] = bool(result.extra_well_determined.get("coulomb_neg", False))
    flags["delay_s"] = bool(result.extra_well_determined.get("delay", False))
    return ParamsEstimate(
        inertia_kg_m2=float(result.p[0]),
        viscous_nm_s_per_rad=float(result.p[1]),
        coulomb_nm=float(result.p[2]),
        inertia_std_kg_m2=std[0],
        viscous_std_nm_s_per_rad=std[1],
        coulomb_std_nm=std[2],
        well_determined=flags,
        fit=fit,
        coulomb_pos_nm=float(result.coulomb_pos_nm),
        coulomb_neg_nm=float(result.coulomb_neg_nm),
        delay_s=float(result.delay_s),
        coulomb_pos_std_nm=_finite_or_none(pos_std),
        coulomb_neg_std_nm=_finite_or_none(neg_std),
        delay_std_s=_finite_or_none(float(result.extra_std[1])),
        not_well_determined_because={
            _CORE_TO_KEY[name]: text for name, text in result.reasons.items()
        },
    )


def params_from_report(report: IdentificationReport, method: str = "all") -> ParamsFile:
    """PARAMS.json content: one method's values, or (``"all"``) the report's default method
    at the top level and every method under its name."""
    if method == "all":
        methods = {name: estimate_from_result(r) for name, r in report.results.items()}
        return ParamsFile(
            method=report.default_method, values=methods[report.default_method], methods=methods
        )
    if method not in report.results:
        raise ValueError(f"method {method!r} is not in the report ({', '.join(report.results)})")
    return ParamsFile(method=method, values=estimate_from_result(report.results[method]))
