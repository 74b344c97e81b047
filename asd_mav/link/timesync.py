"""MAVLink TIMESYNC client: the vehicle clock's offset and rate against ours, and the link's round trip.

The protocol, as PX4 runs it: a request carries ``tc1 = 0`` and ``ts1`` = the sender's clock (ns); the
answer carries ``tc1`` = the responder's clock (ns; the vehicle's, since its boot) and ``ts1`` echoed. With
``t4`` our clock at the answer's receipt, ``rtt = t4 - ts1`` and, for a symmetric link, the vehicle clock at
the midpoint ``(ts1 + t4) / 2`` was ``tc1``.

Outlier-robust as PX4's filter is in spirit: of the last ``window`` answers the one with the smallest round
trip gives the offset (a queued or preempted exchange only lengthens the round trip, so the shortest is the
least disturbed), extrapolated with the vehicle clock's rate, which is the least-squares slope of ``tc1``
against the midpoints over the window. The vehicle clock runs at our rate in real time; in lockstep it stops
between samples, so its rate is not 1 — :meth:`TimesyncEstimator.realtime` tells which. A lockstep clock can
also run at our rate on average (a busy machine paces it near real time) while it wanders off the line by tens
or hundreds of ms; so every answer of the window must also lie on the fitted line within what its own round
trip and the estimate's leave open (``FIT_SLACK_NS`` more for a vehicle clock that ticks).

When what we send now reaches the vehicle (``TimesyncEstimate.arrival_ns``) is measured on the request leg
alone: ``tc1 − ts1`` is the vehicle clock when our request arrived less our clock when we sent it, and of
the window the median (rate-corrected) gives it: what a message typically takes to be read there. The
answer's way back (the vehicle's telemetry thread, our own loop reading it late) is what makes round trips
long and uneven, and the request leg does not include it; an autopilot stamps tc1 when it reads the request.

Pure: our clock is passed in (monotonic ns), nothing here reads a clock or a socket.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from asd_mav.mav import mavlink

#: the vehicle clock's rate must be within this of ours to count as real time
RATE_TOLERANCE = 0.02
#: answers (and the span of our clock they cover, ns) needed before the rate is trusted
MIN_ANSWERS = 5
MIN_SPAN_NS = 500_000_000
#: how far (ns) an answer may lie off the fitted line beyond half its and the shortest round trip: the
#: vehicle clock's own granularity (the SITL answers with its physics tick's time, 0.5 ms at 2 kHz)
FIT_SLACK_NS = 2_000_000
#: answers in each half of the window before the request leg gives the rate (else it is taken as ours)
REQUEST_HALF_MIN = 3


@dataclass(frozen=True, slots=True)
class TimesyncAnswer:
    """One exchange: our send and receipt times and the vehicle's clock in between (ns)."""

    sent_ns: int
    received_ns: int
    vehicle_ns: int

    @property
    def rtt_ns(self) -> int:
        return self.received_ns - self.sent_ns

    @property
    def mid_ns(self) -> float:
        return (self.sent_ns + self.received_ns) / 2


@dataclass(frozen=True, slots=True)
class TimesyncEstimate:
    """The current estimate: vehicle clock − ours at ``at_ns`` (ns), its rate vs ours, the round trip (ns)."""

    offset_ns: float
    at_ns: float
    rate: float
    rtt_ns: int
    answers: int
    #: the window's median request (by its delay): our clock when sent, the vehicle clock when it arrived
    #: (ns), and the vehicle clock's rate vs ours on the request leg (the least delayed of each half)
    request_sent_ns: int = 0
    request_arrived_ns: int = 0
    request_rate: float = 1.0

    @property
    def one_way_s(self) -> float:
        """The link's one-way delay, s (half the shortest recent round trip)."""
        return self.rtt_ns / 2e9

    def vehicle_ns(self, local_ns: float) -> float:
        """Our clock (monotonic ns) → the vehicle's (ns since its boot)."""
        return local_ns + self.offset_ns + (self.rate - 1.0) * (local_ns - self.at_ns)

    def arrival_ns(self, local_ns: float) -> float:
        """The vehicle clock (ns since its boot) at which a message we send at ``local_ns`` (our monotonic
        clock) arrives, as the window's median request did."""
        return self.request_arrived_ns + self.request_rate * (local_ns - self.request_sent_ns)

    def send_ns(self, arrival_ns: float) -> float:
        """Our clock (monotonic ns) at which to send a message that should arrive at the vehicle's
        ``arrival_ns`` (the inverse of :meth:`arrival_ns`)."""
        return self.request_sent_ns + (arrival_ns - self.request_arrived_ns) / self.request_rate


class TimesyncEstimator:
    """Sends (``request``) and takes answers (``answer``); ``estimate`` when there is one."""

    def __init__(self, *, window: int = 25, pending_max: int = 8) -> None:
        self._answers: deque[TimesyncAnswer] = deque(maxlen=window)
        self._pending: deque[int] = deque(maxlen=pending_max)  # ts1 of requests not yet answered
        self.estimate: TimesyncEstimate | None = None
        self._realtime = False
        self.unmatched = 0  # answers to no request of ours (another system's, or too old)

    def request(self, now_ns: int) -> int:
        """The ``ts1`` of a request sent now (our clock, ns)."""
        ts1 = max(now_ns, self._pending[-1] + 1) if self._pending else now_ns
        self._pending.append(ts1)
        return ts1

    def answer(self, tc1_ns: int, ts1_ns: int, now_ns: int) -> TimesyncAnswer | None:
        """Take an answer received at ``now_ns``; None (counted) when ``ts1`` is none of our open requests or
        the numbers are impossible (a negative round trip, a vehicle clock ≤ 0)."""
        if ts1_ns not in self._pending or tc1_ns <= 0 or now_ns < ts1_ns:
            self.unmatched += 1
            return None
        self._pending.remove(ts1_ns)
        a = TimesyncAnswer(ts1_ns, now_ns, tc1_ns)
        self._answers.append(a)
        self.estimate = self._estimate()
        self._realtime = self._judge_realtime()
        return a

    def _estimate(self) -> TimesyncEstimate:
        xs = self._answers
        n = len(xs)
        rate = 1.0
        if n >= 2:
            mx = sum(a.mid_ns for a in xs) / n
            my = sum(a.vehicle_ns for a in xs) / n
            sxx = sum((a.mid_ns - mx) ** 2 for a in xs)
            if sxx > 0:
                rate = sum((a.mid_ns - mx) * (a.vehicle_ns - my) for a in xs) / sxx
        best = min(xs, key=lambda a: a.rtt_ns)
        legs = [a.vehicle_ns - a.sent_ns for a in xs]
        r_rate = 1.0
        if n >= 2 * REQUEST_HALF_MIN:
            h = n // 2
            i = min(range(h), key=legs.__getitem__)
            j = min(range(h, n), key=legs.__getitem__)
            span = xs[j].sent_ns - xs[i].sent_ns
            if span >= MIN_SPAN_NS // 2:
                r_rate = (xs[j].vehicle_ns - xs[i].vehicle_ns) / span
        last = xs[-1].sent_ns
        by_leg = sorted(xs, key=lambda a: a.vehicle_ns - r_rate * (a.sent_ns - last))
        typical = by_leg[(len(by_leg) - 1) // 2]
        return TimesyncEstimate(
            best.vehicle_ns - best.mid_ns,
            best.mid_ns,
            rate,
            best.rtt_ns,
            n,
            typical.sent_ns,
            typical.vehicle_ns,
            r_rate,
        )

    def realtime(self) -> bool:
        """Whether the vehicle clock runs at our rate (enough answers over enough time to tell), every answer
        of the window on the fitted line (judged at each answer)."""
        return self._realtime

    def _judge_realtime(self) -> bool:
        est, xs = self.estimate, self._answers
        if est is None or len(xs) < MIN_ANSWERS or xs[-1].mid_ns - xs[0].mid_ns < MIN_SPAN_NS:
            return False
        if abs(est.rate - 1.0) > RATE_TOLERANCE:
            return False
        for a in xs:
            slack = (a.rtt_ns + est.rtt_ns) / 2 + FIT_SLACK_NS
            if abs(a.vehicle_ns - est.vehicle_ns(a.mid_ns)) > slack:
                return False
        return True


def timesync_answer(msg: mavlink.MAVLink_message) -> tuple[int, int] | None:
    """``(tc1, ts1)`` of a TIMESYNC answer (``tc1 ≠ 0``); None for any other message or a request."""
    if msg.get_msgId() != mavlink.MAVLINK_MSG_ID_TIMESYNC or int(msg.tc1) == 0:
        return None
    return int(msg.tc1), int(msg.ts1)
