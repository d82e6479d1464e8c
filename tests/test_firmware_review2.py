"""The second firmware review's controller findings, each in the Python specification and the
exported C (host build): an encoder jump latches a fault, the velocity window restarts after
held samples, ...

Oracles: the true wheel rate of a robot driven at a constant encoder rate, the rules the
controller banner states.
"""

from __future__ import annotations

import struct
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))
import firmware as fw  # noqa: E402

from balbot_cli.cli import main  # noqa: E402
from balbot_cli.controller import (  # noqa: E402
    FAULT_ENCODER,
    FAULT_SENSOR,
    MODE_ARMED,
    MODE_DISARMED,
    Controller,
)
from balbot_cli.estimators import Measurements  # noqa: E402

G = 9.81
ROOT = Path(__file__).resolve().parent.parent
BALBOA = ROOT / "params" / "balboa_32u4.toml"


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", float(x)))[0]


def _need(*tools: str) -> None:
    missing = [t for t in tools if not fw.have(t)]
    assert not missing, f"{', '.join(missing)} not installed: run `make test`"


@pytest.fixture(scope="module")
def lab_fw(lab):
    from balbot_cli.export_data import export_bundle
    from balbot_cli.export_vectors import firmware_controller_config
    from balbot_cli.pipeline import resolve_controller

    design, filt = resolve_controller(lab)
    bundle = export_bundle(design, filt)
    return firmware_controller_config(design, filt, bundle), bundle


@pytest.fixture(scope="module")
def host_exe(tmp_path_factory) -> Path:
    _need("gcc")
    folder = tmp_path_factory.mktemp("fw_rev2")
    assert main(["export-controller", "-o", str(folder)]) == 0
    return fw.build_host(folder)


def _upright(k: int) -> tuple[list[float], list[float]]:
    return [0.0, 0.01 if k & 1 else -0.01, G], [0.0, 0.0, 0.0]


class _Py:
    """The Python controller behind the C driver's call signature."""

    def __init__(self, cfg):
        self.c = Controller(cfg)
        self.c.reset(0.0)

    def step(self, el, er, acc, gyro, v_bus=0.0, x_cmd=0.0, v_cmd=0.0, psi_cmd=0.0,
             yaw_rate_cmd=0.0, arm=1) -> dict:
        o = self.c.step(Measurements(enc_left=el, enc_right=er, acc=tuple(map(f32, acc)),
                                     gyro=tuple(map(f32, gyro))),
                        x_ref=f32(x_cmd), v_cmd=f32(v_cmd), psi_cmd=f32(psi_cmd),
                        yaw_rate_cmd=f32(yaw_rate_cmd), v_bus=f32(v_bus), arm=bool(arm))
        e = o.estimate
        return {"mode": o.mode, "fault": o.fault, "duty_l": o.duty_l, "duty_r": o.duty_r,
                "u_l": o.u_l, "gamma_dot": e.gamma_dot, "theta_dot": e.theta_dot,
                "theta": e.theta, "v_lim": o.v_lim}

    def close(self) -> None:
        pass


def _impl(impl, lab_fw, host_exe):
    return _Py(lab_fw[0]) if impl == "python" else fw.Driver(host_exe, 0.0)


def _arm(d, n: int = 80, el: int = 0) -> None:
    for k in range(n):
        o = d.step(el, el, *_upright(k))
    assert o["mode"] == MODE_ARMED


# ------------------------------------------------------------------- H1: encoder jumps
@pytest.mark.parametrize("impl", ["python", "c"])
def test_a_16_bit_encoder_wrap_latches_a_fault_motors_off_until_rearmed(impl, lab_fw,
                                                                         host_exe):
    """The reviewer's case: the counts wrap by 65,536 (a 16-bit counter read as int32) while
    armed.  The sample is rejected and FAULT_ENCODER latches: duties 0 from that sample on,
    also on the next samples (where the jump used to reach the position error and drive
    the motor), until arm goes off; then it re-arms from the new counts."""
    d = _impl(impl, lab_fw, host_exe)
    _arm(d, el=32000)
    for k in range(40):
        el = 32000 + k - 65536  # wrapped
        o = d.step(el, 32000 + k, *_upright(k))
        assert o["fault"] & FAULT_ENCODER and o["mode"] == MODE_DISARMED, k
        assert o["duty_l"] == o["duty_r"] == 0 and o["u_l"] == 0.0, k
        if k == 0:
            assert o["fault"] & FAULT_SENSOR
    o = d.step(el, 32040, *_upright(0), arm=0)
    assert o["fault"] & FAULT_ENCODER == 0 and o["mode"] == MODE_DISARMED
    for k in range(80):
        o = d.step(el, 32040, *_upright(k))
    assert o["mode"] == MODE_ARMED and o["fault"] == 0
    d.close()


# ------------------------------------------------------ M1: velocity after held samples
@pytest.mark.parametrize("impl", ["python", "c"])
@pytest.mark.parametrize("m", [1, 3, 5])
def test_velocity_is_not_overestimated_after_held_samples(impl, m, lab_fw, host_exe):
    """The wheels turn at a constant c counts per sample (both encoders, robot upright); m
    samples are rejected (an all-zero accelerometer, m <= hold_samples) while the counts go
    on.  The true gamma_dot is c / (2 cpr ... ): here the oracle is the estimate before the
    fault (the window holds N_w equal steps, the real derivative is exact for a ramp).
    On recovery the estimate never exceeds it (it was (N_w + m) / N_w times it: 6.6 V ->
    11.1 V in the reviewer's run), and it is back to it after N_w samples."""
    cfg = lab_fw[0]
    nw = int(cfg.estimator.velocity_window)
    c = 7
    d = _impl(impl, lab_fw, host_exe)
    el = 0
    for k in range(40):
        el += c
        o = d.step(el, el, *_upright(k), arm=0)
    true = o["gamma_dot"]
    assert true > 0.0
    for k in range(m):
        el += c
        o = d.step(el, el, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], arm=0)
        assert o["fault"] & FAULT_SENSOR
    seen = []
    for k in range(nw + 2):
        el += c
        o = d.step(el, el, *_upright(k), arm=0)
        seen.append(o["gamma_dot"])
    assert max(seen) <= true * (1 + 1e-5), (max(seen), true)
    assert abs(seen[-1] - true) <= 1e-5 * true
    d.close()


# ------------------------------------------------ M3, L2: the bus-voltage window's edges
def _f32_next(x: float, up: bool) -> float:
    b = struct.unpack("<I", struct.pack("<f", f32(x)))[0]
    return struct.unpack("<f", struct.pack("<I", b + (1 if up else -1)))[0]


def _tilted(k: int, th: float = 0.05):
    import math
    return [-G * math.sin(th), 0.01 if k & 1 else -0.01, G * math.cos(th)], [0.0, 0.0, 0.0]


@pytest.mark.parametrize("impl", ["python", "c"])
@pytest.mark.parametrize("where", ["below", "above"])
def test_bus_voltage_just_outside_the_window_keeps_the_loop_gain(impl, where, lab_fw,
                                                                  host_exe):
    """A true bus 0.01 V below v_bus_min (above v_bus_max) is clamped into the window: the
    voltage the motor gets, duty v_true / PWM_MAX, is the commanded u to the clamp's
    ratio (0.9985 / 1.0006) and 1 code, where the fallback to the nominal gave 0.60 / 1.40
    (V_MAX exceeded by 40 %)."""
    cfg = lab_fw[0]
    fwc = cfg.firmware
    v_true = fwc.v_bus_min - 0.01 if where == "below" else fwc.v_bus_max + 0.01
    v_seen = fwc.v_bus_min if where == "below" else fwc.v_bus_max
    d = _impl(impl, lab_fw, host_exe)
    outs = [d.step(0, 0, *_tilted(k), v_bus=v_true) for k in range(120)]
    assert outs[-1]["mode"] == MODE_ARMED
    for o in outs[60:]:  # the reciprocal converged (Newton, 20 samples)
        assert o["fault"] & 8
        assert o["v_lim"] == pytest.approx(min(v_seen, cfg.v_max), rel=1e-6)
        applied = o["duty_l"] * v_true / cfg.max_code
        assert abs(o["u_l"]) > 1.0
        assert abs(applied - o["u_l"] * v_true / v_seen) <= v_true / cfg.max_code * 0.51 \
            + 1e-4 * abs(o["u_l"]), (applied, o["u_l"])
    d.close()


@pytest.mark.parametrize("impl", ["python", "c"])
@pytest.mark.parametrize("bound", ["min", "max"])
def test_window_bounds_compare_in_float32(impl, bound, lab_fw, host_exe):
    """The reviewer's case: f32(6.66) (the lab's lower bound, 0.6 * 11.1 in float64 is
    6.659999999999999) is inside the window for the C and the Python alike; one float32
    step outside is outside (FAULT_VBUS) for both."""
    fwc = lab_fw[0].firmware
    b = fwc.v_bus_min if bound == "min" else fwc.v_bus_max
    d = _impl(impl, lab_fw, host_exe)
    o = d.step(0, 0, *_upright(0), v_bus=f32(b))
    assert o["fault"] & 8 == 0 and o["v_lim"] == pytest.approx(min(b, lab_fw[0].v_max))
    o = d.step(0, 0, *_upright(1), v_bus=_f32_next(b, up=(bound == "max")))
    assert o["fault"] & 8
    for bad in (float("nan"), float("inf"), -3.0):
        o = d.step(0, 0, *_upright(2), v_bus=bad)
        assert o["fault"] & 8 and o["v_lim"] == pytest.approx(lab_fw[0].v_max, rel=1e-6)
    d.close()
