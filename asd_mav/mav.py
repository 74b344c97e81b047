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

__all__ = ["mavlink", "mavutil", "message_to_dict", "x25"]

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
