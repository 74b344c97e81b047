"""The companion's handling of bad input and faults, against a scripted autopilot over real loopback UDP."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from test_link_handshake import FakeAutopilot

from asd_mav.cli import main
from asd_mav.companion.app import Companion, Outcome, Phase
from asd_mav.companion.setup import make_plan
from asd_mav.control import AttitudeCommand, AttitudeController, AttitudeSample
from asd_mav.control.makeup import HELD_MAX_PERIODS
from asd_mav.link import LinkFault, UdpTransport, decode_setpoint
from asd_mav.link.dialect import PX4_MAIN_MODE_OFFBOARD
from asd_mav.mav import mavlink
from asd_mav.mcaplog.reader import load_topics
from asd_mav.mcaplog.writer import SessionLog
from asd_mav.timebase import ManualClock

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


class Recording:
    """The real controller, with every sample it was given and every reset recorded."""

    def __init__(self, inner: AttitudeController) -> None:
        self.inner = inner
        self.samples: list[AttitudeSample] = []
        self.resets = 0

    def step(self, sample: AttitudeSample) -> AttitudeCommand:
        self.samples.append(sample)
        return self.inner.step(sample)

    def adapt(self) -> None:
        self.inner.adapt()

    def reset(self) -> None:
        self.resets += 1
        self.inner.reset()


class Rig:
    """A Companion and a FakeAutopilot stepped in turn on a manual wall clock (2 ms per step)."""

    height_m = 0.0  #: the height the scripted autopilot reports, m (LOCAL_POSITION_NED)

    def __init__(self, tmp_path: Path) -> None:
        self.clock = ManualClock()
        plan = make_plan(scenario="hover")
        self.ctrl = Recording(plan.build_controller())
        self.transport = UdpTransport(listen=("127.0.0.1", 0), clock=self.clock)
        self.log = SessionLog(tmp_path / "c.mcap", metadata={}, clock=self.clock)
        self.comp = Companion(
            self.transport, plan.config, self.ctrl, plan.output, plan.scenario, log=self.log, clock=self.clock
        )
        self.fake = FakeAutopilot(self.transport.local_address[1])
        self.fake.heartbeat()

    def close(self) -> None:
        self.log.close()
        self.fake.close()
        self.transport.close()

    def step(
        self, gyro: tuple[float, float, float] = (0.0, 0.0, 0.0), roll: float = 0.0, dt_us: int = 2000
    ) -> None:
        f = self.fake
        f.time_us += dt_us
        if f.time_us % 1_000_000 < dt_us:
            f.heartbeat()
        f._send(f.mav.attitude_encode(f.time_us // 1000, roll, 0.0, 0.0, 0.0, 0.0, 0.0))
        f._send(f.mav.local_position_ned_encode(f.time_us // 1000, 0.0, 0.0, -self.height_m, 0.0, 0.0, 0.0))
        f.imu(gyro)
        while self.comp.poll(0.0) and self._pending():
            pass
        f.pump()
        self.clock.advance_ns(dt_us * 1000)

    def _pending(self) -> bool:
        import select

        return bool(select.select([self.transport.fileno()], [], [], 0)[0])

    def until(self, cond: object, n: int = 2000) -> None:
        for _ in range(n):
            if callable(cond) and cond():
                return
            self.step()
        raise AssertionError(f"not reached: phase {self.comp.phase}, link {self.comp.link.state}")

    def setpoints(self) -> list[tuple[int, tuple[float, ...], float]]:
        out: list[tuple[int, tuple[float, ...], float]] = []
        for m in self.fake.received:
            if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET":
                sp = decode_setpoint(m)
                out.append((sp.time_usec, sp.axes, sp.thrust_norm))
        return out


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    r = Rig(tmp_path)
    yield r
    r.close()


def test_bad_sensor_values_are_rejected_counted_logged_and_never_reach_the_controller(
    rig: Rig, tmp_path: Path
) -> None:
    rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
    for _ in range(20):
        rig.step()
    fed = len(rig.ctrl.samples)
    assert fed > 0
    rig.step(gyro=(math.nan, 0.0, 0.0))
    rig.step(gyro=(0.0, 1e4, 0.0))  # 10 000 rad/s: absurd
    rig.step(roll=math.inf)
    assert rig.comp.rejected == {
        "HIGHRES_IMU:non_finite": 1,
        "HIGHRES_IMU:out_of_range": 1,
        "ATTITUDE:non_finite": 1,
    }
    # only the sample with the bad ATTITUDE (previous angles kept), stepped over the 3 periods since the last
    # one stepped (the rejected two were answered with the last command)
    assert [s.t_s for s in rig.ctrl.samples[fed:]] == [rig.fake.time_us / 1e6] * 3
    assert all(all(math.isfinite(v) for v in (*s.angle_error_rad, *s.rate_rad_s)) for s in rig.ctrl.samples)
    sps = rig.setpoints()
    stamps = [t for t, _, _ in sps]
    assert stamps[-3:] == [rig.fake.time_us - 4000, rig.fake.time_us - 2000, rig.fake.time_us]
    assert sps[-3][1:] == sps[-4][1:]  # a rejected IMU sample is answered by the last command, restamped
    assert all(all(math.isfinite(v) and abs(v) <= 1 for v in axes) and 0 <= th <= 1 for _, axes, th in sps)
    rig.log.close()
    ev = load_topics(tmp_path / "c.mcap", {"/events": None}).topic("/events")
    assert list(ev["kind"]).count("rejected_input") == 3


def test_a_late_sample_resets_the_controller_instead_of_one_huge_step(rig: Rig) -> None:
    rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
    for _ in range(10):
        rig.step()
    resets = rig.ctrl.resets
    rig.step(dt_us=10_000)  # 5 periods without a sample
    assert rig.comp.late_samples == 1
    assert rig.ctrl.resets == resets + 1
    assert rig.ctrl.samples[-1].dt_s == pytest.approx(0.002, abs=1e-12)
    fed = len(rig.ctrl.samples)
    rig.step(dt_us=6_000)  # 3 periods: not late, stepped over period by period on the held measurement
    assert rig.comp.late_samples == 1
    assert [s.dt_s for s in rig.ctrl.samples[fed:]] == pytest.approx([0.002] * 3, abs=1e-12)
    assert max(s.dt_s for s in rig.ctrl.samples) <= 0.002 + 1e-12


@pytest.mark.parametrize("change", ["mode", "disarm"])
def test_leaving_offboard_or_disarming_mid_flight_stops_commanding_and_fails(rig: Rig, change: str) -> None:
    rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
    assert rig.fake.custom_mode >> 16 == PX4_MAIN_MODE_OFFBOARD and rig.fake.armed
    for _ in range(10):
        rig.step()
    if change == "mode":
        rig.fake.custom_mode = 3 << 16  # POSCTL
    else:
        rig.fake.armed = False
    rig.fake.heartbeat()
    rig.step()
    n = len(rig.setpoints())
    for _ in range(5):
        rig.step()
    res = rig.comp.result()
    assert res.outcome is Outcome.FAULT and res.exit_code == 1
    assert res.fault is (LinkFault.LEFT_OFFBOARD if change == "mode" else LinkFault.DISARMED)
    assert ("POSCTL" in res.text) == (change == "mode")
    assert len(rig.setpoints()) == n  # nothing more sent


def _held_heartbeat(fake: FakeAutopilot, armed: bool) -> bytes:
    """A HEARTBEAT numbered now (the next sequence number) but not sent: what a jittery link holds back."""
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    msg = fake.mav.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR, fake.autopilot, base, fake.custom_mode, mavlink.MAV_STATE_STANDBY
    )
    buf = msg.pack(fake.mav)
    fake.mav.seq = (fake.mav.seq + 1) % 256
    return bytes(buf)


def test_a_heartbeat_the_link_delivered_after_newer_frames_does_not_end_the_flight(rig: Rig) -> None:
    """A "disarmed" HEARTBEAT sent before the frames that came ahead of it (a reordering link) is old news:
    the companion flies on (the heartbeat counted, logged "late", said once); a HEARTBEAT sent after them that
    says disarmed ends the flight as before."""
    rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
    held = _held_heartbeat(rig.fake, armed=False)
    for _ in range(3):  # nine newer frames arrive first
        rig.step()
    rig.fake.sock.sendto(held, ("127.0.0.1", rig.fake.companion_port))
    n = len(rig.setpoints())
    for _ in range(20):
        rig.step()
    assert rig.comp.link.late_heartbeats == 1
    assert rig.comp.link.fault is None and rig.comp.phase is not Phase.DONE
    assert len(rig.setpoints()) >= n + 19  # still commanding
    rig.fake.armed = False
    rig.fake.heartbeat()  # news: the autopilot did disarm
    rig.step()
    res = rig.comp.result()
    assert res.outcome is Outcome.FAULT and res.fault is LinkFault.DISARMED
    rig.log.close()
    hb = load_topics(rig.log.path, {"/mavlink/in/HEARTBEAT": ["base_mode", "_verdict"]}).topic(
        "/mavlink/in/HEARTBEAT"
    )
    verdicts = hb["_verdict"].tolist()
    assert verdicts.count("late") == 1
    assert int(hb["base_mode"][verdicts.index("late")]) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED == 0
    ev = load_topics(rig.log.path, {"/events": None}).topic("/events")
    assert sum("came after newer frames" in t for t in ev["text"].tolist()) == 1


def test_heartbeats_that_all_come_late_keep_a_slow_autopilot_alive(rig: Rig) -> None:
    """A lockstep SITL at 0.4× real time behind a jittery link, every HEARTBEAT overtaken by the frames sent
    after it: more than ``heartbeat_loss_s`` of wall clock between two and, over 5 s of vehicle time, not one
    on time. Each late one still says the autopilot is alive (as of now on its clock): the flight goes on."""
    rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
    loss_s = rig.comp.link.cfg.heartbeat_loss_s
    held: list[bytes] = []
    rig.fake.heartbeat = lambda: held.append(_held_heartbeat(rig.fake, armed=True))  # type: ignore[method-assign]
    late = rig.comp.link.late_heartbeats
    n = len(rig.setpoints())
    for _ in range(2500):  # 5 s of vehicle time, 12.5 s of wall clock
        rig.step()
        rig.clock.advance_ns(3_000_000)
        for buf in held:  # sent after the newer frames of this step
            rig.fake.sock.sendto(buf, ("127.0.0.1", rig.fake.companion_port))
        held.clear()
        assert rig.comp.link.fault is None, rig.comp.result().text
    rig.step()  # (reads the last one)
    assert loss_s < 1 / 0.4  # (the wall clock alone would call the autopilot lost between two heartbeats)
    assert rig.comp.link.late_heartbeats - late == 5
    assert len(rig.setpoints()) >= n + 2490  # commanding all along


def test_a_heartbeat_numbered_behind_after_a_silence_is_news(rig: Rig) -> None:
    """An autopilot that went silent and came back numbering behind its last frames (it restarted): past the
    reordering window its HEARTBEAT is taken, and "disarmed" ends the flight."""
    rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
    for _ in range(5):
        rig.step()
    rig.clock.advance_ns(60_000_000)  # 60 ms without a frame
    rig.fake.mav.seq = (rig.fake.mav.seq - 5) % 256
    rig.fake.armed = False
    rig.fake.heartbeat()
    rig.step()
    res = rig.comp.result()
    assert rig.comp.link.late_heartbeats == 0
    assert res.outcome is Outcome.FAULT and res.fault is LinkFault.DISARMED


def test_no_autopilot_exits_1_with_a_clear_message(
    tmp_path: Path, udp_port: object, capsys: pytest.CaptureFixture[str]
) -> None:
    text = (CONFIGS / "companion.toml").read_text()
    text = text.replace(
        'controller_config = "qball_x4.toml"', f'controller_config = "{CONFIGS / "qball_x4.toml"}"'
    )
    text = text.replace(
        'scenario = "scenarios/hover.toml"', f'scenario = "{CONFIGS / "scenarios" / "hover.toml"}"'
    )
    text = text.replace("heartbeat_wait_s = 10.0", "heartbeat_wait_s = 0.5")
    cfg = tmp_path / "companion.toml"
    cfg.write_text(text)
    port = udp_port()  # type: ignore[operator]
    rc = main(["--udp", f"127.0.0.1:{port}", "--config", str(cfg), "--log", str(tmp_path / "c.mcap")])
    assert rc == 1
    err = capsys.readouterr().err
    assert f"no HEARTBEAT from an autopilot within 0.5 s on udp listen 127.0.0.1:{port}" in err
    assert load_topics(tmp_path / "c.mcap").complete


def test_bad_options_name_the_field(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--scenario", "nosuch", "--out", str(tmp_path)]) == 2
    assert "scenario: no scenario 'nosuch' (known: [" in capsys.readouterr().err
    assert main(["sim", "--duration-s", "-1", "--out", str(tmp_path)]) == 2
    assert "--duration-s: must be in (0, 3600], got -1.0" in capsys.readouterr().err
    assert main(["--udp", "99999"]) == 2
    assert "UDP port 99999 out of range" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # nothing started, nothing written


def test_samples_that_queue_are_conflated_into_the_newest_and_the_flight_goes_on(rig: Rig) -> None:
    """Two samples arrive per period and the companion polls once a period: it takes both, answers the newer
    one (stamped with its time), conflates the older (counted, never answered late), steps the controller over
    both periods on the held measurement, and keeps flying at the stream's rate (no FALLING_BEHIND)."""
    rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
    f = rig.fake
    before = len(rig.setpoints())
    fed = len(rig.ctrl.samples)
    newest: list[int] = []
    for _ in range(600):  # 1.2 s of vehicle time at 1 ms a sample: longer than effective_rate_window_s
        for _ in range(2):
            f.time_us += 1000
            f.imu()
        f._send(f.mav.attitude_encode(f.time_us // 1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        newest.append(f.time_us)
        if f.time_us % 1_000_000 < 2000:
            f.heartbeat()
        assert rig.comp.poll(0.0)
        f.pump()
        rig.clock.advance_ns(2_000_000)
    f.pump()
    res = rig.comp.result()
    assert res.fault is None and rig.comp.link.state.value == "active", res.text
    stamps = [t for t, _, _ in rig.setpoints()[before:]]
    assert stamps == newest  # one answer per poll, always the newest sample: none answered stale
    assert rig.comp.conflated == 600  # every other sample conflated into its successor
    dts = [s.dt_s for s in rig.ctrl.samples[fed + 1 :]]
    assert len(dts) == 599 and all(abs(dt - 0.002) < 1e-9 for dt in dts)  # stepped over both 1 ms samples


class Alternating:
    """A controller whose roll torque alternates ±0.1 N·m from one step to the next (no state but that)."""

    def __init__(self) -> None:
        self.sign = 1.0

    def step(self, sample: AttitudeSample) -> AttitudeCommand:
        self.sign = -self.sign
        return AttitudeCommand((0.1 * self.sign, 0.0, 0.0), None, (False, False, False), {})

    def adapt(self) -> None:
        pass

    def reset(self) -> None:
        pass


def _queue(rig: Rig, n: int) -> None:
    """``n`` samples a period apart reach the companion at once (it reads them together, answers the last)."""
    f = rig.fake
    for _ in range(n):
        f.time_us += 2000
        f._send(f.mav.attitude_encode(f.time_us // 1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        f.imu()
    assert rig.comp.poll(0.0)
    f.pump()
    rig.clock.advance_ns(2000 * n * 1000)


@pytest.mark.parametrize("how", ["conflated", "lost"])
def test_what_a_hold_gave_the_body_is_returned_over_the_next_setpoints(rig: Rig, how: str) -> None:
    """A sample answered 2 periods after the last one (the one between conflated into it, or lost on the
    way): the vehicle held +0.1 N·m through the period the controller meant −0.1 for, so the body got
    +0.2 N·m × 2 ms too much. Each setpoint after carries what is still owed spread over 4 periods
    (HELD_MAX_PERIODS / 2): −0.05 N·m, then −0.0375, −0.028125, −0.02109375 on the controller's +0.1,
    −0.1, … Each is logged with its share (``makeup_nm``)."""
    rig.ctrl.inner = Alternating()
    rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
    for _ in range(3):
        rig.step()
    roll_max = rig.comp.cfg.limits.torque_max_nm[0]
    assert rig.setpoints()[-1][1][0] * roll_max == pytest.approx(0.1 * rig.ctrl.inner.sign, abs=1e-6)
    if rig.ctrl.inner.sign < 0:  # start from a held +0.1
        rig.step()
    before = len(rig.setpoints())
    if how == "conflated":
        _queue(rig, 2)
        assert rig.comp.conflated == 1
    else:
        rig.step(dt_us=4000)
        assert rig.comp.conflated == 0
    for _ in range(3):
        rig.step()
    sent = [sp[1][0] * roll_max for sp in rig.setpoints()[before:]]
    shares = [-0.05, -0.0375, -0.028125, -0.02109375]
    assert sent == pytest.approx(np.add([0.1, -0.1, 0.1, -0.1], shares), abs=1e-6)
    rig.log.close()
    rows = load_topics(rig.log.path, {"/controller": ["makeup_nm", "torque_cmd_nm"]}).topic("/controller")
    makeup = np.asarray(rows["makeup_nm"])[-4:, 0]
    assert makeup == pytest.approx(shares, abs=1e-9)
    assert np.asarray(rows["torque_cmd_nm"])[-4:, 0] == pytest.approx(sent, abs=1e-6)


@pytest.mark.parametrize(
    ("queued", "shares"),
    [
        # held +0.1 through 4 periods where the controller meant +0.1, −0.1, +0.1, −0.1: owed −0.8 mN·m·s,
        # spread over twice the hold (16 ms), then over 4 periods (8 ms) less what each setpoint returned
        (4, [-0.05, -0.0875, -0.065625, -0.04921875]),
        (HELD_MAX_PERIODS + 1, [0.0, 0.0, 0.0, 0.0]),  # beyond what the account settles: not returned
    ],
    ids=["4-period hold", "9-period hold"],
)
def test_a_burst_of_queued_samples_is_returned_up_to_the_longest_hold_the_account_settles(
    rig: Rig, queued: int, shares: list[float]
) -> None:
    """``queued`` samples read at once (the older conflated into the newest): the vehicle held the last
    setpoint through ``queued`` periods. While holds are rare a gap the account settles (fewer than
    ``HELD_MAX_PERIODS`` periods) is stepped one period at a time and what the hold gave the body returned;
    a longer one is stepped 3 periods a step and nothing is owed for it."""
    rig.ctrl.inner = Alternating()
    rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
    for _ in range(3):
        rig.step()
    if rig.ctrl.inner.sign < 0:  # start from a held +0.1
        rig.step()
    before = len(rig.setpoints())
    _queue(rig, queued)
    assert rig.comp.conflated == queued - 1
    for _ in range(3):
        rig.step()
    roll_max = rig.comp.cfg.limits.torque_max_nm[0]
    sent = [sp[1][0] * roll_max for sp in rig.setpoints()[before:]]
    last = 0.1 if queued % 2 == 0 else -0.1  # one step a period: the sign flips queued times
    if queued > HELD_MAX_PERIODS:
        last = 0.1 * (-1.0) ** (1 + (queued - 1) // 3)  # (queued − 1) // 3 three-period steps and the last
    meant = [last * (-1.0) ** i for i in range(4)]
    assert sent == pytest.approx(np.add(meant, shares), abs=1e-6)
    rig.log.close()
    rows = load_topics(rig.log.path, {"/controller": ["makeup_nm", "skipped"]}).topic("/controller")
    assert np.asarray(rows["makeup_nm"])[-4:, 0] == pytest.approx(shares, abs=1e-9)
    assert list(np.asarray(rows["skipped"])[-4:]) == [queued - 1, 0, 0, 0]


def test_each_sample_tells_the_controller_how_often_the_vehicle_held_a_setpoint(rig: Rig) -> None:
    """Every other sample conflated into the next for 0.6 s (two queued each time the companion reads): each
    setpoint answered is in effect 2 periods, 1 of them beyond its own, so the held share (smoothed over 1 s
    of the holds' own time) moves 4 ms / 1 s of the way towards 0.5 with each; each sample carries it as it
    stood when the sample came, and past 2 % the hold is no longer returned (the controller's cancellation
    supervisor fades its tone out there)."""
    rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
    for _ in range(10):
        rig.step()
    share = rig.ctrl.samples[-1].held_share
    assert share < 1e-12  # (setpoints a period apart, to the rounding of µs stamps into s)
    fed = len(rig.ctrl.samples)
    f = rig.fake
    for _ in range(150):
        for _ in range(2):
            f.time_us += 2000
            if f.time_us % 1_000_000 < 2000:
                f.heartbeat()
            f._send(f.mav.attitude_encode(f.time_us // 1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            f.imu()
        while rig.comp.poll(0.0) and rig._pending():
            pass
        f.pump()
        rig.clock.advance_ns(4_000_000)
    assert rig.comp.conflated == 150 and rig.comp.phase is Phase.TAKEOFF
    told: dict[float, float] = {}
    for s in rig.ctrl.samples[fed:]:  # a gap stepped period by period gives the controller several
        told[s.t_s] = s.held_share
    want = []
    for _ in range(150):
        want.append(share)
        share += 0.004 * (0.5 - share)  # held 4 ms, 2 of them beyond a period: weight 4 ms / 1 s
    assert list(told.values()) == pytest.approx(want, abs=1e-9)
    assert want[-1] > 0.02 and not rig.comp._makeup.active


def test_a_queue_is_answered_on_its_newest_sample_with_the_attitude_queued_before_it(rig: Rig) -> None:
    """Each poll takes ATTITUDE (roll 0.01), HIGHRES_IMU, ATTITUDE (roll 0.02), HIGHRES_IMU and
    LOCAL_POSITION_NED: the newest sample is answered (its stamp on the one setpoint) with the attitude
    queued before it (roll error 0.02 rad), the older one conflated on its bytes; every message is logged
    once, the older sample with the verdict "conflated", the newest "accepted"."""
    rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
    f = rig.fake
    before, fed = len(rig.setpoints()), len(rig.ctrl.samples)
    old, new = [], []
    for _ in range(50):
        for roll, stamps in ((0.01, old), (0.02, new)):
            f.time_us += 1000
            f._send(f.mav.attitude_encode(f.time_us // 1000, roll, 0.0, 0.0, 0.0, 0.0, 0.0))
            f.imu()
            stamps.append(f.time_us)
        f._send(f.mav.local_position_ned_encode(f.time_us // 1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        assert rig.comp.poll(0.0)
        f.pump()
        rig.clock.advance_ns(2_000_000)
    assert [t for t, _, _ in rig.setpoints()[before:]] == new
    fed_now = rig.ctrl.samples[fed:]
    assert [round(s.t_s * 1e6) for s in fed_now] == new
    assert all(abs(s.angle_error_rad[0] - 0.02) < 1e-6 for s in fed_now)
    rig.log.close()
    log = load_topics(rig.log.path, {"/mavlink/in/HIGHRES_IMU": ["time_usec", "_verdict"]})
    imu = log.topic("/mavlink/in/HIGHRES_IMU")
    verdict = dict(zip(imu["time_usec"].tolist(), imu["_verdict"].tolist(), strict=True))
    assert len(imu["time_usec"]) == len(verdict)  # each sample logged once
    assert [verdict[t] for t in old] == ["conflated"] * 50
    assert [verdict[t] for t in new] == ["accepted"] * 50


@pytest.mark.parametrize("first", ["sensors", "heartbeat"])
def test_a_bundled_datagram_is_answered_with_the_attitude_sent_with_it(rig: Rig, first: str) -> None:
    """Each datagram is one instant as the SITL bundles it: (a HEARTBEAT,)
    LOCAL_POSITION_NED, ATTITUDE, HIGHRES_IMU. Each sample is answered (its stamp on a setpoint) with the
    attitude of its own datagram (the roll error the controller gets), whether the fast path reads the
    datagram (sensors first) or pymavlink does (a HEARTBEAT first); every message is logged once, accepted."""
    rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
    f = rig.fake
    before, fed = len(rig.setpoints()), len(rig.ctrl.samples)
    stamps, rolls = [], []
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    for k in range(50):
        f.time_us += 2000
        roll = 0.002 * (k % 7)
        msgs = [
            f.mav.local_position_ned_encode(f.time_us // 1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            f.mav.attitude_encode(f.time_us // 1000, roll, 0.0, 0.0, 0.0, 0.0, 0.0),
            f.mav.highres_imu_encode(f.time_us, 0, 0, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0),
        ]
        if first == "heartbeat":
            hb = (mavlink.MAV_TYPE_QUADROTOR, f.autopilot, base, f.custom_mode, mavlink.MAV_STATE_STANDBY)
            msgs.insert(0, f.mav.heartbeat_encode(*hb))
        buf = b""
        for m in msgs:
            buf += m.pack(f.mav)
            f.mav.seq = (f.mav.seq + 1) % 256
        f.sock.sendto(buf, ("127.0.0.1", f.companion_port))
        assert rig.comp.poll(0.0)
        f.pump()
        rig.clock.advance_ns(2_000_000)
        stamps.append(f.time_us)
        rolls.append(roll)
        # the vehicle time moved with the datagram's samples, read on its bytes or parsed
        assert rig.comp.link.sim_time_us == f.time_us
    assert [t for t, _, _ in rig.setpoints()[before:]] == stamps
    fed_now = rig.ctrl.samples[fed:]
    assert [round(s.t_s * 1e6) for s in fed_now] == stamps
    assert [s.angle_error_rad[0] for s in fed_now] == pytest.approx(rolls, abs=1e-6)
    rig.log.close()
    fields = ["time_boot_ms", "_verdict"]
    topics = {"/mavlink/in/ATTITUDE": fields, "/mavlink/in/LOCAL_POSITION_NED": fields}
    log = load_topics(rig.log.path, {**topics, "/mavlink/in/HIGHRES_IMU": ["time_usec", "_verdict"]})
    for topic in topics:
        got = log.topic(topic)
        verdict = dict(zip(got["time_boot_ms"].tolist(), got["_verdict"].tolist(), strict=True))
        assert len(got["time_boot_ms"]) == len(verdict)  # each logged once
        assert [verdict[t // 1000] for t in stamps] == ["accepted"] * 50
    imu = log.topic("/mavlink/in/HIGHRES_IMU")
    verdict = dict(zip(imu["time_usec"].tolist(), imu["_verdict"].tolist(), strict=True))
    assert [verdict[t] for t in stamps] == ["accepted"] * 50


def test_a_companion_slower_than_the_stream_says_falling_behind(rig: Rig) -> None:
    """Ten samples arrive per poll and the companion polls every 20 ms: answering only the newest, it steps
    the controller 50 times a second, below ``effective_rate_min_hz`` (100): after ``effective_rate_window_s``
    (1 s of vehicle time) it fails FALLING_BEHIND (not "heartbeat lost"), sends a neutral setpoint with hover
    thrust and stops. Reading at the stream's pace never trips it (the rest of this file)."""
    rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
    f = rig.fake
    cfg = rig.comp.cfg
    window_polls = int(cfg.effective_rate_window_s / 0.020)
    polls = 0
    while polls < 2 * window_polls + 10:
        polls += 1
        for _ in range(10):
            f.time_us += 2000
            f.imu()
        f._send(f.mav.attitude_encode(f.time_us // 1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        if f.time_us % 1_000_000 < 20_000:
            f.heartbeat()
        if not rig.comp.poll(0.0):
            break
        f.pump()
        rig.clock.advance_ns(20_000_000)
    res = rig.comp.result()
    assert res.fault is LinkFault.FALLING_BEHIND and res.exit_code == 1, res.text
    assert "falling behind: 50 controller steps/s" in res.text and "500 Hz" in res.text
    assert "effective_rate_min_hz = 100" in res.text
    assert polls <= 2 * window_polls + 2  # tripped at the end of the first full window, not never
    f.pump()
    last = rig.setpoints()[-1]
    assert last[1] == (0.0, 0.0, 0.0) and 0.0 < last[2] < 1.0  # neutral torques, hover thrust
    n = len(rig.setpoints())
    for _ in range(5):
        f.imu()
        rig.comp.poll(0.0)
    f.pump()
    assert len(rig.setpoints()) == n  # nothing more sent


def test_a_stall_that_drains_is_not_falling_behind(rig: Rig) -> None:
    """The companion does not read for 1.5 s of its clock while 50 samples queue, then drains them at once:
    a stall of the process, not a loop slower than the stream — no fault."""
    rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
    f = rig.fake
    for _ in range(50):
        f.time_us += 2000
        f.imu()
    rig.clock.advance_ns(1_500_000_000)
    for _ in range(60):
        rig.comp.poll(0.0)
        rig.clock.advance_ns(100_000)
    for _ in range(20):
        rig.step()
    assert rig.comp.link.fault is None
    assert rig.comp.phase in (Phase.TAKEOFF, Phase.SETTLE)
