"""Text of the LQR design and its margins (:mod:`balbot_cli.design.lqr`); the design's JSON
form is the saved design file's (:func:`balbot_cli.design.designfile.design_to_dict`).
"""

from __future__ import annotations

from ..design.lqr import (
    _LAW_INTEGRAL,
    _LAW_NOMINAL,
    STATE_ORDER,
    Design,
    Margins,
    _clean,
    _db,
    _fmt_z,
    _num,
    _residual,
)
from .text import heading, table


def render_design(design: Design, *, theta_trim: float = 0.0,
                  trim_specific_force: tuple[float, float] | None = None) -> str:
    """A deterministic, human-readable summary of a design (no trailing spaces).

    Sections: controller (sample period, law), weights, gains with units,
    feedforward, closed-loop poles (z, |z|, wn, zeta, tau), margins.  Numbers use
    fixed formats; round-off below 1e-12 in ``Nx``/``Nu`` prints as 0.  ``theta_trim``
    [rad] (:attr:`balbot_cli.robot.model.ModelResult.theta_trim`): a robot that balances
    tilted gets a line with its set-point tilt (and, with ``trim_specific_force``, the
    accelerometer reading there); 0 adds nothing.
    """
    units = ("V/rad", "V/rad", "V/(rad/s)", "V/(rad/s)")
    wt = design.weights
    lines = [
        heading("LQR balance and position controller"),
        f"sample period Ts  = {_num(design.Ts)} s",
        f"integral action   = {'yes' if design.integral else 'no'}",
        f"state x           = [{', '.join(STATE_ORDER)}]; input u [V]; output y = gamma",
        f"control law       = {_LAW_INTEGRAL if design.integral else _LAW_NOMINAL}",
        *_trim(theta_trim, trim_specific_force),
        "",
        heading("Weights"),
        (f"Q diag            = [{', '.join(_num(v) for v in wt.q)}]" if wt.diagonal else
         "Q (full)          = " + "; ".join(", ".join(_num(v) for v in row) for row in wt.Q)),
        f"qi                = {_num(wt.qi) if design.integral else 'n/a'}",
        f"R                 = {_num(wt.r)}",
        *([f"weights           = continuous-time cost (Van Loan), Ki = "
           f"{_num(design.Ki_continuous, '+.6e')} V/(rad*s)" if design.integral else
           "weights           = continuous-time cost (Van Loan)"]
          if design.cost == "continuous" else []),
        "",
        heading("Gains"),
    ]
    for name, value, unit in zip(STATE_ORDER, design.K, units, strict=True):
        lines.append(f"{'K[' + name + ']':<17} = {_num(float(value), '+.6e')} {unit}")
    if design.integral:
        lines.append(f"{'Ki':<17} = {_num(design.Ki, '+.6e')} V/(rad*sample)")
    lines += [
        "",
        heading("Feedforward"),
        f"Nx                = [{', '.join(_num(_clean(v)) for v in design.Nx)}]",
        f"Nu                = {_num(_clean(design.Nu))} V/rad",
        "",
        heading("Closed-loop poles"),
        table(
            ["z", "|z|", "wn [rad/s]", "zeta", "tau [s]"],
            [
                [
                    _fmt_z(p.z),
                    _num(abs(p.z), ".6f"),
                    _num(p.wn, ".5g"),
                    _num(p.zeta, ".4f"),
                    _num(p.tau, ".5g"),
                ]
                for p in design.pole_info
            ],
            align="rrrrr",
        ),
    ]
    lines += [
        "",
        render_margins(design.margins, "Margins (state feedback, loop broken at the plant input)"),
        f"DARE residual     = {_residual(design.dare_residual)}",
    ]
    return "\n".join(lines) + "\n"


def _trim(theta_trim: float, force: tuple[float, float] | None) -> list[str]:
    """The set-point tilt lines of a robot that balances tilted (none at 0)."""
    if theta_trim == 0.0:
        return []
    import math

    out = [f"trim tilt         = {_num(math.degrees(theta_trim), '.4g')} deg"
           f" ({_num(theta_trim, '.6g')} rad): the tilt set-point; theta in x is from it"]
    if force is not None:
        out.append(f"accel. at trim    = f_x {_num(force[0], '.5g')}, f_z {_num(force[1], '.5g')}"
                   " m/s^2 (body axes, at rest)")
    return out


def render_margins(mg: Margins, title: str) -> str:
    """The margins as readable lines under ``title`` (no trailing newline)."""
    at = "" if mg.phase_crossover_hz is None else f" at {_num(mg.phase_crossover_hz, '.4g')} Hz"
    return "\n".join([
        heading(title),
        f"gain interval     = ({_num(mg.gain_min, '.4f')}, {_num(mg.gain_max, '.4f')})"
        f" = ({_db(mg.gain_min)}, {_db(mg.gain_max)}) dB",
        f"phase margin      = {_num(mg.phase_deg, '.2f')} deg{at}",
        f"disk margin alpha = {_num(mg.disk_alpha, '.4f')}",
        f"disk gain range   = ({_num(mg.disk_gain_min, '.4f')}, {_num(mg.disk_gain_max, '.4f')})"
        f" = ({_db(mg.disk_gain_min)}, {_db(mg.disk_gain_max)}) dB",
        f"disk phase        = +/-{_num(mg.disk_phase_deg, '.2f')} deg",
    ])
