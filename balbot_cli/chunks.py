"""Running a batch as chunks of index ranges, here or on a cluster, with progress.

The ground floor (no imports of balbot): ``robust``, ``simulate --runs`` and ``sweep`` split
their work by run or grid index the same way and hand the chunks either to this process or
to a mapper (:func:`balbot_cli.analysis.distributed.dask_mapper`), which returns the chunks'
results in the order of ``ranges`` whatever the order they finish in.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["chunk_ranges", "map_chunks"]


def chunk_ranges(start: int, stop: int, size: int) -> list[tuple[int, int]]:
    """``[(a, b), ...]`` covering ``start .. stop-1`` in pieces of ``size`` (the last shorter)."""
    return [(a, min(a + size, stop)) for a in range(start, stop, size)]


def map_chunks(fn: Callable[[Any, int, int], Any], setup: Any,
               ranges: list[tuple[int, int]], mapper: Any = None,
               progress: Callable[[int], None] | None = None) -> list[Any]:
    """``[fn(setup, a, b) for (a, b) in ranges]``, in this process (``mapper`` None) or by
    ``mapper(fn, setup, ranges, done)``; ``progress(k)`` is told the number of indices done
    after each chunk."""
    finished = 0

    def done(a: int, b: int) -> None:
        nonlocal finished
        finished += b - a
        if progress is not None:
            progress(finished)

    if mapper is not None:
        return list(mapper(fn, setup, ranges, done))
    parts = []
    for a, b in ranges:
        parts.append(fn(setup, a, b))
        done(a, b)
    return parts
