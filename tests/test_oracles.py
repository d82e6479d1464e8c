"""Numbers of the README and of the simulation against oracles written here.

* the nominal law's static offset under an input disturbance, to the tolerance the
  implemented loop's slowest pole leaves after the run (ideal sensors, no PWM codes);
* README claims with a number that no other test checks: gravitational torque units
  (`kg*cm`), the `wheel.radius` override, the +21 dB / +35 dB upper gain margins at 2 ms,
  the text output of `simulate` and of the Monte Carlo (`simulate --runs`).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.cli.app import main
from balbot_cli.design.stages import DesignOptions, build_design, build_loop, build_verdict
from balbot_cli.estimate.stage import build_filter
from balbot_cli.firmware.config import controller_config
from balbot_cli.robot.model import build_model
from balbot_cli.robot.params import parse_params
from balbot_cli.sim.simulate import SimOptions, simulate

KGF_CM = 9.80665 * 0.01  # kilogram-force centimetre [N m]
OZF_IN = 0.028349523125 * 9.80665 * 0.0254


def _variant(lab, old: str, new: str, name: str = "variant.toml"):
    assert old in lab.text, old
    return parse_params(lab.text.replace(old, new).encode(), source=name)


def _run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


# --------------------------------------------------------------------------- offset
def test_nominal_offset_under_a_disturbance_to_the_transient_bound(lab):
    """(Phi - I - Gamma K) x_ss = -Gamma d; the run's error is the slowest mode's remainder."""
    dr = build_design(lab, DesignOptions(integral=False))
    filt = build_filter(lab, ts=dr.design.Ts)
    d = dr.design
    x_ss = np.linalg.solve(d.Phi - np.eye(4) - d.Gamma @ d.K.reshape(1, 4), -d.Gamma[:, 0] * 2.0)
    expected = dr.model.plant.r * x_ss[0]
    loop = build_loop(dr, filt)
    radius = max(abs(np.linalg.eigvals(loop.Phi - loop.Gamma @ np.atleast_2d(loop.K))))
    assert 0.99 < radius < 1.0
    t_end, t_d = 60.0, 1.0
    s = simulate(controller_config(dr, filt), dr.model.plant, lab.robot,
                 SimOptions(disturbance=2.0, disturbance_at=t_d, t_end=t_end,
                            ideal_sensors=True, quantize_pwm=False)).summary
    samples = round((t_end - t_d) / d.Ts)
    # a modal coefficient of order one (x10 for the modes' sum) times radius^samples (~1e-8)
    assert_close(s.final_position, expected, rtol=10 * radius ** samples, atol=0.0)


# --------------------------------------------------------------------------- README units
def test_kg_cm_torque_is_kilogram_force_times_centimetre(lab):
    """README: torques in gravitational units ("110 oz*in", "5 kg*cm") are ounce-force or
    kilogram-force times length."""
    p = build_model(_variant(lab, 'stall_torque = "110 oz*in"', 'stall_torque = "5 kg*cm"')).plant
    assert_close(p.motor.k_t, 5 * KGF_CM / 30 / 5.0, rtol=1e-12)  # (tau_s / N) / I_s
    same = f"{110 * OZF_IN / KGF_CM!r} kg*cm"
    q = build_model(_variant(lab, '"110 oz*in"', f'"{same}"')).plant
    assert_close(q.motor.k_t, build_model(lab).plant.motor.k_t, rtol=1e-12)


def test_wheel_radius_overrides_the_rolling_radius_only(lab):
    """README: optional `wheel.radius`, the rolling radius, defaults to the cylinder radius."""
    base = build_model(lab).plant
    assert_close(base.r, 0.034, rtol=1e-15)
    var = _variant(lab, 'mirror = true\n\n[rotor]', 'mirror = true\nradius = "40 mm"\n\n[rotor]')
    p = build_model(var).plant
    assert_close(p.r, 0.040, rtol=1e-15)
    assert_close(p.I_w, 0.05 * 0.034 ** 2 / 2, rtol=1e-12)  # the cylinder's inertia stays
    # the rolling radius enters M11 as r^2 and M12 and the input row through r
    m11 = 2 * p.I_w + 2 * 30 ** 2 * p.I_rot + (p.m_b + 2 * p.m_w + 2 * p.m_rot) * 0.04 ** 2
    assert_close(build_model(var).linear.M[0, 0], m11, rtol=1e-12)
    m12 = 2 * 30 * (1 - 30) * p.I_rot + p.mlz * 0.04
    assert_close(build_model(var).linear.M[0, 1], m12, rtol=1e-12)


@pytest.mark.parametrize(("window", "db"), [("3", 21), ('"30 ms"', 35)])
def test_upper_gain_margin_at_2_ms(lab, window, db):
    """README: at 2 ms without latency: +21 dB with 3 samples, +35 dB with the 30 ms
    window (the window's effect alone)."""
    params = _variant(lab, 'velocity_window = "30 ms"', f"velocity_window = {window}")
    dr = build_design(params, DesignOptions(ts=0.002))
    m = build_verdict(dr, build_filter(params, ts=0.002), latency=0.0).margins
    assert round(20 * math.log10(m.gain_max)) == db


# --------------------------------------------------------------------------- simulate text
def _rows(text: str) -> dict[str, str]:
    """The value column of the first result table, keyed by the row label (columns from the
    dashed rule under the header)."""
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("-----"))
    spans, col = [], 0
    for dashes in lines[start].split("  "):
        spans.append((col, col + len(dashes)))
        col += len(dashes) + 2
    out = {}
    for ln in lines[start + 1:]:
        if not ln.strip():
            break
        out[ln[slice(*spans[0])].strip()] = ln[slice(*spans[1])].strip()
    return out


def test_simulate_text_states_the_json_numbers(capsys, lab):
    # without latency the largest tilt is the initial one exactly (tested below)
    code, text, err = _run(capsys, "simulate", "--t-end", "3", "--latency", "0")
    assert (code, err) == (0, "")
    code, js, _ = _run(capsys, "simulate", "--t-end", "3", "--latency", "0", "--json")
    data = json.loads(js)
    assert text.splitlines()[0] == ("initial tilt 5 deg, set-point 0 m, disturbance 0 V from"
                                    " 0 s, t_end 3 s, Ts 0.01 s")
    rows = _rows(text)
    assert rows["verdict"] == data["verdict"]
    assert rows["fell (|theta| > 45 deg or diverged)"] == ("yes" if data["fell"] else "no")
    assert rows["max |theta|"] == "5"  # the initial tilt, exactly
    assert_close(float(rows["final theta"]), math.degrees(data["final_theta"]), rtol=5e-4)
    assert_close(float(rows["final position r*gamma"]), 1e3 * data["final_position"],
                 rtol=5e-4)
    peak, of = rows["peak voltage"].split(" of ")
    assert_close(float(peak), data["peak_voltage"], rtol=5e-4)
    assert of == f"{lab.robot.battery.voltage:g}"
    assert rows["simulated"] == f"3 ({round(3 / 0.01) + 1} samples)"


def test_monte_carlo_text_and_json_against_single_runs(capsys):
    n, t_end = 3, "2"
    code, text, err = _run(capsys, "simulate", "--runs", str(n), "--t-end", t_end)
    assert code == 0
    singles = []
    for seed in range(n):
        code, js, _ = _run(capsys, "simulate", "--seed", str(seed), "--t-end", t_end, "--json")
        assert code == 0
        singles.append(json.loads(js))
    final = np.array([s["final_position"] for s in singles if not s["fell"]])
    rows = _rows(text)
    assert rows["runs (seeds)"] == f"{n} (0..{n - 1})"
    assert rows["fell"] == f"{sum(s['fell'] for s in singles)} of {n}"
    assert_close(float(rows["final position mean (runs up)"]), 1e3 * final.mean(), rtol=5e-4)
    assert_close(float(rows["final position std (runs up)"]), 1e3 * final.std(), rtol=5e-4)
    assert_close(float(rows["worst peak voltage"]), max(s["peak_voltage"] for s in singles),
                 rtol=5e-4)
    assert_close(float(rows["worst max |theta|"]),
                 math.degrees(max(s["max_abs_theta"] for s in singles)), rtol=5e-4)
    code, js, _ = _run(capsys, "simulate", "--runs", str(n), "--t-end", t_end, "--json")
    mc = json.loads(js)
    assert (mc["runs"], mc["seed_first"], mc["seed_last"]) == (n, 0, n - 1)
    # run i of the batch is the single run with seed i, bit for bit
    assert [r["final_position"] for r in mc["per_run"]] == [s["final_position"] for s in singles]
    assert_close(mc["final_position_mean"], final.mean(), rtol=1e-14)
    assert_close(mc["final_position_std"], final.std(), rtol=1e-12)
    assert mc["peak_voltage"] == max(s["peak_voltage"] for s in singles)



# --------------------------------------------------------------------------- design / filter text
def _value(text: str, label: str) -> str:
    line = next(ln for ln in text.splitlines() if ln.startswith(label))
    return line.split("=", 1)[1].strip()


def test_design_text_states_the_independent_gains(capsys):
    """`balbot design` prints the gains of the independent DARE (tests/test_lab_gains.py)
    with the right unit on each, and the poles' |z|, wn, zeta, tau by their definitions."""
    from test_lab_gains import TS, independent_design

    o = independent_design()
    code, text, err = _run(capsys, "design")
    assert code == 0
    assert _value(text, "sample period Ts") == f"{TS:g} s"
    assert _value(text, "integral action") == "yes"
    units = ("V/rad", "V/rad", "V/(rad/s)", "V/(rad/s)")
    for name, k, unit in zip(("gamma", "theta", "gamma_dot", "theta_dot"), o["K"], units,
                             strict=True):
        value, got_unit = _value(text, f"K[{name}]").split(" ", 1)
        assert got_unit == unit, name
        assert_close(float(value), k, rtol=5e-7, what=name)
    value, unit = _value(text, "Ki ").split(" ", 1)
    assert unit == "V/(rad*sample)"
    assert_close(float(value), o["Ki"], rtol=5e-7)
    q = [float(v) for v in _value(text, "Q diag").strip("[]").split(",")]
    assert_close(q, [324 / math.pi ** 2, 129600 / math.pi ** 2, 0, 0], rtol=5e-6)
    assert (_value(text, "qi "), _value(text, "R ")) == ("0.1", "500")
    assert _value(text, "Nx") == "[1, 0, 0, 0]" and _value(text, "Nu") == "0 V/rad"
    # the pole table: z, |z|, and the continuous equivalents s = ln(z)/Ts
    table = text.split("Closed-loop poles", 1)[1].split("\n\n", 1)[0].splitlines()[4:]
    poles = sorted(o["poles"], key=lambda z: (-abs(z), -z.imag))
    assert len(table) == len(poles) == 5
    for line, z in zip(table, poles, strict=True):
        re_, sign, im, mag, wn, zeta, tau = line.split()
        s = np.log(complex(z)) / TS
        assert_close([float(re_), float(im.rstrip("j")) * (1 if sign == "+" else -1)],
                     [z.real, z.imag], rtol=0, atol=5e-7)
        assert_close([float(mag), float(wn), float(zeta), float(tau)],
                     [abs(z), abs(s), -s.real / abs(s), -1 / s.real], rtol=2e-4)


def test_filter_text_states_the_handout_filter(capsys):
    """`balbot filter --order 2 --fc 0.35`: backward Euler of the handout's H_2(s), exactly
    (sympy), its double pole Tc/(Tc + Ts), and the closed-form error table."""
    import sympy as sp

    ts, fc = 0.01, 0.35
    tc = 1 / (2 * math.pi * fc)
    code, text, err = _run(capsys, "filter", "--order", "2", "--fc", "0.35")
    assert code == 0
    s, z = sp.symbols("s z")
    h = (2 * tc * s + 1) / (tc * s + 1) ** 2
    num, den = sp.fraction(sp.cancel(sp.together(h.subs(s, (1 - 1 / z) / ts))))
    pn = np.array([float(c) for c in sp.Poly(num, z).all_coeffs()])
    pd = np.array([float(c) for c in sp.Poly(den, z).all_coeffs()])
    pn = np.concatenate([np.zeros(len(pd) - len(pn)), pn]) / pd[0]
    pd = pd / pd[0]
    lines = text.splitlines()

    def poly(i):
        return [float(v) for v in lines[i].split("=", 1)[1].strip(" []").split(",")]

    assert_close(poly(2), pn, rtol=1e-9, atol=1e-12)
    assert_close(poly(3), pd, rtol=1e-9)
    assert_close(poly(4), np.r_[pd[0] - pn[0], pd[1:] - pn[1:]], rtol=1e-9, atol=1e-12)
    assert_close(float(lines[1].split("Tc = ")[1].split()[0]), tc, rtol=1e-6)
    pole = float(lines[8].split("z = ")[1].split()[0])
    assert_close(pole, tc / (tc + ts), rtol=1e-10)
    assert "(multiplicity 2), stable" in lines[8]
    assert lines[9].endswith("at z = 1: 2")
    assert_close([float(v) for v in lines[10].split("num = [")[1].split("]")[0].split(",")],
                 [1 / (3 * ts), 0, 0, -1 / (3 * ts)], rtol=1e-9)
    rows = {ln.split()[0]: ln.split() for ln in lines if ln.startswith("    ") and
            ln.split()[0] in "123"}
    # order 1: bias Tc, drift Tc t - Tc^2; order 2: bias 0, drift Tc^2; order 3: 0, 0
    assert_close(float(rows["1"][3]), tc, rtol=1e-5)
    assert rows["1"][4] == "unbounded:"
    assert_close([float(rows["1"][5]), float(rows["1"][8])], [tc, tc ** 2], rtol=1e-5)
    assert rows["1"][7] == "-"
    assert (rows["2"][3], rows["3"][3], rows["3"][4]) == ("0", "0", "0")
    assert_close(float(rows["2"][4]), tc ** 2, rtol=1e-5)


# --------------------------------------------------------------------------- mutation survivors
def test_continuous_pair_records_its_order_and_time_constant():
    from balbot_cli.estimate.filters import continuous_pair

    for n in (1, 2, 3):
        pair = continuous_pair(n, 0.25)
        assert (pair.order, pair.Tc) == (n, 0.25)
        assert_close(pair.den, [math.comb(n, k) * 0.25 ** (n - k) for k in range(n + 1)],
                     rtol=1e-15)


def test_frictionless_removes_every_friction_and_the_back_emf(lab_model):
    from balbot_cli.robot.plant import friction_matrix

    p = lab_model.plant.frictionless()
    assert (p.B, p.B_w, p.motor.B_m, p.motor.k_e) == (0.0, 0.0, 0.0, 0.0)
    assert (p.motor.R_a, p.motor.k_t) == (lab_model.plant.motor.R_a, lab_model.plant.motor.k_t)
    assert_close(friction_matrix(p), np.zeros((2, 2)), rtol=0, atol=0)


def test_coriolis_and_dynamics_broadcast_over_batches(lab_model):
    from balbot_cli.robot.plant import coriolis_matrix, gravity_vector, state_derivative

    p = lab_model.plant
    theta = np.array([0.0, 0.1, -0.4])
    c = coriolis_matrix(p, theta, 2.0)
    assert c.shape == (3, 2, 2)
    assert_close(c[:, 0, 1], -p.mlz * p.r * np.sin(theta) * 2.0, rtol=1e-15)
    assert_close(c[:, [0, 1, 1], [0, 0, 1]], np.zeros((3, 3)), rtol=0, atol=0)
    c = coriolis_matrix(p, 0.3, np.array([1.0, -2.0]))
    assert c.shape == (2, 2, 2)
    assert_close(c[:, 0, 1], -p.mlz * p.r * math.sin(0.3) * np.array([1.0, -2.0]), rtol=1e-15)
    assert_close(gravity_vector(p, theta)[:, 1], -p.mlz * p.g * np.sin(theta), rtol=1e-15)
    x = np.array([[0.1, 0.05, 1.0, -0.5], [0.0, -0.2, 3.0, 1.0], [2.0, 0.3, -1.0, 0.0]])
    u = np.array([1.0, -3.0, 6.0])
    batch = state_derivative(p, x, u)
    assert batch.shape == (3, 4)
    for i in range(3):
        assert_close(batch[i], state_derivative(p, x[i], u[i]), rtol=1e-15, atol=0)


def test_filter_json_has_the_transfer_functions():
    from balbot_cli.estimate.filters import design_complementary, velocity_filter
    from balbot_cli.render.filter import filter_to_dict

    f = design_complementary(order=2, Ts=0.01, fc=0.35, method="tustin")
    d = json.loads(json.dumps(filter_to_dict(f, velocity_filter(3, 0.01))))
    assert d["lowpass"] == {"num": list(f.lp_num), "den": list(f.lp_den)}
    assert d["highpass"] == {"num": list(f.hp_num), "den": list(f.hp_den)}


def test_design_margins_text_and_json_state_the_margins(capsys, lab):
    m = build_design(lab).design.margins
    code, text, _ = _run(capsys, "design")
    section = text.split("Margins (state feedback", 1)[1]
    gi = _value(section, "gain interval")
    lin, db = gi.split(" = ")
    lo, hi = (float(v) for v in lin.strip("()").split(","))
    db_lo, db_hi = (float(v) for v in db.removesuffix(" dB").strip("()").split(","))
    assert_close([lo, hi], [m.gain_min, m.gain_max], rtol=0, atol=5e-5)
    assert_close([db_lo, db_hi], [20 * math.log10(m.gain_min), 20 * math.log10(m.gain_max)],
                 rtol=0, atol=5e-3)
    assert_close(float(_value(section, "phase margin").split()[0]), m.phase_deg, rtol=0,
                 atol=5e-3)
    assert_close(float(_value(section, "disk margin alpha")), m.disk_alpha, rtol=0, atol=5e-5)
    assert _value(text, "DARE residual") == "< 1e-10"
    code, js, _ = _run(capsys, "design", "--json")
    d = json.loads(js)["margins"]
    assert_close([d["gain_min"], d["gain_max"], d["phase_deg"], d["phase_crossover_hz"]],
                 [m.gain_min, m.gain_max, m.phase_deg, m.phase_crossover_hz], rtol=1e-15)
    assert_close([d["disk"][k] for k in ("alpha", "gain_min", "gain_max", "phase_deg")],
                 [m.disk_alpha, m.disk_gain_min, m.disk_gain_max, m.disk_phase_deg], rtol=1e-15)


def test_design_json_gains_are_the_independent_ones(capsys):
    from test_lab_gains import independent_design

    o = independent_design()
    code, js, _ = _run(capsys, "design", "--json")
    d = json.loads(js)
    assert_close(d["K"], o["K"], rtol=1e-8)
    assert_close(d["Ki"], o["Ki"], rtol=1e-8)


def test_parse_q_reads_matrix_rows_separated_by_semicolons_or_newlines():
    from balbot_cli.design.lqr import parse_q

    q = np.diag([1.0, 2.0, 3.0, 4.0])
    q[0, 1] = q[1, 0] = 0.5
    rows = [", ".join(f"{v:g}" for v in row) for row in q]
    for sep in ("; ", "\n", ";\n"):
        assert_close(parse_q(sep.join(rows)), q.ravel(), rtol=0, atol=0)
    assert parse_q("1, 2, 3, 4") == (1.0, 2.0, 3.0, 4.0)
