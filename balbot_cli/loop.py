"""The loop as implemented: plant + estimator + integrator, for margins at the plant input.

The LQR margins of :mod:`balbot_cli.design` are those of ideal state feedback.  The
firmware feeds back *estimates*: the complementary tilt filter, the real derivative
and the encoder kinematics add dynamics (and the accelerometer sees the plant's
acceleration, i.e. the input itself).  This module writes that discrete loop as one
linear system, at the upright equilibrium, with the loop broken at the plant input:

.. math::

    \\xi[k+1] = \\Phi_L \\xi[k] + \\Gamma_L u[k], \\qquad u[k] = -K_L \\xi[k],

with :math:`\\xi = [x, u_{held}, \\hat\\vartheta_{a,prev}, s_1..s_n, h_\\gamma, h_\\vartheta, x_I]`
(plant state, the voltage held at the sampling instant, the estimator's previous
accelerometer tilt, the tilt filter's DF2T states, the velocity filter's histories of
:math:`\\hat\\gamma, \\hat\\vartheta` over ``N_w`` samples, the integrator).  Small-angle
sensor models, exactly as the simulator's at small angles: encoders
:math:`\\Delta\\vartheta_{rot}/N = \\gamma - \\vartheta`, gyro :math:`\\dot\\vartheta`,
accelerometer tilt :math:`\\vartheta - (r\\ddot\\gamma + z_{imu}\\ddot\\vartheta)/g` (the
physical specific-force sensor, :func:`balbot_cli.sensors.accel_tilt_linear`) with
:math:`[\\ddot\\gamma, \\ddot\\vartheta]` from :math:`A x + B u_{held}`.  No saturation,
quantization or noise; the yaw loop is decoupled in the planar model.

The matrices are obtained by evaluating the (linear) controller and update equations on
the unit vectors, so they are those equations, not a separate derivation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .design import Design, Margins, loop_margins
from .estimators import ComplementaryFilter
from .sensors import accel_tilt_linear

__all__ = ["ImplementedLoop", "implemented_loop", "implemented_margins", "EstimatorSettings",
           "Verdict", "verdict", "verdict_to_dict"]


@dataclass(frozen=True, eq=False)
class ImplementedLoop:
    """``xi[k+1] = Phi xi[k] + Gamma u[k]``, ``u = -K xi``; ``labels`` name the states."""

    Phi: np.ndarray
    Gamma: np.ndarray
    K: np.ndarray
    labels: tuple[str, ...]
    Ts: float


def implemented_loop(design: Design, tilt: ComplementaryFilter, velocity_window: int, *,
                     A: np.ndarray, B: np.ndarray, imu_height: float, gravity: float,
                     wheel_radius: float) -> ImplementedLoop:
    """The discrete loop the controller of ``design`` closes with its estimator.

    Parameters
    ----------
    design : Design
        Gains ``K``, ``Ki`` and the plant's exact ZOH ``Phi``, ``Gamma`` at ``Ts``.
    tilt : ComplementaryFilter
        The tilt filter (its increment form ``hp_incr_num / lp_den`` is what runs).
    velocity_window : int
        ``N_w`` of the real derivative.
    A, B : ndarray
        The continuous linear model (for the accelerations the accelerometer sees).
    imu_height, gravity, wheel_radius : float
        ``z_imu`` [m], ``g`` [m/s²], ``r`` [m].
    """
    ts = float(design.Ts)
    d = np.asarray(tilt.hp_incr_num, dtype=float)
    a = np.asarray(tilt.lp_den, dtype=float)
    n, nw = len(a) - 1, int(velocity_window)
    integral = design.Ki is not None
    labels = ("gamma", "theta", "gamma_dot", "theta_dot", "u_held", "theta_acc_prev",
              *(f"cf_s{i + 1}" for i in range(n)),
              *(f"gamma_hat[k-{i + 1}]" for i in range(nw)),
              *(f"theta_hat[k-{i + 1}]" for i in range(nw)),
              *(("x_I",) if integral else ()))
    size = len(labels)
    i_u, i_ta, i_s = 4, 5, 6
    i_hg, i_ht, i_xi = 6 + n, 6 + n + nw, 6 + n + 2 * nw
    acc_rows, acc_u = np.asarray(A, float)[2:], np.asarray(B, float)[2:, 0]
    k_x, ki = np.asarray(design.K, float), (float(design.Ki) if integral else 0.0)

    def estimate(xi: np.ndarray):
        x = xi[:4]
        acc = acc_rows @ x + acc_u * xi[i_u]
        theta_acc = accel_tilt_linear(x[1], acc[0], acc[1], r=wheel_radius, imu_z=imu_height,
                                      g=gravity)
        v = ts * x[3] - (theta_acc - xi[i_ta])
        s = xi[i_s:i_s + n]
        c = d[0] * v + s[0]
        theta_hat = theta_acc + c
        gamma_hat = (x[0] - x[1]) + theta_hat
        rates = (np.array([gamma_hat - xi[i_hg + nw - 1], theta_hat - xi[i_ht + nw - 1]])
                 / (nw * ts))
        return theta_acc, v, c, gamma_hat, theta_hat, rates

    def control(xi: np.ndarray) -> float:
        _, _, _, gamma_hat, theta_hat, rates = estimate(xi)
        u = -k_x @ np.array([gamma_hat, theta_hat, *rates])
        return u - ki * xi[i_xi] if integral else u

    def step(xi: np.ndarray, u: float) -> np.ndarray:
        theta_acc, v, c, gamma_hat, theta_hat, _ = estimate(xi)
        out = np.zeros(size)
        out[:4] = design.Phi @ xi[:4] + design.Gamma[:, 0] * u
        out[i_u] = u
        out[i_ta] = theta_acc
        s = xi[i_s:i_s + n]
        for i in range(n):  # DF2T: s_i <- d_i v - a_i c + s_(i+1)
            out[i_s + i] = d[i + 1] * v - a[i + 1] * c + (s[i + 1] if i + 1 < n else 0.0)
        out[i_hg] = gamma_hat
        out[i_hg + 1:i_hg + nw] = xi[i_hg:i_hg + nw - 1]
        out[i_ht] = theta_hat
        out[i_ht + 1:i_ht + nw] = xi[i_ht:i_ht + nw - 1]
        if integral:
            out[i_xi] = xi[i_xi] + gamma_hat  # x_I += y - r, r = 0
        return out

    eye = np.eye(size)
    phi = np.column_stack([step(eye[j], 0.0) for j in range(size)])
    gamma = step(np.zeros(size), 1.0)[:, None]
    k = -np.array([[control(eye[j]) for j in range(size)]])
    return ImplementedLoop(Phi=phi, Gamma=gamma, K=k, labels=labels, Ts=ts)


def implemented_margins(loop: ImplementedLoop) -> Margins:
    """Gain, phase and disk margins of the implemented loop, broken at the plant input."""
    return loop_margins(loop.Phi, loop.Gamma, loop.K, loop.Ts)


@dataclass(frozen=True)
class EstimatorSettings:
    """The estimator a verdict was reached with (what `design --json` reports)."""

    order: int
    fc: float           # crossover [Hz]
    method: str
    velocity_window: int  # N_w [samples]


@dataclass(frozen=True)
class Verdict:
    """The one stability verdict every command uses: the loop as the firmware closes it.

    Attributes
    ----------
    stable : bool
        All eigenvalues of the implemented closed loop ``Phi - Gamma K`` are inside the
        unit circle (spectral radius < 1).
    spectral_radius : float
        Largest ``|z|`` of the implemented closed loop.
    margins : Margins or None
        Margins of the implemented loop broken at the plant input; ``None`` when unstable.
    estimator : EstimatorSettings
    """

    stable: bool
    spectral_radius: float
    margins: Margins | None
    estimator: EstimatorSettings

    def advice(self) -> str:
        """One line: what to change when the loop as implemented is unstable."""
        e = self.estimator
        return (f"the loop as implemented (order-{e.order} {e.method} tilt filter at"
                f" {e.fc:.4g} Hz, velocity window {e.velocity_window} samples) is UNSTABLE"
                f" (largest |z| = {self.spectral_radius:.6g}): lower the crossover (--fc),"
                " use a first-order filter (--order 1), or change the weights (--q/--r)")


def verdict(loop: ImplementedLoop, tilt: ComplementaryFilter, velocity_window: int) -> Verdict:
    """Stability and margins of the implemented loop (see :class:`Verdict`)."""
    closed = loop.Phi - loop.Gamma @ loop.K
    radius = float(np.max(np.abs(np.linalg.eigvals(closed))))
    stable = bool(radius < 1.0)
    settings = EstimatorSettings(order=int(tilt.order), fc=float(tilt.fc), method=str(tilt.method),
                                 velocity_window=int(velocity_window))
    return Verdict(stable=stable, spectral_radius=radius,
                   margins=implemented_margins(loop) if stable else None, estimator=settings)


def verdict_to_dict(v: Verdict) -> dict:
    """JSON-ready verdict: ``stable``, ``spectral_radius``, ``estimator``."""
    e = v.estimator
    return {"stable": v.stable, "spectral_radius": v.spectral_radius,
            "estimator": {"order": e.order, "fc": e.fc, "method": e.method,
                          "velocity_window": e.velocity_window}}
