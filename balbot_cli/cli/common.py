"""Shared pieces of the command line: argument types, design options, output helpers.

Imported at start-up by every command module: keep it light (no numpy, scipy, ...).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import warnings
from pathlib import Path
from typing import Annotated, Optional

import typer
import typer.core

from .. import fileio
from ..errors import OptionError
from ..fileio import Inputs

__all__ = [
    "ParamsArg", "JsonOpt", "OutOpt", "QOpt", "QFileOpt", "QiOpt", "ROpt", "TsOpt", "NoIntegralOpt",
    "WeightsOpt",
    "DesignFileOpt", "LatencyOpt", "ForceOpt", "latency_option", "OrderOpt", "FcOpt",
    "MethodOpt", "design_options",
    "filter_options", "write_atomic", "dump_json", "load_params_arg",
    "emit", "check_folder", "check_output", "write_files", "say_written", "Inputs",
    "PathCommand", "use_path_command",
]


class PathCommand(typer.core.TyperCommand):
    """A command whose path arguments remember how they were typed.

    pathlib drops a trailing ``/`` (``Path("new/") == Path("new")``), and a trailing
    ``/`` names a folder: every path option and argument is handed to the command as
    :func:`balbot_cli.fileio.given_path` (a ``Path`` that keeps the text), so the output
    and input policy of :mod:`balbot_cli.fileio` sees ``-o new/`` and ``robot.toml/``.
    """

    def invoke(self, ctx):
        for param in self.params:
            name = param.name
            if name in ctx.params and type(param.type).__name__ in ("TyperPath", "Path"):
                ctx.params[name] = _given(ctx.params[name], _label(param))
        return super().invoke(ctx)


def _label(param) -> str:
    """How messages name a parameter: its first flag (``-o``), or its metavar (``PARAMS``)."""
    opts = [o for o in getattr(param, "opts", []) if o.startswith("-")]
    if opts:
        return opts[0]
    # the last word of a metavar: "[PARAMS] [DESIGN.json]..." names its design files
    words = (param.metavar or param.name or "PATH").split()
    return words[-1].strip("[].") if words and words[-1].strip("[].") else "PATH"


def _given(value, label: str):
    """A path parameter's value as :func:`fileio.given_path`; a file typed as a folder
    (``robot.toml/``) is refused here, before any work, for inputs and outputs alike."""
    if isinstance(value, str):
        fileio.check_spelling(value, option=label)
        return fileio.given_path(value)
    if isinstance(value, (list, tuple)):
        return type(value)(_given(v, label) for v in value)
    return value


def use_path_command(app: typer.Typer) -> None:
    """Make every command registered on ``app`` a :class:`PathCommand`."""
    for info in app.registered_commands:
        if info.cls in (None, typer.core.TyperCommand):
            info.cls = PathCommand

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
    help="Q on [gamma, theta, gamma_dot, theta_dot]: the diagonal (4 numbers >= 0) or the"
         " full symmetric PSD 4x4 matrix row by row (16 numbers); default: [design] q or"
         " Bryson's rule from the [design] table.", show_default=False)]
QFileOpt = Annotated[Optional[Path], typer.Option(
    "--q-file", metavar="FILE", help="Read --q from a text file: 4 or 16 numbers separated by"
    " commas, spaces or newlines ('#' starts a comment).", show_default=False)]
QiOpt = Annotated[Optional[float], typer.Option(
    "--qi", help="Integrator weight (>= 0); default: design.integrator_weight.",
    show_default=False)]
ROpt = Annotated[Optional[float], typer.Option(
    "--r", help="Input weight R (> 0) [1/V^2]; default: rho/u_max^2.", show_default=False)]
TsOpt = Annotated[Optional[str], typer.Option(
    "--ts", metavar="TIME", help="Sample time (> 0): seconds or a time with a unit (\"10 ms\");"
    " 0 < Ts <= 1 s; default: design.ts.", show_default=False)]
NoIntegralOpt = Annotated[bool, typer.Option(
    "--no-integral", help="Nominal design without integral action.")]
WeightsOpt = Annotated[Optional[str], typer.Option(
    "--weights", metavar="discrete|continuous", help="What --q/--qi/--r weigh: the sum over"
    " samples (discrete) or the integral over time (continuous, mapped exactly to the"
    " sampled-data cost; qi then on the integral in rad*s); default: [design] weights.",
    show_default=False)]
OrderOpt = Annotated[Optional[int], typer.Option(
    "--order", help="Complementary filter order 1, 2 or 3; default: estimator.order.",
    show_default=False)]
FcOpt = Annotated[Optional[str], typer.Option(
    "--fc", metavar="FREQ", help="Tilt filter crossover frequency: Hz, or with a unit"
    " (\"0.35 Hz\"; \"2.2 rad/s\" is 0.350 Hz); below 1/(2 Ts); default: estimator.crossover.",
    show_default=False)]
MethodOpt = Annotated[Optional[str], typer.Option(
    "--method", help="Tilt filter discretization: backward-euler, tustin, zoh or"
    " forward-euler; default: estimator.method.", show_default=False)]
LatencyOpt = Annotated[Optional[str], typer.Option(
    "--latency", metavar="TIME", help="Time from the sampling instant to the new duty taking"
    " effect (\"3.4 ms\"; seconds without a unit), >= 0 and at most 10 sample periods;"
    " default: the parameter file's ([timing] and the IMU's output_rate and filter_delay;"
    " 0 without them).", show_default=False)]
ForceOpt = Annotated[bool, typer.Option(
    "--force", help="Export a design that is not ready to flash (fragile or unstable as"
    " implemented); the files state its verdict and every failed floor.")]
DesignFileOpt = Annotated[Optional[Path], typer.Option(
    "--design", help="Use a design saved by `balbot design -o` instead of the design"
                     " options; without PARAMS, the parameter file the design names (its"
                     " values must match; comments and layout may differ).",
    show_default=False)]


def design_options(q, qi, r, ts, no_integral, q_file=None, weights=None):
    """The library's DesignOptions from the CLI flags (validated by the library)."""
    from ..design.stages import DesignOptions

    if q_file is not None:
        if q is not None:
            raise OptionError("--q-file", "give either --q or --q-file, not both")
        q = read_q_file(q_file)
    return DesignOptions(q=q, qi=qi, r=r, ts=quantity_option("--ts", ts, "time"),
                         integral=not no_integral, weights=weights)


def latency_option(text: str | None) -> float | None:
    """``--latency``: a time >= 0 [s] (the range against Ts is checked by the library)."""
    value = quantity_option("--latency", text, "time")
    if value is not None and not (value >= 0.0 and value < float("inf")):
        raise OptionError("--latency", f"expected a time >= 0 (\"3.4 ms\"), got {text!r}")
    return value


def read_q_file(path: Path) -> str:
    """The numbers of a ``--q-file`` as the comma list ``--q`` takes."""
    raw = fileio.read_input(path, fail=lambda why: OptionError(
        "--q-file", f"{fileio.short_path(path)}: {why}"),
                            expected="a text file of 4 or 16 numbers", limit=4096).data
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise OptionError("--q-file", f"{str(path)!r}: not UTF-8 text") from None
    lines = [line.split("#", 1)[0] for line in text.splitlines()]
    items = [t for line in lines for t in line.replace(",", " ").replace(";", " ").split()]
    if not items:
        raise OptionError("--q-file", f"{str(path)!r}: no numbers (expected 4 or 16)")
    return ",".join(items)


def quantity_option(option: str, text: str | None, kind: str) -> float | None:
    """A flag's value: a plain number in SI, or a quantity string (``"10 ms"``, ``"2 rad/s"``)."""
    if text is None:
        return None
    try:
        return float(text) if text.strip() and text.strip()[-1].isdigit() else _si(text, kind)
    except ValueError as exc:
        raise OptionError(option, str(exc)) from None


def _si(text: str, kind: str) -> float:
    from ..robot.units import to_si

    return to_si(text, kind)


def filter_options(order, fc, method, tc=None):
    """The library's FilterOptions from the CLI flags (validated by the library)."""
    from ..estimate.stage import FilterOptions

    return FilterOptions(order=order, fc=quantity_option("--fc", fc, "frequency"), tc=tc,
                         method=method)


def params_relative(params: Path | None, output: Path) -> str | None:
    """PARAMS as a saved design records it: relative to the design file's folder (the two
    move together), ``None`` for the embedded lab robot."""
    import os

    if params is None:
        return None
    try:
        return Path(os.path.relpath(os.path.abspath(params),
                                    os.path.abspath(output.parent or "."))).as_posix()
    except ValueError:  # another drive (Windows)
        return Path(os.path.abspath(params)).as_posix()


#: what a command without the Kalman filter runs instead (:func:`refuse_kalman`)
_NO_KALMAN = {
    "report": "its estimator sections and firmware are the complementary filter's",
    "sweep": "it sweeps the complementary filter's crossover",
    "tune": "it tunes the complementary filter's crossover",
}


def refuse_kalman(kind: str, source: str, command: str) -> None:
    """``[estimator] kind = "kalman"`` in a command that has only the complementary filter
    (the report, the sweeps): one keyed line, exit 2, so that none runs the complementary
    filter under a Kalman verdict.  The others, the C exports and ``verify --engine simavr``
    included, run the Kalman filter (:data:`balbot_cli.errors.KALMAN_RUNS_IN`)."""
    if kind == "kalman":
        from ..errors import no_kalman

        raise no_kalman(source, f"`balbot {command}`",
                        _NO_KALMAN.get(command, "it has the complementary filter only"))


def load_params_arg(params: Path | None, design: Path | None = None, *,
                    command: str | None = None):
    """The parameter file PARAMS (or the embedded lab robot), read under the input policy.

    With ``design`` (``--design FILE``) and no PARAMS, the parameter file the saved design
    names (:func:`balbot_cli.robot.paramfile.design_params_file`).

    A validated robot is cached by the hash of the file's bytes and of the schema code
    (:func:`balbot_cli.robot.params.cache_key`) in ``$BALBOT_CACHE_DIR`` (default
    ``$XDG_CACHE_HOME/balbot`` or ``~/.cache/balbot``, created private): the next command
    on the same file skips the unit parsing (pint) and the validation, about 0.13 s.
    ``BALBOT_NO_CACHE=1`` turns it off; a missing, unwritable or corrupt cache is ignored,
    and so is an entry that another user owns or can write.  ``command``: the name of a
    command without the Kalman filter (:func:`refuse_kalman`).
    """
    from ..robot.paramfile import read_params

    if params is None and design is not None:
        from ..robot.paramfile import design_params_file

        params = design_params_file(design)
    result = _validated(*read_params(params))
    if command is not None:  # a command without the Kalman filter
        refuse_kalman(result.robot.estimator.kind, result.source, command)
    return result


def _validated(data: bytes, source: str):
    """:func:`load_params_arg` for bytes already read."""
    from ..robot.params import cache_key, params_from_cache, parse_params, robot_to_cache

    folder = _cache_dir()
    if folder is None:
        return parse_params(data, source=source)
    entry = folder / f"params-{cache_key(data)}.pickle"
    try:
        cached = params_from_cache(entry.read_bytes(), data, source=source) \
            if _private_file(entry) else None
    except OSError:
        cached = None
    if cached is not None:
        return cached
    result = parse_params(data, source=source)
    _write_cache(folder, entry, robot_to_cache(result.robot))
    return result


def load_sweep_base_arg(params: Path | None):
    """:func:`balbot_cli.design.sweep.sweep_base` of PARAMS, cached like :func:`load_params_arg` but
    as plain JSON (``sweep-<key>.json``), keyed by the file's bytes and every source file of
    balbot, numpy's and pydantic's versions: a hit reads and hashes the file, parses one
    JSON object and imports neither pydantic nor the schema (~70 ms of a sweep).  The file's
    plausibility warnings are issued again on a hit."""
    from ..design.sweep import SweepBase, sweep_base
    from ..robot.paramfile import read_params
    from ..warnings import BalbotWarning

    data, source = read_params(params)
    folder = _cache_dir()
    entry = None if folder is None else folder / f"sweep-{_code_key(data)}.json"
    if entry is not None and _private_file(entry):
        try:
            base = SweepBase.from_json(entry.read_text("utf-8"))
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
            base = None
        if base is not None:
            import dataclasses

            for message in base.warnings:
                warnings.warn(f"{source}: {message}", BalbotWarning, stacklevel=2)
            return dataclasses.replace(base, source=source)
    base = sweep_base(_validated(data, source))  # the bytes read once
    if entry is not None:
        _write_cache(folder, entry, base.to_json().encode("utf-8"))
    return base


def _code_key(data: bytes) -> str:
    """SHA-256 of ``data``, of every balbot source file, and of the Python, numpy and
    pydantic versions (pydantic's from its version file: no import)."""
    import hashlib
    import importlib.util
    import sys

    import numpy as np

    h = hashlib.sha256(data)
    pkg = Path(__file__).resolve().parent
    for src in sorted(pkg.rglob("*.py")):
        h.update(src.relative_to(pkg).as_posix().encode() + b"\0" + src.read_bytes())
    spec = importlib.util.find_spec("pydantic")
    if spec is not None and spec.origin:
        version = Path(spec.origin).with_name("version.py")
        h.update(version.read_bytes() if version.is_file() else b"")
    h.update(f"{sys.version}|numpy {np.__version__}".encode())
    return h.hexdigest()


def _write_cache(folder: Path, entry: Path, blob: bytes) -> None:
    """Write a cache entry atomically; any failure leaves no entry (the cache is an
    optimization only)."""
    tmp = None
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".entry-", suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            fh.write(blob)
        os.replace(tmp, entry)
        tmp = None
    except (OSError, ValueError):
        pass
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def _private_file(path: Path) -> bool:
    """A regular file (not a link) that this user owns and no one else can write."""
    import stat

    try:
        st = path.lstat()
    except OSError:
        return False
    return (stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid()
            and not st.st_mode & (stat.S_IWGRP | stat.S_IWOTH))


def _cache_dir() -> Path | None:
    if os.environ.get("BALBOT_NO_CACHE"):
        return None
    if os.environ.get("BALBOT_CACHE_DIR"):
        return Path(os.environ["BALBOT_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "balbot"


def write_atomic(path: Path, data: str | bytes, *, option: str = "-o",
                 inputs: Inputs | None = None) -> bool:
    """Write ``data`` to ``path`` under the output policy (:func:`fileio.write_file`).

    Returns whether an existing file was overwritten.
    """
    return fileio.write_file(path, data, option=option, inputs=inputs)


def dump_json(obj: object) -> str:
    """Deterministic JSON (sorted keys off: insertion order is the documented order)."""
    return json.dumps(obj, indent=2, allow_nan=False) + "\n"


def check_folder(folder: Path, inputs: Inputs | None = None) -> None:
    """Refuse an output folder the policy forbids (before any work is done)."""
    fileio.check_output_dir(folder, inputs=inputs)


def check_output(output: Path | None, inputs: Inputs | None = None, *,
                 option: str = "-o") -> None:
    """Refuse an output file the policy forbids (before any work is done); ``option``
    names it in the message."""
    if output is not None:
        fileio.check_output_file(output, option=option, inputs=inputs)


def say_written(path: Path, overwrote: bool) -> None:
    typer.echo(f"{'overwrote' if overwrote else 'wrote'} {path}", err=True)


def write_files(folder: Path, files: dict[str, str | bytes], inputs: Inputs | None = None) -> None:
    """Replace ``folder`` by one holding ``files``, all or nothing; one line per file."""
    existing = {name for name in files if os.path.isfile(os.path.join(folder, name))}
    fileio.write_dir(folder, files, inputs=inputs)
    for name in files:
        say_written(Path(folder) / name, name in existing)


def emit(text: str, output: Path | None, inputs: Inputs | None = None) -> None:
    """Print ``text``, or write it atomically to ``output``."""
    if output is None:
        typer.echo(text, nl=False)
    else:
        say_written(output, write_atomic(output, text, inputs=inputs))
