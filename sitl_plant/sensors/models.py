"""Sensor models sampled on demand at the plant's current time: IMU, attitude estimate, ESC telemetry.

Each model takes its own ``numpy.random.Generator`` and reads its noise by physics step (``noise.StepNoise``):
a sample at simulated time t has the same value whatever was sampled before, so a run is reproduced by its
seed and the simulated times of its samples, and no stream's schedule shifts another's values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl_plant.dynamics.model import Quadrotor
from sitl_plant.dynamics.rotation import quat_to_euler, wrap_pi
from sitl_plant.sensors.config import SensorsConfig
from sitl_plant.sensors.noise import GaussMarkovNoise, StepNoise

RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One IMU reading at ``t_us`` (simulated µs since boot): body FRD rates and specific force."""

    t_us: int
    gyro_rad_s: tuple[float, float, float]
    accel_m_s2: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    """The autopilot's attitude estimate at ``t_us``: ZYX Euler angles (rad) and body rates (rad/s)."""

    t_us: int
    euler_rad: tuple[float, float, float]
    rate_rad_s: tuple[float, float, float]


class Imu:
    """Gyro = true body rate + constant bias + white noise; accelerometer = true specific force at the CoM
    (so it sees the lift fluctuation through the thrust) + bias + white noise."""

    def __init__(self, cfg: SensorsConfig, rng: np.random.Generator) -> None:
        b = rng.standard_normal(6)
        self._gb = tuple(cfg.gyro_bias_sigma_rad_s * float(v) for v in b[:3])
        self._ab = tuple(cfg.accel_bias_sigma_m_s2 * float(v) for v in b[3:])
        self._n = StepNoise(rng, 6)  # gyro x, y, z, accel x, y, z
        self._gs = cfg.gyro_noise_rad_s
        self._as = cfg.accel_noise_m_s2

    @property
    def noise_sigma(self) -> tuple[float, float]:
        """White-noise σ: (gyro rad/s, accelerometer m/s²)."""
        return self._gs, self._as

    def set_noise_sigma(self, gyro_rad_s: float, accel_m_s2: float) -> None:
        """Change the white-noise σ (gyro rad/s, accelerometer m/s²); the noise sequence itself is kept."""
        self._gs, self._as = gyro_rad_s, accel_m_s2

    def sample(self, plant: Quadrotor) -> ImuSample:
        n = self._n.at(plant.steps)
        gs, as_, gb, ab = self._gs, self._as, self._gb, self._ab
        f = plant.specific_force
        return ImuSample(
            plant.t_us,
            (plant.p + gb[0] + gs * n[0], plant.q + gb[1] + gs * n[1], plant.r + gb[2] + gs * n[2]),
            (f[0] + ab[0] + as_ * n[3], f[1] + ab[1] + as_ * n[4], f[2] + ab[2] + as_ * n[5]),
        )


class AttitudeEstimator:
    """Truth plus a modelled estimator error: each Euler angle carries a first-order Gauss-Markov error
    (σ ``attitude_error_sigma_rad``, correlation time ``attitude_error_time_constant_s``) that evolves at
    every physics step, sampled or not; rates are the true rates plus gyro-like white noise. This stands in
    for an EKF: slowly wandering angle error, no lag."""

    def __init__(self, cfg: SensorsConfig, rng: np.random.Generator, dt_s: float) -> None:
        self._n = GaussMarkovNoise(
            rng, 3, cfg.attitude_error_sigma_rad, cfg.attitude_error_time_constant_s / dt_s, white=3
        )
        self._rate_sigma = cfg.gyro_noise_rad_s

    def sample(self, plant: Quadrotor) -> AttitudeSample:
        n = self._n.at(plant.steps)  # angle errors (rad), then three standard normals for the rates
        roll, pitch, yaw = quat_to_euler(plant.qw, plant.qx, plant.qy, plant.qz)
        rs = self._rate_sigma
        return AttitudeSample(
            plant.t_us,
            (wrap_pi(roll + n[0]), pitch + n[1], wrap_pi(yaw + n[2])),
            (plant.p + rs * n[3], plant.q + rs * n[4], plant.r + rs * n[5]),
        )


class EscTelemetry:
    """Rotor speeds in rpm (ϖ·60/2π) with white noise, rounded and clipped to uint16."""

    def __init__(self, cfg: SensorsConfig, rng: np.random.Generator) -> None:
        self._n = StepNoise(rng, 4)
        self._s = cfg.rpm_noise

    def sample_rpm(self, plant: Quadrotor) -> tuple[int, int, int, int]:
        n = self._n.at(plant.steps)
        s = self._s
        out = [min(65535, max(0, round(w * RAD_S_TO_RPM + s * v))) for w, v in zip(plant.w, n, strict=True)]
        return out[0], out[1], out[2], out[3]


@dataclass(frozen=True, slots=True)
class SensorSuite:
    """The three sensor models, each with its own generator spawned from the session seed."""

    imu: Imu
    attitude: AttitudeEstimator
    esc: EscTelemetry

    @classmethod
    def from_seed(cls, cfg: SensorsConfig, seed: int, dt_s: float) -> SensorSuite:
        """The suite for a plant stepped every ``dt_s`` seconds (the attitude error evolves per step)."""
        imu_rng, att_rng, esc_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
        return cls(Imu(cfg, imu_rng), AttitudeEstimator(cfg, att_rng, dt_s), EscTelemetry(cfg, esc_rng))
