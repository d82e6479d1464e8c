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

from importlib import import_module as _import_module

__version__ = "0.1.0"

#: Names of :mod:`balbot_cli.api` also served at the top level (lazily).
_API = ("load_robot", "model", "load_design", "filter_design", "verdict", "simulate",
        "export_c", "export_json", "sweep", "robust", "verify_firmware",
        "Plant", "Design", "Filter", "Loop", "SimOptions")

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
