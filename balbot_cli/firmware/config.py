"""The firmware's configuration of a design: the discrete controller with the robot's limits
(:func:`controller_config`) and the exported firmware's arming, checks, limits and set-point
ramps (:func:`firmware_config`): what the C runs, and what the simulator runs with it."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # heavy or unneeded at import time
    from ..design.stages import DesignResult
    from ..estimate.stage import FilterResult
    from .controller import ControllerConfig


# --------------------------------------------------------------------------- controller
def _pwm_bits(robot) -> int:
    """PWM resolution in bits (the ceiling for a ``max_code`` range such as 400)."""
    if robot.pwm.bits is not None:
        return robot.pwm.bits
    return max(1, int(robot.pwm.top).bit_length())


def controller_config(design_result: DesignResult, filt: FilterResult, *,
                      anti_windup: bool = True) -> ControllerConfig:
    """The discrete controller of a design and its estimator, with the robot's limits.

    The estimator is the file's (``[estimator] kind``): the complementary filter of
    ``filt``, or the steady-state Kalman filter
    (:func:`balbot_cli.design.kalman_loop.build_kalman`, at the file's latency and noise
    keys) with ``filt``'s sensor geometry (``ControllerConfig.kalman``)."""
    from ..estimate.filters import EstimatorConfig, YawPI
    from ..robot.yaw import yaw_gains
    from .controller import ControllerConfig

    robot = design_result.model.params.robot
    plant = design_result.model.plant
    d = design_result.design
    yaw = yaw_gains(robot, design_result.model.bodies, plant, d.Ts)
    est = EstimatorConfig(Ts=d.Ts, filter=filt.tilt, velocity_window=filt.velocity.N,
                          gear_ratio=plant.N, counts_per_rev=robot.encoder.counts_per_rev,
                          wheel_radius=plant.r, wheel_distance=plant.w,
                          mounting=robot.imu.mounting, tilt_rest=float(plant.theta_trim))
    return ControllerConfig(Ts=d.Ts, K=np.asarray(d.K), Ki=d.Ki, Nx=np.asarray(d.Nx), Nu=d.Nu,
                            v_max=robot.battery.limit, pwm_bits=_pwm_bits(robot),
                            wheel_radius=plant.r, estimator=est,
                            yaw=YawPI(kp=yaw.kp, ki=yaw.ki, Ts=d.Ts),
                            anti_windup=anti_windup, pwm_max=robot.pwm.top,
                            v_bus=robot.battery.voltage, theta_trim=plant.theta_trim,
                            kalman=_kalman(design_result))


def _kalman(design_result: DesignResult):
    """The Kalman filter of a ``kind = "kalman"`` file, else ``None``."""
    if design_result.model.params.robot.estimator.kind != "kalman":
        return None
    from ..design.kalman_loop import build_kalman

    return build_kalman(design_result)


def firmware_config(design_result: DesignResult, cfg: ControllerConfig):
    """The exported firmware's arming, checks, limits and set-point ramps
    (:class:`balbot_cli.firmware.controller.FirmwareConfig`, ramps from ``[setpoints]``): what the C
    runs, and what ``simulate`` runs with it."""

    from .controller import FirmwareConfig

    robot, plant = design_result.model.params.robot, design_result.model.plant
    return FirmwareConfig.for_robot(
        float(cfg.nominal_v_bus), float(plant.g), float(cfg.Ts),
        gyro_full_scale=(None if robot.imu.gyroscope is None
                         else float(robot.imu.gyroscope.full_scale)),
        top_speed=speed_limit(plant, float(cfg.v_max)), wheel_distance=float(plant.w),
        setpoints=robot.setpoints, theta_trim=float(plant.theta_trim))


def speed_limit(plant, v_max: float) -> float:
    """The largest accepted ``|v_cmd|`` [m/s]: the steady speed at
    :data:`SPEED_VOLTAGE_FRACTION` of ``v_max`` (:func:`steady_speed_voltage` is linear in
    the speed)."""
    return SPEED_VOLTAGE_FRACTION * float(v_max) / steady_speed_voltage(plant, 1.0)


#: the fraction of the voltage limit a steady forward speed (or yaw rate) may take; the rest
#: is the headroom for balancing and for the ramp's acceleration (a closed-loop run at the
#: limit in the nominal nonlinear model peaks at about 73 % of the limit on the lab robot,
#: 68 % on the Balboa; both fall near 0.8)
SPEED_VOLTAGE_FRACTION = 0.5


def steady_speed_voltage(plant, speed: float) -> float:
    """The voltage that holds a steady forward ``speed`` [m/s] in the nonlinear model
    (``theta_dot = 0``, no acceleration): ``u = (speed / r) (N k_e + 2 (B + B_w) / k_u)``,
    back EMF plus the gearbox and rolling friction (the two rows of the dynamics with
    ``gamma_ddot = theta_ddot = 0`` add to ``mlz g sin(theta) = 2 B_w gamma_dot``)."""
    omega = float(speed) / float(plant.r)
    return omega * (float(plant.N) * float(plant.motor.k_e)
                    + 2.0 * (float(plant.B) + float(plant.B_w)) / float(plant.k_u))
