"""The link session: target selection, our heartbeat, the non-blocking handshake, and the watchdogs.

Nothing here blocks. The owner (the companion loop) feeds every received datagram to :meth:`handle`, calls
:meth:`tick` on every loop iteration (also when nothing arrived), and sends setpoints with
:meth:`send_setpoint` — so in lockstep every HIGHRES_IMU can be answered while commands wait for their ACKs.

Handshake (``LinkState``): WAIT_HEARTBEAT → SETUP (message intervals, dialect parameters, one request at a
time, each checked against its COMMAND_ACK / PARAM_VALUE, retried on the wall clock) → PROOF_OF_LIFE
(setpoints streamed for ``proof_of_life_s`` of the autopilot's time; the loop rate decided) → ENGAGE (the
dialect's mode switch and arming) → CONFIRM (a HEARTBEAT shows armed and offboard) → ACTIVE.
``begin_disarm()`` → DISARMING → DONE. Any failure → FAILED with a ``LinkFault`` and a one-line reason.

Against real autopilots (the bookkeeping of each in its own module; the session sends, says and logs):

- Rate negotiation (``negotiation.py``): refused streams asked lower along ``RATE_LADDER_HZ``, the delivered
  HIGHRES_IMU rate measured to the end of the proof of life, the loop rate the link holds chosen;
  ``loop_rate_hz`` and the ``on_rate`` callback tell the owner before arming.
- Arming and disarming (``arming.py``): FAILED / TEMPORARILY_REJECTED (pre-arm checks, not landed) retried
  with a back-off until ``arm_deadline_s`` / ``disarm_deadline_s``, saying why it waits (the autopilot's
  ``PreArm:`` STATUSTEXT). Disarming first waits (≤ ``landed_wait_s``) for EXTENDED_SYS_STATE to say ON_GROUND
  when the autopilot sends it; past the disarm deadline the vehicle is handed to the autopilot's LAND mode.
- Binding (``binding.py``): the chosen autopilot is a (system, component, address); another address claiming
  that id is reported once ("two autopilots claim system 1: at A and B") and never acted on.
- The output (``dialect.choose_output``): with ``on_output`` (no output given) chosen before the proof of life
  from the HEARTBEAT's autopilot and AUTOPILOT_VERSION; an explicit ``--output actuator`` against PX4 ≥ 1.14
  without SET_ACTUATOR_CONTROL_TARGET (AUTOPILOT_VERSION), or against ArduPilot, refused up front with what to
  use instead.

Watchdogs use the injected wall clock: no autopilot HEARTBEAT within ``heartbeat_wait_s`` → NO_AUTOPILOT;
once connected, no HEARTBEAT for ``heartbeat_loss_s`` → HEARTBEAT_LOST, where "no heartbeat" also needs
either silence from the target for that long or ``heartbeat_loss_s`` of the target's own message time
without one (so a lockstep SITL running slower than real time, with 1 Hz heartbeats in simulated time, is
not lost).
"""

from __future__ import annotations

import contextlib
import enum
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from asd_mav.errors import AsdMavError, ConfigError
from asd_mav.link.arming import Pending, is_arm, is_disarm, landed_name, patience_s
from asd_mav.link.binding import SETPOINT_TYPES, AutopilotBinding
from asd_mav.link.clock import VehicleClock
from asd_mav.link.dialect import (
    PX4_WITHOUT_ACTUATOR_TARGET,
    AutopilotDialect,
    AutopilotVersion,
    OutputChoice,
    choose_output,
    dialect_for,
)
from asd_mav.link.negotiation import RateNegotiation
from asd_mav.link.order import FrameOrder, sent_before
from asd_mav.link.requests import (
    CommandRequest,
    LinkRequest,
    Reply,
    arm_disarm,
    request_message,
    result_name,
    set_message_interval,
)
from asd_mav.link.sensors import AttitudeMeasurement, ImuSample, PositionMeasurement, decode_sensor
from asd_mav.link.setpoints import Setpoint, SetpointKind, encode_setpoint, setpoint_payload
from asd_mav.link.timesync import timesync_request_payload
from asd_mav.link.transport import (
    COMPANION_COMPONENT,
    COMPANION_SYSTEM,
    LinkClosedError,
    RawDatagram,
    Received,
    Transport,
    UdpTransport,
)
from asd_mav.mav import mavlink
from asd_mav.mcaplog.flight import autopilot_record, streams_record
from asd_mav.mcaplog.mavlink import (
    Datagram,
    datagram_of_messages,
    log_mavlink,
    log_mavlink_datagrams,
    set_verdict,
)
from asd_mav.mcaplog.topics import ACCEPTED
from asd_mav.mcaplog.writer import SessionLog
from asd_mav.timebase import Clock, SystemClock

#: the verdict of a HEARTBEAT that came after newer frames of the target, or of an answer sent before its
#: request reached the target (what they say is not taken)
LATE = "late"
#: the verdict of an answer the autopilot addressed to another requester (a ground station's command)
OTHER_REQUESTER = "other_requester"


def _addressed_to_us(msg: mavlink.MAVLink_message) -> bool:
    """Whether an answer is addressed to the companion: a COMMAND_ACK's ``target_system`` /
    ``target_component`` (MAVLink 2 fields; PX4 and ArduPilot name the command's sender there) are ours or
    0 (not said: MAVLink 1, older firmware)."""
    if msg.get_type() != "COMMAND_ACK":
        return True
    ts, tc = int(getattr(msg, "target_system", 0)), int(getattr(msg, "target_component", 0))
    return ts in (0, COMPANION_SYSTEM) and tc in (0, COMPANION_COMPONENT)


#: Messages whose (checked) time field is the vehicle's clock; other time fields are not trusted.
_TIME_SOURCES = frozenset({"HIGHRES_IMU", "ATTITUDE", "LOCAL_POSITION_NED"})
PREARM_CHECK = mavlink.MAV_SYS_STATUS_PREARM_CHECK


class LinkState(enum.Enum):
    WAIT_HEARTBEAT = "wait_heartbeat"
    SETUP = "setup"
    PROOF_OF_LIFE = "proof_of_life"
    ENGAGE = "engage"
    CONFIRM = "confirm"
    ACTIVE = "active"
    HANDING_OVER = "handing_over"  # asked the autopilot to land by itself; DONE when it acknowledged
    DISARMING = "disarming"
    DONE = "done"
    FAILED = "failed"


class LinkFault(enum.Enum):
    NO_AUTOPILOT = "no_autopilot"
    UNSUPPORTED = "unsupported"
    REQUEST_FAILED = "request_failed"
    NOT_CONFIRMED = "not_confirmed"
    LEFT_OFFBOARD = "left_offboard"
    DISARMED = "disarmed"
    HEARTBEAT_LOST = "heartbeat_lost"
    LINK_CLOSED = "link_closed"
    FALLING_BEHIND = "falling_behind"


@dataclass(frozen=True, slots=True)
class StreamRequest:
    """A message the companion needs at ``rate_hz``; an optional one may be refused by the autopilot."""

    msg_id: int
    rate_hz: float
    optional: bool = False
    negotiable: bool = False  # refused → ask lower (RATE_LADDER_HZ); the loop rate follows it


@dataclass(frozen=True, slots=True)
class LinkConfig:
    """Link timing (wall clock unless stated)."""

    heartbeat_wait_s: float = 10.0
    heartbeat_loss_s: float = 2.0
    heartbeat_rate_hz: float = 1.0
    retry_interval_s: float = 0.5
    retries: int = 5
    proof_of_life_s: float = 0.5  # autopilot (simulated) time of setpoint streaming before engaging
    confirm_timeout_s: float = 3.0
    time_jump_max_s: float = 1.0  # vehicle time: a bigger forward jump needs a second sample to confirm it
    arm_deadline_s: float = 60.0  # keep asking to arm (pre-arm checks failing) this long
    disarm_deadline_s: float = 15.0  # keep asking to disarm (not landed yet) this long, then its LAND mode
    landed_wait_s: float = 5.0  # before disarming, wait this long at most for EXTENDED_SYS_STATE ON_GROUND
    rate_measure_s: float = 0.25  # vehicle time over which the delivered HIGHRES_IMU rate is measured

    def __post_init__(self) -> None:
        for name in (
            "heartbeat_wait_s",
            "heartbeat_loss_s",
            "heartbeat_rate_hz",
            "retry_interval_s",
            "time_jump_max_s",
            "arm_deadline_s",
            "disarm_deadline_s",
            "landed_wait_s",
            "rate_measure_s",
        ):
            if not getattr(self, name) > 0:
                raise ConfigError(name, "must be > 0")
        if self.retries < 1:
            raise ConfigError("retries", "must be ≥ 1")
        if self.proof_of_life_s < 0 or self.confirm_timeout_s <= 0:
            bad = "proof_of_life_s" if self.proof_of_life_s < 0 else "confirm_timeout_s"
            raise ConfigError(bad, "must be ≥ 0" if bad == "proof_of_life_s" else "must be > 0")


Notify = Callable[[str, str], None]  # (kind, text)


class LinkSession:
    """One companion ↔ autopilot session over a transport. See the module docstring."""

    def __init__(
        self,
        transport: Transport,
        cfg: LinkConfig,
        *,
        kind: SetpointKind,
        streams: Sequence[StreamRequest],
        rate_max_rad_s: tuple[float, float, float],
        target_system: int | None = None,
        clock: Clock | None = None,
        log: SessionLog | None = None,
        notify: Notify | None = None,
        on_rate: Callable[[float], None] | None = None,
        on_output: Callable[[OutputChoice], None] | None = None,
    ) -> None:
        """``on_output`` given: the user chose no output, so ``kind`` is a first guess and the session
        chooses (``dialect.choose_output``) before the proof of life, telling ``on_output``."""
        self.transport = transport
        self.cfg = cfg
        self.kind = kind
        self._streams = tuple(streams)
        self._rate_max = rate_max_rad_s
        self._clock: Clock = clock or SystemClock()
        self._log = log
        self._notify = notify
        self._on_rate = on_rate
        self._on_output = on_output
        self.output_choice: OutputChoice | None = None  # the choice made (None: the user's, or not yet)
        self._mav = mavlink.MAVLink(None, 1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
        self.state = LinkState.WAIT_HEARTBEAT
        self.fault: LinkFault | None = None
        self.fault_text = ""
        self._binding = AutopilotBinding(target_system)
        self.dialect: AutopilotDialect | None = None
        self.armed = False
        self.custom_mode = 0
        self.ignored_messages = 0
        self.bad_bytes = 0
        self._order = FrameOrder()  # the target's frames by sequence number: which came late
        self.late_heartbeats = 0  # HEARTBEATs the link delivered after newer frames: their state not taken
        self.stale_replies = 0  # answers sent before the pending request reached the target: not taken
        self.foreign_replies = 0  # answers the target addressed to another requester: not taken
        self._queue: list[Pending] = []
        now = self._clock.monotonic_ns()
        self._start_ns = now
        self._state_since_ns = now
        self._last_hb_out_ns: int | None = None
        self._last_hb_in_ns = now
        self._last_any_in_ns = now
        #: the vehicle time, from accepted sensor samples of the target (forward jumps confirmed)
        self.vehicle_clock = VehicleClock(jump_max_us=cfg.time_jump_max_s * 1e6)
        self._time_at_hb_us = 0
        self._first_sp_time_us: int | None = None
        self._last_sp_time_us = 0
        self._out_log: list[tuple[mavlink.MAVLink_message | bytes, int]] = []  # (sent, wall ns)
        #: received datagrams to log: parsed, or read on their bytes (with their verdicts)
        self._in_log: list[Received | tuple[RawDatagram, tuple[str, ...]]] = []
        self._refused: list[str] = []  # optional requests the autopilot refused
        self._rates = RateNegotiation()
        self.landed_state: int | None = None  # EXTENDED_SYS_STATE.landed_state, once the autopilot sends it
        self.prearm_failing = False  # SYS_STATUS: pre-arm check present and unhealthy
        self.last_statustext = ""
        self.version: AutopilotVersion | None = None  # AUTOPILOT_VERSION, once it answered
        self._said_waiting_landed = False
        self._disarm_via_land = False
        if log is not None:
            log.use_vehicle_clock(lambda: self._last_time_us, unit_ns=1000)

    # ------------------------------------------------------------------ incoming

    def handle(self, rx: Received) -> list[mavlink.MAVLink_message]:
        """Process one datagram; returns the target's messages for the application (sensors etc.).

        Logging of the datagram is deferred to :meth:`flush_log`, so a setpoint can go out first.
        """
        self._in_log.append(rx)
        self.bad_bytes += rx.bad_bytes
        out: list[mavlink.MAVLink_message] = []
        binding = self._binding
        for msg in rx.messages:
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            mtype = msg.get_type()
            target = binding.target
            if target is None:
                set_verdict(msg, "no_target")
                if mtype == "HEARTBEAT":
                    self._consider_target(msg, src, rx)
                continue
            if src != target:
                set_verdict(msg, "not_target")
                self.ignored_messages += 1
                if mtype in SETPOINT_TYPES and (warning := self._binding.foreign_setpoint(msg, src)):
                    self._say("warning", warning)
                continue
            if rx.address is not None and binding.address is not None and rx.address != binding.address:
                set_verdict(msg, "other_address")
                self.ignored_messages += 1
                self._conflict(rx.address)
                continue
            if self.dialect is None:  # the target was refused (unsupported): nothing more to do
                set_verdict(msg, "unsupported_target")
                continue
            set_verdict(msg, ACCEPTED)  # (the application may reject it)
            self._last_any_in_ns = rx.recv_mono_ns
            if mtype in _TIME_SOURCES:
                sample = decode_sensor(msg)
                if isinstance(sample, ImuSample | AttitudeMeasurement | PositionMeasurement):
                    self._note_time(sample.time_us)
            late = self._order.late(msg.get_seq(), rx.recv_mono_ns)
            if mtype == "HEARTBEAT":
                if late:
                    self._late_heartbeat(msg, rx.recv_mono_ns)
                else:
                    self._on_heartbeat(msg, rx.recv_mono_ns)
            elif mtype in ("COMMAND_ACK", "PARAM_VALUE"):
                self._on_reply(msg, rx.recv_mono_ns)
            elif mtype == "STATUSTEXT":
                text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
                self.last_statustext = text.rstrip("\x00")
                self._say("autopilot", self.last_statustext)
            elif mtype == "HIGHRES_IMU" and self._rates.measuring:
                self._rates.note_imu(int(msg.time_usec))
            elif mtype == "EXTENDED_SYS_STATE" and not late:
                self.landed_state = int(msg.landed_state)
            elif mtype == "SYS_STATUS":
                present = msg.onboard_control_sensors_present & PREARM_CHECK
                self.prearm_failing = bool(present and not msg.onboard_control_sensors_health & PREARM_CHECK)
            elif mtype == "AUTOPILOT_VERSION":
                self._on_version(msg)
            out.append(msg)
        return out

    def handle_read(
        self,
        raw: RawDatagram,
        stamps_us: Sequence[int],
        imu_time_us: int,
        verdicts: tuple[str, ...],
        seq: int,
    ) -> None:
        """The session's side of :meth:`handle` for a datagram read whole on its bytes
        (:mod:`asd_mav.link.fastpath`: every frame from the target at its address, each a sensor sample the
        checks accepted, the last a HIGHRES_IMU stamped ``imu_time_us``), without pymavlink's parse: the
        vehicle time from ``stamps_us`` (the accepted stamped samples, µs, in order), the link's liveness, the
        rate measurement, the frame order (``seq``: the last frame's sequence number), and the datagram
        logged from its bytes with ``verdicts`` (one per frame)."""
        self._in_log.append((raw, verdicts))
        self._last_any_in_ns = raw.recv_mono_ns
        self._order.late(seq, raw.recv_mono_ns)
        for t_us in stamps_us:
            self._note_time(t_us)
        if self._rates.measuring:
            self._rates.note_imu(imu_time_us)

    def _conflict(self, other: tuple[str, int]) -> None:
        """Another source claims the target's system id: say so once per address, act on none of it."""
        warning = self._binding.conflict(other)
        if warning is None:
            return
        assert self.target is not None and self.address is not None
        a, b = self.address, other
        self._say("warning", warning)
        if self._log is not None:
            self._log.event(
                "autopilot_conflict",
                f"system {self.target[0]} also at {b[0]}:{b[1]}",
                publish_time_ns=self._last_time_us * 1000,
                system=self.target[0],
                bound=f"{a[0]}:{a[1]}",
                other=f"{b[0]}:{b[1]}",
            )

    def _on_version(self, msg: mavlink.MAVLink_message) -> None:
        """PX4 from 1.14 on ignores SET_ACTUATOR_CONTROL_TARGET: refuse ``--output actuator`` up front (when
        the user gave it; else the output is chosen at the end of the setup)."""
        ver = self.version = AutopilotVersion.from_message(msg)
        major, minor = ver.major, ver.minor
        if self._log is not None:
            self._log.event(
                "autopilot_version",
                f"flight software {major}.{minor}.{ver.patch}, capabilities {ver.capabilities:#x}",
                publish_time_ns=self._last_time_us * 1000,
            )
        if (
            self._on_output is None
            and self.kind is SetpointKind.ACTUATOR
            and self.dialect is not None
            and self.dialect.name == "PX4"
            and (major, minor) >= PX4_WITHOUT_ACTUATOR_TARGET
            and not ver.takes_actuator_target
        ):
            self._fail(
                LinkFault.UNSUPPORTED,
                f"PX4 {major}.{minor} does not take SET_ACTUATOR_CONTROL_TARGET (removed in 1.14): fly it "
                "with --output rates (SET_ATTITUDE_TARGET body rates)",
            )

    def _choose_output(self) -> None:
        """No output given: choose it from the dialect and AUTOPILOT_VERSION, say it, log it, tell the owner
        (which rebuilds its controller); the proof of life then streams the chosen kind."""
        if self._on_output is None or self.output_choice is not None or self.dialect is None:
            return
        choice = self.output_choice = choose_output(self.dialect, self.version)
        self._say("link", choice.text)
        if self._log is not None:
            self._log.event(
                "output_choice",
                choice.text,
                publish_time_ns=self._last_time_us * 1000,
                output="actuator" if choice.kind is SetpointKind.ACTUATOR else "rates",
                autopilot=self.dialect.name,
            )
        if choice.kind is not self.kind:
            self.kind = choice.kind
            self._first_sp_time_us = None  # the proof of life streams the chosen kind
        self._on_output(choice)

    def _note_time(self, t_us: int) -> None:
        """Advance the vehicle time from an accepted sensor sample of the target (``VehicleClock.advance``:
        never back, a forward jump beyond ``time_jump_max_s`` only once a second sample confirms it)."""
        self.vehicle_clock.advance(t_us)

    @property
    def _last_time_us(self) -> int:
        return self.vehicle_clock.latest_us

    @property
    def time_jumps_ignored(self) -> int:
        return self.vehicle_clock.jumps_ignored

    def _consider_target(self, hb: mavlink.MAVLink_message, src: tuple[int, int], rx: Received) -> None:
        if not self._binding.is_candidate(hb, src):
            return
        try:
            dialect = dialect_for(hb.autopilot)
            if self._on_output is None:
                dialect.check_output(self.kind)
        except AsdMavError as exc:
            self.target = src
            self._fail(LinkFault.UNSUPPORTED, str(exc))
            return
        self.target = src
        self.dialect = dialect
        set_verdict(hb, ACCEPTED)
        if self._log is not None:
            self._log.add_record("autopilot", autopilot_record(hb, dialect.name, rx.address))
        self.transport.set_peer(rx.address)
        self.address = rx.address
        self._last_hb_in_ns = rx.recv_mono_ns
        self._last_any_in_ns = rx.recv_mono_ns
        where = f" at {rx.address[0]}:{rx.address[1]}" if rx.address else ""
        self._say("link", f"autopilot {dialect.name} system {src[0]} component {src[1]}{where}")
        self._queue = [
            Pending(set_message_interval(s.msg_id, s.rate_hz, optional=s.optional, negotiable=s.negotiable))
            for s in self._streams
        ]
        self._queue += [Pending(r) for r in dialect.setup_requests()]
        version = Pending(request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        if self._on_output is not None:
            # the output is chosen from it at the end of the setup: asked first, so it has arrived by then
            # (the message follows its ACK); where the HEARTBEAT's autopilot decides, it is chosen below
            self._queue.insert(0, version)
        elif self.kind is SetpointKind.ACTUATOR:  # does this autopilot still take actuator targets?
            self._queue.append(version)
        self._enter(LinkState.SETUP)
        if self._on_output is not None:
            try:
                dialect.check_output(self.kind)
            except AsdMavError:  # the first guess is refused: the HEARTBEAT decides, before any setpoint
                self._choose_output()
        self._on_heartbeat(hb, rx.recv_mono_ns)

    def _late_heartbeat(self, hb: mavlink.MAVLink_message, mono_ns: int) -> None:
        """A HEARTBEAT that came after newer frames of the target (:mod:`asd_mav.link.order`): the autopilot
        is alive, but the state it shows is older than what is known."""
        self._last_hb_in_ns = mono_ns
        # alive as of the vehicle time now, give or take the link's reordering (ms): on a jittery link every
        # other HEARTBEAT can come late, and a lockstep SITL slower than real time is judged on this time
        self._time_at_hb_us = self._last_time_us
        self.late_heartbeats += 1
        set_verdict(hb, LATE)
        armed = "armed" if hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED else "disarmed"
        mode = self.dialect.mode_name(int(hb.custom_mode)) if self.dialect is not None else hb.custom_mode
        self._say(
            "link",
            f"a HEARTBEAT (sequence {hb.get_seq()}, {armed}, {mode}) came after newer frames: the link "
            f"reordered it; its state not taken ({self.late_heartbeats} so far)",
        )

    def _stale_reply(self, msg: mavlink.MAVLink_message, head: Pending) -> None:
        """An answer the target sent before the pending request reached it (numbered at or before the newest
        frame seen when the request went out): a duplicate or a reordered answer to an earlier request of
        the same command, not this one's (:func:`asd_mav.link.order.sent_before`)."""
        self.stale_replies += 1
        set_verdict(msg, LATE)
        self._say(
            "link",
            f"a {msg.get_type()} (sequence {msg.get_seq()}) was sent before the request to "
            f"{head.request.description} reached the autopilot: an earlier answer the link delivered again "
            f"or late, not taken ({self.stale_replies} so far)",
        )

    def _on_heartbeat(self, hb: mavlink.MAVLink_message, mono_ns: int) -> None:
        assert self.dialect is not None
        self._last_hb_in_ns = mono_ns
        self._time_at_hb_us = self._last_time_us
        self.armed = bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        self.custom_mode = int(hb.custom_mode)
        offboard = self.dialect.is_offboard(self.custom_mode)
        if (
            self.state is LinkState.HANDING_OVER
            and self._disarm_via_land
            and not self.armed
            and not self._queue
        ):
            self._say("link", "disarmed by the autopilot's LAND mode")
            self._enter(LinkState.DONE)
            return
        if self.state is LinkState.CONFIRM and self.armed and offboard:
            self._say("link", f"armed and in {self.dialect.mode_name(self.custom_mode)}")
            self._enter(LinkState.ACTIVE)
        elif self.state is LinkState.ACTIVE:
            if not self.armed and not offboard:
                mode = self.dialect.mode_name(self.custom_mode)
                self._fail(
                    LinkFault.DISARMED,
                    f"the autopilot rebooted or was reset (disarmed, {mode} at once): stopped commanding",
                )
            elif not self.armed:
                self._fail(LinkFault.DISARMED, "the autopilot disarmed: stopped commanding")
            elif not offboard:
                mode = self.dialect.mode_name(self.custom_mode)
                text = (
                    f"the autopilot left offboard control (now {mode}: a ground station, its RC or its "
                    "failsafe switched it): handed over to it, stopped commanding"
                )
                self._fail(LinkFault.LEFT_OFFBOARD, text)

    def _on_reply(self, msg: mavlink.MAVLink_message, mono_ns: int) -> None:
        if not self._queue:
            return
        head = self._queue[0]
        if not head.request.answers(msg):
            return
        if not _addressed_to_us(msg):
            self.foreign_replies += 1
            set_verdict(msg, OTHER_REQUESTER)
            return
        if sent_before(msg.get_seq(), head.mark, mono_ns):
            self._stale_reply(msg, head)
            return
        reply = head.request.on_message(msg)
        if reply is None:
            return
        if reply is Reply.DONE:
            req = head.request
            if isinstance(req, CommandRequest) and req.negotiable and req.stream is not None:
                self._rates.on_granted(*req.stream)
            self._queue.pop(0)
            self._after_request()
        elif reply is Reply.RETRY:
            self._wait_and_retry(head)
        elif reply is Reply.RESEND:
            head.sent_ns = None  # tick() sends the follow-up now
        elif reply is Reply.WAIT:
            head.sent_ns = self._clock.monotonic_ns()
        else:
            self._request_failed(head, head.request.failure)

    def _wait_and_retry(self, head: Pending) -> None:
        """A patient request refused for now: ask again after a back-off (say why), until its deadline."""
        now = self._clock.monotonic_ns()
        req = head.request
        if head.deadline_ns is not None and now > head.deadline_ns:
            said = f" (the autopilot said: {self.last_statustext})" if self.last_statustext else ""
            waited_s = self._patience_ns(req) / 1e9
            self._request_failed(head, f"{req.failure} for {waited_s:.0f} s{said}")
            return
        head.back_off(now, self.cfg.retry_interval_s)

    def _patience_ns(self, req: LinkRequest) -> int:
        return round(patience_s(req, self.cfg.arm_deadline_s, self.cfg.disarm_deadline_s) * 1e9)

    def _request_failed(self, head: Pending, why: str) -> None:
        req = head.request
        if isinstance(req, CommandRequest) and req.negotiable and req.stream is not None:
            mid, rate = req.stream
            lower = self._rates.on_refused(mid, rate, why, req.last_result)
            if lower is not None:
                self._say("link", f"{req.description}: {why}; asking {lower:g} Hz")
                self._queue[0] = Pending(set_message_interval(mid, lower, negotiable=True))
                return
        if self.state is LinkState.DISARMING and is_disarm(req) and self.dialect is not None:
            self._say(
                "warning", f"disarm refused ({why}): handing over to the autopilot's LAND mode, which disarms"
            )
            self._disarm_via_land = True
            self._queue = [Pending(self.dialect.land_request())]
            self._enter(LinkState.HANDING_OVER)
            return
        if head.request.optional:
            self._say("warning", f"{head.request.description}: {why} (optional, continuing)")
            self._refused.append(f"{head.request.description}: {why}")
            self._queue.pop(0)
            self._after_request()
        else:
            self._fail(LinkFault.REQUEST_FAILED, f"{head.request.description} failed: {why}")

    def _after_request(self) -> None:
        if self._queue:
            return
        if self.state is LinkState.SETUP:
            if self._log is not None:
                self._log.add_record("streams", streams_record(self._streams, self._refused))
            self._choose_output()
            self._enter(LinkState.PROOF_OF_LIFE)
        elif self.state is LinkState.ENGAGE:
            self._enter(LinkState.CONFIRM)
        elif self.state is LinkState.DISARMING:
            self._say("link", "disarmed")
            self._enter(LinkState.DONE)
        elif self.state is LinkState.HANDING_OVER:
            self._say("link", "the autopilot accepted its LAND mode: handed over")
            if not (self._disarm_via_land and self.armed):  # else DONE once its heartbeat says disarmed
                self._enter(LinkState.DONE)

    # ------------------------------------------------------------------ outgoing

    def send_setpoint(self, sp: Setpoint) -> None:
        """Check, encode and send one setpoint to the target (raises UnsafeSetpointError if bad). On an
        unsigned UDP link the payload is framed directly (the same bytes, without pymavlink's message
        object: ≈ 30 µs less on the latency path)."""
        if self.target is None:
            raise AsdMavError("no autopilot yet")
        transport = self.transport
        if isinstance(transport, UdpTransport) and not transport.signed:
            framed = setpoint_payload(sp, self.target, self._rate_max)
            self._sent(lambda: transport.send_payload(*framed), None)
        else:
            msg = encode_setpoint(self._mav, sp, self.target, self._rate_max)
            self._sent(lambda: self.transport.send(msg), msg)
        if self._first_sp_time_us is None:
            self._first_sp_time_us = sp.time_usec
        self._last_sp_time_us = max(self._last_sp_time_us, sp.time_usec)

    def send_last_setpoint(self, sp: Setpoint) -> None:
        """After a failure: one last (neutral) setpoint, best effort, never raising."""
        if self.target is None:
            return
        with contextlib.suppress(AsdMavError, OSError):
            self.transport.send(encode_setpoint(self._mav, sp, self.target, self._rate_max))

    def _send(self, msg: mavlink.MAVLink_message) -> None:
        self._sent(lambda: self.transport.send(msg), msg)

    def _sent(self, send: Callable[[], bytes], msg: mavlink.MAVLink_message | None) -> None:
        """``send()`` (a link that closed fails the session), then log what went out: its bytes where there
        are some (decoded where the log writes), else ``msg`` (None: nothing to log)."""
        try:
            sent = send()
        except LinkClosedError as exc:
            self._fail(LinkFault.LINK_CLOSED, str(exc))
            return
        if sent or msg is not None:
            self._out_log.append((sent or msg, self._clock.wall_ns()))

    def send_timesync(self, ts1_ns: int) -> None:
        """A TIMESYNC request (``tc1 = 0``, ``ts1`` our clock in ns) to the target (``link.timesync``); on an
        unsigned UDP link framed from its payload, as setpoints are (the request leg then measures their way
        out: with pymavlink's ``pack`` it measured ≈ 65 µs more)."""
        if self.target is None or self.state is LinkState.FAILED:
            return
        transport = self.transport
        if isinstance(transport, UdpTransport) and not transport.signed:
            framed = timesync_request_payload(ts1_ns)
            self._sent(lambda: transport.send_payload(*framed), None)
        else:
            self._send(self._mav.timesync_encode(0, ts1_ns))

    def begin_disarm(self) -> None:
        """Ask the autopilot to disarm (after landing, or to stop); DONE when it acknowledges."""
        if self.state in (LinkState.FAILED, LinkState.DONE, LinkState.DISARMING) or self.target is None:
            return
        self._queue = [Pending(arm_disarm(False))]
        self._said_waiting_landed = False
        self._enter(LinkState.DISARMING)

    def request_stream(self, msg_id: int, rate_hz: float) -> None:
        """Ask again for a stream at ``rate_hz`` (while flying; a refusal is a warning, not a fault)."""
        if self.state is not LinkState.ACTIVE or self.target is None:
            return
        self._queue.append(Pending(set_message_interval(msg_id, rate_hz, optional=True)))

    def hand_over_land(self) -> None:
        """Ask the autopilot to land by itself (its LAND mode); DONE when it acknowledges. Setpoints may go
        on meanwhile (an autopilot in LAND ignores them)."""
        if self.state in (LinkState.FAILED, LinkState.DONE) or self.target is None or self.dialect is None:
            return
        self._queue = [Pending(self.dialect.land_request())]
        self._enter(LinkState.HANDING_OVER)

    def stop(self) -> None:
        """Finish without disarming (never armed)."""
        if self.state not in (LinkState.FAILED, LinkState.DONE):
            self._enter(LinkState.DONE)

    # ------------------------------------------------------------------ time

    def tick(self) -> None:
        """Wall-clock work: our heartbeat, request (re)sends, handshake timeouts, watchdogs."""
        now = self._clock.monotonic_ns()
        hb_period = int(1e9 / self.cfg.heartbeat_rate_hz)
        if self._last_hb_out_ns is None or now - self._last_hb_out_ns >= hb_period:
            self._last_hb_out_ns = now
            if self.target is not None and self.state is not LinkState.FAILED:
                self._send(
                    self._mav.heartbeat_encode(
                        mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                        mavlink.MAV_AUTOPILOT_INVALID,
                        0,
                        0,
                        mavlink.MAV_STATE_ACTIVE,
                    )
                )
        if self.state in (LinkState.FAILED, LinkState.DONE):
            return
        if self.state is LinkState.WAIT_HEARTBEAT:
            if now - self._start_ns > self.cfg.heartbeat_wait_s * 1e9:
                want = self._binding.want_system
                which = f"system {want}" if want is not None else "an autopilot"
                self._fail(
                    LinkFault.NO_AUTOPILOT,
                    f"no HEARTBEAT from {which} within {self.cfg.heartbeat_wait_s:g} s "
                    f"on {self.transport.description}",
                )
            return
        loss_ns = self.cfg.heartbeat_loss_s * 1e9
        silent_hb = now - self._last_hb_in_ns > loss_ns
        silent_all = now - self._last_any_in_ns > loss_ns
        sim_gap = (self._last_time_us - self._time_at_hb_us) > self.cfg.heartbeat_loss_s * 1e6
        if silent_hb and (silent_all or sim_gap):
            self._fail(
                LinkFault.HEARTBEAT_LOST,
                f"autopilot heartbeat lost for {(now - self._last_hb_in_ns) / 1e9:.1f} s"
                + (" (no messages at all: autopilot gone?)" if silent_all else ""),
            )
            return
        if self.state is LinkState.PROOF_OF_LIFE:
            first = self._first_sp_time_us
            if first is not None and self._last_sp_time_us - first >= self.cfg.proof_of_life_s * 1e6:
                assert self.dialect is not None
                first_requests = self._decide_rate(now)
                if first_requests is not None and self.state is LinkState.PROOF_OF_LIFE:
                    engage = [Pending(r) for r in self.dialect.engage_requests()]
                    self._queue = first_requests + engage
                    self._enter(LinkState.ENGAGE)
        if self.state is LinkState.CONFIRM and now - self._state_since_ns > self.cfg.confirm_timeout_s * 1e9:
            assert self.dialect is not None
            self._fail(
                LinkFault.NOT_CONFIRMED,
                f"the autopilot accepted but its HEARTBEAT shows armed={self.armed} "
                f"mode={self.dialect.mode_name(self.custom_mode)} after {self.cfg.confirm_timeout_s:g} s",
            )
            return
        self._service_queue(now)

    def _decide_rate(self, now: int) -> list[Pending] | None:
        """The loop rate from the HIGHRES_IMU rate delivered since the negotiable streams were granted
        (``negotiation.py``): requests to send before engaging (re-asks at the rate used), or None to keep
        measuring."""
        neg = self._rates
        decision = neg.decide(self.cfg.rate_measure_s)
        if decision is None:
            if now - self._state_since_ns > self.cfg.heartbeat_wait_s * 1e9:
                self._fail(
                    LinkFault.REQUEST_FAILED,
                    f"HIGHRES_IMU ({neg.history}): {len(neg.samples)} samples in "
                    f"{self.cfg.heartbeat_wait_s:g} s",
                )
            return None
        if isinstance(decision, str):
            self._fail(LinkFault.REQUEST_FAILED, decision)
            return None
        if decision.delivered_hz is None:  # granted as asked (or nothing negotiable): nothing to say
            return []
        text = decision.text
        self._say("link", text)
        if self._log is not None:
            self._log.event(
                "loop_rate",
                text,
                publish_time_ns=self._last_time_us * 1000,
                rate_hz=decision.rate_hz,
                granted_hz=decision.granted_hz,
                delivered_hz=decision.delivered_hz,
                asked=list(decision.asked),
            )
        if self._on_rate is not None:
            self._on_rate(decision.rate_hz)
        # ask for what is used, so that samples arrive on the design's period
        return [Pending(set_message_interval(m, decision.rate_hz, optional=True)) for m in decision.reask]

    def _service_queue(self, now: int) -> None:
        if not self._queue or self.target is None:
            return
        head = self._queue[0]
        if now < head.not_before_ns:
            return
        req = head.request
        if (
            self.state is LinkState.DISARMING
            and self.landed_state is not None
            and self.landed_state != mavlink.MAV_LANDED_STATE_ON_GROUND
            and now - self._state_since_ns < self.cfg.landed_wait_s * 1e9
        ):
            if not self._said_waiting_landed:
                self._said_waiting_landed = True
                name = landed_name(self.landed_state)
                self._say("link", f"waiting for the autopilot to see the vehicle landed (it says {name})")
            return
        if isinstance(req, CommandRequest) and req.patient and head.deadline_ns is None:
            head.deadline_ns = now + self._patience_ns(req)
        if head.sent_ns is not None and now - head.sent_ns < self.cfg.retry_interval_s * 1e9:
            return
        if head.sent_ns is not None and head.attempts >= self.cfg.retries:
            last = req.last_result if isinstance(req, CommandRequest) else None
            self._request_failed(
                head,
                f"no answer after {head.attempts} tries"
                if last is None
                else f"{result_name(last)} {head.attempts} times",
            )
            if self.state is not LinkState.FAILED:
                self._service_queue(now)
            return
        if head.waits and head.attempts == 0:  # a patient request asked again: say why it was refused
            said = f": {self.last_statustext}" if self.last_statustext else ""
            if not said and self.prearm_failing and is_arm(req):
                said = ": its pre-arm checks fail (SYS_STATUS)"
            wait = f"asking again after {head.backoff_s:.1f} s"
            self._say("link", f"waiting to {req.description} ({req.failure}{said}); {wait}")
        self.last_statustext = ""  # what the autopilot says from now on is about this request
        msg = head.request.message(self._mav, self.target, head.attempts)
        head.attempts += 1
        head.sent_ns = now
        head.mark = self._order.mark()
        self._send(msg)

    # ------------------------------------------------------------------ misc

    @property
    def target(self) -> tuple[int, int] | None:
        """The autopilot's (system, component), once chosen (``binding.py``)."""
        return self._binding.target

    @target.setter
    def target(self, value: tuple[int, int] | None) -> None:
        self._binding.target = value

    @property
    def address(self) -> tuple[str, int] | None:
        """Where the chosen autopilot speaks from."""
        return self._binding.address

    @address.setter
    def address(self, value: tuple[str, int] | None) -> None:
        self._binding.address = value

    @property
    def conflicts(self) -> set[tuple[str, int]]:
        """Other addresses seen claiming the autopilot's system id."""
        return self._binding.conflicts

    @property
    def foreign_controllers(self) -> set[tuple[tuple[int, int], str]]:
        """(sender, message type) of other controllers seen commanding the vehicle."""
        return self._binding.foreign_controllers

    @property
    def loop_rate_hz(self) -> float | None:
        """The negotiated loop rate (None: no negotiable stream, or not decided yet)."""
        return self._rates.loop_rate_hz

    @property
    def sim_time_us(self) -> int:
        """The vehicle's time (µs since its boot): the latest accepted sensor sample's, jumps bounded."""
        return self._last_time_us

    @property
    def connected(self) -> bool:
        return self.target is not None and self.state is not LinkState.FAILED

    @property
    def busy(self) -> bool:
        """Whether a request is waiting for its answer."""
        return bool(self._queue)

    def flush_log(self) -> None:
        """Write the deferred in/out messages to the session log (after the time-critical send), in order:
        the datagrams between two messages logged on their fields as one work item."""
        log = self._log
        if log is not None:
            grams: list[Datagram] = []
            for rx in self._in_log:
                if isinstance(rx, Received):
                    if rx.messages:
                        gram = datagram_of_messages("in", rx.messages, rx.recv_wall_ns)
                        if gram is not None:
                            grams.append(gram)
                        else:  # (a message without its bytes: logged on its fields)
                            _log_datagrams(log, grams)
                            for m in rx.messages:
                                log_mavlink(log, "in", m, wall_ns=rx.recv_wall_ns)
                else:
                    raw, verdicts = rx
                    grams.append(("in", raw.data, verdicts, raw.recv_wall_ns))
            for m, t in self._out_log:
                if isinstance(m, bytes):
                    grams.append(("out", m, (None,), t))
                else:
                    _log_datagrams(log, grams)
                    log_mavlink(log, "out", m, wall_ns=t)
            _log_datagrams(log, grams)
        self._in_log.clear()
        self._out_log.clear()

    def fail(self, fault: LinkFault, text: str) -> None:
        """Record a failure found by the owner (e.g. the transport raised LinkClosedError)."""
        self._fail(fault, text)

    def _fail(self, fault: LinkFault, text: str) -> None:
        if self.state is LinkState.FAILED:
            return
        ignored = fault is LinkFault.NOT_CONFIRMED or "no answer" in text or "TEMPORARILY_REJECTED" in text
        if (
            ignored  # an autopilot that ignores our setpoints never enters (or confirms) offboard
            and self.state in (LinkState.ENGAGE, LinkState.CONFIRM)
            and self.kind is SetpointKind.ACTUATOR
            and self.dialect is not None
            and self.dialect.name == "PX4"
            and not (self.version is not None and self.version.takes_actuator_target)
        ):
            text += "; PX4 from 1.14 on ignores SET_ACTUATOR_CONTROL_TARGET: try --output rates"
        self.fault = fault
        self.fault_text = text
        self._queue.clear()
        self._enter(LinkState.FAILED)
        self._say("error", text)

    def _enter(self, state: LinkState) -> None:
        self.state = state
        self._state_since_ns = self._clock.monotonic_ns()
        if self._log is not None:
            self._log.event("link_state", state.value, publish_time_ns=self._last_time_us * 1000)

    def _say(self, kind: str, text: str) -> None:
        if self._log is not None:
            self._log.event(kind, text, publish_time_ns=self._last_time_us * 1000)
        if self._notify is not None:
            self._notify(kind, text)


def _log_datagrams(log: SessionLog, grams: list[Datagram]) -> None:
    """Log ``grams`` as one work item and empty the list (nothing when it is empty)."""
    if grams:
        log_mavlink_datagrams(log, tuple(grams))
        grams.clear()
