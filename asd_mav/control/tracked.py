"""``--controller tracked``: ASD with an exact sampled primary system and a band-pass that follows the rotors.

Per axis and period T (coefficients from :mod:`asd_mav.design.tracked`; plain floats)::

    y    = c0 e + c1 r                         body-only virtual output (e angle error rad, r rate rad/s)
    d_l  = y − Cm xm                           primary system M(z): ZOH plant with lag, delay, −kᵀm
    d_p  = r − Cr xm                           the same for the body rate (reference steps do not reach it)
    u    = −(F1 d_l + Σ_i (α_i yq_i + β_i yq_i⁻))   yq_i = Q2(z; ϖ_i) d_p (coupled-form band-pass)
    τ    = J0 (u − k0 e − k1 r), saturated to ±limit;   u_sat = τ_sat/J0 + k0 e + k1 r
    xm  ← Am xm + Bm u_sat                      (the model sees the applied input: no wind-up)

The centre ϖ is the measured mean rotor speed (``AttitudeSample.rotor_speed_rad_s``) through a first-order
low-pass (``rotor_filter_s``), clamped to ``[omega_min, omega_max]``; without telemetry it stays at the
nominal ω0. When ϖ moves, the band-passes are retuned in place (their coupled-form state keeps its meaning,
see :mod:`asd_mav.design.tracking`) and (α, β) are re-solved so that ``1 − M F = 0`` at the new ϖ.
Yaw uses the same structure without band-pass (the lift fluctuation does not reach yaw).

Timing (:mod:`asd_mav.control.supervisor`): with a measured sample-to-effect delay
(``AttitudeSample.delay_s``) the band-pass branch of the torque is advanced by ϖΔ, Δ = the smoothed delay
− the designed ``delay_samples``·T (bounded), through (α, β) re-solved with that lead, and each sample's
own deviation δ from it (the sample's age and our hold vary from sample to sample) by a further rotation of
the branch's tone by ϖδ (bounded by ``DEVIATION_MAX_S``; exact for the tone, from the two band-pass samples
the branch is made of). The model M keeps the command it was designed for (the plant gets the advanced one
Δ + δ late: the same). The timing spread the supervisor judges is what the rotation leaves. The branch's
gain g ∈ [0, 1] (in the sum above: Σ → g Σ) comes from the supervisor, which fades it out when it does
harm. With ``delay_s`` None and a cancellation that works the gain stays 1.0 and nothing is advanced.
Only ACTUATOR output: an 80 Hz cancellation cannot be passed through an autopilot's rate loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from operator import mul

from asd_mav.control.supervisor import (
    ADVANCE_MAX_S,
    DELAY_FILTER_S,
    SIDE_BAND,
    DelayEstimate,
    HarmonicSupervisor,
    LowBand,
    ModelErrorBand,
)
from asd_mav.control.types import (
    AttitudeCommand,
    AttitudeSample,
    ControlLimits,
    OutputMode,
    axis_internals,
    periods_to_step,
    saturate,
)
from asd_mav.design.config import AxisModel, ControllerConfig, TrackedConfig, axis_design
from asd_mav.design.tracked import TrackedAxisDesign, TrackedAxisParams, design_tracked_axis
from asd_mav.design.tracking import (
    CoupledForm,
    ResonatorState,
    RotorSpeedTracker,
    bandpass_coefficients,
    coupled_form,
)
from asd_mav.errors import ConfigError

__all__ = [
    "OMEGA_MAX_RAD_S",
    "OMEGA_MIN_RAD_S",
    "TrackedAttitudeController",
    "build_tracked",
    "tracked_axis_params",
    "tracked_from_config",
]


#: the band-pass centre follows the measured rotor speed within [OMEGA_MIN_RAD_S, OMEGA_MAX_RAD_S] (rad/s),
#: widened to include the nominal ω0: below, the lift harmonic is too weak to matter; above, no multicopter
OMEGA_MIN_RAD_S = 150.0
OMEGA_MAX_RAD_S = 1200.0

_DEFAULT_RUNTIME = TrackedConfig()

#: a sample's delay further than this (s) from the smoothed one is a stall, not timing to correct: that
#: sample's command goes without the band-pass branch (a tone of unknown phase would add to the one it is
#: meant to cancel, at several times its size), and what is beyond counts as spread
DEVIATION_MAX_S = 0.002


def _rotated(sent: float, quad: tuple[float, float], yq: float, yp: float, psi: float) -> float:
    """A sent branch tone ``sent`` = α yq + β yq⁻ taken ``psi`` (rad) later, by its quarter-period partner
    ``quad`` (:meth:`_Axis._quadrature`)."""
    a_q, b_q = quad
    return math.cos(psi) * sent - math.sin(psi) * (a_q * yq + b_q * yp)


@dataclass(frozen=True, slots=True)
class _Tuning:
    """One axis design retuned to the centre ϖ: computed once, taken by every axis of that design."""

    omega0_rad_s: float
    freqs: tuple[float, ...]  # the cancel frequencies (rad/s)
    forms: tuple[CoupledForm, ...]  # their band-passes
    gains: tuple[tuple[float, float], ...]  # (α, β) at each, no lead
    centre: CoupledForm | None  # the supervisor's monitors at ϖ and SIDE_BAND·ϖ (None: the axis has none)
    side: CoupledForm | None


class _Axis:
    """Mutable state of one axis and its per-sample arithmetic (plain floats)."""

    __slots__ = (
        "am",
        "bm",
        "c0",
        "c1",
        "cm",
        "cr",
        "des",
        "dl",
        "dp",
        "f1_n0",
        "f1_neg_d1",
        "f1_x",
        "gains",
        "gains_out",
        "h",
        "j",
        "k0",
        "k1",
        "last",
        "limit",
        "mon_d",
        "mon_r",
        "mon_s",
        "nm",
        "quad",
        "res",
        "tone_d",
        "tone_r",
        "tone_s",
        "u",
        "u_sat",
        "xf",
        "xm",
        "y",
        "yq_prev",
    )

    def __init__(self, des: TrackedAxisDesign, limit_nm: float, omega0_rad_s: float) -> None:
        p = des.params
        self.des = des
        self.c0, self.c1 = p.c_output
        self.k0, self.k1 = p.k_state_feedback
        self.j = p.inertia_kg_m2
        self.limit = limit_nm
        self.am = des.model_a
        self.bm = des.model_b
        self.cm = des.model_c
        self.cr = des.model_c_rate
        self.nm = len(des.model_b)
        self.f1_n0, n1 = des.f1_num
        self.f1_x = n1 - self.f1_n0 * des.f1_d1  # F1's state gain (n1 − n0 d1)
        self.f1_neg_d1 = -des.f1_d1
        freqs = des.cancel_frequencies(omega0_rad_s)
        self.res = [ResonatorState(w, des.dt_s, p.q) for w in freqs]
        self.gains = des.resonator_gains(omega0_rad_s)
        self.gains_out = self.gains
        self.quad = self._quadrature()
        #: the last step's sent command before its branch: (f_low, k0 e + k1 r, g, dev_s, (yq, yq⁻) each)
        self.last: tuple[float, float, float, float, tuple[tuple[float, float], ...]] | None = None
        # the supervisor's view of the tone at the centre: disturbance (d_p) and what the body keeps (r)
        self.mon_d = ResonatorState(omega0_rad_s, des.dt_s, p.q) if freqs else None
        self.mon_r = ResonatorState(omega0_rad_s, des.dt_s, p.q) if freqs else None
        self.mon_s = ResonatorState(SIDE_BAND * omega0_rad_s, des.dt_s, p.q) if freqs else None
        self.reset()

    def reset(self) -> None:
        self.xm = [0.0] * self.nm
        self.xf = 0.0
        for r in self.res:
            r.reset()
        self.yq_prev = [0.0] * len(self.res)
        self.y = self.dl = self.dp = self.u = self.u_sat = self.h = 0.0
        self.tone_d = self.tone_r = self.tone_s = 0.0
        for m in (self.mon_d, self.mon_r, self.mon_s):
            if m is not None:
                m.reset()

    def tuning(self, omega0_rad_s: float) -> _Tuning:
        """What retuning this axis's design to the centre ``omega0_rad_s`` (rad/s) gives (no state)."""
        des = self.des
        dt, q = des.dt_s, des.params.q
        freqs = des.cancel_frequencies(omega0_rad_s)
        forms = tuple(coupled_form(bandpass_coefficients(w, dt, q)) for w in freqs)
        centre = side = None
        if self.mon_d is not None:
            centre = coupled_form(bandpass_coefficients(omega0_rad_s, dt, q))
            side = coupled_form(bandpass_coefficients(SIDE_BAND * omega0_rad_s, dt, q))
        return _Tuning(omega0_rad_s, freqs, forms, des.resonator_gains(omega0_rad_s), centre, side)

    def retune(self, t: _Tuning) -> None:
        """Take the band-passes, gains and monitors of ``t`` (:meth:`tuning` of an equal design); the lead
        is the caller's (:meth:`lead`)."""
        if len(t.freqs) != len(self.res):  # a harmonic crossed the Nyquist guard: rebuild that set
            self.res = [ResonatorState(w, self.des.dt_s, self.des.params.q) for w in t.freqs]
            self.yq_prev = [0.0] * len(self.res)
        else:
            for r, w, cf in zip(self.res, t.freqs, t.forms, strict=True):
                r.set_form(w, cf)
        self.gains = t.gains
        if t.centre is not None and t.side is not None:
            for m in (self.mon_d, self.mon_r):
                if m is not None:
                    m.set_form(t.omega0_rad_s, t.centre)
            if self.mon_s is not None:
                self.mon_s.set_form(SIDE_BAND * t.omega0_rad_s, t.side)

    def lead_gains(self, omega0_rad_s: float, advance_s: float) -> tuple[tuple[float, float], ...] | None:
        """(α, β) leading the band-pass branch of the torque by ``advance_s`` (s) at each cancel frequency;
        None for no lead."""
        return self.des.resonator_gains(omega0_rad_s, advance_s=advance_s) if advance_s else None

    def lead(self, gains_out: tuple[tuple[float, float], ...] | None) -> None:
        """Send the band-pass branch with ``gains_out`` (:meth:`lead_gains`; None: the unled gains)."""
        self.gains_out = self.gains if gains_out is None else gains_out
        self.quad = self._quadrature()

    def _quadrature(self) -> tuple[tuple[float, float], ...]:
        """Per resonator, (a_q, b_q) with ``a_q yq + b_q yq⁻`` the sent branch's tone a quarter period on:
        for a tone at the centre ω, α yq + β yq⁻ = Re(W) with W = Z e^{jωkT} (α + β e^{−jωT}), and this is
        Im(W), so the tone ψ later is cos ψ · Re(W) − sin ψ · Im(W)."""
        out = []
        for res, (a, b) in zip(self.res, self.gains_out, strict=True):
            wt = res.omega0_rad_s * self.des.dt_s
            cw, sw = math.cos(wt), math.sin(wt)
            re, im = a + b * cw, -b * sw
            out.append((im - re * cw / sw, re / sw))
        return tuple(out)

    def step(self, e: float, r: float, g: float, dev_s: float = 0.0) -> tuple[float, bool]:
        """One period: torque N·m and whether it saturated; ``g`` the band-pass branch's gain (0…1),
        ``dev_s`` how much later than the lead assumes this command takes effect (s: the sent branch's tone
        is rotated by ω·dev_s)."""
        y = self.c0 * e + self.c1 * r
        xm = self.xm
        dl = y - sum(map(mul, self.cm, xm))
        dp = r - sum(map(mul, self.cr, xm))
        xf = self.xf
        f = self.f1_n0 * dl + self.f1_x * xf
        self.xf = self.f1_neg_d1 * xf + dl
        prev = self.yq_prev
        gains, gains_out = self.gains, self.gains_out
        rotated = dev_s != 0.0
        advanced = rotated or gains_out is not gains
        f_low = f
        fo = f
        samples = []
        for i, (res, (alpha, beta)) in enumerate(zip(self.res, gains, strict=True)):
            yq = res.step(dp)
            yp = prev[i]
            samples.append((yq, yp))
            f += g * (alpha * yq + beta * yp)
            if advanced:
                a_out, b_out = gains_out[i]
                sent = a_out * yq + b_out * yp
                if rotated:
                    sent = _rotated(sent, self.quad[i], yq, yp, res.omega0_rad_s * dev_s)
                fo += g * sent
            prev[i] = yq
        if not advanced:
            fo = f
        if self.mon_d is not None and self.mon_r is not None and self.mon_s is not None:
            self.tone_d = self.mon_d.step(dp)
            self.tone_r = self.mon_r.step(r)
            self.tone_s = self.mon_s.step(dp)
        self.h = f_low - fo  # the band-pass branch's share of u (sent)
        u = -fo
        kx = self.k0 * e + self.k1 * r
        tau = self.j * (u - kx)
        lim = self.limit
        sat = False
        if tau > lim:
            tau, sat = lim, True
        elif tau < -lim:
            tau, sat = -lim, True
        u_sat = tau / self.j + kx if sat else u
        self.last = (f_low, kx, g, dev_s, tuple(samples))
        # the model sees the command it was designed for: the sent one without the lead, cut as it was cut
        u_model = -f + (u_sat - u) if advanced else u_sat
        self.xm = [sum(map(mul, row, xm)) + b * u_model for row, b in zip(self.am, self.bm, strict=True)]
        self.y, self.dl, self.dp, self.u, self.u_sat = y, dl, dp, u, u_sat
        return tau, sat

    def retimed(self, late_s: float) -> tuple[float, bool] | None:
        """The last step's torque (N·m) and saturation as sent ``late_s`` (s) later than its ``dev_s`` said:
        its branch tone rotated that much further. None before a step; the state does not change."""
        last = self.last
        if last is None:
            return None
        f_low, kx, g, dev_s, samples = last
        fo = f_low
        dev = dev_s + late_s
        branch = zip(self.res, self.gains_out, self.quad, samples, strict=True)
        for res, (a_out, b_out), quad, (yq, yp) in branch:
            fo += g * _rotated(a_out * yq + b_out * yp, quad, yq, yp, res.omega0_rad_s * dev)
        return saturate(self.j * (-fo - kx), self.limit)


class TrackedAttitudeController:
    """Implements ``AttitudeController`` (ACTUATOR output: body torques N·m)."""

    def __init__(
        self,
        designs: tuple[TrackedAxisDesign, TrackedAxisDesign, TrackedAxisDesign],
        limits: ControlLimits,
        omega0_rad_s: float,
        tracked: TrackedConfig,
    ) -> None:
        if not (math.isfinite(omega0_rad_s) and omega0_rad_s > 0.0):
            raise ConfigError("omega0_rad_s", f"must be > 0, got {omega0_rad_s}")
        self._period_s = designs[0].dt_s
        self._axes = [_Axis(d, limits.torque_max_nm[i], omega0_rad_s) for i, d in enumerate(designs)]
        # axes of equal design (roll and pitch of a symmetric frame) share one retune computation
        groups: list[list[_Axis]] = []
        for a in self._axes:
            g = next((g for g in groups if g[0].des == a.des), None)
            if g is None:
                groups.append([a])
            else:
                g.append(a)
        self._groups = tuple(tuple(g) for g in groups)
        self._design_delay_s = designs[0].params.delay_samples * self._period_s
        self._delay = DelayEstimate()
        self._supervisor = HarmonicSupervisor()
        self._low = (LowBand(), LowBand())
        self._band = (ModelErrorBand(self._period_s), ModelErrorBand(self._period_s))
        self._advance_s = 0.0
        self._left_var = 0.0  # the delay's deviation beyond DEVIATION_MAX_S, smoothed mean square (s²)
        self._last_cmd: AttitudeCommand | None = None  # the last command made with a measured delay
        # (rotor speed rad/s, dt s, delay s) of the last sample, not yet followed (:meth:`adapt`)
        self._pending: tuple[float | None, float, float | None] | None = None
        self._tracker = RotorSpeedTracker(
            omega0_rad_s,
            tracked.rotor_filter_s,
            min(OMEGA_MIN_RAD_S, omega0_rad_s),
            max(OMEGA_MAX_RAD_S, omega0_rad_s),
            tracked.retune_threshold_rad_s,
        )

    @property
    def output(self) -> OutputMode:
        return OutputMode.ACTUATOR

    @property
    def period_s(self) -> float:
        return self._period_s

    @property
    def designs(self) -> tuple[TrackedAxisDesign, ...]:
        """The (roll, pitch, yaw) designs, for analysis (``design.lti(ϖ)``)."""
        return tuple(a.des for a in self._axes)

    @property
    def omega0_rad_s(self) -> float:
        """The centre the band-passes are tuned to now (rad/s)."""
        return self._tracker.centre_rad_s

    @property
    def harmonic_gain(self) -> float:
        """The band-pass branch's gain now (0…1, the supervisor's)."""
        return self._supervisor.gain

    def reset(self) -> None:
        """Zero state; the centre goes back to the nominal ω0 until telemetry arrives. What it has learnt of
        the link stays: the delay estimate and the advance, and the supervisor's verdict (a branch faded out
        for its timing or its harm stays out through a reset for a late sample;
        ``HarmonicSupervisor.restart``). The last sample is followed first (:meth:`adapt`)."""
        self.adapt()
        for a in self._axes:
            a.reset()
        self._supervisor.restart()
        for lb in self._low:
            lb.reset()
        for mb in self._band:
            mb.reset()
        if self._tracker.reset():
            self._retune()

    def _retune(self) -> None:
        w = self._tracker.centre_rad_s
        for group in self._groups:
            t = group[0].tuning(w)
            for a in group:
                a.retune(t)
        self._lead()

    def _lead(self) -> None:
        """Lead every axis's band-pass branch by ``_advance_s`` at the current centre."""
        w = self._tracker.centre_rad_s
        for group in self._groups:
            out = group[0].lead_gains(w, self._advance_s)
            for a in group:
                a.lead(out)

    def _follow_delay(self, delay_s: float, dt_s: float) -> None:
        """Smooth the measured delay; re-solve the lead when it moved by more than 0.01 rad at ϖ."""
        est = self._delay
        est.update(delay_s, dt_s)
        assert est.mean_s is not None
        lead = min(max(est.mean_s - self._design_delay_s, -self._design_delay_s), ADVANCE_MAX_S)
        w = self._tracker.centre_rad_s
        if abs(lead - self._advance_s) * w > 0.01:
            self._advance_s = lead
            self._lead()

    def retime(self, late_s: float) -> AttitudeCommand | None:
        """The last command for taking effect ``late_s`` (s) later than its sample's delay said (a setpoint
        held up on its way out): each branch tone rotated by ϖ·late_s more, nothing else changed. None before
        a command, for a delay not measured, or for a lateness beyond ``DEVIATION_MAX_S``."""
        last = self._last_cmd
        if last is None or not 0.0 < late_s <= DEVIATION_MAX_S:
            return None
        torque: list[float] = []
        sat: list[bool] = []
        for a in self._axes:
            got = a.retimed(late_s)
            if got is None:
                return None
            torque.append(got[0])
            sat.append(got[1])
        return replace(last, torque_nm=(torque[0], torque[1], torque[2]), saturated=(sat[0], sat[1], sat[2]))

    def adapt(self) -> None:
        """Follow the last sample's rotor speed and measured delay: retune the band-passes and re-solve the
        lead (tens to hundreds of µs when they move). The companion calls it once the setpoint is out; a
        ``step`` before it was called calls it first. So the command for a sample is made with the tuning of
        the samples before it, however it is called."""
        pending = self._pending
        if pending is None:
            return
        self._pending = None
        w, dt, delay_s = pending
        if self._tracker.update(w, dt):
            self._retune()
        if delay_s is not None:
            self._follow_delay(delay_s, dt)

    def step(self, sample: AttitudeSample) -> AttitudeCommand:
        """Advance round(dt/T) ∈ {1, 2, 3} periods holding ``sample``; non-finite input: ValueError, no
        change. Its rotor speed and delay are followed by :meth:`adapt`, after the command."""
        self.adapt()
        n = periods_to_step(sample, self._period_s)
        e0, e1, e2 = sample.angle_error_rad
        r0, r1, r2 = sample.rate_rad_s
        dt = sample.dt_s
        spread = None
        dev = 0.0
        g = g_sup = self._supervisor.gain
        if sample.delay_s is not None and self._delay.mean_s is not None:  # estimated from the samples before
            off = sample.delay_s - self._design_delay_s - self._advance_s
            dev = min(max(off, -DEVIATION_MAX_S), DEVIATION_MAX_S)
            self._left_var += min(1.0, dt / DELAY_FILTER_S) * ((off - dev) ** 2 - self._left_var)
            spread = math.sqrt(self._left_var) * self._tracker.centre_rad_s
            if dev != off:
                g, dev = 0.0, 0.0  # a stalled sample: no branch (DEVIATION_MAX_S)
        ax, ay, az = self._axes
        for k in range(n):
            d = dev if k == n - 1 else 0.0  # the held periods before the last were sent long ago
            o0, s0 = ax.step(e0, r0, g, d)
            o1, s1 = ay.step(e1, r1, g, d)
            o2, s2 = az.step(e2, r2, g, d)
        share = max(abs(ax.h) * ax.j / ax.limit, abs(ay.h) * ay.j / ay.limit)
        dist = math.hypot(ax.tone_d, ay.tone_d)
        left = math.hypot(ax.tone_r, ay.tone_r)
        side = math.hypot(ax.tone_s, ay.tone_s)
        low = math.hypot(self._low[0].step(ax.dp, dt), self._low[1].step(ay.dp, dt))
        w = self._tracker.centre_rad_s if ax.mon_d is not None else 0.0  # 0: no tone, no sharp band
        band = math.hypot(self._band[0].step(ax.dp), self._band[1].step(ay.dp)) if w else 0.0
        sup = self._supervisor
        sup.update(
            dt, dist, left, side, low, share, spread, max(abs(e0), abs(e1)), s0 or s1, sample.held_share,
            band=band, omega_rad_s=w,
        )  # fmt: skip
        est = self._delay.mean_s
        internals: dict[str, float] = {
            "omega0_rad_s": self._tracker.centre_rad_s,
            "harmonic_gain": g_sup,  # (this sample's own is 0 when it stalled)
            "harmonic_reason": float(sup.reason),
            "harmonic_residual": sup.residual,
            "advance_s": self._advance_s,
            "delay_est_s": est if est is not None else math.nan,
            "delay_spread_s": self._delay.spread_s,
            **axis_internals(ax, ay, az),
        }
        self._pending = (sample.rotor_speed_rad_s, dt, sample.delay_s)
        cmd = AttitudeCommand((o0, o1, o2), None, (s0, s1, s2), internals)
        self._last_cmd = cmd if sample.delay_s is not None and self._delay.mean_s is not None else None
        return cmd


def build_tracked(
    inertia_kg_m2: tuple[float, float, float],
    *,
    output: OutputMode,
    loop_period_s: float,
    limits: ControlLimits,
    roll_pitch: TrackedAxisParams,
    omega0_rad_s: float,
    tracked: TrackedConfig = _DEFAULT_RUNTIME,
) -> TrackedAttitudeController:
    """Design the three axes at ``loop_period_s`` and return the runtime controller.

    ``inertia_kg_m2`` is J0 per axis (kg m², body FRD), replacing ``roll_pitch``'s inertia per axis (yaw has
    no band-pass); ``omega0_rad_s`` the centre until rotor telemetry arrives; ``tracked`` the runtime
    settings (rotor-speed filter). RATES output is refused (ConfigError naming ``output``): the band-pass
    would have to pass through the autopilot's rate loop.
    """
    if output is not OutputMode.ACTUATOR:
        raise ConfigError(
            "output",
            "the tracked controller commands torques (actuator output); a rotor-frequency cancellation "
            "cannot pass through an autopilot's rate loop",
        )
    if not (math.isfinite(loop_period_s) and loop_period_s > 0.0):
        raise ConfigError("loop_period_s", f"must be > 0, got {loop_period_s}")
    base = roll_pitch
    params = (
        replace(base, inertia_kg_m2=inertia_kg_m2[0]),
        replace(base, inertia_kg_m2=inertia_kg_m2[1]),
        replace(base, inertia_kg_m2=inertia_kg_m2[2], harmonics=()),
    )
    try:
        designs = tuple(design_tracked_axis(p, loop_period_s) for p in params)
    except ValueError as exc:
        raise ConfigError("tracked", str(exc)) from None
    return TrackedAttitudeController((designs[0], designs[1], designs[2]), limits, omega0_rad_s, tracked)


def tracked_axis_params(cfg: ControllerConfig) -> TrackedAxisParams:
    """Roll/pitch design parameters of a config (roll inertia; see :func:`tracked_from_config`)."""
    ad = cfg.actuator_design
    tc = cfg.tracked
    base = TrackedAxisParams(
        inertia_kg_m2=cfg.airframe.inertia_kg_m2[0],
        delay_samples=tc.delay_samples,
        harmonics=tuple(cfg.filter.harmonics),
        spread_rad_s=tc.spread_rad_s,
        q=tc.q,
        epsilon_s=tc.epsilon_s,
    )
    if ad.model is AxisModel.ACTUATOR_LAG and ad.bandwidth_rad_s is not None:
        return replace(base, lag_s=1.0 / ad.bandwidth_rad_s)
    if ad.model is AxisModel.RIGID:
        d = axis_design(ad, "actuator_design")
        k = (-float(d.K[0, 0]), -float(d.K[1, 0]))
        c = (float(d.C[0, 0]), float(d.C[1, 0]))
        return replace(base, lag_s=tc.rigid_lag_s, k_state_feedback=k, c_output=c)
    raise ConfigError("actuator_design.model", "the tracked controller needs 'actuator_lag' or 'rigid'")


def tracked_from_config(
    cfg: ControllerConfig,
    *,
    output: OutputMode,
    loop_period_s: float,
    limits: ControlLimits,
    roll_pitch: TrackedAxisParams | None = None,
) -> TrackedAttitudeController:
    """The tracked controller for a ``ControllerConfig`` (what ``build_controller(kind="tracked")`` calls).

    J0 from ``[airframe]``; ω0 and harmonics from ``[filter]``; delay, q, ε, spread and the rotor-speed
    filter from ``[tracked]`` (:class:`~asd_mav.design.config.TrackedConfig`); ``roll_pitch``, when given,
    replaces the roll/pitch design :func:`tracked_axis_params` derives from the config. With
    ``actuator_design.model =
    "actuator_lag"`` (Qball) the model lag is 1/bandwidth and the inner loop the Qball defaults of
    :class:`TrackedAxisParams`; with ``"rigid"`` (vibration paper) the inner k and output c come from the
    configured design (``k = −K``) and the model lag is ``tracked.rigid_lag_s`` (the paper's propeller t_p,
    which its design model leaves out).
    """
    return build_tracked(
        cfg.airframe.inertia_kg_m2,
        output=output,
        loop_period_s=loop_period_s,
        limits=limits,
        roll_pitch=tracked_axis_params(cfg) if roll_pitch is None else roll_pitch,
        omega0_rad_s=cfg.filter.omega0_rad_s,
        tracked=cfg.tracked,
    )
