"""Sweep speed: one in-process flight against the same flight in UDP lockstep, and sweep throughput.

    .venv/bin/python bench/sweep_speed.py [--controller tracked] [--duration-s 12] [--samples 3]
        [--throughput N] [--profile] [--floor [CONTROLLER ...]]

1. Flight speed: the default spec's samples 0..samples-1 flown by ``--controller`` on vib_w500 with a
   ``--duration-s`` scenario (take-off, settle, landing: ≈ 4.5 s more simulated time), in process
   (``--mode inprocess``) and over UDP lockstep (``--mode udp``: SITL subprocess + companion), one after
   the other in this run. Simulated s per wall s and per CPU s (the SITL child's CPU included), and how far
   apart the two flights' metrics are (line at ϖ in dB, RMS tilt in %).
2. ``--profile``: where an in-process flight's CPU goes, by part (cProfile, own time; numpy, builtins and
   stdlib charged to the part that called them).
   ``--floor``: the parts alone, without any link or flight logic, per controller period (the same plan and
   SITL config as the flight, hovering): the physics (physics_hz / loop rate steps), the IMU and attitude
   sensor models, the controller's ``step`` on those samples, the mixer; their sum bounds how fast any
   in-process flight of these objects can run in this interpreter (the ceiling, × real time per CPU).
3. ``--throughput N``: N in-process flights of the default spec through ``run_sweep`` on a LocalCluster of
   1 and of 2 workers: flights per hour (wall, cluster start-up included).
"""

from __future__ import annotations

import argparse
import cProfile
import math
import pstats
import resource
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from asd_mav.control.types import AttitudeSample
from asd_mav.sweep.flight import FlightTask, Mode, flight_key, fly_task, plan_for, sitl_config_for
from asd_mav.sweep.inprocess import fly_inprocess
from asd_mav.sweep.run import SweepOptions, run_sweep
from asd_mav.sweep.sample import draw_sample
from asd_mav.sweep.spec import DEFAULT_SPEC, load_spec
from sitl_plant.dynamics.mixer import Mixer
from sitl_plant.session import Simulation, hover_initial

#: where a profiled function's file lies → the part it belongs to (first match wins); library code (numpy,
#: builtins, stdlib) is charged to the project code that called it
PARTS = (
    ("sitl_plant/dynamics", "SITL physics"),
    ("sitl_plant/sensors", "SITL sensors"),
    ("sitl_plant/autopilot", "SITL autopilot"),
    ("sitl_plant/link", "SITL lockstep runner"),
    ("sitl_plant/", "SITL session"),
    ("asd_mav/control/tracked.py", "controller: tracked (step, retune)"),
    ("asd_mav/design", "controller: design math (tracked's retune)"),
    ("asd_mav/control/px4pid.py", "controller: px4pid"),
    ("asd_mav/control", "controller: asd / types"),
    ("asd_mav/companion", "companion app, hold, records"),
    ("asd_mav/link", "companion link session, decoding, checks"),
    ("asd_mav/mcaplog", "logging (formatting MAVLink for a log that drops it)"),
    ("/mcap/", "logging (MCAP)"),
    ("asd_mav/sweep", "in-memory link, in-memory records"),
    ("pymavlink", "pymavlink message objects"),
)
OTHER = "library code with no project caller"


def cpu_s() -> float:
    self_ = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return self_.ru_utime + self_.ru_stime + kids.ru_utime + kids.ru_stime


def flight_speed(controller: str, duration_s: float, samples: int) -> None:
    spec = load_spec(DEFAULT_SPEC)
    rows: dict[Mode, list[dict[str, object]]] = {Mode.INPROCESS: [], Mode.UDP: []}
    speed: dict[Mode, list[tuple[float, float]]] = {Mode.INPROCESS: [], Mode.UDP: []}
    for i in range(samples):
        s = draw_sample(spec, i)
        for mode in (Mode.INPROCESS, Mode.UDP):
            key = flight_key("vib_w500", controller, i)
            task = FlightTask(key, controller, "vib_w500", duration_s, i, s.seed, s.values, mode)
            w0, c0 = time.perf_counter(), cpu_s()
            row = fly_task(task)
            wall, cpu = time.perf_counter() - w0, cpu_s() - c0
            sim = float(row["sim_time_s"])
            rows[mode].append(row)
            speed[mode].append((sim / wall, sim / cpu))
            print(f"  sample {i} {mode.value:9s} {row['outcome']:9s} {sim:5.1f} s simulated: "
                  f"{sim / wall:6.1f}x wall, {sim / cpu:6.1f}x CPU")  # fmt: skip
    for mode, sp in speed.items():
        w = [a for a, _ in sp]
        c = [b for _, b in sp]
        print(f"{mode.value:9s}: median {statistics.median(w):.1f}x wall ({min(w):.1f}–{max(w):.1f}), "
              f"{statistics.median(c):.1f}x CPU ({min(c):.1f}–{max(c):.1f})")  # fmt: skip
    ratio = [a[0] / b[0] for a, b in zip(speed[Mode.INPROCESS], speed[Mode.UDP], strict=True)]
    print(f"in process / UDP lockstep (wall): median {statistics.median(ratio):.1f}x")
    for a, b in zip(rows[Mode.INPROCESS], rows[Mode.UDP], strict=True):
        la, lb = float(a["vib_late_rad_s"]), float(b["vib_late_rad_s"])  # type: ignore[arg-type]
        ta, tb = float(a["rms_tilt_error_deg"]), float(b["rms_tilt_error_deg"])  # type: ignore[arg-type]
        print(f"  {a['key']}: line {20 * math.log10(la / lb):+.2e} dB, RMS tilt {100 * (ta / tb - 1):+.2e} % "
              "(in process vs UDP)")  # fmt: skip


def profile(controller: str, duration_s: float) -> None:
    spec = load_spec(DEFAULT_SPEC)
    s = draw_sample(spec, 0)
    plan = plan_for(controller, "vib_w500", duration_s)
    cfg = sitl_config_for(plan, s.as_dict(), controller)
    tmp = Path(tempfile.mkdtemp())
    try:
        fly_inprocess(plan, cfg, s.seed, tmp / "warm")
        pr = cProfile.Profile()
        pr.enable()
        fly_inprocess(plan, cfg, s.seed, tmp / "run")
        pr.disable()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    stats = pstats.Stats(pr).stats  # type: ignore[attr-defined]
    by: dict[str, float] = {}

    def charge(func: tuple[str, int, str], amount: float, depth: int) -> None:
        part = next((label for key, label in PARTS if key in func[0]), None)
        callers = stats[func][4] if func in stats else {}
        from_callers = sum(v[2] for v in callers.values())
        if part is None and depth > 0 and from_callers > 0:
            for c, v in callers.items():  # library time: to the callers, by the time spent for each
                charge(c, amount * v[2] / from_callers, depth - 1)
            return
        by[part or OTHER] = by.get(part or OTHER, 0.0) + amount

    total = 0.0
    for func, (_cc, _nc, tt, _ct, _callers) in stats.items():
        total += tt
        charge(func, tt, 6)
    print(f"in-process {controller} flight, own CPU time by part (cProfile; {total:.2f} s profiled):")
    for part, t in sorted(by.items(), key=lambda kv: -kv[1]):
        print(f"  {part:52s} {100 * t / total:5.1f} %")


def _per_period_us(fn: Callable[[int], object], periods: int) -> float:
    """CPU µs per call of ``fn(k)``, k = 0 .. periods - 1."""
    c0 = time.process_time()
    for k in range(periods):
        fn(k)
    return (time.process_time() - c0) / periods * 1e6


def floor_of(controller: str, duration_s: float, periods: int = 6000) -> dict[str, float]:
    """CPU µs per controller period of each part alone (see the module docstring)."""
    spec = load_spec(DEFAULT_SPEC)
    s = draw_sample(spec, 0)
    plan = plan_for(controller, "vib_w500", duration_s)
    cfg = sitl_config_for(plan, s.as_dict(), controller)
    sim = Simulation(cfg, s.seed, initial=hover_initial(cfg))
    plant, imu_model, att_model = sim.plant, sim.sensors.imu, sim.sensors.attitude
    w = cfg.airframe.hover_rotor_speed_rad_s
    plant.set_rotor_commands(w, w, w, w)
    period_s = 1.0 / plan.config.loop_rate_hz
    n_phys = round(cfg.sim.physics_hz * period_s)
    ctrl = plan.build_controller()
    mixer = Mixer(cfg.airframe)
    thrust_n = cfg.airframe.mass_kg * cfg.airframe.gravity_m_s2
    samples: list[AttitudeSample] = []

    def sense(k: int) -> None:
        imu, att = imu_model.sample(plant), att_model.sample(plant)
        samples.append(AttitudeSample(k * period_s, period_s, att.euler_rad, imu.gyro_rad_s, w))

    return {
        "physics": _per_period_us(lambda _k: plant.step_n(n_phys), periods),
        "sensors": _per_period_us(sense, periods),
        "controller": _per_period_us(lambda k: ctrl.step(samples[k]), periods),
        "mixer": _per_period_us(lambda _k: mixer.mix(thrust_n, 0.01, -0.01, 0.0), periods),
        "period": period_s * 1e6,
    }


def floor(controllers: list[str], duration_s: float) -> None:
    for controller in controllers:
        t = floor_of(controller, duration_s)
        period = t.pop("period")
        total = sum(t.values())
        parts = ", ".join(f"{k} {v:.1f}" for k, v in t.items())
        print(f"floor {controller:8s} µs per {period / 1e3:g} ms period: {parts}; sum {total:.1f} "
              f"→ ceiling {period / total:.1f}x real time per CPU")  # fmt: skip


def throughput(n: int) -> None:
    spec = load_spec(DEFAULT_SPEC)
    per = len(spec.controllers) * len(spec.scenarios)
    samples = max(1, math.ceil(n / per))
    for workers in (1, 2):
        out = Path(tempfile.mkdtemp())
        try:
            run = run_sweep(spec, SweepOptions(out_dir=out, samples=samples, workers=workers, progress=False))
        finally:
            shutil.rmtree(out, ignore_errors=True)
        print(f"{workers} worker(s): {run.flown} flights ({run.failed} not completed) in {run.wall_s:.0f} s: "
              f"{run.flights_per_hour:.0f} flights/h")  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--controller", default="tracked")
    p.add_argument("--duration-s", type=float, default=12.0)
    p.add_argument("--samples", type=int, default=3)
    p.add_argument("--throughput", type=int, default=0, metavar="N")
    p.add_argument("--profile", action="store_true")
    p.add_argument("--floor", nargs="*", metavar="CONTROLLER", help="the parts alone (pi tracked px4pid)")
    a = p.parse_args()
    print(f"load average {Path('/proc/loadavg').read_text().split()[0]}")
    if a.samples:
        flight_speed(a.controller, a.duration_s, a.samples)
    if a.profile:
        profile(a.controller, a.duration_s)
    if a.floor is not None:
        floor(a.floor or ["pi", "tracked", "px4pid"], a.duration_s)
    if a.throughput:
        throughput(a.throughput)
    print(f"load average {Path('/proc/loadavg').read_text().split()[0]}")


if __name__ == "__main__":
    main()
