"""Reading a large complete log with several processes: each reads one run of whole chunks (from the summary's
chunk index) and the parts are joined in file order."""

from __future__ import annotations

import mmap
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from asd_mav.mcaplog import records as R
from asd_mav.mcaplog.columns import _concat
from asd_mav.mcaplog.reader import ChannelInfo, LogData, Topics, load_range

PARALLEL_MIN_BYTES = 128 * 1024 * 1024


@dataclass(frozen=True, slots=True)
class Plan:
    """Byte ranges of the data section, one per worker, each starting at a chunk."""

    spans: list[tuple[int, int]]


def parallel_plan(path: Path, workers: int | None) -> Plan | None:
    """Split a complete log (one with an intact summary) into runs of chunks of about equal size, or None."""
    try:
        size = path.stat().st_size
    except OSError:
        return None
    if workers is None:
        if size < PARALLEL_MIN_BYTES:
            return None
        workers = min(4, os.cpu_count() or 1)
    if workers < 2 or size == 0:
        return None
    try:
        with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
            summary = R.read_summary(m, 0, size)
    except (OSError, ValueError):
        return None
    if summary is None or len(summary.chunks) < 2:
        return None
    chunks = summary.chunks
    sizes = np.cumsum([c.length for c in chunks])
    n = min(workers, len(chunks))
    cuts = sorted({int(np.searchsorted(sizes, sizes[-1] * i / n)) for i in range(1, n)} - {0})
    starts = [len(R.MAGIC)] + [chunks[i].offset for i in cuts]
    if len(starts) < 2:
        return None
    return Plan(list(zip(starts, [*starts[1:], summary.data_end], strict=True)))


def load_parallel(path: Path, topics: Topics, plan: Plan, progress: bool, validate_crcs: bool) -> LogData:
    """Each worker process reads one span of the file (its own chunks only); the parts are joined in order.
    Any damage in a part means one sequential read instead (it reports the damage with its context)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if "fork" in methods else None)
    with ProcessPoolExecutor(max_workers=len(plan.spans), mp_context=ctx) as pool:
        futures = [
            pool.submit(load_range, str(path), topics, progress and i == 0, validate_crcs, span)
            for i, span in enumerate(plan.spans)
        ]
        parts = [f.result() for f in futures]
    if any(p.problem for p in parts):
        del parts
        return load_range(str(path), topics, progress, validate_crcs)
    first, last = parts[0], parts[-1]
    names = list(dict.fromkeys(t for p in parts for t in p.topics))
    topics_out: dict[str, dict[str, np.ndarray]] = {}
    for topic in names:
        cols = [p.topics.pop(topic, {}) for p in parts]
        keys = list(dict.fromkeys(k for c in cols for k in c))
        out: dict[str, np.ndarray] = {}
        for key in keys:
            have = [c.pop(key) for c in cols if key in c]
            pieces = [x for x in have if len(x)]
            out[key] = _concat(pieces) if pieces else have[0]
        topics_out[topic] = out
    counts: dict[str, int] = {}
    for p in parts:
        for t, info in p.channels.items():
            counts[t] = counts.get(t, 0) + info.message_count
    metadata: dict[str, dict[str, str]] = {}
    for p in parts:
        metadata.update(p.metadata)
    return LogData(
        path=first.path,
        topics=topics_out,
        metadata=metadata,
        channels={
            t: ChannelInfo(t, info.schema, counts.get(t, 0), info.message_encoding)
            for t, info in last.channels.items()
        },
        bytes_read=last.bytes_read,
        file_size=first.file_size,
        complete=all(p.complete for p in parts),
        problem=None,
    )
