"""Runtime controller interface: samples in, commands out (see README.md)."""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from asd_mav.errors import ConfigError


class OutputMode(enum.Enum):
    """What the controller commands: body torques (SET_ACTUATOR_CONTROL_TARGET) or body rates."""

    ACTUATOR = "actuator"
    RATES = "rates"


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    """One measurement. Angles rad, rates rad/s body FRD, times s since vehicle boot."""

    t_s: float  # sample time, s since vehicle boot (message timestamps)
    dt_s: float  # time since the previous sample, s (0 < dt ≤ 3 periods)
    angle_error_rad: tuple[float, float, float]  # (roll, pitch, yaw) measured − reference, rad
    rate_rad_s: tuple[float, float, float]  # body FRD rates p, q, r, rad/s (HIGHRES_IMU gyro)
    rotor_speed_rad_s: float | None = None  # mean measured rotor speed (ESC telemetry), if known
    #: estimated time from the sample (t_s) to when the command answering it takes effect at the vehicle, s
    #: (the companion's hold time plus the link's one-way delay, vehicle clock); None = unknown: the
    #: controller assumes the delay it was designed for
    delay_s: float | None = None
    #: the share of the recent time (smoothed over ≈ 1 s) the vehicle kept a setpoint beyond a period —
    #: samples skipped or lost, setpoints late (the companion's ``HoldMakeUp.held_share``); 0 = none known
    held_share: float = 0.0


@dataclass(frozen=True, slots=True)
class AttitudeCommand:
    """One command, always finite and within the limits.

    internals: ``y_<axis>``, ``d_l_<axis>``, ``u_<axis>`` (unsaturated), ``u_sat_<axis>`` (applied) for
    axis in roll, pitch, yaw, and ``omega0_rad_s`` (band-pass centre, 0.0 without one): for logs. ``tracked``
    adds ``harmonic_gain`` (its band-pass branch's gain 0…1), ``harmonic_reason`` (the supervisor's reason
    code, :data:`asd_mav.control.supervisor.REASONS`), ``harmonic_residual``, ``advance_s``, ``delay_est_s``
    and ``delay_spread_s``.
    """

    torque_nm: tuple[float, float, float] | None  # ACTUATOR mode: body torques N m, within limits
    rate_cmd_rad_s: tuple[float, float, float] | None  # RATES mode: body-rate setpoint rad/s, within limits
    saturated: tuple[bool, bool, bool]
    internals: Mapping[str, float]


class AttitudeController(Protocol):
    """A discrete controller stepped with explicit sample times."""

    def step(self, sample: AttitudeSample) -> AttitudeCommand: ...

    def adapt(self) -> None:
        """Work on the last sample that its command does not wait for (a retune), called once the setpoint
        is out; a controller that has some does it in its next ``step`` when this was not called."""
        ...

    def reset(self) -> None: ...


@runtime_checkable
class Retimes(Protocol):
    """A controller whose last command can be remade for taking effect later than its sample said."""

    def retime(self, late_s: float) -> AttitudeCommand | None:
        """The last command as it should be if it takes effect ``late_s`` (s) later than the delay its sample
        gave (None: it would be the same); its state is not changed."""
        ...


@dataclass(frozen=True, slots=True)
class ControlLimits:
    """Symmetric command limits per axis (roll, pitch, yaw): torque N m, body rate rad/s."""

    torque_max_nm: tuple[float, float, float] = (1.0, 1.0, 0.2)
    rate_max_rad_s: tuple[float, float, float] = (3.0, 3.0, 2.0)

    def __post_init__(self) -> None:
        for name in ("torque_max_nm", "rate_max_rad_s"):
            values = getattr(self, name)
            if len(values) != 3:
                raise ConfigError(name, f"must have 3 elements, got {len(values)}")
            for i, v in enumerate(values):
                if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                    raise ConfigError(f"{name}[{i}]", f"must be a finite number > 0, got {v!r}")


def saturate(x: float, limit: float) -> tuple[float, bool]:
    """``x`` cut to ±``limit``, and whether it was cut."""
    if x > limit:
        return limit, True
    if x < -limit:
        return -limit, True
    return x, False


AXES: tuple[str, str, str] = ("roll", "pitch", "yaw")


class AxisSignals(Protocol):
    """What an ASD axis exposes after a step: virtual output y, lumped disturbance d_l, u and applied u."""

    y: float
    dl: float
    u: float
    u_sat: float


def axis_internals(roll: AxisSignals, pitch: AxisSignals, yaw: AxisSignals) -> dict[str, float]:
    """The ``y_<axis>``, ``d_l_<axis>``, ``u_<axis>``, ``u_sat_<axis>`` internals of an ASD controller (one
    dict literal: this runs every step)."""
    return {
        "y_roll": roll.y,
        "d_l_roll": roll.dl,
        "u_roll": roll.u,
        "u_sat_roll": roll.u_sat,
        "y_pitch": pitch.y,
        "d_l_pitch": pitch.dl,
        "u_pitch": pitch.u,
        "u_sat_pitch": pitch.u_sat,
        "y_yaw": yaw.y,
        "d_l_yaw": yaw.dl,
        "u_yaw": yaw.u,
        "u_sat_yaw": yaw.u_sat,
    }


#: inputs beyond these magnitudes are not physical (and would let states grow without bound)
MAX_ANGLE_ERROR_RAD = 100.0
MAX_RATE_RAD_S = 1000.0
#: a sample-to-effect delay beyond this (s) is no delay a controller can use: the link has failed
MAX_DELAY_S = 0.5


def periods_to_step(sample: AttitudeSample, period_s: float) -> int:
    """How many periods ``sample`` covers: round(dt/T) in {1, 2, 3}, after checking every field.

    Raises ValueError naming the field for a non-finite or non-physical value, dt ≤ 0, or a gap of more
    than 3 periods (the caller resets the controller then). Called before any state changes.
    """
    e0, e1, e2 = sample.angle_error_rad
    r0, r1, r2 = sample.rate_rad_s
    dt = sample.dt_s
    isf = math.isfinite
    ea, ra = MAX_ANGLE_ERROR_RAD, MAX_RATE_RAD_S
    if not (isf(e0) and isf(e1) and isf(e2) and -ea <= e0 <= ea and -ea <= e1 <= ea and -ea <= e2 <= ea):
        raise ValueError(f"angle_error_rad: must be finite and within ±{ea:g}, got {sample.angle_error_rad}")
    if not (isf(r0) and isf(r1) and isf(r2) and -ra <= r0 <= ra and -ra <= r1 <= ra and -ra <= r2 <= ra):
        raise ValueError(f"rate_rad_s: must be finite and within ±{ra:g}, got {sample.rate_rad_s}")
    if not (isf(dt) and dt > 0.0):
        raise ValueError(f"dt_s: must be finite and > 0, got {dt}")
    w = sample.rotor_speed_rad_s
    if w is not None and not isf(w):
        raise ValueError(f"rotor_speed_rad_s: must be finite, got {w}")
    d = sample.delay_s
    if d is not None and not (isf(d) and 0.0 <= d <= MAX_DELAY_S):
        raise ValueError(f"delay_s: must be finite and within [0, {MAX_DELAY_S:g}] s, got {d}")
    h = sample.held_share
    if not (isf(h) and 0.0 <= h <= 1.0):
        raise ValueError(f"held_share: must be finite and within [0, 1], got {h}")
    n = int(dt / period_s + 0.5)
    if n > 3:
        raise ValueError(f"dt_s: {dt} s is more than 3 periods of {period_s} s (reset the controller)")
    return max(n, 1)
