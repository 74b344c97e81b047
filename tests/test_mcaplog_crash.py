"""Crash safety: files cut mid-chunk, writers never closed (SIGKILL), corrupt and missing files."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from asd_mav.errors import AsdMavError
from asd_mav.mcaplog import SessionLog
from asd_mav.mcaplog.reader import LogReadError, load_topics
from asd_mav.timebase import ManualClock

RATE_HZ = 1000
STEP_NS = 1_000_000_000 // RATE_HZ


def _write(log: SessionLog, clock: ManualClock, n: int, start: int = 0) -> None:
    for k in range(start, start + n):
        clock.advance_ns(STEP_NS)
        log.write(
            "/controller",
            {"k": k, "u": [0.001 * k, 0.0, -0.5], "latency_us": 120.5},
            publish_time_ns=k * STEP_NS,
        )
        if k % 10 == 0:
            log.write(
                "/mavlink/in/ESC_TELEMETRY_1_TO_4",
                {"rpm": [4775, 4775, 4776, 4774]},
                publish_time_ns=k * STEP_NS,
            )


def _mcap_lib_prefix(raw: bytes) -> list[tuple[int, dict[str, object]]]:
    """Messages the mcap library's stream reader yields before it hits the cut: the reference."""
    out: list[tuple[int, dict[str, object]]] = []
    try:
        for rec in StreamReader(io.BytesIO(raw)).records:
            if isinstance(rec, Message):
                out.append((rec.channel_id, json.loads(rec.data)))
    except Exception:
        pass
    return out


@pytest.fixture(scope="module")
def closed_file(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("crash") / "full.mcap"
    clock = ManualClock()
    with SessionLog(path, metadata={"seed": 1}, clock=clock, chunk_size_bytes=16 * 1024) as log:
        _write(log, clock, 3000)
    return path.read_bytes()


def test_cut_in_the_middle_of_chunks_yields_every_message_before_the_cut(closed_file: bytes) -> None:
    summary = make_reader(io.BytesIO(closed_file)).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 6
    full = load_topics(io.BytesIO(closed_file)).topics["/controller"]["k"].tolist()
    assert full == list(range(3000))
    for ci in (chunks[1], chunks[len(chunks) // 2], chunks[-1]):
        cut = ci.chunk_start_offset + ci.chunk_length // 2
        raw = closed_file[:cut]
        data = load_topics(io.BytesIO(raw))
        assert not data.complete
        assert (
            data.problem is not None and "cut inside a record" in data.problem and "<stream>" in data.problem
        )
        ks = data.topics["/controller"]["k"].tolist()
        ref = [m["k"] for cid, m in _mcap_lib_prefix(raw) if "k" in m]
        assert ks == ref  # the same messages the mcap library reads before it fails
        assert ks == full[: len(ks)]  # a prefix, in order
        # every message of every chunk that ends before the cut is there
        n_before = sum(1 for c in chunks if c.chunk_start_offset + c.chunk_length <= cut)
        assert n_before >= 1 and len(ks) > 0
        esc = data.topics["/mavlink/in/ESC_TELEMETRY_1_TO_4"]["rpm"]
        assert esc.shape[1] == 4 and esc.tolist() == [
            m["rpm"] for _, m in _mcap_lib_prefix(raw) if "rpm" in m
        ]


def test_cut_at_many_byte_positions_never_raises_and_is_a_prefix(closed_file: bytes) -> None:
    full = list(range(3000))
    last = -1
    for cut in range(200, len(closed_file), len(closed_file) // 37):
        data = load_topics(io.BytesIO(closed_file[:cut]))
        ks = data.topics.get("/controller", {}).get("k")
        got = [] if ks is None else ks.tolist()
        assert got == full[: len(got)]
        assert len(got) >= last  # reading further never yields less
        last = len(got)


def test_writer_never_closed_loses_less_than_a_second(tmp_path: Path) -> None:
    """SIGKILL-style: the process dies without close(); what reached the OS is what survives."""
    path = tmp_path / "killed.mcap"
    clock = ManualClock()
    log = SessionLog(path, metadata={}, clock=clock, chunk_size_bytes=64 * 1024 * 1024)  # chunks only by time
    try:
        _write(log, clock, 3300)  # 3.3 s of messages at 1 kHz
        raw = path.read_bytes()  # what another process (or the disk after a kill) sees now
        data = load_topics(io.BytesIO(raw))
        assert not data.complete and data.problem is not None and "no intact footer" in data.problem
        ks = data.topics["/controller"]["k"].tolist()
        assert ks == list(range(len(ks)))
        lost = 3300 - len(ks)
        assert 0 <= lost < RATE_HZ  # < 1 s at 1 kHz
        assert lost <= RATE_HZ // 2  # flush interval 0.5 s: the last flush was at t = 3.0 s
        assert len(ks) == 3000
    finally:
        log.close()
    data = load_topics(path, validate_crcs=True)
    assert data.complete and data.topics["/controller"]["k"].tolist() == list(range(3300))
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    # closed by time, not per message: 6 timed flushes + the final chunk
    assert summary.statistics.chunk_count == 7


def test_explicit_flush_makes_everything_readable(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    clock = ManualClock()
    with SessionLog(path, metadata={}, clock=clock) as log:
        _write(log, clock, 100)  # 0.1 s: no timed flush yet
        assert load_topics(path).topics.get("/controller", {}).get("k") is None
        log.flush()
        assert load_topics(path).topics["/controller"]["k"].tolist() == list(range(100))


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(LogReadError, match=r"nope\.mcap: no such log file"):
        load_topics(tmp_path / "nope.mcap")
    assert issubclass(LogReadError, AsdMavError)


@pytest.mark.parametrize("content", [b"", b"hello, I am not an MCAP file at all", b"\x89MCAP0\r"])
def test_not_an_mcap_file_is_a_clear_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(LogReadError, match=r"bad\.mcap: not an MCAP file"):
        load_topics(path)


def test_a_corrupt_chunk_is_skipped_with_its_time_span_and_every_later_chunk_read(
    closed_file: bytes, tmp_path: Path
) -> None:
    summary = make_reader(io.BytesIO(closed_file)).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    bad = chunks[3]
    raw = bytearray(closed_file)
    mid = bad.chunk_start_offset + bad.chunk_length - 40  # inside the compressed records
    raw[mid] ^= 0xFF
    path = tmp_path / "corrupt.mcap"
    path.write_bytes(bytes(raw))
    data = load_topics(path, validate_crcs=True)
    assert data.problem is not None and "damaged chunk" in data.problem and "corrupt.mcap" in data.problem
    assert not data.complete and len(data.damage) == 1
    d = data.damage[0]
    assert (d.byte_start, d.byte_end) == (bad.chunk_start_offset, bad.chunk_start_offset + bad.chunk_length)
    assert (d.t_start_ns, d.t_end_ns) == (bad.message_start_time, bad.message_end_time)  # from the summary
    ks = data.topics["/controller"]["k"].tolist()
    t = data.topics["/controller"]["t_log_ns"]
    inside = (t >= bad.message_start_time) & (t <= bad.message_end_time)
    assert not inside.any()  # nothing of the bad chunk
    expect = [
        k
        for k, tt in zip(range(3000), full_times(closed_file), strict=True)
        if not bad.message_start_time <= tt <= bad.message_end_time
    ]
    assert ks == expect  # everything else, before and after it


def full_times(raw: bytes) -> list[int]:
    """Log times of /controller in the intact file (the mcap library's reader)."""
    return [
        m.log_time
        for _, ch, m in make_reader(io.BytesIO(raw)).iter_messages(log_time_order=False)
        if ch.topic == "/controller"
    ]


def test_a_cut_right_after_one_of_a_chunks_message_indexes_still_reads_the_whole_chunk(
    closed_file: bytes,
) -> None:
    """A file cut exactly where one of a chunk's message indexes ends (the others lost): the chunk is whole,
    so all its messages are read, those of the channels whose index was cut off too."""
    offsets, pos = [], 8
    # the data section's records by their lengths: opcode (1 byte), length (8 bytes), body
    while pos + 9 <= len(closed_file):
        op = closed_file[pos]
        length = int.from_bytes(closed_file[pos + 1 : pos + 9], "little")
        offsets.append((pos, op, pos + 9 + length))
        if op == 0x0F:  # DataEnd
            break
        pos += 9 + length
    chunk_at = [
        i for i, (_, op, _) in enumerate(offsets)
        if op == 0x06 and offsets[i + 1][1] == 0x07 and offsets[i + 2][1] == 0x07
    ][2]  # fmt: skip  # (a chunk after the ones that define the channels: its indexes are used)
    cut = offsets[chunk_at + 1][2]  # after the chunk's first message index, before its second
    want = _mcap_lib_prefix(closed_file[: offsets[chunk_at][2]])  # every message up to the chunk's end
    data = load_topics(io.BytesIO(closed_file[:cut]), ["/controller", "/mavlink/in/ESC_TELEMETRY_1_TO_4"])
    got_k = data.topic("/controller")["k"].tolist()
    want_k = [m["k"] for _, m in want if "k" in m]
    assert got_k == want_k
    n_esc = len(data.topic("/mavlink/in/ESC_TELEMETRY_1_TO_4").get("rpm", []))
    assert n_esc == sum(1 for _, m in want if "rpm" in m) > 0


_WRITE_UNTIL_CLOSED = """
import os, resource, sys
from asd_mav.mcaplog import SessionLog
from asd_mav.timebase import ManualClock
limit = int(os.environ["LIMIT_BYTES"])
if limit:
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
clock = ManualClock()  # the monotonic clock never moves on: no flush by time
mode = os.environ["MODE"]
log = SessionLog(
    os.environ["LOG_PATH"], metadata={}, clock=clock, chunk_size_bytes=16 * 1024,
    flush_interval_ns=10**18, background=mode == "thread", process=mode == "process",
)
for k in range(6000):
    log.write("/controller", {"k": k, "u": [1e-3 * k, (k * 7919) % 1013 / 1013.0]}, publish_time_ns=k)
    log.hand_over()
log.close()
print(log.error or "")
"""


def _chunk_ends(raw: bytes) -> list[int]:
    """The offset after each chunk's last message index in a complete file's data section."""
    ends, pos = [], 8
    while pos + 9 <= len(raw):
        op, length = raw[pos], int.from_bytes(raw[pos + 1 : pos + 9], "little")
        if op == 0x0F:  # DataEnd
            break
        if op == 0x07 and (pos + 9 + length >= len(raw) or raw[pos + 9 + length] != 0x07):
            ends.append(pos + 9 + length)
        pos += 9 + length
    return ends


@pytest.mark.parametrize("mode", ["inline", "thread", "process"])
def test_a_write_error_long_after_the_last_flush_loses_only_the_open_chunk(tmp_path: Path, mode: str) -> None:
    """A file-size limit hit with no flush since the start (a clock that never reaches the flush interval):
    the file is cut back to the end of the last whole chunk, not to the last flush, and both of mcap's
    readers read exactly the messages of the chunks that fitted."""

    def run(name: str, limit: int) -> tuple[Path, str]:
        env = {**os.environ, "LOG_PATH": str(tmp_path / name), "LIMIT_BYTES": str(limit), "MODE": mode}
        done = subprocess.run(
            [sys.executable, "-c", _WRITE_UNTIL_CLOSED], env=env, capture_output=True, text=True, timeout=60
        )
        assert done.returncode == 0, done.stderr[-2000:]
        return tmp_path / name, done.stdout.strip()

    ref, err = run("ref.mcap", 0)
    assert err == ""
    full = ref.read_bytes()
    ends = _chunk_ends(full)
    assert len(ends) >= 8
    limit = ends[5] + 100  # the 7th chunk does not fit; the footer after the 6th does
    cut, err = run("cut.mcap", limit)
    assert "write failed" in err and "EFBIG" in err, err
    want = [m["k"] for _, m in _mcap_lib_prefix(full[: ends[5]])]
    assert want == list(range(len(want))) and len(want) > 500
    with open(cut, "rb") as f:
        seeking = [json.loads(m.data)["k"] for _s, _c, m in make_reader(f).iter_messages()]
    assert seeking == [m["k"] for _, m in _mcap_lib_prefix(cut.read_bytes())] == want
    assert cut.stat().st_size <= limit
