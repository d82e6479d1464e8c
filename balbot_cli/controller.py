"""The discrete controller the firmware runs: estimator + LQR with integral action + yaw PI.

This is the single specification of the on-robot controller.  The simulator
drives it, and the C99 reference controller (``balbot export-controller``) is
tested sample by sample against it.  Per sample ``k`` (period ``Ts``):

1. state estimate ``x_hat = [gamma, theta, gamma_dot, theta_dot]`` and yaw ``psi_hat``
   from the raw measurements (:class:`~balbot_cli.estimators.Estimator`);
2. set-point ``r = x_ref / r_w`` [rad] from the position set-point ``x_ref`` [m];
3. common-mode voltage (the handout's law)
   ``u = Nu r - K (x_hat - Nx r) - Ki x_I``, saturated to ``u_sum = clip(u, ±V_max)``;
4. integrator ``x_I[k+1] = x_I[k] + (y - r)``, ``y = gamma_hat``, with anti-windup by
   conditional integration: the update is skipped when ``u`` is saturated and the
   update would push ``u`` further into saturation (``-Ki (y - r)`` has the sign of ``u``);
5. differential-mode voltage from the yaw PI, ``u_delta`` (psi_ref = 0);
6. ``u_l = clip(u_sum - u_delta, ±V_max)``, ``u_r = clip(u_sum + u_delta, ±V_max)``;
7. PWM duty codes ``round(u * (2^bits - 1) / V_bus)`` (signed: the sign is the
   H-bridge direction); the voltage the motor sees is ``duty * V_bus / (2^bits - 1)``.

``V_max`` is the battery voltage.  Without integral action (``Ki = None``) step 4 is
skipped and ``x_I`` stays 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .estimators import (
    Estimator,
    EstimatorConfig,
    Measurements,
    StateEstimate,
    YawController,
    YawPI,
)

__all__ = ["ControllerConfig", "ControlOutput", "Controller", "duty_code"]


@dataclass(frozen=True, eq=False)
class ControllerConfig:
    """Gains and limits of the discrete controller (SI units).

    Attributes
    ----------
    Ts : float
        Sample period [s].
    K : ndarray, shape (4,)
        State feedback [V/rad, V/rad, V/(rad/s), V/(rad/s)].
    Ki : float or None
        Integrator gain [V/(rad*sample)]; ``None`` for the nominal design.
    Nx : ndarray, shape (4,)
        State feedforward per rad of set-point.
    Nu : float
        Input feedforward [V/rad].
    v_max : float
        Voltage limit (battery) [V].
    pwm_bits : int
        PWM resolution; duty codes run from ``-(2^bits - 1)`` to ``2^bits - 1``.
    wheel_radius : float
        ``r_w`` [m], converts the position set-point to a wheel-angle set-point.
    estimator : EstimatorConfig
    yaw : YawPI
    anti_windup : bool
        Conditional integration at the voltage limit (default on).
    pwm_max : int or None
        Largest duty code (full bus voltage), e.g. 400 on a Balboa; ``None``: ``2^bits - 1``.
    v_bus : float or None
        Bus (battery) voltage that a full duty applies [V]; ``None``: ``v_max``.  ``v_max``
        is then the command limit (``[battery] voltage_limit``), at most ``v_bus``.
    """

    Ts: float
    K: np.ndarray
    Ki: float | None
    Nx: np.ndarray
    Nu: float
    v_max: float
    pwm_bits: int
    wheel_radius: float
    estimator: EstimatorConfig
    yaw: YawPI
    anti_windup: bool = True
    pwm_max: int | None = None
    v_bus: float | None = None

    @property
    def max_code(self) -> int:
        """Largest duty code: ``pwm_max`` or ``2^bits - 1``."""
        return int(self.pwm_max) if self.pwm_max is not None else 2 ** self.pwm_bits - 1

    @property
    def duty_per_volt(self) -> float:
        """PWM duty codes per volt: ``max_code / V_bus``."""
        return self.max_code / (self.v_max if self.v_bus is None else self.v_bus)


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """One sample of controller output.

    ``u_l``, ``u_r``: commanded motor voltages after saturation [V]; ``duty_l``,
    ``duty_r``: signed PWM codes; ``u_sum`` (saturated common mode), ``u_unsat``
    (before saturation), ``u_delta`` (yaw) [V]; ``x_I`` the integrator state *used*
    in this sample [rad*sample]; ``saturated``: the common mode hit the limit.
    """

    u_l: float
    u_r: float
    duty_l: int
    duty_r: int
    u_sum: float
    u_unsat: float
    u_delta: float
    x_I: float
    saturated: bool
    estimate: StateEstimate


def duty_code(u: float, duty_per_volt: float, max_code: int) -> int:
    """Signed PWM code for voltage ``u``: round half away from zero, clipped; NaN gives 0."""
    if u != u:  # NaN: the motor gets nothing (the C controller does the same)
        return 0
    code = math.floor(abs(u) * duty_per_volt + 0.5)
    code = min(code, max_code)
    return int(code) if u >= 0 else -int(code)


class Controller:
    """The runtime controller (one instance per robot; not thread-safe)."""

    def __init__(self, config: ControllerConfig):
        self.config = config
        self._K = [float(k) for k in np.asarray(config.K, dtype=float).ravel()]
        self._Nx = [float(n) for n in np.asarray(config.Nx, dtype=float).ravel()]
        if len(self._K) != 4 or len(self._Nx) != 4:
            raise ValueError("K and Nx must have 4 entries (gamma, theta, gamma_dot, theta_dot)")
        self._Ki = None if config.Ki is None else float(config.Ki)
        self._Nu = float(config.Nu)
        self._vmax = float(config.v_max)
        self._duty_per_volt = config.duty_per_volt
        self._max_code = config.max_code
        self._inv_rw = 1.0 / float(config.wheel_radius)
        self.estimator = Estimator(config.estimator)
        self.yaw = YawController(config.yaw)
        self.x_I = 0.0

    def reset(self, theta0: float = 0.0) -> None:
        """Restart: estimator at tilt ``theta0`` [rad], integrators at 0."""
        self.estimator.reset(theta0)
        self.yaw.reset()
        self.x_I = 0.0

    def step(self, meas: Measurements, x_ref: float = 0.0) -> ControlOutput:
        """Process one sample of raw measurements; ``x_ref`` is the position set-point [m]."""
        est = self.estimator.step(meas)
        r = float(x_ref) * self._inv_rw
        x = (est.gamma, est.theta, est.gamma_dot, est.theta_dot)
        u = self._Nu * r
        for i in range(4):
            u -= self._K[i] * (x[i] - self._Nx[i] * r)
        x_i = self.x_I
        if self._Ki is not None:
            u -= self._Ki * x_i
        vmax = self._vmax
        saturated = u > vmax or u < -vmax
        u_sum = min(max(u, -vmax), vmax)
        if self._Ki is not None:
            err = est.gamma - r
            pushes_further = (-self._Ki * err) * u > 0.0
            if not (self.config.anti_windup and saturated and pushes_further):
                self.x_I = x_i + err
        u_delta = self.yaw.step(est.psi, 0.0)
        u_l = min(max(u_sum - u_delta, -vmax), vmax)
        u_r = min(max(u_sum + u_delta, -vmax), vmax)
        return ControlOutput(
            u_l=u_l, u_r=u_r,
            duty_l=duty_code(u_l, self._duty_per_volt, self._max_code),
            duty_r=duty_code(u_r, self._duty_per_volt, self._max_code),
            u_sum=u_sum, u_unsat=u, u_delta=u_delta, x_I=x_i, saturated=saturated,
            estimate=est,
        )
