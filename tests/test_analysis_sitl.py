"""`asd-mav analyze` on real logs: the companion flies the real SITL (lockstep, vibration airframe)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from asd_mav.cli import main
from asd_mav.companion.setup import make_plan
from asd_mav.companion.sim import SimOptions, run_sim

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Path]]:
    """Two short lockstep flights (PI, band-pass) with first-harmonic lift fluctuation: (companion, SITL)."""
    d = tmp_path_factory.mktemp("sitlflight")
    scenario = d / "vib_hover.toml"
    scenario.write_text(
        'name = "vib_hover"\ndescription = "hover with lift fluctuation"\nduration_s = 3.0\n\n'
        f'[plant]\nairframe = "{ROOT / "configs" / "airframes" / "vibration.toml"}"\n'
    )
    out: dict[str, tuple[Path, Path]] = {}
    for controller in ("pi", "bandpass"):
        plan = make_plan(scenario=scenario, controller=controller)
        res = run_sim(plan, SimOptions(out_dir=d / controller, seed=1, max_wall_s=90.0))
        assert res.sitl_returncode == 0, res.sitl_stderr[-2000:]
        out[controller] = (res.companion_log, res.sitl_log)
    return out


def _analyze(capsys: pytest.CaptureFixture[str], *args: str) -> dict[str, object]:
    assert main(["analyze", *args, "--json"]) == 0
    d: dict[str, object] = json.loads(capsys.readouterr().out)
    return d


def test_companion_and_sitl_logs_of_a_real_flight(
    flights: dict[str, tuple[Path, Path]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    comp_log, sitl_log = flights["pi"]
    comp = _analyze(capsys, str(comp_log), "--out", str(tmp_path))
    sitl = _analyze(capsys, str(sitl_log))
    assert comp["kind"] == "companion" and sitl["kind"] == "sitl"
    assert comp["problem"] is None and sitl["problem"] is None  # both closed cleanly
    # hover rotor speed ≈ 500 rad/s: ESC rpm (companion) and truth (SITL) agree
    assert isinstance(comp["rotor_freq_hz"], float) and isinstance(sitl["rotor_freq_hz"], float)
    np.testing.assert_allclose(comp["rotor_freq_hz"], 500 / (2 * math.pi), rtol=0.05)
    np.testing.assert_allclose(comp["rotor_freq_hz"], sitl["rotor_freq_hz"], rtol=0.01)
    vc, vs = comp["vibration_amplitude"], sitl["vibration_amplitude"]
    assert isinstance(vc, dict) and isinstance(vs, dict)
    assert vs["roll_rate_deg_s"] > 0.01  # the lift fluctuation shakes the body at the rotor frequency
    # the gyro stream the companion received sees the true vibration (plus sensor noise)
    np.testing.assert_allclose(vc["roll_rate_deg_s"], vs["roll_rate_deg_s"], rtol=0.3)
    lat = comp["latency_us"]
    assert isinstance(lat, dict) and lat["n"] > 100 and 0 < lat["p50"] <= lat["p99"] <= lat["max"]
    rms = comp["rms_attitude_error_deg"]
    assert isinstance(rms, dict) and all(math.isfinite(v) and v < 5.0 for v in rms.values())
    assert isinstance(comp["control_effort"], dict) and comp["control_effort"]["total"] > 0
    assert sitl["rejected_inputs"] == 0
    for name in ("timeseries.png", "spectrum.png", "latency.png"):
        assert (tmp_path / name).stat().st_size > 20_000


def test_compare_two_real_flights(
    flights: dict[str, tuple[Path, Path]], capsys: pytest.CaptureFixture[str]
) -> None:
    (bp_comp, bp_sitl), (pi_comp, pi_sitl) = flights["bandpass"], flights["pi"]
    bp = _analyze(capsys, str(bp_sitl))
    pi = _analyze(capsys, str(pi_sitl))
    cmp_true = _analyze(capsys, str(bp_sitl), "--compare", str(pi_sitl))
    att = cmp_true["attenuation_db"]
    assert isinstance(att, dict)
    vb, vp = bp["vibration_amplitude"], pi["vibration_amplitude"]
    assert isinstance(vb, dict) and isinstance(vp, dict)
    for axis in ("roll", "pitch"):
        expect = 20 * math.log10(vp[f"{axis}_rate_deg_s"] / vb[f"{axis}_rate_deg_s"])
        np.testing.assert_allclose(att[f"{axis}_rate"], expect, atol=1e-9)
    extra = cmp_true["extra"]
    assert isinstance(extra, dict) and extra["attenuation_source"] == "true"
    cmp_meas = _analyze(capsys, str(bp_comp), "--compare", str(pi_comp))
    att_m = cmp_meas["attenuation_db"]
    assert isinstance(att_m, dict) and math.isfinite(att_m["roll_rate"])
    assert isinstance(cmp_meas["extra"], dict) and cmp_meas["extra"]["attenuation_source"] == "measured"
