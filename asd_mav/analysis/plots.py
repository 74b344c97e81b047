"""PNG plots of a session: time series, spectra with the rotor frequency marked, latency histogram (Agg)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from asd_mav.analysis.session import AXES, SessionData, SessionReport
from asd_mav.mcaplog import topics as T

MAX_POINTS = 20_000
_COLORS = {"true": "tab:blue", "measured": "tab:orange"}
_COMPARE_COLORS = {"true": "0.55", "measured": "0.35"}


def _thin(t: np.ndarray, *ys: np.ndarray) -> tuple[np.ndarray, ...]:
    step = max(1, len(t) // MAX_POINTS)
    return (t[::step], *(y[::step] for y in ys))


def plot_session(
    data: SessionData, report: SessionReport, out_dir: str | Path, *, compare: SessionData | None = None
) -> list[Path]:
    """Write ``timeseries.png``, ``spectrum.png`` and (with controller data) ``latency.png``; their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [_timeseries(data, report, out / "timeseries.png")]
    if data.signals:
        paths.append(_spectrum(data, report, out / "spectrum.png", compare))
    lat = data.log.topic(T.CONTROLLER).get("latency_us")
    if lat is not None and len(lat):
        paths.append(_latency(np.asarray(lat, float), report, out / "latency.png"))
    return paths


def _timeseries(data: SessionData, report: SessionReport, path: Path) -> Path:
    ctrl = data.log.topic(T.CONTROLLER)
    has_ctrl = "u" in ctrl and len(ctrl["u"]) > 1
    nrows = 3 if has_ctrl else 2
    fig, axs = plt.subplots(nrows, 1, figsize=(11, 2.6 * nrows + 0.6), sharex=True, squeeze=False)
    ax_a, ax_r = axs[0, 0], axs[1, 0]
    colors = {"roll": "tab:blue", "pitch": "tab:orange", "yaw": "tab:green"}
    styles = {"measured": "-", "true": (0, (1, 1))}
    for src, sig in data.signals.items():
        for a in AXES[:2]:
            s = sig.angle[a]
            t = s.t0_s + np.arange(len(s.x)) / s.fs_hz
            tt, x = _thin(t, s.x)
            ax_a.plot(tt, np.degrees(x), ls=styles[src], color=colors[a], lw=0.8, label=f"{a} ({src})")
            s = sig.rate[a]
            t = s.t0_s + np.arange(len(s.x)) / s.fs_hz
            tt, x = _thin(t, s.x)
            ax_r.plot(tt, np.degrees(x), ls=styles[src], color=colors[a], lw=0.8, label=f"{a} rate ({src})")
    meas = data.signals.get("measured")
    ref = ctrl.get("ref_rad")
    have_err = "angle_error_rad" in ctrl and np.ndim(ctrl["angle_error_rad"]) == 2
    if (ref is not None and np.ndim(ref) == 2) or (have_err and meas is not None):
        t_c = ctrl["t_pub_ns"] * 1e-9
        for i, a in enumerate(AXES[:2]):
            if ref is not None and np.ndim(ref) == 2:  # the companion logs its reference
                r_i = ref[:, i]
            else:  # reference = measured - (measured - reference)
                s = meas.angle[a]  # type: ignore[union-attr]
                y = np.interp(t_c, s.t0_s + np.arange(len(s.x)) / s.fs_hz, s.x)
                r_i = y - ctrl["angle_error_rad"][:, i]
            tt, r = _thin(t_c, r_i)
            ax_a.plot(tt, np.degrees(r), "--", color=colors[a], lw=1.4, alpha=0.8, label=f"{a} reference")
    ax_a.set_ylabel("angle (deg)")
    ax_r.set_ylabel("body rate (deg/s)")
    if has_ctrl:
        ax_u = axs[2, 0]
        t_c = ctrl["t_pub_ns"] * 1e-9
        for i, a in enumerate(AXES):
            tt, u = _thin(t_c, ctrl["u"][:, i])
            ax_u.plot(tt, u, lw=0.8, color=colors[a], label=f"u {a}")
        ax_u.set_ylabel(f"controller u ({report.extra.get('control_effort_unit') or 'u units'})")
    for ax in axs[:, 0]:
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=8, ncol=3)
    axs[-1, 0].set_xlabel("time since boot (s, vehicle/simulated)")
    fig.suptitle(Path(data.path).name)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _spectrum(data: SessionData, report: SessionReport, path: Path, compare: SessionData | None) -> Path:
    fig, axs = plt.subplots(2, 2, figsize=(12, 7.5), squeeze=False)
    f_rot = report.rotor_freq_hz
    for col, a in enumerate(AXES[:2]):
        for row, (kind, unit) in enumerate((("angle", "deg"), ("rate", "deg/s"))):
            ax = axs[row, col]
            runs = [(data, Path(data.path).stem, _COLORS)]
            if compare is not None:  # drawn first, underneath, in greys
                runs.insert(0, (compare, f"{Path(compare.path).stem} (compare)", _COMPARE_COLORS))
            for run, name, colors in runs:
                for src, sig in run.signals.items():
                    spec = (sig.angle_psd if kind == "angle" else sig.rate_psd).get(a)
                    if spec is None:
                        continue
                    # ASD in unit/√Hz, degrees: the vibration paper's spectra are amplitude-like
                    asd = np.sqrt(spec.psd) * 180.0 / math.pi
                    label = f"{src}: {name}" if compare is not None else src
                    ax.semilogy(spec.freq_hz[1:], asd[1:], color=colors[src], lw=0.8, alpha=0.85, label=label)
            if f_rot:
                for k in range(1, 4):
                    ax.axvline(k * f_rot, color="r", lw=0.8, alpha=0.6 if k == 1 else 0.3, ls=":")
                ax.annotate(
                    f"rotor {f_rot:.1f} Hz",
                    xy=(f_rot, 1.0),
                    xycoords=("data", "axes fraction"),
                    xytext=(4, -12),
                    textcoords="offset points",
                    color="r",
                    fontsize=8,
                )
            vib = report.vibration_amplitude
            key = f"{a}_deg" if kind == "angle" else f"{a}_rate_deg_s"
            amp = vib.get(key)
            title = f"{a} {kind}"
            if amp == 0.0:
                title += f": ≤ floor at rotor ({report.vibration_source}: no line resolved)"
            elif amp is not None and math.isfinite(amp):
                title += f": {amp:.3g} {unit} at rotor ({report.vibration_source})"
            ax.set_title(title, fontsize=10)
            ax.set_xlabel("frequency (Hz)")
            ax.set_ylabel(f"ASD ({unit}/√Hz)")
            ax.grid(True, which="major", alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7, loc="lower left")
    fig.suptitle(
        f"Welch spectra: {Path(data.path).name}" + (f" vs {Path(compare.path).name}" if compare else "")
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _latency(lat_us: np.ndarray, report: SessionReport, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 4))
    lat = lat_us[np.isfinite(lat_us)]
    hi = float(np.percentile(lat, 99.9)) if len(lat) else 1.0
    ax.hist(np.clip(lat, 0, hi), bins=100, color="tab:gray")
    ax.set_yscale("log")
    for name, ls in (("p50", "-"), ("p99", "--")):
        v = report.latency_us.get(name)
        if isinstance(v, float) and math.isfinite(v):
            ax.axvline(v, color="r", ls=ls, lw=1, label=f"{name} = {v:.0f} µs")
    mx = report.latency_us.get("max")
    ax.set_title(
        f"controller loop latency (max {mx:.0f} µs, clipped at p99.9)" if isinstance(mx, float) else ""
    )
    ax.set_xlabel("latency (µs): sample received → setpoint sent")
    ax.set_ylabel("count")
    ax.legend()
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
