"""Phases advance on what the vehicle did, and a configuration that cannot fly is refused before arming.

Through ``run_sim`` (the real SITL process in lockstep): every bundled scenario touches down within the
touchdown limits, measured on the SITL's truth; a vehicle too heavy to lift faults "never left the ground"
within the take-off deadline; a ground station lowering HIGHRES_IMU's rate mid-flight is answered by a
re-request. Without a SITL: unit mistakes in the config and an impossible payload are refused with numbers,
file and field.
"""

from __future__ import annotations

import math
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import free_udp_port

from asd_mav.companion.app import RATE_SAMPLES, Outcome
from asd_mav.companion.config import SCENARIO_DIR, load_companion_config
from asd_mav.companion.setup import make_plan
from asd_mav.companion.sim import (
    FLIGHT_OVERHEAD_S,
    WALL_FLOOR_S,
    WALL_PER_SIM_S,
    SimOptions,
    SimResult,
    run_sim,
    wall_limit_s,
)
from asd_mav.errors import ConfigError
from asd_mav.mav import mavlink
from asd_mav.mcaplog.reader import load_topics

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SCENARIOS = sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
STEP_SCENARIOS = {"roll_step", "pitch_step", "qball_step", "qball_step_payload"}


def truth_touchdown(res: SimResult) -> tuple[float, float, float]:
    """(down speed m/s, horizontal speed m/s, tilt deg) from the SITL's truth where the descent first comes
    within 5 cm of the ground after the flight's highest point."""
    tr = load_topics(res.sitl_log, {"/sitl/truth": ["pos_ned_m", "vel_ned_m_s", "euler_rad"]}).topic(
        "/sitl/truth"
    )
    h = -tr["pos_ned_m"][:, 2]
    top = int(np.argmax(h))
    i = top + int(np.flatnonzero(h[top:] < 0.05)[0])
    v = tr["vel_ned_m_s"][i]
    r, p = tr["euler_rad"][i, 0], tr["euler_rad"][i, 1]
    return float(v[2]), float(math.hypot(v[0], v[1])), math.degrees(math.acos(math.cos(r) * math.cos(p)))


@pytest.mark.slow
@pytest.mark.timeout(600)
@pytest.mark.parametrize("name", SCENARIOS)
def test_every_bundled_scenario_touches_down_within_the_limits(tmp_path: Path, name: str) -> None:
    plan = make_plan(scenario=name)
    if name not in STEP_SCENARIOS:  # hover-like: the landing does not depend on how long it hovered
        plan = make_plan(scenario=name, duration_s=1.0)
    res = run_sim(plan, SimOptions(tmp_path, seed=2))
    r = res.companion
    assert r.outcome is Outcome.COMPLETED, r.text
    assert r.touchdown is not None and not r.touchdown.hard
    f = plan.config.flight
    vd, lat, tilt = truth_touchdown(res)
    print(f"{name}: truth {vd:.2f} m/s down, {lat:.2f} m/s sideways, {tilt:.1f}°; companion {r.touchdown}")
    assert 0.0 < vd <= f.touchdown_vertical_speed_max_m_s
    assert lat <= f.touchdown_lateral_speed_max_m_s
    assert tilt <= f.touchdown_tilt_max_deg
    # braked before landing: the vehicle stops within a few metres of where the scenario ended
    tr = load_topics(res.sitl_log, {"/sitl/truth": ["pos_ned_m", "vel_ned_m_s"]}).topic("/sitl/truth")
    t = tr["t_pub_ns"] / 1e9
    end = int(np.searchsorted(t, dict(r.phases)["land"]))
    v_end = float(np.hypot(*tr["vel_ned_m_s"][end, :2]))
    run_out = float(np.hypot(*(tr["pos_ned_m"][-1, :2] - tr["pos_ned_m"][end, :2])))
    print(f"{name}: {v_end:.2f} m/s when the scenario ended, stopped {run_out:.1f} m further on")
    # braking at the tilt limit stops in v² / (2 g tan(tilt_ref_max)); allow 1 s of lag at v and 2 m of hold
    a_max = 9.80665 * math.tan(math.radians(plan.config.limits.tilt_ref_max_deg))
    assert run_out < v_end**2 / (2 * a_max) + 1.0 * v_end + 2.0


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_vehicle_too_heavy_to_lift_faults_never_left_the_ground_within_the_deadline(tmp_path: Path) -> None:
    plan = make_plan(scenario="hover")
    # the companion would refuse --payload-kg 1; handed to the SITL directly it makes the vehicle too heavy
    res = run_sim(plan, SimOptions(tmp_path, seed=1, sitl_args=("--payload-kg", "1.0")))
    r = res.companion
    assert r.outcome is Outcome.FAULT and r.exit_code == 1, r.text
    assert r.text.startswith("never left the ground") and "disarmed on the ground" in r.text
    phases = dict(r.phases)
    assert "settle" not in phases and "scenario" not in phases and "disarm" in phases
    f = plan.config.flight
    deadline = f.takeoff_altitude_m / f.climb_rate_m_s + f.takeoff_timeout_s
    assert phases["disarm"] - phases["takeoff"] == pytest.approx(deadline, abs=0.05)
    tr = load_topics(res.sitl_log, {"/sitl/truth": ["pos_ned_m", "armed"]}).topic("/sitl/truth")
    assert float((-tr["pos_ned_m"][:, 2]).max()) < f.liftoff_height_m
    assert bool(tr["armed"][-1]) is False


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_ground_station_lowering_the_imu_rate_is_answered_by_a_re_request(tmp_path: Path) -> None:
    plan = make_plan(scenario="hover", duration_s=4.0)
    sitl_port = free_udp_port()
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    mav = mavlink.MAVLink(None, 255, 190)  # a ground station's ids
    said: list[tuple[str, str]] = []

    def notify(kind: str, text: str) -> None:
        said.append((kind, text))
        if kind == "phase" and text.startswith("scenario"):
            cmd = mav.command_long_encode(
                1,
                1,
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
                20000,
                0,
                0,
                0,
                0,
                0,
            )
            gcs.sendto(cmd.pack(mav), ("127.0.0.1", sitl_port))

    try:
        res = run_sim(
            plan, SimOptions(tmp_path, seed=5, sitl_args=("--bind-port", str(sitl_port))), notify=notify
        )
    finally:
        gcs.close()
    r = res.companion
    assert r.outcome is Outcome.COMPLETED, r.text
    slow = [t for k, t in said if k == "warning" and "HIGHRES_IMU arrives at" in t]
    back = [t for k, t in said if "HIGHRES_IMU back at" in t]
    assert len(slow) == 1 and "50 Hz" in slow[0] and "re-requested" in slow[0], said[-10:]
    assert len(back) == 1 and "500 Hz" in back[0]
    assert r.late_samples <= RATE_SAMPLES  # only while the slow rate was recognised, not on every sample
    # the SITL received the ground station's request and then the companion's own, restoring 2000 µs
    cmds = load_topics(res.sitl_log, {"/mavlink/in/COMMAND_LONG": ["command", "param1", "param2"]})
    c = cmds.topic("/mavlink/in/COMMAND_LONG")
    imu = (c["command"] == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL) & (
        c["param1"] == mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
    )
    assert list(c["param2"][imu]) == [2000.0, 20000.0, 2000.0]


def write_config(tmp_path: Path, replace: dict[str, str]) -> Path:
    text = (CONFIGS / "companion.toml").read_text()
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    text = text.replace(
        'controller_config = "qball_x4.toml"', f'controller_config = "{CONFIGS / "qball_x4.toml"}"'
    )
    text = text.replace(
        'scenario = "scenarios/hover.toml"', f'scenario = "{CONFIGS / "scenarios/hover.toml"}"'
    )
    p = tmp_path / "companion.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("replace", "numbers"),
    [
        ({"mass_kg = 1.4 ": "mass_kg = 1400 "}, "1400 kg × 9.80665 m/s² / 40 N = 343"),
        ({"thrust_max_n = 40.0 ": "thrust_max_n = 40000 "}, "1.4 kg × 9.80665 m/s² / 40000 N = 0.000343"),
    ],
    ids=["mass-in-grams", "thrust-in-mN"],
)
def test_unit_mistakes_in_the_config_are_refused_before_arming(
    tmp_path: Path, replace: dict[str, str], numbers: str
) -> None:
    path = write_config(tmp_path, replace)
    with pytest.raises(ConfigError) as err:
        load_companion_config(path)
    assert err.value.source == str(path) and err.value.field == "companion.hold.mass_kg"
    assert numbers in str(err.value) and "limits.thrust_max_n" in str(err.value)
    # the command line says the same in one line, exit 2, before any autopilot is looked for
    done = subprocess.run(
        [sys.executable, "-m", "asd_mav.cli", "--config", str(path), "--udp", f"127.0.0.1:{free_udp_port()}"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2 and numbers in done.stderr and len(done.stderr.strip().splitlines()) == 1


def test_a_payload_the_vehicle_cannot_lift_is_refused_before_the_sitl_starts(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "asd_mav.cli", "sim", "--payload-kg", "1", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2, done.stderr
    assert "cannot hover" in done.stderr and "2.4 kg needs 25.9 N" in done.stderr and "20.7 N" in done.stderr
    assert not list(tmp_path.glob("*.mcap"))  # nothing flew, nothing logged


def test_a_link_jitter_out_of_range_is_refused_by_name_before_the_sitl_starts(tmp_path: Path) -> None:
    for bad in ("nan", "-0.001", "0.2"):
        done = subprocess.run(
            [sys.executable, "-m", "asd_mav.cli", "sim", "--link-jitter-s", bad, "--out", str(tmp_path)],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode == 2, done.stderr
        assert "--link-jitter-s" in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.glob("*.mcap"))


def test_a_config_controller_kind_is_checked_naming_file_and_key(tmp_path: Path) -> None:
    path = write_config(tmp_path, {'controller = "pi"': 'controller = "PI"'})
    with pytest.raises(ConfigError) as err:
        load_companion_config(path)
    assert (
        err.value.source == str(path)
        and err.value.field == "companion.controller"
        and "'PI'" in str(err.value)
    )


def test_scenarios_name_their_design_and_the_plan_flies_it() -> None:
    assert make_plan(scenario="vib_w500").controller_path == (CONFIGS / "vibration.toml").resolve()
    assert make_plan(scenario="vib_w500_payload").controller_path.name == "vibration.toml"
    assert make_plan(scenario="roll_step").controller_path.name == "qball_x4.toml"  # the config's default
    assert make_plan(scenario="vib_w500").metadata()["design_file"] == "vibration.toml"


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_sim_surfaces_the_sitls_own_error(tmp_path: Path) -> None:
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "asd_mav.cli",
            "sim",
            "--seed",
            "-1",
            "--out",
            str(tmp_path),
            "--duration-s",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 1, done.stderr
    assert "the SITL exited with status 2: sitl-plant: error: --seed" in done.stdout + done.stderr
    assert "heartbeat" not in (done.stdout + done.stderr).lower()


def test_the_sim_wall_limit_follows_the_duration() -> None:
    opts = SimOptions(Path("unused"))
    short = make_plan(scenario="hover", duration_s=1.0)
    assert wall_limit_s(short, opts) == max(WALL_FLOOR_S, WALL_PER_SIM_S * (1.0 + FLIGHT_OVERHEAD_S))
    long = make_plan(scenario="vib_w500", duration_s=120.0)
    assert wall_limit_s(long, opts) == pytest.approx(WALL_PER_SIM_S * (120.0 + FLIGHT_OVERHEAD_S))
    assert wall_limit_s(long, SimOptions(Path("unused"), max_wall_s=30.0)) == 30.0


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_reason_to_land_early_lands_disarms_and_the_outcome_says_why(tmp_path: Path) -> None:
    """What the wall-time limit (and a stream that cannot be flown) do in flight: ``land_early``."""
    plan = make_plan(scenario="hover", duration_s=600.0)
    comps = []

    def notify(kind: str, text: str) -> None:
        if kind == "phase" and text.startswith("scenario"):
            comps[0].land_early("wall-time limit 900 s reached (--max-wall-s)")

    res = run_sim(plan, SimOptions(tmp_path, seed=3), notify=notify, on_companion=comps.append)
    r = res.companion
    assert r.outcome is Outcome.FAULT and r.exit_code == 1, r.text
    assert r.text == "wall-time limit 900 s reached (--max-wall-s); disarmed on the ground", r.text
    assert [p for p, _ in r.phases][-4:] == ["scenario", "land", "disarm", "done"]
    assert r.touchdown is not None and not r.touchdown.hard
    tr = load_topics(res.sitl_log, {"/sitl/truth": ["pos_ned_m", "armed"]}).topic("/sitl/truth")
    assert float(-tr["pos_ned_m"][-1, 2]) < 0.1 and bool(tr["armed"][-1]) is False


def test_the_log_writer_is_chosen_by_cores_unless_set_and_a_wrong_one_names_the_field(tmp_path: Path) -> None:
    auto = load_companion_config(CONFIGS / "companion.toml").companion
    assert auto.log_writer == "auto"
    assert [auto.log_in_process(n) for n in (None, 1, 2, 3, 4, 16)] == [False] * 4 + [True] * 2
    inline_path = write_config(tmp_path, {'log_writer = "auto"': 'log_writer = "inline"'})
    inline = load_companion_config(inline_path).companion
    assert not inline.log_in_process(16)
    path = write_config(tmp_path, {'log_writer = "auto"': 'log_writer = "thread"'})
    with pytest.raises(ConfigError) as err:
        load_companion_config(path)
    assert err.value.field == "companion.log_writer" and "'thread'" in str(err.value)


@pytest.mark.parametrize("bad", ["-1.0", "nan", "200000.0"])
def test_a_spin_wait_out_of_range_names_the_field(tmp_path: Path, bad: str) -> None:
    cfg = load_companion_config(CONFIGS / "companion.toml").companion
    assert cfg.spin_wait_us == 0.0  # sleeps by default
    path = write_config(tmp_path, {"spin_wait_us = 0.0": f"spin_wait_us = {bad}"})
    with pytest.raises(ConfigError) as err:
        load_companion_config(path)
    assert err.value.field == "companion.spin_wait_us" and bad.rstrip("0").rstrip(".") in str(err.value)


@pytest.mark.parametrize("bad", ["-1.0", "nan", "25000.0"])
def test_a_release_delay_out_of_range_names_the_field(tmp_path: Path, bad: str) -> None:
    cfg = load_companion_config(CONFIGS / "companion.toml").companion
    assert cfg.release_delay_us == 1500.0  # the shipped configuration evens out the setpoints' timing
    path = write_config(tmp_path, {"release_delay_us = 1500.0": f"release_delay_us = {bad}"})
    with pytest.raises(ConfigError) as err:
        load_companion_config(path)
    assert err.value.field == "companion.release_delay_us" and bad.rstrip("0").rstrip(".") in str(err.value)
