"""The link session's handshake and watchdogs, driven by a scripted autopilot over real loopback UDP.

The fake autopilot below is a real socket speaking real pymavlink; the test steps both sides in turn (no
threads, no sleeps) and moves a ManualClock for the wall-clock retries and watchdogs.
"""

from __future__ import annotations

import math
import socket
from collections.abc import Callable
from dataclasses import dataclass, field

import pytest

from asd_mav.link import (
    LinkConfig,
    LinkFault,
    LinkSession,
    LinkState,
    SetpointKind,
    StreamRequest,
    UdpTransport,
    decode_setpoint,
    neutral_setpoint,
)
from asd_mav.link.dialect import (
    PX4_MAIN_MODE_OFFBOARD,
    SET_ACTUATOR_TARGET_CAPABILITY,
    ArduPilotCopterDialect,
    AutopilotVersion,
    OutputChoice,
    Px4Dialect,
    choose_output,
)
from asd_mav.mav import mavlink
from asd_mav.timebase import ManualClock

STREAMS = (
    StreamRequest(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 500.0),
    StreamRequest(mavlink.MAVLINK_MSG_ID_ATTITUDE, 500.0),
    StreamRequest(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0),
    StreamRequest(mavlink.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4, 50.0, optional=True),
)
RATE_MAX = (3.0, 3.0, 2.0)


@dataclass
class FakeAutopilot:
    """A scripted autopilot on a real UDP socket: heartbeats, ACKs, params, and sensor samples on demand."""

    companion_port: int
    system: int = 1
    autopilot: int = mavlink.MAV_AUTOPILOT_PX4
    drop_first: int = 0  # ignore this many COMMAND_LONGs (lost on the way)
    refuse: dict[int, int] = field(default_factory=dict)  # command -> MAV_RESULT
    params: dict[str, float] = field(default_factory=dict)
    ignore_commands: bool = False
    custom_mode: int = 0
    armed: bool = False
    received: list[mavlink.MAVLink_message] = field(default_factory=list)
    #: AUTOPILOT_VERSION (flight_sw_version, capabilities) sent after the ACK of its request (None: not sent)
    version: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, self.system, 1)
        self.parser = mavlink.MAVLink(None, 255, 0)
        self.time_us = 0
        self.sent: list[tuple[mavlink.MAVLink_message, bytes]] = []  # every frame sent, and its bytes

    def close(self) -> None:
        self.sock.close()

    def _send(self, msg: mavlink.MAVLink_message) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(buf, ("127.0.0.1", self.companion_port))
        self.sent.append((msg, bytes(buf)))

    def heartbeat(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        self._send(
            self.mav.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR, self.autopilot, base, self.custom_mode, mavlink.MAV_STATE_STANDBY
            )
        )

    def imu(self, gyro: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self._send(self.mav.highres_imu_encode(self.time_us, 0, 0, -9.81, *gyro, 0, 0, 0, 0, 0, 0, 0, 0))

    def pump(self) -> list[mavlink.MAVLink_message]:
        """Read what the companion sent and answer commands like a PX4/ArduPilot would."""
        got: list[mavlink.MAVLink_message] = []
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            got.extend(self.parser.parse_buffer(data) or [])
        for m in got:
            self.received.append(m)
            t = m.get_type()
            if t == "COMMAND_LONG" and not self.ignore_commands:
                if self.drop_first > 0:
                    self.drop_first -= 1
                    continue
                result = self.refuse.get(m.command, mavlink.MAV_RESULT_ACCEPTED)
                if result == mavlink.MAV_RESULT_ACCEPTED:
                    if m.command == mavlink.MAV_CMD_DO_SET_MODE:
                        self.custom_mode = (
                            int(m.param2) << 16
                            if self.autopilot == mavlink.MAV_AUTOPILOT_PX4
                            else int(m.param2)
                        )
                    if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                        self.armed = m.param1 == 1.0
                self._send(self.mav.command_ack_encode(m.command, result))
                if m.command == mavlink.MAV_CMD_REQUEST_MESSAGE and self.version is not None:
                    sw, caps = self.version
                    self._send(
                        self.mav.autopilot_version_encode(
                            caps, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0
                        )
                    )
            elif t in ("PARAM_REQUEST_READ", "PARAM_SET"):
                name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
                if t == "PARAM_SET":
                    self.params[name] = m.param_value
                val = self.params.get(name, 0.0)
                self._send(
                    self.mav.param_value_encode(name.encode(), val, mavlink.MAV_PARAM_TYPE_INT32, 1, 0)
                )
        return got

    def commands(self) -> list[int]:
        return [m.command for m in self.received if m.get_type() == "COMMAND_LONG"]


def make_session(
    clock: ManualClock,
    kind: SetpointKind = SetpointKind.ACTUATOR,
    target_system: int | None = None,
    on_output: Callable[[OutputChoice], None] | None = None,
    **cfg: float,
) -> LinkSession:
    transport = UdpTransport(listen=("127.0.0.1", 0), clock=clock)
    return LinkSession(
        transport,
        LinkConfig(**cfg),  # type: ignore[arg-type]
        kind=kind,
        streams=STREAMS,
        rate_max_rad_s=RATE_MAX,
        target_system=target_system,
        clock=clock,
        on_output=on_output,
    )


def step(session: LinkSession, fakes: list[FakeAutopilot], clock: ManualClock, dt_us: int = 2000) -> None:
    """One companion iteration: fakes emit an IMU sample, the companion answers and ticks; fakes reply."""
    for f in fakes:
        f.time_us += dt_us
        if session.target is not None and (f.system, 1) == session.target:
            f.imu()
    while (rx := session.transport.receive(0.0)) is not None:  # loopback delivers at once
        for m in session.handle(rx):
            if m.get_type() == "HIGHRES_IMU":
                session.send_setpoint(neutral_setpoint(session.kind, m.time_usec))
    session.tick()
    for f in fakes:
        f.pump()
    clock.advance_ns(dt_us * 1000)


def run_until(
    session: LinkSession,
    fakes: list[FakeAutopilot],
    clock: ManualClock,
    done: Callable[[], bool],
    max_steps: int = 3000,
) -> int:
    for f in fakes:
        f.heartbeat()
    for i in range(max_steps):
        if done():
            return i
        if i % 500 == 0:  # 1 Hz heartbeats at 2 ms steps
            for f in fakes:
                f.heartbeat()
        step(session, fakes, clock)
    raise AssertionError(f"not done after {max_steps} steps: state {session.state}, {session.fault_text}")


@pytest.fixture
def clock() -> ManualClock:
    return ManualClock()


def test_px4_handshake_streams_then_proof_of_life_then_offboard_and_arm(clock: ManualClock) -> None:
    s = make_session(clock)
    fake = FakeAutopilot(s.transport.local_address[1])  # type: ignore[attr-defined]
    try:
        run_until(s, [fake], clock, lambda: s.state is LinkState.ACTIVE)
        cmds = fake.commands()
        assert cmds == [mavlink.MAV_CMD_SET_MESSAGE_INTERVAL] * 4 + [
            mavlink.MAV_CMD_REQUEST_MESSAGE,  # AUTOPILOT_VERSION: does it still take actuator targets?
            mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        ]
        intervals = [(m.param1, m.param2) for m in fake.received if m.get_type() == "COMMAND_LONG"][:4]
        assert intervals == [(105.0, 2000.0), (30.0, 2000.0), (32.0, 20000.0), (11030.0, 20000.0)]
        mode_cmd = next(m for m in fake.received if m.get_type() == "COMMAND_LONG" and m.command == 176)
        assert (mode_cmd.param1, mode_cmd.param2) == (1.0, float(PX4_MAIN_MODE_OFFBOARD))
        assert (mode_cmd.target_system, mode_cmd.target_component) == (1, 1)
        # proof of life: ≥ 0.5 s of simulated time of setpoints before the mode switch
        idx = fake.received.index(mode_cmd)
        sps = [
            decode_setpoint(m) for m in fake.received[:idx] if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"
        ]
        assert sps[-1].time_usec - sps[0].time_usec >= 500_000
        assert all(sp.axes == (0.0, 0.0, 0.0) and sp.thrust_norm == 0.0 for sp in sps)
        hbs = [m for m in fake.received if m.get_type() == "HEARTBEAT"]
        assert hbs and all(h.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER for h in hbs)
        assert all((h.get_srcSystem(), h.get_srcComponent()) == (1, 191) for h in hbs)
        assert hbs[0].autopilot == mavlink.MAV_AUTOPILOT_INVALID
    finally:
        fake.close()
        s.transport.close()


def test_every_imu_sample_is_answered_by_one_setpoint_stamped_with_its_time(clock: ManualClock) -> None:
    s = make_session(clock)
    fake = FakeAutopilot(s.transport.local_address[1])  # type: ignore[attr-defined]
    try:
        run_until(s, [fake], clock, lambda: s.state is LinkState.ACTIVE)
        stamps = [m.time_usec for m in fake.received if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]
        assert len(stamps) == len(set(stamps))
        assert stamps == sorted(stamps)
        assert stamps[-1] - stamps[0] == 2000 * (len(stamps) - 1)  # no sample skipped while waiting for ACKs
    finally:
        fake.close()
        s.transport.close()


def test_lost_command_is_retried_and_then_succeeds(clock: ManualClock) -> None:
    s = make_session(clock, retry_interval_s=0.1)
    fake = FakeAutopilot(s.transport.local_address[1], drop_first=2)  # type: ignore[attr-defined]
    try:
        run_until(s, [fake], clock, lambda: s.state is LinkState.ACTIVE)
        first = [m for m in fake.received if m.get_type() == "COMMAND_LONG"][:3]
        assert [m.param1 for m in first] == [105.0, 105.0, 105.0]
        assert [m.confirmation for m in first] == [0, 1, 2]
    finally:
        fake.close()
        s.transport.close()


def test_unanswered_command_fails_clearly_after_the_retries(clock: ManualClock) -> None:
    s = make_session(clock, retry_interval_s=0.1, retries=3)
    fake = FakeAutopilot(s.transport.local_address[1], ignore_commands=True)  # type: ignore[attr-defined]
    try:
        run_until(s, [fake], clock, lambda: s.state is LinkState.FAILED)
        assert s.fault is LinkFault.REQUEST_FAILED
        assert s.fault_text == "stream HIGHRES_IMU at 500 Hz failed: no answer after 3 tries"
        assert fake.commands() == [mavlink.MAV_CMD_SET_MESSAGE_INTERVAL] * 3
    finally:
        fake.close()
        s.transport.close()


def test_denied_arming_fails_with_the_result_name(
    clock: ManualClock,
) -> None:
    s = make_session(clock)
    refuse = {mavlink.MAV_CMD_COMPONENT_ARM_DISARM: mavlink.MAV_RESULT_DENIED}
    fake = FakeAutopilot(s.transport.local_address[1], refuse=refuse)  # type: ignore[attr-defined]
    try:
        run_until(s, [fake], clock, lambda: s.state is LinkState.FAILED)
        assert s.fault is LinkFault.REQUEST_FAILED
        assert s.fault_text == "arm failed: MAV_RESULT_DENIED"
    finally:
        fake.close()
        s.transport.close()


def test_no_heartbeat_times_out_with_a_clear_error(clock: ManualClock) -> None:
    s = make_session(clock, heartbeat_wait_s=1.0)
    try:
        for _ in range(600):
            s.tick()
            clock.advance_ns(2_000_000)
        assert s.state is LinkState.FAILED and s.fault is LinkFault.NO_AUTOPILOT
        assert s.fault_text.startswith("no HEARTBEAT from an autopilot within 1 s on udp listen 127.0.0.1:")
    finally:
        s.transport.close()


@pytest.mark.parametrize("want", [None, 2])
def test_a_second_autopilot_does_not_confuse_the_target(clock: ManualClock, want: int | None) -> None:
    s = make_session(clock, target_system=want)
    port = s.transport.local_address[1]  # type: ignore[attr-defined]
    first, second = FakeAutopilot(port, system=1), FakeAutopilot(port, system=2)
    try:
        run_until(s, [first, second], clock, lambda: s.state is LinkState.ACTIVE)
        chosen, other = (first, second) if want is None else (second, first)
        assert s.target == (chosen.system, 1)
        assert chosen.armed and not other.armed
        assert other.commands() == [] and all(
            m.get_type() == "HEARTBEAT" for m in other.received if m.get_srcComponent() == 191
        )
        # the other one's disarmed, non-offboard heartbeats change nothing
        for _ in range(3):
            other.heartbeat()
            step(s, [first, second], clock)
        assert s.state is LinkState.ACTIVE
        assert s.ignored_messages > 0
    finally:
        first.close()
        second.close()
        s.transport.close()


@pytest.mark.parametrize(
    ("change", "fault"),
    [("mode", LinkFault.LEFT_OFFBOARD), ("disarm", LinkFault.DISARMED)],
)
def test_leaving_offboard_or_disarming_is_a_fault(clock: ManualClock, change: str, fault: LinkFault) -> None:
    s = make_session(clock)
    fake = FakeAutopilot(s.transport.local_address[1])  # type: ignore[attr-defined]
    try:
        run_until(s, [fake], clock, lambda: s.state is LinkState.ACTIVE)
        if change == "mode":
            fake.custom_mode = 4 << 16 | 3 << 24  # AUTO.LOITER
        else:
            fake.armed = False
        fake.heartbeat()
        step(s, [fake], clock)
        assert s.state is LinkState.FAILED and s.fault is fault
        assert ("AUTO.LOITER" in s.fault_text) == (change == "mode")
    finally:
        fake.close()
        s.transport.close()


def test_heartbeat_loss_after_two_seconds_of_silence(clock: ManualClock) -> None:
    s = make_session(clock)
    fake = FakeAutopilot(s.transport.local_address[1])  # type: ignore[attr-defined]
    try:
        run_until(s, [fake], clock, lambda: s.state is LinkState.ACTIVE)
        for _ in range(99):  # 1.98 s of silence: still fine
            s.tick()
            clock.advance_ns(20_000_000)
        assert s.state is LinkState.ACTIVE
        clock.advance_ns(200_000_000)
        s.tick()
        assert s.state is LinkState.FAILED and s.fault is LinkFault.HEARTBEAT_LOST
        assert "no messages at all" in s.fault_text
    finally:
        fake.close()
        s.transport.close()


def test_disarm_request_is_acknowledged_and_finishes(clock: ManualClock) -> None:
    s = make_session(clock)
    fake = FakeAutopilot(s.transport.local_address[1])  # type: ignore[attr-defined]
    try:
        run_until(s, [fake], clock, lambda: s.state is LinkState.ACTIVE)
        s.begin_disarm()
        run_until(s, [fake], clock, lambda: s.state is LinkState.DONE, max_steps=100)
        assert not fake.armed
        assert fake.commands()[-1] == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    finally:
        fake.close()
        s.transport.close()


def test_the_arms_ack_delivered_again_after_the_disarm_went_out_is_not_its_answer(clock: ManualClock) -> None:
    """A link that delivers the arm's ACCEPTED a second time just after the disarm went out (a duplicate; the
    same command id) must not make the session call the vehicle disarmed: that ACK is numbered before the
    frames the companion had seen when it asked. The disarm's own answer, when it comes, is taken."""
    s = make_session(clock, retry_interval_s=0.1)
    fake = FakeAutopilot(s.transport.local_address[1])  # type: ignore[attr-defined]
    try:
        run_until(s, [fake], clock, lambda: s.state is LinkState.CONFIRM)
        arm_ack = next(
            b for m, b in reversed(fake.sent)
            if m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        )  # fmt: skip
        fake.heartbeat()  # armed and in offboard
        run_until(s, [fake], clock, lambda: s.state is LinkState.ACTIVE, max_steps=5)
        fake.ignore_commands = True  # the disarm's answer is not on its way yet
        s.begin_disarm()
        step(s, [fake], clock)
        assert fake.commands()[-1] == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        fake.sock.sendto(arm_ack, ("127.0.0.1", fake.companion_port))
        for _ in range(5):
            step(s, [fake], clock)
        assert s.state is LinkState.DISARMING and fake.armed
        assert s.stale_replies == 1
        fake.ignore_commands = False  # the retry is answered: disarmed
        run_until(s, [fake], clock, lambda: s.state is LinkState.DONE, max_steps=100)
        assert not fake.armed and s.stale_replies == 1
    finally:
        fake.close()
        s.transport.close()


def test_an_ack_the_autopilot_addressed_to_a_ground_station_is_not_the_companions(clock: ManualClock) -> None:
    """While the companion's disarm waits for its answer, the autopilot acknowledges a ground station's
    arm command (the same command id; PX4 and ArduPilot name the requester in ``target_system`` /
    ``target_component``): not the companion's answer. An ACK that names no requester (0, 0) still is."""
    s = make_session(clock, retry_interval_s=0.1)
    fake = FakeAutopilot(s.transport.local_address[1])  # type: ignore[attr-defined]
    try:
        run_until(s, [fake], clock, lambda: s.state is LinkState.ACTIVE)
        fake.ignore_commands = True
        s.begin_disarm()
        step(s, [fake], clock)
        arm, accepted = mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_ACCEPTED
        fake._send(fake.mav.command_ack_encode(arm, accepted, 0, 0, 255, 190))  # to a ground station
        fake._send(fake.mav.command_ack_encode(arm, accepted, 0, 0, 1, 100))  # to another onboard component
        for _ in range(5):
            step(s, [fake], clock)
        assert s.state is LinkState.DISARMING
        assert s.foreign_replies == 2
        fake.armed = False
        fake._send(fake.mav.command_ack_encode(arm, accepted, 0, 0, 0, 0))  # names no requester: taken
        step(s, [fake], clock)
        assert s.state is LinkState.DONE and s.foreign_replies == 2
    finally:
        fake.close()
        s.transport.close()


def test_ardupilot_refuses_actuator_output_clearly(clock: ManualClock) -> None:
    s = make_session(clock, kind=SetpointKind.ACTUATOR)
    fake = FakeAutopilot(s.transport.local_address[1], autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)  # type: ignore[attr-defined]
    try:
        run_until(s, [fake], clock, lambda: s.state is LinkState.FAILED)
        assert s.fault is LinkFault.UNSUPPORTED
        assert "ArduPilot ignores SET_ACTUATOR_CONTROL_TARGET" in s.fault_text
        assert "--output rates" in s.fault_text
        assert fake.commands() == []
    finally:
        fake.close()
        s.transport.close()


def test_ardupilot_rates_sets_guid_options_bit_and_guided_nogps(clock: ManualClock) -> None:
    s = make_session(clock, kind=SetpointKind.RATES)
    fake = FakeAutopilot(
        s.transport.local_address[1],  # type: ignore[attr-defined]
        autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        params={"GUID_OPTIONS": 1.0},
    )
    try:
        run_until(s, [fake], clock, lambda: s.state is LinkState.ACTIVE)
        assert fake.params["GUID_OPTIONS"] == 9.0  # bit 3 added, bit 0 kept
        sets = [m for m in fake.received if m.get_type() == "PARAM_SET"]
        assert len(sets) == 1 and sets[0].param_value == 9.0
        assert fake.custom_mode == 20
        att = [m for m in fake.received if m.get_type() == "SET_ATTITUDE_TARGET"]
        assert att and all(m.type_mask == 128 for m in att)
        assert all(math.isclose(m.q[0], 1.0, abs_tol=0.0) for m in att)
        assert fake.received.index(sets[0]) < next(
            i for i, m in enumerate(fake.received) if m.get_type() == "COMMAND_LONG" and m.command == 176
        )
    finally:
        fake.close()
        s.transport.close()


def test_actuator_output_against_px4_without_actuator_targets_is_refused_up_front(clock: ManualClock) -> None:
    """PX4 from 1.14 on (AUTOPILOT_VERSION without the SET_ACTUATOR_TARGET bit) ignores actuator setpoints:
    the companion says so before arming and names the output that works."""
    s = make_session(clock)
    fake = FakeAutopilot(s.transport.local_address[1])  # type: ignore[attr-defined]
    try:
        run_until(s, [fake], clock, lambda: mavlink.MAV_CMD_REQUEST_MESSAGE in fake.commands())
        caps = mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        fake._send(
            fake.mav.autopilot_version_encode(caps, 0x010F0000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)
        )
        run_until(s, [fake], clock, lambda: s.state is LinkState.FAILED)
        assert s.fault is LinkFault.UNSUPPORTED
        assert s.fault_text.startswith("PX4 1.15 does not take SET_ACTUATOR_CONTROL_TARGET")
        assert "--output rates" in s.fault_text
        assert mavlink.MAV_CMD_COMPONENT_ARM_DISARM not in fake.commands()
    finally:
        fake.close()
        s.transport.close()


def test_px4_ignoring_actuator_setpoints_fails_with_what_to_do(clock: ManualClock) -> None:
    """A PX4 that never answers the mode switch (it ignores the actuator stream): the error says why."""
    s = make_session(clock, retry_interval_s=0.1, retries=2)
    fake = FakeAutopilot(  # type: ignore[attr-defined]
        s.transport.local_address[1],
        refuse={mavlink.MAV_CMD_DO_SET_MODE: mavlink.MAV_RESULT_TEMPORARILY_REJECTED},
    )
    try:
        run_until(s, [fake], clock, lambda: s.state is LinkState.FAILED)
        assert s.fault is LinkFault.REQUEST_FAILED
        assert s.fault_text.startswith("switch to OFFBOARD failed: MAV_RESULT_TEMPORARILY_REJECTED 2 times")
        assert s.fault_text.endswith(
            "PX4 from 1.14 on ignores SET_ACTUATOR_CONTROL_TARGET: try --output rates"
        )
    finally:
        fake.close()
        s.transport.close()


# ---------------------------------------------------------------- the output chosen when none was given

PX4_1_13, PX4_1_15 = 0x010D0000, 0x010F0000
CAPS = mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET


@pytest.mark.parametrize(
    ("dialect", "version", "kind", "reason"),
    [
        (
            ArduPilotCopterDialect(),
            None,
            SetpointKind.RATES,
            "ArduPilot does not take SET_ACTUATOR_CONTROL_TARGET",
        ),
        (Px4Dialect(), (PX4_1_13, CAPS), SetpointKind.ACTUATOR, "PX4 1.13 takes SET_ACTUATOR_CONTROL_TARGET"),
        (
            Px4Dialect(),
            (PX4_1_15, CAPS),
            SetpointKind.RATES,
            "PX4 1.15 does not take SET_ACTUATOR_CONTROL_TARGET",
        ),
        (
            Px4Dialect(),
            (PX4_1_15, CAPS | SET_ACTUATOR_TARGET_CAPABILITY),
            SetpointKind.ACTUATOR,
            "PX4 1.15 takes SET_ACTUATOR_CONTROL_TARGET (its capabilities say so)",
        ),
        (Px4Dialect(), None, SetpointKind.RATES, "PX4 did not answer AUTOPILOT_VERSION"),
    ],
)
def test_the_output_is_actuator_only_where_the_autopilot_takes_it(
    dialect: ArduPilotCopterDialect | Px4Dialect,
    version: tuple[int, int] | None,
    kind: SetpointKind,
    reason: str,
) -> None:
    ver = None
    if version is not None:
        sw, caps = version
        ver = AutopilotVersion((sw >> 24) & 0xFF, (sw >> 16) & 0xFF, (sw >> 8) & 0xFF, caps)
    choice = choose_output(dialect, ver)
    assert choice.kind is kind
    assert choice.reason.startswith(reason)
    assert choice.text.startswith(f"output {'actuator' if kind is SetpointKind.ACTUATOR else 'rates'}: ")


def test_no_output_given_against_ardupilot_flies_rates_from_the_first_setpoint(clock: ManualClock) -> None:
    chosen: list[OutputChoice] = []
    s = make_session(clock, on_output=chosen.append)
    fake = FakeAutopilot(
        s.transport.local_address[1],  # type: ignore[attr-defined]
        autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        params={"GUID_OPTIONS": 0.0},
    )
    try:
        run_until(s, [fake], clock, lambda: s.state is LinkState.ACTIVE)
        assert [c.text for c in chosen] == [
            "output rates: ArduPilot does not take SET_ACTUATOR_CONTROL_TARGET"
        ]
        assert s.kind is SetpointKind.RATES and fake.custom_mode == 20
        types = {m.get_type() for m in fake.received}
        assert "SET_ATTITUDE_TARGET" in types and "SET_ACTUATOR_CONTROL_TARGET" not in types
    finally:
        fake.close()
        s.transport.close()


@pytest.mark.parametrize(
    ("version", "kind"), [(PX4_1_15, SetpointKind.RATES), (PX4_1_13, SetpointKind.ACTUATOR)]
)
def test_no_output_given_against_px4_chooses_from_autopilot_version_before_arming(
    clock: ManualClock, version: int, kind: SetpointKind
) -> None:
    chosen: list[OutputChoice] = []
    s = make_session(clock, on_output=chosen.append)
    fake = FakeAutopilot(s.transport.local_address[1], version=(version, CAPS))  # type: ignore[attr-defined]
    try:
        run_until(s, [fake], clock, lambda: s.state is LinkState.ACTIVE)
        assert [c.kind for c in chosen] == [kind]
        # asked first, so the answer is there when the setup ends
        assert fake.commands()[0] == mavlink.MAV_CMD_REQUEST_MESSAGE
        mode_cmd = next(m for m in fake.received if m.get_type() == "COMMAND_LONG" and m.command == 176)
        before = fake.received[: fake.received.index(mode_cmd)]
        wanted = "SET_ATTITUDE_TARGET" if kind is SetpointKind.RATES else "SET_ACTUATOR_CONTROL_TARGET"
        streamed = [m for m in before if m.get_type() == wanted]
        # the proof of life streamed the chosen kind for ≥ 0.5 s (2 ms steps) before the mode switch
        assert len(streamed) >= 250
        assert all(
            m.get_type() == wanted
            for m in fake.received[fake.received.index(mode_cmd) :]
            if m.get_type().startswith("SET_")
        )
    finally:
        fake.close()
        s.transport.close()
