"""Sweep specs (``configs/sweeps/*.toml``): which controllers fly which scenarios, how many samples, and the
distributions of the plant's uncertain parameters. Loaded into frozen dataclasses; errors name the file and
the dotted field.

TOML layout::

    name = "default"
    controllers = ["pi", "tracked", "px4pid"]
    scenarios = ["vib_w500"]
    samples = 340                    # every controller flies every sample of every scenario
    seed = 1                         # with the sample index, the whole sample (parameters and sensor noise)
    duration_s = 12.0                # scenario seconds (optional: the scenario file's)
    [params.inertia_scale_x]         # one table per uncertain parameter; those left out stay nominal
    dist = "uniform"
    low = 0.7
    high = 1.3
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, fields
from pathlib import Path

from asd_mav.configio import load_dataclass, read_toml
from asd_mav.control.factory import KINDS
from asd_mav.errors import ConfigError
from asd_mav.evaluate.grid import SCENARIOS_DIR
from asd_mav.evaluate.variants import VARIANTS
from asd_mav.paths import CONFIG_DIR
from sitl_plant.autopilot.config import LINK_JITTER_MAX_S

SWEEPS_DIR = CONFIG_DIR / "sweeps"
DEFAULT_SPEC = SWEEPS_DIR / "default.toml"


class DistKind(enum.Enum):
    """How a parameter is drawn."""

    FIXED = "fixed"  # always ``value``
    UNIFORM = "uniform"  # in [low, high)
    NORMAL = "normal"  # mean, sigma, clipped to [low, high] where given
    CHOICE = "choice"  # one of ``values``, equally likely


@dataclass(frozen=True, slots=True)
class Dist:
    """One parameter's distribution (the parameter's unit; see :class:`Params`)."""

    dist: DistKind = DistKind.FIXED
    value: float = math.nan
    low: float = -math.inf
    high: float = math.inf
    mean: float = math.nan
    sigma: float = math.nan
    values: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        k = self.dist
        if k is DistKind.FIXED and not math.isfinite(self.value):
            raise ConfigError("value", "a fixed parameter needs a finite value")
        if k is DistKind.UNIFORM and not (math.isfinite(self.low) and math.isfinite(self.high)):
            raise ConfigError("low", "a uniform parameter needs finite low and high")
        if k is DistKind.UNIFORM and not self.low < self.high:
            raise ConfigError("high", f"must exceed low ({self.low}), got {self.high}")
        if k is DistKind.NORMAL and not (math.isfinite(self.mean) and self.sigma >= 0):
            raise ConfigError("sigma", "a normal parameter needs a finite mean and sigma >= 0")
        if k is DistKind.NORMAL and not self.low < self.high:
            raise ConfigError("high", f"must exceed low ({self.low}), got {self.high}")
        if k is DistKind.CHOICE and not self.values:
            raise ConfigError("values", "a choice parameter needs at least one value")

    @property
    def varies(self) -> bool:
        return self.dist is not DistKind.FIXED and not (
            self.dist is DistKind.CHOICE and len(self.values) == 1
        )


def _nominal(v: float) -> Dist:
    return Dist(DistKind.FIXED, value=v)


@dataclass(frozen=True, slots=True)
class Params:
    """The uncertain parameters and what each means to the SITL (body FRD; nominal by default).

    Per-rotor parameters (``*_per_rotor``) are drawn once for each of the four rotors.
    """

    payload_mass_kg: Dist = field(default_factory=lambda: _nominal(0.0))  # replaces the scenario's payload
    payload_offset_x_m: Dist = field(default_factory=lambda: _nominal(0.0))  # payload CoM, forward
    payload_offset_y_m: Dist = field(default_factory=lambda: _nominal(0.0))  # payload CoM, right
    payload_offset_z_m: Dist = field(default_factory=lambda: _nominal(0.05))  # payload CoM, down
    inertia_scale_x: Dist = field(default_factory=lambda: _nominal(1.0))  # × the airframe's Jx
    inertia_scale_y: Dist = field(default_factory=lambda: _nominal(1.0))
    inertia_scale_z: Dist = field(default_factory=lambda: _nominal(1.0))
    actuator_lag_scale: Dist = field(default_factory=lambda: _nominal(1.0))  # × motor time constant
    actuator_delay_samples: Dist = field(default_factory=lambda: _nominal(0.0))  # loop periods, integer
    harmonic_amplitude_scale_per_rotor: Dist = field(default_factory=lambda: _nominal(1.0))  # × first A_i
    harmonic_phase_offset_rad_per_rotor: Dist = field(default_factory=lambda: _nominal(0.0))  # + φ_i
    second_harmonic_amplitude_n_per_rotor: Dist = field(default_factory=lambda: _nominal(0.0))  # A_i², N
    imbalance_torque_roll_nm: Dist = field(default_factory=lambda: _nominal(0.0))  # + constant body torque
    imbalance_torque_pitch_nm: Dist = field(default_factory=lambda: _nominal(0.0))
    sensor_noise_scale: Dist = field(default_factory=lambda: _nominal(1.0))  # × every sensor σ
    # a jittery link: each setpoint takes effect U₁ + U₂ later, each uniform in [0, this] s (0.0027: p99 5 ms)
    link_jitter_s: Dist = field(default_factory=lambda: _nominal(0.0))

    def __post_init__(self) -> None:
        for f in fields(self):
            d: Dist = getattr(self, f.name)
            lo = min([d.value, d.low, d.mean - 4 * d.sigma, *d.values], key=_finite_or_inf)
            if f.name in _NON_NEGATIVE and _finite_or_inf(lo) < 0.0:
                raise ConfigError(f"params.{f.name}", "cannot be negative (set low >= 0)")
        delay = self.actuator_delay_samples
        if delay.dist not in (DistKind.FIXED, DistKind.CHOICE) or any(
            v != int(v) for v in (*delay.values, *([delay.value] if delay.dist is DistKind.FIXED else []))
        ):
            raise ConfigError("params.actuator_delay_samples", "must be fixed or a choice of whole numbers")
        jitter = self.link_jitter_s
        most = {
            DistKind.FIXED: jitter.value,
            DistKind.UNIFORM: jitter.high,
            DistKind.NORMAL: jitter.high,
            DistKind.CHOICE: max(jitter.values, default=0.0),
        }[jitter.dist]
        if not most <= LINK_JITTER_MAX_S:
            raise ConfigError("params.link_jitter_s", f"can reach {most} s: at most {LINK_JITTER_MAX_S} s")


def _finite_or_inf(v: float) -> float:
    return v if math.isfinite(v) else math.inf


_NON_NEGATIVE = frozenset(
    {
        "payload_mass_kg",
        "inertia_scale_x",
        "inertia_scale_y",
        "inertia_scale_z",
        "actuator_lag_scale",
        "actuator_delay_samples",
        "harmonic_amplitude_scale_per_rotor",
        "second_harmonic_amplitude_n_per_rotor",
        "sensor_noise_scale",
        "link_jitter_s",
    }
)


@dataclass(frozen=True, slots=True)
class SweepSpec:
    """A sweep: ``samples`` draws of :class:`Params` (from ``seed``), each flown by every controller on every
    scenario (``duration_s`` of scenario time; None: the scenario file's)."""

    name: str
    controllers: tuple[str, ...]
    scenarios: tuple[str, ...]
    samples: int
    seed: int = 1
    duration_s: float | None = None
    description: str = ""
    params: Params = field(default_factory=Params)

    def __post_init__(self) -> None:
        if not self.controllers:
            raise ConfigError("controllers", "name at least one controller")
        for k in self.controllers:
            if k not in KINDS and k not in VARIANTS:
                raise ConfigError(
                    "controllers", f"unknown controller {k!r} (expected one of {[*KINDS, *VARIANTS]})"
                )
        if not self.scenarios:
            raise ConfigError("scenarios", "name at least one scenario")
        for s in self.scenarios:
            if not (SCENARIOS_DIR / f"{s}.toml").is_file():
                raise ConfigError("scenarios", f"no scenario {s!r} in {SCENARIOS_DIR}")
        if self.samples < 1:
            raise ConfigError("samples", f"must be >= 1, got {self.samples}")
        if self.seed < 0:
            raise ConfigError("seed", f"must be >= 0, got {self.seed}")
        if self.duration_s is not None and not 0.5 < self.duration_s <= 600:
            raise ConfigError("duration_s", f"must be in (0.5, 600] s, got {self.duration_s}")


def load_spec(path: str | Path) -> SweepSpec:
    """Read a sweep spec; errors name the file and the dotted field (``params.inertia_scale_x.high``)."""
    return load_dataclass(SweepSpec, read_toml(path), str(path))
