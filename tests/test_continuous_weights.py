"""Continuous-time LQR weights (``[design] weights = "continuous"``, ``--weights``): Van Loan's
sampled-data cost, the DLQR with its cross term, the convergence to the continuous LQR, the
sampled-data optimality and the untouched discrete path, each against an independent oracle:

* Van Loan's matrices against numerical quadrature of the integrand (scipy's ``quad_vec`` of
  ``e^{F t}' W e^{F t}``) and against the closed form of a scalar system;
* the cross-weighted DLQR against :func:`scipy.linalg.solve_discrete_are` with ``s=N``;
* the limit Ts -> 0 against python-control's continuous LQR (``control.lqr``);
* the optimality against the continuous cost of the sampled-data closed loop, evaluated by
  quadrature and a discrete Lyapunov equation (no Riccati, no Van Loan) and checked once by
  simulating the plant under ZOH with ``solve_ivp``;
* the discrete path against the old code path (bit for bit) and scipy's DARE.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from conftest import assert_close, lazy_import
from scipy.integrate import quad_vec, solve_ivp

from balbot_cli.cli.app import main
from balbot_cli.design import batch as lb
from balbot_cli.design.lqr import (
    Weights,
    augment,
    design_lqr,
    dlqr,
    sampled_cost,
)
from balbot_cli.design.stages import DesignOptions, build_design
from balbot_cli.errors import DesignError, InputError, OptionError
from balbot_cli.robot.model import build_model
from balbot_cli.robot.params import load_params

control = lazy_import("control")

DATA = Path(__file__).resolve().parents[1] / "balbot_cli" / "data"
H = np.array([[1.0, 0.0, 0.0, 0.0]])


def _quadrature_cost(A, B, W, T):
    """``int_0^T e^{F t}' W e^{F t} dt`` by adaptive quadrature, F = [[A, B], [0, 0]]."""
    n, m = B.shape
    F = np.zeros((n + m, n + m))
    F[:n, :n], F[:n, n:] = A, B

    def integrand(t):
        e = scipy.linalg.expm(F * t)
        return e.T @ W @ e

    value, _ = quad_vec(integrand, 0.0, T, epsabs=0.0, epsrel=1e-13)
    return value


def _joint(Qc, Nc, Rc):
    return np.block([[Qc, Nc], [Nc.T, Rc]])


@pytest.mark.parametrize("kind", ["stable", "unstable"])
def test_van_loan_matches_quadrature(kind):
    rng = np.random.default_rng(7 if kind == "stable" else 11)
    n, m = (3, 2) if kind == "stable" else (4, 1)
    A = rng.normal(size=(n, n))
    A = A - (np.max(np.linalg.eigvals(A).real) + 0.5) * np.eye(n) if kind == "stable" else \
        A + (1.0 - np.max(np.linalg.eigvals(A).real)) * np.eye(n)
    assert (np.max(np.linalg.eigvals(A).real) < 0) == (kind == "stable")
    B = rng.normal(size=(n, m))
    L = rng.normal(size=(n + m, n + m))
    W = L @ L.T + 0.1 * np.eye(n + m)  # a PSD joint weight with a cross term
    Qc, Nc, Rc = W[:n, :n], W[:n, n:], W[n:, n:]
    for T in (0.01, 0.3):
        got = sampled_cost(A, B, Qc, Rc, T, Nc=Nc)
        ref = _quadrature_cost(A, B, W, T)
        assert_close(_joint(got.Q, got.N, got.R), ref, rtol=1e-11,
                     atol=1e-12 * np.abs(ref).max(), what=f"{kind} T={T}")
        F = np.zeros((n + m, n + m))
        F[:n, :n], F[:n, n:] = A, B
        e = scipy.linalg.expm(F * T)
        assert_close(got.Phi, e[:n, :n], rtol=1e-12, atol=1e-14)
        assert_close(got.Gamma, e[:n, n:], rtol=1e-12, atol=1e-14)
        assert np.array_equal(got.Q, got.Q.T) and np.array_equal(got.R, got.R.T)


@pytest.mark.parametrize("a", [-2.0, 3.0, 1e-3])
def test_van_loan_matches_the_scalar_closed_form(a):
    """x(t) = e^{at} x0 + (b/a)(e^{at} - 1) u: the integrals of q x^2 + r u^2 in closed form."""
    b, q, r, T = 1.7, 2.5, 0.3, 0.1
    e1, e2 = np.expm1(a * T), np.expm1(2 * a * T)
    Qd = q * e2 / (2 * a)
    Nd = q * (b / a) * (e2 / (2 * a) - e1 / a)
    Rd = r * T + q * (b / a) ** 2 * (e2 / (2 * a) - 2 * e1 / a + T)
    got = sampled_cost([[a]], [[b]], [[q]], [[r]], T)
    # the closed form cancels for small a (the R_d bracket is O(T^3)): 1e-9 there
    tol = 1e-13 if abs(a) > 0.1 else 1e-8
    assert_close(got.Q[0, 0], Qd, rtol=tol)
    assert_close(got.N[0, 0], Nd, rtol=tol)
    assert_close(got.R[0, 0], Rd, rtol=tol)
    assert_close(got.Phi[0, 0], np.exp(a * T), rtol=1e-15)
    assert_close(got.Gamma[0, 0], b * e1 / a, rtol=1e-13)


def test_sampled_cost_refuses_bad_input():
    with pytest.raises(InputError, match="Ts"):
        sampled_cost(np.eye(2), np.ones((2, 1)), np.eye(2), 1.0, 0.0)
    with pytest.raises(InputError, match="Qc"):
        sampled_cost(np.eye(2), np.ones((2, 1)), np.eye(3), 1.0, 0.01)


def test_dlqr_with_cross_term_matches_scipy():
    rng = np.random.default_rng(3)
    n, m = 5, 2
    phi = rng.normal(size=(n, n)) * 0.6
    gamma = rng.normal(size=(n, m))
    L = rng.normal(size=(n + m, n + m))
    W = L @ L.T + 0.05 * np.eye(n + m)
    Q, N, R = W[:n, :n], W[:n, n:], W[n:, n:]
    sol = dlqr(phi, gamma, Q, R, N)
    S = scipy.linalg.solve_discrete_are(phi, gamma, Q, R, s=N)
    K = np.linalg.solve(R + gamma.T @ S @ gamma, gamma.T @ S @ phi + N.T)
    assert_close(sol.S, S, rtol=1e-9, atol=1e-12 * np.abs(S).max())
    assert_close(sol.K, K, rtol=1e-9, atol=1e-12 * np.abs(K).max())
    assert sol.residual < 1e-12
    assert_close(np.sort_complex(sol.poles), np.sort_complex(np.linalg.eigvals(phi - gamma @ K)),
                 rtol=1e-9, atol=1e-12)
    # N = 0 is the problem without a cross term
    plain = dlqr(phi, gamma, Q, R)
    zero = dlqr(phi, gamma, Q, R, np.zeros((n, m)))
    assert_close(zero.K, plain.K, rtol=1e-12, atol=1e-14)
    # an indefinite joint weight is refused
    with pytest.raises(DesignError, match="positive semidefinite"):
        dlqr(phi, gamma, Q, R, 10.0 * np.abs(N).max() * np.ones((n, m)) + 100.0)


# --------------------------------------------------------------------------- Ts -> 0
def _continuous_gain(A, B, w: Weights, integral: bool) -> np.ndarray:
    """python-control's continuous LQR: on [z, x] (z = int gamma dt) or on x."""
    if not integral:
        K, _, _ = control.lqr(A, B, w.Q, [[w.r]])
        return np.asarray(K)[0]
    Aa = np.block([[np.zeros((1, 1)), H], [np.zeros((4, 1)), A]])
    Ba = np.vstack([[[0.0]], B])
    Qa = scipy.linalg.block_diag([[w.qi]], w.Q)
    K, _, _ = control.lqr(Aa, Ba, Qa, [[w.r]])
    return np.asarray(K)[0]


def _gain_error(params, ts: float, integral: bool = True) -> float:
    d = build_design(params, DesignOptions(ts=ts, weights="continuous",
                                           integral=integral)).design
    model = build_model(params)
    ref = _continuous_gain(model.linear.A, model.linear.B, d.weights, integral)
    got = np.r_[d.Ki / d.Ts, d.K] if integral else np.asarray(d.K)
    return float(np.linalg.norm(got - ref) / np.linalg.norm(ref))


#: measured (2026-12-20): lab 3.78e-3 / 3.79e-4, Balboa 4.28e-3 / 4.29e-4 at 1 ms / 0.1 ms
#: (the O(Ts) of the ZOH's half-sample delay); the bound at 0.1 ms leaves a factor 2
CONVERGED_AT_100US = 1e-3


@pytest.mark.parametrize("preset", ["lab_robot.toml", "balboa_32u4.toml"])
def test_gains_converge_to_the_continuous_lqr(preset):
    params = load_params(DATA / preset)
    e3, e4 = _gain_error(params, 1e-3), _gain_error(params, 1e-4)
    assert e4 < CONVERGED_AT_100US, (e3, e4)
    assert 8.0 < e3 / e4 < 12.0, (e3, e4)  # linear in Ts
    # the design without integral action converges too
    n3, n4 = _gain_error(params, 1e-3, False), _gain_error(params, 1e-4, False)
    assert n4 < CONVERGED_AT_100US and 8.0 < n3 / n4 < 12.0, (n3, n4)


def test_continuous_gain_is_ts_times_per_sample():
    """Ki is per unit of the sum x_I: Ki_c = Ki / Ts (the design's own property)."""
    d = build_design(load_params(), DesignOptions(weights="continuous")).design
    assert d.cost == "continuous" and d.Ki_continuous == d.Ki / d.Ts
    assert d.sampled is not None and d.sampled.Q.shape == (5, 5)
    assert_close(d.sampled.Q[0, 0], d.weights.qi * d.Ts ** 3, rtol=1e-15)


# --------------------------------------------------------------------------- optimality
@functools.lru_cache(maxsize=8)
def _nodes(key, T: float, nodes: int = 24):
    """``(e^{F T}, [(w_i, e^{F t_i})])``: the ZOH exponential at Gauss-Legendre nodes of
    [0, T] (independent of the gain: computed once per plant and Ts)."""
    A, B = (np.array(v) for v in key)
    n, m = B.shape
    F = np.zeros((n + m, n + m))
    F[:n, :n], F[:n, n:] = A, B
    x, wq = np.polynomial.legendre.leggauss(nodes)
    return scipy.linalg.expm(F * T), [(w, scipy.linalg.expm(F * t)) for t, w in
                                       zip(0.5 * T * (x + 1.0), 0.5 * T * wq, strict=True)]


def _key(A, B):
    return tuple(map(tuple, np.asarray(A))), tuple(map(tuple, np.asarray(B)))


def _gauss_cost_matrix(A, B, Q, r, K, T):
    """Per-sample continuous cost of u = -K x_k held over the sample: x(t) = C(t) x_k,
    C(t) = Phi(t) - Gamma(t) K, int_0^T C'QC + K'rK dt by Gauss-Legendre (no Van Loan)."""
    n = A.shape[0]
    W = T * r * (K.T @ K)
    for w, e in _nodes(_key(A, B), T)[1]:
        C = e[:n, :n] - e[:n, n:] @ K
        W += w * C.T @ Q @ C
    return W


def _continuous_cost(A, B, Q, r, K, T, x0):
    """x0' P x0, P = Acl' P Acl + W (a discrete Lyapunov equation): the continuous cost of
    the sampled-data closed loop from x0."""
    n = A.shape[0]
    e = _nodes(_key(A, B), T)[0]
    acl = e[:n, :n] - e[:n, n:] @ K
    assert np.max(np.abs(np.linalg.eigvals(acl))) < 1.0
    P = scipy.linalg.solve_discrete_lyapunov(acl.T, _gauss_cost_matrix(A, B, Q, r, K, T))
    return float(x0 @ P @ x0), P, acl


def _simulated_cost(A, B, Q, r, K, T, x0, samples, P_tail):
    """The same cost by simulating the plant under ZOH (solve_ivp per sample), the tail after
    ``samples`` from the Lyapunov solution."""
    x, J = np.asarray(x0, float), 0.0
    for _ in range(samples):
        u = float(-(K @ x)[0])

        def rhs(_t, y, u=u):
            xs = y[:-1]
            return np.r_[A @ xs + B[:, 0] * u, xs @ Q @ xs + r * u * u]

        sol = solve_ivp(rhs, (0.0, T), np.r_[x, 0.0], method="DOP853", rtol=1e-12,
                        atol=1e-14)
        x, J = sol.y[:-1, -1], J + sol.y[-1, -1]
    return J + float(x @ P_tail @ x)


#: |s| of the parabola's minimum along a random direction (measured: below 1.1e-8)
STATIONARY = 1e-7


def _stationarity(A, B, Q, r, K, T, x0, direction, eps):
    """``(s, plus, minus, base)``: the parabola through the continuous costs at
    ``K - eps d``, ``K``, ``K + eps d`` has its minimum at ``K + s d``."""
    base = _continuous_cost(A, B, Q, r, K, T, x0)[0]
    plus = _continuous_cost(A, B, Q, r, K + eps * direction, T, x0)[0]
    minus = _continuous_cost(A, B, Q, r, K - eps * direction, T, x0)[0]
    return -eps * (plus - minus) / (2.0 * (plus + minus - 2.0 * base)), plus, minus, base


def test_sampled_data_optimum_without_integral_action(lab_model):
    """integral=False at 10 ms: the continuous cost of the sampled-data closed loop is
    minimal at balbot's gain.  The weights make a fast loop (Ts matters: the discrete-weight
    design is 5 % off), so the check can tell an optimum from a near miss."""
    A, B = lab_model.linear.A, lab_model.linear.B
    T = 0.01
    w = Weights(q=(1e3, 1e5, 1.0, 100.0), qi=None, r=0.1)
    d = design_lqr(A, B, Ts=T, weights=w, integral=False, cost="continuous")
    Q, r = w.Q, w.r
    K = np.asarray(d.K)[None, :]
    rng = np.random.default_rng(5)
    x0s = [np.array([0.0, 0.05, 0.0, 0.0]), rng.normal(size=4) * [0.2, 0.02, 0.5, 0.2]]
    j0, P, _ = _continuous_cost(A, B, Q, r, K, T, x0s[0])
    # the evaluator against a simulation of the continuous plant (50 samples, then the tail)
    assert_close(_simulated_cost(A, B, Q, r, K, T, x0s[0], 50, P), j0, rtol=1e-8)
    for x0 in x0s:
        for _ in range(6):
            direction = rng.normal(size=(1, 4)) * np.abs(K)  # relative to each gain
            for eps in (1e-1, 1e-2):
                s, plus, minus, base = _stationarity(A, B, Q, r, K, T, x0, direction, eps)
                assert plus > base and minus > base, (eps, plus, minus, base)
            # stationary: |s| tiny (a gain 1e-5 off the optimum gives |s| ~ 1e-5; the cubic
            # term adds ~eps^2, 1e-8 at eps = 1e-4)
            s, *_ = _stationarity(A, B, Q, r, K, T, x0, direction, 1e-4)
            assert abs(s) < STATIONARY, s
    # the check's power: the discrete-weight design and Van Loan without its cross term are
    # visibly off the optimum (|s| ~ 1e-3 .. 1e-2 in some direction) and cost more
    disc = design_lqr(A, B, Ts=T, weights=w, integral=False)
    vl = sampled_cost(A, B, Q, r, T)
    no_cross = dlqr(d.Phi, d.Gamma, vl.Q, vl.R).K
    for other in (np.asarray(disc.K)[None, :], no_cross):
        assert _continuous_cost(A, B, Q, r, other, T, x0s[0])[0] > j0 * (1 + 1e-5)
        worst = max(abs(_stationarity(A, B, Q, r, other, T, x0s[0],
                                      rng.normal(size=(1, 4)) * np.abs(other), 1e-4)[0])
                    for _ in range(4))
        assert worst > 1e3 * STATIONARY, worst


def _hybrid_cost(A, B, Q, qi, r, Ke, T, x0):
    """The continuous cost of the loop with integral action as the firmware runs it,
    int x'Qx + qi (T x_I)^2 + r u^2 dt with x_I (the sum) held between samples, from
    x0 = [x_I, x]: Gauss-Legendre over a sample, a Lyapunov equation over the samples."""
    n = A.shape[0]
    e, nodes = _nodes(_key(A, B), T)
    phi_e, gamma_e = augment(e[:n, :n], e[:n, n:], H)
    W = T * r * (Ke.T @ Ke)
    W[0, 0] += qi * T * T * T
    for w, et in nodes:
        C = np.hstack([np.zeros((n, 1)), et[:n, :n]]) - et[:n, n:] @ Ke
        W += w * C.T @ Q @ C
    acl = phi_e - gamma_e @ Ke
    assert np.max(np.abs(np.linalg.eigvals(acl))) < 1.0
    return float(x0 @ scipy.linalg.solve_discrete_lyapunov(acl.T, W) @ x0)


def test_sampled_data_optimum_with_integral_action(lab_model):
    """With integral action the design minimizes the continuous cost of the loop the
    firmware runs (its integral T x_I held between samples) over [Ki, K]: stationary along
    random directions, and the cost rises off it."""
    A, B = lab_model.linear.A, lab_model.linear.B
    T = 0.01
    w = Weights(q=(1e3, 1e5, 1.0, 100.0), qi=1e3, r=0.1)
    d = design_lqr(A, B, Ts=T, weights=w, cost="continuous")
    Ke = np.r_[d.Ki, d.K][None, :]
    rng = np.random.default_rng(9)
    x0 = np.array([0.5, 0.0, 0.05, 0.0, 0.0])  # 0.5 rad*sample of integral, 3 deg of tilt
    base = _hybrid_cost(A, B, w.Q, w.qi, w.r, Ke, T, x0)
    for _ in range(6):
        direction = rng.normal(size=(1, 5)) * np.abs(Ke)
        costs = {eps: (_hybrid_cost(A, B, w.Q, w.qi, w.r, Ke + eps * direction, T, x0),
                       _hybrid_cost(A, B, w.Q, w.qi, w.r, Ke - eps * direction, T, x0))
                 for eps in (1e-2, 1e-4)}
        assert min(costs[1e-2]) > base
        plus, minus = costs[1e-4]
        s = -1e-4 * (plus - minus) / (2.0 * (plus + minus - 2.0 * base))
        assert abs(s) < STATIONARY, s


def test_lqrd_equivalent_without_integral_action(lab_model):
    """integral=False: the DLQR of Van Loan's (Q_d, N_d, R_d) on the plant (MATLAB's lqrd),
    solved here by scipy's DARE with the cross term."""
    A, B = lab_model.linear.A, lab_model.linear.B
    w = Weights(q=(30.0, 1e4, 1.0, 0.5), qi=None, r=400.0)
    d = design_lqr(A, B, Ts=0.01, weights=w, integral=False, cost="continuous")
    ref = _quadrature_cost(A, B, scipy.linalg.block_diag(w.Q, [[w.r]]), 0.01)
    Qd, Nd, Rd = ref[:4, :4], ref[:4, 4:], ref[4:, 4:]
    phi, gamma = np.asarray(d.Phi), np.asarray(d.Gamma)
    S = scipy.linalg.solve_discrete_are(phi, gamma, Qd, Rd, s=Nd)
    K = np.linalg.solve(Rd + gamma.T @ S @ gamma, gamma.T @ S @ phi + Nd.T)[0]
    assert_close(d.K, K, rtol=1e-8)
    assert d.Ki is None and d.cost == "continuous"


def test_two_motor_design_maps_to_common_mode_with_twice_r(lab_model):
    """README: a published design with both motors as inputs and R = r I2 is balbot's with
    B = B_left + B_right and R = 2 r (continuous LQR, python-control)."""
    A, B = lab_model.linear.A, lab_model.linear.B
    b = B / 2.0  # each motor's column: the two sum to balbot's B
    Q, r = np.diag([30.0, 1e4, 0.0, 0.0]), 250.0
    K2, _, _ = control.lqr(A, np.hstack([b, b]), Q, r * np.eye(2))
    K1, _, _ = control.lqr(A, B, Q, [[2.0 * r]])
    assert_close(np.asarray(K2)[0], np.asarray(K1)[0], rtol=1e-8)
    assert_close(np.asarray(K2)[1], np.asarray(K1)[0], rtol=1e-8)


# --------------------------------------------------------------------------- discrete path
def test_discrete_default_is_the_old_code_path(lab, lab_model):
    """The default (and explicit "discrete") design: the old code path bit for bit, and
    scipy's DARE to round-off."""
    default = build_design(lab).design
    explicit = build_design(lab, DesignOptions(weights="discrete")).design
    assert lab.robot.design.weights == "discrete" and default.cost == "discrete"
    assert default.sampled is None
    assert np.array_equal(default.K, explicit.K) and default.Ki == explicit.Ki
    assert np.array_equal(default.poles, explicit.poles)
    assert default.margins == explicit.margins
    # the old path: ZOH, augment, diag(qi, Q), DLQR without cross term
    w = default.weights
    phi, gamma = lb.zoh(lab_model.linear.A, lab_model.linear.B, [default.Ts])
    phi_e, gamma_e = augment(phi[0], gamma[0], H)
    q_e = scipy.linalg.block_diag([[w.qi]], w.Q)
    old = dlqr(phi_e, gamma_e, q_e, np.array([[w.r]]))
    assert np.array_equal(old.K[0], np.r_[default.Ki, default.K])
    S = scipy.linalg.solve_discrete_are(phi_e, gamma_e, q_e, [[w.r]])
    K = np.linalg.solve(w.r + gamma_e.T @ S @ gamma_e, gamma_e.T @ S @ phi_e)[0]
    assert_close(np.r_[default.Ki, default.K], K, rtol=1e-9)


def test_continuous_changes_the_design(lab):
    d = build_design(lab).design
    c = build_design(lab, DesignOptions(weights="continuous")).design
    assert not np.allclose(np.r_[d.Ki, d.K], np.r_[c.Ki, c.K], rtol=1e-3)
    assert c.weights == d.weights  # the same numbers, weighing another cost


def test_bad_cost_is_refused(lab, lab_model):
    with pytest.raises(OptionError, match="^--weights: expected discrete or continuous"):
        build_design(lab, DesignOptions(weights="bogus"))
    with pytest.raises(InputError, match="cost"):
        design_lqr(lab_model.linear.A, lab_model.linear.B, Ts=0.01,
                   weights=Weights(q=(1.0, 1.0, 0.0, 0.0), qi=0.1, r=1.0), cost="sum")


# --------------------------------------------------------------------------- sweep
def test_sweep_honours_continuous_weights(lab):
    from balbot_cli.design.sweep import Sweep, run_sweep, sweep_base

    base = dataclasses.replace(sweep_base(lab), weights="continuous")
    sweep = Sweep(grids={"r": (200.0, 1000.0), "qi": (0.1, 5.0), "ts": (0.005, 0.01)})
    res = run_sweep(base, sweep)
    assert res.weights == "continuous"
    c = res.columns
    names = ("Ki", "K_gamma", "K_theta", "K_gamma_dot", "K_theta_dot")
    for i in range(res.size):
        q = ",".join(repr(float(c[k][i])) for k in ("q_gamma", "q_theta", "q_gamma_dot",
                                                    "q_theta_dot"))
        d = build_design(lab, DesignOptions(q=q, qi=float(c["qi"][i]), r=float(c["r"][i]),
                                            ts=float(c["ts"][i]),
                                            weights="continuous")).design
        assert_close([c[k][i] for k in names], np.r_[d.Ki, d.K], rtol=1e-9)
    d = build_design(lab, DesignOptions(weights="continuous")).design
    assert_close(res.baseline["Ki"], d.Ki, rtol=1e-9)
    # another chunking, the same columns bit for bit
    again = run_sweep(base, sweep, chunk=3)
    for k in names:
        assert np.array_equal(again.columns[k], c[k], equal_nan=True)
    # and the discrete sweep differs
    plain = run_sweep(sweep_base(lab), sweep)
    assert plain.weights == "discrete"
    assert not np.allclose(plain.columns["Ki"], c["Ki"])


# --------------------------------------------------------------------------- CLI
def _run(capsys, *args):
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def _gains(out: str) -> np.ndarray:
    d = json.loads(out)
    return np.r_[d["Ki"], d["K"]]


@pytest.fixture
def continuous_file(tmp_path) -> Path:
    text = (DATA / "lab_robot.toml").read_text()
    assert "\n[design]\n" in text
    path = tmp_path / "robot.toml"
    path.write_text(text.replace("\n[design]\n", '\n[design]\nweights = "continuous"\n', 1))
    return path


def test_cli_weights_option_and_file_key(capsys, continuous_file):
    code, out, _ = _run(capsys, "design", "--json")
    assert code == 0
    default = _gains(out)
    code, out, _ = _run(capsys, "design", "--json", "--weights", "continuous")
    assert code == 0
    by_flag = _gains(out)
    assert not np.allclose(by_flag, default, rtol=1e-3)
    d = build_design(load_params(), DesignOptions(weights="continuous")).design
    assert_close(by_flag, np.r_[d.Ki, d.K], rtol=1e-12)
    code, out, _ = _run(capsys, "design", str(continuous_file), "--json")
    assert code == 0
    assert_close(_gains(out), by_flag, rtol=1e-12)  # the same numbers, the key not the flag
    # the flag overrides the file's key
    code, out, _ = _run(capsys, "design", str(continuous_file), "--json", "--weights", "discrete")
    assert code == 0
    assert_close(_gains(out), default, rtol=1e-12)


def test_cli_text_says_continuous_only_then(capsys):
    code, out, _ = _run(capsys, "design")
    assert code == 0 and "Van Loan" not in out
    code, out, _ = _run(capsys, "design", "--weights", "continuous")
    assert code == 0
    line = [ln for ln in out.splitlines() if ln.startswith("weights")]
    assert len(line) == 1 and "continuous-time cost (Van Loan), Ki = " in line[0]
    assert line[0].endswith("V/(rad*s)")


def test_cli_bad_weights_is_one_line_exit_2(capsys):
    code, out, err = _run(capsys, "design", "--weights", "bogus")
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1
    assert "--weights" in err and "discrete" in err and "continuous" in err


def test_a_saved_continuous_design_loads_back(tmp_path, capsys):
    """`design -o` of a continuous-weights design records ``cost`` and `simulate --design`
    recomputes it from the file (it was refused as 'does not match'); a discrete design's
    file has no ``cost`` key (unchanged)."""
    out = tmp_path / "d.json"
    assert main(["design", "--weights", "continuous", "--qi", "1000", "-o", str(out)]) == 0
    saved = json.loads(out.read_text())
    assert saved["design"]["cost"] == "continuous"
    assert main(["simulate", "--design", str(out), "--t-end", "1"]) == 0
    plain = tmp_path / "p.json"
    assert main(["design", "-o", str(plain)]) == 0
    assert "cost" not in json.loads(plain.read_text())["design"]
    tampered = tmp_path / "t.json"
    saved["design"]["cost"] = "discrete"
    tampered.write_text(json.dumps(saved))
    capsys.readouterr()
    assert main(["simulate", "--design", str(tampered), "--t-end", "1"]) == 2
    assert "--design" in capsys.readouterr().err


def test_root_locus_of_continuous_weights_passes_through_the_design(lab):
    """The root locus of a continuous-weights design, at its own R, has the design's poles
    (the sampled-data cost with its cross term, not the weights read as discrete ones);
    at another R it has the poles of that R's design."""
    from balbot_cli.analysis.views import root_locus

    opts = DesignOptions(weights="continuous", qi=1000.0)
    d = build_design(lab, opts).design
    loc = root_locus(d, decades=1.0, points=3)
    assert_close(loc.poles[1], np.sort_complex(d.poles), rtol=0, atol=1e-9)
    other = build_design(lab, dataclasses.replace(opts, r=float(d.weights.r) * 10)).design
    assert_close(loc.poles[2], np.sort_complex(other.poles), rtol=0, atol=1e-9)


def test_api_design_takes_the_weights_option(lab):
    """api.design(weights=...) is the CLI's --weights: the same gains as build_design with
    DesignOptions(weights=...), and a bad value names --weights."""
    from balbot_cli import api

    got = api.design(lab, weights="continuous", qi=1000.0).design
    want = build_design(lab, DesignOptions(weights="continuous", qi=1000.0)).design
    assert np.array_equal(got.K, want.K) and got.Ki == want.Ki
    assert got.cost == "continuous"
    with pytest.raises(OptionError, match="--weights"):
        api.design(lab, weights="hourly")
