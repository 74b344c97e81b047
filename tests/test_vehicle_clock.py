"""The vehicle clock's judgement of a stream's stamps (pure logic, µs): steps only forward, a gap of
conflated samples is not a late sample, a burst of reordered samples is old, and a forged stamp ahead is still
found out."""

from __future__ import annotations

from itertools import pairwise, permutations
from math import factorial

from asd_mav.link.clock import OUTLIER_SAMPLES, Outlier, Stamp, VehicleClock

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


def test_without_the_conflation_the_same_gap_is_late_and_the_stream_going_on_behind_it_undoes_it() -> None:
    """The reference behaviour the skip changes: a real 11-period gap, then the stream goes on inside it — the
    late one is judged an outlier (a forged stamp) once ``OUTLIER_SAMPLES`` samples continue from before it;
    the clock goes back to before it and the last of them is stepped on, over the ones held."""
    c = _clock()
    c.judge(0)
    c.judge(PERIOD_US)
    assert c.judge(12 * PERIOD_US) is Stamp.STEP
    for k in range(2, 1 + OUTLIER_SAMPLES):
        assert c.judge(k * PERIOD_US) is Stamp.OLD  # held: the stream may be going on behind the late one
        assert not c.outliers
    last = (1 + OUTLIER_SAMPLES) * PERIOD_US
    assert c.judge(last) is Stamp.STEP  # the stream went on inside the gap: the late one was an outlier
    assert [o.bad_us for o in c.outliers] == [12 * PERIOD_US]
    assert c.stepped_from_us == PERIOD_US and c.held == OUTLIER_SAMPLES - 1
    assert c.judge(last + PERIOD_US) is Stamp.STEP and c.held == 0


def _stepped(order: tuple[int, ...], late: int, after: int) -> tuple[list[int], list[Outlier]]:
    """Stamps (in periods) stepped on for samples 0, 1, then ``late``, then ``order``, then ``after``."""
    c = _clock()
    stepped, outliers = [], []
    for k in (0, 1, late, *order, after):
        if c.judge(k * PERIOD_US) is Stamp.STEP:
            stepped.append(k)
        outliers += c.outliers
        c.outliers.clear()
    return stepped, outliers


def test_a_burst_let_go_after_a_14_ms_stall_in_any_order_is_old_and_never_steps_back() -> None:
    """A stalled link lets 7 samples go at once with random delays (as in a loaded CI run: 7.196 s stepped,
    then 7.184 s): the newest, period 8, arrives first and is stepped as a late sample; in each of the 720
    orders of the 6 behind it they are old and the stream steps on from 8 — only 3 of them lie more than
    late_us behind it, too few to be the stream going on behind a forged stamp."""
    for order in permutations(range(2, 8)):
        stepped, outliers = _stepped(order, 8, 9)
        assert stepped == [0, 1, 8, 9] and not outliers, order


def test_a_burst_after_a_16_ms_stall_is_called_forged_only_when_it_arrives_as_the_stream_would() -> None:
    """One period longer, 4 samples lie more than late_us behind the late one: of the 5040 orders of the 7
    behind it, the late one is undone exactly when those 4 arrive back to back and in order (4! orders, 0.5 %)
    — then one sample is stepped out of order and the stream goes on from it, never back again."""
    run = tuple(range(2, 2 + OUTLIER_SAMPLES))
    forged = 0
    for order in permutations(range(2, 9)):
        stepped, outliers = _stepped(order, 9, 10)
        i = order.index(2)
        if order[i : i + OUTLIER_SAMPLES] == run:
            forged += 1
            assert [o.bad_us for o in outliers] == [9 * PERIOD_US], order
            assert stepped[:4] == [0, 1, 9, run[-1]], order
            after = stepped[3:]
            assert after[-1] == 10 and all(b > a for a, b in pairwise(after)), order
        else:
            assert stepped == [0, 1, 9, 10] and not outliers, order
    assert forged == factorial(7 - OUTLIER_SAMPLES + 1)


def test_a_forged_late_stamp_is_found_out_through_a_reordering_link() -> None:
    """A forged stamp 0.4 s ahead, then the real stream with every pair of samples swapped by the link: the
    runs it breaks start again, and the outlier is found within a few samples; then the stream steps on."""
    ahead = 200  # periods: 0.4 s
    real = [k + 1 if k % 2 == 0 else k - 1 for k in range(2, 20)]  # 3, 2, 5, 4, ...
    stepped, outliers = _stepped(tuple(real), ahead, 20)
    assert [o.bad_us for o in outliers] == [ahead * PERIOD_US]
    assert stepped[:3] == [0, 1, ahead]
    after = stepped[3:]
    assert after[-1] == 20 and all(b > a for a, b in pairwise(after))
    assert after[0] <= 2 + 2 * OUTLIER_SAMPLES  # found within a few samples


def test_a_forged_future_stamp_among_conflated_samples_does_not_move_the_stream() -> None:
    c = _clock()
    c.judge(0)
    c.skip(10_000_000)  # forged, conflated
    assert c.judge(PERIOD_US) is Stamp.STEP
    assert c.last_us == PERIOD_US and c.latest_us == PERIOD_US
