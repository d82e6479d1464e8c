"""Batched numerics for many designs at once: DARE, gains, poles, margins, step responses.

Every function takes a leading batch axis ``N`` (one design is a batch of one) and has no
Python loop over designs; the loops that remain run over iterations of an algorithm
(doubling steps, bisection steps) or over the few distinct sample times / filters.

* :func:`sampled_cost` -- Van Loan's exact sampled-data (ZOH) cost of continuous-time
  weights, for a batch of weight matrices and sample times in one :func:`expm`.
* :func:`remove_cross` -- a cross-weighted LQR problem turned into one without the cross
  term (the DARE of :func:`dare` then applies unchanged).
* :func:`dare` -- the stabilizing DARE solution by the structured doubling algorithm (SDA),
  checked in the tests against :func:`scipy.linalg.solve_discrete_are` and by its residual.
* :func:`dlqr` -- gains, closed-loop poles and relative residuals.
* :func:`loop_from_poles` -- :math:`L(e^{j\\omega})` of a rank-one loop from its closed- and
  open-loop eigenvalues, :math:`1 + L(z) = \\det(zI - A_{cl}) / \\det(zI - A_{ol})`.
* :func:`margins` -- gain interval, phase margin (with its crossover) and symmetric disk
  margin, the same definitions as :func:`balbot_cli.design.lqr.loop_margins`; on request the
  peak sensitivity ``max |S|`` (:func:`balbot_cli.design.readiness.peak_sensitivity`).
* :func:`golden_max` -- golden-section maxima of many brackets at once, for a fixed number of
  steps or to a tolerance; the package's only golden section (the scalar
  :func:`balbot_cli.design.lqr.golden_max` is its batch of one).
* :func:`implemented_basis` / :func:`implemented_gains` -- the implemented loop
  (:func:`balbot_cli.design.loop.implemented_loop`, with its latency) for a batch of gains: its
  ``Phi`` and ``Gamma`` do not depend on the gains and its gain row is linear in
  ``[Ki, K]``.
* :func:`step_responses` -- the linear closed loop from many initial states at once, by
  doubling the simulated horizon with matrix powers; :func:`output_responses` -- a few
  outputs of it, blocked so that the states are only formed every few dozen samples;
  :func:`case_outputs` -- the same with its own outputs for each initial state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import DesignError

__all__ = ["expm", "zoh", "sampled_cost", "remove_cross", "dare", "BatchLQR", "dlqr",
           "lqr_from_dare", "loop_from_poles", "BatchMargins", "margins", "loop_grid",
           "frequency_grid", "golden_max", "step_responses", "output_responses", "case_outputs"]


# --------------------------------------------------------------------------- ZOH
# Higham (2005), "The scaling and squaring method for the matrix exponential revisited":
# the [13/13] Pade approximant is accurate to double precision for ||A||_1 <= theta_13.
_THETA13 = 5.371920351148152
_PADE13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
           129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
           40840800.0, 960960.0, 16380.0, 182.0, 1.0)


def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponentials of a batch (N, n, n) by scaling and squaring with the [13/13]
    Pade approximant (Higham 2005, Algorithm 2.3 with m = 13 throughout).

    Each matrix is scaled by :math:`2^{-s}`, :math:`s = \\max(0, \\lceil\\log_2
    (\\|M\\|_1/\\theta_{13})\\rceil)`, and the approximant squared ``s`` times; no scipy
    (its import is a large part of a single `balbot design`).  Checked against
    :func:`scipy.linalg.expm` in the tests.
    """
    M = np.asarray(M, float)
    n = M.shape[-1]
    norm = np.abs(M).sum(axis=-2).max(axis=-1)
    with np.errstate(divide="ignore"):
        s = np.maximum(0, np.ceil(np.log2(norm / _THETA13))).astype(int)
    A = M * (2.0 ** -s)[:, None, None]
    b = _PADE13
    eye = np.eye(n)
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2) + b[7] * A6 + b[5] * A4 + b[3] * A2
             + b[1] * eye)
    V = A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * eye
    R = np.linalg.solve(V - U, V + U)
    for k in range(int(s.max(initial=0))):
        sel = s > k
        R[sel] = R[sel] @ R[sel]
    # exact structure: M e_j = 0 implies exp(M) e_j = e_j (a pure integrator's column stays
    # exactly [.., 1, ..], as the robot's gamma, so that Nx = e_1, Nu = 0 come out exactly)
    zero_cols = ~np.any(M != 0.0, axis=-2)  # (N, n)
    if zero_cols.any():
        d, j = np.nonzero(zero_cols)
        R[d, :, j] = eye[j]
    return R


def zoh(A: np.ndarray, B: np.ndarray, Ts) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH ``Phi`` (T, n, n), ``Gamma`` (T, n, m) for sample times ``Ts`` (T,).

    The block identity of :func:`balbot_cli.design.discretize.zoh`,
    :math:`\\exp([[A, B], [0, 0]] T_s) = [[\\Phi, \\Gamma], [0, I]]`, for all ``Ts`` in
    one batched :func:`expm`.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float).reshape(A.shape[0], -1)
    ts = np.atleast_1d(np.asarray(Ts, float))
    n, m = B.shape
    big = np.zeros((ts.size, n + m, n + m))
    big[:, :n, :n] = A
    big[:, :n, n:] = B
    e = expm(big * ts[:, None, None])
    return e[:, :n, :n], e[:, :n, n:]


def sampled_cost(A: np.ndarray, B: np.ndarray, W: np.ndarray, Ts) -> tuple[np.ndarray,
                                                                            np.ndarray,
                                                                            np.ndarray]:
    """Exact ZOH model and sampled-data cost of continuous-time weights (Van Loan 1978).

    For :math:`\\dot x = A x + B u` with :math:`u` held over a sample,
    :math:`x(t_k + \\tau) = \\Phi(\\tau) x_k + \\Gamma(\\tau) u_k`, and the cost over one
    sample of the continuous weight :math:`W = [[Q_c, N_c], [N_c^T, R_c]]` on
    :math:`[x; u]` is

    .. math::

        \\int_0^{T_s} \\begin{bmatrix} x \\\\ u \\end{bmatrix}^T W
        \\begin{bmatrix} x \\\\ u \\end{bmatrix} dt
        = \\begin{bmatrix} x_k \\\\ u_k \\end{bmatrix}^T M
        \\begin{bmatrix} x_k \\\\ u_k \\end{bmatrix}, \\qquad
        M = \\int_0^{T_s} e^{F^T \\tau} W e^{F \\tau} d\\tau, \\quad
        F = \\begin{bmatrix} A & B \\\\ 0 & 0 \\end{bmatrix} .

    Van Loan: :math:`\\exp(\\begin{bmatrix} -F^T & W \\\\ 0 & F \\end{bmatrix} T_s)
    = \\begin{bmatrix} E_{11} & E_{12} \\\\ 0 & E_{22} \\end{bmatrix}` with
    :math:`E_{22} = e^{F T_s} = [[\\Phi, \\Gamma], [0, I]]` and :math:`M = E_{22}^T E_{12}`.
    ``W`` enters linearly, so it is scaled to unit norm in the exponential (the block's norm
    is then that of ``F``) and the result scaled back.

    ``A`` (n, n), ``B`` (n, m) shared; ``W`` (N, n+m, n+m) symmetric and ``Ts`` (N,) (or
    one of them shared: they broadcast).  Returns ``Phi`` (N, n, n), ``Gamma`` (N, n, m)
    and ``M`` (N, n+m, n+m), symmetrized: ``M[:, :n, :n]`` is :math:`Q_d`,
    ``M[:, :n, n:]`` :math:`N_d`, ``M[:, n:, n:]`` :math:`R_d`.  Checked in the tests
    against numerical quadrature and the closed form of a scalar system.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float).reshape(A.shape[0], -1)
    n, m = B.shape
    k = n + m
    W = np.asarray(W, float)
    if W.ndim == 2:
        W = W[None]
    ts = np.atleast_1d(np.asarray(Ts, float))
    N = max(W.shape[0], ts.size)
    W = np.broadcast_to(W, (N, k, k))
    ts = np.broadcast_to(ts, (N,))
    scale = np.abs(W).sum(axis=-2).max(axis=-1)  # the 1-norm of each W
    scale = np.where(scale > 0.0, scale, 1.0)
    F = np.zeros((k, k))
    F[:n, :n] = A
    F[:n, n:] = B
    big = np.zeros((N, 2 * k, 2 * k))
    big[:, :k, :k] = -F.T
    big[:, :k, k:] = W / scale[:, None, None]
    big[:, k:, k:] = F
    e = expm(big * ts[:, None, None])
    e22, e12 = e[:, k:, k:], e[:, :k, k:]
    M = np.swapaxes(e22, -1, -2) @ e12 * scale[:, None, None]
    M = (M + np.swapaxes(M, -1, -2)) / 2.0
    return e22[:, :n, :n], e22[:, :n, n:], M


def remove_cross(A: np.ndarray, B: np.ndarray, Q: np.ndarray, N: np.ndarray,
                 R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An LQR problem with the cross term :math:`2 x^T N u` as one without it.

    With :math:`u = -R^{-1} N^T x + v`,
    :math:`x^T Q x + 2 x^T N u + u^T R u = x^T \\tilde Q x + v^T R v` and
    :math:`x[k+1] = \\tilde A x[k] + B v[k]`, where

    .. math::

        \\tilde A = A - B R^{-1} N^T, \\qquad \\tilde Q = Q - N R^{-1} N^T,

    so the DARE of :math:`(\\tilde A, B, \\tilde Q, R)` (:func:`dare`) gives the optimal
    gain :math:`K = \\tilde K + R^{-1} N^T`, :math:`\\tilde K` that problem's gain; the
    closed loop :math:`\\tilde A - B \\tilde K = A - B K` is the same.  Batched: ``Q``
    (N, n, n), ``N`` (N, n, m), ``R`` (N, m, m); ``A`` (n, n) and ``B`` (n, m) shared or
    batched.  Returns ``(A_tilde, Q_tilde, K0)``, ``K0 = R^{-1} N^T`` (N, m, n).
    """
    Q = np.asarray(Q, float)
    N = np.asarray(N, float)
    R = np.asarray(R, float)
    k0 = np.linalg.solve(R, np.swapaxes(N, -1, -2))
    a_t = np.asarray(A, float) - np.asarray(B, float) @ k0
    q_t = Q - N @ k0
    q_t = (q_t + np.swapaxes(q_t, -1, -2)) / 2.0
    return a_t, q_t, k0


# --------------------------------------------------------------------------- DARE
def dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, *, max_iter: int = 64,
         tol: float = 1e-15, strict: bool = True):
    """Stabilizing solutions ``X`` (N, n, n) of the DARE for a batch of problems.

    .. math::

        A^T X A - X - A^T X B (R + B^T X B)^{-1} B^T X A + Q = 0 .

    Structured doubling (SDA, Chu, Fan, Lin & Wang 2004): with :math:`A_0 = A`,
    :math:`G_0 = B R^{-1} B^T`, :math:`H_0 = Q` and :math:`W_k = I + G_k H_k`,

    .. math::

        A_{k+1} = A_k W_k^{-1} A_k, \\quad G_{k+1} = G_k + A_k W_k^{-1} G_k A_k^T, \\quad
        H_{k+1} = H_k + A_k^T H_k W_k^{-1} A_k,

    and :math:`H_k \\to X` quadratically (the error falls like
    :math:`\\rho(A_{cl})^{2^{k+1}}`).  ``A``, ``B`` broadcast against ``Q`` (N, n, n) and
    ``R`` (N, m, m).

    Returns ``X``; with ``strict=False`` ``(X, converged)``, ``converged`` (N,) bool.

    Raises
    ------
    DesignError
        (``strict``) When some problem has not converged after ``max_iter`` doublings (no
        stabilizing solution: a closed-loop pole would sit on the unit circle).
    """
    Q = np.asarray(Q, float)
    R = np.asarray(R, float)
    N, n = Q.shape[0], Q.shape[-1]
    a = np.broadcast_to(np.asarray(A, float), (N, n, n)).copy()
    b = np.broadcast_to(np.asarray(B, float), (N, n, R.shape[-1]))
    g = b @ np.linalg.solve(R, np.swapaxes(b, -1, -2))
    h = Q.copy()
    eye = np.eye(n)
    active = np.arange(N)
    for _ in range(max_iter):
        ak, gk, hk = a[active], g[active], h[active]
        sol = np.linalg.solve(eye + gk @ hk, np.concatenate([ak, gk], axis=-1))
        w_a, w_g = sol[..., :n], sol[..., n:]
        at = np.swapaxes(ak, -1, -2)
        h_new = hk + at @ hk @ w_a
        h_new = (h_new + np.swapaxes(h_new, -1, -2)) / 2.0
        g_new = gk + ak @ w_g @ at
        a[active] = ak @ w_a
        g[active] = (g_new + np.swapaxes(g_new, -1, -2)) / 2.0
        change = (np.linalg.norm(h_new - hk, axis=(-2, -1))
                  / np.maximum(1.0, np.linalg.norm(h_new, axis=(-2, -1))))
        h[active] = h_new
        active = active[~(change <= tol)]
        if active.size == 0:
            break
    if not strict:
        converged = np.ones(N, bool)
        converged[active] = False
        return h, converged
    if active.size == 0:
        return h
    raise DesignError(f"the discrete Riccati equation did not converge for {active.size} of"
                      f" {N} weight sets (no stabilizing solution)")


@dataclass(frozen=True, eq=False)
class BatchLQR:
    """Gains ``K`` (N, m, n), DARE solutions ``S``, closed-loop ``poles`` (N, n) and the
    relative residuals ``residual`` (N,) (:math:`\\|\\mathcal R(S)\\|_F / \\max(1, \\|S\\|_F)`)."""

    K: np.ndarray
    S: np.ndarray
    poles: np.ndarray
    residual: np.ndarray


def dlqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> BatchLQR:
    """Discrete LQR for a batch of weight sets (``A``, ``B`` shared or batched)."""
    Q = np.asarray(Q, float)
    R = np.asarray(R, float)
    N, n = Q.shape[0], Q.shape[-1]
    a = np.broadcast_to(np.asarray(A, float), (N, n, n))
    b = np.broadcast_to(np.asarray(B, float), (N, n, R.shape[-1]))
    return lqr_from_dare(a, b, Q, R, dare(a, b, Q, R))


def lqr_from_dare(A, B, Q, R, S) -> BatchLQR:
    """Gains, poles and residuals from DARE solutions ``S`` (N, n, n)."""
    Q = np.asarray(Q, float)
    R = np.asarray(R, float)
    N, n = Q.shape[0], Q.shape[-1]
    a = np.broadcast_to(np.asarray(A, float), (N, n, n))
    b = np.broadcast_to(np.asarray(B, float), (N, n, R.shape[-1]))
    s = S
    bt = np.swapaxes(b, -1, -2)
    at = np.swapaxes(a, -1, -2)
    gsg = R + bt @ s @ b
    k = np.linalg.solve(gsg, bt @ s @ a)
    res = at @ s @ a - s - at @ s @ b @ k + Q
    residual = (np.linalg.norm(res, axis=(-2, -1))
                / np.maximum(1.0, np.linalg.norm(s, axis=(-2, -1))))
    a_cl = a - b @ k
    finite = np.all(np.isfinite(a_cl), axis=(-2, -1))
    if finite.all():
        poles = np.linalg.eigvals(a_cl)
    else:  # a Riccati solution that overflowed: NaN poles (not stable), never a LinAlgError
        poles = np.full(a_cl.shape[:-1], np.nan, dtype=complex)
        if finite.any():
            poles[finite] = np.linalg.eigvals(a_cl[finite])
    return BatchLQR(K=k, S=s, poles=poles, residual=residual)


# --------------------------------------------------------------------------- margins
def frequency_grid(points: int = 300) -> np.ndarray:
    """(0, pi] rad/sample: geometric near 0 (where the loop has its poles) plus uniform.

    Coarse on purpose: the grid only brackets the crossings, which are then bisected to
    round-off on the exact response (4.5 % spacing: two crossings of a smooth LQR loop are
    farther apart than that).
    """
    w = np.sort(np.concatenate([np.geomspace(1e-5, np.pi, points),
                                np.linspace(0.0, np.pi, points // 4 + 1)[1:]]))
    return w[np.concatenate([[True], np.diff(w) > 0])]  # (np.unique would import numpy.ma)


def _char(z: np.ndarray, poles: np.ndarray) -> np.ndarray:
    """``prod_i (z - p_i)``: (N, W) for poles (N, n) and z (W,) or (N, W)."""
    out = z - poles[:, :1]
    tmp = np.empty_like(out)
    for i in range(1, poles.shape[-1]):
        np.subtract(z, poles[:, i:i + 1], out=tmp)
        out *= tmp
    return out


def loop_from_poles(w: np.ndarray, poles_cl: np.ndarray, poles_ol: np.ndarray) -> np.ndarray:
    """``L(e^{jw})`` (N, W) of rank-one loops from their eigenvalues.

    For :math:`L(z) = K (zI - \\Phi)^{-1}\\Gamma`,
    :math:`\\det(zI - \\Phi + \\Gamma K) = \\det(zI - \\Phi)\\,(1 + L(z))` (matrix
    determinant lemma), so :math:`L = \\prod(z - \\lambda^{cl}_i) / \\prod(z - \\lambda^{ol}_i)
    - 1`.  ``w`` is (W,) shared or (N, W); ``poles_ol`` (n,) shared or (N, n); ``inf``
    where ``z`` is an open-loop pole.
    """
    w = np.asarray(w, float)
    z = np.exp(1j * w)
    if z.ndim == 1:
        z = z[None, :]
    poles_ol = np.asarray(poles_ol, complex)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        den = _char(z, poles_ol[None, :] if poles_ol.ndim == 1 else poles_ol)
        out = _char(z, poles_cl) / den - 1.0
    return np.where(np.isfinite(out), out, complex(math.inf, 0.0))


_MARGIN_CHUNK = 500


@dataclass(frozen=True, eq=False)
class BatchMargins:
    """Margins of N loops, arrays (N,), the fields of :class:`balbot_cli.design.lqr.Margins`
    (``phase_crossover_hz`` NaN where there is no unit-gain crossing), and the peak
    ``|S|`` when :func:`margins` was asked for it (else ``None``)."""

    gain_min: np.ndarray
    gain_max: np.ndarray
    phase_deg: np.ndarray
    phase_crossover_hz: np.ndarray
    disk_alpha: np.ndarray
    peak_sensitivity: np.ndarray | None = None


def _illinois(fun, rows: np.ndarray, lo: np.ndarray, hi: np.ndarray, iters: int = 14):
    """Vectorized Illinois (modified regula falsi) roots of ``fun(rows, w)`` on brackets
    ``[lo, hi]`` with a sign change: the iterate of smallest ``|fun|`` after ``iters`` steps.

    The bracket is kept; a step falling outside it (or a flat secant) bisects instead.  On a
    smooth function the error goes as ``e**1.44`` per evaluation, so from the grid's 4.5 %
    brackets 14 steps reach round-off (against 40 for bisection).
    """
    a, b = lo.astype(float), hi.astype(float)
    fa, fb = fun(rows, a), fun(rows, b)
    best_x = np.where(np.abs(fb) < np.abs(fa), b, a)
    best_f = np.minimum(np.abs(fa), np.abs(fb))
    for _ in range(iters):
        with np.errstate(divide="ignore", invalid="ignore"):
            c = b - fb * (b - a) / (fb - fa)
        inside = (c > np.minimum(a, b)) & (c < np.maximum(a, b))
        c = np.where(inside, c, 0.5 * (a + b))
        fc = fun(rows, c)
        better = np.abs(fc) < best_f
        best_x = np.where(better, c, best_x)
        best_f = np.where(better, np.abs(fc), best_f)
        flip = np.signbit(fc) != np.signbit(fb)  # the root lies between b and c
        a = np.where(flip, b, a)
        fa = np.where(flip, fb, 0.5 * fa)
        b, fb = c, fc
    return best_x


def golden_max(fun, lo, hi, *, iters: int | None = 32, xtol: float | None = None):
    """Golden-section maxima of ``fun`` on the brackets ``[lo, hi]`` (N,): ``(x, fun(x))``.

    The one golden section of balbot, batched; :func:`balbot_cli.design.lqr.golden_max` is
    its batch of one.  ``fun`` maps the arguments (N,) to the values (N,), one per bracket.
    Each step keeps ``[a, d]`` if ``f(c) > f(d)`` else ``[c, b]`` and makes one new
    evaluation; the endpoints are never evaluated.  Returned per row: the better of the two
    interior points (NaN values are passed over: the value is ``fmax(f(c), f(d))``; a tie
    gives ``d``).  It converges to a local maximum (the global one for a unimodal ``fun``).

    When to stop, per caller's accuracy:

    * ``iters`` steps (``xtol=None``; the default 32 steps shrink the bracket by
      0.618**32 ~ 2e-7 in the argument, ~1e-14 in the value of a smooth maximum, whose
      error is quadratic), every row alike;
    * with ``xtol``, each row once its bracket is no wider than ``xtol`` or round-off has
      merged its interior points (a stopped row is frozen; the loop ends when every row has
      stopped, or after ``iters`` steps unless ``iters`` is ``None``).
    """
    if iters is None and xtol is None:
        raise ValueError("golden_max: give iters or xtol (else it never stops)")
    invphi = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = np.array(lo, dtype=float), np.array(hi, dtype=float)
    c, d = b - invphi * (b - a), a + invphi * (b - a)
    fc, fd = fun(c), fun(d)
    active = None if xtol is None else b - a > xtol
    step = 0
    while (iters is None or step < iters) and (active is None or active.any()):
        left = fc > fd  # the maximum is in [a, d]: d <- c, new c
        nb = np.where(left, d, b)
        na = np.where(left, a, c)
        new = np.where(left, nb - invphi * (nb - na), na + invphi * (nb - na))
        fn = fun(new)
        nc, nd = np.where(left, new, d), np.where(left, c, new)
        nfc, nfd = np.where(left, fn, fd), np.where(left, fc, fn)
        if active is None:
            a, b, c, d, fc, fd = na, nb, nc, nd, nfc, nfd
        else:  # stopped rows keep their points
            a, b, c, d, fc, fd = (np.where(active, n, o) for n, o in
                                  ((na, a), (nb, b), (nc, c), (nd, d), (nfc, fc), (nfd, fd)))
            active &= (b - a > xtol) & (c < d)
        step += 1
    pick_c = (fc > fd) | np.isnan(fd)
    return np.where(pick_c, c, d), np.fmax(fc, fd)


#: A local maximum of the grid is refined when it is at least this fraction of the grid's
#: largest value (two near-equal peaks: the grid's largest need not be the true one).
_RIVAL = 0.8


def _sharp_modes(poles_cl: np.ndarray, w: np.ndarray):
    """``(rows, lo, hi)``: brackets around the angle of every closed-loop mode narrower than
    the grid there (``1 - |p|`` below the local spacing, one of each conjugate pair): its
    peak can fall between grid points, below a broader one's grid value."""
    ang = np.abs(np.angle(poles_cl))
    j = np.clip(np.searchsorted(w, ang), 1, w.size - 1)
    h = w[j] - w[j - 1]
    rows, cols = np.nonzero((poles_cl.imag > 0.0) & (1.0 - np.abs(poles_cl) < h))
    a, step = ang[rows, cols], h[rows, cols]
    return rows, np.maximum(a - step, 0.0), np.minimum(a + step, math.pi)


def _maxima(squares: np.ndarray, w: np.ndarray, sharp=None):
    """``(rows, lo, hi, top)``: the brackets to refine for the per-row maximum of a positive
    function given by its squares ``squares`` (N, W) on ``w`` -- every local maximum within
    :data:`_RIVAL` of the row's largest, between its grid neighbours, and every bracket of
    ``sharp`` (:func:`_sharp_modes`) -- and the grid's largest value ``top`` (N,).  NaN
    grid values are never candidates and are ignored (``top`` NaN when a row is all NaN)."""
    v = squares
    width = v.shape[1]
    top2 = np.fmax.reduce(v, axis=1)
    floor = (_RIVAL * _RIVAL) * top2[:, None]
    cand = np.zeros(v.shape, dtype=bool)
    mid = cand[:, 1:-1]
    np.greater_equal(v[:, 1:-1], v[:, :-2], out=mid)
    mid &= v[:, 1:-1] > v[:, 2:]
    cand[:, 0] = v[:, 0] > v[:, 1]
    cand[:, -1] = v[:, -1] >= v[:, -2]
    cand &= v >= floor
    rows, cols = np.nonzero(cand)
    lo, hi = w[np.maximum(cols - 1, 0)], w[np.minimum(cols + 1, width - 1)]
    if sharp is not None:
        rows, lo, hi = (np.concatenate([a, b]) for a, b in zip((rows, lo, hi), sharp,
                                                               strict=True))
    with np.errstate(invalid="ignore"):
        return rows, lo, hi, np.sqrt(top2)


def loop_grid(Phi: np.ndarray, Gamma: np.ndarray, gains: np.ndarray, w: np.ndarray,
              M: np.ndarray | None = None) -> np.ndarray:
    """``L(e^{jw})`` (N, W) of the loops ``u = -(gains @ M) x`` around one ``Phi``, ``Gamma``.

    ``L = gains @ M (zI - Phi)^{-1} Gamma``: one (W, n, n) complex solve shared by every
    design, then one (N, k) x (k, W) product, instead of N x W characteristic-polynomial
    products.  ``M`` (k, n) is the identity when omitted (then ``gains`` is ``K`` itself).
    """
    phi = np.asarray(Phi, float)
    n = phi.shape[0]
    z = np.exp(1j * np.asarray(w, float))
    res = np.linalg.solve(z[:, None, None] * np.eye(n) - phi,
                          np.broadcast_to(np.asarray(Gamma, float)[:, :1], (z.size, n, 1)))
    h = res[..., 0] if M is None else res[..., 0] @ np.asarray(M, float).T  # (W, k)
    return np.asarray(gains, float) @ h.T


def margins(poles_cl: np.ndarray, poles_ol: np.ndarray, Ts: np.ndarray | float,
            w: np.ndarray | None = None, grid: np.ndarray | None = None, *,
            sensitivity: bool = False) -> BatchMargins:
    """Gain interval, phase margin and symmetric disk margin of N stable rank-one loops.

    The definitions of :func:`balbot_cli.design.lqr.loop_margins`: candidate gains
    :math:`-1/L` where :math:`L(e^{j\\omega})` is real and negative (sign changes of
    :math:`\\mathrm{Im}\\, L` on the grid, bisected to round-off; :math:`z = \\pm 1`
    included, :math:`k = 0` always a candidate), the interval around 1; the smallest
    :math:`|\\angle(-L)|` over the unit-gain crossings (sign changes of :math:`|L|^2 - 1`);
    :math:`\\alpha = 1/\\max_\\omega |S - 1/2|`, :math:`S = 1/(1 + L)`, golden-section
    refined around the grid maximum.  ``poles_ol`` is (n,) when all loops share it.
    ``grid``: ``L`` (N, W) on ``w`` when already known (:func:`loop_grid`); it only brackets,
    the refinement is on the eigenvalue form.  ``sensitivity``: also the peak
    :math:`\\max_\\omega |S|`, :math:`S = 1/(1 + L)` (the definition of
    :func:`balbot_cli.design.readiness.peak_sensitivity`: the grid's largest value refined by golden
    section between its neighbours).
    """
    poles_cl = np.asarray(poles_cl, complex)
    N = poles_cl.shape[0]
    poles_ol = np.asarray(poles_ol, complex)
    shared = poles_ol.ndim == 1
    ts = np.broadcast_to(np.asarray(Ts, float), (N,))
    if N > _MARGIN_CHUNK:  # rows in cache-sized blocks (the grid arrays are N x W complex)
        parts = [margins(poles_cl[i:i + _MARGIN_CHUNK],
                         poles_ol if shared else poles_ol[i:i + _MARGIN_CHUNK],
                         ts[i:i + _MARGIN_CHUNK], w,
                         None if grid is None else grid[i:i + _MARGIN_CHUNK],
                         sensitivity=sensitivity)
                 for i in range(0, N, _MARGIN_CHUNK)]
        fields = ("gain_min", "gain_max", "phase_deg", "phase_crossover_hz", "disk_alpha",
                  *(("peak_sensitivity",) if sensitivity else ()))
        return BatchMargins(*(np.concatenate([getattr(p, f) for p in parts]) for f in fields))
    w = frequency_grid() if w is None else np.asarray(w, float)

    def gathered(rows):
        """``L`` at one frequency per entry of ``rows``: the poles gathered once per root
        or maximum search, not at every iteration."""
        pc, po = poles_cl[rows], (poles_ol if shared else poles_ol[rows])
        return lambda x: loop_from_poles(x[:, None], pc, po)[:, 0]

    def at(rows, x):
        return gathered(rows)(x)

    # the grid, in real arithmetic on the characteristic polynomials (the open loop's once
    # when shared): L = (p_cl - p_ol)/p_ol, so sign Im L = sign Im(p_cl conj p_ol) and
    # sign(|L|^2 - 1) = sign(|p_cl - p_ol|^2 - |p_ol|^2)
    z = np.exp(1j * w)[None, :]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if grid is None:
            p_ol = _char(z, poles_ol[None, :] if shared else poles_ol)
            p_cl = _char(z, poles_cl)
            cross = p_cl * np.conj(p_ol)
            im = cross.imag
            ol2 = p_ol.real ** 2 + p_ol.imag ** 2
            cl2 = p_cl.real ** 2 + p_cl.imag ** 2
            mag = cl2 - 2.0 * cross.real  # |p_cl - p_ol|^2 - |p_ol|^2
            # |2 p_ol - p_cl|^2 / |p_cl|^2 = (4 |p_ol|^2 - 4 Re(p_cl conj p_ol) + |p_cl|^2)
            #  / |p_cl|^2: 4 |S - 1/2|^2
            m2 = (4.0 * ol2 - 4.0 * cross.real + cl2) / cl2
            s2 = ol2 / cl2 if sensitivity else None  # |S|^2 = |p_ol|^2 / |p_cl|^2
        else:  # the same signs and ratio from L itself
            L = np.asarray(grid, complex)
            im = L.imag
            l2 = L.real ** 2 + L.imag ** 2
            mag = l2 - 1.0
            m2 = (l2 - 2.0 * L.real + 1.0) / (l2 + 2.0 * L.real + 1.0)  # |1 - L|^2/|1 + L|^2
            s2 = 1.0 / (l2 + 2.0 * L.real + 1.0) if sensitivity else None  # 1/|1 + L|^2
    all_rows = np.arange(N)

    # --- the roots of both: Im L = 0 (gain interval) and log |L| = 0 (phase margin), in one
    # batched Illinois search over the grid's sign changes of each
    g_rows, g_cols = np.nonzero(im[:, :-1] * im[:, 1:] < 0.0)
    p_rows, p_cols = np.nonzero(mag[:, :-1] * mag[:, 1:] < 0.0)
    rows = np.concatenate([g_rows, p_rows])
    cols = np.concatenate([g_cols, p_cols])
    is_p = np.arange(rows.size) >= g_rows.size
    at_rows = gathered(rows)

    def im_or_log_mag(_, x):
        v = at_rows(x)
        with np.errstate(divide="ignore"):
            return np.where(is_p, np.log(np.abs(v)), np.where(np.isfinite(v), v.imag, 0.0))

    x_all = _illinois(im_or_log_mag, rows, w[cols], w[cols + 1])
    v_all = at_rows(x_all)

    # --- gain interval
    v = np.concatenate([v_all[~is_p], at(all_rows, np.zeros(N)),
                        at(all_rows, np.full(N, np.pi))])
    r = np.concatenate([g_rows, all_rows, all_rows])
    ok = np.isfinite(v) & (v.real < 0.0) & (np.abs(v.imag) <= 1e-6 * np.abs(v))
    c = np.where(ok, -1.0 / np.where(ok, v.real, -1.0), np.nan)
    gain_min = np.zeros(N)
    gain_max = np.full(N, math.inf)
    below, above = ok & (c < 1.0), ok & (c > 1.0)
    np.maximum.at(gain_min, r[below], c[below])
    np.minimum.at(gain_max, r[above], c[above])

    # --- phase margin
    x = x_all[is_p]
    pm = np.degrees(np.abs(np.angle(-v_all[is_p])))
    phase = np.full(N, math.inf)
    np.minimum.at(phase, p_rows, pm)
    best = np.full(N, np.nan)
    is_min = np.flatnonzero(pm == phase[p_rows])[::-1]  # the first crossing attaining it
    best[p_rows[is_min]] = x[is_min]
    crossover = np.where(np.isfinite(phase), best / (2.0 * np.pi * ts), np.nan)

    # --- symmetric disk margin, max |S - 1/2|, and peak sensitivity, max |S|: one golden
    # search over the candidates of both, on S = p_ol / p_cl (0 at an open-loop pole on the
    # circle, where L is infinite: |S - 1/2| = 1/2 there)
    sharp = _sharp_modes(poles_cl, w)
    d_rows, d_lo, d_hi, d_top = _maxima(m2, w, sharp)  # m2 = 4 |S - 1/2|^2
    d_top = d_top / 2.0
    if sensitivity:
        s_rows, s_lo, s_hi, s_top = _maxima(s2, w, sharp)
    else:
        s_rows = s_lo = s_hi = np.zeros(0, dtype=int)
    rows = np.concatenate([d_rows, s_rows])
    is_s = np.arange(rows.size) >= d_rows.size
    pc, po = poles_cl[rows], (poles_ol[None, :] if shared else poles_ol[rows])

    def s_at(x, pc=pc, po=po):
        z = np.exp(1j * x)[:, None]
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return (_char(z, po) / _char(z, pc))[:, 0]

    def both(x):
        v = s_at(x)
        return np.where(is_s, np.abs(v), np.abs(v - 0.5)) if sensitivity else np.abs(v - 0.5)

    best = golden_max(both, np.concatenate([d_lo, s_lo]), np.concatenate([d_hi, s_hi]))[1] \
        if rows.size else np.zeros(0)
    peak = d_top.copy()
    np.fmax.at(peak, d_rows, best[~is_s])
    ends = poles_ol[None, :] if shared else poles_ol
    for edge in (0.0, np.pi):
        peak = np.fmax(peak, np.abs(s_at(np.full(N, edge), poles_cl, ends) - 0.5))
    with np.errstate(divide="ignore"):
        alpha = np.where(peak > 0, 1.0 / peak, math.inf)
    peak_s = None
    if sensitivity:
        peak_s = s_top.copy()
        np.fmax.at(peak_s, s_rows, best[is_s])
    return BatchMargins(gain_min=gain_min, gain_max=gain_max, phase_deg=phase,
                        phase_crossover_hz=crossover, disk_alpha=alpha,
                        peak_sensitivity=peak_s)


# --------------------------------------------------------------------------- step responses
def step_responses(A_cl: np.ndarray, x0: np.ndarray, samples: int) -> np.ndarray:
    """States (N, n, C, samples) of ``x[k+1] = A_cl x[k]`` from C initial states ``x0`` (N, n, C).

    The horizon is doubled with matrix powers, ``X[:, :, m:2m] = A^m X[:, :, 0:m]``,
    ``A^{2m} = (A^m)^2``: log2(samples) batched matrix products instead of one per sample.
    """
    A_cl = np.asarray(A_cl, float)
    N, n = A_cl.shape[0], A_cl.shape[-1]
    C = x0.shape[-1]
    out = np.empty((N, n, samples * C))
    out[:, :, :C] = x0
    m, power = 1, A_cl.copy()
    while m < samples:
        take = min(m, samples - m)
        out[:, :, m * C:(m + take) * C] = power @ out[:, :, :take * C]
        m += take
        if m < samples:
            power = power @ power
    return out.reshape(N, n, samples, C).transpose(0, 1, 3, 2)


def _blocks(A_cl: np.ndarray, C_out: np.ndarray, x0: np.ndarray, samples: int, block: int):
    """The blocked horizon of :func:`output_responses` and :func:`case_outputs`:
    ``(G, xb, B, nb)`` with ``G[:, i] = C A^i`` (N, B, p, n) for ``i < B`` (``block`` rounded
    up to a power of 2) and ``xb`` (N, n, C, nb) the states at ``k = j B``."""
    A = np.asarray(A_cl, float)
    N, n = A.shape[0], A.shape[-1]
    Cm = np.broadcast_to(np.asarray(C_out, float), (N, *np.shape(C_out)[-2:]))
    p = Cm.shape[1]
    B = 2
    while B < min(block, samples):
        B *= 2
    G = np.empty((N, B, p, n))  # G[:, i] = C A^i
    G[:, 0] = Cm
    m, power = 1, A.copy()
    while m < B:
        G[:, m:2 * m] = G[:, :m] @ power[:, None]
        m *= 2
        power = power @ power  # A^m after the block is doubled: A^B at the end
    nb = -(-samples // B)
    return G, step_responses(power, x0, nb), B, nb


def output_responses(A_cl: np.ndarray, C_out: np.ndarray, x0: np.ndarray, samples: int,
                     block: int = 32) -> np.ndarray:
    """Outputs (N, p, C, samples) ``y[k] = C_out x[k]`` of ``x[k+1] = A_cl x[k]`` from C initial
    states ``x0`` (N, n, C); ``C_out`` is (p, n) or (N, p, n).

    Blocked in time: the states only every ``block`` samples, ``x[(j+1)B] = A^B x[jB]``
    (:func:`step_responses` with ``A^B``), and inside a block ``y[jB + i] = (C A^i) x[jB]``
    with the rows ``C A^i``, ``i < B``, formed once by doubling.  Per sample and initial state
    that is ``p n`` multiply-adds instead of the ``n^2`` of forming every state: 8x fewer for
    the implemented loop's 16 states and 2 outputs.  ``block`` is rounded up to a power of 2.
    """
    G, xb, B, nb = _blocks(A_cl, C_out, x0, samples, block)
    N, p, n = G.shape[0], G.shape[2], G.shape[3]
    C = xb.shape[2]
    y = G.reshape(N, B * p, n) @ xb.reshape(N, n, C * nb)  # (N, B p, C nb)
    y = y.reshape(N, B, p, C, nb).transpose(0, 2, 3, 4, 1).reshape(N, p, C, nb * B)
    return y[..., :samples]


def case_outputs(A_cl: np.ndarray, C_out: np.ndarray, x0: np.ndarray, samples: int,
                 rows, block: int = 32) -> list[np.ndarray]:
    """:func:`output_responses` with each initial state's own outputs: for the ``c``-th
    initial state (``x0[:, :, c]``) the outputs ``rows[c]`` (indices into ``C_out``'s rows),
    as an array (N, samples, len(rows[c])), time first (a view: no transposed copy).

    The same blocks (the states every ``block`` samples, the rows ``C A^i`` inside a block);
    only the products of the outputs asked for are formed.
    """
    G, xb, B, nb = _blocks(A_cl, C_out, x0, samples, block)
    N, n = G.shape[0], G.shape[3]
    out = []
    for c, r in enumerate(rows):
        r = list(r)
        xt = np.ascontiguousarray(xb[:, :, c, :].transpose(0, 2, 1))  # (N, nb, n)
        g = G[:, :, r, :].reshape(N, B * len(r), n).transpose(0, 2, 1)  # (N, n, B p_c)
        y = (xt @ g).reshape(N, nb * B, len(r))  # [j, (i, o)] -> sample j B + i, output o
        out.append(y[:, :samples, :])
    return out
