"""Columnar reader for session logs that survives damage: chosen topics into one dict of numpy arrays per
topic.

``load_topics(path, {"/controller": ["u", "latency_us"], "/mavlink/in/ATTITUDE": None})`` returns a
:class:`LogData` whose ``topics[topic]`` maps ``t_log_ns`` and ``t_pub_ns`` (the vehicle clock, ns since
boot: see :data:`asd_mav.mcaplog.topics.TIME_CONVENTION`) and every requested field to an array with one row
per message; fixed-length arrays become 2-D ``(n, k)``, numbers ``float64``, integers ``int64``, booleans
``bool``, strings ``str`` and anything else an ``object`` array.

Damage: every chunk's CRC is checked; a chunk that does not decompress, fails its CRC or whose records do
not parse is skipped and listed in :attr:`LogData.damage` with its byte range and log-time span (from the
summary's chunk index when the file has an intact one, else from the chunk's header or its neighbours); a
record header that makes no sense is resynchronised on the next chunk (the summary's chunk index, or the
next self-consistent chunk header); every later chunk is still read. A file cut anywhere is read up to the
cut. Channels and schemas come from the summary too, so a damaged chunk that held a channel's definition
loses no later messages. Messages that are not JSON objects are dropped and counted; channels whose message
encoding is not JSON are listed in :attr:`LogData.foreign` and not decoded. Only a missing file or one that
is not MCAP at all raises :class:`LogReadError`; no byte sequence raises anything else.

Speed: chunks are located through their message indexes (validated against the chunk) and gathered about 1
MiB at a time; JSON is decoded only for the topics asked for (:mod:`asd_mav.mcaplog.columns`); complete logs
over 128 MiB are split among worker processes (:mod:`asd_mav.mcaplog.parallel`). The cyclic garbage
collector is off while reading (the parsed objects hold no cycles; its scans cost as much as the parsing).
"""

from __future__ import annotations

import fnmatch
import gc
import json
import mmap
import struct
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from asd_mav.errors import AsdMavError
from asd_mav.mcaplog import records as R
from asd_mav.mcaplog.columns import _concat, decode_json_batch, decode_rows

__all__ = [
    "ChannelInfo",
    "Damage",
    "LogData",
    "LogReadError",
    "decode_json_batch",
    "list_topics",
    "load_topics",
]

_BATCH_BYTES = 1024 * 1024  #: raw JSON per orjson parse (bigger batches cost page faults, not less CPU)
_QUEUE_BYTES = 1024 * 1024  #: decompressed chunk bytes gathered at a time
MAGIC = R.MAGIC

Topics = Mapping[str, Sequence[str] | None] | Sequence[str] | None


class LogReadError(AsdMavError):
    """A session log is missing or is not an MCAP file at all; the message names the file."""


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    """One channel of the log: its topic, JSON Schema (parsed), how many messages were read, and its
    message encoding (only ``json`` channels are decoded)."""

    topic: str
    schema: Mapping[str, Any]
    message_count: int
    message_encoding: str = "json"


@dataclass(frozen=True, slots=True)
class Damage:
    """A stretch of the file found damaged: bytes [start, end), the log times it covered, and why (what it
    cost: a skipped chunk, or nothing where the summary's index could read around it)."""

    byte_start: int
    byte_end: int
    why: str
    t_start_ns: int | None = None
    t_end_ns: int | None = None

    def describe(self) -> str:
        span = ""
        if self.t_start_ns is not None and self.t_end_ns is not None:
            span = f", log time {self.t_start_ns / 1e9:.3f}–{self.t_end_ns / 1e9:.3f} s"
        return f"bytes {self.byte_start}–{self.byte_end}{span}: {self.why}"


@dataclass(frozen=True, slots=True)
class LogData:
    """What :func:`load_topics` read: columns per topic, metadata records, channels, and what was damaged."""

    path: str
    topics: dict[str, dict[str, np.ndarray]]
    metadata: dict[str, dict[str, str]]
    channels: dict[str, ChannelInfo]
    bytes_read: int
    file_size: int
    complete: bool  #: the file ended with an intact footer (closed cleanly)
    problem: str | None = None  #: one line on everything not read (damage, cut, foreign channels), if any
    damage: tuple[Damage, ...] = ()
    foreign: dict[str, str] = field(default_factory=dict)  #: topic -> message encoding, not decoded
    dropped: dict[str, int] = field(default_factory=dict)  #: topic -> messages that were not JSON objects

    def topic(self, name: str) -> dict[str, np.ndarray]:
        """Columns of ``name``; an empty dict when the log has no such topic."""
        return self.topics.get(name, {})

    def record(self, name: str) -> dict[str, Any]:
        """The metadata record ``name`` with JSON values decoded where they parse ({} if absent)."""
        out: dict[str, Any] = {}
        for k, v in self.metadata.get(name, {}).items():
            try:
                out[k] = json.loads(v)
            except ValueError:
                out[k] = v
        return out

    def session_meta(self) -> dict[str, Any]:
        """The ``session`` metadata record with JSON values decoded where they parse."""
        return self.record("session")


@dataclass(slots=True)
class _Accum:
    """Raw messages of one wanted channel, decoded a batch at a time."""

    topic: str
    schema: Mapping[str, Any]
    fields: list[str] | None
    raw: list[bytes] = field(default_factory=list)
    raw_bytes: int = 0
    t_log: list[np.ndarray] = field(default_factory=list)
    t_pub: list[np.ndarray] = field(default_factory=list)
    cols: dict[str, list[np.ndarray]] = field(default_factory=dict)
    decoded: int = 0
    bad: list[int] = field(default_factory=list)  #: rows that were not JSON objects


def list_topics(source: str | Path | IO[bytes]) -> dict[str, int]:
    """Topic -> message count of every channel in the log (reads the whole file, decodes no JSON)."""
    data = load_topics(source, [])
    return {c.topic: c.message_count for c in data.channels.values()}


def load_topics(
    source: str | Path | IO[bytes],
    topics: Topics = None,
    *,
    progress: bool = False,
    validate_crcs: bool = True,
    workers: int | None = None,
) -> LogData:
    """Read ``topics`` from an MCAP session log into columnar numpy arrays (see the module docstring).

    ``topics``: ``None`` for all topics with all fields; a sequence of topic names or ``fnmatch`` patterns
    (``"/mavlink/in/*"``) for all their fields; or a mapping topic/pattern -> list of fields (``None`` = all).
    ``progress`` shows a tqdm bar on stderr (only when stderr is a terminal). ``validate_crcs=False`` skips
    the chunk CRCs (damage is then found only where it breaks decompression or the records).

    ``workers``: processes that each read and decode one run of chunks (split by size, from the summary) in
    parallel; ``None`` uses up to 4 (one per CPU) for complete files over 128 MiB, 1 reads in this process.
    """
    if isinstance(source, str | Path) and workers != 1:
        from asd_mav.mcaplog.parallel import load_parallel, parallel_plan

        plan = parallel_plan(Path(source), workers)
        if plan is not None:
            return load_parallel(Path(source), topics, plan, progress, validate_crcs)
    return load_range(source, topics, progress, validate_crcs)


def load_range(
    source: str | Path | IO[bytes],
    topics: Topics,
    progress: bool,
    validate_crcs: bool,
    span: tuple[int, int] | None = None,
) -> LogData:
    """Read the whole log, or (``span``) only the records in that byte range (a run of whole chunks)."""
    name, buf, base, size, close = _open(source)
    # Decoding allocates millions of small containers that are never cyclic garbage: with the cyclic
    # collector on, its repeated scans of them cost as much as the parsing itself.
    collect = gc.isenabled()
    gc.disable()
    try:
        return _Reader(name, buf, base, size, topics, progress, validate_crcs, span).run()
    finally:
        if collect:
            gc.enable()
        close()


def _open(source: str | Path | IO[bytes]) -> tuple[str, Any, int, int, Any]:
    """(name, buffer, offset of the MCAP data in it, size, close): a file is memory-mapped."""
    if isinstance(source, str | Path):
        path = Path(source)
        try:
            f = open(path, "rb")  # noqa: SIM115 - closed by the returned close()
        except FileNotFoundError:
            raise LogReadError(f"{path}: no such log file") from None
        except IsADirectoryError:
            raise LogReadError(f"{path}: is a directory, not a log file") from None
        except OSError as exc:
            raise LogReadError(f"{path}: cannot open: {exc.strerror}") from None
        size = path.stat().st_size
        if size == 0:
            f.close()
            raise LogReadError(f"{path}: not an MCAP file (empty)")
        m = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)

        def close() -> None:
            m.close()
            f.close()

        return str(path), m, 0, size, close
    data = source.read()
    return getattr(source, "name", "<stream>"), bytes(data), 0, len(data), lambda: None


def _wanted_fields(topics: Topics, topic: str) -> tuple[bool, list[str] | None]:
    if topics is None:
        return True, None
    if isinstance(topics, Mapping):
        for pat, flds in topics.items():
            if pat == topic or fnmatch.fnmatchcase(topic, pat):
                return True, None if flds is None else list(flds)
        return False, None
    return any(p == topic or fnmatch.fnmatchcase(topic, p) for p in topics), None


def _parse_schema_data(encoding: str, data: bytes) -> Mapping[str, Any]:
    if encoding != "jsonschema":
        return {}
    try:
        schema = json.loads(data)
    except (ValueError, RecursionError):
        return {}
    return schema if isinstance(schema, Mapping) else {}


class _Reader:
    def __init__(
        self,
        name: str,
        buf: Any,
        base: int,
        size: int,
        topics: Topics,
        progress: bool,
        validate_crcs: bool,
        span: tuple[int, int] | None,
    ) -> None:
        self.name = name
        self.buf = buf
        self.base = base
        self.size = size
        self.topics = topics
        self.validate = validate_crcs
        self.span = span
        self.schemas: dict[int, Mapping[str, Any]] = {}
        self.channels: dict[int, str] = {}
        self.encodings: dict[int, str] = {}
        self.channel_schema: dict[int, Mapping[str, Any]] = {}
        self.counts: dict[int, int] = {}
        self.accums: dict[int, _Accum] = {}
        self.skip: set[int] = set()
        self.unknown: dict[int, int] = {}  #: messages of channels never defined, by channel id
        #: indexed chunks whose messages are not yet gathered: (chunk data, [(channel, record offsets)],
        #: message count per channel, byte range, log-time span)
        self.queue: list[
            tuple[bytes, list[tuple[int, np.ndarray]], dict[int, int], tuple[int, int, int, int]]
        ]
        self.queue = []
        self.queue_bytes = 0
        self.metadata: dict[str, dict[str, str]] = {}
        self.damage: list[Damage] = []
        self.summary: R.Summary | None = None
        self.offsets: np.ndarray | None = None  #: chunk offsets in the buffer, from the summary
        self.chunk_times: dict[int, tuple[int, int]] = {}
        self.chunk_indexed: dict[int, frozenset[int]] = {}  #: chunk offset -> channels the summary indexes
        self.chunk_len: dict[int, int] = {}  #: chunk offset -> record length, from the summary
        self._good: list[tuple[int, int, int]] = []  #: chunks read: (byte offset, first, last log time ns)
        self.bar: Any = None
        if progress and sys.stderr.isatty():
            from tqdm import tqdm

            total = size if span is None else min(span[1], size) - span[0]
            self.bar = tqdm(total=total, unit="B", unit_scale=True, desc=Path(name).name, file=sys.stderr)

    def run(self) -> LogData:
        b, size = self.base, self.size
        if size < len(MAGIC) or bytes(self.buf[b : b + len(MAGIC)]) != MAGIC:
            head = bytes(self.buf[b : b + len(MAGIC)])
            raise LogReadError(f"{self.name}: not an MCAP file (bad magic {head!r})")
        self.summary = R.read_summary(self.buf, b, size)
        summ = self.summary
        if summ is not None:
            for sc in summ.schemas.values():
                self.schemas[sc.id] = _parse_schema_data(sc.encoding, sc.data)
            for ch in summ.channels.values():
                self._add_channel(ch.id, ch.topic, self.schemas.get(ch.schema_id, {}), ch.message_encoding)
            self.chunk_times = {c.offset: (c.start_ns, c.end_ns) for c in summ.chunks}
            self.chunk_indexed = {c.offset: c.indexed_channels for c in summ.chunks}
            self.chunk_len = {c.offset: c.length for c in summ.chunks}
        offsets = np.asarray(sorted(self.chunk_times), np.int64) + b if self.chunk_times else None
        self.offsets = offsets
        start, end = (len(MAGIC), size) if self.span is None else self.span
        end = min(end, summ.data_end if summ is not None and self.span is None else end)
        cut: str | None = None
        data_end = False
        p = b + start
        stop = b + end
        prev = p - 1  # the start of the last record read (a wrong length there puts p in the wrong place)
        while p < stop:
            if self.bar is not None:
                self.bar.n = p - b
                self.bar.refresh()
            try:
                op, body, nxt = R.record_at(self.buf, p, stop)
                if op != R.OP_CHUNK and p - b in self.chunk_len:
                    raise R.Corrupt(f"opcode 0x{op:02x} where the summary lists a chunk")
            except R.Corrupt as exc:
                rescued = self._rescue_chunk(p, stop, str(exc))
                if rescued is not None:
                    prev, p = p, rescued
                    continue
                q = R.next_record(self.buf, prev + 1, stop, offsets)
                if q is None:
                    if stop - p < R.RECORD_HEAD or self._runs_past(p, stop):
                        cut = f"cut inside a record at byte {p - b}"
                    else:
                        self._damaged(p, stop, f"unreadable record: {exc}")
                    break
                at = p if q > p else prev  # (q before p: the previous record's length was wrong)
                self._damaged(at, q, f"unreadable record header ({exc}); resynchronised at byte {q - b}")
                prev, p = q - 1, q
                continue
            if op == R.OP_CHUNK:
                prev, p = p, self._chunk(p, body, nxt, stop)
                continue
            if op == R.OP_DATA_END and self._real_data_end(p, body, nxt, stop):
                data_end = True
                break
            if op not in _DATA_OPCODES or (op == R.OP_HEADER and p != b + len(MAGIC)):
                # (a message index that follows no chunk, a summary record in the data section: a damaged
                # opcode; its length cannot be trusted either)
                q = self._skip_damaged(p, stop, offsets, f"unexpected {R_NAMES.get(op, 'record')} record")
                if q is None:
                    break
                p = q
                continue
            try:
                if op == R.OP_SCHEMA:
                    sc = R.parse_schema(self.buf, body, nxt)
                    self.schemas[sc.id] = _parse_schema_data(sc.encoding, sc.data)
                elif op == R.OP_CHANNEL:
                    ch = R.parse_channel(self.buf, body, nxt)
                    self._add_channel(
                        ch.id, ch.topic, self.schemas.get(ch.schema_id, {}), ch.message_encoding
                    )
                elif op == R.OP_MESSAGE:
                    self._flush_queue()
                    self._walk(bytes(self.buf[p:nxt]), (p, nxt, 0, 0))
                elif op == R.OP_METADATA:
                    mname, rec = R.parse_metadata(self.buf, body, nxt)
                    self.metadata[mname] = rec
            except R.Corrupt as exc:
                q = self._skip_damaged(p, stop, offsets, f"damaged {R_NAMES.get(op, 'record')} record: {exc}")
                if q is None:
                    break
                p = q
                continue
            prev, p = p, nxt
        self._flush_queue()
        if self.bar is not None:
            self.bar.close()
        complete = summ is not None and (data_end or self.span is not None)
        return self._result(complete, cut, p - b)

    def _rescue_chunk(self, p: int, stop: int, why: str) -> int | None:
        """Read the chunk the summary lists at ``p`` with the summary's length when the record's own opcode or
        length is damaged (its CRC still vouches for its contents); the offset after it, or None."""
        length = self.chunk_len.get(p - self.base)
        if length is None or p + length > stop or length < R.RECORD_HEAD:
            return None
        body, nxt = p + R.RECORD_HEAD, p + length
        try:
            R.parse_chunk(self.buf, body, nxt)
        except R.Corrupt:
            return None
        n = len(self.damage)
        q = self._chunk(p, body, nxt, stop)
        if len(self.damage) == n:  # (its messages were read: say what was damaged all the same)
            self._damaged(
                p, p + R.RECORD_HEAD, f"damaged chunk record header ({why}); read by the summary's index"
            )
        return q

    def _real_data_end(self, p: int, body: int, nxt: int, stop: int) -> bool:
        """Whether a Data End record at ``p`` really ends the data section (not a damaged opcode): where the
        summary says the data ends, or (no summary) with no chunk after it."""
        if nxt - body != 4:
            return False
        if self.summary is not None and self.span is None:
            return nxt == self.base + self.summary.data_end
        return R.next_record(self.buf, nxt, stop, None) is None

    def _runs_past(self, p: int, stop: int) -> bool:
        """Whether the record at ``p`` has a sane header but more bytes than the file has (a cut file)."""
        try:
            op, length = struct.unpack_from("<BQ", self.buf, p)
        except struct.error:
            return True
        return op in R.KNOWN_OPCODES and p + R.RECORD_HEAD + length > stop

    def _result(self, complete: bool, cut: str | None, pos: int) -> LogData:
        topics = {acc.topic: self._finish(acc) for acc in self.accums.values()}
        channels = {
            topic: ChannelInfo(
                topic, self.channel_schema.get(cid, {}), self.counts.get(cid, 0), self.encodings.get(cid, "")
            )
            for cid, topic in self.channels.items()
        }
        foreign = {self.channels[c]: e for c, e in self.encodings.items() if e != "json"}
        dropped = {acc.topic: len(acc.bad) for acc in self.accums.values() if acc.bad}
        self._fill_spans()
        parts: list[str] = []
        if self.damage:
            parts.append(
                f"{len(self.damage)} damaged stretch(es): "
                + "; ".join(d.describe() for d in self.damage)
            )
        if cut is not None:
            parts.append(cut)
        elif not complete and self.span is None:
            parts.append(
                "no intact footer: the file was not closed (killed or still being written) or was cut"
            )
        if foreign:
            parts.append(
                "not decoded (not JSON): "
                + ", ".join(f"{t} ({e or 'no encoding'})" for t, e in foreign.items())
            )
        if dropped:
            parts.append(
                "messages that are not JSON objects: " + ", ".join(f"{t} {n}" for t, n in dropped.items())
            )
        if self.unknown:
            parts.append(
                f"{sum(self.unknown.values())} messages of undefined channels {sorted(self.unknown)}"
            )
        problem = None
        if parts:
            n = sum(self.counts.values())
            problem = f"{self.name}: " + "; ".join(parts) + f"; read {n} messages"
        return LogData(
            path=self.name,
            topics=topics,
            metadata=self.metadata,
            channels=channels,
            bytes_read=pos,
            file_size=self.size,
            complete=complete and not self.damage,
            problem=problem,
            damage=tuple(self.damage),
            foreign=foreign,
            dropped=dropped,
        )

    # -- damage ---------------------------------------------------------------------------------------
    def _skip_damaged(self, p: int, stop: int, offsets: np.ndarray | None, why: str) -> int | None:
        """Report the record at ``p`` damaged up to the next sound record; that record's offset, or None."""
        q = R.next_record(self.buf, p + 1, stop, offsets)
        self._damaged(p, q if q is not None else stop, why)
        return q

    def _damaged(self, start: int, end: int, why: str, t0: int | None = None, t1: int | None = None) -> None:
        b = self.base
        span = self.chunk_times.get(start - b)
        if span is not None:
            t0, t1 = span
        self.damage.append(Damage(start - b, end - b, why, t0, t1))

    def _fill_spans(self) -> None:
        """Damage without a trusted time span: from the end of the last good chunk before it to the start of
        the first good chunk after it."""
        if not self.damage:
            return
        good = sorted(self._good)
        fixed: list[Damage] = []
        for d in self.damage:
            if d.t_start_ns is None or d.t_end_ns is None:
                before = [t1 for (off, _t0, t1) in good if off < d.byte_start]
                after = [t0 for (off, t0, _t1) in good if off >= d.byte_end]
                t0 = max(before) if before else None
                t1 = min(after) if after else None
                d = Damage(d.byte_start, d.byte_end, d.why, t0, t1)
            fixed.append(d)
        self.damage = fixed

    # -- records ----------------------------------------------------------------------------------------
    def _add_channel(self, cid: int, topic: str, schema: Mapping[str, Any], encoding: str) -> None:
        """Register a channel (from the summary, or its first Channel record)."""
        if cid in self.channels:
            return
        self.channels[cid] = topic
        self.counts.setdefault(cid, 0)
        self.channel_schema[cid] = schema
        self.encodings[cid] = encoding
        wanted, flds = _wanted_fields(self.topics, topic)
        if wanted and encoding == "json":
            self.accums[cid] = _Accum(topic, schema, flds)
        else:
            self.skip.add(cid)
        n = self.unknown.pop(cid, 0)
        if n:
            self.counts[cid] += n

    def _chunk(self, p: int, body: int, nxt: int, stop: int) -> int:
        """Read the chunk record at ``p`` and the message indexes after it; the offset after them."""
        indexes: dict[int, bytes] = {}
        q = nxt
        complete = True  # the indexes end where a sound record (or the data) begins: none was lost
        while q < stop:
            try:
                op, ib, inxt = R.record_at(self.buf, q, stop)
            except R.Corrupt:
                complete = False
                break
            if op != R.OP_MESSAGE_INDEX:
                complete = self._sound_after_indexes(op, q, stop)
                break
            nbytes = int.from_bytes(self.buf[ib + 2 : ib + 6], "little") if inxt - ib >= 6 else -1
            if nbytes < 0 or nbytes % 16 or 6 + nbytes != inxt - ib:
                complete = False  # (a damaged index: its length cannot be trusted; the main loop resyncs)
                break
            indexes[int.from_bytes(self.buf[ib : ib + 2], "little")] = bytes(self.buf[ib:inxt])
            q = inxt
        else:  # the data ends right after them: a file cut there may have lost the chunk's other indexes
            complete = False
        span = self.chunk_times.get(p - self.base)
        try:
            h = R.parse_chunk(self.buf, body, nxt)
        except R.Corrupt as exc:  # a header that does not add up: its length cannot be trusted either
            known = self.chunk_len.get(p - self.base)
            if known is not None and p + known != nxt:
                rescued = self._rescue_chunk(p, stop, str(exc))
                if rescued is not None:
                    return rescued
            self._flush_queue()
            r = R.next_record(self.buf, p + 1, stop, self.offsets)
            self._damaged(p, r if r is not None else stop, f"damaged chunk header: {exc}")
            return r if r is not None else stop
        try:
            data = R.decompress(self.buf, h, validate_crc=self.validate)
        except R.Corrupt as exc:
            self._flush_queue()
            self._damaged(p, nxt, f"damaged chunk: {exc}")
            return q
        t0, t1 = span if span is not None else (h.start_ns, h.end_ns)
        where = (p, nxt, t0, t1)
        expected = self.chunk_indexed.get(p - self.base)
        if expected is not None:
            complete = set(indexes) == expected  # (the summary lists which indexes follow the chunk)
        if (
            complete
            and indexes
            and all(cid in self.channels for cid in indexes)
            and (self.summary is not None or _only_messages(data, indexes))
        ):
            try:
                self._indexed(data, indexes, where)
                return q
            except (R.Corrupt, ValueError):
                pass  # (a damaged message index: the chunk itself passed its CRC, walk it)
        self._flush_queue()
        self._walk(data, where)
        return q

    def _sound_after_indexes(self, op: int, q: int, stop: int) -> bool:
        """Whether the record at ``q`` after a chunk's message indexes is one that follows them in a sound
        file (not an index whose opcode was damaged into another one)."""
        if op == R.OP_CHUNK:
            return R.plausible_chunk(self.buf, q, stop)
        if op == R.OP_METADATA:
            return R.plausible_metadata(self.buf, q, stop)
        return op == R.OP_DATA_END

    def _indexed(self, data: bytes, indexes: Mapping[int, bytes], where: tuple[int, int, int, int]) -> None:
        groups: list[tuple[int, np.ndarray]] = []
        counted: dict[int, int] = {}
        for cid, body in indexes.items():
            entries = _index_entries(body)
            counted[cid] = len(entries)
            if cid in self.accums and len(entries):
                offs = np.sort(entries[:, 1].astype(np.int64))
                if (
                    offs[0] < 0
                    or int(offs[-1]) + R.MESSAGE_HDR.itemsize > len(data)
                    or (np.diff(offs) <= 0).any()
                ):
                    raise R.Corrupt("a message index points outside its chunk")
                groups.append((cid, offs))
        self.queue.append((data, groups, counted, where))
        self.queue_bytes += len(data)
        if self.queue_bytes >= _QUEUE_BYTES:
            self._flush_queue()

    def _flush_queue(self) -> None:
        """Gather the queued indexed chunks' messages in one pass (per-chunk numpy calls cost more); a chunk
        whose index does not point at its own channel's messages is walked record by record instead."""
        queue, self.queue, self.queue_bytes = self.queue, [], 0
        if not queue:
            return
        if len(queue) > 1:
            merged: dict[int, list[np.ndarray]] = {}
            limits: dict[int, list[np.ndarray]] = {}
            base = 0
            for data, groups, _, _ in queue:
                end = base + len(data)
                for cid, offs in groups:
                    merged.setdefault(cid, []).append(offs + base)
                    limits.setdefault(cid, []).append(np.full(len(offs), end, np.int64))
                base = end
            groups_all = [(cid, np.concatenate(parts)) for cid, parts in merged.items()]
            try:
                gathered = self._gather(b"".join([q[0] for q in queue]), groups_all, limits)
            except R.Corrupt:
                gathered = None
            if gathered is not None:
                for _, _, counted, where in queue:
                    self._count(counted, where)
                self._commit(gathered)
                return
        for data, groups, counted, where in queue:
            try:
                gathered = self._gather(data, groups, None)
            except R.Corrupt:
                self._walk(data, where)
                continue
            self._count(counted, where)
            self._commit(gathered)

    def _count(self, counted: Mapping[int, int], where: tuple[int, int, int, int]) -> None:
        for cid, n in counted.items():
            self.counts[cid] = self.counts.get(cid, 0) + n
        self._good.append((where[0] - self.base, where[2], where[3]))

    def _walk(self, data: bytes, where: tuple[int, int, int, int]) -> None:
        """Walk a chunk's records (or one top-level message record) one by one; a chunk whose records do not
        parse is damage, counted nowhere."""
        counts: dict[int, int] = {}
        per: dict[int, list[int]] = {}
        schemas: list[tuple[int, int]] = []
        channels: list[tuple[int, int]] = []
        p, end = 0, len(data)
        unpack = struct.unpack_from
        try:
            while p < end:
                op, body, nxt = R.record_at(data, p, end)
                if op == R.OP_MESSAGE:
                    if nxt - body < R.MSG_HEAD:
                        raise R.Corrupt("a message record shorter than its fixed fields")
                    cid = unpack("<H", data, body)[0]
                    counts[cid] = counts.get(cid, 0) + 1
                    per.setdefault(cid, []).append(p)
                elif op == R.OP_SCHEMA:
                    schemas.append((body, nxt))
                elif op == R.OP_CHANNEL:
                    channels.append((body, nxt))
                p = nxt
            for body, nxt in schemas:
                sc = R.parse_schema(data, body, nxt)
                self.schemas[sc.id] = _parse_schema_data(sc.encoding, sc.data)
            for body, nxt in channels:
                ch = R.parse_channel(data, body, nxt)
                self._add_channel(ch.id, ch.topic, self.schemas.get(ch.schema_id, {}), ch.message_encoding)
        except R.Corrupt as exc:
            self._damaged(where[0], where[1], f"damaged chunk records: {exc}")
            return
        groups = [(cid, np.asarray(offs, np.int64)) for cid, offs in per.items() if cid in self.accums]
        gathered = self._gather(data, groups, None)
        for cid, n in counts.items():
            if cid in self.channels:
                self.counts[cid] = self.counts.get(cid, 0) + n
            else:
                self.unknown[cid] = self.unknown.get(cid, 0) + n
        if where[2] or where[3]:
            self._good.append((where[0] - self.base, where[2], where[3]))
        self._commit(gathered)

    def _gather(
        self,
        data: bytes,
        groups: list[tuple[int, np.ndarray]],
        limits: Mapping[int, list[np.ndarray]] | None,
    ) -> list[tuple[_Accum, bytes, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """The messages at record offsets ``groups[i][1]`` of channel ``groups[i][0]`` (one gather), each
        checked to be a message of that channel inside its chunk (``limits``: per message, the end of the
        chunk it is in, when ``data`` holds several); nothing is kept until all are checked."""
        if not groups:
            return []
        offsets = np.concatenate([g[1] for g in groups])
        arr = np.frombuffer(data, dtype=np.uint8)
        if len(offsets) and (
            int(offsets.min()) < 0 or int(offsets.max()) + R.MESSAGE_HDR.itemsize > len(arr)
        ):
            raise R.Corrupt("a message index points past the end of its chunk")
        hdr = arr[offsets[:, None] + np.arange(R.MESSAGE_HDR.itemsize)].view(R.MESSAGE_HDR).ravel()
        starts = offsets + R.RECORD_HEAD
        lengths = hdr["length"]
        if (lengths < R.MSG_HEAD).any() or (lengths > len(arr)).any():
            raise R.Corrupt("a message record with an impossible length")
        ends = starts + lengths.astype(np.int64)
        if limits is not None:
            limit = np.concatenate([np.concatenate(limits[cid]) for cid, _ in groups])
            past = bool((ends > limit).any())
        else:
            past = int(ends.max()) > len(arr)
        chans = np.concatenate([np.full(len(g[1]), g[0], np.int64) for g in groups])
        if past or not (hdr["opcode"] == R.OP_MESSAGE).all() or not (hdr["channel"] == chans).all():
            raise R.Corrupt("a message index does not point at its channel's messages")
        t_log = hdr["log_time"].astype(np.int64)
        t_pub = hdr["publish_time"].astype(np.int64)
        out = []
        i = 0
        for cid, offs in groups:
            j = i + len(offs)
            out.append((self.accums[cid], data, starts[i:j], ends[i:j], t_log[i:j], t_pub[i:j]))
            i = j
        return out

    def _commit(
        self, gathered: list[tuple[_Accum, bytes, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
    ) -> None:
        for acc, data, starts, ends, t_log, t_pub in gathered:
            self._add(acc, data, starts, ends, t_log, t_pub)

    def _add(
        self,
        acc: _Accum,
        data: bytes,
        starts: np.ndarray,
        ends: np.ndarray,
        t_log: np.ndarray,
        t_pub: np.ndarray,
    ) -> None:
        """Queue messages whose record bodies are data[starts[i]:ends[i]], with their times."""
        acc.t_log.append(t_log)
        acc.t_pub.append(t_pub)
        s = (starts + R.MSG_HEAD).tolist()
        e = ends.tolist()
        acc.raw += [data[a:b] for a, b in zip(s, e, strict=True)]
        acc.raw_bytes += int((ends - starts).sum())
        if acc.raw_bytes >= _BATCH_BYTES:
            self._decode(acc)

    def _decode(self, acc: _Accum) -> None:
        if not acc.raw:
            return
        cols, bad = decode_rows(acc.raw, acc.fields, acc.schema)
        acc.bad += [acc.decoded + i for i in bad]
        acc.decoded += len(acc.raw)
        for k, v in cols.items():
            acc.cols.setdefault(k, []).append(v)
        acc.raw, acc.raw_bytes = [], 0

    def _finish(self, acc: _Accum) -> dict[str, np.ndarray]:
        self._decode(acc)
        out: dict[str, np.ndarray] = {
            "t_log_ns": np.concatenate(acc.t_log) if acc.t_log else np.zeros(0, np.int64),
            "t_pub_ns": np.concatenate(acc.t_pub) if acc.t_pub else np.zeros(0, np.int64),
        }
        if acc.bad:  # (the columns hold the JSON objects only: drop the others' times too)
            keep = np.ones(len(out["t_log_ns"]), bool)
            keep[acc.bad] = False
            out = {k: v[keep] for k, v in out.items()}
        n = len(out["t_log_ns"])
        for k, parts in acc.cols.items():
            col = _concat(parts)
            if len(col) == n:
                out[k] = col
        return out


def _index_entries(body: bytes) -> np.ndarray:
    """A MessageIndex record body's (log time, record offset) pairs, as u64 rows; Corrupt for a bad length."""
    nbytes = int.from_bytes(body[2:6], "little")
    if nbytes % 16 or 6 + nbytes != len(body):
        raise R.Corrupt("message index length")
    return np.frombuffer(body, dtype="<u8", count=nbytes // 8, offset=6).reshape(-1, 2)


def _only_messages(data: bytes, indexes: Mapping[int, bytes]) -> bool:
    """Whether the messages the chunk's indexes list are all its records, back to back. Without a summary a
    chunk read by its indexes alone must hold nothing else: the mcap writer puts a Schema or Channel record in
    the open chunk and may close it there, and the record would be lost with every message it describes."""
    try:
        parts = [_index_entries(body)[:, 1] for body in indexes.values()]
    except R.Corrupt:
        return False
    offs = np.sort(np.concatenate(parts)).astype(np.int64) if parts else np.zeros(0, np.int64)
    if not len(offs) or offs[0] != 0 or int(offs[-1]) + R.RECORD_HEAD > len(data):
        return False
    arr = np.frombuffer(data, dtype=np.uint8)
    lengths = arr[offs[:, None] + np.arange(1, R.RECORD_HEAD)].copy().view("<u8").ravel().astype(np.int64)
    ends = offs + R.RECORD_HEAD + lengths
    return bool((ends[:-1] == offs[1:]).all()) and int(ends[-1]) == len(data)


#: opcodes a data section may hold at the top level (message indexes are read with their chunk)
_DATA_OPCODES = frozenset(
    {R.OP_HEADER, R.OP_SCHEMA, R.OP_CHANNEL, R.OP_MESSAGE, R.OP_CHUNK, R.OP_METADATA, R.OP_ATTACHMENT}
)

R_NAMES = {
    R.OP_HEADER: "header",
    R.OP_FOOTER: "footer",
    R.OP_SCHEMA: "schema",
    R.OP_CHANNEL: "channel",
    R.OP_MESSAGE: "message",
    R.OP_CHUNK: "chunk",
    R.OP_MESSAGE_INDEX: "message index",
    R.OP_METADATA: "metadata",
    R.OP_DATA_END: "data end",
}
