"""The sitl-plant command line: help with units, clear one-line errors, overrides."""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import free_udp_port
from numpy.testing import assert_allclose

from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.reader import load_topics
from sitl_plant.cli import apply_overrides, build_parser, main
from sitl_plant.config import SitlConfig


def test_help_states_units(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for unit in ("Hz", "kg", "N,", "wall ms", "simulated time", "PORT"):
        assert unit in out


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--airframe", "no/such.toml"], "no/such.toml: file: not found"),
        (["--payload-kg", "nan"], "--payload-kg"),
        (["--harmonic-amplitude-n", "-1"], "--harmonic-amplitude-n"),
        (["--physics-hz", "1000"], "physics_hz"),
        (["--duration-s", "0"], "--duration-s"),
        (["--peers", "1:x"], "--peers: each entry is SYSID:COMPID"),
        (["--api-udp", "70000"], "--api-udp"),
        (["--prearm-delay-s", "-1"], "--prearm-delay-s"),
        (["--link-jitter-s", "nan"], "--link-jitter-s"),
        (["--link-jitter-s", "0.5"], "--link-jitter-s"),
    ],
)
def test_bad_options_exit_2_with_one_clear_line(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and err[0].startswith("sitl-plant: error:")


def test_bad_airframe_field_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "af.toml"
    f.write_text("[airframe]\nmass_kg = 1.4\nwingspan_m = 3.0\n")
    assert main(["--airframe", str(f)]) == 2
    assert "airframe.wingspan_m: unknown key" in capsys.readouterr().err


def test_overrides() -> None:
    args = build_parser().parse_args(
        [
            "--payload-kg",
            "0.145",
            "--harmonic-amplitude-n",
            "0.1",
            "--physics-hz",
            "4000",
            "--lockstep-timeout-ms",
            "50",
            "--link-jitter-s",
            "0.0027",
        ]
    )
    cfg = apply_overrides(SitlConfig(), args)
    assert cfg.payload.mass_kg == 0.145 and cfg.sim.physics_hz == 4000 and cfg.sim.lockstep_timeout_ms == 50
    assert cfg.autopilot.link_jitter_s == 0.0027
    assert [h.rotor for h in cfg.harmonics] == [1, 2, 3, 4]
    assert_allclose(
        [h.phase_rad for h in cfg.harmonics], [0, math.pi / 2, math.pi, 3 * math.pi / 2], rtol=1e-12
    )
    none = apply_overrides(cfg, build_parser().parse_args(["--harmonic-amplitude-n", "0"]))
    assert none.harmonics == ()


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie left for its new parent to reap has exited)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def test_a_sitl_with_exit_with_parent_stops_and_closes_its_log_when_its_parent_dies(tmp_path: Path) -> None:
    """A lockstep SITL started by a process that then dies by SIGKILL (a companion killed mid-flight) stops
    within a second and ends its log with the outcome "its parent process exited"."""
    log = tmp_path / "sitl.mcap"
    port = free_udp_port()
    parent = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import subprocess, sys, time\n"
            f"p = subprocess.Popen([sys.executable, '-m', 'sitl_plant', '--udp', '{port}', '--lockstep', "
            f"'--exit-with-parent', '--log', {str(log)!r}])\n"
            "print(p.pid, flush=True)\n"
            "time.sleep(600)\n",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,  # the SITL's too: its start line comes once its signals and watch are set
        text=True,
    )
    try:
        assert parent.stdout is not None and parent.stderr is not None
        child = int(parent.stdout.readline())
        assert parent.stderr.readline().startswith("sitl-plant: px4, lockstep")
        assert _alive(child)
        parent.kill()
        parent.wait(10)
        deadline = time.monotonic() + 10.0
        while _alive(child) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(child)
    finally:
        parent.kill()
        parent.wait(10)
        for pipe in (parent.stdout, parent.stderr):
            if pipe is not None:
                pipe.close()
    outcome = load_topics(log, [T.OUTCOME]).record("outcome")
    assert outcome["kind"] == "stopped" and outcome["text"] == "its parent process exited", outcome
