"""`balbot tune`: an interactive design page over a precomputed sweep (one HTML file)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ...errors import OptionError
from ..common import (
    LatencyOpt,
    ParamsArg,
    check_output,
    latency_option,
    load_sweep_base_arg,
    refuse_kalman,
    say_written,
    write_atomic,
)

_GRID = "START:STOP:COUNT[:log] or a comma list"


def tune_cmd(
    params: ParamsArg = None,
    output: Annotated[Path, typer.Option(
        "-o", "--output", help="The HTML page to write (self-contained: opens offline).",
        show_default=False)] = ...,  # type: ignore[assignment]
    r: Annotated[Optional[str], typer.Option(
        "--r", metavar="GRID", help=f"Input weight R [1/V^2]: {_GRID}.",
        show_default=False)] = None,
    qi: Annotated[Optional[str], typer.Option(
        "--qi", metavar="GRID", help=f"Integrator weight: {_GRID}.",
        show_default=False)] = None,
    q_gamma: Annotated[Optional[str], typer.Option(
        "--q-gamma", metavar="GRID", help=f"Q weight on gamma [1/rad^2]: {_GRID}.",
        show_default=False)] = None,
    q_theta: Annotated[Optional[str], typer.Option(
        "--q-theta", metavar="GRID", help=f"Q weight on theta [1/rad^2]: {_GRID}.",
        show_default=False)] = None,
    q_gamma_dot: Annotated[Optional[str], typer.Option(
        "--q-gamma-dot", metavar="GRID", help=f"Q weight on gamma_dot [s^2/rad^2]: {_GRID}.",
        show_default=False)] = None,
    q_theta_dot: Annotated[Optional[str], typer.Option(
        "--q-theta-dot", metavar="GRID", help=f"Q weight on theta_dot [s^2/rad^2]: {_GRID}.",
        show_default=False)] = None,
    fc: Annotated[Optional[str], typer.Option(
        "--fc", metavar="GRID", help=f"Tilt filter crossover [Hz]: {_GRID}.",
        show_default=False)] = None,
    order: Annotated[Optional[str], typer.Option(
        "--order", metavar="GRID", help=f"Tilt filter order (1, 2, 3): {_GRID}.",
        show_default=False)] = None,
    ts: Annotated[Optional[str], typer.Option(
        "--ts", metavar="GRID", help=f"Sample time [s]: {_GRID}.",
        show_default=False)] = None,
    latency: LatencyOpt = None,
    csv: Annotated[Optional[Path], typer.Option(
        "--csv", metavar="FILE.csv", help="Also write the sweep as CSV; the page then gives"
        " the `--from-sweep FILE --row N` line too.", show_default=False)] = None,
) -> None:
    """Write an interactive tuning page: sliders over a sweep, every position a design.

    One HTML file with all JavaScript inlined (no server, no network): sliders for R, the
    Q diagonal, the integral weight and the filter crossover, choices of filter order and
    sample time.  Each position is one precomputed design of the grid (as `balbot
    sweep`), shown with the 0.1 m step and 5 deg tilt recovery as implemented (with the
    motor voltage and its battery limit), the loop Bode and Nyquist as implemented (the
    margins marked), the closed-loop poles, the Pareto scatter, the verdict (ready,
    fragile, unstable; the failed floors) and the `balbot design ... -o design.json` line
    to copy.  Keys not given take the
    default grid (R, q_I, q_gamma, q_theta, fc around the file's values; orders 1, 2:
    1,080 designs); one value fixes a key; at most 1,500 designs.
    """
    from ...analysis.tune import tune_space  # until api.tune is wired (thin wrapper)
    from ...render.tune import tune_page

    given = {"r": r, "qi": qi, "q_gamma": q_gamma, "q_theta": q_theta,
             "q_gamma_dot": q_gamma_dot, "q_theta_dot": q_theta_dot, "fc": fc, "order": order,
             "ts": ts}
    grid = {k: v for k, v in given.items() if v is not None}
    latency_s = latency_option(latency)
    inputs = {"PARAMS": params}
    check_output(output, inputs)
    if csv is not None:
        check_output(csv, {**inputs, "-o": output}, option="--csv")
        if csv.resolve() == output.resolve():
            raise OptionError("--csv", f"{str(csv)!r} is the -o file: give another path")
    base = load_sweep_base_arg(params)  # plain data, cached: no schema import
    refuse_kalman(base.estimator_kind, base.source, "tune")
    space = tune_space(base, grid, latency=latency_s)
    for message in space.result.warnings:
        typer.echo(f"balbot: warning: {message}", err=True)
    page = tune_page(space, params=None if params is None else str(params), latency=latency_s,
                     sweep_file=None if csv is None else str(csv))
    files = [(output, page, "-o")]
    if csv is not None:
        from ...render.sweep import sweep_to_csv

        files.append((csv, sweep_to_csv(space.result), "--csv"))
    for path, data, flag in files:
        say_written(path, write_atomic(path, data, option=flag, inputs=inputs))
