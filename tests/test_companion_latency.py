"""The companion's streaming latency statistics: bounded memory, percentiles within 1 % of the exact ones."""

from __future__ import annotations

import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from test_companion_faults import Rig

from asd_mav.companion.app import Phase
from asd_mav.companion.latency import LatencyHistogram
from asd_mav.testing.latency import latency_stats


def test_streaming_percentiles_match_the_exact_ones_within_one_percent() -> None:
    rng = np.random.default_rng(5)
    lat = [int(v) for v in rng.lognormal(mean=np.log(150_000), sigma=0.8, size=20_000)]  # ns, ~150 µs
    lat += [5_000_000, 160_000_000, 300]  # deadline misses, a starved burst, a sub-µs one
    period_ns = 2_000_000
    h = LatencyHistogram(period_ns)
    for v in lat:
        h.add(v)
    got, want = h.stats(), latency_stats(lat, period_ns)
    assert got.count == want.count
    assert got.deadline_misses == want.deadline_misses > 0
    assert got.max_us == want.max_us
    assert got.p50_us == pytest.approx(want.p50_us, rel=0.01)
    assert got.p99_us == pytest.approx(want.p99_us, rel=0.01)


def test_memory_does_not_grow_with_the_number_of_samples() -> None:
    h = LatencyHistogram(2_000_000)
    size = sys.getsizeof(h._counts)
    for v in range(0, 10**11, 10**6):  # 100 000 samples from 0 to 100 s
        h.add(v)
    assert sys.getsizeof(h._counts) == size < 20_000
    assert h.count == 100_000
    assert h.stats().max_us == pytest.approx(99_999_000.0, rel=1e-12)


def test_no_samples_gives_nan_statistics() -> None:
    s = LatencyHistogram(2_000_000).stats()
    assert s.count == 0 and s.deadline_misses == 0 and np.isnan(s.p50_us) and np.isnan(s.p99_us)


@pytest.mark.slow
def test_the_companion_loop_keeps_no_per_step_state(tmp_path: Path) -> None:
    """tracemalloc over 1500 steps of a flight (scripted autopilot, real UDP): nothing allocated in the
    companion's loop survives per step (it kept every latency sample in a list: ≥ 8 B a step, ≈ 36 B with
    real latencies)."""
    rig = Rig(tmp_path)
    try:
        rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
        rig.comp._ctrl = rig.ctrl.inner  # the test's recording wrapper keeps every sample: fly the real one
        for _ in range(200):
            rig.step()
        tracemalloc.start()
        try:
            before = tracemalloc.take_snapshot()
            n = 1500
            for _ in range(n):
                rig.step()
            after = tracemalloc.take_snapshot()
        finally:
            tracemalloc.stop()
        only = [tracemalloc.Filter(True, "*asd_mav/companion/*"), tracemalloc.Filter(True, "*asd_mav/link/*")]
        growth = sum(
            s.size_diff for s in after.filter_traces(only).compare_to(before.filter_traces(only), "lineno")
        )
        assert rig.comp.steps > n
        top = after.filter_traces(only).compare_to(before.filter_traces(only), "lineno")[:3]
        assert growth / n < 4, f"{growth} B over {n} steps: {[str(s) for s in top]}"
    finally:
        rig.close()
