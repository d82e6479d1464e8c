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
    Margins are given for ideal state feedback and for the loop as implemented, with
    the complementary filter, the velocity filter and the encoders in it.
    """
    from ..design import design_to_dict, margins_to_dict, render_design, render_margins
    from ..loop import implemented_margins
    from ..pipeline import build_design, build_filter, build_loop, design_file_dict

    params_file = load_params_arg(params)
    result = build_design(params_file, design_options(q, qi, r, ts, no_integral))
    # the margins of the loop as the firmware closes it, with the estimator in it
    implemented = implemented_margins(build_loop(result, build_filter(params_file,
                                                                      ts=result.design.Ts)))
    if output is not None:
        write_atomic(output, dump_json(design_file_dict(result)))
        typer.echo(f"wrote {output}", err=True)
    if as_json:
        data = design_to_dict(result.design)
        data["margins_implemented"] = margins_to_dict(implemented)
        typer.echo(dump_json(data), nl=False)
    else:
        typer.echo(render_design(result.design))
        typer.echo(render_margins(implemented, "Margins as implemented (with the estimator"
                                  " in the loop)"))
