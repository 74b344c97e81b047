"""In-process reproductions of the vibration paper (Fig. 4/5 spectra, Fig. 6) and the tracked/px4pid
comparison.

Roll axis of :mod:`asd_mav.reproduce.axis_sim`: J = 0.02 kg m², propeller lag t_p = 0.01 s, d = 0.1 sin
ϖt + 0.2 rad/s², T = 2 ms, ``delay_samples`` of computation delay (default 1: the real loop). Every
controller comes from the registry :mod:`asd_mav.control.factory` with ``configs/vibration.toml`` (J0 set to
the setup's): ``pi``, ``bandpass`` and ``px4pid`` as configured, ``tracked`` with the roll/pitch design of
:meth:`VibrationSetup.tracked_params` (the same lag and delay as the plant).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from asd_mav.control import ControlLimits, OutputMode, build_controller, load_controller_config
from asd_mav.control.factory import axis_lti
from asd_mav.control.types import AttitudeController
from asd_mav.design.config import AirframeConfig, ControllerConfig
from asd_mav.design.sampled import AxisPlant, SampledLoopResult, analyse_loop
from asd_mav.design.tracked import TrackedAxisParams
from asd_mav.paths import CONFIG_DIR
from asd_mav.reproduce.axis_sim import AxisRun, Disturbance, lockin_amplitude, run_axis

__all__ = [
    "SpeedResult",
    "VibrationSetup",
    "controller_for",
    "loop_analysis",
    "run_speed",
]

_CONFIGS = CONFIG_DIR


@dataclass(frozen=True, slots=True)
class VibrationSetup:
    """The in-process vibration scenario (vibration paper Section IV-A plus the loop's delay)."""

    inertia_kg_m2: float = 0.02
    lag_s: float = 0.01
    dt_s: float = 0.002
    delay_samples: int = 1
    amplitude_rad_s2: float = 0.1
    constant_rad_s2: float = 0.2
    controller_config: Path = _CONFIGS / "vibration.toml"
    tracked_q: float = 20.0
    tracked_k: tuple[float, float] = (80.0, 18.0)  # the paper's inner loop (fine with t_p = 0.01)
    tracked_c: tuple[float, float] = (10.0, 1.0)

    @property
    def plant(self) -> AxisPlant:
        return AxisPlant(self.inertia_kg_m2, self.lag_s)

    def tracked_params(self) -> TrackedAxisParams:
        return TrackedAxisParams(
            inertia_kg_m2=self.inertia_kg_m2,
            lag_s=self.lag_s,
            delay_samples=self.delay_samples,
            q=self.tracked_q,
            k_state_feedback=self.tracked_k,
            c_output=self.tracked_c,
        )

    def config(self) -> ControllerConfig:
        """``controller_config`` with J0 = (J, J, 2J) of this setup."""
        j = self.inertia_kg_m2
        cfg = load_controller_config(self.controller_config)
        return replace(cfg, airframe=AirframeConfig((j, j, 2.0 * j)))


def controller_for(kind: str, setup: VibrationSetup) -> AttitudeController:
    """The runtime controller of ``kind`` for this setup (the registry the companion builds from)."""
    return build_controller(
        setup.config(),
        kind=kind,
        output=OutputMode.ACTUATOR,
        loop_period_s=setup.dt_s,
        limits=ControlLimits(),
        roll_pitch=setup.tracked_params() if kind == "tracked" else None,
    )


@dataclass(frozen=True, slots=True)
class SpeedResult:
    """One controller at one rotor speed: true roll-rate amplitude at ϖ (rad/s) early and late, RMS angle."""

    kind: str
    omega_rad_s: float
    early_rate_amp_rad_s: float  # over [5, 15] s (before slow growth shows)
    late_rate_amp_rad_s: float  # over the last 10 s
    rms_angle_rad: float  # over the last 10 s, about the mean
    max_torque_nm: float
    run: AxisRun


def run_speed(kind: str, omega_rad_s: float, setup: VibrationSetup, duration_s: float = 60.0) -> SpeedResult:
    """Fly ``kind`` at rotor speed ϖ (the rotor telemetry is ϖ) for ``duration_s`` simulated seconds."""
    ctl = controller_for(kind, setup)
    dist = Disturbance(setup.amplitude_rad_s2, setup.constant_rad_s2, omega_rad_s)
    run = run_axis(
        setup.plant,
        ctl,
        dt_s=setup.dt_s,
        duration_s=duration_s,
        disturbance=dist,
        delay_samples=setup.delay_samples,
    )
    t_end = duration_s
    early = lockin_amplitude(run.t_s, run.rate_rad_s, omega_rad_s, 5.0, min(15.0, t_end))
    late = lockin_amplitude(run.t_s, run.rate_rad_s, omega_rad_s, max(0.0, t_end - 10.0), t_end)
    sel = run.t_s >= t_end - 10.0
    ang = run.angle_rad[sel]
    rms = float(np.sqrt(np.mean((ang - np.mean(ang)) ** 2)))
    return SpeedResult(kind, omega_rad_s, early, late, rms, float(np.max(np.abs(run.cmd_torque_nm))), run)


def loop_analysis(kind: str, omega_rad_s: float, setup: VibrationSetup) -> SampledLoopResult:
    """Sampled-loop poles and margins of ``kind`` with the setup's plant, lag and delay (filters at ϖ)."""
    roll_pitch = setup.tracked_params() if kind == "tracked" else None
    lti = axis_lti(setup.config(), kind, setup.dt_s, omega_rad_s, roll_pitch=roll_pitch)
    return analyse_loop(setup.plant, lti, setup.delay_samples, focus_rad_s=(omega_rad_s,))
