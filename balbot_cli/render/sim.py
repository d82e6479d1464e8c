"""Text, CSV and JSON-ready dicts of a simulation and of a Monte Carlo of simulations
(:mod:`balbot_cli.sim.simulate`).
"""

from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np

from ..firmware.controller import (
    FirmwareConfig,
)
from ..sim.montecarlo import MonteCarloSummary
from ..sim.simulate import (
    CSV_COLUMNS,
    LinearSimResult,
    SimOptions,
    SimResult,
    _fmt,
    _json_num,
    _series,
    yaw_metrics,
)
from .text import table


def sim_to_dict(result: SimResult | LinearSimResult) -> dict:
    """JSON-ready summary (SI units; non-finite numbers become ``null``).

    Keys: ``stable``, ``verdict`` (:func:`run_verdict`), ``fell``, ``max_abs_theta`` [rad],
    ``final_theta`` [rad] (then ``theta_trim`` [rad] of a robot with a trim, and
    ``estimator``: ``"kalman"`` when the Kalman filter ran), ``final_position`` [m],
    ``peak_voltage`` [V], ``saturated_fraction``, ``settling_time`` [s or null], ``step``
    (position-step metrics, :class:`StepMetrics`, or null without a set-point step),
    ``yaw`` (nonlinear runs: :class:`YawMetrics`, ``final_heading``, ``heading_error``,
    ``max_abs_heading_error`` [rad], ``settling_time`` [s or null], ``final_x``,
    ``final_y`` [m], ``peak_u_delta`` [V], and ``yaw_setpoint`` [rad]), then
    ``fell_at``, ``t_end``, ``samples``, ``Ts``, ``seed``, then (nonlinear runs)
    ``latency_s`` (the latency used [s]), ``ramps`` (the set-points were ramped) and
    ``firmware`` (:func:`_firmware_dict`: the exported firmware's ramps, or ``null`` for the
    plain law), and ``options``.
    """
    s = result.summary
    o = result.options
    st = s.step
    return {
        "stable": s.stable,
        "verdict": s.verdict,
        "fell": s.fell,
        "max_abs_theta": _json_num(s.max_abs_theta),
        "final_theta": _json_num(s.final_theta),
        **({"theta_trim": trim} if (trim := getattr(result, "theta_trim", 0.0)) else {}),
        **({"estimator": "kalman"} if getattr(result, "estimator", "") == "kalman" else {}),
        "final_position": _json_num(s.final_position),
        "peak_voltage": _json_num(s.peak_voltage),
        "saturated_fraction": _json_num(s.saturated_fraction),
        "settling_time": _json_num(s.settling_time),
        "step": None if st is None else {
            "rise_time": _json_num(st.rise_time), "overshoot": _json_num(st.overshoot),
            "undershoot": _json_num(st.undershoot),
            "settling_time": _json_num(st.settling_time),
            "steady_state_error": _json_num(st.steady_state_error)},
        **({"yaw": _yaw_dict(result)} if isinstance(result, SimResult) else {}),
        "fell_at": _json_num(s.fell_at),
        "t_end": _json_num(s.t_end),
        "samples": s.samples,
        "Ts": result.Ts,
        "seed": o.seed,
        **({"latency_s": result.latency, "ramps": result.ramps,
            "firmware": _firmware_dict(result.firmware)}
           if isinstance(result, SimResult) else {}),
        "options": {k: (v if isinstance(v, (bool, str, int)) else _json_num(v))
                    for k, v in asdict(o).items()},
    }


def sim_to_csv(result: SimResult) -> str:
    """The time series as CSV: header :data:`CSV_COLUMNS`, one row per sample, SI units.

    Floats in ``repr`` precision (round-trip exact), duty codes as integers, ``\\n``
    line endings.
    """
    lines = [",".join(CSV_COLUMNS)]
    cols = np.column_stack([result.t, result.x, result.x_hat, result.u_cmd,
                            result.u_applied]).tolist()
    n = result.t.size
    yaw = np.column_stack([_series(result.psi, n), _series(result.psi_dot, n),
                           _series(result.psi_hat, n), _series(result.u_delta_applied, n),
                           np.zeros((n, 2)) if result.position is None
                           else result.position]).tolist()
    for row, dl, dr, yw in zip(cols, result.duty_l.tolist(), result.duty_r.tolist(), yaw,
                               strict=True):
        lines.append(",".join([*(_csv_num(v) for v in row), str(int(dl)), str(int(dr)),
                               *(_csv_num(v) for v in yw)]))
    return "\n".join(lines) + "\n"


def _ramps_text(result: SimResult) -> str:
    fw = result.firmware
    if fw is None:
        return "set-points: raw steps (plain law: no firmware ramps, arming or checks)"
    if not result.ramps:
        return "set-points: raw steps (the exported firmware without ramps), armed at t = 0"
    return (f"set-points: ramped as the exported firmware does (position"
            f" {_fmt(fw.ramp_speed)} m/s, heading {_fmt(fw.yaw_ramp_rate)} rad/s), armed"
            " at t = 0")


def render_sim(result: SimResult) -> str:
    """Readable summary: the scenario, then one table of results."""
    o, s = result.options, result.summary
    sensors = "ideal (no noise, no quantization)" if o.ideal_sensors else f"noisy, seed {o.seed}"
    scen = [
        f"initial tilt {_fmt(o.theta0, 180 / math.pi)} deg, set-point {_fmt(o.setpoint)} m,"
        f" disturbance {_fmt(o.disturbance)} V from {_fmt(o.disturbance_at)} s,"
        f" t_end {_fmt(o.t_end)} s, Ts {_fmt(result.Ts)} s",
        *([f"yaw: heading set-point {_fmt(o.yaw_setpoint, 180 / math.pi)} deg, initial heading"
           f" {_fmt(o.psi0, 180 / math.pi)} deg, differential disturbance"
           f" {_fmt(o.yaw_disturbance)} V from {_fmt(o.disturbance_at)} s (decoupled linear"
           " yaw model)"] if o.yaw_active else []),
        f"sensors {sensors}; gyro bias {_fmt(o.gyro_bias)} rad/s, drift"
        f" {_fmt(o.gyro_drift)} rad/s^2; PWM {'quantized' if o.quantize_pwm else 'ideal'};"
        f" {o.plant_model} plant, RK4 {o.substeps} steps/Ts",
        f"latency {_fmt(result.latency, 1e3)} ms ({_latency_source(o)}); {_ramps_text(result)}",
        *(["estimator: the steady-state Kalman filter ([estimator] kind = \"kalman\", its"
           " noise keys; README, \"The Kalman filter\")"]
          if getattr(result, "estimator", "complementary") == "kalman" else []),
    ]
    settle = ("not settled within " + _fmt(s.t_end) + " s" if s.settling_time is None
              else _fmt(s.settling_time))
    rows = [
        ["verdict", s.verdict + ("" if s.stable else "  (NOT STABLE)"), ""],
        ["fell (|theta| > 45 deg or diverged)",
         "no" if not s.fell else f"YES, at t = {_fmt(s.fell_at)} s", ""],
        ["max |theta|", _fmt(s.max_abs_theta, 180 / math.pi), "deg"],
        ["final theta", _fmt(s.final_theta, 180 / math.pi), "deg"],
        *([["trim tilt (theta counts from it)", _fmt(result.theta_trim, 180 / math.pi), "deg"]]
          if getattr(result, "theta_trim", 0.0) else []),
        ["final position r*gamma", _fmt(s.final_position, 1e3), "mm"],
        ["position error", _fmt(s.final_position - o.setpoint, 1e3), "mm"],
        ["peak voltage", f"{_fmt(s.peak_voltage)} of {_fmt(result.v_bus)}", "V"],
        ["saturated", _fmt(s.saturated_fraction, 100.0, ".3g"), "% of samples"],
        ["settling time", settle, "s" if s.settling_time is not None else ""],
        ["simulated", f"{_fmt(s.t_end)} ({s.samples} samples)", "s"],
    ]
    st = s.step
    if st is not None:
        rows += [
            ["step: rise time 10-90 %", "-" if st.rise_time is None else _fmt(st.rise_time),
             "s"],
            ["step: overshoot", _fmt(st.overshoot, 1.0, ".3g"), "%"],
            ["step: undershoot (wrong-way start)", _fmt(st.undershoot, 1.0, ".3g"), "%"],
            ["step: settling time (2 %)", "not within " + _fmt(s.t_end) + " s"
             if st.settling_time is None else _fmt(st.settling_time), "s"
             if st.settling_time is not None else ""],
            ["step: steady-state error", _fmt(st.steady_state_error, 1e3), "mm"],
        ]
    if o.yaw_active:
        y = yaw_metrics(result)
        deg = 180 / math.pi
        rows += [
            ["yaw: final heading", _fmt(y.final_heading, deg), "deg"],
            ["yaw: heading error", _fmt(y.heading_error, deg), "deg"],
            ["yaw: settling time (max(0.5 deg, 2 %))", "not within " + _fmt(s.t_end) + " s"
             if y.settling_time is None else _fmt(y.settling_time), "s"
             if y.settling_time is not None else ""],
            ["yaw: peak differential voltage", _fmt(y.peak_u_delta), "V"],
            ["top view: final x, y", f"{_fmt(y.final_x, 1e3)}, {_fmt(y.final_y, 1e3)}", "mm"],
        ]
    note = ("settling time: from when on |theta| <= 0.5 deg and |position - set-point| <="
            " max(5 mm, 2 % of the step) hold to the end of the run; verdict rules: README,"
            " \"Simulation verdicts\"")
    return "\n".join([*scen, "", table(["result", "value", "unit"], rows, align="lrl"), "",
                      note]) + "\n"


def monte_carlo_to_dict(mc: MonteCarloSummary) -> dict:
    """JSON-ready Monte Carlo statistics plus every run's summary (SI units)."""
    return {
        "runs": mc.runs, "seed_first": mc.seeds[0], "seed_last": mc.seeds[-1], "fell": mc.fell,
        "max_abs_theta": _json_num(mc.max_abs_theta),
        "final_position_mean": _json_num(mc.final_position_mean),
        "final_position_std": _json_num(mc.final_position_std),
        "peak_voltage": _json_num(mc.peak_voltage),
        "saturated_fraction": _json_num(mc.saturated_fraction),
        "settling_time_median": _json_num(mc.settling_time_median),
        "settling_time_max": _json_num(mc.settling_time_max),
        "unsettled": mc.unsettled,
        "latency_s": mc.latency,
        "ramps": mc.ramps,
        "per_run": [dict(zip(_MC_COLUMNS, (seed, s.fell, *(_json_num(getattr(s, c))
                                                           for c in _MC_COLUMNS[2:])),
                             strict=True))
                    for seed, s in zip(mc.seeds, mc.per_run, strict=True)],
    }


def monte_carlo_to_csv(mc: MonteCarloSummary) -> str:
    """One line per run: seed, fell and the summary numbers (SI units)."""
    lines = [",".join(_MC_COLUMNS)]
    for seed, s in zip(mc.seeds, mc.per_run, strict=True):
        cells = [str(seed), "1" if s.fell else "0"]
        cells += ["" if getattr(s, c) is None else _csv_num(getattr(s, c))
                  for c in _MC_COLUMNS[2:]]
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


def render_monte_carlo(mc: MonteCarloSummary) -> str:
    """Readable statistics of a Monte Carlo batch."""
    def n(v, fmt=".4g", scale=1.0):
        return "n/a" if v is None else format(v * scale, fmt)

    rows = [
        ("runs (seeds)", f"{mc.runs} ({mc.seeds[0]}..{mc.seeds[-1]})", ""),
        ("fell", f"{mc.fell} of {mc.runs}", ""),
        ("worst max |theta|", n(mc.max_abs_theta, scale=180 / math.pi), "deg"),
        ("final position mean (runs up)", n(mc.final_position_mean, scale=1e3), "mm"),
        ("final position std (runs up)", n(mc.final_position_std, scale=1e3), "mm"),
        ("worst peak voltage", n(mc.peak_voltage), "V"),
        ("saturated (mean)", n(mc.saturated_fraction, scale=100), "% of samples"),
        ("settling time median", n(mc.settling_time_median), "s"),
        ("settling time max", n(mc.settling_time_max), "s"),
        ("not settled", str(mc.unsettled), "runs"),
        ("latency", n(mc.latency, scale=1e3), "ms"),
        ("set-point ramps", "yes (the exported firmware)" if mc.ramps else "no (raw steps)", ""),
    ]
    return table(("Monte Carlo", "value", "unit"), rows, align="lrl") + "\n"


def _firmware_dict(fw: FirmwareConfig | None) -> dict | None:
    """The firmware configuration a run used (``None``: the plain law): its set-point ramps
    [m/s, m/s², rad/s, rad/s²] (``null`` for none) and that it started armed."""
    if fw is None:
        return None
    return {"ramp_speed": _json_num(fw.ramp_speed), "ramp_accel": _json_num(fw.ramp_accel),
            "yaw_ramp_rate": _json_num(fw.yaw_ramp_rate),
            "yaw_ramp_accel": _json_num(fw.yaw_ramp_accel), "armed_at_start": True}


def _yaw_dict(result: SimResult) -> dict:
    y = yaw_metrics(result)
    return {"yaw_setpoint": _json_num(result.psi_ref),
            **{k: _json_num(v) for k, v in asdict(y).items()}}


def _csv_num(v) -> str:
    return repr(float(v) + 0.0)


def _latency_source(o: SimOptions) -> str:
    if o.delay:
        return "one sample period, --delay"
    return "given" if o.latency is not None else "the robot's [timing]"


_MC_COLUMNS = ("seed", "fell", "max_abs_theta", "final_theta", "final_position",
               "peak_voltage", "saturated_fraction", "settling_time")
