"""``--controller px4pid``: a PX4-style cascade, the baseline the ASD controllers are compared with.

Per axis and period T (as PX4's mc_att_control → mc_rate_control, gains in angular-acceleration units and
multiplied by J0 so the output is a torque N·m)::

    rate_sp = clip(−K_angle · e, ±rate_max)          angle P (e = measured − reference, rad)
    p_n     = p − Q2(z; ϖ) p                         notch at the rotor speed (tracks ESC telemetry, as
                                                     PX4's ESC-RPM dynamic notch), optional
    p_f     = LPF2(p_n)                              2-pole gyro low-pass (Butterworth, prewarped Tustin)
    e_r     = rate_sp − p_f
    τ       = J0 (Kp e_r + I − Kd (p_f − p_f⁻)/T)    D on the measurement, not on the error
    I      ← clip(I + Ki e_r T, ±i_limit) unless τ saturates in the direction of e_r (anti-windup)

RATES output sends ``rate_sp`` (the angle P only) and leaves the rate loop to the autopilot.
The tuning is the ``[px4pid]`` section of a controller config (:class:`~asd_mav.design.config.Px4PidConfig`),
the notch's nominal centre its ``[filter] omega0_rad_s``; poles and margins in ``docs/controllers.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from asd_mav.control.types import (
    AttitudeCommand,
    AttitudeSample,
    ControlLimits,
    OutputMode,
    periods_to_step,
    saturate,
)
from asd_mav.design.config import Px4PidAxisGains, Px4PidConfig
from asd_mav.design.sampled import DiscreteLti
from asd_mav.design.tracking import ResonatorState, RotorSpeedTracker, bandpass_coefficients, coupled_form
from asd_mav.errors import ConfigError

__all__ = [
    "Px4PidAttitudeController",
    "Px4PidAxisGains",
    "Px4PidConfig",
    "build_px4pid",
    "px4pid_axis_lti",
]


@dataclass(frozen=True, slots=True)
class _Lpf2:
    b0: float
    b1: float
    b2: float
    a1: float
    a2: float


def _lpf2(cutoff_hz: float, dt_s: float) -> _Lpf2:
    wc = 2.0 * math.pi * cutoff_hz
    if not 0.0 < wc * dt_s < math.pi:
        raise ConfigError(
            "gyro_cutoff_hz", f"must be below Nyquist 1/(2T) = {0.5 / dt_s:g} Hz, got {cutoff_hz}"
        )
    t = math.tan(0.5 * wc * dt_s)
    r2 = math.sqrt(2.0)
    a0 = 1.0 + r2 * t + t * t
    b0 = t * t / a0
    return _Lpf2(b0, 2.0 * b0, b0, 2.0 * (t * t - 1.0) / a0, (1.0 - r2 * t + t * t) / a0)


class _Axis:
    __slots__ = (
        "a1",
        "a2",
        "b0",
        "b1",
        "b2",
        "dt",
        "g",
        "i",
        "j",
        "l1",
        "l2",
        "limit",
        "notch",
        "pf_prev",
        "rate_max",
        "rate_sp",
        "torque_unsat",
    )

    def __init__(
        self,
        gains: Px4PidAxisGains,
        inertia_kg_m2: float,
        lpf: _Lpf2,
        notch: ResonatorState | None,
        dt_s: float,
        torque_max_nm: float,
        rate_max_rad_s: float,
    ) -> None:
        self.g = gains
        self.j = inertia_kg_m2
        self.b0, self.b1, self.b2, self.a1, self.a2 = lpf.b0, lpf.b1, lpf.b2, lpf.a1, lpf.a2
        self.notch = notch
        self.dt = dt_s
        self.limit = torque_max_nm
        self.rate_max = rate_max_rad_s
        self.reset()

    def reset(self) -> None:
        self.l1 = self.l2 = 0.0
        self.i = 0.0
        self.pf_prev = 0.0
        self.rate_sp = 0.0
        self.torque_unsat = 0.0
        if self.notch is not None:
            self.notch.reset()

    def angle(self, e: float) -> tuple[float, bool]:
        return saturate(-self.g.angle_p_1_s * e, self.rate_max)

    def rate(self, e: float, p: float) -> tuple[float, bool]:
        g = self.g
        sp, _ = self.angle(e)
        pn = p - self.notch.step(p) if self.notch is not None else p
        pf = self.b0 * pn + self.l1
        self.l1 = (self.b1 - self.a1 * self.b0) * pn - self.a1 * self.l1 + self.l2
        self.l2 = (self.b2 - self.a2 * self.b0) * pn - self.a2 * (pf - self.b0 * pn)
        er = sp - pf
        acc = g.rate_p_1_s * er + self.i - g.rate_d * (pf - self.pf_prev) / self.dt
        self.pf_prev = pf
        tau = self.j * acc
        self.torque_unsat = tau
        lim = self.limit
        sat = False
        if tau > lim:
            tau, sat = lim, True
        elif tau < -lim:
            tau, sat = -lim, True
        if not (sat and (tau > 0.0) == (er > 0.0)):
            il = g.integrator_limit_rad_s2
            self.i = min(max(self.i + g.rate_i_1_s2 * er * self.dt, -il), il)
        self.rate_sp = sp
        return tau, sat


class Px4PidAttitudeController:
    """Implements ``AttitudeController``: torques (ACTUATOR) or angle-P rate setpoints (RATES)."""

    def __init__(
        self,
        cfg: Px4PidConfig,
        inertia_kg_m2: tuple[float, float, float],
        output: OutputMode,
        loop_period_s: float,
        limits: ControlLimits,
        omega0_rad_s: float,
    ) -> None:
        if not (math.isfinite(loop_period_s) and loop_period_s > 0.0):
            raise ConfigError("loop_period_s", f"must be > 0, got {loop_period_s}")
        lpf = _lpf2(cfg.gyro_cutoff_hz, loop_period_s)
        if not (math.isfinite(omega0_rad_s) and cfg.omega_min_rad_s <= omega0_rad_s <= cfg.omega_max_rad_s):
            raise ConfigError("omega0_rad_s", "must lie within [omega_min_rad_s, omega_max_rad_s]")
        if cfg.notch_enabled and not omega0_rad_s * loop_period_s < math.pi:
            raise ConfigError("omega0_rad_s", "notch centre must lie below Nyquist π/T")
        self._cfg = cfg
        self._output = output
        self._period_s = loop_period_s
        self._axes = []
        for i in range(3):
            gains = cfg.yaw if i == 2 else cfg.roll_pitch
            use_notch = cfg.notch_enabled and (i < 2 or cfg.notch_on_yaw)
            notch = ResonatorState(omega0_rad_s, loop_period_s, cfg.notch_q) if use_notch else None
            self._axes.append(
                _Axis(
                    gains,
                    inertia_kg_m2[i],
                    lpf,
                    notch,
                    loop_period_s,
                    limits.torque_max_nm[i],
                    limits.rate_max_rad_s[i],
                )
            )
        cap = min(cfg.omega_max_rad_s, 0.95 * math.pi / loop_period_s)
        self._tracker = RotorSpeedTracker(
            omega0_rad_s,
            cfg.rotor_filter_s,
            cfg.omega_min_rad_s,
            max(cap, omega0_rad_s),
            cfg.retune_threshold_rad_s,
        )

    @property
    def output(self) -> OutputMode:
        return self._output

    @property
    def period_s(self) -> float:
        return self._period_s

    def reset(self) -> None:
        for a in self._axes:
            a.reset()
        if self._tracker.reset():
            self._retune()

    def _retune(self) -> None:
        for a in self._axes:
            if a.notch is not None:
                a.notch.retune(self._tracker.centre_rad_s)

    def adapt(self) -> None:
        """Nothing to do after the command (the notch retune is a few µs: it stays in ``step``)."""

    def step(self, sample: AttitudeSample) -> AttitudeCommand:
        """Advance round(dt/T) ∈ {1, 2, 3} periods holding ``sample``; non-finite input: ValueError."""
        n = periods_to_step(sample, self._period_s)
        e = sample.angle_error_rad
        r = sample.rate_rad_s
        w, dt = sample.rotor_speed_rad_s, sample.dt_s
        if self._cfg.notch_enabled and self._tracker.update(w, dt):
            self._retune()
        centre = self._tracker.centre_rad_s if self._cfg.notch_enabled else 0.0
        ax, ay, az = self._axes
        if self._output is OutputMode.RATES:
            (p0, s0), (p1, s1), (p2, s2) = ax.angle(e[0]), ay.angle(e[1]), az.angle(e[2])
            rates = {"omega0_rad_s": centre, "rate_sp_roll": p0, "rate_sp_pitch": p1, "rate_sp_yaw": p2}
            return AttitudeCommand(None, (p0, p1, p2), (s0, s1, s2), rates)
        e0, e1, e2 = e
        r0, r1, r2 = r
        for _ in range(n):
            t0, s0 = ax.rate(e0, r0)
            t1, s1 = ay.rate(e1, r1)
            t2, s2 = az.rate(e2, r2)
        internals = {
            "omega0_rad_s": centre,
            "rate_sp_roll": ax.rate_sp,
            "i_roll": ax.i,
            "u_roll": ax.torque_unsat,
            "u_sat_roll": t0,
            "rate_sp_pitch": ay.rate_sp,
            "i_pitch": ay.i,
            "u_pitch": ay.torque_unsat,
            "u_sat_pitch": t1,
            "rate_sp_yaw": az.rate_sp,
            "i_yaw": az.i,
            "u_yaw": az.torque_unsat,
            "u_sat_yaw": t2,
        }
        return AttitudeCommand((t0, t1, t2), None, (s0, s1, s2), internals)


def build_px4pid(
    cfg: Px4PidConfig,
    inertia_kg_m2: tuple[float, float, float],
    *,
    omega0_rad_s: float,
    output: OutputMode,
    loop_period_s: float,
    limits: ControlLimits,
) -> Px4PidAttitudeController:
    """The runtime cascade for J0 = diag(inertia_kg_m2) at ``loop_period_s``, its notch first at
    ``omega0_rad_s``."""
    return Px4PidAttitudeController(cfg, inertia_kg_m2, output, loop_period_s, limits, omega0_rad_s)


def px4pid_axis_lti(
    cfg: Px4PidConfig, inertia_kg_m2: float, dt_s: float, omega0_rad_s: float, yaw: bool = False
) -> DiscreteLti:
    """One axis of the (unsaturated) cascade as a :class:`DiscreteLti` m = [e, p] → τ, notch at ω0.

    State: [notch s1, s2 | LPF l1, l2 | I | p_f⁻].
    """
    g = cfg.yaw if yaw else cfg.roll_pitch
    f = _lpf2(cfg.gyro_cutoff_hz, dt_s)
    use_notch = cfg.notch_enabled and (not yaw or cfg.notch_on_yaw)
    w0 = omega0_rad_s
    n = 6
    # p_n = p − (s1 + D p) = −s1 + (1 − D) p ; rows over [x | m]
    pn_x = np.zeros(n)
    pn_m = np.array([0.0, 1.0])
    a = np.zeros((n, n))
    b = np.zeros((n, 2))
    if use_notch:
        cf = coupled_form(bandpass_coefficients(w0, dt_s, cfg.notch_q))
        pn_x[0] = -1.0
        pn_m = np.array([0.0, 1.0 - cf.d])
        a[0, 0], a[0, 1], a[1, 0], a[1, 1] = cf.ar, -cf.ai, cf.ai, cf.ar
        b[0, 1] = cf.b1
        b[1, 1] = cf.b2
    # p_f = b0 p_n + l1
    pf_x = f.b0 * pn_x
    pf_x[2] += 1.0
    pf_m = f.b0 * pn_m
    # l1⁺ = (b1 − a1 b0) p_n − a1 l1 + l2 ; l2⁺ = (b2 − a2 b0) p_n − a2 l1
    a[2] += (f.b1 - f.a1 * f.b0) * pn_x
    a[2, 2] += -f.a1
    a[2, 3] += 1.0
    b[2] += (f.b1 - f.a1 * f.b0) * pn_m
    a[3] += (f.b2 - f.a2 * f.b0) * pn_x
    a[3, 2] += -f.a2
    b[3] += (f.b2 - f.a2 * f.b0) * pn_m
    # e_r = −Ka e − p_f
    er_x = -pf_x
    er_m = np.array([-g.angle_p_1_s, 0.0]) - pf_m
    a[4] += g.rate_i_1_s2 * dt_s * er_x
    a[4, 4] += 1.0
    b[4] += g.rate_i_1_s2 * dt_s * er_m
    a[5] += pf_x
    b[5] += pf_m
    acc_x = g.rate_p_1_s * er_x - (g.rate_d / dt_s) * pf_x
    acc_x[4] += 1.0
    acc_x[5] += g.rate_d / dt_s
    acc_m = g.rate_p_1_s * er_m - (g.rate_d / dt_s) * pf_m
    j = inertia_kg_m2
    return DiscreteLti(a, b, j * acc_x.reshape(1, n), j * acc_m.reshape(1, 2), dt_s)
