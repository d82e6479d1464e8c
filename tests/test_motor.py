"""The DC gearmotor against its own electrical equation and its datasheet.

Oracles written here, not read from balbot_cli.robot.plant:

* the lab datasheet (/work/shared/reference/lab_robot.md): 12 V, 110 oz*in stall torque at
  the output, 5 A stall current, 350 rpm no-load speed at the output, 0.3 A no-load
  current, gear ratio N = 30;
* the armature equation with the inductance neglected (handout):
  ``i = (u - k_e omega_m) / R_a``, ``omega_m = N (gamma_dot - theta_dot)``, the load-side
  torque of one motor ``tau = N k_t i``, two motors, and the generalized torques
  ``xi_gamma = 2 tau - 2 (B + B_w) gamma_dot + 2 B theta_dot``,
  ``xi_theta = -2 tau + 2 B gamma_dot - 2 B theta_dot`` (handout).

Dropping a factor N, k_t, k_e, R_a or the 2 of the two motors from the model changes the
numbers below by 30x or 2x, far outside 1e-12.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.robot.plant import friction_matrix, input_vector, linear_model, state_derivative

# --- the lab datasheet (reference table), SI by hand -----------------------------------
OZF_IN = 0.028349523125 * 9.80665 * 0.0254  # ounce-force inch [N m] (avoirdupois oz, g0)
U_N = 12.0
TAU_STALL_OUT = 110.0 * OZF_IN  # at the gearbox output
I_STALL = 5.0
OMEGA_NL_OUT = 350.0 * 2.0 * math.pi / 60.0  # at the gearbox output [rad/s]
I_NL = 0.3
N = 30.0
B_GEARBOX = 0.025  # load side, per motor
B_WHEEL = 0.0015


def _datasheet_constants():
    """R_a, k_t, k_e, B_m as the lab derives them (reference, 'Derived as in the lab')."""
    r_a = U_N / I_STALL
    k_t = (TAU_STALL_OUT / N) / I_STALL
    omega_0 = OMEGA_NL_OUT * N
    k_e = (U_N - r_a * I_NL) / omega_0
    b_m = k_t * I_NL / omega_0
    return r_a, k_t, k_e, b_m


def test_ounce_force_inch_is_the_reference_figure():
    # the reference rounds 1 oz*in to 0.706e-2 N*m
    assert_close(OZF_IN, 0.706e-2, rtol=0.0005 / 0.706)  # half a unit of the 3rd digit


def test_motor_constants_from_the_datasheet(lab_model):
    m = lab_model.plant.motor
    r_a, k_t, k_e, b_m = _datasheet_constants()
    assert_close([m.R_a, m.k_t, m.k_e, m.B_m], [r_a, k_t, k_e, b_m], rtol=1e-12)
    assert_close(m.R_a, 2.4, rtol=1e-15)


def _motor_steady_state(m, u, tau_load_motor_side):
    """Steady state of one motor shaft, J omega_dot = k_t i - B_m omega - tau_load = 0
    with i = (u - k_e omega)/R_a: a 2x2 linear system in (omega, i)."""
    a = np.array([[m.k_e, m.R_a], [-m.B_m, m.k_t]])
    return np.linalg.solve(a, [u, tau_load_motor_side])


def test_no_load_speed_and_current_recovered_from_the_model(lab_model):
    m = lab_model.plant.motor
    omega, i = _motor_steady_state(m, U_N, 0.0)
    assert_close(omega / N * 60.0 / (2.0 * math.pi), 350.0, rtol=1e-12, what="no-load rpm")
    assert_close(i, I_NL, rtol=1e-12, what="no-load current")


def test_stall_torque_and_current_recovered_from_the_model(lab_model):
    m = lab_model.plant.motor
    i_stall = U_N / m.R_a  # omega = 0: no back-EMF
    assert_close(i_stall, I_STALL, rtol=1e-12)
    # torque available at the output with the shaft held: N k_t i (friction is viscous)
    assert_close(N * m.k_t * i_stall / OZF_IN, 110.0, rtol=1e-12, what="stall oz*in")
    # the steady state with that load torque on the shaft is standstill
    omega, i = _motor_steady_state(m, U_N, m.k_t * i_stall)
    assert_close([omega, i], [0.0, I_STALL], rtol=1e-12, atol=1e-12)


def _generalized_torques(gd, td, u):
    """xi = [xi_gamma, xi_theta] of the handout, the motor written out here."""
    r_a, k_t, k_e, b_m = _datasheet_constants()
    b = B_GEARBOX + N ** 2 * b_m  # load-side gearbox friction + reflected motor friction
    omega_m = N * (gd - td)
    i = (u - k_e * omega_m) / r_a
    tau = N * k_t * i  # one motor, load side
    return np.array([2 * tau - 2 * (b + B_WHEEL) * gd + 2 * b * td,
                     -2 * tau + 2 * b * gd - 2 * b * td])


def test_friction_matrix_with_back_emf_and_input_vector(lab_model):
    p = lab_model.plant
    # xi is affine in (q_dot, u): F_v' = -d xi / d q_dot, tau' = d xi / d u, exactly by columns
    xi0 = _generalized_torques(0.0, 0.0, 0.0)
    fv_prime = -np.column_stack([_generalized_torques(1.0, 0.0, 0.0) - xi0,
                                 _generalized_torques(0.0, 1.0, 0.0) - xi0])
    tau_per_volt = _generalized_torques(0.0, 0.0, 1.0) - xi0
    assert_close(friction_matrix(p), fv_prime, rtol=1e-12)
    assert_close(lab_model.linear.Fv_motor, fv_prime, rtol=1e-12)
    assert_close(input_vector(p), tau_per_volt, rtol=1e-12)
    # the back-EMF part alone: 2 N^2 k_t k_e / R_a on the slip speed
    r_a, k_t, k_e, _ = _datasheet_constants()
    be = 2 * N ** 2 * k_t * k_e / r_a
    assert_close(fv_prime - lab_model.linear.Fv, be * np.array([[1, -1], [-1, 1]]), rtol=1e-12)
    assert_close(friction_matrix(p, with_back_emf=False), lab_model.linear.Fv, rtol=0)


def _mass_matrix(p, theta):
    """Handout's M(q) written here from the plant's body constants."""
    m11 = 2 * p.I_w + 2 * N ** 2 * p.I_rot + (p.m_b + 2 * p.m_w + 2 * p.m_rot) * p.r ** 2
    lever = p.m_b * p.l + 2 * p.m_rot * p.z_rot
    m12 = 2 * N * (1 - N) * p.I_rot + lever * p.r * math.cos(theta)
    m22 = p.I_b + 2 * (1 - N) ** 2 * p.I_rot + p.m_b * p.l ** 2 + 2 * p.m_rot * p.z_rot ** 2
    return np.array([[m11, m12], [m12, m22]]), lever


@pytest.mark.parametrize("x, u", [
    ([0.0, 0.0, 3.0, -1.0], 0.0),     # rolling, motor as a generator
    ([0.4, 0.08, 1.5, 0.7], 6.0),     # driven, tilted
    ([0.0, -0.3, -20.0, 2.0], -11.1),  # fast reverse at full battery voltage
])
def test_nonlinear_dynamics_with_the_motor_equation(lab_model, x, u):
    p = lab_model.plant
    _, theta, gd, td = x
    m, lever = _mass_matrix(p, theta)
    # M q_dd + C q_d + g = xi: C q_d = [-lever r sin(theta) td^2, 0], g = [0, -lever g sin]
    rhs = _generalized_torques(gd, td, u) - np.array(
        [-lever * p.r * math.sin(theta) * td ** 2, -lever * p.g * math.sin(theta)])
    qdd = np.linalg.solve(m, rhs)
    assert_close(state_derivative(p, np.array(x), u), [gd, td, *qdd], rtol=1e-10, atol=1e-12)


def test_linear_B_is_M_inverse_times_the_input_vector(lab_model):
    p = lab_model.plant
    m, _ = _mass_matrix(p, 0.0)
    tau = _generalized_torques(0.0, 0.0, 1.0) - _generalized_torques(0.0, 0.0, 0.0)
    lm = linear_model(p)
    assert_close(lm.B[2:, 0], np.linalg.solve(m, tau), rtol=1e-12)
    assert_close(lm.B[:2, 0], [0.0, 0.0], rtol=0, atol=0)
