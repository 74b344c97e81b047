"""Start the real SITL process on free ports and talk to it with pymavlink over loopback UDP.

Usage::

    with running_sitl("--lockstep", "--seed", "3", log_path=tmp_path / "sitl.mcap") as sitl:
        hb = sitl.wait_for("HEARTBEAT", timeout_s=5)
        ack = sitl.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

The client socket is bound first on a free port and the SITL is told to send there (``--udp PORT``), so there
is no port race; the SITL's own address is learned from its first datagram. On exit the process gets SIGTERM
and must end with status 0 within a bounded time (else it is killed and the test fails).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeAlias

from asd_mav.mav import mavlink

Message: TypeAlias = Any  # a pymavlink message (fields are dynamic attributes)


class SitlClient:
    """A pymavlink endpoint (default sysid 1 / compid 191, the companion) on a bound UDP socket."""

    def __init__(self, *, system_id: int = 1, component_id: int = 191) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port: int = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.sitl_address: tuple[str, int] | None = None
        self.process: subprocess.Popen[bytes] | None = None
        self.stderr_path: Path | None = None

    def close(self) -> None:
        self.sock.close()

    # -- sending
    def send(self, msg: Message) -> None:
        """Pack and send to the SITL (its address must be known: wait for a message first)."""
        if self.sitl_address is None:
            raise RuntimeError("SITL address unknown: receive something first")
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(buf, self.sitl_address)

    def send_raw(self, data: bytes) -> None:
        if self.sitl_address is None:
            raise RuntimeError("SITL address unknown: receive something first")
        self.sock.sendto(data, self.sitl_address)

    # -- receiving
    def recv(self, timeout_s: float) -> list[Message]:
        """Messages of the next datagram (empty list on timeout)."""
        self.sock.settimeout(max(1e-4, timeout_s))
        try:
            data, addr = self.sock.recvfrom(65535)
        except TimeoutError:
            return []
        self.sitl_address = addr
        out = self.mav.parse_buffer(data) or []
        return [m for m in out if not isinstance(m, mavlink.MAVLink_bad_data | mavlink.MAVLink_unknown)]

    def wait_for(
        self,
        type_name: str,
        timeout_s: float = 5.0,
        predicate: Callable[[Message], bool] | None = None,
        on_message: Callable[[Message], None] | None = None,
    ) -> Message:
        """The first ``type_name`` message (matching ``predicate``) within ``timeout_s`` (wall), else raise.

        ``on_message`` sees every message received meanwhile (e.g. to answer HIGHRES_IMU in lockstep).
        """
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"no {type_name} within {timeout_s} s")
            for m in self.recv(remaining):
                if on_message is not None:
                    on_message(m)
                if m.get_type() == type_name and (predicate is None or predicate(m)):
                    return m

    def command(
        self,
        command: int,
        p1: float = 0.0,
        p2: float = 0.0,
        p3: float = 0.0,
        p4: float = 0.0,
        p5: float = 0.0,
        p6: float = 0.0,
        p7: float = 0.0,
        *,
        target_system: int = 1,
        target_component: int = 1,
        timeout_s: float = 5.0,
        on_message: Callable[[Message], None] | None = None,
    ) -> Message:
        """Send COMMAND_LONG and return its COMMAND_ACK."""
        self.send(
            mavlink.MAVLink_command_long_message(
                target_system, target_component, command, 0, p1, p2, p3, p4, p5, p6, p7
            )
        )
        return self.wait_for("COMMAND_ACK", timeout_s, lambda m: m.command == command, on_message=on_message)

    def actuator_setpoint(self, time_usec: int, controls: Sequence[float]) -> None:
        """SET_ACTUATOR_CONTROL_TARGET group 0 stamped ``time_usec`` (roll, pitch, yaw, thrust normalised)."""
        c = [*controls, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:8]
        self.send(mavlink.MAVLink_set_actuator_control_target_message(time_usec, 0, 1, 1, c))

    def rates_setpoint(self, time_boot_ms: int, rates: Sequence[float], thrust: float) -> None:
        """SET_ATTITUDE_TARGET with ATTITUDE_IGNORE: body rates (rad/s, FRD) and thrust in [0, 1]."""
        self.send(
            mavlink.MAVLink_set_attitude_target_message(
                time_boot_ms, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], rates[0], rates[1], rates[2], thrust
            )
        )


def sitl_command(client_port: int, *args: str) -> list[str]:
    """The command line that starts the SITL sending to ``client_port`` (ends if the test process dies)."""
    return [sys.executable, "-m", "sitl_plant", "--udp", str(client_port), "--exit-with-parent", *args]


@contextmanager
def running_sitl(
    *args: str,
    log_path: str | os.PathLike[str] | None = None,
    startup_timeout_s: float = 20.0,
    stop_timeout_s: float = 15.0,
    client: SitlClient | None = None,
) -> Iterator[SitlClient]:
    """Run ``python -m sitl_plant --udp <client port> *args`` until the block ends; yields the client.

    Waits (bounded) for the first HEARTBEAT before yielding. On exit: SIGTERM, wait, and assert exit status 0.
    """
    cl = client or SitlClient()
    extra = [*args] if "--api-udp" in args else ["--api-udp", "0", *args]  # one link unless a test wants two
    if log_path is not None:
        extra += ["--log", str(log_path)]
    err = tempfile.NamedTemporaryFile(prefix="sitl-", suffix=".stderr", delete=False)  # noqa: SIM115
    cl.stderr_path = Path(err.name)
    proc = subprocess.Popen(sitl_command(cl.port, *extra), stdout=subprocess.DEVNULL, stderr=err)
    cl.process = proc
    ok = False
    try:
        try:
            cl.wait_for("HEARTBEAT", startup_timeout_s)
        except TimeoutError:
            proc.kill()
            proc.wait(5)
            raise RuntimeError(f"SITL did not start: {cl.stderr_path.read_text()[-2000:]}") from None
        yield cl
        ok = True
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        rc: int | None
        try:
            rc = proc.wait(stop_timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
            rc = None
        err.close()
        cl.close()
        if ok and rc != 0:
            raise AssertionError(f"SITL ended with {rc}: {cl.stderr_path.read_text()[-2000:]}")
        if rc == 0:
            cl.stderr_path.unlink(missing_ok=True)


def read_mcap(
    path: str | os.PathLike[str], topics: Sequence[str] | None = None
) -> dict[str, list[tuple[int, dict]]]:
    """Messages per topic as (publish_time_ns, decoded JSON) from an MCAP file."""
    import json

    from mcap.reader import make_reader

    out: dict[str, list[tuple[int, dict]]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages(topics=list(topics) if topics else None):
            out.setdefault(channel.topic, []).append((message.publish_time, json.loads(message.data)))
    return out
