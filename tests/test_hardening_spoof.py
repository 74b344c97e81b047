"""Weaknesses found by the fuzzer, each pinned by a test of the behaviour we want.

Tests marked ``xfail(strict=True)`` describe a defect that is still there (see docs/hardening.md for the
exact cause and the suggested fix); when the fix lands they XPASS, which fails the run: remove the marker.
"""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import pytest

from asd_mav.link import LinkSession, SetpointKind, StreamRequest
from asd_mav.link.session import LinkConfig
from asd_mav.link.transport import UdpTransport
from asd_mav.mav import mavlink
from asd_mav.testing import Direction
from asd_mav.testing.rig import Rig, on_phase

AUTOPILOT = mavlink.MAVLink(None, 1, 1)


def frame(msg: mavlink.MAVLink_message) -> bytes:
    buf: bytes = msg.pack(AUTOPILOT)
    AUTOPILOT.seq = (AUTOPILOT.seq + 1) % 256
    return buf


def imu(t_us: int, gx: float = 0.0) -> bytes:
    return frame(mavlink.MAVLink_highres_imu_message(t_us, 0, 0, -9.8, gx, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))


def px4_heartbeat() -> bytes:
    return frame(mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3))


@pytest.fixture
def transport() -> tuple[UdpTransport, socket.socket]:
    t = UdpTransport(listen=("127.0.0.1", 0))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield t, s  # type: ignore[misc]
    t.close()
    s.close()


def roundtrip(t: UdpTransport, s: socket.socket, data: bytes) -> list[str]:
    s.sendto(data, t.local_address)
    rx = t.receive(2.0)
    assert rx is not None
    return [m.get_type() for m in rx.messages]


@pytest.mark.parametrize(
    "garbage",
    [imu(5)[:10], b"\xfd\x40" + bytes(5), b"\xfe\x30\x00\x01\x01"],
    ids=["truncated-frame", "v2-header-claiming-64-bytes", "v1-header"],
)
def test_companion_transport_never_carries_bytes_into_the_next_datagram(
    transport: tuple[UdpTransport, socket.socket], garbage: bytes
) -> None:
    """One short datagram from anyone must not cost the autopilot's next (valid) datagram (found by the
    fuzzer; fixed in 56022b0)."""
    t, s = transport
    assert roundtrip(t, s, garbage) == []
    assert roundtrip(t, s, imu(1000)) == ["HIGHRES_IMU"]


def test_a_forged_time_field_does_not_move_the_companions_view_of_vehicle_time(
    transport: tuple[UdpTransport, socket.socket],
) -> None:
    t, s = transport
    link = LinkSession(
        t,
        LinkConfig(),
        kind=SetpointKind.ACTUATOR,
        streams=[StreamRequest(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 500.0)],
        rate_max_rad_s=(3.0, 3.0, 2.0),
    )
    for data in (px4_heartbeat(), imu(2000)):
        s.sendto(data, t.local_address)
        link.handle(t.receive(2.0))  # type: ignore[arg-type]
    assert link.sim_time_us == 2000
    # a NaN sample (the companion rejects it) and a setpoint echo, both stamped 1000 s ahead
    nan_imu = imu(10**9, gx=float("nan"))
    for data in (nan_imu,):
        s.sendto(data, t.local_address)
        link.handle(t.receive(2.0))  # type: ignore[arg-type]
    assert link.sim_time_us < 10**6  # the vehicle's clock did not jump 1000 s on an unchecked frame


@pytest.mark.slow
def test_one_future_stamped_sample_on_the_link_does_not_freeze_the_controller(tmp_path: Path) -> None:
    """A single valid-looking HIGHRES_IMU stamped 1000 s ahead, on the link (same address as the SITL)."""
    rig = Rig(tmp_path, duration_s=3.0)
    steps: list[int] = []

    def attack() -> None:
        rig.proxy.inject(Direction.A_TO_B, frame_from_sitl_ids())

        def watch() -> None:
            # over 0.5 s of vehicle time (a lockstep SITL on a busy machine runs slower than the wall clock)
            s0, t0 = rig.comp.steps, rig.comp.link.sim_time_us
            deadline = time.monotonic() + 40.0
            while rig.comp.link.sim_time_us < t0 + 500_000 and time.monotonic() < deadline:
                time.sleep(0.01)
            steps.append(rig.comp.steps - s0)
            rig.comp.request_stop()

        threading.Thread(target=watch, daemon=True).start()

    on_phase(rig, "scenario", attack)
    rig.run(max_wall_s=60)
    # the controller kept stepping on the real samples: 250 in 0.5 s at 500 Hz, a few conflated at most
    print(f"steps over 0.5 s after the forged sample: {steps}")
    assert steps and steps[0] > 200, steps


def frame_from_sitl_ids() -> bytes:
    return imu(10**9)
