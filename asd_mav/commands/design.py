"""``asd-mav design --config FILE [--json] [--plot DIR] [--dt T]``: print (and plot) the ASD design."""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import control
import numpy as np

from asd_mav.configio import read_toml
from asd_mav.control.factory import axis_filters, discrete_method
from asd_mav.design.channel import discrete_channel
from asd_mav.design.config import ControllerConfig, axis_design, load_controller_config
from asd_mav.design.discretize import check_period, discretize, fig6_data
from asd_mav.design.filters import pi_gains, transfer_form
from asd_mav.design.model_config import (
    DesignConfig,
    c_difference,
    is_design_config,
    load_design_config,
    run_design,
)
from asd_mav.design.procedure import AsdDesign
from asd_mav.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        required=True,
        help="controller TOML file (e.g. configs/qball_x4.toml), or a general (A0, B) design file "
        "(e.g. configs/designs/f16.toml)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    parser.add_argument(
        "--plot", metavar="DIR", help="write Fig. 6-style magnitude/phase PNGs of 1 − Q to DIR"
    )
    parser.add_argument(
        "--dt", type=float, metavar="T", help="also print the discrete coefficients at period T s"
    )


def _lists(a: Any) -> Any:
    return (np.asarray(a, dtype=float) + 0.0).tolist()  # + 0.0: no -0.0


def design_report(d: AsdDesign, epsilon_s: float) -> dict[str, Any]:
    """K, eigenvalues, C, Λ, CᵀB, kp, ki (eq. (31)) and ki as eq. (20) prints it, as nested lists."""
    g = pi_gains(d, epsilon_s)
    return {
        "A0": _lists(d.A0),
        "B": _lists(d.B),
        "K": _lists(d.K),
        "eigenvalues": _lists(d.eigenvalues),
        "C": _lists(d.C),
        "Lambda": _lists(d.Lambda),
        "CtB": _lists(d.CtB),
        "kp": _lists(g.kp),
        "ki": _lists(g.ki),
        "ki_eq20": _lists(g.ki_eq20),
        "fallback_used": d.fallback_used,
    }


def discrete_report(cfg: ControllerConfig, d: AsdDesign, period_s: float) -> dict[str, Any]:
    """Per controller kind: method, the observer-form channel coefficients and the transfer form in z."""
    out: dict[str, Any] = {"period_s": period_s}
    for kind in ("pi", "bandpass"):
        spec = axis_filters(cfg, kind)[0]
        method, warp = discrete_method(cfg, spec)
        try:
            ch = discrete_channel(d, spec, period_s, method, warp)
        except ValueError as exc:
            raise ConfigError("--dt", str(exc)) from None
        tf = control.ss2tf(discretize(transfer_form(d, spec), period_s, method, warp))
        out[kind] = {
            "method": method.value,
            "prewarp_rad_s": warp,
            "primary": {"a": ch.ap, "b": ch.bp, "c": ch.cp, "d": ch.dp},
            "inverse_filter": {"A": _lists(ch.ah), "B": list(ch.bh), "C": list(ch.ch), "D": ch.dh},
            "loop_gain": ch.loop_gain,
            "transfer_form_z": {
                "num": _lists(np.atleast_1d(np.squeeze(tf.num[0][0]))),
                "den": _lists(np.atleast_1d(np.squeeze(tf.den[0][0]))),
            },
        }
    return out


def model_report(cfg: DesignConfig) -> dict[str, Any]:
    """The design of a general (A0, B) config: :func:`design_report` plus the name, ε, the achieved
    closed-loop eigenvalues, and the difference to an expected C when the config gives one."""
    d = run_design(cfg)
    report = design_report(d, cfg.epsilon_s)
    report["name"] = cfg.name
    report["epsilon_s"] = cfg.epsilon_s
    report["closed_loop_eigenvalues"] = _lists(np.sort(np.linalg.eigvals(d.A).real)[::-1])
    if cfg.C is not None:
        report["C_expected"] = _lists(cfg.C)
        report["C_difference"] = c_difference(d, cfg.C)
    return report


def run(args: argparse.Namespace) -> int:
    if is_design_config(read_toml(args.config)):
        if args.dt is not None or args.plot:
            raise ConfigError("--dt/--plot", "only with a controller config (a general design has no filter)")
        rep = model_report(load_design_config(args.config))
        if args.json:
            print(json.dumps(rep))
        else:
            _print_model_text(args.config, rep)
        return 0
    cfg = load_controller_config(args.config)
    eps = cfg.filter.epsilon_s
    act = axis_design(cfg.actuator_design, "actuator_design")
    rates = axis_design(cfg.rates_design, "rates_design")
    report = design_report(act, eps)
    report["model"] = cfg.actuator_design.model.value
    report["rates"] = design_report(rates, eps) | {"model": cfg.rates_design.model.value}
    report["filter"] = {
        "epsilon_s": eps,
        "omega0_rad_s": cfg.filter.omega0_rad_s,
        "q": cfg.filter.q,
        "harmonics": list(cfg.filter.harmonics),
    }
    if args.dt is not None:
        if not (math.isfinite(args.dt) and args.dt > 0):
            raise ConfigError("--dt", f"must be > 0, got {args.dt}")
        try:
            check_period(args.dt, cfg.filter.spec(True).bandpass_frequencies_rad_s)
        except ValueError as exc:
            raise ConfigError("--dt", str(exc)) from None
        report["discrete"] = discrete_report(cfg, act, args.dt)
    if args.plot:
        from asd_mav.design.plots import plot_fig6

        data = fig6_data(cfg.filter.spec(True), cfg.discrete.analysis_periods_s)
        report["plots"] = [str(p) for p in plot_fig6(data, args.plot)]
    if args.json:
        print(json.dumps(report))
    else:
        _print_text(args.config, report)
    return 0


def _fmt(a: Any) -> str:
    return np.array2string(np.asarray(a, dtype=float), precision=6, suppress_small=True)


def _print_model_text(path: str, r: dict[str, Any]) -> None:
    print(f"ASD design from {path}" + (f": {r['name']}" if r["name"] else ""))
    print("(A = A0 + B Kᵀ; u = −(CᵀB)⁻¹ (I/ε + Λ/(εs)) Cᵀx, eq. (31))")
    for key, label in (
        ("K", "K"),
        ("closed_loop_eigenvalues", "eigenvalues of A"),
        ("C", "C"),
        ("Lambda", "Λ"),
        ("CtB", "CᵀB"),
        ("kp", "kp = (CᵀB)⁻¹/ε"),
        ("ki", "ki = (CᵀB)⁻¹Λ/ε (eq. 31)"),
    ):
        print(f"{label}:\n{_fmt(r[key])}")
    print(f"ε = {r['epsilon_s']:g} s" + (", det(CᵀB) = 0 fallback used" if r["fallback_used"] else ""))
    if "C_difference" in r:
        print(f"largest |C − C_expected| (columns normalised): {r['C_difference']:.2e}")


def _print_text(path: str, r: dict[str, Any]) -> None:
    print(f"ASD design from {path}")
    for title, part in (
        ("ACTUATOR output, model " + r["model"], r),
        ("RATES output, model rate_loop", r["rates"]),
    ):
        print(f"\n== {title} (A = A0 + B Kᵀ)")
        for key, label in (
            ("K", "K"),
            ("eigenvalues", "eigenvalues (output first)"),
            ("C", "C"),
            ("Lambda", "Λ"),
            ("CtB", "CᵀB"),
            ("kp", "kp = (CᵀB)⁻¹/ε"),
            ("ki", "ki = (CᵀB)⁻¹Λ/ε (eq. 31)"),
        ):
            print(f"{label}:\n{_fmt(part[key])}")
    f = r["filter"]
    print(f"\nfilter: ε = {f['epsilon_s']:g} s, ω0 = {f['omega0_rad_s']:g} rad/s, q = {f['q']:g}")
    if "discrete" in r:
        dd = r["discrete"]
        print(f"\n== discrete at T = {dd['period_s']:g} s (ACTUATOR design)")
        for kind in ("pi", "bandpass"):
            k = dd[kind]
            warp = f" at {k['prewarp_rad_s']:g} rad/s" if k["prewarp_rad_s"] else ""
            print(f"{kind}: {k['method']}{warp}")
            print(
                f"  primary y_p: a={k['primary']['a']:.9g} b={k['primary']['b']:.9g} "
                f"c={k['primary']['c']:.9g} d={k['primary']['d']:.9g}"
            )
            print(
                f"  inverse filter: A={_fmt(k['inverse_filter']['A'])}\n"
                f"    B={_fmt(k['inverse_filter']['B'])} C={_fmt(k['inverse_filter']['C'])} "
                f"D={k['inverse_filter']['D']:.9g}"
            )
            print(
                f"  transfer form u/y in z: num={_fmt(k['transfer_form_z']['num'])} "
                f"den={_fmt(k['transfer_form_z']['den'])}"
            )
    for p in r.get("plots", []):
        print(f"wrote {p}")
