"""Filter study: which complementary tilt filter the lab robot's controller tolerates.

For each order and discretization at the lab's crossover: the steady-state tilt error per
rad/s of gyro bias (closed form, balbot) and H(1) from python-control's ``dcgain``; the
properties the method loses (balbot's warnings); the verdict of the lab design closed with
that filter; then the crossover at which the first-order filter makes the loop as
implemented unstable.  Bode plots of H and 1 - H go to ``filter_study.svg`` in the folder
given (default: the current folder).

    python examples/filter_study.py [OUTPUT_FOLDER]
"""

import sys
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no display needed
import control as ct  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import balbot_cli.api as bb  # noqa: E402


def main(out: Path) -> None:
    robot = bb.load_robot()
    lab = bb.design(robot)
    fc = lab.filter.tilt.fc
    fig, (ax_lp, ax_hp) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    w = np.geomspace(1e-2, np.pi / lab.design.Ts, 400)
    print(f"crossover {fc:g} Hz, Ts = {lab.design.Ts:g} s")
    print(f"{'order':>5} {'method':>15} {'H(1)':>6} {'bias err [rad per rad/s]':>25}"
          f" {'as implemented':>15}  lost")
    for order in (1, 2, 3):
        for method in ("backward-euler", "tustin", "zoh"):
            with warnings.catch_warnings(record=True) as caught:  # BalbotWarning: lost
                warnings.simplefilter("always")                   # properties
                f = bb.filter_design(robot, order=order, method=method)
                v = bb.verdict(lab, estimator=f)
            lost = sorted({word for w in caught for word in ("bias", "drift")
                           if word in str(w.message)})
            h, hp, _ = f.to_control()
            print(f"{order:5d} {method:>15} {ct.dcgain(h):6.3f}"
                  f" {f.tilt.bias_error.value:25.3g}"
                  f" {'stable' if v.stable else 'UNSTABLE':>15}  {', '.join(lost) or '-'}")
            if method == "backward-euler":
                for ax, tf in ((ax_lp, h), (ax_hp, hp)):
                    mag = np.abs(tf(np.exp(1j * w * f.tilt.Ts)))
                    ax.loglog(w, mag, label=f"order {order}")
    # the first-order filter: the highest crossover the loop as implemented tolerates
    fcs = [float(x) for x in np.round(np.geomspace(0.05, 5.0, 12), 3)]
    stable = [bb.verdict(lab, estimator={"order": 1, "fc": x}).stable for x in fcs]
    ok = [x for x, s in zip(fcs, stable, strict=True) if s]
    bad = [x for x, s in zip(fcs, stable, strict=True) if not s]
    print(f"order 1, backward Euler: stable as implemented at fc = {ok} Hz,"
          f" unstable at {bad} Hz")
    ax_lp.set_ylabel("|H|  (accelerometer)")
    ax_hp.set_ylabel("|1 - H|  (gyro)")
    ax_hp.set_xlabel("frequency [rad/s]")
    ax_lp.legend()
    ax_lp.set_title(f"Complementary tilt filters, backward Euler, fc = {fc:g} Hz")
    path = out / "filter_study.svg"
    fig.savefig(path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("."))
