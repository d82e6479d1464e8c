"""python-control interop: balbot's results as ``control.StateSpace`` / ``TransferFunction``.

python-control is imported inside each function, never at module level, so importing
this module (or :mod:`balbot_cli.api`) costs nothing until a conversion is asked for.
Every function takes the plain result objects of :mod:`balbot_cli.analysis.pipeline` and
:mod:`balbot_cli.design.loop` (the API's :class:`~balbot_cli.api.Plant`, ``Design``, ``Filter``
and ``Loop`` are those objects with a ``to_control()`` method that calls the function
here).  SI units; state order ``[gamma, theta, gamma_dot, theta_dot]``; voltages [V].

- :func:`plant_to_control`: the linearized plant :math:`\\dot x = A x + B u_a`, ``y = x``
  (continuous time);
- :func:`design_to_control`: the design's closed loop with ideal state feedback, inputs
  ``r`` and ``d`` (``dt = Ts``);
- :func:`loop_to_control`: the loop as implemented, broken at the plant input (``dt = Ts``);
- :func:`loop_frd`: the same loop as frequency-response data, for margins;
- :func:`filter_to_control`: ``H(z)``, ``1 - H(z)`` and the velocity filter (``dt = Ts``).

On margins: :func:`control.stability_margins` / :func:`control.margin` applied to the
``StateSpace`` of :func:`loop_to_control` go through a transfer-function polynomial of
degree 14 (for the lab robot: eight poles at ``z = 0``, two at ``z = 1``, one outside the
unit circle), whose roots are ill-conditioned: python-control 0.10.2 reports spurious
crossings there (gain margin 1.006, phase margin 23.8 deg for the lab robot, whose loop
has 0.63..7.5 and 65.7 deg).  Give it :func:`loop_frd` instead, which evaluates the loop on
a dense grid by solving the state-space equations, and it agrees with balbot.  And read
its gain margin with care: the plant is open-loop unstable, so the loop is stable only for
gains in an interval ``(gain_min, gain_max)`` with ``gain_min > 0``; python-control's
single ``gm`` is the smallest crossing gain, here ``gain_min < 1`` (a negative number of
dB), which does NOT mean the loop is unstable.  balbot's
:class:`~balbot_cli.design.lqr.Margins` give the exact interval; the Nyquist criterion
(:func:`control.nyquist_response` ``.count`` equals minus the number of open-loop poles
outside the unit circle exactly when the closed loop is stable) is the python-control way
to check stability itself.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ..errors import InputError
from ..robot.plant import STATES

if TYPE_CHECKING:
    import control

    from ..design.loop import ImplementedLoop
    from ..design.stages import DesignResult
    from ..estimate.stage import FilterResult
    from ..robot.model import ModelResult

__all__ = ["FilterSystems", "plant_to_control", "design_to_control", "loop_to_control",
           "loop_frd", "filter_to_control"]

#: Input name of the plant (armature voltage, both motors) [V].
INPUT = "u_a"


def _require(obj: object, cls: type, what: str) -> None:
    if not isinstance(obj, cls):
        raise InputError(f"{what}: expected a {cls.__name__}, got {type(obj).__name__}")


def plant_to_control(model: ModelResult) -> control.StateSpace:
    """The linearized plant as a continuous-time ``control.StateSpace``.

    .. math::

        \\dot x = A x + B u_a, \\qquad y = x, \\qquad
        x = [\\gamma, \\vartheta, \\dot\\gamma, \\dot\\vartheta]^T

    Parameters
    ----------
    model : ModelResult
        From :func:`balbot_cli.api.model` (or :func:`balbot_cli.robot.model.build_model`).

    Returns
    -------
    control.StateSpace
        4 states and 4 outputs named ``gamma, theta, gamma_dot, theta_dot`` [rad, rad,
        rad/s, rad/s], input ``u_a`` [V], ``dt = 0`` (continuous), name = the robot's
        name.  ``sys["theta", "u_a"]`` is the tilt channel.

    Raises
    ------
    InputError
        ``model`` is not a model result.
    """
    import control

    from ..robot.model import ModelResult

    _require(model, ModelResult, "model")
    lm = model.linear
    return control.ss(np.array(lm.A), np.array(lm.B), np.eye(4), np.zeros((4, 1)),
                      states=list(STATES), inputs=[INPUT], outputs=list(STATES),
                      name=model.params.robot.name)


def _closed_loop_matrices(design_result: DesignResult
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """``(A, B, C, D, state names)`` of the design's discrete closed loop (see
    :func:`design_to_control` for the equations)."""
    d = design_result.design
    phi = np.asarray(d.Phi, float)
    gam = np.asarray(d.Gamma, float).reshape(4, 1)
    k = np.asarray(d.K, float).reshape(1, 4)
    h = np.asarray(d.H, float).reshape(1, 4)
    ff = float(d.Nu) + float(k[0] @ np.asarray(d.Nx, float))  # u = -K x - Ki x_I + (Nu + K Nx) r
    if d.Ki is None:
        a = phi - gam @ k
        b = np.hstack([gam * ff, gam])
        c = np.vstack([np.eye(4), -k])
        dd = np.array([[0.0, 0.0]] * 4 + [[ff, 0.0]])
        return a, b, c, dd, list(STATES)
    ki = float(d.Ki)
    a = np.block([[np.ones((1, 1)), h], [-gam * ki, phi - gam @ k]])
    b = np.block([[np.array([[-1.0, 0.0]])], [np.hstack([gam * ff, gam])]])
    c = np.block([[np.zeros((4, 1)), np.eye(4)], [np.array([[-ki]]), -k]])
    dd = np.array([[0.0, 0.0]] * 4 + [[ff, 0.0]])
    return a, b, c, dd, ["x_I", *STATES]


def design_to_control(design_result: DesignResult) -> control.StateSpace:
    """The design's discrete closed loop (ideal state feedback) as a ``control.StateSpace``.

    The control law and the plant's exact ZOH at ``Ts``:

    .. math::

        u[k] &= N_u r - K (x[k] - N_x r) - K_I x_I[k] \\\\
        x_I[k+1] &= x_I[k] + (\\gamma[k] - r) \\\\
        x[k+1] &= \\Phi x[k] + \\Gamma (u[k] + d[k])

    (without integral action the ``x_I`` terms are absent), the same equations as
    :func:`balbot_cli.sim.simulate.simulate_linear`.  This is the loop the LQR was designed
    for; the loop the firmware closes, with its estimator, is :func:`loop_to_control`.

    Parameters
    ----------
    design_result : DesignResult
        From :func:`balbot_cli.api.design`.

    Returns
    -------
    control.StateSpace
        ``dt = Ts``.  States ``x_I, gamma, theta, gamma_dot, theta_dot`` (the augmented
        order of :func:`balbot_cli.design.lqr.augment`; no ``x_I`` for the nominal design);
        inputs ``r`` (wheel-angle set-point [rad], ``r = x_ref / wheel_radius``) and ``d``
        (voltage disturbance at the plant input [V]); outputs the four plant states and
        ``u`` (the controller's voltage, before ``d`` is added) [V].  Its poles are
        ``design.poles``.

    Raises
    ------
    InputError
        ``design_result`` is not a design result.
    """
    import control

    from ..design.stages import DesignResult

    _require(design_result, DesignResult, "design")
    a, b, c, d, states = _closed_loop_matrices(design_result)
    return control.ss(a, b, c, d, float(design_result.design.Ts), states=states,
                      inputs=["r", "d"], outputs=[*STATES, "u"], name="closed_loop")


def loop_to_control(loop: ImplementedLoop) -> control.StateSpace:
    """The loop as implemented, broken at the plant input, as a discrete ``StateSpace``.

    .. math::

        \\xi[k+1] = \\Phi_L \\xi[k] + \\Gamma_L u_a[k], \\qquad y[k] = K_L \\xi[k], \\qquad
        L(z) = K_L (zI - \\Phi_L)^{-1} \\Gamma_L

    (:mod:`balbot_cli.design.loop`: plant, held voltage, tilt filter, velocity filter, encoders,
    integrator).  The controller closes it with ``u_a = -y``, i.e. negative unit feedback:
    ``control.feedback(L, 1)`` is the implemented closed loop, stable exactly when
    :attr:`Verdict.stable <balbot_cli.design.loop.Verdict.stable>`.  Hand it to
    :func:`control.nyquist_plot`; for :func:`control.stability_margins` read the module
    docstring first (use :func:`loop_frd`).

    Parameters
    ----------
    loop : ImplementedLoop
        From :func:`balbot_cli.api.loop` (or ``design.loop``).

    Returns
    -------
    control.StateSpace
        ``dt = Ts``; states named as ``loop.labels``; input ``u_a`` [V] (the voltage
        injected at the plant input); output ``K_xi`` [V] (the returned signal ``-u``).

    Raises
    ------
    InputError
        ``loop`` is not an implemented loop.
    """
    import control

    from ..design.loop import ImplementedLoop

    _require(loop, ImplementedLoop, "loop")
    return control.ss(np.array(loop.Phi), np.array(loop.Gamma), np.array(loop.K),
                      np.zeros((1, 1)), float(loop.Ts), states=list(loop.labels),
                      inputs=[INPUT], outputs=["K_xi"], name="loop")


def loop_frd(loop: ImplementedLoop,
             omega: np.ndarray | None = None) -> control.FrequencyResponseData:
    """The implemented loop's frequency response :math:`L(e^{j\\omega T_s})` as ``control.frd``.

    Evaluated by solving :math:`(zI - \\Phi_L)\\,v = \\Gamma_L` at each frequency (no
    transfer-function polynomial), so :func:`control.stability_margins` on it is accurate
    (see the module docstring).

    Parameters
    ----------
    loop : ImplementedLoop
    omega : array_like, optional
        Frequencies [rad/s], ``0 < omega <= pi/Ts``; default: 12000 points, geometric from
        ``1e-6/Ts`` and linear up to the Nyquist frequency ``pi/Ts``.

    Returns
    -------
    control.FrequencyResponseData
        ``dt = Ts``, one input, one output.

    Raises
    ------
    InputError
        ``loop`` is not an implemented loop, or ``omega`` is not a list of frequencies in
        ``(0, pi/Ts]``.
    """
    import control

    from ..design.loop import ImplementedLoop
    from ..design.lqr import _frequency_grid, _loop_response

    _require(loop, ImplementedLoop, "loop")
    ts = float(loop.Ts)
    if omega is None:
        w = _frequency_grid() / ts  # (0, pi] rad/sample; no w = 0 (a pole of L at z = 1)
    else:
        w = np.asarray(omega, dtype=float).ravel()
        if w.size == 0 or not np.all(np.isfinite(w)) or np.any(w <= 0) \
                or np.any(w > np.pi / ts * (1 + 1e-12)):
            raise InputError(f"omega: expected frequencies in (0, pi/Ts] = (0, {np.pi / ts:g}]"
                             " rad/s")
    resp = _loop_response(np.asarray(loop.Phi, float), np.asarray(loop.Gamma, float),
                          np.asarray(loop.K, float), w * ts)
    return control.frd(resp, w, dt=ts)


class FilterSystems(NamedTuple):
    """The estimator's filters as discrete transfer functions (``dt = Ts``).

    Attributes
    ----------
    H : control.TransferFunction
        Low-pass :math:`H(z)` applied to the accelerometer tilt (``H(1) = 1``).
    one_minus_H : control.TransferFunction
        High-pass :math:`1 - H(z)` applied to the gyro integral.
    velocity : control.TransferFunction
        The real derivative :math:`(1 - z^{-N_w})/(N_w T_s)` [1/s].
    """

    H: control.TransferFunction
    one_minus_H: control.TransferFunction
    velocity: control.TransferFunction


def filter_to_control(filter_result: FilterResult) -> FilterSystems:
    """The complementary pair and the velocity filter as discrete transfer functions.

    .. math::

        \\hat\\vartheta = H(z)\\,\\hat\\vartheta_a + [1 - H(z)]\\,\\hat\\vartheta_g,
        \\qquad \\hat\\vartheta_g[k] = \\hat\\vartheta_g[k-1] + T_s\\,\\omega_y[k]

    with the coefficients the estimator runs (``lp_num/lp_den``, ``hp_num/hp_den``).
    The sum is exactly 1 as a polynomial identity (the numerators add up to the shared
    denominator).

    Parameters
    ----------
    filter_result : FilterResult
        From :func:`balbot_cli.api.filter_design` (or ``design.filter``).

    Returns
    -------
    FilterSystems
        ``(H, one_minus_H, velocity)``, ``dt = Ts``.

    Raises
    ------
    InputError
        ``filter_result`` is not a filter result.
    """
    import control

    from ..estimate.stage import FilterResult

    _require(filter_result, FilterResult, "filter")
    f, v = filter_result.tilt, filter_result.velocity
    ts = float(f.Ts)
    return FilterSystems(
        H=control.tf(list(f.lp_num), list(f.lp_den), ts, inputs="theta_acc",
                     outputs="theta_hat", name="H"),
        one_minus_H=control.tf(list(f.hp_num), list(f.hp_den), ts, inputs="theta_gyro",
                               outputs="theta_hat", name="one_minus_H"),
        velocity=control.tf(list(v.num), list(v.den), float(v.Ts), name="velocity"))
