"""Presets: `balbot init --preset`, names from the file stem, the Balboa 32U4 file.

The Balboa's A, B are checked against the handout's closed-form model written out here with
the numbers of ../shared/reference/balboa_32u4.md (not read from the preset).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.cli.app import main
from balbot_cli.robot.model import build_model
from balbot_cli.robot.params import PRESETS, load_params, preset_text

ROOT = Path(__file__).resolve().parents[1]


def test_repo_preset_files_are_the_embedded_ones():
    assert (ROOT / "params" / "balboa_32u4.toml").read_text("utf-8") == preset_text("balboa-32u4")
    assert (ROOT / "params" / "lab_robot.toml").read_text("utf-8") == preset_text("lab")


def test_balboa_linear_model_matches_the_handout_closed_form():
    # reference table (SI)
    m_b, l, I_b = 0.2913, 0.014264, 2.29712e-4  # noqa: E741 - the handout's names
    m_w, r, I_w = 0.0197, 0.040, 2.3e-5
    N, I_rot = 110.103, 1.6e-8  # m_rot = 0: inside the body
    k_t, k_e, R_a, g = 3.382287e-3, 3.067344e-3, 2.6986216767774964, 9.81
    # handout: M, F_v' (B = B_w = 0: back-EMF only), G, tau'
    M = np.array([[2 * I_w + 2 * N**2 * I_rot + (m_b + 2 * m_w) * r**2,
                   2 * N * (1 - N) * I_rot + m_b * l * r],
                  [2 * N * (1 - N) * I_rot + m_b * l * r,
                   I_b + 2 * (1 - N) ** 2 * I_rot + m_b * l**2]])
    Fv = 2 * N**2 * k_t * k_e / R_a * np.array([[1.0, -1.0], [-1.0, 1.0]])
    G = np.array([[0.0, 0.0], [0.0, -m_b * l * g]])
    tau = 2 * N * k_t / R_a * np.array([1.0, -1.0])
    Mi = np.linalg.inv(M)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Mi @ G, -Mi @ Fv]])
    B = np.concatenate([np.zeros(2), Mi @ tau]).reshape(4, 1)

    model = build_model(load_params(ROOT / "params" / "balboa_32u4.toml"))
    assert_close(model.linear.A, A, rtol=1e-12, atol=1e-12)
    assert_close(model.linear.B, B, rtol=1e-12, atol=1e-12)
    # one unstable real pole: an inverted pendulum
    assert sum(p.real > 1e-9 for p in model.linear.poles) == 1


@pytest.mark.parametrize("command", ["model", "design"])
def test_balboa_runs_through_model_and_design(command, capsys):
    assert main([command, str(ROOT / "params" / "balboa_32u4.toml")]) == 0
    assert "(A, B) is controllable" in capsys.readouterr().out or command == "design"


def test_balboa_runs_through_simulate_export_and_report(capsys, tmp_path):
    """The 400-code PWM and 5.85 V command limit of the Balboa reach the controller.

    The report is the library's (`balbot report` is build_report, render_report and the
    writing, tests/test_report.py) with every section and figure and the tuning page, but 2 s
    of simulated time (the 1 V disturbance starts at 1 s) and 8 sampled robots instead of
    10 s and 200: the same code on the Balboa's numbers, a quarter of the time."""
    from balbot_cli.render.report import build_report, render_report

    params = str(ROOT / "params" / "balboa_32u4.toml")
    assert main(["simulate", params, "--t-end", "3", "--json"]) == 0
    sim = json.loads(capsys.readouterr().out)
    assert sim["verdict"] == "settled" and sim["peak_voltage"] <= 5.85 + 1e-12
    out = tmp_path / "fw"
    assert main(["export-controller", params, "-o", str(out)]) == 0
    header = (out / "balbot_gains.h").read_text()
    assert "#define BALBOT_PWM_MAX 400 " in header
    # duty per volt = 400 codes over the 7.2 V pack; the command is clipped at 5.85 V
    assert "BALBOT_DUTY_PER_VOLT = 55.5555556f;" in header  # %.9g of 400/7.2
    assert "BALBOT_V_MAX = 5.85f;" in header
    report = build_report(load_params(params), t_end=2.0, robust_runs=8)
    files = render_report(report)
    assert {"report.html", "summary.md", "tune.html"} <= set(files)
    assert report.robust is not None and report.turns
    # the limit reaches the report's scenarios (the exported controller, started armed)
    peak = max(float(np.max(np.abs(run.nonlinear.u_applied))) for run in report.scenarios)
    assert 0.0 < peak <= 5.85 + 1e-12


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_init_writes_the_preset_named_after_the_file(preset, tmp_path, capsys):
    path = tmp_path / "my robot.toml"
    assert main(["init", str(path), "--preset", preset]) == 0
    doc = tomllib.loads(path.read_text("utf-8"))
    assert doc["name"] == "my robot"
    preset_doc = tomllib.loads(preset_text(preset))
    del doc["name"], preset_doc["name"]
    assert doc == preset_doc
    assert main(["model", str(path)]) == 0


def test_init_refuses_an_unknown_preset_and_an_existing_file(tmp_path, capsys):
    assert main(["init", str(tmp_path / "a.toml"), "--preset", "segway"]) == 2
    assert ("--preset: expected one of lab, balboa-32u4, nxtway-gs, got 'segway'"
            in capsys.readouterr().err)
    assert not (tmp_path / "a.toml").exists()
    (tmp_path / "b.toml").write_text("keep")
    assert main(["init", str(tmp_path / "b.toml")]) == 2
    assert (tmp_path / "b.toml").read_text() == "keep"


def test_init_escapes_a_strange_stem(tmp_path):
    path = tmp_path / 'a "quoted" \\ name.toml'
    assert main(["init", str(path)]) == 0
    assert tomllib.loads(path.read_text("utf-8"))["name"] == 'a "quoted" \\ name'


def test_default_report_folder_is_per_file_and_never_another_robots(tmp_path, monkeypatch):
    from balbot_cli.cli.commands.report import _default_folder
    from balbot_cli.errors import OptionError

    monkeypatch.chdir(tmp_path)
    assert _default_folder(Path("x/lab robot.toml"), "lab robot") == Path("reports/lab-robot")
    assert _default_folder(Path("my_robot.toml"), "my_robot") == Path("reports/my_robot")
    assert _default_folder(None, "lab-robot") == Path("reports/lab-robot")
    (tmp_path / "reports" / "lab-robot").mkdir(parents=True)
    (tmp_path / "reports" / "lab-robot" / "summary.md").write_text("# balbot report: lab/robot\n")
    with pytest.raises(OptionError, match="holds the report of robot 'lab/robot'"):
        _default_folder(Path("lab-robot.toml"), "lab-robot")
    assert _default_folder(Path("lab robot.toml"), "lab/robot") == Path("reports/lab-robot")


# --------------------------------------------------------------------------- IMU chip, battery
#: what each preset says about its IMU and battery divider (the brief of issue 25, from
#: Pololu's Balboa32U4.h: VBAT = 3 x the A1 reading; six NiMH cells at 1.0 V; 3S LiPo at 3.3 V)
PRESET_CHIPS = {
    "balboa-32u4": dict(chip="lsm6ds33", address=0x6B, acc_g=8, gyro_dps=1000, sense="A1",
                        divider=3.0, cutoff=6 * 1.0),
    "lab": dict(chip="mpu6050", address=0x68, acc_g=16, gyro_dps=250, sense="A1",
                divider=3.0, cutoff=3 * 3.3),
}


@pytest.mark.parametrize("preset", sorted(PRESET_CHIPS))
def test_presets_name_their_imu_chip_and_battery_divider(preset, tmp_path):
    want = PRESET_CHIPS[preset]
    path = tmp_path / "p.toml"
    path.write_text(preset_text(preset))
    r = load_params(path).robot
    assert (r.imu.chip, r.imu.address) == (want["chip"], want["address"])
    assert_close(r.imu.accelerometer.full_scale, want["acc_g"] * 9.80665, rtol=1e-15)
    assert_close(r.imu.gyroscope.full_scale, np.radians(want["gyro_dps"]), rtol=1e-15)
    assert (r.battery.sense, r.battery.divider) == (want["sense"], want["divider"])
    assert_close(r.battery.cutoff, want["cutoff"], rtol=1e-12)
    # the pin stays below the 5 V reference with the pack 20 % above its nominal voltage
    assert 1.2 * r.battery.voltage / r.battery.divider < 5.0


def test_the_lab_divider_is_marked_as_an_assumption():
    text = preset_text("lab")
    battery = text[text.index("[battery]"):text.index("[pwm]")]
    assert "# ASSUMPTION:" in battery and "Balboa" in battery
