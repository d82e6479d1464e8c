"""Ready to flash: the three verdicts, their floors, and the gate on every export.

Oracles: the issue's cases (the lab file at --ts 50 ms is fragile and its export refused;
today's Balboa design with 3.4 ms of latency is unstable; the re-chosen Balboa preset is
ready at its stated latency and at 3.4 ms); the loop's eigenvalues with the gain scaled
to each margin floor (not the frequency response that computes the margins); peak |S| by
the closed-loop resolvent (python-control-free, views.loop_response) against the
determinant-lemma product; the lowest battery voltage of a 3S LiPo in closed form; the
settling time of an exponential in closed form; the ground force from the simulator's
velocities by finite differences.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.cli.app import main
from balbot_cli.design.readiness import SETTLE_BAND, _settling, lowest_battery, peak_sensitivity
from balbot_cli.design.stages import DesignOptions, build_design, build_loop, build_verdict
from balbot_cli.estimate.stage import FilterOptions, build_filter
from balbot_cli.robot.paramfile import preset_text
from balbot_cli.robot.params import load_params, parse_params

BALBOA = "params/balboa_32u4.toml"
#: today's (issue 23) Balboa design: Ts 10 ms, R = rho / u_max^2 = 500, order-2 filter at
#: 0.35 Hz
OLD_BALBOA = ["--ts", "10 ms", "--r", "500", "--order", "2", "--fc", "0.35"]


def run(capsys, *args):
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def _verdict_json(capsys, *args):
    code, out, err = run(capsys, "design", *args, "--json")
    assert code == 0, err
    return json.loads(out)


# --------------------------------------------------------------------------- the cases
def test_lab_at_50_ms_is_fragile_and_its_export_is_refused(capsys, tmp_path):
    data = _verdict_json(capsys, "--ts", "50 ms")
    assert data["verdict"]["level"] == "fragile"
    names = {f["name"] for f in data["verdict"]["failed"]}
    assert "peak |S|" in names
    for f in data["verdict"]["failed"]:
        assert set(f) >= {"name", "value", "limit", "unit"}
    # the design's banner and stderr line
    code, out, err = run(capsys, "design", "--ts", "50 ms")
    assert code == 0 and "FRAGILE" in out.splitlines()[1] and "FRAGILE" in err
    # the exports refuse it without --force and write nothing
    header, folder = tmp_path / "g.h", tmp_path / "fw"
    code, out, err = run(capsys, "export-gains", "--format", "c", "--ts", "50 ms", "-o",
                         str(header))
    assert code == 2 and "Traceback" not in err
    assert err.startswith("balbot: error: refusing to export a design")  # not "--force: ..."
    assert len(err.strip().splitlines()) == 1 and not header.exists()
    code, out, err = run(capsys, "export-controller", "--ts", "50 ms", "-o", str(folder))
    assert code == 2 and "--force" in err and not folder.exists()
    # with --force: the files state the verdict and every failed floor
    code, _, _ = run(capsys, "export-gains", "--format", "c", "--ts", "50 ms", "--force",
                     "-o", str(header))
    text = header.read_text()
    assert code == 0 and "FRAGILE" in text and "NOT READY" in text
    for f in data["verdict"]["failed"]:
        assert f["name"] in text
    code, out, _ = run(capsys, "export-gains", "--format", "json", "--ts", "50 ms", "--force")
    exported = json.loads(out)
    assert exported["verdict"]["level"] == "fragile"
    assert [f["name"] for f in exported["verdict"]["failed"]] == [
        f["name"] for f in data["verdict"]["failed"]]
    assert exported["implemented"]["forced"] is True


def test_todays_balboa_design_is_unstable_with_3_4_ms(capsys):
    data = _verdict_json(capsys, BALBOA, *OLD_BALBOA, "--latency", "3.4 ms")
    assert data["verdict"] == {"level": "unstable", "failed": [], "floors": [],
                               "latency_s": 0.0034, "battery_low_V": pytest.approx(6.0),
                               "scenarios": []}
    assert data["implemented"]["stable"] is False
    assert data["implemented"]["latency_s"] == 0.0034
    assert data["implemented"]["spectral_radius"] > 1.0


@pytest.mark.parametrize("latency", [None, "3.4 ms"])
def test_shipped_presets_are_ready(capsys, latency):
    for params in (None, BALBOA):
        args = [] if params is None else [params]
        if latency:
            args += ["--latency", latency]
        data = _verdict_json(capsys, *args)
        assert data["verdict"]["level"] == "ready", (params, data["verdict"]["failed"])
        robot = load_params(params).robot
        want = robot.latency if latency is None else 0.0034
        assert data["implemented"]["latency_s"] == pytest.approx(want, abs=1e-15)


def test_preset_latencies_are_the_sum_of_their_parts():
    """Lab: 1/(2 x 1 kHz) + 3.0 ms + 0.4 ms + 11000 / 16 MHz; Balboa: 1/(2 x 208 Hz) +
    1.53 ms + 0.4 ms + 10800 / 16 MHz (the files' parts, written out)."""
    lab = load_params().robot
    assert lab.latency == pytest.approx(0.5e-3 + 3.0e-3 + 0.4e-3 + 11000 / 16e6, rel=1e-12)
    bal = load_params(BALBOA).robot
    assert bal.latency == pytest.approx(1 / 416 + 1.53e-3 + 0.4e-3 + 10800 / 16e6, rel=1e-12)
    assert sum(v for _, v in bal.latency_parts()) == pytest.approx(bal.latency, rel=1e-12)


def test_given_latency_and_parts_are_exclusive(capsys, tmp_path):
    text = preset_text("lab").replace('bus_transfer = "0.4 ms"',
                                      'bus_transfer = "0.4 ms"\nlatency = "3 ms"')
    path = tmp_path / "both.toml"
    path.write_text(text)
    code, out, err = run(capsys, "design", str(path))
    assert code == 2 and "timing" in err and "latency" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("bad", ["-1 ms", "3 V", "abc", "1 s"])
def test_bad_latency_option(capsys, bad):
    code, out, err = run(capsys, "design", "--latency", bad)
    assert code == 2 and err.startswith("balbot: error: --latency:") and out == ""
    assert "Traceback" not in err


# --------------------------------------------------------------------------- floors by oracles
def _case(params_path=None, **opts):
    p = load_params(params_path)
    dr = build_design(p, DesignOptions(**opts))
    filt = build_filter(p, ts=dr.design.Ts)
    return p, dr, filt


def _radius(loop, gain: float) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(loop.Phi - gain * (loop.Gamma @ loop.K)))))


@pytest.mark.parametrize("path", [None, BALBOA])
def test_margin_floors_hold_by_eigenvalues(path):
    """A ready design stays stable with its loop gain scaled by the floors' factors
    10^(-down/20) and 10^(+up/20), and by the phase floor e^{-j pm} (a complex gain)."""
    p, dr, filt = _case(path)
    v = build_verdict(dr, filt)
    assert v.level == "ready"
    req = p.robot.requirements
    loop = build_loop(dr, filt)
    assert _radius(loop, 10 ** (-req.gain_margin_down / 20)) < 1.0
    assert _radius(loop, 10 ** (req.gain_margin_up / 20)) < 1.0
    for sign in (1, -1):
        rot = complex(math.cos(req.phase_margin), sign * math.sin(req.phase_margin))
        assert float(np.max(np.abs(np.linalg.eigvals(loop.Phi - rot * (loop.Gamma @ loop.K))))
                     ) < 1.0


@pytest.mark.parametrize("path,lat", [(None, 0.0), (BALBOA, 0.0034), (BALBOA, 0.0134)])
def test_peak_sensitivity_against_the_closed_loop_resolvent(path, lat):
    from balbot_cli.analysis.views import loop_response

    _, dr, filt = _case(path)
    loop = build_loop(dr, filt, latency=lat)
    want = loop_response(loop.Phi, loop.Gamma, loop.K, loop.Ts).peak_S
    assert_close(peak_sensitivity(loop.Phi, loop.Gamma, loop.K), want, rtol=1e-8)


def test_lowest_battery_of_the_default_3s_lipo():
    robot = load_params().robot  # no [tolerance] battery: the 3S LiPo default
    assert lowest_battery(robot) == pytest.approx(11.1 * 3.3 / 3.7, rel=1e-12)
    bal = load_params(BALBOA).robot  # uniform ["6.0 V", "8.4 V"]
    assert lowest_battery(bal) == pytest.approx(6.0, rel=1e-12)


def test_settling_of_an_exponential():
    """|e^{-t/tau}| <= 2 %: t = tau ln 50, to within one sample."""
    t = np.arange(0, 10.0, 1e-3)
    tau = 0.7
    got = _settling(t, np.exp(-t / tau), 0.0, SETTLE_BAND)
    assert abs(got - tau * math.log(50.0)) <= 1.5e-3
    assert math.isnan(_settling(t, np.ones_like(t), 0.0, 0.1))
    assert _settling(t, np.zeros_like(t), 0.0, 0.1) == 0.0


@pytest.mark.parametrize("latency", [0.0, 0.0034])
def test_scenarios_against_the_simulator_on_the_linear_plant(lab, latency):
    """The readiness scenarios (linear loop as implemented, exact delayed ZOH) against the
    simulator running the Python controller on the linear plant with ideal sensors (RK4, 20
    steps a sample, the duty switching inside the step): the voltage disturbance (and its
    onset command by command), a raw 0.1 m step from upright rest and the tilt recovery
    (both started as the simulator starts them).  Peak voltage to 1e-4 relative; the ground force
    ratio against finite differences of the simulated momentum to 5 % (the difference
    quotient spans a sample)."""
    from balbot_cli.design.readiness import scenario_figures
    from balbot_cli.firmware.config import controller_config
    from balbot_cli.sim.simulate import SimOptions, simulate

    dr = build_design(lab)
    filt = build_filter(lab, ts=dr.design.Ts)
    loop = build_loop(dr, filt, latency=latency)
    d = dr.design
    ff = float(d.Nu + np.asarray(d.K) @ np.asarray(d.Nx))
    figs = {f.name: f for f in scenario_figures(
        loop, ff, A=dr.model.linear.A, B=dr.model.linear.B, gamma_plant=np.asarray(d.Gamma),
        plant=dr.model.plant, setpoint_speed=math.inf,
        imu_height=lab.robot.imu.position[2])}
    cfg = controller_config(dr, filt)
    p = dr.model.plant
    m_tot = p.m_b + 2 * p.m_w + 2 * p.m_rot
    for name, opts, rtol in (
            ("disturbance", dict(theta0=0.0, disturbance=1.0, disturbance_at=1.0), 1e-4),
            ("step", dict(theta0=0.0, setpoint=0.1), 1e-4),
            # the simulator's accelerometer is atan2 of the specific force: O(theta0^2)
            ("tilt", dict(theta0=math.radians(5.0)), 3e-3)):
        sim = simulate(cfg, p, lab.robot,
                       SimOptions(t_end=10.0, ideal_sensors=True, quantize_pwm=False,
                                  plant_model="linear", substeps=20, latency=latency, **opts))
        volts = np.abs(sim.u_applied + sim.disturbance).max()
        assert_close(volts, figs[name].peak_voltage, rtol=rtol, what=name)
        if name == "disturbance":  # the onset, sample by sample: d reaches the
            # accelerometer one sample after the plant (it sees the voltage before t_k)
            k = round(1.0 / d.Ts)
            assert_close(sim.u_cmd[k - 2:k + 30], _commands(loop, ff, dr, lab)[k - 2:k + 30],
                         rtol=0, atol=1e-5 * np.abs(sim.u_cmd).max(), what="onset")
        if name == "tilt":  # its largest force is at the release, t = 0, where a
            continue        # difference quotient over a sample cannot resolve it
        momentum = m_tot * p.r * sim.x[:, 2] + p.mlz * sim.x[:, 3]
        force = np.abs(np.diff(momentum)) / d.Ts / (m_tot * p.g)
        assert_close(force.max(), figs[name].traction, rtol=0.05, what=name)


def _commands(loop, ff, dr, lab):
    """The disturbance scenario's commands u[k], by readiness.loop_inputs' equations."""
    from balbot_cli.design.readiness import loop_inputs

    a_cl, _, b_d, b_dp, c_u, _, d_u, _ = loop_inputs(loop.Phi, loop.Gamma, loop.K,
                                                     loop.labels, ff, dr.design.Gamma)
    n = round(10.0 / dr.design.Ts) + 1
    k_d = round(1.0 / dr.design.Ts)
    xi, out = np.zeros(a_cl.shape[0]), []
    for k in range(n):
        d, dp = float(k >= k_d), float(k - 1 >= k_d)
        out.append(c_u @ xi + d_u * dp)
        xi = a_cl @ xi + b_d * d + b_dp * dp
    return np.array(out)


def test_old_balboa_is_stable_without_latency_and_the_verdict_is_not_just_stability():
    """Today's Balboa design: stable as implemented at 0 ms, yet fragile (its thin margins
    fail the floors: the issue's 'stable is not safe to flash')."""
    text = preset_text("balboa-32u4")
    text = re.sub(r"(?m)^ts = .*$", 'ts = "10 ms"', text)
    text = re.sub(r"(?m)^rho = .*$", "rho = 500", text)
    text = re.sub(r"(?m)^crossover = .*$", 'crossover = "0.35 Hz"', text)
    text = re.sub(r"(?m)^order = .*$", "order = 2", text)  # the old preset's estimator
    old = parse_params(text.encode(), source="old.toml")
    dr = build_design(old)
    filt = build_filter(old, FilterOptions(), ts=dr.design.Ts)
    v = build_verdict(dr, filt, latency=0.0)
    assert v.stable and v.level == "fragile"
    assert {"upper gain margin", "peak |S|"} <= {f.name for f in v.readiness.failed}


@pytest.mark.parametrize("path", [None, BALBOA])
def test_ramped_step_is_the_firmwares(path):
    """The verdict's ramped 0.1 m step (linear loop, the firmware's ramp timing of
    scenarios.ramp_at) against the simulator running the exported firmware's controller
    (fixed-point set-points, arming, limits; started armed) on the linear plant with ideal
    sensors and the file's latency: peak voltage to 1 % (the firmware's tilt is s(4 - c)/3,
    its set-points integer counts), settling time to 2 samples."""
    from dataclasses import replace

    from balbot_cli.firmware.config import controller_config, firmware_config
    from balbot_cli.sim.simulate import SimOptions, simulate

    p, dr, filt = _case(path)
    v = build_verdict(dr, filt)
    step = next(s for s in v.readiness.scenarios if s.name == "step")
    cfg = controller_config(dr, filt)
    cfg = replace(cfg, firmware=firmware_config(dr, cfg))
    sim = simulate(cfg, dr.model.plant, p.robot,
                   SimOptions(theta0=0.0, setpoint=0.1, t_end=10.0, ideal_sensors=True,
                              quantize_pwm=False, plant_model="linear", substeps=20))
    assert_close(np.abs(sim.u_applied).max(), step.peak_voltage, rtol=1e-2)
    pos = dr.model.plant.r * sim.x[:, 0]
    settle = _settling(sim.t, pos, 0.1, SETTLE_BAND * 0.1)
    assert abs(settle - step.settling_time) <= 2 * dr.design.Ts + 1e-12
