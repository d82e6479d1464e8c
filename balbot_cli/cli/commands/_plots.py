"""Writing a folder of figures for an option such as ``--plot-dir`` (errors name it).

The output policy of :mod:`balbot_cli.fileio` (all or nothing, never over an input),
with the option's own name in the messages.
"""

from __future__ import annotations

from pathlib import Path

import typer

from ... import fileio


def check_plot_dir(folder: Path, option: str, inputs=None) -> None:
    """Refuse a folder the policy forbids, before any work is done."""
    fileio.check_output_dir(folder, option=option, inputs=inputs)


def write_plot_dir(folder: Path, files: dict[str, bytes], option: str, inputs=None) -> None:
    """Replace ``folder`` by one holding ``files`` (all or nothing), one line per file."""
    existing = {name for name in files if (Path(folder) / name).is_file()}
    fileio.write_dir(folder, files, option=option, inputs=inputs)
    for name in files:
        typer.echo(f"{'overwrote' if name in existing else 'wrote'} {Path(folder) / name}",
                   err=True)
