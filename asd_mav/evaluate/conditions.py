"""Real-time conditions of an evaluation: busy processes on the machine and an impaired link.

* :class:`CpuLoad`: N processes that each spin on a core (normal scheduling) while the flights run. Each one
  ends by itself at its deadline (a bound even if the evaluation is killed), and the evaluation stops them
  on exit (SIGKILL by pid, never by name).
* :data:`LINK_JITTER`: named profiles of the UDP impairment proxy (:mod:`asd_mav.testing.udp_proxy`) put
  between the companion and the SITL; :class:`LinkProxy` starts one per flight.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from types import TracebackType

from asd_mav.errors import ConfigError
from asd_mav.testing.udp_proxy import Impairment, UdpImpairmentProxy

__all__ = ["CPU_LOAD_MAX", "LINK_JITTER", "CpuLoad", "LinkProxy"]

#: at most this many busy processes (more only measures the scheduler)
CPU_LOAD_MAX = 16

# spins until the deadline given as argv[1] (monotonic s) or until the evaluation that started it (pid
# argv[2]: read at start-up the parent could already be gone) is not its parent any more — killed, it cannot
# stop it, and the spinners would load the machine for the rest of their bound
_BUSY = (
    "import os, sys, time\n"
    "end = time.monotonic() + float(sys.argv[1])\n"
    "parent = int(sys.argv[2])\n"
    "while time.monotonic() < end and os.getppid() == parent:\n"
    "    for _ in range(20000):\n"
    "        pass\n"
)

#: profile name -> (SITL → companion, companion → SITL) impairment. ``jitter_p99_5ms``: each direction adds a
#: uniform 0–2.7 ms, so the sample-to-setpoint round trip gains 0–5.4 ms with p99 ≈ 5.0 ms (the sum of two
#: uniforms: P(S > s) = (2a − s)²/(2a²)); datagrams may overtake each other, as on a real jittery link
LINK_JITTER: dict[str, tuple[Impairment, Impairment]] = {
    "jitter_p99_5ms": (Impairment(jitter_s=0.0027), Impairment(jitter_s=0.0027)),
}


def _normal_scheduling() -> None:
    """In the child: normal scheduling, also when the evaluation itself runs under SCHED_FIFO (a FIFO spinner
    would take its core from the flight for good)."""
    if hasattr(os, "sched_setscheduler"):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


class CpuLoad:
    """``n`` busy processes for at most ``max_s`` wall seconds (a context manager; ``n = 0``: none)."""

    def __init__(self, n: int, max_s: float) -> None:
        if not 0 <= n <= CPU_LOAD_MAX:
            raise ConfigError("--cpu-load", f"must be 0..{CPU_LOAD_MAX} processes, got {n}")
        if not max_s > 0:
            raise ConfigError("--cpu-load", f"needs a time bound > 0 s, got {max_s}")
        self.n = n
        self.max_s = max_s
        self._procs: list[subprocess.Popen[bytes]] = []

    def __enter__(self) -> CpuLoad:
        for _ in range(self.n):
            self._procs.append(
                subprocess.Popen(
                    [sys.executable, "-c", _BUSY, repr(self.max_s), str(os.getpid())],
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    preexec_fn=_normal_scheduling,
                )
            )
        return self

    @property
    def running(self) -> int:
        """How many of the busy processes still run."""
        return sum(p.poll() is None for p in self._procs)

    def stop(self) -> None:
        """Kill every busy process this object started (by its pid) and reap it."""
        for p in self._procs:
            if p.poll() is None:
                p.kill()
        deadline = time.monotonic() + 5.0
        for p in self._procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
        self._procs = [p for p in self._procs if p.poll() is None]

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()


class LinkProxy:
    """The impairment proxy of a :data:`LINK_JITTER` profile for one flight: :meth:`attach` is given the
    companion's UDP port and returns the port the SITL is to send to. A context manager; closes the proxy."""

    def __init__(self, profile: str, seed: int = 0) -> None:
        if profile not in LINK_JITTER:
            known = list(LINK_JITTER)
            raise ConfigError("--link-jitter", f"unknown profile {profile!r} (expected one of {known})")
        self.profile = profile
        self.seed = seed
        self.proxy: UdpImpairmentProxy | None = None

    def attach(self, companion_port: int) -> int:
        a_to_b, b_to_a = LINK_JITTER[self.profile]
        self.proxy = UdpImpairmentProxy(
            ("127.0.0.1", companion_port), a_to_b=a_to_b, b_to_a=b_to_a, seed=self.seed
        )
        return self.proxy.a_port

    def __enter__(self) -> LinkProxy:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self.proxy is not None:
            self.proxy.close()
