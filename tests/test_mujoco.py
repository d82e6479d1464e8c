"""balbot's planar physics against MuJoCo, an independent multibody engine.

MuJoCo gets only the bodies (masses, CoMs, inertia tensors), the joints, the gear and
rolling couplings, the motors and the friction (balbot_cli/sim/mjcf.py); it computes the mass
matrix, Coriolis and gravity forces and the IMU readings itself.  Checked here:

* the reduced mass matrix equals balbot's M(theta) (the kinetic energies agree);
* for random states and voltages, MuJoCo's accelerations equal balbot's
  ``state_derivative`` and MuJoCo's ``accelerometer``/``gyro`` equal balbot's specific-force
  model (balbot_cli/robot/sensors.py) with balbot's accelerations, in the sensor's own axes;
* balbot's A, B equal the central-difference linearization of MuJoCo's dynamics, and
  ``mjd_transitionFD``'s discrete A, B are close to balbot's exact discretization;
* hand closed forms of the specific force (rest upright, held tilted, pure forward
  acceleration, pure pitch rate) against sensors.specific_force and against MuJoCo.

Every check runs for the lab robot and for a second robot (written below) that differs in
every number that enters: masses, off-diagonal inertia, IMU position (x, y, z non-zero),
IMU mounting, gear ratio, motor constants, friction, gravity.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from conftest import assert_close
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from balbot_cli.robot.model import build_model
from balbot_cli.robot.params import default_params_text, load_params
from balbot_cli.robot.plant import mass_matrix, state_derivative
from balbot_cli.robot.sensors import specific_force, to_body, to_sensor
from balbot_cli.sim import mjcf

N_STATES = 200
DEG = math.pi / 180

#: The second robot: the lab file with every number that enters the model changed.
SECOND_ROBOT_EDITS = [
    ('name = "lab-robot"', 'name = "second-robot"'),
    ('gravity = "9.81 m/s^2"', 'gravity = "9.80665 m/s^2"'),
    ('mass = "456 g"', 'mass = "612 g"'),
    ('com = [0, 0, "80 mm"]', 'com = [0, 0, "95 mm"]'),
    ('mass = "320 g"', 'mass = "180 g"'),
    ('mass = "50 g"', 'mass = "85 g"'),
    ('com = [0, "100 mm", 0]', 'com = [0, "93 mm", 0]'),
    ('shape = { type = "cylinder", axis = "y", radius = "34 mm", height = "26 mm" }',
     'shape = { type = "cylinder", axis = "y", radius = "40 mm", height = "20 mm" }'),
    ('mass = "75.25 g"', 'mass = "31 g"'),
    ('com = [0, "42.7 mm", "-7 mm"]', 'com = [0, "40 mm", "12 mm"]'),
    ("gear_ratio = 30", "gear_ratio = 47"),
    ('gearbox = "0.025 N*m*s/rad"', 'gearbox = "0.011 N*m*s/rad"'),
    ('wheel = "0.0015 N*m*s/rad"', 'wheel = "0.004 N*m*s/rad"'),
    ('position = [0, 0, "13.5 mm"]', 'position = ["21 mm", "-9 mm", "57 mm"]'),
    ('axes = ["x", "y", "z"]', 'axes = ["y", "-x", "z"]'),
]
# motor constants instead of the datasheet; two parts off the z axis whose moments about the
# axis cancel (the composite CoM stays on z, the inertia tensor gets Ixz != 0)
SECOND_ROBOT_MOTOR = """
[motor.constants]
resistance = "3.1 ohm"
torque_constant = "0.0061 N*m/A"
back_emf_constant = "0.0059 V*s/rad"
friction = "2.2e-6 N*m*s/rad"
"""
SECOND_ROBOT_PARTS = """
[[body]]
name = "sensor board"
mass = "60 g"
com = ["30 mm", 0, "120 mm"]
shape = { type = "box", depth = "10 mm", width = "50 mm", height = "40 mm" }

[[body]]
name = "counterweight"
mass = "90 g"
com = ["-20 mm", 0, "30 mm"]
shape = { type = "box", depth = "20 mm", width = "30 mm", height = "15 mm" }
"""


def second_robot_text() -> str:
    text = default_params_text()
    for old, new in SECOND_ROBOT_EDITS:
        assert text.count(old) >= 1, old
        text = text.replace(old, new, 1)
    start = text.index("[motor.datasheet]")
    end = text.index("[friction]")
    text = text[:start] + SECOND_ROBOT_MOTOR.lstrip() + "\n" + text[end:]
    mark = "# --- wheels and motor rotors"
    return text.replace(mark, SECOND_ROBOT_PARTS.lstrip() + "\n" + mark, 1)


def reflected_robot_text() -> str:
    """The lab robot with a reflected gearmotor inertia (``motor.reflected_inertia``, on the
    wheel's angle relative to the body: MuJoCo's armature of the wheel joint) beside its
    rotors, large enough to matter (2e-4 kg*m^2 against M11 ~ 2e-3)."""
    text = default_params_text()
    old = "gear_ratio = 30\n"
    assert text.count(old) == 1
    return text.replace(old, old + 'reflected_inertia = "2e-4 kg*m^2"\n')


@pytest.fixture(scope="module", params=["lab", "second", "reflected"])
def rig(request, tmp_path_factory):
    """(balbot model, MuJoCo model, MuJoCo data, PlanarMap) of one robot."""
    if request.param == "lab":
        params = load_params()
    elif request.param == "reflected":
        path = tmp_path_factory.mktemp("reflected") / "reflected_robot.toml"
        path.write_text(reflected_robot_text(), encoding="utf-8")
        params = load_params(path)
    else:
        path = tmp_path_factory.mktemp("second") / "second_robot.toml"
        path.write_text(second_robot_text(), encoding="utf-8")
        params = load_params(path)
    res = build_model(params)
    model, data = mjcf.compile_model(mjcf.robot_mjcf(params.robot, res.bodies, res.plant))
    return res, model, data, mjcf.planar_map(model, res.plant)


def random_states(seed: int, n: int = N_STATES):
    """States with theta in +-30 deg, rates and wheel angle, and voltages in +-12 V."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(-20, 20, n), rng.uniform(-30, 30, n) * DEG,
                         rng.uniform(-30, 30, n), rng.uniform(-8, 8, n)])
    return x, rng.uniform(-12, 12, n)


def forward(model, data, pmap, x, u):
    """Exact MuJoCo accelerations (gamma'', theta'') and mj_forward's own (soft) ones."""
    mjcf.set_planar_state(model, data, pmap, x, u)
    mujoco.mj_forward(model, data)
    soft = np.array([data.qacc[pmap.x] / pmap.r, data.qacc[pmap.pitch]])
    qacc = mjcf.constrained_qacc(model, data)
    return qacc, np.array([qacc[pmap.x] / pmap.r, qacc[pmap.pitch]]), soft


def imu_pos(res):
    return np.array(res.params.robot.imu.position)


# --------------------------------------------------------------------------- the model
def test_second_robot_differs_where_it_matters(tmp_path):
    path = tmp_path / "second_robot.toml"
    path.write_text(second_robot_text(), encoding="utf-8")
    res = build_model(load_params(path))
    lab = build_model(load_params())
    b = res.bodies.body
    assert abs(b.inertia[0, 2]) > 1e-5 and abs(b.com[0]) < 1e-12  # Ixz != 0, CoM on z
    assert np.all(np.abs(imu_pos(res)) > 5e-3)
    assert res.params.robot.imu.mounting != lab.params.robot.imu.mounting
    for name in ("m_b", "l", "I_b", "m_w", "I_w", "r", "w", "m_rot", "I_rot", "z_rot", "N", "B",
                 "B_w", "g"):
        assert getattr(res.plant, name) != getattr(lab.plant, name), name
    assert res.plant.motor != lab.plant.motor


def test_mjcf_is_deterministic_and_holds_the_parts_masses(rig):
    res, model, _, _ = rig
    robot = res.params.robot
    xml = mjcf.robot_mjcf(robot, res.bodies, res.plant)
    assert xml == mjcf.robot_mjcf(robot)
    total = sum(p.mass * (2 if p.mirror else 1) for p in robot.body) + 2 * (
        robot.wheel.mass + robot.rotor.mass)
    assert_close(model.body_subtreemass[0], total, rtol=1e-14, what="total mass")
    assert (model.nq, model.nv, model.nu, model.neq) == (6, 6, 2, 4)


def test_planar_mjcf_refuses_bad_options(lab):
    assert "<freejoint" in mjcf.robot_mjcf(lab.robot, planar=False)  # the 3D model: test_verify
    assert "<freejoint" not in mjcf.robot_mjcf(lab.robot)
    with pytest.raises(ValueError, match="timestep"):
        mjcf.robot_mjcf(lab.robot, timestep=0.0)
    with pytest.raises(ValueError, match="integrator"):
        mjcf.robot_mjcf(lab.robot, integrator="leapfrog")


def test_couplings_leave_exactly_balbots_two_degrees_of_freedom(rig):
    res, model, data, pmap = rig
    x, u = random_states(1, 5)
    for xi, ui in zip(x, u, strict=True):
        forward(model, data, pmap, xi, ui)
        j = np.asarray(data.efc_J).reshape(-1, model.nv)
        assert j.shape[0] == 4
        # the motions balbot allows satisfy every coupling, and nothing else does
        assert_close(j @ pmap.T, np.zeros((4, 2)), rtol=0, atol=1e-12, what="J T")
        assert np.linalg.matrix_rank(np.vstack([j, pmap.T.T])) == model.nv


def test_kinetic_energy_is_balbots_lagrangian(rig):
    """Reduced MuJoCo mass matrix T' M T = balbot's M(theta) (T' qvel' M qvel = 2 T_kin)."""
    res, model, data, pmap = rig
    x, u = random_states(2, 20)
    m_full = np.zeros((model.nv, model.nv))
    for xi, ui in zip(x, u, strict=True):
        mjcf.set_planar_state(model, data, pmap, xi, ui)
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, m_full)
        assert_close(pmap.T.T @ m_full @ pmap.T, mass_matrix(res.plant, xi[1]), rtol=1e-12,
                     atol=1e-15, what=f"M at theta = {xi[1]:.3f}")


# --------------------------------------------------------------------------- dynamics
def test_accelerations_match_balbots_nonlinear_dynamics(rig):
    res, model, data, pmap = rig
    x, u = random_states(3)
    worst_exact = worst_soft = 0.0
    for xi, ui in zip(x, u, strict=True):
        _, exact, soft = forward(model, data, pmap, xi, ui)
        ref = state_derivative(res.plant, xi, ui)[2:]
        scale = np.abs(ref).max()
        worst_exact = max(worst_exact, np.abs(exact - ref).max() / scale)
        worst_soft = max(worst_soft, np.abs(soft - ref).max() / scale)
    assert worst_exact < 1e-9, worst_exact
    # MuJoCo's own soft equality constraints (solimp 0.9999) bend the result a little:
    # documented in mjcf.py, and the reason the oracle solves the constraints exactly
    assert 0 < worst_soft < 2e-2, worst_soft


# --------------------------------------------------------------------------- sensors
def test_accelerometer_and_gyro_match_balbots_specific_force(rig):
    """MuJoCo's IMU (its own qacc) = sensors.specific_force with balbot's accelerations."""
    res, model, data, pmap = rig
    p, robot = res.plant, res.params.robot
    r_sb = robot.imu.mounting
    ix, _, iz = imu_pos(res)
    x, u = random_states(4)
    worst_acc = worst_gyro = 0.0
    for xi, ui in zip(x, u, strict=True):
        qacc, _, _ = forward(model, data, pmap, xi, ui)
        acc, gyro = mjcf.imu_readings(model, data, qacc)
        xd = state_derivative(p, xi, ui)
        fx, fz = specific_force(math.sin(xi[1]), math.cos(xi[1]), xi[3], xd[2], xd[3], r=p.r,
                                imu_x=ix, imu_z=iz, g=p.g)
        f_ref = np.array(to_sensor(r_sb, (fx, 0.0, fz)))
        w_ref = np.array(to_sensor(r_sb, (0.0, xi[3], 0.0)))
        worst_acc = max(worst_acc, np.abs(acc - f_ref).max() / np.abs(f_ref).max())
        worst_gyro = max(worst_gyro, np.abs(gyro - w_ref).max() / np.abs(xi[3]))
    assert worst_acc < 1e-9, worst_acc
    assert worst_gyro < 1e-12, worst_gyro


def _closed_forms(g, a, th, w, ix, iz):
    """Hand closed forms of (f_x, f_y, f_z) in {b}, with the sensors' state and accelerations.

    Rest upright: [0, 0, g].  Held at rest tilted by th: [-g sin th, 0, g cos th].
    Pure forward acceleration a (theta = 0, theta'' = 0): [a, 0, g].
    Pure pitch rate w at theta = 0 (no acceleration): centripetal toward the axle,
    [-x w^2, 0, g - z w^2].
    """
    return [
        ("rest upright", (0.0, 0.0, 0.0, 0.0), (0.0, 0.0), np.array([0.0, 0.0, g])),
        ("rest tilted", (0.0, th, 0.0, 0.0), (0.0, 0.0),
         np.array([-g * math.sin(th), 0.0, g * math.cos(th)])),
        ("forward acceleration", (0.0, 0.0, 0.0, 0.0), (a, 0.0), np.array([a, 0.0, g])),
        ("pitch rate", (0.0, 0.0, 0.0, w), (0.0, 0.0),
         np.array([-ix * w * w, 0.0, g - iz * w * w])),
    ]


@pytest.mark.parametrize("case", range(4))
def test_specific_force_closed_forms(rig, case):
    """Each closed form against sensors.specific_force and against MuJoCo's accelerometer.

    MuJoCo gets the state and the accelerations (qacc along balbot's coordinates: the robot
    held or driven kinematically), so its sensor stage alone is under test.
    """
    res, model, data, pmap = rig
    p = res.plant
    ix, _, iz = imu_pos(res)
    name, x, (lin_acc, thdd), expected = _closed_forms(p.g, 1.7, 12 * DEG, 3.0, ix, iz)[case]
    gdd = lin_acc / p.r
    fx, fz = specific_force(math.sin(x[1]), math.cos(x[1]), x[3], gdd, thdd, r=p.r, imu_x=ix,
                            imu_z=iz, g=p.g)
    assert_close([fx, 0.0, fz], expected, rtol=1e-14, atol=1e-14, what=f"balbot, {name}")
    mjcf.set_planar_state(model, data, pmap, np.array(x), 0.0)
    mujoco.mj_forward(model, data)
    acc, _ = mjcf.imu_readings(model, data, pmap.T @ np.array([gdd, thdd]))
    got = np.array(to_body(res.params.robot.imu.mounting, acc))
    assert_close(got, expected, rtol=1e-12, atol=1e-12, what=f"MuJoCo, {name}")


# --------------------------------------------------------------------------- linearization
def mujoco_linearization(model, data, pmap, h=1e-6):
    """Continuous A, B by central differences of MuJoCo's exact accelerations at upright."""
    a = np.zeros((4, 4))
    a[0, 2] = a[1, 3] = 1.0
    for k in range(4):
        e = np.zeros(4)
        e[k] = h
        a[2:, k] = (forward(model, data, pmap, e, 0.0)[1]
                    - forward(model, data, pmap, -e, 0.0)[1]) / (2 * h)
    b = np.zeros((4, 1))
    b[2:, 0] = (forward(model, data, pmap, np.zeros(4), h)[1]
                - forward(model, data, pmap, np.zeros(4), -h)[1]) / (2 * h)
    return a, b


def test_linear_model_matches_mujoco_linearization(rig):
    res, model, data, pmap = rig
    lm = res.linear
    a, b = mujoco_linearization(model, data, pmap)
    # entries that are structurally zero (no gamma stiffness) must come out ~0
    assert_close(a, lm.A, rtol=1e-8, atol=1e-8 * np.abs(lm.A).max(), what="A")
    assert_close(b, lm.B, rtol=1e-8, atol=0.0, what="B")
    rel_a = np.abs(a - lm.A).max() / np.abs(lm.A).max()
    assert rel_a < 1e-8, rel_a


def test_mjd_transition_fd_is_close_to_the_exact_discretization(rig):
    """MuJoCo's discrete transition (semi-implicit Euler, 0.1 ms) along balbot's coordinates.

    Against balbot's exact ZOH discretization expm([[A, B], [0, 0]] dt).  Tolerance 1e-2 of
    the largest entry of (A_d - I)/dt, B_d/dt: a first-order integrator (error ~ |A| dt / 2)
    and the soft couplings (see the accelerations test) both give errors of order 1e-3.
    """
    res, _, _, _ = rig
    lm = res.linear
    dt = 1e-4
    model, data = mjcf.compile_model(mjcf.robot_mjcf(res.params.robot, res.bodies, res.plant,
                                                     timestep=dt, integrator="Euler"))
    pmap = mjcf.planar_map(model, res.plant)
    # the constraint solver must iterate on every perturbed step: with its default tolerance
    # and the warm start of the nominal step it stops at once and the couplings ignore a
    # perturbed ctrl (B came out at the unconstrained value, 65 % off)
    model.opt.tolerance = 0.0
    mjcf.set_planar_state(model, data, pmap, np.zeros(4), 0.0)
    mujoco.mj_forward(model, data)
    n = 2 * model.nv + model.na
    a_mj, b_mj = np.zeros((n, n)), np.zeros((n, model.nu))
    mujoco.mjd_transitionFD(model, data, 1e-7, True, a_mj, b_mj, None, None)
    # MuJoCo's transition state is [qpos tangent (nv), qvel (nv)]
    t4 = np.zeros((n, 4))
    t4[:model.nv, :2] = pmap.T
    t4[model.nv:2 * model.nv, 2:] = pmap.T
    pick = np.zeros((4, n))  # gamma = x / r, theta = pitch, and their rates
    pick[0, pmap.x] = pick[2, model.nv + pmap.x] = 1.0 / pmap.r
    pick[1, pmap.pitch] = pick[3, model.nv + pmap.pitch] = 1.0
    a_d = pick @ a_mj @ t4
    b_d = pick @ b_mj @ np.ones(model.nu)
    big = expm(np.block([[lm.A, lm.B], [np.zeros((1, 5))]]) * dt)
    ref_a, ref_b = big[:4, :4], big[:4, 4]
    da, dref = (a_d - np.eye(4)) / dt, (ref_a - np.eye(4)) / dt
    assert_close(da, dref, rtol=0, atol=1e-2 * np.abs(dref).max(), what="(A_d - I)/dt")
    assert_close(b_d / dt, ref_b / dt, rtol=0, atol=1e-2 * np.abs(ref_b / dt).max(),
                 what="B_d/dt")


# --------------------------------------------------------------------------- stepping
def test_open_loop_fall_matches_balbots_equations(rig):
    """mj_step (RK4, 1 ms, soft couplings) vs balbot's f(x, u) integrated by scipy.

    From 3 deg, with a zero-order-held voltage 3 sin(2 pi 2 t) changed every 10 ms, for
    0.4 s.  Tolerance 2e-4 rad on gamma and theta (about ten times the soft couplings'
    share, see mjcf.py); the couplings themselves hold to 1e-4 rad.
    """
    res, _, _, _ = rig
    p = res.plant
    model, data = mjcf.compile_model(mjcf.robot_mjcf(res.params.robot, res.bodies, p))
    pmap = mjcf.planar_map(model, p)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert model.opt.timestep == 1e-3
    x = np.array([0.0, 3 * DEG, 0.0, 0.0])
    mjcf.set_planar_state(model, data, pmap, x, 0.0)
    worst, drift = np.zeros(2), 0.0
    wheel = [model.joint(f"wheel_{s}").qposadr[0] for s in mjcf.SIDES]
    for k in range(40):
        u = 3.0 * math.sin(2 * math.pi * 2.0 * 0.01 * k)
        sol = solve_ivp(lambda _t, s, u=u: state_derivative(p, s, u), (0.0, 0.01), x,
                        method="DOP853", rtol=1e-12, atol=1e-12)
        x = sol.y[:, -1]
        data.ctrl[:] = u
        for _ in range(10):
            mujoco.mj_step(model, data)
        got = np.array([data.qpos[pmap.x] / pmap.r, data.qpos[pmap.pitch]])
        worst = np.maximum(worst, np.abs(got - x[:2]))
        for j in wheel:  # rolling: x / r = pitch + wheel
            drift = max(drift, abs(got[0] - got[1] - data.qpos[j]))
    assert abs(x[1]) > 5 * DEG or abs(x[0]) > 0.1  # the run goes somewhere
    assert np.all(worst < 2e-4), worst
    assert drift < 1e-4, drift
