"""Sampled-loop poles of the controllers the evaluation flies (``asd_mav.design.sampled.analyse_loop`` of
the registry's ``asd_mav.control.factory.axis_lti``): one axis, ZOH at 2 ms, the real lag, and the loop
delay the lockstep SITL has (none beyond the hold: it applies the setpoint stamped t from t on). The
tracked rows are designed from the controller configs' ``[tracked]`` sections, as flown; ``tracked_d1`` is
the same design with one sample of model delay the plant does not have (a wrong delay)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from asd_mav.control import load_controller_config
from asd_mav.control.factory import axis_lti
from asd_mav.design.sampled import AxisPlant, analyse_loop
from asd_mav.evaluate.grid import QBALL_CONFIG, VIBRATION_CONFIG
from asd_mav.evaluate.variants import PLANT_DELAY_SAMPLES, VARIANTS, with_tracked

#: loop delay of the lockstep SITL beyond the hold, samples
SITL_DELAY_SAMPLES = 0

POLES_NOTE = (
    "`asd_mav.evaluate.poles.pole_rows`: one axis, ZOH at 2 ms, the real lag, no delay beyond the hold (the "
    "lockstep SITL applies the setpoint stamped t from t on); slowest closed-loop mode and the margins of "
    "the loop broken at the torque command. tracked rows from the configs' `[tracked]` sections as flown; "
    "`tracked_d1` assumes one sample of delay the plant does not have; `tracked_d1_matched` is that design "
    "on a plant that has it (the SITL's `--actuator-delay-s`)."
)


@dataclass(frozen=True, slots=True)
class PoleRow:
    """Slowest closed-loop mode (s-plane, 1/s) and margins of one controller on one plant at ϖ (rad/s)."""

    plant: str
    controller: str
    omega_rad_s: float
    slowest_pole_s: complex
    slowest_decay_per_s: float
    modulus_margin: float
    gain_margin_db: float
    phase_margin_deg: float


#: the SITL airframes' roll axes: name, plant (J kg m², lag s) and the controller config flown on it
PLANTS: tuple[tuple[str, AxisPlant, Path], ...] = (
    ("vibration (t_p = 0.01, J = 0.02)", AxisPlant(0.02, 0.01), VIBRATION_CONFIG),
    ("Qball (1/15 s, J = 0.03)", AxisPlant(0.03, 1.0 / 15.0), QBALL_CONFIG),
)
#: the loop period the evaluation flies, s
LOOP_PERIOD_S = 0.002

#: the tracked rows: the configured design and the evaluation variants' [tracked] overrides
TRACKED_ROWS: dict[str, dict[str, float | int]] = {"tracked": {}, **{k: v[1] for k, v in VARIANTS.items()}}


def pole_rows(omegas_rad_s: tuple[float, ...] = (500.0,)) -> list[PoleRow]:
    """Every kind and the tracked variants on both plants at each ϖ."""
    rows = []
    for plant_name, plant, config in PLANTS:
        cfg = load_controller_config(config)
        for w in omegas_rad_s:
            for kind in ("pi", "bandpass", *TRACKED_ROWS, "px4pid"):
                if kind in TRACKED_ROWS:
                    lti = axis_lti(with_tracked(cfg, TRACKED_ROWS[kind]), "tracked", LOOP_PERIOD_S, w)
                else:
                    lti = axis_lti(cfg, kind, LOOP_PERIOD_S, w)
                delay = SITL_DELAY_SAMPLES + PLANT_DELAY_SAMPLES.get(kind, 0)
                res = analyse_loop(plant, lti, delay, focus_rad_s=(w,))
                m = res.margins
                rows.append(
                    PoleRow(
                        plant_name, kind, w, complex(res.slowest_pole_s), float(res.slowest_decay_per_s),
                        float(m.modulus_margin), float(m.gain_margin_db), float(m.phase_margin_deg),
                    )
                )  # fmt: skip
    return rows


def poles_markdown(rows: list[PoleRow]) -> str:
    out = [
        "| plant | controller | ϖ (rad/s) | slowest pole (1/s) | decay (1/s) | modulus margin | GM (dB) "
        "| PM (°) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        p = r.slowest_pole_s
        out.append(
            f"| {r.plant} | {r.controller} | {r.omega_rad_s:.0f} | {p.real:+.3f} ± {abs(p.imag):.2f}j | "
            f"{r.slowest_decay_per_s:+.3f} | {r.modulus_margin:.2f} | {r.gain_margin_db:.1f} | "
            f"{r.phase_margin_deg:.0f} |"
        )
    return "\n".join(out)
