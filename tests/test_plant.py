"""The plant model against independent oracles.

* a sympy Lagrangian derivation from the bodies' kinematics (not the handout's
  final formulas): M(q), C(q, q_dot) q_dot, g(q), F_v from a Rayleigh dissipation;
* finite-difference linearization of the nonlinear dynamics vs the analytic A, B;
* the open-loop poles as roots of det(M s^2 + Fv' s + G);
* energy conservation of the frictionless, open-circuit plant;
* the datasheet-to-constants conversion from the unit definitions.
"""

import math

import numpy as np
import pytest
from conftest import assert_close, lazy_import

from balbot_cli.robot.plant import (
    coriolis_matrix,
    energy,
    friction_matrix,
    gravity_vector,
    input_vector,
    mass_matrix,
    state_derivative,
)

sp = lazy_import("sympy")


@pytest.fixture(scope="module")
def lagrange():
    """Equations of motion derived symbolically from positions and energies."""
    t = sp.symbols("t")
    gam, th = sp.Function("gamma")(t), sp.Function("theta")(t)
    mb, l, Ib, mw, Iw, r, mr, Ir, zr, N, g = sp.symbols(  # noqa: E741
        "m_b l I_b m_w I_w r m_rot I_rot z_rot N g", real=True)
    B, Bw, tau = sp.symbols("B B_w tau", real=True)

    def pos(z):  # a point at height z on the body's z axis, in the world frame (x, z)
        return sp.Matrix([r * gam + z * sp.sin(th), z * sp.cos(th)])

    def kin(m, p):
        v = p.diff(t)
        return sp.Rational(1, 2) * m * (v.T * v)[0]

    th_rot = th + N * (gam - th)  # gearbox: rotor turns N times the wheel w.r.t. the body
    T = (kin(mb, pos(l)) + sp.Rational(1, 2) * Ib * th.diff(t) ** 2            # body
         + 2 * kin(mw, pos(0)) + 2 * sp.Rational(1, 2) * Iw * gam.diff(t) ** 2  # wheels
         + 2 * kin(mr, pos(zr)) + 2 * sp.Rational(1, 2) * Ir * th_rot.diff(t) ** 2)  # rotors
    U = mb * g * pos(l)[1] + 2 * mr * g * pos(zr)[1]
    slip = gam.diff(t) - th.diff(t)
    D = sp.Rational(1, 2) * 2 * B * slip**2 + sp.Rational(1, 2) * 2 * Bw * gam.diff(t) ** 2
    power = 2 * tau * slip  # each motor acts between body and wheel
    L = T - U
    q = [gam, th]
    qd = [x.diff(t) for x in q]
    eoms = []
    for qi, qdi in zip(q, qd, strict=False):
        xi = sp.diff(power, qdi) - sp.diff(D, qdi)
        eoms.append(sp.expand(sp.diff(L, qdi).diff(t) - sp.diff(L, qi) - xi))
    a1, a2, v1, v2, p1, p2 = sp.symbols("a1 a2 v1 v2 p1 p2")
    subs = {gam.diff(t, 2): a1, th.diff(t, 2): a2}
    eoms = [e.subs(subs) for e in eoms]
    subs = {gam.diff(t): v1, th.diff(t): v2}
    eoms = [e.subs(subs) for e in eoms]
    subs = {gam: p1, th: p2}
    eoms = [e.subs(subs) for e in eoms]
    M = sp.Matrix(2, 2, lambda i, j: sp.diff(eoms[i], [a1, a2][j]))
    rest = [sp.expand(e - sum(M[i, j] * [a1, a2][j] for j in range(2))) for i, e in enumerate(eoms)]
    grav = [r_.subs({v1: 0, v2: 0, tau: 0}) for r_ in rest]
    fric = sp.Matrix(2, 2, lambda i, j: sp.diff(rest[i], [v1, v2][j]).subs(
        {v1: 0, v2: 0, p2: 0}))
    tau_gen = [-sp.diff(r_, tau) for r_ in rest]
    velocity_terms = [sp.expand(r_ - grav[i] + tau_gen[i] * tau
                                - sum(fric[i, j] * [v1, v2][j] for j in range(2)))
                      for i, r_ in enumerate(rest)]
    syms = (mb, l, Ib, mw, Iw, r, mr, Ir, zr, N, g, B, Bw)
    return {
        "M": sp.lambdify((p2, *syms), M, "numpy"),
        "g": sp.lambdify((p2, *syms), sp.Matrix(grav), "numpy"),
        "Fv": sp.lambdify(syms, fric, "numpy"),
        "tau": sp.lambdify(syms, sp.Matrix(tau_gen), "numpy"),
        "Cqd": sp.lambdify((p2, v1, v2, *syms), sp.Matrix(velocity_terms), "numpy"),
    }


def _syms(p):
    return (p.m_b, p.l, p.I_b, p.m_w, p.I_w, p.r, p.m_rot, p.I_rot, p.z_rot, p.N, p.g, p.B,
            p.B_w)


@pytest.mark.parametrize("theta", [0.0, 0.3, -1.1, 2.5])
def test_mass_gravity_coriolis_match_symbolic_lagrangian(lab_model, lagrange, theta):
    p = lab_model.plant
    s = _syms(p)
    assert_close(mass_matrix(p, theta), lagrange["M"](theta, *s), rtol=1e-12, atol=1e-18)
    assert_close(gravity_vector(p, theta), np.ravel(lagrange["g"](theta, *s)), rtol=1e-12,
                 atol=1e-15)
    qd = np.array([0.7, -1.9])
    c = coriolis_matrix(p, theta, qd[1]) @ qd
    assert_close(c, np.ravel(lagrange["Cqd"](theta, *qd, *s)), rtol=1e-12, atol=1e-15)


def test_friction_and_input_match_symbolic_lagrangian(lab_model, lagrange):
    p = lab_model.plant
    s = _syms(p)
    assert_close(friction_matrix(p, with_back_emf=False), lagrange["Fv"](*s), rtol=1e-12)
    # per unit motor torque the generalized torques are [2, -2]; per volt: N k_t / R_a times it
    per_volt = p.N * p.motor.k_t / p.motor.R_a
    assert_close(input_vector(p), per_volt * np.ravel(lagrange["tau"](*s)), rtol=1e-12)


def test_linear_matrices_match_the_symbolic_model_at_upright(lab_model, lagrange):
    lm, p = lab_model.linear, lab_model.plant
    s = _syms(p)
    assert_close(lm.M, lagrange["M"](0.0, *s), rtol=1e-12)
    # G = d g(q)/d q at theta = 0, by central differences of the symbolic g
    h = 1e-6
    dg = (np.ravel(lagrange["g"](h, *s)) - np.ravel(lagrange["g"](-h, *s))) / (2 * h)
    assert_close(lm.G[:, 1], dg, rtol=1e-8, atol=1e-12)
    assert_close(lm.G[:, 0], [0, 0], rtol=0, atol=0)


def test_numeric_linearization_recovers_A_and_B(lab_model):
    lm, p = lab_model.linear, lab_model.plant
    x0 = np.zeros(4)
    h = 1e-6
    a_fd = np.column_stack([
        (state_derivative(p, x0 + h * e, 0.0) - state_derivative(p, x0 - h * e, 0.0)) / (2 * h)
        for e in np.eye(4)])
    b_fd = (state_derivative(p, x0, h) - state_derivative(p, x0, -h)) / (2 * h)
    assert_close(a_fd, lm.A, rtol=1e-6, atol=1e-9)
    assert_close(b_fd, lm.B[:, 0], rtol=1e-6, atol=1e-9)


def test_open_loop_poles_are_roots_of_the_characteristic_polynomial(lab_model):
    lm = lab_model.linear
    # det(M s^2 + Fv' s + G) as a polynomial in s (independent of the eigenvalue solver)
    m, f, g = lm.M, lm.Fv_motor, lm.G
    p11 = np.array([m[0, 0], f[0, 0], g[0, 0]])
    p12 = np.array([m[0, 1], f[0, 1], g[0, 1]])
    p21 = np.array([m[1, 0], f[1, 0], g[1, 0]])
    p22 = np.array([m[1, 1], f[1, 1], g[1, 1]])
    char = np.polysub(np.polymul(p11, p22), np.polymul(p12, p21))
    roots = np.sort_complex(np.roots(char).astype(complex))
    assert_close(np.sort_complex(lm.poles), roots, rtol=1e-9, atol=1e-9)
    assert sum(1 for s in lm.poles if s.real > 1e-9) == 1  # the inverted pendulum mode
    assert lm.controllable


def test_mass_matrix_is_positive_definite_at_any_tilt(lab_model):
    p = lab_model.plant
    for theta in np.linspace(-np.pi, np.pi, 37):
        assert np.all(np.linalg.eigvalsh(mass_matrix(p, theta)) > 0)


def test_datasheet_constants_from_unit_definitions(lab_model):
    m = lab_model.plant.motor
    ozf_in = 0.028349523125 * 9.80665 * 0.0254  # avoirdupois ounce-force times inch [N m]
    omega_0 = 350 * 30 * 2 * math.pi / 60  # motor-side no-load speed [rad/s]
    assert_close(m.R_a, 12 / 5, rtol=1e-15)
    assert_close(m.k_t, 110 * ozf_in / 30 / 5, rtol=1e-12)
    assert_close(m.k_e, (12 - 2.4 * 0.3) / omega_0, rtol=1e-12)
    assert_close(m.B_m, m.k_t * 0.3 / omega_0, rtol=1e-12)
    assert_close(lab_model.plant.B, 0.025 + 900 * m.B_m, rtol=1e-12)


def test_frictionless_open_circuit_plant_conserves_energy(lab_model):
    from scipy.integrate import solve_ivp

    p = lab_model.plant.frictionless()
    x0 = np.array([0.0, math.radians(5), 0.0, 0.0])
    sol = solve_ivp(lambda t, x: state_derivative(p, x, 0.0), (0.0, 1.0), x0, method="DOP853",
                    rtol=1e-12, atol=1e-12, dense_output=False, t_eval=np.linspace(0, 1, 51))
    e = energy(p, sol.y.T)
    assert abs(sol.y[1, -1]) > 0.5  # it really fell
    assert np.max(np.abs(e - e[0])) / abs(e[0]) < 1e-9
