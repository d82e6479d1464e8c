"""The engineer's views against independent oracles.

* transfer-function zeros and poles: python-control (``ss2tf``, ``zeros``) and the closed
  form of the planar model's numerators;
* peak |S| and |T|: a dense direct evaluation of S = 1/(1 + L) with python-control's
  frequency response of the open loop;
* the noise-versus-bias curve: a Monte Carlo of the runtime estimator on synthetic noise;
* h2_norm_sq (the noise rms): closed forms (first order, real poles by partial
  fractions in exact rationals), the impulse-response sum (scipy.signal.lfilter, in
  double and in long double) and the discrete Lyapunov equation solved exactly (sympy);
* root-locus endpoints: independent DARE solves (scipy) and the symmetric-root-locus limit;
* the EoM text of ``balbot model``: parsed with sympy against the Lagrangian derivation of
  tests/test_plant.py.
"""

from __future__ import annotations

import math
import subprocess
import sys
from fractions import Fraction

import numpy as np
import pytest
from conftest import assert_close, lazy_import
from scipy.linalg import solve_discrete_are
from test_plant import _syms, lagrange  # noqa: F401 - the fixture, derived symbolically

from balbot_cli.analysis.views import (
    crossover_tradeoff,
    design_loop,
    filter_noise_rms,
    filter_response,
    h2_norm_sq,
    loop_response,
    plant_transfer_functions,
    root_locus,
    sensor_sigmas,
)
from balbot_cli.cli.app import main
from balbot_cli.design.stages import build_design, build_loop, build_verdict
from balbot_cli.estimate.filters import (
    METHODS,
    Estimator,
    EstimatorConfig,
    Measurements,
    design_complementary,
)
from balbot_cli.estimate.stage import build_filter

control = lazy_import("control")
sp = lazy_import("sympy")

# ---------------------------------------------------------------- transfer functions


def _closed_form_zeros(lm, kind):
    """Numerators of (M s^2 + F s + G)^-1 b, b = [1, -1] (both inputs):
    gamma: (M22 + M12) s^2 + (F22 + F12) s + G22 (+ G12 = 0), theta: -((M11 + M12) s^2
    + (F11 + F21) s); with F = Fv or Fv' the s terms of gamma cancel (F22 + F12 = 0)."""
    m, g = lm.M, lm.G
    f = lm.Fv_motor if kind == "voltage" else lm.Fv
    gam = np.roots([m[1, 1] + m[0, 1], f[1, 1] + f[0, 1], g[1, 1] + g[0, 1]])
    th = np.roots([m[0, 0] + m[0, 1], f[0, 0] + f[1, 0], 0.0])
    return np.sort_complex(gam), np.sort_complex(th)


def _oracle_zeros(a, b, i):
    c = np.zeros((1, 4))
    c[0, i] = 1.0
    sys = control.ss(a, b, c, 0)
    z_ss = np.asarray(control.zeros(sys), complex)
    z_tf = np.asarray(control.ss2tf(sys).zeros(), complex)
    # ss2tf's numerator keeps rounding residue in its cancelled leading coefficients,
    # which shows as a spurious zero near 1e14-1e16 rad/s: not a zero of the plant
    return np.sort_complex(z_ss), np.sort_complex(z_tf[np.abs(z_tf) < 1e6])


@pytest.mark.parametrize("kind", ["voltage", "torque"])
def test_zeros_match_python_control_and_the_closed_form(lab_model, kind):
    ptf = plant_transfer_functions(lab_model.linear, kind)
    a, b = ptf.model.A, ptf.model.B
    gam_cf, th_cf = _closed_form_zeros(lab_model.linear, kind)
    for i, closed in enumerate((gam_cf, th_cf)):
        ours = np.sort_complex(ptf.tfs[i].zeros)
        z_ss, z_tf = _oracle_zeros(a, b, i)
        assert_close(ours, closed, rtol=1e-9, atol=1e-9, what=f"closed form, output {i}")
        assert_close(ours, z_tf, rtol=1e-7, atol=1e-7, what=f"control.ss2tf, output {i}")
        assert_close(ours, z_ss, rtol=1e-7, atol=1e-7, what=f"control.zeros, output {i}")
    assert_close(np.sort_complex(ptf.tfs[0].poles), np.sort_complex(np.linalg.eigvals(a)),
                 rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("kind", ["voltage", "torque"])
def test_transfer_functions_equal_c_resolvent_b(lab_model, kind):
    ptf = plant_transfer_functions(lab_model.linear, kind)
    a, b = ptf.model.A, ptf.model.B
    for s in (0.3 + 2.0j, -4.0 + 0.5j, 11.0j):
        direct = np.linalg.solve(s * np.eye(4) - a, b)[:, 0]
        for i, tf in enumerate(ptf.tfs):
            assert_close(tf.at(s), direct[i], rtol=1e-10, atol=0.0)


def test_lab_robot_has_the_rhp_zero_the_issue_reports(lab_model):
    """Issue 14 quotes ~ +9.2 rad/s for u -> gamma; the closed form above gives the digits."""
    ptf = plant_transfer_functions(lab_model.linear, "voltage")
    (lim,) = ptf.limits()
    assert lim["output"] == "gamma"
    assert 9.1 < lim["rhp_zero"] < 9.25
    p = max(s.real for s in lab_model.linear.poles)
    z = lim["rhp_zero"]
    assert_close(lim["peak_bound"], (z + p) / (z - p), rtol=1e-12)
    assert ptf.tf("theta").rhp_zeros.size == 0


def test_torque_model_times_the_motor_gives_the_voltage_model_at_rest(lab_model):
    """At zero speed the motor is u = 2 tau = 2 N k_t / R_a u_a: B_u_a = B_tau * k_u."""
    tq = plant_transfer_functions(lab_model.linear, "torque").model
    p = lab_model.plant
    assert_close(lab_model.linear.B, tq.B * p.k_u, rtol=1e-12, atol=1e-15)
    # and the back-EMF is the whole difference in A
    emf = np.linalg.solve(lab_model.linear.M, p.b_emf * np.array([[1.0, -1.0], [-1.0, 1.0]]))
    assert_close(tq.A[2:, 2:] - lab_model.linear.A[2:, 2:], emf, rtol=1e-10, atol=1e-12)


# ---------------------------------------------------------------- sensitivity peaks


@pytest.fixture(scope="module")
def lab_loops(lab):
    dr = build_design(lab)
    filt = build_filter(lab, ts=dr.design.Ts)
    impl = build_loop(dr, filt)
    return dr, filt, [design_loop(dr.design), (impl.Phi, impl.Gamma, impl.K)]


def test_sensitivity_peaks_match_a_dense_direct_evaluation(lab_loops):
    dr, _, loops = lab_loops
    ts = dr.design.Ts
    w = np.linspace(1e-7, math.pi, 40001)  # rad/sample: 1.25 mHz apart at Ts = 10 ms
    for phi, gamma, k in loops:
        lr = loop_response(phi, gamma, k, ts)
        sys = control.ss(phi, gamma, k, 0, ts)
        L = np.asarray(sys(np.exp(1j * w)), complex).ravel()
        s = np.abs(1.0 / (1.0 + L))
        t = np.abs(L / (1.0 + L))
        i, j = int(np.argmax(s)), int(np.argmax(t))
        # the refined peak is the grid's maximum or a little above it, never below
        assert lr.peak_S >= s[i] * (1 - 1e-12)
        assert_close(lr.peak_S, s[i], rtol=1e-5)
        assert_close(lr.peak_T, t[j], rtol=1e-5)
        assert_close(lr.f_peak_S, w[i] / (2 * math.pi * ts), rtol=0, atol=2e-3)
        assert_close(lr.f_peak_T, w[j] / (2 * math.pi * ts), rtol=0, atol=2e-3)
        # S + T = 1 on the plotted grid, and S is 1/(1 + L) there
        assert_close(lr.S + lr.T, np.ones_like(lr.S), rtol=0, atol=1e-12)
        assert_close(lr.S, 1.0 / (1.0 + lr.L), rtol=1e-8, atol=1e-12)


def test_disk_margin_is_one_over_the_peak_of_s_minus_t_over_two(lab_loops):
    """Same loop, two routes: design.loop_margins' alpha and max |S - T|/2 on our grid."""
    dr, _, loops = lab_loops
    phi, gamma, k = loops[0]
    lr = loop_response(phi, gamma, k, dr.design.Ts, points=20000)
    assert_close(1.0 / np.max(np.abs(lr.S - lr.T) / 2), dr.design.margins.disk_alpha,
                 rtol=2e-3)


# ---------------------------------------------------------------- root locus


def _dare_poles(phi, gamma, q, r):
    p = solve_discrete_are(phi, gamma, q, np.array([[r]]))
    k = np.linalg.solve(r + gamma.T @ p @ gamma, gamma.T @ p @ phi)
    return np.sort_complex(np.linalg.eigvals(phi - gamma @ k))


def test_root_locus_endpoints_match_independent_dare_solves(lab_loops):
    dr, _, _ = lab_loops
    d = dr.design
    rl = root_locus(d, points=5)
    phi, gamma = np.asarray(d.Phi_e), np.asarray(d.Gamma_e)
    q = np.zeros((5, 5))
    q[0, 0] = d.weights.qi
    q[1:, 1:] = d.weights.Q
    assert_close(rl.r[[0, -1]], [d.weights.r / 10, d.weights.r * 10], rtol=1e-12)
    for i in (0, 2, -1):
        assert_close(np.sort_complex(rl.poles[i]), _dare_poles(phi, gamma, q, rl.r[i]),
                     rtol=1e-8, atol=1e-10, what=f"R = {rl.r[i]:g}")
    assert_close(np.sort_complex(rl.poles[2]), rl.poles_chosen, rtol=1e-9, atol=1e-12)


def test_expensive_control_limit_of_the_symmetric_root_locus(lab_loops):
    """R -> inf: the poles tend to the stable open-loop poles and the mirror images 1/z of
    the unstable ones (the z-plane symmetric root locus)."""
    d = lab_loops[0].design
    rl = root_locus(d, decades=8.0, points=3)
    ol = np.linalg.eigvals(np.asarray(d.Phi_e))
    limit = np.sort_complex(np.where(np.abs(ol) > 1.0, 1.0 / np.conj(ol), ol))
    assert_close(np.sort_complex(rl.poles[-1]), limit, rtol=0, atol=2e-3)


# ---------------------------------------------------------------- estimators


def _monte_carlo_rms(filt, s_acc, s_gyro, *, n=120000, seed=7):
    """Error std of the runtime Estimator at rest, accelerometer and gyro white noise."""
    rng = np.random.default_rng(seed)
    g = 9.81
    est = Estimator(EstimatorConfig(Ts=filt.Ts, filter=filt, velocity_window=1, gear_ratio=1.0,
                                    counts_per_rev=1.0, wheel_radius=1.0, wheel_distance=1.0))
    est.reset(0.0)
    # f_x = -g sin(theta) + noise: the tilt noise -f_x/g is s_acc rad at small angles
    fx = (g * s_acc * rng.standard_normal(n)).tolist()
    gy = (s_gyro * rng.standard_normal(n)).tolist()
    e = np.array([est.step(Measurements.aligned(0, 0, fx[k], g, gy[k])).theta
                  for k in range(n)])
    return float(np.std(e[2000:]))


@pytest.mark.parametrize(("order", "fc"), [(1, 1.0), (2, 0.5)])
def test_noise_rms_matches_a_monte_carlo_of_the_estimator(lab, order, fc):
    s_acc, s_gyro = sensor_sigmas(lab.robot)
    s_gyro *= 20.0  # make the gyro path visible next to the accelerometer's
    filt = design_complementary(order=order, Ts=0.01, fc=fc, method="backward-euler")
    acc, gyro = filter_noise_rms(filt, sigma_theta_acc=s_acc, sigma_gyro=s_gyro)
    # 120000 samples, correlation ~ Tc/Ts ~ 16-32 samples: the std is known to ~1.5 %
    assert_close(_monte_carlo_rms(filt, s_acc, s_gyro), math.hypot(acc, gyro), rtol=0.06)
    assert_close(_monte_carlo_rms(filt, s_acc, 0.0), acc, rtol=0.06)


# h2_norm_sq: oracles that share nothing with its exact integer recursion


def _impulse_sum(num, den, *, dtype=float):
    """The definition: sum of h[k]^2 over an impulse response long enough that the tail is
    below 1e-20 of the sum (60 n/(1 - |p|) samples; the route h2_norm_sq replaced)."""
    from scipy.signal import lfilter

    radius = float(np.max(np.abs(np.roots(den))))
    n = int(max(64, math.ceil(60.0 * len(den) / (1.0 - radius))))
    x = np.zeros(n, dtype=dtype)
    x[0] = 1
    h = lfilter(np.asarray(num, dtype=dtype), np.asarray(den, dtype=dtype), x)
    return float(np.sum(h * h))


def _exact(x: float) -> sp.Rational:
    return sp.Rational(*float(x).as_integer_ratio())


def _lyapunov_exact(num, den) -> float:
    """sum h^2 of the coefficients as given, in exact rationals: D^2 + C P C^T with
    P = A P A^T + B B^T of the controllable companion realization (sympy's solve)."""
    size = max(len(num), len(den))
    q = [_exact(c) for c in den] + [sp.Integer(0)] * (size - len(den))
    p = [_exact(c) for c in num] + [sp.Integer(0)] * (size - len(num))
    a, b = [c / q[0] for c in q], [c / q[0] for c in p]
    n = size - 1
    A = sp.zeros(n, n)
    for j in range(n):
        A[0, j] = -a[j + 1]
    for i in range(1, n):
        A[i, i - 1] = 1
    B = sp.zeros(n, 1)
    B[0] = 1
    C = sp.Matrix([[b[j + 1] - b[0] * a[j + 1] for j in range(n)]])
    P = sp.Matrix(n, n, lambda i, j: sp.Symbol(f"p{min(i, j)}_{max(i, j)}"))
    sol = sp.solve(list(P - A * P * A.T - B * B.T), sorted(P.free_symbols, key=str), dict=True)
    return float(b[0] ** 2 + (C * P.subs(sol[0]) * C.T)[0, 0])


def _real_poles_exact(gain: Fraction, poles: list[Fraction]) -> float:
    """gain / prod(1 - p_i z^-1), distinct real p_i: h[k] = sum_i r_i p_i^k with
    r_i = gain prod_{j != i} p_i/(p_i - p_j), so sum h^2 = sum_ij r_i r_j/(1 - p_i p_j)."""
    r = []
    for i, pi in enumerate(poles):
        ri = gain
        for j, pj in enumerate(poles):
            if j != i:
                ri *= pi / (pi - pj)
        r.append(ri)
    return float(sum(ri * rj / (1 - pi * pj) for ri, pi in zip(r, poles, strict=True)
                     for rj, pj in zip(r, poles, strict=True)))


@pytest.mark.parametrize("p", [0.0, 0.5, -0.9, 0.999, 1.0 - 2.0 ** -30, 1.0 - 2.0 ** -52,
                               -(1.0 - 2.0 ** -20)])
def test_h2_norm_sq_first_order_closed_form(p):
    """b/(1 - p z^-1): h[k] = b p^k, sum b^2/(1 - p^2) (1 - p^2 = (1 - p)(1 + p), exact
    rationals; up to one ulp below 1); the same filter written with a padded, scaled or
    negated denominator."""
    b = 0.3
    want = float(Fraction(b) ** 2 / ((1 - Fraction(p)) * (1 + Fraction(p))))
    for num, den in (([b], [1.0, -p]), ([b, 0.0], [1.0, -p]), ([2 * b], [2.0, -2 * p]),
                     ([-b], [-1.0, p]), ([b, 0.0, 0.0], [1.0, -p, 0.0])):
        assert_close(h2_norm_sq(num, den), want, rtol=1e-15, what=f"{num} / {den}")
    assert_close(h2_norm_sq([b], [4.0]), (b / 4.0) ** 2, rtol=1e-15)  # a constant gain
    assert h2_norm_sq([0.0, 0.0], [1.0, -p]) == 0.0


def test_h2_norm_sq_clustered_real_poles_closed_form():
    """Three real poles 2^-10 .. 2^-12 from z = 1: dyadic poles, so the denominator's
    coefficients are exact doubles and the partial-fraction sum is the exact answer."""
    poles = [Fraction(1) - Fraction(1, 2 ** e) for e in (10, 11, 12)]
    den = [1.0, -float(sum(poles)), float(poles[0] * poles[1] + poles[0] * poles[2]
                                           + poles[1] * poles[2]), -float(math.prod(poles))]
    assert np.poly([float(p) for p in poles]).tolist() == den  # the coefficients are exact
    gain = Fraction(1, 2 ** 30)
    assert_close(h2_norm_sq([float(gain)], den), _real_poles_exact(gain, poles), rtol=1e-15)
    two = poles[:2]
    assert_close(h2_norm_sq([1.0], [1.0, -float(sum(two)), float(two[0] * two[1])]),
                 _real_poles_exact(Fraction(1), two), rtol=1e-15)


@pytest.mark.parametrize("order", [1, 2, 3])
@pytest.mark.parametrize("method", METHODS)
def test_h2_norm_sq_is_the_impulse_response_sum(order, method):
    """Well-conditioned filters (fc 0.5 .. 5 Hz at Ts = 10 ms, <= 8000 samples): the long
    sum in double agrees to 1e-10 (observed <= 1e-13); both paths of filter_noise_rms."""
    for fc in (0.5, 1.0, 5.0):
        f = design_complementary(order=order, Ts=0.01, fc=fc, method=method)
        for num in (f.lp_num, np.asarray(f.hp_incr_num) * f.Ts):
            assert_close(h2_norm_sq(num, f.lp_den), _impulse_sum(num, f.lp_den), rtol=1e-10,
                         what=f"fc = {fc}, num = {num}")


@pytest.mark.parametrize("method", METHODS)
def test_h2_norm_sq_with_poles_clustered_near_one(method):
    """Order 3 at 0.01 Hz, Ts = 10 ms (three poles 6e-4 from z = 1, the case the discrete
    Lyapunov route in floating point failed): the Lyapunov equation solved in exact
    rationals agrees to the last digit (rtol 1e-15); the long impulse-response sum
    (~4e5 samples) to 1e-10 in long double (observed <= 4e-12) and to 2e-8 in double (its
    own rounding: observed <= 6e-9)."""
    f = design_complementary(order=3, Ts=0.01, fc=0.01, method=method)
    assert max(abs(np.roots(f.lp_den))) > 1.0 - 7e-4
    for num in (f.lp_num, np.asarray(f.hp_incr_num) * f.Ts):
        got = h2_norm_sq(num, f.lp_den)
        assert_close(got, _lyapunov_exact(num, f.lp_den), rtol=1e-15, what="exact Lyapunov")
        assert_close(got, _impulse_sum(num, f.lp_den), rtol=2e-8, what="impulse sum, double")
        if np.finfo(np.longdouble).eps < 1e-18:  # x87 extended or quad; else double again
            assert_close(got, _impulse_sum(num, f.lp_den, dtype=np.longdouble), rtol=1e-10,
                         what="impulse sum, long double")


@pytest.mark.parametrize("den", [[1.0, -1.0], [1.0, 0.0, 1.0], [1.0, -1.0001],
                                 [1.0, -2.0, 1.0], [1.0, 0.5, -1.5], [1.0, -2.75, 2.5, -0.75],
                                 [1.0, -1.0 - 2.0 ** -52]])
def test_h2_norm_sq_is_inf_unless_every_pole_is_inside_the_circle(den):
    """Poles on the circle (1; +-j; a double pole at 1; (z - 1)(z + 1.5)) or outside it
    (1.0001; one ulp above 1): inf, the sum diverges.  (z - 0.75)(z - 1)^2 has a stable
    factor and still diverges (dyadic coefficients: exactly that polynomial)."""
    assert np.max(np.abs(np.roots(den))) >= 1.0 - 1e-7
    assert h2_norm_sq([1.0] + [0.0] * (len(den) - 1), den) == math.inf
    assert h2_norm_sq([0.5], den) == math.inf


def test_h2_norm_sq_rejects_what_is_not_a_filter():
    for num, den in (([1.0], [0.0, 1.0]), ([math.nan], [1.0, -0.5]), ([1.0], [1.0, math.inf])):
        with pytest.raises(ValueError):
            h2_norm_sq(num, den)


def test_estimator_views_import_no_scipy_signal():
    """scipy.signal costs ~3 s of imports (it pulls in scipy.stats): the estimator views
    (balbot filter, the report's estimator section) must not need it.  A fresh process, so
    that what other tests imported does not count."""
    code = ("import sys\n"
            "from balbot_cli.analysis.views import estimator_views\n"
            "from balbot_cli.estimate.stage import build_filter\n"
            "from balbot_cli.robot.params import load_params\n"
            "p = load_params()\n"
            "ev = estimator_views(p, build_filter(p), t_end=1.0)\n"
            "assert ev.accel_only and ev.tradeoff.noise.size > 0\n"
            "print(','.join(m for m in ('scipy.signal', 'scipy.stats') if m in sys.modules))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert done.stdout.strip() == "", done.stdout + done.stderr


def test_tradeoff_curve_points_are_the_filters_noise_and_bias(lab):
    s_acc, s_gyro = sensor_sigmas(lab.robot)
    tilt = build_filter(lab).tilt
    bias = math.radians(0.5)
    to = crossover_tradeoff(tilt, sigma_theta_acc=s_acc, sigma_gyro=s_gyro, bias=bias,
                            drift=1e-3, points=9)
    assert to.fc[to.i_chosen] == tilt.fc
    i = to.fc.size // 2
    f = design_complementary(order=tilt.order, Ts=tilt.Ts, fc=float(to.fc[i]), method=tilt.method)
    # Monte Carlo of the noise part at one grid point, and the bias part by running the
    # estimator with a constant gyro bias (no noise) to steady state
    assert_close(to.noise[i], _monte_carlo_rms(f, s_acc, s_gyro), rtol=0.06)
    est = Estimator(EstimatorConfig(Ts=f.Ts, filter=f, velocity_window=1, gear_ratio=1.0,
                                    counts_per_rev=1.0, wheel_radius=1.0, wheel_distance=1.0))
    est.reset(0.0)
    for _ in range(int(60 * f.Tc / f.Ts)):
        e = est.step(Measurements.aligned(0, 0, 0.0, 9.81, bias)).theta
    assert_close(to.bias_err[i], abs(e), rtol=1e-6)
    # first order: the steady error under a bias is ~ Tc b (continuous closed form)
    assert_close(to.bias_err[i], f.Tc * bias, rtol=0.02)


def test_filter_response_is_the_polynomial_ratio(lab):
    tilt = build_filter(lab).tilt
    fr = filter_response(tilt, [0.02, 0.2, 5.0])
    z = np.exp(2j * np.pi * np.array([0.02, 0.2, 5.0]) * tilt.Ts)
    # backward Euler of 1/(Tc s + 1): s = (1 - 1/z)/Ts
    s = (1 - 1 / z) / tilt.Ts
    assert_close(fr.H, 1.0 / (tilt.Tc * s + 1.0), rtol=1e-9)
    assert_close(fr.H + fr.HP, np.ones(3), rtol=0, atol=1e-12)


# ---------------------------------------------------------------- EoM text


def _eom_text(capsys) -> list[str]:
    assert main(["model"]) == 0
    out = capsys.readouterr().out
    return out.split("Nonlinear equations of motion", 1)[1].splitlines()


def _value_after(lines, header):
    i = next(k for k, line in enumerate(lines) if line.startswith(header))
    return lines[i + 1].split("=", 1)[1].strip()


def _line(lines, start):
    return next(line for line in lines if line.strip().startswith(start)).split("=", 1)[1]


def test_eom_text_matches_the_symbolic_lagrangian(capsys, lab_model, lagrange):  # noqa: F811
    lines = _eom_text(capsys)
    th, thd, u, gd = sp.symbols("theta theta_dot u_a gamma_dot")
    p = lab_model.plant
    syms = _syms(p)
    m11 = sp.sympify(_value_after(lines, "M11 ="))
    m12 = sp.sympify(_value_after(lines, "M12 = M21"))
    m22 = sp.sympify(_value_after(lines, "M22 ="))
    cqd = sp.sympify(_line(lines, "C12*theta_dot ="))
    g2 = sp.sympify(_line(lines, "g2 ="))
    fv = np.array(sp.sympify(_value_after(lines, "Fv = ")), dtype=float)
    for angle, rate in ((0.0, 0.0), (0.4, 1.3), (-1.2, -2.0)):
        sub = {th: angle, thd: rate}
        mm = np.array([[float(m11.subs(sub)), float(m12.subs(sub))],
                       [float(m12.subs(sub)), float(m22.subs(sub))]])
        ref = lagrange["M"](angle, *syms)
        assert_close(mm, ref, rtol=1e-5, atol=1e-6 * np.max(np.abs(ref)))
        # C(q, q') q' at q' = [0.7, rate]: only the theta_dot^2 term of row 1
        c_ref = np.ravel(lagrange["Cqd"](angle, 0.7, rate, *syms))
        assert_close([float(cqd.subs(sub)), 0.0], c_ref, rtol=1e-5, atol=1e-9)
        g_ref = np.ravel(lagrange["g"](angle, *syms))
        assert_close([0.0, float(g2.subs(sub))], g_ref, rtol=1e-5, atol=1e-9)
    assert_close(fv, lagrange["Fv"](*syms), rtol=1e-5)
    # the motor line: generalized torque 2 tau_m [1, -1] per volt and back-EMF damping
    tau_m = sp.sympify(_value_after(lines, "tau_m = (N k_t"))
    per_volt = float(sp.diff(tau_m, u))
    per_slip = -float(sp.diff(tau_m, gd))
    lm = lab_model.linear
    assert_close(2 * per_volt * np.linalg.solve(lm.M, [1.0, -1.0]), lm.B[2:, 0], rtol=1e-5)
    assert_close(2 * per_slip * np.array([[1, -1], [-1, 1]]), lm.Fv_motor - lm.Fv, rtol=1e-5)


def test_model_json_has_the_transfer_functions(capsys, lab_model):
    import json

    assert main(["model", "--input", "torque", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    im = data["input_model"]
    assert im["input"] == "torque" and im["input_unit"] == "N*m"
    gam = im["transfer_functions"][0]
    assert gam["output"] == "gamma"
    _, th_cf = _closed_form_zeros(lab_model.linear, "torque")
    assert_close(sorted(z[0] for z in im["transfer_functions"][1]["zeros"]), sorted(th_cf.real),
                 rtol=1e-9, atol=1e-12)
    assert len(gam["rhp_zeros"]) == 1 and im["rhp_limits"][0]["output"] == "gamma"
    assert_close(im["rhp_limits"][0]["bandwidth_max"], gam["rhp_zeros"][0][0] / 2, rtol=1e-15)


def test_model_rejects_an_unknown_input(capsys):
    assert main(["model", "--input", "current"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err == ("balbot: error: --input: expected one of voltage, torque,"
                                 " got 'current'\n")


def test_verdict_and_margins_of_the_implemented_loop_are_those_of_its_views(lab_loops):
    dr, filt, loops = lab_loops
    v = build_verdict(dr, filt)
    lr = loop_response(*loops[1], dr.design.Ts)
    assert_close(lr.margins.phase_deg, v.margins.phase_deg, rtol=1e-9)
