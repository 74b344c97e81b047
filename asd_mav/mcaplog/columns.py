"""JSON messages to numpy columns (the format-independent half of the reader): one ``orjson`` parse per batch,
one ``np.array`` call per column, types from the channel's JSON Schema."""

from __future__ import annotations

import contextlib
import json
import warnings
from collections.abc import Iterable, Mapping
from itertools import chain
from typing import Any

import numpy as np
import orjson


def decode_json_batch(
    buf: bytes, n: int, fields: Iterable[str] | None, schema: Mapping[str, Any]
) -> dict[str, np.ndarray]:
    """Columns of ``n`` JSON objects in ``buf`` (joined by commas), for ``fields`` (None: the schema's).

    Fields the schema does not list get no column (when the schema lists any).

    The batch is parsed once by ``orjson`` (one JSON array; ``json.loads`` if orjson refuses it, e.g. a NaN
    literal); each column is then built in one ``np.array`` call — fixed-length numeric arrays from one flat
    list — with the same types as :func:`_column` gives, except that a field the schema calls ``number``
    stays ``float64`` when a batch happens to hold only integers.
    """
    return _decode_array(b"[" + buf + b"]", n, fields, schema)


def _decode_array(
    text: bytes, n: int, fields: Iterable[str] | None, schema: Mapping[str, Any]
) -> dict[str, np.ndarray]:
    """:func:`decode_json_batch` of ``text``, the ``n`` objects as one JSON array."""
    try:
        msgs = orjson.loads(text)
    except orjson.JSONDecodeError:
        msgs = json.loads(text)
    if not isinstance(msgs, list) or len(msgs) != n:
        raise ValueError(f"expected {n} messages, decoded {len(msgs) if isinstance(msgs, list) else 1}")
    return columns_of(msgs, fields, schema)


def decode_rows(
    raw: list[bytes], fields: Iterable[str] | None, schema: Mapping[str, Any]
) -> tuple[dict[str, np.ndarray], list[int]]:
    """Columns of the JSON messages ``raw`` that are JSON objects, and the indexes of those that are not (left
    out of the columns). One parse for the batch; message by message only when the batch does not parse."""
    if not raw:
        return {}, []
    try:
        msgs = orjson.loads(b"[" + b",".join(raw) + b"]")
    except orjson.JSONDecodeError:
        msgs = [_loads_one(r) for r in raw]
    if not isinstance(msgs, list) or len(msgs) != len(raw):  # (a message holding "1],[2": one at a time)
        msgs = [_loads_one(r) for r in raw]
    bad = [i for i, m in enumerate(msgs) if type(m) is not dict]
    if bad:
        msgs = [m for m in msgs if type(m) is dict]
    return columns_of(msgs, fields, schema), bad


def _loads_one(raw: bytes) -> Any:
    try:
        return orjson.loads(raw)
    except orjson.JSONDecodeError:
        pass
    try:
        return json.loads(raw)  # (NaN/Infinity literals, which orjson refuses)
    except (ValueError, RecursionError):
        return None


def columns_of(
    msgs: list[Any], fields: Iterable[str] | None, schema: Mapping[str, Any]
) -> dict[str, np.ndarray]:
    """One column per field of the decoded messages ``msgs`` (None for a message without it): the schema's
    fields, or without one (its Schema record damaged) the fields the messages hold, in the order they first
    appear."""
    props: Mapping[str, Any] = schema.get("properties", {}) if isinstance(schema, Mapping) else {}
    if not isinstance(props, Mapping):
        props = {}
    if fields is None and not props:
        fields = dict.fromkeys(k for m in msgs if isinstance(m, dict) for k in m)
    names = [k for k in (list(props) if fields is None else list(fields)) if not props or k in props]
    if not names:
        return {}
    plain = set(map(type, msgs)) == {dict}
    out: dict[str, np.ndarray] = {}
    for key in names:
        vals: list[Any] | None = None
        if plain:
            with contextlib.suppress(KeyError):  # (a message without the field: the slower way below)
                vals = [m[key] for m in msgs]
        if vals is None:
            vals = [m.get(key) if isinstance(m, dict) else None for m in msgs]
        prop = props.get(key, {})
        out[key] = _fast_column(vals, prop if isinstance(prop, Mapping) else {})
    return out


def _is_number(prop: Mapping[str, Any]) -> bool:
    typ = prop.get("type")
    return typ == "number" or (isinstance(typ, list) and "number" in typ)


def _fast_column(values: list[Any], prop: Mapping[str, Any]) -> np.ndarray:
    """:func:`_column` of ``values`` in one ``np.array`` call where the values allow it.

    numpy's inferred dtype proves the values were all numbers/booleans (``None``, strings or nested
    values give another kind or shape), so only lists need a type check."""
    if not values:
        return _column(values)
    number = _is_number(prop)
    arr: np.ndarray | None = None
    first = values[0]
    if type(first) is list:
        if set(map(type, values)) == {list}:
            lens = set(map(len, values))
            if len(lens) == 1 and (k := lens.pop()) > 0:
                flat = _array(list(chain.from_iterable(values)))
                if flat is not None and len(flat) == len(values) * k:
                    arr = flat.reshape(len(values), k)
                    items = prop.get("items", {})
                    number = _is_number(items) if isinstance(items, Mapping) else False
    elif type(first) in _NUMBER_TYPES:
        arr = _array(values)
    if arr is None or arr.dtype.kind not in "fib":
        return _column(values)
    if number and arr.dtype.kind == "i" and (len(arr) == 0 or int(np.abs(arr).max()) < 2**53):
        return arr.astype(np.float64)  # (as when the numbers were parsed as floats: one dtype per field)
    return arr


def _array(values: list[Any]) -> np.ndarray | None:
    """``np.array(values)`` when that is 1-D (else None: nested or ragged values)."""
    try:
        arr = np.array(values)
    except (ValueError, TypeError, OverflowError):
        return None
    return arr if arr.ndim == 1 else None


_NUMBER_TYPES = frozenset((float, int, bool))


def _column(values: list[Any]) -> np.ndarray:
    """A numpy column from Python values: numbers (None → NaN) → float/int/bool, all strings → str,
    equal-length numeric lists → 2-D, anything else (mixed types, objects) → ``object``; never lossy."""
    if not values:
        return np.zeros(0)
    if all(isinstance(v, str) for v in values) and not any(v.endswith("\x00") for v in values):
        return np.array(values, dtype=str)  # (numpy's str dtype would drop trailing NULs: those go to object)
    scalars = all(v is None or (isinstance(v, int | float) and not isinstance(v, str)) for v in values)
    lists = all(
        isinstance(v, list) and all(isinstance(x, int | float) or x is None for x in v) for v in values
    )
    if scalars or lists:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                if scalars:
                    return np.array([np.nan if v is None else v for v in values])
                arr = np.array([[np.nan if x is None else x for x in v] for v in values])
            if arr.ndim == 2:
                return arr
        except (ValueError, TypeError, OverflowError, np.exceptions.VisibleDeprecationWarning):
            pass
    out = np.empty(len(values), dtype=object)
    for i, v in enumerate(values):
        out[i] = v
    return out


def _concat(parts: list[np.ndarray]) -> np.ndarray:
    if len(parts) == 1:
        return parts[0]
    shapes = {p.shape[1:] for p in parts}
    kinds = {p.dtype.kind for p in parts}
    if len(shapes) == 1 and "O" not in kinds:
        return np.concatenate(parts)
    out = np.empty(sum(len(p) for p in parts), dtype=object)
    i = 0
    for p in parts:
        for row in p:
            out[i] = row.tolist() if isinstance(row, np.ndarray) else row
            i += 1
    return out
