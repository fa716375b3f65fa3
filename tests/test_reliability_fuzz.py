"""Fuzz the HTTP API from its own OpenAPI schema: no 5xx, and a rejected request changes nothing.

Two fuzzers, one oracle:

* :class:`SchemaFuzzer` (always runs): a seeded generator that reads ``/openapi.json`` and
  builds, for every operation, valid requests and targeted violations (each bound just past its
  limit, wrong JSON types, NaN/Infinity tokens, missing required and unknown fields, malformed
  and deeply nested bodies, wrong or missing tokens). It runs in every console mode (IDLE, RUN,
  IDENTIFY, FAULT with its cause held, ESTOP).
* schemathesis (only when installed; it is not a project dependency): its positive and
  negative generation against the same app, same checks.

The oracle for every request: the status is not 5xx; a violation marked ``must_reject`` is
refused with 4xx; every 4xx body follows the contract (``code`` and ``message``); and a 4xx
leaves the console exactly as it was: ``/api/status`` (less its clocks), ``/api/gains``,
``/api/observer``, ``/api/parameters``, the recordings and identification runs, the virtual
rider and the injected faults, all compared before and after.

The console runs in lockstep (no loop thread): between requests nothing moves, so any change
seen across a refused request was made by that request. Known defects are listed in
``KNOWN_DEFECTS`` with a strict-xfail test each that reproduces it; the fuzz tolerates exactly
those signatures and nothing else, and the xfail turns into a failure once the defect is fixed.
"""

from __future__ import annotations

import json
import math
import random
import re
import string
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any
from urllib.parse import quote

import pytest
from fastapi.testclient import TestClient

from backend.api import create_app
from backend.console import Console, ConsoleError
from backend.settings import load_settings
from core.rider import RiderProfile

TOKEN = "fuzz-token"
SEED = 20100901  # fixed: a failure reproduces
CASES_PER_MODE = 100
MODES = ("IDLE", "RUN", "IDENTIFY", "FAULT", "ESTOP")
# clocks, the drive's report and the operator lease (renewed every tick by the harness)
VOLATILE_STATUS = ("time_s", "seq", "timing", "drive_state", "operator")
LATENCY_BUDGET_S = 2.0  # no operator request may hold the server longer (shared CI included)
RUN_REARM_TICKS = 300  # re-arm before the hands-off virtual bike could drift to its roll limit


# ---------------------------------------------------------------------- known defects
@dataclass(frozen=True)
class Defect:
    """A reproduced defect the fuzz tolerates by its exact signature (see the xfail tests)."""

    method: str
    path: str
    signature: str  # exception type name, or "status:<code>" for a contract deviation
    where: str  # what fails, for the report


# Found by this fuzz and fixed (commit 170cbdd): a huge gain overflowing the stability analysis
# (500), subnormal and tiny /api/model speeds (500, and 2 s of CPU), FastAPI's own 400/404
# off the error contract, a refused identification start switching the rider, a rider
# damping the simulator cannot step. Each has a regression test below. Add a defect here
# only together with a strict-xfail test that reproduces it.
KNOWN_DEFECTS: tuple[Defect, ...] = ()


def known_defect(method: str, path_template: str, signature: str) -> Defect | None:
    for d in KNOWN_DEFECTS:
        if (
            d.signature == signature
            and d.method in ("*", method)
            and d.path in ("*", path_template)
        ):
            return d
    return None


# ---------------------------------------------------------------------- the generator
@dataclass
class Case:
    method: str
    template: str  # the OpenAPI path, e.g. /api/identification/{run_id}
    path: str
    query: dict[str, str] = field(default_factory=dict)
    body: bytes | None = None
    content_type: str | None = "application/json"
    auth: str = "ok"  # ok | none | wrong
    must_reject: bool = False
    label: str = "valid"

    def describe(self) -> str:
        q = "&".join(f"{k}={v}" for k, v in self.query.items())
        body = (self.body or b"")[:200]
        return f"{self.method} {self.path}{'?' + q if q else ''} [{self.label}] body={body!r}"


@dataclass(frozen=True)
class Mutation:
    value: Any
    must_reject: bool
    label: str


_NUM_EXTREMES = (0.0, 1.0, -1.0, 5e-324, 1e-300, 0.5, 1e300, -1e300, 1.7976931348623157e308)
_INT_EXTREMES = (0, 1, -1, 2**31, 2**53, 2**63, -(2**63), 10**30)
_WEIRD_STRINGS = ("", " ", "x", "θ_h", "../../etc/passwd", "%00", "null", "a" * 300, "\u202e")


class SchemaFuzzer:
    """Valid values and targeted violations from an OpenAPI 3.1 document (the subset FastAPI
    emits: $ref, anyOf, enum, numeric bounds, pattern, arrays, objects with required and
    additionalProperties)."""

    def __init__(self, spec: dict[str, Any], rng: random.Random) -> None:
        self.spec = spec
        self.rng = rng

    def resolve(self, s: dict[str, Any]) -> dict[str, Any]:
        while "$ref" in s:
            node: Any = self.spec
            for part in s["$ref"].lstrip("#/").split("/"):
                node = node[part]
            s = node
        return s

    def operations(self) -> list[tuple[str, str, dict[str, Any]]]:
        ops = []
        for path, item in self.spec["paths"].items():
            for method, op in item.items():
                ops.append((method.upper(), path, op))
        return ops

    # ---- numbers
    @staticmethod
    def _bounds(s: dict[str, Any]) -> tuple[float | None, bool, float | None, bool]:
        lo, lo_x = s.get("minimum"), False
        if "exclusiveMinimum" in s:
            lo, lo_x = s["exclusiveMinimum"], True
        hi, hi_x = s.get("maximum"), False
        if "exclusiveMaximum" in s:
            hi, hi_x = s["exclusiveMaximum"], True
        return lo, lo_x, hi, hi_x

    def _in_bounds(self, s: dict[str, Any], v: float) -> bool:
        lo, lo_x, hi, hi_x = self._bounds(s)
        if lo is not None and (v < lo or (lo_x and v == lo)):
            return False
        return not (hi is not None and (v > hi or (hi_x and v == hi)))

    def valid_number(self, s: dict[str, Any]) -> float | int:
        integer = s.get("type") == "integer"
        lo, lo_x, hi, hi_x = self._bounds(s)
        cands: list[float] = []
        if lo is not None:
            cands.append((lo + 1 if lo_x else lo) if integer else math.nextafter(lo, math.inf))
            if not lo_x:
                cands.append(lo)
        if hi is not None:
            cands.append((hi - 1 if hi_x else hi) if integer else math.nextafter(hi, -math.inf))
        cands += _INT_EXTREMES if integer else _NUM_EXTREMES
        a = lo if lo is not None else -1e6
        b = hi if hi is not None else 1e6
        cands.append(self.rng.randint(int(a), int(b)) if integer else self.rng.uniform(a, b))
        ok = [c for c in cands if self._in_bounds(s, c)]
        v = self.rng.choice(ok)
        return int(v) if integer else float(v)

    def invalid_number(self, s: dict[str, Any]) -> list[Mutation]:
        integer = s.get("type") == "integer"
        lo, lo_x, hi, hi_x = self._bounds(s)
        out = [
            Mutation("abc", True, "string for a number"),
            Mutation([], True, "array for a number"),
            Mutation({}, True, "object for a number"),
            Mutation(math.nan, True, "NaN"),
            Mutation(math.inf, True, "Infinity"),
            Mutation(-math.inf, True, "-Infinity"),
            Mutation("1", False, "numeric string (lax coercion may accept it)"),
            Mutation(True, False, "boolean for a number"),
        ]
        if integer:
            out.append(Mutation(1.5, True, "fraction for an integer"))
        if lo is not None:
            below = lo if lo_x else (lo - 1 if integer else math.nextafter(lo, -math.inf))
            out.append(Mutation(below, True, f"just below the minimum {lo}"))
            out.append(Mutation(lo - 1e6, True, "far below the minimum"))
        if hi is not None:
            above = hi if hi_x else (hi + 1 if integer else math.nextafter(hi, math.inf))
            out.append(Mutation(above, True, f"just above the maximum {hi}"))
            out.append(Mutation(1e308 if not integer else 10**30, True, "far above the maximum"))
        return out

    # ---- strings
    def valid_string(self, s: dict[str, Any]) -> str:
        if "enum" in s:
            return self.rng.choice(s["enum"])
        pattern = s.get("pattern")
        if pattern:
            alphabet = string.ascii_letters + string.digits + "_.-"
            for _ in range(200):
                cand = "".join(self.rng.choices(alphabet, k=self.rng.randint(1, 64)))
                if re.search(pattern, cand):
                    return cand
            return s.get("examples", ["x"])[0]
        return self.rng.choice(_WEIRD_STRINGS)

    def invalid_string(self, s: dict[str, Any]) -> list[Mutation]:
        out = [
            Mutation(1, True, "number for a string"),
            Mutation([], True, "array for a string"),
            Mutation({}, True, "object for a string"),
        ]
        if "enum" in s:
            out += [
                Mutation("nope", True, "not in the enum"),
                Mutation(s["enum"][0].upper() + "X", True, "enum lookalike"),
                Mutation("", True, "empty for an enum"),
            ]
        if s.get("pattern"):
            out += [
                Mutation(bad, True, f"does not match {s['pattern']}")
                for bad in ("", "-lead", "a" * 65, "a b", "../x", "é")
                if not re.search(s["pattern"], bad)
            ]
        return out

    # ---- any schema
    def valid(self, s: dict[str, Any], depth: int = 0) -> Any:
        s = self.resolve(s)
        if "anyOf" in s:
            return self.valid(self.rng.choice(s["anyOf"]), depth)
        if "enum" in s:
            return self.rng.choice(s["enum"])
        t = s.get("type")
        if t in ("number", "integer"):
            return self.valid_number(s)
        if t == "string":
            return self.valid_string(s)
        if t == "boolean":
            return self.rng.random() < 0.5
        if t == "null":
            return None
        if t == "array":
            n = self.rng.choice((0, 1, 2, 4, 5)) if depth < 3 else 0
            return [self.valid(s.get("items", {}), depth + 1) for _ in range(n)]
        if t == "object" or "properties" in s:
            props = s.get("properties", {})
            required = set(s.get("required", ()))
            out = {}
            for name, sub in props.items():
                if name in required or self.rng.random() < 0.5:
                    out[name] = self.valid(sub, depth + 1)
            return out
        return self.rng.choice((0, "x", None, [], {}))

    def invalid(self, s: dict[str, Any], depth: int = 0) -> list[Mutation]:
        """Violations of ``s``: each must be refused unless its flag says coercion may apply."""
        s = self.resolve(s)
        if "anyOf" in s:
            nullable = any(self.resolve(b).get("type") == "null" for b in s["anyOf"])
            out = []
            for branch in s["anyOf"]:
                if self.resolve(branch).get("type") != "null":
                    out += [m for m in self.invalid(branch, depth) if m.value is not None]
            if not nullable:
                out.append(Mutation(None, True, "null for a non-nullable value"))
            # a violation of one branch may satisfy another (e.g. number vs string)
            return out if len(s["anyOf"]) <= 2 else [replace_flag(m) for m in out]
        t = s.get("type")
        if "enum" in s or t == "string":
            out = self.invalid_string(s)
        elif t in ("number", "integer"):
            out = self.invalid_number(s)
        elif t == "array":
            out = [
                Mutation("x", True, "string for an array"),
                Mutation({}, True, "object for an array"),
            ]
            item = self.resolve(s.get("items", {}))
            if depth < 3:
                out += [
                    Mutation([m.value], m.must_reject, f"array item: {m.label}")
                    for m in self.invalid(item, depth + 1)
                ]
        elif t == "object" or "properties" in s:
            props = s.get("properties", {})
            base = self.valid(s, depth)
            out = [
                Mutation([], True, "array for an object"),
                Mutation("x", True, "string for an object"),
                Mutation(3, True, "number for an object"),
            ]
            if s.get("additionalProperties") is False:
                out.append(Mutation({**base, "zz_unknown": 1}, True, "unknown property"))
            for name in s.get("required", ()):
                out.append(
                    Mutation({k: v for k, v in base.items() if k != name}, True, f"missing {name}")
                )
            if depth < 3:
                for name, sub in props.items():
                    for m in self.invalid(sub, depth + 1):
                        out.append(
                            Mutation({**base, name: m.value}, m.must_reject, f"{name}: {m.label}")
                        )
        else:
            out = []
        if t not in ("null",) and "anyOf" not in s:
            out.append(Mutation(None, True, "null"))
        return out

    # ---- whole requests
    def case(self, method: str, path: str, op: dict[str, Any], ids: dict[str, list[str]]) -> Case:
        rng = self.rng
        params = op.get("parameters", [])
        body_schema = (
            op.get("requestBody", {}).get("content", {}).get("application/json", {}).get("schema")
        )
        body_required = bool(op.get("requestBody", {}).get("required"))
        needs_auth = method != "GET" and path != "/api/estop"
        c = Case(method=method, template=path, path=path)
        values: dict[str, Any] = {}
        for p in params:
            if p["in"] == "path":
                pool = ids.get(p["name"], []) or ["unknown"]
                values[p["name"]] = rng.choice(
                    [*pool, *pool, "nope", "θ", "..", "a" * 200, "%2e%2e", "0"]
                )
            elif p["in"] == "query" and (p.get("required") or rng.random() < 0.6):
                c.query[p["name"]] = _query_text(self.valid(p["schema"]))
        body: Any = (
            self.valid(body_schema)
            if body_schema and (body_required or rng.random() < 0.7)
            else None
        )
        send_body = body_schema is not None and (body_required or body is not None)

        roll = rng.random()
        if roll < 0.35:
            pass  # a valid request
        elif roll < 0.45 and needs_auth:
            c.auth = rng.choice(("none", "wrong"))
            c.must_reject, c.label = True, f"token {c.auth}"
        elif roll < 0.60 and [p for p in params if p["in"] == "query"]:
            p = rng.choice([p for p in params if p["in"] == "query"])
            muts = [
                *self.invalid(p["schema"]),
                Mutation("nan", True, "nan"),
                Mutation("inf", True, "inf"),
                Mutation("1e400", True, "overflows to inf"),
                Mutation("", True, "empty"),
                Mutation(
                    "9" * 400,
                    p["schema"].get("type") == "integer" and "maximum" in p["schema"],
                    "400 digits",
                ),
            ]
            m = rng.choice(
                [m for m in muts if not isinstance(m.value, (list, dict)) and m.value is not None]
            )
            c.query[p["name"]] = _query_text(m.value)
            c.must_reject, c.label = m.must_reject, f"query {p['name']}: {m.label}"
        elif body_schema is not None and roll < 0.90:
            m = rng.choice(self.invalid(body_schema))
            body, send_body = m.value, True
            c.must_reject, c.label = m.must_reject, f"body: {m.label}"
        elif body_schema is not None:
            raw = rng.choice(
                (
                    (b"{", True, "truncated JSON"),
                    (b"not json", True, "not JSON"),
                    (b"[" * 100_000 + b"]" * 100_000, True, "JSON nested 1e5 deep"),
                    (b"\xff\xfe\x00", True, "not UTF-8"),
                    (b"", body_required, "empty body"),
                    (json.dumps(body).encode(), False, "JSON as text/plain"),
                )
            )
            c.body, c.must_reject, c.label = raw
            if raw[2] == "JSON as text/plain":
                c.content_type = "text/plain"
            send_body = False
        if send_body:
            c.body = json.dumps(body).encode()  # NaN and Infinity become JSON's non-tokens
        c.path = path.format(**{k: quote(str(v), safe="") for k, v in values.items()})
        return c


def replace_flag(m: Mutation) -> Mutation:
    return Mutation(m.value, False, m.label + " (may match another branch)")


def _query_text(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and math.isfinite(v):
        return repr(v)
    return str(v)


# ---------------------------------------------------------------------- the world under test
class _StuckError(Exception):
    """The console could not be brought back to the world's mode."""


class World:
    """A lockstep console with its app, brought to one mode and kept quiet there."""

    def __init__(self, data_dir: Path, mode: str, allowed_hosts: tuple[str, ...] = ()) -> None:
        self.mode = mode
        self.allowed_hosts = list(allowed_hosts)
        self.root = data_dir
        self.generation = 0
        self.rebuilds = 0
        self.console: Console | None = None
        self._build()

    def _build(self) -> None:
        """A fresh console, its app and client, one finished recording and one aborted
        identification run (ids for the path parameters), then this world's mode."""
        if self.console is not None:
            self.close()
        self.generation += 1
        data = self.root / f"g{self.generation}"
        settings = load_settings(
            paths={"data_dir": data},
            server={"token": TOKEN, "allowed_hosts": self.allowed_hosts},
        )
        self.console = Console(settings, lockstep=True, with_viewer=False)
        self.console.start()
        self.app = create_app(self.console, manage_lifecycle=False)
        # entered once: one event-loop thread for all requests, not one per request
        self.client = TestClient(
            self.app, base_url="http://127.0.0.1", raise_server_exceptions=True
        ).__enter__()
        self.client.headers["Authorization"] = f"Bearer {TOKEN}"
        self.ticks_in_mode = 0
        self.cached: dict[str, Any] | None = None  # the state after the last quiet request
        self.tick(10)
        c = self.console
        c.recorder.start(name="seed")
        self.tick(3)
        c.recorder.stop()
        rec = c.identification.start(
            duration_s=5.0, validation_chirp_duration_s=0.0, validation_rectangle_duration_s=0.0
        )
        self.tick(2)
        c.identification.abort(rec.run_id)
        c.identification.wait(rec.run_id, 10.0)
        self._settle()

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            self.console.heartbeat("fuzz")  # the operator is present (the deadman's lease)
            self.console.rig.advance()
            self.console.runtime.tick()
        self.ticks_in_mode += n

    def ids(self) -> dict[str, list[str]]:
        c = self.console
        return {
            "run_id": [r.run_id for r in c.identification.list()],
            "recording_id": [r.recording_id for r in c.recorder.list()],
        }

    def _quiesce_identification(self) -> None:
        c = self.console
        if c.runtime.status.identification_run_id is None:
            for rec in c.identification.list():
                if not rec.ended.is_set():
                    assert rec.ended.wait(20.0), f"identification {rec.run_id} never ended"

    def _to_idle(self) -> None:
        c = self.console
        mode = c.runtime.status.mode.value
        if mode in ("RUN", "IDENTIFY"):
            c.disarm()
        c.clear_faults()
        for _ in range(100):  # the drive reports a cleared cause with its next status frame,
            if c.runtime.status.mode.value == "IDLE":  # a bar still moving fast re-latches
                break
            self.tick()
            try:
                c.reset()
            except ConsoleError:
                continue
        self._quiesce_identification()
        if c.runtime.status.mode.value != "IDLE":
            raise _StuckError(str(c.runtime.status))
        for _ in range(40):  # a reset from ESTOP does not wait for the drive's fault to clear
            status = c.rig.drive_status()
            if status is None or status.state != "fault":
                break
            self.tick()

    def settle(self) -> None:
        """Back to this world's mode with nothing that moves on its own: hands-off rider, no
        injected fault (except the FAULT mode's own), a fresh arm in RUN. A console that
        cannot get there (a bar left beyond its trip angle has no hand to centre it) is
        replaced by a fresh one, and counted."""
        try:
            self._settle()
        except _StuckError:
            self.rebuilds += 1
            self._build()

    def _settle(self) -> None:
        c = self.console
        self.cached = None
        self.tick()  # a pending e-stop request is taken at the next tick
        self._quiesce_identification()
        if self.mode != "FAULT":
            c.clear_faults()
        for _ in range(1100):  # frames an injected delay still holds arrive late, then stop
            if not c.rig.drive._delayed:
                break
            self.tick()
        if c.rig.drive.rider.kind != "hands_off":
            c.set_rider(RiderProfile(kind="hands_off"))
        st = c.runtime.status
        cur = st.mode.value
        held = (
            self.mode == "FAULT"
            and st.fault is not None
            and st.fault.code == "DRIVE_FAULT"
            and any(a.injection.kind == "drive_fault" for a in c.rig.drive._active)
        )
        fresh = self.mode != "RUN" or self.ticks_in_mode < RUN_REARM_TICKS
        if cur == self.mode and fresh and (self.mode != "FAULT" or held):
            return
        if self.mode == "FAULT":
            c.clear_faults()
            while c.rig.drive._delayed:
                self.tick()
        self._to_idle()
        self.ticks_in_mode = 0
        if self.mode == "RUN":
            c.arm()
        elif self.mode == "IDENTIFY":
            c.identification.start(duration_s=600.0)
        elif self.mode == "FAULT":
            c.inject_fault("drive_fault", ["DriveMeasurement"], None, 5)
            for _ in range(50):
                self.tick()
                if c.runtime.status.mode.value == "FAULT":
                    break
        elif self.mode == "ESTOP":
            c.estop()
            self.tick()
        if c.runtime.status.mode.value != self.mode:
            raise _StuckError(str(c.runtime.status))

    def snapshot(self) -> dict[str, Any]:
        get = self.client.get
        st = get("/api/status").json()
        for k in VOLATILE_STATUS:
            st.pop(k)
        if st["identification"]:
            st["identification"].pop("progress")
        if st["recording"]:
            st["recording"] = {k: st["recording"][k] for k in ("recording_id", "reason")}
        drive = self.console.rig.drive
        return {
            "status": st,
            "gains": get("/api/gains").json(),
            "observer": get("/api/observer").json(),
            "parameters": get("/api/parameters").json(),
            # read directly (what GET /api/recordings and /api/identification list): two
            # requests fewer per case
            "recordings": [(r.recording_id, r.active) for r in self.console.recorder.list()],
            "runs": [(r.run_id, r.state) for r in self.console.identification.list()],
            # a hands-off rider's start time means nothing; any other rider is compared whole
            "rider": replace(drive.rider, start_s=0.0)
            if drive.rider.kind == "hands_off"
            else drive.rider,
            # the simulated drive's injected faults (no public getter; their identity only)
            "injections": [a.injection for a in drive._active],
        }

    def close(self) -> None:
        self.client.__exit__(None, None, None)
        self.console.stop()


@dataclass
class Tally:
    requests: int = 0
    by_class: dict[str, int] = field(default_factory=dict)
    known: dict[str, int] = field(default_factory=dict)
    failures: list[str] = field(default_factory=list)
    slowest_s: float = 0.0

    def count(self, status: int) -> None:
        self.requests += 1
        key = f"{status // 100}xx"
        self.by_class[key] = self.by_class.get(key, 0) + 1


def send(world: World, c: Case) -> tuple[int, Any, str | None]:
    """(status, JSON body or None, exception signature if the app raised)."""
    headers = {}
    if c.content_type:
        headers["content-type"] = c.content_type
    if c.auth == "none":
        headers["Authorization"] = ""
    elif c.auth == "wrong":
        headers["Authorization"] = "Bearer not-the-token"
    try:
        r = world.client.request(c.method, c.path, params=c.query, content=c.body, headers=headers)
    except Exception as exc:  # the app raised: the server would answer 500
        return 500, None, type(exc).__name__
    try:
        body = r.json()
    except ValueError:
        body = None
    return r.status_code, body, None


def check_case(world: World, c: Case, tally: Tally) -> None:
    """Send one case and apply the oracle; bring the world back to its mode after a change."""
    before = world.cached or world.snapshot()
    t0 = time.perf_counter()
    status, body, raised = send(world, c)
    elapsed = time.perf_counter() - t0
    tally.slowest_s = max(tally.slowest_s, elapsed)
    tally.count(status)
    where = f"[{world.mode}] {c.describe()}"
    if status >= 500:
        sig = raised or f"status:{status}"
        if known_defect(c.method, c.template, sig):
            tally.known[sig] = tally.known.get(sig, 0) + 1
        else:
            tally.failures.append(f"{status} ({sig}) on {where}")
        world.settle()
        return
    if elapsed > LATENCY_BUDGET_S:
        tally.failures.append(f"took {elapsed:.2f} s: {c.describe()}")
    if c.must_reject and status < 400:
        tally.failures.append(f"accepted ({status}) a violation: {where}")
    if 400 <= status < 500 and not (isinstance(body, dict) and {"code", "message"} <= body.keys()):
        framework = isinstance(body, dict) and set(body) == {"detail"}
        if framework and known_defect(c.method, c.template, "contract:detail"):
            tally.known["contract:detail"] = tally.known.get("contract:detail", 0) + 1
        else:
            tally.failures.append(f"{status} body off the contract {body!r}: {where}")
    if 400 <= status < 500 or c.method == "GET":  # refused, or a read: nothing may change
        after = world.snapshot()
        if after == before:
            world.cached = after
            return
        diff = {k: (before[k], after[k]) for k in before if before[k] != after[k]}
        tally.failures.append(f"{status} changed state {diff}: {where}")
    world.settle()


# ---------------------------------------------------------------------- tests
@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # served code logs these, never raises
def test_schema_fuzz_no_5xx_and_rejected_requests_change_nothing(tmp_path, record_property):
    rng = random.Random(SEED)
    tally = Tally()
    per_mode = {}
    rebuilds = 0
    for mode in MODES:
        world = World(tmp_path / mode.lower(), mode)
        try:
            fuzzer = SchemaFuzzer(world.app.openapi(), rng)
            ops = fuzzer.operations()
            before = tally.requests
            for k in range(CASES_PER_MODE):
                method, path, op = ops[k % len(ops)] if k < len(ops) else rng.choice(ops)
                check_case(world, fuzzer.case(method, path, op, world.ids()), tally)
            per_mode[mode] = tally.requests - before
            rebuilds += world.rebuilds
        finally:
            world.close()
    record_property("fuzz_requests", tally.requests)
    record_property("fuzz_status_classes", json.dumps(tally.by_class, sort_keys=True))
    record_property("fuzz_known_defect_hits", json.dumps(tally.known, sort_keys=True))
    record_property("fuzz_failures", len(tally.failures))
    record_property("fuzz_console_rebuilds", rebuilds)
    record_property("fuzz_slowest_request_s", round(tally.slowest_s, 3))
    assert not tally.failures, f"{len(tally.failures)} failures:\n" + "\n".join(tally.failures[:30])
    assert tally.by_class.get("4xx", 0) > tally.requests // 3  # the violations did get through
    assert tally.by_class.get("2xx", 0) > tally.requests // 10  # and so did valid requests


def test_the_state_comparison_sees_a_change(tmp_path):
    """The oracle can fail: an accepted change shows in the snapshot."""
    world = World(tmp_path / "w", "IDLE")
    try:
        before = world.snapshot()
        assert world.client.put("/api/gains", json={"kp": 90.0}).status_code == 200
        after_gains = world.snapshot()
        assert after_gains["gains"] != before["gains"]
        r = world.client.post("/api/sim/faults", json={"kind": "delay", "count": 3})
        assert r.status_code == 200
        assert world.snapshot()["injections"] != after_gains["injections"]
        assert world.snapshot() == world.snapshot()  # and is stable when nothing happens
    finally:
        world.close()


# ---- regressions: what this fuzz found (fixed in 170cbdd), each pinned by one request
@pytest.fixture
def idle_world(tmp_path):
    world = World(tmp_path / "w", "IDLE")
    yield world
    world.close()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("body", [b'{"kd": 1.8e307}', b'{"kp": 1e300}', b'{"ki": 1e300}'])
def test_huge_gain_is_refused_with_422_not_500(idle_world, body):
    before = idle_world.snapshot()
    status, _, raised = send(idle_world, Case("PUT", "/api/gains", "/api/gains", body=body))
    assert status == 422 and raised is None, (status, raised)
    assert idle_world.snapshot() == before


@pytest.mark.parametrize("speed", ["5e-324", "1e-300", "0.001"])
def test_tiny_model_speed_is_refused_quickly(idle_world, speed):
    t0 = time.perf_counter()
    status, body, raised = send(
        idle_world, Case("GET", "/api/model", "/api/model", query={"speed": speed})
    )
    assert status == 422 and raised is None, (status, raised)
    assert body["code"] == "validation_error"
    assert time.perf_counter() - t0 < 1.0


def test_framework_errors_follow_the_error_contract(idle_world):
    deep = b"[" * 100_000 + b"]" * 100_000
    for case in (
        Case("PUT", "/api/speed", "/api/speed", body=deep),  # FastAPI cannot parse it: 400
        Case("GET", "/api/nowhere", "/api/nowhere"),  # no route: 404
        Case("DELETE", "/api/status", "/api/status"),  # wrong method: 405
    ):
        status, body, _ = send(idle_world, case)
        assert 400 <= status < 500
        assert isinstance(body, dict) and {"code", "message"} <= body.keys(), (case.path, body)


def test_refused_identification_start_leaves_the_rider_alone(idle_world):
    c = idle_world.client
    assert c.post("/api/arm").status_code == 200
    assert c.put("/api/rider", json={"profile": "sine", "torque_nm": 2.0}).status_code == 200
    rider = idle_world.console.rig.drive.rider
    r = c.post("/api/identification", json={})
    assert r.status_code == 409 and r.json()["code"] == "not_idle"
    assert idle_world.console.rig.drive.rider == rider


def test_every_accepted_rider_profile_is_one_the_simulator_can_run(idle_world):
    """The stiffest, most damped blocked hand the schema admits steps without a drive fault."""
    spec = idle_world.app.openapi()["components"]["schemas"]["RiderBody"]["properties"]
    body = {
        "profile": "blocked",
        "stiffness_nm_per_rad": spec["stiffness_nm_per_rad"]["maximum"],
        "damping_nm_s_per_rad": spec["damping_nm_s_per_rad"]["maximum"],
    }
    assert idle_world.client.put("/api/rider", json=body).status_code == 200
    idle_world.tick(30)
    assert idle_world.console.rig.drive.drive_state != "fault"
    assert idle_world.console.runtime.status.mode.value == "IDLE"


# ---- schemathesis, when installed (not a project dependency)
try:
    import schemathesis
    from hypothesis import HealthCheck, settings
except ModuleNotFoundError:
    schemathesis = None


def test_schemathesis_available_or_skip_reason():
    if schemathesis is None:
        pytest.skip(
            "schemathesis not installed (not in pyproject's dev extra); the SchemaFuzzer "
            "above covers the same oracle"
        )


if schemathesis is not None:
    from hypothesis import stateful as hyp_stateful

    # Loaded eagerly: schemathesis.pytest.from_fixture fails on pytest 9 ('Function' object
    # has no attribute '_nodeid', schemathesis 4.32), so the app is built at import.
    _ST_WORLD = None

    def _st_world() -> World:
        global _ST_WORLD
        if _ST_WORLD is None:
            import tempfile

            # schemathesis calls an ASGI app as Host "testserver": a configured name here
            _ST_WORLD = World(
                Path(tempfile.mkdtemp(prefix="st-fuzz-")), "IDLE", allowed_hosts=("testserver",)
            )
        return _ST_WORLD

    @schemathesis.check
    def no_schema_drift(ctx, response, case):  # type: ignore[no-untyped-def]
        """Data the schema calls valid is never refused by the request validation itself.

        A 422 with a field list (``errors``) comes from FastAPI's validation of the request:
        on schema-valid data that is drift between the documented schema and the code (a
        range, a type, an empty list the code refuses). A 422 without one is a refusal by
        the console's own checks (unstable gains, chirps that do not sweep upward, an
        observer that cannot be designed): documented, and beyond what a schema can say.
        """
        meta = case.meta
        if meta is None or not meta.generation.mode.is_positive:
            return None
        if response.status_code == 422:
            body = response.json()
            if body.get("errors"):
                raise AssertionError(f"schema-valid data refused by validation: {body}")
        return None

    _st_schema = schemathesis.openapi.from_asgi("/openapi.json", _st_world().app)
    # every phase; the example budget below keeps the file near a minute
    _st_schema.config.phases.update(phases=["examples", "coverage", "fuzzing", "stateful"])
    _st_schema.config.headers = {"Authorization": f"Bearer {TOKEN}"}
    # the console's own semantic refusals (422 without a field list) are accepted here and
    # checked by no_schema_drift instead
    _st_schema.config.checks.update(
        included_check_names=None,
    )
    _st_schema.config.checks.positive_data_acceptance.expected_statuses = [
        "2xx",
        "401",
        "403",
        "404",
        "409",
        "422",
    ]

    @pytest.fixture(scope="module", autouse=True)
    def _close_st_world():
        yield
        if _ST_WORLD is not None:
            _ST_WORLD.close()

    def _call_and_check(world: World, case: Any) -> Any:
        before = world.cached or world.snapshot()
        response = case.call(headers={"Authorization": f"Bearer {TOKEN}"}, app=world.app)
        if 400 <= response.status_code < 500:
            after = world.snapshot()
            assert after == before, f"{response.status_code} changed state"
            world.cached = after
        else:
            world.settle()
        # every check schemathesis has (status codes, content types, response schemas and
        # headers, Allow on 405, negative data refused, ...) plus no_schema_drift
        case.validate_response(response)
        return response

    @_st_schema.parametrize()
    @settings(max_examples=3, deadline=None, suppress_health_check=list(HealthCheck))
    @pytest.mark.filterwarnings("ignore::RuntimeWarning")
    def test_schemathesis_no_5xx_and_rejected_requests_change_nothing(case):
        _call_and_check(_st_world(), case)

    _StMachine = _st_schema.as_state_machine()

    class _CheckedMachine(_StMachine):  # type: ignore[misc, valid-type]
        def call(self, case, **kwargs):  # type: ignore[no-untyped-def]
            return _call_and_check(_st_world(), case)

        def validate_response(self, response, case, **kwargs):  # type: ignore[no-untyped-def]
            pass  # checked in call()

    @pytest.mark.filterwarnings("ignore::RuntimeWarning")
    def test_schemathesis_stateful_sequences():
        """Sequences of calls linked by their responses (ids from one call in the next)."""
        hyp_stateful.run_state_machine_as_test(
            _CheckedMachine,
            settings=settings(
                max_examples=4,
                stateful_step_count=5,
                deadline=None,
                suppress_health_check=list(HealthCheck),
            ),
        )
