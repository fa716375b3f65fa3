"""The console: builds the rig, the designed blocks, the loop, the recorder, the
identification manager and the 3D viewer from the settings, and offers the operations the API
and the CLI need. It owns every thread of the service; ``stop()`` leaves the motor at zero."""

from __future__ import annotations

import gc
import logging
import math
import sys
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from backend import __version__
from backend.control import commands as cmd
from backend.control.blocks import ControlDesign, ObserverConfig, build_design, observer_poles
from backend.control.identification_manager import IdentificationManager
from backend.control.parameters import ParameterSet, ParameterStore, table1
from backend.control.recorder import Recorder
from backend.control.runtime import ControlRuntime
from backend.control.telemetry import TelemetrySample
from backend.errors import CountersteerError
from backend.rig.base import Rig
from backend.rigfile import RigConstants, default_rig_constants, load_handlebar_toml
from backend.settings import Settings
from backend.sharp_config import load_sharp_params
from core import pid, sharp
from core.handlebar import HandlebarParams
from core.rider import RiderProfile

log = logging.getLogger(__name__)
COMMAND_TIMEOUT_PERIODS = 50


class ConsoleError(CountersteerError):
    """A refused console operation (``code`` machine-readable, ``status`` the HTTP status)."""


def make_rig(settings: Settings, lockstep: bool = False) -> Rig:
    """The rig named in the settings; stale-frame timeouts follow the loop's watchdog."""
    from backend.rig.can_rig import CanRigConfig

    period = 1.0 / settings.loop.rate_hz
    stale_s = (settings.rig.stale_periods + 0.5) * period
    if settings.rig.kind == "simulated":
        from backend.rig.sim_drive import SimDriveConfig
        from backend.rig.simulated import SimulatedRig

        return SimulatedRig(
            lockstep=lockstep,
            drive_config=SimDriveConfig(
                period_s=period, watchdog_periods=settings.rig.sim_drive_watchdog_periods
            ),
            rig_config=CanRigConfig(measurement_timeout_s=stale_s),
        )
    from backend.rig.can_rig import CanRig

    return CanRig(
        CanRigConfig(
            interface=settings.rig.can_interface,
            channel=settings.rig.can_channel,
            bitrate=settings.rig.can_bitrate,
            measurement_timeout_s=stale_s,
        )
    )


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
        self.param_store = ParameterStore(self.data_dir)
        self.parameters: ParameterSet = self.param_store.load() or table1()
        self.gains = pid.PidGains(**settings.pid.model_dump())
        self.observer_config = ObserverConfig(
            kind=settings.observer.kind,
            settling_time_s=settings.observer.settling_time_s,
            overshoot=settings.observer.overshoot,
            poles=None,
        )
        design = self._design(
            self.parameters, self.gains, self.observer_config, settings.bike.speed_m_s
        )
        self.rig = rig if rig is not None else make_rig(settings, lockstep=lockstep)
        self.identification = IdentificationManager(self)
        self.runtime = ControlRuntime(
            settings, self.rig, design, on_identification_done=self.identification.on_capture
        )
        self.recorder = Recorder(self.runtime.ring, self.data_dir, sidecar=self.sidecar)
        self.viewer: Any = None
        self.viser_port: int | None = None
        self._with_viewer = with_viewer
        self.lockstep = lockstep

    # ------------------------------------------------------------------ life cycle
    def start(self, viser_host: str | None = None, viser_port: int | None = None) -> None:
        """The viewer first (viser's start-up is slow and must not land on a running loop),
        then the loop."""
        sys.setswitchinterval(self.settings.loop.switch_interval_s)
        if self._with_viewer:
            from backend.viewer import BikeViewer

            self.viewer = BikeViewer(
                latest=self.runtime.ring.latest, sharp_params=self.sharp_params
            )
            self.viser_port = self.viewer.start(
                viser_host or self.settings.server.host,
                self.settings.server.viser_port if viser_port is None else viser_port,
            )
        # Everything built so far (modules, configs, designs) lives as long as the process:
        # move it out of the collector's sight, so full collections stay short (measured here:
        # a 48 ms gen-2 pause without this, 1.5 ms with it).
        gc.collect()
        gc.freeze()
        if not self.lockstep:
            self.runtime.start()

    def stop(self) -> None:
        """Motor to zero, recording closed, threads stopped. Safe to call twice."""
        try:
            self.runtime.stop()
        finally:
            self.recorder.close()
            self.identification.close()
            if self.viewer is not None:
                self.viewer.stop()
                self.viewer = None
            self.rig.close()

    # ------------------------------------------------------------------ helpers
    @property
    def plant(self) -> HandlebarParams:
        return self.parameters.plant(self.rig_constants)

    def _design(
        self, params: ParameterSet, gains: pid.PidGains, obs: ObserverConfig, speed_m_s: float
    ) -> ControlDesign:
        return build_design(
            plant=params.plant(self.rig_constants),
            dt=self.dt,
            gains=gains,
            observer=obs,
            bike=sharp.discretize(self.sharp_params, speed_m_s, self.dt),
            sensors=self.sensor_config,
            torque_random_walk_nm_per_sqrt_s=self.settings.observer.torque_random_walk_nm_per_sqrt_s,
            direct_cutoff_hz=self.settings.direct.derivative_cutoff_hz,
        )

    def _run(self, command: cmd.Command) -> Any:
        """Submit a command, wait for the loop to take it, return its result."""
        self.runtime.submit(command)
        if self.lockstep:  # no threads: run the drive and the loop until the command is taken
            for _ in range(COMMAND_TIMEOUT_PERIODS):
                self.rig.advance()  # type: ignore[attr-defined]
                self.runtime.tick()
                if command.future.done():
                    break
        try:
            return command.future.result(timeout=COMMAND_TIMEOUT_PERIODS * self.dt + 1.0)
        except cmd.CommandRefusedError as exc:
            raise ConsoleError(exc.code, str(exc)) from None
        except FutureTimeout:
            raise ConsoleError(
                "loop_not_responding", "the control loop did not answer", 503
            ) from None

    def latest(self) -> TelemetrySample | None:
        return self.runtime.ring.latest()

    # ------------------------------------------------------------------ operations
    def _mode_command(self, command: cmd.Command) -> tuple[str, str]:
        """(message, mode right after the command): the status snapshot lags to the tick's end."""
        message = self._run(command)
        return message, command.mode_after or self.runtime.status.mode.value

    def arm(self) -> tuple[str, str]:
        return self._mode_command(cmd.Arm())

    def disarm(self) -> tuple[str, str]:
        return self._mode_command(cmd.Disarm())

    def estop(self) -> None:
        self.runtime.request_estop()

    def reset(self) -> tuple[str, str]:
        return self._mode_command(cmd.Reset())

    def set_speed(self, speed_m_s: float) -> float:
        b = self.settings.bike
        if not (math.isfinite(speed_m_s) and b.min_speed_m_s <= speed_m_s <= b.max_speed_m_s):
            raise ConsoleError(
                "speed_out_of_range",
                f"speed must be within [{b.min_speed_m_s}, {b.max_speed_m_s}] m/s",
                422,
            )
        model = sharp.discretize(self.sharp_params, float(speed_m_s), self.dt)
        self._run(cmd.SetSpeed(speed_m_s=float(speed_m_s), bike_model=model))
        return float(speed_m_s)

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

    def set_gains(self, **changes: float) -> pid.PidGains:
        try:
            new = replace(self.gains, **changes)
        except (TypeError, ValueError) as exc:
            raise ConsoleError("validation_error", str(exc), 422) from None
        self.check_gains(new)
        design = replace(self.runtime.design, pid=new)
        self._run(cmd.ApplyDesign(design=design))
        self.gains = new
        return new

    def set_observer(self, config: ObserverConfig) -> ObserverConfig:
        if config.kind not in ("luenberger", "kalman"):
            raise ConsoleError("validation_error", f"unknown observer kind {config.kind!r}", 422)
        current = self.runtime.design
        if replace(config, kind=self.observer_config.kind) == self.observer_config:
            # only the active kind changes: both observers already run, nothing restarts
            self._run(cmd.ApplyDesign(design=replace(current, observer_kind=config.kind)))
            self.observer_config = config
            return config
        try:
            design = self._design(
                self.parameters, self.gains, config, self.runtime.design.bike.speed_m_s
            )
        except ValueError as exc:
            raise ConsoleError("observer_design_failed", str(exc), 422) from None
        design = replace(design, bike=self.runtime.design.bike)
        self._run(cmd.ApplyDesign(design=design))
        self.observer_config = config
        return config

    def observer_poles(self) -> list[complex]:
        return observer_poles(self.runtime.design)

    def set_rider(self, profile: RiderProfile) -> RiderProfile:
        if not hasattr(self.rig, "set_rider"):
            raise ConsoleError(
                "not_simulated", "the virtual rider exists only on the simulated rig"
            )
        self._run(cmd.SetRider(profile=profile))
        return profile

    def inject_fault(self, kind: str, frames: list[str], count: int | None, delay: int) -> None:
        """Simulated rig only: break the drive's side of the bus (fault-injection tests)."""
        if not hasattr(self.rig, "inject"):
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
        self.rig.inject(injection)

    def clear_faults(self) -> None:
        if not hasattr(self.rig, "clear_injections"):
            raise ConsoleError("not_simulated", "fault injection exists only on the simulated rig")
        self.rig.clear_injections()

    def apply_parameters(self, params: ParameterSet) -> ParameterSet:
        """Redesign observers for new parameters, keep the gains only if still stable, save."""
        try:
            plant = params.plant(self.rig_constants)
        except ValueError as exc:
            raise ConsoleError("bad_parameters", str(exc), 422) from None
        poles = pid.closed_loop_poles(plant, self.gains, self.dt)
        if not pid.is_stable(poles):
            raise ConsoleError(
                "unstable_gains",
                "refused: the current PID gains would be unstable with these parameters",
                409,
                closed_loop_poles=[complex(p) for p in poles],
            )
        design = self._design(
            params, self.gains, self.observer_config, self.runtime.design.bike.speed_m_s
        )
        design = replace(design, bike=self.runtime.design.bike)
        self._run(cmd.ApplyDesign(design=design, parameters=params))
        self.param_store.save(params)
        self.parameters = params
        return params

    def sidecar(self) -> dict[str, Any]:
        return {
            "software": {"name": "countersteer", "version": __version__},
            "config": self.settings.model_dump(mode="json", exclude={"server": {"token"}}),
            "rig_kind": self.rig.kind,
            "rig_constants": self.rig_constants.__dict__,
            "parameters": self.parameters.as_dict(self.rig_constants),
            "gains": self.gains.__dict__,
            "observer": self.observer_config.as_dict(),
            "rate_hz": self.settings.loop.rate_hz,
        }
