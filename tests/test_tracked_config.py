"""``[tracked]`` config: the notch pair, the model delay, and what a wrong delay does (the SITL ringing)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import replace
from pathlib import Path

import pytest

from asd_mav.companion.setup import make_plan
from asd_mav.control import build_controller, load_controller_config
from asd_mav.control.tracked import TrackedAttitudeController, tracked_axis_params
from asd_mav.control.types import ControlLimits, OutputMode
from asd_mav.design.sampled import AxisPlant, analyse_loop, asd_reference_controller, harmonic_response
from asd_mav.design.tracked import design_tracked_axis
from asd_mav.errors import ConfigError
from asd_mav.evaluate.variants import base_kind, variant_plan
from asd_mav.paths import CONFIG_DIR

T = 0.002
VIB = CONFIG_DIR / "vibration.toml"
PLANT = AxisPlant(0.02, 0.01)  # the vibration airframes: J = 0.02, t_p = 0.01


def _pi_db(lti: object, w: float, delay: int = 0) -> float:
    """Body-rate line at w against the paper's original controller, dB (analytic sampled loop)."""
    pi = asd_reference_controller(
        inertia_kg_m2=0.02, k=(80.0, 18.0), c=(10.0, 1.0), lam=8.0, epsilon_s=1.0, dt_s=T
    )
    a = harmonic_response(PLANT, lti, w, delay).rate_amplitude_rad_s  # type: ignore[arg-type]
    b = harmonic_response(PLANT, pi, w, delay).rate_amplitude_rad_s
    return 20.0 * math.log10(a / b)


def test_vibration_config_builds_the_configured_tracked_design() -> None:
    cfg = load_controller_config(VIB)
    assert cfg.tracked.delay_samples == 0 and cfg.tracked.spread_rad_s == 0.75
    p = tracked_axis_params(cfg)
    assert p.k_state_feedback == pytest.approx((80.0, 18.0), rel=1e-9)
    assert p.c_output[0] / p.c_output[1] == pytest.approx(10.0, rel=1e-9)  # c ∝ [10, 1] (eq. (26))
    assert (p.lag_s, p.q, p.delay_samples, p.spread_rad_s) == (0.01, 20.0, 0, 0.75)
    ctl = build_controller(
        cfg, kind="tracked", output=OutputMode.ACTUATOR, loop_period_s=T, limits=ControlLimits()
    )
    assert isinstance(ctl, TrackedAttitudeController)


def test_notch_pair_covers_the_rotor_split() -> None:
    """The two roll rotors turn ±0.73 rad/s about the mean at 500 rad/s (SITL, 0.004 N·m held): one band-pass
    at the mean leaves each tone ≈ −21…−24 dB, the pair at ϖ ± 0.75 ≥ 40 dB below the original; zero at both
    cancel points; the second harmonic's pair sits at 2(ϖ ± s)."""
    base = tracked_axis_params(load_controller_config(VIB))
    pair = design_tracked_axis(base, T)
    single = design_tracked_axis(replace(base, spread_rad_s=0.0), T)
    assert pair.cancel_frequencies(500.0) == (499.25, 500.75)
    two = design_tracked_axis(replace(base, harmonics=(1, 2)), T)
    assert two.cancel_frequencies(500.0) == (499.25, 500.75, 998.5, 1001.5)
    for w in (350.0, 500.0, 650.0):
        tone = w + 0.73 * w / 500.0
        assert -26.0 < _pi_db(single.lti(w), tone) < -18.0
        assert _pi_db(pair.lti(w), tone) < -40.0
        for z in pair.cancel_frequencies(w):
            assert _pi_db(pair.lti(w), z) < -100.0


def test_designed_delay_decays_and_a_wrong_delay_rings_at_650() -> None:
    """As configured (model delay 0 = the lockstep SITL's): slowest mode ≥ 1 /s and modulus margin ≥ 0.5 over
    350..650 rad/s. The same design with one sample of model delay on that plant (what flew before): margin
    0.08 at 650 rad/s and a growing pair near 626 rad/s — the SITL's 638 rad/s ringing."""
    base = tracked_axis_params(load_controller_config(VIB))
    right = design_tracked_axis(base, T)
    wrong = design_tracked_axis(replace(base, delay_samples=1), T)
    for w in (350.0, 450.0, 550.0, 650.0):
        res = analyse_loop(PLANT, right.lti(w), 0, focus_rad_s=(w,))
        assert res.slowest_decay_per_s >= 1.0
        assert res.margins.modulus_margin >= 0.5
    bad = analyse_loop(PLANT, wrong.lti(650.0), 0, focus_rad_s=(650.0,))
    assert bad.margins.modulus_margin < 0.15
    assert not bad.stable
    assert 600.0 < abs(bad.slowest_pole_s.imag) < 650.0


@pytest.mark.parametrize(
    ("line", "field"),
    [
        ("delay_samples = 5", "delay_samples"),
        ("q = 0.1", "q"),
        ("spread_rad_s = -1.0", "spread_rad_s"),
        ("rotor_filter_s = nan", "rotor_filter_s"),
        ("epsilon_s = 0.0", "epsilon_s"),
    ],
)
def test_bad_tracked_section_names_the_field(tmp_path: Path, line: str, field: str) -> None:
    text = VIB.read_text().split("[tracked]")[0] + f"[tracked]\n{line}\n"
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=field):
        load_controller_config(path)


def test_evaluation_variants_override_one_tracked_field() -> None:
    """``tracked_single`` and ``tracked_d1`` fly the configured design with one [tracked] field changed."""
    plan = dataclasses.replace(make_plan(controller="tracked"), controller_path=VIB)
    got = {}
    for name in ("tracked_single", "tracked_d1"):
        assert base_kind(name) == "tracked"
        ctl = variant_plan(plan, name).build_controller()
        assert isinstance(ctl, TrackedAttitudeController)
        got[name] = ctl.designs[0].params
    configured = tracked_axis_params(load_controller_config(VIB))
    assert got["tracked_single"] == replace(configured, spread_rad_s=0.0)
    assert got["tracked_d1"] == replace(configured, delay_samples=1)
    with pytest.raises(ConfigError, match="controllers"):
        variant_plan(plan, "tracked_nope")
