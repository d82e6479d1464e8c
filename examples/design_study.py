"""Design study: how the input weight R trades speed against robustness on the lab robot.

For each R: the LQR gain on the tilt, the gain margins of the ideal state feedback and of
the loop as implemented (with the estimator in it), the phase margin as implemented, the
position step of the ideal closed loop (python-control's ``step_info``), a nonlinear run
from a 5 deg tilt, and the Bode plot of the implemented loop, saved as
``design_study.svg`` in the folder given (default: the current folder).

    python examples/design_study.py [OUTPUT_FOLDER]
"""

import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no display needed
import control as ct  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import balbot_cli.api as bb  # noqa: E402


def main(out: Path) -> None:
    robot = bb.load_robot()
    r0 = bb.design(robot).design.weights.r  # Bryson's rule from [design]
    fig, (ax_mag, ax_ph) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    print(f"{'R [1/V^2]':>10} {'K_theta':>8} {'ideal gain':>14} {'as impl.':>14}"
          f" {'PM impl.':>9} {'rise [s]':>9} {'overshoot':>9} {'settles [s]':>11}")
    for r in (r0 / 10, r0, r0 * 10):
        d = bb.design(robot, r=r)
        if not d.verdict.stable:
            print(f"{r:10.4g}  {d.verdict.advice()}")
            continue
        ideal, impl = d.design.margins, d.verdict.margins
        info = ct.step_info(d.to_control()["gamma", "r"])  # wheel-angle step r = 1 rad
        run = bb.simulate(d, {"theta0": math.radians(5.0), "t_end": 4.0})
        settle = run.summary.settling_time
        print(f"{r:10.4g} {d.design.K[1]:8.2f} {ideal.gain_min:6.2f}..{ideal.gain_max:<6.2f}"
              f" {impl.gain_min:6.2f}..{impl.gain_max:<6.2f} {impl.phase_deg:8.1f}"
              f" {info['RiseTime']:9.2f} {info['Overshoot']:8.1f}%"
              f" {'-' if settle is None else f'{settle:.2f}':>11}")
        frd = d.loop.frd()  # L(e^{jwTs}) by state-space solves on a dense grid
        resp = frd.frdata[0, 0]
        ax_mag.semilogx(frd.omega, ct.mag2db(np.abs(resp)), label=f"R = {r:.3g} 1/V^2")
        ax_ph.semilogx(frd.omega, np.degrees(np.unwrap(np.angle(resp))))
    ax_mag.set_xlim(1e-2, np.pi / d.design.Ts)  # up to the Nyquist frequency
    ax_mag.axhline(0.0, color="k", lw=0.5)
    ax_mag.set_ylabel("|L| [dB]")
    ax_ph.set_ylabel("angle L [deg]")
    ax_ph.set_xlabel("frequency [rad/s]")
    ax_mag.legend()
    ax_mag.set_title("The loop as implemented, broken at the plant input")
    path = out / "design_study.svg"
    fig.savefig(path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("."))
