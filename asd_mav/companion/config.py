"""Companion configuration (``configs/companion.toml``) and scenarios (``configs/scenarios/*.toml``).

Units are in the field names. Paths inside a config file are relative to that file's folder.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from asd_mav.configio import load_dataclass, read_toml
from asd_mav.control.factory import KINDS
from asd_mav.errors import ConfigError
from asd_mav.link.session import LinkConfig
from asd_mav.paths import CONFIG_DIR

DEFAULT_CONFIG = CONFIG_DIR / "companion.toml"
G_M_S2 = 9.80665
#: hover thrust / thrust_max must lie in here: below, a unit mistake (thrust in g, mass in kg); above, no
#: authority left to climb, brake or hold attitude
HOVER_THRUST_BAND = (0.15, 0.85)

SCENARIO_DIR = CONFIG_DIR / "scenarios"


def _pos(name: str, v: float) -> None:
    if not (math.isfinite(v) and v > 0):
        raise ConfigError(name, f"must be > 0, got {v}")


@dataclass(frozen=True, slots=True)
class LimitsConfig:
    """Actuator scaling (normalised controls ↔ N·m and N) and command limits."""

    roll_torque_max_nm: float = 1.0
    pitch_torque_max_nm: float = 1.0
    yaw_torque_max_nm: float = 0.2
    thrust_max_n: float = 40.0
    rate_max_rad_s: tuple[float, float, float] = (3.0, 3.0, 2.0)
    tilt_ref_max_deg: float = 15.0  # limit of the roll/pitch references the position hold may ask for
    tilt_abort_deg: float = 60.0  # flight envelope: measured |roll| or |pitch| beyond this ...
    tilt_abort_s: float = (
        0.2  # ... for longer than this (vehicle time) = lost control: FAULT, stop commanding
    )

    def __post_init__(self) -> None:
        for name in ("roll_torque_max_nm", "pitch_torque_max_nm", "yaw_torque_max_nm", "thrust_max_n"):
            _pos(name, getattr(self, name))
        for i, v in enumerate(self.rate_max_rad_s):
            _pos(f"rate_max_rad_s[{i}]", v)
        if not 0 < self.tilt_ref_max_deg < 60:
            raise ConfigError("tilt_ref_max_deg", f"must be in (0, 60), got {self.tilt_ref_max_deg}")
        if not self.tilt_ref_max_deg < self.tilt_abort_deg <= 180:
            raise ConfigError(
                "tilt_abort_deg", f"must be in (tilt_ref_max_deg, 180], got {self.tilt_abort_deg}"
            )
        if not (math.isfinite(self.tilt_abort_s) and self.tilt_abort_s >= 0):
            raise ConfigError("tilt_abort_s", f"must be ≥ 0, got {self.tilt_abort_s}")

    @property
    def torque_max_nm(self) -> tuple[float, float, float]:
        return (self.roll_torque_max_nm, self.pitch_torque_max_nm, self.yaw_torque_max_nm)


@dataclass(frozen=True, slots=True)
class HoldConfig:
    """Outer loops around the attitude loop, from LOCAL_POSITION_NED (gains in 1/s² and 1/s)."""

    mass_kg: float = 1.4  # nominal mass for the hover thrust m g / thrust_max (a payload is not known)
    altitude_kp_1_s2: float = 4.0
    altitude_kd_1_s: float = 4.0
    altitude_ki_1_s3: float = 1.0
    altitude_accel_max_m_s2: float = 5.0
    position_kp_1_s2: float = 0.15
    position_kd_1_s: float = 0.6
    hold_position: bool = True

    def __post_init__(self) -> None:
        _pos("mass_kg", self.mass_kg)
        _pos("altitude_accel_max_m_s2", self.altitude_accel_max_m_s2)
        for name in (
            "altitude_kp_1_s2",
            "altitude_kd_1_s",
            "altitude_ki_1_s3",
            "position_kp_1_s2",
            "position_kd_1_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(name, f"must be ≥ 0, got {v}")


@dataclass(frozen=True, slots=True)
class FlightConfig:
    """The flight sequence around a scenario, in simulated (autopilot) time unless stated.

    Phases advance on what the vehicle did: take-off ends at the measured altitude, landing on the measured
    touchdown; each has a deadline. Touchdown speeds and tilt beyond the ``touchdown_*`` limits make the
    outcome a hard landing.
    """

    takeoff_altitude_m: float = 1.0
    climb_rate_m_s: float = 1.0
    takeoff_tolerance_m: float = 0.15  # take-off done once the measured height is within this of the target
    takeoff_timeout_s: float = 5.0  # beyond the climb ramp; then "never left the ground" or land
    liftoff_height_m: float = 0.2  # measured height that counts as having left the ground
    settle_s: float = 1.5  # hover after the climb before the scenario starts
    brake_speed_m_s: float = 0.3  # after the scenario: hold altitude until the horizontal speed is below this
    brake_timeout_s: float = 15.0  # ... or for at most this long
    land_rate_m_s: float = 0.8
    land_final_altitude_m: float = 0.5  # below this height descend at land_final_rate_m_s
    land_final_rate_m_s: float = 0.25
    land_timeout_s: float = 20.0  # beyond the expected descent: hand over to the autopilot's LAND mode
    landed_altitude_m: float = 0.08
    touchdown_vertical_speed_max_m_s: float = 0.5  # beyond any of these at touchdown: a hard landing
    touchdown_lateral_speed_max_m_s: float = 0.5
    touchdown_tilt_max_deg: float = 10.0
    stop_timeout_s: float = 40.0  # after a stop signal: landed within this, else hand over to LAND

    def __post_init__(self) -> None:
        for name in (
            "takeoff_altitude_m",
            "climb_rate_m_s",
            "takeoff_tolerance_m",
            "takeoff_timeout_s",
            "liftoff_height_m",
            "brake_speed_m_s",
            "land_rate_m_s",
            "land_final_altitude_m",
            "land_final_rate_m_s",
            "land_timeout_s",
            "landed_altitude_m",
            "touchdown_vertical_speed_max_m_s",
            "touchdown_lateral_speed_max_m_s",
            "touchdown_tilt_max_deg",
        ):
            _pos(name, getattr(self, name))
        for name in ("settle_s", "brake_timeout_s"):
            if not getattr(self, name) >= 0:
                raise ConfigError(name, f"must be ≥ 0, got {getattr(self, name)}")
        _pos("stop_timeout_s", self.stop_timeout_s)
        if not self.landed_altitude_m < self.liftoff_height_m < self.takeoff_altitude_m:
            raise ConfigError(
                "liftoff_height_m",
                f"must lie between landed_altitude_m ({self.landed_altitude_m}) and takeoff_altitude_m "
                f"({self.takeoff_altitude_m}), got {self.liftoff_height_m}",
            )


#: ``output`` values: ``auto`` lets the companion choose from the autopilot's HEARTBEAT and AUTOPILOT_VERSION
OUTPUTS = ("auto", "actuator", "rates")
LOG_WRITERS = ("auto", "process", "inline")
#: ``log_writer = "auto"`` writes the log from a process of its own on a machine with at least this many cores
PROCESS_WRITER_MIN_CPUS = 4
#: the longest spinning wait ``spin_wait_us`` takes (µs; longer than any loop period)
SPIN_WAIT_MAX_US = 100_000.0
#: a release delay beyond this (µs) is a link that cannot carry the loop, not timing to even out
RELEASE_DELAY_MAX_US = 20_000.0


@dataclass(frozen=True, slots=True)
class CompanionConfig:
    """Everything the companion needs besides the controller design file."""

    loop_rate_hz: float = 500.0
    position_rate_hz: float = 50.0
    rotor_rate_hz: float = 50.0
    rotor_stale_s: float = 0.25  # vehicle time: an older ESC rotor speed is not given to the controller
    controller_config: str = "qball_x4.toml"  # relative to this file's folder
    controller: str = "pi"
    output: str = "auto"  # auto: chosen from the autopilot (actuator where it takes it, else rates)
    scenario: str = "scenarios/hover.toml"  # relative to this file's folder
    late_sample_periods: float = 3.0
    clock_back_samples: int = 5  # IMU samples in a row this far back in time: the autopilot restarted
    #: FALLING_BEHIND: over this much vehicle time, fewer controller steps a second than
    #: ``effective_rate_min_hz`` while samples had to be skipped (conflated into newer ones)
    effective_rate_window_s: float = 1.0
    effective_rate_min_hz: float = 100.0  # the slowest stepping the design tolerates (held samples between)
    timesync_interval_s: float = 0.2  # TIMESYNC requests (wall s; 0: none): clock offset, rate, link delay
    #: who writes the MCAP: "process" (a writer process; the loop hands each iteration over; a SIGKILL'd
    #: companion's file is still finished), "inline" (the loop thread, flushed every 0.5 s), "auto" (process
    #: with ≥ PROCESS_WRITER_MIN_CPUS cores, else inline: on 2 cores the writer competes with the loop)
    log_writer: str = "auto"
    #: real time, µs: each wait for a datagram first polls the socket this long, then sleeps, so a sample
    #: is answered without a sleeping thread's wake-up and on a warm core; costs up to a core while it
    #: spins, and backs off for 1 s whenever another process takes the core from it (0: always sleep)
    spin_wait_us: float = 0.0
    #: real time, µs: a setpoint that would reach the vehicle sooner than this after the sample it answers
    #: (TIMESYNC) is held and sent to arrive then, so every command takes effect the same time after its
    #: sample and holds one period, however late each sample was sent (0: each is sent at once)
    release_delay_us: float = 0.0
    link: LinkConfig = field(default_factory=LinkConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    hold: HoldConfig = field(default_factory=HoldConfig)
    flight: FlightConfig = field(default_factory=FlightConfig)

    def log_in_process(self, cpus: int | None) -> bool:
        """Whether the log gets a writer process on a machine with ``cpus`` cores (``os.cpu_count()``)."""
        if self.log_writer == "auto":
            return (cpus or 1) >= PROCESS_WRITER_MIN_CPUS
        return self.log_writer == "process"

    def __post_init__(self) -> None:
        if not 10 <= self.loop_rate_hz <= 2000:
            raise ConfigError("loop_rate_hz", f"must be in [10, 2000], got {self.loop_rate_hz}")
        _pos("position_rate_hz", self.position_rate_hz)
        _pos("rotor_rate_hz", self.rotor_rate_hz)
        _pos("rotor_stale_s", self.rotor_stale_s)
        if self.output not in OUTPUTS:
            raise ConfigError("output", f"must be one of {list(OUTPUTS)}, got {self.output!r}")
        if not self.late_sample_periods >= 1.5:
            raise ConfigError("late_sample_periods", f"must be ≥ 1.5, got {self.late_sample_periods}")
        if self.clock_back_samples < 2:
            raise ConfigError("clock_back_samples", f"must be ≥ 2, got {self.clock_back_samples}")
        _pos("effective_rate_window_s", self.effective_rate_window_s)
        if not (math.isfinite(self.timesync_interval_s) and self.timesync_interval_s >= 0):
            raise ConfigError("timesync_interval_s", f"must be ≥ 0, got {self.timesync_interval_s}")
        if not 0 < self.effective_rate_min_hz <= self.loop_rate_hz:
            raise ConfigError(
                "effective_rate_min_hz",
                f"must be in (0, loop_rate_hz = {self.loop_rate_hz:g}], got {self.effective_rate_min_hz}",
            )
        if not (math.isfinite(self.release_delay_us) and 0 <= self.release_delay_us <= RELEASE_DELAY_MAX_US):
            bound = f"[0, {RELEASE_DELAY_MAX_US:g}]"
            raise ConfigError("release_delay_us", f"must be in {bound}, got {self.release_delay_us}")
        if not (math.isfinite(self.spin_wait_us) and 0 <= self.spin_wait_us <= SPIN_WAIT_MAX_US):
            bound = f"[0, {SPIN_WAIT_MAX_US:g}]"
            raise ConfigError("spin_wait_us", f"must be in {bound}, got {self.spin_wait_us}")
        if self.log_writer not in LOG_WRITERS:
            raise ConfigError("log_writer", f"must be one of {list(LOG_WRITERS)}, got {self.log_writer!r}")
        if self.controller not in KINDS:
            raise ConfigError("controller", f"must be one of {list(KINDS)}, got {self.controller!r}")
        hover = self.hover_thrust_norm
        lo, hi = HOVER_THRUST_BAND
        if not lo <= hover <= hi:
            raise ConfigError(
                "hold.mass_kg",
                f"hover thrust hold.mass_kg × g / limits.thrust_max_n = {self.hold.mass_kg:g} kg × "
                f"{G_M_S2:g} m/s² / {self.limits.thrust_max_n:g} N = {hover:.3g} of full thrust, outside "
                f"[{lo}, {hi}]: this vehicle cannot fly (check the units of hold.mass_kg and "
                "limits.thrust_max_n)",
            )

    @property
    def hover_thrust_norm(self) -> float:
        """The nominal hover thrust as a fraction of ``limits.thrust_max_n``."""
        return self.hold.mass_kg * G_M_S2 / self.limits.thrust_max_n

    @property
    def hold_thrust_max_n(self) -> float:
        """The largest thrust the altitude hold commands (N): m (g + altitude_accel_max) within thrust_max."""
        h = self.hold
        return min(h.mass_kg * (G_M_S2 + h.altitude_accel_max_m_s2), self.limits.thrust_max_n)

    @property
    def loop_period_s(self) -> float:
        return 1.0 / self.loop_rate_hz


@dataclass(frozen=True, slots=True)
class LoadedConfig:
    """A companion config with its file paths resolved."""

    companion: CompanionConfig
    source: Path
    controller_path: Path
    scenario_path: Path


def load_companion_config(path: str | Path | None = None) -> LoadedConfig:
    """Load ``[companion]`` from a TOML file (default ``configs/companion.toml``)."""
    p = Path(path) if path is not None else DEFAULT_CONFIG
    data = read_toml(p)
    if "companion" not in data:
        raise ConfigError("companion", "missing section", str(p))
    unknown = sorted(set(data) - {"companion"})
    if unknown:
        raise ConfigError(unknown[0], "unknown section (expected [companion])", str(p))
    cfg = load_dataclass(CompanionConfig, data["companion"], str(p), "companion")
    base = p.resolve().parent
    return LoadedConfig(cfg, p, base / cfg.controller_config, base / cfg.scenario)


# ---------------------------------------------------------------------------------------------- scenarios


@dataclass(frozen=True, slots=True)
class ScenarioStep:
    """From ``at_s`` (scenario time) on, hold these attitude references; an omitted angle is left to the
    position hold (roll, pitch) or the take-off heading (yaw). Degrees."""

    at_s: float
    roll_deg: float | None = None
    pitch_deg: float | None = None
    yaw_deg: float | None = None

    def __post_init__(self) -> None:
        if not self.at_s >= 0:
            raise ConfigError("at_s", f"must be ≥ 0, got {self.at_s}")
        for name in ("roll_deg", "pitch_deg"):
            v = getattr(self, name)
            if v is not None and not abs(v) <= 45.0:
                raise ConfigError(name, f"must be within ±45°, got {v}")
        if self.yaw_deg is not None and not abs(self.yaw_deg) <= 180.0:
            raise ConfigError("yaw_deg", f"must be within ±180°, got {self.yaw_deg}")


@dataclass(frozen=True, slots=True)
class PlantSettings:
    """Settings for the bundled SITL only (``asd-mav sim``); a real autopilot ignores them.

    ``airframe``: a SITL airframe TOML (relative to the scenario file; "" = the SITL's default).
    """

    payload_kg: float = 0.0
    airframe: str = ""

    def __post_init__(self) -> None:
        if not 0.0 <= self.payload_kg <= 1.0:
            raise ConfigError("payload_kg", f"must be in [0, 1], got {self.payload_kg}")


@dataclass(frozen=True, slots=True)
class Scenario:
    """What to fly once the vehicle hovers: ``duration_s`` of scenario time with attitude steps.

    TOML layout (root table)::

        name = "roll_step"
        description = "..."
        duration_s = 8.0
        altitude_m = 1.0            # optional: overrides the take-off altitude
        [[steps]]                   # optional, in time order
        at_s = 1.0
        roll_deg = 10.0
        design = "../vibration.toml"  # optional: the controller design this scenario is meant for
        [plant]                     # optional: bundled SITL settings
        payload_kg = 0.145

    ``design`` (relative to the scenario file) replaces the companion config's ``controller_config``: a
    scenario on another airframe flies the design made for that airframe.
    """

    name: str
    duration_s: float
    description: str = ""
    design: str = ""
    altitude_m: float | None = None
    steps: tuple[ScenarioStep, ...] = ()
    plant: PlantSettings = field(default_factory=PlantSettings)

    def __post_init__(self) -> None:
        if not 0 < self.duration_s <= 3600:
            raise ConfigError("duration_s", f"must be in (0, 3600], got {self.duration_s}")
        if self.altitude_m is not None and not 0.2 <= self.altitude_m <= 50:
            raise ConfigError("altitude_m", f"must be in [0.2, 50], got {self.altitude_m}")
        times = [s.at_s for s in self.steps]
        if times != sorted(times):
            raise ConfigError("steps", "must be in time order (at_s increasing)")

    def references_deg(self, t_s: float) -> tuple[float | None, float | None, float | None]:
        """Roll, pitch, yaw references (deg, None = free) at scenario time ``t_s``."""
        roll = pitch = yaw = None
        for s in self.steps:
            if s.at_s > t_s:
                break
            roll = s.roll_deg if s.roll_deg is not None else roll
            pitch = s.pitch_deg if s.pitch_deg is not None else pitch
            yaw = s.yaw_deg if s.yaw_deg is not None else yaw
        return roll, pitch, yaw


def resolve_scenario(name_or_path: str | Path) -> Path:
    """A scenario file: a path, or a name in ``configs/scenarios`` (``hover`` → hover.toml)."""
    p = Path(name_or_path)
    if p.suffix != ".toml" and not p.exists():
        cand = SCENARIO_DIR / f"{p.name}.toml"
        if cand.exists():
            return cand
        known = sorted(x.stem for x in SCENARIO_DIR.glob("*.toml"))
        raise ConfigError("scenario", f"no scenario {str(name_or_path)!r} (known: {known})")
    return p


def load_scenario(path: str | Path) -> Scenario:
    p = resolve_scenario(path)
    return load_dataclass(Scenario, read_toml(p), str(p))
