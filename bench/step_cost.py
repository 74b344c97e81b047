"""Per-call CPU cost of one controller step and of the sequence's references, in a real flight.

    .venv/bin/python bench/step_cost.py [--controllers pi tracked px4pid] [--scenario vib_w500]
        [--duration-s 12] [--sample 0]

Each controller flies the default spec's sample in process (``fly_inprocess``); every ``step()`` and
``adapt()`` of its controller and every ``FlightSequence.references()`` call is timed where the companion
makes it (``time.perf_counter_ns`` around the call: the samples, the rotor-speed telemetry, the retunes and
the cache state are the flight's own). Printed: calls, p50, p99, max and mean µs per call. ``step`` and the
references are the parts of the companion's receipt → setpoint path that the control code owns (the clock
judge, the link's encoding and the loop are the companion's); ``adapt`` runs after the setpoint is out.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from asd_mav.companion.sequence import FlightSequence
from asd_mav.control.types import AttitudeCommand, AttitudeController, AttitudeSample
from asd_mav.sweep.flight import plan_for, sitl_config_for
from asd_mav.sweep.inprocess import fly_inprocess
from asd_mav.sweep.sample import draw_sample
from asd_mav.sweep.spec import DEFAULT_SPEC, load_spec


class TimedController:
    """A controller whose every ``step`` and ``adapt`` is timed (ns per call: ``times_ns``, ``adapt_ns``)."""

    def __init__(self, inner: AttitudeController) -> None:
        self._inner = inner
        self.times_ns: list[int] = []
        self.adapt_ns: list[int] = []  # after the send: off the receipt → setpoint path

    def step(self, sample: AttitudeSample) -> AttitudeCommand:
        t0 = time.perf_counter_ns()
        out = self._inner.step(sample)
        self.times_ns.append(time.perf_counter_ns() - t0)
        return out

    def adapt(self) -> None:
        t0 = time.perf_counter_ns()
        self._inner.adapt()
        self.adapt_ns.append(time.perf_counter_ns() - t0)

    def reset(self) -> None:
        self._inner.reset()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


def timed_references(times_ns: list[int]) -> Callable[..., Any]:
    """``FlightSequence.references`` with each call's duration appended to ``times_ns``."""
    plain = FlightSequence.references

    def references(self: FlightSequence, *args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter_ns()
        out = plain(self, *args, **kwargs)
        times_ns.append(time.perf_counter_ns() - t0)
        return out

    return references


def summary(times_ns: list[int]) -> str:
    us = sorted(t / 1000.0 for t in times_ns)
    n = len(us)
    p50, p99 = us[n // 2], us[min(n - 1, int(0.99 * n))]
    mean = statistics.fmean(us)
    return f"{n:6d} calls  p50 {p50:7.1f}  p99 {p99:7.1f}  max {us[-1]:8.1f}  mean {mean:7.1f} µs"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--controllers", nargs="+", default=["pi", "tracked", "px4pid"])
    p.add_argument("--scenario", default="vib_w500")
    p.add_argument("--duration-s", type=float, default=12.0)
    p.add_argument("--sample", type=int, default=0)
    a = p.parse_args()
    spec = load_spec(DEFAULT_SPEC)
    s = draw_sample(spec, a.sample)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    plain = FlightSequence.references
    for name in a.controllers:
        plan = plan_for(name, a.scenario, a.duration_s)
        cfg = sitl_config_for(plan, s.as_dict(), name)
        ctrl = TimedController(plan.build_controller())
        refs: list[int] = []
        tmp = Path(tempfile.mkdtemp())
        FlightSequence.references = timed_references(refs)  # type: ignore[method-assign]
        try:
            c0 = time.process_time()
            r = fly_inprocess(plan, cfg, s.seed, tmp, controller=ctrl)
            cpu = time.process_time() - c0
        finally:
            FlightSequence.references = plain  # type: ignore[method-assign]
            shutil.rmtree(tmp, ignore_errors=True)
        print(f"{name:8s} {a.scenario} sample {a.sample}: {r.companion.outcome.value}, {r.sim_time_s:.1f} s "
              f"simulated in {cpu:.2f} CPU s ({r.sim_time_s / cpu:.1f}x real time per CPU)")  # fmt: skip
        print(f"  controller step    {summary(ctrl.times_ns)}")
        print(f"  controller adapt   {summary(ctrl.adapt_ns)}  (after the send)")
        print(f"  sequence.references {summary(refs)}")
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
