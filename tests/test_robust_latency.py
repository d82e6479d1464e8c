"""`balbot robust` with the loop's latency: the batched implemented loops against the scalar
loop built one plant at a time, the nominal verdict, and the command's --latency.

Oracle of the batched loops: :func:`balbot_cli.design.loop.implemented_loop` with ``latency=`` on
each sampled plant, whose split ZOH comes from :func:`balbot_cli.design.discretize.zoh_delayed`
(numpy's Pade exponential) while robust's comes from its own batched Taylor exponential
(:func:`balbot_cli.sim.robust._zoh`): two implementations of the same matrices.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.cli.app import main
from balbot_cli.robot.tolerance import sample
from balbot_cli.sim.robust import (
    _linear_ab,
    _zoh,
    delayed_gammas,
    implemented_loops,
    linear_check,
    plants_from_samples,
    prepare,
)

LATENCIES = (0.0, 3.4e-3, 13.4e-3)


def _scalar_loop(setup, plant, scale, latency):
    """loop.implemented_loop / verdict on one perturbed plant, with the latency."""
    from balbot_cli.design.discretize import zoh
    from balbot_cli.design.loop import implemented_loop, verdict
    from balbot_cli.robot.plant import linear_model

    lm = linear_model(plant)
    b = lm.B * scale
    d = zoh(lm.A, b, setup.design.Ts)
    design = replace(setup.design, Phi=d.Phi, Gamma=d.Gamma)
    loop = implemented_loop(design, setup.tilt, setup.velocity_window, A=lm.A, B=b,
                            imu_height=setup.robot.imu.position[2], gravity=plant.g,
                            wheel_radius=plant.r, latency=latency)
    return loop, verdict(loop, setup.tilt, setup.velocity_window)


@pytest.fixture(scope="module")
def sampled(lab):
    setup = prepare(lab, seed=13)
    smp = sample(setup.parameters, 13, range(6))
    plants = plants_from_samples(lab.robot, smp)
    scale = smp.column("battery") / lab.robot.battery.voltage
    return setup, plants, scale


@pytest.mark.parametrize("latency", LATENCIES)
def test_batched_loops_with_latency_equal_the_scalar_loop(lab, sampled, latency):
    """Tolerances: the two exponentials agree to ~1e-15 relative; the loop matrices are
    sums of a few such products, so 1e-11 relative (plus an absolute floor at the
    entries' round-off scale) is far below any physical effect and far above round-off."""
    setup, plants, scale = sampled
    a, b = _linear_ab(plants, scale)
    phi, gam = _zoh(a, b, setup.design.Ts)
    pl, gl, kl = implemented_loops(setup.design, setup.tilt, setup.velocity_window, A=a, B=b,
                                   Phi=phi, Gamma=gam, imu_height=lab.robot.imu.position[2],
                                   gravity=lab.robot.gravity,
                                   wheel_radius=np.array([p.r for p in plants]),
                                   latency=latency)
    lin = linear_check(setup.design, setup.tilt, setup.velocity_window, plants,
                       bus_scale=scale, imu_height=lab.robot.imu.position[2],
                       latency=latency)
    whole = int(latency // setup.design.Ts)
    for j, p in enumerate(plants):
        loop, v = _scalar_loop(setup, p, scale[j], latency)
        assert pl[j].shape == loop.Phi.shape == (len(loop.labels),) * 2
        assert len(loop.labels) == pl.shape[1] and pl.shape[1] - whole == \
            len([s for s in loop.labels if not s.startswith("u[k-")])
        assert_close(pl[j], loop.Phi, rtol=1e-11, atol=1e-13, what=f"Phi_L run {j}")
        assert_close(gl[j], loop.Gamma, rtol=1e-11, atol=1e-15, what=f"Gamma_L run {j}")
        assert_close(kl[j], loop.K, rtol=1e-11, atol=1e-12, what=f"K_L run {j}")
        assert_close(lin.spectral_radius[j], v.spectral_radius, rtol=1e-9,
                     what=f"spectral radius run {j}")
        assert bool(lin.stable[j]) == v.stable
        if v.stable:  # the grid's gain interval vs loop_margins (Brent-refined)
            assert_close([lin.gain_min[j], lin.gain_max[j]],
                         [v.margins.gain_min, v.margins.gain_max], rtol=1e-3)


def test_latency_changes_the_loops(lab, sampled):
    """Not a vacuous oracle: 3.4 ms moves the spectral radius and the gain interval by more
    than their tolerances above, and 13.4 ms adds one delay state per plant (Ts = 10 ms)."""
    setup, plants, scale = sampled
    assert setup.design.Ts == pytest.approx(0.01, rel=1e-15)
    args = dict(bus_scale=scale, imu_height=lab.robot.imu.position[2])
    zero = linear_check(setup.design, setup.tilt, setup.velocity_window, plants, **args,
                        latency=0.0)
    some = linear_check(setup.design, setup.tilt, setup.velocity_window, plants, **args,
                        latency=3.4e-3)
    assert np.all(np.abs(some.spectral_radius - zero.spectral_radius) > 1e-6)
    assert np.all(np.abs(some.gain_max / zero.gain_max - 1.0) > 1e-2)
    a, b = _linear_ab(plants, scale)
    phi, gam = _zoh(a, b, setup.design.Ts)
    kw = dict(A=a, B=b, Phi=phi, Gamma=gam, imu_height=lab.robot.imu.position[2],
              gravity=lab.robot.gravity, wheel_radius=np.array([p.r for p in plants]))
    size = implemented_loops(setup.design, setup.tilt, setup.velocity_window, **kw)[0].shape
    later = implemented_loops(setup.design, setup.tilt, setup.velocity_window, **kw,
                              latency=13.4e-3)[0].shape
    assert later == (len(plants), size[1] + 1, size[2] + 1)


@pytest.mark.parametrize("latency, whole", [(3.4e-3, 0), (13.4e-3, 1), (0.02, 2)])
def test_split_zoh_of_each_plant(sampled, latency, whole):
    """Gamma0 + Gamma1 = Gamma (the ZOH integral split at delta); a whole number of
    samples gives Gamma1 = 0 and Gamma0 = Gamma; against discretize.zoh_delayed."""
    from balbot_cli.design.discretize import zoh_delayed

    setup, plants, scale = sampled
    ts = setup.design.Ts
    a, b = _linear_ab(plants, scale)
    _, gam = _zoh(a, b, ts)
    g0, g1, d = delayed_gammas(a, b, ts, latency)
    assert d == whole
    assert_close(g0 + g1, gam, rtol=1e-12, atol=1e-16, what="Gamma0 + Gamma1")
    for j in range(len(plants)):
        ref = zoh_delayed(a[j], b[j], ts, latency)
        assert ref.whole == d
        assert_close(g0[j], ref.Gamma0, rtol=1e-12, atol=1e-16, what="Gamma0")
        assert_close(g1[j], ref.Gamma1, rtol=1e-12, atol=1e-16, what="Gamma1")
    if latency == 0.02:
        assert np.all(g1 == 0.0)


def test_prepare_takes_the_robots_latency_and_the_option(lab):
    from balbot_cli.design.designfile import resolve_controller
    from balbot_cli.design.stages import build_verdict

    setup = prepare(lab)
    assert setup.latency == pytest.approx(lab.robot.latency, rel=1e-15)
    dr, filt = resolve_controller(lab)
    ref = build_verdict(dr, filt)
    assert setup.nominal.level == ref.level
    assert setup.nominal.spectral_radius == pytest.approx(ref.spectral_radius, rel=1e-12)
    given = prepare(lab, latency=3.4e-3)
    assert given.latency == 3.4e-3 and given.nominal.latency == 3.4e-3
    for _, opts in given.scenarios:
        if hasattr(opts, "latency"):
            assert opts.latency == 3.4e-3


def test_prepare_uses_the_catalogue_scenarios(lab):
    from balbot_cli.design import scenarios

    setup = prepare(lab, scenario="all")
    got = dict(setup.scenarios)
    assert got["tilt"].theta0 == scenarios.TILT and got["tilt"].t_end == scenarios.T_END
    assert got["step"].setpoint == scenarios.STEP and got["step"].theta0 == 0.0
    assert got["disturbance"].disturbance == scenarios.DISTURBANCE
    assert got["disturbance"].disturbance_at == scenarios.DISTURBANCE_AT


def test_cli_robust_states_the_latency_and_the_nominal_verdict(capsys, tmp_path):
    from balbot_cli.robot.params import preset_text

    path = tmp_path / "balboa.toml"
    path.write_text(preset_text("balboa-32u4"), encoding="utf-8")
    code = main(["robust", str(path), "--runs", "4", "--t-end", "1", "--latency", "13.4 ms",
                 "--json"])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    d = json.loads(cap.out)
    assert d["latency_s"] == pytest.approx(13.4e-3, rel=1e-12)
    from balbot_cli.design.designfile import resolve_controller
    from balbot_cli.design.stages import build_verdict
    from balbot_cli.robot.params import load_params

    dr, filt = resolve_controller(load_params(path))
    ref = build_verdict(dr, filt, latency=13.4e-3)
    assert d["nominal"]["level"] == ref.level
    assert [f["name"] for f in d["nominal"]["failed"]] == \
        [f.name for f in ref.readiness.failed]
    code = main(["robust", str(path), "--runs", "4", "--t-end", "1", "--latency", "13.4 ms"])
    out = capsys.readouterr().out
    assert code == 0
    lines = out.splitlines()
    assert lines[1].startswith("latency 13.4 ms (")
    assert lines[2] == f"nominal design: {ref.readiness.summary()}"


@pytest.mark.parametrize("value, message", [
    ("-1 ms", "--latency: expected a time >= 0"),
    ("3 kg", "--latency: "),
    ("1 s", "--latency: expected at most 10 sample periods"),
])
def test_cli_robust_bad_latency_is_one_line(capsys, tmp_path, monkeypatch, value, message):
    monkeypatch.chdir(tmp_path)
    code = main(["robust", "--runs", "2", "--latency", value])
    cap = capsys.readouterr()
    assert code == 2 and cap.out == ""
    assert cap.err.startswith(f"balbot: error: {message}") and cap.err.count("\n") == 1
