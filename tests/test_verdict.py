"""One stability verdict, used by every command; simulation verdicts and step metrics.

Oracles: the growth rate of a simulated linear loop against the verdict's spectral radius;
closed-form step responses (first order: rise tau ln 9, 2 % settling tau ln 50; second order:
overshoot exp(-zeta pi / sqrt(1 - zeta^2))); constructed series for each verdict rule; the
seed's estimator settings against a 60 s nonlinear run (the issue's observation).
"""

from __future__ import annotations

import importlib.util
import json
import math

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.cli.app import main
from balbot_cli.design.stages import DesignOptions, build_design, build_loop, build_verdict
from balbot_cli.estimate.stage import FilterOptions, build_filter
from balbot_cli.firmware.config import controller_config
from balbot_cli.sim.simulate import (
    SETTLE_THETA,
    SimOptions,
    run_verdict,
    simulate,
    step_metrics,
)

SEED = FilterOptions(order=2, fc=0.35, method="backward-euler")  # the handout seed's default
DEG = math.pi / 180


def run(capsys, *args):
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


# --------------------------------------------------------------------------- verdict
@pytest.mark.parametrize("ts", [0.002, 0.005, 0.01, 0.02])
def test_default_design_is_stable_as_implemented_from_2_to_20_ms(lab, ts):
    """The lab file's defaults (order-1 filter at 0.2 Hz, 30 ms velocity window) stand at
    every sample time from 2 to 20 ms, with at least 3 dB of downward gain margin and
    45 deg of phase margin (the README's "sound margins")."""
    dr = build_design(lab, DesignOptions(ts=ts))
    filt = build_filter(lab, ts=ts)
    assert filt.velocity.N == max(1, round(0.03 / ts))  # the window is a time, not samples
    v = build_verdict(dr, filt)
    assert v.stable and v.spectral_radius < 1.0
    assert 20 * math.log10(v.margins.gain_min) < -3.0
    assert v.margins.phase_deg > 45.0


def _growth(lab, filt_opts, t0=20.0, t1=50.0, span=10.0):
    """|theta| envelope growth between [t0, t0+span] and [t1, t1+span] of the linear plant
    with ideal sensors: the controller class, not the loop matrices."""
    dr = build_design(lab)
    filt = build_filter(lab, filt_opts, ts=dr.design.Ts)
    cfg = controller_config(dr, filt)
    sim = simulate(cfg, dr.model.plant, lab.robot,
                   SimOptions(theta0=1e-5, t_end=t1 + span, ideal_sensors=True,
                              quantize_pwm=False, plant_model="linear", substeps=4))
    th = np.abs(sim.x[:, 1])
    a = th[(sim.t >= t0) & (sim.t < t0 + span)].max()
    b = th[(sim.t >= t1) & (sim.t < t1 + span)].max()
    return b / a, build_verdict(dr, filt), dr.design.Ts


def test_the_seed_default_grows_at_the_verdicts_rate(lab):
    """Order 2 at 0.35 Hz is unstable as implemented: the simulated loop grows by
    rho^((t1 - t0)/Ts), rho the verdict's spectral radius (a different computation: the
    Controller class and RK4 against eigenvalues of the loop matrices)."""
    ratio, v, ts = _growth(lab, SEED)
    assert not v.stable and 1.0 < v.spectral_radius < 1.01
    assert v.margins is None
    assert_close(math.log(ratio), 30.0 / ts * math.log(v.spectral_radius), rtol=0.05)


def test_the_default_decays(lab):
    ratio, v, _ = _growth(lab, FilterOptions(), t0=2.0, t1=8.0, span=2.0)
    assert v.stable and ratio < 1.0


def test_the_seed_default_falls_from_1_deg_within_a_minute(lab):
    """The issue's observation, on the nonlinear robot with noisy sensors."""
    dr = build_design(lab)
    cfg = controller_config(dr, build_filter(lab, SEED, ts=dr.design.Ts))
    s = simulate(cfg, dr.model.plant, lab.robot, SimOptions(theta0=1 * DEG, t_end=60.0)).summary
    assert s.fell and 15.0 < s.fell_at < 60.0 and s.verdict == "fell" and not s.stable
    cfg = controller_config(dr, build_filter(lab, ts=dr.design.Ts))
    s = simulate(cfg, dr.model.plant, lab.robot, SimOptions(theta0=1 * DEG, t_end=60.0)).summary
    assert not s.fell and s.verdict == "settled" and s.stable


def test_verdict_advice_names_what_to_change(lab):
    dr = build_design(lab)
    v = build_verdict(dr, build_filter(lab, SEED, ts=dr.design.Ts))
    text = v.advice()
    for word in ("--fc", "--order", "--q/--r", "order-2", "0.35 Hz", "UNSTABLE"):
        assert word in text, word


def test_design_prints_gains_and_a_banner_when_unstable(capsys):
    code, out, err = run(capsys, "design", "--order", "2", "--fc", "0.35")
    assert code == 0
    assert out.startswith("!" * 78 + "\n!! UNSTABLE AS IMPLEMENTED\n")
    assert "K[gamma]" in out and "none: the loop as implemented is unstable" in out
    assert err.count("\n") == 1 and err.startswith("balbot: warning: the loop as implemented")
    code, out, err = run(capsys, "design", "--order", "2", "--fc", "0.35", "--json")
    data = json.loads(out)
    assert code == 0 and data["margins_implemented"] is None
    imp = data["implemented"]
    assert imp["stable"] is False and imp["spectral_radius"] > 1.0
    assert imp["estimator"] == {"order": 2, "fc": 0.35, "method": "backward-euler",
                                "velocity_window": 3}
    assert len(data["K"]) == 4


def test_design_json_of_the_default_is_stable(capsys, lab):
    code, out, err = run(capsys, "design", "--json")
    data = json.loads(out)
    assert code == 0 and err == ""
    assert data["implemented"]["stable"] is True
    dr = build_design(lab)
    v = build_verdict(dr, build_filter(lab, ts=dr.design.Ts))
    assert data["implemented"]["spectral_radius"] == v.spectral_radius
    assert data["margins_implemented"]["gain_min"] == v.margins.gain_min


def test_exports_refuse_an_unstable_design_unless_forced(capsys, tmp_path):
    header = tmp_path / "g.h"
    code, out, err = run(capsys, "export-gains", "--format", "c", "--fc", "0.35", "--order",
                         "2", "-o", str(header))
    assert (code, out) == (2, "") and err.count("\n") == 1
    assert err.startswith("balbot: error: refusing to export") and "--fc" in err
    assert not header.exists()
    folder = tmp_path / "fw"
    code, _, err = run(capsys, "export-controller", "--fc", "0.35", "--order", "2", "-o",
                       str(folder))
    assert code == 2 and "--force" in err and not folder.exists()
    code, _, _ = run(capsys, "export-gains", "--format", "c", "--fc", "0.35", "--order", "2",
                     "--force", "-o", str(header))
    assert code == 0 and "Verdict: UNSTABLE AS IMPLEMENTED" in header.read_text()
    code, out, _ = run(capsys, "export-gains", "--format", "json", "--fc", "0.35", "--order",
                       "2", "--force")
    imp = json.loads(out)["implemented"]
    assert code == 0 and imp["stable"] is False and imp["forced"] is True
    code, out, _ = run(capsys, "export-gains", "--format", "json")
    imp = json.loads(out)["implemented"]
    assert code == 0 and imp["stable"] is True and imp["forced"] is False


def test_report_renders_an_unstable_design_with_a_banner():
    """The report of `balbot report --fc 0.35 --order 2` (build_report, then the page and the
    summary as render_report makes them), every section built for the unstable design but
    with 2 s of simulated time (the 1 V disturbance starts at 1 s) and 8 sampled robots: the
    banner and the margins row are the verdict's, which neither changes.  Every figure is
    made from the design's numbers, not written as SVG (tests/test_report.py writes them);
    no tuning page: it is the parameter file's, not the design's."""
    from balbot_cli.render.report import (
        FIGURES,
        build_report,
        figure_makers,
        render_html,
        render_summary,
    )

    report = build_report(None, filter_opts=FilterOptions(order=2, fc=0.35), t_end=2.0,
                          robust_runs=8, tune=False)
    html = render_html(report)
    assert '<div class="banner" role="alert"><strong>UNSTABLE AS IMPLEMENTED' in html
    summary = render_summary(report)
    assert summary.splitlines()[2].startswith("> **UNSTABLE AS IMPLEMENTED")
    assert "none: unstable as implemented" in summary
    # the unstable design went through every section and figure, not only the banner
    assert "## Robustness" in summary
    assert report.mujoco is not None or importlib.util.find_spec("mujoco") is None
    makers = figure_makers(report)
    assert all(makers[name]() is not None for name in FIGURES)


def test_simulate_reports_the_verdict(capsys):
    code, out, _ = run(capsys, "simulate", "--json", "--t-end", "10")
    data = json.loads(out)
    assert code == 0 and data["stable"] is True and data["verdict"] == "settled"
    code, out, _ = run(capsys, "simulate", "--json", "--order", "2", "--fc", "0.35", "--theta0",
                       "1", "--t-end", "60")
    data = json.loads(out)
    assert data["stable"] is False and data["verdict"] == "fell"


# --------------------------------------------------------------------------- run verdicts
T = np.arange(0, 10.0 + 1e-9, 0.01)
NOSAT = np.zeros(T.size, dtype=bool)


def test_verdict_rules_on_constructed_series():
    decaying = 5 * DEG * np.exp(-T / 0.5) * np.cos(2 * math.pi * T)
    assert run_verdict(T, decaying, NOSAT, fell=False, settled=True) == "settled"
    assert run_verdict(T, decaying, NOSAT, fell=False, settled=False) == "not settled"
    sustained = 2 * DEG * np.sin(2 * math.pi * 0.7 * T)
    assert run_verdict(T, sustained, NOSAT, fell=False, settled=False) == "limit cycle"
    growing = 0.05 * DEG * np.exp(T / 3) * np.sin(2 * math.pi * 0.67 * T)
    assert run_verdict(T, growing, NOSAT, fell=False, settled=False) == "limit cycle"
    # an oscillation below the settling band is not a limit cycle
    tiny = 0.5 * SETTLE_THETA * np.sin(2 * math.pi * T)
    assert run_verdict(T, tiny, NOSAT, fell=False, settled=True) == "settled"
    # settling just inside the final window, then sensor-noise-sized wiggles that cross the
    # mean many times: not a limit cycle (the swing of the window's second half is small)
    rng = np.random.default_rng(5)
    late = np.where(T < 6.0, 3 * DEG, 3 * DEG * np.exp(-(T - 6.0) / 0.3)) \
        * np.cos(2 * math.pi * 0.8 * T) + 0.1 * DEG * rng.standard_normal(T.size)
    assert run_verdict(T, late, NOSAT, fell=False, settled=True) == "settled"
    # pinned at the voltage limit 30 % of the final window, no oscillation
    sat = T > T[-1] - 0.3 * (T[-1] / 3)
    drift = 0.1 * DEG * T / T[-1]
    assert run_verdict(T, drift, sat, fell=False, settled=False) == "saturated"
    assert run_verdict(T, drift, sat, fell=True, settled=False) == "fell"


def test_step_metrics_of_a_first_order_response():
    tau, x = 0.4, 0.1
    t = np.arange(0, 5.0 + 1e-9, 1e-4)
    m = step_metrics(t, x * (1 - np.exp(-t / tau)), x)
    assert_close(m.rise_time, tau * math.log(9.0), rtol=0, atol=2e-4)
    assert_close(m.settling_time, tau * math.log(50.0), rtol=0, atol=2e-4)
    assert m.overshoot == 0.0 and m.undershoot == 0.0
    assert_close(m.steady_state_error, -x * math.exp(-5.0 / tau), rtol=1e-9)


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_step_metrics_overshoot_of_a_second_order_response(zeta):
    wn, x = 4.0, -0.2  # a negative step: metrics follow the sign of the set-point
    t = np.arange(0, 20.0 + 1e-9, 1e-4)
    wd = wn * math.sqrt(1 - zeta ** 2)
    y = x * (1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2)
                                            * np.sin(wd * t)))
    m = step_metrics(t, y, x)
    assert_close(m.overshoot, 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2)),
                 rtol=1e-6)
    assert m.settling_time is not None and m.settling_time < 4.5 / (zeta * wn)


def test_wrong_way_start_is_the_undershoot():
    t = np.linspace(0, 3, 3001)
    y = 0.1 * (1 - np.exp(-t)) - 0.3 * t * np.exp(-5 * t)  # starts the wrong way
    m = step_metrics(t, y, 0.1)
    assert_close(m.undershoot, 100 * (-float(y.min()) / 0.1), rtol=1e-12)
    assert m.undershoot > 0


def test_simulated_step_metrics_of_the_lab_robot(lab):
    """The 0.1 m step on the linear loop with ideal sensors: the metrics are the function of
    the recorded series (recomputed here) and the step settles within the run."""
    dr = build_design(lab)
    cfg = controller_config(dr, build_filter(lab, ts=dr.design.Ts))
    sim = simulate(cfg, dr.model.plant, lab.robot,
                   SimOptions(theta0=0.0, setpoint=0.1, t_end=15.0, ideal_sensors=True))
    st = sim.summary.step
    y = dr.model.plant.r * sim.x[:, 0]
    assert st.overshoot == pytest.approx(max(0.0, y.max() / 0.1 - 1) * 100, rel=1e-12)
    assert st.settling_time is not None and st.settling_time < 15.0
    assert abs(st.steady_state_error) < 2e-3


def test_loop_eigenvalues_are_the_verdicts(lab):
    """The verdict's radius is the largest |eig| of the implemented loop (loop.py)."""
    dr = build_design(lab)
    filt = build_filter(lab, ts=dr.design.Ts)
    loop = build_loop(dr, filt)
    ev = np.linalg.eigvals(loop.Phi - loop.Gamma @ loop.K)
    assert build_verdict(dr, filt).spectral_radius == float(np.max(np.abs(ev)))
