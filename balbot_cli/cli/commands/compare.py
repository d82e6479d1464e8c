"""`balbot compare`: designs side by side (saved design files and/or R values)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ...errors import OptionError
from ..common import (
    FcOpt,
    JsonOpt,
    LatencyOpt,
    MethodOpt,
    OrderOpt,
    dump_json,
    filter_options,
    latency_option,
    load_params_arg,
)
from ._plots import check_plot_dir, write_plot_dir


def compare_cmd(
    designs: Annotated[Optional[list[Path]], typer.Argument(
        metavar="[PARAMS] [DESIGN.json]...", help="Robot parameter file (TOML, first; default:"
        " the one the first design names, else the embedded lab robot) and designs saved by"
        " `balbot design -o`.", show_default=False)] = None,
    params: Annotated[Optional[Path], typer.Option(
        "--params", metavar="FILE", help="The parameter file, as the first argument does"
        " (kept for older scripts).", show_default=False, hidden=True)] = None,
    r: Annotated[Optional[str], typer.Option(
        "--r", metavar="R1,R2,...", help="Input weights R [1/V^2] to design on the fly (the"
        " file's other design defaults).", show_default=False)] = None,
    order: OrderOpt = None,
    fc: FcOpt = None,
    method: MethodOpt = None,
    latency: LatencyOpt = None,
    plot_dir: Annotated[Optional[Path], typer.Option(
        "--plot-dir", metavar="DIR", help="Write overlaid step/tilt responses and loop Bode"
        " diagrams as SVG files in DIR.", show_default=False)] = None,
    as_json: JsonOpt = False,
) -> None:
    """Gains, poles, margins, verdicts, sensitivity peaks and step metrics of two or more
    designs side by side (0.1 m position step on the nonlinear robot).

    Each design's verdict (ready, fragile or unstable as implemented, and the failed
    floors) and its step are with the latency ([timing] or --latency); the step's
    set-point is ramped at [setpoints] speed, as the firmware does."""
    from ...analysis.compare import build_comparison, parse_r_list
    from ...render.compare import comparison_to_dict, render_comparison

    r_values = parse_r_list(r) if r is not None else []
    lat = latency_option(latency)
    files = list(designs or [])
    if files and _is_params_file(files[0]):
        if params is not None:
            raise OptionError("PARAMS", f"given twice ({str(files[0])!r} and --params"
                              f" {str(params)!r}); give the parameter file once, first")
        params = files.pop(0)
    for f in files:
        if _is_params_file(f):
            raise OptionError("DESIGN.json", f"{str(f)!r} is a parameter file; give it first"
                              " (balbot compare [PARAMS] [DESIGN.json]...)")
    if len(files) + len(r_values) < 2:
        raise OptionError("DESIGN.json/--r", "give at least two designs to compare (saved"
                          " design files, R values with --r, or both)")
    inputs = {"PARAMS": params, **{f"DESIGN {f}": f for f in files}}
    if plot_dir is not None:
        check_plot_dir(plot_dir, "--plot-dir", inputs)
    comparison = build_comparison(load_params_arg(params, files[0] if files else None),
                                  design_files=files,
                                  r_values=r_values,
                                  filter_opts=filter_options(order, fc, method),
                                  latency=lat)
    if plot_dir is not None:
        from ...render.figures import fig_compare_steps, fig_loop_bode, render

        loops = [e.loops[1] or e.loops[0] for e in comparison.entries]
        files_out = render({
            "compare_steps.svg": lambda: fig_compare_steps(
                [(e.label, e.step) for e in comparison.entries]),
            "compare_bode.svg": lambda: fig_loop_bode(
                loops, "Loops as implemented (ideal where unstable), broken at the plant"
                       " input")})
        write_plot_dir(plot_dir, files_out, "--plot-dir", inputs)
    if as_json:
        typer.echo(dump_json(comparison_to_dict(comparison)), nl=False)
    else:
        typer.echo(render_comparison(comparison))


def _is_params_file(path: Path) -> bool:
    """A TOML parameter file rather than a saved design: by its name, else by its first
    character (a design file is a JSON object)."""
    if path.suffix.lower() == ".toml":
        return True
    if path.suffix.lower() == ".json":
        return False
    try:
        if not path.is_file():  # a FIFO or device is never opened here (input policy)
            return False
        with open(path, "rb") as fh:
            head = fh.read(4096).lstrip()
    except OSError:
        return False  # the design reader says what is wrong with it
    return not head.startswith(b"{")
