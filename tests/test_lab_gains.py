"""The lab robot's gains against an independent solve of the handout's design.

Everything the oracle needs is written here from the reference table
(/work/shared/reference/lab_robot.md) and the handout: the parts -> the composite body by
the parallel-axis theorem in scalar closed form -> M, F_v', G, tau' by the handout's
formulas -> A, B -> the exact ZOH by a matrix exponential (scipy.linalg.expm) -> the
augmented model of the handout's robust tracking -> scipy.linalg.solve_discrete_are with
Bryson's weights from the lab file's [design] values.  Nothing comes from balbot_cli but
the numbers under test (and no golden file).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import scipy.linalg as sla
from conftest import assert_close

from balbot_cli.design.stages import build_design

# --- the reference table, SI -----------------------------------------------------------
# (mass, (depth x, width y, height z) or (radius, height along y), CoM (x, y, z)), left parts
CHASSIS = (0.456, (0.080, 0.160, 0.119), (0.0, 0.0, 0.080))
BATTERY = (0.320, (0.044, 0.136, 0.026), (0.0, 0.0, 0.044))
GEARMOTOR = 0.215
STATOR = (0.65 * GEARMOTOR, (0.017, 0.0681), (0.0, 0.0521, -0.007))  # x2, mirrored in y
ROTOR = (0.35 * GEARMOTOR, (0.9 * 0.017, 0.0307), (0.0, 0.0427, -0.007))
WHEEL = (0.050, (0.034, 0.026), (0.0, 0.100, 0.0))
G0 = 9.81  # the lab file's gravity
# motor (see tests/test_motor.py for the datasheet check)
OZF_IN = 0.028349523125 * 9.80665 * 0.0254
U_N, TAU_S_OUT, I_S, W0_OUT, I_0, N = 12.0, 110 * OZF_IN, 5.0, 350 * 2 * math.pi / 60, 0.3, 30
B_GEARBOX, B_WHEEL = 0.025, 0.0015
# [design] of the lab file
TS = 0.01
GAMMA_MAX, THETA_MAX, U_MAX, RHO, Q_I = math.pi / 18, math.pi / 360, 1.0, 500.0, 0.1


def _body():
    """Composite of chassis + battery + two stators: mass, CoM z, (Ixx, Iyy, Izz)."""
    parts = []  # (m, x, y, z, Ixx, Iyy, Izz) about each part's own CoM
    for m, (d, w, h), (x, y, z) in (CHASSIS, BATTERY):
        parts.append((m, x, y, z, m * (w * w + h * h) / 12, m * (d * d + h * h) / 12,
                      m * (w * w + d * d) / 12))
    m, (r, h), (x, y, z) = STATOR
    t = m * (3 * r * r + h * h) / 12
    for sy in (1.0, -1.0):
        parts.append((m, x, sy * y, z, t, m * r * r / 2, t))
    mass = sum(p[0] for p in parts)
    zc = sum(p[0] * p[3] for p in parts) / mass
    xc = sum(p[0] * p[1] for p in parts) / mass
    yc = sum(p[0] * p[2] for p in parts) / mass
    ixx = sum(p[4] + p[0] * ((p[2] - yc) ** 2 + (p[3] - zc) ** 2) for p in parts)
    iyy = sum(p[5] + p[0] * ((p[1] - xc) ** 2 + (p[3] - zc) ** 2) for p in parts)
    izz = sum(p[6] + p[0] * ((p[1] - xc) ** 2 + (p[2] - yc) ** 2) for p in parts)
    return mass, (xc, yc, zc), (ixx, iyy, izz)


def _linear_model():
    m_b, (_, _, l), (_, i_b, _) = _body()  # noqa: E741 - the handout's name
    m_w, (r, _), _ = WHEEL
    i_w = m_w * r * r / 2
    m_rot, (r_rot, _), (_, _, z_rot) = ROTOR
    i_rot = m_rot * r_rot * r_rot / 2
    r_a = U_N / I_S
    k_t = TAU_S_OUT / N / I_S
    k_e = (U_N - r_a * I_0) / (W0_OUT * N)
    b_m = k_t * I_0 / (W0_OUT * N)
    b = B_GEARBOX + N ** 2 * b_m
    lever = m_b * l + 2 * m_rot * z_rot
    m = np.array([
        [2 * i_w + 2 * N ** 2 * i_rot + (m_b + 2 * m_w + 2 * m_rot) * r ** 2,
         2 * N * (1 - N) * i_rot + lever * r],
        [2 * N * (1 - N) * i_rot + lever * r,
         i_b + 2 * (1 - N) ** 2 * i_rot + m_b * l ** 2 + 2 * m_rot * z_rot ** 2]])
    fv = np.array([[2 * (b + B_WHEEL), -2 * b], [-2 * b, 2 * b]])
    fv_prime = fv + 2 * N ** 2 * k_t * k_e / r_a * np.array([[1, -1], [-1, 1]])
    g = np.array([[0.0, 0.0], [0.0, -lever * G0]])
    tau = 2 * N * k_t / r_a * np.array([1.0, -1.0])
    m_inv = np.linalg.inv(m)
    a = np.block([[np.zeros((2, 2)), np.eye(2)], [-m_inv @ g, -m_inv @ fv_prime]])
    bb = np.concatenate([np.zeros(2), m_inv @ tau]).reshape(4, 1)
    return a, bb


def _zoh(a, b, ts):
    e = sla.expm(np.block([[a, b], [np.zeros((1, 5))]]) * ts)
    return e[:4, :4], e[:4, 4:]


@functools.cache
def independent_design() -> dict:
    """The lab design solved here (also the oracle of tests/test_oracles.py)."""
    a, b = _linear_model()
    phi, gam = _zoh(a, b, TS)
    h = np.array([[1.0, 0.0, 0.0, 0.0]])
    phi_e = np.block([[np.ones((1, 1)), h], [np.zeros((4, 1)), phi]])
    gam_e = np.vstack([[[0.0]], gam])
    q_e = np.diag([Q_I, 1 / GAMMA_MAX ** 2, 1 / THETA_MAX ** 2, 0.0, 0.0])
    r = np.array([[RHO / U_MAX ** 2]])
    s = sla.solve_discrete_are(phi_e, gam_e, q_e, r)
    k_e = np.linalg.solve(r + gam_e.T @ s @ gam_e, gam_e.T @ s @ phi_e)
    # handout's feedforward: [[Phi - I, Gamma], [H, 0]] [Nx; Nu] = [0; 1]
    ff = np.linalg.solve(np.block([[phi - np.eye(4), gam], [h, np.zeros((1, 1))]]),
                         np.r_[np.zeros(4), 1.0])
    return {"A": a, "B": b, "Phi": phi, "Gamma": gam, "K": k_e[0, 1:], "Ki": k_e[0, 0],
            "poles": np.linalg.eigvals(phi_e - gam_e @ k_e), "Nx": ff[:4], "Nu": ff[4]}


@pytest.fixture(scope="module")
def oracle():
    return independent_design()


@pytest.fixture(scope="module")
def lab_design(lab):
    return build_design(lab)


def test_lab_body_closed_form(lab_model):
    mass, com, moments = _body()
    body = lab_model.bodies.body
    assert_close(body.mass, mass, rtol=1e-12)
    assert_close(body.com, com, rtol=1e-12, atol=1e-15)
    assert_close(np.diag(body.inertia), moments, rtol=1e-12)
    # and these closed forms are the handout's check figures, as rounded there
    assert_close(mass, 1.06, rtol=0, atol=0.005)
    assert_close(com[2] * 1e3, 46.05, rtol=0, atol=0.005)
    assert_close(np.array(moments) * 1e3, [4.22, 2.20, 2.65], rtol=0, atol=0.005)


def test_lab_wheel_and_rotor_closed_form(lab_model):
    p = lab_model.plant
    assert_close([p.m_w, p.I_w, p.r, p.w], [0.05, 0.05 * 0.034 ** 2 / 2, 0.034, 0.2], rtol=1e-12)
    assert_close([p.m_rot, p.I_rot, p.z_rot], [0.07525, 0.07525 * 0.0153 ** 2 / 2, -0.007],
                 rtol=1e-12)


def test_lab_linear_model(lab_model, oracle):
    assert_close(lab_model.linear.A, oracle["A"], rtol=1e-12, atol=1e-12)
    assert_close(lab_model.linear.B, oracle["B"], rtol=1e-12)


def test_lab_zoh(lab_design, oracle):
    d = lab_design.design
    assert d.Ts == TS
    assert_close(d.Phi, oracle["Phi"], rtol=1e-10, atol=1e-14)
    assert_close(d.Gamma, oracle["Gamma"], rtol=1e-10)


def test_lab_gains_against_an_independent_dare(lab_design, oracle):
    d = lab_design.design
    assert d.integral
    assert_close(d.K, oracle["K"], rtol=1e-8, what="K")
    assert_close(d.Ki, oracle["Ki"], rtol=1e-8, what="Ki")
    assert_close(np.sort_complex(d.poles), np.sort_complex(oracle["poles"]), rtol=1e-8)


def test_lab_feedforward(lab_design, oracle):
    d = lab_design.design
    assert_close(d.Nx, oracle["Nx"], rtol=1e-9, atol=1e-12)
    assert_close(d.Nu, oracle["Nu"], rtol=0, atol=1e-9)  # zero: gamma is a pure integrator


def test_lab_bryson_weights(lab_design):
    w = lab_design.design.weights
    assert_close(w.Q, np.diag([324 / math.pi ** 2, 129600 / math.pi ** 2, 0, 0]), rtol=1e-14)
    assert_close([w.qi, w.r], [0.1, 500.0], rtol=1e-15)
