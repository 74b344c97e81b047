"""The stream is the companion's: against a scripted autopilot over real loopback UDP (simulated time).

- HIGHRES_IMU slower than the design's rate: said once and re-requested; if it stays slow, the companion flies
  on a design for the delivered rate (no controller reset per sample), and goes back when the rate returns;
- another controller's setpoints for our vehicle are named once per sender.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from test_companion_faults import Recording, Rig

from asd_mav.companion.app import RATE_SAMPLES, Companion, Outcome, Phase
from asd_mav.companion.setup import make_plan
from asd_mav.control import AttitudeController
from asd_mav.mav import mavlink


def test_a_slow_imu_stream_is_re_requested_then_flown_on_a_design_for_its_rate(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    plan = make_plan(scenario="hover")
    built: list[tuple[float, Recording]] = []

    def factory(period_s: float) -> AttitudeController:
        built.append((period_s, Recording(plan.controller_for_period(period_s))))
        return built[-1][1]

    said: list[tuple[str, str]] = []
    rig.comp = Companion(
        rig.transport,
        plan.config,
        rig.ctrl,
        plan.output,
        plan.scenario,
        log=rig.log,
        clock=rig.clock,
        notify=lambda k, t: said.append((k, t)),
        controller_factory=factory,
    )
    try:
        rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
        for _ in range(20):
            rig.step()
        resets_before = rig.ctrl.resets
        for _ in range(40):  # 0.8 s at 50 Hz: recognised, re-requested, flown on a design for 50 Hz
            rig.step(dt_us=20_000)
        requests = [
            m
            for m in rig.fake.received
            if m.get_type() == "COMMAND_LONG"
            and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
            and m.param1 == mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
        ]
        assert [m.param2 for m in requests] == [2000.0, 2000.0]  # the handshake's, then the re-request
        assert len(built) == 1 and built[0][0] == 0.02
        slow_ctrl = built[0][1]
        fed = slow_ctrl.samples
        assert len(fed) == 40 - RATE_SAMPLES + 1 and all(abs(s.dt_s - 0.02) < 1e-9 for s in fed)
        assert slow_ctrl.resets == 1  # once, when it took over; never per sample
        assert rig.comp.late_samples == RATE_SAMPLES - 1  # only while the slow rate was being recognised
        assert rig.ctrl.resets - resets_before == RATE_SAMPLES - 1
        for _ in range(2 * RATE_SAMPLES):  # the stream comes back: the configured design again
            rig.step()
        assert len(rig.ctrl.samples) > 0 and rig.ctrl.samples[-1].dt_s == 0.002
        texts = [t for _, t in said]
        assert (
            sum("HIGHRES_IMU arrives at 50 Hz, the design needs 500 Hz: re-requested" in t for t in texts)
            == 1
        )
        assert sum("flying on a design for 50 Hz until HIGHRES_IMU is back" in t for t in texts) == 1
        assert sum("HIGHRES_IMU back at 500 Hz" in t for t in texts) == 1
    finally:
        rig.close()


def test_another_controllers_setpoints_for_our_vehicle_are_named_once(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    try:
        rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
        other = mavlink.MAVLink(None, 7, 191)  # a second companion's ids
        for _ in range(3):
            msg = other.set_attitude_target_encode(0, 1, 1, 0b111, [1, 0, 0, 0], 0, 0, 0, 0.5)
            rig.fake.sock.sendto(msg.pack(other), ("127.0.0.1", rig.transport.local_address[1]))
            rig.step()
        unrelated = other.set_attitude_target_encode(0, 9, 1, 0b111, [1, 0, 0, 0], 0, 0, 0, 0.5)
        rig.fake.sock.sendto(unrelated.pack(other), ("127.0.0.1", rig.transport.local_address[1]))
        rig.step()
        assert rig.comp.link.foreign_controllers == {((7, 191), "SET_ATTITUDE_TARGET")}
    finally:
        rig.close()
    from asd_mav.mcaplog.reader import load_topics

    ev = load_topics(tmp_path / "c.mcap", {"/events": None}).topic("/events")
    warned = [
        t for k, t in zip(ev["kind"], ev["text"], strict=True) if k == "warning" and "another controller" in t
    ]
    assert warned == [
        "another controller (system 7 component 191) is sending SET_ATTITUDE_TARGET to system 1: two "
        "controllers for one vehicle — stop the other one"
    ]


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_landing_past_its_deadline_is_handed_to_the_autopilots_land_mode(tmp_path: Path) -> None:
    rig = Rig(tmp_path)  # reports the height it is given, whatever it is told: a landing that never ends
    plan = make_plan(scenario="hover", duration_s=0.5)
    flight = dataclasses.replace(plan.config.flight, land_timeout_s=2.0, settle_s=0.2)
    cfg = dataclasses.replace(plan.config, flight=flight)
    rig.comp = Companion(
        rig.transport, cfg, rig.ctrl, plan.output, plan.scenario, log=rig.log, clock=rig.clock
    )
    try:
        rig.until(lambda: rig.comp.phase is Phase.TAKEOFF)
        rig.height_m = 1.0  # it climbed; from now on the estimate never moves
        rig.until(lambda: rig.comp.phase is Phase.LAND, n=5000)
        t_land = rig.fake.time_us
        rig.until(lambda: rig.comp.result().text != "unfinished", n=10_000)
        res = rig.comp.result()
    finally:
        rig.close()
    assert res.outcome is Outcome.FAULT and res.exit_code == 1, res.text
    assert res.text == (
        "landing not finished (the landing's deadline passed; measured height 1.00 m); handed over to the "
        "autopilot's LAND mode"
    )
    # (1.0 - 0.5) m at 0.8 m/s + 0.5 m at 0.25 m/s + the 2 s timeout = 4.625 s after braking (immediate)
    modes = [m for m in rig.fake.received if m.get_type() == "COMMAND_LONG" and m.command == 176]
    assert (modes[-1].param2, modes[-1].param3) == (4.0, 6.0)  # PX4 AUTO.LAND
    assert rig.fake.custom_mode >> 16 == 4
    assert (rig.fake.time_us - t_land) / 1e6 == pytest.approx(4.625, abs=0.05)
    assert res.touchdown is None
