"""Ready to flash: the verdict a real robot keeps.

*Stable as implemented* (:func:`balbot_cli.design.loop.verdict`) is necessary, not enough.  A
design is

``ready``
    stable as implemented **with the robot's latency** and every floor of
    ``[requirements]`` met;
``fragile``
    stable as implemented, but at least one floor fails (each failed floor is listed with
    its value and its threshold);
``unstable``
    the loop as implemented (with the latency) has an eigenvalue on or outside the unit
    circle.

The floors (defaults in :class:`balbot_cli.robot.params.Requirements`, README "Ready to flash"):

* margins of the loop as implemented broken at the plant input: lower and upper gain
  margin [dB], phase margin [deg], symmetric disk margin, peak ``|S|``;
* the reference scenarios (:mod:`balbot_cli.design.scenarios`: tilt recovery, ramped position
  step, voltage disturbance) on the linear loop as implemented, with the latency:

  - *voltage headroom*: the largest motor voltage (command plus disturbance) at most
    ``voltage_headroom`` times the **lowest** battery voltage of ``[tolerance] battery``
    (the robot must balance on an empty pack, not only on a nominal one);
  - *traction*: the ground force per wheel at most ``friction`` times its load.  The
    horizontal ground force on the robot is the rate of change of its momentum,
    ``F = M r gamma'' + (m_b l + 2 m_rot z_rot) theta''`` (``M`` the whole mass), shared
    by both wheels; the load is ``M g`` (the linear model's), so the ratio per wheel is
    ``|F| / (M g)``.  Accelerations at each sample ``t_k`` with each voltage the interval
    ``[t_k, t_{k+1})`` sees (the held command ``u[k-1-d]``, then ``u[k-d]``);
  - *settling*: the tilt recovery (``|theta| <= 2 %`` of the initial tilt) and the
    position step (``|r gamma - x*| <= 2 %`` of the step) settle within ``settling_time``
    (the verdict's own band: ``simulate``'s settled verdict asks |theta| <= 0.5 deg and the
    position within max(5 mm, 2 %) together, a different question).

The tilt recovery starts as the simulator starts it: released at rest at 5 deg, the
estimator reset to the first accelerometer reading (:func:`tilt_start`); without an
accelerometer (a gyro-only robot) reset to the tilt set-point, the only tilt it knows (it
learns the 5 deg only from what the gyro sees afterwards).

The scenarios are linear: within the headroom the voltage does not saturate and at the
scenarios' small angles the nonlinear robot follows the linear one (``simulate`` runs the
nonlinear robot with the firmware's controller).  The turn is not among the floors: the
yaw loop is decoupled in the planar model (its voltage is checked by ``simulate``).

Numbers only (numpy); :func:`readiness` is one design, the batched pieces serve the sweep.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..robot.sensors import imu_lever
from .scenarios import DISTURBANCE, DISTURBANCE_AT, STEP, T_END, TILT, ramp

__all__ = ["Floor", "ScenarioFigures", "Readiness", "readiness", "loop_inputs", "tilt_start",
           "scenario_figures", "lowest_battery", "peak_sensitivity", "LEVELS", "SETTLE_BAND"]

LEVELS = ("ready", "fragile", "unstable")
#: Settling band, a fraction of the initial tilt or of the step.
SETTLE_BAND = 0.02


@dataclass(frozen=True)
class Floor:
    """One requirement: ``value`` against ``limit`` (``kind`` "min": value >= limit)."""

    name: str
    value: float
    limit: float
    unit: str
    kind: Literal["min", "max"]

    @property
    def ok(self) -> bool:
        v = self.value
        if math.isnan(v):
            return False
        return v >= self.limit if self.kind == "min" else v <= self.limit

    def describe(self) -> str:
        op = "at least" if self.kind == "min" else "at most"
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.name} {_fmt(self.value)}{unit} (needs {op} {_fmt(self.limit)}{unit})"


def _fmt(v: float) -> str:
    return "inf" if v == math.inf else "nan" if math.isnan(v) else f"{v:.4g}"


@dataclass(frozen=True)
class ScenarioFigures:
    """What the floors read from one reference scenario (SI)."""

    name: str
    peak_voltage: float       # [V], command plus disturbance
    traction: float           # peak |F| / load per wheel [-]
    settling_time: float      # [s] (nan: not settled; 0: never left the band)


@dataclass(frozen=True)
class Readiness:
    """The ready-to-flash verdict (see the module docstring)."""

    level: Literal["ready", "fragile", "unstable"]
    failed: tuple[Floor, ...]
    floors: tuple[Floor, ...]
    scenarios: tuple[ScenarioFigures, ...]
    latency: float
    battery_low: float

    def summary(self) -> str:
        """One line: the level and what failed."""
        if self.level == "ready":
            return f"ready to flash (latency {self.latency * 1e3:.3g} ms, every floor met)"
        if self.level == "unstable":
            return (f"UNSTABLE as implemented with {self.latency * 1e3:.3g} ms of latency: do"
                    " not flash")
        return (f"FRAGILE (latency {self.latency * 1e3:.3g} ms): "
                + "; ".join(f.describe() for f in self.failed))


def lowest_battery(robot) -> float:
    """The lowest battery voltage of ``[tolerance] battery`` (its default when absent) [V]."""
    from ..robot.tolerance import Tolerance

    tol = robot.tolerance if robot.tolerance is not None else Tolerance()
    return float(tol.battery.lowest(robot.battery.voltage))


def loop_inputs(Phi: np.ndarray, Gamma: np.ndarray, K: np.ndarray, labels, ff,
                gamma_plant: np.ndarray):
    """Reference and disturbance columns of an implemented loop (batched over leading dims).

    Returns ``(A_cl, b_r, b_d, b_dprev, c_u, ff, d_u, oldest)``:
    ``xi[k+1] = A_cl xi + b_r r[k] + b_d d[k] + b_dprev d[k-1]``, command
    ``u[k] = c_u xi + ff r[k] + d_u d[k-1]``, with ``r`` the wheel-angle set-point [rad] and
    ``d`` a voltage added to the motor voltage over ``[t_k, t_{k+1})``: it drives the plant
    through the plain ZOH ``gamma_plant`` (``b_d``), and the accelerometer sampled at ``t_k``
    sees the voltage applied just before it, the held command plus ``d[k-1]`` (``b_dprev``,
    ``d_u``), as the simulator's does.  ``oldest``: the state of that held command.
    """
    phi, gam, k = np.asarray(Phi, float), np.asarray(Gamma, float), np.asarray(K, float)
    labels = tuple(labels)
    delays = [i for i, s in enumerate(labels) if s.startswith("u[k-")]
    oldest = delays[-1] if delays else labels.index("u_held")
    i_xi = labels.index("x_I") if "x_I" in labels else None
    ff = np.asarray(ff, float)
    a_cl = phi - gam @ k
    b_r = gam[..., 0] * ff[..., None]
    if i_xi is not None:
        b_r[..., i_xi] -= 1.0  # x_I += gamma_hat - r
    est = phi[..., :, oldest].copy()
    est[..., :4] = 0.0                       # plant rows: the whole ZOH of d[k] instead
    k_o = k[..., 0, oldest]
    b_dprev = est - gam[..., 0] * k_o[..., None]
    b_d = np.zeros_like(b_dprev)
    b_d[..., :4] = np.asarray(gamma_plant, float)[..., 0]
    return a_cl, b_r, b_d, b_dprev, -k[..., 0, :], ff, -k_o, oldest


def tilt_start(labels, theta0: float, A: np.ndarray, *, wheel_radius: float,
               imu_height: float, gravity: float, sensors: str = "both") -> np.ndarray:
    """The loop state of the tilt recovery at its first sample, as the simulator starts it:
    at rest at ``theta0``, just released (no voltage yet), the estimator reset to the first
    accelerometer tilt ``theta_a = theta0 - (r gamma'' + z theta'')/g`` (the falling
    robot's specific force, :func:`balbot_cli.robot.sensors.accel_tilt_linear`), its history on
    it, ``gamma_hat = gamma - theta + theta_hat``; integrator and filter states 0.  Without
    an accelerometer (``sensors == "gyro"``) the estimator starts at the tilt set-point,
    ``theta_a = 0`` here (the firmware assumes the robot upright at rest at start-up)."""
    from ..robot.sensors import accel_tilt_linear

    x0 = np.array([0.0, float(theta0), 0.0, 0.0])
    acc = np.asarray(A, float)[2:] @ x0
    if sensors == "gyro":
        theta_a = 0.0
    else:
        theta_a = accel_tilt_linear(theta0, acc[0], acc[1], r=wheel_radius, imu_z=imu_height,
                                    g=gravity)
    xi = np.zeros(len(labels))
    xi[:4] = x0
    for j, name in enumerate(labels):
        if name == "theta_acc_prev" or name.startswith("theta_hat["):
            xi[j] = theta_a
        elif name.startswith("gamma_hat["):
            xi[j] = -theta0 + theta_a
    return xi


def scenario_figures(loop, ff: float, *, A: np.ndarray, B: np.ndarray, gamma_plant,
                     plant, setpoint_speed: float, imu_height: float
                     ) -> tuple[ScenarioFigures, ...]:
    """Tilt recovery, ramped position step and voltage disturbance on the linear loop as
    implemented (module docstring); one batch of three runs, one matrix product a sample."""
    labels = loop.labels
    ts = float(loop.Ts)
    a_cl, b_r, b_d, b_dp, c_u, ffv, d_u, oldest = loop_inputs(
        loop.Phi, loop.Gamma, loop.K, labels, ff, gamma_plant)
    size = a_cl.shape[0]
    whole = sum(1 for s in labels if s.startswith("u[k-"))
    n = int(math.ceil(T_END / ts)) + 1
    r_w = float(plant.r)
    # inputs (3 runs, n samples): wheel-angle set-point and disturbance voltage
    ref = np.zeros((3, n))
    ref[1] = np.asarray(ramp(STEP, setpoint_speed, ts, n)) / r_w
    dist = np.zeros((3, n))
    dist[2, int(round(DISTURBANCE_AT / ts)):] = DISTURBANCE
    prev = np.zeros((3, n))            # d[k-1]: what the accelerometer saw at t_k
    prev[:, 1:] = dist[:, :-1]
    xi = np.zeros((3, size))
    xi[0] = tilt_start(labels, TILT, A, wheel_radius=r_w, imu_height=imu_height,
                       gravity=plant.g, sensors=getattr(loop, "sensors", "both"))
    states = np.empty((n, 3, size))
    u = np.empty((n, 3))
    for k in range(n):
        states[k] = xi
        u[k] = xi @ c_u + ffv * ref[:, k] + d_u * prev[:, k]
        xi = (xi @ a_cl.T + ref[:, k, None] * b_r + dist[:, k, None] * b_d
              + prev[:, k, None] * b_dp)
    # over [t_k, t_{k+1}) the motor sees the command held before t_k, u[k-1-d], then the
    # one that lands, u[k-d], each plus the disturbance of the interval
    held = states[:, :, oldest]
    landed = u if whole == 0 else np.vstack([np.zeros((whole, 3)), u[:n - whole]])
    volts = np.maximum(np.abs(held + dist.T), np.abs(landed + dist.T)).max(axis=0)
    volts = np.maximum(volts, np.abs(u + dist.T).max(axis=0))  # every command lands
    x = states[:, :, :4]
    acc_rows, acc_u = np.asarray(A, float)[2:], np.asarray(B, float)[2:, 0]
    m_tot = plant.m_b + 2.0 * plant.m_w + 2.0 * plant.m_rot
    lever = plant.mlz
    ratio = np.zeros(3)
    for v in (held + dist.T, landed + dist.T):
        acc = x @ acc_rows.T + v[..., None] * acc_u      # (n, 3, 2)
        f = np.abs(m_tot * r_w * acc[..., 0] + lever * acc[..., 1]) / (m_tot * plant.g)
        ratio = np.maximum(ratio, f.max(axis=0))
    t = np.arange(n) * ts
    settle = [_settling(t, x[:, 0, 1], 0.0, SETTLE_BAND * TILT),
              _settling(t, r_w * x[:, 1, 0], STEP, SETTLE_BAND * STEP),
              math.nan]
    return tuple(ScenarioFigures(name, float(volts[i]), float(ratio[i]), settle[i])
                 for i, name in enumerate(("tilt", "step", "disturbance")))


def _settling(t: np.ndarray, y: np.ndarray, target: float, band: float) -> float:
    outside = np.abs(y - target) > band
    if not outside.any():
        return 0.0
    last = int(np.nonzero(outside)[0][-1])
    return math.nan if last == len(t) - 1 else float(t[last + 1])


def readiness(verdict, loop, design, *, A: np.ndarray, B: np.ndarray, plant, robot,
              peak_s: float | None = None) -> Readiness:
    """The ready-to-flash verdict of one design (see the module docstring).

    ``verdict``: :class:`balbot_cli.design.loop.Verdict` of ``loop`` (with the latency);
    ``design``: the :class:`balbot_cli.design.lqr.Design` (``K``, ``Nx``, ``Nu``, ``Gamma``);
    ``peak_s``: peak ``|S|`` of the implemented loop when already known (``None``:
    :func:`peak_sensitivity` of ``loop``).
    """
    req = robot.requirements
    v_low = lowest_battery(robot)
    latency = float(getattr(loop, "latency", 0.0))
    if not verdict.stable:
        return Readiness(level="unstable", failed=(), floors=(), scenarios=(), latency=latency,
                         battery_low=v_low)
    m = verdict.margins

    def db(k: float) -> float:
        return 20.0 * math.log10(k)

    floors = [
        Floor("lower gain margin", -db(m.gain_min) if m.gain_min > 0 else math.inf,
              req.gain_margin_down, "dB", "min"),
        Floor("upper gain margin", db(m.gain_max) if math.isfinite(m.gain_max) else math.inf,
              req.gain_margin_up, "dB", "min"),
        Floor("phase margin", m.phase_deg, math.degrees(req.phase_margin), "deg", "min"),
        Floor("disk margin", m.disk_alpha, req.disk_margin, "", "min"),
        Floor("peak |S|", float(peak_sensitivity(loop.Phi, loop.Gamma, loop.K)
                                if peak_s is None else peak_s), req.peak_sensitivity, "",
              "max"),
    ]
    ff = float(design.Nu + np.asarray(design.K) @ np.asarray(design.Nx))
    figs = scenario_figures(loop, ff, A=A, B=B, gamma_plant=np.asarray(design.Gamma),
                            plant=plant, setpoint_speed=robot.setpoints.speed,
                            imu_height=imu_lever(robot.imu.position, plant.theta_trim))
    v_peak = max(f.peak_voltage for f in figs)
    worst = max(figs, key=lambda f: f.peak_voltage)
    floors.append(Floor(f"peak voltage ({worst.name})", v_peak,
                        req.voltage_headroom * v_low, "V", "max"))
    grip = max(figs, key=lambda f: f.traction)
    floors.append(Floor(f"ground force / load ({grip.name})", grip.traction, req.friction, "",
                        "max"))
    for f in figs[:2]:
        value = math.inf if math.isnan(f.settling_time) else f.settling_time
        floors.append(Floor(f"settling time ({f.name})", value, req.settling_time, "s", "max"))
    failed = tuple(f for f in floors if not f.ok)
    return Readiness(level="fragile" if failed else "ready", failed=failed, floors=tuple(floors),
                     scenarios=figs, latency=latency, battery_low=v_low)


def peak_sensitivity(Phi: np.ndarray, Gamma: np.ndarray, K: np.ndarray) -> float:
    """Peak ``|S(e^{jw})|``, ``S = 1/(1 + L)``, of a stable loop broken at the input.

    ``S = det(zI - Phi) / det(zI - Phi + Gamma K)`` (the determinant lemma of the rank-one
    loop): a product over the open- and closed-loop poles on the margins' dense grid, the
    largest refined by golden section.  Finite where ``L`` has poles on the circle.
    """
    from .lqr import _frequency_grid, golden_max

    phi, gam, k = np.asarray(Phi, float), np.asarray(Gamma, float), np.asarray(K, float)
    cl = np.linalg.eigvals(phi - gam @ k)
    ol = np.linalg.eigvals(phi)

    def mag(w: np.ndarray) -> np.ndarray:
        z = np.exp(1j * np.asarray(w, float))[..., None]
        return np.prod(np.abs(z - ol) / np.abs(z - cl), axis=-1)

    w = _frequency_grid()
    vals = mag(w)
    i = int(np.argmax(vals))
    peak = float(vals[i])
    lo, hi = float(w[max(i - 1, 0)]), float(w[min(i + 1, len(w) - 1)])
    if hi > lo:
        _, best = golden_max(lambda x: float(mag(np.array(x))), lo, hi, xtol=1e-13)
        peak = max(peak, best)
    return peak


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


