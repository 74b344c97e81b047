"""Metrics of one evaluation flight from its two logs (SITL truth + companion ``/controller``).

Everything is measured over the scenario window (from the SCENARIO phase plus ``skip_s`` to the LAND phase, in
simulated time), not over take-off and landing:

- ϖ: the mean true rotor speed of the roll rotors (2 and 4, plus configuration) and the spread of the four
  rotors' window means (rad/s); the roll lift harmonics sit at ϖ2 and ϖ4.
- vibration: the true body roll-rate peak amplitude at ϖ (rad/s) by a lock-in on each roll rotor's own true
  angle θ2, θ4 (``/sitl/truth`` rotor_angle_rad: the lift harmonic of rotor i is at exactly θ_i, whatever
  its speed wander), ``sqrt(A2² + A4²)`` by a least-squares fit of both tones (:func:`lockin`), over the
  first and the second half of the window ("early", "late"); and the same over consecutive blocks (an
  envelope) whose log-linear fit gives the growth rate (1/s) to compare with the sampled-loop eigenvalues.
  (A Welch band
  around ϖ — ``analyze_session``'s figure, kept as a cross-check — is limited by the broadband body motion
  that the gyro noise drives, ≈ 20 dB below the original's line over 10 s; the lock-in's floor falls as
  1/√window.)
- RMS attitude error (deg): of ``/controller`` angle_error_rad (measured − reference), roll and pitch together
  (tilt), over the whole window including step transients.
- effort: RMS roll torque command (N·m) and the mean |Δτ| rate Σ|Δτ_roll| / window (N·m/s); saturation share:
  fraction of controller steps with roll or pitch saturated.
- floor (:func:`line_fit`): the largest of the same lock-in over the late half at 16 references beside the
  line (θ_i ± δ ϖ t, δ = 1 … 4.5 % in 0.5 % steps), each fitted together with the line's own tones so that
  the line's leakage over a short window is not read as floor: the body motion near ϖ that gyro noise
  drives (a tracked band-pass passes gyro noise near ϖ into the body: its complementary sensitivity is 1
  there). A fit of
  noise alone lands above all 16 in about 1 case of 17, so a line whose fit is under the floor is not told
  apart from noise and is reported as "≤ floor" (never as its fit value, never as 0).
- stable: completed flight, |roll|, |pitch| < 30°, torque saturated in ≤ 5 % of the steps, and no growth of
  the ϖ line above the floor: not (late/early > +3 dB and late > 3× floor); the line clause only where the
  airframe has lift harmonics, and only while the cancellation stayed on through the late half: a line that
  comes back because the supervisor faded the cancellation out (``harmonic_off_share`` > 0: the share of
  the late half's steps with ``harmonic_gain`` < 1) is the loop without it, not a loop that grows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.reader import load_topics

TILT_BOUND_DEG = 30.0
GROWTH_DB_LIMIT = 3.0
FLOOR_FACTOR = 3.0
#: a loop whose roll or pitch torque sits at its limit for more of the steps than this is not called stable
SATURATION_LIMIT = 0.05


@dataclass(frozen=True, slots=True)
class Envelope:
    """Lock-in amplitude of the true roll rate at ϖ over consecutive blocks: block centres (s since the
    window start) and peak amplitudes (rad/s)."""

    t_s: tuple[float, ...]
    amp_rad_s: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class RunMetrics:
    """One flight's numbers (units in the names); ``problem`` says why a figure is missing."""

    scenario: str
    controller: str
    duration_s: float
    outcome: str
    window_s: tuple[float, float]  # simulated s since boot
    omega_rad_s: float
    rotor_spread_rad_s: float
    roll_rotor_split_rad_s: float  # |ϖ2 − ϖ4|
    vib_early_rad_s: float
    vib_late_rad_s: float
    vib_floor_rad_s: float
    growth_1_s: float
    growth_db: float
    rms_tilt_error_deg: float
    rms_roll_error_deg: float
    max_tilt_deg: float
    torque_rms_nm: float
    effort_nm_s: float
    saturation_share: float
    latency_p99_us: float
    lockstep_timeouts: float  # SITL lockstep timeouts (then it paced in real time): 0 for a valid run
    analyze_vib_roll_rate_deg_s: float  # analyze_session on the SITL log (whole log, cross-check)
    analyze_effort_total: float  # analyze_session on the companion log: ∫|u̇| dt, all axes, whole log
    envelope: Envelope
    wall_s: float
    problem: str | None = None
    extra: dict[str, float] = field(default_factory=dict)
    seed: int = 1  # the SITL's seed (sensor noise)
    harmonic_off_share: float = 0.0  # late half: share of the steps the supervisor had the cancellation < 1

    @property
    def has_lift_line(self) -> bool:
        """Whether the airframe has lift harmonics (the ``vib_*`` scenarios): only then is there a line at ϖ
        to measure; elsewhere the rotor-angle fit reads noise and step transients near ϖ."""
        return self.scenario.startswith("vib_")

    @property
    def stable(self) -> bool:
        return (
            self.outcome == "completed"
            and not self.lockstep_timeouts
            and self.max_tilt_deg < TILT_BOUND_DEG
            and self.saturation_share <= SATURATION_LIMIT
            and not (
                self.has_lift_line
                and self.harmonic_off_share == 0.0
                and self.growth_db > GROWTH_DB_LIMIT
                and self.vib_late_rad_s > FLOOR_FACTOR * self.vib_floor_rad_s
            )
        )


def lockin(x: np.ndarray, phases_rad: np.ndarray) -> float:
    """Peak amplitude of the tones of ``x`` at the phase references ``phases_rad`` (one column per tone, e.g.
    rotor angles): a least-squares fit of ``c + Σ a_i cos θ_i + b_i sin θ_i`` (exact for tones a little
    apart even over a short record, where plain projections leak into each other), ``sqrt(Σ a_i² + b_i²)``."""
    th = np.asarray(phases_rad, float).reshape(len(x), -1)
    if len(x) < 2 * th.shape[1] + 2:
        return float("nan")
    cols = [np.ones(len(x))]
    for i in range(th.shape[1]):
        cols += [np.cos(th[:, i]), np.sin(th[:, i])]
    coef, *_ = np.linalg.lstsq(np.column_stack(cols), np.asarray(x, float), rcond=None)
    return float(np.sqrt(np.sum(coef[1:] ** 2)))


#: relative offsets of the floor's references from ϖ: ±1 … ±4.5 % in 0.5 % steps (16 fits)
FLOOR_OFFSETS: tuple[float, ...] = tuple(s * k / 1000.0 for k in range(10, 50, 5) for s in (-1.0, 1.0))


@dataclass(frozen=True, slots=True)
class LineFit:
    """A line's lock-in amplitude and its floor (the same units, e.g. rad/s peak)."""

    amplitude: float
    floor: float

    @property
    def at_floor(self) -> bool:
        """The fit is not above the floor: the line is at or below it (report "≤ floor")."""
        return not self.amplitude > self.floor

    @property
    def bound(self) -> float:
        """What can be claimed: the amplitude, or the floor when the line is under it."""
        return self.floor if self.at_floor else self.amplitude


def _beside(x: np.ndarray, th: np.ndarray, shifted: np.ndarray) -> float:
    """Peak amplitude of the tones at ``shifted`` in a fit that also holds the line's tones at ``th``: the
    line itself is projected out, so over a short record its leakage does not read as floor."""
    k = th.shape[1]
    cols = [np.ones(len(x))]
    for ph in (th, shifted):
        for i in range(k):
            cols += [np.cos(ph[:, i]), np.sin(ph[:, i])]
    a = np.column_stack(cols)
    coef = np.linalg.solve(a.T @ a, a.T @ x)  # normal equations: tones ≥ 1 % of ϖ apart are well conditioned
    return float(np.sqrt(np.sum(coef[1 + 2 * k :] ** 2)))


def line_fit(t_s: np.ndarray, x: np.ndarray, phases_rad: np.ndarray, omega_rad_s: float) -> LineFit:
    """:func:`lockin` of ``x`` at ``phases_rad`` (one column per tone, ``t_s`` in s) and its floor: the
    largest of the same fit at the references shifted by ``FLOOR_OFFSETS`` × ``omega_rad_s`` (phases ±
    δ ϖ t), each fitted together with the line's own tones (:func:`_beside`), so that the floor carries the
    noise beside the line and none of the line."""
    xx = np.asarray(x, float)
    th = np.asarray(phases_rad, float).reshape(len(xx), -1)
    if len(xx) < 4 * th.shape[1] + 2:
        return LineFit(float("nan"), float("nan"))
    t = np.asarray(t_s, float)[:, None]
    fits = [_beside(xx, th, th + d * omega_rad_s * t) for d in FLOOR_OFFSETS]
    return LineFit(lockin(xx, th), float(np.max(fits)))


def envelope(t_s: np.ndarray, x: np.ndarray, phases_rad: np.ndarray, block_s: float) -> Envelope:
    """Lock-in amplitude over consecutive ``block_s`` blocks (``t_s`` from the window start)."""
    ts: list[float] = []
    amps: list[float] = []
    t0 = 0.0
    while t0 + block_s <= float(t_s[-1]) + 1e-9:
        sel = (t_s >= t0) & (t_s < t0 + block_s)
        if np.count_nonzero(sel) > 8:
            ts.append(t0 + block_s / 2)
            amps.append(lockin(x[sel], phases_rad[sel]))
        t0 += block_s
    return Envelope(tuple(ts), tuple(amps))


def growth_rate(env: Envelope) -> float:
    """Slope of ln(amplitude) against time (1/s), least squares; NaN with fewer than 3 blocks."""
    a = np.asarray(env.amp_rad_s)
    ok = np.isfinite(a) & (a > 0)
    if np.count_nonzero(ok) < 3:
        return float("nan")
    t = np.asarray(env.t_s)[ok]
    return float(np.polyfit(t, np.log(a[ok]), 1)[0])


@dataclass(frozen=True, slots=True)
class FlightColumns:
    """What the metrics read of a flight, already in memory (the columns ``load_topics`` gives, with
    ``t_pub_ns``): ``/sitl/truth`` rate_rad_s, euler_rad, rotor_speed_rad_s, rotor_angle_rad; ``/controller``
    angle_error_rad, saturated, latency_us (and torque_cmd_nm when the output is torques); the SITL's
    lockstep timeouts."""

    truth: dict[str, np.ndarray]
    controller: dict[str, np.ndarray]
    lockstep_timeouts: int


def measure(
    scenario: str,
    controller: str,
    duration_s: float,
    outcome: str,
    phases: tuple[tuple[str, float], ...],
    companion_log: Path,
    sitl_log: Path,
    *,
    skip_s: float,
    wall_s: float = float("nan"),
    analyze_logs: bool = True,
    seed: int = 1,
    columns: FlightColumns | None = None,
) -> RunMetrics:
    """The metrics of one flight (see the module docstring); ``columns``: the flight's records in memory
    instead of reading them from the two logs."""
    ph = dict(phases)
    t0 = ph.get("scenario", float("nan")) + skip_s
    t1 = ph.get("land", float("nan"))
    if columns is not None:
        truth, ctrl, lockstep_timeouts = columns.truth, columns.controller, columns.lockstep_timeouts
    else:
        truth = load_topics(
            sitl_log,
            {T.SITL_TRUTH: ["rate_rad_s", "euler_rad", "rotor_speed_rad_s", "rotor_angle_rad"]},
            workers=1,
        ).topic(T.SITL_TRUTH)
        stats = load_topics(sitl_log, {T.SITL_STATS: ["lockstep_timeouts"]}, workers=1).topic(T.SITL_STATS)
        timeouts = stats.get("lockstep_timeouts", np.zeros(0))
        lockstep_timeouts = int(timeouts[-1]) if len(timeouts) else 0
        ctrl = load_topics(
            companion_log,
            {T.CONTROLLER: ["angle_error_rad", "torque_cmd_nm", "saturated", "latency_us", "harmonic_gain"]},
            workers=1,
        ).topic(T.CONTROLLER)
    nan = float("nan")
    problem = None
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 - t0 > 0.5):
        problem = f"no scenario window (phases {phases})"
        t0, t1 = nan, nan
    tt = truth.get("t_pub_ns", np.zeros(0, np.int64)) * 1e-9
    sel = (tt >= t0) & (tt < t1) if problem is None else np.zeros(len(tt), bool)
    if problem is None and np.count_nonzero(sel) < 100:
        problem = "too few truth samples in the window"
    if problem is None:
        t = tt[sel] - t0
        p = np.asarray(truth["rate_rad_s"], float)[sel, 0]
        eul = np.asarray(truth["euler_rad"], float)[sel]
        rot = np.asarray(truth["rotor_speed_rad_s"], float)[sel]
        means = rot.mean(axis=0)
        omega = float(0.5 * (means[1] + means[3]))
        spread = float(means.max() - means.min())
        split = float(abs(means[1] - means[3]))
        th = np.asarray(truth["rotor_angle_rad"], float)[sel][:, [1, 3]]
        half = len(t) // 2
        early = lockin(p[:half], th[:half])
        fit = line_fit(t[half:], p[half:], th[half:], omega)
        late, floor = fit.amplitude, fit.floor
        win = float(t[-1])
        env = envelope(t, p, th, 4.0 if win >= 24.0 else max(win / 6.0, 0.25))
        growth = growth_rate(env)
        growth_db = 20 * math.log10(late / early) if early > 0 and late > 0 else nan
        max_tilt = math.degrees(float(np.max(np.abs(eul[:, :2]))))
    else:
        omega = spread = split = early = late = floor = growth = growth_db = max_tilt = nan
        env = Envelope((), ())
    tc = ctrl.get("t_pub_ns", np.zeros(0, np.int64)) * 1e-9
    cs = (tc >= t0) & (tc < t1) if problem is None else np.zeros(len(tc), bool)
    if np.count_nonzero(cs) > 1:
        err = np.asarray(ctrl["angle_error_rad"], float)[cs]
        rms_tilt = math.degrees(float(np.sqrt(np.mean(err[:, 0] ** 2 + err[:, 1] ** 2))))
        rms_roll = math.degrees(float(np.sqrt(np.mean(err[:, 0] ** 2))))
        tau = np.asarray(ctrl["torque_cmd_nm"], float)[cs, 0] if "torque_cmd_nm" in ctrl else np.zeros(2)
        torque_rms = float(np.sqrt(np.mean(tau**2)))
        effort = float(np.sum(np.abs(np.diff(tau))) / max(float(tc[cs][-1] - tc[cs][0]), 1e-9))
        satc = np.asarray(ctrl["saturated"], bool)[cs]
        sat = float(np.mean(np.any(satc[:, :2], axis=1)))
        lat = float(np.percentile(np.asarray(ctrl["latency_us"], float)[cs], 99))
        off = 0.0
        if "harmonic_gain" in ctrl:
            late_half = cs & (tc >= 0.5 * (t0 + t1))
            gain = np.asarray(ctrl["harmonic_gain"], float)[late_half]
            off = float(np.mean(gain < 1.0)) if len(gain) else 0.0
    else:
        rms_tilt = rms_roll = torque_rms = effort = sat = lat = nan
        off = 0.0
        problem = problem or "no controller steps in the window"
    if lockstep_timeouts:
        problem = (problem + "; " if problem else "") + f"{lockstep_timeouts} lockstep timeouts"
    a_vib = a_eff = nan
    if analyze_logs:
        from asd_mav.analysis import analyze_session

        rep_s = analyze_session(sitl_log)
        a_vib = float(rep_s.vibration_amplitude.get("roll_rate_deg_s", nan))
        rep_c = analyze_session(companion_log)
        a_eff = float(rep_c.control_effort.get("total", nan))
    return RunMetrics(
        scenario=scenario,
        controller=controller,
        duration_s=duration_s,
        outcome=outcome,
        window_s=(t0, t1),
        omega_rad_s=omega,
        rotor_spread_rad_s=spread,
        roll_rotor_split_rad_s=split,
        vib_early_rad_s=early,
        vib_late_rad_s=late,
        vib_floor_rad_s=floor,
        growth_1_s=growth,
        growth_db=growth_db,
        rms_tilt_error_deg=rms_tilt,
        rms_roll_error_deg=rms_roll,
        max_tilt_deg=max_tilt,
        torque_rms_nm=torque_rms,
        effort_nm_s=effort,
        saturation_share=sat,
        latency_p99_us=lat,
        lockstep_timeouts=float(lockstep_timeouts),
        analyze_vib_roll_rate_deg_s=a_vib,
        analyze_effort_total=a_eff,
        envelope=env,
        wall_s=wall_s,
        harmonic_off_share=off,
        problem=problem,
        seed=seed,
    )
