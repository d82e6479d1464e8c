"""Robots with one IMU sensor: gyro only (the LEGO NXTway-GS) and accelerometer only.

The test robots are the lab robot with ``[imu.accelerometer]`` or ``[imu.gyroscope]``
removed.  The estimator is the complementary filter with the missing input at zero; the
oracles here are independent of balbot's own derivation:

* the gyro-only loop's estimator, read off the implemented loop's matrices, equals the
  leaky integrator ``T_c s / (T_c s + 1) * 1/s`` discretized per the method by scipy (the
  high-pass of the method times the rectangular gyro integration ``Ts z / (z - 1)``);
* the accelerometer-only one equals ``1 / (T_c s + 1)`` discretized by scipy, acting on the
  first-order accelerometer tilt written out from ``A``, ``B`` here;
* a constant gyro bias ``b`` leaves the tilt-estimate error ``b / omega_c`` of the
  continuous first-order leak (a drift ``d``: the slope ``d / omega_c``);
* ``design --ideal``'s margins are python-control's margins of the LQR loop built from
  python-control's own ZOH (and, with the latency, of the delayed ZOH built here with
  ``scipy.linalg.expm``);
* the generated C of a gyro-only robot has no accelerometer read once preprocessed, and
  equals the Python controller on the test vectors (whose accelerometer inputs are NaN).
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close, need
from fwtests import compare_outputs

from balbot_cli.cli.app import main
from balbot_cli.errors import ParameterError
from balbot_cli.robot.params import load_params, parse_params

ROOT = Path(__file__).resolve().parents[1]
LAB_TEXT = (ROOT / "balbot_cli" / "data" / "lab_robot.toml").read_text("utf-8")


def drop_table(text: str, table: str) -> str:
    """``text`` without the TOML table ``[table]`` (its header and its key lines)."""
    pattern = re.compile(r"^\[" + re.escape(table) + r"\][^\n]*\n(?:(?!\[)[^\n]*\n)*", re.M)
    out, n = pattern.subn("", text)
    assert n == 1, table
    return out


GYRO_ONLY = drop_table(LAB_TEXT, "imu.accelerometer")
ACCEL_ONLY = drop_table(LAB_TEXT, "imu.gyroscope")
NO_IMU = LAB_TEXT[:LAB_TEXT.index("[imu]")] + LAB_TEXT[LAB_TEXT.index("# --- controller"):]
VARIANTS = {"gyro": GYRO_ONLY, "accel": ACCEL_ONLY}


def _moved_forward(text: str, dx_mm: float = 5.0) -> str:
    """``text`` with the body parts moved forward: a robot that balances at a trim tilt."""
    for old in ('com = [0, 0, "80 mm"]', 'com = [0, 0, "44 mm"]',
                'com = [0, "52.1 mm", "-7 mm"]'):
        assert old in text
        text = text.replace(old, old.replace("[0,", f'["{dx_mm:g} mm",'))
    return text


#: a gyro-only robot with a trim: the missing accelerometer's tilt is the trim
GYRO_TRIM = _moved_forward(GYRO_ONLY)


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("sensors")
    out = {}
    for name, text in (*VARIANTS.items(), ("noimu", NO_IMU), ("gyro-trim", GYRO_TRIM)):
        path = folder / f"{name}.toml"
        path.write_text(text, "utf-8")
        out[name] = path
    return out


@pytest.fixture(scope="module")
def robots(files):
    return {name: load_params(path) for name, path in files.items()}


def _loop(params, *, order=None, method=None, fc=None, latency=0.0):
    from balbot_cli.design.stages import build_design, build_loop
    from balbot_cli.estimate.stage import FilterOptions, build_filter

    dr = build_design(params)
    filt = build_filter(params, FilterOptions(order=order, fc=fc, method=method),
                        ts=dr.design.Ts)
    return dr, filt, build_loop(dr, filt, latency=latency)


# --------------------------------------------------------------------------- schema
def test_the_variants_load_with_their_sensor_set(robots):
    assert robots["gyro"].robot.imu.sensors == "gyro"
    assert robots["gyro"].robot.imu.accelerometer is None
    assert robots["accel"].robot.imu.sensors == "accel"
    assert robots["accel"].robot.imu.gyroscope is None
    assert load_params().robot.imu.sensors == "both"


def test_the_variants_validate_against_the_schema_and_none_does_not():
    jsonschema = pytest.importorskip("jsonschema")
    import tomllib

    from balbot_cli.robot.params import json_schema

    validator = jsonschema.Draft202012Validator(json_schema())
    for text in VARIANTS.values():
        assert list(validator.iter_errors(tomllib.loads(text))) == []
    neither = tomllib.loads(drop_table(GYRO_ONLY, "imu.gyroscope"))
    assert list(validator.iter_errors(neither)) != []  # the schema says it too


def test_imu_without_a_sensor_is_one_keyed_line_naming_imu(tmp_path, capsys):
    text = drop_table(GYRO_ONLY, "imu.gyroscope")
    with pytest.raises(ParameterError) as exc:
        parse_params(text.encode())
    assert exc.value.key == "imu"
    path = tmp_path / "none.toml"
    path.write_text(text)
    assert main(["model", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "imu:" in err and "[imu.accelerometer]" in err


@pytest.mark.parametrize(("text", "edit", "key"), [
    (GYRO_ONLY, ('full_scale = "250 deg/s"', 'full_scale = "300 deg/s"'),
     "imu.gyroscope.full_scale"),
    (GYRO_ONLY, ('bandwidth = "98 Hz"', 'bandwidth = "97 Hz"'), "imu.gyroscope.bandwidth"),
    (ACCEL_ONLY, ("bits = 16", "bits = 12"), "imu.accelerometer.bits"),
    (ACCEL_ONLY, ('full_scale = "16 g0"', 'full_scale = "3 g0"'),
     "imu.accelerometer.full_scale"),
])
def test_a_chip_keeps_its_checks_for_the_sensor_given(text, edit, key):
    with pytest.raises(ParameterError) as exc:
        parse_params(text.replace(*edit, 1).encode())
    assert exc.value.key == key


def test_gyro_only_mpu6050_takes_its_low_pass_from_the_gyro_and_sets_up_both(robots):
    from balbot_cli.firmware.imu_chips import chip_config

    params = parse_params(GYRO_ONLY.replace('bandwidth = "98 Hz"', 'bandwidth = "42 Hz"',
                                            1).encode())
    imu = params.robot.imu
    assert imu.dlpf_cfg == 3  # MPU-6050 register map: DLPF_CFG 3 gives the gyro 42 Hz
    cfg = chip_config(imu)
    assert cfg.acc_full_scale_g == 16.0  # the accelerometer is set up, at its widest range
    assert any("not used" in n for n in cfg.write_notes)


# --------------------------------------------------------------------------- estimator
def _estimator(params):
    from balbot_cli.design.stages import build_design
    from balbot_cli.estimate.filters import Estimator
    from balbot_cli.estimate.stage import build_filter
    from balbot_cli.firmware.config import controller_config

    dr = build_design(params)
    cfg = controller_config(dr, build_filter(params, ts=dr.design.Ts))
    return Estimator(cfg.estimator), cfg


def test_gyro_only_estimator_is_a_leaky_integrator_that_never_reads_the_accelerometer(robots):
    from balbot_cli.estimate.filters import Measurements

    est, cfg = _estimator(robots["gyro"])
    tilt = cfg.estimator.filter
    nan = (math.nan,) * 3
    est.reset(0.0)
    w = 0.01  # rad/s, a constant rate (a bias): the leak holds the estimate at w Tc
    for _ in range(int(60 * tilt.Tc / tilt.Ts)):
        e = est.step(Measurements(0, 0, nan, (0.0, w, 0.0)))
    wc = 2.0 * math.pi * tilt.fc
    assert_close(e.theta, w / wc, rtol=1e-9, what="b / omega_c")


def test_accel_only_estimator_low_passes_the_accelerometer_and_never_reads_the_gyro(robots):
    from balbot_cli.estimate.filters import Measurements

    est, cfg = _estimator(robots["accel"])
    tilt = cfg.estimator.filter
    theta = 0.05
    f = (-9.81 * math.sin(theta), 0.0, 9.81 * math.cos(theta))
    est.reset(0.0)
    first = est.step(Measurements(0, 0, f, (math.nan,) * 3)).theta
    # one backward-Euler step of 1/(Tc s + 1) from rest at 0: (1 - p) theta
    assert_close(first, (1.0 - tilt.pole) * theta, rtol=1e-12, what="first step of H")
    for _ in range(int(40 * tilt.Tc / tilt.Ts)):
        e = est.step(Measurements(0, 0, f, (math.nan,) * 3))
    assert_close(e.theta, theta, rtol=1e-9, what="H(1) = 1")


# --------------------------------------------------------------------------- the loop
_SCIPY_METHOD = {"backward-euler": "backward_diff", "tustin": "bilinear", "zoh": "zoh"}
#: points on the unit circle (not too near z = 1, where the oracle's (z - 1)^n / (z - 1)
#: cancels in floating point)
_Z = np.exp(1j * np.array([1e-2, 0.05, 0.1, 0.5, 1.0, 2.0, 3.0]))


def _tf(num, den, z):
    return np.polyval(num, z) / np.polyval(den, z)


def _estimator_block(loop):
    """The estimator's states, and the row that receives this sample's tilt estimate."""
    lab = loop.labels
    est = [i for i, s in enumerate(lab) if s == "theta_acc_prev" or s.startswith("cf_s")]
    return est, lab.index("theta_hat[k-1]")


def _response(loop, est, out, b_in, d_in, z):
    a = loop.Phi[np.ix_(est, est)]
    c = loop.Phi[out, est]
    eye = np.eye(len(est))
    return np.array([c @ np.linalg.solve(zz * eye - a, b_in) + d_in for zz in z])


@pytest.mark.filterwarnings("ignore::balbot_cli.warnings.BalbotWarning")  # zoh's lost zeros
@pytest.mark.parametrize("order", [1, 2, 3])
@pytest.mark.parametrize("method", ["backward-euler", "tustin", "zoh"])
def test_gyro_only_loop_estimator_is_the_discretized_leaky_integrator(robots, order, method):
    """From the gyro rate (the plant's theta_dot) to the tilt estimate, read off the loop's
    matrices: the high-pass T_c^n s^n / (T_c s + 1)^n discretized per the method (scipy)
    times the rectangular integration Ts z / (z - 1) of the gyro; for order 1 the leaky
    integrator s/(s + wc) * 1/s.  Nothing else of the plant enters (no accelerometer)."""
    from scipy.signal import cont2discrete

    _, filt, loop = _loop(robots["gyro"], order=order, method=method)
    tilt = filt.tilt
    est, out = _estimator_block(loop)
    # no accelerometer: the estimator sees neither gamma, theta, gamma_dot nor the voltage
    for col in (0, 1, 2, loop.labels.index("u_held")):
        assert not loop.Phi[est, col].any() and loop.Phi[out, col] == 0.0
    tc, ts = tilt.Tc, tilt.Ts
    hp_num = np.zeros(order + 1)
    hp_num[0] = tc ** order
    hp_den = np.poly1d([tc, 1.0]) ** order
    num, den, _ = cont2discrete((hp_num, hp_den.coeffs), ts, method=_SCIPY_METHOD[method])
    oracle = _tf(np.ravel(num), den, _Z) * ts * _Z / (_Z - 1.0)
    got = _response(loop, est, out, loop.Phi[est, 3], loop.Phi[out, 3], _Z)
    assert_close(got, oracle, rtol=1e-7, what=f"order {order} {method}")


@pytest.mark.parametrize("method", ["backward-euler", "tustin", "zoh"])
def test_accel_only_loop_estimator_is_the_discretized_low_pass_of_the_accel_tilt(robots,
                                                                                  method):
    """The estimator of an accelerometer-only robot sees the plant only through the
    first-order accelerometer tilt theta - (r gamma'' + h theta'')/g (written out here from
    A, B), and from it to the estimate it is 1/(T_c s + 1) discretized per the method."""
    from scipy.signal import cont2discrete

    dr, filt, loop = _loop(robots["accel"], method=method)
    tilt, plant, lm = filt.tilt, dr.model.plant, dr.model.linear
    h = float(robots["accel"].robot.imu.position[2])
    a_x = np.array([0.0, 1.0, 0.0, 0.0]) - (plant.r * lm.A[2] + h * lm.A[3]) / plant.g
    a_u = -(plant.r * lm.B[2, 0] + h * lm.B[3, 0]) / plant.g
    est, out = _estimator_block(loop)
    i_u = loop.labels.index("u_held")
    b_in, d_in = loop.Phi[est, i_u] / a_u, loop.Phi[out, i_u] / a_u
    # the plant enters only through theta_acc (rank one in that direction)
    assert_close(loop.Phi[np.ix_(est, range(4))], np.outer(b_in, a_x), rtol=1e-9, atol=1e-12)
    assert_close(loop.Phi[out, :4], d_in * a_x, rtol=1e-9, atol=1e-12)
    num, den, _ = cont2discrete(([1.0], [tilt.Tc, 1.0]), tilt.Ts,
                                method=_SCIPY_METHOD[method])
    got = _response(loop, est, out, b_in, d_in, _Z)
    assert_close(got, _tf(np.ravel(num), den, _Z), rtol=1e-7, what=method)


def test_gyro_only_verdict_is_stable_inside_the_unit_circle_with_sane_margins(robots):
    from balbot_cli.design.stages import build_verdict

    params = robots["gyro"]
    for fc in (0.05, 0.1, 0.2):
        dr, filt, loop = _loop(params, fc=fc, latency=None)
        v = build_verdict(dr, filt)
        assert v.stable and v.estimator.sensors == "gyro"
        # the slow leak: near 1, never on it; the slowest pole is no faster than the filter's
        assert filt.tilt.pole - 1e-3 < v.spectral_radius < 1.0 - 1e-3
        m = v.margins
        assert 0.0 < m.gain_min < 1.0 < m.gain_max and 0.0 < m.phase_deg < 180.0
        assert 0.0 < m.disk_alpha < 2.0
    # a faster leak forgets the tilt too soon: unstable as implemented
    dr, filt, loop = _loop(params, fc=1.0, latency=None)
    assert not build_verdict(dr, filt).stable


def test_accel_only_lab_robot_is_unstable_as_implemented_at_every_crossover(robots):
    """Physics, not a refusal: the accelerometer alone sees the robot's own acceleration
    (its IMU sits 13.5 mm above the axle), and low-passing it lags."""
    from balbot_cli.design.stages import build_verdict

    for fc in (0.1, 1.0, 10.0):
        dr, filt, _ = _loop(robots["accel"], fc=fc, latency=None)
        v = build_verdict(dr, filt)
        assert not v.stable and "add a gyroscope" in v.advice()


def test_tilt_start_of_a_gyro_only_robot_is_the_set_point(robots):
    from balbot_cli.design.readiness import tilt_start

    dr, _, loop = _loop(robots["gyro"])
    plant = dr.model.plant
    xi = tilt_start(loop.labels, 0.1, dr.model.linear.A, wheel_radius=plant.r,
                    imu_height=0.0135, gravity=plant.g, sensors="gyro")
    lab = loop.labels
    assert xi[lab.index("theta")] == 0.1 and xi[lab.index("theta_acc_prev")] == 0.0
    assert xi[lab.index("theta_hat[k-1]")] == 0.0 and xi[lab.index("gamma_hat[k-1]")] == -0.1


# --------------------------------------------------------------------------- simulation
def _controller(params):
    from balbot_cli.design.stages import build_design
    from balbot_cli.estimate.stage import build_filter
    from balbot_cli.firmware.config import controller_config

    dr = build_design(params)
    filt = build_filter(params, ts=dr.design.Ts)
    return dr, filt, controller_config(dr, filt)


def test_a_constant_gyro_bias_leaves_the_estimate_off_by_bias_over_wc(robots):
    """Closed loop, nonlinear plant: the robot balances (true tilt 0) and the estimate
    settles at b / omega_c, the continuous leak's closed form; a drift d gives the slope
    d / omega_c of the estimate's error."""
    from balbot_cli.sim.simulate import SimOptions, simulate

    params = robots["gyro"]
    dr, filt, cfg = _controller(params)
    wc = 2.0 * math.pi * filt.tilt.fc
    b = 0.01
    res = simulate(cfg, dr.model.plant, params.robot,
                   SimOptions(theta0=0.0, gyro_bias=b, t_end=60.0, ideal_sensors=True,
                              quantize_pwm=False))
    err = res.x_hat[:, 1] - res.x[:, 1]
    assert not res.summary.fell
    assert_close(err[-1], b / wc, rtol=2e-3, what="b / omega_c")
    assert abs(res.x[-1, 1]) < 1e-3 * b / wc  # the true tilt is upright
    d = 1e-4  # rad/s^2
    res = simulate(cfg, dr.model.plant, params.robot,
                   SimOptions(theta0=0.0, gyro_drift=d, t_end=60.0, ideal_sensors=True,
                              quantize_pwm=False))
    err = res.x_hat[:, 1] - res.x[:, 1]
    late = res.t >= 40.0
    slope = np.polyfit(res.t[late], err[late], 1)[0]
    assert_close(slope, d / wc, rtol=2e-3, what="d / omega_c")


def test_gyro_only_robot_recovers_from_a_tilt_step(robots):
    from balbot_cli.firmware.config import firmware_config
    from balbot_cli.sim.simulate import SimOptions, simulate

    params = robots["gyro"]
    dr, _, cfg = _controller(params)
    from dataclasses import replace

    cfg = replace(cfg, firmware=firmware_config(dr, cfg))  # as flashed, with noise
    res = simulate(cfg, dr.model.plant, params.robot, SimOptions(theta0=math.radians(5.0),
                                                                 t_end=20.0))
    assert not res.summary.fell
    assert abs(res.x[-1, 1]) < math.radians(0.5)
    assert res.summary.settling_time is not None


def test_vectorized_engine_equals_simulate_for_a_gyro_only_robot(robots):
    from balbot_cli.sim.batch import BatchPlant, BatchSensors, noise_array, run_batch
    from balbot_cli.sim.simulate import SimOptions, sensor_model, simulate

    params = robots["gyro"]
    dr, _, cfg = _controller(params)
    plant = dr.model.plant
    opts = SimOptions(t_end=2.0, gyro_bias=0.01)
    n = int(round(opts.t_end / cfg.Ts)) + 1
    gens = [np.random.Generator(np.random.PCG64(s)) for s in (1, 2)]
    noise = noise_array(gens, n)
    sm = sensor_model(params.robot, plant)
    res = run_batch(cfg, BatchPlant.from_params(plant, 2), BatchSensors.uniform(sm, 2), opts,
                    noise=noise, latency=params.robot.latency)
    for j in range(2):
        ref = simulate(cfg, plant, params.robot, opts, noise=noise[:, j])
        assert_close(res.run(j)[1], ref.x, rtol=1e-12, atol=1e-12, what=f"run {j}")


# --------------------------------------------------------------------------- commands
_COMMANDS = {
    "model": [],
    "design": [],
    "filter": [],
    "simulate": [],
    "simulate-runs": ["--runs", "3", "--t-end", "3"],
    "robust": ["--runs", "4", "--t-end", "3"],
    "sweep": ["--r", "100,500"],
    "compare": ["--r", "100,500"],
    "export-gains": ["--force"],
    "export-controller": ["--force", "-o", "{tmp}/fw"],
    "verify": ["--engine", "mujoco", "--t-end", "3"],
}


def _run(command: str, extra: list[str], path: Path, tmp_path: Path) -> int:
    name = command.removesuffix("-runs")
    return main([name, str(path), *(a.replace("{tmp}", str(tmp_path)) for a in extra)])


@pytest.mark.parametrize("variant", sorted(VARIANTS))
@pytest.mark.parametrize("command", sorted(_COMMANDS))
def test_every_command_runs_on_a_one_sensor_robot(files, tmp_path, variant, command):
    if command == "verify":
        pytest.importorskip("mujoco")  # dev extra
    assert _run(command, _COMMANDS[command], files[variant], tmp_path) == 0


@pytest.mark.slow
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_report_runs_on_a_one_sensor_robot_and_says_so(files, variant):
    """The report of a one-sensor robot: every section and figure built and the page says
    which sensor is missing.  The library's report (`balbot report` is build_report,
    render_report and the writing: tests/test_report.py runs the command) with 2 s of
    simulation and 8 sampled robots, the same code on this robot's numbers; the figures
    are made, not written as SVG."""
    from balbot_cli.render.report import FIGURES, build_report, figure_makers, render_html

    report = build_report(load_params(files[variant]), t_end=2.0, robust_runs=8, tune=False)
    word = {"gyro": "Gyroscope only", "accel": "Accelerometer only"}[variant]
    assert word in render_html(report)
    makers = figure_makers(report)  # every figure made (tests/test_report.py writes them)
    assert all(makers[name]() is not None for name in FIGURES)


def test_design_and_filter_say_which_sensor_is_missing(files, capsys):
    assert main(["design", str(files["gyro"])]) == 0
    assert "estimator: gyroscope only (no accelerometer)" in capsys.readouterr().out
    assert main(["filter", str(files["accel"]), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["sensors"] == "accel"
    assert main(["design", str(files["accel"]), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["implemented"]["estimator"]["sensors"] == "accel"
    assert main(["design", "--json"]) == 0  # a robot with both: no "sensors" key, as before
    assert "sensors" not in json.loads(capsys.readouterr().out)["implemented"]["estimator"]


# --------------------------------------------------------------------------- firmware
@pytest.fixture(scope="module")
def exported(files, tmp_path_factory) -> dict[str, Path]:
    out = {}
    for name in (*VARIANTS, "gyro-trim"):
        folder = tmp_path_factory.mktemp(f"fw_{name}")
        assert main(["export-controller", str(files[name]), "-o", str(folder), "--force"]) == 0
        out[name] = folder
    return out


def test_gyro_only_header_has_no_accelerometer_constant(exported):
    from balbot_cli.firmware.c_source import _ACC_MACROS

    header = (exported["gyro"] / "balbot_gains.h").read_text()
    defined = set(re.findall(r"^(?:#define|static const float) (BALBOT_\w+)", header, re.M))
    assert "BALBOT_NO_ACCEL" in defined and "BALBOT_GYRO_MAX_BITS" in defined
    assert not defined & _ACC_MACROS
    lab = ROOT / "tests" / "golden" / "lab_robot_gains.h"  # the check can fail
    assert _ACC_MACROS <= set(re.findall(r"^(?:#define|static const float) (BALBOT_\w+)",
                                         lab.read_text(), re.M))
    accel = (exported["accel"] / "balbot_gains.h").read_text()
    assert "#define BALBOT_NO_GYRO 1" in accel and "BALBOT_GYRO_MAX_BITS" not in accel


def _preprocessed_step(folder: Path) -> str:
    done = subprocess.run(["gcc", "-std=c99", "-E", "-P", "-I", str(folder),
                           str(folder / "balbot_controller.c")], capture_output=True, text=True,
                          check=True)
    text = done.stdout
    return text[text.index("balbot_arming("):]  # the helpers' and the step's code


def test_gyro_only_c_step_reads_no_accelerometer(exported, tmp_path):
    need("gcc")
    step = _preprocessed_step(exported["gyro"])
    assert "->acc" not in step and "acc[" not in step
    assert "->gyro" in step
    step = _preprocessed_step(exported["accel"])
    assert "->gyro" not in step and "->acc" in step
    assert main(["export-controller", "-o", str(tmp_path)]) == 0  # the lab robot reads both
    step = _preprocessed_step(tmp_path)
    assert "->acc" in step and "->gyro" in step


@pytest.mark.parametrize("variant", [*sorted(VARIANTS), "gyro-trim"])
def test_c_equals_python_on_the_vectors_of_a_one_sensor_robot(exported, robots, variant):
    need("gcc")
    sys.path.insert(0, str(ROOT / "tools"))
    import firmware as fw

    if variant == "gyro-trim":  # the accelerometer's stand-in is BALBOT_THETA_TRIM
        header = (exported[variant] / "balbot_gains.h").read_text()
        assert "#define BALBOT_HAS_TRIM 1" in header and "TRIM_ACC" not in header
        assert robots[variant].robot.imu.sensors == "gyro"
    vectors = fw.load_vectors(exported[variant])
    missing = "gyro" if variant == "accel" else "acc"
    for s in vectors["samples"]:  # the missing sensor's inputs are NaN: never read
        assert s["in"][missing] == ["nan"] * 3
    out = [s["out"] for s in vectors["samples"]]
    faults = 0
    for o in out:
        faults |= o["fault"]
    assert faults == 1 | 2 | 4 | 8 | 16 and {o["mode"] for o in out} == {0, 1, 2}
    rows = fw.replay_host(exported[variant], vectors)
    compare_outputs(rows, vectors, robots[variant].robot.battery.voltage)


def test_json_export_states_the_sensor_set(files, capsys):
    assert main(["export-gains", str(files["gyro"]), "--format", "json", "--force"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["sensors"]["accelerometer"] is False and doc["sensors"]["gyroscope"] is True
    assert main(["export-gains", "--format", "json"]) == 0
    assert "sensors" not in json.loads(capsys.readouterr().out)


# --------------------------------------------------------------------------- design --ideal
def test_model_and_design_ideal_need_no_imu(files):
    assert main(["model", str(files["noimu"])]) == 0
    assert main(["design", "--ideal", str(files["noimu"])]) == 0


def test_design_without_imu_is_one_line_naming_imu_and_ideal(files, capsys):
    assert main(["design", str(files["noimu"])]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "imu: missing" in err and "--ideal" in err


def test_design_ideal_refuses_the_estimator_options(capsys):
    assert main(["design", "--ideal", "--fc", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--ideal" in err and "--fc" in err


def _lqr_loop(params, ts, K, Ki, latency):
    """The LQR loop [x_I, x, (u[k-1])] built here: python-control's ZOH without a latency,
    the delayed ZOH of scipy.linalg.expm with one (the duty lands ``latency`` after t_k)."""
    import control
    import scipy.linalg as sla

    from balbot_cli.robot.model import build_model

    lm = build_model(params).linear
    A, B = lm.A, lm.B
    if latency == 0.0:
        sysd = control.c2d(control.ss(A, B, np.eye(4), 0), ts, "zoh")
        pe = np.block([[np.ones((1, 1)), np.array([[1.0, 0, 0, 0]])],
                       [np.zeros((4, 1)), sysd.A]])
        ge = np.vstack([[[0.0]], sysd.B])
        ke = np.concatenate([[Ki], K])[None]
        return control.ss(pe, ge, ke, 0, ts), pe - ge @ ke

    def zoh(t):
        m = np.zeros((5, 5))
        m[:4, :4], m[:4, 4:] = A, B
        e = sla.expm(m * t)
        return e[:4, :4], e[:4, 4:]

    phi, _ = zoh(ts)
    phi_late, g0 = zoh(ts - latency)
    g1 = phi_late @ zoh(latency)[1]
    pl, gl, kl = np.zeros((6, 6)), np.zeros((6, 1)), np.zeros((1, 6))
    pl[0, 0] = pl[0, 1] = 1.0
    pl[1:5, 1:5], pl[1:5, 5:] = phi, g1
    gl[1:5], gl[5, 0] = g0, 1.0
    kl[0, 0], kl[0, 1:5] = Ki, K
    return control.ss(pl, gl, kl, 0, ts), pl - gl @ kl


@pytest.mark.parametrize("latency", [["--latency", "0"], []])
def test_design_ideal_margins_equal_python_controls(files, robots, capsys, latency):
    """Without a latency the LQR margins (design's own "margins" too); with the file's
    latency those of the delayed loop.  python-control's margin() on the loop's frequency
    response gives the lower gain margin and the phase margin; the upper gain margin is
    -1/L(-1) (the Nyquist frequency, where L is real); the disk margin alpha =
    1 / max |(S - T)/2| on a dense grid."""
    control = pytest.importorskip("control")

    assert main(["design", "--ideal", "--json", str(files["noimu"]), *latency]) == 0
    data = json.loads(capsys.readouterr().out)
    ideal = data["ideal"]
    lat = ideal["latency_s"]
    assert (lat == 0.0) == bool(latency) and ideal["estimator"] is None
    ts, K, Ki = data["Ts"], np.array(data["K"]), float(data["Ki"])
    L, closed = _lqr_loop(robots["noimu"], ts, K, Ki, lat)
    w = np.geomspace(1e-3, 0.9999 * math.pi / ts, 4000)
    gm, pm, _, _ = control.margin(control.frd(L, w))
    l_nyq = complex(np.squeeze(L(-1.0)))
    assert abs(l_nyq.imag) < 1e-12 and l_nyq.real < 0.0
    from scipy.optimize import minimize_scalar

    def half_s_minus_t(wt):  # |(S - T)/2| = |(1 - L)/(1 + L)| / 2 at z = e^{j wt}
        z = np.exp(1j * np.atleast_1d(wt))[:, None, None]
        lz = (L.C @ np.linalg.solve(z * np.eye(L.A.shape[0]) - L.A, L.B))[:, 0, 0]
        return np.abs((1.0 - lz) / (1.0 + lz)) / 2.0

    grid = np.linspace(1e-4, math.pi, 20_001)
    i = int(np.argmax(half_s_minus_t(grid)))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    best = minimize_scalar(lambda wt: -half_s_minus_t(wt)[0], bounds=(lo, hi),
                           method="bounded", options={"xatol": 1e-12})
    alpha = 1.0 / max(half_s_minus_t(grid).max(), -best.fun)
    m = ideal["margins"]
    assert_close(m["gain_min"], gm, rtol=1e-6, what="lower gain margin")
    assert_close(m["gain_max"], -1.0 / l_nyq.real, rtol=1e-9, what="upper gain margin")
    assert_close(m["phase_deg"], pm, rtol=1e-6, what="phase margin")
    assert_close(m["disk"]["alpha"], alpha, rtol=1e-6, what="disk margin")
    assert_close(ideal["spectral_radius"], max(abs(np.linalg.eigvals(closed))), rtol=1e-9)
    if lat == 0.0:  # the LQR margins themselves
        for key in ("gain_min", "gain_max", "phase_deg"):
            assert_close(m[key], data["margins"][key], rtol=1e-9, what=key)


def test_api_design_ideal_needs_no_imu_and_refuses_without_it(files):
    from balbot_cli import api

    d = api.design(files["noimu"], ideal=True, latency=0.0)
    assert d.filter is None and d.verdict.estimator is None and d.verdict.stable
    assert_close(d.verdict.margins.gain_min, d.design.margins.gain_min, rtol=1e-9)
    with pytest.raises(ParameterError) as exc:
        api.design(files["noimu"])
    assert exc.value.key == "imu" and "ideal=True" in str(exc.value)
    assert api.design(files["gyro"]).filter.tilt.sensors == "gyro"
