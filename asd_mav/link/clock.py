"""The vehicle's clock as seen in its sensor stamps: forward jumps, late samples, outliers, going back.

One object judges every stamp of a stream (µs since the vehicle's boot), for the link session (the vehicle
time its watchdogs and logs use) and for the companion loop (which samples to step a controller on):

- a forward jump of more than ``jump_max_us`` is believed only once a second sample continues from it (a
  real gap); if the stream goes on at the old times it was an outlier;
- a late sample (more than ``late_us`` after the previous) is stepped at once. If the stream then goes on
  from the previous one instead — a run of ``OUTLIER_SAMPLES`` samples, each newer than the one before and
  at most ``late_us`` after it, all more than ``late_us`` behind the late one — the late one was an outlier
  (a forged stamp) and the stream's clock is restored; the last of the run is stepped on (``held``: the
  others, answered as old). A sample newer than the late one ends the doubt. Samples a jittery link
  reordered, or a burst a stalled link let go at once, are old: their order among themselves is random, so
  they seldom make such a run, while a forged stamp is followed by the whole stream;
- back by more than ``late_us`` for ``back_samples`` samples in a row (not going back among themselves): the
  autopilot restarted or its clock is broken.

Pure logic: no I/O, no wall clock.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

# The run of samples that shows a late stamp was forged: ascending, each within ``late_us`` of the one before,
# none arriving close behind the late one (which only reordering explains). A burst a stalled link lets go in
# random order makes one seldom: never for a 14 ms stall, 0.5 % of orders for 16 ms, 3 % for 20 ms, where any
# undone stamp was a sample reordered, stepped once out of order. A forged stamp costs this many samples
# minus one answered without a step (more when the link reorders the stream behind it).
OUTLIER_SAMPLES = 4


class Stamp(enum.Enum):
    """What a sample's stamp is, against the stream so far."""

    STEP = "accepted"  # the stream moved on: step on it
    REPEATED = "repeated"  # the previous stamp again
    OLD = "old_time"  # behind the stream (reordered, resent)
    UNCONFIRMED_JUMP = "unconfirmed_jump"  # far ahead, not yet confirmed by a second sample
    WENT_BACK = "went_back"  # the clock went back for good (restart or clock fault)


@dataclass(frozen=True, slots=True)
class Outlier:
    """A stamp accepted when it came, found later to be an outlier: ``bad_us`` ignored, ``at_us`` the next."""

    bad_us: int
    at_us: int


class VehicleClock:
    """Judges the stamps of one stream (see the module docstring); ``latest_us`` never jumps unconfirmed."""

    def __init__(self, *, jump_max_us: float, late_us: float = 0.0, back_samples: int = 0) -> None:
        self._jump_us = jump_max_us
        self._late_us = late_us
        self._back_samples = back_samples
        self.last_us: int | None = None  # the stamp last stepped on (restored after an outlier)
        self.stepped_from_us: int | None = None  # the stamp the last STEP moved on from
        self.latest_us = 0  # the newest believed stamp: never goes back (restarts are :meth:`judge`'s)
        self.jump_candidate_us: int | None = None  # a stamp far ahead, not yet confirmed
        self.jumps_ignored = 0  # forward jumps not (yet) believed, by :meth:`advance`
        self.outliers: list[Outlier] = []  # found by the last :meth:`judge` (the caller logs and clears)
        self.held = 0  # samples answered as old behind the outlier the last STEP undid (0: none undone)
        self._late_memo: tuple[int, int] | None = None  # (previous stamp, late stamp) of the last late sample
        self._run: tuple[int, int] | None = None  # (newest stamp, count) of the stream going on behind it
        self._back: tuple[int, int] | None = None  # (latest stamp, count) of samples in a row gone back
        self._skip_us: int | None = None  # the newest sample conflated since the last step (not stepped on)

    def set_period(self, late_us: float) -> None:
        """A new loop period (the negotiated rate): samples later than ``late_us`` µs are late from now on."""
        self._late_us = late_us

    def skip(self, t_us: int) -> None:
        """A sample conflated into a newer one: the stream reached ``t_us`` although nothing steps on it, so
        the next step over the gap is not a late sample (whose next-but-one would otherwise be judged
        against it)."""
        if self.last_us is not None and t_us > max(self.last_us, self._skip_us or 0):
            self._skip_us = t_us

    def advance(self, t_us: int) -> None:
        """Move :attr:`latest_us` on to ``t_us`` unless it is behind or an unconfirmed forward jump."""
        last = self.latest_us
        if t_us <= last:
            return
        if last == 0 or t_us - last <= self._jump_us:
            self.latest_us = t_us
            self.jump_candidate_us = None
            return
        cand = self.jump_candidate_us
        if cand is not None and cand < t_us <= cand + self._jump_us:
            self.latest_us = t_us  # a sustained jump: the stream really moved on (a link gap)
            self.jump_candidate_us = None
            return
        if cand is None or t_us != cand:
            self.jumps_ignored += 1
        self.jump_candidate_us = t_us

    def judge(self, t_us: int) -> Stamp:
        """Classify ``t_us`` (module docstring); STEP moves :attr:`last_us` to it, from
        :attr:`stepped_from_us` (the stamp stepped on before, after any outlier was undone)."""
        self.held = 0
        verdict = self._judge(t_us)
        if verdict is Stamp.STEP:
            self.stepped_from_us = self.last_us
            self.last_us = t_us
            if t_us > self.latest_us:
                self.latest_us = t_us
        return verdict

    def _judge(self, t_us: int) -> Stamp:
        last = self.last_us
        if last is None:
            return Stamp.STEP
        cand = self.jump_candidate_us
        if cand is not None:
            self.jump_candidate_us = None
            if cand < t_us <= cand + self._jump_us:
                return Stamp.STEP  # the stream moved on: a real gap (stepped as a late sample)
            if last < t_us < cand:
                self.outliers.append(Outlier(cand, t_us))
        late = self._late_memo
        if late is not None:
            held = self._behind_late(t_us, late)
            if held is not None:
                return held
            last = self.last_us  # (the previous stamp, if the late one was undone)
            assert last is not None
        d = t_us - last
        if d > self._jump_us:
            self.jump_candidate_us = t_us
            return Stamp.UNCONFIRMED_JUMP
        if d > 0:
            self._back = None
            skip, self._skip_us = self._skip_us, None
            if t_us - max(last, skip or last) > self._late_us:
                self._late_memo = (last, t_us)
                self._run = None
            return Stamp.STEP
        if d < -self._late_us:
            prev = self._back
            n = prev[1] + 1 if prev is not None and t_us >= prev[0] else 1
            self._back = (t_us, n)
            if n >= self._back_samples:
                return Stamp.WENT_BACK
        else:
            self._back = None
        return Stamp.REPEATED if t_us == last else Stamp.OLD

    def _behind_late(self, t_us: int, late: tuple[int, int]) -> Stamp | None:
        """``t_us`` after a late sample ``late`` = (previous, late stamp): OLD while the stream may be going
        on behind the late one, or None to judge it as usual (the doubt is over: newer than the late one, or
        the run is long enough — then the late one is an outlier and the clock goes back to before it)."""
        prev, bad = late
        if t_us > bad:
            self._late_memo = self._run = None  # the late sample was real
            return None
        if not prev < t_us < bad:
            return None  # behind the previous: old (or the clock going back)
        if t_us >= bad - self._late_us:
            self._run = None  # close behind the late one: the link reordered it, not the stream going on
            return None
        run = self._run
        newest, n = run if run is not None else (prev, 0)
        if t_us <= newest:
            return Stamp.OLD  # reordered behind the run
        n = n + 1 if t_us - newest <= self._late_us else 1
        if n < OUTLIER_SAMPLES:
            self._run = (t_us, n)
            return Stamp.OLD
        self._late_memo = self._run = None
        self.outliers.append(Outlier(bad, t_us))
        self.last_us = prev
        self.held = n - 1
        self._skip_us = newest  # the step from ``prev`` covers the held samples: it is not late
        return None
