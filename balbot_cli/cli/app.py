"""The ``balbot`` command line: parse options, call one library function, print or write.

No numerics here.  Heavy libraries (scipy, matplotlib, control) are imported only
inside the commands that need them, so ``balbot --help`` stays fast.

Errors: the package's :class:`~balbot_cli.errors.InputError` (bad file, bad option)
prints one line ``balbot: error: ...`` on stderr and exits 2; other balbot errors
exit 1; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path
from typing import Annotated

import typer

from .. import __version__
from ..errors import BalbotError, InputError, OptionError
from ..fileio import check_output_file
from ..warnings import BalbotWarning
from .commands.compare import compare_cmd as _compare_cmd
from .commands.design import design as _design_cmd
from .commands.export import export_controller_cmd as _export_controller_cmd
from .commands.export import export_gains_cmd as _export_gains_cmd
from .commands.filter import filter_cmd as _filter_cmd
from .commands.identify import identify_cmd as _identify_cmd
from .commands.log import log_cmd as _log_cmd
from .commands.model import model_cmd as _model_cmd
from .commands.report import report_cmd as _report_cmd
from .commands.robust import robust_cmd as _robust_cmd
from .commands.simulate import simulate_cmd as _simulate_cmd
from .commands.sweep import sweep_cmd as _sweep_cmd
from .commands.tune import tune_cmd as _tune_cmd
from .commands.verify import verify_cmd as _verify_cmd
from .common import dump_json, say_written, use_path_command, write_atomic

__all__ = ["app", "main"]

# typer re-exports click's BadParameter (from click itself, or from its vendored copy in
# newer typer releases); its bases are click's UsageError and ClickException.
_ClickException = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")

app = typer.Typer(
    name="balbot",
    help="Design and analysis toolchain for two-wheeled balancing robots.\n\n"
    "State order [gamma, theta, gamma_dot, theta_dot] (rad, rad/s), input u_a [V], SI units."
    " PARAMS is a TOML robot file; without it the embedded lab robot is used.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    # fixed help width: the README's CLI reference is generated from --help
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 88,
                      "terminal_width": 88},
)

def _version(value: bool) -> None:
    if value:
        typer.echo(f"balbot {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Show the version and exit.")] = False,
    debug: Annotated[bool, typer.Option("--debug",
                                        help="Show tracebacks for errors.")] = False,
) -> None:
    """Design and analysis toolchain for two-wheeled balancing robots."""


# --------------------------------------------------------------------------- commands
@app.command()
def init(
    path: Annotated[Path, typer.Argument(metavar="PATH", help="Where to write the file.")],
    preset: Annotated[str, typer.Option(
        "--preset", metavar="NAME", help="Robot to start from: lab (the Padova lab robot),"
        " balboa-32u4 (Pololu Balboa 32U4, lumped public data) or nxtway-gs (the LEGO NXT"
        " robot of Yamamoto's published model and LQR, gyro only).")] = "lab",
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing file.")] = False,
) -> None:
    """Write a robot parameter file to edit for your robot; its name is the file's stem."""
    from ..robot.params import PRESETS, preset_text

    if preset not in PRESETS:
        raise OptionError("--preset", f"expected one of {', '.join(PRESETS)}, got {preset!r}")
    if check_output_file(path, option="PATH") and not force:
        raise OptionError("PATH", f"{str(path)!r} exists; use --force to overwrite it")
    name = path.stem or "robot"
    say_written(path, write_atomic(path, preset_text(preset, name=name), option="PATH"))


@app.command()
def schema(export: Annotated[bool, typer.Option(
        "--export", help="The JSON Schema of `export-gains --format json` instead.")] = False,
           ) -> None:
    """Print the JSON Schema of the parameter file (for editors that validate TOML)."""
    if export:
        from ..firmware.json_export import json_schema as export_schema

        typer.echo(dump_json(export_schema()), nl=False)
        return
    from ..robot.params import json_schema

    typer.echo(dump_json(json_schema()), nl=False)


app.command("model")(_model_cmd)
app.command("design")(_design_cmd)
app.command("filter")(_filter_cmd)
app.command("export-gains")(_export_gains_cmd)
app.command("export-controller")(_export_controller_cmd)
app.command("simulate")(_simulate_cmd)
app.command("report")(_report_cmd)
app.command("verify")(_verify_cmd)
app.command("robust")(_robust_cmd)
app.command("compare")(_compare_cmd)
app.command("sweep")(_sweep_cmd)
app.command("tune")(_tune_cmd)
app.command("identify")(_identify_cmd)
app.command("log")(_log_cmd)
use_path_command(app)  # path arguments keep a trailing '/' (it names a folder)


# --------------------------------------------------------------------------- entry point
def main(argv: list[str] | None = None) -> int:
    """Console entry point; returns the exit status (also used by the tests)."""
    # One BLAS thread: on balbot's 5x5..16x16 matrices threads cost more than they save
    # (expm 11 ms instead of 21 us on a busy 2-core machine).  Set in the environment
    # before numpy loads (threadpoolctl could only limit an already loaded BLAS, and this
    # costs no import); a value the user set wins.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:
        return _main(argv)
    except KeyboardInterrupt:  # outside typer's own handler (it exits 130 too)
        return _interrupted()
    except Exception as exc:
        if _an_interrupt(exc):
            return _interrupted()
        raise


def _an_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` is an interrupt in disguise: a KeyboardInterrupt in its chain, or
    pydantic-core's SchemaError for a validator whose building a SIGINT interrupted (it
    reports the interrupt in its text, "Error building ... validator: KeyboardInterrupt",
    with no chain; seen when the interrupt lands while a schema is first built)."""
    seen = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, KeyboardInterrupt):
            return True
        if type(e).__name__ == "SchemaError" and "KeyboardInterrupt" in str(e):
            return True
        e = e.__cause__ or e.__context__
    return False


def _interrupted() -> int:
    from .. import INTERRUPTED

    typer.echo(INTERRUPTED, err=True)
    return 130


def _main(argv: list[str] | None) -> int:
    import signal

    from .. import _interrupted_at_start_up as startup_handler

    # start-up is over: an interrupt is a KeyboardInterrupt again (`balbot log` stops on it)
    if signal.getsignal(signal.SIGINT) is startup_handler:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    args = list(sys.argv[1:] if argv is None else argv)
    debug = _global_debug(args)
    with warnings.catch_warnings():
        warnings.simplefilter("always", BalbotWarning)
        shown = warnings.showwarning

        def show(message, category, *rest, **kw):  # balbot's warnings: one line each
            if issubclass(category, BalbotWarning):
                typer.echo(f"balbot: warning: {message}", err=True)
            else:
                shown(message, category, *rest, **kw)

        warnings.showwarning = show
        return _run(args, debug)


def _global_debug(args: list[str]) -> bool:
    """``--debug`` among the global options (before the command name); elsewhere it is an
    unknown option of the command, reported as a usage error like any other."""
    for arg in args:
        if arg == "--debug":
            return True
        if arg == "--" or not arg.startswith("-"):
            return False
    return False


def _command_app(args: list[str]) -> typer.Typer:
    """The app to run ``args`` with: when they name a command (after the global options),
    a copy of :data:`app` holding that command only, so that typer builds the options of
    one command instead of all thirteen (~20 ms of every run); else :data:`app` itself
    (``balbot --help``, ``--version``, an unknown command and its suggestions)."""
    import copy

    for arg in args:
        if arg == "--debug":
            continue
        if arg.startswith("-"):
            return app
        infos = [c for c in app.registered_commands
                 if (c.name or c.callback.__name__.replace("_", "-")) == arg]
        if len(infos) != 1:
            return app
        lean = copy.copy(app)
        lean.registered_commands = infos
        return lean
    return app


def _run(args: list[str], debug: bool) -> int:
    try:
        result = _command_app(args)(args=args, prog_name="balbot", standalone_mode=False)
    except typer.Exit as exc:
        return int(exc.exit_code)
    except typer.Abort:
        typer.echo("balbot: aborted", err=True)
        return 1
    except _ClickException as exc:  # usage errors: unknown option, bad type, ...
        if debug:
            raise
        typer.echo(f"balbot: error: {_usage_message(exc)}", err=True)
        return exc.exit_code
    except InputError as exc:
        if debug:
            raise
        typer.echo(f"balbot: error: {exc}", err=True)
        return 2
    except BalbotError as exc:
        if debug:
            raise
        typer.echo(f"balbot: error: {exc}", err=True)
        return 1
    except BrokenPipeError:  # `balbot model | head`
        sys.stderr.close()
        return 0
    if result == 130:  # typer turns a KeyboardInterrupt into 130 (no command returns it)
        return _interrupted()
    return int(result) if isinstance(result, int) else 0


#: click's wording of a value its type refuses, and what balbot says instead
_NOT_A = {"int": "an integer", "integer": "an integer", "float": "a number"}


def _usage_message(exc) -> str:
    """A usage error in balbot's words where the option parser's differ: a value an integer
    or number option refuses is ``--first: expected an integer, got '1e30'`` (the form of
    every other refusal), not click's ``Invalid value for '--first': '1e30' is not a valid
    int.``; anything else as click says it."""
    import re

    param = getattr(exc, "param", None)
    found = re.fullmatch(r"'(.*)' is not a valid (int|integer|float)\.", str(exc.message),
                         re.S)
    if param is not None and found and getattr(param, "opts", None):
        name = max(param.opts, key=len)
        return f"{name}: expected {_NOT_A[found.group(2)]}, got {found.group(1)!r}"
    return exc.format_message()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
