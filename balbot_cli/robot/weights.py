"""The LQR weights as a person writes them (``[design] q``, ``--q``, ``--qi``, ``--r``):
the checks that accept a 4-vector or a symmetric positive semidefinite 4x4 Q, qi >= 0 and
r > 0.  Here, on the ground floor, because the parameter file's schema checks ``[design]
q`` with the same rule as the options; the design (:mod:`balbot_cli.design.lqr`) uses it."""

from __future__ import annotations

import math
from collections.abc import Sequence
from numbers import Real

import numpy as np

from ..errors import OptionError

_N_STATES = 4


_Q_ACCEPTED = ("4 comma-separated numbers >= 0 (the diagonal on gamma, theta, gamma_dot,"
               " theta_dot) or 16 (a symmetric positive semidefinite 4x4 matrix, row by row)")


def _finite_number(value: object) -> float | None:
    """``float(value)`` if it is a finite real number (not a bool), else ``None``."""
    if isinstance(value, bool) or not isinstance(value, (Real, np.floating, np.integer)):
        return None
    out = float(value)
    return out if math.isfinite(out) else None


def _check_q(q: object) -> tuple[float, ...]:
    if isinstance(q, (str, bytes)) or not isinstance(q, (Sequence, np.ndarray)):
        raise OptionError("--q", f"expected {_Q_ACCEPTED}, got {q!r}")
    items = list(np.ravel(q)) if isinstance(q, np.ndarray) else list(q)
    if items and all(isinstance(row, (Sequence, np.ndarray)) and not isinstance(row, str)
                     for row in items):  # a nested 4x4 matrix
        if len(items) != _N_STATES or any(len(row) != _N_STATES for row in items):
            raise OptionError("--q", f"expected {_Q_ACCEPTED}, got a matrix of shape"
                              f" {np.shape(np.asarray(items, dtype=object))}")
        items = [v for row in items for v in row]
    if len(items) not in (_N_STATES, _N_STATES ** 2):
        raise OptionError("--q", f"expected {_Q_ACCEPTED}, got {len(items)}")
    values = []
    for item in items:
        v = _finite_number(item)
        if v is None or (len(items) == _N_STATES and v < 0.0):
            raise OptionError("--q", f"expected {_Q_ACCEPTED}, got {item!r}")
        values.append(v)
    if len(values) == _N_STATES ** 2:
        m = np.array(values).reshape(_N_STATES, _N_STATES)
        scale = max(float(np.max(np.abs(m))), 1e-300)
        asym = float(np.max(np.abs(m - m.T)))
        if asym > 1e-12 * scale:
            i, j = np.unravel_index(int(np.argmax(np.abs(m - m.T))), m.shape)
            raise OptionError("--q", f"the 4x4 Q must be symmetric: Q[{i}][{j}] = {m[i, j]:g}"
                              f" but Q[{j}][{i}] = {m[j, i]:g}")
        try:
            with np.errstate(all="ignore"):
                low = float(np.min(np.linalg.eigvalsh(0.5 * (m + m.T))))
        except np.linalg.LinAlgError:  # entries near 1e308: no finite eigenvalues
            raise OptionError("--q", f"expected {_Q_ACCEPTED} with finite eigenvalues; the"
                              f" entries (up to {scale:g}) are too large") from None
        if low < -1e-12 * scale:
            raise OptionError("--q", "the 4x4 Q must be positive semidefinite: its smallest"
                              f" eigenvalue is {low:.6g}")
    return tuple(values)


def _check_qi(qi: object) -> float:
    v = _finite_number(qi)
    if v is None or v < 0.0:
        raise OptionError("--qi", f"expected a finite number >= 0, got {qi!r}")
    return v


def _check_r(r: object) -> float:
    v = _finite_number(r)
    if v is None or v <= 0.0:
        raise OptionError("--r", f"expected a finite number > 0, got {r!r}")
    return v
