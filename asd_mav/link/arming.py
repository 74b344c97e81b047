"""Arming and disarming, patiently: a request the autopilot refuses for now is asked again after a back-off.

An autopilot refuses to arm until its pre-arm checks pass (ArduPilot: ≈ 20-30 s after boot, with a
``PreArm:`` STATUSTEXT) and to disarm until it considers itself landed. Such a refusal (FAILED or
TEMPORARILY_REJECTED of a ``patient`` request) is not an error: the request is sent again after a back-off
that doubles from the retry interval up to ``BACKOFF_MAX_S``, until the request's deadline (the link
config's ``arm_deadline_s`` / ``disarm_deadline_s``). Before disarming, the session waits for
EXTENDED_SYS_STATE to say ON_GROUND (``landed_name`` names what it says meanwhile). Pure bookkeeping on
:class:`Pending`; the session sends, says and logs.
"""

from __future__ import annotations

from dataclasses import dataclass

from asd_mav.link.order import Mark
from asd_mav.link.requests import CommandRequest, LinkRequest
from asd_mav.mav import mavlink

BACKOFF_MAX_S = 5.0


@dataclass(slots=True)
class Pending:
    """A request in the session's queue: its tries and, for a patient one, its back-off and deadline."""

    request: LinkRequest
    attempts: int = 0
    sent_ns: int | None = None
    not_before_ns: int = 0  # a patient request's back-off: not sent again before this (wall)
    deadline_ns: int | None = None  # a patient request gives up after this (wall)
    waits: int = 0  # times it was refused for now
    backoff_s: float = 0.0  # the last back-off, s
    #: the target's newest frame when it was last sent: an answer numbered at or before it is an older one's
    mark: Mark | None = None

    def back_off(self, now_ns: int, retry_interval_s: float) -> None:
        """Refused for now: send it again (from its first try) after the next, doubled back-off."""
        self.waits += 1
        self.backoff_s = min(BACKOFF_MAX_S, retry_interval_s * 2 ** min(self.waits - 1, 8))
        self.not_before_ns = now_ns + round(self.backoff_s * 1e9)
        self.sent_ns = None
        self.attempts = 0


def is_arm(req: LinkRequest) -> bool:
    return (
        isinstance(req, CommandRequest)
        and req.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        and req.params[0] == 1.0
    )


def is_disarm(req: LinkRequest) -> bool:
    return (
        isinstance(req, CommandRequest)
        and req.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        and req.params[0] == 0.0
    )


def patience_s(req: LinkRequest, arm_deadline_s: float, disarm_deadline_s: float) -> float:
    """How long a patient request is asked again: the disarm deadline for a disarm, else the arm one."""
    return disarm_deadline_s if is_disarm(req) else arm_deadline_s


def landed_name(state: int) -> str:
    """EXTENDED_SYS_STATE.landed_state as a word (ON_GROUND, IN_AIR, LANDING…)."""
    entry = mavlink.enums["MAV_LANDED_STATE"].get(state)
    return entry.name.removeprefix("MAV_LANDED_STATE_") if entry is not None else "?"
