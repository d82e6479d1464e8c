"""Text, CSV, JSON-ready dicts and the Pareto figure of a weight sweep
(:mod:`balbot_cli.design.sweep`).
"""

from __future__ import annotations

import csv
import io
import math

import numpy as np

from ..design.sweep import (
    _INT_COLUMNS,
    _LEVELS,
    _TEXT_COLUMNS,
    COLUMNS,
    FLOORS,
    HORIZON_S,
    STEP_M,
    TILT_DEG,
    SweepResult,
    _floor_values,
    _fmt,
    _num,
)


def sweep_to_dict(result: SweepResult) -> dict:
    """One JSON object: ``grid``, ``defaults``, ``designs`` (list of dicts, SI units;
    ``null`` for NaN/inf; ``verdict`` a level, ``failed`` a list of :data:`FLOORS`),
    ``pareto`` (indices), ``baseline`` (the parameter file's design), ``units``, ``robot``,
    ``params_sha256``, the ``latency_s``, ``requirements`` (SI), ``battery_low_V`` and
    ``battery_limit_V`` of the verdict and the ``step`` (scenario sizes)."""
    from ..design.scenarios import DISTURBANCE, DISTURBANCE_AT

    names = [n for n, _ in COLUMNS]
    cols = result.columns
    designs = []
    for i in range(result.size):
        row = _row_dict(lambda n, i=i: cols[n][i], names)
        row["index"] = i
        row["order"] = int(cols["order"][i])
        row["stable_implemented"] = bool(cols["stable_implemented"][i])
        row["pareto"] = bool(cols["pareto"][i])
        designs.append(row)
    base = _row_dict(lambda n: result.baseline[n], [n for n in names
                                                     if n not in ("index", "pareto")])
    base["order"] = int(result.baseline["order"])
    base["stable_implemented"] = bool(result.baseline["stable_implemented"])
    return {"kind": "balbot-sweep", "robot": result.robot, "params_sha256": result.params_sha256,
            "grid": {k: list(v) for k, v in result.grids.items()}, "defaults": result.defaults,
            "units": dict(COLUMNS),
            "step": {"position_m": STEP_M, "tilt_deg": TILT_DEG, "horizon_s": HORIZON_S,
                     "ramp_speed_m_s": _num(result.setpoint_speed),
                     "disturbance_V": DISTURBANCE, "disturbance_at_s": DISTURBANCE_AT},
            "latency_s": result.latency, "requirements": dict(result.requirements),
            "battery_low_V": result.battery_low, "battery_limit_V": result.battery_limit,
            "designs": designs, "pareto": [int(i) for i in result.pareto], "baseline": base}


def sweep_to_csv(result: SweepResult) -> str:
    """One row per design; the header names each column with its unit, ``name [unit]``.
    Empty cells are NaN (not computed: the design is unstable or never settles); ``failed``
    lists the failed floors separated by ``;``."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([f"{n} [{u}]" for n, u in COLUMNS])
    cols = [_csv_column(n, result.columns[n]) for n, _ in COLUMNS]
    w.writerows(zip(*cols, strict=True))
    return buf.getvalue()


def render_front(result: SweepResult, limit: int = 20) -> str:
    """A short text table of the Pareto front of the ready designs (sorted by settling
    time), the baseline, the verdict counts and the floors."""
    from .text import heading, table

    cols = result.columns
    swept = list(result.grids)
    head = ["#", *swept, "settle [s]", "peak V", "PM impl [deg]", "peak |S|", "rise [s]",
            "OS [%]", "verdict"]

    def row(get, label):
        return [label, *(_fmt(get(k), ".4g") for k in swept), _fmt(get("settling_time"), ".3f"),
                _fmt(get("peak_voltage"), ".3f"), _fmt(get("phase_margin_implemented"), ".2f"),
                _fmt(get("peak_sensitivity_implemented"), ".3f"), _fmt(get("rise_time"), ".3f"),
                _fmt(get("overshoot"), ".2f"), str(get("verdict"))]

    order = sorted(result.pareto, key=lambda i: (cols["settling_time"][i], i))
    rows = [row(lambda k, i=i: cols[k][i] if k in _TEXT_COLUMNS else float(cols[k][i]), str(i))
            for i in order[:limit]]
    rows.append(row(lambda k: result.baseline[k], "file"))
    n = _counts(result)
    lines = [heading(f"Pareto front of the ready designs: {len(result.pareto)} of"
                     f" {result.size} designs ({n['ready']} ready, {n['fragile']} fragile,"
                     f" {n['unstable']} unstable as implemented; latency"
                     f" {result.latency * 1e3:.4g} ms)"),
             table(head, rows, align="r" * (len(head) - 1) + "l")]
    if len(order) > limit:
        lines.append(f"({len(order) - limit} more on the front: see --json or -o FILE.csv)")
    if not order:
        lines.append("no design of the grid is ready to flash: nothing is ranked")
    if n["fragile"]:
        _, ok = _floor_values(cols, result.requirements, result.battery_low)
        fragile = cols["verdict"] == "fragile"
        fails = [(f, int(np.count_nonzero(~row_ok & fragile)))
                 for f, row_ok in zip(FLOORS, ok, strict=True)]
        lines.append(f"failed floors of the {n['fragile']} fragile designs: "
                     + ", ".join(f"{f} {c}" for f, c in fails if c))
    if result.baseline["verdict"] == "fragile":
        lines.append(f"the parameter file's design is fragile: {result.baseline['failed']}")
    lines.append("objectives: 2 % settling time of the 0.1 m step (ramped at"
                 f" {result.setpoint_speed:g} m/s), peak voltage of the reference scenarios"
                 " (tilt, step, 1 V disturbance) and the implemented phase margin; only ready"
                 " designs are ranked; 'file' is the parameter file's design")
    lines.append(_floor_line(result))
    fixed = ", ".join(f"{k} = {v:.6g}" for k, v in result.defaults.items())
    lines.append(f"not swept: {fixed}")
    return "\n".join(lines) + "\n"


def plot_front(result: SweepResult, fmt: str = "svg") -> bytes:
    """SVG (or ``fmt``, e.g. ``"png"``) of :func:`front_figure`."""
    from matplotlib import rc_context

    from .. import __version__

    with rc_context(_RC):
        fig = front_figure(result)
        buf = io.BytesIO()
        meta = {"Date": None, "Creator": f"balbot {__version__}"} if fmt == "svg" else None
        fig.savefig(buf, format=fmt, metadata=meta)
    return buf.getvalue()


_RC = {"svg.hashsalt": "balbot", "svg.fonttype": "path", "font.size": 10.0, "axes.grid": True,
       "grid.alpha": 0.35}


def front_figure(result: SweepResult):
    """The matplotlib figure of :func:`plot_front`: settling time vs peak voltage of every
    stable design that settles, the ready ones coloured by the implemented phase margin and
    the fragile ones crossed (orange when over the battery limit), the battery limit line
    (``voltage_headroom`` x the lowest battery voltage), the front circled and the parameter
    file's design starred."""
    from matplotlib import rc_context
    from matplotlib.figure import Figure

    cols = result.columns
    shown = np.isfinite(cols["settling_time"]) & np.isfinite(cols["peak_voltage"])
    ready = shown & (cols["verdict"] == "ready")
    fragile = shown & (cols["verdict"] == "fragile")
    limit = result.battery_limit
    over = fragile & (cols["peak_voltage"] > limit)
    with rc_context(_RC):
        fig = Figure(figsize=(7.5, 5.6))
        ax = fig.add_subplot(1, 1, 1)
        ax.scatter(cols["settling_time"][fragile & ~over], cols["peak_voltage"][fragile & ~over],
                   s=10, marker="x", color="0.6", linewidths=0.8,
                   label=f"fragile, within the battery limit ({int((fragile & ~over).sum())})")
        ax.scatter(cols["settling_time"][over], cols["peak_voltage"][over], s=10, marker="x",
                   color="tab:orange", linewidths=0.8,
                   label=f"fragile, over the battery limit ({int(over.sum())})")
        pm = cols["phase_margin_implemented"][ready]
        sc = ax.scatter(cols["settling_time"][ready], cols["peak_voltage"][ready], s=14, c=pm,
                        cmap="viridis", vmin=float(pm.min()) if pm.size else 0.0,
                        vmax=float(pm.max()) if pm.size else 90.0,
                        label=f"ready to flash ({int(ready.sum())})")
        fig.colorbar(sc, ax=ax, label="implemented phase margin [deg]")
        if math.isfinite(limit):
            ax.axhline(limit, color="tab:red", ls="--", lw=1.2,
                       label=f"battery limit: {result.requirements['voltage_headroom']:g} x"
                       f" {result.battery_low:.4g} V (lowest battery) = {limit:.4g} V")
        p = result.pareto[np.argsort(cols["settling_time"][result.pareto], kind="stable")]
        ax.plot(cols["settling_time"][p], cols["peak_voltage"][p], "o", mfc="none",
                mec="tab:red", ms=8, mew=1.4, label=f"Pareto front of the ready designs ({p.size})")
        b = result.baseline
        if math.isfinite(b["settling_time"]) and math.isfinite(b["peak_voltage"]):
            ax.plot([b["settling_time"]], [b["peak_voltage"]], "*", color="black", ms=14,
                    label=f"parameter file's design ({b['verdict']})")
        ax.set_xlabel(f"settling time (2 %) of the 0.1 m step, ramped at"
                      f" {result.setpoint_speed:g} m/s [s]")
        ax.set_ylabel("peak motor voltage, reference scenarios [V]")
        swept = ", ".join(f"{k} ({len(v)})" for k, v in result.grids.items()) or "nothing"
        ax.set_title(f"{result.robot}: {result.size} designs, swept {swept};"
                     f" latency {result.latency * 1e3:.4g} ms", fontsize=9.5)
        ax.legend(loc="upper right", fontsize=7.5)
        n = _counts(result)
        fig.text(0.01, 0.01, "Linear loop as implemented (plant + tilt and velocity estimators"
                 " + integrator, with the latency), no saturation. Peak voltage: the largest of"
                 " the tilt recovery, the ramped step and the 1 V disturbance, against the"
                 " lowest battery voltage. Front: ready designs non-dominated in (settling"
                 " time, peak voltage, implemented phase margin)."
                 f" {n['unstable']} unstable designs are not drawn.", fontsize=7.5, wrap=True)
        fig.subplots_adjust(bottom=0.17)
    return fig


def _row_dict(get, names) -> dict:
    row = {n: (get(n) if n in _TEXT_COLUMNS else _num(get(n))) for n in names}
    row["failed"] = [f for f in str(get("failed")).split(";") if f]
    return row


def _csv_column(name: str, values: np.ndarray) -> list[str]:
    if name in _TEXT_COLUMNS:
        return [str(v) for v in values.tolist()]
    if name in _INT_COLUMNS:
        return [str(v) for v in values.astype(int).tolist()]
    if values.size == 0:
        return []
    # repr of the whole list at once (each float's shortest round-trip repr, as repr(v)),
    # 5x faster than one repr per value; + 0.0: no "-0.0"; NaN is an empty cell
    return ["" if v == "nan" else v for v in repr((values + 0.0).tolist())[1:-1].split(", ")]


def _counts(result: SweepResult) -> dict[str, int]:
    v = result.columns["verdict"]
    return {level: int(np.count_nonzero(v == level)) for level in _LEVELS}


def _floor_line(result: SweepResult) -> str:
    req, low = result.requirements, result.battery_low
    return (f"floors ([requirements]): gain margins >= {req['gain_margin_down']:g} dB down and"
            f" {req['gain_margin_up']:g} dB up, phase margin >="
            f" {math.degrees(req['phase_margin']):.4g} deg, disk margin >="
            f" {req['disk_margin']:g}, peak |S| <= {req['peak_sensitivity']:g}, peak voltage <="
            f" {req['voltage_headroom']:g} x {low:.4g} V (lowest battery) ="
            f" {result.battery_limit:.4g} V, ground force / load <= {req['friction']:g},"
            f" settling <= {req['settling_time']:g} s")
