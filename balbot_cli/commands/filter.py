"""`balbot filter`: complementary tilt filter, velocity filter, bias/drift analysis."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from ..cli_common import (
    FcOpt,
    JsonOpt,
    MethodOpt,
    OrderOpt,
    ParamsArg,
    dump_json,
    filter_options,
    load_params_arg,
)


def filter_cmd(
    params: ParamsArg = None,
    order: OrderOpt = None,
    fc: FcOpt = None,
    tc: Annotated[Optional[float], typer.Option(
        "--tc", help="Crossover time constant Tc = 1/(2 pi fc) [s] (instead of --fc).",
        show_default=False)] = None,
    method: MethodOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Tilt estimator design: coefficients, DC gains, zeros at z = 1, bias/drift errors."""
    from ..estimators import render_filter
    from ..pipeline import build_filter, filter_to_json

    # the analysis shows unstable filters too (marked UNSTABLE); the method's lost
    # properties come out as warnings on stderr
    result = build_filter(load_params_arg(params),
                          filter_options(order, fc, method, tc),
                          for_controller=False)
    if as_json:
        typer.echo(dump_json(filter_to_json(result)), nl=False)
    else:
        typer.echo(render_filter(result.tilt, result.velocity))
