"""JSON export: the content and metadata of the C gains header, machine-readable.

:func:`generate_json` returns a string (full double precision, deterministic:
``json.dumps(indent=2)`` plus a newline, keys in the documented order); nothing
here writes a file.
"""

from __future__ import annotations

import json
import math

from ..errors import ExportError
from .bundle import ExportBundle

__all__ = ["CONTROL_LAW", "INTEGRATOR", "SCHEMA_VERSION", "generate_json", "export_dict",
           "json_schema"]

#: bumped when a key changes meaning or disappears (new keys do not bump it)
SCHEMA_VERSION = 4  # 4: "verdict" (ready/fragile/unstable, failed floors), latency_s

CONTROL_LAW = "u = Nu r - K (x_hat - Nx r) - Ki x_I, r = x_ref / wheel_radius"
INTEGRATOR = "x_I[k+1] = x_I[k] + (y - r), y = gamma, x_I[0] = 0"
_STATES = ["gamma", "theta", "gamma_dot", "theta_dot"]
_STATE_UNITS = ["rad", "rad", "rad/s", "rad/s"]


def _anti_windup(b: ExportBundle) -> str:
    if not b.integral:
        return "none (no integrator)"
    if not b.anti_windup:
        return "off (x_I always updated)"
    return ("conditional integration: skip the x_I update when |u| > v_max and"
            " (-Ki (y - r)) u > 0")


def export_dict(bundle: ExportBundle, vectors: dict | None = None) -> dict:
    """The export as a JSON-ready dict (SI units; ``Ki`` is ``null`` without integral).

    Everything a port (MicroPython, ROS, another MCU) needs to reimplement the firmware
    controller exactly: the law, the estimator equations with the coefficient order, the
    kinematics, the yaw PI form, the clipping order, the duty rounding, the sensor signs and
    units, the firmware limits, and (``vectors``) the test vectors to check the port with.
    """
    from .c_source import ABI_VERSION, setpoint_scales
    from .controller import Q_BITS, tilt_constants

    b = bundle
    fwc = b.firmware
    sc = setpoint_scales(b)
    tilt = tilt_constants(fwc.gravity)
    cpr_rad = b.counts_per_rad
    d = {
        "schema_version": SCHEMA_VERSION,
        "tool": f"balbot {b.tool_version}",
        "robot": b.robot_name,
        "parts": list(b.part_names),
        "params_sha256": b.params_sha256,
        "design_sha256": b.design_sha256,
        "abi_version": ABI_VERSION,
        "implemented": {"stable": b.implemented_stable,
                        "spectral_radius": b.spectral_radius,
                        "forced": b.forced,
                        "latency_s": b.latency},
        "verdict": {"level": b.verdict_level,
                    "failed": [{"name": n, "value": v if math.isfinite(v) else None,
                                "limit": lim, "unit": u} for n, v, lim, u, _ in b.failed_floors]},
        "units": {"angle": "rad", "rate": "rad/s", "length": "m", "voltage": "V",
                  "time": "s", "acceleration": "m/s^2", "encoder": "counts"},
        "state_order": list(_STATES),
        "state_units": list(_STATE_UNITS),
        "input": {"name": "u_a", "unit": "V",
                  "description": "common-mode motor armature voltage"},
        "control_law": CONTROL_LAW,
        "control_law_firmware": "e_gamma = ((enc_l + enc_r) - ref) * half_rad_per_count +"
                                " theta (integer difference first); u = -K[0] e_gamma -"
                                " K[1] theta - K[2] gamma_dot - K[3] theta_dot - Ki x_I"
                                " (Nx = [1, 0, 0, 0], Nu = 0)",
        "integrator": INTEGRATOR,
        "anti_windup": _anti_windup(b),
        "discretization": f"exact zero-order hold at Ts = {b.Ts!r} s",
        "Ts": b.Ts,
        "rate_hz": b.rate_hz,
        "ts_us": b.ts_us,
        "K": list(b.K),
        "Ki": b.Ki,
        "has_integral": b.integral,
        "Nx": list(b.Nx),
        "Nu": b.Nu,
        "filter": {
            "order": b.filter_order,
            "method": b.filter_method,
            "fc": b.filter_fc,
            "Tc": b.filter_Tc,
            "den": list(b.cf_den),
            "acc_num": list(b.cf_acc_num),
            "gyro_num": list(b.cf_gyro_num),
            "incr_num": list(b.cf_incr_num),
            "warnings": list(b.filter_warnings),
        },
        "estimator": {
            "coefficient_order": "descending powers of z: [z^0, z^-1, ..., z^-n] as"
                                 " direct-form coefficients; den[0] = 1",
            "equations": [
                "f_b = body(acc), w_y = body(gyro)[y]  (imu.body_from_sensor)",
                "theta_acc = f_x (f_z tilt_a + tilt_b) if f_z > 0 (= s (4 - c) / 3, s = -f_x / g,"
                " c = f_z / g: no division); else copysign(tilt_d + f_z tilt_c, -f_x)",
                "v = Ts w_y - (theta_acc - theta_acc_prev); theta_acc_prev = theta_acc",
                "c = incr_num[0] v + s[0]; s[i] = incr_num[i+1] v - den[i+1] c + s[i+1]"
                " (i < n-1); s[n-1] = -den[n] c  (DF2T of D(z) = incr_num / den)",
                "theta = theta_acc + c",
                "theta_dot = (theta - theta[k - N_w]) / (N_w Ts)",
                "gamma_dot = ((enc_l + enc_r) - (enc_l + enc_r)[k - N_w]) * half_rad_per_count"
                " / (N_w Ts) + theta_dot",
                "the first good sample fills the N_w histories (rates start at 0)",
            ],
            "velocity_window": b.velocity_window,
            "tilt_error_bound_rad": fwc.tilt_error_bound(),
            "tilt_error": "|theta_acc - theta| <= theta^5 / 30 for |f| = g, |theta| <= 90 deg"
                          " (tilt_error_bound_rad: at the fall limit); accelerometer gains"
                          " 1 + e_x, 1 + e_z add about (e_x - e_z / 3) theta; f_x, f_z are"
                          " clamped to +-g first (every reading within 5/3 rad, a horizontal"
                          " shock at most 1 rad)",
        },
        "velocity_window": b.velocity_window,
        "encoder": {"counts_per_rev": b.counts_per_rev,
                    "rad_per_count_wheel": b.rad_per_count_wheel,
                    "sign": "cumulative rotor counts relative to the body, + = forward"},
        "kinematics": {
            "theta_wheel": "enc * rad_per_count_wheel + theta (per wheel)",
            "gamma": "(theta_l + theta_r) / 2",
            "psi": "(wheel_radius / wheel_distance) (theta_r - theta_l)",
            "half_rad_per_count": 0.5 / cpr_rad,
            "psi_per_count": b.wheel_radius / b.wheel_distance / cpr_rad,
            "counts_sum_per_m": 2.0 * cpr_rad / b.wheel_radius,
            "counts_diff_per_rad": b.wheel_distance / b.wheel_radius * cpr_rad,
        },
        "gear_ratio": b.gear_ratio,
        "wheel_radius": b.wheel_radius,
        "wheel_distance": b.wheel_distance,
        "v_max": b.v_max,
        "pwm_bits": b.pwm_bits,
        "pwm_max": b.pwm_max,
        "duty_per_volt": b.duty_per_volt,
        "yaw": {"kp": b.yaw_kp, "ki": b.yaw_ki,
                "form": "e = psi_ref - psi; u_raw = kp e + ki x_yaw; u_delta = clip(u_raw,"
                        " +-(v_lim - |u_sum|)); x_yaw += Ts e unless the clip is active and"
                        " e u_raw > 0; |x_yaw| <= v_max / ki (forward Euler)"},
        "clipping_order": ["u_sum = clip(u, +-v_lim) (common mode first)",
                           "anti-windup test on u (before the clip)",
                           "u_delta = clip(u_raw, +-(v_lim - |u_sum|)) (yaw gets the headroom)",
                           "u_l = u_sum - u_delta, u_r = u_sum + u_delta (no further clip)"],
        "duty_rounding": "duty = sign(u) min(floor(|u| s + 0.5), pwm_max), round half away"
                         " from zero; s = duty_per_volt, or with a measured bus voltage"
                         " s <- clip(s (2 - e), pwm_max / v_bus_max, pwm_max / v_bus_min),"
                         " e = clip((v_bus / pwm_max) s, 0.5, 1.5), one step every four"
                         " samples, one operation each (t = v_bus / pwm_max; e = clip(t s);"
                         " f = 2 - e; s <- clip(s f)); computed as"
                         " (floor(2 |u| s) + 1) >> 1 (no addition of 0.5); |duty| <= pwm_max"
                         " with the sign of u; NaN gives 0",
        "imu": {
            "axes": list(b.imu_axes),
            "accelerometer": "specific force in the sensor's axes (upright at rest: +g up)",
            "tilt": "theta_acc ~ atan2(-f_x, f_z), f in body axes (see estimator.equations)",
            "body_from_sensor": [{"axis": i, "sign": s} for i, s in b.imu_body_axes],
            "signs": {"upright_at_rest": "body z reads +g",
                      "tilted_forward": "body x reads -g sin(theta) < 0",
                      "pitching_forward": "body y gyro > 0",
                      "rolling_forward": "enc_left, enc_right increase",
                      "turning_left": "enc_right - enc_left increases"},
        },
        "firmware": {
            "modes": {"0": "disarmed", "1": "arming", "2": "armed"},
            "faults": {"1": "sensor sample rejected (estimate held)",
                       "2": "sensor timeout (latched)", "4": "fall (latched)",
                       "8": "bus voltage implausible (nominal used)"},
            "fall_limit": fwc.fall_limit, "arm_samples": fwc.arm_samples,
            "arm_tilt": fwc.arm_tilt, "arm_rate": fwc.arm_rate,
            "acc_max": fwc.acc_max, "gyro_max": fwc.gyro_max, "acc_min": fwc.acc_min,
            "enc_step_max": fwc.enc_step_max, "stuck_samples": fwc.stuck_samples,
            "hold_samples": fwc.hold_samples, "ramp_speed": fwc.ramp_speed,
            "ramp_accel": fwc.ramp_accel, "yaw_ramp_rate": fwc.yaw_ramp_rate,
            "yaw_ramp_accel": fwc.yaw_ramp_accel, "v_bus_min": fwc.v_bus_min,
            "v_bus_max": fwc.v_bus_max, "cmd_max": fwc.cmd_max,
            "arm_fz_min": fwc.arm_fz_min, "fall_fz_min": fwc.fall_fz_min,
            "fall_fz_samples": fwc.fall_fz_samples,
            "attitude": "arming needs body f_z >= arm_fz_min on every settle sample; armed,"
                        " f_z < fall_fz_min on fall_fz_samples good samples in a row is a"
                        " fall (lying on a side reads theta ~ 0)",
            "tilt_a": tilt[0], "tilt_b": tilt[1], "tilt_c": tilt[2], "tilt_d": 4.0 / 3.0,
            "setpoints": {
                "q_bits": Q_BITS,
                "form": "int32 in q = 2^-q_bits counts (of enc_l + enc_r forward, enc_r - enc_l"
                        " yaw); one command per sample is looked at, in turn v_cmd, x_cmd,"
                        " yaw_rate_cmd, psi_cmd from the first armed sample, and converted"
                        " when it changed (float32 bits): target ="
                        " trunc(float32(cmd * factor)); rate += clip(target - rate, +-step);"
                        " frac += rate, whole += frac >> q_bits, frac &= 2^q_bits - 1; offset +="
                        " clip(target - offset, +-step); e_q = (counts - whole) 2^q_bits - frac -"
                        " offset, counts - whole clamped to +-(2^(30 - q_bits) - 1) first"
                        " (monotonic); a finite command above its max is clamped to it, a"
                        " non-finite v_cmd or yaw_rate_cmd means 0 (stop), a non-finite x_cmd or"
                        " psi_cmd"
                        " is ignored",
                "x_cmd_q": sc.x_q, "v_cmd_q": sc.v_q, "psi_cmd_q": sc.psi_q, "w_cmd_q": sc.w_q,
                "ramp_speed_q": sc.x_step, "ramp_accel_q": sc.v_step,
                "yaw_ramp_rate_q": sc.psi_step, "yaw_ramp_accel_q": sc.w_step,
                "x_cmd_max": sc.x_max, "v_cmd_max": sc.v_max, "psi_cmd_max": sc.psi_max,
                "yaw_rate_cmd_max": sc.w_max,
            },
        },
    }
    if b.theta_trim != 0.0:  # a robot that balances tilted (a centred one: as before)
        fx, fz = b.trim_specific_force
        d["trim"] = {"theta": b.theta_trim, "specific_force": {"x": fx, "z": fz},
                     "use": "the law, the arming tilt and the fall limit use theta -"
                            " trim.theta (theta: the estimated true body tilt); e_gamma adds"
                            " the true theta"}
    if b.sensors != "both":  # one sensor missing (a robot with both: as before)
        d["sensors"] = {
            "accelerometer": b.sensors != "gyro", "gyroscope": b.sensors != "accel",
            "estimator": ("no accelerometer: theta_acc = trim.theta (0 without a trim) on every"
                          " sample, so theta = (1 - H(z)) of the gyro integral (a leaky"
                          " integration); acc is never read, no f_z attitude check, no"
                          " accelerometer limits" if b.sensors == "gyro" else
                          "no gyroscope: w_y = 0, so theta = H(z) theta_acc; gyro is never"
                          " read, no gyro limit"),
            "test_vectors": "the missing sensor's inputs are NaN (never read)"}
    if b.kalman is not None:  # the Kalman filter (the complementary filter: as before)
        _kalman_sections(d, b)
    if vectors is not None:
        d["test_vectors"] = vectors
    return d


#: the units of the Kalman filter's states
_KALMAN_UNITS = {"gamma": "rad", "theta": "rad (from the trim)", "gamma_dot": "rad/s",
                 "theta_dot": "rad/s", "gyro_bias": "rad/s", "voltage_dist": "V",
                 "torque_dist": "N m"}


def _kalman_sections(d: dict, b: ExportBundle) -> None:
    """A Kalman robot's export: ``kalman`` (the matrices, row-major) and the estimator's
    equations in place of the complementary filter's (``filter`` then is the complementary
    filter the file would run with ``kind = "complementary"``, not what runs)."""
    k = b.kalman
    assert k is not None
    d["kalman"] = {
        "states": list(k.states), "outputs": list(k.outputs), "n": k.n, "p": k.p,
        "whole": k.whole, "carried": k.carried, "bias_index": k.bias,
        "uses_f_z": k.uses_fz,
        "state_units": [_KALMAN_UNITS[s] for s in k.states],
        "Phi": [list(k.phi[4 * i:4 * i + 4]) for i in range(4)],
        "G0": list(k.g0), "G1": list(k.g1),
        "C": [list(k.C[j * k.n:(j + 1) * k.n]) for j in range(k.p)],
        "D": list(k.D),
        "L": [list(k.L[i * k.p:(i + 1) * k.p]) for i in range(k.n)],
        "f_trim": list(k.f_trim),
    }
    d["estimator"] = {
        "kind": "kalman",
        "coefficient_order": "kalman.Phi, C, L: rows of row-major matrices; F = diag(Phi, 1,"
                             " 0, 0) (1 on the gyro bias, 0 on the disturbances); G0, G1 ="
                             " [g0; 0], [g1; 0]",
        "equations": [
            "f_b = body(acc), w_y = body(gyro)[y]  (imu.body_from_sensor)",
            "y = [enc, gyro, f_x, f_z] of the sensors there are (kalman.outputs): enc = (enc_l +"
            " enc_r) * half_rad_per_count + trim.theta, gyro = w_y, f = f_b - kalman.f_trim"
            " (before any clamp)",
            "first sample after reset: s_prior[0] = enc + s_prior[1]",
            "s_post = s_prior + L (y - C s_prior - D u_hist[whole])  (a rejected sample:"
            " s_post = s_prior, the law holds the last estimate)",
            "theta = s_post[1] + trim.theta, gamma_dot = s_post[2], theta_dot = s_post[3]",
            "theta_acc = f_x (f_z tilt_a + tilt_b) if f_z > 0; else copysign(tilt_d + f_z"
            " tilt_c, -f_x) (f_x, f_z clamped to +-g first): the arming restart only",
            "arming restart (first sample of each settle run): s_post = 0 but the bias,"
            " s_post[1] = theta_acc - trim.theta, s_post[0] = (enc_l + enc_r) *"
            " half_rad_per_count + theta_acc",
            "end of every step: u_hist = [u_sum (0 when not armed), u_hist[:-1]] (whole + 2"
            " entries); s_prior = F s_post + G0 u_hist[whole] + G1 u_hist[whole + 1]",
        ],
        "tilt_error_bound_rad": b.firmware.tilt_error_bound(),
    }


def generate_json(bundle: ExportBundle, vectors: dict | None = None) -> str:
    """The export as deterministic JSON text (``indent=2``, trailing newline).

    Raises
    ------
    ExportError
        A number is not finite (JSON has no NaN or infinity).
    """
    if not isinstance(bundle, ExportBundle):
        raise ExportError(f"bundle: expected an ExportBundle, got {type(bundle).__name__}")
    try:
        return json.dumps(export_dict(bundle, vectors), indent=2, allow_nan=False) + "\n"
    except ValueError as exc:
        raise ExportError(f"cannot export a non-finite number as JSON ({exc})") from None


def _num() -> dict:
    return {"type": "number"}


def _nums(n: int | None = None) -> dict:
    d: dict = {"type": "array", "items": _num()}
    if n is not None:
        d["minItems"] = d["maxItems"] = n
    return d


def json_schema() -> dict:
    """JSON Schema (draft 2020-12) of ``balbot export-gains --format json``."""
    str_ = {"type": "string"}
    fl = {"type": "number"}
    maybe = {"type": ["number", "string"]}  # "nan", "inf" in the test vectors
    sample = {"type": "object", "required": ["k", "in", "out"], "properties": {
        "k": {"type": "integer"},
        "in": {"type": "object", "required": ["enc_left", "enc_right", "acc", "gyro", "v_bus",
                                              "x_cmd", "v_cmd", "psi_cmd", "yaw_rate_cmd",
                                              "arm"],
               "properties": {"enc_left": {"type": "integer"}, "enc_right": {"type": "integer"},
                              "acc": {"type": "array", "items": maybe},
                              "gyro": {"type": "array", "items": maybe}}},
        "out": {"type": "object", "required": ["u_l", "u_r", "duty_l", "duty_r", "mode",
                                               "fault"]}}}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "https://balbot.invalid/schema/export.json",
        "title": "balbot export-gains --format json",
        "type": "object",
        "required": ["schema_version", "tool", "robot", "params_sha256", "design_sha256",
                     "abi_version", "implemented", "verdict", "units", "state_order",
                     "control_law", "Ts", "rate_hz",
                     "ts_us", "K", "Ki", "Nx", "Nu", "filter", "estimator", "encoder",
                     "kinematics", "wheel_radius", "wheel_distance", "v_max", "pwm_bits",
                     "pwm_max", "duty_per_volt", "yaw", "clipping_order", "duty_rounding",
                     "imu", "firmware"],
        "properties": {
            "schema_version": {"const": SCHEMA_VERSION},
            "tool": str_, "robot": str_, "params_sha256": str_, "design_sha256": str_,
            "abi_version": {"type": "integer"},
            "implemented": {"type": "object",
                            "required": ["stable", "spectral_radius", "forced", "latency_s"]},
            "verdict": {"type": "object", "required": ["level", "failed"],
                        "properties": {"level": {"enum": ["ready", "fragile", "unstable"]},
                                       "failed": {"type": "array", "items": {
                                           "type": "object",
                                           "required": ["name", "value", "limit", "unit"]}}}},
            "units": {"type": "object"},
            "state_order": {"type": "array", "items": str_},
            "control_law": str_, "control_law_firmware": str_, "integrator": str_,
            "Ts": fl, "rate_hz": {"type": ["integer", "null"]}, "ts_us": {"type": "integer"},
            "K": _nums(4), "Ki": {"type": ["number", "null"]}, "Nx": _nums(4), "Nu": fl,
            "filter": {"type": "object",
                       "required": ["order", "method", "fc", "den", "acc_num", "gyro_num",
                                    "incr_num"],
                       "properties": {"order": {"type": "integer"}, "den": _nums(),
                                      "acc_num": _nums(), "gyro_num": _nums(),
                                      "incr_num": _nums()}},
            "estimator": {"type": "object", "required": ["coefficient_order", "equations"],
                          "properties": {"equations": {"type": "array", "items": str_}}},
            "encoder": {"type": "object", "required": ["counts_per_rev",
                                                       "rad_per_count_wheel"]},
            "kinematics": {"type": "object"},
            "wheel_radius": fl, "wheel_distance": fl, "v_max": fl,
            "pwm_bits": {"type": "integer"}, "pwm_max": {"type": "integer"},
            "duty_per_volt": fl,
            "yaw": {"type": "object", "required": ["kp", "ki", "form"]},
            "clipping_order": {"type": "array", "items": str_},
            "duty_rounding": str_,
            "imu": {"type": "object", "required": ["axes", "body_from_sensor", "signs"]},
            "firmware": {"type": "object", "required": ["modes", "faults", "fall_limit",
                                                        "arm_samples", "hold_samples"]},
            "trim": {"type": "object", "required": ["theta", "specific_force"],
                     "properties": {"theta": fl}},
            "sensors": {"type": "object", "required": ["accelerometer", "gyroscope",
                                                       "estimator"],
                        "properties": {"accelerometer": {"type": "boolean"},
                                       "gyroscope": {"type": "boolean"},
                                       "estimator": str_}},
            "kalman": {"type": "object",
                       "required": ["states", "outputs", "whole", "Phi", "G0", "G1", "C", "D",
                                    "L", "f_trim"],
                       "properties": {"G0": _nums(4), "G1": _nums(4), "D": _nums(),
                                      "f_trim": _nums(2), "whole": {"type": "integer"}}},
            "test_vectors": {"type": "object", "required": ["theta0", "samples"],
                             "properties": {"theta0": fl,
                                            "samples": {"type": "array", "items": sample}}},
        },
    }
