"""`balbot robust`: tolerance parsing, sampling statistics, rebuilt plants, linear check,
a known-answer case and the CLI."""

from __future__ import annotations

import csv
import io
import json
import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.cli.app import main
from balbot_cli.errors import ParameterError
from balbot_cli.robot.params import default_params_text, parse_params
from balbot_cli.robot.tolerance import Spread, Tolerance, parse_spread, sample, zero_tolerance
from balbot_cli.sim.robust import (
    _linear_ab,
    _zoh,
    combine,
    gain_intervals,
    implemented_loops,
    linear_check,
    plants_from_samples,
    prepare,
    run_chunk,
)
from balbot_cli.sim.simulate import SimOptions


def _with_tolerance(text: str):
    return parse_params((default_params_text() + "\n" + text).encode(), source="t.toml")


# --------------------------------------------------------------------------- parsing
@pytest.mark.parametrize("given, kind, expected", [
    ("±5 %", "mass", Spread(dist="uniform", relative=True, lo=-0.05, hi=0.05)),
    ("+-5 %", "mass", Spread(dist="uniform", relative=True, lo=-0.05, hi=0.05)),
    ("±2 mm", "length", Spread(dist="uniform", relative=False, lo=-0.002, hi=0.002)),
    ({"normal": "3 %"}, "mass", Spread(dist="normal", relative=True, sigma=0.03)),
    ({"normal": "0.5 deg/s"}, "angular_velocity",
     Spread(dist="normal", relative=False, sigma=math.radians(0.5))),
    (["9.9 V", "12.6 V"], "voltage",
     Spread(dist="uniform", relative=False, lo=9.9, hi=12.6, absolute=True)),
    ({"uniform": ["-10 %", "5 %"]}, "voltage",
     Spread(dist="uniform", relative=True, lo=-0.1, hi=0.05)),
    (0, "mass", Spread(dist="uniform", relative=False)),
])
def test_spread_forms(given, kind, expected):
    got = parse_spread(given, kind)
    assert got.dist == expected.dist and got.relative == expected.relative
    assert got.absolute == expected.absolute
    assert_close([got.lo, got.hi, got.sigma], [expected.lo, expected.hi, expected.sigma],
                 rtol=1e-15, atol=1e-18)


@pytest.mark.parametrize("line, key", [
    ('mass = "5 %"', "tolerance.mass"),
    ('imu_pitch = "±2 %"', "tolerance.imu_pitch"),
    ('battery = ["12 V", "10 V"]', "tolerance.battery"),
    ('battery = ["10 V", "5 %"]', "tolerance.battery"),
    ('com_height = "±2 kg"', "tolerance.com_height"),
    ('mass = 3', "tolerance.mass"),
    ('colour = "±1 %"', "tolerance.colour"),
    ('mass = { normal = "-1 %" }', "tolerance.mass"),
])
def test_bad_tolerance_names_the_key(line, key):
    with pytest.raises(ParameterError) as exc:
        _with_tolerance(f"[tolerance]\n{line}\n")
    assert exc.value.key == key
    assert "\n" not in str(exc.value)


def test_tolerance_table_in_the_file_and_defaults(lab):
    pf = _with_tolerance('[tolerance]\nmass = "±1 %"\n[tolerance.part.battery]\n'
                         'mass = { normal = "4 %" }\n')
    tol = pf.robot.tolerance
    assert tol.mass.hi == pytest.approx(0.01, rel=1e-15)
    assert tol.part["battery"].mass.sigma == pytest.approx(0.04, rel=1e-15)
    assert tol.resistance == Tolerance().resistance  # not given: the default
    assert lab.robot.tolerance is None
    # the default battery range is 3.3..4.2 V per cell of a 3.7 V cell
    b = Tolerance().battery
    assert_close([11.1 * (1 + b.lo), 11.1 * (1 + b.hi)], [9.9, 12.6], rtol=1e-12)


def test_unknown_part_override_is_refused():
    pf = _with_tolerance('[tolerance.part.antenna]\nmass = "±1 %"\n')
    with pytest.raises(ParameterError, match=r"tolerance\.part\.antenna: no part"):
        prepare(pf)


# --------------------------------------------------------------------------- sampling
N_STAT = 4000


def test_sampling_statistics_match_the_declared_distributions(lab):
    """Means and variances within 4 standard errors (CLT) of the declared distributions;
    shapes by Kolmogorov-Smirnov (scipy, an independent implementation)."""
    from scipy import stats

    tol = zero_tolerance().model_copy(update=dict(
        mass=parse_spread("±5 %", "mass"),
        com_height=parse_spread({"normal": "2 mm"}, "length"),
        battery=parse_spread(["9.9 V", "12.6 V"], "voltage"),
        imu_pitch=parse_spread("±2 deg", "angle"),
        wheel_radius=parse_spread({"uniform": ["-1 %", "3 %"]}, "length")))
    setup = prepare(lab, tolerance=tol)
    smp = sample(setup.parameters, 11, range(N_STAT))
    n = N_STAT
    chassis = lab.robot.body[0]
    declared = {  # name: (scipy distribution)
        "mass[chassis]": stats.uniform(chassis.mass * 0.95, chassis.mass * 0.10),
        "com_height[chassis]": stats.norm(chassis.com[2], 0.002),
        "battery": stats.uniform(9.9, 2.7),
        "imu_pitch": stats.uniform(-math.radians(2), math.radians(4)),
        "wheel_radius": stats.uniform(0.034 * 0.99, 0.034 * 0.04),
    }
    for name, dist in declared.items():
        v = smp.column(name)
        mu, var = dist.mean(), dist.var()
        mu4 = dist.moment(4) - 4 * mu * dist.moment(3) + 6 * mu ** 2 * dist.moment(2) \
            - 3 * mu ** 4  # central 4th moment
        assert abs(v.mean() - mu) <= 4 * math.sqrt(var / n), name
        assert abs(v.var(ddof=1) - var) <= 4 * math.sqrt((mu4 - var ** 2) / n), name
        assert stats.kstest(v, dist.cdf).pvalue > 1e-3, name
    # spread-free parameters stay at their nominal values
    assert np.all(smp.column("resistance") == setup.parameters[
        smp.names.index("resistance")].nominal)


def test_run_i_does_not_depend_on_n_or_chunking(lab):
    setup = prepare(lab, seed=5)
    whole = sample(setup.parameters, 5, range(0, 40))
    part = sample(setup.parameters, 5, range(17, 23))
    assert np.array_equal(whole.values[17:23], part.values)
    setup = replace(setup, scenarios=(("tilt", SimOptions(t_end=1.0)),))
    a = combine(setup, [run_chunk(setup, 0, 4), run_chunk(setup, 4, 6)])
    b = combine(setup, [run_chunk(setup, 3, 6)])
    assert np.array_equal(a.values[3:], b.values)
    for k in ("max_tilt", "peak_voltage", "settling_time"):
        assert np.array_equal(a.scenarios[0].per_run[k][3:], b.scenarios[0].per_run[k],
                              equal_nan=True)


# --------------------------------------------------------------------------- plants
def _perturbed_file(smp, j, nominal_bm) -> dict:
    """The lab robot's TOML data with run ``j``'s sampled values written in."""
    d = tomllib.loads(default_params_text())
    for part in d["body"]:
        part["mass"] = float(smp.column(f"mass[{part['name']}]")[j])
        part["com"][2] = float(smp.column(f"com_height[{part['name']}]")[j])
    d["wheel"]["mass"] = float(smp.column("mass[wheel]")[j])
    d["wheel"]["radius"] = float(smp.column("wheel_radius")[j])
    d["rotor"]["mass"] = float(smp.column("mass[motor rotor]")[j])
    d["rotor"]["com"][2] = float(smp.column("com_height[motor rotor]")[j])
    d["motor"].pop("datasheet")
    d["motor"]["constants"] = {
        "resistance": float(smp.column("resistance")[j]),
        "torque_constant": float(smp.column("torque_constant")[j]),
        "back_emf_constant": float(smp.column("back_emf_constant")[j]),
        "friction": nominal_bm}
    d["friction"] = {"gearbox": float(smp.column("gearbox_friction")[j]),
                     "wheel": float(smp.column("wheel_friction")[j])}
    return d


def test_rebuilt_plants_equal_the_perturbed_parameter_file(lab, lab_model):
    """Oracle: the sampled values written into the file's data, validated as a parameter
    file and modelled by the ordinary pipeline (build_model)."""
    from balbot_cli.robot.model import build_model
    from balbot_cli.robot.params import ParamsFile, Robot

    setup = prepare(lab, seed=2)
    smp = sample(setup.parameters, 2, range(4))
    plants = plants_from_samples(lab.robot, smp)
    for j, p in enumerate(plants):
        robot = Robot.model_validate(_perturbed_file(smp, j, lab_model.plant.motor.B_m))
        ref = build_model(ParamsFile(robot=robot, source="x", sha256="", text="")).plant
        for f in ("m_b", "l", "I_b", "m_w", "I_w", "r", "w", "m_rot", "I_rot", "z_rot", "N",
                  "B", "B_w", "g"):
            assert_close(getattr(p, f), getattr(ref, f), rtol=1e-12, what=f)
        assert_close([p.motor.R_a, p.motor.k_t, p.motor.k_e],
                     [ref.motor.R_a, ref.motor.k_t, ref.motor.k_e], rtol=1e-12)
        assert p.l != lab_model.plant.l  # the spread did move the CoM


def test_zero_spread_gives_the_nominal_plant_bit_for_bit(lab, lab_model):
    setup = prepare(lab, tolerance=zero_tolerance())
    p = plants_from_samples(lab.robot, sample(setup.parameters, 0, range(2)))
    assert p[0] == lab_model.plant and p[1] == lab_model.plant


# --------------------------------------------------------------------------- linear check
def _oracle_loop(setup, plant, scale):
    """loop.implemented_loop / verdict on one perturbed plant (the scalar path)."""
    from balbot_cli.design.discretize import zoh
    from balbot_cli.design.loop import implemented_loop, verdict
    from balbot_cli.robot.plant import linear_model

    lm = linear_model(plant)
    b = lm.B * scale
    d = zoh(lm.A, b, setup.design.Ts)
    design = replace(setup.design, Phi=d.Phi, Gamma=d.Gamma)
    loop = implemented_loop(design, setup.tilt, setup.velocity_window, A=lm.A, B=b,
                            imu_height=setup.robot.imu.position[2], gravity=plant.g,
                            wheel_radius=plant.r)
    return loop, verdict(loop, setup.tilt, setup.velocity_window)


def test_batched_implemented_loops_equal_the_scalar_loop(lab):
    setup = prepare(lab, seed=9)
    smp = sample(setup.parameters, 9, range(5))
    plants = plants_from_samples(lab.robot, smp)
    scale = smp.column("battery") / lab.robot.battery.voltage
    a, b = _linear_ab(plants, scale)
    phi, gam = _zoh(a, b, setup.design.Ts)
    pl, gl, kl = implemented_loops(setup.design, setup.tilt, setup.velocity_window, A=a, B=b,
                                   Phi=phi, Gamma=gam, imu_height=lab.robot.imu.position[2],
                                   gravity=lab.robot.gravity,
                                   wheel_radius=np.array([p.r for p in plants]))
    lin = linear_check(setup.design, setup.tilt, setup.velocity_window, plants,
                       bus_scale=scale, imu_height=lab.robot.imu.position[2])
    for j, p in enumerate(plants):
        loop, v = _oracle_loop(setup, p, scale[j])
        assert_close(pl[j], loop.Phi, rtol=1e-12, atol=1e-13, what="Phi_L")
        assert_close(gl[j], loop.Gamma, rtol=1e-12, atol=1e-15, what="Gamma_L")
        assert_close(kl[j], loop.K, rtol=1e-12, atol=1e-12, what="K_L")
        assert_close(lin.spectral_radius[j], v.spectral_radius, rtol=1e-9)
        assert bool(lin.stable[j]) == v.stable
        # gain interval on a grid vs loop_margins (Brent-refined): 1e-3 relative
        assert_close([lin.gain_min[j], lin.gain_max[j]],
                     [v.margins.gain_min, v.margins.gain_max], rtol=1e-3)


def test_gain_interval_of_a_scalar_loop_closed_form():
    """x+ = a x + u, u = -k x: stable for |a - k| < 1, i.e. k in (a - 1, a + 1)."""
    a = np.array([1.2, 1.5, 0.5])
    phi = a[:, None, None]
    gam = np.ones((3, 1, 1))
    k = a[:, None, None].copy()  # deadbeat at k = 1 (gain factor 1)
    lo, hi = gain_intervals(phi, gam, k)
    assert_close(lo, np.maximum((a - 1) / a, 0.0), rtol=1e-3, atol=1e-6)
    assert_close(hi, (a + 1) / a, rtol=1e-3)


# --------------------------------------------------------------------------- known answer
def test_battery_range_known_fraction(lab):
    """Only the battery varies, uniformly from 30 % to 100 % of nominal: the bridge's gain
    V/V_nom is a loop-gain factor, so the loop is unstable exactly when it is below the
    nominal implemented loop's lower gain margin g (loop_margins, the oracle):
    P = (g - 0.3) / 0.7, about one half.  The linear check matches within its binomial
    error; the nonlinear runs (ideal sensors, 1 deg) agree run by run away from the edge."""
    from balbot_cli.design.stages import build_design, build_verdict
    from balbot_cli.estimate.stage import build_filter

    dr = build_design(lab)
    g = build_verdict(dr, build_filter(lab, ts=dr.design.Ts)).margins.gain_min
    lo, hi = 0.3, 1.0
    p_unstable = (g - lo) / (hi - lo)
    assert 0.3 < p_unstable < 0.7
    v = lab.robot.battery.voltage
    tol = zero_tolerance().model_copy(update={"battery": parse_spread(
        [f"{lo * v} V", f"{hi * v} V"], "voltage")})
    setup = prepare(lab, tolerance=tol, seed=4)
    n = 600
    smp = sample(setup.parameters, 4, range(n))
    plants = plants_from_samples(lab.robot, smp)
    scale = smp.column("battery") / v
    assert setup.latency == lab.robot.latency  # the verdict's latency, the robot's
    lin = linear_check(setup.design, setup.tilt, setup.velocity_window, plants,
                       bus_scale=scale, imu_height=lab.robot.imu.position[2], margins=False,
                       latency=setup.latency)
    frac = float((~lin.stable).mean())
    assert abs(frac - p_unstable) <= 4 * math.sqrt(p_unstable * (1 - p_unstable) / n)
    assert np.array_equal(~lin.stable, scale < g)  # the same runs, not just the fraction
    # nonlinear closed loop on a subset
    setup = replace(setup, scenarios=(("tilt", SimOptions(theta0=math.radians(1.0),
                                                          ideal_sensors=True)),))
    res = run_chunk(setup, 0, 150)
    unstable = ~res.scenarios["tilt"]["stable"]
    far = np.abs(scale[:150] - g) > 0.05
    assert far.sum() > 100
    assert np.array_equal(unstable[far], (scale[:150] < g)[far])


# --------------------------------------------------------------------------- CLI
def test_cli_robust_json_csv_plot(tmp_path, capsys):
    out, plot = tmp_path / "runs.csv", tmp_path / "robust.svg"
    code = main(["robust", "--runs", "30", "--t-end", "2", "--seed", "3", "--json", "-o",
                 str(out), "--plot", str(plot)])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    d = json.loads(cap.out)
    assert d["runs"] == 30 and d["seed"] == 3 and d["tolerance"] == "defaults"
    s = d["scenarios"][0]
    assert s["name"] == "tilt" and 0.0 <= s["fell"] <= s["unstable"] <= 1.0
    assert set(d["linear"]) == {"unstable", "percentiles"}
    rows = list(csv.DictReader(io.StringIO(out.read_text())))
    assert len(rows) == 30 and [int(r["run"]) for r in rows] == list(range(30))
    assert "battery [V]" in rows[0] and "tilt.max_tilt" in rows[0]
    w = d["worst"]["run"]
    assert d["worst"]["parameters"]["battery"] == pytest.approx(float(rows[w]["battery [V]"]),
                                                                rel=1e-15)
    svg = plot.read_text()
    assert svg.startswith("<?xml") and "<svg" in svg and "Date" not in svg
    # deterministic: the same command writes the same bytes
    out2, plot2 = tmp_path / "runs2.csv", tmp_path / "robust2.svg"
    assert main(["robust", "--runs", "30", "--t-end", "2", "--seed", "3", "--json", "-o",
                 str(out2), "--plot", str(plot2)]) == 0
    assert capsys.readouterr().out == cap.out
    assert out2.read_bytes() == out.read_bytes() and plot2.read_bytes() == plot.read_bytes()
    # --first re-runs one run: the same robot and the same result
    code = main(["robust", "--runs", "1", "--first", str(w), "--t-end", "2", "--seed", "3",
                 "-o", str(tmp_path / "one.csv")])
    assert code == 0
    one = list(csv.DictReader(io.StringIO((tmp_path / "one.csv").read_text())))[0]
    assert one == rows[w]


@pytest.mark.parametrize("args, message", [
    (["--scenario", "walk"], "--scenario: I don't know the scenario 'walk'"),
    (["--runs", "0"], "--runs: expected a whole number of runs"),
    (["--plot", "x.png"], "--plot: expected a file name ending in .svg"),
    (["--theta0", "95"], "--theta0: expected a tilt with |theta0| < 90 deg"),
])
def test_cli_robust_bad_options(tmp_path, capsys, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    code = main(["robust", *args])
    cap = capsys.readouterr()
    assert code == 2
    assert cap.err.startswith(f"balbot: error: {message}") and cap.err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


def test_cli_robust_refuses_to_overwrite_the_parameter_file(tmp_path, capsys):
    params = tmp_path / "robot.toml"
    params.write_text(default_params_text())
    for opt, target in (("-o", params), ("--plot", tmp_path / "robot.svg")):
        if opt == "--plot":
            params = params.rename(tmp_path / "robot.svg")
        code = main(["robust", str(params), "--runs", "2", opt, str(target)])
        err = capsys.readouterr().err
        assert code == 2
        assert err.startswith(f"balbot: error: {opt}: ") and "input PARAMS" in err
        assert params.read_text() == default_params_text()


# --------------------------------------------------------------------------- influence wording
def test_influence_line_says_when_no_run_failed(lab):
    """With no failed run there is nothing to correlate with failure: the text says so and
    names what it ranks by instead, the linear check's largest |z|; the numbers it lists are
    |corrcoef| of each parameter with that radius (numpy, the oracle).  With some runs
    failed the line is the correlation with failure; with all failed it says so."""
    from balbot_cli.render.robust import render_robust
    from balbot_cli.sim.robust import run_robust

    res = run_robust(lab, runs=6, t_end=1.0, seed=1)
    assert not res.failed.any()
    text = render_robust(res)
    assert "no run failed: no parameter to correlate with failure" in text
    assert "most influential (|correlation| with failure)" not in text
    line = next(ln for ln in text.splitlines() if ln.startswith("no run failed"))
    assert "largest |z|" in line
    names = [p.name for p in res.parameters]
    for name, c in res.influence[:3]:
        want = abs(np.corrcoef(res.values[:, names.index(name)], res.linear.spectral_radius)[0, 1])
        assert_close(c, want, rtol=1e-9, what=name)
        assert f"{name} ({want:.2f})" in line
    some = replace(res, failed=np.arange(res.runs) % 2 == 0)
    assert "most influential (|correlation| with failure)" in render_robust(some)
    every = render_robust(replace(res, failed=np.ones(res.runs, dtype=bool)))
    assert "every run failed: no parameter to correlate with failure" in every
