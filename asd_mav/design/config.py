"""Controller configuration: frozen dataclasses loaded from TOML (``configs/qball_x4.toml`` and others).

Layout shared by every controller file::

    [airframe]         inertia_kg_m2 = [Jx, Jy, Jz]                      (nominal J0, body FRD)
    [actuator_design]  per-axis model for ACTUATOR output (torque):
                       model = "actuator_lag", bandwidth_rad_s = 15.0: PI paper eq. (32),
                       x = [angle_err, rate, L]
                       model = "rigid": vibration paper eq. (11), x = [angle_err, rate]
                       gains = [...] with gain_convention = "plus" (A = A0 + B Kᵀ) or "minus"
                       (A = A0 − b kᵀ, vibration paper), or eigenvalues = [...]
                       output_eigenvalue (optional; default: the slowest / the first chosen)
    [rates_design]     model = "rate_loop", per-axis model for RATES output: x = [angle_err, rate],
                       rate' = ω_i (rate_cmd − rate), bandwidth_rad_s = ω_i (required), gains or eigenvalues
    [filter]           epsilon_s, omega0_rad_s, q, harmonics, bandpass_on_yaw
    [discrete]         loop_period_s, analysis_periods_s, method ("tustin" | "zoh"), prewarp
    [tracked]          (optional) --controller tracked: delay_samples, q, epsilon_s, rigid_lag_s,
                       rotor_filter_s, spread_rad_s (see TrackedConfig)

This module is pure data and validation; reading the file is :func:`load_controller_config`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from asd_mav.configio import load_dataclass, read_toml
from asd_mav.design.filters import FilterSpec
from asd_mav.design.procedure import AsdDesign, FloatArray, design
from asd_mav.errors import ConfigError


class GainConvention(enum.Enum):
    """Sign convention of configured gains: PLUS ``A = A0 + B Kᵀ`` (PI paper), MINUS ``A = A0 − b kᵀ``."""

    PLUS = "plus"
    MINUS = "minus"


class AxisModel(enum.Enum):
    """Per-axis design model (x = [angle_err rad, rate rad/s, (L rad/s²)])."""

    ACTUATOR_LAG = "actuator_lag"  # PI paper eq. (32): L' = −ω L + ω J0⁻¹ τ, ω = bandwidth_rad_s
    RIGID = "rigid"  # vibration paper eq. (11): rate' = J0⁻¹ τ
    RATE_LOOP = "rate_loop"  # closed inner rate loop: rate' = ω_i (rate_cmd − rate), ω_i = bandwidth_rad_s


class DiscreteKind(enum.Enum):
    """Discretisation of the runtime controller."""

    TUSTIN = "tustin"
    ZOH = "zoh"


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(name, f"must be > 0, got {value}")


@dataclass(frozen=True, slots=True)
class AirframeConfig:
    """Nominal inertia J0 = diag(inertia_kg_m2), kg m², body FRD axes."""

    inertia_kg_m2: tuple[float, float, float]

    def __post_init__(self) -> None:
        for i, v in enumerate(self.inertia_kg_m2):
            _positive(f"inertia_kg_m2[{i}]", v)


@dataclass(frozen=True, slots=True)
class AxisDesignConfig:
    """One axis's design model and Step-1 choice (see the module docstring)."""

    model: AxisModel
    bandwidth_rad_s: float | None = None
    gains: tuple[float, ...] | None = None
    gain_convention: GainConvention = GainConvention.PLUS
    eigenvalues: tuple[float, ...] | None = None
    output_eigenvalue: float | None = None

    def __post_init__(self) -> None:
        if self.model is AxisModel.RIGID:
            if self.bandwidth_rad_s is not None:
                raise ConfigError("bandwidth_rad_s", "not used by the rigid model (remove it)")
        elif self.bandwidth_rad_s is None:
            raise ConfigError("bandwidth_rad_s", f"missing (required by model {self.model.value!r})")
        else:
            _positive("bandwidth_rad_s", self.bandwidth_rad_s)
        if (self.gains is None) == (self.eigenvalues is None):
            raise ConfigError("gains", "give exactly one of gains or eigenvalues")
        n = self.n_states
        if self.gains is not None and len(self.gains) != n:
            raise ConfigError("gains", f"must have {n} elements for this model, got {len(self.gains)}")
        if self.eigenvalues is not None:
            if len(self.eigenvalues) != n:
                raise ConfigError(
                    "eigenvalues", f"must have {n} elements for this model, got {len(self.eigenvalues)}"
                )
            if any(v >= 0 for v in self.eigenvalues):
                raise ConfigError("eigenvalues", f"must all be negative, got {list(self.eigenvalues)}")
        if self.output_eigenvalue is not None and self.output_eigenvalue >= 0:
            raise ConfigError("output_eigenvalue", f"must be negative, got {self.output_eigenvalue}")

    @property
    def n_states(self) -> int:
        """3 with the actuator state L, else 2."""
        return 3 if self.model is AxisModel.ACTUATOR_LAG else 2


@dataclass(frozen=True, slots=True)
class FilterConfig:
    """Q filter: ε (s), band-pass centre ω0 (rad/s), quality q, harmonics k (band-passes at k·ω0)."""

    epsilon_s: float
    omega0_rad_s: float = 500.0
    q: float = 100.0
    harmonics: tuple[int, ...] = (1,)
    bandpass_on_yaw: bool = False

    def __post_init__(self) -> None:
        _positive("epsilon_s", self.epsilon_s)
        _positive("omega0_rad_s", self.omega0_rad_s)
        _positive("q", self.q)
        if not self.harmonics or any(k < 1 for k in self.harmonics):
            raise ConfigError("harmonics", f"must be integers ≥ 1, got {list(self.harmonics)}")

    def spec(self, bandpass: bool, omega0_rad_s: float | None = None) -> FilterSpec:
        """The FilterSpec of the low-pass (bandpass=False) or Q1 + Q2 at ω0 (default: the configured one)."""
        w0 = (self.omega0_rad_s if omega0_rad_s is None else omega0_rad_s) if bandpass else None
        return FilterSpec(self.epsilon_s, w0, self.q, self.harmonics)


@dataclass(frozen=True, slots=True)
class DiscreteConfig:
    """Loop period T (s), the analysis grid of periods (s), method and prewarping at ω0 (Tustin only)."""

    loop_period_s: float = 0.002
    analysis_periods_s: tuple[float, ...] = (0.006, 0.004, 0.002, 0.001)
    method: DiscreteKind = DiscreteKind.TUSTIN
    prewarp: bool = True

    def __post_init__(self) -> None:
        _positive("loop_period_s", self.loop_period_s)
        for i, t in enumerate(self.analysis_periods_s):
            _positive(f"analysis_periods_s[{i}]", t)


@dataclass(frozen=True, slots=True)
class TrackedConfig:
    """``[tracked]``: the rotor-tracking controller's own design (``--controller tracked``).

    ``delay_samples``: loop periods between the sample a command is computed from and the plant applying it,
    beyond the hold (0: the lockstep SITL applies the setpoint stamped t from t; a real autopilot's mixer
    adds its own cycle, measure it). ``q`` and ``epsilon_s``: band-pass quality and low-pass ε (s).
    ``rigid_lag_s``: the actuator lag (s) the model adds to a ``rigid`` design (the paper's propeller t_p).
    ``rotor_filter_s``: time constant (s) of the low-pass on the mean ESC rotor speed (the centre ϖ).
    ``spread_rad_s``: 0 puts one band-pass per harmonic at hϖ; > 0 a pair at h(ϖ ± spread), a notch that
    stays deep over the split between the rotors of an axis while they hold a torque τ: the two rotors of a
    plus-frame axis turn ≈ 2 τ ϖ / (r m g) apart (r arm, m g the hover thrust); choose about half the
    largest split expected in flight.
    """

    delay_samples: int = 0
    q: float = 20.0
    epsilon_s: float = 0.5
    rigid_lag_s: float = 0.01
    rotor_filter_s: float = 0.02
    spread_rad_s: float = 0.0

    def __post_init__(self) -> None:
        if not 0 <= self.delay_samples <= 3:
            raise ConfigError("delay_samples", f"must be 0..3, got {self.delay_samples}")
        if not (math.isfinite(self.q) and self.q > 0.5):
            raise ConfigError("q", f"must be > 0.5, got {self.q}")
        _positive("epsilon_s", self.epsilon_s)
        _positive("rotor_filter_s", self.rotor_filter_s)
        for name in ("rigid_lag_s", "spread_rad_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(name, f"must be >= 0, got {v}")


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Everything needed to design and build the runtime attitude controller."""

    airframe: AirframeConfig
    actuator_design: AxisDesignConfig
    filter: FilterConfig
    rates_design: AxisDesignConfig = field(
        default_factory=lambda: AxisDesignConfig(
            AxisModel.RATE_LOOP, bandwidth_rad_s=20.0, eigenvalues=(-3.0, -17.0)
        )
    )
    discrete: DiscreteConfig = field(default_factory=DiscreteConfig)
    tracked: TrackedConfig = field(default_factory=TrackedConfig)

    def __post_init__(self) -> None:
        if self.rates_design.model is not AxisModel.RATE_LOOP:
            raise ConfigError("rates_design.model", "must be 'rate_loop'")
        if self.actuator_design.model is AxisModel.RATE_LOOP:
            raise ConfigError("actuator_design.model", "must be 'actuator_lag' or 'rigid'")
        top = max(k for k in self.filter.harmonics) * self.filter.omega0_rad_s
        periods = [("discrete.loop_period_s", self.discrete.loop_period_s)] + [
            (f"discrete.analysis_periods_s[{i}]", t) for i, t in enumerate(self.discrete.analysis_periods_s)
        ]
        for name, t in periods:
            nyq = math.pi / t
            if top >= nyq:
                raise ConfigError(
                    "filter.omega0_rad_s",
                    f"band-pass at {top:g} rad/s is at or above the Nyquist frequency π/T = {nyq:.4g} rad/s "
                    f"of {name} = {t:g} s",
                )


def axis_model(cfg: AxisDesignConfig) -> tuple[FloatArray, FloatArray]:
    """(A0, B) of one axis: actuator-lag (eq. (32)), rigid body (eq. (11)) or closed inner rate loop."""
    w = cfg.bandwidth_rad_s
    if cfg.model is AxisModel.RIGID or w is None:
        return np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])
    if cfg.model is AxisModel.RATE_LOOP:
        return np.array([[0.0, 1.0], [0.0, -w]]), np.array([[0.0], [w]])
    return np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -w]]), np.array([[0.0], [0.0], [w]])


def axis_design(cfg: AxisDesignConfig, section: str = "") -> AsdDesign:
    """Run the design procedure for one axis; errors name the config section."""
    a0, b = axis_model(cfg)
    out = None if cfg.output_eigenvalue is None else [cfg.output_eigenvalue]
    try:
        if cfg.gains is not None:
            k = np.array(cfg.gains, dtype=float).reshape(-1, 1)
            if cfg.gain_convention is GainConvention.MINUS:
                k = -k
            return design(a0, b, K=k, output_eigenvalues=out)
        return design(a0, b, eigenvalues=cfg.eigenvalues, output_eigenvalues=out)
    except ValueError as exc:
        raise ConfigError(section or "design", str(exc)) from None


def load_controller_config(path: str | Path) -> ControllerConfig:
    """Load and validate a controller TOML file; the designs must succeed too (errors name file and field)."""
    data = read_toml(path)
    cfg = load_dataclass(ControllerConfig, data, str(path))
    try:
        axis_design(cfg.actuator_design, section="actuator_design")
        axis_design(cfg.rates_design, section="rates_design")
    except ConfigError as exc:
        raise ConfigError(exc.field, exc.problem, str(path)) from None
    return cfg
