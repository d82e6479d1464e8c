"""What the fast paths import: `design` stays free of scipy.optimize and scipy.linalg
(their imports cost 0.2-0.5 s per command, more than the design itself)."""

from __future__ import annotations

import subprocess
import sys

import pytest

CODE = """
import contextlib, io, sys
from balbot_cli.cli.app import main
with contextlib.redirect_stdout(io.StringIO()):
    code = main({args!r})
heavy = [m for m in ("scipy.optimize", "scipy.linalg", "matplotlib", "control", "mujoco",
                    "distributed", "dask")
         if m in sys.modules]
print(code, ",".join(heavy))
"""


@pytest.mark.parametrize("args", [["design", "--json"], ["design"], ["model", "--json"]])
def test_design_path_imports_no_heavy_library(args):
    done = subprocess.run([sys.executable, "-c", CODE.format(args=args)], capture_output=True,
                          text=True, check=True)
    code, heavy = done.stdout.strip().split(" ", 1) if " " in done.stdout.strip() else (
        done.stdout.strip(), "")
    assert code == "0" and heavy == "", done.stdout + done.stderr
