"""balbot: design and analysis toolchain for two-wheeled balancing robots.

State order everywhere: ``[gamma, theta, gamma_dot, theta_dot]`` (wheel angle,
body tilt [rad], and their rates [rad/s]); input ``u_a`` is the motor armature
voltage [V], the same on both motors.  SI units inside.

The library API is :mod:`balbot_cli.api` (``import balbot_cli.api as bb``):
``load_robot``, ``model``, ``design``, ``load_design``, ``filter_design``, ``verdict``,
``simulate``, ``export_c``, ``export_json``, ``sweep``, ``robust`` and the result types.
Importing this package stays as light as ``balbot --help`` (no numpy): the API is imported
on first use, and the names below are resolved lazily from it (``balbot_cli.load_robot``).
``design``, ``simulate``, ``export_c``, ``export_json``, ``sweep`` and ``robust`` are not
among them: at the top level those names are the pipeline's stage modules
(:mod:`balbot_cli.design.lqr`, ...).
"""

from __future__ import annotations

import os as _os
import signal as _signal
import sys as _sys
from importlib import import_module as _import_module

#: What an interrupted ``balbot`` prints (exit status 130).
INTERRUPTED = "balbot: interrupted"


def _interrupted_at_start_up(signum, frame):  # pragma: no cover - tested in a subprocess
    try:
        _os.write(2, (INTERRUPTED + "\n").encode())
    finally:
        _os._exit(130)


def _started_as_program() -> bool:
    """Whether this process is the ``balbot`` program (``balbot``, ``python -m balbot_cli``)."""
    arg0 = _sys.argv[0] if _sys.argv and _sys.argv[0] else ""
    name = _os.path.basename(arg0)
    return name in ("balbot", "balbot.exe") or (
        name == "__main__.py" and _os.path.basename(_os.path.dirname(arg0)) == "balbot_cli")


# Loading the app (typer, the commands) takes a few tenths of a second; a SIGINT then would
# print a KeyboardInterrupt traceback.  In the program only, until `cli.app.main` starts, it
# prints one line and exits 130, as an interrupt does later.  Only Python's own handler is
# replaced: an ignored SIGINT (a background job) stays ignored, a host's (pytest's) stays.
if _started_as_program() and _signal.getsignal(_signal.SIGINT) is _signal.default_int_handler:
    _signal.signal(_signal.SIGINT, _interrupted_at_start_up)

__version__ = "0.1.0"

#: Names of :mod:`balbot_cli.api` also served at the top level (lazily).
_API = ("load_robot", "model", "load_design", "filter_design", "verdict", "simulate",
        "export_c", "export_json", "sweep", "robust", "verify_firmware",
        "identify", "tune", "Plant", "Design", "Filter", "Loop", "SimOptions")

__all__ = ["__version__", "api", *_API]


def __getattr__(name: str):
    """Resolve the API names on first use (PEP 562), so ``import balbot_cli`` is light."""
    if name == "api":
        return _import_module(".api", __name__)
    if name in _API:
        return getattr(_import_module(".api", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    """The module's names plus the lazily served API names (for tab completion)."""
    return sorted({*globals(), *__all__})
