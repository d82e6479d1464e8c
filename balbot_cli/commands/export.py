"""`balbot export-gains` (C header or JSON) and `balbot export-controller` (C99 sources)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..cli_common import (
    DesignFileOpt,
    FcOpt,
    MethodOpt,
    NoIntegralOpt,
    OrderOpt,
    OutOpt,
    ParamsArg,
    QFileOpt,
    QiOpt,
    QOpt,
    ROpt,
    TsOpt,
    check_folder,
    check_output,
    design_options,
    emit,
    filter_options,
    load_params_arg,
    write_files,
)
from ..errors import OptionError

FORMATS = ("c", "json")

FormatOpt = Annotated[str, typer.Option(
    "--format", metavar="c|json", help="c: C99 header balbot_gains.h; json: the same content"
    " as JSON.", show_default=False)]
DirOpt = Annotated[Path, typer.Option(
    "-o", "--output", metavar="DIR", help="Folder for balbot_gains.h, balbot_controller.h and"
    " balbot_controller.c (created if missing; files written atomically).",
    show_default=False)]


ForceOpt = Annotated[bool, typer.Option(
    "--force", help="Export even when the loop as implemented is unstable (the verdict is"
    " then stated in the files).")]


def _bundle(params, q, qi, r, ts, no_integral, design, order, fc, method, force, q_file=None):
    from ..export_data import build_export

    opts = design_options(q, qi, r, ts, no_integral, q_file)
    return build_export(load_params_arg(params), opts, design,
                        filter_options(order, fc, method), force=force)


def export_gains_cmd(
    params: ParamsArg = None,
    q: QOpt = None,
    q_file: QFileOpt = None,
    qi: QiOpt = None,
    r: ROpt = None,
    ts: TsOpt = None,
    no_integral: NoIntegralOpt = False,
    design: DesignFileOpt = None,
    order: OrderOpt = None,
    fc: FcOpt = None,
    method: MethodOpt = None,
    force: ForceOpt = False,
    fmt: FormatOpt = ...,
    output: OutOpt = None,
) -> None:
    """Export the gains for firmware: C99 header (static const float, BALBOT_*) or JSON.

    Control law: u = Nu r - K (x_hat - Nx r) - Ki x_I, x_I[k+1] = x_I[k] + (gamma - r).
    """
    if fmt not in FORMATS:
        raise OptionError("--format", f"expected c or json, got {fmt!r}")
    inputs = {"PARAMS": params, "--design": design, "--q-file": q_file}
    check_output(output, inputs)
    bundle = _bundle(params, q, qi, r, ts, no_integral, design, order, fc, method, force,
                     q_file)
    if fmt == "c":
        from ..export_c import generate_header

        text = generate_header(bundle)
    else:
        from ..export_json import generate_json

        text = generate_json(bundle)
    emit(text, output, inputs)


def export_controller_cmd(
    params: ParamsArg = None,
    q: QOpt = None,
    q_file: QFileOpt = None,
    qi: QiOpt = None,
    r: ROpt = None,
    ts: TsOpt = None,
    no_integral: NoIntegralOpt = False,
    design: DesignFileOpt = None,
    order: OrderOpt = None,
    fc: FcOpt = None,
    method: MethodOpt = None,
    force: ForceOpt = False,
    output: DirOpt = ...,
) -> None:
    """Write a dependency-free C99 reference controller (estimator, LQR, anti-windup, yaw PI).

    Files: balbot_gains.h, balbot_controller.h, balbot_controller.c; API
    balbot_init(&state, theta0) and balbot_step(&state, &input) -> voltages and PWM duties.
    """
    from ..export_c import GAINS_HEADER, generate_controller, generate_header

    folder = Path(output)
    inputs = {"PARAMS": params, "--design": design, "--q-file": q_file}
    check_folder(folder, inputs)
    bundle = _bundle(params, q, qi, r, ts, no_integral, design, order, fc, method, force,
                     q_file)
    files = {GAINS_HEADER: generate_header(bundle), **generate_controller(bundle)}
    write_files(folder, files, inputs)  # everything is generated before the first byte is written
