"""Benchmark: decoding a logged datagram's frames into their records, by the log's own decoder and by
pymavlink's parser (the same records either way: ``tests/test_mcaplog_datagram.py``).

    .venv/bin/python bench/log_decode.py [--repeats 7] [--number 2000]

The datagrams are the ones the companion logs every step: the SITL's bundle (ESC telemetry, position,
attitude, HIGHRES_IMU) in, the setpoint out. Prints the best of ``--repeats`` runs of ``--number`` calls of
``mcaplog.mavlink.datagram_records`` each, µs per datagram.
"""

from __future__ import annotations

import argparse
import functools
import timeit
from collections.abc import Callable
from typing import Any

from asd_mav.mav import mavlink
from asd_mav.mcaplog import mavlink as M


def datagrams() -> dict[str, tuple[M.Direction, bytes, tuple[str | None, ...]]]:
    """The bundle in (4 frames, verdicts) and the setpoint out (1 frame), packed by pymavlink."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    bundle = [
        mav.esc_telemetry_1_to_4_encode(
            [0] * 4, [0] * 4, [0] * 4, [0] * 4, [4700, 4701, 4702, 4703], [0] * 4
        ),
        mav.local_position_ned_encode(1000, 0.1, -0.2, -1.5, 0.0, 0.01, -0.02),
        mav.attitude_encode(1000, 0.01, -0.02, 1.5, 0.1, 0.2, 0.3),
        mav.highres_imu_encode(1_000_000, 0.1, 0.2, -9.8, 0.01, 0.02, -0.03, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0),
    ]
    comp = mavlink.MAVLink(None, srcSystem=255, srcComponent=191)
    sp = comp.set_actuator_control_target_encode(1_000_000, 0, 1, 1, [0.01, -0.02, 0.0, 0.5, 0, 0, 0, 0])
    return {
        "bundle in (4 frames)": ("in", b"".join(m.pack(mav) for m in bundle), ("accepted",) * 4),
        "setpoint out (1 frame)": ("out", sp.pack(comp), (None,)),
    }


def best_us(fn: Callable[[], Any], number: int, repeats: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeats)) / number * 1e6


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--number", type=int, default=2000)
    args = p.parse_args()
    for name, (direction, data, verdicts) in datagrams().items():
        src: tuple[M.Direction, bytes, tuple[str | None, ...]] = (direction, data, verdicts)
        assert M.datagram_records(src) == M.parsed_datagram_records(src)
        fast = best_us(functools.partial(M.datagram_records, src), args.number, args.repeats)
        slow = best_us(functools.partial(M.parsed_datagram_records, src), args.number, args.repeats)
        print(
            f"{name:<24} own decoder {fast:6.1f} µs, pymavlink's parser {slow:6.1f} µs ({slow / fast:.1f}×)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
