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

__all__ = ["RETURN_PERIODS", "HoldMakeUp", "step_over_hold"]

#: what is owed is returned at 1/RETURN_PERIODS of it a setpoint (a geometric return: half a setpoint at 2):
#: the sooner, the less the body turns before it (in the axis simulation returning a hold's impulse in one
#: period leaves 0.6–0.9× the angle of two, in four 1.3–1.7×), and at 2 one period's share stays near the
#: size of the torque held for a hold of a few periods
RETURN_PERIODS = 2
#: a setpoint in effect longer than this many periods (or times that step back as far) is not settled: a
#: gap the controller was reset for, or times on another clock
HELD_MAX_PERIODS = 16
#: at most this many periods of full torque are owed: a kick beyond it (a stall of tens of ms at a large
#: torque) is not chased
OWED_MAX_PERIODS = 4

Torques = tuple[float, float, float]


def step_over_hold(
    ctrl: AttitudeController, sample: AttitudeSample, period_s: float
) -> tuple[AttitudeCommand, list[Torques]]:
    """Step ``ctrl`` one period at a time over ``sample.dt_s`` on the held measurement (samples skipped for
    ``sample``, or lost): the command for the last period, and the torques (N·m) it meant for the periods
    before, which no setpoint carried (empty for a rate controller)."""
    n = max(1, round(sample.dt_s / period_s))
    one = replace(sample, dt_s=period_s)
    meant: list[Torques] = []
    for _ in range(n - 1):
        tq = ctrl.step(one).torque_nm
        if tq is not None:
            meant.append(tq)
    last = sample.dt_s - (n - 1) * period_s
    return ctrl.step(one if n > 1 and math.isclose(last, period_s) else replace(sample, dt_s=last)), meant


class HoldMakeUp:
    """The impulse the body is owed (N·m·s per axis): what the controller meant, a period of each command,
    less what the vehicle had, each setpoint from when it took effect to when the next did. A share of it
    goes with every setpoint — 1/RETURN_PERIODS of it over as long as the setpoint before was in effect (a
    period, or longer through a run of holds) — within ``±limit_nm``; what the limit keeps back stays owed
    (up to :data:`OWED_MAX_PERIODS` of full torque)."""

    def __init__(self, limit_nm: Torques, periods: int = RETURN_PERIODS) -> None:
        if periods < 1:
            raise ValueError(f"periods: must be ≥ 1, got {periods}")
        self._limit = limit_nm
        self._periods = periods
        self._owed = [0.0, 0.0, 0.0]
        #: the last setpoint: the torque meant, the torque sent (N·m), when it takes effect (s)
        self._last: tuple[Torques, Torques, float] | None = None
        self._share: Torques = (0.0, 0.0, 0.0)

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
        if last is not None and -bound < effect_s - last[2] < bound:
            meant, sent, since = last
            held_s = max(0.0, effect_s - since)
            lasts_s = max(period_s, held_s)
            lim = self._limit
            for i in range(3):
                v = o[i] + (meant[i] + sum(b[i] for b in between)) * period_s - sent[i] * held_s
                cap = OWED_MAX_PERIODS * lim[i] * period_s
                o[i] = min(max(v, -cap), cap)
        self._last = (tq, tq, effect_s)
        if o == [0.0, 0.0, 0.0]:
            self._share = (0.0, 0.0, 0.0)
            return cmd
        # A share sized for one period but held for several would be returned several times over, and the
        # next settling would owe it back larger: through a run of long holds that grows without bound.
        # Sized for as long as the last setpoint was in effect, it is returned once if this one is too.
        k = 1.0 / (self._periods * lasts_s)
        self._share = (o[0] * k, o[1] * k, o[2] * k)
        return self.again(cmd, 0.0)

    def again(self, cmd: AttitudeCommand, later_s: float) -> AttitudeCommand:
        """``cmd`` (the last command, or a remake of it that takes effect ``later_s`` s later than said) with
        the last share added, within the limit."""
        tq, a, lim = cmd.torque_nm, self._share, self._limit
        if tq is None or self._last is None:
            return cmd
        torque = (
            min(max(tq[0] + a[0], -lim[0]), lim[0]),
            min(max(tq[1] + a[1], -lim[1]), lim[1]),
            min(max(tq[2] + a[2], -lim[2]), lim[2]),
        )
        self._last = (tq, torque, self._last[2] + later_s)
        if torque == tq:
            return cmd
        sat = tuple(cmd.saturated[i] or abs(torque[i]) >= lim[i] for i in range(3))
        return replace(cmd, torque_nm=torque, saturated=(sat[0], sat[1], sat[2]))

    def reset(self) -> None:
        self._owed = [0.0, 0.0, 0.0]
        self._last = None
        self._share = (0.0, 0.0, 0.0)
