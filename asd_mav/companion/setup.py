"""Building a companion from config and options (shared by ``asd-mav`` and ``asd-mav sim``)."""

from __future__ import annotations

import dataclasses
import os
import signal
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from asd_mav.companion.config import (
    CompanionConfig,
    LoadedConfig,
    Scenario,
    load_companion_config,
    load_scenario,
)
from asd_mav.control import (
    AttitudeController,
    ControlLimits,
    OutputMode,
    build_controller,
    load_controller_config,
)
from asd_mav.errors import AsdMavError, ConfigError
from asd_mav.mcaplog.flight import design_record

if TYPE_CHECKING:
    from asd_mav.companion.app import Companion


@dataclass(frozen=True, slots=True)
class CompanionPlan:
    """Everything resolved: config, controller, output, scenario (with command-line overrides)."""

    config: CompanionConfig
    controller_kind: str
    output: OutputMode
    scenario: Scenario
    scenario_path: Path
    controller_path: Path

    def build_controller(self) -> AttitudeController:
        cfg = load_controller_config(self.controller_path)
        lim = self.config.limits
        return build_controller(
            cfg,
            kind=self.controller_kind,
            output=self.output,
            loop_period_s=self.config.loop_period_s,
            limits=ControlLimits(torque_max_nm=lim.torque_max_nm, rate_max_rad_s=lim.rate_max_rad_s),
        )

    def metadata(self) -> dict[str, object]:
        """The session metadata of a flight of this plan, with the resolved ``design`` (the controller this
        plan builds, its coefficients included)."""
        return {
            "component": "companion",
            "design": design_record(
                kind=self.controller_kind,
                output=self.output.value,
                loop_period_s=self.config.loop_period_s,
                config=load_controller_config(self.controller_path),
                controller=self.build_controller(),
                source=self.controller_path,
            ),
            "controller": self.controller_kind,
            "output": self.output.value,
            "scenario": dataclasses.asdict(self.scenario),
            "scenario_path": str(self.scenario_path),
            "controller_config_path": str(self.controller_path),
            "companion_config": dataclasses.asdict(self.config),
        }


def make_plan(
    *,
    config_path: str | Path | None = None,
    controller: str | None = None,
    output: str | None = None,
    scenario: str | Path | None = None,
    duration_s: float | None = None,
    loop_rate_hz: float | None = None,
) -> CompanionPlan:
    """Load the companion config and apply command-line overrides (errors name the option)."""
    loaded: LoadedConfig = load_companion_config(config_path)
    cfg = loaded.companion
    if loop_rate_hz is not None:
        try:
            cfg = dataclasses.replace(cfg, loop_rate_hz=float(loop_rate_hz))
        except ConfigError as exc:
            raise ConfigError("--rate-hz", exc.problem) from None
    kind = controller or cfg.controller
    out_s = output or cfg.output
    try:
        out = OutputMode(out_s)
    except ValueError:
        raise ConfigError("--output", f"must be 'actuator' or 'rates', got {out_s!r}") from None
    sc_path = Path(scenario) if scenario is not None else loaded.scenario_path
    sc = load_scenario(sc_path)
    from asd_mav.companion.config import resolve_scenario

    sc_path = resolve_scenario(sc_path)
    if duration_s is not None:
        try:
            sc = dataclasses.replace(sc, duration_s=float(duration_s))
        except ConfigError as exc:
            raise ConfigError("--duration-s", exc.problem) from None
    return CompanionPlan(cfg, kind, out, sc, sc_path, loaded.controller_path)


def set_realtime_priority(priority: int) -> None:
    """Run this process (and the children it starts) under SCHED_FIFO at ``priority`` (1..99; Linux).

    The loop blocks on its socket between samples, so it does not hog a core; what it buys is that the
    scheduler no longer preempts the sensor → setpoint path on a busy machine. Needs CAP_SYS_NICE.
    """
    if not 1 <= priority <= 99:
        raise ConfigError("--rt-priority", f"must be in 1..99, got {priority}")
    if not hasattr(os, "sched_setscheduler"):
        raise AsdMavError("--rt-priority: SCHED_FIFO is not available on this system")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise AsdMavError("--rt-priority: not permitted (needs CAP_SYS_NICE, e.g. run as root)") from None


class StopOnSignal:
    """SIGINT/SIGTERM → ``request_stop()`` on the attached companion (land and disarm), also when the signal
    comes before the companion exists. A context manager that restores the previous handlers."""

    def __init__(self) -> None:
        self._comp: Companion | None = None
        self.requested = False
        self._old: dict[int, Any] = {}

    def attach(self, comp: Companion) -> None:
        self._comp = comp
        if self.requested:
            comp.request_stop()

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True
        if self._comp is not None:
            self._comp.request_stop()

    def __enter__(self) -> StopOnSignal:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._on_signal)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)
