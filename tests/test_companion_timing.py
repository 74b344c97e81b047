"""TIMESYNC and the delay estimate, rotor-speed staleness: the estimator on its own, and the companion loop
against a scripted autopilot over real loopback UDP that answers TIMESYNC as PX4 does (tc1 = its clock, ns
since boot; ts1 echoed), on a manual wall clock."""

from __future__ import annotations

import dataclasses
import itertools
import math
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from test_companion_faults import Rig

from asd_mav.companion.app import Companion, Phase
from asd_mav.companion.setup import make_plan
from asd_mav.link.timesync import RATE_TOLERANCE, TimesyncEstimator, timesync_answer
from asd_mav.mav import mavlink
from asd_mav.mcaplog.reader import load_topics
from asd_mav.mcaplog.topics import CONTROLLER, TIMESYNC


def test_the_shortest_round_trip_gives_the_offset_and_queueing_does_not_bias_it() -> None:
    """Exchanges every 0.2 s over a 0.4 ms link each way plus one-sided queueing (seeded, mean 0.5 ms each
    way): the round trip is the shortest of the window, the offset is off by at most half that exchange's
    asymmetry (≤ half its queueing), a far smaller error than the mean queueing, the rate 1 (real time)."""
    rng = np.random.default_rng(11)
    offset_ns = 7_654_321_000  # vehicle clock − ours
    est = TimesyncEstimator(window=25)
    t = 1_000_000_000
    rtts = []
    for _ in range(40):
        up = 400_000 + int(rng.exponential(500_000))
        down = 400_000 + int(rng.exponential(500_000))
        ts1 = est.request(t)
        assert est.answer(t + up + offset_ns, ts1, t + up + down) is not None
        rtts.append(up + down)
        t += 200_000_000
    e = est.estimate
    assert e is not None and est.realtime() and e.answers == 25
    assert e.rtt_ns == min(rtts[-25:])
    queueing_ns = e.rtt_ns - 800_000
    assert abs(e.offset_ns - offset_ns) <= queueing_ns / 2 + 1
    assert abs(e.offset_ns - offset_ns) < 250_000  # the mean queueing each way is 500 µs
    assert e.rate == pytest.approx(1.0, abs=1e-3)
    assert e.one_way_s == pytest.approx(e.rtt_ns / 2e9, rel=1e-12)


def test_the_request_leg_says_when_a_message_sent_now_arrives_whatever_the_way_back() -> None:
    """The vehicle stamps tc1 when our request arrives: 200 µs (σ 20) on the way there; the way back uneven
    (a telemetry thread) and growing by 15 µs an exchange (a loop getting busier); a vehicle clock 40 ppm
    fast. The midpoints' rate takes the growth for the clock's, and extrapolated from the shortest round
    trip it is off by more than 60 µs; ``arrival_ns`` (the median request leg at the request legs' own rate)
    is within 30 µs of when a message sent now arrives, and ``send_ns`` is its inverse."""
    rng = np.random.default_rng(3)

    def vehicle(t: float) -> float:
        return 5e9 + (1.0 + 40e-6) * (t - 1e9)

    est = TimesyncEstimator(window=25)
    t = 1_000_000_000
    for k in range(40):
        up = 200_000 + rng.normal(0.0, 20_000.0)
        down = 400_000 + 15_000 * k + rng.exponential(300_000.0)
        ts1 = est.request(t)
        assert est.answer(round(vehicle(t + up)), ts1, round(t + up + down)) is not None
        t += 200_000_000
    e = est.estimate
    assert e is not None and est.realtime()
    now = t + 100_000_000
    truth = vehicle(now + 200_000)
    assert abs(e.arrival_ns(now) - truth) < 30_000
    assert abs(e.vehicle_ns(now) + e.one_way_s * 1e9 - truth) > 60_000
    assert e.request_rate == pytest.approx(1.0 + 40e-6, abs=1.5e-5)
    assert e.send_ns(e.arrival_ns(now)) == pytest.approx(now, abs=1.0)


def _arrival_errors_us(rng: np.random.Generator, lag_ns: float = 0.0) -> np.ndarray:
    """300 exchanges every 0.2 s against a vehicle clock 40 ppm fast: the way there 60 µs (σ 5) and in 30 %
    of them 47 µs less (the vehicle read it sooner: what it was doing), held up 0.2–3 ms in 15 % (a
    preempted send); the request framed ``lag_ns`` after its ts1 (``sent``). Once there are 30 answers, the
    error of ``arrival_ns`` 150 ms after each against when a message sent then arrives on average (µs)."""

    def vehicle(t: float) -> float:
        return 5e9 + (1.0 + 40e-6) * (t - 1e9)

    mean_up = 60_000 - 0.3 * 47_000
    est = TimesyncEstimator(window=25)
    t = 1_000_000_000
    errs = []
    for k in range(300):
        up = 60_000 + rng.normal(0.0, 5_000.0) - (47_000 if rng.random() < 0.3 else 0)
        if rng.random() < 0.15:
            up += rng.uniform(200_000, 3_000_000)
        ts1 = est.request(t)
        left = t + round(lag_ns)
        est.sent(ts1, left)
        assert est.answer(round(vehicle(left + up)), ts1, round(left + up + 400_000)) is not None
        if k >= 30:
            e = est.estimate
            assert e is not None and est.realtime()
            now = t + 150_000_000
            errs.append((e.arrival_ns(now) - vehicle(now + mean_up)) / 1e3)
        t += 200_000_000
    return np.array(errs)


def test_the_request_legs_line_is_their_mean_and_a_burst_of_held_up_requests_does_not_move_it() -> None:
    """Of uneven request legs (two ways of being read, and held-up ones in bursts), ``arrival_ns`` is the
    mean time a message takes, to within 15 µs RMS and 40 µs at worst on every one of five seeds. (One
    typical answer extrapolated at the rate of the halves' least delayed wanders: 35–38 µs RMS, 100–137
    µs at worst, on the same legs.)"""
    for seed in range(5):
        e = _arrival_errors_us(np.random.default_rng(seed))
        assert np.sqrt(np.mean(e**2)) < 15.0, seed
        assert np.max(np.abs(e)) < 40.0, seed


def test_the_request_leg_is_measured_from_when_the_request_left() -> None:
    """A request framed 30 µs after its ts1 was read (``sent``): a message that leaves at t arrives when
    the legs say, not 30 µs later."""
    e = _arrival_errors_us(np.random.default_rng(7), lag_ns=30_000.0)
    assert abs(float(np.mean(e))) < 6.0
    est = TimesyncEstimator()
    ts1 = est.request(1_000)
    est.sent(ts1, 500)  # before it was asked for: not a send time
    est.sent(999_999, 2_000)  # no such request
    a = est.answer(9_000, ts1, 5_000)
    assert a is not None and a.leg_ns == 9_000 - 1_000


def test_a_vehicle_clock_at_another_rate_is_not_real_time_and_foreign_answers_are_ignored() -> None:
    est = TimesyncEstimator()
    t = 0
    for _ in range(10):  # the vehicle clock runs at half our rate (a lockstep SITL slower than real time)
        ts1 = est.request(t)
        assert est.answer(5_000_000 + t // 2, ts1, t + 1_000_000) is not None
        t += 200_000_000
        assert not est.realtime()
    e = est.estimate
    assert e is not None and e.rate == pytest.approx(0.5, rel=1e-6)
    assert est.answer(123, 999, t) is None and est.unmatched == 1  # not one of our requests
    ts1 = est.request(t)
    assert est.answer(0, ts1, t + 1) is None  # a vehicle clock of 0 is no answer
    assert est.answer(100, ts1, ts1 - 1) is None  # answered before it was asked: impossible
    assert est.unmatched == 3


def test_a_clock_at_our_rate_on_average_that_wanders_off_its_line_is_not_real_time() -> None:
    """A lockstep SITL paced near real time by a busy machine: over 5 s its clock gains what it loses (rate
    1.0 in the least-squares fit) but runs ±60 ms off the line. Not real time. The same wander at 0.5 ms (a
    ticking clock, within FIT_SLACK_NS) is."""
    for wander_ns, want in ((60_000_000, False), (500_000, True)):
        est = TimesyncEstimator()
        t = 1_000_000_000
        for k in range(25):
            ts1 = est.request(t)
            tc1 = 5_000_000_000 + t + round(wander_ns * math.sin(2 * math.pi * k / 12.5))
            assert est.answer(tc1, ts1, t + 1_000_000) is not None
            t += 200_000_000
        e = est.estimate
        assert e is not None and e.rate == pytest.approx(1.0, abs=RATE_TOLERANCE)
        assert est.realtime() is want, wander_ns


def test_a_pymavlink_responder_over_udp_gives_its_clock_offset() -> None:
    """A PX4-style responder on a real UDP socket (its clock: our monotonic clock + 3 s): the estimate's
    offset is within the shortest round trip of 3 s, and ``timesync_answer`` reads its answers."""
    responder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    responder.bind(("127.0.0.1", 0))
    responder.settimeout(0.1)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.settimeout(1.0)
    offset_ns = 3_000_000_000
    stop = threading.Event()

    def serve() -> None:
        mav = mavlink.MAVLink(None, 1, 1)
        parser = mavlink.MAVLink(None, 255, 0)
        while not stop.is_set():
            try:
                data, addr = responder.recvfrom(65535)
            except TimeoutError:
                continue
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "TIMESYNC" and m.tc1 == 0:
                    ans = mav.timesync_encode(time.monotonic_ns() + offset_ns, m.ts1)
                    responder.sendto(ans.pack(mav), addr)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        mav = mavlink.MAVLink(None, 1, 191)
        parser = mavlink.MAVLink(None, 1, 191)
        est = TimesyncEstimator()
        for _ in range(12):
            ts1 = est.request(time.monotonic_ns())
            client.sendto(mav.timesync_encode(0, ts1).pack(mav), responder.getsockname())
            data, _ = client.recvfrom(65535)
            now = time.monotonic_ns()
            (msg,) = parser.parse_buffer(data) or []
            got = timesync_answer(msg)
            assert got is not None and got[1] == ts1
            assert est.answer(got[0], got[1], now) is not None
            time.sleep(0.05)
    finally:
        stop.set()
        th.join(2.0)
        responder.close()
        client.close()
    e = est.estimate
    assert e is not None and e.answers == 12
    assert abs(e.offset_ns - offset_ns) <= e.rtt_ns  # the offset is known to within the round trip
    assert est.realtime()  # the responder's clock runs at ours
    assert timesync_answer(mavlink.MAVLink(None, 1, 1).timesync_encode(0, 5)) is None  # a request


class TimesyncRig(Rig):
    """A companion built for real time (``realtime=True``); the scripted autopilot also answers TIMESYNC with
    its vehicle clock (ns since boot)."""

    answer_timesync = True
    #: how far the vehicle clock in the TIMESYNC answers runs ahead of the sample stamps: the vehicle reads a
    #: request this long (its clock) after the sample of the step it was sent in
    tc1_lead_ns = 1_000_000

    def __init__(self, tmp_path: Path) -> None:
        super().__init__(tmp_path)
        plan = make_plan(scenario="hover")
        self.comp = Companion(
            self.transport,
            dataclasses.replace(plan.config, release_delay_us=0.0),  # the delay as measured, nothing held
            self.ctrl,
            plan.output,
            plan.scenario,
            log=self.log,
            clock=self.clock,
            realtime=True,
        )

    def step(
        self, gyro: tuple[float, float, float] = (0.0, 0.0, 0.0), roll: float = 0.0, dt_us: int = 2000
    ) -> None:
        n = len(self.fake.received)
        super().step(gyro, roll, dt_us)
        if self.answer_timesync:
            f = self.fake
            for m in f.received[n:]:
                if m.get_type() == "TIMESYNC" and m.tc1 == 0:
                    f._send(f.mav.timesync_encode(f.time_us * 1000 + self.tc1_lead_ns, m.ts1))


@pytest.fixture
def trig(tmp_path: Path) -> Iterator[TimesyncRig]:
    r = TimesyncRig(tmp_path)
    yield r
    r.close()


def test_the_delay_estimate_reaches_the_controller_once_the_vehicle_clock_is_known_to_be_real_time(
    trig: TimesyncRig, tmp_path: Path
) -> None:
    """Each TIMESYNC request is read by the vehicle 1 ms after the sample of its step (its clock), and the
    answer arrives one 2 ms step later (the manual clock: round trip 2 ms). A sample is answered in its own
    step, so what is sent then arrives 1 ms after the sample: delay_s = 1 ms (known from 5 answers over
    ≥ 0.5 s: before take-off)."""
    trig.until(lambda: trig.comp.phase is Phase.TAKEOFF)
    for _ in range(600):
        trig.step()
    delays = [s.delay_s for s in trig.ctrl.samples]
    assert len(delays) > 500
    assert all(d is not None and d == pytest.approx(0.001, abs=1e-9) for d in delays)
    est = trig.comp.timesync.estimate
    assert est is not None and est.rtt_ns == 2_000_000 and est.rate == pytest.approx(1.0, abs=1e-9)
    trig.log.close()
    cols = load_topics(tmp_path / "c.mcap", [CONTROLLER, TIMESYNC]).topics
    ctl, ts = cols[CONTROLLER], cols[TIMESYNC]
    assert len(ts["rtt_ns"]) >= 5 and bool(ts["realtime"][-1])
    d = np.asarray(ctl["delay_est_us"], dtype=float)
    assert len(d) == len(delays) and np.max(np.abs(d - 1000.0)) < 1e-6
    assert (np.asarray(ctl["skipped"]) == 0).all()


def test_a_measured_delay_beyond_max_delay_s_is_unknown_to_the_controller_and_the_flight_goes_on(
    tmp_path: Path,
) -> None:
    """The vehicle's TIMESYNC clock runs 0.8 s ahead of its sample stamps (as a lockstep SITL paced near real
    time, or a clock that stepped, makes it look): every sample measures ≈ 0.8 s old, beyond MAX_DELAY_S.
    The controller is told the delay is unknown (it raises on such a delay), the flight goes on, and the
    log says so once; when the clocks agree again the delay is given again."""
    r = TimesyncRig(tmp_path)
    r.tc1_lead_ns = 800_000_000
    try:
        r.until(lambda: r.comp.phase is Phase.TAKEOFF)
        for _ in range(600):
            r.height_m = min(1.0, r.height_m + 0.001)  # it climbs at 0.5 m/s to the take-off altitude
            r.step()
        assert r.comp.timesync.realtime() and r.comp.phase is not Phase.DONE
        assert r.ctrl.samples and all(s.delay_s is None for s in r.ctrl.samples)
        n = len(r.ctrl.samples)
        r.tc1_lead_ns = 1_000_000  # the answers agree with the stamps again; the window of 25 turns over
        for _ in range(3000):
            r.height_m = min(1.0, r.height_m + 0.001)
            r.step()
        assert r.comp.phase in (Phase.SETTLE, Phase.SCENARIO) and r.comp.timesync.realtime()
        back = [s.delay_s for s in r.ctrl.samples[n:]]
        assert back[-1] is not None and back[-1] == pytest.approx(0.001, abs=1e-9)
    finally:
        r.log.close()
        r.close()
    ev = load_topics(tmp_path / "c.mcap", ["/events"]).topic("/events")
    kinds = list(ev["kind"])
    assert kinds.count("delay_unusable") == 1 and kinds.count("delay_usable") == 1
    assert kinds.index("delay_unusable") < kinds.index("delay_usable")
    (text,) = [t for k, t in zip(kinds, ev["text"], strict=True) if k == "delay_unusable"]
    assert "beyond MAX_DELAY_S = 0.5 s" in text and "0.80" in text


def test_without_timesync_answers_or_in_lockstep_the_delay_stays_unknown(tmp_path: Path) -> None:
    r = TimesyncRig(tmp_path)
    r.answer_timesync = False  # an autopilot that does not answer TIMESYNC
    try:
        r.until(lambda: r.comp.phase is Phase.TAKEOFF)
        for _ in range(400):
            r.step()
        assert r.ctrl.samples and all(s.delay_s is None for s in r.ctrl.samples)
        asked = [m for m in r.fake.received if m.get_type() == "TIMESYNC"]
        assert len(asked) >= 3 and all(m.tc1 == 0 for m in asked)
        assert all(a.ts1 < b.ts1 for a, b in itertools.pairwise(asked))  # our clock, rising
    finally:
        r.close()
    r = Rig(tmp_path / "lockstep")  # Companion(realtime=False), as for a lockstep SITL
    try:
        r.until(lambda: r.comp.phase is Phase.TAKEOFF)
        for _ in range(400):
            r.step()
        assert all(s.delay_s is None for s in r.ctrl.samples)
        assert not [m for m in r.fake.received if m.get_type() == "TIMESYNC"]
    finally:
        r.close()


def test_a_rotor_speed_older_than_rotor_stale_s_is_not_given_to_the_controller(trig: TimesyncRig) -> None:
    trig.until(lambda: trig.comp.phase is Phase.TAKEOFF)
    f = trig.fake
    f._send(f.mav.esc_telemetry_1_to_4_encode([0] * 4, [0] * 4, [0] * 4, [0] * 4, [6000] * 4, [0] * 4))
    n = len(trig.ctrl.samples)
    stale_steps = round(trig.comp.cfg.rotor_stale_s / 0.002)
    for _ in range(stale_steps + 20):
        trig.step()
    got = [s.rotor_speed_rad_s for s in trig.ctrl.samples[n:]]
    w = 6000 * 2 * math.pi / 60
    fresh = [x for x in got if x is not None]
    assert fresh and all(x == pytest.approx(w, rel=1e-12) for x in fresh)
    assert stale_steps - 2 <= len(fresh) <= stale_steps + 2  # for rotor_stale_s of vehicle time, then None
    assert got[-10:] == [None] * 10
