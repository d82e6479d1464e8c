"""The planar balancing-robot model of the lab handout, with the DC-motor actuator.

Generalized coordinates ``q = [gamma, theta]``: gamma is the common wheel angle
(pitch of the wheels w.r.t. the vertical) and theta the body tilt, both [rad];
positive theta tilts the body toward +x, where positive gamma rolls the robot
(x_v = r gamma).  State ``x = [gamma, theta, gamma_dot, theta_dot]``; input
``u_a`` [V], the armature voltage applied to both motors.

Nonlinear equations of motion (handout):

.. math::

    M(q)\\ddot q + C(q, \\dot q)\\dot q + F_v' \\dot q + g(q) = \\tau' ,

    M_{11} = 2 I_{w} + 2 N^2 I_{rot} + 2 J_{ref} + (m_b + 2 m_w + 2 m_{rot}) r^2

    M_{12} = M_{21} = 2 N (1 - N) I_{rot} - 2 J_{ref} + (m_b l + 2 m_{rot} z_{rot}) r \\cos\\theta

    M_{22} = I_{b} + 2 (1 - N)^2 I_{rot} + 2 J_{ref} + m_b l^2 + 2 m_{rot} z_{rot}^2

    C_{12} = -(m_b l + 2 m_{rot} z_{rot}) r \\sin\\theta \\, \\dot\\theta, \\quad
    g(q) = [0, -(m_b l + 2 m_{rot} z_{rot}) g \\sin\\theta]^T

    F_v = \\begin{bmatrix} 2(B + B_w) & -2B \\\\ -2B & 2B \\end{bmatrix}, \\quad
    F_v' = F_v + \\frac{2 N^2 k_t k_e}{R_a}\\begin{bmatrix} 1 & -1 \\\\ -1 & 1\\end{bmatrix},
    \\quad \\tau' = \\frac{2 N k_t}{R_a} [1, -1]^T u_a

with B the gearbox friction (load-side gearbox friction plus N² times the motor-side
friction B_m) and B_w the rolling friction.  Inductance is neglected (L_a/R_a << 1).

**Reflected inertia.**  A rotor turns at ``theta_dot + N (gamma_dot - theta_dot)`` (its
absolute rate: the handout's ``I_rot`` terms).  Published models often write a gearmotor's
inertia instead as ``J_ref`` at the output shaft turning with the *relative* angle,
kinetic energy ``J_ref (gamma_dot - theta_dot)² / 2`` per motor (NXTway-GS's ``J_m``): the
high-ratio limit, dropping the rotor's ``N I_rot`` coupling with the body's own rotation.
``motor.reflected_inertia`` gives it (``J_ref``, 0 by default), beside or instead of
``[rotor]``; MuJoCo's ``armature`` on the wheel joint is the same term
(:mod:`balbot_cli.sim.mjcf`).

**Trim tilt.**  A body whose centre of mass is off the body z axis balances tilted.  With
the first moment of every pitching part (the composite body and both rotors, whose CoMs
ride on the body) ``S = m_b r_b + 2 m_rot r_rot = (S_x, S_z)`` in {b}, gravity's moment
about the axle, ``-g (S_x cos theta + S_z sin theta)``, vanishes at the trim tilt

.. math::

    \\theta_{trim} = -\\arctan(S_x / S_z)

(a CoM forward of the axle, ``S_x > 0``, makes the robot lean back: ``theta_trim < 0``).
Rotating every body-fixed part about the axle (y) by ``theta_trim`` gives a robot whose
first moment lies on its z axis, and the pitch inertia about the axle does not change
under that rotation; so the Lagrangian written in ``theta' = theta - theta_trim`` is
exactly the handout's with, ``u = (-sin theta_trim, cos theta_trim)`` the body-frame
direction that is vertical at trim and ``d_i = r_i . (cos theta_trim, sin theta_trim)``
the distance of a CoM from that line,

.. math::

    l = r_b \\cdot u, \\quad z_{rot} = r_{rot} \\cdot u, \\quad
    I_b = I_{b,yy} + m_b d_b^2 + 2 m_{rot} d_{rot}^2 .

The state's ``theta`` is then ``theta'``, the tilt from the trim (the linear model is
linearized at ``theta' = 0``); the body's true tilt is ``theta' + theta_trim``, what a body-
fixed IMU sees (:attr:`PlantParams.theta_trim`).  A centred robot has ``theta_trim = 0``
exactly and the constants of the handout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..errors import ParameterError
from .bodies import RobotBodies, robot_bodies
from .params import Motor, Robot

__all__ = [
    "STATES",
    "MAX_TRIM",
    "MotorModel",
    "PlantParams",
    "LinearModel",
    "motor_model",
    "plant_params",
    "trim_tilt",
    "linear_model",
    "mass_matrix",
    "coriolis_matrix",
    "gravity_vector",
    "friction_matrix",
    "input_vector",
    "state_derivative",
    "energy",
]

STATES = ("gamma", "theta", "gamma_dot", "theta_dot")
STATE_UNITS = ("rad", "rad", "rad/s", "rad/s")

#: The largest trim tilt balbot designs at [rad] (30 deg): beyond it the linearization's
#: small-angle range would reach the floor.
MAX_TRIM = math.radians(30.0)


@dataclass(frozen=True)
class MotorModel:
    """DC-motor constants, motor side.

    R_a [ohm], k_t [N m/A], k_e [V s/rad], B_m viscous friction [N m s/rad].
    """

    R_a: float
    k_t: float
    k_e: float
    B_m: float


def motor_model(motor: Motor) -> MotorModel:
    """Motor constants from the parameter file, deriving them from datasheet values.

    From the datasheet (torque and speed at the gearbox output, ratio N), as in the lab:
    ``R_a = U_N / I_s``, ``k_t = (tau_s / N) / I_s``, ``k_e = (U_N - R_a I_0) / omega_0``
    and ``B_m = k_t I_0 / omega_0`` with ``omega_0 = N omega_out`` the motor-side no-load speed.
    """
    if motor.constants is not None:
        c = motor.constants
        return MotorModel(c.resistance, c.torque_constant, c.back_emf_constant, c.friction)
    d = motor.datasheet
    assert d is not None
    n = motor.gear_ratio
    r_a = d.nominal_voltage / d.stall_current
    tau_s, omega_0 = d.at_motor_shaft(n)  # datasheet.at / datasheet.ratio
    k_t = tau_s / d.stall_current
    k_e = (d.nominal_voltage - r_a * d.no_load_current) / omega_0
    b_m = k_t * d.no_load_current / omega_0
    return MotorModel(r_a, k_t, k_e, b_m)


@dataclass(frozen=True)
class PlantParams:
    """The physical constants of the planar model (SI).

    m_b, l, I_b: body mass, CoM height above the wheel axis, pitch inertia about its CoM;
    m_w, I_w, r: one wheel's mass, spin inertia, rolling radius; w: wheel distance;
    m_rot, I_rot, z_rot: one rotor's mass, spin inertia, CoM height;
    N: gear ratio; B: gearbox friction (load side, incl. N² B_m); B_w: rolling friction;
    J_ref: one gearmotor's reflected inertia at the output shaft, turning with the wheel's
    angle relative to the body (``motor.reflected_inertia``; kinetic energy
    ``J_ref (gamma_dot - theta_dot)²`` for both motors, the high-ratio limit of a rotor);
    g: gravity; motor: the DC-motor constants; theta_trim: the trim tilt [rad], the body's
    true tilt at the equilibrium (module docstring: with ``theta_trim != 0``, ``l``,
    ``z_rot`` and ``I_b`` are those of the robot rotated to its trim, and the state's
    ``theta`` is the tilt from the trim).
    """

    m_b: float
    l: float  # noqa: E741 - the handout's name
    I_b: float
    m_w: float
    I_w: float
    r: float
    w: float
    m_rot: float
    I_rot: float
    z_rot: float
    N: float
    B: float
    B_w: float
    g: float
    motor: MotorModel
    theta_trim: float = 0.0
    J_ref: float = 0.0

    @property
    def m11(self) -> float:
        """M11 [kg m²]: ``2 I_w + 2 N² I_rot + 2 J_ref + (m_b + 2 m_w + 2 m_rot) r²``."""
        return (2 * self.I_w + 2 * self.N ** 2 * self.I_rot + 2 * self.J_ref
                + (self.m_b + 2 * self.m_w + 2 * self.m_rot) * self.r ** 2)

    @property
    def m12_0(self) -> float:
        """The constant part of M12 [kg m²]: ``2 N (1 - N) I_rot - 2 J_ref``."""
        return 2 * self.N * (1 - self.N) * self.I_rot - 2 * self.J_ref

    @property
    def m22(self) -> float:
        """M22 [kg m²]: ``I_b + 2 (1 - N)² I_rot + 2 J_ref + m_b l² + 2 m_rot z_rot²``."""
        return (self.I_b + 2 * (1 - self.N) ** 2 * self.I_rot + 2 * self.J_ref
                + self.m_b * self.l ** 2 + 2 * self.m_rot * self.z_rot ** 2)

    @property
    def trim_specific_force(self) -> tuple[float, float]:
        """``(f_x, f_z)`` [m/s²]: what a body-axis accelerometer reads at rest at the trim,
        ``(-g sin theta_trim, g cos theta_trim)`` (:mod:`balbot_cli.robot.sensors`)."""
        from .sensors import rest_specific_force

        return rest_specific_force(self.theta_trim, self.g)

    @property
    def mlz(self) -> float:
        """m_b l + 2 m_rot z_rot [kg m]: the gravity/coupling lever of the model."""
        return self.m_b * self.l + 2.0 * self.m_rot * self.z_rot

    @property
    def k_u(self) -> float:
        """2 N k_t / R_a [N m/V]: generalized torque per volt."""
        return 2.0 * self.N * self.motor.k_t / self.motor.R_a

    @property
    def b_emf(self) -> float:
        """2 N² k_t k_e / R_a [N m s/rad]: back-EMF damping folded into F_v'."""
        return 2.0 * self.N ** 2 * self.motor.k_t * self.motor.k_e / self.motor.R_a

    def frictionless(self) -> PlantParams:
        """The same robot with no friction and the motors open-circuited (no back-EMF)."""
        return replace(self, B=0.0, B_w=0.0,
                       motor=replace(self.motor, B_m=0.0, k_e=0.0))


def trim_tilt(first_moment_x: float, first_moment_z: float) -> float:
    """The trim tilt ``-atan(S_x / S_z)`` [rad] of a first moment ``S`` in {b} [kg m]
    (module docstring); exactly 0 for ``S_x = 0``.  The equilibrium nearest upright: with
    ``S_z < 0`` (CoM below the axle) the hanging one."""
    if first_moment_x == 0.0:
        return 0.0
    if first_moment_z == 0.0:
        return -math.copysign(0.5 * math.pi, first_moment_x)
    return -math.atan(first_moment_x / first_moment_z)


def plant_params(robot: Robot, bodies: RobotBodies | None = None) -> PlantParams:
    """Collect the model constants of ``robot``, at its trim tilt (module docstring).

    Raises
    ------
    ParameterError
        When the trim tilt exceeds :data:`MAX_TRIM` (30 deg): the body's centre of mass is
        too far off the body z axis for the linear design.
    """
    bodies = bodies or robot_bodies(robot)
    body, rotor = bodies.body, bodies.rotor
    motor = motor_model(robot.motor)
    n = robot.motor.gear_ratio
    m_b, m_rot = body.mass, rotor.mass
    l_b, z_rot = float(body.com[2]), float(rotor.com[2])
    i_b = float(body.inertia[1, 1])
    # first moment of everything that pitches with the body (body, both rotors) [kg m]
    s_x = m_b * float(body.com[0]) + 2.0 * m_rot * float(rotor.com[0])
    s_z = m_b * l_b + 2.0 * m_rot * z_rot
    theta_trim = trim_tilt(s_x, s_z)
    if theta_trim != 0.0:
        if not abs(theta_trim) <= MAX_TRIM:
            com = np.array([s_x, s_z]) / (m_b + 2.0 * m_rot)
            raise ParameterError(
                f"body: the centre of mass of the body and rotors at x = {1e3 * com[0]:.4g} mm,"
                f" z = {1e3 * com[1]:.4g} mm (body frame) balances at a trim tilt of"
                f" {math.degrees(theta_trim):.3g} deg; accepted: at most"
                f" {math.degrees(MAX_TRIM):g} deg: move the parts' com x toward 0 (or z up)",
                key="body")
        c, s = math.cos(theta_trim), math.sin(theta_trim)
        # u = (-s, c): the body direction that is vertical at trim; (c, s) across it
        l_b = float(body.com[2]) * c - float(body.com[0]) * s
        z_rot = float(rotor.com[2]) * c - float(rotor.com[0]) * s
        d_b = float(body.com[0]) * c + float(body.com[2]) * s
        d_rot = float(rotor.com[0]) * c + float(rotor.com[2]) * s
        i_b = i_b + m_b * d_b ** 2 + 2.0 * m_rot * d_rot ** 2
    return PlantParams(
        m_b=m_b,
        l=l_b,
        I_b=i_b,
        m_w=bodies.wheel.mass,
        I_w=float(bodies.wheel.inertia[1, 1]),
        r=bodies.wheel_radius,
        w=2.0 * abs(float(bodies.wheel.com[1])),
        m_rot=m_rot,
        I_rot=float(rotor.inertia[1, 1]),
        z_rot=z_rot,
        N=n,
        B=robot.friction.gearbox + n ** 2 * motor.B_m,
        B_w=robot.friction.wheel,
        g=robot.gravity,
        motor=motor,
        theta_trim=theta_trim,
        J_ref=robot.motor.reflected_inertia,
    )


# --------------------------------------------------------------------------- nonlinear
def mass_matrix(p: PlantParams, theta: np.ndarray | float) -> np.ndarray:
    """M(q), shape ``theta.shape + (2, 2)``."""
    theta = np.asarray(theta, dtype=float)
    m11 = p.m11
    m12 = p.m12_0 + p.mlz * p.r * np.cos(theta)
    m22 = p.m22
    out = np.empty(theta.shape + (2, 2))
    out[..., 0, 0] = m11
    out[..., 0, 1] = m12
    out[..., 1, 0] = m12
    out[..., 1, 1] = m22
    return out


def coriolis_matrix(p: PlantParams, theta, theta_dot) -> np.ndarray:
    """C(q, q_dot): only C12 = -(m_b l + 2 m_rot z_rot) r sin(theta) theta_dot is non-zero."""
    theta = np.asarray(theta, dtype=float)
    out = np.zeros(np.broadcast(theta, np.asarray(theta_dot)).shape + (2, 2))
    out[..., 0, 1] = -p.mlz * p.r * np.sin(theta) * theta_dot
    return out


def gravity_vector(p: PlantParams, theta) -> np.ndarray:
    """g(q) = [0, -(m_b l + 2 m_rot z_rot) g sin(theta)]."""
    theta = np.asarray(theta, dtype=float)
    out = np.zeros(theta.shape + (2,))
    out[..., 1] = -p.mlz * p.g * np.sin(theta)
    return out


def friction_matrix(p: PlantParams, *, with_back_emf: bool = True) -> np.ndarray:
    """F_v (``with_back_emf=False``) or F_v' = F_v + back-EMF damping."""
    fv = np.array([[2 * (p.B + p.B_w), -2 * p.B], [-2 * p.B, 2 * p.B]])
    if with_back_emf:
        fv = fv + p.b_emf * np.array([[1.0, -1.0], [-1.0, 1.0]])
    return fv


def input_vector(p: PlantParams) -> np.ndarray:
    """tau' per volt: (2 N k_t / R_a) [1, -1]."""
    return p.k_u * np.array([1.0, -1.0])


def state_derivative(p: PlantParams, x: np.ndarray, u_a) -> np.ndarray:
    """Nonlinear dynamics x_dot = f(x, u_a) with the DC-motor actuator.

    Parameters
    ----------
    x : array, shape (..., 4)
        ``[gamma, theta, gamma_dot, theta_dot]``; leading axes batch runs.
    u_a : float or array broadcasting to ``x.shape[:-1]``
        Armature voltage [V] (both motors).

    Returns
    -------
    ndarray, shape (..., 4)
    """
    x = np.asarray(x, dtype=float)
    theta, gd, td = x[..., 1], x[..., 2], x[..., 3]
    u_a = np.asarray(u_a, dtype=float)
    mlz_r = p.mlz * p.r
    m11 = p.m11
    m12 = p.m12_0 + mlz_r * np.cos(theta)
    m22 = p.m22
    b, bw, be = p.B, p.B_w, p.b_emf
    slip = gd - td  # wheel speed relative to the body
    # right-hand side: tau' - C q_dot - F_v' q_dot - g(q)
    f1 = p.k_u * u_a + mlz_r * np.sin(theta) * td * td - 2 * bw * gd - (2 * b + be) * slip
    f2 = -p.k_u * u_a + (2 * b + be) * slip + p.mlz * p.g * np.sin(theta)
    det = m11 * m22 - m12 * m12
    gdd = (m22 * f1 - m12 * f2) / det
    tdd = (m11 * f2 - m12 * f1) / det
    return np.stack(np.broadcast_arrays(gd, td, gdd, tdd), axis=-1)


def energy(p: PlantParams, x: np.ndarray) -> np.ndarray:
    """Mechanical energy T + U [J] (U = 0 with the body's lever horizontal)."""
    x = np.asarray(x, dtype=float)
    theta, qd = x[..., 1], x[..., 2:]
    m = mass_matrix(p, theta)
    kinetic = 0.5 * np.einsum("...i,...ij,...j->...", qd, m, qd)
    potential = p.mlz * p.g * np.cos(theta)
    return kinetic + potential


# --------------------------------------------------------------------------- linear
@dataclass(frozen=True, eq=False)
class LinearModel:
    """The linearized model at the equilibrium (theta = 0 from the trim, at rest).

    ``M``, ``Fv`` (without back-EMF), ``Fv_motor`` (F_v', with back-EMF), ``G``: 2x2;
    ``A`` (4x4), ``B`` (4x1) for ``x = [gamma, theta, gamma_dot, theta_dot]``, ``u = u_a`` [V];
    ``poles``: eigenvalues of A [1/s]; ``controllable``: rank of [B, AB, A²B, A³B] is 4.
    """

    params: PlantParams
    M: np.ndarray
    Fv: np.ndarray
    Fv_motor: np.ndarray
    G: np.ndarray
    A: np.ndarray
    B: np.ndarray
    poles: np.ndarray
    controllable: bool
    controllability_rank: int


def linear_model(p: PlantParams) -> LinearModel:
    """A, B of the handout: A = [[0, I], [-M⁻¹G, -M⁻¹F_v']], B = [0; M⁻¹ (2 N k_t/R_a)[1; -1]]."""
    m = mass_matrix(p, 0.0)
    fv = friction_matrix(p, with_back_emf=False)
    fvm = friction_matrix(p, with_back_emf=True)
    g = np.array([[0.0, 0.0], [0.0, -p.mlz * p.g]])
    with np.errstate(all="ignore"):
        eig = np.linalg.eigvalsh(m) if np.all(np.isfinite(m)) else np.array([np.nan])
    if not (np.all(np.isfinite(eig)) and eig.min() > 1e-10 * eig.max()):
        raise ParameterError(
            "model: the mass matrix M is singular to working precision (eigenvalues"
            f" {', '.join(f'{e:.3g}' for e in eig)} kg*m^2): check the magnitudes, e.g. of"
            f" motor.gear_ratio = {p.N:g}")
    m_inv = np.linalg.inv(m)
    a = np.zeros((4, 4))
    a[:2, 2:] = np.eye(2)
    a[2:, :2] = -m_inv @ g
    a[2:, 2:] = -m_inv @ fvm
    b = np.zeros((4, 1))
    b[2:, 0] = m_inv @ input_vector(p)
    # Controllability matrix [B, AB, A^2 B, A^3 B] with each column normalized as it is
    # built (a Krylov sequence): the powers differ by orders of magnitude and, for extreme
    # parameters, would overflow.
    with np.errstate(all="ignore"):  # overflow is reported below, not warned
        cols = [b[:, 0] / max(np.linalg.norm(b), np.finfo(float).tiny)]
        for _ in range(3):
            v = a @ cols[-1]
            cols.append(v / max(np.linalg.norm(v), np.finfo(float).tiny))
        ctrb = np.column_stack(cols)
    if not np.all(np.isfinite(a)) or not np.all(np.isfinite(ctrb)):
        raise ParameterError("model: the parameters give a non-finite linear model (overflow):"
                             " check the magnitudes of masses, lengths and frictions")
    rank = int(np.linalg.matrix_rank(ctrb))
    poles = np.linalg.eigvals(a)
    poles = poles[np.lexsort((poles.imag, poles.real))]
    return LinearModel(params=p, M=m, Fv=fv, Fv_motor=fvm, G=g, A=a, B=b, poles=poles,
                       controllable=rank == 4, controllability_rank=rank)
