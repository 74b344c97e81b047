"""The SITL's two links and its answer address, over real UDP: a ground station on one link never takes the
other's stream, and with a signing key no unsigned or forged frame is obeyed or moves the address."""

from __future__ import annotations

import itertools
from pathlib import Path

from sitl_helpers import SitlClient, read_mcap, running_sitl

from asd_mav.mav import mavlink
from asd_mav.signing import SigningGuard, SigningKey, write_signing_key

KEY = SigningKey(bytes(range(1, 33)), "test-key")
FORGED = SigningKey(bytes(range(101, 133)), "forged-key")
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
N_HOSTILE = 40


def test_with_signing_no_unsigned_or_forged_frame_is_obeyed_or_moves_the_address(tmp_path: Path) -> None:
    key_file = tmp_path / "sitl.key"
    write_signing_key(key_file, KEY)
    log = tmp_path / "sitl.mcap"
    me = SitlClient(system_id=255, component_id=190)
    SigningGuard(KEY, link_id=1).install(me.mav)
    with running_sitl("--signing-key", str(key_file), log_path=log, client=me) as c:
        assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148).result == mavlink.MAV_RESULT_ACCEPTED
        unsigned = SitlClient(system_id=255, component_id=190)  # same ids as ours, another address
        forger = SitlClient(system_id=255, component_id=190)
        SigningGuard(FORGED, link_id=1).install(forger.mav)
        for attacker in (unsigned, forger):
            attacker.sitl_address = c.sitl_address
            for i in range(N_HOSTILE // 2):
                attacker.send(mavlink.MAVLink_command_long_message(1, 1, ARM, i, 1, 0, 0, 0, 0, 0, 0))
                attacker.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        # the SITL still answers us, and only us
        hb = c.wait_for("HEARTBEAT", 5, lambda m: m.get_srcSystem() == 1)
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # no hostile ARM was obeyed
        assert c.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148).result == mavlink.MAV_RESULT_ACCEPTED
        for attacker in (unsigned, forger):
            assert attacker.recv(0.3) == []  # the address never moved to an attacker
            attacker.close()
    events = [m for _, m in read_mcap(log, ["/events"])["/events"]]
    signing = next(e for e in events if e["kind"] == "signing")["fields"]
    assert signing["unsigned"] == N_HOSTILE and signing["bad_signature"] == N_HOSTILE
    commands = [e for e in events if e["kind"] == "command"]
    assert len(commands) == 2 and all(e["fields"]["source"] == [255, 190] for e in commands)
    assert not any(e["kind"] == "arming" for e in events)


def test_a_ground_station_on_its_link_never_takes_the_api_links_stream(tmp_path: Path) -> None:
    """The companion's role on the API link asks for 200 Hz HIGHRES_IMU; a ground station (255/190) on the
    other link sends heartbeats and asks for 2 Hz ATTITUDE there: each link keeps its own remote and rates."""
    api = SitlClient(system_id=1, component_id=191)
    with running_sitl("--api-udp", str(api.port)) as gcs:
        api.wait_for("HEARTBEAT", 5)
        assert (
            api.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 105, 5000).result == mavlink.MAV_RESULT_ACCEPTED
        )
        gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        assert (
            gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 500_000).result
            == mavlink.MAV_RESULT_ACCEPTED
        )
        for _ in range(3):
            gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        imu = []
        att_gcs = []
        first = api.wait_for("HIGHRES_IMU", 5).time_usec
        while not imu or imu[-1] < first + 1_000_000:
            imu += [m.time_usec for m in api.recv(1.0) if m.get_type() == "HIGHRES_IMU"]
        while len(att_gcs) < 3:
            att_gcs += [m.time_boot_ms for m in gcs.recv(1.0) if m.get_type() == "ATTITUDE"]
        api.close()
    gaps = [b - a for a, b in itertools.pairwise(imu)]
    assert sorted(gaps)[len(gaps) // 2] == 5000  # still 200 Hz on the API link
    assert all(b - a == 500 for a, b in itertools.pairwise(att_gcs))  # 2 Hz on the GCS link
