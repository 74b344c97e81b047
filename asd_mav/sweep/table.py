"""The results table: a Parquet dataset ``DIR/results.parquet/``, one file per finished flight written as it
completes (atomically: written aside, then renamed), compacted into one file at the end of a run.

A sweep killed at any point leaves only whole files, so ``--resume`` reads every finished flight back; a key
found twice (a crash between compacting and removing the small files) is one row.
"""

from __future__ import annotations

import math
import os
import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

TABLE_NAME = "results.parquet"
#: integer columns; every other number is stored as float64
INT_COLUMNS = frozenset({"sample", "seed"})


def _normalised(row: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in row.items():
        if isinstance(v, bool | str):
            out[k] = v
        elif k in INT_COLUMNS:
            out[k] = int(v)
        elif isinstance(v, int | float):
            out[k] = float(v)
        elif v is None:
            out[k] = math.nan
        else:
            out[k] = str(v)
    return out


class ResultTable:
    """The table under ``out_dir``; :meth:`add` writes one row durably."""

    def __init__(self, out_dir: Path) -> None:
        self.path = out_dir / TABLE_NAME
        self.path.mkdir(parents=True, exist_ok=True)

    def _files(self) -> list[Path]:
        return sorted(p for p in self.path.glob("*.parquet") if p.is_file())

    def add(self, row: dict[str, Any]) -> None:
        """Write one row as its own file (``row['key']`` names the flight)."""
        table = pa.Table.from_pylist([_normalised(row)])
        name = f"flight-{uuid.uuid4().hex}.parquet"
        tmp = self.path / f".{name}.tmp"
        pq.write_table(table, tmp)
        os.replace(tmp, self.path / name)

    def read(self) -> pa.Table:
        """Every finished flight once (the first file of a key wins), in (scenario, controller, sample)
        order; an empty table when nothing has finished."""
        files = self._files()
        if not files:
            return pa.table({})
        tables = [pq.read_table(p) for p in files]
        table = pa.concat_tables(tables, promote_options="permissive")
        keys = table.column("key").to_pylist()
        seen: set[str] = set()
        keep = []
        for i, k in enumerate(keys):
            if k not in seen:
                seen.add(k)
                keep.append(i)
        table = table.take(keep)
        return table.sort_by(
            [("scenario", "ascending"), ("controller", "ascending"), ("sample", "ascending")]
        )

    def keys(self) -> set[str]:
        """Keys of the finished flights."""
        return set(self.seeds())

    def seeds(self) -> dict[str, int]:
        """The flight seed of each finished flight, by key (drawn with the sample: a table of another spec
        seed has other flight seeds under the same keys)."""
        out: dict[str, int] = {}
        for p in self._files():
            cols = pq.read_table(p, columns=["key", "seed"]).to_pydict()
            for k, v in zip(cols["key"], cols["seed"], strict=True):
                out.setdefault(k, int(v))
        return out

    def compact(self, extra: dict[str, Iterable[Any]] | None = None) -> pa.Table:
        """Rewrite the dataset as one file (with ``extra`` columns, in :meth:`read` order); the small files
        are removed only after the new one is in place."""
        old = self._files()
        table = self.read()
        if not old:
            return table
        for name, values in (extra or {}).items():
            col = pa.array(list(values), type=pa.float64())
            if name in table.column_names:
                table = table.set_column(table.column_names.index(name), name, col)
            else:
                table = table.append_column(name, col)
        name = f"compact-{uuid.uuid4().hex}.parquet"
        tmp = self.path / f".{name}.tmp"
        pq.write_table(table, tmp)
        os.replace(tmp, self.path / name)
        for p in old:
            p.unlink(missing_ok=True)
        return table
