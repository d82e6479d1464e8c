"""The loop as implemented: plant + estimator + integrator, for margins at the plant input.

The LQR margins of :mod:`balbot_cli.design.lqr` are those of ideal state feedback.  The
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
physical specific-force sensor, :func:`balbot_cli.robot.sensors.accel_tilt_linear`) with
:math:`[\\ddot\\gamma, \\ddot\\vartheta]` from :math:`A x + B u_{held}`.  No saturation,
quantization or noise; the yaw loop is decoupled in the planar model.

The matrices are obtained by evaluating the (linear) controller and update equations on
the unit vectors, so they are those equations, not a separate derivation.

**One sensor missing** (``tilt.sensors``, :mod:`balbot_cli.estimate.filters`, "One sensor
missing"): the same equations with the missing sensor's contribution set to zero.  Without
an accelerometer the accelerometer tilt is the constant tilt set-point, 0 in these
coordinates, so ``theta_acc_prev`` holds 0 and :math:`v = T_s\\dot\\vartheta`: the estimate
is :math:`[1 - H(z)]` of the gyro integral, a leaky integrator (for order 1 the transfer
from the true tilt to the estimate is the discretized :math:`T_c s / (T_c s + 1)`: a
constant tilt leaks away with the time constant :math:`T_c`, and the loop's slowest
eigenvalue sits near the filter pole :math:`p < 1`, never at 1).  Without a gyroscope the
gyro term :math:`T_s\\dot\\vartheta` of :math:`v` is 0 and the estimate is :math:`H(z)`
of the accelerometer tilt.  :math:`\\dot{\\hat\\vartheta}` is the real derivative of
:math:`\\hat\\vartheta` in every case, as the firmware computes it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..estimate.filters import ComplementaryFilter
from ..robot.sensors import accel_tilt_linear
from .lqr import Design, Margins, loop_margins

__all__ = ["ImplementedLoop", "implemented_loop", "implemented_margins", "EstimatorSettings",
           "Verdict", "verdict", "delay_loop", "I_U", "ideal_loop", "ideal_verdict"]

#: Index of ``u_held`` (the previous command, ``u[k-1]``) in the implemented loop's state.
I_U = 4


@dataclass(frozen=True, eq=False)
class ImplementedLoop:
    """``xi[k+1] = Phi xi[k] + Gamma u[k]``, ``u = -K xi``; ``labels`` name the states."""

    Phi: np.ndarray
    Gamma: np.ndarray
    K: np.ndarray
    labels: tuple[str, ...]
    Ts: float
    latency: float = 0.0
    sensors: str = "both"  # the sensors the estimator reads (module docstring)


def delay_loop(Phi: np.ndarray, Gamma: np.ndarray, K: np.ndarray, Gamma0: np.ndarray,
               Gamma1: np.ndarray, whole: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The implemented loop with the command taking effect ``d Ts + delta`` after sampling.

    ``Phi`` (..., s, s), ``Gamma`` (..., s, 1), ``K`` (..., 1, s) are an implemented loop
    without latency (its plant rows ``0:4`` are ``Phi_p x + Gamma_p u``, its state
    :data:`I_U` holds ``u[k-1]``); ``Gamma0``, ``Gamma1`` (..., 4, 1) the split ZOH of
    :func:`balbot_cli.design.discretize.zoh_delayed` and ``whole`` = ``d``.  The result has ``d``
    more states, ``u[k-2] .. u[k-1-d]``, and:

    * plant: ``x[k+1] = Phi_p x + Gamma0 u[k-d] + Gamma1 u[k-d-1]``;
    * estimator and controller: the accelerometer samples at ``t_k`` the voltage applied
      just before it, ``u[k-1-d]`` (``u[k-1]`` without whole samples, as before).

    With ``d = 0`` and ``Gamma1 = 0`` the loop is returned unchanged.  Batched over the
    leading dimensions (the Monte Carlo plants, the sweep's bases).
    """
    phi, gam, k = np.asarray(Phi, float), np.asarray(Gamma, float), np.asarray(K, float)
    g0, g1 = np.asarray(Gamma0, float), np.asarray(Gamma1, float)
    s, d = phi.shape[-1], int(whole)
    size = s + d
    lead = phi.shape[:-2]
    P = np.zeros((*lead, size, size))
    G = np.zeros((*lead, size, 1))
    KL = np.zeros((*lead, 1, size))
    P[..., :s, :s] = phi
    G[..., :s, :] = gam
    KL[..., :, :s] = k
    oldest = I_U if d == 0 else size - 1          # u[k-1-d]: applied just before t_k
    if d > 0:  # the estimator and the controller read the oldest held voltage
        P[..., :, oldest] += P[..., :, I_U]
        P[..., :, I_U] = 0.0
        KL[..., :, oldest] += KL[..., :, I_U]
        KL[..., :, I_U] = 0.0
        for j in range(1, d + 1):  # state s+j-1 holds u[k-1-j] <- u[k-j]
            P[..., s + j - 1, I_U if j == 1 else s + j - 2] = 1.0
    # plant rows: Gamma u[k] replaced by Gamma0 u[k-d] + Gamma1 u[k-d-1]
    if d == 0:
        G[..., :4, :] = g0
    else:
        G[..., :4, :] = 0.0
        P[..., :4, I_U if d == 1 else s + d - 2] += g0[..., 0]
    P[..., :4, oldest] += g1[..., 0]
    return P, G, KL


def implemented_loop(design: Design, tilt: ComplementaryFilter, velocity_window: int, *,
                     A: np.ndarray, B: np.ndarray, imu_height: float, gravity: float,
                     wheel_radius: float, latency: float = 0.0,
                     sensors: str | None = None) -> ImplementedLoop:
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
    latency : float
        Time from the sampling instant to the new duty taking effect [s] (IMU data age,
        bus transfer, the controller step); see :func:`delay_loop`.
    sensors : str, optional
        ``"both"``, ``"gyro"`` or ``"accel"`` (module docstring, "One sensor missing");
        default ``tilt.sensors`` (``"both"`` for a filter without it).
    """
    from ..robot.sensors import check_sensors

    sensors = check_sensors(getattr(tilt, "sensors", "both") if sensors is None else sensors)
    use_acc, use_gyro = sensors != "gyro", sensors != "accel"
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
        if use_acc:
            acc = acc_rows @ x + acc_u * xi[i_u]
            theta_acc = accel_tilt_linear(x[1], acc[0], acc[1], r=wheel_radius,
                                          imu_z=imu_height, g=gravity)
        else:  # no accelerometer: its tilt is the set-point, 0 here
            theta_acc = 0.0
        gyro_incr = ts * x[3] if use_gyro else 0.0  # no gyroscope: no rate input
        v = gyro_incr - (theta_acc - xi[i_ta])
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
    if latency:
        from .discretize import zoh_delayed

        dd = zoh_delayed(A, B, ts, latency)
        phi, gamma, k = delay_loop(phi, gamma, k, dd.Gamma0, dd.Gamma1, dd.whole)
        labels = (*labels, *(f"u[k-{j + 1}]" for j in range(1, dd.whole + 1)))
    return ImplementedLoop(Phi=phi, Gamma=gamma, K=k, labels=labels, Ts=ts,
                           latency=float(latency), sensors=sensors)


def ideal_loop(design: Design, *, A: np.ndarray | None = None, B: np.ndarray | None = None,
               latency: float = 0.0) -> ImplementedLoop:
    """Ideal state feedback (``u = -K x - Ki x_I`` on the true state, no estimator) with the
    duty landing ``latency`` after the sampling instant: ``balbot design --ideal``.

    State ``[x, u_held, x_I]`` (``x_I`` with integral action), the conventions of
    :func:`delay_loop`: plant rows ``Phi x + Gamma u``, ``u_held = u[k-1]`` (read by nothing
    without a latency), ``x_I[k+1] = x_I + gamma``.  Without a latency its loop transfer
    ``K (zI - Phi)^{-1} Gamma`` is the LQR loop's (the held voltage is neither fed back nor
    seen by the plant), so its margins are the LQR margins; with one, the plant sees the
    split ZOH of :func:`balbot_cli.design.discretize.zoh_delayed` (``A``, ``B`` needed) and
    the controller still reads the true state.  ``sensors`` of the result: ``"none"``.
    """
    ts = float(design.Ts)
    integral = design.Ki is not None
    labels = ("gamma", "theta", "gamma_dot", "theta_dot", "u_held", *(("x_I",) if integral
                                                                     else ()))
    size = len(labels)
    phi = np.zeros((size, size))
    gamma = np.zeros((size, 1))
    k = np.zeros((1, size))
    phi[:4, :4] = np.asarray(design.Phi, float)
    gamma[:4, 0] = np.asarray(design.Gamma, float)[:, 0]
    gamma[I_U, 0] = 1.0
    k[0, :4] = np.asarray(design.K, float).ravel()
    if integral:
        phi[5, 5] = 1.0
        phi[5, 0] = 1.0  # x_I += gamma - r, r = 0
        k[0, 5] = float(design.Ki)
    if latency:
        from .discretize import zoh_delayed

        if A is None or B is None:
            raise ValueError("ideal_loop: a latency needs the continuous model A, B")
        dd = zoh_delayed(A, B, ts, latency)
        phi, gamma, k = delay_loop(phi, gamma, k, dd.Gamma0, dd.Gamma1, dd.whole)
        labels = (*labels, *(f"u[k-{j + 1}]" for j in range(1, dd.whole + 1)))
    return ImplementedLoop(Phi=phi, Gamma=gamma, K=k, labels=labels, Ts=ts,
                           latency=float(latency), sensors="none")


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
    sensors: str = "both"  # "gyro", "accel": the filter with the missing input at zero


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
    estimator : EstimatorSettings or None
        ``None`` for the ideal state feedback of ``design --ideal`` (:func:`ideal_verdict`).
    """

    stable: bool
    spectral_radius: float
    margins: Margins | None
    estimator: EstimatorSettings | None
    latency: float = 0.0
    readiness: object = None  # balbot_cli.design.readiness.Readiness (pipeline.build_verdict)

    @property
    def level(self) -> str:
        """``ready``, ``fragile`` or ``unstable`` (:mod:`balbot_cli.design.readiness`); without a
        readiness evaluation ``stable`` counts as ``ready``."""
        if not self.stable:
            return "unstable"
        return "ready" if self.readiness is None else self.readiness.level

    def advice(self) -> str:
        """One line: what to change when the loop as implemented is unstable."""
        e = self.estimator
        lat = f", latency {self.latency * 1e3:.4g} ms" if self.latency else ""
        if e is None:  # ideal state feedback (design --ideal): only the latency is in it
            steps = (["cut the latency ([timing])"] if self.latency else []) + [
                "shorten the sample time (--ts)", "or change the weights (--q/--r)"]
            return (f"ideal state feedback (no estimator{lat}) is UNSTABLE (largest |z| ="
                    f" {self.spectral_radius:.6g}): {', '.join(steps)}")
        if e.method == "kalman":  # the steady-state Kalman filter (design/kalman_loop.py)
            steps = ["raise [estimator] input_noise (the filter trusts its sensors more: loop"
                     " transfer recovery)"]
            if self.latency:
                steps.append("cut the latency ([timing])")
            steps += ["shorten the sample time (--ts)", "or change the weights (--q/--r)"]
            return (f"the loop as implemented (steady-state Kalman filter{lat}) is UNSTABLE"
                    f" (largest |z| = {self.spectral_radius:.6g}): {', '.join(steps)}")
        if e.sensors == "accel":
            steps = ["add a gyroscope ([imu.gyroscope]: the accelerometer alone sees the"
                     " robot's acceleration, and low-passing it lags)", "change the crossover"
                     " (--fc)"]
        else:
            steps = ["lower the crossover (--fc)"]
        if e.order > 1:  # advice that fits: an order-1 filter is already the least lag
            steps.append("use a first-order filter (--order 1)")
        if self.latency:
            steps.append("cut the latency ([timing])")
        steps += ["shorten the sample time (--ts)", "or change the weights (--q/--r)"]
        what = {"both": "", "gyro": ", gyroscope only", "accel": ", accelerometer only"}
        return (f"the loop as implemented (order-{e.order} {e.method} tilt filter at"
                f" {e.fc:.4g} Hz{what.get(e.sensors, '')}, velocity window"
                f" {e.velocity_window} samples{lat}) is UNSTABLE"
                f" (largest |z| = {self.spectral_radius:.6g}): {', '.join(steps)}")


def verdict(loop: ImplementedLoop, tilt: ComplementaryFilter, velocity_window: int) -> Verdict:
    """Stability and margins of the implemented loop (see :class:`Verdict`)."""
    closed = loop.Phi - loop.Gamma @ loop.K
    radius = float(np.max(np.abs(np.linalg.eigvals(closed))))
    stable = bool(radius < 1.0)
    settings = EstimatorSettings(order=int(tilt.order), fc=float(tilt.fc), method=str(tilt.method),
                                 velocity_window=int(velocity_window),
                                 sensors=str(getattr(loop, "sensors", "both")))
    return Verdict(stable=stable, spectral_radius=radius,
                   margins=implemented_margins(loop) if stable else None, estimator=settings,
                   latency=float(getattr(loop, "latency", 0.0)))


def ideal_verdict(loop: ImplementedLoop) -> Verdict:
    """Stability and margins of :func:`ideal_loop` (``estimator`` ``None``, no readiness)."""
    closed = loop.Phi - loop.Gamma @ loop.K
    radius = float(np.max(np.abs(np.linalg.eigvals(closed))))
    stable = bool(radius < 1.0)
    return Verdict(stable=stable, spectral_radius=radius,
                   margins=implemented_margins(loop) if stable else None, estimator=None,
                   latency=float(loop.latency))


# --------------------------------------------------------------------------- implemented loop
@dataclass(frozen=True)
class _GainsOnly:
    """What :func:`balbot_cli.design.loop.implemented_loop` reads from a design."""

    Ts: float
    Phi: np.ndarray
    Gamma: np.ndarray
    K: np.ndarray
    Ki: float | None


@dataclass(frozen=True, eq=False)
class ImplementedBasis:
    """The implemented loop of one (Ts, filter, window) for any gains.

    ``Phi`` (m, m) and ``Gamma`` (m, 1) of :class:`balbot_cli.design.loop.ImplementedLoop`, and
    ``M`` (5, m) (integral; (4, m) nominal) with ``K_L = [Ki, K] @ M``; ``latency`` [s].
    """

    Phi: np.ndarray
    Gamma: np.ndarray
    M: np.ndarray
    labels: tuple[str, ...]
    Ts: float
    latency: float = 0.0
    sensors: str = "both"


def implemented_basis(Phi: np.ndarray, Gamma: np.ndarray, Ts: float, tilt, velocity_window: int,
                      *, integral: bool, A: np.ndarray, B: np.ndarray, imu_height: float,
                      gravity: float, wheel_radius: float, latency: float = 0.0,
                      delayed=None, sensors: str | None = None) -> ImplementedBasis:
    """The implemented loop's matrices for any gains (from ``loop.implemented_loop``).

    The loop's ``Phi_L``, ``Gamma_L`` are the plant and estimator equations, independent of
    the gains, and its gain row ``K_L`` is linear in ``[Ki, K]``; so ``len([Ki, K])``
    evaluations of ``implemented_loop`` with unit gains give ``K_L`` for every design.

    ``latency`` [s]: the command lands that long after the sampling instant
    (:func:`balbot_cli.design.loop.delay_loop`, applied to ``Phi_L``, ``Gamma_L`` and each row of
    ``M`` as a gain row: the latency does not depend on the gains, and ``delay_loop`` only
    moves the gain row's entries, so ``K_L`` stays linear in ``[Ki, K]``).  ``delayed``:
    :func:`balbot_cli.design.discretize.zoh_delayed` of ``A``, ``B`` at ``Ts`` and ``latency`` when
    already known (one per sample time, shared by the filters).  ``sensors``: as
    :func:`implemented_loop` (default ``tilt.sensors``).
    """
    from .loop import delay_loop, implemented_loop

    n_g = 5 if integral else 4
    rows = []
    loop = None
    for j in range(n_g):
        e = np.zeros(n_g)
        e[j] = 1.0
        ki, k = (float(e[0]), e[1:]) if integral else (None, e)
        stub = _GainsOnly(Ts=float(Ts), Phi=np.asarray(Phi), Gamma=np.asarray(Gamma), K=k, Ki=ki)
        loop = implemented_loop(stub, tilt, velocity_window, A=A, B=B, imu_height=imu_height,
                                gravity=gravity, wheel_radius=wheel_radius, sensors=sensors)
        rows.append(loop.K[0])
    phi, gamma, m, labels = loop.Phi, loop.Gamma, np.array(rows), loop.labels
    if latency:
        if delayed is None:
            from .discretize import zoh_delayed

            delayed = zoh_delayed(A, B, float(Ts), float(latency))
        s = phi.shape[0]
        p, g, k = delay_loop(np.broadcast_to(phi, (n_g, s, s)),
                             np.broadcast_to(gamma, (n_g, s, 1)), m[:, None, :],
                             delayed.Gamma0, delayed.Gamma1, delayed.whole)
        phi, gamma, m = p[0], g[0], k[:, 0, :]
        labels = (*labels, *(f"u[k-{j + 1}]" for j in range(1, delayed.whole + 1)))
    return ImplementedBasis(Phi=phi, Gamma=gamma, M=m, labels=labels, Ts=float(Ts),
                            latency=float(latency), sensors=loop.sensors)


def implemented_gains(basis: ImplementedBasis, gains: np.ndarray) -> np.ndarray:
    """``K_L`` (N, 1, m) of the implemented loop for gains ``[Ki, K]`` (N, 5) (or ``K`` (N, 4))."""
    return (np.asarray(gains, float) @ basis.M)[:, None, :]
