"""Lockstep is bit-identical: the same seed, command and code fly the same flight through the real SITL.

``asd-mav sim``'s path (``run_sim``: SITL subprocess in lockstep, companion over loopback UDP), twice with one
seed and once with another. The SITL truth payloads must match byte for byte, and the companion's
``/controller`` records field for field apart from the wall-clock ones (latency), which are not part of the
simulated-time record.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import pytest
from mcap.reader import make_reader

from asd_mav.companion.app import Outcome
from asd_mav.companion.setup import make_plan
from asd_mav.companion.sim import SimOptions, SimResult, run_sim
from asd_mav.mcaplog.topics import WALL_FIELD

pytestmark = pytest.mark.slow

#: /controller fields measured on the wall clock: they differ between runs by nature
WALL_FIELDS = ("latency_us", "deadline_miss", "hold_us")  # (payloads() drops the writer's WALL_FIELD itself)


def fly(out: Path, seed: int) -> SimResult:
    plan = make_plan(controller="tracked", scenario="vib_w500", duration_s=0.6)
    fl = dataclasses.replace(plan.config.flight, takeoff_altitude_m=0.3, settle_s=0.3)
    plan = dataclasses.replace(plan, config=dataclasses.replace(plan.config, flight=fl))
    res = run_sim(plan, SimOptions(out, seed=seed, max_wall_s=100.0))
    assert res.companion.outcome is Outcome.COMPLETED, res.companion.text
    assert res.sitl_returncode == 0, res.sitl_stderr[-2000:]
    return res


def payloads(path: Path, topic: str) -> list[tuple[int, bytes]]:
    """(publish time ns, raw message bytes without the wall-clock field the writer appends) of every message
    on ``topic``, in log order."""
    tail = re.compile(rb',?"%s":\d+\}$' % WALL_FIELD.encode())
    with open(path, "rb") as f:
        msgs = make_reader(f).iter_messages(topics=[topic])
        return [(m.publish_time, tail.sub(b"}", m.data)) for _, _, m in msgs]


def commands(path: Path) -> list[tuple[int, dict[str, object]]]:
    out = []
    for t, data in payloads(path, "/controller"):
        rec = json.loads(data)
        for k in WALL_FIELDS:
            rec.pop(k)
        out.append((t, rec))
    return out


def test_same_seed_twice_is_bit_identical_and_another_seed_differs(tmp_path: Path) -> None:
    a, b, c = fly(tmp_path / "a", 3), fly(tmp_path / "b", 3), fly(tmp_path / "c", 4)
    truth_a, truth_b = payloads(a.sitl_log, "/sitl/truth"), payloads(b.sitl_log, "/sitl/truth")
    assert len(truth_a) > 2000  # 1 kHz truth over the whole flight (≈ 2.5 s)
    assert len(truth_a) == len(truth_b)
    first_diff = next((i for i, (x, y) in enumerate(zip(truth_a, truth_b, strict=True)) if x != y), None)
    assert first_diff is None, f"truth differs from t = {truth_a[first_diff][0] / 1e9:.4f} s"
    ctrl_a, ctrl_b = commands(a.companion_log), commands(b.companion_log)
    assert len(ctrl_a) > 500 and ctrl_a == ctrl_b  # 500 Hz over ≈ 1.7 s armed
    assert a.companion.phases == b.companion.phases
    # a different seed: different sensor noise, so a different flight
    truth_c = payloads(c.sitl_log, "/sitl/truth")
    armed = [i for i, (_, d) in enumerate(truth_a) if json.loads(d)["armed"]]
    assert armed and truth_c[armed[-1]] != truth_a[armed[-1]]
    assert commands(c.companion_log) != ctrl_a
