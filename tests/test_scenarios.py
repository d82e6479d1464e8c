"""One scenario catalogue: every command's defaults are balbot_cli.design.scenarios'.

The oracle is the catalogue as the issue states it (5 deg tilt recovery at rest; 0.1 m
position step from upright, ramped at [setpoints] speed; 1 V added to the motor voltage
from 1 s; 90 deg turn; 10 s each), written out here, not read from the code under test.
"""

from __future__ import annotations

import json
import math

import pytest

from balbot_cli.cli.app import main
from balbot_cli.design import scenarios

TILT, STEP, DIST, DIST_AT, TURN, T_END = math.radians(5.0), 0.1, 1.0, 1.0, math.radians(90), 10.0


def test_the_catalogue_is_the_issues():
    s = {c.name: c for c in scenarios.REFERENCE}
    assert list(s) == ["tilt", "step", "disturbance", "turn"]
    assert (s["tilt"].theta0, s["tilt"].setpoint) == (TILT, 0.0)
    assert (s["step"].theta0, s["step"].setpoint) == (0.0, STEP)
    assert (s["disturbance"].disturbance, s["disturbance"].disturbance_at) == (DIST, DIST_AT)
    assert s["turn"].yaw_setpoint == TURN
    assert {c.t_end for c in scenarios.REFERENCE} == {T_END}


def test_the_firmware_ramp_timing():
    """x_cmd is looked at in sample 1 (the slot order v, x, yaw rate, heading) and moves
    speed * Ts a sample from there: 0, 3, 6, 9, 10, 10 mm at 0.3 m/s and 10 ms."""
    got = scenarios.ramp(0.01, 0.3, 0.01, 6)
    assert got == pytest.approx([0.0, 0.003, 0.006, 0.009, 0.01, 0.01], abs=1e-15)
    assert scenarios.ramp(-0.01, 0.3, 0.01, 3) == pytest.approx([0.0, -0.003, -0.006])
    assert scenarios.ramp(0.05, math.inf, 0.01, 2) == [0.05, 0.05]


def test_robust_report_verify_compare_sweep_use_it():
    from balbot_cli.analysis import compare
    from balbot_cli.design import sweep
    from balbot_cli.render.report import LAB_SCENARIOS, TURN_SCENARIOS
    from balbot_cli.sim.robust import scenario_options
    from balbot_cli.sim.verify import VerifyOptions

    tilt, step, dist = (scenario_options(n) for n in ("tilt", "step", "disturbance"))
    assert (tilt.theta0, tilt.setpoint, tilt.t_end) == (TILT, 0.0, T_END)
    assert (step.theta0, step.setpoint, step.t_end) == (0.0, STEP, T_END)
    assert (dist.theta0, dist.disturbance, dist.disturbance_at) == (0.0, DIST, DIST_AT)
    rep = {s.key: s for s in LAB_SCENARIOS}
    assert (rep["tilt"].theta0, rep["step"].setpoint, rep["step"].theta0) == (TILT, STEP, 0.0)
    assert (rep["disturbance"].disturbance, rep["disturbance"].disturbance_at) == (DIST,
                                                                                   DIST_AT)
    assert rep["disturbance"].setpoint == 0.0
    assert TURN_SCENARIOS[0].yaw_setpoint == TURN
    v = VerifyOptions()
    assert (v.theta0, v.setpoint, v.turn, v.t_end) == (TILT, STEP, TURN, T_END)
    assert compare.STEP == STEP
    assert (sweep.STEP_M, sweep.TILT_DEG, sweep.HORIZON_S) == (STEP, 5.0, T_END)


def _sim(capsys, *args):
    assert main(["simulate", *args, "--json", "--t-end", "2"]) == 0
    return json.loads(capsys.readouterr().out)


def test_simulate_defaults_are_the_catalogues(capsys):
    assert _sim(capsys)["options"]["theta0"] == pytest.approx(TILT, rel=1e-15)
    stepped = _sim(capsys, "--setpoint", "0.1")["options"]   # the step starts upright
    assert stepped["theta0"] == 0.0 and stepped["setpoint"] == STEP
    d = _sim(capsys, "--scenario", "disturbance")["options"]
    assert (d["theta0"], d["disturbance"], d["disturbance_at"]) == (0.0, DIST, DIST_AT)
    s = _sim(capsys, "--scenario", "step")
    assert s["options"]["setpoint"] == STEP and s["ramps"] is True
