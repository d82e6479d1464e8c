"""Units as people write them (datasheets, forums), gear ratios as ratios, and the
plausibility warning for a magnitude no small robot has.

The oracle is the definitions, written out here (not computed by balbot_cli.robot.units):
1 oz = 28.349523125 g, 1 in = 25.4 mm, standard gravity g0 = 9.80665 m/s^2, so
1 oz*in (ounce-force inch) = 0.028349523125 kg * 9.80665 m/s^2 * 0.0254 m and
1 kg*cm (kilogram-force centimetre) = 9.80665e-2 N*m; 1 rpm = 2π/60 rad/s; 1 deg = π/180 rad;
in an accelerometer's noise density 1 µg = 1e-6 g0 = 9.80665e-6 m/s^2 (micro-g, not a
microgram).
"""

from __future__ import annotations

import math
import tomllib
import warnings
from pathlib import Path

import pytest
from conftest import assert_close

from balbot_cli.errors import ParameterError
from balbot_cli.robot.params import (
    PRESETS,
    params_from_cache,
    parse_params,
    preset_text,
    robot_to_cache,
)
from balbot_cli.robot.units import UNITS, UnitConversionError, likely_intent, parse_ratio, to_si
from balbot_cli.warnings import BalbotWarning

G0 = 9.80665                                 # m/s^2, standard gravity (CGPM 1901)
OZ = 28.349523125e-3                         # kg, avoirdupois ounce
INCH = 25.4e-3                               # m
OZ_IN = OZ * G0 * INCH                       # N*m, ounce-force inch = 7.0616e-3 N*m
KGF_CM = 9.80665e-2                          # N*m, kilogram-force centimetre
RPM = 2 * math.pi / 60                       # rad/s per revolution per minute
DEG = math.pi / 180                          # rad per degree
MICRO_G = 1e-6 * G0                          # m/s^2, micro-g

ROOT = Path(__file__).resolve().parents[1]
LAB = (ROOT / "params" / "lab_robot.toml").read_text()

# every spelling the issue lists (and its neighbours), the kind, the SI value
SPELLINGS: list[tuple[str, str, float]] = [
    ("0.5 Nm", "torque", 0.5),
    ("0.5 N·m", "torque", 0.5),               # middle dot U+00B7
    ("0.5 N⋅m", "torque", 0.5),               # dot operator U+22C5
    ("0.5 N m", "torque", 0.5),
    ("0.5 N*m", "torque", 0.5),
    ("0.5 N.m", "torque", 0.5),
    ("0.5 N-m", "torque", 0.5),
    ("12 Ncm", "torque", 0.12),
    ("50 mNm", "torque", 0.05),
    ("50 mN*m", "torque", 0.05),
    ("200 Nmm", "torque", 0.2),
    ("2 kg.cm", "torque", 2 * KGF_CM),
    ("2 kg-cm", "torque", 2 * KGF_CM),
    ("2 kg*cm", "torque", 2 * KGF_CM),
    ("2 kgf*cm", "torque", 2 * KGF_CM),
    ("110 oz-in", "torque", 110 * OZ_IN),
    ("110 oz.in", "torque", 110 * OZ_IN),
    ("110 oz*in", "torque", 110 * OZ_IN),
    ("110 ozf*in", "torque", 110 * OZ_IN),
    ("350 RPM", "angular_velocity", 350 * RPM),
    ("350 Rpm", "angular_velocity", 350 * RPM),
    ("350 rpm", "angular_velocity", 350 * RPM),
    ("350 r/min", "angular_velocity", 350 * RPM),
    ("350 1/min", "angular_velocity", 350 * RPM),
    ("350 /min", "angular_velocity", 350 * RPM),
    ("350 min^-1", "angular_velocity", 350 * RPM),
    ("350 min-1", "angular_velocity", 350 * RPM),
    ("350 min⁻¹", "angular_velocity", 350 * RPM),
    ("5 rev/s", "angular_velocity", 5 * 2 * math.pi),
    ("5 r/s", "angular_velocity", 5 * 2 * math.pi),
    ("5 RPS", "angular_velocity", 5 * 2 * math.pi),
    ("250 dps", "angular_velocity", 250 * DEG),
    ("250 DPS", "angular_velocity", 250 * DEG),
    ("250 °/s", "angular_velocity", 250 * DEG),
    ("250 deg/s", "angular_velocity", 250 * DEG),
    ("10 °", "angle", 10 * DEG),
    ("10°", "angle", 10 * DEG),
    ("10 deg", "angle", 10 * DEG),
    ("90 µg/√Hz", "accel_noise_density", 90 * MICRO_G),     # micro sign U+00B5
    ("90 μg/√Hz", "accel_noise_density", 90 * MICRO_G),     # Greek mu U+03BC
    ("90 ug/sqrt(Hz)", "accel_noise_density", 90 * MICRO_G),
    ("90 ug/rtHz", "accel_noise_density", 90 * MICRO_G),
    ("90e-6 g0/Hz^0.5", "accel_noise_density", 90 * MICRO_G),
    ("0.005 dps/rtHz", "gyro_noise_density", 0.005 * DEG),
    ("0.005 dps/√Hz", "gyro_noise_density", 0.005 * DEG),
    ("0.005 °/s/√Hz", "gyro_noise_density", 0.005 * DEG),
    ("0.005 deg/s/sqrt(Hz)", "gyro_noise_density", 0.005 * DEG),
    ("5 mdps/√Hz", "gyro_noise_density", 5e-3 * DEG),
    ("16 g", "acceleration", 16 * G0),        # a full scale of 16 g: gravity, not grams
    ("40 mg", "acceleration", 40e-3 * G0),
    ("9.81 m/s²", "acceleration", 9.81),
    ("400 µs", "time", 400e-6),
    ("400 us", "time", 400e-6),
    ("90 µg", "mass", 90e-9),                 # where a mass is expected, a microgram
    ("2.4 Ohm", "resistance", 2.4),
    ("150 mOhm", "resistance", 0.15),
    ("2 kΩ", "resistance", 2000.0),
    ("5.2 mNm/A", "torque_constant", 5.2e-3),
    ("0.025 Nms/rad", "rotational_damping", 0.025),
    ("1.1 mV/RPM", "back_emf_constant", 1.1e-3 / RPM),
    ("0.5 kg*cm^2", "inertia", 0.5e-4),       # a dot or hyphen joins, a power stays a power
    ("0.5 kg.cm^2", "inertia", 0.5e-4),
]


@pytest.mark.parametrize(("text", "kind", "value"), SPELLINGS)
def test_spellings_people_write_parse_to_the_quantity_of_their_kind(text, kind, value):
    assert_close(to_si(text, kind), value, rtol=1e-12, what=text)


@pytest.mark.parametrize(
    ("text", "kind", "value"),
    [
        ("2800 MA", "current", 2.8e9), ("2800 mA", "current", 2.8),
        ("5 MV", "voltage", 5e6), ("5 mV", "voltage", 5e-3),
        ("10 Ms", "time", 1e7), ("10 ms", "time", 1e-2),
        ("16 MHz", "frequency", 16e6), ("16 mHz", "frequency", 16e-3),
        ("2 Mohm", "resistance", 2e6), ("2 mohm", "resistance", 2e-3),
    ],
)
def test_case_of_a_prefix_keeps_its_si_meaning(text, kind, value):
    assert_close(to_si(text, kind), value, rtol=1e-12, what=text)


@pytest.mark.parametrize("text", ["350 1/s", "350 /s", "350 s^-1"])
def test_a_bare_per_second_angular_speed_is_refused_as_ambiguous(text):
    # 1/min is a datasheet's rpm; 1/s could be radians or turns per second
    with pytest.raises(UnitConversionError, match="radians or turns per s"):
        to_si(text, "angular_velocity")


@pytest.mark.parametrize(
    ("text", "kind", "message"),
    [
        ("0.5 m", "torque", "'0.5 m' has units of m, which is a length; expected a torque,"
                            " e.g. 0.5 N*m or 70 oz*in, or a plain number in N*m"),
        ("0.5 Nm", "current", "'0.5 Nm' has units of N*m, which is a torque; expected a"
                              " current, e.g. 300 mA or 5 A, or a plain number in A"),
        ("5 N", "torque", "which is a force; expected a torque, e.g. 0.5 N*m or 70 oz*in"),
        ("110 oz*in", "current", "which is a mass times a length (a torque in weight units"),
        ("250 dps", "time", "which is an angular speed; expected a time, e.g. 10 ms or 0.01 s"),
        ("90 µg/√Hz", "gyro_noise_density", "which is an acceleration noise density (reading µg"
                                            " as µg0, g0 standard gravity); expected an"
                                            " angular-rate noise density"),
        ("5 Hz", "angle", "which is a frequency; expected an angle, e.g. 5 deg or 0.1 rad"),
        ("3 m/s^3", "torque", "none of the quantities of a robot file (units of m/s^3)"),
        ("16 kg", "acceleration", "which is a mass; expected an acceleration, e.g. 16 g0"),
        ("456 mm", "mass", "'456 mm' has units of mm, which is a length; expected a mass,"
                           " e.g. 456 g or 1.2 kg, or a plain number in kg"),
    ],
)
def test_a_wrong_kind_is_named_in_words_with_examples(text, kind, message):
    with pytest.raises(UnitConversionError) as info:
        to_si(text, kind)
    assert message in str(info.value), str(info.value)
    assert "[" not in str(info.value)  # no pint dimension brackets


@pytest.mark.parametrize("kind", sorted(UNITS))
def test_every_kind_s_examples_parse_and_a_wrong_kind_names_it(kind):
    unit = UNITS[kind]
    for example in unit.examples:
        to_si(example, kind)  # the message's examples are accepted spellings
    wrong = "3 A" if kind != "current" else "3 V"
    with pytest.raises(UnitConversionError) as info:
        to_si(wrong, kind)
    assert f"expected {unit.description}, e.g. {unit.examples[0]}" in str(info.value)


@pytest.mark.parametrize("text", ["1 Nm^2", "1 dps^2", "1 √Hz^2", "1 rtHz^2", "1 sqrt(Hz^2)"])
def test_powers_of_compound_names_and_roots_are_refused(text):
    with pytest.raises(UnitConversionError, match="power|root"):
        to_si(text, "frequency")


# --------------------------------------------------------------------------- gear ratios
@pytest.mark.parametrize(("text", "value"), [("1:30", 30.0), ("30:1", 30.0), (" 30 : 1 ", 30.0),
                                              ("2.5:1", 2.5), ("1:1", 1.0), ("45:21", 45 / 21)])
def test_a_ratio_is_its_reduction_either_way(text, value):
    assert_close(parse_ratio(text), value, rtol=1e-15, what=text)


def _lab(old: str, new: str) -> str:
    assert old in LAB, old
    text = LAB.replace(old, new, 1)
    return text


@pytest.mark.parametrize("ratio", ['"1:30"', '"30:1"', '"30 : 1"', "30", "30.0"])
def test_gear_ratio_may_be_written_as_a_ratio(ratio):
    robot = parse_params(_lab("gear_ratio = 30", f"gear_ratio = {ratio}").encode()).robot
    assert robot.motor.gear_ratio == 30.0


def test_datasheet_ratio_may_be_written_as_a_ratio():
    text = _lab('no_load_current = "0.3 A"', 'no_load_current = "0.3 A"\nratio = "1:50"')
    assert parse_params(text.encode()).robot.motor.datasheet.ratio == 50.0


@pytest.mark.parametrize(("ratio", "why"), [('"0:30"', "both sides of a ratio must be greater"),
                                            ('"30/1"', "a second number"),
                                            ('"30 rad"', "has an angle unit")])
def test_a_bad_gear_ratio_says_how_to_write_one(ratio, why):
    with pytest.raises(ParameterError) as info:
        parse_params(_lab("gear_ratio = 30", f"gear_ratio = {ratio}").encode(), source="r.toml")
    message = str(info.value)
    assert message.startswith("r.toml: motor.gear_ratio: ") and why in message, message
    assert message.endswith('a gear ratio is a number (30) or a ratio ("30:1" or "1:30",'
                            ' both 30)'), message


def test_a_ratio_is_no_quantity_elsewhere():
    with pytest.raises(UnitConversionError):
        to_si("1:30", "dimensionless")


# --------------------------------------------------------------------------- plausibility
def _warnings_of(text: str, source: str = "t.toml") -> list[str]:
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        parse_params(text.encode(), source=source)
    assert all(issubclass(w.category, BalbotWarning) for w in record)
    return [str(w.message) for w in record]


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ('stall_current = "5 A"', 'stall_current = "2800 MA"',
         't.toml: motor.datasheet.stall_current = "2800 MA" is 2.8e9 A (MA is a megaampere),'
         ' outside 1e-5 to 1000 A for a current of a small robot; did you mean "2800 mA"?'),
        ('radius = "34 mm"', "radius = 34",
         't.toml: wheel.shape.radius = 34 is 34 m, outside 1e-5 to 10 m for a length of a small'
         ' robot; did you mean "34 mm"?'),
        ('clock = "16 MHz"', 'clock = "16 mHz"',
         't.toml: timing.clock = "16 mHz" is 0.016 Hz (mHz is a millihertz), outside 10000 to'
         ' 1e10 Hz for a frequency of a small robot; did you mean "16 MHz"?'),
        ('noise_density = "400e-6 g0/Hz^0.5"', 'noise_density = "90 g/√Hz"',
         't.toml: imu.accelerometer.noise_density = "90 g/√Hz" is 882.598 m/s^2/Hz^0.5,'
         ' outside 1e-7 to 1 m/s^2/Hz^0.5 for an acceleration noise density of a small robot;'
         ' did you mean "90 ug/sqrt(Hz)"?'),
        ('stall_current = "5 A"', "stall_current = 2.8e9",
         "t.toml: motor.datasheet.stall_current = 2.8e9 is 2.8e9 A, outside 1e-5 to 1000 A for"
         " a current of a small robot; check the value and its unit"),
        ('u_max = "1 V"', 'u_max = "2 kV"',
         't.toml: design.u_max = "2 kV" is 2000 V, outside 0.001 to 1000 V for a voltage of a'
         ' small robot; did you mean "2 V"?'),
        ('mass = "456 g"', 'mass = "456 kg"', 't.toml: body[0].mass = "456 kg" is 456 kg,'
         ' outside 1e-5 to 100 kg for a mass of a small robot; did you mean "456 g"?'),
    ],
)
def test_an_impossible_magnitude_warns_with_the_key_the_value_and_the_intent(old, new, message):
    with pytest.warns(BalbotWarning) as record:
        parse_params(_lab(old, new).encode(), source="t.toml")
    messages = [str(w.message) for w in record]
    assert any(m.startswith(message) for m in messages), messages


def test_a_value_caught_per_key_is_not_warned_twice():
    # wheel radius 34 m is also outside the robot-level 5 mm..0.5 m: one warning, not two
    assert len(_warnings_of(_lab('radius = "34 mm"', "radius = 34"))) == 1


def test_the_robot_level_range_names_the_likely_intent_too():
    text = _lab('voltage = "11.1 V"', 'voltage = "11.1 mV"').replace('cutoff = "9.9 V"', "")
    assert _warnings_of(text) == ["t.toml: battery.voltage: battery voltage 0.0111 V is outside"
                                  ' 3 to 60 V, the range of balancing robots: did you mean'
                                  ' "11.1 V"?']


def test_a_magnitude_beyond_the_schema_names_the_likely_intent():
    with pytest.raises(ParameterError, match='got 34000 m; did you mean "34 mm"\\?$'):
        parse_params(_lab('radius = "34 mm"', 'radius = "34 km"').encode())


def test_the_cache_path_warns_as_a_fresh_parse():
    data = _lab('stall_current = "5 A"', 'stall_current = "2800 MA"').encode()
    with warnings.catch_warnings(record=True) as fresh:
        warnings.simplefilter("always")
        params = parse_params(data, source="t.toml")
    with warnings.catch_warnings(record=True) as cached:
        warnings.simplefilter("always")
        params_from_cache(robot_to_cache(params.robot), data, source="t.toml")
    assert [str(w.message) for w in cached] == [str(w.message) for w in fresh]
    assert len(fresh) == 1


def _shipped() -> list[tuple[str, str]]:
    files = [(str(p.relative_to(ROOT)), p.read_text()) for p in sorted(
        [*(ROOT / "params").rglob("*.toml"), *(ROOT / "balbot_cli" / "data").glob("*.toml")])]
    return files + [(f"preset {name}", preset_text(name)) for name in sorted(PRESETS)]


@pytest.mark.parametrize(("source", "text"), _shipped(), ids=lambda v: v if "\n" not in v
                         else "")
def test_shipped_robots_give_no_plausibility_warning(source, text):
    assert _warnings_of(text, source) == []


def test_shipped_values_sit_well_inside_the_ranges():
    # generous on purpose: every quantity of the shipped robots at least 10x from a bound
    from balbot_cli.robot.params import PLAUSIBLE_KEYS, PLAUSIBLE_KINDS, _quantities

    for source, text in _shipped():
        robot = parse_params(text.encode(), source=source).robot
        for key, kind, _, value in _quantities(robot, tomllib.loads(text)):
            lo, hi = PLAUSIBLE_KEYS.get(key, PLAUSIBLE_KINDS.get(kind, (0.0, math.inf)))
            if value != 0 and kind != "dimensionless":
                assert 10 * lo <= abs(value) <= hi / 10, (source, key, value, lo, hi)


def test_likely_intent_is_none_when_nothing_fits():
    assert likely_intent(2.8e9, "current", lambda v: 1e-5 <= v <= 1e3) is None
    assert likely_intent("2800 MA", "current", lambda v: 1e-5 <= v <= 1e3) == (
        "2800 mA", "MA is a megaampere")
