"""The angular momentum a held setpoint gave the body beyond what the controller meant, and its return.

When samples queue up and the companion answers only the newest (conflation), or samples were lost on the
way, the vehicle held the last setpoint through the periods between, while the controller, stepped over
them on the held measurement, meant other torques there. The body got the impulse ``Σ_k (τ_held − τ_k)·T``
(N·m·s per axis) beyond what the controller meant. For ``tracked`` with its cancellation on, that is a tone
several times the disturbance frozen at one phase: one skipped sample at 650 rad/s kicks the body more than
the vibration does in a second. An actuator's lag delays an impulse but keeps its integral, so returning it
(opposite sign) over the next few periods leaves the body's angular momentum as the controller meant; what
stays is the angle the body turned between the kick and its return (≈ impulse/J times a few periods), which
the loop takes out. The controller's model is not told: on balance the body then had the torques the model
was given.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

from asd_mav.control.types import AttitudeCommand, AttitudeController, AttitudeSample

__all__ = ["HELD_MAX_PERIODS", "RETURN_PERIODS", "HoldMakeUp", "step_over_hold"]

#: a setpoint in effect longer than this many periods (or times that step back as far) is not settled: a
#: gap the controller was reset for, or times on another clock
HELD_MAX_PERIODS = 8
#: what is owed goes back at 1/RETURN_PERIODS of it a setpoint, spread over as long as the setpoint before
#: was in effect but never fewer than HELD_MAX_PERIODS / 2 periods: the vehicle keeps a share as long as it
#: keeps that setpoint (not known when it is sent), and spread so, a share held up to HELD_MAX_PERIODS is
#: returned at most twice over: what is owed shrinks at every setpoint whatever the holds. (Sized for one
#: period, a run of long holds returned it many times over, and the account grew until the torque hit its
#: limit: a flight on a busy machine lost control.)
RETURN_PERIODS = 2
#: at most this many periods of full torque are owed: a kick beyond it (a stall of tens of ms at a large
#: torque) is not chased
OWED_MAX_PERIODS = 4
#: the return is for the rare hold: while more than this share of the time (smoothed over HOLD_FILTER_S)
#: passed in holds beyond a period, nothing is returned and nothing owed — a machine that holds that often
#: is the cancellation supervisor's to judge on what the holds do (a quiet 2-core box: ≈ 0.1 %)
HOLD_SHARE_MAX = 0.02
HOLD_FILTER_S = 1.0

Torques = tuple[float, float, float]


def step_over_hold(
    ctrl: AttitudeController, sample: AttitudeSample, period_s: float, chunk: int = 1
) -> tuple[AttitudeCommand, list[Torques]]:
    """Step ``ctrl`` over ``sample.dt_s`` on the held measurement (samples skipped for ``sample``, or lost),
    ``chunk`` periods a step: the command for the last step, and the torques (N·m) it meant for each period
    before it, which no setpoint carried (empty for a rate controller). ``chunk = 1`` knows what every
    period meant; a larger chunk costs less for a long gap (at most 3: what one controller step covers)."""
    n = max(1, round(sample.dt_s / period_s))
    steps = (n - 1) // chunk  # whole chunks before the last step, which takes the rest of the gap
    meant: list[Torques] = []
    if not steps:  # no gap: the one step of every sample answered on time
        return ctrl.step(sample), meant
    whole = chunk * period_s
    one = replace(sample, dt_s=whole)
    for _ in range(steps):
        tq = ctrl.step(one).torque_nm
        if tq is not None:
            meant.extend([tq] * chunk)
    last = sample.dt_s - steps * whole
    return ctrl.step(one if math.isclose(last, whole) else replace(sample, dt_s=last)), meant


class HoldMakeUp:
    """The impulse the body is owed (N·m·s per axis): what the controller meant, a period of each command,
    less what the vehicle had, each setpoint from when it took effect to when the next did. A share of it
    goes with every setpoint (:data:`RETURN_PERIODS`), within ``±limit_nm``; what the limit keeps back stays
    owed (up to :data:`OWED_MAX_PERIODS` of full torque). Nothing is returned while holds are frequent
    (:data:`HOLD_SHARE_MAX`)."""

    def __init__(
        self, limit_nm: Torques, periods: int = RETURN_PERIODS, hold_share_max: float = HOLD_SHARE_MAX
    ) -> None:
        if periods < 1:
            raise ValueError(f"periods: must be ≥ 1, got {periods}")
        self._limit = limit_nm
        self._periods = periods
        self._share_max = hold_share_max
        #: the share of the time spent in holds beyond a period, smoothed (HOLD_FILTER_S)
        self.held_share = 0.0
        self._owed = [0.0, 0.0, 0.0]
        #: the last setpoint: the torque meant, the torque sent (N·m); None when its hold is not accounted
        self._last: tuple[Torques, Torques] | None = None
        #: when the last setpoint took effect (s), accounted or not: how long the vehicle held it
        self._effect_s: float | None = None
        self._share: Torques = (0.0, 0.0, 0.0)

    @property
    def active(self) -> bool:
        """Whether holds are rare enough to return what they give (HOLD_SHARE_MAX)."""
        return self.held_share <= self._share_max

    @property
    def owed_nm_s(self) -> Torques:
        o = self._owed
        return (o[0], o[1], o[2])

    @property
    def last_nm(self) -> Torques:
        """The torque added to the last command (N·m per axis)."""
        return self._share

    def apply(
        self, cmd: AttitudeCommand, period_s: float, effect_s: float, between: Sequence[Torques] = ()
    ) -> AttitudeCommand:
        """``cmd`` for a setpoint that takes effect at ``effect_s`` (s, any one clock), ``between`` the
        torques (N·m) the controller meant for the periods before it that no setpoint carried: the last
        setpoint's time in effect is settled, and this one carries its share of what is owed. ``cmd`` itself
        when nothing is owed (a flight whose setpoints take effect a period apart)."""
        tq = cmd.torque_nm
        if tq is None:
            self.reset()
            return cmd
        o = self._owed
        last = self._last
        bound = HELD_MAX_PERIODS * period_s
        lasts_s = period_s  # how long this setpoint is expected to be in effect: as long as the last one
        held_s = self._held(effect_s, period_s)
        if last is not None and held_s is not None:
            meant, sent = last
            lasts_s = max(period_s, held_s)
            lim = self._limit
            for i in range(3):
                v = o[i] + (meant[i] + sum(b[i] for b in between)) * period_s - sent[i] * held_s
                cap = OWED_MAX_PERIODS * lim[i] * period_s
                o[i] = min(max(v, -cap), cap)
        self._last = (tq, tq)
        self._effect_s = effect_s
        if not self.active:
            o[0] = o[1] = o[2] = 0.0
        if o == [0.0, 0.0, 0.0]:
            self._share = (0.0, 0.0, 0.0)
            return cmd
        k = 1.0 / max(self._periods * lasts_s, 0.5 * bound)
        self._share = (o[0] * k, o[1] * k, o[2] * k)
        return self.again(cmd, 0.0)

    def again(self, cmd: AttitudeCommand, later_s: float) -> AttitudeCommand:
        """``cmd`` (the last command, or a remake of it that takes effect ``later_s`` s later than said) with
        the last share added, within the limit."""
        tq, a, lim = cmd.torque_nm, self._share, self._limit
        if self._effect_s is not None:
            self._effect_s += later_s
        if tq is None or self._last is None:
            return cmd
        torque = (
            min(max(tq[0] + a[0], -lim[0]), lim[0]),
            min(max(tq[1] + a[1], -lim[1]), lim[1]),
            min(max(tq[2] + a[2], -lim[2]), lim[2]),
        )
        self._last = (tq, torque)
        if torque == tq:
            return cmd
        sat = tuple(cmd.saturated[i] or abs(torque[i]) >= lim[i] for i in range(3))
        return replace(cmd, torque_nm=torque, saturated=(sat[0], sat[1], sat[2]))

    def skip(self, effect_s: float, period_s: float) -> None:
        """A setpoint taking effect at ``effect_s`` whose gap is not accounted (the periods between were not
        stepped one at a time): the hold counts towards how often holds come; what is owed is let go."""
        self._held(effect_s, period_s)
        self.reset()
        self._effect_s = effect_s  # the next hold is measured from this one's

    def _held(self, effect_s: float, period_s: float) -> float | None:
        """How long the last setpoint was in effect (s) if it is known and settles (within
        ``HELD_MAX_PERIODS``), counted towards how often holds come; None otherwise."""
        since = self._effect_s
        bound = HELD_MAX_PERIODS * period_s
        if since is None or not -bound < effect_s - since < bound:
            return None
        held_s = max(0.0, effect_s - since)
        if held_s > 0.0:
            w = min(1.0, held_s / HOLD_FILTER_S)
            self.held_share += w * (max(0.0, held_s - period_s) / held_s - self.held_share)
        return held_s

    def reset(self) -> None:
        """Forget what is owed and the last setpoint (not how often holds come: that is the machine's)."""
        self._owed = [0.0, 0.0, 0.0]
        self._last = None
        self._effect_s = None
        self._share = (0.0, 0.0, 0.0)
