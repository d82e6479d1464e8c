"""The exported firmware: host and simavr replay of the test vectors, cross-compilation for
the ATmega32U4 and a Cortex-M4F, the fault cases the header promises, the Arduino example,
a closed loop at 5 km from the origin, and the cycle count.

The toolchains (gcc, avr-gcc, arm-none-eabi-gcc, simavr) are installed by `make toolchains`
(`make test` as root); without one a test skips naming it and its install line, and in CI
(the CI variable set) it fails (tests/conftest.py ``need``).
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close, need
from fwtests import compare_outputs

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))
import firmware as fw  # noqa: E402

from balbot_cli.cli.app import main  # noqa: E402

_need = need  # skip naming the tool and its install line (in CI: fail)


def _export(folder: Path, *args: str) -> Path:
    assert main(["export-controller", "-o", str(folder), *args]) == 0
    return folder


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    return _export(tmp_path_factory.mktemp("fw"))


@pytest.fixture(scope="module")
def vectors(exported) -> dict:
    return fw.load_vectors(exported)


BALBOA = Path(__file__).resolve().parent.parent / "params" / "balboa_32u4.toml"


@pytest.fixture(scope="module")
def exported_balboa(tmp_path_factory) -> Path:
    """The Balboa preset: first-order filter, 400-step PWM, 5 ms."""
    return _export(tmp_path_factory.mktemp("fw_balboa"), str(BALBOA))


@pytest.fixture(scope="module")
def exported_balboa_be2(tmp_path_factory) -> Path:
    """The Balboa with the order-2 backward-Euler filter (BALBOT_CF_BE2, direct form I):
    no preset uses it now, the option does."""
    return _export(tmp_path_factory.mktemp("fw_balboa_be2"), str(BALBOA), "--order", "2")


def _header_int(folder: Path, name: str) -> int:
    m = re.search(rf"#define BALBOT_{name} (\d+)[uUL]*", (folder / "balbot_gains.h").read_text())
    assert m, name
    return int(m.group(1))


def _header_float(folder: Path, name: str) -> float:
    m = re.search(rf"static const float BALBOT_{name} = ([-0-9.e+]+)f;",
                  (folder / "balbot_gains.h").read_text())
    assert m, name
    return float(m.group(1))


def _header_bits_float(folder: Path, name: str) -> float:
    """A limit the header gives as float bits (``#define BALBOT_X_BITS 0x...UL``)."""
    m = re.search(rf"#define BALBOT_{name} 0x([0-9A-F]{{8}})UL",
                  (folder / "balbot_gains.h").read_text())
    assert m, name
    return float(np.frombuffer(bytes.fromhex(m.group(1))[::-1], dtype="<f4")[0])


def test_vectors_cover_every_case(vectors):
    out = [s["out"] for s in vectors["samples"]]
    modes = {o["mode"] for o in out}
    faults = 0
    for o in out:
        faults |= o["fault"]
    assert modes == {0, 1, 2}
    assert faults == 1 | 2 | 4 | 8 | 16
    assert any(o["saturated"] for o in out)
    assert any(abs(o["u_delta"]) > 0.1 for o in out)  # yaw at work
    assert any(s["in"]["arm"] == 0 for s in vectors["samples"][10:])  # re-arming


def test_host_replay_equals_python(exported, vectors, lab):
    _need("gcc")
    rows = fw.replay_host(exported, vectors)
    compare_outputs(rows, vectors, lab.robot.battery.voltage)


def test_simavr_replay_equals_python(exported, vectors, lab, tmp_path):
    _need("avr-gcc", "simavr")
    for f in ("balbot_gains.h", "balbot_controller.h", "balbot_controller.c"):
        (tmp_path / f).write_text((exported / f).read_text())
    rows, cycles = fw.replay_simavr(tmp_path, vectors)
    compare_outputs(rows, vectors, lab.robot.battery.voltage)
    assert cycles["armed_samples"] > 100


@pytest.mark.parametrize("which", ["preset", "be2"])
def test_balboa_replays_equal_python_on_host_and_simavr(exported_balboa, exported_balboa_be2,
                                                        tmp_path, which):
    """The Balboa export (another PWM range and rate), and with the other filter form (direct
    form I of the order-2 backward Euler D(z)): host and simavr against its own vectors."""
    _need("gcc", "avr-gcc", "simavr")
    src = exported_balboa if which == "preset" else exported_balboa_be2
    be2 = "#define BALBOT_CF_BE2 1" in (src / "balbot_gains.h").read_text()
    assert be2 == (which == "be2")
    vec = fw.load_vectors(src)
    v_max = _header_float(src, "V_MAX")
    compare_outputs(fw.replay_host(src, vec), vec, v_max)
    for f in ("balbot_gains.h", "balbot_controller.h", "balbot_controller.c"):
        (tmp_path / f).write_text((src / f).read_text())
    rows, cycles = fw.replay_simavr(tmp_path, vec)
    compare_outputs(rows, vec, v_max)
    assert cycles["armed_samples"] > 100


@pytest.mark.parametrize("target", ["avr", "arm", "host-c++"])
def test_cross_compiles_clean(exported, tmp_path, target):
    _need("avr-gcc", "arm-none-eabi-gcc", "gcc")
    fw.cross_compile(exported, tmp_path, target)


def test_abi_mismatch_does_not_compile(exported, tmp_path):
    _need("gcc")
    for f in ("balbot_controller.h", "balbot_controller.c"):
        (tmp_path / f).write_text((exported / f).read_text())
    gains = (exported / "balbot_gains.h").read_text()
    (tmp_path / "balbot_gains.h").write_text(
        re.sub(r"#define BALBOT_ABI_VERSION \d+", "#define BALBOT_ABI_VERSION 1", gains))
    done = subprocess.run(["gcc", "-std=c99", "-c", "balbot_controller.c"], cwd=tmp_path,
                          capture_output=True, text=True)
    assert done.returncode != 0 and "ABI version" in done.stderr


def test_rate_macros_are_integers_usable_in_if(exported, tmp_path):
    _need("gcc")
    (tmp_path / "balbot_gains.h").write_text((exported / "balbot_gains.h").read_text())
    (tmp_path / "t.c").write_text('#include "balbot_gains.h"\n#if BALBOT_RATE_HZ * BALBOT_TS_US'
                                  ' != 1000000L\n#error rate\n#endif\nint main(void)'
                                  ' { return 0; }\n')
    fw.run(["gcc", "-std=c99", "-Wall", "-Werror", "t.c", "-o", "t"], tmp_path)


def test_fault_cases_do_what_the_header_says(exported, vectors):
    """On the C's own outputs, against the rules in the controller banner (no Python)."""
    _need("gcc")
    rows = fw.replay_host(exported, vectors)
    ins = [s["in"] for s in vectors["samples"]]
    arm_n = _header_int(exported, "ARM_SAMPLES")
    hold = _header_int(exported, "HOLD_SAMPLES")
    stuck_n = _header_int(exported, "STUCK_SAMPLES")
    fall = _header_float(exported, "FALL_LIMIT")
    v_nom = _header_float(exported, "V_MAX")
    pwm_max = _header_int(exported, "PWM_MAX")
    fall_fz_n = _header_int(exported, "FALL_FZ_SAMPLES")
    arm_fz = _header_bits_float(exported, "ARM_FZ_BITS")
    fall_fz = _header_bits_float(exported, "FALL_FZ_BITS")
    z_axis = _header_int(exported, "IMU_BODY_Z_AXIS")
    z_sign = -1.0 if "BALBOT_IMU_BODY_Z_SIGN -1" in (exported / "balbot_gains.h").read_text() \
        else 1.0

    def f_z(j: int) -> float:
        return z_sign * float(ins[j]["acc"][z_axis])

    bad_run = 0
    wraps = 0
    for k, (o, i) in enumerate(zip(rows, ins, strict=True)):
        # whenever not armed the motors get nothing; voltages never exceed the limit
        if o["mode"] != 2:
            assert o["duty_l"] == o["duty_r"] == 0 and o["u_l"] == o["u_r"] == 0.0
        assert abs(o["u_l"]) <= o["v_lim"] * (1 + 1e-6)
        assert abs(o["u_r"]) <= o["v_lim"] * (1 + 1e-6)
        assert abs(o["u_sum"]) + abs(o["u_delta"]) <= o["v_lim"] * (1 + 1e-6)  # priority
        bad = not all(math.isfinite(float(v)) for v in (*i["acc"], *i["gyro"])) \
            or max(abs(float(v)) for v in i["acc"]) < 2.0 or float(i["acc"][2]) > 100.0
        if bad:
            assert o["fault"] & 1, k
        if o["fault"] & 1 and k > 0 and rows[k - 1]["fault"] & 1 == 0:
            assert o["theta"] == rows[k - 1]["theta"], k  # the last good estimate is held
        bad_run = bad_run + 1 if o["fault"] & 1 else 0
        if bad_run > hold and i["arm"]:
            assert o["fault"] & 2 and o["mode"] == 0, k
        if o["fault"] & 2 and k + 1 < len(rows) and ins[k + 1]["arm"]:
            assert rows[k + 1]["fault"] & 2, k  # latched while arm stays on
        if i["arm"] == 0:
            assert o["fault"] & 22 == 0 and o["mode"] == 0  # arm off clears latched faults
        if o["mode"] == 2 and k > 0 and rows[k - 1]["mode"] == 1:
            assert all(rows[j]["mode"] == 1 for j in range(k - arm_n + 1, k)), k
            # upright on every settle sample: body f_z >= BALBOT_ARM_FZ (not on a side, not
            # upside down)
            assert all(f_z(j) >= arm_fz for j in range(k - arm_n + 1, k + 1)), k
        if o["fault"] & 4 and rows[k - 1]["fault"] & 4 == 0:
            lying = all(f_z(j) < fall_fz for j in range(k - fall_fz_n + 1, k + 1))
            assert (abs(o["theta"]) > fall or lying) and rows[k - 1]["mode"] == 2, k
        # duties within the PWM range with the sign of the voltage
        for side in ("l", "r"):
            d, u = o["duty_" + side], o["u_" + side]
            assert abs(d) <= pwm_max and (d == 0 or (d > 0) == (u > 0)), (k, d, u)
        if k > 0 and i["arm"] and max(abs(i["enc_left"] - ins[k - 1]["enc_left"]),
                                      abs(i["enc_right"] - ins[k - 1]["enc_right"])) > 2000:
            # an encoder jump (a 16-bit counter wrapping by 65536) latches FAULT_ENCODER:
            # motors off at once and until arm goes off (the jump never reaches the law)
            assert o["fault"] & 17 == 17 and o["mode"] == 0, k
            j = k
            while j < len(rows) and ins[j]["arm"]:
                assert rows[j]["fault"] & 16 and rows[j]["duty_l"] == rows[j]["duty_r"] == 0
                j += 1
            wraps += 1
        v_bus = float(i["v_bus"])
        if v_bus != 0.0 and not 0.6 * v_nom * 0.999 <= v_bus <= 1.4 * v_nom * 1.001:
            # a finite positive reading is clamped into the window, anything else: nominal
            lim = min(max(v_bus, 0.6 * v_nom), 1.4 * v_nom, v_nom) \
                if 0.0 < v_bus < math.inf else v_nom
            assert o["fault"] & 8 and o["v_lim"] == pytest.approx(lim, rel=1e-6), k
    # every case occurred: a stuck IMU is rejected once it repeats stuck_n times
    stuck = [k for k, i in enumerate(ins[1:], 1) if i["acc"] == ins[k - 1]["acc"]
             and i["gyro"] == ins[k - 1]["gyro"] and max(map(abs, i["acc"])) > 2]
    assert len(stuck) >= stuck_n and rows[stuck[stuck_n - 1]]["fault"] & 1
    assert any(o["fault"] & 4 for o in rows) and any(o["fault"] & 2 for o in rows)
    assert wraps >= 1


def test_c_setpoint_ramps_follow_the_rates_the_header_states(exported, tmp_path):
    """On the C alone, a still robot (theta = 0 exactly, encoders at 0) after arming: a
    position step x_cmd is taken within 3 samples and ramped at ramp_speed to x_cmd / r_w of
    e_gamma; v_cmd moves the origin at v_cmd once ramped up at ramp_accel; a heading step
    moves e_psi at yaw_ramp_rate to psi_cmd w / r counts per rad of wheel angle.  Oracles:
    the firmware's documented rates and the wheel geometry in closed form."""
    from balbot_cli.firmware.controller import FirmwareConfig

    _need("gcc")
    for f in ("balbot_gains.h", "balbot_controller.h", "balbot_controller.c"):
        (tmp_path / f).write_text((exported / f).read_text())
    exe = fw.build_host(tmp_path)
    fwc = FirmwareConfig.for_robot(11.1)
    ts = _header_float(exported, "TS")
    r_w = _header_float(exported, "WHEEL_RADIUS")
    w = _header_float(exported, "WHEEL_DISTANCE")
    cpr = _header_int(exported, "ENCODER_CPR") * _header_float(exported, "GEAR_RATIO")
    counts_per_rad_yaw = w / r_w * cpr / (2 * math.pi)  # of enc_r - enc_l per rad of yaw

    def run_still(n: int, cmd_from: int, **cmd) -> list[dict]:
        drv = fw.Driver(exe, 0.0)
        rows = []
        for k in range(n):
            acc = [0.0, 0.01 if k & 1 else -0.01, 9.81]  # upright, not stuck
            rows.append(drv.step(0, 0, acc, [0.0, 0.0, 0.0],
                                 **({key: v for key, v in cmd.items()} if k >= cmd_from
                                    else {})))
        drv.close()
        return rows

    k0 = 80
    rows = run_still(160, k0, x_cmd=0.1)
    assert all(r["mode"] == 2 for r in rows[60:]) and rows[k0 - 1]["e_gamma"] == 0.0
    e = np.array([r["e_gamma"] for r in rows])
    moving = np.nonzero(np.diff(e))[0] + 1
    assert k0 <= moving[0] <= k0 + 3  # taken within 3 samples
    steps = -np.diff(e)[moving[:-1] - 1]
    assert_close(steps, fwc.ramp_speed * ts / r_w, rtol=2e-4, atol=0, what="ramp [rad/sample]")
    assert len(moving) == math.ceil(0.1 / (fwc.ramp_speed * ts) - 1e-6)
    assert_close(e[-1], -0.1 / r_w, rtol=1e-4, atol=0, what="x_cmd / r_w")

    rows = run_still(260, k0, v_cmd=0.2)
    e = np.array([r["e_gamma"] for r in rows])
    slope = -np.diff(e)  # origin speed in wheel angle per sample
    assert_close(slope[-30:], 0.2 * ts / r_w, rtol=2e-3, atol=0, what="v_cmd ts / r_w")
    ramp = np.nonzero((slope > 1e-9) & (slope < 0.2 * ts / r_w * 0.999))[0]
    assert_close(np.diff(slope[ramp][2:-2]), fwc.ramp_accel * ts * ts / r_w, rtol=2e-2,
                 atol=0, what="ramp_accel ts^2 / r_w")

    rows = run_still(200, k0, psi_cmd=0.2)
    ep = np.array([r["e_psi"] for r in rows])
    moving = np.nonzero(np.diff(ep))[0] + 1
    assert k0 <= moving[0] <= k0 + 3
    assert_close(-np.diff(ep)[moving[:-1] - 1], fwc.yaw_ramp_rate * ts * counts_per_rad_yaw,
                 rtol=2e-4, atol=0, what="yaw ramp [counts/sample]")
    assert_close(ep[-1], -0.2 * counts_per_rad_yaw, rtol=1e-4, atol=0, what="psi_cmd counts")


def test_prefix_renames_every_symbol(tmp_path):
    _need("gcc")
    folder = _export(tmp_path / "p", "--prefix", "robot1")
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["robot1_controller.c", "robot1_controller.h", "robot1_gains.h",
                     "test_vectors.json"]
    fw.run(["gcc", *fw.WARN, "-O2", "-c", "robot1_controller.c", "-o", "c.o"], folder)
    syms = fw.run(["nm", "c.o"], folder).stdout
    assert "robot1_step" in syms and "balbot" not in syms
    for f in names[:3]:
        assert not re.search(r"\bBALBOT_|\bbalbot_(?!cli)", (folder / f).read_text()), f


def test_platformio_layout(tmp_path):
    proj = _export(tmp_path / "pio", "--layout", "platformio", "--prefix", "bot")
    ini = (proj / "platformio.ini").read_text()
    assert "[env:leonardo]" in ini and "board = leonardo" in ini
    assert "nucleo" not in ini and ini.count("[env:") == 1  # the sketch is for the 32U4 only
    assert (proj / "lib" / "bot_controller" / "src" / "bot_controller.c").is_file()
    main_cpp = (proj / "src" / "main.cpp").read_text()
    assert "bot_step(&ctl, &in, &out)" in main_cpp


def test_bad_layout_and_prefix_are_one_line_exit_2(tmp_path, capsys):
    for args, key in ((["--layout", "zip"], "--layout"), (["--prefix", "9x"], "--prefix"),
                      (["--prefix", "Bal"], "--prefix")):
        assert main(["export-controller", "-o", str(tmp_path / "x"), *args]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and key in err
        assert not (tmp_path / "x").exists()


def test_design_hash_covers_the_weights_and_is_deterministic(tmp_path):
    a = (_export(tmp_path / "a") / "balbot_gains.h").read_text()
    b = (_export(tmp_path / "b") / "balbot_gains.h").read_text()
    c = (_export(tmp_path / "c", "--r", "300") / "balbot_gains.h").read_text()

    def h(t: str) -> str:
        return re.search(r'BALBOT_DESIGN_SHA256 "([0-9a-f]{64})"', t).group(1)

    def p(t: str) -> str:
        return re.search(r'BALBOT_PARAMS_SHA256 "([0-9a-f]{64})"', t).group(1)

    assert a == b and h(a) == h(b)
    assert p(a) == p(c) and h(a) != h(c)  # same parameter file, other weights


# ----------------------------------------------------------------------------- 5 km
def _closed_loop_c(exe: Path, lab, x0_m: float, n: int = 450) -> np.ndarray:
    """The C controller (host driver) in closed loop with balbot's NONLINEAR plant (RK4 of
    plant.state_derivative, 8 substeps per sample), sensors from the simulator's own model
    (specific force with the accelerations, noise and quantization, floor-quantized
    encoders), float32 inputs.  The robot starts x0_m metres from the origin, is held still
    until the controller arms, gets a 0.2 m position command at 1.5 s and a kick at 3 s."""
    from balbot_cli.robot.plant import state_derivative
    from balbot_cli.sim.simulate import _controller, measure, rk4, sensor_model

    cfg, plant = _controller(lab, None, None)
    sm = sensor_model(lab.robot, plant)
    ts = cfg.Ts
    x = np.array([x0_m / plant.r, 0.01, 0.0, 0.0])
    drv = fw.Driver(exe, fw_f32(0.0))
    rng = np.random.default_rng(5)  # the same sensor noise in both runs
    rec = []
    armed = False
    for k in range(n):
        u_prev = rec[-1][3] if rec else 0.0
        xd = state_derivative(plant, x, u_prev)
        meas = measure(sm, x, float(xd[2]), float(xd[3]), k * ts, rng.standard_normal(6))
        enc = meas.enc_left
        o = drv.step(enc, enc, [fw_f32(v) for v in meas.acc], [fw_f32(v) for v in meas.gyro],
                     v_bus=fw_f32(11.1), x_cmd=fw_f32(0.2 if k * ts >= 1.5 else 0.0))
        u = 0.5 * (o["duty_l"] + o["duty_r"]) * o["v_lim"] / (2 ** lab.robot.pwm.bits - 1)
        armed = armed or o["mode"] == 2
        rec.append((x[0] * plant.r - x0_m, x[1], o["mode"], u, o["e_gamma"], o["fault"]))
        if armed:
            if k == round(3.0 / ts):
                x = x + np.array([0.0, 0.0, 0.0, 0.5])
            x = rk4(plant, x, u, ts / 8, 8)
        else:
            x = np.array([x[0], 0.01, 0.0, 0.0])
    drv.close()
    return np.array(rec)


def fw_f32(v: float) -> float:
    return fw.struct.unpack("<f", fw.struct.pack("<f", float(v)))[0]


def test_c_controller_at_5_km_behaves_as_at_the_origin(exported, lab, tmp_path):
    _need("gcc")
    for f in ("balbot_gains.h", "balbot_controller.h", "balbot_controller.c"):
        (tmp_path / f).write_text((exported / f).read_text())
    exe = fw.build_host(tmp_path)
    home = _closed_loop_c(exe, lab, 0.0)
    far = _closed_loop_c(exe, lab, 5000.0)
    assert (home[:, 2] == far[:, 2]).all()  # armed at the same sample, never faulted
    assert (home[-100:, 2] == 2).all()
    # the robot moved 0.2 m and balanced in both runs; the runs agree to the encoder
    # quantum (1 count = 2 pi r / (cpr N) of travel) and float32 rounding
    assert abs(home[-1, 0] - 0.2) < 0.05 and abs(home[-1, 1]) < 0.03
    assert_close(far[:, 0], home[:, 0], rtol=0, atol=2e-3, what="position from the start [m]")
    assert_close(far[:, 1], home[:, 1], rtol=0, atol=2e-3, what="tilt [rad]")
    assert_close(far[:, 3], home[:, 3], rtol=0, atol=0.05 * lab.robot.battery.voltage,
                 what="voltage [V]")


# ----------------------------------------------------------------------------- cycles
def _campaign_expected(cfg, segment: dict) -> list[dict]:
    """The Python controller (the specification) over one random-campaign segment."""
    from balbot_cli.estimate.filters import Measurements
    from balbot_cli.firmware.controller import Controller

    ctl = Controller(cfg)
    ctl.reset(theta0=segment["theta0"])
    rows = []
    for smp in segment["samples"]:
        i = smp["in"]
        out = ctl.step(Measurements(enc_left=i["enc_left"], enc_right=i["enc_right"],
                                    acc=tuple(i["acc"]), gyro=tuple(i["gyro"])),
                       x_ref=i["x_cmd"], v_cmd=i["v_cmd"], psi_cmd=i["psi_cmd"],
                       yaw_rate_cmd=i["yaw_rate_cmd"], v_bus=i["v_bus"], arm=bool(i["arm"]))
        e = out.estimate
        rows.append({"out": {
            "u_l": out.u_l, "u_r": out.u_r, "duty_l": out.duty_l, "duty_r": out.duty_r,
            "e_gamma": out.e_gamma, "theta": e.theta, "gamma_dot": e.gamma_dot,
            "theta_dot": e.theta_dot, "e_psi": out.e_psi, "u_sum": out.u_sum,
            "u_unsat": out.u_unsat, "u_delta": out.u_delta, "x_I": out.x_I,
            "x_yaw": out.x_yaw_counts, "v_lim": out.v_lim, "saturated": int(out.saturated),
            "mode": out.mode, "fault": out.fault}})
    return rows


@pytest.mark.parametrize("robot", ["lab", "balboa"])
def test_cycles_per_step_on_the_32u4(exported, exported_balboa, tmp_path, robot):
    """simavr counts cycles exactly (deterministic, not a timing measurement): balancing in
    place, with all four set-point ramps live, with every command changing at every sample,
    and over a seeded campaign of random plausible inputs (tools/firmware.py
    random_campaign: tilts, rates and accelerations with noise, encoders moving, the bus
    voltage over the battery range, commands held, stepped and moved, saturation), an armed
    step takes at most fw.BUDGET_CYCLES (7,500 at 16 MHz, issue 25), at most 1/8 of the
    sample period, and at most the preset's [timing] controller_cycles, so that the latency
    the verdict is reached with covers the real step.  The campaign's outputs are the
    Python controller's, sample by sample (the same tolerances as the test vectors)."""
    _need("avr-gcc", "simavr")
    from balbot_cli.design.designfile import resolve_controller
    from balbot_cli.firmware.bundle import export_bundle
    from balbot_cli.firmware.vectors import firmware_controller_config
    from balbot_cli.robot.params import load_params

    src = exported if robot == "lab" else exported_balboa
    for f in ("balbot_gains.h", "balbot_controller.h", "balbot_controller.c"):
        (tmp_path / f).write_text((src / f).read_text())
    still = fw.bench(tmp_path, still=True)
    moving = fw.bench(tmp_path)
    joystick = fw.bench(tmp_path, joystick=True)
    assert still["samples"] == moving["samples"] == joystick["samples"] == 300
    (segment,) = fw.random_campaign(tmp_path, 300)
    rows = fw.run_campaign_segment(tmp_path, segment, outputs=True)
    armed = [r["cycles"] for r in rows if r["mode"] == 2]
    assert len(armed) >= 300  # armed from the end of the arming run on, never fell
    assert sum(r["saturated"] for r in rows) > 0  # the campaign reaches the voltage limit

    params = load_params(None if robot == "lab" else BALBOA)
    design, filt = resolve_controller(params)
    bundle = export_bundle(design, filt)
    cfg = firmware_controller_config(design, filt, bundle)
    compare_outputs(rows, {"samples": _campaign_expected(cfg, segment),
                    "tolerance": {"angle_rad": 1e-4}}, bundle.v_max)

    stated = params.robot.timing.controller_cycles
    ts_us = round(params.robot.design.ts * 1e6)
    assert fw.target_cycles(tmp_path) == ts_us * 16 // 8
    budget = min(fw.BUDGET_CYCLES, fw.target_cycles(tmp_path), stated)
    for r in (still, moving, joystick):
        assert r["worst"] <= budget, (r, budget)
    assert max(armed) <= budget, (max(armed), budget)
    assert len({still["mean"], moving["mean"], joystick["mean"]}) == 3  # different paths


# ----------------------------------------------------------------------------- JSON
def _validate(value, schema: dict, path: str = "$") -> None:
    """The subset of JSON Schema that ``balbot schema --export`` uses (no library here)."""
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else types
        py = {"object": dict, "array": list, "string": str, "null": type(None),
              "integer": int, "number": (int, float)}
        ok = any(isinstance(value, py[t]) and not (t in ("integer", "number")
                                                    and isinstance(value, bool))
                 for t in types)
        assert ok, f"{path}: {type(value).__name__} is not {types}"
    if "const" in schema:
        assert value == schema["const"], path
    for key in schema.get("required", []):
        assert key in value, f"{path}: missing {key}"
    for key, sub in schema.get("properties", {}).items():
        if isinstance(value, dict) and key in value:
            _validate(value[key], sub, f"{path}.{key}")
    if isinstance(value, list):
        if "minItems" in schema:
            assert schema["minItems"] <= len(value) <= schema["maxItems"], path
        for i, item in enumerate(value[:50]):
            _validate(item, schema.get("items", {}), f"{path}[{i}]")


def test_json_export_follows_its_schema(capsys):
    import json

    assert main(["schema", "--export"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert main(["export-gains", "--format", "json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    _validate(doc, schema)
    assert doc["schema_version"] == 4 and doc["rate_hz"] * doc["ts_us"] == 1_000_000
    assert len(doc["test_vectors"]["samples"]) > 300
    # the kinematics constants are the encoder geometry, written out independently
    cpr_rad = doc["encoder"]["counts_per_rev"] * doc["gear_ratio"] / (2 * math.pi)
    assert doc["kinematics"]["half_rad_per_count"] == pytest.approx(0.5 / cpr_rad, rel=1e-12)
    with pytest.raises(AssertionError):
        _validate({"schema_version": 1}, schema)  # the validator can fail


def _c_step_body(folder: Path) -> str:
    """The code of balbot_step (and every helper it calls), comments and strings removed."""
    src = (folder / "balbot_controller.c").read_text()
    src = re.sub(r"/\*.*?\*/", " ", src, flags=re.S)
    src = re.sub(r"//[^\n]*", " ", src)
    src = re.sub(r'"(\\.|[^"\\])*"', '""', src)
    return src[src.index("#endif", src.index("BALBOT_ABI_VERSION")):]


def test_no_division_or_modulo_in_the_controller(exported):
    """The step and its helpers (everything after the ABI check) have no '/' or '%'."""
    body = _c_step_body(exported)
    assert "balbot_step" in body and "balbot_duty" in body
    assert "/" not in body and "%" not in body
    assert "atan2" not in body and "double" not in body
    with pytest.raises(AssertionError):  # the check can fail
        assert "/" not in body.replace("balbot_step", "a / b")


def _static_acc(theta: np.ndarray, g: float, e_x: float = 0.0, e_z: float = 0.0):
    """Body-axis specific force of a still sensor tilted by theta, axis gains 1 + e."""
    return -g * (1 + e_x) * np.sin(theta), g * (1 + e_z) * np.cos(theta)


def test_fast_tilt_is_within_theta5_over_30_of_atan2():
    """|s (4 - c) / 3 - theta| <= theta^5 / 30 up to 90 deg (the alternating series
    theta - theta^5/30 + theta^7/252 - ..., oracle: sympy's series and math.atan2), and the
    bound is tight to the next term."""
    import sympy as sp

    from balbot_cli.firmware.controller import fast_tilt, tilt_error_bound

    t = sp.symbols("t")
    series = sp.series(sp.sin(t) * (4 - sp.cos(t)) / 3, t, 0, 9).removeO()
    assert sp.expand(series - (t - t ** 5 / 30 + t ** 7 / 252)) == 0
    g = 9.81
    for th in np.linspace(-math.pi / 2, math.pi / 2, 20001):
        fx, fz = _static_acc(th, g)
        exact = math.atan2(-fx, fz)
        err = abs(fast_tilt(fx, fz, g) - exact)
        assert err <= abs(exact) ** 5 / 30 + 1e-15, th
        assert err >= abs(exact) ** 5 / 30 - abs(exact) ** 7 / 252 - 1e-15, th
        assert tilt_error_bound(exact) == pytest.approx(abs(exact) ** 5 / 30, rel=1e-12)
    # the figures the header and README state
    for deg, at_most in ((20, 0.01), (30, 0.073), (34.4, 0.15)):
        fx, fz = _static_acc(math.radians(deg), g)
        assert math.degrees(abs(fast_tilt(fx, fz, g) - math.radians(deg))) <= at_most


def test_fast_tilt_scale_error_bound_and_monotonic_to_180_deg():
    """Accelerometer gains 1 + e_x, 1 + e_z: within tilt_error_bound (series bound plus the
    exact scale term); a common 3 % is 2/3 of 3 % of theta; the reading rises monotonically
    up to 180 deg, so the fall cut-off trips and an upside-down robot never reads upright."""
    from balbot_cli.firmware.controller import FirmwareConfig, fast_tilt, tilt_error_bound

    g = 9.81
    th = np.linspace(-math.pi / 2, math.pi / 2, 4001)
    for e_x, e_z in ((0.03, 0.0), (0.0, 0.03), (-0.03, 0.03), (0.03, 0.03), (-0.05, -0.02)):
        fx, fz = _static_acc(th, g, e_x, e_z)
        got = np.array([fast_tilt(a, b, g) for a, b in zip(fx, fz, strict=True)])
        bound = np.array([tilt_error_bound(t, e_x, e_z) for t in th])
        assert (np.abs(got - th) <= bound + 1e-12).all(), (e_x, e_z)
    fx, fz = _static_acc(math.radians(5), g, 0.03, 0.0)
    assert math.degrees(fast_tilt(fx, fz, g)) - 5 == pytest.approx(0.15, abs=0.01)
    fx, fz = _static_acc(math.radians(5), g, 0.03, 0.03)
    assert math.degrees(fast_tilt(fx, fz, g)) - 5 == pytest.approx(2 / 3 * 0.15, abs=0.01)
    full = np.linspace(0.0, math.pi, 20001)
    fx, fz = _static_acc(full, g)
    reading = np.array([fast_tilt(a, b, g) for a, b in zip(fx, fz, strict=True)])
    assert (np.diff(reading) > 0).all()
    fwc = FirmwareConfig.for_robot(11.1)
    trips = full[reading > fwc.fall_limit]
    assert trips[0] <= fwc.fall_limit + tilt_error_bound(fwc.fall_limit) * 1.01
    assert trips[-1] == full[-1] and reading[-1] == pytest.approx(5 / 3)
    assert abs(fast_tilt(0.0, -g, g)) == pytest.approx(5 / 3)  # upside down: never armed


def test_c_tilt_equals_python_over_the_whole_circle(tmp_path, exported):
    """The C's accelerometer tilt against the Python fast_tilt from -178 to 178 deg (both
    branches): a still sensor after balbot_init at that angle, so the filter's output is the
    accelerometer tilt itself (disarmed: the estimator runs, the motors do not)."""
    _need("gcc")
    from balbot_cli.firmware.controller import fast_tilt

    for f in ("balbot_gains.h", "balbot_controller.h", "balbot_controller.c"):
        (tmp_path / f).write_text((exported / f).read_text())
    exe = fw.build_host(tmp_path)
    g = 9.81  # the lab robot's [robot] gravity
    for th in np.linspace(-3.1, 3.1, 63):
        fx, fz = (fw_f32(v) for v in _static_acc(th, g))
        drv = fw.Driver(exe, fw_f32(float(fast_tilt(fx, fz, g))))
        acc = [0.0, 0.0, 0.0]
        acc[0], acc[2] = fx, fz  # the lab robot's IMU is aligned with the body
        o = drv.step(0, 0, acc, [0.0, 0.0, 0.0], arm=0)
        drv.close()
        # at rest with theta0 = theta_acc the filter's output is theta_acc itself
        assert o["theta"] == pytest.approx(fast_tilt(fx, fz, g), rel=1e-6, abs=1e-6), th
