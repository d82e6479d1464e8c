"""A published robot reproduced: NXTway-GS (Yamamoto 2008, MathWorks File Exchange 19147).

The oracle is the source's own closed-form model (section 3 of the report, ``param.m``),
written out here with the source's numbers (not read from the preset), and its published
servo gain: MathWorks' ``lego_selfbalance_plant.m`` (2011) ships the pre-calculated
``KK = [-0.8351 -34.1896 -1.2935 -2.8141 -0.4472]`` of ``lqr(A_BAR, B_BAR, QQ, RR)`` with
``QQ = diag(1, 6e5, 1, 1, 4e2)``, ``RR = 1e3 I2``: balbot must give it, within the published
rounding (half a unit of the fourth decimal), from the preset's continuous weights as the
sample time goes to zero.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.cli.app import main
from balbot_cli.robot.model import build_model
from balbot_cli.robot.params import load_params, preset_text

ROOT = Path(__file__).resolve().parents[1]
PRESET = ROOT / "params" / "nxtway_gs.toml"

# --- the source's parameters (param.m), SI -------------------------------------------------
G, M_W, R = 9.81, 0.03, 0.04
J_W = M_W * R ** 2 / 2
M, W, D, H = 0.6, 0.14, 0.04, 0.144
L = H / 2
J_PSI, J_PHI = M * L ** 2 / 3, M * (W ** 2 + D ** 2) / 12
J_M, R_M, K_B, K_T, N, F_M, F_W = 1e-5, 6.69, 0.468, 0.317, 1.0, 0.0022, 0.0

#: MathWorks' pre-calculated gain (one row of KK; both rows are equal), 4 decimals
PUBLISHED_K = (-0.8351, -34.1896, -1.2935, -2.8141)
PUBLISHED_KI = -0.4472
ROUNDING = 0.5e-4


def published_pitch_model() -> tuple[np.ndarray, np.ndarray]:
    """A1 (4x4) and B1 (4x2) of the source's state equation, as the report writes them."""
    alpha = N * K_T / R_M
    beta = N * K_T * K_B / R_M + F_M
    tmp = beta + F_W
    e11 = (2 * M_W + M) * R ** 2 + 2 * J_W + 2 * N ** 2 * J_M
    e12 = M * L * R - 2 * N ** 2 * J_M
    e22 = M * L ** 2 + J_PSI + 2 * N ** 2 * J_M
    det = e11 * e22 - e12 ** 2
    a1 = np.array([
        [0, 0, 1, 0],
        [0, 0, 0, 1],
        [0, -G * M * L * e12 / det, -2 * (tmp * e22 + beta * e12) / det,
         2 * beta * (e22 + e12) / det],
        [0, G * M * L * e11 / det, 2 * (tmp * e12 + beta * e11) / det,
         -2 * beta * (e11 + e12) / det]])
    b3, b4 = alpha * (e22 + e12) / det, -alpha * (e11 + e12) / det
    b1 = np.array([[0, 0], [0, 0], [b3, b3], [b4, b4]])
    return a1, b1


def test_repo_preset_is_the_embedded_one():
    assert PRESET.read_text("utf-8") == preset_text("nxtway-gs")


def test_pitch_model_is_the_published_one():
    a1, b1 = published_pitch_model()
    model = build_model(load_params(PRESET))
    # balbot's u_a drives both motors: its B is the sum of the source's two equal columns
    assert_close(model.linear.A, a1, rtol=1e-12, atol=1e-12)
    assert_close(model.linear.B[:, 0], b1.sum(axis=1), rtol=1e-12, atol=1e-12)
    # the numbers the source's readers quote: A1(3,2) = -409.7, A1(4,2) = 269.6
    assert model.linear.A[2, 1] == pytest.approx(-409.718, abs=1e-3)
    assert model.linear.A[3, 1] == pytest.approx(269.627, abs=1e-3)


def test_yaw_model_is_the_published_one_plus_the_wheels_own_moment():
    """The source's A2, B2: I = m W^2/2 + J_phi + (J_w + n^2 J_m) W^2 / (2 R^2),
    J = W^2 (beta + f_w) / (2 R^2), K = alpha W / (2 R) on [v_l, v_r]; the preset adds the
    thin-disc wheels' own Izz (its stated ASSUMPTION: the source counts them as points)."""
    from balbot_cli.robot.yaw import yaw_model

    alpha = N * K_T / R_M
    beta = N * K_T * K_B / R_M + F_M
    i_yaw = M_W * W ** 2 / 2 + J_PHI + (J_W + N ** 2 * J_M) * W ** 2 / (2 * R ** 2)
    j_yaw = W ** 2 * (beta + F_W) / (2 * R ** 2)
    k_yaw = alpha * W / (2 * R)
    ym = yaw_model(load_params(PRESET).robot)
    assert ym.J == pytest.approx(i_yaw + 2 * (J_W / 2), rel=1e-12)
    assert ym.b == pytest.approx(j_yaw, rel=1e-12)
    # balbot's u_Delta: v_r - v_l = 2 u_Delta, so k_psi = 2 K
    assert ym.k == pytest.approx(2 * k_yaw, rel=1e-12)


def test_published_gain_from_the_continuous_lqr_of_balbots_model():
    """python-control's continuous LQR on balbot's model with the source's weights (R on
    the common-mode voltage: 2 x 1e3) gives the published gain: the model and the weight
    mapping are the source's."""
    control = pytest.importorskip("control")
    lin = build_model(load_params(PRESET)).linear
    a = np.block([[np.zeros((1, 1)), np.array([[1.0, 0, 0, 0]])],
                  [np.zeros((4, 1)), lin.A]])
    b = np.vstack([[[0.0]], lin.B])
    q = np.diag([4e2, 1, 6e5, 1, 1])
    k, _, _ = control.lqr(a, b, q, 2e3)
    assert_close(k[0, 1:], PUBLISHED_K, rtol=0, atol=ROUNDING)
    assert k[0, 0] == pytest.approx(PUBLISHED_KI, abs=ROUNDING)


def _gains(ts: float) -> np.ndarray:
    """[Ki / Ts, K] of balbot's design of the preset at ``ts`` (Ki per unit of the sum x_I,
    so Ki / Ts per unit of the integral [V/(rad s)])."""
    from balbot_cli.design.stages import DesignOptions, build_design

    d = build_design(load_params(PRESET), DesignOptions(ts=ts)).design
    return np.concatenate([[d.Ki / ts], d.K])


def test_preset_design_converges_to_the_published_gain():
    """The preset's continuous weights (Van Loan) as Ts -> 0: Richardson's extrapolation of
    two small sample times (the sampled-data gain is K_c + O(Ts)) lands on the published
    gain within its rounding, and the plain gain's error shrinks in proportion to Ts."""
    published = np.array([PUBLISHED_KI, *PUBLISHED_K])
    h = 1e-4
    k_h, k_h2 = _gains(h), _gains(h / 2)
    extrapolated = 2 * k_h2 - k_h
    assert_close(extrapolated, published, rtol=0, atol=ROUNDING)
    err_h, err_h2 = np.abs(k_h - published).max(), np.abs(k_h2 - published).max()
    assert 1.6 < err_h / err_h2 < 2.4


def test_preset_design_at_4ms_is_the_sampled_data_optimum_a_few_percent_off():
    """At the source's 4 ms the sampled-data optimum of the same cost differs from the
    continuous gain by 2 to 4 per cent, every entry smaller (the issue's 2-4 %)."""
    k = _gains(4e-3)
    published = np.array([PUBLISHED_KI, *PUBLISHED_K])
    rel = np.abs(k - published) / np.abs(published)
    assert np.all((0.015 < rel) & (rel < 0.05)), rel
    assert np.all(np.abs(k) < np.abs(published))


@pytest.mark.parametrize(("command", "says"), [("model", "robot: nxt"),
                                              ("design", "Ready to flash: READY")])
def test_preset_runs_from_init(command, says, tmp_path, capsys):
    """`init --preset nxtway-gs` and the gyro-only robot through model and design: the
    design with its own 4 ms, continuous weights and 1 ms latency is ready."""
    path = tmp_path / "nxt.toml"
    assert main(["init", str(path), "--preset", "nxtway-gs"]) == 0
    capsys.readouterr()
    assert main([command, str(path)]) == 0
    assert says in capsys.readouterr().out


def test_reflected_inertia_enters_like_the_source_writes_it(tmp_path):
    """motor.reflected_inertia J adds J (gamma_dot - theta_dot)^2 per motor: M11 += 2J,
    M12 -= 2J, M22 += 2J, exactly (the same robot with J = 0 as the reference)."""
    from balbot_cli.robot.plant import mass_matrix

    text = PRESET.read_text("utf-8")
    with_j = build_model(load_params(PRESET)).plant
    without = text.replace('reflected_inertia = "1e-5 kg*m^2"', "reflected_inertia = 0")
    assert without != text
    (tmp_path / "j0.toml").write_text(without, "utf-8")
    p0 = build_model(load_params(tmp_path / "j0.toml")).plant
    delta = mass_matrix(with_j, 0.3) - mass_matrix(p0, 0.3)
    assert_close(delta, 2 * J_M * np.array([[1.0, -1.0], [-1.0, 1.0]]), rtol=1e-12,
                 atol=1e-18)
    assert math.isclose(with_j.J_ref, J_M)



def test_mujoco_verify_keeps_the_preset_up_close_to_balbots_simulator(capsys):
    """`balbot verify` (MuJoCo 3D, the reflected inertia as the wheel joints' armature):
    the tilt and step scenarios stay up and the tilt stays within 0.5 deg rms of balbot's
    simulator (a rotor of no inertia made MuJoCo diverge)."""
    pytest.importorskip("mujoco")
    assert main(["verify", str(PRESET)]) == 0
    out = capsys.readouterr().out
    assert "fell" not in out
    rows: dict[str, list[str]] = {}
    for line in out.splitlines():  # the first table: |MuJoCo - balbot| per scenario
        if line.startswith(("tilt ", "step ")):
            rows.setdefault(line.split()[0], line.split())
    assert float(rows["tilt"][1]) < 0.5 and float(rows["step"][1]) < 0.5


def test_a_rotor_of_mass_needs_a_spin_inertia(tmp_path, capsys):
    """[rotor] inertia = 0 is for a rotor of no mass (the NXTway's motor is reflected); a
    rotor with a mass and no inertia is refused naming the key."""
    from balbot_cli.robot.params import default_params_text

    text = default_params_text()
    old = 'shape = { type = "cylinder", axis = "y", radius = "15.3 mm", height = "30.7 mm" }'
    assert old in text
    path = tmp_path / "r.toml"
    path.write_text(text.replace(old, "inertia = 0"), "utf-8")
    assert main(["model", str(path)]) == 2
    err = capsys.readouterr().err
    assert "rotor.inertia" in err and "reflected_inertia" in err
