"""File layouts of ``balbot export-controller``: plain C files, an Arduino library, a
PlatformIO project.  Returns ``{relative path: text}``; nothing here writes a file.

The fixed text (the ``Balance.ino`` sketch, ``library.properties``, ``platformio.ini``) is in
``templates/`` next to the C templates and is filled the same way
(:func:`.c_source.render_template`: ``${name}`` placeholders, ``$$`` for ``$``, strict).
The arduino and platformio layouts also carry, next to the sketch, its IMU driver
``balbot_imu.h`` written for ``[imu] chip`` (:mod:`.imu_chips`) and its telemetry frames
``balbot_telemetry.h``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..errors import ExportError, OptionError
from . import c_source as export_c
from .bundle import ExportBundle
from .c_source import (
    GAINS_HEADER,
    IMU_HEADER,
    TELEMETRY_HEADER,
    apply_prefix,
    c_comment_text,
    check_prefix,
    file_name,
    generate_imu_header,
    render_template,
    robot_of,
)
from .imu_chips import chip_config

if TYPE_CHECKING:
    from ..robot.params import Robot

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
                 prefix: str = "balbot", *, robot: Robot | None = None) -> dict[str, str]:
    """Every file of ``layout`` as ``{relative path: text}``.

    ``robot``: the robot the bundle was made from; by default the robot of the bundle's
    parameter file (:func:`.c_source.robot_of`).  It gives the battery sense of the gains
    header and, for the arduino and platformio layouts, the IMU chip of ``balbot_imu.h``
    (written next to the sketch with ``balbot_telemetry.h``).

    Raises
    ------
    OptionError
        ``--layout`` or ``--prefix`` not accepted.
    ParameterError
        ``imu.chip: missing`` (arduino, platformio): the sketch's driver needs the chip.
    """
    if layout not in LAYOUTS:
        raise OptionError("--layout", f"expected plain, arduino or platformio, got {layout!r}")
    check_prefix(prefix)
    robot = robot_of(bundle, robot)
    sketch_files = None
    if layout != "plain":
        if robot is None:
            raise ExportError("the parameter file of this export is not known: pass robot="
                              " to layout_files (the IMU driver needs its [imu] chip)")
        sketch_files = {
            file_name(IMU_HEADER, prefix):
                generate_imu_header(chip_config(robot.imu), bundle, prefix),
            file_name(TELEMETRY_HEADER, prefix):
                apply_prefix(render_template(TELEMETRY_HEADER), prefix),
        }
    sources = {file_name(GAINS_HEADER, prefix): export_c.generate_header(bundle, prefix,
                                                                         robot=robot),
               **export_c.generate_controller(bundle, prefix)}
    if sketch_files is None:
        return {**sources, "test_vectors.json": vectors_json}
    if layout == "arduino":
        return {
            "library.properties": _library_properties(bundle, prefix),
            **{f"src/{k}": v for k, v in sources.items()},
            "examples/Balance/Balance.ino": balance_sketch(bundle, prefix),
            **{f"examples/Balance/{k}": v for k, v in sketch_files.items()},
            "extras/test_vectors.json": vectors_json,
        }
    return {
        "platformio.ini": _platformio_ini(prefix),
        **{f"lib/{prefix}_controller/src/{k}": v for k, v in sources.items()},
        "src/main.cpp": balance_sketch(bundle, prefix),
        **{f"src/{k}": v for k, v in sketch_files.items()},
        "test/test_vectors.json": vectors_json,
    }
