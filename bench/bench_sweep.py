"""Issue 13's speed targets (`make bench`, not timed tests).

1. 10,000 designs with K, poles and ideal margins in process: <= 1 s.
2. 10,000 designs with implemented margins, the reference scenarios and the ready-to-flash
   verdict (`run_sweep`, with the file's latency) in process: <= 10 s; also shown with 23.4 ms
   of latency (two whole samples and a fraction at 10 ms: two more states per loop).
3. `balbot sweep` of 1,000 designs end to end <= 0.2 x the python-control peer script
   (bench/peer_dlqr_loop.py: `dlqr` in a loop over the same 1,000 weight sets; also shown
   with `control.margin` per design, closer to what the sweep computes).
   Fresh processes, alternating, medians of 3; the parameter file's cache entry is made
   first (as after any earlier command on the file), and the same sweep with the cache off
   (a file's very first command) is shown beside it.
(`balbot design --json` against the python-control design script, <= 0.40 x, is
bench/bench_design.py.)
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the balbot CLI does
os.environ.setdefault("OMP_NUM_THREADS", "1")
from run import BALBOT  # noqa: E402

R_GRID = "50:5000:100:log"     # 100 x 10 = 1,000 designs for the end-to-end comparison
QT_GRID = "3000:30000:10:log"


# Wall clock is what the targets are stated in; CPU time (user + sys) is printed next
# to it because on a shared machine the wall clock mostly measures the other processes.
def timed(fn, repeat: int = 3) -> tuple[float, float]:
    fn()  # warm-up
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_s(cmd: list[str], repeat: int = 3) -> tuple[float, float]:
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), _children_cpu()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                       cwd=ROOT)
        wall.append(time.perf_counter() - t0)
        cpu.append(_children_cpu() - c0)
    return statistics.median(wall), statistics.median(cpu)


def line(label: str, t: tuple[float, float], target: float | None = None) -> None:
    met = "" if target is None else (f"target <= {target * 1e3:.0f} ms:"
                                     f" {'met' if t[0] <= target else 'NOT met'} (wall),"
                                     f" {'met' if t[1] <= target else 'NOT met'} (cpu)")
    print(f"{label:<56} {t[0] * 1e3:8.1f} ms wall {t[1] * 1e3:8.1f} ms cpu  {met}")


def main() -> None:
    import numpy as np

    from balbot_cli.design import batch as lb
    from balbot_cli.design.discretize import zoh
    from balbot_cli.design.lqr import augment
    from balbot_cli.design.sweep import Sweep, _defaults, parse_grid, run_sweep
    from balbot_cli.robot.model import build_model
    from balbot_cli.robot.params import load_params

    params = load_params()
    model = build_model(params)
    d = zoh(model.linear.A, model.linear.B, params.robot.design.ts)
    phi_e, gamma_e = augment(d.Phi, d.Gamma, np.array([[1.0, 0, 0, 0]]))
    rng = np.random.default_rng(0)
    n = 10_000
    q = np.zeros((n, 5, 5))
    q[:, range(5), range(5)] = np.column_stack([
        10 ** rng.uniform(-2, 0, n), 10 ** rng.uniform(0.5, 2, n), 10 ** rng.uniform(3, 4.5, n),
        np.zeros(n), np.zeros(n)])
    r = (10 ** rng.uniform(1.7, 3.7, n))[:, None, None]
    ol = np.linalg.eigvals(phi_e)

    def ideal():
        sol = lb.dlqr(phi_e, gamma_e, q, r)
        lb.margins(sol.poles, ol, d.Ts)

    print("in process, median of 3 after a warm-up (lab robot)")
    line("10,000 designs: K, poles, ideal margins", timed(ideal), 1.0)
    grid = Sweep({"r": parse_grid("--r", "50:5000:100:log"),
                  "fc": parse_grid("--fc", "0.1:1:10:log"),
                  "q_theta": parse_grid("--q-theta", "3000:30000:10:log")})
    line("10,000 designs: + implemented margins, scenarios, verdict",
         timed(lambda: run_sweep(params, grid), repeat=1), 10.0)
    line("  the same with --latency 23.4 ms",
         timed(lambda: run_sweep(params, grid, latency=0.0234), repeat=1), 10.0)

    dflt = _defaults(params)
    weights = [[dflt["qi"], dflt["q_gamma"], qt, dflt["q_gamma_dot"], dflt["q_theta_dot"], rr]
               for rr in parse_grid("--r", R_GRID) for qt in parse_grid("--q-theta", QT_GRID)]
    with tempfile.TemporaryDirectory() as tmp:
        wfile = Path(tmp) / "weights.json"
        wfile.write_text(json.dumps({"A": model.linear.A.tolist(), "B": model.linear.B.tolist(),
                                     "Ts": d.Ts, "weights": weights}))
        ours_cmd = [*BALBOT, "sweep", "--r", R_GRID, "--q-theta", QT_GRID, "-o",
                    str(Path(tmp) / "s.csv")]
        peer_cmd = [sys.executable, str(ROOT / "bench" / "peer_dlqr_loop.py"), str(wfile)]
        subprocess.run(ours_cmd, check=True, capture_output=True, cwd=ROOT)  # fills the cache
        runs = [(run_s(ours_cmd, 1), run_s(peer_cmd, 1), run_s([*peer_cmd, "--margins"], 1),
                 run_s(["env", "BALBOT_NO_CACHE=1", *ours_cmd], 1))
                for _ in range(3)]  # side by side
    ours, peer, peer_m, cold = (tuple(statistics.median(r[j][i] for r in runs) for i in (0, 1))
                                for j in range(4))
    print("\nfresh processes, alternating, median of 3")
    line(f"balbot sweep, {len(weights)} designs (end to end, CSV)", ours)
    line("  the same, parameter cache off (a file's first sweep)", cold)
    line(f"python-control dlqr loop, {len(weights)} weight sets (the issue's peer)", peer)
    line(f"python-control dlqr + margin loop, {len(weights)} weight sets", peer_m)
    for i, kind in ((0, "wall"), (1, "cpu")):
        ratio = ours[i] / peer[i]
        print(f"{'ratio (balbot sweep / dlqr loop), ' + kind:<56} {ratio:8.3f}"
              f"   target <= 0.2: {'met' if ratio <= 0.2 else 'NOT met'}")
        print(f"{'ratio (balbot sweep / dlqr + margin loop), ' + kind:<56}"
              f" {ours[i] / peer_m[i]:8.3f}")
        print(f"{'ratio (cache off / dlqr loop), ' + kind:<56} {cold[i] / peer[i]:8.3f}")


if __name__ == "__main__":
    main()
