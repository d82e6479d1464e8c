"""The Python API (balbot_cli.api) and its python-control interop (balbot_cli.analysis.interop).

Oracles: the CLI's own output (one code path: the API's numbers and files must be the
CLI's, byte for byte); python-control as a second library (dlqr, c2d, forced_response,
frequency-response margins, Nyquist encirclements); closed forms (tracking and
disturbance-rejection DC gains, the filters' poles and zeros, Tustin's frequency map);
polynomial transfer functions built from M, Fv', G (not from A, B); eigenvalues of the
loop with a scaled gain for the gain interval.
"""

from __future__ import annotations

import inspect
import json
import math
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close, lazy_import

import balbot_cli
import balbot_cli.api as bb
from balbot_cli.analysis import interop
from balbot_cli.cli.app import main
from balbot_cli.design.stages import DesignOptions, DesignResult
from balbot_cli.errors import ExportError, InputError, OptionError, ParameterError
from balbot_cli.estimate.stage import FilterOptions, FilterResult, build_filter
from balbot_cli.robot.model import ModelResult

ct = lazy_import("control", skip=True)  # a test that uses it skips without it

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def robot():
    return bb.load_robot()


@pytest.fixture(scope="module")
def lab_design(robot):
    return bb.design(robot)


@pytest.fixture(scope="module")
def nominal_design(robot):
    return bb.design(robot, integral=False)


@pytest.fixture(scope="module")
def unstable_design(robot):
    # a fast tilt filter lets the accelerometer's view of the plant's acceleration into
    # the loop: unstable as implemented although the LQR itself is fine
    return bb.design(robot, estimator={"fc": 2.0})


def cli(capsys, *args: str) -> str:
    code = main(list(args))
    out, err = capsys.readouterr()
    assert code == 0, err
    return out


# --------------------------------------------------------------------------- package
def _python(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True, cwd=ROOT).stdout.strip()


def test_import_balbot_cli_imports_no_numpy():
    out = _python("import sys, balbot_cli\n"
                  "print(balbot_cli.__version__, sorted(m for m in ('numpy', 'scipy',"
                  " 'matplotlib', 'control', 'pydantic') if m in sys.modules))")
    assert out == f"{balbot_cli.__version__} []"


def test_python_control_is_imported_only_by_to_control():
    out = _python("import sys\nimport balbot_cli.api as bb\n"
                  "d = bb.design(bb.load_robot())\n"
                  "before = 'control' in sys.modules\n"
                  "d.loop.to_control()\n"
                  "print(before, 'control' in sys.modules)")
    assert out == "False True"


def test_top_level_names_are_the_api_and_submodules_stay_modules(lab_design):
    import importlib

    for name in balbot_cli._API:
        assert getattr(balbot_cli, name) is getattr(bb, name)
        assert name in dir(balbot_cli)
    assert balbot_cli.api is bb
    # every API name is either served at the top level or is a floor's package there
    # (only `design`)
    assert [n for n in bb.__all__ if n not in balbot_cli._API] == ["design"]
    assert balbot_cli.design is importlib.import_module("balbot_cli.design")
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        balbot_cli.nope  # noqa: B018


def _public(module) -> list[tuple[str, object]]:
    return [(name, getattr(module, name)) for name in module.__all__]


@pytest.mark.parametrize("module", [bb, interop], ids=["api", "interop"])
def test_every_public_name_has_a_numpydoc_docstring(module):
    for name, obj in _public(module):
        doc = inspect.getdoc(obj) or ""
        assert len(doc.splitlines()) >= 3, f"{module.__name__}.{name} has no docstring"
        if inspect.isfunction(obj):
            for section in ("Parameters\n", "Returns\n", "Raises\n"):
                assert section in doc, f"{name}: no {section.strip()} section"
            assert "math::" in doc or "``" in doc, f"{name}: no equation"
        elif inspect.isclass(obj):
            assert "Attributes\n" in doc, f"{name}: no Attributes section"
            for meth in ("to_control", "frd"):
                if hasattr(obj, meth):
                    assert inspect.getdoc(getattr(obj, meth)), f"{name}.{meth}"


def test_every_public_name_is_used_by_a_test():

    tests = Path(__file__).read_text("utf-8")
    for module in (bb, interop):
        for name in module.__all__:
            assert re.search(rf"\.{name}\b", tests), f"{module.__name__}.{name} is untested"


# --------------------------------------------------------------------------- one code path
def test_results_are_the_clis_result_objects(robot, lab_design):
    d = lab_design
    assert isinstance(d, DesignResult) and isinstance(d, bb.Design)
    assert isinstance(d.model, ModelResult) and isinstance(d.model, bb.Plant)
    assert isinstance(d.filter, FilterResult) and isinstance(d.filter, bb.Filter)
    assert isinstance(d.loop, bb.Loop)
    plant = bb.model(robot)
    assert isinstance(plant, bb.Plant)
    assert_close(plant.A, d.model.linear.A, rtol=0, atol=0)
    assert_close(plant.B, d.model.linear.B, rtol=0, atol=0)
    assert_close(plant.poles, d.model.linear.poles, rtol=0, atol=0)
    assert bb.model(robot).params is robot
    from_path = bb.model(ROOT / "params" / "lab_robot.toml")  # a path works too
    assert_close(from_path.A, plant.A, rtol=0, atol=0)
    with pytest.raises(AttributeError):  # frozen, like the CLI's objects
        d.verdict = None


def test_design_matches_the_cli_design_json(capsys, robot):
    d = bb.design(robot, r=2.0, q=(30, 1e4, 0, 0),
                  estimator={"order": 2, "fc": 0.15, "method": "tustin"})
    data = json.loads(cli(capsys, "design", "--r", "2", "--q", "30,10000,0,0", "--order", "2",
                          "--fc", "0.15", "--method", "tustin", "--json"))
    assert_close(d.design.K, data["K"], rtol=0, atol=0)
    assert d.design.Ki == data["Ki"]
    assert_close(d.design.Nx, data["Nx"], rtol=0, atol=0)
    assert d.verdict.stable == data["implemented"]["stable"]
    assert d.verdict.spectral_radius == data["implemented"]["spectral_radius"]
    mi = data["margins_implemented"]
    assert d.verdict.margins.gain_max == mi["gain_max"]
    assert d.verdict.margins.phase_deg == mi["phase_deg"]
    assert d.verdict.estimator.order == 2 and d.verdict.estimator.fc == 0.15


def test_load_design_reads_what_design_o_saved(capsys, tmp_path, robot):
    saved = tmp_path / "design.json"
    main(["design", "--r", "2", "--no-integral", "-o", str(saved)])
    capsys.readouterr()
    d = bb.load_design(robot, saved)
    ref = bb.design(robot, r=2.0, integral=False)
    assert isinstance(d, bb.Design) and d.design.Ki is None
    assert_close(d.design.K, ref.design.K, rtol=0, atol=0)
    assert d.verdict.spectral_radius == ref.verdict.spectral_radius
    # no integral action: fragile (the tilt recovery needs more than the lowest battery's
    # headroom), so both exports need force; they are the same export
    assert d.verdict.level == ref.verdict.level == "fragile"
    assert bb.export_json(d, force=True) == bb.export_json(ref, force=True)
    other = ROOT / "params" / "balboa_32u4.toml"  # other parameters: refused by the hash
    with pytest.raises(OptionError, match=r"^--design: .* was designed for other parameters"):
        bb.load_design(other, saved)
    with pytest.raises(OptionError, match=r"^--design: .*: no such file"):
        bb.load_design(robot, tmp_path / "missing.json")
    with pytest.raises(OptionError, match=r"^--design: expected a file path"):
        bb.load_design(robot, 3)


def test_q_as_numbers_text_or_array_is_the_same_design(robot):
    q = (30.0, 1.0e4, 0.1, 0.0)
    a = bb.design(robot, q=q, integral=False)
    b = bb.design(robot, q="30,10000,0.1,0", integral=False)
    c = bb.design(robot, q=np.array(q), integral=False)
    assert a.design.weights.q == b.design.weights.q == c.design.weights.q == q
    assert_close(a.design.K, b.design.K, rtol=0, atol=0)
    assert_close(a.design.K, c.design.K, rtol=0, atol=0)


def test_a_full_q_matrix_nested_flat_or_text_is_the_same_design(robot):
    q = np.array([[30.0, 1.0, 0.0, 0.0], [1.0, 1.0e4, 0.0, 0.0], [0.0, 0.0, 0.1, 0.0],
                  [0.0, 0.0, 0.0, 0.0]])
    a = bb.design(robot, q=q.tolist())
    b = bb.design(robot, q=q.ravel())
    c = bb.design(robot, q=",".join(repr(float(v)) for v in q.ravel()))
    assert_close(a.design.weights.Q, q, rtol=0, atol=0)
    assert_close(a.design.K, b.design.K, rtol=0, atol=0)
    assert_close(a.design.K, c.design.K, rtol=0, atol=0)
    k, _, _ = ct.dlqr(a.design.Phi_e, a.design.Gamma_e,
                      np.block([[np.array([[a.design.weights.qi]]), np.zeros((1, 4))],
                                [np.zeros((4, 1)), q]]), np.array([[a.design.weights.r]]))
    assert_close(np.r_[a.design.Ki, a.design.K], k[0], rtol=1e-8, atol=1e-10)
    with pytest.raises(OptionError, match=r"^--q: the 4x4 Q must be symmetric"):
        bb.design(robot, q=np.triu(q))


def test_estimator_as_filter_or_options_is_the_same_loop(robot):
    f = bb.filter_design(robot, order=2, fc=0.4, method="tustin")
    a = bb.design(robot, estimator=f)
    b = bb.design(robot, estimator=FilterOptions(order=2, fc=0.4, method="tustin"))
    assert a.filter.tilt == f.tilt == b.filter.tilt
    assert_close(a.loop.Phi, b.loop.Phi, rtol=0, atol=0)
    assert a.verdict == b.verdict


def test_verdict_with_another_estimator_is_that_designs_verdict(robot, lab_design,
                                                                unstable_design):
    assert bb.verdict(lab_design) is lab_design.verdict
    v = bb.verdict(lab_design, estimator={"fc": 2.0})
    assert v == unstable_design.verdict
    assert not v.stable and v.margins is None and "UNSTABLE" in v.advice()


def test_filter_design_matches_the_cli_filter_json(capsys, robot):
    f = bb.filter_design(robot, order=3, fc=0.5, method="tustin")
    data = json.loads(cli(capsys, "filter", "--order", "3", "--fc", "0.5", "--method",
                          "tustin", "--json"))
    from balbot_cli.render.model import filter_to_json

    # the CLI adds its views (response table, naive estimators, fc trade-off) after the
    # filter's own keys
    expected = filter_to_json(f)
    assert {k: data[k] for k in expected} == expected
    assert set(data) - set(expected) == {"response", "naive", "tradeoff"}


def test_export_c_is_export_controller_byte_for_byte(capsys, tmp_path, robot):
    d = bb.design(robot, r=2.0)
    files = bb.export_c(d, force=True)  # R = 2 drives too hard for the lowest battery
    cli(capsys, "export-controller", "--r", "2", "--force", "-o", str(tmp_path))
    assert list(files) == ["balbot_gains.h", "balbot_controller.h", "balbot_controller.c",
                           "test_vectors.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(files)
    for name, text in files.items():
        assert (tmp_path / name).read_text("utf-8") == text


def test_export_json_is_export_gains_json_byte_for_byte(capsys, robot):
    d = bb.design(robot, r=2.0, integral=False)
    assert bb.export_json(d, force=True) == cli(capsys, "export-gains", "--r", "2",
                                                "--no-integral", "--force", "--format", "json")


def test_simulate_is_the_clis_run_bit_for_bit(robot, lab_design):
    from balbot_cli.sim.simulate import run_simulation

    opts = bb.SimOptions(theta0=math.radians(3.0), setpoint=0.05, t_end=1.5, seed=7)
    run = bb.simulate(lab_design, opts)
    ref = run_simulation(robot, DesignOptions(), opts, firmware=True)  # the CLI's default
    assert_close(run.x, ref.x, rtol=0, atol=0)
    assert_close(run.u_applied, ref.u_applied, rtol=0, atol=0)
    assert run.summary == ref.summary
    as_dict = bb.simulate(lab_design, {"theta0": math.radians(3.0), "setpoint": 0.05,
                                       "t_end": 1.5, "seed": 7})
    assert_close(as_dict.x, run.x, rtol=0, atol=0)
    raw = bb.simulate(lab_design, opts, firmware=False)  # --raw-step
    ref = run_simulation(robot, DesignOptions(), opts)
    assert_close(raw.x, ref.x, rtol=0, atol=0)
    # the design's latency, not the file's, when the design was made with another
    late = bb.simulate(bb.design(robot, latency=0.0), opts)
    assert late.latency == 0.0 and run.latency == robot.robot.latency


# --------------------------------------------------------------------------- plant
def _poly_tf(lm):
    """Numerators of gamma/u and theta/u and the denominator, as polynomials in s, from
    (M s^2 + Fv' s + G) q = b u with b = M B_q (not from A): Cramer's rule."""
    m, f, g = lm.M, lm.Fv_motor, lm.G
    b = m @ lm.B[2:, 0]  # tau' per volt, [1, -1] 2 N k_t / R_a
    p = [[np.array([m[i, j], f[i, j], g[i, j]]) for j in range(2)] for i in range(2)]
    den = np.polysub(np.polymul(p[0][0], p[1][1]), np.polymul(p[0][1], p[1][0]))
    num_gamma = np.polysub(b[0] * p[1][1], b[1] * p[0][1])
    num_theta = np.polysub(b[1] * p[0][0], b[0] * p[1][0])
    return num_gamma, num_theta, den


def test_plant_to_control_poles_and_zeros_agree_with_the_lagrangian_polynomials(robot):
    plant = bb.model(robot)
    P = plant.to_control()
    assert P.isctime() and P.nstates == 4
    assert [P.input_labels, P.output_labels, P.state_labels] == [
        ["u_a"], ["gamma", "theta", "gamma_dot", "theta_dot"],
        ["gamma", "theta", "gamma_dot", "theta_dot"]]
    num_g, num_t, den = _poly_tf(plant.linear)
    assert_close(np.sort_complex(P.poles()), np.sort_complex(np.roots(den)), rtol=1e-9,
                 atol=1e-9)
    # the wheel channel has the balancing robot's right-half-plane zero
    zg = np.sort_complex(P["gamma", "u_a"].zeros())
    assert_close(zg, np.sort_complex(np.roots(num_g)), rtol=1e-9, atol=1e-9)
    assert np.sum(zg.real > 0) == 1
    # the tilt channel: its zero at s = 0 cancels the wheel angle's integrator
    assert_close(np.sort_complex(P["theta", "u_a"].zeros()), np.sort_complex(np.roots(num_t)),
                 rtol=1e-9, atol=1e-9)


def test_plant_to_control_discretized_by_python_control_is_the_designs_zoh(lab_design):
    Pd = ct.c2d(lab_design.model.to_control(), lab_design.design.Ts, method="zoh")
    assert Pd.dt == lab_design.design.Ts
    assert_close(Pd.A, lab_design.design.Phi, rtol=1e-12, atol=1e-14)
    assert_close(Pd.B, lab_design.design.Gamma, rtol=1e-12, atol=1e-16)


# --------------------------------------------------------------------------- design
@pytest.mark.parametrize("which", ["integral", "nominal"])
def test_design_to_control_is_python_controls_dlqr_closed_loop(which, lab_design,
                                                               nominal_design):
    d = lab_design if which == "integral" else nominal_design
    g, w = d.design, d.design.weights
    cl = d.to_control()
    assert cl.dt == g.Ts
    if g.integral:
        phi, gam = g.Phi_e, g.Gamma_e
        q = np.block([[np.array([[w.qi]]), np.zeros((1, 4))], [np.zeros((4, 1)), w.Q]])
        k_balbot = np.r_[g.Ki, g.K]
        assert cl.state_labels == ["x_I", "gamma", "theta", "gamma_dot", "theta_dot"]
    else:
        phi, gam, q = g.Phi, g.Gamma, w.Q
        k_balbot = np.asarray(g.K)
    k, _, e = ct.dlqr(phi, gam, q, np.array([[w.r]]))
    assert_close(k_balbot, k[0], rtol=1e-8, atol=1e-10)
    assert_close(np.sort_complex(cl.poles()), np.sort_complex(e), rtol=1e-9, atol=1e-12)
    assert_close(np.sort_complex(cl.poles()), np.sort_complex(g.poles), rtol=1e-12,
                 atol=1e-14)
    assert cl.input_labels == ["r", "d"]
    assert cl.output_labels == ["gamma", "theta", "gamma_dot", "theta_dot", "u"]


def test_design_to_control_dc_gains_track_and_reject(lab_design, nominal_design):
    # closed forms: y = gamma tracks r exactly (integral action or Nx/Nu); at the
    # equilibrium x = Nx r, u = Nu r; integral action rejects a constant input disturbance
    # (u = -d, gamma unmoved)
    for d in (lab_design, nominal_design):
        dc = ct.dcgain(d.to_control())
        assert_close(dc[0, 0], 1.0, rtol=1e-9, atol=0)
        assert_close(dc[:4, 0], d.design.Nx, rtol=1e-9, atol=1e-9)
        assert_close(dc[4, 0], d.design.Nu, rtol=0, atol=1e-9)
    dc = ct.dcgain(lab_design.to_control())
    assert_close(dc[:4, 1], np.zeros(4), rtol=0, atol=1e-9)
    assert_close(dc[4, 1], -1.0, rtol=1e-9, atol=0)
    assert abs(ct.dcgain(nominal_design.to_control())[0, 1]) > 1e-3  # no rejection


@pytest.mark.parametrize("which", ["integral", "nominal"])
def test_forced_response_agrees_with_simulate_linear(which, lab_design, nominal_design):
    from balbot_cli.sim.simulate import simulate_linear

    d = lab_design if which == "integral" else nominal_design
    opts = bb.SimOptions(theta0=0.05, setpoint=0.1, disturbance=0.5, disturbance_at=1.0,
                         t_end=4.0)
    r_w = d.model.plant.r
    lin = simulate_linear(d.design, opts, wheel_radius=r_w)
    cl = d.to_control()
    u = np.vstack([lin.reference, lin.disturbance])
    x0 = np.r_[[0.0] if d.design.integral else [], 0.0, 0.05, 0.0, 0.0]
    resp = ct.forced_response(cl, T=lin.t, U=u, X0=x0)
    assert_close(resp.outputs[:4].T, lin.x, rtol=1e-9, atol=1e-12)
    assert_close(resp.outputs[4], lin.u, rtol=1e-9, atol=1e-12)
    if d.design.integral:
        assert_close(resp.states[0], lin.x_I, rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------- loop
def _unstable_open_loop_poles(L) -> int:
    return int(np.sum(np.abs(L.poles()) > 1.0 + 1e-9))


def test_loop_to_control_closes_to_the_verdicts_loop(lab_design, unstable_design):
    for d in (lab_design, unstable_design):
        L = d.loop.to_control()
        assert L.dt == d.design.Ts and L.state_labels == list(d.loop.labels)
        assert (L.input_labels, L.output_labels) == (["u_a"], ["K_xi"])
        cl = ct.feedback(L, 1)  # u_a = -K xi: negative unit feedback
        radius = float(np.max(np.abs(cl.poles())))
        assert_close(radius, d.verdict.spectral_radius, rtol=1e-9, atol=0)
        assert (radius < 1.0) == d.verdict.stable


def test_nyquist_criterion_agrees_with_the_verdict(lab_design, unstable_design):
    # Z = N + P: closed-loop poles outside the unit circle = encirclements of -1
    # (python-control counts clockwise ones) + open-loop poles outside
    for d in (lab_design, unstable_design):
        L = d.loop.to_control()
        p = _unstable_open_loop_poles(L)
        assert p == 1  # the inverted pendulum
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # indentation around z = 1 poles
            count = ct.nyquist_response(L).count
        assert (count + p == 0) == d.verdict.stable


def test_python_control_margins_on_the_frd_agree_with_balbots(lab_design):
    m = lab_design.verdict.margins
    frd = lab_design.loop.frd()
    gm, pm, sm, wpc, wgc, wms = ct.stability_margins(frd)
    # python-control's single gain margin is the LOWER end of the stable interval here:
    # gm < 1 although the loop is stable (open-loop unstable plant); see interop's docstring
    assert gm < 1.0 and lab_design.verdict.stable
    assert_close(gm, m.gain_min, rtol=1e-6, atol=0)
    assert_close(pm, m.phase_deg, rtol=1e-6, atol=0)
    assert_close(wgc / (2 * math.pi), m.phase_crossover_hz, rtol=1e-6, atol=0)
    gms = ct.stability_margins(frd, returnall=True)[0]
    assert_close(min(g for g in gms if g > 1.0), m.gain_max, rtol=1e-6, atol=0)
    gm2, pm2, _, _ = ct.margin(frd)
    assert (gm2, pm2) == (gm, pm)
    # the symmetric disk margin alpha = 1/max|(S - T)/2| from python-control's FRD algebra
    s_minus_t = (1 - frd) * ct.feedback(ct.frd(np.ones_like(frd.omega), frd.omega,
                                               dt=frd.dt), frd)
    half = 0.5 * np.abs(s_minus_t.frdata[0, 0])
    assert_close(1.0 / half.max(), m.disk_alpha, rtol=1e-4, atol=0)


def test_the_gain_interval_by_eigenvalues_of_the_scaled_loop(lab_design):
    m = lab_design.verdict.margins
    L = lab_design.loop.to_control()

    def radius(k: float) -> float:
        return float(np.max(np.abs(ct.feedback(k * L, 1).poles())))

    for edge in (m.gain_min, m.gain_max):
        assert radius(edge * (1 - 1e-4)) < 1.0 < radius(edge * (1 + 1e-4)) or \
            radius(edge * (1 + 1e-4)) < 1.0 < radius(edge * (1 - 1e-4))
    assert radius(0.5 * (m.gain_min + 1.0)) < 1.0 < radius(0.5 * m.gain_min)


def test_loop_frd_rejects_frequencies_beyond_nyquist(lab_design):
    w = [1.0, 10.0]
    f = interop.loop_frd(lab_design.loop, w)
    assert_close(f.omega, w, rtol=0, atol=0)
    z = np.exp(1j * np.array(w) * lab_design.design.Ts)
    L = lab_design.loop.to_control()
    assert_close(f.frdata[0, 0], [complex(L(zi)) for zi in z], rtol=1e-10, atol=0)
    with pytest.raises(InputError, match=r"^omega: expected frequencies in \(0, pi/Ts\]"):
        interop.loop_frd(lab_design.loop, [1.0, 1e4])


# --------------------------------------------------------------------------- filter
@pytest.mark.parametrize("order", [1, 2, 3])
def test_filter_to_control_backward_euler_closed_forms(robot, order):
    f = bb.filter_design(robot, order=order, fc=0.5, method="backward-euler")
    tfs = f.to_control()
    assert isinstance(tfs, interop.FilterSystems)
    ts, tc = f.tilt.Ts, 1.0 / (2 * math.pi * 0.5)
    p = tc / (tc + ts)  # s = (1 - 1/z)/Ts maps -1/Tc to z = Tc/(Tc + Ts)
    assert tfs.H.dt == ts == tfs.one_minus_H.dt
    assert_close(ct.dcgain(tfs.H), 1.0, rtol=1e-12, atol=0)
    assert_close(ct.dcgain(tfs.one_minus_H), 0.0, rtol=0, atol=1e-12)
    tol = 10 * np.finfo(float).eps ** (1 / order)  # an n-fold root moves by eps^(1/n)
    assert_close(tfs.H.poles(), np.full(order, p), rtol=0, atol=tol)
    zeros = tfs.one_minus_H.zeros()  # n zeros at z = 1: bias (and drift) rejection
    assert_close(zeros, np.ones(order), rtol=0, atol=tol)
    # H + (1 - H) = 1 on the unit circle
    for w in (0.01, 1.0, 30.0):
        z = np.exp(1j * w * ts)
        assert_close(complex(tfs.H(z) + tfs.one_minus_H(z)), 1.0, rtol=0, atol=1e-10)


def test_filter_to_control_zoh_keeps_one_zero_at_one(robot):
    from balbot_cli.warnings import BalbotWarning

    with pytest.warns(BalbotWarning):  # it loses bias rejection (and says so)
        tfs = bb.filter_design(robot, order=2, fc=0.5, method="zoh").to_control()
    zeros = tfs.one_minus_H.zeros()
    assert np.sum(np.abs(zeros - 1.0) < 1e-6) == 1


@pytest.mark.parametrize("order", [1, 2, 3])
def test_tustin_is_the_continuous_filter_at_the_prewarped_frequency(robot, order):
    fc = 0.5
    tfs = bb.filter_design(robot, order=order, fc=fc, method="tustin").to_control()
    ts, tc = tfs.H.dt, 1.0 / (2 * math.pi * fc)
    s = ct.tf("s")
    h_c = [1 / (tc * s + 1), (2 * tc * s + 1) / (tc * s + 1) ** 2,
           (3 * tc**2 * s**2 + 3 * tc * s + 1) / (tc * s + 1) ** 3][order - 1]
    for w in (0.1, 3.0, 100.0, 300.0):
        wa = 2 / ts * math.tan(w * ts / 2)
        # absolute tolerance: both sides are bounded by 1 (rounding of the coefficients)
        assert_close(complex(tfs.H(np.exp(1j * w * ts))), complex(h_c(1j * wa)), rtol=0,
                     atol=1e-10)
        assert_close(complex(tfs.one_minus_H(np.exp(1j * w * ts))),
                     complex(1 - h_c(1j * wa)), rtol=0, atol=1e-10)


@pytest.mark.parametrize(("order", "method"), [(1, "backward-euler"), (2, "tustin"),
                                               (3, "zoh")])
def test_forced_response_of_the_pair_is_what_the_estimator_computes(robot, order, method):
    from balbot_cli.estimate.filters import Estimator, EstimatorConfig, Measurements

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zoh loses bias rejection: a BalbotWarning
        f = bb.filter_design(robot, order=order, fc=0.7, method=method)
    tfs = f.to_control()
    ts, g = f.tilt.Ts, 9.81
    t = np.arange(400) * ts
    theta_acc = 0.1 * np.sin(2.0 * t) + 0.02 * np.cos(17.0 * t)  # [rad]
    gyro = 0.3 * np.cos(1.3 * t) + 0.01  # [rad/s], with a bias
    theta_gyro = ts * np.cumsum(gyro)  # the gyro integral, zero before k = 0
    expected = (ct.forced_response(tfs.H, T=t, U=theta_acc).outputs
                + ct.forced_response(tfs.one_minus_H, T=t, U=theta_gyro).outputs)
    est = Estimator(EstimatorConfig(Ts=ts, filter=f.tilt, velocity_window=3, gear_ratio=30.0,
                                    counts_per_rev=12.0, wheel_radius=0.034,
                                    wheel_distance=0.1))
    got = [est.step(Measurements.aligned(0, 0, -g * math.sin(a), g * math.cos(a), w)).theta
           for a, w in zip(theta_acc, gyro, strict=True)]
    assert_close(got, expected, rtol=0, atol=1e-10)  # signals ~0.1 rad


def test_velocity_filter_is_the_real_derivative(robot):
    v = bb.filter_design(robot).to_control().velocity
    ts = v.dt
    n = bb.filter_design(robot).velocity.N
    t = np.arange(50) * ts
    y = ct.forced_response(v, T=t, U=0.7 * t).outputs  # a ramp of slope 0.7
    assert_close(y[n:], np.full(t.size - n, 0.7), rtol=1e-12, atol=0)
    assert_close(ct.dcgain(v), 0.0, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- errors
@pytest.mark.parametrize(("call", "exc", "message"), [
    (lambda r: bb.design(r, r=-1.0), OptionError, "--r: expected a finite number > 0, got -1.0"),
    (lambda r: bb.design(r, q=[1, 2, 3]), OptionError, "--q: expected 4 comma-separated"),
    (lambda r: bb.design(r, q=["a", 1, 2, 3]), OptionError, "--q: expected 4"),
    (lambda r: bb.design(r, ts=0.0), OptionError, "--ts: expected a sample time"),
    (lambda r: bb.design(r, qi=1.0, integral=False), OptionError, "--qi: is only accepted"),
    (lambda r: bb.design(r, integral="no"), OptionError, "integral: expected True or False"),
    (lambda r: bb.design(r, estimator={"fcc": 1}), OptionError,
     "estimator: unknown key 'fcc'; accepted: order, fc, tc, method"),
    (lambda r: bb.design(r, estimator=3), OptionError, "estimator: expected None, a Filter"),
    (lambda r: bb.design(r, estimator={"method": "euler"}), OptionError, "--method:"),
    (lambda r: bb.design(r, estimator={"fc": 60.0}), OptionError, "--fc:"),
    (lambda r: bb.design(r, estimator={"fc": 40.0, "method": "forward-euler"}), OptionError,
     "--method: the forward-euler tilt filter is unstable"),
    (lambda r: bb.filter_design(r, order=4), OptionError, "--order:"),
    (lambda r: bb.model(42), OptionError, "robot: expected a robot from load_robot()"),
    (lambda r: bb.load_robot(42), OptionError, "path: expected a file path or None"),
    (lambda r: bb.load_robot("/nonexistent/robot.toml"), ParameterError,
     "/nonexistent/robot.toml: no such file"),
    (lambda r: bb.verdict("design"), OptionError, "design: expected a Design"),
    (lambda r: bb.simulate(r, None), OptionError, "design: expected a Design"),
    (lambda r: bb.export_c(r), OptionError, "design: expected a Design"),
    (lambda r: bb.export_json(None), OptionError, "design: expected a Design"),
    (lambda r: interop.plant_to_control(r), InputError, "model: expected a ModelResult"),
    (lambda r: interop.design_to_control(r), InputError, "design: expected a DesignResult"),
    (lambda r: interop.loop_to_control(r), InputError, "loop: expected a ImplementedLoop"),
    (lambda r: interop.filter_to_control(r), InputError, "filter: expected a FilterResult"),
])
def test_api_errors_are_the_packages_keyed_errors_and_print_nothing(capsys, robot, call, exc,
                                                                    message):
    with pytest.raises(exc) as info:
        call(robot)
    assert str(info.value).startswith(message), str(info.value)
    assert capsys.readouterr() == ("", "")


def test_bad_parameter_file_names_the_key(tmp_path):
    from balbot_cli.robot.params import default_params_text

    bad = tmp_path / "robot.toml"
    bad.write_text(default_params_text().replace('radius = "34 mm"', 'radius = "-34 mm"'))
    with pytest.raises(ParameterError) as info:
        bb.design(bad)
    assert info.value.key == "wheel.shape.radius"
    assert str(info.value).startswith(f"{bad}: wheel.shape.radius: must be greater than 0")


@pytest.mark.parametrize("call", [
    lambda d: bb.simulate(d, {"theta0": 2.0}),
    lambda d: bb.simulate(d, {"t_end": -1.0}),
    lambda d: bb.simulate(d, {"nope": 1}),
    lambda d: bb.simulate(d, "theta0=1"),
], ids=["theta0", "t_end", "unknown", "type"])
def test_simulate_errors(capsys, lab_design, call):
    with pytest.raises(OptionError, match=r"^(--theta0|--t-end|scenario): "):
        call(lab_design)
    assert capsys.readouterr() == ("", "")


def test_exports_refuse_an_unstable_design_unless_forced(capsys, unstable_design):
    for export in (bb.export_c, bb.export_json):
        with pytest.raises(OptionError, match=r"^refusing to export"):  # not "--force: ..."
            export(unstable_design)
        with pytest.raises(OptionError, match=r"^--force: expected True or False"):
            export(unstable_design, force="yes")
    assert "UNSTABLE" in bb.export_c(unstable_design, force=True)["balbot_gains.h"]
    assert json.loads(bb.export_json(unstable_design, force=True))["implemented"] == {
        "stable": False, "spectral_radius": unstable_design.verdict.spectral_radius,
        "forced": True, "latency_s": unstable_design.verdict.latency}
    assert capsys.readouterr() == ("", "")
    assert issubclass(ExportError, ValueError)


def test_filter_warnings_are_warnings_not_prints(capsys, robot):
    from balbot_cli.warnings import BalbotWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        bb.filter_design(robot, order=2, method="zoh")
    assert [w.category for w in caught] == [BalbotWarning, BalbotWarning]
    assert "bias is not rejected" in str(caught[0].message)
    assert caught[0].filename == __file__  # attributed to the caller's line, not balbot's
    assert capsys.readouterr() == ("", "")
    with pytest.warns(BalbotWarning, match="unstable"):  # returned, for analysis
        f = bb.filter_design(robot, order=1, fc=40.0, method="forward-euler")
    assert not f.tilt.stable
    with pytest.raises(OptionError, match="unstable"):
        bb.design(robot, estimator=f)


def test_filter_design_at_another_ts(robot):
    f = bb.filter_design(robot, ts=0.005)
    assert f.tilt.Ts == f.velocity.Ts == 0.005 == f.to_control().H.dt
    ref = build_filter(robot, FilterOptions(), ts=0.005, for_controller=False)
    assert f.tilt == ref.tilt


# --------------------------------------------------------------------------- docs
def _readme_session() -> str:
    readme = (ROOT / "README.md").read_text("utf-8")
    section = readme.split("## Using balbot from Python", 1)[1].split("\n## ", 1)[0]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def test_the_readme_session_runs_as_a_doctest():
    import doctest

    text = _readme_session()
    assert text.count(">>>") >= 15
    test = doctest.DocTestParser().get_doctest(text, {}, "README.md", "README.md", 0)
    out: list[str] = []
    runner = doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE)
    result = runner.run(test, out=out.append)
    assert result.failed == 0, "".join(out)
    assert result.attempted == len(test.examples) >= 15


@pytest.mark.parametrize("script", sorted(p.name for p in (ROOT / "examples").glob("*.py")))
def test_examples_run(script, tmp_path):
    done = subprocess.run([sys.executable, str(ROOT / "examples" / script), str(tmp_path)],
                          capture_output=True, text=True, cwd=tmp_path,
                          env={**os.environ, "MPLBACKEND": "Agg"})
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip(), "an example prints what it found"
    assert done.stderr == ""  # no warnings, no tracebacks
    svg = tmp_path / script.replace(".py", ".svg")
    assert svg.read_text("utf-8").lstrip().startswith("<?xml")


def test_there_is_an_example_per_use_case():
    assert {p.name for p in (ROOT / "examples").glob("*.py")} >= {"design_study.py",
                                                                  "filter_study.py"}


# ------------------------------------------------------------------ sweep and robust
def test_api_sweep_is_the_cli_sweep(capsys):
    import json

    from balbot_cli.cli.app import main

    lab = bb.load_robot()
    res = bb.sweep(lab, {"r": "100,500", "fc": [0.1, 0.2]})
    assert res.size == 4
    assert main(["sweep", "--r", "100,500", "--fc", "0.1,0.2", "--json"]) == 0
    cli = json.loads(capsys.readouterr().out)
    assert [d["index"] for d in cli["designs"]] == list(range(4))
    for key in ("Ki", "max_abs_pole"):
        if key in res.columns:
            got = [float(v) for v in res.columns[key]]
            want = [d[key] for d in cli["designs"]]
            assert got == want, key
    # each row's gains are the single design's (an independent solve through design())
    row = int(np.flatnonzero((res.columns["r"] == 500.0) & (res.columns["fc"] == 0.2))[0])
    single = bb.design(lab, r=500.0, estimator={"fc": 0.2})
    assert_close(res.columns["Ki"][row], single.design.Ki, rtol=1e-9)


def test_api_sweep_refuses_a_bad_grid():
    with pytest.raises(OptionError) as exc:
        bb.sweep(bb.load_robot(), {"r": "10:1:0"})
    assert str(exc.value).startswith("--r: ")
    with pytest.raises(OptionError):
        bb.sweep(bb.load_robot(), {})


def test_api_robust_zero_spread_is_the_nominal_simulation():
    from balbot_cli.robot.tolerance import Tolerance

    lab = bb.load_robot()
    res = bb.robust(lab, 3, tolerance=Tolerance.model_validate(
        {k: 0 for k in Tolerance.model_fields if k != "part"}))
    assert res.runs == 3 and res.scenarios[0].fell == 0.0 and res.scenarios[0].settled == 1.0
    # with no spread every sampled robot is the same (only the sensor noise differs)
    assert np.array_equal(res.values, np.repeat(res.values[:1], 3, axis=0))


def test_api_verify_firmware_refuses_bad_options_before_any_build(tmp_path):
    """Keyed like the CLI's flags, before the toolchain is looked at or anything built (the
    runs themselves are tests/test_fil.py's)."""
    with pytest.raises(OptionError) as exc:
        bb.verify_firmware(bb.load_robot(), scenarios=("walk",), workdir=tmp_path)
    assert str(exc.value).startswith("--scenario: ")
    with pytest.raises(OptionError) as exc:
        bb.verify_firmware(bb.load_robot(), theta0=math.radians(10), workdir=tmp_path)
    assert str(exc.value).startswith("--theta0: ") and "5.7 deg" in str(exc.value)
    assert list(tmp_path.iterdir()) == []


def test_api_identify_fits_the_sample_log_and_returns_the_corrected_file():
    from pathlib import Path

    sample = Path(__file__).resolve().parents[1] / "params" / "samples" / "balboa_wheels_off.csv"
    res = bb.identify(Path(__file__).resolve().parents[1] / "params" / "balboa_32u4.toml",
                      [sample])
    assert res.experiment == "wheels-off" and res.rank == 2
    assert "# identified from balboa_wheels_off.csv" in res.corrected
    with pytest.raises(OptionError) as exc:
        bb.identify(bb.load_robot(), [sample], experiment="balance")
    assert str(exc.value).startswith("--experiment: ")


def test_api_tune_is_one_self_contained_page():
    page = bb.tune(bb.load_robot(), {"r": "200,500", "order": [2], "fc": [0.2], "qi": [0.1],
                                     "q_gamma": [32.8], "q_theta": [13131.0]})
    assert page.startswith("<!DOCTYPE html>") and 'id="tune-info"' in page
    assert not re.search(r"<script[^>]*\bsrc=", page)  # all JavaScript inlined
    data = json.loads(re.search(r'<script type="application/json" id="tune-data">(.*?)</script>',
                                page, re.S).group(1))
    assert data["keys"] == ["r"] and data["size"] == 2  # one value fixes a key
