"""The ``/controller`` record of every step, kept on the loop as a row of plain values and built where the
log writes: a lockstep flight logged by a writer process holds one record a step, each equal to the same
flight's logged inline (the row crossed the pipe as marshal wrote it), for torque and rate setpoints."""

from __future__ import annotations

import dataclasses
import marshal
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from asd_mav.companion.app import Outcome
from asd_mav.companion.record import ControlStep, controller_row
from asd_mav.companion.sequence import References
from asd_mav.companion.setup import make_plan
from asd_mav.companion.sim import SimOptions, run_sim, with_duration
from asd_mav.control import AXES, AttitudeCommand
from asd_mav.control.types import axis_internals
from asd_mav.link import ImuSample
from asd_mav.mcaplog import process as P
from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.controller import INTERNAL_VECTORS, controller_payload
from asd_mav.mcaplog.mavlink import datagrams_records
from asd_mav.mcaplog.process import MARSHAL_VERSION
from asd_mav.mcaplog.reader import load_topics

pytestmark = pytest.mark.timeout(300)

#: set by the wall clock, so not the same in two flights
WALL_FIELDS = ("latency_us", "hold_us", "deadline_miss", "_wall_ns")


@pytest.mark.parametrize(
    ("controller", "output", "kind"),
    [("tracked", "actuator", "torque_cmd_nm"), ("px4pid", "rates", "rate_cmd_rad_s")],
)
def test_a_process_written_flight_logs_every_steps_record_as_the_inline_one(
    tmp_path: Path, controller: str, output: str, kind: str
) -> None:
    base = with_duration(make_plan(controller=controller, output=output, scenario="vib_w500"), 1.5)
    cols, dropped = {}, {}
    for writer in ("inline", "process"):
        plan = dataclasses.replace(base, config=dataclasses.replace(base.config, log_writer=writer))
        res = run_sim(plan, SimOptions(tmp_path / writer, seed=5))
        assert res.companion.outcome is Outcome.COMPLETED, res.companion.text
        assert res.log_error is None
        data = load_topics(res.companion_log, {T.CONTROLLER: None, T.EVENTS: ["kind"]})
        assert data.complete
        cols[writer] = data.topic(T.CONTROLLER)
        dropped[writer] = "log_dropped" in set(data.topic(T.EVENTS)["kind"])
    inline, process = cols["inline"], cols["process"]  # an inline log drops nothing: one record a step
    assert len(inline["t_ns"]) > 1000 and not dropped["inline"]
    # a writer process starved of CPU (a busy machine) may drop, and says so; it never drops unsaid
    assert len(process["t_ns"]) == len(inline["t_ns"]) or dropped["process"]
    keep = np.isin(inline["t_ns"], process["t_ns"])
    assert keep.sum() == len(process["t_ns"]) > 0
    assert set(process) == set(inline) >= set(T.CONTROLLER_FIELDS) - {"torque_cmd_nm", "rate_cmd_rad_s"}
    for name in set(inline) - set(WALL_FIELDS):
        np.testing.assert_array_equal(process[name], inline[name][keep], err_msg=name)
    assert np.isfinite(process[kind]).all() and np.abs(process[kind]).max() > 0
    assert np.all(process["latency_us"] > 0) and np.all(process["hold_us"] >= 0)


def test_the_writer_process_builds_the_companions_records_without_importing_the_control_code() -> None:
    """The writer process imports a builder's module when it first meets it: a module that pulls in the
    control code (scipy, python-control: ≈ 1.5 s) would stall it while the loop's pipe fills, and drop."""
    code = (
        "import sys\n"
        "from asd_mav.mcaplog.process import resolve\n"
        "from asd_mav.mcaplog.writer import writer_process_main\n"
        f"resolve({P.callable_name(controller_payload)!r}), resolve({P.callable_name(datagrams_records)!r})\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('scipy', 'control')"
        " or m.startswith(('asd_mav.control', 'asd_mav.companion'))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_a_row_survives_the_pipes_marshal_with_every_value_of_its_record() -> None:
    """The row marshals (a value marshal cannot write would drop the record) and gives the same record."""
    imu = ImuSample(time_us=2_000, rate_rad_s=(0.1, -0.2, 0.3), accel_m_s2=(0.0, 0.0, -9.8))
    internals = {"y_roll": 1.5, "u_pitch": -2.0, "harmonic_gain": 0.25, "omega0_rad_s": 500.0}
    for torque, rates in (((0.01, 0.02, 0.03), None), (None, (0.4, 0.5, 0.6))):
        cmd = AttitudeCommand(torque, rates, (True, False, False), internals)
        ref = References(0.1, 0.2, 0.3, 0.5)
        step = ControlStep(2_000, 0.002, (0.01, -0.02, 0.5), imu, cmd, ref, None, skipped=2, hold_ns=40_000)
        row = controller_row(
            step,
            mode="scenario",
            altitude_m=1.0,
            altitude_ref_m=1.2,
            thrust_norm=0.45,
            latency_ns=2_500_000,
            period_ns=2_000_000,
        )
        rec = controller_payload(marshal.loads(marshal.dumps(row, MARSHAL_VERSION)))
        assert rec == controller_payload(row)
        assert rec["y"] == [1.5, 0.0, 0.0] and rec["u"] == [0.0, -2.0, 0.0] and rec["harmonic_gain"] == 0.25
        assert rec["rotor_speed_rad_s"] == 0.0 and rec["delay_est_us"] is None
        assert rec["latency_us"] == 2500.0 and rec["deadline_miss"] is True and rec["hold_us"] == 40.0
        assert ("torque_cmd_nm" in rec) is (torque is not None)
        assert ("rate_cmd_rad_s" in rec) is (rates is not None)
        assert set(rec) <= set(T.CONTROLLER_FIELDS)


def test_the_logged_vectors_of_internals_are_the_controllers_own_per_axis() -> None:
    """``/controller``'s y, d_l, u, u_sat are the controller's ``<name>_<axis>`` internals, axis by axis."""
    signals = [SimpleNamespace(y=k + 0.1, dl=k + 0.2, u=k + 0.3, u_sat=k + 0.4) for k in range(3)]
    internals = axis_internals(*signals)
    assert {k for keys in INTERNAL_VECTORS.values() for k in keys} == set(internals)
    for name, keys in INTERNAL_VECTORS.items():
        assert [internals[k] for k in keys] == [getattr(s, "dl" if name == "d_l" else name) for s in signals]
        assert keys == tuple(f"{name}_{a}" for a in AXES)
