"""The package's error hierarchy.

Every error balbot raises on purpose derives from :class:`BalbotError`; each
subclass also inherits the matching builtin so callers can catch either.  The
CLI turns :class:`InputError` (and its subclasses) into one line on stderr and
exit status 2.
"""

from __future__ import annotations

__all__ = [
    "BalbotError",
    "InputError",
    "ParameterError",
    "OptionError",
    "DesignError",
    "ExportError",
    "no_kalman",
]


class BalbotError(Exception):
    """Base class of every error balbot raises on purpose."""


class InputError(BalbotError, ValueError):
    """The user's input (file, option, value) is not acceptable.  Exit status 2."""


class ParameterError(InputError):
    """The parameter file is missing, unreadable, not TOML, or fails the schema.

    ``key`` is the dotted key path (or ``None`` for file-level problems).
    """

    def __init__(self, message: str, *, key: str | None = None, source: str | None = None):
        self.key = key
        self.source = source
        super().__init__(message)


class OptionError(InputError):
    """A command-line option has a value outside what is accepted."""

    def __init__(self, option: str, message: str):
        self.option = option
        super().__init__(f"{option}: {message}")


class NotReadyError(OptionError):
    """A design refused for export: unstable or not ready to flash as implemented.

    An :class:`OptionError` of ``--force`` (which exports it anyway) whose message does not
    start with the flag: the user gave no bad ``--force``; the design is what is refused."""

    def __init__(self, message: str):
        self.option = "--force"
        InputError.__init__(self, message)


class DesignError(InputError):
    """A design cannot be computed (not stabilizable, weights not PSD, ...).

    It follows from the inputs (weights, sample time, plant), so it exits 2 like them.
    """


class ExportError(BalbotError, ValueError):
    """An export cannot be produced (mismatching design file, ...)."""


#: where the Kalman filter runs (``[estimator] kind = "kalman"``)
KALMAN_RUNS_IN = ("`balbot design`, `simulate`, `robust`, `compare`, `verify` and the C"
                  " (`export-gains`, `export-controller`)")


def no_kalman(source: str, where: str, why: str) -> ParameterError:
    """The refusal of ``[estimator] kind = "kalman"`` by what has only the complementary
    filter (``where``, e.g. ``"`balbot sweep`"``; ``why``, what it would run instead): one
    line keyed ``estimator.kind``, so that nothing runs the complementary filter under a
    Kalman verdict."""
    return ParameterError(
        f"{source}: estimator.kind: \"kalman\" runs in {KALMAN_RUNS_IN}; not in {where}"
        f" ({why}): use kind = \"complementary\" there", key="estimator.kind", source=source)
