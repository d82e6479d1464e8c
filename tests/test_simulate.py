"""Tests of balbot_cli.sim.simulate against independent oracles.

* the integrator: bitwise against RK4 on :func:`balbot_cli.robot.plant.state_derivative`;
  step halving; energy conservation of the frictionless, open-circuit plant;
* small-angle runs: a linear discrete closed loop built here from the design's
  (Phi, Gamma, K, Ki, Nx, Nu), the linearized accelerometer and a state-space
  realization (``scipy.signal.tf2ss``) of the tilt filter -- the estimator in matrix
  form, written independently of :class:`~balbot_cli.estimate.filters.Estimator`;
  and the same pipeline with the plant replaced by ``A x + B u``;
* physics: recovery, set-point tracking, disturbance rejection, and the static
  offset without integral action from the linear equilibrium;
* sensors: the data sheet's noise figures and quantization steps, the encoder formula;
* determinism, batch = single runs, output formats, option validation.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.errors import InputError, OptionError
from balbot_cli.render.sim import sim_to_csv, sim_to_dict
from balbot_cli.robot.plant import energy, linear_model, state_derivative
from balbot_cli.sim.simulate import (
    CSV_COLUMNS,
    FALL_ANGLE,
    PlantDynamics,
    SimOptions,
    measure,
    rk4,
    sensor_model,
    simulate,
    simulate_batch,
    simulate_linear,
    summarize,
)

DEG = math.pi / 180
G0 = 9.80665  # standard gravity: the data sheet's "g"


@pytest.fixture(scope="module")
def setups(lab):
    """Controller configs (integral / nominal) of the default lab design."""
    from balbot_cli.design.stages import DesignOptions, build_design
    from balbot_cli.estimate.stage import build_filter
    from balbot_cli.firmware.config import controller_config

    out = {}
    for integral in (True, False):
        dr = build_design(lab, DesignOptions(integral=integral))
        cfg = controller_config(dr, build_filter(lab, ts=dr.design.Ts))
        out[integral] = (cfg, dr)
    return out


def run(setups, lab, integral=True, **kw):
    cfg, dr = setups[integral]
    return simulate(cfg, dr.model.plant, lab.robot, SimOptions(**kw))


# --------------------------------------------------------------------------- integrator
def test_dynamics_bitwise_equal_to_state_derivative(lab_model):
    """The hand-inlined RK4s perform state_derivative's operations exactly."""
    p = lab_model.plant
    rng = np.random.default_rng(7)
    x = rng.normal(scale=[1.0, 0.5, 3.0, 3.0], size=(50, 4))
    u = rng.uniform(-12, 12, size=50)
    dyn = PlantDynamics(p)
    ref_acc = state_derivative(p, x, u)[:, 2:]
    rows = list(zip(x.tolist(), u.tolist(), strict=True))
    acc = np.array([dyn.accel(r[1], r[2], r[3], ui) for r, ui in rows])
    assert np.array_equal(acc, ref_acc)
    ref = rk4(p, x, u, 1e-3, 10)
    scalar = np.array([dyn.rk4(tuple(r), ui, 1e-3, 10) for r, ui in rows])
    assert np.array_equal(scalar, ref)
    assert np.array_equal(dyn.rk4_batch(x, u, 1e-3, 10), ref)


def test_linear_dynamics_is_a_x_plus_b_u(lab_model):
    lm = lab_model.linear
    dyn = PlantDynamics(lab_model.plant, linear=True)
    x = np.array([0.3, -0.01, 0.2, 0.05])
    xd = lm.A @ x + lm.B[:, 0] * 2.5
    assert_close(dyn.accel(x[1], x[2], x[3], 2.5, x[0]), xd[2:], rtol=1e-14, atol=1e-14)
    # RK4 of a linear system equals the 4th-order Taylor polynomial of expm(A h)
    h = 1e-3
    ah = np.block([[lm.A, lm.B], [np.zeros((1, 5))]]) * h
    taylor = sum(np.linalg.matrix_power(ah, i) / math.factorial(i) for i in range(5))
    expected = taylor @ np.append(x, 2.5)
    assert_close(dyn.rk4(tuple(x), 2.5, h, 1), expected[:4], rtol=1e-13, atol=1e-15)


def test_frictionless_plant_conserves_energy(lab_model):
    """u = 0, no friction, motors open: E = T + U constant; |drift| / E0 < 1e-6 over 10 s."""
    p = lab_model.plant.frictionless()
    dyn = PlantDynamics(p)
    x = (0.0, 5 * DEG, 0.0, 0.0)  # falls over and swings through the bottom
    states = [x]
    for _ in range(1000):  # 10 s at the simulator's step (Ts = 10 ms, 10 substeps)
        x = dyn.rk4(x, 0.0, 1e-3, 10)
        states.append(x)
    states = np.array(states)
    assert np.ptp(states[:, 1]) > math.pi  # the test covers the whole swing
    e = energy(p, states)
    assert_close(e, e[0], rtol=1e-6, atol=0.0, what="energy drift")


def test_halving_the_step_changes_little(setups, lab):
    kw = dict(theta0=5 * DEG, ideal_sensors=True, quantize_pwm=False, t_end=5.0)
    a = run(setups, lab, substeps=10, **kw)
    b = run(setups, lab, substeps=20, **kw)
    assert_close(a.x[:, :2], b.x[:, :2], rtol=0.0, atol=1e-6, what="angles [rad]")


# --------------------------------------------------------------------------- small angle
def linear_loop_with_estimator(cfg, dr, robot, *, theta0, setpoint, t_end, delay):
    """The linear discrete closed loop with the estimator, in matrix form.

    Plant: the design's exact ZOH (Phi, Gamma).  Accelerometer tilt of the specific force,
    linearized: atan2(-f_x, f_z) = theta - (r gamma_dd + z theta_dd) / g (IMU on the z axis), with
    the accelerations A x + B u_held at the sample.  Tilt filter c = D(z) v as a
    state-space realization from scipy; real derivative over N_w samples.
    """
    from scipy.signal import tf2ss

    d = dr.design
    plant = dr.model.plant
    lm = linear_model(plant)
    assert robot.imu.position[0] == 0.0
    z_imu, r_w, g = robot.imu.position[2], plant.r, plant.g
    f = cfg.estimator.filter
    fa, fb, fc, fd = tf2ss(list(f.hp_incr_num), list(f.lp_den))
    nw, ts = cfg.estimator.velocity_window, d.Ts
    n = int(round(t_end / ts)) + 1
    ref = setpoint / r_w
    x = np.array([0.0, theta0, 0.0, 0.0])
    s = np.zeros(fa.shape[0])
    u_held, pending, x_i, tha_prev = 0.0, 0.0, 0.0, None
    hist = []
    xs, xhats, us = [], [], []
    for k in range(n):
        acc = lm.A[2:] @ x + lm.B[2:, 0] * u_held
        tha = x[1] - (r_w * acc[0] + z_imu * acc[1]) / g
        tha_prev = tha if tha_prev is None else tha_prev
        v = ts * x[3] - (tha - tha_prev)
        tha_prev = tha
        c = (fc @ s)[0] + fd[0, 0] * v
        s = fa @ s + fb[:, 0] * v
        th_hat = tha + c
        ga_hat = (x[0] - x[1]) + th_hat
        hist.append((ga_hat, th_hat))
        old = hist[max(k - nw, 0)]
        xh = np.array([ga_hat, th_hat, (ga_hat - old[0]) / (nw * ts),
                       (th_hat - old[1]) / (nw * ts)])
        u = d.Nu * ref - d.K @ (xh - d.Nx * ref)
        if d.Ki is not None:
            u -= d.Ki * x_i
            x_i += ga_hat - ref
        xs.append(x)
        xhats.append(xh)
        us.append(u)
        ua, pending = (pending, u) if delay else (u, u)
        x = d.Phi @ x + d.Gamma[:, 0] * ua
        u_held = ua
    return np.array(xs), np.array(xhats), np.array(us)


@pytest.mark.parametrize("integral, delay, setpoint",
                         [(True, False, 0.0), (False, False, 0.0), (True, True, 2e-3)])
def test_small_angle_matches_linear_closed_loop_with_estimator(setups, lab, integral, delay,
                                                               setpoint):
    """At 0.2 deg (ideal sensors, no PWM quantization) the nonlinear run is linear.

    Neglected terms are O(theta^2) ~ 1e-5 relative; the tolerance is 1e-3 of each
    signal's peak.  (Ideal state feedback, simulate_linear, differs by tens of percent
    here: the estimator's dynamics matter, so the oracle must include them.)
    """
    cfg, dr = setups[integral]
    kw = dict(theta0=0.2 * DEG, setpoint=setpoint, t_end=5.0, delay=delay)
    # the oracle has no latency but the one-sample delay (tests/test_sim_latency.py: latency)
    sim = simulate(cfg, dr.model.plant, lab.robot,
                   SimOptions(ideal_sensors=True, quantize_pwm=False, **kw,
                              **({} if delay else {"latency": 0.0})))
    xs, xhats, us = linear_loop_with_estimator(cfg, dr, lab.robot, **kw)
    assert not sim.summary.fell and sim.summary.saturated_fraction == 0.0
    for i, name in enumerate(("gamma", "theta", "gamma_dot", "theta_dot")):
        peak = np.abs(xs[:, i]).max()
        assert_close(sim.x[:, i], xs[:, i], rtol=0.0, atol=1e-3 * peak, what=name)
        assert_close(sim.x_hat[:, i], xhats[:, i], rtol=0.0, atol=1e-3 * peak,
                     what=name + "_hat")
    assert_close(sim.u_cmd, us, rtol=0.0, atol=1e-3 * np.abs(us).max(), what="u")


def test_small_angle_nonlinear_equals_linearized_plant(setups, lab):
    """Same sensors and controller, plant f(x, u) vs A x + B u: agree to 1e-3 at 0.2 deg."""
    kw = dict(theta0=0.2 * DEG, ideal_sensors=True, quantize_pwm=False, t_end=5.0)
    nl = run(setups, lab, **kw)
    li = run(setups, lab, plant_model="linear", **kw)
    for i in range(4):
        peak = np.abs(li.x[:, i]).max()
        assert_close(nl.x[:, i], li.x[:, i], rtol=0.0, atol=1e-3 * peak, what=f"state {i}")


def test_simulate_linear_is_the_augmented_closed_loop(setups, lab):
    """x_e[k] = (Phi_e - Gamma_e K_e)^k x_e[0] with x_e = [x_I, x], K_e = [Ki, K]."""
    _, dr = setups[True]
    d = dr.design
    res = simulate_linear(d, SimOptions(theta0=2 * DEG, t_end=1.0), wheel_radius=dr.model.plant.r)
    k_e = np.concatenate([[d.Ki], d.K])
    a_cl = d.Phi_e - d.Gamma_e @ k_e.reshape(1, 5)
    xe0 = np.array([0.0, 0.0, 2 * DEG, 0.0, 0.0])
    expected = np.array([np.linalg.matrix_power(a_cl, k) @ xe0 for k in range(res.t.size)])
    assert_close(res.x_I, expected[:, 0], rtol=1e-9, atol=1e-12)
    assert_close(res.x, expected[:, 1:], rtol=1e-9, atol=1e-12)


def test_simulate_linear_tracks_the_setpoint(setups, lab):
    _, dr = setups[True]
    r = dr.model.plant.r
    res = simulate_linear(dr.design, SimOptions(theta0=0.0, setpoint=0.1, t_end=20.0),
                          wheel_radius=r)
    assert_close(res.x[-1], [0.1 / r, 0, 0, 0], rtol=0.0, atol=1e-6)
    assert res.summary.settling_time is not None


# --------------------------------------------------------------------------- physics
@pytest.mark.parametrize("latency", [0.0, None], ids=["no latency", "robot's latency"])
def test_recovers_from_5_deg_within_the_battery_voltage(setups, lab, latency):
    res = run(setups, lab, latency=latency)  # 5 deg, noisy sensors, quantized PWM, 10 s
    s = res.summary
    assert not s.fell
    assert abs(s.final_theta) < 0.5 * DEG
    assert s.peak_voltage <= lab.robot.battery.voltage
    if latency == 0.0:
        assert s.max_abs_theta == pytest.approx(5 * DEG, rel=1e-12)  # the largest tilt: t = 0
    else:
        # the first voltage lands tau after t = 0 and then pushes back: the tilt at the next
        # sample is above 5 deg but below the free fall (0 V) of the linear plant over Ts
        import scipy.linalg

        _, dr = setups[True]
        free = (scipy.linalg.expm(dr.model.linear.A * dr.design.Ts)
                @ np.array([0.0, 5 * DEG, 0.0, 0.0]))[1]
        assert res.latency == lab.robot.latency > 0.0
        assert 5 * DEG < s.max_abs_theta < free
    assert s.settling_time is not None and s.settling_time < 10.0


def test_tracks_a_position_step(setups, lab):
    s = run(setups, lab, theta0=0.0, setpoint=0.1).summary
    assert not s.fell
    assert abs(s.final_position - 0.1) < 5e-3


def test_integral_action_rejects_an_input_disturbance(setups, lab):
    s = run(setups, lab, disturbance=5.0, disturbance_at=1.0).summary
    assert not s.fell
    assert abs(s.final_position) < 5e-3


def test_nominal_design_keeps_the_predicted_offset(setups, lab):
    """Static offset under d: (Phi - I - Gamma K) x = -Gamma d (nominal law, r = 0).

    2 V: with 5 V the nominal robot runs ~0.7 m and saturates on the way (it falls with
    the physical accelerometer), which is not what this test is about."""
    cfg, dr = setups[False]
    d = dr.design
    x_ss = np.linalg.solve(d.Phi - np.eye(4) - d.Gamma @ d.K.reshape(1, 4), -d.Gamma[:, 0] * 2.0)
    expected = dr.model.plant.r * x_ss[0]
    assert abs(x_ss[1]) < 1e-12  # upright at equilibrium: the motor torque is zero
    s = run(setups, lab, integral=False, disturbance=2.0, disturbance_at=1.0, t_end=30.0).summary
    assert not s.fell and s.saturated_fraction == 0.0
    assert abs(s.final_position) > 5e-3
    assert np.sign(s.final_position) == np.sign(expected)
    # slowest implemented pole |z| = 0.9969 (tau ~ 3.3 s): after 29 s the transient is ~1e-4;
    # the 8-bit PWM (one code = V_bus/255) can hold the equilibrium voltage off by half a
    # code, which moves the offset by (half a code / 2 V) of it (the offset is linear in d)
    v_code = lab.robot.battery.voltage / (2 ** lab.robot.pwm.bits - 1)
    assert_close(s.final_position, expected, rtol=0.5 * v_code / 2.0 + 2e-4, atol=0.0)


def test_falls_without_feedback(setups, lab):
    cfg, dr = setups[True]
    cfg0 = replace(cfg, K=np.zeros(4), Ki=None)
    res = simulate(cfg0, dr.model.plant, lab.robot, SimOptions(theta0=5 * DEG))
    s = res.summary
    assert s.fell and s.settling_time is None
    assert s.fell_at == res.t[-1] < 10.0
    assert abs(res.x[-1, 1]) > FALL_ANGLE >= abs(res.x[-2, 1])
    assert res.x.shape == (s.samples, 4) and res.duty_l.shape == (s.samples,)


def test_delay_and_gyro_bias_still_recover(setups, lab):
    s = run(setups, lab, delay=True, gyro_bias=0.01, gyro_drift=1e-3).summary
    assert not s.fell and abs(s.final_theta) < 0.5 * DEG


def test_delay_applies_the_previous_command(setups, lab):
    res = run(setups, lab, delay=True, t_end=0.5)
    volt = lab.robot.battery.voltage / (2 ** lab.robot.pwm.bits - 1)
    assert res.u_applied[0] == 0.0
    assert_close(res.u_applied[1:], 0.5 * (res.duty_l[:-1] + res.duty_r[:-1]) * volt,
                 rtol=1e-15, atol=0.0)


# --------------------------------------------------------------------------- sensors
def test_sensor_constants_from_the_data_sheet(lab):
    sm = sensor_model(lab.robot, linear_model_params(lab))
    assert_close(sm.acc_sigma, 400e-6 * G0 * math.sqrt(94.0), rtol=1e-12)  # ~3.9 mg
    assert_close(sm.gyro_sigma, 0.005 * DEG * math.sqrt(98.0), rtol=1e-12)  # ~0.05 deg/s
    # [imu] chip = "mpu6050" at +-16 g and +-250 deg/s: the register map's sensitivities
    # 2048 LSB/g and 131 LSB/(deg/s) (RM-MPU-6000A-00 4.17, 4.19), as the float32 the C uses
    assert_close(sm.acc_lsb, float(np.float32(G0 / 2048)), rtol=1e-12)
    assert_close(sm.gyro_lsb, float(np.float32(DEG / 131)), rtol=1e-12)
    assert_close(sm.counts_per_rad, 30 * 64 / (2 * math.pi), rtol=1e-12)


def linear_model_params(lab):
    from balbot_cli.robot.model import build_model

    return build_model(lab).plant


def test_noise_rms_at_rest(lab):
    sm = sensor_model(lab.robot, linear_model_params(lab))
    rng = np.random.Generator(np.random.PCG64(3))
    z = rng.standard_normal((4000, 6))
    m = np.array([[v.acc[0], v.acc[2], v.gyro[1]] for v in
                  (measure(sm, (0.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, zi) for zi in z.tolist())])
    g = lab.robot.gravity
    rms = np.sqrt(np.mean((m - [0.0, g, 0.0]) ** 2, axis=0))
    sigma = np.array([400e-6 * G0 * math.sqrt(94.0)] * 2 + [0.005 * DEG * math.sqrt(98.0)])
    # quantization adds lsb^2/12 of variance (sigma >> lsb: uniform rounding error)
    lsb = np.array([sm.acc_lsb, sm.acc_lsb, sm.gyro_lsb])
    expected = np.sqrt(sigma ** 2 + lsb ** 2 / 12)
    # the rms of n Gaussian samples has relative std 1/sqrt(2n): 4 of them
    assert_close(rms, expected, rtol=4 / math.sqrt(2 * len(z)), atol=0.0)
    # every reading is a whole number of LSBs
    for col, lsb in ((0, sm.acc_lsb), (1, sm.acc_lsb), (2, sm.gyro_lsb)):
        codes = m[:, col] / lsb
        assert_close(codes, np.round(codes), rtol=0.0, atol=1e-6)


def test_imu_readings_are_the_specific_force(lab):
    """Ideal sensors: f = R_o^b (p'' - g^o), i.e. the handout's kinematic terms with gravity
    of the opposite sign: [r gdd cos + z tdd - g sin, r gdd sin - z td^2 + g cos]."""
    sm = sensor_model(lab.robot, linear_model_params(lab))
    r, z, g = sm.r, lab.robot.imu.position[2], lab.robot.gravity
    th, td, gdd, tdd, t = 0.3, -1.2, 4.0, -7.0, 2.0
    m = measure(sm, (0.1, th, 0.5, td), gdd, tdd, t, None, gyro_bias=0.02, gyro_drift=0.003)
    assert_close([m.acc[0], m.acc[1], m.acc[2]],
                 [r * gdd * math.cos(th) + z * tdd - g * math.sin(th), 0.0,
                  r * gdd * math.sin(th) - z * td ** 2 + g * math.cos(th)], rtol=1e-14, atol=0)
    assert_close(list(m.gyro), [0.0, td + 0.02 + 0.003 * t, 0.0], rtol=1e-15, atol=0.0)


def test_imu_mounting_rotates_the_readings_and_the_estimator_undoes_it(lab):
    """A board turned upside down about y (axes -x, y, -z) reads the negated x and z
    channels; the estimator's accelerometer tilt is the same as for an aligned board."""
    from dataclasses import replace as dc_replace

    from balbot_cli.estimate.filters import Estimator

    sm = sensor_model(lab.robot, linear_model_params(lab))
    flipped = dc_replace(sm, mounting=((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0)))
    x, gdd, tdd = (0.1, 0.2, 0.5, -0.7), 3.0, -2.0
    a = measure(sm, x, gdd, tdd, 0.0, None)
    b = measure(flipped, x, gdd, tdd, 0.0, None)
    assert (b.acc[0], b.acc[1], b.acc[2]) == (-a.acc[0], a.acc[1], -a.acc[2])
    assert b.gyro == a.gyro
    from balbot_cli.design.stages import build_design
    from balbot_cli.estimate.stage import build_filter
    from balbot_cli.firmware.config import controller_config

    est_cfg = controller_config(build_design(lab), build_filter(lab)).estimator
    est_a = Estimator(est_cfg)
    est_b = Estimator(dc_replace(est_cfg, mounting=flipped.mounting))
    assert est_a.accel_tilt(a) == est_b.accel_tilt(b)
    # and the tilt is atan2(-f_x, f_z) of the body specific force
    assert_close(est_a.accel_tilt(a), math.atan2(-a.acc[0], a.acc[2]), rtol=0, atol=0)


@pytest.mark.parametrize("gamma, theta", [(0.0, 0.0), (0.5, 0.1), (-0.3, 0.2), (12.0, -0.05),
                                          (-7.25, -0.4)])
def test_encoder_counts(lab, gamma, theta):
    sm = sensor_model(lab.robot, linear_model_params(lab))
    m = measure(sm, (gamma, theta, 0.0, 0.0), 0.0, 0.0, 0.0, (0.0,) * 6)
    expected = math.floor(30 * (gamma - theta) * 64 / (2 * math.pi))
    assert type(m.enc_left) is int and m.enc_left == m.enc_right == expected
    ideal = measure(sm, (gamma, theta, 0.0, 0.0), 0.0, 0.0, 0.0, None)
    assert_close(ideal.enc_left, 30 * (gamma - theta) * 64 / (2 * math.pi), rtol=1e-14, atol=0)


# --------------------------------------------------------------------------- determinism
def test_same_seed_same_run_other_seed_other_run(setups, lab):
    a = run(setups, lab, seed=11, t_end=3.0)
    b = run(setups, lab, seed=11, t_end=3.0)
    c = run(setups, lab, seed=12, t_end=3.0)
    for name in ("x", "x_hat", "u_cmd", "u_applied", "duty_l"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert not np.array_equal(a.x_hat, c.x_hat)
    assert sim_to_csv(a) == sim_to_csv(b)


@pytest.mark.parametrize("vectorize", [True, False])
def test_batch_equals_single_runs(setups, lab, vectorize):
    cfg, dr = setups[True]
    opts = SimOptions(t_end=2.0)
    batch = simulate_batch(cfg, dr.model.plant, lab.robot, opts, [0, 5, 9], vectorize=vectorize)
    single = [simulate(cfg, dr.model.plant, lab.robot, replace(opts, seed=s)).summary
              for s in (0, 5, 9)]
    assert batch == single
    assert len({b.final_theta for b in batch}) == 3


def test_batch_drops_fallen_runs(setups, lab):
    cfg, dr = setups[True]
    cfg0 = replace(cfg, K=np.zeros(4), Ki=None)
    out = simulate_batch(cfg0, dr.model.plant, lab.robot, SimOptions(t_end=3.0), [1, 2],
                         vectorize=True)
    assert all(s.fell for s in out)


# --------------------------------------------------------------------------- summary, output
def test_settling_time_definition():
    t = np.arange(11) * 0.5
    x = np.zeros((11, 4))
    x[:4, 1] = 1 * DEG  # tilted until t = 1.5
    x[6, 0] = 0.01 / 0.05  # 10 mm off at t = 3.0 with r = 0.05
    s = summarize(t, x, np.zeros(11), np.zeros(11, bool), setpoint=0.0, wheel_radius=0.05,
                  fell_at=None)
    assert s.settling_time == 3.5
    x[-1, 1] = 1 * DEG  # out of the band at the end: never settled
    s = summarize(t, x, np.zeros(11), np.zeros(11, bool), setpoint=0.0, wheel_radius=0.05,
                  fell_at=None)
    assert s.settling_time is None
    # a 1 m step: the band is 2 % = 20 mm
    x = np.zeros((11, 4))
    x[:, 0] = (1.0 - 0.015) / 0.05
    s = summarize(t, x, np.zeros(11), np.zeros(11, bool), setpoint=1.0, wheel_radius=0.05,
                  fell_at=None)
    assert s.settling_time == 0.0


def test_csv_and_json(setups, lab):
    res = run(setups, lab, t_end=0.5)
    text = sim_to_csv(res)
    lines = text.split("\n")
    assert lines[0] == ("t,gamma,theta,gamma_dot,theta_dot,gamma_hat,theta_hat,gamma_dot_hat,"
                        "theta_dot_hat,u_cmd,u_applied,duty_l,duty_r,psi,psi_dot,psi_hat,"
                        "u_delta_applied,pos_x,pos_y")
    assert lines[-1] == "" and "\r" not in text
    rows = [ln.split(",") for ln in lines[1:-1]]
    assert len(rows) == res.t.size == 51
    assert all(len(r) == len(CSV_COLUMNS) for r in rows)
    assert [float(r[2]) for r in rows] == res.x[:, 1].tolist()  # repr round-trips
    assert [int(r[11]) for r in rows] == res.duty_l.tolist()
    d = sim_to_dict(res)
    for key in ("fell", "max_abs_theta", "final_theta", "final_position", "peak_voltage",
                "saturated_fraction", "settling_time"):
        assert key in d
    assert list(d)[:9] == ["stable", "verdict", "fell", "max_abs_theta", "final_theta",
                           "final_position", "peak_voltage", "saturated_fraction",
                           "settling_time"]
    assert d["final_position"] == res.summary.final_position
    json.dumps(d, allow_nan=False)


@pytest.mark.parametrize("kw, option", [
    ({"t_end": 0.0}, "--t-end"), ({"t_end": 3601.0}, "--t-end"), ({"t_end": math.nan}, "--t-end"),
    ({"theta0": 1.6}, "--theta0"), ({"seed": -1}, "--seed"), ({"seed": 1.5}, "--seed"),
    ({"substeps": 0}, "substeps"), ({"disturbance_at": -1.0}, "--disturbance-at"),
    ({"gyro_bias": math.inf}, "--gyro-bias"), ({"plant_model": "quadratic"}, "plant_model"),
])
def test_option_validation(kw, option):
    with pytest.raises(OptionError) as info:
        SimOptions(**kw)
    assert info.value.option == option
    assert str(info.value).startswith(option + ": ")
    assert isinstance(info.value, InputError) and isinstance(info.value, ValueError)


def test_command_through_a_local_app(tmp_path):
    import typer
    from typer.testing import CliRunner

    from balbot_cli.cli.commands.simulate import simulate_cmd

    app = typer.Typer()
    app.command("simulate")(simulate_cmd)
    app.callback()(lambda: None)
    out = tmp_path / "run.csv"
    res = CliRunner().invoke(app, ["simulate", "--t-end", "1", "--json", "-o", str(out)])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["fell"] is False and data["samples"] == 101
    assert out.read_text().count("\n") == 102
    res = CliRunner().invoke(app, ["simulate", "--theta0", "90"])
    assert isinstance(res.exception, OptionError) and res.exception.option == "--theta0"


# --------------------------------------------------------------------------- Monte Carlo
def test_monte_carlo_statistics_are_those_of_the_single_runs(setups, lab):
    from balbot_cli.sim.montecarlo import monte_carlo

    cfg, dr = setups[True]
    opts = SimOptions(t_end=2.0, setpoint=0.05)
    calls = []
    mc = monte_carlo(cfg, dr.model.plant, lab.robot, opts, [3, 4, 5], progress=calls.append)
    singles = [run(setups, lab, t_end=2.0, setpoint=0.05, seed=s).summary for s in (3, 4, 5)]
    assert calls == [1, 2, 3]
    assert mc.runs == 3 and mc.fell == sum(s.fell for s in singles) == 0
    final = np.array([s.final_position for s in singles])
    assert_close(mc.final_position_mean, final.mean(), rtol=1e-15)
    assert_close(mc.final_position_std, final.std(), rtol=1e-12)
    assert mc.peak_voltage == max(s.peak_voltage for s in singles)
    assert mc.max_abs_theta == max(s.max_abs_theta for s in singles)
    assert len({s.final_position for s in singles}) == 3  # the seeds really differ
