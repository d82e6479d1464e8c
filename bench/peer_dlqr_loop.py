"""The python-control peer of `balbot sweep`: `dlqr` in a loop over the same weight sets.

    python bench/peer_dlqr_loop.py WEIGHTS.json

WEIGHTS.json holds ``A``, ``B``, ``Ts`` and ``weights``: a list of ``[qi, q_gamma,
q_theta, q_gamma_dot, q_theta_dot, r]``.  What the loop does per set is the least a
python-control user would write for a sweep: the integral-augmented dlqr, its closed-loop
poles and the stability margins of the state-feedback loop (no estimator, no step metrics).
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
out = []
for *q, r in data["weights"]:
    K, S, E = control.dlqr(Phi_e, Gam_e, np.diag(q), np.array([[r]]))
    loop = control.ss(Phi_e, Gam_e, K, 0, Ts)
    gm, pm, _, _ = control.margin(loop)
    out.append((float(np.max(np.abs(E))), float(pm)))
print(len(out), min(o[1] for o in out))
