"""Telemetry: the messages the autopilot builds and the per-link schedule that sends them.

Each link (ground station, offboard API) has its own ``StreamSchedule``: its intervals, set by
SET_MESSAGE_INTERVAL from that link. Streams run on simulated time, each on the grid of its interval (sample k
at k × interval µs since boot, at the first physics step at or after it), so a rate change takes effect at the
next grid time and its samples do not depend on when within an interval it was handled. Sensor noise is read
by physics step, so two links sending HIGHRES_IMU at one instant send the same sample.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeAlias

from asd_mav.mav import mavlink
from sitl_plant.autopilot.config import StreamRates
from sitl_plant.autopilot.profile import AutopilotProfile
from sitl_plant.dynamics.model import Quadrotor
from sitl_plant.sensors.models import SensorSuite

Message: TypeAlias = Any  # a pymavlink message: fields are dynamic attributes

MSG_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
MSG_SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
MSG_ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
MSG_LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_HIGHRES_IMU = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
MSG_ESC_TELEMETRY_1_TO_4 = mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4
MSG_EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
MSG_AUTOPILOT_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
MSG_MESSAGE_INTERVAL = mavlink.MAVLINK_MSG_ID_MESSAGE_INTERVAL

# Order within one instant: HIGHRES_IMU last, so a peer answering it already has the other samples.
STREAM_ORDER = (
    MSG_HEARTBEAT,
    MSG_SYS_STATUS,
    MSG_EXTENDED_SYS_STATE,
    MSG_ESC_TELEMETRY_1_TO_4,
    MSG_LOCAL_POSITION_NED,
    MSG_ATTITUDE,
    MSG_HIGHRES_IMU,
)
#: bit 10 of MAV_PROTOCOL_CAPABILITY, SET_ACTUATOR_TARGET before the MAVLink definitions retired it
SET_ACTUATOR_TARGET_CAPABILITY = 1024
#: What the autopilot tells a ground station it can do (AUTOPILOT_VERSION.capabilities). Signing is not a
#: capability bit: a signed link shows itself by its signed frames.
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | SET_ACTUATOR_TARGET_CAPABILITY
)
#: What the simulated vehicle has and runs: IMU, rate and attitude control, motors. No baro, magnetometer,
#: GPS, geofence or battery monitor, so none is claimed (a ground station would read a missing geofence as
#: an unhealthy one and warn of a breach).
SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
PREARM_CHECK = mavlink.MAV_SYS_STATUS_PREARM_CHECK
#: health bits of what the vehicle lacks but that has not failed either: health 0 means "error", and a
#: ground station (MAVProxy) reads a geofence health bit of 0 as a breach; ArduPilot sets it unless breached
NOT_FAILED = mavlink.MAV_SYS_STATUS_GEOFENCE
NEVER = 1 << 62


def frame_bytes(msg_id: int) -> int:
    """Bytes of one unsigned MAVLink 2 frame of ``msg_id`` with its whole payload (10 header + 2 CRC)."""
    return 12 + mavlink.mavlink_map[msg_id].unpacker.size


def interval_us(hz: float, min_interval_us: int) -> int:
    """A rate (Hz; ≤ 0 = off) as an interval of at least one physics step (µs; 0 = off)."""
    return 0 if hz <= 0 else max(min_interval_us, round(1e6 / hz))


class StreamSchedule:
    """One link's streams: message id → interval (µs) and next due time (µs, simulated)."""

    def __init__(
        self, defaults: StreamRates, min_interval_us: int, link_cap_us: int = 0, link_bytes_s: float = 0.0
    ) -> None:
        """``link_cap_us``: no stream more often than this (the autopilot's scheduler; 0: none);
        ``link_bytes_s``: the streamed bytes per second the link carries (0: unlimited): when the streams as
        asked need more, every one is slowed by the same factor, as messages that find no room wait."""
        self._min_interval_us = min_interval_us
        self._cap_us = link_cap_us
        self._link_bytes_s = link_bytes_s
        self.intervals: dict[int, int] = {}  # as delivered (the link's cap applied)
        self.asked: dict[int, int] = {}  # as granted to the requester
        self.next_due: dict[int, int] = {}
        s = defaults
        self.defaults = {
            MSG_HEARTBEAT: interval_us(s.heartbeat_hz, min_interval_us),
            MSG_SYS_STATUS: interval_us(s.sys_status_hz, min_interval_us),
            MSG_EXTENDED_SYS_STATE: interval_us(s.extended_sys_state_hz, min_interval_us),
            MSG_ATTITUDE: interval_us(s.attitude_hz, min_interval_us),
            MSG_HIGHRES_IMU: interval_us(s.highres_imu_hz, min_interval_us),
            MSG_LOCAL_POSITION_NED: interval_us(s.local_position_ned_hz, min_interval_us),
            MSG_ESC_TELEMETRY_1_TO_4: interval_us(s.esc_telemetry_hz, min_interval_us),
        }
        for mid, iv in self.defaults.items():
            if iv > 0:
                self.asked[mid] = iv
                self.next_due[mid] = 0
        self._deliver()
        self.next_any = 0  # earliest next_due (0: look now)

    def link_share(self) -> float:
        """The factor (≤ 1) by which the link slows every stream: its byte rate over what the streams as
        asked need (1: it carries them all)."""
        if self._link_bytes_s <= 0.0:
            return 1.0
        need = sum(frame_bytes(mid) * 1e6 / iv for mid, iv in self.asked.items())
        return min(1.0, self._link_bytes_s / need) if need > 0 else 1.0

    def _deliver(self) -> None:
        """``intervals`` as delivered: as asked, at most as often as the scheduler cap, slowed by the link
        share."""
        share = self.link_share()
        self.intervals = {mid: max(self._cap_us, round(iv / share)) for mid, iv in self.asked.items()}

    def stop(self, mid: int) -> None:
        self.intervals.pop(mid, None)
        self.asked.pop(mid, None)
        self.next_due.pop(mid, None)
        self._deliver()
        self.next_any = 0

    def set(self, mid: int, interval: float, t_us: int) -> None:
        """``interval`` µs (0: the default), from simulated time ``t_us`` on (callers check the value)."""
        iv = self.defaults[mid] if interval == 0.0 else max(self._min_interval_us, round(interval))
        if iv <= 0:
            self.stop(mid)
            return
        # The new rate runs on its own simulated-time grid (multiples of the interval since boot), so its
        # sample times do not depend on when the request arrived: a new stream starts at the next grid time
        # (now, if on it), a running one at the next grid time after now.
        running = mid in self.next_due
        self.asked[mid] = iv
        self._deliver()
        delivered = self.intervals[mid]
        self.next_due[mid] = (
            (t_us // delivered + 1) * delivered if running else -(-t_us // delivered) * delivered
        )
        self.next_any = 0

    def due(self, t_us: int) -> list[int]:
        """Ids of the streams due at ``t_us``, in ``STREAM_ORDER``; advances their next due times."""
        if t_us < self.next_any:
            return []
        out: list[int] = []
        nd = self.next_due
        for mid in STREAM_ORDER:
            due = nd.get(mid)
            if due is None or t_us < due:
                continue
            out.append(mid)
            iv = self.intervals[mid]
            due += iv
            nd[mid] = due if due > t_us else t_us + iv
        self.next_any = min(nd.values()) if nd else NEVER
        return out


class Telemetry:
    """Builds the autopilot's messages from the plant, the sensors and the autopilot's state (no RNG draws
    except the sensor samples, which are read by physics step)."""

    def __init__(
        self,
        plant: Quadrotor,
        sensors: SensorSuite,
        profile: AutopilotProfile,
        state: Callable[[], tuple[bool, int, int, int]],
        prearm_ok: Callable[[], bool] | None = None,
    ) -> None:
        """``state()`` → (armed, custom_mode, MAV_MODE_FLAG base bits beyond armed/custom, landed_state);
        ``prearm_ok()``: whether the pre-arm checks pass, for an autopilot that reports them (ArduPilot)."""
        self.plant = plant
        self.sensors = sensors
        self.profile = profile
        self._state = state
        self._prearm_ok = prearm_ok
        self.errors_comm = 0
        self.builders: dict[int, Callable[[], Message]] = {
            MSG_HEARTBEAT: self.heartbeat,
            MSG_SYS_STATUS: self.sys_status,
            MSG_EXTENDED_SYS_STATE: self.extended_sys_state,
            MSG_ATTITUDE: self.attitude,
            MSG_LOCAL_POSITION_NED: self.local_position,
            MSG_HIGHRES_IMU: self.highres_imu,
            MSG_ESC_TELEMETRY_1_TO_4: self.esc_telemetry,
        }

    def heartbeat(self) -> Message:
        """HEARTBEAT now: quadrotor, this profile's autopilot, custom mode, armed flag."""
        armed, custom, flags, _ = self._state()
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | flags
        if armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, self.profile.mav_autopilot, base, custom, status, 3
        )

    def sys_status(self) -> Message:
        errors = min(65535, self.errors_comm)
        present, health = SENSORS, SENSORS | NOT_FAILED
        if self._prearm_ok is not None:  # ArduPilot reports its pre-arm checks as a "sensor"
            present |= PREARM_CHECK
            health |= PREARM_CHECK if self._prearm_ok() else 0
        return mavlink.MAVLink_sys_status_message(
            present, present, health, 0, 16000, -1, -1, 0, errors, 0, 0, 0, 0
        )

    def extended_sys_state(self) -> Message:
        landed = self._state()[3]
        return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)

    def attitude(self) -> Message:
        s = self.sensors.attitude.sample(self.plant)
        e, w = s.euler_rad, s.rate_rad_s
        return mavlink.MAVLink_attitude_message(s.t_us // 1000, e[0], e[1], e[2], w[0], w[1], w[2])

    def highres_imu(self) -> Message:
        s = self.sensors.imu.sample(self.plant)
        a, g = s.accel_m_s2, s.gyro_rad_s
        return mavlink.MAVLink_highres_imu_message(
            s.t_us, a[0], a[1], a[2], g[0], g[1], g[2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0x3F
        )

    def local_position(self) -> Message:
        p = self.plant
        return mavlink.MAVLink_local_position_ned_message(p.t_us // 1000, p.px, p.py, p.pz, p.vx, p.vy, p.vz)

    def esc_telemetry(self) -> Message:
        rpm = self.sensors.esc.sample_rpm(self.plant)
        return mavlink.MAVLink_esc_telemetry_1_to_4_message(
            [0] * 4, [1600] * 4, [0] * 4, [0] * 4, list(rpm), [0] * 4
        )

    def autopilot_version(self, system_id: int) -> Message:
        """AUTOPILOT_VERSION of the profile: its version, and the actuator-target bit only where it is
        obeyed."""
        uid = 0x5349_544C_0000_0000 | system_id  # "SITL" + system id: stable, unique per vehicle id
        profile = self.profile
        caps = CAPABILITIES
        if not profile.takes_actuator_target:
            caps &= ~SET_ACTUATOR_TARGET_CAPABILITY
        return mavlink.MAVLink_autopilot_version_message(
            caps, profile.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid
        )
