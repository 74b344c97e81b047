"""Sensor messages decoded into frozen samples, with plausibility checks.

A value that is NaN/Inf or outside physical bounds makes the whole message rejected with a reason;
rejected samples are never handed to a controller. Frames: body FRD, world NED (as MAVLink).
Times: ``time_us`` is the message's own time, µs since the autopilot's boot (simulated time in SITL).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

from asd_mav.mav import mavlink

#: Bounds well beyond what a flying multicopter produces (a 2000 °/s gyro, a 16 g accelerometer).
MAX_RATE_RAD_S = 35.0
MAX_SPECIFIC_FORCE_M_S2 = 160.0
MAX_POSITION_M = 10_000.0
MAX_VELOCITY_M_S = 100.0
MAX_ROTOR_RPM = 60_000


class Reject(enum.Enum):
    """Why a sensor message was not used."""

    NON_FINITE = "non_finite"
    OUT_OF_RANGE = "out_of_range"


@dataclass(frozen=True, slots=True)
class ImuSample:
    """HIGHRES_IMU: body rates (rad/s FRD) and specific force (m/s² FRD)."""

    time_us: int
    rate_rad_s: tuple[float, float, float]
    accel_m_s2: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class AttitudeMeasurement:
    """ATTITUDE: Euler angles roll, pitch, yaw (rad) and their rates (rad/s)."""

    time_us: int
    euler_rad: tuple[float, float, float]
    rate_rad_s: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class PositionMeasurement:
    """LOCAL_POSITION_NED: position (m) and velocity (m/s), NED."""

    time_us: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class RotorMeasurement:
    """ESC_TELEMETRY_1_TO_4: mean rotor speed (rad/s) over the rotors reporting, and the vehicle time it was
    received at (µs since boot; the message carries no stamp of its own), so that it can go stale."""

    mean_rotor_speed_rad_s: float
    received_us: int = 0


Sample = ImuSample | AttitudeMeasurement | PositionMeasurement | RotorMeasurement


def _check(values: tuple[float, float, float], bound: float) -> Reject | None:
    a, b, c = values
    if -bound <= a <= bound and -bound <= b <= bound and -bound <= c <= bound:  # (False for NaN)
        return None
    for v in values:
        if not math.isfinite(v):
            return Reject.NON_FINITE
        if abs(v) > bound:
            return Reject.OUT_OF_RANGE
    return None


def check_imu(
    time_us: int, rates: tuple[float, float, float], acc: tuple[float, float, float]
) -> ImuSample | Reject:
    """An ImuSample from HIGHRES_IMU's used fields, or why not."""
    bad = _check(rates, MAX_RATE_RAD_S) or _check(acc, MAX_SPECIFIC_FORCE_M_S2)
    return bad if bad is not None else ImuSample(time_us, rates, acc)


def decode_imu(msg: mavlink.MAVLink_message) -> ImuSample | Reject:
    rates = (float(msg.xgyro), float(msg.ygyro), float(msg.zgyro))
    acc = (float(msg.xacc), float(msg.yacc), float(msg.zacc))
    return check_imu(int(msg.time_usec), rates, acc)


def check_attitude(
    time_boot_ms: int, euler: tuple[float, float, float], rates: tuple[float, float, float]
) -> AttitudeMeasurement | Reject:
    """An AttitudeMeasurement from ATTITUDE's fields (ms since boot, rad, rad/s), or why not."""
    bad = _check(euler, 2 * math.pi + 1e-6) or _check(rates, MAX_RATE_RAD_S)
    if bad is None and abs(euler[1]) > math.pi / 2 + 1e-6:
        bad = Reject.OUT_OF_RANGE
    return bad if bad is not None else AttitudeMeasurement(time_boot_ms * 1000, euler, rates)


def decode_attitude(msg: mavlink.MAVLink_message) -> AttitudeMeasurement | Reject:
    euler = (float(msg.roll), float(msg.pitch), float(msg.yaw))
    rates = (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed))
    return check_attitude(int(msg.time_boot_ms), euler, rates)


def check_position(
    time_boot_ms: int, pos: tuple[float, float, float], vel: tuple[float, float, float]
) -> PositionMeasurement | Reject:
    """A PositionMeasurement from LOCAL_POSITION_NED's fields (ms since boot, m, m/s, NED), or why not."""
    bad = _check(pos, MAX_POSITION_M) or _check(vel, MAX_VELOCITY_M_S)
    return bad if bad is not None else PositionMeasurement(time_boot_ms * 1000, pos, vel)


def decode_position(msg: mavlink.MAVLink_message) -> PositionMeasurement | Reject:
    pos = (float(msg.x), float(msg.y), float(msg.z))
    vel = (float(msg.vx), float(msg.vy), float(msg.vz))
    return check_position(int(msg.time_boot_ms), pos, vel)


def check_rotors(rpm: tuple[int, ...] | list[int], received_us: int = 0) -> RotorMeasurement | Reject:
    """A RotorMeasurement from ESC_TELEMETRY_1_TO_4's rpm (received at vehicle time ``received_us``)."""
    if any(r > MAX_ROTOR_RPM for r in rpm):
        return Reject.OUT_OF_RANGE
    return RotorMeasurement(sum(rpm) / len(rpm) * 2.0 * math.pi / 60.0, received_us)


def decode_rotors(msg: mavlink.MAVLink_message, received_us: int = 0) -> RotorMeasurement | Reject:
    return check_rotors([int(r) for r in msg.rpm], received_us)


_DECODED_ATTR = "_asd_sample"  #: a stamped message's decoded sample, kept on the message

DECODERS: dict[str, Callable[[mavlink.MAVLink_message], Sample | Reject]] = {
    "HIGHRES_IMU": decode_imu,
    "ATTITUDE": decode_attitude,
    "LOCAL_POSITION_NED": decode_position,
    "ESC_TELEMETRY_1_TO_4": decode_rotors,
}


def decode_sensor(msg: mavlink.MAVLink_message, received_us: int = 0) -> Sample | Reject | None:
    """The sample a sensor message carries, a Reject, or None for a message that is not a sensor;
    ``received_us`` (vehicle time at receipt, µs) stamps the messages that carry no time of their own."""
    name = msg.get_type()
    if name == "ESC_TELEMETRY_1_TO_4":
        return decode_rotors(msg, received_us)
    dec = DECODERS.get(name)
    if dec is None:
        return None
    # the session decodes a stamped message for the vehicle time, the application again for its sample
    sample: Sample | Reject | None = getattr(msg, _DECODED_ATTR, None)
    if sample is None:
        sample = dec(msg)
        setattr(msg, _DECODED_ATTR, sample)
    return sample


class SensorSource(enum.Enum):
    """Which sensor message a sample came from (the value: the MAVLink message's name)."""

    IMU = "HIGHRES_IMU"
    ATTITUDE = "ATTITUDE"
    POSITION = "LOCAL_POSITION_NED"
    ROTORS = "ESC_TELEMETRY_1_TO_4"


_SOURCES = {s.value: s for s in SensorSource}


@dataclass(frozen=True, slots=True)
class Sensed:
    """One sensor message of the target, decoded: where it came from, its own stamp (µs since boot; the
    receipt's vehicle time for a message without one), and the sample or why it was rejected."""

    source: SensorSource
    time_us: int
    sample: Sample | Reject


def sense(msg: mavlink.MAVLink_message, received_us: int) -> Sensed | None:
    """The typed sample of a sensor message (None: not a sensor); ``received_us`` is the vehicle time at
    receipt, the stamp of messages that carry none (ESC telemetry)."""
    source = _SOURCES.get(msg.get_type())
    if source is None:
        return None
    sample = decode_sensor(msg, received_us)
    assert sample is not None
    if source is SensorSource.IMU:
        t = int(msg.time_usec)
    elif source is SensorSource.ROTORS:
        t = received_us
    else:
        t = int(msg.time_boot_ms) * 1000
    return Sensed(source, t, sample)


def is_imu_from(msg: mavlink.MAVLink_message, source: tuple[int, int] | None) -> bool:
    """Whether ``msg`` is a HIGHRES_IMU from ``source`` (sysid, compid), before any decoding."""
    return (
        source is not None
        and msg.get_msgId() == mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
        and (msg.get_srcSystem(), msg.get_srcComponent()) == source
    )
