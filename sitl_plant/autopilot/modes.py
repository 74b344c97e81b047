"""PX4 custom modes (main mode in bits 16-23, sub mode in bits 24-31), reasons, results."""

from __future__ import annotations

import enum


class FlightMode(enum.Enum):
    """The modes the emulated autopilot knows, valued (main, sub) as PX4 encodes them."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)
    AUTO_LAND = (4, 6)
    ACRO = (5, 0)
    OFFBOARD = (6, 0)
    STABILIZED = (7, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> FlightMode | None:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        for m in cls:
            if m.value == (main, sub) or (m.value[0] == main and main != 4 and m.value[1] == 0):
                return m
        return None


class RejectReason(enum.Enum):
    """Why an input was dropped (counted per reason, reported in /sitl/stats and SYS_STATUS)."""

    MALFORMED = "malformed"  # bad CRC, bad prefix, truncated datagram
    UNKNOWN_MESSAGE = "unknown_message"  # message id not in the dialect
    UNKNOWN_PEER = "unknown_peer"  # sender is not a configured peer
    WRONG_TARGET = "wrong_target"  # addressed to another system/component
    NON_FINITE = "non_finite"  # NaN or Inf in a value that would be used
    OUT_OF_RANGE = "out_of_range"  # |control| > 1, thrust outside [0, 1], absurd rates, bad quaternion
    UNSUPPORTED = "unsupported"  # e.g. actuator group other than 0, type_mask we cannot honour
