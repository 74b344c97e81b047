"""Actuation: offboard setpoints checked and held, actuator setpoints delayed, the inner loops to the mixer.

SET_ACTUATOR_CONTROL_TARGET group 0 → torques/thrust via ``ActuatorScaling`` → ``Mixer`` → rotor commands
(held until the next setpoint, optionally applied ``actuator_delay_s`` after the sample they answer). In real
time an actuator setpoint takes effect when it arrives, as PX4's output drivers run on each new actuator
setpoint: the physics period it arrives in gets the old and new rotor commands weighted by the time each
held (the input's integral over the period is exact; the rotor lag is ≥ 20 periods). ``link_jitter_s``
moves each one's time of effect by a seeded random delay, blended the same way: a jittery link in
simulated time.
SET_ATTITUDE_TARGET (bit 128: body rates; else quaternion through a P loop) → ``RatePid`` at the physics rate.
"""

from __future__ import annotations

import bisect
import enum
import math
from dataclasses import dataclass
from typing import Any, TypeAlias

import numpy as np

from asd_mav.mav import mavlink
from sitl_plant.autopilot.config import ActuatorScaling, AutopilotConfig
from sitl_plant.autopilot.control import LevelHold, RatePid
from sitl_plant.autopilot.modes import RejectReason
from sitl_plant.dynamics.config import AirframeConfig
from sitl_plant.dynamics.mixer import Mixer
from sitl_plant.dynamics.model import Quadrotor
from sitl_plant.dynamics.rotation import quat_to_euler, wrap_pi

Message: TypeAlias = Any  # a pymavlink message: fields are dynamic attributes
Rotors: TypeAlias = tuple[float, float, float, float]

ATTITUDE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE  # 128
THRUST_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE  # 64
RATE_IGNORE = (1, 2, 4)  # body roll / pitch / yaw rate ignore bits
MAX_DELAYED = 256  # actuator setpoints held for actuator_delay_s at most (a flood drops the oldest)


class SetpointKind(enum.Enum):
    """What the latest valid setpoint asks for."""

    NONE = "none"
    ACTUATOR = "actuator"  # normalised torques + thrust through the mixer
    RATES = "rates"  # body rates + thrust through the inner rate PID
    ATTITUDE = "attitude"  # quaternion + thrust through the attitude P loop and the rate PID


@dataclass(frozen=True, slots=True)
class SetpointStamp:
    """The sample time a setpoint answers: ``time_us`` at ``resolution_us`` (1 for time_usec, 1000 for ms)."""

    time_us: int
    resolution_us: int

    def covers(self, t_us: int) -> bool:
        """True when this setpoint answers the sensor sample stamped ``t_us``."""
        return (t_us // self.resolution_us) * self.resolution_us == self.time_us


@dataclass(frozen=True, slots=True)
class Refused:
    """Why a setpoint was not taken (the caller counts it)."""

    reason: RejectReason
    detail: str


@dataclass(frozen=True, slots=True)
class Applied:
    """One setpoint taking effect: the sample it answered (µs, its stamp) and when (µs, simulated)."""

    kind: SetpointKind
    answers_us: int
    applied_us: int


class Actuation:
    """The latest setpoint, the delayed actuator queue, the inner loops and the mixer."""

    def __init__(
        self,
        cfg: AutopilotConfig,
        scaling: ActuatorScaling,
        airframe: AirframeConfig,
        plant: Quadrotor,
        rng: np.random.Generator | None = None,
    ) -> None:
        """``rng``: the link jitter's draws (needed when ``cfg.link_jitter_s`` > 0)."""
        if cfg.link_jitter_s > 0.0 and rng is None:
            raise ValueError("link_jitter_s > 0 needs an rng")
        self.cfg = cfg
        self.scaling = scaling
        self.plant = plant
        self.mixer = Mixer(airframe)
        self.rate_pid = RatePid(airframe, cfg.inner, plant.dt_s)
        self.hold = LevelHold(airframe, cfg, plant.dt_s)
        self.kind = SetpointKind.NONE
        self.rotor: Rotors = (0.0, 0.0, 0.0, 0.0)
        self.rates: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
        self.thrust_n = 0.0
        self.rotors_off = True
        self.delay_us = round(cfg.actuator_delay_s * 1e6)
        self.jitter_us = cfg.link_jitter_s * 1e6
        self._rng = rng
        #: actuator setpoints waiting for their application time, in that order (µs, arrival count, answered
        #: stamp µs, rotor commands); a flood beyond MAX_DELAYED drops the earliest
        self.delayed: list[tuple[int, int, int, Rotors]] = []
        self._arrivals = 0
        #: setpoints that took effect since the owner last drained this (for ``/sitl/applied``)
        self.applied: list[Applied] = []
        self.record_applied = False
        #: the period a setpoint arrived in: (its end, µs; the blended commands it set), until it is over
        self._blend: tuple[int, list[float]] | None = None
        #: an injected motor fault (SIH_FAULT_MOT/EFF): rotor 1-4 whose command is scaled; 0 = none
        self.fault_rotor = 0
        self.fault_scale = 1.0
        plant.set_rotor_commands(0.0, 0.0, 0.0, 0.0)

    def _command(self, w: Rotors) -> None:
        """Rotor speed commands to the plant, through the injected fault if there is one."""
        k = self.fault_rotor
        if k:
            w = tuple(v * self.fault_scale if i == k - 1 else v for i, v in enumerate(w))  # type: ignore[assignment]
        self.plant.set_rotor_commands(*w)

    # ------------------------------------------------------------------ setpoints in

    def actuator_target(
        self, msg: Message, active: bool, arrival_ns: int | None = None
    ) -> Refused | SetpointStamp:
        """Check a SET_ACTUATOR_CONTROL_TARGET (addressed to us) and take it; applied now when ``active``
        (armed in OFFBOARD), or held for ``actuator_delay_s``. ``arrival_ns``: the vehicle clock when it
        arrived (ns since boot, real time; None: at the plant's tick)."""
        if msg.group_mlx != 0:
            return Refused(RejectReason.UNSUPPORTED, f"actuator group {msg.group_mlx}")
        c = msg.controls
        roll, pitch, yaw, thrust = c[0], c[1], c[2], c[3]
        isfinite = math.isfinite
        if not (isfinite(roll) and isfinite(pitch) and isfinite(yaw) and isfinite(thrust)):
            return Refused(RejectReason.NON_FINITE, "actuator controls")
        if abs(roll) > 1.0 or abs(pitch) > 1.0 or abs(yaw) > 1.0 or not 0.0 <= thrust <= 1.0:
            return Refused(RejectReason.OUT_OF_RANGE, "actuator controls")
        s = self.scaling
        cmd = self.mixer.mix(
            thrust * s.thrust_max_n,
            roll * s.roll_torque_max_nm,
            pitch * s.pitch_torque_max_nm,
            yaw * s.yaw_torque_max_nm,
        )
        self.kind = SetpointKind.ACTUATOR
        t = self.plant.t_us
        stamp = int(msg.time_usec)
        if self.delay_us or self.jitter_us:
            # at stamp + delay, never later than now + delay (a stamp from the future is not a reason to wait)
            at = min(stamp, t) + self.delay_us
            if self.jitter_us:
                assert self._rng is not None
                legs = self._rng.random(2)
                at += round((float(legs[0]) + float(legs[1])) * self.jitter_us)
            if at > t:
                self._arrivals += 1
                bisect.insort(self.delayed, (at, self._arrivals, stamp, cmd.rotor_speed_rad_s))
                if len(self.delayed) > MAX_DELAYED:
                    del self.delayed[0]
                return SetpointStamp(stamp, 1)
        self.apply_actuator(cmd.rotor_speed_rad_s, active, stamp, arrival_ns)
        return SetpointStamp(stamp, 1)

    def apply_actuator(
        self, rotor: Rotors, active: bool, answers_us: int, arrival_ns: int | None = None
    ) -> None:
        """Rotor commands from an actuator setpoint, from the plant's tick or from ``arrival_ns`` within the
        period that follows it (ns since boot; the period is blended)."""
        self.rotor = rotor
        if not active:
            return
        plant = self.plant
        at_us = plant.t_us
        held = plant.w_cmd
        self._command(rotor)
        self.rotors_off = False
        if arrival_ns is not None:
            f = (arrival_ns - plant.t_ns) / plant.dt_ns  # share of the period the old commands held
            if 0.0 < f < 1.0:
                blend = [n + f * (o - n) for o, n in zip(held, plant.w_cmd, strict=True)]
                plant.w_cmd = blend
                self._blend = (at_us + plant.dt_us, blend)
                at_us = arrival_ns // 1000
        if self.record_applied:
            self.applied.append(Applied(SetpointKind.ACTUATOR, answers_us, at_us))

    def due_us(self) -> int:
        """The next plant time (µs) at which :meth:`apply_due` has work (2⁶² when none): with link jitter the
        start of the physics period a setpoint takes effect in (+ 1 µs), else its time of effect."""
        if not self.delayed:
            due = 1 << 62
        elif self.jitter_us:
            due = self.delayed[0][0] - self.plant.dt_us + 1
        else:
            due = self.delayed[0][0]
        return min(due, self._blend[0]) if self._blend is not None else due

    def apply_due(self, active: bool) -> None:
        """Apply the delayed actuator setpoints whose time has come, and end a blended period (call before
        each physics step)."""
        t = self.plant.t_us
        blend = self._blend
        if blend is not None and blend[0] <= t:
            self._blend = None
            if self.plant.w_cmd is blend[1]:  # nothing else commanded the rotors since
                self._command(self.rotor)
        delayed = self.delayed
        if self.jitter_us:
            if delayed and delayed[0][0] < t + self.plant.dt_us:
                self._apply_arrivals(active)
            return
        while delayed and delayed[0][0] <= t:
            _, _, stamp, rotor = delayed.pop(0)
            self.apply_actuator(rotor, active, stamp)

    def _apply_arrivals(self, active: bool) -> None:
        """The setpoints taking effect in the period starting now (link jitter), each from its own time: the
        period gets the integral of what held in it, the last one's commands from the next tick on."""
        plant = self.plant
        t, dt = plant.t_us, plant.dt_us
        end = t + dt
        delayed = self.delayed
        held = list(plant.w_cmd)
        acc = [0.0, 0.0, 0.0, 0.0]
        f_prev = 0.0
        while delayed and delayed[0][0] < end:
            at, _, stamp, rotor = delayed.pop(0)
            self.rotor = rotor
            if not active:
                continue
            f = max(at - t, 0) / dt  # share of the period before it took effect
            acc = [a + (f - f_prev) * w for a, w in zip(acc, held, strict=True)]
            self._command(rotor)
            held = list(plant.w_cmd)
            f_prev = f
            self.rotors_off = False
            if self.record_applied:
                self.applied.append(Applied(SetpointKind.ACTUATOR, stamp, max(at, t)))
        if f_prev > 0.0:
            blend = [a + (1.0 - f_prev) * w for a, w in zip(acc, held, strict=True)]
            plant.w_cmd = blend
            self._blend = (end, blend)

    def attitude_target(self, msg: Message, active: bool) -> Refused | SetpointStamp:
        """Check a SET_ATTITUDE_TARGET (addressed to us) and take it (used by the next ``control()``)."""
        mask = msg.type_mask
        if mask & THRUST_IGNORE:
            return Refused(RejectReason.UNSUPPORTED, "attitude target without thrust")
        rates = [
            0.0 if mask & bit else v
            for bit, v in zip(
                RATE_IGNORE, (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate), strict=True
            )
        ]
        thrust = msg.thrust
        quat = tuple(msg.q)
        use_att = not mask & ATTITUDE_IGNORE
        values = [*rates, thrust, *(quat if use_att else ())]
        if not all(math.isfinite(v) for v in values):
            return Refused(RejectReason.NON_FINITE, "attitude target")
        lim = self.cfg.max_body_rate_rad_s
        if any(abs(v) > lim for v in rates) or not 0.0 <= thrust <= 1.0:
            return Refused(RejectReason.OUT_OF_RANGE, "attitude target rates/thrust")
        if use_att:
            n = math.sqrt(sum(v * v for v in quat))
            if not 0.9 <= n <= 1.1:
                return Refused(RejectReason.OUT_OF_RANGE, "attitude target quaternion")
            self.quat = (quat[0] / n, quat[1] / n, quat[2] / n, quat[3] / n)
            self.kind = SetpointKind.ATTITUDE
        else:
            self.kind = SetpointKind.RATES
        self.rates = (rates[0], rates[1], rates[2])
        self.thrust_n = thrust * self.scaling.thrust_max_n
        stamp_us = msg.time_boot_ms * 1000
        if active and self.record_applied:
            self.applied.append(Applied(self.kind, stamp_us, self.plant.t_us))
        return SetpointStamp(stamp_us, 1000)

    # ------------------------------------------------------------------ per physics step

    def offboard_step(self) -> None:
        """Armed in OFFBOARD with a live setpoint: rates/attitude through the inner loop (actuator: held)."""
        kind = self.kind
        if kind is SetpointKind.ACTUATOR:
            return
        if kind is SetpointKind.ATTITUDE:
            self.rates_to_rotors(self._attitude_rates(), self.thrust_n)
        else:
            self.rates_to_rotors(self.rates, self.thrust_n)

    def hold_step(self, climb_down_m_s: float) -> None:
        """Level hold with a vertical speed (m/s, down positive): loiter (0), land (> 0), take-off (< 0)."""
        out = self.hold.step(self.plant, climb_down_m_s)
        self.rates_to_rotors(out.rate_sp_rad_s, out.thrust_n)

    def enter_offboard_actuation(self) -> None:
        """Armed and in OFFBOARD (again): an actuator setpoint already held takes effect at once."""
        if self.kind is SetpointKind.ACTUATOR:
            self._command(self.rotor)
            self.rotors_off = False

    def rotors_stop(self) -> None:
        self.plant.set_rotor_commands(0.0, 0.0, 0.0, 0.0)
        self.rotors_off = True

    def reset_loops(self) -> None:
        _, _, yaw = quat_to_euler(self.plant.qw, self.plant.qx, self.plant.qy, self.plant.qz)
        self.hold.reset(yaw)
        self.rate_pid.reset()

    def _attitude_rates(self) -> tuple[float, float, float]:
        p = self.plant
        r, pi, y = quat_to_euler(p.qw, p.qx, p.qy, p.qz)
        rs, ps, ys = quat_to_euler(*self.quat)
        k = self.cfg.attitude_gain_rad_s
        ff = self.rates
        return (ff[0] + k * wrap_pi(rs - r), ff[1] + k * (ps - pi), ff[2] + k * wrap_pi(ys - y))

    def rates_to_rotors(self, rate_sp: tuple[float, float, float], thrust_n: float) -> None:
        p = self.plant
        tx, ty, tz = self.rate_pid.step(rate_sp, (p.p, p.q, p.r))
        cmd = self.mixer.mix(thrust_n, tx, ty, tz)
        self._command(cmd.rotor_speed_rad_s)
        self.rotors_off = False
