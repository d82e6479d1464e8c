"""``--scheduler``: robust, simulate --runs and sweep on a Dask cluster give the
single-process answer byte for byte, whatever the chunking, the order the chunks finish in,
or a worker dying mid-run.

The oracle is the single-process run of the same library function (no chunking, no
cluster): the rendered summary, the CSV and the JSON must be the same bytes.  One
``LocalCluster`` of two worker processes serves the module (start-up is a few seconds).
"""

from __future__ import annotations

import functools
import json
import logging
import os
import subprocess
import sys
import time

import cloudpickle  # type: ignore[import-untyped]
import numpy as np
import pytest
from distributed import Client, LocalCluster

import balbot_cli.api as bb
from balbot_cli.analysis.distributed import INSTALL, DaskMapper
from balbot_cli.cli.app import main
from balbot_cli.design.sweep import Sweep, parse_grid, run_sweep
from balbot_cli.errors import OptionError
from balbot_cli.render.robust import render_robust, robust_to_csv, robust_to_dict
from balbot_cli.render.sim import monte_carlo_to_csv, monte_carlo_to_dict, render_monte_carlo
from balbot_cli.render.sweep import render_front, sweep_to_csv, sweep_to_dict
from balbot_cli.robot.params import load_params
from balbot_cli.sim.montecarlo import run_monte_carlo
from balbot_cli.sim.robust import run_robust
from balbot_cli.sim.simulate import SimOptions

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def client():
    # the chunk wrappers below travel by value (the workers cannot import this file)
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.CRITICAL)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


@pytest.fixture(scope="module")
def lab():
    return load_params()


# --------------------------------------------------------------------------- wrappers
def _late(fn, delays, shared, start, stop):
    """``fn`` after a delay that depends on the chunk (the first chunks finish last)."""
    time.sleep(delays.get(start, 0.0))
    return fn(shared, start, stop)


def _dies_once(fn, marker, at, shared, start, stop):
    """``fn``, but the worker running chunk ``at`` dies the first time (marker file)."""
    if start == at and not os.path.exists(marker):
        with open(marker, "w"):
            pass
        os._exit(1)
    return fn(shared, start, stop)


class Shuffled:
    """A mapper that submits the chunks in reverse order, the first ones delayed, and
    records the order in which they finished."""

    def __init__(self, inner: DaskMapper, wrap=None) -> None:
        self.inner, self.wrap = inner, wrap
        self.finished: list[tuple[int, int]] = []

    def chunk_size(self, total: int, batch: int) -> int:
        return self.inner.chunk_size(total, batch)

    def __call__(self, fn, shared, ranges, done):
        ranges = list(ranges)
        delays = {a: 0.4 * (len(ranges) - k) / len(ranges) for k, (a, _) in enumerate(ranges)}
        inner = self.wrap(fn) if self.wrap else functools.partial(_late, fn, delays)

        def record(a, b):
            self.finished.append((a, b))
            done(a, b)
        return self.inner(inner, shared, ranges[::-1], record)


def _robust_texts(r):
    return render_robust(r), robust_to_csv(r), json.dumps(robust_to_dict(r))


def _covered(finished, first, stop):
    """Each index once: the chunks that finished tile ``first .. stop-1``."""
    runs = sorted(i for a, b in finished for i in range(a, b))
    return runs == list(range(first, stop))


# --------------------------------------------------------------------------- equality
def test_robust_on_a_cluster_is_the_single_process_answer(client, lab):
    kw = dict(runs=40, first=5, seed=7, scenario="all", t_end=0.3)
    plain = run_robust(lab, **kw)
    mapper = Shuffled(DaskMapper(client))
    seen = []
    spread = run_robust(lab, chunk=7, mapper=mapper, progress=seen.append, **kw)
    assert _robust_texts(spread) == _robust_texts(plain)
    np.testing.assert_array_equal(spread.run_index, np.arange(5, 45))
    # the chunks finished out of order, each once, and the bar counted up to all runs
    starts = [a for a, _ in mapper.finished]
    assert starts != sorted(starts) and _covered(mapper.finished, 5, 45)
    assert len(mapper.finished) == 6 and seen[-1] == 40 and seen == sorted(seen)


@pytest.mark.parametrize("firmware, runs, chunk", [(False, 50, 11), (True, 13, 4)],
                         ids=["vectorized-engine", "firmware-controller"])
def test_simulate_runs_on_a_cluster_is_the_single_process_answer(client, lab, firmware, runs,
                                                                  chunk):
    opts = SimOptions(t_end=0.4, seed=11)
    plain = run_monte_carlo(lab, None, opts, runs, firmware=firmware)
    mapper = Shuffled(DaskMapper(client))
    spread = run_monte_carlo(lab, None, opts, runs, firmware=firmware, chunk=chunk,
                             mapper=mapper)
    texts = [f(m) for m in (plain, spread)
             for f in (render_monte_carlo, monte_carlo_to_csv,
                       lambda m: json.dumps(monte_carlo_to_dict(m)))]
    assert texts[:3] == texts[3:]
    assert spread.seeds == tuple(range(11, 11 + runs)) and _covered(mapper.finished, 0, runs)


def test_sweep_on_a_cluster_is_the_single_process_answer(client, lab):
    grid = Sweep({"r": parse_grid("--r", "5:5000:5:log"), "fc": (0.2, 1.5),
                  "ts": (0.01, 0.005)})  # 20 designs and the baseline: 21 rows
    plain = run_sweep(lab, grid, latency=0.004)
    texts = (sweep_to_csv(plain), json.dumps(sweep_to_dict(plain)), render_front(plain))
    assert plain.pareto.size > 0  # the front is part of what is compared
    for chunk in (4, 5):  # neither divides 21
        mapper = Shuffled(DaskMapper(client))
        spread = run_sweep(lab, grid, latency=0.004, chunk=chunk, mapper=mapper)
        assert (sweep_to_csv(spread), json.dumps(sweep_to_dict(spread)),
                render_front(spread)) == texts
        assert spread.warnings == plain.warnings and _covered(mapper.finished, 0, 21)


def test_a_design_is_the_same_in_any_chunk(lab):
    """Without a cluster: chunks of 1, 2, 3 designs (a design alone in its batch takes
    numpy's other loops) give the one-pass sweep's bytes."""
    grid = Sweep({"r": parse_grid("--r", "1:2000:4:log"), "order": (1, 2)})
    plain = sweep_to_csv(run_sweep(lab, grid))
    for chunk in (1, 2, 3):
        assert sweep_to_csv(run_sweep(lab, grid, chunk=chunk)) == plain


def test_the_api_takes_a_client(client, lab):
    plain = bb.robust(lab, 12, t_end=0.3)
    assert _robust_texts(bb.robust(lab, 12, t_end=0.3, client=client, chunk=5)) \
        == _robust_texts(plain)
    grid = {"r": "5:500:3:log"}
    assert sweep_to_csv(bb.sweep(lab, grid, client=client, chunk=2)) \
        == sweep_to_csv(bb.sweep(lab, grid))


def test_the_lowest_chunks_balbot_error_comes_back_at_once(client):
    with pytest.raises(OptionError, match=r"^--x: chunk 14 failed$") as info:
        DaskMapper(client)(_fail_from, 14, [(a, a + 7) for a in range(0, 42, 7)])
    assert info.value.option == "--x"  # rebuilt whole on this side


def _fail_from(first_bad, start, stop):
    if start >= first_bad:
        raise OptionError("--x", f"chunk {start} failed")
    return start


# --------------------------------------------------------------------------- the CLI
def _run(capsys, args):
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_robust_scheduler_local_is_the_plain_run(capsys, tmp_path):
    args = ["robust", "--runs", "30", "--t-end", "0.3", "--seed", "3"]
    code, plain, _ = _run(capsys, [*args, "-o", str(tmp_path / "plain.csv")])
    assert code == 0
    code, spread, err = _run(capsys, [*args, "--scheduler", "local", "--chunk", "8", "-o",
                                      str(tmp_path / "spread.csv")])
    assert code == 0, err
    assert spread == plain
    assert (tmp_path / "spread.csv").read_bytes() == (tmp_path / "plain.csv").read_bytes()


def test_cli_sweep_and_simulate_join_a_running_scheduler(capsys, client, tmp_path):
    address = client.scheduler.address
    for args in (["sweep", "--r", "5:500:4:log", "--fc", "0.3,1", "--json"],
                 ["simulate", "--runs", "6", "--t-end", "0.3", "--raw-step"]):
        code, plain, _ = _run(capsys, args)
        assert code == 0
        code, spread, err = _run(capsys, [*args, "--scheduler", address, "--chunk", "3"])
        assert code == 0, err
        assert spread == plain, args[0]


@pytest.mark.parametrize("command", [["robust", "--runs", "3"], ["sweep", "--r", "1,2"],
                                     ["simulate", "--runs", "3"]])
@pytest.mark.parametrize("option, message", [
    (["--chunk", "0"], "balbot: error: --chunk: expected a whole number from 1 to"
                       " 1000000000 (runs or designs per chunk), got 0\n"),
    (["--scheduler", "nowhere"], "balbot: error: --scheduler: expected local (a cluster on"
     " this machine's cores) or the address of a Dask scheduler, tcp://HOST:PORT, got"
     " 'nowhere'\n"),
])
def test_bad_scheduler_or_chunk_is_one_line_and_exit_2(capsys, command, option, message):
    code, out, err = _run(capsys, [*command, *option])
    assert (code, out, err) == (2, "", message)


def test_a_scheduler_nobody_listens_at_is_one_line(capsys, monkeypatch):
    import balbot_cli.analysis.distributed as bd

    monkeypatch.setattr(bd, "CONNECT_TIMEOUT", 1.0)
    code, out, err = _run(capsys, ["robust", "--runs", "2", "--scheduler",
                                   "tcp://127.0.0.1:9"])
    assert code == 2 and out == ""
    assert err.startswith("balbot: error: --scheduler: cannot reach a Dask scheduler at"
                          " tcp://127.0.0.1:9 (") and err.count("\n") == 1


def test_scheduler_without_runs_is_refused(capsys):
    code, out, err = _run(capsys, ["simulate", "--scheduler", "local"])
    assert (code, out) == (2, "")
    assert err == "balbot: error: --scheduler: spreads a Monte Carlo: give --runs N with" \
        " N > 1\n"


def test_without_dask_the_option_says_how_to_install_it(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` fails
    for command in (["robust", "--runs", "3"], ["sweep", "--r", "1,2"],
                    ["simulate", "--runs", "3"]):
        code, out, err = _run(capsys, [*command, "--scheduler", "local"])
        assert (code, out) == (2, "")
        assert err == ("balbot: error: --scheduler: needs Dask's distributed package, which"
                       f" is not installed; install it with: {INSTALL}\n")
    assert INSTALL == "pip install 'balbot[distributed]'"
    with pytest.raises(OptionError, match="pip install"):
        bb.robust(load_params(), 3, client="local")


def test_plain_runs_do_not_import_distributed():
    code = ("import contextlib, io, sys\n"
            "from balbot_cli.cli.app import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    codes = [main(['robust', '--runs', '2', '--t-end', '0.1']),\n"
            "             main(['sweep', '--r', '1,2']),\n"
            "             main(['simulate', '--runs', '2', '--t-end', '0.1'])]\n"
            "print(codes, 'distributed' in sys.modules)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert done.stdout.strip() == "[0, 0, 0] False", done.stderr


# --------------------------------------------------------------------------- a worker dies
def test_a_worker_that_dies_mid_run_loses_and_duplicates_nothing(client, lab, tmp_path):
    """The worker running chunk 14..20 exits on its first attempt; the scheduler runs the
    chunk again on another worker (the nanny restarts the dead one)."""
    kw = dict(runs=35, seed=2, t_end=0.4)
    plain = run_robust(lab, **kw)
    marker = str(tmp_path / "died")
    pids = set(client.run(os.getpid).values())
    mapper = Shuffled(DaskMapper(client),
                      wrap=lambda fn: functools.partial(_dies_once, fn, marker, 14))
    spread = run_robust(lab, chunk=7, mapper=mapper, **kw)
    assert os.path.exists(marker)  # a worker did die
    assert _robust_texts(spread) == _robust_texts(plain)
    np.testing.assert_array_equal(spread.run_index, np.arange(35))
    assert sorted(mapper.finished) == [(a, min(a + 7, 35)) for a in range(0, 35, 7)]
    client.wait_for_workers(2, timeout=60)
    assert set(client.run(os.getpid).values()) != pids  # one process is a new one
