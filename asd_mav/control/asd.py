"""The ASD observer-form attitude controller, discrete, one independent channel per axis.

Per axis and per sample of period T (x = [angle_err, rate, (L̂)], coefficients from
:func:`asd_mav.design.channel.discrete_channel`)::

    y    = Cᵀ x                                   (virtual output)
    u    = (Dh (y − Cp xp) + Ch·xh) / (1 + Dh Dp)  (the Tustin algebraic loop, solved exactly)
    cmd  = Kᵀ x + u                               (ACTUATOR: τ = J0 cmd; RATES: rate_cmd = cmd)
    saturate τ (or rate_cmd); u_sat = τ_sat/J0 − Kᵀ x (or rate_sat − Kᵀ x)
    y_p  = Cp xp + Dp u_sat ;  d_l = y − y_p       (primary model driven by the applied u: no wind-up)
    xp ← Ap xp + Bp u_sat ;  xh ← Ah xh + Bh d_l
    L̂  ← e^{−ωT} L̂ + (1 − e^{−ωT}) τ_sat/J0       (ACTUATOR with actuator lag: ZOH of L̂' = −ωL̂ + ωJ0⁻¹τ)

``step`` holds the sample for k = round(dt/T) ∈ {1, 2, 3} periods. ``step`` uses plain floats only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from asd_mav.control.types import (
    AXES,
    AttitudeCommand,
    AttitudeSample,
    OutputMode,
    axis_internals,
    periods_to_step,
)
from asd_mav.design.channel import DiscreteChannel

#: inputs beyond these are not physical (a bad value, not a flight state) and are refused; bounded inputs keep
#: every internal state finite, so the command can never become NaN/Inf


@dataclass(frozen=True, slots=True)
class AxisPlan:
    """Everything one axis needs at runtime.

    channel: discrete coefficients; inertia_kg_m2: J0 of the axis (ACTUATOR: τ = J0 cmd, else unused);
    limit: |τ| N m (ACTUATOR) or |rate_cmd| rad/s (RATES); lag_decay: e^{−ωT} of the actuator estimate L̂
    (None: no L̂ state, x = [angle_err, rate]).
    """

    channel: DiscreteChannel
    inertia_kg_m2: float
    limit: float
    lag_decay: float | None = None


class _Axis:
    """Mutable per-axis state and the per-sample arithmetic (plain floats)."""

    __slots__ = (
        "ah",
        "ap",
        "bh",
        "bp",
        "c0",
        "c1",
        "c2",
        "ch",
        "cp",
        "dh",
        "dl",
        "dp",
        "j",
        "k0",
        "k1",
        "k2",
        "lag",
        "lag_a",
        "lag_b",
        "lhat",
        "limit",
        "loop",
        "nh",
        "u",
        "u_sat",
        "xh",
        "xp",
        "y",
    )

    def __init__(self, plan: AxisPlan) -> None:
        ch = plan.channel
        c = list(ch.c) + [0.0] * (3 - len(ch.c))
        k = list(ch.k) + [0.0] * (3 - len(ch.k))
        self.lag = plan.lag_decay is not None
        if self.lag != (len(ch.c) == 3):
            raise ValueError("AxisPlan: lag_decay must be given exactly for 3-state (actuator-lag) designs")
        self.c0, self.c1, self.c2 = c
        self.k0, self.k1, self.k2 = k
        self.ap, self.bp, self.cp, self.dp = ch.ap, ch.bp, ch.cp, ch.dp
        self.ah = ch.ah
        self.bh = ch.bh
        self.ch = ch.ch
        self.dh = ch.dh
        self.loop = ch.loop_gain
        self.nh = len(ch.bh)
        self.j = plan.inertia_kg_m2
        self.limit = plan.limit
        self.lag_a = plan.lag_decay if plan.lag_decay is not None else 0.0
        self.lag_b = 1.0 - self.lag_a
        self.reset()

    def reset(self) -> None:
        self.xp = 0.0
        self.xh = [0.0] * self.nh
        self.lhat = 0.0
        self.y = 0.0
        self.dl = 0.0
        self.u = 0.0
        self.u_sat = 0.0

    def step(self, e: float, r: float, torque: bool) -> tuple[float, bool]:
        """One period; returns (command, saturated): τ N m if ``torque`` else rate_cmd rad/s."""
        lh = self.lhat
        y = self.c0 * e + self.c1 * r + self.c2 * lh
        kx = self.k0 * e + self.k1 * r + self.k2 * lh
        xh = self.xh
        hs = 0.0
        for j in range(self.nh):
            hs += self.ch[j] * xh[j]
        xp = self.xp
        u = (self.dh * (y - self.cp * xp) + hs) * self.loop
        cmd = kx + u
        lim = self.limit
        if torque:
            out = self.j * cmd
            if out > lim:
                out, sat = lim, True
            elif out < -lim:
                out, sat = -lim, True
            else:
                sat = False
            u_sat = out / self.j - kx if sat else u
        else:
            out = cmd
            if out > lim:
                out, sat = lim, True
            elif out < -lim:
                out, sat = -lim, True
            else:
                sat = False
            u_sat = out - kx if sat else u
        dl = y - (self.cp * xp + self.dp * u_sat)
        self.xp = self.ap * xp + self.bp * u_sat
        new = [0.0] * self.nh
        for i in range(self.nh):
            row = self.ah[i]
            acc = self.bh[i] * dl
            for j in range(self.nh):
                acc += row[j] * xh[j]
            new[i] = acc
        self.xh = new
        if self.lag:
            self.lhat = self.lag_a * lh + self.lag_b * (out / self.j)
        self.y, self.dl, self.u, self.u_sat = y, dl, u, u_sat
        return out, sat


class AsdAttitudeController:
    """ASD dynamic-inversion attitude controller (implements ``AttitudeController``)."""

    def __init__(
        self, plans: Sequence[AxisPlan], output: OutputMode, period_s: float, omega0_rad_s: float = 0.0
    ) -> None:
        if len(plans) != 3:
            raise ValueError(f"AsdAttitudeController: need 3 axis plans, got {len(plans)}")
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s: must be > 0, got {period_s}")
        self._axes = [_Axis(p) for p in plans]
        self._output = output
        self._torque = output is OutputMode.ACTUATOR
        self._period_s = period_s
        self._omega0 = float(omega0_rad_s)

    @property
    def output(self) -> OutputMode:
        return self._output

    @property
    def period_s(self) -> float:
        return self._period_s

    def reset(self) -> None:
        """Back to zero state (after a gap longer than 3 periods)."""
        for a in self._axes:
            a.reset()

    def adapt(self) -> None:
        """Nothing to do after the command."""

    def step(self, sample: AttitudeSample) -> AttitudeCommand:
        """Advance round(dt/T) periods holding ``sample``; non-finite input: ValueError, state unchanged."""
        n = periods_to_step(sample, self._period_s)
        e0, e1, e2 = sample.angle_error_rad
        r0, r1, r2 = sample.rate_rad_s
        ax, ay, az = self._axes
        torque = self._torque
        for _ in range(n):
            o0, s0 = ax.step(e0, r0, torque)
            o1, s1 = ay.step(e1, r1, torque)
            o2, s2 = az.step(e2, r2, torque)
        out = (o0, o1, o2)
        internals = axis_internals(ax, ay, az)
        internals["omega0_rad_s"] = self._omega0
        if torque:
            return AttitudeCommand(out, None, (s0, s1, s2), internals)
        return AttitudeCommand(None, out, (s0, s1, s2), internals)


__all__ = ["AXES", "AsdAttitudeController", "AxisPlan"]
