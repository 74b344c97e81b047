"""Link faults between the companion and the real SITL process, through the UDP impairment proxy.

Each fault has a defined outcome (see docs/hardening.md): the companion keeps flying through moderate loss,
delay, duplication and reordering; a blackout in either direction, a SITL restart or a ground station taking
the vehicle out of offboard make it stop commanding and exit non-zero, while the SITL fails safe.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest
from sitl_helpers import read_mcap

from asd_mav.companion.app import CompanionResult, Outcome
from asd_mav.link import LinkFault
from asd_mav.mav import mavlink
from asd_mav.mcaplog.reader import load_topics
from asd_mav.testing import Direction, Impairment
from asd_mav.testing.rig import Rig, on_phase

pytestmark = pytest.mark.slow

POSCTL = 3 << 16


def truth_between(rig: Rig, t0_s: float, t1_s: float) -> dict[str, np.ndarray]:
    tr = load_topics(rig.sitl_log, {"/sitl/truth": ["euler_rad", "pos_ned_m", "rotor_speed_rad_s"]})
    cols = tr.topic("/sitl/truth")
    t = cols["t_pub_ns"] / 1e9
    m = (t >= t0_s) & (t <= t1_s)
    return {
        "t": t[m],
        "euler": cols["euler_rad"][m],
        "pos": cols["pos_ned_m"][m],
        "w": cols["rotor_speed_rad_s"][m],
    }


def assert_flew(
    rig: Rig, res: CompanionResult, max_tilt_deg: float = 2.0, max_alt_err_m: float = 0.3
) -> None:
    assert res.outcome is Outcome.COMPLETED and res.exit_code == 0, res.text
    assert all(rc == 0 for rc in rig.returncodes), rig.sitl_stderr()
    ph = dict(res.phases)
    tr = truth_between(rig, ph["scenario"], ph["land"])
    assert len(tr["t"]) > 1000
    tilt = np.degrees(np.abs(tr["euler"][:, :2])).max()
    print(f"max tilt {tilt:.2f} deg, late samples {res.late_samples}, proxy {rig.proxy.counts}")
    assert tilt < max_tilt_deg, tilt
    alt_err = np.abs(-tr["pos"][:, 2] - 1.0).max()
    print(f"max altitude error {alt_err:.2f} m")
    assert alt_err < max_alt_err_m


def controller_times(rig: Rig) -> np.ndarray:
    return load_topics(rig.comp_log, {"/controller": ["t_ns"]}).topic("/controller")["t_ns"]


@pytest.mark.parametrize(
    ("telemetry", "commands"),
    [
        (Impairment(loss=0.10), Impairment(loss=0.10)),
        (
            Impairment(loss=0.05, duplicate=0.2, reorder=0.1, reorder_s=0.003),
            Impairment(loss=0.05, duplicate=0.2, reorder=0.1, reorder_s=0.003),
        ),
        (Impairment(delay_s=0.002, jitter_s=0.002), Impairment(delay_s=0.002, jitter_s=0.002)),
    ],
    ids=["loss-10pct-both", "loss-dup-reorder-both", "delay-jitter-both"],
)
def test_companion_keeps_flying_through_moderate_faults(
    tmp_path: Path, telemetry: Impairment | None, commands: Impairment | None
) -> None:
    rig = Rig(tmp_path, telemetry=telemetry, commands=commands)
    res = rig.run(max_wall_s=90)
    # fault-free hover holds < 2° and 0.3 m; lost samples/setpoints cost up to ~1° and a slower climb
    assert_flew(rig, res, max_tilt_deg=3.0, max_alt_err_m=0.5)
    t = controller_times(rig)
    back = np.nonzero(np.diff(t) <= 0)[0]
    # each sample integrated once, in order: duplicates and old ones are never stepped
    assert len(back) == 0, [(int(t[i]), int(t[i + 1])) for i in back[:5]]
    c = rig.proxy.counts
    if telemetry is not None and telemetry.loss:
        assert c[Direction.A_TO_B].dropped > 100
    if commands is not None and commands.loss:
        assert c[Direction.B_TO_A].dropped > 100
    if telemetry is not None and telemetry.duplicate:
        assert c[Direction.A_TO_B].duplicated > 100 and c[Direction.B_TO_A].duplicated > 100


def test_telemetry_blackout_stops_the_companion_and_the_sitl_fails_safe(tmp_path: Path) -> None:
    rig = Rig(tmp_path, duration_s=5.0)
    on_phase(rig, "scenario", lambda: rig.proxy.set_impairment(Direction.A_TO_B, Impairment(loss=1.0)))
    res = rig.run(max_wall_s=60)
    assert res.outcome is Outcome.FAULT and res.exit_code == 1
    assert res.fault is LinkFault.HEARTBEAT_LOST, res.text
    ev = [m for _, m in read_mcap(rig.sitl_log, ["/events"]).get("/events", [])]
    kinds = [(e["kind"], e["text"]) for e in ev]
    assert any("failsafe" in k or "failsafe" in t.lower() for k, t in kinds), kinds[-20:]


def test_setpoint_blackout_makes_the_sitl_fail_safe_and_the_companion_stop(tmp_path: Path) -> None:
    rig = Rig(tmp_path, duration_s=5.0)
    on_phase(rig, "scenario", lambda: rig.proxy.set_impairment(Direction.B_TO_A, Impairment(loss=1.0)))
    res = rig.run(max_wall_s=60)
    assert res.outcome is Outcome.FAULT and res.exit_code == 1
    assert res.fault is LinkFault.LEFT_OFFBOARD, res.text
    assert "left offboard" in res.text


def test_ground_station_switching_out_of_offboard_stops_the_companion(tmp_path: Path) -> None:
    """A GCS (255/190) on the same link (e.g. behind a MAVLink router) switches to POSCTL mid-flight."""
    rig = Rig(tmp_path, duration_s=5.0)
    gcs = mavlink.MAVLink(None, 255, 190)
    cmd = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0)
    on_phase(rig, "scenario", lambda: rig.proxy.inject(Direction.B_TO_A, cmd.pack(gcs)))
    res = rig.run(max_wall_s=60)
    assert res.outcome is Outcome.FAULT and res.exit_code == 1
    assert res.fault is LinkFault.LEFT_OFFBOARD and "POSCTL" in res.text.upper(), res.text


def test_sitl_restart_mid_flight_is_noticed_and_commanding_stops(tmp_path: Path) -> None:
    rig = Rig(tmp_path, duration_s=5.0)
    new_log = tmp_path / "sitl2.mcap"

    def restart() -> None:
        os.kill(rig.proc.pid, signal.SIGKILL)
        rig.proc.wait(5)
        rig.start_sitl(new_log)  # same port, fresh boot (time back to 0, disarmed, MANUAL)

    on_phase(rig, "scenario", restart)
    res = rig.run(max_wall_s=60)
    print(f"after the SITL restart: {res.fault}: {res.text}")
    assert res.outcome is Outcome.FAULT and res.exit_code == 1, res.text
    assert res.fault in (LinkFault.DISARMED, LinkFault.LEFT_OFFBOARD, LinkFault.HEARTBEAT_LOST), res.text
    if res.fault is LinkFault.DISARMED:  # the new boot's first HEARTBEAT: disarmed and in MANUAL at once
        assert "rebooted" in res.text, res.text
    if res.fault is LinkFault.HEARTBEAT_LOST and not new_log.exists():
        return  # the new boot was not up within heartbeat_loss_s (a slow process start on a busy machine)
    got = read_mcap(new_log, ["/mavlink/in/SET_ACTUATOR_CONTROL_TARGET", "/sitl/truth"])
    # the new boot never flew: it stayed disarmed with its rotors still
    tr = [m for _, m in got.get("/sitl/truth", [])]
    assert tr and not any(m["armed"] for m in tr)
    assert max(max(m["rotor_speed_rad_s"]) for m in tr) == 0.0
    rig.restart_setpoints = len(got.get("/mavlink/in/SET_ACTUATOR_CONTROL_TARGET", []))  # type: ignore[attr-defined]
    print(f"setpoints the new boot received before the companion stopped: {rig.restart_setpoints}")  # type: ignore[attr-defined]
