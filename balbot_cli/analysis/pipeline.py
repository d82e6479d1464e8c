"""One function per command: parameter file in, result objects out.

Each ``build_*`` function chains the stages below it (params -> bodies -> plant ->
discretize -> design ...) and returns a frozen dataclass; ``*_to_dict`` and
``render_*`` turn results into JSON-ready dicts and readable text.  Nothing here
prints or writes files.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .. import __version__
from ..design.discretize import MAX_TS
from ..errors import DesignError, OptionError, ParameterError
from ..render.text import heading, matrix, num, table
from ..robot.bodies import RobotBodies, robot_bodies
from ..robot.params import ParamsFile
from ..robot.plant import STATE_UNITS, STATES, LinearModel, PlantParams, linear_model, plant_params
from ..warnings import BalbotWarning

if TYPE_CHECKING:  # heavy or unneeded at import time
    from ..design.loop import ImplementedLoop, Verdict
    from ..design.lqr import Design
    from ..estimate.filters import ComplementaryFilter, VelocityFilter
    from ..firmware.controller import ControllerConfig

__all__ = [
    "ModelResult", "build_model", "model_to_dict", "render_model", "poles_list",
    "DesignOptions", "DesignResult", "build_design", "resolve_design", "design_file_dict",
    "load_design_file",
    "FilterOptions", "FilterResult", "build_filter", "filter_to_json", "controller_config",
    "build_loop", "build_verdict", "resolve_controller", "loop_latency", "firmware_config",
]


@dataclass(frozen=True, eq=False)
class ModelResult:
    params: ParamsFile
    bodies: RobotBodies
    plant: PlantParams
    linear: LinearModel


def build_model(params: ParamsFile) -> ModelResult:
    """Composite body, plant constants and linear model of a validated parameter file."""
    try:
        bodies = robot_bodies(params.robot)
        plant = plant_params(params.robot, bodies)
        linear = linear_model(plant)
    except ParameterError as exc:  # model-level checks: name the file like schema errors
        if exc.source is not None:
            raise
        raise ParameterError(f"{params.source}: {exc}", key=exc.key,
                             source=params.source) from None
    return ModelResult(params=params, bodies=bodies, plant=plant, linear=linear)


def poles_list(poles: np.ndarray) -> list[list[float]]:
    """Complex poles as JSON ``[re, im]`` pairs (``-0.0`` normalized to ``0.0``)."""
    return [[float(p.real) + 0.0, float(p.imag) + 0.0] for p in np.asarray(poles, complex)]


def _lists(a: np.ndarray) -> list:
    """Nested lists; NaN (a moment a lumped part leaves out) as JSON null."""
    arr = np.asarray(a, dtype=float) + 0.0
    if not np.isnan(arr).any():
        return arr.tolist()
    return np.where(np.isnan(arr), None, arr.astype(object)).tolist()


def model_to_dict(result: ModelResult) -> dict:
    """JSON-ready model (SI units): ``body.*``, ``model.*``, ``motor.*``, metadata."""
    b = result.bodies.body
    lm = result.linear
    p = result.plant
    return {
        "robot": result.params.robot.name,
        "params_sha256": result.params.sha256,
        "tool": f"balbot {__version__}",
        "body": {
            "mass": b.mass,
            "com": _lists(b.com),
            "inertia": _lists(b.inertia),
            "parts": [
                {"name": part.name, "mass": part.mass, "com": _lists(part.com),
                 "inertia": _lists(part.inertia)}
                for part in result.bodies.parts
            ],
        },
        "wheel": {"mass": p.m_w, "inertia_yy": p.I_w, "radius": p.r, "distance": p.w},
        "rotor": {"mass": p.m_rot, "inertia_yy": p.I_rot, "z": p.z_rot},
        "motor": {"R_a": p.motor.R_a, "k_t": p.motor.k_t, "k_e": p.motor.k_e,
                  "B_m": p.motor.B_m, "gear_ratio": p.N, "B_gearbox": p.B, "B_wheel": p.B_w},
        "model": {
            "states": list(STATES),
            "state_units": list(STATE_UNITS),
            "input": "u_a",
            "input_unit": "V",
            "M": _lists(lm.M),
            "Fv": _lists(lm.Fv),
            "Fv_motor": _lists(lm.Fv_motor),
            "G": _lists(lm.G),
            "A": _lists(lm.A),
            "B": _lists(lm.B),
            "poles": poles_list(lm.poles),
            "controllable": lm.controllable,
        },
        "yaw": _yaw_dict(result),
    }


def _yaw_dict(result: ModelResult) -> dict:
    """The ``yaw`` object of ``model --json``: the yaw model and its PI (or why no PI)."""
    from ..robot.yaw import yaw_design, yaw_design_to_dict, yaw_model, yaw_model_to_dict

    try:
        ym = yaw_model(result.params.robot, result.bodies, result.plant)
    except ParameterError as exc:  # a lumped part without Izz: the planar model stands
        return {"error": str(exc)}
    out = yaw_model_to_dict(ym)
    try:
        out["pi"] = yaw_design_to_dict(yaw_design(result.params.robot, ym))
    except DesignError as exc:
        out["pi"] = {"error": str(exc)}
    return out


def _yaw_text(result: ModelResult) -> str:
    from ..robot.yaw import render_yaw_design, render_yaw_model, yaw_design, yaw_model

    try:
        ym = yaw_model(result.params.robot, result.bodies, result.plant)
    except ParameterError as exc:
        return heading("Yaw model") + f"\nno yaw model: {exc}"
    try:
        pi = render_yaw_design(yaw_design(result.params.robot, ym))
    except DesignError as exc:
        pi = heading("Yaw PI") + f"\nno design: {exc}"
    return render_yaw_model(ym) + "\n\n" + pi


def render_model(result: ModelResult) -> str:
    """Readable tables: parts, composite body (g*m^2, mm), M, Fv, G, A, B, poles."""
    bodies, p, lm = result.bodies, result.plant, result.linear
    rows = []
    for part in (*bodies.parts, bodies.wheel, bodies.rotor):
        c = part.com * 1e3
        i = np.diag(part.inertia) * 1e3
        rows.append([part.name, num(part.mass * 1e3, ".5g"),
                     *(num(v, ".4g") for v in c), *(num(v, ".4g") for v in i)])
    parts = table(["part", "mass g", "x mm", "y mm", "z mm", "Ixx g*m2", "Iyy g*m2", "Izz g*m2"],
                  rows)
    b = bodies.body
    body = "\n".join([
        f"mass           {num(b.mass, '.6g')} kg",
        "centre of mass " + ", ".join(num(v * 1e3, ".6g") for v in b.com) + " mm  (x, y, z)",
        matrix("inertia about the CoM", b.inertia * 1e3, unit="g*m^2"),
    ])
    motor = table(
        ["constant", "value", "unit"],
        [["R_a", num(p.motor.R_a), "ohm"], ["k_t", num(p.motor.k_t), "N*m/A"],
         ["k_e", num(p.motor.k_e), "V*s/rad"], ["B_m (motor side)", num(p.motor.B_m), "N*m*s/rad"],
         ["N (gear ratio)", num(p.N), "-"], ["B = B_gearbox + N^2 B_m", num(p.B), "N*m*s/rad"],
         ["B_w (rolling)", num(p.B_w), "N*m*s/rad"], ["l (body CoM height)", num(p.l), "m"],
         ["r (wheel radius)", num(p.r), "m"], ["w (wheel distance)", num(p.w), "m"]],
        align="lrl",
    )
    pole_rows = []
    for s in lm.poles:
        kind = ("unstable" if s.real > 1e-9 else "marginal (integrator)" if abs(s.real) <= 1e-9
                else "stable")
        pole_rows.append([num(s.real), num(s.imag), kind])
    poles = table(["Re [1/s]", "Im [1/s]", "stability"], pole_rows, align="rrl")
    ctrb = ("controllable" if lm.controllable
            else f"NOT controllable (rank {lm.controllability_rank} of 4)")
    return "\n\n".join([
        f"robot: {result.params.robot.name}   ({result.params.source}, sha256"
        f" {result.params.sha256[:12]})",
        heading("Parts (body frame {b}; inertia about each part's CoM)") + "\n" + parts,
        heading("Composite body (chassis + battery + stators)") + "\n" + body,
        heading("Actuator and model constants") + "\n" + motor,
        heading("Linearized model  M q'' + Fv' q' + G q = tau'") + "\n"
        + "\n".join([matrix("M", lm.M, unit="kg*m^2"),
                     matrix("Fv (without back-EMF)", lm.Fv, unit="N*m*s/rad"),
                     matrix("Fv' (with back-EMF)", lm.Fv_motor, unit="N*m*s/rad"),
                     matrix("G", lm.G, unit="N*m/rad")]),
        heading("State space  x = [gamma, theta, gamma_dot, theta_dot], u = u_a [V]") + "\n"
        + matrix("A", lm.A) + "\n" + matrix("B", lm.B),
        heading("Open-loop poles") + "\n" + poles + f"\n(A, B) is {ctrb}",
        _yaw_text(result),
    ]) + "\n"


# --------------------------------------------------------------------------- design
@dataclass(frozen=True)
class DesignOptions:
    """The design options shared by `design`, `export-*`, `simulate` and `report`.

    ``None`` takes the parameter file's ``[design]`` default (Bryson's rule for weights).
    """

    q: str | None = None
    qi: float | None = None
    r: float | None = None
    ts: float | None = None
    integral: bool = True

    def given(self) -> list[str]:
        """The command-line flags these options stand for (empty: all defaults)."""
        flags = [flag for flag, value in (("--q", self.q), ("--qi", self.qi), ("--r", self.r),
                                          ("--ts", self.ts)) if value is not None]
        return flags if self.integral else [*flags, "--no-integral"]


@dataclass(frozen=True, eq=False)
class DesignResult:
    model: ModelResult
    design: Design


def build_design(params: ParamsFile, opts: DesignOptions = DesignOptions()) -> DesignResult:
    """Model, exact ZOH at Ts, DLQR (with integral action unless ``opts.integral`` is off)."""
    from ..design.lqr import Weights, _check_q, bryson_weights, design_lqr, make_weights, parse_q

    d = params.robot.design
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
                                integral=opts.integral)
    except DesignError as exc:
        given = [flag for flag in opts.given() if flag != "--no-integral"]
        if given:
            raise OptionError("/".join(given), f"no stabilizing LQR design: {exc}") from None
        raise ParameterError(f"{params.source}: design: no stabilizing LQR design with the"
                             f" [design] defaults: {exc}", key="design",
                             source=params.source) from None
    return DesignResult(model=model, design=design)


def resolve_design(params: ParamsFile, opts: DesignOptions = DesignOptions(),
                   design_file: Path | None = None) -> DesignResult:
    """A saved design (``--design FILE``, hash-checked) or a new one from ``opts``.

    Raises
    ------
    OptionError
        When a design file is combined with design options: the saved design fixes the
        weights, Ts and integral action, so the options would be silently ignored.
    """
    if design_file is None:
        return build_design(params, opts)
    given = opts.given()
    if given:
        raise OptionError("--design", f"cannot be combined with {', '.join(given)} (the saved"
                          " design fixes the weights, Ts and integral action)")
    return load_design_file(Path(design_file), params)


DESIGN_FILE_KIND = "balbot-design"


def design_file_dict(result: DesignResult) -> dict:
    """What ``balbot design -o FILE`` saves: the design and the parameter file's SHA-256."""
    from ..design.lqr import design_to_dict

    return {
        "kind": DESIGN_FILE_KIND,
        "tool": f"balbot {__version__}",
        "robot": result.model.params.robot.name,
        "params_sha256": result.model.params.sha256,
        "design": design_to_dict(result.design),
    }


#: Relative and absolute tolerance between a saved number and its recomputed value.
DESIGN_FILE_RTOL, DESIGN_FILE_ATOL = 1e-6, 1e-9


def load_design_file(path: Path, params: ParamsFile) -> DesignResult:
    """Read a saved design; refuse it when it was made from other parameters or edited.

    Only the design's inputs are taken from the file (``Ts``, ``weights``,
    ``integral``): the design is recomputed from them and this model, and every other
    saved field (``Phi`` ... ``poles``, ``pole_info``, ``margins``, ``dare_residual``) must
    equal its recomputed value within :data:`DESIGN_FILE_RTOL`/:data:`DESIGN_FILE_ATOL`.
    The returned design is the recomputed one: nothing shown or exported is read unchecked.

    Raises
    ------
    OptionError
        ``--design: ...`` for a missing, unreadable, oversized, too deeply nested or
        foreign file, a hash mismatch, or a field (named) that does not match.
    """
    from ..design.lqr import design_lqr, design_to_dict, make_weights
    from ..fileio import check_nesting, read_input

    label = str(path)

    def fail(why: str) -> OptionError:
        return OptionError("--design", f"{label}: {why}")

    def refuse(why: str) -> OptionError:
        return fail(f"{why}; the file was edited or is corrupt (redo `balbot design -o`)")

    raw = read_input(path, fail=fail, expected="a balbot design file (JSON)").data
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise fail(f"not a balbot design file (not UTF-8 text, byte {exc.start})") from None
    check_nesting(text, syntax="json", fail=fail)
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, int digit limit
        raise fail(f"not a balbot design file ({exc})") from None
    if not isinstance(data, dict) or data.get("kind") != DESIGN_FILE_KIND:
        raise fail("not a balbot design file (write one with `balbot design -o FILE`)")
    if data.get("params_sha256") != params.sha256:
        raise OptionError(
            "--design", f"{label} was designed for parameters with SHA-256"
            f" {str(data.get('params_sha256'))[:12]}..., but {params.source} has"
            f" {params.sha256[:12]}...; redo `balbot design -o` with these parameters")
    extra = sorted(set(data) - {"kind", "tool", "robot", "params_sha256", "design"})
    if extra:
        raise refuse(f"unknown field {extra[0]!r}")
    if not isinstance(data.get("tool"), str):
        raise fail("incomplete design file (no 'tool')")
    if data.get("robot") != params.robot.name:
        raise refuse(f"robot = {_short(data.get('robot'))} is not this parameter file's"
                     f" robot name {params.robot.name!r}")
    d = data.get("design")
    if not isinstance(d, dict):
        raise fail("incomplete design file (no 'design' object)")
    for key in ("Ts", "weights", "integral"):
        if key not in d:
            raise fail(f"incomplete design file (no design.{key})")
    ts, integral, w = d["Ts"], d["integral"], d["weights"]
    if isinstance(ts, bool) or not isinstance(ts, int | float) or not (
            math.isfinite(ts) and 0 < ts <= MAX_TS):
        raise refuse(f"design.Ts = {_short(ts)} is not a sample time 0 < Ts <= {MAX_TS:g} s")
    if not isinstance(integral, bool):
        raise refuse(f"design.integral = {_short(integral)} is not true or false")
    if not isinstance(w, dict) or set(w) != {"q", "qi", "r"}:
        raise refuse("design.weights is not an object with q, qi and r")
    for key in ("q", "r"):
        if w[key] is None:
            raise refuse(f"design.weights.{key} is null")
    if (w["qi"] is None) == integral:
        raise refuse("design.weights.qi does not match design.integral (a number exactly"
                     " with integral action)")
    try:
        weights = make_weights(q=w["q"], qi=w["qi"], r=w["r"],
                               defaults=_NO_DEFAULTS, integral=integral)
    except OptionError as exc:
        raise refuse(f"design.weights.{exc.option.lstrip('-')}: {str(exc).split(': ', 1)[1]}"
                     ) from None
    model = build_model(params)
    try:
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            design = design_lqr(model.linear.A, model.linear.B, Ts=float(ts),
                                weights=weights, integral=integral)
    except DesignError as exc:
        raise refuse(f"its weights give no stabilizing design ({exc})") from None
    mismatch = _first_mismatch(d, design_to_dict(design), "design")
    if mismatch is not None:
        raise (fail if mismatch.startswith("incomplete") else refuse)(mismatch)
    return DesignResult(model=model, design=design)


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _first_mismatch(saved: object, expected: object, where: str) -> str | None:
    """The first field of ``saved`` that differs from ``expected`` (dotted path), or None."""
    if isinstance(expected, dict):
        if not isinstance(saved, dict):
            return f"{where} is not an object"
        for key in saved:
            if key not in expected:
                return f"unknown field {where}.{key}"
        for key, value in expected.items():
            if key not in saved:
                return f"incomplete design file (no {where}.{key})"
            found = _first_mismatch(saved[key], value, f"{where}.{key}")
            if found is not None:
                return found
        return None
    if isinstance(expected, list):
        if not isinstance(saved, list) or len(saved) != len(expected):
            return (f"{where} is not a list of {len(expected)}"
                    f" (got {_short(saved)})")
        for i, (s, e) in enumerate(zip(saved, expected, strict=True)):
            found = _first_mismatch(s, e, f"{where}[{i}]")
            if found is not None:
                return found
        return None
    if isinstance(expected, bool) or expected is None or isinstance(expected, str):
        if type(saved) is not type(expected) or saved != expected:
            return f"{where} = {_short(saved)} does not match the recomputed {_short(expected)}"
        return None
    # a number
    if isinstance(saved, bool) or not isinstance(saved, int | float) or not (
            abs(saved - expected) <= DESIGN_FILE_ATOL + DESIGN_FILE_RTOL * abs(expected)):
        return (f"{where} = {_short(saved)} does not match the value recomputed from the model,"
                f" Ts and weights ({expected:.9g})")
    return None


class _NoDefaults:
    q = (0.0, 0.0, 0.0, 0.0)
    qi = 0.0
    r = 1.0


_NO_DEFAULTS = _NoDefaults()  # every weight comes from the file (make_weights needs defaults)


# --------------------------------------------------------------------------- estimator
@dataclass(frozen=True)
class FilterOptions:
    """Options of `balbot filter`; ``None`` takes the ``[estimator]`` default."""

    order: int | None = None
    fc: float | None = None
    tc: float | None = None
    method: str | None = None


@dataclass(frozen=True, eq=False)
class FilterResult:
    tilt: ComplementaryFilter
    velocity: VelocityFilter


def build_filter(params: ParamsFile, opts: FilterOptions = FilterOptions(), *,
                 ts: float | None = None, for_controller: bool = True) -> FilterResult:
    """Complementary tilt filter and velocity filter at ``ts`` (default ``[design] ts``).

    Properties the chosen method loses (see
    :func:`~balbot_cli.estimate.filters.design_complementary`) are issued as
    :class:`~balbot_cli.warnings.BalbotWarning`.  With ``for_controller`` (every use
    except the analysis of `balbot filter`) an unstable filter is refused.
    """
    from ..estimate.filters import design_complementary, unstable_filter_message, velocity_filter

    e = params.robot.estimator
    ts_from_option = ts is not None and ts != params.robot.design.ts
    ts = params.robot.design.ts if ts is None else ts
    if opts.fc is not None and opts.tc is not None:
        raise OptionError("--fc", "give either --fc or --tc, not both")
    fc_from_file = opts.fc is None and opts.tc is None
    fc = e.crossover if fc_from_file else opts.fc
    try:
        tilt = design_complementary(order=e.order if opts.order is None else opts.order, Ts=ts,
                                    fc=fc, Tc=opts.tc,
                                    method=e.method if opts.method is None else opts.method)
    except OptionError as exc:
        if not (fc_from_file and exc.option == "--fc"):
            raise
        why = f" at --ts {ts:g} s" if ts_from_option else ""
        raise ParameterError(f"{params.source}: estimator.crossover{why}:"
                             f" {str(exc).removeprefix('--fc: ')}",
                             key="estimator.crossover", source=params.source) from None
    if for_controller and not tilt.stable:
        where = "--method" if opts.method else f"{params.source}: estimator.method"
        msg = unstable_filter_message(tilt, ts)
        if opts.method:
            raise OptionError("--method", msg)
        raise ParameterError(f"{where}: {msg}", key="estimator.method", source=params.source)
    for message in tilt.warnings:
        warnings.warn(message, BalbotWarning, stacklevel=2)
    return FilterResult(tilt=tilt, velocity=velocity_filter(e.window_samples(ts), ts))


def filter_to_json(result: FilterResult) -> dict:
    from ..estimate.filters import filter_to_dict

    return filter_to_dict(result.tilt, result.velocity)


def loop_latency(design_result: DesignResult, latency: float | None = None) -> float:
    """The latency a loop is built with [s]: ``latency`` (``--latency``) or the parameter
    file's (:attr:`balbot_cli.robot.params.Robot.latency`), checked against the sample time
    (:func:`balbot_cli.design.discretize.checked_latency`)."""
    from ..design.discretize import checked_latency

    params = design_result.model.params
    return checked_latency(latency, params.robot.latency, design_result.design.Ts,
                           source=params.source)


def build_loop(design_result: DesignResult, filt: FilterResult, *,
               latency: float | None = None) -> ImplementedLoop:
    """The loop the controller closes with its estimator (see :mod:`balbot_cli.design.loop`), with
    the duty landing :func:`loop_latency` after the sampling instant."""
    from ..design.loop import implemented_loop

    robot, plant = design_result.model.params.robot, design_result.model.plant
    lm = design_result.model.linear
    return implemented_loop(design_result.design, filt.tilt, filt.velocity.N, A=lm.A, B=lm.B,
                            imu_height=robot.imu.position[2], gravity=plant.g,
                            wheel_radius=plant.r,
                            latency=loop_latency(design_result, latency))


def resolve_controller(params: ParamsFile, design_opts: DesignOptions | None = None,
                       design_file: Path | None = None,
                       filter_opts: FilterOptions | None = None
                       ) -> tuple[DesignResult, FilterResult]:
    """The design (:func:`resolve_design`: a saved one or a new one) and its estimator at the
    design's ``Ts`` (:func:`build_filter`): what every command that runs a controller needs."""
    dr = resolve_design(params, design_opts or DesignOptions(), design_file)
    return dr, build_filter(params, filter_opts or FilterOptions(), ts=dr.design.Ts)


def build_verdict(design_result: DesignResult, filt: FilterResult, *,
                  latency: float | None = None) -> Verdict:
    """The verdict of the loop as implemented, with the latency: stable or not
    (:func:`balbot_cli.design.loop.verdict`) and ready, fragile or unstable
    (:func:`balbot_cli.design.readiness.readiness`, in ``verdict.readiness``)."""
    import dataclasses

    from ..design.loop import verdict
    from ..design.readiness import readiness

    loop = build_loop(design_result, filt, latency=latency)
    v = verdict(loop, filt.tilt, filt.velocity.N)
    model = design_result.model
    ready = readiness(v, loop, design_result.design, A=model.linear.A, B=model.linear.B,
                      plant=model.plant, robot=model.params.robot)
    return dataclasses.replace(v, readiness=ready)


# --------------------------------------------------------------------------- controller
def _pwm_bits(robot) -> int:
    """PWM resolution in bits (the ceiling for a ``max_code`` range such as 400)."""
    if robot.pwm.bits is not None:
        return robot.pwm.bits
    return max(1, int(robot.pwm.top).bit_length())


def controller_config(design_result: DesignResult, filt: FilterResult, *,
                      anti_windup: bool = True) -> ControllerConfig:
    """The discrete controller of a design and its estimator, with the robot's limits."""
    from ..estimate.filters import EstimatorConfig, YawPI
    from ..firmware.controller import ControllerConfig
    from ..robot.yaw import yaw_gains

    robot = design_result.model.params.robot
    plant = design_result.model.plant
    d = design_result.design
    yaw = yaw_gains(robot, design_result.model.bodies, plant, d.Ts)
    est = EstimatorConfig(Ts=d.Ts, filter=filt.tilt, velocity_window=filt.velocity.N,
                          gear_ratio=plant.N, counts_per_rev=robot.encoder.counts_per_rev,
                          wheel_radius=plant.r, wheel_distance=plant.w,
                          mounting=robot.imu.mounting)
    return ControllerConfig(Ts=d.Ts, K=np.asarray(d.K), Ki=d.Ki, Nx=np.asarray(d.Nx), Nu=d.Nu,
                            v_max=robot.battery.limit, pwm_bits=_pwm_bits(robot),
                            wheel_radius=plant.r, estimator=est,
                            yaw=YawPI(kp=yaw.kp, ki=yaw.ki, Ts=d.Ts),
                            anti_windup=anti_windup, pwm_max=robot.pwm.top,
                            v_bus=robot.battery.voltage)


def firmware_config(design_result: DesignResult, cfg: ControllerConfig):
    """The exported firmware's arming, checks, limits and set-point ramps
    (:class:`balbot_cli.firmware.controller.FirmwareConfig`, ramps from ``[setpoints]``): what the C
    runs, and what ``simulate`` runs with it."""
    from ..firmware.bundle import speed_limit
    from ..firmware.controller import FirmwareConfig

    robot, plant = design_result.model.params.robot, design_result.model.plant
    return FirmwareConfig.for_robot(
        float(cfg.nominal_v_bus), float(plant.g), float(cfg.Ts),
        gyro_full_scale=float(robot.imu.gyroscope.full_scale),
        top_speed=speed_limit(plant, float(cfg.v_max)), wheel_distance=float(plant.w),
        setpoints=robot.setpoints)
