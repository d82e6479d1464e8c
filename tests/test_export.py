"""Firmware export: the gains header, the JSON file and the C99 reference controller.

The C is compiled with ``-std=c99 -Wall -Wextra -Werror -pedantic`` (the header also as
C++) and run: the C controller and the Python :class:`~balbot_cli.firmware.controller.Controller`
are fed the same recorded measurements and must agree at every sample.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import typer
from conftest import assert_close
from hypothesis import given, settings
from hypothesis import strategies as st

from balbot_cli import __version__
from balbot_cli.design.stages import DesignOptions, build_design
from balbot_cli.errors import ExportError
from balbot_cli.estimate.filters import Measurements
from balbot_cli.estimate.stage import FilterOptions, build_filter
from balbot_cli.firmware.bundle import ExportBundle, build_export, export_bundle
from balbot_cli.firmware.c_source import (
    c_comment_text,
    c_float,
    c_string_literal,
    generate_controller,
    generate_header,
)
from balbot_cli.firmware.config import controller_config
from balbot_cli.firmware.controller import Controller
from balbot_cli.firmware.json_export import generate_json
from balbot_cli.firmware.vectors import firmware_controller_config
from balbot_cli.robot.params import default_params_text, parse_params

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))
import firmware as fw  # noqa: E402

GOLDEN = Path(__file__).parent / "golden"
GCC = shutil.which("gcc")
GXX = shutil.which("g++")
needs_gcc = pytest.mark.tools("gcc")  # conftest need(): a skip naming the install (CI: fail)
needs_gxx = pytest.mark.tools("g++")
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
STRICT_CXX = ["-std=c++11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-x", "c++"]
# the controller itself must also be float-only and conversion-clean, at -O2 (array bounds)
CONTROLLER_FLAGS = [*STRICT, "-O2", "-Wdouble-promotion", "-Wconversion", "-Wshadow"]
G = 9.81


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", float(x)))[0]


def compile_c(args: list[str], cwd: Path, compiler: str | None = GCC) -> None:
    done = subprocess.run([compiler, *args], cwd=cwd, capture_output=True, text=True)
    assert done.returncode == 0, f"{' '.join(args)} failed:\n{done.stderr}"


@pytest.fixture(scope="module")
def lab_design(lab):
    return build_design(lab)


@pytest.fixture(scope="module")
def lab_bundle(lab):
    return build_export(lab, DesignOptions(), None)


# ----------------------------------------------------------------------------- literals
@pytest.mark.parametrize(("x", "text"), [
    (1.0, "1.0f"), (-2.0, "-2.0f"), (0.0, "0.0f"), (-0.0, "0.0f"), (0.01, "0.01f"),
    (-2.5e-05, "-2.5e-05f"), (1e10, "1e+10f"), (123456789.0, "123456789.0f"),
    (11.1, "11.1f"), (1e-50, "0.0f"),
])
def test_c_float_literals_are_valid_c(x, text):
    assert c_float(x) == text


@pytest.mark.parametrize("x", [math.inf, -math.inf, math.nan, 1e39])
def test_c_float_refuses_what_a_float_cannot_hold(x):
    with pytest.raises(ExportError):
        c_float(x)


def _midpoint_traps(count: int) -> list[float]:
    """Doubles whose own %.9g decimal rounds to a DIFFERENT float32 than they do.

    Just above a float32 midpoint, ``float32(x)`` rounds up while the 9-digit decimal of
    ``x`` may fall below the midpoint; ``c_float`` must notice and print float32(x).
    """
    rng = np.random.default_rng(7)
    out = []
    while len(out) < count:
        f = np.float32(rng.uniform(0.1, 1000.0))
        mid = (float(f) + float(np.nextafter(f, np.float32(np.inf)))) / 2  # exact in double
        x = math.nextafter(mid, math.inf)
        if f32(float(format(x, ".9g"))) != f32(x):
            out.append(x)
    return out


@needs_gcc
def test_c_float_round_trips_through_the_compiler(tmp_path):
    """gcc (not our own parser) reads every literal back: exactly float32(x)."""
    traps = _midpoint_traps(5)
    values = [0.01, 1.0 / 3.0, -65.71598087, 2 * math.pi / 1920, 1e-30, 3.4e38, -1.5e-45,
              16777217.0, *traps]
    body = ", ".join(c_float(v) for v in values)
    (tmp_path / "v.c").write_text(
        "#include <stdio.h>\n"
        f"static const float v[] = {{{body}}};\n"
        "int main(void) {\n  unsigned i;\n"
        "  for (i = 0; i < sizeof v / sizeof v[0]; ++i) printf(\"%a\\n\", (double)v[i]);\n"
        "  return 0;\n}\n")
    compile_c([*STRICT, "v.c", "-o", "v"], tmp_path)
    got = subprocess.run([tmp_path / "v"], capture_output=True, text=True, check=True).stdout
    assert [float.fromhex(s) for s in got.split()] == [f32(v) for v in values]


# ----------------------------------------------------------------------------- escaping
NASTY = [
    "*/ int x = 1; /*",
    "evil\n#define BALBOT_TS 0.5f\n",
    'quote " and \\ backslash at the end \\',
    "line splice \\\nint spliced = 1;",
    "trigraphs ??/ ??= ??' ??( ??! ??-",
    "// line comment */ /* again",
    "unicode caf\u00e9 \u2603 \U0001f916 and control \x1b\x7f\t\r",
    "<U+002A>/ looks like an escape",
]


@pytest.mark.parametrize("name", NASTY)
def test_comment_text_is_inert(name):
    text = c_comment_text(name)
    assert "*/" not in text and "/*" not in text and "//" not in text
    assert "\\" not in text and "??" not in text
    assert "\n" not in text and "\r" not in text and text.isascii() and text.isprintable()


def test_comment_text_is_one_to_one_and_keeps_plain_names():
    assert c_comment_text("lab-robot motor stator_2 (v1.0)") == "lab-robot motor stator_2 (v1.0)"
    escaped = [c_comment_text(n) for n in NASTY]
    assert len(set(escaped)) == len(NASTY)


def test_string_literal_escapes():
    assert c_string_literal('a"b\\c?') == '"a\\"b\\\\c\\?"'
    assert c_string_literal("\u00e9" + "1") == '"\\303\\2511"'  # octal: never eats the 1
    assert c_string_literal("??/") == '"\\?\\?\\057"'
    assert c_string_literal("*/ //") == '"\\052\\057 \\057\\057"'


def _nasty_bundle(base: ExportBundle, name: str) -> ExportBundle:
    return dataclasses.replace(base, robot_name=name, part_names=(name, "chassis " + name))


@needs_gcc
@pytest.mark.parametrize("name", NASTY)
def test_nasty_names_compile_and_do_not_inject(tmp_path, lab_bundle, name):
    bundle = _nasty_bundle(lab_bundle, name)
    (tmp_path / "balbot_gains.h").write_text(generate_header(bundle))
    for fname, text in generate_controller(bundle).items():
        (tmp_path / fname).write_text(text)
    (tmp_path / "only.c").write_text('#include "balbot_controller.h"\n')
    # even a naive reader sees exactly one comment on the name's line
    line = next(ln for ln in generate_header(bundle).splitlines() if "BALBOT_ROBOT_NAME" in ln)
    assert line.count("/*") == line.count("*/") == 1 and "//" not in line
    # the preprocessed header holds no code from the name (the macro is not expanded here)
    pre = subprocess.run([GCC, *STRICT, "-E", "-P", "only.c"], cwd=tmp_path,
                         capture_output=True, text=True)
    assert pre.returncode == 0, pre.stderr
    for marker in ("x = 1", "spliced", "0.5f", "again", "looks like"):
        assert marker not in pre.stdout
    # the string macro holds exactly the name's UTF-8 bytes
    (tmp_path / "name.c").write_text(
        '#include <stdio.h>\n#include "balbot_controller.h"\n'
        "int main(void) {\n  fputs(BALBOT_ROBOT_NAME, stdout);\n"
        "  return BALBOT_TS == 0.01f ? 0 : 3;\n}\n")
    compile_c([*STRICT, "name.c", "balbot_controller.c", "-lm", "-o", "name"], tmp_path)
    done = subprocess.run([tmp_path / "name"], capture_output=True)
    assert done.returncode == 0  # BALBOT_TS not redefined by the name
    assert done.stdout == name.encode("utf-8")
    if GXX is not None:
        compile_c([*STRICT_CXX, "-fsyntax-only", "name.c"], tmp_path, GXX)


# ----------------------------------------------------------------------------- header
def _float_literals(header: str) -> dict[str, list[str]]:
    """``static const float NAME = lit;`` and ``NAME[...] = {lit, ...};`` of a header."""
    out = {}
    for m in re.finditer(r"static const float (\w+)(\[[^\]]*\])? = ([^;]+);", header):
        lits = m.group(3).strip("{}").split(", ")
        out[m.group(1)] = lits
    return out


def _expected_floats(b: ExportBundle) -> dict[str, list[float]]:
    return {
        "BALBOT_TS": [b.Ts], "BALBOT_K": list(b.K), "BALBOT_KI": [b.Ki or 0.0],
        "BALBOT_NX": list(b.Nx), "BALBOT_NU": [b.Nu], "BALBOT_CF_DEN": list(b.cf_den),
        "BALBOT_CF_ACC_NUM": list(b.cf_acc_num), "BALBOT_CF_GYRO_NUM": list(b.cf_gyro_num),
        "BALBOT_CF_INCR_NUM": list(b.cf_incr_num), "BALBOT_VEL_GAIN": [b.vel_gain],
        "BALBOT_GEAR_RATIO": [b.gear_ratio], "BALBOT_RAD_PER_COUNT_WHEEL":
        [b.rad_per_count_wheel], "BALBOT_WHEEL_RADIUS": [b.wheel_radius],
        "BALBOT_WHEEL_DISTANCE": [b.wheel_distance], "BALBOT_V_MAX": [b.v_max],
        "BALBOT_DUTY_PER_VOLT": [b.duty_per_volt], "BALBOT_YAW_KP": [b.yaw_kp],
        "BALBOT_YAW_KI": [b.yaw_ki], **_firmware_floats(b),
    }


def _firmware_floats(b: ExportBundle) -> dict[str, list[float]]:
    """The derived firmware constants, from the bundle's primary numbers."""
    fw = b.firmware
    half = b.rad_per_count_wheel / 2            # gamma per count of enc_l + enc_r
    ppc = b.rad_per_count_wheel * b.wheel_radius / b.wheel_distance  # yaw per count diff
    csum_m = 2 / (b.rad_per_count_wheel * b.wheel_radius)
    xmax = b.v_max / b.yaw_ki
    return {
        "BALBOT_GDOT_PER_COUNT": [half / (b.velocity_window * b.Ts)],
        "BALBOT_HALF_RAD_PER_COUNT": [half], "BALBOT_PSI_PER_COUNT": [ppc],
        "BALBOT_CSUM_PER_M": [csum_m], "BALBOT_CDIFF_PER_RAD": [1 / ppc],
        "BALBOT_DUTY2_PER_VOLT": [2 * b.duty_per_volt], "BALBOT_INV_2PWM_MAX": [0.5 / b.pwm_max],
        "BALBOT_X_YAW_MAX": [xmax],
        "BALBOT_YAW_KP_C": [-b.yaw_kp * ppc], "BALBOT_YAW_KI_C": [-b.yaw_ki * b.Ts * ppc],
        "BALBOT_X_YAW_MAX_C": [xmax / (b.Ts * ppc)], "BALBOT_FALL_LIMIT": [fw.fall_limit],
        # set-points in q = 1/256 count
        "BALBOT_HALF_RAD_PER_Q": [half / 256], "BALBOT_X_CMD_Q": [csum_m * 256],
        "BALBOT_V_CMD_Q": [csum_m * b.Ts * 256], "BALBOT_PSI_CMD_Q": [256 / ppc],
        "BALBOT_W_CMD_Q": [b.Ts / ppc * 256],
        # the division-free tilt s (4 - c) / 3 = f_x (f_z A + B), s = -f_x / g, c = f_z / g
        "BALBOT_TILT_A": [1 / (3 * fw.gravity ** 2)], "BALBOT_TILT_B": [-4 / (3 * fw.gravity)],
        "BALBOT_TILT_C": [-1 / (3 * fw.gravity)], "BALBOT_TILT_D": [4 / 3],
        "BALBOT_G": [fw.gravity],
        # the Newton reciprocal's range: 2 PWM_MAX over the accepted bus voltages
        "BALBOT_V_BUS_MIN": [fw.v_bus_min], "BALBOT_V_BUS_MAX": [fw.v_bus_max],
        "BALBOT_SCALE_MIN": [2 * b.pwm_max / fw.v_bus_max],
        "BALBOT_SCALE_MAX": [2 * b.pwm_max / fw.v_bus_min],
    }


def test_header_numbers_are_the_python_controllers(lab, lab_bundle, lab_design):
    """Every float literal is %.9g-style with f, and parses to float32 of the config's value."""
    header = generate_header(lab_bundle)
    lits = _float_literals(header)
    expected = _expected_floats(lab_bundle)
    assert set(lits) == set(expected)
    for name, values in expected.items():
        assert len(lits[name]) == len(values), name
        for lit, v in zip(lits[name], values, strict=True):
            assert re.fullmatch(r"-?\d+\.\d*(e[+-]\d+)?f|-?\d+(\.\d*)?e[+-]\d+f", lit), lit
            assert len(re.sub(r"e.*|[-.f]", "", lit).lstrip("0")) <= 9, lit
            # derived constants: float64 formulas in another order, so one float32 ulp
            assert np.float32(lit[:-1]) == np.float32(v) or (
                name in _firmware_floats(lab_bundle)
                and abs(float(np.float32(lit[:-1])) - v) <= 2 ** -23 * abs(v)), (name, lit, v)
    # the bundle holds what the Python controller runs
    cfg = controller_config(lab_design, build_filter(lab))
    assert_close(lab_bundle.K, cfg.K, rtol=0, atol=0)
    assert lab_bundle.Ki == cfg.Ki and lab_bundle.Nu == cfg.Nu
    assert lab_bundle.duty_per_volt == cfg.duty_per_volt
    assert lab_bundle.rad_per_count_wheel == pytest.approx(2 * math.pi / (64 * 30), rel=1e-15)
    assert "#define BALBOT_HAS_INTEGRAL 1" in header
    assert "#define BALBOT_ENCODER_CPR 64" in header and "#define BALBOT_PWM_MAX 255" in header
    # the lab file: order 1, velocity window 30 ms = 3 samples at 10 ms
    assert "#define BALBOT_CF_ORDER 1" in header and "#define BALBOT_VEL_WINDOW 3" in header


@needs_gcc
def test_header_literals_round_trip_through_gcc(tmp_path, lab_bundle):
    """Print every BALBOT_ float constant from C with %a: exactly float32(value)."""
    (tmp_path / "balbot_gains.h").write_text(generate_header(lab_bundle))
    expected = _expected_floats(lab_bundle)
    scalars = {name for name, values in expected.items() if len(values) == 1} - {
        "BALBOT_K", "BALBOT_NX"}
    lines = []
    for name, values in expected.items():
        refs = [name] if name in scalars else [f"{name}[{i}]" for i in range(len(values))]
        lines += [f'  printf("%a\\n", (double){ref});' for ref in refs]
    (tmp_path / "rt.c").write_text('#include <stdio.h>\n#include "balbot_gains.h"\n'
                                   "int main(void) {\n" + "\n".join(lines) + "\n  return 0;\n}\n")
    compile_c([*STRICT, "rt.c", "-o", "rt"], tmp_path)
    got = subprocess.run([tmp_path / "rt"], capture_output=True, text=True, check=True).stdout
    want = [f32(v) for values in expected.values() for v in values]
    assert [float.fromhex(s) for s in got.split()] == want


def test_header_comment_block_states_the_contract(lab, lab_bundle):
    header = generate_header(lab_bundle)
    banner = header.split("*/", 1)[0]
    for text in ("gamma", "theta_dot", "[rad/s]", "u = Nu r - K (x_hat - Nx r) - Ki x_I",
                 "x_I[k+1] = x_I[k] + e_gamma", "conditional integration",
                 "no loss far", "BALBOT_RAMP_SPEED_Q", "common-mode priority",
                 "exact zero-order hold", "backward-euler", "fc = 0.2 Hz",
                 f"balbot {__version__}", "Robot: lab-robot", lab.sha256, "order 1",
                 "theta_acc = s (4 - c) / 3", "theta^5 / 30",
                 "Verdict: READY to flash: stable as implemented",
                 f"latency {lab.robot.latency * 1e3:.4g} ms",
                 "acc[2] = +9.81 m/s^2", "acc[0] < 0", "gyro[1] > 0"):
        assert text in banner, text
    assert not re.search(r"20\d\d-\d\d-\d\d|\d\d:\d\d:\d\d", header)  # no timestamps
    includes = re.findall(r"#include (\S+)", header)
    assert includes == ["<stdint.h>"]
    assert '#ifdef __cplusplus\nextern "C" {' in header
    assert header.startswith("/*") and header.endswith("#endif /* BALBOT_GAINS_H */\n")


def test_nominal_header_has_no_integral(lab):
    # without integral action the tilt recovery peaks above the lowest battery's headroom:
    # fragile, exported with --force (the header then says so)
    bundle = build_export(lab, DesignOptions(integral=False), None, force=True)
    header = generate_header(bundle)
    assert "#define BALBOT_HAS_INTEGRAL 0" in header
    assert "static const float BALBOT_KI = 0.0f;" in header
    assert json.loads(generate_json(bundle))["Ki"] is None


@needs_gcc
def test_header_compiles_as_c99(tmp_path, lab_bundle):
    (tmp_path / "balbot_gains.h").write_text(generate_header(lab_bundle))
    (tmp_path / "use.c").write_text(
        '#include "balbot_gains.h"\n#include "balbot_gains.h"\n'  # include guard
        "float use(void);\n"
        "float use(void) { return BALBOT_K[0] * BALBOT_TS + BALBOT_CF_DEN[BALBOT_CF_ORDER]"
        " + (float)BALBOT_PWM_MAX; }\n")
    compile_c([*STRICT, "-c", "use.c", "-o", "use.o"], tmp_path)


@needs_gxx
def test_header_compiles_as_cpp(tmp_path, lab_bundle):
    (tmp_path / "balbot_gains.h").write_text(generate_header(lab_bundle))
    for fname, text in generate_controller(lab_bundle).items():
        (tmp_path / fname).write_text(text)
    (tmp_path / "use.cpp").write_text(
        '#include "balbot_gains.h"\n#include "balbot_controller.h"\n'
        "float use();\nfloat use() { balbot_state_t s; balbot_init(&s, 0.0f);"
        " return BALBOT_K[1] + s.x_I; }\n")
    compile_c([*STRICT_CXX, "-c", "use.cpp", "-o", "use.o"], tmp_path, GXX)


def test_output_is_byte_identical_on_rerun(lab):
    a = build_export(lab, DesignOptions(), None)
    b = build_export(lab, DesignOptions(), None)
    assert generate_header(a) == generate_header(b)
    assert generate_json(a) == generate_json(b)
    assert generate_controller(a) == generate_controller(b)


@pytest.mark.parametrize(("generate", "golden"), [(generate_header, "lab_robot_gains.h"),
                                                  (generate_json, "lab_robot_gains.json")])
def test_golden_lab_robot(lab_bundle, update_golden, generate, golden):
    path = GOLDEN / golden
    text = generate(lab_bundle)
    if update_golden:
        path.parent.mkdir(exist_ok=True)
        path.write_text(text, encoding="utf-8", newline="\n")
    assert path.exists(), f"{path} missing: run `pytest --update-golden`"
    assert path.read_bytes() == text.encode("utf-8"), (
        f"{golden} differs from the generated output; if the change is intended, run"
        " `pytest tests/test_export.py --update-golden` and review the diff")


# ----------------------------------------------------------------------------- JSON
JSON_KEYS = ["schema_version", "tool", "robot", "parts", "params_sha256", "design_sha256",
             "abi_version", "implemented", "verdict", "units", "state_order", "state_units",
             "input", "control_law", "control_law_firmware", "integrator", "anti_windup",
             "discretization", "Ts", "rate_hz", "ts_us", "K", "Ki", "has_integral", "Nx",
             "Nu", "filter", "estimator", "velocity_window", "encoder", "kinematics",
             "gear_ratio", "wheel_radius", "wheel_distance", "v_max", "pwm_bits", "pwm_max",
             "duty_per_volt", "yaw", "clipping_order", "duty_rounding", "imu", "firmware"]


def test_json_has_the_headers_content_in_full_precision(lab, lab_bundle, lab_design):
    text = generate_json(lab_bundle)
    assert text.endswith("}\n") and text == json.dumps(json.loads(text), indent=2) + "\n"
    data = json.loads(text)
    assert list(data) == JSON_KEYS
    d = lab_design.design
    assert data["K"] == [float(k) for k in d.K] and data["Ki"] == d.Ki  # doubles, exact
    assert data["Nx"] == [float(v) + 0.0 for v in d.Nx] and data["Nu"] == d.Nu
    assert data["params_sha256"] == lab.sha256 and data["robot"] == "lab-robot"
    assert data["tool"] == f"balbot {__version__}"
    assert data["state_order"] == ["gamma", "theta", "gamma_dot", "theta_dot"]
    assert set(data["filter"]) == {"order", "method", "fc", "Tc", "den", "acc_num", "gyro_num",
                                   "incr_num", "warnings"}
    f = build_filter(lab).tilt
    assert data["filter"]["den"] == list(f.lp_den) and data["filter"]["acc_num"] == list(f.lp_num)
    assert data["encoder"]["counts_per_rev"] == 64
    assert data["encoder"]["rad_per_count_wheel"] == 2 * math.pi / (64 * 30.0)
    assert (data["yaw"]["kp"], data["yaw"]["ki"]) == (3.3, 0.7) and data["pwm_max"] == 255


def test_json_refuses_non_finite(lab_bundle):
    with pytest.raises(ExportError):
        generate_json(dataclasses.replace(lab_bundle, Ts=math.nan))
    with pytest.raises(ExportError):
        generate_header(dataclasses.replace(lab_bundle, K=(1.0, math.inf, 0.0, 0.0)))


# ----------------------------------------------------------------------------- C == Python
def build_c_controller(folder: Path, bundle: ExportBundle) -> Path:
    """Write the three exported files and the stdin/stdout runner, compile, return it."""
    (folder / "balbot_gains.h").write_text(generate_header(bundle))
    for fname, text in generate_controller(bundle).items():
        (folder / fname).write_text(text)
    compile_c([*CONTROLLER_FLAGS, "-c", "balbot_controller.c", "-o", "ctl.o"], folder)
    return fw.build_host(folder)


@dataclasses.dataclass(frozen=True)
class Scenario:
    name: str
    integral: bool = True
    theta0: float = 0.03
    x_ref: float = 0.2          # position command [m] at t_step
    t_step: float = 1.0
    psi_cmd: float = 0.1        # heading command [rad] at t_step
    kick: float = 0.0           # theta_dot impulse [rad/s] at t_kick (saturates)
    t_kick: float = 2.0
    n: int = 800
    anti_windup: bool = True
    filter_opts: FilterOptions = FilterOptions()
    axes: tuple[str, str, str] = ("x", "y", "z")  # [imu] axes of the robot


SCENARIOS = [
    Scenario("nominal start, integral, set-point step"),
    # a 1.6 rad/s kick saturates for 20+ samples and the robot recovers whatever the phase of
    # the set-point response (every step time within +-30 ms, either anti-windup setting);
    # 1.8 rad/s recovered or fell depending on +-10 ms of that phase (the firmware takes a
    # changed command within 3 samples), which made the closing assertion a coin toss
    Scenario("saturating: a kick", kick=1.6),
    Scenario("saturating, anti-windup off", kick=1.6, anti_windup=False),
    Scenario("nominal design (no integral)", integral=False, x_ref=0.0),
    Scenario("order-2 tustin filter, 0.1 Hz",
             filter_opts=FilterOptions(order=2, fc=0.1, method="tustin")),
    # (order 3 is stable as implemented only at low crossovers, e.g. 0.1 Hz, where its
    # float32 triple pole near z = 0.994 drifts 1.3e-5 rad from the float64 estimate)
    Scenario("IMU upside down (axes -x, y, -z)", axes=("-x", "y", "-z")),
    Scenario("IMU turned (axes y, -x, z)", axes=("y", "-x", "z"), x_ref=-0.1),
    Scenario("order-1 zoh filter, negative step", x_ref=-0.15,
             filter_opts=FilterOptions(order=1, method="zoh")),
]


def sensor_axis(name: str, body: tuple[float, float, float]) -> float:
    """What a sensor axis pointing along body axis ``name`` ("-z", "x", ...) reads."""
    value = body["xyz".index(name[-1])]
    return -value if name.startswith("-") else value


def closed_loop(design_result, cfg, sc: Scenario, seed: int = 1):
    """Run the Python controller against the linear ZOH model of the robot.

    Sensors: the specific force of a body at rest, in body axes x = -g sin(theta) + noise,
    z = g cos(theta) + noise, gyro = theta_dot + bias + noise, rotated into the sensor's axes
    by the scenario's mounting (written out here from ``axes``), encoder counts =
    floor(N (wheel - theta) cpr / (2 pi)) per wheel, yaw a pure integrator of the
    differential voltage; the robot is held still until the controller arms.  Every
    measurement is rounded to float32 BEFORE the Python controller sees it, so the recorded
    sequence is exactly what both controllers get.  Returns ``(samples, outputs)`` with
    samples in the test-vector format.
    """
    rng = np.random.default_rng(seed)
    d = design_result.design
    phi, gam = np.asarray(d.Phi), np.asarray(d.Gamma).ravel()
    est = cfg.estimator
    k_enc = est.gear_ratio * est.counts_per_rev / (2 * math.pi)
    half_track = est.wheel_distance / (2 * est.wheel_radius)  # wheel angle per rad of yaw
    x = np.array([0.0, sc.theta0, 0.0, 0.0])
    psi = 0.0
    ctl = Controller(cfg)
    ctl.reset(theta0=f32(sc.theta0))
    bias = 0.02  # rad/s gyro bias
    samples, outs = [], []
    for k in range(sc.n):
        if sc.kick and k == round(sc.t_kick / d.Ts):
            x[3] += sc.kick
        gamma, theta, _, theta_dot = x
        enc_l = math.floor(k_enc * (gamma - half_track * psi - theta))
        enc_r = math.floor(k_enc * (gamma + half_track * psi - theta))
        f_body = (-G * math.sin(theta) + 0.05 * rng.standard_normal(),
                  0.02 * rng.standard_normal(),
                  G * math.cos(theta) + 0.05 * rng.standard_normal())
        w_body = (0.005 * rng.standard_normal(), theta_dot + bias + 0.005 * rng.standard_normal(),
                  0.005 * rng.standard_normal())
        # sensor axis i reads sign * (body axis named by axes[i])
        acc = [f32(sensor_axis(a, f_body)) for a in sc.axes]
        gyro = [f32(sensor_axis(a, w_body)) for a in sc.axes]
        on = k * d.Ts >= sc.t_step
        x_ref, psi_cmd = f32(sc.x_ref if on else 0.0), f32(sc.psi_cmd if on else 0.0)
        out = ctl.step(Measurements(enc_left=enc_l, enc_right=enc_r, acc=tuple(acc),
                                    gyro=tuple(gyro)), x_ref=x_ref, psi_cmd=psi_cmd)
        samples.append({"in": {"enc_left": enc_l, "enc_right": enc_r, "acc": acc,
                               "gyro": gyro, "v_bus": 0.0, "x_cmd": x_ref, "v_cmd": 0.0,
                               "psi_cmd": psi_cmd, "yaw_rate_cmd": 0.0, "arm": 1}})
        outs.append(out)
        if out.mode == 2:
            x = phi @ x + gam * (0.5 * (out.u_l + out.u_r))
            psi += d.Ts * 2.0 * (out.u_r - out.u_l) * 0.5
        else:
            x = np.array([x[0], sc.theta0, 0.0, 0.0])
    return samples, outs


def assert_duties_match(duty_c, duty_py, u_c, u_py, dpv: float, vmax: float) -> int:
    """Duties equal, or off by one where the two voltages straddle a rounding boundary.

    ``floor(|u| dpv + 0.5)`` jumps at ``|u| dpv = k + 1/2``; the float32 and float64
    voltages differ by ~1e-6 V, so when one lies just below a jump and the other just
    above, the codes differ by one.  Returns how many samples did.
    """
    off = 0
    for dc, dp, uc, up in zip(duty_c, duty_py, u_c, u_py, strict=True):
        if dc == dp:
            continue
        assert abs(dc - dp) == 1, (dc, dp, uc, up)
        boundary = (min(abs(dc), abs(dp)) + 0.5) / dpv
        lo, hi = sorted((abs(uc), abs(up)))
        assert lo - 1e-6 * vmax <= boundary <= hi + 1e-6 * vmax, (dc, dp, uc, up)
        off += 1
    return off


@needs_gcc
@pytest.mark.parametrize("sc", SCENARIOS, ids=lambda s: s.name)
def test_c_controller_equals_python_controller(tmp_path, lab, sc):
    if sc.axes != ("x", "y", "z"):
        lab = parse_params(lab.text.replace('axes = ["x", "y", "z"]',
                                            "axes = [" + ", ".join(f'"{a}"' for a in sc.axes)
                                            + "]").encode(), source="mounted.toml")
        assert tuple(lab.robot.imu.axes) == sc.axes
    design = build_design(lab, DesignOptions(integral=sc.integral))
    filt = build_filter(lab, sc.filter_opts, ts=design.design.Ts)
    bundle = export_bundle(design, filt, anti_windup=sc.anti_windup, force=True)
    cfg = firmware_controller_config(design, filt, bundle)
    samples, outs = closed_loop(design, cfg, sc)
    build_c_controller(tmp_path, bundle)
    c = fw.replay_host(tmp_path, {"theta0": f32(sc.theta0), "samples": samples})
    assert len(c) == sc.n

    vmax = cfg.v_max
    col = {f: np.array([float(r[f]) for r in c]) for f in fw.OUT_FIELDS}
    py = {"u_l": [o.u_l for o in outs], "u_r": [o.u_r for o in outs],
          "duty_l": [o.duty_l for o in outs], "duty_r": [o.duty_r for o in outs],
          "e_gamma": [o.e_gamma for o in outs], "theta": [o.estimate.theta for o in outs],
          "gamma_dot": [o.estimate.gamma_dot for o in outs],
          "theta_dot": [o.estimate.theta_dot for o in outs], "e_psi": [o.e_psi for o in outs],
          "u_sum": [o.u_sum for o in outs], "u_unsat": [o.u_unsat for o in outs],
          "x_I": [o.x_I for o in outs], "saturated": [o.saturated for o in outs],
          "mode": [o.mode for o in outs]}
    py = {k: np.array(v, dtype=float) for k, v in py.items()}
    assert (col["mode"] == py["mode"]).all() and (col["mode"][-300:] == 2).all()
    # the estimates first (a mismatch there explains one in the voltages)
    assert_close(col["theta"], py["theta"], rtol=0, atol=1e-5, what="theta")
    assert_close(col["e_gamma"], py["e_gamma"], rtol=0, atol=1e-5, what="e_gamma")
    assert_close(col["gamma_dot"], py["gamma_dot"], rtol=0, atol=1e-3, what="gamma_dot")
    assert_close(col["theta_dot"], py["theta_dot"], rtol=0, atol=1e-3, what="theta_dot")
    assert_close(col["e_psi"], py["e_psi"], rtol=0, atol=1e-3, what="e_psi [counts]")
    # x_I sums ~N float32 roundings of gamma: compare what it contributes, Ki x_I [V]
    ki = cfg.Ki or 0.0
    assert_close(ki * col["x_I"], ki * py["x_I"], rtol=0, atol=1e-5 * vmax, what="Ki x_I")
    # the voltages, to float32 tolerance relative to the voltage limit, at every sample
    for f in ("u_l", "u_r", "u_sum"):
        assert_close(col[f], py[f], rtol=0, atol=1e-4 * vmax, what=f)
    # saturation flags agree except within float32 noise of the limit
    near_limit = np.abs(np.abs(py["u_unsat"]) - vmax) < 1e-4 * vmax
    assert ((col["saturated"] == py["saturated"]) | near_limit).all(), "saturation flags"
    for side in ("l", "r"):
        assert_duties_match(col[f"duty_{side}"], py[f"duty_{side}"], col[f"u_{side}"],
                            py[f"u_{side}"], cfg.duty_per_volt, vmax)

    saturated = py["saturated"].astype(bool)
    if sc.name.startswith("saturating"):
        assert saturated.sum() >= 5, "scenario should saturate"
        held = [k for k in range(sc.n - 1) if saturated[k] and py["x_I"][k + 1] == py["x_I"][k]
                and py["mode"][k + 1] == 2]
        assert bool(held) == sc.anti_windup  # the anti-windup branch ran (or not)
    if not sc.integral:
        assert (col["x_I"] == 0).all()
    # the loop is closed and well-behaved: the robot ends upright near its set-point
    assert abs(py["theta"][-1]) < 0.05


# ----------------------------------------------------------------------------- CLI
@pytest.fixture
def run(monkeypatch, capsys):
    """``balbot_cli.cli.app.main`` with the export commands (registered locally until cli.py is)."""
    from balbot_cli.cli import app as cli
    from balbot_cli.cli.commands.design import design as design_cmd
    from balbot_cli.cli.commands.export import export_controller_cmd, export_gains_cmd

    names = {c.name for c in cli.app.registered_commands}
    if "export-gains" not in names:
        local = typer.Typer(add_completion=False, pretty_exceptions_enable=False,
                            rich_markup_mode=None)
        local.command("export-gains")(export_gains_cmd)
        local.command("export-controller")(export_controller_cmd)
        local.command("design")(design_cmd)
        monkeypatch.setattr(cli, "app", local)

    def _run(*args: str) -> tuple[int, str, str]:
        code = cli.main(list(args))
        out, err = capsys.readouterr()
        return code, out, err

    return _run


def test_export_gains_stdout_and_file(run, tmp_path, lab_bundle):
    code, out, err = run("export-gains", "--format", "c")
    assert (code, out, err) == (0, generate_header(lab_bundle), "")
    target = tmp_path / "gains.h"
    code, out, err = run("export-gains", "--format", "c", "-o", str(target))
    assert (code, out, err) == (0, "", f"wrote {target}\n")
    assert target.read_text() == generate_header(lab_bundle)
    code, out, _ = run("export-gains", "--format", "json")
    doc = json.loads(out)
    assert code == 0 and len(doc.pop("test_vectors")["samples"]) > 300
    assert doc == json.loads(generate_json(lab_bundle))
    assert [p.name for p in tmp_path.iterdir()] == ["gains.h"]  # no temp files left


def test_export_gains_rerun_is_byte_identical(run, tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert run("export-gains", "--format", "json", "--ts", "0.005", "-o", str(a))[0] == 0
    assert run("export-gains", "--format", "json", "--ts", "0.005", "-o", str(b))[0] == 0
    assert a.read_bytes() == b.read_bytes()
    assert json.loads(a.read_text())["Ts"] == 0.005


def test_export_gains_bad_format_is_one_line_and_writes_nothing(run, tmp_path):
    target = tmp_path / "gains.h"
    code, out, err = run("export-gains", "--format", "x", "-o", str(target))
    assert (code, out, err) == (2, "", "balbot: error: --format: expected c or json, got 'x'\n")
    assert list(tmp_path.iterdir()) == []


def _other_params(tmp_path: Path) -> Path:
    other = tmp_path / "other.toml"
    other.write_text(default_params_text().replace('name = "lab-robot"', 'name = "other"'))
    return other


def test_design_file_round_trip_and_refusals(run, tmp_path, lab_bundle):
    saved = tmp_path / "design.json"
    assert run("design", "-o", str(saved))[0] == 0
    code, out, _ = run("export-gains", "--design", str(saved), "--format", "c")
    assert code == 0 and out == generate_header(lab_bundle)  # same numbers, same bytes

    foreign = tmp_path / "foreign.json"
    assert run("design", str(_other_params(tmp_path)), "-o", str(foreign))[0] == 0
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    target = out_dir / "gains.h"
    lab = tmp_path / "lab.toml"
    lab.write_text(default_params_text())
    code, out, err = run("export-gains", str(lab), "--design", str(foreign), "--format", "c",
                         "-o", str(target))
    assert code == 2 and out == "" and err.startswith("balbot: error: --design: ")
    assert "designed for other parameters" in err and err.count("\n") == 1
    code, _, err = run("export-controller", str(lab), "--design", str(foreign), "-o",
                       str(out_dir / "c"))
    assert code == 2 and "designed for other parameters" in err
    assert list(out_dir.iterdir()) == []
    # --design alone reads the file the design names (other.toml): accepted
    code, out, err = run("export-gains", "--design", str(foreign), "--format", "json")
    assert code == 0, err
    assert json.loads(out)["robot"] == "other"

    code, _, err = run("export-gains", "--design", str(saved), "--q", "1,1,1,1", "--no-integral",
                       "--format", "c")
    assert code == 2
    assert err == ("balbot: error: --design: cannot be combined with --q, --no-integral (the"
                   " saved design fixes the weights, Ts and integral action)\n")


@needs_gcc
def test_export_controller_writes_four_files_that_compile(run, tmp_path):
    folder = tmp_path / "fw" / "gen"  # created with its parents
    code, out, err = run("export-controller", "-o", str(folder))
    assert code == 0 and out == ""
    names = ["balbot_gains.h", "balbot_controller.h", "balbot_controller.c",
             "test_vectors.json"]
    assert err == "".join(f"wrote {folder / n}\n" for n in names)
    assert sorted(p.name for p in folder.iterdir()) == sorted(names)
    compile_c([*CONTROLLER_FLAGS, "-c", "balbot_controller.c", "-o", "c.o"], folder)
    first = {n: (folder / n).read_bytes() for n in names}
    assert run("export-controller", "-o", str(folder))[0] == 0  # overwrite, byte-identical
    assert {n: (folder / n).read_bytes() for n in names} == first


def test_export_controller_refuses_a_file_as_dir(run, tmp_path):
    blocker = tmp_path / "fw"
    blocker.write_text("keep me")
    code, out, err = run("export-controller", "-o", str(blocker))
    assert code == 2 and out == ""
    assert err == f"balbot: error: -o: {str(blocker)!r} exists and is not a folder\n"
    assert blocker.read_text() == "keep me" and list(tmp_path.iterdir()) == [blocker]
    code, _, err = run("export-controller")
    assert code == 2 and "-o" in err


def test_failed_generation_writes_nothing(run, tmp_path, monkeypatch):
    import balbot_cli.firmware.c_source as export_c

    def boom(bundle, prefix="balbot"):
        raise ExportError("synthetic failure")

    monkeypatch.setattr(export_c, "generate_controller", boom)
    folder = tmp_path / "fw"
    code, _, err = run("export-controller", "-o", str(folder))
    assert (code, err) == (1, "balbot: error: synthetic failure\n")
    assert not folder.exists()


@needs_gcc
def test_nasty_names_from_a_parameter_file_end_to_end(run, tmp_path):
    """The whole path: TOML name and part name -> export-controller -> gcc -> same bytes."""
    name = 'x */ int x = 1; /* " \\ ??/\n#define BALBOT_TS 0.5f'
    toml_name = name.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
    text = default_params_text().replace('name = "lab-robot"', f'name = "{toml_name}"')
    text = text.replace('name = "chassis"', 'name = "chassis */ int y = 2; /*"')
    params = tmp_path / "nasty.toml"
    params.write_text(text)
    folder = tmp_path / "fw"
    assert run("export-controller", str(params), "-o", str(folder))[0] == 0
    (folder / "name.c").write_text(
        '#include <stdio.h>\n#include "balbot_controller.h"\n'
        "int main(void) {\n  fputs(BALBOT_ROBOT_NAME, stdout);\n"
        "  return BALBOT_TS == 0.01f ? 0 : 3;\n}\n")
    compile_c([*STRICT, "name.c", "balbot_controller.c", "-lm", "-o", "name"], folder)
    done = subprocess.run([folder / "name"], capture_output=True)
    assert (done.returncode, done.stdout) == (0, name.encode("utf-8"))
    header = (folder / "balbot_gains.h").read_text()
    assert "chassis <U+002A>/ int y = 2; /<U+002A>" in header


@needs_gcc
def test_lost_filter_properties_are_stated_in_the_header(lab, tmp_path):
    import warnings as _w

    from balbot_cli.design.stages import build_design
    from balbot_cli.firmware.bundle import export_bundle
    from balbot_cli.firmware.c_source import generate_header
    from balbot_cli.warnings import BalbotWarning

    design = build_design(lab)
    with _w.catch_warnings():
        _w.simplefilter("ignore", BalbotWarning)
        filt = build_filter(lab, FilterOptions(order=2, method="zoh"), ts=design.design.Ts)
    header = generate_header(export_bundle(design, filt, force=True))
    assert filt.tilt.warnings and " *   WARNING: zoh: high-pass has only 1 zero at z = 1" in header
    (tmp_path / "balbot_gains.h").write_text(header)
    main = tmp_path / "main.c"
    main.write_text('#include "balbot_gains.h"\nint main(void) { return (int)BALBOT_TS; }\n')
    done = subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic",
                           str(main), "-o", str(tmp_path / "a.out")], capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr


@settings(max_examples=500, deadline=None)
@given(st.text(alphabet=st.characters(codec="utf-8"), max_size=40))
def test_comment_text_can_never_close_or_open_a_comment(text):
    from balbot_cli.firmware.c_source import c_comment_text

    out = c_comment_text(text)
    assert out.isascii() and out.isprintable()
    for bad in ("*/", "/*", "//", "\\", "??", "\n", "\r"):
        assert bad not in out
