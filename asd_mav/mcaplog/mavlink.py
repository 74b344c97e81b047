"""Logging of MAVLink messages: one channel per direction and message name."""

from __future__ import annotations

import functools
import operator
from collections.abc import Callable
from typing import Any, Literal

from asd_mav.mav import mavlink
from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.writer import SessionLog

Direction = Literal["in", "out"]
_VERDICT_ATTR = "_asd_verdict"


def set_verdict(msg: mavlink.MAVLink_message, verdict: str) -> None:
    """Note what the receiver decided about ``msg``: ``topics.ACCEPTED`` or why it was rejected (logged
    with it as ``_verdict``; the analysis uses accepted messages only)."""
    setattr(msg, _VERDICT_ATTR, verdict)


def verdict_of(msg: mavlink.MAVLink_message) -> str | None:
    """The verdict noted on ``msg``, if any."""
    v = getattr(msg, _VERDICT_ATTR, None)
    return v if isinstance(v, str) else None


def message_time_ns(msg: mavlink.MAVLink_message) -> int | None:
    """The message's own time in ns since boot (``time_usec`` or ``time_boot_ms``), if it has one."""
    t_us = getattr(msg, "time_usec", None)
    if isinstance(t_us, int):
        return t_us * 1000
    t_ms = getattr(msg, "time_boot_ms", None)
    if isinstance(t_ms, int):
        return t_ms * 1_000_000
    return None


@functools.cache
def _plan(cls: type) -> tuple[tuple[str, ...], Callable[[Any], Any], tuple[str, ...]]:
    """Field names, a C-level getter of all of them, and the fields that need converting (arrays, char)."""
    names = tuple(cls.fieldnames)  # type: ignore[attr-defined]
    types = cls.fieldtypes  # type: ignore[attr-defined]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # type: ignore[attr-defined]
    special = tuple(n for n, t in zip(names, types, strict=True) if lengths[n] > 0 or t == "char")
    getter = operator.attrgetter(*names) if names else (lambda _m: ())
    return names, getter, special


def message_fields(msg: mavlink.MAVLink_message) -> dict[str, object]:
    """Same result as :func:`asd_mav.mav.message_to_dict` (arrays as lists, char[] as str), about twice as
    fast: the per-type field plan is computed once. This runs for every message in and out."""
    names, getter, special = _plan(type(msg))  # type: ignore[arg-type]  # (mypy: type[Any] vs Hashable)
    vals = getter(msg)
    out: dict[str, object] = dict(zip(names, vals, strict=True)) if len(names) != 1 else {names[0]: vals}
    for n in special:
        v = out[n]
        if isinstance(v, bytes | bytearray):
            out[n] = v.decode("utf-8", errors="replace").rstrip("\x00")
        elif isinstance(v, tuple):
            out[n] = list(v)
    return out


def log_mavlink(
    log: SessionLog, direction: Direction, msg: mavlink.MAVLink_message, wall_ns: int | None = None
) -> None:
    """Log ``msg`` on ``/mavlink/<direction>/<NAME>`` with its fields, source ids and (when one was noted)
    its verdict as JSON; ``wall_ns``: when it was received or sent (default: now). The payload is built by
    the log's writer thread when it has one."""
    log.write_built(
        T.mavlink_topic(direction, msg.get_type()),
        message_payload,
        msg,
        publish_time_ns=message_time_ns(msg),
        wall_ns=wall_ns,
    )


def message_payload(msg: mavlink.MAVLink_message) -> dict[str, object]:
    """A message's logged fields: its own, the source ids and (when one was noted) its verdict."""
    payload = message_fields(msg)
    payload[T.SRC_SYSTEM_FIELD] = msg.get_srcSystem()
    payload[T.SRC_COMPONENT_FIELD] = msg.get_srcComponent()
    verdict = getattr(msg, _VERDICT_ATTR, None)
    if verdict is not None:
        payload[T.VERDICT_FIELD] = verdict
    return payload
