"""A steady-state Kalman filter on the robot's model: the estimator's model, noise and gain.

The alternative to the complementary tilt filter (``[estimator] kind = "kalman"``): one
filter estimates the whole state ``x = [gamma, theta, gamma_dot, theta_dot]``, the gyro
bias and the disturbances of the last period from the encoders, the gyro and the
accelerometer, with the plant's own model.

**Model** (at the sample rate, small angles about the trim, as
:mod:`balbot_cli.design.loop` writes the plant): with the latency ``tau = d Ts + delta``
(:func:`balbot_cli.design.discretize.zoh_delayed`) the command ``u[k]`` computed at ``t_k``
takes effect at ``t_k + tau``, and

.. math::

    x[k+1] &= \\Phi x[k] + \\Gamma_0 u[k-d] + \\Gamma_1 u[k-d-1] + \\Gamma_w w[k] \\\\
    b[k+1] &= b[k] + w_b[k], \\qquad p[k+1] = w[k]

with ``b`` the gyro bias [rad/s] (a random walk), ``w = [w_u, w_tau]`` the disturbances
held over ``[t_k, t_{k+1})``: a voltage on the motor input [V] and a torque on the body
[N m] (``Gamma_w``: the plain ZOH of :func:`disturbance_columns`, the disturbance is not
delayed), and ``p[k] = w[k-1]`` the last period's, which the accelerometer sampled at
``t_k`` sees (as it sees the command held then).  The firmware knows its own past
commands, so ``u[k-1] .. u[k-1-d]`` are known inputs of the filter, not states to estimate.
The filter's state is ``s = [x, b, p]`` (:data:`FILTER_STATES`: 7 numbers; without a
gyro no ``b``, without an accelerometer no ``p``: nothing would observe them).

**Measurements** at ``t_k`` (``y = C s + D u[k-1-d] + v``; the accelerometer sees the
voltage applied just before ``t_k``, ``u[k-1-d] + w_u[k-1]``, as in the loop and the
simulator):

* ``enc``: the encoder angle ``gamma - theta`` [rad] (the wheel relative to the body:
  ``counts 2 pi / (cpr N)``), white noise of the quantization, variance ``q^2/12``,
  ``q = 2 pi / (cpr N)``;
* ``gyro``: ``theta_dot + b`` [rad/s], variance ``density^2 bandwidth + lsb^2/12``
  (the simulator's per-sample rms ``density sqrt(bandwidth)``: the IMU's low-pass sits
  near the controller's Nyquist frequency, so consecutive samples are practically
  uncorrelated), ``lsb = 2 full_scale / 2^bits``;
* ``f_x``, ``f_z``: the accelerometer's specific force in body axes less its reading at rest
  at the trim [m/s^2], linearized at the trim
  (:func:`balbot_cli.robot.sensors.specific_force` evaluated on unit vectors: exact, it is
  affine in each argument), with the accelerations ``[gamma'', theta''] = A[2:] x +
  B[2:] u[k-1-d] + B_w[2:] p``; the same variance rule as the gyro.

**Noise** (per sample; :class:`KalmanSettings`): ``w_u`` of standard deviation
``input_noise / sqrt(Ts)`` [V] (a disturbance on the input channel: the
loop-transfer-recovery lever, README), ``w_tau`` of ``torque_noise / sqrt(Ts)`` [N m], the
bias walk ``gyro_bias_walk sqrt(Ts)`` [rad/s] (densities of continuous white noise whose
mean over one period is the held value); the sensors' standard deviations above, each times
its factor of the settings.

**Gain** (:func:`kalman_gain`): the steady-state a priori covariance ``P`` of the
discrete Riccati equation and the filter (measurement-update) gain
``L = P C^T (C P C^T + R)^-1``.  The firmware runs, each sample:

.. math::

    \\hat s[k|k] &= \\hat s[k|k-1] + L\\,(y[k] - C \\hat s[k|k-1] - D u[k-1-d]) \\\\
    u[k] &= -K \\hat x[k|k] - K_i x_I[k], \\qquad x_I[k+1] = x_I[k] + \\hat\\gamma[k|k] \\\\
    \\hat s[k+1|k] &= F \\hat s[k|k] + G_0 u[k-d] + G_1 u[k-d-1]

(``F = diag(Phi, 1, 0, 0)``, ``G_i = [Gamma_i; 0]``: the estimated disturbances are not
carried forward, they are white).  The predictor-form gain of python-control's ``dlqe`` is
``F L``.

``scipy`` is imported inside :func:`kalman_gain` only, and only without a ``solve_dare``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from ..errors import InputError
from ..robot.sensors import specific_force
from .filters import Measurements, StateEstimate

if TYPE_CHECKING:
    from ..robot.params import Robot

__all__ = ["KalmanSettings", "SensorNoise", "sensor_noise", "KalmanModel", "kalman_model",
           "KalmanGain", "kalman_gain", "measurement_update", "time_update",
           "disturbance_columns", "measurement_rows", "FILTER_STATES", "OUTPUTS",
           "DEFAULT_SETTINGS", "file_settings", "FilterArrays", "KalmanEstimator"]

#: The filter's state: the plant's state, the gyro bias [rad/s] and the disturbances over the
#: last period, voltage [V] and body torque [N m] (module docstring).
FILTER_STATES = ("gamma", "theta", "gamma_dot", "theta_dot", "gyro_bias", "voltage_dist",
                 "torque_dist")
#: The measurement rows.
OUTPUTS = ("enc", "gyro", "f_x", "f_z")


@dataclass(frozen=True)
class KalmanSettings:
    """The filter's noise model (module docstring): process noise, and factors on the file's
    sensor noise.  The defaults are tuned for the margins of the loop as implemented on the
    shipped robots (README, "The Kalman filter"); the gain depends on the ratios only (it
    is unchanged when every variance is scaled alike).

    Attributes
    ----------
    input_noise : float
        Density of the voltage disturbance on the motor input [V/sqrt(Hz)] (per-sample
        standard deviation ``input_noise / sqrt(Ts)``: 0.18 V at 10 ms).  Fictitious as
        much as physical (loop transfer recovery): the larger it is, the more the filter
        trusts the sensors over its model's input, and the closer the loop comes to the
        LQR's own (README).
    torque_noise : float
        Density of a torque on the body [N m/sqrt(Hz)] (pushes, cable pull, a slope, the
        unmodelled; per-sample ``torque_noise / sqrt(Ts)``: 0.02 N m at 10 ms).
    gyro_bias_walk : float
        Rate random walk of the gyro bias [rad/s/sqrt(s)] (per-sample standard deviation
        ``gyro_bias_walk sqrt(Ts)``; 0.34 deg/s in an hour).
    accel_noise_scale, gyro_noise_scale, encoder_noise_scale : float
        Factors on each sensor's standard deviation from the file (1: its datasheet white
        noise and quantization alone).
    """

    input_noise: float = 0.018
    torque_noise: float = 2e-3
    gyro_bias_walk: float = 1e-4
    accel_noise_scale: float = 1.0
    gyro_noise_scale: float = 1.0
    encoder_noise_scale: float = 1.0

    def __post_init__(self) -> None:
        for name in ("input_noise", "torque_noise", "gyro_bias_walk"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                    or v < 0:
                raise InputError(f"kalman.{name}: expected a finite number >= 0, got {v!r}")
        for name in ("accel_noise_scale", "gyro_noise_scale", "encoder_noise_scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                    or v <= 0:
                raise InputError(f"kalman.{name}: expected a finite number > 0, got {v!r}")

    @property
    def sensor_scales(self) -> tuple[float, float, float]:
        """``(encoder, gyro, accel)`` factors, the order of :class:`SensorNoise`."""
        return (float(self.encoder_noise_scale), float(self.gyro_noise_scale),
                float(self.accel_noise_scale))


DEFAULT_SETTINGS = KalmanSettings()


def file_settings(estimator) -> KalmanSettings:
    """The :class:`KalmanSettings` of a parameter file's ``[estimator]`` table (its keys
    ``input_noise``, ``torque_noise``, ``gyro_bias_walk`` and the ``*_noise_scale``
    factors; the defaults are :data:`DEFAULT_SETTINGS`)."""
    return KalmanSettings(**{f: float(getattr(estimator, f)) for f in (
        "input_noise", "torque_noise", "gyro_bias_walk", "accel_noise_scale",
        "gyro_noise_scale", "encoder_noise_scale")})


@dataclass(frozen=True)
class SensorNoise:
    """Per-sample standard deviations of the measurements (module docstring).

    ``encoder`` [rad] of ``gamma - theta``; ``gyro`` [rad/s]; ``accel`` [m/s^2] per body
    axis; ``None``: the robot has no such sensor (``[imu]`` without it).
    """

    encoder: float
    gyro: float | None
    accel: float | None

    @property
    def outputs(self) -> tuple[str, ...]:
        """The measurements there are, in the order of :data:`OUTPUTS`."""
        return (("enc",) + (("gyro",) if self.gyro is not None else ())
                + (("f_x", "f_z") if self.accel is not None else ()))

    def variances(self, scales: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> np.ndarray:
        """``diag(R)`` of :attr:`outputs`, each standard deviation times its factor of
        ``scales`` ``(encoder, gyro, accel)``."""
        e, g, a = (float(x) for x in scales)
        s = [self.encoder * e]
        if self.gyro is not None:
            s.append(self.gyro * g)
        if self.accel is not None:
            s += [self.accel * a, self.accel * a]
        out = np.array(s)
        return out * out


def sensor_noise(robot: Robot, gear_ratio: float) -> SensorNoise:
    """The sensors of ``robot`` as the filter models them (module docstring).

    ``gear_ratio``: ``N`` (the plant's); the encoder's step is ``2 pi / (cpr N)`` of the
    wheel angle relative to the body.  The IMU's step is ``2 full_scale / 2^bits``
    (the chip tables' datasheet sensitivities differ from it by a few per cent; both are far
    below the white noise).  A sensor the ``[imu]`` table does not have is ``None``.
    """
    enc_q = 2.0 * math.pi / (float(robot.encoder.counts_per_rev) * float(gear_ratio))
    acc, gyr = robot.imu.accelerometer, robot.imu.gyroscope

    def sigma(sensor) -> float | None:
        if sensor is None:
            return None
        lsb = 2.0 * float(sensor.full_scale) / 2.0 ** int(sensor.bits)
        return math.sqrt(float(sensor.noise_density) ** 2 * float(sensor.bandwidth)
                         + lsb * lsb / 12.0)

    return SensorNoise(encoder=enc_q / math.sqrt(12.0), gyro=sigma(gyr), accel=sigma(acc))


class _Delayed(Protocol):
    """What the model reads from :class:`balbot_cli.design.discretize.DelayedDiscrete`."""

    Phi: np.ndarray
    Gamma0: np.ndarray
    Gamma1: np.ndarray
    Ts: float
    whole: int


@dataclass(frozen=True, eq=False)
class KalmanModel:
    """The filter's model ``s[k+1] = F s + G0 u[k-d] + G1 u[k-d-1] + w``,
    ``y = C s + D u[k-1-d] + v`` (module docstring).

    With ``n`` states (:attr:`states`: 7, fewer without a sensor, module docstring) and ``p``
    measurements (:attr:`outputs`: 4, fewer without a sensor):

    Attributes
    ----------
    F : (n, n); G0, G1 : (n, 1); C : (p, n); D : (p, 1)
    Q : (n, n)
        Per-sample process-noise covariance ``Gw Qw Gw^T`` (``w`` drives ``x`` and is the
        next ``p``: the columns couple them).
    R : (p, p)
        Per-sample measurement-noise covariance (diagonal).
    Gw : (n, 3); Qw : (3, 3)
        Noise inputs (voltage, body torque, bias walk) and their covariance
        (``Q = Gw Qw Gw^T``; python-control's ``dlqe`` takes them so).
    Ts : float
        Sample period [s].
    whole : int
        ``d``, whole samples of the latency.
    f_trim : (2,)
        The accelerometer's body-axis reading at rest at the trim [m/s^2], subtracted from
        the raw reading to give the ``f_x``, ``f_z`` rows.
    """

    F: np.ndarray
    G0: np.ndarray
    G1: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    Gw: np.ndarray
    Qw: np.ndarray
    Ts: float
    whole: int
    f_trim: np.ndarray
    states: tuple[str, ...] = FILTER_STATES
    outputs: tuple[str, ...] = OUTPUTS

    @property
    def n(self) -> int:
        """The number of states."""
        return int(self.F.shape[0])

    @property
    def rows(self) -> tuple[int, ...]:
        """The rows of :func:`measurement_rows` the filter reads (indices in :data:`OUTPUTS`)."""
        return tuple(OUTPUTS.index(o) for o in self.outputs)


def disturbance_columns(A: np.ndarray, B: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Continuous input columns (4, 2) of the process noise: the voltage (``B``) and a
    torque on the body, ``[0; M^-1 [0, 1]^T]`` (the generalized force on ``theta``)."""
    b = np.asarray(B, float).reshape(4, 1)
    tau = np.zeros((4, 1))
    tau[2:, 0] = np.linalg.solve(np.asarray(M, float), np.array([0.0, 1.0]))
    return np.hstack([b, tau])


def measurement_rows(A: np.ndarray, B: np.ndarray, *, imu_x: float, imu_z: float,
                     theta_trim: float, gravity: float, wheel_radius: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(C_x (4, 4), D (4, m), f_trim (2,))``: the sensors at ``t_k`` on the plant's state,
    ``y = C_x x + D v`` in the order of :data:`OUTPUTS`, bias and noise aside, with ``v``
    (m,) the inputs of ``B`` (4, m) held just before ``t_k`` (the voltage ``u[k-1-d]``; the
    disturbances of :func:`disturbance_columns`).

    Encoder ``gamma - theta``, gyro ``theta_dot``; the accelerometer rows are the
    linearized specific force at the trim less its reading at rest there (``f_trim``).

    :func:`balbot_cli.robot.sensors.specific_force` is affine in ``(sin, cos)`` at zero rate
    and accelerations, and in each acceleration at fixed tilt; its first-order terms are
    therefore exact differences of evaluations: ``theta`` moves ``(sin, cos)`` by
    ``(cos th_t, -sin th_t)``, the accelerations by unit steps (the rate enters squared).
    """
    s0, c0 = math.sin(theta_trim), math.cos(theta_trim)

    def f(sin_th: float, cos_th: float, gdd: float, tdd: float) -> np.ndarray:
        return np.array(specific_force(sin_th, cos_th, 0.0, gdd, tdd, r=wheel_radius,
                                       imu_x=imu_x, imu_z=imu_z, g=gravity))

    rest = f(s0, c0, 0.0, 0.0)
    d_theta = f(s0 + c0, c0 - s0, 0.0, 0.0) - rest
    d_gdd = f(s0, c0, 1.0, 0.0) - rest
    d_tdd = f(s0, c0, 0.0, 1.0) - rest
    b = np.asarray(B, float)
    acc_rows, acc_u = np.asarray(A, float)[2:], b.reshape(4, -1)[2:]
    c = np.zeros((4, 4))
    c[0] = [1.0, -1.0, 0.0, 0.0]          # encoder: gamma - theta
    c[1, 3] = 1.0                         # gyro: theta_dot (+ bias, not a plant state)
    c[2:] = np.outer(d_gdd, acc_rows[0]) + np.outer(d_tdd, acc_rows[1])
    c[2:, 1] += d_theta
    d = np.zeros((4, acc_u.shape[1]))
    d[2:] = np.outer(d_gdd, acc_u[0]) + np.outer(d_tdd, acc_u[1])
    return c, d, rest


def kalman_model(delayed: _Delayed, *, A: np.ndarray, B: np.ndarray, B_w: np.ndarray,
                 Gamma_w: np.ndarray, noise: SensorNoise, imu_x: float, imu_z: float,
                 theta_trim: float, gravity: float, wheel_radius: float,
                 settings: KalmanSettings = DEFAULT_SETTINGS) -> KalmanModel:
    """The filter's model (module docstring).

    Parameters
    ----------
    delayed : DelayedDiscrete
        The plant's split ZOH at ``Ts`` with the latency
        (:func:`balbot_cli.design.discretize.zoh_delayed`): ``Phi``, ``Gamma0``, ``Gamma1``,
        ``whole``.
    A, B : ndarray
        The continuous linear model (the accelerations the accelerometer sees).
    B_w, Gamma_w : ndarray (4, 2)
        :func:`disturbance_columns` (voltage, body torque) and their plain ZOH at ``Ts``.
    noise : SensorNoise
        :func:`sensor_noise` of the robot (a sensor it lacks is ``None``).
    imu_x, imu_z : float
        The IMU's position in the body frame [m].
    theta_trim, gravity, wheel_radius : float
        [rad], [m/s^2], [m].
    settings : KalmanSettings
        The noise.
    """
    ts = float(delayed.Ts)
    gyro, accel = noise.gyro is not None, noise.accel is not None
    states = (*FILTER_STATES[:4], *(("gyro_bias",) if gyro else ()),
              *(("voltage_dist", "torque_dist") if accel else ()))
    outputs = noise.outputs
    rows = [OUTPUTS.index(o) for o in outputs]
    n = len(states)
    F = np.zeros((n, n))
    F[:4, :4] = np.asarray(delayed.Phi, float)
    G0 = np.zeros((n, 1))
    G1 = np.zeros((n, 1))
    G0[:4] = np.asarray(delayed.Gamma0, float).reshape(4, 1)
    G1[:4] = np.asarray(delayed.Gamma1, float).reshape(4, 1)
    c_x, d_u, f_trim = measurement_rows(A, B, imu_x=imu_x, imu_z=imu_z,
                                        theta_trim=theta_trim, gravity=gravity,
                                        wheel_radius=wheel_radius)
    _, d_w, _ = measurement_rows(A, B_w, imu_x=imu_x, imu_z=imu_z, theta_trim=theta_trim,
                                 gravity=gravity, wheel_radius=wheel_radius)
    C = np.zeros((len(rows), n))
    C[:, :4] = c_x[rows]
    gw = np.zeros((n, 3))                 # noise inputs: w_u, w_tau, bias walk
    gw[:4, :2] = np.asarray(Gamma_w, float).reshape(4, 2)
    if gyro:
        i_b = states.index("gyro_bias")
        F[i_b, i_b] = 1.0                 # random walk
        gw[i_b, 2] = 1.0
        C[outputs.index("gyro"), i_b] = 1.0   # gyro: theta_dot + bias
    if accel:
        i_p = states.index("voltage_dist")
        gw[i_p, 0] = gw[i_p + 1, 1] = 1.0     # p[k+1] = w[k]
        C[:, i_p:i_p + 2] = d_w[rows]         # the accelerometer sees them at t_{k+1}
    D = d_u[rows].reshape(len(rows), 1)
    qw = np.diag([settings.input_noise ** 2 / ts, settings.torque_noise ** 2 / ts,
                  settings.gyro_bias_walk ** 2 * ts])
    Q = gw @ qw @ gw.T
    R = np.diag(noise.variances(settings.sensor_scales))
    return KalmanModel(F=F, G0=G0, G1=G1, C=C, D=D, Q=0.5 * (Q + Q.T), R=R, Gw=gw, Qw=qw,
                       Ts=ts, whole=int(delayed.whole), f_trim=np.asarray(f_trim, float),
                       states=states, outputs=outputs)


@dataclass(frozen=True, eq=False)
class KalmanGain:
    """The steady-state filter of a :class:`KalmanModel`.

    Attributes
    ----------
    model : KalmanModel
    L : (n, p)
        Measurement-update gain ``P C^T (C P C^T + R)^-1`` (filter form).
    P : (n, n)
        Steady-state a priori covariance ``E[e e^T]``, ``e = s - s_hat[k|k-1]``.
    P_post : (n, n)
        A posteriori covariance ``(I - L C) P``.
    error_poles : (n,) complex
        Eigenvalues of the a priori error dynamics ``F (I - L C)`` (those of the a posteriori
        error, ``(I - L C) F``, are the same), slowest first.
    """

    model: KalmanModel
    L: np.ndarray
    P: np.ndarray
    P_post: np.ndarray
    error_poles: np.ndarray

    @property
    def predictor_gain(self) -> np.ndarray:
        """``F L``: the gain of ``s_hat[k+1|k] = F s_hat[k|k-1] + G u + F L (y - C s_hat - D u)``
        (python-control's ``dlqe``)."""
        return self.model.F @ self.L


def kalman_gain(model: KalmanModel, *, solve_dare: Callable[..., np.ndarray] | None = None
                ) -> KalmanGain:
    """Steady-state gain of ``model`` from the discrete algebraic Riccati equation
    ``P = F P F^T - F P C^T (C P C^T + R)^-1 C P F^T + Q`` (the LQR's equation of the dual
    problem ``(F^T, C^T, Q, R)``).

    ``solve_dare(A, B, Q, R)``: the stabilizing solution ``X`` of
    ``A^T X A - X - A^T X B (R + B^T X B)^-1 B^T X A + Q = 0``; default scipy's
    ``solve_discrete_are`` (imported here).  The design floor passes its scipy-free
    structured-doubling solver (:func:`balbot_cli.design.batch.dare`).

    Raises
    ------
    InputError
        The Riccati equation has no stabilizing solution (an undetectable or unexcited
        unstable mode), or the error dynamics are not stable.
    """
    F, C, Q, R = model.F, model.C, model.Q, model.R
    solve = solve_dare
    if solve is None:
        from scipy.linalg import solve_discrete_are

        solve = solve_discrete_are
    try:
        P = np.asarray(solve(F.T, C.T, Q, R), dtype=float)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise InputError(f"kalman: no steady-state filter for this model ({exc})") from None
    P = 0.5 * (P + P.T)
    S = C @ P @ C.T + R
    L = np.linalg.solve(S, C @ P).T
    poles = np.linalg.eigvals(F @ (np.eye(model.n) - L @ C))
    poles = poles[np.argsort(-np.abs(poles), kind="stable")]
    if not (np.all(np.isfinite(L)) and float(np.max(np.abs(poles))) < 1.0):
        raise InputError("kalman: the steady-state filter's error dynamics are not stable"
                         f" (largest |z| = {float(np.max(np.abs(poles))):.6g})")
    post = (np.eye(model.n) - L @ C) @ P
    return KalmanGain(model=model, L=L, P=P, P_post=0.5 * (post + post.T), error_poles=poles)


# --------------------------------------------------------------------------- runtime
def measurement_update(gain: KalmanGain, s_prior: np.ndarray, y: np.ndarray,
                       u_applied: float) -> np.ndarray:
    """``s_hat[k|k] = s_hat[k|k-1] + L (y - C s_hat[k|k-1] - D u[k-1-d])``.

    ``y``: the measurements of ``model.outputs``, ``[enc, gyro, f_x, f_z]`` with both
    sensors (specific force less ``model.f_trim``);
    ``u_applied``: the command the controller computed ``d + 1`` samples ago, ``u[k-1-d]``
    [V], the one held just before the sample (the firmware's own copy, not a measurement).
    Works on arrays (linear), as the loop's matrices are built from it.
    """
    m = gain.model
    innovation = np.asarray(y, float) - m.C @ s_prior - m.D[:, 0] * u_applied
    return s_prior + gain.L @ innovation


def time_update(model: KalmanModel, s_post: np.ndarray, u_land: float,
                u_before: float) -> np.ndarray:
    """``s_hat[k+1|k] = F s_hat[k|k] + G0 u[k-d] + G1 u[k-d-1]``."""
    return model.F @ s_post + model.G0[:, 0] * u_land + model.G1[:, 0] * u_before


class FilterArrays:
    """The filter's arithmetic for ``m`` estimates at once, one row each (the runtime
    :class:`KalmanEstimator` is the batch of one; the vectorized simulator runs one row a
    run): the a priori and a posteriori estimates ``prior``, ``post`` (m, n) and the
    commands sent, ``hist[j]`` = ``u[k-1-j]`` (m,) for ``j = 0 .. d + 1``."""

    def __init__(self, gain: KalmanGain, m: int):
        km = gain.model
        self.F, self.C, self.L = km.F, km.C, gain.L
        self.G0, self.G1, self.D = km.G0[:, 0], km.G1[:, 0], km.D[:, 0]
        self.d = int(km.whole)
        self.prior = np.zeros((m, km.n))
        self.post = np.zeros((m, km.n))
        self.hist = [np.zeros(m) for _ in range(self.d + 2)]

    def correct(self, y: np.ndarray) -> None:
        """``post = prior + L (y - C prior - D u[k-1-d])``, ``y`` (m, p)."""
        innovation = y - self.prior @ self.C.T - np.outer(self.hist[self.d], self.D)
        self.post = self.prior + innovation @ self.L.T

    def predict(self, u) -> None:
        """The commands sent at this sample, ``u`` (m,): ``prior = F post + G0 u[k-d] +
        G1 u[k-d-1]`` for the next."""
        h = self.hist
        h.insert(0, np.asarray(u, dtype=float).reshape(-1))
        h.pop()
        self.prior = (self.post @ self.F.T + np.outer(h[self.d], self.G0)
                      + np.outer(h[self.d + 1], self.G1))


class KalmanEstimator:
    """The filter at run time, one sample at a time: what the controller runs in place of
    the complementary :class:`~balbot_cli.estimate.filters.Estimator` when the file says
    ``[estimator] kind = "kalman"`` (the equations of the module docstring, "Gain").

    The sample ``k`` (:meth:`step`) reads the raw sensors as the complementary estimator
    does (:class:`~balbot_cli.estimate.filters.Measurements`, mapped to body axes by the
    mounting of ``config``) and forms the measurements of :attr:`KalmanModel.outputs`:

    * ``enc``: ``(counts_l + counts_r) / 2`` as a wheel angle relative to the body,
      ``2 pi / (cpr N)`` per count, plus ``theta_trim`` (the model's state is the tilt from
      the trim, ``gamma - (theta - theta_trim)`` is what its row reads);
    * ``gyro``: the body pitch rate; ``f_x``, ``f_z``: the body specific force less
      ``model.f_trim``.

    It corrects the a priori estimate with them (expecting ``D u[k-1-d]``, the command
    that was held just before the sample) and returns the a posteriori one as a
    :class:`~balbot_cli.estimate.filters.StateEstimate`: ``gamma`` (the wheel angle),
    ``theta`` (the body's TRUE tilt: the state plus ``theta_trim``, as the complementary
    estimator's), the two rates straight from the filter (no velocity window), ``psi``,
    ``theta_l``, ``theta_r`` from the counts as there, ``theta_acc`` the raw
    accelerometer tilt (:meth:`accel_tilt`; the arming logic reads it) and
    ``theta_gyro`` NaN (the complementary filter's diagnostic has no counterpart).

    The controller then tells the filter the common-mode command it sent
    (:meth:`command`: the saturated ``u_sum``, 0 V while the motors are off), which
    predicts the next sample.  A sample the controller rejects is not read (:meth:`skip`:
    the prediction stands in for the correction).

    Start-up (:meth:`reset`): at rest at tilt ``theta0``, bias and disturbances 0; the
    first sample puts ``gamma`` where the encoders say (so that the first innovation of
    the encoder is 0 and no rate is inferred from the counts' offset).  :meth:`restart`
    (arming) puts the tilt at the accelerometer's, the rates and disturbances at 0 and
    zeroes the bias estimate too: what the filter learned while the robot lay on its side or
    was handled (its linear model does not hold there) is not trusted.  Found in the
    firmware's test vectors: a Balboa that had lain fallen carried a bias estimate of
    -0.21 rad/s (the true one 0.01) into its next arming, swung +-0.3 rad and fell.
    """

    #: the complementary filter's states the controller clears when it restarts the tilt
    #: (none here: :meth:`restart` does it)
    s_tilt: list[float] = []

    def __init__(self, gain: KalmanGain, config, *, theta_trim: float = 0.0,
                 tilt: Callable[[float, float], float] | None = None):
        m = gain.model
        self.gain = gain
        self.config = config
        self._f_trim = np.asarray(m.f_trim, float)
        self._trim = float(theta_trim)
        self._n = m.n
        self._outputs = m.outputs
        self._gyro = "gyro" in m.outputs
        self._accel = "f_x" in m.outputs
        self._rpc = 2.0 * math.pi / (float(config.counts_per_rev) * float(config.gear_ratio))
        self._r_over_w = float(config.wheel_radius) / float(config.wheel_distance)
        (self._ix, self._sx), (self._igy, self._sgy), (self._iz, self._sz) = \
            config.body_axes()
        self._rest = float(config.tilt_rest)
        self._tilt = tilt if tilt is not None else (lambda fx, fz: math.atan2(-fx, fz))
        self.arrays = FilterArrays(gain, 1)
        self.started = False
        self.reset()

    @property
    def prior(self) -> np.ndarray:
        """The a priori estimate (n,) (a view of :attr:`arrays`)."""
        return self.arrays.prior[0]

    @property
    def post(self) -> np.ndarray:
        """The a posteriori estimate (n,)."""
        return self.arrays.post[0]

    @property
    def u_hist(self) -> list[float]:
        """The commands sent, ``u[k-1], u[k-2], ..., u[k-2-d]`` [V]."""
        return [float(h[0]) for h in self.arrays.hist]

    def reset(self, theta0: float = 0.0) -> None:
        """At rest at the true tilt ``theta0`` [rad]; bias, disturbances, past commands 0."""
        self.arrays = FilterArrays(self.gain, 1)
        self.arrays.prior[0, 1] = float(theta0) - self._trim
        self.arrays.post[:] = self.arrays.prior
        self.started = False

    def accel_tilt(self, meas: Measurements) -> float:
        """The raw accelerometer tilt of body-axis specific force [rad] (the firmware's
        :func:`~balbot_cli.firmware.controller.fast_tilt` when the controller says so);
        without an accelerometer ``config.tilt_rest``."""
        if not self._accel:
            return self._rest
        return self._tilt(self._sx * float(meas.acc[self._ix]),
                          self._sz * float(meas.acc[self._iz]))

    def _enc(self, meas: Measurements) -> float:
        return 0.5 * (float(meas.enc_left) + float(meas.enc_right)) * self._rpc

    def _estimate(self, meas: Measurements, theta_acc: float) -> StateEstimate:
        s = self.post
        theta = float(s[1]) + self._trim
        theta_l = float(meas.enc_left) * self._rpc + theta
        theta_r = float(meas.enc_right) * self._rpc + theta
        return StateEstimate(gamma=float(s[0]), theta=theta, gamma_dot=float(s[2]),
                             theta_dot=float(s[3]),
                             psi=self._r_over_w * (theta_r - theta_l), theta_l=theta_l,
                             theta_r=theta_r, theta_acc=theta_acc, theta_gyro=math.nan)

    def step(self, meas: Measurements) -> StateEstimate:
        """Correct the a priori estimate with sample ``meas``; the a posteriori estimate."""
        enc = self._enc(meas) + self._trim
        y = [enc]
        if self._gyro:
            y.append(self._sgy * float(meas.gyro[self._igy]))
        if self._accel:
            y.append(self._sx * float(meas.acc[self._ix]) - float(self._f_trim[0]))
            y.append(self._sz * float(meas.acc[self._iz]) - float(self._f_trim[1]))
        if not self.started:  # gamma where the encoders say (module docstring)
            self.prior[0] = enc + self.prior[1]
            self.started = True
        self.arrays.correct(np.asarray(y)[None])
        return self._estimate(meas, self.accel_tilt(meas))

    def skip(self) -> None:
        """A sample not read: the prediction is the estimate."""
        self.arrays.post = self.arrays.prior.copy()

    def restart(self, meas: Measurements, theta: float) -> StateEstimate:
        """Restart at the true tilt ``theta`` (the accelerometer's), at rest: ``gamma`` at
        the encoders plus the tilt, rates, disturbances and the bias estimate 0 (class
        docstring)."""
        s = np.zeros(self._n)
        s[1] = float(theta) - self._trim
        s[0] = self._enc(meas) + float(theta)
        self.arrays.post = s[None]
        return self._estimate(meas, float(theta))

    def command(self, u: float) -> None:
        """The common-mode voltage the controller sent at this sample [V]: the prediction
        of the next (``s[k+1|k] = F s[k|k] + G0 u[k-d] + G1 u[k-d-1]``)."""
        self.arrays.predict([float(u)])
