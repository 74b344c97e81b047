"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) answered as by an autopilot without a file system.

The SITL has no files: AUTOPILOT_VERSION does not claim MAV_PROTOCOL_CAPABILITY_FTP, and every request gets
its NAK at once with the error the MAVLink FTP service defines for it — nothing to list, open, read or
remove (FileNotFound), no open session (InvalidSession), nothing writable (FileProtected), an opcode it does
not know (UnknownCommand). A ground station that tries FTP first (MAVProxy fetches ``@PARAM/param.pck``
before the parameter protocol) then falls back at once instead of waiting for its timeout. Stateless, so a
request resent with the same sequence number gets the same answer, as the protocol asks.
"""

from __future__ import annotations

import enum
import struct
from typing import Any, TypeAlias

from asd_mav.mav import mavlink

Message: TypeAlias = Any  # a pymavlink message

HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst_complete, padding, offset
PAYLOAD_LEN = 251


class Op(enum.IntEnum):
    """FTP opcodes (the MAVLink FTP service's numbering)."""

    NONE = 0
    TERMINATE_SESSION = 1
    RESET_SESSIONS = 2
    LIST_DIRECTORY = 3
    OPEN_FILE_RO = 4
    READ_FILE = 5
    CREATE_FILE = 6
    WRITE_FILE = 7
    REMOVE_FILE = 8
    CREATE_DIRECTORY = 9
    REMOVE_DIRECTORY = 10
    OPEN_FILE_WO = 11
    TRUNCATE_FILE = 12
    RENAME = 13
    CALC_FILE_CRC32 = 14
    BURST_READ_FILE = 15
    LIST_DIRECTORY_WITH_TIME = 16  # ArduPilot's extension
    ACK = 128
    NAK = 129


class FtpError(enum.IntEnum):
    """NAK error codes, payload data[0]."""

    FAIL = 1
    INVALID_SESSION = 4
    UNKNOWN_COMMAND = 7
    FILE_PROTECTED = 9
    FILE_NOT_FOUND = 10


_ERRORS: dict[int, FtpError] = {
    **dict.fromkeys(
        (
            Op.LIST_DIRECTORY,
            Op.OPEN_FILE_RO,
            Op.REMOVE_FILE,
            Op.REMOVE_DIRECTORY,
            Op.TRUNCATE_FILE,
            Op.RENAME,
            Op.CALC_FILE_CRC32,
            Op.LIST_DIRECTORY_WITH_TIME,
        ),
        FtpError.FILE_NOT_FOUND,
    ),
    **dict.fromkeys(
        (Op.TERMINATE_SESSION, Op.READ_FILE, Op.WRITE_FILE, Op.BURST_READ_FILE), FtpError.INVALID_SESSION
    ),
    **dict.fromkeys((Op.CREATE_FILE, Op.CREATE_DIRECTORY, Op.OPEN_FILE_WO), FtpError.FILE_PROTECTED),
}


def ftp_reply(msg: Message) -> Message | None:
    """The answer to one FILE_TRANSFER_PROTOCOL request (None: too short to be one, or itself a reply).

    ACK for None and ResetSessions (nothing to reset), NAK with the error of ``_ERRORS`` otherwise; the reply
    goes to the sender's system and component, with the request's sequence number + 1 and its session."""
    data = bytes(msg.payload)
    if len(data) < HEADER.size:
        return None
    seq, session, opcode, _, _, _, _, _ = HEADER.unpack_from(data)
    if opcode in (Op.ACK, Op.NAK):
        return None
    if opcode in (Op.NONE, Op.RESET_SESSIONS):
        out, body = Op.ACK, b""
    else:
        out, body = Op.NAK, bytes((_ERRORS.get(opcode, FtpError.UNKNOWN_COMMAND),))
    head = HEADER.pack((seq + 1) & 0xFFFF, session, out, len(body), opcode, 0, 0, 0)
    payload = (head + body).ljust(PAYLOAD_LEN, b"\0")
    return mavlink.MAVLink_file_transfer_protocol_message(
        0, msg.get_srcSystem(), msg.get_srcComponent(), list(payload)
    )
