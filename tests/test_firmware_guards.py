"""The controller's guards on its inputs and commands, each in the Python specification and the
exported C (host build): an encoder jump latches a fault (motors off until re-armed), the
velocity window restarts after held samples, the bus-voltage window's edges (compared in
float32), the speed and yaw-rate limits (clamped; non-finite rates stop), and arming only on a
settled upright estimate: the second firmware review's findings H1, M1-M3, L2 and H4.

Oracles: the true wheel rate of a robot driven at a constant encoder rate, the rules the
controller banner states.
"""

from __future__ import annotations

import struct

import pytest
from fwtests import BALBOA, G, f32, fw, upright

from balbot_cli.estimate.filters import Measurements
from balbot_cli.firmware.controller import (
    FAULT_ENCODER,
    FAULT_SENSOR,
    MODE_ARMED,
    MODE_DISARMED,
    Controller,
)


class _Py:
    """The Python controller behind the C driver's call signature."""

    def __init__(self, cfg):
        self.c = Controller(cfg)
        self.c.reset(0.0)

    def step(self, el, er, acc, gyro, v_bus=0.0, x_cmd=0.0, v_cmd=0.0, psi_cmd=0.0,
             yaw_rate_cmd=0.0, arm=1) -> dict:
        o = self.c.step(Measurements(enc_left=el, enc_right=er, acc=tuple(map(f32, acc)),
                                     gyro=tuple(map(f32, gyro))),
                        x_ref=f32(x_cmd), v_cmd=f32(v_cmd), psi_cmd=f32(psi_cmd),
                        yaw_rate_cmd=f32(yaw_rate_cmd), v_bus=f32(v_bus), arm=bool(arm))
        e = o.estimate
        return {"mode": o.mode, "fault": o.fault, "duty_l": o.duty_l, "duty_r": o.duty_r,
                "u_l": o.u_l, "gamma_dot": e.gamma_dot, "theta_dot": e.theta_dot,
                "theta": e.theta, "v_lim": o.v_lim}

    def close(self) -> None:
        pass


def _impl(impl, lab_fw, host_exe):
    return _Py(lab_fw[0]) if impl == "python" else fw.Driver(host_exe, 0.0)


def _arm(d, n: int = 80, el: int = 0) -> None:
    for k in range(n):
        o = d.step(el, el, *upright(k))
    assert o["mode"] == MODE_ARMED


# ------------------------------------------------------------------- H1: encoder jumps
@pytest.mark.parametrize("impl", ["python", "c"])
def test_a_16_bit_encoder_wrap_latches_a_fault_motors_off_until_rearmed(impl, lab_fw,
                                                                         host_exe):
    """The reviewer's case: the counts wrap by 65,536 (a 16-bit counter read as int32) while
    armed.  The sample is rejected and FAULT_ENCODER latches: duties 0 from that sample on,
    also on the next samples (where the jump used to reach the position error and drive
    the motor), until arm goes off; then it re-arms from the new counts."""
    d = _impl(impl, lab_fw, host_exe)
    _arm(d, el=32000)
    for k in range(40):
        el = 32000 + k - 65536  # wrapped
        o = d.step(el, 32000 + k, *upright(k))
        assert o["fault"] & FAULT_ENCODER and o["mode"] == MODE_DISARMED, k
        assert o["duty_l"] == o["duty_r"] == 0 and o["u_l"] == 0.0, k
        if k == 0:
            assert o["fault"] & FAULT_SENSOR
    o = d.step(el, 32040, *upright(0), arm=0)
    assert o["fault"] & FAULT_ENCODER == 0 and o["mode"] == MODE_DISARMED
    for k in range(80):
        o = d.step(el, 32040, *upright(k))
    assert o["mode"] == MODE_ARMED and o["fault"] == 0
    d.close()


# ------------------------------------------------------ M1: velocity after held samples
@pytest.mark.parametrize("impl", ["python", "c"])
@pytest.mark.parametrize("m", [1, 3, 5])
def test_velocity_is_not_overestimated_after_held_samples(impl, m, lab_fw, host_exe):
    """The wheels turn at a constant c counts per sample (both encoders, robot upright); m
    samples are rejected (an all-zero accelerometer, m <= hold_samples) while the counts go
    on.  The true gamma_dot is c / (2 cpr ... ): here the oracle is the estimate before the
    fault (the window holds N_w equal steps, the real derivative is exact for a ramp).
    On recovery the estimate never exceeds it (it was (N_w + m) / N_w times it: 6.6 V ->
    11.1 V in the reviewer's run), and it is back to it after N_w samples."""
    cfg = lab_fw[0]
    nw = int(cfg.estimator.velocity_window)
    c = 7
    d = _impl(impl, lab_fw, host_exe)
    el = 0
    for k in range(40):
        el += c
        o = d.step(el, el, *upright(k), arm=0)
    true = o["gamma_dot"]
    assert true > 0.0
    for _ in range(m):
        el += c
        o = d.step(el, el, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], arm=0)
        assert o["fault"] & FAULT_SENSOR
    seen = []
    for k in range(nw + 2):
        el += c
        o = d.step(el, el, *upright(k), arm=0)
        seen.append(o["gamma_dot"])
    assert max(seen) <= true * (1 + 1e-5), (max(seen), true)
    assert abs(seen[-1] - true) <= 1e-5 * true
    d.close()


# ------------------------------------------------ M3, L2: the bus-voltage window's edges
def _f32_next(x: float, up: bool) -> float:
    b = struct.unpack("<I", struct.pack("<f", f32(x)))[0]
    return struct.unpack("<f", struct.pack("<I", b + (1 if up else -1)))[0]


def _tilted(k: int, th: float = 0.05):
    import math
    return [-G * math.sin(th), 0.01 if k & 1 else -0.01, G * math.cos(th)], [0.0, 0.0, 0.0]


@pytest.mark.parametrize("impl", ["python", "c"])
@pytest.mark.parametrize("where", ["below", "above"])
def test_bus_voltage_just_outside_the_window_keeps_the_loop_gain(impl, where, lab_fw,
                                                                  host_exe):
    """A true bus 0.01 V below v_bus_min (above v_bus_max) is clamped into the window: the
    voltage the motor gets, duty v_true / PWM_MAX, is the commanded u to the clamp's
    ratio (0.9985 / 1.0006) and 1 code, where the fallback to the nominal gave 0.60 / 1.40
    (V_MAX exceeded by 40 %)."""
    cfg = lab_fw[0]
    fwc = cfg.firmware
    v_true = fwc.v_bus_min - 0.01 if where == "below" else fwc.v_bus_max + 0.01
    v_seen = fwc.v_bus_min if where == "below" else fwc.v_bus_max
    d = _impl(impl, lab_fw, host_exe)
    outs = [d.step(0, 0, *_tilted(k), v_bus=v_true) for k in range(120)]
    assert outs[-1]["mode"] == MODE_ARMED
    for o in outs[60:]:  # the reciprocal converged (Newton, 20 samples)
        assert o["fault"] & 8
        assert o["v_lim"] == pytest.approx(min(v_seen, cfg.v_max), rel=1e-6)
        applied = o["duty_l"] * v_true / cfg.max_code
        assert abs(o["u_l"]) > 1.0
        assert abs(applied - o["u_l"] * v_true / v_seen) <= v_true / cfg.max_code * 0.51 \
            + 1e-4 * abs(o["u_l"]), (applied, o["u_l"])
    d.close()


@pytest.mark.parametrize("impl", ["python", "c"])
@pytest.mark.parametrize("bound", ["min", "max"])
def test_window_bounds_compare_in_float32(impl, bound, lab_fw, host_exe):
    """The reviewer's case: f32(6.66) (the lab's lower bound, 0.6 * 11.1 in float64 is
    6.659999999999999) is inside the window for the C and the Python alike; one float32
    step outside is outside (FAULT_VBUS) for both."""
    fwc = lab_fw[0].firmware
    b = fwc.v_bus_min if bound == "min" else fwc.v_bus_max
    d = _impl(impl, lab_fw, host_exe)
    o = d.step(0, 0, *upright(0), v_bus=f32(b))
    assert o["fault"] & 8 == 0 and o["v_lim"] == pytest.approx(min(b, lab_fw[0].v_max))
    o = d.step(0, 0, *upright(1), v_bus=_f32_next(b, up=(bound == "max")))
    assert o["fault"] & 8
    for bad in (float("nan"), float("inf"), -3.0):
        o = d.step(0, 0, *upright(2), v_bus=bad)
        assert o["fault"] & 8 and o["v_lim"] == pytest.approx(lab_fw[0].v_max, rel=1e-6)
    d.close()


# ------------------------------------------------------------- H4: speed and yaw-rate limits
def _steady_voltage_numeric(plant, speed: float) -> float:
    """The oracle: the voltage that holds ``speed`` in the nonlinear model, a root of
    plant.state_derivative (gamma_ddot = theta_ddot = 0 at theta_dot = 0) by scipy."""
    import numpy as np
    from scipy.optimize import fsolve

    from balbot_cli.robot.plant import state_derivative

    omega = speed / plant.r

    def f(z):
        th, u = z
        d = state_derivative(plant, np.array([0.0, th, omega, 0.0]), u)
        return [d[2], d[3]]

    th, u = fsolve(f, [0.0, 1.0], xtol=1e-13)
    assert max(abs(v) for v in f([th, u])) < 1e-9
    return float(u)


@pytest.fixture(scope="module", params=["lab", "balboa"])
def robot(request, lab):
    from balbot_cli.design.designfile import resolve_controller
    from balbot_cli.firmware.bundle import export_bundle
    from balbot_cli.firmware.vectors import firmware_controller_config
    from balbot_cli.robot import params as P
    from balbot_cli.sim.simulate import _controller

    pf = lab if request.param == "lab" else P.load_params(BALBOA)
    design, filt = resolve_controller(pf)
    bundle = export_bundle(design, filt)
    cfg = firmware_controller_config(design, filt, bundle)
    _, plant = _controller(pf, None, None)
    return request.param, pf, cfg, bundle, plant


def test_speed_limits_against_the_steady_state_voltage(robot):
    """|v_cmd| <= the speed whose steady voltage (back EMF, gearbox and rolling friction)
    is half the voltage limit; |yaw_rate_cmd| <= 2 v / w (each wheel at that speed, the
    same voltage).  On the lab robot the friction halves the old no-load figure (1.23 m/s,
    where it fell at 0.4)."""
    name, _, cfg, bundle, plant = robot
    fwc = bundle.firmware
    u1 = _steady_voltage_numeric(plant, 1.0)
    v_top = 0.5 * cfg.v_max / u1
    assert fwc.v_cmd_max == pytest.approx(v_top, rel=1e-6)
    assert fwc.w_cmd_max == pytest.approx(2 * v_top / plant.w, rel=1e-6)
    assert _steady_voltage_numeric(plant, fwc.v_cmd_max) == pytest.approx(0.5 * cfg.v_max,
                                                                           rel=1e-6)
    if name == "lab":
        assert 0.2 < fwc.v_cmd_max < 0.4


def _closed_loop(cfg, plant, pf, v_cmd, n: int = 1500):
    """The Python controller (the C equals it on the vectors) in closed loop with the
    NONLINEAR plant (RK4, 8 substeps), the simulator's sensor model; held still until armed,
    then v_cmd (a function of the armed sample)."""
    import numpy as np

    from balbot_cli.robot.plant import state_derivative
    from balbot_cli.sim.simulate import measure, rk4, sensor_model

    sm = sensor_model(pf.robot, plant)
    ts = cfg.Ts
    ctl = Controller(cfg)
    ctl.reset(0.0)
    x = np.array([0.0, 0.01, 0.0, 0.0])
    u, armed_at, rec = 0.0, None, []
    rng = np.random.default_rng(5)
    for k in range(n):
        xd = state_derivative(plant, x, u)
        m = measure(sm, x, float(xd[2]), float(xd[3]), k * ts, rng.standard_normal(6))
        j = 0 if armed_at is None else k - armed_at
        o = ctl.step(Measurements(enc_left=int(m.enc_left), enc_right=int(m.enc_right),
                                  acc=tuple(map(f32, m.acc)), gyro=tuple(map(f32, m.gyro))),
                     v_cmd=f32(v_cmd(j)))
        u = 0.5 * (o.duty_l + o.duty_r) * cfg.nominal_v_bus / cfg.max_code
        if armed_at is None and o.mode == MODE_ARMED:
            armed_at = k
        if armed_at is not None:
            rec.append((o.mode, o.u_sum, o.saturated, x[2] * plant.r))
            x = rk4(plant, x, u, ts / 8, 8)
        else:
            x = np.array([x[0], 0.01, 0.0, 0.0])
    return rec


def test_closed_loop_at_the_speed_limit_stays_up(robot):
    """A speed command at the limit (and one 10 x beyond it: clamped) in the nominal
    nonlinear model: armed to the end, never saturated, at the commanded speed (2 %) at
    the end; the voltage peaks below 85 % of the limit."""
    _, pf, cfg, bundle, plant = robot
    v = bundle.firmware.v_cmd_max
    for cmd in (v, 10.0 * v):
        rec = _closed_loop(cfg, plant, pf, lambda j, c=cmd: c if j >= 50 else 0.0)
        assert all(r[0] == MODE_ARMED for r in rec)
        assert not any(r[2] for r in rec)
        assert max(abs(r[1]) for r in rec) < 0.85 * cfg.v_max
        assert rec[-1][3] == pytest.approx(v, rel=0.02)


@pytest.mark.parametrize("impl", ["python", "c"])
def test_over_limit_commands_are_clamped_and_non_finite_rates_stop(impl, lab_fw, host_exe):
    """A finite command beyond its limit acts as the limit (the same outputs sample by
    sample as the limit itself); a NaN or infinite speed / yaw-rate command acts as 0 (the
    same outputs as 0); a NaN position / heading command is ignored (the previous one
    stays)."""
    fwc = lab_fw[1].firmware
    vm, wm = f32(fwc.v_cmd_max), f32(fwc.w_cmd_max)

    def run(cmds):
        d = _impl(impl, lab_fw, host_exe)
        _arm(d)
        outs = []
        for k, (v, x, w, p) in enumerate(cmds):
            o = d.step(0, 0, *upright(k), x_cmd=x, v_cmd=v, psi_cmd=p, yaw_rate_cmd=w)
            outs.append((o["u_l"], o["duty_l"], o["duty_r"], o["mode"]))
        d.close()
        return outs

    n = 60
    assert run([(5 * vm, 25.0, -7 * wm, 20.0)] * n) == run([(vm, 20.0, -wm, 4 * 3.14159274)] * n)
    for bad in (float("nan"), float("inf"), -float("inf")):
        a = run([(0.1, 0.05, 0.5, 0.2)] * 20 + [(bad, bad, bad, bad)] * 40)
        b = run([(0.1, 0.05, 0.5, 0.2)] * 20 + [(0.0, 0.05, 0.0, 0.2)] * 40)
        assert a == b
        assert a != run([(0.1, 0.05, 0.5, 0.2)] * 60)  # the stop is visible


# -------------------------------------------------- M2: arming only on a settled estimate
def _held(k: int, th: float):
    import math
    return [-G * math.sin(th), 0.01 if k & 1 else -0.01, G * math.cos(th)], [0.0, 0.0, 0.0]


@pytest.mark.parametrize("impl", ["python", "c"])
@pytest.mark.parametrize("deg", [6.0, 8.0, 12.0, 18.0, 25.0])
def test_held_still_tilted_never_arms(impl, deg, lab_fw, host_exe):
    """The reviewer's case: held still at 6-25 deg from power-on (balbot_init at 0) with arm
    on, the lab preset's order-1 filter (0.2 Hz) used to pass through |theta_hat| < 0.1 rad
    while converging and arm (12 deg: at sample 49 with theta_hat 0.097, a 6.6 V kick).
    The oracle is the tilt itself: above arm_tilt = 0.1 rad (5.73 deg), never armed in 1000
    samples (10 s)."""
    import math
    fwc = lab_fw[0].firmware
    assert math.radians(deg) > fwc.arm_tilt
    d = _impl(impl, lab_fw, host_exe)
    for k in range(1000):
        o = d.step(0, 0, *_held(k, math.radians(deg)))
        assert o["mode"] != MODE_ARMED, k
    d.close()


@pytest.mark.parametrize("impl", ["python", "c"])
@pytest.mark.parametrize("deg", [0.0, 2.0, -3.0])
def test_upright_arms_in_the_documented_number_of_samples(impl, deg, lab_fw, host_exe):
    """Held still within arm_tilt it arms after exactly arm_samples (0.5 s: 50) samples,
    and the estimate then reads the tilt (fast-tilt bound theta^5 / 30 plus the filter's
    gyro increment: 1e-3 rad)."""
    import math
    fwc = lab_fw[0].firmware
    d = _impl(impl, lab_fw, host_exe)
    modes = [d.step(0, 0, *_held(k, math.radians(deg))) for k in range(fwc.arm_samples + 5)]
    first = next(k for k, o in enumerate(modes) if o["mode"] == MODE_ARMED)
    assert first == fwc.arm_samples - 1  # the arm-on sample counts as the first
    assert abs(modes[first]["theta"] - math.radians(deg)) < 1e-3
    d.close()
