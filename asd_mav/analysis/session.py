"""Analysis of one session log (companion or SITL), optionally against a second one.

``analyze_session(path, rotor_freq_hz=None, compare=None) -> SessionReport`` is the library call behind
``asd-mav analyze`` and the summary of ``asd-mav sim``. Signals come from the log's topics:

- measured (companion log): ``/mavlink/in/ATTITUDE`` (angles, rad), ``/mavlink/in/HIGHRES_IMU`` (gyro, rad/s),
  rotor telemetry ``/mavlink/in/ESC_TELEMETRY_1_TO_4`` (rpm), controller internals ``/controller``;
- true (SITL log): ``/sitl/truth`` (euler_rad, rate_rad_s, rotor_speed_rad_s), counters ``/sitl/stats``;
- both: ``/events``.

Sample times are publish times (vehicle/simulated ns since boot), never wall time. Only input the companion
accepted is analysed: received messages whose logged ``_verdict`` is not ``accepted`` (and IMU samples it
rejected later, by ``time_outlier`` events) are dropped and counted in ``SessionData.rejected``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from asd_mav.analysis.metrics import (
    Stats,
    StepResponse,
    control_effort,
    loop_delay,
    rms,
    settled_mask,
    step_responses,
)
from asd_mav.analysis.spectrum import (
    Spectrum,
    UniformSeries,
    attenuation_db,
    harmonic_amplitudes,
    uniform,
    welch_psd,
)
from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.reader import LogData, LogReadError, load_topics

AXES = ("roll", "pitch", "yaw")
N_HARMONICS = 3
#: a vibration line is reported only where its power in the band exceeds the noise floor's there this often
LINE_SNR_MIN = 10.0

#: topics and fields the analysis reads (everything else in the log is skipped without decoding)
SESSION_TOPICS: dict[str, list[str] | None] = {
    T.SITL_TRUTH: ["euler_rad", "rate_rad_s", "rotor_speed_rad_s"],
    T.IN_ATTITUDE: ["roll", "pitch", "yaw", T.VERDICT_FIELD],
    T.IN_HIGHRES_IMU: ["xgyro", "ygyro", "zgyro", "time_usec", T.VERDICT_FIELD],
    T.IN_ESC: ["rpm", T.VERDICT_FIELD],
    # (loop dt comes from the publish times, which are the sample times the controller's dt_s is taken from)
    T.CONTROLLER: ["angle_error_rad", "ref_rad", "u", "latency_us", "deadline_miss"],
    T.EVENTS: ["kind", "text", "fields"],
    T.OUTCOME: None,
    T.SITL_STATS: None,
    T.SITL_APPLIED: ["delay_us", "answers_us"],
    T.mavlink_topic("in", "*"): [T.VERDICT_FIELD],  # every other input: counted when rejected
}
#: numeric fields the signals are built from: a log where they hold anything else is not ours
NUMERIC_FIELDS: dict[str, tuple[str, ...]] = {
    T.SITL_TRUTH: ("euler_rad", "rate_rad_s", "rotor_speed_rad_s"),
    T.IN_ATTITUDE: ("roll", "pitch", "yaw"),
    T.IN_HIGHRES_IMU: ("xgyro", "ygyro", "zgyro"),
    T.IN_ESC: ("rpm",),
    T.CONTROLLER: ("angle_error_rad", "ref_rad", "u", "latency_us"),
}
#: fields read in a second pass only when the first pass lacks what they stand in for (parsing is the cost)
FALLBACK_FIELDS: dict[str, list[str]] = {
    T.IN_ATTITUDE: ["rollspeed", "pitchspeed", "yawspeed"],  # no HIGHRES_IMU
    T.CONTROLLER: ["torque_cmd_nm", "rate_cmd_rad_s", "omega0_rad_s", "rotor_speed_rad_s"],  # no u / rpm
}


@dataclass(frozen=True, slots=True)
class Signals:
    """Attitude signals of one source ("true" or "measured"): angles (rad) and body rates (rad/s)."""

    source: str
    angle: dict[str, UniformSeries]
    rate: dict[str, UniformSeries]
    angle_psd: dict[str, Spectrum]
    rate_psd: dict[str, Spectrum]


@dataclass(frozen=True, slots=True)
class SessionData:
    """A loaded session: the raw columns and the derived uniform signals, for metrics and plots."""

    path: str
    log: LogData
    signals: dict[str, Signals]  #: by source, "true" and/or "measured"
    kind: str  #: "sitl", "companion", "both" or "unknown"
    #: received messages left out of the analysis: "TOPIC: verdict" -> count
    rejected: dict[str, int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()  #: topics or fields ignored (not JSON, not numbers)


@dataclass(frozen=True, slots=True)
class SessionReport:
    """Metrics of one session (units in the names; angles in degrees). ``to_dict()`` gives JSON."""

    path: str
    kind: str
    duration_s: float
    message_counts: dict[str, int]
    problem: str | None
    rotor_freq_hz: float | None
    rotor_freq_source: str
    #: source ("true"/"measured") -> "angle_deg"/"rate_deg_s" -> axis -> amplitudes at k·f_rotor, k = 1..3
    harmonics: dict[str, dict[str, dict[str, list[float]]]]
    #: per axis at the rotor frequency, from ``vibration_source``: roll_deg, pitch_deg, roll_rate_deg_s, ...
    vibration_amplitude: dict[str, float]
    vibration_source: str | None
    rms_attitude_error_deg: dict[str, float]
    rms_reference: str
    steps: list[StepResponse]
    control_effort: dict[str, float]
    latency_us: dict[str, float | int]
    loop_dt_ms: dict[str, float | int]
    deadline_misses: int
    event_counts: dict[str, int]
    sitl_stats: dict[str, float]
    rejected_inputs: int
    compare_path: str | None = None
    attenuation_db: dict[str, float] | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    #: how the flight ended (kind, text, exit_code, phase, sim_time_s); {} when the log has no record
    outcome: dict[str, Any] = field(default_factory=dict)
    rejected_by_reason: dict[str, int] = field(default_factory=dict)  #: "MSG: verdict" -> messages left out
    scenario_start_s: float | None = None  #: step times count from here (s since boot)
    #: the SITL's sample-to-applied delay of every setpoint (``/sitl/applied``; :func:`metrics.loop_delay`)
    loop_delay: dict[str, float | int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN becomes None; a vibration line not above the noise floor is "≤ floor")."""
        d = {name: getattr(self, name) for name in self.__dataclass_fields__}
        d["steps"] = [s.to_dict() for s in self.steps]
        d["vibration_amplitude"] = {k: _floor(v) for k, v in self.vibration_amplitude.items()}
        d["harmonics"] = {
            src: {kind: {a: [_floor(x) for x in xs] for a, xs in ax.items()} for kind, ax in h.items()}
            for src, h in self.harmonics.items()
        }
        return _json_clean(d)


#: what a line not resolved above the spectrum's noise floor is reported as (never 0 or null)
BELOW_FLOOR = "≤ floor"


def _floor(v: float) -> float | str:
    return BELOW_FLOOR if isinstance(v, float) and v == 0.0 else v


def amplitude_text(v: Any, unit: str) -> str:
    """A vibration amplitude for people: "≤ floor" (no line resolved), "-" (none computed) or the number."""
    if v == BELOW_FLOOR or (isinstance(v, float) and v == 0.0):
        return BELOW_FLOOR
    if isinstance(v, int | float) and math.isfinite(v):
        return f"{v:.3g} {unit}"
    return "-"


def _json_clean(v: Any) -> Any:
    if isinstance(v, float | np.floating):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, Mapping):
        return {str(k): _json_clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_clean(x) for x in v]
    return v


def load_session(source: str | Path | IO[bytes], *, progress: bool = False) -> SessionData:
    """Read the topics the analysis needs, keep the accepted input only, and build uniform attitude signals
    and their spectra. LogReadError for a log with none of the topics an asd-mav session has."""
    start = None if isinstance(source, str | Path) else source.tell()
    log = load_topics(source, SESSION_TOPICS, progress=progress)
    notes = _drop_foreign(log)
    _second_pass(source, log, start)
    rejected = accepted_only(log)
    signals: dict[str, Signals] = {}
    truth = log.topic(T.SITL_TRUTH)
    if len(truth.get("t_pub_ns", ())) > 1 and "euler_rad" in truth and "rate_rad_s" in truth:
        t = truth["t_pub_ns"]
        signals["true"] = _signals(
            "true",
            t,
            {a: truth["euler_rad"][:, i] for i, a in enumerate(AXES)},
            t,
            {a: truth["rate_rad_s"][:, i] for i, a in enumerate(AXES)},
        )
    att = log.topic(T.IN_ATTITUDE)
    imu = log.topic(T.IN_HIGHRES_IMU)
    if len(att.get("t_pub_ns", ())) > 1 and "roll" in att:
        angles = {a: att[a] for a in AXES}
        if len(imu.get("t_pub_ns", ())) > 1 and "xgyro" in imu:
            rt, rates = (
                imu["t_pub_ns"],
                {a: imu[g] for a, g in zip(AXES, ("xgyro", "ygyro", "zgyro"), strict=True)},
            )
        else:
            rt, rates = att["t_pub_ns"], {a: att[a + "speed"] for a in AXES}
        signals["measured"] = _signals("measured", att["t_pub_ns"], angles, rt, rates)
    if "true" in signals and T.CONTROLLER in log.topics:
        kind = "both"
    elif "true" in signals:
        kind = "sitl"
    elif T.CONTROLLER in log.topics or "measured" in signals:
        kind = "companion"
    else:
        kind = "unknown"
    if kind == "unknown" and T.OUTCOME not in log.topics:
        found = sorted(log.channels)
        raise LogReadError(
            f"{log.path}: not an asd-mav session log: none of its topics is one the analysis reads "
            f"({', '.join(found[:8]) or 'no channels'}{' …' if len(found) > 8 else ''})"
            + (f"; {'; '.join(notes)}" if notes else "")
        )
    return SessionData(log.path, log, signals, kind, rejected, tuple(notes))


def _drop_foreign(log: LogData) -> list[str]:
    """Leave out topics whose messages are not JSON or whose signal fields are not numbers; say which."""
    notes = [f"{t}: message encoding {e!r}, not JSON: ignored" for t, e in log.foreign.items()]
    for topic, names in NUMERIC_FIELDS.items():
        cols = log.topics.get(topic)
        if cols is None:
            continue
        bad = [k for k in names if k in cols and cols[k].dtype.kind not in "fiub"]
        if bad:
            notes.append(
                f"{topic}: field {bad[0]} holds {cols[bad[0]].dtype.kind!r}-kind values, not numbers: ignored"
            )
            del log.topics[topic]
    return notes


def accepted_only(log: LogData) -> dict[str, int]:
    """Drop, in place, received messages the companion did not accept (their ``_verdict``) and the IMU
    samples it rejected afterwards (``time_outlier`` events); the dropped counts, "TOPIC: verdict" -> n."""
    out: dict[str, int] = {}
    for topic, cols in log.topics.items():
        v = cols.get(T.VERDICT_FIELD)
        if v is None or not len(v) or v.dtype.kind not in "UO":
            continue  # (a log that does not judge its input: a SITL log, a synthetic one)
        verdicts = np.asarray([x if isinstance(x, str) else T.ACCEPTED for x in v.tolist()], dtype=str)
        keep = verdicts == T.ACCEPTED
        if topic == T.IN_HIGHRES_IMU and "time_usec" in cols:
            keep &= ~np.isin(np.asarray(cols["time_usec"]), _outlier_stamps(log))
            verdicts = np.where(verdicts == T.ACCEPTED, "future_time (found later)", verdicts)
        if keep.all():
            continue
        names, counts = np.unique(verdicts[~keep], return_counts=True)
        msg = topic.rsplit("/", 1)[-1]
        msg = "UNKNOWN_* (ids not in the dialect)" if msg.startswith("UNKNOWN_") else msg
        for name, n in zip(names.tolist(), counts.tolist(), strict=True):
            out[f"{msg}: {name}"] = out.get(f"{msg}: {name}", 0) + int(n)
        log.topics[topic] = {k: c[keep] for k, c in cols.items()}
    return out


def _outlier_stamps(log: LogData) -> np.ndarray:
    ev = log.topic(T.EVENTS)
    if "kind" not in ev or "fields" not in ev:
        return np.zeros(0, np.int64)
    stamps = [
        f.get("time_usec")
        for k, f in zip(ev["kind"].tolist(), ev["fields"].tolist(), strict=True)
        if k == "time_outlier" and isinstance(f, dict) and isinstance(f.get("time_usec"), int)
    ]
    return np.asarray(stamps, np.int64)


def _second_pass(source: str | Path | IO[bytes], log: LogData, start: int | None) -> None:
    """Read the fallback fields that this log needs (no gyro, no u, no rotor telemetry) and merge them."""
    t = log.topics
    want: dict[str, list[str]] = {}
    if T.IN_ATTITUDE in t and T.IN_HIGHRES_IMU not in t:
        want[T.IN_ATTITUDE] = FALLBACK_FIELDS[T.IN_ATTITUDE]
    ctrl = t.get(T.CONTROLLER)
    no_rpm = "rpm" not in t.get(T.IN_ESC, {}) and T.SITL_TRUTH not in t
    if ctrl is not None and ("u" not in ctrl or no_rpm):
        want[T.CONTROLLER] = FALLBACK_FIELDS[T.CONTROLLER]
    if not want:
        return
    if not isinstance(source, str | Path):
        source.seek(start or 0)
    extra = load_topics(source, want)
    for topic, cols in extra.topics.items():
        n = len(t[topic]["t_pub_ns"])
        t[topic].update({k: v[:n] for k, v in cols.items() if k not in ("t_log_ns", "t_pub_ns")})


def _signals(
    source: str,
    t_angle: np.ndarray,
    angle: Mapping[str, np.ndarray],
    t_rate: np.ndarray,
    rate: Mapping[str, np.ndarray],
) -> Signals:
    ua = {a: uniform(t_angle, angle[a]) for a in AXES}
    ur = {a: uniform(t_rate, rate[a]) for a in AXES}
    return Signals(
        source,
        ua,
        ur,
        {a: welch_psd(s.x, s.fs_hz) for a, s in ua.items() if len(s.x) > 16 and np.isfinite(s.fs_hz)},
        {a: welch_psd(s.x, s.fs_hz) for a, s in ur.items() if len(s.x) > 16 and np.isfinite(s.fs_hz)},
    )


def scenario_window_s(data: SessionData) -> tuple[float, float] | None:
    """(start, end) in s since boot of the scenario phase from the companion's ``phase`` events, or None."""
    ev = data.log.topic(T.EVENTS)
    if "kind" not in ev or "text" not in ev:
        return None
    t = ev["t_pub_ns"] * 1e-9
    kinds, texts = ev["kind"].astype(str), ev["text"].astype(str)
    phase = kinds == "phase"
    start = t[phase & (texts == "scenario")]
    if not len(start):
        return None
    later = t[phase & (texts != "scenario") & (t > start[0])]
    return float(start[0]), float(later[0]) if len(later) else math.inf


def rotor_frequency(data: SessionData, given_hz: float | None = None) -> tuple[float | None, str, float]:
    """Rotor frequency (Hz), where it came from, and half its spread (Hz; the peak's width), over the
    scenario window when the log has one (take-off and landing left out), else the whole log.

    Order: ``given_hz``; ESC telemetry rpm (mean of the four rotors, median over time); SITL truth
    rotor_speed_rad_s; the controller's logged ω0 / rotor speed. Frequency = ϖ / 2π = rpm / 60.
    """
    if given_hz is not None:
        return float(given_hz), "given", 0.0
    esc = data.log.topic(T.IN_ESC)
    window = scenario_window_s(data)
    candidates: list[tuple[str, np.ndarray, np.ndarray]] = []
    if "rpm" in esc and len(esc["rpm"]):
        candidates.append(
            (
                "ESC_TELEMETRY_1_TO_4 rpm",
                esc["t_pub_ns"],
                np.asarray(esc["rpm"], float).reshape(len(esc["rpm"]), -1).mean(axis=1) / 60.0,
            )
        )
    truth = data.log.topic(T.SITL_TRUTH)
    if "rotor_speed_rad_s" in truth and len(truth["rotor_speed_rad_s"]):
        w = np.asarray(truth["rotor_speed_rad_s"], float)
        candidates.append(
            (
                "/sitl/truth rotor_speed_rad_s",
                truth["t_pub_ns"],
                w.reshape(len(w), -1).mean(axis=1) / (2 * np.pi),
            )
        )
    ctrl = data.log.topic(T.CONTROLLER)
    for key in ("rotor_speed_rad_s", "omega0_rad_s"):
        if key in ctrl and np.asarray(ctrl[key]).dtype.kind in "fi" and len(ctrl[key]):
            candidates.append(
                (f"/controller {key}", ctrl["t_pub_ns"], np.asarray(ctrl[key], float) / (2 * np.pi))
            )
    for name, t_ns, f in candidates:
        if window is not None:
            inside = (t_ns * 1e-9 >= window[0]) & (t_ns * 1e-9 <= window[1])
            if inside.any():
                f, name = f[inside], f"{name}, scenario window"
        f = f[np.isfinite(f) & (f > 1.0)]
        if len(f):
            lo, mid, hi = np.percentile(f, [5, 50, 95])
            return float(mid), name, float(hi - lo) / 2.0
    return None, "none", 0.0


def analyze(
    data: SessionData,
    *,
    rotor_freq_hz: float | None = None,
    settle_s: float = 2.0,
    compare: SessionData | None = None,
) -> SessionReport:
    """Metrics of a loaded session (see :class:`SessionReport`); ``compare`` adds ``attenuation_db``."""
    log = data.log
    window = scenario_window_s(data)
    f_rot, f_src, f_spread = rotor_frequency(data, rotor_freq_hz)
    harmonics = _harmonics(data, f_rot, f_spread)
    vib_src = "true" if "true" in harmonics else ("measured" if "measured" in harmonics else None)
    vib: dict[str, float] = {}
    if vib_src is not None:
        h = harmonics[vib_src]
        for a in AXES:
            vib[f"{a}_deg"] = h["angle_deg"][a][0]
            vib[f"{a}_rate_deg_s"] = h["rate_deg_s"][a][0]

    ctrl = log.topic(T.CONTROLLER)
    t_c = ctrl.get("t_pub_ns", np.zeros(0, np.int64)) * 1e-9
    steps: list[StepResponse] = []
    rms_err: dict[str, float] = {}
    rms_ref = "none"
    if "angle_error_rad" in ctrl and len(t_c) > 1 and np.ndim(ctrl["angle_error_rad"]) == 2:
        err = np.asarray(ctrl["angle_error_rad"], float)
        meas = data.signals.get("measured")
        ref = ctrl.get("ref_rad")
        if ref is not None and np.ndim(ref) == 2 and ref.shape == err.shape:
            for i, a in enumerate(AXES):  # the companion logs its reference: measured = reference + error
                steps += step_responses(a, t_c, ref[:, i] + err[:, i], ref[:, i])
        elif meas is not None:
            for i, a in enumerate(AXES):
                s = meas.angle[a]
                tt = s.t0_s + np.arange(len(s.x)) / s.fs_hz
                y = np.interp(t_c, tt, s.x)
                steps += step_responses(a, t_c, y, y - err[:, i])
        mask = settled_mask(t_c, settle_s, steps)
        rms_err = {a: math.degrees(rms(err[mask, i])) for i, a in enumerate(AXES)}
        rms_ref = "/controller angle_error_rad (measured - reference)"
        if window is not None:  # step times count from the scenario start, as the scenario file does
            steps = [dataclasses.replace(st, t_s=st.t_s - window[0]) for st in steps]
    elif "true" in data.signals:
        sig = data.signals["true"]
        for a in AXES:
            s = sig.angle[a]
            tt = s.t0_s + np.arange(len(s.x)) / s.fs_hz
            mask = settled_mask(tt, settle_s, [])
            rms_err[a] = math.degrees(rms(s.x[mask]))
        rms_ref = "SITL truth attitude vs level (0°): this log has no reference; not a tracking error"

    effort: dict[str, float] = {}
    for key in ("u", "torque_cmd_nm", "rate_cmd_rad_s"):
        col = ctrl.get(key)
        if col is not None and col.dtype.kind in "fi" and col.ndim == 2 and len(col) > 1:
            effort = {a: control_effort(t_c, col[:, i]) for i, a in enumerate(AXES[: col.shape[1]])}
            effort["total"] = float(sum(effort.values()))
            effort_src = key
            effort_unit = _effort_unit(key, log)
            break
    else:
        effort_src = None
        effort_unit = ""

    lat = Stats.of(ctrl["latency_us"]) if "latency_us" in ctrl else Stats.of(np.zeros(0))
    if "dt_s" in ctrl:
        dts = Stats.of(np.asarray(ctrl["dt_s"], float) * 1e3)
    else:  # sample-to-sample interval of the controller steps, ms
        dts = Stats.of(np.diff(ctrl["t_pub_ns"]) * 1e-6 if len(t_c) > 1 else np.zeros(0))
    misses = int(np.count_nonzero(ctrl["deadline_miss"])) if "deadline_miss" in ctrl else 0

    ev = log.topic(T.EVENTS)
    event_counts: dict[str, int] = {}
    if "kind" in ev and len(ev["kind"]):
        kinds, counts = np.unique(ev["kind"].astype(str), return_counts=True)
        event_counts = {str(k): int(n) for k, n in zip(kinds.tolist(), counts.tolist(), strict=True)}
    stats = _last_numbers(log.topic(T.SITL_STATS))
    rejected = rejected_inputs(event_counts, stats)

    t_all = [c["t_pub_ns"] for c in log.topics.values() if len(c.get("t_pub_ns", ()))]
    duration = max((float(t[-1] - t[0]) * 1e-9 for t in t_all), default=0.0)
    atten: dict[str, float] | None = None
    if compare is not None:
        atten = attenuation(data, compare, rotor_freq_hz=rotor_freq_hz)
    return SessionReport(
        path=data.path,
        kind=data.kind,
        duration_s=duration,
        message_counts={c.topic: c.message_count for c in log.channels.values()},
        problem=log.problem,
        rotor_freq_hz=f_rot,
        rotor_freq_source=f_src,
        harmonics=harmonics,
        vibration_amplitude=vib,
        vibration_source=vib_src,
        rms_attitude_error_deg=rms_err,
        rms_reference=rms_ref,
        steps=steps,
        control_effort=effort,
        latency_us={"p50": lat.p50, "p99": lat.p99, "max": lat.max, "mean": lat.mean, "n": lat.n},
        loop_dt_ms=dts.to_dict(),
        deadline_misses=misses,
        event_counts=event_counts,
        sitl_stats=stats,
        rejected_inputs=int(max(rejected, sum(data.rejected.values()))),
        outcome=log.record("outcome") or _last_row(log.topic(T.OUTCOME)),
        rejected_by_reason=dict(data.rejected),
        scenario_start_s=window[0] if window is not None else None,
        loop_delay=_loop_delay(log.topic(T.SITL_APPLIED)),
        compare_path=compare.path if compare is not None else None,
        attenuation_db=atten,
        extra={
            "control_effort_source": effort_src,
            "control_effort_unit": effort_unit,
            "settle_s": settle_s,
            "attenuation_source": attenuation_source(data, compare) if compare is not None else None,
        },
    )


def _loop_delay(applied: dict[str, np.ndarray]) -> dict[str, float | int]:
    if "delay_us" not in applied or "answers_us" not in applied:
        return {}
    return loop_delay(applied["delay_us"], applied["answers_us"])


def _harmonics(
    data: SessionData, f_rot: float | None, spread_hz: float
) -> dict[str, dict[str, dict[str, list[float]]]]:
    out: dict[str, dict[str, dict[str, list[float]]]] = {}
    if f_rot is None:
        return out
    for src, sig in data.signals.items():
        out[src] = {
            "angle_deg": {
                a: [
                    math.degrees(x)
                    for x in harmonic_amplitudes(
                        p, f_rot, n_harmonics=N_HARMONICS, half_width_hz=spread_hz, min_snr=LINE_SNR_MIN
                    )
                ]
                for a, p in sig.angle_psd.items()
            },
            "rate_deg_s": {
                a: [
                    math.degrees(x)
                    for x in harmonic_amplitudes(
                        p, f_rot, n_harmonics=N_HARMONICS, half_width_hz=spread_hz, min_snr=LINE_SNR_MIN
                    )
                ]
                for a, p in sig.rate_psd.items()
            },
        }
    return out


def attenuation_source(data: SessionData, reference: SessionData) -> str:
    """Which signals :func:`attenuation` compares: "true" when both logs have SITL truth, else "measured"."""
    return "true" if ("true" in data.signals and "true" in reference.signals) else "measured"


def attenuation(
    data: SessionData, reference: SessionData, *, rotor_freq_hz: float | None = None
) -> dict[str, float]:
    """Vibration attenuation of ``data`` relative to ``reference`` at the rotor frequency, dB per axis.

    ``20 log10(A_reference / A_data)`` (positive: ``data`` vibrates less), for angle (``roll``, ``pitch``,
    ``yaw``) and rate (``roll_rate`` ...), using the true signals when both logs have them, else measured.
    Each log uses its own rotor frequency unless ``rotor_freq_hz`` is given.
    """
    src = attenuation_source(data, reference)
    if src not in data.signals or src not in reference.signals:
        return {}
    fa, _, wa = rotor_frequency(data, rotor_freq_hz)
    fb, _, wb = rotor_frequency(reference, rotor_freq_hz)
    if fa is None or fb is None:
        return {}
    ha, hb = _harmonics(data, fa, wa)[src], _harmonics(reference, fb, wb)[src]
    out: dict[str, float] = {}
    for a in AXES:
        out[a] = attenuation_db(ha["angle_deg"][a][0], hb["angle_deg"][a][0])
        out[f"{a}_rate"] = attenuation_db(ha["rate_deg_s"][a][0], hb["rate_deg_s"][a][0])
    return out


def rejected_inputs(event_counts: Mapping[str, int], stats: Mapping[str, float]) -> int:
    """Rejected inputs: the SITL's counters when the log has them (``rejected_total``, else the sum of the
    ``rejected*`` counters), otherwise the number of ``/events`` whose kind contains "reject"."""
    if "rejected_total" in stats and math.isfinite(stats["rejected_total"]):
        return int(stats["rejected_total"])
    counters = [v for k, v in stats.items() if "reject" in k.lower() and math.isfinite(v)]
    if counters:
        return int(sum(counters))
    return int(sum(n for k, n in event_counts.items() if "reject" in k.lower()))


def _effort_unit(key: str, log: LogData) -> str:
    """The unit of ∫|u̇|dt of a /controller field: u is N·m (actuator output) or rad/s (rates output)."""
    if key == "torque_cmd_nm":
        return "N·m"
    if key == "rate_cmd_rad_s":
        return "rad/s"
    meta = log.session_meta()
    design = meta.get("design")
    output = design.get("output") if isinstance(design, dict) else meta.get("output")
    return {"actuator": "N·m", "rates": "rad/s"}.get(str(output), "u units")


def _last_row(topic: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The last message of a topic as a dict of plain values ({} if none)."""
    if not topic or not len(topic.get("t_pub_ns", ())):
        return {}
    return {
        k: (v[-1].item() if isinstance(v[-1], np.generic) else v[-1])
        for k, v in topic.items()
        if k not in ("t_log_ns", "t_pub_ns", T.WALL_FIELD)
    }


def _last_numbers(topic: Mapping[str, np.ndarray]) -> dict[str, float]:
    """The numeric fields of a topic's last message, nested objects flattened with dots."""
    out: dict[str, float] = {}
    if not topic or not len(topic.get("t_pub_ns", ())):
        return out

    def put(prefix: str, v: Any) -> None:
        if isinstance(v, bool | int | float | np.number | np.bool_):
            out[prefix] = float(v)
        elif isinstance(v, Mapping):
            for k, x in v.items():
                put(f"{prefix}.{k}", x)

    for k, col in topic.items():
        if k in ("t_log_ns", "t_pub_ns"):
            continue
        last = col[-1]
        if isinstance(last, np.ndarray):
            continue
        put(k, last.item() if isinstance(last, np.generic) else last)
    return out


def analyze_session(
    path: str | Path | IO[bytes],
    rotor_freq_hz: float | None = None,
    *,
    compare: str | Path | None = None,
    settle_s: float = 2.0,
    progress: bool = False,
) -> SessionReport:
    """Load and analyse a session log (and, with ``compare``, a reference log for ``attenuation_db``)."""
    data = load_session(path, progress=progress)
    other = load_session(compare, progress=progress) if compare is not None else None
    return analyze(data, rotor_freq_hz=rotor_freq_hz, settle_s=settle_s, compare=other)
