"""`balbot report`: the design report (HTML page, Markdown summary, SVG figures) in a folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ..cli_common import (
    DesignFileOpt,
    NoIntegralOpt,
    ParamsArg,
    QiOpt,
    QOpt,
    ROpt,
    TsOpt,
    design_options,
    load_params_arg,
    write_atomic,
)
from ..errors import OptionError


def report_cmd(
    params: ParamsArg = None,
    q: QOpt = None,
    qi: QiOpt = None,
    r: ROpt = None,
    ts: TsOpt = None,
    no_integral: NoIntegralOpt = False,
    design: DesignFileOpt = None,
    output: Annotated[Optional[Path], typer.Option(
        "-o", "--output", metavar="DIR", help="Folder for report.html, summary.md and the"
        " figures (created with its parents); default: reports/<robot name>/.",
        show_default=False)] = None,
) -> None:
    """Design report: report.html (open it in any browser), summary.md and SVG figures.

    Everything is computed before the first file is written; re-running gives
    byte-identical files (no dates; the parameter file's SHA-256 is shown instead).
    """
    from ..report import build_report, render_report, report_dirname

    params_file = load_params_arg(params)
    if design is not None and (q, qi, r, ts, no_integral) != (None, None, None, None, False):
        raise OptionError("--design", "give either --design FILE or design options (--q, --qi,"
                          " --r, --ts, --no-integral), not both")
    report = build_report(params_file, design_options(q, qi, r, ts, no_integral),
                          design_file=design)
    files = render_report(report)
    folder = output if output is not None else Path("reports") / report_dirname(
        params_file.robot.name)
    if folder.exists() and not folder.is_dir():
        raise OptionError("-o", f"{str(folder)!r} exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OptionError("-o", f"cannot create folder {str(folder)!r} ({exc.strerror})") from None
    for name, data in files.items():
        path = folder / name
        write_atomic(path, data)
        typer.echo(f"wrote {path}", err=True)
