"""``asd-mav analyze LOG.mcap [--compare OTHER.mcap] [--out DIR] [--json] [--rotor-freq-hz F]``."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from asd_mav.analysis.session import AXES, BELOW_FLOOR, SessionReport, analyze, load_session
from asd_mav.errors import ConfigError
from asd_mav.mcaplog import topics as T


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, help="MCAP session log (companion or SITL)")
    parser.add_argument(
        "--compare", type=Path, help="reference log: adds attenuation_db (positive: LOG quieter)"
    )
    parser.add_argument("--out", type=Path, help="directory for PNG plots (timeseries, spectrum, latency)")
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON instead of a table")
    parser.add_argument(
        "--rotor-freq-hz", type=float, help="rotor frequency (Hz); default: from rotor telemetry in the log"
    )
    parser.add_argument(
        "--settle-s",
        type=float,
        default=2.0,
        help="seconds after start excluded from the RMS error (default 2)",
    )


def run(args: argparse.Namespace) -> int:
    if args.rotor_freq_hz is not None and not (math.isfinite(args.rotor_freq_hz) and args.rotor_freq_hz > 0):
        raise ConfigError("--rotor-freq-hz", f"must be a positive number of Hz, got {args.rotor_freq_hz}")
    progress = not args.json
    data = load_session(args.log, progress=progress)
    other = load_session(args.compare, progress=progress) if args.compare is not None else None
    report = analyze(data, rotor_freq_hz=args.rotor_freq_hz, settle_s=args.settle_s, compare=other)
    for d in (data, other):
        if d is not None and d.log.problem:
            print(f"asd-mav analyze: warning: {d.log.problem}", file=sys.stderr)
        for note in d.notes if d is not None else ():
            print(f"asd-mav analyze: warning: {d.path if d else ''}: {note}", file=sys.stderr)
    plots: list[Path] = []
    if args.out is not None:
        from asd_mav.analysis.plots import plot_session

        plots = plot_session(data, report, args.out, compare=other)
    if args.json:
        out = report.to_dict()
        out["plots"] = [str(p) for p in plots]
        print(json.dumps(out, indent=2))
    else:
        print(format_report(report))
        for p in plots:
            print(f"plot: {p}")
    return 0


def _f(v: Any, fmt: str = ".3g") -> str:
    return format(v, fmt) if isinstance(v, int | float) and math.isfinite(v) else "-"


def _amp(v: Any) -> str:
    """An amplitude; 0.0 means no line resolved above the noise floor."""
    return BELOW_FLOOR if isinstance(v, float) and v == 0.0 else _f(v)


def format_report(r: SessionReport) -> str:
    """The terminal table of a report: the outcome first."""
    o = r.outcome
    if o:
        head = f"outcome: {o.get('kind', '?')}: {o.get('text', '')}"
        head += f"  (exit code {o.get('exit_code', '?')}, phase {o.get('phase', '?')}"
        head += f", at {_f(o.get('sim_time_s'), '.2f')} s)" if o.get("sim_time_s") is not None else ")"
    else:
        head = "outcome: not recorded (the process was killed or the log is cut before its end)"
    lines = [head]
    lines.append(f"{r.path}  ({r.kind} log, {r.duration_s:.1f} s, {sum(r.message_counts.values())} messages)")
    if r.problem:
        lines.append(f"  note: {r.problem}")
    src = f" [{r.rotor_freq_source}]" if r.rotor_freq_hz else ""
    lines.append(f"  rotor frequency        {_f(r.rotor_freq_hz, '.2f')} Hz{src}")
    lines.append(f"  {'':22} {'roll':>10} {'pitch':>10} {'yaw':>10}")

    def row(name: str, vals: dict[str, Any], suffix: str = "", fmt: Any = _f) -> None:
        lines.append(f"  {name:<22} " + " ".join(f"{fmt(vals.get(a + suffix)):>10}" for a in AXES))

    if r.vibration_source:
        row(f"vib. angle deg ({r.vibration_source[:4]})", r.vibration_amplitude, "_deg", _amp)
        row(f"vib. rate deg/s ({r.vibration_source[:4]})", r.vibration_amplitude, "_rate_deg_s", _amp)
    if r.attenuation_db and r.compare_path:
        lines.append(f"  attenuation vs {r.compare_path} (reference; positive: this log vibrates less)")
        row("  angle dB", r.attenuation_db)
        row("  rate dB", r.attenuation_db, "_rate")
    if r.rms_attitude_error_deg:
        if r.rms_reference.startswith(T.CONTROLLER):
            row("RMS att. error deg", r.rms_attitude_error_deg)
        else:
            row("RMS tilt vs level deg", r.rms_attitude_error_deg)
            lines.append(f"    ({r.rms_reference})")
    if r.control_effort:
        unit = r.extra.get("control_effort_unit") or "u units"
        row(f"effort ∫|u̇|dt {unit}"[:22], r.control_effort)
        lines.append(f"    (of /controller {r.extra.get('control_effort_source')}, in {unit})")
    origin = "scenario start" if r.scenario_start_s is not None else "boot"
    for s in r.steps:
        lines.append(
            f"  step {s.axis:<5} t={s.t_s:7.2f} s (since {origin})  {s.size_deg:+.1f} deg  "
            f"settle {_f(s.settling_time_s)} s  overshoot {_f(s.overshoot_pct, '.1f')} %"
        )
    lat, dt = r.latency_us, r.loop_dt_ms
    if lat.get("n"):
        lines.append(
            f"  latency µs             p50 {_f(lat['p50'])}  p99 {_f(lat['p99'])}  max {_f(lat['max'])}"
            f"   deadline misses {r.deadline_misses}"
        )
    if dt.get("n"):
        lines.append(
            f"  loop dt ms             mean {_f(dt['mean'])}  std {_f(dt['std'])}  p99 {_f(dt['p99'])}"
            f"  max {_f(dt['max'])}"
        )
    ld = r.loop_delay
    if ld.get("n"):
        lines.append(
            f"  loop delay ms          p50 {_f(ld['p50_ms'])}  p99 {_f(ld['p99_ms'])}  max {_f(ld['max_ms'])}"
            f"  later than one period ({_f(ld['period_ms'])} ms) "
            f"{_f(100.0 * float(ld['late_share']), '.1f')} %"
            f"  (sample → applied, /sitl/applied, {ld['n']} setpoints)"
        )
    lines.append(f"  rejected inputs        {r.rejected_inputs} (left out of the analysis)")
    for reason, n in sorted(r.rejected_by_reason.items()):
        lines.append(f"    {reason}: {n}")
    if r.event_counts:
        lines.append(
            "  events                 " + ", ".join(f"{k}: {n}" for k, n in sorted(r.event_counts.items()))
        )
    return "\n".join(lines)
