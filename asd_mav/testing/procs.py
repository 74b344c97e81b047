"""This process's children by command line (Linux ``/proc``): the SITL or log writer a flight started."""

from __future__ import annotations

import os
from pathlib import Path


def children_running(what: str) -> list[int]:
    """The pids of this process's children whose command line holds ``what`` (none without /proc)."""
    me = os.getpid()
    found: list[int] = []
    proc = Path("/proc")
    if not proc.is_dir():
        return found
    for p in proc.iterdir():
        if p.name.isdigit():
            try:
                ppid = int((p / "stat").read_text().rsplit(")", 1)[1].split()[1])
                if ppid == me and what in (p / "cmdline").read_text():
                    found.append(int(p.name))
            except (OSError, ValueError, IndexError):
                continue
    return found
