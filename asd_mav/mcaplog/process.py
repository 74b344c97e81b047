"""The log's writer process: MCAP serialisation, compression and flushes off the caller's process.

``SessionLog(path, process=True)`` (the companion's log) starts :func:`serve` in a new Python process with a
pipe on its stdin. The caller's thread stamps each message (log time, wall clock), collects it as plain data
(a tuple: a loop iteration's datagrams as their bytes, the ``/controller`` record as its row of values),
marshals each loop iteration's items together (:meth:`WriterProcess.seal`: one marshal call a step, where one
a message cost the loop 5–10 µs each on its cold caches) and hands the batch over every
``HAND_OVER_INTERVAL_NS`` (0.25 s): one non-blocking ``write``. The process builds the JSON, writes the MCAP
file with an inline :class:`~asd_mav.mcaplog.writer.SessionLog` (so every behaviour of the inline writer
holds: chunk flushes every ``flush_interval_ns``, cut back to the last good chunk and a footer after a write
error) and reports a write error as one line on its stdout. It ends the file (summary and footer) when its
pipe closes, whether the caller closed the log or died (SIGKILL): what is lost is what was not yet handed
over, ≤ 0.25 s.

It ignores SIGINT/SIGTERM/SIGHUP and runs in its own session (a Ctrl-C or a kill of the caller's process group
must not end the file before the caller lands). It never competes with the control loop for a core when the
loop needs one: it runs under SCHED_BATCH (never the caller's SCHED_FIFO; a batch task does not preempt a
task that is running when it wakes), niced, and it is not woken by the caller's writes: it looks at the pipe
every ``POLL_S`` and takes everything there (measured: woken per write, it preempted the loop after every
hand-over, +150 µs a step on a loaded 2-core machine).

Frames on the pipe: a 4-byte little-endian length and ``marshal`` objects back to back, each a list of work
items (plain numbers, strings, bytes, lists, tuples, dicts, as logged; marshal takes them in about half
pickle's time, and both ends run the same interpreter). A payload built in the writer names its builder
(:func:`callable_name`). The first frame is the header: ``(path, metadata, flush_interval_ns,
chunk_size_bytes, compression)``, as a pickle.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import functools
import importlib
import io
import marshal
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

FRAME = struct.Struct("<I")
READY = b"ready\n"
ERROR = b"error "  # + one line of text
NICE = 5  # the writer's niceness: below the control loop, which it must not preempt
POLL_S = 0.01  # the writer looks at its pipe this often (s): ≈ 5 of the loop's hand-overs at 500 Hz
PIPE_SIZE_BYTES = 1 << 20  # asked of the kernel for the pipe: ≈ 2 s of the companion's log at 500 Hz
F_SETPIPE_SZ = 1031  # fcntl command (Linux)
#: the writer process's program: an inline SessionLog fed by :func:`serve`
ENTRY = "import sys; from asd_mav.mcaplog.writer import writer_process_main; sys.exit(writer_process_main())"
START_WAIT_S = 30.0  # how long the caller waits for the writer to start the file (imports, git, metadata)
CLOSE_WAIT_S = 30.0  # how long close() waits for the writer to write what it was handed and end the file
STATUS_EVERY = 16  # hand-overs between two looks at the writer's status line (one syscall each)
#: marshal's format on the pipe: 2 has no references between objects, so no table of them is built per
#: call (a step's items marshal in ≈ 25 % less time, and the tail is shorter; ≈ 20 % more bytes)
MARSHAL_VERSION = 2


def header_frame(header: tuple[Any, ...]) -> bytes:
    """The pipe's first frame: the header, as a pickle (the work items' frames: ``WriterProcess._frame``)."""
    data = pickle.dumps(header, protocol=5)
    return FRAME.pack(len(data)) + data


def frame_items(data: bytes) -> list[Any]:
    """The work items of a frame's body (marshal objects back to back, each a list of items)."""
    f = io.BytesIO(data)
    out: list[Any] = []
    while f.tell() < len(data):
        out += marshal.load(f)
    return out


def _marshals(item: Any) -> bool:
    """Whether marshal can write ``item`` (a caller's bug if not: a type it does not know)."""
    try:
        marshal.dumps(item, MARSHAL_VERSION)
    except ValueError:
        return False
    return True


@functools.cache
def callable_name(fn: Callable[..., Any]) -> str:
    """``module:qualname`` of a module-level function, to name it on the pipe."""
    return f"{fn.__module__}:{fn.__qualname__}"


@functools.cache
def resolve(name: str) -> Any:
    """The module-level object named by ``module:qualname``."""
    module, _, qualname = name.partition(":")
    return getattr(importlib.import_module(module), qualname)


class WriterProcess:
    """The caller's side: the process, its pipe, the items being collected (``fresh``, then ``parts``) and
    the part of a frame the pipe could not take yet (``pending``). ``on_error(text)`` is told of the writer's
    first error (its write error, or its end)."""

    def __init__(self, header: tuple[Any, ...], on_error: Callable[[str], None]) -> None:
        self.path = header[0]
        self._on_error = on_error
        #: the work items collected since the last :meth:`seal` (a loop iteration's: it seals once a step)
        self.fresh: list[tuple[Any, ...]] = []
        #: the sealed lists of work items since the last hand-over, marshalled; their bytes and item count
        self.parts: list[bytes] = []
        self.parts_bytes = 0
        self.parts_items = 0
        self.last_send_ns = 0
        self.pending: memoryview | None = None
        self._sends = 0
        self.dead = False
        self._proc = subprocess.Popen(
            [sys.executable, "-c", ENTRY],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            start_new_session=True,  # a signal to the caller's process group does not end the file early
        )
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._in = self._proc.stdin.fileno()
        self._out = self._proc.stdout.fileno()
        try:
            os.write(self._in, header_frame(header))
            line = self._start_line()
        except BaseException:
            self._proc.kill()
            self._proc.wait()
            raise
        if line != READY:
            self._proc.kill()
            self._proc.wait()
            text = line[len(ERROR) :].decode(errors="replace").strip() if line.startswith(ERROR) else ""
            raise OSError(errno.EIO, text or f"the log writer process did not start ({line!r})")
        with contextlib.suppress(OSError):  # else the default (64 KiB): ≈ 0.2 s
            fcntl.fcntl(self._in, F_SETPIPE_SZ, PIPE_SIZE_BYTES)
        os.set_blocking(self._in, False)
        os.set_blocking(self._out, False)

    @property
    def pid(self) -> int:
        return self._proc.pid

    def _start_line(self) -> bytes:
        deadline = time.monotonic() + START_WAIT_S
        line = b""
        while not line.endswith(b"\n"):
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._out], [], [], left)[0]:
                return b"timeout"
            chunk = os.read(self._out, 4096)
            if not chunk:
                return line or b"exited"
            line += chunk
        return line

    def add(self, item: tuple[Any, ...]) -> None:
        """Collect one work item (kept as it is until :meth:`seal`: it must not change before)."""
        self.fresh.append(item)

    def seal(self) -> int:
        """Marshal the items collected since the last seal as one list: one marshal call a loop iteration,
        not one a message, and no batch-sized one at the hand-over (≈ 2.5 µs an item, 2 ms for a 0.25 s
        batch: a sample late). Returns how many were left out because marshal cannot write them (a caller's
        bug: those messages only)."""
        fresh = self.fresh
        if not fresh:
            return 0
        self.fresh = []
        bad = 0
        try:
            data = marshal.dumps(fresh, MARSHAL_VERSION)
        except ValueError:
            good = [item for item in fresh if _marshals(item)]
            bad = len(fresh) - len(good)
            data = marshal.dumps(good, MARSHAL_VERSION)
        self.parts.append(data)
        self.parts_bytes += len(data)
        self.parts_items += len(fresh) - bad
        return bad

    def _frame(self) -> memoryview:
        """The sealed items as one frame (the parts are emptied)."""
        data = memoryview(FRAME.pack(self.parts_bytes) + b"".join(self.parts))
        self._clear()
        return data

    def _clear(self) -> None:
        self.parts.clear()
        self.parts_bytes = 0
        self.parts_items = 0

    def send(self, now_ns: int) -> int:
        """Write the sealed parts to the pipe as one frame, never blocking; returns the number of items
        dropped (the pipe still held part of an earlier frame, or took none of this one). ``now_ns``:
        monotonic, the time of this hand-over."""
        self._sends += 1
        self.last_send_ns = now_ns
        if self._sends % STATUS_EVERY == 0:
            self._read_status()
        n = self.parts_items
        if self.dead:
            self._clear()
            return 0
        if self.pending is not None and not self._write(self.pending):
            self._clear()
            return n
        if not self.parts:
            return 0
        if not self._write(self._frame()) and self.pending is None:
            return n  # nothing of it went: dropped whole
        return 0

    def _write(self, data: memoryview) -> bool:
        """Write ``data`` without blocking; False if some is left (kept in ``pending`` if part went)."""
        try:
            n = os.write(self._in, data)
        except BlockingIOError:
            n = 0
        except OSError as exc:  # EPIPE: the writer died
            self._ended(f"the log writer process ended ({os.strerror(exc.errno or errno.EPIPE)})")
            return False
        if n == len(data):
            self.pending = None
            return True
        if n or self.pending is not None:
            self.pending = data[n:]
        return False

    def _read_status(self) -> None:
        try:
            text = os.read(self._out, 65536)
        except BlockingIOError:
            return
        except OSError:
            text = b""
        if not text and not self.dead:
            self._ended(f"the log writer process ended (exit status {self._proc.poll()})")
        self._status(text)

    def _status(self, text: bytes) -> None:
        for line in text.splitlines():
            if line.startswith(ERROR):
                self._on_error(line[len(ERROR) :].decode(errors="replace"))

    def _ended(self, why: str) -> None:
        self.dead = True
        self._on_error(f"log {self.path}: {why}; logging stopped, the file keeps what it had written")

    def close(self) -> None:
        """Hand over the rest (bounded wait), close the pipe, wait for the writer to end the file; safe
        twice."""
        proc = self._proc
        if proc.stdin is None or proc.stdin.closed:
            return
        deadline = time.monotonic() + CLOSE_WAIT_S
        rest = [self.pending] if self.pending is not None else []
        self.seal()
        if self.parts:
            rest.append(self._frame())
        for data in rest:
            while data and not self.dead and time.monotonic() < deadline:
                select.select([], [self._in], [], max(0.0, deadline - time.monotonic()))
                try:
                    data = data[os.write(self._in, data) :]
                except BlockingIOError:
                    continue
                except OSError:
                    break
        self.pending = None
        proc.stdin.close()
        try:
            proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        os.set_blocking(self._out, True)
        assert proc.stdout is not None
        tail = proc.stdout.read()
        proc.stdout.close()
        if not self.dead:
            self._status(tail)
            if proc.returncode not in (0, 3):
                self._ended(f"the log writer process exited with status {proc.returncode}")


def _detach() -> None:
    """Not ended by the caller's signals; normal scheduling, niced."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    with contextlib.suppress(OSError):
        os.nice(NICE)


def _read_frames(fd: int, buf: bytearray, *, header: bool = False) -> tuple[list[Any], bool]:
    """The complete frames readable now (a blocking ``fd`` waits for the first bytes, a non-blocking one
    takes what is there); whether the pipe has closed."""
    closed = False
    while True:
        try:
            chunk = os.read(fd, PIPE_SIZE_BYTES)
        except BlockingIOError:
            break
        if not chunk:
            closed = True
            break
        buf += chunk
        if os.get_blocking(fd):
            break
    out: list[Any] = []
    pos = 0
    while len(buf) - pos >= FRAME.size:
        (n,) = FRAME.unpack_from(buf, pos)
        if len(buf) - pos - FRAME.size < n:
            break
        data = bytes(buf[pos + FRAME.size : pos + FRAME.size + n])
        out.append(pickle.loads(data) if header and not out else frame_items(data))
        pos += FRAME.size + n
    del buf[:pos]
    return out, closed


def serve(session_log: Callable[..., Any]) -> int:
    """The writer process (stdin: frames; stdout: ``ready`` once the file is started, ``error TEXT``);
    ``session_log``: the inline ``SessionLog`` class that writes the file."""
    _detach()
    from mcap.writer import CompressionType

    fd = sys.stdin.fileno()
    out = sys.stdout.buffer
    buf = bytearray()
    header: list[Any] = []
    while not header:
        frames, closed = _read_frames(fd, buf, header=True)
        if closed and not frames:
            return 1
        header = frames[:1]
        pending = frames[1:]
    path, metadata, flush_ns, chunk_bytes, compression = header[0]

    def on_error(text: str) -> None:
        out.write(ERROR + text.replace("\n", " ").encode() + b"\n")
        out.flush()

    try:
        log = session_log(
            path,
            metadata=metadata,
            flush_interval_ns=flush_ns,
            chunk_size_bytes=chunk_bytes,
            compression=CompressionType[compression],
            on_error=on_error,
        )
    except OSError as exc:
        on_error(f"{path}: {exc.strerror or exc}")
        return 1
    out.write(READY)
    out.flush()
    os.set_blocking(fd, False)
    with log:
        for batch in pending:
            log.do_batch(batch)
        closed = False
        while not closed:
            time.sleep(POLL_S)  # (not select: a writer blocked on the pipe is woken by every hand-over)
            frames, closed = _read_frames(fd, buf)
            for batch in frames:
                log.do_batch(batch)
            log.flush_if_due()
    return 0 if log.error is None else 3

