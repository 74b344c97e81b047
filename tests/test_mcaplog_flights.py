"""The log as the flight's record, on real flights (companion + lockstep SITL processes, every scenario,
short): declared schemas that every message validates, one clock, the design and outcome inside, analysis of
accepted input only under fuzz, and a reader that survives 512 damaged copies of these logs (checked
against the ``mcap`` library's own reader on every undamaged chunk)."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import signal
import socket
import subprocess
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import breakup_chunk

from asd_mav.analysis.session import analyze, load_session
from asd_mav.commands.analyze import format_report
from asd_mav.companion.app import Companion, Outcome
from asd_mav.companion.setup import CompanionPlan, make_plan
from asd_mav.companion.sim import SimOptions, SimResult, run_sim
from asd_mav.link import LinkState
from asd_mav.mcaplog import records as R
from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.reader import LogReadError, load_topics
from asd_mav.paths import CONFIG_DIR
from asd_mav.testing.fuzz import DatagramFuzzer, Profile

pytestmark = pytest.mark.timeout(900)  # (the module's flights are made once, by its first test)
SCENARIOS = sorted(p.stem for p in (CONFIG_DIR / "scenarios").glob("*.toml"))
SEED = 5


def _short(plan: CompanionPlan, duration_s: float = 0.3) -> CompanionPlan:
    """The plan with a short scenario and a quick take-off/settle (a few simulated seconds in all)."""
    f = dataclasses.replace(plan.config.flight, settle_s=0.2, takeoff_altitude_m=0.4, climb_rate_m_s=2.0)
    link = dataclasses.replace(plan.config.link, heartbeat_wait_s=60.0)  # (a SITL starting on a busy machine)
    sc = dataclasses.replace(plan.scenario, duration_s=duration_s, altitude_m=None)
    cfg = dataclasses.replace(plan.config, flight=f, link=link)
    return dataclasses.replace(plan, config=cfg, scenario=sc)


class _Fuzz(threading.Thread):
    """Hostile datagrams (forged clocks up to 1000 s, NaN, huge values, garbage) into the companion's port
    from another socket once it is flying; then a stop request (land)."""

    def __init__(self, comp: Companion, n: int) -> None:
        super().__init__(daemon=True)
        self.comp, self.n = comp, n
        self.fuzzer = DatagramFuzzer(np.random.default_rng(11), Profile.COMPANION, peer_ids=(1, 1))
        self.sent: Counter[str] = Counter()

    def run(self) -> None:
        link = self.comp.link
        deadline = time.monotonic() + 30
        try:
            while link.state is not LinkState.ACTIVE and time.monotonic() < deadline:
                time.sleep(0.01)
            port = link.transport.local_address[1]  # type: ignore[attr-defined]
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for i in range(self.n):
                    d = self.fuzzer.next()
                    s.sendto(d.data, ("127.0.0.1", port))
                    self.sent.update(d.expect)
                    if i % 2:
                        time.sleep(0.002)
            time.sleep(0.2)
        finally:
            self.comp.request_stop()


def _kill_sitl_when_flying(comp: Companion) -> None:
    """Kill the SITL child of this process (SIGKILL, by its pid) once the companion is in the scenario."""

    def run() -> None:
        deadline = time.monotonic() + 30
        while comp.phase.value != "scenario" and time.monotonic() < deadline:
            time.sleep(0.01)
        port = str(comp.link.transport.local_address[1]).encode()  # type: ignore[attr-defined]
        me = os.getpid()
        for task in Path(f"/proc/{me}/task").iterdir():  # (run_sim may run in any thread)
            for pid in (task / "children").read_text().split():
                args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
                if b"sitl_plant" in args and args[args.index(b"--udp") + 1] == port:
                    os.kill(int(pid), signal.SIGKILL)  # this flight's SITL, by its pid

    threading.Thread(target=run, daemon=True).start()


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, SimResult]:
    """One short lockstep flight per scenario, a fuzzed hover, and a hover whose SITL is killed mid-flight
    (two at a time: each is a companion thread and a SITL process)."""
    fuzz: list[_Fuzz] = []

    def start_fuzz(comp: Companion) -> None:
        fuzz.append(_Fuzz(comp, 1500))
        fuzz[0].start()

    jobs: dict[str, tuple[CompanionPlan, Any]] = {
        name: (_short(make_plan(scenario=name)), None) for name in SCENARIOS
    }
    jobs["fuzzed"] = (_short(make_plan(scenario="hover"), duration_s=600.0), start_fuzz)  # the fuzz ends it
    jobs["killed"] = (_short(make_plan(scenario="hover"), duration_s=30.0), _kill_sitl_when_flying)

    def fly(name: str) -> SimResult:
        plan, hook = jobs[name]
        opts = SimOptions(tmp_path_factory.mktemp(name), seed=SEED, max_wall_s=120.0)
        return run_sim(plan, opts, on_companion=hook)

    with ThreadPoolExecutor(max_workers=2) as pool:
        out = dict(zip(jobs, pool.map(fly, jobs), strict=True))
    fuzz[0].join(10)
    return out


def _logs(flights: dict[str, SimResult]) -> list[Path]:
    """Every closed log (the killed SITL's is cut, which the mcap library does not read)."""
    paths = [p for r in flights.values() for p in (r.companion_log, r.sitl_log)]
    return [p for p in paths if p != flights["killed"].sitl_log]


def _shape(v: Any) -> Any:
    """What the schema keywords used here (type, properties, items, minItems, maxItems) see of a value: its
    JSON type, recursively, with array lengths. Values of one shape validate alike against these schemas."""
    if isinstance(v, bool):
        return "b"
    if isinstance(v, int):
        return "i"
    if isinstance(v, float):
        return "f"
    if isinstance(v, str):
        return "s"
    if v is None:
        return "n"
    if isinstance(v, list):
        return ("a", *map(_shape, v))
    return ("o", *sorted((k, _shape(x)) for k, x in v.items()))


def _messages(path: Path) -> list[tuple[str, dict[str, Any], int, int, dict[str, Any]]]:
    """(topic, schema, log_time, publish_time, message) of every message, via the mcap library (CRCs on)."""
    out = []
    parsed: dict[int, dict[str, Any]] = {}
    with open(path, "rb") as f:
        for schema, ch, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False):
            assert schema is not None and schema.encoding == "jsonschema" and ch.message_encoding == "json"
            sch = parsed.get(schema.id)
            if sch is None:
                sch = parsed[schema.id] = json.loads(schema.data)
            out.append((ch.topic, sch, m.log_time, m.publish_time, json.loads(m.data)))
    return out


def test_every_flight_completed_except_the_killed_one(flights: dict[str, SimResult]) -> None:
    for name in SCENARIOS:
        r = flights[name].companion
        assert r.outcome is Outcome.COMPLETED, (name, r.text)
    assert flights["fuzzed"].companion.outcome is Outcome.STOPPED
    assert flights["killed"].companion.outcome is Outcome.FAULT


def test_every_message_validates_against_its_declared_schema(flights: dict[str, SimResult]) -> None:
    """Every message of every log, through ``jsonschema`` (once per distinct shape of message and schema: the
    schemas use only type/properties/items/length keywords, which see nothing but the shape)."""
    validators: dict[str, Any] = {}
    seen: set[tuple[str, Any]] = set()
    n = 0
    for path in _logs(flights):
        keys: dict[int, str] = {}
        for topic, schema, _, _, msg in _messages(path):
            key = keys.get(id(schema))
            if key is None:
                key = keys[id(schema)] = json.dumps(schema, sort_keys=True)
            v = validators.get(key)
            if v is None:
                jsonschema.Draft202012Validator.check_schema(schema)
                assert '"minimum"' not in key and '"pattern"' not in key  # (shape-only keywords)
                v = validators[key] = jsonschema.Draft202012Validator(schema)
            shape = (key, _shape(msg))
            if shape not in seen:
                v.validate(msg)
                seen.add(shape)
            # every field is declared (Foxglove offers it as a plot path), with the wall clock in each
            assert set(msg) <= set(schema["properties"]), (
                path.name,
                topic,
                set(msg) - set(schema["properties"]),
            )
            assert isinstance(msg[T.WALL_FIELD], int)
            n += 1
    assert n > 100_000
    declared = T.declared_schema(T.IN_ATTITUDE)
    assert declared is not None and declared["properties"]["roll"] == {"type": ["number", "null"]}


def test_the_fuzzed_log_holds_null_where_nan_came_in_and_still_validates(
    flights: dict[str, SimResult],
) -> None:
    msgs = _messages(flights["fuzzed"].companion_log)
    nulls = [
        m
        for t, _, _, _, m in msgs
        if t in (T.IN_ATTITUDE, T.IN_HIGHRES_IMU) and any(v is None for v in m.values())
    ]
    assert nulls and all(m[T.VERDICT_FIELD] != T.ACCEPTED for m in nulls)  # NaN in: logged null, rejected


def test_every_channel_logs_on_the_vehicle_clock(flights: dict[str, SimResult]) -> None:
    for name in ("roll_step", "fuzzed"):
        res = flights[name]
        end_ns = round(res.companion.sim_time_s * 1e9)
        wall0 = res_wall = None
        for path in (res.companion_log, res.sitl_log):
            per: dict[str, list[int]] = {}
            for topic, _, log_t, pub_t, msg in _messages(path):
                per.setdefault(topic, []).append(log_t)
                assert 0 <= log_t <= end_ns + 200_000_000, (path.name, topic, log_t)  # no wall clock here
                if topic == T.IN_HIGHRES_IMU and msg.get(T.VERDICT_FIELD) == T.ACCEPTED:
                    assert log_t >= pub_t  # received no earlier than its own stamp
                if topic in (T.SITL_TRUTH, T.mavlink_topic("out", "HIGHRES_IMU")):
                    assert log_t == pub_t
                wall0 = msg[T.WALL_FIELD] if wall0 is None else min(wall0, msg[T.WALL_FIELD])
                res_wall = msg[T.WALL_FIELD] if res_wall is None else max(res_wall, msg[T.WALL_FIELD])
            for topic, times in per.items():  # lockstep: the vehicle clock never runs backwards
                assert (np.diff(times) >= 0).all(), (path.name, topic)
            assert {"HEARTBEAT", "SYS_STATUS"} <= {t.rsplit("/", 1)[-1] for t in per}
        assert wall0 is not None and res_wall is not None and 0 < res_wall - wall0 < 200e9


def test_the_log_holds_the_design_the_autopilot_and_the_outcome(flights: dict[str, SimResult]) -> None:
    res = flights["vib_w500"]
    log = load_topics(res.companion_log, [T.OUTCOME])
    meta = log.session_meta()
    design = meta["design"]
    assert design["kind"] == "pi" and design["loop_period_s"] == pytest.approx(0.002)
    assert design["config"]["tracked"]["delay_samples"] in (0, 1, 2)  # the [tracked] section that flew
    assert design["config"]["filter"]["q"] > 0 and design["config"]["discrete"]["method"] in ("tustin", "zoh")
    assert len(design["runtime"]["coefficients"]["axes"]) == 3  # the discretised matrices, per axis
    commit = meta["asd_mav_commit"].split("+")[0]
    if commit != "unknown":  # a commit of this repository (the tree may have moved on since the flight)
        found = subprocess.run(
            ["git", "cat-file", "-e", f"{commit}^{{commit}}"], capture_output=True, check=False
        )
        assert len(commit) == 40 and found.returncode == 0, commit
    ap = log.record("autopilot")
    assert ap["system_id"] == 1 and ap["autopilot"].startswith("MAV_AUTOPILOT_") and ap["dialect"]
    streams = log.record("streams")
    assert streams["requested_hz"]["HIGHRES_IMU"] == 500.0 and "ESC_TELEMETRY_1_TO_4" in streams["optional"]
    outcome = log.record("outcome")
    assert outcome["kind"] == "completed" and outcome["exit_code"] == 0 and outcome["phase"] == "done"
    (row,) = log.topic(T.OUTCOME)["kind"].tolist()
    assert row == "completed"


def test_a_faulted_flight_says_so_first(flights: dict[str, SimResult]) -> None:
    res = flights["killed"]
    report = analyze(load_session(res.companion_log))
    assert report.outcome["kind"] == "fault" and report.outcome["exit_code"] == 1
    # the sim watches its SITL process: a killed SITL is named as such (else: the heartbeat is lost)
    assert "the SITL exited with status -9" in report.outcome["text"]
    assert report.outcome["phase"] == "scenario"
    first = format_report(report).splitlines()[0]
    assert first.startswith("outcome: fault: the SITL exited with status -9")
    cut = load_topics(res.sitl_log, [T.SITL_TRUTH])  # the killed SITL's own log: read up to the kill
    assert not cut.complete and cut.problem is not None and len(cut.topic(T.SITL_TRUTH)["t_pub_ns"]) > 100


def test_analysis_of_a_fuzzed_flight_uses_accepted_input_only(flights: dict[str, SimResult]) -> None:
    res = flights["fuzzed"]
    data = load_session(res.companion_log)
    report = analyze(data)
    # the fuzzer writes from another address while claiming the vehicle's id: the companion, bound to its
    # autopilot's address, names that once and acts on none of it (so nothing reaches its input checks)
    events = load_topics(res.companion_log, {T.EVENTS: ["kind"]}).topic(T.EVENTS)["kind"]
    conflicts = [k for k in events.tolist() if k == "autopilot_conflict"]
    assert len(conflicts) == 1
    assert sum(report.rejected_by_reason.values()) >= sum(res.companion.rejected.values())
    # what is left is exactly what the vehicle sent (the SITL log's own ATTITUDE), stamp for stamp
    att = data.log.topic(T.IN_ATTITUDE)
    sent = load_topics(res.sitl_log, {T.mavlink_topic("out", "ATTITUDE"): ["time_boot_ms", "roll", "pitch"]})
    out = sent.topic(T.mavlink_topic("out", "ATTITUDE"))
    pairs = zip(out["roll"].tolist(), out["pitch"].tolist(), strict=True)
    by_t = dict(zip(out["time_boot_ms"].tolist(), pairs, strict=True))
    t_in = (att["t_pub_ns"] // 1_000_000).tolist()
    assert len(t_in) > 500 and all(t in by_t for t in t_in)
    sent_f32 = np.array([by_t[t] for t in t_in], dtype=np.float32).astype(np.float64)  # (as on the wire)
    np.testing.assert_array_equal(np.c_[att["roll"], att["pitch"]], sent_f32)
    # so the measured signal spans the flight, not the forged clocks, and shows the calm hover it was
    meas = data.signals["measured"]
    span_s = len(meas.angle["roll"].x) / meas.angle["roll"].fs_hz
    assert span_s <= res.companion.sim_time_s + 0.1
    assert np.abs(np.degrees(meas.rate["roll"].x)).max() < 30.0
    assert report.vibration_amplitude == {} or all(np.isfinite(list(report.vibration_amplitude.values())))


def test_analysis_of_the_fuzzed_flight_shows_the_clean_flights_vehicle_state(
    flights: dict[str, SimResult], tmp_path: Path
) -> None:
    """The same seed without fuzz, stopped where the fuzzed one was: the same calm hover where both fly (the
    handshake runs on the wall clock, so the two flights arm at slightly different simulated times and their
    sensor noise differs sample by sample: equal within the hover's own sub-degree motion)."""
    fz = load_session(flights["fuzzed"].companion_log)
    plan = _short(make_plan(scenario="hover"), duration_s=600.0)
    stop_at = flights["fuzzed"].companion.sim_time_s

    def stop_later(comp: Companion) -> None:
        def run() -> None:
            while comp.link.sim_time_us < stop_at * 1e6 and comp.phase.value != "done":
                time.sleep(0.005)
            comp.request_stop()

        threading.Thread(target=run, daemon=True).start()

    clean = load_session(
        run_sim(plan, SimOptions(tmp_path, seed=SEED, max_wall_s=90.0), on_companion=stop_later).companion_log
    )
    a, b = fz.log.topic(T.IN_ATTITUDE), clean.log.topic(T.IN_ATTITUDE)
    common, ia, ib = np.intersect1d(a["t_pub_ns"], b["t_pub_ns"], return_indices=True)
    takeoff = common[: len(common) // 3]  # take-off and hover, before either flight was asked to land
    assert len(takeoff) > 300
    k = len(takeoff)
    np.testing.assert_allclose(a["roll"][ia[:k]], b["roll"][ib[:k]], atol=math.radians(0.5))
    np.testing.assert_allclose(a["pitch"][ia[:k]], b["pitch"][ib[:k]], atol=math.radians(0.5))
    # and the analysis of each: no rejected frame in the vehicle state (without the filter, forged 1e30 and
    # ±1 rad samples would be here), the same tilt statistics to a tenth of a degree
    for src in (fz, clean):
        assert np.abs(np.degrees(src.signals["measured"].angle["roll"].x)).max() < 2.0
    for axis in ("roll", "pitch"):
        spread = [math.degrees(float(np.std(src[axis][idx[:k]]))) for src, idx in ((a, ia), (b, ib))]
        assert abs(spread[0] - spread[1]) < 0.1, (axis, spread)
    ra, rb = analyze(fz), analyze(clean)
    assert ra.rejected_by_reason and not rb.rejected_by_reason


def test_a_foreign_log_is_named_not_a_traceback(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("pkg.Attitude", "protobuf", b"\x0a\x00")
        cid = w.register_channel(T.IN_ATTITUDE, "protobuf", sid)
        other = w.register_channel("/camera/image", "json", 0)
        for k in range(50):
            w.add_message(cid, k * 1000, b"\x08\x01\x10\x02", k * 1000)
            w.add_message(other, k * 1000, b'{"w": 640}', k * 1000)
        w.finish()
    with pytest.raises(LogReadError, match=r"foreign\.mcap: not an asd-mav session log.*ATTITUDE.*not JSON"):
        load_session(path)
    typed = tmp_path / "typed.mcap"
    with open(typed, "wb") as f:
        w = Writer(f)
        w.start()
        cid = w.register_channel(T.IN_ATTITUDE, "json", 0)
        for k in range(50):
            w.add_message(cid, k * 1000, b'{"roll": "level", "pitch": 0, "yaw": 0}', k * 1000)
        w.finish()
    with pytest.raises(LogReadError, match=r"typed\.mcap.*field roll holds .* not numbers"):
        load_session(typed)


# -- damage ---------------------------------------------------------------------------------------------
def _chunks(raw: bytes) -> list[tuple[int, int, list[tuple[str, int, int, bytes]]]]:
    """(offset, length, [(topic, log_time, publish_time, data)]) of every chunk, by the mcap library."""
    summary = make_reader(io.BytesIO(raw)).get_summary()
    assert summary is not None
    topics = {c.id: c.topic for c in summary.channels.values()}
    out = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        rec = raw[ci.chunk_start_offset : ci.chunk_start_offset + ci.chunk_length]
        chunk = Chunk.read(ReadDataStream(io.BytesIO(rec[9:])))  # (the body after opcode and length)
        msgs = [
            (topics[m.channel_id], m.log_time, m.publish_time, m.data)
            for m in breakup_chunk(chunk, validate_crc=True)
            if hasattr(m, "channel_id") and hasattr(m, "data")
        ]
        out.append((ci.chunk_start_offset, ci.chunk_length, msgs))
    return out


def _record_fields(raw: bytes) -> list[tuple[int, str]]:
    """(byte offset, what) of every top-level record's opcode and length field and of chunk header fields."""
    out: list[tuple[int, str]] = []
    p = 8
    while p + 9 <= len(raw):
        op, body, nxt = R.record_at(raw, p, len(raw))
        out += [(p, "opcode"), (p + 1 + np.random.default_rng(p).integers(0, 8), "length")]
        if op == R.OP_CHUNK:
            out += [(body + 16, "uncompressed size"), (body + 24, "crc"), (body + 28, "compression length")]
            comp_len = int.from_bytes(raw[body + 28 : body + 32], "little")
            out.append((body + 32 + comp_len, "records length"))
        if op == R.OP_MESSAGE_INDEX:
            out.append((body + 2, "index length"))
        if op == R.OP_FOOTER:
            break
        p = nxt
    return out


#: damaged copies per log file: each kind (cut, header bit, payload bytes ×2) ≈ 64 times per file
DAMAGED_COPIES_PER_LOG = 256


def _damaged_copies(raw: bytes, n: int, seed: int) -> list[tuple[str, bytes, tuple[int, int]]]:
    """(kind, bytes, damaged byte range) copies: cuts, flipped bits in record headers and length fields,
    bytes XOR'd inside chunk payloads."""
    rng = np.random.default_rng(seed)
    fields = _record_fields(raw)
    chunks = _chunks(raw)
    out = []
    for i in range(n):
        kind = ("cut", "header", "payload", "payload")[i % 4]
        b = bytearray(raw)
        if kind == "cut":
            at = int(rng.integers(8, len(raw)))
            out.append((kind, bytes(b[:at]), (at, len(raw))))
            continue
        if kind == "header":
            at, _ = fields[int(rng.integers(len(fields)))]
            b[at] ^= 1 << int(rng.integers(8))
            out.append((kind, bytes(b), (at, at + 1)))
            continue
        off, length, _ = chunks[int(rng.integers(len(chunks)))]
        start = off + int(rng.integers(40, max(41, length - 1)))
        width = int(rng.integers(1, 201))
        end = min(start + width, off + length)
        for j in range(start, end):
            b[j] ^= int(rng.integers(1, 256))
        out.append((kind, bytes(b), (start, end)))
    return out


def test_the_reader_survives_damaged_copies_and_reads_every_undamaged_chunk(
    flights: dict[str, SimResult],
) -> None:
    """Every damaged copy reads without a traceback; every message of every chunk the damage did not touch
    (and that the file still holds whole) is read, as the mcap library reads it from the intact file; and
    nothing is read that the intact file does not hold."""
    sources = {  # (a few topics decoded, every chunk read: decoding the SITL's truth would only cost time)
        flights["hover"].companion_log: (T.EVENTS, T.IN_ATTITUDE, T.IN_HIGHRES_IMU),
        flights["hover"].sitl_log: (T.EVENTS, T.SITL_STATS, T.mavlink_topic("out", "ATTITUDE")),
    }
    checked = 0
    for si, (src, wanted) in enumerate(sources.items()):
        raw = src.read_bytes()
        chunks = _chunks(raw)
        # each message is known by its wall-clock stamp (unique within a topic of one file)
        walls = [
            {
                t: np.array([json.loads(d)[T.WALL_FIELD] for tt, _, _, d in msgs if tt == t], np.int64)
                for t in wanted
            }
            for _, _, msgs in chunks
        ]
        every = {t: np.concatenate([w[t] for w in walls]) for t in wanted}
        for kind, dmg, (lo, hi) in _damaged_copies(raw, DAMAGED_COPIES_PER_LOG, seed=si):
            try:
                data = load_topics(io.BytesIO(dmg), list(wanted))
            except LogReadError:
                assert lo < 8, kind  # only a broken magic makes it not an MCAP file
                continue
            untouched = [
                w
                for (off, length, _), w in zip(chunks, walls, strict=True)
                if off + length <= len(dmg) and not (lo < off + length and hi > off)
            ]
            for t in wanted:
                got = data.topic(t).get(T.WALL_FIELD, np.zeros(0, np.int64)).astype(np.int64)
                want = np.concatenate([w[t] for w in untouched]) if untouched else np.zeros(0, np.int64)
                missing = np.setdiff1d(want, got)
                assert not len(missing), (src.name, kind, lo, hi, t, len(missing), data.problem)
                assert np.isin(got, every[t]).all(), (src.name, kind, lo, hi, t)  # nothing invented
            if kind == "payload" and lo < hi:
                # a payload changed inside a chunk: found (CRC) and reported with its span
                assert data.damage, (src.name, lo, hi)
                assert any(d.byte_start <= lo < d.byte_end and d.t_start_ns is not None for d in data.damage)
            checked += 1
    assert checked >= 0.98 * 2 * DAMAGED_COPIES_PER_LOG  # (a copy is skipped only when its magic broke)
