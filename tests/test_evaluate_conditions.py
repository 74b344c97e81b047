"""Real-time conditions of ``asd-mav evaluate``: busy processes (bounded, stopped) and the jittery link
profile (the UDP impairment proxy on real loopback sockets); the flags' errors."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from asd_mav.cli import main
from asd_mav.errors import ConfigError
from asd_mav.evaluate.conditions import CPU_LOAD_MAX, LINK_JITTER, CpuLoad, LinkProxy


def test_busy_processes_run_until_stopped() -> None:
    with CpuLoad(2, 60.0) as load:
        assert load.running == 2
        pids = [p.pid for p in load._procs]
        for pid in pids:  # normal scheduling, whatever the evaluation's own policy
            assert os.sched_getscheduler(pid) == os.SCHED_OTHER
    assert load.running == 0
    for pid in pids:  # reaped: no such process any more
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_busy_processes_end_by_themselves_at_their_bound() -> None:
    load = CpuLoad(1, 0.3)
    with load:
        deadline = time.monotonic() + 10.0
        while load.running and time.monotonic() < deadline:
            time.sleep(0.05)
        assert load.running == 0


def test_busy_processes_end_with_an_evaluation_that_was_killed() -> None:
    """SIGKILL the process that started them (it cannot stop them): they end within a second, not at their
    60 s bound."""
    code = (
        "import sys, time\n"
        "from asd_mav.evaluate.conditions import CpuLoad\n"
        "load = CpuLoad(2, 60.0).__enter__()\n"
        "print(*[p.pid for p in load._procs], flush=True)\n"
        "time.sleep(60)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        pids = [int(x) for x in parent.stdout.readline().split()]
        assert len(pids) == 2
        for pid in pids:
            os.kill(pid, 0)  # running
    finally:
        parent.kill()
        parent.wait()
        if parent.stdout is not None:
            parent.stdout.close()
    deadline = time.monotonic() + 5.0
    alive = pids
    while alive and time.monotonic() < deadline:
        time.sleep(0.05)
        alive = [pid for pid in pids if _alive(pid)]
    assert not alive, alive


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie left for init to reap counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_cpu_load_bounds() -> None:
    with pytest.raises(ConfigError, match="--cpu-load"):
        CpuLoad(CPU_LOAD_MAX + 1, 10.0)
    with pytest.raises(ConfigError, match="--cpu-load"):
        CpuLoad(1, 0.0)
    with CpuLoad(0, 1.0) as none:
        assert none.running == 0


def test_the_jitter_profile_has_a_p99_of_5_ms_and_the_proxy_applies_it() -> None:
    """The profile: the round trip gains the sum of the two directions' uniform jitters, p99 5.0 ms (the
    exact tail of a sum of two uniforms, and sampled). Through the proxy on loopback both ways (a sample out,
    its answer back, as the companion does) every datagram arrives and the median round trip is at least the
    profile's 2.7 ms less a margin (a loaded machine only adds to it, so only a lower bound is asserted)."""
    up, down = LINK_JITTER["jitter_p99_5ms"]
    a_s = up.jitter_s
    assert down.jitter_s == a_s
    assert 2.0 * a_s * (1.0 - (0.01 / 2.0) ** 0.5) == pytest.approx(0.005, abs=1e-4)  # P(S > s) = 1 %
    rng = np.random.default_rng(0)
    s = rng.uniform(0, up.jitter_s, 200_000) + rng.uniform(0, down.jitter_s, 200_000)
    assert np.percentile(s, 99) == pytest.approx(0.005, abs=1e-4)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the companion's side
    b.bind(("127.0.0.1", 0))
    b.settimeout(1.0)
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the SITL's side
    a.bind(("127.0.0.1", 0))
    a.settimeout(1.0)
    rtts = []
    with LinkProxy("jitter_p99_5ms", seed=4) as link:
        port = link.attach(b.getsockname()[1])
        for k in range(300):
            t0 = time.monotonic()
            a.sendto(k.to_bytes(4, "little"), ("127.0.0.1", port))
            data, addr = b.recvfrom(64)
            b.sendto(data, addr)
            back, _ = a.recvfrom(64)
            rtts.append(time.monotonic() - t0)
            assert back == data
    a.close()
    b.close()
    r = np.array(rtts) * 1e3
    assert len(r) == 300
    assert np.percentile(r, 50) > 2.0  # without the proxy's jitter ≈ 0.1 ms on loopback


def test_flags_need_realtime_and_a_known_profile(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "--cpu-load", "2", "--scenarios", "vib_w500"]) == 2
    assert "--cpu-load" in capsys.readouterr().err
    assert main(["evaluate", "--link-jitter", "--scenarios", "vib_w500"]) == 2
    assert "--link-jitter" in capsys.readouterr().err
    assert main(["evaluate", "--realtime", "--link-jitter", "nope", "--scenarios", "vib_w500"]) == 2
    assert "unknown profile 'nope'" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="--link-jitter"):
        LinkProxy("nope")
