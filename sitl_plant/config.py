"""The whole SITL configuration, one TOML file (``configs/airframes/*.toml``), loaded into frozen dataclasses.

Sections: ``[airframe]``, ``[payload]``, ``[[harmonics]]``, ``[disturbance]``, ``[actuator]``, ``[sensors]``,
``[autopilot]`` (with ``[autopilot.inner]`` and ``[autopilot.streams]``) and ``[sim]``. Every field has the
Qball-X4 default, so a missing section means the Qball-X4 airframe.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from asd_mav.configio import load_dataclass, read_toml
from asd_mav.errors import ConfigError
from sitl_plant.autopilot.config import ActuatorScaling, AutopilotConfig
from sitl_plant.dynamics.config import AirframeConfig, PayloadConfig, RotorHarmonic
from sitl_plant.sensors.config import SensorsConfig


@dataclass(frozen=True, slots=True)
class DisturbanceConfig:
    """A constant body torque added to the rotors' (N·m, body FRD)."""

    torque_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Physics rate, truth-log rate and lockstep timeout."""

    physics_hz: int = 2000  # fixed step; must divide 1e6 (integer µs) and be >= 2000
    truth_log_hz: float = 1000.0
    lockstep_timeout_ms: float = 100.0  # wall time to wait for the stamped setpoint

    def __post_init__(self) -> None:
        if self.physics_hz < 2000 or 1_000_000 % self.physics_hz != 0:
            raise ConfigError("physics_hz", f"must be >= 2000 and divide 1e6, got {self.physics_hz}")
        if not 0.0 < self.truth_log_hz <= self.physics_hz:
            raise ConfigError("truth_log_hz", "must be in (0, physics_hz]")
        if not self.lockstep_timeout_ms > 0.0:
            raise ConfigError("lockstep_timeout_ms", "must be > 0")


@dataclass(frozen=True, slots=True)
class SitlConfig:
    """Everything the plant process needs besides the seed and the network addresses."""

    airframe: AirframeConfig = AirframeConfig()  # noqa: RUF009 - frozen
    payload: PayloadConfig = PayloadConfig()  # noqa: RUF009
    harmonics: tuple[RotorHarmonic, ...] = ()
    disturbance: DisturbanceConfig = DisturbanceConfig()
    actuator: ActuatorScaling = ActuatorScaling()  # noqa: RUF009
    sensors: SensorsConfig = SensorsConfig()  # noqa: RUF009
    autopilot: AutopilotConfig = AutopilotConfig()  # noqa: RUF009
    sim: SimConfig = SimConfig()


def load_sitl_config(path: str | Path) -> SitlConfig:
    """Read a SITL TOML file; errors name the file and the dotted field."""
    data = read_toml(path)
    return load_dataclass(SitlConfig, data, str(path))


def config_to_dict(cfg: Any) -> Any:
    """The config as plain JSON-able values (enums by value), for the log's metadata."""
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return {f.name: config_to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, tuple):
        return [config_to_dict(v) for v in cfg]
    if hasattr(cfg, "value") and hasattr(cfg, "name"):
        return cfg.value
    return cfg
