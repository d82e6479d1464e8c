"""Issue 27's speed and size targets for `balbot tune` (`make bench`, not timed tests).

1. `balbot tune -o tune.html` (the default grid, 1,080 designs) end to end: <= 5 s.  Fresh
   processes, medians of 3, wall clock and CPU time (user + sys: on a shared machine the wall
   clock mostly measures the other processes); `balbot design --json` alternates with it as
   a reference of the machine's speed at that moment.  The parameter file's cache entry is
   made first (as after any earlier command on the file).
2. The page's size: < 10 MB.
3. The page's response to a slider in headless Chromium (Playwright, the system's chromium):
   < 100 ms.  Each control is moved ``--moves`` times (one grid step, wrapping), as a drag
   sets it: the model's value is set in the page.  Two times are taken inside the page with
   ``performance.now()`` from just before the value is set:
   - ``callback``: until the assignment returns: BokehJS's change signal has run the page's
     update synchronously (the design's index, every source's data replaced, the readout,
     verdict and command rebuilt in the DOM) and BokehJS has handled the sources' changes
     (it schedules the repaint of the plots);
   - ``frame``: until the callback of the second ``requestAnimationFrame`` requested after
     the assignment: the frame in which BokehJS repaints the canvases has been run, so the
     new curves are on screen (this includes waiting for the frame clock, up to a frame
     period).
   Median and 95th percentile per control and over all moves; the first move of each
   control is included.  Also the time from navigation start until the page is drawn.

Run: ``python bench/bench_tune.py [--moves N] [--repeat N]``; without chromium or
playwright part 3 is skipped with one line.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))
from run import BALBOT  # noqa: E402

MOVE = """async ([name, moves]) => {
  const T = window.balbotTune;
  const m = Object.values(T.controls).find(c => c.name === name);
  const choice = 'active' in m && m.labels;
  const frame = () => new Promise(r => requestAnimationFrame(() => r(performance.now())));
  const out = [];
  for (let k = 0; k < moves; k++) {
    await frame(); await frame();  // start from a quiet page
    const t0 = performance.now();
    if (choice) { m.active = (m.active + 1) % m.labels.length; }
    else { m.value = m.value >= m.end ? m.start : m.value + 1; }
    const t1 = performance.now();
    await frame();
    const t2 = await frame();
    out.push([t1 - t0, t2 - t0]);
  }
  return out;
}"""


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _one(cmd: list[str]) -> tuple[float, float]:
    t0, c0 = time.perf_counter(), _children_cpu()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   cwd=ROOT)
    return time.perf_counter() - t0, _children_cpu() - c0


def build_times(page: Path, repeat: int) -> None:
    tune = [*BALBOT, "tune", "-o", str(page)]
    design = [*BALBOT, "design", "--json"]
    _one(tune)  # the parameter file's cache entry
    a, b = [], []
    for _ in range(repeat):
        a.append(_one(tune))
        b.append(_one(design))
    for label, runs in (("balbot tune -o tune.html (1,080 designs)", a),
                        ("balbot design --json (reference)", b)):
        wall, cpu = (statistics.median(x) for x in zip(*runs, strict=True))
        print(f"{label:<48} {wall:8.2f} s wall {cpu:8.2f} s cpu")


def _pct(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, max(0, int(round(q * (len(v) - 1)))))]


def browser_times(page: Path, moves: int) -> None:
    chromium = shutil.which("chromium")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        print("slider response: skipped (playwright not installed)")
        return
    if chromium is None:
        print("slider response: skipped (no chromium: apt-get install chromium)")
        return
    args = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
            "--disable-background-networking", "--disable-component-update"]
    with tempfile.TemporaryDirectory() as profile, sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            profile, executable_path=chromium, args=args, headless=True,
            viewport={"width": 1000, "height": 1500})
        tab = ctx.new_page()
        tab.goto(page.as_uri())
        tab.wait_for_function("() => window.balbotTune && window.balbotTune.ready",
                              timeout=300_000)
        loaded = tab.evaluate("() => performance.now()")
        print(f"{'page drawn after navigation start':<48} {loaded / 1e3:8.2f} s")
        names = tab.evaluate("() => Object.values(window.balbotTune.controls).map(m => m.name)")
        every: list[tuple[float, float]] = []
        print(f"slider response over {moves} moves each [ms]:"
              f" callback median / p95, frame median / p95")
        for name in names:
            runs = tab.evaluate(MOVE, [name, moves])
            every += runs
            cb, fr = [r[0] for r in runs], [r[1] for r in runs]
            print(f"  {name:<46} {statistics.median(cb):6.1f} / {_pct(cb, 0.95):6.1f}"
                  f"   {statistics.median(fr):6.1f} / {_pct(fr, 0.95):6.1f}")
        cb, fr = [r[0] for r in every], [r[1] for r in every]
        print(f"  {'all controls':<46} {statistics.median(cb):6.1f} / {_pct(cb, 0.95):6.1f}"
              f"   {statistics.median(fr):6.1f} / {_pct(fr, 0.95):6.1f}")
        ctx.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--moves", type=int, default=20, help="moves per control (default 20)")
    ap.add_argument("--repeat", type=int, default=3, help="builds timed (default 3)")
    opts = ap.parse_args()
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    with tempfile.TemporaryDirectory() as tmp:
        page = Path(tmp) / "tune.html"
        build_times(page, opts.repeat)
        print(f"{'page size (default grid)':<48} {page.stat().st_size / 1e6:8.2f} MB")
        browser_times(page, opts.moves)


if __name__ == "__main__":
    main()
