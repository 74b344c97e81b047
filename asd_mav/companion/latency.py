"""Loop latency (sensor receipt → setpoint sent) in bounded memory."""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class LatencyStats:
    """Sensor receipt → setpoint sent, µs, over all answered samples."""

    count: int
    p50_us: float
    p99_us: float
    max_us: float
    deadline_misses: int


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
