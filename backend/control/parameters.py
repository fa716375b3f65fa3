"""The applied handlebar parameter set, with provenance, persisted so it survives restarts.

``<data_dir>/parameters.json`` holds the last applied set (written atomically: temp file, fsync,
rename, so a crash leaves the old or the new set, never half of one);
``parameters-history.jsonl`` keeps every set ever applied. A save is all or nothing: the
history line is appended (and cut back if the write fails or is short) before the rename, so a
full disk leaves both files as they were and raises ``OSError``.
"""

from __future__ import annotations

import errno
import json
import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from backend.errors import CountersteerError
from backend.rigfile import RigConstants, load_handlebar_toml
from core.handlebar import HandlebarParams


@dataclass(frozen=True)
class Provenance:
    source: str  # "table1" | "identification"
    run_id: str | None
    method: str | None
    applied_at: str


@dataclass(frozen=True)
class ParameterSet:
    inertia_kg_m2: float  # J_eq
    viscous_nm_s_per_rad: float  # β'_eq, back-EMF damping included (eq. 7)
    coulomb_nm: float  # β_s (the mean of f₊ and f₋ when friction is by direction)
    provenance: Provenance
    # Issue 13: dry friction by direction and the command→measurement delay, designed into the
    # live estimators as `countersteer estimate` does with PARAMS.json. None: β_s (symmetric).
    coulomb_pos_nm: float | None = None  # f₊, turning positive
    coulomb_neg_nm: float | None = None  # f₋, turning negative
    delay_s: float = 0.0

    def __post_init__(self) -> None:
        # one normal form, so a saved set reads back equal: unset friction by direction is β_s
        if self.coulomb_pos_nm is None:
            object.__setattr__(self, "coulomb_pos_nm", float(self.coulomb_nm))
        if self.coulomb_neg_nm is None:
            object.__setattr__(self, "coulomb_neg_nm", float(self.coulomb_nm))
        problem = parameter_problem(self)
        if problem is not None:
            raise ValueError(problem)

    def friction_nm(self) -> tuple[float, float]:
        """``(f₊, f₋)``: dry friction turning positive and negative [N m] (β_s when unset)."""
        pos = self.coulomb_nm if self.coulomb_pos_nm is None else self.coulomb_pos_nm
        neg = self.coulomb_nm if self.coulomb_neg_nm is None else self.coulomb_neg_nm
        return float(pos), float(neg)

    def plant(self, rig: RigConstants) -> HandlebarParams:
        return rig.plant(
            inertia_kg_m2=self.inertia_kg_m2,
            viscous_nm_s_per_rad=self.viscous_nm_s_per_rad,
            coulomb_nm=self.coulomb_nm,
        )

    def as_dict(self, rig: RigConstants | None = None) -> dict[str, Any]:
        out: dict[str, Any] = {
            "inertia_kg_m2": self.inertia_kg_m2,
            "viscous_nm_s_per_rad": self.viscous_nm_s_per_rad,
            "coulomb_nm": self.coulomb_nm,
            "coulomb_pos_nm": self.friction_nm()[0],
            "coulomb_neg_nm": self.friction_nm()[1],
            "delay_s": self.delay_s,
            "provenance": asdict(self.provenance),
        }
        if rig is not None:
            out["beta_eq_nm_s_per_rad"] = self.plant(rig).beta_eq
            out["rig"] = {
                "resistance_ohm": rig.resistance_ohm,
                "inductance_h": rig.inductance_h,
                "torque_constant_nm_per_a": rig.torque_constant_nm_per_a,
                "back_emf_v_s_per_rad": rig.back_emf_v_s_per_rad,
                "gear_ratio": rig.gear_ratio,
            }
        return out


MAX_DELAY_S = 0.1  # as PARAMS.json (backend.runio): a longer delay is not a rig's latency


def parameter_problem(p: ParameterSet) -> str | None:
    """Why ``p`` cannot be a handlebar's parameter set, or None (plain numbers in the text)."""
    pos, neg = p.friction_nm()
    values = {
        "inertia_kg_m2": p.inertia_kg_m2,
        "viscous_nm_s_per_rad": p.viscous_nm_s_per_rad,
        "coulomb_nm": p.coulomb_nm,
        "coulomb_pos_nm": pos,
        "coulomb_neg_nm": neg,
    }
    for key, value in values.items():
        if not (math.isfinite(value) and value > 0):
            return f"{key} must be positive and finite, got {value}"
    if not (math.isfinite(p.delay_s) and 0.0 <= p.delay_s <= MAX_DELAY_S):
        return f"delay_s must be between 0 and {MAX_DELAY_S:g} s, got {p.delay_s}"
    return None


def now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def table1() -> ParameterSet:
    hb = load_handlebar_toml()
    return ParameterSet(
        inertia_kg_m2=hb.inertia_kg_m2,
        viscous_nm_s_per_rad=hb.viscous_nm_s_per_rad,
        coulomb_nm=hb.coulomb_nm,
        provenance=Provenance(source="table1", run_id=None, method=None, applied_at=now_iso()),
    )


class ParameterStoreError(CountersteerError):
    """The saved parameter set cannot be read or written (the file named in the message)."""

    def __init__(self, message: str) -> None:
        super().__init__("parameter_store_error", message, 500)


def write_all(write: Callable[[int, bytes], int], fd: int, data: bytes) -> None:
    """Write every byte or raise ``OSError`` (a short write, e.g. a full disk, is ENOSPC)."""
    view = memoryview(data)
    while view:
        n = write(fd, view)
        if n <= 0:
            raise OSError(errno.ENOSPC, "short write: no space left on device")
        view = view[n:]


class ParameterStore:
    def __init__(self, data_dir: Path, write: Callable[[int, bytes], int] = os.write) -> None:
        self.path = Path(data_dir) / "parameters.json"
        self.history_path = Path(data_dir) / "parameters-history.jsonl"
        self._write = write  # injectable: tests fail it with ENOSPC and short writes

    def load(self) -> ParameterSet | None:
        """The last applied set, or None if none was ever applied. A corrupt file is an error."""
        if not self.path.exists():
            return None
        try:
            d = json.loads(self.path.read_text(encoding="utf-8"))
            keys = ["inertia_kg_m2", "viscous_nm_s_per_rad", "coulomb_nm"]
            # added by issue 13; a file saved before has none of them (symmetric, no delay)
            keys += [k for k in ("coulomb_pos_nm", "coulomb_neg_nm", "delay_s") if k in d]
            values: dict[str, Any] = {}
            for k in keys:
                try:
                    values[k] = float(d[k])
                except (TypeError, ValueError):
                    raise ValueError(f"{k} must be a number, got {d[k]!r}") from None
            prov = Provenance(**d["provenance"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ParameterStoreError(f"{self.path}: unreadable parameter set: {exc}") from None
        try:
            return ParameterSet(**values, provenance=prov)
        except ValueError as exc:
            raise ParameterStoreError(f"{self.path}: {exc}") from None

    def save(self, p: ParameterSet) -> None:
        """Make ``p`` the saved set, or raise ``OSError`` with both files unchanged."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".json.tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            try:
                write_all(self._write, fd, json.dumps(p.as_dict(), indent=2).encode())
                os.fsync(fd)
            finally:
                os.close(fd)
            self._append_history((json.dumps(p.as_dict()) + "\n").encode())
        except OSError:
            tmp.unlink(missing_ok=True)
            raise
        os.replace(tmp, self.path)

    def mark(self) -> tuple[bytes | None, int]:
        """What is saved now, for :meth:`undo` (a set saved but then not swapped in)."""
        current = self.path.read_bytes() if self.path.exists() else None
        size = self.history_path.stat().st_size if self.history_path.exists() else 0
        return current, size

    def undo(self, mark: tuple[bytes | None, int]) -> None:
        """Put both files back as :meth:`mark` saw them (the history cut back, not added to)."""
        current, size = mark
        if current is None:
            self.path.unlink(missing_ok=True)
        else:
            tmp = self.path.with_suffix(".json.tmp")
            tmp.write_bytes(current)
            os.replace(tmp, self.path)
        if self.history_path.exists():
            os.truncate(self.history_path, size)

    def _append_history(self, line: bytes) -> None:
        fd = os.open(self.history_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        try:
            size = os.fstat(fd).st_size
            try:
                write_all(self._write, fd, line)
                os.fsync(fd)
            except OSError:
                os.ftruncate(fd, size)  # never a torn line in the history
                raise
        finally:
            os.close(fd)
