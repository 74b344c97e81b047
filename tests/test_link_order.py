"""Frame order from MAVLink's sequence number: what a jittery link delivered late (asd_mav.link.order)."""

from __future__ import annotations

from asd_mav.link.order import REORDER_SPAN, REORDER_WINDOW_NS, UNNUMBERED_REPEATS, FrameOrder, sent_before

MS = 1_000_000


def test_frames_in_order_are_news_across_the_wrap() -> None:
    order = FrameOrder()
    t = 0
    for k in range(600):  # the counter wraps twice
        t += MS // 2
        assert not order.late(k % 256, t)


def test_a_frame_behind_the_newest_or_a_duplicate_is_late_and_does_not_move_it() -> None:
    order = FrameOrder()
    assert not order.late(250, 0)
    assert not order.late(3, MS)  # 250 → 3: nine ahead across the wrap
    assert order.late(252, 2 * MS)  # held back by the link: 7 behind 3
    assert order.late(3, 3 * MS)  # a duplicate
    assert order.late(3 - REORDER_SPAN + 1 + 256, 4 * MS)  # the farthest behind still called late
    assert not order.late(4, 5 * MS)  # the newest is still 3: 4 is news
    assert not order.late(6, 6 * MS)


def test_after_a_silence_or_far_from_the_newest_a_frame_is_news() -> None:
    """An autopilot that restarted numbers from 0 after a silence longer than the window; a burst of losses
    that wrapped the counter far past the span: both are news, never held for late."""
    order = FrameOrder()
    assert not order.late(10, 0)
    assert not order.late(0, REORDER_WINDOW_NS + 1)  # 10 behind, but after the window: a restart
    assert not order.late(1, REORDER_WINDOW_NS + 2)
    assert not order.late(1 - REORDER_SPAN + 256, REORDER_WINDOW_NS + 3)  # 32 behind: past the span
    assert order.late(1 - REORDER_SPAN + 256 - 1, REORDER_WINDOW_NS + 4)  # now 1 behind the new newest


def test_a_sender_that_repeats_one_number_is_not_judged_by_it() -> None:
    """A link's duplicate is late; a sender that sends every frame with the same number is soon seen as one
    that does not number them, and then no frame of it is late."""
    order = FrameOrder()
    assert not order.late(7, 0)
    assert order.late(7, MS)  # one duplicate: late
    assert order.late(7, 2 * MS)
    assert order.numbered
    assert not order.late(7, 3 * MS)  # the third repeat in a row: not numbered
    assert not order.numbered
    assert not order.late(7, 4 * MS) and not order.late(3, 5 * MS)
    fresh = FrameOrder()
    for k in range(UNNUMBERED_REPEATS * 10):  # every frame twice (a link duplicating all): still numbered
        assert not fresh.late(k, 2 * k * MS)
        assert fresh.late(k, (2 * k + 1) * MS)
    assert fresh.numbered


def test_a_frame_numbered_at_or_before_a_mark_was_sent_before_it_within_the_window() -> None:
    """An answer is judged against the newest frame seen when its request went out: numbered at or before
    it (a duplicate of an earlier answer), it was sent before the request arrived; after it, it may be the
    request's answer."""
    order = FrameOrder()
    assert order.mark() is None and not sent_before(5, order.mark(), 0)  # nothing known: not judged
    for k in range(250, 256 + 4):  # 250 … 255, 0 … 3
        order.late(k % 256, k * MS)
    mark = order.mark()
    assert mark == (3, 259 * MS)
    t = 260 * MS
    assert sent_before(3, mark, t) and sent_before(252, mark, t)  # at the mark, and behind it over the wrap
    assert sent_before((3 - REORDER_SPAN + 1) % 256, mark, t)
    assert not sent_before((3 - REORDER_SPAN) % 256, mark, t)  # past the span: not judged
    assert not sent_before(4, mark, t) and not sent_before(40, mark, t)  # after the mark
    assert not sent_before(252, mark, 259 * MS + REORDER_WINDOW_NS + 1)  # after the window: not judged
    quiet = FrameOrder()
    for k in range(UNNUMBERED_REPEATS + 1):  # a sender that does not number its frames
        quiet.late(9, k * MS)
    assert quiet.mark() is None
