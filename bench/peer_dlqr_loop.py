"""The python-control peer of `balbot sweep`: `dlqr` in a loop over the same weight sets.

    python bench/peer_dlqr_loop.py WEIGHTS.json [--margins]

WEIGHTS.json holds ``A``, ``B``, ``Ts`` and ``weights``: a list of ``[qi, q_gamma,
q_theta, q_gamma_dot, q_theta_dot, r]``.  Per set: the integral-augmented ``dlqr`` (gain and
closed-loop poles), the issue's peer; with ``--margins`` also ``control.margin`` of the
state-feedback loop (still no estimator and no step metrics, which the sweep also computes).
"""

import json
import sys

import control
import numpy as np

data = json.loads(open(sys.argv[1]).read())
A, B, Ts = np.array(data["A"]), np.array(data["B"]), data["Ts"]
sys_d = control.c2d(control.ss(A, B, np.eye(4), np.zeros((4, 1))), Ts, method="zoh")
Phi, Gam = sys_d.A, sys_d.B
Phi_e = np.block([[np.ones((1, 1)), np.array([[1.0, 0, 0, 0]])], [np.zeros((4, 1)), Phi]])
Gam_e = np.vstack([np.zeros((1, 1)), Gam])
with_margins = "--margins" in sys.argv[2:]
out = []
for *q, r in data["weights"]:
    K, S, E = control.dlqr(Phi_e, Gam_e, np.diag(q), np.array([[r]]))
    pm = float("nan")
    if with_margins:
        gm, pm, _, _ = control.margin(control.ss(Phi_e, Gam_e, K, 0, Ts))
    out.append((float(np.max(np.abs(E))), float(pm)))
print(len(out), max(o[0] for o in out))
