"""The plant in one process, without sockets: dynamics + sensors + autopilot, stepped in simulated time."""

from __future__ import annotations

import math

import numpy as np

from asd_mav.mav import mavlink
from sitl_plant.autopilot.autopilot import Autopilot
from sitl_plant.config import SitlConfig
from sitl_plant.dynamics.model import InitialState, Quadrotor
from sitl_plant.dynamics.rotation import quat_to_euler
from sitl_plant.sensors.models import SensorSuite

JITTER_STREAM = 3  #: spawn key of the link jitter's generator under the session seed


class Simulation:
    """One vehicle. ``step()`` advances one physics period and returns the messages due then."""

    def __init__(self, cfg: SitlConfig, seed: int, initial: InitialState = InitialState()) -> None:  # noqa: B008
        self.cfg = cfg
        self.seed = seed
        self.plant = Quadrotor(
            cfg.airframe,
            physics_hz=cfg.sim.physics_hz,
            harmonics=cfg.harmonics,
            payload=cfg.payload,
            disturbance_torque_nm=cfg.disturbance.torque_nm,
            initial=initial,
        )
        self.sensors = SensorSuite.from_seed(cfg.sensors, seed, self.plant.dt_s)
        # the link jitter's own stream: the session seed's fourth child (the sensors have the first three)
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(JITTER_STREAM,)))
        self.autopilot = Autopilot(cfg.autopilot, cfg.actuator, cfg.airframe, self.plant, self.sensors, rng)

    def step(self) -> list[mavlink.MAVLink_message]:
        """control → physics → streams, for one physics period."""
        self.autopilot.control()
        self.plant.step()
        return self.autopilot.due()

    def advance(self, max_steps: int) -> tuple[list[mavlink.MAVLink_message], int]:
        """Up to ``max_steps`` periods, stopping after the first that has messages due: (messages, steps).

        The same result as calling ``step()`` that many times: stretches where the autopilot's control is
        idle and nothing is due are run as one batch (``Quadrotor.step_n``).
        """
        ap, plant = self.autopilot, self.plant
        dt = plant.dt_us
        done = 0
        while done < max_steps:
            t = plant.t_us
            idle_until = ap.control_idle_until_us()
            if idle_until >= t:
                k = min(max_steps - done, (idle_until - t) // dt + 1, max(1, -(-(ap.next_due_us - t) // dt)))
                plant.step_n(k)
                done += k
            else:
                ap.control()
                plant.step_n(1)
                done += 1
            out = ap.due()
            if out:
                return out, done
        return [], done

    def truth(self) -> dict[str, object]:
        """The ``/sitl/truth`` record for now."""
        p = self.plant
        roll, pitch, yaw = quat_to_euler(p.qw, p.qx, p.qy, p.qz)
        d = p.disturbance_torque_nm
        h = p.harm_torque
        th = p.theta
        return {
            "t_ns": p.t_ns,
            "quat_wxyz": [p.qw, p.qx, p.qy, p.qz],
            "euler_rad": [roll, pitch, yaw],
            "rate_rad_s": [p.p, p.q, p.r],
            "pos_ned_m": [p.px, p.py, p.pz],
            "vel_ned_m_s": [p.vx, p.vy, p.vz],
            "rotor_speed_rad_s": list(p.w),
            "rotor_angle_rad": [th[0], th[1], th[2], th[3]],
            "harmonic_torque_nm": [h[0], h[1], h[2]],
            "disturbance_torque_nm": [d[0], d[1], d[2]],
            "payload_kg": p.payload.mass_kg,  # the plant's own: a parameter may change it in flight
            "armed": self.autopilot.armed,
            "mode": self.autopilot.mode.name,
        }


def hover_initial(cfg: SitlConfig, altitude_m: float = 10.0) -> InitialState:
    """Airborne at ``altitude_m``, rotors at the bare airframe's hover speed (for tests and benches)."""
    w = cfg.airframe.hover_rotor_speed_rad_s
    if not math.isfinite(w):
        raise ValueError("no hover speed")
    return InitialState(pos_ned_m=(0.0, 0.0, -altitude_m), rotor_speed_rad_s=(w, w, w, w))
