"""The tracked controller's shortcuts for speed compute what the plain computation does.

Roll and pitch of a symmetric frame share one retune (band-pass forms, (α, β), the lead for a measured
delay): a controller that shares must step its roll axis bit for bit as one whose pitch design differs (so
nothing is shared), through rotor-speed changes that retune it and a measured delay that leads it.
"""

from __future__ import annotations

import math

import numpy as np

from asd_mav.control.tracked import TrackedAttitudeController, build_tracked, tracked_axis_params
from asd_mav.control.types import AttitudeSample, ControlLimits, OutputMode
from asd_mav.design.config import load_controller_config

T = 0.002
VIB = load_controller_config("configs/vibration.toml")


def _controller(pitch_inertia_kg_m2: float) -> TrackedAttitudeController:
    return build_tracked(
        (0.02, pitch_inertia_kg_m2, 0.04),
        output=OutputMode.ACTUATOR,
        loop_period_s=T,
        limits=ControlLimits(),
        roll_pitch=tracked_axis_params(VIB),
        omega0_rad_s=500.0,
        tracked=VIB.tracked,
    )


def _samples(n: int) -> list[AttitudeSample]:
    """Noisy roll/pitch errors and rates (the same on both axes), a rotor speed that drifts 500 → 530 rad/s
    with ESC-like noise, and a measured delay from step 1000 on."""
    rng = np.random.default_rng(7)
    out = []
    for k in range(n):
        e, r = (float(v) for v in 1e-3 * rng.standard_normal(2))
        r += 0.02 * math.sin(505.0 * k * T)
        w = 500.0 + 30.0 * k / n + float(rng.normal(0.0, 0.5))
        delay = 0.0035 + 0.0002 * float(rng.standard_normal()) if k >= 1000 else None
        out.append(AttitudeSample(k * T, T, (e, e, 0.0), (r, r, 0.0), w, delay))
    return out


def test_roll_and_pitch_sharing_a_retune_step_as_if_computed_apart() -> None:
    shared = _controller(0.02)
    apart = _controller(0.02 * (1.0 + 1e-9))  # pitch's design differs: every axis retunes on its own
    moved = 0
    for s in _samples(2500):
        a, b = shared.step(s), apart.step(s)
        assert a.torque_nm is not None and b.torque_nm is not None
        assert a.torque_nm[0] == b.torque_nm[0]  # bit for bit
        assert a.torque_nm[1] == a.torque_nm[0]  # pitch, fed what roll is fed, computes what roll does
        assert a.internals["advance_s"] == b.internals["advance_s"]
        moved += a.internals["omega0_rad_s"] != 500.0
        led = a.internals["advance_s"]
    assert moved > 2000  # the centre followed the rotors (the retune ran)
    assert shared.omega0_rad_s > 520.0
    assert led > 0.002  # the measured delay led the band-pass branch
