"""Tests of balbot_cli.estimate.filters against independent oracles.

Oracles: the handout's continuous formulas (sympy), symbolic substitution of the
Euler rules (sympy, exact rationals), ``scipy.signal.bilinear`` (Tustin),
``control.c2d(..., 'zoh')``, ``scipy.signal.lfilter`` of the filters' transfer functions
and the final-value theorem (sympy) for the closed-form bias/drift errors.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from conftest import assert_close, lazy_import
from hypothesis import given, settings
from hypothesis import strategies as st

from balbot_cli.errors import InputError, OptionError
from balbot_cli.estimate.filters import (
    METHODS,
    ComplementaryFilter,
    Estimator,
    EstimatorConfig,
    Measurements,
    YawController,
    YawPI,
    continuous_pair,
    design_complementary,
    split_voltages,
    velocity_filter,
)
from balbot_cli.render.filter import filter_to_dict, render_filter

sp = lazy_import("sympy")

ORDERS = (1, 2, 3)
G = 9.81
TS = 0.01
FC = 1.0  # Hz; Tc = 0.159 s, poles ~0.94 at Ts = 0.01 s: transients die in ~1000 samples


def handout_pair_s(n: int, Tc, s):
    """The handout's H_n(s) and 1 - H_n(s), typed in from the slides."""
    H = {
        1: 1 / (Tc * s + 1),
        2: (2 * Tc * s + 1) / (Tc * s + 1) ** 2,
        3: (3 * Tc**2 * s**2 + 3 * Tc * s + 1) / (Tc * s + 1) ** 3,
    }[n]
    return H, (Tc * s) ** n / (Tc * s + 1) ** n


def handout_lp_coeffs(n: int, Tc: float) -> tuple[list[float], list[float]]:
    """H_n(s) numerator/denominator, descending powers of s (typed in, not computed)."""
    return {
        1: ([1.0], [Tc, 1.0]),
        2: ([2 * Tc, 1.0], [Tc**2, 2 * Tc, 1.0]),
        3: ([3 * Tc**2, 3 * Tc, 1.0], [Tc**3, 3 * Tc**2, 3 * Tc, 1.0]),
    }[n]


def normalized(num, den) -> tuple[np.ndarray, np.ndarray]:
    """Left-pad ``num`` to the length of ``den`` and divide both by ``den[0]``."""
    num = np.atleast_1d(np.asarray(num, dtype=float))
    den = np.atleast_1d(np.asarray(den, dtype=float))
    num = np.concatenate([np.zeros(len(den) - len(num)), num])
    return num / den[0], den / den[0]


def sympy_substitution(n: int, Tc: float, Ts: float, rule: str):
    """H(z) by exact symbolic substitution of an Euler rule into the handout's H_n(s)."""
    s, z = sp.symbols("s z")
    tc, ts = sp.Rational(Tc), sp.Rational(Ts)  # the exact binary values of the floats
    H, _ = handout_pair_s(n, tc, s)
    sub = {"backward-euler": (1 - 1 / z) / ts, "forward-euler": (z - 1) / ts}[rule]
    num, den = sp.fraction(sp.cancel(sp.together(H.subs(s, sub))))
    pn = [float(c) for c in sp.Poly(num, z).all_coeffs()]
    pd = [float(c) for c in sp.Poly(den, z).all_coeffs()]
    return normalized(pn, pd)


def config_for(f: ComplementaryFilter, *, N: int = 3, gear: float = 30.0, cpr: float = 1200.0,
               r: float = 0.034, w: float = 0.16) -> EstimatorConfig:
    return EstimatorConfig(Ts=f.Ts, filter=f, velocity_window=N, gear_ratio=gear,
                           counts_per_rev=cpr, wheel_radius=r, wheel_distance=w)


def run_tilt(f: ComplementaryFilter, *, theta: float, bias: float = 0.0, drift: float = 0.0,
             steps: int) -> tuple[np.ndarray, Estimator]:
    """Tilt error theta_hat[k] - theta for a constant true tilt.

    The accelerometer measures the exact tilt; the gyro measures the true rate (0) plus
    ``bias + drift * k * Ts``.
    """
    est = Estimator(config_for(f))
    est.reset(theta)
    ax, az = -G * math.sin(theta), G * math.cos(theta)  # specific force
    err = np.empty(steps)
    for k in range(steps):
        out = est.step(Measurements.aligned(0, 0, ax, az, bias + drift * k * f.Ts))
        err[k] = out.theta - theta
    return err, est


ALL = [(n, m) for n in ORDERS for m in METHODS]


# --------------------------------------------------------------------------- continuous
@pytest.mark.parametrize("n", ORDERS)
def test_continuous_pair_is_the_handout_pair(n):
    s, Tc = sp.symbols("s T_c", positive=True)
    H, HP = handout_pair_s(n, Tc, s)
    assert sp.simplify(1 - H - HP) == 0
    # coefficients of the module's pair vs the expanded handout formulas at a numeric Tc
    tc = 0.3
    cp = continuous_pair(n, tc)
    num_lp, den = sp.fraction(sp.cancel(H.subs(Tc, sp.Rational(tc))))
    num_hp, den_hp = sp.fraction(sp.cancel(HP.subs(Tc, sp.Rational(tc))))
    lp_ref, den_ref = normalized([float(c) for c in sp.Poly(num_lp, s).all_coeffs()],
                                 [float(c) for c in sp.Poly(den, s).all_coeffs()])
    hp_ref, _ = normalized([float(c) for c in sp.Poly(num_hp, s).all_coeffs()],
                           [float(c) for c in sp.Poly(den_hp, s).all_coeffs()])
    lp, d = normalized(cp.lp_num, cp.den)
    hp, _ = normalized(cp.hp_num, cp.den)
    assert_close(lp, lp_ref, rtol=1e-13, atol=1e-15)
    assert_close(hp, hp_ref, rtol=1e-13, atol=1e-15)
    assert_close(d, den_ref, rtol=1e-13, atol=1e-15)


# --------------------------------------------------------------------------- structure
@pytest.mark.parametrize(("n", "method"), ALL)
@pytest.mark.parametrize(("Ts", "fc"), [(0.01, 0.35), (0.01, 5.0), (0.002, 1.0)])
def test_pair_is_exactly_complementary(n, method, Ts, fc):
    f = design_complementary(order=n, Ts=Ts, fc=fc, method=method)
    for poly in (f.lp_num, f.lp_den, f.hp_num, f.hp_den, f.hp_incr_num):
        assert len(poly) == n + 1
    assert f.lp_den == f.hp_den
    assert f.lp_den[0] == 1.0
    # H + (1 - H) = 1 as a polynomial identity: lp_num + hp_num == den, coefficient-wise
    assert_close(np.add(f.lp_num, f.hp_num), f.lp_den, rtol=0, atol=4e-16)
    assert f.hp_incr_num[-1] == 0.0
    # hp_num == (1 - z^-1) * hp_incr_num, i.e. (z - 1) * incr / z
    assert_close(np.convolve([1.0, -1.0], f.hp_incr_num)[:-1], f.hp_num, rtol=0, atol=4e-16)


@settings(max_examples=60, deadline=None)
@given(n=st.sampled_from(ORDERS), method=st.sampled_from(METHODS),
       frac=st.floats(min_value=1e-3, max_value=0.3))
def test_complementary_identity_property(n, method, frac):
    Ts = 0.01
    f = design_complementary(order=n, Ts=Ts, fc=frac / (2 * Ts), method=method)
    assert_close(np.add(f.lp_num, f.hp_num), f.lp_den, rtol=0, atol=4e-16)


@pytest.mark.parametrize(("n", "method"), ALL)
def test_unit_dc_gain(n, method):
    f = design_complementary(order=n, Ts=TS, fc=FC, method=method)
    den1 = np.polyval(f.lp_den, 1.0)  # (1 - p)^n, ~ (Ts/Tc)^n: errors scale with eps / den1
    assert_close(np.polyval(f.lp_num, 1.0) / den1, 1.0, rtol=1e-11, atol=0)
    assert_close(np.polyval(f.hp_num, 1.0) / den1, 0.0, rtol=0, atol=1e-11)


@pytest.mark.parametrize("method", ["backward-euler", "forward-euler"])
@pytest.mark.parametrize("n", ORDERS)
def test_euler_coefficients_match_symbolic_substitution(n, method):
    Ts, fc = 0.01, 2.0
    f = design_complementary(order=n, Ts=Ts, fc=fc, method=method)
    num_ref, den_ref = sympy_substitution(n, f.Tc, Ts, method)
    assert_close(f.lp_num, num_ref, rtol=1e-12, atol=1e-14)
    assert_close(f.lp_den, den_ref, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("n", ORDERS)
@pytest.mark.parametrize(("Ts", "fc"), [(0.01, 2.0), (0.005, 20.0)])
def test_tustin_matches_scipy_bilinear(n, Ts, fc):
    from scipy.signal import bilinear

    f = design_complementary(order=n, Ts=Ts, fc=fc, method="tustin")
    b, a = handout_lp_coeffs(n, f.Tc)
    bz, az = bilinear(b, a, fs=1.0 / Ts)
    num_ref, den_ref = normalized(bz, az)
    assert_close(f.lp_num, num_ref, rtol=1e-11, atol=1e-13)
    assert_close(f.lp_den, den_ref, rtol=1e-11, atol=1e-13)


@pytest.mark.parametrize("n", ORDERS)
@pytest.mark.parametrize(("Ts", "fc"), [(0.01, 2.0), (0.01, 0.35), (0.005, 20.0)])
def test_zoh_matches_python_control(n, Ts, fc):
    import control

    f = design_complementary(order=n, Ts=Ts, fc=fc, method="zoh")
    b, a = handout_lp_coeffs(n, f.Tc)
    Hd = control.c2d(control.tf(b, a), Ts, "zoh")
    num_ref, den_ref = normalized(np.squeeze(Hd.num[0][0]), np.squeeze(Hd.den[0][0]))
    assert_close(f.lp_num, num_ref, rtol=1e-9, atol=1e-12)
    assert_close(f.lp_den, den_ref, rtol=1e-9, atol=1e-12)


def zero_multiplicity_at_one(num, *, tol: float) -> int:
    """Number of leading derivatives of the polynomial that vanish at z = 1 (relative tol)."""
    p = np.asarray(num, dtype=float)
    scale = np.sum(np.abs(p))
    degree = len(p) - 1
    q = 0
    while q < degree and abs(np.polyval(p, 1.0)) <= tol * scale:
        p = np.polyder(p)
        scale = max(scale, np.sum(np.abs(p)))
        q += 1
    return q


EXPECTED_ZEROS = {"backward-euler": lambda n: n, "tustin": lambda n: n,
                  "forward-euler": lambda n: n, "zoh": lambda n: 1}


@pytest.mark.parametrize(("n", "method"), ALL)
def test_zeros_at_one_and_stability(n, method):
    # Ts/Tc = 0.126: the lost zeros of the ZOH high-pass leave a residue of ~(Ts/Tc)^2/2
    Ts, fc = 0.01, 2.0
    f = design_complementary(order=n, Ts=Ts, fc=fc, method=method)
    assert f.zeros_at_one == EXPECTED_ZEROS[method](n)
    assert zero_multiplicity_at_one(f.hp_num, tol=1e-12) == f.zeros_at_one
    # the (q+1)-th condition fails clearly, not by a rounding margin
    hp = np.asarray(f.hp_num)
    for _ in range(f.zeros_at_one):
        hp = np.polyder(hp)
    assert abs(np.polyval(hp, 1.0)) > 1e-4
    poles = np.roots(f.lp_den)
    assert f.stable == bool(np.all(np.abs(poles) < 1.0))
    assert f.stable
    assert_close(poles.real, f.pole, rtol=0, atol=1e-4)  # n-fold root: ~eps^(1/n) accuracy
    lost = f.zeros_at_one < n and n >= 2
    assert bool(f.warnings) == lost
    if lost:
        assert any("constant gyro bias is not rejected" in w for w in f.warnings)
        assert any("grow without bound" in w for w in f.warnings)


def test_forward_euler_stability_boundary_is_ts_below_2tc():
    Ts = 0.01
    f_edge = 1.0 / (math.pi * Ts)  # Ts = 2 Tc  <=>  fc = fs/pi = 31.83 Hz
    for n in ORDERS:
        below = design_complementary(order=n, Ts=Ts, fc=0.999 * f_edge, method="forward-euler")
        above = design_complementary(order=n, Ts=Ts, fc=1.001 * f_edge, method="forward-euler")
        assert below.stable and np.all(np.abs(np.roots(below.lp_den)) < 1.0)
        assert not above.stable and np.any(np.abs(np.roots(above.lp_den)) > 1.0)
        assert_close(above.pole, 1.0 - Ts / above.Tc, rtol=1e-14, atol=0)
        assert any("unstable" in w and "Ts < 2 Tc" in w for w in above.warnings)
        assert above.bias_error.value == math.inf and math.isnan(above.drift_error.slope)
        # the other methods stay stable up to Nyquist
        for method in ("backward-euler", "tustin", "zoh"):
            assert design_complementary(order=n, Ts=Ts, fc=49.0, method=method).stable


# --------------------------------------------------------------------------- bias / drift
def lfilter_tilt_error(f: ComplementaryFilter, *, theta: float, bias: float = 0.0,
                       drift: float = 0.0, steps: int) -> np.ndarray:
    """The handout's fusion run by scipy.signal.lfilter on the filter's transfer functions.

    theta_hat = H(z) theta_a + [1 - H(z)] theta_g, theta_g[k] = theta_g[k-1] + Ts y_g[k],
    theta_g[-1] = theta_a = theta (at rest), y_g[k] = bias + drift k Ts: a second
    implementation (direct-form filtering of H and 1 - H, not the estimator's increment form).
    """
    from scipy.signal import lfilter, lfilter_zi

    k = np.arange(steps)
    theta_g = theta + np.cumsum(f.Ts * (bias + drift * k * f.Ts))
    theta_a = np.full(steps, theta)
    lp = lfilter(f.lp_num, f.lp_den, theta_a, zi=lfilter_zi(f.lp_num, f.lp_den) * theta)[0]
    hp = lfilter(f.hp_num, f.hp_den, theta_g, zi=lfilter_zi(f.hp_num, f.hp_den) * theta)[0]
    return lp + hp - theta


@pytest.mark.parametrize(("n", "method"), ALL)
def test_bias_error_closed_form_matches_lfilter(n, method):
    f = design_complementary(order=n, Ts=TS, fc=FC, method=method)
    b = 0.3  # rad/s
    ref = lfilter_tilt_error(f, theta=0.05, bias=b, steps=1500)
    assert f.bias_error.bounded and f.bias_error.slope == 0.0
    assert_close(ref[-50:], b * f.bias_error.value, rtol=1e-6, atol=1e-9)  # settled
    # the running estimator (increment form) reproduces the direct-form filtering
    err, est = run_tilt(f, theta=0.05, bias=b, steps=1500)
    assert_close(err[-50:], ref[-50:], rtol=1e-9, atol=1e-12)
    # no free-running integrator: the gyro branch state stays bounded under a bias
    assert max(abs(v) for v in est.s_tilt + est.s_diag) < 10 * b


@pytest.mark.parametrize(("n", "method"), ALL)
def test_drift_error_closed_form_matches_lfilter(n, method):
    f = design_complementary(order=n, Ts=TS, fc=FC, method=method)
    d = 0.1  # rad/s^2
    steps = 1500
    ref = lfilter_tilt_error(f, theta=-0.04, drift=d, steps=steps)
    de = f.drift_error
    t = np.arange(steps) * TS
    if de.bounded:
        assert de.slope == 0.0 and de.offset == de.value
        assert_close(ref[-50:], d * de.value, rtol=1e-6, atol=1e-9)
    else:
        assert de.value == math.inf and de.slope > 0
        assert_close(ref[-50:], d * (de.slope * t[-50:] + de.offset), rtol=1e-6, atol=1e-9)
    expected_bounded = {1: False, 2: method != "zoh", 3: method != "zoh"}[n]
    assert de.bounded == expected_bounded
    err, _ = run_tilt(f, theta=-0.04, drift=d, steps=steps)
    # rounding: both filter a gyro angle that grows to d Ts^2 k^2 / 2 ~ 11 rad (eps ~ 2e-15)
    assert_close(err[-50:], ref[-50:], rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("method", ["backward-euler", "forward-euler", "tustin"])
@pytest.mark.parametrize("n", ORDERS)
def test_bias_and_drift_errors_by_the_final_value_theorem(n, method):
    """Exact rationals: H(z) by substitution into the handout's H_n(s), then the final-value
    theorem on E(z) = [1 - H(z)] (theta_g(z) - theta/(1 - z^-1))."""
    f = design_complementary(order=n, Ts=TS, fc=FC, method=method)
    s, z = sp.symbols("s z")
    tc, ts = sp.Rational(f.Tc), sp.Rational(f.Ts)
    _, hp_s = handout_pair_s(n, tc, s)
    sub = {"backward-euler": (1 - 1 / z) / ts, "forward-euler": (z - 1) / ts,
           "tustin": 2 / ts * (z - 1) / (z + 1)}[method]
    hp_z = sp.cancel(sp.together(hp_s.subs(s, sub)))
    # gyro error e_g[k] = 1 (bias) or k Ts (drift); theta_g - theta = Ts sum_{j<=k} e_g[j]
    ramp = ts * z ** 2 / (z - 1) ** 2                        # Ts (k + 1)
    quad = ts ** 2 * z ** 2 * (z + 1) / (2 * (z - 1) ** 3) - ts ** 2 * z ** 2 / (
        2 * (z - 1) ** 2)                                     # Ts^2 k (k + 1) / 2
    bias_value = sp.limit(sp.cancel((z - 1) * hp_z * ramp), z, 1)
    assert_close(f.bias_error.value, float(bias_value), rtol=1e-10, atol=1e-15)
    e_drift = sp.cancel((z - 1) * hp_z * quad)
    drift_value = sp.limit(e_drift, z, 1)
    if drift_value.is_finite:
        assert_close(f.drift_error.value, float(drift_value), rtol=1e-10, atol=1e-15)
    else:  # a ramp: slope t_k + offset; slope = lim (z-1)^2 E(z) / (z Ts) at z = 1
        slope = sp.limit(sp.cancel((z - 1) ** 2 * hp_z * quad / (z * ts)), z, 1)
        assert_close(f.drift_error.slope, float(slope), rtol=1e-10)


def test_order1_errors_are_the_handout_values_for_the_substitution_methods():
    # Backward Euler, Tustin and forward Euler reproduce Tc b exactly, for any Ts.
    for method in ("backward-euler", "tustin", "forward-euler"):
        for Ts in (0.02, 0.01, 0.001):
            f = design_complementary(order=1, Ts=Ts, fc=0.35, method=method)
            assert_close(f.bias_error.value, f.Tc, rtol=1e-12, atol=0)
            assert_close(f.drift_error.slope, f.Tc, rtol=1e-12, atol=0)
            f2 = design_complementary(order=2, Ts=Ts, fc=0.35, method=method)
            assert f2.bias_error.value == 0.0
            assert_close(f2.drift_error.value, f2.Tc**2, rtol=1e-12, atol=0)
            f3 = design_complementary(order=3, Ts=Ts, fc=0.35, method=method)
            assert f3.bias_error.value == 0.0 and f3.drift_error.value == 0.0


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("Ts", [1e-2, 1e-3, 1e-4])
def test_errors_tend_to_the_continuous_limits_as_ts_goes_to_zero(method, Ts):
    # Continuous (handout): order 1 bias Tc b, drift Tc d t + (Tc b - Tc^2 d);
    # order 2 bias 0, drift Tc^2 d; order 3 both 0.  Discrete deviations are O(Ts).
    fc = 0.35
    f1, f2, f3 = (design_complementary(order=n, Ts=Ts, fc=fc, method=method) for n in ORDERS)
    Tc = f1.Tc
    assert abs(f1.bias_error.value - Tc) <= Ts
    assert abs(f1.drift_error.slope - Tc) <= Ts
    assert abs(f1.drift_error.offset - (-(Tc**2))) <= 2 * Tc * Ts
    assert abs(f2.bias_error.value) <= Ts
    if f2.drift_error.bounded:
        assert abs(f2.drift_error.value - Tc**2) <= Tc * Ts
    else:  # zoh: grows, but ever slower
        assert 0 < f2.drift_error.slope <= Ts
        assert abs(f2.drift_error.offset - Tc**2) <= Tc * Ts
    assert abs(f3.bias_error.value) <= Ts
    if not f3.drift_error.bounded:
        assert 0 < f3.drift_error.slope <= Ts
    else:
        assert f3.drift_error.value == 0.0


def test_zoh_errors_match_their_small_ts_series():
    # series of the closed forms in x = Ts/Tc (derived with sympy):
    #   order 2: R(1)/(1-q)^2 = 1/2 + x/6 + ...,  order 3: R(1)/(1-q)^3 = 1/2 + x/4 + ...
    for Ts in (1e-3, 1e-4, 1e-5):
        f2 = design_complementary(order=2, Ts=Ts, fc=0.35, method="zoh")
        f3 = design_complementary(order=3, Ts=Ts, fc=0.35, method="zoh")
        x = Ts / f2.Tc
        assert_close(f2.bias_error.value, Ts * (0.5 + x / 6), rtol=x**2, atol=0)
        assert_close(f3.bias_error.value, Ts * (0.5 + x / 4), rtol=x**2, atol=0)


# --------------------------------------------------------------------------- estimator
@pytest.mark.parametrize(("n", "method"), ALL)
def test_reset_starts_at_equilibrium(n, method):
    f = design_complementary(order=n, Ts=TS, fc=FC, method=method)
    err, _ = run_tilt(f, theta=0.2, steps=200)
    assert_close(err, 0.0, rtol=0, atol=1e-15)  # the low-frequency path is theta_a itself


def test_velocity_filter_coefficients_and_ramp():
    from scipy.signal import lfilter

    N, Ts = 3, 0.01
    vel = velocity_filter(N, Ts)
    num, den = vel  # unpacks as (num, den)
    assert num == (1 / (N * Ts), 0.0, 0.0, -1 / (N * Ts)) and den == (1.0, 0.0, 0.0, 0.0)
    c = 0.7
    x = c * np.arange(40) * Ts
    y = lfilter(num, den, x)
    assert_close(y[N:], c, rtol=1e-12, atol=0)


def test_estimator_rates_of_a_ramp_and_startup():
    f = design_complementary(order=2, Ts=TS, fc=FC)
    N, cpr, gear = 3, 1200.0, 30.0
    est = Estimator(config_for(f, N=N, cpr=cpr, gear=gear))
    est.reset(0.0)
    counts_per_sample = 12  # -> wheel rate 12 * 2 pi / (1200 * 30) / Ts rad/s
    rate = counts_per_sample * 2 * math.pi / (cpr * gear) / TS
    out = [est.step(Measurements.aligned(counts_per_sample * k, counts_per_sample * k, 0.0, G, 0.0))
           for k in range(20)]
    assert out[0].gamma_dot == 0.0 and out[0].theta_dot == 0.0  # history = first sample
    for k in range(1, N):  # start-up: difference to the first sample over N Ts
        assert_close(out[k].gamma_dot, rate * k / N, rtol=1e-12, atol=0)
    for o in out[N:]:
        assert_close(o.gamma_dot, rate, rtol=1e-12, atol=0)
        assert_close(o.theta_dot, 0.0, rtol=0, atol=1e-15)


def test_wheel_angles_straight_motion_and_spin_in_place():
    f = design_complementary(order=2, Ts=TS, fc=FC)
    cpr, gear, r, w, theta0 = 1200.0, 30.0, 0.034, 0.16, 0.1
    est = Estimator(config_for(f, cpr=cpr, gear=gear, r=r, w=w))
    ax, az = -G * math.sin(theta0), G * math.cos(theta0)  # specific force
    per_count = 2 * math.pi / (cpr * gear)  # wheel rad (relative to the body) per count

    est.reset(theta0)
    o = est.step(Measurements.aligned(3600, 3600, ax, az, 0.0))  # straight: 3 motor revs each
    assert_close(o.theta, theta0, rtol=0, atol=1e-15)
    assert_close([o.theta_l, o.theta_r, o.gamma], 3600 * per_count + theta0, rtol=1e-14, atol=0)
    assert_close(o.psi, 0.0, rtol=0, atol=1e-15)

    est.reset(theta0)
    m = 1800  # spin in place: left back, right forward
    o = est.step(Measurements.aligned(-m, m, ax, az, 0.0))
    assert_close(o.gamma, theta0, rtol=1e-14, atol=0)
    assert_close(o.theta_l, -m * per_count + theta0, rtol=1e-14, atol=0)
    assert_close(o.theta_r, m * per_count + theta0, rtol=1e-14, atol=0)
    assert_close(o.psi, (r / w) * 2 * m * per_count, rtol=1e-14, atol=0)
    assert o.psi > 0  # right wheel forward turns toward +psi
    assert_close(o.x, [o.gamma, o.theta, o.gamma_dot, o.theta_dot], rtol=0, atol=0)


@pytest.mark.parametrize(("n", "method"), ALL)
def test_realization_equals_the_handout_form(n, method):
    # theta_hat = H(z) theta_a + [1 - H(z)] theta_g, theta_g[k] = theta_g[k-1] + Ts gyro[k],
    # evaluated with scipy's lfilter from rest, vs the Estimator on random sensor data
    from scipy.signal import lfilter

    f = design_complementary(order=n, Ts=TS, fc=FC, method=method)
    rng = np.random.default_rng(1234)
    steps = 300
    theta_true = 0.2 * np.sin(np.arange(steps) * TS * 3.0) + 0.02 * rng.standard_normal(steps)
    gyro = 0.5 * rng.standard_normal(steps) + 0.1
    est = Estimator(config_for(f))
    est.reset(0.0)
    out = [est.step(Measurements.aligned(0, 0, -G * math.sin(t), G * math.cos(t), float(w)))
           for t, w in zip(theta_true, gyro, strict=True)]
    theta_a = np.array([o.theta_acc for o in out])
    theta_g = np.cumsum(TS * gyro)
    hp_part = lfilter(f.hp_num, f.hp_den, theta_g)
    ref = lfilter(f.lp_num, f.lp_den, theta_a) + hp_part
    assert_close(theta_a, theta_true, rtol=0, atol=1e-15)
    assert_close([o.theta for o in out], ref, rtol=0, atol=1e-12)
    assert_close([o.theta_gyro for o in out], hp_part, rtol=0, atol=1e-12)


def test_config_validation():
    f = design_complementary(order=2, Ts=TS, fc=FC)
    with pytest.raises(InputError, match="Ts"):
        EstimatorConfig(Ts=0.02, filter=f, velocity_window=3, gear_ratio=30.0,
                        counts_per_rev=1200, wheel_radius=0.034, wheel_distance=0.16)
    with pytest.raises(InputError, match="wheel_distance"):
        config_for(f, w=0.0)
    with pytest.raises(OptionError, match="--velocity-window"):
        config_for(f, N=0)


# --------------------------------------------------------------------------- yaw
def test_yaw_pi_sign_closes_the_loop():
    # plant: psi[k+1] = psi[k] + c (u_r - u_l + dist); larger u_r turns toward +psi
    Ts, c, dist = 0.01, 0.025, 0.2
    ctl = YawController(YawPI(kp=3.3, ki=20.0, Ts=Ts))
    psi, psi_ref = 0.0, 0.3
    for _ in range(3000):
        u_delta = ctl.step(psi, psi_ref)
        u_l, u_r = split_voltages(1.0, u_delta)
        psi += c * (u_r - u_l + dist)
    assert_close(psi, psi_ref, rtol=0, atol=1e-9)
    assert ctl.step(0.0, 0.1) > 0  # positive error -> positive u_delta


def test_yaw_pi_equations():
    ctl = YawController(YawPI(kp=2.0, ki=5.0, Ts=0.01))
    assert ctl.step(0.1) == pytest.approx(-0.2, rel=1e-15, abs=0)  # x[0] = 0
    assert ctl.x_yaw == pytest.approx(-0.001, rel=1e-15, abs=0)
    assert ctl.step(0.1) == pytest.approx(-0.2 - 0.005, rel=1e-15, abs=0)
    assert split_voltages(2.0, 0.5) == (1.5, 2.5)
    with pytest.raises(InputError, match="yaw.kp"):
        YawPI(kp=float("nan"), ki=1.0, Ts=0.01)


# --------------------------------------------------------------------------- options
@pytest.mark.parametrize(
    ("kwargs", "option"),
    [
        ({"order": 4, "fc": 1.0}, "--order"),
        ({"order": 0, "fc": 1.0}, "--order"),
        ({"order": 2.0, "fc": 1.0}, "--order"),
        ({"order": 2, "fc": 0.0}, "--fc"),
        ({"order": 2, "fc": -1.0}, "--fc"),
        ({"order": 2, "fc": 50.0}, "--fc"),
        ({"order": 2, "fc": 60.0}, "--fc"),
        ({"order": 2, "fc": float("nan")}, "--fc"),
        ({"order": 2}, "--fc"),
        ({"order": 2, "fc": 1.0, "Tc": 0.1}, "--tc"),
        ({"order": 2, "Tc": 0.0}, "--tc"),
        ({"order": 2, "Tc": 0.001}, "--tc"),
        ({"order": 2, "fc": 1.0, "method": "foo"}, "--method"),
    ],
)
def test_option_errors_name_the_option(kwargs, option):
    with pytest.raises(OptionError) as info:
        design_complementary(Ts=0.01, **kwargs)
    assert info.value.option == option
    assert str(info.value).startswith(option + ": ")
    assert isinstance(info.value, ValueError)


def test_option_error_messages_say_what_is_accepted():
    with pytest.raises(OptionError) as info:
        design_complementary(order=2, Ts=0.01, fc=60)
    assert str(info.value) == "--fc: must be below the Nyquist frequency 50 Hz (got 60)"
    with pytest.raises(OptionError) as info:
        design_complementary(order=2, Ts=0.01, fc=1.0, method="foo")
    assert str(info.value) == (
        "--method: unknown method 'foo'; accepted: backward-euler, tustin, zoh, forward-euler")
    with pytest.raises(OptionError) as info:
        design_complementary(order=4, Ts=0.01, fc=1.0)
    assert str(info.value) == "--order: must be 1, 2 or 3 (got 4)"
    with pytest.raises(InputError, match="Ts"):
        design_complementary(order=2, Ts=0.0, fc=1.0)


def test_tc_and_fc_give_the_same_filter():
    a = design_complementary(order=3, Ts=0.01, fc=0.35, method="zoh")
    b = design_complementary(order=3, Ts=0.01, Tc=1 / (2 * math.pi * 0.35), method="zoh")
    assert_close(a.lp_num, b.lp_num, rtol=1e-13, atol=1e-16)
    assert_close(a.lp_den, b.lp_den, rtol=1e-13, atol=1e-16)


# --------------------------------------------------------------------------- output
def test_filter_to_dict_is_json_and_complete():
    vel = velocity_filter(3, 0.01)
    keys = {"order", "fc", "Tc", "Ts", "method", "lowpass", "highpass", "velocity",
            "bias_error", "drift_error", "drift_error_slope", "zeros_at_one", "stable",
            "warnings"}
    for n, method, fc in [(1, "backward-euler", 0.35), (2, "zoh", 0.35), (2, "tustin", 0.35),
                          (3, "forward-euler", 40.0)]:
        f = design_complementary(order=n, Ts=0.01, fc=fc, method=method)
        d = filter_to_dict(f, vel)
        assert set(d) == keys
        text = json.dumps(d, allow_nan=False, sort_keys=True)
        assert json.loads(text) == d
        assert d["lowpass"]["den"] == d["highpass"]["den"] == list(f.lp_den)
        assert d["velocity"] == {"num": list(vel.num), "den": list(vel.den)}
    d1 = filter_to_dict(design_complementary(order=1, Ts=0.01, fc=0.35), vel)
    assert d1["drift_error"] is None and d1["drift_error_slope"] == pytest.approx(
        1 / (2 * math.pi * 0.35), rel=1e-12, abs=0)
    d2 = filter_to_dict(design_complementary(order=2, Ts=0.01, fc=0.35), vel)
    assert d2["bias_error"] == 0.0 and d2["drift_error_slope"] == 0.0
    du = filter_to_dict(design_complementary(order=3, Ts=0.01, fc=40.0,
                                             method="forward-euler"), vel)
    assert du["stable"] is False and du["bias_error"] is None and du["drift_error_slope"] is None


def test_render_filter_is_complete():
    f = design_complementary(order=2, Ts=0.01, fc=0.35, method="zoh")
    vel = velocity_filter(3, 0.01)
    text = render_filter(f, vel)
    for needle in ("order 2, zoh", "low-pass H(z)", "high-pass 1 - H(z)", "DC gains",
                   "zeros of 1 - H(z) at z = 1: 1", "velocity filter", "warnings:",
                   "constant gyro bias is not rejected"):
        assert needle in text
    table_rows = [ln.split() for ln in text.splitlines() if ln.strip()[:1] in "123"
                  and ln.startswith("    ")]
    assert [r[0] for r in table_rows] == ["1", "2", "3"]
    assert "warnings: none" in render_filter(design_complementary(order=2, Ts=0.01, fc=0.35),
                                             vel)


def test_import_does_not_load_scipy():
    code = ("import sys, balbot_cli.estimate.filters; "
            "sys.exit(1 if any(m.split('.')[0] == 'scipy' for m in sys.modules) else 0)")
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
