"""The real SITL process on the wire: a pymavlink client over loopback UDP, real time and lockstep."""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from sitl_helpers import SitlClient, read_mcap, running_sitl

from asd_mav.mav import mavlink
from asd_mav.mcaplog.topics import WALL_FIELD
from sitl_plant.autopilot import FlightMode

HOVER = 1.4 * 9.80665 / 40.0
OK = mavlink.MAV_RESULT_ACCEPTED
REJ = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
LOITER = FlightMode.AUTO_LOITER.custom_mode


class Responder:
    """Answers every HIGHRES_IMU with one SET_ACTUATOR_CONTROL_TARGET stamped with its time (the agreement).

    ``policy(imu) -> controls`` chooses the setpoint; ``before(imu)`` may send commands first (so that, in
    lockstep, they are processed at that sample). Every message received is kept in ``seen``.
    """

    def __init__(
        self,
        client: SitlClient,
        policy: Callable[[Any], list[float]] | None = None,
        before: Callable[[Any], None] | None = None,
    ) -> None:
        self.c = client
        self.policy = policy or (lambda imu: [0.0, 0.0, 0.0, 0.0])
        self.before = before
        self.seen: list[Any] = []
        self.answering = True

    def __call__(self, m: Any) -> None:
        self.seen.append(m)
        if m.get_type() == "HIGHRES_IMU" and self.answering:
            if self.before is not None:
                self.before(m)
            self.c.actuator_setpoint(m.time_usec, self.policy(m))

    def until_imu(self, t_us: int, timeout_s: float = 30.0) -> Any:
        return self.c.wait_for("HIGHRES_IMU", timeout_s, lambda m: m.time_usec >= t_us, on_message=self)


def test_heartbeat_mode_and_arming_acks_in_real_time() -> None:
    with running_sitl() as c:
        hb = c.wait_for("HEARTBEAT", 5)
        assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        assert hb.custom_mode == FlightMode.MANUAL.custom_mode and not hb.base_mode & 128
        # offboard without a setpoint stream is refused, as PX4 does
        ack = c.command(SET_MODE, 1, 6, 0)
        assert ack.result == REJ
        assert ack.target_system == 1 and ack.target_component == 191
        assert c.command(ARM, 1).result == OK
        hb = c.wait_for("HEARTBEAT", 3, lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb.system_status == mavlink.MAV_STATE_ACTIVE
        assert c.command(SET_MODE, 1, 4, 3).result == OK
        c.wait_for("HEARTBEAT", 3, lambda m: m.custom_mode == LOITER)
        assert c.command(ARM, 0).result == OK
        assert c.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500).result == mavlink.MAV_RESULT_UNSUPPORTED
        # a stream of setpoints makes OFFBOARD available
        imu = c.wait_for("HIGHRES_IMU", 3)
        for k in range(3):
            c.actuator_setpoint(imu.time_usec + k, [0, 0, 0, 0])
            time.sleep(0.05)
        assert c.command(SET_MODE, 1, 6, 0).result == OK


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "realtime"])
def test_streams_at_requested_rates_in_simulated_time(lockstep: bool) -> None:
    args = ["--lockstep"] if lockstep else []
    with running_sitl(*args) as c:
        r = Responder(c)
        rates_hz = {105: 500.0, 30: 250.0, 32: 50.0, 11030: 50.0, 1: 2.0}
        for mid, hz in rates_hz.items():
            assert c.command(INTERVAL, mid, 1e6 / hz, on_message=r).result == OK
        if lockstep:
            c.actuator_setpoint(0, [0, 0, 0, 0])  # start the clock
        start = r.until_imu(0).time_usec + 200_000
        r.seen.clear()
        r.until_imu(start + 2_000_000, timeout_s=20)
        seen = r.seen
        i0 = next(i for i, m in enumerate(seen) if m.get_type() == "HIGHRES_IMU" and m.time_usec >= start)
        i1 = max(i for i, m in enumerate(seen) if m.get_type() == "HIGHRES_IMU")
        window = seen[i0:i1]
        span_s = (seen[i1].time_usec - seen[i0].time_usec) / 1e6

        def rate(name: str) -> float:
            return sum(m.get_type() == name for m in window) / span_s

        for name, hz in [
            ("HIGHRES_IMU", 500.0),
            ("ATTITUDE", 250.0),
            ("LOCAL_POSITION_NED", 50.0),
            ("ESC_TELEMETRY_1_TO_4", 50.0),
            ("SYS_STATUS", 2.0),
        ]:
            assert abs(rate(name) / hz - 1.0) <= 0.10, (name, rate(name))
        att_ms = np.array([m.time_boot_ms for m in window if m.get_type() == "ATTITUDE"])
        if lockstep:  # nothing is lost: exact periods in simulated time
            assert set(np.diff(att_ms)) == {4}
        esc = next(m for m in window if m.get_type() == "ESC_TELEMETRY_1_TO_4")
        assert list(esc.rpm) == [0, 0, 0, 0] or max(esc.rpm) < 100  # disarmed on the ground: rotors still


def test_lockstep_frozen_start_resends_t0_from_cache() -> None:
    with running_sitl("--lockstep") as c:
        t0 = time.monotonic()
        imus = []
        while time.monotonic() - t0 < 0.6:
            imus += [m for m in c.recv(0.1) if m.get_type() == "HIGHRES_IMU"]
        assert len(imus) >= 4
        assert {m.time_usec for m in imus} == {0}
        assert len({(m.xgyro, m.ygyro, m.zacc) for m in imus}) == 1  # the same sample, no new draws
        ack = c.command(INTERVAL, 105, 2000)  # commands answered while frozen
        assert ack.result == OK
        r = Responder(c)
        c.actuator_setpoint(0, [0, 0, 0, 0])
        m = r.until_imu(100_000, timeout_s=10)
        assert m.time_usec == 100_000  # 500 Hz, every sample answered, time advances


def test_offboard_failsafe_after_timeout_in_simulated_time(tmp_path: Path) -> None:
    log = tmp_path / "fs.mcap"
    with running_sitl("--lockstep", "--lockstep-timeout-ms", "20", log_path=log) as c:
        sent: list[int] = []

        def policy(imu: Any) -> list[float]:
            sent.append(imu.time_usec)
            return [0.0, 0.0, 0.0, HOVER * 1.05]

        r = Responder(c, policy)
        c.actuator_setpoint(0, [0, 0, 0, 0])
        r.until_imu(100_000)
        assert c.command(SET_MODE, 1, 6, 0, on_message=r).result == OK
        assert c.command(ARM, 1, on_message=r).result == OK
        r.until_imu(1_000_000)
        r.answering = False  # the companion goes silent
        hb = c.wait_for("HEARTBEAT", 10, lambda m: m.custom_mode == LOITER, on_message=r)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert any(m.get_type() == "STATUSTEXT" and "offboard" in m.text for m in r.seen)
        # answering again resumes lockstep: from then on, every sample is answered before time moves on
        r.answering = True
        t_back = c.wait_for("HIGHRES_IMU", 5, on_message=r).time_usec
        r.until_imu(t_back + 200_000)
    data = read_mcap(log, ["/mavlink/in/SET_ACTUATOR_CONTROL_TARGET", "/sitl/truth", "/events"])
    t_fs = next(t for t, m in data["/sitl/truth"] if m["mode"] == "AUTO_LOITER")
    last_sp_ns = last_sp_ns_before(data, t_fs)
    assert abs((t_fs - last_sp_ns) / 1e9 - 1.0) <= 0.1
    failsafe = [t for t, m in data["/events"] if m["kind"] == "failsafe"]
    assert len(failsafe) == 1 and abs((failsafe[0] - last_sp_ns_before(data, failsafe[0])) / 1e9 - 1.0) <= 0.1
    stats = read_mcap(log, ["/sitl/stats"])["/sitl/stats"][-1][1]
    assert stats["lockstep_timeouts"] >= 1 and stats["lockstep_resumes"] >= 1
    # it flew: the truth shows climb under offboard thrust before the failsafe
    assert min(m["pos_ned_m"][2] for _, m in data["/sitl/truth"]) < -0.05


def _answer_through_a_delay(c: SitlClient, delay_s: float, wall_s: float) -> list[int]:
    """Answer every HIGHRES_IMU as a companion behind a link with ``delay_s`` of latency would: its setpoint
    reaches the SITL ``delay_s`` after the sample came. Returns the stamps of the samples received (µs)."""
    due: list[tuple[float, int]] = []
    got: list[int] = []
    end = time.monotonic() + wall_s
    while (now := time.monotonic()) < end:
        while due and due[0][0] <= now:
            c.actuator_setpoint(due.pop(0)[1], [0.0, 0.0, 0.0, 0.0])
        wait = min(0.001, due[0][0] - now) if due else 0.001
        for m in c.recv(max(wait, 1e-4)):
            if m.get_type() == "HIGHRES_IMU":
                got.append(int(m.time_usec))
                due.append((time.monotonic() + delay_s, int(m.time_usec)))
    return got


def test_lockstep_resumes_behind_a_link_slower_than_one_period(tmp_path: Path) -> None:
    """Answers that come 15 ms after their sample (a slow link: 7.5 periods at 500 Hz) keep lockstep when
    gated; after a silence long enough for a timeout the plant paces in real time, and the same answers, each
    within the 50 ms timeout but never for the latest sample, gate it again at once: one 2 ms period per
    round trip."""
    log = tmp_path / "d.mcap"
    delay_s = 0.015
    with running_sitl("--lockstep", "--lockstep-timeout-ms", "50", log_path=log) as c:
        r = Responder(c)
        assert c.command(INTERVAL, 105, 2000, on_message=r).result == OK
        c.actuator_setpoint(0, [0, 0, 0, 0])
        r.until_imu(100_000)
        gated = _answer_through_a_delay(c, delay_s, 0.5)
        time.sleep(0.2)  # silent: the gate times out, the plant paces in real time
        while c.recv(1e-4):  # what queued meanwhile is not answered (a burst of answers could catch up)
            pass
        again = _answer_through_a_delay(c, delay_s, 1.5)
    for stamps, wall_s in ((np.array(gated), 0.5), (np.array(again), 1.5)):
        assert set(np.diff(stamps)) == {2000}  # every sample, one at a time
        # gated: 2 ms simulated per round trip of 15 ms and more (0.13×); paced, it would be 1×
        sim_s = (stamps[-1] - stamps[0]) / 1e6
        assert sim_s < 0.25 * wall_s, sim_s
    stats = read_mcap(log, ["/sitl/stats"])["/sitl/stats"][-1][1]
    assert stats["lockstep_timeouts"] >= 1 and stats["lockstep_resumes"] >= 1


def last_sp_ns_before(data: dict[str, list[tuple[int, Any]]], t_ns: int) -> int:
    """Stamp (= simulated arrival time in lockstep) of the last setpoint before ``t_ns``."""
    return max(t for t, _ in data["/mavlink/in/SET_ACTUATOR_CONTROL_TARGET"] if t < t_ns)


def _closed_loop_run(log: Path, seed: int) -> list[tuple[int, dict[str, Any]]]:
    """A deterministic command stream reacting to the noisy sensors: arm, offboard, climb, damp roll."""
    args = ["--lockstep", "--lockstep-timeout-ms", "10000", "--seed", str(seed)]  # no timeouts on a busy box
    with running_sitl(*args, "--harmonic-amplitude-n", "0.2", "--payload-kg", "0.145", log_path=log) as c:
        done: set[str] = set()

        def before(imu: Any) -> None:
            if imu.time_usec >= 40_000 and "arm" not in done:
                done.add("arm")
                c.send(mavlink.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
            if imu.time_usec >= 60_000 and "mode" not in done:
                done.add("mode")
                c.send(mavlink.MAVLink_command_long_message(1, 1, SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))
            if imu.time_usec == 200_000:
                c.send(mavlink.MAVLink_command_long_message(1, 1, INTERVAL, 0, 105, 4000, 0, 0, 0, 0, 0))

        def policy(imu: Any) -> list[float]:
            roll = max(-1.0, min(1.0, -2.0 * imu.xgyro))
            pitch = max(-1.0, min(1.0, -2.0 * imu.ygyro))
            thrust = 0.0 if imu.time_usec < 60_000 else HOVER * (1.2 + 0.1 * math.sin(imu.time_usec * 1e-5))
            return [roll, pitch, 0.0, min(1.0, thrust)]

        r = Responder(c, policy, before)
        c.actuator_setpoint(0, [0, 0, 0, 0])
        r.until_imu(1_200_000)
    truth = read_mcap(log, ["/sitl/truth"])["/sitl/truth"]
    for _, m in truth:
        m.pop(WALL_FIELD)  # the wall clock at writing: not part of the simulated record
    return truth


@pytest.mark.slow
def test_lockstep_same_seed_same_commands_identical_truth(tmp_path: Path) -> None:
    a = _closed_loop_run(tmp_path / "a.mcap", 11)
    b = _closed_loop_run(tmp_path / "b.mcap", 11)
    horizon = 1_100_000_000
    ta = [x for x in a if x[0] <= horizon]
    tb = [x for x in b if x[0] <= horizon]
    assert len(ta) == 1101
    assert ta == tb  # bit-identical truth: attitude, rates, rotors, rotor angles, harmonics
    assert max(m["pos_ned_m"][2] for _, m in ta) <= 0.0 and min(m["pos_ned_m"][2] for _, m in ta) < -0.1
    assert any(abs(m["harmonic_torque_nm"][0]) > 0 for _, m in ta)
    c = _closed_loop_run(tmp_path / "c.mcap", 12)
    tc = [x for x in c if x[0] <= horizon]
    assert tc != ta  # another seed: other noise through the closed loop, another trajectory


def _unknown_id_datagram(c: SitlClient) -> bytes:
    msg = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    buf = bytearray(msg.pack(c.mav))
    buf[7], buf[8], buf[9] = 0xEE, 0xEE, 0x00  # msgid 0x00EEEE: not in the dialect
    return bytes(buf)


def test_bad_input_is_dropped_counted_and_warned(tmp_path: Path) -> None:
    log = tmp_path / "bad.mcap"
    with running_sitl("--lockstep", "--peers", "1:191,255:190", log_path=log) as c:
        r = Responder(c)
        c.actuator_setpoint(0, [0, 0, 0, 0])
        r.until_imu(40_000)
        assert c.command(SET_MODE, 1, 6, 0, on_message=r).result == OK
        assert c.command(ARM, 1, on_message=r).result == OK
        good = mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.0] * 8).pack(c.mav)
        c.send_raw(b"\x00garbage\xff\x13")  # bad prefix
        c.send_raw(good[:-5])  # truncated
        corrupt = bytearray(good)
        corrupt[12] ^= 0x5A
        c.send_raw(bytes(corrupt))  # bad CRC
        c.send_raw(_unknown_id_datagram(c))
        c.actuator_setpoint(40_000, [0, math.nan, 0, 1.0])
        c.actuator_setpoint(40_000, [0, 0, 0, 1.5])
        c.actuator_setpoint(40_000, [-1.2, 0, 0, 0.9])
        c.send(
            mavlink.MAVLink_set_actuator_control_target_message(40_000, 0, 9, 1, [0, 0, 0, 1.0, 0, 0, 0, 0])
        )
        stranger = SitlClient(system_id=42, component_id=1)
        stranger.sitl_address = c.sitl_address
        stranger.actuator_setpoint(40_000, [0, 0, 0, 1.0])
        stranger.close()
        warn = c.wait_for("STATUSTEXT", 5, lambda m: "rejected" in m.text, on_message=r)
        assert warn.severity == mavlink.MAV_SEVERITY_WARNING
        r.until_imu(300_000)
    data = read_mcap(log, ["/sitl/stats", "/sitl/truth"])
    stats = data["/sitl/stats"][-1][1]
    assert stats["rejected"] == {
        "malformed": 3,
        "unknown_message": 1,
        "unknown_peer": 1,
        "wrong_target": 1,
        "non_finite": 1,
        "out_of_range": 2,
        "unsupported": 0,
    }
    # never applied: the good stream said zero thrust, and the rotors never moved
    assert max(max(m["rotor_speed_rad_s"]) for _, m in data["/sitl/truth"]) == 0.0


def test_answers_whoever_replies_and_sigint_closes_the_log(tmp_path: Path) -> None:
    log = tmp_path / "gcs.mcap"
    with running_sitl("--seed", "5", log_path=log) as c:
        gcs = SitlClient(system_id=255, component_id=190)
        gcs.sitl_address = c.sitl_address
        ack = gcs.command(ARM, 1, timeout_s=5)  # the SITL now answers the ground station's address
        assert ack.result == OK and ack.target_system == 255
        gcs.wait_for("HIGHRES_IMU", 3, lambda m: m.time_usec >= 200_000)
        gcs.close()
        assert c.process is not None
        c.process.send_signal(signal.SIGINT)
        assert c.process.wait(10) == 0
    with open(log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    session = meta["session"]
    assert session["seed"] == "5" and "airframe" in session["config"] and "sitl_plant" in session["argv"]
    data = read_mcap(log, ["/sitl/truth", "/mavlink/out/HEARTBEAT", "/mavlink/in/COMMAND_LONG", "/events"])
    assert (
        len(data["/sitl/truth"]) > 150 and data["/mavlink/out/HEARTBEAT"] and data["/mavlink/in/COMMAND_LONG"]
    )
    assert any(m["kind"] == "arming" for _, m in data["/events"])


def test_real_time_pacing_follows_the_wall_clock() -> None:
    with running_sitl() as c:
        first = c.wait_for("HIGHRES_IMU", 5)
        w0 = time.monotonic()
        time.sleep(1.0)
        last, w_last = first, w0
        end = time.monotonic() + 0.3
        while time.monotonic() < end:  # drain the backlog; the newest sample arrives last
            for m in c.recv(0.05):
                if m.get_type() == "HIGHRES_IMU":
                    last, w_last = m, time.monotonic()
        ratio = (last.time_usec - first.time_usec) / 1e6 / (w_last - w0)
        assert 0.8 < ratio < 1.1
