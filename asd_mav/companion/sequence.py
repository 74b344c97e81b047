"""The flight sequence around a scenario: phases, take-off and landing checks, references, free axes.

Phases advance on what the vehicle did, in the autopilot's message time: take-off ends at the measured
altitude (or "never left the ground" at its deadline), landing first brakes to a stop over the spot, then
descends and ends on the measured touchdown (or hands over to the autopilot's LAND mode at its deadline).
Touchdown vertical and lateral speed and tilt are measured; beyond the configured limits the outcome is a
hard landing. The sequence decides the outcome; the loop (``app.py``) records it.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from asd_mav.companion.config import CompanionConfig, Scenario
from asd_mav.companion.events import Events
from asd_mav.companion.hold import AltitudePositionHold
from asd_mav.link import AttitudeMeasurement, LinkSession, LinkState, PositionMeasurement

DISARM_DELAY_US = 300_000  # zero thrust this long (simulated) after touch-down before disarming
TOUCHDOWN_WINDOW_US = 100_000  # touchdown figures: the worst over this much vehicle time before contact


class Phase(enum.Enum):
    CONNECT = "connect"  # handshake in progress (setpoints: neutral, zero thrust)
    TAKEOFF = "takeoff"
    SETTLE = "settle"
    SCENARIO = "scenario"
    LAND = "land"
    DISARM = "disarm"
    DONE = "done"


FLYING = frozenset({Phase.TAKEOFF, Phase.SETTLE, Phase.SCENARIO, Phase.LAND})


class Outcome(enum.Enum):
    COMPLETED = "completed"  # scenario flown, landed, disarmed
    STOPPED = "stopped"  # SIGINT/SIGTERM/SIGHUP: landed and disarmed early (or never armed)
    HARD_LANDING = "hard_landing"  # landed and disarmed, but touched down beyond the touchdown limits
    FAULT = "fault"  # the autopilot left offboard, disarmed, went silent, refused a request; never took off
    NO_AUTOPILOT = "no_autopilot"


@dataclass(frozen=True, slots=True)
class Touchdown:
    """The measured contact: the worst of the last ``TOUCHDOWN_WINDOW_US`` before it (LOCAL_POSITION_NED
    velocity, ATTITUDE tilt), and whether any exceeds its configured limit."""

    vertical_speed_m_s: float
    lateral_speed_m_s: float
    tilt_deg: float
    hard: bool

    def text(self) -> str:
        return (
            f"touchdown at {self.vertical_speed_m_s:.2f} m/s down, {self.lateral_speed_m_s:.2f} m/s "
            f"sideways, {self.tilt_deg:.1f}° tilt"
        )


@dataclass(frozen=True, slots=True)
class References:
    """One step's references: roll, pitch, yaw (rad) and collective thrust (normalised)."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust_norm: float


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


Finish = Callable[["Outcome", str], None]


class FlightSequence:
    """Phases and references of one flight. ``advance`` after each loop iteration, ``references`` per step;
    ``finish`` is called once with the outcome; ``on_takeoff`` when the controllers must start afresh."""

    def __init__(
        self,
        cfg: CompanionConfig,
        scenario: Scenario,
        link: LinkSession,
        hold: AltitudePositionHold,
        events: Events,
        *,
        finish: Finish,
        on_takeoff: Callable[[], None],
    ) -> None:
        self.cfg = cfg
        self.scenario = scenario
        self.link = link
        self._hold = hold
        self._events = events
        self._finish = finish
        self._on_takeoff = on_takeoff
        self.phase = Phase.CONNECT
        self._phase_t_us = 0
        self.phases: list[tuple[str, float]] = [(Phase.CONNECT.value, 0.0)]
        self._origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._yaw0 = 0.0
        self._alt_start_m = 0.0  # altitude target when the current ramp began (height above origin)
        self.alt_target_m = 0.0
        self._scenario_t0_us = 0
        self.stop_requested = False
        self._stop_why = ""
        self.fault_after: str | None = None  # the flight ends as FAULT with this text once landed/disarmed
        self._braking = False
        self._target_ne: tuple[float, float] = (0.0, 0.0)  # the position hold's horizontal target (NED)
        self._land_deadline_us: int | None = None
        self._handing_over = False
        self._near_ground: deque[tuple[int, float, float, float]] = deque()  # (t, v_down, v_lat, tilt)
        self.touchdown: Touchdown | None = None
        self._stop_deadline_us: int | None = None  # vehicle time by which a stop request must have landed

    @property
    def flying(self) -> bool:
        return self.phase in FLYING

    def request_stop(self, why: str = "") -> None:
        self.stop_requested = True
        if why and not self._stop_why:
            self._stop_why = why

    def land_early(self, text: str) -> None:
        if self.fault_after is None:
            self.fault_after = text
            self._events.say("error", f"{text}: landing")
        self.stop_requested = True

    def hover(self) -> float:
        return self._hold.hover_thrust_norm

    def altitude_m(self, pos: PositionMeasurement | None) -> float:
        """Measured height above the take-off point (m), 0 before any LOCAL_POSITION_NED."""
        return -(pos.pos_ned_m[2] - self._origin[2]) if pos is not None else 0.0

    # ------------------------------------------------------------------ phases

    def advance(self, t_us: int, att: AttitudeMeasurement | None, pos: PositionMeasurement | None) -> None:
        link = self.link
        if self.stop_requested:
            self._handle_stop(t_us)
        if self.phase is Phase.CONNECT:
            if link.state is LinkState.ACTIVE:
                self._origin = pos.pos_ned_m if pos else (0.0, 0.0, 0.0)
                self._target_ne = (self._origin[0], self._origin[1])
                self._yaw0 = att.euler_rad[2] if att else 0.0
                self._alt_start_m = self.alt_target_m = 0.0
                self._hold.reset()
                self._on_takeoff()
                self._enter(Phase.TAKEOFF, t_us)
            elif link.state is LinkState.DONE:
                if self.fault_after is not None:
                    self._finish(Outcome.FAULT, f"{self.fault_after}; stopped before arming")
                else:
                    self._finish(Outcome.STOPPED, "stopped before arming")
        elif self.phase is Phase.TAKEOFF:
            self._check_takeoff(t_us, pos)
        elif self.phase is Phase.SETTLE:
            if t_us - self._phase_t_us >= self.cfg.flight.settle_s * 1e6:
                self._scenario_t0_us = t_us
                self._enter(Phase.SCENARIO, t_us)
        elif self.phase is Phase.SCENARIO:
            if t_us - self._scenario_t0_us >= self.scenario.duration_s * 1e6:
                self._begin_landing(t_us)
        elif self.phase is Phase.LAND:
            self._check_landing(t_us, att, pos)
        elif self.phase is Phase.DISARM and link.state not in (LinkState.DISARMING, LinkState.DONE):
            # rotors at zero thrust for a moment so the vehicle rests on the ground, then disarm
            late = self._stop_deadline_us is not None and t_us > self._stop_deadline_us
            if t_us - self._phase_t_us >= DISARM_DELAY_US or late:
                link.begin_disarm()
        elif self.phase is Phase.DISARM and link.state is LinkState.DONE:
            self._enter(Phase.DONE, t_us)
            td = self.touchdown
            if self.fault_after is not None:
                self._finish(Outcome.FAULT, f"{self.fault_after}; disarmed on the ground")
            elif td is not None and td.hard:
                self._finish(Outcome.HARD_LANDING, f"hard landing: {td.text()} ({self._touchdown_limits()})")
            elif self.stop_requested:
                why = f" ({self._stop_why})" if self._stop_why else ""
                self._finish(Outcome.STOPPED, f"landed and disarmed on request{why}")
            else:
                landed = f"; {td.text()}" if td is not None else ""
                self._finish(
                    Outcome.COMPLETED, f"scenario {self.scenario.name!r} flown, landed and disarmed{landed}"
                )

    def _takeoff_alt(self) -> float:
        return (
            self.scenario.altitude_m
            if self.scenario.altitude_m is not None
            else self.cfg.flight.takeoff_altitude_m
        )

    def _check_takeoff(self, t_us: int, pos: PositionMeasurement | None) -> None:
        """Take-off ends at the measured altitude; past its deadline the vehicle never left the ground
        (disarm) or did not climb far enough (land); either way the outcome is FAULT."""
        f = self.cfg.flight
        goal = self._takeoff_alt()
        h = self.altitude_m(pos) if pos is not None else None
        if self.alt_target_m >= goal - 1e-9 and h is not None and h >= goal - f.takeoff_tolerance_m:
            self._enter(Phase.SETTLE, t_us)
            return
        took_s = (t_us - self._phase_t_us) / 1e6
        if took_s <= goal / f.climb_rate_m_s + f.takeoff_timeout_s:
            return
        h = h if h is not None else 0.0
        if h < f.liftoff_height_m:
            self.fault_after = (
                f"never left the ground: measured height {h:.2f} m {took_s:.1f} s after take-off began "
                f"(hover thrust {self.hover():.3f} of full: too heavy for the configured thrust?)"
            )
            self._events.say("error", self.fault_after)
            self._enter(Phase.DISARM, t_us)
        else:
            self.fault_after = f"take-off to {goal:g} m not reached: measured {h:.2f} m after {took_s:.1f} s"
            self._events.say("error", f"{self.fault_after}: landing")
            self._begin_landing(t_us)

    def _check_landing(
        self, t_us: int, att: AttitudeMeasurement | None, pos: PositionMeasurement | None
    ) -> None:
        """Brake to a stop, then descend; touchdown is the measured height below ``landed_altitude_m``.
        Past the landing's deadline (or the stop request's) hand over to the autopilot's LAND mode."""
        f = self.cfg.flight
        late = self._stop_deadline_us is not None and t_us > self._stop_deadline_us
        if self._handing_over:
            if self.link.state is LinkState.DONE:
                self._finish(Outcome.FAULT, f"{self.fault_after}; handed over to the autopilot's LAND mode")
            return
        if late or (self._land_deadline_us is not None and t_us > self._land_deadline_us):
            h = self.altitude_m(pos) if pos is not None else float("nan")
            why = "the stop signal's deadline passed" if late else "the landing's deadline passed"
            self.fault_after = self.fault_after or f"landing not finished ({why}; measured height {h:.2f} m)"
            self._events.say("error", f"{self.fault_after}: handing over to the autopilot's LAND mode")
            self._handing_over = True
            self.link.hand_over_land()
            return
        if self._braking:
            v = math.hypot(*pos.vel_ned_m_s[:2]) if pos is not None else 0.0
            braked_s = (t_us - self._phase_t_us) / 1e6
            if v < f.brake_speed_m_s or braked_s > f.brake_timeout_s:
                if v >= f.brake_speed_m_s:
                    self._events.say(
                        "warning", f"still at {v:.2f} m/s after {braked_s:.1f} s of braking: landing"
                    )
                self._braking = False
                h0 = max(self.alt_target_m, 0.0)
                final = min(h0, f.land_final_altitude_m)
                descent_s = (h0 - final) / f.land_rate_m_s + final / f.land_final_rate_m_s
                self._land_deadline_us = t_us + round((descent_s + f.land_timeout_s) * 1e6)
                self._events.event("descent", f"braked to {v:.2f} m/s in {braked_s:.2f} s: descending", t_us)
            return
        if pos is None or att is None:
            return
        h = self.altitude_m(pos)
        if h < f.land_final_altitude_m:
            roll, pitch = att.euler_rad[0], att.euler_rad[1]
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch)))))
            vn, ve, vd = pos.vel_ned_m_s
            self._near_ground.append((t_us, vd, math.hypot(vn, ve), tilt))
            while self._near_ground and self._near_ground[0][0] < t_us - TOUCHDOWN_WINDOW_US:
                self._near_ground.popleft()
        if h < f.landed_altitude_m and self.alt_target_m < f.landed_altitude_m:
            self._touched_down(t_us)
            self._enter(Phase.DISARM, t_us)

    def _touched_down(self, t_us: int) -> None:
        f = self.cfg.flight
        w = self._near_ground
        vd = max((x[1] for x in w), default=0.0)
        lat = max((x[2] for x in w), default=0.0)
        tilt = max((x[3] for x in w), default=0.0)
        hard = (
            vd > f.touchdown_vertical_speed_max_m_s
            or lat > f.touchdown_lateral_speed_max_m_s
            or tilt > f.touchdown_tilt_max_deg
        )
        self.touchdown = Touchdown(vd, lat, tilt, hard)
        self._events.event(
            "touchdown",
            self.touchdown.text(),
            t_us,
            vertical_speed_m_s=vd,
            lateral_speed_m_s=lat,
            tilt_deg=tilt,
            hard=hard,
        )
        if hard:
            self._events.say("warning", f"hard landing: {self.touchdown.text()} ({self._touchdown_limits()})")

    def _touchdown_limits(self) -> str:
        f = self.cfg.flight
        return (
            f"limits {f.touchdown_vertical_speed_max_m_s:g} m/s, {f.touchdown_lateral_speed_max_m_s:g} m/s, "
            f"{f.touchdown_tilt_max_deg:g}°"
        )

    def _handle_stop(self, t_us: int) -> None:
        if self._stop_deadline_us is not None:
            return
        self._stop_deadline_us = t_us + round(self.cfg.flight.stop_timeout_s * 1e6)
        self._events.say("link", f"stop requested ({self._stop_why})" if self._stop_why else "stop requested")
        if self.phase is Phase.CONNECT:
            if self.link.armed:
                self._enter(Phase.DISARM, t_us)
            else:
                self.link.stop()
        elif self.phase in (Phase.TAKEOFF, Phase.SETTLE, Phase.SCENARIO):
            self._begin_landing(t_us)

    def _begin_landing(self, t_us: int) -> None:
        self._alt_start_m = self.alt_target_m
        self._braking = True
        self._enter(Phase.LAND, t_us)

    def _enter(self, phase: Phase, t_us: int) -> None:
        self.phase = phase
        self._phase_t_us = t_us
        self.phases.append((phase.value, t_us / 1e6))
        self._events.event("phase", phase.value, t_us)
        self._events.notify("phase", f"{phase.value} at t = {t_us / 1e6:.2f} s")

    # ------------------------------------------------------------------ references

    def references(
        self, t_us: int, dt_s: float, att: AttitudeMeasurement, pos: PositionMeasurement | None
    ) -> References:
        """Roll, pitch, yaw references (rad) and thrust (normalised) for this step."""
        f = self.cfg.flight
        ph_t = (t_us - self._phase_t_us) / 1e6
        climb = 0.0
        if self.phase is Phase.TAKEOFF:
            climb = f.climb_rate_m_s
            self.alt_target_m = min(self._alt_start_m + climb * ph_t, self._takeoff_alt())
        elif self.phase is Phase.LAND and not self._braking:
            rate = f.land_rate_m_s if self.alt_target_m > f.land_final_altitude_m else f.land_final_rate_m_s
            climb = -rate
            self.alt_target_m = max(self.alt_target_m - rate * dt_s, -0.5)
        o = self._origin
        scenario_refs = None
        if self.phase is Phase.SCENARIO:
            scenario_refs = self.scenario.references_deg((t_us - self._scenario_t0_us) / 1e6)
        if pos is not None:
            self._free_axes(att.euler_rad[2], scenario_refs, pos)
        target = (self._target_ne[0], self._target_ne[1], o[2] - self.alt_target_m)
        p, v = (pos.pos_ned_m, pos.vel_ned_m_s) if pos else (target, (0.0, 0.0, 0.0))
        h = self._hold.step(
            dt_s=dt_s,
            pos_ned_m=p,
            vel_ned_m_s=v,
            target_ned_m=target,
            climb_rate_ref_m_s=climb,
            yaw_rad=att.euler_rad[2],
            roll_rad=att.euler_rad[0],
            pitch_rad=att.euler_rad[1],
        )
        roll_ref, pitch_ref, yaw_ref = h.roll_ref_rad, h.pitch_ref_rad, self._yaw0
        if scenario_refs is not None:
            r, pt, y = scenario_refs
            roll_ref = math.radians(r) if r is not None else roll_ref
            pitch_ref = math.radians(pt) if pt is not None else pitch_ref
            yaw_ref = wrap_pi(self._yaw0 + math.radians(y)) if y is not None else yaw_ref
        return References(roll_ref, pitch_ref, yaw_ref, h.thrust_norm)

    def _free_axes(
        self,
        yaw_rad: float,
        scenario_refs: tuple[float | None, float | None, float | None] | None,
        pos: PositionMeasurement,
    ) -> None:
        """Move the position hold's horizontal target along the axes it must not pull back on: both while
        braking (pure velocity damping: the vehicle stops where it is), and, during the scenario
        (``scenario_refs``: its roll, pitch, yaw references now), the axis a roll (right) or pitch (forward)
        reference drives — the other axis keeps its hold."""
        n, e = pos.pos_ned_m[0], pos.pos_ned_m[1]
        if self.phase is Phase.LAND and self._braking:
            self._target_ne = (n, e)
            return
        if scenario_refs is None:
            return
        r, p, _ = scenario_refs
        tn, te = self._target_ne
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        for free, (un, ue) in ((p is not None, (cy, sy)), (r is not None, (-sy, cy))):
            if free:  # move the target to the vehicle along this unit vector
                d = (n - tn) * un + (e - te) * ue
                tn, te = tn + d * un, te + d * ue
        self._target_ne = (tn, te)
