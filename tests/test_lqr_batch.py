"""Batched numerics against independent oracles: scipy's DARE, the single-design path,
direct frequency responses, loop.implemented_loop and a plain time-stepping loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from conftest import assert_close, example_plant

from balbot_cli.design import batch as lb
from balbot_cli.design.discretize import zoh
from balbot_cli.design.loop import implemented_basis, implemented_gains, implemented_loop
from balbot_cli.design.lqr import Weights, augment, design_lqr, loop_margins
from balbot_cli.errors import DesignError
from balbot_cli.estimate.filters import design_complementary

H = np.array([[1.0, 0.0, 0.0, 0.0]])


def _random_weights(rng, n):
    q = np.zeros((n, 5, 5))
    diag = np.column_stack([10 ** rng.uniform(-3, 0, n), 10 ** rng.uniform(0, 2, n),
                            10 ** rng.uniform(2, 4.5, n), rng.uniform(0, 5, n),
                            rng.uniform(0, 5, n)])
    q[:, np.arange(5), np.arange(5)] = diag
    r = 10 ** rng.uniform(0.5, 3.5, n)
    return q, r[:, None, None]


@pytest.fixture(scope="module")
def lab_e(lab_model):
    d = zoh(lab_model.linear.A, lab_model.linear.B, 0.01)
    return d, *augment(d.Phi, d.Gamma, H)


def test_dare_matches_scipy_and_has_a_small_residual(lab_e):
    _, phi_e, gamma_e = lab_e
    rng = np.random.default_rng(1)
    q, r = _random_weights(rng, 40)
    x = lb.dare(phi_e, gamma_e, q, r)
    for i in range(q.shape[0]):
        ref = scipy.linalg.solve_discrete_are(phi_e, gamma_e, q[i], r[i])
        assert_close(x[i], ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max(), what=f"set {i}")
        s = x[i]
        res = (phi_e.T @ s @ phi_e - s + q[i] - phi_e.T @ s @ gamma_e
               @ np.linalg.solve(r[i] + gamma_e.T @ s @ gamma_e, gamma_e.T @ s @ phi_e))
        assert np.linalg.norm(res) / max(1.0, np.linalg.norm(s)) < 1e-12


def test_dare_scalar_closed_form():
    # x+ = a x + b u: X solves b^2 X^2 - (a^2 - 1) r X ... ; the stabilizing root
    a, b, q, r = 1.2, 0.5, 2.0, 3.0
    # a^2 X - X - a^2 b^2 X^2 / (r + b^2 X) + q = 0  <=>  b^2 X^2 + (r - a^2 r - q b^2) X - q r = 0
    c2, c1, c0 = b * b, r - a * a * r - q * b * b, -q * r
    x_ref = (-c1 + np.sqrt(c1 * c1 - 4 * c2 * c0)) / (2 * c2)
    x = lb.dare(np.array([[a]]), np.array([[b]]), np.array([[[q]]]), np.array([[[r]]]))
    assert_close(x[0, 0, 0], x_ref, rtol=1e-14, atol=0.0)


def test_dare_refuses_a_problem_without_stabilizing_solution():
    # the integrator is unweighted and on the unit circle: no stabilizing solution
    phi = np.array([[1.0, 0.0], [0.0, 0.5]])
    gam = np.array([[0.0], [1.0]])  # mode 1 uncontrollable and unstable-marginal
    q = np.array([np.eye(2)])
    with pytest.raises(DesignError, match="did not converge"):
        lb.dare(phi, gam, q, np.array([[[1.0]]]))
    _, conv = lb.dare(phi, gam, q, np.array([[[1.0]]]), strict=False)
    assert not conv[0]


def test_batched_design_equals_the_single_design_path(lab_model):
    A, B = lab_model.linear.A, lab_model.linear.B
    rng = np.random.default_rng(7)
    q, r = _random_weights(rng, 25)
    for ts in (0.005, 0.01, 0.02):
        d = zoh(A, B, ts)
        phi_e, gamma_e = augment(d.Phi, d.Gamma, H)
        sol = lb.dlqr(phi_e, gamma_e, q, r)
        assert np.all(sol.residual < 1e-12)
        for i in range(0, 25, 3):
            w = Weights(q=tuple(np.diag(q[i])[1:]), qi=float(q[i, 0, 0]), r=float(r[i, 0, 0]))
            one = design_lqr(A, B, Ts=ts, weights=w, integral=True)
            assert_close(sol.K[i, 0, 1:], one.K, rtol=1e-9, atol=0.0)
            assert_close(sol.K[i, 0, 0], one.Ki, rtol=1e-9, atol=0.0)
            assert_close(np.sort_complex(sol.poles[i]), np.sort_complex(one.poles), rtol=0,
                         atol=1e-9)


def test_loop_from_poles_equals_the_direct_solve():
    A, B = example_plant()
    d = zoh(A, B, 0.01)
    phi_e, gamma_e = augment(d.Phi, d.Gamma, H)
    q, r = _random_weights(np.random.default_rng(3), 3)
    sol = lb.dlqr(phi_e, gamma_e, q, r)
    w = np.linspace(0.01, np.pi, 50)
    L = lb.loop_from_poles(w, sol.poles, np.broadcast_to(np.linalg.eigvals(phi_e), (3, 5)))
    for i in range(3):
        z = np.exp(1j * w)
        direct = np.array([(sol.K[i] @ np.linalg.solve(zz * np.eye(5) - phi_e, gamma_e))[0, 0]
                           for zz in z])
        assert_close(L[i], direct, rtol=1e-9, atol=1e-12)


def test_batched_margins_equal_loop_margins(lab_e):
    d, phi_e, gamma_e = lab_e
    q, r = _random_weights(np.random.default_rng(11), 12)
    sol = lb.dlqr(phi_e, gamma_e, q, r)
    m = lb.margins(sol.poles, np.broadcast_to(np.linalg.eigvals(phi_e), sol.poles.shape), d.Ts)
    for i in range(12):
        ref = loop_margins(phi_e, gamma_e, sol.K[i], d.Ts)
        assert_close(m.gain_min[i], ref.gain_min, rtol=1e-6, atol=1e-9)
        assert_close(m.gain_max[i], ref.gain_max, rtol=1e-6, atol=0.0)
        assert_close(m.phase_deg[i], ref.phase_deg, rtol=1e-6, atol=0.0)
        assert_close(m.phase_crossover_hz[i], ref.phase_crossover_hz, rtol=1e-6, atol=0.0)
        assert_close(m.disk_alpha[i], ref.disk_alpha, rtol=1e-6, atol=0.0)


@pytest.mark.parametrize("order, fc", [(1, 0.2), (2, 0.5), (3, 1.0)])
def test_implemented_basis_equals_implemented_loop(lab, lab_model, order, fc):
    A, B = lab_model.linear.A, lab_model.linear.B
    ts = 0.01
    d = zoh(A, B, ts)
    tilt = design_complementary(order=order, Ts=ts, fc=fc, method="backward-euler")
    kw = dict(A=A, B=B, imu_height=lab.robot.imu.position[2], gravity=lab_model.plant.g,
              wheel_radius=lab_model.plant.r)
    basis = implemented_basis(d.Phi, d.Gamma, ts, tilt, 3, integral=True, **kw)
    rng = np.random.default_rng(order)
    gains = rng.normal(size=(4, 5)) * [0.01, 2, 60, 2, 7]
    kl = implemented_gains(basis, gains)
    for i in range(4):
        one = design_lqr(A, B, Ts=ts, weights=Weights(q=(1, 1, 0, 0), qi=0.1, r=500.0))
        stub = type("D", (), {"Ts": ts, "Phi": d.Phi, "Gamma": d.Gamma, "K": gains[i, 1:],
                              "Ki": float(gains[i, 0])})()
        ref = implemented_loop(stub, tilt, 3, **kw)
        assert one.Ts == ts
        assert_close(basis.Phi, ref.Phi, rtol=0, atol=1e-15)
        assert_close(basis.Gamma, ref.Gamma, rtol=0, atol=1e-15)
        assert_close(kl[i], ref.K, rtol=1e-13, atol=1e-15)


def test_step_responses_equal_a_plain_loop():
    rng = np.random.default_rng(5)
    a = rng.normal(size=(3, 6, 6)) * 0.3
    x0 = rng.normal(size=(3, 6, 2))
    out = lb.step_responses(a, x0, 37)
    for i in range(3):
        x = x0[i].copy()
        for k in range(37):
            assert_close(out[i, :, :, k], x, rtol=1e-10, atol=1e-12, what=f"k={k}")
            x = a[i] @ x


def test_loop_grid_equals_the_eigenvalue_form_and_margins_agree(lab_e):
    """Oracle: L from closed- and open-loop eigenvalues (determinant lemma), and the margins
    computed without the precomputed grid."""
    d, phi_e, gamma_e = lab_e
    rng = np.random.default_rng(9)
    n = 40
    q = np.zeros((n, 5, 5))
    q[:, range(5), range(5)] = np.column_stack([10 ** rng.uniform(-2, 0, n),
                                                10 ** rng.uniform(0.5, 2, n),
                                                10 ** rng.uniform(3, 4.5, n),
                                                np.zeros(n), np.zeros(n)])
    sol = lb.dlqr(phi_e, gamma_e, q, (10 ** rng.uniform(1.7, 3.7, n))[:, None, None])
    w = lb.frequency_grid()
    ol = np.linalg.eigvals(phi_e)
    grid = lb.loop_grid(phi_e, gamma_e, sol.K[:, 0, :], w)
    ref = lb.loop_from_poles(w, sol.poles, ol)
    assert_close(grid, ref, rtol=1e-7, atol=0.0)
    m = lb.margins(sol.poles, ol, d.Ts, w, grid)
    m0 = lb.margins(sol.poles, ol, d.Ts, w)
    for f in ("gain_min", "gain_max", "phase_deg", "disk_alpha"):
        assert_close(getattr(m, f), getattr(m0, f), rtol=1e-9, atol=0.0, what=f)


@pytest.mark.parametrize(("samples", "block"), [(37, 8), (1001, 32), (5, 32), (64, 16)])
def test_output_responses_equal_a_plain_loop(samples, block):
    """Oracle: x <- A x one sample at a time, y = C x (per-design and shared C)."""
    rng = np.random.default_rng(6)
    a = rng.normal(size=(3, 7, 7))
    a *= 0.97 / np.max(np.abs(np.linalg.eigvals(a)), axis=1)[:, None, None]  # stable
    x0 = rng.normal(size=(3, 7, 2))
    for c in (rng.normal(size=(2, 7)), rng.normal(size=(3, 2, 7))):
        out = lb.output_responses(a, c, x0, samples, block=block)
        assert out.shape == (3, 2, 2, samples)
        for i in range(3):
            ci = c if c.ndim == 2 else c[i]
            x = x0[i].copy()
            for k in range(samples):
                assert_close(out[i, :, :, k], ci @ x, rtol=1e-9, atol=1e-12, what=f"k={k}")
                x = a[i] @ x


# --------------------------------------------------------------------------- single design
def test_bracketed_root_against_closed_forms_and_scipy():
    import math

    from scipy.optimize import brentq

    from balbot_cli.design.lqr import bracketed_root

    cases = [(math.cos, 0.0, 3.0, math.pi / 2), (lambda x: x**3 - 2.0, 0.0, 2.0, 2 ** (1 / 3)),
             (lambda x: math.exp(x) - 10.0, -5.0, 5.0, math.log(10.0)),
             (lambda x: (x - 1e-7) * 1e12, 0.0, 1.0, 1e-7),
             (lambda x: math.copysign(1.0, x - 0.3), 0.0, 1.0, 0.3)]  # a step: bisection
    for f, a, b, root in cases:
        x = bracketed_root(f, a, b, xtol=1e-15)
        assert_close(x, root, rtol=1e-14, atol=1e-15)
        assert_close(x, brentq(f, a, b, xtol=1e-15), rtol=1e-14, atol=1e-15)
    assert bracketed_root(math.sin, 0.0, 1.0) == 0.0
    with pytest.raises(ValueError, match="same sign"):
        bracketed_root(math.cos, 0.0, 1.0)


#: closed-form maxima on [a, b]: (f, a, b, argmax, max)
_PEAKS = [(lambda t: -(t - 0.7) ** 2 + 3.0, 0.0, 2.0, 0.7, 3.0),
          (math.sin, 0.0, 3.0, math.pi / 2, 1.0),
          (lambda t: t * math.exp(-t), 0.0, 4.0, 1.0, math.exp(-1.0)),
          (lambda t: 1.0 / (1.0 + 1e4 * (t - 0.3) ** 2), 0.29, 0.32, 0.3, 1.0),
          (lambda t: math.log(t) - t / 5.0, 1.0, 9.0, 5.0, math.log(5.0) - 1.0)]


@pytest.mark.parametrize(("f", "a", "b", "x_star", "f_star"), _PEAKS)
def test_scalar_golden_max_matches_closed_forms_and_scipy_bounded(f, a, b, x_star, f_star):
    """Oracles: the closed-form maximum and scipy.optimize.minimize_scalar(method="bounded")
    of -f, at the tolerance loop_margins and readiness.peak_sensitivity use (1e-13)."""
    from scipy.optimize import minimize_scalar

    from balbot_cli.design.lqr import golden_max

    x, fx = golden_max(f, a, b, xtol=1e-13)
    ref = minimize_scalar(lambda t: -f(t), bounds=(a, b), method="bounded",
                          options={"xatol": 1e-12})
    assert fx == f(x)  # the value is the function's at the point returned
    assert_close(fx, f_star, rtol=1e-15, atol=0.0)
    assert fx >= -ref.fun * (1.0 - 1e-15)  # at least scipy's maximum, to round-off
    # the flat top: f is exact to (dx)^2, so x is only good to ~sqrt(eps) of the scale
    assert_close(x, x_star, rtol=0.0, atol=2e-7)
    assert_close(x, ref.x, rtol=0.0, atol=2e-6)


def test_batched_golden_max_matches_closed_forms_and_scipy_bounded():
    """Oracles: max of 1/(1 + (w - m)**2) is 1 at w = m; of sin(w) on [1, 2], 1 at pi/2;
    scipy's bounded minimizer on a few rows.  32 steps (batch.margins): the bracket shrinks
    to 0.618**32 of its width, the value is exact to round-off."""
    from scipy.optimize import minimize_scalar

    rng = np.random.default_rng(8)
    m = rng.uniform(0.1, 3.0, 300)
    lo, hi = m - rng.uniform(0.01, 0.2, 300), m + rng.uniform(0.01, 0.2, 300)
    x, top = lb.golden_max(lambda w: 1.0 / (1.0 + (w - m) ** 2), lo, hi)
    assert_close(top, np.ones(300), rtol=1e-13, atol=0.0)
    shrink = ((math.sqrt(5.0) - 1.0) / 2.0) ** 32
    assert np.all(np.abs(x - m) <= shrink * (hi - lo) + 3e-8)
    for i in range(0, 300, 60):
        ref = minimize_scalar(lambda w, i=i: -1.0 / (1.0 + (w - m[i]) ** 2),
                              bounds=(lo[i], hi[i]), method="bounded", options={"xatol": 1e-12})
        assert_close(top[i], -ref.fun, rtol=1e-15, atol=0.0)
        assert_close(x[i], ref.x, rtol=0.0, atol=1e-6)
    x, top = lb.golden_max(np.sin, np.array([1.0]), np.array([2.0]))
    assert_close(top, np.array([1.0]), rtol=1e-13, atol=0.0)
    assert_close(x, np.array([math.pi / 2]), rtol=0.0, atol=1e-6)


def test_golden_max_to_a_tolerance_is_the_scalar_row_by_row():
    """The scalar is the batch of one: rows of very different widths stop at different steps
    (the stopped ones frozen) and each row is the scalar search's result bit for bit."""
    from balbot_cli.design.lqr import golden_max

    rng = np.random.default_rng(11)
    n = 40
    m, s = rng.uniform(-2.0, 2.0, n), rng.uniform(0.1, 10.0, n)
    lo = m - 10 ** rng.uniform(-12, 0, n)
    hi = m + 10 ** rng.uniform(-12, 0, n)
    x, fx = lb.golden_max(lambda t: -s * ((t - m) * (t - m)), lo, hi, iters=None, xtol=1e-13)
    for i in range(n):
        xi, fi = golden_max(lambda t, i=i: -s[i] * ((t - m[i]) * (t - m[i])), lo[i], hi[i],
                            xtol=1e-13)
        assert (x[i], fx[i]) == (xi, fi), i


def test_golden_max_stops_at_each_callers_accuracy():
    """Fixed steps make exactly ``iters`` evaluations after the first two; a tolerance makes
    as many as shrink the bracket (by 0.618 each) to ``xtol``, give or take one for the
    round-off of the width."""
    from balbot_cli.design.lqr import golden_max

    calls = []

    def counted(t):
        calls.append(t)
        return -(t - 0.3) ** 2

    lb.golden_max(lambda t: counted(t), np.array([0.0, 0.1]), np.array([1.0, 0.5]))
    assert len(calls) == 2 + 32
    invphi = (math.sqrt(5.0) - 1.0) / 2.0
    for xtol, width in ((1e-13, 1.0), (1e-12, 0.02), (1e-6, 3.0)):
        calls.clear()
        golden_max(counted, 0.3 - width / 3.0, 0.3 + 2.0 * width / 3.0, xtol=xtol)
        steps = math.ceil(math.log(xtol / width) / math.log(invphi))
        assert abs(len(calls) - 2 - steps) <= 1, (xtol, width, len(calls))


def test_golden_max_passes_over_nan_and_needs_a_stopping_rule():
    """A NaN at one interior point is not the maximum (the value is fmax of the two), and a
    search with neither ``iters`` nor ``xtol`` is refused, not run forever."""
    x, fx = lb.golden_max(lambda t: np.where(t > 0.5, np.nan, t), np.array([0.0]),
                          np.array([1.0]), iters=0)
    invphi = (math.sqrt(5.0) - 1.0) / 2.0
    assert_close(x, [1.0 - invphi], rtol=1e-15, atol=0.0)
    assert_close(fx, [1.0 - invphi], rtol=1e-15, atol=0.0)
    with pytest.raises(ValueError, match="iters or xtol"):
        lb.golden_max(np.sin, np.array([0.0]), np.array([1.0]), iters=None)


def test_single_design_loop_response_by_eigenvalues_equals_the_direct_solve(lab, lab_model):
    from balbot_cli.design.lqr import _frequency_grid, _loop_response, _loop_response_eig
    from balbot_cli.design.stages import build_design, build_loop
    from balbot_cli.estimate.stage import build_filter

    dr = build_design(lab)
    loop = build_loop(dr, build_filter(lab, ts=dr.design.Ts))
    d = dr.design
    k_e = np.concatenate([[d.Ki], d.K])[None, :]
    w = _frequency_grid()
    for phi, gam, k in ((d.Phi_e, d.Gamma_e, k_e), (loop.Phi, loop.Gamma, loop.K)):
        direct = _loop_response(np.asarray(phi), np.asarray(gam), k, w)
        fast = _loop_response_eig(w, np.linalg.eigvals(phi - gam @ k), np.linalg.eigvals(phi))
        assert_close(fast, direct, rtol=1e-7, atol=1e-12)


def test_expm_and_zoh_against_scipy(lab_model):
    from balbot_cli.design.discretize import zoh as zoh_scipy

    rng = np.random.default_rng(9)
    m = rng.normal(size=(30, 6, 6)) * rng.uniform(1e-3, 20.0, 30)[:, None, None]
    e = lb.expm(m)
    for i in range(30):
        ref = scipy.linalg.expm(m[i])
        assert_close(e[i], ref, rtol=0, atol=1e-11 * np.abs(ref).max(), what=f"matrix {i}")
    # the double integrator's ZOH in closed form
    phi, gam = lb.zoh([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [0.1, 0.5])
    assert_close(phi[1], [[1.0, 0.5], [0.0, 1.0]], rtol=0, atol=1e-15)
    assert_close(gam[:, :, 0], [[0.005, 0.1], [0.125, 0.5]], rtol=1e-14, atol=1e-17)
    ts = [0.002, 0.01, 0.05, 0.2]
    phi, gam = lb.zoh(lab_model.linear.A, lab_model.linear.B, ts)
    for i, t in enumerate(ts):
        d = zoh_scipy(lab_model.linear.A, lab_model.linear.B, t)
        assert_close(phi[i], d.Phi, rtol=1e-13, atol=1e-15)
        assert_close(gam[i], d.Gamma, rtol=1e-12, atol=1e-17)


def test_expm_keeps_a_pure_integrator_exact(lab_model):
    # column 0 of A is zero (gamma is a pure integrator): exp(A Ts) e_0 = e_0 exactly, so
    # the feedforward Nx = e_0, Nu = 0 come out exactly (as with scipy.linalg.expm)
    from balbot_cli.design.lqr import feedforward

    phi, gam = lb.zoh(lab_model.linear.A, lab_model.linear.B, [0.01])
    assert phi[0, :, 0].tolist() == [1.0, 0.0, 0.0, 0.0]
    nx, nu = feedforward(phi[0], gam[0], H)
    assert nx.tolist() == [1.0, 0.0, 0.0, 0.0] and nu == 0.0


def test_sda_residual_is_below_scipys(lab_e):
    # the golden exports moved by ~1e-12 relative when the design switched to this solver
    _, phi_e, gamma_e = lab_e
    q = np.diag([0.1, 32.8, 13131.0, 0.0, 0.0])
    r = np.array([[500.0]])

    def residual(s):
        g = np.linalg.solve(r + gamma_e.T @ s @ gamma_e, gamma_e.T @ s @ phi_e)
        return np.linalg.norm(phi_e.T @ s @ phi_e - s - phi_e.T @ s @ gamma_e @ g + q) \
            / np.linalg.norm(s)

    ours = residual(lb.dare(phi_e, gamma_e, q[None], r[None])[0])
    theirs = residual(scipy.linalg.solve_discrete_are(phi_e, gamma_e, q, r))
    assert ours < 1e-14 and ours <= theirs


def test_illinois_finds_closed_form_roots_to_round_off():
    """Oracle: the roots of cos(a w) - c are arccos(c)/a; of w**3 - b, the cube root of b.
    Brackets as the margin grid gives them (a few % wide), one row per problem."""
    rng = np.random.default_rng(7)
    a = rng.uniform(0.5, 3.0, 200)
    c = rng.uniform(-0.9, 0.9, 200)
    root = np.arccos(c) / a
    lo = root * (1 - rng.uniform(0.001, 0.045, 200))
    hi = root * (1 + rng.uniform(0.001, 0.045, 200))
    x = lb._illinois(lambda rows, w: np.cos(a[rows] * w) - c[rows], np.arange(200), lo, hi)
    assert_close(x, root, rtol=1e-13, atol=0.0)
    b = rng.uniform(0.1, 10.0, 50)
    cube = np.cbrt(b)
    x = lb._illinois(lambda rows, w: w ** 3 - b[rows], np.arange(50), 0.9 * cube, 1.1 * cube)
    assert_close(x, cube, rtol=1e-13, atol=0.0)


@pytest.mark.parametrize("latency", [0.0034, 0.01, 0.0234])
def test_implemented_basis_with_latency_equals_implemented_loop(lab, lab_model, latency):
    """Oracle: loop.implemented_loop with the latency (delay_loop on the loop of each gain):
    the basis's Phi, Gamma, labels and K_L = [Ki, K] M, with a fraction of a sample (3.4 ms),
    one whole sample (10 ms) and two whole samples and a fraction (23.4 ms) at Ts = 10 ms."""
    A, B = lab_model.linear.A, lab_model.linear.B
    ts = 0.01
    d = zoh(A, B, ts)
    tilt = design_complementary(order=2, Ts=ts, fc=0.4, method="backward-euler")
    kw = dict(A=A, B=B, imu_height=lab.robot.imu.position[2], gravity=lab_model.plant.g,
              wheel_radius=lab_model.plant.r)
    basis = implemented_basis(d.Phi, d.Gamma, ts, tilt, 3, integral=True, latency=latency,
                                 **kw)
    gains = np.random.default_rng(3).normal(size=(3, 5)) * [0.01, 2, 60, 2, 7]
    kl = implemented_gains(basis, gains)
    for i in range(3):
        stub = type("D", (), {"Ts": ts, "Phi": d.Phi, "Gamma": d.Gamma, "K": gains[i, 1:],
                              "Ki": float(gains[i, 0])})()
        ref = implemented_loop(stub, tilt, 3, latency=latency, **kw)
        assert basis.labels == ref.labels and basis.latency == ref.latency == latency
        assert_close(basis.Phi, ref.Phi, rtol=0, atol=1e-15)
        assert_close(basis.Gamma, ref.Gamma, rtol=0, atol=1e-15)
        assert_close(kl[i], ref.K, rtol=1e-13, atol=1e-15)
    assert len(basis.labels) == len(implemented_loop(stub, tilt, 3, **kw).labels) \
        + int(latency / ts + 1e-9)


def test_peak_sensitivity_equals_the_single_design_peak(lab, lab_model):
    """Oracle: readiness.peak_sensitivity (dense grid, scalar golden section) of the same
    implemented loops, with and without latency."""
    from balbot_cli.design.readiness import peak_sensitivity

    A, B = lab_model.linear.A, lab_model.linear.B
    ts = 0.01
    d = zoh(A, B, ts)
    phi_e, gamma_e = augment(d.Phi, d.Gamma, H)
    q, r = _random_weights(np.random.default_rng(21), 8)
    sol = lb.dlqr(phi_e, gamma_e, q, r)
    tilt = design_complementary(order=1, Ts=ts, fc=0.2, method="backward-euler")
    kw = dict(A=A, B=B, imu_height=lab.robot.imu.position[2], gravity=lab_model.plant.g,
              wheel_radius=lab_model.plant.r)
    checked = 0
    for latency in (0.0, 0.0043):
        basis = implemented_basis(d.Phi, d.Gamma, ts, tilt, 3, integral=True,
                                     latency=latency, **kw)
        kl = implemented_gains(basis, sol.K[:, 0, :])
        cl = np.linalg.eigvals(basis.Phi[None] - basis.Gamma[None] @ kl)
        stable = np.max(np.abs(cl), axis=1) < 1.0
        w = lb.frequency_grid()
        m = lb.margins(cl[stable], np.linalg.eigvals(basis.Phi), ts, w,
                       lb.loop_grid(basis.Phi, basis.Gamma, sol.K[stable][:, 0, :], w, basis.M),
                       sensitivity=True)
        plain = lb.margins(cl[stable], np.linalg.eigvals(basis.Phi), ts)
        assert plain.peak_sensitivity is None
        assert_close(plain.disk_alpha, m.disk_alpha, rtol=1e-9, atol=0.0)
        for j, i in enumerate(np.flatnonzero(stable)):
            ref = peak_sensitivity(basis.Phi, basis.Gamma, kl[i])
            assert_close(m.peak_sensitivity[j], ref, rtol=1e-9, atol=0.0, what=f"{latency} {i}")
            checked += 1
    assert checked >= 8


def test_margins_find_a_narrow_mode_between_grid_points():
    """A lightly damped closed-loop mode (|z| = 0.995) between two points of the coarse
    grid, beside a broad peak that is higher on the grid: the peak |S| and the disk margin
    are the true ones.  Oracle: the same eigenvalue formula on a dense grid of 2,000,001
    points, refined by scipy's bounded scalar minimizer around its largest point."""
    from scipy.optimize import minimize_scalar

    w = lb.frequency_grid()

    def pair(radius, angle):
        return [radius * np.exp(1j * angle), radius * np.exp(-1j * angle)]

    i = np.searchsorted(w, 1.5)
    angles = [0.5 * (w[i] + w[i + 1]), 2.0, 0.9]
    ol = np.array([[1.0, 0.6, *pair(0.97, a), *pair(0.5, 1.2)] for a in angles])
    cl = np.array([[0.7, 0.6, *pair(0.995, a), *pair(0.9, 1.2)] for a in angles])
    m = lb.margins(cl, ol, 0.01, sensitivity=True)
    dense = np.linspace(0.0, np.pi, 2_000_001)
    for k in range(len(angles)):
        def s(x, k=k):
            z = np.exp(1j * np.atleast_1d(x))[:, None]
            return np.prod(z - ol[k], axis=1) / np.prod(z - cl[k], axis=1)

        far = []
        for f, got in ((lambda x: np.abs(s(x)), m.peak_sensitivity[k]),
                       (lambda x: np.abs(s(x) - 0.5), 1.0 / m.disk_alpha[k])):
            j = int(np.argmax(f(dense)))
            h = dense[1] - dense[0]
            best = minimize_scalar(lambda x, f=f: -f(x)[0], bounds=(dense[j] - h, dense[j] + h),
                                   method="bounded", options={"xatol": 1e-13})
            ref = max(float(f(dense[j])[0]), -best.fun)
            assert_close(got, ref, rtol=1e-9, atol=0.0, what=f"mode at {angles[k]}")
            far.append(abs(w[np.argmax(f(w))] - dense[j]) > 0.2)
        # the grid's own largest point is at the broad peak, far from the true one
        assert any(far), angles[k]
