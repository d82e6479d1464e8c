"""`balbot robust`: the nominal controller against N robots sampled from [tolerance]."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from ...design.scenarios import DISTURBANCE, STEP, T_END, TILT
from ...errors import OptionError
from ...fileio import check_output_file
from ..common import (
    DesignFileOpt,
    FcOpt,
    JsonOpt,
    LatencyOpt,
    MethodOpt,
    NoIntegralOpt,
    OrderOpt,
    ParamsArg,
    QFileOpt,
    QiOpt,
    QOpt,
    ROpt,
    TsOpt,
    WeightsOpt,
    design_options,
    dump_json,
    filter_options,
    latency_option,
    load_params_arg,
    say_written,
    write_atomic,
)
from ..distributed_options import RunsChunkOpt, SchedulerOpt, cluster_context

_SCENARIOS = ("tilt", "step", "disturbance", "all")


def _check_plot_name(path: Path | None) -> None:
    if path is not None and path.suffix.lower() != ".svg":
        raise OptionError("--plot", f"expected a file name ending in .svg, got {str(path)!r}")


def robust_cmd(
    params: ParamsArg = None,
    runs: Annotated[int, typer.Option(
        "--runs", metavar="N", help="Number of sampled robots (1 to 10000000).")] = 1000,
    scenario: Annotated[str, typer.Option(
        "--scenario", metavar="NAME", help="tilt (start tilted, --theta0), step (position"
        " step, --setpoint), disturbance (input disturbance from 1 s, --disturbance) or"
        " all.")] = "tilt",
    seed: Annotated[int, typer.Option(
        "--seed", help="Seed of the sampling and the noise (>= 0); run i is the same robot"
        " whatever --runs is.")] = 0,
    first: Annotated[int, typer.Option(
        "--first", metavar="I", help="Index of the first run (re-run run I alone with"
        " --first I --runs 1).")] = 0,
    t_end: Annotated[float, typer.Option(
        "--t-end", metavar="S", help="Simulated time per run [s].")] = T_END,
    theta0: Annotated[float, typer.Option(
        "--theta0", metavar="DEG", help="Initial tilt of the tilt scenario [deg].")
    ] = round(math.degrees(TILT), 12),
    setpoint: Annotated[float, typer.Option(
        "--setpoint", metavar="M", help="Position step of the step scenario [m].")] = STEP,
    disturbance: Annotated[float, typer.Option(
        "--disturbance", metavar="V",
        help="Input voltage disturbance of the disturbance scenario [V].")] = DISTURBANCE,
    yes: Annotated[bool, typer.Option("--yes", help="Run more than 100,000 robots.")
                   ] = False,
    latency: LatencyOpt = None,
    q: QOpt = None,
    q_file: QFileOpt = None,
    qi: QiOpt = None,
    r: ROpt = None,
    ts: TsOpt = None,
    no_integral: NoIntegralOpt = False,
    weights: WeightsOpt = None,
    design: DesignFileOpt = None,
    order: OrderOpt = None,
    fc: FcOpt = None,
    method: MethodOpt = None,
    as_json: JsonOpt = False,
    output: Annotated[Optional[Path], typer.Option(
        "-o", "--output", metavar="FILE", help="Write one CSV row per run (sampled"
        " parameters, results per scenario, linear check; SI units) to FILE.",
        show_default=False)] = None,
    plot: Annotated[Optional[Path], typer.Option(
        "--plot", metavar="FILE.svg", help="Write histograms and the pass/fail scatter over"
        " the two most influential parameters to FILE.svg.", show_default=False)] = None,
    scheduler: SchedulerOpt = None,
    chunk: RunsChunkOpt = None,
) -> None:
    """Will the controller hold on the robot as built?  Monte Carlo over tolerances.

    Samples N robots from the parameter file's [tolerance] table (lab-grade defaults when
    it is absent), rebuilds each true plant, runs the nominal controller on it in the
    nonlinear closed loop (sensors, quantization, saturation; all runs vectorized) and
    checks its implemented loop linearly, both with the latency ([timing] or --latency).
    Prints the latency and the nominal design's verdict (ready/fragile/unstable, failed
    floors), the fractions that fell / were unstable / settled, percentiles (5/50/95), the
    linear check and the worst run's parameters.  --scheduler runs the robots on a Dask
    cluster, in chunks of --chunk runs, with the same answer bit for bit.
    """
    if scenario not in _SCENARIOS:
        raise OptionError("--scenario", f"I don't know the scenario {scenario!r}; I know:"
                          f" {', '.join(_SCENARIOS)}")
    from ...sim.robust import check_options

    # every numeric option, whether or not its scenario runs, before any work
    check_options(runs=runs, first=first, seed=seed, setpoint=setpoint,
                  disturbance=disturbance, allow_large=yes)
    if not math.isfinite(t_end):
        raise OptionError("--t-end", f"expected a finite time in s, got {t_end!r}")
    if not math.isfinite(theta0) or abs(theta0) >= 90.0:
        raise OptionError("--theta0", f"expected a tilt with |theta0| < 90 deg, got {theta0:g}")
    _check_plot_name(plot)
    cluster = cluster_context(scheduler, chunk)
    lat = latency_option(latency)
    inputs = {"PARAMS": params, "--design": design, "--q-file": q_file}
    check_output_file(output, option="-o", inputs=inputs) if output is not None else None
    check_output_file(plot, option="--plot", inputs=inputs) if plot is not None else None
    if output is not None and plot is not None and output.resolve() == plot.resolve():
        raise OptionError("--plot", f"{str(plot)!r} is also the -o file; give another name")
    from ...render.robust import render_robust, robust_svg, robust_to_csv, robust_to_dict
    from ...sim.robust import run_robust

    params_file = load_params_arg(params, design)
    kwargs = dict(runs=runs, first=first, seed=seed, scenario=scenario, t_end=t_end,
                  theta0=math.radians(theta0), setpoint=setpoint, disturbance=disturbance,
                  design_file=design, filter_opts=filter_options(order, fc, method),
                  latency=lat, chunk=chunk)
    dopts = design_options(q, qi, r, ts, no_integral, q_file, weights)
    with cluster as mapper:
        if sys.stderr.isatty():
            with typer.progressbar(length=runs, label="robust", file=sys.stderr) as bar:
                done = [0]

                def advance(n: int) -> None:
                    bar.update(n - done[0])
                    done[0] = n

                result = run_robust(params_file, dopts, progress=advance, mapper=mapper,
                                    **kwargs)
        else:  # no bar in pipes and logs
            result = run_robust(params_file, dopts, mapper=mapper, **kwargs)
    if output is not None:
        say_written(output, write_atomic(output, robust_to_csv(result), inputs=inputs))
    if plot is not None:
        say_written(plot, write_atomic(plot, robust_svg(result), option="--plot",
                                       inputs=inputs))
    typer.echo(dump_json(robust_to_dict(result)) if as_json else render_robust(result),
               nl=False)
