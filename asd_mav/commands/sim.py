"""``asd-mav sim``: fly the companion against the bundled SITL in lockstep and print a short summary.

Exit status as ``asd-mav`` (0 flown, 1 a fault or a hard landing, 2 bad options, 3 flown but the log is
incomplete); 1 also when the SITL itself failed.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from asd_mav.analysis import analyze_session
from asd_mav.analysis.session import amplitude_text
from asd_mav.commands.fly import EXIT_LOG_INCOMPLETE, add_companion_options, plan_from_args
from asd_mav.companion.setup import Console, StopOnSignal, set_realtime_priority
from asd_mav.companion.sim import SimOptions, SimResult, check_link_jitter, run_sim
from asd_mav.errors import AsdMavError


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_companion_options(p)
    p.add_argument("--payload-kg", type=float, help="SITL payload mass, kg (overrides the scenario)")
    p.add_argument(
        "--link-jitter-s",
        type=float,
        default=0.0,
        help="a jittery link in the SITL: each setpoint takes effect a further U1 + U2 later, each uniform "
        "in [0, this] s, from the seed (0.0027: p99 5 ms; default 0)",
    )
    p.add_argument("--seed", type=int, default=0, help="SITL noise seed (0)")
    p.add_argument("--out", metavar="DIR", default="logs", help="folder for both logs (logs/)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument(
        "--max-wall-s",
        type=float,
        help="land after this much wall time (default: 10 wall s per simulated s of the flight, ≥ 120 s)",
    )


def summarize(res: SimResult, design: str = "") -> dict[str, Any]:
    """The summary: outcome, design, RMS attitude error, vibration at the rotor frequency, latency, logs."""
    comp = analyze_session(res.companion_log)
    r = res.companion
    try:
        sitl = analyze_session(res.sitl_log)
    except AsdMavError:  # the SITL failed before it wrote a log (its own error is reported)
        sitl = None
    # ("≤ floor" where no line is resolved)
    vib = sitl.to_dict()["vibration_amplitude"] if sitl is not None else {}
    td = r.touchdown
    return {
        "outcome": r.outcome.value,
        "text": r.text,
        "design": design,
        "touchdown": None
        if td is None
        else {
            "vertical_speed_m_s": td.vertical_speed_m_s,
            "lateral_speed_m_s": td.lateral_speed_m_s,
            "tilt_deg": td.tilt_deg,
            "hard": td.hard,
        },
        "sim_time_s": r.sim_time_s,
        "wall_s": res.wall_s,
        "steps": r.steps,
        "rms_attitude_error_deg": comp.rms_attitude_error_deg,
        "rotor_freq_hz": sitl.rotor_freq_hz if sitl is not None else None,
        "vibration_amplitude": vib,
        "vibration_source": sitl.vibration_source if sitl is not None else None,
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
    check_link_jitter(args.link_jitter_s)
    console = Console("asd-mav sim")

    if args.rt_priority is not None:
        set_realtime_priority(args.rt_priority)  # the SITL child inherits it

    def notify(kind: str, text: str) -> None:
        if not args.json and kind in ("error", "warning", "autopilot"):
            console.say(f"{kind}: {text}")

    def out(line: str) -> None:
        console.say(line, stream="stdout")

    design = plan.controller_path.name
    if not args.json:
        console.say(
            f"{plan.controller_kind}/{plan.output.value}, design {design}, scenario {plan.scenario.name!r} "
            f"({plan.scenario.duration_s:g} s), SITL in lockstep, seed {args.seed}"
            + (f", link jitter {args.link_jitter_s * 1e3:g} ms a leg" if args.link_jitter_s else "")
            + (", MAVLink 2 signing" if args.signing_key else "")
        )
    opts = SimOptions(
        Path(args.out),
        seed=args.seed,
        payload_kg=args.payload_kg,
        link_jitter_s=args.link_jitter_s,
        max_wall_s=args.max_wall_s,
        signing_key=Path(args.signing_key) if args.signing_key else None,
    )
    with StopOnSignal() as stop:  # SIGINT/SIGTERM/SIGHUP: land and disarm, then stop the SITL
        res = run_sim(plan, opts, notify=notify, on_companion=stop.attach)
    s = summarize(res, design)
    if args.json:
        out(json.dumps({k: _num(v) for k, v in s.items()}, default=str, allow_nan=False))
    else:
        rms, lat, vib = s["rms_attitude_error_deg"], s["latency_us"], s["vibration_amplitude"]
        f_hz = s["rotor_freq_hz"]
        out(f"outcome        {s['outcome']}: {s['text']}")
        out(f"design         {design} ({plan.controller_kind}, {plan.output.value})")
        out(
            f"flight         {s['sim_time_s']:.1f} s simulated in {s['wall_s']:.1f} s wall, "
            f"{s['steps']} steps"
        )
        if s["steps"]:
            out("RMS att. error " + ", ".join(f"{k} {v:.3f}°" for k, v in rms.items()))
        if f_hz and s["steps"]:
            out(
                f"vibration      at {f_hz:.1f} Hz (rotor, {s['vibration_source']}): roll rate "
                f"{amplitude_text(vib.get('roll_rate_deg_s'), '°/s')}, pitch rate "
                f"{amplitude_text(vib.get('pitch_rate_deg_s'), '°/s')}"
            )
        if res.companion.latency.count:
            out(
                f"loop latency   p50 {lat['p50']:.0f} µs, p99 {lat['p99']:.0f} µs, max {lat['max']:.0f} µs; "
                f"{s['deadline_misses']} deadline misses"
            )
        else:
            out("loop latency   no samples answered")
        if s["signing"] is not None:
            c = s["signing"]["companion"]
            out(
                f"signing        key {s['signing']['key_fingerprint']}: companion accepted {c['accepted']} "
                f"signed frames, rejected {c['rejected']}, signed {c['signed_out']}"
            )
        out(f"logs           {s['companion_log']}\n               {s['sitl_log']}")
    if res.sitl_returncode != 0:
        console.say(f"the SITL ended with status {res.sitl_returncode}")
        if res.sitl_stderr:
            console.say(res.sitl_stderr[-1500:].rstrip())
    if res.sitl_returncode != 0:
        return 1
    code = res.companion.exit_code
    return EXIT_LOG_INCOMPLETE if code == 0 and res.log_error is not None else code
