"""Real time: a setpoint that would reach the vehicle sooner than ``release_delay_us`` after its sample is
held and sent to arrive then (TIMESYNC's request leg), so the commands take effect a fixed time after their
samples. The companion against the real SITL process in real time over loopback UDP; what the SITL logged
as applied (``/sitl/applied``, its own clock at each setpoint's arrival) is the judge. Only what load cannot
cause is asserted: load makes setpoints late, never early."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from sitl_helpers import read_mcap

from asd_mav.companion.app import RELEASE_MARGIN_S, Outcome
from asd_mav.companion.setup import make_plan
from asd_mav.companion.sim import SimOptions, run_sim

pytestmark = pytest.mark.slow

RELEASE_US = 1500.0
SP_TOPIC = "/mavlink/out/SET_ACTUATOR_CONTROL_TARGET"
TS_TOPIC = "/mavlink/out/TIMESYNC"


def _fly(tmp_path: Path, release_us: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(SITL applied delays µs, companion delay_est_us) of a short real-time hover, for the samples the
    companion answered knowing the delay (once TIMESYNC says the vehicle clock runs in real time); and for
    each TIMESYNC request sent after the first known delay, how long after the setpoint before it (µs)."""
    plan = make_plan(scenario="hover", duration_s=2.0)
    fl = dataclasses.replace(plan.config.flight, takeoff_altitude_m=0.5, settle_s=0.3)
    cfg = dataclasses.replace(plan.config, flight=fl, release_delay_us=release_us)
    res = run_sim(dataclasses.replace(plan, config=cfg), SimOptions(tmp_path, seed=3, lockstep=False))
    assert res.companion.outcome is Outcome.COMPLETED, res.companion.text
    applied = read_mcap(res.sitl_log, ["/sitl/applied"])["/sitl/applied"]
    out = read_mcap(res.companion_log, ["/controller", SP_TOPIC, TS_TOPIC])
    known = {
        c["t_ns"] // 1000: c["delay_est_us"]
        for _, c in out["/controller"]
        if c.get("delay_est_us") is not None
    }
    pairs = [(a["delay_us"], known[a["answers_us"]]) for _, a in applied if a["answers_us"] in known]
    d, est = np.array(pairs, dtype=float).T
    sent = sorted(
        (m["_wall_ns"], topic == TS_TOPIC, m.get("time_usec", 0))
        for topic in (SP_TOPIC, TS_TOPIC)
        for _, m in out[topic]
    )
    first = min(known)
    after, last_sp = [], None
    for wall, is_ts, t_us in sent:
        if not is_ts:
            last_sp = (wall, t_us)
        elif last_sp is not None and last_sp[1] >= first:
            after.append((wall - last_sp[0]) / 1e3)
    return d, est, np.array(after)


def test_held_setpoints_take_effect_no_sooner_than_the_release_delay(tmp_path: Path) -> None:
    d, est, after = _fly(tmp_path / "held", RELEASE_US)
    assert len(d) > 500
    # the controller is told the delay it will have: the release delay (or later, for a late release) for
    # those held, and only what would arrive later than the release delay less the margin is not held
    assert np.all(est >= RELEASE_US - RELEASE_MARGIN_S * 1e6 - 1e-6)
    assert np.any(est == RELEASE_US)
    # none noticeably early: the hold is judged by TIMESYNC, and an early one would be a wrong clock
    assert np.mean(d < RELEASE_US - 300.0) < 0.02
    assert np.median(d) >= RELEASE_US - 150.0
    # TIMESYNC requests go in a hold, not just after a setpoint (where the vehicle is busy with it): a
    # period after the last setpoint less its hold, ≈ 0.5 ms plus the step; sent from the loop, ≈ 0.1 ms
    assert len(after) >= 5
    assert np.median(after) > 300.0


def test_without_a_release_delay_setpoints_go_at_once(tmp_path: Path) -> None:
    d, est, _ = _fly(tmp_path / "once", 0.0)
    assert len(d) > 500 and not np.any(est == RELEASE_US)
    # what the held flight's bound is measured against: here setpoints do take effect that early
    assert np.mean(d < RELEASE_US - 300.0) > 0.05
