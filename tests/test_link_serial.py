"""A flight over a serial link: ``asd-mav --connect /dev/pts/N,921600`` through a pseudo-terminal pair.

The test owns the pty's master side and bridges it to the real SITL process over loopback UDP, one MAVLink
frame per datagram each way (what a serial↔UDP router such as mavlink-router does). The companion opens the
slave side with pyserial at 921600 baud, as it would a flight controller's USB or UART port. The traffic per
simulated second is checked against what 921600 baud carries (8N1: 92 160 bytes/s), so the same flight fits a
real serial link; ``--connect`` errors name what is wrong.
"""

from __future__ import annotations

import os
import select
import socket
import subprocess
import sys
import termios
import threading
import tty
from pathlib import Path

import pytest

from asd_mav.companion.sim import stop_process
from asd_mav.mav import mavlink
from asd_mav.mcaplog.reader import load_topics

BAUD = 921600
BYTES_PER_S = BAUD // 10  # 8 data bits, start and stop bit
SITL = [sys.executable, "-m", "sitl_plant", "--lockstep-timeout-ms", "1000"]
ASD_MAV = [sys.executable, "-m", "asd_mav.cli", "--scenario", "hover"]


class PtyBridge(threading.Thread):
    """pty master ↔ UDP: serial bytes framed into MAVLink datagrams, datagrams written as bytes."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        self.slave_path = os.ttyname(self.slave)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port: int = self.sock.getsockname()[1]
        self.sitl: tuple[str, int] | None = None
        self.to_serial = 0  # bytes written to the companion
        self.from_serial = 0  # bytes read from the companion
        self.slave_speed: int | None = None
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.is_set():
            ready, _, _ = select.select([self.master, self.sock], [], [], 0.05)
            if self.sock in ready:
                data, self.sitl = self.sock.recvfrom(65535)
                os.write(self.master, data)
                self.to_serial += len(data)
            if self.master in ready:
                try:
                    chunk = os.read(self.master, 65536)
                except OSError:  # the companion closed the slave side
                    chunk = b""
                self.from_serial += len(chunk)
                if self.slave_speed is None:
                    self.slave_speed = termios.tcgetattr(self.slave)[5]  # ospeed set by pyserial
                for msg in self._parser.parse_buffer(chunk) or []:
                    if self.sitl is not None and not isinstance(msg, mavlink.MAVLink_bad_data):
                        self.sock.sendto(msg.get_msgbuf(), self.sitl)

    def close(self) -> None:
        self._halt.set()
        self.join(5)
        self.sock.close()
        os.close(self.master)
        os.close(self.slave)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_flight_over_a_pty_pair_at_921600_baud_completes(tmp_path: Path) -> None:
    bridge = PtyBridge()
    bridge.start()
    sitl_log, comp_log = tmp_path / "sitl.mcap", tmp_path / "companion.mcap"
    sitl = subprocess.Popen(
        [*SITL, "--udp", str(bridge.port), "--lockstep", "--seed", "6", "--log", str(sitl_log)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        done = subprocess.run(
            [
                *ASD_MAV,
                "--connect",
                f"{bridge.slave_path},{BAUD}",
                "--duration-s",
                "3",
                "--log",
                str(comp_log),
            ],
            capture_output=True,
            text=True,
            timeout=240,
        )
    finally:
        assert stop_process(sitl) == 0  # type: ignore[arg-type]
        bridge.close()
    assert done.returncode == 0, done.stderr[-2000:]
    assert "completed: scenario 'hover' flown, landed and disarmed" in done.stderr
    assert f"pymavlink {bridge.slave_path}" in done.stderr  # it really went through the serial device
    assert bridge.slave_speed == termios.B921600
    ctrl = load_topics(comp_log, {"/controller": ["t_ns"]}).topic("/controller")["t_ns"]
    sim_s = (ctrl[-1] - ctrl[0]) / 1e9
    assert len(ctrl) > 0.9 * 500 * sim_s  # the 500 Hz loop ran at its rate over the link
    stats = load_topics(sitl_log, {"/sitl/truth": ["t_ns"]}).topic("/sitl/truth")["t_ns"]
    flight_s = (stats[-1] - stats[0]) / 1e9
    per_s = (bridge.to_serial / flight_s, bridge.from_serial / flight_s)
    print(f"serial traffic per simulated second: to the companion {per_s[0]:.0f} B/s, from it {per_s[1]:.0f}")
    assert max(per_s) < BYTES_PER_S  # the flight fits a real 921600-baud link


@pytest.mark.parametrize(
    ("url", "words"),
    [
        ("foo", "not a known address"),
        ("/dev/ttyNOSUCH0,921600", "no such device /dev/ttyNOSUCH0"),
        ("/dev/pts,fast", "bad baud rate 'fast'"),
        ("/dev/pts", "/dev/pts is not a serial device"),
        ("tcp:127.0.0.1:99999", "out of range"),
    ],
)
def test_connect_errors_say_what_is_wrong(url: str, words: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "asd_mav.cli", "--connect", url], capture_output=True, text=True, timeout=60
    )
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and words in lines[0], done.stderr
