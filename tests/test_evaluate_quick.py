"""The short evaluation (``asd-mav evaluate --quick``): real SITL subprocesses in lockstep, real companion,
real MCAP logs, a few simulated seconds per flight; asserts the direction of each claim with a margin."""

from __future__ import annotations

import math

import numpy as np
import pytest

from asd_mav.evaluate import RunMetrics, jobs_for, quick_grid, run_jobs
from asd_mav.evaluate.report import db, goals, index, write_report

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, str], RunMetrics]:
    out = tmp_path_factory.mktemp("evaluate")
    jobs = jobs_for(quick_grid(), quick=True)
    results = run_jobs(jobs, out / "logs", workers=2, keep_logs=False, analyze_logs=False, progress=False)
    write_report(results, out / "report", poles=False)  # the pole claims: tests/test_tracked_config.py
    assert (out / "report" / "evaluation.md").is_file()
    return index(results)


@pytest.mark.timeout(600)  # five lockstep flights: minutes on a loaded 2-core machine
def test_every_quick_flight_completes_stable(quick: dict[tuple[str, str], RunMetrics]) -> None:
    assert len(quick) == 5
    for r in quick.values():
        assert r.outcome == "completed", (r.scenario, r.controller, r.problem)
        assert r.problem is None
        assert r.stable, (r.scenario, r.controller)
        assert r.max_tilt_deg < 15.0


def test_original_line_matches_the_lift_harmonic(quick: dict[tuple[str, str], RunMetrics]) -> None:
    # pi has little gain at 80 Hz: each roll rotor's harmonic r·A = 0.02 N·m gives p ≈ r A / (J ϖ) (rad/s),
    # two rotors at nearly the same speed -> sqrt(2) of that in the root sum of squares
    pi = quick[("vib_w500", "pi")]
    expected = math.sqrt(2.0) * 0.2 * 0.1 / (0.02 * pi.omega_rad_s)
    np.testing.assert_allclose(pi.vib_late_rad_s, expected, rtol=0.05)
    np.testing.assert_allclose(pi.vib_early_rad_s, expected, rtol=0.05)
    # the roll rotors split by τ_x / (r · 2 C_T ϖ) = 1.46 rad/s to hold the constant 0.004 N·m
    np.testing.assert_allclose(pi.roll_rotor_split_rad_s, 1.46, atol=0.15)


def test_tracked_cancels_the_line_pi_and_px4pid_do_not(quick: dict[tuple[str, str], RunMetrics]) -> None:
    pi, tr, px = (quick[("vib_w500", k)] for k in ("pi", "tracked", "px4pid"))
    assert db(tr.vib_late_rad_s, pi.vib_late_rad_s) <= -15.0
    assert db(tr.vib_late_rad_s, px.vib_late_rad_s) <= -10.0
    assert abs(db(px.vib_late_rad_s, pi.vib_late_rad_s)) <= 3.0  # its notch takes ϖ out of the loop
    assert tr.rms_tilt_error_deg <= px.rms_tilt_error_deg
    assert tr.saturation_share == 0.0
    assert tr.torque_rms_nm > 5 * pi.torque_rms_nm  # the cancellation costs torque at ϖ (×|1 + jϖ t_p|)


def test_payload_keeps_the_attitude_error(quick: dict[tuple[str, str], RunMetrics]) -> None:
    a, b = quick[("qball_step", "tracked")], quick[("qball_step_payload", "tracked")]
    assert b.rms_tilt_error_deg <= 1.5 * a.rms_tilt_error_deg
    assert b.omega_rad_s > a.omega_rad_s + 20.0  # hover speed up by sqrt(1.545 / 1.4): ≈ 525 vs 500
    g = {x.text: x for x in goals(list(quick.values()))}
    assert any("payload" in t and x.met for t, x in g.items())
