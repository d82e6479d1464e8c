"""`make bench`: wall-clock medians of balbot's commands (not part of the test suite).

Each case runs as a fresh process, as a user would run it, several times; the
median is reported.  Comparisons print both medians and their ratio.
"""

from __future__ import annotations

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


def compare(label: str, ours: list[str], theirs: list[str], theirs_label: str) -> None:
    a = median_seconds(ours)
    b = median_seconds(theirs)
    print(f"{label:<48} {a * 1e3:8.1f} ms")
    print(f"{theirs_label:<48} {b * 1e3:8.1f} ms")
    print(f"{'ratio (balbot / reference)':<48} {a / b:8.3f}")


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
