"""The firmware review's findings (issue 16 follow-up), each in the Python specification and
the exported C (host build): the bus-voltage reciprocal from any step inside the accepted
window, duties within the PWM range with the sign of the voltage, the accelerometer tilt
bounded under a shock, no arming on a side or upside down and a cut-off when an armed robot
tips onto its side, a position error that saturates monotonically far from the target, and
the limits that follow the parameter file.

Oracles: the true reciprocal ``PWM_MAX / v_bus``, the clamp bounds in closed form, the
physical readings of a robot lying on its side or upside down, the geometry of the wheels.
"""

from __future__ import annotations

import math
import re
import struct

import numpy as np
import pytest
from conftest import assert_close
from fwtests import BALBOA, G, f32, fw, upright

from balbot_cli.cli.app import main
from balbot_cli.estimate.filters import Measurements
from balbot_cli.firmware.controller import (
    FAULT_FALL,
    MODE_ARMED,
    Controller,
    duty_code,
    fast_tilt,
)


def _meas(acc, gyro, el: int = 0, er: int = 0) -> Measurements:
    return Measurements(enc_left=el, enc_right=er, acc=tuple(acc), gyro=tuple(gyro))


# ----------------------------------------------------------------------------- 1. Newton
def _joystick(k: int) -> dict:
    """Every set-point command at a new value at every sample, never an earlier one
    (float32-exact values; the position command 62 mm: duties of tens of codes)."""
    j = k * 2.0 ** -16
    return {"x_ref": 2.0 ** -4 + j, "v_cmd": 2.0 ** -9 - j, "psi_cmd": 2.0 ** -7 + j,
            "yaw_rate_cmd": -(2.0 ** -7) - j}


def _newton_after_step(cfg, v0: float, v1: float, n: int = 24, cmds=None) -> list[float]:
    """Relative error of the Python controller's reciprocal (scale v / PWM_MAX - 1) per
    sample after the bus steps from v0 (converged) to v1; ``cmds(k)``: the set-point
    commands at sample k (default none)."""
    ctl = Controller(cfg)
    ctl.reset(0.0)
    cmds = cmds or (lambda k: {})
    for k in range(80):  # converge at v0 (and arm: the firmware's path is the same)
        ctl.step(_meas(*upright(k)), v_bus=f32(v0), **cmds(k))
    assert ctl.mode == MODE_ARMED
    assert abs(ctl.scale * v0 / cfg.max_code - 1.0) < 1e-6
    errs = []
    for k in range(80, 80 + n):
        ctl.step(_meas(*upright(k)), v_bus=f32(v1), **cmds(k))
        errs.append(ctl.scale * f32(v1) / cfg.max_code - 1.0)
    return errs


def _bus_pairs(fwc) -> list[tuple[float, float]]:
    lo, hi = fwc.v_bus_min, fwc.v_bus_max
    rng = np.random.default_rng(3)
    pairs = [(lo * 1.0001, hi * 0.9999), (hi * 0.9999, lo * 1.0001), (6.7, 14.0), (14.0, 6.7)]
    return pairs + [tuple(rng.uniform(lo, hi, 2)) for _ in range(40)]


def test_newton_converges_from_every_step_inside_the_window(lab_fw):
    """From any converged v0 to any v1 in [v_bus_min, v_bus_max] (ratios up to 2.33, where
    e (2 - e) alone diverges), the reciprocal stays positive and bounded and is within 1e-3
    of the true PWM_MAX / v1 after 20 samples when no command is converted (5 Newton steps
    of 4 samples): the bound the header states for that case."""
    cfg, _ = lab_fw
    fwc = cfg.firmware
    lo, hi = fwc.v_bus_min, fwc.v_bus_max
    for v0, v1 in _bus_pairs(fwc):
        errs = np.array(_newton_after_step(cfg, v0, v1))
        scale = (errs + 1.0) * cfg.max_code / f32(v1)
        assert (scale >= cfg.max_code / hi * (1 - 1e-6)).all(), (v0, v1)
        assert (scale <= cfg.max_code / lo * (1 + 1e-6)).all(), (v0, v1)
        assert (np.abs(errs[19:]) < 1e-3).all(), (v0, v1, errs)


def test_newton_converges_within_40_samples_with_every_command_changing(lab_fw):
    """The schedule changed (a command conversion postpones the Newton quarter due, so a
    step takes up to 8 samples): with every command at a new value at every sample the
    reciprocal is within 1e-3 of the true PWM_MAX / v1 after 40 samples (5 steps of 8), the
    header's worst case, bounded as before; and that case really is slower (some step is
    still off by 1e-3 after the 20 samples that bound it without conversions)."""
    cfg, _ = lab_fw
    fwc = cfg.firmware
    lo, hi = fwc.v_bus_min, fwc.v_bus_max
    late = 0
    for v0, v1 in _bus_pairs(fwc):
        errs = np.array(_newton_after_step(cfg, v0, v1, n=48, cmds=_joystick))
        scale = (errs + 1.0) * cfg.max_code / f32(v1)
        assert (scale >= cfg.max_code / hi * (1 - 1e-6)).all(), (v0, v1)
        assert (scale <= cfg.max_code / lo * (1 + 1e-6)).all(), (v0, v1)
        assert (np.abs(errs[39:]) < 1e-3).all(), (v0, v1, errs)
        late += abs(errs[19]) >= 1e-3
    assert late > 0


_STORED = (("fwd_q", "rate_cmd"), ("fwd_q", "off_cmd"), ("yaw_q", "rate_cmd"),
           ("yaw_q", "off_cmd"))
_INPUT = ("v_cmd", "x_ref", "yaw_rate_cmd", "psi_cmd")  # in slot order


def _schedule(cfg, cmds, v_bus: float, n: int = 160):
    """Per armed sample of the Python controller: the slots whose command was converted, whether
    a Newton quarter ran (its stage advanced), and per slot whether a changed command was
    still waiting after the sample (the input differs from the value last taken)."""
    ctl = Controller(cfg)
    ctl.reset(0.0)
    for k in range(80):
        ctl.step(_meas(*upright(k)), v_bus=f32(v_bus))
    assert ctl.mode == MODE_ARMED
    rows = []
    for k in range(80, 80 + n):
        before = [getattr(getattr(ctl, sp), a) for sp, a in _STORED]
        stage = ctl.newton_stage
        c = cmds(k)
        ctl.step(_meas(*upright(k)), v_bus=f32(v_bus), **c)
        after = [getattr(getattr(ctl, sp), a) for sp, a in _STORED]
        conv = [i for i in range(4) if after[i] != before[i]]
        pending = [c.get(_INPUT[i], 0.0) != after[i] for i in range(4)]
        rows.append((conv, ctl.newton_stage != stage, pending))
    assert ctl.mode == MODE_ARMED
    return rows


def _longest_wait(rows, i: int) -> int:
    """The most samples in a row that a changed command ``i`` waited (pending after each)."""
    best = run = 0
    for _, _, pending in rows:
        run = run + 1 if pending[i] else 0
        best = max(best, run)
    return best


def _random_cmds(seed: int):
    rng = np.random.default_rng(seed)
    vals = dict.fromkeys(_INPUT, 0.0)

    def cmds(k: int) -> dict:
        for key in _INPUT:
            if rng.random() < 0.5:
                vals[key] = float(rng.integers(-64, 64)) * 2.0 ** -10
        return dict(vals)
    return cmds


def test_a_command_conversion_and_a_newton_quarter_never_share_a_sample(lab_fw):
    """The schedule rule, observed on the Python specification's state (oracle: the rule
    itself).  With a measured bus: no sample converts a command and runs a Newton quarter,
    none converts two commands, no two samples in a row go without a quarter (a step takes
    at most 8 samples).  Every command changing at every sample: quarters and conversions
    alternate (a step takes exactly 8 samples) and a change waits exactly 7 samples at most
    (was 3); only v_cmd changing: the slot period stays 4 (a change waits 3), 3 quarters in
    4 samples; random changes: the same bounds.  Without a measured bus there is no quarter
    to postpone: every look at a changed command converts (waits at most 3)."""
    cfg, _ = lab_fw
    v = 11.1

    def only_v(k: int) -> dict:
        return {"v_cmd": _joystick(k)["v_cmd"]}

    for name, cmds in (("all", _joystick), ("v", only_v), ("random", _random_cmds(5))):
        rows = _schedule(cfg, cmds, v)
        for k, (conv, quarter, _) in enumerate(rows):
            assert len(conv) <= 1 and not (conv and quarter), (name, k, conv)
            assert quarter or rows[k - 1][1] or k == 0, (name, k)  # never 2 samples without
        quarters = sum(q for _, q, _ in rows)
        waits = [_longest_wait(rows, i) for i in range(4)]
        if name == "all":
            assert quarters == len(rows) // 2
            assert all(bool(c) != q for c, q, _ in rows)
            assert waits == [7, 7, 7, 7]
        elif name == "v":
            assert quarters == len(rows) * 3 // 4
            assert waits[0] == 3
        else:
            assert max(waits) <= 7 and quarters >= len(rows) // 2
            assert any(not q for _, q, _ in rows)  # the rule was at work
    rows = _schedule(cfg, _joystick, 0.0)  # not measured: nominal scale, no quarter
    assert all(len(c) == 1 and not q for c, q, _ in rows)
    assert [_longest_wait(rows, i) for i in range(4)] == [3, 3, 3, 3]


def _c_against_python(exe, cfg, n: int = 260, k_step: int = 150):
    """The host C and the Python specification on the same inputs: a still upright robot,
    a measured bus at 1.38 x nominal stepping to 0.62 x at ``k_step`` (the window's worst
    ratio), every command at a new value at every sample from sample 70 (armed before)."""
    d = fw.Driver(exe, 0.0)
    ctl = Controller(cfg)
    ctl.reset(0.0)
    rows = []
    for k in range(n):
        acc, gyro = upright(k)
        vb = f32((1.38 if k < k_step else 0.62) * 11.1)
        c = _joystick(k) if k >= 70 else dict.fromkeys(_INPUT, 0.0)
        o = d.step(0, 0, acc, gyro, v_bus=vb, x_cmd=c["x_ref"], v_cmd=c["v_cmd"],
                   psi_cmd=c["psi_cmd"], yaw_rate_cmd=c["yaw_rate_cmd"])
        p = ctl.step(_meas(tuple(map(f32, acc)), tuple(map(f32, gyro))), v_bus=vb, **c)
        rows.append((o, p))
    d.close()
    return rows


def test_c_schedule_equals_python_with_every_command_changing_across_a_bus_step(host_exe,
                                                                                  lab_fw):
    """The C runs the same schedule as the specification (a conversion postpones the Newton
    quarter, a postponed quarter makes the next changed command wait): sample by sample
    the duties agree to 1 code (a float32 / float64 rounding boundary) and the position and
    heading errors (which show when each command was taken) to float32 tolerances, through
    the 2.2x bus step where a quarter run at the wrong sample moves the duty by several
    codes for ~30 samples."""
    cfg, _ = lab_fw
    rows = _c_against_python(host_exe, cfg)
    armed = [(o, p) for o, p in rows[60:]]
    assert all(o["mode"] == MODE_ARMED and p.mode == MODE_ARMED for o, p in armed)
    for k, (o, p) in enumerate(rows[60:], 60):
        assert abs(o["duty_l"] - p.duty_l) <= 1 and abs(o["duty_r"] - p.duty_r) <= 1, (
            k, o["duty_l"], p.duty_l, o["duty_r"], p.duty_r)
        assert_close(o["e_gamma"], p.e_gamma, rtol=0, atol=1e-5, what=f"e_gamma {k}")
        assert_close(o["e_psi"], p.e_psi, rtol=1e-4, atol=1e-2, what=f"e_psi {k}")
        assert_close(o["u_l"], p.u_l, rtol=0, atol=1e-4 * cfg.v_max, what=f"u_l {k}")
    # the check saw the scale at work: real duties after the step, commands moving
    after = [abs(p.duty_l) for _, p in rows[150:190]]
    assert min(after) > 20, after
    assert len({p.e_psi for _, p in rows[80:120]}) > 30


def test_newton_step_of_6_7_to_14_volts_and_back_in_the_c(host_exe, lab_fw):
    """The reviewer's case on the lab robot: 6.7 V -> 14.0 V at sample 120 and back at 180,
    armed with a small position command.  Before the fix the C gave 255 255 with fault 0,
    stuck.  Now every duty is within +-PWM_MAX with the sign of u, and 20 samples after each
    step the duty equals round(u PWM_MAX / v_bus) (the true reciprocal) to 1 code."""
    cfg, _ = lab_fw
    pmax = cfg.max_code
    d = fw.Driver(host_exe, 0.0)
    vb = 6.7
    rows = []
    for k in range(240):
        vb = 14.0 if 120 <= k < 180 else 6.7
        acc, gyro = upright(k)
        o = d.step(0, 0, acc, gyro, v_bus=vb, x_cmd=0.0 if k < 100 else 0.02)
        rows.append((k, vb, o))
    d.close()
    assert all(o["mode"] == MODE_ARMED for _, _, o in rows[60:])
    checked = 0
    for k, vb, o in rows:
        for side in ("l", "r"):
            duty, u = o["duty_" + side], o["u_" + side]
            assert abs(duty) <= pmax, (k, duty)
            assert duty == 0 or (duty > 0) == (u > 0), (k, duty, u)
            if k >= 80 and (k - 120) % 60 >= 20 or (k >= 80 and k < 120):
                assert abs(duty - u * pmax / f32(vb)) <= 1.0 + 1e-3 * abs(duty), (k, duty, u)
                checked += 1
    assert checked > 200
    assert max(abs(o["u_l"]) for _, _, o in rows[120:]) > 0.2  # the check saw real voltages


def test_c_duty_within_range_with_the_sign_of_u_over_random_bus_steps(host_exe, lab_fw):
    """Random bus steps inside the window every 1-15 samples, armed with a moving position
    command: |duty| <= PWM_MAX with the sign of u on every sample, no fault."""
    cfg, _ = lab_fw
    fwc = cfg.firmware
    rng = np.random.default_rng(11)
    d = fw.Driver(host_exe, 0.0)
    vb = 11.1
    left = 0
    for k in range(600):
        if left == 0:
            vb = float(rng.uniform(fwc.v_bus_min * 1.001, fwc.v_bus_max * 0.999))
            left = int(rng.integers(1, 16))
        left -= 1
        acc, gyro = upright(k)
        o = d.step(0, 0, acc, gyro, v_bus=vb, x_cmd=0.05 * math.sin(k / 40.0) if k > 60 else 0)
        assert o["fault"] == 0, k
        for side in ("l", "r"):
            duty, u = o["duty_" + side], o["u_" + side]
            assert abs(duty) <= cfg.max_code and (duty == 0 or (duty > 0) == (u > 0)), k
    d.close()


def test_duty_code_is_clipped_after_rounding_with_the_sign_of_u():
    """duty_code against round-half-away-from-zero of u s in closed form, clipped to
    +-max_code; a NaN voltage or a non-positive / NaN scale gives 0 (never a wrong sign)."""
    rng = np.random.default_rng(2)
    for _ in range(2000):
        u = float(rng.uniform(-30, 30))
        s = float(rng.uniform(0.1, 40))
        exact = math.copysign(min(math.floor(abs(u) * s + 0.5), 255), u)
        assert duty_code(u, s, 255) == int(exact)
    for s in (-23.0, -math.inf, math.nan):
        assert duty_code(3.0, s, 255) == 0 and duty_code(-3.0, s, 255) == 0
    assert duty_code(math.nan, 23.0, 255) == 0
    assert duty_code(1e30, 23.0, 255) == 255 and duty_code(-1e30, 23.0, 255) == -255


# ----------------------------------------------------------------------------- 2. tilt
def test_fast_tilt_is_bounded_for_any_plausible_reading():
    """|theta_acc| <= 5/3 rad over the whole accepted range (|f_i| <= 4 g), <= 1 rad for a
    horizontal shock with f_z = g; a still sensor is untouched (the theta^5/30 bound of
    test_firmware holds on the same function)."""
    f = np.linspace(-4 * G, 4 * G, 161)
    worst = max(abs(fast_tilt(a, b, G)) for a in f for b in f)
    assert worst <= 5 / 3 + 1e-12
    assert worst == pytest.approx(5 / 3, rel=1e-12)  # reached: upside down, f_z <= -g
    for fx in np.linspace(-4 * G, 4 * G, 81):
        assert abs(fast_tilt(fx, G, G)) <= 1.0 + 1e-12
    # atan2 of a 4 g shock is 1.33 rad; unclamped the polynomial read 4 rad
    assert fast_tilt(-4 * G, G, G) == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize("robot", ["lab", "balboa"])
def test_horizontal_shock_does_not_trip_the_fall_cut_off(host_exe, host_exe_balboa, robot):
    """The reviewer's spike: f_x = -3 g and -4 g (x 0.999, inside the accepted range) for 5
    samples with f_z = g on a robot at rest: before the fix the Balboa read 0.80 rad (past
    the 0.6 rad fall limit); now the tilt estimate stays below half the fall limit, bounded
    by the filter's response to a 1 rad input for 5 samples."""
    from balbot_cli.robot.params import load_params
    from balbot_cli.robot.sensors import to_sensor

    exe = host_exe if robot == "lab" else host_exe_balboa
    # body-frame readings in the sensor's own axes (the Balboa's chip x points up)
    mount = load_params(None if robot == "lab" else BALBOA).robot.imu.mounting
    for spike in (3.0, 4.0):
        d = fw.Driver(exe, 0.0)
        peak = 0.0
        for k in range(200):
            fx = -spike * G * 0.999 if 100 <= k < 105 else 0.0
            acc = [float(v) for v in to_sensor(mount, (fx, 0.02 * (-1) ** k, G))]
            o = d.step(0, 0, acc, [0.0, 0.0, 0.0], arm=0)
            assert o["fault"] & 1 == 0, k  # the shock is a plausible reading
            peak = max(peak, abs(o["theta"]))
        d.close()
        assert 0.02 < peak < 0.3, (robot, spike, peak)


# ----------------------------------------------------------------------------- 3. attitude
def _side_or_upside(kind: str, rng, bz: float = 0.2, fx0: float = 0.0):
    n = rng.normal(0, 0.05, 3)
    if kind == "side":
        acc = [fx0 + n[0], G + n[1], bz + n[2]]
    elif kind == "side_neg":
        acc = [fx0 + n[0], -G + n[1], bz + n[2]]
    else:
        acc = [fx0 + n[0], n[1], -G + n[2]]
    gyro = [float(v) for v in rng.normal(0, 0.003, 3)]
    return [float(a) for a in acc], gyro


CASES = [("side", 0.05, 0.0), ("side", 0.2, 0.0), ("side", 0.5, 0.0), ("side", -0.05, 0.0),
         ("side", 0.3, 0.3), ("side_neg", 0.2, 0.0), ("upside", 0.0, 0.0),
         ("upside", 0.0, 0.1)]


@pytest.mark.parametrize(("kind", "bz", "fx0"), CASES)
def test_lying_on_a_side_or_upside_down_never_arms_python(lab_fw, kind, bz, fx0):
    """The reviewer's readings (zero-g offsets on z up to 0.5 m/s^2, noise 0.05): 3000
    samples with arm on never arm the Python controller (the tilt alone reads ~0)."""
    cfg, _ = lab_fw
    ctl = Controller(cfg)
    ctl.reset(0.0)
    rng = np.random.default_rng(7)
    for k in range(3000):
        out = ctl.step(_meas(*_side_or_upside(kind, rng, bz, fx0)))
        assert out.mode != MODE_ARMED, (kind, k)


@pytest.mark.parametrize(("kind", "bz", "fx0"), CASES)
def test_lying_on_a_side_or_upside_down_never_arms_c(host_exe, kind, bz, fx0):
    d = fw.Driver(host_exe, 0.0)
    rng = np.random.default_rng(7)
    for k in range(3000):
        o = d.step(0, 0, *_side_or_upside(kind, rng, bz, fx0))
        assert o["mode"] != MODE_ARMED, (kind, k)
    d.close()


def test_the_side_check_is_what_stops_arming(lab_fw):
    """Without the f_z condition the same robot on its side arms (the case can fail)."""
    import dataclasses

    cfg, _ = lab_fw
    loose = dataclasses.replace(cfg, firmware=dataclasses.replace(
        cfg.firmware, arm_fz_min=-math.inf, fall_fz_samples=0))
    ctl = Controller(loose)
    ctl.reset(0.0)
    rng = np.random.default_rng(7)
    assert any(ctl.step(_meas(*_side_or_upside("side", rng))).mode == MODE_ARMED
               for _ in range(300))


@pytest.mark.parametrize("impl", ["python", "c"])
def test_tipping_onto_a_side_while_armed_cuts_off(lab_fw, host_exe, impl):
    """Armed upright, then the robot rolls onto its side over 20 samples (f_z = g cos phi,
    body y = g sin phi, pitch 0): the motors go off with FAULT_FALL within the stated
    FALL_FZ_SAMPLES samples of f_z < 0.3 g, latched."""
    cfg, _ = lab_fw
    fwc = cfg.firmware
    if impl == "python":
        ctl = Controller(cfg)
        ctl.reset(0.0)

        def step(acc, gyro):
            o = ctl.step(_meas(acc, gyro))
            return {"mode": o.mode, "fault": o.fault, "theta": o.estimate.theta}
    else:
        d = fw.Driver(host_exe, 0.0)

        def step(acc, gyro):
            return d.step(0, 0, acc, gyro)
    for k in range(80):
        assert step(*upright(k))["mode"] == MODE_ARMED or k < 60
    first_low = None
    for k in range(60):
        phi = min(k / 20.0, 1.0) * math.pi / 2
        fz = G * math.cos(phi) + (0.01 if k & 1 else -0.01)
        o = step([0.0, G * math.sin(phi), fz], [0.0, 0.0, 0.0])
        if fz < fwc.fall_fz_min and first_low is None:
            first_low = k
        if o["mode"] != MODE_ARMED:
            assert o["fault"] & FAULT_FALL and abs(o["theta"]) < fwc.fall_limit
            assert k - first_low + 1 == fwc.fall_fz_samples, (k, first_low)
            break
    else:
        pytest.fail("an armed robot tipped onto its side was never cut off")
    for k in range(20):  # latched while arm stays on, even upright again
        assert step(*upright(k))["mode"] != MODE_ARMED
    if impl == "c":
        d.close()


# ----------------------------------------------------------------------------- 4. error
def test_error_saturates_monotonically_far_from_the_target_python():
    """_IntSetpoint.error_q: monotonic non-decreasing in the counts and within int32 for a
    set-point anywhere in the accepted range, the reviewer's case included (the set-point at
    the command limit, the robot 0.34 m past it): no jump."""
    from balbot_cli.firmware.controller import _IntSetpoint

    for origin, frac, off in ((0, 0, 2 ** 30 - 2 ** 20), (0, 255, -(2 ** 30 - 2 ** 20)),
                              (123456, 17, 5000), (-(2 ** 29), 0, 0)):
        sp = _IntSetpoint(origin)
        sp.f, sp.off = frac, off
        counts = origin + np.unique(np.concatenate([
            np.linspace(-2 ** 23, 2 ** 23, 4001).astype(int),
            np.arange(2 ** 22 - 5, 2 ** 22 + 5), -np.arange(2 ** 22 - 5, 2 ** 22 + 5)]))
        e = np.array([sp.error_q(int(c)) for c in counts])
        assert (np.diff(e) >= 0).all()
        assert (np.abs(e) < 2 ** 31).all()
        # away from the clamp, the exact error: (counts - origin) 2^8 - frac - off
        inside = np.abs(counts - origin) < 2 ** 22 - 1
        assert (e[inside] == (counts[inside] - origin) * 256 - frac - off).all()


def test_error_saturates_monotonically_far_from_the_target_c(tmp_path, host_exe):
    """The C on a robot held still upright far from its position target: its e_gamma for a
    sweep of encoder positions around the point where the count difference reaches 2^22
    is monotonic and bounded (before the fix it jumped from 9.8 to 6862 rad).  The position
    set-point is at the command limit's end (x_cmd at its maximum, ramped in); the encoders
    then jump in small steps (within the encoder-step check)."""
    folder = host_exe.parent
    text = (folder / "balbot_gains.h").read_text()
    x_max = struct.unpack(">f", bytes.fromhex(re.search(
        r"BALBOT_X_CMD_MAX_BITS 0x([0-9A-F]{8})UL", text).group(1)))[0]
    csum_per_m = float(re.search(r"BALBOT_CSUM_PER_M = ([-0-9.e+]+)f", text).group(1))
    half = float(re.search(r"BALBOT_HALF_RAD_PER_COUNT = ([-0-9.e+]+)f", text).group(1))
    d = fw.Driver(host_exe, 0.0)
    k = 0
    for k in range(60):
        d.step(0, 0, *upright(k))
    x_cmd = x_max * 0.999
    o = None
    for k in range(60, 60 + int(x_cmd / 0.003) + 200):  # the ramp at 0.3 m/s
        o = d.step(0, 0, *upright(k), x_cmd=x_cmd)
    target_counts = x_cmd * csum_per_m  # of enc_l + enc_r
    assert_close(o["e_gamma"], -target_counts * half, rtol=1e-3, what="e_gamma at rest")
    # walk the encoders (both wheels) toward and past 2^22 counts of difference
    errs = []
    pos = 0
    k0 = k
    for j in range(1, 1200):
        pos = -j * 1800  # per wheel, within BALBOT_ENC_STEP_MAX per sample
        o = d.step(pos, pos, *upright(k0 + j), x_cmd=x_cmd)
        assert o["mode"] == MODE_ARMED or o["fault"] & 4, j  # it may cut off; it may not jump
        if o["mode"] != MODE_ARMED:
            break
        errs.append(o["e_gamma"])
    d.close()
    errs = np.array(errs)
    assert (np.diff(errs) <= 1e-6 * np.abs(errs[1:])).all()  # counts fall: e_gamma falls
    # saturated at the clamp: (2^22 - 1) counts of difference plus the set-point's offset
    sat = -((2 ** 22 - 1) + target_counts) * half
    assert_close(errs[-1], sat, rtol=1e-4, what="saturated e_gamma")
    assert (np.abs(errs - sat) < 1e-4 * abs(sat)).sum() >= 10  # it got there and stayed
    assert (errs >= sat * (1 + 1e-4)).all()


def test_position_and_heading_limits(lab_fw):
    """|x_cmd| <= 20 m, |psi_cmd| <= 4 pi (the speed and yaw-rate limits: see
    tests/test_firmware_guards.py)."""
    fwc = lab_fw[1].firmware
    assert fwc.x_cmd_max == 20.0 and fwc.psi_cmd_max == pytest.approx(4 * math.pi)


# ----------------------------------------------------------------------------- 5. limits
@pytest.mark.parametrize(("params", "dps"), [(None, 250.0), (BALBOA, 1000.0)])
def test_gyro_limit_follows_the_configured_full_scale(tmp_path, params, dps):
    """BALBOT_GYRO_MAX_BITS is 1.2 x the parameter file's gyro full scale (250 deg/s on the
    lab robot's MPU6050, 1000 deg/s on the Balboa's LSM6DS33, which reads up to 1147 deg/s
    at +-1000 dps); the header has no stale BALBOT_INV_PWM_MAX."""
    args = ["export-controller", "-o", str(tmp_path / "x")] + ([str(params)] if params else [])
    assert main(args) == 0
    text = (tmp_path / "x" / "balbot_gains.h").read_text()
    bits = re.search(r"BALBOT_GYRO_MAX_BITS 0x([0-9A-F]{8})UL", text).group(1)
    limit = struct.unpack(">f", bytes.fromhex(bits))[0]
    assert limit == pytest.approx(1.2 * math.radians(dps), rel=1e-6)
    assert limit > math.radians(1147.0) if dps == 1000.0 else True
    assert "INV_PWM_MAX" not in text.replace("INV_2PWM_MAX", "")
