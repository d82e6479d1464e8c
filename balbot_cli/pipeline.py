"""One function per command: parameter file in, result objects out.

Each ``build_*`` function chains the stages below it (params -> bodies -> plant ->
discretize -> design ...) and returns a frozen dataclass; ``*_to_dict`` and
``render_*`` turn results into JSON-ready dicts and readable text.  Nothing here
prints or writes files.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import __version__
from .bodies import RobotBodies, robot_bodies
from .params import ParamsFile
from .plant import STATE_UNITS, STATES, LinearModel, PlantParams, linear_model, plant_params
from .textfmt import heading, matrix, num, table

__all__ = ["ModelResult", "build_model", "model_to_dict", "render_model", "poles_list"]


@dataclass(frozen=True, eq=False)
class ModelResult:
    params: ParamsFile
    bodies: RobotBodies
    plant: PlantParams
    linear: LinearModel


def build_model(params: ParamsFile) -> ModelResult:
    """Composite body, plant constants and linear model of a validated parameter file."""
    bodies = robot_bodies(params.robot)
    plant = plant_params(params.robot, bodies)
    return ModelResult(params=params, bodies=bodies, plant=plant, linear=linear_model(plant))


def poles_list(poles: np.ndarray) -> list[list[float]]:
    """Complex poles as JSON ``[re, im]`` pairs (``-0.0`` normalized to ``0.0``)."""
    return [[float(p.real) + 0.0, float(p.imag) + 0.0] for p in np.asarray(poles, complex)]


def _lists(a: np.ndarray) -> list:
    return (np.asarray(a, dtype=float) + 0.0).tolist()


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
        "rotor": {"mass": p.m_rot, "inertia_yy": p.I_rot, "z": p.z_rot},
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
    }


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
    ])
    motor = table(
        ["constant", "value", "unit"],
        [["R_a", num(p.motor.R_a), "ohm"], ["k_t", num(p.motor.k_t), "N*m/A"],
         ["k_e", num(p.motor.k_e), "V*s/rad"], ["B_m (motor side)", num(p.motor.B_m), "N*m*s/rad"],
         ["N (gear ratio)", num(p.N), "-"], ["B = B_gearbox + N^2 B_m", num(p.B), "N*m*s/rad"],
         ["B_w (rolling)", num(p.B_w), "N*m*s/rad"], ["l (body CoM height)", num(p.l), "m"],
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
        heading("Linearized model  M q'' + Fv' q' + G q = tau'") + "\n"
        + "\n".join([matrix("M", lm.M, unit="kg*m^2"),
                     matrix("Fv (without back-EMF)", lm.Fv, unit="N*m*s/rad"),
                     matrix("Fv' (with back-EMF)", lm.Fv_motor, unit="N*m*s/rad"),
                     matrix("G", lm.G, unit="N*m/rad")]),
        heading("State space  x = [gamma, theta, gamma_dot, theta_dot], u = u_a [V]") + "\n"
        + matrix("A", lm.A) + "\n" + matrix("B", lm.B),
        heading("Open-loop poles") + "\n" + poles + f"\n(A, B) is {ctrb}",
    ]) + "\n"
