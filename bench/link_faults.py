"""Sweep of link loss between the companion and the lockstep SITL: where flying stops and failing safe starts.

    .venv/bin/python bench/link_faults.py [--loss 0 0.1 0.2 0.3 0.5] [--direction telemetry setpoints both]
                                          [--duration-s 3] [--json]

Each point flies the hover scenario through ``asd_mav.testing.UdpImpairmentProxy`` with that loss (seeded)
in that direction and reports: the companion's outcome and fault, max true tilt and altitude error during
the scenario (SITL truth), late samples, datagrams dropped, wall time. By default the SITL runs in lockstep
with a 20 ms lockstep timeout, so a lost sample or setpoint costs wall time rather than control quality;
``--realtime`` runs it in real time, where a lost sample is a late sample and a lost setpoint holds the last.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.reader import load_topics
from asd_mav.testing import Direction, Impairment
from asd_mav.testing.rig import Rig


def point(loss: float, direction: str, duration_s: float, out: Path, realtime: bool) -> dict[str, Any]:
    imp = Impairment(loss=loss)
    tele = imp if direction in ("telemetry", "both") else None
    cmds = imp if direction in ("setpoints", "both") else None
    d = out / f"{direction}-{loss:g}"
    d.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    rig = Rig(
        d,
        duration_s=duration_s,
        telemetry=tele,
        commands=cmds,
        seed=11,
        lockstep=not realtime,
        sitl_args=() if realtime else ("--lockstep-timeout-ms", "20"),
    )
    res = rig.run(max_wall_s=120)
    wall = time.monotonic() - t0
    ph = dict(res.phases)
    tilt = alt = float("nan")
    if "scenario" in ph:
        cols = load_topics(rig.sitl_log, {T.SITL_TRUTH: ["euler_rad", "pos_ned_m"]}).topic(T.SITL_TRUTH)
        t = cols["t_pub_ns"] / 1e9
        m = (t >= ph["scenario"]) & (t <= ph.get("land", t[-1]))
        if m.any():
            tilt = float(np.degrees(np.abs(cols["euler_rad"][m, :2])).max())
            alt = float(np.abs(-cols["pos_ned_m"][m, 2] - 1.0).max())
    c = rig.proxy.counts
    return {
        "direction": direction,
        "loss": loss,
        "outcome": res.outcome.value,
        "fault": res.fault.value if res.fault else None,
        "text": res.text,
        "max_tilt_deg": tilt,
        "max_alt_err_m": alt,
        "late_samples": res.late_samples,
        "dropped_telemetry": c[Direction.A_TO_B].dropped,
        "dropped_setpoints": c[Direction.B_TO_A].dropped,
        "wall_s": wall,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--loss", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3, 0.5])
    ap.add_argument("--direction", nargs="+", default=["telemetry", "setpoints"])
    ap.add_argument("--duration-s", type=float, default=3.0)
    ap.add_argument("--realtime", action="store_true", help="SITL in real time instead of lockstep")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    out = Path(tempfile.mkdtemp(prefix="link-faults-"))
    rows = []
    for direction in args.direction:
        for loss in args.loss:
            rows.append(point(loss, direction, args.duration_s, out, args.realtime))
            if not args.json:
                r = rows[-1]
                print(
                    f"{direction:10s} loss {loss:4.0%}: {r['outcome']:9s} tilt {r['max_tilt_deg']:5.2f}° "
                    f"alt err {r['max_alt_err_m']:4.2f} m late {r['late_samples']:4d} "
                    f"wall {r['wall_s']:5.1f} s {r['text'][:60]}",
                    flush=True,
                )
    if args.json:
        print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
