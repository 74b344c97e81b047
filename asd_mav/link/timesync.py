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
alone: ``tc1`` is the vehicle clock when our request arrived, and the leg is that less our clock when the
request left (``sent``: framed, at the socket; else ``ts1``). Over the window the legs lie on a line in our
send time (its slope the vehicle clock's rate − 1): the legs far off the last estimate's line (at first, a
resistant line through the medians of the window's halves) are left out — a preempted send is far above
it — and least squares over the rest gives their mean, what a message takes on average. The line, not one
typical answer extrapolated at its own rate, keeps the estimate steady to a few µs while answers come and
go: a 10 µs error in a rate read over 2 s is 25 µs 5 s later. The answer's way back (the vehicle's
telemetry thread, our own loop reading it late) is what makes round trips long and uneven, and the request
leg does not include it; an autopilot stamps tc1 when it reads the request.

Pure: our clock is passed in (monotonic ns), nothing here reads a clock or a socket.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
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
#: a request leg further from the first line than this many robust deviations, and than LEG_SLACK_NS, is
#: left out of the least-squares fit (a send preempted on its way, a request read late)
LEG_OUTLIER_SIGMAS = 3.0
LEG_SLACK_NS = 100_000.0


@dataclass(frozen=True, slots=True)
class TimesyncAnswer:
    """One exchange: our send and receipt times and the vehicle's clock in between (ns)."""

    sent_ns: int
    received_ns: int
    vehicle_ns: int
    #: when the request left (ns, our clock; its framing done): what the request leg is measured from
    left_ns: int = 0

    @property
    def left_at_ns(self) -> int:
        """When the request left (our clock, ns): ``left_ns`` where measured, else ``sent_ns``."""
        return max(self.left_ns, self.sent_ns)

    @property
    def leg_ns(self) -> int:
        """The request leg: the vehicle clock at the request's arrival − our clock when it left (ns)."""
        return self.vehicle_ns - self.left_at_ns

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
    #: the request legs' line at the window's last request: our clock when it was sent, the vehicle clock
    #: when a message sent then arrives (ns), and the vehicle clock's rate vs ours on the request leg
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
    """Asks (``request``, ``sent`` when it left), takes answers (``answer``); ``estimate`` once any."""

    def __init__(self, *, window: int = 25, pending_max: int = 8) -> None:
        self._answers: deque[TimesyncAnswer] = deque(maxlen=window)
        self._pending: dict[int, int] = {}  # ts1 of each request not yet answered → when it left (``sent``)
        self._pending_max = pending_max
        self.estimate: TimesyncEstimate | None = None
        self._line: tuple[int, float, float] | None = None  # the request legs' line: (at, leg there, slope)
        self._realtime = False
        self.unmatched = 0  # answers to no request of ours (another system's, or too old)

    def request(self, now_ns: int) -> int:
        """The ``ts1`` of a request sent now (our clock, ns)."""
        last = next(reversed(self._pending), None)
        ts1 = now_ns if last is None else max(now_ns, last + 1)
        if len(self._pending) >= self._pending_max:
            del self._pending[next(iter(self._pending))]  # the oldest: its answer is not coming
        self._pending[ts1] = ts1
        return ts1

    def sent(self, ts1_ns: int, left_ns: int) -> None:
        """The request ``ts1_ns`` left at ``left_ns`` (our clock, ns: its framing done, at the socket)."""
        if ts1_ns in self._pending and left_ns >= ts1_ns:
            self._pending[ts1_ns] = left_ns

    def answer(self, tc1_ns: int, ts1_ns: int, now_ns: int) -> TimesyncAnswer | None:
        """Take an answer received at ``now_ns``; None (counted) when ``ts1`` is none of our open requests or
        the numbers are impossible (a negative round trip, a vehicle clock ≤ 0)."""
        if ts1_ns not in self._pending or tc1_ns <= 0 or now_ns < ts1_ns:
            self.unmatched += 1
            return None
        a = TimesyncAnswer(ts1_ns, now_ns, tc1_ns, self._pending.pop(ts1_ns))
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
        last = xs[-1].left_at_ns
        prior = None
        if self._line is not None:  # the last estimate's line, at this last request
            at, leg0, slope0 = self._line
            prior = (leg0 + slope0 * (last - at), slope0)
        x = [a.left_at_ns - last for a in xs]
        leg, slope = leg_line(x, [a.leg_ns for a in xs], prior)
        if _sloped(x):
            self._line = (last, leg, slope)
        return TimesyncEstimate(
            best.vehicle_ns - best.mid_ns,
            best.mid_ns,
            rate,
            best.rtt_ns,
            n,
            last,
            round(last + leg),
            1.0 + slope,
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


def _median(v: Sequence[float]) -> float:
    s = sorted(v)
    h = len(s) // 2
    return s[h] if len(s) % 2 else 0.5 * (s[h - 1] + s[h])


def _sloped(x: Sequence[float]) -> bool:
    """Whether send times ``x`` (ns, in order) give the legs a slope: REQUEST_HALF_MIN in each half of the
    window, over MIN_SPAN_NS / 2."""
    return len(x) >= 2 * REQUEST_HALF_MIN and x[-1] - x[0] >= MIN_SPAN_NS // 2


def leg_line(
    x: Sequence[float], y: Sequence[float], prior: tuple[float, float] | None = None
) -> tuple[float, float]:
    """The request legs ``y`` (ns) against their send times ``x`` (ns, in order, relative to the point of
    interest): ``(y at x = 0, slope)``. Slope 0 until each half of the window has REQUEST_HALF_MIN legs
    over MIN_SPAN_NS / 2. The legs far off a first line (the ``prior`` one, ``(y at 0, slope)``, the last
    estimate; else the resistant line through the halves' medians) are left out: beyond LEG_OUTLIER_SIGMAS
    robust deviations and LEG_SLACK_NS. Least squares over the others: their mean, not a typical one — the
    time a message takes is what a setpoint's tone is advanced by."""
    n = len(x)
    h = n // 2
    sloped = _sloped(x)
    if prior is not None and sloped:
        y0, slope = prior  # (a leg far off the last line is far off now: a burst of them cannot move it)
    elif sloped:
        x1, x2 = _median(x[:h]), _median(x[n - h :])
        y0, slope = 0.0, (_median(y[n - h :]) - _median(y[:h])) / (x2 - x1)
    else:
        y0, slope = 0.0, 0.0
    res = [b - y0 - slope * a for a, b in zip(x, y, strict=True)]
    mid = _median(res)
    tol = max(LEG_OUTLIER_SIGMAS * 1.4826 * _median([abs(r - mid) for r in res]), LEG_SLACK_NS)
    keep = [i for i, r in enumerate(res) if abs(r - mid) <= tol]
    if not sloped or len(keep) < 2 * REQUEST_HALF_MIN:
        return y0 + sum(res[i] for i in keep) / len(keep), slope
    mx = sum(x[i] for i in keep) / len(keep)
    my = sum(y[i] for i in keep) / len(keep)
    sxx = sum((x[i] - mx) ** 2 for i in keep)
    if sxx <= 0.0:
        return y0 + mid, slope
    slope = sum((x[i] - mx) * (y[i] - my) for i in keep) / sxx
    return my - slope * mx, slope


_TIMESYNC = mavlink.MAVLink_timesync_message


def timesync_request_payload(ts1_ns: int) -> tuple[int, int, bytes]:
    """(message id, CRC_EXTRA, payload) of a TIMESYNC request (``tc1 = 0``, ``ts1`` our clock, ns), for
    ``UdpTransport.send_payload``: framed the way setpoints are, so the request leg's send path is theirs."""
    return _TIMESYNC.id, _TIMESYNC.crc_extra, _TIMESYNC.unpacker.pack(0, ts1_ns)


def timesync_answer(msg: mavlink.MAVLink_message) -> tuple[int, int] | None:
    """``(tc1, ts1)`` of a TIMESYNC answer (``tc1 ≠ 0``); None for any other message or a request."""
    if msg.get_msgId() != mavlink.MAVLINK_MSG_ID_TIMESYNC or int(msg.tc1) == 0:
        return None
    return int(msg.tc1), int(msg.ts1)
