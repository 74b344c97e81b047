"""The companion against the real SITL process over loopback UDP in lockstep (``asd-mav sim``'s path).

Judged on the SITL's truth log (``/sitl/truth``), not on what the companion believes.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from asd_mav.cli import main
from asd_mav.companion.app import Companion, Outcome
from asd_mav.companion.setup import StopOnSignal, make_plan
from asd_mav.companion.sim import SimOptions, SimResult, run_sim, sitl_command, stop_process, with_duration
from asd_mav.link import LinkFault
from asd_mav.link.transport import UdpTransport
from asd_mav.mcaplog.reader import load_topics
from asd_mav.testing.procs import children_running

pytestmark = pytest.mark.slow


def fly(
    tmp_path: Path, scenario: str, output: str = "actuator", payload_kg: float | None = None
) -> SimResult:
    plan = make_plan(scenario=scenario, output=output)
    res = run_sim(plan, SimOptions(tmp_path, seed=7, payload_kg=payload_kg, max_wall_s=90.0))
    assert res.companion.outcome is Outcome.COMPLETED, res.companion.text
    assert res.sitl_returncode == 0, res.sitl_stderr[-2000:]
    return res


def scenario_window(res: SimResult) -> tuple[float, float]:
    phases = dict(res.companion.phases)
    return phases["scenario"], phases["land"]


def truth(res: SimResult) -> dict[str, np.ndarray]:
    cols = load_topics(res.sitl_log, {"/sitl/truth": ["euler_rad", "pos_ned_m"]}).topic("/sitl/truth")
    return {"t": cols["t_pub_ns"] / 1e9, "euler": cols["euler_rad"], "pos": cols["pos_ned_m"]}


@pytest.mark.parametrize(
    ("output", "payload_kg"),
    [("actuator", None), ("actuator", 0.145), ("rates", None)],
    ids=["actuator", "actuator-payload", "rates"],
)
def test_hover_holds_attitude_within_2_deg_and_altitude_within_0_3_m(
    tmp_path: Path, output: str, payload_kg: float | None
) -> None:
    res = fly(tmp_path, "hover", output, payload_kg)
    t0, t1 = scenario_window(res)
    assert t1 - t0 == pytest.approx(5.0, abs=0.01)
    tr = truth(res)
    m = (tr["t"] >= t0) & (tr["t"] <= t1)
    assert m.sum() > 4000  # 1 kHz truth over 5 s
    roll_pitch_deg = np.degrees(np.abs(tr["euler"][m, :2]))
    alt = -tr["pos"][m, 2]
    print(
        f"{output} payload={payload_kg}: max |roll|,|pitch| {roll_pitch_deg.max(0)} deg; "
        f"alt {alt.min():.3f}..{alt.max():.3f} m"
    )
    assert roll_pitch_deg.max() < 2.0
    assert np.abs(alt - 1.0).max() < 0.3
    assert res.companion.rejected == {} and res.companion.late_samples == 0

    # the handshake on the wire, and one stamped setpoint for every IMU sample
    kind = "SET_ACTUATOR_CONTROL_TARGET" if output == "actuator" else "SET_ATTITUDE_TARGET"
    log = load_topics(res.companion_log)
    cmds = log.topic("/mavlink/out/COMMAND_LONG")
    assert list(cmds["command"][:4]) == [511, 511, 511, 511]
    assert {176, 400} <= set(cmds["command"].tolist())
    acks = log.topic("/mavlink/in/COMMAND_ACK")
    assert set(acks["result"].tolist()) == {0}
    imu_t = set(log.topic("/mavlink/in/HIGHRES_IMU")["time_usec"].tolist())
    sp = log.topic(f"/mavlink/out/{kind}")
    sp_t = (
        set(sp["time_usec"].tolist()) if output == "actuator" else set((sp["time_boot_ms"] * 1000).tolist())
    )
    assert imu_t <= sp_t if output == "actuator" else {t // 1000 * 1000 for t in imu_t} <= sp_t
    stats = load_topics(res.sitl_log, {"/sitl/stats": None}).topic("/sitl/stats")
    if "lockstep_timeouts" in stats:
        assert int(stats["lockstep_timeouts"][-1]) == 0


def test_roll_step_of_10_deg_settles_within_5_percent_in_under_4_s(tmp_path: Path) -> None:
    res = fly(tmp_path, "roll_step")
    t0, _ = scenario_window(res)
    tr = truth(res)
    t_step, t_back = t0 + 1.0, t0 + 6.0
    m = (tr["t"] >= t_step) & (tr["t"] < t_back)
    t, roll = tr["t"][m] - t_step, np.degrees(tr["euler"][m, 0])
    outside = np.abs(roll - 10.0) > 0.5
    settle_s = float(t[np.nonzero(outside)[0][-1]]) if outside.any() else 0.0
    overshoot = (roll.max() - 10.0) / 10.0
    print(f"10° roll step: settling time (5 %) {settle_s:.2f} s, overshoot {overshoot:.1%}")
    assert settle_s < 4.0
    assert abs(float(np.mean(roll[-200:])) - 10.0) < 0.5


def test_a_killed_sitl_is_detected_and_reported(tmp_path: Path) -> None:
    plan = make_plan(scenario="hover")
    transport = UdpTransport(listen=("127.0.0.1", 0))
    port = transport.local_address[1]
    proc = subprocess.Popen(
        sitl_command(port, plan, SimOptions(tmp_path), tmp_path / "sitl.mcap"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    said: list[tuple[str, str]] = []
    try:

        def notify(kind: str, text: str) -> None:
            said.append((kind, text))
            if kind == "phase" and text.startswith("scenario") and proc.poll() is None:
                os.kill(proc.pid, signal.SIGKILL)

        comp = Companion(
            transport, plan.config, plan.build_controller(), plan.output, plan.scenario, notify=notify
        )
        res = comp.run(max_wall_s=60.0)
    finally:
        transport.close()
        stop_process(proc)
    assert proc.returncode == -signal.SIGKILL
    assert res.outcome is Outcome.FAULT and res.exit_code == 1
    assert res.fault is LinkFault.HEARTBEAT_LOST
    assert "heartbeat lost" in res.text and "no messages at all" in res.text
    assert ("error", res.text) in said


def test_asd_mav_sim_cli_with_defaults_prints_json_and_writes_two_readable_logs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["sim", "--duration-s", "2", "--json", "--out", str(tmp_path)])
    out = capsys.readouterr()
    assert rc == 0, out.err[-3000:]
    s = json.loads(out.out)
    assert s["outcome"] == "completed"
    assert set(s["rms_attitude_error_deg"]) == {"roll", "pitch", "yaw"}
    assert all(v < 2.0 for v in s["rms_attitude_error_deg"].values())
    assert s["rotor_freq_hz"] == pytest.approx(500 / (2 * math.pi), rel=0.05)  # hover near 500 rad/s
    assert s["latency_us"]["p50"] > 0 and s["sitl_returncode"] == 0
    comp, sitl = Path(s["companion_log"]), Path(s["sitl_log"])
    assert comp.parent == tmp_path and sitl.parent == tmp_path
    c = load_topics(comp, {"/controller": ["angle_error_rad", "latency_us"], "/events": None})
    assert c.complete and len(c.topic("/controller")["latency_us"]) > 1000
    t = load_topics(sitl, {"/sitl/truth": ["euler_rad"]})
    assert t.complete and len(t.topic("/sitl/truth")["euler_rad"]) > 3000


def test_sigterm_in_flight_lands_disarms_and_exits_cleanly(tmp_path: Path) -> None:
    plan = make_plan(scenario="hover")

    def notify(kind: str, text: str) -> None:
        if kind == "phase" and text.startswith("scenario"):
            os.kill(os.getpid(), signal.SIGTERM)  # handled by StopOnSignal, as in asd-mav and asd-mav sim

    with StopOnSignal() as stop:
        res = run_sim(plan, SimOptions(tmp_path, max_wall_s=90.0), notify=notify, on_companion=stop.attach)
    assert stop.requested
    r = res.companion
    assert r.outcome is Outcome.STOPPED and r.exit_code == 0, r.text
    assert r.text == "landed and disarmed on request (SIGTERM)"
    phases = [p for p, _ in r.phases]
    assert phases[-4:] == ["scenario", "land", "disarm", "done"]
    t = dict(r.phases)
    assert t["land"] - t["scenario"] < 0.1  # landing began at once, not after the 5 s scenario
    assert res.sitl_returncode == 0
    armed = load_topics(res.sitl_log, {"/sitl/truth": ["armed"]}).topic("/sitl/truth")["armed"]
    assert bool(armed[-1]) is False


def test_sitl_cpus_keeps_the_sitl_on_those_cpus(tmp_path: Path) -> None:
    cpus = sorted(os.sched_getaffinity(0))
    only = frozenset(cpus[-1:])
    seen: list[set[int]] = []

    def look(_comp: Companion) -> None:
        seen.extend(os.sched_getaffinity(pid) for pid in children_running("sitl_plant"))

    plan = with_duration(make_plan(scenario="hover"), 1.0)
    res = run_sim(plan, SimOptions(tmp_path, max_wall_s=90.0, sitl_cpus=only), on_companion=look)
    assert res.companion.outcome is Outcome.COMPLETED
    assert seen == [set(only)]
    assert os.sched_getaffinity(0) == set(cpus)  # this process is left as it was
