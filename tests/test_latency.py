"""Latency in the loop: the delayed ZOH and the implemented loop with the duty landing late.

Oracles: the closed form of the delayed ZOH of a scalar plant; a fine-step continuous
integration (scipy's solve_ivp, tight tolerances, split at every input switch) of the
plant with the delayed piecewise-constant input; the zero-latency loop unchanged bit for
bit; the issue's observations on the two presets (Balboa: unstable at 3.4 ms, a whole
sample stable; the lab robot robust to the same latencies).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import assert_close, example_plant

from balbot_cli.design.discretize import split_latency, zoh, zoh_delayed
from balbot_cli.design.stages import build_design, build_loop
from balbot_cli.errors import InputError
from balbot_cli.estimate.stage import build_filter


@pytest.mark.parametrize("a", [-3.0, 0.7, 25.0])
@pytest.mark.parametrize("delta_frac", [0.0, 0.34, 0.999])
def test_scalar_delayed_zoh_closed_form(a, delta_frac):
    """dx/dt = a x + b u(t - tau): Gamma0 = b/a (e^{a(T - d)} - 1),
    Gamma1 = e^{a(T - d)} b/a (e^{a d} - 1), Phi = e^{aT}."""
    b, ts = 2.5, 0.01
    delta = delta_frac * ts
    dd = zoh_delayed([[a]], [[b]], ts, 2 * ts + delta)
    assert dd.whole == 2 and dd.fraction == pytest.approx(delta, abs=1e-15)
    g0 = b / a * (math.exp(a * (ts - delta)) - 1.0)
    g1 = math.exp(a * (ts - delta)) * b / a * (math.exp(a * delta) - 1.0)
    assert_close(dd.Phi[0, 0], math.exp(a * ts), rtol=1e-13)
    assert_close(dd.Gamma0[0, 0], g0, rtol=1e-12, atol=1e-16)
    assert_close(dd.Gamma1[0, 0], g1, rtol=1e-12, atol=1e-16)


def test_latency_splits_into_whole_samples_and_a_fraction():
    assert split_latency(0.0, 0.01) == (0, 0.0)
    assert split_latency(0.03, 0.01) == (3, 0.0)       # 3 * 0.01 is not 2 samples + 0.01
    d, f = split_latency(0.0134, 0.01)
    assert d == 1 and f == pytest.approx(0.0034, abs=1e-15)
    with pytest.raises(InputError, match="latency"):
        split_latency(-1e-3, 0.01)
    with pytest.raises(InputError, match="latency"):
        split_latency(0.2, 0.01)


@pytest.mark.parametrize("latency", [0.0, 0.0034, 0.01, 0.0134])
def test_delayed_zoh_against_fine_continuous_integration(latency):
    """The recursion x[k+1] = Phi x + Gamma0 u[k-d] + Gamma1 u[k-d-1] against solve_ivp of
    dx/dt = A x + B u(t - tau) with u piecewise constant (u[k] from t_k + tau)."""
    from scipy.integrate import solve_ivp

    A, B = example_plant()
    ts, n = 0.01, 40
    rng = np.random.default_rng(7)
    u = rng.uniform(-1.0, 1.0, n)
    dd = zoh_delayed(A, B, ts, latency)
    x0 = np.array([0.01, -0.02, 0.05, 0.1])

    def u_at(t: float) -> float:  # the input applied at time t (0 before the first lands)
        j = math.floor((t - latency) / ts + 1e-9)
        return float(u[j]) if 0 <= j < n else 0.0

    # exact reference: integrate between every sample and every switch instant
    cuts = sorted({k * ts for k in range(n + 1)} | {k * ts + latency for k in range(n)
                                                    if k * ts + latency < n * ts})
    x, ref = x0.copy(), {0: x0.copy()}
    for t0, t1 in zip(cuts[:-1], cuts[1:], strict=True):
        v = u_at(0.5 * (t0 + t1))
        sol = solve_ivp(lambda t, y, v=v: A @ y + B[:, 0] * v, (t0, t1), x, method="DOP853",
                        rtol=1e-12, atol=1e-14)
        x = sol.y[:, -1]
        k = round(t1 / ts)
        if abs(t1 - k * ts) < 1e-12:
            ref[k] = x.copy()
    # the delayed recursion
    d = dd.whole
    xs = [x0.copy()]
    x = x0.copy()
    for k in range(n):
        new = u[k - d] if k - d >= 0 else 0.0
        old = u[k - d - 1] if k - d - 1 >= 0 else 0.0
        x = dd.Phi @ x + dd.Gamma0[:, 0] * new + dd.Gamma1[:, 0] * old
        xs.append(x.copy())
    for k in range(n + 1):
        assert_close(xs[k], ref[k], rtol=1e-9, atol=1e-11, what=f"x[{k}]")


def test_split_integral_sums_to_the_plain_zoh():
    A, B = example_plant()
    dd = zoh_delayed(A, B, 0.01, 0.0062)
    assert_close(dd.Gamma0 + dd.Gamma1, zoh(A, B, 0.01).Gamma, rtol=1e-12, atol=1e-15)


def _radius(loop) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(loop.Phi - loop.Gamma @ loop.K))))


def test_zero_latency_leaves_the_loop_unchanged(lab):
    dr = build_design(lab)
    filt = build_filter(lab, ts=dr.design.Ts)
    plain = build_loop(dr, filt, latency=0.0)
    from balbot_cli.design.loop import implemented_loop

    lm, p = dr.model.linear, dr.model.plant
    ref = implemented_loop(dr.design, filt.tilt, filt.velocity.N, A=lm.A, B=lm.B,
                           imu_height=lab.robot.imu.position[2], gravity=p.g,
                           wheel_radius=p.r)
    assert np.array_equal(plain.Phi, ref.Phi) and np.array_equal(plain.K, ref.K)
    assert plain.labels == ref.labels


def test_whole_samples_add_states_and_the_oldest_command_feeds_the_plant(lab):
    """With latency = 2 Ts the plant is driven by u[k-2] alone (Gamma1 = 0), and the loop
    gains two states; its first-row input column is zero."""
    dr = build_design(lab)
    filt = build_filter(lab, ts=dr.design.Ts)
    base = build_loop(dr, filt, latency=0.0)
    late = build_loop(dr, filt, latency=2 * dr.design.Ts)
    assert len(late.labels) == len(base.labels) + 2
    assert late.labels[-2:] == ("u[k-2]", "u[k-3]")
    assert np.all(late.Gamma[:4] == 0.0)
    i2 = late.labels.index("u[k-2]")
    assert_close(late.Phi[:4, i2], dr.design.Gamma[:, 0], rtol=1e-12, atol=0)


def test_balboa_loses_its_loop_near_3_ms_the_lab_robot_does_not(lab):
    """The issue's observation: today's Balboa design (Ts 10 ms, order-2 filter at
    0.35 Hz, rho 500) is stable without latency and with a whole sample, unstable at 3.4 ms;
    the lab robot stays stable from 0 to 5 ms."""
    from balbot_cli.robot.paramfile import preset_text
    from balbot_cli.robot.params import parse_params

    text = preset_text("balboa-32u4")
    # today's (issue 23) Balboa design, whatever the preset now ships
    import re

    text = re.sub(r"(?m)^ts = .*$", 'ts = "10 ms"', text)
    text = re.sub(r"(?m)^rho = .*$", "rho = 500", text)
    text = re.sub(r"(?m)^order = .*$", "order = 2", text)
    text = re.sub(r"(?m)^crossover = .*$", 'crossover = "0.35 Hz"', text)
    balboa = parse_params(text.encode(), source="balboa-issue23.toml")
    dr = build_design(balboa)
    filt = build_filter(balboa, ts=dr.design.Ts)
    assert _radius(build_loop(dr, filt, latency=0.0)) < 1.0
    assert _radius(build_loop(dr, filt, latency=0.01)) < 1.0
    assert _radius(build_loop(dr, filt, latency=0.0034)) > 1.0
    dl = build_design(lab)
    fl = build_filter(lab, ts=dl.design.Ts)
    for lat in (0.0, 0.001, 0.0025, 0.0034, 0.005):
        assert _radius(build_loop(dl, fl, latency=lat)) < 0.999
