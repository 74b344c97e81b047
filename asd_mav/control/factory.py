"""The controller registry: every kind built from a ControllerConfig, for flight (:func:`build_controller`)
and for the sampled-loop analysis (:func:`axis_lti`). The only place that mixes config and coefficients."""

from __future__ import annotations

import math

from asd_mav.control.asd import AsdAttitudeController, AxisPlan
from asd_mav.control.types import AttitudeController, ControlLimits, OutputMode
from asd_mav.design.channel import DiscreteChannel, discrete_channel
from asd_mav.design.config import (
    AxisModel,
    ControllerConfig,
    DiscreteKind,
    Px4PidConfig,
    axis_design,
    check_loop_period,
)
from asd_mav.design.discretize import DiscreteMethod
from asd_mav.design.filters import FilterSpec
from asd_mav.design.sampled import DiscreteLti, channel_lti
from asd_mav.design.tracked import TrackedAxisParams
from asd_mav.errors import ConfigError

#: controller kinds this factory builds: the paper's ASD "pi" (Q1) and "bandpass" (Q1 + Q2), the rotor-speed
#: "tracked" ASD design (asd_mav.control.tracked) and the PX4-style cascade baseline "px4pid"
KINDS: tuple[str, ...] = ("pi", "bandpass", "tracked", "px4pid")

#: kinds whose filters sit at ``[filter] omega0_rad_s`` (the loop period's Nyquist frequency must lie above)
_BANDPASS_KINDS = ("bandpass", "tracked")


def axis_filters(
    cfg: ControllerConfig, kind: str, omega0_rad_s: float | None = None
) -> tuple[FilterSpec, ...]:
    """The (roll, pitch, yaw) Q filters of a kind: "pi" Q1 on all; "bandpass" Q1 + Q2 on roll and pitch
    (and yaw when ``filter.bandpass_on_yaw``)."""
    if kind == "pi":
        lp = cfg.filter.spec(False)
        return (lp, lp, lp)
    if kind == "bandpass":
        bp = cfg.filter.spec(True, omega0_rad_s)
        return (bp, bp, bp if cfg.filter.bandpass_on_yaw else cfg.filter.spec(False))
    raise ConfigError("kind", f"unknown controller kind {kind!r} (expected one of {list(KINDS)})")


def discrete_method(cfg: ControllerConfig, spec: FilterSpec) -> tuple[DiscreteMethod, float | None]:
    """Method and prewarp frequency for one axis: Tustin prewarped at ω0 when it has a band-pass."""
    if cfg.discrete.method is DiscreteKind.ZOH:
        return DiscreteMethod.ZOH, None
    if cfg.discrete.prewarp and spec.omega0_rad_s is not None:
        return DiscreteMethod.TUSTIN_PREWARP, spec.omega0_rad_s
    return DiscreteMethod.TUSTIN, None


def _asd_channels(
    cfg: ControllerConfig, kind: str, output: OutputMode, loop_period_s: float
) -> tuple[list[DiscreteChannel], float | None]:
    """The (roll, pitch, yaw) sampled ASD channels of "pi"/"bandpass" and the lag estimate's decay per
    period (None for designs without the actuator state)."""
    rates = output is OutputMode.RATES
    axis_cfg = cfg.rates_design if rates else cfg.actuator_design
    d = axis_design(axis_cfg, "rates_design" if rates else "actuator_design")
    lag = None
    if not rates and axis_cfg.model is AxisModel.ACTUATOR_LAG and axis_cfg.bandwidth_rad_s is not None:
        lag = math.exp(-axis_cfg.bandwidth_rad_s * loop_period_s)
    channels = []
    for spec in axis_filters(cfg, kind):
        method, warp = discrete_method(cfg, spec)
        try:
            channels.append(discrete_channel(d, spec, loop_period_s, method, warp))
        except ValueError as exc:
            raise ConfigError("loop_period_s", str(exc)) from None
    return channels, lag


def _px4pid_config(cfg: ControllerConfig) -> Px4PidConfig:
    if cfg.px4pid is None:
        raise ConfigError("px4pid", "missing section (the px4pid controller's tuning)")
    return cfg.px4pid


def build_controller(
    cfg: ControllerConfig,
    *,
    kind: str,
    output: OutputMode,
    loop_period_s: float,
    limits: ControlLimits,
    roll_pitch: TrackedAxisParams | None = None,
) -> AttitudeController:
    """Design, discretise once at ``loop_period_s`` and return the runtime controller of ``kind``.

    ACTUATOR output designs on ``cfg.actuator_design`` (τ = J0 (Kᵀ x + u), L̂ estimated from the applied τ);
    RATES on ``cfg.rates_design`` (rate_cmd = Kᵀ x + u). ``kind="tracked"``: the rotor-speed ASD design
    (:func:`asd_mav.control.tracked.tracked_from_config`; ``roll_pitch`` replaces the roll/pitch design the
    config gives); ``kind="px4pid"``: the PX4-style cascade of ``[px4pid]``. J0 from ``cfg.airframe``, the
    nominal rotor speed from ``[filter] omega0_rad_s``. ConfigError names a bad kind, period or section.
    """
    if kind not in KINDS:
        raise ConfigError("kind", f"unknown controller kind {kind!r} (expected one of {list(KINDS)})")
    if kind in _BANDPASS_KINDS:
        check_loop_period(cfg, loop_period_s)
    elif not (math.isfinite(loop_period_s) and loop_period_s > 0):
        raise ConfigError("loop_period_s", f"must be > 0, got {loop_period_s}")
    if kind == "tracked":
        from asd_mav.control.tracked import tracked_from_config  # lazily: it builds on this package

        return tracked_from_config(
            cfg, output=output, loop_period_s=loop_period_s, limits=limits, roll_pitch=roll_pitch
        )
    if kind == "px4pid":
        from asd_mav.control.px4pid import build_px4pid

        return build_px4pid(
            _px4pid_config(cfg),
            cfg.airframe.inertia_kg_m2,
            omega0_rad_s=cfg.filter.omega0_rad_s,
            output=output,
            loop_period_s=loop_period_s,
            limits=limits,
        )
    channels, lag = _asd_channels(cfg, kind, output, loop_period_s)
    rates = output is OutputMode.RATES
    plans = []
    for i, ch in enumerate(channels):
        limit = limits.rate_max_rad_s[i] if rates else limits.torque_max_nm[i]
        plans.append(AxisPlan(ch, cfg.airframe.inertia_kg_m2[i], limit, lag))
    omega0 = axis_filters(cfg, kind)[0].omega0_rad_s or 0.0
    return AsdAttitudeController(plans, output, loop_period_s, omega0)


def axis_lti(
    cfg: ControllerConfig,
    kind: str,
    loop_period_s: float,
    omega_rad_s: float,
    *,
    roll_pitch: TrackedAxisParams | None = None,
) -> DiscreteLti:
    """The roll axis of ``kind`` (torque output, unsaturated) as a :class:`DiscreteLti` m = [φ, p] → τ, with
    its rotor-speed filters at ``omega_rad_s`` (rad/s), for :func:`asd_mav.design.sampled.analyse_loop`."""
    if kind in ("pi", "bandpass"):
        channels, lag = _asd_channels(cfg, kind, OutputMode.ACTUATOR, loop_period_s)
        return channel_lti(channels[0], cfg.airframe.inertia_kg_m2[0], lag)
    if kind == "tracked":
        from asd_mav.control.tracked import tracked_axis_params
        from asd_mav.design.tracked import design_tracked_axis

        params = roll_pitch if roll_pitch is not None else tracked_axis_params(cfg)
        return design_tracked_axis(params, loop_period_s).lti(omega_rad_s)
    if kind == "px4pid":
        from asd_mav.control.px4pid import px4pid_axis_lti

        return px4pid_axis_lti(_px4pid_config(cfg), cfg.airframe.inertia_kg_m2[0], loop_period_s, omega_rad_s)
    raise ConfigError("kind", f"unknown controller kind {kind!r} (expected one of {list(KINDS)})")
