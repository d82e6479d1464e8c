"""`balbot compare` and the new plot options of `design` and `filter`.

Oracles: the LQR gains of each compared R from an independent scipy DARE solve of the
augmented model; step metrics against the same run of `balbot simulate`; exit codes and
one-line errors; SVG outputs deterministic and written only when asked.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close
from scipy.linalg import solve_discrete_are

from balbot_cli.cli.app import main


def run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def compared():
    from balbot_cli.analysis.compare import build_comparison
    from balbot_cli.render.compare import comparison_to_dict
    from balbot_cli.robot.params import load_params

    return comparison_to_dict(build_comparison(load_params(), r_values=[100.0, 5000.0],
                                               t_end=6.0))


def test_gains_of_each_r_solve_the_dare(compared, lab_model):
    from balbot_cli.design.discretize import zoh
    from balbot_cli.design.lqr import augment

    for entry in compared["entries"]:
        d = entry["design"]
        disc = zoh(lab_model.linear.A, lab_model.linear.B, d["Ts"])
        phi_e, gamma_e = augment(np.asarray(disc.Phi), np.asarray(disc.Gamma),
                                 np.array([[1.0, 0, 0, 0]]))
        w = np.asarray(d["weights"]["q"], dtype=float)
        q = np.zeros((5, 5))
        q[0, 0] = d["weights"]["qi"]
        q[1:, 1:] = np.diag(w) if w.size == 4 else w.reshape(4, 4)
        r = np.array([[d["weights"]["r"]]])
        p = solve_discrete_are(phi_e, gamma_e, q, r)
        k = np.linalg.solve(r + gamma_e.T @ p @ gamma_e, gamma_e.T @ p @ phi_e)[0]
        assert_close([d["Ki"], *d["K"]], k, rtol=1e-8, what=entry["label"])
    assert [e["design"]["weights"]["r"] for e in compared["entries"]] == [100.0, 5000.0]


def test_a_heavier_input_weight_gives_a_slower_gentler_step(compared):
    a, b = compared["entries"]
    assert a["step"]["peak_voltage"] > b["step"]["peak_voltage"]
    assert a["step"]["metrics"]["rise_time"] < b["step"]["metrics"]["rise_time"]
    for e in compared["entries"]:
        s = e["sensitivity"]["implemented"]
        assert s["peak_S"] >= 1.0 and s["peak_T"] >= 1.0  # S + T = 1: one of them >= 1/2
        assert e["implemented"]["stable"] is True


def test_compare_step_metrics_are_those_of_simulate(capsys, tmp_path):
    saved = tmp_path / "r500.json"
    assert run(capsys, "design", "--r", "500", "-o", str(saved))[0] == 0
    code, out, _ = run(capsys, "compare", str(saved), "--r", "2000", "--json")
    assert code == 0
    entry = json.loads(out)["entries"][0]
    assert entry["label"] == "r500.json" and entry["source"] == "design file r500.json"
    code, out, _ = run(capsys, "simulate", "--design", str(saved), "--setpoint", "0.1",
                       "--theta0", "0", "--t-end", "10", "--json")
    assert code == 0
    metrics = json.loads(out)["step"]
    for key in ("rise_time", "overshoot", "settling_time", "steady_state_error"):
        assert_close(entry["step"]["metrics"][key], metrics[key], rtol=1e-12, atol=0.0,
                     what=key)


def test_compare_text_is_a_side_by_side_table_and_deterministic(capsys):
    first = run(capsys, "compare", "--r", "100,500")
    assert first[0] == 0
    lines = first[1].splitlines()
    assert lines[1].split() == ["R", "=", "100", "R", "=", "500"]
    for label in ("K[theta]", "phase margin impl. [deg]", "peak |S| impl.",
                  "step: overshoot [%]", "verdict (as implemented)"):
        assert any(line.startswith(label) for line in lines), label
    assert run(capsys, "compare", "--r", "100,500") == first


@pytest.mark.parametrize(("args", "message"), [
    (["--r", "100"], "DESIGN.json/--r: give at least two designs to compare (saved design"
                     " files, R values with --r, or both)"),
    (["--r", "100,abc"], "--r: expected input weights R > 0 separated by commas, got 'abc'"),
    (["--r", "100,-1"], "--r: expected input weights R > 0, got -1"),
])
def test_compare_bad_input_is_one_line_exit_2(capsys, args, message):
    assert run(capsys, "compare", *args) == (2, "", f"balbot: error: {message}\n")


def test_compare_refuses_a_plot_dir_that_is_a_file_before_any_work(capsys, tmp_path):
    f = tmp_path / "x"
    f.write_text("keep")
    code, out, err = run(capsys, "compare", "--r", "100,500", "--plot-dir", str(f))
    assert (code, out) == (2, "")
    assert err == f"balbot: error: --plot-dir: {str(f)!r} exists and is not a folder\n"
    assert f.read_text() == "keep"


def test_compare_plot_dir_writes_the_overlays(capsys, tmp_path):
    code, _, err = run(capsys, "compare", "--r", "100,500", "--plot-dir", str(tmp_path / "p"))
    assert code == 0
    names = sorted(p.name for p in (tmp_path / "p").iterdir())
    assert names == ["compare_bode.svg", "compare_steps.svg"]
    assert all((tmp_path / "p" / n).read_bytes().startswith(b"<?xml") for n in names)


def test_design_plot_dir_writes_deterministic_loop_views(capsys, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert run(capsys, "design", "--plot-dir", str(a))[0] == 0
    assert run(capsys, "design", "--plot-dir", str(b))[0] == 0
    names = sorted(p.name for p in a.iterdir())
    assert names == ["loop_bode.svg", "loop_nyquist.svg", "loop_sensitivity.svg",
                     "root_locus.svg"]
    for n in names:
        assert (a / n).read_bytes() == (b / n).read_bytes(), n


def test_design_json_has_the_sensitivity_peaks(capsys):
    code, out, _ = run(capsys, "design", "--json")
    assert code == 0
    sens = json.loads(out)["sensitivity"]
    for loop in ("ideal", "implemented"):
        assert set(sens[loop]) == {"peak_S", "f_peak_S", "peak_T", "f_peak_T"}
        assert sens[loop]["peak_S"] >= 1.0


def test_filter_plot_and_json(capsys, tmp_path):
    svg = tmp_path / "f.svg"
    code, out, err = run(capsys, "filter", "--plot", str(svg), "--freq", "0.2,1")
    assert code == 0 and svg.read_bytes().startswith(b"<?xml")
    assert "Crossover trade-off" in out and "Naive estimators" in out
    code, out, _ = run(capsys, "filter", "--json", "--freq", "0.2")
    data = json.loads(out)
    # at the crossover the first-order pair splits the unit evenly: |H| = |1 - H|
    assert_close(data["response"]["H_abs"][0], data["response"]["one_minus_H_abs"][0],
                 rtol=1e-2)
    assert data["tradeoff"]["fc_chosen"] == data["fc"]


@pytest.mark.parametrize(("args", "message"), [
    (["--freq", "0.1,x"], "--freq: expected frequencies in Hz separated by commas, got 'x'"),
    (["--freq", "80"], "--freq: expected 0 < f <= 50 Hz (the Nyquist frequency), got 80"),
    (["--plot", "f.png"], "--plot: expected a file name ending in .svg, got 'f.png'"),
])
def test_filter_bad_options(capsys, args, message):
    assert run(capsys, "filter", *args) == (2, "", f"balbot: error: {message}\n")


# --------------------------------------------------------------------------- ready to flash
def test_compare_columns_show_the_verdict_level_and_failed_floors(capsys):
    """Oracle: build_verdict of each design with the same latency (the one verdict); the
    Balboa preset at 13.4 ms of latency with the old 0.35 Hz second-order filter gives one
    unstable and one fragile design, so both non-ready levels are shown."""
    from balbot_cli.design.stages import DesignOptions, build_design, build_verdict
    from balbot_cli.estimate.stage import FilterOptions, build_filter
    from balbot_cli.robot.params import load_params

    path = Path(__file__).resolve().parents[1] / "params" / "balboa_32u4.toml"
    args = ["compare", "--params", str(path), "--r", "100,500", "--order", "2", "--fc",
            "0.35", "--latency", "13.4 ms"]
    code, out, _ = run(capsys, *args, "--json")
    assert code == 0
    data = json.loads(out)
    pf = load_params(path)
    levels = []
    for entry, r in zip(data["entries"], (100.0, 500.0), strict=True):
        dr = build_design(pf, DesignOptions(r=r))
        filt = build_filter(pf, FilterOptions(order=2, fc=0.35), ts=dr.design.Ts)
        ref = build_verdict(dr, filt, latency=13.4e-3)
        failed = [] if ref.readiness is None else [f.name for f in ref.readiness.failed]
        assert entry["verdict"]["level"] == ref.level
        assert [f["name"] for f in entry["verdict"]["failed"]] == failed
        assert entry["latency_s"] == pytest.approx(13.4e-3, rel=1e-12)
        assert entry["implemented"]["latency_s"] == pytest.approx(13.4e-3, rel=1e-12)
        levels.append((ref.level, failed))
    assert {lv for lv, _ in levels} == {"unstable", "fragile"}
    code, out, _ = run(capsys, *args)
    assert code == 0
    rows = {line.split("  ")[0]: line for line in out.splitlines()}
    verdict_row = rows["verdict (as implemented)"].split()
    assert verdict_row[-2:] == [lv for lv, _ in levels]
    floors = rows["failed floors"]
    for _, failed in levels:
        for name in failed:
            assert name in floors
    assert "latency [ms]" in rows and rows["latency [ms]"].split()[-2:] == ["13.4", "13.4"]


def test_compare_step_is_the_catalogue_step_with_the_latency(capsys):
    """The step column equals `balbot simulate --scenario step --latency` (the catalogue's
    0.1 m ramped step, exported firmware, the same latency)."""
    from balbot_cli.design import scenarios

    code, out, _ = run(capsys, "compare", "--r", "500,2000", "--latency", "3.4 ms", "--json")
    assert code == 0
    entry = json.loads(out)["entries"][0]
    assert entry["step"]["setpoint"] == scenarios.STEP
    assert entry["step"]["ramp_speed"] == pytest.approx(0.3, rel=1e-12)
    code, out, _ = run(capsys, "simulate", "--scenario", "step", "--r", "500", "--latency",
                       "3.4 ms", "--json")
    assert code == 0
    metrics = json.loads(out)["step"]
    for key in ("rise_time", "overshoot", "settling_time", "steady_state_error"):
        assert_close(entry["step"]["metrics"][key], metrics[key], rtol=1e-12, atol=0.0,
                     what=key)


def test_compare_bad_latency_is_one_line(capsys):
    code, out, err = run(capsys, "compare", "--r", "100,500", "--latency", "-1 ms")
    assert (code, out) == (2, "")
    assert err.startswith("balbot: error: --latency: ") and err.count("\n") == 1
