"""``--scheduler`` and ``--chunk``: the options of the commands whose batches a Dask cluster
can run (``robust``, ``sweep``, ``simulate --runs``), declared once."""

from __future__ import annotations

from contextlib import nullcontext
from typing import Annotated, Optional

import typer

__all__ = ["SchedulerOpt", "RunsChunkOpt", "DesignsChunkOpt", "cluster_context"]

SchedulerOpt = Annotated[Optional[str], typer.Option(
    "--scheduler", metavar="ADDRESS",
    help="Run the batch on a Dask cluster: local (one worker process per core of this"
    " machine) or tcp://HOST:PORT (the scheduler of an existing cluster); the answer is the"
    " same bit for bit.  Needs Dask: pip install 'balbot[distributed]'.",
    show_default=False)]


def _chunk_help(what: str, cap: str, alone: str) -> str:
    return (f"{what.capitalize()} per chunk (N >= 1; one task on a worker, which holds one"
            f" chunk's {what} at a time); default: one chunk per worker with --scheduler (at"
            f" most {cap}), else {alone}.")


#: ``--chunk N`` of ``robust`` and ``simulate --runs``: runs per chunk.
RunsChunkOpt = Annotated[Optional[int], typer.Option(
    "--chunk", metavar="N", help=_chunk_help("runs", "one engine batch", "one engine batch"),
    show_default=False)]
#: ``--chunk N`` of ``sweep``: designs per chunk.
DesignsChunkOpt = Annotated[Optional[int], typer.Option(
    "--chunk", metavar="N", help=_chunk_help("designs", "4096", "all in one"),
    show_default=False)]


def cluster_context(scheduler: str | None, chunk: int | None):
    """Check ``--scheduler`` and ``--chunk`` now (before any work: one line, exit 2) and
    return the context manager that yields the batch's ``mapper`` (``None`` without
    ``--scheduler``).  Without either option nothing is imported (``balbot sweep`` on a
    cached file stays free of the schema and of Dask)."""
    if scheduler is None and chunk is None:
        return nullcontext()
    from .. import api

    api.check_cluster(scheduler, chunk)
    return api.cluster(scheduler)
