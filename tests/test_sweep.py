"""`balbot sweep`: grids, the per-design metrics against the single-design path and the
one verdict, the Pareto front against brute force, outputs and `design --from-sweep`."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.cli.app import main
from balbot_cli.design.sweep import (
    COLUMNS,
    STEP_M,
    TILT_DEG,
    Sweep,
    pareto_brute_force,
    pareto_front,
    parse_grid,
    run_sweep,
)
from balbot_cli.errors import OptionError


@pytest.fixture(scope="module")
def result(lab):
    grids = {"r": parse_grid("--r", "100:3000:5:log"), "fc": parse_grid("--fc", "0.1,0.4,1.5"),
             "order": (1, 2), "q_theta": parse_grid("--q-theta", "3000:20000:2")}
    return run_sweep(lab, Sweep(grids))


# --------------------------------------------------------------------------- grids
def test_grid_syntax():
    assert parse_grid("--r", "10:1000:3:log") == pytest.approx((10.0, 100.0, 1000.0), rel=1e-14)
    assert parse_grid("--r", "1:2:5") == (1.0, 1.25, 1.5, 1.75, 2.0)
    assert parse_grid("--r", "3") == (3.0,)
    assert parse_grid("--r", "1,2.5,1e3") == (1.0, 2.5, 1000.0)
    assert parse_grid("--order", "1:3:3", integer=True) == (1, 2, 3)
    for bad in ("1:2:0", "1:2:-3", "0:10:3:log", "-1:10:3:log", "1:2", "1:2:3:lin", "a,b",
                "1:2:x", "nan,1"):
        with pytest.raises(OptionError, match="^--r: "):
            parse_grid("--r", bad)


@pytest.mark.parametrize("args, message", [
    (["--r", "1:2:0"], "--r: COUNT must be an integer >= 1, got 0"),
    (["--qi", "1:2:-4"], "--qi: COUNT must be an integer >= 1, got -4"),
    (["--fc", "0:1:3:log"], "--fc: a log grid needs START > 0 and STOP > 0"),
    (["--r", "-5:10:3:log"], "--r: a log grid needs START > 0 and STOP > 0"),
    (["--r", "1:10:1001", "--qi", "0:1:1000"], "--yes: the grid has 1,001,000 designs"),
    (["--r", "0,1"], "--r: expected values > 0, got 0"),
    (["--order", "1.5"], "--order: expected integers"),
])
def test_bad_grids_exit_2_and_write_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "s.csv"
    assert main(["sweep", *args, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"balbot: error: {message}") and err.count("\n") == 1
    assert not out.exists()


# --------------------------------------------------------------------------- Pareto
def test_pareto_equals_brute_force_on_random_points_with_ties():
    rng = np.random.default_rng(0)
    for n in (1, 2, 17, 300, 2500):  # 2500: the incremental path
        f = rng.integers(0, 12, size=(n, 3)).astype(float)
        f[rng.random(n) < 0.1, 1] = np.nan
        assert np.array_equal(pareto_front(f), pareto_brute_force(f))


def test_pareto_of_the_sweep_equals_brute_force(result):
    """Oracle: the front by its definition (sweep's docstring), every pair compared:
    non-dominated in (step settling time, peak voltage of the reference scenarios,
    -implemented phase margin) among the *ready* designs only.  (Before the verdict it was
    over (settling, step peak voltage, -PM) among all designs stable as implemented; the
    issue "Ready to flash": a fragile or unstable design must never be ranked.)"""
    c = result.columns
    f = np.column_stack([c["settling_time"], c["peak_voltage"],
                         -c["phase_margin_implemented"]])
    f[c["verdict"] != "ready"] = np.nan
    assert np.array_equal(result.pareto, pareto_brute_force(f))
    assert 0 < result.pareto.size < result.size
    assert np.array_equal(np.flatnonzero(c["pareto"]), result.pareto)
    assert set(c["verdict"][result.pareto]) == {"ready"}
    # the restriction matters here: some fragile design would be on an unrestricted front
    g = f.copy()
    stable = c["stable_implemented"] > 0
    g[stable] = np.column_stack([c["settling_time"], c["peak_voltage"],
                                 -c["phase_margin_implemented"]])[stable]
    assert set(c["verdict"][pareto_brute_force(g)]) >= {"ready", "fragile"}


# --------------------------------------------------------------------------- per design
def _single(lab, c, i):
    from balbot_cli.design.stages import DesignOptions, build_design
    from balbot_cli.estimate.stage import FilterOptions, build_filter

    q = ",".join(repr(float(c[k][i])) for k in ("q_gamma", "q_theta", "q_gamma_dot",
                                                "q_theta_dot"))
    dr = build_design(lab, DesignOptions(q=q, qi=float(c["qi"][i]), r=float(c["r"][i]),
                                         ts=float(c["ts"][i])))
    filt = build_filter(lab, FilterOptions(order=int(c["order"][i]), fc=float(c["fc"][i])),
                        ts=float(c["ts"][i]))
    return dr, filt


def test_sweep_equals_the_single_design_path_and_the_one_verdict(lab, result):
    from balbot_cli.design.stages import build_verdict

    c = result.columns
    rng = np.random.default_rng(42)
    picks = rng.choice(result.size, size=8, replace=False)
    unstable = np.flatnonzero(c["stable_implemented"] == 0)
    if unstable.size:
        picks = np.append(picks, unstable[0])
    for i in picks:
        dr, filt = _single(lab, c, i)
        d = dr.design
        assert_close([c[k][i] for k in ("K_gamma", "K_theta", "K_gamma_dot", "K_theta_dot")],
                     d.K, rtol=1e-9, atol=0.0)
        assert_close(c["Ki"][i], d.Ki, rtol=1e-9, atol=0.0)
        assert_close(c["max_abs_z"][i], abs(d.poles[0]), rtol=1e-9, atol=0.0)
        assert_close(c["slowest_tau"][i], d.pole_info[0].tau, rtol=1e-8, atol=0.0)
        assert_close(c["phase_margin"][i], d.margins.phase_deg, rtol=1e-6, atol=0.0)
        assert_close(c["gain_min"][i], d.margins.gain_min, rtol=1e-6, atol=0.0)
        assert_close(c["gain_max"][i], d.margins.gain_max, rtol=1e-6, atol=0.0)
        assert_close(c["disk_alpha"][i], d.margins.disk_alpha, rtol=1e-6, atol=0.0)
        v = build_verdict(dr, filt)
        assert bool(c["stable_implemented"][i]) == v.stable
        assert_close(c["spectral_radius_implemented"][i], v.spectral_radius, rtol=1e-9, atol=0)
        if v.stable:
            assert_close(c["phase_margin_implemented"][i], v.margins.phase_deg, rtol=1e-6,
                         atol=0.0)
            assert_close(c["gain_min_implemented"][i], v.margins.gain_min, rtol=1e-6, atol=0.0)
            assert_close(c["gain_max_implemented"][i], v.margins.gain_max, rtol=1e-6, atol=0.0)
            assert_close(c["disk_alpha_implemented"][i], v.margins.disk_alpha, rtol=1e-6,
                         atol=0.0)
        else:
            assert math.isnan(c["phase_margin_implemented"][i])


def _run(loop, d, n, xi, ref):
    """n samples of the implemented loop with u = Nu r - K (x_hat - Nx r) - Ki x_I, the
    set-point r[k] = ref[k] (a sequence: the firmware's ramp); the states and commands."""
    i_xi = loop.labels.index("x_I")
    xs, us = [], []
    for k in range(n):
        u = float(-(loop.K @ xi)[0] + (d.Nu + d.K @ d.Nx) * ref[k])
        xs.append(xi.copy())
        us.append(u)
        xi = loop.Phi @ xi + loop.Gamma[:, 0] * u
        xi[i_xi] -= ref[k]
    return np.array(xs), np.array(us)


def test_step_metrics_equal_a_sample_by_sample_run_of_the_implemented_loop(lab, result):
    """Oracle: loop.implemented_loop (with the file's latency, as the sweep's default)
    stepped one sample at a time with the controller law u = Nu r - K (x_hat - Nx r) - Ki x_I
    written out, the set-point ramped as the firmware ramps it (scenarios.ramp at
    [setpoints] speed: the sweep's step is the reference scenario of the verdict, no longer
    an unramped step), and simulate.step_metrics; the tilt recovery's 2 % settling by its
    definition (the first sample after which |theta| stays within 2 % of the tilt)."""
    from balbot_cli.design.scenarios import ramp
    from balbot_cli.design.stages import build_loop
    from balbot_cli.sim.simulate import step_metrics

    c = result.columns
    stable = np.flatnonzero(c["stable_implemented"] > 0)
    for i in stable[[0, len(stable) // 2, -1]]:
        dr, filt = _single(lab, c, i)
        loop = build_loop(dr, filt)
        assert loop.latency == lab.robot.latency
        d, rw = dr.design, dr.model.plant.r
        ts = d.Ts
        n = int(round(10.0 / ts)) + 1
        ref = np.array(ramp(STEP_M, lab.robot.setpoints.speed, ts, n)) / rw
        assert ref[0] < ref[-1] == STEP_M / rw  # ramped

        xs, u = _run(loop, d, n, np.zeros(len(loop.labels)), ref)
        t = np.arange(n) * ts
        sm = step_metrics(t, rw * xs[:, 0], STEP_M)
        assert_close(c["overshoot"][i], sm.overshoot, rtol=1e-9, atol=1e-9)
        assert_close(c["rise_time"][i], sm.rise_time, rtol=0, atol=1e-9)
        assert_close(c["settling_time"][i], sm.settling_time, rtol=0, atol=1e-9)
        assert_close(c["peak_voltage_step"][i], np.abs(u).max(), rtol=1e-9, atol=0)
        # released at rest at the tilt: the estimator starts on the first accelerometer
        # reading, the linearized atan2(-f_x, f_z) of the falling robot (no voltage yet)
        xi0 = np.zeros(len(loop.labels))
        th = math.radians(TILT_DEG)
        acc = dr.model.linear.A[2:] @ np.array([0.0, th, 0.0, 0.0])
        th_a = th - (rw * acc[0] + lab.robot.imu.position[2] * acc[1]) / dr.model.plant.g
        xi0[1] = th
        for k, lab_ in enumerate(loop.labels):
            if lab_ == "theta_acc_prev" or lab_.startswith("theta_hat["):
                xi0[k] = th_a
            elif lab_.startswith("gamma_hat["):
                xi0[k] = th_a - th
        xs, u = _run(loop, d, n, xi0, np.zeros(n))
        assert_close(c["peak_voltage_tilt"][i], np.abs(u).max(), rtol=1e-9, atol=0)
        out = np.flatnonzero(np.abs(xs[:, 1]) > 0.02 * th)
        assert out[-1] < n - 1
        assert_close(c["settling_time_tilt"][i], t[out[-1] + 1], rtol=0, atol=1e-9)


def test_baseline_is_the_parameter_file_design(lab, result):
    from balbot_cli.design.stages import build_design

    d = build_design(lab).design
    assert_close(result.baseline["Ki"], d.Ki, rtol=1e-9, atol=0.0)
    assert_close(result.baseline["K_theta"], d.K[1], rtol=1e-9, atol=0.0)


# --------------------------------------------------------------------------- outputs
def test_cli_outputs_and_from_sweep(tmp_path, capsys, lab):
    csv_path, svg, js = tmp_path / "s.csv", tmp_path / "f.svg", tmp_path / "s.json"
    args = ["sweep", "--r", "100:2000:3:log", "--fc", "0.2,0.5"]
    assert main([*args, "-o", str(csv_path), "--plot", str(svg)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("Pareto front of the ready designs: ") and "file" in out
    rows = list(csv.reader(csv_path.open()))
    assert rows[0] == [f"{n} [{u}]" for n, u in COLUMNS]
    assert rows[0][1] == "r [1/V^2]" and "settling_time [s]" in rows[0]
    assert len(rows) == 1 + 6
    text = svg.read_text()
    assert text.startswith("<?xml") and "<svg" in text
    assert main([*args, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    js.write_text(json.dumps(data))
    assert data["kind"] == "balbot-sweep" and len(data["designs"]) == 6
    assert data["grid"]["fc"] == [0.2, 0.5] and "fc" not in data["defaults"]
    assert data["pareto"] == [d["index"] for d in data["designs"] if d["pareto"]]
    # same numbers in CSV and JSON; the row turned into a design gives its K back
    for source in (csv_path, js):
        assert main(["design", "--from-sweep", str(source), "--row", "4", "--json"]) == 0
        d = json.loads(capsys.readouterr().out)
        row = data["designs"][4]
        assert_close(d["K"], [row[k] for k in ("K_gamma", "K_theta", "K_gamma_dot",
                                               "K_theta_dot")], rtol=1e-9, atol=0.0)
        assert d["implemented"]["estimator"]["fc"] == row["fc"]
        assert_close(d["margins_implemented"]["phase_deg"], row["phase_margin_implemented"],
                     rtol=1e-6, atol=0.0)


def test_same_output_twice(tmp_path):
    a, b = tmp_path / "a.svg", tmp_path / "b.svg"
    assert main(["sweep", "--r", "200,800", "--plot", str(a)]) == 0
    assert main(["sweep", "--r", "200,800", "--plot", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()


@pytest.mark.parametrize("args, message", [
    (["--row", "1"], "--row: needs --from-sweep FILE"),
    (["--from-sweep", "S"], "--from-sweep: needs --row N"),
    (["--from-sweep", "nope.csv", "--row", "0"], "--from-sweep: nope.csv: no such file"),
    (["--from-sweep", "S", "--row", "0", "--r", "3"], "--from-sweep: cannot be combined with --r"),
    (["--from-sweep", "S", "--row", "9"], "--row: expected a design index 0..1, got 9"),
])
def test_from_sweep_errors(tmp_path, capsys, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    assert main(["sweep", "--r", "200,800", "-o", "S"]) == 0
    capsys.readouterr()
    assert main(["design", *args]) == 2
    assert capsys.readouterr().err.startswith(f"balbot: error: {message}")


def test_progress_bar_only_after_a_second(capsys):
    from balbot_cli.cli.commands.sweep import _Progress

    bar = _Progress()
    bar(1, 10)
    bar.close()
    assert capsys.readouterr().err == ""
    bar = _Progress()
    bar.t0 -= 2.0
    bar(5, 10)
    bar.close()
    assert capsys.readouterr().err == "\rsweep [###############...............] 5/10\n"
