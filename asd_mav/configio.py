"""Load TOML tables into frozen dataclasses, with errors that name the file and the field.

Every config dataclass in the project is a frozen dataclass whose field names carry their units
(``inertia_kg_m2``, ``rotor_speed_rad_s``). Fields of type ``float``, ``int``, ``bool``, ``str``,
``tuple[float, ...]`` (fixed or variable length), ``tuple[tuple[float, ...], ...]`` and nested
dataclasses are supported. A field with a default may be omitted; an unknown key is an error.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from asd_mav.errors import ConfigError

T = TypeVar("T")


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a missing or unparsable file is a ConfigError naming it."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError("file", "not found", str(p)) from None
    except OSError as exc:
        raise ConfigError("file", f"cannot be read ({exc.strerror})", str(p)) from None
    except UnicodeDecodeError as exc:
        raise ConfigError("file", f"is not UTF-8 text (byte {exc.start})", str(p)) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("file", f"is not valid TOML ({exc})", str(p)) from None


def load_dataclass(cls: type[T], table: Mapping[str, Any], source: str | None = None, prefix: str = "") -> T:
    """Build ``cls`` from a TOML table, checking every field's type and finiteness.

    ``prefix`` is the dotted path of ``table`` inside the file, used in messages (``design.epsilon_s``).
    Range checks beyond types belong in the dataclass's ``__post_init__`` (raise ConfigError there).
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    if not isinstance(table, Mapping):
        raise ConfigError(prefix or "<root>", "must be a table", source)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        expected = sorted(fields)
        raise ConfigError(_join(prefix, unknown[0]), f"unknown key (expected one of {expected})", source)
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        dotted = _join(prefix, name)
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(dotted, "missing", source)
            continue
        kwargs[name] = _convert(hints[name], table[name], dotted, source)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        if exc.source is None and source is not None:
            raise ConfigError(_join(prefix, exc.field), exc.problem, source) from None
        raise


def load_file(cls: type[T], path: str | Path, section: str | None = None) -> T:
    """Load ``cls`` from a TOML file, optionally from one top-level ``[section]``."""
    data: Any = read_toml(path)
    if section is not None:
        if section not in data:
            raise ConfigError(section, "missing section", str(path))
        data = data[section]
    return load_dataclass(cls, data, str(path), section or "")


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _convert(tp: Any, value: Any, dotted: str, source: str | None) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        non_none = [a for a in args if a is not type(None)]
        if value is None and len(non_none) != len(args):
            return None
        if len(non_none) == 1:
            return _convert(non_none[0], value, dotted, source)
        raise TypeError(f"unsupported union for {dotted}: {tp!r}")
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return load_dataclass(tp, value, source, dotted)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(dotted, f"must be true or false, got {value!r}", source)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(dotted, f"must be an integer, got {value!r}", source)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(dotted, f"must be a number, got {value!r}", source)
        if not math.isfinite(value):
            raise ConfigError(dotted, f"must be finite, got {value!r}", source)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(dotted, f"must be a string, got {value!r}", source)
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(dotted, f"must be an array, got {value!r}", source)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{dotted}[{i}]", source) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(dotted, f"must have {len(args)} elements, got {len(value)}", source)
        pairs = enumerate(zip(args, value, strict=True))
        return tuple(_convert(a, v, f"{dotted}[{i}]", source) for i, (a, v) in pairs)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError:
            allowed = [m.value for m in tp]
            raise ConfigError(dotted, f"must be one of {allowed}, got {value!r}", source) from None
    raise TypeError(f"unsupported config field type for {dotted}: {tp!r}")
