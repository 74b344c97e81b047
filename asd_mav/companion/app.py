"""The companion application: a sensor-driven loop that flies a scenario through a LinkSession.

Every HIGHRES_IMU sample from the target is answered at once by exactly one setpoint stamped with its time
(lockstep keys on it), whatever the flight phase: zero torque / zero thrust until the autopilot is armed in
offboard, then the attitude controller with the altitude/position hold. Flight timing (take-off, settle,
scenario, landing) runs on the autopilot's message time; link watchdogs run on the wall clock (LinkSession).

Phases advance on what the vehicle did: take-off ends at the measured altitude (or "never left the ground"
at its deadline), landing first brakes to a stop over the spot, then descends and ends on the measured
touchdown (or hands over to the autopilot's LAND mode at its deadline). Touchdown vertical and lateral speed
and tilt are measured; beyond the configured limits the outcome is a hard landing. A HIGHRES_IMU stream
slower than the design's rate is re-requested and meanwhile flown on a design for the delivered rate (or
landed).

Logged per loop step on ``/controller`` (the controller's fields plus ``ref_rad``, ``altitude_m``,
``altitude_ref_m``), every MAVLink message in and out, and events (phases, rejected inputs, late samples).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from array import array
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from asd_mav.companion.config import CompanionConfig, Scenario
from asd_mav.companion.hold import AltitudePositionHold
from asd_mav.control import AXES, AttitudeCommand, AttitudeController, AttitudeSample, OutputMode
from asd_mav.link import (
    AttitudeMeasurement,
    ImuSample,
    LinkClosedError,
    LinkFault,
    LinkSession,
    LinkState,
    PositionMeasurement,
    Reject,
    RotorMeasurement,
    Setpoint,
    SetpointKind,
    StreamRequest,
    Transport,
    UnsafeSetpointError,
    neutral_setpoint,
)
from asd_mav.link.fastpath import peek_highres_imu
from asd_mav.link.sensors import check_imu, decode_attitude, decode_imu, decode_position, decode_rotors
from asd_mav.link.transport import RawDatagram, UdpTransport
from asd_mav.mav import mavlink
from asd_mav.mcaplog.mavlink import set_verdict
from asd_mav.mcaplog.topics import ACCEPTED, CONTROLLER
from asd_mav.mcaplog.writer import SessionLog
from asd_mav.timebase import Clock, SystemClock

Notify = Callable[[str, str], None]
_Pending = tuple[
    int, float, tuple[float, float, float], ImuSample, AttitudeCommand, tuple[float, float, float]
]
ControllerFactory = Callable[[float], AttitudeController]  # loop period (s) → a controller designed for it
DISARM_DELAY_US = 300_000  # zero thrust this long (simulated) after touch-down before disarming
TOUCHDOWN_WINDOW_US = 100_000  # touchdown figures: the worst over this much vehicle time before contact
RATE_SAMPLES = 10  # IMU intervals in a row that decide "the stream is slow" / "the stream is back"


class Phase(enum.Enum):
    CONNECT = "connect"  # handshake in progress (setpoints: neutral, zero thrust)
    TAKEOFF = "takeoff"
    SETTLE = "settle"
    SCENARIO = "scenario"
    LAND = "land"
    DISARM = "disarm"
    DONE = "done"


class Outcome(enum.Enum):
    COMPLETED = "completed"  # scenario flown, landed, disarmed
    STOPPED = "stopped"  # SIGINT/SIGTERM/SIGHUP: landed and disarmed early (or never armed)
    HARD_LANDING = "hard_landing"  # landed and disarmed, but touched down beyond the touchdown limits
    FAULT = "fault"  # the autopilot left offboard, disarmed, went silent, refused a request; never took off
    NO_AUTOPILOT = "no_autopilot"


class StreamRate(enum.Enum):
    OK = "ok"  # HIGHRES_IMU at the design's rate
    REQUESTED = "requested"  # slower: asked again, waiting
    ADAPTED = "adapted"  # stayed slower: flying on a design for the delivered rate


@dataclass(frozen=True, slots=True)
class Touchdown:
    """The measured contact: the worst of the last ``TOUCHDOWN_WINDOW_US`` before it (LOCAL_POSITION_NED
    velocity, ATTITUDE tilt), and whether any exceeds its configured limit."""

    vertical_speed_m_s: float
    lateral_speed_m_s: float
    tilt_deg: float
    hard: bool

    def text(self) -> str:
        return (
            f"touchdown at {self.vertical_speed_m_s:.2f} m/s down, {self.lateral_speed_m_s:.2f} m/s "
            f"sideways, {self.tilt_deg:.1f}° tilt"
        )


@dataclass(frozen=True, slots=True)
class LatencyStats:
    """Sensor receipt → setpoint sent, µs, over all answered samples."""

    count: int
    p50_us: float
    p99_us: float
    max_us: float
    deadline_misses: int


@dataclass(frozen=True, slots=True)
class CompanionResult:
    outcome: Outcome
    text: str
    fault: LinkFault | None
    steps: int
    sim_time_s: float
    rejected: dict[str, int]
    late_samples: int
    unsafe_setpoints: int
    latency: LatencyStats
    phases: tuple[tuple[str, float], ...] = field(default=())  # (phase, sim time s entered)
    touchdown: Touchdown | None = None

    @property
    def exit_code(self) -> int:
        return 0 if self.outcome in (Outcome.COMPLETED, Outcome.STOPPED) else 1


def _unstepped(t_us: int, last_us: int | None, candidate_us: int | None) -> str:
    """The verdict of a valid IMU sample answered without a controller step (see ``_judge_time``)."""
    if candidate_us == t_us:
        return "unconfirmed_jump"
    if last_us is not None and t_us == last_us:
        return "repeated"
    return "old_time"


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def latency_stats(lat_ns: list[int], period_ns: int) -> LatencyStats:
    if not lat_ns:
        return LatencyStats(0, math.nan, math.nan, math.nan, 0)
    s = sorted(lat_ns)
    n = len(s)

    def q(p: float) -> float:
        return s[min(n - 1, max(0, math.ceil(p * n) - 1))] / 1000.0

    return LatencyStats(n, q(0.5), q(0.99), s[-1] / 1000.0, sum(1 for v in s if v > period_ns))


class LatencyHistogram:
    """Streaming latency statistics in bounded memory: log-spaced bins 1 % wide from 1 µs to 100 s.

    Count, maximum and deadline misses are exact; p50/p99 are within 1 % (the upper edge of the bin, never
    above the maximum). Replaces a list of every sample (≈ 1 MB per minute at 500 Hz).
    """

    _REL = 0.01
    _LOG_STEP = math.log1p(_REL)
    _BINS = 1 + math.ceil(math.log(1e8) / math.log1p(_REL))  # bin 0: below 1 µs; the last: 100 s and above

    def __init__(self, period_ns: int) -> None:
        self._period_ns = period_ns
        self._counts = array("q", bytes(8 * self._BINS))
        self.count = 0
        self.max_ns = 0
        self.deadline_misses = 0

    def add(self, lat_ns: int) -> None:
        self.count += 1
        if lat_ns > self.max_ns:
            self.max_ns = lat_ns
        if lat_ns > self._period_ns:
            self.deadline_misses += 1
        i = 0 if lat_ns < 1000 else 1 + int(math.log(lat_ns / 1000.0) / self._LOG_STEP)
        self._counts[min(i, self._BINS - 1)] += 1

    def quantile_us(self, p: float) -> float:
        """The p-quantile (nearest rank), µs, within 1 %."""
        if self.count == 0:
            return math.nan
        rank = min(self.count, max(1, math.ceil(p * self.count)))
        seen = 0
        for i, c in enumerate(self._counts):
            seen += c
            if seen >= rank:
                edge_ns = 1000.0 if i == 0 else 1000.0 * math.exp(i * self._LOG_STEP)
                return min(edge_ns, float(self.max_ns)) / 1000.0
        return self.max_ns / 1000.0

    def stats(self) -> LatencyStats:
        if self.count == 0:
            return LatencyStats(0, math.nan, math.nan, math.nan, 0)
        return LatencyStats(
            self.count,
            self.quantile_us(0.5),
            self.quantile_us(0.99),
            self.max_ns / 1000.0,
            self.deadline_misses,
        )


class Companion:
    """One flight: handshake, take-off, scenario, landing, disarm. Drive it with :meth:`run`."""

    def __init__(
        self,
        transport: Transport,
        cfg: CompanionConfig,
        controller: AttitudeController,
        output: OutputMode,
        scenario: Scenario,
        *,
        log: SessionLog | None = None,
        clock: Clock | None = None,
        notify: Notify | None = None,
        target_system: int | None = None,
        controller_factory: ControllerFactory | None = None,
    ) -> None:
        self.cfg = cfg
        self.scenario = scenario
        self.output = output
        self._ctrl = controller
        self._ctrl_design = controller  # the controller for the configured rate
        self._factory = controller_factory
        self._clock: Clock = clock or SystemClock()
        self._log = log
        self._notify = notify
        self.kind = SetpointKind.ACTUATOR if output is OutputMode.ACTUATOR else SetpointKind.RATES
        rate = cfg.loop_rate_hz
        streams = (
            StreamRequest(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, rate, negotiable=True),
            StreamRequest(mavlink.MAVLINK_MSG_ID_ATTITUDE, rate, negotiable=True),
            StreamRequest(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, cfg.position_rate_hz),
            StreamRequest(mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4, cfg.rotor_rate_hz, optional=True),
        )
        self.link = LinkSession(
            transport,
            cfg.link,
            kind=self.kind,
            streams=streams,
            rate_max_rad_s=cfg.limits.rate_max_rad_s,
            target_system=target_system,
            clock=self._clock,
            log=log,
            notify=notify,
            on_rate=self._use_loop_rate,
        )
        self._transport = transport
        lim = cfg.limits
        self._hold = AltitudePositionHold(cfg.hold, lim.thrust_max_n, math.radians(lim.tilt_ref_max_deg))
        self._torque_max = lim.torque_max_nm
        self._period_s = cfg.loop_period_s
        self._period_ns = round(cfg.loop_period_s * 1e9)
        self._late_us = cfg.late_sample_periods * cfg.loop_period_s * 1e6
        self._design_period_us = cfg.loop_period_s * 1e6
        self._step_late_us = self._late_us  # a longer gap resets the controller (follows the delivered rate)
        self._rate = StreamRate.OK
        self._slow_run = 0
        self._fast_run = 0
        self._stale_att_us = 10 * cfg.loop_period_s * 1e6 + 20_000
        self._far_us = cfg.link.time_jump_max_s * 1e6
        self._tilt_abort_rad = math.radians(lim.tilt_abort_deg)
        self._tilt_abort_us = lim.tilt_abort_s * 1e6
        self._tilt_since_us: int | None = None  # vehicle time the tilt went beyond tilt_abort_deg
        self._jump_candidate_us: int | None = None  # an IMU stamp far ahead, not yet confirmed
        self._late_memo: tuple[int, int] | None = None  # (previous stamp, late stamp) of the last late sample
        self._back: tuple[int, int] | None = None  # (latest stamp, count) of samples in a row gone back
        self.phase = Phase.CONNECT
        self._phase_t_us = 0
        self._phases: list[tuple[str, float]] = [(Phase.CONNECT.value, 0.0)]
        self._att: AttitudeMeasurement | None = None
        self._pos: PositionMeasurement | None = None
        self._rotor: float | None = None
        self._last_imu_us: int | None = None
        self._last_sp: Setpoint | None = None
        self._origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._yaw0 = 0.0
        self._alt_start_m = 0.0  # altitude target when the current ramp began (height above origin)
        self._alt_target_m = 0.0
        self._climb_ref = 0.0
        self._scenario_t0_us = 0
        self._stop_requested = False
        self._stop_why = ""
        self._fault_after: str | None = None  # the flight ends as FAULT with this text once landed/disarmed
        self._braking = False
        self._target_ne: tuple[float, float] = (0.0, 0.0)  # the position hold's horizontal target (NED)
        self._land_deadline_us: int | None = None
        self._handing_over = False
        self._near_ground: deque[tuple[int, float, float, float]] = deque()  # (t, v_down, v_lat, tilt)
        self.touchdown: Touchdown | None = None
        self._stop_deadline_us: int | None = None  # vehicle time by which a stop request must have landed
        self._done_text = ""
        self._outcome: Outcome | None = None
        self.rejected: dict[str, int] = {}
        self.late_samples = 0
        self.unsafe_setpoints = 0
        self.steps = 0
        self._lat = LatencyHistogram(self._period_ns)  # bounded: a long flight does not grow memory
        self._records: list[tuple[int, dict[str, Any]]] = []
        self._imu_verdict = ACCEPTED  # what the last HIGHRES_IMU answered was judged (logged with it)

    def _use_loop_rate(self, rate_hz: float) -> None:
        """The link negotiated ``rate_hz`` (before arming): fly the controller designed for that period."""
        if rate_hz == self.cfg.loop_rate_hz:
            return
        if self._factory is None:
            self.abort(f"the autopilot streams at {rate_hz:g} Hz and no design for it was given (--rate-hz)")
            return
        self._ctrl = self._ctrl_design = self._factory(1.0 / rate_hz)
        self.cfg = dataclasses.replace(self.cfg, loop_rate_hz=rate_hz)
        cfg = self.cfg
        self._period_s = cfg.loop_period_s
        self._period_ns = round(cfg.loop_period_s * 1e9)
        self._late_us = self._step_late_us = cfg.late_sample_periods * cfg.loop_period_s * 1e6
        self._design_period_us = cfg.loop_period_s * 1e6
        self._stale_att_us = 10 * cfg.loop_period_s * 1e6 + 20_000
        self._lat = LatencyHistogram(self._period_ns)
        self._say("link", f"flying the controller designed for {rate_hz:g} Hz ({1e3 / rate_hz:g} ms)")

    # ------------------------------------------------------------------ public

    def request_stop(self, why: str = "") -> None:
        """Land and disarm (or stop before arming); safe to call from a signal handler. ``why`` (e.g. the
        signal's name) goes into the outcome's text."""
        self._stop_requested = True
        if why and not self._stop_why:
            self._stop_why = why

    def land_early(self, text: str) -> None:
        """Land and disarm now because of ``text``; the outcome is FAULT with it (the vehicle still lands)."""
        if self._fault_after is None:
            self._fault_after = text
            self._say("error", f"{text}: landing")
        self._stop_requested = True

    def abort(self, text: str) -> None:
        """Stop commanding at once (the autopilot's failsafe takes over); the outcome is FAULT, ``text``."""
        if self._outcome is None:
            self._say("error", text)
            self.link.stop()
            self._finish(Outcome.FAULT, text)

    def run(self, max_wall_s: float | None = None) -> CompanionResult:
        """Fly until done, stopped or failed; returns the outcome and the loop statistics.

        Past ``max_wall_s`` (wall) the vehicle lands and the outcome is FAULT. An unexpected error in the loop
        ends commanding with a one-line message: the autopilot's failsafe takes over."""
        start = self._clock.monotonic_ns()
        while self.poll_guarded(0.01):
            if max_wall_s is not None and self._clock.monotonic_ns() - start > max_wall_s * 1e9:
                self.land_early(f"gave up after {max_wall_s:g} s wall")
        return self.result()

    def poll_guarded(self, timeout_s: float) -> bool:
        """:meth:`poll`, with an unexpected error turned into a hand-over to the autopilot's failsafe."""
        try:
            return self.poll(timeout_s)
        except Exception as exc:  # whatever broke, the vehicle must not be left without a word
            self.abort(
                f"internal error ({type(exc).__name__}: {exc}); stopped commanding, the autopilot's failsafe "
                "takes over"
            )
            return False

    def poll(self, timeout_s: float) -> bool:
        """One iteration: at most one datagram (waiting ≤ ``timeout_s``), tick, logs; False when done."""
        if self._outcome is not None:
            return False
        answered: int | None = None
        try:
            if isinstance(self._transport, UdpTransport):
                raw = self._transport.receive_raw(timeout_s)
                rx = None
                if raw is not None:
                    answered = self._fast_imu(raw)  # the setpoint goes out before the full parse
                    rx = self._transport.parse(raw)
            else:
                rx = self._transport.receive(timeout_s)
        except LinkClosedError as exc:
            self.link.fail(LinkFault.LINK_CLOSED, str(exc))
            rx = None
        if isinstance(self._transport, UdpTransport):
            self._check_backlog(self._transport)
        if rx is not None:
            for msg in self.link.handle(rx):
                if answered is not None and msg.get_type() == "HIGHRES_IMU" and msg.time_usec == answered:
                    answered = None  # this is the sample the fast path already answered
                    set_verdict(msg, self._imu_verdict)
                    continue
                self._dispatch(msg, rx.recv_mono_ns)
        self.link.tick()
        self._advance()
        self._flush_logs()
        return self._outcome is None

    def _check_backlog(self, transport: UdpTransport) -> None:
        """Fail when the receive queue has not emptied for ``backlog_limit_s``: the loop is slower than the
        stream, every sample is older than the last and the kernel drops the rest (say so, not
        "heartbeat lost")."""
        since = transport.backlog_since_mono_ns
        if since is None:
            return
        behind_ns = self._clock.monotonic_ns() - since
        if behind_ns > self.cfg.backlog_limit_s * 1e9 and self.link.state is not LinkState.FAILED:
            self.link.fail(
                LinkFault.FALLING_BEHIND,
                f"falling behind: the receive queue has not emptied for {behind_ns / 1e9:.1f} s — this "
                f"companion is slower than the {self.cfg.loop_rate_hz:g} Hz stream (lower the loop rate, "
                "the logging or the machine's load); stopped commanding",
            )

    def result(self) -> CompanionResult:
        """The outcome and loop statistics so far (the outcome is FAULT if the flight is unfinished)."""
        return CompanionResult(
            outcome=self._outcome or Outcome.FAULT,
            text=self._done_text or "unfinished",
            fault=self.link.fault,
            steps=self.steps,
            sim_time_s=self.link.sim_time_us / 1e6,
            rejected=dict(self.rejected),
            late_samples=self.late_samples,
            unsafe_setpoints=self.unsafe_setpoints,
            latency=self._lat.stats(),
            phases=tuple(self._phases),
            touchdown=self.touchdown,
        )

    # ------------------------------------------------------------------ messages

    def _dispatch(self, msg: mavlink.MAVLink_message, recv_mono_ns: int) -> None:
        t = msg.get_type()
        if t == "HIGHRES_IMU":
            self._on_imu(msg, recv_mono_ns)
            set_verdict(msg, self._imu_verdict)
        elif t == "ATTITUDE":
            att = decode_attitude(msg)
            if isinstance(att, Reject):
                set_verdict(msg, att.value)
                self._reject(t, att)
            else:
                self._att = att
        elif t == "LOCAL_POSITION_NED":
            pos = decode_position(msg)
            if isinstance(pos, Reject):
                set_verdict(msg, pos.value)
                self._reject(t, pos)
            else:
                self._pos = pos
        elif t == "ESC_TELEMETRY_1_TO_4":
            rot = decode_rotors(msg)
            if isinstance(rot, Reject):
                set_verdict(msg, rot.value)
                self._reject(t, rot)
            elif isinstance(rot, RotorMeasurement):
                self._rotor = rot.mean_rotor_speed_rad_s

    def _fast_imu(self, raw: RawDatagram) -> int | None:
        """Answer a datagram that is one HIGHRES_IMU from the target without pymavlink; its time, or None."""
        link = self.link
        if link.target is None or link.dialect is None or link.state is LinkState.FAILED:
            return None
        if getattr(self._transport, "signed", False):  # the fast path cannot verify signatures
            return None
        if raw.address != link.address:  # another source claiming the target's id: the session reports it
            return None
        fast = peek_highres_imu(raw.data, link.target)
        if fast is None:
            return None
        self._answer_imu(
            fast.time_us, check_imu(fast.time_us, fast.rate_rad_s, fast.accel_m_s2), raw.recv_mono_ns
        )
        return fast.time_us

    def _on_imu(self, msg: mavlink.MAVLink_message, recv_mono_ns: int) -> None:
        self._answer_imu(int(msg.time_usec), decode_imu(msg), recv_mono_ns)

    def _answer_imu(self, t_us: int, imu: ImuSample | Reject, recv_mono_ns: int) -> None:
        if self._outcome is not None:  # the flight has ended: no more commands
            self._imu_verdict = "after_end"
            return
        pending: _Pending | None = None
        self._imu_verdict = ACCEPTED
        if isinstance(imu, Reject):
            self._imu_verdict = imu.value
            self._reject("HIGHRES_IMU", imu)
            sp = self._repeat(t_us)
        else:
            last_us = self._last_imu_us
            verdict = self._judge_time(t_us)
            if verdict is None:
                self._imu_verdict = _unstepped(t_us, last_us, self._jump_candidate_us)
                if self._outcome is not None:  # the vehicle's clock went back: stopped commanding
                    return
                sp = self._repeat(t_us)  # a resent or old sample, or an unconfirmed jump: answer, don't step
            else:
                dt_us = None if self._last_imu_us is None else t_us - self._last_imu_us
                self._last_imu_us = t_us
                sp, pending = self._control(imu, dt_us)
        if self.link.state is LinkState.FAILED or self.link.target is None:
            return
        try:
            self.link.send_setpoint(sp)
        except UnsafeSetpointError as exc:
            self.unsafe_setpoints += 1
            self._event("unsafe_setpoint", f"not sent: {exc}; sent neutral instead", t_us)
            sp = neutral_setpoint(self.kind, t_us, 0.0 if self.phase is Phase.CONNECT else self._hover())
            self.link.send_setpoint(sp)
        lat = self._clock.monotonic_ns() - recv_mono_ns
        self._last_sp = sp
        self._lat.add(lat)
        if pending is not None:  # built after the send: off the latency path
            record = self._record(*pending)
            record["thrust_norm"] = sp.thrust_norm
            record["latency_us"] = lat / 1000.0
            record["deadline_miss"] = lat > self._period_ns
            self._records.append((t_us * 1000, record))

    def _judge_time(self, t_us: int) -> bool | None:
        """Classify a valid IMU stamp against the stream: True to step on it, None to answer without a step.

        - far ahead (> ``time_jump_max_s``): held as a candidate, stepped on only if the next sample continues
          from it (a real gap); if the stream goes on at the old times it was an outlier: rejected, counted;
        - a late sample (> ``late_sample_periods``) is stepped at once (controller reset), but if the next
          sample falls between the previous one and it, and more than ``late_sample_periods`` behind it, it
          was an outlier: the stream's clock is restored (closer behind, it is the link reordering: the
          delayed sample is old and answered without a step);
        - back by more than ``late_sample_periods`` for ``clock_back_samples`` samples in a row (not going
          back among themselves): the autopilot restarted or its clock is broken → FAULT, stop commanding.
        """
        last = self._last_imu_us
        if last is None:
            return True
        cand = self._jump_candidate_us
        if cand is not None:
            self._jump_candidate_us = None
            if cand < t_us <= cand + self._far_us:
                return True  # the stream moved on: a real gap (stepped as a late sample)
            if last < t_us < cand:
                self._outlier(cand, t_us)
        late = self._late_memo
        self._late_memo = None
        if late is not None and late[0] < t_us < late[1] - self._late_us:
            self._outlier(late[1], t_us)
            last = self._last_imu_us = late[0]
        d = t_us - last
        if d > self._far_us:
            self._jump_candidate_us = t_us
            return None
        if d > 0:
            self._back = None
            if d > self._late_us:
                self._late_memo = (last, t_us)
            return True
        if d < -self._late_us:
            prev = self._back
            n = prev[1] + 1 if prev is not None and t_us >= prev[0] else 1
            self._back = (t_us, n)
            if n >= self.cfg.clock_back_samples:
                self._clock_went_back(last, t_us)
                return None
        else:
            self._back = None
        return None

    def _outlier(self, bad_us: int, t_us: int) -> None:
        self._reject_reason("HIGHRES_IMU", "future_time")
        self._event(
            "time_outlier",
            f"HIGHRES_IMU stamped {bad_us / 1e6:.6f} s ignored: the stream went on at {t_us / 1e6:.6f} s",
            t_us,
            msg="HIGHRES_IMU",
            time_usec=bad_us,  # (logged as accepted when it arrived: the analysis drops it by this stamp)
        )

    def _clock_went_back(self, last_us: int, t_us: int) -> None:
        text = (
            f"vehicle time went back from {last_us / 1e6:.3f} s to {t_us / 1e6:.3f} s "
            f"({self.cfg.clock_back_samples} samples): autopilot restarted or clock fault; stopped commanding"
        )
        self._say("error", text)
        self.link.stop()
        self._finish(Outcome.FAULT, text)

    def _repeat(self, t_us: int) -> Setpoint:
        last = self._last_sp
        if last is None:
            return neutral_setpoint(self.kind, t_us)
        return Setpoint(last.kind, t_us, last.axes, last.thrust_norm)

    def _hover(self) -> float:
        return self._hold.hover_thrust_norm

    def _control(self, imu: ImuSample, dt_us: int | None) -> tuple[Setpoint, _Pending | None]:
        t_us = imu.time_us
        att = self._att
        flying = self.phase in (Phase.TAKEOFF, Phase.SETTLE, Phase.SCENARIO, Phase.LAND)
        if not flying or att is None or t_us - att.time_us > self._stale_att_us:
            if flying:
                self._event("stale_attitude", "no valid ATTITUDE: zero torque, hover thrust", t_us)
            self._ctrl.reset()
            self._hold.reset()
            thrust = self._hover() if flying else 0.0
            return neutral_setpoint(self.kind, t_us, thrust), None
        if self._outside_envelope(att, t_us):
            return neutral_setpoint(self.kind, t_us, self._hover()), None
        if dt_us is not None:
            self._watch_rate(dt_us, t_us)
        if dt_us is None or dt_us > self._step_late_us:
            if dt_us is not None:
                self.late_samples += 1
                self._event("late_sample", f"no sample for {dt_us / 1000:.1f} ms: controller reset", t_us)
            self._ctrl.reset()
            dt_s = self._period_s
        else:
            dt_s = dt_us / 1e6
        roll_ref, pitch_ref, yaw_ref, thrust = self._references(t_us, dt_s, att)
        e = (
            att.euler_rad[0] - roll_ref,
            att.euler_rad[1] - pitch_ref,
            wrap_pi(att.euler_rad[2] - yaw_ref),
        )
        cmd = self._ctrl.step(AttitudeSample(t_us / 1e6, dt_s, e, imu.rate_rad_s, self._rotor))
        self.steps += 1
        axes = self._axes(cmd)
        return Setpoint(self.kind, t_us, axes, thrust), (
            t_us,
            dt_s,
            e,
            imu,
            cmd,
            (roll_ref, pitch_ref, yaw_ref),
        )

    def _watch_rate(self, dt_us: int, t_us: int) -> None:
        """Keep the HIGHRES_IMU stream at the design's rate: when ``RATE_SAMPLES`` intervals in a row are
        longer than 1.5 design periods (a ground station changed the rate, or the link cannot carry it), say
        so, ask again, and meanwhile fly on a design for the delivered rate (with a controller factory; else
        land) — not a controller reset on every sample. When the rate is back, the configured design again."""
        if dt_us > 1.5 * self._design_period_us:
            self._slow_run += 1
            self._fast_run = 0
        else:
            self._fast_run += 1
            self._slow_run = 0
        want = self.cfg.loop_rate_hz
        got = 1e6 / dt_us
        if self._rate is StreamRate.OK:
            if self._slow_run < RATE_SAMPLES or dt_us > self._far_us:
                return
            self._say(
                "warning", f"HIGHRES_IMU arrives at {got:.0f} Hz, the design needs {want:g} Hz: re-requested"
            )
            self.link.request_stream(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, want)
            self._rate = StreamRate.REQUESTED
            ctrl = None
            if self._factory is not None:
                try:
                    ctrl = self._factory(dt_us / 1e6)
                except Exception as exc:  # no design at this rate: land
                    self._event("design_failed", f"no design for {got:.0f} Hz: {exc}", t_us)
            if ctrl is None:
                self.land_early(f"HIGHRES_IMU at {got:.0f} Hz (design {want:g} Hz)")
                return
            self._ctrl = ctrl
            self._ctrl.reset()
            self._period_s = dt_us / 1e6
            self._step_late_us = self.cfg.late_sample_periods * dt_us
            self._rate = StreamRate.ADAPTED
            self._say(
                "warning", f"flying on a design for {got:.0f} Hz until HIGHRES_IMU is back at {want:g} Hz"
            )
        elif self._fast_run >= RATE_SAMPLES:
            self._say("link", f"HIGHRES_IMU back at {got:.0f} Hz")
            if self._rate is StreamRate.ADAPTED:
                self._ctrl = self._ctrl_design
                self._ctrl.reset()
                self._period_s = self.cfg.loop_period_s
                self._step_late_us = self._late_us
            self._rate = StreamRate.OK

    def _outside_envelope(self, att: AttitudeMeasurement, t_us: int) -> bool:
        """The flight-envelope guard: True (and the flight ends as FAULT) once the measured |roll| or |pitch|
        has stayed beyond ``tilt_abort_deg`` for ``tilt_abort_s``; the caller sends one neutral setpoint."""
        roll, pitch = att.euler_rad[0], att.euler_rad[1]
        if abs(roll) <= self._tilt_abort_rad and abs(pitch) <= self._tilt_abort_rad:
            self._tilt_since_us = None
            return False
        if self._tilt_since_us is None:
            self._tilt_since_us = att.time_us
        if att.time_us - self._tilt_since_us < self._tilt_abort_us:
            return False
        lim = self.cfg.limits
        text = (
            f"lost control: roll {math.degrees(roll):.1f}°, pitch {math.degrees(pitch):.1f}° beyond "
            f"±{lim.tilt_abort_deg:g}° for {(att.time_us - self._tilt_since_us) / 1e6:.2f} s; "
            "neutral setpoint sent, stopped commanding (the autopilot's failsafe takes over)"
        )
        self._say("lost_control", text)
        self.link.stop()
        self._finish(Outcome.FAULT, text)
        return True

    def _axes(self, cmd: AttitudeCommand) -> tuple[float, float, float]:
        if self.kind is SetpointKind.ACTUATOR:
            tq = cmd.torque_nm
            assert tq is not None
            m = self._torque_max
            return (
                min(max(tq[0] / m[0], -1.0), 1.0),
                min(max(tq[1] / m[1], -1.0), 1.0),
                min(max(tq[2] / m[2], -1.0), 1.0),
            )
        rc = cmd.rate_cmd_rad_s
        assert rc is not None
        return rc

    def _references(
        self, t_us: int, dt_s: float, att: AttitudeMeasurement
    ) -> tuple[float, float, float, float]:
        """Roll, pitch, yaw references (rad) and thrust (normalised) for this step."""
        f = self.cfg.flight
        ph_t = (t_us - self._phase_t_us) / 1e6
        climb = 0.0
        if self.phase is Phase.TAKEOFF:
            climb = f.climb_rate_m_s
            self._alt_target_m = min(self._alt_start_m + climb * ph_t, self._takeoff_alt())
        elif self.phase is Phase.LAND and not self._braking:
            rate = f.land_rate_m_s if self._alt_target_m > f.land_final_altitude_m else f.land_final_rate_m_s
            climb = -rate
            self._alt_target_m = max(self._alt_target_m - rate * dt_s, -0.5)
        o = self._origin
        if self._pos is not None:
            self._free_axes(att.euler_rad[2], t_us)
        target = (self._target_ne[0], self._target_ne[1], o[2] - self._alt_target_m)
        pos, vel = (self._pos.pos_ned_m, self._pos.vel_ned_m_s) if self._pos else (target, (0.0, 0.0, 0.0))
        h = self._hold.step(
            dt_s=dt_s,
            pos_ned_m=pos,
            vel_ned_m_s=vel,
            target_ned_m=target,
            climb_rate_ref_m_s=climb,
            yaw_rad=att.euler_rad[2],
            roll_rad=att.euler_rad[0],
            pitch_rad=att.euler_rad[1],
        )
        roll_ref, pitch_ref, yaw_ref = h.roll_ref_rad, h.pitch_ref_rad, self._yaw0
        if self.phase is Phase.SCENARIO:
            r, p, y = self.scenario.references_deg((t_us - self._scenario_t0_us) / 1e6)
            roll_ref = math.radians(r) if r is not None else roll_ref
            pitch_ref = math.radians(p) if p is not None else pitch_ref
            yaw_ref = wrap_pi(self._yaw0 + math.radians(y)) if y is not None else yaw_ref
        return roll_ref, pitch_ref, yaw_ref, h.thrust_norm

    def _free_axes(self, yaw_rad: float, t_us: int) -> None:
        """Move the position hold's horizontal target along the axes it must not pull back on: both while
        braking (pure velocity damping: the vehicle stops where it is), and, during the scenario, the axis a
        roll (right) or pitch (forward) reference drives — the other axis keeps its hold."""
        assert self._pos is not None
        n, e = self._pos.pos_ned_m[0], self._pos.pos_ned_m[1]
        if self.phase is Phase.LAND and self._braking:
            self._target_ne = (n, e)
            return
        if self.phase is not Phase.SCENARIO:
            return
        r, p, _ = self.scenario.references_deg((t_us - self._scenario_t0_us) / 1e6)
        tn, te = self._target_ne
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        for free, (un, ue) in ((p is not None, (cy, sy)), (r is not None, (-sy, cy))):
            if free:  # move the target to the vehicle along this unit vector
                d = (n - tn) * un + (e - te) * ue
                tn, te = tn + d * un, te + d * ue
        self._target_ne = (tn, te)

    def _record(
        self,
        t_us: int,
        dt_s: float,
        e: tuple[float, float, float],
        imu: ImuSample,
        cmd: AttitudeCommand,
        ref: tuple[float, float, float],
    ) -> dict[str, Any]:
        i = cmd.internals
        rec: dict[str, Any] = {
            "t_ns": t_us * 1000,
            "dt_s": dt_s,
            "mode": self.phase.value,
            "angle_error_rad": list(e),
            "rate_rad_s": list(imu.rate_rad_s),
            "y": [i.get(f"y_{a}", 0.0) for a in AXES],
            "d_l": [i.get(f"d_l_{a}", 0.0) for a in AXES],
            "u": [i.get(f"u_{a}", 0.0) for a in AXES],
            "u_sat": [i.get(f"u_sat_{a}", 0.0) for a in AXES],
            "saturated": list(cmd.saturated),
            "omega0_rad_s": i.get("omega0_rad_s", 0.0),
            "rotor_speed_rad_s": self._rotor if self._rotor is not None else 0.0,
        }
        if cmd.torque_nm is not None:
            rec["torque_cmd_nm"] = list(cmd.torque_nm)
        if cmd.rate_cmd_rad_s is not None:
            rec["rate_cmd_rad_s"] = list(cmd.rate_cmd_rad_s)
        rec["ref_rad"] = list(ref)
        rec["altitude_m"] = -(self._pos.pos_ned_m[2] - self._origin[2]) if self._pos else 0.0
        rec["altitude_ref_m"] = self._alt_target_m
        return rec

    def _takeoff_alt(self) -> float:
        return (
            self.scenario.altitude_m
            if self.scenario.altitude_m is not None
            else self.cfg.flight.takeoff_altitude_m
        )

    # ------------------------------------------------------------------ sequence

    def _advance(self) -> None:
        link = self.link
        t_us = self._last_imu_us or 0
        if link.state is LinkState.FAILED:
            self._on_link_failed()
            return
        if self._stop_requested:
            self._handle_stop()
        if self.phase is Phase.CONNECT:
            if link.state is LinkState.ACTIVE:
                self._origin = self._pos.pos_ned_m if self._pos else (0.0, 0.0, 0.0)
                self._target_ne = (self._origin[0], self._origin[1])
                self._yaw0 = self._att.euler_rad[2] if self._att else 0.0
                self._alt_start_m = self._alt_target_m = 0.0
                self._hold.reset()
                self._ctrl.reset()
                self._enter(Phase.TAKEOFF, t_us)
            elif link.state is LinkState.DONE:
                if self._fault_after is not None:
                    self._finish(Outcome.FAULT, f"{self._fault_after}; stopped before arming")
                else:
                    self._finish(Outcome.STOPPED, "stopped before arming")
        elif self.phase is Phase.TAKEOFF:
            self._check_takeoff(t_us)
        elif self.phase is Phase.SETTLE:
            if t_us - self._phase_t_us >= self.cfg.flight.settle_s * 1e6:
                self._scenario_t0_us = t_us
                self._enter(Phase.SCENARIO, t_us)
        elif self.phase is Phase.SCENARIO:
            if t_us - self._scenario_t0_us >= self.scenario.duration_s * 1e6:
                self._begin_landing(t_us)
        elif self.phase is Phase.LAND:
            self._check_landing(t_us)
        elif self.phase is Phase.DISARM and link.state not in (LinkState.DISARMING, LinkState.DONE):
            # rotors at zero thrust for a moment so the vehicle rests on the ground, then disarm
            late = self._stop_deadline_us is not None and t_us > self._stop_deadline_us
            if t_us - self._phase_t_us >= DISARM_DELAY_US or late:
                link.begin_disarm()
        elif self.phase is Phase.DISARM and link.state is LinkState.DONE:
            self._enter(Phase.DONE, t_us)
            td = self.touchdown
            if self._fault_after is not None:
                self._finish(Outcome.FAULT, f"{self._fault_after}; disarmed on the ground")
            elif td is not None and td.hard:
                self._finish(Outcome.HARD_LANDING, f"hard landing: {td.text()} ({self._touchdown_limits()})")
            elif self._stop_requested:
                why = f" ({self._stop_why})" if self._stop_why else ""
                self._finish(Outcome.STOPPED, f"landed and disarmed on request{why}")
            else:
                landed = f"; {td.text()}" if td is not None else ""
                self._finish(
                    Outcome.COMPLETED, f"scenario {self.scenario.name!r} flown, landed and disarmed{landed}"
                )

    def _height(self) -> float | None:
        """Measured height above the take-off point (m), None before any LOCAL_POSITION_NED."""
        return -(self._pos.pos_ned_m[2] - self._origin[2]) if self._pos is not None else None

    def _check_takeoff(self, t_us: int) -> None:
        """Take-off ends at the measured altitude; past its deadline the vehicle never left the ground
        (disarm) or did not climb far enough (land); either way the outcome is FAULT."""
        f = self.cfg.flight
        goal = self._takeoff_alt()
        h = self._height()
        if self._alt_target_m >= goal - 1e-9 and h is not None and h >= goal - f.takeoff_tolerance_m:
            self._enter(Phase.SETTLE, t_us)
            return
        took_s = (t_us - self._phase_t_us) / 1e6
        if took_s <= goal / f.climb_rate_m_s + f.takeoff_timeout_s:
            return
        h = h if h is not None else 0.0
        if h < f.liftoff_height_m:
            self._fault_after = (
                f"never left the ground: measured height {h:.2f} m {took_s:.1f} s after take-off began "
                f"(hover thrust {self._hover():.3f} of full: too heavy for the configured thrust?)"
            )
            self._say("error", self._fault_after)
            self._enter(Phase.DISARM, t_us)
        else:
            self._fault_after = f"take-off to {goal:g} m not reached: measured {h:.2f} m after {took_s:.1f} s"
            self._say("error", f"{self._fault_after}: landing")
            self._begin_landing(t_us)

    def _check_landing(self, t_us: int) -> None:
        """Brake to a stop, then descend; touchdown is the measured height below ``landed_altitude_m``.
        Past the landing's deadline (or the stop request's) hand over to the autopilot's LAND mode."""
        f = self.cfg.flight
        pos = self._pos
        late = self._stop_deadline_us is not None and t_us > self._stop_deadline_us
        if self._handing_over:
            if self.link.state is LinkState.DONE:
                self._finish(Outcome.FAULT, f"{self._fault_after}; handed over to the autopilot's LAND mode")
            return
        if late or (self._land_deadline_us is not None and t_us > self._land_deadline_us):
            h = self._height()
            why = "the stop signal's deadline passed" if late else "the landing's deadline passed"
            self._fault_after = self._fault_after or (
                f"landing not finished ({why}; measured height {h if h is not None else float('nan'):.2f} m)"
            )
            self._say("error", f"{self._fault_after}: handing over to the autopilot's LAND mode")
            self._handing_over = True
            self.link.hand_over_land()
            return
        if self._braking:
            v = math.hypot(*pos.vel_ned_m_s[:2]) if pos is not None else 0.0
            braked_s = (t_us - self._phase_t_us) / 1e6
            if v < f.brake_speed_m_s or braked_s > f.brake_timeout_s:
                if v >= f.brake_speed_m_s:
                    self._say("warning", f"still at {v:.2f} m/s after {braked_s:.1f} s of braking: landing")
                self._braking = False
                h0 = max(self._alt_target_m, 0.0)
                final = min(h0, f.land_final_altitude_m)
                descent_s = (h0 - final) / f.land_rate_m_s + final / f.land_final_rate_m_s
                self._land_deadline_us = t_us + round((descent_s + f.land_timeout_s) * 1e6)
                self._event("descent", f"braked to {v:.2f} m/s in {braked_s:.2f} s: descending", t_us)
            return
        if pos is None or self._att is None:
            return
        h = -(pos.pos_ned_m[2] - self._origin[2])
        if h < f.land_final_altitude_m:
            roll, pitch = self._att.euler_rad[0], self._att.euler_rad[1]
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch)))))
            vn, ve, vd = pos.vel_ned_m_s
            self._near_ground.append((t_us, vd, math.hypot(vn, ve), tilt))
            while self._near_ground and self._near_ground[0][0] < t_us - TOUCHDOWN_WINDOW_US:
                self._near_ground.popleft()
        if h < f.landed_altitude_m and self._alt_target_m < f.landed_altitude_m:
            self._touched_down(t_us)
            self._enter(Phase.DISARM, t_us)

    def _touched_down(self, t_us: int) -> None:
        f = self.cfg.flight
        w = self._near_ground
        vd = max((x[1] for x in w), default=0.0)
        lat = max((x[2] for x in w), default=0.0)
        tilt = max((x[3] for x in w), default=0.0)
        hard = (
            vd > f.touchdown_vertical_speed_max_m_s
            or lat > f.touchdown_lateral_speed_max_m_s
            or tilt > f.touchdown_tilt_max_deg
        )
        self.touchdown = Touchdown(vd, lat, tilt, hard)
        if self._log is not None:
            self._log.event(
                "touchdown",
                self.touchdown.text(),
                publish_time_ns=t_us * 1000,
                vertical_speed_m_s=vd,
                lateral_speed_m_s=lat,
                tilt_deg=tilt,
                hard=hard,
            )
        if hard:
            self._say("warning", f"hard landing: {self.touchdown.text()} ({self._touchdown_limits()})")

    def _touchdown_limits(self) -> str:
        f = self.cfg.flight
        return (
            f"limits {f.touchdown_vertical_speed_max_m_s:g} m/s, {f.touchdown_lateral_speed_max_m_s:g} m/s, "
            f"{f.touchdown_tilt_max_deg:g}°"
        )

    def _handle_stop(self) -> None:
        if self._stop_deadline_us is not None:
            return
        t_us = self._last_imu_us or 0
        self._stop_deadline_us = t_us + round(self.cfg.flight.stop_timeout_s * 1e6)
        self._say("link", f"stop requested ({self._stop_why})" if self._stop_why else "stop requested")
        if self.phase is Phase.CONNECT:
            if self.link.armed:
                self._enter(Phase.DISARM, t_us)
            else:
                self.link.stop()
        elif self.phase in (Phase.TAKEOFF, Phase.SETTLE, Phase.SCENARIO):
            self._begin_landing(t_us)

    def _begin_landing(self, t_us: int) -> None:
        self._alt_start_m = self._alt_target_m
        self._braking = True
        self._enter(Phase.LAND, t_us)

    def _on_link_failed(self) -> None:
        link = self.link
        fault = link.fault
        if (
            fault in (LinkFault.HEARTBEAT_LOST, LinkFault.FALLING_BEHIND)
            and self._last_sp is not None
            and link.target is not None
        ):
            # neutral setpoint (zero torque/rate, hover thrust if flying), then stop: the failsafe takes over
            flying = self.phase in (Phase.TAKEOFF, Phase.SETTLE, Phase.SCENARIO, Phase.LAND)
            sp = neutral_setpoint(self.kind, self._last_sp.time_usec, self._hover() if flying else 0.0)
            link.send_last_setpoint(sp)
        outcome = Outcome.NO_AUTOPILOT if fault is LinkFault.NO_AUTOPILOT else Outcome.FAULT
        self._finish(outcome, link.fault_text)

    def _finish(self, outcome: Outcome, text: str) -> None:
        if self._outcome is None:
            self._outcome = outcome
            self._done_text = text
            self._event("outcome", f"{outcome.value}: {text}", self._last_imu_us or 0)
            if self._log is not None:
                self._log.record_outcome(
                    outcome.value,
                    text,
                    exit_code=self.result().exit_code,
                    phase=self.phase.value,
                    sim_time_s=self.link.sim_time_us / 1e6,
                )

    def _enter(self, phase: Phase, t_us: int) -> None:
        self.phase = phase
        self._phase_t_us = t_us
        self._phases.append((phase.value, t_us / 1e6))
        self._event("phase", phase.value, t_us)
        if self._notify is not None:
            self._notify("phase", f"{phase.value} at t = {t_us / 1e6:.2f} s")

    # ------------------------------------------------------------------ logs

    def _reject(self, msg_type: str, why: Reject) -> None:
        self._reject_reason(msg_type, why.value)

    def _reject_reason(self, msg_type: str, why: str) -> None:
        key = f"{msg_type}:{why}"
        n = self.rejected.get(key, 0) + 1
        self.rejected[key] = n
        if n <= 5 or n % 100 == 0:
            self._event("rejected_input", f"{msg_type} rejected ({why}), {n} so far", self._last_imu_us or 0)

    def _event(self, kind: str, text: str, t_us: int, **fields: Any) -> None:
        if self._log is not None:
            self._log.event(kind, text, publish_time_ns=t_us * 1000, **fields)

    def _say(self, kind: str, text: str) -> None:
        self._event(kind, text, self._last_imu_us or 0)
        if self._notify is not None:
            self._notify(kind, text)

    def _flush_logs(self) -> None:
        self.link.flush_log()
        if self._log is not None:
            for t_ns, rec in self._records:
                self._log.write(CONTROLLER, rec, publish_time_ns=t_ns)
        self._records.clear()
