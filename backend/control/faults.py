"""Structured fault codes of the control service: a code, a one-line reason and a remedy."""

from __future__ import annotations

import enum
from dataclasses import dataclass


class FaultCode(enum.StrEnum):
    SENSOR_STALE = "SENSOR_STALE"
    SENSOR_NON_FINITE = "SENSOR_NON_FINITE"
    SENSOR_IMPLAUSIBLE = "SENSOR_IMPLAUSIBLE"
    FRAME_COUNTER = "FRAME_COUNTER"
    FRAME_CHECKSUM = "FRAME_CHECKSUM"
    BUS_OFF = "BUS_OFF"
    BUS_ERROR_PASSIVE = "BUS_ERROR_PASSIVE"
    BUS_SEND = "BUS_SEND"
    BUS_RECEIVE = "BUS_RECEIVE"
    DRIVE_FAULT = "DRIVE_FAULT"
    DRIVE_WATCHDOG = "DRIVE_WATCHDOG"
    OVERCURRENT = "OVERCURRENT"
    STEER_ANGLE_LIMIT = "STEER_ANGLE_LIMIT"
    STEER_VELOCITY_LIMIT = "STEER_VELOCITY_LIMIT"
    VIRTUAL_BIKE_FELL = "VIRTUAL_BIKE_FELL"
    ESTIMATOR_NON_FINITE = "ESTIMATOR_NON_FINITE"
    CONTROL_EXCEPTION = "CONTROL_EXCEPTION"
    DELAY_MISMATCH = "DELAY_MISMATCH"
    OPERATOR_LOST = "OPERATOR_LOST"
    ESTOP = "ESTOP"


REMEDIES: dict[FaultCode, str] = {
    FaultCode.SENSOR_STALE: "Check the drive is powered and the CAN cable and termination.",
    FaultCode.SENSOR_NON_FINITE: "The drive sent NaN/inf: check the encoder and current sensor.",
    FaultCode.SENSOR_IMPLAUSIBLE: "A measurement is out of range: check sensor wiring and scaling.",
    FaultCode.FRAME_COUNTER: "Frames are lost or repeated: check bus load and the drive firmware.",
    FaultCode.FRAME_CHECKSUM: "Frames are corrupted: check wiring, termination and the DBC.",
    FaultCode.BUS_OFF: "The CAN controller went bus-off: fix the bus, then restart the interface.",
    FaultCode.BUS_ERROR_PASSIVE: "Many CAN errors: check termination, bitrate and cabling.",
    FaultCode.BUS_SEND: "Commands cannot be sent: check the interface and txqueuelen.",
    FaultCode.BUS_RECEIVE: "The bus cannot be read: check the interface.",
    FaultCode.DRIVE_FAULT: "The drive reports a fault: read its status and clear it at the drive.",
    FaultCode.DRIVE_WATCHDOG: "The drive stopped on its watchdog: the console's commands stopped.",
    FaultCode.OVERCURRENT: "Motor current above the trip level: check for a jam or a hard grip.",
    FaultCode.STEER_ANGLE_LIMIT: "Handlebar beyond its trip angle: centre it by hand, then reset.",
    FaultCode.STEER_VELOCITY_LIMIT: "Handlebar turned too fast: check the gains and the grip.",
    FaultCode.VIRTUAL_BIKE_FELL: "The virtual bike fell over (roll limit): reset to restart it.",
    FaultCode.ESTIMATOR_NON_FINITE: "An estimator diverged: check the applied parameters.",
    FaultCode.CONTROL_EXCEPTION: "The control step raised: see the log; report it.",
    FaultCode.DELAY_MISMATCH: (
        "The measurement comes a sample later or earlier than identified, and the running "
        "loop is not stable so: identify again (it measures the delay), or choose a tuning "
        "that holds it (tunings.robust), then reset."
    ),
    FaultCode.OPERATOR_LOST: (
        "No operator heartbeat in time (dashboard closed or hidden, client gone, web server "
        "starved): check the operator's connection, then reset and arm again."
    ),
    FaultCode.ESTOP: "Emergency stop: make the rig safe, then reset.",
}


@dataclass(frozen=True)
class Fault:
    """One latched fault, as shown to the operator and kept in the history."""

    code: FaultCode
    reason: str
    time_s: float
    mode_before: str

    @property
    def remedy(self) -> str:
        return REMEDIES[self.code]

    def as_dict(self) -> dict[str, object]:
        return {
            "code": self.code.value,
            "reason": self.reason,
            "remedy": self.remedy,
            "time_s": self.time_s,
            "mode_before": self.mode_before,
        }
