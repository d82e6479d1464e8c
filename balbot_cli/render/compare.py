"""Text and JSON-ready dicts of designs side by side (:mod:`balbot_cli.analysis.compare`).
"""

from __future__ import annotations

import math

from ..analysis.compare import CompareEntry, Comparison
from ..design.scenarios import STEP


def _g(x, fmt: str = ".4g") -> str:
    from .text import num

    if x is None:
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return num(float(x), fmt)


def _db(g: float) -> str:
    if g <= 0:
        return "-inf"
    return "inf" if math.isinf(g) else f"{20 * math.log10(g):+.1f}"


def _rows(c: Comparison) -> list[tuple[str, list[str]]]:
    from ..robot.plant import STATES

    rows: list[tuple[str, list[str]]] = []

    def add(name, fn):
        rows.append((name, [fn(e) for e in c.entries]))

    add("R [1/V^2]", lambda e: _g(e.design_result.design.weights.r))
    for i, s in enumerate(STATES):
        add(f"K[{s}]", lambda e, i=i: _g(e.design_result.design.K[i], ".5g"))
    add("Ki", lambda e: _g(e.design_result.design.Ki, ".5g"))
    add("slowest pole |z|", lambda e: _g(abs(e.design_result.design.pole_info[0].z), ".5f"))
    add("slowest tau [s]", lambda e: _g(e.design_result.design.pole_info[0].tau))
    add("least damping zeta", lambda e: _g(min(p.zeta for p in e.design_result.design.pole_info)))
    add("latency [ms]", lambda e: _g(e.latency * 1e3, ".4g"))
    add("verdict (as implemented)", lambda e: e.verdict.level)
    add("failed floors", lambda e: ", ".join(f.name for f in _failed(e)) or "-")
    add("spectral radius", lambda e: _g(e.verdict.spectral_radius, ".5f"))
    for tag, get in (("ideal", lambda e: e.design_result.design.margins),
                     ("impl.", lambda e: e.verdict.margins)):
        add(f"gain margin {tag} [dB]", lambda e, get=get: "-" if get(e) is None else
            f"{_db(get(e).gain_min)}, {_db(get(e).gain_max)}")
        add(f"phase margin {tag} [deg]", lambda e, get=get: "-" if get(e) is None else
            _g(get(e).phase_deg, ".3g"))
        add(f"disk margin alpha {tag}", lambda e, get=get: "-" if get(e) is None else
            _g(get(e).disk_alpha, ".3f"))
    for tag, i in (("ideal", 0), ("impl.", 1)):
        add(f"peak |S| {tag}", lambda e, i=i: "-" if e.loops[i] is None else
            f"{_g(e.loops[i].peak_S, '.3g')} at {_g(e.loops[i].f_peak_S, '.3g')} Hz")
        add(f"peak |T| {tag}", lambda e, i=i: "-" if e.loops[i] is None else
            f"{_g(e.loops[i].peak_T, '.3g')} at {_g(e.loops[i].f_peak_T, '.3g')} Hz")
    add("step: run verdict", lambda e: e.step.summary.verdict)
    st = [e.step.summary.step for e in c.entries]
    rows.append(("step: rise time [s]", [_g(s.rise_time, ".3g") if s else "-" for s in st]))
    rows.append(("step: overshoot [%]", [_g(s.overshoot, ".3g") if s else "-" for s in st]))
    rows.append(("step: undershoot [%]", [_g(s.undershoot, ".3g") if s else "-" for s in st]))
    rows.append(("step: 2 % settling [s]", [_g(s.settling_time, ".3g") if s else "-"
                                            for s in st]))
    rows.append(("step: final error [mm]", [_g(s.steady_state_error * 1e3, ".3g") if s else "-"
                                            for s in st]))
    add("peak |u| [V]", lambda e: _g(e.step.summary.peak_voltage, ".3g"))
    add("max |theta| [deg]", lambda e: _g(math.degrees(e.step.summary.max_abs_theta), ".3g"))
    return rows


def _failed(e: CompareEntry) -> tuple:
    """The failed floors of an entry's verdict (:class:`balbot_cli.design.readiness.Floor`)."""
    r = e.verdict.readiness
    return () if r is None else tuple(r.failed)


def render_comparison(c: Comparison) -> str:
    from .text import table

    head = ["", *(e.label for e in c.entries)]
    body = [[name, *cells] for name, cells in _rows(c)]
    ramp = "" if c.ramp_speed == float("inf") else f" ramped at {c.ramp_speed:g} m/s,"
    notes = [f"{e.label}: {e.verdict.readiness.summary()}" for e in c.entries
             if e.verdict.readiness is not None and e.verdict.level != "ready"]
    return (f"{len(c.entries)} designs; verdicts and step with the latency; step: {STEP:g} m"
            f" position step,{ramp} nonlinear simulation with sensors and limits,"
            f" {c.t_end:g} s"
            + ("; estimator: the steady-state Kalman filter ([estimator] kind = \"kalman\")"
               if any(e.verdict.estimator.method == "kalman" for e in c.entries) else "")
            + "\n" + table(head, body, align="l" + "r" * len(c.entries))
            + "".join(f"\n{line}" for line in notes))


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def comparison_to_dict(c: Comparison) -> dict:
    from ..design.designfile import design_to_dict, margins_to_dict
    from .verdict import readiness_to_dict, verdict_to_dict
    from .views import peaks_to_dict

    out = []
    for e in c.entries:
        s = e.step.summary
        st = s.step
        out.append({
            "label": e.label, "source": e.source,
            "design": design_to_dict(e.design_result.design),
            "implemented": verdict_to_dict(e.verdict),
            "verdict": {"level": e.verdict.level,
                        "failed": [] if e.verdict.readiness is None
                        else readiness_to_dict(e.verdict.readiness)["failed"]},
            "latency_s": e.latency,
            "margins_implemented": None if e.verdict.margins is None
            else margins_to_dict(e.verdict.margins),
            "sensitivity": {"ideal": peaks_to_dict(e.loops[0]),
                            "implemented": None if e.loops[1] is None
                            else peaks_to_dict(e.loops[1])},
            "step": {"setpoint": STEP, "ramp_speed": _finite(c.ramp_speed),
                     "verdict": s.verdict, "stable": s.stable,
                     "peak_voltage": s.peak_voltage, "max_abs_theta": s.max_abs_theta,
                     "metrics": None if st is None else {
                         "rise_time": st.rise_time, "overshoot": st.overshoot,
                         "undershoot": st.undershoot, "settling_time": st.settling_time,
                         "steady_state_error": st.steady_state_error}},
        })
    return {"t_end": c.t_end, "entries": out}
