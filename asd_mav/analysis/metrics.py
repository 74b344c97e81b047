"""Time-domain metrics of a flight: RMS error, steps, control effort, latency and loop jitter.

All times here are simulated/vehicle time in seconds since boot (from publish_time), never wall time.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

#: settling band of a step response, as a fraction of the step size
SETTLE_BAND = 0.05


@dataclass(frozen=True, slots=True)
class StepResponse:
    """One reference step on one axis: when, how big, how long to settle, how far past the target."""

    axis: str
    t_s: float  #: time of the step, s since boot
    size_deg: float  #: reference change, deg
    settling_time_s: float  #: time until |y - r| stays within 5 % of |size|; NaN if it never does
    overshoot_pct: float  #: max excursion beyond the new reference, % of |size|

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class Stats:
    """Distribution summary of a sample (unit in the field that holds it)."""

    n: int
    mean: float
    std: float
    p50: float
    p99: float
    max: float

    @staticmethod
    def of(x: np.ndarray) -> Stats:
        x = np.asarray(x, dtype=float)
        x = x[np.isfinite(x)]
        if len(x) == 0:
            nan = float("nan")
            return Stats(0, nan, nan, nan, nan, nan)
        p50, p99 = np.percentile(x, [50, 99])
        return Stats(len(x), float(x.mean()), float(x.std()), float(p50), float(p99), float(x.max()))

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)


def rms(x: np.ndarray) -> float:
    """Root mean square of the finite samples (NaN if none)."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if len(x) else float("nan")


def control_effort(t_s: np.ndarray, u: np.ndarray) -> float:
    """``E = ∫|u̇| dt`` (the PI paper's index) for a sampled signal: the total variation ``Σ|Δu|``.

    For a sampled (piecewise-constant) command, ∫|du/dt| dt is exactly the sum of the jumps, independent
    of the sample rate; ``t_s`` only orders the samples.
    """
    u = np.asarray(u, dtype=float)
    order = np.argsort(t_s, kind="stable")
    du = np.diff(u[order])
    return float(np.sum(np.abs(du[np.isfinite(du)])))


def detect_steps(reference: np.ndarray, *, min_step: float) -> np.ndarray:
    """Indices i where reference[i] - reference[i-1] exceeds ``min_step`` in magnitude."""
    r = np.asarray(reference, dtype=float)
    d = np.abs(np.diff(r))
    return np.nonzero(np.nan_to_num(d) > min_step)[0] + 1


def step_responses(
    axis: str,
    t_s: np.ndarray,
    y: np.ndarray,
    r: np.ndarray,
    *,
    min_step_deg: float = 0.5,
    merge_s: float = 0.05,
) -> list[StepResponse]:
    """Settling time and overshoot of every step in reference ``r`` (rad) followed by ``y`` (rad)."""
    raw = detect_steps(np.degrees(r), min_step=min_step_deg).tolist()
    # jumps closer than merge_s are one step (a reference that moves over a few samples): (first, last) index
    groups: list[list[int]] = []
    for k in raw:
        if groups and t_s[k] - t_s[groups[-1][1]] < merge_s:
            groups[-1][1] = k
        else:
            groups.append([k, k])
    out: list[StepResponse] = []
    bounds = [g[0] for g in groups] + [len(t_s)]
    for i, (k, k_last) in enumerate(groups):
        end = bounds[i + 1]
        r_new = float(r[k_last])
        size = r_new - float(r[k - 1])
        if abs(math.degrees(size)) <= min_step_deg:
            continue  # a jump and its undoing: no step
        e = (y[k:end] - r_new) * np.sign(size)
        band = SETTLE_BAND * abs(size)
        outside = np.nonzero(np.abs(e) > band)[0]
        if len(outside) == 0:
            ts = 0.0
        elif outside[-1] + 1 < len(e):
            ts = float(t_s[k + outside[-1] + 1] - t_s[k])
        else:
            ts = float("nan")
        over = max(0.0, float(np.nanmax(e))) / abs(size) * 100.0 if len(e) else float("nan")
        out.append(StepResponse(axis, float(t_s[k]), math.degrees(size), ts, over))
    return out


def settled_mask(t_s: np.ndarray, settle_s: float, steps: list[StepResponse]) -> np.ndarray:
    """True for samples after the first ``settle_s`` and outside each step's settling window.

    ``t_s`` must be sorted (sample times); each window is cut by index, not by masking the whole array.
    """
    t = np.asarray(t_s, dtype=float)
    mask = t >= (t[0] + settle_s if len(t) else 0.0)
    for s in steps:
        ts = s.settling_time_s if np.isfinite(s.settling_time_s) else np.inf
        i0, i1 = np.searchsorted(t, [s.t_s, s.t_s + max(ts, 0.0)], side="left")
        mask[i0:i1] = False
    return mask


def loop_delay(delay_us: np.ndarray, answers_us: np.ndarray) -> dict[str, float | int]:
    """The loop-delay distribution of the setpoints a SITL applied (``/sitl/applied``): ``delay_us`` from
    the sample each setpoint answers to when it was applied, ``answers_us`` that sample's time (vehicle µs).

    Returns p50/p99/max (ms), ``period_ms`` (the median spacing of the answered samples), ``late_share``
    (the fraction applied later than one period after their sample) and ``n``; {} without records.
    """
    d = np.asarray(delay_us, float)
    d = d[np.isfinite(d)]
    if len(d) == 0:
        return {}
    a = np.unique(np.asarray(answers_us, float))
    period_us = float(np.median(np.diff(a))) if len(a) > 1 else math.nan
    late = float(np.mean(d > period_us)) if math.isfinite(period_us) else math.nan
    return {
        "p50_ms": float(np.percentile(d, 50)) * 1e-3,
        "p99_ms": float(np.percentile(d, 99)) * 1e-3,
        "max_ms": float(np.max(d)) * 1e-3,
        "period_ms": period_us * 1e-3,
        "late_share": late,
        "n": len(d),
    }

