"""MAVLink transports: a light UDP socket path for latency, and pymavlink's for everything else.

A transport moves whole MAVLink messages. ``receive(timeout_s)`` waits for at most one datagram (or one
message on a stream link) and returns what it carried with the receipt times; ``send(msg)`` packs and
sends one message to the current peer. Receipt times: ``recv_mono_ns`` (monotonic ns, for latency) and
``recv_wall_ns`` (wall ns since the UNIX epoch, for logs), read right after the datagram arrived.
"""

from __future__ import annotations

import errno
import importlib.util
import os
import select
import socket
import stat
import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from asd_mav.errors import AsdMavError
from asd_mav.link.fastpath import pack_frame
from asd_mav.mav import mavlink, mavutil
from asd_mav.signing import SigningGuard
from asd_mav.timebase import Clock, SystemClock

#: Our own identity on the link (brief: companion sysid 1, compid 191).
COMPANION_SYSTEM = 1
COMPANION_COMPONENT = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER


class LinkClosedError(AsdMavError):
    """The other end is gone (connection refused / closed)."""


@dataclass(frozen=True, slots=True)
class Received:
    """The messages of one datagram, with where they came from and when they arrived."""

    messages: tuple[mavlink.MAVLink_message, ...]
    address: tuple[str, int] | None
    recv_mono_ns: int
    recv_wall_ns: int
    bad_bytes: int = 0


@dataclass(frozen=True, slots=True)
class RawDatagram:
    """One datagram's bytes as received, before parsing."""

    data: bytes
    address: tuple[str, int]
    recv_mono_ns: int
    recv_wall_ns: int


class Transport(Protocol):
    """A bidirectional MAVLink message link."""

    description: str

    def receive(self, timeout_s: float) -> Received | None: ...

    def send(self, msg: mavlink.MAVLink_message) -> bytes: ...

    def set_peer(self, address: tuple[str, int] | None) -> None: ...

    def close(self) -> None: ...


#: a spinning wait that loses the core for this long (s) stops spinning: another process wants it
SPIN_PREEMPTED_S = 100e-6


@runtime_checkable
class DatagramTransport(Transport, Protocol):
    """A transport that can hand over a datagram's bytes before parsing them (the loop's fast path answers a
    HIGHRES_IMU from the bytes, then parses for the logs), and says whether its receive queue is backing up.

    ``signed``: incoming frames need their signatures checked, which only the full parse does.
    ``backlog_since_mono_ns``: monotonic ns since which every receive has left more datagrams waiting (None:
    the queue emptied at the last receive).
    ``spins_preempted``: how many spinning waits lost the core (``receive_raw``'s ``spin_s``).
    """

    signed: bool
    backlog_since_mono_ns: int | None
    spins_preempted: int

    def receive_raw(self, timeout_s: float, spin_s: float = 0.0) -> RawDatagram | None: ...

    def parse(self, raw: RawDatagram) -> Received: ...


class UdpTransport:
    """UDP on a plain socket: whole datagrams into ``parse_buffer``, ``sendto`` out.

    ``listen=(host, port)`` binds there and answers whoever the session picks as peer (the ground-station
    convention of ``asd-mav --udp 14550``); ``connect=(host, port)`` sends to a fixed address from an
    ephemeral port (pymavlink's ``udpout``).
    """

    def __init__(
        self,
        *,
        listen: tuple[str, int] | None = None,
        connect: tuple[str, int] | None = None,
        clock: Clock | None = None,
        source_system: int = COMPANION_SYSTEM,
        source_component: int = COMPANION_COMPONENT,
    ) -> None:
        if (listen is None) == (connect is None):
            raise ValueError("give exactly one of listen= or connect=")
        self._clock: Clock = clock or SystemClock()
        #: our monotonic clock (ns) just before the last datagram went to the socket: when a message left,
        #: its framing done (what the TIMESYNC request leg and a setpoint's release are both measured from)
        self.wrote_mono_ns = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._peer: tuple[str, int] | None = None
        try:
            if listen is not None:
                # exclusive on purpose (no SO_REUSEADDR/SO_REUSEPORT): with a shared port the newest socket
                # gets every datagram, and a second companion would take over a flying vehicle
                self._sock.bind(listen)
                self.description = f"udp listen {listen[0]}:{listen[1]}"
            else:
                assert connect is not None
                self._peer = connect
                self._sock.connect(connect)
                self.description = f"udp to {connect[0]}:{connect[1]}"
        except OSError as exc:
            self._sock.close()
            where = listen or connect
            assert where is not None
            if exc.errno == errno.EADDRINUSE:
                raise AsdMavError(
                    f"cannot listen on UDP {where[0]}:{where[1]}: address in use (another companion or "
                    "ground station has this port; one companion per vehicle)"
                ) from None
            raise AsdMavError(f"cannot open UDP {where[0]}:{where[1]}: {exc.strerror}") from None
        self._connected = connect is not None
        self._sock.setblocking(False)
        self._parser = mavlink.MAVLink(None, source_system, source_component)
        self._parser.robust_parsing = True
        self._packer = mavlink.MAVLink(None, source_system, source_component)
        self.signed = False
        self.spins_preempted = 0
        self._poller = select.poll()
        self._poller.register(self._sock, select.POLLIN)
        #: monotonic ns since which every receive has left more datagrams waiting (None: the queue emptied):
        #: a queue that does not empty for long means the reader is slower than the stream (a stall of the
        #: process only starts the count when it resumes, and the backlog then drains at once)
        self.backlog_since_mono_ns: int | None = None

    def enable_signing(self, guard: SigningGuard) -> None:
        """MAVLink 2 signing (``asd_mav.signing``): sign what we send, drop unsigned or bad input."""
        guard.install(self._packer, verify_incoming=False)
        guard.install(self._parser, sign_outgoing=False)
        self.signed = True

    @property
    def local_address(self) -> tuple[str, int]:
        addr: tuple[str, int] = self._sock.getsockname()
        return addr

    @property
    def peer(self) -> tuple[str, int] | None:
        return self._peer

    def set_peer(self, address: tuple[str, int] | None) -> None:
        if not self._connected and address is not None:
            self._peer = address

    def fileno(self) -> int:
        return self._sock.fileno()

    def receive(self, timeout_s: float) -> Received | None:
        """One datagram's messages, waiting at most ``timeout_s``; None when nothing came."""
        raw = self.receive_raw(timeout_s)
        return None if raw is None else self.parse(raw)

    def receive_raw(self, timeout_s: float, spin_s: float = 0.0) -> RawDatagram | None:
        """One datagram's bytes and receipt times (parse later with :meth:`parse`), waiting at most
        ``timeout_s``: the first ``spin_s`` polling the socket (a datagram that comes then is read without a
        sleeping thread's wake-up, and the code after it runs on a warm core; this costs the core, and stops
        when the wait loses the core for ``SPIN_PREEMPTED_S``), then asleep."""
        got = self._read()
        if got is None:
            self.backlog_since_mono_ns = None
            if timeout_s <= 0:
                return None
            got = self._wait_read(timeout_s, spin_s)
            if got is None:
                return None
        data, addr = got
        mono = self._clock.monotonic_ns()
        wall = self._clock.wall_ns()
        if not self._poller.poll(0):
            self.backlog_since_mono_ns = None
        elif self.backlog_since_mono_ns is None:
            self.backlog_since_mono_ns = mono
        if not self._connected and self._peer is None:
            self._peer = addr
        return RawDatagram(data, addr, mono, wall)

    def _read(self) -> tuple[bytes, tuple[str, int]] | None:
        """One datagram if one is waiting (the socket does not block)."""
        try:
            got: tuple[bytes, tuple[str, int]] = self._sock.recvfrom(65535)
        except BlockingIOError:
            return None
        except ConnectionRefusedError:
            raise LinkClosedError(f"{self.description}: connection refused (autopilot gone)") from None
        return got

    def _wait_read(self, timeout_s: float, spin_s: float) -> tuple[bytes, tuple[str, int]] | None:
        """Wait ≤ ``timeout_s`` (real time: the OS clock, which ``select`` keeps) for a datagram; read it."""
        now = time.monotonic()
        end = now + timeout_s
        if spin_s > 0:
            stop = min(end, now + spin_s)
            while True:
                if (got := self._read()) is not None:
                    return got
                last, now = now, time.monotonic()
                if now >= stop:
                    break
                if now - last > SPIN_PREEMPTED_S:
                    self.spins_preempted += 1
                    break
        left = end - now
        if left <= 0 or not select.select([self._sock], [], [], left)[0]:
            return None
        return self._read()

    def parse(self, raw: RawDatagram) -> Received:
        """The messages in one datagram (a datagram is self-contained)."""
        msgs = self._parser.parse_buffer(raw.data) or []
        parser = self._parser
        if parser.buf_index < len(parser.buf):  # a datagram is self-contained: drop a partial frame
            bad_tail = len(parser.buf) - parser.buf_index
            parser.buf = bytearray()
            parser.buf_index = 0
            parser.expected_length = mavlink.HEADER_LEN_V1 + 2
        else:
            bad_tail = 0
        good = tuple(m for m in msgs if not isinstance(m, mavlink.MAVLink_bad_data))
        bad = sum(len(m.get_msgbuf()) for m in msgs if isinstance(m, mavlink.MAVLink_bad_data))
        return Received(good, raw.address, raw.recv_mono_ns, raw.recv_wall_ns, bad + bad_tail)

    def send(self, msg: mavlink.MAVLink_message) -> bytes:
        """Pack and send one message to the peer; returns the bytes (empty when there is no peer yet)."""
        buf: bytes = msg.pack(self._packer)
        self._packer.seq = (self._packer.seq + 1) % 256
        return self._write(buf)

    def send_payload(self, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
        """Frame and send one message's packed payload, as :meth:`send` would send that message (the same
        sequence and source); returns the bytes. Unsigned links only: a signed one needs :meth:`send`."""
        if self.signed:
            raise AsdMavError("send_payload cannot sign: use send")
        packer = self._packer
        seq = packer.seq
        packer.seq = (seq + 1) % 256
        return self._write(pack_frame(seq, packer.srcSystem, packer.srcComponent, msg_id, crc_extra, payload))

    def _write(self, buf: bytes) -> bytes:
        self.wrote_mono_ns = self._clock.monotonic_ns()
        try:
            if self._connected:
                self._sock.send(buf)
            elif self._peer is not None:
                self._sock.sendto(buf, self._peer)
            else:
                return b""
        except ConnectionRefusedError:
            raise LinkClosedError(f"{self.description}: connection refused (autopilot gone)") from None
        except OSError as exc:
            if exc.errno in (errno.ENOBUFS, errno.EAGAIN):
                return b""
            raise
        return buf

    def close(self) -> None:
        self._sock.close()


class PymavlinkTransport:
    """Any pymavlink address (tcp:, serial device, udpin:/udpout: too) through ``mavlink_connection``."""

    def __init__(self, url: str, *, clock: Clock | None = None, baud: int = 921600) -> None:
        self._clock: Clock = clock or SystemClock()
        try:
            self._conn = mavutil.mavlink_connection(
                url,
                baud=baud,
                source_system=COMPANION_SYSTEM,
                source_component=COMPANION_COMPONENT,
                dialect="ardupilotmega",
                autoreconnect=False,
            )
        except Exception as exc:  # pymavlink raises bare exceptions of many kinds
            raise AsdMavError(f"cannot open MAVLink connection {url!r}: {exc}") from None
        self._conn.mav.robust_parsing = True
        self.description = f"pymavlink {url}"
        self.signed = False

    def enable_signing(self, guard: SigningGuard) -> None:
        """MAVLink 2 signing (``asd_mav.signing``): sign what we send, drop unsigned or bad input."""
        guard.install(self._conn.mav)
        self.signed = True

    def set_peer(self, address: tuple[str, int] | None) -> None:
        """pymavlink tracks its own peer."""

    def receive(self, timeout_s: float) -> Received | None:
        msg = self._conn.recv_match(blocking=timeout_s > 0, timeout=max(timeout_s, 0.0))
        if msg is None:
            return None
        mono = self._clock.monotonic_ns()
        wall = self._clock.wall_ns()
        if msg.get_type() == "BAD_DATA":
            return Received((), None, mono, wall, len(msg.get_msgbuf()))
        return Received((msg,), None, mono, wall)

    def send(self, msg: mavlink.MAVLink_message) -> bytes:
        mav = self._conn.mav
        buf: bytes = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        self._conn.write(buf)
        return buf

    def close(self) -> None:
        self._conn.close()


def parse_host_port(text: str, default_host: str) -> tuple[str, int]:
    """``"14550"``, ``"host:14550"`` → (host, port); a bad port is an AsdMavError naming it."""
    host, _, port_s = text.rpartition(":")
    try:
        port = int(port_s)
    except ValueError:
        raise AsdMavError(f"bad UDP port {port_s!r} in {text!r}") from None
    if not 0 < port < 65536:
        raise AsdMavError(f"UDP port {port} out of range 1..65535")
    return (host or default_host, port)


#: what ``--connect`` understands, for error messages
CONNECT_FORMS = "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, or a serial device /dev/...[,BAUD]"
DEFAULT_BAUD = 921600


def open_transport(url: str, clock: Clock | None = None) -> UdpTransport | PymavlinkTransport:
    """A transport for a pymavlink-style address; udpin:/udpout: use the light socket path, tcp: and serial
    devices (``/dev/ttyACM0`` or ``/dev/ttyACM0,921600``) pymavlink's. A bad address is an AsdMavError saying
    what is wrong (unknown form, no such device, no permission, pyserial missing)."""
    if url.startswith("udpin:"):
        return UdpTransport(listen=parse_host_port(url[6:], "0.0.0.0"), clock=clock)
    if url.startswith("udpout:"):
        return UdpTransport(connect=parse_host_port(url[7:], "127.0.0.1"), clock=clock)
    if url.startswith("udp:"):  # pymavlink: udp: listens
        return UdpTransport(listen=parse_host_port(url[4:], "0.0.0.0"), clock=clock)
    if url.startswith(("tcp:", "tcpin:")):
        parse_host_port(url.split(":", 1)[1], "127.0.0.1")  # a bad port is named before pymavlink sees it
        return PymavlinkTransport(url, clock=clock)
    device, baud = parse_serial(url)
    return PymavlinkTransport(device, clock=clock, baud=baud)


def parse_serial(url: str) -> tuple[str, int]:
    """``DEVICE[,BAUD]`` → (device, baud), checked: a character device we may open, pyserial present."""
    device, _, baud_s = url.partition(",")
    if not (device.startswith("/dev/") or device.upper().startswith("COM")):
        raise AsdMavError(f"--connect {url!r}: not a known address (use {CONNECT_FORMS})")
    try:
        baud = int(baud_s) if baud_s else DEFAULT_BAUD
    except ValueError:
        raise AsdMavError(f"--connect {url!r}: bad baud rate {baud_s!r} (e.g. 921600)") from None
    if not 0 < baud <= 20_000_000:
        raise AsdMavError(f"--connect {url!r}: baud rate {baud} out of range")
    if device.startswith("/dev/"):
        try:
            st = os.stat(device)
        except FileNotFoundError:
            raise AsdMavError(
                f"--connect {url!r}: no such device {device} (is the flight controller plugged in?)"
            ) from None
        if not stat.S_ISCHR(st.st_mode):
            raise AsdMavError(f"--connect {url!r}: {device} is not a serial device")
        if not os.access(device, os.R_OK | os.W_OK):
            raise AsdMavError(
                f"--connect {url!r}: permission denied on {device} (add the user to its group, e.g. dialout)"
            )
    if importlib.util.find_spec("serial") is None:  # pymavlink opens serial ports through pyserial
        raise AsdMavError(f"--connect {url!r}: serial links need pyserial (pip install pyserial)")
    return device, baud
