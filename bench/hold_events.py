"""What the vehicle's holds of a setpoint cost tracked's tilt, from the logs of real-time evaluations.

    .venv/bin/python bench/hold_events.py DIR [DIR ...] [--window-s 0.3]

Each DIR is an ``asd-mav evaluate --realtime --controllers pi tracked ...`` output with its logs
(``DIR/logs/<scenario>/<controller>/seed<N>/``). An event is a controller step that answered a sample after
skipping others (``skipped`` > 0 in ``/controller``: the vehicle held the last setpoint through the periods
skipped) while the cancellation was on (``harmonic_gain`` ≥ 0.9), in the scenario window's time (≥ 3 s of
vehicle time), one per ``--window-s`` (a cluster of stalls is one event). Per event: tracked's RMS tilt
error over the window after it, against pi's over the same vehicle time of the same seed's pi flight (its
own stalls fall elsewhere, so the ratio is the hold's cost plus the spread of two flights: pi against pi of
the same seed, 0.3 s windows, p1…p99 0.99–1.01×). Printed per DIR group (comma-separated DIRs are
pooled): events, median, p75, p90 and max of the ratio, and the share above 1.5×.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from asd_mav.mcaplog.reader import load_topics
from asd_mav.mcaplog.topics import CONTROLLER

GAIN_ON = 0.9
START_S = 3.0


def _flight(d: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(vehicle time s, tilt error deg, harmonic gain, samples skipped) of the flight logged in ``d``."""
    (path,) = d.glob("*companion.mcap")
    fields = ["t_ns", "angle_error_rad", "harmonic_gain", "skipped"]
    c = load_topics(path, {CONTROLLER: fields}).topic(CONTROLLER)
    err = np.asarray(c["angle_error_rad"], float)
    gain = np.array([np.nan if g is None else g for g in c["harmonic_gain"]], float)
    tilt = np.degrees(np.hypot(err[:, 0], err[:, 1]))
    return np.asarray(c["t_ns"], float) / 1e9, tilt, gain, np.asarray(c["skipped"])


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2))) if len(x) else float("nan")


def event_ratios(root: Path, window_s: float) -> list[float]:
    """Tracked's RMS tilt after each hold event / pi's over the same time, for every flight under ``root``."""
    out: list[float] = []
    for tracked in sorted((root / "logs").glob("*/tracked/seed*")):
        pi_dir = tracked.parent.parent / "pi" / tracked.name
        if not pi_dir.is_dir():
            continue
        tp, ep, _, _ = _flight(pi_dir)
        t, e, g, sk = _flight(tracked)
        last = -np.inf
        for i in np.nonzero((sk > 0) & (g >= GAIN_ON) & (t >= START_S))[0]:
            if t[i] - last < window_s:
                continue
            last = t[i]
            ours = _rms(e[(t >= t[i]) & (t < t[i] + window_s)])
            theirs = _rms(ep[(tp >= t[i]) & (tp < t[i] + window_s)])
            if theirs > 0:
                out.append(ours / theirs)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dirs", nargs="+", help="evaluation output directories (comma-separated: pooled)")
    ap.add_argument("--window-s", type=float, default=0.3)
    args = ap.parse_args()
    for group in args.dirs:
        r = np.array([x for d in group.split(",") for x in event_ratios(Path(d), args.window_s)])
        if not len(r):
            print(f"{group}: no hold events with the cancellation on")
            continue
        p50, p75, p90 = np.percentile(r, [50, 75, 90])
        print(
            f"{group}: {len(r)} events; tracked tilt after a hold × pi's: median {p50:.2f}, p75 {p75:.2f}, "
            f"p90 {p90:.2f}, max {r.max():.2f}; above 1.5×: {np.mean(r > 1.5):.0%}"
        )


if __name__ == "__main__":
    main()
