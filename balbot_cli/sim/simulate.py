"""Nonlinear closed-loop simulation of the robot with its real sensors and motor limits.

The plant is the handout's nonlinear planar model (:func:`balbot_cli.robot.plant.state_derivative`,
DC-motor actuator, inductance neglected); the controller is
:class:`balbot_cli.firmware.controller.Controller`, the same object the C export is tested against,
fed with simulated raw measurements.  Per sample ``k`` (``t_k = k Ts``):

1. **sensors** from the true state ``x(t_k)`` and the accelerations
   ``f(x(t_k), u(t_k^-))`` (the voltage applied just before the sample instant: with a
   latency ``d Ts + delta`` that of sample ``k-d-1``): the physical
   accelerometer (specific force, :mod:`balbot_cli.robot.sensors`), the gyro and the encoders

   .. math::

       f_x &= r\\ddot\\gamma\\cos\\vartheta + z\\,\\ddot\\vartheta - x\\,\\dot\\vartheta^2
             - g\\sin\\vartheta \\\\
       f_z &= r\\ddot\\gamma\\sin\\vartheta - x\\,\\ddot\\vartheta - z\\,\\dot\\vartheta^2
             + g\\cos\\vartheta \\\\
       \\omega_y &= \\dot\\vartheta + b_g + d_g t \\\\
       \\text{counts} &= \\lfloor N (\\gamma - \\vartheta)\\,\\text{cpr} / (2\\pi) \\rfloor

   with the IMU at ``(x, z)`` = ``robot.imu.position[0, 2]``, rotated into the sensor's own
   axes by the mounting ``R_sb`` (``[imu] axes``): the controller gets raw readings in
   sensor axes, as on the robot.  (The handout's ``R_o^b(p'' + g^o)`` has the gravity
   term with the wrong sign relative to the kinematic one; see README.)  The
   encoders read 0 at the reference pose ``gamma = theta = psi = 0``; without a turn
   (``psi = 0``) both encoders see the same angle.  IMU noise is white,
   independent per sample and per sensor axis, with rms
   ``noise_density * sqrt(bandwidth)``: the MPU6050's
   output low-pass (94 Hz accelerometer, 98 Hz gyro) sits near the 50 Hz Nyquist
   frequency of the 100 Hz controller, so consecutive samples are practically
   uncorrelated and this is the standard discrete model.  Then both IMU channels are
   quantized to ``bits`` at ``full_scale`` (``LSB = 2 full_scale / 2^bits``, code
   ``floor(v/LSB + 1/2)`` clipped to ``[-2^(bits-1), 2^(bits-1) - 1]``).
   The encoders see each wheel's angle relative to the body: with the heading ``psi``
   (positive turning left) the wheels turn ``gamma -+ (w / 2r) psi`` (``w`` the track
   width), so ``enc_l = floor(k (gamma - (w/2r) psi - theta))``,
   ``enc_r = floor(k (gamma + (w/2r) psi - theta))``, ``k = N cpr / (2 pi)``; the
   estimator's ``psi_hat = (r/w)(theta_r - theta_l)`` is then ``psi`` up to one count
   of the difference.
   ``ideal_sensors``: no noise and no quantization (IMU and encoders; the encoders then
   report real-valued counts, which the estimator accepts); a gyro bias/drift, when
   given, is still applied.  A robot without an accelerometer or without a gyroscope
   (``[imu]``, :attr:`SensorModel.sensors`) reads 0 on the missing sensor's axes; the
   controller does not read them (it runs the complementary filter with that input at zero,
   :mod:`balbot_cli.estimate.filters`), and a gyro bias or drift acts on the gyro-only
   robot's leaky integration, leaving the bounded tilt error ``bias_error * b``.
2. **controller**: :meth:`Controller.step` (estimator, LQR law, anti-windup, yaw PI,
   PWM duty codes).  At ``k = 0`` the estimator is reset to the first accelerometer
   tilt ``atan2(-f_x, f_z)`` (the firmware's ``fast_tilt`` when the configuration has
   it), as the firmware does at start-up (without an accelerometer: to the tilt
   set-point, the trim, which is all a gyro-only robot knows), and the controller starts
   **armed**
   (``Controller.mode = MODE_ARMED`` right after :meth:`Controller.reset`, which leaves
   the integrators and the set-point origins at 0, exactly what arming at encoder zero
   does): with the exported firmware's configuration
   (:func:`balbot_cli.firmware.config.firmware_config`: arming, checks, limits, set-point ramps)
   the run is that of a robot held upright at ``gamma = 0``, heading 0, through the
   firmware's settle phase, armed there (the reference captured at encoder zero), then
   put at ``theta0`` and released at ``t = 0``: it does not wait ``arm_samples``.  With
   the default :data:`~balbot_cli.firmware.controller.LEGACY_FIRMWARE` (no arming, checks or
   ramps) this is what the controller does by itself at its first sample.
3. **actuator**: with PWM quantization (default) each motor sees
   ``duty * V_bus / (2^bits - 1)`` and the planar plant gets the common mode
   ``u_a = (u_l + u_r) / 2``, the yaw model the differential mode
   ``u_Delta = (u_r - u_l) / 2`` (both after the quantization); they are within
   ``±V_bus`` because the controller clips.  **Latency** ``tau = d Ts + delta``
   (``0 <= delta < Ts``, :func:`balbot_cli.design.discretize.split_latency`; ``latency``, by
   default the robot's ``[timing]``, :attr:`balbot_cli.robot.params.Robot.latency`): the duty
   computed at ``t_k`` takes effect at ``t_k + tau`` and is held until the next one
   does, so over ``[t_k, t_{k+1})`` the bridge gives the voltage of sample ``k-d-1``
   until ``t_k + delta`` and that of sample ``k-d`` after it (0 V for samples before
   the first); whole samples go through a queue of pending commands, and the RK4
   integration of the period is split at ``t_k + delta`` (each part in equal steps no
   longer than ``Ts / substeps``).  This is the loop of
   :func:`balbot_cli.design.loop.implemented_loop` with ``latency``.  With ``tau = 0`` the
   voltage is held over ``[t_k, t_{k+1})`` (zero-order hold) and nothing is split.
   ``delay``: a latency of exactly one sample period (the voltage computed at sample
   ``k`` is applied from ``t_{k+1}``; 0 V during the first period); it replaces the
   robot's latency and cannot be combined with an explicit ``latency``.  The input
   disturbance ``d`` [V] is added to the motor voltage on every period that
   starts at or after ``disturbance_at`` (it models a load, so it is not clipped by
   the battery, nor delayed); ``yaw_disturbance`` [V] is added to ``u_Delta`` the same way.
4. **plant**: fixed-step classical RK4 with ``substeps`` steps per ``Ts`` on the
   nonlinear model.  :class:`PlantDynamics` transcribes
   :func:`~balbot_cli.robot.plant.state_derivative` operation for operation, on Python floats
   for single runs (~50x faster than numpy on 4-element arrays) and on one numpy array
   per state component for batches (:func:`simulate_batch`); tests check both are
   bitwise equal to RK4 on :func:`~balbot_cli.robot.plant.state_derivative` itself.

5. **yaw**: the decoupled linear yaw model of :mod:`balbot_cli.robot.yaw`,
   ``J psi'' = -b psi' + k u_Delta``, advanced over each period by its exact
   zero-order-hold discretization (:func:`~balbot_cli.robot.yaw.discretize_yaw`, closed form;
   the differential voltage is held over the period, so this is exact, not an
   approximation of the model).  The pitch-yaw coupling terms of the 3D robot
   (centrifugal and gyroscopic terms while turning and tilting, the yaw inertia's
   dependence on the tilt) are neglected: ``balbot verify --engine mujoco`` measures
   what that costs.  Without yaw commands, yaw disturbance and initial heading the yaw
   state stays exactly 0 and the pitch run is bit for bit the planar one.
   The top-view path follows from the samples, ``x' = r gamma' cos psi``,
   ``y' = r gamma' sin psi`` (planar approximation), each period integrated as an arc of
   constant curvature: ``dx = r dgamma sinc(dpsi/2) cos(psi_mid)``, ``dy = ... sin``,
   exact when ``psi`` is affine in ``gamma`` over the period (a straight run gives
   ``y = 0`` exactly).

A run stops early (series truncated after the sample) when ``|theta| > 45 deg`` or the
state is not finite: it *fell*.

**Trim.**  For a robot whose centre of mass is off the body z axis the plant's ``theta`` is
the tilt from the trim tilt (:mod:`balbot_cli.robot.plant`: the dynamics in that
coordinate are exactly the handout's with the trim constants); the body's true tilt is
``theta + theta_trim`` (:attr:`SensorModel.theta_trim`, :attr:`SimResult.theta_trim`), and
the sensors see it: the accelerometer's specific force at the true tilt, the encoders
``k (gamma - theta - theta_trim)``.  The controller estimates the true tilt and subtracts
its own set-point (:attr:`ControllerConfig.theta_trim`); ``x_hat``'s tilt is recorded from
that set-point, in the coordinates of ``x``.  ``theta0`` and the 45 deg fall angle count
from the trim.  For a centred robot (``theta_trim = 0``) nothing changes, bit for bit.

Only numpy is imported at module level; scipy is not used.

*Size.* Over 800 lines: the sensor model's use, the scalar engine with its latency queue
(and its variant with the IMU read before the sampling instant), the firmware's arming and
ramps, the summaries and verdicts; the rendering has left for
:mod:`balbot_cli.render.sim`, Monte Carlo for :mod:`balbot_cli.sim.montecarlo`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Literal

import numpy as np

from ..design.scenarios import ramp_at
from ..errors import OptionError
from ..estimate.filters import Measurements
from ..firmware.controller import (
    LEGACY_FIRMWARE,
    MODE_ARMED,
    Controller,
    ControllerConfig,
    FirmwareConfig,
)
from ..robot.plant import PlantParams, linear_model, state_derivative
from ..robot.sensors import specific_force, to_sensor

if TYPE_CHECKING:
    from pathlib import Path

    from ..design.lqr import Design
    from ..design.stages import DesignOptions
    from ..estimate.stage import FilterOptions
    from ..robot.params import ParamsFile, Robot

__all__ = ["FALL_ANGLE", "SETTLE_THETA", "SETTLE_POSITION", "SimOptions", "SimSummary",
           "SimResult", "LinearSimResult", "SensorModel", "sensor_model", "accelerometer",
           "quantize", "encoder_counts", "measure", "PlantDynamics", "rk4", "simulate",
           "simulate_linear", "simulate_batch", "VECTORIZE_MIN_RUNS", "run_simulation",
           "summarize", "CSV_COLUMNS", "YawMetrics", "yaw_metrics", "top_view_path", "SETTLE_PSI",
           "resolve_latency", "substep_split"]

#: |theta| beyond which the robot has fallen [rad] (45 deg).
FALL_ANGLE = math.pi / 4
#: Settled: |theta| stays below this [rad] (0.5 deg) ...
SETTLE_THETA = math.radians(0.5)
#: ... and the position error below max(this [m], 2 % of the set-point step).
SETTLE_POSITION = 5e-3
_SETTLE_REL = 0.02
#: Heading settled: |psi - psi*| below max(this [rad] (0.5 deg), 2 % of the heading step).
SETTLE_PSI = math.radians(0.5)
#: Largest |yaw set-point| and |initial heading| [rad] (one turn).
MAX_YAW_SETPOINT = 2.0 * math.pi
#: Largest |yaw disturbance| [V].
MAX_YAW_DISTURBANCE = 100.0

CSV_COLUMNS = ("t", "gamma", "theta", "gamma_dot", "theta_dot", "gamma_hat", "theta_hat",
               "gamma_dot_hat", "theta_dot_hat", "u_cmd", "u_applied", "duty_l", "duty_r",
               "psi", "psi_dot", "psi_hat", "u_delta_applied", "pos_x", "pos_y")


# --------------------------------------------------------------------------- options
def _finite(name: str, value, what: str = "a finite number") -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(value)):
        raise OptionError(name, f"expected {what}, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class SimOptions:
    """One simulated scenario (SI units).

    Attributes
    ----------
    theta0 : float
        Initial tilt [rad] (the robot starts at rest, ``gamma = 0``); ``|theta0| < 90 deg``.
    setpoint : float
        Position set-point step at ``t = 0`` [m]; ``gamma* = setpoint / r``.
    setpoint_rate : float
        For the plain control law (no firmware configuration: its ramps are its own): the
        position set-point follows ``setpoint`` at this rate [m/s] as the firmware's ramp
        does (:func:`balbot_cli.design.scenarios.ramp_at`); infinite (default): a raw step.
    disturbance : float
        Constant input voltage disturbance [V] added to the motor voltage ...
    disturbance_at : float
        ... from this time on [s] (>= 0).
    t_end : float
        Simulated time [s], ``0 < t_end <= 3600``.
    seed : int
        Seed of the sensor noise (``numpy.random.Generator(PCG64(seed))``), >= 0.
    gyro_bias : float
        Gyro bias [rad/s].
    gyro_drift : float
        Gyro drift [rad/s²]: the gyro error is ``gyro_bias + gyro_drift * t``.
    delay : bool
        One-sample computation delay: the voltage computed at sample k acts from k+1; a
        latency of exactly ``Ts`` that replaces the robot's (not with ``latency``).
    ideal_sensors : bool
        No noise, no quantization (IMU and encoders).
    quantize_pwm : bool
        Apply the PWM duty-code quantization to the motor voltage (default on; it is an
        actuator property, so ``ideal_sensors`` does not turn it off).
    substeps : int
        RK4 steps per sample period (>= 1).
    plant_model : "nonlinear" or "linear"
        ``"linear"`` replaces the plant by its linearization ``A x + B u`` (sensors
        unchanged): the reference that isolates the plant's nonlinearity in tests.
    yaw_setpoint : float
        Heading set-point step at ``t = 0`` [rad] (the controller's ``psi_cmd``, positive
        turning left); ``|yaw_setpoint| <= 2 pi``.
    yaw_disturbance : float
        Differential voltage disturbance [V] added to ``u_Delta = (u_r - u_l)/2`` from
        ``disturbance_at`` on (it turns the robot left when positive); ``|V| <= 100``.
    psi0 : float
        Initial heading [rad] relative to the reference heading at which the encoders
        read 0 (a heading error the yaw loop removes); ``|psi0| <= 2 pi``.
    latency : float or None
        Time from the sampling instant to the new duty taking effect [s] (module
        docstring, step 3), finite and >= 0, at most 10 sample periods (checked by
        :func:`resolve_latency` where ``Ts`` is known); ``None``: the robot's
        (:attr:`balbot_cli.robot.params.Robot.latency`, 0 without a ``[timing]`` table).
    imu_delay : float
        The IMU's reading at ``t_k`` is the state at ``t_k - imu_delay`` [s] (its data age
        and filter delay: ``0.5 / [imu] output_rate + [imu] filter_delay``) while the
        encoders are read at ``t_k``; ``latency`` is then the time from the sampling instant
        to the duty (the bus and the controller).  0 (default): every sensor at ``t_k``,
        the whole ``[timing]`` latency on the duty (conservative for the encoders).  At most
        one sample period.
    held : bool
        The robot was held still until ``t = 0`` and is let go then: the first sample
        reads it at rest (no accelerations in the accelerometer's specific force) and the
        tilt filter starts at the noise-free reading at rest (it has averaged the held
        robot while arming) and the set-point origins at its encoder counts, as the
        firmware arms a robot held at ``theta0`` (``balbot verify --engine simavr``).
        Default: the robot is free from ``t = 0`` and the first reading already has its
        falling accelerations in it (the estimator then starts off the true tilt).
    """

    theta0: float = math.radians(5.0)
    setpoint: float = 0.0
    setpoint_rate: float = math.inf
    disturbance: float = 0.0
    disturbance_at: float = 0.0
    t_end: float = 10.0
    seed: int = 0
    gyro_bias: float = 0.0
    gyro_drift: float = 0.0
    delay: bool = False
    ideal_sensors: bool = False
    quantize_pwm: bool = True
    substeps: int = 10
    plant_model: Literal["nonlinear", "linear"] = "nonlinear"
    yaw_setpoint: float = 0.0
    yaw_disturbance: float = 0.0
    psi0: float = 0.0
    latency: float | None = None
    held: bool = False
    imu_delay: float = 0.0

    @property
    def yaw_active(self) -> bool:
        """A yaw command, yaw disturbance or initial heading: the run turns."""
        return self.yaw_setpoint != 0.0 or self.yaw_disturbance != 0.0 or self.psi0 != 0.0

    def __post_init__(self) -> None:
        th = _finite("--theta0", self.theta0, "a tilt in rad")
        if abs(th) >= math.pi / 2:
            raise OptionError("--theta0", f"expected |theta0| < 90 deg, got {math.degrees(th):g}"
                              " deg (the robot starts lying on the ground)")
        rate = self.setpoint_rate
        if isinstance(rate, bool) or not isinstance(rate, (int, float, np.floating)) \
                or not rate > 0:
            raise OptionError("setpoint_rate", f"expected a speed > 0 [m/s] (inf: a raw step),"
                              f" got {rate!r}")
        sp = _finite("--setpoint", self.setpoint, "a position in m")
        if abs(sp) > 1000.0:
            raise OptionError("--setpoint", f"expected |setpoint| <= 1000 m, got {sp:g} m")
        _finite("--disturbance", self.disturbance, "a voltage in V")
        at = _finite("--disturbance-at", self.disturbance_at, "a time in s")
        if at < 0:
            raise OptionError("--disturbance-at", f"expected a time >= 0 s, got {at:g} s")
        te = _finite("--t-end", self.t_end, "a time in s")
        if not 0.0 < te <= 3600.0:
            raise OptionError("--t-end", f"expected 0 < t_end <= 3600 s, got {te:g} s")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) \
                or self.seed < 0:
            raise OptionError("--seed", f"expected an integer >= 0, got {self.seed!r}")
        _finite("--gyro-bias", self.gyro_bias, "a rate in rad/s")
        _finite("--gyro-drift", self.gyro_drift, "a rate change in rad/s^2")
        for name, flag in (("--delay", self.delay), ("--ideal-sensors", self.ideal_sensors),
                           ("quantize_pwm", self.quantize_pwm), ("held", self.held)):
            if not isinstance(flag, bool):
                raise OptionError(name, f"expected true or false, got {flag!r}")
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, (int, np.integer)) \
                or not 1 <= self.substeps <= 10000:
            raise OptionError("substeps", f"expected an integer from 1 to 10000, got"
                              f" {self.substeps!r}")
        for name, value, unit, lim in (
                ("--yaw-setpoint", self.yaw_setpoint, "a heading in rad", MAX_YAW_SETPOINT),
                ("--yaw-disturbance", self.yaw_disturbance, "a voltage in V",
                 MAX_YAW_DISTURBANCE),
                ("psi0", self.psi0, "a heading in rad", MAX_YAW_SETPOINT)):
            v = _finite(name, value, unit)
            if abs(v) > lim:
                shown = (f"{math.degrees(lim):g} deg, got {math.degrees(v):g} deg"
                         if "heading" in unit else f"{lim:g} V, got {v:g} V")
                raise OptionError(name, f"expected |value| <= {shown}")
        if self.plant_model not in ("nonlinear", "linear"):
            raise OptionError("plant_model", f"I don't know the plant model {self.plant_model!r};"
                              " I know: 'nonlinear', 'linear'")
        dly = _finite("imu_delay", self.imu_delay, "a time >= 0 in s")
        if dly < 0.0:
            raise OptionError("imu_delay", f"expected a time >= 0 s, got {dly:g} s")
        if self.latency is not None:
            lat = _finite("--latency", self.latency, "a time >= 0 in s")
            if lat < 0.0:
                raise OptionError("--latency", f"expected a time >= 0 s, got {lat:g} s")
            if self.delay:
                raise OptionError("--delay", "is a latency of one sample period; give either"
                                  " --delay or --latency, not both")


def resolve_latency(opts: SimOptions, robot_latency: float, ts: float
                    ) -> tuple[float, int, float]:
    """``(tau, d, delta)``: the latency a run uses [s], ``tau = d Ts + delta``.

    ``opts.delay``: ``Ts`` (one whole sample); else ``opts.latency``, or ``robot_latency``
    (the robot's ``[timing]``) when that is ``None``.  At most
    :data:`~balbot_cli.design.discretize.MAX_LATENCY_SAMPLES` sample periods: beyond,
    :class:`OptionError` on ``--latency`` (an option) or :class:`ParameterError` on
    ``timing`` (the robot's).  ``d``, ``delta`` from
    :func:`~balbot_cli.design.discretize.split_latency` (the loop model's split, so that both
    agree on what is a whole sample).
    """
    from ..design.discretize import checked_latency, split_latency

    ts = float(ts)
    if opts.delay:
        return ts, 1, 0.0
    tau = checked_latency(opts.latency, robot_latency, ts)
    d, delta = split_latency(tau, ts)
    return tau, d, delta


def substep_split(ts: float, delta: float, substeps: int) -> tuple[tuple[float, int], ...]:
    """The RK4 steps of one period ``Ts`` whose input switches at ``delta`` after its start:
    ``((h, n),)`` (``n = substeps`` steps of ``Ts / substeps``) for ``delta = 0``, else
    ``((h1, n1), (h2, n2))``: ``[0, delta)`` and ``[delta, Ts)`` each in equal steps of at
    most ``Ts / substeps`` (at least one step each)."""
    ts = float(ts)
    if delta == 0.0:
        return ((ts / substeps, int(substeps)),)
    h = ts / substeps
    out = []
    for span in (float(delta), ts - float(delta)):
        n = max(1, math.ceil(span / h - 1e-9))
        out.append((span / n, n))
    return tuple(out)


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class SimSummary:
    """What a run shows.

    Attributes
    ----------
    fell : bool
        ``|theta|`` exceeded 45 deg or the state stopped being finite.
    fell_at : float or None
        Time of the sample where that was detected [s].
    max_abs_theta, final_theta : float
        [rad] over the recorded samples / at the last one.
    final_position : float
        ``r gamma`` at the last sample [m].
    peak_voltage : float
        ``max |u_applied|`` [V], the H-bridge voltage (disturbance excluded).
    saturated_fraction : float
        Fraction of samples where the controller's common mode hit the voltage limit.
    settling_time : float or None
        The earliest sample time after which, up to the end of the run, both
        ``|theta| <= 0.5 deg`` and ``|r gamma - x*| <= max(5 mm, 2 % |x*|)`` hold
        (``x*`` the set-point).  ``None`` when it never settles: the condition fails at
        the last sample (for example a permanent offset) or the robot fell.
    t_end : float
        Time of the last recorded sample [s].
    samples : int
        Number of recorded samples.
    verdict : str
        ``"fell"``, ``"limit cycle"``, ``"saturated"``, ``"settled"`` or ``"not settled"``
        (:func:`run_verdict`).
    stable : bool
        Not fallen and ending neither in a limit cycle nor in sustained saturation.
    step : StepMetrics or None
        Position-step metrics when the set-point is not zero.
    """

    fell: bool
    fell_at: float | None
    max_abs_theta: float
    final_theta: float
    final_position: float
    peak_voltage: float
    saturated_fraction: float
    settling_time: float | None
    t_end: float
    samples: int
    verdict: str = "not settled"
    stable: bool = True
    step: StepMetrics | None = None


@dataclass(frozen=True)
class StepMetrics:
    """What ``stepinfo`` gives for the position ``y = r gamma`` after a set-point step ``x*``.

    Attributes
    ----------
    rise_time : float or None
        From the first sample with ``y >= 10 %`` to the first with ``y >= 90 %`` of ``x*``
        (signs taken along ``x*``) [s]; ``None`` if 90 % is never reached.
    overshoot : float
        ``max(0, max(y/x*) - 1) * 100`` [%].
    undershoot : float
        ``max(0, -min(y/x*)) * 100`` [%]: the initial wrong-way motion a right-half-plane
        zero forces on a balancing robot.
    settling_time : float or None
        The earliest time after which ``|y - x*| <= 2 % |x*|`` to the end of the run [s];
        ``None`` when the band is left at the last sample.
    steady_state_error : float
        ``y - x*`` at the last sample [m].
    """

    rise_time: float | None
    overshoot: float
    undershoot: float
    settling_time: float | None
    steady_state_error: float


@dataclass(frozen=True, eq=False)
class SimResult:
    """The time series of a nonlinear run (one row per sample, ``t_k = k Ts``).

    Attributes
    ----------
    t : ndarray (n,)
        [s].
    x, x_hat : ndarray (n, 4)
        True state and the controller's estimate ``[gamma, theta, gamma_dot, theta_dot]``.
    u_cmd : ndarray (n,)
        Common-mode voltage the controller commands at sample k (saturated) [V].
    u_applied : ndarray (n,)
        H-bridge common-mode voltage held over ``[t_k + delta, t_{k+1})`` (PWM-quantized):
        the command of sample ``k - d`` for a latency ``d Ts + delta`` (with ``delay`` the
        previous sample's; over ``[t_k, t_k + delta)`` the bridge still gives
        ``u_applied[k-1]``) [V].
    disturbance : ndarray (n,)
        Input disturbance over ``[t_k, t_{k+1})`` [V]; the plant gets ``u_applied + d``.
    duty_l, duty_r : ndarray of int (n,)
        Signed PWM codes commanded at sample k.
    saturated : ndarray of bool (n,)
    reference : ndarray (n,)
        Wheel-angle set-point ``x*/r`` [rad].
    summary : SimSummary
    options : SimOptions
    Ts, wheel_radius, v_bus : float
    psi, psi_dot : ndarray (n,)
        True heading [rad] (positive turning left) and yaw rate [rad/s].
    psi_hat : ndarray (n,)
        The estimator's heading ``(r/w)(theta_r - theta_l)`` from the encoders [rad].
    u_delta_applied : ndarray (n,)
        Differential voltage ``(u_r - u_l)/2`` held over ``[t_k, t_{k+1})`` (PWM-quantized,
        delayed with ``delay``; the yaw disturbance excluded) [V].
    position : ndarray (n, 2)
        Top-view path ``(x, y)`` of the axle midpoint [m] (module docstring), from the
        start point, ``x`` along the initial heading ``psi = 0``.
    psi_ref : float
        Heading set-point [rad].
    latency : float
        The latency the run used [s] (:func:`resolve_latency`).
    firmware : FirmwareConfig or None
        The controller's firmware configuration when it is not
        :data:`~balbot_cli.firmware.controller.LEGACY_FIRMWARE` (the exported firmware: arming,
        checks, limits, set-point ramps; the run starts armed), ``None`` for the plain law.
    theta_trim : float
        The robot's trim tilt [rad]: ``x``'s tilt counts from it (module docstring, "Trim");
        the body's true tilt is :attr:`theta_true`.
    estimator : str
        ``"complementary"`` or ``"kalman"``: the estimator the controller ran
        (``ControllerConfig.kalman``).
    """

    t: np.ndarray
    x: np.ndarray
    x_hat: np.ndarray
    u_cmd: np.ndarray
    u_applied: np.ndarray
    disturbance: np.ndarray
    duty_l: np.ndarray
    duty_r: np.ndarray
    saturated: np.ndarray
    reference: np.ndarray
    summary: SimSummary
    options: SimOptions
    Ts: float
    wheel_radius: float
    v_bus: float
    psi: np.ndarray | None = None
    psi_dot: np.ndarray | None = None
    psi_hat: np.ndarray | None = None
    u_delta_applied: np.ndarray | None = None
    position: np.ndarray | None = None
    psi_ref: float = 0.0
    latency: float = 0.0
    firmware: FirmwareConfig | None = None
    theta_trim: float = 0.0
    estimator: str = "complementary"

    @property
    def theta_true(self) -> np.ndarray:
        """The body's true tilt ``x[:, 1] + theta_trim`` [rad] (n,)."""
        return self.x[:, 1] + self.theta_trim

    @property
    def ramps(self) -> bool:
        """The set-points were ramped (the firmware configuration has a finite ramp)."""
        return _has_ramps(self.firmware)


def _has_ramps(fw: FirmwareConfig | None) -> bool:
    return fw is not None and any(math.isfinite(v) for v in (
        fw.ramp_speed, fw.ramp_accel, fw.yaw_ramp_rate, fw.yaw_ramp_accel))


@dataclass(frozen=True, eq=False)
class LinearSimResult:
    """The design's discrete linear closed loop (ideal state feedback, no limits).

    ``t`` (n,), ``x`` (n, 4), ``x_I`` (n,) integrator state used at sample k, ``u`` (n,)
    control computed at k, ``u_applied`` (n,) held over ``[t_k, t_{k+1})`` (``u`` delayed
    by one sample with ``delay``), ``disturbance`` (n,), ``reference`` (n,) [rad], and
    the same ``summary`` as a nonlinear run (``saturated_fraction`` = 0).
    """

    t: np.ndarray
    x: np.ndarray
    x_I: np.ndarray
    u: np.ndarray
    u_applied: np.ndarray
    disturbance: np.ndarray
    reference: np.ndarray
    summary: SimSummary
    options: SimOptions
    Ts: float
    wheel_radius: float


# --------------------------------------------------------------------------- sensors
@dataclass(frozen=True)
class SensorModel:
    """Sensor constants (SI).

    ``imu_x``, ``imu_z``: IMU position in {b} [m]; ``g`` [m/s²]; ``r`` wheel radius [m];
    ``acc_sigma``, ``gyro_sigma``: per-sample noise rms [m/s², rad/s];
    ``acc_lsb``, ``gyro_lsb``: quantization steps; ``acc_bits``, ``gyro_bits``;
    ``counts_per_rad``: encoder counts per rad of rotor angle relative to the body
    times the gear ratio, ``N cpr / (2 pi)`` [1/rad of gamma - theta]; ``track``: the
    track width ``w`` [m] (the wheels turn ``-+ (w/2r) psi`` with the heading);
    ``theta_trim``: the robot's trim tilt [rad], added to the state's tilt to give the
    body's true tilt the sensors see (module docstring, "Trim"); ``sensors``: ``"both"``,
    ``"gyro"`` or ``"accel"`` (``[imu]``): a missing sensor reads 0 on every axis (its
    constants above are then placeholders).
    """

    imu_x: float
    imu_z: float
    g: float
    r: float
    acc_sigma: float
    acc_lsb: float
    acc_bits: int
    gyro_sigma: float
    gyro_lsb: float
    gyro_bits: int
    counts_per_rad: float
    mounting: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0),
                                                        (0.0, 0.0, 1.0))
    track: float = 0.0
    theta_trim: float = 0.0
    sensors: str = "both"


def sensor_model(robot: Robot, plant: PlantParams) -> SensorModel:
    """The sensors of ``robot``: noise rms ``noise_density * sqrt(bandwidth)`` per sample.

    The quantization step is the chip's datasheet sensitivity when ``[imu] chip`` is given
    (:func:`balbot_cli.firmware.imu_chips.chip_config`, the float32 LSB the exported sketch
    multiplies by: 35 mdps on the LSM6DS33 at +-1000 dps), else ``2 full_scale / 2^bits``.
    """
    acc, gyr = robot.imu.accelerometer, robot.imu.gyroscope
    # a missing sensor reads 0 (placeholders: no noise, any LSB)
    acc_lsb = 2.0 * acc.full_scale / 2 ** acc.bits if acc is not None else 1.0
    gyro_lsb = 2.0 * gyr.full_scale / 2 ** gyr.bits if gyr is not None else 1.0
    if robot.imu.chip is not None:
        from ..firmware.imu_chips import chip_config

        chip = chip_config(robot.imu)
        acc_lsb = chip.acc_lsb if acc is not None else acc_lsb
        gyro_lsb = chip.gyro_lsb if gyr is not None else gyro_lsb
    return SensorModel(
        imu_x=float(robot.imu.position[0]), imu_z=float(robot.imu.position[2]),
        g=plant.g, r=plant.r,
        acc_sigma=acc.noise_density * math.sqrt(acc.bandwidth) if acc is not None else 0.0,
        acc_lsb=acc_lsb, acc_bits=acc.bits if acc is not None else 16,
        gyro_sigma=gyr.noise_density * math.sqrt(gyr.bandwidth) if gyr is not None else 0.0,
        gyro_lsb=gyro_lsb, gyro_bits=gyr.bits if gyr is not None else 16,
        counts_per_rad=plant.N * robot.encoder.counts_per_rev / (2.0 * math.pi),
        mounting=robot.imu.mounting, track=plant.w, theta_trim=plant.theta_trim,
        sensors=robot.imu.sensors,
    )


def accelerometer(sm: SensorModel, theta: float, theta_dot: float, gamma_ddot: float,
                  theta_ddot: float) -> tuple[float, float]:
    """Noise-free specific force ``(f_x, f_z)`` in the BODY frame [m/s²] (module docstring)."""
    return specific_force(math.sin(theta), math.cos(theta), theta_dot, gamma_ddot, theta_ddot,
                          r=sm.r, imu_x=sm.imu_x, imu_z=sm.imu_z, g=sm.g)


def quantize(value: float, lsb: float, bits: int) -> float:
    """Round to the nearest code ``floor(v/LSB + 1/2)``, clipped to the signed ``bits`` range."""
    half = 1 << (bits - 1)
    code = math.floor(value / lsb + 0.5)
    code = min(max(code, -half), half - 1)
    return code * lsb


def encoder_counts(sm: SensorModel, gamma: float, theta: float, *, ideal: bool = False,
                   psi: float = 0.0):
    """``floor(N (gamma - theta) cpr / (2 pi))`` (int), or the exact real value if ``ideal``;
    with a heading ``psi`` the pair ``(left, right)`` of ``floor(k (gamma -+ (w/2r) psi -
    theta))``."""
    if psi != 0.0:
        return tuple(c if ideal else math.floor(c) for c in _wheel_counts(sm, gamma, theta, psi))
    c = sm.counts_per_rad * (gamma - theta)
    return c if ideal else math.floor(c)


def _wheel_counts(sm: SensorModel, gamma: float, theta: float, psi: float
                  ) -> tuple[float, float]:
    """Real-valued counts ``k (gamma -+ (w/2r) psi - theta)`` of the left and right wheel."""
    d = (sm.track / (2.0 * sm.r)) * psi
    k = sm.counts_per_rad
    return k * ((gamma - d) - theta), k * ((gamma + d) - theta)


def measure(sm: SensorModel, x: Sequence[float], gamma_ddot: float, theta_ddot: float,
            t: float, noise: Sequence[float] | None, *, gyro_bias: float = 0.0,
            gyro_drift: float = 0.0, psi: float = 0.0) -> Measurements:
    """Raw measurements (sensor axes) at state ``x`` with accelerations ``gamma_ddot, theta_ddot``.

    ``noise``: six standard-normal draws (accelerometer x, y, z, then gyro x, y, z, in
    the sensor's axes), scaled here by the sensor rms; ``None`` for ideal sensors (no
    noise, no quantization, real-valued encoder counts).  The gyro bias and drift act on
    the pitch axis.  ``psi`` [rad]: the heading, which makes the wheels' counts differ
    (module docstring); at ``psi = 0`` both read ``k (gamma - theta)``.  A sensor the
    robot does not have (``sm.sensors``) reads 0 on every axis.
    """
    if sm.sensors != "both":
        m = measure(replace(sm, sensors="both"), x, gamma_ddot, theta_ddot, t, noise,
                    gyro_bias=gyro_bias, gyro_drift=gyro_drift, psi=psi)
        zero = (0.0, 0.0, 0.0)
        return Measurements(m.enc_left, m.enc_right, zero if sm.sensors == "gyro" else m.acc,
                            zero if sm.sensors == "accel" else m.gyro)
    gamma, theta, _, theta_dot = x
    theta = theta + sm.theta_trim  # the body's true tilt (module docstring, "Trim")
    fx, fz = accelerometer(sm, theta, theta_dot, gamma_ddot, theta_ddot)
    gy = theta_dot + gyro_bias + gyro_drift * t
    acc = to_sensor(sm.mounting, (fx, 0.0, fz))
    gyro = to_sensor(sm.mounting, (0.0, gy, 0.0))
    if psi == 0.0:
        enc_l = enc_r = sm.counts_per_rad * (gamma - theta)
    else:
        enc_l, enc_r = _wheel_counts(sm, gamma, theta, psi)
    if noise is None:
        return Measurements(enc_l, enc_r, acc, gyro)
    enc_l, enc_r = math.floor(enc_l), math.floor(enc_r)
    a_s, a_l, a_b = sm.acc_sigma, sm.acc_lsb, sm.acc_bits
    g_s, g_l, g_b = sm.gyro_sigma, sm.gyro_lsb, sm.gyro_bits
    return Measurements(
        enc_l, enc_r,
        (quantize(acc[0] + a_s * noise[0], a_l, a_b), quantize(acc[1] + a_s * noise[1], a_l, a_b),
         quantize(acc[2] + a_s * noise[2], a_l, a_b)),
        (quantize(gyro[0] + g_s * noise[3], g_l, g_b), quantize(gyro[1] + g_s * noise[4], g_l, g_b),
         quantize(gyro[2] + g_s * noise[5], g_l, g_b)),
    )


# --------------------------------------------------------------------------- dynamics
class PlantDynamics:
    """The plant's ``f(x, u)`` and its RK4, without numpy's per-call overhead.

    :func:`~balbot_cli.robot.plant.state_derivative` transcribed operation for operation
    (same results, bit for bit): :meth:`accel` and :meth:`rk4` on Python floats (the
    single-run hot loop), :meth:`rk4_batch` on arrays of runs.  ``linear=True`` gives
    the linearization ``A x + B u`` at the upright equilibrium instead.
    """

    __slots__ = ("m11", "m12_0", "m22", "mlz_r", "mlz_g", "k_u", "bw2", "bb", "lin", "ab",
                 "plant")

    def __init__(self, p: PlantParams, *, linear: bool = False):
        self.plant = p
        self.mlz_r = p.mlz * p.r
        self.mlz_g = p.mlz * p.g
        self.m11, self.m12_0, self.m22 = p.m11, p.m12_0, p.m22
        self.k_u = p.k_u
        self.bw2 = 2 * p.B_w
        self.bb = 2 * p.B + p.b_emf
        self.lin = linear
        if linear:
            lm = linear_model(p)
            self.ab = tuple(float(v) for v in (*lm.A[2], lm.B[2, 0], *lm.A[3], lm.B[3, 0]))
        else:
            self.ab = ()

    def accel(self, theta: float, gd: float, td: float, u: float,
              gamma: float = 0.0) -> tuple[float, float]:
        """``(gamma_ddot, theta_ddot)`` [rad/s²]."""
        if self.lin:
            a = self.ab
            return (a[0] * gamma + a[1] * theta + a[2] * gd + a[3] * td + a[4] * u,
                    a[5] * gamma + a[6] * theta + a[7] * gd + a[8] * td + a[9] * u)
        s = math.sin(theta)
        m12 = self.m12_0 + self.mlz_r * math.cos(theta)
        slip = self.bb * (gd - td)
        ku = self.k_u * u
        f1 = ku + self.mlz_r * s * td * td - self.bw2 * gd - slip
        f2 = -ku + slip + self.mlz_g * s
        det = self.m11 * self.m22 - m12 * m12
        return (self.m22 * f1 - m12 * f2) / det, (self.m11 * f2 - m12 * f1) / det

    def rk4(self, x: tuple[float, float, float, float], u: float, h: float, n: int
            ) -> tuple[float, float, float, float]:
        """``n`` classical RK4 steps of size ``h`` with the input held at ``u``."""
        g, th, gd, td = x
        acc = self.accel
        h2, h6 = 0.5 * h, h / 6.0
        for _ in range(n):
            a1, b1 = acc(th, gd, td, u, g)
            g2, t2, gd2, td2 = g + h2 * gd, th + h2 * td, gd + h2 * a1, td + h2 * b1
            a2, b2 = acc(t2, gd2, td2, u, g2)
            g3, t3, gd3, td3 = g + h2 * gd2, th + h2 * td2, gd + h2 * a2, td + h2 * b2
            a3, b3 = acc(t3, gd3, td3, u, g3)
            g4, t4, gd4, td4 = g + h * gd3, th + h * td3, gd + h * a3, td + h * b3
            a4, b4 = acc(t4, gd4, td4, u, g4)
            g += h6 * (gd + 2.0 * (gd2 + gd3) + gd4)
            th += h6 * (td + 2.0 * (td2 + td3) + td4)
            gd += h6 * (a1 + 2.0 * (a2 + a3) + a4)
            td += h6 * (b1 + 2.0 * (b2 + b3) + b4)
        return g, th, gd, td

    def rk4_batch(self, x: np.ndarray, u: np.ndarray, h: float, n: int) -> np.ndarray:
        """:meth:`rk4` for ``m`` runs at once: ``x`` (m, 4), ``u`` (m,) -> (m, 4).

        The same operations as :func:`~balbot_cli.robot.plant.state_derivative` in the same
        order (numpy ufuncs on one array per state component, no stacking), so the
        result is bitwise that of :func:`rk4` on ``state_derivative``.
        """
        if not self.lin:
            return rk4(self.plant, x, u, h, n)
        g, th, gd, td = (np.array(c, dtype=float) for c in np.asarray(x, dtype=float).T)
        u = np.asarray(u, dtype=float)
        a = self.ab

        def f(g, th, gd, td):
            return (a[0] * g + a[1] * th + a[2] * gd + a[3] * td + a[4] * u,
                    a[5] * g + a[6] * th + a[7] * gd + a[8] * td + a[9] * u)
        h2, h6 = 0.5 * h, h / 6.0
        for _ in range(n):
            a1, b1 = f(g, th, gd, td)
            g2, t2, gd2, td2 = g + h2 * gd, th + h2 * td, gd + h2 * a1, td + h2 * b1
            a2, b2 = f(g2, t2, gd2, td2)
            g3, t3, gd3, td3 = g + h2 * gd2, th + h2 * td2, gd + h2 * a2, td + h2 * b2
            a3, b3 = f(g3, t3, gd3, td3)
            g4, t4, gd4, td4 = g + h * gd3, th + h * td3, gd + h * a3, td + h * b3
            a4, b4 = f(g4, t4, gd4, td4)
            g = g + h6 * (gd + 2.0 * (gd2 + gd3) + gd4)
            th = th + h6 * (td + 2.0 * (td2 + td3) + td4)
            gd = gd + h6 * (a1 + 2.0 * (a2 + a3) + a4)
            td = td + h6 * (b1 + 2.0 * (b2 + b3) + b4)
        return np.column_stack([g, th, gd, td])


def rk4(p: PlantParams, x: np.ndarray, u, h: float, n: int = 1) -> np.ndarray:
    """``n`` RK4 steps of ``h`` on :func:`~balbot_cli.robot.plant.state_derivative`, input held.

    ``x`` has shape ``(..., 4)`` (leading axes batch runs), ``u`` broadcasts to
    ``x.shape[:-1]``.
    """
    x = np.array(x, dtype=float)
    u = np.asarray(u, dtype=float)
    for _ in range(n):
        k1 = state_derivative(p, x, u)
        k2 = state_derivative(p, x + (0.5 * h) * k1, u)
        k3 = state_derivative(p, x + (0.5 * h) * k2, u)
        k4 = state_derivative(p, x + h * k3, u)
        x = x + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    return x


# --------------------------------------------------------------------------- one run
def _n_samples(t_end: float, ts: float) -> int:
    """Samples ``t_k = k Ts`` for ``0 <= t_k <= t_end`` (a hair of tolerance)."""
    return int(math.floor(t_end / ts + 1e-9)) + 1


class _Run:
    """Sensors + controller + actuator of one run; the plant state lives outside."""

    def __init__(self, cfg: ControllerConfig, sm: SensorModel, opts: SimOptions, n: int,
                 noise: np.ndarray | None = None, v_bus: float | None = None,
                 latency: tuple[float, int, float] = (0.0, 0, 0.0)):
        self.ctrl = Controller(cfg)
        self.trim = float(cfg.theta_trim)  # the controller's tilt set-point
        self.sm = sm
        self.opts = opts
        self.ts = float(cfg.Ts)
        self.x_ref = float(opts.setpoint)
        # the H-bridge on a battery at v_bus while the firmware assumes the nominal bus
        nominal_bus = float(cfg.v_max if cfg.v_bus is None else cfg.v_bus)
        self.bus_scale = 1.0 if v_bus is None else float(v_bus) / nominal_bus
        self.volt_per_duty = (1.0 / cfg.duty_per_volt) * self.bus_scale
        if opts.ideal_sensors:
            self.noise = None
        elif noise is not None:
            self.noise = np.asarray(noise, dtype=float).reshape(n, 6).tolist()
        else:
            self.noise = (np.random.Generator(np.random.PCG64(opts.seed))
                          .standard_normal((n, 6)).tolist())
        self.d_from = opts.disturbance_at - 1e-9 * self.ts
        self.latency, whole, self.delta = latency
        # bridge voltages of the samples k-d-1 .. k-1 (pending commands; 0 V before the start)
        self.queue = [0.0] * (whole + 1)
        self.queue_d = [0.0] * (whole + 1)  # the same for the differential mode
        self.u_hold = 0.0   # plant input over [t_k + delta, t_{k+1}) (bridge + d) ...
        self.u_early = 0.0  # ... and over [t_k, t_k + delta)
        self.psi_ref = float(opts.yaw_setpoint)
        self.ud_hold = 0.0    # yaw input over [t_k + delta, t_{k+1}) (bridge + yaw dist.) ...
        self.ud_early = 0.0   # ... and over [t_k, t_k + delta)
        fw = cfg.firmware
        self.firmware = None if fw == LEGACY_FIRMWARE else fw
        self.n = 0
        self.fell_at: float | None = None
        self.t = np.empty(n)
        self.x = np.empty((n, 4))
        self.x_hat = np.empty((n, 4))
        self.u_cmd = np.empty(n)
        self.u_app = np.empty(n)
        self.dist = np.empty(n)
        self.duty = np.empty((n, 2), dtype=np.int64)
        self.sat = np.zeros(n, dtype=bool)
        self.psi = np.zeros(n)
        self.psi_dot = np.zeros(n)
        self.psi_hat = np.zeros(n)
        self.ud_app = np.zeros(n)

    def sample(self, k: int, x: tuple, gdd: float, tdd: float, psi: float = 0.0,
               psi_dot: float = 0.0, imu: tuple | None = None) -> float | None:
        """Record sample ``k`` at state ``x`` and heading ``psi``; return the plant input
        over ``[t_k + delta, t_{k+1})`` (``None``: the run fell, stop); the input over
        ``[t_k, t_k + delta)`` is left in ``u_early``, the yaw inputs in ``ud_early`` and
        ``ud_hold``."""
        t = k * self.ts
        self.t[k] = t
        self.x[k] = x
        self.psi[k] = psi
        self.psi_dot[k] = psi_dot
        self.n = k + 1
        if not (math.isfinite(x[0]) and math.isfinite(x[1]) and math.isfinite(x[2])
                and math.isfinite(x[3]) and math.isfinite(gdd) and math.isfinite(tdd)
                and math.isfinite(psi) and math.isfinite(psi_dot)):
            self.x_hat[k] = math.nan
            self.u_cmd[k] = self.u_app[k] = self.dist[k] = math.nan
            self.psi_hat[k] = self.ud_app[k] = math.nan
            self.duty[k] = 0
            self.fell_at = t
            return None
        o = self.opts
        if k == 0 and o.held:
            gdd = tdd = 0.0  # let go at t = 0: read at rest
        z = None if self.noise is None else self.noise[k]
        meas = measure(self.sm, x, gdd, tdd, t, z, gyro_bias=o.gyro_bias,
                       gyro_drift=o.gyro_drift, psi=psi)
        if imu is not None:  # the IMU's part from its own (older) instant (imu_delay)
            xi, gi, ti, t_imu = imu
            mi = measure(self.sm, xi, gi, ti, t_imu, z, gyro_bias=o.gyro_bias,
                         gyro_drift=o.gyro_drift, psi=psi)
            meas = Measurements(meas.enc_left, meas.enc_right, mi.acc, mi.gyro)
        if k == 0:
            # held: the filter has averaged the robot at rest while arming (the noise-free
            # reading); free: it starts at this sample's accelerometer tilt
            start = meas if not o.held else measure(self.sm, x, 0.0, 0.0, t, None,
                                                   gyro_bias=o.gyro_bias, psi=psi)
            self.ctrl.reset(self.ctrl.estimator.accel_tilt(start))
            if o.held:
                # armed as the firmware arms a held robot: origins at these counts
                self.ctrl.arm_now(meas)
            else:
                # armed from the start (module docstring): reset() leaves the integrators
                # and the set-point origins at 0, what arming at encoder zero leaves
                self.ctrl.mode = MODE_ARMED
        x_ref = self.x_ref if o.setpoint_rate == math.inf else ramp_at(
            k, self.x_ref, o.setpoint_rate, self.ts)
        out = self.ctrl.step(meas, x_ref, psi_cmd=self.psi_ref)
        if o.quantize_pwm:
            u_new = 0.5 * (out.duty_l + out.duty_r) * self.volt_per_duty
            ud_new = 0.5 * (out.duty_r - out.duty_l) * self.volt_per_duty
        else:
            u_new = 0.5 * (out.u_l + out.u_r) * self.bus_scale
            ud_new = 0.5 * (out.u_r - out.u_l) * self.bus_scale
        # the latency: the command of sample k-d-1 until t_k + delta, that of k-d after
        q, qd = self.queue, self.queue_d
        q.append(u_new)
        qd.append(ud_new)
        u_first = q.pop(0)
        ud_first = qd.pop(0)
        u_app = q[0]
        ud_app = qd[0]
        on = t >= self.d_from
        d = o.disturbance if on else 0.0
        e = out.estimate
        self.x_hat[k] = (e.gamma, e.theta - self.trim, e.gamma_dot, e.theta_dot)
        self.psi_hat[k] = e.psi
        self.ud_app[k] = ud_app
        yd = o.yaw_disturbance if on else 0.0
        self.ud_hold = ud_app + yd
        self.ud_early = ud_first + yd
        self.u_early = u_first + d
        self.u_cmd[k] = out.u_sum
        self.u_app[k] = u_app
        self.dist[k] = d
        self.duty[k] = (out.duty_l, out.duty_r)
        self.sat[k] = out.saturated
        if abs(x[1]) > FALL_ANGLE:
            self.fell_at = t
            return None
        self.u_hold = u_app + d
        return self.u_hold

    def result(self, cfg: ControllerConfig, plant: PlantParams) -> SimResult:
        n = self.n
        r = plant.r
        x = self.x[:n].copy()
        u_app = self.u_app[:n].copy()
        summary = summarize(self.t[:n], x, u_app, self.sat[:n], setpoint=self.x_ref,
                            wheel_radius=r, fell_at=self.fell_at)
        psi = self.psi[:n].copy()
        return SimResult(
            t=self.t[:n].copy(), x=x, x_hat=self.x_hat[:n].copy(), u_cmd=self.u_cmd[:n].copy(),
            u_applied=u_app, disturbance=self.dist[:n].copy(),
            duty_l=self.duty[:n, 0].copy(), duty_r=self.duty[:n, 1].copy(),
            saturated=self.sat[:n].copy(), reference=np.full(n, self.x_ref / r),
            summary=summary, options=self.opts, Ts=self.ts, wheel_radius=r,
            v_bus=float(cfg.v_max), psi=psi, psi_dot=self.psi_dot[:n].copy(),
            psi_hat=self.psi_hat[:n].copy(), u_delta_applied=self.ud_app[:n].copy(),
            position=top_view_path(x[:, 0], psi, r), psi_ref=self.psi_ref,
            latency=self.latency, firmware=self.firmware, theta_trim=self.sm.theta_trim,
            estimator="complementary" if cfg.kalman is None else "kalman")


def top_view_path(gamma: np.ndarray, psi: np.ndarray, wheel_radius: float) -> np.ndarray:
    """``(x, y)`` [m] of the axle midpoint from sampled ``gamma`` and ``psi`` (n, 2).

    Each period is an arc of constant curvature: ``ds = r dgamma``,
    ``dx = ds sinc(dpsi/2) cos(psi_mid)``, ``dy = ds sinc(dpsi/2) sin(psi_mid)`` with
    ``psi_mid`` the mean heading of the period (exact when ``psi`` is affine in ``gamma``
    over it); starts at ``(0, 0)``.
    """
    gamma = np.asarray(gamma, dtype=float)
    psi = np.asarray(psi, dtype=float)
    out = np.zeros((gamma.size, 2))
    if gamma.size < 2:
        return out
    dpsi = np.diff(psi)
    mid = 0.5 * (psi[:-1] + psi[1:])
    ds = float(wheel_radius) * np.diff(gamma) * np.sinc(dpsi / (2.0 * math.pi))
    out[1:, 0] = np.cumsum(ds * np.cos(mid))
    out[1:, 1] = np.cumsum(ds * np.sin(mid))
    return out


def simulate(cfg: ControllerConfig, plant: PlantParams, robot: Robot,
             opts: SimOptions = SimOptions(), *, noise: np.ndarray | None = None,
             v_bus: float | None = None, sensors: SensorModel | None = None,
             yaw=None) -> SimResult:
    """Run the controller ``cfg`` on the nonlinear ``plant`` with ``robot``'s sensors.

    The robot starts at rest at ``theta0`` with ``gamma = 0``, the controller armed (also
    with the exported firmware's arming: module docstring, step 2); samples ``t_k = k Ts``
    for ``t_k <= t_end``.  The duty lands ``opts.latency`` (default ``robot.latency``) after
    each sample (step 3).  See the module docstring for the sensor, actuator and
    integration model.  Deterministic for a given ``opts.seed``.

    The single-run reference of the vectorized engine (:mod:`balbot_cli.sim.batch`):
    ``noise`` (n, 6) replaces the standard normals drawn from ``opts.seed``; ``v_bus`` is
    the true battery voltage [V] while the controller assumes the nominal one (the bridge
    gives ``duty * v_bus / max_code``); ``sensors`` replaces ``sensor_model(robot,
    plant)`` (e.g. a mounting with a pitch offset).  ``yaw``: the
    :class:`~balbot_cli.robot.yaw.YawModel` to turn with (default ``yaw_model(robot, plant=plant)``;
    a robot whose parts leave ``Izz`` out has none, and then runs only without yaw
    commands, heading ``psi = 0``).
    """
    ts = float(cfg.Ts)
    n = _n_samples(opts.t_end, ts)
    lat = resolve_latency(opts, robot.latency, ts)
    if opts.setpoint_rate != math.inf and cfg.firmware.fixed_point:
        raise OptionError("setpoint_rate", "the exported firmware ramps its set-points"
                          " itself ([setpoints]); setpoint_rate is for the plain law")
    delta = lat[2]
    run = _Run(cfg, sensor_model(robot, plant) if sensors is None else sensors, opts, n,
               noise=noise, v_bus=v_bus, latency=lat)
    dyn = PlantDynamics(plant, linear=opts.plant_model == "linear")
    h = ts / opts.substeps
    x = (0.0, float(opts.theta0), 0.0, 0.0)
    psi, psi_dot = float(opts.psi0), 0.0
    u = 0.0
    if opts.imu_delay > 0.0:
        return _simulate_imu_delayed(cfg, plant, robot, opts, run, dyn, x, n, ts, delta, yaw)
    if delta == 0.0:
        yaw_zoh = _yaw_zoh(robot, plant, opts, ts, yaw)
        for k in range(n):
            gdd, tdd = dyn.accel(x[1], x[2], x[3], u, x[0])
            u = run.sample(k, x, gdd, tdd, psi, psi_dot)
            if u is None or k == n - 1:
                break
            x = dyn.rk4(x, u, h, opts.substeps)
            if yaw_zoh is not None:
                f, e, g1, g2 = yaw_zoh
                ud = run.ud_hold
                psi, psi_dot = psi + f * psi_dot + g1 * ud, e * psi_dot + g2 * ud
        return run.result(cfg, plant)
    # a fractional latency: each period in two parts, the input switching at t_k + delta
    (h1, n1), (h2, n2) = substep_split(ts, delta, opts.substeps)
    zoh1 = _yaw_zoh(robot, plant, opts, delta, yaw)
    zoh2 = _yaw_zoh(robot, plant, opts, ts - delta, yaw)
    for k in range(n):
        gdd, tdd = dyn.accel(x[1], x[2], x[3], u, x[0])
        u = run.sample(k, x, gdd, tdd, psi, psi_dot)
        if u is None or k == n - 1:
            break
        x = dyn.rk4(dyn.rk4(x, run.u_early, h1, n1), u, h2, n2)
        if zoh1 is not None and zoh2 is not None:
            for (f, e, g1, g2), ud in ((zoh1, run.ud_early), (zoh2, run.ud_hold)):
                psi, psi_dot = psi + f * psi_dot + g1 * ud, e * psi_dot + g2 * ud
    return run.result(cfg, plant)


def _simulate_imu_delayed(cfg: ControllerConfig, plant: PlantParams, robot: Robot,
                          opts: SimOptions, run: _Run, dyn: PlantDynamics, x: tuple, n: int,
                          ts: float, delta: float, yaw) -> SimResult:
    """:func:`simulate` with the IMU read ``opts.imu_delay`` before each sampling instant:
    the plant stepped one RK4 substep at a time, its states kept over the last period and
    interpolated linearly at ``t_k - imu_delay`` (before ``t = 0``: the start, at rest)."""
    tau = float(opts.imu_delay)
    if tau > ts * (1.0 + 1e-9):
        raise OptionError("imu_delay", f"expected at most one sample period ({ts:g} s), got"
                          f" {tau:g} s")
    (h1, n1), (h2, n2) = substep_split(ts, delta, opts.substeps) if delta > 0.0 else (
        (0.0, 0), (ts / opts.substeps, opts.substeps))
    zoh1 = _yaw_zoh(robot, plant, opts, delta, yaw) if delta > 0.0 else None
    zoh2 = _yaw_zoh(robot, plant, opts, ts - delta, yaw)
    psi, psi_dot = float(opts.psi0), 0.0
    u = 0.0
    x0 = x
    hist: list[tuple[float, tuple, float, float]] = [(0.0, x, 0.0, 0.0)]

    def at(t: float) -> tuple:
        if t <= 0.0:
            return x0, 0.0, 0.0, t
        for i in range(len(hist) - 1, 0, -1):
            t0, xa, ga, ta = hist[i - 1]
            t1, xb, gb, tb = hist[i]
            if t0 <= t <= t1:
                w = (t - t0) / (t1 - t0)
                return (tuple(p + w * (q - p) for p, q in zip(xa, xb, strict=True)),
                        ga + w * (gb - ga), ta + w * (tb - ta), t)
        _, xl, gl, tl = hist[-1]
        return xl, gl, tl, t

    for k in range(n):
        t_k = k * ts
        gdd, tdd = dyn.accel(x[1], x[2], x[3], u, x[0])
        if hist[-1][0] == t_k:
            hist[-1] = (t_k, x, gdd, tdd)
        u = run.sample(k, x, gdd, tdd, psi, psi_dot, imu=at(t_k - tau))
        if u is None or k == n - 1:
            break
        t = t_k
        for (hh, nn), uu in (((h1, n1), run.u_early), ((h2, n2), u)):
            for _ in range(nn):
                x = dyn.rk4(x, uu, hh, 1)
                t += hh
                g2, t2 = dyn.accel(x[1], x[2], x[3], uu, x[0])
                hist.append((t, x, g2, t2))
        hist = [e for e in hist if e[0] >= t - ts - tau - 1e-12] or hist[-1:]
        hist[-1] = ((k + 1) * ts, *hist[-1][1:])
        for zoh, ud in ((zoh1, run.ud_early), (zoh2, run.ud_hold)):
            if zoh is not None:
                f, e, g1, g2_ = zoh
                psi, psi_dot = psi + f * psi_dot + g1 * ud, e * psi_dot + g2_ * ud
    return run.result(cfg, plant)


def _yaw_zoh(robot, plant: PlantParams, opts: SimOptions, ts: float, yaw
             ) -> tuple[float, float, float, float] | None:
    """``(Phi[0,1], Phi[1,1], Gamma[0], Gamma[1])`` of the yaw model's exact ZOH (``Phi[0,0]
    = 1``, ``Phi[1,0] = 0``), or ``None`` without a yaw model and without yaw commands."""
    from ..errors import ParameterError
    from ..robot.yaw import discretize_yaw, yaw_model

    if yaw is None:
        try:
            yaw = yaw_model(robot, plant=plant)
        except (ParameterError, AttributeError, TypeError, ValueError):
            # a planar run does not need the yaw model (e.g. a part without Izz)
            if opts.yaw_active:
                raise
            return None
    phi, gam = discretize_yaw(yaw, ts)
    return float(phi[0, 1]), float(phi[1, 1]), float(gam[0, 0]), float(gam[1, 0])


#: From this many runs on, :func:`simulate_batch` integrates the runs as one numpy batch.
VECTORIZE_MIN_RUNS = 48


def simulate_batch(cfg: ControllerConfig, plant: PlantParams, robot: Robot,
                   opts: SimOptions, seeds: Sequence[int], *,
                   vectorize: bool | None = None) -> list[SimSummary]:
    """Run ``opts`` once per seed and return the summaries (in the order of ``seeds``).

    The controller and the sensors stay per-run Python (the controller is the
    specification).  The plant integration is vectorized over the runs
    (:meth:`PlantDynamics.rk4_batch`: one numpy RK4 on all active runs per sample;
    fallen runs leave the batch) when ``vectorize`` is true, or by default when there
    are at least :data:`VECTORIZE_MIN_RUNS` runs; otherwise the runs are simulated one
    after the other with the scalar RK4.  Both paths perform the same floating-point
    operations, so the summaries are identical to :func:`simulate`'s for the same seed
    whichever path runs (a test checks this).

    Why the threshold: the scalar RK4 costs tens of microseconds per run and sample,
    the numpy batch a roughly constant ~1 ms per sample for 1 to 100 runs (numpy's
    per-call overhead), and the per-run Python controller and sensors cost the same
    either way; so the batch only pays for large batches (100 runs of 10 s: 2.4 s
    instead of 3.4 s here).  ``bench/bench_simulate.py`` measures both paths.
    """
    seeds = list(seeds)
    runs_opts = [_with_seed(opts, s) for s in seeds]
    if not seeds:
        return []
    if vectorize is None:
        vectorize = len(seeds) >= VECTORIZE_MIN_RUNS
    if not vectorize or opts.yaw_active:  # the batch path is planar
        return [simulate(cfg, plant, robot, o).summary for o in runs_opts]
    ts = float(cfg.Ts)
    n = _n_samples(opts.t_end, ts)
    lat = resolve_latency(opts, robot.latency, ts)
    parts = substep_split(ts, lat[2], opts.substeps)
    sm = sensor_model(robot, plant)
    runs = [_Run(cfg, sm, o, n, latency=lat) for o in runs_opts]
    dyn = PlantDynamics(plant, linear=opts.plant_model == "linear")
    m = len(runs)
    x = np.zeros((m, 4))
    x[:, 1] = float(opts.theta0)
    u = np.zeros(m)
    u_early = np.zeros(m)
    active = list(range(m))
    for k in range(n):
        still = []
        for i, row in zip(active, x[active].tolist(), strict=True):
            gdd, tdd = dyn.accel(row[1], row[2], row[3], float(u[i]), row[0])
            ui = runs[i].sample(k, tuple(row), gdd, tdd)
            if ui is not None:
                u[i] = ui
                u_early[i] = runs[i].u_early
                still.append(i)
        active = still
        if not active or k == n - 1:
            break
        if len(parts) == 1:
            x[active] = dyn.rk4_batch(x[active], u[active], parts[0][0], parts[0][1])
        else:
            (h1, n1), (h2, n2) = parts
            x[active] = dyn.rk4_batch(dyn.rk4_batch(x[active], u_early[active], h1, n1),
                                      u[active], h2, n2)
    return [run.result(cfg, plant).summary for run in runs]


def _with_seed(opts: SimOptions, seed: int) -> SimOptions:
    return replace(opts, seed=seed)


# --------------------------------------------------------------------------- linear
def simulate_linear(design: Design, opts: SimOptions = SimOptions(), *,
                    wheel_radius: float) -> LinearSimResult:
    """The design's discrete closed loop: ideal state feedback, no limits, no quantization.

    .. math::

        u[k] = N_u r - K (x[k] - N_x r) - K_I x_I[k], \\quad
        x_I[k+1] = x_I[k] + (\\gamma[k] - r), \\quad
        x[k+1] = \\Phi x[k] + \\Gamma (u_a[k] + d[k])

    with ``u_a[k] = u[k]`` (``u[k-1]``, ``u[-1] = 0``, with ``delay``), ``r = x*/r_w`` and
    the same initial state, set-point and disturbance as :func:`simulate`.  ``latency`` is
    not modelled here (ideal state feedback); the loop as implemented with a latency is
    :func:`balbot_cli.design.loop.implemented_loop`.
    """
    ts = float(design.Ts)
    n = _n_samples(opts.t_end, ts)
    phi = np.asarray(design.Phi, dtype=float)
    gam = np.asarray(design.Gamma, dtype=float).reshape(4)
    k_fb = np.asarray(design.K, dtype=float).reshape(4)
    nx = np.asarray(design.Nx, dtype=float).reshape(4)
    ki = None if design.Ki is None else float(design.Ki)
    ref = float(opts.setpoint) / float(wheel_radius)
    t = np.arange(n) * ts
    d = np.where(t >= opts.disturbance_at - 1e-9 * ts, float(opts.disturbance), 0.0)
    xs = np.empty((n, 4))
    xi_s = np.zeros(n)
    us = np.empty(n)
    ua_s = np.empty(n)
    x = np.array([0.0, float(opts.theta0), 0.0, 0.0])
    xi = 0.0
    pending = 0.0
    for k in range(n):
        xs[k] = x
        xi_s[k] = xi
        u = float(design.Nu) * ref - float(k_fb @ (x - nx * ref))
        if ki is not None:
            u -= ki * xi
            xi += x[0] - ref
        if opts.delay:
            ua, pending = pending, u
        else:
            ua = u
        us[k] = u
        ua_s[k] = ua
        x = phi @ x + gam * (ua + d[k])
    fell = np.flatnonzero(~np.isfinite(xs).all(axis=1) | (np.abs(xs[:, 1]) > FALL_ANGLE))
    summary = summarize(t, xs, ua_s, np.zeros(n, dtype=bool), setpoint=float(opts.setpoint),
                        wheel_radius=float(wheel_radius),
                        fell_at=float(t[fell[0]]) if fell.size else None)
    return LinearSimResult(t=t, x=xs, x_I=xi_s, u=us, u_applied=ua_s, disturbance=d,
                           reference=np.full(n, ref), summary=summary, options=opts, Ts=ts,
                           wheel_radius=float(wheel_radius))


# --------------------------------------------------------------------------- glue
def _controller(params: ParamsFile, design_opts: DesignOptions | None,
                design_file: Path | None, filter_opts: FilterOptions | None = None, *,
                firmware: bool = False) -> tuple[ControllerConfig, PlantParams]:
    from ..design.designfile import resolve_controller
    from ..firmware.config import controller_config, firmware_config

    dr, filt = resolve_controller(params, design_opts, design_file, filter_opts)
    cfg = controller_config(dr, filt)
    if firmware:
        cfg = replace(cfg, firmware=firmware_config(dr, cfg))
    return cfg, dr.model.plant


def run_simulation(params: ParamsFile, design_opts: DesignOptions | None = None,
                   sim_opts: SimOptions = SimOptions(), *,
                   design_file: Path | None = None,
                   filter_opts: FilterOptions | None = None,
                   firmware: bool = False) -> SimResult:
    """Parameter file -> design (or a saved one) -> filter -> controller -> :func:`simulate`.

    ``firmware``: the controller runs the exported firmware's configuration
    (:func:`balbot_cli.firmware.config.firmware_config`: arming, checks, limits, the set-point
    ramps of ``[setpoints]``), starting armed; otherwise the plain law
    (:data:`~balbot_cli.firmware.controller.LEGACY_FIRMWARE`: set-points followed at once).
    """
    cfg, plant = _controller(params, design_opts, design_file, filter_opts, firmware=firmware)
    return simulate(cfg, plant, params.robot, sim_opts)


# --------------------------------------------------------------------------- summary
def summarize(t: np.ndarray, x: np.ndarray, u_applied: np.ndarray, saturated: np.ndarray, *,
              setpoint: float, wheel_radius: float, fell_at: float | None) -> SimSummary:
    """The :class:`SimSummary` of a recorded series (see its attributes for definitions)."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    theta = x[:, 1]
    pos = wheel_radius * x[:, 0]
    fell = fell_at is not None
    with np.errstate(invalid="ignore"):
        max_th = float(np.max(np.abs(theta))) if np.isfinite(theta).all() else math.inf
        ua = np.abs(np.asarray(u_applied, dtype=float))
        peak = float(np.max(ua[np.isfinite(ua)])) if np.isfinite(ua).any() else math.nan
        tol = max(SETTLE_POSITION, _SETTLE_REL * abs(setpoint))
        inside = (np.abs(theta) <= SETTLE_THETA) & (np.abs(pos - setpoint) <= tol)
    settling: float | None = None
    if not fell and inside.size and inside[-1]:
        outside = np.flatnonzero(~inside)
        settling = float(t[0]) if outside.size == 0 else float(t[outside[-1] + 1])
    sat = np.asarray(saturated, dtype=bool)
    verdict = run_verdict(t, theta, sat, fell=fell, settled=settling is not None)
    step = None if setpoint == 0.0 or fell else step_metrics(t, pos, setpoint)
    return SimSummary(
        fell=fell, fell_at=fell_at, max_abs_theta=max_th, final_theta=float(theta[-1]),
        final_position=float(pos[-1]), peak_voltage=peak,
        saturated_fraction=float(np.mean(sat)) if len(sat) else 0.0,
        settling_time=settling, t_end=float(t[-1]), samples=int(t.size), verdict=verdict,
        stable=verdict not in ("fell", "limit cycle", "saturated"), step=step)


#: The verdict looks at the last third of a run, but at least this many seconds of it.
VERDICT_WINDOW = 2.0
#: ... where sustained saturation means the common mode at the limit this fraction of it,
VERDICT_SATURATED = 0.25
#: ... and a limit cycle: |theta - mean| swinging above SETTLE_THETA with at least this many
#: sign changes, its second half at least this fraction of its first half.
VERDICT_CROSSINGS = 3
VERDICT_DECAY = 0.5


def run_verdict(t: np.ndarray, theta: np.ndarray, saturated: np.ndarray, *, fell: bool,
                settled: bool) -> str:
    """One word for how a run ends (README, "Simulation verdicts").

    In order: ``"fell"``; ``"limit cycle"`` when, over the final window (the last third
    of the run, at least :data:`VERDICT_WINDOW` s of it), the tilt swings about its
    mean by more than :data:`SETTLE_THETA` in the window's second half, crosses its mean
    at least :data:`VERDICT_CROSSINGS` times, and the swing of the window's second half is
    at least :data:`VERDICT_DECAY` times that of its first half (not decaying);
    ``"saturated"`` when the voltage is at the limit in at least
    :data:`VERDICT_SATURATED` of the final window; then ``"settled"`` (the settling
    condition of :class:`SimSummary` holds to the end) or ``"not settled"``.
    """
    if fell:
        return "fell"
    t = np.asarray(t, dtype=float)
    n = t.size
    if n >= 8:
        span = max(VERDICT_WINDOW, (t[-1] - t[0]) / 3.0)
        w = t >= t[-1] - span - 1e-12
        th = np.asarray(theta, dtype=float)[w]
        if th.size >= 8:
            dev = th - th.mean()
            half = th.size // 2
            a1 = float(np.max(np.abs(dev[:half])))
            a2 = float(np.max(np.abs(dev[half:])))
            crossings = int(np.count_nonzero(np.diff(np.signbit(dev)) != 0))
            if a2 > SETTLE_THETA and crossings >= VERDICT_CROSSINGS \
                    and a2 >= VERDICT_DECAY * a1:
                return "limit cycle"
            if float(np.mean(np.asarray(saturated, dtype=bool)[w])) >= VERDICT_SATURATED:
                return "saturated"
    return "settled" if settled else "not settled"


def step_metrics(t: np.ndarray, y: np.ndarray, target: float) -> StepMetrics:
    """:class:`StepMetrics` of the response ``y`` (from 0) to the step ``target`` (non-zero)."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    rel = y / target
    i10 = np.flatnonzero(rel >= 0.1)
    i90 = np.flatnonzero(rel >= 0.9)
    rise = float(t[i90[0]] - t[i10[0]]) if i90.size and i10.size else None
    out = np.flatnonzero(np.abs(y - target) > 0.02 * abs(target))
    if out.size == 0:
        settle: float | None = float(t[0])
    elif out[-1] == y.size - 1:
        settle = None
    else:
        settle = float(t[out[-1] + 1])
    return StepMetrics(rise_time=rise, overshoot=max(0.0, float(rel.max()) - 1.0) * 100.0,
                       undershoot=max(0.0, -float(rel.min())) * 100.0, settling_time=settle,
                       steady_state_error=float(y[-1] - target))


def _json_num(v: float | None) -> float | None:
    if v is None or not math.isfinite(v):
        return None
    return float(v) + 0.0


def _series(v: np.ndarray | None, n: int) -> np.ndarray:
    return np.zeros(n) if v is None else np.asarray(v, dtype=float)


@dataclass(frozen=True)
class YawMetrics:
    """How the heading ends (SI units).

    ``final_heading`` ``psi`` at the last sample [rad]; ``heading_error`` ``psi - psi*`` there
    [rad]; ``max_abs_heading_error`` over the run [rad] (from the start: with a set-point
    step it is at least the step); ``settling_time`` the earliest sample time after which
    ``|psi - psi*| <= max(0.5 deg, 2 % |psi* - psi0|)`` holds to the end of the run [s],
    ``None`` when the condition fails at the last sample or the robot fell;
    ``final_x``, ``final_y`` the top-view position [m]; ``peak_u_delta`` the largest
    ``|u_Delta|`` applied [V].
    """

    final_heading: float
    heading_error: float
    max_abs_heading_error: float
    settling_time: float | None
    final_x: float
    final_y: float
    peak_u_delta: float


def yaw_metrics(result: SimResult) -> YawMetrics:
    """:class:`YawMetrics` of a run."""
    n = result.t.size
    psi = _series(result.psi, n)
    pos = np.zeros((n, 2)) if result.position is None else result.position
    ref = float(result.psi_ref)
    err = psi - ref
    tol = max(SETTLE_PSI, _SETTLE_REL * abs(ref - float(result.options.psi0)))
    with np.errstate(invalid="ignore"):
        inside = np.abs(err) <= tol
    settle: float | None = None
    if result.summary.fell_at is None and inside.size and inside[-1]:
        outside = np.flatnonzero(~inside)
        settle = float(result.t[0]) if outside.size == 0 else float(result.t[outside[-1] + 1])
    ud = np.abs(_series(result.u_delta_applied, n))
    ud = ud[np.isfinite(ud)]
    return YawMetrics(final_heading=float(psi[-1]), heading_error=float(err[-1]),
                      max_abs_heading_error=float(np.max(np.abs(err))) if n else 0.0,
                      settling_time=settle, final_x=float(pos[-1, 0]),
                      final_y=float(pos[-1, 1]), peak_u_delta=float(ud.max()) if ud.size
                      else 0.0)


def _fmt(v: float | None, scale: float = 1.0, fmt: str = ".4g") -> str:
    if v is None:
        return "-"
    if not math.isfinite(v):
        return str(v)
    v = v * scale
    return format(v + 0.0 if abs(v) >= 1e-12 else 0.0, fmt)


