"""`make bench`: wall-clock medians of balbot's commands (not part of the test suite).

Each case runs as a fresh process, as a user would run it, several times; the
median is reported.  Comparisons print both medians and their ratio.
"""

from __future__ import annotations

import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BALBOT = [str(Path(sys.executable).with_name("balbot"))]
REPEAT = 7


def median_seconds(cmd: list[str], repeat: int = REPEAT) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def case(label: str, cmd: list[str]) -> float:
    t = median_seconds(cmd)
    print(f"{label:<48} {t * 1e3:8.1f} ms")
    return t


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _one(cmd: list[str]) -> tuple[float, float]:
    t0, c0 = time.perf_counter(), _children_cpu()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
    return time.perf_counter() - t0, _children_cpu() - c0


def compare(label: str, ours: list[str], theirs: list[str], theirs_label: str) -> None:
    """Side by side: the two commands alternate (load on a shared machine hits both alike);
    medians of wall clock and of CPU time (user + sys)."""
    a, b = [], []
    for _ in range(REPEAT):
        a.append(_one(ours))
        b.append(_one(theirs))
    aw, ac = (statistics.median(x) for x in zip(*a, strict=True))
    bw, bc = (statistics.median(x) for x in zip(*b, strict=True))
    print(f"{label:<48} {aw * 1e3:8.1f} ms wall {ac * 1e3:8.1f} ms cpu")
    print(f"{theirs_label:<48} {bw * 1e3:8.1f} ms wall {bc * 1e3:8.1f} ms cpu")
    print(f"{'ratio (balbot / reference)':<48} {aw / bw:8.3f} wall {ac / bc:8.3f} cpu")


CASES = {
    "balbot --help": [*BALBOT, "--help"],
    "balbot --version": [*BALBOT, "--version"],
    "balbot model --json": [*BALBOT, "model", "--json"],
}


def main() -> None:
    print(f"median of {REPEAT} runs, fresh process each\n")
    for label, cmd in CASES.items():
        case(label, cmd)
    for extra in sorted((ROOT / "bench").glob("bench_*.py")):
        print()
        subprocess.run([sys.executable, str(extra)], check=True, cwd=ROOT)


if __name__ == "__main__":
    main()
