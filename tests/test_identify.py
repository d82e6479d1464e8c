"""`balbot identify`: known-truth recovery, interval coverage, bad logs, the corrected file.

The logs are simulated by balbot's own model of each experiment
(:func:`balbot_cli.analysis.identify.wheels_off_log`, :func:`pendulum_log`): PWM-quantized
voltages, encoder counts floored from a random phase, the gyroscope with the file's white
noise, a bias and its LSB quantization.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import balbot_cli.api as bb
from balbot_cli.analysis import identify as idf
from balbot_cli.cli.app import main
from balbot_cli.robot.params import load_params, parse_params
from balbot_cli.robot.plant import plant_params

ROOT = Path(__file__).resolve().parents[1]
PRESETS = {"lab": None, "balboa": ROOT / "params" / "balboa_32u4.toml"}
#: the determined parameters must come within this of the truth (relative)
TOL = 0.03


def _file(name):
    pf = load_params(PRESETS[name])
    return pf, plant_params(pf.robot)


def _wheels_truth(pf, p, *, all_off=False):
    """Gearbox friction +30 % (or 0.3 x the back-EMF damping where the file has 0), k_t and
    k_e -25 %; with ``all_off`` also R_a +35 % and the rotor inertia -30 %."""
    emf = p.N ** 2 * p.motor.k_t * p.motor.k_e / p.motor.R_a
    gear = 1.3 * pf.robot.friction.gearbox or 0.3 * emf
    t = replace(p, B=gear + p.N ** 2 * p.motor.B_m,
                motor=replace(p.motor, k_t=0.75 * p.motor.k_t, k_e=0.75 * p.motor.k_e))
    if all_off:
        t = replace(t, I_rot=0.7 * p.I_rot, motor=replace(t.motor, R_a=1.35 * p.motor.R_a))
    return t, gear


def _pendulum_truth(pf, p):
    """Pitch inertia +35 %, gearbox friction -30 % (a 6 % damping ratio where the file has 0)."""
    m22, lever, _ = idf._pendulum_terms(p)
    w0 = math.sqrt(lever * p.g / m22)
    gear = 0.7 * pf.robot.friction.gearbox or 0.06 * m22 * w0
    return replace(p, I_b=1.35 * p.I_b, B=gear + p.N ** 2 * p.motor.B_m), gear


def _inside(e, truth):
    assert e.determined, e
    assert e.low <= truth <= e.high, (e, truth)
    assert abs(e.value - truth) <= TOL * abs(truth), (e, truth)


@pytest.mark.parametrize("name", PRESETS)
def test_wheels_off_recovers_friction_and_motor_constant(name):
    pf, p = _file(name)
    truth, gear = _wheels_truth(pf, p)
    log = idf.wheels_off_log(pf, truth, rng=np.random.default_rng(3))
    r = bb.identify(pf, [("run.csv", log)], "wheels-off")
    _inside(r.estimate("gearbox friction"), gear)
    _inside(r.estimate("torque constant k_t"), truth.motor.k_t)
    assert math.isclose(r.plant.motor.k_e, truth.motor.k_e, rel_tol=TOL)
    # R_a and J: not determined by voltages and counts alone, held, not moved
    for held in ("armature resistance R_a", "rotor + wheel inertia J"):
        e = r.estimate(held)
        assert not e.determined and e.value == e.prior and math.isnan(e.low)
    assert r.rank == 2 and r.candidates == 4
    assert all(v < 0.01 for v in r.nrmse.values())


@pytest.mark.parametrize("name", PRESETS)
def test_wheels_off_combinations_hold_whatever_is_held(name):
    """With R_a and J off too, the time constant and the speed per volt are still found."""
    pf, p = _file(name)
    truth, _ = _wheels_truth(pf, p, all_off=True)
    r = bb.identify(pf, [("run.csv", idf.wheels_off_log(pf, truth,
                                                        rng=np.random.default_rng(4)))])
    assert r.experiment == "wheels-off"  # told from the columns
    _, a, b = idf._side(truth)
    want = {"time constant": 1 / b, "speed per volt": a / b}
    for c in r.combinations:
        # within 1 % (their intervals, from counts quantized at 100 Hz on a motor of a
        # few ms time constant, hold the truth in about 75 % of seeds here: see the report)
        assert abs(c.value - want[c.name]) <= 0.01 * want[c.name], (c, want[c.name])


@pytest.mark.parametrize("name", PRESETS)
def test_pendulum_recovers_pitch_inertia_and_damping(name):
    pf, p = _file(name)
    truth, gear = _pendulum_truth(pf, p)
    log = idf.pendulum_log(pf, truth, duration=6.0, rng=np.random.default_rng(5))
    r = bb.identify(pf, [("swing.csv", log)])
    assert r.experiment == "pendulum"
    _inside(r.estimate("pitch inertia I_b"), truth.I_b)
    _inside(r.estimate("gearbox friction"), gear)
    e = r.estimate("CoM height l")
    assert not e.determined and e.value == e.prior
    freq = next(c for c in r.combinations if c.name == "swing frequency")
    m22, lever, _ = idf._pendulum_terms(truth)
    assert freq.low <= math.sqrt(lever * truth.g / m22) <= freq.high


def test_interval_coverage_over_40_seeds():
    """About 95 % of the 95 % intervals hold the truth (accept 85-100 %)."""
    pf, p = _file("balboa")
    truth, gear = _wheels_truth(pf, p)
    hits = total = 0
    for seed in range(40):
        log = idf.wheels_off_log(pf, truth, duration=3.0, rng=np.random.default_rng(100 + seed))
        r = idf.identify(pf, [("run.csv", log)], "wheels-off")
        for name, value in (("gearbox friction", gear), ("torque constant k_t", truth.motor.k_t)):
            e = r.estimate(name)
            hits += e.low <= value <= e.high
            total += 1
    assert 0.85 <= hits / total <= 1.0, hits / total


# --------------------------------------------------------------------------- the CLI
def _run(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def sample():
    return ROOT / "params" / "samples" / "balboa_wheels_off.csv"


def test_sample_log_corrected_file_round_trips(capsys, tmp_path, sample):
    out_file = tmp_path / "corrected.toml"
    code, out, err = _run(capsys, "identify", PRESETS["balboa"], sample, "-o", out_file)
    assert code == 0, err
    assert "not determined" in out and "gearbox friction" in out
    text = out_file.read_text()
    assert "# identified from balboa_wheels_off.csv: was" in text
    assert "# --- gearmotor: 50:1 micro metal gearmotor" in text  # comments kept
    fitted = plant_params(parse_params(text.encode()).robot)
    # the sample log's truth (README, "Identify your robot"): k_t -20 %, gearbox 0.3 x back-EMF
    assert math.isclose(fitted.motor.k_t, 0.8 * 3.382287e-3, rel_tol=TOL)
    for command in ("model", "design"):
        code, _, err = _run(capsys, command, out_file)
        assert code == 0, (command, err)
    code, out, _ = _run(capsys, "identify", PRESETS["balboa"], sample, "--json")
    import json

    doc = json.loads(out)
    assert doc["experiment"] == "wheels-off" and doc["rank"] == 2
    assert [p["determined"] for p in doc["parameters"]] == [True, True, False, False]


def test_pendulum_lumped_body_is_written_parts_body_is_reported(tmp_path):
    for name, written in (("balboa", True), ("lab", False)):
        pf, p = _file(name)
        truth, _ = _pendulum_truth(pf, p)
        r = bb.identify(pf, [("s.csv", idf.pendulum_log(pf, truth, duration=5.0))])
        keys = [c.key for c in r.changes]
        assert ("body[0].shape.Iyy" in keys) == written, keys
        assert any("pitch inertia" in u for u in r.unwritten) != written
        assert math.isclose(plant_params(parse_params(r.corrected.encode()).robot).B,
                            r.plant.B, rel_tol=1e-5)


def _bad(tmp_path, text):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def good_text(sample):
    return sample.read_text()


@pytest.mark.parametrize("case, words", [
    ("missing", "missing column 'counts_right'"),
    ("time", "time does not increase at data row"),
    ("units", "column 'voltage_left' given in [mV], expected [V]"),
    ("short", "too short: 1.5 s of data (0-1.5 s)"),
    ("pendulum", "voltage_left is"),
    ("gap", "gap in time from"),
])
def test_bad_logs_exit_2_naming_the_column_or_span(capsys, tmp_path, good_text, case, words):
    lines = good_text.splitlines()
    if case == "missing":
        lines = [",".join(line.split(",")[:4]) for line in lines]
    elif case == "time":
        lines[100], lines[101] = lines[101], lines[100]
    elif case == "units":
        lines[0] = lines[0].replace("voltage_left [V]", "voltage_left [mV]")
    elif case == "short":
        lines = lines[:152]
    elif case == "gap":
        del lines[300:320]
    args = ["identify", PRESETS["balboa"], _bad(tmp_path, "\n".join(lines) + "\n"),
            "-o", tmp_path / "out.toml"]
    if case == "pendulum":
        args += ["--experiment", "pendulum"]  # a wheels-off log: its voltages move
    code, out, err = _run(capsys, *args)
    assert code == 2, (out, err)
    assert err.count("\n") == 1 and err.startswith("balbot: error: bad.csv: "), err
    assert words in err, err
    assert not (tmp_path / "out.toml").exists()


def test_unknown_experiment_and_balance_not_built(capsys, tmp_path, sample):
    code, _, err = _run(capsys, "identify", PRESETS["balboa"], sample, "--experiment",
                        "balance")
    assert code == 2 and err.startswith("balbot: error: --experiment: ")
    assert "not built yet" in err


def test_pendulum_log_without_the_pitch_gyro_is_refused(capsys, tmp_path):
    pf, p = _file("balboa")
    text = idf.pendulum_log(pf, p, duration=4.0)
    # the Balboa's axes ["z", "y", "-x"]: the pitch rate is gyro_y
    lines = [",".join(c for i, c in enumerate(line.split(",")) if i != 2)
             for line in text.splitlines()]
    code, _, err = _run(capsys, "identify", PRESETS["balboa"], _bad(tmp_path,
                        "\n".join(lines) + "\n"), "--experiment", "pendulum")
    assert code == 2 and "missing column 'gyro_y [rad/s]'" in err, err
