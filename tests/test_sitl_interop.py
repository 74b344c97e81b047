"""The emulated autopilot among real MAVLink tools, in process (real pymavlink encoding, simulated time):
what MAVSDK, QGroundControl and MAVProxy send (NaN in unused params, COMMAND_INT, any system id), the
ArduPilot profile, the parameter protocol, TIMESYNC, EXTENDED_SYS_STATE and AUTOPILOT_VERSION."""

from __future__ import annotations

import dataclasses
import math
import struct
from typing import Any, TypeAlias

import pytest

from asd_mav.mav import mavlink
from sitl_plant.autopilot import AutopilotConfig, FlightMode, ProfileName
from sitl_plant.autopilot.commands import REQUIRED, SUPPORTED
from sitl_plant.autopilot.profile import LINK_EFFICIENCY
from sitl_plant.autopilot.streams import SET_ACTUATOR_TARGET_CAPABILITY, frame_bytes
from sitl_plant.config import SitlConfig
from sitl_plant.session import Simulation, hover_initial

Msg: TypeAlias = Any
NAN = math.nan
OK = mavlink.MAV_RESULT_ACCEPTED
HOVER = 1.4 * 9.80665 / 40.0
#: a meaningful value for each param a supported command reads (the rest are sent as NaN)
MEANINGFUL: dict[int, dict[int, float]] = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: {1: 1.0},
    mavlink.MAV_CMD_DO_SET_MODE: {1: 1.0, 2: 4.0, 3: 3.0},
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: {1: 30.0, 2: 20000.0},
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: {1: 30.0},
    mavlink.MAV_CMD_REQUEST_MESSAGE: {1: float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)},
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: {1: 1.0},
    mavlink.MAV_CMD_NAV_TAKEOFF: {},
    mavlink.MAV_CMD_NAV_LAND: {},
}


def wire(msg: Msg, sysid: int = 245, compid: int = 190) -> Msg:
    """Encode as ``sysid/compid`` (MAVSDK's ids by default) and decode again, as the link does."""
    out = mavlink.MAVLink(None).parse_buffer(msg.pack(mavlink.MAVLink(None, sysid, compid)))
    assert out is not None and len(out) == 1
    return out[0]


def send(sim: Simulation, msg: Msg, **ids: int) -> list[Msg]:
    return list(sim.autopilot.handle(wire(msg, **ids)).replies)


def command_long(cmd: int, p: dict[int, float]) -> Msg:
    params = [p.get(i, NAN) for i in range(1, 8)]
    return mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *params)


def command_int(cmd: int, p: dict[int, float]) -> Msg:
    # COMMAND_INT: x/y unused → INT32_MAX; z (param7) and params 1-4 NaN when unused
    return mavlink.MAVLink_command_int_message(
        1, 1, 0, cmd, 0, 0, *(p.get(i, NAN) for i in (1, 2, 3, 4)), 2**31 - 1, 2**31 - 1, p.get(7, NAN)
    )


def acks(replies: list[Msg]) -> list[int]:
    return [int(m.result) for m in replies if m.get_type() == "COMMAND_ACK"]


def test_the_meaningful_params_table_covers_every_supported_command() -> None:
    assert set(MEANINGFUL) == SUPPORTED
    for cmd, params in REQUIRED.items():
        assert set(params) <= set(MEANINGFUL[cmd]), cmd


@pytest.mark.parametrize("encode", [command_long, command_int], ids=["COMMAND_LONG", "COMMAND_INT"])
@pytest.mark.parametrize("cmd", sorted(SUPPORTED), ids=lambda c: mavlink.enums["MAV_CMD"][c].name)
def test_every_supported_command_with_nan_in_its_unused_params_is_acked_and_not_denied(
    encode: Any, cmd: int
) -> None:
    sim = Simulation(SitlConfig(), 1)
    replies = send(sim, encode(cmd, MEANINGFUL[cmd]))
    results = acks(replies)
    assert len(results) == 1
    assert results[0] != mavlink.MAV_RESULT_DENIED
    assert results[0] != mavlink.MAV_RESULT_UNSUPPORTED
    assert sum(sim.autopilot.rejects.values()) == 0  # NaN where unused is not hostile input


@pytest.mark.parametrize("encode", [command_long, command_int], ids=["COMMAND_LONG", "COMMAND_INT"])
@pytest.mark.parametrize("cmd", sorted(c for c in SUPPORTED if REQUIRED[c]))
def test_nan_in_a_param_the_command_reads_is_denied_and_counted(encode: Any, cmd: int) -> None:
    sim = Simulation(SitlConfig(), 1)
    p = dict(MEANINGFUL[cmd])
    p[REQUIRED[cmd][0]] = NAN
    assert acks(send(sim, encode(cmd, p))) == [mavlink.MAV_RESULT_DENIED]
    assert sum(sim.autopilot.rejects.values()) == 1
    assert not sim.autopilot.armed


@pytest.mark.parametrize("encode", [command_long, command_int], ids=["COMMAND_LONG", "COMMAND_INT"])
@pytest.mark.parametrize("cmd", [mavlink.MAV_CMD_DO_SET_SERVO, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 31999])
def test_unknown_commands_are_unsupported_never_silent(encode: Any, cmd: int) -> None:
    sim = Simulation(SitlConfig(), 1)
    assert acks(send(sim, encode(cmd, {}))) == [mavlink.MAV_RESULT_UNSUPPORTED]


def test_mavsdk_arm_takeoff_land_sequence_from_any_system_id() -> None:
    """MAVSDK's action plugin: ARM (param2 NaN), NAV_TAKEOFF (all NaN), NAV_LAND; system 245/190."""
    sim = Simulation(SitlConfig(), 1)
    assert acks(send(sim, command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, {1: 1.0}))) == [OK]
    assert acks(send(sim, command_long(mavlink.MAV_CMD_NAV_TAKEOFF, {}))) == [OK]
    assert sim.autopilot.mode is FlightMode.AUTO_TAKEOFF
    top = 0.0
    for _ in range(8 * 2000):  # 8 s: climb to the default 2.5 m at 1 m/s, then loiter
        sim.step()
        top = max(top, -sim.plant.pz)
    assert sim.autopilot.mode is FlightMode.AUTO_LOITER
    assert -sim.plant.pz == pytest.approx(2.5, abs=0.15) and top < 3.0  # 1 m/s climb, small overshoot
    assert acks(send(sim, command_int(mavlink.MAV_CMD_NAV_LAND, {}))) == [OK]
    for _ in range(8 * 2000):
        sim.step()
    assert sim.plant.grounded and not sim.autopilot.armed  # AUTO.LAND disarms after touchdown


def test_timesync_is_answered_like_px4_with_the_vehicle_clock() -> None:
    sim = Simulation(SitlConfig(), 1)
    for _ in range(1234):
        sim.step()
    (reply,) = send(sim, mavlink.MAVLink_timesync_message(0, 987_654_321))
    assert reply.get_type() == "TIMESYNC"
    assert reply.tc1 == sim.plant.t_ns == 1234 * 500_000 and reply.ts1 == 987_654_321
    assert send(sim, mavlink.MAVLink_timesync_message(5, 1)) == []  # an answer to someone else: ignored


def test_autopilot_version_extended_sys_state_and_truthful_sys_status() -> None:
    sim = Simulation(SitlConfig(), 1)
    ver = [m for m in send(sim, command_long(520, {1: 1.0})) if m.get_type() == "AUTOPILOT_VERSION"]
    caps = ver[0].capabilities
    for bit in (
        mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
        mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
        1024,  # SET_ACTUATOR_TARGET
    ):
        assert caps & bit == bit
    out = {m.get_type(): m for m in sim.autopilot.due()}
    assert out["EXTENDED_SYS_STATE"].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    st = out["SYS_STATUS"]
    geofence = mavlink.MAV_SYS_STATUS_GEOFENCE
    assert not st.onboard_control_sensors_present & geofence  # no fence claimed …
    assert st.onboard_control_sensors_health & geofence  # … and none "breached" (health 0 = error)
    present, health = st.onboard_control_sensors_present, st.onboard_control_sensors_health
    assert present & health == present  # all it has is healthy
    air = Simulation(SitlConfig(), 1, initial=hover_initial(SitlConfig()))
    ext = next(m for m in air.autopilot.due() if m.get_type() == "EXTENDED_SYS_STATE")
    assert ext.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR


# ---------------------------------------------------------------- the ArduPilot profile


def ardupilot(**kw: float) -> Simulation:
    cfg = SitlConfig(autopilot=AutopilotConfig(profile=ProfileName.ARDUPILOT, **kw))  # type: ignore[arg-type]
    return Simulation(cfg, 1)


def test_ardupilot_profile_heartbeat_and_copter_mode_numbers() -> None:
    sim = ardupilot(prearm_delay_s=0.0)
    hb = next(m for m in sim.autopilot.due() if m.get_type() == "HEARTBEAT")
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.custom_mode == 0  # STABILIZE
    for mode, number in ((FlightMode.AUTO_LAND, 9), (FlightMode.AUTO_LOITER, 5)):
        replies = send(sim, command_long(mavlink.MAV_CMD_DO_SET_MODE, {1: 1.0, 2: float(number)}))
        assert acks(replies) == [OK] and sim.autopilot.mode is mode
        assert [m.custom_mode for m in replies if m.get_type() == "HEARTBEAT"] == [number]
    # GUIDED_NOGPS (20) is the offboard mode: it needs a setpoint stream, as GUIDED's attitude targets do
    assert acks(send(sim, command_long(mavlink.MAV_CMD_DO_SET_MODE, {1: 1.0, 2: 20.0}))) == [
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    ]
    assert acks(send(sim, command_long(mavlink.MAV_CMD_DO_SET_MODE, {1: 1.0, 2: 77.0}))) == [
        mavlink.MAV_RESULT_DENIED
    ]


def test_ardupilot_denies_fast_intervals_and_its_link_caps_what_it_grants() -> None:
    sim = ardupilot()
    imu = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
    for hz, result in ((500, mavlink.MAV_RESULT_DENIED), (400, mavlink.MAV_RESULT_DENIED), (200, OK)):
        p = {1: float(imu), 2: 1e6 / hz}
        assert acks(send(sim, command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, p))) == [result], hz
    got = [m for m in send(sim, command_long(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, {1: float(imu)}))]
    assert [m.interval_us for m in got if m.get_type() == "MESSAGE_INTERVAL"] == [5000]  # as granted
    stamps = []
    for _ in range(2 * 2000):
        stamps += [m.time_usec for m in sim.step() if m.get_type() == "HIGHRES_IMU"]
    rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e6)
    assert rate == pytest.approx(110.0, rel=0.01)  # what a 921600-baud link carries, not 200 Hz


def test_ardupilot_refuses_to_arm_until_its_prearm_checks_pass() -> None:
    sim = ardupilot(prearm_delay_s=2.0)
    replies = send(sim, command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, {1: 1.0}))
    assert acks(replies) == [mavlink.MAV_RESULT_FAILED] and not sim.autopilot.armed
    texts = [m.text for m in replies if m.get_type() == "STATUSTEXT"]
    assert len(texts) == 1 and texts[0].startswith("PreArm: ")
    st = next(m for m in sim.autopilot.due() if m.get_type() == "SYS_STATUS")
    prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert st.onboard_control_sensors_present & prearm and not st.onboard_control_sensors_health & prearm
    for _ in range(round(2.0 * 2000)):
        sim.step()
    st = sim.autopilot.telemetry.sys_status()
    assert st.onboard_control_sensors_health & prearm  # the checks pass now
    assert acks(send(sim, command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, {1: 1.0}))) == [OK]
    assert sim.autopilot.armed


def test_ardupilot_disarms_only_once_its_land_detector_agrees() -> None:
    sim = ardupilot(prearm_delay_s=0.0, land_detect_s=1.0)
    assert acks(send(sim, command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, {1: 1.0}))) == [OK]
    for _ in range(100):  # armed on the ground, a moment: not yet "landed" to the detector
        sim.step()
    disarm = command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, {1: 0.0})
    assert acks(send(sim, disarm)) == [mavlink.MAV_RESULT_FAILED] and sim.autopilot.armed
    ext = sim.autopilot.telemetry.extended_sys_state()
    assert ext.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR  # not landed to the detector yet
    for _ in range(2000):
        sim.step()
    assert acks(send(sim, disarm)) == [OK] and not sim.autopilot.armed


# ---------------------------------------------------------------- parameters


def param_set(sim: Simulation, name: str, value: float) -> list[Msg]:
    return send(
        sim, mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
    )


def test_param_list_read_and_set_like_a_ground_station() -> None:
    sim = Simulation(SitlConfig(), 1)
    values = send(sim, mavlink.MAVLink_param_request_list_message(1, 1))
    names = [m.param_id for m in values]
    assert names[:3] == ["SIH_PAYLOAD_KG", "SIH_INERTIA_SC", "SIH_HARM_AMP"]
    assert [m.param_index for m in values] == list(range(len(values)))
    assert {m.param_count for m in values} == {len(values)}
    (one,) = send(sim, mavlink.MAVLink_param_request_read_message(1, 1, b"SIH_ACT_DELAY", -1))
    assert (one.param_id, one.param_value, one.param_index) == (
        "SIH_ACT_DELAY",
        0.0,
        names.index("SIH_ACT_DELAY"),
    )
    (echo,) = param_set(sim, "SIH_ACT_DELAY", 0.004)
    assert echo.param_value == pytest.approx(0.004) and sim.autopilot.act.delay_us == 4000
    refused = param_set(sim, "SIH_PAYLOAD_KG", 50.0)  # out of range: unchanged value echoed, and why
    assert refused[0].param_value == 0.0 and "refused" in refused[1].text
    assert "unknown" in param_set(sim, "NO_SUCH_PARAM", 1.0)[0].text
    events = [e for e in sim.autopilot.events if e.kind == "param"]
    assert [(e.fields["name"], e.fields["new"]) for e in events] == [("SIH_ACT_DELAY", pytest.approx(0.004))]


def test_payload_set_mid_flight_changes_the_plant_as_a_plant_built_with_it() -> None:
    """SIH_PAYLOAD_KG and SIH_HARM_AMP set in flight: from that instant the plant steps exactly like one
    configured with those values from the start (same state, same rotor commands)."""
    cfg = SitlConfig()
    sim = Simulation(cfg, 1, initial=hover_initial(cfg))
    for _ in range(500):
        sim.step()
    (echo,) = param_set(sim, "SIH_PAYLOAD_KG", 0.145)
    param_set(sim, "SIH_HARM_AMP", 0.4)
    kg = echo.param_value  # 0.145 as PARAM_SET carries it (float32)
    assert kg == pytest.approx(0.145, abs=1e-7)
    other_cfg = dataclasses.replace(
        cfg,
        payload=dataclasses.replace(cfg.payload, mass_kg=kg),
        harmonics=sim.plant.harmonics,
    )
    ref = Simulation(other_cfg, 1, initial=hover_initial(cfg)).plant
    p = sim.plant
    for name in (
        "steps",
        "qw",
        "qx",
        "qy",
        "qz",
        "p",
        "q",
        "r",
        "px",
        "py",
        "pz",
        "vx",
        "vy",
        "vz",
        "grounded",
        "specific_force",
        "harm_torque",
    ):
        setattr(ref, name, getattr(p, name))
    ref.w, ref.theta, ref.w_cmd = list(p.w), list(p.theta), list(p.w_cmd)
    for _ in range(200):
        p.step()
        ref.step()
    assert (p.pz, p.vz, p.p, p.q, p.harm_torque) == (ref.pz, ref.vz, ref.p, ref.q, ref.harm_torque)
    assert p.mass.mass_kg == pytest.approx(1.545, abs=1e-7)


def test_an_injected_motor_fault_scales_that_rotor_only() -> None:
    sim = Simulation(SitlConfig(), 1, initial=hover_initial(SitlConfig()))
    send(sim, mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0, 0, 0, HOVER, 0, 0, 0, 0]))
    send(sim, mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0, 0, 0, HOVER, 0, 0, 0, 0]))
    send(sim, command_long(mavlink.MAV_CMD_DO_SET_MODE, {1: 1.0, 2: 6.0}))
    send(sim, command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, {1: 1.0}))
    healthy = list(sim.plant.w_cmd)
    param_set(sim, "SIH_FAULT_MOT", 2)
    param_set(sim, "SIH_FAULT_EFF", 0.5)
    send(sim, mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0, 0, 0, HOVER, 0, 0, 0, 0]))
    assert sim.plant.w_cmd == [healthy[0], 0.5 * healthy[1], healthy[2], healthy[3]]


# ---------------------------------------------------------------- MAVLink FTP: no file system

FTP_HEADER = "<HBBBBBBI"


def ftp(opcode: int, seq: int = 7, session: int = 0, data: bytes = b"") -> Msg:
    head = struct.pack(FTP_HEADER, seq, session, opcode, len(data), 0, 0, 0, 0)
    return mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, list((head + data).ljust(251, b"\0")))


def ftp_answer(replies: list[Msg]) -> tuple[int, int, int, int, int, bytes]:
    """(seq, session, opcode, size, req_opcode, data) of the one FTP reply."""
    (m,) = [r for r in replies if r.get_type() == "FILE_TRANSFER_PROTOCOL"]
    assert (m.target_system, m.target_component) == (255, 230)  # back to the sender (MAVProxy's ids)
    raw = bytes(m.payload)
    seq, session, op, size, req, _, _, _ = struct.unpack_from(FTP_HEADER, raw)
    return seq, session, op, size, req, raw[12 : 12 + size]


ACK_FTP, NAK_FTP = 128, 129
ERR_INVALID_SESSION, ERR_UNKNOWN_COMMAND, ERR_FILE_PROTECTED, ERR_FILE_NOT_FOUND = 4, 7, 9, 10


@pytest.mark.parametrize(
    ("opcode", "answer", "error"),
    [
        (0, ACK_FTP, None),  # None: always ACKed
        (1, NAK_FTP, ERR_INVALID_SESSION),  # TerminateSession: none is open
        (2, ACK_FTP, None),  # ResetSessions: nothing to reset
        (3, NAK_FTP, ERR_FILE_NOT_FOUND),  # ListDirectory
        (4, NAK_FTP, ERR_FILE_NOT_FOUND),  # OpenFileRO: MAVProxy's @PARAM/param.pck
        (5, NAK_FTP, ERR_INVALID_SESSION),  # ReadFile
        (6, NAK_FTP, ERR_FILE_PROTECTED),  # CreateFile
        (15, NAK_FTP, ERR_INVALID_SESSION),  # BurstReadFile
        (16, NAK_FTP, ERR_FILE_NOT_FOUND),  # ListDirectoryWithTime (ArduPilot's)
        (99, NAK_FTP, ERR_UNKNOWN_COMMAND),
    ],
)
def test_ftp_is_answered_at_once_like_an_autopilot_without_a_file_system(
    opcode: int, answer: int, error: int | None
) -> None:
    sim = Simulation(SitlConfig(), 1)
    path = b"@PARAM/param.pck?withdefaults=1"
    request = ftp(opcode, seq=7, session=3, data=path if opcode in (3, 4, 6, 16) else b"")
    first = ftp_answer(send(sim, request, sysid=255, compid=230))
    seq, session, op, size, req, data = first
    assert (seq, session, op, req) == (8, 3, answer, opcode)  # seq + 1, the session and opcode echoed
    assert (size, data) == ((0, b"") if error is None else (1, bytes((error,))))
    assert ftp_answer(send(sim, request, sysid=255, compid=230)) == first  # a resend: the same answer
    # no file server is claimed, so a ground station knows before it asks
    version = next(
        m
        for m in send(sim, command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, {1: 148.0}))
        if m.get_type() == "AUTOPILOT_VERSION"
    )
    assert not version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_FTP


def test_ftp_for_another_component_and_ftp_replies_are_not_answered() -> None:
    sim = Simulation(SitlConfig(), 1)
    other = ftp(4)
    other.target_component = 100  # a companion's own file server
    assert send(sim, other, sysid=255, compid=230) == []
    assert send(sim, ftp(NAK_FTP), sysid=255, compid=230) == []  # a reply is never answered


def test_ardupilot_ignores_actuator_targets_and_says_so_in_autopilot_version() -> None:
    """ArduPilot has no handler for SET_ACTUATOR_CONTROL_TARGET: no answer, no effect (one event)."""
    sim = ardupilot(prearm_delay_s=0.0)
    reply = send(sim, command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, {1: 148.0}))
    version = next(m for m in reply if m.get_type() == "AUTOPILOT_VERSION")
    assert version.flight_sw_version >> 16 == 0x0407  # ArduPilot 4.7
    assert not version.capabilities & SET_ACTUATOR_TARGET_CAPABILITY
    px4 = send(Simulation(SitlConfig(), 1), command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, {1: 148.0}))
    assert (
        next(m for m in px4 if m.get_type() == "AUTOPILOT_VERSION").capabilities
        & SET_ACTUATOR_TARGET_CAPABILITY
    )
    target = mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.5, 0, 0, 0.6, 0, 0, 0, 0])
    for _ in range(3):
        res = sim.autopilot.handle(wire(target))
        assert res.replies == () and res.setpoint is None and not res.rejected
    assert sim.autopilot.unhandled == 3
    said = [e.text for e in sim.autopilot.events if e.kind == "unhandled"]
    assert said == ["ignored SET_ACTUATOR_CONTROL_TARGET: ardupilot has no handler for it"]
    assert sim.autopilot.last_setpoint_us is None


def imu_rate_on_a_serial_link(baud: int, streams: dict[int, float]) -> tuple[float, float]:
    """(HIGHRES_IMU Hz delivered, streamed bytes per second) over 2 s, the companion's streams asked."""
    sim = ardupilot(prearm_delay_s=0.0, link_baud=baud)  # type: ignore[arg-type]
    for mid, hz in streams.items():
        p = {1: float(mid), 2: 1e6 / hz}
        assert acks(send(sim, command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, p))) == [OK]
    stamps, sent = [], 0
    for _ in range(2 * 2000):
        for m in sim.step():
            sent += frame_bytes(m.get_msgId())
            if m.get_type() == "HIGHRES_IMU":
                stamps.append(m.time_usec)
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e6), sent / 2.0


COMPANION_STREAMS = {
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: 200.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 200.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4: 50.0,
}


def test_the_serial_link_carries_what_its_baud_rate_allows() -> None:
    """ArduCopter's measured figures: ≈ 34 Hz at 115200 baud (the link full), ≈ 110 Hz at 921600 (its
    scheduler, the link not full); below saturation the delivered rate follows the baud rate."""
    slow, slow_bytes = imu_rate_on_a_serial_link(115200, COMPANION_STREAMS)
    assert slow == pytest.approx(34.0, rel=0.03)
    assert slow_bytes <= 115200 / 10 * LINK_EFFICIENCY * 1.02  # never more than the link carries
    half, _ = imu_rate_on_a_serial_link(57600, COMPANION_STREAMS)
    assert half == pytest.approx(slow / 2, rel=0.03)
    fast, fast_bytes = imu_rate_on_a_serial_link(921600, COMPANION_STREAMS)
    assert fast == pytest.approx(110.0, rel=0.01) and fast_bytes < 921600 / 10 * LINK_EFFICIENCY
    # fewer bytes beside it (no position and rotor streams): the same link carries the IMU faster
    imu_only = {k: v for k, v in COMPANION_STREAMS.items() if v == 200.0}
    alone, _ = imu_rate_on_a_serial_link(115200, imu_only)
    assert alone > 1.15 * slow


def test_ardupilot_profile_says_its_prearm_checks_run_and_keeps_them() -> None:
    """ARMING_CHECK = 1 (all checks), as ArduPilot's default: a ground station reading it (MAVProxy) does not
    warn of disabled checks; turning them off is refused, as the checks are the simulated vehicle's own."""
    sim = ardupilot(prearm_delay_s=5.0)
    got = send(sim, mavlink.MAVLink_param_request_read_message(1, 1, b"ARMING_CHECK", -1))
    assert [(m.param_id, m.param_value) for m in got] == [("ARMING_CHECK", 1.0)]
    refused = param_set(sim, "ARMING_CHECK", 0.0)
    assert [m.param_value for m in refused if m.get_type() == "PARAM_VALUE"] == [1.0]
    assert any(m.get_type() == "STATUSTEXT" for m in refused)
    assert acks(send(sim, command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, {1: 1.0}))) == [
        mavlink.MAV_RESULT_FAILED
    ]
