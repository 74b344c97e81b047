"""Altitude and position hold around the attitude loop (like the Qball's own position controller).

From LOCAL_POSITION_NED (NED, m) the hold gives the collective thrust (normalised to [0, 1] of thrust_max)
and small roll/pitch references (rad). Simulated time only: ``dt_s`` comes from message timestamps.

Altitude: a PID on height h = -z with the hover feed-forward m g, divided by cos φ cos θ.
Position: a PD on the horizontal position giving a desired acceleration, rotated into the heading frame:
pitch_ref = -a_forward / g, roll_ref = a_right / g (FRD, small angles), clipped to the tilt limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from asd_mav.companion.config import G_M_S2, HoldConfig


@dataclass(frozen=True, slots=True)
class HoldOutput:
    thrust_norm: float
    roll_ref_rad: float
    pitch_ref_rad: float


class AltitudePositionHold:
    """Stateful outer loop; call :meth:`step` at each position sample (or each loop step)."""

    def __init__(self, cfg: HoldConfig, thrust_max_n: float, tilt_ref_max_rad: float) -> None:
        self._cfg = cfg
        self._thrust_max = thrust_max_n
        self._tilt_max = tilt_ref_max_rad
        self._hover_norm = cfg.mass_kg * G_M_S2 / thrust_max_n
        self._integral = 0.0

    @property
    def hover_thrust_norm(self) -> float:
        """m g / thrust_max with the nominal mass."""
        return self._hover_norm

    def reset(self) -> None:
        self._integral = 0.0

    def step(
        self,
        *,
        dt_s: float,
        pos_ned_m: tuple[float, float, float],
        vel_ned_m_s: tuple[float, float, float],
        target_ned_m: tuple[float, float, float],
        climb_rate_ref_m_s: float,
        yaw_rad: float,
        roll_rad: float,
        pitch_rad: float,
        integrate: bool = True,
    ) -> HoldOutput:
        c = self._cfg
        h, h_ref = -pos_ned_m[2], -target_ned_m[2]
        e = h_ref - h
        ev = climb_rate_ref_m_s - (-vel_ned_m_s[2])
        if integrate:
            self._integral += e * dt_s
            lim = c.altitude_accel_max_m_s2 / max(c.altitude_ki_1_s3, 1e-9)
            self._integral = min(max(self._integral, -lim), lim)
        a_up = c.altitude_kp_1_s2 * e + c.altitude_kd_1_s * ev + c.altitude_ki_1_s3 * self._integral
        a_up = min(max(a_up, -c.altitude_accel_max_m_s2), c.altitude_accel_max_m_s2)
        tilt = max(math.cos(roll_rad) * math.cos(pitch_rad), 0.5)
        thrust = self._hover_norm * (1.0 + a_up / G_M_S2) / tilt
        thrust = min(max(thrust, 0.0), 1.0)
        roll_ref = pitch_ref = 0.0
        if c.hold_position:
            ax = c.position_kp_1_s2 * (target_ned_m[0] - pos_ned_m[0]) - c.position_kd_1_s * vel_ned_m_s[0]
            ay = c.position_kp_1_s2 * (target_ned_m[1] - pos_ned_m[1]) - c.position_kd_1_s * vel_ned_m_s[1]
            cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
            a_fwd = cy * ax + sy * ay
            a_right = -sy * ax + cy * ay
            pitch_ref = min(max(-a_fwd / G_M_S2, -self._tilt_max), self._tilt_max)
            roll_ref = min(max(a_right / G_M_S2, -self._tilt_max), self._tilt_max)
        return HoldOutput(thrust, roll_ref, pitch_ref)
