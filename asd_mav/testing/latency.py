"""Exact latency statistics over a list of samples (the reference the streaming histogram is checked against,
and the bare echo's figures in ``bench/loop_latency.py``)."""

from __future__ import annotations

import math

from asd_mav.companion.latency import LatencyStats


def latency_stats(lat_ns: list[int], period_ns: int) -> LatencyStats:
    """Nearest-rank p50/p99, maximum (µs) and the samples above ``period_ns``."""
    if not lat_ns:
        return LatencyStats(0, math.nan, math.nan, math.nan, 0)
    s = sorted(lat_ns)
    n = len(s)

    def q(p: float) -> float:
        return s[min(n - 1, max(0, math.ceil(p * n) - 1))] / 1000.0

    return LatencyStats(n, q(0.5), q(0.99), s[-1] / 1000.0, sum(1 for v in s if v > period_ns))
