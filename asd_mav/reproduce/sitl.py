"""The papers' results that go through the SITL (``asd-mav reproduce --only sitl_...``): real lockstep SITL
subprocess, real companion over UDP, as ``asd-mav evaluate`` flies them (``asd_mav.evaluate``).

- ``sitl_qball_fig5``: PI paper Fig. 5 — the Qball-X4 (1/15 s motors) with the ASD PI controller, roll steps
  0 → 10° → 0, without and with the 0.145 kg payload; true roll against the reference, RMS tilt error.
- ``sitl_vib_fig4_5``: vibration paper Fig. 4/5 — true roll-rate spectra with the original (pi) and improved
  (bandpass) controllers and ``tracked``, at ϖ = 500 and 470 rad/s (band-pass fixed at 500).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from asd_mav.analysis.spectrum import db
from asd_mav.evaluate.grid import QBALL_CONFIG, VIBRATION_CONFIG, Case, Job
from asd_mav.evaluate.metrics import RunMetrics
from asd_mav.evaluate.runner import run_jobs
from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.reader import load_topics
from asd_mav.reproduce.result import Result

#: simulated scenario seconds of the vibration flights (capped: the SITL runs at ≈ 0.3–0.5× real time here)
VIB_MAX_S = 20.0


def _truth(r: RunMetrics, log_dir: Path, fields: list[str]) -> dict[str, np.ndarray]:
    sitl = next((log_dir / r.scenario / r.controller).glob("*-sitl.mcap"))
    t = load_topics(sitl, {T.SITL_TRUTH: fields}, workers=1).topic(T.SITL_TRUTH)
    return {k: np.asarray(v) for k, v in t.items()}


def _qball_fig5(out: Path, _duration: float) -> Iterator[Result]:
    logs = out / "sitl_logs"
    cases = [Case(s, QBALL_CONFIG, None, ("pi",), 10.0) for s in ("qball_step", "qball_step_payload")]
    res = run_jobs([Job(c, "pi", c.duration_s) for c in cases], logs, analyze_logs=False)
    fig, ax = plt.subplots(figsize=(8, 4))
    for r in res:
        tr = _truth(r, logs, ["euler_rad"])
        t = tr["t_pub_ns"] * 1e-9 - r.window_s[0] + 2.0  # scenario time (the window starts 2 s in)
        ax.plot(
            t,
            np.degrees(tr["euler_rad"][:, 0]),
            label=f"{r.scenario} (RMS tilt err {r.rms_tilt_error_deg:.2f}°)",
        )
    ax.step([0, 1, 6, 10], [0, 10, 0, 0], where="post", color="k", ls=":", lw=0.8, label="reference")
    ax.set_xlim(-0.5, 10.5)
    ax.set_xlabel("scenario time (s)")
    ax.set_ylabel("true roll (°)")
    ax.set_title("PI paper Fig. 5 in the SITL: Qball-X4, ASD PI, with and without the 0.145 kg payload")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    png = out / "sitl_qball_fig5.png"
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
    a, b = res
    yield Result(
        "sitl_qball_fig5",
        png,
        f"RMS tilt error nominal {a.rms_tilt_error_deg:.3f}°, payload {b.rms_tilt_error_deg:.3f}° "
        f"({b.rms_tilt_error_deg / a.rms_tilt_error_deg:.2f}×); "
        f"hover ϖ {a.omega_rad_s:.0f} → {b.omega_rad_s:.0f} rad/s",
    )


def _vib_fig4_5(out: Path, duration: float) -> Iterator[Result]:
    logs = out / "sitl_logs"
    dur = min(duration, VIB_MAX_S)
    kinds = ("pi", "bandpass", "tracked")
    cases = [Case(f"vib_w{w}", VIBRATION_CONFIG, float(w), kinds, dur) for w in (500, 470)]
    jobs = [Job(c, k, dur) for c in cases for k in kinds]
    res = {(r.scenario, r.controller): r for r in run_jobs(jobs, logs, analyze_logs=False)}
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    parts = []
    for ax, c in zip(axes, cases, strict=True):
        for k in kinds:
            r = res[(c.scenario, k)]
            tr = _truth(r, logs, ["rate_rad_s"])
            t = tr["t_pub_ns"] * 1e-9
            sel = (t >= r.window_s[0]) & (t < r.window_s[1])
            x = tr["rate_rad_s"][sel, 0] - np.mean(tr["rate_rad_s"][sel, 0])
            w = np.hanning(len(x))
            spec = np.abs(np.fft.rfft(x * w)) * 2.0 / np.sum(w)
            f = np.fft.rfftfreq(len(x), d=1e-3)
            ax.semilogy(f, spec + 1e-9, lw=0.8, label=k)
        w0 = res[(c.scenario, "pi")].omega_rad_s
        ax.axvline(w0 / (2 * math.pi), color="k", ls=":", lw=0.6)
        ax.set_xlim(0, 150)
        ax.set_xlabel("frequency (Hz)")
        ax.set_title(f"SITL ϖ = {c.omega_nominal_rad_s:g} rad/s (band-pass at 500), {dur:g} s")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
        pi = res[(c.scenario, "pi")]
        bp, tk = res[(c.scenario, "bandpass")], res[(c.scenario, "tracked")]
        parts.append(
            f"ϖ={c.omega_nominal_rad_s:g}: pi {pi.vib_early_rad_s:.3e} rad/s; bandpass "
            f"{db(bp.vib_early_rad_s, pi.vib_early_rad_s):+.1f} dB early, "
            f"{db(bp.vib_late_rad_s, pi.vib_late_rad_s):+.1f} dB late; tracked "
            f"{db(tk.vib_late_rad_s, pi.vib_late_rad_s):+.1f} dB late (floor "
            f"{db(tk.vib_floor_rad_s, pi.vib_late_rad_s):+.1f})"
        )
    axes[0].set_ylabel("true roll-rate amplitude (rad/s)")
    fig.suptitle("Vibration paper Fig. 4/5 through the SITL: t_p = 0.01, J = 0.02, A = 0.1 N per rotor")
    png = out / "sitl_vib_fig4_5.png"
    fig.savefig(png, dpi=100)
    plt.close(fig)
    yield Result("sitl_vib_fig4_5", png, " | ".join(parts))


SITL_RESULTS: dict[str, Callable[[Path, float], Iterator[Result]]] = {
    "sitl_qball_fig5": _qball_fig5,
    "sitl_vib_fig4_5": _vib_fig4_5,
}
