"""Emulated autopilot and sensors in process (no sockets): real pymavlink encoding, simulated time only."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from typing import Any, TypeAlias

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import signal

from asd_mav.mav import mavlink
from sitl_plant.autopilot import (
    AutopilotConfig,
    FlightMode,
    HandleResult,
    RejectReason,
    SetpointKind,
    rate_gains,
)
from sitl_plant.config import SitlConfig
from sitl_plant.dynamics import InitialState
from sitl_plant.dynamics.config import RotorHarmonic
from sitl_plant.sensors import GaussMarkovNoise, SensorsConfig, SensorSuite, StepNoise
from sitl_plant.session import Simulation, hover_initial

Msg: TypeAlias = Any  # a pymavlink message (dynamic fields)
HOVER = 1.4 * 9.80665 / 40.0
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
OK = mavlink.MAV_RESULT_ACCEPTED
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL


def wire(msg: Msg, sysid: int = 1, compid: int = 191) -> Msg:
    """Encode as ``sysid/compid`` would and decode again, as the link does."""
    tx = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    rx = mavlink.MAVLink(None)
    out = rx.parse_buffer(msg.pack(tx))
    assert out is not None and len(out) == 1
    return out[0]


def command(
    sim: Simulation, cmd: int, *p: float, sysid: int = 1, compid: int = 191, target: int = 1
) -> list[Msg]:
    params = [*p, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
    res = sim.autopilot.handle(
        wire(mavlink.MAVLink_command_long_message(target, 1, cmd, 0, *params), sysid, compid)
    )
    return list(res.replies)


def ack_result(replies: list[Msg]) -> int:
    acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1
    return int(acks[0].result)


def actuator(sim: Simulation, controls: list[float], stamp: int | None = None, **kw: int) -> HandleResult:
    c = [*controls, 0, 0, 0, 0, 0, 0, 0, 0][:8]
    t = sim.plant.t_us if stamp is None else stamp
    sysid, compid = kw.pop("sysid", 1), kw.pop("compid", 191)
    msg = mavlink.MAVLink_set_actuator_control_target_message(
        t, kw.get("group", 0), kw.get("target", 1), 1, c
    )
    return sim.autopilot.handle(wire(msg, sysid, compid))


def rates(sim: Simulation, r: tuple[float, float, float], thrust: float, mask: int = 128) -> HandleResult:
    msg = mavlink.MAVLink_set_attitude_target_message(
        sim.plant.t_us // 1000, 1, 1, mask, [1.0, 0.0, 0.0, 0.0], r[0], r[1], r[2], thrust
    )
    return sim.autopilot.handle(wire(msg))


def run(sim: Simulation, seconds: float, each_ms: float = 2.0, feed: object = None) -> list[Msg]:
    """Step ``seconds`` of simulated time; ``feed(sim)`` every ``each_ms`` ms (a setpoint stream)."""
    out: list[Msg] = []
    every = round(each_ms * 1000 / sim.plant.dt_us)
    for i in range(round(seconds * 1e6 / sim.plant.dt_us)):
        if feed is not None and i % every == 0:
            feed(sim)  # type: ignore[operator]
        out += sim.step()
    return out


def offboard_hover(sim: Simulation) -> None:
    """Two setpoints (a stream), OFFBOARD, arm: all at the current instant, so an airborne start stays put."""
    actuator(sim, [0, 0, 0, HOVER])
    actuator(sim, [0, 0, 0, HOVER])
    assert ack_result(command(sim, mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)) == mavlink.MAV_RESULT_ACCEPTED
    assert ack_result(command(sim, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)) == mavlink.MAV_RESULT_ACCEPTED


# ---------------------------------------------------------------- commands and modes


def test_heartbeat_identifies_a_px4_quadrotor_with_px4_custom_modes() -> None:
    sim = Simulation(SitlConfig(), 1)
    hb = next(m for m in sim.autopilot.due() if m.get_type() == "HEARTBEAT")
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED == 0
    assert FlightMode.OFFBOARD.custom_mode == 6 << 16
    assert FlightMode.AUTO_LAND.custom_mode == (4 << 16) | (6 << 24)
    assert FlightMode.from_custom_mode((4 << 16) | (3 << 24)) is FlightMode.AUTO_LOITER


def test_offboard_refused_without_a_setpoint_stream_then_accepted() -> None:
    sim = Simulation(SitlConfig(), 1)
    replies = command(sim, mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    assert ack_result(replies) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert any(m.get_type() == "STATUSTEXT" for m in replies)
    actuator(sim, [0, 0, 0, 0])
    assert (
        ack_result(command(sim, mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0))
        == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    )
    run(sim, 0.4, each_ms=400.0, feed=lambda s: actuator(s, [0, 0, 0, 0]))  # one more, 0.4 s apart: 2.5 Hz
    assert ack_result(command(sim, mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)) == mavlink.MAV_RESULT_ACCEPTED
    assert sim.autopilot.mode is FlightMode.OFFBOARD
    # a stream slower than 2 Hz is not a stream
    sim2 = Simulation(SitlConfig(), 1)
    run(sim2, 1.2, each_ms=600.0, feed=lambda s: actuator(s, [0, 0, 0, 0]))
    assert (
        ack_result(command(sim2, mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0))
        == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    )


def test_mode_and_arming_acks_follow_px4() -> None:
    sim = Simulation(SitlConfig(), 1)
    a = mavlink
    assert ack_result(command(sim, a.MAV_CMD_DO_SET_MODE, 1, 4, 3)) == a.MAV_RESULT_ACCEPTED
    assert sim.autopilot.mode is FlightMode.AUTO_LOITER
    assert ack_result(command(sim, a.MAV_CMD_DO_SET_MODE, 1, 4, 4)) == a.MAV_RESULT_TEMPORARILY_REJECTED
    assert ack_result(command(sim, a.MAV_CMD_DO_SET_MODE, 1, 9, 0)) == a.MAV_RESULT_DENIED
    assert ack_result(command(sim, a.MAV_CMD_DO_SET_MODE, 0, 7, 0)) == a.MAV_RESULT_DENIED
    assert ack_result(command(sim, a.MAV_CMD_COMPONENT_ARM_DISARM, 1)) == a.MAV_RESULT_ACCEPTED
    assert sim.autopilot.armed
    assert ack_result(command(sim, a.MAV_CMD_COMPONENT_ARM_DISARM, 1)) == a.MAV_RESULT_ACCEPTED
    assert ack_result(command(sim, a.MAV_CMD_COMPONENT_ARM_DISARM, 3)) == a.MAV_RESULT_UNSUPPORTED
    assert ack_result(command(sim, a.MAV_CMD_COMPONENT_ARM_DISARM, 0)) == a.MAV_RESULT_ACCEPTED
    assert not sim.autopilot.armed
    assert ack_result(command(sim, a.MAV_CMD_NAV_TAKEOFF)) == a.MAV_RESULT_TEMPORARILY_REJECTED  # disarmed
    assert ack_result(command(sim, a.MAV_CMD_DO_SET_SERVO, 1, 1500)) == a.MAV_RESULT_UNSUPPORTED
    # any sender may command, as PX4 obeys any ground station (MAVSDK is 245/190, MAVProxy 255/230)
    for sysid, compid in ((255, 190), (245, 190), (255, 230), (7, 0)):
        assert ack_result(command(sim, ARM, 1, sysid=sysid, compid=compid)) == a.MAV_RESULT_ACCEPTED
    assert sim.autopilot.armed and sim.autopilot.rejects[RejectReason.UNKNOWN_PEER] == 0


def test_configured_peers_restrict_who_is_obeyed() -> None:
    cfg = SitlConfig(autopilot=AutopilotConfig(peers=((1, 191), (255, 190))))
    sim = Simulation(cfg, 1)
    a = mavlink
    assert ack_result(command(sim, ARM, 1, sysid=255, compid=190)) == a.MAV_RESULT_ACCEPTED
    assert not [m for m in command(sim, ARM, 0, sysid=7, compid=1) if m.get_type() == "COMMAND_ACK"]
    assert sim.autopilot.armed and sim.autopilot.rejects[RejectReason.UNKNOWN_PEER] == 1


def test_disarm_in_the_air_is_rejected_unless_forced() -> None:
    sim = Simulation(SitlConfig(), 1, initial=hover_initial(SitlConfig()))
    offboard_hover(sim)
    run(sim, 0.05, feed=lambda s: actuator(s, [0, 0, 0, HOVER]))
    assert (
        ack_result(command(sim, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0))
        == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    )
    assert sim.autopilot.armed
    assert (
        ack_result(command(sim, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196))
        == mavlink.MAV_RESULT_ACCEPTED
    )
    assert not sim.autopilot.armed and sim.plant.w_cmd == [0.0] * 4


def test_message_intervals_and_requests() -> None:
    sim = Simulation(SitlConfig(), 1)
    a = mavlink
    assert ack_result(command(sim, a.MAV_CMD_SET_MESSAGE_INTERVAL, 105, 2000)) == a.MAV_RESULT_ACCEPTED
    assert (
        ack_result(command(sim, a.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 100)) == a.MAV_RESULT_ACCEPTED
    )  # → the physics-step cap (2 kHz)
    assert ack_result(command(sim, a.MAV_CMD_SET_MESSAGE_INTERVAL, 32, -1)) == a.MAV_RESULT_ACCEPTED
    assert ack_result(command(sim, a.MAV_CMD_SET_MESSAGE_INTERVAL, 11030, 20000)) == a.MAV_RESULT_ACCEPTED
    assert ack_result(command(sim, a.MAV_CMD_SET_MESSAGE_INTERVAL, 1, 0)) == a.MAV_RESULT_ACCEPTED
    assert ack_result(command(sim, a.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000)) == a.MAV_RESULT_UNSUPPORTED
    assert ack_result(command(sim, a.MAV_CMD_SET_MESSAGE_INTERVAL, 105, -7)) == a.MAV_RESULT_DENIED
    assert ack_result(command(sim, a.MAV_CMD_SET_MESSAGE_INTERVAL, 105, math.nan)) == a.MAV_RESULT_DENIED
    iv = sim.autopilot.stream_intervals_us()
    assert iv[105] == 2000 and iv[30] == 500 and 32 not in iv and iv[11030] == 20000 and iv[1] == 1_000_000
    out = run(sim, 2.0)
    imu_t = np.array([m.time_usec for m in out if m.get_type() == "HIGHRES_IMU"])
    att_t = np.array([m.time_boot_ms for m in out if m.get_type() == "ATTITUDE"])
    assert set(np.diff(imu_t)[1:]) == {2000} and len(imu_t) in (1000, 1001)
    assert set(np.diff(att_t)[1:]) == {0, 1} and len(att_t) in (4000, 4001)  # 2 kHz, ms stamps
    assert sum(m.get_type() == "ESC_TELEMETRY_1_TO_4" for m in out) in (100, 101)
    assert not [m for m in out if m.get_type() == "LOCAL_POSITION_NED"]
    replies = command(sim, a.MAV_CMD_REQUEST_MESSAGE, 32)
    assert ack_result(replies) == a.MAV_RESULT_ACCEPTED and replies[1].get_type() == "LOCAL_POSITION_NED"
    replies = command(sim, a.MAV_CMD_REQUEST_MESSAGE, 244, 105)
    assert replies[1].get_type() == "MESSAGE_INTERVAL" and replies[1].interval_us == 2000
    assert ack_result(command(sim, a.MAV_CMD_REQUEST_MESSAGE, 148)) == a.MAV_RESULT_ACCEPTED
    assert ack_result(command(sim, a.MAV_CMD_REQUEST_MESSAGE, 77)) == a.MAV_RESULT_UNSUPPORTED


def test_a_rate_change_lands_on_its_interval_grid_wherever_it_is_handled() -> None:
    def imu_times(at_step: int) -> list[int]:
        sim = Simulation(SitlConfig(), 1)
        out = []
        for k in range(240):
            if k == at_step:
                assert ack_result(command(sim, INTERVAL, 105, 2000)) == OK
            out += [m.time_usec for m in sim.step() if m.get_type() == "HIGHRES_IMU"]
        return out

    early, late = imu_times(41), imu_times(43)  # handled at 20.5 ms and 21.5 ms: both take effect at 22 ms
    assert early == late
    assert early[1:3] == [20000, 22000] and set(np.diff(early[2:])) == {2000}
    assert imu_times(45)[2] == 24000  # handled at 22.5 ms: the next grid time


def test_default_streams_and_time_fields_are_simulated_time() -> None:
    sim = Simulation(SitlConfig(), 1)
    out = sim.autopilot.due() + run(sim, 1.0)
    names = [m.get_type() for m in out]
    assert names.count("HEARTBEAT") == 2 and names.count("SYS_STATUS") == 2
    assert names.count("HIGHRES_IMU") == 51 and names.count("ATTITUDE") == 51
    imu_t = [m.time_usec for m in out if m.get_type() == "HIGHRES_IMU"]
    assert imu_t == list(range(0, 1_000_001, 20_000))
    att_t = [m.time_boot_ms for m in out if m.get_type() == "ATTITUDE"]
    assert att_t == list(range(0, 1001, 20))


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("controls", "kw", "reason"),
    [
        ([math.nan, 0, 0, 0.5], {}, RejectReason.NON_FINITE),
        ([0, math.inf, 0, 0.5], {}, RejectReason.NON_FINITE),
        ([1.5, 0, 0, 0.5], {}, RejectReason.OUT_OF_RANGE),
        ([0, 0, 0, 1.2], {}, RejectReason.OUT_OF_RANGE),
        ([0, 0, 0, -0.1], {}, RejectReason.OUT_OF_RANGE),
        ([0, 0, 0, 0.5], {"target": 2}, RejectReason.WRONG_TARGET),
        ([0, 0, 0, 0.5], {"group": 1}, RejectReason.UNSUPPORTED),
        ([0, 0, 0, 0.5], {"sysid": 42, "compid": 1}, RejectReason.UNKNOWN_PEER),
    ],
)
def test_bad_actuator_setpoints_are_dropped_counted_and_never_applied(
    controls: list[float], kw: dict[str, int], reason: RejectReason
) -> None:
    cfg = SitlConfig(autopilot=AutopilotConfig(peers=((1, 191), (255, 190))))  # so a stranger is refused
    sim = Simulation(cfg, 1, initial=hover_initial(cfg))
    offboard_hover(sim)
    before = list(sim.plant.w_cmd)
    res = actuator(sim, controls, **kw)
    assert res.setpoint is None
    assert sim.autopilot.rejects[reason] == 1 and sum(sim.autopilot.rejects.values()) == 1
    assert sim.plant.w_cmd == before
    assert [m.get_type() for m in res.replies] == ["STATUSTEXT"]
    # rate-limited: a second bad one right away is counted but not warned about
    res2 = actuator(sim, controls, **kw)
    assert sim.autopilot.rejects[reason] == 2 and res2.replies == ()


@pytest.mark.parametrize(
    ("r", "thrust", "mask", "reason"),
    [
        ((math.nan, 0.0, 0.0), 0.3, 128, RejectReason.NON_FINITE),
        ((0.0, 0.0, 0.0), math.nan, 128, RejectReason.NON_FINITE),
        ((25.0, 0.0, 0.0), 0.3, 128, RejectReason.OUT_OF_RANGE),
        ((0.0, 0.0, 0.0), 1.5, 128, RejectReason.OUT_OF_RANGE),
        ((0.0, 0.0, 0.0), 0.3, 128 | 64, RejectReason.UNSUPPORTED),
    ],
)
def test_bad_rate_setpoints_are_dropped(
    r: tuple[float, float, float], thrust: float, mask: int, reason: RejectReason
) -> None:
    sim = Simulation(SitlConfig(), 1)
    res = rates(sim, r, thrust, mask)
    assert res.setpoint is None and sim.autopilot.rejects[reason] == 1
    assert sim.autopilot.setpoint_kind is SetpointKind.NONE


# ---------------------------------------------------------------- failsafe and landing


def test_offboard_loss_failsafe_after_timeout_then_land_and_disarm() -> None:
    sim = Simulation(SitlConfig(), 1, initial=hover_initial(SitlConfig(), 3.0))
    offboard_hover(sim)
    run(sim, 0.5, feed=lambda s: actuator(s, [0, 0, 0, HOVER]))
    last = sim.autopilot.last_setpoint_us  # the last valid setpoint, simulated µs
    assert last is not None
    t_mode = None
    at_change: list[Msg] = []
    while sim.plant.t_us < last + 2_000_000:
        out = sim.step()
        if t_mode is None and sim.autopilot.mode is FlightMode.AUTO_LOITER:
            t_mode = sim.plant.t_us
            at_change = out
    assert t_mode is not None
    assert 1.0 < (t_mode - last) / 1e6 <= 1.0 + 2 * sim.plant.dt_s
    # STATUSTEXT and a HEARTBEAT with the new mode go out at once, not at the next 1 Hz tick
    assert any(m.get_type() == "STATUSTEXT" and "offboard" in m.text for m in at_change)
    hb = [m for m in at_change if m.get_type() == "HEARTBEAT"]
    assert hb and hb[0].custom_mode == FlightMode.AUTO_LOITER.custom_mode
    # level hold keeps it up, then AUTO.LAND takes it down and disarms after touchdown
    assert abs(sim.plant.pz + 3.0) < 0.05 and abs(sim.plant.vz) < 0.05
    run(sim, 2.0)
    assert sim.autopilot.mode is FlightMode.AUTO_LAND
    run(sim, 8.0)
    assert sim.plant.grounded and not sim.autopilot.armed
    kinds = [e.kind for e in sim.autopilot.events]
    assert "failsafe" in kinds and kinds.count("mode") >= 3


# ---------------------------------------------------------------- inner rate loop tuning


def test_a_motor_faster_than_the_poles_allow_keeps_the_bandwidth_with_no_derivative_action() -> None:
    """t_m = 6 ms < 1/(20 + 100 + 1) s: the fast pole moves to 1/t_m − 21 ≈ 145.7 rad/s, kd = 0, and the
    closed loop keeps its poles at −1 and −20 rad/s."""
    tuning = SitlConfig().autopilot.inner
    tm = 0.006
    g = rate_gains(tuning, tm)
    assert g.kd == 0.0
    poles = np.roots([tm, 1 + g.kd, g.kp_1_s, g.ki_1_s2])
    assert_allclose(sorted(-poles.real), [1.0, 20.0, 1 / tm - 21.0], rtol=1e-9)
    assert_allclose(poles.imag, 0.0, atol=1e-9)
    nominal = rate_gains(tuning, 0.01)  # slower motors than the limit: the configured poles, unchanged
    nominal_poles = np.roots([0.01, 1 + nominal.kd, nominal.kp_1_s, nominal.ki_1_s2])
    assert_allclose(sorted(-nominal_poles.real), [1.0, 20.0, 100.0], rtol=1e-9)


def test_inner_rate_loop_is_close_to_first_order_at_20_rad_s() -> None:
    cfg = SitlConfig()
    g = rate_gains(cfg.autopilot.inner, cfg.airframe.motor_time_constant_s)
    tm = cfg.airframe.motor_time_constant_s
    # the designed closed loop: ω/ω_sp = (kp s + ki) / (tm s³ + (1 + kd) s² + kp s + ki), poles -1, -20, -100
    poles = np.roots([tm, 1 + g.kd, g.kp_1_s, g.ki_1_s2])
    assert_allclose(sorted(-poles.real), [1.0, 20.0, 100.0], rtol=1e-9)
    assert_allclose(g.ki_1_s2 / g.kp_1_s, 1.0 * 2000 / (2000 + 120), rtol=1e-12)  # the zero nearly cancels -1
    sim = Simulation(cfg, 1, initial=hover_initial(cfg))
    run(sim, 0.1, feed=lambda s: rates(s, (0.0, 0.0, 0.0), HOVER))
    assert ack_result(command(sim, mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)) == mavlink.MAV_RESULT_ACCEPTED
    command(sim, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    run(sim, 0.2, feed=lambda s: rates(s, (0.0, 0.0, 0.0), HOVER))
    step = 0.2
    t, p = [], []
    for i in range(int(0.4 / sim.plant.dt_s)):
        if i % 4 == 0:
            rates(sim, (step, 0.0, 0.0), HOVER)
        sim.step()
        t.append(sim.plant.t_us)
        p.append(sim.plant.p)
    tt = (np.array(t) - t[0]) * 1e-6 + sim.plant.dt_s
    model = signal.lti([g.kp_1_s, g.ki_1_s2], [tm, 1 + g.kd, g.kp_1_s, g.ki_1_s2])
    _, y = signal.step(model, T=tt)
    assert_allclose(np.array(p), step * y, atol=0.06 * step)
    first_order = step * (1 - np.exp(-20.0 * tt))
    lagged = step * (1 - np.exp(-20.0 * np.maximum(tt - 0.01, 0)))  # 1/(s+20) plus the 10 ms fast pole
    assert np.max(np.abs(np.array(p) - lagged)) < 0.1 * step
    assert np.max(np.abs(np.array(p) - first_order)) < 0.2 * step


# ---------------------------------------------------------------- sensors


def test_step_noise_is_one_big_table_read_by_step_whatever_is_skipped() -> None:
    ref = np.random.default_rng(5).standard_normal((7 * 5, 3))
    every = StepNoise(np.random.default_rng(5), 3, block_steps=7)
    assert_allclose([every.at(k) for k in range(35)], ref, rtol=0, atol=0)
    sparse = StepNoise(np.random.default_rng(5), 3, block_steps=7)
    for k in (2, 2, 3, 20, 34):  # repeats and whole skipped blocks: the same rows
        assert sparse.at(k) == ref[k].tolist()
    with pytest.raises(ValueError, match="before the current block"):
        sparse.at(3)


def test_gauss_markov_noise_runs_every_step_and_matches_the_recursion() -> None:
    a = math.exp(-1.0 / 40.0)
    gm = GaussMarkovNoise(np.random.default_rng(8), 2, 0.5, 40.0, white=1, block_steps=16)
    rng = np.random.default_rng(8)
    e = 0.5 * rng.standard_normal(2)
    rows = []
    for _ in range(4):
        blk = rng.standard_normal((16, 3))
        for r in blk:
            e = a * e + 0.5 * math.sqrt(1 - a * a) * r[:2]
            rows.append([e[0], e[1], r[2]])
    sparse = [gm.at(k) for k in (0, 5, 40, 63)]  # samples far apart see the process that ran in between
    assert_allclose(sparse, [rows[k] for k in (0, 5, 40, 63)], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("block_steps", [1, 5, 64, 2048])
def test_the_noise_block_size_changes_no_value(block_steps: int) -> None:
    """Blocks only set how much is drawn at once: white and Gauss–Markov rows are equal, bit for bit, to
    those of one 4096-step block, also read sparsely across block ends."""
    steps = (0, 1, 63, 64, 65, 700, 2047, 2048, 2049, 3001, 4095)
    for make in (
        lambda b: StepNoise(np.random.default_rng(11), 6, block_steps=b),
        lambda b: GaussMarkovNoise(np.random.default_rng(12), 3, 0.01, 200.0, white=3, block_steps=b),
    ):
        ref, noise = make(4096), make(block_steps)
        assert [noise.at(k) for k in steps] == [ref.at(k) for k in steps]


def test_a_sample_does_not_depend_on_which_samples_came_before() -> None:
    """Extra ATTITUDE/IMU/ESC samples (a rate change, a REQUEST_MESSAGE) leave later values as they were."""

    def samples(extra: bool) -> list[object]:
        sim = Simulation(SitlConfig(), 6, initial=hover_initial(SitlConfig()))
        out: list[object] = []
        for k in range(1, 401):
            sim.plant.step()
            if extra and k % 3 == 0:
                sim.sensors.attitude.sample(sim.plant)
                sim.sensors.imu.sample(sim.plant)
                sim.sensors.esc.sample_rpm(sim.plant)
            if k % 100 == 0:
                s = sim.sensors
                out += [s.attitude.sample(sim.plant), s.imu.sample(sim.plant), s.esc.sample_rpm(sim.plant)]
        return out

    assert samples(False) == samples(True)


def test_sensor_noise_statistics_seeding_and_vibration_in_the_accelerometer() -> None:
    cfg = SensorsConfig()
    harm = tuple(RotorHarmonic(i, 1, 0.2, 0.0) for i in (1, 2, 3, 4))  # in phase: a net vertical force
    sc = SitlConfig(harmonics=harm)
    w = sc.airframe.hover_rotor_speed_rad_s
    sim = Simulation(sc, 3, initial=InitialState(pos_ned_m=(0, 0, -100), rotor_speed_rad_s=(w,) * 4))
    sim.plant.set_rotor_commands(w, w, w, w)
    n = 4000
    gyro, acc, rpm, t = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 4)), np.empty(n)
    truth_p, truth_f = np.empty(n), np.empty(n)
    for i in range(n):
        sim.plant.step()
        s = sim.sensors.imu.sample(sim.plant)
        gyro[i], acc[i], t[i] = s.gyro_rad_s, s.accel_m_s2, s.t_us * 1e-6
        rpm[i] = sim.sensors.esc.sample_rpm(sim.plant)
        truth_p[i], truth_f[i] = sim.plant.p, sim.plant.specific_force[2]
    gerr = gyro[:, 0] - truth_p
    assert_allclose(np.std(gerr), cfg.gyro_noise_rad_s, rtol=0.05)
    assert abs(np.mean(gerr)) < 4 * cfg.gyro_bias_sigma_rad_s
    # the accelerometer sees the lift fluctuation: 4 A / m at ϖ
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones(n)])
    coef, *_ = np.linalg.lstsq(basis, acc[:, 2], rcond=None)
    assert_allclose(math.hypot(coef[0], coef[1]), 4 * 0.2 / 1.4, rtol=0.03)
    assert_allclose(np.std(acc[:, 2] - truth_f), cfg.accel_noise_m_s2, rtol=0.05)
    assert_allclose(np.mean(rpm), w * 60 / (2 * math.pi), atol=1.0)
    assert_allclose(np.std(rpm), cfg.rpm_noise, rtol=0.1)

    # same seed → same samples; another seed → different samples
    def first_samples(seed: int) -> list[float]:
        s2 = Simulation(sc, seed)
        return [v for _ in range(5) for v in s2.sensors.imu.sample(s2.plant).gyro_rad_s]

    assert first_samples(3) == first_samples(3)
    assert first_samples(3) != first_samples(4)


def test_attitude_estimate_error_is_bounded_and_correlated() -> None:
    cfg = SensorsConfig()
    sim = Simulation(SitlConfig(), 9)
    suite = SensorSuite.from_seed(cfg, 9, sim.plant.dt_s)
    errs = []
    for _ in range(20000):
        for _ in range(10):
            sim.plant.step()
        errs.append(suite.attitude.sample(sim.plant).euler_rad[0])  # truth is level: this is the error
    e = np.array(errs)
    assert_allclose(np.std(e), cfg.attitude_error_sigma_rad, rtol=0.35)  # 100 s over τ = 2 s: few samples
    lag1 = np.corrcoef(e[:-1], e[1:])[0, 1]
    assert_allclose(lag1, math.exp(-0.005 / cfg.attitude_error_time_constant_s), atol=0.01)


@pytest.mark.parametrize("kind", ["actuator", "actuator_delayed", "actuator_jittered", "rates"])
def test_batched_advance_is_bit_identical_to_single_steps(kind: str) -> None:
    cfg = SitlConfig(harmonics=tuple(RotorHarmonic(i, 1, 0.1, i * 0.7) for i in (1, 2, 3, 4)))
    if kind == "actuator_delayed":  # held setpoints must end a batch at their application time
        cfg = replace(cfg, autopilot=replace(cfg.autopilot, actuator_delay_s=0.0023))
    if kind == "actuator_jittered":  # ... and at the period each jittered one takes effect in
        cfg = replace(cfg, autopilot=replace(cfg.autopilot, actuator_delay_s=0.001, link_jitter_s=0.0027))

    def fly(batched: bool) -> tuple[list[tuple[str, Any]], object]:
        sim = Simulation(cfg, 4, initial=hover_initial(cfg))
        command(sim, INTERVAL, 105, 2000)
        if kind != "rates":
            offboard_hover(sim)
        else:
            rates(sim, (0.0, 0.0, 0.0), HOVER)
            rates(sim, (0.0, 0.0, 0.0), HOVER)
            command(sim, SET_MODE, 1, 6, 0)
            command(sim, ARM, 1)
        log: list[tuple[str, Any]] = []
        end = 1.5e6  # setpoints stop at 0.4 s: failsafe at 1.4 s inside the run
        while sim.plant.t_us < end:
            out = sim.advance(10_000)[0] if batched else sim.step()
            for m in out:
                log.append((m.get_type(), m.to_dict()))
                if m.get_type() == "HIGHRES_IMU" and m.time_usec < 400_000:
                    u = [0.1 * math.sin(m.time_usec * 1e-4), 0.0, 0.0, HOVER]
                    if kind != "rates":
                        actuator(sim, u, stamp=m.time_usec)
                    else:
                        rates(sim, (u[0], 0.0, 0.0), HOVER)
        return log, sim.plant.state()

    a_log, a_state = fly(True)
    b_log, b_state = fly(False)
    assert a_state == b_state
    assert a_log == b_log  # same messages, same sensor samples
    assert "STATUSTEXT" in [n for n, _ in a_log]  # the failsafe happened in both


def test_attitude_quaternion_setpoint_is_tracked() -> None:
    from sitl_plant.dynamics.rotation import euler_to_quat, quat_to_euler

    cfg = SitlConfig()
    sim = Simulation(cfg, 2, initial=hover_initial(cfg))
    q = euler_to_quat(0.2, -0.1, 0.3)

    def feed(s: Simulation) -> None:
        msg = mavlink.MAVLink_set_attitude_target_message(s.plant.t_us // 1000, 1, 1, 7, q, 0, 0, 0, HOVER)
        s.autopilot.handle(wire(msg))  # mask 7: ignore the body rates, use the quaternion

    feed(sim)
    feed(sim)
    assert ack_result(command(sim, SET_MODE, 1, 6, 0)) == OK
    command(sim, ARM, 1)
    run(sim, 2.0, feed=feed)
    assert sim.autopilot.setpoint_kind is SetpointKind.ATTITUDE
    assert_allclose(quat_to_euler(*sim.plant.state().quat_wxyz), (0.2, -0.1, 0.3), atol=0.01)


def test_x_configuration_holds_level_in_rates_mode_with_a_payload() -> None:
    from sitl_plant.dynamics import AirframeConfig, Configuration, PayloadConfig

    cfg = SitlConfig(
        airframe=AirframeConfig(configuration=Configuration.X),
        payload=PayloadConfig(mass_kg=0.145, offset_m=(0.02, 0.0, 0.05)),
    )
    sim = Simulation(cfg, 5, initial=hover_initial(cfg))
    thrust = HOVER * (1.4 + 0.145) / 1.4
    rates(sim, (0.0, 0.0, 0.0), thrust)
    rates(sim, (0.0, 0.0, 0.0), thrust)
    assert ack_result(command(sim, SET_MODE, 1, 6, 0)) == OK
    command(sim, ARM, 1)
    run(sim, 1.0, feed=lambda s: rates(s, (0.0, 0.0, 0.0), thrust))
    # the offset CoM pitches the vehicle; the rate loop's integral holds the rate at zero
    assert_allclose(sim.plant.state().rate_rad_s, (0.0, 0.0, 0.0), atol=0.02)
    assert abs(sim.plant.vz) < 0.2


def test_actuator_delay_applies_each_setpoint_at_its_stamp_plus_the_delay() -> None:
    """``actuator_delay_s`` = 2 ms: a setpoint answering the sample stamped t reaches the rotors at t + 2 ms
    exactly (not on arrival), a future stamp waits no longer than the delay, an old one applies at once."""
    cfg = SitlConfig()
    cfg = replace(cfg, autopilot=replace(cfg.autopilot, actuator_delay_s=0.002))
    sim = Simulation(cfg, 0, initial=hover_initial(cfg))
    offboard_hover(sim)
    run(sim, 0.1, feed=lambda s: actuator(s, [0, 0, 0, HOVER]))
    hover = tuple(sim.plant.w_cmd)
    t0 = sim.plant.t_us
    actuator(sim, [0.5, 0, 0, HOVER], stamp=t0)
    changed_at = None
    while sim.plant.t_us < t0 + 5000:
        sim.step()
        if changed_at is None and tuple(sim.plant.w_cmd) != hover:
            changed_at = sim.plant.t_us - sim.plant.dt_us  # the step that ran with the new command
    assert changed_at == t0 + 2000
    rolled = tuple(sim.plant.w_cmd)
    t1 = sim.plant.t_us
    actuator(sim, [0, 0, 0, HOVER], stamp=t1 + 10_000_000)  # from the future: held for the delay only
    while sim.plant.t_us < t1 + 2000:
        sim.step()
        assert tuple(sim.plant.w_cmd) == rolled
    sim.step()  # control() at t1 + 2 ms applies it
    assert tuple(sim.plant.w_cmd) == hover
    actuator(sim, [0.5, 0, 0, HOVER], stamp=sim.plant.t_us - 3000)  # older than the delay: at once
    assert tuple(sim.plant.w_cmd) == rolled


def test_imu_noise_sigma_setter_scales_the_same_noise_sequence() -> None:
    """``set_noise_sigma`` scales the white noise; the draws (and the bias) stay those of the seed."""
    cfg = SensorsConfig()

    def errors(scale: float) -> np.ndarray:
        sim = Simulation(SitlConfig(), 5, initial=hover_initial(SitlConfig()))
        imu = sim.sensors.imu
        assert imu.noise_sigma == (cfg.gyro_noise_rad_s, cfg.accel_noise_m_s2)
        imu.set_noise_sigma(scale * cfg.gyro_noise_rad_s, scale * cfg.accel_noise_m_s2)
        assert imu.noise_sigma == (scale * cfg.gyro_noise_rad_s, scale * cfg.accel_noise_m_s2)
        out = []
        for _ in range(200):
            sim.plant.step()
            s = imu.sample(sim.plant)
            out.append(s.gyro_rad_s[0] - sim.plant.p)
        return np.array(out)

    e0, e1, e3 = errors(0.0), errors(1.0), errors(3.0)
    assert np.ptp(e0) == 0.0  # no noise: the bias alone
    assert_allclose(e3 - e0, 3.0 * (e1 - e0), rtol=1e-9, atol=1e-15)


def _jittered_flight(seed: int, seconds: float = 2.0) -> tuple[list[Any], list[float], dict[int, Any]]:
    """Hover in OFFBOARD with ``link_jitter_s`` = 2.7 ms (p99 5 ms), a setpoint stamped now every 2 ms with
    changing roll and pitch torques: (what took effect, rotor 1's command in each physics period, stamp →
    rotor commands)."""
    cfg = SitlConfig()
    cfg = replace(cfg, autopilot=replace(cfg.autopilot, link_jitter_s=0.0027))
    sim = Simulation(cfg, seed, initial=hover_initial(cfg))
    offboard_hover(sim)
    run(sim, 0.02)  # the arming setpoints take effect
    act = sim.autopilot.act
    act.record_applied = True
    act.applied.clear()
    sent: dict[int, Any] = {}
    held: list[float] = []
    for i in range(round(seconds * 1e6 / sim.plant.dt_us)):
        if i % 4 == 0:
            t = sim.plant.t_us
            actuator(sim, [0.3 * math.sin(i * 0.37), 0.3 * math.cos(i * 0.29), 0, HOVER], stamp=t)
            sent[t] = next(e[3] for e in act.delayed if e[2] == t)
        sim.step()
        held.append(sim.plant.w_cmd[0])  # what rotor 1 was commanded during that period
    return list(act.applied), held, sent


def test_link_jitter_delays_each_setpoint_by_two_seeded_uniform_legs() -> None:
    """Each setpoint takes effect U1 + U2 after its stamp, U in [0, 2.7 ms]: the distribution of that sum
    (mean 2.7 ms, p99 a(2 − √0.02) = 5.02 ms; 1000 draws: σ ≈ 35 µs and ≈ 60 µs), some overtaking the one
    before, the same for the same seed and not for another."""
    applied, _, sent = _jittered_flight(3)
    assert len(applied) == len(sent) == 1000
    delays = np.array([a.applied_us - a.answers_us for a in applied], float)
    assert delays.min() >= 0 and delays.max() <= 5400
    assert abs(delays.mean() - 2700.0) < 150.0
    assert abs(np.percentile(delays, 99) - 2700.0 * (2 - math.sqrt(0.02))) < 300.0
    order = [a.answers_us for a in applied]
    assert order != sorted(order)  # some overtook the one before them, as on the real jittery link
    assert [a.applied_us for a in applied] == sorted(a.applied_us for a in applied)  # applied as they came
    again, _, _ = _jittered_flight(3, 0.2)
    other, _, _ = _jittered_flight(4, 0.2)
    assert again == applied[: len(again)]
    assert [a.applied_us for a in other] != [a.applied_us for a in again]


def test_link_jitter_blends_each_period_to_the_exact_integral_of_what_held() -> None:
    """Rotor 1's command summed over the physics periods equals the integral of the setpoints' commands,
    each held from its time of effect to the next one's (blended periods included), to float rounding."""
    applied, held, sent = _jittered_flight(5, 1.0)
    dt = 500
    start = (applied[0].applied_us // dt + 1) * dt  # a tick after the first took effect
    ticks = [min(sent) + k * dt for k in range(len(held))]  # the first setpoint is stamped at its tick
    end = applied[-1].applied_us - applied[-1].applied_us % dt  # the tick before the last one took effect
    got = sum(w * dt for t, w in zip(ticks, held, strict=True) if start <= t < end)
    want = 0.0
    for a, b in itertools.pairwise(applied):
        lo, hi = max(a.applied_us, start), min(b.applied_us, end)
        if hi > lo:
            want += sent[a.answers_us][0] * (hi - lo)
    assert len([t for t in ticks if start <= t < end]) > 1900
    assert np.ptp(held) > 1.0  # rad/s: the commands change from setpoint to setpoint
    assert got == pytest.approx(want, rel=1e-12)


def test_link_jitter_out_of_range_is_refused_by_name() -> None:
    from asd_mav.errors import ConfigError
    from sitl_plant.autopilot import AutopilotConfig

    for bad in (-0.001, 0.06, math.nan):
        with pytest.raises(ConfigError, match="link_jitter_s"):
            AutopilotConfig(link_jitter_s=bad)
