"""C99 export: the gains header and the reference controller, as strings.

:func:`generate_header` returns ``balbot_gains.h`` and :func:`generate_controller`
returns ``balbot_controller.h`` and ``balbot_controller.c``; nothing here writes a
file.  Each section of the output comes from one ``_emit_<section>()`` function.

The reference controller implements, in float arithmetic, exactly the difference
equations of :meth:`balbot_cli.controller.Controller.step` (estimator, LQR with
integral action and conditional-integration anti-windup, yaw PI, saturation, duty
codes); the tests run both on the same recorded measurements and compare every
sample.  The controller sources do not depend on the robot: every number lives in
``balbot_gains.h``.

Untrusted text (robot and part names from the parameter file) reaches the C only
through :func:`c_comment_text` and :func:`c_string_literal`.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from fractions import Fraction
from string import Template

from .errors import ExportError
from .export_data import ExportBundle

__all__ = [
    "GAINS_HEADER", "CONTROLLER_HEADER", "CONTROLLER_SOURCE",
    "generate_header", "generate_controller", "c_float", "c_comment_text", "c_string_literal",
]

GAINS_HEADER = "balbot_gains.h"
CONTROLLER_HEADER = "balbot_controller.h"
CONTROLLER_SOURCE = "balbot_controller.c"

_STATES = ("gamma", "theta", "gamma_dot", "theta_dot")
_STATE_UNITS = ("rad", "rad", "rad/s", "rad/s")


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
_BANNER = Template("""\
/*
 * $file: gains and constants of the balancing-robot controller.
 *
 * Generated by balbot $version; do not edit (regenerate with `balbot export-gains`).
 * Robot: $robot
 * Parameter file SHA-256: $sha
 * Parts: $parts
 *
$verdict *
 * State x = [gamma, theta, gamma_dot, theta_dot]:
$states
 * Input u: common-mode motor armature voltage [V]; SI units throughout.
 *
 * Control law at sample k (period BALBOT_TS [s]), x_ref the position set-point [m]:
 *   r = x_ref / BALBOT_WHEEL_RADIUS                          [rad]
 *   u = Nu r - K (x_hat - Nx r) - Ki x_I,  u_sum = clip(u, +-BALBOT_V_MAX)
 *   x_I[k+1] = x_I[k] + (y - r),  y = gamma                  [rad*sample], x_I[0] = 0
 *   (x_I[k] is the integrator state before this sample's update.)
 * Integral action: $integral
 * Anti-windup: $anti_windup
 * Yaw PI (psi_ref = 0): e = -psi, u_delta = BALBOT_YAW_KP e + BALBOT_YAW_KI x_yaw,
 *   x_yaw[k+1] = x_yaw[k] + BALBOT_TS e;
 *   u_l = clip(u_sum - u_delta, +-BALBOT_V_MAX), u_r = clip(u_sum + u_delta, +-BALBOT_V_MAX).
 * PWM duty = sign(u) min(floor(|u| BALBOT_DUTY_PER_VOLT + 0.5), BALBOT_PWM_MAX)
 *   (round half away from zero; the sign is the H-bridge direction).
 *
 * Discretization: plant linearized upright and discretized by exact zero-order hold
 *   at Ts = $ts s; discrete LQR on that model.
 * Complementary tilt filter: order $order, $method,
 *   fc = $fc Hz, Tc = 1/(2 pi fc) = $tc s.
 *   theta_hat = H(z) theta_acc + (1 - H(z)) theta_gyro, theta_acc = atan2(-f_x, f_z)
 *   with (f_x, f_z) the accelerometer's specific force in BODY axes and w_y the body
 *   pitch rate (raw sensor axes mapped by BALBOT_IMU_BODY_{X,Y,Z}_{AXIS,SIGN}),
 *   H(z) = BALBOT_CF_ACC_NUM / BALBOT_CF_DEN, 1 - H(z) = BALBOT_CF_GYRO_NUM / BALBOT_CF_DEN,
 *   theta_gyro[k] = theta_gyro[k-1] + BALBOT_TS w_y (descending powers of z).
 *   Realized without the gyro integral as theta_hat = theta_acc + D(z) v,
 *   v = BALBOT_TS w_y - (theta_acc[k] - theta_acc[k-1]),
 *   D(z) = (1 - H(z)) / (1 - z^-1) = BALBOT_CF_INCR_NUM / BALBOT_CF_DEN (DF2T).
$fw * Velocities: real derivative (x[k] - x[k - N_w]) / (N_w Ts), N_w = BALBOT_VEL_WINDOW.
 * Wheel angles: counts BALBOT_RAD_PER_COUNT_WHEEL + theta_hat; gamma = mean of both wheels,
 *   psi = (BALBOT_WHEEL_RADIUS / BALBOT_WHEEL_DISTANCE) (theta_r - theta_l).
 * Float constants are exact float32 values (at most 9 significant digits).
 *
 * Sensor checklist: what a correctly wired robot reads (check before the first power-on,
 * motors disconnected; raw values in the SENSOR's own axes; [imu] axes = $axes):
$checklist */""")


def _emit_banner(b: ExportBundle, file: str) -> str:
    states = "\n".join(
        f" *   {i}: {name:<10} [{unit}]" for i, (name, unit)
        in enumerate(zip(_STATES, _STATE_UNITS, strict=True)))
    if b.integral:
        integral = "yes (BALBOT_HAS_INTEGRAL 1)."
        if b.anti_windup:
            anti = ("conditional integration: the x_I update is skipped when u is saturated\n"
                    " *   (|u| > BALBOT_V_MAX) and (-Ki (y - r)) u > 0, i.e. the update would"
                    " push u\n *   further into saturation (BALBOT_ANTI_WINDUP 1).")
        else:
            anti = "off: x_I is always updated (BALBOT_ANTI_WINDUP 0)."
    else:
        integral = "no, nominal design (BALBOT_HAS_INTEGRAL 0, BALBOT_KI = 0, x_I stays 0)."
        anti = "not applicable (no integrator)."
    return _BANNER.substitute(
        file=file, version=c_comment_text(b.tool_version), robot=c_comment_text(b.robot_name),
        sha=c_comment_text(b.params_sha256),
        parts=", ".join(c_comment_text(p) for p in b.part_names) or "none",
        states=states, integral=integral, anti_windup=anti, ts=format(b.Ts, ".9g"),
        order=b.filter_order, method=c_comment_text(b.filter_method),
        fc=format(b.filter_fc, ".9g"), tc=format(b.filter_Tc, ".9g"),
        fw=_filter_warnings(b.filter_warnings), verdict=_verdict_lines(b),
        axes=c_comment_text(" ".join(b.imu_axes)), checklist=_checklist(b))


def _verdict_lines(b: ExportBundle) -> str:
    """Banner lines with the stability verdict of the loop as implemented."""
    if b.implemented_stable:
        return (" * Verdict: stable as implemented (estimator in the loop), largest |z| ="
                f" {b.spectral_radius:.6g}.\n")
    return (" * Verdict: UNSTABLE AS IMPLEMENTED (largest |z| ="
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
    rows = [
        f"upright at rest:         {az} = {az_s}{g} m/s^2 (specific force: +g up), others ~ 0",
        f"tilted forward (+theta): {ax} {'<' if ax_s == '-' else '>'} 0"
        " (body x reads -g sin(theta))",
        f"pitching forward:        {gy} {'>' if gy_s == '+' else '<'} 0 [rad/s]",
        "wheels rolling forward (body held upright): enc_left and enc_right increase",
        "turning left (right wheel forward, left back): enc_right - enc_left increases",
    ]
    return "".join(f" *   {r}\n" for r in rows)


def _filter_warnings(messages: Sequence[str]) -> str:
    """Banner lines for the properties the filter's discretization loses (none: empty)."""
    import textwrap

    lines = []
    for m in messages:
        wrapped = textwrap.wrap(c_comment_text(m), 84)
        lines += [f" *   WARNING: {wrapped[0]}", *(f" *     {w}" for w in wrapped[1:])]
    return "".join(f"{line}\n" for line in lines)


def _guard(file: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in file).upper()


def _emit_guard_open(file: str, includes: Sequence[str]) -> str:
    g = _guard(file)
    inc = "\n".join(f"#include {i}" for i in includes)
    return f"#ifndef {g}\n#define {g}\n\n{inc}\n\n#ifdef __cplusplus\nextern \"C\" {{\n#endif"


def _emit_guard_close(file: str) -> str:
    return f"#ifdef __cplusplus\n}}\n#endif\n\n#endif /* {_guard(file)} */\n"


def _emit_identity(b: ExportBundle) -> str:
    return "\n".join([
        _define("BALBOT_ROBOT_NAME", c_string_literal(b.robot_name), "robot name (UTF-8)"),
        _define("BALBOT_PARAMS_SHA256", c_string_literal(b.params_sha256),
                "SHA-256 of the parameter file"),
        _define("BALBOT_TOOL_VERSION", c_string_literal(b.tool_version), "balbot version"),
    ])


def _emit_lqr(b: ExportBundle) -> str:
    return "\n".join([
        _const("BALBOT_TS", b.Ts, "sample period [s]"),
        _define("BALBOT_HAS_INTEGRAL", "1" if b.integral else "0",
                "1: integral action on gamma"),
        _define("BALBOT_ANTI_WINDUP", "1" if b.anti_windup else "0",
                "1: conditional integration at the voltage limit"),
        _array("BALBOT_K", b.K, "4",
               "state feedback [V/rad, V/rad, V/(rad/s), V/(rad/s)]"),
        _const("BALBOT_KI", 0.0 if b.Ki is None else b.Ki, "integrator gain [V/(rad*sample)]"),
        _array("BALBOT_NX", b.Nx, "4", "state feedforward per rad of set-point"),
        _const("BALBOT_NU", b.Nu, "input feedforward [V/rad]"),
    ])


def _emit_filter(b: ExportBundle) -> str:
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
    ])


def _emit_actuator(b: ExportBundle) -> str:
    return "\n".join([
        _const("BALBOT_V_MAX", b.v_max, "command voltage limit (battery or voltage_limit) [V]"),
        _define("BALBOT_PWM_BITS", str(b.pwm_bits), "PWM resolution [bits]"),
        _define("BALBOT_PWM_MAX", str(b.pwm_max), "largest duty code (full bus voltage)"),
        _const("BALBOT_DUTY_PER_VOLT", b.duty_per_volt, "BALBOT_PWM_MAX / bus voltage [1/V]"),
    ])


def _emit_imu(b: ExportBundle) -> str:
    lines = []
    for j, axis in enumerate("XYZ"):
        index, sign = b.imu_body_axes[j]
        lines.append(_define(f"BALBOT_IMU_BODY_{axis}_AXIS", str(index),
                             f"raw sensor axis read as body {axis.lower()}"))
        lines.append(_define(f"BALBOT_IMU_BODY_{axis}_SIGN", "1.0f" if sign > 0 else "-1.0f",
                             f"its sign: v_b{axis.lower()} = sign v_s[axis]"))
    return "\n".join(lines)


def _emit_yaw(b: ExportBundle) -> str:
    return "\n".join([
        _const("BALBOT_YAW_KP", b.yaw_kp, "yaw PI proportional gain [V/rad]"),
        _const("BALBOT_YAW_KI", b.yaw_ki, "yaw PI integral gain [V/(rad s)]"),
    ])


def generate_header(bundle: ExportBundle) -> str:
    """The gains header ``balbot_gains.h`` (C99 and C++; includes only ``<stdint.h>``).

    Deterministic: the same bundle gives byte-identical text (no timestamps).

    Raises
    ------
    ExportError
        A number is not finite or does not fit a float.
    """
    if not isinstance(bundle, ExportBundle):
        raise ExportError(f"bundle: expected an ExportBundle, got {type(bundle).__name__}")
    f = GAINS_HEADER
    return "\n\n".join([
        _emit_banner(bundle, f),
        _emit_guard_open(f, ["<stdint.h>"]),
        _emit_identity(bundle),
        _emit_lqr(bundle),
        _emit_filter(bundle),
        _emit_kinematics(bundle),
        _emit_imu(bundle),
        _emit_actuator(bundle),
        _emit_yaw(bundle),
        _emit_guard_close(f),
    ])


# --------------------------------------------------------------------------- controller
_CONTROLLER_BANNER = Template("""\
/*
 * $file: C99 reference implementation of the balbot discrete controller.
 *
 * Generated by balbot $version; do not edit (regenerate with `balbot export-controller`).
 * Robot: $robot
 * Parameter file SHA-256: $sha
 *
 * The same difference equations as balbot's Python controller (balbot_cli.controller),
 * in float arithmetic: complementary tilt filter, encoder wheel angles, yaw, real
 * derivative, LQR with integral action and conditional-integration anti-windup, yaw PI,
 * saturation and PWM duty codes.  Every number comes from balbot_gains.h.
 * No dynamic memory; only <math.h> and <stdint.h>.
 */""")

_CONTROLLER_H = """\
/* One sample of raw measurements. */
typedef struct {
    int32_t enc_left;  /* cumulative rotor counts RELATIVE TO THE BODY, + = forward */
    int32_t enc_right;
    float acc[3];      /* accelerometer specific force, SENSOR axes x, y, z [m/s^2]
                          (aligned with the body, upright at rest: acc[2] = +g) */
    float gyro[3];     /* gyroscope rate, SENSOR axes x, y, z [rad/s] */
    float x_ref;       /* position set-point [m] */
} balbot_input_t;

/* One sample of controller output (voltages after saturation). */
typedef struct {
    float u_l;         /* left motor voltage [V] */
    float u_r;         /* right motor voltage [V] */
    int32_t duty_l;    /* signed PWM codes, -BALBOT_PWM_MAX..BALBOT_PWM_MAX */
    int32_t duty_r;
    float gamma;       /* estimates: wheel angle [rad], tilt [rad], rates [rad/s], yaw [rad] */
    float theta;
    float gamma_dot;
    float theta_dot;
    float psi;
    float u_sum;       /* common mode after saturation [V] */
    float u_unsat;     /* common mode before saturation [V] */
    float u_delta;     /* yaw PI output [V] */
    float x_I;         /* integrator state used in this sample [rad*sample] */
    int32_t saturated; /* 1: |u_unsat| > BALBOT_V_MAX */
} balbot_output_t;

/* Controller state; set it with balbot_init() before the first balbot_step(). */
typedef struct {
    float theta_acc_prev;                /* previous accelerometer tilt [rad] */
    float s_tilt[BALBOT_CF_ORDER];       /* DF2T states of D(z) */
    float gamma_hist[BALBOT_VEL_WINDOW]; /* last N_w wheel angles [rad] */
    float theta_hist[BALBOT_VEL_WINDOW]; /* last N_w tilts [rad] */
    int32_t hist_index;                  /* oldest entry of the histories */
    int32_t started;                     /* 0 until the first sample filled the histories */
    float x_I;                           /* position integrator [rad*sample] */
    float x_yaw;                         /* yaw integrator [rad*s] */
} balbot_state_t;

/* Restart at rest with tilt theta0 [rad]: filters at rest, integrators at 0. */
void balbot_init(balbot_state_t *s, float theta0);

/* Process one sample (call every BALBOT_TS seconds). */
balbot_output_t balbot_step(balbot_state_t *s, const balbot_input_t *in);"""

_CONTROLLER_C = """\
#include "balbot_controller.h"

#include <math.h>

static float balbot_clip(float u, float limit)
{
    /* min(max(u, -limit), limit) */
    float v = u < -limit ? -limit : u;
    return v > limit ? limit : v;
}

static int32_t balbot_duty(float u)
{
    /* round half away from zero, clipped; a NaN voltage gives duty 0 */
    float code = floorf(fabsf(u) * BALBOT_DUTY_PER_VOLT + 0.5f);
    int32_t c;
    if (code != code) {
        return 0;
    }
    if (code > (float)BALBOT_PWM_MAX) {
        code = (float)BALBOT_PWM_MAX;
    }
    c = (int32_t)code;
    return u >= 0.0f ? c : -c;
}

void balbot_init(balbot_state_t *s, float theta0)
{
    int i;
    s->theta_acc_prev = theta0;
    for (i = 0; i < BALBOT_CF_ORDER; ++i) {
        s->s_tilt[i] = 0.0f;
    }
    for (i = 0; i < BALBOT_VEL_WINDOW; ++i) {
        s->gamma_hist[i] = 0.0f;
        s->theta_hist[i] = 0.0f;
    }
    s->hist_index = 0;
    s->started = 0;
    s->x_I = 0.0f;
    s->x_yaw = 0.0f;
}

balbot_output_t balbot_step(balbot_state_t *s, const balbot_input_t *in)
{
    balbot_output_t out;
    int i;
    int32_t j;
    float c, theta, theta_l, theta_r, gamma, psi, gamma_dot, theta_dot;
    float r, u, x_i, u_sum, e_yaw, u_delta;
    float x[4];
    int saturated;

    /* 1. tilt: theta = theta_acc + D(z) v, D(z) = CF_INCR_NUM / CF_DEN in DF2T */
    const float f_x = BALBOT_IMU_BODY_X_SIGN * in->acc[BALBOT_IMU_BODY_X_AXIS];
    const float f_z = BALBOT_IMU_BODY_Z_SIGN * in->acc[BALBOT_IMU_BODY_Z_AXIS];
    const float w_y = BALBOT_IMU_BODY_Y_SIGN * in->gyro[BALBOT_IMU_BODY_Y_AXIS];
    const float theta_acc = atan2f(-f_x, f_z); /* specific force: upright reads +g on z */
    const float gyro_incr = BALBOT_TS * w_y;    /* rad per sample */
    const float v = gyro_incr - (theta_acc - s->theta_acc_prev);
    s->theta_acc_prev = theta_acc;
    c = BALBOT_CF_INCR_NUM[0] * v + s->s_tilt[0];
    for (i = 0; i < BALBOT_CF_ORDER - 1; ++i) {
        s->s_tilt[i] = BALBOT_CF_INCR_NUM[i + 1] * v - BALBOT_CF_DEN[i + 1] * c
                       + s->s_tilt[i + 1];
    }
    s->s_tilt[BALBOT_CF_ORDER - 1] = BALBOT_CF_INCR_NUM[BALBOT_CF_ORDER] * v
                                     - BALBOT_CF_DEN[BALBOT_CF_ORDER] * c;
    theta = theta_acc + c;

    /* 2. wheel angles (rotor counts relative to the body, plus the tilt), gamma, yaw */
    theta_l = (float)in->enc_left * BALBOT_RAD_PER_COUNT_WHEEL + theta;
    theta_r = (float)in->enc_right * BALBOT_RAD_PER_COUNT_WHEEL + theta;
    gamma = 0.5f * (theta_r + theta_l);
    psi = (BALBOT_WHEEL_RADIUS / BALBOT_WHEEL_DISTANCE) * (theta_r - theta_l);

    /* 3. real derivative over N_w samples; the first sample fills the histories */
    if (!s->started) {
        for (i = 0; i < BALBOT_VEL_WINDOW; ++i) {
            s->gamma_hist[i] = gamma;
            s->theta_hist[i] = theta;
        }
        s->started = 1;
    }
    j = s->hist_index; /* oldest entry: the value N_w samples ago */
    gamma_dot = (gamma - s->gamma_hist[j]) * BALBOT_VEL_GAIN;
    theta_dot = (theta - s->theta_hist[j]) * BALBOT_VEL_GAIN;
    s->gamma_hist[j] = gamma;
    s->theta_hist[j] = theta;
    s->hist_index = (j + 1) % BALBOT_VEL_WINDOW;

    /* 4. u = Nu r - K (x_hat - Nx r) - Ki x_I, saturated */
    r = in->x_ref / BALBOT_WHEEL_RADIUS;
    x[0] = gamma;
    x[1] = theta;
    x[2] = gamma_dot;
    x[3] = theta_dot;
    u = BALBOT_NU * r;
    for (i = 0; i < 4; ++i) {
        u -= BALBOT_K[i] * (x[i] - BALBOT_NX[i] * r);
    }
    x_i = s->x_I;
#if BALBOT_HAS_INTEGRAL
    u -= BALBOT_KI * x_i;
#endif
    saturated = u > BALBOT_V_MAX || u < -BALBOT_V_MAX;
    u_sum = balbot_clip(u, BALBOT_V_MAX);

    /* 5. x_I[k+1] = x_I[k] + (y - r), skipped when saturated and pushing further */
#if BALBOT_HAS_INTEGRAL
    {
        const float err = gamma - r;
        const int pushes_further = (-BALBOT_KI * err) * u > 0.0f;
        if (!(BALBOT_ANTI_WINDUP && saturated && pushes_further)) {
            s->x_I = x_i + err;
        }
    }
#endif

    /* 6. yaw PI (psi_ref = 0), forward-Euler integrator */
    e_yaw = 0.0f - psi;
    u_delta = BALBOT_YAW_KP * e_yaw + BALBOT_YAW_KI * s->x_yaw;
    s->x_yaw += BALBOT_TS * e_yaw;

    /* 7. wheel voltages and PWM duty codes */
    out.u_l = balbot_clip(u_sum - u_delta, BALBOT_V_MAX);
    out.u_r = balbot_clip(u_sum + u_delta, BALBOT_V_MAX);
    out.duty_l = balbot_duty(out.u_l);
    out.duty_r = balbot_duty(out.u_r);
    out.gamma = gamma;
    out.theta = theta;
    out.gamma_dot = gamma_dot;
    out.theta_dot = theta_dot;
    out.psi = psi;
    out.u_sum = u_sum;
    out.u_unsat = u;
    out.u_delta = u_delta;
    out.x_I = x_i;
    out.saturated = saturated;
    return out;
}
"""


def _emit_controller_banner(b: ExportBundle, file: str) -> str:
    return _CONTROLLER_BANNER.substitute(
        file=file, version=c_comment_text(b.tool_version), robot=c_comment_text(b.robot_name),
        sha=c_comment_text(b.params_sha256))


def _emit_controller_header(b: ExportBundle) -> str:
    f = CONTROLLER_HEADER
    return "\n\n".join([
        _emit_controller_banner(b, f),
        _emit_guard_open(f, ["<stdint.h>", f'"{GAINS_HEADER}"']),
        _CONTROLLER_H,
        _emit_guard_close(f),
    ])


def _emit_controller_source(b: ExportBundle) -> str:
    return _emit_controller_banner(b, CONTROLLER_SOURCE) + "\n\n" + _CONTROLLER_C


def generate_controller(bundle: ExportBundle) -> dict[str, str]:
    """The reference controller: ``{"balbot_controller.h": ..., "balbot_controller.c": ...}``.

    Both files include ``balbot_gains.h`` (:func:`generate_header` of the same
    bundle), which holds every number.

    C API::

        void balbot_init(balbot_state_t *s, float theta0);
        balbot_output_t balbot_step(balbot_state_t *s, const balbot_input_t *in);
    """
    if not isinstance(bundle, ExportBundle):
        raise ExportError(f"bundle: expected an ExportBundle, got {type(bundle).__name__}")
    return {
        CONTROLLER_HEADER: _emit_controller_header(bundle),
        CONTROLLER_SOURCE: _emit_controller_source(bundle),
    }
