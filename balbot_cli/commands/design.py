"""`balbot design`: exact ZOH, discrete LQR with integral action, poles, margins."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ..cli_common import (
    JsonOpt,
    NoIntegralOpt,
    ParamsArg,
    QiOpt,
    QOpt,
    ROpt,
    TsOpt,
    design_options,
    dump_json,
    load_params_arg,
    write_atomic,
)


def design(
    params: ParamsArg = None,
    q: QOpt = None,
    qi: QiOpt = None,
    r: ROpt = None,
    ts: TsOpt = None,
    no_integral: NoIntegralOpt = False,
    as_json: JsonOpt = False,
    output: Annotated[Optional[Path], typer.Option(
        "-o", "--output", help="Save the design (with the parameter file's SHA-256) for"
        " export-gains/report --design.", show_default=False)] = None,
) -> None:
    """Discrete LQR design: gains K, Ki, Nx, Nu, closed-loop poles and stability margins.

    Control law: u = Nu r - K (x - Nx r) - Ki x_I, x_I[k+1] = x_I[k] + (gamma - r).
    """
    from ..design import design_to_dict, render_design
    from ..pipeline import build_design, design_file_dict

    result = build_design(load_params_arg(params), design_options(q, qi, r, ts, no_integral))
    if output is not None:
        write_atomic(output, dump_json(design_file_dict(result)))
        typer.echo(f"wrote {output}", err=True)
    if as_json:
        typer.echo(dump_json(design_to_dict(result.design)), nl=False)
    else:
        typer.echo(render_design(result.design))
