"""The JSON views of the console's state, shared by the routes and the live stream."""

from __future__ import annotations

import math
from typing import Any

from backend import __version__
from backend.api.stream_hub import StreamHub
from backend.console import Console


def poles_list(values: list[complex]) -> list[dict[str, float]]:
    return [{"real": p.real, "imag": p.imag, "abs": abs(p)} for p in values]


def gains_dict(console: Console) -> dict[str, Any]:
    g = console.gains
    poles = console.check_gains(g)
    return {**g.__dict__, "closed_loop_poles": poles_list(poles)}


def observer_dict(console: Console) -> dict[str, Any]:
    c = console.observer_config
    return {
        "kind": c.kind,
        "settling_time_s": c.settling_time_s,
        "overshoot": c.overshoot,
        "poles": poles_list(console.observer_poles()),
    }


def status_dict(
    console: Console, request_host: str | None = None, estop_port: int | None = None
) -> dict[str, Any]:
    st = console.runtime.status
    rt = console.runtime
    active = console.recorder.active
    host = console.settings.server.host
    if host in ("0.0.0.0", "::", "") and request_host:
        host = request_host  # bound to all interfaces: point the browser where it came from
    viser = f"http://{host}:{console.viser_port}" if console.viser_port is not None else None
    estop = f"http://{host}:{estop_port}/estop" if estop_port is not None else None
    return {
        "mode": st.mode.value,
        "fault": st.fault.as_dict() if st.fault else None,
        "fault_history": [f.as_dict() for f in list(rt.fault_history)[-20:]],
        "speed_m_s": st.speed_m_s,
        "vehicle": console.vehicle_name,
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
        "operator": console.operator.view().as_dict(),  # the deadman's lease
        "viser_url": viser,
        "viser_port": console.viser_port,
        "estop_url": estop,  # the dedicated e-stop listener (README "Safety"), when served
        "version": __version__,
        "events": {
            "head_seq": console.events.head_seq,
            "write_errors": console.events.write_errors,
            "last_write_error": console.events.last_write_error,
        },
    }


def metrics_text(
    console: Console,
    hub: StreamHub,
    refused: dict[str, int],
    connections: dict[str, int] | None = None,
) -> str:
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
        f"countersteer_stream_clients {len(hub.clients)}",
        "# HELP countersteer_stream_dropped_total Stream clients dropped for reading too slowly.",
        "# TYPE countersteer_stream_dropped_total counter",
        f"countersteer_stream_dropped_total {hub.dropped_slow}",
        "# HELP countersteer_stream_refused_total Stream clients refused at the client cap.",
        "# TYPE countersteer_stream_refused_total counter",
        f"countersteer_stream_refused_total {hub.refused_full}",
        "# HELP countersteer_requests_refused_total Requests refused from their headers.",
        "# TYPE countersteer_requests_refused_total counter",
    ]
    for code, count in sorted(refused.items()):
        lines.append(f'countersteer_requests_refused_total{{code="{code}"}} {count}')
    lines += [
        "# HELP countersteer_connections_total Connection events at the cap and deadlines.",
        "# TYPE countersteer_connections_total counter",
    ]
    for event, count in sorted((connections or {}).items()):
        lines.append(f'countersteer_connections_total{{event="{event}"}} {count}')
    lines += operator_gap_lines(
        "countersteer_operator_heartbeat_gap_seconds",
        "Intervals between a holder's heartbeats, as they arrived.",
        console.operator.gap_histograms(),
    )
    lines += operator_gap_lines(
        "countersteer_operator_heartbeat_wait_seconds",
        "A heartbeat's wait from the event loop to the lease (worker thread, GIL).",
        console.operator.wait_histograms(),
    )
    latest = rt.ring.latest()
    if latest is not None and math.isfinite(latest.rider_torque_nm):
        lines += [
            "# HELP countersteer_rider_torque_nm Latest rider torque estimate.",
            "# TYPE countersteer_rider_torque_nm gauge",
            f"countersteer_rider_torque_nm {latest.rider_torque_nm:.6f}",
        ]
    return "\n".join(lines) + "\n"


def operator_gap_lines(name: str, help_text: str, gaps: dict[str, dict[str, Any]]) -> list[str]:
    """Per holder, a Prometheus histogram of the operator lease's heartbeats (where the
    deadman's lease comes close to lapsing under load)."""
    lines = [f"# HELP {name} {help_text}", f"# TYPE {name} histogram"]
    for holder, g in sorted(gaps.items()):
        cumulative = 0
        for upper, count in zip(g["le_s"], g["counts"], strict=True):
            cumulative += count
            le = "+Inf" if upper is None else f"{upper:g}"
            lines.append(f'{name}_bucket{{holder="{holder}",le="{le}"}} {cumulative}')
        lines.append(f'{name}_count{{holder="{holder}"}} {cumulative}')
        lines.append(f'{name}_max{{holder="{holder}"}} {g["max_s"]:.6f}')
    return lines
