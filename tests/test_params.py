"""The parameter file: units, validation messages with dotted keys, mutations."""

from __future__ import annotations

import math
import re
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from conftest import assert_close
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from balbot_cli.errors import ParameterError
from balbot_cli.robot.model import build_model
from balbot_cli.robot.params import default_params_text, load_params, parse_params
from balbot_cli.warnings import BalbotWarning

ROOT = Path(__file__).resolve().parents[1]
LAB = tomllib.loads(default_params_text())


def _parse(doc: dict):
    return parse_params(tomli_w.dumps(doc).encode(), source="t.toml")


def _refused(doc: dict | bytes) -> str:
    with pytest.raises(ParameterError) as info:
        if isinstance(doc, bytes):
            parse_params(doc, source="t.toml")
        else:
            _parse(doc)
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def _edit(path: str, value=None, *, delete: bool = False) -> dict:
    import copy

    doc = copy.deepcopy(LAB)
    keys = [int(k) if k.isdigit() else k for k in path.split(".")]
    node = doc
    for k in keys[:-1]:
        node = node[k]
    if delete:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return doc


def test_repo_params_file_is_the_embedded_default():
    assert (ROOT / "params" / "lab_robot.toml").read_bytes() == default_params_text().encode()


def test_units_are_converted_to_si(lab):
    r = lab.robot
    assert_close(r.body[0].mass, 0.456, rtol=1e-15)
    assert_close(r.wheel.shape.radius, 0.034, rtol=1e-15)
    assert_close(r.motor.datasheet.no_load_speed, 350 * 2 * math.pi / 60, rtol=1e-15)
    assert_close(r.motor.datasheet.stall_torque, 110 * 0.028349523125 * 9.80665 * 0.0254,
                 rtol=1e-12)
    assert_close(r.design.gamma_max, math.pi / 18, rtol=1e-15)
    assert_close(r.design.theta_max, math.pi / 360, rtol=1e-15)
    assert_close(r.imu.gyroscope.full_scale, math.radians(250), rtol=1e-15)
    assert_close(r.imu.accelerometer.noise_density, 400e-6 * 9.80665, rtol=1e-12)


def test_plain_si_numbers_give_the_same_model(lab_model):
    # the same robot written in plain SI numbers (no unit strings) is the same robot
    doc = lab_model.params.robot.model_dump(exclude_none=True)
    model = build_model(_parse(doc))
    assert_close(model.linear.A, lab_model.linear.A, rtol=1e-14)
    assert re.search(r'= "[-+.\d]', tomli_w.dumps(doc)) is None  # no unit strings left


def test_motor_constants_instead_of_datasheet(lab_model):
    m = lab_model.plant.motor
    doc = _edit("motor.datasheet", delete=True)
    doc["motor"]["constants"] = {"resistance": m.R_a, "torque_constant": m.k_t,
                                 "back_emf_constant": m.k_e, "friction": m.B_m}
    model = build_model(_parse(doc))
    assert_close(model.linear.A, lab_model.linear.A, rtol=1e-13)


@pytest.mark.parametrize(
    ("path", "value", "expected"),
    [
        ("body.0.mass", -0.456, "body[0].mass: must be greater than 0 kg (got -0.456)"),
        ("body.0.mass", 0, "body[0].mass: must be greater than 0 kg (got 0)"),
        ("body.0.mass", float("nan"), "body[0].mass: must be a finite number"),
        ("body.0.mass", float("inf"), "body[0].mass: must be a finite number"),
        ("body.0.mass", "456 mm", "body[0].mass: '456 mm' has units of mm, which is a length;"
                                  " expected a mass, e.g. 456 g or 1.2 kg, or a plain number"
                                  " in kg"),
        ("body.0.mass", "heavy", "body[0].mass: cannot read 'heavy': it must start with a number"),
        ("body.0.mass", True, "body[0].mass: must be a number or a string with a unit, not a"),
        ("body.0.shape.width", "-160 mm", "body[0].shape.width: must be greater than 0 m"
                                          " (got '-160 mm')"),
        ("wheel.shape.radius", -0.034, "wheel.shape.radius: must be greater than 0 m (got -0.034)"),
        ("wheel.shape.axis", "w", "wheel.shape.axis: must be one of 'x', 'y' or 'z'"),
        ("body.1.shape.type", "sphere", "body[1].shape: unknown shape type 'sphere'"),
        ("body.0.com", [0, 0], "body[0].com: must have at least 3 entries (got 2)"),
        ("motor.gear_ratio", "thirty", "motor.gear_ratio: cannot read 'thirty'"),
        ("pwm.bits", 8.5, "pwm.bits: must be an integer (got 8.5)"),
        ("pwm.bits", 0, "pwm.bits: must be at least 1 (got 0)"),
        ("estimator.order", 4, "estimator.order: must be at most 3 (got 4)"),
        # the file's own key, with its unit, before any check that depends on it (a Ts of
        # 5 s used to be blamed on the crossover being above Nyquist)
        ("design.ts", 2, "design.ts: must be at most 1 s (got 2 s)"),
        ("design.ts", 5, "design.ts: must be at most 1 s (got 5 s)"),
        ("design.ts", "2000 ms", "design.ts: must be at most 1 s (got 2 s)"),
        ("estimator.crossover", "60 Hz", "estimator.crossover: must be below the Nyquist"),
        ("motor.datasheet.no_load_current", "6 A", "motor.datasheet.no_load_current: must be"
                                                   " below stall_current (5 A), got 6 A"),
        ("name", 42, "name: input should be a valid string (got 42)"),
        ("friction", 3, "friction: must be a table (got 3)"),
        ("body", {}, "body: must be an array"),
        ("body.2.mirror", "yes", "body[2].mirror: input should be a valid boolean"),
        ("wheel.mirror", False, "wheel.mirror: must be true: the planar model has two wheels"),
    ],
)
def test_bad_values_are_refused_with_the_dotted_key(path, value, expected):
    msg = _refused(_edit(path, value))
    assert msg.startswith("t.toml: ")
    assert expected in msg, msg


@pytest.mark.parametrize(
    ("path", "expected"),
    [
        ("name", "t.toml: name: missing (required key)"),
        ("wheel", "t.toml: wheel: missing (required key)"),
        ("body.0.mass", "t.toml: body[0].mass: missing (required key)"),
        ("imu.gyroscope.noise_density", "t.toml: imu.gyroscope.noise_density: missing"),
        ("motor.datasheet", "t.toml: motor: give exactly one of [motor.datasheet] or"),
    ],
)
def test_missing_keys_are_refused(path, expected):
    assert _refused(_edit(path, delete=True)).startswith(expected)


@pytest.mark.parametrize(
    ("path", "expected"),
    [
        ("colour", "t.toml: colour: unknown key; accepted here: battery, body, design,"),
        ("wheel.colour", "t.toml: wheel.colour: unknown key; accepted here: com, mass, mirror,"
                         " name, radius, shape"),
        ("body.0.shape.colour", "t.toml: body[0].shape.colour: unknown key; accepted here: depth,"
                                " height, type, width"),
        ("imu.gyroscope.colour", "t.toml: imu.gyroscope.colour: unknown key; accepted here:"
                                 " bandwidth, bits, full_scale, noise_density"),
    ],
)
def test_unknown_keys_are_refused_with_what_is_accepted(path, expected):
    assert _refused(_edit(path, "red")).startswith(expected)


def test_file_level_problems(tmp_path):
    with pytest.raises(ParameterError, match=r"^nope\.toml: no such file$"):
        load_params("nope.toml")
    with pytest.raises(ParameterError, match="is a directory"):
        load_params(tmp_path)
    (tmp_path / "empty.toml").write_text("  \n")
    with pytest.raises(ParameterError, match="file is empty"):
        load_params(tmp_path / "empty.toml")
    msg = _refused(b'name = "x"\nwheel = = 3\n')
    assert re.search(r"TOML syntax error: .*line 2", msg), msg
    assert "not UTF-8" in _refused(b"name = '\xff'")


def test_off_axis_body_centre_of_mass_balances_at_a_trim_tilt():
    doc = _edit("body.0.com", [0.01, 0, 0.08])
    assert build_model(_parse(doc)).theta_trim < 0  # CoM forward: leans back
    with pytest.raises(ParameterError, match=r"body: .*trim tilt .*at most 30 deg"):
        build_model(_parse(_edit("body.0.com", [0.5, 0, 0.08])))


def test_mirror_needs_the_left_part():
    msg = _refused(_edit("body.2.com", [0, "-52.1 mm", "-7 mm"]))
    assert "body[2].com: mirror = true needs the left part (y > 0)" in msg


def test_impossible_principal_moments_are_refused():
    doc = _edit("body.0.shape", {"type": "moments", "moments": [1e-3, 1e-3, 3e-3]})
    assert "triangle inequality" in _refused(doc)


# ----------------------------------------------------------------------------- hypothesis
def _leaves(node, prefix=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, (*prefix, k))
    elif isinstance(node, list) and node and isinstance(node[0], dict):
        for i, v in enumerate(node):
            yield from _leaves(v, (*prefix, i))
    else:
        yield prefix


LEAVES = list(_leaves(LAB))
TABLES = [p[:-1] for p in LEAVES if p[:-1]] + [()]

values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-10**6, max_value=10**6),
    st.booleans(),
    st.text(max_size=12),
    st.sampled_from(["68 mm", "-1 m", "0 kg", "5 V", "350 rpm", "1 s", "3 oz*in", "2 g*m^2",
                     "nan m", "1e400 m", "12", "0.35 Hz", "200 Hz", "10 deg"]),
    st.lists(st.floats(min_value=-1, max_value=1), max_size=4),
    st.just({}),
)


@st.composite
def mutations(draw):
    import copy

    doc = copy.deepcopy(LAB)
    kind = draw(st.sampled_from(["replace", "delete", "add"]))
    path = draw(st.sampled_from(LEAVES if kind != "add" else TABLES))
    node = doc
    for k in path[:-1] if kind != "add" else path:
        node = node[k]
    if kind == "replace":
        node[path[-1]] = draw(values)
    elif kind == "delete":
        del node[path[-1]]
    else:
        node[draw(st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=8))] = 1
    return doc


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutations())
def test_any_mutation_is_accepted_with_a_valid_model_or_refused_cleanly(doc):
    try:
        text = tomli_w.dumps(doc).encode()
    except (TypeError, ValueError):
        return  # not representable in TOML at all
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BalbotWarning)  # plausibility: tested elsewhere
            model = build_model(parse_params(text, source="m.toml"))
    except ParameterError as exc:
        msg = str(exc)
        assert msg.startswith("m.toml: ") and "\n" not in msg and len(msg) < 400, msg
        assert re.match(r"m\.toml: [A-Za-z_][\w.\[\]]*: \S", msg) or "TOML" in msg, msg
        return
    lm = model.linear
    assert np.all(np.isfinite(lm.A)) and np.all(np.isfinite(lm.B))
    assert np.all(np.linalg.eigvalsh(lm.M) > 0)
    assert model.bodies.body.mass > 0


# ----------------------------------------------------------------------------- issue 11 cases
def _model(doc):
    return build_model(_parse(doc))


@pytest.mark.parametrize(
    ("path", "value", "expected"),
    [
        ("estimator.crossover", "2.2 rad/s", 2.2 / (2 * math.pi)),  # 0.350 Hz, not 2.2 Hz
        ("estimator.crossover", "21 rpm", 21 / 60),
        ("motor.datasheet.no_load_speed", "5.833 rev/s", 5.833 * 2 * math.pi),
    ],
)
def test_angular_units_are_converted_by_2pi(path, value, expected):
    doc = _edit(path, value)
    robot = _parse(doc).robot
    node = robot
    for k in path.split("."):
        node = getattr(node, k)
    assert_close(node, expected, rtol=1e-12)


@pytest.mark.parametrize(
    ("path", "value", "expected"),
    [
        ("motor.datasheet.no_load_speed", "5.8333 Hz",
         "motor.datasheet.no_load_speed: '5.8333 Hz': Hz is a frequency"),
        ("battery.voltage", "11.1 V 2", "battery.voltage: cannot read '11.1 V 2': a second"),
        ("body.0.mass", "4 5 6 g", "body[0].mass: cannot read '4 5 6 g': a second number"),
        ("wheel.shape.radius", "34 mm, 2", "wheel.shape.radius: cannot read '34 mm, 2'"),
        ("wheel.shape.radius", "34 mm; 1", "wheel.shape.radius: cannot read '34 mm; 1'"),
        ("wheel.shape.radius", "9**9**9 m", "wheel.shape.radius: cannot read '9**9**9 m'"),
        ("wheel.shape.radius", "2**10000 m", "wheel.shape.radius: cannot read"),
        ("motor.gear_ratio", 1e300, "motor.gear_ratio: 1e+300 gives a derived N^2 out of range"),
        ("motor.datasheet.nominal_voltage", 5e-324,
         "motor.datasheet.nominal_voltage: 4.94066e-324 gives a derived R_a"),
        ("design.theta_max", 1e-300, "design.theta_max: 1e-300 gives a derived Bryson weight"),
        ("estimator.order", True, "estimator.order: must be an integer (got True)"),
        ("estimator.order", 2.0, "estimator.order: must be an integer (got 2.0)"),
        ("pwm.bits", True, "pwm.bits: must be an integer (got True)"),
        ("body.0.com", [0, 0, "-200 mm"], "body: the body's centre of mass is at z = -0.0"),
        ("battery.voltage_limit", "12 V", "battery.voltage_limit: must be at most"),
        ("pwm.max_code", 400, "pwm.max_code: must fit in 8 bits (at most 255), got 400"),
        ("motor.datasheet.at", "shaft", "motor.datasheet.at: must be one of 'gearbox output'"),
    ],
)
def test_issue_11_values_are_refused_naming_the_key(path, value, expected):
    msg = _refused(_edit(path, value))
    assert expected in msg, msg


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        (("body", 1, "mass"), "mas", "t.toml: body[1].mas: unknown key; did you mean 'mass'?"),
        (("friction",), "frictoin", "t.toml: frictoin: unknown key; did you mean 'friction'?"),
        (("wheel", "radius"), "raduis", "t.toml: wheel.raduis: unknown key; did you mean"
                                        " 'radius'?"),
        (("imu", "gyroscope", "bits"), "bit", "t.toml: imu.gyroscope.bit: unknown key; did you"
                                              " mean 'bits'?"),
    ],
)
def test_a_typo_is_reported_as_the_typo(old, new, expected):
    import copy

    doc = copy.deepcopy(LAB)
    doc["wheel"]["radius"] = "34 mm"
    node = doc
    for k in old[:-1]:
        node = node[k]
    node[new] = node.pop(old[-1])
    assert _refused(doc) == expected


@pytest.mark.parametrize(
    ("path", "value", "expected"),
    [
        ("body.1.mass", 320, "body, wheels and rotors: robot mass 321 kg is outside 0.05 to"
                             " 100 kg"),
        ("battery.voltage", "11.1 mV", "battery.voltage: battery voltage 0.0111 V is outside"),
        ("wheel.shape.axis", "z", "wheel.shape.axis: is 'z'; a wheel spins about the wheel"
                                  " axis y"),
        ("rotor.shape.axis", "x", "rotor.shape.axis: is 'x'"),
        ("motor.gear_ratio", 5000, "motor.gear_ratio: gear ratio 5000 is outside 1 to 1000"),
        ("wheel.shape.radius", "3 m", "wheel: wheel radius 3 m is outside"),
        ("body.0.com", [0, 0, "8 m"], "body: body CoM height"),
    ],
)
def test_implausible_values_warn_and_do_not_block(path, value, expected):
    doc = _edit(path, value)
    if path == "battery.voltage":  # the lab's 9.9 V cut-off must stay below the voltage
        del doc["battery"]["cutoff"]
    with pytest.warns(BalbotWarning) as record:
        params = _parse(doc)
    messages = [str(w.message) for w in record]
    assert any(m.startswith("t.toml: ") and expected in m for m in messages), messages
    assert params.robot.name == "lab-robot"


def test_the_lab_robot_is_plausible():
    with warnings.catch_warnings():
        warnings.simplefilter("error", BalbotWarning)
        load_params()


def test_sections_a_command_does_not_read_are_optional():
    import copy

    doc = copy.deepcopy(LAB)
    for section in ("battery", "pwm", "encoder", "imu"):
        del doc[section]
    params = _parse(doc)
    lab_model = build_model(load_params())
    assert_close(build_model(params).linear.A, lab_model.linear.A, rtol=1e-14)
    for section in ("battery", "pwm", "encoder", "imu"):
        with pytest.raises(ParameterError, match=rf"^{section}: missing: this command needs the"
                                                 rf" \[{section}\] table"):
            getattr(params.robot, section)


def test_a_lumped_robot_iyy_only_and_a_rotor_by_inertia():
    """Moments given one by one equal the three-moment form; a massless rotor by inertia."""
    import copy

    doc = copy.deepcopy(LAB)
    doc["body"][0]["shape"] = {"type": "moments", "Iyy": "1.5 g*m^2"}
    doc["rotor"] = {"inertia": "2e-5 kg*m^2"}
    m = _model(doc)
    assert math.isnan(m.bodies.parts[0].inertia[0, 0])
    ref = copy.deepcopy(LAB)
    ref["body"][0]["shape"] = {"type": "moments", "moments": ["1 g*m^2", "1.5 g*m^2",
                                                              "1 g*m^2"]}
    ref["rotor"]["mass"] = 0
    ref["rotor"]["shape"] = {"type": "moments", "moments": ["1e-5 kg*m^2", "2e-5 kg*m^2",
                                                            "1e-5 kg*m^2"]}
    r = _model(ref)
    assert_close(m.linear.A, r.linear.A, rtol=1e-13)
    assert_close(m.linear.B, r.linear.B, rtol=1e-13)
    assert m.plant.m_rot == 0.0
    assert_close(m.plant.I_rot, 2e-5, rtol=1e-15)
    from balbot_cli.render.model import model_to_dict

    assert model_to_dict(m)["body"]["parts"][0]["inertia"][0][0] is None


def test_datasheet_at_the_motor_shaft_and_at_an_intermediate_gearbox():
    """The same motor three ways: closed form k_t = tau_motor / I_s, k_e = (U - R I0)/w_motor."""
    import copy

    from balbot_cli.robot.plant import motor_model

    n, tau_out, w_out = 30.0, 0.7767706995648649, 350 * 2 * math.pi / 60  # lab: 110 oz*in
    k_t = tau_out / n / 5.0
    k_e = (12.0 - 12.0 / 5.0 * 0.3) / (w_out * n)
    shaft = copy.deepcopy(LAB)
    shaft["motor"]["datasheet"].update(at="motor shaft", stall_torque=tau_out / n,
                                       no_load_speed=w_out * n)
    extra = copy.deepcopy(LAB)  # the 30:1 datasheet behind 2:1 more gears: N = 60
    extra["motor"]["gear_ratio"] = 60
    extra["motor"]["datasheet"]["ratio"] = 30
    for doc in (LAB, shaft, extra):
        mm = motor_model(_parse(doc).robot.motor)
        assert_close([mm.k_t, mm.k_e], [k_t, k_e], rtol=1e-12)


def test_pwm_max_code_and_voltage_limit():
    import copy

    doc = copy.deepcopy(LAB)
    doc["pwm"] = {"max_code": 400}
    doc["battery"]["voltage_limit"] = "5.85 V"
    robot = _parse(doc).robot
    assert robot.pwm.top == 400 and robot.battery.limit == 5.85
    assert _parse(LAB).robot.pwm.top == 255 and _parse(LAB).robot.battery.limit == 11.1
    assert "pwm.bits: missing: give bits" in _refused(_edit("pwm", {}))


# ----------------------------------------------------------------------------- battery sense
def test_battery_sense_keys_of_the_lab_file(lab):
    b = lab.robot.battery
    assert (b.sense, b.divider) == ("A1", 3.0)
    assert_close(b.cutoff, 9.9, rtol=1e-15)  # "9.9 V" -> V


def test_battery_sense_is_optional():
    doc = _edit("battery.sense", delete=True)
    for key in ("divider", "cutoff"):
        del doc["battery"][key]
    b = _parse(doc).robot.battery
    assert (b.sense, b.divider, b.cutoff) == (None, None, None)


@pytest.mark.parametrize(
    ("edits", "expected"),
    [
        ({"sense": "A12"}, "battery.sense: must be one of 'A0', 'A1', 'A2', 'A3', 'A4', 'A5',"
                           " 'A6', 'A7', 'A8', 'A9', 'A10' or 'A11' (got 'A12')"),
        ({"sense": None}, "battery.sense: missing: battery.sense (the analog pin) and"
                          " battery.divider (V_battery / V_pin) go together"),
        ({"divider": None}, "battery.divider: missing: battery.sense"),
        ({"divider": 1}, "battery.divider: must be greater than 1 (got 1)"),
        ({"sense": None, "divider": None}, "battery.cutoff: needs battery.sense and"
                                           " battery.divider"),
        ({"cutoff": "11.1 V"}, "battery.cutoff: must be below battery.voltage (11.1 V), got"
                               " 11.1 V"),
        # 11.1 V x 1.2 / 2.66 = 5.008 V on the pin: above the 5 V reference; the least
        # divider is 11.1 x 1.2 / 5 = 2.664
        ({"divider": 2.66}, "battery.divider: battery.voltage 11.1 V x 1.2 / battery.divider"
                            " 2.66 puts 5.008 V on pin A1, above the 5 V ADC reference: the"
                            " divider must be at least 2.664"),
    ],
)
def test_bad_battery_sense_is_refused_naming_the_key(edits, expected):
    doc = _edit("name", "lab-robot")
    for key, value in edits.items():
        if value is None:
            del doc["battery"][key]
        else:
            doc["battery"][key] = value
    msg = _refused(doc)
    assert msg.startswith("t.toml: ") and expected in msg, msg


def test_divider_just_above_the_bound_is_accepted():
    assert _parse(_edit("battery.divider", 2.67)).robot.battery.divider == 2.67
