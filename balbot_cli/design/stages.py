"""The design stage: design options in, the design of the robot's model out; the loop as
implemented with its latency, and its verdict (stable, and ready/fragile/unstable).

Each function chains the floors below it (model -> discretize -> DLQR; design and filter ->
loop as implemented -> verdict) and returns a frozen dataclass."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import DesignError, OptionError, ParameterError
from ..estimate.stage import FilterResult
from ..robot.model import ModelResult, build_model
from ..robot.params import ParamsFile
from .discretize import MAX_TS

if TYPE_CHECKING:  # heavy or unneeded at import time
    from .loop import ImplementedLoop, Verdict
    from .lqr import Design


# --------------------------------------------------------------------------- design
@dataclass(frozen=True)
class DesignOptions:
    """The design options shared by `design`, `export-*`, `simulate` and `report`.

    ``None`` takes the parameter file's ``[design]`` default (Bryson's rule for weights).
    ``weights`` (``--weights``): what the weights weigh, ``"discrete"`` (the sum over
    samples) or ``"continuous"`` (the integral over time, mapped exactly to the
    sampled-data cost: :mod:`balbot_cli.design.lqr`); ``None`` takes ``[design] weights``.
    """

    q: str | None = None
    qi: float | None = None
    r: float | None = None
    ts: float | None = None
    integral: bool = True
    weights: str | None = None

    def given(self) -> list[str]:
        """The command-line flags these options stand for (empty: all defaults)."""
        flags = [flag for flag, value in (("--q", self.q), ("--qi", self.qi), ("--r", self.r),
                                          ("--ts", self.ts), ("--weights", self.weights))
                 if value is not None]
        return flags if self.integral else [*flags, "--no-integral"]


def design_cost(params: ParamsFile, opts: DesignOptions = DesignOptions()) -> str:
    """What the design's weights weigh: ``opts.weights`` (``--weights``) or the file's
    ``[design] weights``; one of :data:`balbot_cli.design.lqr.COSTS`.

    Raises
    ------
    OptionError
        ``--weights`` not ``discrete`` or ``continuous``.
    """
    if opts.weights is None:
        return str(params.robot.design.weights)
    choices = ("discrete", "continuous")  # lqr.COSTS (not imported: numpy)
    if opts.weights not in choices:
        raise OptionError("--weights", f"expected {' or '.join(choices)}, got"
                          f" {opts.weights!r}")
    return opts.weights


@dataclass(frozen=True, eq=False)
class DesignResult:
    """The design of ``model``'s linearization (at the trim tilt ``theta_trim``: the
    state's ``theta`` is the tilt from it, the controller's tilt set-point is the trim)."""

    model: ModelResult
    design: Design

    @property
    def theta_trim(self) -> float:
        """The trim tilt [rad] (:attr:`balbot_cli.robot.model.ModelResult.theta_trim`)."""
        return self.model.theta_trim


def build_design(params: ParamsFile, opts: DesignOptions = DesignOptions()) -> DesignResult:
    """Model, exact ZOH at Ts, DLQR (with integral action unless ``opts.integral`` is off),
    the weights read as :func:`design_cost` says (``[design] weights``, ``--weights``)."""
    from ..robot.weights import _check_q
    from .lqr import Weights, bryson_weights, design_lqr, make_weights, parse_q

    d = params.robot.design
    cost = design_cost(params, opts)
    ts = d.ts if opts.ts is None else opts.ts
    if not (isinstance(ts, float | int) and math.isfinite(ts) and 0 < ts <= MAX_TS):
        raise OptionError("--ts", f"expected a sample time 0 < Ts <= {MAX_TS:g} s, got {ts!r}")
    defaults = bryson_weights(gamma_max=d.gamma_max, theta_max=d.theta_max, u_max=d.u_max,
                              rho=d.rho, integrator_weight=d.integrator_weight,
                              integral=opts.integral)
    if d.q is not None:  # [design] q replaces Bryson's Q (R and q_I still from the table)
        defaults = Weights(q=_check_q(d.q), qi=defaults.qi, r=defaults.r)
    weights = make_weights(q=None if opts.q is None else parse_q(opts.q), qi=opts.qi, r=opts.r,
                           defaults=defaults, integral=opts.integral)
    model = build_model(params)
    try:
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # the DesignError says what failed
            design = design_lqr(model.linear.A, model.linear.B, Ts=float(ts), weights=weights,
                                integral=opts.integral, cost=cost)
    except DesignError as exc:
        given = [flag for flag in opts.given() if flag != "--no-integral"]
        if given:
            raise OptionError("/".join(given), f"no stabilizing LQR design: {exc}") from None
        raise ParameterError(f"{params.source}: design: no stabilizing LQR design with the"
                             f" [design] defaults: {exc}", key="design",
                             source=params.source) from None
    return DesignResult(model=model, design=design)


def loop_latency(design_result: DesignResult, latency: float | None = None) -> float:
    """The latency a loop is built with [s]: ``latency`` (``--latency``) or the parameter
    file's (:attr:`balbot_cli.robot.params.Robot.latency`), checked against the sample time
    (:func:`balbot_cli.design.discretize.checked_latency`)."""
    from .discretize import checked_latency

    params = design_result.model.params
    return checked_latency(latency, params.robot.latency, design_result.design.Ts,
                           source=params.source)


def build_loop(design_result: DesignResult, filt: FilterResult, *,
               latency: float | None = None) -> ImplementedLoop:
    """The loop the controller closes with its estimator (see :mod:`balbot_cli.design.loop`), with
    the duty landing :func:`loop_latency` after the sampling instant.  With ``[estimator]
    kind = "kalman"`` the estimator is the steady-state Kalman filter
    (:func:`balbot_cli.design.kalman_loop.build_kalman_loop`; ``filt`` is not read)."""
    if design_result.model.params.robot.estimator.kind == "kalman":
        from .kalman_loop import build_kalman_loop

        return build_kalman_loop(design_result, latency=latency)
    return _complementary_loop(design_result, filt, latency=latency)


def _complementary_loop(design_result: DesignResult, filt: FilterResult, *,
                        latency: float | None = None) -> ImplementedLoop:
    from ..robot.sensors import imu_lever
    from .loop import implemented_loop

    robot, plant = design_result.model.params.robot, design_result.model.plant
    lm = design_result.model.linear
    return implemented_loop(design_result.design, filt.tilt, filt.velocity.N, A=lm.A, B=lm.B,
                            imu_height=imu_lever(robot.imu.position, plant.theta_trim),
                            gravity=plant.g, wheel_radius=plant.r,
                            latency=loop_latency(design_result, latency))


def build_verdict(design_result: DesignResult, filt: FilterResult, *,
                  latency: float | None = None) -> Verdict:
    """The verdict of the loop as implemented, with the latency: stable or not
    (:func:`balbot_cli.design.loop.verdict`) and ready, fragile or unstable
    (:func:`balbot_cli.design.readiness.readiness`, in ``verdict.readiness``); with ``kind =
    "kalman"`` the Kalman filter's (:func:`balbot_cli.design.kalman_loop.kalman_verdict`)."""
    if design_result.model.params.robot.estimator.kind == "kalman":
        return _kalman_verdict(design_result, latency=latency)
    return _complementary_verdict(design_result, filt, latency=latency)


#: The estimators `balbot design` judges side by side (``[estimator] kind``).
ESTIMATOR_KINDS = ("complementary", "kalman")


def estimator_verdicts(design_result: DesignResult, filt: FilterResult, *,
                       latency: float | None = None) -> dict[str, Verdict | str]:
    """The verdict of the loop as implemented with each estimator of
    :data:`ESTIMATOR_KINDS`, the same gains and latency: the complementary filter ``filt``
    and the Kalman filter of the file's ``[estimator]`` noise keys (what `balbot design`
    prints side by side; the file's ``kind`` is the one :func:`build_verdict` gives).  A
    Kalman filter the noise keys cannot make is, for a file of ``kind = "complementary"``,
    the reason (a string) instead of a verdict."""
    out: dict[str, Verdict | str] = {
        "complementary": _complementary_verdict(design_result, filt, latency=latency)}
    if design_result.model.params.robot.estimator.kind == "kalman":
        out["kalman"] = _kalman_verdict(design_result, latency=latency)
    else:  # the comparison row: a filter the file's noise keys cannot make is reported
        from ..errors import ParameterError

        try:
            out["kalman"] = _kalman_verdict(design_result, latency=latency)
        except ParameterError as exc:
            out["kalman"] = str(exc).split(": estimator: ", 1)[-1]
    return out


def _kalman_verdict(design_result: DesignResult, *, latency: float | None = None) -> Verdict:
    """:func:`balbot_cli.design.kalman_loop.kalman_verdict`, its refusal keyed to the file's
    ``[estimator]`` noise keys (a filter they cannot make)."""
    from ..errors import InputError, ParameterError
    from .kalman_loop import kalman_verdict

    try:
        return kalman_verdict(design_result, latency=latency)
    except InputError as exc:
        source = design_result.model.params.source
        reason = str(exc).removeprefix("kalman: ")
        raise ParameterError(
            f"{source}: estimator: {reason}: the noise keys input_noise, torque_noise,"
            " gyro_bias_walk must leave the filter something to trust (input_noise > 0,"
            " e.g. the default 0.018 V/sqrt(Hz))", key="estimator", source=source) from None


def _complementary_verdict(design_result: DesignResult, filt: FilterResult, *,
                           latency: float | None = None) -> Verdict:
    import dataclasses

    from .loop import verdict
    from .readiness import readiness

    loop = _complementary_loop(design_result, filt, latency=latency)
    v = verdict(loop, filt.tilt, filt.velocity.N)
    model = design_result.model
    ready = readiness(v, loop, design_result.design, A=model.linear.A, B=model.linear.B,
                      plant=model.plant, robot=model.params.robot)
    return dataclasses.replace(v, readiness=ready)
