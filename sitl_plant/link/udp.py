"""MAVLink 2 over UDP with a plain socket: whole datagrams in, packed messages out.

Like PX4 SITL towards a ground station: the plant binds its own socket, sends to a configured remote
(default 127.0.0.1:14550) and, once a configured peer speaks, answers the address that peer last sent from.
"""

from __future__ import annotations

import select
import socket
import struct
import sys
from dataclasses import dataclass, field
from types import TracebackType

from asd_mav.mav import mavlink

HEADER_LEN_V1 = 6
MAX_DATAGRAM_BYTES = 1400  # bundles stay below a typical path MTU
#: Linux's SO_TIMESTAMPNS (the kernel's receipt time of each datagram, CLOCK_REALTIME, as a timespec);
#: Python's socket module does not name it
SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@qq")


@dataclass(frozen=True, slots=True)
class Datagram:
    """One received datagram: the messages it held, reasons for any bytes that did not decode, the sender."""

    messages: tuple[mavlink.MAVLink_message, ...]
    malformed: tuple[str, ...]
    unknown_ids: tuple[int, ...]
    sender: tuple[str, int]
    #: when the kernel received it (CLOCK_REALTIME ns, as ``Clock.wall_ns``); None where not available
    arrived_wall_ns: int | None = None


@dataclass(slots=True)
class LinkCounters:
    """Traffic counters."""

    datagrams_in: int = 0
    messages_in: int = 0
    messages_out: int = 0
    send_errors: int = 0
    extra: dict[str, int] = field(default_factory=dict)


def _kernel_time(ancillary: list[tuple[int, int, bytes]]) -> int | None:
    """The SO_TIMESTAMPNS receipt time (ns, CLOCK_REALTIME) in a datagram's ancillary data, if there."""
    for level, kind, raw in ancillary:
        if kind == SO_TIMESTAMPNS and level == socket.SOL_SOCKET and len(raw) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(raw)
            return int(sec) * 1_000_000_000 + int(nsec)
    return None


class UdpLink:
    """A bound, non-blocking UDP socket with a MAVLink 2 encoder/decoder (``system_id``/``component_id``)."""

    def __init__(
        self,
        *,
        remote: tuple[str, int] = ("127.0.0.1", 14550),
        bind: tuple[str, int] = ("127.0.0.1", 0),
        system_id: int = 1,
        component_id: int = 1,
    ) -> None:
        self.remote = remote
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(bind)
        self._sock.setblocking(False)
        self._stamped = sys.platform == "linux"
        if self._stamped:
            self._sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.local_address: tuple[str, int] = self._sock.getsockname()
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.counters = LinkCounters()
        self._closed = False

    def fileno(self) -> int:
        return self._sock.fileno()

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Pack (sets msg's header) and send to the current remote; an unreachable remote is counted."""
        mav = self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        try:
            self._sock.sendto(buf, self.remote)
            self.counters.messages_out += 1
        except OSError:
            self.counters.send_errors += 1

    def send_many(self, msgs: list[mavlink.MAVLink_message]) -> None:
        """Pack messages into as few datagrams (≤ ``MAX_DATAGRAM_BYTES``, in order) as fit, as PX4 does;
        a receiver feeding each whole datagram to ``parse_buffer`` gets them all back."""
        mav = self.mav
        buf = bytearray()
        n = 0
        for msg in msgs:
            b = msg.pack(mav)
            mav.seq = (mav.seq + 1) % 256
            if buf and len(buf) + len(b) > MAX_DATAGRAM_BYTES:
                self._sendto(bytes(buf), n)
                buf = bytearray()
                n = 0
            buf += b
            n += 1
        if buf:
            self._sendto(bytes(buf), n)

    def _sendto(self, data: bytes, count: int) -> None:
        try:
            self._sock.sendto(data, self.remote)
            self.counters.messages_out += count
        except OSError:
            self.counters.send_errors += 1

    def wait(self, timeout_s: float) -> bool:
        """Block until a datagram is readable or ``timeout_s`` passes; True when readable."""
        r, _, _ = select.select([self._sock], [], [], max(0.0, timeout_s))
        return bool(r)

    def receive(self) -> list[Datagram]:
        """Every datagram waiting now, each parsed whole, with the kernel's receipt time where it has one."""
        out: list[Datagram] = []
        space = socket.CMSG_SPACE(_TIMESPEC.size)
        while True:
            arrived = None
            try:
                if self._stamped:
                    data, anc, _, addr = self._sock.recvmsg(65535, space)
                    for level, kind, raw in anc:
                        if (
                            kind == SO_TIMESTAMPNS
                            and level == socket.SOL_SOCKET
                            and len(raw) >= _TIMESPEC.size
                        ):
                            sec, nsec = _TIMESPEC.unpack_from(raw)
                            arrived = sec * 1_000_000_000 + nsec
                else:
                    data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:  # ICMP from an earlier send to a closed port
                continue
            self.counters.datagrams_in += 1
            out.append(self.parse(data, addr, arrived))

    def parse(self, data: bytes, sender: tuple[str, int], arrived_wall_ns: int | None = None) -> Datagram:
        """Decode one datagram; leftover partial bytes are reported and discarded, never carried over."""
        mav = self.mav
        msgs: list[mavlink.MAVLink_message] = []
        bad: list[str] = []
        unknown: list[int] = []
        try:
            decoded = mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises assorted errors on hostile input
            decoded = []
            bad.append(f"{type(exc).__name__}: {exc}"[:80])
        for m in decoded:
            if isinstance(m, mavlink.MAVLink_bad_data):
                bad.append(str(m.reason)[:80])
            elif isinstance(m, mavlink.MAVLink_unknown):
                unknown.append(m.get_msgId())
            else:
                msgs.append(m)
        if mav.buf_len() > 0:
            bad.append(f"truncated: {mav.buf_len()} bytes left")
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = HEADER_LEN_V1 + 2
        self.counters.messages_in += len(msgs)
        return Datagram(tuple(msgs), tuple(bad), tuple(unknown), sender, arrived_wall_ns)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._sock.close()

    def __enter__(self) -> UdpLink:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
