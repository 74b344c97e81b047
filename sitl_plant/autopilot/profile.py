"""Autopilot profiles: what makes the emulated autopilot look like PX4 or like ArduPilot Copter on the wire.

A profile is data, not behaviour: the HEARTBEAT ``autopilot`` field, how each ``FlightMode`` is numbered in
``custom_mode`` and in MAV_CMD_DO_SET_MODE, the mode the vehicle boots in, the fastest stream it grants, the
rate its link delivers, how long its pre-arm checks fail after boot, and whether it disarms only when landed.
The modes behave the same under every profile (``supervisor.py``); only their names and numbers differ.

- ``px4`` (the default): PX4 custom modes (main mode in bits 16-23, sub mode in bits 24-31), any stream rate
  up to the physics rate, armable at once, disarm in the air refused unless forced (param2 = 21196).
- ``ardupilot``: HEARTBEAT autopilot 3 (MAV_AUTOPILOT_ARDUPILOTMEGA), Copter mode numbers (STABILIZE 0, ACRO
  1, ALT_HOLD 2, LOITER 5, LAND 9, POSHOLD 16, GUIDED_NOGPS 20), SET_MESSAGE_INTERVAL faster than
  ``stream_rate_limit_hz`` DENIED (ArduCopter SITL denies 400 and 500 Hz and grants 200 Hz), what it grants
  delivered at most at ``link_rate_max_hz`` per message (its stream scheduler: ≈ 110 Hz measured at 921600
  baud, where the link is not full) and within what its serial link at ``link_baud`` carries (below), arming
  FAILED with ``PreArm:`` STATUSTEXT for ``prearm_delay_s`` after boot (its EKF settling), disarm FAILED until
  its land detector has seen the vehicle on the ground. ArduPilot has no handler for
  SET_ACTUATOR_CONTROL_TARGET: it is ignored (counted, one event), and AUTOPILOT_VERSION says ArduPilot 4.7.0
  without that capability.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from asd_mav.errors import ConfigError
from asd_mav.mav import mavlink
from sitl_plant.autopilot.modes import FlightMode


class ProfileName(enum.Enum):
    """The autopilots the SITL can pretend to be (``sitl-plant --autopilot``, ``[autopilot] profile``)."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"


#: ArduPilot Copter's mode numbers (``custom_mode``) for the modes the SITL has.
ARDUPILOT_COPTER_MODES: dict[FlightMode, int] = {
    FlightMode.STABILIZED: 0,  # STABILIZE
    FlightMode.ACRO: 1,
    FlightMode.ALTCTL: 2,  # ALT_HOLD
    FlightMode.AUTO_LOITER: 5,  # LOITER
    FlightMode.AUTO_LAND: 9,  # LAND
    FlightMode.POSCTL: 16,  # POSHOLD
    FlightMode.OFFBOARD: 20,  # GUIDED_NOGPS: attitude/rate targets without a position estimate
}
ARDUPILOT_COPTER_NAMES: dict[int, str] = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    5: "LOITER",
    9: "LAND",
    16: "POSHOLD",
    20: "GUIDED_NOGPS",
}


#: the share of a serial link's raw byte rate (baud / 10, 8N1) that carries the streamed messages: ArduPilot
#: sends a message only when its UART buffer has room and spends the rest on its own telemetry, parameters
#: and back-off; fitted to ArduCopter at 115200 baud, whose HIGHRES_IMU asked at 200 Hz (ATTITUDE 200 Hz,
#: LOCAL_POSITION_NED and ESC telemetry 50 Hz beside it) arrived at ≈ 34 Hz
LINK_EFFICIENCY = 0.41
DEFAULT_ARDUPILOT_BAUD = 921600
PX4_VERSION = 0x010F0000  # 1.15.0: the PX4 release whose offboard interface this emulates
ARDUPILOT_VERSION = 0x04070000  # 4.7.0 (dev): the ArduCopter release this profile was measured against


@dataclass(frozen=True, slots=True)
class AutopilotProfile:
    """How the emulated autopilot presents itself (see the module docstring)."""

    name: ProfileName = ProfileName.PX4
    prearm_delay_s: float = 0.0  # arming fails for this long after boot (simulated), with a PreArm: text
    stream_rate_limit_hz: float = 0.0  # SET_MESSAGE_INTERVAL faster than this → DENIED; 0 = physics rate
    link_rate_max_hz: float = 0.0  # each stream delivered at most this often (its scheduler); 0 = no cap
    link_baud: int = 0  # the serial link's baud rate (8N1): streams share what it carries; 0 = no serial link
    land_detect_s: float = 0.0  # on the ground this long before it counts as landed (ArduPilot: disarm gate)

    def __post_init__(self) -> None:
        for name in ("prearm_delay_s", "stream_rate_limit_hz", "link_rate_max_hz", "land_detect_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(name, f"must be finite and >= 0, got {v!r}")
        if self.link_baud != 0 and not 1200 <= self.link_baud <= 20_000_000:
            raise ConfigError("link_baud", f"must be 0 (none) or 1200..20000000, got {self.link_baud}")

    @property
    def link_bytes_s(self) -> float:
        """Streamed bytes per second the serial link carries (0: unlimited): ``link_baud`` / 10 (8N1) times
        ``LINK_EFFICIENCY``."""
        return self.link_baud / 10.0 * LINK_EFFICIENCY

    @property
    def mav_autopilot(self) -> int:
        """HEARTBEAT.autopilot."""
        if self.name is ProfileName.ARDUPILOT:
            return int(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
        return int(mavlink.MAV_AUTOPILOT_PX4)

    @property
    def boot_mode(self) -> FlightMode:
        return FlightMode.STABILIZED if self.name is ProfileName.ARDUPILOT else FlightMode.MANUAL

    @property
    def takes_actuator_target(self) -> bool:
        """Whether SET_ACTUATOR_CONTROL_TARGET is obeyed (PX4 up to 1.13, and this SITL; ArduPilot never)."""
        return self.name is not ProfileName.ARDUPILOT

    @property
    def flight_sw_version(self) -> int:
        """AUTOPILOT_VERSION.flight_sw_version: bytes (major, minor, patch, FIRMWARE_VERSION_TYPE), MSB
        first."""
        if self.name is ProfileName.ARDUPILOT:
            return ARDUPILOT_VERSION
        return PX4_VERSION

    @property
    def disarm_needs_landed(self) -> bool:
        """ArduPilot refuses a disarm until its land detector agrees (PX4: unless forced)."""
        return self.name is ProfileName.ARDUPILOT

    def supports(self, mode: FlightMode) -> bool:
        """Whether this autopilot has ``mode`` (ArduPilot's take-off is GUIDED's, which is not emulated)."""
        return self.name is not ProfileName.ARDUPILOT or mode in ARDUPILOT_COPTER_MODES

    def custom_mode(self, mode: FlightMode) -> int:
        """HEARTBEAT.custom_mode for ``mode``."""
        if self.name is ProfileName.ARDUPILOT:
            return ARDUPILOT_COPTER_MODES[mode]
        return mode.custom_mode

    def mode_from_command(self, main: int, sub: int) -> FlightMode | None:
        """The mode MAV_CMD_DO_SET_MODE (param2, param3) or SET_MODE.custom_mode asks for (None: unknown).

        PX4's AUTO sub modes other than LOITER and LAND are not emulated (None too, as the caller tells).
        """
        if self.name is ProfileName.ARDUPILOT:
            for mode, number in ARDUPILOT_COPTER_MODES.items():
                if number == main:
                    return mode
            return None
        if main == 4:
            return {2: FlightMode.AUTO_TAKEOFF, 3: FlightMode.AUTO_LOITER, 6: FlightMode.AUTO_LAND}.get(sub)
        for mode in FlightMode:
            if mode.value[0] == main and main != 4:
                return mode
        return None

    def knows_main_mode(self, main: int) -> bool:
        """Whether ``main`` names a mode family of this autopilot (PX4: AUTO exists even if a sub mode
        not)."""
        if self.name is ProfileName.ARDUPILOT:
            return main in ARDUPILOT_COPTER_NAMES
        return any(m.value[0] == main for m in FlightMode)

    def mode_name(self, mode: FlightMode) -> str:
        """The autopilot's own name for ``mode`` (STATUSTEXT and logs)."""
        if self.name is ProfileName.ARDUPILOT:
            return ARDUPILOT_COPTER_NAMES.get(ARDUPILOT_COPTER_MODES[mode], mode.name)
        return mode.name.replace("_", ".", 1) if mode.name.startswith("AUTO_") else mode.name


def default_profile(name: ProfileName) -> AutopilotProfile:
    """The profile as the real autopilot behaves, measured against ArduCopter 4.7-dev SITL for
    ``ardupilot``."""
    if name is ProfileName.ARDUPILOT:
        return AutopilotProfile(
            name,
            prearm_delay_s=20.0,
            stream_rate_limit_hz=200.0,
            link_rate_max_hz=110.0,
            land_detect_s=1.0,
            link_baud=DEFAULT_ARDUPILOT_BAUD,
        )
    return AutopilotProfile(name)
