"""``asd-mav evaluate``: {pi, bandpass, tracked, px4pid} × scenarios through the lockstep SITL, tabled."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from asd_mav.errors import ConfigError

#: wall seconds per scenario second the busy processes may run at most (real-time flights take ≈ 1–2)
CPU_LOAD_WALL_PER_S = 4.0

if TYPE_CHECKING:
    from asd_mav.evaluate.metrics import RunMetrics


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, default=Path("evaluate_out"), help="output folder (report, PNGs, logs)"
    )
    parser.add_argument(
        "--quick", action="store_true", help="the CI grid: the pairs the claims need, a few s each"
    )
    parser.add_argument(
        "--controllers", nargs="+", default=[], help="only these controllers (pi bandpass tracked px4pid ...)"
    )
    parser.add_argument(
        "--scenarios",
        nargs="+",
        default=[],
        help="scenario file stems in configs/scenarios (default: the grid)",
    )
    parser.add_argument("--duration-s", type=float, default=None, help="scenario seconds of every flight")
    parser.add_argument(
        "--workers", type=int, default=None, help="parallel flights (1 or 2; default 2, 1 with --realtime)"
    )
    parser.add_argument(
        "--realtime",
        action="store_true",
        help="fly the SITL in real time, not lockstep (a real link's timing; one flight at a time)",
    )
    parser.add_argument(
        "--rt-priority",
        type=int,
        metavar="N",
        help="with --realtime: fly under SCHED_FIFO priority N, the SITL too (Linux, root)",
    )
    parser.add_argument(
        "--cpu-load",
        type=int,
        default=0,
        metavar="N",
        help="with --realtime: N busy processes (normal scheduling) run while the flights fly, stopped after",
    )
    parser.add_argument(
        "--link-jitter",
        nargs="?",
        const="jitter_p99_5ms",
        default=None,
        metavar="PROFILE",
        help="with --realtime: the UDP impairment proxy between companion and SITL (default profile "
        "jitter_p99_5ms: p99 ≈ 5 ms added to the sample-to-setpoint round trip)",
    )
    parser.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=None,
        metavar="N",
        help="SITL seeds: every flight once per seed, figures as median and range over them "
        "(default: 1 2 3 4 5; --quick: 1)",
    )
    parser.add_argument(
        "--no-logs", action="store_true", help="delete each flight's MCAP logs after measuring"
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="measure flights whose logs are complete in OUT/logs, fly the rest",
    )
    parser.add_argument(
        "--report-only", action="store_true", help="re-render OUT/results.json without flying"
    )


def run(args: argparse.Namespace) -> int:
    from asd_mav.evaluate.conditions import LINK_JITTER, CpuLoad
    from asd_mav.evaluate.grid import ALL, DEFAULT_SEEDS, case_for, full_grid, jobs_for, quick_grid
    from asd_mav.evaluate.report import from_json, write_report
    from asd_mav.evaluate.runner import run_jobs

    command = "asd-mav evaluate " + shlex.join(sys.argv[2:]) if len(sys.argv) > 1 else ""
    if args.report_only:
        path = args.out / "results.json"
        if not path.is_file():
            raise ConfigError("--report-only", f"no {path}")
        md = write_report(from_json(json.loads(path.read_text())), args.out, command=command)
        print(md.read_text())
        return 0
    if args.duration_s is not None and not args.duration_s > 0:
        raise ConfigError("--duration-s", f"must be > 0, got {args.duration_s}")
    workers = args.workers if args.workers is not None else (1 if args.realtime else 2)
    if not 1 <= workers <= 2:
        raise ConfigError("--workers", f"must be 1 or 2, got {workers}")
    if args.realtime and workers != 1:
        raise ConfigError("--workers", "real-time flights run one at a time (two would share the cores)")
    if args.rt_priority is not None:
        if not args.realtime:
            raise ConfigError("--rt-priority", "only with --realtime (lockstep timing does not depend on it)")
        from asd_mav.companion.setup import set_realtime_priority

        set_realtime_priority(args.rt_priority)  # flights run in this process; the SITL child inherits it
    if (args.cpu_load or args.link_jitter) and not args.realtime:
        flag = "--cpu-load" if args.cpu_load else "--link-jitter"
        raise ConfigError(flag, "only with --realtime (lockstep timing does not depend on it)")
    if args.link_jitter is not None and args.link_jitter not in LINK_JITTER:
        known = list(LINK_JITTER)
        raise ConfigError("--link-jitter", f"unknown profile {args.link_jitter!r} (expected one of {known})")
    if args.scenarios:
        kinds = tuple(args.controllers) or ALL
        cases = tuple(case_for(s, kinds, args.duration_s or 12.0) for s in args.scenarios)
    else:
        cases = quick_grid() if args.quick else full_grid()
    jobs = jobs_for(cases, controllers=tuple(args.controllers), duration_s=args.duration_s, quick=args.quick,
                    seeds=tuple(args.seeds or ((1,) if args.quick else DEFAULT_SEEDS)),
                    realtime=args.realtime, link_jitter=args.link_jitter)  # fmt: skip
    if not jobs:
        raise ConfigError("--controllers", "no flight left to run")

    def progress(r: RunMetrics) -> None:
        if not sys.stderr.isatty():
            print(f"done {r.scenario}/{r.controller}/seed{r.seed}", file=sys.stderr, flush=True)

    # the busy processes end by themselves after a generous bound on the whole evaluation's wall time
    bound_s = sum(CPU_LOAD_WALL_PER_S * (j.duration_s + 15.0) for j in jobs)
    with CpuLoad(args.cpu_load, bound_s):
        results = run_jobs(
            jobs,
            args.out / "logs",
            workers=workers,
            keep_logs=not args.no_logs,
            resume=args.resume,
            on_result=progress,
        )
    md = write_report(results, args.out, command=command)
    print(md.read_text())
    return 0 if all(r.outcome != "error" for r in results) else 1
