"""Autopilot parameters: profile, ids, peers, actuator scaling, offboard/failsafe timing, loops, streams."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from asd_mav.errors import ConfigError
from sitl_plant.autopilot.profile import AutopilotProfile, ProfileName, default_profile


@dataclass(frozen=True, slots=True)
class ActuatorScaling:
    """SET_ACTUATOR_CONTROL_TARGET group 0 and SET_ATTITUDE_TARGET thrust: normalised value × maximum."""

    roll_torque_max_nm: float = 1.0
    pitch_torque_max_nm: float = 1.0
    yaw_torque_max_nm: float = 0.2
    thrust_max_n: float = 40.0

    def __post_init__(self) -> None:
        for name in ("roll_torque_max_nm", "pitch_torque_max_nm", "yaw_torque_max_nm", "thrust_max_n"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(name, "must be > 0")


@dataclass(frozen=True, slots=True)
class StreamRates:
    """Streams sent before anyone asks (Hz; 0 = off). SET_MESSAGE_INTERVAL changes them at run time."""

    heartbeat_hz: float = 1.0
    sys_status_hz: float = 1.0
    extended_sys_state_hz: float = 5.0  # landed state, as PX4 sends it
    attitude_hz: float = 50.0
    highres_imu_hz: float = 50.0
    local_position_ned_hz: float = 10.0
    esc_telemetry_hz: float = 10.0

    def __post_init__(self) -> None:
        for name in (
            "heartbeat_hz",
            "sys_status_hz",
            "extended_sys_state_hz",
            "attitude_hz",
            "highres_imu_hz",
            "local_position_ned_hz",
            "esc_telemetry_hz",
        ):
            v = getattr(self, name)
            if not 0.0 <= v <= 1000.0:
                raise ConfigError(name, f"must be in [0, 1000] Hz, got {v!r}")


@dataclass(frozen=True, slots=True)
class InnerLoopTuning:
    """Body-rate PID run at the physics rate (SET_ATTITUDE_TARGET rates, failsafe hold).

    Gains follow from the motor time constant t_m so that the closed inner loop has poles at −bandwidth,
    −fast_pole and −integral_pole (rad/s); see ``control.rate_gains``. Closed loop ≈ ωb ωf/((s + ωb)(s + ωf)),
    close to first order at ωb = 20 rad/s with a 10 ms extra lag.
    """

    bandwidth_rad_s: float = 20.0
    fast_pole_rad_s: float = 100.0
    integral_pole_rad_s: float = 1.0
    integral_limit_rad: float = 0.5  # |∫e dt| clamp, rad

    def __post_init__(self) -> None:
        if not 0.0 < self.bandwidth_rad_s < self.fast_pole_rad_s:
            raise ConfigError("fast_pole_rad_s", "must exceed bandwidth_rad_s > 0")
        if self.integral_pole_rad_s < 0.0 or self.integral_limit_rad < 0.0:
            raise ConfigError("integral_pole_rad_s", "must be >= 0")


#: the largest ``link_jitter_s`` (s a leg): beyond it a link is broken, not jittery
LINK_JITTER_MAX_S = 0.05


def check_link_jitter(link_jitter_s: float, name: str = "link_jitter_s") -> None:
    """ConfigError naming ``name`` unless ``link_jitter_s`` (s a leg) is in [0, LINK_JITTER_MAX_S]."""
    if not (math.isfinite(link_jitter_s) and 0.0 <= link_jitter_s <= LINK_JITTER_MAX_S):
        raise ConfigError(name, f"must be in [0, {LINK_JITTER_MAX_S:g}] s, got {link_jitter_s!r}")


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    """The emulated autopilot: PX4 by default, ArduPilot Copter with ``profile = "ardupilot"``."""

    profile: ProfileName = ProfileName.PX4
    # the profile's own values unless set (None): see ``profile.default_profile``
    prearm_delay_s: float | None = None  # arming refused with PreArm: this long after boot (simulated)
    stream_rate_limit_hz: float | None = None  # SET_MESSAGE_INTERVAL faster than this → DENIED
    link_rate_max_hz: float | None = None  # each stream delivered at most this often (its stream scheduler)
    link_baud: int | None = None  # serial link baud (8N1): the streams share what it carries; 0 = none (UDP)
    land_detect_s: float | None = None  # on the ground this long before it counts as landed
    system_id: int = 1
    component_id: int = 1
    # (sysid, compid) obeyed; empty = anyone, as PX4 (MAVLink 2 signing, not the id, is the security boundary)
    peers: tuple[tuple[int, int], ...] = ()
    offboard_loss_timeout_s: float = 1.0  # no valid setpoint for longer → failsafe (PX4 COM_OF_LOSS_T)
    offboard_min_rate_hz: float = 2.0  # setpoint stream needed to enter and stay in OFFBOARD
    failsafe_hold_s: float = 2.0  # level hold before AUTO.LAND
    land_speed_m_s: float = 0.7
    land_disarm_delay_s: float = 0.5  # on the ground this long in AUTO.LAND → disarm
    takeoff_speed_m_s: float = 1.0  # AUTO.TAKEOFF climb rate (MAV_CMD_NAV_TAKEOFF)
    attitude_gain_rad_s: float = 4.0  # level hold: rate setpoint per rad of angle error
    hold_rate_limit_rad_s: float = 2.0
    vertical_gain_1_s: float = 3.0
    vertical_integral_1_s2: float = 1.0
    max_body_rate_rad_s: float = 20.0  # |rate setpoint| above this is rejected as absurd
    warning_interval_s: float = 1.0  # STATUSTEXT warnings about rejected input at most this often
    # an actuator setpoint answering the sample stamped t is applied at t + this (or on arrival if later):
    # the autopilot's own output delay (mixer cycle), jitter-free; 0 = on arrival (lockstep: at t)
    actuator_delay_s: float = 0.0
    # a jittery link in simulated time: each actuator setpoint takes effect a further U₁ + U₂ later, each
    # uniform in [0, link_jitter_s] (one draw per leg, sample out and setpoint back, as the real-time
    # ``--link-jitter jitter_p99_5ms`` profile: 0.0027 gives p99 5 ms), blended into the physics period it
    # falls in; setpoints may overtake each other, as on that link. Drawn from the session's seed, so a
    # lockstep flight stays deterministic; the companion is not told (it measures no delay in lockstep)
    link_jitter_s: float = 0.0
    inner: InnerLoopTuning = InnerLoopTuning()
    streams: StreamRates = StreamRates()  # the ground-station link
    # the onboard/offboard-API link: what PX4's onboard link streams unasked (a companion asks for more)
    api_streams: StreamRates = StreamRates(
        esc_telemetry_hz=0.0, local_position_ned_hz=10.0, attitude_hz=50.0, highres_imu_hz=50.0
    )

    def __post_init__(self) -> None:
        for name in ("system_id", "component_id"):
            if not 1 <= getattr(self, name) <= 255:
                raise ConfigError(name, "must be 1..255")
        for name in (
            "offboard_loss_timeout_s",
            "offboard_min_rate_hz",
            "land_speed_m_s",
            "takeoff_speed_m_s",
            "attitude_gain_rad_s",
            "hold_rate_limit_rad_s",
            "max_body_rate_rad_s",
            "warning_interval_s",
        ):
            if not getattr(self, name) > 0.0:
                raise ConfigError(name, "must be > 0")
        for name in ("failsafe_hold_s", "land_disarm_delay_s", "vertical_gain_1_s", "vertical_integral_1_s2"):
            if getattr(self, name) < 0.0:
                raise ConfigError(name, "must be >= 0")
        if not 0.0 <= self.actuator_delay_s <= 0.1:
            raise ConfigError("actuator_delay_s", f"must be in [0, 0.1] s, got {self.actuator_delay_s!r}")
        check_link_jitter(self.link_jitter_s)
        for i, (s, c) in enumerate(self.peers):
            if not (0 <= s <= 255 and 0 <= c <= 255):
                raise ConfigError(f"peers[{i}]", "ids must be 0..255")
        self.resolved_profile()  # checks the overrides

    def resolved_profile(self) -> AutopilotProfile:
        """The profile with this config's overrides applied."""
        base = default_profile(self.profile)
        overrides = {
            name: getattr(self, name)
            for name in (
                "prearm_delay_s",
                "stream_rate_limit_hz",
                "link_rate_max_hz",
                "land_detect_s",
                "link_baud",
            )
            if getattr(self, name) is not None
        }
        return dataclasses.replace(base, **overrides)
