"""Maximum closed-loop rate of the companion and of a bare pymavlink echo against the real-time SITL.

For each loop rate of a ladder (default 250, 500, 1000, 2000, 4000 Hz), in the same run, the runs of
``bench/loop_latency.py`` (:func:`loop_latency.echo_run`, :func:`loop_latency.companion_run`: the echo and the
full ``asd-mav sim`` hover flight, SITL in real time, both logging), then from the SITL's own MCAP log of
that run:

- **unanswered**: HIGHRES_IMU samples the SITL sent, stamped between the first and the last answered one,
  for which no setpoint stamped with that sample's time came back (a sample dropped by a full socket buffer,
  or skipped, shows here: the responder's own latency cannot see it);
- **achieved Hz**: HIGHRES_IMU samples per simulated second, i.e. what the SITL actually streamed;
- **round trip**: SITL wall clock from logging the sample it sent to logging the answer it received, ms:
  both UDP hops, the wait in the responder's socket (which the responder's own latency does not see) and the
  SITL's own share (waking up, parsing, dispatching, logging: with the echo at 2 kHz the round-trip p50 is
  0.46 ms where the echo's own latency p50 is 0.09 ms). **late %**: round trips above one period. At 2 kHz
  the SITL's share alone is most of a period, so "every answer back before the next sample" is out of reach
  for any responder against this SITL: late % is shown, not required;
- **SITL overruns**: times the SITL fell more than 100 ms behind the wall clock.

**Keeping up at R Hz** means all of: the SITL streamed ≥ 99 % of R (achieved Hz) and had 0 overruns; no
sample unanswered; at most 1 % deadline misses, a miss being a responder latency (socket → answer sent, as
in ``loop_latency.py``) above one period 1/R (equivalently: latency p99 ≤ one period, nearest-rank p99);
no standing queue: round-trip p50 ≤ 2 periods (a responder slower on average than the rate builds a
backlog that its own latency never shows: the companion at 2 kHz answered every sample, each within
0.16 ms p50 of reading it, but 0.5 s after the SITL sent it); and, for the companion, the flight
completed. **The maximum sustainable rate** of each is the highest ladder rate R at which it, and it at
every lower ladder rate, kept up (a failure ends its ladder: a higher rate that happens to pass after a
failed one is printed but not counted).

Limits, checked rather than assumed: the SITL streams at most once per physics step (``--physics-hz``,
2000 by default), so rates above the physics rate are skipped (pass ``--physics-hz 4000`` to go further; it
applies to every rate, both sides); the companion's config accepts ``loop_rate_hz`` in [10, 2000], so its
rates above 2000 Hz are refused (shown as such, and they end its ladder at 2000 Hz as a config limit, not
a measured one).

    .venv/bin/python bench/max_rate.py [--rates 250 500 1000 2000 4000] [--duration-s 3]
        [--physics-hz 2000] [--rt-priority N] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from loop_latency import LoopRun, companion_run, echo_run

from asd_mav.companion.config import CompanionConfig
from asd_mav.companion.setup import set_realtime_priority
from asd_mav.errors import ConfigError
from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.reader import load_topics
from sitl_plant.config import SimConfig

MISS_SHARE_MAX = 0.01  # deadline misses, share of answered samples
ACHIEVED_MIN = 0.99  # streamed rate, share of the requested rate
QUEUE_PERIODS_MAX = 2.0  # round-trip p50, periods: no standing queue

IMU = T.mavlink_topic("out", "HIGHRES_IMU")
#: the echo's and the companion's setpoint (actuator output)
SETPOINT = T.mavlink_topic("in", "SET_ACTUATOR_CONTROL_TARGET")
STATS = T.SITL_STATS


@dataclass(frozen=True, slots=True)
class SitlView:
    """What the SITL's log says about one run."""

    sent: int  # HIGHRES_IMU samples stamped within the answered window
    unanswered: int  # of those, without a setpoint stamped with their time
    achieved_hz: float  # HIGHRES_IMU samples per simulated second over the window
    round_trip_p50_ms: float
    round_trip_p99_ms: float
    late_share: float  # round trips above one period, share of answered samples
    overruns: int  # the SITL's real-time overruns (> 100 ms behind the wall clock)


def sitl_view(path: Path, rate_hz: float) -> SitlView:
    """Samples sent and answered, the streamed rate and the round trip, from the SITL's MCAP log."""
    wall = "_wall_ns"  # (log times are simulated; the wall clock is a field of every message)
    d = load_topics(
        path, {IMU: ["time_usec", wall], SETPOINT: ["time_usec", wall], STATS: ["realtime_overruns"]}
    )
    imu = d.topics.get(IMU, {})
    sp = d.topics.get(SETPOINT, {})
    stats = d.topics.get(STATS, {})
    overruns = int(stats["realtime_overruns"][-1]) if "realtime_overruns" in stats else 0
    nan = float("nan")
    if "time_usec" not in imu or "time_usec" not in sp:
        return SitlView(0, 0, nan, nan, nan, nan, overruns)
    t_imu, log_imu = imu["time_usec"], imu[wall].astype(np.int64)
    sp_t, first = np.unique(sp["time_usec"], return_index=True)  # the first answer to each stamp
    sp_log = sp[wall].astype(np.int64)[first]
    answered = np.isin(t_imu, sp_t)
    if not answered.any():
        return SitlView(len(t_imu), len(t_imu), nan, nan, nan, nan, overruns)
    idx = np.flatnonzero(answered)
    lo, hi = idx[0], idx[-1]
    window = slice(lo, hi + 1)
    sent = hi - lo + 1
    unanswered = int(sent - answered[window].sum())
    span_s = (t_imu[hi] - t_imu[lo]) / 1e6
    achieved = (sent - 1) / span_s if span_s > 0 else nan
    _, i_imu, i_sp = np.intersect1d(t_imu[window], sp_t, assume_unique=True, return_indices=True)
    rt_ms = (sp_log[i_sp] - log_imu[window][i_imu]) / 1e6
    return SitlView(
        int(sent),
        unanswered,
        float(achieved),
        float(np.percentile(rt_ms, 50)),
        float(np.percentile(rt_ms, 99)),
        float(np.mean(rt_ms > 1e3 / rate_hz)),
        overruns,
    )


def verdict(run: LoopRun, view: SitlView, companion: bool) -> str:
    """'ok' when the loop kept up at ``run.rate_hz`` (module docstring), else every reason it did not."""
    s, period_ms = run.latency, 1e3 / run.rate_hz
    why = []
    if not view.achieved_hz >= ACHIEVED_MIN * run.rate_hz:
        why.append(f"SITL streamed {view.achieved_hz:.0f} Hz")
    if view.overruns:
        why.append(f"SITL behind ({view.overruns} overruns)")
    if companion and run.outcome != "completed":
        why.append(f"flight {run.outcome}")
    if view.unanswered:
        why.append(f"{view.unanswered} unanswered")
    if s.count == 0 or s.deadline_misses > MISS_SHARE_MAX * s.count:
        why.append(f"misses {100.0 * s.deadline_misses / max(1, s.count):.1f} %")
    if not view.round_trip_p50_ms <= QUEUE_PERIODS_MAX * period_ms:
        why.append(f"queue (round trip p50 {view.round_trip_p50_ms:.3g} ms)")
    return "; ".join(why) or "ok"


def companion_refuses(rate_hz: float) -> str | None:
    """The companion config's own check of ``loop_rate_hz`` (None when accepted)."""
    try:
        CompanionConfig(loop_rate_hz=rate_hz)
    except ConfigError as exc:
        return str(exc.problem)
    return None


def row(who: str, run: LoopRun, view: SitlView, companion: bool) -> dict[str, Any]:
    s = run.latency
    return {
        "who": who,
        "rate_hz": run.rate_hz,
        **run.as_dict(),
        "miss_pct": 100.0 * s.deadline_misses / max(1, s.count),
        "sent": view.sent,
        "unanswered": view.unanswered,
        "achieved_hz": view.achieved_hz,
        "round_trip_p50_ms": view.round_trip_p50_ms,
        "round_trip_p99_ms": view.round_trip_p99_ms,
        "late_pct": 100.0 * view.late_share,
        "sitl_overruns": view.overruns,
        "verdict": verdict(run, view, companion),
    }


def max_sustained(rows: list[dict[str, Any]]) -> float | None:
    """The highest rate such that it and every lower rate kept up (rows in ascending rate)."""
    best = None
    for r in rows:
        if r["verdict"] != "ok":
            break
        best = r["rate_hz"]
    return best


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--rates", type=float, nargs="+", default=[250.0, 500.0, 1000.0, 2000.0, 4000.0], help="ladder, Hz"
    )
    p.add_argument("--duration-s", type=float, default=3.0, help="measured time per run, s (3)")
    p.add_argument("--physics-hz", type=int, help="SITL physics rate, Hz, for every run (SITL default 2000)")
    p.add_argument("--out", help="keep the logs here (default: a temporary folder)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--rt-priority", type=int, metavar="N", help="SCHED_FIFO priority for all runs (root)")
    args = p.parse_args()
    if args.rt_priority is not None:
        set_realtime_priority(args.rt_priority)
    physics_hz = args.physics_hz or SimConfig().physics_hz
    sitl_args = ("--physics-hz", str(args.physics_hz)) if args.physics_hz else ()
    rates = sorted(args.rates)
    skipped = [r for r in rates if r > physics_hz]
    rates = [r for r in rates if r <= physics_hz]
    load_start = os.getloadavg()
    table: dict[str, list[dict[str, Any]]] = {"echo": [], "companion": []}
    refused: dict[float, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        for rate in rates:
            e = echo_run(rate, args.duration_s, out, sitl_args)
            table["echo"].append(row("echo", e, sitl_view(e.sitl_log, rate), False))
            why = companion_refuses(rate)
            if why is not None:
                refused[rate] = why
                continue
            c = companion_run(rate, args.duration_s, out, sitl_args)
            table["companion"].append(row("companion", c, sitl_view(c.sitl_log, rate), True))
    load_end = os.getloadavg()
    best = {who: max_sustained(rs) for who, rs in table.items()}
    be, bc = best["echo"], best["companion"]
    ratio = bc / be if be and bc else None
    prio = f"SCHED_FIFO {args.rt_priority}" if args.rt_priority is not None else "normal scheduling"
    if args.json:
        print(
            json.dumps(
                {
                    "rows": table,
                    "max_rate_hz": best,
                    "ratio_companion_echo": ratio,
                    "skipped_above_physics_hz": skipped,
                    "companion_refused": {f"{k:g}": v for k, v in refused.items()},
                    "physics_hz": physics_hz,
                    "duration_s": args.duration_s,
                    "load_average_start": load_start,
                    "load_average_end": load_end,
                    "scheduling": prio,
                }
            )
        )
        return 0
    print(
        f"real-time SITL, physics {physics_hz} Hz, {args.duration_s:g} s per run, {prio}; load (1/5/15 min) "
        f"{'/'.join(f'{x:.1f}' for x in load_start)} at start, {'/'.join(f'{x:.1f}' for x in load_end)} "
        f"at end, {os.cpu_count()} CPUs"
    )
    print(
        f"{'rate':>6} {'who':<9} {'n':>6} {'p50 µs':>7} {'p99 µs':>7} {'max µs':>7} {'miss %':>6} "
        f"{'unans.':>6} {'got Hz':>6} {'rt p50/p99 ms':>13} {'late %':>6}  verdict"
    )
    for rate in rates:
        for who in ("echo", "companion"):
            if who == "companion" and rate in refused:
                print(f"{rate:>6.0f} {who:<9} refused by the companion config: {refused[rate]}")
                continue
            r = next(x for x in table[who] if x["rate_hz"] == rate)
            print(
                f"{rate:>6.0f} {who:<9} {r['n']:>6} {r['p50_us']:>7.0f} {r['p99_us']:>7.0f} "
                f"{r['max_us']:>7.0f} {r['miss_pct']:>6.2f} {r['unanswered']:>6} {r['achieved_hz']:>6.0f} "
                f"{r['round_trip_p50_ms']:>6.2f}/{r['round_trip_p99_ms']:<6.2f} {r['late_pct']:>6.1f}  "
                f"{r['verdict']}"
            )
    for r in skipped:
        print(f"{r:>6.0f} skipped: above the SITL's physics rate ({physics_hz} Hz; see --physics-hz)")

    def fmt(who: str) -> str:
        v, tried = best[who], [x["rate_hz"] for x in table[who]]
        if v is None:
            return "none of the ladder"
        if v == max(tried):  # it kept up at every rate tried: a lower bound
            why = "the companion config's limit" if who == "companion" and refused else "the top tried"
            return f">= {v:g} Hz ({why})"
        return f"{v:g} Hz"

    print(f"max sustained rate: echo {fmt('echo')}, companion {fmt('companion')}")
    if ratio is not None:
        echo_top = be == max(x["rate_hz"] for x in table["echo"])  # then the echo's is a lower bound
        comp_top = bc == max(x["rate_hz"] for x in table["companion"])
        if echo_top and comp_top:
            print("companion / echo: not determined (both kept up at every rate they were run at)")
        else:
            print(f"companion / echo = {'<= ' if echo_top else ''}{ratio:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
