"""The orjson batch decoder and the gathering of indexed chunks in batches: same columns as the reference.

References: ``json.loads`` of each message (via the mcap library's reader) and ``reader._column``, the
type rules the reader has always had.
"""

from __future__ import annotations

import io
import json
import math
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zstandard
from mcap.reader import make_reader

from asd_mav.mcaplog import SessionLog, columns
from asd_mav.mcaplog import reader as rd
from asd_mav.mcaplog.parallel import parallel_plan
from asd_mav.mcaplog.reader import decode_json_batch, load_topics
from asd_mav.timebase import ManualClock

N = 4000


def _write(path: Path, n: int = N, chunk: int = 4096) -> None:
    clock = ManualClock()
    with SessionLog(path, metadata={"seed": 3}, clock=clock, chunk_size_bytes=chunk) as log:
        for k in range(n):
            clock.advance_ns(1_000_000)
            log.write(
                "/controller",
                {"k": k, "u": [0.001 * k, -0.5, 1e-300], "lat": 100.0 + k, "ok": k % 3 == 0, "m": "a"},
                publish_time_ns=k * 1_000_000,
            )
            log.write("/other", {"x": 0.5 * k, "v": [k, k + 1]}, publish_time_ns=k * 1_000_000)


def _reference(raw: bytes) -> dict[str, list[tuple[int, int, dict[str, Any]]]]:
    out: dict[str, list[tuple[int, int, dict[str, Any]]]] = {}
    for _, ch, msg in make_reader(io.BytesIO(raw)).iter_messages(log_time_order=False):
        out.setdefault(ch.topic, []).append((msg.log_time, msg.publish_time, json.loads(msg.data)))
    return out


@pytest.mark.parametrize("queue_bytes", [1, 20_000, 1 << 30])
def test_batched_gathering_equals_json_loads_of_every_message(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, queue_bytes: int
) -> None:
    path = tmp_path / "b.mcap"
    _write(path)
    monkeypatch.setattr(rd, "_QUEUE_BYTES", queue_bytes)  # one chunk, a few chunks, all chunks per gather
    monkeypatch.setattr(rd, "_BATCH_BYTES", 30_000)  # several JSON batches per topic
    data = load_topics(path, workers=1)
    assert data.complete and data.problem is None
    ref = _reference(path.read_bytes())
    for topic, msgs in ref.items():
        cols = data.topics[topic]
        assert cols["t_log_ns"].tolist() == [m[0] for m in msgs]
        assert cols["t_pub_ns"].tolist() == [m[1] for m in msgs]
        for key in msgs[0][2]:
            assert cols[key].tolist() == [m[2][key] for m in msgs], (topic, key)
    ctrl = data.topics["/controller"]
    assert ctrl["u"].dtype == np.float64 and ctrl["u"].shape == (N, 3)
    # fields no schema declares are numbers (an int now, a float later still fits): float64 columns
    assert ctrl["k"].dtype == np.float64 and ctrl["ok"].dtype == np.bool_ and ctrl["lat"].dtype == np.float64
    assert data.topics["/other"]["v"].dtype == np.float64
    assert data.channels["/controller"].message_count == N


def _schema(props: dict[str, Any]) -> dict[str, Any]:
    return {"type": "object", "properties": props}


def test_column_types_follow_the_schema_and_the_old_rules() -> None:
    msgs = [
        {"f": 1, "i": 2, "b": True, "n": None, "s": "x", "a": [1, 2], "r": [1.0], "o": {"q": 1}},
        {"f": 2, "i": 3, "b": False, "n": 1.5, "s": "y\\u00e9", "a": [3, None], "r": [1.0, 2.0], "o": 5},
    ]
    buf = b",".join(json.dumps(m).encode() for m in msgs)
    props = {
        "f": {"type": "number"},
        "i": {"type": "integer"},
        "b": {"type": "boolean"},
        "n": {},
        "s": {"type": "string"},
        "a": {"type": "array", "items": {"type": "integer"}},
        "r": {"type": "array", "items": {"type": "number"}},
        "o": {"type": "object"},
    }
    cols = decode_json_batch(buf, 2, None, _schema(props))
    assert cols["f"].dtype == np.float64 and cols["f"].tolist() == [1.0, 2.0]  # number: float even if ints
    assert cols["i"].dtype == np.int64 and cols["i"].tolist() == [2, 3]
    assert cols["b"].dtype == np.bool_ and cols["b"].tolist() == [True, False]
    assert math.isnan(cols["n"][0]) and cols["n"][1] == 1.5  # null -> NaN
    assert cols["s"].tolist() == ["x", "y\\u00e9"]
    assert cols["a"].shape == (2, 2) and math.isnan(cols["a"][1, 1]) and cols["a"][1, 0] == 3
    assert cols["r"].dtype == object and cols["r"].tolist() == [[1.0], [1.0, 2.0]]  # ragged: objects
    assert cols["o"].tolist() == [{"q": 1}, 5]
    for key in ("i", "b", "n", "s", "o"):
        ref = columns._column([m[key] for m in json.loads(b"[" + buf + b"]")])
        np.testing.assert_array_equal(cols[key], ref)
    assert "zz" not in decode_json_batch(buf, 2, ["zz", "f"], _schema(props))  # not in the schema


def test_nan_literals_and_missing_fields_fall_back_to_json() -> None:
    buf = b'{"a": NaN, "b": [1.0, Infinity]},{"b": [2.0, 3.0]}'  # not strict JSON: orjson refuses it
    cols = decode_json_batch(buf, 2, ["a", "b"], {})
    assert math.isnan(cols["a"][0]) and math.isnan(cols["a"][1])
    assert cols["b"].tolist() == [[1.0, math.inf], [2.0, 3.0]]
    with pytest.raises(ValueError, match="expected 3 messages"):
        decode_json_batch(buf, 3, ["a"], {})


def _message_index_entries(raw: bytes, offset: int) -> tuple[int, int]:
    """(position of the first (log_time, offset) entry's offset field, its value) of the index at offset."""
    assert raw[offset] == 0x07
    pos = offset + 9 + 2 + 4 + 8
    return pos, struct.unpack_from("<Q", raw, pos)[0]


def test_a_corrupt_index_inside_a_gathered_batch_costs_nothing(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    _write(path)
    raw = path.read_bytes()
    summary = make_reader(io.BytesIO(raw)).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    ctrl_id = next(c.id for c in summary.channels.values() if c.topic == "/controller")
    bad = chunks[len(chunks) // 2]
    pos, value = _message_index_entries(raw, bad.message_index_offsets[ctrl_id])
    body = raw[bad.chunk_start_offset + 9 :]
    n = struct.unpack_from("<I", body, 28)[0]
    p = 32 + n
    comp = body[p + 8 : p + 8 + struct.unpack_from("<Q", body, p)[0]]
    chunk_data = zstandard.ZstdDecompressor().decompress(comp, max_output_size=bad.uncompressed_size)
    assert chunk_data[value] == 0x05 and chunk_data[value + 1] != 0x05  # points at a message; +1 does not
    cut = bytearray(raw)
    struct.pack_into("<Q", cut, pos, value + 1)
    bad_path = tmp_path / "bad.mcap"
    bad_path.write_bytes(bytes(cut))
    data = load_topics(bad_path, workers=1)
    # the chunk passes its CRC: it is walked record by record instead of through its index, and every
    # message of it and of all later chunks is read
    assert data.problem is None and data.complete
    ks = data.topics["/controller"]["k"].tolist()
    assert ks == list(range(N))
    assert data.channels["/controller"].message_count == N
    assert len(data.topics["/other"]["x"]) == data.channels["/other"].message_count


def _iter_topics(raw: bytes) -> list[tuple[str, int]]:
    return [
        (ch.topic, msg.log_time)
        for _, ch, msg in make_reader(io.BytesIO(raw)).iter_messages(log_time_order=False)
    ]


def _same(a: rd.LogData, b: rd.LogData) -> None:
    assert set(a.topics) == set(b.topics)
    for topic, cols in a.topics.items():
        assert set(b.topics[topic]) == set(cols), topic
        for key, col in cols.items():
            assert b.topics[topic][key].dtype == col.dtype, (topic, key)
            np.testing.assert_array_equal(b.topics[topic][key], col)
    assert {t: c.message_count for t, c in a.channels.items()} == {
        t: c.message_count for t, c in b.channels.items()
    }
    assert (a.complete, a.problem, a.metadata, a.bytes_read) == (
        b.complete,
        b.problem,
        b.metadata,
        b.bytes_read,
    )


@pytest.mark.parametrize("workers", [2, 3, 7])
def test_parallel_spans_of_chunks_equal_one_sequential_read(tmp_path: Path, workers: int) -> None:
    path = tmp_path / "p.mcap"
    _write(path, n=3000, chunk=2048)
    topics = {"/controller": ["k", "u", "ok", "m"], "/other": None}
    plan = parallel_plan(path, workers)
    assert plan is not None and len(plan.spans) == workers and plan.spans[0][0] == len(rd.MAGIC)
    seq = load_topics(path, topics, workers=1)
    par = load_topics(path, topics, workers=workers)
    _same(seq, par)
    assert par.complete and len(par.topics["/controller"]["k"]) == 3000


def test_parallel_read_of_a_corrupt_file_falls_back_to_the_sequential_result(tmp_path: Path) -> None:
    path = tmp_path / "p.mcap"
    _write(path, n=3000, chunk=2048)
    raw = bytearray(path.read_bytes())
    summary = make_reader(io.BytesIO(bytes(raw))).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    bad = chunks[len(chunks) // 3]
    raw[bad.chunk_start_offset + bad.chunk_length - 40] ^= 0xFF  # inside the compressed records
    path.write_bytes(bytes(raw))
    seq = load_topics(path, workers=1)
    par = load_topics(path, workers=3)
    assert seq.problem is not None and "damaged chunk" in seq.problem
    _same(seq, par)


def _first_chunk(raw: bytes) -> dict[str, int]:
    """The index of the first chunk holding each ``Schema:<id>``, ``Channel:<id>`` and ``Message:<channel>``
    (read with the mcap library)."""
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    first: dict[str, int] = {}
    chunks = [r for r in StreamReader(io.BytesIO(raw), emit_chunks=True).records if isinstance(r, Chunk)]
    for i, ch in enumerate(chunks):
        for rec in breakup_chunk(ch):
            if isinstance(rec, Schema | Channel):
                first.setdefault(f"{type(rec).__name__}:{rec.id}", i)
            elif isinstance(rec, Message):
                first.setdefault(f"Message:{rec.channel_id}", i)
    return first


def _without_summary(raw: bytes) -> bytes:
    """The file without its data-end record and summary (the footer: opcode, length, summary_start, ...)."""
    (summary_start,) = struct.unpack_from("<Q", raw, len(raw) - 8 - 29 + 9)
    return raw[: summary_start - 13]


def test_a_cut_log_whose_schema_record_sits_in_an_indexed_chunk_still_decodes_its_fields() -> None:
    """The mcap writer puts a Schema record in the open chunk and may close it there, so the schema of a new
    topic can sit in a chunk of known channels (read by its message index alone, its other records never
    walked) and its Channel record in the next. A log cut before its summary must still read that schema:
    the same columns as from the intact file."""
    from mcap.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf, chunk_size=2000)
    w.start()
    schema = {"type": "object", "properties": {"k": {"type": "number"}, "pad": {"type": "string"}}}
    s1 = w.register_schema("a", "jsonschema", json.dumps(schema).encode())
    c1 = w.register_channel("/a", "json", s1)
    for k in range(25):  # ≈ 109-byte records: the first chunk closes after ≈ 18, the rest stay open
        w.add_message(c1, k, json.dumps({"k": k, "pad": "x" * 60}).encode(), k)
    big = {**schema, "description": "y" * 1500}  # closes the open chunk with the schema in it
    s2 = w.register_schema("b", "jsonschema", json.dumps(big).encode())
    c2 = w.register_channel("/b", "json", s2)
    for k in range(30):
        w.add_message(c2, 100 + k, json.dumps({"k": float(k), "pad": "b"}).encode(), 100 + k)
    w.finish()
    raw = buf.getvalue()
    where = _first_chunk(raw)
    assert where["Schema:2"] == where["Channel:1"] + 1 == where["Channel:2"] - 1  # the layout this is about
    cut = _without_summary(raw)
    full = load_topics(io.BytesIO(raw), ["/b"]).topic("/b")
    got = load_topics(io.BytesIO(cut), ["/b"]).topic("/b")
    n = len(got["t_log_ns"])
    assert n == 30 and set(got) == set(full)
    for k in ("k", "pad"):
        assert list(got[k]) == list(full[k][:n])


def test_a_cut_log_whose_channel_record_closed_an_indexed_chunk_loses_none_of_its_messages() -> None:
    """The same with the Channel record: a topic's channel (a long topic name) closes a chunk of known
    channels, and its first messages sit in the next. Without the summary every one of them is read, with
    the schema's column types, as from the intact file."""
    from mcap.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf, chunk_size=2000)
    w.start()
    schema = {"type": "object", "properties": {"k": {"type": "number"}}}
    sid = w.register_schema("a", "jsonschema", json.dumps(schema).encode())
    c1 = w.register_channel("/a", "json", sid)
    for k in range(25):
        w.add_message(c1, k, json.dumps({"k": k, "pad": "x" * 60}).encode(), k)
    c2 = w.register_channel("/b/" + "n" * 1500, "json", sid)  # closes the open chunk
    for k in range(30):
        w.add_message(c2, 100 + k, json.dumps({"k": k}).encode(), 100 + k)  # integers: the schema says number
    w.finish()
    raw = buf.getvalue()
    first = _first_chunk(raw)
    # the layout this is about
    assert first[f"Message:{c1}"] < first[f"Channel:{c2}"] < first[f"Message:{c2}"]
    topic = "/b/" + "n" * 1500
    full = load_topics(io.BytesIO(raw), [topic]).topic(topic)
    got = load_topics(io.BytesIO(_without_summary(raw)), [topic]).topic(topic)
    assert len(got["t_log_ns"]) == len(full["t_log_ns"]) == 30
    assert got["k"].dtype == full["k"].dtype == np.float64 and list(got["k"]) == list(full["k"])


def test_without_a_schema_the_columns_are_the_fields_the_messages_hold() -> None:
    """(A channel whose Schema record was damaged.) Fields in the order they first appear; a message without
    one gives None there."""
    cols = columns.columns_of([{"a": 1, "b": [1.0, 2.0]}, {"a": 2, "c": "x"}], None, {})
    assert list(cols) == ["a", "b", "c"]
    assert list(cols["a"]) == [1, 2] and list(cols["c"]) == [None, "x"]
    assert cols["b"][0] == [1.0, 2.0] and cols["b"][1] is None
