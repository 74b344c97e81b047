"""One reproduced result (what every ``asd-mav reproduce`` result yields)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True, slots=True)
class Result:
    """One reproduced result: its name, the PNG written and the line of numbers."""

    name: str
    png: Path
    line: str
