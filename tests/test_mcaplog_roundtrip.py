"""SessionLog -> MCAP -> readers: every channel kind round-trips, CRCs validate, schemas suit Foxglove."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import NonSeekingReader, make_reader

from asd_mav.mav import mavlink, message_to_dict
from asd_mav.mcaplog import SessionLog
from asd_mav.mcaplog.mavlink import log_mavlink
from asd_mav.mcaplog.reader import decode_json_batch, load_topics
from asd_mav.timebase import ManualClock

WALL0 = 1_700_000_000_000_000_000


def _controller(k: int) -> dict[str, Any]:
    return {
        "t_ns": k * 2_000_000,
        "dt_s": 0.002,
        "mode": "offboard",
        "angle_error_rad": [0.01 * k, -0.02, 0.003],
        "rate_rad_s": [0.1, 0.2 * k, 0.3],
        "y": [1.0, 2.0, 3.0],
        "d_l": [0.5, -0.5, 0.25],
        "u": [0.1 * k, 0.2, 0.3],
        "u_sat": [0.1, 0.2, 0.3],
        "saturated": [k % 2 == 0, False, True],
        "omega0_rad_s": 500.0,
        "rotor_speed_rad_s": 499.5,
        "torque_cmd_nm": [0.1, 0.2, 0.03],
        "thrust_norm": 0.343,
        "latency_us": 100.0 + k,
        "deadline_miss": k == 3,
    }


def _truth(k: int) -> dict[str, Any]:
    return {
        "t_ns": k * 1_000_000,
        "quat_wxyz": [1.0, 0.0, 0.0, 0.0],
        "euler_rad": [0.001 * k, 0.0, 0.0],
        "rate_rad_s": [0.0, 0.0, 0.01 * k],
        "pos_ned_m": [0.0, 0.0, -1.0],
        "vel_ned_m_s": [0.0, 0.0, 0.0],
        "rotor_speed_rad_s": [500.0, 501.0, 502.0, 503.0],
        "rotor_angle_rad": [0.1, 0.2, 0.3, 0.4],
        "harmonic_torque_nm": [0.0, 0.0, 0.0],
        "disturbance_torque_nm": [0.0, 0.0, 0.0],
        "payload_kg": 0.145,
        "armed": True,
        "mode": "OFFBOARD",
    }


def _mav_messages(k: int) -> list[tuple[str, mavlink.MAVLink_message]]:
    t_us = 1_000_000 + k * 2000
    return [
        ("in", mavlink.MAVLink_attitude_message(t_us // 1000, 0.1, -0.2, 0.3, 0.01, 0.02, -0.03)),
        (
            "in",
            mavlink.MAVLink_highres_imu_message(
                t_us, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.0, 0.0, 0.0, 1013.0, 0.0, 0.0, 21.5, 0x3F, 0
            ),
        ),
        ("in", mavlink.MAVLink_esc_telemetry_1_to_4_message([20] * 4, [1600] * 4, [300] * 4, [0] * 4,
                                                            [4775] * 4, [0] * 4)),
        ("in", mavlink.MAVLink_statustext_message(4, b"low battery", 0, 0)),
        ("out", mavlink.MAVLink_set_actuator_control_target_message(t_us, 0, 1, 1,
                                                                    [0.1, -0.1, 0.0, 0.343, 0, 0, 0, 0])),
        ("out", mavlink.MAVLink_set_attitude_target_message(t_us // 1000, 1, 1, 128, [1, 0, 0, 0],
                                                            0.1, 0.2, 0.3, 0.343)),
    ]  # fmt: skip


N = 40


def _write_all(
    target: str | Path | io.BytesIO, clock: ManualClock, process: bool = False
) -> dict[str, list[dict[str, Any]]]:
    """Write N messages on every channel kind; returns what was written per topic (as JSON would hold it).
    ``process``: by a writer process, handed over once per simulated loop iteration."""
    sent: dict[str, list[dict[str, Any]]] = {}
    meta = {"config": {"airframe": {"mass_kg": 1.4}}, "seed": 1234, "argv": ["asd-mav", "--udp", "14550"]}
    with SessionLog(target, metadata=meta, clock=clock, process=process) as log:
        for k in range(N):
            clock.advance_ns(2_000_000)
            for direction, msg in _mav_messages(k):
                msg.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1))
                log_mavlink(log, direction, msg)  # type: ignore[arg-type]
                d = message_to_dict(msg)
                d.update(_src_system=1, _src_component=1)
                sent.setdefault(f"/mavlink/{direction}/{msg.get_type()}", []).append(d)
            log.write("/controller", _controller(k), publish_time_ns=k * 2_000_000)
            sent.setdefault("/controller", []).append(_controller(k))
            log.write("/sitl/truth", _truth(k), publish_time_ns=k * 1_000_000)
            sent.setdefault("/sitl/truth", []).append(_truth(k))
            if k % 10 == 0:
                log.event("rejected_input", "non-finite torque", publish_time_ns=k, reason="nan", axis=1)
                sent.setdefault("/events", []).append(
                    {
                        "kind": "rejected_input",
                        "text": "non-finite torque",
                        "fields": {"reason": "nan", "axis": 1},
                    }
                )
            log.hand_over()
    return sent


@pytest.fixture(params=["file", "bytesio", "process"])
def written(request: pytest.FixtureRequest, tmp_path: Path) -> tuple[bytes, dict[str, list[dict[str, Any]]]]:
    clock = ManualClock(wall_ns=WALL0)
    if request.param != "bytesio":
        path = tmp_path / "s.mcap"
        sent = _write_all(path, clock, process=request.param == "process")
        return path.read_bytes(), sent
    buf = io.BytesIO()
    sent = _write_all(buf, clock)
    return buf.getvalue(), sent


def _strict_json(data: bytes) -> Any:
    def bad(token: str) -> None:
        raise AssertionError(f"non-JSON token {token} in a message")

    return json.loads(data, parse_constant=bad)


def test_mcap_library_reads_everything_with_crc_validation(written: tuple[bytes, dict[str, Any]]) -> None:
    raw, sent = written
    got: dict[str, list[Any]] = {}
    reader = make_reader(io.BytesIO(raw), validate_crcs=True)
    for schema, channel, message in reader.iter_messages():
        assert channel.message_encoding == "json"
        assert schema is not None and schema.encoding == "jsonschema"
        decoded = _strict_json(message.data)
        assert isinstance(decoded.pop("_wall_ns"), int)  # the wall clock travels as a field
        got.setdefault(channel.topic, []).append(decoded)
    assert got == sent
    summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == sum(len(v) for v in sent.values())
    assert summary.chunk_indexes and all(ci.compression == "zstd" for ci in summary.chunk_indexes)
    # the non-seeking reader validates the data section CRC too
    n = sum(1 for _ in NonSeekingReader(io.BytesIO(raw), validate_crcs=True).iter_messages())
    assert n == summary.statistics.message_count


def test_metadata_record_has_config_versions_argv_seed_and_start(written: tuple[bytes, Any]) -> None:
    raw, _ = written
    data = load_topics(io.BytesIO(raw), [])
    meta = data.session_meta()
    assert meta["config"] == {"airframe": {"mass_kg": 1.4}}
    assert meta["seed"] == 1234
    assert meta["argv"] == ["asd-mav", "--udp", "14550"]
    assert meta["start_wall_ns"] == WALL0
    assert set(meta["versions"]) >= {"asd-mav", "python", "pymavlink", "numpy", "control", "scipy", "mcap"}
    assert "publish_time" in meta["time_convention"]


def test_columnar_reader_round_trips_every_channel(
    written: tuple[bytes, dict[str, list[dict[str, Any]]]],
) -> None:
    raw, sent = written
    data = load_topics(io.BytesIO(raw), validate_crcs=True)
    assert data.complete and data.problem is None
    assert set(data.topics) == set(sent)
    for topic, msgs in sent.items():
        cols = data.topics[topic]
        assert len(cols["t_log_ns"]) == len(msgs)
        for key in msgs[0]:
            expect = [m[key] for m in msgs]
            col = cols[key]
            if isinstance(expect[0], dict):
                assert list(col) == expect, (topic, key)
            elif isinstance(expect[0], str):
                assert col.tolist() == expect, (topic, key)
            else:
                np.testing.assert_array_equal(col, np.asarray(expect), err_msg=f"{topic}.{key}")
    ctrl = data.topics["/controller"]
    assert ctrl["u"].shape == (N, 3) and ctrl["u"].dtype == np.float64
    assert ctrl["saturated"].dtype == np.bool_ and ctrl["t_ns"].dtype == np.int64
    np.testing.assert_array_equal(ctrl["t_pub_ns"], np.arange(N) * 2_000_000)
    # log time: the vehicle clock (here, with none attached, the latest publish time given); wall as a field
    assert (np.diff(ctrl["t_log_ns"]) >= 0).all() and (ctrl["t_log_ns"] >= ctrl["t_pub_ns"]).all()
    np.testing.assert_array_equal(ctrl["_wall_ns"], WALL0 + (np.arange(N) + 1) * 2_000_000)
    att = data.topics["/mavlink/in/ATTITUDE"]
    np.testing.assert_array_equal(att["t_pub_ns"], att["time_boot_ms"] * 1_000_000)  # the message's own time
    imu = data.topics["/mavlink/in/HIGHRES_IMU"]
    np.testing.assert_array_equal(imu["t_pub_ns"], imu["time_usec"] * 1000)
    assert data.topics["/mavlink/in/ESC_TELEMETRY_1_TO_4"]["rpm"].shape == (N, 4)


def test_selected_fields_and_topic_patterns_only(written: tuple[bytes, Any]) -> None:
    raw, _ = written
    data = load_topics(io.BytesIO(raw), {"/controller": ["u", "latency_us"], "/mavlink/out/*": None})
    assert set(data.topics) == {
        "/controller",
        "/mavlink/out/SET_ACTUATOR_CONTROL_TARGET",
        "/mavlink/out/SET_ATTITUDE_TARGET",
    }
    assert set(data.topics["/controller"]) == {"t_log_ns", "t_pub_ns", "u", "latency_us"}
    assert data.channels["/sitl/truth"].message_count == N  # counted even though not decoded


def test_schemas_are_foxglove_jsonschema_objects(written: tuple[bytes, Any]) -> None:
    raw, _ = written
    reader = make_reader(io.BytesIO(raw))
    summary = reader.get_summary()
    assert summary is not None
    by_topic = {c.topic: json.loads(summary.schemas[c.schema_id].data) for c in summary.channels.values()}
    for topic, schema in by_topic.items():
        assert schema["type"] == "object", topic
        assert schema.get("properties"), topic
    ctrl = by_topic["/controller"]["properties"]
    # declared, not inferred: nullable numbers (NaN is logged as null), fixed lengths
    assert ctrl["u"] == {"type": "array", "items": {"type": ["number", "null"]}, "minItems": 3, "maxItems": 3}
    assert ctrl["saturated"]["items"] == {"type": "boolean"}
    assert ctrl["latency_us"] == {"type": ["number", "null"]} and ctrl["t_ns"] == {"type": "integer"}
    assert by_topic["/events"]["properties"]["fields"]["type"] == "object"
    assert by_topic["/mavlink/in/STATUSTEXT"]["properties"]["text"] == {"type": "string"}


def test_non_finite_values_are_logged_as_null(tmp_path: Path) -> None:
    path = tmp_path / "nan.mcap"
    with SessionLog(path, metadata={}, clock=ManualClock()) as log:
        log.write("/controller", {"u": [math.nan, 1.0, math.inf], "latency_us": math.nan}, publish_time_ns=1)
        log.event("warning", "odd value", value=math.nan, where=Path("/x"))
    with open(path, "rb") as f:
        msgs = [_strict_json(m.data) for _, _, m in make_reader(f).iter_messages()]
    assert {k: v for k, v in msgs[0].items() if k != "_wall_ns"} == {
        "u": [None, 1.0, None],
        "latency_us": None,
    }
    assert msgs[1]["fields"] == {"value": None, "where": "/x"}
    cols = load_topics(path).topics["/controller"]
    assert np.isnan(cols["u"][0, 0]) and cols["u"][0, 1] == 1.0 and np.isnan(cols["latency_us"][0])


def test_close_is_safe_twice_and_writes_after_close_are_ignored(tmp_path: Path) -> None:
    log = SessionLog(tmp_path / "c.mcap", metadata={}, clock=ManualClock())
    log.write("/a", {"x": 1})
    log.close()
    log.close()
    log.write("/a", {"x": 2})
    assert log.counts == {"/a": 1}
    assert load_topics(tmp_path / "c.mcap").topics["/a"]["x"].tolist() == [1]


json_value = st.one_of(
    st.integers(-(2**40), 2**40),
    st.floats(allow_nan=True, allow_infinity=False, width=64),
    st.booleans(),
    st.text(max_size=8),
    st.none(),
)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.fixed_dictionaries(
            {
                "a": st.floats(-1e6, 1e6),
                "b": st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3),
                "c": st.integers(0, 2**62),
                "d": st.booleans(),
                "s": st.text(max_size=6),
                "x": json_value,
            }
        ),
        min_size=1,
        max_size=20,
    )
)
def test_fast_batch_decode_equals_json_loads(msgs: list[dict[str, Any]]) -> None:
    from asd_mav.mcaplog.writer import _dumps, _finite_or_none, infer_json_schema

    buf = b",".join(_dumps(_finite_or_none(m)) for m in msgs)
    schema = infer_json_schema(_finite_or_none(msgs[0]), "t")
    cols = decode_json_batch(buf, len(msgs), None, schema)
    ref = json.loads(b"[" + buf + b"]")
    for key in ("a", "c", "d", "s"):
        assert cols[key].tolist() == [m[key] for m in ref], key
    np.testing.assert_array_equal(cols["b"], np.array([m["b"] for m in ref]))
    for got, want in zip(cols["x"].tolist(), [m["x"] for m in ref], strict=True):
        if want is None:
            assert got is None or (isinstance(got, float) and math.isnan(got))
        else:
            assert got == want and isinstance(got, str) == isinstance(want, str)


def test_fast_message_fields_equal_message_to_dict_sent_and_parsed() -> None:
    from asd_mav.mcaplog.mavlink import message_fields

    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink.MAVLink(None)
    msgs = [m for _, m in _mav_messages(3)] + [
        mavlink.MAVLink_heartbeat_message(2, 12, 0, 6 << 16, 4, 3),
        mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1.0, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_local_position_ned_message(1000, 0.1, 0.2, -1.0, 0.0, 0.0, 0.1),
    ]
    for m in msgs:
        buf = m.pack(sender)
        assert message_fields(m) == message_to_dict(m), m.get_type()
        (parsed,) = parser.parse_buffer(buf)
        assert message_fields(parsed) == message_to_dict(parsed), m.get_type()
        assert list(message_fields(parsed)) == list(message_to_dict(parsed))  # same key order


def test_parallel_decoding_equals_sequential(tmp_path: Path) -> None:
    path = tmp_path / "par.mcap"
    _write_all(path, ManualClock(wall_ns=WALL0))
    topics = {
        "/controller": ["u", "mode", "saturated"],
        "/sitl/truth": None,
        "/mavlink/in/*": None,
        "/events": None,
    }
    seq = load_topics(path, topics, workers=1)
    par = load_topics(path, topics, workers=3)
    assert set(par.topics) == set(seq.topics) and len(seq.topics) >= 6
    for topic, cols in seq.topics.items():
        assert set(par.topics[topic]) == set(cols)
        for key, col in cols.items():
            if col.dtype == object:
                assert list(par.topics[topic][key]) == list(col)
            else:
                np.testing.assert_array_equal(par.topics[topic][key], col)
    assert par.complete and par.metadata == seq.metadata
    assert {t: c.message_count for t, c in par.channels.items()} == {
        t: c.message_count for t, c in seq.channels.items()
    }
