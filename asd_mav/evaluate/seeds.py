"""Figures over seeds: a flight's ϖ line against a reference controller's, per seed, and its distribution.

Every attenuation figure is paired by seed (the same sensor noise for both controllers) and reported as the
median and range over the seeds. A line whose fit is under its floor (:class:`metrics.LineFit`) counts as
its floor and is written "≤ floor": the figure is then a bound, not a measurement of the line.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from asd_mav.analysis.spectrum import db
from asd_mav.evaluate.metrics import LineFit, RunMetrics

Key = tuple[str, str, int]


def by_seed(results: Sequence[RunMetrics]) -> dict[Key, RunMetrics]:
    """(scenario, controller, seed) → the flight."""
    return {(r.scenario, r.controller, r.seed): r for r in results}


@dataclass(frozen=True, slots=True)
class LineVsRef:
    """One flight's late ϖ line and floor against the reference flight of the same scenario and seed (dB)."""

    seed: int
    line_db: float
    floor_db: float

    @property
    def at_floor(self) -> bool:
        return LineFit(self.line_db, self.floor_db).at_floor

    @property
    def bound_db(self) -> float:
        """The line, or its floor when the line is under it."""
        return self.floor_db if self.at_floor else self.line_db

    def text(self, fmt: str = "+.1f") -> str:
        v = self.bound_db
        if not math.isfinite(v):
            return "—"
        return f"≤ {v:{fmt}}" if self.at_floor else format(v, fmt)


def line_vs(results: Sequence[RunMetrics], r: RunMetrics, ref: str = "pi", which: str = "late") -> LineVsRef:
    """``r``'s line (``which``: "late" or "early" half; the floor is the late half's) against ``ref``'s."""
    other = by_seed(results).get((r.scenario, ref, r.seed))
    nan = float("nan")
    if other is None:
        return LineVsRef(r.seed, nan, nan)
    base = other.vib_late_rad_s if which == "late" else other.vib_early_rad_s
    line = r.vib_late_rad_s if which == "late" else r.vib_early_rad_s
    floor = r.vib_floor_rad_s if which == "late" else nan
    return LineVsRef(r.seed, db(line, base), db(floor, base))


@dataclass(frozen=True, slots=True)
class SeedFigure:
    """A per-seed figure over the seeds: median and range of what can be claimed per seed (the line, or its
    floor when under it), and of the floors."""

    per_seed: tuple[LineVsRef, ...]

    @property
    def n(self) -> int:
        return len(self.per_seed)

    def _finite(self) -> list[LineVsRef]:
        return [p for p in self.per_seed if math.isfinite(p.bound_db)]

    @property
    def n_at_floor(self) -> int:
        return sum(p.at_floor for p in self._finite())

    @property
    def median_db(self) -> float:
        v = [p.bound_db for p in self._finite()]
        return float(np.median(v)) if v else float("nan")

    @property
    def low_db(self) -> float:
        return min((p.bound_db for p in self._finite()), default=float("nan"))

    @property
    def high_db(self) -> float:
        """The worst seed (the highest line: the least attenuation)."""
        return max((p.bound_db for p in self._finite()), default=float("nan"))

    @property
    def floor_median_db(self) -> float:
        v = [p.floor_db for p in self._finite() if math.isfinite(p.floor_db)]
        return float(np.median(v)) if v else float("nan")

    @property
    def median_at_floor(self) -> bool:
        """The median is a floor value: the median seed(s) had the line under the floor."""
        f = sorted(self._finite(), key=lambda p: p.bound_db)
        if not f:
            return False
        k = len(f)
        mid = f[k // 2 : k // 2 + 1] if k % 2 else f[k // 2 - 1 : k // 2 + 1]
        return any(p.at_floor for p in mid)

    def text(self) -> str:
        """``≤ −38.1 dB (−39.0 … −31.2; floor −38.4; 3/5 seeds at the floor)``; "—" without figures."""
        if not self._finite():
            return "—"
        le = "≤ " if self.median_at_floor else ""
        parts = [f"{self.low_db:+.1f} … {self.high_db:+.1f}"] if self.n > 1 else []
        if math.isfinite(self.floor_median_db):
            parts.append(f"floor {self.floor_median_db:+.1f}")
        parts.append(f"{self.n_at_floor}/{len(self._finite())} seeds at the floor")
        return f"{le}{self.median_db:+.1f} dB ({'; '.join(parts)})"

    def as_dict(self) -> dict[str, object]:
        """The JSON form: per seed the claimable value and whether it is a floor, never 0 or null for a line
        under its floor."""
        return {
            "seeds": [p.seed for p in self.per_seed],
            "value_db": [p.bound_db for p in self.per_seed],
            "line_db": [p.line_db for p in self.per_seed],
            "floor_db": [p.floor_db for p in self.per_seed],
            "at_floor": [p.at_floor for p in self.per_seed],
            "median_db": self.median_db,
            "min_db": self.low_db,
            "max_db": self.high_db,
            "floor_median_db": self.floor_median_db,
            "median_at_floor": self.median_at_floor,
            "text": self.text(),
        }


def seed_figure(
    results: Sequence[RunMetrics], scenario: str, controller: str, ref: str = "pi", which: str = "late"
) -> SeedFigure:
    """``controller``'s line on ``scenario`` against ``ref``'s, over every seed that flew both."""
    mine = (r for r in results if (r.scenario, r.controller) == (scenario, controller))
    rs = sorted(mine, key=lambda r: r.seed)
    per = [line_vs(results, r, ref, which) for r in rs]
    return SeedFigure(tuple(p for p in per if math.isfinite(p.line_db)))


def median_range(values: Sequence[float], fmt: str) -> str:
    """``m (lo … hi)`` of the finite values ("—" without any; just ``m`` for one)."""
    v = [x for x in values if math.isfinite(x)]
    if not v:
        return "—"
    m = format(float(np.median(v)), fmt)
    return m if len(v) == 1 else f"{m} ({min(v):{fmt}} … {max(v):{fmt}})"
