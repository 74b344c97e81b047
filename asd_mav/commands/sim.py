"""``asd-mav sim``: fly the companion against the bundled SITL in lockstep and print a short summary."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from asd_mav.analysis import analyze_session
from asd_mav.analysis.session import amplitude_text
from asd_mav.commands.fly import add_companion_options, plan_from_args
from asd_mav.companion.setup import StopOnSignal, set_realtime_priority
from asd_mav.companion.sim import SimOptions, SimResult, run_sim


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_companion_options(p)
    p.add_argument("--payload-kg", type=float, help="SITL payload mass, kg (overrides the scenario)")
    p.add_argument("--seed", type=int, default=0, help="SITL noise seed (0)")
    p.add_argument("--out", metavar="DIR", default="logs", help="folder for both logs (logs/)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def summarize(res: SimResult) -> dict[str, Any]:
    """The summary: outcome, RMS attitude error, vibration at the rotor frequency, loop latency, logs."""
    comp = analyze_session(res.companion_log)
    sitl = analyze_session(res.sitl_log)
    r = res.companion
    vib = sitl.to_dict()["vibration_amplitude"]  # ("≤ floor" where no line is resolved)
    return {
        "outcome": r.outcome.value,
        "text": r.text,
        "sim_time_s": r.sim_time_s,
        "wall_s": res.wall_s,
        "steps": r.steps,
        "rms_attitude_error_deg": comp.rms_attitude_error_deg,
        "rotor_freq_hz": sitl.rotor_freq_hz,
        "vibration_amplitude": vib,
        "vibration_source": sitl.vibration_source,
        "latency_us": {"p50": r.latency.p50_us, "p99": r.latency.p99_us, "max": r.latency.max_us},
        "deadline_misses": r.latency.deadline_misses,
        "rejected_inputs": sum(r.rejected.values()),
        "late_samples": r.late_samples,
        "companion_log": str(res.companion_log),
        "sitl_log": str(res.sitl_log),
        "sitl_returncode": res.sitl_returncode,
        "signing": None
        if res.signing_fingerprint is None
        else {"key_fingerprint": res.signing_fingerprint, "companion": res.signing_counts},
    }


def _num(v: Any) -> Any:
    return None if isinstance(v, float) and not math.isfinite(v) else v


def run(args: argparse.Namespace) -> int:
    plan = plan_from_args(args)

    if args.rt_priority is not None:
        set_realtime_priority(args.rt_priority)  # the SITL child inherits it

    def notify(kind: str, text: str) -> None:
        if not args.json and kind in ("error", "warning", "autopilot"):
            print(f"asd-mav sim: {kind}: {text}", file=sys.stderr, flush=True)

    if not args.json:
        print(
            f"asd-mav sim: {plan.controller_kind}/{plan.output.value}, scenario {plan.scenario.name!r} "
            f"({plan.scenario.duration_s:g} s), SITL in lockstep, seed {args.seed}"
            + (", MAVLink 2 signing" if args.signing_key else ""),
            file=sys.stderr,
            flush=True,
        )
    opts = SimOptions(
        Path(args.out),
        seed=args.seed,
        payload_kg=args.payload_kg,
        signing_key=Path(args.signing_key) if args.signing_key else None,
    )
    with StopOnSignal() as stop:  # SIGINT/SIGTERM: land and disarm, then stop the SITL
        res = run_sim(plan, opts, notify=notify, on_companion=stop.attach)
    s = summarize(res)
    if args.json:
        print(json.dumps({k: _num(v) for k, v in s.items()}, default=str, allow_nan=False))
    else:
        rms, lat, vib = s["rms_attitude_error_deg"], s["latency_us"], s["vibration_amplitude"]
        f_hz = s["rotor_freq_hz"]
        print(f"outcome        {s['outcome']}: {s['text']}")
        print(
            f"flight         {s['sim_time_s']:.1f} s simulated in {s['wall_s']:.1f} s wall, "
            f"{s['steps']} steps"
        )
        print("RMS att. error " + ", ".join(f"{k} {v:.3f}°" for k, v in rms.items()))
        if f_hz:
            print(
                f"vibration      at {f_hz:.1f} Hz (rotor, {s['vibration_source']}): roll rate "
                f"{amplitude_text(vib.get('roll_rate_deg_s'), '°/s')}, pitch rate "
                f"{amplitude_text(vib.get('pitch_rate_deg_s'), '°/s')}"
            )
        print(
            f"loop latency   p50 {lat['p50']:.0f} µs, p99 {lat['p99']:.0f} µs, max {lat['max']:.0f} µs; "
            f"{s['deadline_misses']} deadline misses"
        )
        if s["signing"] is not None:
            c = s["signing"]["companion"]
            print(
                f"signing        key {s['signing']['key_fingerprint']}: companion accepted {c['accepted']} "
                f"signed frames, rejected {c['rejected']}, signed {c['signed_out']}"
            )
        print(f"logs           {s['companion_log']}\n               {s['sitl_log']}")
    if res.sitl_returncode != 0:
        print(f"asd-mav sim: the SITL ended with status {res.sitl_returncode}", file=sys.stderr)
        if res.sitl_stderr:
            print(res.sitl_stderr[-1500:], file=sys.stderr)
    return res.companion.exit_code if res.sitl_returncode == 0 else 1
