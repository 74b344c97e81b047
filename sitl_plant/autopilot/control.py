"""The autopilot's internal loops: body-rate PID (physics rate) and a level/vertical-speed hold.

They read the true state (the emulated autopilot's estimator is perfect) and use the airframe's nominal
inertia and mass only: a payload is an unknown to them, as to a real autopilot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_plant.autopilot.config import AutopilotConfig, InnerLoopTuning
from sitl_plant.dynamics.config import AirframeConfig
from sitl_plant.dynamics.model import Quadrotor
from sitl_plant.dynamics.rotation import quat_to_euler, wrap_pi


@dataclass(frozen=True, slots=True)
class RateGains:
    """Per-unit-inertia PID gains: τ/J = kp e + ki ∫e − kd ω̇ (e = ω_sp − ω, rad/s)."""

    kp_1_s: float
    ki_1_s2: float
    kd: float


def rate_gains(tuning: InnerLoopTuning, motor_time_constant_s: float) -> RateGains:
    """Gains placing the closed inner loop's poles at −ωb, −ωf and −z for J ω̇ = τ_cmd/(t_m s + 1).

    Closed loop: ω/ω_sp = (kp s + ki)/(t_m s³ + (1 + kd) s² + kp s + ki)
    = (kp s + ki)/(t_m (s+ωb)(s+ωf)(s+z)),
    so kd = t_m(ωb + ωf + z) − 1, kp = t_m(ωb ωf + (ωb + ωf) z), ki = t_m ωb ωf z. The zero −ki/kp sits next
    to −z (≈ 0.94 z for the defaults), leaving ≈ ωb ωf/((s + ωb)(s + ωf)): first order at ωb with a small lag.
    A motor faster than 1/(ωb + ωf + z) would need a negative kd (the loop slowed on purpose): ωf then moves
    up to 1/t_m − ωb − z, where kd = 0 — the motor's own pole, no derivative action, ωb and z kept.
    """
    tm = motor_time_constant_s
    wb, z = tuning.bandwidth_rad_s, tuning.integral_pole_rad_s
    wf = max(tuning.fast_pole_rad_s, 1.0 / tm - wb - z)
    kd = max(0.0, tm * (wb + wf + z) - 1.0)
    return RateGains(tm * (wb * wf + (wb + wf) * z), tm * wb * wf * z, kd)


class RatePid:
    """Three-axis body-rate PID with derivative on measurement, stepped every physics period."""

    def __init__(self, airframe: AirframeConfig, tuning: InnerLoopTuning, dt_s: float) -> None:
        g = rate_gains(tuning, airframe.motor_time_constant_s)
        self.gains = g
        self._j = airframe.inertia_kg_m2
        self._dt = dt_s
        self._lim = tuning.integral_limit_rad
        self.reset()

    def reset(self) -> None:
        self._i = [0.0, 0.0, 0.0]
        self._prev: tuple[float, float, float] | None = None

    def step(
        self, sp: tuple[float, float, float], rate: tuple[float, float, float]
    ) -> tuple[float, float, float]:
        """Body torques (N·m, FRD) for rate setpoint ``sp`` and measured ``rate`` (rad/s)."""
        g = self.gains
        dt = self._dt
        prev = self._prev if self._prev is not None else rate
        self._prev = rate
        lim = self._lim
        out = []
        for k in range(3):
            e = sp[k] - rate[k]
            ik = self._i[k] + e * dt
            ik = lim if ik > lim else -lim if ik < -lim else ik
            self._i[k] = ik
            out.append(self._j[k] * (g.kp_1_s * e + g.ki_1_s2 * ik - g.kd * (rate[k] - prev[k]) / dt))
        return out[0], out[1], out[2]


@dataclass(frozen=True, slots=True)
class HoldOutput:
    """Rate setpoint (rad/s, FRD) and collective thrust (N) from the hold controller."""

    rate_sp_rad_s: tuple[float, float, float]
    thrust_n: float


class LevelHold:
    """Level attitude (roll = pitch = 0, yaw held) and a vertical-speed loop: 0 m/s (hold) or down (land)."""

    def __init__(self, airframe: AirframeConfig, cfg: AutopilotConfig, dt_s: float) -> None:
        self._m = airframe.mass_kg
        self._g = airframe.gravity_m_s2
        self._k = cfg.attitude_gain_rad_s
        self._rl = cfg.hold_rate_limit_rad_s
        self._kv = cfg.vertical_gain_1_s
        self._kiv = cfg.vertical_integral_1_s2
        self._dt = dt_s
        self.reset(0.0)

    def reset(self, yaw_rad: float) -> None:
        self.yaw_sp = yaw_rad
        self._iv = 0.0

    def step(self, plant: Quadrotor, climb_sp_down_m_s: float) -> HoldOutput:
        roll, pitch, yaw = quat_to_euler(plant.qw, plant.qx, plant.qy, plant.qz)
        k, rl = self._k, self._rl

        def lim(v: float) -> float:
            return rl if v > rl else -rl if v < -rl else v

        rate_sp = (lim(-k * roll), lim(-k * pitch), lim(-k * wrap_pi(yaw - self.yaw_sp)))
        ev = climb_sp_down_m_s - plant.vz
        self._iv = max(-5.0, min(5.0, self._iv + ev * self._dt))
        a_down = self._kv * ev + self._kiv * self._iv
        tilt = max(0.5, math.cos(roll) * math.cos(pitch))
        thrust = max(0.0, self._m * (self._g - a_down) / tilt)
        return HoldOutput(rate_sp, thrust)
