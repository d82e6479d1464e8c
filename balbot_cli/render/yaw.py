"""Text and JSON-ready dicts of the yaw model and the yaw PI design
(:mod:`balbot_cli.robot.yaw`)."""

from __future__ import annotations

import math

from ..robot.yaw import YawDesign, YawModel, _opt, _poles


def yaw_model_to_dict(model: YawModel) -> dict:
    """JSON-ready yaw model (SI units)."""
    i = model.inertia
    return {
        "states": ["psi", "psi_dot"], "state_units": ["rad", "rad/s"],
        "input": "u_delta", "input_unit": "V",
        "inertia": {"body": i.body, "wheels": i.wheels, "rotors": i.rotors, "spin": i.spin,
                    "total": i.total},
        "track": model.track, "J": model.J, "b": model.b, "k": model.k,
        "A": (model.A + 0.0).tolist(), "B": (model.B + 0.0).tolist(),
        "poles": _poles(model.poles), "time_constant": _opt(model.time_constant),
    }


def yaw_design_to_dict(design: YawDesign) -> dict:
    """JSON-ready yaw PI design: gains, discrete closed-loop poles, margins."""
    m = design.margins
    return {
        "kp": design.gains.kp, "ki": design.gains.ki, "source": design.gains.source,
        "bandwidth": design.bandwidth, "damping": design.damping, "Ts": design.Ts,
        "poles": _poles(design.poles), "stable": design.stable,
        "margins": {"gain_margin": _opt(m.gain_margin), "phase_margin": m.phase_margin,
                    "crossover": m.crossover, "phase_crossover": m.phase_crossover},
    }


def render_yaw_model(model: YawModel) -> str:
    from ..render.text import heading, matrix, num, table

    i = model.inertia
    rows = [["body parts: Izz + m (x^2 + y^2)", num(i.body * 1e3, ".5g")],
            ["wheels carried round (both)", num(i.wheels * 1e3, ".5g")],
            ["rotors carried round (both)", num(i.rotors * 1e3, ".5g")],
            ["wheel and rotor spin 2 (w/2r)^2 (I_w + N^2 I_rot)", num(i.spin * 1e3, ".5g")],
            ["J_psi total", num(i.total * 1e3, ".5g")]]
    return "\n".join([
        heading("Yaw model  J psi'' = -b psi' + k u_delta  (u_r = u + u_delta,"
                " u_l = u - u_delta)"),
        table(["yaw inertia about the vertical axis", "g*m^2"], rows, align="lr"),
        f"track width w {num(model.track * 1e3, '.5g')} mm; b {num(model.b, '.5g')} N*m*s/rad;"
        f" k {num(model.k, '.5g')} N*m/V; time constant J/b {num(model.time_constant, '.4g')} s",
        matrix("A (x = [psi, psi_dot])", model.A) + "\n" + matrix("B (u = u_delta [V])",
                                                                  model.B),
        "poles " + ", ".join(num(p.real, ".5g") for p in model.poles) + " 1/s",
    ])


def render_yaw_design(design: YawDesign) -> str:
    from ..render.text import heading, num

    g, m = design.gains, design.margins
    src = ("given in [yaw]" if g.source == "given" else
           f"designed for crossover {design.bandwidth:g} Hz, damping {design.damping:g}")
    gm = "inf" if not math.isfinite(m.gain_margin) else f"{20 * math.log10(m.gain_margin):.3g} dB"
    pm = "none" if m.phase_margin is None else f"{m.phase_margin:.3g} deg"
    wc = "none" if m.crossover is None else f"{m.crossover:.3g} Hz"
    return "\n".join([
        heading("Yaw PI  u_delta = kp e + ki Ts sum(e)"),
        f"kp {num(g.kp, '.4g')} V/rad, ki {num(g.ki, '.4g')} V/(rad*s)  ({src})",
        f"margins: gain {gm}, phase {pm} at crossover {wc}",
        "closed-loop poles |z| " + ", ".join(num(abs(p), ".5g") for p in design.poles)
        + ("  (stable)" if design.stable else "  ** UNSTABLE **"),
    ])
