"""Quantities with units in the parameter file and on the command line, converted to SI.

A value is either a plain number (already SI) or a string: **one number followed by one
unit expression**, e.g. ``"68 mm"``, ``"350 rpm"``, ``"110 oz*in"``, ``"10.3 mV/(rad/s)"``.

Grammar (checked here, before pint sees anything, so every string is read in bounded
time)::

    value    := number [" "] [unit]
    number   := [+-] digits [. digits] [e [+-] digits]       (one number, no arithmetic)
    unit     := factor ((" " | "*" | "/") factor)*  |  ["1"] "/" factor ...
    factor   := primary [("^" | "**") exponent]
    primary  := name  |  "(" unit ")"  |  "√" primary  |  "sqrt(" unit ")"
    exponent := [+-] digit [".5"]                            (|exponent| <= 4)

Juxtaposed numbers (``"11.1 V 2"``), separators (``","``, ``";"``), trailing text, powers of
powers (``"m^2^3"``, ``"9**9**9 m"``) and large exponents are refused.  Unit names are
pint's (case matters: ``mA`` is a milliampere, ``MA`` a megaampere), plus ``rev``/``revolution``
(one turn, 2π rad).

**Spellings people write** (datasheets, forums) are read before the grammar, each as exactly
one meaning:

* products: ``N·m``, ``N⋅m``, ``kg.cm``, ``kg-cm``, ``oz-in``, ``oz.in`` (a ``.`` or ``-``
  between two unit names multiplies); superscripts ``m/s²``, ``min⁻¹``; ``min-1`` (a ``-`` and
  one digit after a unit name: a negative power);
* compound names: ``Nm``, ``mNm``, ``Ncm``, ``Nmm``, ``Nms`` (newton metre, not pint's
  textile "number metre"), ``dps``/``DPS``/``mdps`` (degrees per second), ``RPM``/``Rpm``,
  ``RPS``, ``Ohm``/``mOhm``/``kOhm``/``MOhm``; ``r`` before ``/`` is a revolution
  (``r/min``); ``°`` is a degree (``°/s``);
* roots: ``√Hz``, ``sqrt(Hz)``, ``rtHz`` are ``Hz^0.5``; ``µ``, ``μ`` and ``u`` are micro;
* ``1/min`` (``/min``, ``min^-1``) as an angular speed is revolutions per minute (motor
  datasheets' n in 1/min); ``1/s`` there is refused (radians or turns per second?);
* ``g`` with a prefix (``g``, ``mg``, ``µg``, ``ug``) where an acceleration is expected
  (``16 g``, ``90 µg/√Hz``) is standard gravity, elsewhere a gram.

Other upper-case spellings are not folded to lower case: ``MV``, ``Ms``, ``MA`` keep their SI
meaning (and the parameter file's plausibility check catches a mega- where a milli- was meant).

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

A gear ratio may be written ``"30:1"`` or ``"1:30"`` (:func:`parse_ratio`): the reduction,
30 either way.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from decimal import Decimal
from fractions import Fraction
from functools import cache
from numbers import Rational
from typing import TYPE_CHECKING, SupportsFloat

if TYPE_CHECKING:
    import pint

__all__ = ["UnitKind", "UNITS", "to_si", "UnitConversionError", "MAX_TEXT", "parse_value",
           "parse_ratio", "likely_intent"]

#: Longest accepted quantity string (characters).
MAX_TEXT = 120
#: Largest accepted |exponent| in a unit expression.
MAX_EXPONENT = 4


class UnitConversionError(ValueError):
    """A string could not be read as a quantity of the expected kind."""


class UnitKind:
    """One physical kind of value: its SI unit, human examples and its name in words."""

    def __init__(self, si: str, example: str, description: str, *more: str) -> None:
        self.si = si
        self.example = example
        #: ``example`` and further spellings, for messages ("e.g. 0.5 N*m or 70 oz*in")
        self.examples: tuple[str, ...] = (example, *more)
        self.description = description

    def __repr__(self) -> str:  # pragma: no cover - debugging aid
        return f"UnitKind({self.si!r})"


UNITS: dict[str, UnitKind] = {
    "dimensionless": UnitKind("dimensionless", "0.1", "a number"),
    "length": UnitKind("m", "68 mm", "a length", "2.7 in"),
    "mass": UnitKind("kg", "456 g", "a mass", "1.2 kg"),
    "time": UnitKind("s", "10 ms", "a time", "0.01 s"),
    "angle": UnitKind("rad", "5 deg", "an angle", "0.1 rad"),
    "angular_velocity": UnitKind("rad/s", "350 rpm", "an angular speed", "250 deg/s"),
    "frequency": UnitKind("Hz", "0.35 Hz", "a frequency", "1 kHz"),
    "voltage": UnitKind("V", "11.1 V", "a voltage", "500 mV"),
    "current": UnitKind("A", "300 mA", "a current", "5 A"),
    "resistance": UnitKind("ohm", "2.4 ohm", "a resistance", "150 mohm"),
    "torque": UnitKind("N*m", "0.5 N*m", "a torque", "70 oz*in"),
    "torque_constant": UnitKind("N*m/A", "5.2 mN*m/A", "a torque constant", "0.02 N*m/A"),
    "back_emf_constant": UnitKind("V*s/rad", "10.3 mV/(rad/s)", "a back-EMF constant",
                                  "1.1 mV/rpm"),
    "rotational_damping": UnitKind("N*m*s/rad", "0.025 N*m*s/rad",
                                   "a rotational viscous friction"),
    "acceleration": UnitKind("m/s^2", "16 g0", "an acceleration", "9.81 m/s^2"),
    "accel_noise_density": UnitKind("m/s^2/Hz^0.5", "400 ug/sqrt(Hz)",
                                    "an acceleration noise density", "400e-6 g0/Hz^0.5"),
    "gyro_noise_density": UnitKind("rad/s/Hz^0.5", "0.005 dps/sqrt(Hz)",
                                   "an angular-rate noise density", "0.005 deg/s/Hz^0.5"),
    "inertia": UnitKind("kg*m^2", "2.2 g*m^2", "a moment of inertia", "1.6e-8 kg*m^2"),
    "voltage_noise_density": UnitKind("V/Hz^0.5", "0.018 V/sqrt(Hz)",
                                      "a voltage noise density", "18 mV/Hz^0.5"),
    "torque_noise_density": UnitKind("N*m/Hz^0.5", "2 mN*m/sqrt(Hz)",
                                     "a torque noise density", "0.002 N*m/Hz^0.5"),
    "rate_random_walk": UnitKind("rad/s/s^0.5", "1e-4 rad/s/sqrt(s)",
                                 "an angular-rate random walk", "0.0057 deg/s/sqrt(s)"),
    "angular_acceleration": UnitKind("rad/s^2", "0.01 deg/s^2", "an angular acceleration",
                                     "4 rad/s^2"),
    "voltage_per_angle": UnitKind("V/rad", "3.3 V/rad", "a gain in volts per radian",
                                  "0.06 V/deg"),
    "speed": UnitKind("m/s", "0.3 m/s", "a speed", "30 cm/s"),
    "voltage_per_angle_time": UnitKind("V/rad/s", "0.7 V/(rad*s)",
                                       "a gain in volts per radian-second"),
}

_ANGULAR_SPEED_UNITS = "rad/s, deg/s, rpm or rev/s"

_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]{1,4})?")
_TOKEN = re.compile(
    r"\s*(?:(?P<name>[^\W\d]\w*)|(?P<root>√)|(?P<pow>\^|\*\*)|(?P<op>[*/])|(?P<lp>\()"
    r"|(?P<rp>\))|(?P<num>[+-]?[0-9][0-9.eE+-]*))"
)

# ------------------------------------------------------------------ spellings people write
#: Characters read as a product of units (middle dot, dot operator, bullet operator, times).
_PRODUCT_SIGNS = str.maketrans({"·": "*", "⋅": "*", "∙": "*", "×": "*"})
_SUPERSCRIPT = str.maketrans("⁰¹²³⁴⁵⁶⁷⁸⁹⁻⁺", "0123456789-+")
_SUPERSCRIPT_RUN = re.compile(r"[⁻⁺]?[⁰¹²³⁴⁵⁶⁷⁸⁹]+")
_LETTER = r"[^\W\d_]"
#: ``kg.cm``, ``oz-in``: a dot or hyphen between two unit names is a product
_JOINED = re.compile(rf"(?<={_LETTER})[.\-](?={_LETTER})")
#: ``min-1``, ``s-2``: a hyphen and one digit right after a unit name is a negative power
_NEGATIVE_POWER = re.compile(rf"(?<={_LETTER})-(?=[0-9](?![0-9.]))")
#: ``1/min``: a leading "1/" is a reciprocal, not a second number
_RECIPROCAL = re.compile(r"^\s*1\s*/")


def _name_table() -> dict[str, tuple[tuple[str, Fraction], ...]]:
    one, half = Fraction(1), Fraction(1, 2)
    table: dict[str, tuple[tuple[str, Fraction], ...]] = {
        "RPM": (("rpm", one),), "Rpm": (("rpm", one),), "RPS": (("rps", one),),
        "dps": (("deg", one), ("s", -one)), "DPS": (("deg", one), ("s", -one)),
        "mdps": (("mdeg", one), ("s", -one)),
        "rtHz": (("Hz", half),),
        "Ohm": (("ohm", one),), "Ohms": (("ohm", one),), "mOhm": (("mohm", one),),
        "kOhm": (("kohm", one),), "MOhm": (("Mohm", one),),
    }
    # torques written as one word; pint would read "Nm" as the textile "number metre" (m/g)
    for prefix in ("", "m", "u", "µ", "μ", "k"):
        for length in ("m", "cm", "mm"):
            table[f"{prefix}N{length}"] = ((f"{prefix}N", one), (length, one))
        table[f"{prefix}Nms"] = ((f"{prefix}N", one), ("m", one), ("s", one))
    return table


#: Unit words read as pint factors (exact, case-sensitive: ``RPM`` yes, ``MA`` stays mega).
NAMES = _name_table()
#: Where an acceleration is expected, ``g`` (with a prefix) is standard gravity, not a gram.
_GRAVITY_KINDS = ("acceleration", "accel_noise_density")
_AS_GRAVITY = {"g": "g0", "mg": "mg0", "ug": "ug0", "µg": "µg0", "μg": "μg0"}


def _respell(rest: str) -> str:
    """The unit part with the spellings above rewritten into the grammar (linear time)."""
    rest = rest.translate(_PRODUCT_SIGNS).replace("°", " deg ")
    rest = _SUPERSCRIPT_RUN.sub(lambda m: "^" + m.group(0).translate(_SUPERSCRIPT), rest)
    rest = _JOINED.sub("*", rest)
    rest = _NEGATIVE_POWER.sub("^-", rest)
    return _RECIPROCAL.sub("/", rest)


@cache
def _registry() -> pint.UnitRegistry[float]:
    import sys

    # pint.compat looks for dask (find_spec, then an import: 0.7 s) whenever it is installed
    # (balbot[distributed]); a None entry answers "not installed" and is removed at once
    hidden = "pint" not in sys.modules and "dask" not in sys.modules
    if hidden:
        sys.modules["dask"] = None  # type: ignore[assignment]
    try:
        import pint
    finally:
        if hidden:
            del sys.modules["dask"]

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
            elif kind in ("name", "lp", "root"):
                sign = 1  # juxtaposed unit names multiply: "N m"
            else:
                break
            out += [(n, sign * e) for n, e in self.factor(depth)]
        return out

    def factor(self, depth: int) -> list[tuple[str, Fraction]]:
        start = self.peek()
        base, grouped = self.primary(depth)
        if self._next_kind() == "pow":
            if start is not None and start[1] in NAMES and len(NAMES[start[1]]) > 1:
                raise _refuse(self.whole, f"a power of {start[1]!r} is ambiguous: write its"
                                          " units out (e.g. N*m^2)")
            self.take()
            exp = self._exponent()
            if grouped and any(e.denominator != 1 or abs(e) != 1 for _, e in base):
                raise _refuse(self.whole, "a power of a power is not accepted")
            base = [(n, e * exp) for n, e in base]
            if self._next_kind() == "pow":
                raise _refuse(self.whole, "a power of a power is not accepted")
        return base

    def primary(self, depth: int) -> tuple[list[tuple[str, Fraction]], bool]:
        """(factors, grouped): a name, a parenthesised unit or a square root of either."""
        tok = self.peek()
        if tok is None:
            raise _refuse(self.whole, "the unit ends with an operator")
        kind, text = tok
        if kind == "name" and text == "sqrt" and self.pos + 1 < len(self.tokens) \
                and self.tokens[self.pos + 1][0] == "lp":
            self.take()
            return self._root(self.primary(depth)[0]), True
        if kind == "root":
            self.take()
            return self._root(self.primary(depth)[0]), True
        if kind == "name":
            self.take()
            if text == "r" and self.peek() == ("op", "/"):
                return [("rev", Fraction(1))], False  # "r/min": revolutions
            if text in NAMES:
                named = list(NAMES[text])
                return named, len(named) > 1 or named[0][1] != 1
            return [(text, Fraction(1))], False
        if kind == "lp":
            if depth >= 2:
                raise _refuse(self.whole, "parentheses nest too deep")
            self.take()
            base = self.expr(depth + 1)
            if self._next_kind() != "rp":
                raise _refuse(self.whole, "unbalanced parenthesis")
            self.take()
            return base, True
        raise _refuse(self.whole, self._unexpected(kind, text))

    def _root(self, base: list[tuple[str, Fraction]]) -> list[tuple[str, Fraction]]:
        """The square root of a primary (``√Hz``, ``sqrt(m/s)``); of a power: refused."""
        if any(e.denominator != 1 or abs(e) != 1 for _, e in base):
            raise _refuse(self.whole, "a root of a power is not accepted")
        return [(n, e / 2) for n, e in base]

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

    Checks the grammar only (no unit lookup); the spellings of the module docstring are
    rewritten first (``"0.5 Nm"`` gives ``[("N", 1), ("m", 1)]``).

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
    factors = _Parser(_respell(rest), stripped).parse()
    return value, factors


_RATIO = re.compile(r"\s*([0-9]+(?:\.[0-9]*)?|\.[0-9]+)\s*:\s*([0-9]+(?:\.[0-9]*)?|\.[0-9]+)\s*")


def parse_ratio(text: str) -> float | None:
    """A gear ratio written ``"30:1"`` or ``"1:30"``: the reduction (30 either way), or
    ``None`` when ``text`` is not of the form ``a:b``.

    Both orders name the same gearbox (motor turns : wheel turns or the reverse), so the
    larger over the smaller is returned: a ratio is never below 1.

    Raises
    ------
    UnitConversionError
        For ``"0:30"`` and the like.
    """
    m = _RATIO.fullmatch(text) if len(text) <= MAX_TEXT else None
    if m is None:
        return None
    a, b = float(m.group(1)), float(m.group(2))
    if not (a > 0 and b > 0):
        raise UnitConversionError(f"cannot read {text.strip()!r}: both sides of a ratio must"
                                  " be greater than 0")
    return max(a, b) / min(a, b)


# --------------------------------------------------------------------------- conversion
def _roots(factors: list[tuple[str, Fraction]], text: str
           ) -> tuple[float, dict[str, Fraction]]:
    """(factor to root units, {root unit: exponent}) of a parsed unit."""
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


def _power(e: Fraction) -> str:
    """An exponent as written in the grammar: ``2``, ``-1``, ``0.5``."""
    return str(e) if e.denominator == 1 else f"{float(e):g}"


def _show_units(factors: list[tuple[str, Fraction]]) -> str:
    if not factors:
        return "no unit"
    return "*".join(n if e == 1 else f"{n}^{_power(e)}" for n, e in factors)


#: Root units (pint's) in SI symbols, for the rare dimension no kind has a word for.
_SI_SYMBOL = {"meter": "m", "gram": "kg", "second": "s", "ampere": "A", "kelvin": "K",
              "mole": "mol", "candela": "cd", "radian": "rad"}

#: Quantities that are no kind of the parameter file but that a slip produces, in words.
_OTHER_WORDS = {"N": "a force", "W": "a power", "m^2": "an area", "m^3": "a volume",
                "C": "an electric charge", "F": "a capacitance", "H": "an inductance",
                "kg*m": "a mass times a length (a torque in weight units, as in oz*in)",
                "kg/m^3": "a density", "K": "a temperature", "mol": "an amount of substance"}


def _dims_key(dims: dict[str, Fraction]) -> frozenset[tuple[str, Fraction]]:
    return frozenset(dims.items())


@cache
def _words_table() -> dict[frozenset[tuple[str, Fraction]], str]:
    """{root dimensions with the radian: the kind in words}, first kind of :data:`UNITS` first."""
    table: dict[frozenset[tuple[str, Fraction]], str] = {}
    for kind, unit in UNITS.items():
        key = _dims_key(_roots(_target_factors(kind), unit.si)[1])
        table.setdefault(key, "a plain number" if kind == "dimensionless" else unit.description)
    for si, words in _OTHER_WORDS.items():
        table.setdefault(_dims_key(_roots(parse_value("1 " + si)[1], si)[1]), words)
    return table


def _in_words(dims: dict[str, Fraction], angle: Fraction) -> str:
    """What a unit measures, in words: ``"a length"``, ``"an angular speed"``."""
    table = _words_table()
    full = dict(dims, radian=angle) if angle else dict(dims)
    if (words := table.get(_dims_key(full))) is not None:
        return words
    if angle and (words := table.get(_dims_key(dims))) is not None:
        return f"{words} {'times' if angle > 0 else 'per'} an angle"
    parts = [(_SI_SYMBOL.get(k, k), v) for k, v in sorted(full.items(), key=lambda kv: kv[0])]
    shown = "*".join(s if v == 1 else f"{s}^{_power(v)}" for s, v in parts if v > 0) or "1"
    below = [s if v == -1 else f"{s}^{_power(-v)}" for s, v in parts if v < 0]
    if below:
        shown += "/" + (below[0] if len(below) == 1 else "(" + "*".join(below) + ")")
    return f"none of the quantities of a robot file (units of {shown})"


def _in_words_gravity(factors: list[tuple[str, Fraction]], dims: dict[str, Fraction],
                      angle: Fraction) -> str:
    """:func:`_in_words`, or, when a ``g`` read as gravity names a kind (``"90 µg/√Hz"`` where
    a gyro's noise density is expected), that kind."""
    words = _in_words(dims, angle)
    grams = [n for n, _ in factors if n in _AS_GRAVITY]
    if grams and words.startswith("none"):
        as_gravity = [(_AS_GRAVITY.get(n, n), e) for n, e in factors]
        g_dims = _roots(as_gravity, "")[1]
        g_angle = g_dims.pop("radian", Fraction(0))
        if not (g_words := _in_words(g_dims, g_angle)).startswith("none"):
            return f"{g_words} (reading {grams[0]} as {_AS_GRAVITY[grams[0]]}, g0 standard gravity)"
    return words


def _expected(kind: str) -> str:
    """``"a torque, e.g. 0.5 N*m or 70 oz*in, or a plain number in N*m"``."""
    unit = UNITS[kind]
    plain = "" if unit.si == "dimensionless" else f", or a plain number in {unit.si}"
    return f"{unit.description}, e.g. {' or '.join(unit.examples)}{plain}"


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
        dimension or angle kind, or overflows; the message names the kind expected in
        words with examples and what the text is instead.
    """
    unit = UNITS[kind]
    expect = f"expected {_expected(kind)}"
    value, factors = parse_value(text)
    literal = _NUMBER.match(text.strip())
    if kind in _GRAVITY_KINDS:  # "16 g", "90 µg/√Hz": standard gravity, not grams
        factors = [(_AS_GRAVITY.get(n, n), e) for n, e in factors]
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
                f"{shown!r} has units of {_show_units(factors)}, which is"
                f" {_in_words_gravity(factors, dims, angle)}; {expect}")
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
        elif kind == "angular_velocity" and angle == 0:
            if any(_is_hertz_like(n) for n, _ in factors):
                raise UnitConversionError(
                    f"{shown!r}: Hz is a frequency (cycles per second), not accepted for"
                    f" {unit.description}; write the angle explicitly ({_ANGULAR_SPEED_UNITS}:"
                    f" 1 Hz of rotation is '1 rev/s' = '60 rpm'), {expect}")
            if len(factors) == 1 and factors[0][1] == -1 and math.isclose(scale, 1 / 60):
                extra = 2.0 * math.pi  # "1/min", "min^-1": a datasheet's turns per minute
            else:
                raise UnitConversionError(
                    f"{shown!r} has no angle: is it radians or turns per"
                    f" {_show_units([(n, -e) for n, e in factors])}? write the angle"
                    f" ({_ANGULAR_SPEED_UNITS}; '1/min' is read as rpm), {expect}")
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
                f"{shown!r} has {what} ({_show_units(factors)}), which is"
                f" {_in_words(dims, angle)}; {expect}")
    ratio = scale / t_scale
    decade = round(math.log10(ratio)) if ratio > 0.0 and extra == 1.0 \
        and not gravitational else None
    if literal is not None and decade is not None \
            and math.isclose(ratio, 10.0 ** decade, rel_tol=1e-12):
        # a decimal prefix (mm, mHz, kV, uA): the written decimal shifted exactly, rounded
        # once ("350 mHz" is 0.35, not 350 * 0.001 = 0.35000000000000003)
        out = float(Decimal(literal.group(0)).scaleb(decade))
    else:
        out = value * ratio * extra * (9.80665 if gravitational else 1.0)
    if not math.isfinite(out):
        raise UnitConversionError(f"{shown!r} is too large: not a finite number in {unit.si}")
    return float(out)


@cache
def _target_factors(kind: str) -> list[tuple[str, Fraction]]:
    si = UNITS[kind].si
    if si == "dimensionless":
        return []
    return parse_value("1 " + si)[1]


# --------------------------------------------------------------------------- likely intent
#: Units a value of each kind is usually written in, tried (in order) on the number as
#: written when its value is implausible: ``34`` as a wheel radius was probably ``34 mm``.
COMMON_UNITS: dict[str, tuple[str, ...]] = {
    "length": ("mm", "cm", "m"),
    "mass": ("g", "kg"),
    "time": ("ms", "us", "s"),
    "angle": ("deg", "rad"),
    "angular_velocity": ("rpm", "deg/s", "rad/s"),
    "frequency": ("Hz", "kHz", "MHz"),
    "voltage": ("V", "mV"),
    "current": ("mA", "A"),
    "resistance": ("ohm", "mohm", "kohm"),
    "torque": ("mN*m", "N*m", "oz*in"),
    "torque_constant": ("mN*m/A", "N*m/A"),
    "back_emf_constant": ("mV/rpm", "mV/(rad/s)", "V*s/rad"),
    "rotational_damping": ("N*m*s/rad", "mN*m*s/rad"),
    "acceleration": ("g0", "m/s^2"),
    "accel_noise_density": ("ug/sqrt(Hz)", "g0/sqrt(Hz)"),
    "gyro_noise_density": ("dps/sqrt(Hz)", "mdps/sqrt(Hz)"),
    "inertia": ("g*cm^2", "g*mm^2", "kg*m^2"),
    "voltage_noise_density": ("V/sqrt(Hz)", "mV/sqrt(Hz)"),
    "torque_noise_density": ("N*m/sqrt(Hz)", "mN*m/sqrt(Hz)"),
    "rate_random_walk": ("rad/s/sqrt(s)", "deg/s/sqrt(s)"),
    "angular_acceleration": ("deg/s^2", "rad/s^2"),
    "voltage_per_angle": ("V/rad", "V/deg"),
    "speed": ("m/s", "cm/s", "mm/s"),
    "voltage_per_angle_time": ("V/(rad*s)",),
}

_NAME_WORD = re.compile(r"(?<!\w)([^\W\d]\w*)")


def _unit_in_words(name: str) -> str | None:
    """``"MA"`` as ``"a megaampere"`` (pint's long name), ``None`` if pint does not know it."""
    try:
        long = str(_registry().get_name(name))
    except Exception:  # noqa: BLE001 - any unknown name
        return None
    return f"{'an' if long[:1] in 'aeiou' else 'a'} {long}"


def likely_intent(written: str | float, kind: str, plausible: Callable[[float], bool]
                  ) -> tuple[str, str] | None:
    """A respelling of an implausible value that makes it plausible, and why.

    Tried in order: the case of one unit's prefix swapped (``"2800 MA"`` -> ``"2800 mA"``,
    with why ``"MA is a megaampere"``; ``"16 mHz"`` -> ``"16 MHz"``), then the number as
    written in each of :data:`COMMON_UNITS` of the kind (``34`` -> ``"34 mm"``).

    Returns
    -------
    (str, str) or None
        ``(respelled text, why)``; ``why`` may be empty.  ``None`` when nothing fits.
    """
    def fits(text: str) -> bool:
        try:
            return plausible(to_si(text, kind))
        except UnitConversionError:
            return False

    text = written.strip() if isinstance(written, str) else repr(float(written))
    m = _NUMBER.match(text)
    if m is None:
        return None
    number, rest = m.group(0), text[m.end():]
    if isinstance(written, (int, float)):
        number = f"{float(written):g}".replace("e+0", "e").replace("e+", "e")
    for word in _NAME_WORD.finditer(rest):
        name = word.group(1)
        swapped = name[:1].swapcase() + name[1:]
        if swapped == name or name in NAMES or swapped in NAMES:
            continue
        candidate = number + rest[:word.start()] + swapped + rest[word.end():]
        if fits(candidate):
            why = _unit_in_words(name)
            return candidate, (f"{name} is {why}" if why else "")
    for unit in COMMON_UNITS.get(kind, ()):
        candidate = f"{number} {unit}"
        if candidate.replace(" ", "") != text.replace(" ", "") and fits(candidate):
            return candidate, ""
    return None
