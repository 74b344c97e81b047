"""The vehicle clock's judgement of a stream's stamps (pure logic, µs): steps only forward, a gap of
conflated samples is not a late sample, and a forged far-ahead stamp is still found out."""

from __future__ import annotations

from itertools import pairwise

from asd_mav.link.clock import Stamp, VehicleClock

PERIOD_US = 2000


def _clock() -> VehicleClock:
    return VehicleClock(jump_max_us=1_000_000, late_us=3 * PERIOD_US, back_samples=3)


def test_a_step_over_conflated_samples_then_a_reordered_one_never_steps_back() -> None:
    """Samples 2..7 conflated into 8 (skipped), then a straggler 3 arrives (reordered by the link): 8 is not
    taken for an outlier, 3 is old, and every stepped stamp is newer than the one before."""
    c = _clock()
    stepped = []
    for k in (0, 1):
        assert c.judge(k * PERIOD_US) is Stamp.STEP
        stepped.append(k * PERIOD_US)
    for k in range(2, 8):
        c.skip(k * PERIOD_US)
    assert c.judge(8 * PERIOD_US) is Stamp.STEP
    stepped.append(8 * PERIOD_US)
    assert c.judge(3 * PERIOD_US) is Stamp.OLD  # reordered behind the step
    assert not c.outliers
    assert c.judge(9 * PERIOD_US) is Stamp.STEP
    stepped.append(9 * PERIOD_US)
    assert all(b > a for a, b in pairwise(stepped))


def test_without_the_conflation_the_same_gap_is_late_and_its_follower_undoes_it() -> None:
    """The reference behaviour the skip changes: a real 7-period gap, then a sample far inside it — the late
    one is judged an outlier (a forged stamp) and the clock goes back to before it."""
    c = _clock()
    c.judge(0)
    c.judge(PERIOD_US)
    assert c.judge(8 * PERIOD_US) is Stamp.STEP
    assert c.judge(3 * PERIOD_US) is Stamp.STEP  # inside the gap: the late one was an outlier
    assert [o.bad_us for o in c.outliers] == [8 * PERIOD_US]


def test_a_forged_future_stamp_among_conflated_samples_does_not_move_the_stream() -> None:
    c = _clock()
    c.judge(0)
    c.skip(10_000_000)  # forged, conflated
    assert c.judge(PERIOD_US) is Stamp.STEP
    assert c.last_us == PERIOD_US and c.latest_us == PERIOD_US
