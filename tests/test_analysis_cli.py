"""``asd-mav analyze`` end to end on logs written through the real writer with the declared topics."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from asd_mav.cli import main
from asd_mav.testing.synthetic import SyntheticFlight, write_synthetic_session

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("cli")
    base = SyntheticFlight(duration_s=5.0, vibration_rad=(0.003, 0.002, 0.0), steps=((2.5, 1, 0.05),))
    quiet = SyntheticFlight(
        duration_s=5.0, vibration_rad=(0.0003, 0.0002, 0.0), steps=((2.5, 1, 0.05),), seed=2
    )
    return {
        "companion": write_synthetic_session(d / "companion.mcap", base),
        "quiet": write_synthetic_session(d / "quiet.mcap", quiet, real_mavlink=False),
        "sitl": write_synthetic_session(d / "sitl.mcap", base, side="sitl"),
    }


def test_table_and_plots(logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "plots"
    assert main(["analyze", str(logs["companion"]), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "rotor frequency        79.58 Hz [ESC_TELEMETRY_1_TO_4 rpm]" in text
    assert "RMS att. error deg" in text and "latency µs" in text and "step pitch" in text
    for name in ("timeseries.png", "spectrum.png", "latency.png"):
        data = (out / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 20_000, name
        assert f"plot: {out / name}" in text


def test_json_metrics_have_the_agreed_keys(logs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", str(logs["companion"]), "--json"]) == 0
    captured = capsys.readouterr()
    d = json.loads(captured.out)
    assert captured.err == ""  # no progress bar with --json
    for key in (
        "rotor_freq_hz",
        "vibration_amplitude",
        "rms_attitude_error_deg",
        "control_effort",
        "latency_us",
    ):
        assert key in d, key
    assert set(d["latency_us"]) >= {"p50", "p99", "max"}
    np.testing.assert_allclose(d["vibration_amplitude"]["roll_deg"], math.degrees(0.003), rtol=0.01)
    np.testing.assert_allclose(d["rotor_freq_hz"], 4775 / 60, rtol=1e-12)
    assert d["attenuation_db"] is None and d["problem"] is None
    (step,) = d["steps"]
    assert step["axis"] == "pitch"


def test_compare_gives_attenuation(logs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", str(logs["quiet"]), "--compare", str(logs["companion"]), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(d["attenuation_db"]["roll"], 20.0, atol=0.1)
    np.testing.assert_allclose(d["attenuation_db"]["pitch_rate"], 20.0, atol=0.1)
    assert d["compare_path"] == str(logs["companion"])
    assert main(["analyze", str(logs["quiet"]), "--compare", str(logs["companion"])]) == 0
    out = capsys.readouterr().out
    assert f"attenuation vs {logs['companion']} (reference" in out and "angle dB" in out


def test_sitl_log_and_given_rotor_frequency(
    logs: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["analyze", str(logs["sitl"]), "--json", "--rotor-freq-hz", "79.577"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["kind"] == "sitl" and d["rotor_freq_source"] == "given" and d["vibration_source"] == "true"
    np.testing.assert_allclose(d["vibration_amplitude"]["pitch_deg"], math.degrees(0.002), rtol=0.01)


def test_missing_and_bad_input_are_one_clear_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", str(tmp_path / "none.mcap")]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"asd-mav analyze: error: {tmp_path / 'none.mcap'}: no such log file"
    (tmp_path / "junk.mcap").write_text("junk")
    assert main(["analyze", str(tmp_path / "junk.mcap")]) == 2
    assert "junk.mcap: not an MCAP file" in capsys.readouterr().err
    assert main(["analyze", str(tmp_path / "junk.mcap"), "--rotor-freq-hz", "-3"]) == 2
    assert "--rotor-freq-hz" in capsys.readouterr().err


def test_truncated_log_is_analysed_as_far_as_it_goes(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    raw = logs["companion"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[: int(len(raw) * 0.6)])
    assert main(["analyze", str(cut), "--json"]) == 0
    captured = capsys.readouterr()
    d = json.loads(captured.out)
    assert "cut.mcap" in d["problem"] and "warning" in captured.err
    assert 1.0 < d["duration_s"] < 4.5
    np.testing.assert_allclose(d["vibration_amplitude"]["roll_deg"], math.degrees(0.003), rtol=0.01)
