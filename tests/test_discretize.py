"""Tests of balbot_cli.design.discretize against closed forms and independent methods."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close, example_plant

import balbot_cli
from balbot_cli.design.discretize import Discrete, zoh
from balbot_cli.errors import InputError


@pytest.mark.parametrize("T", [1e-3, 0.01, 0.5, 3.0])
def test_double_integrator_closed_form(T):
    # x'' = u:  Phi = [[1, T], [0, 1]], Gamma = [T^2/2, T]
    d = zoh([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], T)
    assert isinstance(d, Discrete)
    assert d.Ts == T
    assert_close(d.Phi, [[1.0, T], [0.0, 1.0]], rtol=1e-14, atol=1e-14)
    assert_close(d.Gamma, [[T**2 / 2.0], [T]], rtol=1e-13, atol=1e-16)


@pytest.mark.parametrize("a", [-3.0, -0.2, 1e-9, 2.5])
@pytest.mark.parametrize("T", [0.01, 0.7])
def test_scalar_first_order_closed_form(a, T):
    # x' = a x + b u:  Phi = e^{aT}, Gamma = (e^{aT} - 1)/a * b  (expm1 for small a)
    b = 1.7
    d = zoh([[a]], [[b]], T)
    assert_close(d.Phi, [[math.exp(a * T)]], rtol=1e-14, atol=0.0)
    assert_close(d.Gamma, [[math.expm1(a * T) / a * b]], rtol=1e-12, atol=0.0)


def test_robot_plant_against_eigendecomposition_and_quadrature():
    # Independent second method: Phi = V e^{Lambda T} V^-1 (A has distinct eigenvalues)
    # and Gamma = int_0^T e^{A tau} d tau B by adaptive quadrature.
    from scipy.integrate import quad_vec

    A, B = example_plant()
    T = 0.01
    d = zoh(A, B, T)
    lam, V = np.linalg.eig(A)
    Vinv = np.linalg.inv(V)

    def expA(t):
        return (V @ np.diag(np.exp(lam * t)) @ Vinv).real

    gamma_quad, _ = quad_vec(lambda t: expA(t) @ B, 0.0, T, epsabs=1e-15, epsrel=1e-12)
    assert_close(d.Phi, expA(T), rtol=1e-10, atol=1e-12)
    assert_close(d.Gamma, gamma_quad, rtol=1e-9, atol=1e-14)


def test_robot_plant_against_python_control_c2d():
    import control

    A, B = example_plant()
    sysd = control.c2d(control.ss(A, B, np.eye(4), np.zeros((4, 1))), 0.01, method="zoh")
    d = zoh(A, B, 0.01)
    assert_close(d.Phi, sysd.A, rtol=1e-10, atol=1e-13)
    assert_close(d.Gamma, sysd.B, rtol=1e-10, atol=1e-13)


def test_multi_input_and_vector_b():
    A, B = example_plant()
    B2 = np.hstack([B, 2.0 * B])
    d2 = zoh(A, B2, 0.01)
    assert d2.Gamma.shape == (4, 2)
    assert_close(d2.Gamma[:, 1], 2.0 * d2.Gamma[:, 0], rtol=1e-13, atol=1e-16)
    d1 = zoh(A, B.ravel(), 0.01)  # a 1-D B is a single input column
    assert d1.Gamma.shape == (4, 1)
    assert_close(d1.Gamma, zoh(A, B, 0.01).Gamma, rtol=0.0, atol=0.0)


def test_result_is_read_only():
    d = zoh([[0.0]], [[1.0]], 0.1)
    with pytest.raises(ValueError):
        d.Phi[0, 0] = 2.0
    with pytest.raises(AttributeError):
        d.Ts = 1.0  # type: ignore[misc]


def test_a_not_square_names_matrix_and_shape():
    with pytest.raises(
        InputError, match=r"^A: expected a square matrix \(n, n\), got shape \(2, 3\)$"
    ):
        zoh(np.zeros((2, 3)), np.zeros((2, 1)), 0.01)


def test_b_rows_mismatch_names_both_shapes():
    A, _ = example_plant()
    msg = r"^B: expected shape \(4, m\) to match A with shape \(4, 4\), got shape \(3, 1\)$"
    with pytest.raises(InputError, match=msg):
        zoh(A, np.zeros((3, 1)), 0.01)


def test_non_numeric_and_ragged_rejected():
    with pytest.raises(InputError, match="^B: expected a real numeric matrix"):
        zoh([[0.0, 1.0], [0.0, 0.0]], [[1.0], [2.0, 3.0]], 0.01)
    with pytest.raises(InputError, match="^A: expected a real numeric matrix"):
        zoh([["a"]], [[1.0]], 0.01)


def test_non_finite_entries_rejected():
    with pytest.raises(InputError, match="^A: all entries must be finite"):
        zoh([[math.nan]], [[1.0]], 0.01)
    with pytest.raises(InputError, match="^B: all entries must be finite"):
        zoh([[0.0]], [[math.inf]], 0.01)


@pytest.mark.parametrize("Ts", [0.0, -0.01, math.nan, math.inf, True, "0.01", None])
def test_bad_sample_period(Ts):
    with pytest.raises(InputError, match=r"^Ts: expected a finite number > 0 \[s\], got "):
        zoh([[0.0]], [[1.0]], Ts)


def test_input_error_is_a_value_error():
    with pytest.raises(ValueError):
        zoh([[0.0]], [[1.0]], -1.0)


def test_import_does_not_load_scipy():
    # The CLI's --help imports these modules; scipy must only load on first use.
    code = (
        "import sys; import balbot_cli.design.discretize, balbot_cli.design.lqr; "
        "sys.exit(1 if 'scipy' in sys.modules or 'control' in sys.modules else 0)"
    )
    root = str(Path(balbot_cli.__file__).resolve().parent.parent)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
