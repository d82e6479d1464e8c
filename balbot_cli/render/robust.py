"""Text, CSV, JSON-ready dicts and the histogram figure of a Monte Carlo robustness run
(:mod:`balbot_cli.sim.robust`).
"""

from __future__ import annotations

import io
import math

import numpy as np

from ..robot.tolerance import (
    DISPLAY,
)
from ..sim.robust import _RUN_FIELDS, PERCENTILES, RobustResult, _num
from .text import table


def robust_to_dict(res: RobustResult) -> dict:
    """JSON-ready result (SI units)."""
    w = res.worst
    return {
        "runs": res.runs, "first": res.first, "seed": res.seed, "source": res.source,
        "tolerance": "file" if res.tolerance_given else "defaults",
        "latency_s": res.latency,
        "nominal": _nominal_dict(res),
        "parameters": [{"name": p.name, "unit": p.unit, "nominal": _num(p.nominal),
                        "spread": p.spread.describe(p.unit)} for p in res.parameters],
        "scenarios": [{
            "name": s.name, "fell": s.fell, "unstable": s.unstable, "settled": s.settled,
            "percentiles": {k: _pct_dict(v) for k, v in s.percentiles.items()},
        } for s in res.scenarios],
        "failed": float(res.failed.mean()),
        "linear": {"unstable": res.linear_unstable,
                   "percentiles": {k: _pct_dict(v) for k, v in res.margin_percentiles.items()}},
        "worst": {"run": int(res.run_index[w]),
                  "parameters": {p.name: _num(float(res.values[w, k]))
                                 for k, p in enumerate(res.parameters)},
                  "rerun": f"balbot robust --seed {res.seed} --first {int(res.run_index[w])}"
                           " --runs 1"},
        "influence": [{"name": n, "correlation": _num(c)} for n, c in res.influence],
    }


def robust_to_csv(res: RobustResult) -> str:
    """One row per run: run index, sampled parameters (SI), per scenario its results,
    then the linear check."""
    cols = ["run", *(f"{p.name} [{p.unit}]" for p in res.parameters)]
    for s in res.scenarios:
        cols += [f"{s.name}.{k}" for k in _RUN_FIELDS]
    cols += ["linear.spectral_radius", "linear.stable", "linear.gain_min", "linear.gain_max"]

    def cell(v) -> str:
        if isinstance(v, (bool, np.bool_)):
            return "1" if v else "0"
        f = float(v)
        return "" if not math.isfinite(f) else repr(f + 0.0)
    lines = [",".join(f'"{c}"' if "," in c else c for c in cols)]
    lin = res.linear
    for j in range(res.runs):
        row = [str(int(res.run_index[j])), *(cell(v) for v in res.values[j])]
        for s in res.scenarios:
            row += [cell(s.per_run[k][j]) for k in _RUN_FIELDS]
        row += [cell(lin.spectral_radius[j]), cell(lin.stable[j]), cell(lin.gain_min[j]),
                cell(lin.gain_max[j])]
        lines.append(",".join(row))
    return "\n".join(lines) + "\n"


def render_robust(res: RobustResult) -> str:
    """Readable answer: fractions, percentiles per scenario, linear check, worst run."""
    src = "[tolerance] of the file" if res.tolerance_given else "lab-grade default spreads"
    head = (f"{res.runs} sampled robots (runs {res.first}..{res.first + res.runs - 1},"
            f" seed {res.seed}) from {res.source}, {src}; nominal controller as flashed")
    rows = []
    for s in res.scenarios:
        rows.append([s.name, f"{s.fell * 100:.3g} %", f"{s.unstable * 100:.3g} %",
                     f"{s.settled * 100:.3g} %"])
    t1 = table(["scenario", "fell", "unstable", "settled"], rows, align="lrrr")
    prow = []
    for s in res.scenarios:
        for k, (scale, unit) in _SHOW.items():
            p = s.percentiles[k]
            cells = ["-"] * 3 if p is None else [f"{v * scale:.4g}" for v in p]
            prow.append([s.name, k.replace("_", " "), *cells, unit])
    t2 = table(["scenario", "metric", "p5", "p50", "p95", "unit"], prow, align="llrrrl")
    mp = res.margin_percentiles
    lrows = [["implemented loop unstable", f"{res.linear_unstable * 100:.3g} %", "", "", ""]]
    for k, label in (("spectral_radius", "largest |z|"), ("gain_min", "gain margin low"),
                     ("gain_max", "gain margin high")):
        p = mp[k]
        lrows.append([label, "", *(["-"] * 3 if p is None else [f"{v:.4g}" for v in p])])
    t3 = table(["linear check (nominal controller)", "fraction", "p5", "p50", "p95"], lrows,
               align="lrrrr")
    w = res.worst
    wrows = [[p.name, _fmt_si(float(res.values[w, k]), p.unit), _fmt_si(p.nominal, p.unit),
              p.spread.describe(p.unit)] for k, p in enumerate(res.parameters)]
    t4 = table(["parameter", "worst run", "nominal", "spread"], wrows, align="lrrl")
    label, infl = influence_line(res)
    wi = int(res.run_index[w])
    return "\n".join([
        head, *_nominal_lines(res), "", t1, "", t2, "", t3, "",
        f"worst run: {wi} (re-run: balbot robust --seed {res.seed} --first {wi} --runs 1)",
        t4, "", f"{label}: {infl}",
        "unstable: fell, limit cycle or sustained saturation (README, \"Simulation verdicts\");"
        " percentiles over the runs that stayed up (settling time: over the settled runs)",
    ]) + "\n"


def robust_svg(res: RobustResult) -> bytes:
    """Histograms of the metrics and the pass/fail scatter over the two most influential
    parameters (SVG, reproducible)."""
    import matplotlib

    from .. import __version__

    rc = {"svg.hashsalt": "balbot", "svg.fonttype": "path", "font.size": 9.0,
          "axes.grid": True, "grid.alpha": 0.35}
    with matplotlib.rc_context(rc):
        from matplotlib.figure import Figure

        fig = Figure(figsize=(11.0, 7.5), layout="constrained")
        axs = fig.subplots(2, 3)
        s0 = res.scenarios[0]
        up = ~s0.per_run["fell"]
        second = (("overshoot", 1.0, "overshoot [%]", up)
                  if np.isfinite(s0.per_run["overshoot"][up]).any()
                  else ("max_tilt", 180 / math.pi, "max |tilt| [deg]", up))
        hist = [("settling_time", 1.0, "settling time [s]", s0.per_run["settled"]), second,
                ("peak_voltage", 1.0, "peak voltage [V]", up)]
        for ax, (k, scale, label, mask) in zip(axs[0], hist, strict=True):
            v = s0.per_run[k][mask] * scale
            v = v[np.isfinite(v)]
            if v.size:
                ax.hist(v, bins=40, color="C0")
            ax.set_xlabel(label)
            ax.set_ylabel("runs")
            ax.set_title(f"{s0.name}: {label.split(' [')[0]}")
        ax = axs[1, 0]
        rho = res.linear.spectral_radius[np.isfinite(res.linear.spectral_radius)]
        ax.hist(rho, bins=40, color="C2")
        ax.axvline(1.0, color="C3", linestyle="--", label="stability limit")
        ax.set_xlabel("implemented loop: largest |z| [-]")
        ax.set_ylabel("runs")
        ax.set_title("linear check")
        ax.legend()
        ax = axs[1, 1]
        gm = res.linear.gain_min[np.isfinite(res.linear.gain_min)]
        if gm.size:
            ax.hist(gm, bins=40, color="C4")
        ax.axvline(1.0, color="C3", linestyle="--")
        ax.set_xlabel("lower gain margin [-] (stable above it)")
        ax.set_ylabel("runs")
        ax.set_title("linear check: gain margin")
        ax = axs[1, 2]
        names = [p.name for p in res.parameters]
        (n1, _), (n2, _) = res.influence[0], res.influence[1]
        p1, p2 = res.parameters[names.index(n1)], res.parameters[names.index(n2)]
        x = res.values[:, names.index(n1)]
        y = res.values[:, names.index(n2)]
        (fx, u1), (fy, u2) = DISPLAY.get(p1.unit, (1.0, p1.unit)), DISPLAY.get(p2.unit,
                                                                              (1.0, p2.unit))
        ok = ~res.failed
        ax.scatter(x[ok] * fx, y[ok] * fy, s=6, color="C0", label=f"pass ({ok.sum()})")
        ax.scatter(x[~ok] * fx, y[~ok] * fy, s=10, color="C3", marker="x",
                   label=f"fail ({(~ok).sum()})")
        ax.set_xlabel(f"{n1} [{u1}]")
        ax.set_ylabel(f"{n2} [{u2}]")
        ax.set_title("pass/fail vs the top-2 parameters")
        ax.legend()
        fig.suptitle(f"balbot robust: {res.runs} sampled robots, seed {res.seed}; fail ="
                     f" unstable in any of {', '.join(s.name for s in res.scenarios)}"
                     f" ({res.failed.mean() * 100:.3g} %)")
        ranked = _ranked_by(res)
        import textwrap

        fig.supxlabel(textwrap.fill(
            "Top row: the first scenario over the runs that stayed up (settling time: over"
            " the settled runs). Bottom: the implemented loop (estimator + integrator,"
            " nominal controller) on each sampled plant, unstable when its largest |z| >= 1;"
            f" parameters ranked by {ranked}.", 150), fontsize=8.5)
        buf = io.BytesIO()
        fig.savefig(buf, format="svg", metadata={"Date": None,
                                                 "Creator": f"balbot {__version__}"})
    return buf.getvalue()


def _ranked_by(res: RobustResult) -> str:
    """What :func:`balbot_cli.sim.robust.combine` ranked the parameters by: failure when some
    runs failed and some passed, else (nothing to correlate with) the linear check's
    largest |z|, a continuous outcome every run has."""
    failed = int(np.count_nonzero(res.failed))
    if 0 < failed < res.runs:
        return "|correlation| with failure"
    why = "no run failed" if failed == 0 else "every run failed"
    return f"|correlation| with the linear check's largest |z| ({why})"


def influence_line(res: RobustResult) -> tuple[str, str]:
    """``(label, value)`` of the influence line: the top three parameters and what their
    |correlation| is with; when no run (or every run) failed, it says so: there is no failure
    to correlate with, and the ranking is by the linear check's largest |z|."""
    top = ", ".join(f"{n} ({c:.2f})" for n, c in res.influence[:3])
    failed = int(np.count_nonzero(res.failed))
    if 0 < failed < res.runs:
        return "most influential (|correlation| with failure)", top
    why = "no run failed" if failed == 0 else "every run failed"
    return (f"{why}: no parameter to correlate with failure; most influential"
            " (|correlation| with the linear check's largest |z|)", top)


def _pct_dict(p) -> dict | None:
    return None if p is None else {f"p{q}": _num(v) for q, v in zip(PERCENTILES, p, strict=True)}


def _nominal_dict(res: RobustResult) -> dict | None:
    """The nominal design's verdict: level, failed floors (as ``design --json``'s)."""
    v = res.nominal
    if v is None:
        return None
    failed = []
    if v.readiness is not None:
        from .verdict import readiness_to_dict

        failed = readiness_to_dict(v.readiness)["failed"]
    return {"level": v.level, "stable": v.stable, "spectral_radius": _num(v.spectral_radius),
            "failed": failed}


def _nominal_lines(res: RobustResult) -> list[str]:
    """Two lines of text: the latency, and the nominal design's verdict."""
    lines = [f"latency {res.latency * 1e3:.4g} ms (linear check and nonlinear runs)"]
    v = res.nominal
    if v is not None:
        if v.readiness is not None:
            summary = v.readiness.summary()
        elif v.stable:
            summary = "stable as implemented"
        else:
            summary = "UNSTABLE as implemented"
        lines.append(f"nominal design: {summary}")
    return lines


_SHOW = {"settling_time": (1.0, "s"), "overshoot": (1.0, "%"), "peak_voltage": (1.0, "V"),
         "max_tilt": (180.0 / math.pi, "deg")}


def _fmt_si(v: float, unit: str) -> str:
    scale = DISPLAY.get(unit, (1.0, unit))
    return f"{v * scale[0]:.5g} {scale[1]}"
