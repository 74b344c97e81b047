"""One sweep flight, as a Dask worker runs it: build the plan and the sampled SITL config from the bundled
configs, fly (in process or lockstep over UDP), measure with the evaluation's metrics, return one row."""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import re
import shutil
import socket
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from asd_mav.companion.setup import CompanionPlan, make_plan
from asd_mav.evaluate.grid import case_for
from asd_mav.evaluate.metrics import RunMetrics, measure
from asd_mav.evaluate.runner import LOCKSTEP_TIMEOUT_MS, SKIP_S
from asd_mav.evaluate.variants import PLANT_DELAY_SAMPLES, VARIANTS, base_kind, variant_plan
from asd_mav.paths import CONFIG_DIR
from asd_mav.sweep.sample import apply_sample
from sitl_plant.config import SitlConfig, config_to_dict, load_sitl_config

_COMPANION_TOML = CONFIG_DIR / "companion.toml"


class Mode(enum.Enum):
    """How a sweep flight is flown."""

    INPROCESS = "inprocess"  # SITL and companion in one process, message objects handed across
    UDP = "udp"  # the SITL as a lockstep subprocess, the companion over loopback UDP (asd-mav sim)


@dataclass(frozen=True, slots=True)
class FlightTask:
    """Everything a worker needs for one flight (small: shipped per task). ``log_dir``: where the worker
    keeps the logs when ``keep_logs`` (a path on the worker)."""

    key: str
    controller: str
    scenario: str
    duration_s: float | None
    index: int
    seed: int
    values: tuple[tuple[str, float], ...]
    mode: Mode
    keep_logs: bool = False
    log_dir: str = ""


def flight_key(scenario: str, controller: str, index: int) -> str:
    """The row's unique key."""
    return f"{scenario}/{controller}/{index}"


def plan_for(controller: str, scenario: str, duration_s: float | None) -> CompanionPlan:
    """The companion plan of ``controller`` on ``scenario`` (the evaluation's controller config for it)."""
    case = case_for(scenario, (controller,), duration_s or 1.0)
    plan = make_plan(controller=base_kind(controller), scenario=case.scenario_path, duration_s=duration_s)
    plan = dataclasses.replace(plan, controller_path=case.controller_config)
    return variant_plan(plan, controller) if controller in VARIANTS else plan


def sitl_config_for(plan: CompanionPlan, values: dict[str, float], controller: str) -> SitlConfig:
    """The scenario's SITL config with the sample applied (and a variant's own plant delay added), streaming
    at the companion's rates."""
    af = plan.scenario.plant.airframe
    cfg = load_sitl_config((plan.scenario_path.parent / af).resolve()) if af else SitlConfig()
    c = plan.config
    v = dict(values)
    v["actuator_delay_samples"] = v["actuator_delay_samples"] + PLANT_DELAY_SAMPLES.get(controller, 0)
    cfg = apply_sample(cfg, v, c.loop_period_s)
    # Streams at the companion's rates from boot: its SET_MESSAGE_INTERVAL then keeps each stream's phase,
    # so the sample times (and the sensor-noise draws) do not depend on when the requests land — over UDP
    # that is wall-clock timing.
    streams = dataclasses.replace(
        cfg.autopilot.streams,
        highres_imu_hz=c.loop_rate_hz,
        attitude_hz=c.loop_rate_hz,
        local_position_ned_hz=c.position_rate_hz,
        esc_telemetry_hz=c.rotor_rate_hz,
    )
    return dataclasses.replace(cfg, autopilot=dataclasses.replace(cfg.autopilot, streams=streams))


def write_replay(task: FlightTask, out: Path) -> str:
    """Write the files that fly this sample again with ``asd-mav sim`` into ``out`` (the sampled SITL
    config, a scenario naming it, a companion config naming the controller config) and return the
    command. Variants of ``tracked`` are flown as their base kind there."""
    plan = plan_for(task.controller, task.scenario, task.duration_s)
    cfg = sitl_config_for(plan, dict(task.values), task.controller)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sitl.toml").write_text(toml_text(config_to_dict(cfg)))
    design = plan.scenario.design
    sc = dataclasses.replace(
        plan.scenario,
        # the design as an absolute path: relative to the bundled scenario it names nothing from here
        design=str((plan.scenario_path.parent / design).resolve()) if design else "",
        plant=dataclasses.replace(plan.scenario.plant, airframe="sitl.toml", payload_kg=cfg.payload.mass_kg),
    )
    (out / "scenario.toml").write_text(toml_text({"": config_to_dict(sc)}))
    comp = _COMPANION_TOML.read_text()
    comp = re.sub(r"^controller_config = .*$", f"controller_config = {json.dumps(str(plan.controller_path))}",
                  comp, count=1, flags=re.M)  # fmt: skip
    comp = re.sub(r"^scenario = .*$", 'scenario = "scenario.toml"', comp, count=1, flags=re.M)
    (out / "companion.toml").write_text(comp)
    return (
        f"asd-mav sim --config {out / 'companion.toml'} --controller {base_kind(task.controller)} "
        f"--seed {task.seed}"
    )


def toml_text(data: dict[str, Any]) -> str:
    """Nested plain values (``config_to_dict``) as TOML: dicts are tables, lists of dicts arrays of tables,
    None is left out; the key ``""`` holds the root table."""
    lines: list[str] = []

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(float(v)) if isinstance(v, float) else str(v)
        if isinstance(v, str):
            return json.dumps(v)
        return "[" + ", ".join(value(x) for x in v) + "]"

    def table(name: str, t: dict[str, Any], header: str) -> None:
        lines.append(header)
        subs = []
        for k, v in t.items():
            if v is None:
                continue
            if isinstance(v, dict):
                subs.append((k, v))
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                subs.extend((k, item) for item in v)
            else:
                lines.append(f"{k} = {value(v)}")
        for k, v in subs:
            sub = f"{name}.{k}" if name else k
            many = isinstance(t[k], list)
            table(sub, v, f"[[{sub}]]" if many else f"[{sub}]")

    if "" in data:
        table("", data[""], "")
    for name, t in data.items():
        if name == "":
            continue
        if isinstance(t, list):
            for item in t:
                table(name, item, f"[[{name}]]")
        else:
            table(name, t, f"[{name}]")
    return "\n".join(lines) + "\n"


def row_of(task: FlightTask, m: RunMetrics, wall_s: float, logs: str) -> dict[str, Any]:
    """One Parquet row: the task, the sample's parameters and the flight's metrics."""
    row: dict[str, Any] = {
        "key": task.key,
        "controller": task.controller,
        "scenario": task.scenario,
        "sample": task.index,
        "seed": task.seed,
        "mode": task.mode.value,
    }
    row.update(dict(task.values))
    for f in dataclasses.fields(RunMetrics):
        if f.name in ("scenario", "controller", "seed", "envelope", "extra", "window_s", "wall_s"):
            continue
        v = getattr(m, f.name)
        row[f.name] = v if v is not None or f.name != "problem" else ""
    row["window_start_s"], row["window_end_s"] = (float(x) for x in m.window_s)
    row["stable"] = bool(m.stable)
    row["wall_s"] = wall_s
    row["host"] = socket.gethostname()  # where the flight ran (and where its kept logs are)
    row["logs"] = logs
    return row


def fly_task(task: FlightTask) -> dict[str, Any]:
    """Fly and measure one task; a failure is a row with outcome ``error`` and the problem (never raises
    for the flight's own faults, so one bad sample does not stop a sweep)."""
    start = time.monotonic()
    keep = Path(task.log_dir) / task.key if task.keep_logs else None
    tmp = Path(tempfile.mkdtemp(prefix="asd-sweep-")) if keep is None else None
    out = keep if keep is not None else tmp
    assert out is not None
    try:
        plan = plan_for(task.controller, task.scenario, task.duration_s)
        cfg = sitl_config_for(plan, dict(task.values), task.controller)
        out.mkdir(parents=True, exist_ok=True)
        (out / "sample.toml").write_text(toml_text(config_to_dict(cfg)))
        dur = plan.scenario.duration_s
        if task.mode is Mode.INPROCESS:
            from asd_mav.sweep.inprocess import fly_inprocess

            r = fly_inprocess(plan, cfg, task.seed, out, keep_logs=task.keep_logs)
            m = measure(
                task.scenario, task.controller, dur, r.companion.outcome.value, r.companion.phases,
                out / "companion.mcap", out / "sitl.mcap", skip_s=SKIP_S, analyze_logs=False, seed=task.seed,
                columns=r.columns,
            )  # fmt: skip
            comp = r.companion
        else:
            from asd_mav.companion.sim import SimOptions, run_sim

            opts = SimOptions(
                out_dir=out,
                seed=task.seed,
                payload_kg=cfg.payload.mass_kg,
                max_wall_s=max(120.0, 6.0 * (dur + 10.0)),
                sitl_args=(
                    "--airframe",
                    str(out / "sample.toml"),
                    "--lockstep-timeout-ms",
                    repr(LOCKSTEP_TIMEOUT_MS),
                ),
            )
            res = run_sim(plan, opts)
            m = measure(
                task.scenario, task.controller, dur, res.companion.outcome.value, res.companion.phases,
                res.companion_log, res.sitl_log, skip_s=SKIP_S, analyze_logs=False, seed=task.seed,
            )  # fmt: skip
            comp = res.companion
        if m.outcome != "completed":
            m = dataclasses.replace(m, problem=(m.problem or "") + f" flight: {comp.text}")
        row = row_of(task, m, time.monotonic() - start, str(keep) if keep is not None else "")
        row["sim_time_s"] = comp.sim_time_s
        return row
    except Exception as exc:  # one failed flight must not end the sweep
        return failed_row(task, f"{type(exc).__name__}: {exc}", time.monotonic() - start)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def failed_row(task: FlightTask, problem: str, wall_s: float) -> dict[str, Any]:
    """The row of a flight that raised: NaN metrics, outcome ``error``."""
    from asd_mav.evaluate.grid import Job
    from asd_mav.evaluate.runner import _failed

    case = case_for(task.scenario, (task.controller,), task.duration_s or 1.0)
    m = _failed(Job(case, task.controller, task.duration_s or math.nan), problem, wall_s)
    return row_of(task, m, wall_s, "") | {"sim_time_s": math.nan}
