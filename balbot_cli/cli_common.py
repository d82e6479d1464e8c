"""Shared pieces of the command line: argument types, design options, output helpers.

Imported at start-up by every command module: keep it light (no numpy, scipy, ...).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Annotated, Optional

import typer

from .errors import OptionError

__all__ = [
    "ParamsArg", "JsonOpt", "OutOpt", "QOpt", "QiOpt", "ROpt", "TsOpt", "NoIntegralOpt",
    "DesignFileOpt", "OrderOpt", "FcOpt", "MethodOpt", "design_options",
    "filter_options", "write_atomic", "dump_json", "load_params_arg",
    "emit", "check_folder", "write_files",
]

ParamsArg = Annotated[
    Path | None,
    typer.Argument(metavar="PARAMS",
                   help="Robot parameter file (TOML); default: the embedded lab robot.",
                   show_default=False),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object (SI units).")]


OutOpt = Annotated[Optional[Path], typer.Option("-o", "--output", help="Write to FILE"
                                            " (atomically) instead of standard output.")]
QOpt = Annotated[Optional[str], typer.Option(
    "--q", metavar="A,B,C,D",
    help="Q diagonal on [gamma, theta, gamma_dot, theta_dot] (4 numbers >= 0);"
         " default: Bryson's rule from the [design] table.", show_default=False)]
QiOpt = Annotated[Optional[float], typer.Option(
    "--qi", help="Integrator weight (>= 0); default: design.integrator_weight.",
    show_default=False)]
ROpt = Annotated[Optional[float], typer.Option(
    "--r", help="Input weight R (> 0) [1/V^2]; default: rho/u_max^2.", show_default=False)]
TsOpt = Annotated[Optional[str], typer.Option(
    "--ts", metavar="TIME", help="Sample time (> 0): seconds or a time with a unit (\"10 ms\");"
    " default: design.ts.", show_default=False)]
NoIntegralOpt = Annotated[bool, typer.Option(
    "--no-integral", help="Nominal design without integral action.")]
OrderOpt = Annotated[Optional[int], typer.Option(
    "--order", help="Complementary filter order 1, 2 or 3; default: estimator.order.",
    show_default=False)]
FcOpt = Annotated[Optional[str], typer.Option(
    "--fc", metavar="FREQ", help="Tilt filter crossover frequency: Hz, or with a unit"
    " (\"0.35 Hz\"; \"2.2 rad/s\" is 0.350 Hz); default: estimator.crossover.",
    show_default=False)]
MethodOpt = Annotated[Optional[str], typer.Option(
    "--method", help="Tilt filter discretization: backward-euler, tustin, zoh or"
    " forward-euler; default: estimator.method.", show_default=False)]
DesignFileOpt = Annotated[Optional[Path], typer.Option(
    "--design", help="Use a design saved by `balbot design -o` (its parameter hash must"
                     " match) instead of the design options.", show_default=False)]


def design_options(q, qi, r, ts, no_integral):
    """The library's DesignOptions from the CLI flags (validated by the library)."""
    from .pipeline import DesignOptions

    return DesignOptions(q=q, qi=qi, r=r, ts=quantity_option("--ts", ts, "time"),
                         integral=not no_integral)


def quantity_option(option: str, text: str | None, kind: str) -> float | None:
    """A flag's value: a plain number in SI, or a quantity string (``"10 ms"``, ``"2 rad/s"``)."""
    if text is None:
        return None
    try:
        return float(text) if text.strip() and text.strip()[-1].isdigit() else _si(text, kind)
    except ValueError as exc:
        raise OptionError(option, str(exc)) from None


def _si(text: str, kind: str) -> float:
    from .units import to_si

    return to_si(text, kind)


def filter_options(order, fc, method, tc=None):
    """The library's FilterOptions from the CLI flags (validated by the library)."""
    from .pipeline import FilterOptions

    return FilterOptions(order=order, fc=quantity_option("--fc", fc, "frequency"), tc=tc,
                         method=method)


def load_params_arg(params: Path | None):
    from .params import load_params

    return load_params(params)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _stage(path: Path, data: str | bytes, option: str) -> Path:
    """Write ``data`` to a temp file next to ``path`` (mode as a new file would get)."""
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise OptionError(option, f"folder {str(folder)!r} does not exist")
    if path.is_dir():
        raise OptionError(option, f"{str(path)!r} is a folder; give a file name")
    raw = data.encode("utf-8") if isinstance(data, str) else data
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise OptionError(option, f"cannot write in {str(folder)!r} ({exc.strerror})") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            os.fchmod(fh.fileno(), 0o666 & ~_umask())  # mkstemp's 0600 is for secrets
            fh.write(raw)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise OptionError(option, f"cannot write {str(path)!r} ({exc.strerror})") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(tmp)


def _commit(staged: list[tuple[Path, Path]], option: str) -> None:
    """Rename staged temp files onto their targets; on failure remove what is left."""
    try:
        for tmp, path in staged:
            os.replace(tmp, path)
    except OSError as exc:
        raise OptionError(option, f"cannot write {str(path)!r} ({exc.strerror})") from None
    finally:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)


def write_atomic(path: Path, data: str | bytes, *, option: str = "-o") -> None:
    """Write ``data`` to ``path`` through a temp file in the same folder, then rename.

    A failure leaves no partial file behind and is reported as an
    :class:`~balbot_cli.errors.OptionError` naming ``option``.
    """
    path = Path(path)
    _commit([(_stage(path, data, option), path)], option)


def dump_json(obj: object) -> str:
    """Deterministic JSON (sorted keys off: insertion order is the documented order)."""
    return json.dumps(obj, indent=2, allow_nan=False) + "\n"


def check_folder(folder: Path) -> None:
    """Refuse an output folder that exists as something else (before any work is done)."""
    if folder.exists() and not folder.is_dir():
        raise OptionError("-o", f"{str(folder)!r} exists and is not a folder")


def write_files(folder: Path, files: dict[str, str | bytes]) -> None:
    """Create ``folder`` (with parents) and write every file atomically, one line each."""
    check_folder(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OptionError("-o", f"cannot create folder {str(folder)!r} ({exc.strerror})") from None
    staged: list[tuple[Path, Path]] = []
    try:  # every file is staged before the first rename: all or (almost) nothing
        for name, data in files.items():
            staged.append((_stage(folder / name, data, "-o"), folder / name))
    except BaseException:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)
        raise
    _commit(staged, "-o")
    for name in files:
        typer.echo(f"wrote {folder / name}", err=True)


def emit(text: str, output: Path | None) -> None:
    """Print ``text``, or write it atomically to ``output``."""
    if output is None:
        typer.echo(text, nl=False)
    else:
        write_atomic(output, text)
        typer.echo(f"wrote {output}", err=True)
