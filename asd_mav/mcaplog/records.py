"""MCAP record layouts and checked parsing: every opcode, field layout and limit in one place.

Everything here reads from a buffer (``bytes``, ``memoryview`` or ``mmap``) at explicit offsets and checks
every length against the bytes it has; damaged input raises :class:`Corrupt` (nothing else), so a reader can
skip the record and go on. :func:`read_summary` reads the summary section (channels, schemas, chunk index)
of a file that was closed, checked by the footer's CRC; :func:`next_record` finds the next plausible chunk
or metadata record after damage (resynchronisation).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zstandard

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
KNOWN_OPCODES = frozenset(range(0x01, 0x10))
RECORD_HEAD = 9  #: opcode u8, length u64
MSG_HEAD = 22  #: a message body's fixed head: channel u16, sequence u32, log_time u64, publish_time u64
FOOTER_LEN = RECORD_HEAD + 20  #: footer record: summary_start u64, summary_offset_start u64, summary_crc u32
#: a message record's fixed head: opcode, record length, then the message fields above (packed, 31 bytes)
MESSAGE_HDR = np.dtype(
    {
        "names": ["opcode", "length", "channel", "sequence", "log_time", "publish_time"],
        "formats": ["u1", "<u8", "<u2", "<u4", "<u8", "<u8"],
        "offsets": [0, 1, 9, 11, 15, 23],
        "itemsize": 31,
    }
)
COMPRESSIONS = ("", "zstd", "lz4")
_CHUNK_FIXED = 8 + 8 + 8 + 4 + 4  #: start, end, uncompressed size, CRC, compression string length
MAX_UNCOMPRESSED = 1 << 30  #: a chunk claiming more is corrupt (ours are 64 KiB)
MAX_NAME = 4096  #: longest topic/name/encoding string believed


class Corrupt(Exception):
    """Bytes that do not form the record they should (damaged, cut or foreign)."""


def _u(fmt: str, buf: Any, p: int, end: int) -> tuple[Any, ...]:
    n = struct.calcsize(fmt)
    if p < 0 or p + n > end:
        raise Corrupt(f"field at byte {p} runs past its record")
    return struct.unpack_from(fmt, buf, p)


def read_str(buf: Any, p: int, end: int) -> tuple[str, int]:
    """A u32-prefixed UTF-8 string at ``p``; (string, offset after it)."""
    (n,) = _u("<I", buf, p, end)
    if n > MAX_NAME or p + 4 + n > end:
        raise Corrupt(f"string at byte {p} runs past its record")
    try:
        return bytes(buf[p + 4 : p + 4 + n]).decode(), p + 4 + n
    except UnicodeDecodeError:
        raise Corrupt(f"string at byte {p} is not UTF-8") from None


def read_bytes(buf: Any, p: int, end: int) -> tuple[bytes, int]:
    """A u32-prefixed byte string at ``p``; (bytes, offset after it)."""
    (n,) = _u("<I", buf, p, end)
    if p + 4 + n > end:
        raise Corrupt(f"bytes at byte {p} run past their record")
    return bytes(buf[p + 4 : p + 4 + n]), p + 4 + n


def record_at(buf: Any, p: int, end: int) -> tuple[int, int, int]:
    """(opcode, body start, body end) of the record at ``p``; Corrupt if it does not fit before ``end``."""
    op, length = _u("<BQ", buf, p, end)
    body = p + RECORD_HEAD
    if op not in KNOWN_OPCODES:
        raise Corrupt(f"unknown opcode 0x{op:02x} at byte {p}")
    if length > end - body:
        raise Corrupt(f"a record at byte {p} claims {length} bytes, {end - body} remain")
    return op, body, body + length


@dataclass(frozen=True, slots=True)
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True, slots=True)
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str


def parse_schema(buf: Any, p: int, end: int) -> Schema:
    (sid,) = _u("<H", buf, p, end)
    name, p = read_str(buf, p + 2, end)
    enc, p = read_str(buf, p, end)
    data, p = read_bytes(buf, p, end)
    if p != end:
        raise Corrupt(f"schema record ends at byte {p}, its length says {end}")
    return Schema(sid, name, enc, data)


def parse_channel(buf: Any, p: int, end: int) -> Channel:
    cid, sid = _u("<HH", buf, p, end)
    topic, p = read_str(buf, p + 4, end)
    enc, p = read_str(buf, p, end)
    (n,) = _u("<I", buf, p, end)  # (its metadata map)
    if p + 4 + n != end:
        raise Corrupt(f"channel record ends at byte {p + 4 + n}, its length says {end}")
    return Channel(cid, sid, topic, enc)


def parse_metadata(buf: Any, p: int, end: int) -> tuple[str, dict[str, str]]:
    name, p = read_str(buf, p, end)
    (n,) = _u("<I", buf, p, end)
    stop = p + 4 + n
    if stop != end:
        raise Corrupt(f"metadata map at byte {p} does not end with its record")
    p += 4
    out: dict[str, str] = {}
    while p < stop:
        k, p = read_str(buf, p, stop)
        v, p = read_bytes(buf, p, stop)
        try:
            out[k] = v.decode()
        except UnicodeDecodeError:
            raise Corrupt(f"metadata value at byte {p} is not UTF-8") from None
    return name, out


@dataclass(frozen=True, slots=True)
class ChunkHeader:
    """A chunk record's fields; its compressed records are ``buf[data_start:data_end]``."""

    start_ns: int
    end_ns: int
    uncompressed_size: int
    crc: int
    compression: str
    data_start: int
    data_end: int


def parse_chunk(buf: Any, p: int, end: int) -> ChunkHeader:
    start, stop, usize, crc = _u("<QQQI", buf, p, end)
    comp, q = read_str(buf, p + 28, end)
    (n,) = _u("<Q", buf, q, end)
    if comp not in COMPRESSIONS:
        raise Corrupt(f"chunk at byte {p - RECORD_HEAD} names compression {comp!r}")
    if q + 8 + n != end:
        raise Corrupt(f"chunk at byte {p - RECORD_HEAD}: its records' length disagrees with the record's")
    if usize > MAX_UNCOMPRESSED:
        raise Corrupt(f"chunk at byte {p - RECORD_HEAD} claims {usize} uncompressed bytes")
    return ChunkHeader(start, stop, usize, crc, comp, q + 8, end)


def decompress(buf: Any, h: ChunkHeader, *, validate_crc: bool = True) -> bytes:
    """The chunk's records, decompressed, size and CRC checked (a CRC of 0 means none was written)."""
    comp = buf[h.data_start : h.data_end]
    try:
        if h.compression == "zstd":
            data = zstandard.ZstdDecompressor().decompress(comp, max_output_size=h.uncompressed_size)
        elif h.compression == "lz4":
            import importlib

            data = importlib.import_module("lz4.frame").decompress(bytes(comp))
        else:
            data = bytes(comp)
    except Exception as exc:
        raise Corrupt(f"cannot decompress ({type(exc).__name__}: {exc})") from None
    if len(data) != h.uncompressed_size:
        raise Corrupt(f"decompressed to {len(data)} bytes, the header says {h.uncompressed_size}")
    if validate_crc and h.crc != 0 and zlib.crc32(data) != h.crc:
        raise Corrupt("CRC mismatch")
    return data


@dataclass(frozen=True, slots=True)
class ChunkIndex:
    """One chunk as the summary lists it: where it is and the log-time span of its messages (ns)."""

    start_ns: int
    end_ns: int
    offset: int
    length: int
    indexed_channels: frozenset[int] = frozenset()  #: channels with a message index after the chunk


@dataclass(frozen=True, slots=True)
class Summary:
    """What a closed file's summary section holds (checked by the footer's CRC)."""

    data_end: int  #: where the summary starts (the data section ends before)
    schemas: Mapping[int, Schema] = field(default_factory=dict)
    channels: Mapping[int, Channel] = field(default_factory=dict)
    chunks: tuple[ChunkIndex, ...] = ()


def parse_chunk_index(buf: Any, p: int, end: int) -> ChunkIndex:
    start, stop, offset, length = _u("<QQQQ", buf, p, end)
    (n,) = _u("<I", buf, p + 32, end)  # message_index_offsets: channel u16 -> offset u64
    if n % 10 or p + 36 + n > end:
        raise Corrupt(f"chunk index at byte {p}: bad message index map")
    ids = frozenset(struct.unpack_from("<H", buf, p + 36 + i)[0] for i in range(0, n, 10))
    return ChunkIndex(start, stop, offset, length, ids)


def read_summary(buf: Any, base: int, size: int) -> Summary | None:
    """The summary of the MCAP file in ``buf[base:base + size]``, or None (no footer, a damaged one, or a
    summary that fails its CRC). Offsets in the result are relative to ``base``."""
    if size < 2 * len(MAGIC) + FOOTER_LEN or bytes(buf[base + size - 8 : base + size]) != MAGIC:
        return None
    f = base + size - 8 - FOOTER_LEN
    try:
        op, length = _u("<BQ", buf, f, f + RECORD_HEAD)
        if op != OP_FOOTER or length != 20:
            return None
        s_start, _s_off, crc = _u("<QQI", buf, f + RECORD_HEAD, f + FOOTER_LEN)
        if s_start == 0:
            return Summary(data_end=size - 8 - FOOTER_LEN)
        s = base + s_start
        if not base + len(MAGIC) <= s <= f:
            return None
        if crc != 0 and zlib.crc32(buf[s : f + RECORD_HEAD + 16]) != crc:
            return None
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        chunks: list[ChunkIndex] = []
        p = s
        while p < f:
            op, body, nxt = record_at(buf, p, f)
            if op == OP_SCHEMA:
                sc = parse_schema(buf, body, nxt)
                schemas[sc.id] = sc
            elif op == OP_CHANNEL:
                ch = parse_channel(buf, body, nxt)
                channels[ch.id] = ch
            elif op == OP_CHUNK_INDEX:
                ci = parse_chunk_index(buf, body, nxt)
                chunks.append(ci)
            p = nxt
    except Corrupt:
        return None
    return Summary(s_start, schemas, channels, tuple(sorted(chunks, key=lambda c: c.offset)))


def plausible_chunk(buf: Any, p: int, end: int) -> bool:
    try:
        op, body, nxt = record_at(buf, p, end)
        if op != OP_CHUNK:
            return False
        h = parse_chunk(buf, body, nxt)
    except Corrupt:
        return False
    return h.start_ns <= h.end_ns


def plausible_metadata(buf: Any, p: int, end: int) -> bool:
    try:
        op, body, nxt = record_at(buf, p, end)
        if op != OP_METADATA:
            return False
        name, q = read_str(buf, body, nxt)
        (n,) = _u("<I", buf, q, nxt)
    except Corrupt:
        return False
    return q + 4 + n == nxt and name.isprintable()


def next_record(buf: Any, p: int, end: int, chunk_offsets: np.ndarray | None = None) -> int | None:
    """The offset of the first plausible chunk or metadata record at or after ``p`` (a chunk the summary
    lists, when it has one there, else one whose header is self-consistent), or None."""
    cand: list[int] = []
    if chunk_offsets is not None and len(chunk_offsets):
        i = int(np.searchsorted(chunk_offsets, p))
        while i < len(chunk_offsets) and not plausible_chunk(buf, int(chunk_offsets[i]), end):
            i += 1
        if i < len(chunk_offsets):
            cand.append(int(chunk_offsets[i]))
    limit = min(cand) if cand else end
    for op, check in ((OP_CHUNK, plausible_chunk), (OP_METADATA, plausible_metadata)):
        q = p
        needle = bytes([op])
        while True:
            q = buf.find(needle, q, limit)
            if q < 0:
                break
            if check(buf, q, end):
                cand.append(q)
                limit = min(limit, q)
                break
            q += 1
    return min(cand) if cand else None
