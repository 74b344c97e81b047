"""Autopilot dialects: every difference between PX4 and ArduPilot on the wire lives here.

A dialect is picked from the autopilot's HEARTBEAT.autopilot field and answers: which output modes the
autopilot takes, which setup requests it needs (parameters), how to ask for offboard control, how to
recognise offboard in its HEARTBEAT, and the order of arming and the mode switch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from asd_mav.errors import AsdMavError
from asd_mav.link.requests import CommandRequest, LinkRequest, ParamBitsRequest, arm_disarm, set_mode
from asd_mav.link.setpoints import SetpointKind
from asd_mav.mav import mavlink

PX4_MAIN_MODE_OFFBOARD = 6
PX4_MAIN_MODE_AUTO = 4
PX4_SUB_MODE_AUTO_LAND = 6
ARDUPILOT_COPTER_GUIDED_NOGPS = 20
ARDUPILOT_COPTER_LAND = 9
#: GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust, not a climb rate.
ARDUPILOT_GUID_OPTIONS_THRUST_BIT = 8


class AutopilotDialect(Protocol):
    """The per-autopilot strategy the session and handshake use."""

    @property
    def name(self) -> str:
        """The autopilot's name, for messages."""

    def check_output(self, kind: SetpointKind) -> None:
        """Raise AsdMavError when this autopilot cannot take setpoints of ``kind``."""

    def setup_requests(self) -> list[LinkRequest]:
        """Requests after the streams and before the proof of life (parameters)."""

    def engage_requests(self) -> list[CommandRequest]:
        """Arming and the switch to offboard control, in the order this autopilot wants."""

    def land_request(self) -> CommandRequest:
        """The mode switch that hands the vehicle to the autopilot's own landing."""
        ...

    def is_offboard(self, custom_mode: int) -> bool:
        """Whether HEARTBEAT.custom_mode is the offboard-control mode."""

    def mode_name(self, custom_mode: int) -> str:
        """A readable name of HEARTBEAT.custom_mode, for messages."""


@dataclass(frozen=True, slots=True)
class Px4Dialect:
    """PX4 (and the bundled SITL): OFFBOARD is custom main mode 6 (bits 16-23 of custom_mode)."""

    name: str = "PX4"

    def check_output(self, kind: SetpointKind) -> None:
        return None  # the SITL takes both; PX4 >= 1.14 ignores actuator targets but cannot say so

    def setup_requests(self) -> list[LinkRequest]:
        return []

    def engage_requests(self) -> list[CommandRequest]:
        # PX4's offboard examples: switch to OFFBOARD once setpoints stream, then arm.
        return [set_mode("switch to OFFBOARD", PX4_MAIN_MODE_OFFBOARD), arm_disarm(True)]

    def land_request(self) -> CommandRequest:
        return set_mode("switch to AUTO.LAND", PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_LAND)

    def is_offboard(self, custom_mode: int) -> bool:
        return (custom_mode >> 16) & 0xFF == PX4_MAIN_MODE_OFFBOARD

    def mode_name(self, custom_mode: int) -> str:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        names = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
        subs = {3: "LOITER", 6: "LAND"} if main == PX4_MAIN_MODE_AUTO else {}
        text = names.get(main, f"main mode {main}")
        return f"{text}.{subs.get(sub, sub)}" if sub else text


@dataclass(frozen=True, slots=True)
class ArduPilotCopterDialect:
    """ArduPilot Copter: GUIDED_NOGPS (mode 20) with GUID_OPTIONS bit 3 so thrust means thrust."""

    name: str = "ArduPilot"

    def check_output(self, kind: SetpointKind) -> None:
        if kind is SetpointKind.ACTUATOR:
            raise AsdMavError(
                "ArduPilot ignores SET_ACTUATOR_CONTROL_TARGET: fly it with --output rates "
                "(SET_ATTITUDE_TARGET)"
            )

    def setup_requests(self) -> list[LinkRequest]:
        return [
            ParamBitsRequest(
                "set GUID_OPTIONS bit 3 (thrust is thrust)", "GUID_OPTIONS", ARDUPILOT_GUID_OPTIONS_THRUST_BIT
            )
        ]

    def engage_requests(self) -> list[CommandRequest]:
        return [set_mode("switch to GUIDED_NOGPS", ARDUPILOT_COPTER_GUIDED_NOGPS), arm_disarm(True)]

    def land_request(self) -> CommandRequest:
        return set_mode("switch to LAND", ARDUPILOT_COPTER_LAND)

    def is_offboard(self, custom_mode: int) -> bool:
        return custom_mode == ARDUPILOT_COPTER_GUIDED_NOGPS

    def mode_name(self, custom_mode: int) -> str:
        names = {0: "STABILIZE", 2: "ALT_HOLD", 4: "GUIDED", 5: "LOITER", 9: "LAND", 20: "GUIDED_NOGPS"}
        return names.get(custom_mode, f"mode {custom_mode}")


#: AUTOPILOT_VERSION.capabilities bit 10: SET_ACTUATOR_CONTROL_TARGET (retired from the MAVLink definitions;
#: neither PX4 nor ArduPilot ever set it, so only an autopilot that says so explicitly, like the bundled SITL)
SET_ACTUATOR_TARGET_CAPABILITY = 1024
PX4_WITHOUT_ACTUATOR_TARGET = (1, 14)  # PX4 removed SET_ACTUATOR_CONTROL_TARGET in v1.14


@dataclass(frozen=True, slots=True)
class AutopilotVersion:
    """What AUTOPILOT_VERSION says: flight software (major, minor, patch) and the capability bits."""

    major: int
    minor: int
    patch: int
    capabilities: int

    @classmethod
    def from_message(cls, msg: mavlink.MAVLink_message) -> AutopilotVersion:
        v = int(msg.flight_sw_version)
        return cls((v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF, int(msg.capabilities))

    @property
    def takes_actuator_target(self) -> bool:
        return bool(self.capabilities & SET_ACTUATOR_TARGET_CAPABILITY)


@dataclass(frozen=True, slots=True)
class OutputChoice:
    """The setpoint kind chosen for an autopilot when the user gave none, and why (one line)."""

    kind: SetpointKind
    reason: str

    @property
    def text(self) -> str:
        return f"output {'actuator' if self.kind is SetpointKind.ACTUATOR else 'rates'}: {self.reason}"


def choose_output(dialect: AutopilotDialect, version: AutopilotVersion | None) -> OutputChoice:
    """Actuator setpoints where the autopilot takes them (PX4 before 1.14, or one whose capabilities say
    so), else body rates (SET_ATTITUDE_TARGET), which every supported autopilot takes."""
    rates, actuator = SetpointKind.RATES, SetpointKind.ACTUATOR
    try:
        dialect.check_output(actuator)
    except AsdMavError:
        return OutputChoice(rates, f"{dialect.name} does not take SET_ACTUATOR_CONTROL_TARGET")
    if version is None:
        return OutputChoice(
            rates, f"{dialect.name} did not answer AUTOPILOT_VERSION (body rates work on every version)"
        )
    number = f"{dialect.name} {version.major}.{version.minor}"
    if version.takes_actuator_target:
        return OutputChoice(actuator, f"{number} takes SET_ACTUATOR_CONTROL_TARGET (its capabilities say so)")
    if (version.major, version.minor) >= PX4_WITHOUT_ACTUATOR_TARGET:
        return OutputChoice(rates, f"{number} does not take SET_ACTUATOR_CONTROL_TARGET (removed in 1.14)")
    return OutputChoice(actuator, f"{number} takes SET_ACTUATOR_CONTROL_TARGET (before 1.14)")


def dialect_for(autopilot: int) -> AutopilotDialect:
    """The dialect for HEARTBEAT.autopilot; unknown autopilots are refused with a clear message."""
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return Px4Dialect()
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ArduPilotCopterDialect()
    entry = mavlink.enums["MAV_AUTOPILOT"].get(autopilot)
    name = entry.name if entry is not None else str(autopilot)
    raise AsdMavError(f"unsupported autopilot {name}: asd-mav speaks PX4 and ArduPilot Copter")
