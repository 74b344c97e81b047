"""Spectral estimates against synthetic signals of known amplitude, and attenuation between two real logs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from asd_mav.analysis import analyze, analyze_session, load_session
from asd_mav.analysis.spectrum import attenuation_db, harmonic_amplitudes, sine_amplitude, uniform, welch_psd
from asd_mav.testing.synthetic import SyntheticFlight, write_synthetic_session


@pytest.mark.parametrize(
    ("freq_hz", "amplitude", "fs_hz", "duration_s"),
    [
        (500 / (2 * math.pi), 0.002, 500.0, 20.0),  # the paper's ϖ = 500 rad/s, off any bin
        (80.0, 1.5, 1000.0, 12.0),  # on a bin
        (33.37, 0.3, 250.0, 30.0),
        (201.3, 0.01, 1000.0, 9.0),  # short log: a single Welch segment
    ],
)
def test_sine_amplitude_recovers_known_sine_within_1pct(
    freq_hz: float, amplitude: float, fs_hz: float, duration_s: float
) -> None:
    rng = np.random.default_rng(7)
    t = np.arange(int(duration_s * fs_hz)) / fs_hz
    x = (
        amplitude * np.sin(2 * np.pi * freq_hz * t + 0.7)
        + 0.5
        + 0.02 * amplitude * rng.standard_normal(len(t))
    )
    spec = welch_psd(x, fs_hz)
    np.testing.assert_allclose(sine_amplitude(spec, freq_hz), amplitude, rtol=0.01)
    # a rotor frequency known only to within a few tenths of a bin still gives the amplitude
    np.testing.assert_allclose(sine_amplitude(spec, freq_hz + 0.3 * spec.df_hz), amplitude, rtol=0.01)


def test_harmonics_and_a_wandering_frequency() -> None:
    fs, f0 = 1000.0, 79.6
    t = np.arange(int(40 * fs)) / fs
    f_inst = f0 + 0.4 * np.sin(2 * np.pi * 0.05 * t)  # rotor speed wanders ±0.4 Hz
    phase = 2 * np.pi * np.cumsum(f_inst) / fs
    x = 0.01 * np.sin(phase) + 0.004 * np.sin(2 * phase + 1.0) + 0.001 * np.sin(3 * phase)
    spec = welch_psd(x, fs)
    amps = harmonic_amplitudes(spec, f0, n_harmonics=4, half_width_hz=0.5)
    np.testing.assert_allclose(amps[:3], [0.01, 0.004, 0.001], rtol=0.01)
    assert amps[3] < 1e-4  # nothing at the 4th harmonic
    assert math.isnan(sine_amplitude(spec, 600.0))  # above Nyquist


def test_uniform_drops_repeated_stamps_and_interpolates_jitter() -> None:
    t = np.array([0, 0, 0, 2, 4, 6, 9, 10, 12], dtype=np.int64) * 1_000_000  # lockstep resends t = 0
    s = uniform(t, t * 1e-9)
    np.testing.assert_allclose(s.fs_hz, 500.0, rtol=1e-12)
    np.testing.assert_allclose(s.x, np.arange(7) * 0.002, atol=1e-15)
    assert s.t0_s == 0.0


def test_attenuation_db_definition() -> None:
    np.testing.assert_allclose(attenuation_db(0.1, 1.0), 20.0, atol=1e-12)
    np.testing.assert_allclose(attenuation_db(2.0, 1.0), -6.0206, atol=1e-4)
    assert math.isnan(attenuation_db(0.0, 1.0))


@pytest.fixture(scope="module")
def two_logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("att")
    loud = SyntheticFlight(duration_s=6.0, vibration_rad=(0.004, 0.002, 0.0), seed=3)
    quiet = SyntheticFlight(duration_s=6.0, vibration_rad=(0.0004, 0.0005, 0.0), seed=4)
    return (
        write_synthetic_session(d / "quiet.mcap", quiet, real_mavlink=False),
        write_synthetic_session(d / "loud.mcap", loud, real_mavlink=False),
    )


def test_attenuation_between_two_synthetic_logs_exact_to_0p1_db(two_logs: tuple[Path, Path]) -> None:
    quiet, loud = two_logs
    report = analyze_session(quiet, compare=loud)
    assert report.attenuation_db is not None
    np.testing.assert_allclose(report.attenuation_db["roll"], 20 * math.log10(0.004 / 0.0004), atol=0.1)
    np.testing.assert_allclose(report.attenuation_db["pitch"], 20 * math.log10(0.002 / 0.0005), atol=0.1)
    np.testing.assert_allclose(report.attenuation_db["roll_rate"], 20.0, atol=0.1)
    np.testing.assert_allclose(report.attenuation_db["pitch_rate"], 20 * math.log10(4.0), atol=0.1)
    assert report.extra["attenuation_source"] == "measured"
    # and the absolute amplitudes read back through writer + reader within 1 %
    np.testing.assert_allclose(report.vibration_amplitude["roll_deg"], math.degrees(0.0004), rtol=0.01)
    np.testing.assert_allclose(
        report.vibration_amplitude["roll_rate_deg_s"], math.degrees(0.0004 * 500), rtol=0.01
    )
    assert report.rotor_freq_hz is not None
    np.testing.assert_allclose(report.rotor_freq_hz, 4775 / 60, rtol=1e-12)  # from ESC rpm (integer rpm)
    # the reverse comparison is the negative
    back = analyze(load_session(loud), compare=load_session(quiet))
    assert back.attenuation_db is not None
    np.testing.assert_allclose(back.attenuation_db["roll"], -report.attenuation_db["roll"], atol=1e-9)
