"""The emulated autopilot: decoded MAVLink in, MAVLink messages to send out. No sockets, no clocks.

Time is the plant's simulated time (µs since boot). The runner calls, per physics period::

    autopilot.control()   # before plant.step(): offboard watchdog, failsafe, inner loops → rotor commands
    plant.step()
    autopilot.due()       # after: stream messages due at the new time (and queued ones); see ``routes``

and ``autopilot.handle(msg, link)`` for every decoded message, ``autopilot.reject(reason, detail)`` for
datagrams the link could not decode. The parts live in their own modules: ``commands`` (COMMAND_LONG/INT and
ACKs), ``supervisor`` (modes, arming, failsafe), ``actuation`` (setpoints, inner loops, mixer), ``streams``
(telemetry per link), ``params`` (the parameter protocol) and ``profile`` (PX4 or ArduPilot on the wire).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, TypeAlias

import numpy as np

from asd_mav.mav import mavlink
from sitl_plant.autopilot.actuation import Actuation, Refused, SetpointKind, SetpointStamp
from sitl_plant.autopilot.commands import (
    MSG_COMMAND_INT,
    MSG_COMMAND_LONG,
    SUPPORTED,
    Command,
    ack,
    command_name,
    decode_command,
)
from sitl_plant.autopilot.config import ActuatorScaling, AutopilotConfig
from sitl_plant.autopilot.ftp import ftp_reply
from sitl_plant.autopilot.modes import FlightMode, RejectReason
from sitl_plant.autopilot.params import ParamTable
from sitl_plant.autopilot.profile import ProfileName
from sitl_plant.autopilot.streams import (
    MSG_AUTOPILOT_VERSION,
    MSG_HEARTBEAT,
    MSG_HIGHRES_IMU,
    MSG_MESSAGE_INTERVAL,
    STREAM_ORDER,
    StreamSchedule,
    Telemetry,
)
from sitl_plant.autopilot.supervisor import DEFAULT_TAKEOFF_M, FORCE_DISARM_MAGIC, Supervisor, statustext
from sitl_plant.dynamics.config import AirframeConfig
from sitl_plant.dynamics.model import Quadrotor
from sitl_plant.sensors.models import SensorSuite

Message: TypeAlias = Any  # a pymavlink message: fields are dynamic attributes

__all__ = [
    "MSG_HEARTBEAT",
    "MSG_HIGHRES_IMU",
    "Autopilot",
    "Event",
    "HandleResult",
    "SetpointKind",
    "SetpointStamp",
]

GCS_LINK = 0  # the ground-station link (sends to 14550)
API_LINK = 1  # the onboard/offboard-API link (sends to 14540)
GCS_BIT, API_BIT = 1 << GCS_LINK, 1 << API_LINK  # bits of ``Autopilot.routes``
ALL_LINKS = GCS_BIT | API_BIT
_SETPOINT_IDS = (
    mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET,
    mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
)


@dataclass(frozen=True, slots=True)
class HandleResult:
    """Messages to send in reply, and the stamp of the message if it was a valid setpoint."""

    replies: tuple[Message, ...] = ()
    setpoint: SetpointStamp | None = None
    rejected: bool = False  # dropped and counted (a rejected message never moves the answer address)


@dataclass(frozen=True, slots=True)
class Event:
    """Something worth a line in ``/events``: mode, arming, failsafe, rejected input, parameter change."""

    t_us: int
    kind: str
    text: str
    fields: dict[str, Any] = field(default_factory=dict)


NOTHING = HandleResult()


class Autopilot:
    """The facade over commands, modes/arming/failsafe, actuation, streams and parameters."""

    def __init__(
        self,
        cfg: AutopilotConfig,
        scaling: ActuatorScaling,
        airframe: AirframeConfig,
        plant: Quadrotor,
        sensors: SensorSuite,
        rng: np.random.Generator | None = None,
    ) -> None:
        """``rng``: the link jitter's draws (``cfg.link_jitter_s`` > 0)."""
        self.cfg = cfg
        self.profile = cfg.resolved_profile()
        self.plant = plant
        self.sensors = sensors
        self._peers = frozenset(cfg.peers)
        self._sysid = cfg.system_id
        self._compid = cfg.component_id
        self._warn_us = round(cfg.warning_interval_s * 1e6)
        self.rejects: dict[RejectReason, int] = {r: 0 for r in RejectReason}
        self.unhandled = 0
        #: real time: the vehicle clock when the input being handled arrived (ns since boot, between physics
        #: ticks); None: input is handled at the plant's tick (lockstep)
        self.arrival_ns: int | None = None
        self._unhandled_said: set[str] = set()  # message types already reported as having no handler
        self.events: list[Event] = []
        self._pending: list[Message] = []
        self._last_warn_us: int | None = None
        self.act = Actuation(cfg, scaling, airframe, plant, rng)
        self.sup = Supervisor(cfg, self.profile, self.act, self._event, self._queue)
        reports_prearm = self.profile.name is ProfileName.ARDUPILOT
        #: next time the failing pre-arm checks are announced (ArduPilot repeats them; None: they pass)
        self._prearm_text_us: int | None = 0 if reports_prearm and self.profile.prearm_delay_s > 0 else None
        self.telemetry = Telemetry(
            plant, sensors, self.profile, self._hb_state, self.sup.prearm_ok if reports_prearm else None
        )
        self._builders = self.telemetry.builders
        cap_hz = self.profile.link_rate_max_hz
        cap_us = round(1e6 / cap_hz) if cap_hz > 0 else 0
        self._cap_us = cap_us
        link = self.profile.link_bytes_s
        self._link_bytes_s = link
        self.gcs_streams = StreamSchedule(cfg.streams, plant.dt_us, cap_us, link)  # ≤ once per physics step
        self.api_streams: StreamSchedule | None = None  # opened by a runner that has the API link
        self.params = ParamTable(self, airframe)
        #: which links each message of the last ``due()`` goes to (bit 0: GCS, bit 1: API), in order
        self.routes: list[int] = []

    def open_api_link(self) -> None:
        """Give the API link its own streams (its defaults: ``[autopilot.api_streams]``)."""
        if self.api_streams is None:
            self.api_streams = StreamSchedule(
                self.cfg.api_streams, self.plant.dt_us, self._cap_us, self._link_bytes_s
            )

    # ------------------------------------------------------------------ state

    @property
    def t_us(self) -> int:
        return self.plant.t_us

    @property
    def armed(self) -> bool:
        return self.sup.armed

    @property
    def mode(self) -> FlightMode:
        return self.sup.mode

    @property
    def last_setpoint_us(self) -> int | None:
        """Simulated time at which the latest valid setpoint arrived (None before any)."""
        return self.sup.last_sp_us

    @property
    def setpoint_kind(self) -> SetpointKind:
        return self.act.kind

    def streams(self, link: int) -> StreamSchedule | None:
        return self.gcs_streams if link == GCS_LINK else self.api_streams

    def stream_intervals_us(self, link: int = GCS_LINK) -> dict[int, int]:
        """Active streams of ``link``: message id → interval as delivered, µs."""
        sched = self.streams(link)
        return dict(sched.intervals) if sched is not None else {}

    def _hb_state(self) -> tuple[bool, int, int, int]:
        sup = self.sup
        return sup.armed, self.profile.custom_mode(sup.mode), sup.mode_flags(), sup.landed_state()

    def _event(self, kind: str, text: str, **fields: Any) -> None:
        self.events.append(Event(self.t_us, kind, text, fields))

    record_event = _event  # for the parts (parameters) that report changes

    def _queue(self, msg: Message) -> None:
        self._pending.append(msg)
        self.gcs_streams.next_any = 0
        if self.api_streams is not None:
            self.api_streams.next_any = 0

    def heartbeat(self) -> Message:
        """HEARTBEAT now (built without any RNG draw)."""
        return self.telemetry.heartbeat()

    # ------------------------------------------------------------------ input

    def reject(self, reason: RejectReason, detail: str) -> HandleResult:
        """Count a dropped input; a STATUSTEXT warning at most every ``warning_interval_s`` of sim time."""
        self.rejects[reason] += 1
        self.telemetry.errors_comm += 1
        self._event("rejected", detail, reason=reason.value, count=self.rejects[reason])
        t = self.t_us
        if self._last_warn_us is None or t - self._last_warn_us >= self._warn_us:
            self._last_warn_us = t
            text = f"SITL rejected {reason.value}: {detail}"
            return HandleResult((statustext(mavlink.MAV_SEVERITY_WARNING, text),), rejected=True)
        return HandleResult(rejected=True)

    def handle(self, msg: Message, link: int = GCS_LINK) -> HandleResult:
        """Act on one decoded message that arrived on ``link``."""
        mid = msg.get_msgId()
        if self._peers:
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            if src not in self._peers:
                return self.reject(RejectReason.UNKNOWN_PEER, f"{msg.get_type()} from {src[0]}/{src[1]}")
        if mid in _SETPOINT_IDS:
            return self._setpoint(msg, mid)
        if mid in (MSG_COMMAND_LONG, MSG_COMMAND_INT):
            return self._command(decode_command(msg), link)
        if mid == MSG_HEARTBEAT:
            return NOTHING
        if mid == mavlink.MAVLINK_MSG_ID_TIMESYNC:
            return self._timesync(msg)
        if mid == mavlink.MAVLINK_MSG_ID_PING:
            return self._ping(msg)
        if mid == mavlink.MAVLINK_MSG_ID_SET_MODE:
            return self._set_mode_message(msg)
        if mid == mavlink.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
            return self._ftp(msg)
        params = self.params.handle(msg)
        if params is not None:
            return HandleResult(tuple(params))
        self.unhandled += 1
        return NOTHING

    def _for_us(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self._sysid) and target_component in (0, self._compid)

    def _setpoint(self, msg: Message, mid: int) -> HandleResult:
        what = "actuator" if mid == _SETPOINT_IDS[0] else "attitude"
        if what == "actuator" and not self.profile.takes_actuator_target:
            return self._no_handler(msg)
        if not self._for_us(msg.target_system, msg.target_component):
            return self.reject(RejectReason.WRONG_TARGET, f"{what} target {msg.target_system}")
        active = self.sup.active
        out = (
            self.act.actuator_target(msg, active, self.arrival_ns)
            if what == "actuator"
            else self.act.attitude_target(msg, active)
        )
        if isinstance(out, Refused):
            return self.reject(out.reason, out.detail)
        self.sup.accept_setpoint()
        return HandleResult((), out)

    def _no_handler(self, msg: Message) -> HandleResult:
        """A message this autopilot has no handler for (ArduPilot: SET_ACTUATOR_CONTROL_TARGET): ignored
        without an answer, as the real one does; counted, and one event per message type."""
        self.unhandled += 1
        name = msg.get_type()
        if name not in self._unhandled_said:
            self._unhandled_said.add(name)
            self._event("unhandled", f"ignored {name}: {self.profile.name.value} has no handler for it")
        return NOTHING

    def _ftp(self, msg: Message) -> HandleResult:
        """MAVLink FTP addressed to us: NAKed at once, as without a file system (``ftp.py``)."""
        if msg.target_system not in (0, self._sysid) or msg.target_component not in (0, self._compid):
            return NOTHING  # another component's file server
        reply = ftp_reply(msg)
        return HandleResult((reply,)) if reply is not None else NOTHING

    def _timesync(self, msg: Message) -> HandleResult:
        """TIMESYNC as PX4 answers it: a request (tc1 = 0) gets tc1 = our clock (ns since boot) when it
        arrived, ts1 echoed. In real time that clock runs between the physics ticks, as PX4's does."""
        if msg.tc1 != 0:
            return NOTHING  # an answer to a request we did not make
        now = self.plant.t_ns if self.arrival_ns is None else self.arrival_ns
        reply = mavlink.MAVLink_timesync_message(max(1, now), msg.ts1)  # tc1 = 0 would make it a request
        return HandleResult((reply,))

    def _ping(self, msg: Message) -> HandleResult:
        """PING: a request (target 0/0) is answered to its sender with its time and sequence."""
        if msg.target_system != 0 or msg.target_component != 0:
            return NOTHING  # a reply to someone's request
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        reply = mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, *src)
        return HandleResult((reply,))

    def _set_mode_message(self, msg: Message) -> HandleResult:
        """SET_MODE (the message, as older ground stations send it): no ACK, as PX4."""
        if msg.target_system not in (0, self._sysid):
            return self.reject(RejectReason.WRONG_TARGET, f"set mode for {msg.target_system}")
        extra: list[Message] = []
        custom = int(msg.custom_mode)
        if self.profile.name is ProfileName.PX4:
            main, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
        else:
            main, sub = custom, 0
        self._mode_change(msg.base_mode, main, sub, extra)
        return HandleResult(tuple(self._with_heartbeat(extra)))

    # ------------------------------------------------------------------ commands

    def _command(self, cmd: Command, link: int) -> HandleResult:
        if not self._for_us(*cmd.target):
            return self.reject(RejectReason.WRONG_TARGET, f"command {cmd.command} for {cmd.target[0]}")
        bad = cmd.bad_params()
        if bad:
            detail = f"command {cmd.command} param{'/'.join(map(str, bad))}"
            rej = self.reject(RejectReason.NON_FINITE, detail)
            return HandleResult((ack(cmd, mavlink.MAV_RESULT_DENIED), *rej.replies), rejected=True)
        extra: list[Message] = []
        c = cmd.command
        if c not in SUPPORTED:
            result = int(mavlink.MAV_RESULT_UNSUPPORTED)
        elif c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self._arm_disarm(cmd, extra)
        elif c == mavlink.MAV_CMD_DO_SET_MODE:
            p3 = cmd.param(3)
            result = self._mode_change(cmd.param(1), cmd.param(2), p3 if math.isfinite(p3) else 0.0, extra)
        elif c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(link, int(cmd.param(1)), cmd.param(2))
        elif c == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            result = self._request(link, MSG_MESSAGE_INTERVAL, cmd.param(1), extra)
        elif c == mavlink.MAV_CMD_REQUEST_MESSAGE:
            result = self._request(link, int(cmd.param(1)), cmd.param(2), extra)
        elif c == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = self._request(link, MSG_AUTOPILOT_VERSION, 0.0, extra)
        elif c == mavlink.MAV_CMD_NAV_TAKEOFF:
            result = self._takeoff(cmd.param(7), extra)
        else:  # MAV_CMD_NAV_LAND
            result = self.sup.request_mode(FlightMode.AUTO_LAND, extra)
        self._event(
            "command",
            f"{command_name(c)} → {_result_name(result)}",
            command=c,
            result=result,
            source=list(cmd.source),
            command_int=cmd.is_int,
        )
        return HandleResult((ack(cmd, result), *self._with_heartbeat(extra)))

    def _with_heartbeat(self, extra: list[Message]) -> list[Message]:
        """``extra``, then a HEARTBEAT if the mode or the arming changed."""
        if self.sup.heartbeat_due:
            self.sup.heartbeat_due = False
            extra.append(self.heartbeat())
        return extra

    def _arm_disarm(self, cmd: Command, extra: list[Message]) -> int:
        action = round(cmd.param(1))
        p2 = cmd.param(2)
        forced = math.isfinite(p2) and round(p2) == FORCE_DISARM_MAGIC
        if action == 1:
            return self.sup.arm(extra)
        if action == 0:
            return self.sup.disarm(forced, extra)
        return int(mavlink.MAV_RESULT_UNSUPPORTED)

    def _mode_change(self, base: float, main_f: float, sub_f: float, extra: list[Message]) -> int:
        base_i, main, sub = round(base), round(main_f), round(sub_f)
        if not base_i & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return int(mavlink.MAV_RESULT_DENIED)
        if not self.profile.knows_main_mode(main):
            return int(mavlink.MAV_RESULT_DENIED)
        target = self.profile.mode_from_command(main, sub)
        if target is None or target is FlightMode.AUTO_TAKEOFF:
            extra.append(statustext(mavlink.MAV_SEVERITY_ERROR, "Unsupported auto mode"))
            return int(mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
        return self.sup.request_mode(target, extra)

    def _takeoff(self, altitude_m: float, extra: list[Message]) -> int:
        if not self.profile.supports(FlightMode.AUTO_TAKEOFF):
            extra.append(statustext(mavlink.MAV_SEVERITY_ERROR, "Takeoff: not in GUIDED"))
            return int(mavlink.MAV_RESULT_FAILED)
        height = altitude_m if math.isfinite(altitude_m) and altitude_m > 0.0 else DEFAULT_TAKEOFF_M
        return self.sup.takeoff(height, extra)

    def _set_interval(self, link: int, mid: int, interval: float) -> int:
        sched = self.streams(link)
        if sched is None or mid not in self._builders:
            return int(mavlink.MAV_RESULT_UNSUPPORTED)
        if interval == -1.0:
            sched.stop(mid)
        elif interval == 0.0 or interval > 0.0:
            limit = self.profile.stream_rate_limit_hz  # 0: none (faster asks run at the physics rate)
            if limit and interval > 0.0 and 1e6 / interval > limit * (1 + 1e-9):
                self._event(
                    "stream_denied",
                    f"message {mid} at {1e6 / interval:g} Hz: above {limit:g} Hz",
                    message_id=mid,
                )
                return int(mavlink.MAV_RESULT_DENIED)
            sched.set(mid, interval, self.t_us)
        else:
            return int(mavlink.MAV_RESULT_DENIED)
        iv = sched.intervals.get(mid, -1)
        self._event("stream", f"message {mid} interval {iv} us", message_id=mid, link=link)
        return int(mavlink.MAV_RESULT_ACCEPTED)

    def _request(self, link: int, mid: int, param2: float, extra: list[Message]) -> int:
        if mid == MSG_MESSAGE_INTERVAL:
            if not math.isfinite(param2):
                return int(mavlink.MAV_RESULT_DENIED)
            which = round(param2)
            sched = self.streams(link)
            asked = sched.asked if sched is not None else {}
            iv = asked.get(which, -1 if which in self._builders else 0)
            extra.append(mavlink.MAVLink_message_interval_message(which, iv))
            return int(mavlink.MAV_RESULT_ACCEPTED)
        if mid == MSG_AUTOPILOT_VERSION:
            extra.append(self.telemetry.autopilot_version(self._sysid))
            return int(mavlink.MAV_RESULT_ACCEPTED)
        build = self._builders.get(mid)
        if build is None:
            return int(mavlink.MAV_RESULT_UNSUPPORTED)
        extra.append(build())
        return int(mavlink.MAV_RESULT_ACCEPTED)

    # ------------------------------------------------------------------ per physics step

    @property
    def next_due_us(self) -> int:
        """Simulated time of the next message ``due()`` would return (0: something is queued)."""
        api = self.api_streams
        return self.gcs_streams.next_any if api is None else min(self.gcs_streams.next_any, api.next_any)

    def control_idle_until_us(self) -> int:
        """``control()`` does nothing at any plant time ≤ this (−1: it must run every step).

        Disarmed, or in OFFBOARD with an actuator setpoint until the loss deadline: the rotor commands are
        held, so the runner may batch physics steps (``Quadrotor.step_n``) without changing the result.
        """
        return self.sup.idle_until_us()

    def control(self) -> None:
        """Watchdog, failsafe and the internal loops; sets the plant's rotor commands. Call before step()."""
        self.sup.step()
        if self.sup.heartbeat_due:
            self.sup.heartbeat_due = False
            self._queue(self.heartbeat())

    def _announce_prearm(self, t: int) -> None:
        if self.sup.prearm_ok():
            self._prearm_text_us = None
            return
        self._queue(statustext(mavlink.MAV_SEVERITY_CRITICAL, self.sup.prearm_text()))
        self._prearm_text_us = t + PREARM_TEXT_PERIOD_US

    def due(self) -> list[Message]:
        """Messages to send now: queued ones (all links), then the streams due at the plant's current time,
        each built once; ``routes[i]`` says which links message i goes to."""
        t = self.plant.t_us
        if self._prearm_text_us is not None and t >= self._prearm_text_us:
            self._announce_prearm(t)
        gcs, api = self.gcs_streams, self.api_streams
        if t < gcs.next_any and (api is None or t < api.next_any):
            self.routes = []
            return []
        out = self._pending
        self._pending = []
        routes = [ALL_LINKS] * len(out)
        due_gcs = gcs.due(t)
        build = self._builders
        if api is None:
            out += [build[mid]() for mid in due_gcs]
            routes += [GCS_BIT] * len(due_gcs)
        else:
            due_api = api.due(t)
            for mid in STREAM_ORDER:
                mask = (GCS_BIT if mid in due_gcs else 0) | (API_BIT if mid in due_api else 0)
                if mask:
                    out.append(build[mid]())
                    routes.append(mask)
        self.routes = routes
        return out


PREARM_TEXT_PERIOD_US = 30_000_000  # ArduPilot reports failing pre-arm checks every 30 s


def _result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else str(result)
