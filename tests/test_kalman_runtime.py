"""The Kalman filter at run time: the controller's estimator (balbot_cli/estimate/kalman.py,
``KalmanEstimator``), the simulator's scalar and vectorized engines, MuJoCo, the commands.

Oracles: the loop the verdict judges (balbot_cli/design/kalman_loop.py, itself checked in
tests/test_kalman.py against the plant, the sensors and the filter stepped by hand), stepped
here from the simulator's start; the scalar simulator for the vectorized engine, run by run
with the same noise; a gyro bias injected into the simulated sensor (the truth the filter's
bias state must find) against the complementary filter's closed-form steady error
``b / (2 pi fc)``; MuJoCo, an independent engine, for the nonlinear closed loop.
"""

from __future__ import annotations

import copy
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from balbot_cli.design.kalman_loop import build_kalman_loop
from balbot_cli.design.stages import build_design
from balbot_cli.estimate.filters import Measurements
from balbot_cli.estimate.stage import build_filter
from balbot_cli.firmware.config import controller_config
from balbot_cli.firmware.controller import Controller
from balbot_cli.robot.params import load_params
from balbot_cli.robot.tolerance import run_streams, sample
from balbot_cli.sim.batch import BatchPlant, BatchSensors, noise_array, pitch_mounting, run_batch
from balbot_cli.sim.robust import plants_from_samples, prepare
from balbot_cli.sim.simulate import PlantDynamics, SimOptions, measure, sensor_model, simulate

PARAMS = Path(__file__).resolve().parents[1] / "params"
PRESETS = {"lab": PARAMS / "lab_robot.toml", "balboa": PARAMS / "balboa_32u4.toml"}


def kalman_file(folder: Path, robot: str, kind: str = "kalman") -> Path:
    """The preset with ``[estimator] kind = ...`` (nothing else changed)."""
    text = PRESETS[robot].read_text("utf-8")
    assert text.count("\n[estimator]\n") == 1
    path = folder / f"{robot}_{kind}.toml"
    path.write_text(text.replace("\n[estimator]\n", f'\n[estimator]\nkind = "{kind}"\n'),
                    "utf-8")
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("kalman_runtime")
    return {robot: kalman_file(folder, robot) for robot in PRESETS}


def _setup(path: Path):
    params = load_params(path)
    dr = build_design(params)
    filt = build_filter(params, ts=dr.design.Ts)
    return params, dr, filt, controller_config(dr, filt)


@pytest.mark.parametrize("robot", sorted(PRESETS))
def test_the_simulated_controller_is_the_loop_the_verdict_judged(files, robot):
    """On the linear plant with ideal sensors and no PWM quantization, the controller with
    the Kalman filter (the simulator's, which runs ``Controller.step``) follows the
    closed loop of ``kalman_loop`` (the matrices the margins and the readiness are computed
    from) from the same start: the filter at the first sample's accelerometer tilt, at rest,
    gamma at the encoders.  Both presets: no latency's whole sample (lab) and one (Balboa)."""
    params, dr, _, cfg = _setup(files[robot])
    assert cfg.kalman is not None
    th0 = 1e-4  # small: the accelerometer's sin/cos are linear to 2e-9 of the reading
    opts = SimOptions(theta0=th0, ideal_sensors=True, quantize_pwm=False,
                      plant_model="linear", t_end=3.0, substeps=40)
    sim = simulate(cfg, dr.model.plant, params.robot, opts)
    assert not sim.summary.fell

    loop = build_kalman_loop(dr, remembers_input=True)
    closed = loop.Phi - loop.Gamma @ loop.K
    # the simulator's start: the tilt filter reset to the accelerometer's tilt of the first
    # sample (the robot at rest but already accelerating: it reads less than th0)
    x0 = (0.0, th0, 0.0, 0.0)
    gdd, tdd = PlantDynamics(dr.model.plant, linear=True).accel(th0, 0.0, 0.0, 0.0, 0.0)
    meas = measure(sensor_model(params.robot, dr.model.plant), x0, gdd, tdd, 0.0, None,
                   gyro_bias=0.0, gyro_drift=0.0, psi=0.0)
    f_body = np.asarray(params.robot.imu.mounting, float).T @ np.asarray(meas.acc)  # R_sb^T
    tilt = math.atan2(-f_body[0], f_body[2])
    assert 0.5 * th0 < tilt < th0
    xi = np.zeros(len(loop.labels))
    xi[1] = th0
    xi[loop.labels.index("theta_hat[k|k-1]")] = tilt
    xi[loop.labels.index("gamma_hat[k|k-1]")] = tilt - th0  # the encoders: gamma - theta
    theta, u = [], []
    for _ in range(sim.t.size):
        theta.append(xi[1])
        u.append(-float((loop.K @ xi)[0]))
        xi = closed @ xi
    theta, u = np.array(theta), np.array(u)
    assert np.max(np.abs(sim.x[:, 1] - theta)) <= 1e-7 * th0
    assert np.max(np.abs(sim.u_cmd - u)) <= 1e-7 * np.max(np.abs(u))
    assert sim.estimator == "kalman"


@pytest.mark.parametrize("robot, seed", [("lab", 5), ("balboa", 11)])
def test_vectorized_engine_equals_the_scalar_one_run_by_run(files, robot, seed):
    """Perturbed robots, noisy quantized sensors: the vectorized engine's Kalman filter (one
    array over the runs) gives each run's series of the scalar simulator fed the same noise."""
    params = load_params(files[robot])
    setup = prepare(params, seed=seed)
    assert setup.cfg.kalman is not None
    runs = range(4)
    smp = sample(setup.parameters, seed, runs)
    plants = plants_from_samples(params.robot, smp)
    opts = SimOptions(t_end=2.0, setpoint=0.05)
    n = round(2.0 / float(setup.cfg.Ts)) + 1
    noise = noise_array([run_streams(seed, i)[1] for i in runs], n)
    mounting = pitch_mounting(params.robot.imu.mounting, smp.column("imu_pitch"))
    sens = BatchSensors(model=sensor_model(params.robot, plants[0]), mounting=mounting,
                        r=np.array([p.r for p in plants]), gyro_bias=smp.column("gyro_bias"))
    res = run_batch(setup.cfg, BatchPlant.from_params(plants), sens, opts,
                    v_bus=smp.column("battery"), noise=noise, latency=params.robot.latency)
    for j in runs:
        sm = replace(sensor_model(params.robot, plants[j]),
                     mounting=tuple(tuple(float(v) for v in row) for row in mounting[j]))
        o = replace(opts, gyro_bias=float(smp.column("gyro_bias")[j]))
        ref = simulate(setup.cfg, plants[j], params.robot, o, noise=noise[:, j],
                       v_bus=float(smp.column("battery")[j]), sensors=sm)
        _, x = res.run(j)
        assert x.shape == ref.x.shape
        assert np.max(np.abs(x - ref.x)) <= 1e-10 * max(1.0, float(np.max(np.abs(ref.x))))


@pytest.mark.slow
@pytest.mark.parametrize("robot", sorted(PRESETS))
def test_the_filter_finds_a_gyro_bias_the_complementary_filter_leaves(tmp_path, files, robot):
    """A gyro bias of 1 deg/s in the simulated sensor: the complementary filter (order 1,
    the preset's) leaves the closed-form steady tilt error ``b / (2 pi fc)``; the Kalman
    filter's bias state takes it up, and its tilt error after 20 s is under 5 % of that."""
    b = math.radians(1.0)
    opts = SimOptions(theta0=0.0, gyro_bias=b, t_end=25.0)

    def steady_error(path: Path) -> float:
        params, dr, _, cfg = _setup(path)
        sim = simulate(cfg, dr.model.plant, params.robot, opts)
        assert not sim.summary.fell
        late = sim.t >= 20.0
        return float(np.mean(sim.x_hat[late, 1] - sim.x[late, 1]))

    comp = kalman_file(tmp_path, robot, kind="complementary")
    params = load_params(comp)
    assert params.robot.estimator.order == 1
    closed_form = b / (2.0 * math.pi * float(params.robot.estimator.crossover))
    assert steady_error(comp) == pytest.approx(closed_form, rel=0.05)
    assert abs(steady_error(files[robot])) < 0.05 * closed_form


def test_a_rejected_sample_is_the_prediction(files):
    """The controller drops a sample it rejects (a NaN reading): the filter then predicts
    across it, which is what a correction by a measurement that agrees with the prediction
    gives (zero innovation), and the next good sample corrects as usual."""
    params, dr, _, cfg = _setup(files["lab"])
    cfg = replace(cfg, firmware=replace(cfg.firmware, sensor_checks=True))
    ctrl = Controller(cfg)
    est = ctrl.estimator
    model = cfg.kalman.model
    good = Measurements.aligned(0, 0, 0.0, float(dr.model.plant.g), 0.0)
    ctrl.reset(0.01)
    ctrl.arm_now(good)
    for _ in range(5):
        ctrl.step(good)
    prior = est.prior.copy()
    # the reading the prediction expects: y = C prior + D u[k-1-d], made raw again
    y = model.C @ prior + model.D[:, 0] * est.u_hist[model.whole]
    counts = (y[0] - cfg.theta_trim) / (2.0 * math.pi / (cfg.estimator.counts_per_rev
                                                         * cfg.estimator.gear_ratio))
    agree = Measurements.aligned(counts, counts, y[2] + model.f_trim[0],
                                 y[3] + model.f_trim[1], y[1])
    twin = copy.deepcopy(ctrl)
    bad = Measurements.aligned(0, 0, math.nan, float(dr.model.plant.g), 0.0)
    ctrl.step(bad)
    twin.step(agree)
    assert np.allclose(est.post, prior, rtol=0.0, atol=0.0)
    assert np.allclose(twin.estimator.post, prior, rtol=1e-9, atol=1e-12)


def test_commands_run_the_kalman_filter_and_say_so(files, tmp_path, capsys):
    """`simulate` (text and JSON) and `robust` run the Kalman filter and say so (a
    complementary robot's JSON has no "estimator" key, as before); the C exports write the
    Kalman filter's firmware (BALBOT_KALMAN: tests/test_kalman_firmware.py checks it against
    the Python controller)."""
    import json

    from balbot_cli.cli.app import main

    path = str(files["lab"])
    assert main(["simulate", path, "--t-end", "3"]) == 0
    out = capsys.readouterr().out
    assert 'estimator: the steady-state Kalman filter ([estimator] kind = "kalman"' in out
    assert main(["simulate", path, "--t-end", "3", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["estimator"] == "kalman" and not got["fell"]
    assert main(["simulate", str(PRESETS["lab"]), "--t-end", "3", "--json"]) == 0
    assert "estimator" not in json.loads(capsys.readouterr().out)
    assert main(["robust", path, "--runs", "6", "--json"]) == 0
    rob = json.loads(capsys.readouterr().out)
    assert rob["runs"] == 6

    out_dir = tmp_path / "out"
    assert main(["export-controller", path, "-o", str(out_dir)]) == 0
    header = (out_dir / "balbot_gains.h").read_text("utf-8")
    assert "#define BALBOT_KALMAN 1" in header and "BALBOT_CF_DEN" not in header
    err = capsys.readouterr().err  # the lab file states the complementary filter's cycles
    assert "balbot: warning: " in err and "timing.controller_cycles: 11000 cycles" in err


@pytest.mark.slow
@pytest.mark.parametrize("robot, tol_deg", [("lab", 0.05), ("balboa", 0.1)])
def test_mujoco_keeps_the_kalman_robot_up_close_to_balbots_simulator(files, robot, tol_deg):
    """MuJoCo (an independent engine) runs the controller with the Kalman filter: the tilt
    recovery and the position step stay up in both engines and agree in tilt to a few
    hundredths of a degree rms."""
    pytest.importorskip("mujoco")
    from balbot_cli.sim.verify import VerifyOptions, run_verify

    res = run_verify(load_params(files[robot]), opts=VerifyOptions(scenarios=("tilt", "step"),
                                                                   t_end=5.0))
    assert res.estimator == "kalman"
    for s in res.scenarios:
        assert not s.mujoco.fell and not s.balbot.fell, s.name
        assert math.degrees(s.agreement.theta_rms) < tol_deg, (s.name, s.agreement)


def test_compare_judges_and_steps_each_design_with_the_kalman_filter(files, capsys):
    """`balbot compare` of a Kalman robot: each entry's verdict is the Kalman loop's
    (kalman_verdict of the same design, computed here) and its step ran the Kalman filter."""
    import json

    from balbot_cli.analysis.compare import build_comparison
    from balbot_cli.cli.app import main
    from balbot_cli.design.kalman_loop import kalman_verdict
    from balbot_cli.design.stages import DesignOptions

    params = load_params(files["lab"])
    comp = build_comparison(params, r_values=(300.0, 3000.0), t_end=4.0)
    for e, r in zip(comp.entries, (300.0, 3000.0), strict=True):
        want = kalman_verdict(build_design(params, DesignOptions(r=r)))
        assert e.verdict.estimator.method == "kalman"
        assert e.verdict.margins.phase_deg == pytest.approx(want.margins.phase_deg, rel=1e-9)
        assert e.verdict.margins.disk_alpha == pytest.approx(want.margins.disk_alpha, rel=1e-9)
        assert e.step.estimator == "kalman" and not e.step.summary.fell
    assert main(["compare", str(files["lab"]), "--r", "300,3000", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert all(d["implemented"]["estimator"]["method"] == "kalman"
               for d in got["entries"]), got.keys()


def test_what_has_only_the_complementary_filter_refuses_it_in_the_library(files):
    """Not only the command line: the library's report, sweep and tuning page refuse a Kalman
    robot with the same keyed error (an API user cannot get the complementary filter's
    report or sweep under a Kalman verdict)."""
    from balbot_cli.analysis.tune import tune_space
    from balbot_cli.design.sweep import Sweep, plan_sweep
    from balbot_cli.errors import ParameterError
    from balbot_cli.render.report import build_report

    params = load_params(files["lab"])
    for call in (lambda: build_report(params),
                 lambda: plan_sweep(params, Sweep(grids={"r": (100.0, 1000.0)})),
                 lambda: tune_space(params, {"r": "100,1000"})):
        with pytest.raises(ParameterError, match='estimator.kind: "kalman" runs in') as info:
            call()
        assert info.value.key == "estimator.kind"


def test_exporting_a_kalman_file_with_the_complementary_filters_cycles_is_warned(files,
                                                                               tmp_path):
    """The Kalman filter's sketch step takes ~21,700 cycles on an ATmega32U4 (measured in
    tests/test_kalman_firmware.py), the complementary filter's 11,000: exporting a Kalman
    file on a 16 MHz clock that still states 11,000 warns that the verdict's latency was
    0.67 ms short; one that states the Kalman step, or a complementary file, does not."""
    import warnings

    from balbot_cli import api
    from balbot_cli.robot.params import KALMAN_AVR_CYCLES, kalman_timing_warning
    from balbot_cli.warnings import BalbotWarning

    kal = load_params(files["lab"]).robot
    assert kal.timing.controller_cycles == 11_000 and kal.timing.clock == 16e6
    message = kalman_timing_warning(kal)
    assert message is not None and "0.67 ms" in message
    with pytest.warns(BalbotWarning, match="0.67 ms longer"):
        api.export_c(api.design(api.load_robot(files["lab"])))
    text = files["lab"].read_text("utf-8").replace("controller_cycles = 11000",
                                                   f"controller_cycles = {KALMAN_AVR_CYCLES}")
    assert text != files["lab"].read_text("utf-8")
    stated = tmp_path / "stated.toml"
    stated.write_text(text, "utf-8")
    assert kalman_timing_warning(load_params(stated).robot) is None
    assert kalman_timing_warning(load_params(PRESETS["lab"]).robot) is None
    with warnings.catch_warnings():
        warnings.simplefilter("error", BalbotWarning)
        api.export_c(api.design(api.load_robot(stated)))
