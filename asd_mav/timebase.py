"""Clocks, injected wherever time is read.

Conventions: wall time is integer nanoseconds since the UNIX epoch (``time.time_ns``); monotonic time is
integer nanoseconds from an arbitrary origin (``time.monotonic_ns``); simulated time is integer
nanoseconds (or microseconds in MAVLink fields) since the simulated vehicle's boot. They never mix.
"""

from __future__ import annotations

import time
from typing import Protocol

#: ``SystemClock.sleep_until_ns`` polls the clock for the last this many ns instead of sleeping (a sleep
#: wakes up tens of µs late)
SPIN_NS = 150_000


class Clock(Protocol):
    """A source of wall and monotonic time in integer nanoseconds."""

    def wall_ns(self) -> int: ...

    def monotonic_ns(self) -> int: ...

    def sleep_until_ns(self, t_ns: int) -> None:
        """Return once the monotonic clock reads ``t_ns`` (at once if it already does)."""
        ...


class SystemClock:
    """The machine's clocks."""

    def wall_ns(self) -> int:
        return time.time_ns()

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until_ns(self, t_ns: int) -> None:
        """Asleep until ``SPIN_NS`` before ``t_ns``, then polling the clock."""
        left = t_ns - time.monotonic_ns()
        while left > 0:
            if left > SPIN_NS:
                time.sleep((left - SPIN_NS) / 1e9)
            left = t_ns - time.monotonic_ns()


class ManualClock:
    """A clock that moves only when told: for tests and simulated-time tools."""

    def __init__(self, wall_ns: int = 1_700_000_000_000_000_000, monotonic_ns: int = 0) -> None:
        self._wall = wall_ns
        self._mono = monotonic_ns

    def wall_ns(self) -> int:
        return self._wall

    def monotonic_ns(self) -> int:
        return self._mono

    def advance_ns(self, dt_ns: int) -> None:
        if dt_ns < 0:
            raise ValueError("a clock cannot go backwards")
        self._wall += dt_ns
        self._mono += dt_ns

    def sleep_until_ns(self, t_ns: int) -> None:
        """The clock moves on to ``t_ns`` (if it is later)."""
        self.advance_ns(max(0, t_ns - self._mono))
