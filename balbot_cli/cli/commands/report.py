"""`balbot report`: the design report (HTML page, Markdown summary, SVG figures) in a folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ..common import (
    DesignFileOpt,
    FcOpt,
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
    check_folder,
    design_options,
    filter_options,
    latency_option,
    load_params_arg,
    write_files,
)


def report_cmd(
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
    output: Annotated[Optional[Path], typer.Option(
        "-o", "--output", metavar="DIR", help="Folder for report.html, summary.md and the"
        " figures (created with its parents); default: reports/<parameter file name>/.",
        show_default=False)] = None,
) -> None:
    """Design report: report.html (open it in any browser), summary.md and SVG figures.

    Everything is computed before the first file is written; re-running gives
    byte-identical files (no dates; the parameter file's SHA-256 is shown instead).
    """
    from ...render.report import build_report, render_report

    inputs = {"PARAMS": params, "--design": design, "--q-file": q_file}
    if output is not None:
        check_folder(output, inputs)  # before even reading PARAMS
    params_file = load_params_arg(params, design, command="report")
    folder = output if output is not None else _default_folder(params, params_file.robot.name)
    check_folder(folder, inputs)  # before the work: a refused folder costs nothing
    report = build_report(params_file, design_options(q, qi, r, ts, no_integral, q_file, weights),
                          design_file=design, filter_opts=filter_options(order, fc, method),
                          latency=latency_option(latency))
    files = render_report(report)
    write_files(folder, files, inputs)


def _default_folder(params: Path | None, robot_name: str) -> Path:
    """``reports/<file stem>/``: one folder per parameter file, never another robot's."""
    from ...errors import OptionError
    from ...render.report import report_dirname

    stem = robot_name if params is None else Path(params).stem  # embedded: reports/lab-robot
    folder = Path("reports") / report_dirname(stem)
    summary = folder / "summary.md"
    if summary.is_file():
        try:
            first = summary.read_text("utf-8", errors="replace").split("\n", 1)[0]
        except OSError:
            first = ""
        other = first.removeprefix("# balbot report: ")
        if first.startswith("# balbot report: ") and other != _md_name(robot_name):
            raise OptionError("-o", f"the default folder {str(folder)!r} holds the report of"
                              f" robot {other!r}, not {robot_name!r}: give -o DIR or rename"
                              " the parameter file")
    return folder


def _md_name(name: str) -> str:
    from ...render.report import _md_cell

    return _md_cell(name)
