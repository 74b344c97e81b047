"""What one controller step saw and did, and the row of it the loop keeps for its ``/controller`` record.

The loop keeps only references to what the step already made, in a plain tuple
(:data:`asd_mav.mcaplog.controller.ControllerRow`); the record is built from it where the log writes
(:func:`asd_mav.mcaplog.controller.controller_payload`), so the loop pays neither for the record's dict and
lists nor for marshalling its keys.
"""

from __future__ import annotations

from dataclasses import dataclass

from asd_mav.companion.sequence import References
from asd_mav.control import AttitudeCommand
from asd_mav.link import ImuSample
from asd_mav.mcaplog.controller import ControllerRow


@dataclass(frozen=True, slots=True)
class ControlStep:
    """What one controller step saw and did (vehicle time µs since boot, angles rad, rates rad/s)."""

    t_us: int
    dt_s: float
    angle_error_rad: tuple[float, float, float]
    imu: ImuSample
    cmd: AttitudeCommand
    ref: References
    rotor_speed_rad_s: float | None
    skipped: int = 0  # HIGHRES_IMU samples conflated into this one (the controller stepped over them)
    hold_ns: int = 0  # the sample's receipt → this step (companion monotonic clock), ns
    delay_s: float | None = None  # the step's AttitudeSample.delay_s (None: unknown)
    #: torque added to the command (N·m) to return what a hold through skipped samples gave the body
    makeup_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)


def controller_row(
    step: ControlStep,
    *,
    mode: str,
    altitude_m: float,
    altitude_ref_m: float,
    thrust_norm: float,
    latency_ns: int,
    period_ns: int,
) -> ControllerRow:
    """The step's record as a :data:`ControllerRow` (``thrust_norm``: the setpoint sent; ``latency_ns``:
    the sample's receipt → the setpoint sent; ``period_ns``: the loop period, a deadline miss beyond it)."""
    cmd = step.cmd
    internals = cmd.internals
    if type(internals) is not dict:  # a Mapping marshal cannot write
        internals = dict(internals)
    r = step.ref
    return (
        step.t_us,
        step.dt_s,
        mode,
        step.angle_error_rad,
        step.imu.rate_rad_s,
        internals,
        cmd.saturated,
        step.rotor_speed_rad_s,
        cmd.torque_nm,
        cmd.rate_cmd_rad_s,
        (r.roll_rad, r.pitch_rad, r.yaw_rad),
        altitude_m,
        altitude_ref_m,
        step.skipped,
        step.hold_ns,
        step.delay_s,
        thrust_norm,
        latency_ns,
        period_ns,
        step.makeup_nm,
    )
