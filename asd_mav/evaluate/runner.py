"""Fly the evaluation jobs through the real SITL in lockstep (``asd_mav.companion.sim.run_sim``), in parallel
worker processes, and measure each flight (``asd_mav.evaluate.metrics``)."""

from __future__ import annotations

import contextlib
import dataclasses
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import TYPE_CHECKING

from asd_mav.evaluate.conditions import LinkProxy
from asd_mav.evaluate.grid import Job
from asd_mav.evaluate.metrics import Envelope, RunMetrics, measure
from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.reader import load_topics

if TYPE_CHECKING:
    from asd_mav.companion.setup import CompanionPlan

#: scenario seconds skipped before measuring (controller and hold transients after SETTLE)
SKIP_S = 2.0
QUICK_SKIP_S = 0.5
MAX_WORKERS = 2
#: wall ms the SITL waits for a stamped setpoint before pacing in real time. The default 100 ms is shorter
#: than the stalls of a companion on a 2-core machine shared by several jobs (load ≈ 8–10): a 120 s flight
#: saw 6 lockstep timeouts and, in the real-time fallback, flipped over. The evaluation needs lockstep to
#: hold, so it waits much longer (every timeout that still happens is counted in the metrics).
LOCKSTEP_TIMEOUT_MS = 20000.0


def logged_phases(companion_log: Path) -> tuple[str, tuple[tuple[str, float], ...]]:
    """The outcome and the (phase, simulated s entered) list from a companion log's ``/events``."""
    ev = load_topics(companion_log, {T.EVENTS: ["kind", "text"]}, workers=1).topic(T.EVENTS)
    phases: list[tuple[str, float]] = []
    outcome = ""
    for kind, text, t_ns in zip(ev.get("kind", ()), ev.get("text", ()), ev.get("t_pub_ns", ()), strict=False):
        if str(kind) == "phase":
            phases.append((str(text), float(t_ns) * 1e-9))
        elif str(kind) == "outcome":
            outcome = str(text).split(":", 1)[0]
    return outcome, tuple(phases)


def job_log_dir(job: Job, log_dir: Path) -> Path:
    """Where one flight's two logs go: ``log_dir/<scenario>/<controller>/seed<N>``."""
    return log_dir / job.case.scenario / job.controller / f"seed{job.seed}"


def existing_logs(job: Job, log_dir: Path) -> tuple[Path, Path] | None:
    """The (companion, SITL) logs of a finished earlier flight of ``job`` under ``log_dir``, if any."""
    out = job_log_dir(job, log_dir)
    comp, sitl = sorted(out.glob("*-companion.mcap")), sorted(out.glob("*-sitl.mcap"))
    if len(comp) != 1 or len(sitl) != 1:
        return None
    try:
        outcome, _ = logged_phases(comp[0])
    except Exception:  # an unreadable log is flown again
        return None
    return (comp[0], sitl[0]) if outcome else None


def run_job(
    job: Job, log_dir: Path, *, keep_logs: bool = True, analyze_logs: bool = True, resume: bool = False
) -> RunMetrics:
    """Fly one job (lockstep SITL subprocess + in-process companion) and measure it; never raises (the
    metrics carry the outcome and the problem). ``resume``: measure an earlier flight's logs instead of
    flying again when they are complete."""
    start = time.monotonic()
    skip = QUICK_SKIP_S if job.quick else SKIP_S
    try:
        found = existing_logs(job, log_dir) if resume else None
        if found is not None:
            outcome, phases = logged_phases(found[0])
            return measure(
                job.case.scenario, job.controller, job.duration_s, outcome, phases, *found,
                skip_s=skip, wall_s=float("nan"), analyze_logs=analyze_logs, seed=job.seed,
            )  # fmt: skip
        return _fly(job, log_dir, keep_logs=keep_logs, analyze_logs=analyze_logs, start=start)
    except Exception as exc:  # one failed flight must not end the evaluation
        return _failed(job, f"{type(exc).__name__}: {exc}", time.monotonic() - start)


def _fly(job: Job, log_dir: Path, *, keep_logs: bool, analyze_logs: bool, start: float) -> RunMetrics:
    from asd_mav.companion.setup import make_plan
    from asd_mav.evaluate.variants import VARIANTS, base_kind, variant_plan

    kind = base_kind(job.controller)
    plan = make_plan(controller=kind, scenario=job.case.scenario_path, duration_s=job.duration_s)
    plan = dataclasses.replace(plan, controller_path=job.case.controller_config)
    if job.controller in VARIANTS:
        plan = variant_plan(plan, job.controller)
    if job.quick:  # a lower, shorter hover before the scenario
        fl = dataclasses.replace(plan.config.flight, takeoff_altitude_m=0.4, settle_s=0.5)
        plan = dataclasses.replace(plan, config=dataclasses.replace(plan.config, flight=fl))
    out = job_log_dir(job, log_dir)
    if out.exists():
        shutil.rmtree(out)
    # a guard against a hung flight only: lockstep flights on a loaded 2-core machine ran at 0.1× real time
    # (a 12 s scenario took > 130 s of wall time and ended as a fault), so the budget is 100× the flight
    wall_limit = 100.0 * (job.duration_s + 10.0)
    with LinkProxy(job.link_jitter, job.seed) if job.link_jitter else contextlib.nullcontext() as link:
        return _fly_with(
            job, plan, out, wall_limit, link, keep_logs=keep_logs, analyze_logs=analyze_logs, start=start
        )


def _fly_with(
    job: Job,
    plan: CompanionPlan,
    out: Path,
    wall_limit: float,
    link: LinkProxy | None,
    *,
    keep_logs: bool,
    analyze_logs: bool,
    start: float,
) -> RunMetrics:
    from asd_mav.companion.sim import SimOptions, run_sim
    from asd_mav.evaluate.variants import PLANT_DELAY_SAMPLES

    delay = PLANT_DELAY_SAMPLES.get(job.controller, 0)
    opts = SimOptions(
        out_dir=out,
        seed=job.seed,
        max_wall_s=wall_limit,
        lockstep=not job.realtime,
        sitl_args=(() if job.realtime else ("--lockstep-timeout-ms", repr(LOCKSTEP_TIMEOUT_MS)))
        + (("--actuator-delay-s", repr(delay * plan.config.loop_period_s)) if delay else ()),
        link_proxy=link.attach if link is not None else None,
    )
    res = run_sim(plan, opts)
    try:
        m = measure(
            job.case.scenario,
            job.controller,
            job.duration_s,
            res.companion.outcome.value,
            res.companion.phases,
            res.companion_log,
            res.sitl_log,
            skip_s=QUICK_SKIP_S if job.quick else SKIP_S,
            wall_s=time.monotonic() - start,
            analyze_logs=analyze_logs,
            seed=job.seed,
        )
        if res.companion.outcome.value != "completed":
            m = dataclasses.replace(m, problem=(m.problem or "") + f" flight: {res.companion.text}")
    except Exception as exc:
        m = _failed(job, f"measuring: {type(exc).__name__}: {exc}", time.monotonic() - start)
    if not keep_logs:
        shutil.rmtree(out, ignore_errors=True)
    return m


def _failed(job: Job, problem: str, wall_s: float) -> RunMetrics:
    nan = float("nan")
    floats = {
        f.name: nan
        for f in dataclasses.fields(RunMetrics)
        if f.name
        not in ("scenario", "controller", "outcome", "window_s", "envelope", "problem", "extra", "seed")
    }
    floats.update(duration_s=job.duration_s, wall_s=wall_s)
    return RunMetrics(
        scenario=job.case.scenario,
        controller=job.controller,
        outcome="error",
        window_s=(nan, nan),
        envelope=Envelope((), ()),
        problem=problem,
        seed=job.seed,
        **floats,  # type: ignore[arg-type]  # every remaining field is a float
    )


def run_jobs(
    jobs: Sequence[Job],
    log_dir: Path,
    *,
    workers: int = MAX_WORKERS,
    keep_logs: bool = True,
    analyze_logs: bool = True,
    resume: bool = False,
    progress: bool | None = None,
    on_result: Callable[[RunMetrics], None] | None = None,
) -> list[RunMetrics]:
    """Run ``jobs`` in up to ``workers`` (≤ 2) processes; results in job order. A tqdm bar on stderr when it
    is a terminal (``progress=None``)."""
    from tqdm import tqdm

    workers = max(1, min(MAX_WORKERS, workers, len(jobs)))
    show = sys.stderr.isatty() if progress is None else progress
    bar = tqdm(total=len(jobs), desc="evaluate", unit="flight", disable=not show, file=sys.stderr)
    results: dict[int, RunMetrics] = {}
    try:
        if workers == 1:
            for i, job in enumerate(jobs):
                bar.set_postfix_str(job.name)
                results[i] = run_job(
                    job, log_dir, keep_logs=keep_logs, analyze_logs=analyze_logs, resume=resume
                )
                if on_result is not None:
                    on_result(results[i])
                bar.update(1)
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                futs: dict[Future[RunMetrics], int] = {
                    pool.submit(
                        run_job, job, log_dir, keep_logs=keep_logs, analyze_logs=analyze_logs, resume=resume
                    ): i
                    for i, job in enumerate(jobs)
                }
                for fut in as_completed(futs):
                    i = futs[fut]
                    results[i] = fut.result()
                    bar.set_postfix_str(jobs[i].name)
                    if on_result is not None:
                        on_result(results[i])
                    bar.update(1)
    finally:
        bar.close()
    return [results[i] for i in range(len(jobs))]
