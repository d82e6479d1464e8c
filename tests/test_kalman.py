"""The steady-state Kalman filter (balbot_cli/estimate/kalman.py) and the loop it closes
(balbot_cli/design/kalman_loop.py).

Oracles: python-control's ``dlqe`` (its own Riccati solve and gain formula) and a
time-varying Kalman filter written here, run to convergence; the separation principle (the
closed loop's eigenvalues are the LQR's and the estimator's, computed from the design and the
filter, not from the loop); the loop's matrices against the plant, the sensors (linearized
here by hand), the filter and the controller stepped one sample at a time here, with a
perturbation at the plant input that the controller does not know; the linearized specific
force against central differences of the nonlinear one; the noise against the simulator's
sensor model; the README's margin claims against the complementary filters' margins computed
here (the file's, and the best of a grid), and loop transfer recovery against the ideal
state-feedback loop with the latency built here.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.design.discretize import zoh_delayed
from balbot_cli.design.kalman_loop import (
    build_kalman,
    build_kalman_loop,
    kalman_verdict,
    loop_verdict,
)
from balbot_cli.design.readiness import peak_sensitivity
from balbot_cli.design.stages import DesignOptions, build_design, build_loop, loop_latency
from balbot_cli.errors import InputError
from balbot_cli.estimate.kalman import (
    KalmanSettings,
    kalman_gain,
    measurement_rows,
    sensor_noise,
)
from balbot_cli.estimate.stage import FilterOptions, build_filter
from balbot_cli.robot.params import load_params

ROOT = Path(__file__).resolve().parents[1]
BALBOA = ROOT / "params" / "balboa_32u4.toml"
PRESETS = ("lab", "balboa")


@pytest.fixture(scope="module")
def params(lab):
    return {"lab": lab, "balboa": load_params(BALBOA)}


@pytest.fixture(scope="module")
def designs(params):
    return {name: build_design(p) for name, p in params.items()}


def _margins(phi, gam, k, ts) -> dict[str, float] | None:
    """The five numbers of the README's table for a loop broken at the plant input."""
    from balbot_cli.design.lqr import loop_margins

    if not np.max(np.abs(np.linalg.eigvals(phi - gam @ k))) < 1.0:
        return None
    m = loop_margins(phi, gam, k, ts)
    return {"gm_down": -20.0 * math.log10(m.gain_min) if m.gain_min > 0 else math.inf,
            "gm_up": 20.0 * math.log10(m.gain_max) if math.isfinite(m.gain_max) else math.inf,
            "phase": m.phase_deg, "disk": m.disk_alpha,
            "peak_s": peak_sensitivity(phi, gam, k)}


def _at_least_as_wide(kal: dict[str, float], ref: dict[str, float]) -> list[str]:
    """The numbers where ``kal`` is narrower than ``ref`` (peak |S|: larger)."""
    worse = [k for k in ("gm_down", "gm_up", "phase", "disk") if kal[k] < ref[k]]
    return worse + (["peak_s"] if kal["peak_s"] > ref["peak_s"] else [])


def _match_eigenvalues(got: np.ndarray, want: np.ndarray, *, tol: float, zero_tol: float):
    """Every wanted eigenvalue matched to a distinct computed one (a defective eigenvalue 0
    of multiplicity m is computed to about eps^(1/m): ``zero_tol``)."""
    got = list(np.asarray(got, complex))
    assert len(got) == len(want)
    for z in sorted(np.asarray(want, complex), key=lambda v: -abs(v)):
        i = int(np.argmin([abs(g - z) for g in got]))
        limit = zero_tol if abs(z) < zero_tol else tol * max(1.0, abs(z))
        assert abs(got[i] - z) <= limit, (z, got[i])
        got.pop(i)


# --------------------------------------------------------------------------- the gain
@pytest.mark.slow  # importing python-control takes about 4 s
@pytest.mark.parametrize("name", PRESETS)
def test_gain_equals_python_control_dlqe(designs, name):
    """dlqe returns the predictor-form gain F L and the a priori covariance P (its own
    Riccati solve, scipy's Schur method; ours is the design floor's structured doubling)."""
    control = pytest.importorskip("control")
    gain = build_kalman(designs[name])
    m = gain.model
    l_pred, p, e = control.dlqe(m.F, m.Gw, m.C, m.Qw, m.R)
    scale = float(np.linalg.norm(p))
    assert_close(gain.P, p, rtol=1e-8, atol=1e-10 * scale, what="a priori covariance")
    assert_close(m.F @ gain.L, l_pred, rtol=1e-7, atol=1e-9 * np.abs(l_pred).max(),
                 what="predictor gain F L")
    # the filter form from dlqe's P, written out: L = P C' (C P C' + R)^-1
    l_filter = p @ m.C.T @ np.linalg.inv(m.C @ p @ m.C.T + m.R)
    assert_close(gain.L, l_filter, rtol=1e-7, atol=1e-9 * np.abs(l_filter).max(),
                 what="filter gain")
    _match_eigenvalues(gain.error_poles, e, tol=1e-7, zero_tol=1e-5)
    # scipy's solver through kalman_gain (its default) gives the same gain
    assert_close(kalman_gain(m).L, gain.L, rtol=1e-8, atol=1e-10 * np.abs(gain.L).max())


@pytest.mark.parametrize("name", PRESETS)
def test_time_varying_filter_converges_to_the_steady_state_gain(designs, name):
    """The plain covariance recursion from a wide prior (Joseph form), run until the slowest
    error mode has decayed by far more than the tolerance, reaches the steady-state gain."""
    gain = build_kalman(designs[name])
    m = gain.model
    n = m.n
    P = np.diag([1.0, 0.1, 1.0, 1.0] + [0.01] * (n - 4))
    eye = np.eye(n)
    slowest = float(np.max(np.abs(gain.error_poles)))
    steps = int(math.ceil(40.0 / -math.log(slowest)))  # rho^(2 steps) ~ e^-80
    for _ in range(steps):
        S = m.C @ P @ m.C.T + m.R
        L = P @ m.C.T @ np.linalg.inv(S)
        post = (eye - L @ m.C) @ P @ (eye - L @ m.C).T + L @ m.R @ L.T
        P = m.F @ post @ m.F.T + m.Q
    assert steps > 1000
    assert_close(L, gain.L, rtol=1e-7, atol=1e-9 * np.abs(gain.L).max(), what="gain")
    assert_close(post, gain.P_post, rtol=1e-6, atol=1e-9 * np.linalg.norm(gain.P_post),
                 what="a posteriori covariance")


def test_the_filter_has_the_robots_sensors_and_states(designs, params):
    m = build_kalman(designs["lab"]).model
    assert m.states == ("gamma", "theta", "gamma_dot", "theta_dot", "gyro_bias",
                        "voltage_dist", "torque_dist")
    assert m.outputs == ("enc", "gyro", "f_x", "f_z")
    # encoder gamma - theta; gyro theta_dot + bias; the accelerometer sees the disturbances
    assert_close(m.C[0], [1, -1, 0, 0, 0, 0, 0], rtol=0, atol=0)
    assert_close(m.C[1], [0, 0, 0, 1, 1, 0, 0], rtol=0, atol=0)
    assert_close(m.C[2:, 5:6], m.D[2:], rtol=1e-12, atol=0, what="voltage: a held input")
    # the bias walks, the disturbances are white (not carried forward)
    assert m.F[4, 4] == 1.0 and not m.F[5:].any()
    assert m.whole == 0 and build_kalman(designs["balboa"]).model.whole == 1


def test_settings_are_checked():
    for bad in ({"input_noise": -1.0}, {"torque_noise": math.nan},
                {"gyro_bias_walk": math.inf}, {"accel_noise_scale": 0.0},
                {"encoder_noise_scale": True}):
        with pytest.raises(InputError, match="kalman"):
            KalmanSettings(**bad)


# --------------------------------------------------------------------------- the sensors
def test_measurement_rows_are_the_linearized_specific_force():
    """Central differences of the nonlinear specific force (sensors.specific_force) of a
    tilted trim with the IMU off the body z axis: every first-order term."""
    from balbot_cli.robot.sensors import specific_force

    rng = np.random.default_rng(3)
    A = rng.normal(size=(4, 4))
    B = rng.normal(size=(4, 2))
    r, x_i, z_i, g, trim = 0.04, 0.012, 0.031, 9.81, math.radians(-7.0)
    c, d, rest = measurement_rows(A, B, imu_x=x_i, imu_z=z_i, theta_trim=trim, gravity=g,
                                  wheel_radius=r)

    def f(x, v):
        acc = A[2:] @ x + B[2:] @ v
        th = trim + x[1]
        return np.array(specific_force(math.sin(th), math.cos(th), x[3], acc[0], acc[1],
                                       r=r, imu_x=x_i, imu_z=z_i, g=g))

    h = 1e-6
    z4, z2 = np.zeros(4), np.zeros(2)
    assert_close(rest, f(z4, z2), rtol=1e-15, atol=1e-15)
    for j in range(4):
        e = np.eye(4)[j] * h
        assert_close(c[2:, j], (f(e, z2) - f(-e, z2)) / (2 * h), rtol=1e-7, atol=1e-8)
    for j in range(2):
        e = np.eye(2)[j] * h
        assert_close(d[2:, j], (f(z4, e) - f(z4, -e)) / (2 * h), rtol=1e-7, atol=1e-8)
    assert_close(c[:2], [[1, -1, 0, 0], [0, 0, 0, 1]], rtol=0, atol=0)
    assert not d[:2].any()


@pytest.mark.parametrize("name", PRESETS)
def test_sensor_noise_is_the_simulators(params, designs, name):
    """Encoder: the quantization of the simulator's counts (variance q^2/12); IMU: its
    per-sample rms plus the LSB's q^2/12 (the simulator's LSB is the chip's datasheet value,
    within a few per cent of 2 full_scale / 2^bits)."""
    from balbot_cli.sim.simulate import sensor_model

    robot, plant = params[name].robot, designs[name].model.plant
    sm = sensor_model(robot, plant)
    noise = sensor_noise(robot, plant.N)
    assert_close(noise.encoder ** 2, (1.0 / sm.counts_per_rad) ** 2 / 12.0, rtol=1e-12)
    assert_close(noise.gyro ** 2, sm.gyro_sigma ** 2 + sm.gyro_lsb ** 2 / 12.0, rtol=1e-2)
    assert_close(noise.accel ** 2, sm.acc_sigma ** 2 + sm.acc_lsb ** 2 / 12.0, rtol=1e-2)


# --------------------------------------------------------------------------- the loop
@pytest.mark.parametrize("name", PRESETS)
def test_separation_principle_without_latency_or_integrator(params, name):
    """Closed-loop eigenvalues = eig(Phi - Gamma K) (the LQR's, from the design) and
    eig(F (I - L C)) (the a priori estimation error's, from the filter), and two zeros:
    the voltage the motors hold and the command the controller remembers are equal in the
    closed loop (their difference dies in one sample) and the held voltage itself drives
    nothing but that difference."""
    dr = build_design(params[name], DesignOptions(integral=False))
    loop = build_kalman_loop(dr, latency=0.0)
    gain = build_kalman(dr, latency=0.0)
    d, m = dr.design, gain.model
    lqr = np.linalg.eigvals(d.Phi - d.Gamma @ np.asarray(d.K).reshape(1, 4))
    err = np.linalg.eigvals(m.F @ (np.eye(m.n) - gain.L @ m.C))
    want = np.concatenate([lqr, err, [0.0, 0.0]])
    got = np.linalg.eigvals(loop.Phi - loop.Gamma @ loop.K)
    assert "x_I" not in loop.labels and len(got) == 4 + 1 + m.n + 1
    _match_eigenvalues(got, want, tol=1e-9, zero_tol=1e-4)


def _step_by_step(dr, gain, *, steps: int, x0, delta, gyro_bias: float = 0.0):
    """Plant, sensors, filter and controller written out; ``delta[k]`` is added to the
    command at the plant input (the controller does not see it).  Returns the plant states,
    the controller's commands and the filter's posteriors."""
    d, lm, plant = dr.design, dr.model.linear, dr.model.plant
    robot = dr.model.params.robot
    m = gain.model
    dd = zoh_delayed(lm.A, lm.B, d.Ts, loop_latency(dr))
    w = dd.whole
    th_t = plant.theta_trim
    x_i, z_i = float(robot.imu.position[0]), float(robot.imu.position[2])
    x = np.array(x0, float)
    applied = [0.0] * (w + 2)            # applied[j] = voltage u_phys[k-1-j]
    cmd = [0.0] * (w + 1)                # cmd[j] = the controller's u[k-1-j]
    s = np.zeros(m.n)
    x_int = 0.0
    xs, us, posts = [], [], []
    for k in range(steps):
        u_before = applied[w]                                    # u_phys[k-1-d]
        gdd, tdd = lm.A[2:] @ x + lm.B[2:, 0] * u_before
        f_x = plant.r * gdd * math.cos(th_t) + z_i * tdd - plant.g * math.cos(th_t) * x[1]
        f_z = plant.r * gdd * math.sin(th_t) - x_i * tdd - plant.g * math.sin(th_t) * x[1]
        y = np.array([x[0] - x[1], x[3] + gyro_bias, f_x, f_z])
        post = s + gain.L @ (y - m.C @ s - m.D[:, 0] * cmd[w])
        u = float(-np.asarray(d.K) @ post[:4] - d.Ki * x_int)
        x_int += post[0]
        c = [u, *cmd]                                            # c[j] = u[k-j]
        s = m.F @ post + m.G0[:, 0] * c[w] + m.G1[:, 0] * c[w + 1]
        cmd = c[:w + 1]
        u_plant = u + float(delta[k])
        landing = u_plant if w == 0 else applied[w - 1]          # u_phys[k-d]
        xs.append(x.copy())
        us.append(u)
        posts.append(post)
        x = dd.Phi @ x + dd.Gamma0[:, 0] * landing + dd.Gamma1[:, 0] * applied[w]
        applied = [u_plant, *applied[:-1]]
    return np.array(xs), np.array(us), np.array(posts)


@pytest.mark.parametrize("name", PRESETS)
def test_loop_matrices_reproduce_plant_filter_and_controller(designs, name):
    """With the file's latency (lab: 4.59 ms, within a sample; Balboa: 5.01 ms, one whole
    sample and a fraction) and the integrator: xi[k+1] = Phi_L xi + Gamma_L (u + delta),
    u = -K_L xi, against the equations stepped here."""
    dr = designs[name]
    gain = build_kalman(dr)
    loop = build_kalman_loop(dr, gain=gain)
    steps = int(round(4.0 / dr.design.Ts))
    delta = 0.05 * np.random.default_rng(7).standard_normal(steps)
    x0 = [0.0, math.radians(1.0), 0.0, 0.0]
    xs, us, _ = _step_by_step(dr, gain, steps=steps, x0=x0, delta=delta)
    xi = np.zeros(len(loop.labels))
    xi[:4] = x0
    lx, lu = [], []
    for k in range(steps):
        u = float(-(loop.K @ xi)[0])
        lx.append(xi[:4].copy())
        lu.append(u)
        xi = loop.Phi @ xi + loop.Gamma[:, 0] * (u + delta[k])
    lx, lu = np.array(lx), np.array(lu)
    assert np.abs(xs[:, 1]).max() > 0.01 and np.abs(us).max() > 0.1  # it moved
    for i in range(4):
        assert_close(lx[:, i], xs[:, i], rtol=0, atol=1e-9 * np.abs(xs[:, i]).max(),
                     what=loop.labels[i])
    assert_close(lu, us, rtol=0, atol=1e-9 * np.abs(us).max(), what="command")


def test_the_filter_learns_a_constant_gyro_bias(designs):
    """The bias is a state: with a constant gyro bias the closed loop settles with the bias
    estimated and the tilt estimate on the true tilt (a first-order complementary filter
    keeps Tc b of tilt error)."""
    dr = designs["lab"]
    gain = build_kalman(dr)
    bias = 0.02  # [rad/s]
    tau = -dr.design.Ts / math.log(float(np.max(np.abs(gain.error_poles))))
    steps = int(round(30 * tau / dr.design.Ts))
    xs, _, posts = _step_by_step(dr, gain, steps=steps, x0=[0, 0, 0, 0],
                                 delta=np.zeros(steps), gyro_bias=bias)
    assert_close(posts[-1, 4], bias, rtol=1e-6, what="bias estimate")
    assert_close(posts[-1, 1], xs[-1, 1], rtol=0, atol=1e-6 * bias, what="tilt estimate")


@pytest.mark.parametrize("name", PRESETS)
def test_the_scenario_loop_closes_to_the_same_loop(designs, name):
    """``remembers_input`` (the loop the readiness scenarios run, the set-point's
    feedforward a command the filter knows) is the same closed loop."""
    dr = designs[name]
    a = build_kalman_loop(dr)
    b = build_kalman_loop(dr, remembers_input=True)
    assert a.labels == b.labels
    assert_close(b.Phi - b.Gamma @ b.K, a.Phi - a.Gamma @ a.K, rtol=0, atol=1e-12)
    assert not np.allclose(a.Gamma, b.Gamma)


# --------------------------------------------------------------------------- the verdict
def _complementary(params, dr, opts: FilterOptions | None = None):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        filt = build_filter(params, opts or FilterOptions(), ts=dr.design.Ts)
    loop = build_loop(dr, filt)
    return _margins(loop.Phi, loop.Gamma, loop.K, loop.Ts)


@pytest.mark.parametrize("name", PRESETS)
def test_verdict_is_ready_and_wider_than_the_files_complementary_filter(params, designs, name):
    """README: ready at the file's design and latency, and every margin at least as wide as
    with the file's complementary filter (computed here)."""
    dr = designs[name]
    v = kalman_verdict(dr)
    assert v.stable and v.level == "ready", v.readiness.summary()
    assert v.latency == loop_latency(dr) > 0.004
    assert v.estimator.method == "kalman" and v.estimator.order == 0
    loop = build_kalman_loop(dr)
    kal = _margins(loop.Phi, loop.Gamma, loop.K, loop.Ts)
    assert v.margins == loop_verdict(loop).margins
    peak = next(f.value for f in v.readiness.floors if f.name == "peak |S|")
    assert_close(peak, kal["peak_s"], rtol=1e-12)
    ref = _complementary(params[name], dr)
    assert _at_least_as_wide(kal, ref) == [], (kal, ref)


#: README's grid of complementary filters
GRID_FC = (0.05, 0.07, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0, 5.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", PRESETS)
def test_margins_at_least_those_of_the_best_complementary_filter(params, designs, name):
    """README: at least as wide, on all five numbers, as the complementary filter with the
    largest disk margin over orders 1-3, the four methods and crossovers 0.05-5 Hz (the grid
    computed here; the unstable ones left out)."""
    from balbot_cli.errors import OptionError, ParameterError
    from balbot_cli.estimate.filters import METHODS

    dr = designs[name]
    rows = []
    for order in (1, 2, 3):
        for method in METHODS:
            for fc in GRID_FC:
                try:
                    m = _complementary(params[name], dr,
                                       FilterOptions(order=order, fc=fc, method=method))
                except (OptionError, ParameterError):
                    continue  # above Nyquist, or an unstable forward-Euler filter
                if m is not None:
                    rows.append(m)
    assert len(rows) > 60
    best = max(rows, key=lambda r: r["disk"])
    loop = build_kalman_loop(dr)
    kal = _margins(loop.Phi, loop.Gamma, loop.K, loop.Ts)
    assert _at_least_as_wide(kal, best) == [], (kal, best)


def test_balboa_loop_recovers_the_lqr_loop_with_the_latency(designs):
    """README: on the Balboa the Kalman loop's margins are those of ideal state feedback
    with the latency (loop transfer recovery), built here with delay_loop."""
    from balbot_cli.design.loop import delay_loop

    dr = designs["balboa"]
    d, lm = dr.design, dr.model.linear
    phi = np.zeros((6, 6))
    phi[:4, :4] = d.Phi
    phi[5, 0] = phi[5, 5] = 1.0          # x_I += gamma
    gam = np.zeros((6, 1))
    gam[:4] = d.Gamma
    gam[4, 0] = 1.0                      # u_held
    k = np.zeros((1, 6))
    k[0, :4] = d.K
    k[0, 5] = d.Ki
    dd = zoh_delayed(lm.A, lm.B, d.Ts, loop_latency(dr))
    ideal = _margins(*delay_loop(phi, gam, k, dd.Gamma0, dd.Gamma1, dd.whole), d.Ts)
    loop = build_kalman_loop(dr)
    kal = _margins(loop.Phi, loop.Gamma, loop.K, loop.Ts)
    for key in ("gm_down", "gm_up", "phase", "disk", "peak_s"):
        assert_close(kal[key], ideal[key], rtol=0.01, what=key)


def test_kalman_paths_import_no_scipy():
    """The filter's module imports no scipy; the design floor's filter (structured doubling)
    and its loop stay free of scipy.linalg and scipy.optimize."""
    code = ("import sys\n"
            "import balbot_cli.estimate.kalman\n"
            "assert 'scipy' not in sys.modules, 'module import'\n"
            "from balbot_cli.robot.params import load_params\n"
            "from balbot_cli.design.stages import build_design\n"
            "from balbot_cli.design.kalman_loop import kalman_verdict\n"
            "kalman_verdict(build_design(load_params()))\n"
            "heavy = [m for m in ('scipy.linalg', 'scipy.optimize') if m in sys.modules]\n"
            "assert not heavy, heavy\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


# --------------------------------------------------------------------------- the file's keys
def _kalman_file(tmp_path, extra: str = "") -> Path:
    from balbot_cli.robot.params import default_params_text

    text = default_params_text()
    old = "[estimator]\n"
    assert text.count(old) == 1
    path = tmp_path / "kalman.toml"
    path.write_text(text.replace(old, old + 'kind = "kalman"\n' + extra), "utf-8")
    return path


def test_kind_kalman_makes_the_verdict_the_filters(tmp_path, capsys):
    """`[estimator] kind = "kalman"`: `balbot design` judges the loop with the Kalman
    filter (its margins are kalman_verdict's, computed here from the design), and the
    file's noise keys, in any unit, are the filter's settings."""
    import json

    from balbot_cli.cli.app import main
    from balbot_cli.design.kalman_loop import kalman_verdict
    from balbot_cli.estimate.kalman import KalmanSettings, file_settings

    path = _kalman_file(tmp_path)
    dr = build_design(load_params(path))
    want = kalman_verdict(dr, settings=KalmanSettings())
    assert main(["design", str(path), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["implemented"]["estimator"]["method"] == "kalman"
    for key in ("gain_min", "gain_max", "phase_deg"):
        assert got["margins_implemented"][key] == pytest.approx(getattr(want.margins, key),
                                                                rel=1e-9)
    assert got["margins_implemented"]["disk"]["alpha"] == pytest.approx(
        want.margins.disk_alpha, rel=1e-9)
    assert got["verdict"]["level"] == want.level == "ready"

    tuned = _kalman_file(tmp_path, 'input_noise = "50 mV/sqrt(Hz)"\n'
                         'gyro_bias_walk = "0.01 deg/s/sqrt(s)"\n')
    s = file_settings(load_params(tuned).robot.estimator)
    assert s.input_noise == pytest.approx(0.05, rel=1e-12)
    assert s.gyro_bias_walk == pytest.approx(math.radians(0.01), rel=1e-12)
    other = kalman_verdict(build_design(load_params(tuned)))
    assert abs(other.margins.phase_deg - want.margins.phase_deg) > 0.1


@pytest.mark.parametrize("command", [
    ["report", "-o", "{out}/r"], ["sweep", "--r", "100,1000"], ["tune", "-o", "{out}/t.html"]])
def test_commands_without_the_filters_runtime_refuse_it(command, tmp_path, capsys):
    """The Kalman filter runs in the simulator, robust, compare, MuJoCo
    (tests/test_kalman_runtime.py) and the C (tests/test_kalman_firmware.py), not in the
    report or the sweeps yet: each of these refuses kind = "kalman" in one line naming the
    key (exit 2), writing nothing, instead of running the complementary filter under a
    Kalman verdict."""
    from balbot_cli.cli.app import main

    path = _kalman_file(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    args = [a.format(out=out) for a in command]
    assert main([args[0], str(path), *args[1:]]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "estimator.kind" in err[0] and "kalman" in err[0], err
    assert list(out.iterdir()) == []


def test_design_prints_both_estimators_side_by_side(tmp_path, capsys):
    """`balbot design` judges the same gains with both estimators: the table's rows and the
    JSON's ``estimators`` are the two verdicts (each computed here on its own path), the
    file's kind marked; an unstable Kalman loop's advice talks about the Kalman filter."""
    import dataclasses
    import json

    from balbot_cli.cli.app import main
    from balbot_cli.design.kalman_loop import kalman_verdict
    from balbot_cli.design.loop import Verdict
    from balbot_cli.design.stages import build_verdict

    params = load_params()
    dr = build_design(params)
    comp = build_verdict(dr, build_filter(params, FilterOptions(), ts=dr.design.Ts))
    kal = kalman_verdict(dr)
    assert main(["design", "--json"]) == 0
    est = json.loads(capsys.readouterr().out)["estimators"]
    assert est["complementary"]["in_use"] and not est["kalman"]["in_use"]
    for kind, v in (("complementary", comp), ("kalman", kal)):
        assert est[kind]["level"] == v.level
        assert est[kind]["margins"]["phase_deg"] == pytest.approx(v.margins.phase_deg,
                                                                  rel=1e-12)
    assert main(["design"]) == 0
    out = capsys.readouterr().out
    table = out[out.index("Estimators as implemented"):out.index("Ready to flash")]
    assert f"{kal.margins.phase_deg:.3g}" in table and f"{comp.margins.phase_deg:.3g}" in table
    assert "*  complementary" in table
    bad = dataclasses.replace(kal, stable=False, spectral_radius=1.01)
    assert isinstance(bad, Verdict) and "Kalman filter" in bad.advice()
    assert "crossover" not in bad.advice()


def test_a_filter_the_noise_keys_cannot_make(tmp_path, capsys):
    """No process noise on the plant (input_noise = torque_noise = 0): nothing excites its
    unstable mode, so the Riccati equation has no stabilizing solution (input_noise = 0
    alone is on the edge: a filter with an error pole 4e-8 inside the unit circle, made or
    not by round-off): a complementary robot's `design` still runs and says so in the Kalman
    row; with kind = "kalman" it is one keyed line naming [estimator], exit 2."""
    from balbot_cli.cli.app import main
    from balbot_cli.robot.params import default_params_text

    text = default_params_text().replace("[estimator]\n", "[estimator]\ninput_noise = 0\n"
                                         "torque_noise = 0\n")
    path = tmp_path / "zero.toml"
    path.write_text(text, "utf-8")
    assert main(["design", str(path)]) == 0
    assert "kalman: no filter: " in capsys.readouterr().out
    path.write_text(text.replace("[estimator]\n", '[estimator]\nkind = "kalman"\n'), "utf-8")
    assert main(["design", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ": estimator: " in err[0] and "input_noise" in err[0]
