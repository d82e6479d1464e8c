"""The sketch's life cycle in simavr, and the wiring mistakes firmware in the loop must catch.

Life cycle (Balance.ino): power-up -> calibrating (0.5 s of gyro readings at rest; motion
restarts it) -> waiting upright -> balancing; a fall -> fallen (motors off 1 s) -> waiting
-> balancing once set upright; an IMU that stops answering -> imu-fault -> re-initialised
(its set-up written again) -> calibrating; a low battery (the divider's ADC input) ->
low-battery -> waiting once it recovers; button A -> disarmed -> (again) calibrating.  The
robot is held by the test (the plant does not move) and moved by hand where a transition
needs it; the oracle is the sketch's documented state machine and timings.

Mutations: four wiring/scale mistakes made to the exported files (a flipped encoder sign,
swapped PWM channels, a doubled accelerometer LSB, a flipped IMU axis) must each make
``verify --engine simavr`` fail on the lab robot: the robot falls, never balances, or leaves
the issue's 0.2 deg / 2 mm agreement.
"""

from __future__ import annotations

import math
import re

import pytest
from filtests import BALBOA, build, life_states, need_toolchain, seed

from balbot_cli.robot.params import load_params
from balbot_cli.sim.fil.loop import ADC_CHANNEL, FilScenario


@pytest.fixture(scope="module")
def balboa(tmp_path_factory):
    need_toolchain()
    return build(tmp_path_factory.mktemp("fil-balboa"), BALBOA)


def _tilt_profile(t: float) -> tuple[float, float]:
    """Picked up at 2.0 s and tipped over to 1 rad in 0.2 s (the fall), held there, set
    upright again from 4.0 s to 4.3 s; the robot otherwise held upright and still."""
    if t < 2.0:
        return 0.0, 0.0
    if t < 2.2:
        return (t - 2.0) / 0.2, 1.0 / 0.2
    if t < 4.0:
        return 1.0, 0.0
    if t < 4.3:
        return 1.0 - (t - 4.0) / 0.3, -1.0 / 0.3
    return 0.0, 0.0


def _at(run, state: str, after: float = 0.0) -> float:
    """Chip time at which the sketch entered ``state`` (the first time after ``after``)."""
    return next(t for t, s in run.life if s == state and t >= after)


def test_life_cycle_transitions_in_simavr(balboa):
    b = balboa
    volt = 1000.0 / float(b.robot.battery.divider)
    adc = ADC_CHANNEL[str(b.robot.battery.sense)]
    cutoff = float(b.robot.battery.cutoff)

    def hands(board, plant):
        plant.profile = _tilt_profile

    events = [
        (0.0, hands),
        (5.5, lambda board, plant: board.imu_present(False)),   # the connector comes loose
        (5.6, lambda board, plant: board.imu_present(True)),
        (7.5, lambda board, plant: board.set_adc(adc, (cutoff - 0.5) * volt)),  # flat battery
        (9.0, lambda board, plant: board.set_adc(adc, 7.2 * volt)),           # a fresh one
        (11.0, lambda board, plant: board.drive_pin("B", 3, 0)),  # button A (PB3) pressed
        (11.1, lambda board, plant: board.drive_pin("B", 3, 1)),
        (11.5, lambda board, plant: board.drive_pin("B", 3, 0)),  # and again
        (11.6, lambda board, plant: board.drive_pin("B", 3, 1)),
    ]
    run = b.run(FilScenario(release=False, boot_limit=13.0), events=events, name="life")
    ts = b.ts
    assert life_states(run) == [
        "disarmed", "calibrating", "waiting", "balancing",       # power-up, held upright
        "fallen", "waiting", "balancing",                         # tipped over, set upright
        "imu-fault", "calibrating", "waiting", "balancing",       # bus lost and back
        "low-battery", "waiting", "balancing",                    # battery
        "disarmed", "calibrating", "waiting", "balancing"], run.life  # button A twice
    slack = 3 * ts + 2e-3  # a state change is seen at the next steps (and 1 ms chunks)
    assert _at(run, "waiting") - _at(run, "calibrating") == pytest.approx(0.5, abs=slack)
    # fallen: the tilt estimate passes the 0.6 rad limit within a few steps of the push
    assert 2.0 < _at(run, "fallen") < 2.2 + 0.1
    assert _at(run, "waiting", 2.0) - _at(run, "fallen") == pytest.approx(1.0, abs=slack)
    # balancing again only once set upright (4.3 s) and settled (BALBOT_ARM_SAMPLES)
    assert 4.3 < _at(run, "balancing", 2.0) < 4.3 + 1.0
    # the IMU: 3 failed reads, then re-initialised with the same set-up as at power-up
    assert 5.5 < _at(run, "imu-fault") < 5.5 + 4 * ts + 2e-3
    first = [(r, v) for r, v, t in run.imu_writes if t < 1.0]
    again = [(r, v) for r, v, t in run.imu_writes if t > 5.5]
    assert first == again and len(first) == 3, run.imu_writes
    assert _at(run, "calibrating", 5.5) > 5.6
    # the battery: below the cut-off for 1 s (and the filter's few samples) stops it
    assert _at(run, "low-battery") - 7.5 == pytest.approx(1.0, abs=0.1)
    assert _at(run, "waiting", 9.0) - 9.0 == pytest.approx(1.0, abs=0.1)
    # button A: a press (debounced over 3 samples) disarms, the next one arms
    assert 11.0 < _at(run, "disarmed", 10.0) < 11.0 + 4 * ts + 2e-3
    assert 11.5 < _at(run, "calibrating", 11.0) < 11.5 + 4 * ts + 2e-3


def test_motion_during_calibration_restarts_it(balboa):
    """The robot rocked (0.2 rad/s, well above the 2 deg/s spread allowed) from 0.1 s to
    0.8 s of a 0.5 s calibration: the offset is taken from 0.5 s at rest after the rocking."""
    def rock(t: float) -> tuple[float, float]:
        if 0.1 <= t < 0.8:
            w = 0.2 * math.sin(2 * math.pi * 2.0 * (t - 0.1))
            return 0.0, w
        return 0.0, 0.0

    run = balboa.run(FilScenario(release=False, boot_limit=2.0),
                     events=[(0.0, lambda board, plant: setattr(plant, "profile", rock))],
                     name="rock")
    t_wait = _at(run, "waiting")
    assert t_wait >= 0.8 + 0.5 - 2 * balboa.ts, run.life


def test_a_wrong_imu_keeps_the_motors_off(tmp_path, balboa):
    """An IMU answering WHO_AM_I with another chip's value: the sketch stays in imu-fault
    (retrying the set-up) and never drives a motor."""
    need_toolchain()
    b = build(seed(tmp_path, balboa), BALBOA, edit=lambda f: {
        k: (v.replace("who != 0x69", "who != 0x6A") if k.endswith("balbot_imu.h") else v)
        for k, v in f.items()})
    run = b.run(FilScenario(release=False, boot_limit=1.5), name="whoami")
    assert life_states(run) == ["disarmed", "imu-fault"], run.life
    assert run.imu_writes == ()


# ----------------------------------------------------------------------------- mutations
def _sub(pattern: str, repl: str, count: int = 1):
    def edit(text: str) -> str:
        new, n = re.subn(pattern, repl, text)
        assert n == count, (pattern, n)
        return new
    return edit


def _swap_pwm(text: str) -> str:
    old = ("    OCR1B = duty_code(duty_l); /* pin 10, left; no ISR uses the 16-bit TEMP"
           " register */\n    OCR1A = duty_code(duty_r); /* pin 9, right */")
    assert text.count(old) == 1
    return text.replace(old, "    OCR1B = duty_code(duty_r);\n    OCR1A = duty_code(duty_l);")


#: (file, change, the scenario that shows it: left and right get the same duty in the tilt
#: recovery, so swapped channels show only in a turn)
MUTATIONS = {
    "encoder_sign_flipped": ("examples/Balance/Balance.ino",
                             _sub(r"#define ENC_(LEFT|RIGHT)_SIGN 1\b", r"#define ENC_\1_SIGN -1",
                                  2), "tilt"),
    "pwm_channels_swapped": ("examples/Balance/Balance.ino", _swap_pwm, "turn"),
    "accelerometer_lsb_doubled": ("examples/Balance/balbot_imu.h",
                                  _sub(r"#define BALBOT_IMU_ACC_LSB (\S+)f",
                                       r"#define BALBOT_IMU_ACC_LSB (2.0f * \1f)"), "tilt"),
    "imu_axis_flipped": ("src/balbot_gains.h",
                         _sub(r"#define BALBOT_IMU_BODY_X_SIGN 1\.0f",
                              "#define BALBOT_IMU_BODY_X_SIGN -1.0f"), "tilt"),
}


@pytest.mark.parametrize("mutation", list(MUTATIONS))
def test_firmware_in_the_loop_catches_a_wiring_mistake(mutation, tmp_path, balboa):
    """The lab robot's tilt recovery with one mistake in the exported files: it must not
    pass as a balancing robot in agreement with balbot's simulator (it falls, never arms,
    or leaves 0.2 deg / 2 mm); the same run without the mistake passes (test_fil.py).  The
    work folder starts with the module's Arduino core and harness (`seed`): only the
    mutated sketch is compiled."""
    need_toolchain()
    seed(tmp_path, balboa)
    from balbot_cli.sim.fil.run import FilOptions, run_fil_verify

    name, change, scenario = MUTATIONS[mutation]

    def edit(files: dict) -> dict:
        files[name] = change(files[name])
        return files

    res = run_fil_verify(load_params(None), opts=FilOptions(scenarios=(scenario,), t_end=1.5),
                         workdir=tmp_path, edit=edit)
    s = res.scenarios[0]
    a = s.agreement
    passed = (not s.fil.fell and s.fil.released_at is not None
              and a.theta_max <= math.radians(0.2) and a.position_max <= 2e-3
              and a.psi_max <= math.radians(1.0))
    assert not passed, (mutation, s.fil.life, math.degrees(a.theta_max), a.position_max)
