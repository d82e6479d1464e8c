"""The coupled pitch + yaw simulation (issue 17) against independent oracles.

* zero yaw commands: the run equals, bit for bit, the same run with the yaw path switched
  off, and the planar vectorized engine (:mod:`balbot_cli.sim.batch`);
* a heading step (and a differential disturbance, an initial heading) equals a discrete
  closed loop written here: the yaw model's exact ZOH from ``scipy.linalg.expm`` of the
  augmented matrix and the controller's yaw PI law as documented in
  :mod:`balbot_cli.firmware.controller` (step 7), no saturation reached;
* the encoders: each wheel ``floor(k (gamma -+ (w/2r) psi - theta))`` with ``k`` and ``w``
  from the parameter file; the heading estimate is ``psi`` up to one count of the difference;
* the sign convention: a positive ``--yaw-setpoint`` turns the robot to positive ``psi``;
* the top view: ``y = 0`` for a straight run, a circle for a constant-curvature arc;
* option bounds, CLI, JSON/CSV columns.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from conftest import assert_close

from balbot_cli.cli.app import main
from balbot_cli.errors import OptionError
from balbot_cli.render.sim import sim_to_csv, sim_to_dict
from balbot_cli.robot.yaw import yaw_model
from balbot_cli.sim import simulate as simmod
from balbot_cli.sim.batch import BatchPlant, BatchSensors, noise_array, run_batch
from balbot_cli.sim.simulate import (
    CSV_COLUMNS,
    SimOptions,
    measure,
    sensor_model,
    simulate,
    simulate_batch,
    top_view_path,
    yaw_metrics,
)

DEG = math.pi / 180


@pytest.fixture(scope="module")
def setup(lab):
    from balbot_cli.design.stages import DesignOptions, build_design
    from balbot_cli.estimate.stage import build_filter
    from balbot_cli.firmware.config import controller_config

    dr = build_design(lab, DesignOptions())
    cfg = controller_config(dr, build_filter(lab, ts=dr.design.Ts))
    return cfg, dr.model.plant


def run(setup, lab, **kw):
    """A run of the plain law; without latency unless given (the discrete oracles have
    none)."""
    cfg, plant = setup
    kw.setdefault("latency", 0.0)
    return simulate(cfg, plant, lab.robot, SimOptions(**kw))


# --------------------------------------------------------------------------- planar case
def test_zero_yaw_is_the_planar_run_bit_for_bit(setup, lab, monkeypatch):
    """No yaw command, disturbance or initial heading: psi stays exactly 0 and the pitch
    series equal those of the same run with the yaw integration switched off."""
    opts = dict(theta0=5 * DEG, setpoint=0.1, disturbance=2.0, disturbance_at=3.0, t_end=5.0)
    with_yaw = run(setup, lab, **opts)
    monkeypatch.setattr(simmod, "_yaw_zoh", lambda *a, **k: None)
    without = run(setup, lab, **opts)
    assert np.array_equal(with_yaw.x, without.x)
    assert np.array_equal(with_yaw.x_hat, without.x_hat)
    assert np.array_equal(with_yaw.u_applied, without.u_applied)
    assert np.array_equal(with_yaw.duty_l, without.duty_l)
    assert with_yaw.summary == without.summary
    assert not with_yaw.psi.any() and not with_yaw.psi_hat.any()
    assert np.array_equal(with_yaw.duty_l, with_yaw.duty_r)


def test_zero_yaw_equals_the_vectorized_planar_engine(setup, lab):
    cfg, plant = setup
    opts = SimOptions(theta0=5 * DEG, setpoint=0.1, t_end=3.0, seed=4)
    ref = simulate(cfg, plant, lab.robot, opts)
    n = ref.t.size
    noise = noise_array([np.random.Generator(np.random.PCG64(4))], n)
    res = run_batch(cfg, BatchPlant.from_params(plant, 1),
                    BatchSensors.uniform(sensor_model(lab.robot, plant), 1), opts, noise=noise,
                    latency=lab.robot.latency)  # simulate's default: the robot's [timing]
    t, x = res.run(0)
    assert_close(x, ref.x, rtol=1e-12, atol=1e-12)
    assert res.summaries()[0] == ref.summary


def test_vectorized_engine_refuses_a_turn_and_batches_fall_back(setup, lab):
    cfg, plant = setup
    opts = SimOptions(theta0=0.0, yaw_setpoint=20 * DEG, t_end=1.0)
    with pytest.raises(ValueError, match="planar"):
        run_batch(cfg, BatchPlant.from_params(plant, 1),
                  BatchSensors.uniform(sensor_model(lab.robot, plant), 1), opts,
                  noise=noise_array([np.random.Generator(np.random.PCG64(0))], 101))
    got = simulate_batch(cfg, plant, lab.robot, opts, [0, 1], vectorize=True)
    assert got == [simulate(cfg, plant, lab.robot, SimOptions(
        theta0=0.0, yaw_setpoint=20 * DEG, t_end=1.0, seed=s)).summary for s in (0, 1)]


# --------------------------------------------------------------------------- yaw loop
def _oracle(lab, cfg, n, *, ref=0.0, psi0=0.0, d=0.0, k_on=0):
    """The discrete yaw loop written out: ZOH by expm, PI of controller.py step 7; the
    differential disturbance ``d`` acts from sample ``k_on`` on."""
    ym = yaw_model(lab.robot)
    m = np.zeros((3, 3))  # [[A, B], [0, 0]]: expm gives [[Phi, Gamma], [0, 1]]
    m[0, 1], m[1, 1], m[1, 2] = 1.0, -ym.b / ym.J, ym.k / ym.J
    e = scipy.linalg.expm(m * float(cfg.Ts))
    phi, gam = e[:2, :2], e[:2, 2]
    kp, ki, ts = float(cfg.yaw.kp), float(cfg.yaw.ki), float(cfg.Ts)
    x = np.array([psi0, 0.0])
    xi = 0.0
    psi, u_s = np.empty(n), np.empty(n)
    for k in range(n):
        err = ref - x[0]             # e = psi_ref - psi_hat
        u = kp * err + ki * xi       # u_delta = kp e + ki x_yaw
        xi += ts * err               # x_yaw[k+1] = x_yaw[k] + Ts e (no clip active)
        psi[k], u_s[k] = x[0], u
        x = phi @ x + gam * (u + (d if k >= k_on else 0.0))
    return psi, u_s


@pytest.mark.parametrize("kw", [dict(yaw_setpoint=60 * DEG),
                                dict(yaw_setpoint=-30 * DEG, yaw_disturbance=0.8,
                                     disturbance_at=1.0),
                                dict(psi0=45 * DEG)])
def test_yaw_response_equals_the_discrete_loop(setup, lab, kw):
    """Ideal sensors, no PWM quantization, upright start: the common mode is exactly 0, the
    pitch stays at rest and the heading follows the linear discrete loop."""
    cfg, _ = setup
    res = run(setup, lab, theta0=0.0, t_end=6.0, ideal_sensors=True, quantize_pwm=False, **kw)
    n = res.t.size
    k_on = round(kw.get("disturbance_at", 0.0) / float(cfg.Ts))
    psi_ref, u_ref = _oracle(lab, cfg, n, ref=kw.get("yaw_setpoint", 0.0),
                             psi0=kw.get("psi0", 0.0), d=kw.get("yaw_disturbance", 0.0),
                             k_on=k_on)
    assert np.max(np.abs(u_ref)) < 0.9 * cfg.v_max  # saturation not reached
    assert_close(res.psi, psi_ref, rtol=0.0, atol=1e-10)
    assert_close(res.u_delta_applied, u_ref, rtol=0.0, atol=1e-9)
    assert_close(res.psi_hat, res.psi, rtol=0.0, atol=1e-12)
    assert not np.any(res.x)  # no common mode: the pitch never moves


def test_positive_setpoint_turns_left(setup, lab):
    """psi > 0 turns toward +y: the right wheel runs ahead (estimator psi = (r/w)(th_r - th_l))."""
    res = run(setup, lab, theta0=0.0, yaw_setpoint=30 * DEG, t_end=10.0)
    assert res.summary.verdict == "settled"
    y = yaw_metrics(res)
    assert 25 * DEG < y.final_heading < 35 * DEG
    assert np.all(res.duty_r[:5] > res.duty_l[:5])
    neg = run(setup, lab, theta0=0.0, yaw_setpoint=-30 * DEG, t_end=10.0)
    assert -35 * DEG < yaw_metrics(neg).final_heading < -25 * DEG
    # a positive differential disturbance (u_r > u_l) also turns left, against the PI
    dist = run(setup, lab, theta0=0.0, yaw_disturbance=1.0, t_end=1.0)
    assert dist.psi[-1] > 0.0


# --------------------------------------------------------------------------- encoders
def test_encoder_counts_follow_the_wheel_formula(lab, setup):
    _, plant = setup
    sm = sensor_model(lab.robot, plant)
    k = plant.N * lab.robot.encoder.counts_per_rev / (2 * math.pi)
    w = 2.0 * abs(float(lab.robot.wheel.com[1]))  # the wheels at y = +-w/2 in {b}
    assert_close(sm.track, w, rtol=1e-12, atol=0.0)
    rng = np.random.default_rng(3)
    for _ in range(200):
        g, th, psi = rng.uniform(-20, 20), rng.uniform(-0.5, 0.5), rng.uniform(-7, 7)
        m = measure(sm, (g, th, 0.0, 0.0), 0.0, 0.0, 0.0, (0.0,) * 6, psi=psi)
        half = w / (2 * plant.r) * psi
        assert m.enc_left == math.floor(k * (g - half - th))
        assert m.enc_right == math.floor(k * (g + half - th))
        assert abs((m.enc_right - m.enc_left) - k * (w / plant.r) * psi) < 1.0


def test_heading_estimate_within_one_count(setup, lab):
    """During a turn the counts differ; psi_hat = psi within one count of the difference,
    (r/w) / k rad, and equals the floor formula applied to the recorded true state."""
    _, plant = setup
    res = run(setup, lab, theta0=2 * DEG, setpoint=0.05, yaw_setpoint=90 * DEG, t_end=4.0)
    k = plant.N * lab.robot.encoder.counts_per_rev / (2 * math.pi)
    one_count = plant.r / plant.w / k
    err = np.abs(res.psi_hat - res.psi)
    assert np.max(err) < one_count
    assert np.max(err) > 0.1 * one_count  # the quantization is really there
    g, th = res.x[:, 0], res.x[:, 1]
    half = plant.w / (2 * plant.r) * res.psi
    diff = np.floor(k * (g + half - th)) - np.floor(k * (g - half - th))
    assert_close(res.psi_hat, (plant.r / plant.w) * diff / k, rtol=1e-12, atol=1e-15)
    assert np.max(np.abs(diff)) > 100  # the wheels really turned apart


# --------------------------------------------------------------------------- top view
def test_straight_run_has_y_zero(setup, lab):
    res = run(setup, lab, setpoint=0.1, t_end=4.0)
    assert not res.position[:, 1].any()
    assert_close(res.position[:, 0], res.wheel_radius * res.x[:, 0], rtol=0.0, atol=1e-12)


def test_top_view_arc_is_a_circle():
    """Constant curvature kappa: x = sin(kappa s)/kappa, y = (1 - cos(kappa s))/kappa."""
    r, kappa = 0.04, 2.5
    s = np.linspace(0.0, 3.0, 301) ** 1.5  # uneven steps
    x = top_view_path(s / r, kappa * s, r)
    assert_close(x[:, 0], np.sin(kappa * s) / kappa, rtol=0.0, atol=1e-12)
    assert_close(x[:, 1], (1 - np.cos(kappa * s)) / kappa, rtol=0.0, atol=1e-12)


def test_drive_and_turn_moves_left(setup, lab):
    res = run(setup, lab, theta0=0.0, setpoint=0.1, yaw_setpoint=45 * DEG, t_end=8.0)
    y = yaw_metrics(res)
    assert res.summary.verdict == "settled"
    assert y.final_y > 0.0 and y.final_x > 0.0
    # the displacement is at most the path length, the axle's travel sum |r dgamma|
    length = res.wheel_radius * np.sum(np.abs(np.diff(res.x[:, 0])))
    assert math.hypot(y.final_x, y.final_y) <= length + 1e-12
    # and the heading at the end of the run points the path's last leg to +45 deg
    leg = res.position[-1] - res.position[-101]
    assert_close(math.atan2(leg[1], leg[0]), res.psi[-101:].mean(), rtol=0.0, atol=1e-2)


# --------------------------------------------------------------------------- outputs
def test_json_and_csv_columns(setup, lab):
    res = run(setup, lab, theta0=0.0, yaw_setpoint=20 * DEG, t_end=1.0)
    d = sim_to_dict(res)
    assert d["options"]["yaw_setpoint"] == 20 * DEG
    assert d["yaw"]["final_heading"] == float(res.psi[-1])
    assert d["yaw"]["heading_error"] == float(res.psi[-1] - 20 * DEG)
    json.dumps(d, allow_nan=False)
    rows = [ln.split(",") for ln in sim_to_csv(res).splitlines()]
    i = CSV_COLUMNS.index
    assert [float(r[i("psi")]) for r in rows[1:]] == res.psi.tolist()
    assert [float(r[i("pos_y")]) for r in rows[1:]] == res.position[:, 1].tolist()


def test_yaw_settling_time_definition(setup, lab):
    res = run(setup, lab, theta0=0.0, psi0=30 * DEG, t_end=10.0)
    y = yaw_metrics(res)
    assert y.settling_time is not None
    inside = np.abs(res.psi) <= max(0.5 * DEG, 0.02 * 30 * DEG)
    j = int(np.searchsorted(res.t, y.settling_time))
    assert inside[j:].all() and not inside[j - 1]


@pytest.mark.parametrize("kw,key", [(dict(yaw_setpoint=361 * DEG), "--yaw-setpoint"),
                                    (dict(yaw_disturbance=-101.0), "--yaw-disturbance"),
                                    (dict(psi0=math.nan), "psi0"),
                                    (dict(yaw_setpoint="1"), "--yaw-setpoint")])
def test_option_bounds(kw, key):
    with pytest.raises(OptionError) as e:
        SimOptions(**kw)
    assert key in str(e.value)


def test_cli_yaw_options(tmp_path, capsys):
    code = main(["simulate", "--yaw-setpoint", "30", "--theta0", "0", "--t-end", "2", "--json"])
    out, _ = capsys.readouterr()
    assert code == 0
    d = json.loads(out)
    assert_close(d["options"]["yaw_setpoint"], 30 * DEG, rtol=1e-15, atol=0.0)
    assert d["yaw"]["final_heading"] > 0.0
    for args, key in ((["--yaw-setpoint", "400"], "--yaw-setpoint"),
                      (["--yaw-disturbance", "150"], "--yaw-disturbance"),
                      (["--yaw-setpoint", "nan"], "--yaw-setpoint")):
        code = main(["simulate", *args, "-o", str(tmp_path / "x.csv")])
        out, err = capsys.readouterr()
        assert code == 2
        assert key in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
        assert not (tmp_path / "x.csv").exists()
    code = main(["simulate", "--yaw-setpoint", "-15", "--t-end", "1"])
    out, _ = capsys.readouterr()
    assert code == 0 and "yaw: final heading" in out


# --------------------------------------------------------------------------- report
@pytest.fixture(scope="module")
def turn_report(lab):
    from balbot_cli.render.report import build_report

    return build_report(lab, t_end=6.0, robust_runs=0)


def test_report_turn_scenarios(turn_report, setup, lab):
    """The report's turns are simulate() runs of the stated scenarios; the table shows them."""
    from balbot_cli.render.report import TURN_SCENARIOS, render_html, render_summary

    assert [t.scenario.key for t in turn_report.turns] == [s.key for s in TURN_SCENARIOS]
    from dataclasses import replace

    from balbot_cli.design.stages import build_design
    from balbot_cli.firmware.config import firmware_config

    cfg, plant = setup
    dr = build_design(lab)
    cfg = replace(cfg, firmware=firmware_config(dr, cfg))  # the report runs what is flashed
    for t in turn_report.turns:
        sc = t.scenario
        ref = simulate(cfg, plant, lab.robot, SimOptions(
            theta0=sc.theta0, setpoint=sc.setpoint, t_end=6.0, yaw_setpoint=sc.yaw_setpoint,
            latency=lab.robot.latency))
        assert np.array_equal(t.nonlinear.psi, ref.psi)
        assert np.array_equal(t.nonlinear.position, ref.position)
        # a PI turns the whole way: within 10 % of the heading step after 6 s
        assert abs(t.nonlinear.psi[-1] - sc.yaw_setpoint) < 0.1 * abs(sc.yaw_setpoint)
    html = render_html(turn_report)
    assert "fig_top_view.svg" in html and "90 deg turn in place" in html
    md = render_summary(turn_report)
    assert "## Turning" in md and "0.1 m step with a 45 deg turn" in md


def test_top_view_figure_has_equal_axes_and_units(turn_report):
    from balbot_cli.render import figures as fg

    entries = [(r.scenario.title, r.nonlinear)
               for r in (*turn_report.scenarios, *turn_report.turns)]
    fig = fg.fig_top_view(entries)
    ax_xy, ax_psi = fig.axes[:2]
    assert ax_xy.get_aspect() == 1.0
    assert "[m]" in ax_xy.get_xlabel() and "[m]" in ax_xy.get_ylabel()
    assert "[deg]" in ax_psi.get_ylabel() and "[s]" in ax_psi.get_xlabel()
    paths = [ln for ln in ax_xy.lines if ln.get_label() in dict(entries)]
    assert len(paths) == len(entries)
    for ln, (_, res) in zip(paths, entries, strict=True):
        assert np.array_equal(ln.get_xydata(), res.position)
    assert fg.render({"a.svg": lambda: fg.fig_top_view(entries)}) == \
        fg.render({"a.svg": lambda: fg.fig_top_view(entries)})


def test_balboa_turn_equals_the_discrete_loop():
    """The same oracle on the Balboa preset (its own yaw inertia, track, gains, PWM)."""
    from balbot_cli.design.stages import DesignOptions, build_design
    from balbot_cli.estimate.stage import build_filter
    from balbot_cli.firmware.config import controller_config
    from balbot_cli.robot.params import load_params

    bal = load_params(Path(__file__).resolve().parents[1] / "params" / "balboa_32u4.toml")
    dr = build_design(bal, DesignOptions())
    cfg = controller_config(dr, build_filter(bal, ts=dr.design.Ts))
    res = simulate(cfg, dr.model.plant, bal.robot, SimOptions(
        theta0=0.0, yaw_setpoint=90 * DEG, t_end=4.0, ideal_sensors=True, quantize_pwm=False,
        latency=0.0))  # the discrete oracle has no latency
    psi_ref, u_ref = _oracle(bal, cfg, res.t.size, ref=90 * DEG)
    assert np.max(np.abs(u_ref)) < 0.9 * cfg.v_max
    assert_close(res.psi, psi_ref, rtol=0.0, atol=1e-10)
    assert_close(res.psi_hat, res.psi, rtol=0.0, atol=1e-12)
