"""Synthetic session logs written through the real :class:`SessionLog` with the declared topics.

For tests, benchmarks and demos: a hovering vehicle whose roll/pitch carry a sinusoidal vibration at the
rotor frequency (known amplitude), plus reference steps followed by a first-order response and seeded noise.
``side="companion"`` writes ``/mavlink/in/ATTITUDE``, ``/mavlink/in/HIGHRES_IMU``,
``/mavlink/in/ESC_TELEMETRY_1_TO_4`` (50 Hz), ``/mavlink/out/SET_ACTUATOR_CONTROL_TARGET``, ``/controller``
and ``/events``; ``side="sitl"`` writes ``/sitl/truth``, ``/sitl/stats`` (1 Hz) and ``/events``.
Time: publish time = simulated ns since boot; log time from the injected clock (advanced in lockstep).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from asd_mav.mav import mavlink
from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.mavlink import log_mavlink
from asd_mav.mcaplog.writer import SessionLog
from asd_mav.timebase import ManualClock


@dataclass(frozen=True, slots=True)
class SyntheticFlight:
    """What to synthesise. Angles in rad, amplitudes are sinusoid peaks."""

    duration_s: float = 10.0
    rate_hz: float = 500.0
    rotor_speed_rad_s: float = 500.0
    vibration_rad: tuple[float, float, float] = (0.002, 0.001, 0.0)  #: peak angle amplitude per axis
    #: (time s, axis index, new reference rad) reference steps
    steps: tuple[tuple[float, int, float], ...] = ()
    response_tau_s: float = 0.2  #: first-order time constant of the attitude following the reference
    noise_rad: float = 1e-5  #: white measurement noise (std) on angles
    latency_us: float = 150.0  #: mean loop latency logged in /controller
    seed: int = 1
    rejected_events: int = 0  #: number of "rejected_input" events to log
    chunk_size_bytes: int = 64 * 1024


def write_synthetic_session(
    path: str | Path, flight: SyntheticFlight, *, side: str = "companion", real_mavlink: bool = True
) -> Path:
    """Write the log and return its path; ``real_mavlink=False`` logs the same fields as plain dicts."""
    rng = np.random.default_rng(flight.seed)
    clock = ManualClock()
    n = round(flight.duration_s * flight.rate_hz)
    dt_ns = round(1e9 / flight.rate_hz)
    t = np.arange(n) * dt_ns * 1e-9
    w = flight.rotor_speed_rad_s
    ref = np.zeros((n, 3))
    for t_step, axis, value in sorted(flight.steps):
        ref[t >= t_step, axis] = value
    # first-order response of the attitude to the (piecewise-constant) reference, exact discretisation
    a = math.exp(-(dt_ns * 1e-9) / flight.response_tau_s)
    y = np.zeros((n, 3))
    for k in range(1, n):
        y[k] = a * y[k - 1] + (1 - a) * ref[k - 1]
    ydot = np.vstack([np.zeros(3), np.diff(y, axis=0) / (dt_ns * 1e-9)])
    vib = np.asarray(flight.vibration_rad)
    phase = np.array([0.3, 1.1, 2.0])
    angle = y + vib * np.sin(w * t[:, None] + phase)
    rate = ydot + vib * w * np.cos(w * t[:, None] + phase)
    meas = angle + flight.noise_rad * rng.standard_normal((n, 3))
    u = 0.05 * (ref - meas) + 0.01 * rng.standard_normal((n, 3))
    lat = flight.latency_us * (1 + 0.2 * rng.standard_normal(n)).clip(0.2)
    rpm = round(w * 60 / (2 * math.pi))
    esc_every = max(1, round(flight.rate_hz / 50))
    stats_every = max(1, round(flight.rate_hz))
    reject_at = (
        set(np.linspace(0, n - 1, flight.rejected_events, dtype=int).tolist())
        if flight.rejected_events
        else set()
    )
    meta = {"synthetic": True, "side": side, "seed": flight.seed, "config": _flight_meta(flight)}
    with SessionLog(path, metadata=meta, clock=clock, chunk_size_bytes=flight.chunk_size_bytes) as log:
        log.event("mode", "OFFBOARD", publish_time_ns=0, mode="OFFBOARD")
        n_rejected = 0
        for k in range(n):
            clock.advance_ns(dt_ns)
            t_ns = k * dt_ns
            t_us = t_ns // 1000
            if side == "companion":
                r, p, yy = (float(v) for v in meas[k])
                pr, qr, rr = (float(v) for v in rate[k])
                if real_mavlink:
                    log_mavlink(
                        log, "in", mavlink.MAVLink_attitude_message(t_us // 1000, r, p, yy, pr, qr, rr)
                    )
                    imu = mavlink.MAVLink_highres_imu_message(
                        t_us, 0.0, 0.0, -9.80665, pr, qr, rr, 0.0, 0.0, 0.0, 1013.0, 0.0, 0.0, 20.0, 0x3F, 0
                    )
                    log_mavlink(log, "in", imu)
                else:
                    log.write(
                        T.IN_ATTITUDE,
                        {"time_boot_ms": t_us // 1000, "roll": r, "pitch": p, "yaw": yy,
                         "rollspeed": pr, "pitchspeed": qr, "yawspeed": rr},
                        publish_time_ns=(t_us // 1000) * 1_000_000,
                    )  # fmt: skip
                    log.write(
                        T.IN_HIGHRES_IMU,
                        {"time_usec": t_us, "xacc": 0.0, "yacc": 0.0, "zacc": -9.80665,
                         "xgyro": pr, "ygyro": qr, "zgyro": rr},
                        publish_time_ns=t_us * 1000,
                    )  # fmt: skip
                if k % esc_every == 0:
                    esc = mavlink.MAVLink_esc_telemetry_1_to_4_message(
                        [20] * 4, [1600] * 4, [300] * 4, [0] * 4, [rpm] * 4, [0] * 4
                    )
                    log_mavlink(log, "in", esc)
                err = [float(v) for v in meas[k] - ref[k]]
                uk = [float(v) for v in u[k]]
                torque = [max(-1.0, min(1.0, v)) for v in uk]
                log.write(
                    T.CONTROLLER,
                    {
                        "t_ns": t_ns,
                        "dt_s": dt_ns * 1e-9,
                        "mode": "offboard",
                        "angle_error_rad": err,
                        "rate_rad_s": [pr, qr, rr],
                        "y": uk,
                        "d_l": uk,
                        "u": uk,
                        "u_sat": torque,
                        "saturated": [False, False, False],
                        "omega0_rad_s": w,
                        "rotor_speed_rad_s": w,
                        "torque_cmd_nm": torque,
                        "ref_rad": [float(v) for v in ref[k]],
                        "thrust_norm": 0.343,
                        "latency_us": float(lat[k]),
                        "deadline_miss": bool(lat[k] > 4 * flight.latency_us),
                    },
                    publish_time_ns=t_ns,
                )
                if real_mavlink:
                    sp = mavlink.MAVLink_set_actuator_control_target_message(
                        t_us, 0, 1, 1, [*torque, 0.343, 0.0, 0.0, 0.0, 0.0]
                    )
                    log_mavlink(log, "out", sp)
                else:
                    log.write(
                        T.mavlink_topic("out", "SET_ACTUATOR_CONTROL_TARGET"),
                        {"time_usec": t_us, "group_mlx": 0, "target_system": 1, "target_component": 1,
                         "controls": [*torque, 0.343, 0.0, 0.0, 0.0, 0.0]},
                        publish_time_ns=t_us * 1000,
                    )  # fmt: skip
            else:
                qw, qx, qy, qz = _quat(*(float(v) for v in angle[k]))
                log.write(
                    T.SITL_TRUTH,
                    {
                        "t_ns": t_ns,
                        "quat_wxyz": [qw, qx, qy, qz],
                        "euler_rad": [float(v) for v in angle[k]],
                        "rate_rad_s": [float(v) for v in rate[k]],
                        "pos_ned_m": [0.0, 0.0, -1.0],
                        "vel_ned_m_s": [0.0, 0.0, 0.0],
                        "rotor_speed_rad_s": [w, w, w, w],
                        "rotor_angle_rad": [float((w * t[k] + i) % (2 * math.pi)) for i in range(4)],
                        "harmonic_torque_nm": [0.0, 0.0, 0.0],
                        "disturbance_torque_nm": [0.0, 0.0, 0.0],
                        "payload_kg": 0.0,
                        "armed": True,
                        "mode": "OFFBOARD",
                    },
                    publish_time_ns=t_ns,
                )
                if k % stats_every == 0:
                    log.write(
                        T.SITL_STATS,
                        {
                            "t_ns": t_ns,
                            "rejected": {"non_finite": n_rejected, "out_of_range": 0},
                            "rejected_total": n_rejected,
                            "lockstep_timeouts": 0,
                        },
                        publish_time_ns=t_ns,
                    )
            if k in reject_at:
                n_rejected += 1
                log.event("rejected_input", "non-finite setpoint", publish_time_ns=t_ns, reason="nonfinite")
    return Path(path)


def _quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def _flight_meta(f: SyntheticFlight) -> dict[str, object]:
    out: dict[str, object] = {}
    for name in f.__dataclass_fields__:
        v = getattr(f, name)
        out[name] = [list(x) if isinstance(x, Sequence) else x for x in v] if isinstance(v, tuple) else v
    return out
