"""A small Python client for scripted experiments against ``countersteer serve``.

from backend.client import CountersteerClient
with CountersteerClient("http://127.0.0.1:8000", token=None) as cs, cs.lease():
    cs.arm(); cs.set_rider("step", torque_nm=10.0)
    samples = cs.telemetry(since=-1)["samples"]

RUN and IDENTIFY need a live operator: ``cs.lease()`` holds the deadman's lease with a
heartbeat thread while the block runs; when the script ends (or hangs in a way that stops the
thread, or the server stops hearing it) the loop stops the motor itself (``OPERATOR_LOST``).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import httpx

from backend.control.operator import HeartbeatThread


class ApiError(Exception):
    """A non-2xx answer: ``status``, machine ``code`` and the server's sentence."""

    def __init__(self, status: int, code: str, message: str, body: Any) -> None:
        super().__init__(f"{status} {code}: {message}")
        self.status = status
        self.code = code
        self.body = body


class CountersteerClient:
    def __init__(self, base_url: str, token: str | None = None, timeout_s: float = 10.0) -> None:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=base_url, headers=headers, timeout=timeout_s)
        # heartbeats on their own connection: never queued behind a slow call of the script
        self._beat_http = httpx.Client(base_url=base_url, headers=headers, timeout=timeout_s)
        self._beat_lock = threading.Lock()
        self._lease: HeartbeatThread | None = None

    def __enter__(self) -> CountersteerClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._lease is not None:
            self._lease.stop()
            self._lease = None
        self._http.close()
        self._beat_http.close()

    def _call(
        self, method: str, path: str, *, http: httpx.Client | None = None, **kwargs: Any
    ) -> Any:
        r = (http or self._http).request(method, path, **kwargs)
        if r.status_code >= 400:
            try:
                body = r.json()
            except ValueError:
                body = {"code": "http_error", "message": r.text}
            raise ApiError(r.status_code, body.get("code", "?"), body.get("message", ""), body)
        ctype = r.headers.get("content-type", "")
        return r.json() if ctype.startswith("application/json") else r.text

    # ------------------------------------------------------------------ status and commands
    def health(self) -> dict[str, Any]:
        return self._call("GET", "/healthz")

    def status(self) -> dict[str, Any]:
        return self._call("GET", "/api/status")

    def arm(self) -> dict[str, Any]:
        return self._call("POST", "/api/arm")

    def disarm(self) -> dict[str, Any]:
        return self._call("POST", "/api/disarm")

    # ------------------------------------------------------------------ operator lease
    def heartbeat(self, holder: str = "python-client") -> dict[str, Any]:
        """Renew the operator lease once; returns it (``alive``, ``timeout_s``, ...)."""
        with self._beat_lock:  # httpx clients are not shared between threads
            return self._call(
                "POST",
                "/api/operator/heartbeat",
                http=self._beat_http,
                json={"holder": holder},
                timeout=2.0,
            )

    @contextmanager
    def lease(
        self, holder: str = "python-client", period_s: float | None = None
    ) -> Iterator[HeartbeatThread]:
        """Hold the operator lease while the block runs: a heartbeat now (errors raise here),
        then a daemon thread beats every ``period_s`` (default a fifth of the server's
        timeout, on a fixed cadence). Leaving the block stops the beats; a RUN left on then
        stops by the deadman."""
        first = self.heartbeat(holder)
        # five beats per timeout: one late or lost beat (measured: round trips up to 0.7 s on
        # a loaded 2-core host) leaves the lease alive (bench/results/sim_load.md)
        period = period_s if period_s is not None else float(first["timeout_s"]) / 5.0
        beats = HeartbeatThread(lambda: self.heartbeat(holder), period, name="operator-lease")
        self._lease = beats.start()
        try:
            yield beats
        finally:
            beats.stop()
            self._lease = None

    def estop(self) -> dict[str, Any]:
        return self._call("POST", "/api/estop")

    def reset(self) -> dict[str, Any]:
        return self._call("POST", "/api/reset")

    def set_speed(self, speed_m_s: float) -> dict[str, Any]:
        return self._call("PUT", "/api/speed", json={"speed_m_s": speed_m_s})

    def gains(self) -> dict[str, Any]:
        return self._call("GET", "/api/gains")

    def set_gains(self, **gains: float) -> dict[str, Any]:
        return self._call("PUT", "/api/gains", json=gains)

    def observer(self) -> dict[str, Any]:
        return self._call("GET", "/api/observer")

    def set_observer(self, **settings: Any) -> dict[str, Any]:
        return self._call("PUT", "/api/observer", json=settings)

    def set_rider(self, profile: str, **params: float) -> dict[str, Any]:
        return self._call("PUT", "/api/rider", json={"profile": profile, **params})

    def telemetry(self, since: int = -1, limit: int = 1000) -> dict[str, Any]:
        return self._call("GET", "/api/telemetry", params={"since": since, "limit": limit})

    def parameters(self) -> dict[str, Any]:
        return self._call("GET", "/api/parameters")

    def model(self, speed_m_s: float) -> dict[str, Any]:
        return self._call("GET", "/api/model", params={"speed": speed_m_s})

    # ------------------------------------------------------------------ identification
    def start_identification(self, **settings: float) -> dict[str, Any]:
        return self._call("POST", "/api/identification", json=settings or None)

    def identification(self, run_id: str) -> dict[str, Any]:
        return self._call("GET", f"/api/identification/{run_id}")

    def wait_identification(
        self, run_id: str, timeout_s: float = 600.0, poll_s: float = 0.5
    ) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while True:
            run = self.identification(run_id)
            if run["state"] not in ("running", "analyzing"):
                return run
            if time.monotonic() > deadline:
                raise TimeoutError(f"identification {run_id} still {run['state']}")
            time.sleep(poll_s)

    def apply_identification(self, run_id: str, method: str | None = None) -> dict[str, Any]:
        body = {"method": method} if method else None
        return self._call("POST", f"/api/identification/{run_id}/apply", json=body)

    def abort_identification(self, run_id: str) -> dict[str, Any]:
        return self._call("POST", f"/api/identification/{run_id}/abort")

    # ------------------------------------------------------------------ recordings
    def start_recording(self, name: str | None = None) -> dict[str, Any]:
        return self._call("POST", "/api/recordings/start", json={"name": name} if name else None)

    def stop_recording(self) -> dict[str, Any]:
        return self._call("POST", "/api/recordings/stop")

    def recordings(self) -> list[dict[str, Any]]:
        return self._call("GET", "/api/recordings")["recordings"]

    def download_recording(self, recording_id: str) -> str:
        """The RUN.csv text of a recording."""
        return self._call("GET", f"/api/recordings/{recording_id}/run.csv")

    def download_sidecar(self, recording_id: str) -> dict[str, Any]:
        return self._call("GET", f"/api/recordings/{recording_id}/sidecar.json")
