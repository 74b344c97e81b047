"""A received datagram logged from its bytes (``log_mavlink_datagram``, decoded where the log writes), or its
parsed messages logged together from their frames' bytes (``log_mavlink_messages``), gives the same MCAP
messages as its parsed messages logged one by one (``log_mavlink``): topics, log and publish times, fields,
source ids, verdicts, wall clock. So does a loop iteration's traffic in and out logged as one work item
(``log_mavlink_datagrams``). Inline, with a writer thread and with a writer process."""

from __future__ import annotations

import json
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from asd_mav.mav import mavlink
from asd_mav.mcaplog import SessionLog
from asd_mav.mcaplog.mavlink import (
    _frames_messages,
    datagram_records,
    log_mavlink,
    log_mavlink_datagram,
    log_mavlink_datagrams,
    log_mavlink_messages,
    message_payload,
    message_time_ns,
    payload_of_values,
    set_verdict,
)
from asd_mav.timebase import ManualClock

pytestmark = pytest.mark.timeout(120)

VERDICTS = ("accepted", "accepted", "out_of_range", "conflated")


def _datagram(k: int) -> bytes:
    """One instant's bundle as the SITL sends it: ESC telemetry, position, attitude, HIGHRES_IMU last."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.seq = k % 256
    t_ms = 1000 + 2 * k
    msgs = [
        mav.esc_telemetry_1_to_4_encode(
            [0] * 4, [0] * 4, [0] * 4, [0] * 4, [4700 + k, 4701, 4702, 4703], [0] * 4
        ),
        mav.local_position_ned_encode(t_ms, 0.1, -0.2, -1.5 - 0.001 * k, 0.0, 0.01, -0.02),
        mav.attitude_encode(t_ms, 0.01 * k, -0.02, 1.5, 0.1, 0.2, 0.3),
        mav.highres_imu_encode(t_ms * 1000, 0.1, 0.2, -9.8, 0.01 * k, 0.02, -0.03, 0, 0, 0, 0, 0, 0, 0, 0, 0),
    ]
    return b"".join(m.pack(mav) for m in msgs)


def _messages(path: Path) -> list[tuple[str, int, int, bytes]]:
    with open(path, "rb") as f:
        return [
            (ch.topic, m.log_time, m.publish_time, m.data)
            for _s, ch, m in make_reader(f).iter_messages(log_time_order=False)
        ]


def _log(path: Path, mode: str, how: str) -> None:
    """Log 50 datagrams ``how``: "bytes" (their bytes), "parsed" (their parsed messages, logged together
    from the frames' own bytes) or "each" (each parsed message on its own)."""
    clock = ManualClock()
    kw: dict[str, Any] = {"background": mode == "thread", "process": mode == "process"}
    log = SessionLog(path, metadata={}, clock=clock, **kw)
    vehicle_us = [0]
    log.use_vehicle_clock(lambda: vehicle_us[0], unit_ns=1000)
    parser = mavlink.MAVLink(None)
    for k in range(50):
        data = _datagram(k)
        vehicle_us[0] = (1000 + 2 * k) * 1000
        wall = 1_700_000_000_000_000_000 + k * 2_000_000
        if how == "bytes":
            log_mavlink_datagram(log, "in", data, VERDICTS, wall)
            continue
        msgs = tuple(parser.parse_buffer(data) or ())
        for msg, verdict in zip(msgs, VERDICTS, strict=True):
            set_verdict(msg, verdict)
        if how == "parsed":
            log_mavlink_messages(log, "in", msgs, wall)
        else:
            for msg in msgs:
                log_mavlink(log, "in", msg, wall_ns=wall)
        log.hand_over()
    log.close()


@pytest.mark.parametrize("mode", ["inline", "thread", "process"])
def test_a_datagram_logged_from_its_bytes_equals_its_messages_logged_one_by_one(
    tmp_path: Path, mode: str
) -> None:
    _log(tmp_path / "objects.mcap", mode, "each")
    _log(tmp_path / "bytes.mcap", mode, "bytes")
    _log(tmp_path / "parsed.mcap", mode, "parsed")
    want = _messages(tmp_path / "objects.mcap")
    got = _messages(tmp_path / "bytes.mcap")
    assert _messages(tmp_path / "parsed.mcap") == want
    assert len(want) == 200
    assert {t for t, *_ in want} == {
        "/mavlink/in/ESC_TELEMETRY_1_TO_4",
        "/mavlink/in/LOCAL_POSITION_NED",
        "/mavlink/in/ATTITUDE",
        "/mavlink/in/HIGHRES_IMU",
    }
    assert got == want
    assert b'"_verdict":"conflated"' in got[3][3] and b'"_verdict":"out_of_range"' in got[2][3]


def _log_iterations(path: Path, mode: str, batched: bool) -> None:
    """Log 40 loop iterations' traffic: a received datagram, the setpoint sent 0.3 ms later and, every
    fourth, a second one received; ``batched``: each iteration's datagrams as one work item, else one call
    a datagram."""
    kw: dict[str, Any] = {"background": mode == "thread", "process": mode == "process"}
    log = SessionLog(path, metadata={}, clock=ManualClock(), **kw)
    vehicle_us = [0]
    log.use_vehicle_clock(lambda: vehicle_us[0], unit_ns=1000)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    for k in range(40):
        vehicle_us[0] = (1000 + 2 * k) * 1000
        wall = 1_700_000_000_000_000_000 + k * 2_000_000
        out = mav.set_actuator_control_target_encode(1000 + k, 0, 1, 1, [0.01 * k, 0, 0, 0.5, 0, 0, 0, 0])
        grams: list[tuple[Any, bytes, tuple[str | None, ...], int]] = [("in", _datagram(k), VERDICTS, wall)]
        if k % 4 == 0:
            grams.append(("in", b"".join(_frames(_datagram(k + 100))[2:]), VERDICTS[2:], wall + 100_000))
        grams.append(("out", out.pack(mav), (None,), wall + 300_000))
        if batched:
            log_mavlink_datagrams(log, tuple(grams))
        else:
            for gram in grams:
                log_mavlink_datagram(log, *gram)
        log.hand_over()
    log.close()


@pytest.mark.parametrize("mode", ["inline", "thread", "process"])
def test_an_iterations_datagrams_logged_as_one_item_keep_their_order_and_each_its_wall_time(
    tmp_path: Path, mode: str
) -> None:
    _log_iterations(tmp_path / "each.mcap", mode, batched=False)
    _log_iterations(tmp_path / "batched.mcap", mode, batched=True)
    want, got = _messages(tmp_path / "each.mcap"), _messages(tmp_path / "batched.mcap")
    assert len(want) == 40 * 5 + 10 * 2
    assert got == want
    walls = [json.loads(m[3])["_wall_ns"] for m in got if m[0] == "/mavlink/out/SET_ACTUATOR_CONTROL_TARGET"]
    assert walls == [1_700_000_000_000_000_000 + k * 2_000_000 + 300_000 for k in range(40)]


def test_a_datagram_with_a_verdict_count_that_does_not_match_its_frames_is_refused() -> None:
    with pytest.raises(ValueError, match="4 messages logged with 3 verdicts"):
        datagram_records(("in", _datagram(0), VERDICTS[:3]))


@pytest.mark.parametrize("signed", [False, True])
def test_a_sent_frame_is_logged_as_the_wire_carries_it(tmp_path: Path, signed: bool) -> None:
    """What the companion sends is logged from the bytes it sent: the message as the autopilot decodes it
    (floats rounded to the wire's float32), signed frames too (the log does not check signatures)."""
    mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=191)
    if signed:
        mav.signing.secret_key = bytes(range(32))
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 1
        mav.signing.timestamp = 123_456_789
    receiver = mavlink.MAVLink(None)
    paths = {}
    sent = []
    for from_bytes in (False, True):
        paths[from_bytes] = tmp_path / f"out-{from_bytes}.mcap"
        log = SessionLog(paths[from_bytes], metadata={}, clock=ManualClock(), process=from_bytes)
        log.use_vehicle_clock(lambda: 5_000_000, unit_ns=1000)
        for k in range(20):
            controls = [0.01 * k, -0.02, 0.0, 0.5, 0, 0, 0, 0]
            msg = mav.set_actuator_control_target_encode(1000 + k, 0, 1, 1, controls)
            data = msg.pack(mav)
            assert bool(data[2] & mavlink.MAVLINK_IFLAG_SIGNED) is signed
            wall = 1_700_000_000_000_000_000 + k
            if from_bytes:
                log_mavlink_datagram(log, "out", data, (None,), wall)
                sent.append(controls)
            else:
                (decoded,) = receiver.parse_buffer(data) or ()
                log_mavlink(log, "out", decoded, wall_ns=wall)
            log.hand_over()
        log.close()
    want, got = _messages(paths[False]), _messages(paths[True])
    assert len(want) == 20 and {t for t, *_ in want} == {"/mavlink/out/SET_ACTUATOR_CONTROL_TARGET"}
    assert got == want and b"_verdict" not in got[0][3]
    logged = [json.loads(m[3])["controls"] for m in got]
    np.testing.assert_allclose(logged, sent, rtol=1e-7, atol=1e-9)  # float32 of what was sent


def test_datagrams_decoded_in_two_threads_at_once_each_keep_their_own_messages() -> None:
    """Flights in threads of one process log inline, each from its own loop thread: the decoding must not
    mix their datagrams (the GIL switched as often as it can)."""
    four, three = _datagram(1), b"".join(_frames(_datagram(2))[1:])
    errors: list[str] = []

    def decode(data: bytes, n: int) -> None:
        for _ in range(1500):
            got = datagram_records(("in", data, VERDICTS[:n]))
            if [t for t, _p, _pub in got] != [
                t for t, _p, _pub in datagram_records(("in", data, VERDICTS[:n]))
            ]:
                errors.append("differs")
            if len(got) != n:
                errors.append(f"{len(got)} of {n}")

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        threads = [threading.Thread(target=decode, args=a) for a in ((four, 4), (three, 3))]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(old)
    assert not errors, errors[:5]


def _frames(data: bytes) -> list[bytes]:
    """The frames of a datagram of unsigned MAVLink 2 frames."""
    out, i = [], 0
    while i < len(data):
        end = i + 12 + data[i + 1]
        out.append(data[i:end])
        i = end
    return out


def _pymavlink_records(direction: str, data: bytes, verdicts: tuple[str | None, ...]) -> list[Any]:
    """What logging a datagram gives through pymavlink's own parser (the reference)."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    msgs = [m for m in parser.parse_buffer(data) or () if not isinstance(m, mavlink.MAVLink_bad_data)]
    assert len(msgs) == len(verdicts)
    out = []
    for m, v in zip(msgs, verdicts, strict=True):
        if v is not None:
            set_verdict(m, v)
        out.append((f"/mavlink/{direction}/{m.get_type()}", message_payload(m), message_time_ns(m)))
    return out


def _frame(msg_id: int, payload: bytes, seq: int, crc_extra: int, incompat: int = 0) -> bytes:
    """One MAVLink 2 frame of ``payload`` (its trailing zeros cut, as MAVLink 2 sends it)."""
    body = payload.rstrip(b"\0") or payload[:1]
    head = bytes([0xFD, len(body), incompat, 0, seq, 7, 9, msg_id & 0xFF, msg_id >> 8 & 0xFF, msg_id >> 16])
    crc = mavlink.x25crc(head[1:] + body + bytes([crc_extra])).crc
    return head + body + bytes([crc & 0xFF, crc >> 8])


def test_every_dialect_message_logged_from_its_bytes_as_pymavlink_decodes_it() -> None:
    """Each message of the dialect, random field bytes (NULs inside strings, truncated trailing zeros), one
    to three frames a datagram, decoded by the log itself: the records equal, payload and publish time,
    those pymavlink's parser gives."""
    rng = np.random.default_rng(17)
    n = 0
    for msg_id, cls in sorted(mavlink.mavlink_map.items()):
        for trial in range(4):
            size = cls.unpacker.size
            raw = rng.integers(0, 256, size, dtype=np.uint8) * (rng.random(size) < 0.7)
            frame = _frame(msg_id, raw.astype(np.uint8).tobytes(), trial, cls.crc_extra)
            k = 1 + trial % 3
            verdicts = tuple(("accepted", None, "conflated")[(trial + i) % 3] for i in range(k))
            want = _pymavlink_records("in", frame * k, verdicts)
            assert _frames_messages(frame * k) is not None  # (not left to pymavlink)
            got = datagram_records(("in", frame * k, verdicts))
            assert json.dumps(got, default=repr) == json.dumps(want, default=repr), cls.msgname
            n += 1
    assert n == 4 * len(mavlink.mavlink_map) > 1000


def test_a_frame_the_log_does_not_decode_itself_is_left_to_pymavlink() -> None:
    """A signed frame, a MAVLink 1 frame, or an unknown id beside a known one: logged as pymavlink decodes
    them; a bad CRC drops the frame as pymavlink does, so its verdict count no longer matches."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    att = mav.attitude_encode(1000, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(mav)
    mav1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav1.WIRE_PROTOCOL_VERSION = "1.0"
    v1 = mav1.heartbeat_encode(2, 12, 0, 0, 4).pack(mav1, force_mavlink1=True)
    signer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    signed = signer.attitude_encode(2000, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(signer)
    for data, k in ((v1 + att, 2), (att + signed, 2), (att + _frame(0xFFFFFE, b"\x01", 0, 0), 2)):
        assert _frames_messages(data) is None
        verdicts = ("accepted",) * k
        assert datagram_records(("in", data, verdicts)) == _pymavlink_records("in", data, verdicts)
    bad = att[:-1] + bytes([att[-1] ^ 0xFF])
    with pytest.raises(ValueError, match="1 messages logged with 2 verdicts"):
        datagram_records(("in", att + bad, ("accepted", "accepted")))


@pytest.mark.parametrize("mode", ["inline", "thread", "process"])
def test_a_record_that_cannot_be_built_is_left_out_with_an_event_and_the_log_goes_on(
    tmp_path: Path, mode: str
) -> None:
    """A datagram whose verdicts do not match its frames, in a batch between two good ones, and a message
    whose class cannot be found: each is left out with an ``/events`` record that says so; every other record
    of the batch and of the rest of the log is written, and the log never stops."""
    path = tmp_path / "log.mcap"
    kw: dict[str, Any] = {"background": mode == "thread", "process": mode == "process"}
    log = SessionLog(path, metadata={}, clock=ManualClock(), **kw)
    wall = 1_700_000_000_000_000_000
    for k in range(6):
        grams: list[Any] = [("in", _datagram(k), VERDICTS, wall + k)]
        if k == 3:
            grams = [
                grams[0],
                ("in", _datagram(50), VERDICTS[:3], wall),
                ("in", _datagram(51), VERDICTS, wall),
            ]
        log_mavlink_datagrams(log, tuple(grams))
        log.hand_over()
    log.write_built("/mavlink/in/NOSUCH", payload_of_values, ("nosuch_module:Nosuch", (), 1, 1, None))
    log_mavlink_datagrams(log, (("in", _datagram(9), VERDICTS, wall),))
    log.close()
    assert log.error is None
    msgs = _messages(path)
    events = [json.loads(d) for t, _l, _p, d in msgs if t == "/events"]
    kinds = [e["kind"] for e in events]
    assert kinds.count("log_datagram_error") == 1 and "4 messages logged with 3 verdicts" in events[0]["text"]
    assert kinds.count("log_build_error") == 1
    assert any("payload_of_values" in e["text"] for e in events if e["kind"] == "log_build_error")
    assert sum(t.startswith("/mavlink/in/") for t, *_ in msgs) == 4 * (6 + 1 + 1)
