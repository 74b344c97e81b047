"""The evaluation grid: which scenarios each controller flies, with which controller config and how long."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from asd_mav.control.factory import KINDS
from asd_mav.errors import ConfigError
from asd_mav.evaluate.variants import VARIANTS
from asd_mav.paths import CONFIG_DIR

_CONFIGS = CONFIG_DIR
SCENARIOS_DIR = _CONFIGS / "scenarios"
VIBRATION_CONFIG = _CONFIGS / "vibration.toml"  # the vibration paper's design (J0 = 0.02, k = [80, 18])
QBALL_CONFIG = _CONFIGS / "qball_x4.toml"  # the PI paper's Qball design (1/15 s actuator)

#: hover rotor speeds of the sweep, rad/s (each has configs/scenarios/vib_w<ϖ>.toml)
SWEEP_RAD_S: tuple[int, ...] = (350, 400, 450, 500, 550, 600, 650)
#: the band-pass's design speed
DESIGN_RAD_S = 500
#: the seeds every figure is a distribution over (median and range), unless told otherwise
DEFAULT_SEEDS: tuple[int, ...] = (1, 2, 3, 4, 5)


@dataclass(frozen=True, slots=True)
class Case:
    """One scenario of the grid: the scenario file's stem, the controller config, the nominal hover ϖ (rad/s,
    None without lift harmonics), the controllers that fly it and its scenario duration (s)."""

    scenario: str
    controller_config: Path
    omega_nominal_rad_s: float | None
    controllers: tuple[str, ...]
    duration_s: float

    def __post_init__(self) -> None:
        for k in self.controllers:
            if k not in KINDS and k not in VARIANTS:
                known = [*KINDS, *VARIANTS]
                raise ConfigError("controllers", f"unknown controller {k!r} (expected one of {known})")
        if not self.duration_s > 0:
            raise ConfigError("duration_s", f"must be > 0, got {self.duration_s}")

    @property
    def scenario_path(self) -> Path:
        return SCENARIOS_DIR / f"{self.scenario}.toml"


@dataclass(frozen=True, slots=True)
class Job:
    """One flight: a controller on a case (scenario duration in s; ``quick`` shortens take-off and settle;
    ``realtime`` flies the SITL in real time instead of lockstep: the setpoint lands a fraction of a period
    after its sample, as on a real link)."""

    case: Case
    controller: str
    duration_s: float
    seed: int = 1
    quick: bool = False
    realtime: bool = False
    link_jitter: str | None = None  # a LINK_JITTER profile of asd_mav.evaluate.conditions (real time only)

    @property
    def name(self) -> str:
        return f"{self.case.scenario}/{self.controller}/seed{self.seed}"


ALL = ("pi", "bandpass", "tracked", "px4pid")
#: the registered kinds plus the evaluation variant tracked_single (asd_mav.evaluate.variants)
WITH_SINGLE = ("pi", "bandpass", "tracked", "tracked_single", "px4pid")
#: off the design speed also the delay variants: a wrong model delay, and that model on a SITL with that delay
SWEEP_CONTROLLERS = ("pi", "bandpass", "tracked", "tracked_single", "tracked_d1", "tracked_d1_matched")


def full_grid() -> tuple[Case, ...]:
    """The full evaluation (docs/evaluation.md): 120 s at the design speed for every controller that is to fly
    (60 s for the paper's band-pass, which grows), 12 s at the other speeds (there also the delay variants
    tracked_d1 and tracked_d1_matched), 10 s Qball roll steps."""
    vib = VIBRATION_CONFIG
    cases = [
        Case("vib_w500", vib, 500.0, ("pi", "tracked", "tracked_single", "px4pid"), 120.0),
        Case("vib_w500", vib, 500.0, ("bandpass",), 60.0),
        Case("vib_w470", vib, 470.0, WITH_SINGLE, 12.0),
        Case("vib_w500_payload", vib, 500.0 * (1.545 / 1.4) ** 0.5, WITH_SINGLE, 12.0),
    ]
    cases += [
        Case(f"vib_w{w}", vib, float(w), SWEEP_CONTROLLERS, 12.0) for w in SWEEP_RAD_S if w != DESIGN_RAD_S
    ]
    cases += [
        Case("qball_step", QBALL_CONFIG, None, ALL, 10.0),
        Case("qball_step_payload", QBALL_CONFIG, None, ALL, 10.0),
    ]
    return tuple(cases)


def quick_grid() -> tuple[Case, ...]:
    """The CI version: only the pairs the claims need, a few simulated seconds each."""
    vib = VIBRATION_CONFIG
    return (
        Case("vib_w500", vib, 500.0, ("pi", "tracked", "px4pid"), 4.0),
        Case("qball_step", QBALL_CONFIG, None, ("tracked",), 3.0),
        Case("qball_step_payload", QBALL_CONFIG, None, ("tracked",), 3.0),
    )


def case_for(scenario: str, controllers: tuple[str, ...], duration_s: float) -> Case:
    """A case for any scenario file stem in configs/scenarios (vibration config for ``vib_*``)."""
    path = SCENARIOS_DIR / f"{scenario}.toml"
    if not path.is_file():
        raise ConfigError("--scenarios", f"no scenario file {path}")
    omega: float | None = None
    if scenario.startswith("vib_w"):
        digits = "".join(ch for ch in scenario[5:] if ch.isdigit())
        omega = float(digits) if digits else None
        if omega is not None and scenario.endswith("_payload"):
            omega *= (1.545 / 1.4) ** 0.5
    cfg = VIBRATION_CONFIG if scenario.startswith("vib_") else QBALL_CONFIG
    return Case(scenario, cfg, omega, controllers, duration_s)


def jobs_for(
    cases: tuple[Case, ...],
    *,
    controllers: tuple[str, ...] = (),
    duration_s: float | None = None,
    quick: bool = False,
    seeds: tuple[int, ...] = (1,),
    realtime: bool = False,
    link_jitter: str | None = None,
) -> list[Job]:
    """The flights of ``cases``, one per seed (optionally only ``controllers``; ``duration_s`` overrides every
    case's)."""
    if not seeds or len(set(seeds)) != len(seeds):
        raise ConfigError("--seeds", f"must be distinct seeds, got {list(seeds)}")
    out = []
    for c in cases:
        for k in c.controllers:
            if controllers and k not in controllers:
                continue
            dur = duration_s if duration_s is not None else c.duration_s
            out += [Job(c, k, dur, s, quick, realtime, link_jitter) for s in seeds]
    # longest first, so that the parallel workers finish together
    out.sort(key=lambda j: -j.duration_s)
    return out
