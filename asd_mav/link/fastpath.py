"""A fast decoder for the datagram on the latency path: the autopilot's HIGHRES_IMU and the sensor frames
sent with it (ATTITUDE, LOCAL_POSITION_NED, ESC_TELEMETRY_1_TO_4), unsigned MAVLink 2; and the framing of
the answer (:func:`pack_frame`: the bytes pymavlink's ``pack`` gives, without its message object).

pymavlink's parser costs tens of µs a frame; the companion answers each HIGHRES_IMU with a setpoint, so it
reads that datagram here first (framing, ids, CRC with each message's CRC_EXTRA, MAVLink 2's truncated
trailing zeros) and leaves everything else — and the full decode of the same bytes for the session and the
logs — to pymavlink after the setpoint is out. A datagram it is not sure about gives None, and pymavlink
decides: MAVLink 1 or signed frames, bytes that are not whole frames, a bad CRC, a frame before the
HIGHRES_IMU from another source or of another kind (a HEARTBEAT or an acknowledgement may change what the
companion does with the sample), a sensor value the checks reject.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from asd_mav.link.sensors import (
    Reject,
    Sample,
    Sensed,
    SensorSource,
    check_attitude,
    check_position,
    check_rotors,
)
from asd_mav.mav import V2_HEAD, Frame, mavlink, split_frames
from asd_mav.mav import frame_payload as _payload
from asd_mav.mav import x25 as _x25

_IMU_ID = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
_ATT_ID = mavlink.MAVLINK_MSG_ID_ATTITUDE
_POS_ID = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_ESC_ID = mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4
_HEADER = struct.Struct("<BBBBBBBHB")  # (msgid as its low 16 bits and its high 8)
_CRC = struct.Struct("<H")
_IMU = struct.Struct("<Qffffff")  # time_usec, xacc, yacc, zacc, xgyro, ygyro, zgyro: the first 32 bytes
_STAMPED6 = struct.Struct("<Iffffff")  # ATTITUDE and LOCAL_POSITION_NED: time_boot_ms and six floats
_RPM = struct.Struct("<24x4H")  # ESC_TELEMETRY_1_TO_4: voltage, current, totalcurrent (uint16[4] each), rpm


@dataclass(frozen=True, slots=True)
class FastImu:
    """The fields of HIGHRES_IMU the loop uses (rad/s and m/s², body FRD; µs since boot)."""

    time_us: int
    rate_rad_s: tuple[float, float, float]
    accel_m_s2: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class FastDatagram:
    """What the fast path read of a datagram: the source's (last) HIGHRES_IMU, and the accepted sensor
    samples of the frames before it, in order. ``done``: how many frames that is, the HIGHRES_IMU included
    (the messages the session's full parse finds first); ``whole``: the HIGHRES_IMU is the datagram's last
    frame (the fast path read all of it: no parse is needed but the log's); ``seq``: the HIGHRES_IMU frame's
    sequence number."""

    imu: FastImu
    before: tuple[Sensed, ...]
    done: int
    whole: bool
    seq: int


def may_hold_imu(data: bytes) -> bool:
    """Whether ``data`` may hold a HIGHRES_IMU (True unless it is whole MAVLink 2 frames of other ids)."""
    frames = split_frames(data)
    return frames is None or any(f[2] == _IMU_ID for f in frames)


def _sensed(data: bytes, frame: Frame, received_us: int) -> Sensed | None:
    """The accepted sample of a sensor frame; None for another kind, a bad CRC or a rejected value."""
    msg_id = frame[2]
    if msg_id in (_ATT_ID, _POS_ID):
        p = _payload(data, frame, _STAMPED6.size)
        if p is None:
            return None
        t, a, b, c, d, e, f = _STAMPED6.unpack_from(p)
        sample: Sample | Reject
        if msg_id == _ATT_ID:
            source, sample = SensorSource.ATTITUDE, check_attitude(t, (a, b, c), (d, e, f))
        else:
            source, sample = SensorSource.POSITION, check_position(t, (a, b, c), (d, e, f))
        return None if isinstance(sample, Reject) else Sensed(source, t * 1000, sample)
    if msg_id == _ESC_ID:
        p = _payload(data, frame, _RPM.size)
        if p is None:
            return None
        rotors = check_rotors(_RPM.unpack_from(p), received_us)
        return None if isinstance(rotors, Reject) else Sensed(SensorSource.ROTORS, received_us, rotors)
    return None


def peek_datagram(data: bytes, source: tuple[int, int]) -> FastDatagram | None:
    """The last HIGHRES_IMU of ``source`` (sysid, compid) in ``data`` and the sensor samples before it, if
    every frame up to it is one the fast path reads (see the module's docstring); else None. The ESC
    telemetry before it is stamped with the HIGHRES_IMU's time (what the session's clock reads after it)."""
    frames = split_frames(data)
    if not frames:
        return None
    last = -1
    for k, f in enumerate(frames):
        if f[2] == _IMU_ID and f[0] == source[0] and f[1] == source[1]:
            last = k
    if last < 0:
        return None
    p = _payload(data, frames[last], _IMU.size)
    if p is None:
        return None
    t, ax, ay, az, gx, gy, gz = _IMU.unpack_from(p)
    before: list[Sensed] = []
    for f in frames[:last]:
        if f[0] != source[0] or f[1] != source[1]:
            return None
        s = _sensed(data, f, t)
        if s is None:
            return None
        before.append(s)
    imu = FastImu(t, (gx, gy, gz), (ax, ay, az))
    seq = data[frames[last][3] - V2_HEAD + 4]
    return FastDatagram(imu, tuple(before), last + 1, last + 1 == len(frames), seq)


def pack_frame(seq: int, sysid: int, compid: int, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
    """An unsigned MAVLink 2 frame of ``payload`` (trailing zero bytes cut, at least one kept, as pymavlink
    packs it): byte for byte what pymavlink's ``pack`` sends for the same message, sequence and source."""
    body = payload.rstrip(b"\0") or payload[:1]
    frame = _HEADER.pack(0xFD, len(body), 0, 0, seq, sysid, compid, msg_id & 0xFFFF, msg_id >> 16) + body
    return frame + _CRC.pack(_x25(frame[1:] + bytes((crc_extra,))))
