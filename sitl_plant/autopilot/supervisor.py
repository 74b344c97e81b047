"""Modes, arming, the offboard watchdog and failsafe, land detection: the autopilot's state machine.

- OFFBOARD needs a setpoint stream ≥ ``offboard_min_rate_hz`` (the last two valid setpoints close enough and
  the latest recent); in OFFBOARD, no valid setpoint for > ``offboard_loss_timeout_s`` → AUTO.LOITER (level
  and vertical-speed hold) for ``failsafe_hold_s``, then AUTO.LAND, disarm ``land_disarm_delay_s`` after
  touchdown.
- AUTO.TAKEOFF climbs at ``takeoff_speed_m_s`` to the commanded height, then AUTO.LOITER.
- Arming: refused with ``PreArm:`` STATUSTEXT during the profile's ``prearm_delay_s`` after boot. Disarm in
  the air: refused unless forced (param2 = 21196); under a profile that disarms only when landed, refused
  until the land detector has seen the ground for ``land_detect_s``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeAlias

from asd_mav.mav import mavlink
from sitl_plant.autopilot.actuation import Actuation, SetpointKind
from sitl_plant.autopilot.config import AutopilotConfig
from sitl_plant.autopilot.modes import FlightMode
from sitl_plant.autopilot.profile import AutopilotProfile

Message: TypeAlias = Any  # a pymavlink message: fields are dynamic attributes
FORCE_DISARM_MAGIC = 21196
DEFAULT_TAKEOFF_M = 2.5  # PX4 MIS_TAKEOFF_ALT


def statustext(severity: int, text: str) -> Message:
    return mavlink.MAVLink_statustext_message(severity, text[:50].encode())


class Supervisor:
    """Armed state and flight mode; ``step()`` runs the mode's behaviour each physics step."""

    def __init__(
        self,
        cfg: AutopilotConfig,
        profile: AutopilotProfile,
        act: Actuation,
        event: Callable[..., None],
        queue: Callable[[Message], None],
    ) -> None:
        self.cfg = cfg
        self.profile = profile
        self.act = act
        self.plant = act.plant
        self._event = event
        self._queue = queue
        self.armed = False
        self.mode = profile.boot_mode
        self._timeout_us = round(cfg.offboard_loss_timeout_s * 1e6)
        self._min_gap_us = round(1e6 / cfg.offboard_min_rate_hz)
        self._hold_us = round(cfg.failsafe_hold_s * 1e6)
        self._land_disarm_us = round(cfg.land_disarm_delay_s * 1e6)
        self._prearm_us = round(profile.prearm_delay_s * 1e6)
        self._land_detect_us = round(profile.land_detect_s * 1e6)
        self.last_sp_us: int | None = None
        self.prev_sp_us: int | None = None
        self._failsafe_since_us: int | None = None
        self._ground_since_us: int | None = None
        self._touch_us: int | None = None  # land detector: grounded since (profiles with a detector delay)
        self._takeoff_target_down_m = 0.0
        #: a mode or arming change happened: the owner sends a HEARTBEAT after what it is sending now
        self.heartbeat_due = False

    # ------------------------------------------------------------------ state

    @property
    def active(self) -> bool:
        """Offboard setpoints drive the vehicle (armed in OFFBOARD)."""
        return self.armed and self.mode is FlightMode.OFFBOARD

    def accept_setpoint(self) -> None:
        self.prev_sp_us = self.last_sp_us
        self.last_sp_us = self.plant.t_us

    def stream_alive(self) -> bool:
        """Setpoints arriving at ≥ offboard_min_rate_hz: the last two valid ones close enough, and recent."""
        t = self.plant.t_us
        last, prev = self.last_sp_us, self.prev_sp_us
        if last is None or prev is None:
            return False
        return t - last <= self._min_gap_us and last - prev <= self._min_gap_us

    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE.landed_state."""
        if not self.plant.grounded:
            if self.mode is FlightMode.AUTO_LAND:
                return int(mavlink.MAV_LANDED_STATE_LANDING)
            if self.mode is FlightMode.AUTO_TAKEOFF:
                return int(mavlink.MAV_LANDED_STATE_TAKEOFF)
            return int(mavlink.MAV_LANDED_STATE_IN_AIR)
        # on the ground but not yet confirmed by the land detector: still "in the air" to a ground station
        return int(mavlink.MAV_LANDED_STATE_ON_GROUND if self.landed() else mavlink.MAV_LANDED_STATE_IN_AIR)

    def landed(self) -> bool:
        """The land detector: grounded (and, under a profile with a detector delay, for that long)."""
        if not self.plant.grounded:
            return False
        if self._land_detect_us == 0 or not self.armed:
            return True
        since = self._touch_us
        return since is not None and self.plant.t_us - since >= self._land_detect_us

    def mode_flags(self) -> int:
        """HEARTBEAT.base_mode bits for the mode (besides CUSTOM_MODE_ENABLED and SAFETY_ARMED)."""
        mode = self.mode
        if mode is FlightMode.OFFBOARD:
            return int(mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)
        if mode in (FlightMode.AUTO_LOITER, FlightMode.AUTO_LAND, FlightMode.AUTO_TAKEOFF):
            return int(
                mavlink.MAV_MODE_FLAG_AUTO_ENABLED
                | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            )
        return int(mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)

    # ------------------------------------------------------------------ commands

    def prearm_ok(self) -> bool:
        """The pre-arm checks pass (the profile's ``prearm_delay_s`` after boot)."""
        return self.plant.t_us >= self._prearm_us

    def prearm_text(self) -> str:
        """What a failing pre-arm check says (the EKF settling after boot, as ArduPilot's)."""
        left_s = max(0.0, (self._prearm_us - self.plant.t_us) / 1e6)
        return f"PreArm: AHRS not settled ({left_s:.0f} s)"

    def arm(self, extra: list[Message]) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 1."""
        if self.armed:
            return int(mavlink.MAV_RESULT_ACCEPTED)
        if not self.prearm_ok():
            text = self.prearm_text()
            extra.append(statustext(mavlink.MAV_SEVERITY_CRITICAL, text))
            self._event("arm_rejected", text)
            return int(mavlink.MAV_RESULT_FAILED)
        self.set_armed(True, "command")
        return int(mavlink.MAV_RESULT_ACCEPTED)

    def disarm(self, forced: bool, extra: list[Message]) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 0 (param2 = 21196 forces it)."""
        if not self.armed:
            return int(mavlink.MAV_RESULT_ACCEPTED)
        if not forced and not (self.landed() if self.profile.disarm_needs_landed else self.plant.grounded):
            if self.profile.disarm_needs_landed:
                extra.append(statustext(mavlink.MAV_SEVERITY_CRITICAL, "Disarm: not landed"))
                return int(mavlink.MAV_RESULT_FAILED)
            extra.append(statustext(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed"))
            return int(mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
        self.set_armed(False, "command")
        return int(mavlink.MAV_RESULT_ACCEPTED)

    def set_armed(self, armed: bool, why: str) -> None:
        self.armed = armed
        self._event("arming", f"{'armed' if armed else 'disarmed'} by {why}", armed=armed)
        self.act.rate_pid.reset()
        if armed:
            self._enter_mode_actuation()
        else:
            self.act.rotors_stop()
            self._ground_since_us = None
        self._queue_heartbeat()

    def request_mode(self, target: FlightMode, extra: list[Message]) -> int:
        """A mode change asked for by a command; OFFBOARD needs a live setpoint stream."""
        if target is FlightMode.OFFBOARD and not self.stream_alive():
            extra.append(statustext(mavlink.MAV_SEVERITY_CRITICAL, "Offboard rejected: no setpoint stream"))
            self._event("mode_rejected", "offboard without a setpoint stream", mode=target.name)
            return int(mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
        self._failsafe_since_us = None
        if target is not self.mode:
            self.change_mode(target, "command")
        return int(mavlink.MAV_RESULT_ACCEPTED)

    def takeoff(self, height_m: float, extra: list[Message]) -> int:
        """MAV_CMD_NAV_TAKEOFF: armed, on the ground → AUTO.TAKEOFF to ``height_m`` above the start."""
        if not self.armed or not self.plant.grounded:
            text = "Takeoff denied: disarm" if not self.armed else "Takeoff denied: in the air"
            extra.append(statustext(mavlink.MAV_SEVERITY_CRITICAL, text))
            return int(mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
        self._takeoff_target_down_m = self.plant.pz - height_m
        self.change_mode(FlightMode.AUTO_TAKEOFF, "command")
        return int(mavlink.MAV_RESULT_ACCEPTED)

    def change_mode(self, mode: FlightMode, why: str) -> None:
        self._event(
            "mode", f"{self.mode.name} → {mode.name} ({why})", mode=mode.name, previous=self.mode.name
        )
        self.mode = mode
        self._ground_since_us = None
        self.act.reset_loops()
        self._enter_mode_actuation()
        self._queue_heartbeat()

    def _enter_mode_actuation(self) -> None:
        if self.armed and self.mode is FlightMode.OFFBOARD:
            self.act.enter_offboard_actuation()

    def _queue_heartbeat(self) -> None:
        self.heartbeat_due = True

    # ------------------------------------------------------------------ per physics step

    def idle_until_us(self) -> int:
        """``step()`` does nothing at any plant time ≤ this (−1: it must run every step)."""
        act = self.act
        due = act.due_us() - 1  # a held setpoint is applied, a blended period ended, by step()
        if not self.armed:
            return due
        if self._land_detect_us:
            return -1
        if self.mode is FlightMode.OFFBOARD and act.kind is SetpointKind.ACTUATOR:
            last = self.last_sp_us
            return -1 if last is None else min(last + self._timeout_us, due)
        return -1

    def step(self) -> None:
        """Watchdog, failsafe and the internal loops; sets the plant's rotor commands. Call before step()."""
        plant = self.plant
        act = self.act
        t = plant.t_us
        act.apply_due(self.active)
        if self._land_detect_us:
            self._touch_us = (t if self._touch_us is None else self._touch_us) if plant.grounded else None
        if not self.armed:
            return
        mode = self.mode
        if mode is FlightMode.OFFBOARD:
            last = self.last_sp_us
            if last is None or t - last > self._timeout_us:
                self._failsafe(t)
                return
            act.offboard_step()
            return
        if mode is FlightMode.AUTO_LAND:
            if plant.grounded:
                if self._ground_since_us is None:
                    self._ground_since_us = t
                if t - self._ground_since_us >= self._land_disarm_us:
                    self.set_armed(False, "landing")
                    return
            act.hold_step(self.cfg.land_speed_m_s)
            return
        if mode is FlightMode.AUTO_TAKEOFF:
            if plant.pz <= self._takeoff_target_down_m:
                self.change_mode(FlightMode.AUTO_LOITER, "take-off height reached")
                return
            act.hold_step(-self.cfg.takeoff_speed_m_s)
            return
        if self._failsafe_since_us is not None and t - self._failsafe_since_us >= self._hold_us:
            self._failsafe_since_us = None
            self.change_mode(FlightMode.AUTO_LAND, "failsafe")
            self._queue(statustext(mavlink.MAV_SEVERITY_WARNING, "Failsafe: landing"))
            return
        if plant.grounded:
            if not act.rotors_off:
                act.rotors_stop()
            return
        act.hold_step(0.0)

    def _failsafe(self, t: int) -> None:
        self.change_mode(FlightMode.AUTO_LOITER, "failsafe: offboard setpoints lost")
        self._failsafe_since_us = t
        self._event("failsafe", "offboard setpoints lost", last_setpoint_us=self.last_sp_us)
        self._queue(statustext(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: offboard signal lost, hold"))
        self.act.hold_step(0.0)


def finite_or(value: float, default: float) -> float:
    """A command param: NaN (unused, as the MAVLink command protocol allows) → ``default``."""
    return value if math.isfinite(value) else default
