"""Setpoint encoding (real pymavlink pack/parse round trips; the framed payload byte for byte as pymavlink's),
setpoint checks, sensor plausibility checks."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from asd_mav.errors import AsdMavError
from asd_mav.link import (
    Reject,
    Setpoint,
    SetpointKind,
    UnsafeSetpointError,
    decode_sensor,
    decode_setpoint,
    encode_setpoint,
)
from asd_mav.link.fastpath import pack_frame
from asd_mav.link.sensors import AttitudeMeasurement, ImuSample, RotorMeasurement
from asd_mav.link.setpoints import setpoint_payload
from asd_mav.link.timesync import timesync_request_payload
from asd_mav.link.transport import UdpTransport, parse_host_port
from asd_mav.mav import mavlink

RATE_MAX = (3.0, 3.0, 2.0)
unit = st.floats(-1.0, 1.0, allow_nan=False, width=32)


def roundtrip(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    sender = mavlink.MAVLink(None, 1, 191)
    parser = mavlink.MAVLink(None, 1, 1)
    (out,) = parser.parse_buffer(msg.pack(sender))
    return out


@settings(max_examples=100, deadline=None)
@given(
    t=st.integers(0, 2**63 - 1),
    axes=st.tuples(unit, unit, unit),
    thrust=st.floats(0.0, 1.0, allow_nan=False, width=32),
)
def test_actuator_setpoint_round_trips_exactly_through_the_wire(
    t: int, axes: tuple[float, float, float], thrust: float
) -> None:
    sp = Setpoint(SetpointKind.ACTUATOR, t, axes, thrust)
    msg = roundtrip(encode_setpoint(mavlink.MAVLink(None, 1, 191), sp, (1, 1), RATE_MAX))
    assert msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET"
    assert (msg.group_mlx, msg.target_system, msg.target_component) == (0, 1, 1)
    assert msg.controls[4:] == [0.0, 0.0, 0.0, 0.0]
    assert decode_setpoint(msg) == sp  # float32 inputs survive float32 fields exactly


@settings(max_examples=100, deadline=None)
@given(
    t_ms=st.integers(0, 2**32 - 1),
    axes=st.tuples(st.floats(-3, 3, width=32), st.floats(-3, 3, width=32), st.floats(-2, 2, width=32)),
    thrust=st.floats(0.0, 1.0, allow_nan=False, width=32),
)
def test_rates_setpoint_round_trips_with_the_ms_stamp(
    t_ms: int, axes: tuple[float, float, float], thrust: float
) -> None:
    sp = Setpoint(SetpointKind.RATES, t_ms * 1000 + 999, axes, thrust)  # µs below the ms are dropped
    msg = roundtrip(encode_setpoint(mavlink.MAVLink(None, 1, 191), sp, (1, 1), RATE_MAX))
    assert msg.time_boot_ms == t_ms
    assert msg.type_mask == 128 and list(msg.q) == [1.0, 0.0, 0.0, 0.0]
    back = decode_setpoint(msg)
    assert back.axes == axes and back.thrust_norm == thrust and back.time_usec == t_ms * 1000


@pytest.mark.parametrize(
    ("kind", "axes", "thrust", "problem"),
    [
        (SetpointKind.ACTUATOR, (math.nan, 0.0, 0.0), 0.3, "actuator roll nan outside [-1, 1]"),
        (SetpointKind.ACTUATOR, (0.0, 1.0001, 0.0), 0.3, "actuator pitch 1.0001 outside [-1, 1]"),
        (SetpointKind.ACTUATOR, (0.0, 0.0, 0.0), math.inf, "thrust_norm inf outside [0, 1]"),
        (SetpointKind.ACTUATOR, (0.0, 0.0, 0.0), -0.01, "thrust_norm -0.01 outside [0, 1]"),
        (SetpointKind.RATES, (0.0, 0.0, 2.5), 0.3, "rates yaw 2.5 outside [-2, 2]"),
        (SetpointKind.RATES, (0.0, -math.inf, 0.0), 0.3, "rates pitch -inf outside [-3, 3]"),
    ],
)
def test_a_bad_setpoint_is_refused_before_encoding(
    kind: SetpointKind, axes: tuple[float, float, float], thrust: float, problem: str
) -> None:
    with pytest.raises(UnsafeSetpointError) as info:
        encode_setpoint(mavlink.MAVLink(None, 1, 191), Setpoint(kind, 1000, axes, thrust), (1, 1), RATE_MAX)
    assert str(info.value) == problem


M = mavlink.MAVLink(None, 1, 1)


@pytest.mark.parametrize(
    ("msg", "expected"),
    [
        (
            M.highres_imu_encode(5, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0, 0, 0, 0, 0, 0, 0, 0),
            ImuSample(5, (0.01, 0.02, 0.03), (0.1, 0.2, -9.8)),
        ),
        (M.highres_imu_encode(5, 0, 0, -9.8, math.nan, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0), Reject.NON_FINITE),
        (M.highres_imu_encode(5, 0, 0, -9.8, 0, 0, 40.0, 0, 0, 0, 0, 0, 0, 0, 0), Reject.OUT_OF_RANGE),
        (M.highres_imu_encode(5, 0, 0, math.inf, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0), Reject.NON_FINITE),
        (M.highres_imu_encode(5, 200.0, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0), Reject.OUT_OF_RANGE),
        (
            M.attitude_encode(7, 0.1, -0.2, 3.0, 0, 0, 0),
            AttitudeMeasurement(7000, (0.1, -0.2, 3.0), (0, 0, 0)),
        ),
        (M.attitude_encode(7, 0.1, 2.0, 0.0, 0, 0, 0), Reject.OUT_OF_RANGE),  # pitch beyond ±90°
        (M.attitude_encode(7, math.nan, 0.0, 0.0, 0, 0, 0), Reject.NON_FINITE),
        (M.local_position_ned_encode(7, 0, 0, -1e6, 0, 0, 0), Reject.OUT_OF_RANGE),
        (M.esc_telemetry_1_to_4_encode([0] * 4, [0] * 4, [0] * 4, [0] * 4, [4775] * 4, [0] * 4), None),
        (
            M.esc_telemetry_1_to_4_encode([0] * 4, [0] * 4, [0] * 4, [0] * 4, [65000] * 4, [0] * 4),
            Reject.OUT_OF_RANGE,
        ),
    ],
)
def test_sensor_values_are_checked(msg: mavlink.MAVLink_message, expected: object) -> None:
    got = decode_sensor(roundtrip(msg))
    if expected is None:  # rotor speed: rpm → rad/s
        assert isinstance(got, RotorMeasurement)
        assert got.mean_rotor_speed_rad_s == pytest.approx(4775 * 2 * math.pi / 60, rel=1e-12)
    elif isinstance(expected, ImuSample | AttitudeMeasurement):
        assert type(got) is type(expected)
        for f in dataclasses.fields(expected):
            assert getattr(got, f.name) == pytest.approx(getattr(expected, f.name), rel=1e-6, abs=1e-7)
    else:
        assert got is expected


def test_ports_are_checked() -> None:
    assert parse_host_port("14550", "0.0.0.0") == ("0.0.0.0", 14550)
    assert parse_host_port("127.0.0.1:14551", "0.0.0.0") == ("127.0.0.1", 14551)
    with pytest.raises(AsdMavError, match="bad UDP port 'x'"):
        parse_host_port("host:x", "0.0.0.0")


@settings(max_examples=300, deadline=None)
@given(
    kind=st.sampled_from(list(SetpointKind)),
    t=st.integers(0, 2**32 * 1000 - 1),
    axes=st.tuples(unit, unit, unit),
    thrust=st.floats(0.0, 1.0, allow_nan=False),
    target=st.tuples(st.integers(0, 255), st.integers(0, 255)),
    source=st.tuples(st.integers(1, 255), st.integers(0, 255)),
    seq=st.integers(0, 255),
)
def test_a_setpoint_framed_from_its_payload_is_the_frame_pymavlink_packs(
    kind: SetpointKind,
    t: int,
    axes: tuple[float, float, float],
    thrust: float,
    target: tuple[int, int],
    source: tuple[int, int],
    seq: int,
) -> None:
    """Byte for byte, with any source, sequence and target (a target component 0 ends the payload in zero
    bytes, which MAVLink 2 cuts) and unrounded doubles (float32 rounding as pymavlink's)."""
    sp = Setpoint(kind, t, axes, thrust)
    mav = mavlink.MAVLink(None, *source)
    mav.seq = seq
    want = encode_setpoint(mav, sp, target, RATE_MAX).pack(mav)
    got = pack_frame(seq, *source, *setpoint_payload(sp, target, RATE_MAX))
    assert got == want


def test_a_bad_setpoint_is_refused_before_its_payload_is_packed() -> None:
    with pytest.raises(UnsafeSetpointError, match=r"actuator roll nan outside \[-1, 1\]"):
        setpoint_payload(Setpoint(SetpointKind.ACTUATOR, 1000, (math.nan, 0.0, 0.0), 0.3), (1, 1), RATE_MAX)


def test_send_payload_sends_what_send_would_and_keeps_the_sequence() -> None:
    """Over real UDP: the framed setpoint and pymavlink's, alternating, parse to the same message with the
    sequence counting up across both; a signed link refuses the shortcut."""
    rx = UdpTransport(listen=("127.0.0.1", 0))
    tx = UdpTransport(connect=rx.local_address, source_system=255, source_component=190)
    try:
        sp = Setpoint(SetpointKind.ACTUATOR, 123_456, (0.25, -0.5, 0.125), 0.5)
        sent = [
            tx.send_payload(*setpoint_payload(sp, (1, 1), RATE_MAX)),
            tx.send(encode_setpoint(mavlink.MAVLink(None, 255, 190), sp, (1, 1), RATE_MAX)),
            tx.send_payload(*setpoint_payload(sp, (1, 1), RATE_MAX)),
        ]
        got = []
        for _ in sent:
            raw = rx.receive_raw(2.0)
            assert raw is not None
            got.append(raw.data)
        assert got == sent
        msgs = [m for d in got for m in mavlink.MAVLink(None, 1, 1).parse_buffer(d) or []]
        assert [m.get_seq() for m in msgs] == [0, 1, 2]
        assert all(decode_setpoint(m) == sp for m in msgs)
        tx.signed = True  # (what enable_signing sets)
        with pytest.raises(AsdMavError, match="cannot sign"):
            tx.send_payload(*setpoint_payload(sp, (1, 1), RATE_MAX))
    finally:
        tx.close()
        rx.close()


@settings(max_examples=200, deadline=None)
@given(
    ts1=st.integers(1, 2**63 - 1),
    source=st.tuples(st.integers(1, 255), st.integers(0, 255)),
    seq=st.integers(0, 255),
)
def test_a_timesync_request_framed_from_its_payload_is_the_frame_pymavlink_packs(
    ts1: int, source: tuple[int, int], seq: int
) -> None:
    """Byte for byte (``tc1 = 0`` leads the payload; ``ts1`` of any size, its high zero bytes cut)."""
    mav = mavlink.MAVLink(None, *source)
    mav.seq = seq
    want = mav.timesync_encode(0, ts1).pack(mav)
    assert pack_frame(seq, *source, *timesync_request_payload(ts1)) == want
