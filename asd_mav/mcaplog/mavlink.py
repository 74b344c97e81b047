"""Logging of MAVLink messages: one channel per direction and message name."""

from __future__ import annotations

import functools
import importlib
import operator
import threading
from collections.abc import Callable
from typing import Any, Literal

from asd_mav.mav import frame_payload, mavlink, split_frames
from asd_mav.mcaplog import topics as T
from asd_mav.mcaplog.writer import SessionLog, event_payload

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
    cls = type(msg)
    return _fields(cls, _plan(cls)[1](msg))  # type: ignore[arg-type]  # (mypy: type[Any] vs Hashable)


def _fields(cls: type, vals: Any) -> dict[str, object]:
    """The field dict of a message of class ``cls`` from its getter's ``vals``."""
    names, _getter, special = _plan(cls)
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
    its verdict as JSON; ``wall_ns``: when it was received or sent (default: now). The caller's thread only
    takes the field values (:func:`message_values`); the payload is built where the log writes (its writer
    thread or process, if it has one). A log that keeps no traffic (``logs_traffic``) notes its time only."""
    if not log.logs_traffic:
        log.note_publish_time(message_time_ns(msg))
        return
    log.write_built(
        T.mavlink_topic(direction, msg.get_type()),
        payload_of_values,
        message_values(msg),
        publish_time_ns=message_time_ns(msg),
        wall_ns=wall_ns,
    )


#: one datagram to log: its direction, bytes (whole, valid MAVLink frames), one verdict per frame (None: no
#: verdict, as for what is sent) and when it was received or sent (wall ns)
Datagram = tuple[Direction, bytes, tuple[str | None, ...], int]


def log_mavlink_datagram(
    log: SessionLog, direction: Direction, data: bytes, verdicts: tuple[str | None, ...], wall_ns: int
) -> None:
    """Log the messages of one datagram of whole, valid MAVLink frames as :func:`log_mavlink` logs each
    (``verdicts``: one per frame, in order; None: no verdict, as for what is sent), decoded from ``data``
    where the log writes: the loop that read or packed the datagram never pays pymavlink for its log."""
    log_mavlink_datagrams(log, ((direction, data, verdicts, wall_ns),))


def log_mavlink_datagrams(log: SessionLog, datagrams: tuple[Datagram, ...]) -> None:
    """Log the messages of each of ``datagrams`` in order, as :func:`log_mavlink_datagram` does, as one work
    item: a loop iteration's traffic in and out costs the loop one hand-over, not one a datagram."""
    log.write_built_many(datagrams_records, datagrams)


def datagram_of_messages(
    direction: Direction, msgs: tuple[mavlink.MAVLink_message, ...], wall_ns: int
) -> Datagram | None:
    """The parsed messages of one datagram as a :data:`Datagram` of their frames' own bytes (``get_msgbuf``)
    and verdicts, so they are logged as one; None if one of them has no bytes (log each on its fields)."""
    bufs = [m.get_msgbuf() for m in msgs]
    if not all(isinstance(b, bytes | bytearray) and b for b in bufs):
        return None
    return direction, b"".join(bufs), tuple(getattr(m, _VERDICT_ATTR, None) for m in msgs), wall_ns


def log_mavlink_messages(
    log: SessionLog, direction: Direction, msgs: tuple[mavlink.MAVLink_message, ...], wall_ns: int
) -> None:
    """Log the parsed messages of one datagram as :func:`log_mavlink` logs each, from the frames' own bytes
    and verdicts as :func:`log_mavlink_datagram` does (:func:`datagram_of_messages`): one work item for the
    datagram, not one field-value copy per message on the loop. A message without its bytes is logged on
    its fields."""
    gram = datagram_of_messages(direction, msgs, wall_ns)
    if gram is not None:
        log_mavlink_datagrams(log, (gram,))
        return
    for m in msgs:
        log_mavlink(log, direction, m, wall_ns=wall_ns)


@functools.cache
def _decoder(msg_id: int) -> tuple[Callable[[bytes], Any], int] | None:
    """How pymavlink's ``decode`` makes a message of id ``msg_id`` from its payload: (a function of the
    zero-padded payload giving the message, as ``decode`` builds it; the unpacked size); None for an id the
    dialect does not know."""
    cls: Any = mavlink.mavlink_map.get(msg_id)
    if cls is None:
        return None
    unpack = cls.unpacker.unpack
    order, lengths = tuple(cls.orders), tuple(cls.lengths)
    if sum(lengths) == len(lengths):  # no arrays: one struct element a field, in wire order
        wire = [(o, 1) for o in order]
    else:
        wire = [(sum(lengths[:o]), lengths[o]) for o in order]
    has_bytes = any(c in cls.unpacker.format for c in "sc")

    def message(payload: bytes) -> Any:
        t = unpack(payload)
        args = [t[tip] if n == 1 or isinstance(t[tip], bytes) else list(t[tip : tip + n]) for tip, n in wire]
        if has_bytes:  # strings end at their trailing NULs, as ``decode`` ends them
            args = [v.rstrip(b"\x00") if isinstance(v, bytes) else v for v in args]
        return cls(*args)  # (the class's own __init__: char[] fields become str as pymavlink makes them)

    return message, cls.unpacker.size


def _frames_messages(data: bytes) -> list[tuple[Any, int, int]] | None:
    """(message, source system, source component) of each frame of ``data``, as pymavlink's ``decode``
    builds them, without its parser: for a datagram of whole unsigned MAVLink 2 frames of known ids, each
    with a good CRC (:func:`asd_mav.mav.split_frames`, :func:`~asd_mav.mav.frame_payload`); None for anything
    else (pymavlink decides)."""
    frames = split_frames(data)
    if frames is None:
        return None
    out = []
    for f in frames:
        dec = _decoder(f[2])
        if dec is None:
            return None
        message, size = dec
        payload = frame_payload(data, f, size)
        if payload is None:
            return None
        out.append((message(payload), f[0], f[1]))
    return out


#: the parsers of :func:`datagram_records`, one per thread (flights in threads of one process log inline,
#: each from its own loop thread); each only ever holds one datagram
_PARSERS = threading.local()


def datagram_records(
    source: tuple[Direction, bytes, tuple[str | None, ...]],
) -> list[tuple[str, dict[str, object], int | None]]:
    """``(topic, payload, publish_time_ns)`` of each message of a :func:`log_mavlink_datagram` datagram.
    Frames this module decodes itself (:func:`_frames_messages`: what the SITL and the companion send) skip
    pymavlink's parser, at the same result."""
    direction, data, verdicts = source
    frames = _frames_messages(data)
    if frames is not None and len(frames) == len(verdicts):
        recs = []
        for (msg, src, comp), verdict in zip(frames, verdicts, strict=True):
            cls = type(msg)
            payload = _payload(cls, _plan(cls)[1](msg), src, comp, verdict)  # type: ignore[arg-type]
            recs.append((T.mavlink_topic(direction, msg.msgname), payload, message_time_ns(msg)))
        return recs
    return parsed_datagram_records(source)


def parsed_datagram_records(
    source: tuple[Direction, bytes, tuple[str | None, ...]],
) -> list[tuple[str, dict[str, object], int | None]]:
    """:func:`datagram_records` through pymavlink's parser, whatever the frames: what it falls back on."""
    direction, data, verdicts = source
    parser: mavlink.MAVLink | None = getattr(_PARSERS, "parser", None)
    if parser is None:
        parser = _PARSERS.parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
    msgs = [m for m in parser.parse_buffer(data) or () if not isinstance(m, mavlink.MAVLink_bad_data)]
    parser.buf, parser.buf_index = bytearray(), 0
    if len(msgs) != len(verdicts):
        raise ValueError(f"datagram of {len(msgs)} messages logged with {len(verdicts)} verdicts")
    out = []
    for msg, verdict in zip(msgs, verdicts, strict=True):
        if verdict is not None:
            set_verdict(msg, verdict)
        out.append((T.mavlink_topic(direction, msg.get_type()), message_payload(msg), message_time_ns(msg)))
    return out


def datagrams_records(
    datagrams: tuple[Datagram, ...],
) -> list[tuple[str, dict[str, object], int | None, int]]:
    """``(topic, payload, publish_time_ns, wall_ns)`` of each message of :func:`log_mavlink_datagrams`'s
    datagrams, in order; a datagram that cannot be decoded as it was described (:func:`datagram_records`'s
    ValueError) gives an ``/events`` record saying so in its place, and the others are logged."""
    out: list[tuple[str, dict[str, object], int | None, int]] = []
    for direction, data, verdicts, wall_ns in datagrams:
        try:
            recs = datagram_records((direction, data, verdicts))
        except ValueError as exc:
            text = f"a datagram {direction} ({len(data)} bytes) was left out of the log: {exc}"
            out.append((T.EVENTS, event_payload("log_datagram_error", text, {}), None, wall_ns))
            continue
        out += [(topic, payload, pub_ns, wall_ns) for topic, payload, pub_ns in recs]
    return out


#: a message as plain data (cheap to pickle): its class's name (:func:`class_name`), field values, source
#: system and component, verdict
MessageValues = tuple[str, Any, int, int, str | None]


@functools.cache
def class_name(cls: type) -> str:
    """``module:qualname`` of a message class (a pickled class costs ≈ 5 µs; its name, a string, far less)."""
    return f"{cls.__module__}:{cls.__qualname__}"


@functools.cache
def _class(name: str) -> type:
    module, _, qualname = name.partition(":")
    cls: type = getattr(importlib.import_module(module), qualname)
    return cls


def message_values(msg: mavlink.MAVLink_message) -> MessageValues:
    """``msg``'s class name, field values (one C-level call), source ids and verdict: what its payload is
    built from, taken now (the message object may be reused) and cheap to hand to another process."""
    cls = type(msg)
    return (
        class_name(cls),  # type: ignore[arg-type]  # (mypy: type[Any] vs Hashable)
        _plan(cls)[1](msg),  # type: ignore[arg-type]
        msg.get_srcSystem(),
        msg.get_srcComponent(),
        getattr(msg, _VERDICT_ATTR, None),
    )


def payload_of_values(v: MessageValues) -> dict[str, object]:
    """The logged payload of :func:`message_values`: as :func:`message_payload` of the message."""
    name, vals, src, comp, verdict = v
    return _payload(_class(name), vals, src, comp, verdict)


def _payload(cls: type, vals: Any, src: int, comp: int, verdict: str | None) -> dict[str, object]:
    """The logged payload of a message of class ``cls`` from its getter's ``vals``, source ids and verdict."""
    out = _fields(cls, vals)
    out[T.SRC_SYSTEM_FIELD] = src
    out[T.SRC_COMPONENT_FIELD] = comp
    if verdict is not None:
        out[T.VERDICT_FIELD] = verdict
    return out


def message_payload(msg: mavlink.MAVLink_message) -> dict[str, object]:
    """A message's logged fields: its own, the source ids and (when one was noted) its verdict."""
    return payload_of_values(message_values(msg))
