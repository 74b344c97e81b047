"""Closed-form prewarped band-pass, coupled-form retuning, the tracked design's poles and cancellation."""

from __future__ import annotations

import math
from dataclasses import replace

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.signal import lfilter

from asd_mav.control import AsdAttitudeController, build_controller, load_controller_config
from asd_mav.control.tracked import build_tracked
from asd_mav.control.types import AttitudeSample, ControlLimits, OutputMode
from asd_mav.design.sampled import AxisPlant, analyse_loop, asd_reference_controller, harmonic_response
from asd_mav.design.tracked import TrackedAxisParams, design_tracked_axis
from asd_mav.design.tracking import ResonatorState, bandpass_coefficients
from asd_mav.errors import ConfigError
from asd_mav.reproduce.axis_sim import Disturbance, lockin_amplitude, run_axis

T = 0.002
SWEEP = (350.0, 400.0, 450.0, 500.0, 550.0, 600.0, 650.0)


@pytest.mark.parametrize("q", [5.0, 20.0, 100.0])
@pytest.mark.parametrize("period_s", [0.001, 0.002, 0.004])
def test_closed_form_matches_python_control(q: float, period_s: float) -> None:
    s = control.tf("s")
    for w0 in np.linspace(100.0, 0.9 * math.pi / period_s, 9):
        bw = w0 / q
        d = control.sample_system(bw * s / (s**2 + bw * s + w0**2), period_s, "tustin", prewarp_frequency=w0)
        num = np.asarray(d.num[0][0], dtype=float)
        den = np.asarray(d.den[0][0], dtype=float)
        num, den = num / den[0], den / den[0]
        c = bandpass_coefficients(float(w0), period_s, q)
        assert_allclose([c.b0, c.b1, c.b2], num, rtol=0, atol=1e-9)
        assert_allclose([1.0, c.a1, c.a2], den, rtol=0, atol=1e-9)


def test_coupled_form_realises_the_transfer_function() -> None:
    c = bandpass_coefficients(500.0, T, 20.0)
    rng = np.random.default_rng(1)
    x = rng.standard_normal(2000)
    r = ResonatorState(500.0, T, 20.0)
    y = np.array([r.step(float(v)) for v in x])
    assert_allclose(y, lfilter([c.b0, c.b1, c.b2], [1.0, c.a1, c.a2], x), rtol=0, atol=1e-12)


def _df2t_run(x: np.ndarray, w_of_k: np.ndarray, q: float) -> np.ndarray:
    """Direct form II transposed with the same coefficients, retuned per sample (the naive way)."""
    s1 = s2 = 0.0
    out = np.empty_like(x)
    for k, (v, w) in enumerate(zip(x, w_of_k, strict=True)):
        c = bandpass_coefficients(float(w), T, q)
        y = c.b0 * v + s1
        s1 = c.b1 * v - c.a1 * y + s2
        s2 = c.b2 * v - c.a2 * y
        out[k] = y
    return out


def test_retune_keeps_the_output_continuous() -> None:
    """A 500 → 550 rad/s step mid-run: the coupled form's output moves by no more than the sample-to-sample
    change of the signal itself, and does not overshoot."""
    n = 3000
    k = np.arange(n)
    w = np.where(k < 1500, 500.0, 550.0)
    x = np.sin(500.0 * T * k)
    r = ResonatorState(500.0, T, 20.0)
    y = np.empty(n)
    for i in range(n):
        if w[i] != r.omega0_rad_s:
            r.retune(float(w[i]))
        y[i] = r.step(float(x[i]))
    step = abs(y[1500] - y[1499])
    typical = np.max(np.abs(np.diff(y[1000:1499])))
    assert step <= 1.01 * typical
    # and no transient overshoot: after the retune the output never exceeds the pre-step amplitude
    assert np.max(np.abs(y[1500:])) <= 1.001 * np.max(np.abs(y[1000:1500]))
    # the same retuning through direct form II transposed (the naive way) gives the same steady state
    yd = _df2t_run(x, w, 20.0)
    assert_allclose(yd[-200:], y[-200:], rtol=0, atol=1e-6)


def test_fast_sweep_energy_stays_bounded() -> None:
    """Centre swept 350 ↔ 650 rad/s every 10 samples with a unit tone: the state stays bounded (‖A‖ = r <
    1)."""
    n = 20000
    k = np.arange(n)
    w = 500.0 + 150.0 * np.sign(np.sin(2 * math.pi * k / 20.0))
    x = np.sin(500.0 * T * k)
    r = ResonatorState(500.0, T, 20.0)
    peak = 0.0
    for i in range(n):
        r.retune(float(w[i]))
        r.step(float(x[i]))
        peak = max(peak, math.hypot(r.s1, r.s2))
    # bound: |B| |x| / (1 − r) with r = sqrt(a2) at the narrowest setting
    c = bandpass_coefficients(350.0, T, 20.0)
    bound = 2.0 * (1.0 + abs(c.a1)) * c.b0 / (1.0 - math.sqrt(max(c.a2, 0.0)))
    assert peak < bound


@pytest.mark.parametrize(("lag_s", "inertia"), [(0.01, 0.02), (1.0 / 15.0, 0.03)])
def test_tracked_poles_decay_at_least_1_per_s(lag_s: float, inertia: float) -> None:
    for delay in (0, 1):
        des = design_tracked_axis(
            TrackedAxisParams(inertia_kg_m2=inertia, lag_s=lag_s, delay_samples=delay), T
        )
        for w in SWEEP:
            res = analyse_loop(AxisPlant(inertia, lag_s), des.lti(w), delay, with_margins=False)
            assert res.stable
            assert res.slowest_decay_per_s >= 1.0


@pytest.mark.parametrize(("lag_s", "inertia"), [(0.01, 0.02), (1.0 / 15.0, 0.03)])
def test_tracked_cancels_body_rate_against_original(lag_s: float, inertia: float) -> None:
    plant = AxisPlant(inertia, lag_s)
    pi = asd_reference_controller(
        inertia_kg_m2=inertia, k=(80.0, 18.0), c=(10.0, 1.0), lam=8.0, epsilon_s=1.0, dt_s=T
    )
    des = design_tracked_axis(TrackedAxisParams(inertia_kg_m2=inertia, lag_s=lag_s, delay_samples=1), T)
    for w in SWEEP:
        ratio = (
            harmonic_response(plant, des.lti(w), w, 1).rate_amplitude_rad_s
            / harmonic_response(plant, pi, w, 1).rate_amplitude_rad_s
        )
        assert 20.0 * math.log10(ratio) < (-30.0 if w == 500.0 else -20.0)


def test_second_harmonic_option_cancels_2w() -> None:
    plant = AxisPlant(0.02, 0.01)
    one = design_tracked_axis(TrackedAxisParams(inertia_kg_m2=0.02, lag_s=0.01), T).lti(500.0)
    two = design_tracked_axis(TrackedAxisParams(inertia_kg_m2=0.02, lag_s=0.01, harmonics=(1, 2)), T).lti(
        500.0
    )
    a1 = harmonic_response(plant, one, 1000.0, 1).rate_amplitude_rad_s
    a2 = harmonic_response(plant, two, 1000.0, 1).rate_amplitude_rad_s
    assert 20.0 * math.log10(a2 / a1) < -40.0
    assert analyse_loop(plant, two, 1, with_margins=False).slowest_decay_per_s >= 1.0


def _tracked(lag_s: float = 0.01, inertia: float = 0.02) -> object:
    return build_tracked(
        (inertia, inertia, 2 * inertia),
        output=OutputMode.ACTUATOR,
        loop_period_s=T,
        limits=ControlLimits(),
        roll_pitch=TrackedAxisParams(inertia_kg_m2=inertia, lag_s=lag_s, delay_samples=1),
        omega0_rad_s=500.0,
    )


def test_runtime_equals_frozen_lti() -> None:
    """Unsaturated, with a fixed rotor speed, the runtime controller is exactly design.lti(ϖ)."""
    ctl = _tracked()
    lti = design_tracked_axis(TrackedAxisParams(inertia_kg_m2=0.02, lag_s=0.01, delay_samples=1), T).lti(
        480.0
    )
    # a first sample at rest (zero state stays zero): the retune to its rotor speed applies from the next on
    ctl.step(AttitudeSample(-T, T, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 480.0))  # type: ignore[attr-defined]
    rng = np.random.default_rng(3)
    xs = np.zeros(lti.a.shape[0])
    for k in range(400):
        e, r = 1e-3 * rng.standard_normal(2)
        cmd = ctl.step(AttitudeSample(k * T, T, (float(e), 0.0, 0.0), (float(r), 0.0, 0.0), 480.0))  # type: ignore[attr-defined]
        m = np.array([e, r])
        ref = float((lti.c @ xs + lti.d @ m)[0])
        xs = lti.a @ xs + lti.b @ m
        assert cmd.torque_nm is not None
        assert_allclose(cmd.torque_nm[0], ref, rtol=1e-7, atol=1e-12)


def test_short_flight_direction_and_tracking() -> None:
    """6 s in simulated time at ϖ = 430 rad/s: tracked ≥ 30 dB below the nominal-centre band-pass's miss."""
    plant = AxisPlant(0.02, 0.01)
    dist = Disturbance(0.1, 0.2, 430.0)
    run = run_axis(plant, _tracked(), dt_s=T, duration_s=6.0, disturbance=dist, delay_samples=1)  # type: ignore[arg-type]
    amp = lockin_amplitude(run.t_s, run.rate_rad_s, 430.0, 3.0, 6.0)
    assert 20.0 * math.log10(amp / (0.1 / 430.0)) < -30.0
    assert abs(np.mean(run.angle_rad[run.t_s > 5.0])) < 1e-3  # the constant 0.2 is rejected (integral action)


def test_bad_input_and_rates_refused() -> None:
    ctl = _tracked()
    with pytest.raises(ValueError, match="rate_rad_s"):
        ctl.step(AttitudeSample(0.0, T, (0.0, 0.0, 0.0), (math.nan, 0.0, 0.0), 500.0))  # type: ignore[attr-defined]
    with pytest.raises(ConfigError, match="output"):
        build_tracked(
            (0.03, 0.03, 0.04),
            output=OutputMode.RATES,
            loop_period_s=T,
            limits=ControlLimits(),
            roll_pitch=TrackedAxisParams(),
            omega0_rad_s=500.0,
        )
    with pytest.raises(ValueError, match="q"):
        bandpass_coefficients(500.0, T, 0.4)


def test_hold_correction_zeroes_the_continuous_fundamental() -> None:
    """Without the correction only the samples of y are zero at ϖ (≈ −47 dB at 500, −37 dB at 650 vs pi);
    with it the continuous body-rate fundamental is zero too (≤ −70 dB between the table's grid points)."""
    plant = AxisPlant(0.02, 0.01)
    pi = asd_reference_controller(
        inertia_kg_m2=0.02, k=(80.0, 18.0), c=(10.0, 1.0), lam=8.0, epsilon_s=1.0, dt_s=T
    )
    base = TrackedAxisParams(
        inertia_kg_m2=0.02, lag_s=0.01, k_state_feedback=(80.0, 18.0), c_output=(10.0, 1.0)
    )
    on = design_tracked_axis(base, T)
    off = design_tracked_axis(replace(base, hold_correction=False), T)
    for w, naive_db in ((500.0, -46.0), (650.0, -36.0), (437.0, -50.0)):
        ref = harmonic_response(plant, pi, w, 1).rate_amplitude_rad_s
        d_off = 20.0 * math.log10(harmonic_response(plant, off.lti(w), w, 1).rate_amplitude_rad_s / ref)
        d_on = 20.0 * math.log10(harmonic_response(plant, on.lti(w), w, 1).rate_amplitude_rad_s / ref)
        assert d_off > naive_db - 2.0
        assert d_on < -70.0


def _band_rms(t: np.ndarray, x: np.ndarray, lo_hz: float, hi_hz: float) -> float:
    spec = np.fft.rfft(x - np.mean(x))
    f = np.fft.rfftfreq(len(x), d=float(t[1] - t[0]))
    spec[(f < lo_hz) | (f > hi_hz)] = 0.0
    return float(np.sqrt(np.mean(np.fft.irfft(spec, n=len(x)) ** 2)))


def test_rotor_speed_ramp_is_followed_without_growth() -> None:
    """ϖ ramps 480 → 500 rad/s over 2 s (10 rad/s per s; telemetry = true speed): the 65-95 Hz body rate while
    it moves is ≈ 22 dB below the original's (against ≤ −60 dB at a steady speed: a moving tone is not a
    steady sinusoid for a band-pass with 80 ms memory), the centre ends on the rotor speed, and reset goes
    back to nominal."""
    plant = AxisPlant(0.02, 0.01)

    def w(t: float) -> float:
        return 480.0 + 10.0 * min(max(t - 1.0, 0.0), 2.0)

    dist = Disturbance(0.1, 0.2, w)
    roll_pitch = TrackedAxisParams(
        inertia_kg_m2=0.02,
        lag_s=0.01,
        delay_samples=1,
        k_state_feedback=(80.0, 18.0),
        c_output=(10.0, 1.0),
    )
    ctl = build_tracked(
        (0.02, 0.02, 0.04),
        output=OutputMode.ACTUATOR,
        loop_period_s=T,
        limits=ControlLimits(),
        roll_pitch=roll_pitch,
        omega0_rad_s=500.0,
    )
    run = run_axis(plant, ctl, dt_s=T, duration_s=3.5, disturbance=dist, delay_samples=1)  # type: ignore[arg-type]
    ref = run_axis(plant, _pi(), dt_s=T, duration_s=3.5, disturbance=dist, delay_samples=1)
    sel = (run.t_s > 1.2) & (run.t_s < 3.0)
    a = _band_rms(run.t_s[sel], run.rate_rad_s[sel], 65.0, 95.0)
    b = _band_rms(ref.t_s[sel], ref.rate_rad_s[sel], 65.0, 95.0)
    assert 20.0 * math.log10(a / b) < -18.0  # measured −22 dB
    assert_allclose(ctl.omega0_rad_s, 500.0, atol=0.2)  # type: ignore[attr-defined]
    ctl.reset()  # type: ignore[attr-defined]
    assert ctl.omega0_rad_s == 500.0  # type: ignore[attr-defined]


def _pi() -> AsdAttitudeController:
    cfg = load_controller_config("configs/vibration.toml")
    return build_controller(
        cfg, kind="pi", output=OutputMode.ACTUATOR, loop_period_s=T, limits=ControlLimits()
    )  # type: ignore[return-value]
