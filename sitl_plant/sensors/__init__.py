"""Sensor models for the plant (see README.md)."""

from sitl_plant.sensors.config import SensorsConfig
from sitl_plant.sensors.models import (
    AttitudeEstimator,
    AttitudeSample,
    EscTelemetry,
    Imu,
    ImuSample,
    SensorSuite,
)
from sitl_plant.sensors.noise import GaussMarkovNoise, StepNoise

__all__ = [
    "AttitudeEstimator",
    "AttitudeSample",
    "EscTelemetry",
    "GaussMarkovNoise",
    "Imu",
    "ImuSample",
    "SensorSuite",
    "SensorsConfig",
    "StepNoise",
]
