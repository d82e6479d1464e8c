"""Text, JSON-ready dicts and the figure of a MuJoCo verification
(:mod:`balbot_cli.sim.verify`).
"""

from __future__ import annotations

import math

import numpy as np

from ..sim.verify import SLIP_HEADING, SLIP_POSITION, VerifyResult, _finite_or_none


def agreement_to_dict(a) -> dict:
    """rms and max differences per signal (rad, m), and the samples compared."""
    return {"samples": a.samples, "theta": {"rms": a.theta_rms, "max": a.theta_max},
            "position": {"rms": a.position_rms, "max": a.position_max},
            "psi": {"rms": a.psi_rms, "max": a.psi_max}}


def final_to_dict(tr) -> dict:
    """The last sample of a trajectory: theta [rad], position [m], psi [rad]."""
    return {"theta": float(tr.theta[-1]), "position": float(tr.position[-1]),
            "psi": float(tr.psi[-1])}


def verify_to_dict(result: VerifyResult) -> dict:
    """JSON-ready result (SI units: rad, m, V)."""
    from .. import __version__
    from .yaw import yaw_design_to_dict

    lin = result.linearization
    o = result.options
    c = result.contact
    return {
        "robot": result.robot,
        "params_sha256": result.params_sha256,
        "tool": f"balbot {__version__}",
        "engine": "mujoco",
        **({"estimator": "kalman"} if result.estimator == "kalman" else {}),
        "options": {"theta0": o.theta0, "setpoint": o.setpoint, "turn": o.turn,
                    "t_end": o.t_end, "timestep": o.timestep, "integrator": o.integrator,
                    "ideal_sensors": o.ideal_sensors, "latency": result.latency,
                    "setpoint_ramp": _finite_or_none(result.ramp_speed)},
        "contact": {"friction": c.friction, "timeconst": c.timeconst, "solimp": list(c.solimp),
                    "impratio": c.impratio, "tyre_offset": c.tyre_offset, "condim": 3,
                    "cone": "elliptic"},
        "scenarios": [
            {"name": s.name, "description": s.description,
             "mujoco_fell": s.mujoco.fell, "balbot_fell": s.balbot.fell,
             "mujoco_slip": {"position": s.mujoco.slip_position,
                             "heading": s.mujoco.slip_heading},
             "agreement": agreement_to_dict(s.agreement),
             "final": {"mujoco": final_to_dict(s.mujoco), "balbot": final_to_dict(s.balbot)}}
            for s in result.scenarios
        ],
        "linearization": {
            "pitch": {"A_mujoco": _mat(lin.A_mujoco), "B_mujoco": _mat(lin.B_mujoco),
                      "A_balbot": _mat(lin.A_balbot), "B_balbot": _mat(lin.B_balbot),
                      "rel_A": lin.rel_A, "rel_B": lin.rel_B},
            "yaw": {"A_mujoco": _mat(lin.A_yaw_mujoco), "B_mujoco": _mat(lin.B_yaw_mujoco),
                    "A_balbot": _mat(lin.A_yaw_balbot), "B_balbot": _mat(lin.B_yaw_balbot),
                    "rel_A": lin.rel_A_yaw, "rel_B": lin.rel_B_yaw},
        },
        "yaw": yaw_design_to_dict(result.yaw),
        "interaction": {"heading_step": result.interaction.heading_step,
                        "yaw_peak": result.interaction.yaw_peak,
                        "balance_peak": result.interaction.balance_peak,
                        "v_bus": result.interaction.v_bus,
                        "headroom": result.interaction.headroom,
                        "ok": result.interaction.ok,
                        "traction_peak": result.interaction.traction_peak,
                        "traction_limit": result.interaction.traction_limit,
                        "slips": result.interaction.slips},
    }


def render_verify(result: VerifyResult) -> str:
    """Readable agreement tables."""
    from .text import heading, matrix, num, table

    o = result.options
    c = result.contact
    rows = []
    for s in result.scenarios:
        a = s.agreement
        fell = ("MuJoCo fell" if s.mujoco.fell else "") + (" balbot fell" if s.balbot.fell
                                                          else "")
        if s.mujoco.slip_position > SLIP_POSITION or s.mujoco.slip_heading > SLIP_HEADING:
            fell += (f" wheels slip: odometry off by {s.mujoco.slip_position * 1e3:.3g} mm,"
                     f" {math.degrees(s.mujoco.slip_heading):.3g} deg")
        rows.append([s.name, num(math.degrees(a.theta_rms), ".3g"),
                     num(math.degrees(a.theta_max), ".3g"), num(a.position_rms * 1e3, ".3g"),
                     num(a.position_max * 1e3, ".3g"), num(math.degrees(a.psi_rms), ".3g"),
                     num(math.degrees(a.psi_max), ".3g"), fell.strip() or "-"])
    agree = table(["scenario", "theta rms deg", "theta max deg", "pos rms mm", "pos max mm",
                   "psi rms deg", "psi max deg", "note"], rows)
    finals = []
    for s in result.scenarios:
        for eng, tr in (("MuJoCo", s.mujoco), ("balbot", s.balbot)):
            finals.append([s.name, eng, num(math.degrees(tr.theta[-1]), ".3g"),
                           num(tr.position[-1] * 1e3, ".4g"), num(math.degrees(tr.psi[-1]), ".4g")])
    final = table(["scenario", "engine", "theta deg", "position mm", "psi deg"], finals)
    lin = result.linearization
    lin_rows = [["pitch A (4x4)", f"{lin.rel_A:.2e}"], ["pitch B (4x1)", f"{lin.rel_B:.2e}"],
                ["yaw A (2x2)", f"{lin.rel_A_yaw:.2e}"], ["yaw B (2x1)", f"{lin.rel_B_yaw:.2e}"]]
    yd = result.yaw
    it = result.interaction
    from .yaw import render_yaw_design

    return "\n\n".join([
        f"robot: {result.robot}   (sha256 {result.params_sha256[:12]})   engine: MuJoCo 3D,"
        f" {o.integrator} at {o.timestep * 1e3:g} ms, wheel contact friction {c.friction:g},"
        f" solref {c.timeconst * 1e3:g} ms, {'ideal' if o.ideal_sensors else 'quantized'}"
        " sensors" + ("; estimator: the steady-state Kalman filter ([estimator] kind ="
                      " \"kalman\"), in both engines" if result.estimator == "kalman" else ""),
        f"latency {result.latency * 1e3:.4g} ms: the duty computed at t_k lands at t_k +"
        f" {result.latency * 1e3:.4g} ms in MuJoCo (exactly: the step at the switch is cut in"
        " two) and in balbot's simulator (not in its linear yaw loop)",
        heading("Closed loop: |MuJoCo - balbot| over " + f"{o.t_end:g} s") + "\n" + agree
        + "\n(balbot: planar nonlinear simulator for theta and position, decoupled linear yaw"
        " loop for psi)",
        heading("Final states") + "\n" + final,
        heading("Linearization at upright: max |A_MuJoCo - A_balbot| / max |A_balbot|") + "\n"
        + table(["matrices", "relative difference"], lin_rows, align="lr") + "\n"
        + matrix("A pitch (MuJoCo)", lin.A_mujoco) + "\n"
        + matrix("B pitch (MuJoCo)", lin.B_mujoco) + "\n"
        + matrix("A yaw (MuJoCo)", lin.A_yaw_mujoco) + "\n"
        + matrix("B yaw (MuJoCo)", lin.B_yaw_mujoco),
        render_yaw_design(yd),
        heading("Yaw/balance interaction") + "\n"
        + f"heading step {math.degrees(it.heading_step):g} deg: peak |u_Delta| "
        f"{it.yaw_peak:.3g} V; balance peak |u_Sigma| {it.balance_peak:.3g} V (tilt scenario);"
        f" V_bus {it.v_bus:.3g} V; headroom {it.headroom:.3g} V"
        + ("" if it.ok else "  ** a wheel clips: the turn takes voltage from balancing **")
        + f"\nground force per wheel: peak {it.traction_peak:.3g} N, friction limit"
        f" {it.traction_limit:.3g} N (mu {c.friction:g})"
        + ("  ** the wheels slip in this turn **" if it.slips else ""),
    ]) + "\n"


def verify_figure(result: VerifyResult) -> str:
    """SVG text: theta, position and psi of each scenario, MuJoCo against balbot."""

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scen = result.scenarios
    with matplotlib.rc_context({"svg.hashsalt": "balbot"}):  # clip-path ids: the same run
        return _verify_svg(plt, result, scen)                  # gives the same bytes


def _verify_svg(plt, result: VerifyResult, scen) -> str:
    import io

    fig, axes = plt.subplots(3, len(scen), figsize=(4.2 * len(scen), 7.5), squeeze=False,
                             sharex="col")
    signals = (("theta", "tilt theta [deg]", math.degrees(1.0)),
               ("position", "position [mm]", 1e3), ("psi", "heading psi [deg]",
                                                     math.degrees(1.0)))
    for j, s in enumerate(scen):
        for i, (attr, label, scale) in enumerate(signals):
            ax = axes[i][j]
            ax.plot(s.mujoco.t, getattr(s.mujoco, attr) * scale, label="MuJoCo 3D")
            ax.plot(s.balbot.t, getattr(s.balbot, attr) * scale, "--", label="balbot")
            both = np.concatenate([getattr(s.mujoco, attr), getattr(s.balbot, attr)]) * scale
            if np.ptp(both) < 1e-6:  # a signal that stays at 0: no magnified round-off
                ax.set_ylim(-1.0, 1.0)
            ax.set_ylabel(label)
            ax.grid(True, alpha=0.3)
            if i == 0:
                ax.set_title(f"{s.name}: {s.description}", fontsize=9)
        axes[-1][j].set_xlabel("time t [s]")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"{result.robot}: balbot's controller in MuJoCo vs balbot's simulator",
                 fontsize=10)
    fig.text(0.5, 0.005, "Solid: MuJoCo (3D, wheel contact); dashed: balbot (planar"
             " nonlinear model; psi from the linear yaw model). Same controller code.",
             ha="center", fontsize=8)
    fig.tight_layout(rect=(0, 0.02, 1, 0.97))
    buf = io.StringIO()
    fig.savefig(buf, format="svg", metadata={"Date": None})
    plt.close(fig)
    return buf.getvalue()


def _mat(a) -> list:
    return (np.asarray(a, dtype=float) + 0.0).tolist()
