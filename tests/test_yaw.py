"""The yaw model and the yaw PI design (balbot_cli/robot/yaw.py) against independent oracles.

Oracles: a hand closed form of the yaw inertia for a robot of boxes and cylinders; MuJoCo's
mass matrix (the kinetic energy of a pure turn) and MuJoCo's open-loop response to a
differential voltage step; scipy's ``expm`` for the ZOH; python-control for the margins
and the closed-loop poles.
"""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest
import robots
from conftest import assert_close, lazy_import
from scipy.linalg import expm

from balbot_cli.cli.app import main
from balbot_cli.errors import DesignError
from balbot_cli.robot import yaw
from balbot_cli.robot.model import build_model
from balbot_cli.robot.params import load_params
from balbot_cli.sim import mjcf

control = lazy_import("control")

DEG = math.pi / 180
# python-control falls back from its polynomial to its frequency-response margins for these
# near-integrator loops and says so; its numbers still agree to 1e-6 (asserted)
pytestmark = pytest.mark.filterwarnings("ignore:stability_margins:UserWarning")


@pytest.fixture(scope="module")
def simple(tmp_path_factory):
    return build_model(robots.load(robots.SIMPLE, tmp_path_factory, "simple"))


@pytest.fixture(scope="module")
def balboa(tmp_path_factory):
    return build_model(robots.load(robots.BALBOA, tmp_path_factory, "balboa"))


@pytest.fixture(scope="module", params=["lab", "simple", "balboa"])
def any_robot(request, lab_model, simple, balboa):
    return {"lab": lab_model, "simple": simple, "balboa": balboa}[request.param]


def _ym(res):
    return yaw.yaw_model(res.params.robot, res.bodies, res.plant)


# --------------------------------------------------------------------------- inertia
def test_yaw_inertia_closed_form(simple):
    """Boxes: Izz = m (w^2 + d^2)/12 plus m (x^2 + y^2); cylinders along y: Izz = m (3 R^2 +
    H^2)/12 carried round, spin m R^2/2 (the rotor's N times faster)."""
    def box(m, d, w, x, y):
        return m * (w * w + d * d) / 12 + m * (x * x + y * y)

    body = (box(0.5, 0.08, 0.16, 0, 0) + 2 * box(0.1, 0.02, 0.03, 0, 0.05)
            + box(0.06, 0.01, 0.05, 0.03, 0) + box(0.09, 0.03, 0.04, -0.02, 0))
    wheels = 2 * (0.05 * (3 * 0.04 ** 2 + 0.02 ** 2) / 12 + 0.05 * 0.09 ** 2)
    rotors = 2 * (0.03 * (3 * 0.01 ** 2 + 0.03 ** 2) / 12 + 0.03 * 0.04 ** 2)
    half_track_over_r = 0.09 / 0.04  # wheel turns per rad of yaw
    spin = 2 * half_track_over_r ** 2 * (0.05 * 0.04 ** 2 / 2 + 20 ** 2 * 0.03 * 0.01 ** 2 / 2)
    got = yaw.yaw_inertia(simple.bodies, simple.plant)
    assert_close([got.body, got.wheels, got.rotors, got.spin], [body, wheels, rotors, spin],
                 rtol=1e-13, what="body, wheels, rotors, spin")
    assert_close(_ym(simple).J, body + wheels + rotors + spin, rtol=1e-13, what="J_psi")
    assert_close(_ym(simple).track, 0.18, rtol=1e-15, what="track")


def test_yaw_inertia_is_mujocos_kinetic_energy_of_a_turn(any_robot):
    """J_psi = v' M v, with MuJoCo's 3D mass matrix and v the joint rates of psi' = 1 rad/s
    turning in place (rolling, upright)."""
    res = any_robot
    model, data = mjcf.compile_model(mjcf.robot_mjcf(res.params.robot, res.bodies, res.plant,
                                                     planar=False))
    smap = mjcf.spatial_map(model, res.plant)
    mjcf.set_spatial_state(model, data, smap, psi_dot=1.0)
    mujoco.mj_forward(model, data)
    m_full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, m_full)
    v = np.array(data.qvel)
    assert_close(_ym(res).J, v @ m_full @ v, rtol=1e-12, what="J_psi")


# --------------------------------------------------------------------------- dynamics
def test_open_loop_turn_matches_mujoco(lab_model):
    """u_r = -u_l = 2 V from rest: psi(t) = (k u / b) (t - tau (1 - exp(-t / tau))),
    tau = J / b, against MuJoCo's 3D model (RK4 at 1 ms, soft contact calibrated to
    rest at r, rolling friction applied), over 0.4 s.  Tolerance 3e-3 relative: the soft
    contact's creep and the gear coupling's softness (no slip: 2 V is far below the
    friction limit)."""
    res = lab_model
    robot, p = res.params.robot, res.plant
    contact = mjcf.calibrated_contact(robot, res.bodies, p)
    model, data = mjcf.compile_model(mjcf.robot_mjcf(robot, res.bodies, p, planar=False,
                                                     contact=contact))
    smap = mjcf.spatial_map(model, p)
    mjcf.set_spatial_state(model, data, smap, height=mjcf.rest_height(model, data, smap),
                           u=(-2.0, 2.0))
    ym = _ym(res)
    tau, gain = ym.J / ym.b, ym.k * 2.0 / ym.b
    worst = 0.0
    for k in range(1, 401):
        mjcf.rolling_friction(model, data, smap)
        mujoco.mj_step(model, data)
        if k % 20 == 0:
            t = k * model.opt.timestep
            psi, theta = mjcf.heading_tilt(data)
            ref = gain * (t - tau * (1 - math.exp(-t / tau)))
            worst = max(worst, abs(psi - ref) / ref)
            assert abs(theta) < 1e-6  # a pure turn does not pitch the robot
    assert worst < 3e-3, worst
    assert psi > 0.2  # it turned (rad)


def test_discretization_is_the_exact_zoh(any_robot):
    ym = _ym(any_robot)
    ts = 0.01
    big = expm(np.block([[ym.A, ym.B], [np.zeros((1, 3))]]) * ts)
    phi, gam = yaw.discretize_yaw(ym, ts)
    assert_close(phi, big[:2, :2], rtol=1e-12, atol=1e-15, what="Phi")
    assert_close(gam, big[:2, 2:], rtol=1e-12, atol=1e-15, what="Gamma")


# --------------------------------------------------------------------------- design
def _loop(ym, gains, ts):
    phi, gam = yaw.discretize_yaw(ym, ts)
    plant = control.ss(phi, gam, [[1.0, 0.0]], [[0.0]], ts)
    pi = control.tf([gains.kp, gains.ki * ts - gains.kp], [1.0, -1.0], ts)
    return pi * plant


@pytest.mark.parametrize("zeta", [0.5, 0.7, 1.0])
def test_phase_margin_of_damping_is_the_second_order_loops(zeta):
    wn = 2.0
    gm, pm, wg, wp = control.margin(control.tf([wn * wn], [1.0, 2 * zeta * wn, 0.0]))
    assert_close(yaw.phase_margin_of_damping(zeta), pm, rtol=1e-6, what="PM")


@pytest.mark.parametrize(("robot", "bandwidth", "zeta"),
                         [("lab", 0.2, 0.7), ("lab", 0.3, 0.5), ("balboa", 1.0, 0.7),
                          ("balboa", 3.0, 0.6)])
def test_designed_pi_has_the_specified_crossover_and_margin(robot, bandwidth, zeta, lab_model,
                                                             balboa):
    res = {"lab": lab_model, "balboa": balboa}[robot]
    ym, ts = _ym(res), 0.01
    gains = yaw.design_pi(ym, ts, bandwidth, zeta)
    gm, pm, wg, wp = control.margin(_loop(ym, gains, ts))
    assert_close(wp / (2 * math.pi), bandwidth, rtol=1e-6, what="crossover [Hz]")
    assert_close(pm, yaw.phase_margin_of_damping(zeta), rtol=1e-6, what="phase margin")
    mine = yaw.loop_margins(ym, gains, ts)
    assert_close(mine.crossover, bandwidth, rtol=1e-9, what="loop_margins crossover")
    assert_close(mine.phase_margin, pm, rtol=1e-6, what="loop_margins PM")


@pytest.mark.parametrize("robot", ["lab", "balboa"])
def test_margins_and_poles_of_the_given_gains_match_python_control(robot, lab_model, balboa):
    res = {"lab": lab_model, "balboa": balboa}[robot]
    d = yaw.yaw_design(res.params.robot, _ym(res))
    assert d.gains == yaw.YawGains(kp=3.3, ki=0.7, source="given")
    loop = _loop(d.model, d.gains, d.Ts)
    gm, pm, wg, wp = control.margin(loop)
    assert_close(d.margins.gain_margin, gm, rtol=1e-6, what="gain margin")
    assert_close(d.margins.phase_margin, pm, rtol=1e-6, what="phase margin")
    assert_close(d.margins.crossover * 2 * math.pi, wp, rtol=1e-6, what="crossover")
    cl = control.feedback(loop, 1)
    assert_close(np.sort_complex(d.poles), np.sort_complex(control.poles(cl)), rtol=1e-8,
                 what="closed-loop poles")
    assert d.stable


def test_yaw_step_matches_python_controls_closed_loop(lab_model):
    """A heading error psi0 (psi_ref = 0) is the step response of the loop scaled by -psi0.

    Tolerance 1e-9 rad: python-control goes through a transfer function whose poles sit
    near z = 1 (the integrators), which costs it ~1e-11 in round-off."""
    d = yaw.yaw_design(lab_model.params.robot, _ym(lab_model))
    step = yaw.yaw_step(d.model, d.gains, d.Ts, psi0=0.5, t_end=3.0)
    t, y = control.step_response(control.feedback(_loop(d.model, d.gains, d.Ts), 1),
                                 T=step.t)
    assert_close(step.psi, 0.5 * (1 - np.squeeze(y)), rtol=0, atol=1e-9, what="psi")


def test_the_lab_gains_are_the_design_for_their_own_crossover_and_margin(lab_model):
    """Round trip through python-control's margins: design_pi at the crossover and phase
    margin python-control finds for kp = 3.3, ki = 0.7 gives those gains back."""
    ym, ts = _ym(lab_model), 0.01
    gm, pm, wg, wp = control.margin(_loop(ym, yaw.YawGains(3.3, 0.7, "given"), ts))
    lo, hi = 0.3, 1.5  # damping with that phase margin, by bisection
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if yaw.phase_margin_of_damping(mid) < pm else (lo, mid)
    g = yaw.design_pi(ym, ts, wp / (2 * math.pi), 0.5 * (lo + hi))
    assert_close([g.kp, g.ki], [3.3, 0.7], rtol=1e-5, what="kp, ki")
    assert_close(0.5 * (lo + hi), 0.739, rtol=1e-3, what="damping")


def test_infeasible_specs_are_refused(lab_model):
    ym = _ym(lab_model)
    with pytest.raises(DesignError, match="yaw: no PI with kp, ki >= 0 gives crossover 1 Hz"):
        yaw.design_pi(ym, 0.01, 1.0, 0.7)
    with pytest.raises(DesignError, match="yaw.bandwidth: must be between 0 and the Nyquist"):
        yaw.design_pi(ym, 0.01, 60.0, 0.7)


def test_interaction_of_a_heading_step(lab_model):
    d = yaw.yaw_design(lab_model.params.robot, _ym(lab_model))
    it = yaw.interaction(d, heading_step=math.pi / 2, balance_peak=4.0, v_bus=11.1, mass=1.5)
    # the proportional kick is the first sample; the integral adds a little after it
    assert it.yaw_peak >= 3.3 * math.pi / 2
    assert it.yaw_peak < 1.01 * 3.3 * math.pi / 2
    assert_close(it.headroom, 11.1 - 4.0 - it.yaw_peak, rtol=1e-15, what="headroom")
    assert_close(it.traction_limit, 1.5 * 9.81 / 2, rtol=1e-15, what="mu m g / 2")
    # first sample: psi'' = k kp psi0 / J, the carried-round inertia pushed by the ground
    carried = d.model.J - d.model.inertia.spin
    assert it.traction_peak >= carried * d.model.k * it.yaw_peak / d.model.J / d.model.track \
        * 0.99


# --------------------------------------------------------------------------- parameters, CLI
def _with_yaw(tmp_path, table: str):
    text = robots.default_params_text()
    path = tmp_path / "robot.toml"
    path.write_text(text[:text.index("[yaw]")] + table, encoding="utf-8")
    return path


@pytest.mark.parametrize(("table", "message"), [
    ('[yaw]\nkp = 3\nbandwidth = "0.2 Hz"\n',
     "yaw.kp: give either kp and ki, or bandwidth (and damping) to design them, not both"),
    ("[yaw]\ndamping = 0.7\n", "yaw.damping: needs yaw.bandwidth (the specs design the PI)"),
    ('[yaw]\nbandwidth = "2 Hz"\n', "yaw: no PI with kp, ki >= 0 gives crossover 2 Hz"),
])
def test_bad_yaw_specs_are_one_line_exit_2(tmp_path, capsys, table, message):
    path = _with_yaw(tmp_path, table)
    assert main(["export-gains", str(path), "--format", "json"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and message in err, err


def test_specs_design_the_gains_the_controller_runs(tmp_path, capsys, lab_model):
    path = _with_yaw(tmp_path, '[yaw]\nbandwidth = "0.25 Hz"\ndamping = 0.8\n')
    expected = yaw.design_pi(_ym(lab_model), 0.01, 0.25, 0.8)
    assert main(["export-gains", str(path), "--format", "json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert_close([data["yaw"]["kp"], data["yaw"]["ki"]], [expected.kp, expected.ki],
                 rtol=1e-12, what="exported yaw gains")
    assert main(["model", str(path), "--json"]) == 0
    pi = json.loads(capsys.readouterr().out)["yaw"]["pi"]
    assert (pi["source"], pi["bandwidth"], pi["damping"]) == ("specs", 0.25, 0.8)
    assert_close(pi["margins"]["crossover"], 0.25, rtol=1e-9, what="crossover")


def test_model_shows_the_yaw_model(capsys, lab_model):
    assert main(["model", "--json"]) == 0
    y = json.loads(capsys.readouterr().out)["yaw"]
    ym = _ym(lab_model)
    assert (y["states"], y["input"]) == (["psi", "psi_dot"], "u_delta")
    assert_close(y["A"], ym.A, rtol=1e-15, what="A")
    assert_close(y["B"], ym.B, rtol=1e-15, what="B")
    assert_close(y["inertia"]["total"], ym.J, rtol=1e-15, what="J")
    assert (y["pi"]["kp"], y["pi"]["ki"], y["pi"]["source"]) == (3.3, 0.7, "given")
    assert main(["model"]) == 0
    out = capsys.readouterr().out
    for needle in ("Yaw model", "J_psi total", "track width w 200 mm", "Yaw PI",
                   "kp 3.3 V/rad, ki 0.7 V/(rad*s)  (given in [yaw])"):
        assert needle in out, needle


def test_bandwidth_alone_designs_with_the_default_damping(tmp_path, capsys):
    """[yaw] bandwidth without damping: the PI is designed for damping 0.7 and `model` says
    so (it crashed formatting the missing damping)."""
    from balbot_cli.cli.app import main
    from balbot_cli.robot.params import default_params_text

    text = default_params_text()
    old = "kp = 3.3                              # V/rad\nki = 0.7"
    assert old in text
    text = text.replace(old, 'bandwidth = "0.2 Hz"\n# ki')
    path = tmp_path / "bw.toml"
    path.write_text(text, "utf-8")
    assert main(["model", str(path)]) == 0
    assert "designed for crossover 0.2 Hz, damping 0.7" in capsys.readouterr().out
    d = yaw.yaw_design(load_params(path).robot)
    given = yaw.design_pi(d.model, d.Ts, 0.2, 0.7)
    assert (d.gains.kp, d.gains.ki, d.damping) == (given.kp, given.ki, 0.7)
