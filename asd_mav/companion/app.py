"""The companion loop: sensor samples in, one setpoint out per HIGHRES_IMU, through a LinkSession.

Every HIGHRES_IMU sample from the target is answered at once by exactly one setpoint stamped with its time
(lockstep keys on it), whatever the flight phase: zero torque / zero thrust until the autopilot is armed in
offboard, then the attitude controller with the altitude/position hold. The flight sequence (phases,
references: ``sequence.py``) runs on the autopilot's message time; link watchdogs run on the wall clock
(LinkSession); the vehicle clock's stamps are judged by ``link.clock.VehicleClock``. A HIGHRES_IMU stream
slower than the design's rate is re-requested and meanwhile flown on a design for the delivered rate (or
landed).

Logged per loop step on ``/controller`` (``record.py``), every MAVLink message in and out, and events (phases,
rejected inputs, late samples).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from asd_mav.companion.config import CompanionConfig, Scenario
from asd_mav.companion.events import Events, Notify
from asd_mav.companion.hold import AltitudePositionHold
from asd_mav.companion.latency import LatencyHistogram, LatencyStats
from asd_mav.companion.record import ControlStep, controller_row
from asd_mav.companion.sequence import FlightSequence, Outcome, Phase, Touchdown, wrap_pi
from asd_mav.control import AttitudeCommand, AttitudeController, AttitudeSample, OutputMode
from asd_mav.control.makeup import HELD_MAX_PERIODS, HoldMakeUp, step_over_hold
from asd_mav.control.supervisor import REASONS
from asd_mav.control.types import MAX_DELAY_S, Retimes
from asd_mav.link import (
    AttitudeMeasurement,
    ImuSample,
    LinkClosedError,
    LinkFault,
    LinkSession,
    LinkState,
    PositionMeasurement,
    Received,
    Reject,
    RotorMeasurement,
    Setpoint,
    SetpointKind,
    StreamRequest,
    Transport,
    UnsafeSetpointError,
    neutral_setpoint,
)
from asd_mav.link.clock import Stamp, VehicleClock
from asd_mav.link.dialect import OutputChoice
from asd_mav.link.fastpath import FastDatagram, may_hold_imu, peek_datagram
from asd_mav.link.sensors import Sensed, SensorSource, check_imu, is_imu_from, sense
from asd_mav.link.timesync import TimesyncEstimator, timesync_answer
from asd_mav.link.transport import DatagramTransport, RawDatagram, UdpTransport
from asd_mav.mav import mavlink
from asd_mav.mcaplog.controller import ControllerRow, controller_payload
from asd_mav.mcaplog.mavlink import set_verdict
from asd_mav.mcaplog.topics import ACCEPTED, CONTROLLER, TIMESYNC
from asd_mav.mcaplog.writer import SessionLog
from asd_mav.timebase import Clock, SystemClock

__all__ = [
    "RATE_SAMPLES",
    "Companion",
    "CompanionResult",
    "ControllerFactory",
    "LatencyStats",
    "Outcome",
    "Phase",
    "Touchdown",
]

ControllerFactory = Callable[[float], AttitudeController]  # loop period (s) → a controller designed for it
#: (output, loop period s) → a controller designed for them (the output chosen from the autopilot)
OutputFactory = Callable[[OutputMode, float], AttitudeController]
RATE_SAMPLES = 10  # IMU intervals in a row that decide "the stream is slow" / "the stream is back"
DRAIN_MAX = 256  # datagrams taken from the socket in one iteration (bounded work per iteration)
#: after a spinning wait lost the core (another process wants it), the loop sleeps in its waits this long (ns)
SPIN_BACKOFF_NS = 1_000_000_000
#: a setpoint is held for ``release_delay_us`` only when it would arrive this much sooner (s: what the step
#: still has to do before the send)
RELEASE_MARGIN_S = 2e-4
#: a setpoint sent later than this after the instant its delay was told for (s) is remade for that
#: (``Retimes``)
RETIME_MIN_S = 5e-5
#: ... and never beyond this many loop periods after the sample's receipt (the loop must be back in time for
#: the next one): a setpoint that would be held longer goes at once
RELEASE_MAX_PERIODS = 0.75
#: per-step weight of the smoothed send lags (the step's own compute time, a setpoint's framing, a
#: retime's); a sample beyond SEND_LAG_MAX_NS (a preempted step) moves them only that far
SEND_LAG_WEIGHT = 0.05
SEND_LAG_MAX_NS = 1_000_000
#: a gap of up to this many periods is stepped one period at a time and its hold returned
#: (``asd_mav.control.makeup``) while holds are rare: every gap the account settles (a setpoint in effect
#: fewer than HELD_MAX_PERIODS periods), at one controller step a period, once in a while. A longer gap, or
#: any while holds are frequent, is stepped 3 periods a step and not returned. (A quiet 2-core companion
#: reads bursts of 4 samples at once about once a minute; a 650 rad/s cancelling tone held those 4 periods and
#: not returned raised the tilt's peak to up to 5× its RMS before.)
RETURN_GAP_MAX_PERIODS = HELD_MAX_PERIODS - 1
#: ... and the longer one in steps of this many periods (one controller step covers up to 3)
HELD_CHUNK_PERIODS = 3
#: TIMESYNC requests go in a hold while a setpoint was held less than HOLDING_NS ago, in one with at least
#: HOLD_REQUEST_MIN_NS left (a request takes tens of µs; the setpoint must not wait for it)
HOLDING_NS = 50_000_000
HOLD_REQUEST_MIN_NS = 300_000
CONFLATED = "conflated"  #: the verdict of a HIGHRES_IMU skipped for a newer one that queued behind it


class StreamRate(enum.Enum):
    OK = "ok"  # HIGHRES_IMU at the design's rate
    REQUESTED = "requested"  # slower: asked again, waiting
    ADAPTED = "adapted"  # stayed slower: flying on a design for the delivered rate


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
    conflated: int = 0  # HIGHRES_IMU samples skipped for a newer one that had queued behind them

    @property
    def exit_code(self) -> int:
        return 0 if self.outcome in (Outcome.COMPLETED, Outcome.STOPPED) else 1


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
        output_factory: OutputFactory | None = None,
        realtime: bool = False,
    ) -> None:
        """``realtime``: the vehicle may run in real time (an autopilot, a real-time SITL): ask TIMESYNC and
        give the controller ``delay_s`` once the vehicle clock is seen to run at our rate. False (a lockstep
        SITL, which applies each setpoint at its sample's time; the in-process runner): neither.
        ``output_factory``: the user gave no output; the link chooses it before arming and the controller is
        rebuilt for it (``output`` is the first guess)."""
        self.cfg = cfg
        self.scenario = scenario
        self.output = output
        self._ctrl = controller
        self._ctrl_design = controller  # the controller for the configured rate
        self._factory = controller_factory
        self._output_factory = output_factory
        self._clock: Clock = clock or SystemClock()
        self._log = log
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
            on_output=self._use_output if output_factory is not None else None,
        )
        self._transport = transport
        #: the fast path (answer from the datagram's bytes) when the transport offers them
        self._raw = transport if isinstance(transport, DatagramTransport) else None
        self._spin_ns = round(cfg.spin_wait_us * 1000)
        self._spins_preempted = 0
        self._spin_after_ns = 0  # no spinning wait before this (monotonic ns)
        lim = cfg.limits
        self._events = Events(log, notify, lambda: self._clock_imu.last_us or 0)
        hold = AltitudePositionHold(cfg.hold, lim.thrust_max_n, math.radians(lim.tilt_ref_max_deg))
        self._hold = hold
        self.sequence = FlightSequence(
            cfg, scenario, self.link, hold, self._events, finish=self._finish, on_takeoff=self._reset_ctrl
        )
        self._torque_max = lim.torque_max_nm
        #: what the vehicle's holds of a setpoint (conflated or lost samples, late setpoints) gave the body
        self._makeup = HoldMakeUp(lim.torque_max_nm)
        self._makeup_active = True
        self._period_s = cfg.loop_period_s
        self._period_ns = round(cfg.loop_period_s * 1e9)
        late_us = cfg.late_sample_periods * cfg.loop_period_s * 1e6
        self._late_us = late_us
        self._design_period_us = cfg.loop_period_s * 1e6
        self._step_late_us = late_us  # a longer gap resets the controller (follows the delivered rate)
        self._rate = StreamRate.OK
        self._slow_run = 0
        self._fast_run = 0
        self._stale_att_us = 10 * cfg.loop_period_s * 1e6 + 20_000
        self._rotor_stale_us = cfg.rotor_stale_s * 1e6
        self._far_us = cfg.link.time_jump_max_s * 1e6
        self._clock_imu = VehicleClock(
            jump_max_us=self._far_us, late_us=late_us, back_samples=cfg.clock_back_samples
        )
        self._harmonic_reason: float | None = None  # the cancellation supervisor's last reason code
        self._tilt_abort_rad = math.radians(lim.tilt_abort_deg)
        self._tilt_abort_us = lim.tilt_abort_s * 1e6
        self._tilt_since_us: int | None = None  # vehicle time the tilt went beyond tilt_abort_deg
        self._att: AttitudeMeasurement | None = None
        self._pos: PositionMeasurement | None = None
        self._rotor: RotorMeasurement | None = None
        self._last_sp: Setpoint | None = None
        self._done_text = ""
        self._outcome: Outcome | None = None
        self.late_samples = 0
        self.unsafe_setpoints = 0
        self.steps = 0
        self.conflated = 0  # HIGHRES_IMU samples skipped for a newer one (every other one is answered)
        self._skipped = 0  # samples conflated since the last controller step
        self._window_us = cfg.effective_rate_window_s * 1e6
        self._realtime = realtime
        self.timesync = TimesyncEstimator()
        self._release_s = cfg.release_delay_us / 1e6
        self._release_ns: int | None = None  # when this step's setpoint is to be sent (our clock, ns)
        self._planned_ns: int | None = None  # ... the instant its told delay assumes it goes (ns)
        self._delay_read_ns = 0  # when the step's delay was read (ns)
        self._prep_ns = 0.0  # smoothed time from then until the setpoint is ready to go (ns)
        self._frame_ns = 0.0  # ... and from then until it leaves (framed, at the socket; ns)
        self._retime_ns = 0.0  # smoothed time a retime takes, lateness read to send (ns)
        self._delay_usable = True  # whether the last measured delay was one a controller can use
        self._timesync_ns = round(cfg.timesync_interval_s * 1e9) if realtime else 0
        self._timesync_next_ns = 0
        self._held_ns = -HOLDING_NS  # when a setpoint was last held (our clock, ns)
        self._window: tuple[int, int, int] | None = None  # (start stamp, steps, skipped) of the rate window
        self._lat = LatencyHistogram(self._period_ns)  # bounded: a long flight does not grow memory
        self._records: list[tuple[int, ControllerRow]] = []
        self._imu_verdict = ACCEPTED  # what the last HIGHRES_IMU answered was judged (logged with it)

    def _use_loop_rate(self, rate_hz: float) -> None:
        """The link negotiated ``rate_hz`` (before arming): fly the controller designed for that period."""
        if rate_hz == self.cfg.loop_rate_hz:
            return
        if self._factory is None:
            self.abort(f"the autopilot streams at {rate_hz:g} Hz and no design for it was given (--rate-hz)")
            return
        self._ctrl = self._ctrl_design = self._factory(1.0 / rate_hz)
        # the slowest stepping tolerated is a share of the design's rate: it follows the rate flown
        slowest = self.cfg.effective_rate_min_hz * rate_hz / self.cfg.loop_rate_hz
        self.cfg = dataclasses.replace(self.cfg, loop_rate_hz=rate_hz, effective_rate_min_hz=slowest)
        cfg = self.cfg
        self._period_s = cfg.loop_period_s
        self._period_ns = round(cfg.loop_period_s * 1e9)
        self._late_us = self._step_late_us = cfg.late_sample_periods * cfg.loop_period_s * 1e6
        self._clock_imu.set_period(self._late_us)
        self._design_period_us = cfg.loop_period_s * 1e6
        self._stale_att_us = 10 * cfg.loop_period_s * 1e6 + 20_000
        self._lat = LatencyHistogram(self._period_ns)
        self._events.say("link", f"flying the controller designed for {rate_hz:g} Hz ({1e3 / rate_hz:g} ms)")

    def _use_output(self, choice: OutputChoice) -> None:
        """The link chose the output (before the proof of life): fly the design for it at this period."""
        output = OutputMode.ACTUATOR if choice.kind is SetpointKind.ACTUATOR else OutputMode.RATES
        make = self._output_factory
        if output is self.output or make is None:
            return
        self.output, self.kind = output, choice.kind
        self._factory = lambda period_s: make(output, period_s)
        self._ctrl = self._ctrl_design = make(output, self._period_s)
        self._last_sp = None

    # ------------------------------------------------------------------ public

    @property
    def phase(self) -> Phase:
        return self.sequence.phase

    @property
    def rejected(self) -> dict[str, int]:
        """Rejected inputs so far, per ``MESSAGE:reason``."""
        return self._events.rejected

    @property
    def touchdown(self) -> Touchdown | None:
        return self.sequence.touchdown

    def request_stop(self, why: str = "") -> None:
        """Land and disarm (or stop before arming); safe to call from a signal handler. ``why`` (e.g. the
        signal's name) goes into the outcome's text."""
        self.sequence.request_stop(why)

    def land_early(self, text: str) -> None:
        """Land and disarm now because of ``text``; the outcome is FAULT with it (the vehicle still lands)."""
        self.sequence.land_early(text)

    def abort(self, text: str) -> None:
        """Stop commanding at once (the autopilot's failsafe takes over); the outcome is FAULT, ``text``."""
        if self._outcome is None:
            self._events.say("error", text)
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
        """One iteration: wait ≤ ``timeout_s`` for a datagram, take everything queued behind it (the newest
        HIGHRES_IMU is answered, older ones conflated into it), tick, logs; False when done."""
        if self._outcome is not None:
            return False
        raw_t = self._raw
        try:
            if raw_t is not None:
                self._receive_datagrams(raw_t, timeout_s)
            else:
                rx = self._transport.receive(timeout_s)
                if rx is not None:
                    self._handle(rx)
        except LinkClosedError as exc:
            self.link.fail(LinkFault.LINK_CLOSED, str(exc))
        self.link.tick()
        self._timesync_tick()
        self._advance()
        self._flush_logs()
        return self._outcome is None

    def _timesync_tick(self, *, hold_left_ns: int | None = None) -> None:
        """A TIMESYNC request every ``timesync_interval_s`` (wall) once the autopilot is known. While
        setpoints are held it goes in a hold (``hold_left_ns``: how long the hold still has), not just after
        a setpoint: an autopilot still busy with a setpoint reads a request differently from one that waits
        for the next (this SITL 30–80 µs sooner), and the request leg is to tell when a setpoint arrives."""
        period = self._timesync_ns
        if period <= 0 or not self.link.connected or self.link.state is LinkState.DONE:
            return
        now = self._clock.monotonic_ns()
        if hold_left_ns is None:
            if now - self._held_ns < HOLDING_NS:
                return
        else:
            self._held_ns = now
            if hold_left_ns < HOLD_REQUEST_MIN_NS:
                return
        if now >= self._timesync_next_ns:
            self._timesync_next_ns = now + period
            ts1 = self.timesync.request(now)
            self.link.send_timesync(ts1)
            self.timesync.sent(ts1, self._wrote_ns(ts1))

    def _on_timesync(self, tc1_ns: int, ts1_ns: int, recv_mono_ns: int) -> None:
        a = self.timesync.answer(tc1_ns, ts1_ns, recv_mono_ns)
        est = self.timesync.estimate
        if a is None or est is None or self._log is None:
            return
        rec = {
            "rtt_ns": a.rtt_ns,
            "rtt_min_ns": est.rtt_ns,
            "offset_ns": est.offset_ns,
            "rate": est.rate,
            "realtime": self.timesync.realtime(),
            "leg_ns": a.leg_ns,
            "leg_fit_ns": est.arrival_ns(a.left_at_ns) - a.left_at_ns,
        }
        self._log.write(TIMESYNC, rec, publish_time_ns=tc1_ns)

    def _delay_s(self, t_us: int, recv_mono_ns: int) -> tuple[float | None, int]:
        """``AttitudeSample.delay_s`` for a sample stamped ``t_us`` received at ``recv_mono_ns``: when what we
        send now reaches the vehicle (TIMESYNC, ``arrival_ns``) − the sample's stamp, so its age at receipt,
        our hold so far and the link's way there; None unless the vehicle clock runs in real time, or beyond
        ``MAX_DELAY_S`` (no delay a controller can use). Also the hold so far, ns."""
        now = self._clock.monotonic_ns()
        hold_ns = now - recv_mono_ns
        self._release_ns = self._planned_ns = None
        self._delay_read_ns = now
        est = self.timesync.estimate
        if not self._realtime or est is None or not self.timesync.realtime():
            return None, hold_ns
        ready_ns = now + round(self._prep_ns)  # (the step still to compute)
        frame_ns = round(self._frame_ns)
        delay_s = max(0.0, est.arrival_ns(ready_ns + frame_ns) - t_us * 1000) / 1e9
        release_s = self._release_s
        self._planned_ns = ready_ns
        if delay_s + RELEASE_MARGIN_S < release_s:  # held, to arrive release_delay_us after the sample
            at_ns = round(est.send_ns(t_us * 1000 + release_s * 1e9)) - frame_ns
            if at_ns - recv_mono_ns <= RELEASE_MAX_PERIODS * self._period_ns:  # the next sample is not due
                self._release_ns = self._planned_ns = at_ns
                delay_s = release_s
        usable = delay_s <= MAX_DELAY_S  # (a clock that stepped, a lockstep SITL paced near real time)
        if usable != self._delay_usable:
            self._delay_usable = usable
            if usable:
                self._events.event("delay_usable", f"sample-to-effect delay {delay_s * 1e3:.1f} ms", t_us)
            else:
                self._events.event(
                    "delay_unusable",
                    f"sample-to-effect delay {delay_s:.3f} s is beyond MAX_DELAY_S = {MAX_DELAY_S:g} s: "
                    "the controller is told it is unknown until it is back within",
                    t_us,
                )
        return (delay_s if usable else None), hold_ns

    def _receive_datagrams(self, transport: DatagramTransport, timeout_s: float) -> None:
        """One datagram answered on its bytes (the fast path); when more wait behind it (up to ``DRAIN_MAX``),
        only the newest HIGHRES_IMU is answered, the older ones conflated into it."""
        first = transport.receive_raw(timeout_s, self._spin_s(transport))
        if first is None:
            return
        batch = [first]
        try:
            # (no read is tried when the socket said it had nothing more: a failed one costs µs on the path)
            while len(batch) < DRAIN_MAX and transport.backlog_since_mono_ns is not None:
                nxt = transport.receive_raw(0.0)
                if nxt is None:
                    break
                batch.append(nxt)
        finally:
            if len(batch) == 1:
                fast = self._peek_target(first, transport)
                if fast is None:
                    self._handle(transport.parse(first))
                else:
                    imu = self._answer_fast(fast, first.recv_mono_ns)  # the setpoint goes out first
                    self._handle_read(first, fast, self._imu_verdict, transport, imu)
            elif (newest := self._newest_fast(batch, transport)) is not None:
                self._handle_newest_first(batch, *newest, transport)
            else:
                self._handle_queued([transport.parse(r) for r in batch])

    def _spin_s(self, transport: DatagramTransport) -> float:
        """How long the next wait polls the socket before sleeping (``spin_wait_us``, s): none for
        ``SPIN_BACKOFF_NS`` after a spinning wait lost the core (another process wants it)."""
        if self._spin_ns <= 0:
            return 0.0
        now = self._clock.monotonic_ns()
        if transport.spins_preempted != self._spins_preempted:
            self._spins_preempted = transport.spins_preempted
            self._spin_after_ns = now + SPIN_BACKOFF_NS
        return 0.0 if now < self._spin_after_ns else self._spin_ns / 1e9

    def _newest_fast(
        self, batch: list[RawDatagram], transport: DatagramTransport
    ) -> tuple[int, FastDatagram] | None:
        """The index and fast reading of the newest datagram in ``batch`` that the fast path answers (see
        :meth:`_peek_target`), if no datagram after it can hold a HIGHRES_IMU; else None."""
        for i in range(len(batch) - 1, -1, -1):
            if (fast := self._peek_target(batch[i], transport)) is not None:
                return i, fast
            if may_hold_imu(batch[i].data):  # may hold a newer sample: parse them all
                return None
        return None

    def _handle_newest_first(
        self, batch: list[RawDatagram], newest: int, fast: FastDatagram, transport: DatagramTransport
    ) -> None:
        """A queue whose newest HIGHRES_IMU (in ``batch[newest]``) the fast path answers: the datagrams before
        it handled in order, those the fast path reads taken on their bytes (their sensor samples used, their
        HIGHRES_IMU conflated; their full parse, for the session and the logs, waits until the setpoint is
        out), then the newest answered, then the rest. Tick and sequence run after each datagram, as if read
        one per iteration; the logs are flushed once."""
        link = self.link
        deferred: list[tuple[RawDatagram, FastDatagram]] = []
        answered = False
        for raw in batch[:newest]:
            old = self._peek_target(raw, transport)
            if old is not None:
                self._use_samples(old.before, raw.recv_mono_ns)
                self._conflate_stamp(old.imu.time_us)
                deferred.append((raw, old))
            else:
                self._handle(transport.parse(raw), conflate=True)
            link.tick()
            self._advance()
            if self._outcome is not None:
                break
        else:
            imu = self._answer_fast(fast, batch[newest].recv_mono_ns)
            answered = True
        for raw, old in deferred:
            self._handle_read(raw, old, CONFLATED, transport)
        if not answered:  # the flight ended on the way: what is left is not acted on, as after any end
            return
        self._handle_read(batch[newest], fast, self._imu_verdict, transport, imu)
        for raw in batch[newest + 1 :]:
            link.tick()
            self._advance()
            if self._outcome is not None:
                return
            self._handle(transport.parse(raw))

    def _handle_queued(self, rxs: list[Received]) -> None:
        """Datagrams that queued up, handled in order as if read one per iteration (tick and sequence after
        each), except that a HIGHRES_IMU of the target with a newer one queued behind it is conflated into it
        (counted, logged with the verdict "conflated") instead of answered."""
        target, address = self.link.target, self.link.address
        last = -1
        for i, rx in enumerate(rxs):
            # (only the bound autopilot's samples count: a forged one from elsewhere must not skip a real one)
            if rx.address == address and any(is_imu_from(m, target) for m in rx.messages):
                last = i
        for i, rx in enumerate(rxs):
            self._handle(rx, conflate=i < last)
            if i == len(rxs) - 1 or self._outcome is not None:
                return
            self.link.tick()
            self._advance()
            if self._outcome is not None:
                return

    def _conflate_stamp(self, t_us: int) -> None:
        """Count the HIGHRES_IMU stamped ``t_us`` as conflated into a newer one (its log verdict is set
        apart)."""
        self._clock_imu.skip(t_us)
        self.conflated += 1
        self._skipped += 1
        n = self.conflated
        if n <= 5 or n % 100 == 0:
            self._events.event(
                "conflated", f"HIGHRES_IMU conflated into a newer one queued behind it ({n} so far)", t_us
            )

    def _handle_read(
        self,
        raw: RawDatagram,
        fast: FastDatagram,
        verdict: str,
        transport: DatagramTransport,
        checked: ImuSample | Reject | None = None,
    ) -> None:
        """The rest of the handling of a datagram whose HIGHRES_IMU the fast path answered or conflated
        (logged with ``verdict``; ``checked``: its sample as the answer checked it, None: not checked yet): a
        datagram it read whole goes to the session on its bytes, without pymavlink's parse (its samples are
        already used); any other is parsed for what follows the sample."""
        if not fast.whole:
            self._handle(transport.parse(raw), verdict, done=fast.done)
            return
        imu = fast.imu
        stamps = [s.time_us for s in fast.before if s.source is not SensorSource.ROTORS]
        if checked is None:
            checked = check_imu(imu.time_us, imu.rate_rad_s, imu.accel_m_s2)
        if not isinstance(checked, Reject):
            stamps.append(imu.time_us)
        self.link.handle_read(raw, stamps, imu.time_us, (ACCEPTED,) * len(fast.before) + (verdict,), fast.seq)

    def _handle(
        self, rx: Received, verdict: str | None = None, *, conflate: bool = False, done: int = 0
    ) -> None:
        """The session's and the application's handling of one parsed datagram. ``verdict``: its first
        ``done`` messages were dealt with on their bytes, the last of them a HIGHRES_IMU (answered or
        conflated: logged with ``verdict``), the sensor samples before it used (accepted); the application
        handles only the rest."""
        msgs = self.link.handle(rx)
        if verdict is not None:
            read = rx.messages[:done]
            for msg in read:
                set_verdict(msg, ACCEPTED)
            if read:
                set_verdict(read[-1], verdict)
            if len(rx.messages) == done:
                return
            seen = {id(m) for m in read}
            msgs = [m for m in msgs if id(m) not in seen]
        for msg in msgs:
            s = sense(msg, self.link.sim_time_us)
            if s is not None and conflate and s.source is SensorSource.IMU and self._outcome is None:
                self._conflate_stamp(s.time_us)
                set_verdict(msg, CONFLATED)
            elif s is not None:
                self._on_sensor(s, rx.recv_mono_ns)
                set_verdict(msg, self._imu_verdict if s.source is SensorSource.IMU else _verdict(s))
            elif (ts := timesync_answer(msg)) is not None:
                self._on_timesync(*ts, rx.recv_mono_ns)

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
            phases=tuple(self.sequence.phases),
            touchdown=self.sequence.touchdown,
            conflated=self.conflated,
        )

    # ------------------------------------------------------------------ samples

    def _on_sensor(self, s: Sensed, recv_mono_ns: int) -> None:
        sample = s.sample
        if s.source is SensorSource.IMU:
            assert isinstance(sample, ImuSample | Reject)
            self._answer_imu(s.time_us, sample, recv_mono_ns)
        elif isinstance(sample, Reject):
            self._events.reject(s.source.value, sample.value)
        elif isinstance(sample, AttitudeMeasurement):
            self._att = sample
        elif isinstance(sample, PositionMeasurement):
            self._pos = sample
        elif isinstance(sample, RotorMeasurement):
            self._rotor = sample

    def _peek_target(self, raw: RawDatagram, transport: DatagramTransport) -> FastDatagram | None:
        """The fast reading of ``raw`` (``fastpath.peek_datagram``: a HIGHRES_IMU of the bound autopilot and
        the sensor samples sent before it) if the fast path may answer it: from the autopilot's address, on
        a live unsigned link with a known dialect; else None (pymavlink decides)."""
        link = self.link
        target = link.target
        if target is None or link.dialect is None or link.state is LinkState.FAILED:
            return None
        if transport.signed:  # the fast path cannot verify signatures
            return None
        if raw.address != link.address:  # another source claiming the target's id: the session reports it
            return None
        return peek_datagram(raw.data, target)

    def _use_samples(self, samples: tuple[Sensed, ...], recv_mono_ns: int) -> None:
        for s in samples:
            self._on_sensor(s, recv_mono_ns)

    def _answer_fast(self, fast: FastDatagram, recv_mono_ns: int) -> ImuSample | Reject:
        """Use the sensor samples read before the HIGHRES_IMU, then answer it; returns it as checked."""
        self._use_samples(fast.before, recv_mono_ns)
        imu = fast.imu
        checked = check_imu(imu.time_us, imu.rate_rad_s, imu.accel_m_s2)
        self._answer_imu(imu.time_us, checked, recv_mono_ns)
        return checked

    def _answer_imu(self, t_us: int, imu: ImuSample | Reject, recv_mono_ns: int) -> None:
        if self._outcome is not None:  # the flight has ended: no more commands
            self._imu_verdict = "after_end"
            return
        step: ControlStep | None = None
        self._imu_verdict = ACCEPTED
        if isinstance(imu, Reject):
            self._imu_verdict = imu.value
            self._events.reject(SensorSource.IMU.value, imu.value)
            sp = self._repeat(t_us)
        else:
            clock = self._clock_imu
            last_us = clock.last_us
            stamp = clock.judge(t_us)
            self._log_outliers()
            if stamp is Stamp.WENT_BACK:
                self._imu_verdict = Stamp.OLD.value
                assert last_us is not None
                self._clock_went_back(last_us, t_us)
                return
            if stamp is not Stamp.STEP:
                self._imu_verdict = stamp.value
                sp = self._repeat(t_us)  # a resent or old sample, or an unconfirmed jump: answer, don't step
            else:
                prev_us = clock.stepped_from_us
                dt_us = None if prev_us is None else t_us - prev_us
                skipped, self._skipped = self._skipped + clock.held, 0  # (held behind an outlier: skipped)
                sp, step = self._control(imu, dt_us, recv_mono_ns, skipped)
                self._judge_rate(t_us, skipped)
        if self.link.state is LinkState.FAILED or self.link.target is None:
            return
        if step is not None and step.delay_s is not None:
            sp, step = self._on_time(sp, step)
        call = self._clock.monotonic_ns()
        try:
            self.link.send_setpoint(sp)
            self._frame_ns += SEND_LAG_WEIGHT * (self._wrote_ns(call) - call - self._frame_ns)
        except UnsafeSetpointError as exc:
            self.unsafe_setpoints += 1
            self._events.event("unsafe_setpoint", f"not sent: {exc}; sent neutral instead", t_us)
            thrust = 0.0 if self.phase is Phase.CONNECT else self.sequence.hover()
            sp = neutral_setpoint(self.kind, t_us, thrust)
            self.link.send_setpoint(sp)
            self._makeup.reset()
        lat = self._clock.monotonic_ns() - recv_mono_ns
        self._last_sp = sp
        self._lat.add(lat)
        if step is not None and self._log is not None:  # built after the send: off the latency path
            row = controller_row(
                step,
                mode=self.phase.value,
                altitude_m=self.sequence.altitude_m(self._pos),
                altitude_ref_m=self.sequence.alt_target_m,
                thrust_norm=sp.thrust_norm,
                latency_ns=lat,
                period_ns=self._period_ns,
            )
            self._records.append((t_us * 1000, row))
        if step is not None:
            self._ctrl.adapt()  # the controller's retune for this sample, once the setpoint is out

    def _wrote_ns(self, since_ns: int) -> int:
        """When the last datagram left for the socket (our clock, ns): ``since_ns`` unless the transport
        measured it since, within SEND_LAG_MAX_NS (a transport on another clock measures nothing here)."""
        t = self.link.transport
        if isinstance(t, UdpTransport) and since_ns <= t.wrote_mono_ns <= since_ns + SEND_LAG_MAX_NS:
            return t.wrote_mono_ns
        return since_ns

    def _on_time(self, sp: Setpoint, step: ControlStep) -> tuple[Setpoint, ControlStep]:
        """The setpoint held to its release instant, and remade (``Retimes``) when it goes later than its
        told delay assumes: the core was taken during the hold, or the step took longer than it does."""
        clock = self._clock
        ready = clock.monotonic_ns()
        self._prep_ns += SEND_LAG_WEIGHT * (min(ready - self._delay_read_ns, SEND_LAG_MAX_NS) - self._prep_ns)
        if self._release_ns is not None:
            self._timesync_tick(hold_left_ns=self._release_ns - ready)
            clock.sleep_until_ns(self._release_ns)
            self._release_ns = None
        planned, self._planned_ns = self._planned_ns, None
        if planned is None:
            return sp, step
        now = clock.monotonic_ns()
        late_ns = now - planned
        if late_ns <= RETIME_MIN_S * 1e9 or not isinstance(self._ctrl, Retimes):  # (isinstance: µs)
            return sp, step
        late_s = (late_ns + self._retime_ns) / 1e9  # (the retime's own time, as it usually takes)
        again = self._ctrl.retime(late_s)
        if again is None:
            return sp, step
        again = self._makeup.again(again, late_s)
        sp = Setpoint(self.kind, sp.time_usec, self._axes(again), sp.thrust_norm)
        told = step.delay_s
        step = dataclasses.replace(step, cmd=again, delay_s=None if told is None else told + late_s)
        took = clock.monotonic_ns() - now
        self._retime_ns += SEND_LAG_WEIGHT * (min(took, SEND_LAG_MAX_NS) - self._retime_ns)
        return sp, step

    def _log_outliers(self) -> None:
        """Log (and count) the stamps the vehicle clock found to be outliers."""
        clock = self._clock_imu
        for o in clock.outliers:
            self._events.reject(SensorSource.IMU.value, "future_time")
            self._events.event(
                "time_outlier",
                f"HIGHRES_IMU stamped {o.bad_us / 1e6:.6f} s ignored: the stream went on at "
                f"{o.at_us / 1e6:.6f} s",
                o.at_us,
                msg="HIGHRES_IMU",
                time_usec=o.bad_us,  # (logged as accepted when it came: the analysis drops it by this stamp)
            )
        clock.outliers.clear()

    def _clock_went_back(self, last_us: int, t_us: int) -> None:
        text = (
            f"vehicle time went back from {last_us / 1e6:.3f} s to {t_us / 1e6:.3f} s "
            f"({self.cfg.clock_back_samples} samples): autopilot restarted or clock fault; stopped commanding"
        )
        self._events.say("error", text)
        self.link.stop()
        self._finish(Outcome.FAULT, text)

    def _repeat(self, t_us: int) -> Setpoint:
        last = self._last_sp
        if last is None:
            return neutral_setpoint(self.kind, t_us)
        return Setpoint(last.kind, t_us, last.axes, last.thrust_norm)

    def _reset_ctrl(self) -> None:
        self._ctrl.reset()
        self._makeup.reset()

    def _rotor_speed(self, t_us: int) -> float | None:
        """The measured mean rotor speed (rad/s), None when unknown or older than ``rotor_stale_s``."""
        r = self._rotor
        if r is None or t_us - r.received_us > self._rotor_stale_us:
            return None
        return r.mean_rotor_speed_rad_s

    def _judge_rate(self, t_us: int, skipped: int) -> None:
        """FALLING_BEHIND once, over ``effective_rate_window_s`` of vehicle time, the controller was stepped
        fewer than ``effective_rate_min_hz`` times a second while samples were skipped: this companion cannot
        keep up with the stream even answering only the newest sample."""
        w = self._window
        if w is None:
            self._window = (t_us, 0, 0)
            return
        start, steps, skips = w[0], w[1] + 1, w[2] + skipped
        span_us = t_us - start
        if span_us < self._window_us:
            self._window = (start, steps, skips)
            return
        self._window = (t_us, 0, 0)
        rate = steps / (span_us / 1e6)
        cfg = self.cfg
        if skips and rate < cfg.effective_rate_min_hz and self.link.state is not LinkState.FAILED:
            self.link.fail(
                LinkFault.FALLING_BEHIND,
                f"falling behind: {rate:.0f} controller steps/s over {span_us / 1e6:.1f} s with {skips} "
                f"HIGHRES_IMU samples skipped, below effective_rate_min_hz = {cfg.effective_rate_min_hz:g} — "
                f"this companion is slower than the {cfg.loop_rate_hz:g} Hz stream (lower the loop rate, the "
                "logging or the machine's load); stopped commanding",
            )

    def _control(
        self, imu: ImuSample, dt_us: int | None, recv_mono_ns: int, skipped: int = 0
    ) -> tuple[Setpoint, ControlStep | None]:
        t_us = imu.time_us
        att = self._att
        seq = self.sequence
        flying = seq.flying
        if not flying or att is None or t_us - att.time_us > self._stale_att_us:
            if flying:
                self._events.event("stale_attitude", "no valid ATTITUDE: zero torque, hover thrust", t_us)
            self._reset_ctrl()
            self._hold.reset()
            thrust = seq.hover() if flying else 0.0
            return neutral_setpoint(self.kind, t_us, thrust), None
        if self._outside_envelope(att):
            self._makeup.reset()
            return neutral_setpoint(self.kind, t_us, seq.hover()), None
        if dt_us is not None:
            self._watch_rate(dt_us // (skipped + 1), t_us)  # the stream's interval, not ours
        # a gap of conflated samples is stepped over (up to late_sample_periods per sample it held)
        late_us = self._step_late_us * (skipped + 1)
        if dt_us is None or dt_us > late_us:
            if dt_us is not None:
                self.late_samples += 1
                self._events.event(
                    "late_sample", f"no sample for {dt_us / 1000:.1f} ms: controller reset", t_us
                )
            self._reset_ctrl()
            dt_s = self._period_s
        else:
            dt_s = dt_us / 1e6
        ref = seq.references(t_us, dt_s, att, self._pos)
        e = (
            att.euler_rad[0] - ref.roll_rad,
            att.euler_rad[1] - ref.pitch_rad,
            wrap_pi(att.euler_rad[2] - ref.yaw_rad),
        )
        rotor = self._rotor_speed(t_us)
        delay_s, hold_ns = self._delay_s(t_us, recv_mono_ns)
        makeup = self._makeup
        sample = AttitudeSample(t_us / 1e6, dt_s, e, imu.rate_rad_s, rotor, delay_s, makeup.held_share)
        # when it takes effect (vehicle clock): its told delay after its sample, else a fixed one
        effect_s = sample.t_s + (delay_s or 0.0)
        period = self._period_s
        if dt_s < 1.5 * period or (makeup.active and dt_s < (RETURN_GAP_MAX_PERIODS + 0.5) * period):
            # on time, or the vehicle held the last setpoint through the periods between: stepped one at a
            # time, what they meant is known and the hold is returned
            cmd, between = step_over_hold(self._ctrl, sample, period)
            cmd = makeup.apply(cmd, period, effect_s, between)
        else:  # a long gap, or frequent ones: stepped as cheaply as the controller can (at most 3 periods a
            # step), for a companion that fell behind must not do more work the more it skipped
            cmd = step_over_hold(self._ctrl, sample, period, HELD_CHUNK_PERIODS)[0]
            makeup.skip(effect_s, period)
        if makeup.active is not self._makeup_active:
            self._makeup_active = makeup.active
            text = (
                "holds are rare again: what they give the body is returned"
                if makeup.active
                else f"{makeup.held_share:.1%} of the time in holds: what they give the body is not returned"
            )
            self._events.event("hold_return", text, t_us)
        self.steps += 1
        self._note_harmonic(cmd, t_us)
        sp = Setpoint(self.kind, t_us, self._axes(cmd), ref.thrust_norm)
        step = ControlStep(t_us, dt_s, e, imu, cmd, ref, rotor, skipped, hold_ns, delay_s, makeup.last_nm)
        return sp, step

    def _note_harmonic(self, cmd: AttitudeCommand, t_us: int) -> None:
        """Log each change of the cancellation supervisor's verdict (``harmonic_reason``) as an event."""
        code = cmd.internals.get("harmonic_reason")
        if code is None or code == self._harmonic_reason:
            return
        self._harmonic_reason = code
        text = REASONS.get(int(code), f"reason {code:g}")
        self._events.event("harmonic", text, t_us, reason=int(code))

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
        say = self._events.say
        if self._rate is StreamRate.OK:
            if self._slow_run < RATE_SAMPLES or dt_us > self._far_us:
                return
            say("warning", f"HIGHRES_IMU arrives at {got:.0f} Hz, the design needs {want:g} Hz: re-requested")
            self.link.request_stream(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, want)
            self._rate = StreamRate.REQUESTED
            ctrl = None
            if self._factory is not None:
                try:
                    ctrl = self._factory(dt_us / 1e6)
                except Exception as exc:  # no design at this rate: land
                    self._events.event("design_failed", f"no design for {got:.0f} Hz: {exc}", t_us)
            if ctrl is None:
                self.land_early(f"HIGHRES_IMU at {got:.0f} Hz (design {want:g} Hz)")
                return
            self._ctrl = ctrl
            self._reset_ctrl()
            self._period_s = dt_us / 1e6
            self._step_late_us = self.cfg.late_sample_periods * dt_us
            self._rate = StreamRate.ADAPTED
            say("warning", f"flying on a design for {got:.0f} Hz until HIGHRES_IMU is back at {want:g} Hz")
        elif self._fast_run >= RATE_SAMPLES:
            say("link", f"HIGHRES_IMU back at {got:.0f} Hz")
            if self._rate is StreamRate.ADAPTED:
                self._ctrl = self._ctrl_design
                self._reset_ctrl()
                self._period_s = self.cfg.loop_period_s
                self._step_late_us = self._late_us
            self._rate = StreamRate.OK

    def _outside_envelope(self, att: AttitudeMeasurement) -> bool:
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
        self._events.say("lost_control", text)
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

    # ------------------------------------------------------------------ sequence and outcome

    def _advance(self) -> None:
        if self.link.state is LinkState.FAILED:
            self._on_link_failed()
            return
        self.sequence.advance(self._clock_imu.last_us or 0, self._att, self._pos)

    def _on_link_failed(self) -> None:
        link = self.link
        fault = link.fault
        if (
            fault in (LinkFault.HEARTBEAT_LOST, LinkFault.FALLING_BEHIND)
            and self._last_sp is not None
            and link.target is not None
        ):
            # neutral setpoint (zero torque/rate, hover thrust if flying), then stop: the failsafe takes over
            thrust = self.sequence.hover() if self.sequence.flying else 0.0
            link.send_last_setpoint(neutral_setpoint(self.kind, self._last_sp.time_usec, thrust))
        outcome = Outcome.NO_AUTOPILOT if fault is LinkFault.NO_AUTOPILOT else Outcome.FAULT
        self._finish(outcome, link.fault_text)

    def _finish(self, outcome: Outcome, text: str) -> None:
        if self._outcome is None:
            self._outcome = outcome
            self._done_text = text
            self._events.event("outcome", f"{outcome.value}: {text}", self._clock_imu.last_us or 0)
            if self._log is not None:
                self._log.record_outcome(
                    outcome.value,
                    text,
                    exit_code=self.result().exit_code,
                    phase=self.phase.value,
                    sim_time_s=self.link.sim_time_us / 1e6,
                )

    def _flush_logs(self) -> None:
        self.link.flush_log()
        if self._log is not None:
            for t_ns, row in self._records:
                self._log.write_built(CONTROLLER, controller_payload, row, publish_time_ns=t_ns)
            self._log.hand_over()  # to the writer process, if the log has one
        self._records.clear()


def _verdict(s: Sensed) -> str:
    """The logged verdict of a sensor message other than HIGHRES_IMU."""
    return s.sample.value if isinstance(s.sample, Reject) else ACCEPTED
