"""Tests of balbot_cli.design.lqr against closed forms, python-control and direct eigenvalue checks.

No expected number below comes from balbot's own output: gains are compared with
``control.dlqr`` or a hand-solved scalar DARE, margins with eigenvalues of the
perturbed closed loop built here from the returned gains.
"""

from __future__ import annotations

import cmath
import dataclasses
import json
import math

import numpy as np
import pytest
from conftest import assert_close, example_plant, lazy_import
from hypothesis import given, settings
from hypothesis import strategies as st

from balbot_cli.design.designfile import design_to_dict
from balbot_cli.design.lqr import (
    STATE_ORDER,
    Design,
    Margins,
    Weights,
    bryson_weights,
    design_lqr,
    dlqr,
    feedforward,
    loop_margins,
    make_weights,
    parse_q,
    pole_info,
)
from balbot_cli.errors import DesignError, InputError, OptionError
from balbot_cli.render.design import render_design

control = lazy_import("control")

TS = 0.01
Q_DIAG = (1.0 / (math.pi / 18.0) ** 2, 1.0 / (math.pi / 360.0) ** 2, 0.0, 0.0)
R = 500.0
QI = 0.1


def _weights(integral: bool = True) -> Weights:
    return Weights(q=Q_DIAG, qi=QI if integral else None, r=R)


def _control_model():
    """ZOH model and augmented model built independently with python-control."""
    A, B = example_plant()
    sysd = control.c2d(control.ss(A, B, np.eye(4), np.zeros((4, 1))), TS, method="zoh")
    phi, gamma = np.asarray(sysd.A), np.asarray(sysd.B)
    h = np.array([[1.0, 0.0, 0.0, 0.0]])
    phi_e = np.block([[np.ones((1, 1)), h], [np.zeros((4, 1)), phi]])
    gamma_e = np.vstack([[[0.0]], gamma])
    return phi, gamma, phi_e, gamma_e


@pytest.fixture(scope="module")
def design_i() -> Design:
    A, B = example_plant()
    return design_lqr(A, B, Ts=TS, weights=_weights(True), integral=True)


@pytest.fixture(scope="module")
def design_n() -> Design:
    A, B = example_plant()
    return design_lqr(A, B, Ts=TS, weights=_weights(False), integral=False)


def _loop(design: Design) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Phi_l, Gamma_l, K_l) of the loop broken at the plant input, from the returned gains."""
    if design.integral:
        return design.Phi_e, design.Gamma_e, np.hstack([[design.Ki], design.K])[None, :]
    return design.Phi, design.Gamma, design.K[None, :]


def _spectral_radius(design: Design, gain: complex) -> float:
    phi, gamma, k = _loop(design)
    return float(np.max(np.abs(np.linalg.eigvals(phi - gain * (gamma @ k)))))


def _loop_tf(design: Design):
    phi, gamma, k = _loop(design)
    return control.ss(phi, gamma, k, np.zeros((1, 1)), design.Ts)


# ------------------------------------------------------------------ scalar DLQR closed form


def _scalar_dare(a: float, b: float, q: float, r: float) -> tuple[float, float]:
    """Positive root of b^2 S^2 + (r (1 - a^2) - q b^2) S - q r = 0, and K = b S a / (r + b^2 S).

    Obtained by multiplying the scalar DARE S = a^2 S - a^2 b^2 S^2 / (r + b^2 S) + q
    by (r + b^2 S).
    """
    p = r * (1.0 - a * a) - q * b * b
    s = (-p + math.sqrt(p * p + 4.0 * b * b * q * r)) / (2.0 * b * b)
    return s, b * s * a / (r + b * b * s)


@pytest.mark.parametrize(
    ("a", "b", "q", "r"), [(1.2, 0.5, 2.0, 3.0), (0.5, 1.0, 1.0, 1.0), (-1.5, -2.0, 0.3, 7.0)]
)
def test_scalar_dlqr_closed_form(a, b, q, r):
    s, k = _scalar_dare(a, b, q, r)
    sol = dlqr([[a]], [[b]], [[q]], [[r]])
    assert_close(sol.S, [[s]], rtol=1e-11, atol=0.0)
    assert_close(sol.K, [[k]], rtol=1e-11, atol=1e-15)
    assert_close(sol.poles, [a - b * k], rtol=1e-11, atol=1e-15)
    assert sol.residual < 1e-12


@settings(max_examples=60, deadline=None, database=None)
@given(
    a=st.floats(-3.0, 3.0),
    b=st.one_of(st.floats(-2.0, -0.05), st.floats(0.05, 2.0)),
    q=st.floats(0.01, 100.0),
    r=st.floats(0.01, 100.0),
)
def test_scalar_dlqr_closed_form_property(a, b, q, r):
    s, k = _scalar_dare(a, b, q, r)
    sol = dlqr(np.array([[a]]), np.array([[b]]), np.array([[q]]), r)  # R as a plain float
    assert_close(sol.K, [[k]], rtol=1e-8, atol=1e-12)
    assert abs(a - b * sol.K[0, 0]) < 1.0


# ------------------------------------------------------------------ python-control agreement


def test_integral_gains_match_python_control(design_i):
    _, _, phi_e, gamma_e = _control_model()
    k_ref, s_ref, e_ref = control.dlqr(phi_e, gamma_e, np.diag([QI, *Q_DIAG]), np.array([[R]]))
    # slycot (python-control) and scipy DARE solvers agree to ~2e-9 relative
    assert_close(design_i.Ki, k_ref[0, 0], rtol=1e-7, atol=0.0)
    assert_close(design_i.K, k_ref[0, 1:], rtol=1e-7, atol=0.0)
    assert_close(np.sort_complex(design_i.poles), np.sort_complex(e_ref), rtol=1e-7, atol=1e-9)
    assert_close(design_i.Phi_e, phi_e, rtol=1e-10, atol=1e-13)
    assert_close(design_i.Gamma_e, gamma_e, rtol=1e-10, atol=1e-13)


def test_nominal_gains_match_python_control(design_n):
    phi, gamma, _, _ = _control_model()
    k_ref, _, e_ref = control.dlqr(phi, gamma, np.diag(Q_DIAG), np.array([[R]]))
    assert design_n.Ki is None and design_n.Phi_e is None and design_n.Gamma_e is None
    assert design_n.K.shape == (4,)
    assert_close(design_n.K, k_ref[0], rtol=1e-7, atol=0.0)
    assert_close(np.sort_complex(design_n.poles), np.sort_complex(e_ref), rtol=1e-7, atol=1e-9)


def test_dlqr_riccati_solution_matches_python_control_and_residual_is_small():
    _, _, phi_e, gamma_e = _control_model()
    q_e = np.diag([QI, *Q_DIAG])
    sol = dlqr(phi_e, gamma_e, q_e, [[R]])
    _, s_ref, _ = control.dlqr(phi_e, gamma_e, q_e, np.array([[R]]))
    assert_close(sol.S, s_ref, rtol=1e-7, atol=1e-9 * np.linalg.norm(s_ref))
    # independent residual of the DARE with the returned S
    s = sol.S
    g = R + gamma_e.T @ s @ gamma_e
    res = (
        phi_e.T @ s @ phi_e
        - s
        - phi_e.T @ s @ gamma_e @ np.linalg.solve(g, gamma_e.T @ s @ phi_e)
        + q_e
    )
    assert np.linalg.norm(res) / np.linalg.norm(s) < 1e-9
    assert sol.residual < 1e-9


def test_design_residual_reported(design_i, design_n):
    assert 0.0 <= design_i.dare_residual < 1e-9
    assert 0.0 <= design_n.dare_residual < 1e-9


def test_design_poles_are_closed_loop_eigenvalues(design_i, design_n):
    for d, n in ((design_i, 5), (design_n, 4)):
        phi, gamma, k = _loop(d)
        assert d.poles.shape == (n,)
        assert_close(
            np.sort_complex(d.poles),
            np.sort_complex(np.linalg.eigvals(phi - gamma @ k)),
            rtol=1e-12,
            atol=1e-14,
        )
        assert np.all(np.abs(d.poles) < 1.0)
        assert len(d.pole_info) == n


# ------------------------------------------------------------------ error paths


def test_stabilizability_failure_raises():
    # mode z = 1.2 is not reachable from u
    with pytest.raises(DesignError, match="not stabilizable"):
        dlqr(np.diag([1.2, 0.5]), [[0.0], [1.0]], np.eye(2), 1.0)


def test_uncontrollable_but_stable_mode_is_accepted():
    sol = dlqr(np.diag([0.5, 1.2]), [[0.0], [1.0]], np.eye(2), 1.0)
    assert np.all(np.abs(sol.poles) < 1.0)


def test_unweighted_marginal_mode_is_not_stabilizing():
    # Q = 0 leaves the integrator z = 1 unobservable: no stabilizing DARE solution
    with pytest.raises(DesignError, match="stabilizing"):
        dlqr([[1.0]], [[1.0]], [[0.0]], 1.0)


@pytest.mark.parametrize(
    ("Q", "match"),
    [
        (np.diag([1.0, -1.0]), "positive semidefinite"),
        (np.array([[1.0, 0.5], [0.0, 1.0]]), "symmetric"),
        (np.array([[1.0, math.nan], [math.nan, 1.0]]), "finite"),
    ],
)
def test_bad_q_raises(Q, match):
    with pytest.raises(DesignError, match=match):
        dlqr(np.diag([1.1, 0.5]), [[1.0], [1.0]], Q, 1.0)


@pytest.mark.parametrize("r", [0.0, -1.0, math.nan, math.inf])
def test_bad_r_raises(r):
    with pytest.raises(DesignError, match="^R: "):
        dlqr(np.diag([1.1, 0.5]), [[1.0], [1.0]], np.eye(2), r)


def test_dlqr_shape_error_names_matrix():
    with pytest.raises(DesignError, match=r"^Q: expected shape \(2, 2\), got shape \(3, 3\)$"):
        dlqr(np.eye(2), [[1.0], [1.0]], np.eye(3), 1.0)


def test_design_lqr_rejects_inconsistent_weights():
    A, B = example_plant()
    with pytest.raises(DesignError, match="qi"):
        design_lqr(A, B, Ts=TS, weights=_weights(False), integral=True)
    with pytest.raises(DesignError, match="qi"):
        design_lqr(A, B, Ts=TS, weights=_weights(True), integral=False)
    with pytest.raises(InputError, match=r"^A: expected shape \(4, 4\)"):
        design_lqr(np.eye(3), B, Ts=TS, weights=_weights())


# ------------------------------------------------------------------ feedforward


def test_feedforward_pure_integrator_structure(design_i, design_n):
    # gamma is a pure integrator of gamma_dot with no gamma stiffness (A[:, 0] = 0), so
    # Phi e1 = e1: the equilibrium x = r e1, u = 0 has y = r.  Hence Nx = e1, Nu = 0.
    A, B = example_plant()
    assert np.all(A[:, 0] == 0.0)
    for d in (design_i, design_n):
        assert_close(d.Nx, [1.0, 0.0, 0.0, 0.0], rtol=0.0, atol=1e-12)
        assert abs(d.Nu) < 1e-12


def test_feedforward_scalar_closed_form():
    # x[k+1] = 0.5 x + 2 u, y = 3 x: Nx = 1/3, Nu = (1 - 0.5) Nx / 2
    nx, nu = feedforward([[0.5]], [[2.0]], [[3.0]])
    assert_close(nx, [1.0 / 3.0], rtol=1e-14, atol=0.0)
    assert_close(nu, 0.5 / 3.0 / 2.0, rtol=1e-14, atol=0.0)


def test_feedforward_equilibrium_property_random_plant():
    rng = np.random.default_rng(4)
    phi = rng.normal(size=(4, 4))
    gamma = rng.normal(size=(4, 1))
    h = np.array([1.0, 0.0, 0.0, 0.0])
    nx, nu = feedforward(phi, gamma, h)
    assert_close((phi - np.eye(4)) @ nx + gamma[:, 0] * nu, np.zeros(4), rtol=0.0, atol=1e-12)
    assert_close(h @ nx, 1.0, rtol=1e-12, atol=0.0)


def test_feedforward_zero_at_one_raises():
    # y = x2 and x2 is not driven: the plant has a zero at z = 1 (here: no path at all)
    with pytest.raises(DesignError, match="zero at z = 1"):
        feedforward(np.diag([0.5, 0.5]), [[1.0], [0.0]], [[0.0, 1.0]])


def test_integral_action_tracks_step_under_input_disturbance(design_i):
    # Robust tracking: with a constant input disturbance the integral law still gives y -> r.
    phi, gamma, h = design_i.Phi, design_i.Gamma[:, 0], design_i.H
    x, x_i, r, dist = np.zeros(4), 0.0, 1.0, 0.5  # r [rad], dist [V]
    for _ in range(4000):  # 40 s, ~19 time constants of the slowest pole
        u = design_i.Nu * r - design_i.K @ (x - design_i.Nx * r) - design_i.Ki * x_i
        x_i = x_i + (h @ x - r)
        x = phi @ x + gamma * (u + dist)
    assert_close(h @ x, r, rtol=0.0, atol=1e-6)
    assert_close(x[1:], np.zeros(3), rtol=0.0, atol=1e-6)


# ------------------------------------------------------------------ margins


def test_scalar_loop_margins_closed_form():
    # x[k+1] = a x + b u, u = -g K x: the pole a - g b K is stable iff
    # (a - 1)/(b K) < g < (a + 1)/(b K).  L(z) = K b / (z - a) has |L| = 1 where
    # |z - a| = K b, i.e. cos w = (1 + a^2 - (K b)^2) / (2 a).
    a, b, k, ts = 1.5, 1.0, 1.2, 0.02
    m = loop_margins([[a]], [[b]], [[k]], ts)
    assert_close(m.gain_min, (a - 1) / (b * k), rtol=1e-10, atol=0.0)
    assert_close(m.gain_max, (a + 1) / (b * k), rtol=1e-10, atol=0.0)
    wc = math.acos((1 + a * a - (k * b) ** 2) / (2 * a))
    lc = k * b / (cmath.exp(1j * wc) - a)
    assert_close(m.phase_deg, abs(math.degrees(cmath.phase(-lc))), rtol=1e-9, atol=0.0)
    assert_close(m.phase_crossover_hz, wc / (2 * math.pi * ts), rtol=1e-9, atol=0.0)


def test_loop_margins_rejects_unstable_loop():
    with pytest.raises(DesignError, match="not stable"):
        loop_margins([[1.5]], [[1.0]], [[0.1]], 0.01)


@pytest.mark.parametrize("which", ["integral", "nominal"])
def test_gain_interval_is_exact(which, design_i, design_n):
    d = design_i if which == "integral" else design_n
    m = d.margins
    assert 0.0 < m.gain_min < 1.0 < m.gain_max < math.inf
    eps = 1e-4
    assert _spectral_radius(d, m.gain_min * (1.0 + eps)) < 1.0
    assert _spectral_radius(d, m.gain_min * (1.0 - eps)) > 1.0
    assert _spectral_radius(d, m.gain_max * (1.0 - eps)) < 1.0
    assert _spectral_radius(d, m.gain_max * (1.0 + eps)) > 1.0
    # at the boundaries a closed-loop root is on the unit circle
    assert_close(_spectral_radius(d, m.gain_min), 1.0, rtol=0.0, atol=1e-8)
    assert_close(_spectral_radius(d, m.gain_max), 1.0, rtol=0.0, atol=1e-8)
    # and the whole interval is stable (coarse independent sweep)
    for k in np.geomspace(m.gain_min * (1.0 + eps), m.gain_max * (1.0 - eps), 60):
        assert _spectral_radius(d, k) < 1.0


def test_phase_margin_at_unit_gain_crossing(design_i):
    m = design_i.margins
    loop = _loop_tf(design_i)
    w = 2.0 * math.pi * m.phase_crossover_hz  # rad/s
    lc = complex(loop(np.exp(1j * w * TS)))
    assert_close(abs(lc), 1.0, rtol=1e-9, atol=0.0)
    theta = math.degrees(cmath.phase(-lc))  # signed distance of L from -1 [deg]
    assert_close(abs(theta), m.phase_deg, rtol=1e-9, atol=0.0)
    # a pure phase shift e^{-j theta} puts a closed-loop root on the unit circle ...
    rot = math.radians(theta)
    assert_close(_spectral_radius(design_i, cmath.exp(-1j * rot)), 1.0, rtol=0.0, atol=1e-8)
    # ... every smaller shift of either sign keeps the loop stable, a larger one does not
    for phi_deg in np.linspace(-0.99 * m.phase_deg, 0.99 * m.phase_deg, 41):
        assert _spectral_radius(design_i, cmath.exp(1j * math.radians(phi_deg))) < 1.0
    assert _spectral_radius(design_i, cmath.exp(-1.01j * rot)) > 1.0


def test_phase_margin_agrees_with_python_control(design_i):
    # python-control's stability_margins on this open-loop-unstable discrete loop also lists a
    # spurious "crossing" near 0.64 rad/s where |L| has a local minimum (~1.8, not 1); compare
    # only the entry at the true unit-gain crossing, and its PM convention 180 + angle(L).
    _, pm, _, _, wc, _ = control.stability_margins(_loop_tf(design_i), returnall=True)
    w_ours = 2.0 * math.pi * design_i.margins.phase_crossover_hz
    i = int(np.argmin(np.abs(np.asarray(wc) - w_ours)))
    assert_close(wc[i], w_ours, rtol=1e-5, atol=0.0)
    assert_close(abs(pm[i]), design_i.margins.phase_deg, rtol=0.0, atol=1e-3)


@pytest.mark.parametrize("which", ["integral", "nominal"])
def test_golden_section_maxima_match_scipy_bounded(which, design_i, design_n):
    """Oracle: scipy.optimize.minimize_scalar(method="bounded") of -|(S - T)/2| and -|S| on
    the response by a direct solve, L = K (zI - Phi)^-1 Gamma (not the poles), bracketed by a
    dense grid; against the one golden section through each of its callers: loop_margins
    (scalar, xtol 1e-13), batch.margins (32 steps) and readiness.peak_sensitivity (scalar)."""
    from scipy.optimize import minimize_scalar

    from balbot_cli.design import batch
    from balbot_cli.design.readiness import peak_sensitivity

    d = design_i if which == "integral" else design_n
    phi, gam, k = _loop(d)
    n = phi.shape[0]

    def loop(x) -> np.ndarray:
        z = np.exp(1j * np.atleast_1d(np.asarray(x, float)))
        res = np.linalg.solve(z[:, None, None] * np.eye(n) - phi,
                              np.broadcast_to(gam, (z.size, n, 1)))
        return (k @ res)[:, 0, 0]

    def half(x):
        lx = loop(x)
        return np.abs((1.0 - lx) / (2.0 * (1.0 + lx)))

    def sens(x):
        return np.abs(1.0 / (1.0 + loop(x)))

    w = np.geomspace(1e-5, math.pi, 4000)

    def scipy_max(f) -> float:
        i = int(np.argmax(f(w)))
        ref = minimize_scalar(lambda x: -float(f(x)[0]), method="bounded",
                              bounds=(w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]),
                              options={"xatol": 1e-12})
        return -float(ref.fun)

    disk, peak_s = scipy_max(half), scipy_max(sens)
    bm = batch.margins(np.linalg.eigvals(phi - gam @ k)[None], np.linalg.eigvals(phi)[None],
                       d.Ts, sensitivity=True)
    # the two responses (poles vs solve) agree to ~1e-14; the maxima to that, not to 1e-7
    assert_close(1.0 / d.margins.disk_alpha, disk, rtol=1e-12, atol=0.0)
    assert_close(1.0 / bm.disk_alpha[0], disk, rtol=1e-12, atol=0.0)
    assert_close(peak_sensitivity(phi, gam, k), peak_s, rtol=1e-12, atol=0.0)
    assert_close(bm.peak_sensitivity[0], peak_s, rtol=1e-12, atol=0.0)


@pytest.mark.parametrize("which", ["integral", "nominal"])
def test_disk_margin_brute_force_and_perturbation(which, design_i, design_n):
    d = design_i if which == "integral" else design_n
    m = d.margins
    # brute force: max over a fine grid of |(S - T)/2| = |(1 - L) / (2 (1 + L))|
    w = np.concatenate([np.geomspace(1e-4, math.pi, 20000)])  # rad/sample
    lw = np.asarray(_loop_tf(d)(np.exp(1j * w))).ravel()
    half = np.abs((1.0 - lw) / (2.0 * (1.0 + lw)))
    i = int(np.argmax(half))
    alpha_grid = 1.0 / half[i]
    assert m.disk_alpha <= alpha_grid * (1.0 + 1e-12)
    assert_close(m.disk_alpha, alpha_grid, rtol=1e-5, atol=0.0)

    # the perturbation f = (1 + delta/2) / (1 - delta/2) that puts 1 + f L(w*) = 0
    # refine w* locally first so that |delta*| is the disk edge
    wf = np.linspace(w[max(i - 1, 0)], w[min(i + 1, len(w) - 1)], 20001)
    lf = np.asarray(_loop_tf(d)(np.exp(1j * wf))).ravel()
    j = int(np.argmax(np.abs((1.0 - lf) / (2.0 * (1.0 + lf)))))
    f_star = -1.0 / lf[j]
    delta_star = 2.0 * (f_star - 1.0) / (f_star + 1.0)
    assert_close(abs(delta_star), m.disk_alpha, rtol=1e-7, atol=0.0)

    def f_of(delta: complex) -> complex:
        return (1.0 + delta / 2.0) / (1.0 - delta / 2.0)

    assert_close(_spectral_radius(d, f_of(delta_star)), 1.0, rtol=0.0, atol=1e-6)
    assert _spectral_radius(d, f_of(1.01 * delta_star)) > 1.0
    # every direction slightly inside the disk is stable
    for ang in np.linspace(0.0, 2.0 * math.pi, 73):
        assert _spectral_radius(d, f_of(0.99 * m.disk_alpha * cmath.exp(1j * ang))) < 1.0


def test_disk_margin_derived_quantities(design_i):
    m = design_i.margins
    a = m.disk_alpha
    assert 0.0 < a < 2.0
    assert_close(m.disk_gain_min, (1 - a / 2) / (1 + a / 2), rtol=1e-14, atol=0.0)
    assert_close(m.disk_gain_max, (1 + a / 2) / (1 - a / 2), rtol=1e-14, atol=0.0)
    assert_close(m.disk_phase_deg, math.degrees(2 * math.atan(a / 2)), rtol=1e-14, atol=0.0)
    # the disk is a conservative inner estimate of the exact gain and phase margins
    assert m.gain_min <= m.disk_gain_min and m.disk_gain_max <= m.gain_max
    assert m.disk_phase_deg <= m.phase_deg


# ------------------------------------------------------------------ poles


def test_pole_info_recovers_continuous_pair():
    # s = -zeta wn +- j wn sqrt(1 - zeta^2) sampled: z = e^{s Ts}
    wn, zeta, ts = 12.0, 0.3, 0.01
    s = complex(-zeta * wn, wn * math.sqrt(1 - zeta**2))
    infos = pole_info([cmath.exp(s * ts), cmath.exp(s.conjugate() * ts)], ts)
    for info, s_ref in zip(infos, (s, s.conjugate()), strict=True):
        assert_close(info.s, s_ref, rtol=1e-12, atol=0.0)
        assert_close(info.wn, wn, rtol=1e-12, atol=0.0)
        assert_close(info.zeta, zeta, rtol=1e-12, atol=0.0)
        assert_close(info.tau, 1.0 / (zeta * wn), rtol=1e-12, atol=0.0)


def test_pole_info_negative_real_and_zero():
    ts = 0.01
    neg, zero = pole_info([-0.5, 0.0], ts)
    assert_close(neg.s, complex(math.log(0.5) / ts, math.pi / ts), rtol=1e-14, atol=0.0)
    assert neg.wn >= math.pi / ts and 0.0 < neg.zeta < 1.0
    assert_close(neg.tau, -ts / math.log(0.5), rtol=1e-14, atol=0.0)
    assert zero.wn == math.inf and zero.zeta == 1.0 and zero.tau == 0.0


def test_design_pole_info_consistent(design_i):
    for p, z in zip(design_i.pole_info, design_i.poles, strict=True):
        assert p.z == complex(z)
        assert_close(cmath.exp(p.s * TS), z, rtol=1e-12, atol=1e-15)
        assert p.tau > 0.0 and 0.0 < p.zeta <= 1.0 + 1e-12
    assert list(np.abs(design_i.poles)) == sorted(np.abs(design_i.poles), reverse=True)


# ------------------------------------------------------------------ weights


def test_bryson_weights():
    w = bryson_weights(
        gamma_max=math.pi / 18, theta_max=math.pi / 360, u_max=10.0, rho=5e4, integrator_weight=0.1
    )
    assert_close(w.q, Q_DIAG, rtol=1e-15, atol=0.0)
    assert_close(w.r, R, rtol=1e-15, atol=0.0)
    assert w.qi == 0.1
    w0 = bryson_weights(
        gamma_max=1.0, theta_max=1.0, u_max=1.0, rho=1.0, integrator_weight=0.1, integral=False
    )
    assert w0.qi is None
    with pytest.raises(InputError, match=r"^theta_max: expected a finite number > 0, got 0"):
        bryson_weights(gamma_max=1, theta_max=0, u_max=1, rho=1, integrator_weight=0)


def test_make_weights_defaults_and_overrides():
    base = _weights()
    assert make_weights(defaults=base) == base
    w = make_weights(q=[1, 2, 3, 4], qi=0.0, r=2.5, defaults=base)
    assert w == Weights(q=(1.0, 2.0, 3.0, 4.0), qi=0.0, r=2.5)
    assert make_weights(defaults=base, integral=False).qi is None


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"q": [1, 2, 3]},
            "--q: expected 4 comma-separated numbers >= 0 (the diagonal on gamma, theta,"
            " gamma_dot, theta_dot) or 16 (a symmetric positive semidefinite 4x4 matrix, row"
            " by row),"
            " got 3",
        ),
        (
            {"q": [1, 2, -3, 4]},
            "--q: expected 4 comma-separated numbers >= 0 (the diagonal on gamma, theta,"
            " gamma_dot, theta_dot) or 16 (a symmetric positive semidefinite 4x4 matrix, row"
            " by row),"
            " got -3",
        ),
        ({"qi": -1.0}, "--qi: expected a finite number >= 0, got -1.0"),
        ({"r": 0.0}, "--r: expected a finite number > 0, got 0.0"),
        ({"r": math.inf}, "--r: expected a finite number > 0, got inf"),
    ],
)
def test_make_weights_errors(kwargs, message):
    with pytest.raises(OptionError) as info:
        make_weights(defaults=_weights(), **kwargs)
    assert str(info.value) == message
    assert info.value.option == message.split(":")[0]


def test_make_weights_qi_without_integral_is_an_error():
    with pytest.raises(OptionError, match="^--qi: "):
        make_weights(qi=1.0, defaults=_weights(), integral=False)
    with pytest.raises(OptionError, match="^--qi: "):
        make_weights(defaults=_weights(False), integral=True)


def test_parse_q():
    assert parse_q(" 1, 2.5,0 ,1e3") == (1.0, 2.5, 0.0, 1000.0)
    accepted = ("expected 4 comma-separated numbers >= 0 (the diagonal on gamma, theta,"
                " gamma_dot, theta_dot) or 16 (a symmetric positive semidefinite 4x4 matrix,"
                " row by row)")
    for text, got in (("1,2,3", "3"), ("1,2,x,4", "'x'"), ("1,2,nan,4", "nan"), ("", "1")):
        with pytest.raises(OptionError) as info:
            parse_q(text)
        assert str(info.value) == f"--q: {accepted}, got {got}"


# ------------------------------------------------------------------ output


def test_design_to_dict_is_json_ready(design_i, design_n):
    for d in (design_i, design_n):
        out = design_to_dict(d)
        text = json.dumps(out, allow_nan=False)
        back = json.loads(text)
        assert set(back) == {
            "Ts",
            "Phi",
            "Gamma",
            "H",
            "K",
            "Ki",
            "Nx",
            "Nu",
            "poles",
            "pole_info",
            "margins",
            "weights",
            "dare_residual",
            "integral",
            "state_order",
            "control_law",
        }
        assert back["state_order"] == list(STATE_ORDER)
        assert np.shape(back["Phi"]) == (4, 4) and np.shape(back["Gamma"]) == (4, 1)
        assert len(back["K"]) == 4 and len(back["Nx"]) == 4 and len(back["H"]) == 4
        assert_close(back["K"], d.K, rtol=0.0, atol=0.0)
        assert len(back["poles"]) == len(d.poles)
        assert set(back["pole_info"][0]) == {"z_re", "z_im", "wn", "zeta", "tau"}
        assert set(back["margins"]) == {"gain_min", "gain_max", "phase_deg", "phase_crossover_hz",
                                        "disk"}
        assert set(back["margins"]["disk"]) == {"alpha", "gain_min", "gain_max", "phase_deg"}
        assert back["integral"] is d.integral
    assert design_to_dict(design_i)["control_law"] == (
        "u = Nu*r - K*(x - Nx*r) - Ki*x_I; x_I[k+1] = x_I[k] + (y[k] - r[k]); y = gamma"
    )
    assert design_to_dict(design_n)["Ki"] is None
    assert design_to_dict(design_n)["weights"]["qi"] is None


def test_design_to_dict_encodes_infinite_margins_as_null(design_i):
    unbounded = dataclasses.replace(design_i.margins, gain_max=math.inf, phase_deg=math.inf)
    d = dataclasses.replace(design_i, margins=unbounded)
    out = json.loads(json.dumps(design_to_dict(d), allow_nan=False))
    assert out["margins"]["gain_max"] is None and out["margins"]["phase_deg"] is None


def test_render_design_has_units(design_i, design_n):
    text = render_design(design_i)
    assert "V/rad" in text and "V/(rad/s)" in text and "V/(rad*sample)" in text
    assert "= [1, 0, 0, 0]" in text and "= 0 V/rad" in text
    assert all(line == line.rstrip() for line in text.splitlines())
    assert "DARE residual     = < 1e-10" in text
    assert "Ki" not in render_design(design_n).split("Gains")[1].split("Feedforward")[0]


def test_margins_dataclass_is_frozen(design_i):
    assert isinstance(design_i.margins, Margins)
    with pytest.raises(dataclasses.FrozenInstanceError):
        design_i.margins.gain_min = 0.0  # type: ignore[misc]
