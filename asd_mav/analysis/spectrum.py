"""Spectra of logged signals and the amplitude of sinusoids in them (rotor vibration and its harmonics).

Amplitude estimator (documented, tested against synthetic sines): Welch PSD (Hann window, density scaling,
``detrend='constant'``) integrated over the bins within ``half_width_hz`` of the frequency, minus the local
noise floor (median PSD of the neighbourhood outside that band) times the band width. Density scaling makes
the integral over a peak equal to the sinusoid's mean power ``A²/2`` whatever the window (Parseval; the
equivalent-noise-bandwidth correction is built in) provided the band holds the window's main lobe and the
near side lobes (±4 bins for Hann holds all but ~1e-5 of it), so ``A = sqrt(2 · P)`` is the **peak
amplitude** of the sinusoid, in the signal's unit. The band is ±(4 bins + ``half_width_hz``), widened by
the spread of a wandering rotor speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

#: bins either side of a peak that the amplitude integral always covers
PEAK_HALF_BINS = 4


@dataclass(frozen=True, slots=True)
class Spectrum:
    """One-sided PSD: ``freq_hz`` (Hz) and ``psd`` (unit²/Hz), from ``n_samples`` at ``fs_hz``."""

    freq_hz: np.ndarray
    psd: np.ndarray
    fs_hz: float
    n_samples: int

    @property
    def df_hz(self) -> float:
        return float(self.freq_hz[1] - self.freq_hz[0]) if len(self.freq_hz) > 1 else float("nan")


@dataclass(frozen=True, slots=True)
class UniformSeries:
    """Samples on a uniform grid: start time ``t0_s`` (s since boot), rate ``fs_hz``, values ``x``."""

    t0_s: float
    fs_hz: float
    x: np.ndarray


def uniform(t_ns: np.ndarray, x: np.ndarray, *, resample_tol: float = 0.01) -> UniformSeries:
    """Samples at (simulated) times ``t_ns`` on a uniform grid.

    Repeated or backwards time stamps (a lockstep SITL resends its t = 0 sample while frozen) are dropped;
    the grid step is the median step; when steps deviate from it by more than ``resample_tol`` (relative)
    the signal is linearly interpolated onto the grid, otherwise used as is.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    v = np.asarray(x, dtype=float)
    if len(t) < 2:
        return UniformSeries(float(t[0]) * 1e-9 if len(t) else 0.0, float("nan"), v)
    keep = np.empty(len(t), dtype=bool)
    keep[0] = True
    keep[1:] = t[1:] > np.maximum.accumulate(t)[:-1]
    t, v = t[keep], v[keep]
    finite = np.isfinite(v)
    if not finite.all():
        t, v = t[finite], v[finite]
    if len(t) < 2:
        return UniformSeries(float(t[0]) * 1e-9 if len(t) else 0.0, float("nan"), v)
    dt = np.diff(t)
    step = float(np.median(dt))
    fs = 1e9 / step
    if np.max(np.abs(dt - step)) <= resample_tol * step:
        return UniformSeries(float(t[0]) * 1e-9, fs, v)
    n = int((t[-1] - t[0]) // step) + 1
    grid = t[0] + np.arange(n, dtype=np.int64) * round(step)
    return UniformSeries(float(t[0]) * 1e-9, fs, np.interp(grid, t, v))


def welch_psd(x: np.ndarray, fs_hz: float, *, segment_s: float = 8.0) -> Spectrum:
    """Welch PSD with Hann windows of ``segment_s`` (or the whole signal if shorter), 50 % overlap."""
    x = np.asarray(x, dtype=float)
    nper = int(min(len(x), max(16, round(segment_s * fs_hz))))
    f, p = signal.welch(x, fs=fs_hz, window="hann", nperseg=nper, detrend="constant", scaling="density")
    return Spectrum(f, p, fs_hz, len(x))


def sine_amplitude(
    spec: Spectrum, freq_hz: float, *, half_width_hz: float = 0.0, min_snr: float = 0.0
) -> float:
    """Peak amplitude of a sinusoid at ``freq_hz`` (see the module docstring), NaN if beyond Nyquist; 0.0
    when the line's power in the band is not more than ``min_snr`` times the noise floor's there (no line
    resolved: "≤ floor")."""
    f, p = spec.freq_hz, spec.psd
    df = spec.df_hz
    if not np.isfinite(freq_hz) or freq_hz <= 0 or freq_hz >= f[-1] - df or len(f) < 3:
        return float("nan")
    hw = PEAK_HALF_BINS * df + max(half_width_hz, 0.0)
    band = np.abs(f - freq_hz) <= hw
    near = (np.abs(f - freq_hz) <= 6 * hw + 10 * df) & ~band
    floor = float(np.median(p[near])) if near.any() else 0.0
    noise = floor * float(np.count_nonzero(band)) * df
    power = float(np.sum(p[band]) * df) - noise
    if power <= min_snr * noise:
        return 0.0
    return float(np.sqrt(2.0 * power))


def harmonic_amplitudes(
    spec: Spectrum, freq_hz: float, *, n_harmonics: int = 3, half_width_hz: float = 0.0, min_snr: float = 0.0
) -> list[float]:
    """Amplitudes at ``k · freq_hz`` for k = 1..n_harmonics (NaN where above Nyquist, 0.0 ≤ floor)."""
    return [
        sine_amplitude(spec, k * freq_hz, half_width_hz=k * half_width_hz, min_snr=min_snr)
        for k in range(1, n_harmonics + 1)
    ]


def attenuation_db(amplitude: float, reference_amplitude: float) -> float:
    """``20 log10(reference / amplitude)``: positive when ``amplitude`` is smaller than the reference."""
    if not (amplitude > 0 and reference_amplitude > 0):
        return float("nan")
    return float(20.0 * np.log10(reference_amplitude / amplitude))


def db(amplitude: float, reference: float) -> float:
    """``20 log10(amplitude / reference)`` (negative: ``amplitude`` is smaller): −inf for an amplitude of 0,
    NaN when the reference is not > 0 or either is not a finite number ≥ 0."""
    if not (math.isfinite(amplitude) and math.isfinite(reference) and amplitude >= 0.0 and reference > 0.0):
        return math.nan
    if amplitude == 0.0:
        return -math.inf
    return 20.0 * math.log10(amplitude / reference)
