"""Issue 3's speed target: `balbot design --json` end to end (parse, validate, model, ZOH,
DLQR, margins, JSON) against a hand-written python-control script that only discretizes
and calls `dlqr` on hard-coded matrices.  Both run as fresh processes; medians of 7.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run import BALBOT, compare  # noqa: E402

SCRIPT = """\
import numpy as np
import control
A = np.array({A})
B = np.array({B})
sys_d = control.c2d(control.ss(A, B, np.eye(4), np.zeros((4, 1))), {Ts}, method="zoh")
Phi, Gam = sys_d.A, sys_d.B
Phi_e = np.block([[np.ones((1, 1)), np.array([[1.0, 0, 0, 0]])], [np.zeros((4, 1)), Phi]])
Gam_e = np.vstack([np.zeros((1, 1)), Gam])
K, S, E = control.dlqr(Phi_e, Gam_e, np.diag({Qe}), np.array([[{R}]]))
print(K)
"""


def main() -> None:
    model = json.loads(subprocess.run([*BALBOT, "model", "--json"], check=True,
                                      capture_output=True, text=True).stdout)["model"]
    design = json.loads(subprocess.run([*BALBOT, "design", "--json"], check=True,
                                       capture_output=True, text=True).stdout)
    w = design["weights"]
    script = SCRIPT.format(A=repr(model["A"]), B=repr(model["B"]), Ts=design["Ts"],
                           Qe=repr([w["qi"], *w["q"]]), R=w["r"])
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as fh:
        fh.write(script)
    try:
        compare("balbot design --json (end to end)", [*BALBOT, "design", "--json"],
                [sys.executable, fh.name], "python-control c2d + dlqr script")
        print(f"{'target (issue 13)':<48}    <= 0.40")
    finally:
        Path(fh.name).unlink()


if __name__ == "__main__":
    main()
