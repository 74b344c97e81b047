"""The companion against odd IMU stamps (scripted autopilot on real loopback UDP): an outlier far ahead is
rejected and counted, a real gap is flown through, vehicle time going back for good (a restart) is a FAULT."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from test_companion_faults import Rig

from asd_mav.companion.app import Outcome, Phase
from asd_mav.link.clock import OUTLIER_SAMPLES

PERIOD_US = 2000  # the rig's sample period


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    r = Rig(tmp_path)
    yield r
    r.close()


def flying(rig: Rig) -> None:
    rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
    for _ in range(10):
        rig.step()


def imu_at(rig: Rig, t_us: int) -> None:
    """One HIGHRES_IMU stamped ``t_us`` (the fake's own clock is left alone)."""
    f = rig.fake
    keep = f.time_us
    f.time_us = t_us
    f.imu((0.0, 0.0, 0.0))
    f.time_us = keep
    while rig.comp.poll(0.0) and rig._pending():
        pass
    f.pump()


@pytest.mark.parametrize(
    ("ahead_us", "held"), [(10**9, 0), (400_000, OUTLIER_SAMPLES - 1)], ids=["1000s-ahead", "0.4s-ahead"]
)
def test_one_sample_far_ahead_is_an_outlier_and_the_controller_keeps_stepping(
    rig: Rig, ahead_us: int, held: int
) -> None:
    """Far ahead (beyond ``time_jump_max_s``) the next sample shows it an outlier; closer ahead it was a late
    sample until ``OUTLIER_SAMPLES`` samples went on behind it, ``held`` of them answered without a step."""
    flying(rig)
    t0 = rig.fake.time_us
    imu_at(rig, t0 + ahead_us)
    fed = len(rig.ctrl.samples)
    for _ in range(20):
        rig.step()
    samples = rig.ctrl.samples[fed:]
    stepped = sorted({round((s.t_s * 1e6 - t0) / PERIOD_US) for s in samples})
    assert stepped == list(range(1 + held, 21))  # every real sample after the outlier, in order
    assert sum(s.dt_s for s in samples) == pytest.approx(20 * PERIOD_US / 1e6, abs=1e-9)  # the held: a gap
    assert rig.comp.rejected == {"HIGHRES_IMU:future_time": 1}
    assert rig.comp.phase is Phase.TAKEOFF  # the flight sequence did not jump ahead on the forged time
    assert rig.ctrl.samples[-1].t_s == pytest.approx(rig.fake.time_us / 1e6, abs=1e-9)
    assert rig.comp.poll(0.0)  # still flying


def test_a_real_gap_beyond_the_jump_bound_is_flown_through_as_a_late_sample(rig: Rig) -> None:
    flying(rig)
    fed = len(rig.ctrl.samples)
    late = rig.comp.late_samples
    rig.step(dt_us=1_500_000)  # 1.5 s without samples, then the stream goes on from there
    rig.step()
    rig.step()
    assert rig.comp.late_samples == late + 1
    assert len(rig.ctrl.samples) == fed + 2  # the first sample after the gap waits for confirmation
    assert rig.comp.rejected == {}


def test_vehicle_time_going_back_for_good_stops_commanding_and_fails(rig: Rig) -> None:
    flying(rig)
    sent = len(rig.setpoints())
    rig.fake.time_us = 0  # the autopilot restarted: its clock starts again
    for _ in range(8):
        rig.step()
    res = rig.comp.result()
    assert res.outcome is Outcome.FAULT and res.exit_code == 1
    assert "went back" in res.text
    assert len(rig.setpoints()) == sent + rig.comp.cfg.clock_back_samples - 1  # then nothing more
    assert not rig.comp.poll(0.0)


def test_samples_reordered_by_the_link_are_never_stepped_backwards(rig: Rig) -> None:
    """Link jitter (±2 ms on 2 ms samples, as `test_hardening_link`) delays three samples so that the next one
    arrives first (an 8 ms jump: a late sample, stepped); the delayed ones then arrive 2–6 ms behind it: old,
    answered without a step, not called outliers; the stream goes on. (A sample more than 3 periods behind a
    late one still marks it an outlier: the spoof tests.)"""
    flying(rig)
    t0 = rig.fake.time_us
    fed = len(rig.ctrl.samples)
    for dt in (8_000, 2_000, 4_000, 6_000, 10_000, 12_000):
        imu_at(rig, t0 + dt)
    stepped = [round(s.t_s * 1e6) for s in rig.ctrl.samples[fed:]]
    assert stepped == [t0 + 8_000, t0 + 10_000, t0 + 12_000]
    assert "HIGHRES_IMU:future_time" not in rig.comp.rejected
    assert rig.comp.late_samples >= 1
