"""Text and JSON-ready dicts of the robot's model (``balbot model``:
:mod:`balbot_cli.robot.model`, the yaw model) and of the filter stage's result.
"""

from __future__ import annotations

import numpy as np

from .. import __version__
from ..errors import DesignError, ParameterError
from ..estimate.stage import FilterResult
from ..robot.model import ModelResult, poles_list
from ..robot.plant import STATE_UNITS, STATES
from .text import heading, matrix, num, table


def model_to_dict(result: ModelResult) -> dict:
    """JSON-ready model (SI units): ``body.*``, ``model.*``, ``motor.*``, metadata."""
    b = result.bodies.body
    lm = result.linear
    p = result.plant
    return {
        "robot": result.params.robot.name,
        "params_sha256": result.params.sha256,
        "tool": f"balbot {__version__}",
        "body": {
            "mass": b.mass,
            "com": _lists(b.com),
            "inertia": _lists(b.inertia),
            "parts": [
                {"name": part.name, "mass": part.mass, "com": _lists(part.com),
                 "inertia": _lists(part.inertia)}
                for part in result.bodies.parts
            ],
        },
        "wheel": {"mass": p.m_w, "inertia_yy": p.I_w, "radius": p.r, "distance": p.w},
        "rotor": {"mass": p.m_rot, "inertia_yy": p.I_rot, "z": p.z_rot,
                  **({"reflected_inertia": p.J_ref} if p.J_ref else {})},
        "motor": {"R_a": p.motor.R_a, "k_t": p.motor.k_t, "k_e": p.motor.k_e,
                  "B_m": p.motor.B_m, "gear_ratio": p.N, "B_gearbox": p.B, "B_wheel": p.B_w},
        "model": {
            "states": list(STATES),
            "state_units": list(STATE_UNITS),
            "input": "u_a",
            "input_unit": "V",
            "M": _lists(lm.M),
            "Fv": _lists(lm.Fv),
            "Fv_motor": _lists(lm.Fv_motor),
            "G": _lists(lm.G),
            "A": _lists(lm.A),
            "B": _lists(lm.B),
            "poles": poles_list(lm.poles),
            "controllable": lm.controllable,
        },
        "yaw": _yaw_dict(result),
        **_trim_dict(result),
    }


def _trim_dict(result: ModelResult) -> dict:
    """``{"trim": ...}`` for a robot that balances tilted (nothing for a centred one, whose
    JSON stays as it was): the trim tilt [rad] and the body-axis accelerometer reading at
    rest there [m/s^2]."""
    t = result.theta_trim
    if t == 0.0:
        return {}
    fx, fz = result.trim_specific_force
    return {"trim": {"theta": t, "theta_deg": float(np.degrees(t)),
                     "specific_force": {"x": fx, "z": fz}}}


def trim_lines(theta_trim: float, specific_force: tuple[float, float]) -> list[str]:
    """The trim tilt as text lines (none when it is 0): the tilt and the accelerometer
    reading at rest there, in body axes."""
    if theta_trim == 0.0:
        return []
    fx, fz = specific_force
    return [f"trim tilt      {num(float(np.degrees(theta_trim)), '.4g')} deg"
            f" ({num(theta_trim, '.6g')} rad; the equilibrium: body z axis from the vertical,"
            " + forward)",
            f"accelerometer at trim  f_x = {num(fx, '.5g')} m/s^2, f_z = {num(fz, '.5g')} m/s^2"
            "  (body axes, at rest)"]


def _yaw_dict(result: ModelResult) -> dict:
    """The ``yaw`` object of ``model --json``: the yaw model and its PI (or why no PI)."""
    from ..robot.yaw import yaw_design, yaw_model
    from .yaw import yaw_design_to_dict, yaw_model_to_dict

    try:
        ym = yaw_model(result.params.robot, result.bodies, result.plant)
    except ParameterError as exc:  # a lumped part without Izz: the planar model stands
        return {"error": str(exc)}
    out = yaw_model_to_dict(ym)
    try:
        out["pi"] = yaw_design_to_dict(yaw_design(result.params.robot, ym))
    except DesignError as exc:
        out["pi"] = {"error": str(exc)}
    return out


def _yaw_text(result: ModelResult) -> str:
    from ..robot.yaw import yaw_design, yaw_model
    from .yaw import render_yaw_design, render_yaw_model

    try:
        ym = yaw_model(result.params.robot, result.bodies, result.plant)
    except ParameterError as exc:
        return heading("Yaw model") + f"\nno yaw model: {exc}"
    try:
        pi = render_yaw_design(yaw_design(result.params.robot, ym))
    except DesignError as exc:
        pi = heading("Yaw PI") + f"\nno design: {exc}"
    return render_yaw_model(ym) + "\n\n" + pi


def render_model(result: ModelResult) -> str:
    """Readable tables: parts, composite body (g*m^2, mm), M, Fv, G, A, B, poles."""
    bodies, p, lm = result.bodies, result.plant, result.linear
    rows = []
    for part in (*bodies.parts, bodies.wheel, bodies.rotor):
        c = part.com * 1e3
        i = np.diag(part.inertia) * 1e3
        rows.append([part.name, num(part.mass * 1e3, ".5g"),
                     *(num(v, ".4g") for v in c), *(num(v, ".4g") for v in i)])
    parts = table(["part", "mass g", "x mm", "y mm", "z mm", "Ixx g*m2", "Iyy g*m2", "Izz g*m2"],
                  rows)
    b = bodies.body
    body = "\n".join([
        f"mass           {num(b.mass, '.6g')} kg",
        "centre of mass " + ", ".join(num(v * 1e3, ".6g") for v in b.com) + " mm  (x, y, z)",
        matrix("inertia about the CoM", b.inertia * 1e3, unit="g*m^2"),
        *trim_lines(result.theta_trim, result.trim_specific_force),
    ])
    motor = table(
        ["constant", "value", "unit"],
        [["R_a", num(p.motor.R_a), "ohm"], ["k_t", num(p.motor.k_t), "N*m/A"],
         ["k_e", num(p.motor.k_e), "V*s/rad"], ["B_m (motor side)", num(p.motor.B_m), "N*m*s/rad"],
         ["N (gear ratio)", num(p.N), "-"], ["B = B_gearbox + N^2 B_m", num(p.B), "N*m*s/rad"],
         ["B_w (rolling)", num(p.B_w), "N*m*s/rad"], [("l (body CoM height)" if p.theta_trim == 0.0
                                                   else "l (body CoM height at trim)"),
                                                  num(p.l), "m"],
         ["r (wheel radius)", num(p.r), "m"], ["w (wheel distance)", num(p.w), "m"]],
        align="lrl",
    )
    pole_rows = []
    for s in lm.poles:
        kind = ("unstable" if s.real > 1e-9 else "marginal (integrator)" if abs(s.real) <= 1e-9
                else "stable")
        pole_rows.append([num(s.real), num(s.imag), kind])
    poles = table(["Re [1/s]", "Im [1/s]", "stability"], pole_rows, align="rrl")
    ctrb = ("controllable" if lm.controllable
            else f"NOT controllable (rank {lm.controllability_rank} of 4)")
    return "\n\n".join([
        f"robot: {result.params.robot.name}   ({result.params.source}, sha256"
        f" {result.params.sha256[:12]})",
        heading("Parts (body frame {b}; inertia about each part's CoM)") + "\n" + parts,
        heading("Composite body (chassis + battery + stators)") + "\n" + body,
        heading("Actuator and model constants") + "\n" + motor,
        heading("Linearized model  M q'' + Fv' q' + G q = tau'"
                + ("" if p.theta_trim == 0.0 else "  (at the trim tilt; theta from the trim)"))
        + "\n"
        + "\n".join([matrix("M", lm.M, unit="kg*m^2"),
                     matrix("Fv (without back-EMF)", lm.Fv, unit="N*m*s/rad"),
                     matrix("Fv' (with back-EMF)", lm.Fv_motor, unit="N*m*s/rad"),
                     matrix("G", lm.G, unit="N*m/rad")]),
        heading("State space  x = [gamma, theta, gamma_dot, theta_dot], u = u_a [V]") + "\n"
        + matrix("A", lm.A) + "\n" + matrix("B", lm.B),
        heading("Open-loop poles") + "\n" + poles + f"\n(A, B) is {ctrb}",
        _yaw_text(result),
    ]) + "\n"


def filter_to_json(result: FilterResult) -> dict:
    from .filter import filter_to_dict

    return filter_to_dict(result.tilt, result.velocity)


def _lists(a: np.ndarray) -> list:
    """Nested lists; NaN (a moment a lumped part leaves out) as JSON null."""
    arr = np.asarray(a, dtype=float) + 0.0
    if not np.isnan(arr).any():
        return arr.tolist()
    return np.where(np.isnan(arr), None, arr.astype(object)).tolist()
