"""Text and JSON-ready dicts of the complementary tilt filter
(:mod:`balbot_cli.estimate.filters`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ..estimate.filters import (
    _NAN,
    _ORDERS,
    ComplementaryFilter,
    SteadyStateError,
    VelocityFilter,
    _finite_or_none,
    _num,
    design_complementary,
)


def filter_to_dict(f: ComplementaryFilter, vel: VelocityFilter) -> dict:
    """JSON-ready description of the tilt and velocity filters (SI units).

    ``bias_error`` [rad per rad/s] and ``drift_error`` [rad per rad/s²] are
    ``None`` when unbounded; ``drift_error_slope`` [rad/s per rad/s²] is the
    growth rate (0 when bounded, ``None`` when the filter is unstable).
    """
    return {
        "order": f.order,
        "fc": f.fc,
        "Tc": f.Tc,
        "Ts": f.Ts,
        "method": f.method,
        "lowpass": {"num": list(f.lp_num), "den": list(f.lp_den)},
        "highpass": {"num": list(f.hp_num), "den": list(f.hp_den)},
        "velocity": {"num": list(vel.num), "den": list(vel.den)},
        "bias_error": _finite_or_none(f.bias_error.value),
        "drift_error": _finite_or_none(f.drift_error.value),
        "drift_error_slope": _finite_or_none(f.drift_error.slope),
        "zeros_at_one": f.zeros_at_one,
        "stable": f.stable,
        "warnings": list(f.warnings),
        **({} if f.sensors == "both" else {"sensors": f.sensors}),  # both: as before
    }


def render_filter(f: ComplementaryFilter, vel: VelocityFilter) -> str:
    """Readable, deterministic description of the filters.

    Coefficients, DC gains, pole, zeros at :math:`z = 1`, velocity filter, the
    bias/drift error table for orders 1..3 at the same ``fc``, ``Ts`` and method,
    and the warnings.
    """
    den_at_one = math.fsum(f.lp_den)
    lp_dc = math.fsum(f.lp_num) / den_at_one if den_at_one != 0.0 else _NAN
    hp_dc = math.fsum(f.hp_num) / den_at_one if den_at_one != 0.0 else _NAN
    lines = [
        f"complementary tilt filter: order {f.order}, {f.method}",
        f"  fc = {_num(f.fc, '.6g')} Hz, Tc = {_num(f.Tc, '.6g')} s, Ts = {_num(f.Ts, '.6g')} s",
        f"  low-pass H(z)        num = {_poly(f.lp_num)}",
        f"                       den = {_poly(f.lp_den)}",
        f"  high-pass 1 - H(z)   num = {_poly(f.hp_num)}",
        f"                       den = {_poly(f.hp_den)}",
        f"  increment filter (1 - H(z)) / (1 - z^-1)   num = {_poly(f.hp_incr_num)}",
        f"  DC gains (from the rounded coefficients): H(1) = {_num(lp_dc, '.6g')},"
        f" 1 - H(1) = {_num(hp_dc, '.3g')}",
        f"  poles: z = {_num(f.pole, '.10g')} (multiplicity {f.order}),"
        f" {'stable' if f.stable else 'UNSTABLE'}",
        f"  zeros of 1 - H(z) at z = 1: {f.zeros_at_one}",
        f"  velocity filter (1 - z^-{vel.N}) / ({vel.N} Ts): num = {_poly(vel.num)} 1/s,"
        f" den = {_poly(vel.den)}",
        "",
        f"  steady-state tilt error, {f.method}, fc = {_num(f.fc, '.6g')} Hz"
        " (per rad/s of gyro bias, per rad/s^2 of gyro drift; t in s):",
    ]
    rows = []
    for n in _ORDERS:
        g = f if n == f.order else design_complementary(order=n, Ts=f.Ts, fc=f.fc,
                                                         method=f.method)
        rows.append((str(n), str(g.zeros_at_one), "yes" if g.stable else "no",
                     _err_text(g.bias_error), _err_text(g.drift_error)))
    headers = ("order", "zeros at z=1", "stable", "bias error [rad]", "drift error [rad]")
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(headers)]
    for cells in (headers, tuple("-" * w for w in widths), *rows):
        row = "  ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True))
        lines.append(("    " + row).rstrip())
    lines.append("")
    if f.warnings:
        lines.append("  warnings:")
        lines.extend(f"    - {w}" for w in f.warnings)
    else:
        lines.append("  warnings: none")
    if f.sensors != "both":
        lines += ["", *sensors_lines(f)]
    return "\n".join(lines)


def sensors_lines(f: ComplementaryFilter) -> list[str]:
    """What the filter is on a robot with one sensor (the missing input at zero)."""
    if f.sensors == "gyro":
        return [
            "  sensors: gyroscope only (no [imu.accelerometer]): the filter runs with the"
            " accelerometer input at zero",
            "    theta_hat = (1 - H(z)) theta_gyro: the gyro integral high-passed, a leaky"
            f" integration leaking at fc = {_num(f.fc, '.6g')} Hz (time constant"
            f" {_num(f.Tc, '.6g')} s);",
            "    a constant gyro bias b leaves the tilt error"
            f" {_err_text(f.bias_error)} rad per rad/s of b (1/omega_c = Tc for the"
            " continuous first-order leak), and a constant tilt is not seen",
            "    (the estimate leaks back to the tilt set-point): the robot starts upright"
            " at rest"]
    return [
        "  sensors: accelerometer only (no [imu.gyroscope]): the filter runs with the gyro"
        " input at zero",
        "    theta_hat = H(z) theta_acc: the accelerometer tilt low-passed (the robot's"
        " acceleration in it, lagged by H); no gyro bias or drift: the table above does"
        " not apply"]


def _poly(c: Sequence[float]) -> str:
    return "[" + ", ".join(_num(v) for v in c) + "]"


def _err_text(e: SteadyStateError) -> str:
    if e.bounded:
        return _num(e.value, ".6g")
    if math.isnan(e.slope):
        return "unbounded (unstable)"
    sign = "-" if e.offset < 0 else "+"
    return f"unbounded: {_num(e.slope, '.6g')} t {sign} {_num(abs(e.offset), '.6g')}"


def sensors_note(tilt: ComplementaryFilter) -> str:
    """One line: which sensors the estimator fuses (one of them missing), for `design`."""
    from ..robot.sensors import sensor_set_text

    what = {"gyro": f"the accelerometer input at zero: a leaky integration of the gyro,"
                    f" leaking at the crossover {tilt.fc:.4g} Hz (time constant"
                    f" {tilt.Tc:.4g} s)",
            "accel": "the gyro input at zero: the low-passed accelerometer tilt"}
    return (f"estimator: {sensor_set_text(tilt.sensors)}; the complementary filter with"
            f" {what[tilt.sensors]}")
