"""Timing-aware cancellation: the phase advance for a measured delay (sampled analysis and runtime), the
validation of ``delay_s``, and the supervisor that fades the band-pass branch out when it does harm.

In-process (``asd_mav.reproduce.axis_sim``): the vibration paper's roll axis (J = 0.02, t_p = 0.01, T = 2 ms),
``tracked`` of ``configs/vibration.toml`` designed for no delay beyond the hold (as the lockstep SITL), on a
plant that applies each command one period later (an unmodelled delay), or 0 or 1 periods later at random (a
jittery link). The disturbance is 2 rad/s² at ϖ plus 0.2 rad/s² (a tone well above the supervisor's floor).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from asd_mav.control.factory import axis_lti
from asd_mav.control.supervisor import FADE_S, HOLD_S, REASON_RUNAWAY, REASONS, WARMUP_S
from asd_mav.control.tracked import TrackedAttitudeController, _Axis, tracked_axis_params
from asd_mav.control.types import MAX_DELAY_S, AttitudeCommand, AttitudeSample, periods_to_step
from asd_mav.design.config import load_controller_config
from asd_mav.design.sampled import analyse_loop, harmonic_response
from asd_mav.design.tracked import design_tracked_axis
from asd_mav.reproduce.axis_sim import Disturbance, lockin_amplitude, run_axis
from asd_mav.reproduce.vibration import VibrationSetup, controller_for

T = 0.002
VIB = load_controller_config("configs/vibration.toml")
SETUP = replace(VibrationSetup(), delay_samples=0)  # the design assumes no delay beyond the hold
AMPLITUDE = 2.0
#: the roll design of configs/vibration.toml (what the companion flies) and of the in-process setup
VIB_DESIGN = design_tracked_axis(tracked_axis_params(VIB), T)
SETUP_DESIGN = design_tracked_axis(SETUP.tracked_params(), T)


class Recorder:
    """An AttitudeController that records every command of the one it wraps."""

    def __init__(self, ctl: TrackedAttitudeController) -> None:
        self.ctl = ctl
        self.commands: list[AttitudeCommand] = []

    def adapt(self) -> None:
        self.ctl.adapt()

    def reset(self) -> None:
        self.ctl.reset()

    def step(self, sample: AttitudeSample) -> AttitudeCommand:
        cmd = self.ctl.step(sample)
        self.commands.append(cmd)
        return cmd

    def series(self, key: str) -> np.ndarray:
        return np.array([c.internals[key] for c in self.commands])


def _fly(
    kind: str, omega: float, delay: int | Callable[[int], int], report: bool, duration_s: float = 12.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, Recorder | None]:
    ctl = controller_for(kind, SETUP)
    rec = Recorder(ctl) if isinstance(ctl, TrackedAttitudeController) else None
    run = run_axis(
        SETUP.plant,
        rec if rec is not None else ctl,
        dt_s=T,
        duration_s=duration_s,
        disturbance=Disturbance(AMPLITUDE, 0.2, omega),
        delay_samples=delay,
        report_delay=report,
    )
    return run.t_s, run.angle_rad, run.rate_rad_s, rec


def _jitter(seed: int, periods: int = 1) -> Callable[[int], int]:
    """0 or ``periods`` periods of delay at random, per command."""
    d = np.random.default_rng(seed).integers(0, 2, size=200_000) * periods
    return lambda k: int(d[k])


def _rms(t: np.ndarray, x: np.ndarray, t0: float, t1: float) -> float:
    sel = (t >= t0) & (t < t1)
    return float(np.std(x[sel]))


@pytest.mark.parametrize(
    ("name", "good", "bad", "flown"),
    [
        ("delay_s", (None, 0.003), (math.nan, math.inf, -1e-4, MAX_DELAY_S + 0.01), 0.001),
        ("held_share", (0.0, 1.0), (math.nan, math.inf, -0.01, 1.5), 0.0),
    ],
)
def test_the_timing_fields_are_validated_naming_the_field(
    name: str, good: tuple[float | None, ...], bad: tuple[float, ...], flown: float
) -> None:
    def sample(v: float | None) -> AttitudeSample:
        base = AttitudeSample(0.0, T, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 500.0)
        return replace(base, **{name: v})

    for v in good:
        assert periods_to_step(sample(v), T) == 1
    for v in bad:
        with pytest.raises(ValueError, match=rf"^{name}: must be finite and within"):
            periods_to_step(sample(v), T)
    ctl, clean = controller_for("tracked", SETUP), controller_for("tracked", SETUP)
    ctl.step(sample(flown))
    clean.step(sample(flown))
    with pytest.raises(ValueError, match=name):
        ctl.step(sample(math.nan))
    # the refused sample changed nothing: the next commands are those of a controller that never saw it
    for _ in range(3):
        got, want = ctl.step(sample(flown)), clean.step(sample(flown))
        assert got == want
    if name == "delay_s":
        assert got.internals["delay_est_s"] == 0.001


def test_the_advance_restores_the_margin_of_an_unmodelled_delay() -> None:
    """One period of delay the design does not have: at 650 rad/s the sampled loop is unstable (modulus margin
    0.01); advancing the branch by ϖT restores it (0.79, above the matched design's 0.63) and the line."""
    plant = SETUP.plant
    matched, late, advanced = [], [], []
    for w in (350.0, 500.0, 650.0):
        lti = axis_lti(VIB, "tracked", T, w)
        lead = VIB_DESIGN.lti(w, advance_s=T)
        matched.append(analyse_loop(plant, lti, 0, focus_rad_s=(w,)))
        late.append(analyse_loop(plant, lti, 1, focus_rad_s=(w,)))
        advanced.append(analyse_loop(plant, lead, 1, focus_rad_s=(w,)))
        pi = harmonic_response(plant, axis_lti(VIB, "pi", T, w), w, 1).rate_amplitude_rad_s
        line = harmonic_response(plant, lead, w, 1).rate_amplitude_rad_s
        assert 20.0 * math.log10(line / pi) < -40.0
    assert not late[2].stable and late[2].margins.modulus_margin < 0.05
    for m, a in zip(matched, advanced, strict=True):
        assert a.stable and a.slowest_decay_per_s > 1.9
        assert a.margins.modulus_margin >= m.margins.modulus_margin - 0.05
    assert min(a.margins.modulus_margin for a in advanced) > 0.6


def test_runtime_with_a_measured_delay_is_the_advanced_lti() -> None:
    """Told a constant delay of one period, the runtime controller is exactly ``lti(ϖ, advance_s=T)``."""
    ctl = controller_for("tracked", SETUP)
    lti = SETUP_DESIGN.lti(480.0, advance_s=T)
    # a first sample at rest (zero state stays zero): its rotor speed and delay retune and lead the next ones
    ctl.step(AttitudeSample(-T, T, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 480.0, delay_s=T))
    rng = np.random.default_rng(5)
    xs = np.zeros(lti.a.shape[0])
    for k in range(400):
        e, r = 1e-3 * rng.standard_normal(2)
        s = AttitudeSample(k * T, T, (float(e), 0.0, 0.0), (float(r), 0.0, 0.0), 480.0, delay_s=T)
        cmd = ctl.step(s)
        m = np.array([e, r])
        ref = float((lti.c @ xs + lti.d @ m)[0])
        xs = lti.a @ xs + lti.b @ m
        assert cmd.torque_nm is not None
        assert_allclose(cmd.torque_nm[0], ref, rtol=1e-7, atol=1e-12)
    assert cmd.internals["advance_s"] == pytest.approx(T)


def test_a_measured_delay_is_advanced_away_in_flight() -> None:
    """The plant applies every command one period late: told so, tracked is ≥ 20 dB deeper than without."""
    t, _, p_pi, _ = _fly("pi", 650.0, 1, report=False)
    _, _, p_blind, _ = _fly("tracked", 650.0, 1, report=False)
    _, _, p_told, rec = _fly("tracked", 650.0, 1, report=True)
    ref = lockin_amplitude(t, p_pi, 650.0, 7.0, 12.0)
    blind = 20.0 * math.log10(lockin_amplitude(t, p_blind, 650.0, 7.0, 12.0) / ref)
    told = 20.0 * math.log10(lockin_amplitude(t, p_told, 650.0, 7.0, 12.0) / ref)
    assert told < -55.0 and told < blind - 20.0  # measured: −62 dB told, −36 dB blind
    assert rec is not None and np.all(rec.series("harmonic_gain") == 1.0)


@pytest.mark.parametrize("design", [VIB_DESIGN, SETUP_DESIGN], ids=["pair", "single"])
def test_a_samples_own_deviation_rotates_the_sent_tone_as_a_lead_solved_for_it(design: object) -> None:
    """Two axes fed the same body-rate tone at the centre: one sends with (α, β) re-solved for a lead of
    0.4 ms, the other with no lead and each sample's deviation of 0.4 ms (the rotation by ω·0.4 ms). Once
    the band-passes have settled the torques agree within 1 % of the branch's amplitude (the pair's two
    centres are ±0.75 rad/s off the tone), and a deviation of 0 is the unrotated command bit for bit."""
    w, dev = 500.0, 4e-4
    led, rotated, plain = (_Axis(design, 1e6, w) for _ in range(3))  # type: ignore[arg-type]
    led.lead(led.lead_gains(w, dev))
    a, b, c = [], [], []
    for k in range(3000):
        r = 0.05 * math.sin(w * k * T + 0.3)
        a.append(led.step(0.0, r, 1.0)[0])
        b.append(rotated.step(0.0, r, 1.0, dev)[0])
        c.append(plain.step(0.0, r, 1.0, 0.0)[0])
        assert led.xm == rotated.xm  # the model sees the unled command in both
    a_, b_ = np.array(a[2000:]), np.array(b[2000:])
    amp = float(np.max(np.abs(a_)))
    assert amp > 0.01 and float(np.max(np.abs(a_ - b_))) < 0.01 * amp
    ref = _Axis(design, 1e6, w)  # type: ignore[arg-type]
    assert c == [ref.step(0.0, 0.05 * math.sin(w * k * T + 0.3), 1.0)[0] for k in range(3000)]
    shifted = np.array(c[2000:])
    assert float(np.max(np.abs(shifted - b_))) > 0.1 * amp  # (the rotation is not nothing)


def test_a_command_retimed_for_a_late_release_is_the_one_its_delay_would_have_made() -> None:
    """Two controllers fed the same samples (delay 1 ms measured); at the last one, the twin is told 1.3 ms.
    ``retime(0.3 ms)`` of the first gives the twin's command (to rounding) and changes nothing: its next
    command is that of a third that never retimed. No retime without a measured delay, or for a lateness
    beyond ``DEVIATION_MAX_S``."""
    ctls = [controller_for("tracked", SETUP) for _ in range(3)]
    rng = np.random.default_rng(8)
    w = 500.0
    for k in range(300):  # within WARMUP_S: the supervisor has judged nothing yet
        e = 1e-4 * math.sin(w * k * T) + 1e-5 * float(rng.standard_normal())
        r = 2e-3 * math.cos(w * k * T)
        told = [0.0013 if k == 299 and i == 1 else 0.001 for i in range(3)]
        samples = [AttitudeSample(k * T, T, (e, 0.0, 0.0), (r, 0.0, 0.0), w, d) for d in told]
        cmds = [c.step(x) for c, x in zip(ctls, samples, strict=True)]
    again = ctls[0].retime(3e-4)
    assert again is not None and again.saturated == cmds[1].saturated
    assert again.torque_nm == pytest.approx(cmds[1].torque_nm, rel=1e-12, abs=1e-15)
    assert again.torque_nm != cmds[0].torque_nm
    nxt = AttitudeSample(300 * T, T, (1e-4, 0.0, 0.0), (0.0, 0.0, 0.0), w, 0.001)
    assert ctls[0].step(nxt) == ctls[2].step(nxt)
    assert ctls[0].retime(0.0025) is None  # beyond DEVIATION_MAX_S: a stall, not a lateness to correct
    blind = controller_for("tracked", SETUP)
    blind.step(AttitudeSample(0.0, T, (1e-3, 0.0, 0.0), (0.0, 0.0, 0.0), w, None))
    assert blind.retime(3e-4) is None


def test_a_stalled_samples_command_goes_without_the_branch() -> None:
    """A sample measured 5 ms later than the smoothed delay (a vehicle that stalled): its command is the one
    with the band-pass branch at gain 0 (bit for bit), not a tone of unknown phase, and the supervisor's
    gain is untouched."""
    ctls = [controller_for("tracked", SETUP) for _ in range(3)]
    w = 500.0

    def sample(k: int, d: float) -> AttitudeSample:
        return AttitudeSample(
            k * T, T, (1e-4 * math.sin(w * k * T), 0.0, 0.0), (2e-3 * math.cos(w * k * T), 0.0, 0.0), w, d
        )

    for k in range(300):  # within WARMUP_S: the supervisor has judged nothing yet
        for c in ctls:
            c.step(sample(k, 0.001))
    assert isinstance(ctls[2], TrackedAttitudeController)
    ctls[2]._supervisor.gain = 0.0  # the same controller with its branch faded out
    stalled, on_time, faded = (
        ctls[0].step(sample(300, 0.006)),
        ctls[1].step(sample(300, 0.001)),
        ctls[2].step(sample(300, 0.001)),
    )
    assert stalled.torque_nm == faded.torque_nm != on_time.torque_nm
    assert stalled.internals["harmonic_gain"] == 1.0


def test_without_delay_and_with_exact_timing_nothing_changes() -> None:
    """Lockstep timing, no delay measured: the gain is exactly 1 and nothing is advanced at any sample."""
    _, _, _, rec = _fly("tracked", 500.0, 0, report=False, duration_s=8.0)
    assert rec is not None
    assert np.all(rec.series("harmonic_gain") == 1.0)
    assert np.all(rec.series("advance_s") == 0.0)
    assert np.all(rec.series("harmonic_reason") == 0.0)


def test_a_measured_timing_spread_fades_the_branch_out_smoothly_and_back() -> None:
    """0 or 3 periods of delay at random (measured) for 8 s, then a steady delay: each command's deviation
    from the mean (±3 ms) is more than the per-sample rotation corrects (``DEVIATION_MAX_S``), so the branch
    fades out with the timing reason (no jump: at most the raised cosine's steepest step per sample),
    tracked's tilt is pi's within 10 %, and after the hold the branch comes back."""
    jit = _jitter(2, 3)

    def delay(k: int) -> int:
        return jit(k) if k * T < 8.0 else 1

    t, ang_pi, _, _ = _fly("pi", 500.0, delay, report=True, duration_s=20.0)
    _, ang, _, rec = _fly("tracked", 500.0, delay, report=True, duration_s=20.0)
    assert rec is not None
    g = rec.series("harmonic_gain")
    reason = rec.series("harmonic_reason")
    assert REASONS[1].startswith("off: timing spread")
    assert np.any(reason == 1.0)
    assert np.max(np.abs(np.diff(g))) <= 0.5 * math.pi * T / FADE_S + 1e-12
    tc = np.arange(len(g)) * T  # command times
    off = (tc >= 4.0) & (tc < 8.0)
    assert np.all(g[off] == 0.0)
    assert _rms(t, ang, 4.0, 8.0) <= 1.1 * _rms(t, ang_pi, 4.0, 8.0)
    back = np.nonzero((reason == 3.0) & (tc >= 8.0))[0]
    assert len(back) and tc[back[0]] >= 8.0 + HOLD_S - 0.5
    assert g[-1] == 1.0


def test_an_unmeasured_jitter_is_found_by_comparison_and_faded_out() -> None:
    """The same jitter, not measured (delay_s None): the supervisor compares the low-band model error with the
    branch on and off, finds it adds more than the loop holds without, and keeps it off most of the time (on
    again only to measure, at doubling intervals). Off for 2 s or more, tracked's tilt is within 1.5× pi's
    (measured 1.2×: its low-pass loop is not pi's; with the branch on ≈ 80×, this plant has no sensor noise,
    so pi's tilt is tiny)."""
    _, ang_pi, _, _ = _fly("pi", 650.0, _jitter(3), report=False, duration_s=24.0)
    _, ang, _, rec = _fly("tracked", 650.0, _jitter(3), report=False, duration_s=24.0)
    assert rec is not None
    g = rec.series("harmonic_gain")
    reason = rec.series("harmonic_reason")
    assert np.any(reason == 5.0)
    late = np.arange(len(g)) * T >= 14.0
    assert np.mean(g[late] == 0.0) > 0.8
    # command k holds over run samples 2k, 2k + 1; a window of commands off for the 2 s before them
    off_k = [k for k in range(1000, len(g)) if not np.any(g[k - 1000 : k + 1])]
    assert len(off_k) > 4000
    sel = np.repeat(np.isin(np.arange(len(g)), off_k), 2)
    assert np.std(ang[sel]) <= 1.5 * np.std(ang_pi[sel])


def test_a_loop_running_away_is_faded_out_at_once() -> None:
    """Two periods of delay the design does not have (unmeasured): the branch's loop grows at ≈ 12 /s
    (sampled analysis); the supervisor takes the branch out with the runaway reason within 1 s and the flight
    ends with the branch off and the tone back at pi's level (bounded: no divergence)."""
    t, _, p_pi, _ = _fly("pi", 500.0, 2, report=False, duration_s=10.0)
    _, _, p, rec = _fly("tracked", 500.0, 2, report=False, duration_s=10.0)
    assert rec is not None
    reason = rec.series("harmonic_reason")
    first = int(np.argmax(reason == 6.0))
    assert reason[first] == 6.0 and first * T < 2.0
    assert rec.series("harmonic_gain")[-1] == 0.0
    ref = lockin_amplitude(t, p_pi, 500.0, 6.0, 10.0)
    assert lockin_amplitude(t, p, 500.0, 6.0, 10.0) < 1.5 * ref


def test_a_fast_runaway_in_the_first_second_is_cut_on_the_sample_it_is_found() -> None:
    """Three periods of delay the design does not have, unmeasured (a jittery link before TIMESYNC has an
    estimate: ϖδ ≈ 3.9 rad at 650 rad/s): the branch's loop runs away within the supervisor's warm-up. It is
    cut then, not after the warm-up, and at once — the gain is 0.0 from the sample after the one whose
    reason turns to the runaway, no fade — and the attitude stays bounded with the tone back near pi's
    level."""
    t, a_pi, p_pi, _ = _fly("pi", 650.0, 3, report=False, duration_s=6.0)
    _, a, p, rec = _fly("tracked", 650.0, 3, report=False, duration_s=6.0)
    assert rec is not None
    reason = rec.series("harmonic_reason")
    first = int(np.argmax(reason == REASON_RUNAWAY))
    assert reason[first] == REASON_RUNAWAY and first * T < 0.5 * WARMUP_S  # (found at 0.23 s)
    gain = rec.series("harmonic_gain")
    assert gain[first] == 1.0 and gain[first + 1] == 0.0
    assert np.max(np.abs(a)) < 3.0 * np.max(np.abs(a_pi)) + 0.01  # rad: no flip
    ref = lockin_amplitude(t, p_pi, 650.0, 3.0, 6.0)
    assert lockin_amplitude(t, p, 650.0, 3.0, 6.0) < 1.5 * ref


class ResetAt(Recorder):
    """A Recorder whose controller is reset before the steps at ``times_s`` (what the companion does on a
    late sample: a gap of more than three periods)."""

    def __init__(self, ctl: TrackedAttitudeController, times_s: tuple[float, ...]) -> None:
        super().__init__(ctl)
        self._at = {round(t / T) for t in times_s}

    def step(self, sample: AttitudeSample) -> AttitudeCommand:
        if len(self.commands) in self._at:
            self.ctl.reset()
        return super().step(sample)


def test_a_reset_for_a_late_sample_keeps_the_verdict_against_the_link() -> None:
    """The jittery link of the test above, measured; the controller is reset at 5 and 6 s (late samples, as a
    jittery link makes them): the branch, faded out for the timing spread before them, stays out through both
    resets — no jump back to full gain — and comes back only after its hold once the delay is steady (8 s on).
    A reset forgets the controller's state, not what the supervisor learnt of the link."""
    jit = _jitter(2, 3)

    def delay(k: int) -> int:
        return jit(k) if k * T < 8.0 else 1

    ctl = controller_for("tracked", SETUP)
    assert isinstance(ctl, TrackedAttitudeController)
    rec = ResetAt(ctl, (5.0, 6.0))
    run = run_axis(
        SETUP.plant,
        rec,
        dt_s=T,
        duration_s=14.0,
        disturbance=Disturbance(AMPLITUDE, 0.2, 500.0),
        delay_samples=delay,
        report_delay=True,
    )
    g = rec.series("harmonic_gain")
    reason = rec.series("harmonic_reason")
    tc = np.arange(len(g)) * T
    assert np.any(reason == 1.0)
    off = (tc >= 4.0) & (tc < 8.0)
    assert np.all(g[off] == 0.0), np.unique(g[off])
    back = np.nonzero((reason == 3.0) & (tc >= 8.0))[0]
    assert len(back) and tc[back[0]] >= 8.0 + HOLD_S - 0.5
    assert g[-1] == 1.0 and np.all(np.isfinite(run.angle_rad))
