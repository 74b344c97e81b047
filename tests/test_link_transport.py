"""The light UDP transport: whole datagrams, self-contained (a partial frame never swallows the next one)."""

from __future__ import annotations

import math
import socket
import threading
import time

from hypothesis import given, settings
from hypothesis import strategies as st

from asd_mav.link import UdpTransport
from asd_mav.link.fastpath import may_hold_imu, peek_datagram
from asd_mav.link.sensors import Reject, sense
from asd_mav.mav import mavlink


def test_a_truncated_frame_does_not_swallow_the_next_datagram() -> None:
    t = UdpTransport(listen=("127.0.0.1", 0))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        mav = mavlink.MAVLink(None, 1, 1)
        good = mav.attitude_encode(5, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav)
        dest = ("127.0.0.1", t.local_address[1])
        s.sendto(good[:10], dest)  # a frame cut short: the parser waits for more bytes
        s.sendto(good, dest)
        first = t.receive(1.0)
        second = t.receive(1.0)
        assert first is not None and first.messages == () and first.bad_bytes == 10
        assert second is not None and [m.get_type() for m in second.messages] == ["ATTITUDE"]
        assert second.messages[0].time_boot_ms == 5
        assert second.address == ("127.0.0.1", s.getsockname()[1])
    finally:
        s.close()
        t.close()


def test_several_frames_in_one_datagram_all_come_out_in_order() -> None:
    t = UdpTransport(listen=("127.0.0.1", 0))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        mav = mavlink.MAVLink(None, 1, 1)
        buf = b"".join(mav.attitude_encode(i, 0, 0, 0, 0, 0, 0).pack(mav) for i in range(5))
        s.sendto(buf, ("127.0.0.1", t.local_address[1]))
        rx = t.receive(1.0)
        assert rx is not None and [m.time_boot_ms for m in rx.messages] == [0, 1, 2, 3, 4]
        assert rx.recv_mono_ns > 0 and rx.bad_bytes == 0
        assert t.receive(0.0) is None
    finally:
        s.close()
        t.close()


@settings(max_examples=200, deadline=None)
@given(
    t=st.integers(0, 2**64 - 1),
    vals=st.lists(st.floats(width=32, allow_nan=True, allow_infinity=True), min_size=6, max_size=6),
    zeros=st.booleans(),
    seq=st.integers(0, 255),
)
def test_fast_highres_imu_decode_agrees_with_pymavlink(
    t: int, vals: list[float], zeros: bool, seq: int
) -> None:
    mav = mavlink.MAVLink(None, 1, 1)
    mav.seq = seq
    if zeros:  # MAVLink 2 drops trailing zero bytes: the fast path pads them back
        vals = [*vals[:2], 0.0, 0.0, 0.0, 0.0]
    buf = mav.highres_imu_encode(t, *vals[:3], *vals[3:], 0, 0, 0, 0, 0, 0, 0, 0).pack(mav)
    read = peek_datagram(buf, (1, 1))
    assert read is not None and read.before == () and read.done == 1
    fast = read.imu
    (ref,) = mavlink.MAVLink(None, 1, 191).parse_buffer(buf) or []
    assert fast is not None
    got = (fast.time_us, *fast.accel_m_s2, *fast.rate_rad_s)
    want = (ref.time_usec, ref.xacc, ref.yacc, ref.zacc, ref.xgyro, ref.ygyro, ref.zgyro)
    assert [repr(x) for x in got] == [repr(x) for x in want]  # bit for bit, NaN included
    assert read.seq == ref.get_seq() == seq


def test_fast_path_declines_what_it_is_not_sure_about() -> None:
    mav = mavlink.MAVLink(None, 1, 1)
    imu = mav.highres_imu_encode(5, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    buf = imu.pack(mav)
    assert peek_datagram(buf, (1, 1)) is not None
    assert peek_datagram(buf, (2, 1)) is None  # another system
    assert peek_datagram(buf, (1, 2)) is None  # another component
    bad = bytearray(buf)
    bad[12] ^= 0x40
    assert peek_datagram(bytes(bad), (1, 1)) is None  # CRC no longer matches
    assert peek_datagram(buf + buf, (1, 1)) is None  # two frames: left to pymavlink
    assert peek_datagram(buf[:-1], (1, 1)) is None  # truncated
    att = mav.attitude_encode(5, 0, 0, 0, 0, 0, 0).pack(mav)
    assert peek_datagram(att, (1, 1)) is None  # another message
    v1 = mavlink.MAVLink(None, 1, 1)
    assert peek_datagram(imu.pack(v1, force_mavlink1=True), (1, 1)) is None  # MAVLink 1


#: mostly values the checks accept, sometimes any float32 (NaN, Inf, out of range)
f32 = st.floats(-1.5, 1.5, width=32) | st.floats(width=32, allow_nan=True, allow_infinity=True)


@settings(max_examples=300, deadline=None)
@given(
    t_us=st.integers(0, 2**40),
    att=st.lists(f32, min_size=6, max_size=6),
    pos=st.lists(f32, min_size=6, max_size=6),
    rpm=st.lists(st.integers(0, 65535), min_size=4, max_size=4),
    trailing=st.booleans(),
)
def test_fast_datagram_reads_the_frames_before_the_imu_as_pymavlink_and_the_checks_do(
    t_us: int, att: list[float], pos: list[float], rpm: list[int], trailing: bool
) -> None:
    """ESC telemetry, position and attitude bundled before a HIGHRES_IMU (one instant, in the SITL's order):
    the fast reading gives the samples the full parse and the sensor checks give, bit for bit,
    the ESC stamped with the HIGHRES_IMU's time; a value the checks reject leaves the datagram to pymavlink.
    Frames after the HIGHRES_IMU (a HEARTBEAT) are not read."""
    mav = mavlink.MAVLink(None, 1, 1)
    msgs = [
        mav.esc_telemetry_1_to_4_encode([0] * 4, [0] * 4, [0] * 4, [0] * 4, rpm, [0] * 4),
        mav.local_position_ned_encode(t_us // 1000, *pos),
        mav.attitude_encode(t_us // 1000, *att),
        mav.highres_imu_encode(t_us, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0, 0, 0, 0, 0, 0, 0, 0),
    ]
    if trailing:
        msgs.append(mav.heartbeat_encode(2, 12, 0, 0, 3))
    buf = b"".join(m.pack(mav) for m in msgs)
    parsed = mavlink.MAVLink(None, 1, 191).parse_buffer(buf) or []
    assert len(parsed) == len(msgs)
    want = [sense(m, t_us) for m in parsed[:3]]
    fast = peek_datagram(buf, (1, 1))
    if any(w is None or isinstance(w.sample, Reject) for w in want):
        assert fast is None
        return
    assert fast is not None and fast.done == 4
    assert fast.before == tuple(want)
    imu = parsed[3]
    assert (fast.imu.time_us, fast.imu.rate_rad_s) == (t_us, (imu.xgyro, imu.ygyro, imu.zgyro))


def test_fast_datagram_leaves_to_pymavlink_what_may_change_the_answer() -> None:
    mav = mavlink.MAVLink(None, 1, 1)
    other = mavlink.MAVLink(None, 7, 1)
    att = mav.attitude_encode(5, 0.1, 0, 0, 0, 0, 0).pack(mav)
    imu = mav.highres_imu_encode(5000, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav)
    hb = mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav)
    assert peek_datagram(att + imu, (1, 1)) is not None
    assert peek_datagram(imu + hb, (1, 1)) is not None  # after the sample: handled after the answer
    assert peek_datagram(hb + imu, (1, 1)) is None  # a HEARTBEAT first may end offboard
    assert peek_datagram(other.attitude_encode(5, 0, 0, 0, 0, 0, 0).pack(other) + imu, (1, 1)) is None
    bad = bytearray(att)
    bad[14] ^= 0x01
    assert peek_datagram(bytes(bad) + imu, (1, 1)) is None  # the attitude's CRC fails
    assert peek_datagram(imu + imu, (1, 1)) is None  # two samples: both are answered in order
    assert peek_datagram(att + imu + b"\x00", (1, 1)) is None  # bytes that are not a frame
    nan = mav.attitude_encode(5, math.nan, 0, 0, 0, 0, 0).pack(mav)
    assert peek_datagram(nan + imu, (1, 1)) is None  # rejected: counted and logged by the full parse
    assert peek_datagram(att + imu, (1, 2)) is None  # another component's sample
    assert may_hold_imu(att + imu) and may_hold_imu(b"junk") and not may_hold_imu(att + hb)


def test_a_spinning_wait_reads_a_datagram_and_times_out_like_a_sleeping_one() -> None:
    t = UdpTransport(listen=("127.0.0.1", 0))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav = mavlink.MAVLink(None, 1, 1)
    buf = mav.attitude_encode(5, 0, 0, 0, 0, 0, 0).pack(mav)
    try:
        dest = ("127.0.0.1", t.local_address[1])
        for spin_s in (0.5, 0.001):  # the datagram comes while spinning / after the spin, while asleep
            timer = threading.Timer(0.02, s.sendto, (buf, dest))
            timer.start()
            raw = t.receive_raw(5.0, spin_s)
            timer.join()
            assert raw is not None and raw.data == buf
        t0 = time.monotonic()
        assert t.receive_raw(0.05, 0.01) is None
        assert time.monotonic() - t0 >= 0.05
    finally:
        s.close()
        t.close()
