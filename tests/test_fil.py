"""Firmware in the loop (``balbot verify --engine simavr``): the sketch as the Arduino IDE
builds it for the 32U4, on simavr's ATmega32U4 against balbot's plant.

Oracles: Pololu's documented encoder rule (Balboa32U4Encoders: each edge adds
``(last A ^ new B) - (new A ^ last B)``, A = XOR ^ B, positive forward), transcribed here
independently of the harness and the sketch; balbot's nonlinear simulator run on the same
robot, design, latency and sensor noise (the issue's tolerances on the lab robot: tilt within
0.2 deg, position within 2 mm); the datasheet register values of the IMU chips.
"""

from __future__ import annotations

import math

import pytest
from filtests import BALBOA, build, need_toolchain, seed

from balbot_cli import api
from balbot_cli.firmware.telemetry import InfoFrame, SampleFrame, decode_stream
from balbot_cli.robot.params import load_params
from balbot_cli.sim.fil.board import Board

PRESETS = pytest.mark.parametrize("path", [None, BALBOA], ids=["lab", "balboa"])
ROOT_PARAMS = BALBOA.parent
#: ATmega32U4 data-space addresses of the encoder pins' input registers (datasheet)
PINB, PINE, PINF = 0x23, 0x2C, 0x2F


def _pololu_step(last: tuple[int, int], new: tuple[int, int]) -> int:
    """Pololu's Balboa32U4Encoders update for one pin change: (A, B) before and after."""
    (la, lb), (na, nb) = last, new
    return (la ^ nb) - (na ^ lb)


@pytest.fixture(scope="module")
def lab_built(tmp_path_factory):
    need_toolchain()
    return build(tmp_path_factory.mktemp("fil-lab"), None)


def test_forward_edges_count_up_by_pololus_rule(lab_built):
    """The harness's edges for a wheel turning forward, read back from the pins the firmware
    reads (left: XOR on PB4, B on PE2; right: XOR on PE6, B on PF0), each count +1 by
    Pololu's rule, -1 backwards; and the firmware's counters equal Pololu's count."""
    b = lab_built
    a_l, a_r = b.symbols["enc_left_count"][0], b.symbols["enc_right_count"][0]
    with Board(b.harness, b.firmware.image, int(b.robot.imu.address), b.work / "enc") as bd:
        bd.watch([a_l + i for i in range(4)] + [a_r + i for i in range(4)] + [PINB, PINE, PINF])
        cycle = 16_000 * 300  # boot (the encoders are set up in setup())
        rep = bd.run_until(cycle)

        def pins(w):
            xl, bl = (w[8] >> 4) & 1, (w[9] >> 2) & 1
            xr, br = (w[9] >> 6) & 1, w[10] & 1
            return (xl ^ bl, bl), (xr ^ br, br)

        last = pins(rep.watched)
        pol = [0, 0]
        steps = [(k, -k) for k in range(1, 41)] + [(40 - k, -40 + k) for k in range(1, 61)]
        for left, right in steps:
            bd.set_encoders(left, right)
            cycle += 16_000
            rep = bd.run_until(cycle)
            now = pins(rep.watched)
            d = [_pololu_step(last[i], now[i]) for i in range(2)]
            assert d == [1 if left > pol[0] else -1, 1 if right > pol[1] else -1], (left, d)
            pol = [pol[0] + d[0], pol[1] + d[1]]
            last = now
            w = bytes(rep.watched)
            fw = (int.from_bytes(w[0:4], "little", signed=True),
                  int.from_bytes(w[4:8], "little", signed=True))
            assert fw == (pol[0], pol[1]) == (left, right)


@PRESETS
def test_the_flashed_sketch_balances_and_agrees_with_simulate(path, tmp_path, lab_built):
    """Tilt, step and turn through the whole firmware (power-up, gyro calibration, arming
    when upright, balancing), against balbot's simulator with the sensor timing as on the
    chip (the IMU's reading its data age and filter delay old, the encoders read at the tick).
    The lab robot well within the issue's 0.2 deg and 2 mm (measured 0.023 deg, 0.13 mm).
    The Balboa's LSM6DS33 outputs at 208 Hz against the 200 Hz loop: the age of the sample
    each step reads sweeps 0..4.8 ms every 125 ms, which the simulator's mean age does not
    model, so it agrees more loosely (measured 0.55 deg, 0.8 mm)."""
    need_toolchain()
    params = load_params(path)
    # the work folder holds the module's Arduino core and harness: only the sketch is built
    res = api.verify_firmware(params, t_end=1.5, workdir=seed(tmp_path, lab_built))
    ts = res.ts
    lab = path is None
    for s in res.scenarios:
        a = s.agreement
        assert not s.fil.fell and not s.balbot.fell, s.name
        assert [st for _, st in s.fil.life] == ["disarmed", "calibrating", "waiting",
                                                "balancing"], s.fil.life
        calibrating = s.fil.life[2][0] - s.fil.life[1][0]
        assert calibrating == pytest.approx(0.5, abs=2 * ts + 2e-3), s.fil.life  # CAL_SAMPLES
        assert a.samples >= int(1.5 / ts), a.samples
        theta_tol, pos_tol = (math.radians(0.1), 0.5e-3) if lab else (math.radians(0.75), 1e-3)
        assert a.theta_max <= theta_tol, (s.name, math.degrees(a.theta_max))
        assert a.position_max <= pos_tol, (s.name, a.position_max)
        assert s.overruns == 0 and s.fil.resets == 0
        # the whole step, tick to duties, within the period (in cycles at 16 MHz)
        assert s.cycles_max is not None and 0 < s.cycles_max < ts * 16e6 * 0.5, s.cycles_max
    final = {s.name: s for s in res.scenarios}
    step, turn = final["step"], final["turn"]
    assert 0.09 <= max(step.fil.position) <= 0.2  # the 0.1 m command was taken and moved it
    assert 70.0 <= math.degrees(turn.fil.psi[-1]) <= 100.0  # turning to the 90 deg command
    assert turn.agreement.psi_max <= math.radians(0.2)


def test_telemetry_on_the_simavr_uart(lab_built):
    """The sketch's frames on USART1 decode with no CRC error and no gap: one sample frame
    per step with the life-cycle state, the raw IMU codes at the chip's scale and the duties
    the PWM registers carry; info frames once a second with the scales of the driver."""
    from balbot_cli.firmware.imu_chips import chip_config
    from balbot_cli.sim.fil.loop import FilScenario

    b = lab_built
    run = b.run(FilScenario(theta0=math.radians(3), t_end=1.0), name="tel")
    frames, stats = decode_stream(run.uart)
    samples = [f for f in frames if isinstance(f, SampleFrame)]
    infos = [f for f in frames if isinstance(f, InfoFrame)]
    assert stats.crc_errors == 0 and stats.seq_gaps == 0 and stats.dropped_bytes == 0, stats
    chip = chip_config(b.robot.imu)
    assert len(infos) >= 2
    assert infos[0].ts_us == round(b.ts * 1e6) and infos[0].pwm_max == 255
    assert infos[0].acc_lsb == pytest.approx(chip.acc_lsb, rel=1e-7)
    assert infos[0].gyro_lsb == pytest.approx(chip.gyro_lsb, rel=1e-7)
    # about one frame a step from the first step on
    assert abs(len(samples) - run.chip_time / b.ts) <= 3, (len(samples), run.chip_time)
    assert [s.seq for s in samples] == list(range(samples[0].seq,
                                                  samples[0].seq + len(samples)))
    lives = [s.life for s in samples]
    assert lives[0] == 1 and lives[-1] == 3  # calibrating at first, balancing at the end
    upright = [s for s in samples if s.life == 1]
    g = [abs(v) * chip.acc_lsb for v in upright[0].acc_raw]
    assert max(g) == pytest.approx(9.80665 * math.cos(math.radians(3)), abs=0.1)
    assert all(s.duty_l == 0 and s.duty_r == 0 for s in samples if s.life != 3)
    assert any(s.duty_l != 0 for s in samples if s.life == 3)
    assert 0 < max(s.cycles for s in samples) < 160_000
    # the capture through `balbot log --replay`: the CSV's SI columns are raw x the scales
    from balbot_cli.cli.app import main

    cap, csv = b.work / "tel.bin", b.work / "tel.csv"
    cap.write_bytes(run.uart)
    assert main(["log", "--replay", str(cap), "-o", str(csv)]) == 0
    rows = csv.read_text().splitlines()
    head = rows[0].split(",")
    assert len(rows) == 1 + len(samples)
    last = dict(zip(head, rows[-1].split(","), strict=True))
    assert float(last["acc_z [m/s^2]"]) == pytest.approx(samples[-1].acc_raw[2] * chip.acc_lsb,
                                                         rel=1e-6, abs=1e-9)
    assert int(last["counts_left"]) == samples[-1].enc_left


def test_verify_engine_simavr_from_the_command_line(tmp_path, capsys):
    """`balbot verify --engine simavr` end to end (one short scenario, JSON), its --plot, and
    a parameter file without `[imu] chip` refused in one line naming the option and the key."""
    import json

    from balbot_cli.cli.app import main

    need_toolchain()
    plot = tmp_path / "fil.svg"
    assert main(["verify", "--engine", "simavr", "--scenario", "tilt", "--t-end", "0.5",
                 "--json", "--plot", str(plot)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["engine"] == "simavr" and out["firmware"]["imu_chip"] == "mpu6050"
    s = out["scenarios"][0]
    assert s["name"] == "tilt" and not s["firmware_fell"]
    assert [x["state"] for x in s["life"]][-1] == "balancing"
    assert s["agreement"]["theta"]["max"] < math.radians(0.1)
    assert plot.read_text().startswith("<?xml")
    text = (ROOT_PARAMS / "lab_robot.toml").read_text()
    nochip = tmp_path / "nochip.toml"
    nochip.write_text("\n".join(line for line in text.splitlines()
                                if not line.startswith(("chip =", "address ="))) + "\n")
    assert main(["verify", "--engine", "simavr", str(nochip)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("balbot: error: --engine: ")
    assert "[imu] chip" in err[0]


def test_the_firmwares_duties_are_the_control_laws_on_its_own_inputs(lab_built):
    """Every step of a firmware-in-the-loop run, replayed from its telemetry (raw IMU codes,
    encoder counts, the measured bus voltage) through the Python controller that the C is
    specified by: the duties the sketch applied equal the specification's, exactly, from
    power-up through arming and balancing.  The inputs are rebuilt as the sketch builds them
    (float32 raw x LSB, the gyro less its calibrated offset in 1/16 LSB, the battery as
    divider x 5 V x raw / 1024); the arm input is the life cycle's (0 while calibrating and
    in the step that ends the calibration)."""
    import numpy as np

    from balbot_cli.estimate.filters import Measurements
    from balbot_cli.firmware.config import controller_config
    from balbot_cli.firmware.controller import Controller
    from balbot_cli.firmware.imu_chips import chip_config
    from balbot_cli.sim.fil.loop import FilScenario
    from balbot_cli.sim.verify import as_exported

    b = lab_built
    run = b.run(FilScenario(theta0=math.radians(4), t_end=1.0), watch=("gyro_offset16",),
                name="replay")
    raw = run.watched["gyro_offset16"].to_bytes(12, "little")
    off = [int.from_bytes(raw[4 * i:4 * i + 4], "little", signed=True) for i in range(3)]
    samples = [f for f in decode_stream(run.uart)[0] if isinstance(f, SampleFrame)]
    chip = chip_config(b.robot.imu)
    f32 = np.float32
    acc_lsb, gyro_lsb16 = f32(chip.acc_lsb), f32(f32(chip.gyro_lsb) / f32(16))
    volt = f32(f32(5.0) / f32(1024.0) * f32(float(b.robot.battery.divider)))
    ctl = Controller(as_exported(b.design, controller_config(b.design, b.filt)))
    ctl.reset(0.0)
    applied = compared = 0
    prev = None
    for f in samples:
        arm = f.life in (2, 3) and prev != 1
        prev = f.life
        acc = tuple(float(f32(f32(r) * acc_lsb)) for r in f.acc_raw)
        gyro = tuple(float(f32(f32(r * 16 - o) * gyro_lsb16)) for r, o in zip(f.gyro_raw, off,
                                                                             strict=True))
        adc = round(f.v_bus_mv / 1000.0 / float(volt))  # the conversion the sketch read
        v_bus = float(f32(f32(adc) * volt)) if f.v_bus_mv else None
        o = ctl.step(Measurements(f.enc_left, f.enc_right, acc, gyro), 0.0, v_bus=v_bus,
                     arm=arm)
        spec = (o.duty_l, o.duty_r) if f.life == 3 else (0, 0)
        assert (f.duty_l, f.duty_r) == spec, (f.seq, f.life, (f.duty_l, f.duty_r), spec)
        compared += 1
        applied += f.life == 3 and f.duty_l != 0
    assert compared == len(samples) > 100 and applied > 50
