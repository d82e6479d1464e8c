"""Quantities with units in the parameter file and on the command line, converted to SI.

A value is either a plain number (already SI) or a string: **one number followed by one
unit expression**, e.g. ``"68 mm"``, ``"350 rpm"``, ``"110 oz*in"``, ``"10.3 mV/(rad/s)"``.

Grammar (checked here, before pint sees anything, so every string is read in bounded
time)::

    value    := number [" "] [unit]
    number   := [+-] digits [. digits] [e [+-] digits]       (one number, no arithmetic)
    unit     := factor ((" " | "*" | "/") factor)*  |  "/" factor ...
    factor   := name [("^" | "**") exponent]  |  "(" unit ")" [("^" | "**") exponent]
    exponent := [+-] digit [".5"]                            (|exponent| <= 4)

Juxtaposed numbers (``"11.1 V 2"``), separators (``","``, ``";"``), trailing text, powers of
powers (``"m^2^3"``, ``"9**9**9 m"``) and large exponents are refused.  Unit names are
pint's, plus ``rev``/``revolution`` (one turn, 2π rad).

**Kinds, not only dimensions.**  pint (like SI) treats the radian as dimensionless, which
makes ``"2.2 rad/s"`` and ``"2.2 Hz"`` the same number.  Here every unit's *angle exponent*
(the power of radian in its root units: 1 for ``rad``, ``deg``, ``rev``, ``rpm``; 0 for
``Hz``) is checked against the kind:

* a **frequency** (``Hz``, cycles per second) accepts ``Hz`` and converts an angular rate by
  2π: ``"2.2 rad/s"`` is 0.350 Hz, ``"21 rpm"`` is 0.35 Hz;
* an **angular speed** (``rad/s``) accepts ``rad/s``, ``deg/s``, ``rpm``, ``rev/s`` and refuses
  ``Hz`` (is it cycles or radians per second?) with a message saying what to write;
* a kind with radians (``V*s/rad``, ``N*m*s/rad``) accepts its unit with the angle written
  (``mV/(rad/s)``, ``V/rpm``) or left implicit as SI does (``V*s``: per radian);
* an angle unit where no angle belongs (``"30 rad"`` as a gear ratio) is refused.

Datasheets give torques in *gravitational* units (``oz*in``, ``kg*cm``): a mass times a
length.  Where a torque is expected and a mass times a length is given, the mass is read
as its weight under standard gravity (1 oz*in = 7.0616e-3 N*m).
"""

from __future__ import annotations

import math
import re
from decimal import Decimal
from fractions import Fraction
from functools import cache
from numbers import Rational
from typing import TYPE_CHECKING, SupportsFloat

if TYPE_CHECKING:
    import pint

__all__ = ["UnitKind", "UNITS", "to_si", "UnitConversionError", "MAX_TEXT", "parse_value"]

#: Longest accepted quantity string (characters).
MAX_TEXT = 120
#: Largest accepted |exponent| in a unit expression.
MAX_EXPONENT = 4


class UnitConversionError(ValueError):
    """A string could not be read as a quantity of the expected kind."""


class UnitKind:
    """One physical kind of value: its SI unit and a human example."""

    def __init__(self, si: str, example: str, description: str) -> None:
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
    "angular_velocity": UnitKind("rad/s", "350 rpm", "an angular speed"),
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
    "speed": UnitKind("m/s", "0.3 m/s", "a speed"),
    "voltage_per_angle_time": UnitKind("V/rad/s", "0.7 V/(rad*s)",
                                       "a gain in volts per radian-second"),
}

_ANGULAR_SPEED_UNITS = "rad/s, deg/s, rpm or rev/s"

_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]{1,4})?")
_TOKEN = re.compile(
    r"\s*(?:(?P<name>[^\W\d]\w*)|(?P<pow>\^|\*\*)|(?P<op>[*/])|(?P<lp>\()|(?P<rp>\))"
    r"|(?P<num>[+-]?[0-9][0-9.eE+-]*))"
)


@cache
def _registry() -> pint.UnitRegistry[float]:
    import pint

    # The cached registry loads in ~0.3 s instead of ~1 s.
    ureg: pint.UnitRegistry[float]
    try:
        ureg = pint.UnitRegistry(cache_folder=":auto:")
    except Exception:  # pragma: no cover - read-only cache dir and the like
        ureg = pint.UnitRegistry()
    if "rev" not in ureg:
        ureg.define("rev = revolution")
    return ureg


# --------------------------------------------------------------------------- grammar
class _Parser:
    """Recursive descent over the unit expression; yields (name, exponent) factors."""

    def __init__(self, text: str, whole: str) -> None:
        self.tokens = self._lex(text, whole)
        self.pos = 0
        self.whole = whole

    def _lex(self, text: str, whole: str) -> list[tuple[str, str]]:
        out: list[tuple[str, str]] = []
        i = 0
        while i < len(text):
            if text[i:].strip() == "":
                break
            m = _TOKEN.match(text, i)
            if m is None or m.end() == i:
                bad = text[i:].strip()[:1]
                raise _refuse(whole, f"unexpected {bad!r} in the unit (separators and"
                                     " trailing text are not accepted)")
            kind = m.lastgroup
            assert kind is not None  # every alternative of _TOKEN is a named group
            out.append((kind, m.group(kind)))
            i = m.end()
        return out

    def peek(self) -> tuple[str, str] | None:
        return self.tokens[self.pos] if self.pos < len(self.tokens) else None

    def _next_kind(self) -> str | None:
        tok = self.peek()
        return None if tok is None else tok[0]

    def take(self) -> tuple[str, str]:
        tok = self.tokens[self.pos]
        self.pos += 1
        return tok

    def parse(self) -> list[tuple[str, Fraction]]:
        if not self.tokens:
            return []
        factors = self.expr(depth=0)
        tok = self.peek()
        if tok is not None:
            raise _refuse(self.whole, self._unexpected(*tok))
        return factors

    def _unexpected(self, kind: str, text: str) -> str:
        if kind == "num":
            return (f"a second number {text!r}: write one number and one unit (pint would"
                    " multiply them)")
        if kind == "pow":
            return "a power of a power (or a power without a unit) is not accepted"
        return f"unexpected {text!r} in the unit"

    def expr(self, depth: int) -> list[tuple[str, Fraction]]:
        out: list[tuple[str, Fraction]] = []
        sign = 1
        if self.peek() is not None and self.peek() == ("op", "/"):
            self.take()
            sign = -1
        out += [(n, sign * e) for n, e in self.factor(depth)]
        while (tok := self.peek()) is not None:
            kind, text = tok
            if kind == "op":
                self.take()
                sign = -1 if text == "/" else 1
            elif kind in ("name", "lp"):
                sign = 1  # juxtaposed unit names multiply: "N m"
            else:
                break
            out += [(n, sign * e) for n, e in self.factor(depth)]
        return out

    def factor(self, depth: int) -> list[tuple[str, Fraction]]:
        tok = self.peek()
        if tok is None:
            raise _refuse(self.whole, "the unit ends with an operator")
        kind, text = tok
        if kind == "name":
            self.take()
            base = [(text, Fraction(1))]
            grouped = False
        elif kind == "lp":
            if depth >= 2:
                raise _refuse(self.whole, "parentheses nest too deep")
            self.take()
            base = self.expr(depth + 1)
            if self._next_kind() != "rp":
                raise _refuse(self.whole, "unbalanced parenthesis")
            self.take()
            grouped = True
        else:
            raise _refuse(self.whole, self._unexpected(kind, text))
        if self._next_kind() == "pow":
            self.take()
            exp = self._exponent()
            if grouped and any(e.denominator != 1 or abs(e) != 1 for _, e in base):
                raise _refuse(self.whole, "a power of a power is not accepted")
            base = [(n, e * exp) for n, e in base]
            if self._next_kind() == "pow":
                raise _refuse(self.whole, "a power of a power is not accepted")
        return base

    def _exponent(self) -> Fraction:
        tok = self.peek()
        if tok is None or tok[0] != "num":
            raise _refuse(self.whole, "a power needs a number exponent such as ^2 or ^0.5")
        self.take()
        text = tok[1]
        if not re.fullmatch(r"[+-]?[0-9](\.5|\.0)?", text):
            raise _refuse(self.whole, f"exponent {text!r} is not accepted (use a whole or"
                                      f" half number from -{MAX_EXPONENT} to {MAX_EXPONENT})")
        exp = Fraction(text)
        if abs(exp) > MAX_EXPONENT:
            raise _refuse(self.whole, f"exponent {text!r} is larger than {MAX_EXPONENT}")
        return exp


def _refuse(text: str, why: str) -> UnitConversionError:
    return UnitConversionError(f"cannot read {text!r}: {why}")


def parse_value(text: str) -> tuple[float, list[tuple[str, Fraction]]]:
    """Split ``text`` into its number and its unit factors ``[(name, exponent), ...]``.

    Checks the grammar only (no unit lookup).

    Raises
    ------
    UnitConversionError
    """
    if len(text) > MAX_TEXT:
        raise UnitConversionError(f"cannot read {text[:40]!r}...: longer than {MAX_TEXT}"
                                  " characters; write one number and one unit")
    stripped = text.strip()
    m = _NUMBER.match(stripped)
    if m is None:
        raise _refuse(stripped, "it must start with a number (one number, then one unit)")
    value = float(m.group(0))
    rest = stripped[m.end():]
    if rest[:1].isalnum() and rest[:1].isdigit():  # pragma: no cover - regex is greedy
        raise _refuse(stripped, "a second number")
    if rest.lstrip()[:1] in ("*", "^") or rest.lstrip().startswith("**"):
        raise _refuse(stripped, "one number and one unit expression: arithmetic"
                                " (*, **, ^ on the number) is not accepted")
    factors = _Parser(rest, stripped).parse()
    return value, factors


# --------------------------------------------------------------------------- conversion
def _roots(factors: list[tuple[str, Fraction]], text: str
           ) -> tuple[float, dict[str, Fraction]]:
    """(factor to root units, {root unit: exponent}, names) of a parsed unit."""
    ureg = _registry()
    scale = 1.0
    dims: dict[str, Fraction] = {}
    for name, exp in factors:
        try:
            unit_scale, root = ureg.get_root_units(name)
        except Exception:
            raise _refuse(text, f"{name!r} is not a known unit") from None
        scale *= _real(unit_scale) ** float(exp)
        for root_name, root_exp in root._units.items():
            dims[root_name] = dims.get(root_name, Fraction(0)) + _exact(root_exp) * exp
    return scale, {k: v for k, v in dims.items() if v != 0}


def _real(value: object) -> float:
    """A scale factor from pint as a float (pint types it as any scalar, complex included)."""
    if not isinstance(value, SupportsFloat):
        raise TypeError(f"not a real number: {value!r}")
    return float(value)


def _exact(value: object) -> Fraction:
    """An exponent from pint as an exact fraction (``0.5`` is ``1/2``)."""
    if isinstance(value, (Rational, float, Decimal)):
        return Fraction(value)
    return Fraction(_real(value))


def _is_hertz_like(name: str) -> bool:
    ureg = _registry()
    _, root = ureg.get_root_units(name)
    return dict(root._units) == {"second": -1}


def _angle_names(factors: list[tuple[str, Fraction]]) -> list[str]:
    """The unit names in ``factors`` that carry an angle (rad, deg, rpm, rev, ...)."""
    ureg = _registry()
    return list(dict.fromkeys(n for n, _ in factors
                              if "radian" in ureg.get_root_units(n)[1]._units))


def _show_units(factors: list[tuple[str, Fraction]]) -> str:
    if not factors:
        return "no unit"
    return "*".join(n if e == 1 else f"{n}^{e}" for n, e in factors)


_DIMENSION = {"meter": "[length]", "gram": "[mass]", "second": "[time]", "ampere": "[current]",
              "kelvin": "[temperature]", "mole": "[substance]", "candela": "[luminosity]",
              "radian": "[angle]"}


def _dims_text(dims: dict[str, Fraction]) -> str:
    if not dims:
        return "dimensionless"
    parts = []
    for k, v in sorted(dims.items(), key=lambda kv: (kv[1] < 0, kv[0])):
        name = _DIMENSION.get(k, k)
        parts.append(name if v == 1 else f"{name}^{v}")
    return " * ".join(parts)


def to_si(text: str, kind: str) -> float:
    """Convert ``text`` (a number with a unit) to the SI unit of ``kind``.

    Parameters
    ----------
    text : str
        E.g. ``"68 mm"``; a bare number in a string is dimensionless (accepted for
        dimensionless values and angles, in rad).
    kind : str
        A key of :data:`UNITS`.

    Returns
    -------
    float
        The finite value in SI units.

    Raises
    ------
    UnitConversionError
        When the text breaks the grammar, names an unknown unit, has the wrong
        dimension or angle kind, or overflows; the message says what is accepted.
    """
    unit = UNITS[kind]
    expect = f"expected {unit.description} such as {unit.example!r} or a number in {unit.si}"
    value, factors = parse_value(text)
    shown = text.strip()
    scale, dims = _roots(factors, shown)
    t_scale, t_dims = _roots(_target_factors(kind), unit.si)
    angle = dims.pop("radian", Fraction(0))
    t_angle = t_dims.pop("radian", Fraction(0))
    if not factors and kind not in ("dimensionless", "angle"):
        raise UnitConversionError(
            f"{shown!r} has no unit: write {unit.description} as a plain number in"
            f" {unit.si} or as a string with a unit, e.g. {unit.example!r}")
    gravitational = False
    if dims != t_dims:
        if kind == "torque" and dims == {"gram": 1, "meter": 1}:
            gravitational = True  # oz*in, kg*cm: a weight times a length
        else:
            raise UnitConversionError(
                f"{shown!r} has units of {_show_units(factors)} ({_dims_text(dims)}), expected"
                f" {unit.description} in {unit.si} ({_dims_text(t_dims)}), e.g. {unit.example!r}")
    extra = 1.0
    if angle == 0 and (named := _angle_names(factors)):
        # "350 rpm/rad", "2 rad/s/rad": an angle written, then divided away
        raise UnitConversionError(
            f"{shown!r} has units of {_show_units(factors)}: its angle units"
            f" ({', '.join(named)}) cancel, leaving no angle where {unit.description} in"
            f" {unit.si} is expected; {expect}")
    if angle != t_angle:
        if kind == "frequency" and angle == 1:
            extra = 1.0 / (2.0 * math.pi)  # an angular rate as a frequency: cycles = rad / 2π
        elif angle == 0 and t_angle != 0:
            if any(_is_hertz_like(n) for n, _ in factors):
                raise UnitConversionError(
                    f"{shown!r}: Hz is a frequency (cycles per second), not accepted for"
                    f" {unit.description}; write the angle explicitly ({_ANGULAR_SPEED_UNITS}:"
                    f" 1 Hz of rotation is '1 rev/s' = '60 rpm'), {expect}")
            # the radian left implicit, as in SI: "V*s" per radian
        else:
            what = "an angle unit" if angle else "no angle unit"
            raise UnitConversionError(
                f"{shown!r} has {what} ({_show_units(factors)}) where {unit.description} in"
                f" {unit.si} is expected; {expect}")
    out = value * (scale / t_scale) * extra * (9.80665 if gravitational else 1.0)
    if not math.isfinite(out):
        raise UnitConversionError(f"{shown!r} is too large: not a finite number in {unit.si}")
    return float(out)


@cache
def _target_factors(kind: str) -> list[tuple[str, Fraction]]:
    si = UNITS[kind].si
    if si == "dimensionless":
        return []
    return parse_value("1 " + si)[1]

