"""Requests to the autopilot that need an answer: commands (COMMAND_ACK) and parameters (PARAM_VALUE).

Each request knows the message to send (again on each retry) and how to read an answer; the session sends
one request at a time, retries on the wall clock and fails with the request's description.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from asd_mav.mav import mavlink


class Reply(enum.Enum):
    """What an incoming message means for a pending request."""

    DONE = "done"
    FAILED = "failed"
    RESEND = "resend"  # answered, but a follow-up message must go out now (read → write)
    WAIT = "wait"  # in progress: reset the retry timer
    RETRY = "retry"  # refused for now (a patient request): ask again after a back-off, within its deadline


def result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"result {result}"


@dataclass(slots=True)
class CommandRequest:
    """A COMMAND_LONG answered by a COMMAND_ACK for the same command id.

    ``patient``: FAILED and TEMPORARILY_REJECTED mean "not yet" (an autopilot whose pre-arm checks have not
    passed, or that does not consider itself landed): the session asks again with a back-off until the
    request's deadline. ``stream``: a SET_MESSAGE_INTERVAL's (message id, rate Hz); with ``negotiable`` a
    refusal is answered by asking a lower rate.
    """

    description: str
    command: int
    params: tuple[float, float, float, float, float, float, float]
    optional: bool = False
    failure: str = ""
    patient: bool = False
    stream: tuple[int, float] | None = None
    negotiable: bool = False
    last_result: int | None = None

    def message(self, mav: mavlink.MAVLink, target: tuple[int, int], attempt: int) -> mavlink.MAVLink_message:
        return mav.command_long_encode(target[0], target[1], self.command, min(attempt, 255), *self.params)

    def answers(self, msg: mavlink.MAVLink_message) -> bool:
        """Whether ``msg`` is an answer of this request's kind (a COMMAND_ACK of its command)."""
        return bool(msg.get_type() == "COMMAND_ACK" and msg.command == self.command)

    def on_message(self, msg: mavlink.MAVLink_message) -> Reply | None:
        if not self.answers(msg):
            return None
        self.last_result = int(msg.result)
        if msg.result == mavlink.MAV_RESULT_ACCEPTED:
            return Reply.DONE
        if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
            return Reply.WAIT
        self.failure = result_name(msg.result)
        if self.patient and msg.result in (
            mavlink.MAV_RESULT_FAILED,
            mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
        ):
            return Reply.RETRY
        if msg.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
            return None  # retried on the timer
        return Reply.FAILED


@dataclass(slots=True)
class ParamBitsRequest:
    """Make sure integer parameter ``name`` has ``bits`` set: read it, then write value | bits if needed."""

    description: str
    name: str
    bits: int
    optional: bool = False
    failure: str = ""
    value: int | None = field(default=None)

    def message(self, mav: mavlink.MAVLink, target: tuple[int, int], attempt: int) -> mavlink.MAVLink_message:
        pid = self.name.encode()
        if self.value is None:
            return mav.param_request_read_encode(target[0], target[1], pid, -1)
        return mav.param_set_encode(
            target[0], target[1], pid, float(self.value | self.bits), mavlink.MAV_PARAM_TYPE_INT32
        )

    def answers(self, msg: mavlink.MAVLink_message) -> bool:
        """Whether ``msg`` is an answer of this request's kind (a PARAM_VALUE of its parameter)."""
        if msg.get_type() != "PARAM_VALUE":
            return False
        pid = msg.param_id
        if isinstance(pid, bytes):
            pid = pid.decode(errors="replace")
        return bool(pid.rstrip("\x00") == self.name)

    def on_message(self, msg: mavlink.MAVLink_message) -> Reply | None:
        if not self.answers(msg):
            return None
        got = round(float(msg.param_value))
        if got & self.bits == self.bits:
            return Reply.DONE
        self.value = got
        return Reply.RESEND


LinkRequest = CommandRequest | ParamBitsRequest


def message_name(msg_id: int) -> str:
    return mavlink.mavlink_map[msg_id].msgname if msg_id in mavlink.mavlink_map else str(msg_id)


def set_message_interval(
    msg_id: int, rate_hz: float, *, optional: bool = False, negotiable: bool = False
) -> CommandRequest:
    """MAV_CMD_SET_MESSAGE_INTERVAL: param1 message id, param2 interval µs."""
    interval_us = round(1e6 / rate_hz)
    return CommandRequest(
        f"stream {message_name(msg_id)} at {rate_hz:g} Hz",
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        (float(msg_id), float(interval_us), 0.0, 0.0, 0.0, 0.0, 0.0),
        optional=optional,
        stream=(msg_id, rate_hz),
        negotiable=negotiable,
    )


def request_message(msg_id: int) -> CommandRequest:
    """MAV_CMD_REQUEST_MESSAGE (the message comes separately, after the ACK); optional."""
    return CommandRequest(
        f"request {message_name(msg_id)}",
        mavlink.MAV_CMD_REQUEST_MESSAGE,
        (float(msg_id), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        optional=True,
    )


def arm_disarm(arm: bool) -> CommandRequest:
    """Arm or disarm, patiently: an autopilot refuses either until it is ready (pre-arm checks, landed)."""
    return CommandRequest(
        "arm" if arm else "disarm",
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        (1.0 if arm else 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        patient=True,
    )


def set_mode(description: str, main_mode: int, sub_mode: int = 0) -> CommandRequest:
    """MAV_CMD_DO_SET_MODE with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and a custom (main, sub) mode."""
    return CommandRequest(
        description,
        mavlink.MAV_CMD_DO_SET_MODE,
        (
            float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
            float(main_mode),
            float(sub_mode),
            0.0,
            0.0,
            0.0,
            0.0,
        ),
    )
