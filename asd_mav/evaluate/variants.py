"""Evaluation-only controller variants: the ``tracked`` controller with one ``[tracked]`` field changed.

``tracked_single``: one band-pass per harmonic at the mean rotor speed (``spread_rad_s = 0``) instead of the
configured notch pair: shows what the pair buys while the two rotors of an axis turn apart.
``tracked_d1``: the model assumes one sample of computation delay (``delay_samples = 1``) while the lockstep
SITL applies each setpoint from its own sample time on: shows what a wrong delay costs.
``tracked_d1_matched``: the same design on a SITL that does delay every actuator setpoint by one loop period
(``--actuator-delay-s 0.002``, an autopilot's own output cycle): a known delay, modelled.
Flown through the same companion and SITL as the registered kinds: the plan's ``build_controller`` is the
only difference.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, replace

from asd_mav.companion.setup import CompanionPlan
from asd_mav.control import AttitudeController, ControlLimits, load_controller_config
from asd_mav.control.tracked import tracked_from_config
from asd_mav.design.config import ControllerConfig
from asd_mav.errors import ConfigError

#: variant name -> (registered kind it modifies, the [tracked] fields it overrides)
VARIANTS: dict[str, tuple[str, dict[str, float | int]]] = {
    "tracked_single": ("tracked", {"spread_rad_s": 0.0}),
    "tracked_d1": ("tracked", {"delay_samples": 1}),
    "tracked_d1_matched": ("tracked", {"delay_samples": 1}),
}

#: variant name -> loop periods by which the SITL delays every actuator setpoint (``--actuator-delay-s``)
PLANT_DELAY_SAMPLES: dict[str, int] = {"tracked_d1_matched": 1}


@dataclass(frozen=True, slots=True)
class TrackedVariantPlan(CompanionPlan):
    """A companion plan whose controller is ``tracked`` with some ``[tracked]`` fields overridden."""

    variant: str = ""
    overrides: tuple[tuple[str, float | int], ...] = ()

    def build_controller(self) -> AttitudeController:
        lim = self.config.limits
        return tracked_from_config(
            with_tracked(load_controller_config(self.controller_path), dict(self.overrides)),
            output=self.output,
            loop_period_s=self.config.loop_period_s,
            limits=ControlLimits(torque_max_nm=lim.torque_max_nm, rate_max_rad_s=lim.rate_max_rad_s),
        )

    def metadata(self) -> dict[str, object]:
        return {**CompanionPlan.metadata(self), "variant": self.variant, **dict(self.overrides)}


def with_tracked(cfg: ControllerConfig, overrides: dict[str, float | int]) -> ControllerConfig:
    """``cfg`` with these ``[tracked]`` fields replaced (validated again by TrackedConfig)."""
    return replace(cfg, tracked=replace(cfg.tracked, **overrides))  # type: ignore[arg-type]


def base_kind(controller: str) -> str:
    """The registered kind a controller name flies with (itself unless it is a variant)."""
    return VARIANTS[controller][0] if controller in VARIANTS else controller


def variant_plan(plan: CompanionPlan, variant: str) -> CompanionPlan:
    """``plan`` (built for the variant's base kind) turned into the variant's plan."""
    if variant not in VARIANTS:
        raise ConfigError("controllers", f"unknown variant {variant!r} (expected one of {list(VARIANTS)})")
    fields = {f.name: getattr(plan, f.name) for f in dataclasses.fields(plan)}
    return TrackedVariantPlan(**fields, variant=variant, overrides=tuple(VARIANTS[variant][1].items()))
