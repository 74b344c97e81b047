"""Hostile datagrams into the real SITL process and into the companion while they fly (CI-sized fuzz).

The full-size run (100,000 datagrams each) is ``bench/fuzz_mavlink.py``; these use the same generator
(``asd_mav.testing.fuzz``) with fixed seeds.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sitl_helpers import SitlClient, read_mcap, running_sitl

from asd_mav.companion.app import Companion, Outcome
from asd_mav.companion.setup import make_plan
from asd_mav.companion.sim import SimOptions, run_sim
from asd_mav.link import LinkState
from asd_mav.mav import mavlink
from asd_mav.testing.fuzz import DEFAULT_WEIGHTS, DatagramFuzzer, FuzzKind, Profile
from asd_mav.testing.netstat import udp_drops

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
OFFBOARD = 6 << 16
C_T = 1.4 * 9.80665 / (4 * 500.0**2)
GROUND_THRUST = 0.30  # below hover (0.343): the armed vehicle stays on the ground with the rotors spinning
FRAME_REASONS = ("non_finite", "out_of_range", "wrong_target", "unknown_peer")


class Peer:
    """The companion's role, by hand: answers every HIGHRES_IMU with one stamped setpoint, and in between
    sends hostile datagrams from the same socket (an attacker on the link: same address as the peer)."""

    def __init__(self, client: SitlClient) -> None:
        self.c = client
        self.imu = 0
        self.last_hb: Any = None
        self.last_imu_us = -1

    def __call__(self, m: Any) -> None:
        t = m.get_type()
        if t == "HIGHRES_IMU":
            self.imu += 1
            self.last_imu_us = m.time_usec
            self.c.actuator_setpoint(m.time_usec, [0.0, 0.0, 0.0, GROUND_THRUST])
        elif t == "HEARTBEAT":
            self.last_hb = m


def arm_offboard(c: SitlClient, p: Peer) -> None:
    assert c.command(INTERVAL, 105, 2000, on_message=p).result == mavlink.MAV_RESULT_ACCEPTED
    c.actuator_setpoint(0, [0.0, 0.0, 0.0, 0.0])  # release the lockstep clock
    c.wait_for("HIGHRES_IMU", 10, lambda m: m.time_usec >= 600_000, on_message=p)  # setpoint stream > 2 Hz
    assert c.command(ARM, 1, on_message=p).result == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(SET_MODE, 1, 6, 0, on_message=p).result == mavlink.MAV_RESULT_ACCEPTED


def test_sitl_survives_fuzz_applies_nothing_and_counts_every_frame(tmp_path: Path) -> None:
    n_fuzz = 3000
    log = tmp_path / "sitl.mcap"
    sent: Counter[str] = Counter()
    kinds: Counter[FuzzKind] = Counter()
    fuzzer = DatagramFuzzer(np.random.default_rng(20261213), Profile.SITL, peer_ids=(1, 191))
    # only the peer is obeyed, so the strangers' frames are refused
    args = ("--lockstep", "--peers", "1:191", "--seed", "5", "--lockstep-timeout-ms", "2000")
    with running_sitl(*args, log_path=log) as c:
        p = Peer(c)
        arm_offboard(c, p)
        t_start_us = p.last_imu_us
        imu_start = p.imu
        n = 0
        while n < n_fuzz:  # two hostile datagrams after each answered sample
            c.wait_for("HIGHRES_IMU", 10, on_message=p)
            for _ in range(2):
                d = fuzzer.next()
                c.send_raw(d.data)
                sent.update(d.expect)
                kinds[d.kind] += 1
                n += 1
        t_end_us = c.wait_for("HIGHRES_IMU", 10, on_message=p).time_usec
        hb = c.wait_for("HEARTBEAT", 10, on_message=p)
        assert c.process is not None and c.process.poll() is None  # alive
    # valid traffic kept flowing: one sample answered per 2 ms of simulated time, no lockstep timeouts
    assert p.imu - imu_start >= n_fuzz // 2
    assert (t_end_us - t_start_us) / 1e6 >= (n_fuzz // 2) * 0.002 * 0.99
    assert hb.custom_mode == OFFBOARD and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    topics = read_mcap(log, ["/sitl/truth", "/sitl/stats"])
    stats = topics["/sitl/stats"][-1][1]
    assert stats["lockstep_timeouts"] == 0
    rej = stats["rejected"]
    # every well-formed hostile frame is counted under its reason
    for reason in FRAME_REASONS:
        assert rej.get(reason, 0) == sent[reason], (reason, rej, sent)
    assert rej.get("unknown_message", 0) >= sent["unknown_message"]
    garbage = sum(kinds[k] for k in (FuzzKind.RANDOM, FuzzKind.TRUNCATED, FuzzKind.BAD_CRC))
    assert rej.get("malformed", 0) >= garbage
    # no bad value reached an actuator: during the fuzz every rotor ran at the commanded ground-idle speed
    w_cmd = math.sqrt(GROUND_THRUST * 40.0 / (4 * C_T))
    truth = [m for t, m in topics["/sitl/truth"] if t_start_us * 1000 + 1e9 <= t <= t_end_us * 1000]
    assert len(truth) > 1000
    w = np.array([m["rotor_speed_rad_s"] for m in truth], dtype=float)
    assert np.all(np.isfinite(w))
    np.testing.assert_allclose(w, w_cmd, rtol=1e-3, atol=0.0)
    assert all(m["armed"] for m in truth)


def test_fuzzer_is_seeded_and_covers_every_kind() -> None:
    a = DatagramFuzzer(np.random.default_rng(3), Profile.COMPANION, peer_ids=(1, 1))
    b = DatagramFuzzer(np.random.default_rng(3), Profile.COMPANION, peer_ids=(1, 1))
    da = [a.next() for _ in range(3000)]
    db = [b.next() for _ in range(3000)]
    assert [d.data for d in da] == [d.data for d in db]
    assert {d.kind for d in da} == set(FuzzKind)
    # every datagram really is hostile to a plain pymavlink parser: nothing sane decodes from garbage kinds
    mav = mavlink.MAVLink(None, 1, 191)
    mav.robust_parsing = True
    for d in da:
        if d.kind in (FuzzKind.BAD_CRC, FuzzKind.TRUNCATED):
            msgs = mav.parse_buffer(d.data) or []
            assert all(m.get_type() == "BAD_DATA" for m in msgs), d
            mav.buf = bytearray()
            mav.buf_index = 0


@pytest.mark.parametrize("profile", list(Profile))
def test_value_frames_carry_a_bad_number_in_a_used_field(profile: Profile) -> None:
    fz = DatagramFuzzer(np.random.default_rng(9), profile, peer_ids=(1, 191))
    mav = mavlink.MAVLink(None, 1, 1)
    seen = 0
    while seen < 300:
        d = fz.next()
        if d.kind not in (FuzzKind.NON_FINITE, FuzzKind.HUGE):
            continue
        (m,) = mav.parse_buffer(d.data) or []
        vals = [v for name in m.get_fieldnames() for v in np.ravel(getattr(m, name)) if isinstance(v, float)]
        bad = [v for v in vals if not math.isfinite(v) or abs(v) >= 2e4]
        assert bad, m
        seen += 1


class FuzzThread(threading.Thread):
    """Sends hostile datagrams to the companion's UDP port from another socket once it has its target."""

    def __init__(self, comp: Companion, n: int, seed: int) -> None:
        super().__init__(daemon=True)
        self.comp = comp
        self.n = n
        # time fields in the past: value checks are tested here, forged clocks in test_hardening_spoof.py
        self.fuzzer = DatagramFuzzer(
            np.random.default_rng(seed),
            Profile.COMPANION,
            peer_ids=(1, 1),
            time_us_range=(0, 1000),
            weights={k: w for k, w in DEFAULT_WEIGHTS.items() if k is not FuzzKind.OVERSIZE},
        )
        self.kernel_drops: int | None = None
        self.sent: Counter[str] = Counter()
        self.done = 0
        self.error: BaseException | None = None
        self.sim_start_us = 0
        self.sim_end_us = 0

    def run(self) -> None:
        try:
            link = self.comp.link
            deadline = time.monotonic() + 30
            while link.state is not LinkState.ACTIVE:  # fuzz the flight, not the handshake
                if time.monotonic() > deadline:
                    return
                time.sleep(0.01)
            port = link.transport.local_address[1]  # type: ignore[attr-defined]
            self.sim_start_us = link.sim_time_us
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for i in range(self.n):
                    d = self.fuzzer.next()
                    s.sendto(d.data, ("127.0.0.1", port))
                    self.sent.update(d.expect)
                    self.done += 1
                    if i % 2 == 1:
                        time.sleep(0.002)
            time.sleep(0.2)
            self.kernel_drops = udp_drops(port)
            self.sim_end_us = link.sim_time_us
        except BaseException as exc:
            self.error = exc
        finally:
            self.comp.request_stop()  # land once every datagram was read (a fast flight must not end first)


def test_companion_flies_through_fuzz_rejects_bad_samples_and_sends_only_sane_setpoints(
    tmp_path: Path,
) -> None:
    plan = make_plan(scenario="hover", duration_s=600.0)  # the fuzz thread ends the flight
    threads: list[FuzzThread] = []

    def start(comp: Companion) -> None:
        threads.append(FuzzThread(comp, 2000, seed=77))
        threads[0].start()

    res = run_sim(plan, SimOptions(tmp_path, seed=3, max_wall_s=120.0), on_companion=start)
    (th,) = threads
    th.join(10)
    assert th.error is None and th.done == 2000 and th.sim_end_us > th.sim_start_us
    assert res.companion.outcome is Outcome.STOPPED and res.companion.exit_code == 0, res.companion.text
    assert res.companion.text == "landed and disarmed on request"
    assert res.sitl_returncode == 0
    # the datagrams claim the autopilot's ids from another socket: a second source, reported once and never
    # acted on — not even judged value by value (the value checks on the link: test_mcaplog_flights.py)
    rej = res.companion.rejected
    assert th.sent["non_finite"] > 100 and th.sent["out_of_range"] > 100
    assert not any(k.endswith((":non_finite", ":out_of_range")) for k in rej), rej
    events = read_mcap(res.companion_log, ["/events"])["/events"]
    assert [m["kind"] for _, m in events].count("autopilot_conflict") == 1
    # what the companion sent: finite and in range, every one
    out = read_mcap(res.companion_log, ["/mavlink/out/SET_ACTUATOR_CONTROL_TARGET"])
    sps = [m for _, m in out["/mavlink/out/SET_ACTUATOR_CONTROL_TARGET"]]
    # lockstep: every sample of the autopilot's is answered, however many hostile datagrams come between
    # (a count that holds on a busy machine too, where the lockstep flight flies slower)
    stamps = np.array([m["time_usec"] for m in sps], dtype=np.int64)
    span_s = (th.sim_end_us - th.sim_start_us) / 1e6
    during = np.count_nonzero((stamps >= th.sim_start_us) & (stamps <= th.sim_end_us))
    assert span_s > 0.5 and during >= 0.99 * span_s * plan.config.loop_rate_hz, (during, span_s)
    c = np.array([m["controls"][:4] for m in sps], dtype=float)  # a logged NaN would be None -> nan
    assert np.all(np.isfinite(c))
    assert np.all(np.abs(c[:, :3]) <= 1.0) and np.all((c[:, 3] >= 0.0) & (c[:, 3] <= 1.0))
    # and the vehicle flew through it: truth attitude within 2° during the fuzz
    tr = read_mcap(res.sitl_log, ["/sitl/truth"])["/sitl/truth"]
    e = np.degrees([m["euler_rad"][:2] for t, m in tr if th.sim_start_us * 1000 <= t <= th.sim_end_us * 1000])
    assert len(e) > 200
    assert np.abs(e).max() < 2.0
