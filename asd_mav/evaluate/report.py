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
from asd_mav.evaluate.metrics import Envelope, LineFit, RunMetrics
from asd_mav.evaluate.seeds import SeedFigure, by_seed, db, line_vs, median_range, seed_figure

ORDER = ("pi", "bandpass", "tracked", "tracked_single", "tracked_d1", "tracked_d1_matched", "px4pid")
#: controllers that are evaluated but not meant to fly: the paper's band-pass (it grows) and the wrong-delay
#: diagnosis variant
NOT_TO_FLY = ("bandpass", "tracked_d1")


def index(results: Sequence[RunMetrics]) -> dict[tuple[str, str], RunMetrics]:
    """(scenario, controller) → the flight of the lowest seed (one flight per pair)."""
    out: dict[tuple[str, str], RunMetrics] = {}
    for r in sorted(results, key=lambda r: -r.seed):
        out[(r.scenario, r.controller)] = r
    return out


def rel_db(results: Sequence[RunMetrics], r: RunMetrics, which: str = "late") -> float:
    """A run's true body roll-rate line at ϖ relative to pi on the same scenario and seed (dB), the fit as
    it is (see :func:`seeds.line_vs` for the value with its floor)."""
    return line_vs(results, r, "pi", which).line_db


def _f(v: float, fmt: str) -> str:
    return "—" if not math.isfinite(v) else format(v, fmt)


def _order(controller: str) -> int:
    return ORDER.index(controller) if controller in ORDER else len(ORDER)


def _sorted(results: Sequence[RunMetrics]) -> list[RunMetrics]:
    def key(r: RunMetrics) -> tuple[int, str, int, int]:
        return (0 if r.has_lift_line else 1, r.scenario, _order(r.controller), r.seed)

    return sorted(results, key=key)


def pairs(results: Sequence[RunMetrics]) -> list[tuple[str, str]]:
    """The (scenario, controller) pairs present, in table order."""
    seen: dict[tuple[str, str], None] = {}
    for r in _sorted(results):
        seen[(r.scenario, r.controller)] = None
    return list(seen)


def markdown_table(results: Sequence[RunMetrics]) -> str:
    """One row per flight (units in the header); a line under its floor is "≤ floor"."""
    head = (
        "| scenario | controller | seed | s | ϖ (rad/s) | ϖ2−ϖ4 | vib early (mrad/s) | vib late (mrad/s) | "
        "floor | early vs pi (dB) | late vs pi (dB) | growth (1/s) | RMS tilt err (°) | max tilt (°) | "
        "τ RMS (N·m) | effort (N·m/s) | sat % | cancellation off, late % | stable |"
    )
    rows = [head, "|" + " --- |" * 19]
    for r in _sorted(results):
        vib = r.has_lift_line
        late = line_vs(results, r)
        fit = LineFit(r.vib_late_rad_s * 1e3, r.vib_floor_rad_s * 1e3)
        late_mrad = (f"≤ {fit.floor:.3f}" if fit.at_floor else f"{fit.amplitude:.3f}") if vib else "—"
        if vib and not math.isfinite(fit.amplitude):
            late_mrad = "—"
        rows.append(
            "| "
            + " | ".join(
                [
                    r.scenario,
                    r.controller,
                    str(r.seed),
                    f"{r.duration_s:.0f}",
                    _f(r.omega_rad_s, ".1f"),
                    _f(r.roll_rotor_split_rad_s, ".2f"),
                    _f(r.vib_early_rad_s * 1e3, ".3f") if vib else "—",
                    late_mrad,
                    _f(r.vib_floor_rad_s * 1e3, ".3f") if vib else "—",
                    _f(rel_db(results, r, "early"), "+.1f") if vib else "—",
                    late.text() if vib else "—",
                    _f(r.growth_1_s, "+.3f") if vib else "—",
                    _f(r.rms_tilt_error_deg, ".3f"),
                    _f(r.max_tilt_deg, ".2f"),
                    _f(r.torque_rms_nm, ".4f"),
                    _f(r.effort_nm_s, ".3f"),
                    _f(100 * r.saturation_share, ".1f"),
                    _f(100 * r.harmonic_off_share, ".0f") if r.controller.startswith("tracked") else "—",
                    ("yes" if r.stable else "**no**")
                    + ("" if r.problem is None else f" ({r.problem.strip()})"),
                ]
            )
            + " |"
        )
    return "\n".join(rows)


def summary_table(results: Sequence[RunMetrics]) -> str:
    """One row per (scenario, controller): median (range) over the seeds; the line against pi per seed, "≤"
    where the median seed's line is under its floor."""
    rows = [
        "| scenario | controller | seeds | late vs pi (dB), median (range) | floor vs pi (dB) | "
        "at the floor | early vs pi (dB) | RMS tilt err (°) | τ RMS (N·m) | sat % (max) | stable |",
        "|" + " --- |" * 11,
    ]
    for sc, k in pairs(results):
        rs = [r for r in results if r.scenario == sc and r.controller == k]
        vib = rs[0].has_lift_line
        fig = seed_figure(results, sc, k)
        early = [line_vs(results, r, "pi", "early").line_db for r in rs]
        if vib and k != "pi" and fig.n:
            le = "≤ " if fig.median_at_floor else ""
            lv = le + median_range([p.bound_db for p in fig.per_seed], "+.1f")
            fl = median_range([p.floor_db for p in fig.per_seed], "+.1f")
            atf = f"{fig.n_at_floor}/{fig.n}"
        else:
            lv = fl = atf = "—"
        rows.append(
            f"| {sc} | {k} | {len(rs)} | {lv} | {fl} | {atf} | "
            + (median_range(early, "+.1f") if vib and k != "pi" else "—")
            + f" | {median_range([r.rms_tilt_error_deg for r in rs], '.3f')}"
            + f" | {median_range([r.torque_rms_nm for r in rs], '.4f')}"
            + f" | {_f(100 * max(r.saturation_share for r in rs), '.1f')}"
            + f" | {sum(r.stable for r in rs)}/{len(rs)} |"
        )
    return "\n".join(rows)


@dataclass(frozen=True, slots=True)
class Goal:
    """One goal: what, the measured figure, whether it is met (None: not measured), and whether it is met
    only at the floor (the figure is a bound set by the floor, below the target)."""

    text: str
    measured: str
    met: bool | None
    at_floor: bool = False


def _attenuation_goal(fig: SeedFigure, target_db: float, text: str) -> Goal:
    """Met when every seed's figure (the line, or its floor when under it) is at or below ``target_db``."""
    if not fig.n:
        return Goal(text, "—", None)
    met = fig.high_db <= target_db
    note = ""
    if not met and fig.median_db <= target_db:
        note = f"; the median meets it, the worst seed ({fig.high_db:+.1f} dB) does not"
    return Goal(text, fig.text() + note, met, met and fig.n_at_floor > 0)


def goals(results: Sequence[RunMetrics]) -> list[Goal]:
    """The goals checked against the results that are present, over the seeds that flew."""
    out: list[Goal] = []
    design = f"vib_w{DESIGN_RAD_S}"
    present = set(pairs(results))
    seeds = sorted({r.seed for r in results})

    flying = [r for r in results if r.controller not in NOT_TO_FLY]
    if flying:
        bad = [f"{r.scenario}/{r.controller}/seed{r.seed}" for r in flying if not r.stable]
        longest = max(r.duration_s for r in flying)
        out.append(
            Goal(
                f"every controller that is to fly is stable (longest flight {longest:.0f} s, "
                f"{len(seeds)} seeds)",
                "unstable: " + ", ".join(bad) if bad else f"all {len(flying)} flights stable",
                not bad,
            )
        )
    for kind in ("tracked", "tracked_single"):
        if (design, kind) in present:
            r = index(results)[(design, kind)]
            out.append(
                _attenuation_goal(
                    seed_figure(results, design, kind),
                    -30.0,
                    f"{kind} ≥ 30 dB below pi at ϖ = {DESIGN_RAD_S} in steady state "
                    f"({r.duration_s:.0f} s flights, late half)",
                )
            )
    if (design, "bandpass") in present:
        bps = [r for r in results if r.scenario == design and r.controller == "bandpass"]
        firsts = []
        for bp in bps:
            pi = by_seed(results).get((design, "pi", bp.seed))
            if pi is not None and bp.envelope.amp_rad_s and pi.envelope.amp_rad_s:
                firsts.append(db(bp.envelope.amp_rad_s[0], pi.envelope.amp_rad_s[0]))
        bp0 = bps[0]
        block = 2 * bp0.envelope.t_s[0] if bp0.envelope.t_s else math.nan
        early = [line_vs(results, bp, "pi", "early").line_db for bp in bps]
        out.append(
            Goal(
                f"paper's band-pass vs pi at ϖ = {DESIGN_RAD_S} ({bp0.duration_s:.0f} s flights): first "
                f"{block:.0f} s block / early half / late half",
                f"{median_range(firsts, '+.1f')} / {median_range(early, '+.1f')} / "
                f"{seed_figure(results, design, 'bandpass').text()}, growth "
                f"{median_range([bp.growth_1_s for bp in bps], '+.3f')} /s, saturated "
                f"{median_range([100 * bp.saturation_share for bp in bps], '.0f')} %, stable: "
                f"{sum(bp.stable for bp in bps)}/{len(bps)}",
                None,
            )
        )
    for kind in ("tracked", "tracked_single"):
        figs = [(f"{w}", seed_figure(results, f"vib_w{w}", kind)) for w in SWEEP_RAD_S]
        figs += [("payload", seed_figure(results, "vib_w500_payload", kind))]
        figs = [(n, f) for n, f in figs if f.n]
        if len(figs) > 1:
            worst = max(f.high_db for _, f in figs)
            at_floor = any(f.n_at_floor for _, f in figs)
            out.append(
                Goal(
                    f"{kind} ≥ 20 dB below pi at every ϖ and with the payload (median; worst seed)",
                    ", ".join(f"{n}: {'≤ ' if f.median_at_floor else ''}{f.median_db:+.1f}" for n, f in figs)
                    + f" (worst seed {worst:+.1f} dB)",
                    worst <= -20.0,
                    worst <= -20.0 and at_floor,
                )
            )
    for nominal, loaded in (("qball_step", "qball_step_payload"), ("vib_w500", "vib_w500_payload")):
        for kind in ORDER:
            ratios = [
                b.rms_tilt_error_deg / a.rms_tilt_error_deg
                for (sc, k, sd), a in by_seed(results).items()
                if sc == nominal and k == kind
                for b in [by_seed(results).get((loaded, kind, sd))]
                if b is not None
            ]
            if not ratios:
                continue
            worst = max(ratios)
            out.append(
                Goal(
                    f"payload RMS attitude error within 1.2× nominal ({kind}, {nominal})",
                    f"{median_range(ratios, '.2f')}× over {len(ratios)} seeds",
                    worst <= 1.2 if math.isfinite(worst) else None,
                )
            )
    for kind in ("tracked", "tracked_single"):
        if (design, "px4pid") not in present or (design, kind) not in present:
            continue
        fig = seed_figure(results, design, kind, ref="px4pid")
        rms = [
            (tr.rms_tilt_error_deg, px.rms_tilt_error_deg)
            for (sc, k, sd), tr in by_seed(results).items()
            if sc == design and k == kind
            for px in [by_seed(results).get((design, "px4pid", sd))]
            if px is not None
        ]
        g = _attenuation_goal(
            fig, -10.0, f"{kind} ≥ 10 dB below px4pid at ϖ = {DESIGN_RAD_S}, no worse RMS attitude error"
        )
        rms_ok = all(a <= b for a, b in rms)
        ours, theirs = median_range([a for a, _ in rms], ".3f"), median_range([b for _, b in rms], ".3f")
        rms_text = f"RMS {ours}° vs {theirs}°"
        out.append(
            Goal(g.text, f"{g.measured}; {rms_text}", None if g.met is None else g.met and rms_ok, g.at_floor)
        )
    return out


def goals_markdown(gs: Sequence[Goal]) -> str:
    rows = ["| goal | measured | met |", "| --- | --- | --- |"]
    for g in gs:
        mark = "—" if g.met is None else ("yes" if g.met else "**no**")
        if g.met and g.at_floor:
            mark = "yes, at the floor"
        rows.append(f"| {g.text} | {g.measured} | {mark} |")
    return "\n".join(rows)


def to_json(results: Sequence[RunMetrics]) -> list[dict[str, Any]]:
    """One object per flight; ``late_vs_pi_db``: the line, or its floor (a bound) when ``late_at_floor``."""
    out = []
    for r in results:
        d = dataclasses.asdict(r)
        d["stable"] = r.stable
        if r.has_lift_line:
            lv = line_vs(results, r)
            d["late_vs_pi_db"] = lv.bound_db
            d["late_at_floor"] = lv.at_floor
            d["late_vs_pi_text"] = lv.text()
        out.append(d)
    return out


def summary_json(results: Sequence[RunMetrics]) -> list[dict[str, Any]]:
    """Per (scenario, controller) with a ϖ line: the seed distribution of its line against pi."""
    return [
        {"scenario": sc, "controller": k, **seed_figure(results, sc, k).as_dict()}
        for sc, k in pairs(results)
        if k != "pi" and sc.startswith("vib_")
    ]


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


def _clean(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v


def write_json(results: Sequence[RunMetrics], path: Path) -> None:
    path.write_text(json.dumps(_clean(to_json(results)), indent=1))


def plots(results: Sequence[RunMetrics], out: Path) -> list[Path]:
    """PNGs: dB vs pi over the rotor-speed sweep (median and range over seeds; hollow down-triangles where
    the median is a floor), the ϖ-line envelope at the design speed, payload RMS."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    idx = index(results)
    written: list[Path] = []

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    styles = {"bandpass": ("s", "-"), "tracked": ("o", "-"), "tracked_single": ("^", "-"),
              "tracked_d1": ("v", ":"), "tracked_d1_matched": ("d", "--"), "px4pid": ("x", "-")}  # fmt: skip
    for i, (kind, (marker, ls)) in enumerate(styles.items()):
        pts = [(w, seed_figure(results, f"vib_w{w}", kind)) for w in SWEEP_RAD_S]
        pts = [(w, f) for w, f in pts if f.n]
        if not pts:
            continue
        x = np.array([w for w, _ in pts], float) + (i - 2) * 2.0  # a small offset so that ranges do not hide
        med = np.array([f.median_db for _, f in pts])
        err = np.array([[f.median_db - f.low_db for _, f in pts], [f.high_db - f.median_db for _, f in pts]])
        line = ax.errorbar(x, med, yerr=err, marker=marker, ls=ls, ms=5, capsize=2, label=kind)
        floor_pts = [(xx, f.median_db) for xx, (_, f) in zip(x, pts, strict=True) if f.median_at_floor]
        if floor_pts:
            ax.plot(*zip(*floor_pts, strict=True), "v", ms=9, mfc="none", color=line[0].get_color())
    fl = [(w, seed_figure(results, f"vib_w{w}", "tracked").floor_median_db) for w in SWEEP_RAD_S]
    fl = [(w, v) for w, v in fl if math.isfinite(v)]
    if fl:
        ax.plot(*zip(*fl, strict=True), ":", color="grey", label="floor (tracked, median)")
    ax.plot([], [], "v", ms=9, mfc="none", color="k", label="≤ floor (median seed)")
    ax.axhline(-20, color="k", lw=0.6, ls="--")
    n = len({r.seed for r in results})
    ax.set_xlabel("hover rotor speed ϖ (rad/s)")
    ax.set_ylabel("true roll-rate line at ϖ vs pi (dB)")
    ax.set_title(f"SITL, band-pass fixed at 500 rad/s (late half; median, range over {n} seeds)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    p = out / "eval_sweep.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    written.append(p)

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for kind in ORDER:
        r = idx.get((f"vib_w{DESIGN_RAD_S}", kind))
        if r is not None and r.envelope.t_s:
            amp = np.asarray(r.envelope.amp_rad_s) * 1e3
            ax.semilogy(r.envelope.t_s, amp, label=f"{kind} (seed {r.seed})")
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
        xs = np.arange(len(kinds), dtype=float)
        by_pair: dict[tuple[str, str], list[RunMetrics]] = {}
        for r in results:
            by_pair.setdefault((r.scenario, r.controller), []).append(r)
        for dx, sc, label in ((-0.2, "qball_step", "nominal"), (0.2, "qball_step_payload", "+0.145 kg")):
            vals = [[r.rms_tilt_error_deg for r in by_pair[(sc, k)]] for k in kinds]
            med = np.array([np.median(v) for v in vals])
            err = np.array([med - [min(v) for v in vals], [max(v) for v in vals] - med])
            ax.bar(xs + dx, med, 0.4, yerr=err, capsize=2, label=label)
        ax.set_xticks(xs, kinds)
        ax.set_ylabel("RMS tilt error (°)")
        ax.set_title("SITL Qball-X4, roll steps 0 → 10° → 0 (median, range over seeds)")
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
    """``out/evaluation.md`` (goals, the seed summary, table of flights, sampled-loop poles),
    ``out/results.json`` (flights), ``out/summary.json`` (seed distributions), the PNGs."""
    out.mkdir(parents=True, exist_ok=True)
    write_json(results, out / "results.json")
    (out / "summary.json").write_text(json.dumps(_clean(summary_json(results)), indent=1))
    pngs = plots(results, out)
    lines = ["# asd-mav evaluate", ""]
    if command:
        lines += [f"`{command}`", ""]
    seeds = sorted({r.seed for r in results})
    lines += [
        "## Goals",
        "",
        f"Over seeds {', '.join(map(str, seeds))}: every attenuation figure is the median (range) over the "
        "seeds of the line against pi flown with the same seed; a line under its floor counts as its floor "
        "and is written ≤ (a bound, not a measurement).",
        "",
        goals_markdown(goals(results)),
        "",
        "## Over the seeds",
        "",
        summary_table(results),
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
