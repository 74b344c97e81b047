"""End-to-end timing: lockstep speed of the full companion + SITL, with MCAP logging on and off.

    .venv/bin/python bench/timing.py [--duration-s 10] [--repeats 2] [--realtime] [--json] [--floor]

Each run flies the hover scenario in lockstep (the SITL process + the companion in this process over UDP,
exactly ``asd-mav sim``'s path) and measures: wall time of the flight, simulated time flown, their ratio
(the lockstep speed), the companion's CPU time per controller step (this process), and the SITL's CPU time
per simulated second (``RUSAGE_CHILDREN``). Two configurations, interleaved ``--repeats`` times:

- **logs on**: both processes write their MCAP logs (every MAVLink message in and out, ``/controller``,
  ``/sitl/truth`` at 1 kHz), as ``asd-mav sim`` does;
- **logs off**: neither writes a log.

The on/off ratios are the cost of logging. With logs on it also times, on the loop thread, each iteration's
log work: keeping the step's ``/controller`` row (``controller_row``, after the setpoint is out) and its
hand-over (``Companion._flush_logs``: the bytes of what came in and went out, the row, one marshal a step
and, every 0.25 s, one non-blocking write to the log's writer process, which builds the record, as
``asd-mav`` logs):
p50/p99/max µs per iteration that stepped the controller (goal: p99 ≤ 20 µs), wall (``log_loop_*``, which
includes being preempted) and the thread's CPU time (``log_loop_cpu_*``, the cost itself). The companion's CPU
figure is this process only; the writer process's CPU is ``writer_cpu_s_per_sim_s``. Related figures live
elsewhere, not repeated here: per-message logging cost in ``bench/analyze_speed.py``; in-process and
bare-responder lockstep speed in ``bench/sim_speed.py``; real-time loop latency against a bare echo in
``bench/loop_latency.py``.
On a shared machine the wall figures include waiting for a core; the CPU figures are the steadier ones.
``--realtime`` flies against the SITL in real time instead (the companion as ``asd-mav`` flies a real-time
vehicle, TIMESYNC included): the speeds are then ≈ 1, but the loop's logging figures are those of a loop that
sleeps between samples, on colder caches than in lockstep.
``--floor`` also flies the hand-over replaced by the least any hand-over must do (``floor_refs``: references
to the step's datagrams and rows kept, as a writer thread would take them; ``floor_marshal``: those made one
marshal object, as any crossing to a writer process must), timed the same way: where the p99 of a floor is
above the goal, no design of the hand-over on this machine meets it.
"""

from __future__ import annotations

import argparse
import json
import marshal
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from asd_mav.companion import app
from asd_mav.companion.app import Companion
from asd_mav.companion.setup import make_plan
from asd_mav.companion.sim import SimOptions, sitl_command, stop_process, with_duration
from asd_mav.link.transport import UdpTransport
from asd_mav.mcaplog.writer import SessionLog


def children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def floor_hand_over(comp: Companion, kind: str) -> Callable[[], None]:
    """A stand-in for ``Companion._flush_logs`` doing the least any hand-over must (``--floor``; the log it
    feeds stays empty): ``refs`` keeps references to the step's datagrams in and out and its rows (a writer
    thread would take them so); ``marshal`` also makes them one ``marshal`` object a step (what crossing to
    a writer process costs at the least). Bounded: the kept steps are let go every 125."""
    link = comp.link
    kept: list[object] = []

    def hand_over() -> None:
        ins, outs, rows = link._in_log, link._out_log, comp._records
        if kind == "refs":
            kept.append((tuple(ins), tuple(outs), tuple(rows)))
        else:
            grams = [(rx[0].data, rx[1], rx[0].recv_wall_ns) for rx in ins if type(rx) is tuple]
            sent = [(m, t) for m, t in outs if type(m) is bytes]  # (a message on its fields: not timed)
            kept.append(marshal.dumps((grams, sent, list(rows)), 2))
        ins.clear()
        outs.clear()
        rows.clear()
        if len(kept) > 125:
            kept.clear()

    return hand_over


def fly(
    duration_s: float, logs: bool, out: Path, k: int, realtime: bool = False, floor: str | None = None
) -> dict[str, Any]:
    plan = with_duration(make_plan(scenario="hover"), duration_s)
    transport = UdpTransport(listen=("127.0.0.1", 0))
    port = transport.local_address[1]
    sitl_log = out / f"sitl-{k}.mcap"
    cmd = sitl_command(port, plan, SimOptions(out, lockstep=not realtime), sitl_log)
    if not logs:
        i = cmd.index("--log")
        del cmd[i : i + 2]
    log = SessionLog(out / f"companion-{k}.mcap", metadata=plan.metadata(), process=True) if logs else None
    cpu_child0 = children_cpu_s()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ctrl = plan.build_controller()
    comp = Companion(transport, plan.config, ctrl, plan.output, plan.scenario, log=log, realtime=realtime)
    log_ns: list[int] = []
    log_cpu_ns: list[int] = []
    flush = comp._flush_logs if floor is None else floor_hand_over(comp, floor)
    build = app.controller_row
    pending = [0, 0]  # this iteration's /controller row keeping so far: wall ns, CPU ns

    def timed_build(*a: Any, **k: Any) -> tuple[Any, ...]:  # keeping the row is logging too
        c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
        rec = build(*a, **k)
        pending[0] += time.perf_counter_ns() - t0
        pending[1] += time.thread_time_ns() - c0
        return rec

    def timed_flush() -> None:  # the loop thread's share of logging, per iteration that stepped
        steps = comp.steps
        c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
        flush()
        if comp.steps != getattr(timed_flush, "last", -1):
            log_ns.append(time.perf_counter_ns() - t0 + pending[0])
            log_cpu_ns.append(time.thread_time_ns() - c0 + pending[1])
        pending[0] = pending[1] = 0
        timed_flush.last = steps  # type: ignore[attr-defined]

    comp._flush_logs = timed_flush  # type: ignore[method-assign]
    app.controller_row = timed_build  # type: ignore[assignment]
    cpu0, wall0 = time.process_time(), time.monotonic()
    try:
        res = comp.run(max_wall_s=30 + 20 * duration_s)
    finally:
        app.controller_row = build  # type: ignore[assignment]
        wall = time.monotonic() - wall0
        cpu = time.process_time() - cpu0
        transport.close()
        if log is not None:
            log.close()  # waits for the writer process: its CPU time is counted here
        cpu_child1 = children_cpu_s()
        rc = stop_process(proc)
    sitl_cpu = children_cpu_s() - cpu_child1
    writer_cpu = cpu_child1 - cpu_child0
    return {
        "logs": logs,
        **({"floor": floor} if floor else {}),
        "outcome": res.outcome.value,
        "sitl_rc": rc,
        "wall_s": wall,
        "sim_s": res.sim_time_s,
        "speed_sim_per_wall": res.sim_time_s / wall,
        "companion_cpu_us_per_step": cpu / max(1, res.steps) * 1e6,
        "sitl_cpu_s_per_sim_s": sitl_cpu / max(1e-9, res.sim_time_s),
        "writer_cpu_s_per_sim_s": writer_cpu / max(1e-9, res.sim_time_s),
        "steps": res.steps,
        **(log_cost_us(log_ns, "log_loop") if logs else {}),
        **(log_cost_us(log_cpu_ns, "log_loop_cpu") if logs else {}),
    }


def log_cost_us(ns: list[int], name: str) -> dict[str, float]:
    """p50/p99/max of the loop thread's logging per stepped iteration, µs (``name``: wall or CPU)."""
    if not ns:
        return {}
    s = sorted(ns)
    q = lambda p: s[min(len(s) - 1, int(p * len(s)))] / 1000.0  # noqa: E731
    return {f"{name}_p50_us": q(0.5), f"{name}_p99_us": q(0.99), f"{name}_max_us": s[-1] / 1000.0}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration-s", type=float, default=10.0, help="hover scenario length, simulated s (10)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--realtime", action="store_true", help="the SITL in real time (default: lockstep)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument(
        "--floor",
        action="store_true",
        help="also fly with the hand-over replaced by the least any must do (references kept; and one "
        "marshal a step): the floor of the loop thread's logging cost on this machine",
    )
    args = ap.parse_args()
    out = Path(tempfile.mkdtemp(prefix="timing-"))
    runs: list[dict[str, Any]] = []
    for _ in range(args.repeats):
        for logs in (True, False):
            runs.append(fly(args.duration_s, logs, out, len(runs), args.realtime))
            if not args.json:
                print(json.dumps(runs[-1]), flush=True)
    floors: list[dict[str, Any]] = []
    for _ in range(args.repeats if args.floor else 0):
        for kind in ("refs", "marshal"):
            floors.append(fly(args.duration_s, True, out, len(runs) + len(floors), args.realtime, kind))
            if not args.json:
                print(json.dumps(floors[-1]), flush=True)

    def med(key: str, logs: bool) -> float:
        return statistics.median(x[key] for x in runs if x["logs"] is logs)

    keys = ("speed_sim_per_wall", "companion_cpu_us_per_step", "sitl_cpu_s_per_sim_s")
    log_keys = (
        "log_loop_p50_us",
        "log_loop_p99_us",
        "log_loop_max_us",
        "log_loop_cpu_p50_us",
        "log_loop_cpu_p99_us",
        "writer_cpu_s_per_sim_s",
    )
    summary: dict[str, Any] = {
        "on": {k: med(k, True) for k in keys + log_keys},
        "off": {k: med(k, False) for k in keys},
        "ratio_on_off": {k: med(k, True) / med(k, False) for k in keys},
        "runs": runs,
    }
    floor_keys = ("log_loop_p50_us", "log_loop_p99_us", "log_loop_max_us")
    for kind in ("refs", "marshal") if floors else ():
        summary[f"floor_{kind}"] = {
            k: statistics.median(x[k] for x in floors if x["floor"] == kind) for k in floor_keys
        }
    summary["floor_runs"] = floors
    names = ("on", "off", "ratio_on_off") + (("floor_refs", "floor_marshal") if floors else ())
    if args.json:
        print(json.dumps(summary))
    else:
        for name in names:
            print(name, json.dumps({k: round(v, 3) for k, v in summary[name].items()}))
    return 0 if all(x["outcome"] == "completed" for x in runs + floors) else 1


if __name__ == "__main__":
    sys.exit(main())
