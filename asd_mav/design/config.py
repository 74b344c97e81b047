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
    [filter]           epsilon_s, omega0_rad_s, q, harmonics, bandpass_on_yaw (omega0_rad_s is the
                       nominal rotor speed of every kind: band-pass, tracked and px4pid notch centre)
    [discrete]         analysis_periods_s, method ("tustin" | "zoh"), prewarp (the flight's loop period is
                       the companion's ``loop_rate_hz``; :func:`check_loop_period` checks it at build time)
    [tracked]          (optional) --controller tracked: delay_samples, q, epsilon_s, rigid_lag_s,
                       rotor_filter_s, retune_threshold_rad_s, spread_rad_s (see TrackedConfig)
    [px4pid]           (required by --controller px4pid) the PX4-style cascade's tuning (see Px4PidConfig)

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
    """The analysis grid of periods (s), method and prewarping at ω0 (Tustin only)."""

    analysis_periods_s: tuple[float, ...] = (0.006, 0.004, 0.002, 0.001)
    method: DiscreteKind = DiscreteKind.TUSTIN
    prewarp: bool = True

    def __post_init__(self) -> None:
        for i, t in enumerate(self.analysis_periods_s):
            _positive(f"analysis_periods_s[{i}]", t)


@dataclass(frozen=True, slots=True)
class TrackedConfig:
    """``[tracked]``: the rotor-tracking controller's own design (``--controller tracked``).

    ``delay_samples``: loop periods between the sample a command is computed from and the plant applying it,
    beyond the hold (0: the lockstep SITL applies the setpoint stamped t from t; a real autopilot's mixer
    adds its own cycle, measure it). ``q`` and ``epsilon_s``: band-pass quality and low-pass ε (s).
    ``rigid_lag_s``: the actuator lag (s) the model adds to a ``rigid`` design (the paper's propeller t_p).
    ``rotor_filter_s``: time constant (s) of the low-pass on the mean ESC rotor speed (the centre ϖ);
    ``retune_threshold_rad_s``: the change of the filtered speed that retunes the band-passes.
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
    retune_threshold_rad_s: float = 0.02
    spread_rad_s: float = 0.0

    def __post_init__(self) -> None:
        if not 0 <= self.delay_samples <= 3:
            raise ConfigError("delay_samples", f"must be 0..3, got {self.delay_samples}")
        if not (math.isfinite(self.q) and self.q > 0.5):
            raise ConfigError("q", f"must be > 0.5, got {self.q}")
        _positive("epsilon_s", self.epsilon_s)
        _positive("rotor_filter_s", self.rotor_filter_s)
        for name in ("rigid_lag_s", "retune_threshold_rad_s", "spread_rad_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(name, f"must be >= 0, got {v}")


@dataclass(frozen=True, slots=True)
class Px4PidAxisGains:
    """One axis of the PX4-style cascade: angle P (1/s), rate P (1/s), rate I (1/s²), rate D
    (dimensionless), integrator limit (rad/s²).

    Rate gains act in angular acceleration (rad/s² per rad/s); the torque is J0 times that.
    """

    angle_p_1_s: float
    rate_p_1_s: float
    rate_i_1_s2: float
    rate_d: float
    integrator_limit_rad_s2: float

    def __post_init__(self) -> None:
        _positive("angle_p_1_s", self.angle_p_1_s)
        _positive("rate_p_1_s", self.rate_p_1_s)
        for name in ("rate_i_1_s2", "rate_d", "integrator_limit_rad_s2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(name, f"must be >= 0, got {v!r}")


@dataclass(frozen=True, slots=True)
class Px4PidConfig:
    """``[px4pid]``: the PX4-style cascade (``--controller px4pid``, :mod:`asd_mav.control.px4pid`).

    The notch's nominal centre is ``[filter] omega0_rad_s``; ``rotor_filter_s`` and
    ``retune_threshold_rad_s`` smooth the ESC rotor speed it follows, clamped to
    ``[omega_min_rad_s, omega_max_rad_s]``.
    """

    roll_pitch: Px4PidAxisGains
    yaw: Px4PidAxisGains
    gyro_cutoff_hz: float = 30.0
    notch_enabled: bool = True
    notch_q: float = 5.0
    notch_on_yaw: bool = False
    rotor_filter_s: float = 0.05
    retune_threshold_rad_s: float = 0.05
    omega_min_rad_s: float = 150.0
    omega_max_rad_s: float = 1200.0

    def __post_init__(self) -> None:
        for name in ("gyro_cutoff_hz", "notch_q", "rotor_filter_s", "omega_min_rad_s", "omega_max_rad_s"):
            _positive(name, getattr(self, name))
        v = self.retune_threshold_rad_s
        if not (math.isfinite(v) and v >= 0.0):
            raise ConfigError("retune_threshold_rad_s", f"must be >= 0, got {v!r}")
        if self.notch_q <= 0.5:
            raise ConfigError("notch_q", f"must be > 0.5, got {self.notch_q}")
        if not self.omega_min_rad_s <= self.omega_max_rad_s:
            raise ConfigError("omega_min_rad_s", "must not exceed omega_max_rad_s")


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
    px4pid: Px4PidConfig | None = None

    def __post_init__(self) -> None:
        if self.rates_design.model is not AxisModel.RATE_LOOP:
            raise ConfigError("rates_design.model", "must be 'rate_loop'")
        if self.actuator_design.model is AxisModel.RATE_LOOP:
            raise ConfigError("actuator_design.model", "must be 'actuator_lag' or 'rigid'")
        for i, t in enumerate(self.discrete.analysis_periods_s):
            _check_nyquist(self.filter, "filter.omega0_rad_s", f"discrete.analysis_periods_s[{i}]", t)
        p = self.px4pid
        if p is not None and not p.omega_min_rad_s <= self.filter.omega0_rad_s <= p.omega_max_rad_s:
            raise ConfigError(
                "filter.omega0_rad_s",
                f"the px4pid notch centre {self.filter.omega0_rad_s:g} must lie within "
                f"[px4pid.omega_min_rad_s, px4pid.omega_max_rad_s] = "
                f"[{p.omega_min_rad_s:g}, {p.omega_max_rad_s:g}]",
            )


def _check_nyquist(flt: FilterConfig, field_name: str, period_name: str, period_s: float) -> None:
    top = max(flt.harmonics) * flt.omega0_rad_s
    nyq = math.pi / period_s
    if top >= nyq:
        raise ConfigError(
            field_name,
            f"band-pass at {top:g} rad/s is at or above the Nyquist frequency π/T = {nyq:.4g} rad/s "
            f"of {period_name} = {period_s:g} s",
        )


def check_loop_period(cfg: ControllerConfig, loop_period_s: float) -> None:
    """The flight's loop period (s): finite, > 0, and its Nyquist frequency above the highest band-pass
    harmonic of ``[filter]`` (ConfigError naming ``loop_period_s``)."""
    if not (math.isfinite(loop_period_s) and loop_period_s > 0):
        raise ConfigError("loop_period_s", f"must be > 0, got {loop_period_s}")
    _check_nyquist(cfg.filter, "loop_period_s", "the loop period", loop_period_s)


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
