"""In-process reproductions of the PI paper's simulations (Fig. 1, 2, 4), in simulated time (solve_ivp).

Initial conditions are not printed in the paper; the ones used here are stated in each result.
The PI laws come from the bundled design configs ``configs/designs/{scalar,siso,f16}.toml`` (the same files
``asd-mav design --config`` reads) through the design procedure (eq. (31) gains from
:func:`asd_mav.design.filters.pi_gains`); inputs are clipped to the paper's ranges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from asd_mav.design.filters import pi_gains
from asd_mav.design.model_config import bundled_design, run_design

__all__ = ["PiRun", "f16_fig4", "scalar_fig1", "siso_fig2"]


@dataclass(frozen=True, slots=True)
class PiRun:
    """A simulated response: time (s), states (rows), inputs (rows), one summary line of numbers."""

    name: str
    t_s: np.ndarray
    x: np.ndarray
    u: np.ndarray
    labels_x: tuple[str, ...]
    labels_u: tuple[str, ...]
    summary: str
    extra: dict[str, np.ndarray]


def scalar_fig1(duration_s: float = 10.0) -> tuple[PiRun, PiRun]:
    """ẋ = x + (a u + b x + c), a = b = c = 1, x(0) = 0: adaptive (27)-(28) vs PI with K = −2, ε = 1/3
    (``configs/designs/scalar.toml``)."""
    a = b = c = 1.0
    cfg = bundled_design("scalar")
    d = run_design(cfg)
    g = pi_gains(d, cfg.epsilon_s)
    kp, ki = float(g.kp[0, 0] * d.C[0, 0]), float(g.ki[0, 0] * d.C[0, 0])
    t_eval = np.linspace(0.0, duration_s, 2001)

    def adaptive(_t: float, s: np.ndarray) -> list[float]:
        x, ainv, bh, ch = s
        v = -2.0 * x - bh * x - ch
        u = ainv * v
        return [x + a * u + b * x + c, -x * v, x * x, x]

    ra = solve_ivp(adaptive, (0.0, duration_s), [0.0, 0.0, 0.0, 0.0], t_eval=t_eval, rtol=1e-9, atol=1e-12)
    xa = ra.y[0]
    ua = ra.y[1] * (-2.0 * xa - ra.y[2] * xa - ra.y[3])

    def pi(_t: float, s: np.ndarray) -> list[float]:
        x, ix = s
        u = -kp * x - ki * ix
        return [x + a * u + b * x + c, x]

    rp = solve_ivp(pi, (0.0, duration_s), [0.0, 0.0], t_eval=t_eval, rtol=1e-9, atol=1e-12)
    xp = rp.y[0]
    up = -kp * xp - ki * rp.y[1]

    def line(x: np.ndarray, u: np.ndarray) -> str:
        return f"peak|x|={np.max(np.abs(x)):.4f} |x(T)|={abs(x[-1]):.2e} u(T)={u[-1]:.4f}"

    return (
        PiRun("adaptive", ra.t, xa[None], ua[None], ("x",), ("u_adp",), line(xa, ua), {}),
        PiRun(
            "pi", rp.t, xp[None], up[None], ("x",), ("u_PI",), f"kp={kp:.3f} ki={ki:.3f} " + line(xp, up), {}
        ),
    )


def _phi(u: float) -> float:
    return (0.5 + 0.3 * math.sin(u) + math.exp(0.2 * abs(math.cos(u)))) * u


def siso_fig2(
    duration_s: float = 10.0, x0: tuple[float, float, float] = (1.0, 1.0, 1.0), u_max: float = 5.0
) -> PiRun:
    """The uncertain SISO system (29) with K = [−5, −8, −5], ε = 0.1, u ∈ [−5, 5]; energy E = ∫|u̇| dt
    (``configs/designs/siso.toml``)."""
    cfg = bundled_design("siso")
    d = run_design(cfg)
    a0, bb = d.A0, d.B[:, 0]
    g = pi_gains(d, cfg.epsilon_s)
    cvec = d.C[:, 0]
    kp, ki = float(g.kp[0, 0]), float(g.ki[0, 0])

    def u_of(s: np.ndarray) -> float:
        y = float(cvec @ s[:3])
        return min(max(-kp * y - ki * s[3], -u_max), u_max)

    def f(_t: float, s: np.ndarray) -> np.ndarray:
        x = s[:3]
        u = u_of(s)
        e = (0.3 + 0.2 * math.cos(x[0])) * math.sqrt(float(x @ x)) - 0.5 * math.sin(x[1])
        dx = a0 @ x + bb * (_phi(u) + e)
        return np.concatenate([dx, [float(cvec @ x)]])

    t_eval = np.linspace(0.0, duration_s, 5001)
    r = solve_ivp(f, (0.0, duration_s), [*x0, 0.0], t_eval=t_eval, rtol=1e-8, atol=1e-10, max_step=0.01)
    u = np.array([u_of(r.y[:, i]) for i in range(r.y.shape[1])])
    energy = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(u)))])
    c_scaled = cvec / cvec[2]
    line = (
        f"C∝[{c_scaled[0]:.3f},{c_scaled[1]:.3f},{c_scaled[2]:.3f}] x0={list(x0)} "
        f"|x(T)|={np.linalg.norm(r.y[:3, -1]):.2e} max|u|={np.max(np.abs(u)):.3f} "
        f"saturated={np.mean(np.abs(u) >= u_max - 1e-9) * 100:.1f}% E(T)={energy[-1]:.3f}"
    )
    return PiRun("siso", r.t, r.y[:3], u[None], ("x1", "x2", "x3"), ("u",), line, {"energy": energy})


def _f16_nl(x: np.ndarray, da: float, dr: float) -> tuple[float, float]:
    beta, _, ps, rs = x
    a1, a2, a3, a4 = 0.33, 0.195, 0.45, 1.85
    d1, d2, d3, d4 = 0.295, -0.0865, 0.055, -0.007
    w1, w2, w3, w4 = 1.6, 0.0, -1.9, 0.0
    c1 = c2 = 0.3
    h1, h2 = 7.0, 2.7
    s1 = s2 = 0.25
    b0 = 0.0
    g1 = (1 - c1) * math.exp(-((beta - b0) ** 2) / (2 * s1 * s1)) + c1
    g2 = (1 - c2) * math.exp(-((beta - b0) ** 2) / (2 * s2 * s2)) + c2
    f1 = (
        g1 * (math.tanh(da + h1) + math.tanh(da - h1) + 0.001 * da)
        + d1 * math.cos(a1 * ps - w1) * math.sin(a2 * rs - w2)
        + d2
    )
    f2 = (
        g2 * (math.tanh(dr + h2) + math.tanh(dr - h2) + 0.001 * dr)
        + d3 * math.cos(a3 * ps - w3) * math.sin(a4 * rs - w4)
        + d4
    )
    return f1, f2


def f16_fig4(duration_s: float = 20.0, x0: tuple[float, float, float, float] = (0.1, 0.2, 0.0, 0.0)) -> PiRun:
    """F-16 lateral model (30) with f1, f2, the paper's K, ε = 0.2, δa, δr ∈ ±20°; law (31) (eq. (31)
    gains; ``configs/designs/f16.toml``)."""
    cfg = bundled_design("f16")
    d = run_design(cfg)  # output eigenvalues ≈ −1 and −2
    a0, bm = d.A0, d.B
    g = pi_gains(d, cfg.epsilon_s)
    ct = d.C.T
    lim = math.radians(20.0)

    def u_of(s: np.ndarray) -> np.ndarray:
        y = ct @ s[:4]
        u = -g.kp @ y - g.ki @ s[4:]
        return np.clip(u, -lim, lim)

    def f(_t: float, s: np.ndarray) -> np.ndarray:
        x = s[:4]
        u = u_of(s)
        f1, f2 = _f16_nl(x, float(u[0]), float(u[1]))
        dx = a0 @ x + bm @ np.array([u[0] + f1, u[1] + f2])
        return np.concatenate([dx, ct @ x])

    t_eval = np.linspace(0.0, duration_s, 4001)
    r = solve_ivp(f, (0.0, duration_s), [*x0, 0.0, 0.0], t_eval=t_eval, rtol=1e-8, atol=1e-10, max_step=0.01)
    u = np.array([u_of(r.y[:, i]) for i in range(r.y.shape[1])]).T
    line = (
        f"eig(A)={np.round(np.sort(np.linalg.eigvals(d.A).real), 3).tolist()} "
        f"C[:,0]={np.round(d.C[:, 0], 4).tolist()} x0={list(x0)} |x(T)|={np.linalg.norm(r.y[:4, -1]):.2e} "
        f"max|δa|={math.degrees(np.max(np.abs(u[0]))):.2f}° max|δr|={math.degrees(np.max(np.abs(u[1]))):.2f}°"
    )
    return PiRun("f16", r.t, r.y[:4], u, ("β", "φ", "p_s", "r_s"), ("δa", "δr"), line, {})
