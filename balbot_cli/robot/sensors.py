"""The robot's sensors as physics has them: specific-force accelerometer, gyro, mounting.

One module for the sensor physics, read by the simulator, the implemented-loop model
(:mod:`balbot_cli.design.loop`), the controller (axis map) and the MuJoCo cross-check in the tests.

**Accelerometer.**  A MEMS accelerometer measures *specific force*: the acceleration of
its proof mass minus the gravitational acceleration, in its own axes,

.. math::

    f^b = R_o^b\\,(\\ddot p^o_{imu} - g^o), \\qquad g^o = [0, -g]^T .

At rest and upright it reads ``+g`` along ``z_b``; accelerating forward by ``a`` it reads
``+a`` along ``x_b``; tilted forward by ``theta`` at rest it reads ``-g sin(theta)`` along
``x_b``.  (The lab handout writes ``R_o^b (p'' + g^o)``: no mounting of a real sensor gives
that expression; see README, "Where balbot departs from the handout".)  With the IMU at
``(x, z)`` in {b} (``x_b = [cos th, -sin th]``, ``z_b = [sin th, cos th]`` in the world
x-z plane, positive ``theta`` tilting the body toward +x):

.. math::

    f_x &= r\\ddot\\gamma\\cos\\vartheta + z\\ddot\\vartheta - x\\dot\\vartheta^2
           - g\\sin\\vartheta \\\\
    f_z &= r\\ddot\\gamma\\sin\\vartheta - x\\ddot\\vartheta - z\\dot\\vartheta^2
           + g\\cos\\vartheta

and ``f_y = 0`` in the planar model.  The tilt a board computes from it is
``theta_a = atan2(-f_x, f_z)``, to first order ``theta - (r gamma'' + z theta'') / g``.

**Trim.**  A robot whose centre of mass is off the body z axis balances at the trim tilt
``theta_trim`` (:mod:`balbot_cli.robot.plant`), and the model's state ``theta`` is the tilt
from it: the sensors, fixed to the body, see the true tilt ``theta + theta_trim``, so at
rest at the trim the accelerometer reads ``(-g sin theta_trim, g cos theta_trim)``
(:func:`rest_specific_force`) and the board's tilt is ``theta_trim``, which the controller
subtracts (its tilt set-point).  To first order at the trim the board's tilt is
``theta_true - (r gamma'' + h theta'') / g`` with ``h = z cos theta_trim - x sin theta_trim``
the IMU's offset along the body direction that is vertical at the trim.

**Gyroscope.**  The body's angular velocity in {b} is ``[0, theta', 0]`` (pitching
forward is a positive rotation about ``y_b``).

**Sensor sets.**  ``[imu]`` may have both sensors (``"both"``), the gyroscope only
(``"gyro"``, the LEGO NXTway-GS) or the accelerometer only (``"accel"``)
(:data:`SENSOR_SETS`, :attr:`balbot_cli.robot.params.Imu.sensors`).  The estimator is then the
complementary filter with the missing sensor's input set to zero
(:mod:`balbot_cli.estimate.filters`): with the gyro only, the accelerometer tilt is the
constant tilt set-point (the trim; 0 in the linear model), so the estimate is the high-passed
gyro integral ``[1 - H(z)] theta_g``, a leaky integration of the rate; with the
accelerometer only, the gyro rate is 0, so the estimate is the low-passed accelerometer tilt
``H(z) theta_a``.  The readings of a missing sensor are never used.

**Mounting.**  ``R_sb`` (rows: the sensor's axes in body coordinates) maps body vectors to
the sensor's own axes, ``v_s = R_sb v_b``; the firmware maps back with ``R_sb^T``.  balbot
accepts signed axis permutations that are rotations (``[imu] axes``).

Functions take floats or numpy arrays (elementwise), so the scalar simulator and the
batched paths share them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Literal, TypeVar

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

__all__ = [
    "specific_force",
    "accel_tilt",
    "accel_tilt_linear",
    "rest_specific_force",
    "to_sensor",
    "to_body",
    "ALIGNED",
    "SENSOR_SETS",
    "SensorSet",
    "check_sensors",
    "has_accel",
    "has_gyro",
    "sensor_set_text",
]

#: Which sensors of the IMU a robot has: both, the gyroscope only, the accelerometer only.
SensorSet = Literal["both", "gyro", "accel"]
SENSOR_SETS: tuple[str, ...] = ("both", "gyro", "accel")


def check_sensors(sensors: object) -> str:
    """``sensors`` if it is one of :data:`SENSOR_SETS`, else ValueError."""
    if sensors not in SENSOR_SETS:
        raise ValueError(f"sensors: expected one of {', '.join(SENSOR_SETS)}, got {sensors!r}")
    return str(sensors)


def has_accel(sensors: str) -> bool:
    """The sensor set has an accelerometer (``"both"`` or ``"accel"``)."""
    return check_sensors(sensors) != "gyro"


def has_gyro(sensors: str) -> bool:
    """The sensor set has a gyroscope (``"both"`` or ``"gyro"``)."""
    return check_sensors(sensors) != "accel"


def sensor_set_text(sensors: str) -> str:
    """``"gyroscope only (no accelerometer)"`` and the like, for messages and reports."""
    return {"both": "accelerometer and gyroscope", "gyro": "gyroscope only (no accelerometer)",
            "accel": "accelerometer only (no gyroscope)"}[check_sensors(sensors)]


#: ``R_sb`` of a sensor aligned with {b}.
ALIGNED = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

#: A scalar or an array of them (elementwise): the arguments of one call are all floats or
#: all arrays (numpy is imported for the type checker only).
_X = TypeVar("_X", float, "npt.NDArray[np.float64]")
#: A vector of three components.
Vec3 = tuple[float, float, float]


def specific_force(sin_th: _X, cos_th: _X, theta_dot: _X, gamma_ddot: _X, theta_ddot: _X, *,
                   r: float, imu_x: float, imu_z: float, g: float) -> tuple[_X, _X]:
    """Specific force ``(f_x, f_z)`` at the IMU in body axes [m/s²] (module docstring).

    Parameters
    ----------
    sin_th, cos_th : float or ndarray
        ``sin(theta)``, ``cos(theta)`` of the body tilt.
    theta_dot : float or ndarray
        Tilt rate [rad/s].
    gamma_ddot, theta_ddot : float or ndarray
        Wheel and tilt angular accelerations [rad/s²].
    r, imu_x, imu_z, g : float
        Wheel radius, IMU position in {b} [m], gravity [m/s²].
    """
    lin = r * gamma_ddot
    w2 = theta_dot * theta_dot
    fx = lin * cos_th + imu_z * theta_ddot - imu_x * w2 - g * sin_th
    fz = lin * sin_th - imu_x * theta_ddot - imu_z * w2 + g * cos_th
    return fx, fz


def accel_tilt(f_x: float, f_z: float) -> float:
    """The tilt a board computes from the body-axis specific force: ``atan2(-f_x, f_z)``."""
    return math.atan2(-f_x, f_z)


def accel_tilt_linear(theta: _X, gamma_ddot: _X, theta_ddot: _X, *, r: float, imu_z: float,
                      g: float) -> _X:
    """First-order ``accel_tilt`` at the upright equilibrium: ``theta - (r γ'' + z θ'')/g``."""
    return theta - (r * gamma_ddot + imu_z * theta_ddot) / g


def imu_lever(imu_position: Sequence[float], theta_trim: float) -> float:
    """``h`` [m]: the IMU's offset from the axle along the trim vertical ``(-sin, cos)`` of
    the body's ``(x, z)``, the lever of the accelerometer tilt's first-order term
    ``(r gamma'' + h theta'') / g``; the IMU's height ``z`` for a centred robot (trim 0)."""
    z = float(imu_position[2])
    if theta_trim == 0.0:
        return z
    return z * math.cos(theta_trim) - float(imu_position[0]) * math.sin(theta_trim)


def rest_specific_force(theta: float, g: float) -> tuple[float, float]:
    """``(f_x, f_z)`` [m/s²] in body axes of a sensor at rest at the true tilt ``theta``:
    ``(-g sin theta, g cos theta)`` (``-0`` normalized to ``0``)."""
    return -g * math.sin(theta) + 0.0, g * math.cos(theta)


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def to_sensor(R_sb: Sequence[Sequence[float]], v_body: Sequence[float]) -> Vec3:
    """``R_sb v_b``: a body-frame vector in the sensor's own axes (works on array entries)."""
    return _dot(R_sb[0], v_body), _dot(R_sb[1], v_body), _dot(R_sb[2], v_body)


def to_body(R_sb: Sequence[Sequence[float]], v_sensor: Sequence[float]) -> Vec3:
    """``R_sb^T v_s``: a sensor reading in body axes."""
    col = [[R_sb[i][j] for i in range(3)] for j in range(3)]
    return _dot(col[0], v_sensor), _dot(col[1], v_sensor), _dot(col[2], v_sensor)
