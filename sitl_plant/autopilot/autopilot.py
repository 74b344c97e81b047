"""The emulated PX4-like autopilot: decoded MAVLink in, MAVLink messages to send out. No sockets, no clocks.

Time is the plant's simulated time (µs since boot). The runner calls, per physics period::

    autopilot.control()   # before plant.step(): offboard watchdog, failsafe, inner loops → rotor commands
    plant.step()
    autopilot.due()       # after: stream messages due at the new time (and queued ones)

and ``autopilot.handle(msg)`` for every decoded message, ``autopilot.reject(reason, detail)`` for datagrams
the link could not decode.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, TypeAlias

from asd_mav.mav import mavlink
from sitl_plant.autopilot.config import ActuatorScaling, AutopilotConfig
from sitl_plant.autopilot.control import LevelHold, RatePid
from sitl_plant.autopilot.modes import FlightMode, RejectReason
from sitl_plant.dynamics.config import AirframeConfig
from sitl_plant.dynamics.mixer import Mixer
from sitl_plant.dynamics.model import Quadrotor
from sitl_plant.dynamics.rotation import quat_to_euler, wrap_pi
from sitl_plant.sensors.models import SensorSuite

Message: TypeAlias = Any  # a pymavlink message: fields are dynamic attributes

MSG_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
MSG_SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
MSG_ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
MSG_LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_HIGHRES_IMU = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
MSG_ESC_TELEMETRY_1_TO_4 = mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4
MSG_AUTOPILOT_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
MSG_MESSAGE_INTERVAL = mavlink.MAVLINK_MSG_ID_MESSAGE_INTERVAL

# Order within one instant: HIGHRES_IMU last, so a peer answering it already has the other samples.
STREAM_ORDER = (
    MSG_HEARTBEAT,
    MSG_SYS_STATUS,
    MSG_ESC_TELEMETRY_1_TO_4,
    MSG_LOCAL_POSITION_NED,
    MSG_ATTITUDE,
    MSG_HIGHRES_IMU,
)
ATTITUDE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE  # 128
THRUST_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE  # 64
RATE_IGNORE = (1, 2, 4)  # body roll / pitch / yaw rate ignore bits
FORCE_DISARM_MAGIC = 21196
MAX_DELAYED = 256  # actuator setpoints held for actuator_delay_s at most (a flood drops the oldest)
PX4_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
)


class SetpointKind(enum.Enum):
    """What the latest valid setpoint asks for."""

    NONE = "none"
    ACTUATOR = "actuator"  # normalised torques + thrust through the mixer
    RATES = "rates"  # body rates + thrust through the inner rate PID
    ATTITUDE = "attitude"  # quaternion + thrust through the attitude P loop and the rate PID


@dataclass(frozen=True, slots=True)
class SetpointStamp:
    """The sample time a setpoint answers: ``time_us`` at ``resolution_us`` (1 for time_usec, 1000 for ms)."""

    time_us: int
    resolution_us: int

    def covers(self, t_us: int) -> bool:
        """True when this setpoint answers the sensor sample stamped ``t_us``."""
        return (t_us // self.resolution_us) * self.resolution_us == self.time_us


@dataclass(frozen=True, slots=True)
class HandleResult:
    """Messages to send in reply, and the stamp of the message if it was a valid setpoint."""

    replies: tuple[Message, ...] = ()
    setpoint: SetpointStamp | None = None


@dataclass(frozen=True, slots=True)
class Event:
    """Something worth a line in ``/events``: mode, arming, failsafe, rejected input."""

    t_us: int
    kind: str
    text: str
    fields: dict[str, Any] = field(default_factory=dict)


NOTHING = HandleResult()


class Autopilot:
    """Modes, arming, offboard watchdog and failsafe, mixer and inner loops, and the telemetry streams."""

    def __init__(
        self,
        cfg: AutopilotConfig,
        scaling: ActuatorScaling,
        airframe: AirframeConfig,
        plant: Quadrotor,
        sensors: SensorSuite,
    ) -> None:
        self.cfg = cfg
        self.scaling = scaling
        self.plant = plant
        self.sensors = sensors
        self.mixer = Mixer(airframe)
        self.rate_pid = RatePid(airframe, cfg.inner, plant.dt_s)
        self.hold = LevelHold(airframe, cfg, plant.dt_s)
        self._peers = frozenset(cfg.peers)
        self._sysid = cfg.system_id
        self._compid = cfg.component_id
        self._timeout_us = round(cfg.offboard_loss_timeout_s * 1e6)
        self._min_gap_us = round(1e6 / cfg.offboard_min_rate_hz)
        self._hold_us = round(cfg.failsafe_hold_s * 1e6)
        self._land_disarm_us = round(cfg.land_disarm_delay_s * 1e6)
        self._warn_us = round(cfg.warning_interval_s * 1e6)
        self.armed = False
        self.mode = FlightMode.MANUAL
        self.rejects: dict[RejectReason, int] = {r: 0 for r in RejectReason}
        self.unhandled = 0
        self.events: list[Event] = []
        self._pending: list[Message] = []
        self._last_warn_us: int | None = None
        self._last_sp_us: int | None = None
        self._prev_sp_us: int | None = None
        self._sp_kind = SetpointKind.NONE
        self._sp_rotor = (0.0, 0.0, 0.0, 0.0)
        self._sp_rates = (0.0, 0.0, 0.0)
        self._sp_quat = (1.0, 0.0, 0.0, 0.0)
        self._sp_thrust_n = 0.0
        self._failsafe_since_us: int | None = None
        self._ground_since_us: int | None = None
        self._rotors_off = True
        self._delay_us = round(cfg.actuator_delay_s * 1e6)
        #: actuator setpoints waiting for their application time (µs, rotor speed commands), in order
        self._delayed: deque[tuple[int, tuple[float, float, float, float]]] = deque(maxlen=MAX_DELAYED)
        self._min_interval_us = plant.dt_us  # every stream at most once per physics step
        self._intervals: dict[int, int] = {}
        self._next_due: dict[int, int] = {}
        self._default_intervals = self._defaults()
        for mid, iv in self._default_intervals.items():
            if iv > 0:
                self._intervals[mid] = iv
                self._next_due[mid] = 0
        self._next_any = 0
        self._builders = {
            MSG_HEARTBEAT: self.heartbeat,
            MSG_SYS_STATUS: self._sys_status,
            MSG_ATTITUDE: self._attitude,
            MSG_LOCAL_POSITION_NED: self._local_position,
            MSG_HIGHRES_IMU: self._highres_imu,
            MSG_ESC_TELEMETRY_1_TO_4: self._esc_telemetry,
        }
        plant.set_rotor_commands(0.0, 0.0, 0.0, 0.0)

    # ------------------------------------------------------------------ state

    @property
    def t_us(self) -> int:
        return self.plant.t_us

    @property
    def last_setpoint_us(self) -> int | None:
        """Simulated time at which the latest valid setpoint arrived (None before any)."""
        return self._last_sp_us

    @property
    def setpoint_kind(self) -> SetpointKind:
        return self._sp_kind

    def stream_intervals_us(self) -> dict[int, int]:
        """Active streams: message id → interval, µs."""
        return dict(self._intervals)

    def _defaults(self) -> dict[int, int]:
        s = self.cfg.streams

        def iv(hz: float) -> int:
            return 0 if hz <= 0 else max(self._min_interval_us, round(1e6 / hz))

        return {
            MSG_HEARTBEAT: iv(s.heartbeat_hz),
            MSG_SYS_STATUS: iv(s.sys_status_hz),
            MSG_ATTITUDE: iv(s.attitude_hz),
            MSG_HIGHRES_IMU: iv(s.highres_imu_hz),
            MSG_LOCAL_POSITION_NED: iv(s.local_position_ned_hz),
            MSG_ESC_TELEMETRY_1_TO_4: iv(s.esc_telemetry_hz),
        }

    def _event(self, kind: str, text: str, **fields: Any) -> None:
        self.events.append(Event(self.t_us, kind, text, fields))

    def _queue(self, msg: Message) -> None:
        self._pending.append(msg)
        self._next_any = 0

    def _statustext(self, severity: int, text: str) -> Message:
        return mavlink.MAVLink_statustext_message(severity, text[:50].encode())

    # ------------------------------------------------------------------ input

    def reject(self, reason: RejectReason, detail: str) -> HandleResult:
        """Count a dropped input; a STATUSTEXT warning at most every ``warning_interval_s`` of sim time."""
        self.rejects[reason] += 1
        self._event("rejected", detail, reason=reason.value, count=self.rejects[reason])
        t = self.t_us
        if self._last_warn_us is None or t - self._last_warn_us >= self._warn_us:
            self._last_warn_us = t
            text = f"SITL rejected {reason.value}: {detail}"
            return HandleResult((self._statustext(mavlink.MAV_SEVERITY_WARNING, text),))
        return NOTHING

    def handle(self, msg: Message) -> HandleResult:
        """Act on one decoded message from the link."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        mid = msg.get_msgId()
        if src not in self._peers:
            return self.reject(RejectReason.UNKNOWN_PEER, f"{msg.get_type()} from {src[0]}/{src[1]}")
        if mid == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
            return self._command(msg)
        if mid == mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET:
            return self._actuator_target(msg)
        if mid == mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            return self._attitude_target(msg)
        if mid != MSG_HEARTBEAT:
            self.unhandled += 1
        return NOTHING

    def _for_us(self, msg: Message) -> bool:
        return msg.target_system in (0, self._sysid) and msg.target_component in (0, self._compid)

    def _accept_setpoint(self) -> None:
        self._prev_sp_us = self._last_sp_us
        self._last_sp_us = self.t_us

    def _actuator_target(self, msg: Message) -> HandleResult:
        if not self._for_us(msg):
            return self.reject(RejectReason.WRONG_TARGET, f"actuator target {msg.target_system}")
        if msg.group_mlx != 0:
            return self.reject(RejectReason.UNSUPPORTED, f"actuator group {msg.group_mlx}")
        c = msg.controls
        roll, pitch, yaw, thrust = c[0], c[1], c[2], c[3]
        isfinite = math.isfinite
        if not (isfinite(roll) and isfinite(pitch) and isfinite(yaw) and isfinite(thrust)):
            return self.reject(RejectReason.NON_FINITE, "actuator controls")
        if abs(roll) > 1.0 or abs(pitch) > 1.0 or abs(yaw) > 1.0 or not 0.0 <= thrust <= 1.0:
            return self.reject(RejectReason.OUT_OF_RANGE, "actuator controls")
        s = self.scaling
        cmd = self.mixer.mix(
            thrust * s.thrust_max_n,
            roll * s.roll_torque_max_nm,
            pitch * s.pitch_torque_max_nm,
            yaw * s.yaw_torque_max_nm,
        )
        self._sp_kind = SetpointKind.ACTUATOR
        self._accept_setpoint()
        t = self.t_us
        if self._delay_us:
            # at stamp + delay, never later than now + delay (a stamp from the future is not a reason to wait)
            at = min(int(msg.time_usec) + self._delay_us, t + self._delay_us)
            if at > t:
                self._delayed.append((at, cmd.rotor_speed_rad_s))
                return HandleResult((), SetpointStamp(msg.time_usec, 1))
        self._apply_actuator(cmd.rotor_speed_rad_s)
        return HandleResult((), SetpointStamp(msg.time_usec, 1))

    def _apply_actuator(self, rotor: tuple[float, float, float, float]) -> None:
        self._sp_rotor = rotor
        if self.armed and self.mode is FlightMode.OFFBOARD:
            self.plant.set_rotor_commands(*rotor)
            self._rotors_off = False

    def _attitude_target(self, msg: Message) -> HandleResult:
        if not self._for_us(msg):
            return self.reject(RejectReason.WRONG_TARGET, f"attitude target {msg.target_system}")
        mask = msg.type_mask
        if mask & THRUST_IGNORE:
            return self.reject(RejectReason.UNSUPPORTED, "attitude target without thrust")
        rates = [
            0.0 if mask & bit else v
            for bit, v in zip(
                RATE_IGNORE, (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate), strict=True
            )
        ]
        thrust = msg.thrust
        quat = tuple(msg.q)
        use_att = not mask & ATTITUDE_IGNORE
        values = [*rates, thrust, *(quat if use_att else ())]
        if not all(math.isfinite(v) for v in values):
            return self.reject(RejectReason.NON_FINITE, "attitude target")
        lim = self.cfg.max_body_rate_rad_s
        if any(abs(v) > lim for v in rates) or not 0.0 <= thrust <= 1.0:
            return self.reject(RejectReason.OUT_OF_RANGE, "attitude target rates/thrust")
        if use_att:
            n = math.sqrt(sum(v * v for v in quat))
            if not 0.9 <= n <= 1.1:
                return self.reject(RejectReason.OUT_OF_RANGE, "attitude target quaternion")
            self._sp_quat = (quat[0] / n, quat[1] / n, quat[2] / n, quat[3] / n)
            self._sp_kind = SetpointKind.ATTITUDE
        else:
            self._sp_kind = SetpointKind.RATES
        self._sp_rates = (rates[0], rates[1], rates[2])
        self._sp_thrust_n = thrust * self.scaling.thrust_max_n
        self._accept_setpoint()
        return HandleResult((), SetpointStamp(msg.time_boot_ms * 1000, 1000))

    # ------------------------------------------------------------------ commands

    def _ack(self, msg: Message, result: int) -> Message:
        return mavlink.MAVLink_command_ack_message(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )

    def _command(self, msg: Message) -> HandleResult:
        if not self._for_us(msg):
            return self.reject(RejectReason.WRONG_TARGET, f"command {msg.command} for {msg.target_system}")
        cmd = msg.command
        params = (msg.param1, msg.param2, msg.param3)
        if cmd in (
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
            mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
            mavlink.MAV_CMD_REQUEST_MESSAGE,
        ) and not all(math.isfinite(v) for v in params[:2]):
            bad = self.reject(RejectReason.NON_FINITE, f"command {cmd} params")
            return HandleResult((self._ack(msg, mavlink.MAV_RESULT_DENIED), *bad.replies))
        extra: list[Message] = []
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self._arm_disarm(msg, extra)
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            result = self._set_mode(msg, extra)
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(int(msg.param1), msg.param2)
        elif cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            result = self._request(MSG_MESSAGE_INTERVAL, msg.param1, extra)
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            result = self._request(int(msg.param1), msg.param2, extra)
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = self._request(MSG_AUTOPILOT_VERSION, 0.0, extra)
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        self._event("command", f"command {cmd} → result {result}", command=cmd, result=result)
        return HandleResult((self._ack(msg, result), *extra))

    def _arm_disarm(self, msg: Message, extra: list[Message]) -> int:
        action = round(msg.param1)
        forced = round(msg.param2) == FORCE_DISARM_MAGIC if math.isfinite(msg.param2) else False
        if action == 1:
            if not self.armed:
                self._set_armed(True, "command")
                extra.append(self.heartbeat())
            return mavlink.MAV_RESULT_ACCEPTED
        if action == 0:
            if not self.armed:
                return mavlink.MAV_RESULT_ACCEPTED
            if not self.plant.grounded and not forced:
                extra.append(self._statustext(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed"))
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            self._set_armed(False, "command")
            extra.append(self.heartbeat())
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _set_armed(self, armed: bool, why: str) -> None:
        self.armed = armed
        self._event("arming", f"{'armed' if armed else 'disarmed'} by {why}", armed=armed)
        self.rate_pid.reset()
        if armed:
            self._enter_mode_actuation()
        else:
            self.plant.set_rotor_commands(0.0, 0.0, 0.0, 0.0)
            self._rotors_off = True
            self._ground_since_us = None

    def _stream_alive(self) -> bool:
        """Setpoints arriving at ≥ offboard_min_rate_hz: the last two valid ones close enough, and recent."""
        t = self.t_us
        last, prev = self._last_sp_us, self._prev_sp_us
        if last is None or prev is None:
            return False
        return t - last <= self._min_gap_us and last - prev <= self._min_gap_us

    def _set_mode(self, msg: Message, extra: list[Message]) -> int:
        base, main, sub = (
            round(msg.param1),
            round(msg.param2),
            round(msg.param3) if math.isfinite(msg.param3) else 0,
        )
        if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_DENIED
        if main == 4:
            if sub not in (3, 6):
                extra.append(self._statustext(mavlink.MAV_SEVERITY_ERROR, "Unsupported auto mode"))
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            target = FlightMode.AUTO_LOITER if sub == 3 else FlightMode.AUTO_LAND
        else:
            found = [m for m in FlightMode if m.value[0] == main]
            if not found:
                return mavlink.MAV_RESULT_DENIED
            target = found[0]
        if target is FlightMode.OFFBOARD and not self._stream_alive():
            extra.append(
                self._statustext(mavlink.MAV_SEVERITY_CRITICAL, "Offboard rejected: no setpoint stream")
            )
            self._event("mode_rejected", "offboard without a setpoint stream", mode=target.name)
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        self._failsafe_since_us = None
        if target is not self.mode:
            self._change_mode(target, "command")
            extra.append(self.heartbeat())
        return mavlink.MAV_RESULT_ACCEPTED

    def _change_mode(self, mode: FlightMode, why: str) -> None:
        self._event(
            "mode", f"{self.mode.name} → {mode.name} ({why})", mode=mode.name, previous=self.mode.name
        )
        self.mode = mode
        self._ground_since_us = None
        _, _, yaw = quat_to_euler(self.plant.qw, self.plant.qx, self.plant.qy, self.plant.qz)
        self.hold.reset(yaw)
        self.rate_pid.reset()
        self._enter_mode_actuation()

    def _enter_mode_actuation(self) -> None:
        if self.armed and self.mode is FlightMode.OFFBOARD and self._sp_kind is SetpointKind.ACTUATOR:
            self.plant.set_rotor_commands(*self._sp_rotor)
            self._rotors_off = False

    def _set_interval(self, mid: int, interval: float) -> int:
        if mid not in self._builders:
            return mavlink.MAV_RESULT_UNSUPPORTED
        if interval == -1.0:
            self._intervals.pop(mid, None)
            self._next_due.pop(mid, None)
        elif interval == 0.0 or interval > 0.0:
            iv = (
                self._default_intervals[mid]
                if interval == 0.0
                else max(self._min_interval_us, round(interval))
            )
            if iv <= 0:
                self._intervals.pop(mid, None)
                self._next_due.pop(mid, None)
            else:
                # The new rate runs on its own simulated-time grid (multiples of the interval since boot), so
                # its sample times do not depend on when the request arrived: a new stream starts at the next
                # grid time (now, if on it), a running one at the next grid time after now.
                running = mid in self._next_due
                self._intervals[mid] = iv
                t = self.t_us
                self._next_due[mid] = (t // iv + 1) * iv if running else -(-t // iv) * iv
        else:
            return mavlink.MAV_RESULT_DENIED
        self._next_any = 0
        self._event("stream", f"message {mid} interval {self._intervals.get(mid, -1)} us", message_id=mid)
        return mavlink.MAV_RESULT_ACCEPTED

    def _request(self, mid: int, param2: float, extra: list[Message]) -> int:
        if mid == MSG_MESSAGE_INTERVAL:
            which = round(param2)
            iv = self._intervals.get(which, -1 if which in self._builders else 0)
            extra.append(mavlink.MAVLink_message_interval_message(which, iv))
            return mavlink.MAV_RESULT_ACCEPTED
        if mid == MSG_AUTOPILOT_VERSION:
            extra.append(
                mavlink.MAVLink_autopilot_version_message(
                    PX4_CAPABILITIES, 0x010F0000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0
                )
            )
            return mavlink.MAV_RESULT_ACCEPTED
        build = self._builders.get(mid)
        if build is None:
            return mavlink.MAV_RESULT_UNSUPPORTED
        extra.append(build())
        return mavlink.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ per physics step

    @property
    def next_due_us(self) -> int:
        """Simulated time of the next message ``due()`` would return (0: something is queued)."""
        return self._next_any

    def control_idle_until_us(self) -> int:
        """``control()`` does nothing at any plant time ≤ this (−1: it must run every step).

        Disarmed, or in OFFBOARD with an actuator setpoint until the loss deadline: the rotor commands are
        held, so the runner may batch physics steps (``Quadrotor.step_n``) without changing the result.
        """
        due = self._delayed[0][0] - 1 if self._delayed else 1 << 62  # a held setpoint is applied by control()
        if not self.armed:
            return due
        if self.mode is FlightMode.OFFBOARD and self._sp_kind is SetpointKind.ACTUATOR:
            last = self._last_sp_us
            return -1 if last is None else min(last + self._timeout_us, due)
        return -1

    def control(self) -> None:
        """Watchdog, failsafe and the internal loops; sets the plant's rotor commands. Call before step()."""
        plant = self.plant
        t = plant.t_us
        delayed = self._delayed
        while delayed and delayed[0][0] <= t:
            self._apply_actuator(delayed.popleft()[1])
        if not self.armed:
            return
        mode = self.mode
        if mode is FlightMode.OFFBOARD:
            last = self._last_sp_us
            if last is None or t - last > self._timeout_us:
                self._failsafe(t)
                return
            kind = self._sp_kind
            if kind is SetpointKind.ACTUATOR:
                return
            if kind is SetpointKind.ATTITUDE:
                self._rates_to_rotors(self._attitude_rates(), self._sp_thrust_n)
            else:
                self._rates_to_rotors(self._sp_rates, self._sp_thrust_n)
            return
        if mode is FlightMode.AUTO_LAND:
            if plant.grounded:
                if self._ground_since_us is None:
                    self._ground_since_us = t
                if t - self._ground_since_us >= self._land_disarm_us:
                    self._set_armed(False, "landing")
                    self._queue(self.heartbeat())
                    return
            out = self.hold.step(plant, self.cfg.land_speed_m_s)
            self._rates_to_rotors(out.rate_sp_rad_s, out.thrust_n)
            return
        if self._failsafe_since_us is not None and t - self._failsafe_since_us >= self._hold_us:
            self._failsafe_since_us = None
            self._change_mode(FlightMode.AUTO_LAND, "failsafe")
            self._queue(self._statustext(mavlink.MAV_SEVERITY_WARNING, "Failsafe: landing"))
            self._queue(self.heartbeat())
            return
        if plant.grounded:
            if not self._rotors_off:
                plant.set_rotor_commands(0.0, 0.0, 0.0, 0.0)
                self._rotors_off = True
            return
        out = self.hold.step(plant, 0.0)
        self._rates_to_rotors(out.rate_sp_rad_s, out.thrust_n)

    def _failsafe(self, t: int) -> None:
        self._change_mode(FlightMode.AUTO_LOITER, "failsafe: offboard setpoints lost")
        self._failsafe_since_us = t
        self._event("failsafe", "offboard setpoints lost", last_setpoint_us=self._last_sp_us)
        self._queue(self._statustext(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: offboard signal lost, hold"))
        self._queue(self.heartbeat())
        out = self.hold.step(self.plant, 0.0)
        self._rates_to_rotors(out.rate_sp_rad_s, out.thrust_n)

    def _attitude_rates(self) -> tuple[float, float, float]:
        p = self.plant
        r, pi, y = quat_to_euler(p.qw, p.qx, p.qy, p.qz)
        rs, ps, ys = quat_to_euler(*self._sp_quat)
        k = self.cfg.attitude_gain_rad_s
        ff = self._sp_rates
        return (ff[0] + k * wrap_pi(rs - r), ff[1] + k * (ps - pi), ff[2] + k * wrap_pi(ys - y))

    def _rates_to_rotors(self, rate_sp: tuple[float, float, float], thrust_n: float) -> None:
        p = self.plant
        tx, ty, tz = self.rate_pid.step(rate_sp, (p.p, p.q, p.r))
        cmd = self.mixer.mix(thrust_n, tx, ty, tz)
        p.set_rotor_commands(*cmd.rotor_speed_rad_s)
        self._rotors_off = False

    def due(self) -> list[Message]:
        """Messages to send now: queued ones, then the streams due at the plant's current time."""
        t = self.plant.t_us
        if t < self._next_any:
            return []
        out = self._pending
        self._pending = []
        nd = self._next_due
        for mid in STREAM_ORDER:
            due = nd.get(mid)
            if due is None or t < due:
                continue
            out.append(self._builders[mid]())
            iv = self._intervals[mid]
            due += iv
            nd[mid] = due if due > t else t + iv
        self._next_any = min(nd.values()) if nd else 1 << 62
        return out

    # ------------------------------------------------------------------ message builders

    def heartbeat(self) -> Message:
        """HEARTBEAT now: quadrotor, PX4, custom mode, armed flag (built without any RNG draw)."""
        mode = self.mode
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if mode is FlightMode.OFFBOARD:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif mode in (FlightMode.AUTO_LOITER, FlightMode.AUTO_LAND):
            base |= (
                mavlink.MAV_MODE_FLAG_AUTO_ENABLED
                | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            )
        else:
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, mode.custom_mode, status, 3
        )

    def _sys_status(self) -> Message:
        sensors = (
            mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        )
        errors = min(65535, sum(self.rejects.values()))
        return mavlink.MAVLink_sys_status_message(
            sensors, sensors, sensors, 0, 16000, -1, -1, 0, errors, 0, 0, 0, 0
        )

    def _attitude(self) -> Message:
        s = self.sensors.attitude.sample(self.plant)
        e, w = s.euler_rad, s.rate_rad_s
        return mavlink.MAVLink_attitude_message(s.t_us // 1000, e[0], e[1], e[2], w[0], w[1], w[2])

    def _highres_imu(self) -> Message:
        s = self.sensors.imu.sample(self.plant)
        a, g = s.accel_m_s2, s.gyro_rad_s
        return mavlink.MAVLink_highres_imu_message(
            s.t_us, a[0], a[1], a[2], g[0], g[1], g[2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0x3F
        )

    def _local_position(self) -> Message:
        p = self.plant
        return mavlink.MAVLink_local_position_ned_message(p.t_us // 1000, p.px, p.py, p.pz, p.vx, p.vy, p.vz)

    def _esc_telemetry(self) -> Message:
        rpm = self.sensors.esc.sample_rpm(self.plant)
        return mavlink.MAVLink_esc_telemetry_1_to_4_message(
            [0] * 4, [1600] * 4, [0] * 4, [0] * 4, list(rpm), [0] * 4
        )
