"""Real clients against the real SITL in real time: MAVSDK (``mavsdk-grpc`` and its ``mavsdk_server``) flies
on the offboard-API link while pymavlink's ``mavutil`` is the ground station on the other link.

The flight is ``examples/mavsdk_offboard.py``: connect, telemetry, arm, offboard (body rates or actuator
control), climb, land, disarm. Meanwhile the ground station sends its 1 Hz HEARTBEAT, lists the parameters
and sets SIH_PAYLOAD_KG in the air: the SITL must drop nothing from either, and the ground station must not
take the API link's stream.
"""

from __future__ import annotations

import asyncio
import importlib.util
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import free_udp_port
from pymavlink import mavutil
from sitl_helpers import read_mcap, sitl_command

from asd_mav.mav import mavlink

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("mavsdk_offboard", ROOT / "examples" / "mavsdk_offboard.py")
assert spec is not None and spec.loader is not None
example = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = example  # dataclasses look their module up there
spec.loader.exec_module(example)

pytestmark = [
    pytest.mark.timeout(180),
    # mavsdk_grpc finds its mavsdk_server with importlib.resources.path (deprecated, still correct)
    pytest.mark.filterwarnings("ignore:path is deprecated:DeprecationWarning"),
]


class GroundStation(threading.Thread):
    """pymavlink ``mavutil`` as QGroundControl would be (255/190) on the ground-station link."""

    def __init__(self, port: int, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.conn: Any = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190, dialect="ardupilotmega"
        )
        self.halt = stop
        self.params: dict[str, float] = {}
        self.param_count = 0
        self.set_echo: float | None = None
        self.armed_seen = False
        self.heartbeats = 0
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self._run()
        except BaseException as exc:  # reported by the test
            self.error = exc

    def _run(self) -> None:
        c = self.conn
        next_hb = 0.0
        listed = asked_set = False
        while not self.halt.is_set():
            now = time.monotonic()
            if now >= next_hb:
                c.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                self.heartbeats += 1
                next_hb = now + 1.0
            m = c.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            t = m.get_type()
            if t == "HEARTBEAT" and m.get_srcSystem() == 1:
                if m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and not self.armed_seen:
                    self.armed_seen = True
                    c.mav.param_request_list_send(1, 1)  # mid-flight: list, then change the plant
                    listed = True
            elif t == "PARAM_VALUE":
                self.params[m.param_id] = m.param_value
                self.param_count = m.param_count
                if m.param_id == "SIH_PAYLOAD_KG" and asked_set:
                    self.set_echo = m.param_value
                if listed and not asked_set and len(self.params) == self.param_count:
                    c.mav.param_set_send(1, 1, b"SIH_PAYLOAD_KG", 0.1, mavlink.MAV_PARAM_TYPE_REAL32)
                    asked_set = True


@pytest.mark.parametrize("actuator", [False, True], ids=["rates", "actuator"])
def test_mavsdk_flies_on_the_api_link_while_a_ground_station_changes_a_parameter(
    tmp_path: Path, actuator: bool
) -> None:
    api_port = free_udp_port()
    gcs_port = free_udp_port()
    stop = threading.Event()
    gcs = GroundStation(gcs_port, stop)
    log = tmp_path / "sitl.mcap"
    err = tmp_path / "sitl.stderr"
    with open(err, "wb") as f:
        proc = subprocess.Popen(
            sitl_command(gcs_port, "--api-udp", str(api_port), "--log", str(log)), stderr=f
        )
    try:
        gcs.start()
        report = asyncio.run(
            example.fly(
                f"udpin://127.0.0.1:{api_port}",
                grpc_port=free_udp_port(),
                actuator=actuator,
                climb_s=1.5,
                timeout_s=40.0,
                say=lambda _text: None,
            )
        )
    finally:
        stop.set()
        gcs.join(5)
        gcs.conn.close()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(15)
    assert rc == 0, err.read_text()[-2000:]
    assert gcs.error is None, gcs.error
    assert report.armed and report.landed_disarmed and report.max_height_m > 0.5
    assert gcs.armed_seen and gcs.heartbeats >= 3
    assert gcs.param_count >= 7 and set(gcs.params) >= {"SIH_PAYLOAD_KG", "SIH_HARM_AMP", "SIH_ACT_DELAY"}
    assert gcs.set_echo == pytest.approx(0.1, abs=1e-7)
    data = read_mcap(log, ["/sitl/stats", "/events", "/sitl/truth"])
    stats = data["/sitl/stats"][-1][1]
    assert stats["rejected_total"] == 0  # nothing MAVSDK or the ground station sent was dropped
    events = [m for _, m in data["/events"]]
    changes = [e for e in events if e["kind"] == "param"]
    assert [(e["fields"]["name"], round(e["fields"]["new"], 6)) for e in changes] == [("SIH_PAYLOAD_KG", 0.1)]
    commands = [e for e in events if e["kind"] == "command"]
    assert commands and all(
        "UNSUPPORTED" not in e["text"] or "REQUEST_MESSAGE" in e["text"] for e in commands
    )
    truth = [m for _, m in data["/sitl/truth"]]
    assert max(-m["pos_ned_m"][2] for m in truth) > 0.5 and truth[-1]["armed"] is False
    assert any(m["payload_kg"] == pytest.approx(0.1, abs=1e-7) for m in truth)
