"""Discrete-time LQR design of the balance and position controller.

The continuous model of the robot (state
:math:`x = [\\gamma, \\vartheta, \\dot\\gamma, \\dot\\vartheta]^T` [rad, rad/s],
input the armature voltage :math:`u_a` [V], output :math:`y = \\gamma = H x`,
:math:`H = [1, 0, 0, 0]`) is discretized exactly (:func:`balbot_cli.design.discretize.zoh`)
with the controller's sample period :math:`T_s` and the feedback gain is computed
by discrete LQR.  Two designs are available (lab 4 handout, "Balance and position
control"):

*nominal* (``integral=False``)
    :math:`u[k] = N_u r[k] - K (x[k] - N_x r[k])`, with :math:`K` minimizing
    :math:`J = \\sum_k x^T Q x + R u^2` subject to
    :math:`x[k+1] = \\Phi x[k] + \\Gamma u[k]`.

*integral action* (``integral=True``)
    :math:`x_I[k+1] = x_I[k] + (y[k] - r[k])` and
    :math:`u[k] = N_u r[k] - K (x[k] - N_x r[k]) - K_I x_I[k]`, with
    :math:`K_e = [K_I, K]` minimizing
    :math:`J_e = \\sum_k x_e^T Q_e x_e + R u^2`, :math:`Q_e = \\mathrm{diag}(q_I, Q)`,
    subject to the augmented model

    .. math::

        x_e[k+1] = \\underbrace{\\begin{bmatrix} 1 & H \\\\ 0 & \\Phi \\end{bmatrix}}_{\\Phi_e}
        x_e[k] + \\underbrace{\\begin{bmatrix} 0 \\\\ \\Gamma \\end{bmatrix}}_{\\Gamma_e} u[k]
        - \\begin{bmatrix} 1 \\\\ 0 \\end{bmatrix} r[k],
        \\qquad x_e = [x_I, x^T]^T .

The feedforward gains solve
:math:`\\begin{bmatrix} \\Phi - I & \\Gamma \\\\ H & 0 \\end{bmatrix}
\\begin{bmatrix} N_x \\\\ N_u \\end{bmatrix} = \\begin{bmatrix} 0 \\\\ 1 \\end{bmatrix}`
(:func:`feedforward`).

*Continuous-time weights* (``cost="continuous"``, ``[design] weights = "continuous"``)
    The weights are read as those of the continuous cost

    .. math::

        J_c = \\int_0^\\infty x^T Q x + q_I \\hat z^2 + R u^2 \\, dt,
        \\qquad \\hat z(t) = T_s x_I[k] \\ \\text{for}\\ t_k \\le t < t_{k+1},

    where :math:`\\hat z` [rad s] is the firmware's integral of the position error
    (:math:`T_s` times its sum :math:`x_I`, held between samples like :math:`u`), a
    staircase approximation of :math:`z = \\int (\\gamma - r) dt`.  :math:`J_c` is
    evaluated *exactly* on the sampled-data loop the firmware implements (continuous plant,
    ZOH input, the summing integrator): over a sample, the plant's part is Van Loan's
    sampled cost (:func:`sampled_cost`),
    :math:`[x_k; u_k]^T [[Q_d, N_d], [N_d^T, R_d]] [x_k; u_k]`, and the integrator's
    :math:`q_I T_s^2 x_I[k]^2 \\cdot T_s`.  The DLQR on the augmented model above with

    .. math::

        Q_e = \\begin{bmatrix} q_I T_s^3 & 0 \\\\ 0 & Q_d \\end{bmatrix}, \\qquad
        N_e = \\begin{bmatrix} 0 \\\\ N_d \\end{bmatrix}, \\qquad R_e = R_d

    (:func:`dlqr` with its cross term) is then the optimum of :math:`J_c` over the gains the
    firmware can run, with no approximation; as :math:`T_s \\to 0`, :math:`\\hat z \\to z`
    and :math:`[K_I / T_s, K]` tends to the continuous LQR gain of
    :math:`\\dot z = \\gamma`, :math:`\\dot x = A x + B u` (the error is
    :math:`O(T_s)`: the half-sample delay of the ZOH).  ``Ki`` stays the firmware's gain
    per unit of the sum, [V/(rad sample)]; the continuous integral gain is
    :math:`K_{I,c} = K_I / T_s` [V/(rad s)].  Without integral action it is exactly the
    sampled-data optimum of :math:`\\int x^T Q x + R u^2 dt` (MATLAB's ``lqrd``).

    Units: the discrete cost :math:`J = \\sum_k` is a pure number per sample, ``q`` in
    1/rad^2 (1/(rad/s)^2 on the rates), ``qi`` in 1/(rad sample)^2, ``r`` in 1/V^2; the
    continuous :math:`J_c` has the same integrand with :math:`\\hat z` in rad s, so ``qi``
    is in 1/(rad s)^2 and :math:`J_c` in seconds (or every weight per second).  Only the
    ratios matter: ``qi/r`` is V^2/(rad sample)^2 in the discrete convention and
    V^2/(rad s)^2 in the continuous one.  For small :math:`T_s`, :math:`Q_d \\approx T_s Q`
    and :math:`R_d \\approx T_s R`: the same numbers weigh the discrete cost
    :math:`1/T_s` times more per second, and a discrete ``qi`` matches a continuous one
    about :math:`q_{I,d} = q_{I,c} T_s^2`.

    Why :math:`\\hat z` and not the exact :math:`z`: the firmware has no :math:`z`, only its
    sum :math:`x_I`, and the DLQR must run on the dynamics the firmware implements
    (:math:`\\Phi_e`, :math:`\\Gamma_e`).  Weighing the held :math:`T_s x_I` keeps every
    term of :math:`J_c` the integral of a signal of that loop, so the mapping is exact; the
    difference from :math:`z` is :math:`O(T_s)` and vanishes in the limit.

    A published continuous design with both motor voltages as inputs,
    :math:`\\dot x = A x + B_l u_l + B_r u_r` weighed with :math:`R = r I_2`, maps to
    balbot's common-mode input :math:`u_a` (:math:`u_{l,r} = u_a \\mp u_\\delta`, the yaw PI
    setting :math:`u_\\delta` apart): :math:`B = B_l + B_r` and
    :math:`r (u_l^2 + u_r^2) = 2 r u_a^2 + 2 r u_\\delta^2`, so :math:`R = 2 r`; the
    per-motor weight enters only through that factor 2.

Stability margins (:func:`loop_margins`) are those of the discrete loop broken at
the plant input, :math:`L(z) = K_e (zI - \\Phi_e)^{-1} \\Gamma_e` (nominal:
:math:`K (zI - \\Phi)^{-1} \\Gamma`).

Only numpy is used: the ZOH, Van Loan's exponential and the Riccati equation go through the
batched solvers of :mod:`balbot_cli.design.batch` (a single design is a batch of one; its
:func:`~balbot_cli.design.batch.expm` is checked against :func:`scipy.linalg.expm`), the
root finding through
:func:`bracketed_root` and the maximum through :func:`golden_max` (the batch of one of
:func:`balbot_cli.design.batch.golden_max`); neither scipy nor python-control is imported.

*Size.* Over 800 lines: the weights (discrete, or continuous through the sampled-data
cost), the DLQR with integral action and its cross-term form, the feedforward and the
margins with their root finders are one design and are read together; the batched
numerics they share live in :mod:`balbot_cli.design.batch`, the rendering in
:mod:`balbot_cli.render.design`.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..errors import DesignError, InputError, OptionError
from ..robot.weights import (
    _N_STATES,
    _Q_ACCEPTED,
    _check_q,
    _check_qi,
    _check_r,
    _finite_number,
)
from .batch import dare, remove_cross
from .batch import golden_max as golden_max_batch
from .batch import sampled_cost as sampled_cost_batch
from .batch import zoh as zoh_batch
from .discretize import Discrete, _as_real_matrix, _check_ts

__all__ = ["STATE_ORDER", "COSTS", "Weights", "bryson_weights", "make_weights", "parse_q",
           "feedforward", "SampledCost", "sampled_cost", "LQRSolution", "dlqr", "augment",
           "PoleInfo", "pole_info", "Margins", "loop_margins", "Design", "design_lqr"]

#: Names of the state components, in order.
STATE_ORDER: tuple[str, str, str, str] = ("gamma", "theta", "gamma_dot", "theta_dot")

_LAW_INTEGRAL = "u = Nu*r - K*(x - Nx*r) - Ki*x_I; x_I[k+1] = x_I[k] + (y[k] - r[k]); y = gamma"
_LAW_NOMINAL = "u = Nu*r - K*(x - Nx*r); y = gamma"

#: What the weights weigh (``[design] weights``, ``--weights``): the sum over samples
#: (balbot's default) or the integral over time, mapped exactly to the sampled-data cost.
COSTS: tuple[str, str] = ("discrete", "continuous")


# --------------------------------------------------------------------------- weights


@dataclass(frozen=True)
class Weights:
    """LQR weights.

    Attributes
    ----------
    q : tuple of 4 or 16 floats
        Diagonal of :math:`Q` for ``(gamma, theta, gamma_dot, theta_dot)``
        [1/rad^2, 1/rad^2, s^2/rad^2, s^2/rad^2], or the full symmetric positive
        semidefinite 4x4 matrix, row by row (16 numbers).
    qi : float or None
        Weight :math:`q_I` on the integral of the position error
        [1/(rad sample)^2]; ``None`` for a design without integral action.
    r : float
        Input weight :math:`R` [1/V^2], > 0.

    With continuous-time weights (``design_lqr(..., cost="continuous")``) the same numbers
    weigh the integral over time (module docstring): ``qi`` is then in 1/(rad s)^2, on the
    integral :math:`T_s x_I` [rad s].
    """

    q: tuple[float, ...]
    qi: float | None
    r: float

    @property
    def Q(self) -> np.ndarray:  # noqa: N802 - the matrix's name
        """The 4x4 state weight (from the diagonal or the full matrix)."""
        q = np.asarray(self.q, dtype=float)
        return np.diag(q) if q.size == _N_STATES else q.reshape(_N_STATES, _N_STATES)

    @property
    def diagonal(self) -> bool:
        """``q`` is a diagonal (4 numbers), not a full matrix."""
        return len(self.q) == _N_STATES


def parse_q(text: str) -> tuple[float, ...]:
    """Parse the ``--q`` option: ``"a,b,c,d"`` (the diagonal, finite numbers >= 0) or 16
    comma-separated numbers (a symmetric positive semidefinite 4x4 matrix, row by row).

    Raises
    ------
    OptionError
        ``--q: expected 4 comma-separated numbers >= 0 (gamma, theta, gamma_dot,
        theta_dot), got ...`` naming the count or the offending item.
    """
    parts = [p.strip() for p in str(text).replace("\n", ",").replace(";", ",").split(",")]
    parts = [p for p in parts if p] if len(parts) > _N_STATES else parts
    if len(parts) not in (_N_STATES, _N_STATES ** 2):
        raise OptionError("--q", f"expected {_Q_ACCEPTED}, got {len(parts)}")
    values = []
    for part in parts:
        try:
            values.append(float(part))
        except ValueError:
            raise OptionError("--q", f"expected {_Q_ACCEPTED}, got {part!r}") from None
    return _check_q(values)


def bryson_weights(
    *,
    gamma_max: float,
    theta_max: float,
    u_max: float,
    rho: float,
    integrator_weight: float,
    integral: bool = True,
) -> Weights:
    """Weights from Bryson's rule.

    .. math::

        Q = \\mathrm{diag}(1/\\gamma_{max}^2, 1/\\vartheta_{max}^2, 0, 0), \\qquad
        R = \\rho / u_{max}^2, \\qquad q_I = \\text{integrator\\_weight}.

    Parameters
    ----------
    gamma_max : float
        Acceptable wheel-angle excursion [rad], > 0.
    theta_max : float
        Acceptable tilt excursion [rad], > 0.
    u_max : float
        Acceptable input voltage [V], > 0.
    rho : float
        Control-effort trade-off factor (dimensionless), > 0.
    integrator_weight : float
        :math:`q_I` [1/(rad sample)^2], >= 0; ignored (``qi=None``) when
        ``integral`` is false.
    integral : bool
        Whether the design has integral action.

    Raises
    ------
    InputError
        When a value is not finite or out of range; the message names it.
    """
    positives = {"gamma_max": gamma_max, "theta_max": theta_max, "u_max": u_max, "rho": rho}
    checked: dict[str, float] = {}
    for name, value in positives.items():
        v = _finite_number(value)
        if v is None or v <= 0.0:
            raise InputError(f"{name}: expected a finite number > 0, got {value!r}")
        checked[name] = v
    qi_v = _finite_number(integrator_weight)
    if qi_v is None or qi_v < 0.0:
        raise InputError(
            f"integrator_weight: expected a finite number >= 0, got {integrator_weight!r}"
        )
    q = (1.0 / checked["gamma_max"] ** 2, 1.0 / checked["theta_max"] ** 2, 0.0, 0.0)
    return Weights(q=q, qi=qi_v if integral else None, r=checked["rho"] / checked["u_max"] ** 2)


def make_weights(
    *,
    q: Sequence[float] | None = None,
    qi: float | None = None,
    r: float | None = None,
    defaults: Weights,
    integral: bool = True,
) -> Weights:
    """Combine command-line overrides with default weights and validate them.

    A ``None`` argument takes the value from ``defaults``.  Accepted: ``q``
    exactly 4 finite numbers >= 0, ``qi`` finite >= 0, ``r`` finite > 0.
    With ``integral=False`` the result has ``qi=None``; giving ``qi`` explicitly
    then is an error (it would be silently ignored).

    Raises
    ------
    OptionError
        With option name ``--q``, ``--qi`` or ``--r`` and what is accepted.
    """
    q_out = _check_q(defaults.q if q is None else q)
    r_out = _check_r(defaults.r if r is None else r)
    if not integral:
        if qi is not None:
            raise OptionError(
                "--qi", "is only accepted for a design with integral action (got integral off)"
            )
        return Weights(q=q_out, qi=None, r=r_out)
    qi_in = defaults.qi if qi is None else qi
    if qi_in is None:
        raise OptionError("--qi", "expected a finite number >= 0 for the integral design, got none")
    return Weights(q=q_out, qi=_check_qi(qi_in), r=r_out)


# --------------------------------------------------------------------------- matrices


def _matrix(name: str, value: object, shape: tuple[int | None, int | None]) -> np.ndarray:
    """Finite 2-D float array with the given shape (``None`` = any); else DesignError."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DesignError(f"{name}: expected a real numeric matrix ({exc})") from None
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        # a vector is taken as a column when rows are prescribed, else as a row
        arr = arr.reshape(-1, 1) if shape[0] not in (None, 1) else arr.reshape(1, -1)
    if arr.ndim != 2 or any(
        want is not None and got != want for want, got in zip(shape, arr.shape, strict=False)
    ):
        want_s = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        raise DesignError(f"{name}: expected shape {want_s}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DesignError(f"{name}: all entries must be finite (got a NaN or inf)")
    return arr


def feedforward(Phi: np.ndarray, Gamma: np.ndarray, H: np.ndarray) -> tuple[np.ndarray, float]:
    """Feedforward gains for perfect tracking of a constant set-point.

    Solves

    .. math::

        \\begin{bmatrix} \\Phi - I & \\Gamma \\\\ H & 0 \\end{bmatrix}
        \\begin{bmatrix} N_x \\\\ N_u \\end{bmatrix}
        = \\begin{bmatrix} 0 \\\\ 1 \\end{bmatrix},

    i.e. :math:`x_{ss} = N_x r`, :math:`u_{ss} = N_u r` is an equilibrium with
    :math:`y = r`.

    Parameters
    ----------
    Phi : array_like, shape (n, n)
    Gamma : array_like, shape (n, 1) or (n,)
    H : array_like, shape (1, n) or (n,)

    Returns
    -------
    Nx : ndarray, shape (n,)
        State per unit set-point [rad/rad, (rad/s)/rad].
    Nu : float
        Input per unit set-point [V/rad].

    Raises
    ------
    DesignError
        If the matrix is singular (the plant has a zero at :math:`z = 1`, so a
        constant set-point cannot be held).
    """
    phi = _matrix("Phi", Phi, (None, None))
    n = phi.shape[0]
    if phi.shape != (n, n):
        raise DesignError(f"Phi: expected a square matrix, got shape {phi.shape}")
    gamma = _matrix("Gamma", Gamma, (n, 1))
    h = _matrix("H", H, (1, n))
    m = np.block([[phi - np.eye(n), gamma], [h, np.zeros((1, 1))]])
    rhs = np.zeros(n + 1)
    rhs[-1] = 1.0
    if np.linalg.cond(m) > 1e12:
        raise DesignError(
            "feedforward: [[Phi - I, Gamma], [H, 0]] is singular: the plant has a "
            "zero at z = 1, so a constant set-point cannot be tracked"
        )
    sol = np.linalg.solve(m, rhs)
    return sol[:n].copy(), float(sol[n])


def augment(Phi: np.ndarray, Gamma: np.ndarray, H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Augmented model for integral action on the output error.

    .. math::

        \\Phi_e = \\begin{bmatrix} 1 & H \\\\ 0 & \\Phi \\end{bmatrix}, \\qquad
        \\Gamma_e = \\begin{bmatrix} 0 \\\\ \\Gamma \\end{bmatrix},
        \\qquad x_e = [x_I, x^T]^T .

    Returns
    -------
    Phi_e : ndarray, shape (n + 1, n + 1)
    Gamma_e : ndarray, shape (n + 1, 1)
    """
    phi = _matrix("Phi", Phi, (None, None))
    n = phi.shape[0]
    gamma = _matrix("Gamma", Gamma, (n, 1))
    h = _matrix("H", H, (1, n))
    phi_e = np.block([[np.ones((1, 1)), h], [np.zeros((n, 1)), phi]])
    gamma_e = np.vstack([np.zeros((1, 1)), gamma])
    return phi_e, gamma_e


class SampledCost(NamedTuple):
    """Result of :func:`sampled_cost`: the exact ZOH model and the sampled-data weights.

    Over one sample, :math:`\\int_{t_k}^{t_{k+1}} x^T Q_c x + 2 x^T N_c u + u^T R_c u \\, dt
    = x_k^T Q x_k + 2 x_k^T N u_k + u_k^T R u_k`.

    Attributes
    ----------
    Phi : ndarray, shape (n, n)
    Gamma : ndarray, shape (n, m)
        :math:`e^{A T_s}` and :math:`\\int_0^{T_s} e^{A \\tau} d\\tau\\, B`.
    Q : ndarray, shape (n, n)
    N : ndarray, shape (n, m)
    R : ndarray, shape (m, m)
        Weights of the sampled-data cost, in the units of the continuous weights times s.
    """

    Phi: np.ndarray
    Gamma: np.ndarray
    Q: np.ndarray
    N: np.ndarray
    R: np.ndarray


def sampled_cost(A: np.ndarray, B: np.ndarray, Qc: np.ndarray, Rc: np.ndarray | float,
                 Ts: float, Nc: np.ndarray | None = None) -> SampledCost:
    """The exact sampled-data cost of a continuous quadratic cost under ZOH (Van Loan 1978).

    With :math:`u(t) = u_k` over :math:`[t_k, t_k + T_s)` and
    :math:`\\dot x = A x + B u`,

    .. math::

        \\int_{t_k}^{t_k + T_s} x^T Q_c x + 2 x^T N_c u + u^T R_c u \\, dt
        = \\begin{bmatrix} x_k \\\\ u_k \\end{bmatrix}^T
        \\begin{bmatrix} Q & N \\\\ N^T & R \\end{bmatrix}
        \\begin{bmatrix} x_k \\\\ u_k \\end{bmatrix},
        \\qquad
        \\begin{bmatrix} Q & N \\\\ N^T & R \\end{bmatrix}
        = \\int_0^{T_s} e^{F^T \\tau} W e^{F \\tau} d\\tau,

    :math:`F = [[A, B], [0, 0]]`, :math:`W = [[Q_c, N_c], [N_c^T, R_c]]`, from one matrix
    exponential of :math:`[[-F^T, W], [0, F]] T_s` (C. Van Loan, "Computing integrals
    involving the matrix exponential", IEEE Trans. Autom. Control 23(3), 1978; Franklin,
    Powell & Workman, *Digital Control of Dynamic Systems*, 3rd ed., ch. 9), which also
    gives :math:`e^{F T_s} = [[\\Phi, \\Gamma], [0, I]]`.  The exponential is
    :func:`balbot_cli.design.batch.expm` (no scipy import; checked against
    :func:`scipy.linalg.expm` in the tests).  The DLQR of ``(Phi, Gamma, Q, R, N)``
    (:func:`dlqr` with ``N``) is MATLAB's ``lqrd``: the optimal sampled-data gain of the
    continuous cost.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m) or (n,)
    Qc : array_like, shape (n, n)
        Symmetric; :math:`W` must be positive semidefinite.
    Rc : array_like, shape (m, m), or float when m = 1
    Ts : float
        Sample period [s], > 0.
    Nc : array_like, shape (n, m), optional
        Continuous cross weight (default 0).

    Returns
    -------
    SampledCost
        ``Phi``, ``Gamma``, ``Q``, ``N``, ``R`` (``Q`` and ``R`` symmetric).

    Raises
    ------
    InputError
        Bad ``Ts`` or non-finite, mis-shaped matrices.
    """
    ts = _check_ts(Ts)
    a = _as_real_matrix("A", A)
    n = a.shape[0]
    if a.shape != (n, n):
        raise InputError(f"A: expected a square matrix (n, n), got shape {a.shape}")
    b = _as_real_matrix("B", B, vector_as_column=True)
    if b.shape[0] != n:
        raise InputError(f"B: expected shape ({n}, m) to match A, got shape {b.shape}")
    m = b.shape[1]
    try:
        qc = _matrix("Qc", Qc, (n, n))
        rc = _matrix("Rc", Rc, (m, m))
        nc = np.zeros((n, m)) if Nc is None else _matrix("Nc", Nc, (n, m))
    except DesignError as exc:
        raise InputError(str(exc)) from None
    w = np.block([[qc, nc], [nc.T, rc]])
    w = (w + w.T) / 2.0
    phi, gamma, mm = sampled_cost_batch(a, b, w[None], [ts])
    big = mm[0]
    return SampledCost(Phi=phi[0], Gamma=gamma[0], Q=big[:n, :n].copy(), N=big[:n, n:].copy(),
                       R=big[n:, n:].copy())


# --------------------------------------------------------------------------- LQR


@dataclass(frozen=True, eq=False)
class LQRSolution:
    """Result of :func:`dlqr`.

    Attributes
    ----------
    K : ndarray, shape (m, n)
        Optimal gain, :math:`u = -K x`.
    S : ndarray, shape (n, n)
        Stabilizing solution of the DARE.
    poles : ndarray of complex, shape (n,)
        Eigenvalues of :math:`\\Phi - \\Gamma K` (z-plane).
    residual : float
        Relative DARE residual :math:`\\|\\mathcal{R}(S)\\|_F / \\max(1, \\|S\\|_F)`.
    """

    K: np.ndarray
    S: np.ndarray
    poles: np.ndarray
    residual: float


def _check_stabilizable(phi: np.ndarray, gamma: np.ndarray) -> None:
    """PBH test: rank [zI - Phi, Gamma] = n for every eigenvalue with |z| >= 1."""
    n = phi.shape[0]
    scale = max(1.0, float(np.linalg.norm(np.hstack([phi, gamma]), 2)))
    tol = 1e-8 * scale
    for z in np.linalg.eigvals(phi):
        if abs(z) < 1.0 - 1e-9:
            continue
        pbh = np.hstack([z * np.eye(n) - phi, gamma.astype(complex)])
        smin = np.linalg.svd(pbh, compute_uv=False)[-1]
        if smin <= tol:
            raise DesignError(
                f"(Phi, Gamma) is not stabilizable: the mode z = {_fmt_z(z)} "
                f"(|z| = {abs(z):.6g} >= 1) is not controllable "
                f"(PBH: smallest singular value {smin:.3g} <= {tol:.3g})"
            )


def dlqr(Phi: np.ndarray, Gamma: np.ndarray, Q: np.ndarray, R: np.ndarray | float,
         N: np.ndarray | None = None) -> LQRSolution:
    """Discrete-time infinite-horizon LQR, optionally with a cross term.

    Minimizes

    .. math::

        J = \\sum_{k=0}^{\\infty} x^T[k] Q x[k] + 2 x^T[k] N u[k] + u^T[k] R u[k]
        \\quad \\text{s.t.} \\quad x[k+1] = \\Phi x[k] + \\Gamma u[k],

    through the stabilizing solution :math:`S` of the DARE

    .. math::

        \\Phi^T S \\Phi - S - (\\Phi^T S \\Gamma + N) (R + \\Gamma^T S \\Gamma)^{-1}
        (\\Gamma^T S \\Phi + N^T) + Q = 0, \\qquad
        K = (R + \\Gamma^T S \\Gamma)^{-1} (\\Gamma^T S \\Phi + N^T) .

    Without ``N`` (the default, ``N = 0``) the DARE is solved as it stands.  With ``N``, it
    is solved as the equivalent problem without cross term
    (:func:`balbot_cli.design.batch.remove_cross`): :math:`\\tilde\\Phi = \\Phi - \\Gamma
    R^{-1} N^T`, :math:`\\tilde Q = Q - N R^{-1} N^T` (the same :math:`S`), and
    :math:`K = \\tilde K + R^{-1} N^T`.

    Parameters
    ----------
    Phi : array_like, shape (n, n)
    Gamma : array_like, shape (n, m) or (n,)
    Q : array_like, shape (n, n)
        Symmetric positive semidefinite.
    R : array_like, shape (m, m), or float when m = 1
        Symmetric positive definite.
    N : array_like, shape (n, m) or (n,), optional
        Cross weight; ``[[Q, N], [N^T, R]]`` must be positive semidefinite.

    Returns
    -------
    LQRSolution
        ``K`` (m, n), ``S`` (n, n), closed-loop ``poles`` and the relative
        DARE ``residual``.

    Raises
    ------
    DesignError
        Non-finite or mis-shaped matrices; ``Q`` not symmetric PSD; ``R`` not
        positive definite; ``[[Q, N], [N^T, R]]`` not PSD;
        ``(Phi, Gamma)`` not stabilizable (PBH test on the
        eigenvalues with :math:`|z| \\ge 1`); the Riccati solver fails or its
        solution is not stabilizing (e.g. an unobservable mode of
        :math:`(Q^{1/2}, \\Phi)` on the unit circle).
    """
    phi = _matrix("Phi", Phi, (None, None))
    n = phi.shape[0]
    if phi.shape != (n, n):
        raise DesignError(f"Phi: expected a square matrix, got shape {phi.shape}")
    gamma = _matrix("Gamma", Gamma, (n, None))
    m = gamma.shape[1]
    q = _matrix("Q", Q, (n, n))
    r = _matrix("R", R, (m, m))

    q_scale = max(1.0, float(np.linalg.norm(q)))
    if np.linalg.norm(q - q.T) > 1e-10 * q_scale:
        raise DesignError("Q: must be symmetric")
    q = (q + q.T) / 2.0
    try:
        q_min = float(np.min(np.linalg.eigvalsh(q)))
    except np.linalg.LinAlgError:  # 1e308 entries: no finite eigenvalues
        raise DesignError("Q: its eigenvalues are not finite (entries too large)") from None
    if q_min < -1e-10 * q_scale:
        raise DesignError(f"Q: must be positive semidefinite (smallest eigenvalue {q_min:.6g} < 0)")
    r_scale = max(1e-300, float(np.linalg.norm(r)))
    if np.linalg.norm(r - r.T) > 1e-10 * r_scale:
        raise DesignError("R: must be symmetric")
    r = (r + r.T) / 2.0
    r_min = float(np.min(np.linalg.eigvalsh(r)))
    if not r_min > 0.0:
        raise DesignError(
            f"R: must be positive definite (> 0), got smallest eigenvalue {r_min:.6g}"
        )

    _check_stabilizable(phi, gamma)
    if N is not None:
        return _dlqr_cross(phi, gamma, q, r, _matrix("N", N, (n, m)))

    s = _stabilizing_dare(phi, gamma, q, r)
    gsg = r + gamma.T @ s @ gamma
    k = np.linalg.solve(gsg, gamma.T @ s @ phi)
    poles = _stabilized_poles(phi, gamma, k)
    res = phi.T @ s @ phi - s - phi.T @ s @ gamma @ np.linalg.solve(gsg, gamma.T @ s @ phi) + q
    residual = float(np.linalg.norm(res) / max(1.0, float(np.linalg.norm(s))))
    return LQRSolution(K=k, S=s, poles=poles, residual=residual)


def _stabilized_poles(phi: np.ndarray, gamma: np.ndarray, k: np.ndarray) -> np.ndarray:
    """The closed-loop poles of ``phi - gamma k``; :class:`DesignError` when one is not
    inside the unit circle."""
    poles = np.linalg.eigvals(phi - gamma @ k)
    rho = float(np.max(np.abs(poles)))
    if not rho < 1.0:
        raise DesignError(
            f"the Riccati solution is not stabilizing (largest closed-loop |z| = {rho:.6g}); "
            "is a mode on the unit circle unweighted in Q?"
        )
    return poles


def _stabilizing_dare(phi: np.ndarray, gamma: np.ndarray, q: np.ndarray,
                      r: np.ndarray) -> np.ndarray:
    """The DARE's solution (symmetrized), a batch of one through the sweep's structured-
    doubling solver (no scipy import); :class:`DesignError` when it has none."""
    with np.errstate(all="ignore"):
        try:
            s_b, converged = dare(phi, gamma, q[None], r[None], strict=False)
        except np.linalg.LinAlgError as exc:
            raise DesignError(
                f"the discrete Riccati equation has no stabilizing solution ({exc})"
            ) from None
    s = s_b[0]
    if not (converged[0] and np.all(np.isfinite(s))):
        raise DesignError("the discrete Riccati equation has no stabilizing solution (the"
                          " doubling iteration did not converge)")
    return (s + s.T) / 2.0


def _dlqr_cross(phi: np.ndarray, gamma: np.ndarray, q: np.ndarray, r: np.ndarray,
                nw: np.ndarray) -> LQRSolution:
    """:func:`dlqr` with the cross weight ``nw`` (the inputs checked, but the joint weight)."""
    joint = np.block([[q, nw], [nw.T, r]])
    j_scale = max(1e-300, float(np.linalg.norm(joint)))
    j_min = float(np.min(np.linalg.eigvalsh(joint)))
    if j_min < -1e-10 * j_scale:
        raise DesignError("[[Q, N], [N', R]]: must be positive semidefinite (smallest"
                          f" eigenvalue {j_min:.6g} < 0)")
    phi_t, q_t, k0 = (v[0] for v in remove_cross(phi, gamma, q[None], nw[None], r[None]))
    s = _stabilizing_dare(phi_t, gamma, q_t, r)
    gsg = r + gamma.T @ s @ gamma
    gain_t = np.linalg.solve(gsg, gamma.T @ s @ phi_t)
    k = gain_t + k0
    poles = _stabilized_poles(phi, gamma, k)
    cross = phi.T @ s @ gamma + nw
    res = phi.T @ s @ phi - s - cross @ np.linalg.solve(gsg, cross.T) + q
    residual = float(np.linalg.norm(res) / max(1.0, float(np.linalg.norm(s))))
    return LQRSolution(K=k, S=s, poles=poles, residual=residual)


# --------------------------------------------------------------------------- poles


@dataclass(frozen=True)
class PoleInfo:
    """A closed-loop pole and its continuous-time equivalent.

    Attributes
    ----------
    z : complex
        Pole in the z-plane.
    s : complex
        :math:`s = \\ln(z) / T_s` [rad/s], principal branch
        (:math:`-\\pi/T_s < \\mathrm{Im}\\, s \\le \\pi/T_s`).
    wn : float
        Natural frequency :math:`|s|` [rad/s].
    zeta : float
        Damping ratio :math:`-\\mathrm{Re}(s) / |s|`.
    tau : float
        Time constant :math:`-1/\\mathrm{Re}(s)` [s]; ``inf`` for
        :math:`|z| = 1`, negative for :math:`|z| > 1`.

    Notes
    -----
    A pole on the negative real axis (:math:`z = -|z|`) has no continuous
    equivalent with real coefficients; the principal logarithm places it at the
    Nyquist frequency, :math:`s = \\ln|z|/T_s + j\\pi/T_s`, so
    :math:`\\omega_n \\ge \\pi/T_s` and :math:`\\zeta < 1` (oscillation with
    period :math:`2 T_s`).  A pole at :math:`z = 0` (dead-beat) is reported as
    :math:`s = -\\infty`, :math:`\\omega_n = \\infty`, :math:`\\zeta = 1`,
    :math:`\\tau = 0`.
    """

    z: complex
    s: complex
    wn: float
    zeta: float
    tau: float


def pole_info(poles: Sequence[complex] | np.ndarray, Ts: float) -> tuple[PoleInfo, ...]:
    """Continuous-time equivalents :math:`s = \\ln(z)/T_s` of z-plane poles.

    See :class:`PoleInfo` for the conventions at :math:`z \\le 0`.
    """
    out = []
    for zc in np.asarray(poles, dtype=complex).ravel():
        z = complex(zc)
        if z == 0:
            out.append(PoleInfo(z=z, s=complex(-math.inf, 0.0), wn=math.inf, zeta=1.0, tau=0.0))
            continue
        s = cmath.log(z) / Ts
        if z.imag == 0.0 and z.real < 0.0:
            s = complex(s.real, math.pi / Ts)  # the branch cut: take +j*pi/Ts
        wn = abs(s)
        zeta = -s.real / wn if wn > 0.0 else 1.0
        tau = -1.0 / s.real if s.real != 0.0 else math.inf
        out.append(PoleInfo(z=z, s=s, wn=wn, zeta=zeta, tau=tau))
    return tuple(out)


def _sort_poles(poles: np.ndarray) -> np.ndarray:
    """Slowest (largest |z|) first, conjugate pairs positive imaginary part first."""
    poles = np.asarray(poles, dtype=complex)
    order = sorted(range(poles.size), key=lambda i: (-round(abs(poles[i]), 12), -poles[i].imag))
    return poles[order]


# --------------------------------------------------------------------------- margins


@dataclass(frozen=True)
class Margins:
    """Stability margins of the discrete loop broken at the plant input.

    Loop transfer :math:`L(z) = K (zI - \\Phi)^{-1} \\Gamma` (for the integral
    design :math:`K_e`, :math:`\\Phi_e`, :math:`\\Gamma_e`); the closed loop is
    :math:`\\Phi - k \\Gamma K` for a gain factor :math:`k`.

    Attributes
    ----------
    gain_min, gain_max : float
        The closed loop is stable for every :math:`k \\in (g_{min}, g_{max})`
        (the interval containing :math:`k = 1`).  For an open-loop unstable
        plant ``gain_min > 0``; ``gain_max`` may be ``inf``.
    phase_deg : float
        Phase margin [deg]: the smallest :math:`|\\angle(-L(e^{j\\omega}))|` over
        all unit-gain crossings :math:`|L| = 1`; ``inf`` if there is none.
    phase_crossover_hz : float or None
        Frequency [Hz] of the crossing where ``phase_deg`` is attained
        (:math:`\\omega / (2\\pi T_s)`, :math:`\\omega` in rad/sample).
    disk_alpha : float
        Symmetric (skew :math:`\\sigma = 0`) disk margin
        :math:`\\alpha = 1 / \\|(S - T)/2\\|_\\infty`, :math:`S = 1/(1+L)`,
        :math:`T = L/(1+L)`: the loop stays stable for every multiplicative
        perturbation :math:`f = (1 + \\delta/2)/(1 - \\delta/2)`,
        :math:`|\\delta| < \\alpha`.
    disk_gain_min, disk_gain_max : float
        :math:`(1 - \\alpha/2)/(1 + \\alpha/2)` and
        :math:`(1 + \\alpha/2)/(1 - \\alpha/2)` (``0`` and ``inf`` when
        :math:`\\alpha \\ge 2`).
    disk_phase_deg : float
        :math:`2 \\arctan(\\alpha/2)` [deg].
    """

    gain_min: float
    gain_max: float
    phase_deg: float
    phase_crossover_hz: float | None
    disk_alpha: float
    disk_gain_min: float
    disk_gain_max: float
    disk_phase_deg: float


def _loop_response(phi: np.ndarray, gamma: np.ndarray, k: np.ndarray, w: np.ndarray) -> np.ndarray:
    """L(e^{jw}) = K (e^{jw} I - Phi)^{-1} Gamma for each w [rad/sample]; inf at poles."""
    n = phi.shape[0]
    z = np.exp(1j * np.asarray(w, dtype=float))
    mats = z[:, None, None] * np.eye(n)[None, :, :] - phi[None, :, :]
    rhs = np.broadcast_to(gamma.astype(complex), (z.size, n, 1))
    try:
        x = np.linalg.solve(mats, rhs)
        out = (k.astype(complex) @ x)[:, 0, 0]
        if np.all(np.isfinite(out)):
            return out
    except np.linalg.LinAlgError:
        pass
    # some z is (numerically) an eigenvalue of Phi: L is infinite there
    out = np.full(z.shape, complex(math.inf, 0.0))
    ok = np.linalg.cond(mats) < 1e13
    if np.any(ok):
        out[ok] = (k.astype(complex) @ np.linalg.solve(mats[ok], rhs[ok]))[:, 0, 0]
    return out


def _loop_response_eig(w: np.ndarray, poles_cl: np.ndarray, poles_ol: np.ndarray) -> np.ndarray:
    """L(e^{jw}) from eigenvalues: ``1 + L(z) = det(zI - Phi + Gamma K) / det(zI - Phi)``.

    The matrix determinant lemma for the rank-one loop, so that
    :math:`L = \\prod_i (z - \\lambda^{cl}_i)/(z - \\lambda^{ol}_i) - 1`: ``n`` complex
    multiplications per frequency instead of an ``n x n`` solve; ``inf`` at open-loop poles.
    """
    z = np.exp(1j * np.asarray(w, dtype=float))
    ratio = np.ones(z.shape, complex)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for lc, lo in zip(poles_cl, poles_ol, strict=True):
            ratio *= (z - lc) / (z - lo)
        out = ratio - 1.0
    return np.where(np.isfinite(out), out, complex(math.inf, 0.0))


def _spectral_radius(phi: np.ndarray, gamma: np.ndarray, k: np.ndarray, gain: complex) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(phi - gain * (gamma @ k)))))


def _frequency_grid() -> np.ndarray:
    """Dense grid on (0, pi] rad/sample, geometric near 0 where the loop has poles."""
    return np.unique(
        np.concatenate([np.geomspace(1e-6, np.pi, 6001), np.linspace(0, np.pi, 6001)[1:]])
    )


def bracketed_root(fun, a: float, b: float, *, xtol: float = 1e-15,
                   rtol: float = 4 * np.finfo(float).eps, maxiter: int = 200) -> float:
    """A root of ``fun`` in ``[a, b]``, where ``fun(a)`` and ``fun(b)`` differ in sign.

    Brent's method (Brent 1973, *Algorithms for Minimization without Derivatives*, ch. 4;
    the ``zeroin`` algorithm): inverse quadratic interpolation or secant steps, with a
    bisection whenever they would leave the bracket or converge too slowly, so it never
    needs more than about ``log2((b - a)/xtol)^2`` evaluations.  Stops when the bracket is
    narrower than ``2 (xtol + rtol |x|)``.  Replaces ``scipy.optimize.brentq`` (whose import
    alone costs ~0.16 s) with the same algorithm and tolerances.

    Raises
    ------
    ValueError
        If ``fun(a)`` and ``fun(b)`` have the same (non-zero) sign.
    """
    fa, fb = float(fun(a)), float(fun(b))
    if fa == 0.0:
        return float(a)
    if fb == 0.0:
        return float(b)
    if (fa > 0.0) == (fb > 0.0):
        raise ValueError(f"bracketed_root: f(a) = {fa:g} and f(b) = {fb:g} have the same sign")
    c, fc = a, fa
    d = e = b - a
    for _ in range(maxiter):
        if (fb > 0.0) == (fc > 0.0):  # keep the root between b and c
            c, fc = a, fa
            d = e = b - a
        if abs(fc) < abs(fb):  # b is the best estimate
            a, b, c = b, c, b
            fa, fb, fc = fb, fc, fb
        tol = 2.0 * np.finfo(float).eps * abs(b) + 0.5 * xtol + 0.5 * rtol * abs(b)
        m = 0.5 * (c - b)
        if abs(m) <= tol or fb == 0.0:
            return float(b)
        if abs(e) >= tol and abs(fa) > abs(fb):
            s = fb / fa
            if a == c:  # secant
                p, q = 2.0 * m * s, 1.0 - s
            else:  # inverse quadratic interpolation
                q, r = fa / fc, fb / fc
                p = s * (2.0 * m * q * (q - r) - (b - a) * (r - 1.0))
                q = (q - 1.0) * (r - 1.0) * (s - 1.0)
            if p > 0.0:
                q = -q
            else:
                p = -p
            if 2.0 * p < min(3.0 * m * q - abs(tol * q), abs(e * q)):
                e, d = d, p / q
            else:
                d = e = m  # bisection
        else:
            d = e = m
        a, fa = b, fb
        b += d if abs(d) > tol else (tol if m > 0 else -tol)
        fb = float(fun(b))
    return float(b)


def golden_max(fun, a: float, b: float, *, xtol: float = 1e-13) -> tuple[float, float]:
    """``(x, fun(x))`` at a maximum of ``fun`` on ``[a, b]`` by golden-section search.

    The batch of one of :func:`balbot_cli.design.batch.golden_max` (``fun`` takes and returns
    a float): it converges to a local maximum (the global one for a unimodal ``fun``),
    shrinking the interval by 0.618 per evaluation until it is no wider than ``xtol`` (or
    round-off merges the interior points); the endpoints are not evaluated.
    """
    x, fx = golden_max_batch(lambda v: np.array([float(fun(float(v[0])))]),
                             np.array([float(a)]), np.array([float(b)]), iters=None, xtol=xtol)
    return float(x[0]), float(fx[0])


def _root_near(fun, a: float, b: float) -> float:
    """The root in ``[a, b]`` of a sign change seen on the grid; when a point evaluation
    does not confirm it (round-off at a value ~1e-16, e.g. L real at z = -1, where the
    vectorized and the scalar exp differ in the last bit), the endpoint nearer zero."""
    fa, fb = float(fun(a)), float(fun(b))
    if fa == 0.0 or fb == 0.0 or (fa > 0.0) != (fb > 0.0):
        return bracketed_root(fun, a, b, xtol=1e-15)
    return a if abs(fa) <= abs(fb) else b


def _refine_roots(fun, w: np.ndarray, vals: np.ndarray) -> list[float]:
    """Roots of ``fun`` bracketed by the sign changes of ``vals`` on the grid ``w``."""
    roots = []
    finite = np.isfinite(vals)
    for i in range(len(w) - 1):
        if not (finite[i] and finite[i + 1]):
            continue
        a, b = vals[i], vals[i + 1]
        if a == 0.0:
            roots.append(float(w[i]))
        elif a * b < 0.0:
            roots.append(_root_near(fun, float(w[i]), float(w[i + 1])))
    if finite[-1] and vals[-1] == 0.0:
        roots.append(float(w[-1]))
    return roots


def _real_loop_frequencies(phi: np.ndarray, gamma: np.ndarray, k: np.ndarray) -> list[float]:
    """Frequencies in [0, pi] where L(e^{jw}) is real, from an exact polynomial identity.

    With :math:`a(z) = \\det(zI - \\Phi)` and :math:`b(z) = \\det(zI - \\Phi + \\Gamma K) - a(z)`
    (so that :math:`L = b/a`), :math:`L` is real on the unit circle where
    :math:`a(z) \\bar b(z) - \\bar a(z) b(z) = 0`; using :math:`\\bar z = 1/z` this is
    :math:`p(z) = a(z)\\, z^n b(1/z) - z^n a(1/z)\\, b(z) = 0`.  The roots of ``p`` on the unit
    circle complement the grid search (they cannot be missed between grid points).  The
    roots of ``p`` are ill-conditioned when the open-loop poles cluster near :math:`z = 1`
    (slow sampling of slow modes), so roots within 1e-3 of the circle are only seeds: the
    caller refines them on the circle.
    """
    a = np.poly(phi)
    b = np.poly(phi - gamma @ k) - a
    p = np.polysub(np.polymul(a, b[::-1]), np.polymul(a[::-1], b))
    if not np.any(p):
        return []
    p = np.trim_zeros(p / np.max(np.abs(p)), "f")
    if p.size < 2:
        return []
    roots = np.roots(p)
    on_circle = roots[np.abs(np.abs(roots) - 1.0) < 1e-3]
    return sorted({float(abs(np.angle(z))) for z in on_circle})


def loop_margins(Phi: np.ndarray, Gamma: np.ndarray, K: np.ndarray, Ts: float) -> Margins:
    """Gain, phase and disk margins of the state-feedback loop broken at the input.

    Parameters
    ----------
    Phi : array_like, shape (n, n)
    Gamma : array_like, shape (n, 1)
    K : array_like, shape (1, n) or (n,)
        Gain of ``u = -K x``; ``Phi - Gamma K`` must be stable.
    Ts : float
        Sample period [s] (only to express frequencies in Hz).

    Returns
    -------
    Margins

    Notes
    -----
    *Gain interval (exact).*  The loop is rank one, so with a gain factor
    :math:`k` the characteristic polynomial is :math:`a(z) + k\\, b(z)`,
    :math:`a = \\det(zI - \\Phi)`, :math:`b = a L`.  A root crosses the unit
    circle only at a :math:`z = e^{j\\omega}` where :math:`k = -1/L(z)` is real
    and positive, i.e. where the phase of :math:`L` is 180 deg, or at
    :math:`z = 1` when :math:`a(1) = 0` (:math:`k = 0`).  Those frequencies are
    bracketed by sign changes of :math:`\\sin\\angle L(e^{j\\omega})` on a dense
    grid (including :math:`z = \\pm 1`) and refined with Brent's method; the
    candidate gains :math:`-1/L` split :math:`(0, \\infty)` into intervals with
    a constant number of unstable roots, and the one containing :math:`k = 1`
    is returned.  No gain sweep is involved.

    *Phase margin.*  Unit-gain crossings are bracketed by sign changes of
    :math:`\\log|L|` on the same grid and refined with Brent's method.

    *Disk margin.*  :math:`\\max_\\omega |(1 - L)/(2(1 + L))|` is located on the
    grid and refined with a bounded scalar maximization.
    """
    phi = _matrix("Phi", Phi, (None, None))
    n = phi.shape[0]
    gamma = _matrix("Gamma", Gamma, (n, 1))
    k = _matrix("K", K, (1, n))
    ts = float(Ts)
    poles_cl = np.linalg.eigvals(phi - gamma @ k)
    rho1 = float(np.max(np.abs(poles_cl)))
    if not rho1 < 1.0:
        raise DesignError(f"margins: the closed loop is not stable (largest |z| = {rho1:.6g})")
    poles_ol = np.linalg.eigvals(phi)

    w = _frequency_grid()
    L = _loop_response_eig(w, poles_cl, poles_ol)

    def loop_at(x: float) -> complex:
        return complex(_loop_response_eig(np.array([x]), poles_cl, poles_ol)[0])

    # --- gain interval: frequencies where L is real and negative
    def sin_phase(x: float) -> float:
        v = loop_at(x)
        return v.imag / abs(v) if np.isfinite(v) and v != 0 else 0.0

    with np.errstate(invalid="ignore", divide="ignore"):
        sp = np.where(np.isfinite(L) & (L != 0), L.imag / np.abs(L), np.nan)
    seeds = []
    for w0 in _real_loop_frequencies(phi, gamma, k):
        lo, hi = max(w0 * (1 - 1e-2), 1e-9), min(w0 * (1 + 1e-2), math.pi)
        if hi > lo and sin_phase(lo) * sin_phase(hi) < 0.0:
            seeds.append(_root_near(sin_phase, lo, hi))
    candidates = [0.0]
    for x in _refine_roots(sin_phase, w, sp) + seeds + [0.0, math.pi]:
        v = loop_at(x)
        if not np.isfinite(v):
            continue  # a pole of L on the unit circle: k = 0, already a candidate
        if v.real < 0.0 and abs(v.imag) <= 1e-6 * abs(v):
            candidates.append(-1.0 / v.real)
    candidates = sorted(c for c in candidates if c >= 0.0)
    below = [c for c in candidates if c < 1.0]
    above = [c for c in candidates if c > 1.0]
    gain_min = max(below) if below else 0.0
    gain_max = min(above) if above else math.inf

    # --- phase margin: unit-gain crossings
    def log_mag(x: float) -> float:
        return math.log(abs(loop_at(x)))

    with np.errstate(divide="ignore"):
        lm = np.log(np.abs(L))
    best_pm, best_w = math.inf, None
    for x in _refine_roots(log_mag, w, lm):
        pm = abs(math.degrees(cmath.phase(-loop_at(x))))
        if pm < best_pm:
            best_pm, best_w = pm, x
    crossover_hz = None if best_w is None else best_w / (2.0 * math.pi * ts)

    # --- symmetric disk margin
    def half_s_minus_t(v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=complex)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.abs((1.0 - v) / (2.0 * (1.0 + v)))
        return np.where(np.isinf(v), 0.5, out)  # L -> inf: (S - T)/2 -> -1/2

    m = half_s_minus_t(L)
    i = int(np.nanargmax(m))
    peak = float(m[i])
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, len(w) - 1)]
    if hi > lo:
        _, best = golden_max(lambda x: float(half_s_minus_t(np.array([loop_at(x)]))[0]),
                             float(lo), float(hi), xtol=1e-13)
        peak = max(peak, best)
    # the endpoints z = 1 and z = -1
    for x in (0.0, math.pi):
        peak = max(peak, float(half_s_minus_t(np.array([loop_at(x)]))[0]))
    alpha = 1.0 / peak if peak > 0 else math.inf
    if alpha >= 2.0:
        dg_min, dg_max = 0.0, math.inf
    else:
        dg_min = (1.0 - alpha / 2.0) / (1.0 + alpha / 2.0)
        dg_max = (1.0 + alpha / 2.0) / (1.0 - alpha / 2.0)
    disk_phase = math.degrees(2.0 * math.atan(alpha / 2.0))

    return Margins(
        gain_min=float(gain_min),
        gain_max=float(gain_max),
        phase_deg=float(best_pm),
        phase_crossover_hz=crossover_hz,
        disk_alpha=float(alpha),
        disk_gain_min=float(dg_min),
        disk_gain_max=float(dg_max),
        disk_phase_deg=float(disk_phase),
    )


# --------------------------------------------------------------------------- design


@dataclass(frozen=True, eq=False)
class Design:
    """A balance and position controller.

    ``eq=False``: fields are arrays; compare them with ``numpy.allclose``.

    Attributes
    ----------
    Ts : float
        Sample period [s].
    Phi : ndarray, shape (4, 4)
    Gamma : ndarray, shape (4, 1)
        ZOH model, input [V].
    H : ndarray, shape (4,)
        Output row, ``y = H x = gamma``.
    K : ndarray, shape (4,)
        State gain [V/rad, V/rad, V/(rad/s), V/(rad/s)].
    Ki : float or None
        Integral gain [V/(rad sample)]; ``None`` without integral action.
    Nx : ndarray, shape (4,)
        State feedforward [per rad of set-point].
    Nu : float
        Input feedforward [V/rad].
    integral : bool
    poles : ndarray of complex, shape (5,) or (4,)
        Closed-loop poles, slowest first: eigenvalues of
        :math:`\\Phi_e - \\Gamma_e K_e` (integral) or :math:`\\Phi - \\Gamma K`.
    pole_info : tuple of PoleInfo
        Continuous equivalents of ``poles``, same order.
    margins : Margins
    weights : Weights
    dare_residual : float
        Relative residual of the DARE that was solved.
    Phi_e : ndarray, shape (5, 5) or None
    Gamma_e : ndarray, shape (5, 1) or None
        Augmented model (``None`` for the nominal design).
    cost : str
        What ``weights`` weigh (:data:`COSTS`): ``"discrete"``, the sum over samples, or
        ``"continuous"``, the integral over time mapped exactly to the sampled-data cost
        (module docstring).
    sampled : SampledCost or None
        The discrete problem solved for ``"continuous"``: ``Q`` on ``[x_I, x]`` (or ``x``),
        ``N``, ``R`` and the model ``Phi_e``/``Gamma_e`` (or ``Phi``/``Gamma``) it
        weighs; ``None`` for ``"discrete"`` (the weights themselves).
    """

    Ts: float
    Phi: np.ndarray
    Gamma: np.ndarray
    H: np.ndarray
    K: np.ndarray
    Ki: float | None
    Nx: np.ndarray
    Nu: float
    integral: bool
    poles: np.ndarray
    pole_info: tuple[PoleInfo, ...]
    margins: Margins
    weights: Weights
    dare_residual: float
    Phi_e: np.ndarray | None
    Gamma_e: np.ndarray | None
    cost: str = "discrete"
    sampled: SampledCost | None = None

    @property
    def Ki_continuous(self) -> float | None:  # noqa: N802 - the gain's name
        """The integral gain per unit of the integral :math:`z = T_s x_I` [V/(rad s)]:
        ``Ki / Ts`` (``None`` without integral action)."""
        return None if self.Ki is None else self.Ki / self.Ts


def _readonly(a: np.ndarray | None) -> np.ndarray | None:
    if a is None:
        return None
    a = np.array(a)
    a.setflags(write=False)
    return a


def design_lqr(
    A: np.ndarray, B: np.ndarray, *, Ts: float, weights: Weights, integral: bool = True,
    cost: str = "discrete",
) -> Design:
    """Discretize the robot model and design the LQR balance and position controller.

    Parameters
    ----------
    A : array_like, shape (4, 4)
        Continuous state matrix, state ``[gamma, theta, gamma_dot, theta_dot]``.
    B : array_like, shape (4, 1) or (4,)
        Continuous input matrix, input the armature voltage [V].
    Ts : float
        Sample period [s] (the handout uses 0.01 s).
    weights : Weights
        ``weights.qi`` must be a number when ``integral`` is true.
    integral : bool
        Integral action on the position error (handout's robust tracking).
    cost : {"discrete", "continuous"}
        What the weights weigh: the sum over samples :math:`\\sum_k x^T Q x + q_I x_I^2 +
        R u^2` (the default; unchanged to the last bit by the other choice's existence) or
        the integral over time :math:`\\int x^T Q x + q_I \\hat z^2 + R u^2 dt`,
        :math:`\\hat z = T_s x_I`, evaluated exactly on the sampled-data loop (module
        docstring); ``Ki`` is per unit of the sum either way.

    Returns
    -------
    Design

    Raises
    ------
    InputError
        Mis-shaped or non-finite ``A``/``B``, bad ``Ts``, ``cost`` not one of
        :data:`COSTS`.
    DesignError
        Inconsistent weights, or the LQR problem has no stabilizing solution.
    """
    if cost not in COSTS:
        raise InputError(f"cost: expected one of {', '.join(COSTS)}, got {cost!r}")
    a = np.array(A, dtype=float) if not isinstance(A, np.ndarray) else A
    if np.shape(a) != (_N_STATES, _N_STATES):
        raise InputError(f"A: expected shape (4, 4), got shape {np.shape(a)}")
    b = np.array(B, dtype=float) if not isinstance(B, np.ndarray) else B
    if np.shape(b) not in ((_N_STATES, 1), (_N_STATES,)):
        raise InputError(
            f"B: expected shape (4, 1) to match A with shape (4, 4), got shape {np.shape(b)}"
        )
    if len(weights.q) not in (_N_STATES, _N_STATES ** 2):
        raise DesignError(f"weights.q: expected 4 or 16 entries, got {len(weights.q)}")
    if integral and weights.qi is None:
        raise DesignError("weights.qi: the integral design needs a weight on x_I, got None")
    if not integral and weights.qi is not None:
        raise DesignError("weights.qi: must be None for a design without integral action")

    # exact ZOH, the batched (scipy-free) expm of the sweep; discretize.zoh checks Ts
    ts = _check_ts(Ts)
    a = _as_real_matrix("A", a)
    b = _as_real_matrix("B", b, vector_as_column=True)
    phi_b, gamma_b = zoh_batch(a, b, [ts])
    d = Discrete(Phi=phi_b[0], Gamma=gamma_b[0], Ts=ts)
    phi, gamma = np.array(d.Phi), np.array(d.Gamma)
    h = np.array([[1.0, 0.0, 0.0, 0.0]])
    nx, nu = feedforward(phi, gamma, h)
    q = weights.Q
    r = np.array([[float(weights.r)]])

    sampled: SampledCost | None = None
    if cost == "continuous":
        sampled = _continuous_cost(a, b, phi, gamma, h, q, float(weights.r),
                                   None if weights.qi is None else float(weights.qi), ts)

    if integral:
        phi_e, gamma_e = augment(phi, gamma, h)
        if sampled is None:
            q_e = np.zeros((_N_STATES + 1, _N_STATES + 1))
            q_e[0, 0] = float(weights.qi)
            q_e[1:, 1:] = q
            sol = dlqr(phi_e, gamma_e, q_e, r)
        else:
            sol = dlqr(phi_e, gamma_e, sampled.Q, sampled.R, sampled.N)
        k_row = sol.K[0]
        ki: float | None = float(k_row[0])
        k = k_row[1:].copy()
        margins = loop_margins(phi_e, gamma_e, sol.K, d.Ts)
    else:
        phi_e = gamma_e = None
        sol = (dlqr(phi, gamma, q, r) if sampled is None
               else dlqr(phi, gamma, sampled.Q, sampled.R, sampled.N))
        ki = None
        k = sol.K[0].copy()
        margins = loop_margins(phi, gamma, sol.K, d.Ts)

    poles = _sort_poles(sol.poles)
    return Design(
        Ts=d.Ts,
        Phi=_readonly(phi),
        Gamma=_readonly(gamma),
        H=_readonly(h[0]),
        K=_readonly(k),
        Ki=ki,
        Nx=_readonly(nx),
        Nu=nu,
        integral=bool(integral),
        poles=_readonly(poles),
        pole_info=pole_info(poles, d.Ts),
        margins=margins,
        weights=weights,
        dare_residual=sol.residual,
        Phi_e=_readonly(phi_e),
        Gamma_e=_readonly(gamma_e),
        cost=cost,
        sampled=sampled,
    )


def _continuous_cost(a: np.ndarray, b: np.ndarray, phi: np.ndarray, gamma: np.ndarray,
                     h: np.ndarray, q: np.ndarray, r: float, qi: float | None,
                     ts: float) -> SampledCost:
    """The discrete problem equivalent to the continuous weights (module docstring): Van
    Loan's ``Q_d``, ``N_d``, ``R_d`` of the plant and, with integral action (``qi`` a
    number), ``q_I T_s^3`` on the firmware's held integral ``T_s x_I``, on the augmented
    model (``Phi``/``Gamma`` from the design's own ZOH, so that the model the DLQR weighs
    is the one every other stage uses, bit for bit)."""
    vl = sampled_cost(a, b, q, r, ts)
    if qi is None:
        return SampledCost(Phi=phi, Gamma=gamma, Q=vl.Q, N=vl.N, R=vl.R)
    phi_e, gamma_e = augment(phi, gamma, h)
    q_e = np.zeros((_N_STATES + 1, _N_STATES + 1))
    q_e[0, 0] = qi * ts ** 3  # int over the sample of qi (Ts x_I[k])^2 dt
    q_e[1:, 1:] = vl.Q
    n_e = np.vstack([np.zeros((1, 1)), vl.N])
    return SampledCost(Phi=phi_e, Gamma=gamma_e, Q=q_e, N=n_e, R=vl.R)


# --------------------------------------------------------------------------- output


def _json_float(x: float | None) -> float | None:
    """A JSON-safe float: ``inf``/``nan`` (not valid JSON) become ``None``, ``-0.0`` is ``0.0``."""
    if x is None:
        return None
    x = float(x) + 0.0
    return x if math.isfinite(x) else None


def _f(x: float) -> float:
    """A finite float for JSON, ``-0.0`` normalized to ``0.0``."""
    return float(x) + 0.0


def _rows(a: np.ndarray) -> list:
    return (np.asarray(a, dtype=float) + 0.0).tolist()


def _num(x: float | None, spec: str = ".6g") -> str:
    if x is None:
        return "n/a"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if x == 0:
        x = 0.0  # no "-0"
    return format(x, spec)


def _clean(x: float) -> float:
    """Round-off below 1e-12 to 0 so that exact structural zeros print the same everywhere."""
    return 0.0 if abs(float(x)) < 1e-12 else float(x)


def _fmt_z(z: complex) -> str:
    z = complex(z)
    sign = "-" if z.imag < 0 else "+"
    return f"{_num(z.real, '.6f')} {sign} {_num(abs(z.imag), '.6f')}j"


def _residual(x: float) -> str:
    """Round-off level residuals print as a bound: the digits differ between BLAS builds."""
    return "< 1e-10" if x < 1e-10 else _num(x, ".2e")


def _db(k: float) -> str:
    if k <= 0.0:
        return "-inf"
    if math.isinf(k):
        return "inf"
    return _num(20.0 * math.log10(k), "+.2f")
