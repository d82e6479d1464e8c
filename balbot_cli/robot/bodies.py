"""Rigid-body properties: shape inertias, mirrored twins, composite bodies.

All quantities in SI, expressed in the body frame {b}.  Inertia tensors are
about each body's own centre of mass.  The composite tensor uses the
parallel-axis theorem in tensor form,

.. math::

    I_C = \\sum_i \\left[ I_i + m_i \\left( \\lVert d_i \\rVert^2 E - d_i d_i^T \\right) \\right],
    \\qquad d_i = p_i - c .
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from .params import Box, Cylinder, Moments, Part, Robot

__all__ = [
    "RigidBody",
    "RobotBodies",
    "shape_moments",
    "part_bodies",
    "composite",
    "robot_bodies",
    "rotated_y",
    "MIRROR_Y",
]

#: Reflection y -> -y: a mirrored twin has position S p and inertia S I S.
MIRROR_Y = np.diag([1.0, -1.0, 1.0])


@dataclass(frozen=True, eq=False)
class RigidBody:
    """A rigid body.

    Attributes
    ----------
    name : str
    mass : float
        [kg]
    com : ndarray, shape (3,)
        Centre of mass in {b} [m].
    inertia : ndarray, shape (3, 3)
        Inertia tensor about the centre of mass, body axes [kg m^2].
    """

    name: str
    mass: float
    com: np.ndarray
    inertia: np.ndarray


@dataclass(frozen=True, eq=False)
class RobotBodies:
    """The bodies of the planar model.

    ``body`` is the composite of all ``[[body]]`` parts (mirrored twins included);
    ``wheel`` and ``rotor`` are the *left* wheel and rotor (one of each pair);
    ``parts`` lists every body part after mirroring.
    """

    body: RigidBody
    wheel: RigidBody
    rotor: RigidBody
    parts: tuple[RigidBody, ...]
    wheel_radius: float


def shape_moments(shape: Box | Cylinder | Moments, mass: float) -> np.ndarray:
    """Principal moments (Ixx, Iyy, Izz) of a solid shape about its centre of mass.

    Box (depth d along x, width w along y, height h along z):
    ``Ixx = m (w² + h²)/12``, ``Iyy = m (d² + h²)/12``, ``Izz = m (w² + d²)/12``.
    Cylinder of radius r, length h along its axis: ``m r²/2`` about the axis and
    ``m (3 r² + h²)/12`` about the two transverse axes.
    """
    if isinstance(shape, Box):
        d, w, h = shape.depth, shape.width, shape.height
        return mass / 12.0 * np.array([w * w + h * h, d * d + h * h, w * w + d * d])
    if isinstance(shape, Cylinder):
        r, h = shape.radius, shape.height
        transverse = mass * (3.0 * r * r + h * h) / 12.0
        moments = np.full(3, transverse)
        moments["xyz".index(shape.axis)] = 0.5 * mass * r * r
        return moments
    if isinstance(shape, Moments):
        return np.array(shape.principal, dtype=float)  # NaN: a moment the file leaves out
    raise TypeError(f"unknown shape {type(shape).__name__}")  # pragma: no cover


def part_bodies(part: Part) -> list[RigidBody]:
    """The part as a rigid body, followed by its right twin when ``mirror`` is set."""
    if part.shape is None:  # a lumped rotor: spin inertia only (about y)
        inertia = np.diag([np.nan, float(part.inertia), np.nan])
    else:
        inertia = np.diag(shape_moments(part.shape, part.mass))
    com = np.array(getattr(part, "position", part.com), dtype=float)
    if not part.mirror:
        return [RigidBody(part.name, part.mass, com, inertia)]
    left = RigidBody(f"{part.name} (left)", part.mass, com, inertia)
    right = RigidBody(f"{part.name} (right)", part.mass, MIRROR_Y @ com,
                      MIRROR_Y @ inertia @ MIRROR_Y)
    return [left, right]


def composite(bodies: list[RigidBody] | tuple[RigidBody, ...], name: str = "composite"
              ) -> RigidBody:
    """Mass, centre of mass and inertia tensor (about the composite CoM) of several bodies."""
    if not bodies:
        raise ValueError("composite of no bodies")
    masses = np.array([b.mass for b in bodies])
    positions = np.array([b.com for b in bodies])
    mass = float(masses.sum())
    com = masses @ positions / mass
    inertia = np.zeros((3, 3))
    eye = np.eye(3)
    for b in bodies:
        d = b.com - com
        # parallel-axis theorem, tensor form: I + m (|d|^2 E - d d^T)
        inertia += b.inertia + b.mass * (d @ d * eye - np.outer(d, d))
    return RigidBody(name, mass, com, 0.5 * (inertia + inertia.T))


def robot_bodies(robot: Robot) -> RobotBodies:
    """Composite body, wheel and rotor of ``robot``."""
    with np.errstate(all="ignore"):  # absurd magnitudes are reported below, not warned
        parts = tuple(b for p in robot.body for b in part_bodies(p))
        body = composite(parts, name="body")
        wheel = part_bodies(robot.wheel)[0]
        rotor = part_bodies(robot.rotor)[0]
    for rb, key in ((body, "body"), (wheel, "wheel"), (rotor, "rotor")):
        # NaN Ixx/Izz are moments a lumped part leaves out; the planar model reads Iyy
        if not (np.isfinite(rb.inertia[1, 1]) and not np.any(np.isinf(rb.inertia))
                and np.all(np.isfinite(rb.com)) and np.isfinite(rb.mass)):
            raise ParameterError(f"{key}: mass, position or inertia overflow (not finite):"
                                 " check the magnitudes and units")
    return RobotBodies(body=body, wheel=wheel, rotor=rotor, parts=parts,
                       wheel_radius=robot.wheel.rolling_radius)


def rotated_y(body: RigidBody, angle: float) -> RigidBody:
    """``body`` turned by ``angle`` [rad] about the y axis through the origin (the axle),
    positive tilting +z toward +x, as the body at a tilt ``angle``:
    ``p -> R p``, ``I -> R I R^T`` with ``R = [[c, 0, s], [0, 1, 0], [-s, 0, c]]``."""
    c, s = float(np.cos(angle)), float(np.sin(angle))
    rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    with np.errstate(invalid="ignore"):  # NaN moments (lumped parts) stay NaN
        inertia = rot @ body.inertia @ rot.T
    return RigidBody(body.name, body.mass, rot @ body.com, 0.5 * (inertia + inertia.T))
