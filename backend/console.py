"""The console: builds the rig, the designed blocks, the loop, the recorder, the
identification manager and the 3D viewer from the settings, and offers the operations the API
and the CLI need. It owns every thread of the service; ``stop()`` leaves the motor at zero."""

from __future__ import annotations

import gc
import logging
import math
import sys
import threading
import time
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from backend import __version__
from backend.control import commands as cmd
from backend.control.blocks import (
    ControlDesign,
    ObserverConfig,
    build_design,
    controller_from_settings,
    design_bank_like,
    loop_stability,
    observer_poles,
    with_held_delays,
)
from backend.control.events import EventLog
from backend.control.identification_manager import IdentificationManager
from backend.control.operator import LeaseView, OperatorLease
from backend.control.parameters import ParameterSet, ParameterStore, table1
from backend.control.recorder import Recorder
from backend.control.runtime import ControlRuntime
from backend.control.telemetry import TelemetrySample
from backend.errors import CountersteerError
from backend.rig.base import Rig
from backend.rigfile import RigConstants, default_rig_constants, load_handlebar_toml
from backend.settings import Settings
from backend.sharp_config import load_sharp_params
from backend.timing import single_threaded_blas
from core import pid
from core import vehicle as vh
from core.handlebar import HandlebarParams
from core.haptic_analysis import LoopStability
from core.rider import RiderProfile
from core.transparency import TransparencyGains

log = logging.getLogger(__name__)
COMMAND_TIMEOUT_PERIODS = 50
CAN_LOG_NAME = "CAN.log"  # candump format beside RUN.csv: can.LogReader, cantools decode


class ConsoleError(CountersteerError):
    """A refused console operation (``code`` machine-readable, ``status`` the HTTP status)."""


@dataclass(frozen=True)
class AppliedSettings:
    """What the running design was built from. It travels with the design in the same
    command and the loop swaps both in one step: reads never see one without the other."""

    gains: pid.PidGains
    observer: ObserverConfig
    parameters: ParameterSet


def make_rig(settings: Settings, lockstep: bool = False) -> Rig:
    """The rig named in the settings (backend/rig/registry.py). ``lockstep`` is kept for
    callers of old: the simulated rig is always stepped (by the loop, or by the caller)."""
    from backend.rig.registry import make_rig as build

    del lockstep
    return build(settings)


class Console:
    def __init__(
        self,
        settings: Settings,
        *,
        rig: Rig | None = None,
        lockstep: bool = False,
        with_viewer: bool = True,
    ) -> None:
        self.settings = settings
        # before any design: the loop checks of every change run on the web side, and a BLAS
        # thread pool spinning there takes the cores from the control thread
        log.debug("%s", single_threaded_blas())
        self.data_dir = Path(settings.paths.data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.dt = 1.0 / settings.loop.rate_hz
        self.rig_constants: RigConstants = default_rig_constants()
        rate = self.rig_constants.rate_hz
        if rate is not None and abs(rate - settings.loop.rate_hz) > 1e-9:
            # not fatal (a 500 Hz bench run is legitimate), but the offline tools would refuse
            # this console's recordings with this rig file: say so where the operator looks
            log.warning(
                "config/rig.toml [sampling] rate_hz = %g but loop.rate_hz = %g: recordings will "
                "need a RIG.toml with rate_hz = %g for `countersteer identify/estimate`",
                rate,
                settings.loop.rate_hz,
                settings.loop.rate_hz,
            )
        self.sensor_config = load_handlebar_toml()
        self.sharp_params = load_sharp_params()
        self.vehicle_name = settings.bike.vehicle  # core.vehicle.VEHICLES; PUT /api/vehicle
        self.param_store = ParameterStore(self.data_dir)
        self.controller_kind, self.transparency_gains = controller_from_settings(settings)
        self._loop_verdict: tuple[ControlDesign, LoopStability] | None = None
        applied = AppliedSettings(
            gains=pid.PidGains(**settings.pid.model_dump()),
            observer=ObserverConfig(
                kind=settings.observer.kind,
                settling_time_s=settings.observer.settling_time_s,
                overshoot=settings.observer.overshoot,
                poles=None,
            ),
            parameters=self.param_store.load() or table1(),
        )
        design = self._design(
            applied.parameters,
            applied.gains,
            applied.observer,
            settings.bike.speed_m_s,
            delay_margin_s=settings.controller.delay_margin_s,
        )
        self.rig = rig if rig is not None else make_rig(settings, lockstep=lockstep)
        if lockstep and self.rig.stepper is None:
            raise ConsoleError(
                "not_steppable",
                f"a lockstep console needs a {self.rig.kind} "
                "rig that can be stepped (capability 'stepping')",
            )
        self.identification = IdentificationManager(self)
        # the deadman's clock: wall (monotonic) when threaded, the tick count in lockstep
        self.operator = OperatorLease(
            settings.safety.operator_timeout_s,
            clock_ns=(lambda: self.runtime.lockstep_clock_ns()) if lockstep else time.monotonic_ns,
        )
        self.events = EventLog(self.data_dir)
        self.runtime = ControlRuntime(
            settings,
            self.rig,
            with_held_delays(design),
            on_identification_done=self.identification.on_capture,
            operator=self.operator,
            events=self.events,
        )
        self.runtime.applied = applied
        # One writer of the design at a time (gains, observer, speed, parameters): build, submit,
        # wait and bookkeep under this lock (web threads only; the loop never takes it).
        self._settings_lock = threading.RLock()
        self.command_timeout_s = COMMAND_TIMEOUT_PERIODS * self.dt + 1.0
        self.lockstep_periods_per_command = COMMAND_TIMEOUT_PERIODS
        self._stopped = False
        self.recorder = Recorder(
            self.runtime.ring,
            self.data_dir,
            sidecar=self.sidecar,
            on_start=self._start_can_log,
            on_stop=self._stop_can_log,
        )
        if self.rig.rider is not None:  # the simulated balancing rider watches the virtual bike
            self.rig.rider.set_bike_source(self.runtime.bike_view)
        self.viewer: Any = None
        self.viser_port: int | None = None
        self._with_viewer = with_viewer
        from backend.viewer.replay import ViewerReplay

        self.viewer_replay = ViewerReplay()  # a recording in the 3D view (the scrubber's)
        self.lockstep = lockstep

    # ------------------------------------------------------------------ life cycle
    def start(self, viser_host: str | None = None, viser_port: int | None = None) -> None:
        """The viewer first (viser's start-up is slow and must not land on a running loop),
        then the loop."""
        sys.setswitchinterval(self.settings.loop.switch_interval_s)
        if self._with_viewer:
            from backend.viewer import BikeGeometry, BikeViewer

            # the configured vehicle's shape (a vehicle switched later keeps the first drawing)
            self.viewer = BikeViewer(
                latest=self.runtime.ring.latest,
                replay=self.viewer_replay.frame,
                geometry=BikeGeometry.of_vehicle(
                    self.vehicle_name, self.vehicle_params(self.vehicle_name)
                ),
            )
            self.viser_port = self.viewer.start(
                viser_host or self.settings.server.host,
                self.settings.server.viser_port if viser_port is None else viser_port,
            )
        # Everything built so far (modules, configs, designs) lives as long as the process:
        # move it out of the collector's sight, so full collections stay short (measured here:
        # a 48 ms gen-2 pause without this, 1.5 ms with it).
        self._report_start_up_loop()
        gc.collect()
        gc.freeze()
        if not self.lockstep:
            self.events.start()
            self.runtime.start()

    def _report_start_up_loop(self) -> None:
        """Say at start-up when the configured loop is unstable (arming it is refused)."""
        try:
            self.require_stable_loop()
        except ConsoleError as exc:
            text = f"configured loop: {exc.message}"
            log.warning("%s", text)
            self.event("unstable_loop", text)

    def stop(self, reason: str = "shutdown") -> None:
        """Motor to zero, recording closed, threads stopped. Safe to call twice.

        Driving (RUN, IDENTIFY) is ended by the e-stop first, and an open recording keeps the
        tick that carries the zero command as its last row; its sidecar's ``ended`` says
        ``reason`` (``"sigterm"``, ``"shutdown"``, ...) and that last command."""
        if self._stopped:
            return
        self._stopped = True
        try:
            self._zero_command_tick()
            self.runtime.stop()
        finally:
            self.recorder.close(ended=reason)
            self.identification.close()
            if self.viewer is not None:
                self.viewer.stop()
                self.viewer = None
            self.rig.close()
            self.events.stop()  # after the loop: its last events reach the file

    def _zero_command_tick(self) -> None:
        """Make sure a tick commanding zero is in the ring (so in any open recording) before
        the loop stops: an e-stop if the motor may be driven, then wait for that tick."""
        rt = self.runtime
        driving = rt.status.mode.value in ("RUN", "IDENTIFY")
        if driving:
            rt.request_estop()
        stepper = self.rig.stepper
        if self.lockstep and stepper is not None:  # no thread: take the tick, if it matters
            if driving or self.recorder.active is not None:
                stepper.advance()
                rt.tick()
            return
        if not rt.running:
            return
        head = rt.ring.head_seq
        wait_s = max(0.25, 20 * self.dt)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            latest = rt.ring.latest()
            if latest is not None and latest.seq > head and latest.motor_voltage_v == 0.0:
                return
            time.sleep(self.dt / 4)
        log.error(
            "stopping: no tick commanded zero within %.2f s; the drive is zeroed directly, "
            "so the recording's last row is not that zero",
            wait_s,
        )

    # ------------------------------------------------------------------ helpers
    @property
    def gains(self) -> pid.PidGains:
        """The PID gains the loop runs (read from its design: one truth)."""
        return self.runtime.design.pid

    @property
    def observer_config(self) -> ObserverConfig:
        """The observer specification of the design the loop runs."""
        return self.runtime.applied.observer

    @property
    def parameters(self) -> ParameterSet:
        """The handlebar parameter set of the design the loop runs."""
        return self.runtime.applied.parameters

    @property
    def plant(self) -> HandlebarParams:
        return self.parameters.plant(self.rig_constants)

    def _design(
        self,
        params: ParameterSet,
        gains: pid.PidGains,
        obs: ObserverConfig,
        speed_m_s: float,
        *,
        controller_kind: str | None = None,
        transparency_gains: TransparencyGains | None = None,
        delay_margin_s: float | None = None,
    ) -> ControlDesign:
        """Every block for ``params`` (the controller's kind, tuning and delay margin: the
        running ones unless given)."""
        return build_design(
            plant=params.plant(self.rig_constants),
            dt=self.dt,
            gains=gains,
            observer=obs,
            bike=self._bike(self.vehicle_name, speed_m_s),
            sensors=self.sensor_config,
            torque_random_walk_nm_per_sqrt_s=self.settings.observer.torque_random_walk_nm_per_sqrt_s,
            direct_cutoff_hz=self.settings.direct.derivative_cutoff_hz,
            coulomb_nm=params.friction_nm(),
            delay_s=params.delay_s,
            controller_kind=controller_kind or self.controller_kind,
            transparency_gains=transparency_gains or self.transparency_gains,
            delay_margin_s=(
                self.runtime.design.delay_margin_s if delay_margin_s is None else delay_margin_s
            ),
        )

    def _run(self, command: cmd.Command) -> Any:
        """Submit a command, wait for the loop to take it, return its result.

        A command the loop has not taken within ``command_timeout_s`` is cancelled: the loop
        skips a cancelled command, so a 503 ``loop_not_responding`` is never applied later."""
        self.runtime.submit(command)
        stepper = self.rig.stepper
        if self.lockstep and stepper is not None:  # no threads: step drive and loop until taken
            for _ in range(self.lockstep_periods_per_command):
                stepper.advance()
                self.runtime.tick()
                if command.future.done():
                    break
        try:
            try:
                return command.future.result(timeout=self.command_timeout_s)
            except FutureTimeout:
                if command.future.cancel():
                    raise ConsoleError(
                        "loop_not_responding",
                        f"the control loop did not take the command within "
                        f"{self.command_timeout_s:g} s; it was cancelled and will not be applied",
                        503,
                    ) from None
                # the loop took it at the very instant of the timeout: it runs within the tick
                return command.future.result(timeout=self.command_timeout_s)
        except cmd.CommandRefusedError as exc:
            raise ConsoleError(exc.code, str(exc)) from None

    def event(self, event_kind: str, text: str, /, **data: Any) -> None:
        """An event of an operation done from the web/CLI side, at the loop's current time."""
        self.events.append(event_kind, text, self.runtime.status.time_s, **data)

    def latest(self) -> TelemetrySample | None:
        return self.runtime.ring.latest()

    # ------------------------------------------------------------------ operations
    def _mode_command(self, command: cmd.Command) -> tuple[str, str]:
        """(message, mode right after the command): the status snapshot lags to the tick's end."""
        message = self._run(command)
        return message, command.mode_after or self.runtime.status.mode.value

    def arm(self) -> tuple[str, str]:
        """IDLE → RUN, refused (409 ``unstable_loop``) when the running design's whole loop
        is unstable: the configured speed and controller were never a change, so no change
        check refused them (issue 12)."""
        self.require_stable_loop()
        return self._mode_command(cmd.Arm())

    def require_stable_loop(self) -> None:
        """Refuse (409) before arming a loop the whole-loop analysis finds unstable (or
        cannot analyse): change the speed, the vehicle or the controller first."""
        self.check_loop(
            self.runtime.design,
            status=409,
            refused="arm refused",
            remedy="change the speed, the vehicle or the controller",
        )

    def disarm(self) -> tuple[str, str]:
        return self._mode_command(cmd.Disarm())

    def heartbeat(self, holder: str = "operator", arrived_ns: int | None = None) -> LeaseView:
        """Renew the operator lease (the deadman of RUN and IDENTIFY). ``arrived_ns``: when the
        web server took the request up (its wait until here is measured)."""
        before = self.operator.view()
        try:
            view = self.operator.beat(holder, arrived_ns=arrived_ns)
        except ValueError as exc:
            raise ConsoleError("validation_error", str(exc), 422) from None
        if not before.alive or before.holder != holder:  # a new or returning operator
            self.event("operator_connect", f"operator {holder} connected", holder=holder)
        return view

    def show_recording_in_viewer(self, recording_id: str, time_s: float) -> dict[str, Any]:
        """The 3D view draws ``recording_id``'s row at ``time_s`` instead of the live
        telemetry (until :meth:`close_viewer_replay`); the viewer's publisher draws it."""
        if self.viewer is None:
            raise ConsoleError("viewer_off", "the 3D view is not running (--no-viewer?)")
        info = self.recorder.get(recording_id)
        return self.viewer_replay.show(recording_id, info.csv_path, time_s).as_dict()

    def close_viewer_replay(self) -> None:
        """The 3D view back to the live telemetry."""
        self.viewer_replay.close()

    def require_operator(self, what: str) -> None:
        """Refuse before side effects when no operator is live (the loop checks again)."""
        if not self.operator.alive():
            raise ConsoleError("no_operator", self.operator.refusal(what))

    def estop(self) -> None:
        self.runtime.request_estop()

    def reset(self) -> tuple[str, str]:
        return self._mode_command(cmd.Reset())

    def reset_bike(self) -> tuple[str, str]:
        """Virtual bike upright; a latched fault whose cause is gone is reset too."""
        return self._mode_command(cmd.ResetBike())

    def vehicle_params(self, name: str) -> Any:
        """The parameters of a registered vehicle: Sharp's from config/sharp1971.toml, the
        others' defaults (the Whipple benchmark bicycle of Meijaard et al. 2007, Table 1)."""
        kind = vh.VEHICLES.get(name)
        if kind.default_params is None:
            return self.sharp_params
        return kind.default_params()

    def speed_range(self, name: str) -> tuple[float, float]:
        """The speeds allowed for vehicle ``name``: the settings' range within the model's."""
        b, kind = self.settings.bike, vh.VEHICLES.get(name)
        return max(b.min_speed_m_s, kind.min_speed_m_s), min(b.max_speed_m_s, kind.max_speed_m_s)

    def _bike(self, name: str, speed_m_s: float) -> vh.DiscreteVehicle:
        return vh.discretize(name, self.vehicle_params(name), speed_m_s, self.dt)

    def set_speed(self, speed_m_s: float) -> float:
        return self.set_bike(self.vehicle_name, speed_m_s)[1]

    def set_vehicle(self, name: str) -> tuple[str, float]:
        """Switch the virtual bike (refused while armed: the bike state restarts upright)."""
        speed = self.runtime.design.bike.speed_m_s
        if name not in vh.VEHICLES:
            known = ", ".join(vh.VEHICLES.names())
            raise ConsoleError("validation_error", f"unknown vehicle {name!r}; known: {known}", 422)
        low, high = self.speed_range(name)
        return self.set_bike(name, min(max(speed, low), high))

    def set_bike(self, name: str, speed_m_s: float) -> tuple[str, float]:
        low, high = self.speed_range(name)
        if not (math.isfinite(speed_m_s) and low <= speed_m_s <= high):
            raise ConsoleError(
                "speed_out_of_range", f"speed must be within [{low:g}, {high:g}] m/s", 422
            )
        model = self._bike(name, float(speed_m_s))
        with self._settings_lock:
            # the bike is part of the loop: a speed (or vehicle) at which the running
            # controller, estimator and hands would go unstable is refused like a gain change
            checked = replace(self.runtime.design, bike=model)
            self.check_loop(checked)
            held = with_held_delays(checked).held_late_samples
            self._run(
                cmd.SetSpeed(speed_m_s=float(speed_m_s), bike_model=model, held_late_samples=held)
            )
            changed = name != self.vehicle_name
            self.vehicle_name = name
        if changed:
            self.event("vehicle", f"vehicle {name} at {speed_m_s:g} m/s", vehicle=name)
        else:
            self.event("speed", f"speed {speed_m_s:g} m/s", speed_m_s=float(speed_m_s))
        return name, float(speed_m_s)

    def check_gains(self, gains: pid.PidGains) -> list[complex]:
        try:
            poles = pid.closed_loop_poles(self.plant, gains, self.dt)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise ConsoleError(
                "unstable_gains",
                f"refused: the closed loop cannot be analysed ({exc})",
                422,
                closed_loop_poles=[],
            ) from None
        if not (np.all(np.isfinite(poles)) and pid.is_stable(poles)):
            worst = max(abs(p) for p in poles)
            raise ConsoleError(
                "unstable_gains",
                f"refused: the handlebar loop would be unstable (largest |z| = {worst:.4f} ≥ 1); "
                "nothing changed",
                422,
                closed_loop_poles=[complex(p) for p in poles],
            )
        return [complex(p) for p in poles]

    def loop_verdict(self) -> LoopStability:
        """The running design's whole-loop verdict (computed once per design, web side)."""
        return self._verdict_of(self.runtime.design)

    def check_loop(
        self,
        design: ControlDesign,
        *,
        status: int = 422,
        refused: str = "refused",
        remedy: str = "nothing changed",
    ) -> list[complex]:
        """Refuse (``status``, ``unstable_loop``, with the poles) a design whose whole loop —
        controller and feed-forward, torque estimator, bike, the hands of the grid — is
        unstable or cannot be analysed."""
        try:
            verdict = self._verdict_of(design)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise ConsoleError(
                "unstable_loop",
                f"{refused}: the loop cannot be analysed ({exc})",
                status,
                closed_loop_poles=[],
            ) from None
        if not verdict.stable:
            raise ConsoleError(
                "unstable_loop",
                f"{refused}: the haptic loop ({design.controller_kind} controller, "
                f"{design.observer_kind} estimator, bike at {design.bike.speed_m_s:g} m/s) "
                f"is unstable (largest |z| = {verdict.rig_radius:.4f} ≥ 1 beyond the bike's "
                f"own modes); {remedy}",
                status,
                closed_loop_poles=list(verdict.poles),
            )
        return list(verdict.poles)

    def _verdict_of(self, design: ControlDesign) -> LoopStability:
        """The whole-loop verdict of ``design``, computed once (designs are immutable: the
        last one analysed is kept, which is the running one after an apply)."""
        cached = self._loop_verdict
        if cached is None or cached[0] is not design:
            cached = (design, loop_stability(design))
            self._loop_verdict = cached
        return cached[1]

    def set_controller(
        self, kind: str | None = None, delay_margin_s: float | None = None, **gains: Any
    ) -> ControlDesign:
        """Switch the active controller and/or retune the transparency controller; a new
        ``delay_margin_s`` redesigns the torque estimators too (every block assumes the same
        delay). An unstable loop is refused with its poles and nothing changes."""
        with self._settings_lock:
            kind = kind or self.controller_kind
            current = self.runtime.design
            margin = current.delay_margin_s if delay_margin_s is None else delay_margin_s
            try:
                new_gains = replace(self.transparency_gains, **gains)
                if margin == current.delay_margin_s:
                    design = replace(
                        current, controllers=design_bank_like(current, kind, new_gains)
                    )
                else:
                    design = self._design(
                        self.parameters,
                        self.gains,
                        self.observer_config,
                        current.bike.speed_m_s,
                        controller_kind=kind,
                        transparency_gains=new_gains,
                        delay_margin_s=margin,
                    )
                    design = replace(design, bike=current.bike, observer_kind=current.observer_kind)
            except (TypeError, ValueError, LookupError) as exc:
                raise ConsoleError("validation_error", str(exc), 422) from None
            self.check_loop(design)
            self._apply_design(design)
            self.controller_kind, self.transparency_gains = kind, new_gains
        self.event(
            "controller",
            f"controller {kind}",
            kind=kind,
            **new_gains.as_dict(),
            delay_margin_s=margin,
        )
        return design

    def _apply_design(self, design: ControlDesign, **changes: Any) -> None:
        """Submit a design with what it was built from (``changes`` to AppliedSettings): the
        loop takes both in one step. Call with the settings lock held."""
        applied = replace(self.runtime.applied, **changes)
        design = with_held_delays(design)
        self._run(cmd.ApplyDesign(design=design, parameters=applied.parameters, applied=applied))

    def set_gains(self, **changes: float) -> pid.PidGains:
        with self._settings_lock:
            try:
                new = replace(self.gains, **changes)
            except (TypeError, ValueError) as exc:
                raise ConsoleError("validation_error", str(exc), 422) from None
            self.check_gains(new)
            design = replace(self.runtime.design, pid=new)
            if design.controller_kind == "paper":  # the PID drives: the whole loop must hold
                self.check_loop(design)
            self._apply_design(design, gains=new)
        self.event(
            "gains",
            "gains " + ", ".join(f"{k} = {v:g}" for k, v in changes.items()),
            **{k: float(v) for k, v in changes.items()},
        )
        return new

    def set_observer(self, config: ObserverConfig) -> ObserverConfig:
        if config.kind not in ("luenberger", "kalman"):
            raise ConsoleError("validation_error", f"unknown observer kind {config.kind!r}", 422)
        with self._settings_lock:
            current = self.runtime.design
            if replace(config, kind=self.observer_config.kind) == self.observer_config:
                # only the active kind changes: both observers already run, nothing restarts
                self._apply_design(replace(current, observer_kind=config.kind), observer=config)
                self.event("observer", f"observer {config.kind}", **config.as_dict())
                return config
            try:
                design = self._design(self.parameters, self.gains, config, current.bike.speed_m_s)
            except ValueError as exc:
                raise ConsoleError("observer_design_failed", str(exc), 422) from None
            design = replace(design, bike=current.bike, controllers=current.controllers)
            self.check_loop(design)
            self._apply_design(design, observer=config)
        self.event(
            "observer",
            f"observer {config.kind} redesigned (settling {config.settling_time_s:g} s)",
            **config.as_dict(),
        )
        return config

    def observer_poles(self) -> list[complex]:
        return observer_poles(self.runtime.design)

    def set_rider(self, profile: RiderProfile) -> RiderProfile:
        if self.rig.rider is None:
            raise ConsoleError(
                "not_simulated", "the virtual rider exists only on the simulated rig"
            )
        self._run(cmd.SetRider(profile=profile))
        self.event(
            "rider",
            f"rider {profile.kind} {profile.torque_nm:g} N m"
            + (" + balancing" if profile.balance else ""),
            profile=profile.kind,
            torque_nm=profile.torque_nm,
            balance=profile.balance,
        )
        return profile

    def inject_fault(self, kind: str, frames: list[str], count: int | None, delay: int) -> None:
        """Simulated rig only: break the drive's side of the bus (fault-injection tests)."""
        injector = self.rig.fault_injector
        if injector is None:
            raise ConsoleError("not_simulated", "fault injection exists only on the simulated rig")
        from backend.rig.codec import FrameName
        from backend.rig.sim_drive import FaultInjection, FaultKind

        try:
            injection = FaultInjection(
                kind=FaultKind(kind),
                frames=tuple(FrameName(f) for f in frames),
                count=count,
                delay_periods=delay,
            )
        except ValueError as exc:
            raise ConsoleError("validation_error", str(exc), 422) from None
        injector.inject(injection)

    def clear_faults(self) -> None:
        injector = self.rig.fault_injector
        if injector is None:
            raise ConsoleError("not_simulated", "fault injection exists only on the simulated rig")
        injector.clear_injections()

    def apply_parameters(self, params: ParameterSet) -> ParameterSet:
        """Redesign observers for new parameters (refused if the gains would be unstable with
        them), save, then swap: atomic, a failure changes nothing and says so."""
        try:
            plant = params.plant(self.rig_constants)
        except ValueError as exc:
            raise ConsoleError("bad_parameters", str(exc), 422) from None
        with self._settings_lock:  # the gains checked are the gains the new design gets
            poles = pid.closed_loop_poles(plant, self.gains, self.dt)
            if not pid.is_stable(poles):
                raise ConsoleError(
                    "unstable_gains",
                    "refused: the current PID gains would be unstable with these parameters",
                    409,
                    closed_loop_poles=[complex(p) for p in poles],
                )
            current = self.runtime.design
            design = self._design(params, self.gains, self.observer_config, current.bike.speed_m_s)
            # the new plant and delay redesign the estimators and the transparency controller:
            # the whole loop they make must hold, as for any other change
            self.check_loop(replace(design, bike=current.bike), status=409)
            mark = self.param_store.mark()
            # saved first, then swapped: a failed save changes nothing, a failed swap is undone
            try:
                self.param_store.save(params)
            except OSError as exc:
                raise ConsoleError(
                    "save_failed",
                    f"parameters not saved ({exc.strerror or exc}); nothing changed",
                    507,
                ) from None
            try:
                self._apply_design(replace(design, bike=current.bike), parameters=params)
            except ConsoleError:
                try:
                    self.param_store.undo(mark)
                except OSError:
                    log.exception("the previous parameter set could not be put back")
                raise
        self.event(
            "parameters",
            f"parameters J_eq = {params.inertia_kg_m2:.4g}, "
            f"β'_eq = {params.viscous_nm_s_per_rad:.4g}, β_s = {params.coulomb_nm:.4g} "
            f"(f± {params.friction_nm()[0]:.4g}/{params.friction_nm()[1]:.4g}), "
            f"delay {1e3 * params.delay_s:.3g} ms",
            **params.as_dict(),
        )
        return params

    def _start_can_log(self, folder: Path) -> dict[str, Any]:
        """The raw CAN traffic of a recording, beside RUN.csv (rigs that can capture it)."""
        traffic = self.rig.traffic
        if traffic is None:
            return {"can_log": None}
        try:
            traffic.start_capture(folder / CAN_LOG_NAME)
        except (OSError, ValueError) as exc:
            log.error("recording %s: no CAN log: %s", folder.name, exc)
            return {"can_log": None, "can_log_error": str(exc)}
        return {"can_log": CAN_LOG_NAME, "can_log_error": None}

    def _stop_can_log(self, folder: Path) -> dict[str, Any]:
        traffic = self.rig.traffic
        if traffic is None:
            return {}
        error = traffic.stop_capture(folder / CAN_LOG_NAME)
        if error is not None:
            log.error("recording %s: CAN log stopped early: %s", folder.name, error)
        return {"can_log_error": error} if error else {}

    def sidecar(self) -> dict[str, Any]:
        return {
            "software": {"name": "countersteer", "version": __version__},
            "config": self.settings.model_dump(mode="json", exclude={"server": {"token"}}),
            "rig_kind": self.rig.kind,
            "rig_constants": self.rig_constants.__dict__,
            "parameters": self.parameters.as_dict(self.rig_constants),
            "gains": self.gains.__dict__,
            "observer": self.observer_config.as_dict(),
            "controller": {
                "kind": self.controller_kind,
                **self.transparency_gains.as_dict(),
                "delay_margin_s": self.runtime.design.delay_margin_s,
                "designed_delay_s": self.runtime.design.delay_s,
                # the live delay check (docs/haptic.md): on or off, and what it tolerates
                "delay_check": self.settings.safety.delay_check,
                "held_late_samples": list(self.runtime.design.held_late_samples),
            },
            "rate_hz": self.settings.loop.rate_hz,
        }
