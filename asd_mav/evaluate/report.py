"""The evaluation's markdown table, goal checks and plots, from a list of :class:`RunMetrics`."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from asd_mav.evaluate.grid import DESIGN_RAD_S, SWEEP_RAD_S
from asd_mav.evaluate.metrics import Envelope, RunMetrics

ORDER = ("pi", "bandpass", "tracked", "tracked_single", "tracked_d1", "tracked_d1_matched", "px4pid")
#: controllers that are evaluated but not meant to fly: the paper's band-pass (it grows) and the wrong-delay
#: diagnosis variant
NOT_TO_FLY = ("bandpass", "tracked_d1")


def db(a: float, ref: float) -> float:
    """20 log10(a / ref); NaN when either is not a positive number."""
    if not (a > 0 and ref > 0):
        return float("nan")
    return 20.0 * math.log10(a / ref)


def index(results: Sequence[RunMetrics]) -> dict[tuple[str, str], RunMetrics]:
    return {(r.scenario, r.controller): r for r in results}


def rel_db(results: Sequence[RunMetrics], r: RunMetrics, which: str = "late") -> float:
    """A run's true body roll-rate line at ϖ relative to pi on the same scenario (dB)."""
    ref = index(results).get((r.scenario, "pi"))
    if ref is None:
        return float("nan")
    attr = "vib_late_rad_s" if which == "late" else "vib_early_rad_s"
    return db(getattr(r, attr), getattr(ref, attr))


def _f(v: float, fmt: str) -> str:
    return "—" if not math.isfinite(v) else format(v, fmt)


def _sorted(results: Sequence[RunMetrics]) -> list[RunMetrics]:
    def key(r: RunMetrics) -> tuple[int, str, int]:
        group = 0 if r.has_lift_line else 1
        o = ORDER.index(r.controller) if r.controller in ORDER else len(ORDER)
        return (group, r.scenario, o)

    return sorted(results, key=key)


def markdown_table(results: Sequence[RunMetrics]) -> str:
    """One row per flight (units in the header)."""
    head = (
        "| scenario | controller | s | ϖ (rad/s) | ϖ2−ϖ4 | vib early (mrad/s) | vib late (mrad/s) | "
        "floor | early vs pi (dB) | late vs pi (dB) | growth (1/s) | RMS tilt err (°) | max tilt (°) | "
        "τ RMS (N·m) | effort (N·m/s) | sat % | stable |"
    )
    rows = [head, "|" + " --- |" * 17]
    for r in _sorted(results):
        vib = r.has_lift_line
        rows.append(
            "| "
            + " | ".join(
                [
                    r.scenario,
                    r.controller,
                    f"{r.duration_s:.0f}",
                    _f(r.omega_rad_s, ".1f"),
                    _f(r.roll_rotor_split_rad_s, ".2f"),
                    _f(r.vib_early_rad_s * 1e3, ".3f") if vib else "—",
                    _f(r.vib_late_rad_s * 1e3, ".3f") if vib else "—",
                    _f(r.vib_floor_rad_s * 1e3, ".3f") if vib else "—",
                    _f(rel_db(results, r, "early"), "+.1f") if vib else "—",
                    _f(rel_db(results, r, "late"), "+.1f") if vib else "—",
                    _f(r.growth_1_s, "+.3f") if vib else "—",
                    _f(r.rms_tilt_error_deg, ".3f"),
                    _f(r.max_tilt_deg, ".2f"),
                    _f(r.torque_rms_nm, ".4f"),
                    _f(r.effort_nm_s, ".3f"),
                    _f(100 * r.saturation_share, ".1f"),
                    ("yes" if r.stable else "**no**")
                    + ("" if r.problem is None else f" ({r.problem.strip()})"),
                ]
            )
            + " |"
        )
    return "\n".join(rows)


@dataclass(frozen=True, slots=True)
class Goal:
    """One goal of issue 6: what, the measured figure, the target and whether it is met."""

    text: str
    measured: str
    met: bool | None  # None: not measured in this run


def goals(results: Sequence[RunMetrics]) -> list[Goal]:
    """The issue's goals checked against the results that are present."""
    idx = index(results)
    out: list[Goal] = []
    design = f"vib_w{DESIGN_RAD_S}"

    flying = [r for r in results if r.controller not in NOT_TO_FLY]
    if flying:
        bad = [f"{r.scenario}/{r.controller}" for r in flying if not r.stable]
        longest = max(r.duration_s for r in flying)
        out.append(
            Goal(
                f"every controller that is to fly is stable (longest flight {longest:.0f} s)",
                "unstable: " + ", ".join(bad) if bad else f"all {len(flying)} flights stable",
                not bad,
            )
        )
    for kind in ("tracked", "tracked_single"):
        r = idx.get((design, kind))
        if r is not None:
            d = rel_db(results, r)
            fl = (
                db(r.vib_floor_rad_s, idx[(design, "pi")].vib_late_rad_s)
                if (design, "pi") in idx
                else math.nan
            )
            out.append(
                Goal(
                    f"{kind} ≥ 30 dB below pi at ϖ = {DESIGN_RAD_S} in steady state "
                    f"({r.duration_s:.0f} s flight, late half)",
                    f"{_f(d, '+.1f')} dB (floor {_f(fl, '+.1f')} dB)",
                    d <= -30.0 if math.isfinite(d) else None,
                )
            )
    bp = idx.get((design, "bandpass"))
    if bp is not None:
        first = math.nan
        pi = idx.get((design, "pi"))
        if pi is not None and bp.envelope.amp_rad_s and pi.envelope.amp_rad_s:
            first = db(bp.envelope.amp_rad_s[0], pi.envelope.amp_rad_s[0])
        block = 2 * bp.envelope.t_s[0] if bp.envelope.t_s else math.nan
        out.append(
            Goal(
                f"paper's band-pass vs pi at ϖ = {DESIGN_RAD_S} ({bp.duration_s:.0f} s flight): first "
                f"{block:.0f} s block / early half / late half",
                f"{_f(first, '+.1f')} / {_f(rel_db(results, bp, 'early'), '+.1f')} / "
                f"{_f(rel_db(results, bp, 'late'), '+.1f')} dB, growth {_f(bp.growth_1_s, '+.3f')} /s, "
                f"saturated {100 * bp.saturation_share:.0f} %, stable: {'yes' if bp.stable else 'no'}",
                None,
            )
        )
    for kind in ("tracked", "tracked_single"):
        vals = []
        for w in SWEEP_RAD_S:
            r = idx.get((f"vib_w{w}", kind))
            if r is not None:
                vals.append((f"{w}", rel_db(results, r)))
        r = idx.get(("vib_w500_payload", kind))
        if r is not None:
            vals.append(("payload", rel_db(results, r)))
        if len(vals) > 1:
            worst = max((v for _, v in vals if math.isfinite(v)), default=math.nan)
            out.append(
                Goal(
                    f"{kind} ≥ 20 dB below pi at every ϖ and with the payload",
                    ", ".join(f"{n}: {_f(v, '+.1f')}" for n, v in vals) + f" (worst {_f(worst, '+.1f')} dB)",
                    worst <= -20.0 if math.isfinite(worst) else None,
                )
            )
    for nominal, loaded in (("qball_step", "qball_step_payload"), ("vib_w500", "vib_w500_payload")):
        for kind in ORDER:
            a, b = idx.get((nominal, kind)), idx.get((loaded, kind))
            if a is None or b is None:
                continue
            ratio = b.rms_tilt_error_deg / a.rms_tilt_error_deg
            out.append(
                Goal(
                    f"payload RMS attitude error within 1.2× nominal ({kind}, {nominal})",
                    f"{b.rms_tilt_error_deg:.3f}° / {a.rms_tilt_error_deg:.3f}° = {ratio:.2f}×",
                    ratio <= 1.2 if math.isfinite(ratio) else None,
                )
            )
    px = idx.get((design, "px4pid"))
    for kind in ("tracked", "tracked_single"):
        tr = idx.get((design, kind))
        if px is None or tr is None:
            continue
        d = db(tr.vib_late_rad_s, px.vib_late_rad_s)
        ok = d <= -10.0 and tr.rms_tilt_error_deg <= px.rms_tilt_error_deg
        out.append(
            Goal(
                f"{kind} ≥ 10 dB below px4pid at ϖ = {DESIGN_RAD_S}, no worse RMS attitude error",
                f"{_f(d, '+.1f')} dB; RMS {tr.rms_tilt_error_deg:.3f}° vs {px.rms_tilt_error_deg:.3f}°",
                ok if math.isfinite(d) else None,
            )
        )
    return out


def goals_markdown(gs: Sequence[Goal]) -> str:
    rows = ["| goal | measured | met |", "| --- | --- | --- |"]
    for g in gs:
        mark = "—" if g.met is None else ("yes" if g.met else "**no**")
        rows.append(f"| {g.text} | {g.measured} | {mark} |")
    return "\n".join(rows)


def to_json(results: Sequence[RunMetrics]) -> list[dict[str, Any]]:
    out = []
    for r in results:
        d = dataclasses.asdict(r)
        d["stable"] = r.stable
        out.append(d)
    return out


def from_json(rows: Sequence[dict[str, Any]]) -> list[RunMetrics]:
    """Results back from :func:`to_json` (for re-rendering without flying)."""
    out = []
    names = {f.name for f in dataclasses.fields(RunMetrics)}
    for row in rows:
        d = {k: v for k, v in row.items() if k in names}
        env = d.pop("envelope", {"t_s": (), "amp_rad_s": ()})
        d["window_s"] = tuple(d["window_s"])
        d = {k: (math.nan if v is None and k != "problem" else v) for k, v in d.items()}
        out.append(RunMetrics(**d, envelope=Envelope(tuple(env["t_s"]), tuple(env["amp_rad_s"]))))
    return out


def write_json(results: Sequence[RunMetrics], path: Path) -> None:
    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v

    path.write_text(json.dumps(clean(to_json(results)), indent=1))


def plots(results: Sequence[RunMetrics], out: Path) -> list[Path]:
    """PNGs: dB vs pi over the rotor-speed sweep, the ϖ-line envelope at the design speed, payload RMS."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    idx = index(results)
    written: list[Path] = []

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    styles = {"bandpass": "s-", "tracked": "o-", "tracked_single": "^-", "tracked_d1": "v:",
              "tracked_d1_matched": "d--", "px4pid": "x-"}  # fmt: skip
    for kind, style in styles.items():
        pts = [
            (w, rel_db(results, idx[(f"vib_w{w}", kind)])) for w in SWEEP_RAD_S if (f"vib_w{w}", kind) in idx
        ]
        if pts:
            ax.plot(*zip(*pts, strict=True), style, label=kind)
    fl = [
        (w, db(idx[(f"vib_w{w}", "tracked")].vib_floor_rad_s, idx[(f"vib_w{w}", "pi")].vib_late_rad_s))
        for w in SWEEP_RAD_S
        if (f"vib_w{w}", "tracked") in idx and (f"vib_w{w}", "pi") in idx
    ]
    if fl:
        ax.plot(*zip(*fl, strict=True), ":", color="grey", label="floor (tracked, ±3 % of ϖ)")
    ax.axhline(-20, color="k", lw=0.6, ls="--")
    ax.set_xlabel("hover rotor speed ϖ (rad/s)")
    ax.set_ylabel("true roll-rate line at ϖ vs pi (dB)")
    ax.set_title("SITL, t_p = 0.01 s, band-pass fixed at 500 rad/s (late half)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    p = out / "eval_sweep.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    written.append(p)

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for kind in ORDER:
        r = idx.get((f"vib_w{DESIGN_RAD_S}", kind))
        if r is not None and r.envelope.t_s:
            ax.semilogy(r.envelope.t_s, np.asarray(r.envelope.amp_rad_s) * 1e3, label=kind)
    ax.set_xlabel("scenario time after the settle window (s)")
    ax.set_ylabel("true roll rate at ϖ (mrad/s, peak)")
    ax.set_title(f"SITL, ϖ = {DESIGN_RAD_S} rad/s: ϖ-line envelope (lock-in on the roll rotors' angles)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    p = out / "eval_envelope.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    written.append(p)

    kinds = [k for k in ORDER if ("qball_step", k) in idx and ("qball_step_payload", k) in idx]
    if kinds:
        fig, ax = plt.subplots(figsize=(6.4, 3.2))
        x = np.arange(len(kinds))
        ax.bar(x - 0.2, [idx[("qball_step", k)].rms_tilt_error_deg for k in kinds], 0.4, label="nominal")
        ax.bar(
            x + 0.2,
            [idx[("qball_step_payload", k)].rms_tilt_error_deg for k in kinds],
            0.4,
            label="+0.145 kg",
        )
        ax.set_xticks(x, kinds)
        ax.set_ylabel("RMS tilt error (°)")
        ax.set_title("SITL Qball-X4, roll steps 0 → 10° → 0")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, axis="y")
        fig.tight_layout()
        p = out / "eval_payload.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(p)
    return written


#: rotor speeds of the report's pole table, rad/s
POLE_SPEEDS_RAD_S = (350.0, 500.0, 650.0)


def write_report(results: Sequence[RunMetrics], out: Path, *, command: str = "", poles: bool = True) -> Path:
    """``out/evaluation.md`` (goals, table of flights, sampled-loop poles), ``out/results.json``, the PNGs."""
    out.mkdir(parents=True, exist_ok=True)
    write_json(results, out / "results.json")
    pngs = plots(results, out)
    lines = ["# asd-mav evaluate", ""]
    if command:
        lines += [f"`{command}`", ""]
    lines += [
        "## Goals",
        "",
        goals_markdown(goals(results)),
        "",
        "## All flights",
        "",
        markdown_table(results),
        "",
    ]
    if poles:
        from asd_mav.evaluate.poles import POLES_NOTE, pole_rows, poles_markdown

        lines += [
            "## Sampled-loop poles of the flown controllers",
            "",
            POLES_NOTE,
            "",
            poles_markdown(pole_rows(POLE_SPEEDS_RAD_S)),
            "",
        ]
    lines += [f"![{p.stem}]({p.name})" for p in pngs]
    md = out / "evaluation.md"
    md.write_text("\n".join(lines) + "\n")
    return md
