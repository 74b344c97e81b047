"""A fast decoder for the one message on the latency path: an unsigned MAVLink 2 HIGHRES_IMU datagram.

pymavlink's parser costs tens of µs a frame; the companion answers each HIGHRES_IMU with a setpoint, so
it decodes that frame here first (header, length, ids, CRC with the message's CRC_EXTRA, MAVLink 2's
truncated trailing zeros) and leaves everything else — and the full decode of the same bytes for the logs —
to pymavlink after the setpoint is out. Any frame it is not sure about (MAVLink 1, signed, other ids, several
frames in one datagram, a bad CRC) gives None, and pymavlink decides.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from asd_mav.mav import mavlink

try:
    from fastcrc import crc16 as _crc16

    def _x25(data: bytes) -> int:
        crc: int = _crc16.mcrf4xx(data)
        return crc
except ImportError:  # pragma: no cover - fastcrc is a dependency

    def _x25(data: bytes) -> int:
        return int(mavlink.x25crc(data).crc)


_MSG_ID = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
_CRC_EXTRA = bytes([mavlink.MAVLink_highres_imu_message.crc_extra])
_HEAD = 10  # STX, len, incompat, compat, seq, sysid, compid, msgid[3]
_USED = struct.Struct("<Qffffff")  # time_usec, xacc, yacc, zacc, xgyro, ygyro, zgyro: the first 32 bytes
_FULL_LEN = mavlink.MAVLink_highres_imu_message.unpacker.size


@dataclass(frozen=True, slots=True)
class FastImu:
    """The fields of HIGHRES_IMU the loop uses (rad/s and m/s², body FRD; µs since boot)."""

    time_us: int
    rate_rad_s: tuple[float, float, float]
    accel_m_s2: tuple[float, float, float]


def peek_highres_imu(data: bytes, source: tuple[int, int]) -> FastImu | None:
    """The HIGHRES_IMU in ``data`` if the datagram is exactly one valid unsigned MAVLink 2 HIGHRES_IMU frame
    from ``source`` (sysid, compid); else None."""
    n = len(data)
    if n < _HEAD + 2 or data[0] != 0xFD or data[2] != 0:  # not MAVLink 2, or signed / other incompat flags
        return None
    plen = data[1]
    if n != _HEAD + plen + 2 or plen > _FULL_LEN:
        return None
    if data[7] != _MSG_ID or data[8] != 0 or data[9] != 0 or data[5] != source[0] or data[6] != source[1]:
        return None
    end = _HEAD + plen
    if _x25(data[1:end] + _CRC_EXTRA) != data[end] | (data[end + 1] << 8):
        return None
    payload = data[_HEAD:end]
    if plen < _USED.size:
        payload = payload + bytes(_USED.size - plen)
    t, ax, ay, az, gx, gy, gz = _USED.unpack_from(payload)
    return FastImu(t, (gx, gy, gz), (ax, ay, az))


def single_frame_id(data: bytes) -> int | None:
    """The message id if ``data`` is exactly one MAVLink 2 frame (signed or not; the CRC not checked), else
    None (MAVLink 1, several frames, a truncated one): enough to know a datagram holds no HIGHRES_IMU."""
    n = len(data)
    if n < _HEAD + 2 or data[0] != 0xFD:
        return None
    signature = 13 if data[2] & 0x01 else 0
    if n != _HEAD + data[1] + 2 + signature:
        return None
    return data[7] | (data[8] << 8) | (data[9] << 16)
