"""Chunked batches on a Dask cluster: ``--scheduler`` of ``robust``, ``sweep`` and
``simulate --runs``.

The batches are embarrassingly parallel by index (run ``i`` of a Monte Carlo draws from
``SeedSequence(seed, spawn_key=(i, ...))``, design ``i`` of a sweep is grid point ``i``), and
each floor already splits its work into a picklable *setup* and a chunk function
``fn(setup, start, stop)`` whose result for an index depends on that index alone
(:func:`balbot_cli.sim.robust.run_chunks`, :func:`balbot_cli.sim.montecarlo.monte_carlo_chunk`,
:func:`balbot_cli.design.sweep.sweep_chunk`).  :class:`DaskMapper` is the ``mapper`` those
floors take: it ships the setup once to every worker (``client.scatter(...,
broadcast=True)``), submits one task per chunk keyed by the chunk's start, reports each
chunk as it finishes and returns the results in the order of the starts, so the combined
answer is the single-process one bit for bit whatever the chunking or the order in which
chunks finish.

A worker that dies mid-chunk loses nothing: the scheduler runs the chunk again elsewhere
(up to ``distributed.scheduler.allowed-failures`` times), and as results are kept by chunk
start, a chunk that ran twice counts once.  A task that raises anything but balbot's own
errors is retried :data:`RETRIES` times; balbot's errors (bad input: the same on any worker)
come back at once, and of several the one of the lowest chunk, as one process would raise it.

Dask is optional (``pip install 'balbot[distributed]'``) and imported only here, inside
the functions.
"""

from __future__ import annotations

import math
import os
import re
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from ..errors import BalbotError, OptionError

__all__ = ["INSTALL", "RETRIES", "TASKS_PER_THREAD", "CONNECT_TIMEOUT", "check_scheduler",
           "check_options", "require_distributed", "connect", "DaskMapper", "dask_mapper",
           "local_cores"]

#: How to get Dask.
INSTALL = "pip install 'balbot[distributed]'"
#: Retries of a chunk that raised something other than a balbot error.
RETRIES = 3
#: Default chunking: this many chunks per worker thread, each at most one engine batch (an
#: engine batch has a fixed cost per time step whatever its runs, so fewer, fuller chunks
#: are faster; more runs than the threads' batches make batch-sized chunks).
TASKS_PER_THREAD = 1
#: Seconds to wait for the scheduler at a ``tcp://`` address.
CONNECT_TIMEOUT = 10.0
_ADDRESS = re.compile(r"(tcp|tls)://[A-Za-z0-9_.\-\[\]:]+:[0-9]{1,5}")


def check_scheduler(address: object) -> str:
    """``address`` as ``local`` or ``tcp://HOST:PORT`` (``tls://`` too).

    Raises
    ------
    OptionError
        ``--scheduler``: anything else.
    """
    if isinstance(address, str):
        text = address.strip()
        if text == "local" or _ADDRESS.fullmatch(text):
            return text
    shown = repr(address) if len(repr(address)) <= 60 else repr(address)[:57] + "..."
    raise OptionError("--scheduler", "expected local (a cluster on this machine's cores) or"
                      f" the address of a Dask scheduler, tcp://HOST:PORT, got {shown}")


def require_distributed():
    """The ``distributed`` package, or the one line that says how to install it.

    Raises
    ------
    OptionError
        ``--scheduler``: Dask is not installed.
    """
    try:
        import distributed
    except ImportError:
        raise OptionError("--scheduler", "needs Dask's distributed package, which is not"
                          f" installed; install it with: {INSTALL}") from None
    return distributed


def check_options(client: object = None, chunk: object = None) -> None:
    """The ``client`` (``None``, ``"local"``, ``"tcp://HOST:PORT"`` or a
    ``distributed.Client``) and ``chunk`` (``None`` or a whole number >= 1) of a batch,
    before any work; a scheduler without Dask installed is refused here.

    Raises
    ------
    OptionError
        ``--scheduler`` or ``--chunk``.
    """
    from ..design.sweep import check_chunk

    if chunk is not None:
        check_chunk(chunk)
    if client is None:
        return
    if isinstance(client, str):
        check_scheduler(client)
        require_distributed()
        return
    if not callable(getattr(client, "submit", None)) or not callable(
            getattr(client, "scatter", None)):
        raise OptionError("--scheduler", "expected None, 'local', 'tcp://HOST:PORT' or a"
                          f" distributed.Client, got {type(client).__name__}")


def local_cores() -> int:
    """The cores this process may run on (its CPU affinity)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


@contextmanager
def connect(client: object = None, *, workers: int | None = None) -> Iterator[Any]:
    """A ``distributed.Client`` for ``client`` while the block runs (``None``: ``None``).

    ``"local"``: a ``LocalCluster`` of ``workers`` processes (default: one per core, see
    :func:`local_cores`), one thread each, closed at the end; ``"tcp://HOST:PORT"``: the
    scheduler there (the client is closed at the end, the cluster stays); a ``Client``:
    itself (left open).

    Raises
    ------
    OptionError
        ``--scheduler``: a bad address, Dask not installed, no scheduler at the address.
    """
    check_options(client)
    if client is None or not isinstance(client, str):
        yield client
        return
    address = check_scheduler(client)
    dd = require_distributed()
    import logging

    if address == "local":
        cluster = dd.LocalCluster(n_workers=workers or local_cores(), threads_per_worker=1,
                                  processes=True, dashboard_address=":0",
                                  silence_logs=logging.ERROR)
        try:
            with dd.Client(cluster) as c:
                yield c
        finally:
            cluster.close()
        return
    try:
        c = dd.Client(address, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError) as exc:
        raise OptionError("--scheduler", f"cannot reach a Dask scheduler at {address}"
                          f" ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})"
                          ) from None
    try:
        yield c
    finally:
        c.close()


def _task(fn: Callable, shared: object, start: int, stop: int) -> tuple:
    """One chunk on a worker: ``("ok", result)``, or ``("error", type, args, attrs)`` for a
    balbot error (bad input: no retry; sent as its parts, since not every balbot error
    rebuilds from its ``args``)."""
    try:
        return ("ok", fn(shared, start, stop))
    except BalbotError as exc:
        return ("error", type(exc), exc.args, dict(vars(exc)))


def _rebuild(cls: type[BaseException], args: tuple, attrs: dict) -> BaseException:
    exc = cls.__new__(cls)
    exc.args = args
    vars(exc).update(attrs)
    return exc


class DaskMapper:
    """The ``mapper`` of :func:`~balbot_cli.sim.robust.run_robust`,
    :func:`~balbot_cli.sim.montecarlo.monte_carlo` and :func:`~balbot_cli.design.sweep.run_sweep`
    on a ``distributed.Client``.

    ``mapper(fn, shared, ranges, done)`` scatters ``shared`` once to every worker, submits
    ``fn(shared, start, stop)`` per range, in the order given (key
    ``balbot-<fn>-<token>-<start>``; retried :data:`RETRIES` times), calls
    ``done(start, stop)`` as each finishes (in the order they finish: a progress bar) and
    returns the results in the order of ``start``, whatever the order they finished in.

    A worker holds the setup and, per task, one chunk of work: the floors run a chunk in
    engine batches (:func:`balbot_cli.sim.batch.chunk_runs`, at most
    :data:`~balbot_cli.sim.batch.MEMORY_BUDGET` of state) and keep a few hundred bytes of
    results per run, so a worker's memory is bounded by one batch, not by the number of runs.
    """

    def __init__(self, client: Any, *, retries: int = RETRIES) -> None:
        self.client = client
        self.retries = retries

    def threads(self) -> int:
        """Worker threads of the cluster (at least 1)."""
        try:
            return max(1, int(sum(self.client.nthreads().values())))
        except Exception:  # noqa: BLE001 - a client that cannot say: one
            return 1

    def chunk_size(self, total: int, batch: int) -> int:
        """The default chunk for ``total`` items: :data:`TASKS_PER_THREAD` chunks per worker
        thread, at most ``batch`` (one engine batch), at least 1."""
        per = math.ceil(int(total) / (TASKS_PER_THREAD * self.threads()))
        return max(1, min(int(batch), per))

    def __call__(self, fn: Callable, shared: object, ranges: Sequence[tuple[int, int]],
                 done: Callable[[int, int], None] | None = None) -> list:
        dd = require_distributed()
        ranges = [(int(a), int(b)) for a, b in ranges]  # submitted in this order
        if not ranges:
            return []
        client = self.client
        [data] = client.scatter([shared], broadcast=True, hash=False)
        token = uuid.uuid4().hex[:12]
        name = getattr(fn, "__name__", "chunk")
        where = {}
        for a, b in ranges:
            f = client.submit(_task, fn, data, a, b, key=f"balbot-{name}-{token}-{a}",
                              retries=self.retries, pure=False)
            where[f] = (a, b)
        results: dict[int, object] = {}
        error: tuple[int, BaseException] | None = None
        pending = set(where)
        try:
            while pending:
                finished, pending = dd.wait(pending, return_when="FIRST_COMPLETED")
                for f in sorted(finished, key=lambda f: where[f][0]):
                    a, b = where[f]
                    try:
                        out = f.result()
                    except dd.client.FutureCancelledError:  # pragma: no cover - ours only
                        continue
                    except Exception as exc:
                        if type(exc).__name__ != "KilledWorker":
                            # not balbot's (those come back as values): the cluster's, e.g.
                            # workers without balbot, a lost connection; one line, no trace
                            raise BalbotError(
                                f"--scheduler: the chunk {a}..{b - 1} failed on the cluster:"
                                f" {type(exc).__name__}: {exc}") from exc
                        raise BalbotError(
                            f"--scheduler: the chunk {a}..{b - 1} was running on a worker"
                            " that died, each time it was started (see the workers' logs):"
                            f" {exc}") from None
                    if out[0] == "error":
                        if error is None or a < error[0]:
                            error = (a, _rebuild(*out[1:]))
                        continue
                    if a not in results:  # a chunk that ran twice counts once
                        results[a] = out[1]
                        if done is not None:
                            done(a, b)
                if error is not None:  # later chunks cannot change which error is raised
                    later = {f for f in pending if where[f][0] > error[0]}
                    if later:
                        client.cancel(list(later))
                        pending -= later
        finally:
            if pending:
                client.cancel(list(pending))
            data.release()
        if error is not None:
            raise error[1]
        return [results[a] for a, _ in sorted(ranges)]


def dask_mapper(client: Any) -> DaskMapper | None:
    """The :class:`DaskMapper` of a ``distributed.Client`` (``None``: ``None``, one process)."""
    return None if client is None else DaskMapper(client)
