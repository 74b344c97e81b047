"""Binding to one autopilot: which HEARTBEAT is a vehicle to fly, and what else claims to be it.

The chosen autopilot is a (system, component) heard at one address. Another address claiming that id (a
second vehicle whose MAV_SYS_ID nobody changed, a forged stream) is reported once per address and never
acted on; another controller commanding the same vehicle is reported once per sender and message type. Pure
bookkeeping: the session decides what to do and says it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from asd_mav.mav import mavlink

Address = tuple[str, int]

#: HEARTBEAT types that are not vehicles to fly
NOT_VEHICLES = frozenset(
    {
        mavlink.MAV_TYPE_GCS,
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink.MAV_TYPE_GIMBAL,
        mavlink.MAV_TYPE_CAMERA,
        mavlink.MAV_TYPE_ADSB,
    }
)
#: Another controller's commands to a vehicle (what a second companion or a GCS joystick would send).
SETPOINT_TYPES = frozenset(
    {
        "SET_ATTITUDE_TARGET",
        "SET_ACTUATOR_CONTROL_TARGET",
        "SET_POSITION_TARGET_LOCAL_NED",
        "SET_POSITION_TARGET_GLOBAL_INT",
        "MANUAL_CONTROL",
    }
)


@dataclass(slots=True)
class AutopilotBinding:
    """The autopilot flown (``target``, ``address``) and the other sources seen claiming it."""

    want_system: int | None = None  # fly only this system id (None: the first vehicle heard)
    target: tuple[int, int] | None = None  # (system, component) once chosen
    address: Address | None = None  # where the chosen autopilot speaks from
    conflicts: set[Address] = field(default_factory=set)  # other addresses claiming the target's id
    foreign_controllers: set[tuple[tuple[int, int], str]] = field(default_factory=set)  # (sender, type)

    def is_candidate(self, hb: mavlink.MAVLink_message, src: tuple[int, int]) -> bool:
        """Whether this HEARTBEAT is from a vehicle to fly (an autopilot, the wanted system id)."""
        if hb.autopilot == mavlink.MAV_AUTOPILOT_INVALID or hb.type in NOT_VEHICLES:
            return False
        return self.want_system is None or src[0] == self.want_system

    def conflict(self, other: Address) -> str | None:
        """Another address claims the target's id: the warning, the first time for that address."""
        if other in self.conflicts:
            return None
        self.conflicts.add(other)
        assert self.target is not None and self.address is not None
        a, b = self.address, other
        return (
            f"two autopilots claim system {self.target[0]}: at {a[0]}:{a[1]} and {b[0]}:{b[1]} — bound to "
            "the first (its messages only); give the other vehicle its own MAV_SYS_ID, or sign the link"
        )

    def foreign_setpoint(self, msg: mavlink.MAVLink_message, src: tuple[int, int]) -> str | None:
        """Another controller sends setpoints to our vehicle: the warning, once per sender and type."""
        assert self.target is not None
        target = getattr(msg, "target_system", getattr(msg, "target", None))
        key = (src, msg.get_type())
        if target != self.target[0] or key in self.foreign_controllers:
            return None
        self.foreign_controllers.add(key)
        return (
            f"another controller (system {src[0]} component {src[1]}) is sending {msg.get_type()} to "
            f"system {target}: two controllers for one vehicle — stop the other one"
        )
