"""Issue 6's speed target: 10 s of the lab robot with noise "well under a second".

In-process medians (after a warm-up run) of one 10 s run, of a batch of 20 seeds
(both batch paths: the scalar RK4 per run and the numpy-vectorized RK4), and the
end-to-end ``balbot simulate --json`` as a fresh process when the console script
next to the interpreter exists and has the command.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
REPEAT = 5


def median_ms(fn, repeat: int = REPEAT) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def line(label: str, ms: float) -> None:
    print(f"{label:<48} {ms:8.1f} ms")


def main() -> None:
    from balbot_cli.design.stages import build_design
    from balbot_cli.estimate.stage import build_filter
    from balbot_cli.firmware.config import controller_config
    from balbot_cli.robot.params import load_params
    from balbot_cli.sim.simulate import SimOptions, simulate, simulate_batch

    params = load_params()
    dr = build_design(params)
    cfg = controller_config(dr, build_filter(params, ts=dr.design.Ts))
    plant, robot, opts = dr.model.plant, params.robot, SimOptions()
    seeds = range(20)

    print(f"median of {REPEAT} runs in-process after a warm-up (lab robot, 10 s, noisy)")
    line("simulate 10 s (in-process)", median_ms(lambda: simulate(cfg, plant, robot, opts)))
    line("simulate 10 s, ideal sensors (in-process)",
         median_ms(lambda: simulate(cfg, plant, robot, SimOptions(ideal_sensors=True))))
    line("batch of 20 seeds, scalar RK4 per run",
         median_ms(lambda: simulate_batch(cfg, plant, robot, opts, seeds, vectorize=False), 3))
    line("batch of 20 seeds, vectorized RK4",
         median_ms(lambda: simulate_batch(cfg, plant, robot, opts, seeds, vectorize=True), 3))

    balbot = Path(sys.executable).with_name("balbot")
    cmd = [str(balbot), "simulate", "--json"]
    if not balbot.exists():
        print(f"{'balbot simulate --json (end to end)':<48} skipped: no {balbot}")
        return
    probe = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if probe.returncode != 0:
        print(f"{'balbot simulate --json (end to end)':<48} skipped: exit {probe.returncode}"
              f" ({probe.stderr.strip().splitlines()[-1] if probe.stderr.strip() else ''})")
        return
    times = []
    for _ in range(REPEAT):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
        times.append(time.perf_counter() - t0)
    line("balbot simulate --json (end to end, fresh process)", statistics.median(times) * 1e3)


if __name__ == "__main__":
    main()
