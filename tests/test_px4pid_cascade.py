"""PX4-style cascade baseline: config, runtime = analysed LTI, tuning figures, rates output, notch
tracking."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from asd_mav.control.px4pid import build_px4pid, px4pid_axis_lti
from asd_mav.control.types import AttitudeSample, ControlLimits, OutputMode
from asd_mav.design.config import Px4PidConfig, load_controller_config
from asd_mav.design.sampled import AxisPlant, analyse_loop, harmonic_response
from asd_mav.errors import ConfigError

T = 0.002
_PID = load_controller_config("configs/qball_x4.toml").px4pid
assert _PID is not None
CFG: Px4PidConfig = _PID
J = (0.03, 0.03, 0.04)



def test_runtime_equals_analysed_lti() -> None:
    ctl = build_px4pid(
        CFG, J, omega0_rad_s=500.0, output=OutputMode.ACTUATOR, loop_period_s=T, limits=ControlLimits()
    )
    lti = px4pid_axis_lti(CFG, 0.03, T, 500.0)
    rng = np.random.default_rng(7)
    xs = np.zeros(lti.a.shape[0])
    for k in range(500):
        e, r = 0.01 * rng.standard_normal(2)
        cmd = ctl.step(AttitudeSample(k * T, T, (float(e), 0.0, 0.0), (float(r), 0.0, 0.0), 500.0))
        m = np.array([e, r])
        ref = float((lti.c @ xs + lti.d @ m)[0])
        xs = lti.a @ xs + lti.b @ m
        assert cmd.torque_nm is not None
        assert_allclose(cmd.torque_nm[0], ref, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("delay", [0, 1])
def test_qball_tuning_poles_and_margins(delay: int) -> None:
    res = analyse_loop(AxisPlant(0.03, 1.0 / 15.0), px4pid_axis_lti(CFG, 0.03, T, 500.0), delay)
    assert res.stable
    assert_allclose(res.slowest_decay_per_s, 1.626, atol=0.01)
    assert res.margins.modulus_margin > 0.65
    assert res.margins.phase_margin_deg > 40.0
    assert res.margins.gain_margin_db > 11.0
    yaw = analyse_loop(AxisPlant(0.04, 1.0 / 15.0), px4pid_axis_lti(CFG, 0.04, T, 500.0, yaw=True), delay)
    assert yaw.stable and yaw.slowest_decay_per_s > 1.0


def test_notch_and_lowpass_leave_the_vibration_alone() -> None:
    """The gyro filters remove ϖ from the loop: body vibration ≈ the open-loop d/ϖ (no cancellation)."""
    h = harmonic_response(AxisPlant(0.03, 1.0 / 15.0), px4pid_axis_lti(CFG, 0.03, T, 500.0), 500.0, 1)
    assert_allclose(h.rate_amplitude_rad_s, 1.0 / 500.0, rtol=0.01)


def test_rates_output_is_the_angle_p_and_clipped() -> None:
    lim = ControlLimits()
    ctl = build_px4pid(CFG, J, omega0_rad_s=500.0, output=OutputMode.RATES, loop_period_s=T, limits=lim)
    cmd = ctl.step(AttitudeSample(0.0, T, (0.1, -0.2, 5.0), (1.0, 1.0, 1.0), None))
    assert cmd.torque_nm is None and cmd.rate_cmd_rad_s is not None
    assert_allclose(cmd.rate_cmd_rad_s, (-0.25, 0.5, -2.0), rtol=1e-12)
    assert cmd.saturated == (False, False, True)


def test_notch_follows_rotor_speed_and_bad_input() -> None:
    ctl = build_px4pid(
        CFG, J, omega0_rad_s=500.0, output=OutputMode.ACTUATOR, loop_period_s=T, limits=ControlLimits()
    )
    for k in range(200):
        cmd = ctl.step(AttitudeSample(k * T, T, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 420.0))
    assert_allclose(cmd.internals["omega0_rad_s"], 420.0, atol=0.1)
    with pytest.raises(ValueError, match="angle_error_rad"):
        ctl.step(AttitudeSample(1.0, T, (math.inf, 0.0, 0.0), (0.0, 0.0, 0.0), 420.0))


def test_config_errors_name_the_field(tmp_path: object) -> None:
    from pathlib import Path

    p = Path(str(tmp_path)) / "bad.toml"
    p.write_text(
        Path("configs/qball_x4.toml")
        .read_text(encoding="utf-8")
        .replace("rate_p_1_s = 8.0", "rate_p_1_s = -1.0", 1),
        encoding="utf-8",
    )
    with pytest.raises(ConfigError, match=r"px4pid\.roll_pitch\.rate_p_1_s"):
        load_controller_config(p)
