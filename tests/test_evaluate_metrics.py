"""Evaluation metrics and report on synthetic signals and hand-made results (no flights)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from asd_mav.errors import ConfigError
from asd_mav.evaluate.grid import VIBRATION_CONFIG, Case, case_for, full_grid, jobs_for, quick_grid
from asd_mav.evaluate.metrics import Envelope, RunMetrics, envelope, growth_rate, line_fit, lockin
from asd_mav.evaluate.report import from_json, goals, markdown_table, rel_db, write_json


def test_lockin_separates_two_close_tones_over_a_short_record() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 2.0, 1e-3)
    th = np.column_stack([500.7 * t + 0.3, 499.3 * t + 1.9])  # 1.4 rad/s apart, < one beat in 2 s
    x = 2e-3 * np.cos(th[:, 0] + 0.4) + 1e-3 * np.sin(th[:, 1]) + 0.05 + 1e-5 * rng.standard_normal(len(t))
    np.testing.assert_allclose(lockin(x, th), math.hypot(2e-3, 1e-3), rtol=1e-2)
    np.testing.assert_allclose(lockin(x, th[:, :1]), 2e-3, rtol=0.6)  # one reference alone leaks
    assert math.isnan(lockin(x[:3], th[:3]))


def _tones(rng: np.random.Generator, amp: float, sigma: float) -> tuple[np.ndarray, ...]:
    """8 s at 1 kHz: two roll-rotor tones 1.46 rad/s apart (``amp`` root sum of squares, random phases) in
    white noise σ."""
    t = np.arange(0.0, 8.0, 1e-3)
    th = np.column_stack([500.73 * t + rng.uniform(0, 6.3), 499.27 * t + rng.uniform(0, 6.3)])
    a = amp / math.sqrt(2.0)
    x = a * np.cos(th[:, 0] + rng.uniform(0, 6.3)) + a * np.cos(th[:, 1] + rng.uniform(0, 6.3))
    return t, x + sigma * rng.standard_normal(len(t)), th


def test_line_fit_is_unbiased_above_its_floor_and_a_noise_fit_stays_under_it() -> None:
    """A known tone under known white noise: the lock-in reads the tone's amplitude (no bias once it is
    resolved), the floor is where a fit of noise alone lands, and a noise-only fit is at the floor nearly
    always."""
    rng = np.random.default_rng(11)
    sigma = 2e-3  # noise σ per 1 kHz sample, rad/s
    n = 8_000
    # each cos/sin coefficient of white noise has σ √(2/N); four of them (two tones): E|fit| = σ √(2/N) E[χ₄]
    noise_fit = sigma * math.sqrt(2.0 / n) * 3.0 * math.sqrt(math.pi / 2.0) / 2.0
    amp = 20.0 * noise_fit  # a line well above the noise
    fits = []
    for _ in range(16):
        t, x, th = _tones(rng, amp, sigma)
        fits.append(line_fit(t, x, th, 500.0))
    est = np.array([f.amplitude for f in fits])
    np.testing.assert_allclose(np.mean(est), amp, rtol=0.02)  # unbiased: σ of the mean of 16 ≈ 1.3 %
    assert all(not f.at_floor for f in fits)
    floors = np.array([f.floor for f in fits])
    # the largest of 16 independent χ₄ fits (× σ √(2/N)): median where (1 − e^(−r²/2)(1 + r²/2))^16 = ½,
    # r ≈ 3.15, against E[χ₄] ≈ 1.88
    np.testing.assert_allclose(np.median(floors) / noise_fit, 3.15 / 1.88, rtol=0.15)
    # noise alone: the fit is the noise's, and under the floor in ≈ 16 of 17 cases
    quiet = []
    for _ in range(34):
        t, x, th = _tones(rng, 0.0, sigma)
        quiet.append(line_fit(t, x, th, 500.0))
    np.testing.assert_allclose(np.mean([f.amplitude for f in quiet]), noise_fit, rtol=0.2)  # σ ≈ 6 %
    assert sum(f.at_floor for f in quiet) >= 28  # expected 32 of 34
    assert all(f.bound == f.floor for f in quiet if f.at_floor)


def test_envelope_growth_rate_recovers_an_exponential() -> None:
    t = np.arange(0.0, 30.0, 1e-3)
    th = (500.0 * t)[:, None]
    x = 1e-3 * np.exp(0.134 * t) * np.cos(th[:, 0])
    env = envelope(t, x, th, 2.0)
    assert len(env.t_s) == 14  # whole 2 s blocks in [0, 29.999]
    np.testing.assert_allclose(growth_rate(env), 0.134, rtol=0.02)
    assert math.isnan(growth_rate(Envelope((1.0,), (1.0,))))


def _run(scenario: str, controller: str, late: float, rms: float = 0.05, **kw: float) -> RunMetrics:
    base: dict[str, object] = dict.fromkeys(
        [f.name for f in dataclasses.fields(RunMetrics) if f.name not in ("scenario", "controller")], 0.0
    )
    base.update(
        duration_s=12.0, outcome="completed", window_s=(5.0, 15.0), omega_rad_s=500.0, vib_early_rad_s=late,
        vib_late_rad_s=late, vib_floor_rad_s=late / 1e4, growth_db=0.0, rms_tilt_error_deg=rms,
        envelope=Envelope((1.0, 2.0), (late, late)), problem=None, extra={},
    )  # fmt: skip
    base.update(kw)
    return RunMetrics(scenario=scenario, controller=controller, **base)  # type: ignore[arg-type]


def test_goals_and_table_from_results(tmp_path: Path) -> None:
    rs = [
        _run("vib_w500", "pi", 3e-3),
        _run("vib_w500", "tracked", 3e-5),  # -40 dB
        _run("vib_w500", "px4pid", 3e-3, rms=0.07),
        _run("vib_w500", "bandpass", 3e-2, vib_early_rad_s=3e-3, growth_db=20.0, growth_1_s=0.38),
        _run("vib_w650", "pi", 2.3e-3),
        _run("vib_w650", "tracked", 2.3e-4),  # -20 dB exactly
        _run("qball_step", "tracked", 0.0, rms=3.0),
        _run("qball_step_payload", "tracked", 0.0, rms=3.9),  # 1.3x
    ]
    np.testing.assert_allclose(rel_db(rs, rs[1]), -40.0, atol=1e-9)
    g = {x.text.split(" (")[0]: x for x in goals(rs)}
    assert g["tracked ≥ 30 dB below pi at ϖ = 500 in steady state"].met is True
    assert g["tracked ≥ 20 dB below pi at every ϖ and with the payload"].met is True
    assert g["payload RMS attitude error within 1.2× nominal"].met is False
    assert g["tracked ≥ 10 dB below px4pid at ϖ = 500, no worse RMS attitude error"].met is True
    assert not rs[3].stable  # grew 20 dB, far above its floor
    table = markdown_table(rs)
    assert table.count("\n") == len(rs) + 1
    assert "**no**" in table and "-40.0" in table
    write_json(rs, tmp_path / "r.json")
    back = from_json(json.loads((tmp_path / "r.json").read_text()))
    assert back[1] == rs[1]


def test_grid_is_consistent() -> None:
    for case in (*full_grid(), *quick_grid()):
        assert case.scenario_path.is_file(), case.scenario_path
        assert case.controller_config.is_file()
    jobs = jobs_for(full_grid())
    assert len({j.name for j in jobs}) == len(jobs)  # each pair flown once
    assert jobs[0].duration_s == 120.0  # longest first
    vib = [j for j in jobs if j.case.scenario.startswith("vib")]
    assert all(j.case.controller_config == VIBRATION_CONFIG for j in vib)
    w = case_for("vib_w500_payload", ("pi",), 5.0).omega_nominal_rad_s
    assert w is not None
    np.testing.assert_allclose(w, 525.3, atol=0.1)
    with pytest.raises(ConfigError, match="controllers"):
        Case("vib_w500", VIBRATION_CONFIG, 500.0, ("lqr",), 5.0)
    with pytest.raises(ConfigError, match="--scenarios"):
        case_for("no_such_scenario", ("pi",), 5.0)


def test_cli_rejects_bad_options(tmp_path: Path) -> None:
    from asd_mav.cli import main

    assert main(["evaluate", "--duration-s", "-1", "--out", str(tmp_path)]) == 2
    assert main(["evaluate", "--workers", "3", "--out", str(tmp_path)]) == 2
    assert main(["evaluate", "--realtime", "--workers", "2", "--out", str(tmp_path)]) == 2  # one at a time
    assert main(["evaluate", "--rt-priority", "50", "--out", str(tmp_path)]) == 2  # only with --realtime
    assert main(["evaluate", "--report-only", "--out", str(tmp_path)]) == 2


def test_seed_figures_pair_seeds_and_report_a_line_under_its_floor_as_a_bound(tmp_path: Path) -> None:
    from asd_mav.evaluate.report import summary_json, summary_table, write_report
    from asd_mav.evaluate.seeds import seed_figure

    pis = [_run("vib_w500", "pi", 3e-3 * (1 + 0.01 * s), seed=s) for s in range(1, 6)]
    # tracked: −40 dB resolved in seeds 1, 2; under its floor (fit 1e-6, floor −36 dB) in seeds 3–5
    tr = [_run("vib_w500", "tracked", 3e-5 * (1 + 0.01 * s), seed=s) for s in (1, 2)]
    tr += [_run("vib_w500", "tracked", 1e-6, vib_floor_rad_s=pis[s - 1].vib_late_rad_s * 10 ** (-36 / 20),
                seed=s) for s in (3, 4, 5)]  # fmt: skip
    rs = [*pis, *tr]
    fig = seed_figure(rs, "vib_w500", "tracked")
    assert fig.n == 5 and fig.n_at_floor == 3
    np.testing.assert_allclose([p.bound_db for p in fig.per_seed][:2], -40.0, atol=1e-9)  # paired by seed
    np.testing.assert_allclose([p.bound_db for p in fig.per_seed][2:], -36.0, atol=1e-9)
    assert fig.median_at_floor and fig.median_db == pytest.approx(-36.0)
    assert fig.high_db == pytest.approx(-36.0) and fig.low_db == pytest.approx(-40.0)
    assert fig.text().startswith("≤ -36.0 dB (-40.0 … -36.0; floor")
    g = {x.text.split(" (")[0]: x for x in goals(rs)}["tracked ≥ 30 dB below pi at ϖ = 500 in steady state"]
    assert g.met is True and g.at_floor  # met, but only as a bound set by the floor
    # a goal the worst seed misses is not met, whatever the median
    worse = [*rs[:-1], _run("vib_w500", "tracked", 3e-3 * 10 ** (-25 / 20), seed=5)]
    g2 = {x.text.split(" (")[0]: x for x in goals(worse)}[g.text.split(" (")[0]]
    assert g2.met is False and "the worst seed" in g2.measured
    # JSON: the under-floor line is its floor, flagged, never 0 or null
    (summary,) = summary_json(rs)
    assert summary["at_floor"] == [False, False, True, True, True]
    assert summary["value_db"][2:] == pytest.approx([-36.0] * 3) and summary["median_at_floor"] is True
    assert "| vib_w500 | tracked | 5 | ≤ -36.0 (-40.0 … -36.0) |" in summary_table(rs)
    md = write_report(rs, tmp_path, poles=False)
    flights = json.loads((tmp_path / "results.json").read_text())
    under = [f for f in flights if f["controller"] == "tracked" and f["seed"] >= 3]
    assert all(f["late_at_floor"] and f["late_vs_pi_text"] == "≤ -36.0" for f in under)
    assert "≤ -36.0" in md.read_text() and (tmp_path / "eval_sweep.png").is_file()


def test_the_floor_does_not_read_a_strong_line_leaking_over_a_short_window() -> None:
    """5 s of a strong line and weak noise (a 12 s flight's late half): the floor stays at the noise's level
    (a plain fit at a reference 1 % of ϖ away would read the line's leakage, ≈ 1/(0.01 ϖ T) of it)."""
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 5.0, 1e-3)
    th = np.column_stack([650.7 * t + 0.2, 649.3 * t + 2.0])
    sigma = 1e-5
    x = 2e-3 * np.cos(th[:, 0]) + 2e-3 * np.sin(th[:, 1]) + sigma * rng.standard_normal(len(t))
    fit = line_fit(t, x, th, 650.0)
    noise_fit = sigma * math.sqrt(2.0 / len(t)) * 1.88
    np.testing.assert_allclose(fit.amplitude, math.hypot(2e-3, 2e-3), rtol=1e-3)
    assert fit.floor < 3.0 * noise_fit  # the largest of 16 noise-only fits, not the line's leakage
    leak = lockin(x, th + 0.01 * 650.0 * t[:, None])
    assert leak > 30.0 * noise_fit  # what the plain off-line fit would have called floor


def test_a_line_back_because_the_supervisor_faded_the_cancellation_out_is_not_growth() -> None:
    """tracked cancels the line in the early half (−40 dB) and the supervisor fades the branch out in the late
    half, so the line comes back to pi's level: +40 dB late/early, but the loop flown is pi's, not one that
    grows. With the cancellation on all through the late half the same figures are growth."""
    kw = {"vib_early_rad_s": 3e-5, "growth_db": 40.0}
    assert _run("vib_w500", "tracked", 3e-3, harmonic_off_share=0.6, **kw).stable
    assert not _run("vib_w500", "tracked", 3e-3, harmonic_off_share=0.0, **kw).stable
    assert not _run("vib_w500", "tracked", 3e-3, harmonic_off_share=0.6, max_tilt_deg=45.0, **kw).stable
