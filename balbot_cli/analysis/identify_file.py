"""The corrected parameter file of ``balbot identify``: the user's TOML with the identified
values written in place (``tomlkit`` keeps the comments and the layout), each annotated
``# identified from LOG: was X``.

Where the values go (the inverse of :func:`balbot_cli.robot.plant.plant_params`):
``friction.gearbox`` (the fitted total gearbox friction less ``N^2 B_m``); the motor's
``[motor.constants]`` resistance, torque and back-EMF constants, or for a
``[motor.datasheet]`` the stall current, stall torque, no-load speed and no-load current
that give the fitted R_a, k_t, k_e with the file's nominal voltage and B_m; a lumped body
(one ``[[body]]`` part with a ``moments`` shape): its Iyy and CoM height; a rotor given
by ``inertia``: that inertia.  A value with no key to hold it is reported, not written.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import ParameterError
from ..robot.params import ParamsFile, parse_params
from .identify import IdentifyResult

__all__ = ["Change", "corrected_file"]


@dataclass(frozen=True)
class Change:
    """One value written: its dotted key, the old text and the new value (SI, with unit)."""

    key: str
    old: str
    new: str


def _fmt(value: float, unit: str) -> str:
    return f"{value:.6g} {unit}"


def corrected_file(params: ParamsFile, result: IdentifyResult
                   ) -> tuple[str, tuple[Change, ...], tuple[str, ...]]:
    """(the corrected TOML text, the values changed, the fitted values not written and why).

    Raises
    ------
    ParameterError
        The corrected file does not validate (a fitted value outside the schema's range).
    """
    import tomlkit

    doc = tomlkit.parse(params.text)
    robot = params.robot
    fitted = result.fitted
    p = result.plant
    logs = ", ".join(result.logs)
    changes: list[Change] = []
    skipped: list[str] = []

    def put(table, key: str, dotted: str, value: float, unit: str) -> None:
        old_item = table.get(key)
        old = "absent" if old_item is None else old_item.as_string().strip()
        new = _fmt(value, unit)
        comment = ""
        if old_item is not None and hasattr(old_item, "trivia"):
            comment = old_item.trivia.comment.lstrip("#").strip()
        item = tomlkit.item(new)
        text = f"identified from {logs}: was {old}"
        item.comment(text + (f"; {comment}" if comment else ""))
        table[key] = item
        changes.append(Change(dotted, old, new))

    if "gearbox friction" in fitted:
        put(doc["friction"], "gearbox", "friction.gearbox", fitted["gearbox friction"],
            "N*m*s/rad")
    motor_changed = any(k in fitted for k in ("torque constant k_t", "armature resistance R_a"))
    if motor_changed:
        m = p.motor
        if robot.motor.constants is not None:
            t = doc["motor"]["constants"]
            if "armature resistance R_a" in fitted:
                put(t, "resistance", "motor.constants.resistance", m.R_a, "ohm")
            if "torque constant k_t" in fitted:
                put(t, "torque_constant", "motor.constants.torque_constant", m.k_t, "N*m/A")
                put(t, "back_emf_constant", "motor.constants.back_emf_constant", m.k_e,
                    "V*s/rad")
        else:
            d = robot.motor.datasheet
            assert d is not None
            t = doc["motor"]["datasheet"]
            u = d.nominal_voltage
            i_s = u / m.R_a
            tau = m.k_t * i_s
            w0 = u / (m.k_e + m.R_a * m.B_m / m.k_t)
            i0 = m.B_m * w0 / m.k_t
            n = 1.0 if d.at == "motor shaft" else (d.ratio or robot.motor.gear_ratio)
            for key, value, unit, old in (
                    ("stall_current", i_s, "A", d.stall_current),
                    ("stall_torque", tau * n, "N*m", d.stall_torque),
                    ("no_load_speed", w0 / n, "rad/s", d.no_load_speed),
                    ("no_load_current", i0, "A", d.no_load_current)):
                if not math.isclose(value, old, rel_tol=1e-9, abs_tol=1e-15):
                    put(t, key, f"motor.datasheet.{key}", value, unit)
    if "rotor + wheel inertia J" in fitted:
        if robot.rotor.inertia is not None:
            put(doc["rotor"], "inertia", "rotor.inertia", p.I_rot, "kg*m^2")
        else:
            skipped.append("rotor + wheel inertia J: the rotor and wheel are given by shape;"
                           " the file has no single key for it")
    lumped = (len(robot.body) == 1 and not robot.body[0].mirror
              and getattr(robot.body[0].shape, "type", "") == "moments")
    if "pitch inertia I_b" in fitted:
        if lumped:
            shape = doc["body"][0]["shape"]
            if "moments" in shape:
                old = shape["moments"][1]
                shape["moments"][1] = _fmt(p.I_b, "kg*m^2")
                changes.append(Change("body[0].shape.moments[1]", str(old),
                                      _fmt(p.I_b, "kg*m^2")))
            else:
                old = shape.get("Iyy")
                shape["Iyy"] = _fmt(p.I_b, "kg*m^2")
                changes.append(Change("body[0].shape.Iyy", str(old), _fmt(p.I_b, "kg*m^2")))
            body = doc["body"][0]
            body["shape"].comment(f"Iyy identified from {logs}: was {old}")
        else:
            skipped.append("pitch inertia I_b: the body is given as parts (their shapes set"
                           " it); not written. Lumped: I_b = "
                           f"{p.I_b:.6g} kg*m^2 about the body's CoM,"
                           f" {p.I_b + p.m_b * p.l ** 2:.6g}"
                           " kg*m^2 about the axle")
    if "CoM height l" in fitted:
        if lumped:
            doc["body"][0]["com"][2] = _fmt(p.l, "m")
            changes.append(Change("body[0].com[2]", "", _fmt(p.l, "m")))
        else:
            skipped.append(f"CoM height l: the body is given as parts; not written (l ="
                           f" {p.l:.6g} m)")
    text = tomlkit.dumps(doc)
    try:
        parse_params(text.encode("utf-8"), source="<corrected>")
    except ParameterError as exc:
        raise ParameterError(f"the corrected file does not validate: {exc}") from None
    return text, tuple(changes), tuple(skipped)
