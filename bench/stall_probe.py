"""The machine's own stalls: a process pinned to each core that sleeps 1 ms at a time and reports every
wake-up that came late by more than ``--late-ms``, as ``wall_ns late_ns`` lines on stdout.

The probe runs under SCHED_FIFO where it may (root or CAP_SYS_NICE: ``fifo`` in the report), so no
normal process keeps it waiting: a stall it sees is the machine's (the hypervisor, the kernel's own work),
not the code a benchmark measures beside it. Without that it waits behind every process on its core too,
the measured ones included. ``bench/soak.py`` runs one per core beside its flight and matches the
companion's slowest answers to them.

    .venv/bin/python bench/stall_probe.py --cpu 0 [--late-ms 1]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

SLEEP_NS = 1_000_000
#: above the companion's ``--rt-priority`` examples (50): the probe runs ahead of everything measured
FIFO_PRIORITY = 60


@dataclass(frozen=True)
class Stall:
    """One late wake-up on ``cpu``: the probe could not run from ``start_wall_ns`` to ``end_wall_ns``."""

    cpu: int
    start_wall_ns: int
    end_wall_ns: int

    @property
    def ms(self) -> float:
        return (self.end_wall_ns - self.start_wall_ns) / 1e6


def probe(cpu: int, late_ns: int) -> None:
    """Sleep 1 ms at a time on ``cpu`` until SIGTERM; print each wake-up later than ``late_ns``."""
    os.sched_setaffinity(0, {cpu})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
        print("fifo", flush=True)
    except PermissionError:
        print("normal", flush=True)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    t = time.monotonic_ns()
    while True:
        time.sleep(SLEEP_NS / 1e9)
        now = time.monotonic_ns()
        late = now - t - SLEEP_NS
        if late > late_ns:
            print(time.time_ns(), late, flush=True)
        t = now


def start(out_dir: Path, late_ms: float = 1.0) -> list[tuple[int, subprocess.Popen[bytes], Path]]:
    """One probe process per core this process may run on, each writing to ``out_dir/stalls-CPU.txt``."""
    probes = []
    for cpu in sorted(os.sched_getaffinity(0)):
        path = out_dir / f"stalls-{cpu}.txt"
        with open(path, "wb") as f:
            cmd = [sys.executable, __file__, "--cpu", str(cpu), "--late-ms", str(late_ms)]
            probes.append((cpu, subprocess.Popen(cmd, stdout=f), path))
    return probes


def stop(probes: list[tuple[int, subprocess.Popen[bytes], Path]]) -> tuple[list[Stall], bool]:
    """End the probes; every stall they saw, in time order, and whether all ran under SCHED_FIFO."""
    stalls: list[Stall] = []
    fifo = True
    for cpu, p, path in probes:
        p.terminate()
        p.wait(5)
        for line in path.read_text().split("\n"):
            if line in ("fifo", "normal"):
                fifo = fifo and line == "fifo"
            elif line.strip():
                wall, late = (int(v) for v in line.split())
                stalls.append(Stall(cpu, wall - late, wall))
    return sorted(stalls, key=lambda s: s.end_wall_ns), fifo


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cpu", type=int, required=True)
    ap.add_argument("--late-ms", type=float, default=1.0)
    args = ap.parse_args()
    probe(args.cpu, int(args.late_ms * 1e6))
    return 0


if __name__ == "__main__":
    sys.exit(main())
