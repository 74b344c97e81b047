"""Crash-safe MCAP writer shared by the companion and the SITL plant.

Clock convention (:data:`asd_mav.mcaplog.topics.TIME_CONVENTION`, also in every file's ``session`` metadata),
enforced here: ``log_time`` is always the vehicle clock (ns since boot; simulated time for the SITL) that the
owner attaches with :meth:`SessionLog.use_vehicle_clock` (without one, the latest publish time given);
``publish_time`` is the message's own time in the same clock, or the log time where it has none; the wall
clock (ns since the UNIX epoch, at receipt/send/production) is the field ``_wall_ns`` of every message.

Topics and schemas live in :mod:`asd_mav.mcaplog.topics`: ``/mavlink/in/<NAME>`` and ``/mavlink/out/<NAME>``
for every MAVLink message received or sent (schemas from pymavlink's field types; a received message carries
its verdict, ``_verdict``), ``/events``, ``/controller``, ``/outcome``, ``/sitl/truth``, ``/sitl/stats``
(declared schemas). A topic without a declared schema gets one built from its first message with every number
a nullable number. Messages are strict JSON: NaN/Inf are written as ``null`` (Foxglove's parser rejects the
``NaN`` token). The ``session`` metadata record holds versions (asd-mav and its git commit, python,
pymavlink, numpy, scipy, control, mcap), the command line, start times and whatever the caller passes; the
flight record adds ``design``, ``autopilot`` and ``outcome`` records (:meth:`SessionLog.add_record`,
:meth:`SessionLog.record_outcome`).

Chunks are closed and the file flushed at least every ``flush_interval_ns`` (default 0.5 s), so a
SIGKILL loses at most the last second; a write error (a full disk) loses only the open chunk. Chunks are
small (64 KiB): a 64 KiB zstd chunk costs ≈ 0.6 ms to close where a 256 KiB one costs ≈ 3 ms (measured
here).

With ``process=True`` (the companion's log) the caller's thread only stamps each message (log time from the
vehicle clock, wall clock) and collects it as plain data; :meth:`SessionLog.hand_over` (called once per loop
iteration, writing every ``HAND_OVER_INTERVAL_NS``) passes the batch to a writer process through a pipe with
one non-blocking write, and that process serialises, compresses and flushes (:mod:`asd_mav.mcaplog.process`).
A full pipe never blocks the caller: the batch is dropped, counted (``dropped``) and the drop logged as a
``log_dropped`` event with the next batch that fits. With ``background=True`` the same happens on a writer
thread behind a bounded queue (whose serialisation holds the GIL against the caller's loop). Without either
(the SITL's log, tools) everything happens in the caller's thread, in order.

Logging is best effort with respect to the vehicle: a write error (disk full, file-size limit, I/O error) is
reported once through ``on_error``, logging stops, and ``close()`` cuts the file back to the last complete
chunk and ends it with a footer (no summary section), so ``mcap``'s readers read everything up to the error.
"""

from __future__ import annotations

import errno
import functools
import json
import math
import os
import platform
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from importlib import metadata as _importlib_metadata
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from mcap.data_stream import RecordBuilder
from mcap.records import DataEnd, Footer
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from asd_mav import __version__
from asd_mav.mcaplog import process as P
from asd_mav.mcaplog import topics as T
from asd_mav.timebase import Clock, SystemClock

PROFILE = ""  # plain JSON messages, no ROS profile
TIME_CONVENTION = T.TIME_CONVENTION

#: Fixed schema of ``/events``: extra fields travel as a nested object (Foxglove's Raw Messages panel shows
#: them, and plot paths such as ``/events.fields.reason`` work), not as an opaque string.
EVENTS_SCHEMA: dict[str, Any] = T.DECLARED_SCHEMAS[T.EVENTS]

#: what a :meth:`SessionLog.write_built_many` builder gives per message: ``(topic, payload,
#: publish_time_ns)``, or with the message's own wall time (ns) as a fourth element
BuiltRecord = tuple[str, Mapping[str, Any], int | None] | tuple[str, Mapping[str, Any], int | None, int]


@functools.cache
def git_commit() -> str:
    """The git commit of the asd-mav source tree (``+dirty`` if it has uncommitted changes), or
    ``"unknown"`` outside a git checkout (an installed wheel)."""
    here = Path(__file__).resolve().parents[2]
    if not (here / ".git").exists():
        return "unknown"
    try:
        head = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "") if head else "unknown"


def library_versions() -> dict[str, str]:
    """Versions of asd-mav and the libraries that shape a session's numbers, for the metadata record."""
    out = {"asd-mav": __version__, "asd-mav-commit": git_commit(), "python": sys.version.split()[0]}
    for dist in ("pymavlink", "numpy", "scipy", "control", "mcap"):
        try:
            out[dist] = _importlib_metadata.version(dist)
        except _importlib_metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def infer_json_schema(sample: Mapping[str, Any], title: str) -> dict[str, Any]:
    """A JSON Schema (draft 2020-12) for a topic with no declared schema, from ``sample``'s fields: every
    number (int or float) a nullable number, so later values of either kind, or NaN, still validate."""
    return T.object_schema(title, {k: _schema_of(v) for k, v in sample.items()})


def channel_schema(topic: str, sample: Mapping[str, Any]) -> dict[str, Any]:
    """The schema a channel is registered with: the declared one (:func:`topics.declared_schema`), plus
    any field of ``sample`` it does not declare (inferred), or all inferred for an undeclared topic."""
    declared = T.declared_schema(topic)
    inferred = infer_json_schema(sample, topic.strip("/").replace("/", ".") or "root")
    if declared is None:
        return inferred
    return {**declared, "properties": {**inferred["properties"], **declared["properties"]}}


def _schema_of(v: Any) -> dict[str, Any]:
    if isinstance(v, bool):
        return {"type": "boolean"}
    if isinstance(v, int | float):
        return T.NUMBER
    if isinstance(v, str):
        return {"type": "string"}
    if isinstance(v, list | tuple):
        return {"type": "array", "items": _schema_of(v[0]) if v else {}}
    if isinstance(v, Mapping):
        return {"type": "object", "properties": {k: _schema_of(x) for k, x in v.items()}}
    if v is None:
        return {}
    raise TypeError(f"cannot log a value of type {type(v).__name__}")


class _UnbufferedFile:
    """A file written with ``os.write`` and nothing buffered in between: after a failed write, no stale
    bytes wait in a buffer, and the file can be cut back to a known good offset."""

    def __init__(self, path: Path, exclusive: bool) -> None:
        mode = os.O_EXCL if exclusive else os.O_TRUNC
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | mode, 0o644)
        self._pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            self._pos += n
            view = view[n:]
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing is buffered here."""

    def close(self) -> None:
        if self.fd >= 0:
            fd, self.fd = self.fd, -1
            os.close(fd)


def _error_text(exc: OSError) -> str:
    name = errno.errorcode.get(exc.errno or 0, "")
    return f"{name + ': ' if name else ''}{exc.strerror or exc}"


class SessionLog:
    """One MCAP file for one process's session. A context manager; ``close()`` is safe twice.

    With ``exclusive`` a path that exists is refused (``FileExistsError``). ``on_error(text)`` is called
    once, on the first write error; after it nothing more is logged and ``error`` holds the text.
    """

    def __init__(
        self,
        path: str | Path | IO[bytes],
        *,
        metadata: Mapping[str, Any],
        clock: Clock | None = None,
        flush_interval_ns: int = 500_000_000,
        chunk_size_bytes: int = 64 * 1024,
        compression: CompressionType = CompressionType.ZSTD,
        on_error: Callable[[str], None] | None = None,
        exclusive: bool = False,
        background: bool = False,
        queue_max_items: int = 50_000,
        process: bool = False,
    ) -> None:
        self._clock: Clock = clock or SystemClock()
        self._on_error = on_error
        self.error: str | None = None
        self._raw: _UnbufferedFile | None = None
        self._good_offset = 0  # the file's length after the last complete record
        self._vehicle_clock: Callable[[], int] | None = None
        self._vehicle_unit_ns = 1
        self._latest_pub_ns = 0
        #: whether MAVLink traffic is written (False: a log that keeps only its publish times, so the logging
        #: of a message takes nothing of it but its time: ``mcaplog.mavlink.log_mavlink``)
        self.logs_traffic = True
        #: messages dropped because the writer's queue (thread) or pipe (process) was full
        self.dropped = 0
        self._dropped_logged = 0
        self._proc: P.WriterProcess | None = None
        if process:
            if not isinstance(path, str | Path):
                raise TypeError("a log written by a writer process needs a path")
            self.path = Path(path)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            _UnbufferedFile(self.path, exclusive).close()  # FileExistsError here, as inline
            self._closed = False
            self._queue: deque[tuple[Any, ...]] | None = None
            self._thread: threading.Thread | None = None
            meta = {**self._session_meta(), **metadata}
            header = (self.path, meta, flush_interval_ns, chunk_size_bytes, compression.name)
            self._proc = P.WriterProcess(header, self._failed)
            return
        if isinstance(path, str | Path):
            self.path = Path(path)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._raw = _UnbufferedFile(self.path, exclusive)
            self._file: IO[bytes] = self._raw  # type: ignore[assignment]
            self._owns_file = True
        else:  # a binary file object (io.BytesIO in tests): written and flushed, left open on close()
            self.path = Path(getattr(path, "name", "<stream>"))
            self._file = path
            self._owns_file = False
        self._writer = Writer(self._file, chunk_size=chunk_size_bytes, compression=compression)
        self._writer.start(profile=PROFILE, library=f"asd-mav {__version__}")
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._flush_interval_ns = flush_interval_ns
        self._last_flush_ns = self._clock.monotonic_ns()
        self._closed = False
        meta = self._session_meta()
        meta.update(metadata)
        try:
            self._writer.add_metadata("session", {k: _meta_str(v) for k, v in meta.items()})
            self._file.flush()
        except BaseException:
            self._drop()
            raise
        self._good_offset = self._file.tell()
        self._queue = None
        self._queue_max = queue_max_items
        self._thread = None
        if background:
            self._queue = deque()
            self._thread = threading.Thread(target=self._drain, name="mcap-writer", daemon=True)
            self._thread.start()

    def _session_meta(self) -> dict[str, Any]:
        return {
            "asd_mav_version": __version__,
            "python": sys.version.split()[0],
            "platform": platform.platform(),
            "argv": sys.argv,
            "versions": library_versions(),
            "asd_mav_commit": git_commit(),
            "start_wall_ns": self._clock.wall_ns(),
            "start_monotonic_ns": self._clock.monotonic_ns(),
            "time_convention": TIME_CONVENTION,
        }

    def _drop(self) -> None:
        """The file could not even be started: close it and leave no empty or partial file behind."""
        self._closed = True
        if self._raw is not None:
            self._raw.close()
            self.path.unlink(missing_ok=True)

    @property
    def writer_pid(self) -> int | None:
        """The writer process's id (``process=True``), else None."""
        return self._proc.pid if self._proc is not None else None

    def use_vehicle_clock(self, now: Callable[[], int], *, unit_ns: int = 1) -> None:
        """Take every message's log time from ``now() * unit_ns``: the vehicle's clock since its boot (the
        SITL's simulated time in ns; the companion's latest accepted vehicle time in µs, ``unit_ns=1000``)."""
        self._vehicle_clock = now
        self._vehicle_unit_ns = unit_ns

    def vehicle_time_ns(self) -> int:
        """The log time of a message written now (see the module docstring)."""
        clock = self._vehicle_clock
        return clock() * self._vehicle_unit_ns if clock is not None else self._latest_pub_ns

    def write(
        self,
        topic: str,
        payload: Mapping[str, Any],
        *,
        publish_time_ns: int | None = None,
        wall_ns: int | None = None,
    ) -> None:
        """Log one JSON message on ``topic`` (publish time in ns since boot; wall clock now unless given);
        registers the channel on first use."""
        if self._closed:
            return
        log_ns, wall = self._stamp(publish_time_ns, wall_ns)
        if self._queue is not None or self._proc is not None:
            self._put((_WRITE, topic, payload, publish_time_ns, log_ns, wall))
        else:
            self._write_payload(topic, payload, publish_time_ns, log_ns, wall)

    def write_built(
        self,
        topic: str,
        build: Callable[[Any], Mapping[str, Any]],
        source: Any,
        *,
        publish_time_ns: int | None = None,
        wall_ns: int | None = None,
    ) -> None:
        """:meth:`write` of ``build(source)``, built by the writer thread or process when there is one
        (``source`` must not change afterwards; for a process, ``build`` and ``source`` must pickle): the
        MAVLink messages in and out, whose field dicts cost the loop time."""
        if self._closed:
            return
        log_ns, wall = self._stamp(publish_time_ns, wall_ns)
        if self._proc is not None:  # the builder by name: the writer process looks it up
            self._put((_BUILD, topic, P.callable_name(build), source, publish_time_ns, log_ns, wall))
        elif self._queue is not None:
            self._put((_BUILD, topic, build, source, publish_time_ns, log_ns, wall))
        else:
            self._write_built(topic, build, source, publish_time_ns, log_ns, wall)

    def _write_built(
        self, topic: str, build: Callable[[Any], Any], source: Any, pub_ns: int | None, log_ns: int, wall: int
    ) -> None:
        payload = self._built(build, source, pub_ns, log_ns, wall)
        if payload is not None:
            self._write_payload(topic, payload, pub_ns, log_ns, wall)

    def _write_built_many(self, build: Callable[[Any], Any], source: Any, log_ns: int, wall: int) -> None:
        records = self._built(build, source, None, log_ns, wall)
        if records is not None:
            self._write_many(records, log_ns, wall)

    def _built(
        self, build: Callable[[Any], Any], source: Any, pub_ns: int | None, log_ns: int, wall: int
    ) -> Any:
        """``build(source)``, or None after an ``/events`` record of why it failed: a builder's error loses
        its own item, never the rest of the log (nor, inline, the caller's loop)."""
        try:
            return build(source)
        except Exception as exc:
            name = getattr(build, "__qualname__", repr(build))
            text = f"a record built by {name} was left out: {type(exc).__name__}: {exc}"
            self._write_payload(
                T.EVENTS, event_payload("log_build_error", text, {"builder": name}), pub_ns, log_ns, wall
            )
            return None

    def write_built_many(
        self,
        build: Callable[[Any], Iterable[BuiltRecord]],
        source: Any,
        *,
        wall_ns: int | None = None,
    ) -> None:
        """Log every ``(topic, payload, publish_time_ns[, wall_ns])`` of ``build(source)``, built where the
        log writes (as :meth:`write_built`; ``build`` a module-level function): a loop iteration's datagrams,
        decoded there from their bytes. All of them get the log time of now (the vehicle clock's), and their
        own wall time or else ``wall_ns`` (default: now)."""
        if self._closed:
            return
        log_ns, wall = self.vehicle_time_ns(), self._clock.wall_ns() if wall_ns is None else wall_ns
        if self._proc is not None:
            self._put((_BUILD_MANY, P.callable_name(build), source, log_ns, wall))
        elif self._queue is not None:
            self._put((_BUILD_MANY, build, source, log_ns, wall))
        else:
            self._write_built_many(build, source, log_ns, wall)

    def _write_many(self, records: Iterable[BuiltRecord], log_ns: int, wall: int) -> None:
        for rec in records:
            self.note_publish_time(rec[2])
            self._write_payload(rec[0], rec[1], rec[2], log_ns, rec[3] if len(rec) > 3 else wall)

    def _stamp(self, publish_time_ns: int | None, wall_ns: int | None) -> tuple[int, int]:
        """A message's log time (vehicle clock, ns) and wall time, read when it is logged."""
        self.note_publish_time(publish_time_ns)
        return self.vehicle_time_ns(), self._clock.wall_ns() if wall_ns is None else wall_ns

    def note_publish_time(self, publish_time_ns: int | None) -> None:
        """A message's publish time (ns since boot), the log time without a vehicle clock once it is later."""
        if publish_time_ns is not None and publish_time_ns > self._latest_pub_ns:
            self._latest_pub_ns = publish_time_ns

    def _put(self, item: tuple[Any, ...]) -> None:
        proc = self._proc
        if proc is not None:
            proc.add(item)
            if len(proc.fresh) >= SEAL_ITEMS:  # a caller that logs much between two hand_over()s
                self.dropped += proc.seal()
                if proc.parts_bytes >= HAND_OVER_BYTES:
                    self._send()
            return
        q = self._queue
        assert q is not None
        if len(q) < self._queue_max:
            q.append(item)  # atomic, no lock and no wake-up: the writer thread looks every DRAIN_SLEEP_S
        else:
            self.dropped += 1

    def _write_payload(
        self, topic: str, payload: Mapping[str, Any], pub_ns: int | None, log_ns: int, wall: int
    ) -> None:
        try:
            data = _dumps(payload)
        except ValueError:  # NaN/Inf are not JSON (Foxglove could not parse the message): log them as null
            data = _dumps(_finite_or_none(payload))
        self._add(topic, data, payload, pub_ns, log_ns, wall)

    def write_encoded(
        self,
        topic: str,
        data: bytes,
        *,
        sample: Mapping[str, Any],
        publish_time_ns: int | None = None,
        wall_ns: int | None = None,
    ) -> None:
        """Log one already-encoded strict-JSON object (bulk tools, benchmarks); ``sample`` gives the schema's
        undeclared fields if the channel is new. Same timing and flushing as :meth:`write`; the caller
        vouches for ``data``."""
        if self._closed:
            return
        log_ns, wall = self._stamp(publish_time_ns, wall_ns)
        if self._queue is not None or self._proc is not None:
            self._put((_ENCODED, topic, data, sample, publish_time_ns, log_ns, wall))
        else:
            self._add(topic, data, sample, publish_time_ns, log_ns, wall)

    def _add(
        self, topic: str, data: bytes, sample: Mapping[str, Any], pub_ns: int | None, log_ns: int, wall: int
    ) -> None:
        if self._closed:
            return
        try:
            chan = self._channels.get(topic)
            if chan is None:
                chan = self._register(topic, sample)
            seq = self._seq[topic] = self._seq[topic] + 1
            self._writer.add_message(
                channel_id=chan,
                log_time=log_ns,
                data=_with_wall(data, wall),
                publish_time=log_ns if pub_ns is None else pub_ns,
                sequence=seq & 0xFFFFFFFF,
            )
        except OSError as exc:  # a chunk filled up and its write failed
            self._failed(exc)
            return
        # the Writer writes whole records (a full chunk with its message indexes), so after a call that did
        # not fail the file ends on a record boundary: a later write error cuts back to here, not further
        self._good_offset = self._file.tell()
        self.counts[topic] += 1
        if self._queue is None:
            mono = self._clock.monotonic_ns()
            if mono - self._last_flush_ns >= self._flush_interval_ns:
                self.flush(mono)

    def add_record(self, name: str, record: Mapping[str, Any]) -> None:
        """A metadata record ``name`` (values as JSON strings): the flight record's ``design``,
        ``autopilot`` (identity, negotiated rates) and ``outcome``."""
        if self._closed:
            return
        if self._queue is not None or self._proc is not None:
            self._put((_RECORD, name, record))
            return
        self._add_record(name, record)

    def _add_record(self, name: str, record: Mapping[str, Any]) -> None:
        if self._closed:
            return
        try:
            self._writer.add_metadata(name, {k: _meta_str(v) for k, v in record.items()})
            self._file.flush()
        except OSError as exc:
            self._failed(exc)
            return
        self._good_offset = self._file.tell()

    def record_outcome(self, kind: str, text: str, *, exit_code: int, phase: str, sim_time_s: float) -> None:
        """The flight's outcome: one ``/outcome`` message and the ``outcome`` metadata record."""
        rec = {"kind": kind, "text": text, "exit_code": exit_code, "phase": phase, "sim_time_s": sim_time_s}
        self.write(T.OUTCOME, rec)
        self.add_record("outcome", rec)

    def event(self, kind: str, text: str, *, publish_time_ns: int | None = None, **fields: Any) -> None:
        """Log an event (mode, arming, failsafe, warning, rejected input) on ``/events``."""
        if self._closed:
            return
        if self._queue is None and self._proc is None:
            self.write(T.EVENTS, event_payload(kind, text, fields), publish_time_ns=publish_time_ns)
            return
        log_ns, wall = self._stamp(publish_time_ns, None)
        if self._proc is not None:  # JSON-safe (enums, paths as text): what the pipe carries
            self._put((_WRITE, T.EVENTS, event_payload(kind, text, fields), publish_time_ns, log_ns, wall))
            return
        self._put((_EVENT, kind, text, fields, publish_time_ns, log_ns, wall))

    def flush(self, mono_ns: int | None = None) -> None:
        """Close the open chunk and push everything written so far to the operating system (background: on
        the writer thread, soon)."""
        if self._closed:
            return
        if self._proc is not None:
            self._put((_FLUSH,))
            self._send()
            return
        if self._queue is not None and threading.current_thread() is not self._thread:
            self._put((_FLUSH,))
            return
        # mcap's Writer has no public flush; closing the chunk is what makes the data readable after a crash.
        self._last_flush_ns = self._clock.monotonic_ns() if mono_ns is None else mono_ns
        try:
            getattr(self._writer, "_Writer__finalize_chunk")()  # noqa: B009
            self._file.flush()
        except OSError as exc:
            self._failed(exc)
            return
        self._good_offset = self._file.tell()

    def flush_if_due(self) -> None:
        """:meth:`flush` if ``flush_interval_ns`` has passed since the last one (nothing new to write)."""
        mono = self._clock.monotonic_ns()
        if mono - self._last_flush_ns >= self._flush_interval_ns:
            self.flush(mono)

    def hand_over(self) -> None:
        """Pass what was logged to the writer process once ``HAND_OVER_INTERVAL_NS`` has passed since the
        last hand-over, without blocking (the control loop calls it once per iteration, after its setpoint is
        out); inline or with a thread: nothing to do."""
        proc = self._proc
        if proc is None or self._closed:
            return
        self.dropped += proc.seal()
        now = self._clock.monotonic_ns()
        if now - proc.last_send_ns >= HAND_OVER_INTERVAL_NS or proc.parts_bytes >= HAND_OVER_BYTES:
            self._send(now)

    def _send(self, now_ns: int | None = None) -> None:
        proc = self._proc
        assert proc is not None
        told = self._tell_drops() if proc.pending is None else 0
        self.dropped += proc.seal()  # (the drop event with the rest)
        lost = proc.send(self._clock.monotonic_ns() if now_ns is None else now_ns)
        if told and lost:  # the event went with the batch that did not fit: told with a later one
            lost -= 1
            self._dropped_logged -= told
        self.dropped += lost

    def _tell_drops(self) -> int:
        """Append a ``log_dropped`` event for the drops not yet logged (process mode); how many it tells."""
        proc = self._proc
        n = self.dropped - self._dropped_logged
        if proc is None or n == 0:
            return 0
        self._dropped_logged = self.dropped
        ev = event_payload("log_dropped", f"{n} messages dropped: the log's pipe was full", {"dropped": n})
        proc.add((_WRITE, T.EVENTS, ev, None, self.vehicle_time_ns(), self._clock.wall_ns()))
        return n

    def do_batch(self, batch: list[tuple[Any, ...]]) -> None:
        """Write a batch of work items handed over by a :meth:`hand_over` (the writer process's side)."""
        for item in batch:
            self._do(item)

    def _failed(self, exc: OSError | str) -> None:
        """The first write error: stop logging, say so once (the caller's flight goes on). A str: the writer
        process's own report."""
        if self.error is not None:
            return
        self._closed = True
        self.error = (
            exc
            if isinstance(exc, str)
            else f"log {self.path}: write failed ({_error_text(exc)}); logging stopped, the file keeps what "
            "was written before"
        )
        if self._on_error is not None:
            self._on_error(self.error)

    def close(self) -> None:
        """Write the summary and close the file; safe to call more than once.

        After a write error: cut the file back to the end of the last complete record (a chunk or a metadata
        record) and end it with a footer; what is lost is the open chunk (≤ ``chunk_size_bytes``)."""
        if self._proc is not None:
            if not self._closed:
                self.dropped += self._proc.seal()  # (counted before the drops are told)
                self._tell_drops()  # close() writes the rest blocking (bounded): it fits
            self._closed = True
            self._proc.close()
            return
        self._stop_thread()
        if self._raw is not None and self._raw.fd < 0:
            return
        if self.error is not None:
            self._end_after_error()
            return
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        except OSError as exc:
            self._failed(exc)
            self._end_after_error()
            return
        finally:
            if self._owns_file:
                self._file.close()
            else:
                self._file.flush()

    # ------------------------------------------------------------------ the writer thread (background)

    def _drain(self) -> None:
        """The writer thread: every queued item in order; a flush at least every ``flush_interval_ns``."""
        q = self._queue
        assert q is not None
        while True:
            if not q:
                time.sleep(DRAIN_SLEEP_S)
                mono = self._clock.monotonic_ns()
                if mono - self._last_flush_ns >= self._flush_interval_ns:
                    self.flush(mono)
                continue
            item = q.popleft()
            if item[0] == _STOP:
                return
            try:
                self._do(item)
            except Exception as exc:  # never let the thread die silently: the log stops, the flight goes on
                self._failed(OSError(errno.EIO, f"{type(exc).__name__}: {exc}"))
            if self.dropped != self._dropped_logged and len(q) < self._queue_max:
                n, self._dropped_logged = self.dropped - self._dropped_logged, self.dropped
                self._write_payload(
                    T.EVENTS,
                    event_payload(
                        "log_dropped", f"{n} messages dropped: the log's queue was full", {"dropped": n}
                    ),
                    None,
                    self._latest_pub_ns,
                    self._clock.wall_ns(),
                )

    def _do(self, item: tuple[Any, ...]) -> None:
        kind = item[0]
        if kind == _WRITE:
            self._write_payload(*item[1:])
        elif kind == _ENCODED:
            self._add(*item[1:])
        elif kind == _BUILD:
            _, topic, build, source, pub, log_ns, wall = item
            if isinstance(build, str):
                build = P.resolve(build)
            self._write_built(topic, build, source, pub, log_ns, wall)
        elif kind == _BUILD_MANY:
            _, build, source, log_ns, wall = item
            if isinstance(build, str):
                build = P.resolve(build)
            self._write_built_many(build, source, log_ns, wall)
        elif kind == _EVENT:
            _, ekind, text, fields, pub, log_ns, wall = item
            self._write_payload(T.EVENTS, event_payload(ekind, text, fields), pub, log_ns, wall)
        elif kind == _RECORD:
            self._add_record(*item[1:])
        if kind == _FLUSH:
            self.flush()
        else:
            mono = self._clock.monotonic_ns()
            if mono - self._last_flush_ns >= self._flush_interval_ns:
                self.flush(mono)

    def _stop_thread(self) -> None:
        """Let the writer thread write everything queued, then end it (bounded wait)."""
        thread, q = self._thread, self._queue
        if thread is None or q is None or not thread.is_alive():
            return
        q.append((_STOP,))
        thread.join(CLOSE_WAIT_S)

    def _end_after_error(self) -> None:
        raw = self._raw
        if raw is None or raw.fd < 0:
            return
        tail = RecordBuilder()
        DataEnd(0).write(tail)
        Footer(0, 0, 0).write(tail)
        end = tail.end() + MCAP0_MAGIC
        try:
            os.ftruncate(raw.fd, self._good_offset)
            os.pwrite(raw.fd, end, self._good_offset)
        except OSError:
            pass  # the data before the error is still there; a reader without a footer reads it linearly
        finally:
            raw.close()

    def __enter__(self) -> SessionLog:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _register(self, topic: str, sample: Mapping[str, Any]) -> int:
        schema = channel_schema(topic, sample)
        sid = self._writer.register_schema(
            name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
        )
        chan: int = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        self._channels[topic] = chan
        self._seq[topic] = 0
        self.counts[topic] = 0
        return chan


def writer_process_main() -> int:
    """The program of a log's writer process (:data:`asd_mav.mcaplog.process.ENTRY`)."""
    return P.serve(SessionLog)


# the writer thread's or process's work items (the first element of each queued tuple; picklable)
_WRITE, _ENCODED, _BUILD, _EVENT, _RECORD, _FLUSH, _STOP, _BUILD_MANY = range(8)
#: the writer process gets the batch this often (ns; :meth:`SessionLog.hand_over`): a SIGKILL loses at most
#: this much more than the writer's own ``flush_interval_ns``, and at 500 Hz fewer than 1 % of the loop's
#: iterations pay for a pipe write
HAND_OVER_INTERVAL_NS = 250_000_000
#: a batch this large (bytes) is handed over at once, without waiting for the interval
HAND_OVER_BYTES = 256 * 1024
#: messages collected without a hand_over() that are marshalled together (a caller logging outside a loop)
SEAL_ITEMS = 64
#: how long close() waits for the writer thread to write what is queued (s)
CLOSE_WAIT_S = 30.0
#: the writer thread looks at its queue this often (s): batches, no wake-up per message for the loop to pay
DRAIN_SLEEP_S = 0.005


def event_payload(kind: str, text: str, fields: Mapping[str, Any]) -> dict[str, Any]:
    """An ``/events`` payload; non-JSON field values (enums, paths, NaN) as their str()/null."""
    try:
        json.dumps(fields, allow_nan=False)
        extra: Mapping[str, Any] = fields
    except (TypeError, ValueError):
        extra = json.loads(json.dumps(_finite_or_none(fields), default=str))
    return {"kind": kind, "text": text, "fields": extra}


#: one encoder for every message: json.dumps with options would build a new JSONEncoder per call
_ENCODE = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode


def _dumps(payload: Mapping[str, Any]) -> bytes:
    return _ENCODE(payload).encode()


def _with_wall(data: bytes, wall_ns: int) -> bytes:
    """``data`` (a JSON object) with the wall-clock field appended."""
    if data == b"{}":
        return b'{"%s":%d}' % (T.WALL_FIELD.encode(), wall_ns)
    return b'%s,"%s":%d}' % (data[:-1], T.WALL_FIELD.encode(), wall_ns)


def _finite_or_none(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, Mapping):
        return {k: _finite_or_none(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite_or_none(x) for x in v]
    return v


def _meta_str(v: Any) -> str:
    return v if isinstance(v, str) else json.dumps(v, default=str)
