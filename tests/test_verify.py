"""`balbot verify --engine mujoco`: balbot's controller closed loop in the 3D MuJoCo model.

MuJoCo's 3D model (balbot_cli/sim/mjcf.py, ``planar=False``) has a free chassis and wheels in
frictional point contact with a floor: nothing in it is balbot's planar model.  Checked:

* the exact (hard no-slip) accelerations of the 3D model equal balbot's nonlinear planar
  ones at random tilted states, and its linearization balbot's A, B (pitch) and the yaw
  model's to 1e-6 (central differences, h = 1e-6; neither the contact's softness nor the
  integrator enter: mjcf.rolling_qacc);
* closed loops (RK4 at 1 ms, soft contact: solref 4 ms, solimp 0.99/0.999/1 mm, elliptic
  cones, impratio 10, mu = 1, the tyre calibrated to rest at r) agree with balbot's
  simulator within the tolerances stated per test (sources of the residual: PWM duty
  rounding, which turns small differences into different codes; contact creep and
  compliance; the gear coupling's softness);
* the traction check of the yaw design predicts MuJoCo's wheel slip;
* the command: text, --json, --plot, bad options.
"""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest
import robots
from conftest import assert_close
from test_mujoco import random_states, second_robot_text

from balbot_cli.cli.app import main
from balbot_cli.errors import OptionError
from balbot_cli.robot.model import build_model
from balbot_cli.robot.plant import state_derivative
from balbot_cli.sim import mjcf, verify

DEG = math.pi / 180


@pytest.fixture(scope="module")
def balboa(tmp_path_factory):
    return robots.load(robots.BALBOA, tmp_path_factory, "balboa")


@pytest.fixture(scope="module", params=["lab", "second", "balboa"])
def robot3d(request, lab, balboa, tmp_path_factory):
    params = {"lab": lambda: lab, "balboa": lambda: balboa,
              "second": lambda: robots.load(second_robot_text(), tmp_path_factory, "second")
              }[request.param]()
    return build_model(params)


@pytest.fixture(scope="module")
def lab_verify(lab):
    return verify.run_verify(lab)


# --------------------------------------------------------------------------- the 3D model
def test_3d_mjcf_is_deterministic_and_holds_the_mass(lab_model):
    robot = lab_model.params.robot
    xml = mjcf.robot_mjcf(robot, planar=False)
    assert xml == mjcf.robot_mjcf(robot, lab_model.bodies, lab_model.plant, planar=False)
    model, _ = mjcf.compile_model(xml)
    total = sum(p.mass * (2 if p.mirror else 1) for p in robot.body) + 2 * (
        robot.wheel.mass + robot.rotor.mass)
    assert_close(model.body_subtreemass[0], total, rtol=1e-14, what="total mass")
    # free joint (7 qpos, 6 dof) + 2 wheels + 2 rotors; 2 gear couplings, no rolling tendons
    assert (model.nq, model.nv, model.nu, model.neq, model.ntendon) == (11, 10, 2, 2, 0)


def test_calibrated_tyre_rests_with_the_axle_at_r(lab_model):
    robot, p = lab_model.params.robot, lab_model.plant
    contact = mjcf.calibrated_contact(robot, lab_model.bodies, p)
    assert 1e-5 < contact.tyre_offset < 1e-3  # MuJoCo's soft contact sinks ~0.1 mm
    model, data = mjcf.compile_model(mjcf.robot_mjcf(robot, planar=False, contact=contact))
    smap = mjcf.spatial_map(model, p)
    assert_close(mjcf.rest_height(model, data, smap), p.r, rtol=1e-6, what="rest height")


def _exact(model, data, smap, **state):
    u = state.pop("u", (0.0, 0.0))
    mjcf.set_spatial_state(model, data, smap, u=u, **state)
    mujoco.mj_forward(model, data)
    mjcf.rolling_friction(model, data, smap)
    mujoco.mj_forward(model, data)
    return mjcf.rolling_qacc(model, data, smap)


def test_rolling_accelerations_are_balbots_nonlinear_dynamics(robot3d):
    res = robot3d
    p = res.plant
    model, data = mjcf.compile_model(mjcf.robot_mjcf(res.params.robot, res.bodies, p,
                                                     planar=False))
    smap = mjcf.spatial_map(model, p)
    x, u = random_states(7, 40)
    worst = 0.0
    for xi, ui in zip(x, u, strict=True):
        qa = _exact(model, data, smap, gamma=xi[0], theta=xi[1], gamma_dot=xi[2],
                    theta_dot=xi[3], u=(ui, ui))
        got = np.array([qa[0] / p.r, qa[4]])  # at psi = 0 the axle moves along world x
        ref = state_derivative(p, xi, ui)[2:]
        worst = max(worst, np.abs(got - ref).max() / np.abs(ref).max())
    assert worst < 1e-9, worst


def test_linearizations_agree_to_1e_6(robot3d):
    res = robot3d
    from balbot_cli.robot.yaw import yaw_model

    lin = verify.linearization_check(res.params.robot, res.bodies, res.plant, res.linear,
                                     yaw_model(res.params.robot, res.bodies, res.plant))
    for name in ("rel_A", "rel_B", "rel_A_yaw", "rel_B_yaw"):
        assert getattr(lin, name) < 1e-6, (name, getattr(lin, name))
    # structure: gamma has no stiffness, psi neither
    assert np.abs(lin.A_mujoco[2:, 0]).max() < 1e-6 * np.abs(lin.A_balbot).max()
    assert abs(lin.A_yaw_mujoco[1, 0]) < 1e-6 * abs(lin.A_yaw_balbot[1, 1])


# --------------------------------------------------------------------------- closed loops
def _scenario(result, name):
    return next(s for s in result.scenarios if s.name == name)


def test_lab_closed_loops_agree(lab_verify, lab):
    """Tolerances: about four times the residual seen at 1 ms and 0.25 ms steps and with
    the contact 10x stiffer (the residual changed by < 20 % across those): tilt (5 deg):
    theta 1e-3 rad, position 1 mm; step (the catalogue's, ramped; set when it was 0.2 m and
    saturating at the start): theta 3e-3 rad, position 3 mm; turn (90 deg): psi 0.025 rad
    (half of it is the PWM rounding, which the linear yaw loop does not have), theta 1e-3
    rad.  Both engines with the lab robot's [timing] latency."""
    from balbot_cli.design import scenarios

    assert lab_verify.latency == pytest.approx(lab.robot.latency, rel=1e-15)
    assert lab_verify.latency > 0
    tilt, step, turn = (_scenario(lab_verify, n) for n in ("tilt", "step", "turn"))
    n = round(scenarios.T_END / 0.01) + 1
    for s in (tilt, step, turn):
        assert not s.mujoco.fell and not s.balbot.fell
        assert s.agreement.samples == n
        assert s.mujoco.slip_position < 1e-3 and s.mujoco.slip_heading < 0.5 * DEG
    assert tilt.agreement.theta_max < 1e-3 and tilt.agreement.position_max < 1e-3
    assert step.agreement.theta_max < 3e-3 and step.agreement.position_max < 3e-3
    assert turn.agreement.psi_max < 0.025 and turn.agreement.theta_max < 1e-3
    # the runs go somewhere: the step reaches its set-point, the turn its heading
    assert lab_verify.options.setpoint == scenarios.STEP
    assert abs(step.mujoco.position[-1] - scenarios.STEP) < 0.01
    assert abs(turn.mujoco.psi[-1] - math.pi / 2) < 0.15
    # with 0 V until the first duty lands (the latency) the robot leans a little further
    assert 5 * DEG <= max(abs(tilt.mujoco.theta)) < 5.1 * DEG


def test_lab_interaction_and_yaw_pi(lab_verify):
    it = lab_verify.interaction
    assert it.ok and not it.slips
    turn = _scenario(lab_verify, "turn")
    # the turn's peak differential voltage in MuJoCo is the yaw loop's (common mode ~0)
    peak = float(np.max(np.abs(turn.mujoco.u_r - turn.mujoco.u_l) / 2))
    assert abs(peak - it.yaw_peak) < 0.05  # PWM step 11.1 V / 255 = 0.044 V


def test_balboa_like_closed_loops_agree(balboa):
    """The Balboa-like robot with gentle scenarios (its wheels carry only 1.6 N each):
    theta 2e-3 rad, position 1 mm, psi 0.01 rad."""
    r = verify.run_verify(balboa, opts=verify.VerifyOptions(setpoint=0.05, turn=20 * DEG,
                                                            t_end=3.0))
    for s in r.scenarios:
        a = s.agreement
        assert not s.mujoco.fell
        assert a.theta_max < 2e-3 and a.position_max < 1e-3 and a.psi_max < 0.01, (s.name, a)


def test_traction_check_predicts_mujocos_wheel_slip(balboa):
    """Balboa-like, 90 deg turn with the lab's kp = 3.3: the yaw loop asks ~6 N of ground
    force per wheel, friction gives 1.6 N: the check says slip, and in MuJoCo the wheels'
    odometry runs ahead of the heading by degrees.  With mu = 5 (limit 8 N) neither."""
    slip = verify.run_verify(balboa, opts=verify.VerifyOptions(scenarios=("turn",), t_end=2.0))
    assert slip.interaction.slips
    assert _scenario(slip, "turn").mujoco.slip_heading > 2 * DEG
    grip = verify.run_verify(balboa, opts=verify.VerifyOptions(scenarios=("turn",), t_end=2.0),
                             contact=mjcf.ContactModel(friction=5.0))
    assert not grip.interaction.slips
    s = _scenario(grip, "turn")
    assert s.mujoco.slip_heading < 0.5 * DEG and s.agreement.psi_max < 0.01


def test_timestep_must_divide_the_sample_time(lab):
    with pytest.raises(OptionError, match="--timestep: expected a divisor"):
        verify.run_verify(lab, opts=verify.VerifyOptions(scenarios=("tilt",), timestep=3e-3,
                                                         t_end=0.1))


# --------------------------------------------------------------------------- command
def test_verify_figure_is_the_same_bytes_each_run(tmp_path, capsys):
    """The figure's clip-path ids come from the hash salt, not from a random source."""
    figs = [tmp_path / "a.svg", tmp_path / "b.svg"]
    for fig in figs:
        assert main(["verify", "--scenario", "tilt", "--t-end", "0.2", "--plot", str(fig)]) == 0
    capsys.readouterr()
    assert figs[0].read_bytes() == figs[1].read_bytes()


def test_verify_text_and_json(capsys, tmp_path):
    plot = tmp_path / "verify.svg"
    args = ["verify", "--engine", "mujoco", "--scenario", "turn", "--turn", "30", "--t-end", "1"]
    assert main([*args, "--plot", str(plot)]) == 0
    out, err = capsys.readouterr()
    assert err == f"wrote {plot}\n"
    for needle in ("Closed loop: |MuJoCo - balbot|", "psi max deg", "Linearization at upright",
                   "pitch A (4x4)", "Yaw PI", "ground force per wheel"):
        assert needle in out, needle
    svg = plot.read_text()
    for label in ("tilt theta [deg]", "position [mm]", "heading psi [deg]", "time t [s]",
                  "MuJoCo 3D", "balbot"):
        assert label in svg, label
    assert main([*args, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["engine"] == "mujoco" and [s["name"] for s in data["scenarios"]] == ["turn"]
    assert set(data["scenarios"][0]["agreement"]) == {"samples", "theta", "position", "psi"}
    assert data["linearization"]["pitch"]["rel_A"] < 1e-6
    assert data["yaw"]["kp"] == 3.3 and data["interaction"]["ok"] is True
    assert main([*args, "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == data  # deterministic


@pytest.mark.parametrize(("args", "message"), [
    (["--engine", "bullet"], "--engine: I don't know the engine 'bullet'; I know: mujoco"),
    (["--scenario", "spin"], "--scenario: I don't know the scenario 'spin'; I know: tilt,"
                             " step, turn"),
    (["--theta0", "40"], "--theta0: expected |theta0| < 30 deg, got 40 deg"),
    (["--friction", "0"], "--friction: expected 0 < mu <= 10, got 0"),
    (["--timestep", "0.003"], "--timestep: expected a divisor of the sample time"),
])
def test_verify_bad_options_exit_2_and_write_nothing(capsys, tmp_path, args, message):
    plot = tmp_path / "v.svg"
    assert main(["verify", "--t-end", "0.1", "--plot", str(plot), *args]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and message in err, err
    assert not plot.exists()


def test_verify_plot_must_be_svg(capsys, tmp_path):
    assert main(["verify", "--plot", str(tmp_path / "v.png")]) == 2
    assert "--plot: expected a file name ending in .svg" in capsys.readouterr().err


def test_the_balboa_preset_runs_in_mujoco(capsys, tmp_path):
    """The preset's assumed Ixx/Izz (commented in the file) and its lumped rotor (a thin disc
    of 1e-9 kg in MJCF) let the 3D model run: the tilt recovery agrees with balbot, and the
    linearization's pitch block to 1e-6 (the rotor disc's Izz, 2 x 1.6e-8 kg m^2, is the
    only difference in yaw: ~1.5e-5 of the yaw inertia)."""
    from balbot_cli.robot.params import preset_text

    path = tmp_path / "balboa_32u4.toml"
    path.write_text(preset_text("balboa-32u4"), encoding="utf-8")
    assert main(["model", str(path), "--json"]) == 0
    y = json.loads(capsys.readouterr().out)["yaw"]
    assert "error" not in y
    assert main(["verify", str(path), "--scenario", "tilt", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    tilt = data["scenarios"][0]
    assert tilt["name"] == "tilt" and not tilt["mujoco_fell"]
    assert tilt["agreement"]["theta"]["max"] < math.radians(0.2)
    assert tilt["agreement"]["position"]["max"] < 1e-3
    lin = data["linearization"]
    assert lin["pitch"]["rel_A"] < 1e-6 and lin["pitch"]["rel_B"] < 1e-6
    assert lin["yaw"]["rel_A"] < 3e-5
