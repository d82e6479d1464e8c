"""`balbot filter`: complementary tilt filter, velocity filter, bias/drift analysis."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from ..cli_common import JsonOpt, ParamsArg, dump_json, load_params_arg


def filter_cmd(
    params: ParamsArg = None,
    order: Annotated[Optional[int], typer.Option(
        "--order", help="Complementary filter order 1, 2 or 3; default: estimator.order.",
        show_default=False)] = None,
    fc: Annotated[Optional[float], typer.Option(
        "--fc", help="Crossover frequency [Hz]; default: estimator.crossover.",
        show_default=False)] = None,
    tc: Annotated[Optional[float], typer.Option(
        "--tc", help="Crossover time constant Tc = 1/(2 pi fc) [s] (instead of --fc).",
        show_default=False)] = None,
    method: Annotated[Optional[str], typer.Option(
        "--method", help="Discretization: backward-euler, tustin, zoh or forward-euler;"
        " default: estimator.method.", show_default=False)] = None,
    as_json: JsonOpt = False,
) -> None:
    """Tilt estimator design: coefficients, DC gains, zeros at z = 1, bias/drift errors."""
    from ..estimators import render_filter
    from ..pipeline import FilterOptions, build_filter, filter_to_json

    # the analysis shows unstable filters too (marked UNSTABLE); the method's lost
    # properties come out as warnings on stderr
    result = build_filter(load_params_arg(params),
                          FilterOptions(order=order, fc=fc, tc=tc, method=method),
                          for_controller=False)
    if as_json:
        typer.echo(dump_json(filter_to_json(result)), nl=False)
    else:
        typer.echo(render_filter(result.tilt, result.velocity))
