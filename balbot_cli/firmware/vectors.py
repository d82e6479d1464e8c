"""Test vectors for the exported firmware: raw inputs -> expected outputs, from the Python
controller (the specification).

:func:`test_vectors` runs the Python :class:`~balbot_cli.firmware.controller.Controller` with the
export's :class:`~balbot_cli.firmware.controller.FirmwareConfig` in closed loop with the linear
ZOH model of the robot (held still by hand while not armed) and a scripted sequence that
covers arming, set-point and yaw commands, a measured bus voltage, saturation, every
sensor fault, a sensor timeout, re-arming and a fall.  Every input is rounded to float32
before the controller sees it, so a C port gets exactly the same numbers.  Nothing here
writes a file.

A robot with one sensor (``[imu]`` without an accelerometer or without a gyroscope) gets the
missing sensor's readings as NaN on every sample: a port that read them would reject every
sample (the vectors then fail), so they check that it does not; the script's faults of the
missing sensor are injected on the other one (an all-zero or out-of-range accelerometer
read of a gyro-only robot becomes a NaN or out-of-range gyro read, and so on).

A robot with ``[estimator] kind = "kalman"`` gets the same script: the controller runs its
steady-state Kalman filter (``ControllerConfig.kalman``, as the export's ``BALBOT_KALMAN``
C does), so the vectors check the filter's corrections, the skipped ones of the rejected
samples, its restart at arming and its predictions with the commands sent.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from typing import TYPE_CHECKING

import numpy as np

from ..estimate.filters import Measurements
from .controller import MODE_ARMED, Controller, ControllerConfig

if TYPE_CHECKING:
    from ..design.stages import DesignResult
    from ..estimate.stage import FilterResult
    from .bundle import ExportBundle

__all__ = ["INPUT_FIELDS", "OUTPUT_FIELDS", "VECTORS_FILE", "firmware_controller_config",
           "test_vectors", "vectors_json", "build_firmware", "json_number", "from_json_number"]

VECTORS_FILE = "test_vectors.json"
INPUT_FIELDS = ("enc_left", "enc_right", "acc", "gyro", "v_bus", "x_cmd", "v_cmd", "psi_cmd",
                "yaw_rate_cmd", "arm")
OUTPUT_FIELDS = ("u_l", "u_r", "duty_l", "duty_r", "e_gamma", "theta", "gamma_dot",
                 "theta_dot", "e_psi", "u_sum", "u_unsat", "u_delta", "x_I", "x_yaw", "v_lim",
                 "saturated", "mode", "fault")
_G = 9.81


def f32(x: float) -> float:
    """``x`` rounded to float32 (NaN and infinities pass)."""
    return struct.unpack("<f", struct.pack("<f", float(x)))[0]


def json_number(x: float) -> float | str:
    """A float for JSON: finite as is, else ``"nan"``, ``"inf"`` or ``"-inf"``."""
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return float(x) + 0.0


def from_json_number(x: float | str) -> float:
    return float(x)


def firmware_controller_config(design_result: DesignResult, filter_result: FilterResult,
                               bundle: ExportBundle) -> ControllerConfig:
    """The Python controller configuration that the exported C implements."""
    from .config import controller_config

    cfg = controller_config(design_result, filter_result, anti_windup=bundle.anti_windup)
    return dataclasses.replace(cfg, firmware=bundle.firmware)


def _script(k: int, v_nom: float = 11.1) -> dict:
    """Commands and injected faults at sample ``k`` (what each segment exercises);
    ``v_nom`` the nominal bus voltage (the second run's bus steps are relative to it)."""
    if k >= SECOND_RUN:
        return _script_second_run(k, v_nom)
    ev: dict = {"arm": 1 if (5 <= k < 220 or k >= 222) else 0,
                "x_cmd": 0.1 if k >= 70 else 0.0,
                "psi_cmd": 0.4 if k >= 90 else 0.0,
                "v_bus": 12.6 if 90 <= k < 140 else (9.9 if k >= 140 else 0.0),
                "v_cmd": 0.15 if 125 <= k < 150 else 0.0,
                "yaw_rate_cmd": 1.0 if 125 <= k < 150 else 0.0,
                "kick": 2.5 if k == 110 else 0.0}
    if k == 170:
        ev["v_bus"] = 3.0                          # implausible: nominal, FAULT_VBUS
    if k in (160, 161, 162) or 205 <= k < 213:
        ev["acc_zero"] = True                      # an all-zero I2C read
    if k == 165:
        ev["gyro_nan"] = True
    if k == 168:
        ev["acc_big"] = True                       # beyond full scale
    if 175 <= k < 188:
        ev["stuck"] = True                         # the IMU repeats sample 175
    if 195 <= k < 200:
        ev["enc_jump"] = -65536                    # a 16-bit counter wrapped (and back):
        #                                            FAULT_ENCODER, latched until arm off
    return ev


#: the second run: from this sample the robot is picked up and set upright, arm off
SECOND_RUN = 232
#: it arms again (held upright from 330, the estimate settled) at about this sample
REARMED = 495
#: samples in all
N_SAMPLES = 580


def _script_second_run(k: int, v_nom: float) -> dict:
    """From :data:`SECOND_RUN`: set upright (``reset``) with arm off; arm on while it lies
    on its side (236-299) and upside down (300-329): it must not arm; held upright it arms
    (about :data:`REARMED`); the bus steps from 1.38 to 0.62 times nominal (the Newton
    reciprocal's worst case inside the window, ratio 2.2; 0.62 -> 1.38 is in the first
    samples after the reset); a 3.9 g horizontal shock for 5 samples (no fall); commands
    beyond their limits (clamped to them); then it tips onto its side while armed (the f_z
    cut-off)."""
    a = REARMED
    ev: dict = {"arm": 0 if k < SECOND_RUN + 4 else 1, "x_cmd": 0.0, "psi_cmd": 0.0,
                "v_cmd": 0.0, "yaw_rate_cmd": 0.0, "kick": 0.0,
                "v_bus": (0.62 if SECOND_RUN + 2 <= k < SECOND_RUN + 40 else 1.38
                          if k < a + 10 else 0.62) * v_nom}
    if k == SECOND_RUN:
        ev["reset"] = True
    if 236 <= k < 300 or k >= a + 60:
        ev["side"] = True                          # gravity on body y
    elif 300 <= k < 330:
        ev["upside_down"] = True
    if a + 25 <= k < a + 30:
        ev["shock"] = 3.9                          # f_x = -3.9 g (inside the full scale)
    if a + 35 <= k < a + 45:
        ev["v_cmd"] = 50.0                         # beyond the speed limit: clamped
        ev["x_cmd"] = 1e3                          # beyond the position command limit
        ev["yaw_rate_cmd"] = 500.0                 # beyond the yaw-rate limit
        ev["psi_cmd"] = 100.0                      # beyond the heading limit
    elif k >= a + 45:
        ev["x_cmd"] = 0.05
        ev["yaw_rate_cmd"] = 0.5
    return ev


def test_vectors(design_result: DesignResult, filter_result: FilterResult,
                 bundle: ExportBundle, n: int = N_SAMPLES, seed: int = 16) -> dict:
    """The vectors as a JSON-ready dict: ``{"fields": ..., "samples": [...], ...}``."""
    cfg = firmware_controller_config(design_result, filter_result, bundle)
    d = design_result.design
    phi, gam = np.asarray(d.Phi), np.asarray(d.Gamma).ravel()
    est = cfg.estimator
    k_enc = cfg.counts_per_rad
    half_track = est.wheel_distance / (2.0 * est.wheel_radius)
    (ix, sx), (iy, sy), (iz, sz) = est.body_axes()
    rng = np.random.default_rng(seed)
    use_acc, use_gyro = est.has_accel, est.has_gyro
    theta0 = 0.02
    # x is the linear model's state (tilt from the trim); the sensors see the true tilt
    trim = float(cfg.theta_trim)
    x = np.array([0.0, theta0, 0.0, 0.0])
    psi = 0.0
    ctl = Controller(cfg)
    ctl.reset(theta0=f32(theta0 + trim))
    stuck_imu = None
    samples = []
    v_nom = cfg.nominal_v_bus
    for k in range(n):
        ev = _script(k, v_nom)
        if ev.get("reset"):
            x = np.array([x[0], theta0, 0.0, 0.0])
        x[3] += ev["kick"]
        gamma, theta, _, theta_dot = x
        theta = theta + trim
        enc_l = math.floor(k_enc * (gamma - half_track * psi - theta))
        enc_r = math.floor(k_enc * (gamma + half_track * psi - theta))
        f_b = (-_G * math.sin(theta) + 0.05 * rng.standard_normal(),
               0.02 * rng.standard_normal(), _G * math.cos(theta) + 0.05 * rng.standard_normal())
        w_b = (0.003 * rng.standard_normal(), theta_dot + 0.01 + 0.003 * rng.standard_normal(),
               0.003 * rng.standard_normal())
        acc, gyro = [0.0] * 3, [0.0] * 3
        for j, (i, s) in enumerate(((ix, sx), (iy, sy), (iz, sz))):
            acc[i] = f32(s * f_b[j])
            gyro[i] = f32(s * w_b[j])
        if ev.get("side") or ev.get("upside_down") or ev.get("shock"):
            n3 = 0.05 * rng.standard_normal(3)
            f_b = ((n3[0], _G + n3[1], 0.2 + n3[2]) if ev.get("side") else
                   (n3[0], n3[1], -_G + n3[2]) if ev.get("upside_down") else
                   (-ev["shock"] * _G, f_b[1], f_b[2]))
            for j, (i, s) in enumerate(((ix, sx), (iy, sy), (iz, sz))):
                acc[i] = f32(s * f_b[j])
        if not use_acc:  # a gyro-only robot: the accelerometer's faults hit the gyro
            ev["gyro_nan"] = ev.get("gyro_nan") or ev.pop("acc_zero", False)
            ev["gyro_big"] = ev.pop("acc_big", False)
        if not use_gyro:  # an accelerometer-only robot: the gyro's fault hits the acc
            ev["acc_zero"] = ev.get("acc_zero") or ev.pop("gyro_nan", False)
        if ev.get("acc_zero"):
            acc = [0.0, 0.0, 0.0]
        if ev.get("gyro_nan"):
            gyro[iy] = math.nan
        if ev.get("acc_big"):
            acc[iz] = f32(1000.0)
        if ev.get("gyro_big"):
            gyro[iy] = f32(1000.0)
        if ev.get("stuck"):
            if stuck_imu is None:
                stuck_imu = (list(acc), list(gyro))
            acc, gyro = list(stuck_imu[0]), list(stuck_imu[1])
        # a sensor the robot does not have: NaN, never read by the controller
        if not use_acc:
            acc = [math.nan] * 3
        if not use_gyro:
            gyro = [math.nan] * 3
        enc_l += ev.get("enc_jump", 0)
        inp = {"enc_left": int(enc_l), "enc_right": int(enc_r), "acc": acc, "gyro": gyro,
               "v_bus": f32(ev["v_bus"]), "x_cmd": f32(ev["x_cmd"]), "v_cmd": f32(ev["v_cmd"]),
               "psi_cmd": f32(ev["psi_cmd"]), "yaw_rate_cmd": f32(ev["yaw_rate_cmd"]),
               "arm": ev["arm"]}
        out = ctl.step(Measurements(enc_left=inp["enc_left"], enc_right=inp["enc_right"],
                                    acc=tuple(acc), gyro=tuple(gyro)),
                       x_ref=inp["x_cmd"], v_cmd=inp["v_cmd"], psi_cmd=inp["psi_cmd"],
                       yaw_rate_cmd=inp["yaw_rate_cmd"], v_bus=inp["v_bus"],
                       arm=bool(inp["arm"]))
        e = out.estimate
        expected = {"u_l": out.u_l, "u_r": out.u_r, "duty_l": out.duty_l,
                    "duty_r": out.duty_r, "e_gamma": out.e_gamma, "theta": e.theta,
                    "gamma_dot": e.gamma_dot, "theta_dot": e.theta_dot, "e_psi": out.e_psi,
                    "u_sum": out.u_sum, "u_unsat": out.u_unsat, "u_delta": out.u_delta,
                    "x_I": out.x_I, "x_yaw": out.x_yaw_counts, "v_lim": out.v_lim,
                    "saturated": int(out.saturated), "mode": out.mode, "fault": out.fault}
        samples.append({"k": k, "in": {key: (list(map(json_number, v)) if isinstance(v, list)
                                             else json_number(v) if isinstance(v, float) else v)
                                       for key, v in inp.items()},
                        "out": {key: (json_number(v) if isinstance(v, float) else v)
                                for key, v in expected.items()}})
        # the plant: ZOH model driven by the voltages the motors get
        fwc = cfg.firmware
        v_app = inp["v_bus"] if fwc.v_bus_min <= inp["v_bus"] <= fwc.v_bus_max \
            else cfg.nominal_v_bus  # the voltage a full duty applies
        u_app = 0.5 * (out.duty_l + out.duty_r) * v_app / cfg.max_code
        if out.mode == MODE_ARMED:
            x = phi @ x + gam * u_app
        elif abs(x[1]) < 0.5:
            x = np.array([x[0], theta0, 0.0, 0.0])  # held still by hand until armed
        else:
            x = phi @ x  # fallen: lies where it fell (the model is linear)
        psi += d.Ts * 2.0 * (out.u_r - out.u_l) * 0.5
    return {
        "description": "raw inputs -> expected outputs of one balbot_step per sample, from"
                       " the Python controller (the specification); theta0 for balbot_init",
        "theta0": f32(theta0 + trim),
        "input_fields": list(INPUT_FIELDS),
        "output_fields": list(OUTPUT_FIELDS),
        "tolerance": {"voltage_V": 1e-3 * bundle.v_max, "angle_rad": 1e-4,
                      "rate_rad_s": 1e-2, "counts": 1e-2, "duty": 1,
                      "note": "float32 vs float64; duties may differ by 1 where the voltage"
                              " is within the voltage tolerance of a rounding boundary; mode,"
                              " fault and saturated are exact away from limits"},
        "non_finite": "NaN and infinities are the strings \"nan\", \"inf\", \"-inf\"",
        "samples": samples,
    }


def vectors_json(vectors: dict) -> str:
    """Deterministic JSON text of :func:`test_vectors` (compact samples, one per line)."""
    import json

    head = {k: v for k, v in vectors.items() if k != "samples"}
    lines = [json.dumps(smp, separators=(",", ":"), allow_nan=False)
             for smp in vectors["samples"]]
    text = json.dumps(head, indent=2, allow_nan=False)
    return text[:-2] + ',\n  "samples": [\n    ' + ",\n    ".join(lines) + "\n  ]\n}\n"


def build_firmware(params_file, design_opts, design_file=None, filter_opts=None, *,
                   force: bool = False, latency: float | None = None):
    """Design (or load) and export: ``(bundle, vectors)``; see :func:`test_vectors`."""
    from ..design.designfile import resolve_controller
    from .bundle import export_bundle

    design, filt = resolve_controller(params_file, design_opts, design_file, filter_opts)
    bundle = export_bundle(design, filt, force=force, latency=latency)
    return bundle, test_vectors(design, filt, bundle)
