"""Real time: the SITL handles input when it arrives, as PX4 does. An actuator setpoint takes effect at its
arrival instant inside a physics period (the period blended by the time each command held), TIMESYNC
answers with the vehicle clock at arrival (not a physics tick), and the link reads the kernel's receipt time
of each datagram. In process for the arithmetic; the real SITL process over loopback UDP for the clock."""

from __future__ import annotations

import socket
import time

import pytest
from sitl_helpers import running_sitl
from test_sitl_autopilot import HOVER, actuator, offboard_hover, run, wire

from asd_mav.mav import mavlink
from sitl_plant.config import SitlConfig
from sitl_plant.link.udp import UdpLink
from sitl_plant.session import Simulation, hover_initial


def _armed() -> Simulation:
    sim = Simulation(SitlConfig(), 1, hover_initial(SitlConfig()))
    offboard_hover(sim)
    run(sim, 0.1, feed=lambda s: actuator(s, [0, 0, 0, HOVER]))
    sim.autopilot.act.record_applied = True
    return sim


def test_a_setpoint_arriving_inside_a_period_is_blended_by_the_time_each_command_held() -> None:
    """Arriving 30 % into the period: the rotor commands for that period are 0.3 old + 0.7 new, the next
    periods the new ones; ``/sitl/applied`` says it took effect at the arrival instant."""
    sim = _armed()
    plant, act, ap = sim.plant, sim.autopilot.act, sim.autopilot
    old = list(plant.w_cmd)
    t0 = plant.t_ns
    ap.arrival_ns = t0 + 3 * plant.dt_ns // 10
    try:
        assert not actuator(sim, [0.2, 0, 0, HOVER], stamp=plant.t_us - 700).rejected
    finally:
        ap.arrival_ns = None
    new = list(act.rotor)
    assert new != old
    assert plant.w_cmd == pytest.approx([0.3 * o + 0.7 * n for o, n in zip(old, new, strict=True)], rel=1e-12)
    (a,) = act.applied
    assert a.applied_us == (t0 + 3 * plant.dt_ns // 10) // 1000 and a.answers_us == plant.t_us - 700
    sim.step()  # the blended period
    sim.step()  # the next one starts on the new commands
    assert plant.w_cmd == pytest.approx(new, rel=1e-12)


def test_a_setpoint_handled_at_the_tick_is_applied_from_the_tick_and_a_failsafe_is_not_undone() -> None:
    """Without an arrival instant (lockstep) nothing is blended; a blended period that a motor stop
    overtakes does not bring the rotors back when it ends."""
    sim = _armed()
    plant, act, ap = sim.plant, sim.autopilot.act, sim.autopilot
    actuator(sim, [0.1, 0, 0, HOVER])
    assert plant.w_cmd == pytest.approx(list(act.rotor), rel=1e-12)
    assert act.applied[-1].applied_us == plant.t_us
    ap.arrival_ns = plant.t_ns + plant.dt_ns // 2
    actuator(sim, [-0.1, 0, 0, HOVER])
    ap.arrival_ns = None
    act.rotors_stop()
    stopped = list(plant.w_cmd)
    assert stopped != list(act.rotor)
    plant.step()
    act.apply_due(True)  # the blended period is over: the stop stays
    assert plant.w_cmd == stopped
    assert act.due_us() == 1 << 62


def test_timesync_answers_with_the_arrival_instant_else_the_tick() -> None:
    sim = Simulation(SitlConfig(), 1)
    run(sim, 0.01)
    ap = sim.autopilot
    req = wire(mavlink.MAVLink_timesync_message(0, 123))
    (tick,) = ap.handle(req).replies
    assert tick.tc1 == sim.plant.t_ns and tick.ts1 == 123
    ap.arrival_ns = sim.plant.t_ns + 123_456
    (between,) = ap.handle(req).replies
    ap.arrival_ns = None
    assert between.tc1 == sim.plant.t_ns + 123_456


def test_the_link_reads_the_kernels_receipt_time_of_each_datagram() -> None:
    """Three datagrams 30 ms apart, read together 30 ms after the last: their times span tens of ms, not the
    read's µs. A busy machine's network softirq may stamp one late, even after a later one (seen once: one
    datagram stamped 60 ms late, after the next), so the times are compared as a set, not in queue order."""
    with UdpLink(remote=("127.0.0.1", 9)) as link:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sent = time.time_ns()
            for k in range(3):
                tx.sendto(bytes((0xFD, k)), link.local_address)
                time.sleep(0.03)
            got = link.receive()
            read = time.time_ns()
        finally:
            tx.close()
    assert len(got) == 3
    stamps = sorted(d.arrived_wall_ns or 0 for d in got)
    assert sent <= stamps[0] and stamps[-1] <= read
    assert stamps[-1] - stamps[0] >= 20_000_000  # read at once: equal to within µs


def test_the_real_time_sitl_answers_timesync_with_a_clock_that_runs_between_its_ticks() -> None:
    """The real SITL process in real time, asked over loopback UDP as PX4 is: the answers' tc1 are not on
    the 500 µs physics grid (the tick's time would be)."""
    off_grid = 0
    with running_sitl() as client:
        for _ in range(40):
            ts1 = time.monotonic_ns()
            client.send(mavlink.MAVLink_timesync_message(0, ts1))
            ans = client.wait_for("TIMESYNC", 2.0, lambda m, ts1=ts1: m.ts1 == ts1 and m.tc1 != 0)
            off_grid += ans.tc1 % 500_000 != 0
            time.sleep(0.01)
    assert off_grid >= 36
