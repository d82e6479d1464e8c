"""JSON export: the content and metadata of the C gains header, machine-readable.

:func:`generate_json` returns a string (full double precision, deterministic:
``json.dumps(indent=2)`` plus a newline, keys in the documented order); nothing
here writes a file.
"""

from __future__ import annotations

import json

from .errors import ExportError
from .export_data import ExportBundle

__all__ = ["CONTROL_LAW", "INTEGRATOR", "generate_json", "export_dict"]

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


def export_dict(bundle: ExportBundle) -> dict:
    """The export as a JSON-ready dict (SI units; ``Ki`` is ``null`` without integral)."""
    b = bundle
    return {
        "tool": f"balbot {b.tool_version}",
        "robot": b.robot_name,
        "parts": list(b.part_names),
        "params_sha256": b.params_sha256,
        "implemented": {"stable": b.implemented_stable,
                        "spectral_radius": b.spectral_radius,
                        "forced": b.forced},
        "state_order": list(_STATES),
        "state_units": list(_STATE_UNITS),
        "input": {"name": "u_a", "unit": "V",
                  "description": "common-mode motor armature voltage"},
        "control_law": CONTROL_LAW,
        "integrator": INTEGRATOR,
        "anti_windup": _anti_windup(b),
        "discretization": f"exact zero-order hold at Ts = {b.Ts!r} s",
        "Ts": b.Ts,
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
        "velocity_window": b.velocity_window,
        "encoder": {"counts_per_rev": b.counts_per_rev,
                    "rad_per_count_wheel": b.rad_per_count_wheel},
        "gear_ratio": b.gear_ratio,
        "wheel_radius": b.wheel_radius,
        "wheel_distance": b.wheel_distance,
        "v_max": b.v_max,
        "pwm_bits": b.pwm_bits,
        "pwm_max": b.pwm_max,
        "duty_per_volt": b.duty_per_volt,
        "yaw": {"kp": b.yaw_kp, "ki": b.yaw_ki},
        "imu": {
            "axes": list(b.imu_axes),
            "accelerometer": "specific force in the sensor's axes (upright at rest: +g up)",
            "tilt": "theta_acc = atan2(-f_x, f_z), f in body axes",
            "body_from_sensor": [{"axis": i, "sign": s} for i, s in b.imu_body_axes],
        },
    }


def generate_json(bundle: ExportBundle) -> str:
    """The export as deterministic JSON text (``indent=2``, trailing newline).

    Raises
    ------
    ExportError
        A number is not finite (JSON has no NaN or infinity).
    """
    if not isinstance(bundle, ExportBundle):
        raise ExportError(f"bundle: expected an ExportBundle, got {type(bundle).__name__}")
    try:
        return json.dumps(export_dict(bundle), indent=2, allow_nan=False) + "\n"
    except ValueError as exc:
        raise ExportError(f"cannot export a non-finite number as JSON ({exc})") from None
