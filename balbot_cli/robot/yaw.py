"""Yaw (turning) model of the robot, the yaw PI design and its interaction with balancing.

**Model.**  Linearized at the upright equilibrium at rest, yaw decouples from pitch for
a robot symmetric about its x-z plane.  With both wheels rolling without slipping on a
flat floor, a yaw rate :math:`\\dot\\psi` (about the vertical, positive turning left,
toward +y) spins the wheels in opposite directions,
:math:`\\dot\\gamma_{r,l} = \\pm \\frac{w}{2r}\\dot\\psi`, with ``w`` the track width
(twice the wheel's ``y``) and ``r`` the rolling radius.  The kinetic energy
:math:`\\tfrac12 J_\\psi \\dot\\psi^2` gives the yaw inertia

.. math::

    J_\\psi = \\sum_{parts} \\left[I_{zz,i} + m_i (x_i^2 + y_i^2)\\right]
      + 2\\left[I_{zz,w} + m_w (x_w^2 + y_w^2)\\right]
      + 2\\left[I_{zz,rot} + m_{rot} (x_{rot}^2 + y_{rot}^2)\\right]
      + 2\\left(\\frac{w}{2r}\\right)^2 \\left(I_{yy,w} + N^2 I_{yy,rot} + J_{ref}\\right)

(the parts' own moments about their vertical axes, their parallel-axis terms about the
robot's vertical axis through the axle midpoint, and the wheels' and rotors' spin: a
rotor turns ``N`` times its wheel relative to the body; ``J_ref``, a gearmotor's reflected
inertia ``motor.reflected_inertia``, turns with the wheel relative to the body).  The
motors in differential mode, ``u_r = u_Sigma + u_Delta``, ``u_l = u_Sigma - u_Delta``,
act through the virtual work of the two wheel torques:

.. math::

    J_\\psi \\ddot\\psi = -b_\\psi \\dot\\psi + k_\\psi u_\\Delta, \\quad
    k_\\psi = \\frac{w}{r}\\frac{N k_t}{R_a}, \\quad
    b_\\psi = \\frac{w^2}{2 r^2}\\left(\\frac{N^2 k_t k_e}{R_a} + B + B_w\\right)

with ``B`` the gearbox friction (``[friction] gearbox + N^2 B_m``) and ``B_w`` the rolling
friction per wheel.  State ``[psi, psi_dot]``, input ``u_Delta`` [V]; poles ``0`` and
``-b_psi / J_psi``.  No scrub torque: point contacts (MuJoCo's ``condim="3"``).

**Design.**  The firmware's PI (:class:`balbot_cli.estimate.filters.YawController`,
``u_Delta[k] = kp e[k] + ki x[k]``, ``x[k+1] = x[k] + Ts e[k]``) on the exact ZOH
discretization ``G(z)`` of the model.  From ``[yaw] bandwidth`` (the loop's crossover
frequency ``f_c``) and ``damping`` ``zeta`` (a phase margin through the standard
second-order loop, :func:`phase_margin_of_damping`), the gains solve
``C(z_c) G(z_c) = -e^{j PM}`` at ``z_c = e^{j 2 pi f_c Ts}`` exactly: one complex
equation, two real unknowns, with ``C(z) = kp + ki Ts / (z - 1)``.

**Interaction.**  The yaw loop's peak ``|u_Delta|`` after a heading step, against the
balance loop's peak common-mode voltage: while ``|u_Sigma| + |u_Delta| <= V_bus`` the
wheels' clipping (:class:`balbot_cli.firmware.controller.Controller`) leaves the common mode
intact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import DesignError, ParameterError
from .bodies import RobotBodies, robot_bodies, rotated_y
from .plant import PlantParams, plant_params

__all__ = ["YawInertia", "YawModel", "YawGains", "YawDesign", "YawStep", "Interaction",
           "yaw_inertia", "yaw_model", "discretize_yaw", "phase_margin_of_damping", "design_pi",
           "yaw_design", "yaw_gains", "loop_margins", "yaw_step", "interaction"]


# --------------------------------------------------------------------------- model
@dataclass(frozen=True)
class YawInertia:
    """Yaw inertia about the vertical axis through the axle midpoint [kg m^2].

    ``body``: the body parts' ``Izz`` plus parallel-axis terms; ``wheels``, ``rotors``:
    both wheels' / rotors' ``Izz`` and parallel-axis terms (as bodies carried round);
    ``spin``: the wheels' and rotors' spin, ``2 (w/2r)^2 (I_yy,w + N^2 I_yy,rot + J_ref)``
    (``J_ref``: the reflected inertia, ``motor.reflected_inertia``).
    """

    body: float
    wheels: float
    rotors: float
    spin: float

    @property
    def total(self) -> float:
        return self.body + self.wheels + self.rotors + self.spin


@dataclass(frozen=True, eq=False)
class YawModel:
    """``J psi'' = -b psi' + k u_Delta`` (module docstring); ``A`` (2x2), ``B`` (2x1)."""

    inertia: YawInertia
    J: float
    b: float
    k: float
    track: float
    r: float
    A: np.ndarray
    B: np.ndarray
    poles: np.ndarray

    @property
    def time_constant(self) -> float:
        """``J / b`` [s]: the yaw rate's mechanical time constant."""
        return self.J / self.b if self.b > 0 else math.inf


def _about_vertical(mass: float, com: np.ndarray, inertia: np.ndarray) -> float:
    """``Izz + m (x^2 + y^2)``: moment about the body z axis through the origin."""
    return float(inertia[2, 2] + mass * (com[0] ** 2 + com[1] ** 2))


def yaw_inertia(bodies: RobotBodies, plant: PlantParams) -> YawInertia:
    """:class:`YawInertia` of the robot (module docstring for the formula), at its trim
    tilt (the body parts and rotors turned about the axle by ``plant.theta_trim``).

    A rotor of mass 0 is lumped into the body (its carried-round inertia is in the body's
    ``Izz``): only its spin counts.

    Raises
    ------
    ParameterError
        When a part leaves its ``Izz`` out (``moments`` with ``Iyy`` only): the planar model
        does not need it, the yaw model does.
    """
    def vertical(rb, key):
        v = _about_vertical(rb.mass, rb.com, rb.inertia)
        if not math.isfinite(v):
            raise ParameterError(
                f"{key}: the yaw model needs the moment Izz of {rb.name!r}, which the file"
                " leaves out (give shape.Izz, or shape.moments = [Ixx, Iyy, Izz])", key=key)
        return v

    parts, rt = bodies.parts, bodies.rotor
    if plant.theta_trim != 0.0:
        # balancing at the trim tilt: the body-fixed parts (and the rotors on them) turned
        # about the axle by theta_trim; the wheels are symmetric about their spin axis y
        parts = tuple(rotated_y(p, plant.theta_trim) for p in parts)
        rt = rotated_y(rt, plant.theta_trim)
    body = sum(vertical(p, "body") for p in parts)
    w = bodies.wheel
    spin_ratio = plant.w / (2.0 * plant.r)
    rotors = 0.0 if rt.mass == 0 else 2.0 * vertical(rt, "rotor")
    return YawInertia(
        body=float(body),
        wheels=2.0 * vertical(w, "wheel"),
        rotors=rotors,
        spin=2.0 * spin_ratio ** 2 * (float(w.inertia[1, 1])
                                      + plant.N ** 2 * float(rt.inertia[1, 1]) + plant.J_ref),
    )


def yaw_model(robot=None, bodies: RobotBodies | None = None,
              plant: PlantParams | None = None) -> YawModel:
    """The linear yaw model of ``robot`` (or of given ``bodies`` and ``plant``)."""
    if bodies is None:
        bodies = robot_bodies(robot)
    if plant is None:
        plant = plant_params(robot, bodies)
    inertia = yaw_inertia(bodies, plant)
    j = inertia.total
    m = plant.motor
    w, r, n = plant.w, plant.r, plant.N
    k = (w / r) * n * m.k_t / m.R_a
    b = (w * w / (2.0 * r * r)) * (n * n * m.k_t * m.k_e / m.R_a + plant.B + plant.B_w)
    a_mat = np.array([[0.0, 1.0], [0.0, -b / j]])
    b_mat = np.array([[0.0], [k / j]])
    poles = np.array([-b / j, 0.0])
    return YawModel(inertia=inertia, J=j, b=b, k=k, track=w, r=r, A=a_mat, B=b_mat,
                    poles=poles)


def discretize_yaw(model: YawModel, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH ``(Phi, Gamma)`` of the yaw model, in closed form.

    With ``a = b/J`` and ``c = k/J``: ``Phi = [[1, (1 - e)/a], [0, e]]``,
    ``Gamma = c [(ts - (1 - e)/a)/a, (1 - e)/a]``, ``e = exp(-a ts)``.
    """
    a = model.b / model.J
    c = model.k / model.J
    e = math.exp(-a * ts)
    f = -math.expm1(-a * ts) / a if a > 0 else ts  # (1 - e)/a, accurate for small a ts
    g = (ts - f) / a if a > 0 else ts * ts / 2.0
    phi = np.array([[1.0, f], [0.0, e]])
    gam = np.array([[c * g], [c * f]])
    return phi, gam


# --------------------------------------------------------------------------- design
@dataclass(frozen=True)
class YawGains:
    """``kp`` [V/rad], ``ki`` [V/(rad s)], and where they come from (``"given"``/``"specs"``)."""

    kp: float
    ki: float
    source: str


@dataclass(frozen=True)
class Margins:
    """Discrete loop margins: gain margin (ratio, ``inf`` if none), phase margin [deg],
    crossover and phase-crossover frequencies [Hz] (``None`` if none)."""

    gain_margin: float
    phase_margin: float | None
    crossover: float | None
    phase_crossover: float | None


@dataclass(frozen=True, eq=False)
class YawDesign:
    """The yaw PI on the model: gains, closed-loop poles (z), margins, specs used."""

    model: YawModel
    gains: YawGains
    Ts: float
    poles: np.ndarray
    stable: bool
    margins: Margins
    bandwidth: float | None
    damping: float | None


def phase_margin_of_damping(zeta: float) -> float:
    """Phase margin [deg] of the loop ``wn^2 / (s (s + 2 zeta wn))`` with damping ``zeta``.

    ``PM = atan(2 zeta / sqrt(sqrt(1 + 4 zeta^4) - 2 zeta^2))`` (0.5 -> 51.8 deg,
    0.7 -> 65.2 deg).
    """
    z2 = zeta * zeta
    return math.degrees(math.atan2(2.0 * zeta, math.sqrt(math.sqrt(1.0 + 4.0 * z2 * z2)
                                                          - 2.0 * z2)))


def _plant_freq(model: YawModel, ts: float, z: np.ndarray) -> np.ndarray:
    phi, gam = discretize_yaw(model, ts)
    # G(z) = [1 0] (zI - Phi)^-1 Gamma, Phi upper triangular
    p11, p12, p22 = phi[0, 0], phi[0, 1], phi[1, 1]
    g1, g2 = gam[0, 0], gam[1, 0]
    return (g1 * (z - p22) + p12 * g2) / ((z - p11) * (z - p22))


def _pi_freq(kp: float, ki: float, ts: float, z: np.ndarray) -> np.ndarray:
    return kp + ki * ts / (z - 1.0)


def design_pi(model: YawModel, ts: float, bandwidth: float, damping: float) -> YawGains:
    """PI gains placing the discrete loop's crossover at ``bandwidth`` [Hz] with the phase
    margin of ``damping`` (module docstring).

    Raises
    ------
    DesignError
        When no PI with ``kp, ki >= 0`` gives that crossover and margin (the bandwidth is
        too high for the sample rate or the margin asks for phase lead).
    """
    if not (bandwidth > 0 and bandwidth < 0.5 / ts):
        raise DesignError(f"yaw.bandwidth: must be between 0 and the Nyquist frequency"
                          f" {0.5 / ts:g} Hz (got {bandwidth:g} Hz)")
    if not 0 < damping < 2:
        raise DesignError(f"yaw.damping: must be between 0 and 2 (got {damping:g})")
    pm = math.radians(phase_margin_of_damping(damping))
    zc = np.exp(1j * 2.0 * math.pi * bandwidth * ts)
    c = -np.exp(1j * pm) / _plant_freq(model, ts, np.array([zc]))[0]
    h = ts / (zc - 1.0)
    # kp + ki h = c, kp and ki real
    ki = c.imag / h.imag
    kp = c.real - ki * h.real
    if kp < 0 or ki < 0:
        raise DesignError(
            f"yaw: no PI with kp, ki >= 0 gives crossover {bandwidth:g} Hz and damping"
            f" {damping:g} (phase margin {math.degrees(pm):.1f} deg): got kp = {kp:.3g},"
            f" ki = {ki:.3g}; lower yaw.bandwidth or yaw.damping")
    return YawGains(kp=float(kp), ki=float(ki), source="specs")


def loop_margins(model: YawModel, gains: YawGains, ts: float, n: int = 20000) -> Margins:
    """Margins of ``L(z) = C(z) G(z)`` on the unit circle (dense grid, then bisection)."""
    w = np.linspace(1e-4, math.pi, n) / ts  # rad/s up to Nyquist
    z = np.exp(1j * w * ts)
    loop = _pi_freq(gains.kp, gains.ki, ts, z) * _plant_freq(model, ts, z)

    def l_at(wi):
        zi = np.exp(1j * wi * ts)
        return complex(_pi_freq(gains.kp, gains.ki, ts, zi) * _plant_freq(model, ts, zi))

    def refine(f, lo, hi):
        flo = f(lo)
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if (f(mid) > 0) == (flo > 0):
                lo, flo = mid, f(mid)
            else:
                hi = mid
        return 0.5 * (lo + hi)

    mag = np.abs(loop)
    pm = wc = None
    idx = np.flatnonzero((mag[:-1] - 1.0) * (mag[1:] - 1.0) <= 0)
    if idx.size:
        i = idx[0]
        wc = refine(lambda wi: abs(l_at(wi)) - 1.0, w[i], w[i + 1])
        pm = math.degrees(math.pi + np.angle(l_at(wc)) % (-2 * math.pi))
        pm = (pm + 180.0) % 360.0 - 180.0
    gm, wp = math.inf, None
    im = loop.imag
    jdx = np.flatnonzero((im[:-1] * im[1:] <= 0) & (loop.real[:-1] < 0))
    if jdx.size:
        j = jdx[0]
        wp = refine(lambda wi: l_at(wi).imag, w[j], w[j + 1])
        gm = 1.0 / abs(l_at(wp).real)
    elif loop.real[-1] < 0 and abs(im[-1]) < 1e-12 * mag[-1]:
        wp, gm = w[-1], 1.0 / abs(loop.real[-1])
    tau = 2.0 * math.pi
    return Margins(gain_margin=float(gm), phase_margin=None if pm is None else float(pm),
                   crossover=None if wc is None else float(wc / tau),
                   phase_crossover=None if wp is None else float(wp / tau))


def closed_loop(model: YawModel, gains: YawGains, ts: float) -> np.ndarray:
    """State matrix of the discrete closed loop, state ``[psi, psi_dot, x]`` (``x`` the PI
    integrator), ``psi_ref = 0``: ``u = -kp psi + ki x``, ``x+ = x - Ts psi``."""
    phi, gam = discretize_yaw(model, ts)
    a = np.zeros((3, 3))
    a[:2, :2] = phi
    a[:2, 0] -= gam[:, 0] * gains.kp
    a[:2, 2] = gam[:, 0] * gains.ki
    a[2, 0] = -ts
    a[2, 2] = 1.0
    return a


#: ``[yaw] damping`` when the file gives a bandwidth alone.
DEFAULT_DAMPING = 0.7


def yaw_design(robot, model: YawModel | None = None, ts: float | None = None) -> YawDesign:
    """The yaw PI of ``robot``: designed from ``[yaw] bandwidth``/``damping`` when given,
    else the given ``kp``/``ki``; with its closed-loop poles and margins."""
    model = model or yaw_model(robot)
    ts = float(robot.design.ts if ts is None else ts)
    bw = getattr(robot.yaw, "bandwidth", None)
    zeta = getattr(robot.yaw, "damping", None)
    gains = _gains(robot, model, ts)
    poles = np.linalg.eigvals(closed_loop(model, gains, ts))
    poles = poles[np.lexsort((poles.imag, -np.abs(poles)))]
    return YawDesign(model=model, gains=gains, Ts=ts, poles=poles,
                     stable=bool(np.max(np.abs(poles)) < 1.0),
                     margins=loop_margins(model, gains, ts), bandwidth=bw,
                     damping=(DEFAULT_DAMPING if zeta is None else zeta) if bw is not None
                     else None)


def yaw_gains(robot, bodies: RobotBodies | None = None, plant: PlantParams | None = None,
              ts: float | None = None) -> YawGains:
    """The gains the controller runs: ``[yaw] kp, ki``, or designed from the specs."""
    if getattr(robot.yaw, "bandwidth", None) is None:
        return _gains(robot, None, 0.0)
    return _gains(robot, yaw_model(robot, bodies, plant),
                  float(robot.design.ts if ts is None else ts))


def _gains(robot, model: YawModel | None, ts: float) -> YawGains:
    y = robot.yaw
    if getattr(y, "bandwidth", None) is None:
        return YawGains(kp=float(y.kp), ki=float(y.ki), source="given")
    return design_pi(model, ts, y.bandwidth, DEFAULT_DAMPING if y.damping is None else y.damping)


# --------------------------------------------------------------------------- response
@dataclass(frozen=True, eq=False)
class YawStep:
    """Decoupled linear yaw response: ``t`` (n,), ``psi``, ``psi_dot`` (n,), ``u`` (n,)
    the differential voltage held over ``[t_k, t_{k+1})`` [V]."""

    t: np.ndarray
    psi: np.ndarray
    psi_dot: np.ndarray
    u: np.ndarray


def yaw_step(model: YawModel, gains: YawGains, ts: float, *, psi0: float, t_end: float,
             v_max: float | None = None) -> YawStep:
    """The discrete yaw loop from heading error ``psi0`` (``psi_ref = 0``), exact ZOH.

    ``u_Delta`` is clipped to ``+-v_max`` when given (the wheels' clipping with the common
    mode at 0).  This is balbot's yaw trajectory for the MuJoCo comparison: balbot's
    nonlinear simulator is planar.
    """
    phi, gam = discretize_yaw(model, ts)
    n = int(math.floor(t_end / ts + 1e-9)) + 1
    x = np.array([float(psi0), 0.0])
    xi = 0.0
    out = np.empty((n, 3))
    for k in range(n):
        e = -x[0]
        u = gains.kp * e + gains.ki * xi
        xi += ts * e
        if v_max is not None:
            u = min(max(u, -v_max), v_max)
        out[k] = (x[0], x[1], u)
        x = phi @ x + gam[:, 0] * u
    return YawStep(t=np.arange(n) * ts, psi=out[:, 0], psi_dot=out[:, 1], u=out[:, 2])


@dataclass(frozen=True)
class Interaction:
    """Worst-case demands of a heading step (module docstring).

    ``yaw_peak``, ``balance_peak``, ``v_bus`` [V]; ``traction_peak`` [N]: the largest
    horizontal ground force a wheel must carry to turn the robot (the yaw torque
    ``F w = J_c psi''`` with ``J_c`` the carried-round inertia: the spin inertia is driven by
    the motors directly); ``traction_limit`` [N]: ``mu m g / 2``, friction on one wheel's
    share of the weight.
    """

    heading_step: float
    yaw_peak: float
    balance_peak: float
    v_bus: float
    traction_peak: float = 0.0
    traction_limit: float = math.inf

    @property
    def slips(self) -> bool:
        """The turn asks more of the ground than friction gives: the wheels slip."""
        return self.traction_peak > self.traction_limit

    @property
    def headroom(self) -> float:
        """``V_bus - balance_peak - yaw_peak``: negative means a wheel clips."""
        return self.v_bus - self.balance_peak - self.yaw_peak

    @property
    def ok(self) -> bool:
        return self.headroom >= 0.0


def interaction(design: YawDesign, *, heading_step: float, balance_peak: float,
                v_bus: float, t_end: float = 5.0, mass: float | None = None,
                gravity: float = 9.81, friction: float = 1.0) -> Interaction:
    """Peak ``|u_Delta|`` of a heading step of ``heading_step`` [rad] (unclipped linear
    loop) against the balance loop's peak common-mode voltage ``balance_peak`` [V]; and,
    given the robot's ``mass`` [kg], the peak ground force per wheel against friction."""
    m = design.model
    step = yaw_step(m, design.gains, design.Ts, psi0=heading_step, t_end=t_end)
    psi_dd = (-m.b * step.psi_dot + m.k * step.u) / m.J  # at each sample, start of the hold
    carried = m.J - m.inertia.spin
    limit = math.inf if mass is None else friction * mass * gravity / 2.0
    return Interaction(heading_step=float(heading_step),
                       yaw_peak=float(np.max(np.abs(step.u))),
                       balance_peak=float(balance_peak), v_bus=float(v_bus),
                       traction_peak=float(carried * np.max(np.abs(psi_dd)) / m.track),
                       traction_limit=float(limit))


# --------------------------------------------------------------------------- rendering
def _poles(p) -> list[list[float]]:
    return [[float(z.real) + 0.0, float(z.imag) + 0.0] for z in np.asarray(p, complex)]


def _opt(v):
    return None if v is None or not math.isfinite(v) else float(v)


