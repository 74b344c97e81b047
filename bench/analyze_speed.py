"""Benchmark: logging cost per message in a control loop, and `asd-mav analyze` on a synthetic 1 h, 1 kHz log.

    .venv/bin/python bench/analyze_speed.py                    # 1 h at 1 kHz (writes ~750 MiB, ~10 min)
    .venv/bin/python bench/analyze_speed.py --duration-s 60    # quick check
    .venv/bin/python bench/analyze_speed.py --log /tmp/x.mcap --reuse   # time analyze on an existing log

1. Logging cost: the companion's per-step logging (HIGHRES_IMU and ATTITUDE in, /controller, the setpoint out)
   through the real SessionLog and log_mavlink on real pymavlink messages, timed per call (µs). Timed chunk
   flushes (zstd) fall inside, so p99/max show them.
2. Writes a synthetic companion log with the declared topics at --rate-hz for --duration-s (vibration at the
   rotor frequency, reference steps, ESC telemetry at 50 Hz) through SessionLog.write_encoded (pre-encoded
   JSON, same channels, schemas, chunking and flushing as write(); only the per-message json.dumps is skipped
   to keep the setup short).
3. Runs ``asd-mav analyze LOG --json`` in a child process: wall time and peak RSS (the largest of the process
   and its decoding workers). Goal: < 60 s and < 2 GB.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from asd_mav.mav import mavlink
from asd_mav.mcaplog import SessionLog
from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.mavlink import log_mavlink
from asd_mav.timebase import ManualClock


def logging_cost(n_steps: int = 20_000) -> dict[str, dict[str, float]]:
    """µs per logged message for each kind the companion logs every control step (system clock)."""
    rng = np.random.default_rng(0)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    times: dict[str, list[int]] = {
        "HIGHRES_IMU in": [],
        "ATTITUDE in": [],
        T.CONTROLLER: [],
        "setpoint out": [],
    }
    with (
        tempfile.TemporaryDirectory() as d,
        SessionLog(Path(d) / "cost.mcap", metadata={"bench": True}) as log,
    ):
        clock = time.perf_counter_ns
        for k in range(n_steps):
            t_us = 1_000_000 + 2000 * k
            r = rng.standard_normal(12).tolist()
            imu = mavlink.MAVLink_highres_imu_message(
                t_us, r[0], r[1], r[2] - 9.8, r[3], r[4], r[5], 0.0, 0.0, 0.0, 1013.0, 0.0, 0.0, 20.0, 0x3F, 0
            )
            att = mavlink.MAVLink_attitude_message(t_us // 1000, r[6], r[7], r[8], r[3], r[4], r[5])
            imu.pack(mav)
            att.pack(mav)
            ctrl = {
                "t_ns": t_us * 1000, "dt_s": 0.002, "mode": "offboard",
                "angle_error_rad": r[6:9], "rate_rad_s": r[3:6], "y": r[0:3], "d_l": r[9:12], "u": r[0:3],
                "u_sat": r[0:3], "saturated": [False, False, False], "omega0_rad_s": 500.0,
                "rotor_speed_rad_s": 500.0, "torque_cmd_nm": r[0:3], "thrust_norm": 0.343,
                "latency_us": 150.0, "deadline_miss": False,
            }  # fmt: skip
            sp = mavlink.MAVLink_set_actuator_control_target_message(
                t_us, 0, 1, 1, [*r[0:3], 0.343, 0, 0, 0, 0]
            )
            sp.pack(mav)
            t0 = clock()
            log_mavlink(log, "in", imu)
            t1 = clock()
            log_mavlink(log, "in", att)
            t2 = clock()
            log.write(T.CONTROLLER, ctrl, publish_time_ns=t_us * 1000)
            t3 = clock()
            log_mavlink(log, "out", sp)
            t4 = clock()
            for name, dt in zip(times, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
                times[name].append(dt)
    out = {}
    total = np.sum([np.asarray(v) for v in times.values()], axis=0) / 1000.0
    for name, v in [*times.items(), ("per control step (4 messages)", None)]:
        a = total if v is None else np.asarray(v) / 1000.0
        out[name] = {
            "mean_us": float(a.mean()),
            "p50_us": float(np.percentile(a, 50)),
            "p99_us": float(np.percentile(a, 99)),
            "max_us": float(a.max()),
        }
    return out


def write_log(path: Path, duration_s: float, rate_hz: float, seed: int = 1) -> tuple[float, int]:
    """Write the synthetic companion log; returns (seconds taken, messages written)."""
    rng = np.random.default_rng(seed)
    clock = ManualClock()
    dt_ns = round(1e9 / rate_hz)
    n = round(duration_s * rate_hz)
    w = 500.0  # rotor speed rad/s
    rpm = round(w * 60 / (2 * math.pi))
    esc_every = max(1, round(rate_hz / 50))
    block = 10_000
    t_start = time.perf_counter()
    meta = {"bench": "analyze_speed", "duration_s": duration_s, "rate_hz": rate_hz, "seed": seed}
    with SessionLog(path, metadata=meta, clock=clock) as log:
        esc = mavlink.MAVLink_esc_telemetry_1_to_4_message(
            [20] * 4, [1600] * 4, [300] * 4, [0] * 4, [rpm] * 4, [0] * 4
        )
        esc.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1))
        samples: dict[str, dict[str, object]] = {
            T.IN_ATTITUDE: {"time_boot_ms": 0, "roll": 0.0, "pitch": 0.0, "yaw": 0.0,
                                     "rollspeed": 0.0, "pitchspeed": 0.0, "yawspeed": 0.0,
                                     "_src_system": 1, "_src_component": 1},
            T.IN_HIGHRES_IMU: {"time_usec": 0, "xacc": 0.0, "yacc": 0.0, "zacc": 0.0, "xgyro": 0.0,
                                        "ygyro": 0.0, "zgyro": 0.0, "_src_system": 1, "_src_component": 1},
            T.CONTROLLER: {"t_ns": 0, "dt_s": 0.0, "mode": "offboard", "angle_error_rad": [0.0] * 3,
                            "rate_rad_s": [0.0] * 3, "u": [0.0] * 3, "torque_cmd_nm": [0.0] * 3,
                            "saturated": [False] * 3, "omega0_rad_s": 0.0, "thrust_norm": 0.0,
                            "latency_us": 0.0, "deadline_miss": False},
            T.mavlink_topic("out", "SET_ACTUATOR_CONTROL_TARGET"): {
                "time_usec": 0, "group_mlx": 0, "target_system": 1, "target_component": 1,
                "controls": [0.0] * 8,
            },
        }  # fmt: skip
        log.event("mode", "OFFBOARD", publish_time_ns=0, mode="OFFBOARD")
        count = 1
        for b0 in range(0, n, block):
            k = np.arange(b0, min(n, b0 + block))
            t = k * dt_ns * 1e-9
            ref = np.where((t % 20.0) >= 10.0, 0.1, 0.0)  # a roll step every 10 s
            y = ref - 0.1 * np.exp(-(t % 10.0) / 0.2) * np.where((t % 20.0) >= 10.0, 1, -1) * (t >= 10.0)
            roll = y + 0.002 * np.sin(w * t) + 1e-5 * rng.standard_normal(len(k))
            pitch = 0.001 * np.sin(w * t + 1.0) + 1e-5 * rng.standard_normal(len(k))
            p = 0.002 * w * np.cos(w * t)
            q = 0.001 * w * np.cos(w * t + 1.0)
            u = 0.05 * (ref - roll)
            lat = 150.0 * (1 + 0.2 * rng.standard_normal(len(k))).clip(0.2)
            cols = (k, roll, pitch, p, q, roll - ref, u, lat)
            rows = zip(*(c.tolist() for c in cols), strict=True)
            for kk, r_, p_, pr, qr, er, uu, la in rows:
                t_ns = kk * dt_ns
                t_us = t_ns // 1000
                clock.advance_ns(dt_ns)
                log.write_encoded(
                    T.IN_HIGHRES_IMU,
                    f'{{"time_usec":{t_us},"xacc":0.0,"yacc":0.0,"zacc":-9.80665,"xgyro":{pr!r},"ygyro":{qr!r},'
                    f'"zgyro":0.0,"_src_system":1,"_src_component":1}}'.encode(),
                    sample=samples[T.IN_HIGHRES_IMU],
                    publish_time_ns=t_us * 1000,
                )
                log.write_encoded(
                    T.IN_ATTITUDE,
                    f'{{"time_boot_ms":{t_us // 1000},"roll":{r_!r},"pitch":{p_!r},"yaw":0.0,'
                    f'"rollspeed":{pr!r},"pitchspeed":{qr!r},"yawspeed":0.0,"_src_system":1,'
                    f'"_src_component":1}}'.encode(),
                    sample=samples[T.IN_ATTITUDE],
                    publish_time_ns=(t_us // 1000) * 1_000_000,
                )
                log.write_encoded(
                    T.CONTROLLER,
                    f'{{"t_ns":{t_ns},"dt_s":{dt_ns * 1e-9!r},"mode":"offboard",'
                    f'"angle_error_rad":[{er!r},{p_!r},0.0],'
                    f'"rate_rad_s":[{pr!r},{qr!r},0.0],"u":[{uu!r},0.0,0.0],"torque_cmd_nm":[{uu!r},0.0,0.0],'
                    f'"saturated":[false,false,false],"omega0_rad_s":500.0,"thrust_norm":0.343,'
                    f'"latency_us":{la!r},"deadline_miss":false}}'.encode(),
                    sample=samples[T.CONTROLLER],
                    publish_time_ns=t_ns,
                )
                log.write_encoded(
                    T.mavlink_topic("out", "SET_ACTUATOR_CONTROL_TARGET"),
                    f'{{"time_usec":{t_us},"group_mlx":0,"target_system":1,"target_component":1,'
                    f'"controls":[{uu!r},0.0,0.0,0.343,0.0,0.0,0.0,0.0]}}'.encode(),
                    sample=samples[T.mavlink_topic("out", "SET_ACTUATOR_CONTROL_TARGET")],
                    publish_time_ns=t_us * 1000,
                )
                count += 4
                if kk % esc_every == 0:
                    log_mavlink(log, "in", esc)
                    count += 1
            if b0 % (block * 36) == 0:
                print(f"  writing: {t[-1]:7.0f} s of {duration_s:.0f} s", file=sys.stderr, flush=True)
    return time.perf_counter() - t_start, count


def time_analyze(path: Path) -> tuple[float, float, float, dict[str, object]]:
    """(wall s, CPU s, peak RSS MiB, report dict) of ``asd-mav analyze PATH --json`` in a child process.

    CPU s (user + sys of the child and its decoding workers) tells what the wall time would be on an idle
    machine with enough cores: the wall time on a shared machine is mostly waiting."""
    usage0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    before = usage0.ru_maxrss
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "asd_mav.cli", "analyze", str(path), "--json"],
        capture_output=True,
        text=True,
        check=False,
    )
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"analyze failed ({proc.returncode}): {proc.stderr.strip()}")
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (usage.ru_utime - usage0.ru_utime) + (usage.ru_stime - usage0.ru_stime)
    peak_kib = max(before, usage.ru_maxrss)
    return wall, cpu, peak_kib / 1024.0, json.loads(proc.stdout)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration-s", type=float, default=3600.0)
    ap.add_argument("--rate-hz", type=float, default=1000.0)
    ap.add_argument("--log", type=Path, default=Path(tempfile.gettempdir()) / "asd_mav_bench.mcap")
    ap.add_argument("--reuse", action="store_true", help="analyse --log as it is (do not write it)")
    ap.add_argument("--keep", action="store_true", help="keep the written log")
    ap.add_argument("--cost-steps", type=int, default=20_000)
    args = ap.parse_args()

    print("1. logging cost per message (SessionLog, system clock, inside a simulated control loop)")
    for name, s in logging_cost(args.cost_steps).items():
        print(
            f"   {name:<30} mean {s['mean_us']:6.1f} µs  p50 {s['p50_us']:6.1f}  p99 {s['p99_us']:7.1f}  "
            f"max {s['max_us']:8.1f}"
        )
    if not args.reuse:
        print(f"2. writing {args.duration_s:.0f} s at {args.rate_hz:.0f} Hz to {args.log}")
        secs, count = write_log(args.log, args.duration_s, args.rate_hz)
        print(f"   {count} messages, {args.log.stat().st_size / 2**20:.0f} MiB in {secs:.0f} s")
    print(f"3. asd-mav analyze {args.log} --json")
    wall, cpu, rss_mib, rep = time_analyze(args.log)
    lat = rep["latency_us"]
    vib = rep["vibration_amplitude"]
    assert isinstance(lat, dict) and isinstance(vib, dict)
    print(
        f"   wall {wall:.1f} s (goal < 60 s: {'ok' if wall < 60 else 'MISSED'}), "
        f"CPU {cpu:.1f} s (all processes)"
    )
    print(f"   peak RSS {rss_mib:.0f} MiB (goal < 2048 MiB: {'ok' if rss_mib < 2048 else 'MISSED'})")
    print(
        f"   rotor {rep['rotor_freq_hz']:.2f} Hz, roll vibration {vib.get('roll_deg', float('nan')):.4f} deg "
        f"(written: {math.degrees(0.002):.4f}), latency p50 {lat['p50']:.0f} µs, "
        f"duration {rep['duration_s']:.0f} s"
    )
    if not args.keep and not args.reuse:
        args.log.unlink()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
