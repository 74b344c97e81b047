"""The one place that chooses the MAVLink dialect and protocol version for both sides.

We speak MAVLink 2 with the ``ardupilotmega`` dialect, a superset of ``common`` that carries
ESC_TELEMETRY_1_TO_4 (rotor rpm). Import ``mavlink`` from here, never from pymavlink directly, so the
``MAVLINK20`` switch is set before pymavlink builds its parser.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = [
    "V2_HEAD",
    "Frame",
    "frame_payload",
    "mavlink",
    "mavutil",
    "message_to_dict",
    "split_frames",
    "x25",
]

try:
    from fastcrc import crc16 as _crc16

    def x25(data: bytes) -> int:
        """MAVLink's CRC (X.25, CRC-16/MCRF4XX) of ``data``: a frame's bytes after STX, then its CRC_EXTRA."""
        crc: int = _crc16.mcrf4xx(data)
        return crc
except ImportError:  # pragma: no cover - fastcrc is a dependency

    def x25(data: bytes) -> int:
        """MAVLink's CRC (X.25, CRC-16/MCRF4XX) of ``data``: a frame's bytes after STX, then its CRC_EXTRA."""
        return int(mavlink.x25crc(data).crc)


V2_HEAD = 10  #: a MAVLink 2 frame's header: STX, len, incompat, compat, seq, sysid, compid, msgid[3]
#: (sysid, compid, msg id, payload start, payload end) of one frame in its datagram
Frame = tuple[int, int, int, int, int]


def split_frames(data: bytes) -> list[Frame] | None:
    """The frames of a datagram made of whole unsigned MAVLink 2 frames; None for anything else (MAVLink 1,
    signed or other incompat flags, bytes that are not whole frames)."""
    frames: list[Frame] = []
    i, n = 0, len(data)
    while i < n:
        if n - i < V2_HEAD + 2 or data[i] != 0xFD or data[i + 2] != 0:
            return None
        end = i + V2_HEAD + data[i + 1]
        if end + 2 > n:
            return None
        msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        frames.append((data[i + 5], data[i + 6], msg_id, i + V2_HEAD, end))
        i = end + 2
    return frames


def frame_payload(data: bytes, frame: Frame, size: int) -> bytes | None:
    """The frame's payload padded with zeros to ``size`` bytes (MAVLink 2 cuts trailing zeros) if its id is
    known and its CRC holds; None otherwise, or if it is longer than the message's whole payload."""
    _, _, msg_id, start, end = frame
    cls = mavlink.mavlink_map.get(msg_id)
    if cls is None or end - start > cls.unpacker.size:
        return None
    if x25(data[start - V2_HEAD + 1 : end] + bytes((cls.crc_extra,))) != data[end] | (data[end + 1] << 8):
        return None
    payload = data[start:end]
    return payload + bytes(size - len(payload)) if len(payload) < size else payload


def message_to_dict(msg: mavlink.MAVLink_message) -> dict[str, object]:
    """Fields of a decoded message as plain JSON-able values (arrays as lists, char[] as str)."""
    out: dict[str, object] = {}
    for name in msg.get_fieldnames():
        v = getattr(msg, name)
        if isinstance(v, bytes | bytearray):
            v = v.decode("utf-8", errors="replace").rstrip("\x00")
        elif isinstance(v, tuple):
            v = list(v)
        out[name] = v
    return out
