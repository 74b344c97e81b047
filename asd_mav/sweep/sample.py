"""Drawing a sweep's samples and applying one to the SITL's config.

Sample ``i`` of a spec is drawn from ``numpy.random.SeedSequence(spec.seed, spawn_key=(i,))``: its
parameters in :class:`~asd_mav.sweep.spec.Params` field order, then the SITL's sensor-noise seed. So a
sample depends only on (spec, seed, index), never on how many samples were drawn or where.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from asd_mav.sweep.spec import Dist, DistKind, Params, SweepSpec
from sitl_plant.config import SitlConfig
from sitl_plant.dynamics.config import RotorHarmonic

ROTORS = (1, 2, 3, 4)


@dataclass(frozen=True, slots=True)
class Sample:
    """One draw: its index, the SITL's noise seed, and the parameter values by column name (per-rotor
    parameters as ``<name>_r1`` .. ``_r4``, without the ``_per_rotor`` suffix)."""

    index: int
    seed: int
    values: tuple[tuple[str, float], ...]

    def as_dict(self) -> dict[str, float]:
        return dict(self.values)


def _draw(d: Dist, rng: np.random.Generator) -> float:
    if d.dist is DistKind.FIXED:
        return d.value
    if d.dist is DistKind.UNIFORM:
        return float(rng.uniform(d.low, d.high))
    if d.dist is DistKind.NORMAL:
        return float(np.clip(rng.normal(d.mean, d.sigma), d.low, d.high))
    return float(d.values[int(rng.integers(len(d.values)))])


def column_names(params: Params) -> tuple[str, ...]:
    """The sample's columns, in draw order."""
    out: list[str] = []
    for f in dataclasses.fields(params):
        if f.name.endswith("_per_rotor"):
            base = f.name.removesuffix("_per_rotor")
            out += [f"{base}_r{i}" for i in ROTORS]
        else:
            out.append(f.name)
    return tuple(out)


def draw_sample(spec: SweepSpec, index: int) -> Sample:
    """Sample ``index`` of ``spec`` (see the module docstring)."""
    if index < 0:
        raise ValueError(f"sample index must be >= 0, got {index}")
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(index,)))
    values: list[tuple[str, float]] = []
    for f in dataclasses.fields(spec.params):
        d: Dist = getattr(spec.params, f.name)
        if f.name.endswith("_per_rotor"):
            base = f.name.removesuffix("_per_rotor")
            values += [(f"{base}_r{i}", _draw(d, rng)) for i in ROTORS]
        else:
            values.append((f.name, _draw(d, rng)))
    seed = int(rng.integers(0, 2**31 - 1))
    return Sample(index, seed, tuple(values))


def apply_sample(cfg: SitlConfig, values: dict[str, float], loop_period_s: float) -> SitlConfig:
    """``cfg`` with a sample's parameters applied (``loop_period_s``: the companion's, for the delay)."""
    v = values
    af = cfg.airframe
    airframe = dataclasses.replace(
        af,
        inertia_kg_m2=(
            af.inertia_kg_m2[0] * v["inertia_scale_x"],
            af.inertia_kg_m2[1] * v["inertia_scale_y"],
            af.inertia_kg_m2[2] * v["inertia_scale_z"],
        ),
        motor_time_constant_s=af.motor_time_constant_s * v["actuator_lag_scale"],
    )
    payload = dataclasses.replace(
        cfg.payload,
        mass_kg=v["payload_mass_kg"],
        offset_m=(v["payload_offset_x_m"], v["payload_offset_y_m"], v["payload_offset_z_m"]),
    )
    harmonics: list[RotorHarmonic] = []
    for h in cfg.harmonics:
        if h.order == 1:
            h = dataclasses.replace(
                h,
                amplitude_n=h.amplitude_n * v[f"harmonic_amplitude_scale_r{h.rotor}"],
                phase_rad=h.phase_rad + v[f"harmonic_phase_offset_rad_r{h.rotor}"],
            )
        harmonics.append(h)
    for i in ROTORS:
        a2 = v[f"second_harmonic_amplitude_n_r{i}"]
        if a2 > 0.0:
            phase = (i - 1) * math.pi / 2 + v[f"harmonic_phase_offset_rad_r{i}"]
            harmonics.append(RotorHarmonic(i, 2, a2, phase))
    d = cfg.disturbance.torque_nm
    disturbance = dataclasses.replace(
        cfg.disturbance,
        torque_nm=(d[0] + v["imbalance_torque_roll_nm"], d[1] + v["imbalance_torque_pitch_nm"], d[2]),
    )
    s = cfg.sensors
    k = v["sensor_noise_scale"]
    sensors = dataclasses.replace(
        s,
        gyro_noise_rad_s=s.gyro_noise_rad_s * k,
        gyro_bias_sigma_rad_s=s.gyro_bias_sigma_rad_s * k,
        accel_noise_m_s2=s.accel_noise_m_s2 * k,
        accel_bias_sigma_m_s2=s.accel_bias_sigma_m_s2 * k,
        attitude_error_sigma_rad=s.attitude_error_sigma_rad * k,
        rpm_noise=s.rpm_noise * k,
    )
    autopilot = dataclasses.replace(
        cfg.autopilot,
        actuator_delay_s=round(v["actuator_delay_samples"]) * loop_period_s,
        link_jitter_s=v.get("link_jitter_s", 0.0),  # (a table written before the parameter existed: none)
    )
    return dataclasses.replace(
        cfg,
        airframe=airframe,
        payload=payload,
        harmonics=tuple(harmonics),
        disturbance=disturbance,
        sensors=sensors,
        autopilot=autopilot,
    )
