"""``asd-mav analyze`` shows the loop-delay distribution of ``/sitl/applied`` (p50, p99, max, share later than
one period), read from a SITL log written by the real MCAP writer with the declared schema."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from asd_mav.analysis.metrics import loop_delay
from asd_mav.cli import main
from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.reader import load_topics
from asd_mav.mcaplog.writer import SessionLog

PERIOD_US = 2000


def _delays_us(n: int, seed: int) -> np.ndarray:
    """0.4–0.6 ms mostly, 3 % at 2.5 ms (later than one period), one stall of 22 ms."""
    rng = np.random.default_rng(seed)
    d = rng.integers(400, 601, size=n)
    late = rng.choice(n, size=n * 3 // 100, replace=False)
    d[late] = 2500
    d[n // 2] = 22_000
    return d


def _write_sitl_log(path: Path, delays_us: np.ndarray) -> Path:
    with SessionLog(path, metadata={"component": "sitl"}) as log:
        for k, d in enumerate(delays_us):
            t_us = 1_000_000 + k * PERIOD_US
            t_ns = t_us * 1000
            log.write(
                T.SITL_TRUTH,
                {"t_ns": t_ns, "euler_rad": [0.0, 0.0, 0.0], "rate_rad_s": [0.0, 0.0, 0.0],
                 "rotor_speed_rad_s": [500.0] * 4},
                publish_time_ns=t_ns,
            )  # fmt: skip
            log.write(
                T.SITL_APPLIED,
                {"kind": "actuator", "answers_us": t_us, "applied_us": t_us + int(d), "delay_us": int(d)},
                publish_time_ns=(t_us + int(d)) * 1000,
            )
    return path


def test_loop_delay_figures() -> None:
    d = _delays_us(2000, 1)
    answers = 1_000_000 + PERIOD_US * np.arange(len(d))
    s = loop_delay(d, answers)
    assert s["n"] == 2000
    assert s["period_ms"] == pytest.approx(2.0)
    assert 0.45 <= float(s["p50_ms"]) <= 0.55
    assert float(s["p99_ms"]) == pytest.approx(2.5)
    assert float(s["max_ms"]) == pytest.approx(22.0)
    assert float(s["late_share"]) == pytest.approx(61 / 2000)  # the 3 % at 2.5 ms and the stall
    assert loop_delay(np.zeros(0), np.zeros(0)) == {}


def test_the_schema_is_the_declared_one(tmp_path: Path) -> None:
    path = _write_sitl_log(tmp_path / "sitl.mcap", _delays_us(300, 2))
    data = load_topics(path, {T.SITL_APPLIED: None}, workers=1).topic(T.SITL_APPLIED)
    assert set(T.SITL_APPLIED_FIELDS) <= set(data)
    assert np.all(data["applied_us"] - data["answers_us"] == data["delay_us"])


def test_analyze_prints_and_reports_the_distribution(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _write_sitl_log(tmp_path / "sitl.mcap", _delays_us(2000, 3))
    assert main(["analyze", str(path)]) == 0
    text = capsys.readouterr().out
    line = next(x for x in text.splitlines() if "loop delay ms" in x)
    assert "p99 2.5" in line and "max 22" in line and "(2 ms)" in line and "2000 setpoints" in line
    assert main(["analyze", str(path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    ld = report["loop_delay"]
    assert ld["n"] == 2000 and math.isclose(ld["max_ms"], 22.0)
    assert 0.02 < ld["late_share"] < 0.04


def test_a_log_without_the_topic_has_no_distribution(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "sitl.mcap"
    with SessionLog(path, metadata={"component": "sitl"}) as log:
        for k in range(200):
            t_ns = (1_000_000 + k * PERIOD_US) * 1000
            log.write(
                T.SITL_TRUTH,
                {"t_ns": t_ns, "euler_rad": [0.0, 0.0, 0.0], "rate_rad_s": [0.0, 0.0, 0.0]},
                publish_time_ns=t_ns,
            )
    assert main(["analyze", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["loop_delay"] == {}
    assert main(["analyze", str(path)]) == 0
    assert "loop delay" not in capsys.readouterr().out
