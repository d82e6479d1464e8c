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
    return {"stable": v.stable, "spectral_radius": v.spectral_radius,
            "estimator": {"order": e.order, "fc": e.fc, "method": e.method,
                          "velocity_window": e.velocity_window},
            "latency_s": v.latency}
