"""Timing of the harmonic cancellation: the measured delay it is advanced by, and a supervisor that fades it
out when it does harm (plain floats, one call per sample).

The band-pass branch of ``tracked`` cancels the rotor tone with a torque several times the disturbance it
cancels, so its timing matters: a timing error δ at ϖ leaves a residual ``|1 − e^{−jϖδ}|`` of that torque.

* :class:`DelayEstimate` smooths the measured sample-to-effect delay (``AttitudeSample.delay_s``, s) and
  measures its spread. A constant part beyond the designed delay is corrected exactly for the tone by
  advancing the branch by ϖΔ, and each sample's own deviation by rotating its tone (``tracked``); what the
  controller cannot correct (a deviation beyond its bound) is the spread the supervisor judges.
* :class:`HarmonicSupervisor` gives the branch a gain 0…1. It fades it out (a raised-cosine ramp, no jump)
  when the cancellation does not help: the timing spread exceeds what ϖΔ tolerates (``ϖ σ > SPREAD_OFF_RAD``),
  the vehicle keeps setpoints beyond their period too often (``HOLDS_OFF`` of the time: each hold freezes the
  cancelling tone), or the body-rate tone it leaves is not well below the tone it cancels (``RESIDUAL_OFF``)
  while it commands a torque that matters, or — measured by comparison — it adds more low-frequency model
  error (the 1–40 Hz part of ``d_p``: a timing error of the cancelling torque shakes the body there) than the
  loop holds without it. That comparison starts when the low band is large against the tone cancelled
  (``SUSPECT_LOW_BAND``): the branch fades out, the low band is measured off; at the end of the hold, an on
  energy (measured in steady flight as the probe began) more than ``LOW_BAND_HARM`` times the off energy keeps
  it out (the harm is measured: flying it again to see would only repeat it); otherwise the branch fades back
  in and is measured on, and more than ``LOW_BAND_HARM`` times the off energy sends it out again, with a hold
  that doubles at each relapse (hysteresis). A second comparison judges the 3–20 Hz part of ``d_p``
  (:class:`ModelErrorBand`, sharp enough to leave the tone at ϖ out), where a timing error the companion
  cannot measure (the link's jitter on the way to the vehicle) puts the cancelling torque's impulses: it
  starts when that band is large against the sensor noise (``SUSPECT_NOISE``: its energy × ϖ over the side
  monitor's, a ratio the noise level and ϖ do not move), not before ``BAND_ON_FILTER_S`` after the warm-up,
  and judges by the band's mean energy over the settled hold off: more than ``BAND_HARM`` times that, in the
  energy on over the ``BAND_ON_FILTER_S`` before the probe, keeps the branch out at the hold's end; otherwise
  it fades back in and the mean over the on-again check, flown beside the hold, is judged the same way.
  The bar is high, and the energy on is not the short average that raised the suspicion, because the band
  rises with the branch on where it helps as well: a little jitter the cancellation still wins against, and
  the tail of a take-off with payload against a hover later. A branch running away (it commands more than
  half the torque limit against a standing tone) is cut at once, from the first sample on: there a jump in
  torque is the lesser harm. Each change of target is one reason code (:data:`REASONS`) in the internals.

Nothing here acts in a flight whose timing is exact and whose cancellation works (the lockstep SITL): the
gain stays exactly 1.0 and the controller's arithmetic is unchanged.
"""

from __future__ import annotations

import math

from scipy.signal import butter

from asd_mav.control.makeup import HOLD_SHARE_MAX

__all__ = [
    "REASONS",
    "DelayEstimate",
    "HarmonicSupervisor",
    "LowBand",
    "ModelErrorBand",
]

#: the supervisor's reason codes (``harmonic_reason`` in the controller internals)
REASONS: dict[int, str] = {
    0: "on: the cancellation helps",
    1: "off: timing spread beyond what the phase advance tolerates",
    2: "off: the body-rate tone left is not well below the tone cancelled",
    3: "on again after the hold: comparing the low-frequency model error with the one measured off",
    4: "off to compare: the low-frequency model error is large against the tone cancelled",
    5: "off: the cancellation adds low-frequency model error (more than the loop holds without it)",
    6: "off: the branch commands more than half the torque limit against a tone (a loop going unstable)",
    7: "off: the vehicle keeps setpoints beyond their period too often (the tone frozen in the holds)",
    8: "off to compare: the model error at 3–20 Hz is large against the sensor noise",
}
REASON_OK, REASON_SPREAD, REASON_RESIDUAL, REASON_BACK, REASON_PROBE, REASON_LOW_BAND = 0, 1, 2, 3, 4, 5
REASON_RUNAWAY, REASON_HOLDS, REASON_PROBE_NOISE = 6, 7, 8

#: fade out while the vehicle keeps setpoints beyond their period more than this share of the time (smoothed
#: over ≈ 1 s: ``AttitudeSample.held_share``), back in below half of it. Each hold freezes the cancelling
#: tone at one phase, a kick several times the disturbance; beyond this share the kicks are not returned
#: (``asd_mav.control.makeup``), and flown on through them the branch shook a 2-core companion beside two busy
#: processes to 2.7–5.8× pi's RMS tilt (the low-band probe found it only seconds later)
HOLDS_OFF = HOLD_SHARE_MAX
HOLDS_ON = 0.5 * HOLDS_OFF
#: smoothing of the delay estimate and of the supervisor's energies (s)
DELAY_FILTER_S = 0.2
ENERGY_FILTER_S = 0.25
#: the tone residual is judged on a longer average: the body-rate tone left is near the gyro noise
RESIDUAL_FILTER_S = 1.0
#: innovations of the delay estimate are clipped to this (s): a stall moves the spread, not the mean
DELAY_STEP_MAX_S = 0.004
#: the advance is bounded to this beyond the designed delay (s); more is a fault of the link, not a delay
ADVANCE_MAX_S = 0.01
#: fade out when ϖ·σ(delay) exceeds this (rad), back in below half of it
SPREAD_OFF_RAD = 0.35
SPREAD_ON_RAD = 0.5 * SPREAD_OFF_RAD
#: fade out when RMS body-rate tone / RMS disturbance tone at ϖ exceeds this (−3 dB: little left to win; a
#: phase error of 40° at ϖ leaves 0.68)
RESIDUAL_OFF = 0.7
#: ... judged only while the branch commands at least this RMS torque (fraction of the axis's limit) against
#: a disturbance tone of at least this RMS body rate (rad/s) that stands out of its neighbourhood: its
#: energy at least TONE_CONTRAST times that of the same band-pass at SIDE_BAND·ϖ (gyro noise and the model
#: error of a manoeuvre or a touchdown are broadband; the SITL's vibration airframes at 350–650 rad/s have
#: ≥ 1.8e-3)
TORQUE_SIGNIFICANT = 0.005
#: a branch commanding more than this RMS share of the torque limit against a tone of more than RUNAWAY_TONE
#: times TONE_MIN_RAD_S is running away (an unmodelled delay of two periods makes the 500 rad/s loop grow at
#: 12 /s): out at once, in any flight phase (the Qball's touchdown: share 1.0 against a tone of 1.6e-3)
TORQUE_RUNAWAY = 0.5
RUNAWAY_TONE = 2.0
TONE_MIN_RAD_S = 1.6e-3
TONE_CONTRAST = 4.0
SIDE_BAND = 0.75
#: ... and in steady flight: an angle error above MANOEUVRE_RAD (a reference step, a gust) or a saturated
#: torque (a touchdown) and QUIET_S after it are no time to judge a cancellation (the model error of a
#: manoeuvre is not the tone's)
MANOEUVRE_RAD = math.radians(3.0)
QUIET_S = 1.5
#: the low band of the model error d_p (rad/s): 1–40 Hz, the tilt a timing error shakes
LOW_BAND_LO_RAD_S = 2.0 * math.pi * 1.0
LOW_BAND_HI_RAD_S = 2.0 * math.pi * 40.0
#: compare on and off when the low-band energy exceeds this many times the cancelled tone's energy
SUSPECT_LOW_BAND = 15.0
#: off for good (until the next hold) when on has more than this many times the low-band energy of off
LOW_BAND_HARM = 2.0
#: the sharp band of the model error d_p (Hz): second-order Butterworth band-pass, 24 dB down at 80 Hz
BAND_LO_HZ = 3.0
BAND_HI_HZ = 20.0
#: smoothing of the band's energy (s): the suspicion's, and the energy on a probe is judged by
BAND_FILTER_S = 0.5
BAND_ON_FILTER_S = 2.0
#: compare on and off when the band's energy × ϖ over the side monitor's exceeds this. Over the default
#: sweep's uncertainty at 500 rad/s without jitter (60 samples, branch on, steady, 0.5 s average): at most
#: 35 000; behind 0.25–0.65 ms of unmeasured jitter a leg, where the branch made tracked's tilt 1.1–1.6× pi's:
#: 13 000–130 000 at the median of each flight, above 40 000 at its peaks in 14 of 15
SUSPECT_NOISE = 40_000.0
#: out when the band's energy on exceeds this many times its mean off. Over whole flights (branch on against
#: the same sample flown with it off): 3.7–35 in those 15; in jittery flights the branch still helped 2.7–5.6;
#: without jitter ≤ 1.25, but 2–4× in the tail of a take-off with payload against a hover later
BAND_HARM = 4.0
#: no judgement until the filters have settled after a reset (s)
WARMUP_S = 1.0
#: fade time (s), settling at either end before measuring (s), the on-again comparison (s), first hold before
#: fading back in (s) and its cap after relapses (s)
FADE_S = 0.5
SETTLE_S = 0.5
CHECK_S = 1.0
HOLD_S = 2.0
HOLD_MAX_S = 64.0
#: after the comparison found harm or the branch ran away, the first hold is at least this (s): the harm is
#: measured, not suspected
HARM_HOLD_S = 16.0


class DelayEstimate:
    """Smoothed sample-to-effect delay ``mean_s`` and its spread ``spread_s`` (RMS deviation), s."""

    __slots__ = ("_var", "mean_s", "spread_s")

    def __init__(self) -> None:
        self.mean_s: float | None = None
        self.spread_s = 0.0
        self._var = 0.0

    def reset(self) -> None:
        self.mean_s = None
        self.spread_s = 0.0
        self._var = 0.0

    def update(self, delay_s: float, dt_s: float) -> None:
        """One measured delay (s) ``dt_s`` after the previous one."""
        if self.mean_s is None:
            self.mean_s = delay_s
            return
        a = min(1.0, dt_s / DELAY_FILTER_S)
        dev = delay_s - self.mean_s
        self._var += a * (dev * dev - self._var)
        self.spread_s = math.sqrt(self._var)
        self.mean_s += a * min(max(dev, -DELAY_STEP_MAX_S), DELAY_STEP_MAX_S)


class LowBand:
    """First-order band 1–40 Hz (difference of two low-passes) of one signal, per sample of ``dt_s``."""

    __slots__ = ("_fast", "_slow")

    def __init__(self) -> None:
        self._fast = 0.0
        self._slow = 0.0

    def reset(self) -> None:
        self._fast = self._slow = 0.0

    def step(self, x: float, dt_s: float) -> float:
        self._fast += min(1.0, dt_s * LOW_BAND_HI_RAD_S) * (x - self._fast)
        self._slow += min(1.0, dt_s * LOW_BAND_LO_RAD_S) * (x - self._slow)
        return self._fast - self._slow


class ModelErrorBand:
    """Second-order Butterworth band-pass BAND_LO_HZ–BAND_HI_HZ of one signal sampled every ``period_s`` (two
    biquads, transposed direct form II)."""

    __slots__ = ("_sos", "_z")

    def __init__(self, period_s: float) -> None:
        sos = butter(2, (BAND_LO_HZ, BAND_HI_HZ), btype="bandpass", fs=1.0 / period_s, output="sos")
        self._sos = tuple((float(r[0]), float(r[1]), float(r[2]), float(r[4]), float(r[5])) for r in sos)
        self._z = [0.0] * (2 * len(self._sos))

    def reset(self) -> None:
        self._z = [0.0] * len(self._z)

    def step(self, x: float) -> float:
        z = self._z
        for i, (b0, b1, b2, a1, a2) in enumerate(self._sos):
            y = b0 * x + z[2 * i]
            z[2 * i] = b1 * x - a1 * y + z[2 * i + 1]
            z[2 * i + 1] = b2 * x - a2 * y
            x = y
        return x


class HarmonicSupervisor:
    """The harmonic branch's gain 0…1 from the timing spread, the tone it leaves and the low-frequency model
    error it adds (see the module)."""

    __slots__ = (
        "_age_s",
        "_band_n",
        "_band_off",
        "_band_on",
        "_band_sum",
        "_check_band",
        "_check_s",
        "_e_band",
        "_e_band_on",
        "_e_dist",
        "_e_left",
        "_e_low",
        "_e_low_off",
        "_e_low_on",
        "_e_side",
        "_e_torque",
        "_good_s",
        "_hold_s",
        "_in_state_s",
        "_quiet_s",
        "_ramp",
        "_relapse_s",
        "_suspect",
        "_suspect_noise",
        "gain",
        "reason",
        "residual",
        "target",
    )

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """A new start: the branch on, nothing measured, nothing held against it."""
        self.gain = 1.0
        self.target = 1.0
        self.reason = REASON_OK
        self._ramp = 1.0
        self._e_low_off = math.nan  # low-band energy measured with the branch off (none yet)
        self._e_low_on = math.nan  # ... measured on, in steady flight, when a probe turned it off
        self._band_off = math.nan  # the sharp band's mean energy over the last settled hold off
        self._band_on = math.nan  # ... and its energy on (BAND_ON_FILTER_S) as the probe began
        self._band_sum = 0.0  # the sharp band's energy summed over the window being measured (off or on)
        self._band_n = 0
        self.restart()
        self._hold_s = HOLD_S
        self._good_s = 0.0  # time the timing has been good while off, s
        self._in_state_s = 0.0  # time at the current end of the ramp (fully on or fully off), s
        self._check_s = 0.0  # > 0: fully on again after being off, comparing against the off energy
        self._check_band = False  # ... in the sharp band (the probe was the second comparison's)
        self._relapse_s = math.inf
        self._suspect = SUSPECT_LOW_BAND
        self._suspect_noise = SUSPECT_NOISE

    def restart(self) -> None:
        """The controller's state was reset mid-flight (a late sample, a stale attitude): the measurements
        start again (energies, warm-up), the verdict stays — a branch faded out for its timing or its harm
        stays out, its hold and relapses counted on, since the link that caused them has not changed."""
        self.residual = 0.0
        self._age_s = 0.0
        self._e_dist = 0.0
        self._e_side = 0.0
        self._e_left = 0.0
        self._e_low = 0.0
        self._e_band = 0.0
        self._e_band_on = 0.0
        self._e_torque = 0.0
        self._quiet_s = 0.0  # time since the last manoeuvre, s

    @property
    def low_band_ratio(self) -> float:
        """Low-band model error energy / disturbance tone energy (the suspicion measure)."""
        return self._e_low / self._e_dist if self._e_dist > 0.0 else 0.0

    def noise_ratio(self, omega_rad_s: float) -> float:
        """Sharp-band model error energy × ϖ (rad/s) / the side monitor's energy (the second suspicion
        measure: the side monitor's band-pass is ϖ/q wide, so its noise energy grows with ϖ)."""
        return self._e_band * omega_rad_s / self._e_side if self._e_side > 0.0 else 0.0

    def update(
        self,
        dt_s: float,
        dist_tone: float,
        left_tone: float,
        side_tone: float,
        low_band: float,
        torque_share: float,
        spread_rad: float | None,
        angle_error_rad: float = 0.0,
        saturated: bool = False,
        held_share: float = 0.0,
        band: float = 0.0,
        omega_rad_s: float = 0.0,
    ) -> float:
        """One sample: ``dist_tone``/``left_tone`` the disturbance's and the body's rate at ϖ (rad/s,
        band-pass outputs), ``side_tone`` the disturbance's at SIDE_BAND·ϖ, ``low_band`` the 1–40 Hz model
        error (rad/s), ``torque_share`` the branch's torque / the torque limit, ``spread_rad`` ϖ·σ of the
        delay left uncorrected, or None (no delay measured), ``angle_error_rad`` the largest roll/pitch error
        now, ``saturated`` whether a roll/pitch torque saturated, ``held_share`` the share of the recent time
        the vehicle kept a setpoint beyond its period, ``band`` the 3–20 Hz model error (rad/s,
        :class:`ModelErrorBand`) and ``omega_rad_s`` ϖ (0: no sharp-band comparison). Returns the gain for the
        next sample."""
        a = min(1.0, dt_s / ENERGY_FILTER_S)
        b = min(1.0, dt_s / RESIDUAL_FILTER_S)
        self._e_dist += b * (dist_tone * dist_tone - self._e_dist)
        self._e_side += b * (side_tone * side_tone - self._e_side)
        self._e_left += b * (left_tone * left_tone - self._e_left)
        self._e_low += a * (low_band * low_band - self._e_low)
        self._e_band += min(1.0, dt_s / BAND_FILTER_S) * (band * band - self._e_band)
        self._e_band_on += min(1.0, dt_s / BAND_ON_FILTER_S) * (band * band - self._e_band_on)
        self._e_torque += a * (torque_share * torque_share - self._e_torque)
        self._age_s += dt_s
        self._relapse_s += dt_s
        manoeuvre = saturated or abs(angle_error_rad) > MANOEUVRE_RAD
        self._quiet_s = 0.0 if manoeuvre else self._quiet_s + dt_s
        if self._e_dist > 0.0:
            self.residual = math.sqrt(self._e_left / self._e_dist)
        at_end = self._ramp >= 1.0 if self.target > 0.5 else self._ramp <= 0.0
        self._in_state_s = self._in_state_s + dt_s if at_end else 0.0
        if self.target > 0.5 and self._running_away():
            # out at once, warm or not: a loop going unstable doubles in tens of ms (measured with a jittery
            # link: from the take-off's first 0.2 s to a saturated, flipping vehicle inside the fade's 0.5 s)
            self._fade_out(REASON_RUNAWAY)
            self._ramp = 0.0
        elif self.target > 0.5 and held_share > HOLDS_OFF:  # warm or not: the share is the link's, smoothed
            self._fade_out(REASON_HOLDS)
        elif self._age_s >= WARMUP_S:
            self._judge(dt_s, spread_rad, held_share, band * band, omega_rad_s)
        step = dt_s / FADE_S
        self._ramp = min(self._ramp + step, 1.0) if self.target > 0.5 else max(self._ramp - step, 0.0)
        self.gain = 0.5 - 0.5 * math.cos(math.pi * self._ramp) if 0.0 < self._ramp < 1.0 else self._ramp
        return self.gain

    def _judge(
        self, dt_s: float, spread_rad: float | None, held_share: float, band2: float, omega_rad_s: float
    ) -> None:
        settled = self._in_state_s >= SETTLE_S
        e = self._e_dist
        tone = e >= TONE_MIN_RAD_S**2 and e >= TONE_CONTRAST * self._e_side
        if self.target < 0.5:
            if settled:  # the reference: what the loop holds without the branch
                self._e_low_off = self._e_low
                self._band_sum += band2
                self._band_n += 1
            good = (spread_rad is None or spread_rad < SPREAD_ON_RAD) and held_share < HOLDS_ON
            self._good_s = self._good_s + dt_s if good else 0.0
            if self._good_s >= self._hold_s and self._in_state_s >= self._hold_s:
                # the energy on, measured before the probe, shows the harm already: not flown again
                if self.reason == REASON_PROBE and self._e_low_on > LOW_BAND_HARM * self._e_low_off:
                    self._fade_out(REASON_LOW_BAND)
                    return
                self._check_band = self.reason == REASON_PROBE_NOISE
                self._band_off = self._band_sum / self._band_n if self._band_n else math.nan
                self._band_sum, self._band_n = 0.0, 0
                if self._check_band and self._band_on > BAND_HARM * self._band_off:
                    self._fade_out(REASON_LOW_BAND)
                    return
                self._set(1.0, REASON_BACK)
                self._check_s = CHECK_S
                self._relapse_s = 0.0
            return
        if spread_rad is not None and spread_rad > SPREAD_OFF_RAD:
            self._fade_out(REASON_SPREAD)
            return
        steady = settled and tone and self._quiet_s >= QUIET_S
        if not (steady and math.sqrt(self._e_torque) >= TORQUE_SIGNIFICANT):
            return
        if self._check_s > 0.0:
            # each comparison by its own band: the first's still sees the tone, the sharp one does not
            if self._check_band:
                self._band_sum += band2
                self._band_n += 1
            elif self._e_low > LOW_BAND_HARM * self._e_low_off:
                self._fade_out(REASON_LOW_BAND)
                return
            self._check_s -= dt_s
            if self._check_s <= 0.0:
                if self._check_band and self._band_sum / self._band_n > BAND_HARM * self._band_off:
                    self._fade_out(REASON_LOW_BAND)
                    return
                # no harm found: suspect only well above what it is now
                if self._check_band:
                    self._suspect_noise = max(self._suspect_noise, 2.0 * self.noise_ratio(omega_rad_s))
                else:
                    self._suspect = max(self._suspect, 2.0 * self.low_band_ratio)
        if self.residual > RESIDUAL_OFF:
            self._fade_out(REASON_RESIDUAL)
        elif self._check_s <= 0.0 and self.low_band_ratio > self._suspect:
            self._e_low_on = self._e_low  # steady, on: what the off energy is compared with at the hold's end
            self._fade_out(REASON_PROBE)
        elif (
            self._check_s <= 0.0
            and self._age_s >= WARMUP_S + BAND_ON_FILTER_S
            and self.noise_ratio(omega_rad_s) > self._suspect_noise
        ):
            self._band_on = self._e_band_on  # steady, on, over BAND_ON_FILTER_S
            self._fade_out(REASON_PROBE_NOISE)

    def _running_away(self) -> bool:
        """The branch commands more than TORQUE_RUNAWAY of the torque limit (RMS) against a standing tone of
        more than RUNAWAY_TONE × TONE_MIN_RAD_S."""
        e = self._e_dist
        return (
            e > (RUNAWAY_TONE * TONE_MIN_RAD_S) ** 2
            and e >= TONE_CONTRAST * self._e_side
            and math.sqrt(self._e_torque) > TORQUE_RUNAWAY
        )

    def _set(self, target: float, reason: int) -> None:
        self.target = target
        self.reason = reason
        self._in_state_s = 0.0

    def _fade_out(self, reason: int) -> None:
        # a relapse soon after coming back doubles the hold; a long good spell resets it
        relapse = self._relapse_s < 2.0 * self._hold_s + CHECK_S + FADE_S
        self._hold_s = min(2.0 * self._hold_s, HOLD_MAX_S) if relapse else HOLD_S
        if reason in (REASON_LOW_BAND, REASON_RUNAWAY):
            self._hold_s = max(self._hold_s, HARM_HOLD_S)
        self._set(0.0, reason)
        self._check_s = 0.0
        self._good_s = 0.0
        self._band_sum, self._band_n = 0.0, 0
