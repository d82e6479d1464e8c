"""Exact zero-order-hold discretization of a continuous-time linear model.

The continuous model :math:`\\dot x = A x + B u` with the input held constant
over each sample period :math:`T_s` becomes

.. math::

    x[k+1] = \\Phi x[k] + \\Gamma u[k], \\qquad
    \\Phi = e^{A T_s}, \\qquad
    \\Gamma = \\int_0^{T_s} e^{A \\tau} \\, d\\tau \\; B .

Both matrices come from one matrix exponential (see :func:`zoh`), which is
exact up to the accuracy of ``scipy.linalg.expm`` and needs no inverse of
:math:`A` (the balancing robot's :math:`A` is singular: the wheel angle is a
pure integrator).

``scipy`` is imported inside :func:`zoh` so that importing this module (and the
CLI's ``--help``) stays cheap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real

import numpy as np

from ..errors import InputError

__all__ = ["Discrete", "zoh", "MAX_TS", "DelayedDiscrete", "zoh_delayed", "split_latency",
           "checked_latency",
           "MAX_LATENCY_SAMPLES"]

#: Longest accepted controller sample time [s] (the lab uses 0.01 s).
MAX_TS = 1.0


@dataclass(frozen=True, eq=False)
class Discrete:
    """A zero-order-hold discretized model ``x[k+1] = Phi x[k] + Gamma u[k]``.

    ``eq=False``: the fields are arrays, so field-wise ``==`` would be
    ambiguous; compare the arrays with ``numpy.allclose`` instead.  The arrays
    are read-only.

    Attributes
    ----------
    Phi : ndarray, shape (n, n)
        State transition matrix :math:`e^{A T_s}` (dimensionless per sample).
    Gamma : ndarray, shape (n, m)
        Input matrix :math:`\\int_0^{T_s} e^{A\\tau} d\\tau \\, B`, in the units of
        ``B`` times seconds.
    Ts : float
        Sample period [s].
    """

    Phi: np.ndarray
    Gamma: np.ndarray
    Ts: float


def _as_real_matrix(name: str, value: object, *, vector_as_column: bool = False) -> np.ndarray:
    """Coerce ``value`` to a finite 2-D float array, or raise :class:`InputError`."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: expected a real numeric matrix ({exc})") from None
    if vector_as_column and arr.ndim == 1:
        arr = arr.reshape(-1, 1)
    if arr.ndim != 2:
        raise InputError(f"{name}: expected a 2-D matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: all entries must be finite (got a NaN or inf)")
    return arr


def _check_ts(Ts: object) -> float:
    """Return ``Ts`` as a float if it is a finite real number > 0."""
    if isinstance(Ts, bool) or not isinstance(Ts, (Real, np.floating, np.integer)):
        raise InputError(f"Ts: expected a finite number > 0 [s], got {Ts!r}")
    ts = float(Ts)
    if not (math.isfinite(ts) and ts > 0.0):
        raise InputError(f"Ts: expected a finite number > 0 [s], got {ts!r}")
    return ts


def zoh(A: np.ndarray, B: np.ndarray, Ts: float) -> Discrete:
    """Discretize ``dx/dt = A x + B u`` exactly with a zero-order hold.

    Parameters
    ----------
    A : array_like, shape (n, n)
        Continuous-time state matrix [1/s].
    B : array_like, shape (n, m) or (n,)
        Continuous-time input matrix.  A 1-D array of length ``n`` is taken as a
        single input column ``(n, 1)``.
    Ts : float
        Sample period [s], finite and > 0.

    Returns
    -------
    Discrete
        ``Phi`` (n, n), ``Gamma`` (n, m) and ``Ts``.

    Raises
    ------
    InputError
        If ``A`` is not square, ``B`` does not have ``n`` rows, an entry is not
        finite, or ``Ts`` is not a finite number > 0.

    Notes
    -----
    Uses the block-matrix exponential identity

    .. math::

        \\exp\\left(\\begin{bmatrix} A & B \\\\ 0 & 0 \\end{bmatrix} T_s\\right)
        = \\begin{bmatrix} \\Phi & \\Gamma \\\\ 0 & I \\end{bmatrix}.

    Examples
    --------
    Double integrator, where :math:`\\Phi = [[1, T], [0, 1]]` and
    :math:`\\Gamma = [T^2/2, T]^T`:

    >>> d = zoh([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], 0.1)
    >>> d.Gamma.ravel().round(4).tolist()
    [0.005, 0.1]
    """
    ts = _check_ts(Ts)
    a = _as_real_matrix("A", A)
    if a.shape[0] != a.shape[1]:
        raise InputError(f"A: expected a square matrix (n, n), got shape {a.shape}")
    n = a.shape[0]
    if n == 0:
        raise InputError("A: expected at least one state, got shape (0, 0)")
    b = _as_real_matrix("B", B, vector_as_column=True)
    if b.shape[0] != n:
        raise InputError(
            f"B: expected shape ({n}, m) to match A with shape {a.shape}, got shape {b.shape}"
        )
    m = b.shape[1]

    from scipy.linalg import expm  # lazy: keep the CLI's --help free of scipy

    # Block-matrix exponential identity (Van Loan):
    #   expm([[A, B], [0, 0]] * Ts) = [[Phi, Gamma], [0, I]]
    # because the (1,2) block of the exponential is  int_0^Ts e^{A tau} dtau B,
    # which is exactly the ZOH input matrix; no inverse of A is needed.
    big = np.zeros((n + m, n + m))
    big[:n, :n] = a
    big[:n, n:] = b
    e = expm(big * ts)
    phi = np.array(e[:n, :n])
    gamma = np.array(e[:n, n:])
    phi.setflags(write=False)
    gamma.setflags(write=False)
    return Discrete(Phi=phi, Gamma=gamma, Ts=ts)


@dataclass(frozen=True, eq=False)
class DelayedDiscrete:
    """Exact ZOH of ``dx/dt = A x + B u(t - tau)`` with a latency ``tau = d Ts + delta``.

    The command ``u[k]`` computed at ``t_k`` takes effect at ``t_k + tau`` and is held
    until ``t_{k+1} + tau``, so over ``[t_k, t_{k+1})`` the plant sees ``u[k-d-1]`` until
    ``t_k + delta`` and ``u[k-d]`` after it:

    .. math::

        x[k+1] = \\Phi x[k] + \\Gamma_0 u[k-d] + \\Gamma_1 u[k-d-1],

        \\Gamma_0 = \\int_0^{T_s-\\delta} e^{A\\eta} d\\eta\\, B, \\qquad
        \\Gamma_1 = e^{A (T_s-\\delta)} \\int_0^{\\delta} e^{A\\eta} d\\eta\\, B

    (the ZOH integral split at ``delta``; ``Gamma_0 + Gamma_1`` is the plain ZOH
    ``Gamma``).  ``delta = 0`` gives ``Gamma_1 = 0``.

    Attributes
    ----------
    Phi : ndarray (n, n)
    Gamma0, Gamma1 : ndarray (n, m)
    Ts : float
        Sample period [s].
    latency : float
        ``tau`` [s].
    whole : int
        ``d``: whole samples of the latency.
    fraction : float
        ``delta`` [s], ``0 <= delta < Ts``.
    """

    Phi: np.ndarray
    Gamma0: np.ndarray
    Gamma1: np.ndarray
    Ts: float
    latency: float
    whole: int
    fraction: float


#: Longest accepted latency, in sample periods.
MAX_LATENCY_SAMPLES = 10


def split_latency(latency: float, Ts: float) -> tuple[int, float]:
    """``(d, delta)`` with ``latency = d Ts + delta``, ``0 <= delta < Ts``.

    A latency within 1e-9 Ts of a whole number of samples is that whole number (so that
    ``3 * 0.01`` is 3 samples, not 2 samples and 0.01 s).
    """
    ts = _check_ts(Ts)
    tau = float(latency)
    if not (math.isfinite(tau) and tau >= 0.0):
        raise InputError(f"latency: expected a finite time >= 0 [s], got {latency!r}")
    if tau > MAX_LATENCY_SAMPLES * ts:
        raise InputError(f"latency: expected at most {MAX_LATENCY_SAMPLES} sample periods"
                         f" ({MAX_LATENCY_SAMPLES * ts:g} s), got {tau:g} s")
    d = math.floor(tau / ts)
    rest = tau - d * ts
    if rest >= ts * (1.0 - 1e-9):
        d, rest = d + 1, 0.0
    if rest <= ts * 1e-9:
        rest = 0.0
    return int(d), float(rest)


def checked_latency(latency: float | None, file_latency: float, Ts: float, *,
                    source: str | None = None) -> float:
    """The latency a loop is built with [s]: ``latency`` (``--latency``) or, when ``None``,
    the parameter file's ``file_latency`` (its ``[timing]``), each at most
    :data:`MAX_LATENCY_SAMPLES` periods of ``Ts``.

    Raises
    ------
    OptionError
        ``--latency`` not a time >= 0 or too long for ``Ts``.
    ParameterError
        ``timing`` (of the file ``source``) too long for ``Ts``.
    """
    from ..errors import OptionError, ParameterError

    ts = float(Ts)
    if latency is None:
        value = float(file_latency)
        if not (math.isfinite(value) and 0.0 <= value <= MAX_LATENCY_SAMPLES * ts):
            where = f"{source}: " if source else ""
            raise ParameterError(
                f"{where}timing: the latency {value * 1e3:g} ms is more than"
                f" {MAX_LATENCY_SAMPLES} sample periods ({ts * 1e3:g} ms each)",
                key="timing", source=source)
        return value
    if isinstance(latency, bool) or not isinstance(latency, int | float) \
            or not math.isfinite(latency) or latency < 0:
        raise OptionError("--latency", f"expected a time >= 0 (\"3.4 ms\"), got {latency!r}")
    if latency > MAX_LATENCY_SAMPLES * ts:
        raise OptionError("--latency", f"expected at most {MAX_LATENCY_SAMPLES} sample periods"
                          f" ({MAX_LATENCY_SAMPLES * ts * 1e3:g} ms at Ts = {ts * 1e3:g} ms),"
                          f" got {latency * 1e3:g} ms")
    return float(latency)


def zoh_delayed(A: np.ndarray, B: np.ndarray, Ts: float, latency: float) -> DelayedDiscrete:
    """Exact ZOH with an input latency (see :class:`DelayedDiscrete`).

    Two block-matrix exponentials (Van Loan), at ``Ts - delta`` and ``delta``; with
    ``delta = 0`` ``Gamma1 = 0`` and ``Gamma0`` is the plain ZOH ``Gamma``.  The
    exponentials are numpy's (:func:`balbot_cli.design.batch.expm`, checked against scipy's
    in the tests): no scipy import on the design path.
    """
    from .batch import zoh as zoh_batch  # numpy's Pade expm: no scipy on the design path

    ts = _check_ts(Ts)
    d, delta = split_latency(latency, ts)
    a = _as_real_matrix("A", A)
    b = _as_real_matrix("B", B, vector_as_column=True)
    if a.ndim != 2 or a.shape[0] != a.shape[1] or b.shape[0] != a.shape[0] or a.size == 0:
        raise InputError(f"A, B: expected shapes (n, n) and (n, m), got {a.shape}, {b.shape}")
    # Phi(Ts), Gamma(Ts), Phi(Ts - delta), Gamma(Ts - delta), Gamma(delta): one batched
    # exponential
    phis, gams = zoh_batch(a, b, [ts, ts - delta, delta] if delta else [ts])
    if delta == 0.0:
        g0, g1 = np.array(gams[0]), np.zeros_like(gams[0])
    else:
        g0, g1 = np.array(gams[1]), np.array(phis[1] @ gams[2])
    phi = np.array(phis[0])
    for m in (phi, g0, g1):
        m.setflags(write=False)
    return DelayedDiscrete(Phi=phi, Gamma0=g0, Gamma1=g1, Ts=ts, latency=float(latency),
                           whole=d, fraction=delta)
