"""The cancellation supervisor as the companion logs it: a ``tracked`` flight (in process, lockstep ordering)
on a SITL whose autopilot applies every actuator setpoint two periods late — a delay the design does not
have, whose band-pass loop runs away — logs the supervisor's verdicts as ``harmonic`` events and its gain in
``/controller``, and ends with the branch faded out; behind a link whose jitter the companion cannot measure,
the sharp-band comparison takes out a branch that shakes the body and tracked holds pi's tilt."""

from __future__ import annotations

from itertools import pairwise
from pathlib import Path

import numpy as np

from asd_mav.control.supervisor import (
    REASON_LOW_BAND,
    REASON_OK,
    REASON_PROBE_NOISE,
    REASON_RUNAWAY,
    REASONS,
)
from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.reader import load_topics
from asd_mav.sweep.flight import FlightTask, Mode, fly_task, plan_for, sitl_config_for
from asd_mav.sweep.inprocess import fly_inprocess
from asd_mav.sweep.sample import draw_sample
from asd_mav.sweep.spec import DEFAULT_SPEC, load_spec


def test_a_runaway_branch_is_logged_as_an_event_and_its_gain_goes_to_zero(tmp_path: Path) -> None:
    plan = plan_for("tracked", "vib_w500", 4.0)
    values = draw_sample(load_spec(DEFAULT_SPEC), 0).as_dict()
    values["actuator_delay_samples"] = 2  # two periods the design does not assume
    r = fly_inprocess(plan, sitl_config_for(plan, values, "tracked"), 0, tmp_path, keep_logs=True)
    assert r.companion_log is not None
    assert r.companion.outcome.value == "completed", r.companion.text  # and it landed within the limits
    data = load_topics(r.companion_log, {T.EVENTS: ["kind", "text"], T.CONTROLLER: ["harmonic_gain"]})
    ev = data.topic(T.EVENTS)
    texts = [str(t) for k, t in zip(ev["kind"], ev["text"], strict=True) if k == "harmonic"]
    assert texts and texts[0] == REASONS[REASON_OK]  # the first verdict: on
    assert REASONS[REASON_RUNAWAY] in texts  # then off, with the reason named
    assert all(a != b for a, b in pairwise(texts))  # one event per change
    gain = np.asarray(data.topic(T.CONTROLLER)["harmonic_gain"], float)
    assert np.all((gain >= 0.0) & (gain <= 1.0))
    assert gain[0] == 1.0 and gain[-1] == 0.0


def test_behind_a_jitter_it_cannot_measure_the_branch_is_found_by_the_sharp_band_and_tracked_holds_pi(
    tmp_path: Path,
) -> None:
    """A sample of the default uncertainty behind a link whose 0.39 ms of jitter a leg the companion does not
    measure (lockstep: no delay to see), with little sensor noise: flown on, the cancelling torque's timing
    error made tracked's RMS tilt 1.6× pi's while the first comparison's suspicion stayed below its threshold.
    The sharp band finds it (logged), the energy off confirms it, and tracked's tilt is within
    1.1× pi's."""
    s = draw_sample(load_spec(DEFAULT_SPEC.parent / "default_jitter.toml"), 164)
    rows = {}
    for ctrl in ("pi", "tracked"):
        key = f"vib_w500/{ctrl}/164"
        out = str(tmp_path)
        task = FlightTask(key, ctrl, "vib_w500", 6.0, 164, s.seed, s.values, Mode.INPROCESS, True, out)
        rows[ctrl] = row = fly_task(task)
        assert row["outcome"] == "completed", row["problem"]
    assert 0.3e-3 < dict(s.values)["link_jitter_s"] < 0.5e-3
    assert float(rows["tracked"]["rms_tilt_error_deg"]) <= 1.1 * float(rows["pi"]["rms_tilt_error_deg"])
    log = next(Path(str(rows["tracked"]["logs"])).glob("*companion.mcap"))
    ev = load_topics(log, {T.EVENTS: ["kind", "text"]}).topic(T.EVENTS)
    texts = [str(t) for k, t in zip(ev["kind"], ev["text"], strict=True) if k == "harmonic"]
    assert texts[:3] == [REASONS[c] for c in (REASON_OK, REASON_PROBE_NOISE, REASON_LOW_BAND)]
