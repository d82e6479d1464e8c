"""Quantity strings: kinds (2π-safe), the strict grammar, bounded time.

The oracle is this file's own conversion table (exact definitions: 1 in = 25.4 mm,
1 oz = 28.349523125 g, g0 = 9.80665 m/s^2, 1 rev = 2π rad), not pint.
"""

from __future__ import annotations

import math
import time

import pytest
from conftest import assert_close
from hypothesis import given, settings
from hypothesis import strategies as st

from balbot_cli.robot.units import UnitConversionError, to_si

TWO_PI = 2.0 * math.pi
OZ_IN_NM = 28.349523125e-3 * 9.80665 * 25.4e-3

# unit string -> (kind it is a unit of, factor to that kind's SI unit)
TABLE: dict[str, tuple[str, float]] = {
    "m": ("length", 1.0), "mm": ("length", 1e-3), "cm": ("length", 1e-2),
    "in": ("length", 25.4e-3), "km": ("length", 1e3),
    "kg": ("mass", 1.0), "g": ("mass", 1e-3), "oz": ("mass", 28.349523125e-3),
    "s": ("time", 1.0), "ms": ("time", 1e-3), "us": ("time", 1e-6), "min": ("time", 60.0),
    "rad": ("angle", 1.0), "deg": ("angle", math.pi / 180), "rev": ("angle", TWO_PI),
    "revolution": ("angle", TWO_PI),
    "rad/s": ("angular_velocity", 1.0), "deg/s": ("angular_velocity", math.pi / 180),
    "rpm": ("angular_velocity", TWO_PI / 60), "rev/s": ("angular_velocity", TWO_PI),
    "rev/min": ("angular_velocity", TWO_PI / 60),
    "Hz": ("frequency", 1.0), "kHz": ("frequency", 1e3), "/s": ("frequency", 1.0),
    "1/min": ("frequency", 1 / 60), "min^-1": ("frequency", 1 / 60),
    "V": ("voltage", 1.0), "mV": ("voltage", 1e-3),
    "A": ("current", 1.0), "mA": ("current", 1e-3),
    "ohm": ("resistance", 1.0), "kohm": ("resistance", 1e3),
    "N*m": ("torque", 1.0), "mN*m": ("torque", 1e-3), "oz*in": ("torque", OZ_IN_NM),
    "kg*cm": ("torque", 9.80665e-2), "N m": ("torque", 1.0),
    "N*m/A": ("torque_constant", 1.0), "mN*m/A": ("torque_constant", 1e-3),
    "V*s/rad": ("back_emf_constant", 1.0), "mV/(rad/s)": ("back_emf_constant", 1e-3),
    "V/rpm": ("back_emf_constant", 60 / TWO_PI), "V*s": ("back_emf_constant", 1.0),
    "N*m*s/rad": ("rotational_damping", 1.0),
    "m/s^2": ("acceleration", 1.0), "g0": ("acceleration", 9.80665),
    "kg*m^2": ("inertia", 1.0), "g*m^2": ("inertia", 1e-3), "g*cm^2": ("inertia", 1e-7),
    "g0/Hz^0.5": ("accel_noise_density", 9.80665),
    "deg/s/Hz^0.5": ("gyro_noise_density", math.pi / 180),
}
KINDS = sorted({k for k, _ in TABLE.values()} | {"dimensionless"})


def expected(unit: str, kind: str) -> float | None:
    """Factor from ``unit`` to the SI unit of ``kind``, or None when it must be refused."""
    own, factor = TABLE[unit]
    if own == kind:
        return factor
    if kind == "frequency" and own == "angular_velocity":
        return factor / TWO_PI  # cycles per second
    if kind == "angular_velocity" and own == "frequency" and "min" in unit:
        return TWO_PI / 60  # a datasheet's speed in 1/min: revolutions per minute
    if kind == "acceleration" and unit == "g":
        return 9.80665  # "16 g" where an acceleration is expected: standard gravity
    # V*s = N*m/A: k_t [N*m/A] and k_e [V*s/rad] are the same SI quantity, the radian implicit
    if {own, kind} == {"torque_constant", "back_emf_constant"} and "rad" not in unit \
            and "rpm" not in unit:
        return factor
    return None


@pytest.mark.parametrize(
    ("text", "kind", "value"),
    [
        ("2.2 rad/s", "frequency", 2.2 / TWO_PI),  # the case: 0.350 Hz, not 2.2 Hz
        ("21 rpm", "frequency", 0.35),
        ("5.833 rev/s", "angular_velocity", 5.833 * TWO_PI),
        ("350 rpm", "angular_velocity", 350 * TWO_PI / 60),
        ("110 oz*in", "torque", 110 * OZ_IN_NM),
        ("10.3 mV/(rad/s)", "back_emf_constant", 10.3e-3),
        ("0.7 V/(rad*s)", "voltage_per_angle_time", 0.7),
        ("400e-6 g0/Hz^0.5", "accel_noise_density", 400e-6 * 9.80665),
        ("10 ms", "time", 0.01),
        ("68mm", "length", 0.068),
        ("-160 mm", "length", -0.16),
        (".5 m", "length", 0.5),
        ("0.1", "angle", 0.1),
        ("30", "dimensionless", 30.0),
    ],
)
def test_accepted_values(text, kind, value):
    assert_close(to_si(text, kind), value, rtol=1e-12)


@pytest.mark.parametrize(
    ("text", "kind", "message"),
    [
        ("5.8333 Hz", "angular_velocity", "Hz is a frequency"),
        ("5.8333 Hz", "angular_velocity", "rev/s"),
        ("1 V/Hz", "back_emf_constant", "Hz is a frequency"),
        ("11.1 V 2", "voltage", "a second number '2'"),
        ("4 5 6 g", "mass", "a second number '5'"),
        ("34 mm, 2", "length", "unexpected ','"),
        ("34 mm; 1", "length", "unexpected ';'"),
        ("9**9**9 m", "length", "arithmetic"),
        ("2**10000 m", "length", "arithmetic"),
        ("1 m^2^3", "length", "power of a power"),
        ("1 (m^2)^3", "length", "power of a power"),
        ("1 m**9", "length", "larger than 4"),
        ("1 m^1000000", "length", "is not accepted"),
        ("1e400 m", "length", "not a finite number"),
        ("1 m extra", "length", "'extra' is not a known unit"),
        ("30 rad", "dimensionless", "has an angle unit"),
        ("3", "length", "has no unit"),
        ("heavy", "mass", "must start with a number"),
        ("nan m", "length", "must start with a number"),
        ("inf m", "length", "must start with a number"),
        ("456 mm", "mass", "'456 mm' has units of mm, which is a length; expected a mass,"
                           " e.g. 456 g or 1.2 kg, or a plain number in kg"),
        ("1 m" + " " * 200, "length", "longer than"),
        ("1 (((m)))", "length", "nest too deep"),
        ("1 m/", "length", "ends with an operator"),
        ("1 (m", "length", "unbalanced parenthesis"),
    ],
)
def test_refused_values(text, kind, message):
    with pytest.raises(UnitConversionError) as info:
        to_si(text, kind)
    assert message in str(info.value), str(info.value)
    assert "\n" not in str(info.value)


HOSTILE = ["9**9**9 m", "2**10000 m", "1" + "*1" * 50 + " m", "(" * 50 + "m" + ")" * 50,
           "1 " + "m^2" * 30, "1 " + "m " * 55, "1e9999999 m", "1" * 119,
           "1 " + "/" * 100 + "m", "1 m" + "^" * 100]


@pytest.mark.parametrize("text", HOSTILE)
def test_any_string_is_answered_in_bounded_time(text):
    to_si("1 m", "length")  # registry loaded outside the measurement
    start = time.perf_counter()
    try:
        to_si(text, "length")
    except UnitConversionError:
        pass
    # a hang guard, not a speed claim: an evaluated 9**9**9 or 2**10000 never returns, a
    # refused one takes microseconds; 5 s leaves room for any load on the machine
    assert time.perf_counter() - start < 5.0


numbers = st.one_of(
    st.floats(min_value=-1e6, max_value=1e6, allow_nan=False).filter(lambda x: abs(x) > 1e-6),
    st.integers(min_value=-10**6, max_value=10**6),
)


@settings(max_examples=400)
@given(number=numbers, unit=st.sampled_from(sorted(TABLE)), kind=st.sampled_from(KINDS),
       space=st.sampled_from([" ", "", "  "]))
def test_unit_strings_are_right_or_refused_never_wrong(number, unit, kind, space):
    if unit[:1].isdigit():
        space = " "  # "350 1/min": without the space the 1 is a digit of the number
    text = f"{number!r}{space}{unit}"
    want = expected(unit, kind)
    try:
        got = to_si(text, kind)
    except UnitConversionError as exc:
        assert want is None, f"{text!r} as {kind} refused: {exc}"
        return
    assert want is not None, f"{text!r} as {kind} accepted as {got}"
    assert_close(got, float(number) * want, rtol=1e-12, atol=0.0, what=text)


@settings(max_examples=300)
@given(number=numbers, unit=st.sampled_from(sorted(TABLE)), kind=st.sampled_from(KINDS),
       tail=st.sampled_from([" 2", ", 2", "; 1", " 1e3", " **2", "^2^2", " #", " m 3", "!",
                             " = 3", " & m"]))
def test_juxtaposed_and_trailing_text_is_refused(number, unit, kind, tail):
    if tail == " **2":  # "kg*cm **2" is kg*cm^2 written with a space: an inertia, not junk
        try:
            to_si(f"{number!r} {unit}**2", kind)
        except UnitConversionError:
            pass
        else:
            return
    with pytest.raises(UnitConversionError):
        to_si(f"{number!r} {unit}{tail}", kind)


@pytest.mark.parametrize("number", ["350", "68", "0.1", "2.2", "0.001", "12.34", "-7.5", "999"])
@pytest.mark.parametrize("text_unit, kind, exponent", [
    ("mHz", "frequency", -3), ("mm", "length", -3), ("km", "length", 3), ("um", "length", -6),
    ("mA", "current", -3), ("kV", "voltage", 3), ("ms", "time", -3), ("cm", "length", -2)])
def test_a_decimal_prefix_shifts_the_written_number_exactly(number, text_unit, kind, exponent):
    """A decimal SI prefix moves the decimal point of what was written: the value is the
    nearest double to that decimal (Python's own parse of ``<number>e<exponent>``), not the
    product with an inexact 0.001 ('350 mHz' is 0.35, not 0.35000000000000003)."""
    from balbot_cli.robot.units import to_si

    assert to_si(f"{number} {text_unit}", kind) == float(f"{number}e{exponent}")
