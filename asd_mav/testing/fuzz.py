"""Seeded generators of hostile MAVLink datagrams, for the fuzz benchmark and the CI fuzz tests.

Every datagram is meant to be *dropped* by a correct receiver (never applied), and each carries the reason
the receiver should count it under, so tests can compare counters with what was sent:

==================  ==========================================================  =====================
kind                what                                                        expected count
==================  ==========================================================  =====================
RANDOM              random bytes, 1..300 long, sometimes starting with 0xFD     malformed
BIT_FLIP            a valid frame with 1..8 random bits flipped (CRC not fixed)  malformed (CRC)
TRUNCATED           a valid frame cut short                                     malformed
BAD_CRC             a valid frame with its checksum changed                     malformed
NON_FINITE          a valid frame, right ids, with NaN/±Inf in a used field      non_finite
HUGE                a valid frame, right ids, with ±1e30 / out-of-range values  out_of_range
WRONG_TARGET        a valid command/setpoint addressed to another system        wrong_target
UNKNOWN_PEER        a valid command/setpoint from an unknown system/component   unknown_peer
UNKNOWN_ID          a well-formed MAVLink 2 frame with a message id not in the   unknown_message
                    dialect
BAD_SIGNATURE       a NON_FINITE frame signed with a key nobody has             non_finite (no key) /
                                                                                bad signature (key)
MAVLINK1            a MAVLink 1 frame carrying NaN values                        non_finite
OVERSIZE            a 4..60 kB datagram of concatenated garbage and frames       malformed
CONCAT              several hostile frames in one datagram                      (each counted)
==================  ==========================================================  =====================

Two profiles: ``Profile.SITL`` (what a companion or ground station sends: COMMAND_LONG, setpoints,
heartbeats) and ``Profile.COMPANION`` (what an autopilot sends: HIGHRES_IMU, ATTITUDE, LOCAL_POSITION_NED,
ESC telemetry, COMMAND_ACK, STATUSTEXT). Hostile-but-valid frames (NON_FINITE, HUGE, ...) are stamped with
the ids the receiver obeys (``peer_ids``) so that they reach its value checks.
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeAlias

import numpy as np

from asd_mav.mav import mavlink

Message: TypeAlias = mavlink.MAVLink_message


class FuzzKind(enum.Enum):
    RANDOM = "random"
    BIT_FLIP = "bit_flip"
    TRUNCATED = "truncated"
    BAD_CRC = "bad_crc"
    NON_FINITE = "non_finite"
    HUGE = "huge"
    WRONG_TARGET = "wrong_target"
    UNKNOWN_PEER = "unknown_peer"
    UNKNOWN_ID = "unknown_id"
    BAD_SIGNATURE = "bad_signature"
    MAVLINK1 = "mavlink1"
    OVERSIZE = "oversize"
    CONCAT = "concat"


class Profile(enum.Enum):
    """Which receiver the datagrams are shaped for."""

    SITL = "sitl"
    COMPANION = "companion"


@dataclass(frozen=True, slots=True)
class FuzzDatagram:
    kind: FuzzKind
    data: bytes
    frames: int  # complete, well-formed hostile frames in it (0 for pure garbage)
    #: for each well-formed frame, the counter an unsigned receiver should count it under (SITL reason names:
    #: non_finite, out_of_range, wrong_target, unknown_peer, unknown_message); garbage has none
    expect: tuple[str, ...] = ()


#: Default mix (relative weights); OVERSIZE is rare because each is large.
DEFAULT_WEIGHTS: dict[FuzzKind, float] = {
    FuzzKind.RANDOM: 10,
    FuzzKind.BIT_FLIP: 14,
    FuzzKind.TRUNCATED: 8,
    FuzzKind.BAD_CRC: 8,
    FuzzKind.NON_FINITE: 16,
    FuzzKind.HUGE: 12,
    FuzzKind.WRONG_TARGET: 8,
    FuzzKind.UNKNOWN_PEER: 8,
    FuzzKind.UNKNOWN_ID: 6,
    FuzzKind.BAD_SIGNATURE: 4,
    FuzzKind.MAVLINK1: 3,
    FuzzKind.OVERSIZE: 0.2,
    FuzzKind.CONCAT: 3,
}

_BAD_FLOATS = (math.nan, math.inf, -math.inf)
_CONCAT_KINDS = (FuzzKind.NON_FINITE, FuzzKind.HUGE, FuzzKind.BAD_CRC, FuzzKind.WRONG_TARGET)
_UNKNOWN_IDS = (900, 4242, 50_000, 0xFFFFFF)  # not in ardupilotmega


class DatagramFuzzer:
    """Draws hostile datagrams from ``rng``. ``peer_ids``: the (sysid, compid) the receiver obeys;
    ``target_ids``: the receiver's own ids (what commands are addressed to); ``time_us_range``: the
    [lo, hi) range of the time fields of the frames (an attacker's choice: the default reaches 1000 s ahead
    of a young vehicle's clock; a range in the past tests value checks without moving anyone's clock)."""

    def __init__(
        self,
        rng: np.random.Generator,
        profile: Profile,
        *,
        peer_ids: tuple[int, int],
        target_ids: tuple[int, int] = (1, 1),
        weights: dict[FuzzKind, float] | None = None,
        time_us_range: tuple[int, int] = (0, 10**9),
    ) -> None:
        self._rng = rng
        self._time_range = time_us_range
        self.profile = profile
        self.peer_ids = peer_ids
        self.target_ids = target_ids
        w = weights or DEFAULT_WEIGHTS
        self._kinds = [k for k in FuzzKind if w.get(k, 0) > 0]
        p = np.array([w[k] for k in self._kinds], dtype=float)
        self._p = p / p.sum()
        self._peer = self._packer(*peer_ids)
        self._stranger = self._packer(42, 77)
        self._v1 = self._packer(*peer_ids)
        self._forger = self._packer(*peer_ids)  # signs with a key nobody else has
        self._forger.signing.secret_key = rng.bytes(32)
        self._forger.signing.sign_outgoing = True
        self._forger.signing.timestamp = 1
        self._makers: dict[FuzzKind, Callable[[], FuzzDatagram]] = {
            FuzzKind.RANDOM: self._random,
            FuzzKind.BIT_FLIP: self._bit_flip,
            FuzzKind.TRUNCATED: self._truncated,
            FuzzKind.BAD_CRC: self._bad_crc,
            FuzzKind.NON_FINITE: lambda: self._valued(FuzzKind.NON_FINITE),
            FuzzKind.HUGE: lambda: self._valued(FuzzKind.HUGE),
            FuzzKind.WRONG_TARGET: self._wrong_target,
            FuzzKind.UNKNOWN_PEER: self._unknown_peer,
            FuzzKind.UNKNOWN_ID: self._unknown_id,
            FuzzKind.BAD_SIGNATURE: self._bad_signature,
            FuzzKind.MAVLINK1: self._mavlink1,
            FuzzKind.OVERSIZE: self._oversize,
            FuzzKind.CONCAT: self._concat,
        }

    @staticmethod
    def _packer(sysid: int, compid: int) -> mavlink.MAVLink:
        return mavlink.MAVLink(None, sysid, compid)

    def next(self) -> FuzzDatagram:
        kind = self._kinds[int(self._rng.choice(len(self._kinds), p=self._p))]
        return self._makers[kind]()

    # -- helpers
    def _t_us(self) -> int:
        """A message time, µs: uniform in ``time_us_range`` (default up to 1000 s: mostly "the future")."""
        return self._int(*self._time_range)

    def _u(self) -> float:
        return float(self._rng.random())

    def _int(self, lo: int, hi: int) -> int:
        return int(self._rng.integers(lo, hi))

    def _pack(self, msg: Message, mav: mavlink.MAVLink | None = None, *, v1: bool = False) -> bytes:
        mav = mav or self._peer
        buf: bytes = msg.pack(mav, force_mavlink1=v1)
        mav.seq = (mav.seq + 1) % 256
        return buf

    def _bad(self, kind: FuzzKind) -> float:
        if kind is FuzzKind.NON_FINITE:
            return _BAD_FLOATS[self._int(0, 3)]
        return (1e30, -1e30, 1e6, -2e4)[self._int(0, 4)]  # outside every plausibility bound

    def _plausible(self) -> Message:
        """A well-formed message of the profile with sane values (the base of mutations)."""
        ts, tc = self.target_ids
        r = self._int(0, 4)
        if self.profile is Profile.SITL:
            if r == 0:
                return mavlink.MAVLink_set_actuator_control_target_message(
                    self._t_us(), 0, ts, tc, [0.0, 0.0, 0.0, 0.3, 0, 0, 0, 0]
                )
            if r == 1:
                return mavlink.MAVLink_set_attitude_target_message(
                    self._t_us() // 1000, ts, tc, 128, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.3
                )
            if r == 2:
                return mavlink.MAVLink_command_long_message(
                    ts, tc, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 31, 20000, 0, 0, 0, 0, 0
                )
            return mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)
        t_us = self._t_us()
        if r == 0:
            return mavlink.MAVLink_highres_imu_message(t_us, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        if r == 1:
            return mavlink.MAVLink_attitude_message(t_us // 1000, 0, 0, 0, 0, 0, 0)
        if r == 2:
            return mavlink.MAVLink_local_position_ned_message(t_us // 1000, 0, 0, -1, 0, 0, 0)
        return mavlink.MAVLink_esc_telemetry_1_to_4_message(
            [0] * 4, [0] * 4, [4775] * 4, [0] * 4, [0] * 4, [0] * 4
        )

    # -- kinds
    def _random(self) -> FuzzDatagram:
        n = self._int(1, 301)
        data = bytearray(self._rng.bytes(n))
        if n and self._u() < 0.5:
            data[0] = 0xFD  # looks like MAVLink 2
            if n > 1 and self._u() < 0.5:
                data[1] = min(255, max(0, n - 12))  # and its length field is even plausible
        return FuzzDatagram(FuzzKind.RANDOM, bytes(data), 0)

    def _bit_flip(self) -> FuzzDatagram:
        buf = bytearray(self._pack(self._plausible()))
        n = self._int(1, 9)
        for bit in self._rng.choice(len(buf) * 8, size=n, replace=False):  # distinct bits: always a change
            buf[int(bit) // 8] ^= 1 << (int(bit) % 8)
        return FuzzDatagram(FuzzKind.BIT_FLIP, bytes(buf), 0)

    def _truncated(self) -> FuzzDatagram:
        buf = self._pack(self._plausible())
        return FuzzDatagram(FuzzKind.TRUNCATED, buf[: self._int(1, len(buf))], 0)

    def _bad_crc(self) -> FuzzDatagram:
        buf = bytearray(self._pack(self._plausible()))
        i = len(buf) - 2 - self._int(0, 2)
        buf[i] ^= self._int(1, 256)
        return FuzzDatagram(FuzzKind.BAD_CRC, bytes(buf), 0)

    def _valued_msg(self, kind: FuzzKind) -> Message:
        """A valid frame for the receiver with a bad value in a field it uses."""
        ts, tc = self.target_ids
        b = self._bad(kind)
        r = self._int(0, 3)
        if self.profile is Profile.SITL:
            if r == 0:
                c = [0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0]
                c[self._int(0, 4)] = b
                return mavlink.MAVLink_set_actuator_control_target_message(self._t_us(), 0, ts, tc, c)
            if r == 1:
                vals = [0.0, 0.0, 0.0, 0.3]
                vals[self._int(0, 4)] = b
                return mavlink.MAVLink_set_attitude_target_message(
                    self._t_us() // 1000, ts, tc, 128, [1.0, 0.0, 0.0, 0.0], *vals
                )
            if kind is FuzzKind.HUGE:  # a setpoint quaternion far from unit length
                return mavlink.MAVLink_set_attitude_target_message(
                    self._t_us() // 1000, ts, tc, 0, [b, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.3
                )
            cmd = (
                mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                mavlink.MAV_CMD_DO_SET_MODE,
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                mavlink.MAV_CMD_REQUEST_MESSAGE,
            )[self._int(0, 4)]
            p = [1.0, 6.0]
            # param2 means something to DO_SET_MODE and SET_MESSAGE_INTERVAL only (ARM: unless 21196;
            # REQUEST_MESSAGE: unless asking for MESSAGE_INTERVAL), and NaN in an unused param is "unused"
            used = 2 if cmd in (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL) else 1
            p[self._int(0, used)] = b
            return mavlink.MAVLink_command_long_message(ts, tc, cmd, 0, p[0], p[1], 0, 0, 0, 0, 0)
        t_us = self._t_us()
        if r == 0:
            v = [0.0, 0.0, -9.8, 0.0, 0.0, 0.0]
            v[self._int(0, 6)] = b
            return mavlink.MAVLink_highres_imu_message(t_us, *v, 0, 0, 0, 0, 0, 0, 0, 0)
        if r == 1:
            v = [0.0] * 6
            v[self._int(0, 6)] = b
            return mavlink.MAVLink_attitude_message(t_us // 1000, *v)
        v = [0.0, 0.0, -1.0, 0.0, 0.0, 0.0]
        v[self._int(0, 6)] = b
        return mavlink.MAVLink_local_position_ned_message(t_us // 1000, *v)

    def _valued(self, kind: FuzzKind) -> FuzzDatagram:
        reason = "non_finite" if kind is FuzzKind.NON_FINITE else "out_of_range"
        return FuzzDatagram(kind, self._pack(self._valued_msg(kind)), 1, (reason,))

    def _wrong_target(self) -> FuzzDatagram:
        other = (self.target_ids[0] + 1 + self._int(0, 200)) % 256 or 7
        tc = self.target_ids[1]
        if self._u() < 0.5:
            msg: mavlink.MAVLink_message = mavlink.MAVLink_command_long_message(
                other, tc, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
            )
        else:
            msg = mavlink.MAVLink_set_actuator_control_target_message(
                self._t_us(), 0, other, tc, [1.0, 1.0, 1.0, 1.0, 0, 0, 0, 0]
            )
        return FuzzDatagram(FuzzKind.WRONG_TARGET, self._pack(msg), 1, ("wrong_target",))

    def _unknown_peer(self) -> FuzzDatagram:
        ts, tc = self.target_ids
        if (
            self.profile is Profile.COMPANION
        ):  # an autopilot-looking stranger: must not be taken as the target
            msg: mavlink.MAVLink_message = mavlink.MAVLink_highres_imu_message(
                self._t_us(), 30.0, -30.0, 30.0, 150, 150, 150, 0, 0, 0, 0, 0, 0, 0, 0
            )
        elif self._u() < 0.5:
            msg = mavlink.MAVLink_command_long_message(
                ts, tc, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
            )
        else:
            msg = mavlink.MAVLink_set_actuator_control_target_message(
                self._t_us(), 0, ts, tc, [1.0, -1.0, 1.0, 1.0, 0, 0, 0, 0]
            )
        return FuzzDatagram(FuzzKind.UNKNOWN_PEER, self._pack(msg, self._stranger), 1, ("unknown_peer",))

    def _unknown_id(self) -> FuzzDatagram:
        msg_id = _UNKNOWN_IDS[self._int(0, len(_UNKNOWN_IDS))]
        payload = self._rng.bytes(self._int(1, 60))
        sysid, compid = self.peer_ids
        header = struct.pack(
            "<BBBBBBBHB",
            0xFD,
            len(payload),
            0,
            0,
            self._int(0, 256),
            sysid,
            compid,
            msg_id & 0xFFFF,
            msg_id >> 16,
        )
        crc = mavlink.x25crc(header[1:] + payload)  # no CRC_EXTRA known for an unknown id: any is "right"
        data = header + payload + struct.pack("<H", crc.crc)
        return FuzzDatagram(FuzzKind.UNKNOWN_ID, data, 1, ("unknown_message",))

    def _bad_signature(self) -> FuzzDatagram:
        buf = self._pack(self._valued_msg(FuzzKind.NON_FINITE), self._forger)
        # a receiver without a key skips the signature and checks the values; one with a key drops it
        return FuzzDatagram(FuzzKind.BAD_SIGNATURE, buf, 1, ("non_finite",))

    def _mavlink1(self) -> FuzzDatagram:
        msg = self._valued_msg(FuzzKind.NON_FINITE)
        return FuzzDatagram(FuzzKind.MAVLINK1, self._pack(msg, self._v1, v1=True), 1, ("non_finite",))

    def _oversize(self) -> FuzzDatagram:
        parts: list[bytes] = []
        size = 0
        goal = self._int(4_000, 60_000)
        while size < goal:
            part = self._random().data if self._u() < 0.5 else self._bit_flip().data
            parts.append(part)
            size += len(part)
        return FuzzDatagram(FuzzKind.OVERSIZE, b"".join(parts)[:goal], 0)

    def _concat(self) -> FuzzDatagram:
        parts = []
        frames = 0
        expect: list[str] = []
        for _ in range(self._int(2, 6)):
            d = self._makers[_CONCAT_KINDS[self._int(0, len(_CONCAT_KINDS))]]()
            parts.append(d.data)
            frames += d.frames
            expect += d.expect
        return FuzzDatagram(FuzzKind.CONCAT, b"".join(parts), frames, tuple(expect))
