"""Stream-rate negotiation: what the autopilot grants, what its link delivers, and the loop rate chosen.

A ``negotiable`` stream refused (DENIED / FAILED / TEMPORARILY_REJECTED) is asked again at the next lower rate
of ``RATE_LADDER_HZ``. From the grant on, the HIGHRES_IMU stamps are collected; the delivered rate is the
median stamp gap's (lost samples do not lower it). The loop rate is the granted one when the link delivers
at least 90 % of it, else the fastest ladder rate the link holds; the streams are then asked again at that
rate so that samples arrive on the design's period. Pure bookkeeping: the session sends, says and logs.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

from asd_mav.mav import mavlink

#: Loop rates asked for in turn when an autopilot refuses a faster stream (Hz).
RATE_LADDER_HZ = (500.0, 400.0, 250.0, 200.0, 100.0, 50.0)
_REFUSED = (mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_FAILED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
_IMU = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU


def next_rate_down(rate_hz: float) -> float | None:
    """The next lower rate of ``RATE_LADDER_HZ`` (None below its slowest)."""
    return next((r for r in RATE_LADDER_HZ if r < rate_hz - 1e-9), None)


@dataclass(frozen=True, slots=True)
class RateDecision:
    """The loop rate chosen, from what was granted and (when it was measured) delivered."""

    rate_hz: float
    granted_hz: float
    delivered_hz: float | None  # None: granted as first asked, not measured
    asked: tuple[str, ...]  # "rate: answer" in order
    reask: tuple[int, ...]  # streams to ask again at ``rate_hz`` (slower than granted)

    @property
    def text(self) -> str:
        assert self.delivered_hz is not None
        return (
            f"loop rate {self.rate_hz:g} Hz (period {1e3 / self.rate_hz:g} ms): HIGHRES_IMU "
            f"{'; '.join(self.asked)}, delivered {self.delivered_hz:.0f} Hz"
        )


@dataclass(slots=True)
class RateNegotiation:
    """The negotiable streams' grants and the HIGHRES_IMU stamps since the grant (module docstring)."""

    granted: dict[int, float] = field(default_factory=dict)  # stream → granted rate (Hz)
    asked: dict[int, list[str]] = field(default_factory=dict)  # stream → "rate: answer" in order
    samples: list[int] = field(default_factory=list)  # HIGHRES_IMU stamps while measuring (µs, increasing)
    decided: bool = False
    loop_rate_hz: float | None = None  # the negotiated loop rate (None: no negotiable stream, or not yet)

    def on_granted(self, msg_id: int, rate_hz: float) -> None:
        self.granted[msg_id] = rate_hz
        self.asked.setdefault(msg_id, []).append(f"{rate_hz:g} Hz granted")
        self.samples = []  # the delivered rate is measured from here on

    def on_refused(self, msg_id: int, rate_hz: float, why: str, result: int | None) -> float | None:
        """Note a refusal; the rate to ask next (None: the refusal is final)."""
        self.asked.setdefault(msg_id, []).append(f"{rate_hz:g} Hz {why}")
        return next_rate_down(rate_hz) if result in _REFUSED else None

    @property
    def measuring(self) -> bool:
        return bool(self.granted) and not self.decided

    def note_imu(self, t_us: int) -> None:
        if not self.samples or t_us > self.samples[-1]:
            self.samples.append(t_us)

    @property
    def history(self) -> str:
        return "; ".join(self.asked.get(_IMU, []))

    def decide(self, measure_s: float) -> RateDecision | str | None:
        """The decision once HIGHRES_IMU has been measured over ``measure_s`` of vehicle time (granted as
        first asked: at once); a failure's text when the link delivers less than the slowest ladder rate;
        None to keep measuring."""
        if self.decided or _IMU not in self.granted:
            return RateDecision(self.loop_rate_hz or 0.0, 0.0, None, (), ())
        s, granted = self.samples, self.granted[_IMU]
        asked = tuple(self.asked.get(_IMU, []))
        if len(s) < 3 or s[-1] - s[0] < measure_s * 1e6:
            if len(asked) > 1:
                return None
            self.decided = True  # granted as asked: the in-flight rate watch covers the rest
            self.loop_rate_hz = granted
            return RateDecision(granted, granted, None, asked, ())
        gaps = sorted(b - a for a, b in itertools.pairwise(s))
        delivered = 1e6 / gaps[len(gaps) // 2]
        chosen = (
            granted
            if delivered >= 0.9 * granted
            else next((r for r in RATE_LADDER_HZ if r <= delivered * 1.02), None)
        )
        if chosen is None:
            return (
                f"HIGHRES_IMU arrives at {delivered:.0f} Hz ({self.history}): below the slowest loop rate "
                f"{RATE_LADDER_HZ[-1]:g} Hz"
            )
        self.decided = True
        self.loop_rate_hz = chosen
        reask = tuple(sorted(self.granted)) if chosen < granted else ()
        return RateDecision(chosen, granted, delivered, asked, reask)
