"""``asd-mav design`` on a general (A0, B) config: the bundled PI-paper examples and a random MIMO pair."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from asd_mav.cli import main
from asd_mav.design.model_config import DESIGNS_DIR, bundled_design, load_design_config, run_design
from asd_mav.errors import ConfigError

DOUBLE = "A0 = [[0.0, 1.0], [0.0, 0.0]]\nB = [[0.0], [1.0]]\n"  # a double integrator
PAPER_F16_C = np.array([[0.6537, -0.5473], [0.6819, 0.7985], [0.2285, 0.1961], [-0.2354, 0.1561]])


def design_json(capsys: pytest.CaptureFixture[str], path: Path) -> dict[str, object]:
    assert main(["design", "--config", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def toml_matrix(a: np.ndarray) -> str:
    return "[" + ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in a) + "]"


def test_f16_config_gives_the_papers_c_and_the_pi_gains(capsys: pytest.CaptureFixture[str]) -> None:
    r = design_json(capsys, DESIGNS_DIR / "f16.toml")
    c = np.array(r["C"])
    assert_allclose(c, PAPER_F16_C, atol=1e-3)  # the paper prints 4 digits
    assert float(r["C_difference"]) < 1e-4  # type: ignore[arg-type]
    assert_allclose(r["closed_loop_eigenvalues"], [-1, -2, -3, -4], atol=1e-4)
    # eq. (31): kp = (CᵀB)⁻¹/ε, ki = (CᵀB)⁻¹Λ/ε with ε = 0.2, Λ ≈ diag(1, 2)
    b = np.array(r["B"])
    ctb_inv = np.linalg.inv(c.T @ b)
    assert_allclose(r["kp"], ctb_inv / 0.2, rtol=1e-9)
    assert_allclose(r["ki"], ctb_inv @ np.array(r["Lambda"]) / 0.2, rtol=1e-9)
    assert_allclose(np.diag(np.array(r["Lambda"])), [1.0, 2.0], atol=1e-4)


@pytest.mark.parametrize(
    ("name", "c_paper", "kp"),
    [("scalar", [[1.0]], 3.0), ("siso", [[6.0], [5.0], [1.0]], 1.0 / (0.1 * 1.0 / np.sqrt(62.0)))],
)
def test_scalar_and_siso_configs_match_the_paper(name: str, c_paper: list[list[float]], kp: float) -> None:
    d = run_design(bundled_design(name))
    e = np.array(c_paper) / np.linalg.norm(c_paper)
    assert_allclose(d.C, e, atol=1e-12)
    assert_allclose(d.Lambda, [[1.0]], atol=1e-12)  # output eigenvalue −1 in both
    # kp = 1 / (ε CᵀB): 3 for the scalar (ε = 1/3), 1/(0.1 · 1/√62) for the SISO chain (CᵀB = 1/√62)
    from asd_mav.design.filters import pi_gains

    assert_allclose(pi_gains(d, bundled_design(name).epsilon_s).kp, [[kp]], rtol=1e-9)


def test_random_controllable_5_state_2_input_places_its_poles_to_1e_9(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(2024)
    a0, b = rng.normal(size=(5, 5)), rng.normal(size=(5, 2))
    poles = [-1.0, -2.0, -3.5, -5.0, -8.0]
    path = tmp_path / "random.toml"
    path.write_text(
        f"A0 = {toml_matrix(a0)}\nB = {toml_matrix(b)}\neigenvalues = {poles}\nepsilon_s = 0.1\n"
    )
    r = design_json(capsys, path)
    k = np.array(r["K"])
    assert_allclose(np.sort(np.linalg.eigvals(a0 + b @ k.T).real), sorted(poles), rtol=0, atol=1e-9)
    assert_allclose(np.linalg.eigvals(a0 + b @ k.T).imag, 0.0, atol=1e-9)
    c, lam = np.array(r["C"]), np.array(r["Lambda"])
    assert_allclose(c.T @ (a0 + b @ k.T), -lam @ c.T, atol=1e-9)  # Cᵀ A = −Λ Cᵀ
    assert_allclose(np.diag(lam), [1.0, 2.0], atol=1e-9)  # the first two chosen poles are the outputs
    assert abs(np.linalg.det(c.T @ b)) > 1e-6


@pytest.mark.parametrize(
    ("body", "field", "problem"),
    [
        ("A0 = [[0.0, 1.0], [0.0]]\nB = [[0.0], [1.0]]\nK = [[-1.0], [-1.0]]", "A0[1]", "1 elements"),
        ("A0 = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\nB = [[0.0], [1.0]]\nK = [[-1.0], [-1.0]]", "A0", "2×2"),
        ("A0 = [[0.0, 1.0], [0.0, 0.0]]\nB = [[0.0], [1.0], [0.0]]\nK = [[-1.0], [-1.0]]", "B", "2×1"),
        ("A0 = [[0.0, 1.0], [0.0, 0.0]]\nB = [[1.0], [0.0]]\nK = [[-1.0], [-1.0]]", "B", "not controllable"),
        (DOUBLE + "K = [[-1.0, 2.0], [-1.0, 0.0]]", "K", "2×1"),
        (DOUBLE + "eigenvalues = [-1.0]", "eigenvalues", "2 elements"),
        (DOUBLE + "eigenvalues = [-1.0, 2.0]", "eigenvalues", "negative"),
        (DOUBLE, "K", "exactly one of K or eigenvalues"),
        (DOUBLE + "K = [[1.0], [1.0]]", "K", "not stable"),
        (
            DOUBLE + "eigenvalues = [-1.0, -2.0]\noutput_eigenvalues = [-3.0]",
            "output_eigenvalues",
            "not a closed-loop eigenvalue",
        ),
    ],
)
def test_bad_configs_name_the_field(tmp_path: Path, body: str, field: str, problem: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(body + "\nepsilon_s = 0.1\n")
    with pytest.raises(ConfigError) as info:
        run_design(load_design_config(path))
    assert info.value.field == field and problem in info.value.problem and info.value.source == str(path)
    assert main(["design", "--config", str(path)]) == 2  # the CLI reports it as one line


def test_reproduce_flies_the_bundled_designs() -> None:
    from asd_mav.reproduce.pi_paper import f16_fig4

    d = run_design(bundled_design("f16"))
    r = f16_fig4(duration_s=2.0)
    assert f"C[:,0]={np.round(d.C[:, 0], 4).tolist()}" in r.summary
