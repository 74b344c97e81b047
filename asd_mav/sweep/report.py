"""The sweep's summary: line attenuation against pi per controller (CDF, P(≥ 20 dB) with a Wilson interval),
the RMS tilt against pi's on the same sample (the share beyond 1.1×: does the cancellation do harm?), the
worst samples of each with their parameters and an ``asd-mav sim`` command to fly them again, and the
sensitivity of the attenuation to each parameter (partial rank correlation). Markdown plus PNG plots."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from asd_mav.evaluate.report import db
from asd_mav.sweep.flight import FlightTask, Mode, write_replay
from asd_mav.sweep.sample import column_names
from asd_mav.sweep.spec import SweepSpec

#: the attenuation goal the summary counts (dB below pi's line at ϖ)
GOAL_DB = 20.0
#: worst samples listed per controller
WORST = 5
#: RMS tilt beyond this many times pi's on the same sample counts as harm
TILT_HARM = 1.1
#: two-sided 95 % normal quantile (Wilson interval)
Z95 = 1.959963984540054


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (NaNs for n = 0)."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, mid - half), min(1.0, mid + half))


def _ranks(x: np.ndarray) -> np.ndarray:
    from scipy.stats import rankdata

    return np.asarray(rankdata(x), float)


def prcc(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Partial rank correlation of ``y`` with each column of ``x`` (the others' linear effect on ranks
    removed); NaN for a constant column or too few rows."""
    n, k = x.shape
    out = np.full(k, math.nan)
    if n < k + 3:
        return out
    rx = np.column_stack([_ranks(x[:, j]) for j in range(k)])
    ry = _ranks(y)
    for j in range(k):
        if np.ptp(rx[:, j]) == 0:
            continue
        others = np.column_stack([np.ones(n), np.delete(rx, j, axis=1)])
        bx, *_ = np.linalg.lstsq(others, rx[:, j], rcond=None)
        by, *_ = np.linalg.lstsq(others, ry, rcond=None)
        ex, ey = rx[:, j] - others @ bx, ry - others @ by
        den = math.sqrt(float(ex @ ex) * float(ey @ ey))
        out[j] = float(ex @ ey) / den if den > 0 else math.nan
    return out


def spearman(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Rank correlation of ``y`` with each column of ``x`` on its own (NaN for a constant column)."""
    ry = _ranks(y)
    out = np.full(x.shape[1], math.nan)
    for j in range(x.shape[1]):
        rx = _ranks(x[:, j])
        if np.ptp(rx) > 0 and np.ptp(ry) > 0:
            out[j] = float(np.corrcoef(rx, ry)[0, 1])
    return out


#: the partial correlation needs clearly more flights than parameters; with fewer, the marginal one
PARTIAL_MIN_EXTRA_ROWS = 10


def sensitivity(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, bool]:
    """(coefficients, partial): PRCC with enough rows, else Spearman per parameter."""
    if x.shape[0] >= x.shape[1] + PARTIAL_MIN_EXTRA_ROWS:
        return prcc(x, y), True
    return spearman(x, y), False


@dataclass(frozen=True, slots=True)
class ControllerSummary:
    """One controller's figures over the sweep (attenuation = dB below pi's line on the same sample)."""

    controller: str
    flights: int
    errors: int
    stable: int
    attenuation_db: tuple[float, ...]  # per measured flight, sorted
    goal_met: int
    goal_ci: tuple[float, float]
    rms_tilt_deg_median: float
    sensitivity: tuple[tuple[str, float], ...]  # (parameter, coefficient), largest |coefficient| first
    partial: bool = True  # PRCC (else Spearman: too few flights for the partial correlation)
    under_floor: int = 0  # measured flights whose line fit is not above its own noise floor
    shown_met: int = 0  # flights whose line is ≥ GOAL_DB below pi's even when read as max(fit, floor)
    shown_ci: tuple[float, float] = (math.nan, math.nan)
    tilt_vs_pi: tuple[float, ...] = ()  # RMS tilt ÷ pi's on the same sample, per flight with one, sorted
    tilt_harm: int = 0  # of those, beyond TILT_HARM

    @property
    def p_goal(self) -> float:
        n = len(self.attenuation_db)
        return self.goal_met / n if n else math.nan

    @property
    def p_shown(self) -> float:
        n = len(self.attenuation_db)
        return self.shown_met / n if n else math.nan


def line_db_vs_pi(rows: Sequence[dict[str, Any]]) -> list[float]:
    """Each row's line at ϖ relative to pi's on the same scenario and sample (dB; NaN without pi)."""
    pi = {(r["scenario"], r["sample"]): r["vib_late_rad_s"] for r in rows if r["controller"] == "pi"}
    return [db(r["vib_late_rad_s"], pi.get((r["scenario"], r["sample"]), math.nan)) for r in rows]


def line_bound_db_vs_pi(rows: Sequence[dict[str, Any]]) -> list[float]:
    """Each row's line at ϖ read as what the flight shows — its fit, or its noise floor when the fit is not
    above it — relative to pi's line on the same scenario and sample (dB; NaN without pi)."""
    pi = {(r["scenario"], r["sample"]): r["vib_late_rad_s"] for r in rows if r["controller"] == "pi"}
    return [
        db(max(r["vib_late_rad_s"], r["vib_floor_rad_s"]), pi.get((r["scenario"], r["sample"]), math.nan))
        for r in rows
    ]


def tilt_vs_pi(rows: Sequence[dict[str, Any]]) -> list[float]:
    """Each row's RMS tilt error ÷ pi's on the same scenario and sample (NaN without pi or an error row)."""
    pi = {
        (r["scenario"], r["sample"]): r["rms_tilt_error_deg"]
        for r in rows
        if r["controller"] == "pi" and r["outcome"] != "error"
    }
    out = []
    for r in rows:
        ref = pi.get((r["scenario"], r["sample"]), math.nan)
        t = r["rms_tilt_error_deg"] if r["outcome"] != "error" else math.nan
        out.append(t / ref if ref > 0 and math.isfinite(t) else math.nan)
    return out


def summarize(rows: Sequence[dict[str, Any]], varying: Sequence[str]) -> list[ControllerSummary]:
    """Per controller other than pi (pi too when it is alone)."""
    rel = line_db_vs_pi(rows)
    tilt_rel = tilt_vs_pi(rows)
    shown = line_bound_db_vs_pi(rows)
    ctrls = sorted({r["controller"] for r in rows})
    out = []
    for c in [k for k in ctrls if k != "pi"] or ctrls:
        idx = [i for i, r in enumerate(rows) if r["controller"] == c]
        ok = [i for i in idx if rows[i]["outcome"] != "error" and math.isfinite(rel[i])]
        att = np.array([-rel[i] for i in ok])
        met = int(np.count_nonzero(att >= GOAL_DB))
        shown_met = sum(1 for i in ok if -shown[i] >= GOAL_DB)
        under = sum(1 for i in ok if not rows[i]["vib_late_rad_s"] > rows[i]["vib_floor_rad_s"])
        tilt = np.array([rows[i]["rms_tilt_error_deg"] for i in idx], float)
        ratios = sorted(tilt_rel[i] for i in idx if math.isfinite(tilt_rel[i]))
        sens: tuple[tuple[str, float], ...] = ()
        partial = True
        if ok and varying:
            x = np.array([[rows[i][p] for p in varying] for i in ok], float)
            coef, partial = sensitivity(x, att)
            sens = tuple(
                sorted(
                    zip(varying, coef.tolist(), strict=True),
                    key=lambda t: -abs(t[1]) if math.isfinite(t[1]) else 0,
                )
            )
        out.append(
            ControllerSummary(
                c,
                len(idx),
                sum(1 for i in idx if rows[i]["outcome"] == "error"),
                sum(1 for i in idx if rows[i]["stable"]),
                tuple(sorted(att.tolist())),
                met,
                wilson(met, len(ok)),
                float(np.nanmedian(tilt)) if np.isfinite(tilt).any() else math.nan,
                sens,
                partial,
                under,
                shown_met,
                wilson(shown_met, len(ok)),
                tuple(ratios),
                sum(1 for x in ratios if x > TILT_HARM),
            )
        )
    return out


def varying_columns(spec: SweepSpec) -> list[str]:
    """The sample columns whose distribution is not fixed."""
    import dataclasses

    cols = []
    for f in dataclasses.fields(spec.params):
        if getattr(spec.params, f.name).varies:
            if f.name.endswith("_per_rotor"):
                cols += [
                    c
                    for c in column_names(spec.params)
                    if c.startswith(f.name.removesuffix("_per_rotor") + "_r")
                ]
            else:
                cols.append(f.name)
    return cols


def _f(v: float, fmt: str = ".1f") -> str:
    return "—" if not math.isfinite(v) else format(v, fmt)


def plots(summaries: Sequence[ControllerSummary], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for s in summaries:
        a = np.asarray(s.attenuation_db)
        if len(a):
            ax.step(a, np.arange(1, len(a) + 1) / len(a), where="post", label=s.controller)
    ax.axvline(GOAL_DB, color="k", ls="--", lw=0.8, label=f"{GOAL_DB:g} dB goal")
    ax.set_xlabel("line at ϖ below pi's on the same sample (dB)")
    ax.set_ylabel("fraction of flights ≤ x")
    ax.grid(alpha=0.3)
    ax.legend()
    paths.append(_save(fig, out / "attenuation_cdf.png"))
    with_sens = [s for s in summaries if s.sensitivity]
    if with_sens:
        names = [n for n, _ in with_sens[0].sensitivity]
        fig, ax = plt.subplots(figsize=(6.4, 0.25 * len(names) + 1.5))
        h = 0.8 / len(with_sens)
        ypos = np.arange(len(names))
        for j, s in enumerate(with_sens):
            d = dict(s.sensitivity)
            ax.barh(ypos + j * h, [d.get(n, math.nan) for n in names], height=h, label=s.controller)
        ax.set_yticks(ypos + 0.4 - h / 2, names, fontsize=7)
        ax.invert_yaxis()
        ax.axvline(0, color="k", lw=0.6)
        kind = "partial rank" if with_sens[0].partial else "rank (Spearman)"
        ax.set_xlabel(f"{kind} correlation with the attenuation")
        ax.legend(fontsize=8)
        paths.append(_save(fig, out / "sensitivity.png"))
    return paths


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


_PARTIAL_TEXT = "Partial rank correlation of the attenuation with each parameter (the others held, ranks): "
_MARGINAL_TEXT = (
    "Rank (Spearman) correlation of the attenuation with each parameter on its own (too few flights for the "
    "partial correlation; parameters share credit by chance): "
)


def write_summary(
    spec: SweepSpec, rows: Sequence[dict[str, Any]], out: Path, *, command: str = "", wall_s: float = math.nan
) -> Path:
    """``out/summary.md`` with the plots beside it; replay files of the worst samples in ``out/replay/``."""
    varying = varying_columns(spec)
    sums = summarize(rows, varying)
    pics = plots(sums, out)
    rel = line_db_vs_pi(rows)
    n_flights = len(rows)
    lines = [f"# Sweep `{spec.name}`", ""]
    if spec.description:
        lines += [spec.description, ""]
    lines += [
        f"{n_flights} flights: controllers {', '.join(spec.controllers)} on {', '.join(spec.scenarios)}, "
        f"{len({r['sample'] for r in rows})} samples (seed {spec.seed})"
        + (f", {wall_s / 60:.1f} min wall" if math.isfinite(wall_s) else "")
        + ".",
        "",
    ]
    if command:
        lines += ["```", command, "```", ""]
    lines += [
        "Attenuation: the true body roll-rate line at ϖ (lock-in, late half of the window) below pi's on the "
        f"same sample, dB. P(≥ {GOAL_DB:g} dB) with a 95 % Wilson interval. Under floor: flights whose line "
        "fit is not above the flight's own noise floor beside ϖ (the fit is then noise, and the line is only "
        f"known to be below the floor); above floor: P(≥ {GOAL_DB:g} dB) with each line read as max(fit, "
        "floor), what the flights show.",
        "",
        "| controller | flights | errors | stable | median dB | 5–95 % dB | worst dB | "
        f"P(≥ {GOAL_DB:g} dB) | 95 % CI | median RMS tilt (deg) | under floor | "
        f"P(≥ {GOAL_DB:g} dB) above floor | 95 % CI |",
        "| --- | ---: | ---: | ---: | ---: | --- | ---: | ---: | --- | ---: | ---: | ---: | --- |",
    ]
    for s in sums:
        a = np.asarray(s.attenuation_db)
        q = np.percentile(a, [5, 50, 95]) if len(a) else [math.nan] * 3
        lines.append(
            f"| {s.controller} | {s.flights} | {s.errors} | {s.stable} | {_f(q[1])} | "
            f"{_f(q[0])} – {_f(q[2])} | "
            f"{_f(a[0] if len(a) else math.nan)} | {_f(s.p_goal, '.3f')} | "
            f"{_f(s.goal_ci[0], '.3f')} – {_f(s.goal_ci[1], '.3f')} | {_f(s.rms_tilt_deg_median, '.3f')} | "
            f"{s.under_floor} | {_f(s.p_shown, '.3f')} | "
            f"{_f(s.shown_ci[0], '.3f')} – {_f(s.shown_ci[1], '.3f')} |"
        )
    lines += [""] + [f"![{p.stem}]({p.name})" for p in pics] + [""]
    if any(s.sensitivity for s in sums):
        lines += [
            "## Sensitivity",
            "",
            (_PARTIAL_TEXT if next(s for s in sums if s.sensitivity).partial else _MARGINAL_TEXT)
            + "negative = more of it, less attenuation.",
            "",
            "| parameter | " + " | ".join(s.controller for s in sums if s.sensitivity) + " |",
            "| --- |" + " ---: |" * sum(1 for s in sums if s.sensitivity),
        ]
        first = next(s for s in sums if s.sensitivity)
        for name, _ in first.sensitivity:
            vals = [dict(s.sensitivity).get(name, math.nan) for s in sums if s.sensitivity]
            lines.append(f"| {name} | " + " | ".join(_f(v, "+.2f") for v in vals) + " |")
        lines.append("")
    tilt_rel = tilt_vs_pi(rows)
    if any(s.tilt_vs_pi for s in sums):
        lines += [
            "## Tilt against pi",
            "",
            f"RMS tilt error ÷ pi's on the same sample; beyond {TILT_HARM:g}× counts as harm (95 % Wilson "
            "interval of its share). The worst, to fly again:",
            "",
            "| controller | flights with pi | median | 5–95 % | worst | "
            f"beyond {TILT_HARM:g}× | share | 95 % CI |",
            "| --- | ---: | ---: | --- | ---: | ---: | ---: | --- |",
        ]
        for s in sums:
            t = np.asarray(s.tilt_vs_pi)
            if not len(t):
                continue
            q = np.percentile(t, [5, 50, 95])
            lo, hi = wilson(s.tilt_harm, len(t))
            lines.append(
                f"| {s.controller} | {len(t)} | {q[1]:.3f} | {q[0]:.3f} – {q[2]:.3f} | {t[-1]:.3f} | "
                f"{s.tilt_harm} | {s.tilt_harm / len(t):.3f} | {lo:.3f} – {hi:.3f} |"
            )
        lines.append("")
        for s in sums:
            mine = (i for i, r in enumerate(rows) if r["controller"] == s.controller)
            idx = [i for i in mine if math.isfinite(tilt_rel[i])]
            idx.sort(key=lambda i: -tilt_rel[i])
            lines += [f"### {s.controller}: the most tilt against pi", ""]
            for i in idx[:WORST]:
                lines += _replay_lines(spec, rows[i], out, varying, f"{tilt_rel[i]:.3f}× pi's RMS tilt")
            lines.append("")
    lines += ["## Worst samples", ""]
    for s in sums:
        idx = [i for i, r in enumerate(rows) if r["controller"] == s.controller]
        idx.sort(
            key=lambda i: (
                rows[i]["outcome"] != "error" and rows[i]["stable"],
                -rel[i] if math.isfinite(rel[i]) else -math.inf,
            )
        )
        lines += [f"### {s.controller}", ""]
        for i in idx[:WORST]:
            lines += _replay_lines(spec, rows[i], out, varying, f"{_f(-rel[i])} dB")
        lines.append("")
    path = out / "summary.md"
    path.write_text("\n".join(lines))
    return path


def _replay_lines(
    spec: SweepSpec, r: dict[str, Any], out: Path, varying: Sequence[str], what: str
) -> list[str]:
    """A worst sample's entry: its key and ``what``, its varied parameters, the command that flies it again
    (replay files in ``out/replay/``)."""
    task = FlightTask(
        r["key"],
        r["controller"],
        r["scenario"],
        spec.duration_s,
        int(r["sample"]),
        int(r["seed"]),
        tuple((c, float(r[c])) for c in column_names(spec.params)),
        Mode(r["mode"]),
    )
    cmd = write_replay(task, out / "replay" / r["key"].replace("/", "-"))
    params = ", ".join(f"{c} = {r[c]:.4g}" for c in varying)
    return [
        f"- `{r['key']}`: {what}, outcome {r['outcome']}, stable {r['stable']}, RMS tilt "
        f"{_f(r['rms_tilt_error_deg'], '.3f')}°" + (f" ({r['problem'].strip()})" if r["problem"] else ""),
        f"  - {params}",
        f"  - `{cmd}`",
    ]
