"""The views a control engineer asks for first, as numbers (no printing, no figures).

* :func:`eom_terms`: the nonlinear equations of motion with the file's numbers,
  :math:`M(q)\\ddot q + C(q, \\dot q)\\dot q + F_v \\dot q + g(q) = \\tau`, and the motor;
* :func:`input_model` / :func:`plant_transfer_functions`: the linear model with the
  voltage ``u_a`` [V] or the motor torque ``u = 2 tau`` [N m] as input, the transfer
  functions u -> gamma and u -> theta with their poles and (transmission) zeros, and the
  right-half-plane limits they imply;
* :func:`loop_response`: L, S = 1/(1 + L), T = L/(1 + L) of a discrete loop broken at
  the plant input, with the peaks of |S| and |T|;
* :func:`root_locus`: the closed-loop poles of the LQR design as R varies (the symmetric
  root locus of the discrete LQR);
* :func:`filter_response`, :func:`accel_only_errors`, :func:`gyro_only_errors`,
  :func:`crossover_tradeoff`: the complementary filter's frequency response, the two naive
  tilt estimators of the handout and the noise-versus-bias trade-off that sets fc.

Everything is SI: rad, rad/s, Hz for frequencies shown to people, rad/s for s-plane
zeros and poles.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..robot.plant import LinearModel, PlantParams, mass_matrix, state_derivative
from ..robot.sensors import specific_force

__all__ = ["EomTerms", "eom_terms", "InputModel", "input_model", "TransferFunction",
           "PlantTransferFunctions", "plant_transfer_functions", "transmission_zeros",
           "LoopResponse", "loop_response", "design_loop", "RootLocus", "root_locus",
           "FilterResponse", "filter_response", "AccelOnlyError", "accel_only_errors",
           "GyroOnlyError", "gyro_only_errors", "TradeOff", "crossover_tradeoff",
           "filter_noise_rms", "h2_norm_sq", "sensor_sigmas", "EstimatorViews", "estimator_views",
           "default_frequencies", "GYRO_BIAS", "GYRO_DRIFT"]

INPUTS = ("voltage", "torque")


# --------------------------------------------------------------------------- EoM
@dataclass(frozen=True)
class EomTerms:
    """The handout's nonlinear equations with numbers (SI).

    ``M11``, ``M22`` constant; ``M12 = m12_const + m12_cos cos(theta)``;
    ``C12 = -coriolis sin(theta) theta_dot`` (the only non-zero entry of C);
    ``g(q) = [0, -gravity sin(theta)]``; ``Fv`` (2x2, without back-EMF);
    motor torque per motor ``tau = k_u1 u_a - b_emf1 (gamma_dot - theta_dot)`` with
    ``k_u1 = N k_t / R_a`` [N m/V] and ``b_emf1 = N^2 k_t k_e / R_a`` [N m s/rad];
    generalized torques ``[2 tau, -2 tau]``.
    """

    M11: float
    m12_const: float
    m12_cos: float
    M22: float
    coriolis: float
    gravity: float
    Fv: tuple[tuple[float, float], tuple[float, float]]
    k_u1: float
    b_emf1: float
    J_ref: float = 0.0  # the reflected inertia (motor.reflected_inertia), per motor


def eom_terms(p: PlantParams) -> EomTerms:
    """The coefficients of :func:`balbot_cli.robot.plant.mass_matrix` and friends, by name."""
    m0 = mass_matrix(p, math.pi / 2)  # cos = 0: the constant part of M12
    m1 = mass_matrix(p, 0.0)
    fv = ((2 * (p.B + p.B_w), -2 * p.B), (-2 * p.B, 2 * p.B))
    return EomTerms(M11=float(m1[0, 0]), m12_const=float(m0[0, 1]),
                    m12_cos=float(m1[0, 1] - m0[0, 1]), M22=float(m1[1, 1]),
                    coriolis=p.mlz * p.r, gravity=p.mlz * p.g, Fv=fv,
                    k_u1=p.N * p.motor.k_t / p.motor.R_a,
                    b_emf1=p.N ** 2 * p.motor.k_t * p.motor.k_e / p.motor.R_a,
                    J_ref=p.J_ref)


# --------------------------------------------------------------------------- input models
@dataclass(frozen=True, eq=False)
class InputModel:
    """``x' = A x + B u`` with the input of ``kind``: ``u_a`` [V] or ``u = 2 tau`` [N*m]."""

    kind: str
    input_name: str
    input_unit: str
    A: np.ndarray
    B: np.ndarray


def input_model(lm: LinearModel, kind: str = "voltage") -> InputModel:
    """The linear model with the voltage or the motor torque as input.

    ``voltage``: :math:`A, B` of :func:`balbot_cli.robot.plant.linear_model` (back-EMF in
    :math:`F_v'`).  ``torque``: the handout's model before the motor is folded in,
    :math:`A_\\tau = [[0, I], [-M^{-1}G, -M^{-1}F_v]]`,
    :math:`B_\\tau = [0; M^{-1}[1, -1]^T]`, input :math:`u = 2\\tau` [N m] (both motors).
    """
    if kind not in INPUTS:
        from ..errors import OptionError

        raise OptionError("--input", f"expected one of {', '.join(INPUTS)}, got {kind!r}")
    if kind == "voltage":
        return InputModel("voltage", "u_a", "V", np.array(lm.A), np.array(lm.B))
    m_inv = np.linalg.inv(lm.M)
    a = np.zeros((4, 4))
    a[:2, 2:] = np.eye(2)
    a[2:, :2] = -m_inv @ lm.G
    a[2:, 2:] = -m_inv @ lm.Fv
    b = np.zeros((4, 1))
    b[2:, 0] = m_inv @ np.array([1.0, -1.0])
    return InputModel("torque", "u", "N*m", a, b)


def transmission_zeros(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    r"""Finite zeros of the SISO system (A, B, C, 0): roots of its numerator
    :math:`\det(sI - A + BC) - \det(sI - A)` (the identity
    :math:`1 + C(sI - A)^{-1}B = \det(sI - A + BC)/\det(sI - A)`); numpy only, so that
    ``balbot model`` stays light.  Coefficients below 1e-12 of the largest are the
    rounding residue of the cancelling leading terms and are dropped."""
    return _clean_roots(np.roots(_numerator(A, B, C)),
                        scale=max(1.0, float(np.max(np.abs(np.linalg.eigvals(A))))))


def _numerator(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    num = np.real(np.poly(A - B @ C)) - np.real(np.poly(A))
    big = float(np.max(np.abs(num))) if num.size else 0.0
    if big == 0.0:
        return np.array([0.0])
    num = np.where(np.abs(num) < 1e-12 * big, 0.0, num)
    return np.trim_zeros(num, "f")


def _clean_roots(z: np.ndarray, *, scale: float) -> np.ndarray:
    z = np.asarray(z, dtype=complex)
    tol = 1e-9 * scale
    re = np.where(np.abs(z.real) < tol, 0.0, z.real)
    im = np.where(np.abs(z.imag) < tol, 0.0, z.imag)
    z = re + 1j * im
    return z[np.lexsort((z.imag, z.real))]


@dataclass(frozen=True, eq=False)
class TransferFunction:
    """``G(s) = num(s)/den(s)`` (descending powers of s, ``den`` monic) from ``input_name``.

    ``zeros``, ``poles`` [rad/s]; ``rhp_zeros``, ``rhp_poles``: those with Re > 0.
    """

    output: str
    output_unit: str
    input_name: str
    input_unit: str
    num: np.ndarray
    den: np.ndarray
    zeros: np.ndarray
    poles: np.ndarray

    @property
    def rhp_zeros(self) -> np.ndarray:
        return self.zeros[self.zeros.real > 0]

    @property
    def rhp_poles(self) -> np.ndarray:
        return self.poles[self.poles.real > 0]

    def at(self, s: complex | np.ndarray) -> np.ndarray:
        return np.polyval(self.num, s) / np.polyval(self.den, s)


@dataclass(frozen=True, eq=False)
class PlantTransferFunctions:
    """u -> gamma and u -> theta of one input model, and the limits they imply.

    ``bounds``: one sentence per right-half-plane zero/pole pair (Skogestad &
    Postlethwaite, *Multivariable feedback control*, 2nd ed., sections 5.6-5.9):
    a real RHP zero z bounds the bandwidth of a loop through that output,
    :math:`\\omega_B < z/2`; an unstable pole p needs :math:`\\omega_B > 2p`; together,
    any controller acting on that output alone has
    :math:`\\|S\\|_\\infty, \\|T\\|_\\infty \\ge |z + p|/|z - p|`.
    """

    model: InputModel
    tfs: tuple[TransferFunction, ...]

    def tf(self, output: str) -> TransferFunction:
        return next(t for t in self.tfs if t.output == output)

    def limits(self) -> list[dict]:
        """Per output with RHP zeros: z, p, z/2, 2p and the peak bound (JSON-ready)."""
        out = []
        for t in self.tfs:
            for z in t.rhp_zeros:
                if abs(z.imag) > 0:
                    continue
                zr = float(z.real)
                entry = {"output": t.output, "rhp_zero": zr, "bandwidth_max": zr / 2.0,
                         "rhp_pole": None, "bandwidth_min": None, "peak_bound": None}
                rp = [float(p.real) for p in t.rhp_poles if abs(p.imag) == 0]
                if rp:
                    p = max(rp)
                    entry.update(rhp_pole=p, bandwidth_min=2.0 * p,
                                 peak_bound=abs(zr + p) / abs(zr - p) if zr != p else math.inf)
                out.append(entry)
        return out


def plant_transfer_functions(lm: LinearModel, kind: str = "voltage") -> PlantTransferFunctions:
    """Transfer functions u -> gamma and u -> theta of :func:`input_model` ``kind``.

    Zeros from :func:`transmission_zeros`, poles the eigenvalues of A; ``num`` is the
    numerator's leading coefficient (the first non-zero Markov parameter
    :math:`C A^{r-1} B`, r the relative degree) times the product of ``(s - z_i)``.
    """
    model = input_model(lm, kind)
    a, b = model.A, model.B
    poles = _clean_roots(np.linalg.eigvals(a), scale=max(1.0, float(np.max(np.abs(
        np.linalg.eigvals(a))))))
    tfs = []
    for i, (name, unit) in enumerate((("gamma", "rad"), ("theta", "rad"))):
        c = np.zeros((1, 4))
        c[0, i] = 1.0
        zeros = transmission_zeros(a, b, c)
        num = _numerator(a, b, c)
        # zeros snapped to 0 or to the real axis: rebuild num from them and its gain
        num = float(num[0]) * np.real(np.poly(zeros)) if zeros.size else num
        den = np.real(np.poly(poles))
        tfs.append(TransferFunction(output=name, output_unit=unit, input_name=model.input_name,
                                    input_unit=model.input_unit, num=num, den=den,
                                    zeros=zeros, poles=poles))
    return PlantTransferFunctions(model=model, tfs=tuple(tfs))


# --------------------------------------------------------------------------- loops
def _loop_at(phi: np.ndarray, gamma: np.ndarray, k: np.ndarray, z: np.ndarray) -> np.ndarray:
    """L(z) = K (zI - Phi)^-1 Gamma, batched over z."""
    n = phi.shape[0]
    mats = z[:, None, None] * np.eye(n)[None] - phi[None]
    rhs = np.broadcast_to(gamma.astype(complex), (z.size, n, 1))
    with np.errstate(all="ignore"):
        return (k.astype(complex) @ np.linalg.solve(mats, rhs))[:, 0, 0]


@dataclass(frozen=True, eq=False)
class LoopResponse:
    """A discrete loop broken at the plant input, on a frequency grid.

    ``f`` [Hz] up to the Nyquist frequency; ``L``, ``S = 1/(1 + L)``, ``T = L/(1 + L)``
    (complex, at :math:`z = e^{j 2\\pi f T_s}`); ``peak_S`` (:math:`\\|S\\|_\\infty`) at
    ``f_peak_S`` [Hz], ``peak_T`` at ``f_peak_T``; ``margins`` of the same loop.
    """

    label: str
    Ts: float
    f: np.ndarray
    L: np.ndarray
    S: np.ndarray
    T: np.ndarray
    peak_S: float
    f_peak_S: float
    peak_T: float
    f_peak_T: float
    margins: object


def _peak(fun, w: np.ndarray) -> tuple[float, float]:
    """max of fun on [0, pi] rad/sample: dense grid, then a bounded refinement."""
    from ..design.lqr import golden_max  # not scipy.optimize: its import costs 0.2 s per command

    vals = fun(w)
    i = int(np.nanargmax(vals))
    best, at = float(vals[i]), float(w[i])
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
    if hi > lo:
        x, v = golden_max(lambda x: float(fun(np.array([x]))[0]), float(lo), float(hi),
                          xtol=1e-12)
        if v > best:
            best, at = float(v), float(x)
    return best, at


def loop_response(Phi, Gamma, K, Ts: float, *, label: str = "", points: int = 800,
                  margins=None) -> LoopResponse:
    """L, S, T of ``u = -K xi`` on ``xi[k+1] = Phi xi + Gamma u``, broken at ``u``."""
    from ..design.lqr import loop_margins

    phi = np.asarray(Phi, dtype=float)
    gamma = np.asarray(Gamma, dtype=float).reshape(-1, 1)
    k = np.asarray(K, dtype=float).reshape(1, -1)
    ts = float(Ts)
    nyq = 0.5 / ts
    f = np.geomspace(nyq * 1e-5, nyq, points)
    L = _loop_at(phi, gamma, k, np.exp(2j * np.pi * f * ts))
    # S from the closed loop, S = 1 - K (zI - Phi + Gamma K)^-1 Gamma (matrix inversion
    # lemma): finite where L has poles on the unit circle (the integrators at z = 1)
    closed = phi - gamma @ k

    def sens(w):
        return 1.0 - _loop_at(closed, gamma, k, np.exp(1j * np.asarray(w, dtype=float)))

    dense = np.unique(np.concatenate([np.geomspace(1e-6, np.pi, 1501),
                                      np.linspace(0.0, np.pi, 1501)]))
    ps, ws = _peak(lambda w: np.abs(sens(w)), dense)
    pt, wt = _peak(lambda w: np.abs(1.0 - sens(w)), dense)
    s_grid = sens(2.0 * np.pi * f * ts)
    to_hz = 1.0 / (2.0 * math.pi * ts)
    return LoopResponse(label=label, Ts=ts, f=f, L=L, S=s_grid, T=1.0 - s_grid,
                        peak_S=ps, f_peak_S=ws * to_hz, peak_T=pt, f_peak_T=wt * to_hz,
                        margins=loop_margins(phi, gamma, k, ts) if margins is None
                        else margins)


def design_loop(design) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Phi, Gamma, K) of the ideal state-feedback loop of a Design (augmented if integral)."""
    if design.integral:
        return (np.asarray(design.Phi_e), np.asarray(design.Gamma_e),
                np.concatenate([[design.Ki], design.K])[None, :])
    return np.asarray(design.Phi), np.asarray(design.Gamma), np.asarray(design.K)[None, :]


@dataclass(frozen=True, eq=False)
class RootLocus:
    """Closed-loop poles ``poles[i]`` (z-plane) of the LQR design with ``R = r[i]``.

    ``r_chosen`` and ``poles_chosen``: the design's own R; ``open_loop``: eigenvalues
    of the (augmented) Phi.  Q and q_I stay those of the design.
    """

    r: np.ndarray
    poles: np.ndarray
    r_chosen: float
    poles_chosen: np.ndarray
    open_loop: np.ndarray
    Ts: float


def root_locus(design, *, decades: float = 1.0, points: int = 41) -> RootLocus:
    """Poles of the DLQR closed loop for ``R = R0 10^t``, ``t`` in ``[-decades, decades]``.

    For each R the closed-loop poles are the n eigenvalues inside the unit circle of the
    symplectic matrix of the LQR's Hamiltonian recursion (the symmetric root locus),

    .. math::

        Z = \\begin{bmatrix} \\Phi + G\\Phi^{-T}Q & -G\\Phi^{-T} \\\\
            -\\Phi^{-T}Q & \\Phi^{-T} \\end{bmatrix}, \\qquad G = \\Gamma R^{-1}\\Gamma^T,

    whose eigenvalues come in pairs :math:`(z, 1/z)`: one eigenvalue problem per R, no
    Riccati equation (the tests solve those, as the oracle).  Phi is the exact ZOH
    :math:`e^{A T_s}`, always invertible.  For continuous-time weights R is the continuous
    one: the locus is that of the sampled-data cost (``design.sampled``), its ``R_d`` moving
    by ``Ts (R - R0)`` and its cross term folded into Phi and Q.
    """
    phi, gamma, _ = design_loop(design)
    w = design.weights
    q = np.asarray(w.Q, dtype=float)
    if design.integral:  # the augmented state [x_I, x]
        q = np.block([[np.array([[float(w.qi)]]), np.zeros((1, 4))], [np.zeros((4, 1)), q]])
    n = phi.shape[0]
    r0 = float(w.r)
    rs = r0 * np.logspace(-decades, decades, points)
    sampled = getattr(design, "sampled", None)
    zs = np.empty((points, 2 * n, 2 * n))
    for i, r in enumerate(rs):
        if sampled is None:  # discrete weights: R itself
            p_, q_, rd = phi, q, r
        else:  # continuous weights: the sampled-data cost, R_d = R_d0 + Ts (r - r0), with
            # its cross term N folded in (Phi - Gamma R_d^-1 N', Q - N R_d^-1 N')
            rd = float(sampled.R[0, 0]) + float(design.Ts) * (r - r0)
            nn = np.asarray(sampled.N, dtype=float)
            p_ = phi - gamma @ nn.T / rd
            q_ = np.asarray(sampled.Q, dtype=float) - nn @ nn.T / rd
        phi_it = np.linalg.inv(p_).T
        g = gamma @ gamma.T / rd
        zs[i] = np.block([[p_ + g @ phi_it @ q_, -g @ phi_it], [-phi_it @ q_, phi_it]])
    eig = np.linalg.eigvals(zs)
    order = np.argsort(np.abs(eig), axis=1)[:, :n]  # the n stable ones of each pair
    poles = np.sort_complex(np.take_along_axis(eig, order, axis=1))
    return RootLocus(r=rs, poles=poles, r_chosen=r0,
                     poles_chosen=np.sort_complex(np.asarray(design.poles)),
                     open_loop=np.linalg.eigvals(phi), Ts=float(design.Ts))


# --------------------------------------------------------------------------- estimators
@dataclass(frozen=True, eq=False)
class FilterResponse:
    """H and 1 - H of a discrete complementary pair at ``f`` [Hz] (complex)."""

    f: np.ndarray
    H: np.ndarray
    HP: np.ndarray


def filter_response(filt, f: Sequence[float] | np.ndarray) -> FilterResponse:
    """:math:`H(e^{j2\\pi f T_s})` = lp/den, :math:`1 - H` = hp/den (descending z)."""
    f = np.asarray(f, dtype=float)
    z = np.exp(2j * np.pi * f * filt.Ts)
    den = np.polyval(np.asarray(filt.lp_den), z)
    return FilterResponse(f=f, H=np.polyval(np.asarray(filt.lp_num), z) / den,
                          HP=np.polyval(np.asarray(filt.hp_num), z) / den)


@dataclass(frozen=True, eq=False)
class AccelOnlyError:
    """Naive estimator 1 on one run: ``theta_acc = atan2(-f_x, f_z)`` against theta.

    ``t`` [s], ``theta``, ``theta_acc`` [rad]; ``max_abs``, ``rms`` of the error [rad].
    """

    title: str
    t: np.ndarray
    theta: np.ndarray
    theta_acc: np.ndarray
    max_abs: float
    rms: float


def accel_only_errors(p: PlantParams, imu_position: Sequence[float],
                      runs: Sequence[tuple[str, np.ndarray, np.ndarray, np.ndarray]]
                      ) -> tuple[AccelOnlyError, ...]:
    """Accelerometer-only tilt of each run ``(title, t, x, u_plant)``, noise-free.

    The accelerations are the nonlinear model's at each sample with the voltage the
    plant gets (``u_applied + disturbance``); the specific force is
    :func:`balbot_cli.robot.sensors.specific_force` at the IMU position.
    """
    out = []
    for title, t, x, u in runs:
        x = np.asarray(x, dtype=float)
        xd = state_derivative(p, x, np.asarray(u, dtype=float))
        th = x[:, 1]
        fx, fz = specific_force(np.sin(th), np.cos(th), x[:, 3], xd[:, 2], xd[:, 3], r=p.r,
                                imu_x=float(imu_position[0]), imu_z=float(imu_position[2]),
                                g=p.g)
        ta = np.arctan2(-fx, fz)
        err = ta - th
        out.append(AccelOnlyError(title=title, t=np.asarray(t), theta=th, theta_acc=ta,
                                  max_abs=float(np.max(np.abs(err))),
                                  rms=float(np.sqrt(np.mean(err ** 2)))))
    return tuple(out)


@dataclass(frozen=True)
class GyroOnlyError:
    """Naive estimator 2 (gyro integral): error ``bias t`` and noise std ``sigma sqrt(Ts t)``."""

    bias: float
    sigma: float
    Ts: float
    times: tuple[float, ...]

    def bias_error(self, t):
        return self.bias * np.asarray(t, dtype=float)

    def noise_std(self, t):
        return self.sigma * np.sqrt(self.Ts * np.asarray(t, dtype=float))


def gyro_only_errors(*, bias: float, sigma: float, Ts: float,
                     times: Sequence[float] = (1.0, 10.0, 60.0)) -> GyroOnlyError:
    """Gyro-only tilt ``theta_g[k] = theta_g[k-1] + Ts y_g[k]``: a bias ``b`` gives the
    error ``b t``; white per-sample noise ``sigma`` a random walk of std ``sigma Ts sqrt(k)``."""
    return GyroOnlyError(bias=float(bias), sigma=float(sigma), Ts=float(Ts),
                         times=tuple(float(t) for t in times))


def h2_norm_sq(num: Sequence[float], den: Sequence[float]) -> float:
    """:math:`\\sum_{k \\ge 0} h[k]^2` of the discrete ``num/den`` (coefficient lists in powers
    of :math:`z^{-1}`, ``den[0] != 0``; the shorter one is padded with zeros); ``inf`` unless
    every pole is strictly inside the unit circle.

    Method: Astrom's recursion for the integral
    :math:`I_n = \\frac{1}{2\\pi i}\\oint \\frac{B(z)B(z^{-1})}{A(z)A(z^{-1})}\\frac{dz}{z}`
    (K. J. Astrom, *Introduction to Stochastic Control Theory*, 1970, ch. 5; the
    Schur-Cohn-Jury reduction): with :math:`A^{(n)} = A`, :math:`B^{(n)} = B`,
    :math:`\\alpha_k = a^{(k)}_k/a^{(k)}_0`, :math:`\\beta_k = b^{(k)}_k/a^{(k)}_0` and, for
    :math:`i < k`, :math:`a^{(k-1)}_i = a^{(k)}_i - \\alpha_k a^{(k)}_{k-i}`,
    :math:`b^{(k-1)}_i = b^{(k)}_i - \\beta_k a^{(k)}_{k-i}`, the sum is
    :math:`\\frac{1}{a_0}\\sum_{k=0}^{n} a^{(k)}_0 \\beta_k^2`, and ``A`` is stable exactly
    when every :math:`a^{(k)}_0`, :math:`k < n`, has the sign of :math:`a_0` (Jury's test).

    The recursion runs in exact integer arithmetic (a double is an integer times a power
    of two, and the division-free form of the step, :math:`a_0 a_i - a_k a_{k-i}`, keeps
    every stage an integer multiple of the exact one): the stability decision is exact and
    the result is the exact sum for the coefficients as given, rounded once to the nearest
    double.  In floating point the same recursion loses digits in :math:`1 - \\alpha_k^2`
    when the poles cluster near z = 1 (order 3 at fc = 0.01 Hz, Ts = 10 ms: three poles
    with 1 - |p| ~ 6e-4), as the discrete Lyapunov (Kronecker) route does (rcond ~ 1e-17),
    and the impulse-response sum it replaces needed ~ 60 n/(1 - |p|) samples (~ 4e5 there,
    with a relative error up to ~ 6e-9 from the recursion's rounding).  Here the cost does
    not depend on the pole radius: ~ n^2 operations on integers whose length doubles per
    stage (orders 1 to 3: a few hundred bits, tens of microseconds).  How well the stored
    coefficients represent the filter that was meant is the design's business, not this
    sum's: the roots of a clustered ``den`` are sensitive to its rounding (in the case above
    one ulp in one coefficient moves the sum by ~ 2e-7 relative).  Only the
    standard library's integers: no scipy, no numpy.
    """
    size = max(len(num), len(den))
    vals = [float(c) for c in den] + [0.0] * (size - len(den))
    vals += [float(c) for c in num] + [0.0] * (size - len(num))
    if not all(math.isfinite(c) for c in vals):
        raise ValueError(f"h2_norm_sq: coefficients must be finite, got {num!r} / {den!r}")
    if vals[0] == 0.0:
        raise ValueError(f"h2_norm_sq: den[0] must be non-zero, got {den!r}")
    # exact integers: a double is p/q with q a power of two, so the largest q is a common
    # denominator; the sign makes a_0 > 0 (-B/-A is B/A)
    ratios = [(c if vals[0] > 0.0 else -c).as_integer_ratio() for c in vals]
    scale = max(q for _, q in ratios)
    ints = [p * (scale // q) for p, q in ratios]
    a, b = ints[:size], ints[size:]
    lead = a[0]  # scale * a_0
    # stage k holds c * (a^(k), b^(k)); the division-free step (a_0 a_i - a_k a_(k-i)) gives
    # c a_0 * (a^(k-1), b^(k-1)).  The sum so far is acc / c: its terms a_0^(k) beta_k^2 =
    # (b_k^(k))^2 / a_0^(k) = b_k^2 / (c a_0) share the denominator of the last one.
    c, acc = scale, 0
    for k in range(size - 1, -1, -1):
        a0, ak, bk = a[0], a[k], b[k]
        if a0 <= 0:  # a_0^(k) <= 0: |alpha_(k+1)| >= 1, a pole on or outside the circle
            return math.inf
        acc = acc * a0 + bk * bk
        a, b = ([a0 * a[i] - ak * a[k - i] for i in range(k)],
                [a0 * b[i] - bk * a[k - i] for i in range(k)])
        c *= a0
    return (acc * scale) / (c * lead)  # int / int: the exact ratio, rounded once


def filter_noise_rms(filt, *, sigma_theta_acc: float, sigma_gyro: float) -> tuple[float, float]:
    """Stationary rms [rad] of the tilt estimate's error from white accelerometer-tilt
    noise (``sigma_theta_acc`` [rad] per sample, path :math:`H(z)`) and white gyro noise
    (``sigma_gyro`` [rad/s] per sample, path :math:`T_s D(z)/A(z)` of the runtime
    estimator, :class:`balbot_cli.estimate.filters.Estimator`): ``(acc part, gyro part)``."""
    h = h2_norm_sq(filt.lp_num, filt.lp_den)
    g = h2_norm_sq(np.asarray(filt.hp_incr_num) * filt.Ts, filt.lp_den)
    return sigma_theta_acc * math.sqrt(h), sigma_gyro * math.sqrt(g)


@dataclass(frozen=True, eq=False)
class TradeOff:
    """Tilt-estimate error against the crossover ``fc`` [Hz] for one order and method.

    ``noise_acc``, ``noise_gyro``, ``noise`` (root-sum-square): stationary rms [rad] from
    the sensor noise; ``bias_err``: steady-state error under the gyro bias ``bias``
    [rad/s] (0 for order >= 2); ``drift_err``: under the drift ``drift`` [rad/s^2]
    (``inf``: grows without bound); ``total``: root-sum-square of the noise and the
    systematic error the order leaves (bias for order 1, drift for order 2, none for 3);
    ``i_chosen``: index of the chosen fc; ``i_best``: fc with the least total.
    """

    order: int
    method: str
    Ts: float
    fc: np.ndarray
    noise_acc: np.ndarray
    noise_gyro: np.ndarray
    noise: np.ndarray
    bias_err: np.ndarray
    drift_err: np.ndarray
    total: np.ndarray
    i_chosen: int
    i_best: int
    bias: float
    drift: float
    sigma_theta_acc: float
    sigma_gyro: float


def crossover_tradeoff(filt, *, sigma_theta_acc: float, sigma_gyro: float, bias: float,
                       drift: float, points: int = 61) -> TradeOff:
    """Noise rms against bias error on a log grid of fc (the chosen ``filt.fc`` included)."""
    from ..estimate.filters import design_complementary

    nyq = 0.5 / filt.Ts
    grid = np.geomspace(min(0.01, filt.fc / 3), min(max(10.0, 3 * filt.fc), 0.4 * nyq), points)
    fc = np.unique(np.append(grid, filt.fc))
    na, ng, be, de = [], [], [], []
    for f in fc:
        try:
            fl = filt if f == filt.fc else design_complementary(order=filt.order, Ts=filt.Ts,
                                                                fc=float(f), method=filt.method)
        except Exception:  # noqa: BLE001 - a method that cannot realize this fc
            na.append(math.nan), ng.append(math.nan), be.append(math.nan), de.append(math.nan)
            continue
        if not fl.stable:
            na.append(math.inf), ng.append(math.inf), be.append(math.inf), de.append(math.inf)
            continue
        a, g = filter_noise_rms(fl, sigma_theta_acc=sigma_theta_acc, sigma_gyro=sigma_gyro)
        na.append(a)
        ng.append(g)
        be.append(abs(fl.bias_error.value) * bias)
        de.append(abs(fl.drift_error.value) * drift if fl.drift_error.bounded else math.inf)
    na, ng, be, de = (np.array(v) for v in (na, ng, be, de))
    noise = np.hypot(na, ng)
    # the systematic error an order leaves: a bias (order 1), a drift (order 2), none (3)
    total = np.hypot(noise, be if filt.order == 1 else de if filt.order == 2 else 0.0 * be)
    i_chosen = int(np.flatnonzero(fc == filt.fc)[0])
    finite = np.where(np.isfinite(total), total, np.inf)
    return TradeOff(order=filt.order, method=filt.method, Ts=filt.Ts, fc=fc, noise_acc=na,
                    noise_gyro=ng, noise=noise, bias_err=be, drift_err=de, total=total,
                    i_chosen=i_chosen, i_best=int(np.argmin(finite)), bias=float(bias),
                    drift=float(drift), sigma_theta_acc=float(sigma_theta_acc),
                    sigma_gyro=float(sigma_gyro))


def sensor_sigmas(robot) -> tuple[float, float]:
    """Per-sample noise rms of the accelerometer tilt [rad] and of the gyro [rad/s].

    As the simulator draws them: ``noise_density * sqrt(bandwidth)``; the tilt from an
    accelerometer near upright is ``-f_x/g`` to first order, so ``sigma_acc / g``.  A sensor
    the robot does not have (``[imu]`` with one sensor) adds no noise: 0.
    """
    acc, gyr = robot.imu.accelerometer, robot.imu.gyroscope
    return (0.0 if acc is None else acc.noise_density * math.sqrt(acc.bandwidth) / robot.gravity,
            0.0 if gyr is None else gyr.noise_density * math.sqrt(gyr.bandwidth))


# --------------------------------------------------------------------------- bundles
#: Gyro bias [rad/s] and drift [rad/s^2] of the estimator views (0.5 deg/s, 0.05 deg/s^2):
#: the parameter file has no bias key; these are typical of an MPU-6050 after warm-up.
GYRO_BIAS = math.radians(0.5)
GYRO_DRIFT = math.radians(0.05)


@dataclass(frozen=True, eq=False)
class EstimatorViews:
    """What ``balbot filter`` and the report's estimator section show."""

    table: FilterResponse
    response: FilterResponse
    accel_only: tuple[AccelOnlyError, ...]
    gyro_only: GyroOnlyError
    tradeoff: TradeOff
    fc: float


def default_frequencies(filt) -> list[float]:
    """fc/10, fc/3, fc, 3 fc, 10 fc and 1, 10 Hz, below the Nyquist frequency."""
    nyq = 0.5 / filt.Ts
    fs = {round(filt.fc * k, 12) for k in (0.1, 1 / 3, 1.0, 3.0, 10.0)} | {1.0, 10.0}
    return sorted(f for f in fs if 0 < f < nyq)


def estimator_views(params, filt, *, freqs: Sequence[float] | None = None,
                    runs: Sequence[tuple[str, np.ndarray, np.ndarray, np.ndarray]] | None = None,
                    design_result=None, bias: float = GYRO_BIAS, drift: float = GYRO_DRIFT,
                    t_end: float = 10.0) -> EstimatorViews:
    """Frequency table and curve, the naive estimators and the fc trade-off.

    ``runs`` (title, t, x, u_plant) for the accelerometer-only view; by default the
    report's three lab scenarios are simulated with ``design_result`` (the
    parameter file's design when ``None``) and the file's own estimator (the motion does
    not depend on the filter under study).
    """
    robot = params.robot
    tilt = filt.tilt
    if runs is None:
        # the motion the accelerometer sees does not depend on the filter under study: run
        # the lab scenarios with the file's own design and estimator
        from ..design.scenarios import REFERENCE
        from ..design.stages import build_design
        from ..errors import BalbotError
        from ..estimate.stage import build_filter
        from ..firmware.config import controller_config
        from ..sim.simulate import SimOptions, simulate

        runs = []
        try:
            dr = design_result or build_design(params)
            cfg = controller_config(dr, build_filter(params, ts=dr.design.Ts))
        except BalbotError:  # no design with the file's defaults: no scenario to run
            cfg = None
        for sc in (REFERENCE[:3] if cfg is not None else ()):
            o = SimOptions(theta0=sc.theta0, setpoint=sc.setpoint, disturbance=sc.disturbance,
                           disturbance_at=sc.disturbance_at, t_end=t_end)
            res = simulate(cfg, dr.model.plant, robot, o)
            title = sc.title + (f" (fell at {res.summary.fell_at:.3g} s)" if res.summary.fell
                                else "")
            runs.append((title, res.t, res.x, res.u_applied + res.disturbance))
    from ..robot.model import build_model

    plant = build_model(params).plant
    s_acc, s_gyro = sensor_sigmas(robot)
    nyq = 0.5 / tilt.Ts
    grid = np.unique(np.append(np.geomspace(tilt.fc / 100.0, nyq, 600), tilt.fc))
    return EstimatorViews(
        table=filter_response(tilt, default_frequencies(tilt) if freqs is None else freqs),
        response=filter_response(tilt, grid),
        accel_only=accel_only_errors(plant, robot.imu.position, runs),
        gyro_only=gyro_only_errors(bias=bias, sigma=s_gyro, Ts=tilt.Ts),
        tradeoff=crossover_tradeoff(tilt, sigma_theta_acc=s_acc, sigma_gyro=s_gyro, bias=bias,
                                    drift=drift),
        fc=tilt.fc)
