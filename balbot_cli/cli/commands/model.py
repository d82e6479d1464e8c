"""`balbot model`: composite body, nonlinear equations, linear model, transfer functions."""

from __future__ import annotations

from typing import Annotated

import typer

from ..common import JsonOpt, ParamsArg, dump_json, load_params_arg

InputOpt = Annotated[str, typer.Option(
    "--input", metavar="voltage|torque",
    help="Input of the linear model and transfer functions: the armature voltage u_a [V]"
         " or the motor torque u = 2 tau [N*m] (both motors, before the motor is folded"
         " in).")]


def model_cmd(params: ParamsArg = None, input_kind: InputOpt = "voltage",
              as_json: JsonOpt = False) -> None:
    """Composite body, nonlinear equations M(q), C, g(q), friction and motor with the file's
    numbers, linearized model (M, Fv, G, A, B), open-loop poles, and the transfer functions
    u -> gamma and u -> theta with their zeros (right-half-plane zeros flagged, with the
    bandwidth limit they imply)."""
    from ...analysis.views import eom_terms, plant_transfer_functions
    from ...render.model import model_to_dict, render_model
    from ...render.text import heading
    from ...render.views import (
        eom_to_dict,
        render_eom,
        render_input_model,
        render_tfs,
        tfs_to_dict,
    )
    from ...robot.model import build_model

    result = build_model(load_params_arg(params))
    ptf = plant_transfer_functions(result.linear, input_kind)
    eom = eom_terms(result.plant)
    if as_json:
        data = model_to_dict(result)
        data["eom"] = eom_to_dict(eom)
        data["input_model"] = tfs_to_dict(ptf)
        typer.echo(dump_json(data), nl=False)
        return
    parts = [render_model(result).rstrip("\n"),
             heading("Nonlinear equations of motion (handout), numbers of this file") + "\n"
             + render_eom(eom)]
    if input_kind == "torque":
        parts.append(heading("Torque-input model (before the motor is folded in)") + "\n"
                     + render_input_model(ptf))
    parts.append(heading(f"Transfer functions from {ptf.model.input_name} [{ptf.model.input_unit}]")
                 + "\n"
                 + render_tfs(ptf))
    typer.echo("\n\n".join(parts))
