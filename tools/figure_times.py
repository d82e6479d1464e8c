"""Per-figure time of the report's SVG figures (a profiling tool: not in the test suite,
not in `make bench`).

Builds the lab robot's report once, then renders each of its figures ``--repeat`` times
in :func:`balbot_cli.render.figures.render`'s style and prints, per figure, the median
time to build the Figure (``make``) and to write its SVG (``savefig``), and the size of
the SVG.  ``--profile NAME`` prints a cProfile of that figure's savefig instead.

    .venv/bin/python tools/figure_times.py [--repeat 3] [--profile fig_poles.svg]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--profile", default=None)
    ap.add_argument("--sort", default="cumulative")
    args = ap.parse_args()

    import matplotlib
    import matplotlib.style

    from balbot_cli.render import figures as fg
    from balbot_cli.render.report import FIGURES, build_report, figure_makers

    t0 = time.perf_counter()
    report = build_report(None)
    print(f"build_report: {time.perf_counter() - t0:.2f} s")
    makers = figure_makers(report)
    with matplotlib.style.context("default"), matplotlib.rc_context(fg.RC):
        if args.profile:
            fg.svg(makers[args.profile]())  # warm the caches, as in a report
            fig = makers[args.profile]()
            prof = cProfile.Profile()
            prof.enable()
            fg.svg(fig)
            prof.disable()
            pstats.Stats(prof).sort_stats(args.sort).print_stats(45)
            return
        fg.svg(makers[FIGURES[0]]())  # warm-up: font cache, first-use imports
        tot_m = tot_s = 0.0
        print(f"{'figure':<22} {'make [ms]':>10} {'savefig [ms]':>13} {'SVG [kB]':>9}")
        for name in FIGURES:
            tm, ts = [], []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                fig = makers[name]()
                t1 = time.perf_counter()
                data = fg.svg(fig)
                t2 = time.perf_counter()
                tm.append(t1 - t0)
                ts.append(t2 - t1)
            m, s = statistics.median(tm), statistics.median(ts)
            tot_m += m
            tot_s += s
            print(f"{name:<22} {m * 1e3:10.1f} {s * 1e3:13.1f} {len(data) / 1e3:9.1f}")
        print(f"{'total':<22} {tot_m * 1e3:10.1f} {tot_s * 1e3:13.1f}")


if __name__ == "__main__":
    main()
