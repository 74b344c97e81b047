"""The network loop: real-time pacing or lockstep, message dispatch, truth and stats logging.

Two links, like PX4 SITL: the ground-station link (``link``, index 0) and, optionally, the offboard-API link
(``api_link``, index 1), each its own socket, remote address and stream rates. Replies go back on the link a
message came in on; queued messages (STATUSTEXT, HEARTBEAT on a change) go out on both; streams go where
``Autopilot.routes`` says. Each link answers the address its last accepted message came from (a rejected one,
or with signing an unsigned or forged one, never moves it).

Lockstep:

1. Frozen start: simulated time stays at 0 until the first valid setpoint arrives from a peer. Meanwhile
   HEARTBEAT goes out at 1 Hz (wall), commands are answered, and each active stream's t = 0 sample is resent
   every 100 ms (wall) from a cache (no new RNG draws).
2. Gating: after sending HIGHRES_IMU stamped t, the plant does not step past t until the setpoint stamped t
   (SET_ACTUATOR_CONTROL_TARGET.time_usec = t, or SET_ATTITUDE_TARGET.time_boot_ms = t // 1000) arrives, or
   the lockstep timeout (wall) passes. What the peer sent before that setpoint is processed at t; what it sent
   after it (in the same datagram or in later ones already waiting) is held and processed at the next gate,
   so where a command lands in simulated time depends on the order the peer sent things in, not on how fast
   the two processes ran. The same holds for the setpoint that ends the frozen start.
3. After a timeout the plant paces in real time until the peer answers within the timeout again: a setpoint
   stamped with a HIGHRES_IMU time at most the lockstep timeout older than the latest one (simulated time,
   which runs at the wall clock's rate meanwhile). Then gating resumes from the next HIGHRES_IMU. (A peer
   behind a link whose round trip exceeds one period never answers the latest sample while the plant paces;
   it still keeps lockstep when gated.)

Real time: physics is paced by the monotonic clock in batches of ``realtime_batch_us``, and woken early by
input. A sample goes out at the end of the batch that measured it: with batches of two physics periods it
leaves up to a period late, much as an autopilot's telemetry thread runs on a clock of its own. Input is
handled when it arrives: the plant is first stepped up to the wall clock, and the vehicle clock at arrival
(``Autopilot.arrival_ns``, between two ticks) is when an actuator setpoint takes effect and what TIMESYNC
answers. All message time fields are simulated time in both modes.
"""

from __future__ import annotations

import enum
import select
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

from asd_mav.mav import mavlink
from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.mavlink import log_mavlink
from asd_mav.mcaplog.topics import SITL_APPLIED
from asd_mav.mcaplog.writer import SessionLog
from asd_mav.timebase import Clock, SystemClock
from sitl_plant.autopilot.autopilot import API_LINK, GCS_LINK, MSG_HEARTBEAT, MSG_HIGHRES_IMU, SetpointStamp
from sitl_plant.autopilot.modes import RejectReason
from sitl_plant.link.udp import Datagram, UdpLink
from sitl_plant.session import Simulation

#: a kernel receipt time older than this (or in the future) is not believed: the wall clock stepped
ARRIVAL_MAX_AGE_NS = 100_000_000


class Pacing(enum.Enum):
    """How simulated time advances."""

    REALTIME = "realtime"
    LOCKSTEP = "lockstep"


@dataclass(frozen=True, slots=True)
class RunnerOptions:
    """Loop settings (wall-clock durations in s, simulated in µs where named so)."""

    pacing: Pacing = Pacing.REALTIME
    lockstep_timeout_s: float = 0.1
    duration_s: float | None = None  # stop after this much simulated time
    realtime_batch_us: int = 1000
    frozen_resend_s: float = 0.1
    frozen_heartbeat_s: float = 1.0
    max_lag_s: float = 0.1  # real time: fall further behind than this and the clock is re-anchored
    truth_log_hz: float = 1000.0
    stats_hz: float = 1.0


@dataclass(slots=True)
class RunnerStats:
    """Counters of one run."""

    lockstep_timeouts: int = 0
    lockstep_resumes: int = 0
    realtime_overruns: int = 0
    gate_waits: int = 0
    extra: dict[str, int] = field(default_factory=dict)


class Runner:
    """Drives one ``Simulation`` over one ``UdpLink``; ``stop()`` (e.g. from a signal handler) ends it."""

    def __init__(
        self,
        sim: Simulation,
        link: UdpLink,
        options: RunnerOptions,
        log: SessionLog | None = None,
        clock: Clock | None = None,
        api_link: UdpLink | None = None,
    ) -> None:
        self.sim = sim
        self.link = link
        self.links: tuple[UdpLink, ...] = (link,) if api_link is None else (link, api_link)
        if api_link is not None:
            sim.autopilot.open_api_link()
        sim.autopilot.act.record_applied = log is not None
        #: the link whose HIGHRES_IMU samples the lockstep gate waits on: the one setpoints last came from
        self._sp_link = GCS_LINK
        self.opt = options
        self.log = log
        if log is not None:
            log.use_vehicle_clock(lambda: sim.plant.t_ns)  # log time = simulated time
        self.clock: Clock = clock or SystemClock()
        self.stats = RunnerStats()
        self._stop = False
        plant = sim.plant
        self._dt_us = plant.dt_us
        self._truth_every = max(1, round(sim.cfg.sim.physics_hz / options.truth_log_hz))
        self._stats_every = max(1, round(sim.cfg.sim.physics_hz / options.stats_hz))
        self._end_steps = (
            None if options.duration_s is None else round(options.duration_s * 1e6 / plant.dt_us)
        )
        self._last_imu_us: int | None = None
        self._imu_sent = False
        self._released = False
        self._gated = True  # lockstep: False while pacing in real time after a timeout
        self._resume_us = round(options.lockstep_timeout_s * 1e6)
        self._got_setpoint = False
        self._anchor_mono_ns = 0
        self._anchor_sim_us = 0
        self._last_truth: tuple[int, bool, object] | None = None
        #: lockstep: (link, input) received after the setpoint that let the plant step, for the next gate
        self._held: deque[tuple[int, Datagram]] = deque()
        self._frozen_start = True

    def stop(self) -> None:
        self._stop = True

    @property
    def finished(self) -> bool:
        return self._stop or self._duration_done()

    def _duration_done(self) -> bool:
        return self._end_steps is not None and self.sim.plant.steps >= self._end_steps

    # ------------------------------------------------------------------ message plumbing

    def _send(self, msg: mavlink.MAVLink_message, link: int = GCS_LINK) -> None:
        """A reply on ``link`` (the one its request came in on)."""
        self.links[link].send(msg)
        if self.log is not None:
            log_mavlink(self.log, "out", msg)
        if link == self._sp_link and msg.get_msgId() == MSG_HIGHRES_IMU:
            self._last_imu_us = msg.time_usec
            self._imu_sent = True

    def _send_all(self, msgs: list[mavlink.MAVLink_message], routes: list[int] | None = None) -> None:
        """Messages of one instant go out together, bundled into one datagram per link where they fit;
        ``routes`` (``Autopilot.routes``) says which links each goes to (None: all)."""
        if not msgs:
            return
        for i, link in enumerate(self.links):
            bit = 1 << i
            mine = msgs if routes is None else [m for m, r in zip(msgs, routes, strict=True) if r & bit]
            if not mine:
                continue
            if len(mine) == 1:
                link.send(mine[0])
            else:
                link.send_many(mine)
            if i == self._sp_link:
                for m in mine:
                    if m.get_msgId() == MSG_HIGHRES_IMU:
                        self._last_imu_us = m.time_usec
                        self._imu_sent = True
        if self.log is not None:
            for m in msgs:
                log_mavlink(self.log, "out", m)

    def _send_due(self) -> None:
        ap = self.sim.autopilot
        msgs = ap.due()
        self._send_all(msgs, ap.routes)

    def _drain(self, *, hold: bool = False, read: bool = True) -> None:
        """Act on held input and then on everything waiting (``read``); notes valid setpoints and whether one
        covers the last IMU. ``hold``: stop at the setpoint that lets the plant step and keep the rest."""
        ap = self.sim.autopilot
        self._take(self._receive() if read else (), hold=hold)
        if ap.events:
            self._flush_events()
        self._send_due()

    def _receive(self) -> list[tuple[int, Datagram]]:
        """Every datagram waiting on every link, with its link's index."""
        out = [(GCS_LINK, dg) for dg in self.link.receive()]
        if len(self.links) > 1:
            out += [(API_LINK, dg) for dg in self.links[API_LINK].receive()]
        return out

    def _wait(self, timeout_s: float) -> bool:
        """Block until a datagram is readable on any link or ``timeout_s`` passes."""
        if len(self.links) == 1:
            return self.link.wait(timeout_s)
        r, _, _ = select.select(list(self.links), [], [], max(0.0, timeout_s))
        return bool(r)

    def _gate_open(self) -> bool:
        """Lockstep: the setpoint the plant waits for was handled (at the frozen start: the first one)."""
        return self._got_setpoint if self._frozen_start else self._released

    def _take(self, datagrams: Iterable[tuple[int, Datagram]], *, hold: bool) -> None:
        """Dispatch held datagrams, then ``datagrams``, in order; with ``hold``, what follows the message that
        opens the gate stays held for the next gate."""
        self._held.extend(datagrams)
        while self._held:
            if hold and self._gate_open():
                return
            index, dg = self._held.popleft()
            rest = self._dispatch(dg, hold=hold, link=index)
            if rest is not None:
                self._held.appendleft((index, rest))
                return

    def _dispatch(self, dg: Datagram, *, hold: bool = False, link: int = GCS_LINK) -> Datagram | None:
        """Act on one datagram from ``link``; with ``hold``, stop after the message that opens the gate and
        return the rest (None when all was handled)."""
        ap = self.sim.autopilot
        for reason in dg.malformed:
            for r in ap.reject(RejectReason.MALFORMED, reason).replies:
                self._send(r, link)
        for mid in dg.unknown_ids:
            for r in ap.reject(RejectReason.UNKNOWN_MESSAGE, f"id {mid}").replies:
                self._send(r, link)
        msgs = dg.messages
        for i, msg in enumerate(msgs):
            if self.log is not None:
                log_mavlink(self.log, "in", msg)
            res = ap.handle(msg, link)
            if not res.rejected:
                self.links[link].remote = dg.sender
            for r in res.replies:
                self._send(r, link)
            if res.setpoint is not None:
                self._on_setpoint(res.setpoint, link)
                if hold and i + 1 < len(msgs) and self._gate_open():
                    return replace(dg, messages=msgs[i + 1 :], malformed=(), unknown_ids=())
        if ap.act.applied:
            self._write_applied()
        return None

    def _write_applied(self) -> None:
        """``/sitl/applied``: each setpoint that took effect, the sample it answered and when (simulated)."""
        act = self.sim.autopilot.act
        if self.log is not None:
            for a in act.applied:
                self.log.write(
                    SITL_APPLIED,
                    {
                        "kind": a.kind.value,
                        "answers_us": a.answers_us,
                        "applied_us": a.applied_us,
                        "delay_us": a.applied_us - a.answers_us,
                    },
                    publish_time_ns=a.applied_us * 1000,
                )
        act.applied.clear()

    def _on_setpoint(self, stamp: SetpointStamp, link: int) -> None:
        self._sp_link = link
        self._got_setpoint = True
        last = self._last_imu_us
        if last is None:
            return
        if stamp.covers(last) or (
            not self._gated and last - self._resume_us < stamp.time_us + stamp.resolution_us <= last
        ):
            self._released = True

    def _flush_events(self) -> None:
        ap = self.sim.autopilot
        if self.log is not None:
            for e in ap.events:
                self.log.event(e.kind, e.text, publish_time_ns=e.t_us * 1000, **e.fields)
        ap.events.clear()

    def _write_stats(self) -> None:
        if self.log is None:
            return
        ap = self.sim.autopilot
        c = self.link.counters
        api = self.links[API_LINK].counters if len(self.links) > 1 else None
        self.log.write(
            T.SITL_STATS,
            {
                "t_ns": self.sim.plant.t_ns,
                "rejected": {r.value: n for r, n in ap.rejects.items()},
                "rejected_total": sum(ap.rejects.values()),
                "unhandled": ap.unhandled,
                "lockstep_timeouts": self.stats.lockstep_timeouts,
                "lockstep_resumes": self.stats.lockstep_resumes,
                "realtime_overruns": self.stats.realtime_overruns,
                "steps": self.sim.plant.steps,
                "datagrams_in": c.datagrams_in,
                "messages_in": c.messages_in,
                "messages_out": c.messages_out,
                "send_errors": c.send_errors,
                **(
                    {}
                    if api is None
                    else {
                        "api_datagrams_in": api.datagrams_in,
                        "api_messages_in": api.messages_in,
                        "api_messages_out": api.messages_out,
                        "api_send_errors": api.send_errors,
                    }
                ),
            },
            publish_time_ns=self.sim.plant.t_ns,
        )

    # ------------------------------------------------------------------ stepping

    def _advance(self, max_steps: int) -> int:
        """Up to ``max_steps`` physics periods (batched where nothing happens); sends what falls due."""
        sim = self.sim
        plant = sim.plant
        steps = plant.steps
        if self._end_steps is not None:
            max_steps = min(max_steps, self._end_steps - steps)
        if self.log is not None:
            max_steps = min(
                max_steps,
                self._truth_every - steps % self._truth_every,
                self._stats_every - steps % self._stats_every,
            )
        msgs, n = sim.advance(max(1, max_steps))
        if msgs:
            self._send_all(msgs, sim.autopilot.routes)
        if sim.autopilot.act.applied:
            self._write_applied()
        if sim.autopilot.events:
            self._flush_events()
        if self.log is not None:
            steps = plant.steps
            if steps % self._truth_every == 0:
                self._write_truth()
            if steps % self._stats_every == 0:
                self._write_stats()
        return n

    def _anchor(self) -> None:
        self._anchor_mono_ns = self.clock.monotonic_ns()
        self._anchor_sim_us = self.sim.plant.t_us

    def _paced_batch(self) -> None:
        """Real time: step up to the wall clock, then sleep (woken early by input) until the next batch. In
        true real time input is handled at the instant it arrived (:meth:`_input_at_arrival`)."""
        realtime = self.opt.pacing is Pacing.REALTIME
        if realtime and self._wait(0.0):
            self._input_at_arrival()  # what came while we were busy, before the plant steps past it
        self._step_to_wall()
        plant = self.sim.plant
        next_us = plant.t_us + self.opt.realtime_batch_us
        wake_ns = self._anchor_mono_ns + (next_us - self._anchor_sim_us) * 1000
        timeout = (wake_ns - self.clock.monotonic_ns()) / 1e9
        if self._wait(timeout):
            if realtime:
                self._input_at_arrival()
            else:
                self._drain()

    def _input_at_arrival(self) -> None:
        """Every datagram waiting, each at the vehicle clock it arrived at (the kernel's receipt time, else
        now): the plant steps whole periods up to it, and ``Autopilot.arrival_ns`` says where in the period
        that follows it is (an actuator setpoint takes effect there; TIMESYNC answers with it)."""
        ap, plant = self.sim.autopilot, self.sim.plant
        now_mono = self.clock.monotonic_ns()
        wall_minus_mono = self.clock.wall_ns() - now_mono
        dt = self._dt_us
        try:
            for item in self._receive():
                mono = now_mono
                stamp = item[1].arrived_wall_ns
                if stamp is not None and now_mono - ARRIVAL_MAX_AGE_NS <= stamp - wall_minus_mono <= now_mono:
                    mono = stamp - wall_minus_mono
                at_ns = self._anchor_sim_us * 1000 + mono - self._anchor_mono_ns
                while (plant.t_us + dt) * 1000 <= at_ns and not self.finished:
                    self._advance((at_ns // 1000 - plant.t_us) // dt)
                ap.arrival_ns = max(at_ns, plant.t_ns)
                self._take((item,), hold=False)
        finally:
            ap.arrival_ns = None
        if ap.events:
            self._flush_events()
        self._send_due()

    def _step_to_wall(self) -> None:
        """Step whole physics periods up to the wall clock (re-anchored after a lag beyond ``max_lag_s``)."""
        plant = self.sim.plant
        now = self.clock.monotonic_ns()
        target_us = self._anchor_sim_us + (now - self._anchor_mono_ns) // 1000
        if target_us - plant.t_us > self.opt.max_lag_s * 1e6:
            self.stats.realtime_overruns += 1
            self._anchor_sim_us = plant.t_us
            self._anchor_mono_ns = now
            target_us = plant.t_us
        dt = self._dt_us
        while plant.t_us + dt <= target_us and not self.finished:
            self._advance((target_us - plant.t_us) // dt)

    # ------------------------------------------------------------------ modes

    def run(self) -> RunnerStats:
        """Run until ``stop()`` or the duration; returns the counters."""
        self._write_truth()
        try:
            if self.opt.pacing is Pacing.LOCKSTEP:
                self._run_lockstep()
            else:
                self._anchor()  # first: what answers our first messages arrives after the clock's origin
                self._send_due()
                while not self.finished:
                    self._paced_batch()
        finally:
            self._flush_events()
            # A disarm or mode change handled after the last periodic record must still be in the log.
            last = self._last_truth
            ap = self.sim.autopilot
            if last is None or last != (self.sim.plant.t_ns, ap.armed, ap.mode):
                self._write_truth()
            self._write_stats()
        return self.stats

    def _write_truth(self) -> None:
        if self.log is None:
            return
        ap = self.sim.autopilot
        self._last_truth = (self.sim.plant.t_ns, ap.armed, ap.mode)
        self.log.write(T.SITL_TRUTH, self.sim.truth(), publish_time_ns=self.sim.plant.t_ns)

    def _frozen(self) -> None:
        """Lockstep start: t = 0 until the first valid setpoint."""
        ap = self.sim.autopilot
        cache: dict[int, tuple[mavlink.MAVLink_message, int]] = {}

        def send_and_cache(msgs: list[mavlink.MAVLink_message], routes: list[int]) -> None:
            for m, r in zip(msgs, routes, strict=True):
                self._send_all([m], [r])
                mid = m.get_msgId()
                streaming = any(mid in ap.stream_intervals_us(i) for i in range(len(self.links)))
                if mid != MSG_HEARTBEAT and streaming:
                    cache[mid] = (m, r)

        send_and_cache(ap.due(), ap.routes)
        now = self.clock.monotonic_ns()
        next_resend = now + int(self.opt.frozen_resend_s * 1e9)
        next_hb = now + int(self.opt.frozen_heartbeat_s * 1e9)
        next_stats = now + 1_000_000_000
        while not self._stop and not self._got_setpoint:
            now = self.clock.monotonic_ns()
            if self._wait((min(next_resend, next_hb) - now) / 1e9):
                self._take(self._receive(), hold=True)
                if ap.events:
                    self._flush_events()
                send_and_cache(ap.due(), ap.routes)
            now = self.clock.monotonic_ns()
            if now >= next_resend and not self._got_setpoint:
                active = set().union(*(ap.stream_intervals_us(i) for i in range(len(self.links))))
                again = [mr for mid, mr in cache.items() if mid in active]
                self._send_all([m for m, _ in again], [r for _, r in again])
                next_resend = now + int(self.opt.frozen_resend_s * 1e9)
            if now >= next_hb:
                self._send_all([ap.heartbeat()])
                next_hb = now + int(self.opt.frozen_heartbeat_s * 1e9)
            if now >= next_stats:
                self._write_stats()
                next_stats = now + 1_000_000_000
        self._frozen_start = False

    def _wait_gate(self) -> bool:
        """Wait (wall) for the setpoint answering the last HIGHRES_IMU; False on timeout or stop."""
        self.stats.gate_waits += 1
        if self._held:  # what arrived after the last gate's setpoint comes first
            self._drain(hold=True, read=False)
        deadline = self.clock.monotonic_ns() + int(self.opt.lockstep_timeout_s * 1e9)
        while not self._released and not self._stop:
            remaining = (deadline - self.clock.monotonic_ns()) / 1e9
            if remaining <= 0.0:
                return False
            if self._wait(min(remaining, 0.1)):  # ≤ 0.1 s at a time so stop() is seen promptly
                self._drain(hold=True)
        return self._released

    def _run_lockstep(self) -> None:
        """Gated stepping (module docstring). A stop ends the run at a gate: from then on each gate reads
        what is already waiting without waiting for more, and the run ends at the first gate that input
        does not open (within 1 s simulated). The last simulated instant then depends on what the peer sent
        before the signal, not on when the signal came or where the plant was between two gates."""
        self._frozen()
        self._gated = True
        max_steps_without_imu = self.sim.cfg.sim.physics_hz  # 1 s simulated
        stop_gates_left = max_steps_without_imu
        while not self._duration_done():
            if self._stop and not self._gated:
                break
            if self._gated:
                if self._last_imu_us is not None and not self._released and self._stop:
                    self._drain(hold=True)
                    stop_gates_left -= 1
                    if not self._released or stop_gates_left < 0:
                        break
                if self._last_imu_us is not None and not self._released and not self._wait_gate():
                    if self._stop:
                        continue
                    self.stats.lockstep_timeouts += 1
                    self._gated = False
                    self._anchor()
                    continue
                if MSG_HIGHRES_IMU not in self.sim.autopilot.stream_intervals_us(self._sp_link):
                    self._gated = False  # the peer turned HIGHRES_IMU off: nothing to key on
                    self._anchor()
                    continue
                # released: step until the next HIGHRES_IMU goes out
                self._released = False
                self._imu_sent = False
                n = 0
                while not self._imu_sent and not self._duration_done() and n < max_steps_without_imu:
                    n += self._advance(max_steps_without_imu - n)
                if not self._imu_sent:
                    self._gated = False  # nothing to key on: real time until a sample is answered
                    self._anchor()
                # else: whatever is already waiting is read by the gate's wait, before any further step
            else:
                self._released = False
                self._paced_batch()
                if self._released:  # answered within the timeout: gate again from the next HIGHRES_IMU
                    self.stats.lockstep_resumes += 1
                    self._gated = True
