"""Quantities with units in the parameter file, converted to SI with pint.

A parameter value is either a plain number (already SI) or a string such as
``"68 mm"``, ``"350 rpm"`` or ``"110 oz*in"``.  pint is imported only when a
string has to be converted, so files written in plain SI numbers never pay for it.

Datasheets give torques in *gravitational* units (``oz*in``, ``kg*cm``): a mass
times a length.  Where a torque is expected and a mass times a length is given,
the mass is read as its weight under standard gravity (1 oz*in = 7.0616e-3 N*m).
"""

from __future__ import annotations

import math
import re
from functools import cache

__all__ = ["UnitKind", "UNITS", "to_si", "UnitConversionError"]


class UnitConversionError(ValueError):
    """A string could not be read as a quantity of the expected kind."""


class UnitKind:
    """One physical kind of value: its SI unit and a human example."""

    def __init__(self, si: str, example: str, description: str):
        self.si = si
        self.example = example
        self.description = description

    def __repr__(self) -> str:  # pragma: no cover - debugging aid
        return f"UnitKind({self.si!r})"


UNITS: dict[str, UnitKind] = {
    "dimensionless": UnitKind("dimensionless", "0.1", "a number"),
    "length": UnitKind("m", "68 mm", "a length"),
    "mass": UnitKind("kg", "456 g", "a mass"),
    "time": UnitKind("s", "10 ms", "a time"),
    "angle": UnitKind("rad", "5 deg", "an angle"),
    "angular_velocity": UnitKind("rad/s", "350 rpm", "an angular velocity"),
    "frequency": UnitKind("Hz", "0.35 Hz", "a frequency"),
    "voltage": UnitKind("V", "11.1 V", "a voltage"),
    "current": UnitKind("A", "300 mA", "a current"),
    "resistance": UnitKind("ohm", "2.4 ohm", "a resistance"),
    "torque": UnitKind("N*m", "110 oz*in", "a torque"),
    "torque_constant": UnitKind("N*m/A", "5.2 mN*m/A", "a torque constant"),
    "back_emf_constant": UnitKind("V*s/rad", "10.3 mV/(rad/s)", "a back-EMF constant"),
    "rotational_damping": UnitKind("N*m*s/rad", "0.025 N*m*s/rad", "a rotational viscous friction"),
    "acceleration": UnitKind("m/s^2", "16 g0", "an acceleration"),
    "accel_noise_density": UnitKind("m/s^2/Hz^0.5", "400e-6 g0/Hz^0.5",
                                    "an acceleration noise density"),
    "gyro_noise_density": UnitKind("rad/s/Hz^0.5", "0.005 deg/s/Hz^0.5",
                                   "an angular-rate noise density"),
    "inertia": UnitKind("kg*m^2", "2.2 g*m^2", "a moment of inertia"),
    "angular_acceleration": UnitKind("rad/s^2", "0.01 deg/s^2", "an angular acceleration"),
    "voltage_per_angle": UnitKind("V/rad", "3.3 V/rad", "a gain in volts per radian"),
    "voltage_per_angle_time": UnitKind("V/rad/s", "0.7 V/(rad*s)",
                                       "a gain in volts per radian-second"),
}


_NUMBER_FIRST = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?(\s|\*|[a-zA-Z(/]|$)")


@cache
def _registry():
    import pint

    # The cached registry loads in ~0.3 s instead of ~1 s.
    try:
        return pint.UnitRegistry(cache_folder=":auto:")
    except Exception:  # pragma: no cover - read-only cache dir and the like
        return pint.UnitRegistry()


def to_si(text: str, kind: str) -> float:
    """Convert ``text`` (a number with a unit) to the SI unit of ``kind``.

    Parameters
    ----------
    text : str
        E.g. ``"68 mm"``; a bare number in a string is dimensionless.
    kind : str
        A key of :data:`UNITS`.

    Returns
    -------
    float
        The value in SI units.

    Raises
    ------
    UnitConversionError
        When the text is not a quantity, or has the wrong dimension; the message
        names both units.
    """
    import pint

    unit = UNITS[kind]
    text = text.strip()
    ureg = _registry()
    if not _NUMBER_FIRST.match(text):
        raise UnitConversionError(
            f"cannot read {text!r} as a quantity: it must start with a number;"
            f" expected {unit.description} such as {unit.example!r} or a number in {unit.si}"
        )
    try:
        quantity = ureg.Quantity(text)
    except Exception as exc:  # pint's parser raises many types on user text
        raise UnitConversionError(
            f"cannot read {text!r} as a quantity ({_short(exc)}); expected {unit.description}"
            f" such as {unit.example!r} or a number in {unit.si}"
        ) from None
    if not isinstance(quantity, ureg.Quantity):  # "3" parses to a plain number
        quantity = ureg.Quantity(float(quantity), "dimensionless")
    if quantity.dimensionless and kind not in ("dimensionless", "angle"):
        if str(quantity.units) == "dimensionless":
            raise UnitConversionError(
                f"{text!r} has no unit: write {unit.description} as a plain number in"
                f" {unit.si} or as a string with a unit, e.g. {unit.example!r}"
            )
    target = ureg.Unit(unit.si)
    try:
        value = quantity.to(target).magnitude
    except pint.errors.DimensionalityError:
        value = None
        if kind == "torque" and quantity.dimensionality == ureg.Unit("kg*m").dimensionality:
            # gravitational torque units: mass-force times length
            value = (quantity * ureg.standard_gravity).to(target).magnitude
        if value is None:
            raise UnitConversionError(
                f"{text!r} has units of {quantity.units:~} ({quantity.dimensionality}), "
                f"expected {unit.description} in {unit.si} ({target.dimensionality})"
                f", e.g. {unit.example!r}"
            ) from None
    value = float(value)
    if not math.isfinite(value):
        raise UnitConversionError(f"{text!r} is not a finite number")
    return value


def _short(exc: Exception) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text[:120]
