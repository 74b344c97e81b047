"""Emulated autopilot (PX4 or ArduPilot Copter on the wire): decoded MAVLink in, messages out, no sockets."""

from sitl_plant.autopilot.actuation import SetpointKind, SetpointStamp
from sitl_plant.autopilot.autopilot import API_LINK, GCS_LINK, Autopilot, Event, HandleResult
from sitl_plant.autopilot.config import ActuatorScaling, AutopilotConfig, InnerLoopTuning, StreamRates
from sitl_plant.autopilot.control import LevelHold, RateGains, RatePid, rate_gains
from sitl_plant.autopilot.modes import FlightMode, RejectReason
from sitl_plant.autopilot.profile import AutopilotProfile, ProfileName, default_profile

__all__ = [
    "API_LINK",
    "GCS_LINK",
    "ActuatorScaling",
    "Autopilot",
    "AutopilotConfig",
    "AutopilotProfile",
    "Event",
    "FlightMode",
    "HandleResult",
    "InnerLoopTuning",
    "LevelHold",
    "ProfileName",
    "RateGains",
    "RatePid",
    "RejectReason",
    "SetpointKind",
    "SetpointStamp",
    "StreamRates",
    "default_profile",
    "rate_gains",
]
