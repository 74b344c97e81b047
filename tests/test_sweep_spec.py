"""Sweep specs, samples and their mapping onto the SITL config; the table; the summary's statistics."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from asd_mav.companion.config import load_companion_config, load_scenario
from asd_mav.errors import ConfigError
from asd_mav.sweep.flight import FlightTask, Mode, plan_for, sitl_config_for, toml_text, write_replay
from asd_mav.sweep.report import (
    line_bound_db_vs_pi,
    line_db_vs_pi,
    prcc,
    sensitivity,
    summarize,
    wilson,
    write_summary,
)
from asd_mav.sweep.sample import apply_sample, column_names, draw_sample
from asd_mav.sweep.spec import DEFAULT_SPEC, SWEEPS_DIR, Dist, DistKind, load_spec
from asd_mav.sweep.table import ResultTable
from sitl_plant.config import config_to_dict, load_sitl_config

SPEC_HEAD = 'name = "t"\ncontrollers = ["pi", "tracked"]\nscenarios = ["vib_w500"]\nsamples = 4\n'


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "spec.toml"
    p.write_text(SPEC_HEAD + text)
    return p


def test_default_spec_loads_with_1020_flights() -> None:
    spec = load_spec(DEFAULT_SPEC)
    assert spec.samples * len(spec.controllers) * len(spec.scenarios) >= 1000
    assert set(spec.controllers) == {"pi", "tracked", "px4pid"}


@pytest.mark.parametrize(
    ("text", "field"),
    [
        (
            '[params.inertia_scale_x]\ndist = "uniform"\nlow = 1.2\nhigh = 0.8\n',
            "params.inertia_scale_x.high",
        ),
        ('[params.inertia_scale_x]\ndist = "gamma"\n', "params.inertia_scale_x.dist"),
        ('[params.inertia_scal_x]\ndist = "fixed"\nvalue = 1.0\n', "params.inertia_scal_x"),
        ('[params.payload_mass_kg]\ndist = "uniform"\nlow = -0.1\nhigh = 0.2\n', "params.payload_mass_kg"),
        ('[params.actuator_delay_samples]\ndist = "choice"\nvalues = [0.0, 0.5]\n', "actuator_delay_samples"),
        ('[params.link_jitter_s]\ndist = "uniform"\nlow = 0.0\nhigh = 0.1\n', "params.link_jitter_s"),
        ('[params.link_jitter_s]\ndist = "normal"\nmean = 0.001\nsigma = 0.001\n', "params.link_jitter_s"),
        ('[params.link_jitter_s]\ndist = "fixed"\nvalue = -0.001\n', "params.link_jitter_s"),
    ],
)
def test_bad_spec_names_file_and_field(tmp_path: Path, text: str, field: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_spec(path)
    assert str(path) in str(e.value)
    assert field in str(e.value)


def test_unknown_controller_and_scenario(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text('name = "t"\ncontrollers = ["pid"]\nscenarios = ["vib_w500"]\nsamples = 1\n')
    with pytest.raises(ConfigError, match=r"s\.toml: controllers: unknown controller 'pid'"):
        load_spec(p)
    p.write_text('name = "t"\ncontrollers = ["pi"]\nscenarios = ["nowhere"]\nsamples = 1\n')
    with pytest.raises(ConfigError, match="scenarios: no scenario 'nowhere'"):
        load_spec(p)


def test_every_bundled_spec_loads_and_the_jitter_spec_varies_only_the_link() -> None:
    specs = {p.stem: load_spec(p) for p in SWEEPS_DIR.glob("*.toml")}
    assert {"default", "jitter"} <= specs.keys()
    jitter = specs["jitter"]
    varied = {f.name for f in dataclasses.fields(jitter.params) if getattr(jitter.params, f.name).varies}
    assert varied == {"link_jitter_s"}
    draws = np.array([draw_sample(jitter, i).as_dict()["link_jitter_s"] for i in range(jitter.samples)])
    assert draws.min() >= 0.0 and draws.max() < 0.0015 and np.ptp(draws) > 0.001
    # the default spec keeps a link without jitter; a fixed parameter draws nothing, so the other parameters
    # and the noise seed of every sample are what they are with any fixed jitter
    default = specs["default"]
    assert {draw_sample(default, i).as_dict()["link_jitter_s"] for i in range(20)} == {0.0}
    fixed = Dist(DistKind.FIXED, value=0.001)
    other = dataclasses.replace(default, params=dataclasses.replace(default.params, link_jitter_s=fixed))
    for i in range(20):
        a, b = draw_sample(default, i), draw_sample(other, i)
        assert a.seed == b.seed
        assert [kv for kv in a.values if kv[0] != "link_jitter_s"] == [
            kv for kv in b.values if kv[0] != "link_jitter_s"
        ]


def test_sample_depends_only_on_spec_seed_and_index() -> None:
    spec = load_spec(DEFAULT_SPEC)
    a = draw_sample(spec, 7)
    assert draw_sample(spec, 7) == a  # same (spec, seed, index)
    assert draw_sample(dataclasses.replace(spec, samples=3), 7) == a  # not on the count
    assert draw_sample(spec, 8) != a
    assert draw_sample(dataclasses.replace(spec, seed=2), 7) != a
    assert [n for n, _ in a.values] == list(column_names(spec.params))


def test_samples_follow_their_distributions() -> None:
    spec = load_spec(DEFAULT_SPEC)
    draws = [draw_sample(spec, i).as_dict() for i in range(400)]
    ix = np.array([d["inertia_scale_x"] for d in draws])
    assert ix.min() >= 0.7 and ix.max() < 1.3
    assert abs(ix.mean() - 1.0) < 0.03  # uniform mean, σ/√n ≈ 0.009
    delay = {d["actuator_delay_samples"] for d in draws}
    assert delay == {0.0, 1.0}
    off = np.array([d["harmonic_phase_offset_rad_r2"] for d in draws])
    assert abs(float(np.std(off)) - 0.3) < 0.04 and np.all(np.abs(off) <= 1.0)
    seeds = {draw_sample(spec, i).seed for i in range(400)}
    assert len(seeds) == 400


def test_apply_sample_changes_exactly_the_named_fields() -> None:
    plan = plan_for("tracked", "vib_w500", 4.0)
    base = sitl_config_for(plan, _nominal(), "tracked")
    v = _nominal() | {
        "inertia_scale_x": 1.3,
        "actuator_lag_scale": 0.8,
        "actuator_delay_samples": 1.0,
        "harmonic_amplitude_scale_r2": 1.5,
        "harmonic_phase_offset_rad_r3": 0.25,
        "second_harmonic_amplitude_n_r4": 0.02,
        "imbalance_torque_roll_nm": 0.01,
        "sensor_noise_scale": 2.0,
        "payload_mass_kg": 0.2,
        "link_jitter_s": 0.0027,
    }
    cfg = sitl_config_for(plan, v, "tracked")
    assert cfg.autopilot.link_jitter_s == 0.0027 and base.autopilot.link_jitter_s == 0.0
    assert cfg.airframe.inertia_kg_m2 == pytest.approx((0.026, 0.02, 0.04), rel=1e-12)
    assert cfg.airframe.motor_time_constant_s == pytest.approx(0.008, rel=1e-12)
    assert cfg.autopilot.actuator_delay_s == pytest.approx(plan.config.loop_period_s, rel=1e-12)
    first = {h.rotor: h for h in cfg.harmonics if h.order == 1}
    assert first[2].amplitude_n == pytest.approx(0.15, rel=1e-12)
    assert first[3].phase_rad == pytest.approx(math.pi + 0.25, rel=1e-12)
    second = [h for h in cfg.harmonics if h.order == 2]
    assert [(h.rotor, h.amplitude_n) for h in second] == [(4, 0.02)]
    assert cfg.disturbance.torque_nm == pytest.approx((0.014, 0.0, 0.0), rel=1e-12)
    assert cfg.sensors.gyro_noise_rad_s == pytest.approx(2 * base.sensors.gyro_noise_rad_s, rel=1e-12)
    assert cfg.payload.mass_kg == 0.2
    assert cfg.sim == base.sim and cfg.actuator == base.actuator
    # the variant that flies on a delayed plant adds its own delay to the sample's
    matched = sitl_config_for(plan_for("tracked_d1_matched", "vib_w500", 4.0), v, "tracked_d1_matched")
    assert matched.autopilot.actuator_delay_s == pytest.approx(2 * plan.config.loop_period_s, rel=1e-12)


def _nominal() -> dict[str, float]:
    spec = load_spec(DEFAULT_SPEC)
    nominal = dataclasses.replace(spec, params=type(spec.params)())
    return draw_sample(nominal, 0).as_dict()


def test_nominal_sample_is_the_scenario_airframe() -> None:
    plan = plan_for("pi", "vib_w500", 4.0)
    air = (plan.scenario_path.parent / plan.scenario.plant.airframe).resolve()
    assert apply_sample(load_sitl_config(air), _nominal(), 0.002) == load_sitl_config(air)


def test_sitl_toml_round_trip_and_replay_files(tmp_path: Path) -> None:
    spec = load_spec(DEFAULT_SPEC)
    s = draw_sample(spec, 5)
    plan = plan_for("tracked", "vib_w500", 4.0)
    cfg = sitl_config_for(plan, s.as_dict(), "tracked")
    p = tmp_path / "x.toml"
    p.write_text(toml_text(config_to_dict(cfg)))
    assert load_sitl_config(p) == cfg
    task = FlightTask("vib_w500/tracked/5", "tracked", "vib_w500", 4.0, 5, s.seed, s.values, Mode.INPROCESS)
    cmd = write_replay(task, tmp_path / "replay")
    assert cmd.split()[:2] == ["asd-mav", "sim"] and f"--seed {s.seed}" in cmd
    loaded = load_companion_config(tmp_path / "replay" / "companion.toml")
    assert loaded.controller_path == plan.controller_path
    sc = load_scenario(loaded.scenario_path)
    assert sc.duration_s == 4.0
    assert sc.plant.payload_kg == pytest.approx(cfg.payload.mass_kg, rel=1e-12)
    assert load_sitl_config(loaded.scenario_path.parent / sc.plant.airframe) == cfg


def test_table_keeps_each_key_once_and_compacts(tmp_path: Path) -> None:
    t = ResultTable(tmp_path)
    rows = [
        {"key": f"s/pi/{i}", "controller": "pi", "scenario": "s", "sample": i, "seed": 3, "x": 1, "ok": True}
        for i in range(3)
    ]
    for r in rows:
        t.add(r)
    t.add(rows[1] | {"x": 99})  # the same flight again (e.g. a crash between compacting and cleaning)
    assert t.keys() == {"s/pi/0", "s/pi/1", "s/pi/2"}
    got = t.read().to_pylist()
    assert [r["sample"] for r in got] == [0, 1, 2]
    assert len({r["key"] for r in got}) == 3
    table = t.compact({"extra": [1.0, 2.0, 3.0]})
    assert table.num_rows == 3 and len(list(t.path.glob("*.parquet"))) == 1
    assert ResultTable(tmp_path).read().column("extra").to_pylist() == [1.0, 2.0, 3.0]
    assert ResultTable(tmp_path).read().column("x").type.id == table.column("x").type.id  # float64


def test_wilson_interval_against_known_values() -> None:
    lo, hi = wilson(8, 10)
    assert (lo, hi) == pytest.approx((0.4902, 0.9433), abs=1e-4)  # standard table values
    assert wilson(0, 20)[0] == 0.0 and 0.16 < wilson(0, 20)[1] < 0.17
    assert all(math.isnan(v) for v in wilson(0, 0))


def test_prcc_finds_the_parameter_that_matters() -> None:
    rng = np.random.default_rng(4)
    x = rng.uniform(size=(300, 3))
    y = -5.0 * x[:, 1] + 0.3 * rng.normal(size=300)  # only column 1 matters, negatively
    c = prcc(x, y)
    assert c[1] < -0.95
    assert abs(c[0]) < 0.15 and abs(c[2]) < 0.15


def test_sensitivity_falls_back_to_the_marginal_correlation_with_few_rows() -> None:
    rng = np.random.default_rng(5)
    x = rng.uniform(size=(12, 6))
    y = 2.0 * x[:, 3]
    coef, partial = sensitivity(x, y)
    assert not partial and coef[3] == pytest.approx(1.0, abs=1e-12)  # monotone: rank correlation 1
    assert sensitivity(rng.uniform(size=(40, 6)), rng.uniform(size=40))[1]


def test_line_relative_to_pi_on_the_same_sample() -> None:
    rows = [
        {"controller": "pi", "scenario": "s", "sample": 0, "vib_late_rad_s": 1e-2},
        {"controller": "tracked", "scenario": "s", "sample": 0, "vib_late_rad_s": 1e-3},
        {"controller": "tracked", "scenario": "s", "sample": 1, "vib_late_rad_s": 1e-3},
    ]
    rel = line_db_vs_pi(rows)
    assert rel[0] == pytest.approx(0.0, abs=1e-12)
    assert rel[1] == pytest.approx(-20.0, abs=1e-9)
    assert math.isnan(rel[2])  # no pi flight on sample 1


def test_a_line_under_its_floor_counts_as_the_floor_in_what_the_flights_show() -> None:
    def row(ctrl: str, sample: int, late: float, floor: float) -> dict[str, object]:
        return {
            "controller": ctrl, "scenario": "s", "sample": sample, "vib_late_rad_s": late,
            "vib_floor_rad_s": floor, "outcome": "completed", "stable": True, "rms_tilt_error_deg": 0.1,
        }  # fmt: skip

    rows = [
        row("pi", 0, 1e-2, 1e-4),
        row("pi", 1, 1e-2, 1e-4),
        row("tracked", 0, 1e-4, 9e-4),  # fit 40 dB below pi's, but under its own floor: shows 20.9 dB
        row("tracked", 1, 5e-4, 1e-4),  # fit above its floor: 26 dB shown
    ]
    shown = line_bound_db_vs_pi(rows)
    assert shown[2] == pytest.approx(20 * math.log10(9e-4 / 1e-2), abs=1e-9)
    assert shown[3] == pytest.approx(20 * math.log10(5e-4 / 1e-2), abs=1e-9)
    (tr,) = summarize(rows, [])
    assert tr.controller == "tracked" and tr.under_floor == 1
    assert (tr.goal_met, tr.shown_met) == (2, 2)
    rows[2]["vib_floor_rad_s"] = 2e-3  # now its floor leaves 14 dB shown
    (tr,) = summarize(rows, [])
    assert (tr.goal_met, tr.shown_met, tr.p_shown) == (2, 1, 0.5)
    assert tr.shown_ci == pytest.approx(wilson(1, 2))


def test_the_summary_counts_tilt_beyond_pis_and_lists_the_worst_to_fly_again(tmp_path: Path) -> None:
    spec = load_spec(SWEEPS_DIR / "jitter.toml")
    base = draw_sample(spec, 0)

    def row(ctrl: str, sample: int, tilt: float) -> dict[str, object]:
        return {
            "key": f"vib_w500/{ctrl}/{sample}", "controller": ctrl, "scenario": "vib_w500", "sample": sample,
            "seed": 1000 + sample, "mode": "inprocess", "outcome": "completed", "stable": True, "problem": "",
            "rms_tilt_error_deg": tilt, "vib_late_rad_s": 1e-3 if ctrl == "tracked" else 1e-2,
            "vib_floor_rad_s": 1e-4, **dict(base.values),
        }  # fmt: skip

    tilts = [0.9, 1.0, 1.05, 1.2, 1.5]  # tracked ÷ pi on samples 0..4: two beyond 1.1×
    rows = [row("pi", i, 0.1) for i in range(5)] + [row("tracked", i, 0.1 * t) for i, t in enumerate(tilts)]
    rows.append(row("tracked", 5, 0.3))  # no pi flight on sample 5: not compared
    (tr,) = summarize(rows, ["link_jitter_s"])
    assert tr.tilt_vs_pi == pytest.approx(tilts, rel=1e-12) and tr.tilt_harm == 2
    text = write_summary(spec, rows, tmp_path).read_text()
    tilt = text.split("## Tilt against pi")[1].split("## Worst samples")[0]
    assert "| tracked | 5 | 1.050 |" in tilt and "| 2 | 0.400 |" in tilt
    first = tilt.split("\n- `")[1]  # the first entry, with its parameters and command
    assert first.startswith("vib_w500/tracked/4`: 1.500× pi's RMS tilt") and "--seed 1004" in first
    assert (tmp_path / "replay" / "vib_w500-tracked-4" / "companion.toml").is_file()


def test_resuming_a_table_drawn_with_another_seed_is_refused(tmp_path: Path) -> None:
    """``--seed`` draws another set of samples under the same keys: a resume into a table of the other seed
    would mix two sweeps, so it is refused before anything is flown, naming the option."""
    from asd_mav.errors import AsdMavError
    from asd_mav.sweep.run import SweepOptions, run_sweep, tasks_for

    spec = load_spec(write(tmp_path, ""))
    opts = SweepOptions(tmp_path / "out", samples=1, resume=True, progress=False)
    first = tasks_for(spec, opts)[0]
    other = tasks_for(dataclasses.replace(spec, seed=spec.seed + 1), opts)[0]
    assert first.key == other.key and first.seed != other.seed
    ResultTable(opts.out_dir).add({"key": first.key, "sample": 0, "seed": other.seed, "outcome": "completed"})
    with pytest.raises(AsdMavError, match=r"another seed.*--seed") as err:
        run_sweep(spec, opts)
    assert first.key in str(err.value) and str(other.seed) in str(err.value)


def test_the_seed_option_names_itself_when_bad(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from asd_mav.cli import main

    rc = main(["sweep", str(write(tmp_path, "")), "--seed", "-1", "--out", str(tmp_path / "o")])
    assert rc != 0 and "--seed: must be >= 0, got -1" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
