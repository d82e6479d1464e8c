"""Latency in the nonlinear simulator, and `balbot simulate` running the firmware as exported.

Oracles:

* the loop as implemented with a latency (:func:`balbot_cli.design.stages.build_loop`
  with ``latency``, the split ZOH of :func:`balbot_cli.design.discretize.zoh_delayed` and its
  delay line):
  the simulator with ideal sensors, the linear plant and no PWM quantization is a linear
  system and must reproduce the loop matrices sample by sample (3.4 ms and 13.4 ms at
  Ts = 10 ms, and a whole sample, 10 ms);
* RK4 convergence: with the integration split at the switching instant the error stays
  fourth order (Richardson's estimate from two step sizes bounds the error at 20 steps per
  period against 200);
* the scalar path (:func:`simulate`) against the vectorized engine (:func:`run_batch`) and
  the vectorized plant of :func:`simulate_batch`, with a latency;
* ``delay`` is a latency of one sample period, bit for bit;
* the firmware's set-point ramp: by linearity, the ramped step equals the superposition of
  the plain law's raw-step responses along the ramp;
* the run starts armed: the first duty is the plain law's but for the firmware's
  division-free tilt (:func:`balbot_cli.firmware.controller.fast_tilt`) of the first sample.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.cli.app import main
from balbot_cli.design import scenarios
from balbot_cli.design.discretize import split_latency
from balbot_cli.design.stages import DesignOptions, build_design, build_loop
from balbot_cli.errors import OptionError, ParameterError
from balbot_cli.estimate.stage import build_filter
from balbot_cli.firmware.config import controller_config, firmware_config
from balbot_cli.firmware.controller import LEGACY_FIRMWARE
from balbot_cli.sim.batch import BatchPlant, BatchSensors, noise_array, run_batch
from balbot_cli.sim.simulate import (
    SimOptions,
    resolve_latency,
    sensor_model,
    simulate,
    simulate_batch,
    substep_split,
)

DEG = math.pi / 180
TS = 0.01
LATENCIES = [3.4e-3, 13.4e-3, 10e-3]  # fractional, one whole sample + fraction, one whole


@pytest.fixture(scope="module", params=[True, False], ids=["integral", "nominal"])
def case(request, lab):
    dr = build_design(lab, DesignOptions(integral=request.param, ts=TS))
    filt = build_filter(lab, ts=dr.design.Ts)
    return dr, filt, controller_config(dr, filt)


@pytest.fixture(scope="module")
def lab_case(lab):
    dr = build_design(lab, DesignOptions(ts=TS))
    filt = build_filter(lab, ts=dr.design.Ts)
    return dr, filt, controller_config(dr, filt)


# --------------------------------------------------------------------------- (a) loop oracle
def _loop_run(dr, lab, loop, theta0: float, n: int):
    """The implemented loop from the estimator's start-up state (as tests/test_loop.py builds
    it), the delay-line states u[k-2].. at 0: states x[k] and commands u[k]."""
    lm, p = dr.model.linear, dr.model.plant
    x0 = np.array([0.0, theta0, 0.0, 0.0])
    acc = lm.A[2:] @ x0
    # the physical accelerometer's tilt atan2(-f_x, f_z), linearized (written out here)
    theta_acc0 = theta0 - (p.r * acc[0] + lab.robot.imu.position[2] * acc[1]) / p.g
    xi = np.zeros(len(loop.labels))
    xi[:4] = x0
    xi[loop.labels.index("theta_acc_prev")] = theta_acc0
    for i, name in enumerate(loop.labels):
        if name.startswith("gamma_hat["):
            xi[i] = -theta0 + theta_acc0
        elif name.startswith("theta_hat["):
            xi[i] = theta_acc0
    closed = loop.Phi - loop.Gamma @ loop.K
    xs, us = [], []
    for _ in range(n):
        xs.append(xi[:4].copy())
        us.append(float(-(loop.K @ xi)[0]))
        xi = closed @ xi
    return np.array(xs), np.array(us)


@pytest.mark.parametrize("latency", LATENCIES, ids=["3.4ms", "13.4ms", "10ms"])
def test_loop_matrices_with_latency_reproduce_the_simulator(lab, case, latency):
    dr, filt, cfg = case
    assert dr.design.Ts == TS
    loop = build_loop(dr, filt, latency=latency)
    whole, delta = split_latency(latency, TS)
    assert loop.latency == latency
    assert sum(name.startswith("u[k-") for name in loop.labels) == whole  # the delay line
    theta0 = 1e-4  # [rad]: the accelerometer's atan2/sin/cos stay nonlinear, O(theta^2)
    sim = simulate(cfg, dr.model.plant, lab.robot,
                   SimOptions(theta0=theta0, t_end=3.0, ideal_sensors=True, quantize_pwm=False,
                              plant_model="linear", substeps=20, latency=latency))
    assert sim.latency == latency and sim.firmware is None and not sim.summary.fell
    xs, us = _loop_run(dr, lab, loop, theta0, sim.t.size)
    names = ("gamma", "theta", "gamma_dot", "theta_dot")
    for i in range(4):
        peak = np.abs(xs[:, i]).max()
        # RK4 (20 steps per Ts, split at t_k + delta) against the exact split ZOH, and the
        # simulator's nonlinear accelerometer: both far below 1e-6 of each signal's peak
        assert_close(sim.x[:, i], xs[:, i], rtol=0, atol=1e-6 * peak, what=names[i])
    tol_u = 1e-6 * np.abs(us).max()
    assert_close(sim.u_cmd, us, rtol=0, atol=tol_u, what="u")
    # the bridge voltage after t_k + delta is the command of sample k - d (0 V before)
    assert_close(sim.u_applied, np.concatenate([np.zeros(whole), us[:us.size - whole]]),
                 rtol=0, atol=tol_u, what="u_applied")
    # and the latency matters at this tolerance: the loop without it is far off
    xs0, _ = _loop_run(dr, lab, build_loop(dr, filt, latency=0.0), theta0, sim.t.size)
    assert np.abs(sim.x[:, 1] - xs0[:, 1]).max() > 100 * 1e-6 * np.abs(xs[:, 1]).max()


# --------------------------------------------------------------------------- (b) RK4 steps
@pytest.mark.parametrize("latency", [3.4e-3, 13.4e-3], ids=["3.4ms", "13.4ms"])
def test_fine_steps_agree_to_the_rk4_error(lab, lab_case, latency):
    """Nonlinear plant, 5 deg: 20 steps per period against 200 within Richardson's estimate
    of the error at 20 (from 10 and 20 steps), and the observed order is RK4's 4 (a
    switching instant off the step grid would make it first order)."""
    dr, _, cfg = lab_case
    _, delta = split_latency(latency, TS)
    kw = dict(theta0=5 * DEG, t_end=3.0, ideal_sensors=True, quantize_pwm=False,
              latency=latency)
    runs = {n: simulate(cfg, dr.model.plant, lab.robot, SimOptions(substeps=n, **kw))
            for n in (10, 20, 200)}
    assert all(not r.summary.fell for r in runs.values())
    ref = runs[200].x
    e10 = np.abs(runs[10].x - ref).max(axis=0)
    e20 = np.abs(runs[20].x - ref).max(axis=0)
    # the longest step of each split (two parts, equal steps each, at most Ts / n)
    h10 = max(h for h, _ in substep_split(TS, delta, 10))
    h20 = max(h for h, _ in substep_split(TS, delta, 20))
    # the ratio of the parts' steps runs from 1.75 to 2: the smaller bounds the error from above
    ratio = min(a / b for (a, _), (b, _) in zip(substep_split(TS, delta, 10),
                                                 substep_split(TS, delta, 20), strict=True))
    estimate = np.abs(runs[10].x - runs[20].x).max(axis=0) / (ratio ** 4 - 1.0)
    peak = np.abs(ref).max(axis=0)
    assert np.all(e20 <= 2.0 * estimate + 1e-13 * peak), (e20, estimate)
    assert np.all(e20 <= 1e-9 * peak), e20 / peak
    order = np.log(e10 / e20) / math.log(h10 / h20)
    assert np.all((3.5 < order) & (order < 4.5)), order
    # the latency changes the run by far more than that
    no_lat = simulate(cfg, dr.model.plant, lab.robot,
                      SimOptions(substeps=20, **{**kw, "latency": 0.0})).x
    assert np.all(np.abs(no_lat - ref).max(axis=0) > 1e4 * e20)


def test_substep_split():
    assert substep_split(0.01, 0.0, 10) == ((0.001, 10),)
    (h1, n1), (h2, n2) = substep_split(0.01, 0.0034, 10)
    assert (n1, n2) == (4, 7) and h1 <= 0.001 and h2 <= 0.001
    assert_close(n1 * h1, 0.0034, rtol=1e-15)
    assert_close(n2 * h2, 0.0066, rtol=1e-15)
    assert substep_split(0.01, 0.005, 1) == ((0.005, 1), (0.005, 1))


# --------------------------------------------------------------------------- (c) batch paths
def _batch(cfg, plant, lab, opts, seeds):
    n = round(opts.t_end / float(cfg.Ts)) + 1
    noise = None if opts.ideal_sensors else noise_array(
        [np.random.Generator(np.random.PCG64(s)) for s in seeds], n)
    return run_batch(cfg, BatchPlant.from_params(plant, len(seeds)),
                     BatchSensors.uniform(sensor_model(lab.robot, plant), len(seeds)), opts,
                     noise=noise, latency=lab.robot.latency)


@pytest.mark.parametrize("latency", [*LATENCIES, None, "delay"],
                         ids=["3.4ms", "13.4ms", "10ms", "robot", "delay"])
@pytest.mark.parametrize("ideal", [True, False], ids=["ideal", "noisy"])
def test_vectorized_engine_equals_simulate_with_latency(lab, lab_case, latency, ideal):
    dr, _, cfg = lab_case
    plant = dr.model.plant
    lat = {"delay": True} if latency == "delay" else {"latency": latency}
    base = SimOptions(theta0=3 * DEG, setpoint=0.05, disturbance=1.0, disturbance_at=0.7,
                      t_end=2.0, ideal_sensors=ideal, **lat)
    seeds = [0, 1, 2]
    res = _batch(cfg, plant, lab, base, seeds)
    sums = res.summaries()
    for j, s in enumerate(seeds):
        ref = simulate(cfg, plant, lab.robot, replace(base, seed=s))
        _, x = res.run(j)
        assert_close(x, ref.x, rtol=1e-12, atol=1e-12, what=f"run {j}")
        assert_close(res.u_applied[:ref.t.size, j], ref.u_applied, rtol=1e-12, atol=1e-12)
        assert sums[j] == ref.summary


@pytest.mark.parametrize("latency", [3.4e-3, 13.4e-3])
def test_vectorized_plant_of_simulate_batch_equals_simulate(lab, lab_case, latency):
    dr, _, cfg = lab_case
    opts = SimOptions(t_end=1.5, setpoint=0.05, latency=latency)
    got = simulate_batch(cfg, dr.model.plant, lab.robot, opts, [4, 5], vectorize=True)
    assert got == [simulate(cfg, dr.model.plant, lab.robot, replace(opts, seed=s)).summary
                   for s in (4, 5)]


def test_delay_is_a_latency_of_one_sample_bit_for_bit(lab, lab_case):
    dr, _, cfg = lab_case
    kw = dict(theta0=4 * DEG, setpoint=0.05, t_end=2.0, seed=3)
    a = simulate(cfg, dr.model.plant, lab.robot, SimOptions(delay=True, **kw))
    b = simulate(cfg, dr.model.plant, lab.robot, SimOptions(latency=TS, **kw))
    for name in ("x", "x_hat", "u_cmd", "u_applied", "duty_l", "duty_r"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.summary == b.summary and a.latency == b.latency == TS


def test_two_whole_samples_apply_the_command_two_samples_late(lab, lab_case):
    dr, _, cfg = lab_case
    res = simulate(cfg, dr.model.plant, lab.robot, SimOptions(t_end=0.5, latency=2 * TS))
    volt = cfg.nominal_v_bus / cfg.max_code
    assert res.u_applied[0] == res.u_applied[1] == 0.0
    assert_close(res.u_applied[2:], 0.5 * (res.duty_l[:-2] + res.duty_r[:-2]) * volt,
                 rtol=1e-15, atol=0.0)


def test_yaw_follows_the_latency(lab, lab_case):
    """The differential mode takes the same path: with a whole-sample latency it is the
    zero-latency yaw response's commands shifted, and the heading lags."""
    dr, _, cfg = lab_case
    kw = dict(theta0=0.0, yaw_setpoint=30 * DEG, t_end=2.0, ideal_sensors=True,
              quantize_pwm=False)
    a = simulate(cfg, dr.model.plant, lab.robot, SimOptions(latency=3.4e-3, **kw))
    b = simulate(cfg, dr.model.plant, lab.robot, SimOptions(latency=0.0, **kw))
    assert not np.any(a.x) and not np.any(b.x)  # the common mode stays 0
    assert 0.0 < a.psi[20] < b.psi[20]  # the heading lags behind the run without latency
    # one whole sample, quantized PWM: the differential voltage is the previous duty's
    c = simulate(cfg, dr.model.plant, lab.robot,
                 SimOptions(latency=TS, **{**kw, "quantize_pwm": True}))
    volt = cfg.nominal_v_bus / cfg.max_code
    assert c.u_delta_applied[0] == 0.0
    assert_close(c.u_delta_applied[1:], 0.5 * (c.duty_r[:-1] - c.duty_l[:-1]) * volt,
                 rtol=1e-15, atol=0.0)
    assert np.any(c.duty_r != c.duty_l)


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize("value", [-1e-3, math.nan, math.inf, "3 ms", True])
def test_latency_option_is_validated(value):
    with pytest.raises(OptionError) as e:
        SimOptions(latency=value)
    assert e.value.option == "--latency" and str(e.value).startswith("--latency: ")
    assert "\n" not in str(e.value)


def test_delay_and_latency_are_refused_together():
    with pytest.raises(OptionError) as e:
        SimOptions(delay=True, latency=3e-3)
    assert e.value.option == "--delay" and "--latency" in str(e.value)


def test_latency_beyond_ten_samples_is_refused(lab, lab_case):
    dr, _, cfg = lab_case
    with pytest.raises(OptionError, match=r"^--latency: expected at most 10 sample periods"):
        simulate(cfg, dr.model.plant, lab.robot, SimOptions(latency=0.1 + 1e-6, t_end=0.1))
    assert resolve_latency(SimOptions(latency=0.1), 0.0, TS) == (0.1, 10, 0.0)
    with pytest.raises(ParameterError) as e:
        resolve_latency(SimOptions(), 0.2, TS)  # the robot's [timing]
    assert e.value.key == "timing"
    assert resolve_latency(SimOptions(), 4e-3, TS) == (4e-3, 0, 4e-3)
    assert resolve_latency(SimOptions(delay=True), 4e-3, TS) == (TS, 1, 0.0)


def test_the_vectorized_engine_refuses_the_firmware_configuration(lab, lab_case):
    dr, _, cfg = lab_case
    cfw = replace(cfg, firmware=firmware_config(dr, cfg))
    with pytest.raises(ValueError, match="plain law"):
        run_batch(cfw, BatchPlant.from_params(dr.model.plant, 1),
                  BatchSensors.uniform(sensor_model(lab.robot, dr.model.plant), 1),
                  SimOptions(ideal_sensors=True, t_end=0.1))


# --------------------------------------------------------------------------- firmware
def test_the_firmware_run_starts_armed(lab, lab_case):
    """The exported firmware arms after arm_samples settled samples; the simulated robot was
    held through that phase, so its first duty is the plain law's but for the tilt the
    firmware reads: at the first sample the estimator starts at the accelerometer tilt and
    the rates read 0, so u differs by -(K_gamma + K_theta) (fast_tilt - atan2) of the first
    specific force (the robot falling from rest: gamma'' and theta'' at 0 V)."""
    from balbot_cli.firmware.controller import fast_tilt
    from balbot_cli.sim.simulate import PlantDynamics, accelerometer

    dr, _, cfg = lab_case
    fw = firmware_config(dr, cfg)
    assert fw.arm_samples > 1 and fw.fast_tilt
    cfw = replace(cfg, firmware=fw)
    theta0 = 5 * DEG
    opts = SimOptions(theta0=theta0, t_end=3.0, ideal_sensors=True, quantize_pwm=False,
                      latency=0.0)
    fwr = simulate(cfw, dr.model.plant, lab.robot, opts)
    plain = simulate(cfg, dr.model.plant, lab.robot, opts)
    gdd, tdd = PlantDynamics(dr.model.plant).accel(theta0, 0.0, 0.0, 0.0)
    fx, fz = accelerometer(sensor_model(lab.robot, dr.model.plant), theta0, 0.0, gdd, tdd)
    d_theta = fast_tilt(fx, fz, fw.gravity) - math.atan2(-fx, fz)
    assert abs(d_theta) > 1e-5  # the dynamic specific force: the fast tilt's scale term
    k = np.asarray(cfg.K, float)
    assert abs(fwr.u_cmd[0]) > 1.0  # not waiting to arm: the motors push back at once
    assert_close(fwr.u_cmd[0] - plain.u_cmd[0], -(k[0] + k[1]) * d_theta, rtol=1e-6,
                 atol=1e-12)
    assert fwr.firmware == fw and plain.firmware is None
    assert not fwr.summary.fell and abs(fwr.summary.final_theta) < 0.5 * DEG


def test_the_ramped_step_is_the_superposition_of_raw_steps(lab, lab_case):
    """Linear plant, ideal sensors, no PWM quantization, upright: the firmware (exact atan2,
    to leave only its ramp) follows a 30 mm command along [setpoints] speed; by linearity
    the run is the sum of the plain law's responses to the ramp's increments (the command is
    looked at one sample after arming, the firmware's set-point slot order)."""
    dr, _, cfg = lab_case
    fw = replace(firmware_config(dr, cfg), fast_tilt=False)
    cfw = replace(cfg, firmware=fw)
    kw = dict(theta0=0.0, t_end=4.0, ideal_sensors=True, quantize_pwm=False,
              plant_model="linear", latency=3.4e-3)
    unit = 1e-3
    raw = simulate(cfg, dr.model.plant, lab.robot, SimOptions(setpoint=unit, **kw))
    target = 0.03
    ramped = simulate(cfw, dr.model.plant, lab.robot, SimOptions(setpoint=target, **kw))
    n = raw.t.size
    ref = np.asarray(scenarios.ramp(target, fw.ramp_speed, TS, n))  # 0 at sample 0
    assert ref[-1] == target and np.count_nonzero(np.diff(ref)) > 5  # a real ramp
    sup = np.zeros((n, 4))
    for j, step in enumerate(np.diff(np.concatenate([[0.0], ref]))):
        if step:
            sup[j:] += (step / unit) * raw.x[:n - j]
    # neglected: the accelerometer's nonlinearity, O(theta^2) relative (theta < 2.5 deg:
    # 1.9e-3 at most; the tilt enters the estimate through the exact atan2 and the
    # small-angle plant does not see it), and the ramp's integer step in 1/256 counts
    # (<= 0.5 / step ~ 4e-5 relative)
    for i in range(4):
        peak = np.abs(sup[:, i]).max()
        assert_close(ramped.x[:, i], sup[:, i], rtol=0, atol=1e-3 * peak, what=f"state {i}")
    # a raw step is visibly different (the test sees the ramp)
    step = simulate(cfg, dr.model.plant, lab.robot, SimOptions(setpoint=target, **kw))
    assert np.abs(step.x[:, 1] - sup[:, 1]).max() > 0.1 * np.abs(sup[:, 1]).max()
    assert np.abs(ramped.x[:, 1]).max() < 2.5 * DEG


# --------------------------------------------------------------------------- the command
def _json(capsys, *args):
    code = main(["simulate", *args, "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    return json.loads(out)


def test_command_runs_the_exported_firmware_with_the_latency(capsys, lab):
    d = _json(capsys, "--latency", "3.4 ms", "--t-end", "2")
    assert d["latency_s"] == pytest.approx(3.4e-3, rel=1e-12) and d["ramps"] is True
    assert d["firmware"]["ramp_speed"] == lab.robot.setpoints.speed
    assert d["firmware"]["armed_at_start"] is True
    # the same run as the library's simulate with pipeline.firmware_config
    dr = build_design(lab)
    cfg = controller_config(dr, build_filter(lab, ts=dr.design.Ts))
    cfw = replace(cfg, firmware=firmware_config(dr, cfg))
    ref = simulate(cfw, dr.model.plant, lab.robot,
                   SimOptions(theta0=scenarios.TILT, t_end=2.0, latency=3.4e-3))
    assert d["final_position"] == ref.summary.final_position
    assert d["max_abs_theta"] == ref.summary.max_abs_theta
    raw = _json(capsys, "--raw-step", "--t-end", "2")
    assert raw["ramps"] is False and raw["firmware"] is None
    assert raw["latency_s"] == lab.robot.latency and raw["options"]["latency"] is None
    assert cfg.firmware == LEGACY_FIRMWARE


@pytest.mark.parametrize("args, expected", [
    ([], dict(theta0=scenarios.TILT, setpoint=0.0, t_end=scenarios.T_END)),
    (["--setpoint", "0.05"], dict(theta0=0.0, setpoint=0.05)),
    (["--setpoint", "0.05", "--theta0", "2"], dict(theta0=2 * DEG, setpoint=0.05)),
    (["--scenario", "step"], dict(theta0=0.0, setpoint=scenarios.STEP)),
    (["--scenario", "disturbance"], dict(theta0=0.0, disturbance=scenarios.DISTURBANCE,
                                         disturbance_at=scenarios.DISTURBANCE_AT)),
    (["--scenario", "turn"], dict(theta0=0.0, yaw_setpoint=scenarios.TURN)),
    (["--scenario", "tilt", "--t-end", "1"], dict(theta0=scenarios.TILT, t_end=1.0)),
])
def test_command_defaults_are_the_reference_scenarios(capsys, args, expected):
    # (the runs are cut to 1 s unless the case is about t_end: the options are what counts)
    extra = [] if "t_end" in expected else ["--t-end", "1"]
    opts = _json(capsys, *args, *extra)["options"]
    for key, value in expected.items():
        assert_close(opts[key], value, rtol=1e-15, atol=0.0, what=key)


def test_command_text_states_latency_and_ramps(capsys):
    assert main(["simulate", "--t-end", "1", "--latency", "3.4 ms"]) == 0
    out = capsys.readouterr().out
    assert "latency 3.4 ms (given); set-points: ramped as the exported firmware does" in out
    assert main(["simulate", "--t-end", "1", "--raw-step", "--delay"]) == 0
    out = capsys.readouterr().out
    assert "latency 10 ms (one sample period, --delay); set-points: raw steps" in out


@pytest.mark.parametrize("args, expected", [
    (["--scenario", "spin"], "--scenario: I don't know the scenario 'spin'; I know: tilt,"
                             " step, disturbance, turn"),
    (["--delay", "--latency", "3 ms"], "--delay: is a latency of one sample period"),
    (["--latency", "200 ms"], "--latency: expected at most 10 sample periods"),
    (["--latency", "-1 ms"], "--latency: "),
])
def test_command_bad_latency_or_scenario_is_one_line(capsys, tmp_path, args, expected):
    target = tmp_path / "run.csv"
    code = main(["simulate", *args, "-o", str(target)])
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and expected in err, err
    assert len(err.strip().splitlines()) == 1 and not target.exists()
