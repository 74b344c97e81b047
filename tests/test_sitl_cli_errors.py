"""``sitl-plant`` refuses bad options with one line naming the option, exit 2 (never a traceback)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--seed", "-1"], "--seed: must be ≥ 0"),
        (["--udp", "70000"], "--udp: must be a UDP port 1..65535"),
        (["--udp", "0"], "--udp: must be a UDP port 1..65535"),
        (["--bind-port", "-3"], "--bind-port"),
        (["--payload-kg", "50"], "--payload-kg: 50 kg on a 1.4 kg airframe weighs 504.1 N"),
        (["--remote-host", "999.1.1.1"], "--remote-host: not an IPv4 address"),
        (["--link-baud", "300"], "--link-baud: must be 0 (none) or 1200..20000000, got 300"),
    ],
)
def test_bad_options_are_one_line_errors(args: list[str], words: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "sitl_plant", *args, "--duration-s", "0.01"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and words in lines[0], done.stderr


def test_a_non_utf8_airframe_file_is_named(tmp_path: Path) -> None:
    bad = tmp_path / "frame.toml"
    bad.write_bytes("# h\xe9licoptère\n[airframe]\n".encode("latin-1"))
    done = subprocess.run(
        [sys.executable, "-m", "sitl_plant", "--airframe", str(bad), "--duration-s", "0.01"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2 and f"{bad}: file: is not UTF-8 text" in done.stderr, done.stderr
