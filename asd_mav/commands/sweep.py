"""``asd-mav sweep SPEC.toml``: Monte Carlo flights over a spec's uncertain parameters on Dask, tabled in
``OUT/results.parquet`` as they finish, summarised in ``OUT/summary.md``."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", type=Path, help="sweep spec TOML (configs/sweeps/default.toml)")
    parser.add_argument("--out", type=Path, default=Path("sweep_out"), help="output folder (sweep_out/)")
    parser.add_argument("--samples", type=int, help="number of samples (overrides the spec's)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS", help="a dask scheduler, e.g. tcp://host:8786")
    where.add_argument("--workers", type=int, default=2, help="local worker processes (2)")
    parser.add_argument(
        "--mode",
        choices=("inprocess", "udp"),
        default="inprocess",
        help="inprocess: SITL and companion in one process (fast); udp: lockstep SITL subprocess over UDP",
    )
    parser.add_argument("--resume", action="store_true", help="fly only the flights not yet in OUT's table")
    parser.add_argument(
        "--keep-logs",
        action="store_true",
        help="keep each flight's MCAP logs on its worker (path in the row)",
    )


def run(args: argparse.Namespace) -> int:
    from asd_mav.sweep.flight import Mode
    from asd_mav.sweep.report import line_db_vs_pi, write_summary
    from asd_mav.sweep.run import SweepOptions, run_sweep
    from asd_mav.sweep.spec import load_spec
    from asd_mav.sweep.table import ResultTable

    spec = load_spec(args.spec)
    opts = SweepOptions(
        out_dir=args.out,
        samples=args.samples,
        scheduler=args.scheduler,
        workers=args.workers,
        mode=Mode(args.mode),
        resume=args.resume,
        keep_logs=args.keep_logs,
    )
    res = run_sweep(spec, opts)
    rows = ResultTable(args.out).read().to_pylist()
    table = ResultTable(args.out).compact({"line_db_vs_pi": line_db_vs_pi(rows)})
    rows = table.to_pylist()
    cmd = "asd-mav sweep " + shlex.join(sys.argv[2:] if sys.argv[1:2] == ["sweep"] else sys.argv[1:])
    summary = write_summary(
        spec, rows, args.out, command=cmd, wall_s=res.wall_s if res.flown else float("nan")
    )
    print(
        f"asd-mav sweep: {res.flown} flown ({res.failed} not completed), {res.skipped} already done, "
        f"{len(rows)} rows in {args.out / 'results.parquet'}; "
        f"{res.wall_s:.0f} s wall, {res.flights_per_hour:.0f} flights/h; summary {summary}"
    )
    return 0
