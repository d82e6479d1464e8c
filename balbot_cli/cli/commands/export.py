"""`balbot export-gains` (C header or JSON) and `balbot export-controller` (C99 sources)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ...errors import OptionError
from ..common import (
    DesignFileOpt,
    FcOpt,
    ForceOpt,
    LatencyOpt,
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
    WeightsOpt,
    check_folder,
    check_output,
    design_options,
    emit,
    filter_options,
    latency_option,
    load_params_arg,
    write_files,
)

FORMATS = ("c", "json")

FormatOpt = Annotated[str, typer.Option(
    "--format", metavar="c|json", help="c (default): C99 header balbot_gains.h; json: the"
    " same content as JSON with the estimator equations and the test vectors (schema: balbot"
    " schema --export).", show_default=False)]
DirOpt = Annotated[Path, typer.Option(
    "-o", "--output", metavar="DIR", help="Folder for balbot_gains.h, balbot_controller.h and"
    " balbot_controller.c (created if missing; files written atomically).",
    show_default=False)]


LayoutOpt = Annotated[str, typer.Option(
    "--layout", metavar="plain|arduino|platformio", help="plain: the C files and"
    " test_vectors.json; arduino: a library (library.properties, src/,"
    " examples/Balance/Balance.ino); platformio: a project with a leonardo environment (the"
    " sketch is for an ATmega32U4 board wired as the Balboa 32U4).")]
PrefixOpt = Annotated[str, typer.Option(
    "--prefix", metavar="NAME", help="Symbol, macro and file prefix (balbot_step ->"
    " NAME_step, BALBOT_K -> NAME_K); lower-case letters and digits.")]


def _bundle(params, q, qi, r, ts, no_integral, design, order, fc, method, force, q_file=None,
            latency=None, weights=None):
    from ...firmware.bundle import build_export

    opts = design_options(q, qi, r, ts, no_integral, q_file, weights)
    return build_export(load_params_arg(params, design), opts, design,
                        filter_options(order, fc, method), force=force,
                        latency=latency_option(latency))


def export_gains_cmd(
    params: ParamsArg = None,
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
    latency: LatencyOpt = None,
    force: ForceOpt = False,
    fmt: FormatOpt = "c",
    output: OutOpt = None,
) -> None:
    """Export the gains for firmware: C99 header (static const float, BALBOT_*) or JSON.

    Control law: u = Nu r - K (x_hat - Nx r) - Ki x_I, x_I[k+1] = x_I[k] + (gamma - r).
    """
    if fmt not in FORMATS:
        raise OptionError("--format", f"expected c or json, got {fmt!r}")
    inputs = {"PARAMS": params, "--design": design, "--q-file": q_file}
    check_output(output, inputs)
    if fmt == "c":
        from ...firmware.c_source import generate_header

        bundle = _bundle(params, q, qi, r, ts, no_integral, design, order, fc, method, force,
                         q_file, latency, weights)
        text = generate_header(bundle)
    else:
        from ...firmware.json_export import generate_json
        from ...firmware.vectors import build_firmware

        bundle, vectors = build_firmware(load_params_arg(params, design),
                                         design_options(q, qi, r, ts, no_integral, q_file, weights),
                                         design, filter_options(order, fc, method),
                                         force=force, latency=latency_option(latency))
        text = generate_json(bundle, vectors)
    emit(text, output, inputs)


def export_controller_cmd(
    params: ParamsArg = None,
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
    latency: LatencyOpt = None,
    force: ForceOpt = False,
    layout: LayoutOpt = "plain",
    prefix: PrefixOpt = "balbot",
    output: DirOpt = ...,
) -> None:
    """Write a dependency-free C99 firmware controller and its test vectors.

    Estimator, LQR with anti-windup, yaw PI, arming, fall cut-off, sensor checks, ramps.
    Files: balbot_gains.h, balbot_controller.h, balbot_controller.c, test_vectors.json;
    API balbot_init(&state, theta0), balbot_step(&state, &input, &output).
    """
    from ...firmware.c_source import check_prefix
    from ...firmware.layout import LAYOUTS, layout_files
    from ...firmware.vectors import build_firmware, vectors_json

    if layout not in LAYOUTS:
        raise OptionError("--layout", f"expected plain, arduino or platformio, got {layout!r}")
    check_prefix(prefix)
    folder = Path(output)
    inputs = {"PARAMS": params, "--design": design, "--q-file": q_file}
    check_folder(folder, inputs)
    opts = design_options(q, qi, r, ts, no_integral, q_file, weights)
    params_file = load_params_arg(params, design)
    bundle, vectors = build_firmware(params_file, opts, design,
                                     filter_options(order, fc, method), force=force,
                                     latency=latency_option(latency))
    files = layout_files(bundle, vectors_json(vectors), layout, prefix)
    # everything is generated before the first byte is written; each folder of the layout
    # is replaced all or nothing (the top folder first: it drops stale subfolders)
    groups: dict[Path, dict[str, str]] = {}
    for name, text in files.items():
        rel = Path(name)
        groups.setdefault(rel.parent, {})[rel.name] = text
    for sub in sorted(groups, key=lambda p: (len(p.parts), str(p))):
        write_files(folder / sub, groups[sub], inputs)
