"""Running a sweep on Dask distributed: a ``LocalCluster`` here, or the ``dask scheduler`` at an address.

Each flight is one task (:func:`asd_mav.sweep.flight.fly_task` on a small :class:`FlightTask`); the client
writes each row to the table as its task completes. A worker lost mid-flight is Dask's to handle: the
scheduler gives its tasks to another worker (up to ``distributed.scheduler.allowed-failures`` times, then
the flight is a row with outcome ``error``). ``resume`` skips every flight already in the table.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from asd_mav.errors import AsdMavError
from asd_mav.sweep.flight import FlightTask, Mode, failed_row, flight_key
from asd_mav.sweep.sample import draw_sample
from asd_mav.sweep.spec import SweepSpec
from asd_mav.sweep.table import ResultTable

#: how often the progress bar's running count and rate are refreshed (wall s)
PROGRESS_REFRESH_S = 2.0


class SweepStopped(Exception):
    """A sweep stopped by a signal (raised from the handler ``asd-mav sweep`` installs): the rows written so
    far stay, the cluster is closed on the way out, ``--resume`` finishes the rest."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@dataclass(frozen=True, slots=True)
class SweepOptions:
    """How to run: where the table goes, the sample count (None: the spec's), the cluster (a scheduler
    address, or ``workers`` local processes), the flight mode, resume, logs, progress bar (None: on a
    terminal)."""

    out_dir: Path
    samples: int | None = None
    scheduler: str | None = None
    workers: int = 2
    mode: Mode = Mode.INPROCESS
    resume: bool = False
    keep_logs: bool = False
    progress: bool | None = None


@dataclass(frozen=True, slots=True)
class SweepRun:
    """What a run did: flights in the sweep, found finished already, flown now, failed now, wall s."""

    total: int
    skipped: int
    flown: int
    failed: int
    wall_s: float

    @property
    def flights_per_hour(self) -> float:
        return self.flown / self.wall_s * 3600.0 if self.wall_s > 0 else math.nan


def tasks_for(spec: SweepSpec, opts: SweepOptions) -> list[FlightTask]:
    """Every flight of the sweep, sample by sample (so a partial sweep has whole samples)."""
    n = spec.samples if opts.samples is None else opts.samples
    if n < 1:
        raise AsdMavError(f"--samples: must be >= 1, got {n}")
    log_dir = str((opts.out_dir / "logs").resolve())
    out: list[FlightTask] = []
    for i in range(n):
        s = draw_sample(spec, i)
        for sc in spec.scenarios:
            for k in spec.controllers:
                out.append(
                    FlightTask(
                        flight_key(sc, k, i),
                        k,
                        sc,
                        spec.duration_s,
                        i,
                        s.seed,
                        s.values,
                        opts.mode,
                        opts.keep_logs,
                        log_dir,
                    )
                )
    return out


def _client(opts: SweepOptions) -> Any:
    from dask.distributed import Client, LocalCluster

    if opts.scheduler is not None:
        try:
            return Client(opts.scheduler, timeout="20s")
        except OSError as exc:
            raise AsdMavError(f"--scheduler: cannot reach {opts.scheduler}: {exc}") from None
    if opts.workers < 1:
        raise AsdMavError(f"--workers: must be >= 1, got {opts.workers}")
    # Ctrl-C on a terminal reaches the whole process group: the worker processes start with SIGINT ignored
    # (inherited), so only this client acts on it and closes them in order.
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        # the scheduler's HTTP server on any free port (no dashboard): several sweeps may run on one machine
        cluster = LocalCluster(
            n_workers=opts.workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            scheduler_kwargs={"dashboard": False},
        )
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)
    return Client(cluster)


def run_sweep(
    spec: SweepSpec,
    opts: SweepOptions,
    *,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> SweepRun:
    """Fly every flight of ``spec`` not yet in ``opts.out_dir``'s table; rows are written as they finish."""
    from dask.distributed import as_completed
    from tqdm import tqdm

    tasks = tasks_for(spec, opts)  # (bad options fail before anything is written)
    table = ResultTable(opts.out_dir)
    done = table.seeds()
    if done and not opts.resume:
        raise AsdMavError(
            f"{table.path} already holds {len(done)} flights: --resume to finish that sweep, or another --out"
        )
    for t in tasks:
        if t.key in done and done[t.key] != t.seed:
            raise AsdMavError(
                f"{table.path}: flight {t.key} there was drawn with another seed (its flight seed "
                f"{done[t.key]}, this sweep's {t.seed}): resume with the --seed it was started with, or use "
                "another --out"
            )
    todo = [t for t in tasks if t.key not in done]
    start = time.monotonic()
    show = sys.stderr.isatty() if opts.progress is None else opts.progress
    bar = tqdm(
        total=len(tasks),
        initial=len(tasks) - len(todo),
        desc=f"sweep {spec.name}",
        unit="flight",
        disable=not show,
        file=sys.stderr,
    )
    flown = failed = 0
    if not todo:
        bar.close()
        return SweepRun(len(tasks), len(tasks), 0, 0, 0.0)
    client = _client(opts)
    try:
        from asd_mav.sweep.flight import fly_task

        by_key = {f"flight-{t.key}": t for t in todo}
        futures = client.map(fly_task, todo, key=list(by_key), retries=0)
        last = 0.0
        for fut in as_completed(futures):
            task = by_key[fut.key]
            try:
                row = fut.result()
            except Exception as exc:  # the task itself failed (e.g. its worker died too often)
                row = failed_row(task, f"{type(exc).__name__}: {exc}", math.nan)
            table.add(row)
            flown += 1
            failed += row.get("outcome") != "completed"
            if on_row is not None:
                on_row(row)
            bar.update(1)
            now = time.monotonic()
            if show and now - last > PROGRESS_REFRESH_S:
                last = now
                running = sum(len(v) for v in client.processing().values())
                rate = flown / (now - start) * 3600.0
                bar.set_postfix_str(f"failed {failed}, running {running}, {rate:.0f} flights/h")
            fut.release()
    finally:
        bar.close()
        cluster = getattr(client, "cluster", None) if opts.scheduler is None else None
        client.close()
        if cluster is not None:
            cluster.close()
    return SweepRun(len(tasks), len(tasks) - len(todo), flown, failed, time.monotonic() - start)


def missing_keys(spec: SweepSpec, opts: SweepOptions, have: Sequence[str]) -> list[str]:
    """The sweep's flights not in ``have``."""
    got = set(have)
    return [t.key for t in tasks_for(spec, opts) if t.key not in got]
