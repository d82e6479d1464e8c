"""`balbot sweep`: a grid of designs, their metrics and the Pareto front."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from ...fileio import check_output_file
from ..common import (
    JsonOpt,
    LatencyOpt,
    ParamsArg,
    check_output,
    dump_json,
    latency_option,
    load_sweep_base_arg,
    refuse_kalman,
    say_written,
    write_atomic,
)
from ..distributed_options import DesignsChunkOpt, SchedulerOpt, cluster_context

_GRID = "START:STOP:COUNT[:log] or a comma list"


def _grid_opt(flag: str, what: str):
    return Annotated[Optional[str], typer.Option(flag, metavar="GRID", help=f"{what}: {_GRID}.",
                                                 show_default=False)]


class _Progress:
    """A one-line progress bar on stderr, drawn only once the sweep has taken over 1 s."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.drawn = False

    def __call__(self, done: int, total: int) -> None:
        if not self.drawn and time.perf_counter() - self.t0 < 1.0:
            return
        width = 30
        fill = int(width * done / max(total, 1))
        sys.stderr.write(f"\rsweep [{'#' * fill}{'.' * (width - fill)}] {done}/{total}")
        sys.stderr.flush()
        self.drawn = True

    def close(self) -> None:
        if self.drawn:
            sys.stderr.write("\n")
            sys.stderr.flush()


def sweep_cmd(
    params: ParamsArg = None,
    r: _grid_opt("--r", "Input weight R [1/V^2]") = None,
    qi: _grid_opt("--qi", "Integrator weight") = None,
    q_gamma: _grid_opt("--q-gamma", "Q weight on gamma [1/rad^2]") = None,
    q_theta: _grid_opt("--q-theta", "Q weight on theta [1/rad^2]") = None,
    q_gamma_dot: _grid_opt("--q-gamma-dot", "Q weight on gamma_dot [s^2/rad^2]") = None,
    q_theta_dot: _grid_opt("--q-theta-dot", "Q weight on theta_dot [s^2/rad^2]") = None,
    fc: _grid_opt("--fc", "Tilt filter crossover [Hz]") = None,
    order: _grid_opt("--order", "Tilt filter order (1, 2, 3)") = None,
    ts: _grid_opt("--ts", "Sample time [s]") = None,
    latency: LatencyOpt = None,
    yes: Annotated[bool, typer.Option("--yes", help="Run grids of more than 1,000,000"
                                      " designs.")] = False,
    as_json: JsonOpt = False,
    output: Annotated[Optional[Path], typer.Option(
        "-o", "--output", help="Write every design as CSV (units in the header).",
        show_default=False)] = None,
    plot: Annotated[Optional[Path], typer.Option(
        "--plot", metavar="FILE.svg", help="Write the Pareto scatter as SVG.",
        show_default=False)] = None,
    scheduler: SchedulerOpt = None,
    chunk: DesignsChunkOpt = None,
) -> None:
    """Sweep LQR weights and estimator settings; rank the ready designs by a Pareto front.

    Each design: K, Ki, closed-loop poles, ideal and implemented margins (with the
    latency), peak |S|, the linear implemented loop's reference scenarios (0.1 m step
    ramped at the set-point speed: rise, overshoot, settling; 5 deg tilt recovery; 1 V
    disturbance; peak voltage, ground force / load) and the ready-to-flash verdict
    (ready, fragile, unstable; the failed [requirements] floors).  The front is over
    (settling time, peak voltage, implemented phase margin) among the ready designs
    only.  Keys not swept keep the parameter file's defaults.  Pick a row with `balbot
    design --from-sweep FILE --row N`.  --scheduler designs the grid on a Dask cluster (in
    chunks of --chunk designs), with the same answer bit for bit.
    """
    from ...design.sweep import GRID_KEYS, Sweep, check_size, grid_size, parse_grid, run_sweep
    from ...render.sweep import plot_front, render_front, sweep_to_csv, sweep_to_dict

    given = {"r": r, "qi": qi, "q_gamma": q_gamma, "q_theta": q_theta,
             "q_gamma_dot": q_gamma_dot, "q_theta_dot": q_theta_dot, "fc": fc, "order": order,
             "ts": ts}
    # the size from the COUNTs, before any grid vector is made
    check_size(grid_size({k: v for k, v in given.items() if v is not None}), yes)
    cluster = cluster_context(scheduler, chunk)
    grids = {k: parse_grid(GRID_KEYS[k][0], v, integer=GRID_KEYS[k][2])
             for k, v in given.items() if v is not None}
    latency_s = latency_option(latency)
    inputs = {"PARAMS": params}
    check_output(output, inputs)
    if plot is not None:
        check_output_file(plot, option="--plot", inputs={**inputs, "-o": output})
    params_file = load_sweep_base_arg(params)  # plain data, cached: no schema import
    refuse_kalman(params_file.estimator_kind, params_file.source, "sweep")
    bar = _Progress()
    try:
        with cluster as mapper:
            result = run_sweep(params_file, Sweep(grids), allow_large=yes, progress=bar,
                               latency=latency_s, chunk=chunk, mapper=mapper)
    finally:
        bar.close()
    for message in result.warnings:
        typer.echo(f"balbot: warning: {message}", err=True)
    files = []
    if output is not None:
        files.append((output, sweep_to_csv(result), "-o"))
    if plot is not None:
        files.append((plot, plot_front(result), "--plot"))
    for path, data, flag in files:
        say_written(path, write_atomic(path, data, option=flag, inputs=inputs))
    typer.echo(dump_json(sweep_to_dict(result)) if as_json else render_front(result), nl=False)
