"""Text and JSON-ready dicts of the verdict: stable as implemented, and ready, fragile or
unstable with the failed floors (:mod:`balbot_cli.design.loop`,
:mod:`balbot_cli.design.readiness`).
"""

from __future__ import annotations

from ..design.loop import Verdict
from ..design.readiness import Floor, Readiness, _num


def render_readiness(r) -> str:
    """The ready-to-flash table: every floor, its value, its limit, met or not."""
    from .text import heading, table

    rows = [[f.name, ("inf" if f.value == float("inf") else f"{f.value:.4g}"),
             (">= " if f.kind == "min" else "<= ") + f"{f.limit:.4g}", f.unit,
             "ok" if f.ok else "FAILS"] for f in r.floors]
    head = heading(f"Ready to flash: {r.level.upper()} (latency {r.latency * 1e3:.4g} ms,"
                   f" lowest battery {r.battery_low:.4g} V)")
    if not rows:
        return head + "\nunstable as implemented: no floor is evaluated\n"
    return head + "\n" + table(["floor", "value", "limit", "unit", ""], rows,
                               align="lrrll") + "\n"


def readiness_to_dict(r: Readiness) -> dict:
    """The pinned JSON: ``{"level", "failed": [{"name", "value", "limit", "unit"}], ...}``."""
    def floor(f: Floor) -> dict:
        return {"name": f.name, "value": _num(f.value), "limit": f.limit, "unit": f.unit,
                "kind": f.kind}

    return {"level": r.level, "failed": [floor(f) for f in r.failed],
            "floors": [{**floor(f), "ok": f.ok} for f in r.floors],
            "latency_s": r.latency, "battery_low_V": r.battery_low,
            "scenarios": [{"name": s.name, "peak_voltage": s.peak_voltage,
                           "traction": s.traction, "settling_time": _num(s.settling_time)}
                          for s in r.scenarios]}


def verdict_to_dict(v: Verdict) -> dict:
    """JSON-ready verdict: ``stable``, ``spectral_radius``, ``estimator``, ``latency_s``."""
    e = v.estimator
    if e is None:  # ideal state feedback (design --ideal)
        est = None
    else:
        est = {"order": e.order, "fc": e.fc, "method": e.method,
               "velocity_window": e.velocity_window}
        if e.sensors != "both":  # one sensor missing (a robot with both: as before)
            est["sensors"] = e.sensors
    return {"stable": v.stable, "spectral_radius": v.spectral_radius,
            "estimator": est, "latency_s": v.latency}


def _estimator_label(kind: str, v: Verdict) -> str:
    e = v.estimator
    if kind == "kalman" or e is None:
        return "Kalman (steady state, the file's noise keys)" if kind == "kalman" else kind
    return f"complementary (order {e.order}, {e.method}, {e.fc:.4g} Hz)"


def _peak_s(v: Verdict) -> float | None:
    floors = getattr(v.readiness, "floors", ())
    return next((f.value for f in floors if f.name == "peak |S|"), None)


def render_estimators(verdicts: dict[str, Verdict | str], in_use: str) -> str:
    """`balbot design`'s side-by-side table: the loop as implemented with each estimator
    (the same gains and latency): level, gain margins, phase margin, disk margin, peak |S|;
    ``*`` marks the file's ``[estimator] kind``."""
    import math

    from .text import heading, table

    rows, notes = [], []
    for kind, v in verdicts.items():
        mark = "*" if kind == in_use else ""
        if isinstance(v, str):  # no filter of this kind (stages.estimator_verdicts)
            rows.append([mark, kind, "none", "(below)", "", "", ""])
            notes.append(f"{kind}: no filter: {v}")
            continue
        label = _estimator_label(kind, v)
        if not v.stable or v.margins is None:
            rows.append([mark, label, "unstable", f"largest |z| = {v.spectral_radius:.6g}",
                         "", "", ""])
            continue
        m = v.margins
        down = "inf" if m.gain_min <= 0 else f"{-20 * math.log10(m.gain_min):.3g}"
        up = "inf" if not math.isfinite(m.gain_max) else f"{20 * math.log10(m.gain_max):.3g}"
        peak = _peak_s(v)
        rows.append([mark, label, v.level, f"-{down}/+{up}",
                     "none" if m.phase_deg is None else f"{m.phase_deg:.3g}",
                     f"{m.disk_alpha:.3g}", "" if peak is None else f"{peak:.3g}"])
    latency = getattr(verdicts["complementary"], "latency", 0.0)
    return (heading(f"Estimators as implemented (the same gains, latency {latency * 1e3:.4g} ms;"
                    " * the file's [estimator] kind)") + "\n"
            + table(["", "estimator", "verdict", "gain margins [dB]", "phase [deg]", "disk",
                     "peak |S|"], rows, align="lllrrrr") + "\n"
            + "".join(note + "\n" for note in notes))


def estimators_to_dict(verdicts: dict[str, Verdict | str], in_use: str) -> dict:
    """``design --json``'s ``estimators``: per kind, ``level``, ``in_use``, ``stable``,
    ``spectral_radius`` and the margins as ``margins_implemented`` has them."""
    from ..design.designfile import margins_to_dict

    return {kind: ({"in_use": kind == in_use, "level": None, "none": v} if isinstance(v, str)
                   else {"in_use": kind == in_use, "level": v.level, "stable": v.stable,
                         "spectral_radius": v.spectral_radius,
                         "margins": None if v.margins is None else margins_to_dict(v.margins),
                         "peak_sensitivity": _peak_s(v)})
            for kind, v in verdicts.items()}
