"""Every in-process result as a PNG plus one line of numbers (``asd-mav reproduce``)."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from asd_mav.analysis.spectrum import db
from asd_mav.design.config import load_controller_config
from asd_mav.design.discretize import fig6_data
from asd_mav.design.tracked import TrackedAxisParams
from asd_mav.evaluate.grid import SWEEP_RAD_S
from asd_mav.reproduce import pi_paper
from asd_mav.reproduce.axis_sim import lockin_amplitude
from asd_mav.reproduce.result import Result
from asd_mav.reproduce.vibration import VibrationSetup, loop_analysis, run_speed

__all__ = ["RESULTS", "Result", "run_all"]


def _fig1(out: Path, _d: float) -> Iterator[Result]:
    adp, pi = pi_paper.scalar_fig1()
    fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    ax[0].plot(adp.t_s, adp.x[0], label="adaptive (27)-(28)")
    ax[0].plot(pi.t_s, pi.x[0], label="ASD PI, ε = 1/3")
    ax[0].set_ylabel("x")
    ax[1].plot(adp.t_s, adp.u[0], label="u_adp")
    ax[1].plot(pi.t_s, pi.u[0], label="u_PI")
    ax[1].set_ylabel("u")
    ax[1].set_xlabel("t (s)")
    for a in ax:
        a.grid(True)
        a.legend()
    fig.suptitle("PI paper Fig. 1: scalar system, a = b = c = 1")
    png = out / "pi_fig1_scalar.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    yield Result("pi_fig1", png, f"adaptive: {adp.summary} | PI: {pi.summary}")


def _fig2(out: Path, _d: float) -> Iterator[Result]:
    r = pi_paper.siso_fig2()
    fig, ax = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for i, lab in enumerate(r.labels_x):
        ax[0].plot(r.t_s, r.x[i], label=lab)
    ax[0].set_ylabel("state")
    ax[1].plot(r.t_s, r.u[0])
    ax[1].set_ylabel("u (clipped to ±5)")
    ax[2].plot(r.t_s, r.extra["energy"])
    ax[2].set_ylabel("E(t) = ∫|u̇|dt")
    ax[2].set_xlabel("t (s)")
    for a in ax:
        a.grid(True)
    ax[0].legend()
    fig.suptitle("PI paper Fig. 2: uncertain SISO system, ε = 0.1")
    png = out / "pi_fig2_siso.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    yield Result("pi_fig2", png, r.summary)


def _fig4(out: Path, _d: float) -> Iterator[Result]:
    r = pi_paper.f16_fig4()
    fig, ax = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for i, lab in enumerate(r.labels_x):
        ax[0].plot(r.t_s, np.degrees(r.x[i]), label=lab)
    ax[0].set_ylabel("state (deg, deg/s)")
    for i, lab in enumerate(r.labels_u):
        ax[1].plot(r.t_s, np.degrees(r.u[i]), label=lab)
    ax[1].set_ylabel("input (deg), limits ±20°")
    ax[1].set_xlabel("t (s)")
    for a in ax:
        a.grid(True)
        a.legend()
    fig.suptitle("PI paper Fig. 4: F-16 lateral/directional with f1, f2, ε = 0.2")
    png = out / "pi_fig4_f16.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    yield Result("pi_fig4", png, r.summary)


def _spectrum(t: np.ndarray, x: np.ndarray, t0: float) -> tuple[np.ndarray, np.ndarray]:
    sel = t >= t0
    xs = x[sel] - np.mean(x[sel])
    w = np.hanning(len(xs))
    spec = np.abs(np.fft.rfft(xs * w)) * 2.0 / np.sum(w)
    f = np.fft.rfftfreq(len(xs), d=float(t[1] - t[0]))
    return f, spec


def _vib_spectra(out: Path, duration: float) -> Iterator[Result]:
    setup = replace(VibrationSetup(), delay_samples=0)  # as the paper: ZOH only, no computation delay
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    parts = []
    for ax, w in zip(axes, (500.0, 470.0), strict=True):
        res = {k: run_speed(k, w, setup, duration) for k in ("pi", "bandpass", "tracked")}
        ref_e = res["pi"].early_rate_amp_rad_s
        ref_l = res["pi"].late_rate_amp_rad_s
        t_win = min(15.0, duration)
        for k, r in res.items():
            f, s = _spectrum(r.run.t_s[r.run.t_s < t_win], r.run.rate_rad_s[r.run.t_s < t_win], 5.0)
            ax.semilogy(f, s + 1e-12, label=k, lw=0.9)
        ax.axvline(w / (2 * math.pi), color="k", ls=":", lw=0.6)
        ax.set_xlim(0, 150)
        ax.set_title(f"ϖ = {w:g} rad/s (band-pass at 500), roll rate over [5, {t_win:g}] s")
        ax.set_xlabel("frequency (Hz)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        parts.append(
            f"ϖ={w:g}: pi {ref_e:.3e} rad/s; bandpass "
            f"{db(res['bandpass'].early_rate_amp_rad_s, ref_e):+.1f} dB "
            f"early, {db(res['bandpass'].late_rate_amp_rad_s, ref_l):+.1f} dB at {duration:g} s; tracked "
            f"{db(res['tracked'].early_rate_amp_rad_s, ref_e):+.1f} dB early, "
            f"{db(res['tracked'].late_rate_amp_rad_s, ref_l):+.1f} dB late"
        )
    axes[0].set_ylabel("roll-rate amplitude (rad/s)")
    fig.suptitle("Vibration paper Fig. 4/5: t_p = 0.01, T = 2 ms (ZOH, no delay), d = 0.1 sin ϖt + 0.2")
    png = out / "vib_fig4_5_spectra.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    yield Result("vib_fig4_5", png, " | ".join(parts))


def _vib_growth(out: Path, duration: float) -> Iterator[Result]:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    parts = []
    cases = (("pi", 1), ("bandpass", 0), ("bandpass", 1), ("tracked", 1), ("tracked", 0))
    edges = np.arange(0.0, duration - 1e-9, 2.0)
    for k, delay in cases:
        setup = replace(VibrationSetup(), delay_samples=delay)
        r = run_speed(k, 500.0, setup, duration)
        env = np.array([lockin_amplitude(r.run.t_s, r.run.rate_rad_s, 500.0, e, e + 2.0) for e in edges])
        ax.semilogy(edges + 1.0, np.maximum(env, 1e-12), "o-", ms=3, label=f"{k}, delay {delay}")
        an = loop_analysis(k, 500.0, setup)
        sat = float(np.mean(r.run.saturated)) * 100.0
        text = (
            f"{k} delay {delay}: slowest pole "
            f"{an.slowest_pole_s.real:+.3f}{an.slowest_pole_s.imag:+.1f}j /s, "
            f"80 Hz amplitude {env[2]:.2e} (4-6 s) → {env[-1]:.2e} rad/s (last 2 s), saturated {sat:.0f}%"
        )
        grow = env[1:] > 0
        if k == "bandpass" and np.all(grow):
            unsat = np.nonzero(env < 0.5 * np.max(env))[0]
            if len(unsat) > 3:
                i1 = int(unsat[-1])
                rate = math.log(env[i1] / env[1]) / (edges[i1] - edges[1]) if i1 > 1 else float("nan")
                text += f", measured growth {rate:+.3f} /s"
        parts.append(text)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("roll-rate amplitude at 500 rad/s (rad/s, 2 s windows)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title("The paper's band-pass in the sampled loop (t_p = 0.01, T = 2 ms): the 80 Hz pair grows")
    png = out / "vib_growth.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    yield Result("vib_growth", png, " | ".join(parts))


def _vib_fig6(out: Path, _d: float) -> Iterator[Result]:
    cfg = load_controller_config(VibrationSetup().controller_config)
    spec = cfg.filter.spec(True)
    data = fig6_data(spec, cfg.discrete.analysis_periods_s)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    parts = []
    w0 = spec.omega0_rad_s or 500.0
    i0 = int(np.argmin(np.abs(data.omegas_rad_s - w0)))
    for ax, rows, title in (
        (axes[0], data.tustin, "Tustin"),
        (axes[1], data.prewarped, "Tustin, prewarped at ϖ"),
    ):
        ax.semilogx(data.omegas_rad_s, 20 * np.log10(np.abs(data.continuous)), "k", lw=2, label="continuous")
        for t, row in zip(data.periods_s, rows, strict=True):
            ax.semilogx(data.omegas_rad_s, 20 * np.log10(np.abs(row)), lw=0.9, label=f"T0 = {t:g} s")
        ax.set_title(f"|1 − Q| (eq. (42)), {title}")
        ax.set_xlabel("ω (rad/s)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("dB")
    for t, rt, rp in zip(data.periods_s, data.tustin, data.prewarped, strict=True):
        parts.append(
            f"T0={t:g}: |1−Q(ϖ)| tustin {20 * math.log10(abs(rt[i0])):.1f} dB, "
            f"prewarped {20 * math.log10(abs(rp[i0])):.1f} dB"
        )
    parts.append(f"continuous {20 * math.log10(abs(data.continuous[i0])):.1f} dB")
    png = out / "vib_fig6_discretisation.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    yield Result("vib_fig6", png, "; ".join(parts))


def _tracked_sweep(out: Path, duration: float) -> Iterator[Result]:
    setup = VibrationSetup()
    kinds = ("bandpass", "tracked", "px4pid")
    rows: dict[str, list[float]] = {k: [] for k in kinds}
    decay: list[float] = []
    parts = []
    for w in SWEEP_RAD_S:
        ref = run_speed("pi", w, setup, duration)
        for k in kinds:
            r = run_speed(k, w, setup, duration)
            rows[k].append(db(r.late_rate_amp_rad_s, ref.late_rate_amp_rad_s))
        an = loop_analysis("tracked", w, setup)
        decay.append(an.slowest_decay_per_s)
        parts.append(
            f"ϖ={w:g}: tracked {rows['tracked'][-1]:+.1f} dB, bandpass {rows['bandpass'][-1]:+.1f} dB, "
            f"px4pid {rows['px4pid'][-1]:+.1f} dB, tracked slowest decay {an.slowest_decay_per_s:.2f} /s "
            f"(modulus margin {an.margins.modulus_margin:.2f})"
        )
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    for k in kinds:
        ax[0].plot(SWEEP_RAD_S, rows[k], "o-", label=k)
    ax[0].axhline(-20, color="r", ls=":", lw=0.8, label="goal −20 dB")
    ax[0].set_xlabel("rotor speed ϖ (rad/s)")
    ax[0].set_ylabel(f"true roll rate at ϖ vs pi (dB), last 10 s of {duration:g} s")
    ax[0].grid(True)
    ax[0].legend()
    ax[1].plot(SWEEP_RAD_S, decay, "o-")
    ax[1].axhline(1.0, color="r", ls=":", lw=0.8)
    ax[1].set_xlabel("rotor speed ϖ (rad/s)")
    ax[1].set_ylabel("tracked: slowest closed-loop decay (1/s)")
    ax[1].grid(True)
    fig.suptitle("Rotor-speed tracking (t_p = 0.01, T = 2 ms, one-sample delay)")
    png = out / "tracked_sweep.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    yield Result("tracked_sweep", png, " | ".join(parts))


def _qball_lag(out: Path, duration: float) -> Iterator[Result]:
    base = VibrationSetup()
    qb = TrackedAxisParams()  # the Qball defaults: gentler inner loop for the 15 rad/s actuator
    setup = replace(
        base, inertia_kg_m2=0.03, lag_s=1.0 / 15.0, tracked_k=qb.k_state_feedback, tracked_c=qb.c_output
    )
    parts = []
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for k in ("pi", "tracked", "px4pid"):
        r = run_speed(k, 500.0, setup, duration)
        f, s = _spectrum(r.run.t_s, r.run.rate_rad_s, duration - 10.0)
        ax.semilogy(f, s + 1e-12, lw=0.9, label=k)
        parts.append(f"{k}: {r.late_rate_amp_rad_s:.3e} rad/s, max|τ| {r.max_torque_nm:.3f} N m")
    ref = float(parts[0].split()[1])
    trk = float(parts[1].split()[1])
    parts.append(f"tracked vs pi {db(trk, ref):+.1f} dB")
    ax.set_xlim(0, 150)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("roll-rate amplitude (rad/s)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title("Qball 15 rad/s actuator (t = 1/15 s), J = 0.03, ϖ = 500 rad/s")
    png = out / "tracked_qball_lag.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    yield Result("tracked_qball_lag", png, "; ".join(parts))


RESULTS: dict[str, Callable[[Path, float], Iterator[Result]]] = {
    "pi_fig1": _fig1,
    "pi_fig2": _fig2,
    "pi_fig4": _fig4,
    "vib_fig4_5": _vib_spectra,
    "vib_growth": _vib_growth,
    "vib_fig6": _vib_fig6,
    "tracked_sweep": _tracked_sweep,
    "tracked_qball_lag": _qball_lag,
}


def _sitl(name: str) -> Callable[[Path, float], Iterator[Result]]:
    """A result that flies through the SITL (asd_mav.reproduce.sitl, imported when it runs)."""

    def run(out: Path, duration: float) -> Iterator[Result]:
        from asd_mav.reproduce.sitl import SITL_RESULTS

        yield from SITL_RESULTS[name](out, duration)

    return run


RESULTS.update({n: _sitl(n) for n in ("sitl_qball_fig5", "sitl_vib_fig4_5")})


def run_all(out: Path, duration_s: float = 60.0, only: tuple[str, ...] = ()) -> Iterator[Result]:
    """Write each selected result's PNG into ``out`` and yield it (with its line of numbers)."""
    out.mkdir(parents=True, exist_ok=True)
    for name, fn in RESULTS.items():
        if only and name not in only:
            continue
        yield from fn(out, duration_s)
