"""In-process paper reproductions: numbers against the papers, and the reproduce command writes its PNGs."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
from numpy.testing import assert_allclose

from asd_mav.analysis.spectrum import db
from asd_mav.cli import main
from asd_mav.reproduce import pi_paper
from asd_mav.reproduce.vibration import VibrationSetup, run_speed


def test_fig1_both_controllers_stabilise_pi_is_better() -> None:
    adp, pi = pi_paper.scalar_fig1()
    assert abs(adp.x[0, -1]) < 1e-2 and abs(pi.x[0, -1]) < 1e-2
    assert np.max(np.abs(pi.x[0])) < 0.5 * np.max(np.abs(adp.x[0]))  # one integrator vs three
    assert_allclose(pi.u[0, -1], -1.0, atol=0.01)  # u → −c/a = −1 cancels the constant


def test_fig2_siso_converges_within_input_range() -> None:
    r = pi_paper.siso_fig2()
    assert np.linalg.norm(r.x[:, -1]) < 1e-2
    assert np.max(np.abs(r.u)) <= 5.0 + 1e-12
    assert "C∝[6.000,5.000,1.000]" in r.summary  # the paper's C = [6, 5, 1]
    assert r.extra["energy"][-1] > 0.0


def test_fig4_f16_output_matrix_and_convergence() -> None:
    r = pi_paper.f16_fig4()
    assert "C[:,0]=[0.6537, 0.6819, 0.2285, -0.2354]" in r.summary  # the paper's first column
    assert np.linalg.norm(r.x[:, -1]) < 1e-2
    assert np.max(np.abs(r.u)) <= math.radians(20.0) + 1e-12


def test_vibration_direction_short_run() -> None:
    """20 s at ϖ = 500: tracked ≥ 30 dB below pi; the paper's band-pass grows between 5-15 s and the end."""
    setup = VibrationSetup()
    pi = run_speed("pi", 500.0, setup, 20.0)
    trk = run_speed("tracked", 500.0, setup, 20.0)
    bp = run_speed("bandpass", 500.0, replace(setup, delay_samples=0), 20.0)  # +0.134 /s, not yet saturated
    assert db(trk.late_rate_amp_rad_s, pi.late_rate_amp_rad_s) < -30.0
    assert bp.late_rate_amp_rad_s > 1.5 * bp.early_rate_amp_rad_s  # windows 5 s apart: e^(0.134·5) ≈ 1.95
    assert_allclose(pi.late_rate_amp_rad_s, 0.1 / 500.0, rtol=0.02)


def test_reproduce_command_writes_pngs(tmp_path: Path) -> None:
    rc = main(["reproduce", "--out", str(tmp_path), "--only", "pi_fig1", "--only", "vib_fig6"])
    assert rc == 0
    assert (tmp_path / "pi_fig1_scalar.png").stat().st_size > 10_000
    assert (tmp_path / "vib_fig6_discretisation.png").stat().st_size > 10_000
    assert main(["reproduce", "--duration", "5"]) == 2
