"""Issue 28: ``robust`` on one process and on a ``LocalCluster`` (``--scheduler local``).

Runs per second per core of ``run_robust`` (the lab robot, tilt scenario, 10 s runs):

* one process: ``RUNS`` runs in this process (one core);
* a ``LocalCluster`` of one worker process per core, one thread each: ``RUNS`` x cores
  runs, default chunking (one chunk per worker), the cluster already started (its start-up
  is timed apart), the same setup scattered to the workers once per call;

and their ratio (cluster / one process: 1 means no overhead), by wall clock and by CPU time
(user + sys of every process: on a shared machine the wall clock also counts other users'
load), then the cores a million runs in one minute would need at the cluster's rate per
CPU-second.  Medians of 3 after a warm-up; the answers
are checked equal.  Dask is needed (``pip install 'balbot[distributed]'``).
"""

from __future__ import annotations

import logging
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
REPEAT = 3
RUNS = 1000


def _cpu(client=None) -> float:
    """CPU seconds (user + sys) of this process (the client, and a LocalCluster's scheduler)
    and of every worker process."""
    own = time.process_time()
    if client is None:
        return own
    workers = client.run(lambda: sum(__import__("psutil").Process().cpu_times()[:2]))
    return own + sum(workers.values())


def medians(fn, client=None, repeat: int = REPEAT) -> tuple[float, float, Any]:
    """Median wall and CPU seconds of ``fn()``, and its last result."""
    walls, cpus, out = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), _cpu(client)
        out = fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(_cpu(client) - c0)
    return statistics.median(walls), statistics.median(cpus), out


def main() -> None:
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        print("bench_distributed: skipped (Dask not installed: pip install"
              " 'balbot[distributed]')")
        return
    from balbot_cli.analysis.distributed import DaskMapper, local_cores
    from balbot_cli.render.robust import robust_to_csv
    from balbot_cli.robot.params import load_params
    from balbot_cli.sim.robust import run_robust

    params = load_params()
    cores = local_cores()
    run_robust(params, runs=50)  # warm-up (imports, caches)
    one, one_cpu, _ = medians(lambda: run_robust(params, runs=RUNS))

    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=cores, threads_per_worker=1, processes=True,
                           dashboard_address=":0", silence_logs=logging.ERROR)
    client = Client(cluster)
    mapper = DaskMapper(client)
    run_robust(params, runs=50, mapper=mapper)  # the workers import balbot
    start = time.perf_counter() - t0
    try:
        many = RUNS * cores
        wall, cpu, spread = medians(lambda: run_robust(params, runs=many, mapper=mapper),
                                    client)
        rss = client.run(lambda: __import__("psutil").Process().memory_info().rss)
    finally:
        client.close()
        cluster.close()
    same = robust_to_csv(spread) == robust_to_csv(run_robust(params, runs=many))
    rate, one_rate = many / wall / cores, RUNS / one
    print(f"median of {REPEAT}, lab robot, robust --scenario tilt (10 s runs); {cores} cores."
          "  Wall: on a shared machine other load lowers both rates, the cluster's more"
          " (it needs every core); CPU: user + sys of every process (client, scheduler,"
          " workers), what the overhead costs")
    print(f"{'one process: ' + str(RUNS) + ' runs':<46} {one:8.3f} s wall {one_cpu:8.3f} s cpu"
          f"  {one_rate:7.1f} runs/s per core (wall) {RUNS / one_cpu:7.1f} per cpu-s")
    print(f"{'LocalCluster start-up (' + str(cores) + ' workers, first task)':<46}"
          f" {start:8.3f} s wall")
    print(f"{'LocalCluster: ' + str(many) + ' runs':<46} {wall:8.3f} s wall {cpu:8.3f} s cpu"
          f"  {rate:7.1f} runs/s per core (wall) {many / cpu:7.1f} per cpu-s")
    print(f"{'ratio (cluster / one process, per core)':<46} {rate / one_rate:8.3f} wall"
          f" {(many / cpu) / (RUNS / one_cpu):8.3f} cpu")
    print(f"{'worker memory after the runs (RSS, largest)':<46}"
          f" {max(rss.values()) / 2**20:8.1f} MiB")
    per_core = many / cpu  # what a core of its own runs on the cluster
    print(f"{'cores for 1,000,000 runs in one minute':<46} {1e6 / (60.0 * per_core):8.0f}"
          f"  (at the cluster's {per_core:.1f} runs per cpu-second)")
    print(f"{'cluster answer == one-process answer (CSV)':<46} {same!s:>8}")
    assert same, "the cluster's answer differs from one process's"


if __name__ == "__main__":
    main()
