"""Reading parameter files: the bytes and the source label, and the embedded presets.

Kept apart from :mod:`balbot_cli.robot.params` (which defines the pydantic schema) so that a
command that finds its validated data in the cache (``balbot sweep``) reads its input
without importing pydantic.
"""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path

from ..errors import OptionError, ParameterError

__all__ = ["DEFAULT_PARAMS_NAME", "PRESETS", "MAX_WINDOW", "preset_text",
           "default_params_text", "read_params", "window_samples", "DESIGN_FILE_KIND",
           "EMBEDDED_PARAMS", "design_params_file", "read_design_json"]

#: The ``kind`` of a design file saved by ``balbot design -o``.
DESIGN_FILE_KIND = "balbot-design"

#: The design file's ``params_file`` for the embedded lab robot (no path on disk).
EMBEDDED_PARAMS = "<embedded>"

DEFAULT_PARAMS_NAME = "lab_robot.toml"
PRESETS: dict[str, str] = {"lab": DEFAULT_PARAMS_NAME, "balboa-32u4": "balboa_32u4.toml",
                           "nxtway-gs": "nxtway_gs.toml"}
MAX_WINDOW = 100  # samples: the longest velocity window


def window_samples(velocity_window: float | int, ts: float) -> int:
    """The real derivative's ``N_w`` at sample time ``ts`` [s] for ``[estimator]
    velocity_window``: samples (an int) as given, a time [s] rounded to samples."""
    if isinstance(velocity_window, int):
        return velocity_window
    return max(1, min(MAX_WINDOW, int(math.floor(velocity_window / ts + 0.5))))


def preset_text(preset: str, *, name: str | None = None) -> str:
    """An embedded parameter file; ``name`` replaces its ``name = ...`` line.

    Raises
    ------
    KeyError
        For an unknown preset (the CLI lists :data:`PRESETS`).
    """
    import json
    import re

    text = resources.files("balbot_cli").joinpath("data", PRESETS[preset]).read_text("utf-8")
    if name is not None:  # a TOML basic string: JSON's escapes are valid TOML escapes
        text = re.sub(r'^name = ".*"$', lambda _: f"name = {json.dumps(name)}", text, count=1,
                      flags=re.MULTILINE)
    return text


def default_params_text() -> str:
    """The embedded lab robot's parameter file (TOML text)."""
    return preset_text("lab")


def read_params(path: str | Path | None = None) -> tuple[bytes, str]:
    """The bytes and the source label of a parameter file (input policy: a regular file of
    at most 1 MiB, nesting checked), or of the embedded lab robot for ``None``."""
    if path is None:
        data = default_params_text().encode("utf-8")
        source = f"<embedded {DEFAULT_PARAMS_NAME}>"
    else:
        from ..fileio import check_nesting, read_input, short_path

        source = short_path(str(Path(path)))

        def fail(why: str) -> ParameterError:
            return ParameterError(f"{source}: {why}")

        data = read_input(path, fail=fail, expected="a TOML parameter file").data
        check_nesting(data.decode("utf-8", "replace"), syntax="toml", fail=fail)
    return data, source


def design_params_file(path: Path) -> Path | None:
    """The parameter file a saved design names (``None``: the embedded lab robot), resolved
    against the design file's folder; for commands given ``--design`` and no PARAMS.

    Raises
    ------
    OptionError
        ``--design: ...`` when the file is unreadable or not a design file, or names no
        parameter file (a design saved before balbot recorded it: give PARAMS).
    """
    data = read_design_json(path)
    name = data.get("params_file")
    if name == EMBEDDED_PARAMS:
        return None
    if not isinstance(name, str) or not name or "\x00" in name:
        raise OptionError("--design", f"{path}: names no parameter file (saved by an older"
                          " balbot); give the parameter file as PARAMS")
    target = Path(name) if Path(name).is_absolute() else Path(path).parent / name
    if not target.exists():
        raise OptionError("--design", f"{path} was made from {name!r}, which is not at"
                          f" {str(target)!r}; give the parameter file as PARAMS")
    return target


def read_design_json(path: Path) -> dict:
    """The JSON object of a saved design file, read under the input policy."""
    from ..fileio import check_nesting, read_input, short_path

    label = short_path(str(path))

    def fail(why: str) -> OptionError:
        return OptionError("--design", f"{label}: {why}")

    raw = read_input(path, fail=fail, expected="a balbot design file (JSON)").data
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise fail(f"not a balbot design file (not UTF-8 text, byte {exc.start})") from None
    check_nesting(text, syntax="json", fail=fail)
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, int digit limit
        raise fail(f"not a balbot design file ({exc})") from None
    if not isinstance(data, dict) or data.get("kind") != DESIGN_FILE_KIND:
        raise fail("not a balbot design file (write one with `balbot design -o FILE`)")
    return data

