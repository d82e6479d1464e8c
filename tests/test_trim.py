"""A centre of mass off the body z axis: the robot balances at its trim tilt.

The robot is the lab robot with every body part moved 5 mm forward (the body's CoM 5 mm
ahead of the axle).  Oracles, all written here from the parameter file's numbers:

* the trim tilt ``-atan2(S_x, S_z)`` of the first moment of the body parts and rotors;
* a sympy Lagrangian of the offset robot in the TRUE tilt (every part at its own (x, z),
  not balbot's rotated constants): balbot's dynamics in the tilt from the trim equal it
  exactly, and its linear model equals the Lagrangian's central-difference linearization
  about the trim;
* MuJoCo (the MJCF of the parts): no acceleration at rest at the trim, the same
  linearization there, and the exported controller balancing the 3D robot;
* the yaw inertia of the parts turned by the trim (closed form for a diagonal tensor);
* the closed loop: ``simulate`` settles at the trim with zero mean voltage (the trim is an
  equilibrium without torque); the C header states the trim and the C controller equals
  the Python one on the trim robot's test vectors.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close, need

from balbot_cli.design.stages import build_design
from balbot_cli.errors import ParameterError
from balbot_cli.robot.model import build_model
from balbot_cli.robot.params import load_params
from balbot_cli.robot.plant import linear_model, state_derivative
from balbot_cli.robot.yaw import yaw_inertia

ROOT = Path(__file__).resolve().parent.parent
LAB = ROOT / "params" / "lab_robot.toml"
G = 9.81
DX = 5e-3  # every body part moved forward [m]

# the lab robot's parts as its file gives them: (mass [kg], x, z [m], count, shape)
# shapes: ("box", depth, width, height) or ("cyl_y", radius, length)
BODY_PARTS = (
    (0.456, DX, 0.080, 1, ("box", 0.080, 0.160, 0.119)),      # chassis
    (0.320, DX, 0.044, 1, ("box", 0.044, 0.136, 0.026)),      # battery
    (0.13975, DX, -0.007, 2, ("cyl_y", 0.017, 0.0681)),      # motor stators
)
ROTOR = (0.07525, 0.0, -0.007, ("cyl_y", 0.0153, 0.0307))    # one rotor, at y = 42.7 mm
WHEEL = (0.050, 0.034)                                       # mass, radius (rolls on it)


def _moments(mass: float, shape: tuple) -> tuple[float, float, float]:
    """(Ixx, Iyy, Izz) about the part's CoM (solid box / cylinder about y)."""
    if shape[0] == "box":
        _, d, w, h = shape
        return (mass * (w * w + h * h) / 12, mass * (d * d + h * h) / 12,
                mass * (w * w + d * d) / 12)
    _, r, h = shape
    t = mass * (3 * r * r + h * h) / 12
    return t, mass * r * r / 2, t


def offset_text(dx_mm: float = DX * 1e3) -> str:
    """The lab robot's file with every body part moved ``dx_mm`` forward."""
    text = LAB.read_text(encoding="utf-8")
    for old in ('com = [0, 0, "80 mm"]', 'com = [0, 0, "44 mm"]',
                'com = [0, "52.1 mm", "-7 mm"]'):
        assert old in text
        text = text.replace(old, old.replace("[0,", f'["{dx_mm:g} mm",'))
    return text


@pytest.fixture(scope="module")
def off_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("trim") / "offset_robot.toml"
    path.write_text(offset_text(), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def off(off_file):
    return build_model(load_params(off_file))


def closed_form_trim() -> float:
    """``-atan2(S_x, S_z)``, ``S`` the first moment of the body parts and both rotors."""
    sx = sum(m * n * x for m, x, _, n, _ in BODY_PARTS) + 2 * ROTOR[0] * ROTOR[1]
    sz = sum(m * n * z for m, _, z, n, _ in BODY_PARTS) + 2 * ROTOR[0] * ROTOR[2]
    return -math.atan2(sx, sz)


# --------------------------------------------------------------------------- the trim
def test_trim_tilt_is_where_gravity_has_no_moment(off):
    trim = closed_form_trim()
    assert trim < 0  # CoM forward of the axle: the robot leans back
    assert_close(off.theta_trim, trim, rtol=1e-12, atol=0, what="theta_trim")
    fx, fz = off.trim_specific_force
    assert_close([fx, fz], [-G * math.sin(trim), G * math.cos(trim)], rtol=1e-12, atol=0,
                 what="accelerometer at trim")


def test_centred_robot_has_no_trim_and_the_handout_constants():
    res = build_model(load_params(LAB))
    assert res.theta_trim == 0.0 and math.copysign(1.0, res.theta_trim) == 1.0
    assert res.plant.l == float(res.bodies.body.com[2])  # exactly, not rotated
    assert res.plant.I_b == float(res.bodies.body.inertia[1, 1])


@pytest.fixture(scope="module")
def lagrangian(off):
    """Accelerations of the offset robot from its Lagrangian in the true tilt (sympy):
    ``f(x_true, u) -> (gamma'', theta'')``.

    Every part is a point mass at its own body-fixed ``(x, z)`` plus its spin inertia;
    ``T = 1/2 qd^T M(q) qd`` with ``M = sum m J^T J + sum I w w^T`` (``J`` the Jacobian of
    the part's world position, ``w`` its angular-velocity row), the Euler-Lagrange
    equations ``M qdd + c(q, qd) + dU/dq = Q`` with ``c_i = sum_jk (dM_ij/dq_k - 1/2
    dM_jk/dq_i) qd_j qd_k``, and ``Q`` from the motor torque and a Rayleigh dissipation."""
    sp = pytest.importorskip("sympy")
    p = off.plant  # motor, friction and gear constants only (not geometric)
    q = sp.symbols("gamma theta")
    r = WHEEL[1]
    M = sp.zeros(2, 2)
    U = sp.Integer(0)

    def point(m, x, z, n):
        nonlocal M, U
        pos = sp.Matrix([r * q[0] + x * sp.cos(q[1]) + z * sp.sin(q[1]),
                         -x * sp.sin(q[1]) + z * sp.cos(q[1])])
        jac = pos.jacobian(q)
        M += n * m * jac.T * jac
        U += n * m * G * pos[1]

    def spin(inertia, w, n):
        nonlocal M
        w = sp.Matrix([w])
        M += n * inertia * w.T * w

    for m, x, z, n, shape in BODY_PARTS:
        point(m, x, z, n)
        spin(_moments(m, shape)[1], [0, 1], n)
    m_r, x_r, z_r, shape_r = ROTOR
    point(m_r, x_r, z_r, 2)
    spin(_moments(m_r, shape_r)[1], [p.N, 1 - p.N], 2)  # theta + N (gamma - theta)
    point(WHEEL[0], 0.0, 0.0, 2)  # (theta does not move the wheel's centre)
    spin(WHEEL[0] * r * r / 2, [1, 0], 2)
    qd = sp.symbols("gamma_dot theta_dot")
    u = sp.symbols("u")
    c = [sum((sp.diff(M[i, j], q[k]) - sp.diff(M[j, k], q[i]) / 2) * qd[j] * qd[k]
             for j in range(2) for k in range(2)) for i in range(2)]
    slip = qd[0] - qd[1]
    D = p.B * slip ** 2 + p.B_w * qd[0] ** 2 + p.b_emf * slip ** 2 / 2  # Rayleigh
    power = p.k_u * u * slip  # both motors act between body and wheels
    rest = sp.Matrix([c[i] + sp.diff(U, q[i]) + sp.diff(D, qd[i]) - sp.diff(power, qd[i])
                      for i in range(2)])
    m_f = sp.lambdify((q[1],), M, "numpy")
    r_f = sp.lambdify((q[1], *qd, u), rest, "numpy")

    def f(x, u_a):
        mm = np.asarray(m_f(x[1]), dtype=float)
        rr = np.asarray(r_f(x[1], x[2], x[3], u_a), dtype=float).ravel()
        return np.linalg.solve(mm, -rr)
    return f


def test_dynamics_are_the_offset_robots_lagrangian(off, lagrangian):
    trim = closed_form_trim()
    assert_close(lagrangian(np.array([0.0, trim, 0.0, 0.0]), 0.0), [0.0, 0.0], rtol=0,
                 atol=1e-12, what="accelerations at rest at the trim")
    assert np.abs(lagrangian(np.zeros(4), 0.0)).max() > 0.1  # upright is not at rest
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = np.array([rng.uniform(-5, 5), rng.uniform(-0.5, 0.5), rng.uniform(-20, 20),
                      rng.uniform(-5, 5)])
        u = rng.uniform(-12, 12)
        ours = state_derivative(off.plant, x, u)[2:]  # x[1]: the tilt from the trim
        x_true = x + np.array([0.0, trim, 0.0, 0.0])
        assert_close(ours, lagrangian(x_true, u), rtol=1e-9, atol=1e-9, what=f"f at {x}")


def test_linear_model_is_the_lagrangians_linearization_at_the_trim(off, lagrangian):
    trim = closed_form_trim()
    x0 = np.array([0.0, trim, 0.0, 0.0])
    h = 1e-6
    a = np.zeros((4, 4))
    a[0, 2] = a[1, 3] = 1.0
    for k in range(4):
        e = np.zeros(4)
        e[k] = h
        a[2:, k] = (lagrangian(x0 + e, 0.0) - lagrangian(x0 - e, 0.0)) / (2 * h)
    b = np.zeros((4, 1))
    b[2:, 0] = (lagrangian(x0, h) - lagrangian(x0, -h)) / (2 * h)
    lm = linear_model(off.plant)
    assert_close(a, lm.A, rtol=1e-6, atol=1e-7 * np.abs(lm.A).max(), what="A")
    assert_close(b, lm.B, rtol=1e-6, atol=0, what="B")
    # the centred model's constants (no trim) are not that linearization
    assert np.abs(build_model(load_params(LAB)).linear.A[2:, 1] - lm.A[2:, 1]).max() \
        > 1e-3 * np.abs(lm.A[2:, 1]).max()


def test_yaw_inertia_is_that_of_the_parts_turned_to_the_trim(off):
    trim = closed_form_trim()
    c, s = math.cos(trim), math.sin(trim)

    def about_vertical(m, x, y, z, shape):  # R I R^T zz of a diagonal I, plus m (X^2 + y^2)
        ixx, _, izz = _moments(m, shape)
        return s * s * ixx + c * c * izz + m * ((x * c + z * s) ** 2 + y * y)

    ys = (0.0, 0.0, 0.0521)
    body = sum(n * about_vertical(m, x, y, z, sh)
               for (m, x, z, n, sh), y in zip(BODY_PARTS, ys, strict=True))
    rotors = 2 * about_vertical(ROTOR[0], ROTOR[1], 0.0427, ROTOR[2], ROTOR[3])
    yi = yaw_inertia(off.bodies, off.plant)
    assert_close(yi.body, body, rtol=1e-12, atol=0, what="J body")
    assert_close(yi.rotors, rotors, rtol=1e-12, atol=0, what="J rotors")


def test_a_trim_beyond_30_deg_is_refused_naming_the_key(tmp_path):
    path = tmp_path / "far.toml"
    path.write_text(offset_text(40.0), encoding="utf-8")  # 40 mm forward: about 45 deg
    with pytest.raises(ParameterError) as err:
        build_model(load_params(path))
    msg = str(err.value)
    assert err.value.key == "body"
    assert msg.startswith(f"{path}: body: ") and "trim tilt" in msg and "30 deg" in msg
    assert "\n" not in msg


def test_model_command_reports_the_trim_only_when_there_is_one(off_file, capsys):
    from balbot_cli.cli.app import main

    assert main(["model", str(off_file)]) == 0
    out = capsys.readouterr().out
    deg = math.degrees(closed_form_trim())
    m = re.search(r"^trim tilt +(-?[0-9.]+) deg", out, re.M)
    assert m, out
    assert_close(float(m.group(1)), deg, rtol=1e-3, atol=0, what="printed trim [deg]")
    assert main(["model", str(LAB)]) == 0
    assert "trim" not in capsys.readouterr().out


# --------------------------------------------------------------------------- closed loop
def test_simulate_settles_at_the_trim_with_zero_mean_voltage(off_file):
    from balbot_cli.sim.simulate import SimOptions, run_simulation

    trim = closed_form_trim()
    params = load_params(off_file)
    # noise-free: the equilibrium exactly (no torque at the trim: u -> 0)
    ideal = run_simulation(params, sim_opts=SimOptions(ideal_sensors=True, quantize_pwm=False,
                                                       t_end=15.0), firmware=True)
    assert not ideal.summary.fell
    assert ideal.theta_trim == pytest.approx(trim, rel=1e-12)
    assert_close(ideal.theta_true[-1], trim, rtol=0, atol=1e-5, what="final true tilt [rad]")
    assert_close(ideal.u_applied[-100:], 0.0, rtol=0, atol=2e-3, what="final voltage [V]")
    # the robot's sensors (noise, quantization, PWM): balanced about the trim, no mean torque
    noisy = run_simulation(params, firmware=True)
    assert noisy.summary.verdict == "settled"
    last = noisy.t >= noisy.t[-1] - 4.0
    assert_close(noisy.theta_true[last].mean(), trim, rtol=0, atol=math.radians(0.05),
                 what="mean true tilt [rad]")
    assert_close(noisy.u_applied[last].mean(), 0.0, rtol=0, atol=0.02, what="mean voltage [V]")


@pytest.mark.parametrize("firmware", [False, True])
def test_released_at_rest_at_the_trim_the_robot_does_not_move(off_file, firmware):
    """The trim is an equilibrium without torque: a robot let go there stays (a controller
    that held the tilt at 0 instead would push, and its integrator would wind up)."""
    from balbot_cli.sim.simulate import SimOptions, run_simulation

    res = run_simulation(load_params(off_file), firmware=firmware, sim_opts=SimOptions(
        ideal_sensors=True, quantize_pwm=False, theta0=0.0, t_end=2.0))
    # the exported firmware's division-free tilt reads the trim off by <= trim^5/30
    # (controller.fast_tilt): ~5e-7 rad here, a few 1e-5 V through K
    tol = 1e-9 if not firmware else 1e-3
    assert_close(res.u_applied, 0.0, rtol=0, atol=tol, what="voltage [V]")
    assert_close(res.x[:, 0], 0.0, rtol=0, atol=tol, what="gamma [rad]")


def test_batch_engine_equals_the_scalar_one_on_the_trim_robot(off):
    from balbot_cli.design.stages import DesignResult  # noqa: F401  (the stage's type)
    from balbot_cli.estimate.stage import build_filter
    from balbot_cli.firmware.config import controller_config
    from balbot_cli.sim.batch import BatchPlant, BatchSensors, run_batch
    from balbot_cli.sim.simulate import SimOptions, sensor_model, simulate

    dr = build_design(off.params)
    cfg = controller_config(dr, build_filter(off.params, ts=dr.design.Ts))
    robot, plant = off.params.robot, off.plant
    opts = SimOptions(ideal_sensors=True, t_end=3.0, theta0=0.05)
    one = simulate(cfg, plant, robot, opts)
    sm = sensor_model(robot, plant)
    res = run_batch(cfg, BatchPlant.from_params(plant, 1), BatchSensors.uniform(sm, 1), opts,
                    latency=robot.latency)
    assert_close(res.run(0)[1], one.x, rtol=0, atol=1e-12, what="batch x")


def test_c_header_states_the_trim_and_the_c_controller_holds_it(off_file, tmp_path):
    import fwtests

    from balbot_cli.cli.app import main

    out = tmp_path / "fw"
    assert main(["export-controller", str(off_file), "-o", str(out)]) == 0
    head = (out / "balbot_gains.h").read_text()

    def const(name):
        m = re.search(rf"static const float BALBOT_{name} = ([-0-9.e+]+)f;", head)
        assert m, name
        return float(m.group(1))
    trim = closed_form_trim()
    assert "#define BALBOT_HAS_TRIM 1" in head
    assert_close(const("THETA_TRIM"), trim, rtol=1e-7, atol=0, what="BALBOT_THETA_TRIM")
    assert_close([const("TRIM_ACC_X"), const("TRIM_ACC_Z")],
                 [-G * math.sin(trim), G * math.cos(trim)], rtol=1e-7, atol=0,
                 what="accelerometer at trim")
    lab = tmp_path / "lab"
    assert main(["export-controller", "-o", str(lab)]) == 0
    assert "TRIM" not in (lab / "balbot_gains.h").read_text()

    need("gcc")
    vectors = fwtests.fw.load_vectors(out)
    exp = vectors["samples"]
    assert {s["out"]["mode"] for s in exp} == {0, 1, 2}  # it arms at the trim, twice
    rows = fwtests.fw.replay_host(out, vectors)
    assert len(rows) == len(exp)
    v_max = load_params(off_file).robot.battery.voltage
    for f in ("mode", "fault", "saturated"):
        c = np.array([float(r[f]) for r in rows])
        p = np.array([float(s["out"][f]) for s in exp])
        assert (c == p).all(), f
    for f, tol in (("u_l", 1e-4 * v_max), ("u_r", 1e-4 * v_max), ("u_sum", 1e-4 * v_max),
                   ("theta", vectors["tolerance"]["angle_rad"])):
        c = np.array([float(r[f]) for r in rows])
        p = np.array([float(s["out"][f]) for s in exp])
        assert_close(c, p, rtol=0, atol=tol, what=f)
    # armed and still, the C estimates the true tilt, the trim
    armed = [i for i, s in enumerate(exp) if s["out"]["mode"] == 2]
    assert_close(float(rows[armed[0]]["theta"]), trim + 0.02, rtol=0, atol=0.01,
                 what="C tilt at arming [rad]")


# --------------------------------------------------------------------------- MuJoCo
def test_mujoco_offset_robot_rests_at_the_trim_with_the_same_linearization(off):
    mujoco = pytest.importorskip("mujoco")
    from balbot_cli.sim import mjcf

    robot = off.params.robot
    model, data = mjcf.compile_model(mjcf.robot_mjcf(robot, off.bodies, off.plant))
    pmap = mjcf.planar_map(model, off.plant)
    trim = closed_form_trim()

    def acc(x, u):
        mjcf.set_planar_state(model, data, pmap, x, u)
        mujoco.mj_forward(model, data)
        q = mjcf.constrained_qacc(model, data)
        return np.array([q[pmap.x] / pmap.r, q[pmap.pitch]])
    x0 = np.array([0.0, trim, 0.0, 0.0])  # MuJoCo's pitch is the true tilt
    assert_close(acc(x0, 0.0), [0.0, 0.0], rtol=0, atol=1e-9, what="MuJoCo at rest at trim")
    h = 1e-6
    a = np.zeros((4, 4))
    a[0, 2] = a[1, 3] = 1.0
    for k in range(4):
        e = np.zeros(4)
        e[k] = h
        a[2:, k] = (acc(x0 + e, 0.0) - acc(x0 - e, 0.0)) / (2 * h)
    b = np.zeros((4, 1))
    b[2:, 0] = (acc(x0, h) - acc(x0, -h)) / (2 * h)
    lm = off.linear
    assert_close(a, lm.A, rtol=1e-6, atol=1e-7 * np.abs(lm.A).max(), what="A (MuJoCo)")
    assert_close(b, lm.B, rtol=1e-6, atol=0, what="B (MuJoCo)")


def test_mujoco_3d_robot_balances_at_the_trim(off):
    pytest.importorskip("mujoco")
    from balbot_cli.estimate.stage import build_filter
    from balbot_cli.firmware.config import controller_config
    from balbot_cli.sim.verify import mujoco_closed_loop

    dr = build_design(off.params)
    cfg = controller_config(dr, build_filter(off.params, ts=dr.design.Ts))
    traj = mujoco_closed_loop(cfg, off.params.robot, off.bodies, off.plant,
                              theta0=math.radians(3.0), t_end=6.0)
    assert not traj.fell
    # both count the tilt from the trim (mujoco_closed_loop subtracts it from MuJoCo's true
    # tilt; balbot's state is theta' with the sensors at the true tilt): balbot follows it
    from balbot_cli.sim.simulate import SimOptions, simulate

    ours = simulate(cfg, off.plant, off.params.robot, SimOptions(
        ideal_sensors=True, theta0=math.radians(3.0), t_end=6.0,
        latency=0.0))
    n = min(ours.t.size, traj.t.size)
    assert_close(ours.x[:n, 1], traj.theta[:n], rtol=0, atol=math.radians(0.1),
                 what="balbot vs MuJoCo tilt from the trim [rad]")
    last = traj.t >= traj.t[-1] - 1.0
    assert_close(traj.theta[last], 0.0, rtol=0, atol=math.radians(0.05),
                 what="MuJoCo tilt from the trim [rad]")
    u = 0.5 * (traj.u_l + traj.u_r)
    assert_close(u[last].mean(), 0.0, rtol=0, atol=0.02, what="MuJoCo mean voltage [V]")


def test_the_report_states_the_trim(off_file):
    """Issue 30: the equilibrium is reported in the report too (the model section), with the
    closed-form tilt and the accelerometer reading at rest there."""
    from balbot_cli.render.report import build_report, render_html

    report = build_report(off_file, robust_runs=0, mujoco=False, tune=False, t_end=1.0)
    page = render_html(report)
    trim = closed_form_trim()
    m = re.search(r"<strong>Trim tilt (-?[0-9.]+) deg</strong> \((-?[0-9.e-]+) rad\)", page)
    assert m, "no trim line in the model section"
    assert float(m.group(2)) == pytest.approx(trim, rel=1e-5)
    assert float(m.group(1)) == pytest.approx(math.degrees(trim), rel=1e-3)
    fx = re.search(r"f_x = (-?[0-9.]+), f_z = (-?[0-9.]+) m/s²", page)
    assert fx and float(fx.group(1)) == pytest.approx(-G * math.sin(trim), rel=1e-4)
    assert float(fx.group(2)) == pytest.approx(G * math.cos(trim), rel=1e-4)
    centred = render_html(build_report(None, robust_runs=0, mujoco=False, tune=False,
                                       t_end=1.0))
    assert "Trim tilt" not in centred


def test_sweep_and_robust_see_the_loop_design_sees(off_file):
    """The accelerometer's lever at the trim (the IMU's offset along the trim vertical) is
    the same in every path that closes the implemented loop: a sweep row of the file's own
    weights equals `design`'s verdict numbers, and robust's nominal linear check its
    spectral radius (each path once used the IMU's raw height)."""
    from balbot_cli import api

    d = api.design(off_file)
    m = d.verdict.margins
    row = api.sweep(off_file, {"r": [float(d.design.weights.r)]})
    c = {k: float(v[0]) for k, v in row.columns.items() if np.asarray(v).dtype.kind == "f"}
    assert_close(c["spectral_radius_implemented"], d.verdict.spectral_radius, rtol=1e-9,
                 what="sweep vs design: max |z| as implemented")
    assert_close(c["phase_margin_implemented"], m.phase_deg, rtol=1e-6,
                 what="sweep vs design: phase margin as implemented")
    assert_close(c["gain_max_implemented"], m.gain_max, rtol=1e-6, what="upper gain margin")
    r = d.verdict.readiness
    peak = next(f for f in r.floors if f.name.startswith("peak voltage"))
    assert_close(c["peak_voltage"], peak.value, rtol=1e-6, what="sweep vs design: peak V")
