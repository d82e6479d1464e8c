"""balbot from Python: the library API behind the command line.

.. code-block:: python

    import balbot_cli.api as bb

    robot = bb.load_robot()                 # the embedded lab robot (or a TOML path)
    plant = bb.model(robot)                 # composite body, A, B, open-loop poles
    d = bb.design(robot, r=2.0)             # DLQR with integral action, its estimator,
    d.design.K, d.verdict.margins           #   the loop as implemented and its verdict
    run = bb.simulate(d, bb.SimOptions(theta0=0.05))   # nonlinear closed loop
    files = bb.export_c(d)                  # {"balbot_gains.h": ..., ...}
    L = d.loop.to_control()                 # python-control, for nyquist_plot & co.

Each function calls the same stage functions as the CLI command of the same name
(:func:`~balbot_cli.robot.model.build_model`,
:func:`~balbot_cli.design.stages.build_design`,
:func:`~balbot_cli.estimate.stage.build_filter`,
:func:`~balbot_cli.design.stages.build_verdict`,
:func:`~balbot_cli.firmware.bundle.export_bundle`, :func:`~balbot_cli.sim.simulate.simulate`),
so the numbers are the CLI's numbers.  The results are the CLI's frozen result objects
(:class:`Plant` *is a* :class:`~balbot_cli.robot.model.ModelResult`, :class:`Design` a
:class:`~balbot_cli.design.stages.DesignResult`, :class:`Filter` a
:class:`~balbot_cli.estimate.stage.FilterResult`, :class:`Loop` an
:class:`~balbot_cli.design.loop.ImplementedLoop`) with a ``to_control()`` method for
python-control (:mod:`balbot_cli.analysis.interop`; python-control is imported only then).

Conventions: SI units (angles in rad, times in s, voltages in V, even where the CLI
takes degrees); state order ``[gamma, theta, gamma_dot, theta_dot]``, input ``u_a`` [V].

Errors: bad input raises the package's exceptions (:mod:`balbot_cli.errors`), with the
CLI's one-line keyed messages.  Where a keyword stands for a CLI option the key is the
option's name (``q=`` -> ``--q: ...``, ``force=`` -> ``--force: ...``,
``estimator={"fc": ...}`` -> ``--fc: ...``); parameter-file problems name the dotted key
(``ParameterError.key``).  Nothing here prints, exits or writes a file; properties a
filter discretization loses come as :class:`~balbot_cli.warnings.BalbotWarning` through
:mod:`warnings`.

Note on names: ``import balbot_cli.api as bb`` is the one spelling that works for every
name.  All but ``design`` are also served lazily at the top level (``balbot_cli.load_robot``,
``balbot_cli.simulate``, ``balbot_cli.Design``, ...); there ``balbot_cli.design`` is the
design floor's package.

*Size.* Over 800 lines: one documented function per command, each a few lines of code
under its numpydoc docstring; splitting them would split the one door in two.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .design.loop import ImplementedLoop, Verdict
from .design.stages import DesignOptions, DesignResult, build_design, build_loop, build_verdict
from .errors import OptionError, ParameterError
from .estimate.stage import FilterOptions, FilterResult, build_filter
from .robot.model import ModelResult, build_model
from .robot.params import ParamsFile, load_params
from .sim.simulate import SimOptions, SimResult
from .sim.simulate import simulate as _run_simulation
from .warnings import BalbotWarning

if TYPE_CHECKING:
    import control

    from .analysis.identify import IdentifyResult
    from .analysis.interop import FilterSystems
    from .design.sweep import SweepResult
    from .sim.fil.run import FilVerifyResult
    from .sim.robust import RobustResult

__all__ = [
    "load_robot", "model", "design", "load_design", "filter_design", "verdict", "simulate",
    "export_c", "export_json", "sweep", "robust", "verify_firmware",
    "identify", "tune", "Plant", "Design", "Filter", "Loop", "SimOptions",
]


def _upgrade(cls, obj, **extra):
    """``obj`` (a frozen dataclass) as an instance of its API subclass ``cls``."""
    return cls(**{f.name: getattr(obj, f.name) for f in fields(obj)}, **extra)


# --------------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class Plant(ModelResult):
    """The robot's model: a :class:`~balbot_cli.robot.model.ModelResult` (what
    ``balbot model`` prints) with python-control interop.

    Attributes
    ----------
    params : ParamsFile
        The validated parameter file.
    bodies : RobotBodies
        Parts, composite body (mass [kg], CoM [m], inertia [kg m²]), wheel, rotor.
    plant : PlantParams
        Model constants (``m_b``, ``l``, ``I_b``, ``r``, ``N``, ``B``, motor, ...).
    linear : LinearModel
        The linearization at the upright equilibrium: ``M``, ``Fv``, ``Fv_motor``, ``G``
        (2x2), ``A`` (4x4) [1/s, 1/s²], ``B`` (4x1) [rad/(V s²)], ``poles`` [1/s].
    """

    @property
    def A(self) -> np.ndarray:  # noqa: N802 - the textbook's name
        """State matrix, shape (4, 4), of :math:`\\dot x = A x + B u_a`."""
        return self.linear.A

    @property
    def B(self) -> np.ndarray:  # noqa: N802
        """Input matrix, shape (4, 1) [rad/(V s²) in rows 3, 4]."""
        return self.linear.B

    @property
    def poles(self) -> np.ndarray:
        """Open-loop poles, eigenvalues of ``A`` [1/s], shape (4,): one unstable (the
        inverted pendulum), one at 0 (the wheel angle integrates its rate)."""
        return self.linear.poles

    def to_control(self) -> control.StateSpace:
        """Continuous ``control.StateSpace`` (:func:`balbot_cli.analysis.interop.plant_to_control`):
        states and outputs ``gamma, theta, gamma_dot, theta_dot``, input ``u_a`` [V]."""
        from .analysis.interop import plant_to_control

        return plant_to_control(self)


@dataclass(frozen=True, eq=False)
class Filter(FilterResult):
    """The estimator's filters: a :class:`~balbot_cli.estimate.stage.FilterResult` (what
    ``balbot filter`` prints) with python-control interop.

    Attributes
    ----------
    tilt : ComplementaryFilter
        The complementary pair :math:`\\hat\\vartheta = H(z)\\hat\\vartheta_a +
        [1 - H(z)]\\hat\\vartheta_g`: order, crossover ``fc`` [Hz], ``Tc`` [s], ``Ts`` [s],
        method, coefficients (descending powers of ``z``), bias/drift errors.
    velocity : VelocityFilter
        The real derivative :math:`(1 - z^{-N_w})/(N_w T_s)`, window ``N`` [samples].
    """

    def to_control(self) -> FilterSystems:
        """``(H, one_minus_H, velocity)`` as discrete transfer functions, ``dt = Ts``
        (:func:`balbot_cli.analysis.interop.filter_to_control`)."""
        from .analysis.interop import filter_to_control

        return filter_to_control(self)


@dataclass(frozen=True, eq=False)
class Loop(ImplementedLoop):
    """The loop as the firmware closes it, broken at the plant input: an
    :class:`~balbot_cli.design.loop.ImplementedLoop` with python-control interop.

    .. math::

        \\xi[k+1] = \\Phi \\xi[k] + \\Gamma u_a[k], \\qquad u_a[k] = -K \\xi[k]

    Attributes
    ----------
    Phi : ndarray, shape (m, m)
    Gamma : ndarray, shape (m, 1)
    K : ndarray, shape (1, m)
        ``m = 6 + order + 2 N_w + (1 with integral action) + d`` (``d`` whole samples of
        latency); 14 for the lab robot.
    labels : tuple of str
        State names (plant state, held voltage, estimator and integrator states, the
        delay line ``u[k-2] ..`` of a latency of whole samples).
    Ts : float
        Sample period [s].
    latency : float
        Time from the sampling instant to the duty taking effect [s].
    """

    def to_control(self) -> control.StateSpace:
        """``L(z) = K (zI - Phi)^{-1} Gamma`` as a discrete ``control.StateSpace``
        (:func:`balbot_cli.analysis.interop.loop_to_control`; closed by ``control.feedback(L, 1)``).

        For margins use :meth:`frd` (python-control's polynomial margins are unreliable
        on this loop, see :mod:`balbot_cli.analysis.interop`)."""
        from .analysis.interop import loop_to_control

        return loop_to_control(self)

    def frd(self, omega=None) -> control.FrequencyResponseData:
        """The loop's frequency response as ``control.frd`` for ``stability_margins``
        (:func:`balbot_cli.analysis.interop.loop_frd`; ``omega`` [rad/s], default a dense grid)."""
        from .analysis.interop import loop_frd

        return loop_frd(self, omega)


@dataclass(frozen=True, eq=False)
class Design(DesignResult):
    """A controller design: a :class:`~balbot_cli.design.stages.DesignResult` (what
    ``balbot design`` prints) with its estimator, its implemented loop and its verdict.

    Attributes
    ----------
    model : Plant
        The model it was designed for.
    design : balbot_cli.design.lqr.Design
        ``Ts`` [s], ``Phi``, ``Gamma``, ``K`` [V/rad, V/rad, V/(rad/s), V/(rad/s)], ``Ki``
        [V/(rad sample)] or ``None``, ``Nx``, ``Nu`` [V/rad], ``poles`` (z-plane),
        ``pole_info``, ``margins`` (ideal state feedback), ``weights``.
    filter : Filter
        The estimator the loop is closed with (at the design's ``Ts``).
    loop : Loop
        The loop as implemented (plant + estimator + integrator), broken at the input.
    verdict : Verdict
        The one stability verdict every command uses: ``stable``, ``spectral_radius``,
        ``margins`` of the loop as implemented (``None`` when unstable), ``estimator``.
    """

    filter: Filter
    loop: Loop
    verdict: Verdict

    def to_control(self) -> control.StateSpace:
        """The discrete closed loop with ideal state feedback, ``dt = Ts``, inputs ``r``
        [rad] and ``d`` [V] (:func:`balbot_cli.analysis.interop.design_to_control`)."""
        from .analysis.interop import design_to_control

        return design_to_control(self)


# --------------------------------------------------------------------------- coercion
def _params(robot: object) -> ParamsFile:
    if isinstance(robot, ParamsFile):
        return robot
    if isinstance(robot, ModelResult):
        return robot.params
    if isinstance(robot, str | os.PathLike):
        return load_params(robot)
    raise OptionError("robot", "expected a robot from load_robot(), a model, or the path of a"
                      f" TOML parameter file, got {type(robot).__name__}")


def _design(design: object) -> Design:
    if not isinstance(design, Design):
        raise OptionError("design", f"expected a Design from balbot_cli.api.design(), got"
                          f" {type(design).__name__}")
    return design


_FILTER_KEYS = ("order", "fc", "tc", "method")


def _quantity(option: str, value: Any, kind: str) -> Any:
    """A quantity argument: a number in SI as it is, or a string with a unit (``"50 ms"``,
    ``"0.35 Hz"``) read as the same flag of the CLI reads it; anything else is left for the
    stage's own check (which names ``option``)."""
    if not isinstance(value, str):
        return value
    try:
        return float(value)  # a plain number in a string, as the CLI reads "0.01"
    except ValueError:
        pass
    from .robot.units import to_si

    try:
        return to_si(value, kind)
    except ValueError as exc:
        raise OptionError(option, str(exc)) from None


def _filter_options(estimator: object) -> FilterOptions:
    """``estimator=``: None, a FilterOptions, a mapping of its keys, or a Filter."""
    if estimator is None:
        return FilterOptions()
    if isinstance(estimator, FilterOptions):
        return estimator
    if isinstance(estimator, FilterResult):  # its settings, rebuilt at the design's Ts
        t = estimator.tilt
        return FilterOptions(order=t.order, fc=t.fc, method=t.method)
    if isinstance(estimator, Mapping):
        unknown = sorted(str(k) for k in estimator if k not in _FILTER_KEYS)
        if unknown:
            raise OptionError("estimator", f"unknown key {unknown[0]!r}; accepted:"
                              f" {', '.join(_FILTER_KEYS)}")
        kinds = {"fc": "frequency", "tc": "time"}
        return FilterOptions(**{k: _quantity(f"--{k}", v, kinds[k]) if k in kinds else v
                                for k, v in estimator.items()})
    raise OptionError("estimator", "expected None, a Filter, a FilterOptions or a dict with"
                      f" keys {', '.join(_FILTER_KEYS)}, got {type(estimator).__name__}")


def _filter(params: ParamsFile, opts: FilterOptions, *, ts: float | None,
            for_controller: bool = True) -> Filter:
    """:func:`~balbot_cli.estimate.stage.build_filter`, its warnings pointed at the
    API's caller."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", BalbotWarning)
        result = build_filter(params, opts, ts=ts, for_controller=for_controller)
    for w in caught:  # re-issued under the caller's filters, attributed to the caller's line
        if issubclass(w.category, BalbotWarning):
            warnings.warn(w.message, w.category, stacklevel=3)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return _upgrade(Filter, result)


def _q_text(q: object) -> str | None:
    """``q=`` as the CLI's ``--q`` text (``repr`` round-trips every float exactly)."""
    if q is None or isinstance(q, str):
        return q
    try:
        items = [float(v) for v in np.ravel(np.asarray(q, dtype=object))]
    except (TypeError, ValueError):
        raise OptionError("--q", "expected 4 numbers >= 0 (the diagonal) or a symmetric"
                          f" positive semidefinite 4x4 matrix, got {q!r}") from None
    return ",".join(repr(v) for v in items)


# --------------------------------------------------------------------------- functions
def load_robot(path: str | os.PathLike | None = None) -> ParamsFile:
    """Read and validate a robot parameter file (TOML, units converted to SI).

    Parameters
    ----------
    path : str or path-like, optional
        The file; ``None`` loads the embedded lab robot (``params/lab_robot.toml``).

    Returns
    -------
    ParamsFile
        ``robot`` (the validated pydantic model, SI values: ``robot.wheel.radius`` [m],
        ``robot.design.ts`` [s], ...), ``source``, ``sha256`` of the bytes, ``text``.

    Raises
    ------
    ParameterError
        One line naming the file and the dotted key, e.g.
        ``robot.toml: wheel.shape.radius: must be greater than 0 (got -0.034)``; the key
        is also ``exc.key``.
    """
    if path is not None and not isinstance(path, str | os.PathLike):
        raise OptionError("path", f"expected a file path or None, got {type(path).__name__}")
    return load_params(path)


def model(robot: ParamsFile | str | os.PathLike) -> Plant:
    """The composite body, the plant constants and the linear model (``balbot model``).

    .. math::

        M \\ddot q + F_v' \\dot q + G q = \\tau' u_a
        \\;\\Rightarrow\\;
        \\dot x = A x + B u_a, \\quad
        A = \\begin{bmatrix} 0 & I \\\\ -M^{-1} G & -M^{-1} F_v' \\end{bmatrix}, \\quad
        B = \\begin{bmatrix} 0 \\\\ M^{-1} \\tau' \\end{bmatrix}

    with :math:`q = [\\gamma, \\vartheta]`, :math:`x = [q, \\dot q]`, linearized at the
    upright equilibrium (:func:`balbot_cli.robot.plant.linear_model`).

    Parameters
    ----------
    robot : ParamsFile or path
        From :func:`load_robot`, or a parameter file path.

    Returns
    -------
    Plant
        ``A`` (4x4), ``B`` (4x1), ``poles`` [1/s], ``to_control()``; the full
        :class:`~balbot_cli.robot.model.ModelResult` fields.

    Raises
    ------
    ParameterError
        The parameter file is invalid or gives a degenerate model.
    OptionError
        ``robot:`` is not a robot or a path.
    """
    return _upgrade(Plant, build_model(_params(robot)))


def filter_design(robot: ParamsFile | str | os.PathLike, *, order: int | None = None,
                  fc: float | None = None, tc: float | None = None,
                  method: str | None = None, ts: float | None = None) -> Filter:
    """The complementary tilt filter and the velocity filter (``balbot filter``).

    .. math::

        \\hat\\vartheta = H(z)\\,\\hat\\vartheta_a + [1 - H(z)]\\,\\hat\\vartheta_g, \\qquad
        H_1(s) = \\frac{1}{T_c s + 1}, \\;
        H_2(s) = \\frac{2 T_c s + 1}{(T_c s + 1)^2}, \\;
        H_3(s) = \\frac{3 T_c^2 s^2 + 3 T_c s + 1}{(T_c s + 1)^3}

    discretized by ``method`` at ``ts`` (:func:`balbot_cli.estimate.filters.design_complementary`).

    Parameters
    ----------
    robot : ParamsFile or path
    order : {1, 2, 3}, optional
        Default ``[estimator] order``.
    fc : float, optional
        Crossover [Hz], ``0 < fc < 1/(2 ts)``; default ``[estimator] crossover``.
    tc : float, optional
        Time constant ``Tc = 1/(2 pi fc)`` [s], instead of ``fc``.
    method : {"backward-euler", "tustin", "zoh", "forward-euler"}, optional
        Default ``[estimator] method``.
    ts : float, optional
        Sample period [s]; default ``[design] ts``.

    Returns
    -------
    Filter
        ``tilt`` (coefficients, poles, steady-state bias/drift errors), ``velocity``,
        ``to_control()``.  An unstable filter (forward Euler with ``Ts >= 2 Tc``) is
        returned for analysis (``tilt.stable`` is false); :func:`design` refuses it.

    Raises
    ------
    OptionError
        ``--order``, ``--fc``, ``--tc`` or ``--method`` outside what is accepted.
    ParameterError
        The file's ``[estimator]`` defaults are not acceptable at ``ts``.

    Warns
    -----
    BalbotWarning
        For each property of the continuous filter the discretization loses.
    """
    params = _params(robot)
    fc, tc = _quantity("--fc", fc, "frequency"), _quantity("--tc", tc, "time")
    return _filter(params, FilterOptions(order=order, fc=fc, tc=tc, method=method),
                   ts=_quantity("--ts", ts, "time"), for_controller=False)


def design(robot: ParamsFile | str | os.PathLike, *, q: Any = None, r: float | None = None,
           qi: float | None = None, ts: float | None = None, integral: bool = True,
           estimator: Any = None, latency: float | None = None, ideal: bool = False,
           weights: str | None = None) -> Design:
    """Discrete LQR with integral action, its estimator and its verdict (``balbot design``).

    Exact ZOH of the plant at ``Ts``, then DLQR on the augmented model
    :math:`\\Phi_e = [[1, H], [0, \\Phi]]`, :math:`\\Gamma_e = [0; \\Gamma]`,
    :math:`x_e = [x_I, x]`:

    .. math::

        K_e = [K_I, K] = \\arg\\min \\sum_k x_e^T Q_e x_e + R u^2, \\quad
        Q_e = \\begin{bmatrix} q_I & 0 \\\\ 0 & Q \\end{bmatrix}, \\qquad
        u = N_u r - K (x - N_x r) - K_I x_I

    (without ``integral``: DLQR on :math:`\\Phi, \\Gamma` and no :math:`x_I`).  Then the
    estimator at the same ``Ts``, the loop as implemented and its verdict, as the CLI's
    ``design`` command computes them.

    Parameters
    ----------
    robot : ParamsFile or path
    q : sequence of 4 floats, 4x4 array_like or str, optional
        ``Q`` on ``[gamma, theta, gamma_dot, theta_dot]``: its diagonal (4 numbers >= 0)
        [1/rad², 1/rad², s²/rad², s²/rad²], or the full symmetric positive semidefinite
        4x4 matrix (nested or 16 numbers row by row), or the CLI's ``--q`` text; default
        ``[design] q`` or Bryson's rule ``diag(1/gamma_max², 1/theta_max², 0, 0)``.
    r : float, optional
        Input weight ``R`` (> 0) [1/V²]; default ``rho / u_max²``.
    qi : float, optional
        Integrator weight ``q_I`` (>= 0); default ``[design] integrator_weight``.
        Refused with ``integral=False``.
    ts : float or str, optional
        Sample period [s], ``0 < ts <= 1``, or with a unit (``"5 ms"``); default
        ``[design] ts``.
    integral : bool
        Integral action on the wheel-angle error (default true).
    estimator : Filter, FilterOptions or dict, optional
        The tilt filter the loop is closed with: a dict with keys ``order``, ``fc``
        [Hz], ``tc`` [s], ``method``; or a :class:`Filter` from :func:`filter_design`
        (its order, crossover and method, rebuilt at this design's ``ts``).  Default
        ``[estimator]``.
    latency : float, optional
        Time from the sampling instant to the new duty taking effect [s] (``--latency``);
        default the ``[timing]`` table's (0 without it).  The loop, its verdict and the
        exports use it.
    weights : {"discrete", "continuous"}, optional
        What ``q``, ``qi``, ``r`` weigh (``--weights``): the sum over samples, or the
        integral over time mapped exactly to the sampled-data cost (Van Loan; README,
        "Continuous-time weights"); default ``[design] weights``.
    ideal : bool
        ``balbot design --ideal``: no estimator (no ``[imu]`` needed): ``loop`` is ideal
        state feedback with the latency (:func:`balbot_cli.design.loop.ideal_loop`),
        ``verdict`` its stability and margins (``verdict.estimator`` and
        ``verdict.readiness`` ``None``; without a latency the LQR margins), ``filter``
        ``None``.  Refused with ``estimator``.

    Returns
    -------
    Design
        ``design`` (gains, poles, ideal margins), ``filter``, ``loop``, ``verdict``
        (``verdict.level``: ``ready``, ``fragile`` or ``unstable``; ``verdict.readiness``:
        the floors, :mod:`balbot_cli.design.readiness`),
        ``model``, ``to_control()``.  An unstable-as-implemented design is returned
        with ``verdict.stable`` false (``verdict.advice()`` says what to change);
        :func:`export_c` and :func:`export_json` refuse it unless ``force=True``.

    Raises
    ------
    OptionError
        ``--q``, ``--qi``, ``--r``, ``--ts``, ``--order``, ``--fc``, ``--method``,
        ``integral`` or ``estimator`` outside what is accepted, or no stabilizing LQR
        design for the given weights.
    ParameterError
        The parameter file is invalid, or its ``[design]`` defaults give no design.
    """
    params = _params(robot)
    if not isinstance(integral, bool):
        raise OptionError("integral", f"expected True or False, got {integral!r}")
    if not isinstance(ideal, bool):
        raise OptionError("ideal", f"expected True or False, got {ideal!r}")
    if ideal and estimator is not None:
        raise OptionError("ideal", "has no estimator: estimator does not apply")
    fopts = _filter_options(estimator)
    if not ideal and params.robot.imu_ is None:
        raise ParameterError(f"{params.source}: imu: missing: the loop as implemented runs the"
                             " tilt estimator on the [imu] table (an accelerometer, a gyroscope"
                             " or both); design(..., ideal=True) gives the verdict of ideal"
                             " state feedback without it", key="imu", source=params.source)
    result = build_design(params, DesignOptions(q=_q_text(q), qi=qi, r=r,
                                                ts=_quantity("--ts", ts, "time"),
                                                integral=integral, weights=weights))
    if ideal:
        return ideal_design(result, _quantity("--latency", latency, "time"))
    return _assemble(result, _filter(params, fopts, ts=result.design.Ts),
                     _quantity("--latency", latency, "time"))


def ideal_design(result: DesignResult, latency: float | None = None) -> Design:
    """``design(..., ideal=True)`` (``balbot design --ideal``) of a design result: ideal
    state feedback with the latency (``latency``, default the robot's ``[timing]``), no
    estimator; ``filter`` ``None``, ``loop`` :func:`balbot_cli.design.loop.ideal_loop`,
    ``verdict`` :func:`balbot_cli.design.loop.ideal_verdict`."""
    from .design.loop import ideal_loop, ideal_verdict
    from .design.stages import loop_latency

    plant = result.model if isinstance(result.model, Plant) else _upgrade(Plant, result.model)
    base = DesignResult(model=plant, design=result.design)
    lat = loop_latency(base, latency)
    loop = ideal_loop(result.design, A=plant.linear.A, B=plant.linear.B, latency=lat)
    return Design(model=plant, design=result.design, filter=None,
                  loop=_upgrade(Loop, loop), verdict=ideal_verdict(loop))


def load_design(robot: ParamsFile | str | os.PathLike, path: str | os.PathLike, *,
                estimator: Any = None, latency: float | None = None) -> Design:
    """A design saved by ``balbot design -o FILE`` (the CLI's ``--design FILE``).

    The file holds the gains, ``Ts`` and the parameter file's SHA-256; it is refused when
    the hash differs from ``robot``'s, and checked (``Phi``, ``Gamma`` the exact ZOH of
    this model at ``Ts``; ``N_x``, ``N_u`` solve
    :math:`[[\\Phi - I, \\Gamma], [H, 0]] [N_x; N_u] = [0; 1]`; the gains stabilize
    :math:`\\Phi_e - \\Gamma_e K_e`) by :func:`balbot_cli.design.designfile.load_design_file`.

    Parameters
    ----------
    robot : ParamsFile or path
        The parameters the design was made for.
    path : str or path-like
        The saved design (JSON).
    estimator : Filter, FilterOptions or dict, optional
        As in :func:`design`; default ``[estimator]``.
    latency : float, optional
        As in :func:`design`.

    Returns
    -------
    Design
        As :func:`design` returns it, with the saved gains.

    Raises
    ------
    OptionError
        ``--design: ...`` for a missing, foreign, edited or mismatching file.
    """
    from pathlib import Path

    from .design.designfile import load_design_file

    params = _params(robot)
    if not isinstance(path, str | os.PathLike):
        raise OptionError("--design", f"expected a file path, got {type(path).__name__}")
    fopts = _filter_options(estimator)
    result = load_design_file(Path(path), params)
    return _assemble(result, _filter(params, fopts, ts=result.design.Ts), latency)


def _assemble(result: DesignResult, filt: Filter, latency: float | None = None) -> Design:
    plant = result.model if isinstance(result.model, Plant) else _upgrade(Plant, result.model)
    base = DesignResult(model=plant, design=result.design)
    return Design(model=plant, design=result.design, filter=filt,
                  loop=_upgrade(Loop, build_loop(base, filt, latency=latency)),
                  verdict=build_verdict(base, filt, latency=latency))


def verdict(design: Design, *, estimator: Any = None) -> Verdict:
    """The stability verdict of the loop as implemented (:func:`balbot_cli.design.loop.verdict`).

    Stable when every eigenvalue of :math:`\\Phi_L - \\Gamma_L K_L` lies inside the unit
    circle; then with the loop's margins (exact gain interval, phase margin, symmetric
    disk margin, :func:`balbot_cli.design.lqr.loop_margins`).

    Parameters
    ----------
    design : Design
    estimator : Filter, FilterOptions or dict, optional
        Judge the same gains with another estimator (e.g. ``{"fc": 0.5}``); default the
        design's own (then this is ``design.verdict``).

    Returns
    -------
    Verdict
        ``stable``, ``spectral_radius``, ``margins`` (``None`` when unstable),
        ``estimator`` (the settings judged), ``advice()``.

    Raises
    ------
    OptionError
        ``design:`` not a design, or estimator settings outside what is accepted.
    """
    d = _design(design)
    if estimator is None:
        return d.verdict
    filt = _filter(d.model.params, _filter_options(estimator), ts=d.design.Ts)
    return build_verdict(d, filt, latency=d.verdict.latency)


def simulate(design: Design, scenario: SimOptions | Mapping[str, Any] | None = None, *,
             firmware: bool = True) -> SimResult:
    """Nonlinear closed-loop run of the design's controller (``balbot simulate``).

    The nonlinear planar model integrated by RK4, the Python controller the C export is
    tested against, the robot's sensors (specific-force accelerometer, gyro, encoders,
    noise, quantization), PWM and battery limits (:func:`balbot_cli.sim.simulate.simulate`).

    Parameters
    ----------
    design : Design
    scenario : SimOptions or dict, optional
        :class:`~balbot_cli.sim.simulate.SimOptions` or a dict of its fields, SI units:
        ``theta0`` [rad] (default 5 deg), ``setpoint`` [m], ``disturbance`` [V],
        ``disturbance_at`` [s], ``t_end`` [s], ``seed``, ``gyro_bias`` [rad/s],
        ``gyro_drift`` [rad/s²], ``delay``, ``ideal_sensors``, ``quantize_pwm``,
        ``substeps``, ``plant_model``, ``latency`` (default: the design's, the one its
        verdict was reached with).
    firmware : bool
        Run the exported firmware's controller (arming, checks, limits, the ``[setpoints]``
        ramps; started armed), as ``balbot simulate`` does; ``False``: the plain law with
        raw steps (``--raw-step``).

    Returns
    -------
    SimResult
        ``t`` (n,), ``x`` and ``x_hat`` (n, 4), ``u_cmd``, ``u_applied`` [V], duty codes,
        ``summary`` (fell, settling time, verdict, step metrics, ...).

    Raises
    ------
    OptionError
        ``design:``/``scenario:`` of the wrong type, an unknown scenario key, or a value
        outside what is accepted (keyed as the CLI: ``--theta0: ...``).
    """
    from .firmware.config import controller_config

    d = _design(design)
    if scenario is None:
        opts = SimOptions()
    elif isinstance(scenario, SimOptions):
        opts = scenario
    elif isinstance(scenario, Mapping):
        known = [f.name for f in fields(SimOptions)]
        unknown = sorted(str(k) for k in scenario if k not in known)
        if unknown:
            raise OptionError("scenario", f"unknown key {unknown[0]!r}; accepted:"
                              f" {', '.join(known)}")
        opts = SimOptions(**scenario)
    else:
        raise OptionError("scenario", "expected a SimOptions or a dict of its fields, got"
                          f" {type(scenario).__name__}")
    if not isinstance(firmware, bool):
        raise OptionError("firmware", f"expected True or False, got {firmware!r}")
    from dataclasses import replace

    from .firmware.config import firmware_config

    cfg = controller_config(d, d.filter)
    if firmware:
        cfg = replace(cfg, firmware=firmware_config(d, cfg))
    if opts.latency is None:
        opts = replace(opts, latency=d.verdict.latency)
    return _run_simulation(cfg, d.model.plant, d.model.params.robot, opts)


def _bundle(design: Design, force: bool):
    from .firmware.bundle import export_bundle

    d = _design(design)
    if not isinstance(force, bool):
        raise OptionError("--force", f"expected True or False, got {force!r}")
    return export_bundle(d, d.filter, verdict=d.verdict, force=force)


def export_c(design: Design, *, force: bool = False) -> dict[str, str]:
    """The C99 firmware files of ``balbot export-controller``, as strings.

    ``balbot_gains.h`` (every number, ``static const float BALBOT_*``) and the reference
    controller ``balbot_controller.h`` / ``.c`` (estimator, control law
    :math:`u = N_u r - K(\\hat x - N_x r) - K_I x_I`, anti-windup, yaw PI), byte-identical
    to the CLI's.  Nothing is written.

    Parameters
    ----------
    design : Design
    force : bool
        Export even when the loop as implemented is unstable (the files then say so).

    Returns
    -------
    dict of str to str
        File name -> content, in the order ``balbot_gains.h``, ``balbot_controller.h``,
        ``balbot_controller.c``, ``test_vectors.json`` (raw inputs -> expected outputs).

    Raises
    ------
    OptionError
        ``--force: refusing to export ...`` when unstable as implemented and not ``force``.
    ExportError
        A number is not finite.
    """
    from .firmware.c_source import GAINS_HEADER, generate_controller, generate_header
    from .firmware.vectors import VECTORS_FILE, test_vectors, vectors_json

    bundle = _bundle(design, force)
    d = _design(design)
    return {GAINS_HEADER: generate_header(bundle), **generate_controller(bundle),
            VECTORS_FILE: vectors_json(test_vectors(d, d.filter, bundle))}


def export_json(design: Design, *, force: bool = False) -> str:
    """The gains as JSON (``balbot export-gains --format json``), full double precision.

    Parameters
    ----------
    design : Design
    force : bool
        Export even when the loop as implemented is unstable.

    Returns
    -------
    str
        Deterministic JSON text (keys in the documented order, trailing newline): robot,
        hash, verdict, state order and units, ``K``, ``Ki``, ``Nx``, ``Nu``, filter
        coefficients, limits.

    Raises
    ------
    OptionError
        ``--force: ...`` when unstable as implemented and not ``force``.
    ExportError
        A number is not finite.
    """
    from .firmware.json_export import generate_json
    from .firmware.vectors import test_vectors

    bundle = _bundle(design, force)
    d = _design(design)
    return generate_json(bundle, test_vectors(d, d.filter, bundle))


def sweep(robot: ParamsFile | str | os.PathLike, grid: Mapping[str, Any], *,
          allow_large: bool = False, latency: float | None = None, client: Any = None,
          chunk: int | None = None, progress: Any = None) -> SweepResult:
    """Design, analyse and rank a grid of designs at once (``balbot sweep``).

    Parameters
    ----------
    robot : ParamsFile or path
    grid : mapping
        Swept key -> values: a sequence of numbers or the CLI's grid text
        (``"50:5000:40:log"``, ``"1,2,3"``). Keys: ``r``, ``qi``, ``q_gamma``, ``q_theta``,
        ``q_gamma_dot``, ``q_theta_dot``, ``fc`` [Hz], ``order``, ``ts`` [s]; the others
        keep the parameter file's defaults.
    allow_large : bool
        Allow more than 1,000,000 designs (the CLI's ``--yes``).
    latency : float, optional
        Time from the sampling instant to the duty taking effect [s]; default the
        ``[timing]`` table's.
    client : None, "local", "tcp://HOST:PORT" or distributed.Client, optional
        Spread the designs over a Dask cluster (:func:`cluster`; the CLI's ``--scheduler``):
        the result is the single-process one bit for bit.
    chunk : int, optional
        Designs per chunk (``--chunk``); default all in one, or with a ``client`` one
        chunk per worker thread (at most 4,096 designs).
    progress : callable, optional
        ``progress(done, total)`` as designs finish.

    Returns
    -------
    SweepResult
        Per-design columns (``K``, ``Ki``, poles, ideal and implemented margins, the
        verdict ``ready``/``fragile``/``unstable`` and its failed floors, the reference
        scenarios' figures) and the indices of the Pareto front of the ready designs over
        (settling time, peak voltage, implemented phase margin).

    Raises
    ------
    OptionError
        ``--<key>: ...`` for a bad grid (the CLI's flag name); ``--scheduler``, ``--chunk``.
    """
    from .design.sweep import Sweep, parse_grid, run_sweep

    check_cluster(client, chunk)

    if not isinstance(grid, Mapping) or not grid:
        raise OptionError("grid", f"expected a mapping of swept keys to values, got {grid!r}")
    grids = {}
    for key, values in grid.items():
        option = "--" + str(key).replace("_", "-")
        if isinstance(values, str):
            grids[key] = parse_grid(option, values, integer=key == "order")
        else:
            try:
                grids[key] = tuple(float(v) for v in values)
            except (TypeError, ValueError):
                raise OptionError(option, f"expected numbers, got {values!r}") from None
    with cluster(client) as mapper:
        return run_sweep(_params(robot), Sweep(grids=grids), allow_large=allow_large,
                         latency=latency, chunk=chunk, mapper=mapper, progress=progress)


def robust(robot: ParamsFile | str | os.PathLike, runs: int, *, scenario: str = "tilt",
           seed: int = 0, first: int = 0, client: Any = None, chunk: int | None = None,
           progress: Any = None, **options: Any) -> RobustResult:
    """The nominal design against ``runs`` robots sampled from ``[tolerance]`` (``balbot robust``).

    Parameters
    ----------
    robot : ParamsFile or path
    runs : int
        Number of sampled robots (1 to the CLI's maximum).
    scenario : {"tilt", "step", "disturbance", "all"}
    seed : int
        Run ``i`` is the same robot with the same noise whatever ``runs`` or ``first``.
    first : int
        Index of the first run (re-run run ``i`` with ``first=i, runs=1``).
    client : None, "local", "tcp://HOST:PORT" or distributed.Client, optional
        Spread the runs over a Dask cluster (:func:`cluster`; the CLI's ``--scheduler``):
        the result is the single-process one bit for bit, whatever ``chunk``.
    chunk : int, optional
        Runs per chunk (``--chunk``); default one engine batch, or with a ``client`` one
        chunk per worker thread (at most an engine batch).
    progress : callable, optional
        ``progress(done)``: runs finished so far.
    **options
        Passed to :func:`balbot_cli.sim.robust.prepare` (``design_opts``, ``filter_opts``,
        ``t_end`` [s], ``theta0`` [rad], ``setpoint`` [m], ``disturbance`` [V],
        ``latency`` [s], default the ``[timing]`` table's).

    Returns
    -------
    RobustResult
        Fractions that fell / were unstable / settled, 5/50/95 percentiles of settling
        time, overshoot, peak voltage and max tilt, the worst run, the linear check, the
        latency and the nominal design's verdict (``nominal.level``).

    Raises
    ------
    OptionError
        ``--runs``, ``--first``, ``--seed`` or ``--scenario`` out of range (the CLI's flags);
        ``--scheduler`` (a bad address, Dask not installed), ``--chunk``.
    ParameterError
        A bad ``[tolerance]`` table.
    """
    from .sim.robust import run_robust

    check_cluster(client, chunk)
    params = _params(robot)
    with cluster(client) as mapper:
        return run_robust(params, runs=runs, scenario=scenario, seed=seed, first=first,
                          chunk=chunk, progress=progress, mapper=mapper, **options)


def monte_carlo(robot: ParamsFile | str | os.PathLike, runs: int,
                scenario: SimOptions | None = None, *, design_opts: Any = None,
                filter_opts: Any = None, design_file: str | os.PathLike | None = None,
                firmware: bool = True, client: Any = None, chunk: int | None = None,
                progress: Any = None):
    """``runs`` noisy runs of one scenario, seeds ``seed .. seed+runs-1`` (``balbot
    simulate --runs``).

    Run ``k`` is :func:`simulate` with ``seed + k``: the sensor noise drawn from
    ``PCG64(seed + k)``; the statistics (fell, max ``|theta|``, final position mean and
    std, settling times) are over the runs.

    Parameters
    ----------
    robot : ParamsFile or path
    runs : int
        1 to 100,000.
    scenario : SimOptions, optional
        Default ``SimOptions()`` (the 5 deg tilt recovery, seed 0).
    design_opts, filter_opts : DesignOptions, FilterOptions, optional
    design_file : path, optional
        A design saved by ``balbot design -o``.
    firmware : bool
        The exported firmware's controller (default), or the plain law (``--raw-step``).
    client : None, "local", "tcp://HOST:PORT" or distributed.Client, optional
        Spread the runs over a Dask cluster (``--scheduler``); the same answer bit for bit.
    chunk : int, optional
        Runs per chunk (``--chunk``).
    progress : callable, optional
        ``progress(done)``: runs finished so far.

    Returns
    -------
    MonteCarloSummary
        :class:`balbot_cli.sim.montecarlo.MonteCarloSummary`: the statistics and each
        run's summary (``per_run``).

    Raises
    ------
    OptionError
        ``--runs``, ``--scheduler``, ``--chunk``.
    """
    from .sim.montecarlo import run_monte_carlo

    check_cluster(client, chunk)
    params = _params(robot)
    opts = SimOptions() if scenario is None else scenario
    with cluster(client) as mapper:
        return run_monte_carlo(params, design_opts, opts, runs, progress=progress,
                               design_file=None if design_file is None
                               else Path(os.fspath(design_file)),
                               filter_opts=filter_opts, firmware=firmware, chunk=chunk,
                               mapper=mapper)


def check_cluster(client: Any = None, chunk: Any = None) -> None:
    """The ``client`` and ``chunk`` of a batch, before any work
    (:func:`balbot_cli.analysis.distributed.check_options`).

    Parameters
    ----------
    client : None, "local", "tcp://HOST:PORT" or distributed.Client
    chunk : None or int >= 1

    Returns
    -------
    None

    Raises
    ------
    OptionError
        ``--scheduler``: a bad address, or Dask not installed (the message says how to
        install it: ``pip install 'balbot[distributed]'``); ``--chunk``: not a whole
        number >= 1.
    """
    from .analysis.distributed import check_options

    check_options(client, chunk)


@contextmanager
def cluster(client: Any = None) -> Iterator[Any]:
    """The ``mapper`` that runs a batch's chunks on ``client``, while the block runs.

    ``None``: ``None`` (one process); ``"local"``: a ``LocalCluster`` of one worker
    process per core, closed after the block; ``"tcp://HOST:PORT"``: the Dask scheduler
    there; a ``distributed.Client``: that client
    (:class:`balbot_cli.analysis.distributed.DaskMapper`).

    Parameters
    ----------
    client : None, "local", "tcp://HOST:PORT" or distributed.Client

    Returns
    -------
    context manager
        Yields ``None`` or a ``DaskMapper`` (``mapper(fn, setup, ranges, done)``).

    Raises
    ------
    OptionError
        ``--scheduler``: as :func:`check_cluster`, or no scheduler at the address.
    """
    if client is None:
        yield None
        return
    from .analysis.distributed import connect, dask_mapper

    with connect(client) as c:
        yield dask_mapper(c)


def verify_firmware(robot: ParamsFile | str | os.PathLike, *, design_opts: Any = None,
                    filter_opts: Any = None, design_file: str | os.PathLike | None = None,
                    workdir: str | os.PathLike | None = None, progress: Any = None,
                    **options: Any) -> FilVerifyResult:
    """The exported sketch, built for the board, balancing the robot in simavr
    (``balbot verify --engine simavr``).

    Parameters
    ----------
    robot : ParamsFile or path
        Needs ``[imu] chip``.
    design_opts, filter_opts : DesignOptions, FilterOptions, optional
        The design and estimator (default: the file's).
    design_file : path, optional
        A design saved by ``balbot design -o``.
    workdir : path, optional
        Keep the export, the builds and the harness there (default: a temporary folder).
    progress : callable, optional
        ``progress(i, n, name)`` before each scenario.
    **options
        :class:`balbot_cli.sim.fil.run.FilOptions`: ``scenarios`` (of ``tilt``, ``step``,
        ``turn``), ``theta0`` [rad], ``setpoint`` [m], ``turn`` [rad], ``t_end`` [s],
        ``seed``, ``latency`` [s] of balbot's side, ``v_battery`` [V].

    Returns
    -------
    FilVerifyResult
        Per scenario the firmware's run (life cycle, trajectory, telemetry), balbot's
        simulation of it and their rms/max differences; the flash image's SHA-256 and
        size.

    Raises
    ------
    OptionError
        ``--engine`` when the toolchain (avr-gcc, the Arduino core, libsimavr) is missing
        or the file has no ``[imu] chip``; ``--scenario``, ``--theta0`` ... out of range.
    BalbotError
        The firmware did not build or never balanced in simavr.
    """
    from .sim.fil.run import FilOptions, run_fil_verify

    return run_fil_verify(_params(robot), design_opts, filter_opts, FilOptions(**options),
                          design_file=None if design_file is None else os.fspath(design_file),
                          workdir=workdir, progress=progress)


def tune(robot: ParamsFile | str | os.PathLike, grid: Mapping[str, Any] | None = None, *,
         latency: float | None = None, params_label: str | None = None,
         sweep_file: str | None = None, result: SweepResult | None = None) -> str:
    """The interactive tuning page of a design sweep, as HTML text (``balbot tune``).

    One self-contained page (BokehJS inlined: it opens from a file with no server and no
    network): sliders over the grid's R, Q diagonal, integral weight and filter crossover,
    choices of filter order and sample time; each position is one design of the sweep,
    shown with its step and tilt recovery as implemented, loop Bode and Nyquist (margins
    marked), poles, the Pareto scatter, the verdict and the ``balbot design ... -o
    design.json`` line.  The same input gives the same bytes.

    Parameters
    ----------
    robot : ParamsFile or path
    grid : mapping, optional
        Swept key -> values, as :func:`sweep`'s ``grid``; keys not given take
        :func:`balbot_cli.analysis.tune.default_grid` (R, q_I, q_gamma, q_theta and fc
        around the file's values, filter orders 1 and 2). One value fixes a key.
    latency : float, optional
        Time from the sampling instant to the duty taking effect [s]; default ``[timing]``.
    params_label : str, optional
        The PARAMS of the copied command (default: none, the embedded robot).
    sweep_file : str, optional
        A sweep CSV of the same grid: the page adds ``--from-sweep FILE --row N``.
    result : SweepResult, optional
        The sweep already run on this grid (``grid`` is then ignored).

    Returns
    -------
    str
        The page (``<!DOCTYPE html>`` ...), UTF-8 text to write to a ``.html`` file.

    Raises
    ------
    OptionError
        ``--<key>: ...`` for a bad grid; more than
        :data:`balbot_cli.analysis.tune.MAX_DESIGNS` designs; ``--latency`` out of range.
    ParameterError
        An unstable tilt filter at a grid point, a bad parameter file.
    """
    from .analysis.tune import tune_space
    from .render.tune import tune_page

    space = tune_space(_params(robot), grid, latency=latency, result=result)
    return tune_page(space, params=params_label, latency=latency, sweep_file=sweep_file)


def identify(robot: object, logs: Sequence[str | os.PathLike[str] | tuple[str, str]],
             experiment: str | None = None) -> IdentifyResult:
    """Fit the robot's physical parameters to its logs (``balbot identify``).

    Parameters
    ----------
    robot : ParamsFile, Plant or path
        The parameter file whose values are the priors (``load_robot()``, a model, a path).
    logs : sequence of paths or (name, CSV text) pairs
        The logs of one experiment: plain CSV with ``name [unit]`` headers (what
        ``balbot log`` writes); see :mod:`balbot_cli.analysis.identify_log`.
    experiment : {"wheels-off", "pendulum"}, optional
        Default: told from the first log's columns (voltages moving: wheels-off; a
        gyroscope and the motors off: pendulum).

    Returns
    -------
    IdentifyResult
        Per parameter the prior, the estimate and its 95 % interval (``estimates``; those
        the data do not determine are held and flagged), the combinations the data
        determine, NRMSE per channel, the fitted plant, and ``corrected`` (the parameter
        file's text with the changed values, comments kept), ``changes``, ``unwritten``.

    Raises
    ------
    OptionError
        Keyed by the log (a missing column, wrong units, time not increasing, a gap, too
        short, the wrong experiment) or ``--experiment``.
    ParameterError
        The corrected file does not validate.
    """
    from .analysis.identify import identify as _identify
    from .analysis.identify_file import corrected_file
    from .fileio import read_input

    params = _params(robot)
    texts = []
    for item in logs:
        if isinstance(item, tuple):
            texts.append(item)
            continue
        name = os.fspath(item)
        def fail(why: str, name: str = name) -> OptionError:
            return OptionError(name, why)

        data = read_input(item, fail=fail, expected="a CSV log").data
        texts.append((os.path.basename(name), data.decode("utf-8", "replace")))
    result = _identify(params, texts, experiment)
    text, changes, unwritten = corrected_file(params, result)
    return replace(result, corrected=text, changes=changes, unwritten=unwritten)


# --- telemetry logs: `balbot log` (documented in balbot_cli.firmware.telemetry)
from .firmware.telemetry import TelemetryDecoder as log_decoder  # noqa: E402,F401
from .firmware.telemetry import decode_log  # noqa: E402,F401
