"""The ``/controller`` record of one controller step (fields: ``mcaplog.topics.CONTROLLER_FIELDS``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from asd_mav.companion.sequence import References
from asd_mav.control import AXES, AttitudeCommand
from asd_mav.link import ImuSample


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


def controller_record(
    step: ControlStep, *, mode: str, altitude_m: float, altitude_ref_m: float
) -> dict[str, Any]:
    """The step's ``/controller`` record, without the fields known only after the send (thrust, latency)."""
    i = step.cmd.internals
    cmd = step.cmd
    rec: dict[str, Any] = {
        "t_ns": step.t_us * 1000,
        "dt_s": step.dt_s,
        "mode": mode,
        "angle_error_rad": list(step.angle_error_rad),
        "rate_rad_s": list(step.imu.rate_rad_s),
        "y": [i.get(f"y_{a}", 0.0) for a in AXES],
        "d_l": [i.get(f"d_l_{a}", 0.0) for a in AXES],
        "u": [i.get(f"u_{a}", 0.0) for a in AXES],
        "u_sat": [i.get(f"u_sat_{a}", 0.0) for a in AXES],
        "saturated": list(cmd.saturated),
        "omega0_rad_s": i.get("omega0_rad_s", 0.0),
        "harmonic_gain": i.get("harmonic_gain"),
        "rotor_speed_rad_s": step.rotor_speed_rad_s if step.rotor_speed_rad_s is not None else 0.0,
    }
    if cmd.torque_nm is not None:
        rec["torque_cmd_nm"] = list(cmd.torque_nm)
    if cmd.rate_cmd_rad_s is not None:
        rec["rate_cmd_rad_s"] = list(cmd.rate_cmd_rad_s)
    r = step.ref
    rec["ref_rad"] = [r.roll_rad, r.pitch_rad, r.yaw_rad]
    rec["altitude_m"] = altitude_m
    rec["altitude_ref_m"] = altitude_ref_m
    rec["skipped"] = step.skipped
    rec["hold_us"] = step.hold_ns / 1000.0
    rec["delay_est_us"] = step.delay_s * 1e6 if step.delay_s is not None else None
    return rec
