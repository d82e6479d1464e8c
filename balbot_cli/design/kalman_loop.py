"""The loop as implemented with the steady-state Kalman filter (:mod:`balbot_cli.estimate.kalman`).

Plant (with the latency, as :func:`balbot_cli.design.loop.delay_loop` writes it), the
filter, the controller and the integrator as one discrete linear system broken at the plant
input, an :class:`~balbot_cli.design.loop.ImplementedLoop`, so that
:func:`~balbot_cli.design.loop.implemented_margins`, the readiness floors and everything
downstream read it unchanged.  State, with ``d`` the latency's whole samples:

* ``gamma .. theta_dot``: the plant;
* ``u_held``, then (at the end) ``u[k-2] .. u[k-1-d]``: the voltages the motors received,
  the plant side of the break (the plant's split ZOH and the accelerometer read them);
* ``gamma_hat[k|k-1] .. torque_dist_hat[k|k-1]``: the filter's a priori estimate
  (:data:`balbot_cli.estimate.kalman.FILTER_STATES`, those the robot's sensors observe);
* ``u_cmd[k-1] .. u_cmd[k-1-d]``: the commands the controller remembers, the controller
  side of the break (its own output, not the motors' voltage: the filter's prediction
  and its expected accelerometer reading use them);
* ``x_I``: the integrator (``x_I += gamma_hat[k|k]``, balbot's integrator of the estimated
  wheel angle).

Per sample the sensors read the plant (``y = C_x x + D u[k-1-d]``, the voltage applied just
before ``t_k``), the filter updates (expecting ``D u_cmd[k-1-d]``), the controller computes
``u = -K x_hat[k|k] - Ki x_I``, and the filter predicts with that command.  Broken at the
plant input, ``Gamma_L`` feeds the plant and the voltages it received; ``K_L`` is the
controller's output.  The matrices are the filter's and the controller's equations evaluated
on the unit vectors, like :func:`balbot_cli.design.loop.implemented_loop`.

The filter's state names start as the complementary loop's estimates do
(``gamma_hat[``, ``theta_hat[``): :func:`balbot_cli.design.readiness.tilt_start` then starts
the tilt recovery with the filter on the first accelerometer tilt, as the firmware would.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from ..estimate.kalman import (
    FILTER_STATES,
    KalmanGain,
    KalmanSettings,
    measurement_rows,
    measurement_update,
    time_update,
)
from .loop import EstimatorSettings, ImplementedLoop, Verdict, implemented_margins

if TYPE_CHECKING:
    from .discretize import DelayedDiscrete
    from .lqr import Design
    from .stages import DesignResult

__all__ = ["FILTER_LABELS", "KALMAN_ESTIMATOR", "kalman_loop", "build_kalman",
           "build_kalman_loop", "loop_verdict", "kalman_verdict"]

#: The filter's a priori estimate in the loop's state (those of the filter's states).
FILTER_LABELS = {name: f"{name}_hat[k|k-1]" for name in FILTER_STATES}
#: What a Kalman verdict reports as its estimator (no tilt filter, no velocity filter).
KALMAN_ESTIMATOR = EstimatorSettings(order=0, fc=0.0, method="kalman", velocity_window=0)


def kalman_loop(design: Design, gain: KalmanGain, delayed: DelayedDiscrete, *, A: np.ndarray,
                B: np.ndarray, imu_x: float, imu_z: float, theta_trim: float, gravity: float,
                wheel_radius: float, remembers_input: bool = False) -> ImplementedLoop:
    """The discrete loop the controller of ``design`` closes with the filter ``gain``.

    Parameters
    ----------
    design : Design
        Gains ``K``, ``Ki`` (``None``: no integrator), ``Ts``.
    gain : KalmanGain
        The filter (:func:`balbot_cli.estimate.kalman.kalman_gain`); its model's latency must
        be the plant's (``whole``).
    delayed : DelayedDiscrete
        The plant's split ZOH with the latency (``Phi``, ``Gamma0``, ``Gamma1``, ``whole``,
        ``latency``).
    A, B : ndarray
        The continuous linear model (the accelerations the accelerometer sees).
    imu_x, imu_z, theta_trim, gravity, wheel_radius : float
        The physical sensors (:func:`balbot_cli.estimate.kalman.measurement_rows`).
    remembers_input : bool
        ``False`` (margins): the controller remembers its own output ``-K_L xi``, and a gain
        or phase at the break changes the motors' voltage only.  ``True``: it remembers the
        loop's input ``u``, so that an input added to the command, the set-point's
        feedforward ``N_u r + K N_x r`` of the reference scenarios
        (:func:`balbot_cli.design.readiness.loop_inputs` adds it through ``Gamma_L``), is a
        command the filter knows.  Both close to the same loop ``Phi_L - Gamma_L K_L``.
    """
    model = gain.model
    d = int(delayed.whole)
    if model.whole != d or not np.isclose(model.Ts, float(design.Ts), rtol=1e-12, atol=0.0):
        raise ValueError("kalman_loop: the filter's model has another latency or sample time"
                         " than the plant")
    ts = float(design.Ts)
    integral = design.Ki is not None
    n_s = model.n
    labels = ("gamma", "theta", "gamma_dot", "theta_dot", "u_held",
              *(FILTER_LABELS[name] for name in model.states),
              *(f"u_cmd[k-{j}]" for j in range(1, d + 2)),
              *(("x_I",) if integral else ()),
              *(f"u[k-{j}]" for j in range(2, d + 2)))
    size = len(labels)
    i_u, i_s = 4, 5
    i_c = i_s + n_s                     # u_cmd[k-1] .. u_cmd[k-1-d]
    i_xi = i_c + d + 1
    i_line = i_xi + (1 if integral else 0)  # u[k-2] .. u[k-1-d]

    def phys(xi: np.ndarray, j: int) -> float:
        """The voltage the motors received ``j >= 1`` samples ago, ``u[k-j]``."""
        return float(xi[i_u] if j == 1 else xi[i_line + j - 2])

    phi = np.asarray(delayed.Phi, float)
    g0 = np.asarray(delayed.Gamma0, float)[:, 0]
    g1 = np.asarray(delayed.Gamma1, float)[:, 0]
    c_x, d_u, _ = measurement_rows(A, B, imu_x=imu_x, imu_z=imu_z, theta_trim=theta_trim,
                                   gravity=gravity, wheel_radius=wheel_radius)
    rows = list(model.rows)                 # the sensors the robot has
    c_x, d_u = c_x[rows], d_u[rows, 0]
    k_x = np.asarray(design.K, float).reshape(4)
    ki = float(design.Ki) if design.Ki is not None else 0.0

    def posterior(xi: np.ndarray) -> np.ndarray:
        y = c_x @ xi[:4] + d_u * phys(xi, d + 1)          # the sensors at t_k
        return measurement_update(gain, xi[i_s:i_s + n_s], y, float(xi[i_c + d]))

    def control(xi: np.ndarray) -> float:
        s = posterior(xi)
        u = -float(k_x @ s[:4])
        return u - ki * float(xi[i_xi]) if integral else u

    def step(xi: np.ndarray, u: float) -> np.ndarray:
        """``xi[k+1]`` for the plant input ``u`` (the voltage after the break)."""
        s = posterior(xi)
        u_c = u if remembers_input else control(xi)       # the command the filter knows
        cmd = [u_c, *xi[i_c:i_c + d + 1]]                 # u_cmd[k], u_cmd[k-1], ...
        out = np.zeros(size)
        landing = u if d == 0 else phys(xi, d)
        out[:4] = phi @ xi[:4] + g0 * landing + g1 * phys(xi, d + 1)
        out[i_u] = u
        for j in range(2, d + 2):                         # u[k-j] <- u[k-j+1]
            out[i_line + j - 2] = phys(xi, j - 1)
        out[i_s:i_s + n_s] = time_update(model, s, cmd[d], cmd[d + 1])
        out[i_c:i_c + d + 1] = cmd[:d + 1]
        if integral:
            out[i_xi] = xi[i_xi] + s[0]                   # x_I += gamma_hat - r, r = 0
        return out

    eye = np.eye(size)
    phi_l = np.column_stack([step(eye[j], 0.0) for j in range(size)])
    gamma_l = step(np.zeros(size), 1.0)[:, None]
    k_l = -np.array([[control(eye[j]) for j in range(size)]])
    return ImplementedLoop(Phi=phi_l, Gamma=gamma_l, K=k_l, labels=labels, Ts=ts,
                           latency=float(delayed.latency), sensors=_sensors(model))


def _sensors(model) -> str:
    """The sensor set (:data:`balbot_cli.robot.sensors.SENSOR_SETS`) of a filter's model."""
    gyro, accel = "gyro" in model.outputs, "f_x" in model.outputs
    return "both" if gyro and accel else "gyro" if gyro else "accel"


# --------------------------------------------------------------------------- from a design
def _delayed(design_result: DesignResult, latency: float | None):
    from .discretize import checked_latency, zoh_delayed

    lm = design_result.model.linear
    params = design_result.model.params
    # stages.loop_latency's rule, written here: stages calls this module, not the reverse
    tau = checked_latency(latency, params.robot.latency, design_result.design.Ts,
                          source=params.source)
    return zoh_delayed(lm.A, lm.B, float(design_result.design.Ts), tau)


def build_kalman(design_result: DesignResult, *, latency: float | None = None,
                 settings: KalmanSettings | None = None) -> KalmanGain:
    """The steady-state filter of the robot of ``design_result`` at its ``Ts``, with the
    latency (``None``: the file's ``[timing]``, :func:`balbot_cli.design.stages.loop_latency`)
    and ``settings`` (``None``: the file's ``[estimator]`` noise keys)."""
    from ..estimate.kalman import (
        disturbance_columns,
        file_settings,
        kalman_gain,
        kalman_model,
        sensor_noise,
    )
    from .batch import zoh

    model = design_result.model
    robot, plant, lm = model.params.robot, model.plant, model.linear
    if settings is None:  # the file's [estimator] noise keys
        settings = file_settings(robot.estimator)
    ts = float(design_result.design.Ts)
    delayed = _delayed(design_result, latency)
    b_w = disturbance_columns(lm.A, lm.B, lm.M)
    _, gw = zoh(lm.A, b_w, [ts])
    pos = robot.imu.position
    km = kalman_model(delayed, A=lm.A, B=lm.B, B_w=b_w, Gamma_w=gw[0],
                      noise=sensor_noise(robot, plant.N), imu_x=float(pos[0]),
                      imu_z=float(pos[2]), theta_trim=plant.theta_trim, gravity=plant.g,
                      wheel_radius=plant.r, settings=settings)
    return kalman_gain(km, solve_dare=_dare)


def _dare(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The stabilizing DARE solution by the design floor's structured doubling (no scipy),
    on the problem scaled to ``|R| = 1`` (the doubling's convergence test is relative to
    ``max(1, |X|)``; the solution scales with ``Q`` and ``R``)."""
    from .batch import dare

    scale = float(np.linalg.norm(r))
    return dare(a, b, q[None] / scale, r[None] / scale)[0] * scale


def build_kalman_loop(design_result: DesignResult, *, latency: float | None = None,
                      settings: KalmanSettings | None = None,
                      gain: KalmanGain | None = None,
                      remembers_input: bool = False) -> ImplementedLoop:
    """The loop as implemented with the Kalman filter (:func:`kalman_loop`), from a design
    as :func:`balbot_cli.design.stages.build_loop` builds the complementary one."""
    model = design_result.model
    robot, plant, lm = model.params.robot, model.plant, model.linear
    delayed = _delayed(design_result, latency)
    if gain is None:
        gain = build_kalman(design_result, latency=latency, settings=settings)
    pos = robot.imu.position
    return kalman_loop(design_result.design, gain, delayed, A=lm.A, B=lm.B,
                       imu_x=float(pos[0]), imu_z=float(pos[2]), theta_trim=plant.theta_trim,
                       gravity=plant.g, wheel_radius=plant.r, remembers_input=remembers_input)


def loop_verdict(loop: ImplementedLoop) -> Verdict:
    """Stability and margins of a Kalman loop, as :func:`balbot_cli.design.loop.verdict`
    judges the complementary one; ``estimator`` is :data:`KALMAN_ESTIMATOR`."""
    closed = loop.Phi - loop.Gamma @ loop.K
    radius = float(np.max(np.abs(np.linalg.eigvals(closed))))
    stable = bool(radius < 1.0)
    return Verdict(stable=stable, spectral_radius=radius,
                   margins=implemented_margins(loop) if stable else None,
                   estimator=dataclasses.replace(KALMAN_ESTIMATOR, sensors=loop.sensors),
                   latency=float(loop.latency))


def kalman_verdict(design_result: DesignResult, *, latency: float | None = None,
                   settings: KalmanSettings | None = None,
                   with_readiness: bool = True) -> Verdict:
    """The verdict of the loop as implemented with the Kalman filter, with the latency, as
    :func:`balbot_cli.design.stages.build_verdict` gives the complementary one's (stable
    and margins, and ready/fragile/unstable in ``verdict.readiness``).

    The margins and the peak ``|S|`` are those of the loop broken at the plant input
    (:func:`kalman_loop`); the reference scenarios run on the same closed loop written with
    ``remembers_input`` (the set-point's feedforward is part of the command the filter
    predicts with, as in the firmware)."""
    gain = build_kalman(design_result, latency=latency, settings=settings)
    loop = build_kalman_loop(design_result, latency=latency, gain=gain)
    v = loop_verdict(loop)
    if not with_readiness:
        return v
    from .readiness import peak_sensitivity, readiness

    model = design_result.model
    scenario_loop = build_kalman_loop(design_result, latency=latency, gain=gain,
                                      remembers_input=True)
    peak = peak_sensitivity(loop.Phi, loop.Gamma, loop.K) if v.stable else None
    ready = readiness(v, scenario_loop, design_result.design, A=model.linear.A,
                      B=model.linear.B, plant=model.plant, robot=model.params.robot,
                      peak_s=peak)
    return dataclasses.replace(v, readiness=ready)
