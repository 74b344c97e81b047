"""The companion against autopilots that behave like the real ones: the bundled SITL as ArduPilot Copter
(fast intervals denied, a 110 Hz link, pre-arm checks failing after boot, disarm only when landed), and a
second vehicle claiming the same system id mid-flight. Lockstep, through ``asd-mav sim``'s path."""

from __future__ import annotations

import dataclasses
import subprocess
import threading
import time
from pathlib import Path

import pytest
from sitl_helpers import read_mcap, sitl_command

from asd_mav.companion.app import Companion, Outcome, Phase
from asd_mav.companion.setup import make_plan
from asd_mav.companion.sim import SimOptions, run_sim

pytestmark = pytest.mark.slow


def short_plan(output: str | None = "actuator", duration_s: float = 1.0):  # type: ignore[no-untyped-def]
    plan = make_plan(scenario="hover", output=output, duration_s=duration_s)
    fl = dataclasses.replace(plan.config.flight, takeoff_altitude_m=0.5, settle_s=0.3)
    return dataclasses.replace(plan, config=dataclasses.replace(plan.config, flight=fl))


def events(path: Path) -> list[dict[str, object]]:
    return [m for _, m in read_mcap(path, ["/events"])["/events"]]


def test_the_companion_negotiates_waits_to_arm_flies_lands_and_disarms_an_ardupilot(tmp_path: Path) -> None:
    """As a user starts it: no --output, the SITL as ArduPilot with its 20 s of failing pre-arm checks."""
    said: list[tuple[str, str]] = []
    plan = short_plan(None)
    assert plan.output_auto
    opts = SimOptions(
        tmp_path, seed=4, max_wall_s=240.0, sitl_args=("--autopilot", "ardupilot")
    )
    res = run_sim(plan, opts, notify=lambda kind, text: said.append((kind, text)))
    assert res.companion.outcome is Outcome.COMPLETED, res.companion.text
    assert res.sitl_returncode == 0, res.sitl_stderr[-2000:]
    assert res.companion.exit_code == 0
    lines = [text for _, text in said]
    # the output chosen from the HEARTBEAT, said and logged, before any setpoint
    assert "output rates: ArduPilot does not take SET_ACTUATOR_CONTROL_TARGET" in lines
    # negotiated: 500, 400, 250 denied; 200 granted; the 110 Hz link → a 100 Hz loop on its own design
    assert any("HIGHRES_IMU at 500 Hz: MAV_RESULT_DENIED; asking 400 Hz" in t for t in lines)
    rate = next(t for t in lines if t.startswith("loop rate "))
    assert rate.startswith("loop rate 100 Hz") and "200 Hz granted, delivered 11" in rate  # 110-111 Hz
    assert "flying the controller designed for 100 Hz (10 ms)" in lines
    # waited to arm, with the autopilot's own reason
    assert any(t.startswith("PreArm: ") for k, t in said if k == "autopilot")
    assert any(t.startswith("waiting to arm (MAV_RESULT_FAILED: PreArm: ") for t in lines)
    td = res.companion.touchdown
    assert td is not None and td.vertical_speed_m_s <= 0.5 and not td.hard
    comp = events(res.companion_log)
    loop = next(e for e in comp if e["kind"] == "loop_rate")
    assert loop["fields"]["rate_hz"] == 100.0  # type: ignore[index]
    choice = next(e for e in comp if e["kind"] == "output_choice")
    assert choice["fields"] == {"output": "rates", "autopilot": "ArduPilot"}
    sitl = events(res.sitl_log)
    assert not [e for e in sitl if e["kind"] == "unhandled"]  # no SET_ACTUATOR_CONTROL_TARGET reached it
    arming = [e["text"] for e in sitl if e["kind"] == "arming"]
    assert arming == ["armed by command", "disarmed by command"]
    refused = [e for e in sitl if e["kind"] == "arm_rejected"]
    assert refused and all(e["text"].startswith("PreArm: ") for e in refused)  # type: ignore[union-attr]
    # the SITL's IMU stream ran at 100 Hz once re-requested, and each rates setpoint took effect at the
    # sample it answered (lockstep): /sitl/applied says so
    applied = [m for _, m in read_mcap(res.sitl_log, ["/sitl/applied"])["/sitl/applied"]]
    assert len(applied) > 100 and {a["kind"] for a in applied} == {"rates"}
    assert all(a["delay_us"] == a["applied_us"] - a["answers_us"] for a in applied)
    assert max(a["delay_us"] for a in applied) < 1000  # ms-stamped SET_ATTITUDE_TARGET: < 1 ms of rounding


def test_a_second_autopilot_with_the_same_id_is_reported_and_never_acted_on(tmp_path: Path) -> None:
    """Mid-flight (scenario phase), a second SITL — system id 1, as every vehicle whose MAV_SYS_ID nobody
    changed — starts sending to the companion's port in real time. The flight completes; log and output name
    the conflict."""
    said: list[tuple[str, str]] = []
    plan = short_plan(duration_s=3.0)
    comps: list[Companion] = []
    stop = threading.Event()
    second: list[subprocess.Popen[bytes]] = []

    def watch() -> None:
        deadline = time.monotonic() + 200
        while time.monotonic() < deadline and not stop.is_set():
            if comps and comps[0].phase is Phase.SCENARIO:
                port = comps[0].link.transport.local_address[1]  # type: ignore[attr-defined]
                cmd = sitl_command(port, "--api-udp", "0", "--seed", "9")
                second.append(subprocess.Popen(cmd, stderr=subprocess.DEVNULL))
                return
            time.sleep(0.01)

    th = threading.Thread(target=watch, daemon=True)
    th.start()
    try:
        res = run_sim(
            plan,
            SimOptions(tmp_path, seed=6, max_wall_s=240.0),
            notify=lambda kind, text: said.append((kind, text)),
            on_companion=comps.append,
        )
    finally:
        stop.set()
        th.join(10)
        for p in second:
            p.terminate()
            p.wait(15)
    assert second, "the second SITL never started"
    assert res.companion.outcome is Outcome.COMPLETED, res.companion.text
    conflict = [t for k, t in said if k == "warning" and t.startswith("two autopilots claim system 1: at ")]
    assert len(conflict) == 1 and " and 127.0.0.1:" in conflict[0], said[-20:]
    logged = [e for e in events(res.companion_log) if e["kind"] == "autopilot_conflict"]
    assert len(logged) == 1 and logged[0]["fields"]["system"] == 1  # type: ignore[index]
