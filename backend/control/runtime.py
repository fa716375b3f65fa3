"""The control runtime: one tick of paper Fig. 7 plus modes, safety and telemetry.

Each tick: e-stop flag → pending commands → read the rig → estimators (always) → mode logic
(RUN: Sharp model → PID; IDENTIFY: excitation) → safety → write the command → telemetry.
``tick()`` is callable directly (tests drive it tick by tick with a lockstep simulated rig and
no sleeps); :meth:`ControlRuntime.start` runs it in a thread at absolute deadlines.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from backend.control import commands as cmd
from backend.control.blocks import ControlDesign, Estimates, estimators_initial, estimators_step
from backend.control.events import EventLog
from backend.control.faults import Fault, FaultCode
from backend.control.identification_runs import IdentificationCapture, IdentificationPlan
from backend.control.operator import OperatorLease
from backend.control.ring import SampleRing
from backend.control.telemetry import Mode, TelemetrySample
from backend.rig.base import NO_READING, BusState, Rig, RigFaultCode, RigMeasurement, RigReading
from backend.settings import Settings
from backend.timing import PeriodicThread, TimingFigures, TimingWindow
from core import delay_check as dc
from core import haptic
from core.rider import BikeView

log = logging.getLogger(__name__)

_RIG_FAULTS: dict[RigFaultCode, FaultCode] = {
    RigFaultCode.COUNTER_ERROR: FaultCode.FRAME_COUNTER,
    RigFaultCode.CHECKSUM_ERROR: FaultCode.FRAME_CHECKSUM,
    RigFaultCode.IMPLAUSIBLE_VALUE: FaultCode.SENSOR_IMPLAUSIBLE,
    RigFaultCode.NON_FINITE_VALUE: FaultCode.SENSOR_NON_FINITE,
    RigFaultCode.STALE_FRAME: FaultCode.SENSOR_STALE,
    RigFaultCode.BUS_ERROR_PASSIVE: FaultCode.BUS_ERROR_PASSIVE,
    RigFaultCode.BUS_OFF: FaultCode.BUS_OFF,
    RigFaultCode.SEND_ERROR: FaultCode.BUS_SEND,
    RigFaultCode.RECEIVE_ERROR: FaultCode.BUS_RECEIVE,
    RigFaultCode.DRIVE_FAULT: FaultCode.DRIVE_FAULT,
    RigFaultCode.DRIVE_WATCHDOG: FaultCode.DRIVE_WATCHDOG,
    RigFaultCode.UNKNOWN_FRAME: FaultCode.BUS_RECEIVE,
}
HEARTBEAT_PERIOD_S = 0.1


@dataclass(frozen=True)
class StatusSnapshot:
    """What the web side shows; replaced whole by the loop, never mutated."""

    mode: Mode
    fault: Fault | None
    speed_m_s: float
    rig_kind: str
    rate_hz: float
    time_s: float
    seq: int
    observer_kind: str
    identification_run_id: str | None
    identification_progress: float | None
    drive_state: str | None
    loop_running: bool


class ControlRuntime:
    def __init__(
        self,
        settings: Settings,
        rig: Rig,
        design: ControlDesign,
        *,
        on_identification_done: Callable[[IdentificationCapture], None] | None = None,
        clock_ns: Callable[[], int] = time.perf_counter_ns,
        operator: OperatorLease | None = None,
        events: EventLog | None = None,
    ) -> None:
        self.settings = settings
        self.rig = rig
        self.rate_hz = settings.loop.rate_hz
        self.dt = 1.0 / self.rate_hz
        self._period_ns = round(self.dt * 1e9)  # the deadman tells a host stall from a tick
        if abs(design.dt - self.dt) > 1e-12:
            raise ValueError(f"design dt {design.dt} does not match the loop period {self.dt}")
        self._design = design
        self.applied: Any = None  # what the console built the running design from (opaque here)
        self.commands_cancelled = 0  # timed out on the web side: skipped, never applied
        self._clock_ns = clock_ns
        self._on_identification_done = on_identification_done
        # the deadman of RUN and IDENTIFY (judged every tick, see _check_operator)
        self.operator = operator or OperatorLease(settings.safety.operator_timeout_s)
        self._operator_alive = False  # as last judged by the loop (its operator_lost event)
        # appends only (lock-free, no I/O): a writer thread of the EventLog does the files
        self.events = events if events is not None else EventLog(None)
        self._commands: queue.SimpleQueue[cmd.Command] = queue.SimpleQueue()
        self._estop_requested = threading.Event()
        self.ring: SampleRing[TelemetrySample] = SampleRing(settings.loop.telemetry_ring_size)
        self.timing = TimingWindow(self.rate_hz, window=max(1000, round(60 * self.rate_hz)))
        self.fault_history: deque[Fault] = deque(maxlen=200)
        self.fault_counts: dict[str, int] = {}
        self._thread: PeriodicThread | None = None

        self._mode = Mode.IDLE
        self._fault: Fault | None = None
        self._underlying_fault: Fault | None = None  # a FAULT an e-stop was latched on top of
        self._latch_sample_index = -1
        self._latch_status_rx_ns: int | None = None
        self._seq = 0
        self._t0_ns: int | None = None
        self._last_sample_index = -1
        self._stale_ticks = 0
        self._voltage_prev = 0.0  # applied over the last period: the estimators' input u
        self._est_state: Any = None
        self._estimates: Estimates | None = None
        self._haptic = haptic.HapticParams(
            soft_limit_rad=settings.safety.steer_soft_limit_rad,
            blend_s=settings.safety.arm_blend_s,
            roll_limit_rad=settings.bike.roll_limit_rad,
        )
        self._haptic_state: haptic.HapticState | None = None
        self._plan: IdentificationPlan | None = None
        self._capture: IdentificationCapture | None = None
        self._ident_index = 0
        self._last_heartbeat_s = -math.inf
        self._last_measurement: RigMeasurement | None = None
        self._last_compute_s = 0.0
        self._reading: RigReading = NO_READING  # this tick's one drain of the rig
        # a rig on the simulation's clock is stepped by this loop: a host stall delays it
        self._stepper = rig.stepper
        self._delay_params: dc.DelayCheckParams
        self._delay_state: dc.DelayCheckState
        self._delay_reported = 0  # the offset last told as an event since the arm (0: none)
        self.delay_verdict: dc.DelayVerdict | None = None  # the last, for the web side to read
        self._restart_delay_check()
        self.status = self._snapshot(0.0)

    # ----------------------------------------------------------------- web-side API
    def submit(self, command: cmd.Command) -> cmd.Command:
        """Queue a command for the next tick; wait on ``command.future`` for the outcome."""
        self._commands.put(command)
        return command

    def request_estop(self) -> None:
        """E-stop from any thread: taken at the very start of the next tick (≤ one period)."""
        self._estop_requested.set()

    @property
    def design(self) -> ControlDesign:
        return self._design

    def lockstep_clock_ns(self) -> int:
        """The time base of ticks called without deadlines (``seq · dt``): the operator
        lease's clock in lockstep, so heartbeats and the deadman need no wall clock."""
        return round(self._seq * self.dt * 1e9)

    def bike_view(self) -> BikeView | None:
        """The virtual bike (model, speed, state) while it runs (RUN), else None. Any thread:
        two reference reads of immutable values; the simulated balancing rider watches this."""
        hs, bike = self._haptic_state, self._design.bike
        return (
            None if hs is None else BikeView(bike.params, bike.speed_m_s, hs.bike_x, bike.vehicle)
        )

    def timing_figures(self) -> TimingFigures:
        return self.timing.figures()

    # ----------------------------------------------------------------- thread
    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("control loop already started")
        self._thread = PeriodicThread(
            "control-loop",
            self.rate_hz,
            self._timed_tick,
            self.timing,
            realtime_priority=self.settings.loop.realtime_priority,
        )
        self._thread.start()

    def stop(self) -> None:
        """Stop the loop and leave the motor at zero with the drive disabled."""
        if self._thread is not None:
            self._thread.stop()
        self.rig.write_command(0.0, False)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.alive

    def _timed_tick(self, deadline_ns: int, lateness_ns: int) -> None:
        start = self._clock_ns()
        try:
            if self._stepper is not None:  # one drive period per tick, time = simulation time
                self._stepper.advance()
                deadline_ns = self._stepper.now_ns()
            self.tick(deadline_ns, lateness_ns / 1e9)
        except Exception as exc:  # never let the loop thread die: fault and keep going safe
            log.exception("control tick raised")
            self._latch(FaultCode.CONTROL_EXCEPTION, f"{type(exc).__name__}: {exc}")
            self.rig.write_command(0.0, False)
        self._last_compute_s = (self._clock_ns() - start) / 1e9

    # ----------------------------------------------------------------- the tick
    def tick(self, deadline_ns: int | None = None, lateness_s: float = 0.0) -> TelemetrySample:
        """One control cycle. ``time_s`` is the deadline's time since the first tick (exact
        multiples of the period, a skipped deadline shows as a gap), or ``seq · dt`` when
        called without deadlines (tests)."""
        if deadline_ns is None:
            t = self._seq * self.dt
        else:
            if self._t0_ns is None:
                self._t0_ns = deadline_ns
            t = (deadline_ns - self._t0_ns) / 1e9
        s = self.settings

        if self._estop_requested.is_set():
            self._estop_requested.clear()
            self._enter_estop(t)
        self._drain_commands(t)
        self._check_operator(t)

        # ---- read the rig
        reading = self._reading = self.rig.read()  # the one drain of the bus this tick
        for rig_fault in reading.faults:
            self._latch(_RIG_FAULTS[rig_fault.code], f"{rig_fault.code}: {rig_fault.detail}", t)
        m = reading.measurement
        fresh = m is not None and m.sample_index != self._last_sample_index
        if fresh:
            assert m is not None
            self._last_sample_index = m.sample_index
            self._stale_ticks = 0
            self._last_measurement = m
        else:
            self._stale_ticks += 1
            if self._stale_ticks > s.rig.stale_periods:
                what = "no measurement yet" if m is None else "no new measurement"
                self._latch(
                    FaultCode.SENSOR_STALE,
                    f"{what} for {self._stale_ticks} periods ({self._stale_ticks * self.dt:.3f} s)",
                    t,
                )
        m = self._last_measurement

        voltage = 0.0
        enable = False
        ref = delta_dot = math.nan
        bike = None
        est = self._estimates
        if m is not None:
            angle, current = m.angle_rad, m.current_a
            # ---- estimators run in every mode (observer input: the voltage of the last period)
            if fresh or self._est_state is None:
                if self._est_state is None:
                    self._est_state = estimators_initial(self._design.estimators, angle, current)
                self._est_state, est = estimators_step(
                    self._design.estimators, self._est_state, self._voltage_prev, angle, current
                )
                self._estimates = est
                if not est.finite:
                    self._latch(FaultCode.ESTIMATOR_NON_FINITE, "a torque estimate is NaN/inf", t)
                    self._est_state = estimators_initial(self._design.estimators, angle, current)
            assert est is not None
            tau_hat = est.active(self._design.observer_kind)

            # ---- safety checks on the measurement (before any command)
            self._check_measurement(angle, current, est.velocity_rad_s, t)

            # ---- mode logic
            if self._mode is Mode.RUN:
                assert self._haptic_state is not None
                # the controller's voltage goes through the same clamp, slew and trips below
                self._haptic_state, voltage, bike = haptic.haptic_step(
                    self._haptic,
                    self._design.bank,
                    self._design.bike,
                    self._haptic_state,
                    tau_hat,
                    angle,
                    current,
                    self._voltage_prev,
                    self.dt,
                )
                ref, delta_dot = bike.steer_ref_rad, bike.delta_dot_rad_s
                enable = True
                if bike.fallen:
                    self._latch(
                        FaultCode.VIRTUAL_BIKE_FELL,
                        f"roll {bike.roll_rad:.2f} rad beyond {s.bike.roll_limit_rad} rad",
                        t,
                    )
            elif self._mode is Mode.IDENTIFY:
                voltage, enable = self._identification_tick(t, angle, current)

        if self._mode is Mode.RUN and m is not None and s.safety.delay_check:
            self._check_delay(fresh, m, t)

        # ---- safety stage: clamp, slew, and zero on any latched state
        if self._mode in (Mode.FAULT, Mode.ESTOP, Mode.IDLE) or m is None:
            voltage, enable = 0.0, False  # straight to zero: the slew limit never delays safety
        else:
            lim = s.safety.voltage_limit_v
            voltage = min(max(voltage, -lim), lim)
            step = s.safety.slew_rate_v_per_s * self.dt
            voltage = min(max(voltage, self._voltage_prev - step), self._voltage_prev + step)
        if self._mode is Mode.ESTOP:
            self.rig.send_estop()
        self.rig.write_command(voltage, enable)
        self._voltage_prev = voltage
        if self._mode is Mode.IDENTIFY and self._capture is not None and m is not None:
            # after the safety stage: the regression needs the voltage really commanded
            self._capture.record(self._ident_index - 1, t, voltage, m.angle_rad, m.current_a)
        if t - self._last_heartbeat_s >= HEARTBEAT_PERIOD_S - 1e-9:
            self.rig.send_heartbeat(self._mode.value)
            self._last_heartbeat_s = t

        # ---- telemetry
        sample = self._make_sample(t, m, est, voltage, ref, delta_dot, bike, lateness_s)
        self.ring.append(sample)
        self._seq += 1
        self.status = self._snapshot(t)
        return sample

    # ----------------------------------------------------------------- pieces of the tick
    def _make_sample(
        self,
        t: float,
        m: RigMeasurement | None,
        est: Estimates | None,
        voltage: float,
        ref: float,
        delta_dot: float,
        bike: haptic.HapticOutputs | None,
        lateness_s: float,
    ) -> TelemetrySample:
        nan = math.nan
        kind = self._design.observer_kind
        return TelemetrySample(
            seq=self._seq,
            time_s=t,
            steer_angle_rad=m.angle_rad if m else nan,
            steer_ref_rad=ref,
            steer_ref_rate_rad_s=delta_dot,
            steer_velocity_rad_s=est.velocity_rad_s if est else nan,
            motor_current_a=m.current_a if m else nan,
            motor_voltage_v=voltage,
            rider_torque_nm=est.active(kind) if est else nan,
            rider_torque_direct_nm=est.direct.rider_torque_nm if est else nan,
            rider_torque_luenberger_nm=est.luenberger.rider_torque_nm if est else nan,
            rider_torque_kalman_nm=est.kalman.rider_torque_nm if est else nan,
            rider_torque_band_nm=est.band(kind) if est else nan,
            stuck=est.stuck(kind) if est else False,
            rider_torque_true_nm=m.true_rider_torque_nm if m else None,
            roll_rad=bike.roll_rad if bike else 0.0,
            yaw_rad=bike.yaw_rad if bike else 0.0,
            yaw_rate_rad_s=bike.yaw_rate_rad_s if bike else 0.0,
            lateral_velocity_m_s=bike.lateral_velocity_m_s if bike else 0.0,
            speed_m_s=self._design.bike.speed_m_s,
            observer_angle_rad=est.observer_angle(kind) if est else nan,
            observer_current_a=est.observer_current(kind) if est else nan,
            mode=self._mode.value,
            fault_code=self._fault.code.value if self._fault else None,
            lateness_s=lateness_s,
            compute_s=self._last_compute_s,
        )

    def _restart_delay_check(self) -> None:
        """A new design (its plant and identified delay) or a new arm: the check starts over."""
        d = self._design
        self._delay_params = dc.delay_check_params(d.plant, self.dt, d.rig_delay_s)
        self._delay_state = dc.delay_check_initial(self._delay_params)
        self._delay_reported = 0
        self.delay_verdict = None

    def _check_delay(self, fresh: bool, m: RigMeasurement, t: float) -> None:
        """Which sample of voltage the current follows (core/delay_check.py). A confirmed
        mismatch is an event; one the running loop does not hold (``held_late_samples``, the
        loop check at that delay) is a DELAY_MISMATCH fault: the motor stops before the
        oscillation an unstable loop would build up."""
        p = self._delay_params
        if not fresh:  # no new measurement: nothing to correlate, keep the voltage history
            self._delay_state = dc.delay_check_skip(p, self._delay_state, self._voltage_prev)
            return
        self._delay_state, verdict = dc.delay_check_step(
            p, self._delay_state, self._voltage_prev, m.angle_rad, m.current_a
        )
        self.delay_verdict = verdict
        if not verdict.confirmed:
            return
        offset = verdict.best_offset
        held = offset in self._design.held_late_samples
        text = (
            f"the current follows the voltage {offset:+d} sample(s) from the identified delay: "
            f"measurement ≈ {verdict.measured_delay_s * 1e3:.0f} ms late, identified "
            f"{p.delay_s * 1e3:.1f} ms (correlation {verdict.correlation(offset):.3f} against "
            f"{verdict.correlation(0):.3f})"
        )
        if offset != self._delay_reported:
            self._delay_reported = offset
            self.events.append(
                "delay_mismatch",
                text + ("; the running loop holds it" if held else "; the loop does not hold it"),
                t,
                measured_delay_s=verdict.measured_delay_s,
                identified_delay_s=p.delay_s,
                offset_samples=offset,
                held=held,
            )
        if not held:
            self._latch(FaultCode.DELAY_MISMATCH, text, t)

    def _check_operator(self, t: float) -> None:
        """Deadman: RUN and IDENTIFY stop by the loop's own judgement when the operator's
        heartbeats stop (IDLE, FAULT and ESTOP need nobody). The motor goes to zero this tick.
        A lease that lapses, in any mode, is an ``operator_lost`` event. A host stall of the
        loop itself is not counted against the operator (``OperatorLease.judge``)."""
        alive = self.operator.judge(self._period_ns)
        if alive != self._operator_alive:
            self._operator_alive = alive
            if not alive:
                view = self.operator.view()
                self.events.append(
                    "operator_lost",
                    f"operator {view.holder or '?'}: "
                    f"no heartbeat for {self.operator.timeout_s:g} s",
                    t,
                    holder=view.holder,
                )
        if self._mode not in (Mode.RUN, Mode.IDENTIFY) or alive:
            return
        age = self.operator.age_ns()
        since = "never" if age is None else f"for {age / 1e9:.3f} s"
        if self.operator.stall_credit_s > 0:
            since += f", {self.operator.stall_credit_s:.3f} s of it a host stall"
        self._latch(
            FaultCode.OPERATOR_LOST,
            f"no operator heartbeat {since} (limit {self.operator.timeout_s:g} s)",
            t,
        )

    def _require_operator(self, what: str) -> None:
        if not self.operator.alive():
            raise cmd.CommandRefusedError("no_operator", self.operator.refusal(what))

    def _check_measurement(self, angle: float, current: float, velocity: float, t: float) -> None:
        sf = self.settings.safety
        if not (math.isfinite(angle) and math.isfinite(current)):
            self._latch(FaultCode.SENSOR_NON_FINITE, f"angle {angle}, current {current}", t)
        elif abs(current) > sf.current_trip_a:
            self._latch(
                FaultCode.OVERCURRENT, f"|i| = {abs(current):.2f} A > {sf.current_trip_a} A", t
            )
        elif abs(angle) > sf.steer_trip_rad:
            self._latch(
                FaultCode.STEER_ANGLE_LIMIT,
                f"|θ_h| = {abs(angle):.3f} rad > {sf.steer_trip_rad}",
                t,
            )
        elif abs(velocity) > sf.steer_velocity_trip_rad_s:
            self._latch(
                FaultCode.STEER_VELOCITY_LIMIT,
                f"|θ̇_h| = {abs(velocity):.2f} rad/s > {sf.steer_velocity_trip_rad_s}",
                t,
            )

    def _condition_holds(self, fault: Fault) -> bool:
        """Whether the cause of a latched fault is still present (reset is refused if so).

        Faults of the data path need *new* evidence: a measurement (and, where the drive's
        state matters, a status frame) received after the fault was latched."""
        code = fault.code
        m = self._last_measurement
        sf = self.settings.safety
        status = self._reading.status
        bus_state = self._reading.bus_state or BusState.ACTIVE
        new_measurement = m is not None and m.sample_index != self._latch_sample_index
        new_status = status is not None and status.rx_time_ns != self._latch_status_rx_ns
        if code is FaultCode.SENSOR_STALE:
            return not (new_measurement and new_status)
        if code is FaultCode.BUS_OFF:
            return bus_state is BusState.BUS_OFF or not (new_measurement and new_status)
        if code is FaultCode.BUS_ERROR_PASSIVE:
            return bus_state is not BusState.ACTIVE
        if code is FaultCode.STEER_ANGLE_LIMIT:
            return m is None or abs(m.angle_rad) > sf.steer_trip_rad
        if code is FaultCode.OVERCURRENT:
            return m is None or abs(m.current_a) > sf.current_trip_a
        if code is FaultCode.DRIVE_FAULT:  # any flag: the status describes the last 100 ms
            return not new_status or status is None or bool(status.faults) or status.in_fault
        if code is FaultCode.DRIVE_WATCHDOG:
            return not new_status or status is None or status.in_fault
        return False

    def _latch(self, code: FaultCode, reason: str, t: float | None = None) -> None:
        if t is None:
            t = self.status.time_s
        self.fault_counts[code.value] = self.fault_counts.get(code.value, 0) + 1
        if self._mode is Mode.ESTOP:
            return  # e-stop outranks every fault; the fault is counted, not latched
        if self._mode is Mode.FAULT:
            return  # first fault wins; later ones are counted
        fault = Fault(code=code, reason=reason, time_s=t, mode_before=self._mode.value)
        self._abort_identification("fault: " + code.value)
        self._mark_latch()
        self._fault = fault
        self.fault_history.append(fault)
        self._mode = Mode.FAULT
        self._haptic_state = None
        self.events.append(
            "fault", f"{code.value}: {reason}", t, code=code.value, mode_before=fault.mode_before
        )

    def _mark_latch(self) -> None:
        """Remember the data seen at the latch: a reset needs newer data for some faults."""
        m = self._last_measurement
        status = self._reading.status
        self._latch_sample_index = m.sample_index if m is not None else -1
        self._latch_status_rx_ns = status.rx_time_ns if status is not None else None

    def _enter_estop(self, t: float) -> None:
        self.fault_counts[FaultCode.ESTOP.value] = (
            self.fault_counts.get(FaultCode.ESTOP.value, 0) + 1
        )
        if self._mode is Mode.ESTOP:
            return
        fault = Fault(
            code=FaultCode.ESTOP,
            reason="emergency stop requested",
            time_s=t,
            mode_before=self._mode.value,
        )
        self._abort_identification("emergency stop")
        # an e-stop on top of a held fault must not hide it: reset checks it again
        self._underlying_fault = self._fault if self._mode is Mode.FAULT else None
        if self._underlying_fault is None:
            self._mark_latch()
        self._fault = fault
        self.fault_history.append(fault)
        self._mode = Mode.ESTOP
        self._haptic_state = None
        self.rig.send_estop()
        self.events.append("estop", f"E-STOP (was {fault.mode_before})", t)

    # ----------------------------------------------------------------- identification
    def _identification_tick(self, t: float, angle: float, current: float) -> tuple[float, bool]:
        plan, cap = self._plan, self._capture
        assert plan is not None and cap is not None
        k = self._ident_index
        if k >= plan.n_samples:
            self._finish_identification()
            return 0.0, False
        # Excitation plus a weak centring term: eq. (7) holds for any applied u, so the
        # regression uses the voltage actually applied and the centring costs nothing.
        voltage = float(plan.voltage_v[k]) - plan.centering_kp_v_per_rad * angle
        lim = self.settings.safety.voltage_limit_v
        voltage = min(max(voltage, -lim), lim)
        self._ident_index = k + 1
        return voltage, True

    def _finish_identification(self) -> None:
        cap = self._capture
        if cap is not None:
            self.events.append(
                "identification_end",
                f"identification {cap.run_id}: excitation done",
                self.status.time_s,
                run_id=cap.run_id,
                outcome="done",
            )
        self._plan = None
        self._capture = None
        self._mode = Mode.IDLE
        if cap is not None:
            cap.finished = True
            if self._on_identification_done is not None:
                self._on_identification_done(cap)  # must not block: it hands off to a worker

    def _abort_identification(self, why: str) -> None:
        if self._capture is not None:
            self._capture.aborted = why
            cap = self._capture
            self.events.append(
                "identification_end",
                f"identification {cap.run_id} aborted: {why}",
                self.status.time_s,
                run_id=cap.run_id,
                outcome="aborted",
            )
            self._plan = None
            self._capture = None
            if self._on_identification_done is not None:
                self._on_identification_done(cap)

    # ----------------------------------------------------------------- commands
    def _drain_commands(self, t: float) -> None:
        while True:
            try:
                c = self._commands.get_nowait()
            except queue.Empty:
                return
            if not c.future.set_running_or_notify_cancel():
                self.commands_cancelled += 1  # the caller gave up (503): never applied late
                continue
            try:
                result = self._apply(c, t)
            except cmd.CommandRefusedError as exc:
                c.future.set_exception(exc)
            except Exception as exc:
                log.exception("command %r raised", c)
                c.future.set_exception(exc)
            else:
                c.mode_after = self._mode.value  # the status snapshot lags to the tick's end
                c.future.set_result(result)

    def _apply(self, c: cmd.Command, t: float) -> Any:
        mode = self._mode
        if isinstance(c, cmd.Arm):
            if mode is Mode.RUN:
                return "already armed"
            if mode is not Mode.IDLE:
                raise cmd.CommandRefusedError(
                    "not_idle", f"arm needs IDLE, the console is in {mode}"
                )
            m = self._last_measurement
            if m is None:
                raise cmd.CommandRefusedError("no_measurement", "no measurement from the rig yet")
            self._require_operator("arm")
            status = self._reading.status
            if status is not None and status.in_fault:
                faults = ", ".join(sorted(status.faults)) or "no fault flags"
                raise cmd.CommandRefusedError(
                    "drive_fault", f"the drive reports {status.state} ({faults})"
                )
            self._haptic_state = haptic.haptic_initial(
                m.angle_rad, m.current_a, self._design.bank, self._design.bike
            )
            self._mode = Mode.RUN
            self._restart_delay_check()
            self.events.append("arm", "armed: IDLE → RUN", t)
            return "armed"
        if isinstance(c, cmd.Disarm):
            if mode in (Mode.RUN, Mode.IDENTIFY):
                self._abort_identification("disarmed")
                self._mode = Mode.IDLE
                self._haptic_state = None
                self.events.append("disarm", f"disarmed: {mode.value} → IDLE", t)
            return "disarmed"
        if isinstance(c, cmd.ResetBike):
            if mode in (Mode.FAULT, Mode.ESTOP):
                self._reset_latch(t)
                self.events.append("bike_reset", "bike upright", t)
                return "reset: bike upright, IDLE"
            if mode is Mode.RUN and self._last_measurement is not None:
                # upright and straight again; the reference blends from the bar's angle
                if self._haptic_state is None:
                    m = self._last_measurement
                    self._haptic_state = haptic.haptic_initial(
                        m.angle_rad, m.current_a, self._design.bank, self._design.bike
                    )
                else:
                    self._haptic_state = haptic.reset_bike(
                        self._haptic_state, self._last_measurement.angle_rad, self._design.bike
                    )
            self.events.append("bike_reset", "bike upright", t)
            return "bike upright"
        if isinstance(c, cmd.Reset):
            if mode not in (Mode.FAULT, Mode.ESTOP):
                return "nothing to reset"
            self._reset_latch(t)
            return "reset"
        if isinstance(c, cmd.SetSpeed):
            if c.bike_model.vehicle != self._design.bike.vehicle and mode in (
                Mode.RUN,
                Mode.IDENTIFY,
            ):
                raise cmd.CommandRefusedError(
                    "disarm_first", "the vehicle changes only when disarmed; nothing changed"
                )
            self._design = replace(
                self._design, bike=c.bike_model, held_late_samples=c.held_late_samples
            )
            return "speed set"  # the bike state keeps its meaning across speeds
        if isinstance(c, cmd.ApplyDesign):
            self._swap_design(c.design)
            if c.applied is not None:
                self.applied = c.applied  # the same step as the design: one truth for reads
            return "applied"
        if isinstance(c, cmd.SetRider):
            rider = self.rig.rider
            if rider is None:
                raise cmd.CommandRefusedError(
                    "not_simulated", "the virtual rider exists only on the simulated rig"
                )
            rider.set_rider(c.profile)
            return "rider set"
        if isinstance(c, cmd.StartIdentification):
            if self._capture is not None:
                raise cmd.CommandRefusedError(
                    "identification_active", "an identification run is active"
                )
            if mode is not Mode.IDLE:
                raise cmd.CommandRefusedError(
                    "not_idle", f"identification needs IDLE, the console is in {mode}"
                )
            if self._last_measurement is None:
                raise cmd.CommandRefusedError("no_measurement", "no measurement from the rig yet")
            self._require_operator("identification")
            self._plan = c.plan
            self._capture = IdentificationCapture.for_plan(c.plan)
            self._ident_index = 0
            self._mode = Mode.IDENTIFY
            self.events.append(
                "identification_start",
                f"identification {c.plan.run_id} started",
                t,
                run_id=c.plan.run_id,
            )
            return "started"
        if isinstance(c, cmd.AbortIdentification):
            if self._capture is None or self._capture.run_id != c.run_id:
                raise cmd.CommandRefusedError("not_active", f"run {c.run_id} is not active")
            self._abort_identification("aborted by the operator")
            self._mode = Mode.IDLE
            return "aborted"
        raise TypeError(f"unknown command {c!r}")

    def _reset_latch(self, t: float) -> None:
        """FAULT/ESTOP → IDLE, refused (nothing changed) while a latched cause still holds."""
        assert self._fault is not None
        for held in (self._fault, self._underlying_fault):
            if held is not None and self._condition_holds(held):
                raise cmd.CommandRefusedError(
                    "cause_present", f"{held.code} still holds: {held.remedy}"
                )
        self.events.append("reset", f"reset: {self._fault.code.value} cleared → IDLE", t)
        self._fault = None
        self._underlying_fault = None
        self._mode = Mode.IDLE

    def _swap_design(self, new: ControlDesign) -> None:
        """Bumpless: estimators restart from the current measurement and torque estimate, the
        PID's integrator is shifted so the next output is continuous."""
        old = self._design
        m = self._last_measurement
        if self._est_state is not None and m is not None and new.estimators is not old.estimators:
            self._est_state = estimators_initial(
                new.estimators,
                m.angle_rad,
                m.current_a,
                torque_nm=self._estimates.active(old.observer_kind) if self._estimates else 0.0,
            )
        if self._haptic_state is not None and m is not None:
            self._haptic_state = haptic.retune(
                self._haptic_state, old.pid, new.pid, m.angle_rad, self.dt, bike=old.bike
            )
            if new.bank.transparency is not old.bank.transparency:
                self._haptic_state = haptic.redesign_transparency(
                    self._haptic_state, new.bank, m.angle_rad, m.current_a
                )
            if new.bank.kind != old.bank.kind:  # the new one takes over from where the bar is
                self._haptic_state = haptic.restart_blend(self._haptic_state, m.angle_rad, old.bike)
        self._design = replace(new, bike=old.bike) if new.bike is None else new
        self._restart_delay_check()

    # ----------------------------------------------------------------- status
    def _snapshot(self, t: float) -> StatusSnapshot:
        status = self._reading.status
        plan = self._plan
        return StatusSnapshot(
            mode=self._mode,
            fault=self._fault,
            speed_m_s=self._design.bike.speed_m_s,
            rig_kind=self.rig.kind,
            rate_hz=self.rate_hz,
            time_s=t,
            seq=self._seq - 1,
            observer_kind=self._design.observer_kind,
            identification_run_id=plan.run_id if plan else None,
            identification_progress=(self._ident_index / plan.n_samples) if plan else None,
            drive_state=status.state if status else None,
            loop_running=self.running,
        )
