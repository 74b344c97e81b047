"""The harmonic supervisor's comparison on its own, on synthetic energies (asd_mav.control.supervisor): a
probe whose off energy shows the harm measured on before it keeps the branch out; a suspicion the off energy
does not confirm brings it back on to check; setpoints held too often fade it out at once, and it comes back
when holds are rare again."""

from __future__ import annotations

from asd_mav.control.supervisor import (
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
    HarmonicSupervisor,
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
