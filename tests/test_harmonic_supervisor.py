"""The harmonic supervisor's comparison on its own, on synthetic energies (asd_mav.control.supervisor): a
probe whose off energy shows the harm measured on before it keeps the branch out; a suspicion the off energy
does not confirm brings it back on to check; setpoints held too often fade it out at once, and it comes back
when holds are rare again; the second comparison, in the sharp band against the sensor noise, keeps out a
branch that adds model error there and brings back one that does not."""

from __future__ import annotations

import math

import pytest

from asd_mav.control.supervisor import (
    BAND_HARM,
    BAND_HI_HZ,
    BAND_LO_HZ,
    BAND_ON_FILTER_S,
    CHECK_S,
    FADE_S,
    HARM_HOLD_S,
    HOLD_S,
    HOLDS_OFF,
    HOLDS_ON,
    LOW_BAND_HARM,
    REASON_BACK,
    REASON_HOLDS,
    REASON_LOW_BAND,
    REASON_OK,
    REASON_PROBE,
    REASON_PROBE_NOISE,
    SUSPECT_NOISE,
    WARMUP_S,
    HarmonicSupervisor,
    ModelErrorBand,
)

T = 0.002
DIST = 0.01  # the disturbance tone at ϖ (rad/s): well above the minimum, 100× its side band
LOW_ON = 0.08  # the low band with the branch on: 64× the tone's energy, above the suspicion (15×)


def _fly(low_off: float, seconds: float) -> tuple[list[int], list[float]]:
    """Steady flight, the body's low band ``LOW_ON`` while the branch is on and ``low_off`` while it is off;
    the reason and gain at every sample."""
    sup = HarmonicSupervisor()
    reasons, gains = [], []
    for _ in range(round(seconds / T)):
        low = LOW_ON if sup.gain > 0.5 else low_off
        sup.update(T, DIST, 0.1 * DIST, 0.1 * DIST, low, 0.1, None)
        reasons.append(sup.reason)
        gains.append(sup.gain)
    return reasons, gains


def _changes(reasons: list[int]) -> list[tuple[int, float]]:
    out = [(reasons[0], 0.0)]
    for k, r in enumerate(reasons):
        if r != out[-1][0]:
            out.append((r, k * T))
    return out


def test_a_probe_whose_off_energy_shows_the_harm_keeps_the_branch_out_without_flying_it_again() -> None:
    low_off = LOW_ON / 4.0  # on/off energy 16 > LOW_BAND_HARM
    assert (LOW_ON / low_off) ** 2 > LOW_BAND_HARM
    reasons, gains = _fly(low_off, 6.0 + HARM_HOLD_S)
    seq = _changes(reasons)
    assert [r for r, _ in seq[:4]] == [REASON_OK, REASON_PROBE, REASON_LOW_BAND, REASON_BACK]
    probe_s, harm_s, back_s = seq[1][1], seq[2][1], seq[3][1]
    assert harm_s - probe_s >= HOLD_S  # judged at the end of the hold, not before
    assert back_s - harm_s >= HARM_HOLD_S - T  # on again to check only after the harm's hold
    off = gains[round(probe_s / T) + round(0.6 / T) : round(back_s / T)]
    assert max(off) == 0.0  # never on in between


def test_a_suspicion_the_off_energy_does_not_confirm_brings_the_branch_back_to_check() -> None:
    low_off = LOW_ON / 1.2  # on/off energy 1.44 < LOW_BAND_HARM: the low band is not the branch's doing
    reasons, gains = _fly(low_off, 8.0)
    seq = [r for r, _ in _changes(reasons)]
    assert seq[:3] == [REASON_OK, REASON_PROBE, REASON_BACK]
    assert REASON_LOW_BAND not in seq
    assert gains[-1] == 1.0


def _held(shares: list[tuple[float, float]]) -> tuple[list[int], list[float]]:
    """Steady flight with a cancellation that works (the low band small), the vehicle's held share
    ``share`` for ``seconds``, stretch after stretch; the reason and gain at every sample."""
    sup = HarmonicSupervisor()
    reasons, gains = [], []
    for share, seconds in shares:
        for _ in range(round(seconds / T)):
            sup.update(T, DIST, 0.1 * DIST, 0.1 * DIST, 0.1 * DIST, 0.1, None, held_share=share)
            reasons.append(sup.reason)
            gains.append(sup.gain)
    return reasons, gains


def test_setpoints_held_too_often_fade_the_branch_out_at_once_and_rare_holds_bring_it_back() -> None:
    # in take-off's first second (before the warm-up) the holds start: out at once, by a fade
    reasons, gains = _held(
        [(0.0, 0.3), (1.5 * HOLDS_OFF, 3.0), (0.75 * HOLDS_OFF, 4.0), (0.5 * HOLDS_ON, 8.0)]
    )
    seq = _changes(reasons)
    assert [r for r, _ in seq] == [REASON_OK, REASON_HOLDS, REASON_BACK]
    out_s, back_s = seq[1][1], seq[2][1]
    assert out_s == 0.3  # the first sample held too often
    k = round(out_s / T)
    assert 0.0 < gains[k + round(0.5 * FADE_S / T)] < 1.0  # faded, no jump
    assert max(gains[k + round(FADE_S / T) + 1 : round(back_s / T)]) == 0.0
    # between ON and OFF is not rare enough to come back: back only in the rare stretch, after a hold
    assert back_s >= 7.3 + HOLD_S - T
    assert gains[-1] == 1.0


def test_holds_at_the_share_the_hold_return_keeps_leave_the_branch_on() -> None:
    reasons, gains = _held([(HOLDS_OFF, 6.0)])
    assert set(reasons) == {REASON_OK}
    assert min(gains) == 1.0


NOISE = 0.02  # the side monitor's output (rad/s): broadband sensor noise, a fifth of the tone at ϖ
W = 500.0  # ϖ (rad/s)


def _fly_band(band_on: float, band_off: float, seconds: float) -> tuple[list[int], list[float]]:
    """Steady flight: the first comparison's low band small and the same on and off, the sharp band
    ``band_on`` while the branch is on and ``band_off`` while it is off; the reason and gain each sample."""
    sup = HarmonicSupervisor()
    reasons, gains = [], []
    for _ in range(round(seconds / T)):
        band = band_on if sup.gain > 0.5 else band_off
        sup.update(T, 5.0 * NOISE, 0.1 * DIST, NOISE, 0.1 * DIST, 0.1, None, band=band, omega_rad_s=W)
        reasons.append(sup.reason)
        gains.append(sup.gain)
    return reasons, gains


def _band_for(ratio: float) -> float:
    """The sharp band's output whose energy × ϖ over the side monitor's is ``ratio``."""
    return NOISE * math.sqrt(ratio / W)


def test_a_sharp_band_model_error_the_branch_adds_is_found_against_the_noise_and_kept_out() -> None:
    # on: 2.5× the suspicion; off: a sixteenth of that (the loop without the branch holds the noise)
    reasons, gains = _fly_band(_band_for(2.5 * SUSPECT_NOISE), _band_for(2.5 * SUSPECT_NOISE / 16.0), 12.0)
    seq = _changes(reasons)
    assert [r for r, _ in seq] == [REASON_OK, REASON_PROBE_NOISE, REASON_LOW_BAND]
    probe_s, harm_s = seq[1][1], seq[2][1]
    assert harm_s - probe_s >= HOLD_S  # the hold off measured whole, against the energy on before it
    assert max(gains[round((probe_s + FADE_S) / T) + 1 :]) == 0.0  # out, not flown again to see


def test_a_sharp_band_harm_the_energy_before_does_not_show_is_judged_by_flying_the_branch_again() -> None:
    # on/off energy 1.1 × BAND_HARM: at the probe (3 s in) the energy on's 2 s average has reached 78 % of
    # it, below the bar; the check's mean on is the whole of it
    ratio = 1.1 * BAND_HARM
    reasons, gains = _fly_band(_band_for(2.5 * SUSPECT_NOISE), _band_for(2.5 * SUSPECT_NOISE / ratio), 14.0)
    seq = _changes(reasons)
    assert [r for r, _ in seq] == [REASON_OK, REASON_PROBE_NOISE, REASON_BACK, REASON_LOW_BAND]
    probe_s, back_s, harm_s = seq[1][1], seq[2][1], seq[3][1]
    assert probe_s >= WARMUP_S + BAND_ON_FILTER_S  # the energy on is steady flight's, not the take-off's
    assert back_s - probe_s >= HOLD_S
    assert harm_s - back_s >= FADE_S + CHECK_S  # the mean over a settled check on against the hold's off
    assert max(gains[round((harm_s + FADE_S) / T) + 1 :]) == 0.0  # then out for the harm's hold


def test_a_sharp_band_model_error_that_is_not_the_branchs_brings_it_back_and_raises_the_suspicion() -> None:
    # payload or inertia: the band is as large off as on, and suspicious (2.5× the threshold) throughout
    b = _band_for(2.5 * SUSPECT_NOISE)
    reasons, gains = _fly_band(b, b, 20.0)
    seq = [r for r, _ in _changes(reasons)]
    assert seq == [REASON_OK, REASON_PROBE_NOISE, REASON_BACK]  # one probe, then on for good
    assert gains[-1] == 1.0
    assert REASON_LOW_BAND not in seq


def test_no_rotor_speed_no_sharp_band_comparison() -> None:
    sup = HarmonicSupervisor()
    b = _band_for(100.0 * SUSPECT_NOISE)
    for _ in range(round(8.0 / T)):
        sup.update(T, 5.0 * NOISE, 0.1 * DIST, NOISE, 0.1 * DIST, 0.1, None, band=b, omega_rad_s=0.0)
        assert sup.reason == REASON_OK and sup.gain == 1.0


def _prewarped_gain(f_hz: float, period_s: float) -> float:
    """|H| of the second-order Butterworth band-pass BAND_LO_HZ–BAND_HI_HZ by the bilinear transform with
    prewarped edges: the analog prototype at Ω = tan(π f T)."""
    om = math.tan(math.pi * f_hz * period_s)
    lo, hi = (math.tan(math.pi * f * period_s) for f in (BAND_LO_HZ, BAND_HI_HZ))
    x = (om * om - lo * hi) / (om * (hi - lo))
    return 1.0 / math.sqrt(1.0 + x**4)


def test_the_sharp_band_is_the_butterworth_band_pass_and_leaves_the_rotor_tone_out() -> None:
    for f_hz in (1.0, BAND_LO_HZ, math.sqrt(BAND_LO_HZ * BAND_HI_HZ), BAND_HI_HZ, 55.7, 79.6, 103.5):
        band = ModelErrorBand(T)
        n = round(4.0 / T)  # 4 s: the transient of the lowest pole (3 Hz) is gone
        y = [band.step(math.sin(2.0 * math.pi * f_hz * k * T)) for k in range(n)]
        tail = y[n // 2 :]
        amp = math.sqrt(2.0 * sum(v * v for v in tail) / len(tail))
        assert amp == pytest.approx(_prewarped_gain(f_hz, T), rel=0.01, abs=1e-4), f_hz
    # 350–650 rad/s (55.7–103.5 Hz): the tone is ≥ 17 dB down (the first comparison's band passes ≈ 0.45)
    assert _prewarped_gain(55.7, T) < 0.15 and _prewarped_gain(79.6, T) < 0.07
