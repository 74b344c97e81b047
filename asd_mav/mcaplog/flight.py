"""The flight record's metadata: what flew (the resolved design), whom it flew with (the autopilot's identity
and the negotiated stream rates). The outcome is written by :meth:`SessionLog.record_outcome`.

Each function returns a plain mapping for :meth:`SessionLog.add_record` (values are stored as JSON).
"""

from __future__ import annotations

import dataclasses
import enum
import inspect
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from asd_mav.mav import mavlink

#: nesting depth and list length up to which a controller's runtime coefficients are recorded
_MAX_DEPTH = 6
_MAX_LIST = 256


def _enum_name(prefix: str, value: int) -> str:
    entries = mavlink.enums.get(prefix, {})
    entry = entries.get(value)
    return entry.name if entry is not None else str(value)


def autopilot_record(
    hb: mavlink.MAVLink_message, dialect: str, address: tuple[str, int] | None
) -> dict[str, Any]:
    """The autopilot's identity from the HEARTBEAT that selected it."""
    return {
        "dialect": dialect,
        "system_id": hb.get_srcSystem(),
        "component_id": hb.get_srcComponent(),
        "autopilot": _enum_name("MAV_AUTOPILOT", int(hb.autopilot)),
        "vehicle_type": _enum_name("MAV_TYPE", int(hb.type)),
        "mavlink_version": int(hb.mavlink_version),
        "address": f"{address[0]}:{address[1]}" if address else None,
    }


def streams_record(streams: Sequence[Any], refused: Sequence[str]) -> dict[str, Any]:
    """The message rates asked for (Hz) and the optional requests the autopilot refused."""
    names = {m_id: cls.msgname for m_id, cls in mavlink.mavlink_map.items()}
    return {
        "requested_hz": {names.get(s.msg_id, str(s.msg_id)): s.rate_hz for s in streams},
        "optional": [names.get(s.msg_id, str(s.msg_id)) for s in streams if s.optional],
        "refused": list(refused),
    }


def design_record(
    *, kind: str, output: str, loop_period_s: float, config: Any, controller: Any, source: Path | None
) -> dict[str, Any]:
    """The resolved design that flew: the controller config after defaults (gains, Λ, filters q/ω0,
    discretisation, ``[tracked]`` parameters), the loop period (s) and the runtime controller's coefficients
    (the discretised matrices, per axis), plus the file it came from."""
    return {
        "kind": kind,
        "output": output,
        "loop_period_s": loop_period_s,
        "config_path": str(source) if source is not None else None,
        "config": _plain(config, 0),
        "runtime": {"class": type(controller).__name__, "coefficients": _plain(controller, 0)},
    }


def _plain(v: Any, depth: int) -> Any:
    """JSON-ready view of a dataclass, object, mapping or sequence of numbers (private state included,
    callables and modules left out)."""
    if isinstance(v, bool | int | str) or v is None:
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else str(v)
    if isinstance(v, enum.Enum):
        return v.value if isinstance(v.value, int | str | float) else v.name
    if isinstance(v, Path):
        return str(v)
    if depth >= _MAX_DEPTH:
        return repr(v)[:200]
    tolist = getattr(v, "tolist", None)
    if callable(tolist) and type(v).__module__.startswith("numpy"):
        return _plain(tolist(), depth)
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _plain(getattr(v, f.name), depth + 1) for f in dataclasses.fields(v)}
    if isinstance(v, Mapping):
        return {str(k): _plain(x, depth) for k, x in list(v.items())[:_MAX_LIST]}
    if isinstance(v, list | tuple):
        return [_plain(x, depth) for x in v[:_MAX_LIST]]
    attrs: dict[str, Any] = {}
    names = list(getattr(v, "__dict__", {}))
    for cls in type(v).__mro__:
        names += [n for n in getattr(cls, "__slots__", ()) if n not in names]
    for n in names:
        x = getattr(v, n, None)
        if inspect.isroutine(x) or inspect.ismodule(x):
            continue
        attrs[n.lstrip("_")] = _plain(x, depth + 1)
    return attrs if attrs else repr(v)[:200]
