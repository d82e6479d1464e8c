"""C99 export: the gains header and the reference controller, as strings.

:func:`generate_header` returns ``balbot_gains.h`` and :func:`generate_controller`
returns ``balbot_controller.h`` and ``balbot_controller.c``; nothing here writes a
file.  Each section of the output comes from one ``_emit_<section>()`` function.

The reference controller implements, in float arithmetic, exactly the difference
equations of :meth:`balbot_cli.firmware.controller.Controller.step` (estimator, LQR with
integral action and conditional-integration anti-windup, yaw PI, saturation, duty
codes); the tests run both on the same recorded measurements and compare every
sample.  The controller sources do not depend on the robot: every number lives in
``balbot_gains.h``.

Untrusted text (robot and part names from the parameter file) reaches the C only
through :func:`c_comment_text` and :func:`c_string_literal`.

*Size.* Over 800 lines. This is one stage, kept in one module until issue 24 splits the
house into packages by stage; it goes to firmware/: about 600 lines of it are fixed C held
in Python strings; they move out to templates/*.c and *.h as package data.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Sequence
from fractions import Fraction
from string import Template

from ..errors import ExportError, OptionError
from .bundle import ExportBundle
from .controller import Q_BITS, SetpointScales, tilt_constants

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
 * Design SHA-256: $design
 *   (parameters, gains, estimator, firmware limits and balbot version; no timestamp)
 * Parts: $parts
 *
$verdict *
 * State x = [gamma, theta, gamma_dot, theta_dot]:
$states
 * Input u: common-mode motor armature voltage [V]; SI units throughout.
 *
 * Control law at sample k (period BALBOT_TS [s] = BALBOT_TS_US us), relative form:
 *   e_gamma = gamma - r = e_q BALBOT_HALF_RAD_PER_Q + theta, e_q = ((enc_l + enc_r) - ref_i)
 *             2^BALBOT_Q_BITS - ref_q - off_q  (int32, q = 2^-BALBOT_Q_BITS count: no loss far
 *             from the start; (enc_l + enc_r) - ref_i is clamped to +-(2^22 - 1) counts
 *             first, so e_q saturates monotonically within int32)
 *   u = -K [e_gamma, theta, gamma_dot, theta_dot] - Ki x_I,  u_sum = clip(u, +-v_lim)
 *   (the handout's u = Nu r - K (x_hat - Nx r) - Ki x_I with Nx = [1, 0, 0, 0], Nu = 0:
 *   the robot is translation invariant and those products are left out)
 *   x_I[k+1] = x_I[k] + e_gamma                              [rad*sample], x_I = 0 at arming
 *   (x_I[k] is the integrator state before this sample's update.)
 *   v_lim = min(measured v_bus, BALBOT_V_MAX) if v_bus is within BALBOT_V_BUS_{MIN,MAX}_BITS,
 *   else BALBOT_V_MAX (the command limit).
 * Set-points, int32 in q of enc_l + enc_r (the origin is taken at arming); one command
 *   per sample is looked at (v, x, yaw rate, heading in turn) and converted if it changed:
 *   v_t = (int32)(v_cmd BALBOT_V_CMD_Q) (float32 product,
 *   truncated), x_t = (int32)(x_cmd BALBOT_X_CMD_Q); then, integer only:
 *   v_q += clip(v_t - v_q, +-BALBOT_RAMP_ACCEL_Q); ref_q += v_q, ref_i += ref_q >> Q_BITS,
 *   ref_q &= 2^Q_BITS - 1 (origin = ref_i counts + ref_q q);
 *   off_q += clip(x_t - off_q, +-BALBOT_RAMP_SPEED_Q).
 *   The same for yaw in q of enc_r - enc_l (BALBOT_W_CMD_Q, BALBOT_PSI_CMD_Q,
 *   BALBOT_YAW_RAMP_*_Q).  A command beyond BALBOT_*_CMD_MAX_BITS is clamped to it; a
 *   non-finite v_cmd or yaw_rate_cmd means 0 (stop), a non-finite x_cmd or psi_cmd is ignored.
 * Integral action: $integral
 * Anti-windup: $anti_windup
 * Yaw PI, common-mode priority: e = psi_ref - psi,
 *   u_raw = BALBOT_YAW_KP e + BALBOT_YAW_KI x_yaw, u_delta = clip(u_raw, +-(v_lim - |u_sum|));
 *   x_yaw[k+1] = clip(x_yaw[k] + BALBOT_TS e, +-BALBOT_X_YAW_MAX) unless the clip is active
 *   and e u_raw > 0 (anti-windup); u_l = u_sum - u_delta, u_r = u_sum + u_delta
 *   (|u_l|, |u_r| <= v_lim by construction: the balance voltage is never given up for yaw).
 * PWM duty = sign(u) min(floor(|u| s + 0.5), BALBOT_PWM_MAX), s = BALBOT_DUTY_PER_VOLT
 *   (nominal), or with a measured bus voltage s -> PWM_MAX / v_bus by Newton steps
 *   s <- s (2 - e), e = clip(v_bus s / PWM_MAX, 0.5, 1.5), one every four samples with one
 *   float operation each (t = v_bus BALBOT_INV_2PWM_MAX; e = clip(t 2s); f = 2 - e;
 *   2s <- clip(2s f, BALBOT_SCALE_MIN, BALBOT_SCALE_MAX)).  The clip on e makes it converge
 *   from any bus step inside the window (e (2 - e) alone diverges for e >= 2): relative
 *   error below 1e-3 within 5 steps (20 samples) for any step up to v_bus_max / v_bus_min.
 *   (Round half away from zero, computed as (floor(2 |u| s) + 1) >> 1 with 2 s kept, see
 *   BALBOT_DUTY2_PER_VOLT; |duty| <= PWM_MAX with the sign of u; the sign is the H-bridge
 *   direction.)
 *
 * Discretization: plant linearized upright and discretized by exact zero-order hold
 *   at Ts = $ts s; discrete LQR on that model.
 * Complementary tilt filter: order $order, $method,
 *   fc = $fc Hz, Tc = 1/(2 pi fc) = $tc s.
 *   theta_hat = H(z) theta_acc + (1 - H(z)) theta_gyro, theta_acc ~ atan2(-f_x, f_z) (below)
 *   with (f_x, f_z) the accelerometer's specific force in BODY axes and w_y the body
 *   pitch rate (raw sensor axes mapped by BALBOT_IMU_BODY_{X,Y,Z}_{AXIS,SIGN}),
 *   H(z) = BALBOT_CF_ACC_NUM / BALBOT_CF_DEN, 1 - H(z) = BALBOT_CF_GYRO_NUM / BALBOT_CF_DEN,
 *   theta_gyro[k] = theta_gyro[k-1] + BALBOT_TS w_y (descending powers of z).
 *   Realized without the gyro integral as theta_hat = theta_acc + D(z) v,
 *   v = BALBOT_TS w_y - (theta_acc[k] - theta_acc[k-1]),
 *   D(z) = (1 - H(z)) / (1 - z^-1) = BALBOT_CF_INCR_NUM / BALBOT_CF_DEN (DF2T).
$fw *   Accelerometer tilt without a division or atan2f: f_x clamped to +-g (BALBOT_G) and
 *   f_z to >= -g (f_z <= BALBOT_ACC_MAX < 4 g already), s = -f_x / g, c = f_z / g,
 *   theta_acc = s (4 - c) / 3 = f_x (f_z BALBOT_TILT_A + BALBOT_TILT_B) for f_z > 0, and
 *   sign(s) (4 - c) / 3 = sign(-f_x) (BALBOT_TILT_D + f_z BALBOT_TILT_C) for f_z <= 0.
 *   Static sensor (|f| = g): theta - theta^5/30 + theta^7/252 - ..., so |error| <=
 *   theta^5 / 30 up to 90 deg (0.01 deg at 20, 0.07 deg at 30, $tilt_err rad at the fall
 *   limit), monotonic up to 180 deg in pitch.  The clamp bounds every reading to 5/3 rad
 *   and a horizontal shock (|f_x| > g, f_z = g) to 1 rad.  The tilt cannot tell upright
 *   from lying on a side (gravity on body y reads ~0) or, with noise, from upside down
 *   (the reading jumps between +-5/3): arming also needs f_z >= BALBOT_ARM_FZ_BITS and
 *   f_z < BALBOT_FALL_FZ_BITS for BALBOT_FALL_FZ_SAMPLES samples cuts the motors off.
 *   Scale: with accelerometer gains 1 + e_x, 1 + e_z it reads about (e_x - e_z / 3) theta
 *   more (a common |f| = (1 + e) g: (2/3) e theta; 3 % on x alone: 0.15 deg at 5 deg).  That
 *   is a gain error, zero upright: the complementary filter uses theta_acc only below fc
 *   and the integral action removes the effect of a constant tilt bias on the position.
 * Velocities: real derivative (x[k] - x[k - N_w]) / (N_w Ts), N_w = BALBOT_VEL_WINDOW, on
 *   the int32 count sum: gamma_dot = d(enc_l + enc_r) BALBOT_GDOT_PER_COUNT + theta_dot.
 * Wheel angles: counts BALBOT_RAD_PER_COUNT_WHEEL + theta_hat; gamma = mean of both wheels,
 *   psi = (enc_r - enc_l) BALBOT_PSI_PER_COUNT.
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
    return _BANNER.substitute(
        file=file, version=c_comment_text(b.tool_version), robot=c_comment_text(b.robot_name),
        sha=c_comment_text(b.params_sha256),
        parts=", ".join(c_comment_text(p) for p in b.part_names) or "none",
        states=states, integral=integral, anti_windup=anti, ts=format(b.Ts, ".9g"),
        order=b.filter_order, method=c_comment_text(b.filter_method),
        fc=format(b.filter_fc, ".9g"), tc=format(b.filter_Tc, ".9g"),
        fw=_filter_warnings(b.filter_warnings), verdict=_verdict_lines(b),
        axes=c_comment_text(" ".join(b.imu_axes)), checklist=_checklist(b),
        design=b.design_sha256, tilt_err=format(b.firmware.tilt_error_bound(), ".2g"))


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
    return "\n".join(lines)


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
    return "\n".join([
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
    ])


def generate_header(bundle: ExportBundle, prefix: str = "balbot") -> str:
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
    return apply_prefix("\n\n".join([
        _emit_banner(bundle, f),
        _emit_guard_open(f, ["<stdint.h>"]),
        _emit_identity(bundle),
        _emit_lqr(bundle),
        _emit_filter(bundle),
        _emit_kinematics(bundle),
        _emit_imu(bundle),
        _emit_actuator(bundle),
        _emit_yaw(bundle),
        _emit_firmware(bundle),
        _emit_guard_close(f),
    ]), prefix)


# --------------------------------------------------------------------------- controller
#: bumped whenever the gains header and the controller sources stop fitting each other
ABI_VERSION = 3

_CONTROLLER_BANNER = Template("""\
/*
 * $file: C99 reference implementation of the balbot discrete controller.
 *
 * Generated by balbot $version; do not edit (regenerate with `balbot export-controller`).
 * Robot: $robot
 * Design SHA-256: $design
 *
 * The same difference equations as balbot's Python controller (balbot_cli.firmware.controller),
 * in float arithmetic (no double, no division, no %, no dynamic memory): sensor checks,
 * the accelerometer tilt as a polynomial (no atan2f), complementary tilt filter, encoder
 * kinematics on int32 counts, real derivative, arming and fall cut-off, set-point ramps in
 * int32 fixed point, LQR with integral action and conditional-integration anti-windup, yaw
 * PI with common-mode priority, PWM duty codes.
 * Every number comes from balbot_gains.h (ABI version $abi, checked at compile time).
 *
 * Modes: BALBOT_MODE_DISARMED -> (arm = 1, no latched fault) BALBOT_MODE_ARMING ->
 *   (BALBOT_ARM_SAMPLES good samples in a row with |theta| < BALBOT_ARM_TILT, the tilt
 *   filter restarted at the accelerometer tilt at the first sample of each such run,
 *   |theta_dot| < BALBOT_ARM_RATE and body f_z >= BALBOT_ARM_FZ_BITS, 0.9 g cos(arm tilt):
 *   not lying on a side, not upside down) BALBOT_MODE_ARMED.  Arming zeroes both integrators and
 *   takes the current encoder position and heading as the set-point origin.
 * Faults (out.fault bits): BALBOT_FAULT_SENSOR (this sample rejected: a value non-finite or
 *   beyond BALBOT_ACC_MAX_BITS / BALBOT_GYRO_MAX_BITS, every |f_i| below
 *   BALBOT_ACC_MIN_BITS (an all-zero read), an encoder step > BALBOT_ENC_STEP_MAX, or
 *   BALBOT_STUCK_SAMPLES identical IMU samples in a row; the last good estimate is held and
 *   the velocity window restarts at the next good sample),
 *   BALBOT_FAULT_ENCODER (an encoder step > BALBOT_ENC_STEP_MAX, e.g. a 16-bit counter
 *   wrapping: motors off, latched),
 *   BALBOT_FAULT_SENSOR_TIMEOUT
 *   (more than BALBOT_HOLD_SAMPLES rejected in a row: motors off, latched),
 *   BALBOT_FAULT_FALL (while armed |theta| > BALBOT_FALL_LIMIT, or body f_z below
 *   BALBOT_FALL_FZ_BITS (0.3 g: past 72 deg any way, e.g. on a side) on
 *   BALBOT_FALL_FZ_SAMPLES good samples in a row: motors off, latched),
 *   BALBOT_FAULT_VBUS (v_bus given but outside [BALBOT_V_BUS_MIN, BALBOT_V_BUS_MAX]: a finite
 *   positive reading is clamped into that window, a negative, NaN or infinite one gives the
 *   nominal BALBOT_V_MAX; 0 means not measured: nominal, no fault).  Latched faults clear
 *   only when arm goes to 0.
 *   Whenever the mode is not ARMED both duties are 0.
 */""")

_CONTROLLER_H = """\
#define BALBOT_MODE_DISARMED 0
#define BALBOT_MODE_ARMING 1
#define BALBOT_MODE_ARMED 2
#define BALBOT_FAULT_SENSOR 1u
#define BALBOT_FAULT_SENSOR_TIMEOUT 2u
#define BALBOT_FAULT_FALL 4u
#define BALBOT_FAULT_VBUS 8u
#define BALBOT_FAULT_ENCODER 16u

/* One sample of raw measurements and commands. */
typedef struct {
    int32_t enc_left;   /* cumulative rotor counts RELATIVE TO THE BODY, + = forward */
    int32_t enc_right;
    float acc[3];       /* accelerometer specific force, SENSOR axes x, y, z [m/s^2]
                           (mapped to the body by BALBOT_IMU_BODY_*; upright at rest the
                           body z axis reads +g) */
    float gyro[3];      /* gyroscope rate, SENSOR axes x, y, z [rad/s] */
    float v_bus;        /* measured bus voltage [V]; 0: not measured (nominal used) */
    float x_cmd;        /* position command [m], relative to the set-point origin */
    float v_cmd;        /* forward speed command [m/s]: moves the origin */
    float psi_cmd;      /* heading command [rad], relative to the heading origin */
    float yaw_rate_cmd; /* yaw rate command [rad/s]: turns the heading origin */
    uint8_t arm;        /* 1: run the motors (after the arming sequence); 0: off, clears
                           latched faults */
} balbot_input_t;

/* One sample of controller output. */
typedef struct {
    float u_l;          /* left motor voltage [V] */
    float u_r;          /* right motor voltage [V] */
    int32_t duty_l;     /* signed PWM codes, -BALBOT_PWM_MAX..BALBOT_PWM_MAX */
    int32_t duty_r;
    float e_gamma;      /* gamma - r, position error as a wheel angle [rad] */
    float theta;        /* estimates: tilt [rad], rates [rad/s] */
    float gamma_dot;
    float theta_dot;
    float e_psi;        /* (enc_r - enc_l) - psi_ref in counts (-yaw error / PSI_PER_COUNT) */
    float u_sum;        /* common mode after saturation [V] */
    float u_unsat;      /* common mode before saturation [V] */
    float u_delta;      /* yaw voltage after the headroom clip [V] */
    float x_I;          /* integrator state used in this sample [rad*sample] */
    float x_yaw;        /* yaw integrator used in this sample [count*sample],
                           -x_yaw / (BALBOT_TS BALBOT_PSI_PER_COUNT) in rad*s */
    float v_lim;        /* voltage limit used [V] */
    uint8_t saturated;  /* 1: |u_unsat| > v_lim */
    uint8_t mode;       /* BALBOT_MODE_* */
    uint8_t fault;      /* BALBOT_FAULT_* bits */
} balbot_output_t;

/* Controller state; set it with balbot_init() before the first balbot_step(). */
typedef struct {
    float theta_acc_prev;                  /* previous accelerometer tilt [rad] */
    float s_tilt[BALBOT_CF_ORDER];         /* states of D(z) (DF2T; BALBOT_CF_BE2: c[k-1..k-2]) */
    float v_prev;                          /* D(z)'s previous input (BALBOT_CF_BE2) */
    int32_t csum_hist[BALBOT_VEL_WINDOW];  /* last N_w (enc_left + enc_right) */
    float theta_hist[BALBOT_VEL_WINDOW];   /* last N_w tilts [rad] */
    float theta, gamma_dot, theta_dot;     /* last good estimate */
    int32_t csum, cdiff;                   /* its counts: enc_l + enc_r, enc_r - enc_l */
    uint32_t prev_imu[6];                  /* previous raw acc, gyro bits (stuck check) */
    int32_t prev_enc_l, prev_enc_r;
    float x_I;                             /* position integrator [rad*sample] */
    float x_yaw;                           /* yaw integrator [count*sample] */
    float scale;                           /* Newton estimate of 2 PWM_MAX / v_bus [1/V] */
    /* set-points in q = 2^-BALBOT_Q_BITS counts: forward (of enc_l + enc_r) */
    int32_t ref_i;                         /* origin, whole counts */
    int32_t ref_q;                         /* its fraction [q], 0 <= ref_q < 2^Q_BITS */
    int32_t v_q, v_t;                      /* ramped speed, its target [q per sample] */
    int32_t off_q, x_t;                    /* ramped x_cmd offset, its target [q] */
    float v_last, x_last;                  /* last accepted v_cmd, x_cmd */
    /* heading (of enc_r - enc_l), the same */
    int32_t yref_i, yref_q, w_q, w_t, yoff_q, psi_t;
    float w_last, psi_last;
    uint8_t slot;                          /* the command looked at this sample (0..3) */
    uint8_t newton_stage;                  /* the quarter of the Newton step due (0..3) */
    float newton_e;                        /* its partial result: t, e (clamped), 2 - e */
    uint8_t low_fz;                        /* good samples in a row with f_z < FALL_FZ */
    uint16_t settle;                       /* settled samples while arming */
    uint8_t hist_index;                    /* oldest entry of the histories */
    uint8_t started;                       /* 1 once a good sample filled the histories */
    uint8_t have_prev;
    uint8_t stuck;                         /* identical IMU samples in a row */
    uint8_t bad;                           /* rejected samples in a row */
    uint8_t mode;
    uint8_t latched;                       /* latched fault bits */
} balbot_state_t;

/* Power-on state: DISARMED, filters at rest with tilt theta0 [rad], integrators at 0. */
void balbot_init(balbot_state_t *s, float theta0);

/* Process one sample (call every BALBOT_TS_US microseconds, BALBOT_RATE_HZ times a second). */
void balbot_step(balbot_state_t *s, const balbot_input_t *in, balbot_output_t *out);"""

_CONTROLLER_C = """\
#include "balbot_controller.h"

#include <string.h>

#if !defined(BALBOT_ABI_VERSION) || BALBOT_ABI_VERSION != @ABI@
#error "balbot_gains.h does not fit this controller (ABI version @ABI@): regenerate both"
#endif

static uint32_t balbot_abs_bits(float x)
{
    /* |x| as its IEEE-754 bit pattern: for x >= 0 the bits order like the values, and a
       NaN or infinity is above every finite limit (cheap compares on an 8-bit MCU) */
    uint32_t b;
    memcpy(&b, &x, sizeof b);
    return b & 0x7FFFFFFFUL;
}

static uint32_t balbot_bits(float x)
{
    uint32_t b;
    memcpy(&b, &x, sizeof b);
    return b;
}

static float balbot_from_bits(uint32_t b)
{
    float x;
    memcpy(&x, &b, sizeof x);
    return x;
}

static float balbot_abs(float x)
{
    return balbot_from_bits(balbot_abs_bits(x));
}

static int32_t balbot_key(float x)
{
    /* an int32 that orders like x (non-NaN x): a float compare without a library call */
    const uint32_t b = balbot_bits(x);
    return (b & 0x80000000UL) ? -(int32_t)(b & 0x7FFFFFFFUL) : (int32_t)b;
}

static float balbot_clip(float u, float limit)
{
    /* min(max(u, -limit), limit), limit >= 0 */
    if (balbot_abs_bits(u) > balbot_bits(limit)) {
        return (balbot_bits(u) & 0x80000000UL) ? -limit : limit;
    }
    return u;
}

static int balbot_same_sign(float a, float b)
{
    /* a b > 0 without the product: both non-zero with equal sign bits */
    return balbot_abs_bits(a) != 0 && balbot_abs_bits(b) != 0
           && ((balbot_bits(a) ^ balbot_bits(b)) & 0x80000000UL) == 0;
}

static int32_t balbot_duty(float u, float scale2)
{
    /* round half away from zero, clipped; a NaN voltage gives duty 0.  scale2 = 2 s:
       floor(|u| s + 0.5) = (floor(2 |u| s) + 1) >> 1 (no addition, the doubling is exact) */
    const uint32_t ab = balbot_abs_bits(u);
    float a2;
    int32_t c;
    if (ab > 0x7F800000UL) {
        return 0;
    }
    a2 = balbot_from_bits(ab) * scale2;
    c = balbot_bits(a2) >= BALBOT_PWM_MAX2_BITS ? (int32_t)BALBOT_PWM_MAX
                                                 : (((int32_t)a2 + 1) >> 1);
    return (balbot_bits(u) & 0x80000000UL) ? -c : c;
}

/* the set-point origin uses an arithmetic right shift (floor) of a negative int32 */
typedef char balbot_asr_check[((-256L >> 8) == -1L) ? 1 : -1];

static int32_t balbot_ramp_q(int32_t y, int32_t target, int32_t step)
{
    /* move y toward target by at most step; land on it exactly (|y|, |target| <= 2^30) */
    const int32_t d = target - y;
    if (d > step) {
        return y + step;
    }
    if (d < -step) {
        return y - step;
    }
    return target;
}

static void balbot_advance(int32_t *whole, int32_t *frac, int32_t rate)
{
    /* origin += rate [q]: whole counts in *whole, 0 <= *frac < 2^Q_BITS */
    *frac += rate;
    *whole += *frac >> BALBOT_Q_BITS;
    *frac &= (int32_t)((1L << BALBOT_Q_BITS) - 1);
}

/* kept out of line: inlined twice, -Os on the AVR spills the step's pointers (+100 cycles) */
#if defined(__GNUC__)
#define BALBOT_NOINLINE __attribute__((noinline))
#else
#define BALBOT_NOINLINE
#endif

static BALBOT_NOINLINE int32_t balbot_error_q(int32_t counts, int32_t whole, int32_t frac_off)
{
    /* counts - (whole + frac_off q) in q, counts - whole clamped to +-(2^(30 - Q_BITS) - 1)
       first: monotonic in counts, within int32 (|frac_off| < 2^30) */
    int32_t d = counts - whole;
    if (d > (1L << (30 - BALBOT_Q_BITS)) - 1) {
        d = (int32_t)((1L << (30 - BALBOT_Q_BITS)) - 1);
    } else if (d < -((1L << (30 - BALBOT_Q_BITS)) - 1)) {
        d = -(int32_t)((1L << (30 - BALBOT_Q_BITS)) - 1);
    }
    return d * (int32_t)(1L << BALBOT_Q_BITS) - frac_off;
}

static void balbot_take(float cmd, float *last, int32_t *target, float k, uint32_t max_bits,
                        uint8_t rate)
{
    /* a changed command: its target in q (float32 product, truncated); beyond max_bits
       clamped to it; non-finite: a rate command means 0 (stop), an offset is ignored */
    const uint32_t b = balbot_bits(cmd);
    if (b != balbot_bits(*last)) {
        const uint32_t a = b & 0x7FFFFFFFUL;
        *last = cmd;
        if (a > max_bits) { /* rare: beyond the limit or non-finite */
            if (a >= 0x7F800000UL) {
                if (rate) {
                    *target = 0;
                }
                return;
            }
            cmd = balbot_from_bits(max_bits | (b & 0x80000000UL));
        }
        *target = (int32_t)(cmd * k);
    }
}

static float balbot_q_to_counts(float x)
{
    /* x 2^-Q_BITS exactly (an exponent change; x is integer valued here) */
    uint32_t b = balbot_bits(x);
    if ((b & 0x7F800000UL) > ((uint32_t)BALBOT_Q_BITS << 23)) {
        b -= (uint32_t)BALBOT_Q_BITS << 23;
    } else {
        b &= 0x80000000UL;
    }
    return balbot_from_bits(b);
}

static void balbot_setpoints_at(balbot_state_t *s, int32_t csum, int32_t cdiff)
{
    /* origins at the given counts, every ramp at rest, no command seen */
    s->ref_i = csum;
    s->ref_q = 0;
    s->v_q = 0;
    s->v_t = 0;
    s->off_q = 0;
    s->x_t = 0;
    s->v_last = 0.0f;
    s->x_last = 0.0f;
    s->yref_i = cdiff;
    s->yref_q = 0;
    s->w_q = 0;
    s->w_t = 0;
    s->yoff_q = 0;
    s->psi_t = 0;
    s->w_last = 0.0f;
    s->psi_last = 0.0f;
    s->slot = 0;
}

/* out of line (it runs only while arming: inlined it costs the armed step cycles): count
   settled samples, arm after BALBOT_ARM_SAMPLES of them.  The first sample of each settle
   run starts the tilt filter at the accelerometer tilt (states at 0), so that a filter
   still converging (order 1 at 0.2 Hz: 0.8 s) cannot arm a tilted robot it reads as upright */
static BALBOT_NOINLINE void balbot_arming(balbot_state_t *s, const balbot_input_t *in, int ok)
{
    uint8_t i;
    if (ok && s->settle == 0u) {
        s->theta = s->theta_acc_prev;
        s->v_prev = 0.0f;
        s->started = 0; /* and the velocity window (the jump is no motion) */
        for (i = 0; i < BALBOT_CF_ORDER; ++i) {
            s->s_tilt[i] = 0.0f;
        }
    }
    if (ok && balbot_abs_bits(s->theta) < BALBOT_ARM_TILT_BITS
        && balbot_abs_bits(s->theta_dot) < BALBOT_ARM_RATE_BITS
        && balbot_key(BALBOT_IMU_BODY_Z_SIGN * in->acc[BALBOT_IMU_BODY_Z_AXIS])
           >= (int32_t)BALBOT_ARM_FZ_BITS) {
        if (s->settle < 65535u) {
            s->settle = (uint16_t)(s->settle + 1u);
        }
    } else {
        s->settle = 0;
    }
    if (s->settle >= BALBOT_ARM_SAMPLES) {
        s->mode = BALBOT_MODE_ARMED;
        s->x_I = 0.0f;
        s->x_yaw = 0.0f;
        balbot_setpoints_at(s, s->csum, s->cdiff);
    }
}

void balbot_init(balbot_state_t *s, float theta0)
{
    uint8_t i;
    s->theta_acc_prev = theta0;
    s->v_prev = 0.0f;
    for (i = 0; i < BALBOT_CF_ORDER; ++i) {
        s->s_tilt[i] = 0.0f;
    }
    for (i = 0; i < BALBOT_VEL_WINDOW; ++i) {
        s->csum_hist[i] = 0;
        s->theta_hist[i] = 0.0f;
    }
    for (i = 0; i < 6; ++i) {
        s->prev_imu[i] = 0;
    }
    s->theta = theta0; /* theta[k-1] of the order-1 pole form: at rest at theta0 */
    s->gamma_dot = 0.0f;
    s->theta_dot = 0.0f;
    s->csum = 0;
    s->cdiff = 0;
    s->prev_enc_l = 0;
    s->prev_enc_r = 0;
    s->x_I = 0.0f;
    s->x_yaw = 0.0f;
    s->scale = BALBOT_DUTY2_PER_VOLT;
    s->newton_stage = 0;
    s->newton_e = 0.0f;
    s->low_fz = 0;
    balbot_setpoints_at(s, 0, 0);
    s->settle = 0;
    s->hist_index = 0;
    s->started = 0;
    s->have_prev = 0;
    s->stuck = 0;
    s->bad = 0;
    s->mode = BALBOT_MODE_DISARMED;
    s->latched = 0;
}

void balbot_step(balbot_state_t *s, const balbot_input_t *in, balbot_output_t *out)
{
    uint8_t fault = 0;
    uint8_t i;
    int ok;
    float v_lim, scale, e_gamma, u, x_i, u_sum, e_y, x_y, u_raw, head, u_delta;
    int saturated, clipped;

    /* 1. sensor checks (a NaN fails every comparison) */
    {
        const uint32_t a0 = balbot_abs_bits(in->acc[0]);
        const uint32_t a1 = balbot_abs_bits(in->acc[1]);
        const uint32_t a2 = balbot_abs_bits(in->acc[2]);
        ok = a0 <= BALBOT_ACC_MAX_BITS && a1 <= BALBOT_ACC_MAX_BITS && a2 <= BALBOT_ACC_MAX_BITS
             && balbot_abs_bits(in->gyro[0]) <= BALBOT_GYRO_MAX_BITS
             && balbot_abs_bits(in->gyro[1]) <= BALBOT_GYRO_MAX_BITS
             && balbot_abs_bits(in->gyro[2]) <= BALBOT_GYRO_MAX_BITS
             && (a0 >= BALBOT_ACC_MIN_BITS || a1 >= BALBOT_ACC_MIN_BITS
                 || a2 >= BALBOT_ACC_MIN_BITS);
    }
    if (s->have_prev) {
        const int32_t dl = in->enc_left - s->prev_enc_l;
        const int32_t dr = in->enc_right - s->prev_enc_r;
        if (dl > BALBOT_ENC_STEP_MAX || dl < -BALBOT_ENC_STEP_MAX
            || dr > BALBOT_ENC_STEP_MAX || dr < -BALBOT_ENC_STEP_MAX) {
            ok = 0;
            s->latched |= BALBOT_FAULT_ENCODER; /* the jump would land in the position */
        }
    }
    s->prev_enc_l = in->enc_left;
    s->prev_enc_r = in->enc_right;
    {
        int same = s->have_prev;
        for (i = 0; i < 3; ++i) {
            const uint32_t a = balbot_bits(in->acc[i]);
            const uint32_t g = balbot_bits(in->gyro[i]);
            same = same && a == s->prev_imu[i] && g == s->prev_imu[3 + i];
            s->prev_imu[i] = a;
            s->prev_imu[3 + i] = g;
        }
        s->stuck = same ? (uint8_t)(s->stuck < 255u ? s->stuck + 1u : 255u) : (uint8_t)0;
        if (s->stuck >= BALBOT_STUCK_SAMPLES) {
            ok = 0;
        }
    }
    s->have_prev = 1;

    if (ok) {
        /* 2. tilt: theta = theta_acc + D(z) v, D(z) = CF_INCR_NUM / CF_DEN in DF2T */
        float f_x = BALBOT_IMU_BODY_X_SIGN * in->acc[BALBOT_IMU_BODY_X_AXIS];
        float f_z = BALBOT_IMU_BODY_Z_SIGN * in->acc[BALBOT_IMU_BODY_Z_AXIS];
        const int32_t kz = balbot_key(f_z);
        const float w_y = BALBOT_IMU_BODY_Y_SIGN * in->gyro[BALBOT_IMU_BODY_Y_AXIS];
        const int32_t csum = in->enc_left + in->enc_right;
        float theta_acc, gyro_incr, v, c, theta, theta_dot;
        uint8_t j;
        /* accelerometer tilt, no division: s = -f_x / g, c = f_z / g, theta_acc =
           s (4 - c) / 3 (theta - theta^5 / 30 for |f| = g); beyond 90 deg sign(s) (4 - c) / 3;
           |f_x| clamped to g first, and f_z to >= -g (a shock reads at most 1 rad upright,
           every reading is within 5/3 rad) */
        if (balbot_abs_bits(f_x) > BALBOT_G_BITS) {
            f_x = balbot_from_bits(BALBOT_G_BITS | (balbot_bits(f_x) & 0x80000000UL));
        }
        if (kz >= (int32_t)BALBOT_FALL_FZ_BITS) {
            /* f_z >= FALL_FZ: the usual case, one compare (f_z <= ACC_MAX < 4 g here, so
               4 - c > 0 and |theta_acc| < 4/3) */
            s->low_fz = 0;
            theta_acc = f_x * (f_z * BALBOT_TILT_A + BALBOT_TILT_B);
        } else {
            if (s->low_fz < 255u) {
                s->low_fz = (uint8_t)(s->low_fz + 1u); /* f_z < FALL_FZ: lying on a side? */
            }
            if (kz > 0) {
                theta_acc = f_x * (f_z * BALBOT_TILT_A + BALBOT_TILT_B);
            } else {
                if (kz < -(int32_t)BALBOT_G_BITS) {
                    f_z = -BALBOT_G;
                }
                theta_acc = balbot_from_bits(balbot_bits(f_z * BALBOT_TILT_C + BALBOT_TILT_D)
                                             | (~balbot_bits(f_x) & 0x80000000UL));
            }
        }
        gyro_incr = BALBOT_TS * w_y;
        v = gyro_incr - (theta_acc - s->theta_acc_prev);
        s->theta_acc_prev = theta_acc;
#if BALBOT_CF_ORDER == 1 && BALBOT_CF_POLE_FORM
        /* order 1 with CF_INCR_NUM[0] = -CF_DEN[1] = p: c[k] = p (v[k] + c[k-1]); with
           theta[k-1] = theta_acc[k-1] + c[k-1] that is the classic
           theta = theta_acc + p (theta[k-1] + Ts w_y - theta_acc) */
        (void)v;
        c = BALBOT_CF_INCR_NUM[0] * (gyro_incr + s->theta - theta_acc);
#elif BALBOT_CF_ORDER == 2 && BALBOT_CF_BE2
        /* CF_INCR_NUM = [b, -b, 0] and CF_DEN[2] = b: D(z) in direct form I,
           c[k] = b (v[k] - v[k-1] - c[k-2]) - CF_DEN[1] c[k-1]; s_tilt = [c[k-1], c[k-2]] */
        c = BALBOT_CF_INCR_NUM[0] * (v - s->v_prev - s->s_tilt[1])
            - BALBOT_CF_DEN[1] * s->s_tilt[0];
        s->v_prev = v;
        s->s_tilt[1] = s->s_tilt[0];
        s->s_tilt[0] = c;
#elif BALBOT_CF_ORDER == 2 && BALBOT_CF_INCR_ANTI
        {
            /* CF_INCR_NUM = [b, -b, 0]: the DF2T with b v formed once */
            const float bv = BALBOT_CF_INCR_NUM[0] * v;
            c = bv + s->s_tilt[0];
            s->s_tilt[0] = s->s_tilt[1] - bv - BALBOT_CF_DEN[1] * c;
            s->s_tilt[1] = -BALBOT_CF_DEN[2] * c;
        }
#else
        c = BALBOT_CF_INCR_NUM[0] * v + s->s_tilt[0];
        for (i = 0; i + 1 < BALBOT_CF_ORDER; ++i) {
            s->s_tilt[i] = BALBOT_CF_INCR_NUM[i + 1] * v - BALBOT_CF_DEN[i + 1] * c
                           + s->s_tilt[i + 1];
        }
        /* CF_INCR_NUM[n] = 0 by construction: the last state has no input term */
        s->s_tilt[BALBOT_CF_ORDER - 1] = -BALBOT_CF_DEN[BALBOT_CF_ORDER] * c;
#endif
        theta = theta_acc + c;

        /* 3. real derivative over N_w samples on integer counts */
        if (!s->started) {
            for (j = 0; j < BALBOT_VEL_WINDOW; ++j) {
                s->csum_hist[j] = csum;
                s->theta_hist[j] = theta;
            }
            s->started = 1;
        }
        j = s->hist_index; /* oldest entry: the value N_w samples ago */
        theta_dot = (theta - s->theta_hist[j]) * BALBOT_VEL_GAIN;
        s->gamma_dot = (float)(csum - s->csum_hist[j]) * BALBOT_GDOT_PER_COUNT + theta_dot;
        s->csum_hist[j] = csum;
        s->theta_hist[j] = theta;
        s->hist_index = (uint8_t)(j + 1u == BALBOT_VEL_WINDOW ? 0u : j + 1u);
        s->theta = theta;
        s->theta_dot = theta_dot;
        s->csum = csum;
        s->cdiff = in->enc_right - in->enc_left;
        s->bad = 0;
    } else {
        fault |= BALBOT_FAULT_SENSOR;
        s->started = 0; /* the velocity window restarts from the next good sample */
        if (s->bad < 255u) {
            s->bad = (uint8_t)(s->bad + 1u);
        }
        if (s->bad > BALBOT_HOLD_SAMPLES) {
            s->latched |= BALBOT_FAULT_SENSOR_TIMEOUT;
        }
    }

    /* 4. bus voltage: a finite positive measurement clamped into [V_BUS_MIN, V_BUS_MAX]
       (outside: FAULT_VBUS; 1/v by Newton), else (0, negative, NaN, inf) the nominal */
    float v_bus = in->v_bus;
    uint8_t measured = 1u;
    {
        const uint32_t vb = balbot_bits(v_bus);
        if (vb - BALBOT_V_BUS_MIN_BITS > BALBOT_V_BUS_MAX_BITS - BALBOT_V_BUS_MIN_BITS) {
            /* outside the window (one unsigned compare when inside) */
            if (vb - 1UL < 0x7F7FFFFFUL) { /* bits 1..0x7F7FFFFF: 0 < v < inf, clamped */
                v_bus = balbot_from_bits(vb < BALBOT_V_BUS_MIN_BITS ? BALBOT_V_BUS_MIN_BITS
                                                                    : BALBOT_V_BUS_MAX_BITS);
                fault |= BALBOT_FAULT_VBUS;
            } else {
                measured = 0u;
                if (vb & 0x7FFFFFFFUL) {
                    fault |= BALBOT_FAULT_VBUS; /* negative, NaN, inf; 0: not measured */
                }
            }
        }
    }
    if (measured) {
        /* scale tracks 2 PWM_MAX / v_bus by one Newton step every four samples, one
           float operation each: t = v_bus / (2 PWM_MAX); e = t scale; f = 2 - e;
           scale <- scale f */
        /* the command limit BALBOT_V_MAX still holds (both positive: compare the bits) */
        v_lim = balbot_bits(v_bus) < balbot_bits(BALBOT_V_MAX) ? v_bus : BALBOT_V_MAX;
        /* e is clamped to [0.5, 1.5] (e (2 - e) alone diverges for e >= 2, a bus step of
           ratio >= 2 inside the window), scale to [SCALE_MIN, SCALE_MAX]: both positive,
           compared as bits; from any e in the window the relative error is below 1e-3
           after 5 steps (20 samples) */
        if (s->newton_stage == 0u) {
            s->newton_e = v_bus * BALBOT_INV_2PWM_MAX;
        } else if (s->newton_stage == 1u) {
            float e = s->newton_e * s->scale;
            if (balbot_bits(e) > 0x3FC00000UL) {
                e = 1.5f;
            } else if (balbot_bits(e) < 0x3F000000UL) {
                e = 0.5f;
            }
            s->newton_e = e;
        } else if (s->newton_stage == 2u) {
            s->newton_e = 2.0f - s->newton_e;
        } else {
            float sc = s->scale * s->newton_e;
            if (balbot_bits(sc) > BALBOT_SCALE_MAX_BITS) {
                sc = BALBOT_SCALE_MAX;
            } else if (balbot_bits(sc) < BALBOT_SCALE_MIN_BITS) {
                sc = BALBOT_SCALE_MIN;
            }
            s->scale = sc;
        }
        s->newton_stage = (uint8_t)((s->newton_stage + 1u) & 3u);
        scale = s->scale;
    } else {
        v_lim = BALBOT_V_MAX;
        s->scale = BALBOT_DUTY2_PER_VOLT;
        s->newton_stage = 0;
        scale = BALBOT_DUTY2_PER_VOLT;
    }

    /* 5. arming and the fall cut-off */
    if (!in->arm) {
        s->latched = 0;
        s->mode = BALBOT_MODE_DISARMED;
    } else if (s->latched) {
        s->mode = BALBOT_MODE_DISARMED;
    } else {
        if (s->mode == BALBOT_MODE_DISARMED) {
            s->mode = BALBOT_MODE_ARMING;
            s->settle = 0;
        }
        if (s->mode == BALBOT_MODE_ARMING) {
            balbot_arming(s, in, ok);
        }
        /* lying on a side reads theta ~ 0: low_fz (good samples in a row with f_z below
           BALBOT_FALL_FZ) tells */
        if (s->mode == BALBOT_MODE_ARMED && (balbot_abs_bits(s->theta) > BALBOT_FALL_LIMIT_BITS
                                             || s->low_fz >= BALBOT_FALL_FZ_SAMPLES)) {
            s->latched |= BALBOT_FAULT_FALL;
            s->mode = BALBOT_MODE_DISARMED;
        }
    }
    fault |= s->latched;
    out->theta = s->theta;
    out->gamma_dot = s->gamma_dot;
    out->theta_dot = s->theta_dot;
    out->v_lim = v_lim;
    out->mode = s->mode;
    out->fault = fault;
    if (s->mode != BALBOT_MODE_ARMED) {
        s->x_I = 0.0f;
        s->x_yaw = 0.0f;
        out->u_l = 0.0f;
        out->u_r = 0.0f;
        out->duty_l = 0;
        out->duty_r = 0;
        out->e_gamma = 0.0f;
        out->u_sum = 0.0f;
        out->u_unsat = 0.0f;
        out->u_delta = 0.0f;
        out->x_I = 0.0f;
        out->x_yaw = 0.0f;
        out->e_psi = 0.0f;
        out->saturated = 0;
        return;
    }

    /* 6. set-points in q (int32).  One command per sample is looked at, in turn v_cmd,
       x_cmd, yaw_rate_cmd, psi_cmd (a change waits at most 3 samples); it is converted to q
       (one float32 product, truncated) when it changed, clamped to BALBOT_*_CMD_MAX (a
       non-finite rate command: 0, a non-finite offset: ignored).  The ramps and the origins
       are integer; an idle ramp costs a compare. */
    switch (s->slot) {
    case 0u:
        balbot_take(in->v_cmd, &s->v_last, &s->v_t, BALBOT_V_CMD_Q, BALBOT_V_CMD_MAX_BITS, 1u);
        break;
    case 1u:
        balbot_take(in->x_cmd, &s->x_last, &s->x_t, BALBOT_X_CMD_Q, BALBOT_X_CMD_MAX_BITS, 0u);
        break;
    case 2u:
        balbot_take(in->yaw_rate_cmd, &s->w_last, &s->w_t, BALBOT_W_CMD_Q,
                    BALBOT_W_CMD_MAX_BITS, 1u);
        break;
    default:
        balbot_take(in->psi_cmd, &s->psi_last, &s->psi_t, BALBOT_PSI_CMD_Q,
                    BALBOT_PSI_CMD_MAX_BITS, 0u);
        break;
    }
    s->slot = (uint8_t)((s->slot + 1u) & 3u);
    if (s->v_q != s->v_t) {
        s->v_q = balbot_ramp_q(s->v_q, s->v_t, BALBOT_RAMP_ACCEL_Q);
    }
    if (s->v_q != 0) {
        balbot_advance(&s->ref_i, &s->ref_q, s->v_q);
    }
    if (s->off_q != s->x_t) {
        s->off_q = balbot_ramp_q(s->off_q, s->x_t, BALBOT_RAMP_SPEED_Q);
    }
    if (s->w_q != s->w_t) {
        s->w_q = balbot_ramp_q(s->w_q, s->w_t, BALBOT_YAW_RAMP_ACCEL_Q);
    }
    if (s->w_q != 0) {
        balbot_advance(&s->yref_i, &s->yref_q, s->w_q);
    }
    if (s->yoff_q != s->psi_t) {
        s->yoff_q = balbot_ramp_q(s->yoff_q, s->psi_t, BALBOT_YAW_RAMP_RATE_Q);
    }

    /* 7. u = -K (x_hat - Nx r) - Ki x_I (Nx = [1, 0, 0, 0], Nu = 0), saturated */
    e_gamma = (float)balbot_error_q(s->csum, s->ref_i, s->ref_q + s->off_q)
              * BALBOT_HALF_RAD_PER_Q + s->theta;
    u = -BALBOT_K[0] * e_gamma - BALBOT_K[1] * s->theta - BALBOT_K[2] * s->gamma_dot
        - BALBOT_K[3] * s->theta_dot;
    x_i = s->x_I;
#if BALBOT_HAS_INTEGRAL
    u -= BALBOT_KI * x_i;
#endif
    saturated = balbot_abs_bits(u) > balbot_bits(v_lim);
    u_sum = balbot_clip(u, v_lim);

    /* 8. x_I[k+1] = x_I[k] + (y - r), skipped when saturated and pushing further */
#if BALBOT_HAS_INTEGRAL
#if BALBOT_KI_NEGATIVE
    if (!(BALBOT_ANTI_WINDUP && saturated && balbot_same_sign(e_gamma, u))) {
#else
    if (!(BALBOT_ANTI_WINDUP && saturated && balbot_same_sign(-e_gamma, u))) {
#endif
        s->x_I = x_i + e_gamma;
    }
#endif

    /* 9. yaw PI, clipped to the headroom the common mode leaves, with anti-windup */
    /* in count units: e_c = (enc_r - enc_l) - psi_ref counts = -e / BALBOT_PSI_PER_COUNT,
       x_c = -x_yaw / (BALBOT_TS BALBOT_PSI_PER_COUNT) */
    e_y = balbot_q_to_counts((float)balbot_error_q(s->cdiff, s->yref_i, s->yref_q + s->yoff_q));
    x_y = s->x_yaw;
    u_raw = BALBOT_YAW_KP_C * e_y + BALBOT_YAW_KI_C * x_y;
    head = v_lim - balbot_abs(u_sum);
    clipped = balbot_abs_bits(u_raw) > balbot_bits(head); /* head >= 0 */
    u_delta = clipped ? ((balbot_bits(u_raw) & 0x80000000UL) ? -head : head) : u_raw;
    if (!(clipped && balbot_same_sign(-e_y, u_raw))) {
        s->x_yaw = balbot_clip(x_y + e_y, BALBOT_X_YAW_MAX_C);
    }

    /* 10. wheel voltages (within +-v_lim by construction) and PWM duty codes */
    out->u_l = u_sum - u_delta;
    out->u_r = u_sum + u_delta;
    out->duty_l = balbot_duty(out->u_l, scale);
    out->duty_r = balbot_duty(out->u_r, scale);
    out->e_gamma = e_gamma;
    out->u_sum = u_sum;
    out->u_unsat = u;
    out->u_delta = u_delta;
    out->x_I = x_i;
    out->x_yaw = x_y;
    out->e_psi = e_y;
    out->saturated = (uint8_t)saturated;
}
""".replace("@ABI@", str(ABI_VERSION))


def _emit_controller_banner(b: ExportBundle, file: str) -> str:
    return _CONTROLLER_BANNER.substitute(
        file=file, version=c_comment_text(b.tool_version), robot=c_comment_text(b.robot_name),
        design=b.design_sha256, abi=ABI_VERSION)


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
