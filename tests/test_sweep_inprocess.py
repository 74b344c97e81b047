"""The in-process flight: the real companion against the SITL's own runner over an in-memory link."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from asd_mav.evaluate.metrics import measure
from asd_mav.evaluate.runner import SKIP_S
from asd_mav.mcaplog.reader import load_topics
from asd_mav.sweep.flight import FlightTask, Mode, fly_task, plan_for, sitl_config_for, write_replay
from asd_mav.sweep.inprocess import fly_inprocess
from asd_mav.sweep.sample import draw_sample
from asd_mav.sweep.spec import DEFAULT_SPEC, load_spec

#: what differs between two flights of one sample: where, how long, and where the logs went
RUN_COLUMNS = {"wall_s", "logs", "host"}


def test_a_flight_is_reproduced_and_keeps_its_logs_when_asked(tmp_path: Path) -> None:
    s = draw_sample(load_spec(DEFAULT_SPEC), 4)
    task = FlightTask("vib_w500/tracked/4", "tracked", "vib_w500", 3.0, 4, s.seed, s.values, Mode.INPROCESS)
    lean = fly_task(task)
    kept = fly_task(dataclasses.replace(task, keep_logs=True, log_dir=str(tmp_path)))
    assert lean["outcome"] == "completed" and lean["stable"], lean["problem"]
    assert lean["seed"] == s.seed != 1  # the sample's noise seed, what a replay needs
    assert lean["lockstep_timeouts"] == 0.0
    assert 7.0 < lean["sim_time_s"] < 10.0  # 3 s scenario + take-off, settle, braking, landing, disarm
    for k, v in lean.items():  # the same flight, bit for bit, whether or not its logs are kept
        if k not in RUN_COLUMNS:
            assert v == kept[k] or (isinstance(v, float) and math.isnan(v) and math.isnan(kept[k])), k
    assert lean["logs"] == ""
    logs = Path(kept["logs"])
    assert logs == tmp_path / "vib_w500" / "tracked" / "4"
    comp = load_topics(logs / "companion.mcap", {"/mavlink/out/SET_ACTUATOR_CONTROL_TARGET": ["time_usec"]})
    steps = comp.topic("/mavlink/out/SET_ACTUATOR_CONTROL_TARGET")["time_usec"]
    # one setpoint per 500 Hz sample from boot (the SITL streams at the companion's rate), none twice after
    # the frozen start (where the SITL may resend its t = 0 sample)
    moving = steps[steps > 0].tolist()
    assert len(moving) == len(set(moving))
    assert abs(len(steps) - 500 * lean["sim_time_s"]) < 0.02 * 500 * lean["sim_time_s"]
    truth = load_topics(logs / "sitl.mcap", {"/sitl/truth": ["rate_rad_s"]}).topic("/sitl/truth")
    assert abs(len(truth["rate_rad_s"]) - 1000 * lean["sim_time_s"]) < 5  # truth at 1 kHz
    assert (logs / "sample.toml").is_file()


def test_the_records_kept_in_memory_measure_as_the_logs_do(tmp_path: Path) -> None:
    """A flight's metrics from its in-memory records equal, bit for bit, those read from its MCAP logs."""
    s = draw_sample(load_spec(DEFAULT_SPEC), 2)
    plan = plan_for("tracked", "vib_w500", 3.0)
    cfg = sitl_config_for(plan, s.as_dict(), "tracked")
    r = fly_inprocess(plan, cfg, s.seed, tmp_path, keep_logs=True)
    assert r.companion_log is not None and r.sitl_log is not None
    dur, out = plan.scenario.duration_s, r.companion.outcome.value
    args = ("vib_w500", "tracked", dur, out, r.companion.phases, r.companion_log, r.sitl_log)
    from_logs = measure(*args, skip_s=SKIP_S, analyze_logs=False)
    from_memory = measure(*args, skip_s=SKIP_S, analyze_logs=False, columns=r.columns)
    assert from_logs.problem is None and math.isfinite(from_logs.vib_late_rad_s)
    for f in dataclasses.fields(from_logs):
        a, b = getattr(from_memory, f.name), getattr(from_logs, f.name)
        assert a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b)), f.name
    lean = fly_inprocess(plan, cfg, s.seed, tmp_path / "lean")
    assert lean.companion_log is None and lean.sitl_log is None and not (tmp_path / "lean").exists()
    for got, want in ((lean.columns.truth, r.columns.truth), (lean.columns.controller, r.columns.controller)):
        assert got.keys() == want.keys()
        for k in got:  # the same flight without its logs
            np.testing.assert_array_equal(got[k], want[k], err_msg=k)


def test_a_jittery_link_is_the_same_flight_in_process_and_over_udp(tmp_path: Path) -> None:
    """``link_jitter_s`` (p99 5 ms) reaches the SITL both ways: its log shows each setpoint taking effect
    U1 + U2 after its sample (median ≈ 2.7 ms, not 0 as without), and the two flights are one flight (the
    wire's float32 rounding apart; a UDP flight may start one sample late on a loaded machine, and is then
    only near)."""
    s = draw_sample(load_spec(DEFAULT_SPEC), 1)
    values = (*((k, v) for k, v in s.values if k != "link_jitter_s"), ("link_jitter_s", 0.0027))
    rows = {}
    for mode in Mode:
        task = FlightTask(
            "vib_w500/pi/1", "pi", "vib_w500", 3.0, 1, s.seed, values, mode, True, str(tmp_path / mode.value)
        )
        rows[mode] = row = fly_task(task)
        assert row["outcome"] == "completed", row["problem"]
        log = next(Path(str(row["logs"])).glob("*sitl.mcap"))  # (over UDP the logs' names carry a stamp)
        applied = load_topics(log, {"/sitl/applied": ["delay_us"]})
        delays = applied.topic("/sitl/applied")["delay_us"]
        assert len(delays) > 1500 and abs(float(np.median(delays)) - 2700.0) < 200.0, mode
    u, i = rows[Mode.UDP], rows[Mode.INPROCESS]
    tilt_u, tilt_i = float(u["rms_tilt_error_deg"]), float(i["rms_tilt_error_deg"])
    assert math.isfinite(tilt_u) and math.isfinite(tilt_i)
    if float(u["window_start_s"]) == float(i["window_start_s"]):
        assert abs(20 * math.log10(float(u["vib_late_rad_s"]) / float(i["vib_late_rad_s"]))) < 0.05
        assert tilt_u == pytest.approx(tilt_i, rel=0.005)
    else:
        assert tilt_u == pytest.approx(tilt_i, rel=0.02)


def test_a_worst_sample_flies_again_from_its_replay_command(tmp_path: Path) -> None:
    """The command a sweep's summary prints for a sample (``write_replay`` from the row) flies that sample
    again: the SITL's truth is the in-process flight's, to the wire's float32 rounding (a UDP flight may
    start one sample late on a loaded machine: then against the truth 2 ms later)."""
    s = draw_sample(load_spec(DEFAULT_SPEC), 6)
    task = FlightTask(
        "vib_w500/pi/6", "pi", "vib_w500", 2.0, 6, s.seed, s.values, Mode.INPROCESS, True, str(tmp_path)
    )
    row = fly_task(task)
    assert row["outcome"] == "completed", row["problem"]
    from_row = dataclasses.replace(task, seed=int(row["seed"]), keep_logs=False)
    cmd = write_replay(from_row, tmp_path / "replay").split()
    assert cmd[:2] == ["asd-mav", "sim"]
    out = tmp_path / "again"
    done = subprocess.run(
        [sys.executable, "-m", "asd_mav.cli", *cmd[1:], "--out", str(out), "--json"],
        capture_output=True, text=True, timeout=240, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    want = load_topics(Path(str(row["logs"])) / "sitl.mcap", {"/sitl/truth": ["t_ns", "euler_rad"]})
    got = load_topics(next(out.glob("*sitl.mcap")), {"/sitl/truth": ["t_ns", "euler_rad"]})
    a, b = want.topic("/sitl/truth"), got.topic("/sitl/truth")
    n = min(len(a["t_ns"]), len(b["t_ns"])) - 10
    assert n > 5000
    assert a["t_ns"][0] == b["t_ns"][0]
    ea, eb = np.asarray(a["euler_rad"])[:n], np.asarray(b["euler_rad"])
    worst = min(float(np.abs(ea - eb[k : k + n]).max()) for k in (0, 2))  # (truth at 1 kHz: 2 = one sample)
    assert worst < 1e-5  # rad; another noise seed moves the attitude by ~1e-4
