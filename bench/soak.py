"""Soak: a long real-time flight at 500 Hz (default 10 minutes): memory growth, deadline misses, counters.

    .venv/bin/python bench/soak.py [--minutes 10] [--rate-hz 500] [--rt-priority 50] [--json] [--out DIR]

The companion (in this process) flies the hover scenario against the real ``python -m sitl_plant`` process in
real time (``run_sim`` with ``lockstep=False``), both writing their MCAP logs. A sampler thread reads the
resident set size (``/proc/PID/status`` VmRSS) of this process, of the SITL and of the companion's log writer
process every 5 s.

Reported: RSS of both at 60 s (after warm-up) and at the end, and the growth between (goal < 20 MB), with
the growth rate per minute; loop latency p50/p99/max and deadline misses (latency above one period), and how
the misses cluster (misses in the worst second vs the rest: stalls of the machine show as bursts); the
maximum true tilt (SITL truth, every 10th sample); late
samples (gaps > 3 periods); the SITL's counters from its last ``/sitl/stats`` (real-time overruns, rejected
inputs, traffic); message counts of both logs; how every sample fared, from the SITL's log (answered,
conflated into a newer one, stale: ``bench/loop_latency.py``); the outcome. The true tilt is reported because
the companion does not check it: on a starved machine the real-time SITL falls behind the wall clock and the
hover can diverge while the companion still reports "completed" (see docs/hardening.md); ``--rt-priority``
helps.

Beside the flight a probe on each core (``bench/stall_probe.py``) records the machine's own stalls; the
answers slower than 2 ms are matched to them (``slow_answers``: how many overlap one; the 10 slowest, each
with the longest stall it overlaps): a stall the probes saw too is the machine's, not the companion's.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader

from asd_mav.companion.app import Companion
from asd_mav.companion.setup import make_plan, set_realtime_priority
from asd_mav.companion.sim import SimOptions, run_sim, with_duration
from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.reader import list_topics, load_topics
from asd_mav.testing.procs import children_running

sys.path.insert(0, str(Path(__file__).resolve().parent))
import stall_probe  # (sibling bench scripts)
from loop_latency import answer_counts


def rss_mb(pid: int | str) -> float | None:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    m = re.search(r"VmRSS:\s+(\d+) kB", text)
    return int(m.group(1)) / 1024 if m else None


def sitl_pid_of(comp: Companion, what: str = "sitl_plant") -> int | None:
    """The child of this process whose command line holds ``what`` (run_sim starts exactly one SITL, the
    log one writer: ``writer_process_main``)."""
    found = children_running(what)
    return found[0] if found else None


def stall_summary(stalls: list[stall_probe.Stall], cpus: list[int]) -> dict[str, Any]:
    """Per core: the probe's stalls over 2 and 5 ms and the longest (ms; 0: none over the probe's 1 ms)."""
    out: dict[str, Any] = {}
    for cpu in cpus:
        ms = [s.ms for s in stalls if s.cpu == cpu]
        out[str(cpu)] = {
            "over_2ms": sum(m > 2 for m in ms),
            "over_5ms": sum(m > 5 for m in ms),
            "max_ms": round(max(ms, default=0.0), 2),
        }
    return out


def slow_answers(
    latency_us: np.ndarray, wall_ns: np.ndarray, stalls: list[stall_probe.Stall], over_ms: float = 2.0
) -> dict[str, Any]:
    """The answers slower than ``over_ms`` and how many of them overlap a stall a probe saw on some core
    (the answer's span: its latency before its record's wall time, ± 1 ms for the stamping); the 10 slowest
    with the longest stall each overlaps (ms, None: none)."""
    slack = 1_000_000
    idx = np.argsort(latency_us)[::-1]
    slow = [int(i) for i in idx if latency_us[i] > over_ms * 1000]
    worst = []
    coinciding = 0
    for rank, i in enumerate(slow if len(slow) >= 10 else [int(j) for j in idx[:10]]):
        lo, hi = int(wall_ns[i] - latency_us[i] * 1000) - slack, int(wall_ns[i]) + slack
        hit = [s.ms for s in stalls if s.start_wall_ns < hi and s.end_wall_ns > lo]
        if latency_us[i] > over_ms * 1000 and hit:
            coinciding += 1
        if rank < 10:
            worst.append((round(float(latency_us[i]) / 1000, 2), round(max(hit), 2) if hit else None))
    return {f"over_{over_ms:g}ms": len(slow), "overlapping_a_machine_stall": coinciding, "slowest_ms": worst}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rate-hz", type=float, default=500.0)
    ap.add_argument("--out", type=Path)
    ap.add_argument(
        "--rt-priority",
        type=int,
        metavar="N",
        help="SCHED_FIFO priority for both processes (needs CAP_SYS_NICE)",
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.rt_priority is not None:
        set_realtime_priority(args.rt_priority)
    out = args.out or Path(tempfile.mkdtemp(prefix="soak-"))
    out.mkdir(parents=True, exist_ok=True)
    duration = args.minutes * 60.0
    # the flight: take-off and settle (~3 s), then hover for the soak duration, then land
    plan = with_duration(make_plan(scenario="hover", loop_rate_hz=args.rate_hz), duration)
    samples: list[tuple[float, float | None, float | None, float | None]] = []
    stop = threading.Event()
    t_start = time.monotonic()

    def sampler(comp: Companion) -> None:
        sitl_pid = writer_pid = None
        while not stop.is_set():
            if sitl_pid is None:
                sitl_pid = sitl_pid_of(comp)
            if writer_pid is None:
                writer_pid = sitl_pid_of(comp, "writer_process_main")
            samples.append(
                (
                    time.monotonic() - t_start,
                    rss_mb("self"),
                    rss_mb(sitl_pid) if sitl_pid else None,
                    rss_mb(writer_pid) if writer_pid else None,
                )
            )
            stop.wait(5.0)

    def on_companion(comp: Companion) -> None:
        threading.Thread(target=sampler, args=(comp,), daemon=True).start()

    probes = stall_probe.start(out)
    try:
        res = run_sim(
            plan, SimOptions(out, lockstep=False, max_wall_s=duration + 120.0), on_companion=on_companion
        )
    finally:
        stalls, probe_fifo = stall_probe.stop(probes)
    stop.set()
    c = res.companion

    def at(t: float, col: int) -> float | None:
        vals = [s[col] for s in samples if s[0] >= t and s[col] is not None]
        return vals[0] if vals else None

    def last(col: int) -> float | None:
        vals = [s[col] for s in samples if s[col] is not None]
        return vals[-1] if vals else None

    t_end = samples[-1][0] if samples else 0.0
    growth: dict[str, Any] = {}
    for name, col in (("companion", 1), ("sitl", 2), ("log_writer", 3)):
        a, b = at(60.0, col), last(col)
        growth[name] = {
            "rss_at_60s_mb": a,
            "rss_end_mb": b,
            "growth_mb": None if a is None or b is None else b - a,
            "growth_mb_per_min": None
            if a is None or b is None or t_end <= 60
            else (b - a) / ((t_end - 60) / 60),
        }
    # deadline misses per wall second from the companion's /controller records (columnar reader: fast)
    ctl = load_topics(res.companion_log, {T.CONTROLLER: ["deadline_miss", "latency_us", "_wall_ns"]}).topic(
        T.CONTROLLER
    )
    secs = (ctl["_wall_ns"].astype(np.int64) // 1_000_000_000).astype(np.int64)
    miss = ctl["deadline_miss"].astype(bool)
    per_s = np.bincount(secs - secs.min(), weights=miss) if len(secs) else np.zeros(1)
    worst = int(per_s.max())
    seconds_with_misses = int((per_s > 0).sum())
    counts = list_topics(res.companion_log)
    tr = load_topics(res.sitl_log, {T.SITL_TRUTH: ["euler_rad"]}).topic(T.SITL_TRUTH)
    tilt = np.degrees(np.abs(tr["euler_rad"][:, :2])).max(axis=1)
    t_tr = tr["t_pub_ns"] / 1e9
    over = np.nonzero(tilt > 5.0)[0]
    tilt_deg = float(tilt.max()) if len(tilt) else float("nan")
    first_over_5 = float(t_tr[over[0]]) if len(over) else None
    sitl_stats: dict[str, Any] = {}
    with open(res.sitl_log, "rb") as f:
        for _s, _ch, m in make_reader(f).iter_messages(topics=[T.SITL_STATS]):
            sitl_stats = json.loads(m.data)
    sitl_counts = list_topics(res.sitl_log)
    lat = c.latency
    report = {
        "minutes": args.minutes,
        "rate_hz": args.rate_hz,
        "outcome": c.outcome.value,
        "text": c.text,
        "wall_s": res.wall_s,
        "sim_s": c.sim_time_s,
        "steps": c.steps,
        "memory": growth,
        # (no log_writer figures when the companion writes its log inline: log_writer = "auto" below 4 cores)
        "memory_goal_ok": all(
            (g["growth_mb"] is not None or who == "log_writer") and (g["growth_mb"] or 0.0) < 20
            for who, g in growth.items()
        ),
        "latency_us": {"p50": lat.p50_us, "p99": lat.p99_us, "max": lat.max_us},
        "deadline_misses": lat.deadline_misses,
        "deadline_miss_fraction": lat.deadline_misses / max(1, lat.count),
        "seconds_with_misses": seconds_with_misses,
        "seconds_total": len(per_s),
        "worst_second_misses": worst,
        "max_tilt_deg": tilt_deg,
        "first_tilt_over_5deg_sim_s": first_over_5,
        "fraction_of_time_tilt_over_5deg": float(len(over) / max(1, len(tilt))),
        "machine_stalls": stall_summary(stalls, [cpu for cpu, _p, _f in probes]),
        "stall_probe_fifo": probe_fifo,
        "slow_answers": slow_answers(ctl["latency_us"], ctl["_wall_ns"].astype(np.int64), stalls),
        "late_samples": c.late_samples,
        "conflated": c.conflated,
        "samples": answer_counts(res.sitl_log, args.rate_hz, res.companion_log),
        "rejected": c.rejected,
        "sitl_stats": sitl_stats,
        "companion_log_counts": {
            k: v for k, v in sorted(counts.items()) if not k.startswith(f"{T.MAVLINK_PREFIX}in/")
        },
        "sitl_log_messages": sum(sitl_counts.values()),
        "rss_samples": [(round(t, 1), *r) for t, *r in samples[:: max(1, len(samples) // 30)]],
        "logs": [str(res.companion_log), str(res.sitl_log)],
    }
    if args.json:
        print(json.dumps(report))
    else:
        print(json.dumps(report, indent=1))
    print(f"soak: misses per second p50 {np.median(per_s):.0f}, max {per_s.max():.0f}", file=sys.stderr)
    return 0 if c.outcome.value in ("completed", "stopped") else 1


if __name__ == "__main__":
    sys.exit(main())
