"""Issue 15's speed targets (in process, this 2-core machine):

* 1,000 nonlinear 10 s runs of the lab robot with noisy sensors <= 5 s wall
  (``simulate --runs 1000``'s path: the vectorized engine, plus the per-run summaries);
* 10,000 linear implemented-loop checks <= 1 s (batched ZOH, loop matrices, eigenvalues;
  the plants already rebuilt); the gain intervals and the plant rebuild are timed apart;
* ``balbot robust --runs 1000`` end to end (sampling, rebuild, nonlinear tilt scenario,
  linear check), in process.

Medians of 3 timed runs after a warm-up of a small batch.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
REPEAT = 3


def median_s(fn, repeat: int = REPEAT) -> tuple[float, float]:
    """Median wall and CPU (this process) seconds."""
    walls, cpus = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus)


def line(label: str, s: tuple[float, float] | float, target: float | None = None) -> None:
    wall, cpu = s if isinstance(s, tuple) else (s, None)
    verdict = "" if target is None else (f"  target <= {target:g} s wall: "
                                         + ("met" if wall <= target else "MISSED"))
    cpu_text = "" if cpu is None else f" (cpu {cpu:6.3f} s)"
    print(f"{label:<52} {wall:8.3f} s{cpu_text}{verdict}")


def main() -> None:
    from balbot_cli.design.stages import build_design
    from balbot_cli.estimate.stage import build_filter
    from balbot_cli.firmware.config import controller_config
    from balbot_cli.robot.params import load_params
    from balbot_cli.robot.tolerance import sample
    from balbot_cli.sim.montecarlo import monte_carlo
    from balbot_cli.sim.robust import linear_check, plants_from_samples, prepare, run_robust
    from balbot_cli.sim.simulate import SimOptions

    params = load_params()
    dr = build_design(params)
    cfg = controller_config(dr, build_filter(params, ts=dr.design.Ts))
    plant, robot = dr.model.plant, params.robot
    opts = SimOptions()
    monte_carlo(cfg, plant, robot, SimOptions(t_end=0.5), range(50))  # warm-up

    print(f"median of {REPEAT} runs in-process (lab robot); wall and this process's CPU time"
          " (the machine is shared: wall above CPU means other load)")
    line("1000 nonlinear 10 s runs, noisy (simulate --runs)",
         median_s(lambda: monte_carlo(cfg, plant, robot, opts, range(1000))), 5.0)

    setup = prepare(params)
    smp = sample(setup.parameters, 0, range(10_000))
    t0 = time.perf_counter()
    plants = plants_from_samples(robot, smp)
    line("rebuild 10000 perturbed plants (bodies -> plant)", time.perf_counter() - t0)
    scale = smp.column("battery") / robot.battery.voltage
    z = float(robot.imu.position[2])

    def check(margins: bool):
        return linear_check(setup.design, setup.tilt, setup.velocity_window, plants,
                            bus_scale=scale, imu_height=z, margins=margins)
    line("10000 linear implemented-loop checks", median_s(lambda: check(False)), 1.0)
    line("10000 linear checks with gain intervals", median_s(lambda: check(True)))
    line("balbot robust --runs 1000 (tilt), in process",
         median_s(lambda: run_robust(params, runs=1000)))


if __name__ == "__main__":
    main()
