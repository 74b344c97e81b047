"""Setpoints on the wire: SET_ACTUATOR_CONTROL_TARGET (group 0) and SET_ATTITUDE_TARGET (body rates).

Scaling: actuator controls[0..2] are roll/pitch/yaw torque normalised to [-1, 1]
by the configured maxima, controls[3] collective thrust in [0, 1] of ``thrust_max_n``; the attitude target
carries body rates (rad/s, FRD) and the same [0, 1] thrust. Stamping: the actuator target's ``time_usec``
is the answered HIGHRES_IMU's ``time_usec``; the attitude target's ``time_boot_ms`` is that // 1000.

Every setpoint is checked here before encoding: non-finite or out-of-range values raise
:class:`UnsafeSetpointError` and are never sent.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

from asd_mav.errors import AsdMavError
from asd_mav.mav import mavlink

ACTUATOR_GROUP = 0
#: SET_ATTITUDE_TARGET type_mask: ignore the attitude quaternion; use body rates and thrust.
RATES_TYPE_MASK = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
_IDENTITY_Q = (1.0, 0.0, 0.0, 0.0)


class SetpointKind(enum.Enum):
    """Which message carries the setpoint."""

    ACTUATOR = "actuator"  # SET_ACTUATOR_CONTROL_TARGET: normalised torques + thrust
    RATES = "rates"  # SET_ATTITUDE_TARGET: body rates + thrust


class UnsafeSetpointError(AsdMavError):
    """A setpoint value is non-finite or out of range; it must not be sent."""


@dataclass(frozen=True, slots=True)
class Setpoint:
    """One setpoint. ``axes`` are normalised torques (ACTUATOR) or body rates in rad/s FRD (RATES)."""

    kind: SetpointKind
    time_usec: int
    axes: tuple[float, float, float]
    thrust_norm: float


def neutral_setpoint(kind: SetpointKind, time_usec: int, thrust_norm: float = 0.0) -> Setpoint:
    """Zero torque / zero rate with the given thrust (zero: the disarmed proof-of-life stream)."""
    return Setpoint(kind, time_usec, (0.0, 0.0, 0.0), thrust_norm)


def check_setpoint(sp: Setpoint, rate_max_rad_s: tuple[float, float, float]) -> None:
    """Raise UnsafeSetpointError unless every value is finite and within its range."""
    if sp.time_usec < 0:
        raise UnsafeSetpointError(f"setpoint time_usec {sp.time_usec} is negative")
    if not (math.isfinite(sp.thrust_norm) and 0.0 <= sp.thrust_norm <= 1.0):
        raise UnsafeSetpointError(f"thrust_norm {sp.thrust_norm!r} outside [0, 1]")
    limits = (1.0, 1.0, 1.0) if sp.kind is SetpointKind.ACTUATOR else rate_max_rad_s
    for axis, v, lim in zip(("roll", "pitch", "yaw"), sp.axes, limits, strict=True):
        if not (math.isfinite(v) and -lim <= v <= lim):
            raise UnsafeSetpointError(f"{sp.kind.value} {axis} {v!r} outside [-{lim:g}, {lim:g}]")


def encode_setpoint(
    mav: mavlink.MAVLink,
    sp: Setpoint,
    target: tuple[int, int],
    rate_max_rad_s: tuple[float, float, float],
) -> mavlink.MAVLink_message:
    """The MAVLink message for ``sp`` (checked first; raises UnsafeSetpointError)."""
    check_setpoint(sp, rate_max_rad_s)
    r, p, y = sp.axes
    if sp.kind is SetpointKind.ACTUATOR:
        controls = (r, p, y, sp.thrust_norm, 0.0, 0.0, 0.0, 0.0)
        return mav.set_actuator_control_target_encode(
            sp.time_usec, ACTUATOR_GROUP, target[0], target[1], controls
        )
    return mav.set_attitude_target_encode(
        sp.time_usec // 1000, target[0], target[1], RATES_TYPE_MASK, _IDENTITY_Q, r, p, y, sp.thrust_norm
    )


_ACTUATOR_MSG = mavlink.MAVLink_set_actuator_control_target_message
_RATES_MSG = mavlink.MAVLink_set_attitude_target_message
_ACTUATOR_PAYLOAD: struct.Struct = _ACTUATOR_MSG.unpacker  # time_usec, controls[8], group, target sys, comp
_RATES_PAYLOAD: struct.Struct = _RATES_MSG.unpacker  # time_boot_ms, q[4], rates[3], thrust, sys, comp, mask


def setpoint_payload(
    sp: Setpoint, target: tuple[int, int], rate_max_rad_s: tuple[float, float, float]
) -> tuple[int, int, bytes]:
    """(message id, CRC_EXTRA, payload) of :func:`encode_setpoint`'s message, packed without building it
    (checked first; raises UnsafeSetpointError)."""
    check_setpoint(sp, rate_max_rad_s)
    r, p, y = sp.axes
    if sp.kind is SetpointKind.ACTUATOR:
        data = _ACTUATOR_PAYLOAD.pack(
            sp.time_usec, r, p, y, sp.thrust_norm, 0.0, 0.0, 0.0, 0.0, ACTUATOR_GROUP, target[0], target[1]
        )
        return _ACTUATOR_MSG.id, _ACTUATOR_MSG.crc_extra, data
    q0, q1, q2, q3 = _IDENTITY_Q
    data = _RATES_PAYLOAD.pack(
        sp.time_usec // 1000, q0, q1, q2, q3, r, p, y, sp.thrust_norm, target[0], target[1], RATES_TYPE_MASK
    )
    return _RATES_MSG.id, _RATES_MSG.crc_extra, data


def decode_setpoint(msg: mavlink.MAVLink_message) -> Setpoint:
    """The setpoint a message carries (the inverse of ``encode_setpoint``, for tests and tools)."""
    if msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET":
        c = msg.controls
        return Setpoint(SetpointKind.ACTUATOR, msg.time_usec, (c[0], c[1], c[2]), c[3])
    if msg.get_type() == "SET_ATTITUDE_TARGET":
        axes = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        return Setpoint(SetpointKind.RATES, msg.time_boot_ms * 1000, axes, msg.thrust)
    raise ValueError(f"{msg.get_type()} is not a setpoint")
