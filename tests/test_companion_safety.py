"""The flight outlives the companion's own failures: the real ``asd-mav`` process flies the real SITL.

- a log write error mid-flight (a file-size limit on the process, or a full 1.5 MB tmpfs): reported once, the
  vehicle lands and disarms, exit 3, and ``mcap``'s own readers read the file up to its last whole chunk;
- a closed stderr (the reader of ``asd-mav 2>&1 | head`` gone): the flight completes, exit 0;
- SIGHUP (an SSH session dropping): lands and disarms like SIGTERM, exit 0, the MCAP has its footer;
- a second companion on the same port: fails at once with "address in use", the first flight completes.
"""

from __future__ import annotations

import json
import os
import re
import resource
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path

import numpy as np
import pytest
from conftest import free_udp_port
from flight_pair import pair
from mcap.reader import NonSeekingReader, make_reader

from asd_mav.mcaplog.reader import load_topics

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]  # real-time flights: slow on a loaded machine
SIM = [sys.executable, "-m", "asd_mav.cli", "sim"]


def landed_and_disarmed(sitl_log: Path) -> tuple[float, float]:
    """(highest truth altitude, last truth altitude) in m; asserts the vehicle ended disarmed."""
    tr = load_topics(sitl_log, {"/sitl/truth": ["pos_ned_m", "armed"]}).topic("/sitl/truth")
    h = -tr["pos_ned_m"][:, 2]
    assert bool(tr["armed"][-1]) is False
    return float(h.max()), float(h[-1])


def read_all(path: Path) -> tuple[int, int]:
    """Messages read by mcap's seeking reader (make_reader on a file) and by its non-seeking reader."""
    with open(path, "rb") as f:
        seeking = sum(1 for _ in make_reader(f).iter_messages())
    with open(path, "rb") as f:
        linear = sum(1 for _ in NonSeekingReader(f).iter_messages())
    return seeking, linear


def limit_file_size(limit_bytes: int) -> Callable[[], None]:
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return apply


@contextmanager
def small_tmpfs(where: Path, size: str) -> Iterator[Path]:
    where.mkdir()
    cmd = ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)]
    done = subprocess.run(cmd, capture_output=True, check=False)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode(errors='replace').strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


@pytest.mark.parametrize("how", ["file-size-limit", "full-tmpfs"])
def test_a_log_write_error_mid_flight_is_said_once_the_vehicle_lands_and_the_log_reads(
    tmp_path: Path, how: str
) -> None:
    place = nullcontext() if how == "file-size-limit" else small_tmpfs(tmp_path / "fs", "1500k")
    with place:
        if how == "file-size-limit":
            kw: dict[str, object] = {"preexec": limit_file_size(400_000)}
        else:
            kw = {"log": tmp_path / "fs" / "companion.mcap"}
        with pair(tmp_path, duration_s=8.0, **kw) as f:
            rc = f.finish()
            log = f.comp_log
            errors = [s for s in f.lines if "write failed" in s]
            final = f.lines[-1] if f.lines else ""
            size = log.stat().st_size
            seeking, linear = read_all(log)
    assert rc == 3, f.lines[-10:]  # flown and landed, the log incomplete
    assert len(errors) == 1 and re.search(r"(EFBIG|ENOSPC)", errors[0]), errors
    assert final.startswith("asd-mav: completed:") and "the log is incomplete" in final, final
    top, last = landed_and_disarmed(f.sitl_log)
    assert top > 0.85 and last < 0.1  # it flew, then it landed
    limit = 400_000 if how == "file-size-limit" else 1_536_000
    # cut back to the last whole chunk (64 KiB before compression), however long since the last flush
    assert limit - 80_000 < size < limit
    assert seeking == linear > 1000  # both of mcap's readers read what was written before the error


def test_a_closed_stderr_does_not_stop_the_flight(tmp_path: Path) -> None:
    with pair(tmp_path, keep_lines=4) as f:  # asd-mav ... 2>&1 | head -n 4
        rc = f.finish()
    assert rc == 0
    assert len(f.lines) == 4
    ev = load_topics(f.comp_log, {"/events": None})
    assert ev.complete
    e = ev.topic("/events")
    outcome = [t for k, t in zip(e["kind"], e["text"], strict=True) if k == "outcome"]
    assert outcome and outcome[-1].startswith("completed: scenario 'hover' flown, landed"), outcome
    top, last = landed_and_disarmed(f.sitl_log)
    assert top > 0.85 and last < 0.1


def test_sighup_lands_and_disarms_with_a_complete_log(tmp_path: Path) -> None:
    with pair(tmp_path, duration_s=20.0) as f:
        f.wait_line(r"phase: scenario", 90)
        f.comp.send_signal(signal.SIGHUP)
        rc = f.finish()
    assert rc == 0, f.lines[-10:]
    assert any("stopped: landed and disarmed on request (SIGHUP)" in s for s in f.lines), f.lines[-5:]
    with open(f.comp_log, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics is not None and summary.statistics.message_count > 1000
    top, last = landed_and_disarmed(f.sitl_log)
    assert top > 0.85 and last < 0.1


def test_a_second_companion_on_the_port_fails_at_once_and_the_first_flight_lands(tmp_path: Path) -> None:
    # the first flight's scenario outlasts any start-up of the second process (the lockstep flight runs
    # faster than the wall clock, a loaded machine starts a Python process slowly); once the second has
    # been refused, SIGINT lands the first
    with pair(tmp_path, duration_s=600.0) as f:
        f.wait_line(r"phase: scenario", 90)
        b_log = tmp_path / "b.mcap"
        b = f.start_companion(b_log, duration_s=6.0)
        _, b_err = b.communicate(timeout=120)
        assert f.comp.poll() is None, f.lines[-5:]  # still flying when the second one was refused
        f.comp.send_signal(signal.SIGINT)
        rc = f.finish()
    assert b.returncode == 2 and "address in use" in b_err, b_err
    assert "waiting for an autopilot" not in b_err  # refused when it tried to listen, before any heartbeat
    assert not b_log.exists()
    assert rc == 0, f.lines[-10:]
    assert any("stopped: landed and disarmed on request (SIGINT)" in s for s in f.lines), f.lines[-5:]
    top, last = landed_and_disarmed(f.sitl_log)
    assert top > 0.85 and last < 0.1


def test_the_touchdown_is_measured_from_telemetry_and_agrees_with_the_truth(tmp_path: Path) -> None:
    with pair(tmp_path, duration_s=2.0) as f:
        rc = f.finish()
    assert rc == 0
    ev = load_topics(f.comp_log, {"/events": None}).topic("/events")
    fields = [x for k, x in zip(ev["kind"], ev["fields"], strict=True) if k == "touchdown"]
    (td,) = [json.loads(x) if isinstance(x, str) else x for x in fields]
    tr = load_topics(f.sitl_log, {"/sitl/truth": ["pos_ned_m", "vel_ned_m_s"]}).topic("/sitl/truth")
    h = -tr["pos_ned_m"][:, 2]
    descent = np.flatnonzero((h < 0.08) & (np.arange(len(h)) > int(np.argmax(h))))
    truth_vd = float(tr["vel_ned_m_s"][descent[0], 2])  # the truth's vertical speed where the companion says
    assert td["hard"] is False
    assert 0.05 < td["vertical_speed_m_s"] <= 0.5
    assert td["vertical_speed_m_s"] == pytest.approx(truth_vd, abs=0.1)
    assert td["lateral_speed_m_s"] < 0.2 and td["tilt_deg"] < 3.0


def test_bad_options_and_files_are_one_line_errors_with_exit_2(tmp_path: Path) -> None:
    existing = tmp_path / "old.mcap"
    existing.write_bytes(b"a previous flight")
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes("# m\xe9ssage\n[companion]\n".encode("latin-1"))
    cases = [
        (["--log", str(existing)], "exists"),
        (["--log", str(tmp_path)], "is a folder"),
        (["--config", str(latin1)], "UTF-8"),
        (["--target-system", "300"], "1..255"),
        (["--connect", "foo"], "foo"),
    ]
    for args, words in cases:
        done = subprocess.run(
            [sys.executable, "-m", "asd_mav.cli", "--udp", f"127.0.0.1:{free_udp_port()}", *args]
            if "--connect" not in args
            else [sys.executable, "-m", "asd_mav.cli", *args],
            capture_output=True,
            text=True,
            timeout=60,
        )
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(lines) == 1 and words in lines[0], (args, done.stderr)
    assert existing.read_bytes() == b"a previous flight"  # never overwritten
    if os.geteuid() != 0:  # root writes anywhere: the read-only case is then covered by a ro mount elsewhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        done = subprocess.run(
            [sys.executable, "-m", "asd_mav.cli", "--log", str(ro / "x.mcap")], capture_output=True, text=True
        )
        assert done.returncode == 2 and "not writable" in done.stderr


def test_ctrl_c_on_asd_mav_sim_lands_before_the_sitl_stops(tmp_path: Path) -> None:
    """A terminal's Ctrl-C reaches the whole foreground process group; the SITL must not die first."""
    sim = subprocess.Popen(
        [*SIM, "--scenario", "hover", "--duration-s", "120", "--out", str(tmp_path), "--seed", "3"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own group, as a shell's foreground job
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            logs = list(tmp_path.glob("*-companion.mcap"))
            if logs:
                try:
                    ev = load_topics(logs[0], {"/events": None}).topic("/events")
                    if "scenario" in list(ev["text"]):
                        break
                except Exception:  # the file is being written: try again
                    pass
            time.sleep(0.5)
        else:
            raise AssertionError("the flight never reached its scenario")
        os.killpg(sim.pid, signal.SIGINT)
        out, err = sim.communicate(timeout=120)
    finally:
        if sim.poll() is None:
            os.killpg(sim.pid, signal.SIGKILL)
            sim.communicate()
    assert sim.returncode == 0, err[-2000:]
    assert "outcome        stopped: landed and disarmed on request (SIGINT)" in out, out
    (sitl_log,) = tmp_path.glob("*-sitl.mcap")
    top, last = landed_and_disarmed(sitl_log)
    assert top > 0.85 and last < 0.1
