"""``sitl-plant --lockstep`` and ``asd-mav --udp`` as two real processes, for tests that signal, starve or
cut the companion mid-flight and then read both logs."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

from conftest import free_udp_port

from asd_mav.companion.sim import stop_process


class Pair:
    """``sitl-plant --lockstep`` and ``asd-mav --udp`` as two processes; the companion's stderr is read
    line by line (``keep_lines`` of them; then the pipe is closed, as ``| head -n N`` does)."""

    def __init__(
        self,
        tmp: Path,
        *extra: str,
        log: Path | None = None,
        duration_s: float = 6.0,
        preexec: Callable[[], None] | None = None,
        keep_lines: int | None = None,
    ) -> None:
        self.port = free_udp_port()
        self.comp_log = log or tmp / "companion.mcap"
        self.sitl_log = tmp / "sitl.mcap"
        self.lines: list[str] = []
        self._keep = keep_lines
        self.comp = self.start_companion(self.comp_log, *extra, duration_s=duration_s, preexec=preexec)
        assert self.comp.stderr is not None
        self._reader = threading.Thread(target=self._read, args=(self.comp.stderr,), daemon=True)
        self._reader.start()
        self.sitl = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "sitl_plant",
                "--udp",
                str(self.port),
                "--lockstep",
                # as asd-mav sim: both ends are local, so a stall of this machine (another test, a process
                # starting) must not drop the SITL into real-time pacing mid-flight
                "--lockstep-timeout-ms",
                "1000",
                "--seed",
                "4",
                "--log",
                str(self.sitl_log),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )

    def start_companion(
        self, log: Path, *extra: str, duration_s: float = 6.0, preexec: Callable[[], None] | None = None
    ) -> subprocess.Popen[str]:
        return subprocess.Popen(
            [
                sys.executable,
                "-m",
                "asd_mav.cli",
                "--udp",
                f"127.0.0.1:{self.port}",
                "--log",
                str(log),
                "--scenario",
                "hover",
                "--duration-s",
                str(duration_s),
                *extra,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=preexec,
        )

    def _read(self, stream: IO[str]) -> None:
        for line in stream:
            self.lines.append(line.rstrip())
            if self._keep is not None and len(self.lines) >= self._keep:
                stream.close()  # the reader goes away: the companion's next write hits a closed pipe
                return

    def wait_line(self, pattern: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        rx = re.compile(pattern)
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if rx.search(line):
                    return line
            if self.comp.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.02)
        raise AssertionError(f"no line matching {pattern!r} in {timeout_s} s: {self.lines[-10:]}")

    def finish(self, timeout_s: float = 120.0) -> int:
        """Wait for the companion to exit, then stop the SITL; the companion's exit status."""
        rc = self.comp.wait(timeout_s)
        self._reader.join(5)
        assert stop_process(self.sitl) == 0  # type: ignore[arg-type]
        return rc

    def close(self) -> None:
        for p in (self.comp, self.sitl):
            stop_process(p)  # type: ignore[arg-type]
        self._reader.join(5)
        if self.comp.stderr is not None and not self.comp.stderr.closed:
            self.comp.stderr.close()


@contextmanager
def pair(tmp: Path, *extra: str, **kw: object) -> Iterator[Pair]:
    p = Pair(tmp, *extra, **kw)  # type: ignore[arg-type]
    try:
        yield p
    finally:
        p.close()
