"""File layouts of ``balbot export-controller``: plain C files, an Arduino library, a
PlatformIO project.  Returns ``{relative path: text}``; nothing here writes a file.

The fixed text (the ``Balance.ino`` sketch, ``library.properties``, ``platformio.ini``) is in
``templates/`` next to the C templates and is filled the same way
(:func:`.c_source.render_template`: ``${name}`` placeholders, ``$$`` for ``$``, strict).
"""

from __future__ import annotations

from ..errors import OptionError
from . import c_source as export_c
from .bundle import ExportBundle
from .c_source import (
    GAINS_HEADER,
    apply_prefix,
    c_comment_text,
    check_prefix,
    file_name,
    render_template,
)

__all__ = ["LAYOUTS", "layout_files", "balance_sketch"]

LAYOUTS = ("plain", "arduino", "platformio")


def balance_sketch(bundle: ExportBundle, prefix: str = "balbot") -> str:
    """``examples/Balance/Balance.ino`` for ``prefix`` (template ``Balance.ino``, written with
    the ``balbot_`` names that :func:`.c_source.apply_prefix` renames)."""
    p = check_prefix(prefix)
    text = render_template(
        "Balance.ino", version=c_comment_text(bundle.tool_version),
        robot=c_comment_text(bundle.robot_name), design=bundle.design_sha256)
    return apply_prefix(text, p)


def _library_properties(bundle: ExportBundle, prefix: str) -> str:
    """The Arduino library's ``library.properties`` (template of that name); ``prefix`` is a
    placeholder here, not a rename: the robot name in it must not be renamed."""
    return render_template(
        "library.properties", prefix=check_prefix(prefix),
        version=_semver(bundle.tool_version), robot=c_comment_text(bundle.robot_name),
        design=bundle.design_sha256)


def _semver(version: str) -> str:
    parts = [p for p in version.split(".") if p.isdigit()][:3]
    return ".".join(parts + ["0"] * (3 - len(parts)))


def _platformio_ini(prefix: str) -> str:
    """``platformio.ini`` (template of that name; the same for every prefix)."""
    return render_template("platformio.ini")


def layout_files(bundle: ExportBundle, vectors_json: str, layout: str = "plain",
                 prefix: str = "balbot") -> dict[str, str]:
    """Every file of ``layout`` as ``{relative path: text}``.

    Raises
    ------
    OptionError
        ``--layout`` or ``--prefix`` not accepted.
    """
    if layout not in LAYOUTS:
        raise OptionError("--layout", f"expected plain, arduino or platformio, got {layout!r}")
    check_prefix(prefix)
    sources = {file_name(GAINS_HEADER, prefix): export_c.generate_header(bundle, prefix),
               **export_c.generate_controller(bundle, prefix)}
    if layout == "plain":
        return {**sources, "test_vectors.json": vectors_json}
    if layout == "arduino":
        return {
            "library.properties": _library_properties(bundle, prefix),
            **{f"src/{k}": v for k, v in sources.items()},
            "examples/Balance/Balance.ino": balance_sketch(bundle, prefix),
            "extras/test_vectors.json": vectors_json,
        }
    return {
        "platformio.ini": _platformio_ini(prefix),
        **{f"lib/{prefix}_controller/src/{k}": v for k, v in sources.items()},
        "src/main.cpp": balance_sketch(bundle, prefix),
        "test/test_vectors.json": vectors_json,
    }
