"""Text, JSON-ready dict and figure of a firmware-in-the-loop run
(``balbot verify --engine simavr``, :mod:`balbot_cli.sim.fil.run`)."""

from __future__ import annotations

import math

import numpy as np

from ..sim.fil.run import FilVerifyResult
from .verify import agreement_to_dict, final_to_dict

__all__ = ["fil_verify_to_dict", "render_fil_verify", "fil_verify_figure"]


def _life(run) -> list[dict]:
    return [{"t": round(t, 6), "state": s} for t, s in run.life]


def fil_verify_to_dict(result: FilVerifyResult) -> dict:
    """JSON-ready result (SI units: rad, m, s)."""
    from .. import __version__

    o = result.options
    return {
        "robot": result.robot,
        "params_sha256": result.params_sha256,
        "tool": f"balbot {__version__}",
        "engine": "simavr",
        "firmware": {"image_sha256": result.image_sha256, "flash_bytes": result.flash,
                     "ram_bytes": result.ram, "imu_chip": result.chip,
                     "board": "ATmega32U4 at 16 MHz (Balboa 32U4 wiring)"},
        "options": {"theta0": o.theta0, "setpoint": o.setpoint, "turn": o.turn,
                    "t_end": o.t_end, "seed": o.seed, "latency": result.latency,
                    "ts": result.ts},
        "scenarios": [
            {"name": s.name, "description": s.description,
             "firmware_fell": s.fil.fell, "balbot_fell": s.balbot.fell,
             "released_at": s.fil.released_at, "life": _life(s.fil),
             "step_cycles_max": s.cycles_max, "overruns": s.overruns,
             "telemetry_frames": s.frames, "resets": s.fil.resets,
             "agreement": agreement_to_dict(s.agreement),
             "final": {"firmware": final_to_dict(s.fil), "balbot": final_to_dict(s.balbot)}}
            for s in result.scenarios],
    }


def render_fil_verify(result: FilVerifyResult) -> str:
    """Readable tables: the life cycle, the agreement with balbot's simulator, the cycles."""
    from .text import heading, num, table

    o = result.options
    rows, lives, finals = [], [], []
    for s in result.scenarios:
        a = s.agreement
        note = ("firmware fell " if s.fil.fell else "") + ("balbot fell" if s.balbot.fell
                                                          else "")
        rows.append([s.name, num(math.degrees(a.theta_rms), ".3g"),
                     num(math.degrees(a.theta_max), ".3g"), num(a.position_rms * 1e3, ".3g"),
                     num(a.position_max * 1e3, ".3g"), num(math.degrees(a.psi_rms), ".3g"),
                     num(math.degrees(a.psi_max), ".3g"), note.strip() or "-"])
        lives.append([s.name, " -> ".join(f"{st} {t:.3f} s" for t, st in s.fil.life),
                      "-" if s.cycles_max is None else f"{s.cycles_max:,}",
                      str(s.overruns), str(s.fil.resets)])
        for eng, tr in (("firmware", s.fil), ("balbot", s.balbot)):
            finals.append([s.name, eng, num(math.degrees(tr.theta[-1]), ".3g"),
                           num(tr.position[-1] * 1e3, ".4g"), num(math.degrees(tr.psi[-1]), ".4g")])
    return "\n\n".join([
        f"robot: {result.robot}   (sha256 {result.params_sha256[:12]})   engine: simavr"
        f" ATmega32U4 at 16 MHz, the sketch as built by the Arduino IDE (flash image sha256"
        f" {result.image_sha256[:12]}, {result.flash:,} bytes flash, {result.ram:,} bytes"
        f" RAM), IMU {result.chip} emulated on the TWI bus",
        f"balbot's side: the nonlinear simulator with the exported firmware's configuration,"
        f" the robot held until the firmware arms, latency {result.latency * 1e3:.4g} ms, the"
        f" same sensor noise (seed {o.seed}) read at each sample",
        heading("Life cycle in simavr (chip time from power-up), step cycles, overruns")
        + "\n" + table(["scenario", "states", "step cycles max", "overruns", "resets"], lives),
        heading(f"Closed loop: |firmware - balbot| over {o.t_end:g} s after the release")
        + "\n" + table(["scenario", "theta rms deg", "theta max deg", "pos rms mm",
                        "pos max mm", "psi rms deg", "psi max deg", "note"], rows),
        heading("Final states") + "\n"
        + table(["scenario", "side", "theta deg", "position mm", "psi deg"], finals),
    ]) + "\n"


def fil_verify_figure(result: FilVerifyResult) -> str:
    """SVG text: theta, position and psi of each scenario, firmware against balbot."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scen = result.scenarios
    with matplotlib.rc_context({"svg.hashsalt": "balbot"}):
        fig, axes = plt.subplots(3, len(scen), figsize=(4.2 * len(scen), 7.5), squeeze=False,
                                 sharex="col")
        signals = (("theta", "tilt theta [deg]", math.degrees(1.0)),
                   ("position", "position [mm]", 1e3),
                   ("psi", "heading psi [deg]", math.degrees(1.0)))
        for j, s in enumerate(scen):
            for i, (attr, label, scale) in enumerate(signals):
                ax = axes[i][j]
                ax.plot(s.fil.t, getattr(s.fil, attr) * scale, label="firmware in simavr")
                ax.plot(s.balbot.t, getattr(s.balbot, attr) * scale, "--", label="balbot")
                both = np.concatenate([getattr(s.fil, attr), getattr(s.balbot, attr)]) * scale
                if np.ptp(both) < 1e-6:
                    ax.set_ylim(-1.0, 1.0)
                ax.set_ylabel(label)
                ax.grid(True, alpha=0.3)
                if i == 0:
                    ax.set_title(f"{s.name}: {s.description}", fontsize=9)
            axes[-1][j].set_xlabel("time after release t [s]")
        axes[0][0].legend(fontsize=8)
        fig.suptitle(f"{result.robot}: the flashed firmware in simavr vs balbot's simulator",
                     fontsize=10)
        fig.text(0.5, 0.005, "Solid: the sketch's binary on simavr's ATmega32U4 with balbot's"
                 " plant; dashed: balbot's nonlinear simulator. Same design.", ha="center",
                 fontsize=8)
        fig.tight_layout(rect=(0, 0.02, 1, 0.97))
        buf = io.StringIO()
        fig.savefig(buf, format="svg", metadata={"Date": None})
        plt.close(fig)
        return buf.getvalue()
