"""`balbot verify` with the loop's latency: the duty computed at t_k lands at t_k + latency in
MuJoCo (and in balbot's simulator), and MuJoCo's robot behaves as the latency predicts.

Oracles:

* the switching instants: every ``mj_step`` is recorded (its start time ``data.time``,
  its length ``model.opt.timestep`` and ``data.ctrl``): ``ctrl`` changes exactly at
  ``k Ts + latency``, to the command of sample ``k`` (the trajectory's), and is 0 before
  the first lands; the steps tile ``[0, t_end]`` with no gap;
* agreement with balbot's simulator at 3.4 ms on the lab robot, within the tolerances of
  the zero-latency agreement test (test_verify.py::test_lab_closed_loops_agree);
* a latency that makes the linear loop as implemented unstable (``build_loop``'s spectral
  radius > 1, while it is < 1 without latency) makes MuJoCo's robot unstable too.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from balbot_cli.cli.app import main
from balbot_cli.errors import OptionError
from balbot_cli.sim import mjcf, verify

ROOT = Path(__file__).resolve().parents[1]
DEG = math.pi / 180


# --------------------------------------------------------------------------- stepping
@pytest.mark.parametrize("latency, whole, cut", [
    (0.0, 0, False), (3.4e-3, 0, True), (4e-3, 0, False), (13.4e-3, 1, True),
    (0.02, 2, False)])
def test_switch_steps_tile_the_sample_and_break_at_the_fraction(latency, whole, cut):
    ts, h = 0.01, 1e-3
    d, steps, at = verify.switch_steps(ts, h, latency)
    assert d == whole
    assert len(steps) == (11 if cut else 10)
    assert math.isclose(sum(steps), ts, rel_tol=1e-14)
    bounds = np.concatenate([[0.0], np.cumsum(steps)])
    delta = latency - whole * ts
    assert abs(bounds[at] - delta) < 1e-15  # the switch: a boundary exactly at delta
    assert all(0 < s <= h * (1 + 1e-12) for s in steps)


def test_switch_steps_refuses_a_timestep_that_does_not_divide_ts():
    with pytest.raises(OptionError, match="--timestep: expected a divisor"):
        verify.switch_steps(0.01, 3e-3, 0.0)
    with pytest.raises(OptionError, match="--latency: expected at most 10 sample periods"):
        verify.switch_steps(0.01, 1e-3, 0.2)


@pytest.fixture(scope="module")
def lab_rig(lab):
    from balbot_cli.design.designfile import resolve_controller
    from balbot_cli.firmware.config import controller_config

    dr, filt = resolve_controller(lab)
    cfg = verify.as_exported(dr, controller_config(dr, filt))
    m = dr.model
    contact = mjcf.calibrated_contact(lab.robot, m.bodies, m.plant)
    return cfg, lab.robot, m.bodies, m.plant, contact


@pytest.mark.parametrize("latency", [0.0, 3.4e-3, 4e-3, 13.4e-3])
def test_the_duty_lands_at_t_k_plus_latency(lab_rig, monkeypatch, latency):
    from balbot_cli.firmware.controller import Controller

    cfg, robot, bodies, plant, contact = lab_rig
    steps, commands = [], []
    real_step, real_ctrl = mujoco.mj_step, Controller.step
    volt_per_duty = 1.0 / cfg.duty_per_volt

    def recording_step(model, data):
        steps.append((float(data.time), float(model.opt.timestep), tuple(data.ctrl)))
        real_step(model, data)

    def recording_ctrl(self, *args, **kwargs):
        o = real_ctrl(self, *args, **kwargs)
        commands.append((o.duty_l * volt_per_duty, o.duty_r * volt_per_duty))
        return o

    monkeypatch.setattr(mujoco, "mj_step", recording_step)
    monkeypatch.setattr(Controller, "step", recording_ctrl)
    tr = verify.mujoco_closed_loop(cfg, robot, bodies, plant, theta0=5 * DEG, t_end=0.3,
                                   contact=contact, latency=latency)
    ts = float(cfg.Ts)
    n = tr.t.size
    assert n == 31 and not tr.fell and len(commands) == n
    cmd = np.array(commands)
    t0 = np.array([s[0] for s in steps])
    h = np.array([s[1] for s in steps])
    ctrl = np.array([s[2] for s in steps])
    # the steps tile [0, n Ts] without gaps or overlaps
    assert abs(t0[0]) < 1e-15 and np.all(np.abs(t0[1:] - (t0[:-1] + h[:-1])) < 1e-12)
    assert math.isclose(t0[-1] + h[-1], n * ts, rel_tol=1e-12)
    # over each step the command of the last sample k with k Ts + latency <= its start
    # (none yet: 0 V)
    k_in_force = np.floor((t0 - latency) / ts + 1e-9).astype(int)
    want = np.where(k_in_force[:, None] >= 0, cmd[np.clip(k_in_force, 0, n - 1)], 0.0)
    assert np.array_equal(ctrl, want)
    # every change of ctrl is at a step boundary k Ts + latency
    changes = np.flatnonzero(np.any(ctrl[1:] != ctrl[:-1], axis=1)) + 1
    assert changes.size > 5
    phase = (t0[changes] - latency) / ts
    assert np.all(np.abs(phase - np.round(phase)) < 1e-9)
    # a step is cut in two exactly when latency is not a whole number of 1 ms steps
    assert np.any(h != 1e-3) == (latency in (3.4e-3, 13.4e-3))
    # the trajectory records the voltages over [t_k + delta, t_{k+1})
    whole = int(math.floor(latency / ts + 1e-9))
    applied = np.vstack([np.zeros((whole, 2)), cmd[:n - whole]])
    assert np.array_equal(np.column_stack([tr.u_l, tr.u_r]), applied)


# --------------------------------------------------------------------------- agreement
@pytest.fixture(scope="module")
def lab_verify_latency(lab):
    return verify.run_verify(lab, opts=verify.VerifyOptions(latency=3.4e-3))


def _scenario(result, name):
    return next(s for s in result.scenarios if s.name == name)


def test_lab_closed_loops_agree_with_3_4_ms_of_latency(lab_verify_latency):
    """The tolerances of test_verify.py::test_lab_closed_loops_agree: tilt theta 1e-3 rad,
    position 1 mm; step theta 3e-3 rad, position 3 mm; turn psi 0.025 rad, theta 1e-3 rad."""
    from balbot_cli.design import scenarios

    r = lab_verify_latency
    assert r.latency == 3.4e-3
    tilt, step, turn = (_scenario(r, n) for n in ("tilt", "step", "turn"))
    for s in (tilt, step, turn):
        assert not s.mujoco.fell and not s.balbot.fell
        assert s.agreement.samples == round(scenarios.T_END / 0.01) + 1
    assert tilt.agreement.theta_max < 1e-3 and tilt.agreement.position_max < 1e-3
    assert step.agreement.theta_max < 3e-3 and step.agreement.position_max < 3e-3
    assert turn.agreement.psi_max < 0.025 and turn.agreement.theta_max < 1e-3
    assert abs(step.mujoco.position[-1] - scenarios.STEP) < 0.01
    assert abs(turn.mujoco.psi[-1] - math.pi / 2) < 0.15


def test_balbot_side_has_the_latency(lab, lab_verify_latency):
    """balbot's trajectory is the simulator's with the latency, not without it."""
    from balbot_cli.design.designfile import resolve_controller
    from balbot_cli.firmware.config import controller_config
    from balbot_cli.sim.simulate import SimOptions, simulate

    dr, filt = resolve_controller(lab)
    cfg = verify.as_exported(dr, controller_config(dr, filt))
    tilt = _scenario(lab_verify_latency, "tilt")
    opts = dict(theta0=lab_verify_latency.options.theta0, t_end=lab_verify_latency.options.t_end,
                ideal_sensors=True)
    with_lat = simulate(cfg, dr.model.plant, lab.robot, SimOptions(**opts, latency=3.4e-3))
    without = simulate(cfg, dr.model.plant, lab.robot, SimOptions(**opts, latency=0.0))
    assert np.array_equal(tilt.balbot.theta, with_lat.x[:, 1])
    assert np.abs(without.x[:, 1] - with_lat.x[:, 1]).max() > 1e-4


# --------------------------------------------------------------------------- instability
#: The Balboa preset as it was before its re-choice for the latency (10 ms, rho 500, the
#: second-order filter at 0.35 Hz): unstable as implemented at 3.4 ms.
UNSTABLE = dict(ts=0.01, r=500.0, order=2, fc=0.35)


@pytest.fixture(scope="module")
def balboa_file():
    from balbot_cli.robot.params import load_params

    return load_params(ROOT / "params" / "balboa_32u4.toml")


def _options():
    from balbot_cli.design.stages import DesignOptions
    from balbot_cli.estimate.stage import FilterOptions

    return (DesignOptions(ts=UNSTABLE["ts"], r=UNSTABLE["r"]),
            FilterOptions(order=UNSTABLE["order"], fc=UNSTABLE["fc"]))


def test_the_unstable_case_is_unstable_as_implemented_only_with_the_latency(balboa_file):
    from balbot_cli.design.designfile import resolve_controller
    from balbot_cli.design.stages import build_loop

    dopts, fopts = _options()
    dr, filt = resolve_controller(balboa_file, dopts, None, fopts)

    def radius(latency):
        lp = build_loop(dr, filt, latency=latency)
        return float(np.max(np.abs(np.linalg.eigvals(lp.Phi - lp.Gamma @ lp.K))))

    assert radius(0.0) < 1.0 < radius(3.4e-3)


def _unstable_run(balboa_file, latency):
    dopts, fopts = _options()
    r = verify.run_verify(balboa_file, dopts, fopts,
                          verify.VerifyOptions(scenarios=("tilt",), t_end=6.0,
                                               latency=latency))
    return _scenario(r, "tilt").mujoco


def _verdict(tr, v_limit):
    from balbot_cli.sim.simulate import run_verdict

    sat = np.maximum(np.abs(tr.u_l), np.abs(tr.u_r)) >= v_limit * (1 - 1e-9)
    return run_verdict(tr.t, tr.theta, sat, fell=tr.fell, settled=False)


def test_a_latency_that_destabilizes_the_loop_destabilizes_mujocos_robot(balboa_file):
    """With 3.4 ms MuJoCo's robot falls or swings in a sustained oscillation (balbot's run
    verdict on MuJoCo's trajectory: "fell" or "limit cycle"; the linear loop's unstable
    mode is at z = -1, a sample-to-sample alternation, whose size over the last 3 s is at
    least 10 times that of the same controller without latency); without latency the
    same controller settles."""
    v_limit = balboa_file.robot.battery.limit
    late = _unstable_run(balboa_file, 3.4e-3)
    prompt = _unstable_run(balboa_file, 0.0)
    assert _verdict(late, v_limit) in ("fell", "limit cycle")
    assert _verdict(prompt, v_limit) == "not settled"  # i.e. no fall, cycle or saturation
    assert not prompt.fell

    def alternation(tr):
        tail = tr.theta[tr.t >= tr.t[-1] - 3.0]
        return float(np.max(np.abs(np.diff(tail, 2))))

    assert late.fell or alternation(late) > 10 * alternation(prompt)


# --------------------------------------------------------------------------- command
def test_verify_latency_option_text_and_json(capsys):
    args = ["verify", "--scenario", "tilt", "--t-end", "0.5", "--latency", "3.4 ms"]
    assert main([*args, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["options"]["latency"] == pytest.approx(3.4e-3, rel=1e-12)
    assert data["options"]["setpoint"] == 0.1
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "latency 3.4 ms: the duty computed at t_k lands at t_k + 3.4 ms in MuJoCo" in out


@pytest.mark.parametrize(("value", "message"), [
    ("-2 ms", "--latency: expected a time >= 0"),
    ("2 m", "--latency: "),
    ("0.5 s", "--latency: expected at most 10 sample periods"),
])
def test_verify_bad_latency_is_one_line(capsys, value, message):
    assert main(["verify", "--t-end", "0.1", "--latency", value]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and err.startswith(f"balbot: error: {message}")
