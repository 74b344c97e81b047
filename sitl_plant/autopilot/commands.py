"""Commands: COMMAND_LONG and COMMAND_INT in one shape, which params each command reads, and the ACK.

As PX4 does, every command addressed to us gets a COMMAND_ACK: a known one its result, an unknown one
MAV_RESULT_UNSUPPORTED. A param a command does not read may be anything, NaN included (the MAVLink command
protocol lets senders fill unused params with NaN, and MAVSDK and QGroundControl do); NaN or Inf where a
command reads the param is MAV_RESULT_DENIED. ``REQUIRED`` lists, per command, the params that must be finite
(1-based, as MAVLink numbers them); optional ones are read with ``finite_or``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, TypeAlias

from asd_mav.mav import mavlink

Message: TypeAlias = Any  # a pymavlink message: fields are dynamic attributes

MSG_COMMAND_LONG = mavlink.MAVLINK_MSG_ID_COMMAND_LONG
MSG_COMMAND_INT = mavlink.MAVLINK_MSG_ID_COMMAND_INT
INT32_UNUSED = 2**31 - 1  # COMMAND_INT x/y "not used"

#: command → the params (1..7) it reads that must be finite. The others are optional or unused.
REQUIRED: dict[int, tuple[int, ...]] = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: (1,),  # param2 (21196 = force) optional
    mavlink.MAV_CMD_DO_SET_MODE: (1, 2),  # param3 (sub mode) optional
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: (1, 2),  # param7 (response target) unused
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: (1,),
    mavlink.MAV_CMD_REQUEST_MESSAGE: (1,),  # param2 read only for MESSAGE_INTERVAL (checked there)
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: (),
    mavlink.MAV_CMD_NAV_TAKEOFF: (),  # param7 (altitude) optional: NaN = the default height
    mavlink.MAV_CMD_NAV_LAND: (),
}
SUPPORTED = frozenset(REQUIRED)


@dataclass(frozen=True, slots=True)
class Command:
    """A command as COMMAND_LONG or COMMAND_INT carried it: params 1-7 as floats (COMMAND_INT's x, y scaled
    back to degrees where they are positions; INT32_MAX = unused → NaN)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source: tuple[int, int]
    target: tuple[int, int]
    is_int: bool

    def param(self, n: int) -> float:
        """Param ``n`` (1-based)."""
        return self.params[n - 1]

    def bad_params(self) -> list[int]:
        """The required params (1-based) that are NaN or Inf."""
        return [n for n in REQUIRED.get(self.command, ()) if not math.isfinite(self.params[n - 1])]


def decode_command(msg: Message) -> Command:
    """COMMAND_LONG or COMMAND_INT → ``Command``."""
    src = (msg.get_srcSystem(), msg.get_srcComponent())
    tgt = (msg.target_system, msg.target_component)
    if msg.get_msgId() == MSG_COMMAND_INT:

        def pos(v: int) -> float:
            return math.nan if v == INT32_UNUSED else v / 1e7

        params = (msg.param1, msg.param2, msg.param3, msg.param4, pos(msg.x), pos(msg.y), msg.z)
        return Command(msg.command, params, src, tgt, True)
    params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
    return Command(msg.command, params, src, tgt, False)


def ack(cmd: Command, result: int) -> Message:
    """COMMAND_ACK for ``cmd``, addressed to its sender."""
    return mavlink.MAVLink_command_ack_message(cmd.command, result, 0, 0, cmd.source[0], cmd.source[1])


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else str(command)
