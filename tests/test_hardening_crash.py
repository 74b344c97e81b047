"""Crash-safe logs: the real ``asd-mav`` process flying the real SITL process, killed or interrupted.

- SIGKILL: the companion's MCAP still opens and holds everything up to at most 1 s before the kill
  (checked against the setpoints the SITL logged as received, by wall time); its writer process, whose pipe
  closed with the companion, ends the file with a summary.
- SIGINT: the companion lands, disarms, exits 0 and closes the file: the summary's message counts equal the
  messages in the file, ``/controller`` holds one record per controller step it reported, and every
  message it logged as sent was received by the SITL.
"""

from __future__ import annotations

import json
import re
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from flight_pair import Pair, pair
from mcap.reader import make_reader
from sitl_helpers import read_mcap

from asd_mav.mcaplog.reader import load_topics
from asd_mav.paths import CONFIG_DIR as CONFIGS

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]  # real processes: slow on a loaded machine


@contextmanager
def flight(tmp: Path, *extra: str) -> Iterator[Pair]:
    with pair(tmp, *extra, duration_s=20.0) as f:
        yield f


def companion_config(tmp: Path, log_writer: str) -> Path:
    """configs/companion.toml with ``log_writer`` set (its relative paths made absolute)."""
    text = (CONFIGS / "companion.toml").read_text()
    text = re.sub(r'^log_writer = "\w+"', f'log_writer = "{log_writer}"', text, flags=re.M)
    relative = r'^(controller_config|scenario) = "([^"]+)"'
    text = re.sub(relative, lambda m: f'{m[1]} = "{CONFIGS / m[2]}"', text, flags=re.M)
    path = tmp / f"companion-{log_writer}.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("log_writer", ["process", "inline"])
def test_sigkill_leaves_a_readable_log_missing_at_most_the_last_second(
    tmp_path: Path, log_writer: str
) -> None:
    """Either writer: the file opens and holds all but the last second; the writer process (whose pipe
    closed with the companion) also ends the file with its summary."""
    with flight(tmp_path, "--config", str(companion_config(tmp_path, log_writer))) as f:
        f.wait_line(r"phase: scenario", 60)
        time.sleep(1.5)
        kill_ns = time.time_ns()
        f.comp.send_signal(signal.SIGKILL)
        f.comp.wait(10)
        assert f.comp.returncode == -signal.SIGKILL
        data = load_topics(f.comp_log)  # opens; reads as far as the file goes
        deadline = time.monotonic() + 30.0
        while log_writer == "process" and not data.complete and time.monotonic() < deadline:
            time.sleep(0.1)  # the writer process finishing the file
            data = load_topics(f.comp_log)
    assert data.complete or log_writer == "inline", data.problem
    out = data.topic("/mavlink/out/SET_ACTUATOR_CONTROL_TARGET")
    ctrl = data.topic("/controller")
    last_ns = int(out["_wall_ns"].max())  # (log times are the vehicle clock; the wall clock is a field)
    print(f"last setpoint in the killed log: {(kill_ns - last_ns) / 1e9:.3f} s before SIGKILL")
    assert kill_ns - last_ns <= 1_000_000_000
    assert len(ctrl["t_pub_ns"]) > 1000
    # everything the SITL received more than 1 s before the kill is in the companion's log
    sitl = read_mcap(f.sitl_log, ["/mavlink/in/SET_ACTUATOR_CONTROL_TARGET"])
    logged = set(out["time_usec"].tolist())
    cutoff = kill_ns - 1_000_000_000
    with open(f.sitl_log, "rb") as fh:
        received = [
            (json.loads(m.data)["_wall_ns"], m.publish_time)
            for _s, ch, m in make_reader(fh).iter_messages(topics=["/mavlink/in/SET_ACTUATOR_CONTROL_TARGET"])
        ]
    assert sitl and len(received) > 1000
    early = {pub // 1000 for log_t, pub in received if log_t < cutoff}
    assert early and early <= logged


def test_sigint_lands_exits_0_and_the_log_counts_match(tmp_path: Path) -> None:
    with flight(tmp_path) as f:
        f.wait_line(r"phase: scenario", 60)
        time.sleep(0.5)
        f.comp.send_signal(signal.SIGINT)
        f.comp.wait(60)
        assert f.comp.returncode == 0, f.lines[-10:]
        final = f.wait_line(r"asd-mav: stopped: .* (\d+) steps", 5)
        steps = int(re.search(r"(\d+) steps", final).group(1))  # type: ignore[union-attr]
        f.sitl.send_signal(signal.SIGTERM)
        f.sitl.wait(15)
    assert any("phase: land" in s for s in f.lines) and any("phase: disarm" in s for s in f.lines)
    with open(f.comp_log, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        counted: dict[str, int] = {}
        for _s, ch, _m in reader.iter_messages():
            counted[ch.topic] = counted.get(ch.topic, 0) + 1
        stats = summary.statistics
        by_topic = {summary.channels[cid].topic: n for cid, n in stats.channel_message_counts.items()}
    assert by_topic == counted
    assert stats.message_count == sum(counted.values())
    assert counted["/controller"] == steps
    # every message the companion logged as sent reached the SITL (loopback, lockstep: nothing lost)
    sitl_stats = read_mcap(f.sitl_log, ["/sitl/stats"])["/sitl/stats"][-1][1]
    sent = sum(n for t, n in counted.items() if t.startswith("/mavlink/out/"))
    assert sitl_stats["datagrams_in"] == sent
