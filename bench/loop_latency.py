"""Loop latency of the companion against the SITL in real time, beside a bare pymavlink echo.

For each loop rate (default 250, 500, 1000 Hz), in the same run and against the same real-time SITL setup:

- **echo**: a bare pymavlink responder (one socket, ``parse_buffer`` on whole datagrams, ``pack`` +
  ``sendto``) that answers every HIGHRES_IMU with a zero SET_ACTUATOR_CONTROL_TARGET: the floor for any
  Python MAVLink companion on this machine.
- **companion**: the full ``asd-mav sim`` flight (handshake, take-off, hover scenario; controller, hold,
  checks, MCAP logging) with the SITL in real time (``--no-lockstep``) at that loop rate.

Latency is measured the same way for both: from the monotonic clock read right after the datagram with the
HIGHRES_IMU left the socket, to right after the answering ``sendto``. A deadline miss is a latency above one
loop period. Goal: companion p99 within 1.3× the echo's p99.

That clock is the responder's own: it leaves out how long a sample waited in the responder's socket, and a
responder descheduled just after its ``sendto`` counts that time although its answer is already out. So each
run also gives the round trip at the vehicle: from the SITL's send of a HIGHRES_IMU to its read of the first
setpoint stamped with it, both on the SITL's wall clock (what the vehicle waits; the SITL's own delay in
reading is in both responders' figures).

    .venv/bin/python bench/loop_latency.py [--rates 250 500 1000] [--duration-s 5] [--cpu-load N] [--pin]
        [--echo-late-us D] [--rounds N] [--json]

``--cpu-load N`` runs N busy processes (pure Python loops, normal scheduling) for the whole measurement, as a
companion computer busy with other work. For the companion the SITL's log also says how every sample fared:
answered (a setpoint carries its stamp), conflated (skipped for a newer one: no setpoint carries its stamp)
and stale (the SITL read the answer after it had sent two newer samples). The companion's log says whose
doing a stale answer was: read by the companion after the two newer samples had left the SITL (a queue it did
not drain), answered after they had left (two more came while it computed), or neither (answered in time and
read late by the SITL, busy stepping or descheduled).

``--pin`` keeps the SITL on the last CPU and the echo and the companion on the others. On a vehicle the
autopilot has a processor of its own. Unpinned, the SITL is woken by each setpoint (and by its own 2 kHz
ticks), and it often takes the responder's core in the middle of its answer: measured in a 500 Hz flight,
the sendto's own p99 was ≈ 315 µs unpinned and 61 µs pinned. Both responders are measured the same way
either way.

``--echo-late-us D`` also runs the echo answering D µs after each receipt (a spin): an echo as late as the
companion, which computes. On a machine where the SITL shares the cores, when the answer comes matters: a
setpoint that reaches a SITL process that has gone idle since its sample pays for waking it in its own
``sendto`` (measured on a 2-vCPU box at 500 Hz: the echo's ``sendto`` p90 22 µs answering at once, 224–233 µs
answering 130 µs later; at 1000 Hz 24 and 28 µs).

The highest rate each keeps up with: ``bench/max_rate.py`` (uses :func:`echo_run` and :func:`companion_run`).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from asd_mav.companion.latency import LatencyStats
from asd_mav.companion.setup import make_plan, set_realtime_priority
from asd_mav.companion.sim import SimOptions, run_sim, stop_process
from asd_mav.mav import mavlink
from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.reader import load_topics
from asd_mav.testing.latency import latency_stats


@dataclass(frozen=True, slots=True)
class LoopRun:
    """One measured run: the responder's latency statistics (µs) and the SITL's log of the same run."""

    rate_hz: float
    latency: LatencyStats
    sitl_log: Path
    outcome: str | None = None  # the companion's flight outcome; None for the echo
    companion_log: Path | None = None

    def as_dict(self) -> dict[str, Any]:
        """n, p50_us, p99_us, max_us, misses (and the companion's outcome)."""
        s = self.latency
        d: dict[str, Any] = {
            "n": s.count,
            "p50_us": s.p50_us,
            "p99_us": s.p99_us,
            "max_us": s.max_us,
            "misses": s.deadline_misses,
        }
        if self.outcome is not None:
            d["outcome"] = self.outcome
        return d


def busy_loop(stop_at: float) -> None:
    """One busy process: spin until ``stop_at`` (time.monotonic())."""
    x = 0
    while time.monotonic() < stop_at:
        x += 1


def start_cpu_load(n: int, seconds: float) -> list[multiprocessing.Process]:
    """``n`` busy processes for at most ``seconds`` (they end by themselves)."""
    stop_at = time.monotonic() + seconds
    procs = [multiprocessing.Process(target=busy_loop, args=(stop_at,), daemon=True) for _ in range(n)]
    for p in procs:
        p.start()
    return procs


@dataclass(frozen=True, slots=True)
class SitlAnswers:
    """From a SITL log: the HIGHRES_IMU samples sent (stamps µs, send walls ns) and, for each answered one
    (its index ``pos`` among them), the wall (ns) at which the SITL read the first setpoint stamped with
    it."""

    t_imu: np.ndarray
    w_imu: np.ndarray
    pos: np.ndarray
    w_answer: np.ndarray

    @classmethod
    def load(cls, sitl_log: Path) -> SitlAnswers | None:
        """None when the log has no samples or no setpoints."""
        d = load_topics(sitl_log, {IMU: ["time_usec", WALL], SETPOINT: ["time_usec", WALL]}).topics
        imu, sp = d.get(IMU, {}), d.get(SETPOINT, {})
        if "time_usec" not in imu or "time_usec" not in sp:
            return None
        t_imu, w_imu = imu["time_usec"].astype(np.int64), imu[WALL].astype(np.int64)
        stamps, first = np.unique(sp["time_usec"].astype(np.int64), return_index=True)
        pos = np.searchsorted(t_imu, stamps)
        ok = (pos < len(t_imu)) & (t_imu[np.minimum(pos, len(t_imu) - 1)] == stamps)
        return cls(t_imu, w_imu, pos[ok], sp[WALL].astype(np.int64)[first][ok])


def answer_counts(
    sitl_log: Path | SitlAnswers | None, rate_hz: float, companion_log: Path | None = None
) -> dict[str, int]:
    """answered / conflated / stale samples over the answered window of the SITL's log (a path, or its
    :class:`SitlAnswers`; module docstring).

    With ``companion_log``, two more counts of the stale answers, on both logs' walls (this machine's clock):
    ``stale_read``, read by the companion after the two newer samples had left the SITL (a queue it did not
    drain), and ``stale_answered``, whose answer left the companion after they had left (read in time, but
    two more came while it computed; its receipt plus its own latency, or the SITL's read if earlier). The
    rest of ``stale`` was answered in time and read late by the SITL (busy stepping, or descheduled)."""
    out = {"answered": 0, "conflated": 0, "stale": 0}
    if companion_log is not None:
        out |= {"stale_read": 0, "stale_answered": 0}
    a = SitlAnswers.load(sitl_log) if isinstance(sitl_log, Path) else sitl_log
    if a is None or a.pos.size == 0:
        return out
    window = slice(int(a.pos[0]), int(a.pos[-1]) + 1)  # (pos ascending: the stamps are sorted)
    n_sent = window.stop - window.start
    has_two = a.pos + 2 < window.stop
    two_newer_sent = a.w_imu[np.minimum(a.pos + 2, len(a.t_imu) - 1)]
    stale = has_two & (two_newer_sent < a.w_answer)
    out |= {"answered": int(a.pos.size), "conflated": n_sent - int(a.pos.size), "stale": int(stale.sum())}
    if companion_log is not None:
        read, sent = _companion_walls(companion_log)
        s_read = s_answered = 0
        for t, newer, at_sitl in zip(
            a.t_imu[a.pos[stale]].tolist(),
            two_newer_sent[stale].tolist(),
            a.w_answer[stale].tolist(),
            strict=True,
        ):
            s_read += t in read and read[t] > newer
            s_answered += t in sent and min(sent[t], at_sitl) > newer
        out |= {"stale_read": s_read, "stale_answered": s_answered}
    return out


def vehicle_round_trip(a: SitlAnswers | None) -> dict[str, float]:
    """p50, p99 and max (µs) over the answered samples of the time from the SITL's send of a HIGHRES_IMU to
    its read of the first setpoint stamped with it, both on the SITL's wall clock: what the vehicle waits,
    the queue in the responder's socket and its scheduling included, which the responder's own clock (from
    its receipt to its ``sendto``) leaves out. ``a``: :meth:`SitlAnswers.load` of the SITL's log."""
    if a is None or a.pos.size == 0:
        return {"n": 0, "p50_us": math.nan, "p99_us": math.nan, "max_us": math.nan}
    rt = (a.w_answer - a.w_imu[a.pos]) / 1e3
    p50, p99 = np.percentile(rt, [50, 99])
    return {"n": int(rt.size), "p50_us": float(p50), "p99_us": float(p99), "max_us": float(rt.max())}


def _companion_walls(companion_log: Path) -> tuple[dict[int, int], dict[int, int]]:
    """From the companion's log: the wall (ns) at which it read each HIGHRES_IMU stamp (µs, its first
    receipt), and at which the answer of each stepped one left (that receipt plus the step's latency)."""
    rx_topic = T.mavlink_topic("in", "HIGHRES_IMU")
    c = load_topics(companion_log, {rx_topic: ["time_usec", WALL], CONTROLLER: ["t_ns", "latency_us"]}).topics
    rx, ctl = c.get(rx_topic, {}), c.get(CONTROLLER, {})
    if "time_usec" not in rx:
        return {}, {}
    read: dict[int, int] = {}
    for t, w in zip(
        rx["time_usec"].astype(np.int64).tolist(), rx[WALL].astype(np.int64).tolist(), strict=True
    ):
        read.setdefault(t, w)
    sent: dict[int, int] = {}
    if "t_ns" in ctl:
        for t_ns, lat_us in zip(
            ctl["t_ns"].astype(np.int64).tolist(), ctl["latency_us"].tolist(), strict=True
        ):
            t = t_ns // 1000
            if t in read:
                sent[t] = read[t] + int(lat_us * 1000)
    return read, sent


def echo_run(
    rate_hz: float,
    duration_s: float,
    out: Path,
    sitl_args: Sequence[str] = (),
    sitl_cpus: frozenset[int] | None = None,
    late_us: float = 0.0,
) -> LoopRun:
    """The bare pymavlink echo against a real-time SITL with the companion's streams and the SITL's log.

    ``sitl_args``: extra SITL options (e.g. ``--physics-hz``), as for the companion's run; ``sitl_cpus``: the
    CPUs the SITL may run on (None: any); ``late_us``: spin this long after the receipt before answering (an
    echo as late as a responder that computes).
    """
    log = out / f"echo-{rate_hz:g}-{late_us:g}.mcap"
    late_ns = round(late_us * 1000)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl_plant",
            "--udp",
            str(port),
            "--log",
            str(log),
            *sitl_args,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    if sitl_cpus is not None:
        os.sched_setaffinity(proc.pid, sitl_cpus)
    mav = mavlink.MAVLink(None, 1, 191)
    parser = mavlink.MAVLink(None, 1, 191)
    lat: list[int] = []
    try:
        sock.settimeout(20.0)
        _, peer = sock.recvfrom(65535)  # first datagram: the SITL's address
        # the companion's streams: HIGHRES_IMU and ATTITUDE at the loop rate, position and rotors at 50 Hz
        for msg_id, hz in ((105, rate_hz), (30, rate_hz), (32, 50.0), (11030, 50.0)):
            req = mav.command_long_encode(1, 1, 511, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
            sock.sendto(req.pack(mav), peer)
            mav.seq = (mav.seq + 1) % 256
        sock.settimeout(1.0)
        zero = (0.0,) * 8
        end = time.monotonic() + duration_s
        started = False
        while time.monotonic() < end or not started:
            data, _ = sock.recvfrom(65535)
            t0 = time.monotonic_ns()
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "HIGHRES_IMU":
                    if not started:
                        started, end = True, time.monotonic() + duration_s
                    while time.monotonic_ns() - t0 < late_ns:
                        pass
                    sp = mav.set_actuator_control_target_encode(m.time_usec, 0, 1, 1, zero)
                    sock.sendto(sp.pack(mav), peer)
                    mav.seq = (mav.seq + 1) % 256
                    lat.append(time.monotonic_ns() - t0)
    finally:
        sock.close()
        stop_process(proc)
    return LoopRun(rate_hz, latency_stats(lat, round(1e9 / rate_hz)), log)


def companion_run(
    rate_hz: float,
    duration_s: float,
    out: Path,
    sitl_args: Sequence[str] = (),
    spin_wait_us: float = 0.0,
    log_writer: str = "auto",
    sitl_cpus: frozenset[int] | None = None,
) -> LoopRun:
    """The companion's hover flight (``duration_s`` simulated) against a real-time SITL at ``rate_hz``;
    ``spin_wait_us``, ``log_writer``: the companion's settings of those names; ``sitl_cpus``: as for
    :func:`echo_run`."""
    plan = make_plan(scenario="hover", duration_s=duration_s, loop_rate_hz=rate_hz)
    # the receipt → send path itself: no setpoint held for release_delay_us
    cfg = replace(plan.config, spin_wait_us=spin_wait_us, log_writer=log_writer, release_delay_us=0.0)
    plan = replace(plan, config=cfg)
    opts = SimOptions(
        out,
        lockstep=False,
        max_wall_s=60.0 + duration_s,
        sitl_args=tuple(sitl_args),
        sitl_cpus=sitl_cpus,
    )
    res = run_sim(plan, opts)
    return LoopRun(
        rate_hz, res.companion.latency, res.sitl_log, res.companion.outcome.value, res.companion_log
    )


IMU = T.mavlink_topic("out", "HIGHRES_IMU")
SETPOINT = T.mavlink_topic("in", "SET_ACTUATOR_CONTROL_TARGET")
CONTROLLER = T.CONTROLLER
WALL = "_wall_ns"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rates", type=float, nargs="+", default=[250.0, 500.0, 1000.0], help="loop rates, Hz")
    p.add_argument("--duration-s", type=float, default=5.0, help="measured time per run, s (5)")
    p.add_argument("--out", help="keep the companion/SITL logs here (default: a temporary folder)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--rounds",
        type=int,
        default=1,
        metavar="N",
        help="measure every rate N times, alternating (1); with N > 1 also the median and range of the ratio "
        "per rate: one run's p99 is one draw of this machine's scheduling",
    )
    p.add_argument(
        "--rt-priority",
        type=int,
        metavar="N",
        help="SCHED_FIFO priority for both runs (root)",
    )
    p.add_argument("--cpu-load", type=int, default=0, metavar="N", help="N busy processes during the runs")
    p.add_argument("--spin-wait-us", type=float, default=0.0, help="the companion's spin_wait_us (0: sleep)")
    p.add_argument(
        "--log-writer", choices=("auto", "inline", "process"), default="auto", help="companion log_writer"
    )
    p.add_argument(
        "--pin",
        action="store_true",
        help="the SITL on the last CPU, the echo and the companion on the others (a vehicle's autopilot "
        "has a processor of its own; --cpu-load's processes run on every CPU)",
    )
    p.add_argument(
        "--echo-late-us",
        type=float,
        default=0.0,
        metavar="D",
        help="also run the echo answering D µs after each receipt (e.g. the companion's p50): what a "
        "responder that late pays on this machine, beside the bare echo the goal is measured against",
    )
    args = p.parse_args()
    if args.rt_priority is not None:
        set_realtime_priority(args.rt_priority)
    sitl_cpus = None
    if args.pin:
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) < 2:
            p.error("--pin needs at least 2 CPUs")
        sitl_cpus = frozenset(cpus[-1:])
    rows = []
    load_procs = start_cpu_load(args.cpu_load, args.rounds * len(args.rates) * (2 * args.duration_s + 90.0))
    if sitl_cpus is not None:
        os.sched_setaffinity(0, set(os.sched_getaffinity(0)) - sitl_cpus)  # (after the busy processes start)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        for rate in [r for _ in range(args.rounds) for r in args.rates]:
            bare = echo_run(rate, args.duration_s, out, sitl_cpus=sitl_cpus)
            echo = {**bare.as_dict(), "round_trip": vehicle_round_trip(SitlAnswers.load(bare.sitl_log))}
            late = None
            if args.echo_late_us > 0:
                late = echo_run(
                    rate, args.duration_s, out, sitl_cpus=sitl_cpus, late_us=args.echo_late_us
                ).as_dict()
            run = companion_run(
                rate,
                args.duration_s,
                out,
                spin_wait_us=args.spin_wait_us,
                log_writer=args.log_writer,
                sitl_cpus=sitl_cpus,
            )
            answers = SitlAnswers.load(run.sitl_log)
            comp = {**run.as_dict(), **answer_counts(answers, rate, run.companion_log)}
            comp["round_trip"] = vehicle_round_trip(answers)
            ratio = comp["p99_us"] / echo["p99_us"]
            rt_ratio = comp["round_trip"]["p99_us"] / echo["round_trip"]["p99_us"]
            row: dict[str, Any] = {
                "rate_hz": rate,
                "echo": echo,
                "companion": comp,
                "p99_ratio": ratio,
                "round_trip_p99_ratio": rt_ratio,
            }
            if late is not None:
                row["late_echo"] = late
                row["p99_ratio_late_echo"] = comp["p99_us"] / late["p99_us"]
            rows.append(row)
    for lp in load_procs:
        lp.terminate()
        lp.join(5)
    load = os.getloadavg()[0]
    prio = f"SCHED_FIFO {args.rt_priority}" if args.rt_priority is not None else "normal scheduling"
    prio += f", {args.cpu_load} busy processes" if args.cpu_load else ""
    prio += f", companion spin_wait_us = {args.spin_wait_us:g}" if args.spin_wait_us else ""
    prio += f", log_writer = {args.log_writer}"
    prio += f", SITL on CPU {min(sitl_cpus)}, the rest on the others" if sitl_cpus else ""
    prio += f", late echo +{args.echo_late_us:g} µs" if args.echo_late_us > 0 else ""
    summary = ratio_summary(rows)
    if args.json:
        print(json.dumps({"rows": rows, "load_average": load, "scheduling": prio, "summary": summary}))
        return 0
    print(f"real-time SITL, {args.duration_s:g} s per run, {prio}, load {load:.1f} on {os.cpu_count()} CPUs")
    print(f"{'rate':>6}  {'who':<9} {'n':>6} {'p50 µs':>8} {'p99 µs':>8} {'max µs':>8} {'misses':>6}")
    for r in rows:
        for who in ("echo", "late_echo", "companion"):
            if who not in r:
                continue
            x = r[who]
            name = f"echo+{args.echo_late_us:g}" if who == "late_echo" else who
            print(
                f"{r['rate_hz']:>6.0f}  {name:<9} {x['n']:>6} {x['p50_us']:>8.0f} {x['p99_us']:>8.0f} "
                f"{x['max_us']:>8.0f} {x['misses']:>6}"
            )
        ok = "meets" if r["p99_ratio"] <= 1.3 else "misses"
        print(f"{'':>6}  p99 companion / echo = {r['p99_ratio']:.2f} ({ok} the 1.3× goal)")
        ce, cc = r["echo"]["round_trip"], r["companion"]["round_trip"]
        print(
            f"{'':>6}  at the vehicle (sample sent → setpoint read): echo p50 {ce['p50_us']:.0f} p99 "
            f"{ce['p99_us']:.0f} µs, companion p50 {cc['p50_us']:.0f} p99 {cc['p99_us']:.0f} µs: "
            f"p99 ratio {r['round_trip_p99_ratio']:.2f}"
        )
        if "late_echo" in r:
            print(f"{'':>6}  p99 companion / echo+{args.echo_late_us:g} = {r['p99_ratio_late_echo']:.2f}")
        c = r["companion"]
        print(
            f"{'':>6}  samples: {c['answered']} answered, {c['conflated']} conflated, {c['stale']} stale "
            f"(after two newer had left the SITL: {c['stale_read']} read, {c['stale_answered']} answered)"
        )
    if args.rounds > 1:
        for rate_hz, x in summary.items():
            print(
                f"{rate_hz:>6}  over {x['rounds']} rounds: p99 companion / echo median {x['median']:.2f} "
                f"({x['min']:.2f} … {x['max']:.2f}), {x['within_goal']} of {x['rounds']} within 1.3×; "
                f"stale {x['stale']} (read late by the companion {x['stale_read']}); at the vehicle: median "
                f"{x['round_trip_median']:.2f} ({x['round_trip_min']:.2f} … {x['round_trip_max']:.2f})"
            )
    return 0


def ratio_summary(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per rate (key: the rate in Hz as text): rounds, the p99 ratio's median, min, max, how many rounds
    were within 1.3×, and the stale answers summed over the rounds (all, and read late by the companion)."""
    out: dict[str, dict[str, Any]] = {}
    for rate in dict.fromkeys(r["rate_hz"] for r in rows):
        mine = [r for r in rows if r["rate_hz"] == rate]
        ratios = [r["p99_ratio"] for r in mine]
        at_vehicle = [r["round_trip_p99_ratio"] for r in mine]
        out[f"{rate:g}"] = {
            "rounds": len(mine),
            "median": float(np.median(ratios)),
            "min": min(ratios),
            "max": max(ratios),
            "within_goal": sum(x <= 1.3 for x in ratios),
            "round_trip_median": float(np.median(at_vehicle)),
            "round_trip_min": min(at_vehicle),
            "round_trip_max": max(at_vehicle),
            "stale": sum(r["companion"]["stale"] for r in mine),
            "stale_read": sum(r["companion"]["stale_read"] for r in mine),
        }
    return out


if __name__ == "__main__":
    raise SystemExit(main())
