"""The handlebar position controllers, one registry: ``paper`` (eq. 14-16) and ``transparent``.

Both run every sample while the console is in RUN, so switching between them is bumpless:
the transparency controller's disturbance observer only needs the measurements and the voltage
really applied, and the inactive PID's integral is kept at the value that would reproduce the
applied voltage (back-calculation), so either can take over at any sample.

Pure: frozen designs, explicit state, :func:`controller_step`. The linear realization of the
active one (:func:`realization`) is what core.haptic_analysis closes the loop with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core import pid as pid_mod
from core import transparency as tr
from core.handlebar import HandlebarParams
from core.haptic_analysis import ControllerRealization
from core.registry import Registry


@dataclass(frozen=True)
class ControllerInfo:
    """What a kind needs and offers (read by the API and the dashboard, no ``hasattr``)."""

    uses_reference_preview: bool  # needs δ_{k+1|k} from the bike model
    uses_current: bool  # reads the measured motor current
    gain_names: tuple[str, ...]


# "paper" first: the registry's default, as in the settings (docs/haptic.md says why)
CONTROLLERS: Registry[ControllerInfo] = Registry("controller")
CONTROLLERS.register(
    "paper",
    ControllerInfo(
        uses_reference_preview=False,
        uses_current=False,
        gain_names=("kp", "ki", "kd", "derivative_filter_s", "output_limit_v"),
    ),
    label="PID (paper, eq. 14-16)",
    description="The paper's plain PID on δ − θ_h.",
)
CONTROLLERS.register(
    "transparent",
    ControllerInfo(
        uses_reference_preview=True,
        uses_current=True,
        gain_names=(
            "tracking_time_constant_s",
            "dob_bandwidth_hz",
            "dob_order",
            "output_limit_v",
            "horizon_samples",
            "velocity_feedback",
            "command_smoothing",
        ),
    ),
    label="Transparency (DOB + model inversion)",
    description=(
        "Disturbance observer cancels the rider torque and friction; the exact discrete handlebar "
        "model is inverted so θ_h lands on the bike's predicted δ (docs/haptic.md)."
    ),
)


@dataclass(frozen=True, eq=False)
class ControllerBank:
    """Both designed controllers and which one drives the motor."""

    kind: str
    pid: pid_mod.PidGains
    transparency: tr.TransparencyController

    def __post_init__(self) -> None:
        CONTROLLERS.entry(self.kind)  # raises UnknownKindError listing the known kinds


def design_bank(
    kind: str,
    plant: HandlebarParams,
    dt: float,
    pid_gains: pid_mod.PidGains,
    transparency_gains: tr.TransparencyGains,
    encoder_quantum_rad: float = 0.0,
    delay_s: float = 0.0,
) -> ControllerBank:
    """Design both for ``plant`` at ``dt``; ValueError on an impossible specification.
    The transparency controller ignores moves below half an encoder count and is designed
    for the measurement ``delay_s`` late (the identified command→measurement delay)."""
    return ControllerBank(
        kind=kind,
        pid=pid_gains,
        transparency=tr.design_transparency(
            plant,
            dt,
            transparency_gains,
            deadband_rad=0.5 * encoder_quantum_rad,
            delay_s=delay_s,
        ),
    )


@dataclass(frozen=True)
class ControllerState:
    pid: pid_mod.PidState
    transparency: tr.TransparencyState


@dataclass(frozen=True)
class ControllerOutputs:
    voltage_v: float
    disturbance_nm: float  # the DOB's d̂ (also while the PID drives)


def controller_initial(bank: ControllerBank, angle_rad: float, current_a: float) -> ControllerState:
    return ControllerState(
        pid=pid_mod.pid_initial_state(angle_rad),
        transparency=tr.transparency_initial_state(bank.transparency, angle_rad, current_a),
    )


def controller_step(
    bank: ControllerBank,
    s: ControllerState,
    reference_rad: float,
    reference_next_rad: float,
    angle_rad: float,
    current_a: float,
    voltage_prev_v: float,
    dt: float,
) -> tuple[ControllerState, ControllerOutputs]:
    """One sample of both controllers; the active kind's voltage is the output."""
    pid_state, pid_voltage = pid_mod.pid_step(bank.pid, s.pid, reference_rad, angle_rad, dt)
    tr_state, tr_out = tr.transparency_step(
        bank.transparency,
        s.transparency,
        reference_rad,
        reference_next_rad,
        angle_rad,
        current_a,
        voltage_prev_v,
    )
    if bank.kind == "paper":
        voltage = pid_voltage
    else:
        voltage = tr_out.voltage_v
        # inactive PID tracks the applied output: its integral absorbs the difference
        pid_state = pid_mod.PidState(
            integral_v=float(
                np.clip(
                    pid_state.integral_v + (voltage - pid_voltage),
                    -bank.pid.output_limit_v,
                    bank.pid.output_limit_v,
                )
            ),
            derivative_v=pid_state.derivative_v,
            prev_measurement_rad=pid_state.prev_measurement_rad,
        )
    return ControllerState(pid_state, tr_state), ControllerOutputs(
        voltage_v=float(voltage), disturbance_nm=tr_out.disturbance_nm
    )


def realization(bank: ControllerBank, dt: float) -> ControllerRealization:
    """Linear realization of the active controller (unsaturated)."""
    if bank.kind == "paper":
        return ControllerRealization(*pid_mod.linear_realization(bank.pid, dt))
    return ControllerRealization(*tr.linear_realization(bank.transparency))
