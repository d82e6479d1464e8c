"""MuJoCo (MJCF) model of the robot, generated from the parameter file: an independent oracle.

:func:`robot_mjcf` writes the robot as a MuJoCo multibody model: the composite body
(mass, CoM, full inertia tensor of :func:`balbot_cli.robot.bodies.robot_bodies`), two wheels,
two motor rotors geared to the wheels, the DC motors as actuators, the gearbox and rolling
friction as joint damping, and the IMU as a site with an ``accelerometer`` and a ``gyro``
(both, whatever ``[imu]`` has: the site is the physical sensor; ``balbot verify`` gives the
controller only the readings of the sensors the robot has, 0 for a missing one).
MuJoCo then computes, from these bodies alone, the mass matrix, the Coriolis/gravity
forces and the sensor readings; the tests compare them with balbot's planar equations.
This module returns strings and numbers; it writes nothing and imports ``mujoco`` only
inside the functions that need a compiled model.

**Planar model** (``planar=True``, the default), the same mechanics as balbot's:

* ``chassis`` (frame on the wheel axis, axes of {b}: x forward, y toward the left wheel,
  z up through the CoM) has two joints at the axle: a slide ``x`` along world x and a hinge
  ``pitch`` about y (``theta``; positive tilts the body toward +x).  The axle stays at
  height ``r``: balbot assumes pure rolling on flat ground, so the wheels' vertical motion
  and their weight do not enter the planar dynamics.
* ``wheel_left``/``wheel_right``: children of the chassis with a hinge about y at the
  axle; the joint angle is the wheel angle *relative to the body*, ``gamma - theta`` (what
  an encoder on the motor measures).
* ``rotor_left``/``rotor_right``: children of the chassis, hinge about y through the
  rotor's CoM (``[rotor] com``), angle relative to the body.
* **Rolling without slipping** is a kinematic coupling, not contact (contact is soft in
  MuJoCo and would limit an oracle to ~1e-3): a fixed tendon per wheel,
  ``x - r pitch - r wheel`` (= ``r gamma - x``), held at zero by an equality constraint.
* **Gearbox**: a joint equality ``rotor = N wheel`` (relative to the body the rotor turns
  N times the wheel), i.e. the rotor's absolute angle ``theta + N (gamma - theta)``, as in
  balbot's Lagrangian (tests/test_plant.py).
* **Motors**: one ``general`` actuator per motor on the rotor joint, ``ctrl`` = armature
  voltage ``u_a`` [V]: torque ``k_t/R_a u_a - k_t k_e/R_a * rotor_velocity`` (resistance
  and back-EMF, inductance neglected as in balbot).  Through the gear this is balbot's
  ``N k_t/R_a u_a - N^2 k_t k_e/R_a (gamma' - theta')`` per wheel.  ``ctrl`` is not limited:
  the voltage limit belongs to the controller.
* **Friction**: joint damping ``B_m`` on each rotor (motor side), ``[friction] gearbox`` on
  each wheel hinge (load side; together balbot's ``B = gearbox + N^2 B_m`` on
  ``gamma' - theta'``), and ``2 B_w / r^2`` on the slide ``x`` (balbot's rolling friction
  ``B_w gamma'`` per wheel: the same dissipated power ``2 B_w gamma'^2``).
* Every part sits where the parameter file puts it.  A body or rotor CoM off the body z
  axis (x != 0) makes the robot balance at its trim tilt (:mod:`balbot_cli.robot.plant`):
  the ``pitch`` joint is the body's TRUE tilt, balbot's ``theta`` the tilt from the trim,
  so compare MuJoCo at ``pitch = theta + theta_trim`` (tests/test_trim.py).  balbot's
  planar model assumes the wheel CoM on the axle; a file with a wheel CoM off the axle
  gives a MuJoCo model that disagrees with balbot's, as it should.
* No contact (``<flag contact="disable"/>``); geoms are visual only (mass from
  ``<inertial>``, ``inertiafromgeom="false"``).

MuJoCo's equality constraints are soft (regularized by ``solimp``): ``mj_forward``'s own
``qacc`` satisfies the couplings only to about ``1 - solimp[0]`` relative.  For the
1e-6 comparisons :func:`constrained_qacc` solves the same constraints exactly with
MuJoCo's own quantities (mass matrix ``M``, smooth force ``qfrc_smooth`` = actuators +
passive damping - Coriolis - gravity, constraint Jacobian ``efc_J``):
``qacc = M^-1 (qfrc_smooth + J^T lam)`` with ``J qacc = 0`` (the couplings are linear, so
``J`` is constant and ``J' qvel = 0``); :func:`imu_readings` then runs MuJoCo's sensor
stage on that ``qacc``.  ``solimp``/``solref`` are MuJoCo's defaults, except ``solimp``
raised to ``0.9999`` (MuJoCo's maximum) for a stiffer coupling when stepping.

**Integration** (``mj_step``): ``timestep`` (default 1 ms) and ``integrator`` (default
``"RK4"``) are arguments, written to ``<option>``.  RK4 because the couplings are stiff (a
light rotor geared 30:1, with strong back-EMF damping): over 0.4 s of an open-loop fall
RK4 at 1 ms stays within 2e-5 rad of balbot's equations (the soft couplings' share), while
the first-order integrators drift by 0.008 rad in the wheel coupling at 1 ms ("Euler",
"implicitfast") and 7e-4 rad at 0.1 ms.  The sensor and linearization oracles use
``mj_forward`` only, so they depend on neither.  ``mjd_transitionFD`` refuses RK4: build a
model with ``integrator="Euler"`` and a short step for it, and set
``model.opt.tolerance = 0``, otherwise the warm-started constraint solver stops before
reacting to a small ``ctrl`` perturbation and ``B`` comes out unconstrained.

**3D model** (``planar=False``, for ``balbot verify``): the same bodies, gears, motors,
gearbox friction and IMU, but nothing kinematic imposed:

* ``chassis`` has a free joint (``qpos``: axle midpoint, orientation quaternion; ``qvel``:
  world linear velocity, angular velocity in the chassis' own axes);
* each wheel carries a **sphere tyre** of radius ``r`` (+ ``ContactModel.tyre_offset``)
  that touches the floor plane at one point below the wheel centre: rolling without
  slipping, side slip and the normal force are MuJoCo's frictional contact (``condim="3"``:
  no torsional friction, so no scrub torque in a turn; elliptic cones), with the friction
  and softness of :class:`ContactModel`;
* balbot's rolling friction ``B_w gamma'`` per wheel is a torque from the ground on the
  wheel (:func:`rolling_friction`, set as ``xfrc_applied`` before each step): MuJoCo has
  no passive force on an absolute wheel rate;
* MuJoCo's contact is soft: at rest the tyres sink ~0.1 mm, which would shorten the rolling
  radius by 0.4 %; :func:`calibrated_contact` enlarges the tyre by that sinkage, and
  :func:`rest_height` starts a run in contact equilibrium (a wheel placed exactly on the
  floor carries nothing at the first instant: the accelerometer would read free fall).

:func:`rolling_qacc` is the 3D model's exact oracle: the gear equalities and a no-slip
condition at each contact point (``mj_jac``) held exactly, so linearizations at upright do
not depend on the contact's softness (they agree with balbot's to ~1e-8).
:func:`set_spatial_state` writes balbot's ``(gamma, theta, psi)`` and rates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING
from xml.sax.saxutils import quoteattr

import numpy as np

from ..robot.bodies import RobotBodies, robot_bodies
from ..robot.plant import PlantParams, motor_model, plant_params

if TYPE_CHECKING:
    from ..robot.params import Robot

__all__ = [
    "SIDES",
    "ContactModel",
    "PlanarMap",
    "robot_mjcf",
    "compile_model",
    "planar_map",
    "set_planar_state",
    "constrained_qacc",
    "imu_readings",
    "SpatialMap",
    "spatial_map",
    "set_spatial_state",
    "heading_tilt",
    "rolling_friction",
    "rolling_qacc",
    "rest_height",
    "calibrated_contact",
]

SIDES = ("left", "right")
_INTEGRATORS = ("Euler", "RK4", "implicit", "implicitfast")


@dataclass(frozen=True)
class ContactModel:
    """The wheel-floor contact of the 3D model (MuJoCo's soft contact).

    ``friction``: sliding friction coefficient (no torsional or rolling friction:
    ``condim="3"``, so a turn in place meets no scrub torque, as balbot's yaw model
    assumes); ``timeconst``: contact ``solref`` time constant [s] (MuJoCo wants at
    least two time steps); ``solimp``: contact impedance; ``impratio``: MuJoCo's
    friction-to-normal impedance ratio with elliptic cones (higher: less creep
    slip); ``tyre_offset``: added to the contact sphere's radius [m], to cancel the
    penetration at rest so that the rolling radius (wheel centre to contact point) is
    balbot's ``r`` (:func:`calibrated_contact`).
    """

    friction: float = 1.0
    timeconst: float = 0.004
    solimp: tuple[float, float, float] = (0.99, 0.999, 0.001)
    impratio: float = 10.0
    tyre_offset: float = 0.0


def _f(x: float) -> str:
    """A float written so that it reads back bit for bit."""
    return repr(float(x) + 0.0)


def _v(xs) -> str:
    return " ".join(_f(x) for x in xs)


def _full_inertia(i: np.ndarray) -> str:
    """MJCF ``fullinertia``: Ixx Iyy Izz Ixy Ixz Iyz."""
    return _v([i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]])


def robot_mjcf(robot: Robot, bodies: RobotBodies | None = None, plant: PlantParams | None = None,
               *, planar: bool = True, timestep: float = 1e-3,
               integrator: str = "RK4", contact: ContactModel | None = None) -> str:
    """MJCF text of ``robot`` (module docstring for the modelling choices).

    Parameters
    ----------
    robot : balbot_cli.robot.params.Robot
    bodies, plant : optional
        :func:`~balbot_cli.robot.bodies.robot_bodies` and
        :func:`~balbot_cli.robot.plant.plant_params` of ``robot`` (computed when not given).
    planar : bool
        ``True``: balbot's planar model (kinematic rolling, no contact); ``False``: the 3D
        robot on a plane (free chassis, wheels in frictional contact).
    timestep, integrator : float, str
        ``<option timestep integrator>`` for stepping.
    contact : ContactModel, optional
        Friction and softness of the wheel-floor contact (3D model only; defaults of
        :class:`ContactModel`).
    """
    if not (timestep > 0 and np.isfinite(timestep)):
        raise ValueError(f"timestep must be a positive number of seconds, got {timestep!r}")
    if integrator not in _INTEGRATORS:
        raise ValueError(f"integrator must be one of {', '.join(_INTEGRATORS)}, got"
                         f" {integrator!r}")
    contact = contact or ContactModel()
    bodies = bodies or robot_bodies(robot)
    plant = plant or plant_params(robot, bodies)
    _check_complete(bodies)
    motor = motor_model(robot.motor)
    r, n = bodies.wheel_radius, robot.motor.gear_ratio
    body, wheel, rotor = bodies.body, bodies.wheel, _lumped_rotor(bodies.rotor)
    axle = np.array([0.0, wheel.com[1], 0.0])  # left wheel hinge, on the wheel axis
    r_sb = np.array(robot.imu.mounting, dtype=float)  # rows: sensor axes in {b}
    gain = motor.k_t / motor.R_a
    emf = motor.k_t * motor.k_e / motor.R_a

    def mirror(v, side):
        v = np.asarray(v, dtype=float)
        return v if side == "left" else v * np.array([1.0, -1.0, 1.0])

    def mirror_i(i, side):
        s = np.diag([1.0, 1.0, 1.0] if side == "left" else [1.0, -1.0, 1.0])
        return s @ i @ s

    if planar:
        head = [
            f"<mujoco model={quoteattr(robot.name + ' (planar, balbot)')}>",
            '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
            f'  <option timestep="{_f(timestep)}" integrator="{integrator}"'
            f' gravity="0 0 {_f(-robot.gravity)}" jacobian="dense">',
            '    <flag contact="disable"/>',
            "  </option>",
            '  <default><geom contype="0" conaffinity="0" group="1"/></default>',
            "  <worldbody>",
            '    <geom name="floor" type="plane" size="2 0.5 0.01" rgba="0.8 0.8 0.8 1"/>',
            f'    <body name="chassis" pos="0 0 {_f(r)}">',
            '      <joint name="x" type="slide" axis="1 0 0"'
            f' damping="{_f(2.0 * robot.friction.wheel / r ** 2)}"/>',
            '      <joint name="pitch" type="hinge" axis="0 1 0"/>',
        ]
    else:
        c = contact
        head = [
            f"<mujoco model={quoteattr(robot.name + ' (3D, balbot)')}>",
            '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
            f'  <option timestep="{_f(timestep)}" integrator="{integrator}"'
            f' gravity="0 0 {_f(-robot.gravity)}" jacobian="dense" cone="elliptic"'
            f' impratio="{_f(c.impratio)}"/>',
            '  <default><geom contype="0" conaffinity="0" group="1"/></default>',
            "  <worldbody>",
            '    <geom name="floor" type="plane" size="20 20 0.01" rgba="0.8 0.8 0.8 1"'
            ' contype="1" conaffinity="1" condim="3"/>',
            f'    <body name="chassis" pos="0 0 {_f(r)}">',
            '      <freejoint name="chassis"/>',
        ]
    lines = head + [
        f'      <inertial pos="{_v(body.com)}" mass="{_f(body.mass)}"'
        f' fullinertia="{_full_inertia(body.inertia)}"/>',
        f'      <geom name="chassis" type="sphere" size="{_f(0.2 * r)}" pos="{_v(body.com)}"/>',
        f'      <site name="imu" pos="{_v(robot.imu.position)}"'
        f' xyaxes="{_v(r_sb[0])} {_v(r_sb[1])}"/>',
    ]
    for side in SIDES:
        a = mirror(axle, side)
        lines += [
            f'      <body name="wheel_{side}" pos="{_v(a)}">',
            f'        <joint name="wheel_{side}" type="hinge" axis="0 1 0"'
            f' damping="{_f(robot.friction.gearbox)}"'
            + (f' armature="{_f(plant.J_ref)}"' if plant.J_ref else "") + "/>",
            f'        <inertial pos="{_v(mirror(wheel.com, side) - a)}" mass="{_f(wheel.mass)}"'
            f' fullinertia="{_full_inertia(mirror_i(wheel.inertia, side))}"/>',
            f'        <geom type="cylinder" size="{_f(r)} {_f(0.1 * r)}" zaxis="0 1 0"/>',
        ]
        if not planar:  # the contact: a sphere of the rolling radius touches at one point
            c = contact
            lines.append(
                f'        <geom name="tyre_{side}" type="sphere" size="{_f(r + c.tyre_offset)}"'
                ' contype="1"'
                f' conaffinity="0" condim="3" friction="{_f(c.friction)} 0 0"'
                f' solref="{_f(c.timeconst)} 1" solimp="{_v(c.solimp)}" group="3"/>')
        lines.append("      </body>")
    for side in SIDES:
        c = mirror(rotor.com, side)
        lines += [
            f'      <body name="rotor_{side}" pos="{_v(c)}">',
            f'        <joint name="rotor_{side}" type="hinge" axis="0 1 0"'
            f' damping="{_f(motor.B_m)}"/>',
            f'        <inertial pos="0 0 0" mass="{_f(rotor.mass)}"'
            f' fullinertia="{_full_inertia(mirror_i(rotor.inertia, side))}"/>',
            f'        <geom type="cylinder" size="{_f(0.3 * r)} {_f(0.1 * r)}" zaxis="0 1 0"/>',
            "      </body>",
        ]
    lines += ["    </body>", "  </worldbody>"]
    if planar:
        lines.append("  <tendon>")
        for side in SIDES:  # r gamma - x = r (pitch + wheel) - x, held at 0
            lines += [
                f'    <fixed name="rolling_{side}">',
                '      <joint joint="x" coef="1"/>',
                f'      <joint joint="pitch" coef="{_f(-r)}"/>',
                f'      <joint joint="wheel_{side}" coef="{_f(-r)}"/>',
                "    </fixed>",
            ]
        lines.append("  </tendon>")
    lines.append("  <equality>")
    for side in SIDES:
        if planar:
            lines.append(
                f'    <tendon name="rolling_{side}" tendon1="rolling_{side}" solimp="0.9999'
                ' 0.9999 0.001 0.5 2"/>')
        lines.append(
            f'    <joint name="gear_{side}" joint1="rotor_{side}" joint2="wheel_{side}"'
            f' polycoef="0 {_f(n)} 0 0 0" solimp="0.9999 0.9999 0.001 0.5 2"/>')
    lines += ["  </equality>", "  <actuator>"]
    for side in SIDES:
        lines.append(
            f'    <general name="motor_{side}" joint="rotor_{side}" gainprm="{_f(gain)}"'
            f' biastype="affine" biasprm="0 0 {_f(-emf)}"/>')
    lines += [
        "  </actuator>",
        "  <sensor>",
        '    <accelerometer name="accelerometer" site="imu"/>',
        '    <gyro name="gyro" site="imu"/>',
        *(f'    <jointpos name="encoder_{s}" joint="wheel_{s}"/>' for s in SIDES),
        "  </sensor>",
        "</mujoco>",
        "",
    ]
    return "\n".join(lines)


#: Mass given to a rotor whose mass the file lumps into the body (``mass = 0``) [kg]:
#: MuJoCo needs one on every moving body; 1e-9 kg changes its kinetic energy by ~1e-9.
LUMPED_ROTOR_MASS = 1e-9
#: Smallest spin inertia given to a rotor body [kg*m^2]: MuJoCo refuses a moving body of no
#: inertia, and the rotor's gear equality diverges at a 1 ms step below ~1e-9 (the
#: NXTway-GS, whose motor inertia is motor.reflected_inertia on the wheel joint's armature):
#: 1e-8 adds 2 N^2 1e-8 to M11, 2e-5 of the NXTway-GS's (`balbot verify` only).
LUMPED_ROTOR_INERTIA = 1e-8


def _lumped_rotor(rotor):
    """A rotor given by its spin inertia only (``mass = 0``, ``Ixx``/``Izz`` unknown) as
    MuJoCo can take it: :data:`LUMPED_ROTOR_MASS` and a thin disc ``Ixx = Izz = Iyy/2``,
    the smallest moments a body of that spin inertia can have (it adds ``Iyy`` per rotor
    to the yaw inertia, ~1e-5 of the Balboa's)."""
    from dataclasses import replace

    inertia = np.array(rotor.inertia, dtype=float)
    if rotor.mass > 0 and np.all(np.isfinite(inertia)):
        return rotor
    # a rotor of no spin inertia (the motor's inertia given as motor.reflected_inertia, the
    # wheel joint's armature) still needs moments MuJoCo accepts: LUMPED_ROTOR_INERTIA
    iyy = max(float(inertia[1, 1]), LUMPED_ROTOR_INERTIA)
    inertia[1, 1] = iyy
    if not np.isfinite(inertia[0, 0]):
        inertia[0, 0] = 0.5 * iyy
    if not np.isfinite(inertia[2, 2]):
        inertia[2, 2] = 0.5 * iyy
    return replace(rotor, mass=max(float(rotor.mass), LUMPED_ROTOR_MASS),
                   inertia=np.nan_to_num(inertia))


def _check_complete(bodies: RobotBodies) -> None:
    """MuJoCo needs every body's full inertia and a mass on every moving body."""
    from ..errors import ParameterError

    for rb, key in ((bodies.body, "body"), (bodies.wheel, "wheel")):
        if not np.all(np.isfinite(rb.inertia)):
            raise ParameterError(
                f"{key}: the MuJoCo model needs every moment of inertia (Ixx, Iyy, Izz), and"
                f" {rb.name!r} leaves some out (lumped data): give shape.moments ="
                " [Ixx, Iyy, Izz] (or shape.Ixx and shape.Izz)", key=key)
        if key != "body" and not rb.mass > 0:
            raise ParameterError(f"{key}: the MuJoCo model needs a mass on the {key}", key=key)


def compile_model(xml: str):
    """``mujoco.MjModel`` and a fresh ``MjData`` from MJCF text (needs ``mujoco``)."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(xml)
    return model, mujoco.MjData(model)


@dataclass(frozen=True, eq=False)
class PlanarMap:
    """How balbot's coordinates sit in the planar MuJoCo model.

    ``qpos = T @ [gamma, theta]`` and ``qvel = T @ [gamma', theta']`` (all joints are
    scalar, so qpos and qvel share addresses); ``T`` (nv x 2) spans the constraint-
    consistent motions.  ``gamma`` is read back as ``x / r``, ``theta`` from ``pitch``.
    """

    T: np.ndarray
    x: int
    pitch: int
    r: float


def planar_map(model, plant: PlantParams) -> PlanarMap:
    """The :class:`PlanarMap` of a model built by :func:`robot_mjcf` for ``plant``."""
    import mujoco

    t = np.zeros((model.nv, 2))

    def adr(name):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j < 0:
            raise ValueError(f"model has no joint {name!r}: not built by robot_mjcf")
        return int(model.jnt_dofadr[j])

    ix, ip = adr("x"), adr("pitch")
    t[ix] = [plant.r, 0.0]
    t[ip] = [0.0, 1.0]
    for side in SIDES:
        t[adr(f"wheel_{side}")] = [1.0, -1.0]
        t[adr(f"rotor_{side}")] = [plant.N, -plant.N]
    if model.nq != model.nv:
        raise ValueError("model has non-scalar joints: not the planar robot_mjcf model")
    return PlanarMap(T=t, x=ix, pitch=ip, r=plant.r)


def set_planar_state(model, data, pmap: PlanarMap, x, u_a) -> None:
    """Put balbot's state ``x = [gamma, theta, gamma', theta']`` and voltage ``u_a`` in ``data``."""
    x = np.asarray(x, dtype=float)
    data.qpos[:] = pmap.T @ x[:2]
    data.qvel[:] = pmap.T @ x[2:]
    data.ctrl[:] = u_a
    data.qacc_warmstart[:] = 0.0


def constrained_qacc(model, data) -> np.ndarray:
    """The exact (hard-constraint) ``qacc`` of the state in ``data`` (after ``mj_forward``).

    ``M qacc = qfrc_smooth + J^T lam`` and ``J qacc = 0``, with MuJoCo's ``M``,
    ``qfrc_smooth`` and equality-constraint Jacobian ``J`` (module docstring).
    """
    import mujoco

    m_full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, m_full)
    rows = np.flatnonzero(np.asarray(data.efc_type) == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
    j = np.asarray(data.efc_J).reshape(-1, model.nv)[rows]
    kkt = np.block([[m_full, -j.T], [j, np.zeros((len(rows), len(rows)))]])
    rhs = np.concatenate([np.asarray(data.qfrc_smooth), np.zeros(len(rows))])
    return np.linalg.solve(kkt, rhs)[:model.nv]


def imu_readings(model, data, qacc: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(accelerometer, gyro)`` in the IMU site's axes, MuJoCo's sensor stage on ``qacc``.

    ``qacc`` defaults to :func:`constrained_qacc`; ``data`` must hold the state after
    ``mj_forward``.  The accelerometer reads specific force (``+g`` up at rest).
    """
    import mujoco

    if qacc is None:
        qacc = constrained_qacc(model, data)
    data.qacc[:] = qacc
    mujoco.mj_rnePostConstraint(model, data)
    mujoco.mj_sensorAcc(model, data)
    acc = np.array(data.sensor("accelerometer").data)
    gyro = np.array(data.sensor("gyro").data)
    return acc, gyro


# --------------------------------------------------------------------------- 3D model
@dataclass(frozen=True, eq=False)
class SpatialMap:
    """Addresses and constants of the 3D model (``planar=False``) of :func:`robot_mjcf`.

    ``wheel``, ``rotor``: (left, right) joint addresses (qpos and dof); ``wheel_body``:
    body ids; ``r``, ``w``, ``N``: rolling radius, track, gear ratio; ``B_w``: rolling
    friction per wheel [N m s/rad], applied by :func:`rolling_friction`.
    """

    wheel_q: tuple[int, int]
    wheel_v: tuple[int, int]
    rotor_q: tuple[int, int]
    rotor_v: tuple[int, int]
    wheel_body: tuple[int, int]
    r: float
    w: float
    N: float
    B_w: float


def spatial_map(model, plant: PlantParams) -> SpatialMap:
    """The :class:`SpatialMap` of a 3D model built by :func:`robot_mjcf` for ``plant``."""
    import mujoco

    def joint(name):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j < 0:
            raise ValueError(f"model has no joint {name!r}: not the 3D robot_mjcf model")
        return int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])

    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "chassis") != 0:
        raise ValueError("model has no free joint 'chassis': not the 3D robot_mjcf model")
    wq, wv, rq, rv = [], [], [], []
    for side in SIDES:
        q, v = joint(f"wheel_{side}")
        wq.append(q)
        wv.append(v)
        q, v = joint(f"rotor_{side}")
        rq.append(q)
        rv.append(v)
    bodies = tuple(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"wheel_{s}")
                   for s in SIDES)
    return SpatialMap(wheel_q=tuple(wq), wheel_v=tuple(wv), rotor_q=tuple(rq),
                      rotor_v=tuple(rv), wheel_body=bodies, r=plant.r, w=plant.w, N=plant.N,
                      B_w=plant.B_w)


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def set_spatial_state(model, data, smap: SpatialMap, *, gamma=0.0, theta=0.0, psi=0.0,
                      gamma_dot=0.0, theta_dot=0.0, psi_dot=0.0, u=(0.0, 0.0),
                      height: float | None = None, encoder_psi: float | None = None) -> None:
    """Put the robot in balbot's coordinates into ``data``.

    Heading ``psi`` (about world z), then tilt ``theta`` (about the body y axis); the axle
    midpoint at ``r gamma`` along the heading and at ``height`` (default ``r``); wheel
    joints (angle relative to the body) ``gamma - theta -+ (w / 2r) psi_e`` for the left /
    right wheel, with ``psi_e = encoder_psi`` (default ``psi``: the encoders agree with the
    heading); rotors ``N`` times their wheel.  Rates likewise, rolling without slipping.
    ``u``: (left, right) motor voltages.
    """
    r, half = smap.r, smap.w / (2.0 * smap.r)
    pe = psi if encoder_psi is None else encoder_psi
    qz = np.array([math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)])
    qy = np.array([math.cos(theta / 2), 0.0, math.sin(theta / 2), 0.0])
    quat = _quat_mul(qz, qy)
    heading = np.array([math.cos(psi), math.sin(psi), 0.0])
    data.qpos[:] = 0.0
    data.qvel[:] = 0.0
    data.qpos[:3] = r * gamma * heading + np.array([0.0, 0.0, r if height is None else height])
    data.qpos[3:7] = quat
    data.qvel[:3] = r * gamma_dot * heading
    # angular velocity psi' z + theta' (Rz y), in the chassis' own axes
    rz = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0],
                   [0, 0, 1]])
    ry = np.array([[math.cos(theta), 0, math.sin(theta)], [0, 1, 0],
                   [-math.sin(theta), 0, math.cos(theta)]])
    w_world = psi_dot * np.array([0.0, 0.0, 1.0]) + theta_dot * (rz @ np.array([0.0, 1, 0]))
    data.qvel[3:6] = (rz @ ry).T @ w_world
    for i, sign in enumerate((-1.0, 1.0)):  # left, right
        ang = gamma - theta + sign * half * pe
        rate = gamma_dot - theta_dot + sign * half * psi_dot
        data.qpos[smap.wheel_q[i]] = ang
        data.qvel[smap.wheel_v[i]] = rate
        data.qpos[smap.rotor_q[i]] = smap.N * ang
        data.qvel[smap.rotor_v[i]] = smap.N * rate
    data.ctrl[:] = u
    data.qacc_warmstart[:] = 0.0


def heading_tilt(data) -> tuple[float, float]:
    """``(psi, theta)`` of the chassis: yaw of its x axis about world z, and its tilt
    toward that heading (``theta > 0``: the top leans forward)."""
    q = np.asarray(data.qpos[3:7])
    w, x, y, z = q
    # chassis x axis and z axis in the world
    ex = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])
    ez = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    psi = math.atan2(ex[1], ex[0])
    fwd = np.array([math.cos(psi), math.sin(psi), 0.0])
    return psi, math.atan2(float(ez @ fwd), float(ez[2]))


def rolling_friction(model, data, smap: SpatialMap) -> None:
    """balbot's rolling friction ``-B_w gamma'`` per wheel, as ``xfrc_applied``.

    A torque ``-B_w omega_a a`` on each wheel about its axle ``a`` (world), with
    ``omega_a`` the wheel's absolute spin rate (chassis pitch rate plus the hinge rate):
    the ground's reaction, so nothing acts back on the chassis.  Its virtual work is
    ``-B_w gamma' delta gamma``, balbot's term.  MuJoCo has no such passive force, so
    the caller sets it before each step (it is then held over the step).
    """
    w, x, y, z = np.asarray(data.qpos[3:7])
    axle = np.array([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)])
    for i in range(2):
        spin = float(data.qvel[4] + data.qvel[smap.wheel_v[i]])
        data.xfrc_applied[smap.wheel_body[i], 3:6] = -smap.B_w * spin * axle


def rolling_qacc(model, data, smap: SpatialMap) -> np.ndarray:
    """Hard-constraint ``qacc`` of the 3D model (after ``mj_forward`` and
    :func:`rolling_friction`): the gear equalities from MuJoCo's ``efc_J``, and each
    wheel's contact point (below its centre, on the floor) held still in all three
    directions (rolling without slipping), from ``mj_jac`` at that point.

    The contact Jacobian's drift term ``J' qvel`` is neglected: exact at rest, so the
    linearization at the upright equilibrium (central differences) is exact.  The
    two lateral no-slip rows are redundant with the normal ones; the solution uses the
    null space of the stacked Jacobian, ``qacc = T (T' M T)^-1 T' f``.
    """
    import mujoco

    nv = model.nv
    m_full = np.zeros((nv, nv))
    mujoco.mj_fullM(model, data, m_full)
    rows = np.flatnonzero(np.asarray(data.efc_type) == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
    jac = [np.asarray(data.efc_J).reshape(-1, nv)[rows]]
    for b in smap.wheel_body:
        point = np.array(data.xpos[b]) - np.array([0.0, 0.0, smap.r])
        jp = np.zeros((3, nv))
        mujoco.mj_jac(model, data, jp, None, point, b)
        jac.append(jp)
    j = np.vstack(jac)
    _, s, vt = np.linalg.svd(j)
    rank = int(np.sum(s > 1e-10 * s[0]))
    t = vt[rank:].T
    f = np.asarray(data.qfrc_smooth)  # includes qfrc_applied and xfrc_applied
    return t @ np.linalg.solve(t.T @ m_full @ t, t.T @ f)


def rest_height(model, data, smap: SpatialMap) -> float:
    """Axle height at which the soft wheel contacts carry the robot at rest (upright).

    MuJoCo's contact is soft: it carries the weight at a small penetration (about
    0.1 mm with :class:`ContactModel`'s defaults), and a wheel placed exactly on the
    floor has no contact force at the first instant (the accelerometer would read free
    fall).  Bisection on the height for zero vertical acceleration of the chassis.
    """
    import mujoco

    def vertical_acc(z):
        set_spatial_state(model, data, smap, height=z)
        mujoco.mj_forward(model, data)
        return float(data.qacc[2])

    lo, hi = 0.9 * smap.r, 1.1 * smap.r  # pushed up at lo, falling at hi
    if not (vertical_acc(lo) > 0 > vertical_acc(hi)):
        raise ValueError("rest_height: no equilibrium within 10 % of the wheel radius")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if vertical_acc(mid) > 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def calibrated_contact(robot: Robot, bodies: RobotBodies | None = None,
                       plant: PlantParams | None = None,
                       contact: ContactModel | None = None) -> ContactModel:
    """``contact`` with ``tyre_offset`` set to the penetration at rest of the 3D model, so
    that the robot rests with its axle at ``r`` (the rolling radius balbot uses)."""
    from dataclasses import replace

    bodies = bodies or robot_bodies(robot)
    plant = plant or plant_params(robot, bodies)
    contact = replace(contact or ContactModel(), tyre_offset=0.0)
    model, data = compile_model(robot_mjcf(robot, bodies, plant, planar=False,
                                           contact=contact))
    smap = spatial_map(model, plant)
    return replace(contact, tyre_offset=smap.r - rest_height(model, data, smap))
