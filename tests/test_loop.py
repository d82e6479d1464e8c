"""The implemented loop (plant + estimator + integrator) against the simulator's controller.

Oracle 1: the simulator running the real Controller class on the linear plant with ideal
sensors and no PWM quantization is a linear system; the loop matrices must reproduce its
trajectory sample by sample.  Oracle 2: the margins, checked by eigenvalues of the loop
with scaled or phase-rotated gain (not by the frequency response that computes them).
"""

import math

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.design.loop import implemented_margins
from balbot_cli.design.stages import DesignOptions, build_design, build_loop
from balbot_cli.estimate.stage import build_filter
from balbot_cli.sim.simulate import SimOptions, simulate


@pytest.fixture(scope="module", params=[True, False], ids=["integral", "nominal"])
def case(request, lab):
    from balbot_cli.firmware.config import controller_config

    dr = build_design(lab, DesignOptions(integral=request.param))
    filt = build_filter(lab, ts=dr.design.Ts)
    return dr, filt, controller_config(dr, filt), build_loop(dr, filt)


def test_loop_matrices_reproduce_the_controller_in_the_simulator(lab, case):
    dr, filt, cfg, loop = case
    theta0 = 1e-4  # [rad]: the accelerometer's atan2/sin/cos stay nonlinear, O(theta^2)
    sim = simulate(cfg, dr.model.plant, lab.robot,
                   SimOptions(theta0=theta0, t_end=3.0, ideal_sensors=True, quantize_pwm=False,
                              plant_model="linear", substeps=20))
    # both take the robot's [timing] latency (tests/test_sim_latency.py: given latencies)
    assert sim.latency == loop.latency == lab.robot.latency
    # initial loop state = what the estimator holds after its start-up at the first sample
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
    for _ in range(len(sim.t)):
        xs.append(xi[:4].copy())
        us.append(float(-(loop.K @ xi)[0]))
        xi = closed @ xi
    xs, us = np.array(xs), np.array(us)
    for i in range(4):
        peak = np.abs(xs[:, i]).max()
        # the simulator integrates A x + B u by RK4 (20 steps per Ts), the loop uses the
        # exact ZOH, and the simulated accelerometer is the full nonlinear one: they agree
        # to RK4's error and O(theta0^2) = 1e-8, far below 1e-6 of each signal's peak
        assert_close(sim.x[:, i], xs[:, i], rtol=0, atol=1e-6 * peak, what=loop.labels[i])
    assert_close(sim.u_cmd, us, rtol=0, atol=1e-6 * np.abs(us).max(), what="u")


def _radius(loop, gain: complex) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(loop.Phi - gain * (loop.Gamma @ loop.K)))))


def test_implemented_gain_interval_by_eigenvalues(case):
    *_, loop = case
    m = implemented_margins(loop)
    assert 0 < m.gain_min < 1 < m.gain_max < math.inf
    for k in (m.gain_min * 1.001, 1.0, m.gain_max * 0.999):
        assert _radius(loop, k) < 1, k
    for k in (m.gain_min * 0.999, m.gain_max * 1.001):
        assert _radius(loop, k) > 1, k


def test_implemented_phase_margin_by_eigenvalues(case):
    *_, loop = case
    pm = math.radians(implemented_margins(loop).phase_deg)
    for sign in (1, -1):
        assert _radius(loop, np.exp(1j * sign * pm * 0.999)) < 1
    assert max(_radius(loop, np.exp(1j * s * pm * 1.001)) for s in (1, -1)) > 1


def test_the_estimator_costs_margin(case):
    # the estimator adds lag and feeds the input back through the accelerometer: for the lab
    # robot the loop as implemented has less upper gain margin and a smaller disk margin
    # than ideal state feedback (its phase margin may be larger: the lag moves crossover)
    dr, _, _, loop = case
    ideal, real = dr.design.margins, implemented_margins(loop)
    assert real.gain_max < ideal.gain_max and real.disk_alpha < ideal.disk_alpha
