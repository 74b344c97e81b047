"""``asd-mav sweep SPEC.toml``: Monte Carlo flights over a spec's uncertain parameters on Dask, tabled in
``OUT/results.parquet`` as they finish, summarised in ``OUT/summary.md``."""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import signal
import sys
from pathlib import Path
from types import FrameType

from asd_mav.errors import AsdMavError

#: signals that stop a sweep: the rows on disk stay, the cluster is closed, ``--resume`` finishes it
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", type=Path, help="sweep spec TOML (configs/sweeps/default.toml)")
    parser.add_argument("--out", type=Path, default=Path("sweep_out"), help="output folder (sweep_out/)")
    parser.add_argument("--samples", type=int, help="number of samples (overrides the spec's)")
    parser.add_argument(
        "--seed", type=int, help="the spec's seed (overrides it: another draw of the same distributions)"
    )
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


def _arguments() -> list[str]:
    """This command's arguments after ``sweep``."""
    return sys.argv[2:] if sys.argv[1:2] == ["sweep"] else sys.argv[1:]


def _stop(signum: int, _frame: FrameType | None) -> None:
    from asd_mav.sweep.run import SweepStopped

    for s in STOP_SIGNALS:  # a second Ctrl-C does not interrupt closing the cluster
        signal.signal(s, signal.SIG_IGN)
    raise SweepStopped(signum)


def run(args: argparse.Namespace) -> int:
    from asd_mav.sweep.flight import Mode
    from asd_mav.sweep.report import line_db_vs_pi, write_summary
    from asd_mav.sweep.run import SweepOptions, SweepStopped, run_sweep, tasks_for
    from asd_mav.sweep.spec import load_spec
    from asd_mav.sweep.table import ResultTable

    spec = load_spec(args.spec)
    if args.seed is not None:
        if args.seed < 0:
            raise AsdMavError(f"--seed: must be >= 0, got {args.seed}")
        spec = dataclasses.replace(spec, seed=args.seed)
    opts = SweepOptions(
        out_dir=args.out,
        samples=args.samples,
        scheduler=args.scheduler,
        workers=args.workers,
        mode=Mode(args.mode),
        resume=args.resume,
        keep_logs=args.keep_logs,
    )
    previous = {s: signal.signal(s, _stop) for s in STOP_SIGNALS}
    try:
        res = run_sweep(spec, opts)
    except SweepStopped as stop:
        done = ResultTable(args.out).keys()
        left = sum(t.key not in done for t in tasks_for(spec, opts))
        again = _arguments() + ([] if args.resume else ["--resume"])
        print(
            f"asd-mav sweep: stopped by {stop}: {len(done)} flights kept in {ResultTable(args.out).path}, "
            f"{left} left; `asd-mav sweep {shlex.join(again)}` flies them",
            file=sys.stderr,
        )
        return 128 + stop.signum
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    rows = ResultTable(args.out).read().to_pylist()
    table = ResultTable(args.out).compact({"line_db_vs_pi": line_db_vs_pi(rows)})
    rows = table.to_pylist()
    cmd = "asd-mav sweep " + shlex.join(_arguments())
    summary = write_summary(
        spec, rows, args.out, command=cmd, wall_s=res.wall_s if res.flown else float("nan")
    )
    print(
        f"asd-mav sweep: {res.flown} flown ({res.failed} not completed), {res.skipped} already done, "
        f"{len(rows)} rows in {args.out / 'results.parquet'}; "
        f"{res.wall_s:.0f} s wall, {res.flights_per_hour:.0f} flights/h; summary {summary}"
    )
    return 0
