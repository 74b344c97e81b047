"""How well the companion could predict, per setpoint, the SITL tick at which it takes effect (offline).

    .venv/bin/python bench/tick_prediction.py DIR [--tick-us 500]

``DIR`` holds one real-time flight's ``*companion.mcap`` and ``*sitl.mcap`` (``asd-mav evaluate --realtime``
keeps them per scenario, controller and seed). The SITL logs when each setpoint took effect
(``/sitl/applied``: ``delay_us`` after the sample it answers, a multiple of the physics tick). The companion
logs, per step, its estimate of the sample's age plus its hold and the link's one-way delay
(``/controller`` ``delay_est_us``) and what it still had to do before the send (``latency_us − hold_us``).
The prediction is tick · ⌊(estimate + still to do + offset) / tick⌋, with the still-to-do part taken as its
exact logged value or as its median, over offsets of −200 … +200 µs. Printed: how many setpoints get the
right tick, and the σ of the error against the σ of the effect times themselves (what a constant advance
leaves); first, the share of setpoints that took effect at the sample's own tick, one tick later, later.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.reader import load_topics


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir", type=Path)
    ap.add_argument("--tick-us", type=float, default=500.0, help="the SITL's physics tick (µs; 2 kHz: 500)")
    args = ap.parse_args()
    comp = next(args.dir.glob("*companion.mcap"))
    sitl = next(args.dir.glob("*sitl.mcap"))
    ap_ = load_topics(sitl, {T.SITL_APPLIED: ["answers_us", "delay_us"]}).topic(T.SITL_APPLIED)
    fields = ["t_ns", "latency_us", "hold_us", "delay_est_us"]
    c = load_topics(comp, {T.CONTROLLER: fields}).topic(T.CONTROLLER)
    effect = {int(a): int(d) for a, d in zip(ap_["answers_us"], ap_["delay_us"], strict=True) if a >= 0}
    est = c["delay_est_us"].astype(float)
    known = ~np.isnan(est)
    t_us = (c["t_ns"][known] // 1000).astype(np.int64)
    actual = np.array([effect.get(int(t), -1) for t in t_us], dtype=float)
    have = actual >= 0
    est, actual = est[known][have], actual[have]
    to_do = (c["latency_us"].astype(float) - c["hold_us"].astype(float))[known][have]
    ticks = np.round(actual / args.tick_us)
    share = ", ".join(f"{k} ticks {np.mean(ticks == k):.1%}" for k in (0, 1))
    share += f", later {np.mean(ticks > 1):.1%}"
    print(f"{len(actual)} setpoints; effect σ {actual.std():.0f} µs; tick {args.tick_us:g} µs; {share}")
    for name, a in (("still to do exact", est + to_do), ("still to do median", est + np.median(to_do))):
        for off in range(-200, 201, 50):
            pred = np.floor((a + off) / args.tick_us) * args.tick_us
            hit, err = float((pred == actual).mean()), float((pred - actual).std())
            print(f"{name:19s} offset {off:+4d} µs: right tick {hit:6.1%}, error σ {err:5.0f} µs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
