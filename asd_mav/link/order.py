"""Which of the autopilot's frames a link delivered late, from MAVLink's 8-bit sequence number.

A sender numbers every frame it sends on a link (``seq``, modulo 256). A jittery link (UDP over a radio or a
cellular modem, a router with several paths) can reorder or duplicate datagrams, so a frame can arrive after
newer ones. For a sensor sample the stamp says so (:mod:`asd_mav.link.clock`); a HEARTBEAT has no stamp, and
an old one taken as news says "disarmed" or "not offboard" about a vehicle that has moved on (measured: the
SITL's HEARTBEAT "OFFBOARD, disarmed", sent 1.3 ms before "OFFBOARD, armed", came second through a link with
p99 5 ms of jitter, and the companion stopped commanding at the take-off).

A frame is **late** when it is at most ``REORDER_SPAN - 1`` numbers behind the newest one seen (0: a
duplicate) and that newest one came less than ``REORDER_WINDOW_NS`` ago. Anything else is news: a frame after
a longer silence (an autopilot that restarted numbers from 0), or one far from the newest (a burst of losses
wrapped the counter). So a frame is wrongly called late only if more than 256 − ``REORDER_SPAN`` of the
sender's frames were lost within ``REORDER_WINDOW_NS``; at the 1100 frames/s of a 500 Hz sensor stream the
window holds 55.

A sender that does not number its frames (the same ``seq`` on every one: a MAVLink implementation that packs
without counting) would make every frame a duplicate; after ``UNNUMBERED_REPEATS`` repeats in a row (a link
duplicates a datagram once, not three times) no frame of it is called late again.

An answer (COMMAND_ACK, PARAM_VALUE) is judged against its request: a frame numbered at or before the newest
frame the companion had from the sender when it sent the request was sent before the request reached the
sender, so it answers an earlier request (a duplicated or reordered ACK of the same command), not this one
(:meth:`FrameOrder.mark`, :func:`sent_before`).

Pure logic: no I/O, no clock of its own (times are the caller's monotonic ns).
"""

from __future__ import annotations

__all__ = ["REORDER_SPAN", "REORDER_WINDOW_NS", "UNNUMBERED_REPEATS", "FrameOrder", "Mark", "sent_before"]

#: a frame this many sequence numbers or fewer behind the newest (exclusive) can be one the link held back
REORDER_SPAN = 32
#: ... if the newest came at most this long before it (ns): reordering is a matter of the link's jitter
REORDER_WINDOW_NS = 50_000_000
#: this many repeats of one sequence number in a row: the sender does not number its frames
UNNUMBERED_REPEATS = 3

#: the newest sequence number seen from a sender and when it was received (monotonic ns)
Mark = tuple[int, int]


class FrameOrder:
    """The newest sequence number of one sender's frames, and whether a frame is late against it."""

    __slots__ = ("_last", "_newest", "_newest_ns", "_repeats", "numbered")

    def __init__(self) -> None:
        self._newest: int | None = None
        self._newest_ns = 0
        self._last = -1  # the previous frame's number, and how many times in a row it came
        self._repeats = 0
        self.numbered = True  # False: the sender repeats one number (no frame is called late)

    def late(self, seq: int, mono_ns: int) -> bool:
        """Whether the frame numbered ``seq`` (0…255), received at ``mono_ns``, came after newer ones (or is
        a duplicate); if not, it is the newest from now on."""
        seq &= 0xFF
        if seq == self._last:
            self._repeats += 1
            if self._repeats >= UNNUMBERED_REPEATS:
                self.numbered = False
        else:
            self._last, self._repeats = seq, 0
        newest = self._newest
        if self.numbered and newest is not None and _behind(seq, newest, self._newest_ns, mono_ns):
            return True
        self._newest, self._newest_ns = seq, mono_ns
        return False

    def mark(self) -> Mark | None:
        """The newest frame's number and receipt time, to judge later frames by (:func:`sent_before`); None
        while no frame is known or when the sender does not number its frames."""
        if self._newest is None or not self.numbered:
            return None
        return self._newest, self._newest_ns


def sent_before(seq: int, mark: Mark | None, mono_ns: int) -> bool:
    """Whether the frame numbered ``seq``, received at ``mono_ns``, was numbered at or before the frame of
    ``mark`` (so sent before it), judged only within ``REORDER_WINDOW_NS`` of the mark's receipt (later, the
    8-bit counter may have wrapped: not judged, False)."""
    return mark is not None and _behind(seq, mark[0], mark[1], mono_ns)


def _behind(seq: int, newest: int, newest_ns: int, mono_ns: int) -> bool:
    """``seq`` at most ``REORDER_SPAN - 1`` numbers behind ``newest`` (received at ``newest_ns``), and
    ``mono_ns`` within ``REORDER_WINDOW_NS`` of it."""
    return mono_ns - newest_ns <= REORDER_WINDOW_NS and (newest - seq) & 0xFF < REORDER_SPAN
