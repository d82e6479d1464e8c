"""The aggregates the commands print, each against an oracle that does not share its code:
closed forms on constructed inputs, and numpy (or the standard library's ``statistics``)
recomputing them from the per-run values and trajectories the same call returns.

- ``verify``: the rms of |MuJoCo - balbot| is the root of the mean square;
- ``robust``: the p5 / p50 / p95 columns are those percentiles of the per-run CSV rows;
- ``simulate --runs``: the settling-time median is the median of the per-run times;
- ``ControllerConfig.max_code`` without ``pwm_max``: the timer's TOP for ``bits`` bits.

Each pair (a closed form, a recomputation) kills the same plausible bug by two routes.
"""

from __future__ import annotations

import csv
import io
import math
import statistics
from dataclasses import replace

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.sim.simulate import SimOptions, SimSummary


# --------------------------------------------------------------------------- verify: rms
def _trajectory(n: int, *, theta=0.0, position=0.0, psi=0.0):
    from balbot_cli.sim.verify import Trajectory

    z = np.zeros(n)
    return Trajectory(t=np.arange(n) * 0.01, theta=z + theta, position=z + position,
                      psi=z + psi, u_l=z, u_r=z)


def test_agreement_rms_is_the_root_mean_square_closed_form():
    """Over whole periods sum sin^2 = N/2, so a sine of amplitude A has rms A/sqrt(2); a
    constant c has rms |c|; +-a alternating has rms a.  The mean square (A^2/2, c^2, a^2)
    differs from each for the amplitudes chosen."""
    from balbot_cli.sim.verify import agreement

    n = 400  # 4 whole periods of 100 samples
    k = np.arange(n)
    amp, c, a = 0.3, 0.25, 0.5
    ref = _trajectory(n)
    other = _trajectory(n, position=-c)
    other = replace(other, theta=amp * np.sin(2 * math.pi * k / 100),
                    psi=a * (-1.0) ** k)
    # a longer run: only the common samples count
    longer = replace(ref, t=np.arange(n + 50) * 0.01, theta=np.r_[ref.theta, np.full(50, 9.0)],
                     position=np.r_[ref.position, np.full(50, 9.0)],
                     psi=np.r_[ref.psi, np.full(50, 9.0)])
    for first in (ref, longer):
        ag = agreement(first, other)
        assert ag.samples == n
        assert_close(ag.theta_rms, amp / math.sqrt(2.0), rtol=1e-12, what="sine rms")
        assert_close(ag.position_rms, c, rtol=1e-12, what="constant rms")
        assert_close(ag.psi_rms, a, rtol=1e-12, what="alternating rms")
        assert_close([ag.theta_max, ag.position_max, ag.psi_max], [amp, c, a], rtol=1e-12)
    # the bug this guards against gives a different number for each signal
    assert abs(amp ** 2 / 2 - amp / math.sqrt(2)) > 0.1 and abs(c ** 2 - c) > 0.1


@pytest.fixture(scope="module")
def verify_tilt(lab):
    pytest.importorskip("mujoco")
    from balbot_cli.sim.verify import VerifyOptions, run_verify

    return run_verify(lab, opts=VerifyOptions(scenarios=("tilt",), t_end=1.0))


def test_verify_rms_recomputed_from_the_returned_trajectories(verify_tilt):
    """numpy's sqrt(mean(d^2)) of the two trajectories ``run_verify`` returns, over the
    samples both have, is the agreement it reports; rms <= max <= sqrt(n) rms."""
    assert verify_tilt.scenarios
    for sc in verify_tilt.scenarios:
        mj, bb, ag = sc.mujoco, sc.balbot, sc.agreement
        n = min(mj.t.size, bb.t.size)
        assert ag.samples == n and n > 100
        for sig in ("theta", "position", "psi"):
            d = np.asarray(getattr(mj, sig))[:n] - np.asarray(getattr(bb, sig))[:n]
            rms = float(np.sqrt(np.mean(np.square(d))))
            got_rms, got_max = getattr(ag, f"{sig}_rms"), getattr(ag, f"{sig}_max")
            assert_close(got_rms, rms, rtol=1e-12, atol=1e-300, what=f"{sc.name} {sig} rms")
            assert_close(got_max, float(np.max(np.abs(d))), rtol=1e-12, atol=1e-300,
                         what=f"{sc.name} {sig} max")
            assert got_rms <= got_max * (1 + 1e-12) <= math.sqrt(n) * got_rms * (1 + 1e-9)
    # the differences are far below 1, where the mean square and the rms differ most
    th = verify_tilt.scenarios[0].agreement
    assert 0 < th.theta_rms < 0.1 and th.theta_rms ** 2 < 0.5 * th.theta_rms


# --------------------------------------------------------------------------- robust: p5/p50/p95
def test_robust_percentiles_are_5_50_95_closed_form():
    """numpy's linear interpolation on 0, 1, ..., 100 returns q itself for the q-th
    percentile, so the three numbers are exactly 5, 50, 95; NaNs are left out; the JSON
    names them p5, p50, p95."""
    from balbot_cli.render.robust import _pct_dict
    from balbot_cli.sim.robust import _pct

    assert _pct(np.arange(101.0)) == (5.0, 50.0, 95.0)
    assert _pct(np.r_[np.arange(101.0), np.nan, np.inf]) == (5.0, 50.0, 95.0)
    # 0..20: the q-th percentile is q/5
    assert_close(_pct(np.arange(21.0)), [1.0, 10.0, 19.0], rtol=1e-14)
    assert _pct(np.array([np.nan])) is None
    assert _pct_dict((1.0, 2.0, 3.0)) == {"p5": 1.0, "p50": 2.0, "p95": 3.0}


@pytest.fixture(scope="module")
def robust_run(lab):
    from balbot_cli.sim.robust import run_robust

    return run_robust(lab, runs=20, t_end=1.5, seed=2)


def test_robust_percentiles_recomputed_from_the_csv_rows(robust_run):
    """The CSV (one row per run) read back with the csv module; numpy's percentiles of
    each column over the runs that stayed up (settling time: over the runs that settled)
    are the JSON's and the text table's p5 / p50 / p95."""
    from balbot_cli.render.robust import render_robust, robust_to_csv, robust_to_dict

    res = robust_run
    rows = list(csv.DictReader(io.StringIO(robust_to_csv(res))))
    assert len(rows) == res.runs == 20
    d = robust_to_dict(res)
    text = render_robust(res)
    col = {k: np.array([float(r[k]) if r[k] != "" else np.nan for r in rows])
           for k in rows[0] if k != "run"}
    for s, sd in zip(res.scenarios, d["scenarios"], strict=True):
        up = col[f"{s.name}.fell"] == 0
        settled = col[f"{s.name}.settled"] == 1
        differs = 0
        for metric, mask in (("settling_time", settled), ("overshoot", up),
                             ("peak_voltage", up), ("max_tilt", up)):
            v = col[f"{s.name}.{metric}"][mask]
            v = v[np.isfinite(v)]
            got = sd["percentiles"][metric]
            if v.size == 0:
                assert got is None
                continue
            want = np.percentile(v, [5, 50, 95])
            assert_close([got["p5"], got["p50"], got["p95"]], want, rtol=1e-12, atol=1e-300,
                         what=f"{s.name}.{metric}")
            differs += abs(np.percentile(v, 90) - want[2]) > 1e-6 * abs(want[2])
        assert differs >= 2  # p90 would not pass for these columns
        # the text shows the same p95 (4 significant digits)
        assert f"{sd['percentiles']['peak_voltage']['p95']:.4g}" in text
    lin = d["linear"]["percentiles"]
    for key in ("spectral_radius", "gain_min", "gain_max"):
        v = col[f"linear.{key}"]
        v = v[np.isfinite(v)]
        assert_close([lin[key]["p5"], lin[key]["p50"], lin[key]["p95"]],
                     np.percentile(v, [5, 50, 95]), rtol=1e-12, what=f"linear.{key}")


# --------------------------------------------------------------------------- Monte Carlo median
def _summary(settling: float | None, *, fell: bool = False) -> SimSummary:
    return SimSummary(fell=fell, fell_at=1.0 if fell else None, max_abs_theta=0.1,
                      final_theta=0.0, final_position=0.0, peak_voltage=1.0,
                      saturated_fraction=0.0, settling_time=settling, t_end=6.0, samples=601)


def _replay(summaries: list[SimSummary]):
    """A stand-in for ``simulate_batch`` that hands out ``summaries`` in order."""
    it = iter(summaries)

    def batch(cfg, plant, robot, opts, seeds):
        return [next(it) for _ in seeds]
    return batch


@pytest.fixture(scope="module")
def lab_controller(lab):
    from balbot_cli.sim.simulate import _controller

    return _controller(lab, None, None)


def test_monte_carlo_median_closed_form(lab, lab_controller, monkeypatch):
    """Runs with settling times 1, 2, 9 s, one unsettled and one fallen: the median of the
    settled is 2 s (the mean would be 4 s), the max 9 s, two unsettled; with 1, 2, 3, 10 s
    the median is 2.5 s (the mean 4 s)."""
    from balbot_cli.sim import montecarlo

    cfg, plant = lab_controller
    for times, median in (((1.0, 2.0, 9.0, None), 2.0), ((1.0, 2.0, 3.0, 10.0), 2.5)):
        fake = [_summary(t) for t in times] + [_summary(None, fell=True)]
        monkeypatch.setattr(montecarlo, "simulate_batch", _replay(fake))
        mc = montecarlo.monte_carlo(cfg, plant, lab.robot, SimOptions(), range(len(fake)))
        settled = [t for t in times if t is not None]
        assert mc.settling_time_median == median
        assert mc.settling_time_max == max(settled)
        assert mc.unsettled == len(fake) - len(settled) and mc.fell == 1
        assert mc.settling_time_median != pytest.approx(sum(settled) / len(settled))


def test_monte_carlo_median_recomputed_from_the_runs(lab):
    """Simulated noise seeds: the median the summary reports is numpy's and statistics'
    median of the per-run settling times it returns, and differs from their mean."""
    from balbot_cli.sim.montecarlo import run_monte_carlo

    mc = run_monte_carlo(lab, None, SimOptions(theta0=math.radians(5.0), t_end=5.0), 8)
    settled = [s.settling_time for s in mc.per_run if s.settling_time is not None]
    assert len(settled) >= 4, [s.settling_time for s in mc.per_run]
    assert mc.unsettled == mc.runs - len(settled)
    want = statistics.median(settled)
    assert_close(mc.settling_time_median, want, rtol=1e-12, what="median settling time")
    assert_close(mc.settling_time_median, float(np.median(settled)), rtol=1e-12)
    assert abs(float(np.mean(settled)) - want) > 1e-6  # the mean would not pass
    assert mc.settling_time_max == max(settled)


# --------------------------------------------------------------------------- max_code
#: ATmega32U4 datasheet (Atmel 7766, section 14 "16-bit Timer/Counter (Timer/Counter1 and 3)",
#: Table 14-5, Waveform Generation Mode): modes 1, 2, 3 "PWM, Phase Correct, 8/9/10-bit" count
#: to TOP = 0x00FF, 0x01FF, 0x03FF; OCR1x = TOP holds the non-inverting output high the whole
#: period (100 % duty), so the largest duty code of a ``bits``-bit PWM is that TOP.
DATASHEET_TOP = {8: 0x00FF, 9: 0x01FF, 10: 0x03FF}


def _config(cfg, *, bits: int):
    """The lab's controller with a ``bits``-bit PWM and no explicit top (the fallback)."""
    return replace(cfg, pwm_bits=bits, pwm_max=None)


def test_max_code_fallback_is_the_timers_top(lab_controller):
    """Without ``pwm_max`` the largest code is the datasheet's TOP of the ``bits``-bit
    phase-correct PWM; ``[pwm] bits`` gives the same top in the parameter file."""
    from balbot_cli.robot.params import Pwm

    cfg, _ = lab_controller
    for bits, top in DATASHEET_TOP.items():
        c = _config(cfg, bits=bits)
        assert c.max_code == top
        assert_close(c.duty_per_volt, top / c.nominal_v_bus, rtol=1e-15)
        assert Pwm(bits=bits).top == top
    # with pwm_max (the Balboa's ICR1 = 400: 16 MHz / (2 * 400) = 20 kHz, the datasheet's
    # f = f_clk / (2 N TOP) for phase-correct PWM) the top is pwm_max itself
    assert replace(cfg, pwm_bits=9, pwm_max=400).max_code == 400
    assert 16e6 / (2 * 1 * 400) == 20e3


def test_full_voltage_commands_the_full_duty_top(lab_controller):
    """The duty code of +-v_bus through ``duty_code`` with the configuration's scale is
    +-TOP (100 % duty); half the bus voltage is TOP/2 rounded half away from zero."""
    from balbot_cli.firmware.controller import duty_code

    cfg, _ = lab_controller
    for bits, top in DATASHEET_TOP.items():
        c = _config(cfg, bits=bits)
        v = c.nominal_v_bus
        assert duty_code(v, c.duty_per_volt, c.max_code) == top
        assert duty_code(-v, c.duty_per_volt, c.max_code) == -top
        assert duty_code(2 * v, c.duty_per_volt, c.max_code) == top  # clipped at TOP
        assert duty_code(v / 2, c.duty_per_volt, c.max_code) == math.floor(top / 2 + 0.5)


def test_pwm_bits_of_a_max_code_is_the_smallest_timer_that_holds_it(lab):
    """``[pwm] max_code = M`` (no bits) runs on the smallest PWM with 2^bits - 1 >= M:
    ceil(log2(M + 1)) bits (400 -> 9, 255 -> 8, 256 -> 9, 1023 -> 10)."""
    from balbot_cli.firmware.config import _pwm_bits

    for m in (1, 255, 256, 400, 511, 512, 1023, 65535):
        robot = lab.robot.model_copy(update={"pwm_": lab.robot.pwm.model_copy(
            update={"bits": None, "max_code": m})})
        bits = _pwm_bits(robot)
        assert bits == max(1, math.ceil(math.log2(m + 1))), m
        assert 2 ** bits - 1 >= m > 2 ** (bits - 1) - 1
