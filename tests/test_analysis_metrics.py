"""Time-domain metrics against analytic references, on arrays and through real logs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from asd_mav.analysis import analyze_session
from asd_mav.analysis.metrics import Stats, control_effort, rms, settled_mask, step_responses
from asd_mav.mcaplog import SessionLog
from asd_mav.testing.synthetic import SyntheticFlight, write_synthetic_session
from asd_mav.timebase import ManualClock


def test_control_effort_is_total_variation() -> None:
    t = np.linspace(0.0, 2 * np.pi, 20001)
    np.testing.assert_allclose(control_effort(t, np.sin(t)), 4.0, rtol=1e-6)  # ∫|cos| over a period
    np.testing.assert_allclose(control_effort(t, 3.0 * np.ones_like(t)), 0.0, atol=0.0)
    u = np.array([0.0, 1.0, 1.0, -1.0, np.nan, 0.0])
    np.testing.assert_allclose(control_effort(np.arange(6.0), u), 3.0, atol=1e-12)  # NaN jumps skipped


def test_first_order_step_settles_in_tau_ln20_without_overshoot() -> None:
    dt, tau = 0.001, 0.2
    t = np.arange(0, 4.0, dt)
    r = np.where(t >= 1.0, 0.1, 0.0)
    y = np.where(t >= 1.0, 0.1 * (1 - np.exp(-(t - 1.0) / tau)), 0.0)
    (s,) = step_responses("roll", t, y, r)
    np.testing.assert_allclose(s.t_s, 1.0, atol=dt / 2)
    np.testing.assert_allclose(s.size_deg, math.degrees(0.1), rtol=1e-12)
    np.testing.assert_allclose(s.settling_time_s, tau * math.log(20), atol=dt)
    np.testing.assert_allclose(s.overshoot_pct, 0.0, atol=1e-9)


def test_second_order_step_overshoot_matches_damping() -> None:
    zeta, wn, dt = 0.5, 10.0, 0.0005
    t = np.arange(0, 3.0, dt)
    wd = wn * math.sqrt(1 - zeta**2)
    ts = np.clip(t - 0.5, 0, None)
    resp = 1 - np.exp(-zeta * wn * ts) * (np.cos(wd * ts) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * ts))
    r = np.where(t >= 0.5, -0.2, 0.0)
    y = np.where(t >= 0.5, -0.2 * resp, 0.0)
    (s,) = step_responses("pitch", t, y, r)
    expect = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))  # 16.3 %
    np.testing.assert_allclose(s.overshoot_pct, expect, rtol=1e-3)
    assert 0.5 < s.settling_time_s < 0.8  # ≈ 3/(ζ ωn) = 0.6 s for a 5 % band


def test_step_that_never_settles_has_nan_settling_time() -> None:
    t = np.arange(0, 2.0, 0.01)
    r = np.where(t >= 1.0, 1.0, 0.0)
    (s,) = step_responses("roll", t, 0.5 * r, r)
    assert math.isnan(s.settling_time_s)
    mask = settled_mask(t, 0.2, [s])
    assert not mask[t < 0.2].any() and mask[(t >= 0.2) & (t < 1.0)].all() and not mask[t >= 1.0].any()


def test_rms_and_stats() -> None:
    np.testing.assert_allclose(rms(np.array([3.0, -4.0, np.nan])), math.sqrt(12.5), rtol=1e-12)
    st = Stats.of(np.arange(1, 1001, dtype=float))
    assert st.n == 1000 and st.max == 1000.0
    np.testing.assert_allclose([st.p50, st.p99, st.mean], [500.5, 990.01, 500.5], rtol=1e-12)


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("metrics")
    vib = SyntheticFlight(duration_s=6.0, vibration_rad=(0.002, 0.001, 0.0), noise_rad=0.0, rejected_events=3)
    steps = SyntheticFlight(
        duration_s=6.0, vibration_rad=(0.0, 0.0, 0.0), steps=((3.0, 0, 0.1),), noise_rad=0.0, seed=5
    )
    return {
        "vib": write_synthetic_session(d / "vib.mcap", vib, real_mavlink=True),
        "steps": write_synthetic_session(d / "steps.mcap", steps, real_mavlink=False),
        "sitl": write_synthetic_session(d / "sitl.mcap", vib, side="sitl"),
    }


def test_rms_attitude_error_after_settling_of_a_pure_vibration(logs: dict[str, Path]) -> None:
    r = analyze_session(logs["vib"])
    assert r.kind == "companion" and r.vibration_source == "measured"
    # error = measured - reference = A sin(ωt + φ): RMS = A / √2
    np.testing.assert_allclose(
        r.rms_attitude_error_deg["roll"], math.degrees(0.002) / math.sqrt(2), rtol=0.01
    )
    np.testing.assert_allclose(
        r.rms_attitude_error_deg["pitch"], math.degrees(0.001) / math.sqrt(2), rtol=0.01
    )
    np.testing.assert_allclose(r.vibration_amplitude["pitch_deg"], math.degrees(0.001), rtol=0.01)
    assert r.rejected_inputs == 3 and r.event_counts == {"mode": 1, "rejected_input": 3}
    assert r.steps == []
    assert r.latency_us["n"] == 3000 and 100 < r.latency_us["p50"] < 200
    np.testing.assert_allclose(r.loop_dt_ms["mean"], 2.0, rtol=1e-9)  # 500 Hz loop


def test_step_metrics_through_a_log(logs: dict[str, Path]) -> None:
    r = analyze_session(logs["steps"])
    (s,) = r.steps
    assert s.axis == "roll"
    np.testing.assert_allclose(s.t_s, 3.0, atol=0.002)
    np.testing.assert_allclose(s.size_deg, math.degrees(0.1), rtol=1e-9)
    np.testing.assert_allclose(s.settling_time_s, 0.2 * math.log(20), atol=0.004)  # τ = 0.2 s, 500 Hz
    np.testing.assert_allclose(s.overshoot_pct, 0.0, atol=1e-9)
    assert r.control_effort["total"] > 0 and r.extra["control_effort_source"] == "u"


def test_sitl_log_uses_truth_and_stats(logs: dict[str, Path]) -> None:
    r = analyze_session(logs["sitl"])
    assert r.kind == "sitl" and r.vibration_source == "true"
    assert r.rotor_freq_source == "/sitl/truth rotor_speed_rad_s"
    assert r.rotor_freq_hz is not None
    np.testing.assert_allclose(r.rotor_freq_hz, 500 / (2 * math.pi), rtol=1e-12)
    np.testing.assert_allclose(r.vibration_amplitude["roll_deg"], math.degrees(0.002), rtol=0.01)
    np.testing.assert_allclose(r.vibration_amplitude["roll_rate_deg_s"], math.degrees(0.002 * 500), rtol=0.01)
    np.testing.assert_allclose(
        r.rms_attitude_error_deg["roll"], math.degrees(0.002) / math.sqrt(2), rtol=0.01
    )
    # counters from the last /sitl/stats (1 Hz): the rejections up to then (events at t = 0, 3, 6 s)
    assert r.sitl_stats["rejected.non_finite"] == r.sitl_stats["rejected_total"] == r.rejected_inputs
    assert r.rejected_inputs == 2 and r.event_counts["rejected_input"] == 3
    assert r.control_effort == {} and r.latency_us["n"] == 0


def test_given_rotor_frequency_overrides_telemetry(logs: dict[str, Path]) -> None:
    r = analyze_session(logs["vib"], rotor_freq_hz=50.0)
    assert r.rotor_freq_hz == 50.0 and r.rotor_freq_source == "given"
    assert r.vibration_amplitude["roll_deg"] < 0.01 * math.degrees(0.002)  # nothing at 50 Hz


def test_latency_percentiles_from_controller_topic(tmp_path: Path) -> None:
    path = tmp_path / "lat.mcap"
    with SessionLog(path, metadata={}, clock=ManualClock()) as log:
        for k in range(1000):
            log.write(
                "/controller", {"latency_us": float(k + 1), "dt_s": 0.002}, publish_time_ns=k * 2_000_000
            )
    r = analyze_session(path)
    np.testing.assert_allclose(
        [r.latency_us["p50"], r.latency_us["p99"], r.latency_us["max"]], [500.5, 990.01, 1000.0], rtol=1e-12
    )
    assert r.to_dict()["latency_us"]["max"] == 1000.0
