"""``asd-mav sweep`` on a real Dask cluster: a ``dask scheduler`` and two ``dask worker`` processes on
loopback. A worker killed mid-sweep loses no flight and duplicates none; a client killed mid-sweep is finished
by ``--resume`` without flying a finished flight again; in-process and UDP-lockstep flights of the same
samples agree; the default ``LocalCluster`` path flies the same rows bit for bit.

Flights are short (3 s scenario, 1 s measured) and the timeouts generous: on a loaded 2-core machine a
flight takes several times longer than on a quiet one, and nothing here depends on speed."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from asd_mav.sweep.flight import Mode
from asd_mav.sweep.run import SweepOptions, run_sweep
from asd_mav.sweep.spec import load_spec
from asd_mav.sweep.table import ResultTable

DASK = str(Path(sys.executable).parent / "dask")
#: a short vibration flight (2 s take-off and settle, 3 s scenario, 1 s measured) with the default
#: uncertainty
SPEC = """name = "tiny"
controllers = [{controllers}]
scenarios = ["vib_w500"]
samples = {samples}
seed = 1
duration_s = 3.0
[params.inertia_scale_x]
dist = "uniform"
low = 0.7
high = 1.3
[params.payload_mass_kg]
dist = "uniform"
low = 0.0
high = 0.3
[params.harmonic_amplitude_scale_per_rotor]
dist = "uniform"
low = 0.5
high = 1.5
[params.actuator_delay_samples]
dist = "choice"
values = [0.0, 1.0]
"""
#: what every comparison of two flights of one sample ignores: where and how long it flew
RUN_COLUMNS = {"wall_s", "mode", "logs", "host", "latency_p99_us"}


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def spec_file(tmp: Path, name: str, controllers: str, samples: int) -> Path:
    p = tmp / f"{name}.toml"
    p.write_text(SPEC.format(controllers=controllers, samples=samples))
    return p


def wait_for_rows(out: Path, n: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while len(list((out / "results.parquet").glob("*.parquet"))) < n:
        if time.monotonic() > deadline:
            raise AssertionError(f"fewer than {n} rows in {out} after {timeout_s} s")
        time.sleep(0.2)


def sweep_cmd(spec: Path, out: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "asd_mav.cli", "sweep", str(spec), "--out", str(out), *args]


def stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


class Cluster:
    def __init__(self, tmp: Path) -> None:
        port = free_tcp_port()
        self.address = f"tcp://127.0.0.1:{port}"
        common = ["--no-dashboard"]
        self.scheduler = subprocess.Popen(
            [DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port), *common],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        self.workers = [
            subprocess.Popen(
                [
                    DASK,
                    "worker",
                    self.address,
                    "--nthreads",
                    "1",
                    "--no-nanny",
                    "--host",
                    "127.0.0.1",
                    "--name",
                    f"w{i}",
                    "--local-directory",
                    str(tmp / f"w{i}"),
                    *common,
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            for i in range(2)
        ]
        self._wait_workers(2)

    def _wait_workers(self, n: int) -> None:
        from dask.distributed import Client

        with Client(self.address, timeout="30s") as c:
            c.wait_for_workers(n, timeout=60)

    def close(self) -> None:
        for p in [*self.workers, self.scheduler]:
            stop(p)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    c = Cluster(tmp_path_factory.mktemp("dask"))
    try:
        yield c
    finally:
        c.close()


@pytest.fixture(scope="module")
def inprocess_rows(cluster: Cluster, tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, object]]:
    """A 4-flight in-process sweep through the scheduler; one worker is killed after the first row."""
    tmp = tmp_path_factory.mktemp("a")
    spec = spec_file(tmp, "a", '"pi", "tracked"', 2)
    out = tmp / "out"
    client = subprocess.Popen(sweep_cmd(spec, out, "--scheduler", cluster.address), stderr=subprocess.PIPE)
    try:
        wait_for_rows(out, 1, 200)
        cluster.workers[0].kill()  # mid-sweep: it holds a running flight (or had one queued)
        cluster.workers[0].wait(10)
        _, err = client.communicate(timeout=200)
    finally:
        stop(client)
    assert client.returncode == 0, err.decode()
    summary = (out / "summary.md").read_text()
    assert "| tracked | 2 |" in summary and "asd-mav sim --config" in summary
    return ResultTable(out).read().to_pylist()


@pytest.mark.timeout(300)  # the cluster's start and the sweep are this test's set-up
def test_worker_killed_mid_sweep_every_row_exactly_once(inprocess_rows: list[dict[str, object]]) -> None:
    keys = [r["key"] for r in inprocess_rows]
    want = {f"vib_w500/{k}/{i}" for k in ("pi", "tracked") for i in range(2)}
    assert sorted(keys) == sorted(want)  # all four, none twice
    assert all(r["outcome"] == "completed" for r in inprocess_rows), [r["problem"] for r in inprocess_rows]
    assert all(r["mode"] == "inprocess" for r in inprocess_rows)
    # the summary's comparison column: tracked's line against pi's on the same sample
    for r in inprocess_rows:
        if r["controller"] == "pi":
            assert r["line_db_vs_pi"] == 0.0
        else:
            assert isinstance(r["line_db_vs_pi"], float) and math.isfinite(r["line_db_vs_pi"])


@pytest.mark.timeout(300)  # two UDP flights on one worker: minutes on a loaded machine
def test_udp_lockstep_through_the_scheduler_is_the_same_flight(
    cluster: Cluster, inprocess_rows: list[dict[str, object]], tmp_path: Path
) -> None:
    spec = spec_file(tmp_path, "b", '"tracked"', 2)
    out = tmp_path / "out"
    res = subprocess.run(
        sweep_cmd(spec, out, "--scheduler", cluster.address, "--mode", "udp"),
        capture_output=True,
        timeout=280,
        check=False,
    )
    assert res.returncode == 0, res.stderr.decode()
    rows = {r["key"]: r for r in ResultTable(out).read().to_pylist()}
    assert sorted(rows) == [f"vib_w500/tracked/{i}" for i in range(2)]
    # The same samples in process and over UDP lockstep. When the UDP flight's phases fall on the same samples
    # it is the same flight: the wire's float32 rounding is the only difference (≈ 1e-5 dB, 1e-5 %). On a
    # loaded machine the UDP SITL can read the companion's arming command one sample later (it was sent just
    # after a setpoint, and lockstep reads it at this gate or the next): the whole flight is then 2 ms late,
    # and a 1 s window's line can move by a few dB (measured −1.5 and +3.6 dB; the tilt by < 1 %).
    inproc = {r["key"]: r for r in inprocess_rows}
    period_s = 0.002
    for key, u in rows.items():
        i = inproc[key]
        assert u["outcome"] == i["outcome"] == "completed" and u["mode"] == "udp"
        assert u["lockstep_timeouts"] == 0.0
        shift_s = float(u["window_start_s"]) - float(i["window_start_s"])  # type: ignore[arg-type]
        assert shift_s in (pytest.approx(0.0, abs=1e-9), pytest.approx(period_s, abs=1e-9)), key
        tilt_u, tilt_i = float(u["rms_tilt_error_deg"]), float(i["rms_tilt_error_deg"])  # type: ignore[arg-type]
        if abs(shift_s) < 1e-9:
            line_db = 20 * math.log10(float(u["vib_late_rad_s"]) / float(i["vib_late_rad_s"]))  # type: ignore[arg-type]
            assert abs(line_db) < 0.05, key
            assert tilt_u == pytest.approx(tilt_i, rel=0.005), key
            assert u["sim_time_s"] == pytest.approx(i["sim_time_s"], abs=1e-9), key
        else:
            assert tilt_u == pytest.approx(tilt_i, rel=0.02), key


@pytest.mark.timeout(300)
def test_client_killed_then_resume_flies_only_the_rest(cluster: Cluster, tmp_path: Path) -> None:
    spec = spec_file(tmp_path, "c", '"pi"', 3)
    out = tmp_path / "out"
    client = subprocess.Popen(sweep_cmd(spec, out, "--scheduler", cluster.address), stderr=subprocess.DEVNULL)
    try:
        wait_for_rows(out, 1, 200)
        client.kill()  # the client dies: no summary, no compaction; the finished rows are on disk
        client.wait(10)
    finally:
        stop(client)
    first = ResultTable(out).read().to_pylist()
    assert 1 <= len(first) < 3
    res = subprocess.run(
        sweep_cmd(spec, out, "--scheduler", cluster.address, "--resume"),
        capture_output=True,
        timeout=200,
        check=False,
    )
    assert res.returncode == 0, res.stderr.decode()
    said = res.stdout.decode()
    assert f"{3 - len(first)} flown" in said and f"{len(first)} already done" in said, said
    rows = ResultTable(out).read().to_pylist()
    assert sorted(r["key"] for r in rows) == [f"vib_w500/pi/{i}" for i in range(3)]
    by_key = {r["key"]: r for r in rows}
    for r in first:  # not flown again: the very same row (its wall time too)
        assert by_key[r["key"]]["wall_s"] == r["wall_s"]
    assert all(r["outcome"] == "completed" for r in rows)


@pytest.mark.timeout(300)
def test_local_cluster_flies_the_same_rows_bit_for_bit(
    inprocess_rows: list[dict[str, object]], tmp_path: Path
) -> None:
    spec = load_spec(spec_file(tmp_path, "d", '"tracked"', 2))
    opts = SweepOptions(out_dir=tmp_path / "out", samples=1, workers=1, mode=Mode.INPROCESS, progress=False)
    run = run_sweep(spec, opts)
    assert (run.total, run.flown, run.failed, run.skipped) == (1, 1, 0, 0)
    rows = ResultTable(opts.out_dir).read().to_pylist()
    ref = {r["key"]: r for r in inprocess_rows}
    for r in rows:
        want = ref[r["key"]]
        for k, v in r.items():
            if k in RUN_COLUMNS or k == "line_db_vs_pi":  # (a column of the compacted table only)
                continue
            same = v == want[k] or (isinstance(v, float) and math.isnan(v) and math.isnan(want[k]))  # type: ignore[arg-type]
            assert same, (r["key"], k, v, want[k])
    again = run_sweep(spec, SweepOptions(out_dir=opts.out_dir, samples=1, resume=True, progress=False))
    assert (again.flown, again.skipped) == (0, 1)  # nothing left: no cluster started, nothing flown


@pytest.mark.timeout(300)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_the_sweep_keeps_its_rows_and_closes_the_local_cluster(
    sig: signal.Signals, tmp_path: Path
) -> None:
    import psutil

    spec = spec_file(tmp_path, "e", '"pi"', 4)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        sweep_cmd(spec, out, "--workers", "1"), stderr=subprocess.PIPE, start_new_session=True
    )
    try:
        wait_for_rows(out, 1, 200)
        children = psutil.Process(proc.pid).children(recursive=True)
        assert children  # the LocalCluster's worker (and the multiprocessing helpers)
        if sig is signal.SIGINT:  # as Ctrl-C on a terminal: to the whole process group, workers included
            os.killpg(proc.pid, sig)
        else:  # as a service manager: to the client
            proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        stop(proc)
    assert proc.returncode == 128 + sig, err.decode()
    last = err.decode().strip().splitlines()[-1]
    kept = ResultTable(out).read().to_pylist()
    assert 1 <= len(kept) < 4
    assert last.startswith(f"asd-mav sweep: stopped by {sig.name}: {len(kept)} flights kept"), last
    assert f"{4 - len(kept)} left" in last and "--resume" in last, last
    _, alive = psutil.wait_procs(children, timeout=20)
    assert not alive, alive  # the worker processes are gone with the client
    assert all(r["outcome"] == "completed" for r in kept)
    res = subprocess.run(
        sweep_cmd(spec, out, "--workers", "1", "--resume"), capture_output=True, timeout=200, check=False
    )
    assert res.returncode == 0, res.stderr.decode()
    assert f"{4 - len(kept)} flown" in res.stdout.decode(), res.stdout.decode()
    keys = sorted(r["key"] for r in ResultTable(out).read().to_pylist())
    assert keys == [f"vib_w500/pi/{i}" for i in range(4)]
