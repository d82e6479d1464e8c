"""`balbot identify`: fit the parameter file to the robot's own logs, write a corrected copy."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Optional

import typer

from ..common import (
    JsonOpt,
    OutOpt,
    check_output,
    dump_json,
    load_params_arg,
    say_written,
    write_atomic,
)

if TYPE_CHECKING:
    from ...analysis.identify import IdentifyResult


def identify_cmd(
    params: Annotated[Path, typer.Argument(
        metavar="PARAMS", help="Robot parameter file (TOML): the priors, and the file the"
        " corrected copy starts from.", show_default=False)],
    logs: Annotated[list[Path], typer.Argument(
        metavar="LOG...", help="CSV logs of one experiment ('name [unit]' header, as"
        " `balbot log` writes).", show_default=False)],
    experiment: Annotated[Optional[str], typer.Option(
        "--experiment", metavar="KIND", help="wheels-off or pendulum (default: told from"
        " the first log's columns).", show_default=False)] = None,
    output: OutOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Fit the robot's physical parameters to its logs: prior, estimate, 95 % interval.

    wheels-off (robot held, wheels in the air, voltage steps and a chirp on each motor):
    gearbox friction and the motor constants k_t, k_e (one factor); pendulum (hanging from
    its held wheels, motors off, body swinging): pitch inertia and the gearbox friction.
    Each experiment determines two combinations (the time constant and speed per volt; the
    swing frequency and decay): the other parameters (R_a and the rotor + wheel inertia;
    the CoM height) are reported as not determined and held at the file's value.  -o
    writes the parameter file with the identified values, comments and layout kept, each
    changed value annotated with the log it came from."""
    from ... import api

    inputs = {"PARAMS": params, **{f"LOG {log}": log for log in logs}}
    check_output(output, inputs)
    robot = load_params_arg(params)
    result = api.identify(robot, [str(log) for log in logs], experiment)
    if as_json:
        typer.echo(dump_json(_to_dict(result)), nl=False)
    else:
        typer.echo(_render(result), nl=False)
    if output is not None:
        say_written(output, write_atomic(output, result.corrected, inputs=inputs))


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def _to_dict(r: IdentifyResult) -> dict:
    return {
        "experiment": r.experiment, "logs": list(r.logs), "samples": r.samples,
        "rank": r.rank, "candidates": r.candidates,
        "residual_std": r.residual_std, "residual_unit": r.residual_unit,
        "parameters": [{"name": e.name, "key": e.key, "unit": e.unit, "prior": e.prior,
                        "estimate": float(e.value), "ci95": [_num(e.low), _num(e.high)],
                        "change": _num(e.change), "determined": e.determined}
                       for e in r.estimates],
        "combinations": [{"name": c.name, "unit": c.unit, "prior": c.prior,
                          "estimate": float(c.value), "ci95": [_num(c.low), _num(c.high)]}
                         for c in r.combinations],
        "nrmse": r.nrmse,
        "written": [{"key": c.key, "was": c.old, "now": c.new} for c in r.changes],
        "not_written": list(r.unwritten), "notes": list(r.notes),
    }


def _g(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:.4g}"


def _render(r: IdentifyResult) -> str:
    lines = [f"identify: {r.experiment}, {', '.join(r.logs)} ({r.samples} samples,"
             f" residual std {r.residual_std:.3g} {r.residual_unit})", ""]
    head = f"{'parameter':<26} {'unit':<10} {'prior':>11} {'estimate':>11}" \
           f"  {'95 % interval':<25} {'change':>8}"
    lines += [head, "-" * len(head)]
    for e in r.estimates:
        if e.determined:
            ci = f"[{_g(e.low)}, {_g(e.high)}]"
            ch = "-" if not math.isfinite(e.change) else f"{100 * e.change:+.1f} %"
        else:
            ci, ch = "not determined", "held"
        lines.append(f"{e.name:<26} {e.unit:<10} {_g(e.prior):>11} {_g(e.value):>11}"
                     f"  {ci:<25} {ch:>8}")
    lines += ["", "determined by the data:"]
    for c in r.combinations:
        lines.append(f"  {c.name:<30} {_g(c.value):>10} {c.unit:<9} [{_g(c.low)},"
                     f" {_g(c.high)}]  (file: {_g(c.prior)})")
    lines += ["", "fit: NRMSE " + ", ".join(f"{k} {100 * v:.2f} %" for k, v in r.nrmse.items())]
    lines += [f"note: {n}" for n in (*r.notes, *r.unwritten)]
    if r.changes:
        lines += ["", "corrected file (-o): " + ", ".join(c.key for c in r.changes)]
    return "\n".join(lines) + "\n"
