"""Returning what a held setpoint gave the body (:mod:`asd_mav.control.makeup`): the bookkeeping exactly, the
stepping over a hold, and the closed loop through stalls in the sampled-loop simulation (the vibration
paper's roll axis, ``tracked`` designed for the delay the plant has, a 2 rad/s² tone at ϖ plus 0.2 rad/s²)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from asd_mav.control.makeup import (
    HELD_MAX_PERIODS,
    HOLD_SHARE_MAX,
    OWED_MAX_PERIODS,
    RETURN_PERIODS,
    HoldMakeUp,
    step_over_hold,
)
from asd_mav.control.types import AttitudeCommand, AttitudeSample
from asd_mav.reproduce.axis_sim import Disturbance, run_axis
from asd_mav.reproduce.vibration import VibrationSetup, controller_for

T = 0.002
SETUP = replace(VibrationSetup(), delay_samples=0)
LIMIT = (1.0, 1.0, 0.2)
Torques = tuple[float, float, float]


def _cmd(tq: tuple[float, float, float]) -> AttitudeCommand:
    return AttitudeCommand(tq, None, (False, False, False), {})


def _held(m: HoldMakeUp, held: Torques, between: list[Torques]) -> None:
    """``held`` sent at 0 s and in effect a period later; then a hold through ``between``."""
    m.apply(_cmd(held), T, 0.0)
    m.apply(_cmd(held), T, T)  # sent again, and held through the periods ``between`` were meant for
    m.apply(_cmd(held), T, (2 + len(between)) * T, between)


def test_the_owed_impulse_is_what_was_meant_less_what_the_vehicle_had() -> None:
    m = HoldMakeUp(LIMIT)
    held = (0.3, -0.1, 0.0)
    between = [(-0.2, 0.1, 0.05), (0.1, 0.0, 0.01)]
    m.apply(_cmd(held), T, 0.0)
    assert m.apply(_cmd(held), T, T) == _cmd(held)  # a period apart: nothing owed, the command as it is
    got = m.apply(_cmd((0.05, -0.02, 0.0)), T, 4 * T, between)  # held 3 periods, not 1
    owed = [sum(x[i] - held[i] for x in between) * T for i in range(3)]
    assert m.owed_nm_s == pytest.approx(owed, abs=1e-15)
    # the share is sized for as long as the setpoint before lasted (3 periods): returned once if this one
    # lasts as long, not three times over
    share = np.divide(owed, RETURN_PERIODS * 3 * T)
    assert got.torque_nm == pytest.approx(np.add((0.05, -0.02, 0.0), share))


def test_what_is_owed_is_returned_whole_and_a_late_setpoint_is_owed_for_too() -> None:
    """Setpoints a period apart return it geometrically (what went out is taken off); one that took effect
    1.5 ms late leaves the one before it in effect 1.5 ms longer: owed for too."""
    m = HoldMakeUp(LIMIT)
    _held(m, (0.3, -0.1, 0.0), [(-0.2, 0.1, 0.05)])
    owed0 = np.array(m.owed_nm_s)
    base = (0.05, -0.02, 0.0)
    returned = np.array(m.last_nm) * T
    for k in range(120):
        m.apply(_cmd(base), T, (4 + k) * T)
        returned += np.array(m.last_nm) * T
    assert returned == pytest.approx(owed0, abs=1e-12)
    assert np.abs(m.owed_nm_s).max() < 1e-12
    m.apply(_cmd((0.2, 0.0, 0.0)), T, 44 * T)
    m.apply(_cmd(base), T, 45 * T + 0.0015)
    assert m.owed_nm_s[0] == pytest.approx(-0.2 * 0.0015, rel=1e-9)


def test_what_the_limit_keeps_back_stays_owed_up_to_a_bound_and_a_remake_gets_the_same_share() -> None:
    m = HoldMakeUp(LIMIT)
    _held(m, (0.0, 0.0, 0.0), [(0.0, 0.0, 0.2)] * 2)
    assert m.owed_nm_s[2] == pytest.approx(0.2 * 2 * T)
    _held(m, (0.0, 0.0, 0.0), [(0.0, 0.0, 0.2)] * 6)  # 6 periods of full torque: more than is chased
    assert m.owed_nm_s[2] == pytest.approx(OWED_MAX_PERIODS * 0.2 * T)
    out = m.apply(_cmd((0.0, 0.0, 0.15)), T, 9 * T)
    assert out.torque_nm is not None and out.torque_nm[2] == 0.2 and out.saturated[2]
    share = m.last_nm
    assert share[2] > 0.05
    again = m.again(_cmd((0.0, 0.0, -0.2)), 0.0003)  # the command remade for a later release
    assert m.last_nm == share
    assert again.torque_nm is not None and again.torque_nm[2] == pytest.approx(-0.2 + share[2])


def test_nothing_is_returned_while_holds_are_frequent() -> None:
    """Holds of 3 periods every 10 setpoints (a sixth of the time beyond a period): the return stops and
    nothing is owed; after 4 s of setpoints a period apart it returns again."""
    m = HoldMakeUp(LIMIT)
    t = 0.0
    for k in range(600):
        hold = k % 10 == 0
        t += 3 * T if hold else T
        m.apply(_cmd((0.1 * (-1) ** k, 0.0, 0.0)), T, t, [(0.0, 0.0, 0.0)] * (2 if hold else 0))
    assert not m.active and m.held_share > HOLD_SHARE_MAX
    assert m.owed_nm_s == (0.0, 0.0, 0.0) and m.last_nm == (0.0, 0.0, 0.0)
    for _ in range(2000):
        t += T
        m.apply(_cmd((0.1, 0.0, 0.0)), T, t)
    assert m.active
    t += 3 * T
    m.apply(_cmd((0.1, 0.0, 0.0)), T, t, [(0.0, 0.0, 0.0)] * 2)
    assert m.owed_nm_s[0] == pytest.approx(-0.1 * 2 * T)


def test_holds_not_accounted_are_still_counted_in_how_often_holds_come() -> None:
    """Setpoints 2 periods apart, their gaps stepped cheaply and not accounted (``skip``): each moves the held
    share 2T / 1 s of the way towards ½ (1 of their 2 periods beyond their own), as an accounted one would;
    then setpoints a period apart bring it down again. The share is how often the vehicle held a setpoint,
    whichever way the companion stepped over it."""
    m, ref = HoldMakeUp(LIMIT), HoldMakeUp(LIMIT, hold_share_max=1.0)
    t = 0.0
    m.apply(_cmd((0.1, 0.0, 0.0)), T, t)
    ref.apply(_cmd((0.1, 0.0, 0.0)), T, t)
    want = 0.0
    for _ in range(400):
        t += 2 * T
        m.skip(t, T)
        ref.apply(_cmd((0.1, 0.0, 0.0)), T, t, [(0.1, 0.0, 0.0)])
        want += 2 * T * (0.5 - want)
        assert m.held_share == pytest.approx(want, abs=1e-12)
        assert ref.held_share == pytest.approx(want, abs=1e-12)
    assert not m.active and m.owed_nm_s == (0.0, 0.0, 0.0)
    for _ in range(1500):
        t += T
        m.apply(_cmd((0.1, 0.0, 0.0)), T, t)
        want -= T * want
    assert m.held_share == pytest.approx(want, rel=1e-6)
    assert m.active


def test_a_gap_beyond_the_bound_is_not_a_hold() -> None:
    """Times that jump by more than HELD_MAX_PERIODS (a gap the controller was reset for, another clock)
    settle nothing: the next setpoint starts a new account."""
    m = HoldMakeUp(LIMIT)
    m.apply(_cmd((0.3, 0.0, 0.0)), T, 1.0)
    m.apply(_cmd((0.3, 0.0, 0.0)), T, 1.0 + HELD_MAX_PERIODS * T + 1e-6)
    m.apply(_cmd((0.3, 0.0, 0.0)), T, 5000.0)
    assert m.owed_nm_s == (0.0, 0.0, 0.0)
    m.apply(_cmd((0.3, 0.0, 0.0)), T, 5000.0 + 2 * T)  # from there on, a hold is owed for again
    assert m.owed_nm_s[0] == pytest.approx(-0.3 * T)


@settings(max_examples=200, deadline=None)
@given(
    held=st.tuples(*[st.floats(-1.0, 1.0)] * 3),
    between=st.lists(st.tuples(*[st.floats(-1.0, 1.0)] * 3), min_size=1, max_size=6),
    base=st.tuples(*[st.floats(-1.0, 1.0)] * 3),
)
def test_the_return_stays_within_the_limit_and_what_is_owed_only_shrinks(
    held: Torques, between: list[Torques], base: Torques
) -> None:
    """Commands within the limit (as a controller's are), setpoints a period apart after the hold: every
    torque sent is within the limit, and what is owed keeps its sign and never grows (the limit may slow
    it)."""

    def scaled(x: Torques) -> Torques:
        return (x[0] * LIMIT[0], x[1] * LIMIT[1], x[2] * LIMIT[2])

    m = HoldMakeUp(LIMIT)
    _held(m, scaled(held), [scaled(b) for b in between])
    owed = np.array(m.owed_nm_s)
    for k in range(30):
        out = m.apply(_cmd(scaled(base)), T, (3 + len(between) + k) * T)
        assert out.torque_nm is not None
        assert all(abs(out.torque_nm[i]) <= LIMIT[i] for i in range(3))
        now = np.array(m.owed_nm_s)
        assert np.all(np.abs(now) <= np.abs(owed) + 1e-15) and np.all(now * owed >= -1e-30)
        owed = now


@settings(max_examples=200, deadline=None)
@given(
    owed_by=st.lists(st.tuples(*[st.floats(-1.0, 1.0)] * 3), min_size=1, max_size=6),
    holds=st.lists(st.floats(0.0, HELD_MAX_PERIODS - 0.01), min_size=1, max_size=30),
)
def test_whatever_the_holds_what_is_owed_only_shrinks(owed_by: list[Torques], holds: list[float]) -> None:
    """The return kept on (no frequency gate), each later setpoint kept 0…HELD_MAX_PERIODS periods (its
    share with it) while meaning what it sends: what is owed never grows (a share held longer than its
    spread returns more than was owed, never twice as much). Shares sized for one period fail this at
    holds over two periods."""
    m = HoldMakeUp(LIMIT, hold_share_max=1.0)
    _held(m, (0.0, 0.0, 0.0), [(x[0] * LIMIT[0], x[1] * LIMIT[1], x[2] * LIMIT[2]) for x in owed_by])
    owed = np.array(m.owed_nm_s)
    t = (2 + len(owed_by)) * T
    for h in holds:
        t += h * T
        m.apply(_cmd((0.0, 0.0, 0.0)), T, t)
        now = np.array(m.owed_nm_s)
        assert np.all(np.abs(now) <= np.abs(owed) + 1e-15)
        owed = now


def test_stepping_over_a_hold_is_stepping_period_by_period_on_the_held_measurement() -> None:
    a, b = controller_for("tracked", SETUP), controller_for("tracked", SETUP)
    warm = AttitudeSample(0.0, T, (0.01, -0.02, 0.0), (0.1, 0.05, 0.0), 500.0)
    for _ in range(50):
        a.step(warm)
        b.step(warm)
    held = AttitudeSample(0.1, 4 * T, (0.02, -0.01, 0.0), (-0.2, 0.1, 0.0), 500.0)
    cmd, meant = step_over_hold(a, held, T)
    one = replace(held, dt_s=T)
    by_hand = [b.step(one) for _ in range(4)]
    assert meant == [c.torque_nm for c in by_hand[:3]]
    assert cmd == by_hand[3]
    assert len({m[0] for m in meant}) == 3  # the tone moved the torque every period


@pytest.mark.parametrize(("periods", "steps"), [(2, [2]), (3, [3]), (4, [3, 1]), (6, [3, 3]), (7, [3, 3, 1])])
def test_a_long_hold_is_stepped_three_periods_a_step_and_the_last_takes_the_rest(
    periods: int, steps: list[int]
) -> None:
    a, b = controller_for("pi", SETUP), controller_for("pi", SETUP)
    held = AttitudeSample(0.1, periods * T, (0.02, -0.01, 0.0), (-0.2, 0.1, 0.0), None)
    cmd, meant = step_over_hold(a, held, T, chunk=3)
    by_hand = [b.step(replace(held, dt_s=k * T)) for k in steps]
    assert cmd == by_hand[-1]
    # each chunk's torque stands for each of its periods
    assert meant == [c.torque_nm for c, k in zip(by_hand[:-1], steps[:-1], strict=True) for _ in range(k)]


def _tilt_rms(kind: str, omega: float, hold_periods: int, makeup: bool) -> float:
    """RMS roll angle (rad) over 3–8 s, the controller not asked for ``hold_periods`` periods every 0.5 s
    from 3 s (at phases of the tone that vary: more often than the frequency gate lets through, which is
    kept off here) and the plant one period late as designed for."""
    starts = [round((3.0 + 0.5 * i + 0.0123 * i) / T) for i in range(9)]
    run = run_axis(
        SETUP.plant,
        controller_for(kind, SETUP),
        dt_s=T,
        duration_s=8.0,
        disturbance=Disturbance(2.0, 0.2, omega),
        delay_samples=1,
        stalled=lambda k: any(s <= k < s + hold_periods for s in starts),
        makeup=HoldMakeUp(LIMIT, hold_share_max=1.0) if makeup else None,
    )
    sel = run.t_s >= 3.0
    return float(np.sqrt(np.mean(run.angle_rad[sel] ** 2)))


@pytest.mark.parametrize("omega", [350.0, 500.0, 650.0])
def test_returning_a_holds_impulse_keeps_tracked_near_pi_through_stalls(omega: float) -> None:
    """Without the return a hold of the cancelling tone makes tracked 1.6–18× pi's RMS tilt (measured: 9.9–18×
    for four-period holds; for one-period holds 3.7× at 350 rad/s and 1.6–2.4× at 500–650, where the
    supervisor's sharp-band comparison finds the kicks and takes the branch out after a few seconds — 4.8–6.4×
    without it); with it ≤ 0.35× of that (0.09–0.28× measured), and below 0.7× pi's for one-period holds
    (0.32–0.58× measured). pi is no worse for it."""
    for hold in (1, 4):
        pi = _tilt_rms("pi", omega, hold, makeup=False)
        bare = _tilt_rms("tracked", omega, hold, makeup=False)
        back = _tilt_rms("tracked", omega, hold, makeup=True)
        assert bare > (1.4 if hold == 1 else 3.0) * pi, (hold, bare, pi)
        assert back < 0.35 * bare, (hold, back, bare)
        if hold == 1:
            assert back < 0.7 * pi, (back, pi)
    assert _tilt_rms("pi", omega, 4, makeup=True) < 1.05 * pi  # (0.92–1.02× measured)


@pytest.mark.parametrize("every", [4, 7])
def test_a_run_of_long_holds_does_not_make_the_return_run_away(every: int) -> None:
    """The controller asked only every ``every``-th period for 2 s (a companion answering at 125 or 71 Hz),
    the return kept on through it (no frequency gate): each share is held ``every`` periods. Sized for one
    period, the share was returned that many times over and the account grew with every setpoint (pi at 7:
    27 mrad RMS against 0.06 without a return, the torque at its limit). Spread as it is, pi is as without
    it (1.02×, 1.08× measured) and tracked, which at 4 loses its tone to the holds, better (0.25×; at 7 it
    is unstable with or without the return)."""
    for kind in ("pi", "tracked") if every == 4 else ("pi",):
        rms = []
        for makeup in (False, True):
            run = run_axis(
                SETUP.plant,
                controller_for(kind, SETUP),
                dt_s=T,
                duration_s=6.0,
                disturbance=Disturbance(2.0, 0.2, 500.0),
                delay_samples=1,
                stalled=lambda k: 1500 <= k < 2500 and k % every != 0,
                makeup=HoldMakeUp(LIMIT, hold_share_max=1.0) if makeup else None,
            )
            sel = run.t_s >= 3.0
            rms.append(float(np.sqrt(np.mean(run.angle_rad[sel] ** 2))))
            if kind == "pi":
                assert np.abs(run.cmd_torque_nm).max() < 0.05  # pi's own torques are ≈ 0.01 N·m here
        assert rms[1] < 1.2 * rms[0], (kind, rms)
