"""The log's writer process (``SessionLog(process=True)``), real process and real pipe.

- A writer that cannot keep up (stopped) never blocks the caller: what does not fit in the pipe is dropped,
  counted, and the count logged as ``log_dropped`` once the writer reads again; written = in the file +
  dropped.
- A writer killed mid-session is reported once through ``on_error``; the caller goes on; the file keeps
  what the writer had flushed.
- A message marshal cannot write is dropped alone, and counted.
- ``exclusive`` refuses an existing file in the caller, before any process starts, as the inline writer does.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from asd_mav.mcaplog import SessionLog
from asd_mav.mcaplog.reader import load_topics

pytestmark = pytest.mark.timeout(120)



def _payload(k: int) -> dict[str, object]:
    """≈ 1 kB a message, each its own objects as logged messages are (marshal writes an object it has
    already written in a batch as a reference): the pipe fills after ≈ 1000 of them."""
    return {"x": float(k), "text": f"{k:08d}" + "y" * 992}


def _count(path: Path, topic: str) -> int:
    with open(path, "rb") as f:
        return sum(1 for _s, ch, _m in make_reader(f).iter_messages() if ch.topic == topic)


def test_a_stopped_writer_never_blocks_the_caller_and_drops_are_counted_and_logged(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    log = SessionLog(path, metadata={}, process=True)
    pid = log.writer_pid
    assert pid is not None
    written = 0
    os.kill(pid, signal.SIGSTOP)
    try:
        for k in range(20_000):  # ≈ 20 MB: far more than any pipe holds; a blocking write would hang here
            log.write("/data", _payload(k), publish_time_ns=k)
            written += 1
            if k % 10 == 9:
                log.hand_over()
        dropped = log.dropped
    finally:
        os.kill(pid, signal.SIGCONT)
    assert 0 < dropped < written
    log.write("/data", _payload(written), publish_time_ns=written)  # the next hand-over: the drop event
    written += 1
    log.close()
    assert log.error is None
    assert _count(path, "/data") + log.dropped == written
    ev = load_topics(path, {"/events": None}).topic("/events")
    said = [f["dropped"] for k, f in zip(ev["kind"], ev["fields"], strict=True) if k == "log_dropped"]
    assert said and sum(said) == log.dropped


def test_a_killed_writer_is_said_once_and_the_caller_goes_on(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    errors: list[str] = []
    log = SessionLog(path, metadata={}, process=True, on_error=errors.append)
    for k in range(100):
        log.write("/data", {"k": k}, publish_time_ns=k)
    log.flush()
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:  # until the writer has flushed the 100 messages to the file
        data = load_topics(path, {"/data": None})
        if len(data.topic("/data").get("k", [])) == 100:
            break
        time.sleep(0.05)
    pid = log.writer_pid
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    k = 100
    while log.error is None and time.monotonic() < deadline:  # the caller keeps logging, unaware at first
        log.write("/data", {"k": k}, publish_time_ns=k)
        log.hand_over()
        k += 1
        time.sleep(0.001)
    log.write("/data", {"k": k}, publish_time_ns=k)
    log.hand_over()
    log.close()
    log.close()
    assert len(errors) == 1 and "writer process ended" in errors[0], errors
    assert log.error == errors[0]
    kept = load_topics(path, {"/data": None})
    assert not kept.complete
    assert kept.topic("/data")["k"].tolist() == list(range(100))


def test_a_value_marshal_cannot_write_drops_that_message_only(tmp_path: Path) -> None:
    """A step's messages are marshalled together (one call a hand_over): one payload holding a type marshal
    does not know (a caller's bug) costs that message, counted, not the step's others or any other step's."""
    path = tmp_path / "s.mcap"
    log = SessionLog(path, metadata={}, process=True)
    for k in range(50):
        log.write("/data", {"k": k}, publish_time_ns=k)
        if k == 20:
            log.write("/data", {"k": k, "bad": object()}, publish_time_ns=k)
        log.hand_over()
    log.write("/data", {"k": 50, "bad": object()}, publish_time_ns=50)  # sealed by close()
    log.close()
    assert log.error is None and log.dropped == 2
    assert load_topics(path, {"/data": None}).topic("/data")["k"].tolist() == list(range(50))


def test_exclusive_refuses_an_existing_file_before_starting_a_writer(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    path.write_bytes(b"a previous flight")
    with pytest.raises(FileExistsError):
        SessionLog(path, metadata={}, process=True, exclusive=True)
    assert path.read_bytes() == b"a previous flight"
