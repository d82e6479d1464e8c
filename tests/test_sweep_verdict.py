"""The sweep's ready-to-flash verdict: every row's level, failed floors and floor values
against the single-design path (``pipeline.build_design`` / ``build_filter`` /
``build_verdict``, i.e. :func:`balbot_cli.design.readiness.readiness`) on both presets; the front
(ready designs only, none over the battery limit); the latency (the file's, ``--latency``);
the outputs and the plot's battery line."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.cli.app import main
from balbot_cli.design.readiness import lowest_battery
from balbot_cli.design.stages import DesignOptions, build_design, build_verdict
from balbot_cli.design.sweep import FLOORS, Sweep, parse_grid, run_sweep
from balbot_cli.estimate.stage import FilterOptions, build_filter
from balbot_cli.render.sweep import front_figure, sweep_to_csv, sweep_to_dict
from balbot_cli.robot.params import load_params, parse_params

ROOT = Path(__file__).resolve().parents[1]
BALBOA = ROOT / "params" / "balboa_32u4.toml"
PRESETS = {"lab": None, "balboa": BALBOA}
# ready, fragile and unstable designs on both presets (checked below): small R (large gains,
# high voltages), crossovers up to where the estimator destabilizes the loop, two Ts
GRID = {"r": parse_grid("--r", "30:5000:6:log"), "fc": parse_grid("--fc", "0.1,0.35,1.2"),
        "order": (1, 2), "ts": (0.005, 0.01)}

#: readiness.Floor names -> the sweep's FLOORS names
_FIXED = {"lower gain margin": "gain_margin_down", "upper gain margin": "gain_margin_up",
          "phase margin": "phase_margin", "disk margin": "disk_margin",
          "peak |S|": "peak_sensitivity", "settling time (tilt)": "settling_time_tilt",
          "settling time (step)": "settling_time_step"}
#: explicit tolerances of each floor value (rtol, atol): margins and peak |S| from the
#: bisected / golden-section refinements (1e-6, the sweep's margin tolerance); voltages and
#: ground force from the same linear loop by two simulations (superposition vs a time
#: loop); settling times are sample instants (exact up to round-off)
TOL = {"gain_margin_down": (1e-6, 1e-9), "gain_margin_up": (1e-6, 1e-9),
       "phase_margin": (1e-6, 0.0), "disk_margin": (1e-6, 0.0),
       "peak_sensitivity": (1e-6, 0.0), "voltage_headroom": (1e-9, 1e-12),
       "friction": (1e-9, 1e-12), "settling_time_tilt": (0.0, 1e-9),
       "settling_time_step": (0.0, 1e-9)}


def _floor_key(name: str) -> str:
    if name in _FIXED:
        return _FIXED[name]
    if name.startswith("peak voltage ("):
        return "voltage_headroom"
    if name.startswith("ground force / load ("):
        return "friction"
    raise KeyError(name)


def _row(cols, i) -> dict:
    return {k: (v[i] if isinstance(v[i], str) else float(v[i])) for k, v in cols.items()}


def _sweep_floors(row: dict) -> dict[str, float]:
    """The floor values of a sweep row, in readiness's units (dB, deg, -, V, s)."""
    g_min, g_max = row["gain_min_implemented"], row["gain_max_implemented"]

    def settled(t):
        return math.inf if math.isnan(t) else t

    return {"gain_margin_down": -20 * math.log10(g_min) if g_min > 0 else math.inf,
            "gain_margin_up": 20 * math.log10(g_max) if math.isfinite(g_max) else math.inf,
            "phase_margin": row["phase_margin_implemented"],
            "disk_margin": row["disk_alpha_implemented"],
            "peak_sensitivity": row["peak_sensitivity_implemented"],
            "voltage_headroom": row["peak_voltage"], "friction": row["traction"],
            "settling_time_tilt": settled(row["settling_time_tilt"]),
            "settling_time_step": settled(row["settling_time"])}


def _limits(params) -> dict[str, float]:
    req = params.robot.requirements
    return {"gain_margin_down": req.gain_margin_down, "gain_margin_up": req.gain_margin_up,
            "phase_margin": math.degrees(req.phase_margin), "disk_margin": req.disk_margin,
            "peak_sensitivity": req.peak_sensitivity,
            "voltage_headroom": req.voltage_headroom * lowest_battery(params.robot),
            "friction": req.friction, "settling_time_tilt": req.settling_time,
            "settling_time_step": req.settling_time}


def _single(params, row: dict, latency=None):
    """The row as one design through the single-design path."""
    q = ",".join(repr(row[k]) for k in ("q_gamma", "q_theta", "q_gamma_dot", "q_theta_dot"))
    dr = build_design(params, DesignOptions(q=q, qi=row["qi"], r=row["r"], ts=row["ts"]))
    filt = build_filter(params, FilterOptions(order=int(row["order"]), fc=row["fc"]),
                        ts=row["ts"])
    return build_verdict(dr, filt, latency=latency)


def _borderline(params, row: dict) -> bool:
    """A floor value within 1e-5 (relative) of its limit: the two paths' round-off may
    legitimately fall on either side of it."""
    limits = _limits(params)
    return any(math.isfinite(v) and abs(v - limits[k]) <= 1e-5 * max(abs(limits[k]), 1.0)
               for k, v in _sweep_floors(row).items())


def _check_row(params, row: dict, latency=None) -> None:
    """The oracle comparison of one sweep row."""
    v = _single(params, row, latency)
    where = f"row {row.get('index')}: {row['verdict']}"
    assert row["verdict"] == v.level, (where, v.readiness.summary())
    assert_close(row["spectral_radius_implemented"], v.spectral_radius, rtol=1e-9, atol=0.0,
                 what=where)
    if v.level == "unstable":
        assert row["failed"] == "" and v.readiness.floors == ()
        assert math.isnan(row["peak_voltage"]) and math.isnan(row["traction"])
        return
    got = _sweep_floors(row)
    ref = {_floor_key(f.name): f for f in v.readiness.floors}
    assert set(ref) == set(FLOORS)
    for k in FLOORS:
        rtol, atol = TOL[k]
        assert_close(got[k], ref[k].value, rtol=rtol, atol=atol, what=f"{where}: {k}")
        assert ref[k].limit == _limits(params)[k], k
    failed = sorted(_floor_key(f.name) for f in v.readiness.failed)
    assert sorted(f for f in row["failed"].split(";") if f) == failed, where
    by_name = {s.name: s for s in v.readiness.scenarios}
    for name in ("tilt", "step", "disturbance"):
        assert_close(row[f"peak_voltage_{name}"], by_name[name].peak_voltage, rtol=1e-9,
                     atol=1e-12, what=f"{where}: {name} voltage")
    assert_close(row["settling_time_tilt"], by_name["tilt"].settling_time, rtol=0, atol=1e-9)
    assert_close(row["settling_time"], by_name["step"].settling_time, rtol=0, atol=1e-9)
    assert_close(row["traction"], max(s.traction for s in by_name.values()), rtol=1e-9,
                 atol=1e-12)


@pytest.fixture(scope="module", params=list(PRESETS))
def swept(request):
    params = load_params(PRESETS[request.param])
    return params, run_sweep(params, Sweep(GRID))


# --------------------------------------------------------------------------- the oracle
def test_every_level_and_floor_equals_the_single_design_path(swept):
    """A handful of rows of each level (ready, fragile, unstable) and the file's own design,
    on both presets, with the file's latency: the level, the failed floors and every floor
    value equal build_verdict's (tolerances in TOL)."""
    params, res = swept
    c = res.columns
    assert res.latency == params.robot.latency
    rng = np.random.default_rng(7)
    picked = []
    for level in ("ready", "fragile", "unstable"):
        rows = [i for i in np.flatnonzero(c["verdict"] == level)
                if math.isfinite(c["Ki"][i]) and not _borderline(params, _row(c, i))]
        assert len(rows) >= 2, (params.robot.name, level)  # the grid has every level
        picked += list(rng.choice(rows, size=min(3, len(rows)), replace=False))
    for i in picked:
        _check_row(params, {**_row(c, i), "index": int(i)})
    _check_row(params, dict(res.baseline))
    # the failed floors of the fragile rows are those of the verdict's: every floor appears
    named = {f for s in c["failed"] for f in s.split(";") if f}
    assert named <= set(FLOORS) and len(named) >= 3


def test_the_preset_latency_is_in_the_sweep():
    """The presets carry a [timing] latency; the sweep's loops use it by default (JSON
    latency_s) and an explicit latency of the same value gives the same sweep."""
    for path in PRESETS.values():
        params = load_params(path)
        assert params.robot.latency > 0, "the presets have a [timing] table"
        grid = Sweep({"r": (100.0, 1000.0), "fc": (0.2, 0.8)})
        by_file = run_sweep(params, grid)
        assert sweep_to_dict(by_file)["latency_s"] == params.robot.latency
        assert sweep_to_csv(run_sweep(params, grid, latency=params.robot.latency)) \
            == sweep_to_csv(by_file)
        assert sweep_to_csv(run_sweep(params, grid, latency=0.0)) != sweep_to_csv(by_file)


# --------------------------------------------------------------------------- the front
@pytest.mark.parametrize("path", PRESETS.values(), ids=PRESETS.keys())
def test_the_front_is_ready_and_within_the_battery_limit(path):
    """Every front design is ready and its peak voltage (the largest of the reference
    scenarios) is at most voltage_headroom x the lowest battery voltage of the robot; the
    grid does reach over the battery (small R), and those designs are fragile with the
    voltage floor failed."""
    params = load_params(path)
    res = run_sweep(params, Sweep({"r": parse_grid("--r", "5:5000:16:log"),
                                   "fc": parse_grid("--fc", "0.1:1.2:5:log")}))
    limit = params.robot.requirements.voltage_headroom * lowest_battery(params.robot)
    assert res.battery_limit == limit
    c = res.columns
    front = res.pareto
    assert front.size > 0
    assert set(c["verdict"][front]) == {"ready"}
    assert np.all(c["peak_voltage"][front] <= limit)
    assert np.all(c["peak_voltage_step"][front] <= limit)
    over = np.flatnonzero(c["peak_voltage"] > limit)
    assert over.size > 0, "the grid is meant to reach over the battery"
    for i in over:
        assert c["verdict"][i] == "fragile" and "voltage_headroom" in c["failed"][i].split(";")
    assert set(c["verdict"]) == {"ready", "fragile", "unstable"}


# --------------------------------------------------------------------------- --latency
def test_latency_changes_the_balboa_verdict(capsys):
    """The Balboa at 10 ms with the filter at 0.35 Hz (its old defaults; the parameter file
    says the loop became unstable at about 3 ms of latency): `--latency 3.4 ms` turns rows
    that are stable without latency unstable.  Oracle: build_verdict of the changed rows at
    0 and 3.4 ms."""
    args = ["sweep", str(BALBOA), "--ts", "0.01", "--fc", "0.2,0.35", "--r",
            "100:3000:6:log", "--json"]
    runs = {}
    for option in ("0", "3.4 ms"):
        assert main([*args, "--latency", option]) == 0
        runs[option] = json.loads(capsys.readouterr().out)
    assert runs["0"]["latency_s"] == 0.0
    assert_close(runs["3.4 ms"]["latency_s"], 0.0034, rtol=1e-12, atol=0.0)
    before, after = ([d["verdict"] for d in runs[k]["designs"]] for k in ("0", "3.4 ms"))
    changed = [i for i, (a, b) in enumerate(zip(before, after, strict=True)) if a != b]
    assert any(before[i] != "unstable" and after[i] == "unstable" for i in changed), changed
    params = load_params(BALBOA)
    for i in changed:
        row = {k: (math.nan if v is None else v) for k, v in runs["3.4 ms"]["designs"][i].items()
               if not isinstance(v, list)}
        assert _single(params, row, latency=0.0).level == before[i]
        assert _single(params, row, latency=0.0034).level == after[i]
        row["failed"] = ";".join(runs["3.4 ms"]["designs"][i]["failed"])
        if not _borderline(params, row):
            _check_row(params, row, latency=0.0034)


@pytest.mark.parametrize("args, message", [
    (["--latency", "-1 ms"], "--latency: "),
    (["--latency", "soon"], "--latency: "),
    (["--latency", "0.2"], "--latency: expected at most 10 sample periods (100 ms at"
                           " Ts = 10 ms), got 200 ms"),
    (["--ts", "0.001,0.01", "--latency", "20 ms"],
     "--latency: expected at most 10 sample periods (10 ms at Ts = 1 ms), got 20 ms"),
])
def test_a_bad_latency_exits_2_naming_the_option(tmp_path, capsys, args, message):
    out = tmp_path / "s.csv"
    assert main(["sweep", "--r", "100,500", *args, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"balbot: error: {message}") and err.count("\n") == 1, err
    assert not out.exists()


def test_a_file_latency_too_long_for_a_swept_ts_names_the_file(tmp_path, capsys):
    text = (ROOT / "params" / "lab_robot.toml").read_text()
    head, sep, tail = text.partition("\n[timing]")
    rest = tail.split("\n[", 1)
    text = head + ("\n[" + rest[1] if sep and len(rest) > 1 else "") \
        + '\n[timing]\nlatency = "6 ms"\n'
    p = tmp_path / "slow.toml"
    p.write_text(text)
    assert parse_params(text.encode(), source=str(p)).robot.latency == 0.006
    assert main(["sweep", str(p), "--r", "100,500", "--ts", "0.0005,0.01"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"balbot: error: {p}: timing: the latency 6 ms is more than 10"
                          " sample periods (0.5 ms each)") and err.count("\n") == 1, err


# --------------------------------------------------------------------------- outputs
def test_outputs_carry_the_verdict(tmp_path, capsys):
    csv_path = tmp_path / "s.csv"
    args = ["sweep", "--r", "5:3000:6:log", "--fc", "0.2,1.2"]
    assert main([*args, "-o", str(csv_path)]) == 0
    text = capsys.readouterr().out
    assert main([*args, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    rows = list(csv.DictReader(io.StringIO(csv_path.read_text())))
    assert len(rows) == len(data["designs"]) == 12
    for r, d in zip(rows, data["designs"], strict=True):
        assert r["verdict [-]"] == d["verdict"] in ("ready", "fragile", "unstable")
        assert (r["failed [-]"].split(";") if r["failed [-]"] else []) == d["failed"]
        assert set(d["failed"]) <= set(FLOORS)
        assert (d["verdict"] == "fragile") == bool(d["failed"])
        assert d["pareto"] <= (d["verdict"] == "ready")
    counts = {lv: sum(d["verdict"] == lv for d in data["designs"])
              for lv in ("ready", "fragile", "unstable")}
    assert text.startswith(f"Pareto front of the ready designs: {len(data['pareto'])} of 12"
                           f" designs ({counts['ready']} ready, {counts['fragile']} fragile,"
                           f" {counts['unstable']} unstable as implemented")
    params = load_params()
    limit = params.robot.requirements.voltage_headroom * lowest_battery(params.robot)
    assert_close(data["battery_limit_V"], limit, rtol=1e-15, atol=0.0)
    assert data["latency_s"] == params.robot.latency
    assert f"= {limit:.4g} V" in text
    assert data["baseline"]["verdict"] in ("ready", "fragile", "unstable")


def test_the_plot_draws_the_battery_limit():
    """The figure: a horizontal line at voltage_headroom x the lowest battery voltage with a
    legend entry in volts, the peak-voltage axis in V, and the designs over the line marked
    apart (their count in the legend)."""
    params = load_params()
    res = run_sweep(params, Sweep({"r": parse_grid("--r", "5:3000:8:log"),
                                   "fc": parse_grid("--fc", "0.1,0.4")}))
    fig = front_figure(res)
    ax = fig.axes[0]
    limit = res.battery_limit
    lines = [ln for ln in ax.get_lines() if "battery limit" in ln.get_label()]
    assert len(lines) == 1
    assert_close(lines[0].get_ydata(), [limit, limit], rtol=0, atol=0)
    assert f"{limit:.4g} V" in lines[0].get_label() and "lowest battery" in lines[0].get_label()
    assert ax.get_ylabel().endswith("[V]") and ax.get_xlabel().endswith("[s]")
    c = res.columns
    over = (c["verdict"] == "fragile") & (c["peak_voltage"] > limit) \
        & np.isfinite(c["settling_time"])
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert f"fragile, over the battery limit ({int(over.sum())})" in labels
    assert int(over.sum()) > 0
    assert any(lab.startswith("battery limit") for lab in labels)


def test_a_gyro_only_robot_swept_equals_its_single_designs():
    """The NXTway-GS preset (gyro only, continuous weights): every row of a small grid has
    the level and floor values of the single-design path, whose tilt filter leaks with the
    accelerometer input at zero (the sweep judged it as a two-sensor robot before)."""
    params = load_params(ROOT / "params" / "nxtway_gs.toml")
    assert params.robot.imu.sensors == "gyro"
    res = run_sweep(params, Sweep({"r": (500.0, 2000.0, 8000.0), "fc": (0.04, 0.3)}))
    c = res.columns
    assert {"ready"} <= set(c["verdict"])
    for i in range(len(c["verdict"])):
        row = {**_row(c, i), "index": i}
        if not _borderline(params, row):
            _check_row(params, row)
