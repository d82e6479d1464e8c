"""C99 export: the gains header and the reference controller, as strings.

:func:`generate_header` returns ``balbot_gains.h`` and :func:`generate_controller`
returns ``balbot_controller.h`` and ``balbot_controller.c``; nothing here writes a
file.  The fixed text of every file is a template in ``templates/`` (package data, read
with :mod:`importlib.resources`, see :func:`render_template`); the robot-dependent parts
(the numbers, the verdict, the checklist) come from one ``_emit_<section>()`` function
each and fill the template's ``${section}`` placeholders.

The reference controller implements, in float arithmetic, exactly the difference
equations of :meth:`balbot_cli.firmware.controller.Controller.step` (estimator, LQR with
integral action and conditional-integration anti-windup, yaw PI, saturation, duty
codes); the tests run both on the same recorded measurements and compare every
sample.  The controller sources do not depend on the robot: every number lives in
``balbot_gains.h``.

Untrusted text (robot and part names from the parameter file) reaches the C only
through :func:`c_comment_text` and :func:`c_string_literal`.

*Templates.* One substitution scheme for every template (the C files here, the Arduino
and PlatformIO files of :mod:`.layout`): :class:`string.Template` with braced
``${name}`` placeholders only and ``$$`` for a literal ``$``; a placeholder without a
value, a value without a placeholder, a bare ``$name`` or a lone ``$`` raise
:class:`TemplateError` (:func:`fill_template`).  Every template ends with a newline, the
``controller_banner.inc`` fragment too, so its ``${banner}`` stands on a line of its own
right above the line that follows it in the output.  Templates hold the ``balbot_`` /
``BALBOT_`` names and ``--prefix`` renames them in the rendered text (:func:`apply_prefix`);
only ``library.properties``, which carries the robot name unrenamed, takes ``${prefix}``.

*Size.* Over 800 lines: all Python, the number formatting, the banner's variable
parts, the ``#define`` tables (less the macros of a sensor the robot does not have: a
gyro-only or accelerometer-only robot's header leaves them out, so no C that reads that
sensor compiles; a Kalman robot's has the filter's matrices instead of the complementary
filter's), the template loader and the prefix renaming; they are the one place the
robot's numbers become C text.  The fixed C
(about 870 lines) is in ``templates/``: ``balbot_gains.h``, ``controller_banner.inc``,
``balbot_controller.h`` and ``balbot_controller.c``.
"""

from __future__ import annotations

import functools
import math
import re
import struct
from collections.abc import Sequence
from fractions import Fraction
from importlib import resources
from string import Template
from typing import TYPE_CHECKING

from ..errors import ExportError, OptionError
from .bundle import ExportBundle
from .controller import Q_BITS, SetpointScales, tilt_constants

if TYPE_CHECKING:
    from ..robot.params import Robot
    from .imu_chips import ImuChipConfig

__all__ = [
    "GAINS_HEADER", "CONTROLLER_HEADER", "CONTROLLER_SOURCE", "IMU_HEADER", "TELEMETRY_HEADER",
    "ABI_VERSION",
    "TEMPLATES", "CONTROLLER_BANNER", "TemplateError", "template_text", "template_placeholders",
    "fill_template", "render_template", "generate_header", "generate_controller",
    "generate_imu_header", "robot_of", "c_float", "c_comment_text", "c_string_literal",
]

GAINS_HEADER = "balbot_gains.h"
CONTROLLER_HEADER = "balbot_controller.h"
CONTROLLER_SOURCE = "balbot_controller.c"
#: the sketch's IMU driver (:func:`generate_imu_header`), next to the sketch
IMU_HEADER = "balbot_imu.h"
#: the sketch's telemetry frames (no placeholders; :mod:`.telemetry` decodes them)
TELEMETRY_HEADER = "balbot_telemetry.h"

#: bumped whenever the gains header and the controller sources stop fitting each other
ABI_VERSION = 3

#: the controller files' shared opening comment, ``${banner}`` of both (a fragment)
CONTROLLER_BANNER = "controller_banner.inc"

#: every file in ``templates/``: this module's and :mod:`.layout`'s
TEMPLATES = (GAINS_HEADER, CONTROLLER_BANNER, CONTROLLER_HEADER, CONTROLLER_SOURCE,
             IMU_HEADER, TELEMETRY_HEADER, "Balance.ino", "library.properties",
             "platformio.ini")


# --------------------------------------------------------------------------- templates
class TemplateError(ValueError):
    """A template and the values given to it do not fit (a bug in balbot, not in the input):
    a placeholder without a value or a value without a placeholder, a ``$`` that is neither
    ``${name}`` nor ``$$``, a value that is not a string, or an unknown template."""


@functools.cache
def template_text(name: str) -> str:
    """The text of ``templates/<name>`` (package data, through :mod:`importlib.resources`).

    Raises
    ------
    TemplateError
        ``name`` is not one of :data:`TEMPLATES` or the file is missing.
    """
    if name not in TEMPLATES:
        raise TemplateError(f"unknown template {name!r} (known: {', '.join(TEMPLATES)})")
    path = resources.files("balbot_cli.firmware") / "templates" / name
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TemplateError(f"template {name!r} is missing from the package"
                            " (package data: balbot_cli/firmware/templates/*)") from None


def template_placeholders(text: str, source: str = "<template>") -> frozenset[str]:
    """The ``${name}`` placeholders of ``text``; :class:`TemplateError` on any other ``$``
    (``$$`` is a literal ``$``)."""
    names = set()
    for m in Template.pattern.finditer(text):
        if m.group("braced") is not None:
            names.add(m.group("braced"))
        elif m.group("escaped") is None:
            line = text.count("\n", 0, m.start()) + 1
            raise TemplateError(f"{source}, line {line}: a '$' must start a ${{name}}"
                                " placeholder or be doubled ('$$')")
    return frozenset(names)


def fill_template(text: str, values: dict[str, str], source: str = "<template>") -> str:
    """``text`` with every ``${name}`` replaced by ``values[name]`` and ``$$`` by ``$``.

    Strict both ways: every placeholder needs a value and every value a placeholder; the
    values are strings (formatting numbers is the caller's job) and are not scanned again.

    Raises
    ------
    TemplateError
        Missing or unused values, a malformed ``$``, a value that is not a string.
    """
    names = template_placeholders(text, source)
    missing = sorted(names - values.keys())
    unused = sorted(values.keys() - names)
    if missing or unused:
        raise TemplateError(f"{source}: placeholders without a value: {missing or 'none'};"
                            f" values without a placeholder: {unused or 'none'}")
    bad = sorted(k for k, v in values.items() if not isinstance(v, str))
    if bad:
        raise TemplateError(f"{source}: values must be strings: {bad}")
    return Template(text).substitute(values)


def render_template(name: str, /, **values: str) -> str:
    """Template ``name`` of :data:`TEMPLATES` filled with ``values`` (:func:`fill_template`)."""
    return fill_template(template_text(name), values, name)


# --------------------------------------------------------------------------- literals
def _f32(x: float) -> float:
    """``x`` rounded to the nearest float32 (as a Python float); ExportError on overflow."""
    try:
        return struct.unpack("<f", struct.pack("<f", x))[0]
    except OverflowError:
        raise ExportError(f"{x!r} does not fit a C float (|x| > 3.40282347e+38)") from None


def _f32_bits(x: float) -> int:
    return struct.unpack("<I", struct.pack("<f", x))[0]


def _f32_from_bits(bits: int) -> float:
    return struct.unpack("<f", struct.pack("<I", bits))[0]


def _parses_to(literal: str, target: float) -> bool:
    """True when the decimal ``literal`` rounds (correctly, directly) to float32 ``target``.

    A C compiler rounds a decimal constant straight to float; going through a
    double first can differ in rare midpoint cases, so compare exact rationals with
    the float32 neighbours of ``target`` and accept only a strict nearest.
    """
    q = abs(Fraction(literal))
    t = abs(target)
    bits = _f32_bits(t)
    d = abs(Fraction(t) - q)
    for nb in (bits - 1, bits + 1):
        if nb < 0:
            continue
        other = _f32_from_bits(nb)
        if math.isfinite(other) and abs(Fraction(other) - q) <= d:
            return False
    return True


def c_float(x: float) -> str:
    """A C99 float literal for ``x``: ``%.9g`` digits and an ``f`` suffix.

    ``1.0`` prints as ``1.0f`` (``1f`` is not C), ``-0.0`` as ``0.0f``.  The
    literal always denotes ``float32(x)`` exactly: ``%.9g`` of ``x`` is used when a
    compiler rounds it to ``float32(x)``, else (a decimal too close to a float32
    midpoint) ``%.9g`` of ``float32(x)``, which always round-trips.

    Raises
    ------
    ExportError
        ``x`` is not finite or does not fit a float.
    """
    x = float(x)
    if not math.isfinite(x):
        raise ExportError(f"cannot export the non-finite number {x!r}")
    target = _f32(x)
    if target == 0.0:
        return "0.0f"
    text = format(x, ".9g")
    if not _parses_to(text, target):
        text = format(target, ".9g")
    if not any(c in text for c in ".e"):
        text += ".0"
    return text + "f"


def c_comment_text(text: str) -> str:
    """``text`` made safe inside a ``/* ... */`` comment line.

    Letters, digits, space and ``-_.,:;+=()[]{}#!@$%&~|^`` pass through, and so does a
    ``/`` that does not follow another ``/``; every other character (``*``, a second
    ``/``, ``\\``, ``?``, quotes, control characters such as newlines, ``<``, ``>``,
    non-ASCII) becomes ``<U+hhhh>`` (hex code point).  ``*`` never passes, so the
    result has no ``*/`` and no ``/*``; it has no ``//``, no backslash (no line splice),
    no ``??`` (no trigraph) and no line break, and the mapping is one-to-one.
    """
    out: list[str] = []
    for ch in str(text):
        if ch.isascii() and (ch.isalnum() or ch in " -_.,:;+=()[]{}#!@$%&~|^"):
            out.append(ch)
        elif ch == "/" and not (out and out[-1] == "/"):  # a lone slash: never "//", "/*"
            out.append(ch)
        else:
            out.append(f"<U+{ord(ch):04X}>")
    return "".join(out)


def c_string_literal(text: str) -> str:
    """``text`` as a C string literal (UTF-8 bytes), quotes included.

    Printable ASCII passes except ``"``, ``\\`` and ``?`` (escaped as ``\\"``,
    ``\\\\``, ``\\?``: no trigraph can form) and ``*``, ``/`` (octal, so that not
    even a naive comment stripper sees ``/*``, ``*/`` or ``//``); every other byte is a
    three-digit octal escape, which cannot swallow a following digit.
    """
    out = ['"']
    for byte in str(text).encode("utf-8"):
        ch = chr(byte)
        if ch in '"\\?':
            out.append("\\" + ch)
        elif 0x20 <= byte < 0x7F and ch not in "*/":
            out.append(ch)
        else:
            out.append(f"\\{byte:03o}")
    out.append('"')
    return "".join(out)


def _array(name: str, values: Sequence[float], size: str, comment: str) -> str:
    body = ", ".join(c_float(v) for v in values)
    return f"/* {comment} */\nstatic const float {name}[{size}] = {{{body}}};"


def _const(name: str, value: float, comment: str) -> str:
    return f"static const float {name} = {c_float(value)}; /* {comment} */"


def _define(name: str, value: str, comment: str) -> str:
    return f"#define {name} {value} /* {comment} */"


# --------------------------------------------------------------------------- gains header
def _banner_values(b: ExportBundle) -> dict[str, str]:
    """The variable parts of the ``balbot_gains.h`` opening comment."""
    if b.integral:
        integral = ("yes (BALBOT_HAS_INTEGRAL 1, BALBOT_KI_NEGATIVE"
                    f" {1 if (b.Ki or 0.0) < 0 else 0}).")
        if b.anti_windup:
            anti = ("conditional integration: the x_I update is skipped when u is saturated\n"
                    " *   (|u| > v_lim) and (-Ki (y - r)) u > 0, i.e. the update would"
                    " push u\n *   further into saturation (BALBOT_ANTI_WINDUP 1).")
        else:
            anti = "off: x_I is always updated (BALBOT_ANTI_WINDUP 0)."
    else:
        integral = "no, nominal design (BALBOT_HAS_INTEGRAL 0, BALBOT_KI = 0, x_I stays 0)."
        anti = "not applicable (no integrator)."
    return dict(
        version=c_comment_text(b.tool_version), robot=c_comment_text(b.robot_name),
        sha=c_comment_text(b.params_sha256),
        parts=", ".join(c_comment_text(p) for p in b.part_names) or "none",
        integral=integral, anti_windup=anti, ts=format(b.Ts, ".9g"),
        estimator=_estimator_lines(b),
        filter_warnings=_sensor_lines(b) + ("" if b.kalman is not None
                                            else _filter_warnings(b.filter_warnings)),
        tilt_use=_KALMAN_TILT_USE if b.kalman is not None else _CF_TILT_USE,
        verdict=_verdict_lines(b),
        axes=c_comment_text(" ".join(b.imu_axes)), checklist=_checklist(b),
        design=b.design_sha256, tilt_err=format(b.firmware.tilt_error_bound(), ".2g"))


#: the banner's estimator paragraph for the complementary filter (``${estimator}``) ...
_CF_BANNER = """\
 * Complementary tilt filter: order {order}, {method},
 *   fc = {fc} Hz, Tc = 1/(2 pi fc) = {tc} s.
 *   theta_hat = H(z) theta_acc + (1 - H(z)) theta_gyro, theta_acc ~ atan2(-f_x, f_z) (below)
 *   with (f_x, f_z) the accelerometer's specific force in BODY axes and w_y the body
 *   pitch rate (raw sensor axes mapped by BALBOT_IMU_BODY_{{X,Y,Z}}_{{AXIS,SIGN}}),
 *   H(z) = BALBOT_CF_ACC_NUM / BALBOT_CF_DEN, 1 - H(z) = BALBOT_CF_GYRO_NUM / BALBOT_CF_DEN,
 *   theta_gyro[k] = theta_gyro[k-1] + BALBOT_TS w_y (descending powers of z).
 *   Realized without the gyro integral as theta_hat = theta_acc + D(z) v,
 *   v = BALBOT_TS w_y - (theta_acc[k] - theta_acc[k-1]),
 *   D(z) = (1 - H(z)) / (1 - z^-1) = BALBOT_CF_INCR_NUM / BALBOT_CF_DEN (DF2T).
"""
#: ... and for the Kalman filter (``[estimator] kind = "kalman"``)
_KALMAN_BANNER = """\
 * Estimator: steady-state Kalman filter ([estimator] kind = "kalman"; BALBOT_KALMAN 1,
 *   the BALBOT_KF_* numbers below) in place of a complementary tilt filter and a velocity
 *   window, on the plant's model at Ts with the latency ({latency} ms: d = BALBOT_KF_D = {d}
 *   whole samples).
{state_lines} *   Per good sample, then the law on s[k|k]:
 *     s[k|k] = s[k|k-1] + L (y - C s[k|k-1] - D u[k-1-d]);  theta = s[1] + trim,
 *     gamma_dot = s[2], theta_dot = s[3] (straight from the filter, no velocity window);
 *   a rejected sample is not read (s[k|k] = s[k|k-1]; the law holds the last estimate).
 *   At the end of every step, with u[k] the common-mode command sent (u_sum; 0 V while
 *   not armed): s[k+1|k] = F s[k|k] + G0 u[k-d] + G1 u[k-d-1], F = diag(Phi, 1, 0, 0)
 *   (the bias a random walk, the disturbances white).  The first sample after balbot_init
 *   puts gamma at enc + theta; the arming restart (first sample of each settle run) puts
 *   theta at the accelerometer tilt, gamma at the encoders plus it, the rates and the
 *   disturbances and the bias estimate at 0 (not trusted after a fall or handling).
"""
#: the end of the banner's accelerometer paragraph (``${tilt_use}``)
_CF_TILT_USE = ("the complementary filter uses theta_acc only below fc\n"
                " *   and the integral action removes the effect of a constant tilt bias on the"
                " position.\n"
                " * Velocities: real derivative (x[k] - x[k - N_w]) / (N_w Ts), N_w ="
                " BALBOT_VEL_WINDOW, on\n"
                " *   the int32 count sum: gamma_dot = d(enc_l + enc_r) BALBOT_GDOT_PER_COUNT +"
                " theta_dot.")
_KALMAN_TILT_USE = ("the Kalman filter reads f_x, f_z themselves (linearized\n"
                    " *   at the trim), theta_acc only the arming restart and its check; the"
                    " integral action\n"
                    " *   removes the effect of a constant tilt bias on the position.\n"
                    " * Velocities: gamma_dot and theta_dot are the Kalman filter's (no velocity"
                    " window).")

#: units of the Kalman filter's states and measurements
_KF_UNITS = {"gamma": "rad", "theta": "rad, from the trim", "gamma_dot": "rad/s",
             "theta_dot": "rad/s", "gyro_bias": "rad/s", "voltage_dist": "V",
             "torque_dist": "N m", "enc": "rad", "gyro": "rad/s", "f_x": "m/s^2",
             "f_z": "m/s^2"}


def _estimator_lines(b: ExportBundle) -> str:
    """The banner's estimator paragraph: the complementary filter's or the Kalman filter's."""
    k = b.kalman
    if k is None:
        return _CF_BANNER.format(order=b.filter_order, method=c_comment_text(b.filter_method),
                                 fc=format(b.filter_fc, ".9g"), tc=format(b.filter_Tc, ".9g"))
    import textwrap

    text = (f"State s = [{', '.join(f'{n} [{_KF_UNITS[n]}]' for n in k.states)}];"
            f" measurements y = [{', '.join(k.outputs)}]: enc = (enc_l + enc_r)"
            " BALBOT_HALF_RAD_PER_COUNT (+ the trim), the wheel angle relative to the body"
            + ("; gyro = w_y, the body pitch rate" if "gyro" in k.outputs else "")
            + ("; f_x, f_z the body specific force less its reading at rest at the trim"
               " (BALBOT_KF_F_TRIM_X, _Z), before the tilt clamp below"
               if "f_x" in k.outputs else "") + ".")
    state_lines = "".join(f" *   {w}\n" for w in textwrap.wrap(text, 84))
    return _KALMAN_BANNER.format(latency=format(b.latency * 1e3, ".4g"), d=k.whole,
                                 state_lines=state_lines)


def _verdict_lines(b: ExportBundle) -> str:
    """Banner lines with the verdict: ready, fragile (the failed floors) or unstable."""
    lat = f"latency {b.latency * 1e3:.4g} ms"
    if b.verdict_level == "ready":
        return (" * Verdict: READY to flash: stable as implemented (estimator and"
                f" {lat} in the loop),\n *   largest |z| = {b.spectral_radius:.6g}, every"
                " [requirements] floor met.\n")
    if b.implemented_stable:
        lines = [f" * Verdict: FRAGILE: stable as implemented ({lat}, largest |z| ="
                 f" {b.spectral_radius:.6g})",
                 " *   but NOT READY to flash; exported with --force. Failed floors:"]
        from ..design.readiness import Floor

        lines += [f" *   - {c_comment_text(Floor(*f).describe())}" for f in b.failed_floors]
        return "\n".join(lines) + "\n"
    return (f" * Verdict: UNSTABLE AS IMPLEMENTED ({lat}, largest |z| ="
            f" {b.spectral_radius:.6g}); exported with --force.\n"
            " *   Do not flash this on a robot: change the crossover, order or weights.\n")


def _raw(b: ExportBundle, body_axis: int, name: str, body_sign: int) -> str:
    """The raw reading that carries body axis ``body_axis``, with the sign it shows when the
    body-axis value has sign ``body_sign``: ``("acc[2]", "+")``."""
    index, sign = b.imu_body_axes[body_axis]
    return f"{name}[{index}]", "+" if sign * body_sign > 0 else "-"


def _checklist(b: ExportBundle) -> str:
    g = format(b.gravity, ".4g")
    az, az_s = _raw(b, 2, "acc", +1)
    ax, ax_s = _raw(b, 0, "acc", -1)
    gy, gy_s = _raw(b, 1, "gyro", +1)
    rows = []
    if b.sensors != "gyro":
        rows += [
            f"upright at rest:         {az} = {az_s}{g} m/s^2 (specific force: +g up), others"
            " ~ 0",
            f"tilted forward (+theta): {ax} {'<' if ax_s == '-' else '>'} 0"
            " (body x reads -g sin(theta))"]
    if b.sensors != "accel":
        rows.append(f"pitching forward:        {gy} {'>' if gy_s == '+' else '<'} 0 [rad/s]")
    rows += [
        "wheels rolling forward (body held upright): enc_left and enc_right increase",
        "turning left (right wheel forward, left back): enc_right - enc_left increases",
    ]
    return "".join(f" *   {r}\n" for r in rows)


#: the banner's lines for a robot with one sensor (a robot with both: none)
_SENSOR_LINES = {
    "gyro": ("SENSORS: gyroscope only (no [imu.accelerometer]; BALBOT_NO_ACCEL): the filter runs"
             " with the accelerometer input at zero, theta_acc = BALBOT_THETA_TRIM (0 without"
             " a trim), so theta_hat is the gyro integral high-passed by 1 - H(z), a leaky"
             " integration leaking toward the trim at fc; a gyro bias b leaves the tilt error"
             " b Tc (order 1), a constant tilt is not seen.  Start the robot upright and still"
             " (the sketch calibrates the gyro offset before arming).  in.acc is never read;"
             " there is no f_z attitude check (arming, lying on a side)."),
    "accel": ("SENSORS: accelerometer only (no [imu.gyroscope]; BALBOT_NO_GYRO): the filter runs"
              " with the gyro input at zero, theta_hat = H(z) theta_acc (the low-passed"
              " accelerometer tilt, the robot's acceleration in it), theta_dot its real"
              " derivative.  in.gyro is never read."),
}


#: the same for a robot with the Kalman filter
_KALMAN_SENSOR_LINES = {
    "gyro": ("SENSORS: gyroscope only (no [imu.accelerometer]; BALBOT_NO_ACCEL): the Kalman"
             " filter has no f_x, f_z rows and no disturbance states; the arming restart"
             " puts the tilt at BALBOT_THETA_TRIM (0 without a trim): start the robot upright"
             " and still.  in.acc is never read; there is no f_z attitude check (arming, lying on"
             " a side)."),
    "accel": ("SENSORS: accelerometer only (no [imu.gyroscope]; BALBOT_NO_GYRO): the Kalman"
              " filter has no gyro row and no gyro bias state.  in.gyro is never read."),
}


def _sensor_lines(b: ExportBundle) -> str:
    """Banner lines that say which sensor is missing (both: empty)."""
    import textwrap

    text = (_KALMAN_SENSOR_LINES if b.kalman is not None else _SENSOR_LINES).get(b.sensors)
    if text is None:
        return ""
    wrapped = textwrap.wrap(c_comment_text(text), 84)
    lines = [f" *   {wrapped[0]}", *(f" *     {w}" for w in wrapped[1:])]
    return "".join(f"{line}\n" for line in lines)


def _filter_warnings(messages: Sequence[str]) -> str:
    """Banner lines for the properties the filter's discretization loses (none: empty)."""
    import textwrap

    lines = []
    for m in messages:
        wrapped = textwrap.wrap(c_comment_text(m), 84)
        lines += [f" *   WARNING: {wrapped[0]}", *(f" *     {w}" for w in wrapped[1:])]
    return "".join(f"{line}\n" for line in lines)


def _emit_identity(b: ExportBundle) -> str:
    return "\n".join([
        _define("BALBOT_ABI_VERSION", str(ABI_VERSION),
                "layout of this header the controller sources expect"),
        _define("BALBOT_ROBOT_NAME", c_string_literal(b.robot_name), "robot name (UTF-8)"),
        _define("BALBOT_PARAMS_SHA256", c_string_literal(b.params_sha256),
                "SHA-256 of the parameter file"),
        _define("BALBOT_DESIGN_SHA256", c_string_literal(b.design_sha256),
                "SHA-256 of the whole design"),
        _define("BALBOT_TOOL_VERSION", c_string_literal(b.tool_version), "balbot version"),
    ])


def _emit_lqr(b: ExportBundle) -> str:
    return "\n".join([
        _const("BALBOT_TS", b.Ts, "sample period [s]"),
        _define("BALBOT_TS_US", f"{b.ts_us}L", "sample period [us] (integer, for timers)"),
        (_define("BALBOT_RATE_HZ", str(b.rate_hz), "sample rate [Hz] (integer, for timers)")
         if b.rate_hz is not None else
         "/* BALBOT_RATE_HZ: not defined, 1 / BALBOT_TS is not an integer */"),
        _define("BALBOT_HAS_INTEGRAL", "1" if b.integral else "0",
                "1: integral action on gamma"),
        _define("BALBOT_ANTI_WINDUP", "1" if b.anti_windup else "0",
                "1: conditional integration at the voltage limit"),
        _array("BALBOT_K", b.K, "4",
               "state feedback [V/rad, V/rad, V/(rad/s), V/(rad/s)]"),
        _const("BALBOT_KI", 0.0 if b.Ki is None else b.Ki, "integrator gain [V/(rad*sample)]"),
        _define("BALBOT_KI_NEGATIVE", "1" if (b.Ki or 0.0) < 0.0 else "0",
                "sign of Ki, for the anti-windup test without a product"),
        _array("BALBOT_NX", b.Nx, "4", "state feedforward per rad of set-point"),
        _const("BALBOT_NU", b.Nu, "input feedforward [V/rad]"),
    ])


def _matrix(name: str, values: Sequence[float], cols: int, size: str, comment: str,
            row_notes: Sequence[str]) -> str:
    """A row-major ``static const float`` array, one row per line with its note."""
    rows = [values[i:i + cols] for i in range(0, len(values), cols)]
    body = [f"    {', '.join(c_float(v) for v in row)}, /* {note} */"
            for row, note in zip(rows, row_notes, strict=True)]
    return "\n".join([f"/* {comment} */", f"static const float {name}[{size}] = {{", *body,
                      "};"])


def _emit_kalman(b: ExportBundle) -> str:
    """The Kalman filter's numbers (``[estimator] kind = "kalman"``; in place of the
    complementary filter's): sizes, ``Phi`` (F's plant block), ``G0``, ``G1``, ``C``, ``D``,
    ``L``, the accelerometer's reading at the trim."""
    k = b.kalman
    assert k is not None
    su = [f"{n} [{_KF_UNITS[n]}]" for n in k.states]
    yu = [f"{n} [{_KF_UNITS[n]}]" for n in k.outputs]
    plant = su[:4]
    lines = [
        "/* estimator: the steady-state Kalman filter ([estimator] kind = \"kalman\"), in"
        " place of",
        "   the complementary filter and the velocity window (banner above).  Filter state s,",
        *(f"   {i}: {n}" for i, n in enumerate(su)),
        "   measurements y (the sensors there are),",
        *(f"   {j}: {n}" for j, n in enumerate(yu)),
        "   Matrices row-major, entry [i][j] at [i * columns + j], in the units of the row's",
        "   quantity per unit of the column's (F, G per sample).  The step forms only the",
        "   products that are not 0 or 1 by construction (balbot checks it at export): Phi's",
        "   first column is [1, 0, 0, 0] and the accelerometer rows of C have 0 on gamma and",
        "   the bias (translation invariance), enc = gamma - theta, gyro = theta_dot + bias;",
        "   the disturbances are 0 in every prediction, so their columns of C and rows of L",
        "   are not read either */",
        _define("BALBOT_KALMAN", "1", "the Kalman filter estimates the state"),
        _define("BALBOT_KF_N", str(k.n), "filter states"),
        _define("BALBOT_KF_P", str(k.p), "measurements"),
        _define("BALBOT_KF_D", str(k.whole),
                "d: whole samples of the latency (u[k-d] and u[k-d-1] act over the period)"),
        _define("BALBOT_KF_HAS_BIAS", "1" if k.bias is not None else "0",
                "1: a gyro bias state (a random walk)"),
        *([_define("BALBOT_KF_BIAS", str(k.bias), "its index in s")] if k.bias is not None
          else []),
        _define("BALBOT_KF_NC", str(k.carried),
                "states carried from sample to sample (the plant's, the bias): the"
                " disturbances are 0 in every prediction and their update is never used"),
        *([_define("BALBOT_KF_USE_FZ", "1" if k.uses_fz else "0",
                   "1: f_z moves the estimate (0: its column of L is 0, f_z is not read)")]
          if "f_z" in k.outputs else []),
        _matrix("BALBOT_KF_PHI", k.phi, 4, "16",
                "Phi (4 x 4), the plant block of F = diag(Phi, 1, 0, 0): F is 1 on the bias"
                " and 0 on the disturbances (white, not carried), so only Phi is stored",
                plant),
        _array("BALBOT_KF_G0", k.g0, "4",
               "G0 = [Gamma0; 0]: the plant rows, per V of u[k-d] (held from the latency on)"),
        _array("BALBOT_KF_G1", k.g1, "4",
               "G1 = [Gamma1; 0]: the plant rows, per V of u[k-d-1] (held until the latency)"),
        _matrix("BALBOT_KF_C", k.C, k.n, "BALBOT_KF_P * BALBOT_KF_N",
                "C (p x n): y = C s + D u[k-1-d]; each row per unit of s's entries", yu),
        _array("BALBOT_KF_DU", k.D, "BALBOT_KF_P",
               "D: each measurement per V of u[k-1-d] (the voltage held just before the"
               " sample)"),
        _matrix("BALBOT_KF_L", k.L, k.p, "BALBOT_KF_N * BALBOT_KF_P",
                "L (n x p), the measurement-update gain: s[k|k] = s[k|k-1] + L (y - C s[k|k-1]"
                " - D u[k-1-d]); each row per unit of y's entries", su),
    ]
    if "f_x" in k.outputs:
        lines += [
            _const("BALBOT_KF_F_TRIM_X", k.f_trim[0],
                   "body f_x at rest at the trim, subtracted from the reading [m/s^2]"),
            _const("BALBOT_KF_F_TRIM_Z", k.f_trim[1],
                   "body f_z at rest at the trim, subtracted from the reading [m/s^2]"),
        ]
    return "\n".join(lines)


def _emit_filter(b: ExportBundle) -> str:
    if b.kalman is not None:
        return _emit_kalman(b)
    size = "BALBOT_CF_ORDER + 1"
    return "\n".join([
        _define("BALBOT_CF_ORDER", str(b.filter_order), "complementary filter order n"),
        _array("BALBOT_CF_DEN", b.cf_den, size, "shared denominator, CF_DEN[0] = 1"),
        _array("BALBOT_CF_ACC_NUM", b.cf_acc_num, size,
               "low-pass H(z) on the accelerometer angle"),
        _array("BALBOT_CF_GYRO_NUM", b.cf_gyro_num, size,
               "high-pass 1 - H(z) on the gyro integral"),
        _array("BALBOT_CF_INCR_NUM", b.cf_incr_num, size,
               "D(z) = (1 - H(z)) / (1 - z^-1), what the estimator runs"),
        _define("BALBOT_VEL_WINDOW", str(b.velocity_window),
                "N_w of the real derivative [samples]"),
        _const("BALBOT_VEL_GAIN", b.vel_gain, "1 / (N_w Ts) [1/s]"),
        _define("BALBOT_CF_POLE_FORM", "1" if _pole_form(b) else "0",
                "1: order 1 with CF_INCR_NUM[0] = -CF_DEN[1] (one product per sample)"),
        _define("BALBOT_CF_INCR_ANTI", "1" if _anti_form(b) else "0",
                "1: order 2 with CF_INCR_NUM = [b, -b, 0] (b v computed once)"),
        _define("BALBOT_CF_BE2", "1" if _be2_form(b) else "0",
                "1: that and CF_DEN[2] = b (backward Euler): direct form I, two products"),
        _const("BALBOT_GDOT_PER_COUNT", 0.5 / b.counts_per_rad * b.vel_gain,
               "gamma_dot per count of (enc_l + enc_r) over the window [rad/s]"),
    ])


def _emit_kinematics(b: ExportBundle) -> str:
    return "\n".join([
        _define("BALBOT_ENCODER_CPR", str(b.counts_per_rev),
                "encoder counts per MOTOR revolution (after quadrature)"),
        _const("BALBOT_GEAR_RATIO", b.gear_ratio, "gearbox ratio N"),
        _const("BALBOT_RAD_PER_COUNT_WHEEL", b.rad_per_count_wheel,
               "2 pi / (CPR N) [rad per count at the wheel]"),
        _const("BALBOT_WHEEL_RADIUS", b.wheel_radius, "r [m]"),
        _const("BALBOT_WHEEL_DISTANCE", b.wheel_distance, "w, between the wheels [m]"),
        _const("BALBOT_HALF_RAD_PER_COUNT", 0.5 / b.counts_per_rad,
               "gamma per count of (enc_l + enc_r) [rad]"),
        _const("BALBOT_PSI_PER_COUNT", b.wheel_radius / b.wheel_distance / b.counts_per_rad,
               "yaw per count of (enc_r - enc_l) [rad]"),
        _const("BALBOT_CSUM_PER_M", 2.0 * b.counts_per_rad / b.wheel_radius,
               "(enc_l + enc_r) counts per metre of travel"),
        _const("BALBOT_CDIFF_PER_RAD", b.wheel_distance / b.wheel_radius * b.counts_per_rad,
               "(enc_r - enc_l) counts per rad of yaw"),
    ])


def _emit_actuator(b: ExportBundle) -> str:
    return "\n".join([
        _const("BALBOT_V_MAX", b.v_max, "command voltage limit (battery or voltage_limit) [V]"),
        _define("BALBOT_PWM_BITS", str(b.pwm_bits), "PWM resolution [bits]"),
        _define("BALBOT_PWM_MAX", str(b.pwm_max), "largest duty code (full bus voltage)"),
        _const("BALBOT_DUTY_PER_VOLT", b.duty_per_volt, "BALBOT_PWM_MAX / bus voltage [1/V]"),
        _const("BALBOT_DUTY2_PER_VOLT", 2.0 * b.duty_per_volt,
               "2 BALBOT_DUTY_PER_VOLT, what the duty rounding keeps [1/V]"),
        _const("BALBOT_INV_2PWM_MAX", 0.5 / b.pwm_max, "1 / (2 BALBOT_PWM_MAX)"),
        _bits_define("BALBOT_PWM_MAX2_BITS", 2.0 * b.pwm_max,
                     "float bits of 2 BALBOT_PWM_MAX"),
    ])


def _emit_imu(b: ExportBundle) -> str:
    lines = []
    for j, axis in enumerate("XYZ"):
        index, sign = b.imu_body_axes[j]
        lines.append(_define(f"BALBOT_IMU_BODY_{axis}_AXIS", str(index),
                             f"raw sensor axis read as body {axis.lower()}"))
        lines.append(_define(f"BALBOT_IMU_BODY_{axis}_SIGN", "1.0f" if sign > 0 else "-1.0f",
                             f"its sign: v_b{axis.lower()} = sign v_s[axis]"))
    if b.sensors == "gyro":
        lines.append(_define("BALBOT_NO_ACCEL", "1", "no accelerometer: in.acc is never read,"
                             " the tilt filter's accelerometer input is the trim"))
    elif b.sensors == "accel":
        lines.append(_define("BALBOT_NO_GYRO", "1", "no gyroscope: in.gyro is never read, the"
                             " tilt filter's gyro input is 0"))
    return "\n".join(lines)


def _emit_battery(robot: Robot | None) -> str:
    """``BALBOT_VBUS_*`` from ``[battery] sense, divider, cutoff`` (``robot`` ``None``: the
    bundle's parameter file is not known, nothing measured)."""
    battery = None if robot is None else robot.battery_
    head = ("/* battery sense ([battery] sense, divider, cutoff): the sketch reads the pin with"
            "\n   the 10-bit ADC at the 5 V reference, v_bus = V_pin BALBOT_VBUS_DIVIDER; below"
            "\n   BALBOT_VBUS_CUTOFF the motors stop */")
    if battery is None or battery.sense is None:
        why = ("the parameter file of this export is not known" if robot is None else
               "[battery] sense is not given")
        return "\n".join([
            head,
            f"/* BALBOT_VBUS_PIN: not defined, the battery is not measured ({why}) */",
            _define("BALBOT_VBUS_DIVIDER", "0.0f", "0: not measured"),
            _define("BALBOT_VBUS_CUTOFF", "0.0f", "0: no low-battery cut-off"),
        ])
    assert battery.divider is not None
    return "\n".join([
        head,
        _define("BALBOT_VBUS_PIN", battery.sense, "[battery] sense: analog pin of the divider"),
        _define("BALBOT_VBUS_DIVIDER", c_float(battery.divider),
                "[battery] divider: V_battery / V_pin"),
        _define("BALBOT_VBUS_CUTOFF", c_float(battery.cutoff or 0.0),
                "[battery] cutoff [V]" if battery.cutoff is not None
                else "0: no low-battery cut-off ([battery] cutoff not given)"),
    ])


def robot_of(bundle: ExportBundle, robot: Robot | None = None) -> Robot | None:
    """``robot``, else the robot of the parameter file the bundle was made from (the
    bundle carries it), else ``None``."""
    return robot if robot is not None else bundle.robot


def _emit_yaw(b: ExportBundle) -> str:
    return "\n".join([
        _const("BALBOT_YAW_KP", b.yaw_kp, "yaw PI proportional gain [V/rad]"),
        _const("BALBOT_YAW_KI", b.yaw_ki, "yaw PI integral gain [V/(rad s)]"),
        _const("BALBOT_X_YAW_MAX", b.v_max / b.yaw_ki if b.yaw_ki > 0 else 1e30,
               "|x_yaw| limit, V_MAX / YAW_KI [rad s]"),
        _const("BALBOT_YAW_KP_C", -b.yaw_kp * _psi_pc(b),
               "-YAW_KP PSI_PER_COUNT [V per count]"),
        _const("BALBOT_YAW_KI_C", -b.yaw_ki * b.Ts * _psi_pc(b),
               "-YAW_KI TS PSI_PER_COUNT [V per count sample]"),
        _const("BALBOT_X_YAW_MAX_C", (b.v_max / b.yaw_ki if b.yaw_ki > 0 else 1e30)
               / (b.Ts * _psi_pc(b)), "X_YAW_MAX in count samples"),
    ])


def _psi_pc(b: ExportBundle) -> float:
    return b.wheel_radius / b.wheel_distance / b.counts_per_rad


def _pole_form(b: ExportBundle) -> bool:
    return b.filter_order == 1 and _f32(b.cf_incr_num[0]) == _f32(-b.cf_den[1])


def _anti_form(b: ExportBundle) -> bool:
    return (b.filter_order == 2 and _f32(b.cf_incr_num[1]) == _f32(-b.cf_incr_num[0])
            and b.cf_incr_num[2] == 0.0)


def _be2_form(b: ExportBundle) -> bool:
    return _anti_form(b) and _f32(b.cf_den[2]) == _f32(b.cf_incr_num[0])


def setpoint_scales(b: ExportBundle) -> SetpointScales:
    """The fixed-point set-point constants of ``b`` (the Python controller's own)."""
    return SetpointScales.for_robot(b.counts_per_rad, b.wheel_radius, b.wheel_distance, b.Ts,
                                    b.firmware)


def _bits_define(name: str, value: float, comment: str) -> str:
    return _define(name, f"0x{_f32_bits(abs(_f32(value))):08X}UL", comment)


def _emit_trim(b: ExportBundle) -> list[str]:
    """The tilt set-point of a robot that balances tilted (nothing for a centred one):
    ``BALBOT_THETA_TRIM`` (the controller's law, arming and fall limit use
    ``theta - BALBOT_THETA_TRIM``) and the accelerometer's body-axis reading at rest there."""
    if b.theta_trim == 0.0:
        return []
    fx, fz = b.trim_specific_force
    acc: list[str] | None = [] if b.sensors == "gyro" else None  # no accelerometer: no
    # reading at the trim
    raw = []
    for j, v in enumerate((fx, fz)):
        index, sign = b.imu_body_axes[2 * j]
        raw.append(f"sensor axis {index} reads {sign * v:.6g} m/s^2" if v != 0.0 else "")
    return [
        "/* trim: the centre of mass is off the body z axis, so the robot balances at the",
        "   tilt BALBOT_THETA_TRIM (body z from the vertical, + forward); the estimate is the",
        "   body's true tilt and the controller holds it at the trim */",
        _define("BALBOT_HAS_TRIM", "1", "the tilt set-point below is not 0"),
        _const("BALBOT_THETA_TRIM", b.theta_trim,
               f"tilt set-point [rad] ({math.degrees(b.theta_trim):.4g} deg)"),
        *(acc if acc is not None else [
            _const("BALBOT_TRIM_ACC_X", fx,
                   f"accelerometer body f_x at rest at the trim, -g sin(trim) [m/s^2]; {raw[0]}"),
            _const("BALBOT_TRIM_ACC_Z", fz,
                   f"and body f_z, g cos(trim) [m/s^2]; {raw[1]}")]),
    ]


def _emit_firmware(b: ExportBundle) -> str:
    fw = b.firmware
    ts = b.Ts
    if fw.stuck_samples < 1 or fw.arm_samples < 1:
        raise ExportError("firmware: stuck_samples and arm_samples must be >= 1")
    sc = setpoint_scales(b)
    q = 1 << Q_BITS
    ta, tb, tc = tilt_constants(fw.gravity)
    if not fw.fast_tilt:
        raise ExportError("firmware: the exported controller runs the fast tilt (fast_tilt)")
    lines = _firmware_lines(b, fw, sc, q, ts, ta, tb, tc)
    # a missing sensor's limits and the accelerometer tilt's constants are left out: the
    # controller does not read that sensor (a controller that did would not compile)
    drop = (_ACC_MACROS if b.sensors == "gyro" else _GYRO_MACROS if b.sensors == "accel"
            else ())
    return "\n".join(line for line in lines if _macro_name(line) not in drop)


#: the gains header's accelerometer macros (left out without an accelerometer) ...
_ACC_MACROS = frozenset({
    "BALBOT_ACC_MAX_BITS", "BALBOT_ACC_MIN_BITS", "BALBOT_TILT_A", "BALBOT_TILT_B",
    "BALBOT_TILT_C", "BALBOT_TILT_D", "BALBOT_G", "BALBOT_G_BITS", "BALBOT_ARM_FZ_BITS",
    "BALBOT_FALL_FZ_BITS", "BALBOT_FALL_FZ_SAMPLES"})
#: ... and its gyroscope macro (left out without a gyroscope)
_GYRO_MACROS = frozenset({"BALBOT_GYRO_MAX_BITS"})


def _macro_name(line: str) -> str | None:
    """The name a ``#define`` or ``static const float`` line of the header defines."""
    for head in ("#define ", "static const float "):
        if line.startswith(head):
            return line[len(head):].split(" ", 1)[0]
    return None


def _firmware_lines(b: ExportBundle, fw, sc, q: int, ts: float, ta: float, tb: float,
                    tc: float) -> list[str]:
    return [
        *_emit_trim(b),
        _const("BALBOT_FALL_LIMIT", fw.fall_limit, "|theta| beyond: motors off, latched [rad]"),
        _bits_define("BALBOT_FALL_LIMIT_BITS", fw.fall_limit,
                     "its float bits (limits are compared as bit patterns of |x|)"),
        _define("BALBOT_ARM_SAMPLES", f"{fw.arm_samples}u",
                "settled samples in a row before the motors run"),
        _bits_define("BALBOT_ARM_TILT_BITS", fw.arm_tilt,
                     f"arming needs |theta| below {fw.arm_tilt:g} rad"),
        _bits_define("BALBOT_ARM_RATE_BITS", fw.arm_rate,
                     f"arming needs |theta_dot| below {fw.arm_rate:g} rad/s"),
        _bits_define("BALBOT_ACC_MAX_BITS", fw.acc_max,
                     f"per-axis accelerometer limit {fw.acc_max:.6g} m/s^2"),
        _bits_define("BALBOT_GYRO_MAX_BITS", fw.gyro_max,
                     f"per-axis gyro limit {fw.gyro_max:.6g} rad/s"),
        _bits_define("BALBOT_ACC_MIN_BITS", fw.acc_min,
                     f"max |f_i| below {fw.acc_min:.6g} m/s^2: implausible (all-zero read)"),
        _bits_define("BALBOT_X_CMD_MAX_BITS", sc.x_max,
                     f"|x_cmd| above {sc.x_max:.6g} m: clamped (NaN, inf: ignored)"),
        _bits_define("BALBOT_V_CMD_MAX_BITS", sc.v_max,
                     f"|v_cmd| above {sc.v_max:.6g} m/s: clamped (NaN, inf: 0)"),
        _bits_define("BALBOT_PSI_CMD_MAX_BITS", sc.psi_max,
                     f"|psi_cmd| above {sc.psi_max:.6g} rad: clamped (NaN, inf: ignored)"),
        _bits_define("BALBOT_W_CMD_MAX_BITS", sc.w_max,
                     f"|yaw_rate_cmd| above {sc.w_max:.6g} rad/s: clamped (NaN, inf: 0)"),
        _define("BALBOT_ENC_STEP_MAX", f"{fw.enc_step_max}L",
                "largest plausible encoder step per sample [counts]"),
        _define("BALBOT_STUCK_SAMPLES", f"{fw.stuck_samples}u",
                "identical IMU samples in a row that are rejected"),
        _define("BALBOT_HOLD_SAMPLES", f"{fw.hold_samples}u",
                "rejected samples in a row before the motors go off"),
        _define("BALBOT_Q_BITS", str(Q_BITS), "set-points in q = 2^-Q_BITS encoder counts"),
        _const("BALBOT_HALF_RAD_PER_Q", 0.5 / b.counts_per_rad / q,
               "gamma per q of (enc_l + enc_r) [rad]"),
        _const("BALBOT_X_CMD_Q", sc.x_q, "q of (enc_l + enc_r) per metre of x_cmd"),
        _const("BALBOT_V_CMD_Q", sc.v_q, "q per sample per m/s of v_cmd"),
        _const("BALBOT_PSI_CMD_Q", sc.psi_q, "q of (enc_r - enc_l) per rad of psi_cmd"),
        _const("BALBOT_W_CMD_Q", sc.w_q, "q per sample per rad/s of yaw_rate_cmd"),
        _define("BALBOT_RAMP_SPEED_Q", f"{sc.x_step}L",
                f"position ramp {fw.ramp_speed:g} m/s: q per sample"
                f" ({sc.x_step / (sc.x_q * ts):.6g} m/s)"),
        _define("BALBOT_RAMP_ACCEL_Q", f"{sc.v_step}L",
                f"speed ramp {fw.ramp_accel:g} m/s^2: q per sample^2"
                f" ({sc.v_step / (sc.v_q * ts):.6g} m/s^2)"),
        _define("BALBOT_YAW_RAMP_RATE_Q", f"{sc.psi_step}L",
                f"heading ramp {fw.yaw_ramp_rate:g} rad/s: q per sample"
                f" ({sc.psi_step / (sc.psi_q * ts):.6g} rad/s)"),
        _define("BALBOT_YAW_RAMP_ACCEL_Q", f"{sc.w_step}L",
                f"yaw-rate ramp {fw.yaw_ramp_accel:g} rad/s^2: q per sample^2"
                f" ({sc.w_step / (sc.w_q * ts):.6g} rad/s^2)"),
        _bits_define("BALBOT_V_BUS_MIN_BITS", fw.v_bus_min,
                     f"plausible measured bus voltage from {fw.v_bus_min:.6g} V"),
        _bits_define("BALBOT_V_BUS_MAX_BITS", fw.v_bus_max, f"to {fw.v_bus_max:.6g} V"),
        _const("BALBOT_V_BUS_MIN", fw.v_bus_min,
               "a finite positive v_bus below the window is taken as this [V]"),
        _const("BALBOT_V_BUS_MAX", fw.v_bus_max, "and one above it as this [V]"),
        _const("BALBOT_TILT_A", ta, f"1 / (3 g^2), g = {fw.gravity:g} m/s^2 [s^4/m^2]"),
        _const("BALBOT_TILT_B", tb, "-4 / (3 g) [s^2/m]"),
        _const("BALBOT_TILT_C", tc, "-1 / (3 g) [s^2/m]"),
        _const("BALBOT_TILT_D", 4.0 / 3.0, "4 / 3"),
        _const("BALBOT_G", fw.gravity, "g [m/s^2]: |f_x| and -f_z are clamped to it (tilt)"),
        _bits_define("BALBOT_G_BITS", fw.gravity, "its float bits"),
        _bits_define("BALBOT_ARM_FZ_BITS", fw.arm_fz_min,
                     f"arming needs body f_z >= {fw.arm_fz_min:.6g} m/s^2 (0.9 g cos(arm tilt):"
                     " not on a side, not upside down)"),
        _bits_define("BALBOT_FALL_FZ_BITS", fw.fall_fz_min,
                     f"armed: body f_z below {fw.fall_fz_min:.6g} m/s^2 (0.3 g) for"),
        _define("BALBOT_FALL_FZ_SAMPLES", f"{fw.fall_fz_samples}u",
                "samples in a row: motors off, FAULT_FALL (lying on a side)"),
        _const("BALBOT_SCALE_MIN", 2.0 * b.pwm_max / fw.v_bus_max,
               "the Newton scale's range: 2 PWM_MAX / V_BUS_MAX"),
        _const("BALBOT_SCALE_MAX", 2.0 * b.pwm_max / fw.v_bus_min, "to 2 PWM_MAX / V_BUS_MIN"),
        _bits_define("BALBOT_SCALE_MIN_BITS", 2.0 * b.pwm_max / fw.v_bus_max, "its float bits"),
        _bits_define("BALBOT_SCALE_MAX_BITS", 2.0 * b.pwm_max / fw.v_bus_min, "its float bits"),
    ]


def generate_header(bundle: ExportBundle, prefix: str = "balbot", *,
                    robot: Robot | None = None) -> str:
    """The gains header ``balbot_gains.h`` (C99 and C++; includes only ``<stdint.h>``).

    Deterministic: the same bundle gives byte-identical text (no timestamps).  The battery
    sense (``BALBOT_VBUS_*``) comes from ``robot``, by default the robot of the bundle's
    parameter file (:func:`robot_of`).

    Raises
    ------
    ExportError
        A number is not finite or does not fit a float.
    """
    if not isinstance(bundle, ExportBundle):
        raise ExportError(f"bundle: expected an ExportBundle, got {type(bundle).__name__}")
    return apply_prefix(render_template(
        GAINS_HEADER, **_banner_values(bundle),
        identity=_emit_identity(bundle),
        lqr=_emit_lqr(bundle),
        filter=_emit_filter(bundle),
        kinematics=_emit_kinematics(bundle),
        imu=_emit_imu(bundle),
        actuator=_emit_actuator(bundle),
        battery=_emit_battery(robot_of(bundle, robot)),
        yaw=_emit_yaw(bundle),
        firmware=_emit_firmware(bundle),
    ), prefix)


# --------------------------------------------------------------------------- IMU driver
def generate_imu_header(cfg: ImuChipConfig, bundle: ExportBundle,
                        prefix: str = "balbot") -> str:
    """The sketch's IMU driver ``balbot_imu.h`` for the chip ``cfg``
    (:func:`balbot_cli.firmware.imu_chips.chip_config`); C++ with Arduino's Wire."""
    if not isinstance(bundle, ExportBundle):
        raise ExportError(f"bundle: expected an ExportBundle, got {type(bundle).__name__}")
    width = max(len(n.split(":")[0]) for n in cfg.write_notes)

    def hx(v: int) -> str:
        return f"0x{v:02X}"

    notes = []
    rows = []
    for (reg, value), note in zip(cfg.writes, cfg.write_notes, strict=True):
        name, _, what = note.partition(": ")
        notes.append(f" *   {name:<{width}} ({hx(reg)}) = {hx(value)}: {what}\n")
        rows.append(f"        {{{hx(reg)}, {hx(value)}}}, /* {name} */")
    if cfg.big_endian:
        layout = "accelerometer x, y, z, temperature, gyro x, y, z; high byte first"
    else:
        layout = "gyro x, y, z, then accelerometer x, y, z; low byte first"
    acc_u, gyro_u = cfg.sensitivity_units.split(", ")
    return apply_prefix(render_template(
        IMU_HEADER, title=cfg.title, version=c_comment_text(bundle.tool_version),
        robot=c_comment_text(bundle.robot_name), datasheet=c_comment_text(cfg.datasheet),
        chip=cfg.name, address=hx(cfg.address), whoami_reg=hx(cfg.whoami_reg),
        whoami=hx(cfg.whoami), writes_comment="".join(notes), data_len=str(cfg.data_len),
        data_reg=hx(cfg.data_reg), layout=layout, acc_fs=format(cfg.acc_full_scale_g, "g"),
        acc_sens=f"{cfg.acc_sensitivity:g} {acc_u}",
        gyro_fs=format(cfg.gyro_full_scale_dps, "g"),
        gyro_sens=f"{cfg.gyro_sensitivity:g} {gyro_u}", odr=format(cfg.odr_hz, ".6g"),
        acc_lsb=c_float(cfg.acc_lsb), gyro_lsb=c_float(cfg.gyro_lsb),
        byte_order="high byte first" if cfg.big_endian else "low byte first",
        hi="0" if cfg.big_endian else "1", lo="1" if cfg.big_endian else "0",
        n_writes=str(len(cfg.writes)), writes="\n".join(rows),
        acc_offset=str(cfg.acc_offset), gyro_offset=str(cfg.gyro_offset),
    ), prefix)


# --------------------------------------------------------------------------- controller
def _emit_controller_banner(b: ExportBundle, file: str) -> str:
    return render_template(
        CONTROLLER_BANNER, file=file, version=c_comment_text(b.tool_version),
        robot=c_comment_text(b.robot_name), design=b.design_sha256, abi=str(ABI_VERSION))


def _emit_controller_header(b: ExportBundle) -> str:
    return render_template(CONTROLLER_HEADER,
                           banner=_emit_controller_banner(b, CONTROLLER_HEADER))


def _emit_controller_source(b: ExportBundle) -> str:
    return render_template(CONTROLLER_SOURCE,
                           banner=_emit_controller_banner(b, CONTROLLER_SOURCE),
                           abi=str(ABI_VERSION))


def generate_controller(bundle: ExportBundle, prefix: str = "balbot") -> dict[str, str]:
    """The reference controller: ``{"balbot_controller.h": ..., "balbot_controller.c": ...}``.

    Both files include ``balbot_gains.h`` (:func:`generate_header` of the same
    bundle), which holds every number.  ``prefix`` renames every symbol, macro and
    file (``balbot_`` -> ``<prefix>_``, ``BALBOT_`` -> ``<PREFIX>_``).

    C API::

        void balbot_init(balbot_state_t *s, float theta0);
        void balbot_step(balbot_state_t *s, const balbot_input_t *in, balbot_output_t *out);
    """
    if not isinstance(bundle, ExportBundle):
        raise ExportError(f"bundle: expected an ExportBundle, got {type(bundle).__name__}")
    files = {
        CONTROLLER_HEADER: _emit_controller_header(bundle),
        CONTROLLER_SOURCE: _emit_controller_source(bundle),
    }
    return {file_name(k, prefix): apply_prefix(v, prefix) for k, v in files.items()}


_PREFIX_RE = re.compile(r"[a-z][a-z0-9]{0,15}\Z")


def check_prefix(prefix: str) -> str:
    """``prefix`` if it is a valid symbol prefix (lower-case letter, then up to 15 lower-case
    letters or digits), else :class:`OptionError` for ``--prefix``."""
    if not isinstance(prefix, str) or not _PREFIX_RE.match(prefix):
        raise OptionError("--prefix", f"expected a lower-case C identifier of 1-16 letters or"
                          f" digits starting with a letter (e.g. robot1), got {prefix!r}")
    return prefix


def apply_prefix(text: str, prefix: str) -> str:
    """Rename ``balbot_*`` symbols and ``BALBOT_*`` macros (not the tool's own name)."""
    check_prefix(prefix)
    if prefix == "balbot":
        return text
    text = re.sub(r"\bbalbot_(?!cli\b)", prefix + "_", text)
    return re.sub(r"\bBALBOT_", prefix.upper() + "_", text)


def file_name(name: str, prefix: str) -> str:
    """``balbot_gains.h`` -> ``<prefix>_gains.h``."""
    check_prefix(prefix)
    return prefix + name[len("balbot"):] if name.startswith("balbot_") else name
