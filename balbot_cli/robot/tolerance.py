"""Manufacturing tolerances: the ``[tolerance]`` table and the sampling of robots from it.

A real robot is not its parameter file.  ``[tolerance]`` gives, per physical quantity, a
spread; :func:`sample` draws ``N`` robots from it, each from its own random stream.

**Spreads** (each key of ``[tolerance]`` and of ``[tolerance.part.<name>]``):

``"±5 %"`` (or ``"+-5 %"``)
    uniform, ``nominal * (1 + U(-0.05, 0.05))``;
``"±2 mm"``
    uniform, ``nominal + U(-2 mm, 2 mm)`` (any unit of the quantity's kind);
``{ normal = "3 %" }`` / ``{ normal = "2 mm" }``
    normal, standard deviation 3 % of the nominal / 2 mm (not truncated);
``{ uniform = ["9.9 V", "12.6 V"] }`` (or the bare array ``["9.9 V", "12.6 V"]``)
    uniform between two absolute values; ``{ uniform = ["-10 %", "+5 %"] }`` between two
    relative offsets;
``0``
    no spread.

A quantity that must be positive (masses, lengths but heights, motor constants, friction,
battery voltage) is clipped to ``1e-6`` of its nominal value if a draw would make it
non-positive (only wide normal spreads get there).  Quantities that are nominally zero
(``imu_pitch``, ``gyro_bias``) need absolute spreads.

**Lab-grade defaults** (used for every key not given, and for all of them when the table
is absent; write ``0`` to switch one off):

=====================  ==================  ================================================
key                    default             why
=====================  ==================  ================================================
``mass``               ``"±2 %"``          parts weighed, or taken from datasheets
``com_height``         ``"±3 mm"``         CoM heights of parts are estimated
``wheel_radius``       ``"±0.5 mm"``       tyre compression and wear
``resistance``         ``"±10 %"``         DC-motor constants spread about 10 % unit to unit
``torque_constant``    ``"±10 %"``
``back_emf_constant``  ``"±10 %"``
``gearbox_friction``   ``"±30 %"``         friction is poorly known and temperature-dependent
``wheel_friction``     ``"±30 %"``
``battery``            3S LiPo range       3.3..4.2 V per cell of a nominal 3.7 V cell:
                                           ``{ uniform = ["-10.81 %", "+13.51 %"] }``
``imu_pitch``          ``"±2 deg"``        board glued on a few degrees off (about y)
``gyro_bias``          ``{ normal =        residual bias after the start-up calibration
                       "0.3 deg/s" }``
=====================  ==================  ================================================

``mass`` and ``com_height`` apply to every ``[[body]]`` part, the wheel and the rotor
(mirrored twins share their draw; the wheel's CoM stays on the axle);
``[tolerance.part.<name>]`` overrides them for the part named ``<name>``.

**Random streams.**  Run ``i`` of a batch seeded ``s`` draws its parameters from
``numpy.random.Generator(PCG64(SeedSequence(s, spawn_key=(i, 0))))`` and its sensor noise
from ``spawn_key=(i, 1)`` (:func:`run_streams`): run ``i`` is the same robot with the same
noise whatever ``N`` is and however the batch is cut into chunks.

This module imports nothing from the rest of balbot but :mod:`units` and :mod:`errors`
(the parameter schema imports it).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, WithJsonSchema

from ..errors import ParameterError
from .units import UNITS, UnitConversionError, to_si

__all__ = ["Spread", "Tolerance", "PartTolerance", "Parameter", "Samples", "parse_spread",
           "zero_tolerance", "DISPLAY", "parameters", "sample", "run_streams", "BATTERY_DEFAULT"]


#: How SI values are shown to people: unit -> (factor, shown unit).
DISPLAY = {"m": (1e3, "mm"), "kg": (1e3, "g"), "rad": (180.0 / math.pi, "deg"),
           "rad/s": (180.0 / math.pi, "deg/s")}


class Spread(BaseModel):
    """One parsed spread (SI).

    ``dist``: ``"uniform"`` or ``"normal"``; ``relative``: the numbers are fractions of
    the nominal value; ``lo``/``hi``: uniform bounds, offsets from the nominal value
    (``absolute = False``) or the values themselves (``absolute = True``); ``sigma``: the
    normal's standard deviation (offset).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, defer_build=True)

    dist: Literal["uniform", "normal"]
    relative: bool
    lo: float = 0.0
    hi: float = 0.0
    sigma: float = 0.0
    absolute: bool = False

    @property
    def zero(self) -> bool:
        return not self.absolute and self.lo == 0.0 and self.hi == 0.0 and self.sigma == 0.0

    def mean(self, nominal: float) -> float:
        """The mean of the drawn value (clipping ignored)."""
        if self.absolute:
            return 0.5 * (self.lo + self.hi)
        off = 0.5 * (self.lo + self.hi) if self.dist == "uniform" else 0.0
        return nominal * (1.0 + off) if self.relative else nominal + off

    def std(self, nominal: float) -> float:
        """The standard deviation of the drawn value (clipping ignored)."""
        s = (self.hi - self.lo) / math.sqrt(12.0) if self.dist == "uniform" else self.sigma
        return abs(nominal) * s if self.relative and not self.absolute else s

    def lowest(self, nominal: float) -> float:
        """The lowest value a draw takes: a uniform's lower bound, a normal's mean - 3 sigma."""
        if self.dist == "normal":
            return self.mean(nominal) - 3.0 * self.std(nominal)
        if self.absolute:
            return min(self.lo, self.hi)
        off = min(self.lo, self.hi)
        return nominal * (1.0 + off) if self.relative else nominal + off

    def draw(self, nominal: float, u: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Values from standard uniforms ``u`` in [0, 1) and standard normals ``z``."""
        if self.dist == "normal":
            off = self.sigma * z
        else:
            off = self.lo + (self.hi - self.lo) * u
        if self.absolute:
            return off
        return nominal * (1.0 + off) if self.relative else nominal + off

    def describe(self, unit: str) -> str:
        """Readable form, e.g. ``±5 %`` or ``normal σ = 2 mm`` (``unit``: the SI unit)."""
        scale, shown = DISPLAY.get(unit, (1.0, unit))

        def q(v: float) -> str:
            return f"{v * 100:.4g} %" if self.relative else f"{v * scale:.4g} {shown}"
        if self.zero:
            return "none"
        if self.dist == "normal":
            return f"normal σ = {q(self.sigma)}"
        if self.absolute:
            return f"uniform {self.lo * scale:.4g}..{self.hi * scale:.4g} {shown}"
        if self.lo == -self.hi:
            return f"±{q(self.hi)}"
        return f"uniform {q(self.lo)}..{q(self.hi)}"


_PCT = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*%\s*$")
_PM = ("±", "+-", "+/-")
_FORMS = ("accepted: \"±5 %\", \"±2 mm\", { normal = \"3 %\" }, { uniform = [lo, hi] } or 0")


def _percent(text: str) -> float | None:
    m = _PCT.match(text)
    return float(m.group(1)) / 100.0 if m else None


def _quantity(text: Any, kind: str) -> float:
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise ValueError(f"expected a quantity, got {text!r}; {_FORMS}")
    if not isinstance(text, str):
        if float(text) != 0.0:
            raise ValueError(f"a bare number must be 0 (got {text!r}): give a unit or %;"
                             f" {_FORMS}")
        return 0.0
    try:
        return to_si(text, kind)
    except UnitConversionError as exc:
        raise ValueError(str(exc)) from None


def _value(text: Any, kind: str) -> tuple[float, bool]:
    """``(number, relative)`` of ``"3 %"`` or ``"2 mm"``."""
    if isinstance(text, str):
        pct = _percent(text)
        if pct is not None:
            return pct, True
    return _quantity(text, kind), False


def parse_spread(value: Any, kind: str, *, zero_nominal: bool = False) -> Spread:
    """Parse one spread of a quantity of unit ``kind`` (module docstring); raises ValueError."""
    if isinstance(value, Spread):
        return value
    if isinstance(value, dict) and set(value) <= set(Spread.model_fields) and "dist" in value:
        return Spread(**value)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if float(value) != 0.0:
            raise ValueError(f"a bare number must be 0 (no spread), got {value!r}; {_FORMS}")
        return Spread(dist="uniform", relative=False)
    if isinstance(value, str):
        text = value.strip()
        prefix = next((p for p in _PM if text.startswith(p)), None)
        if prefix is None:
            pct = _percent(text)
            if (pct == 0.0) or (pct is None and _zero_quantity(text, kind)):
                return Spread(dist="uniform", relative=pct is not None)
            raise ValueError(f"{value!r} has no ± sign; {_FORMS}")
        half, rel = _value(text[len(prefix):], kind)
        if not (math.isfinite(half) and half >= 0):
            raise ValueError(f"the half-width must be finite and >= 0 (got {value!r})")
        _check_relative(rel, zero_nominal, value)
        return Spread(dist="uniform", relative=rel, lo=-half, hi=half)
    if isinstance(value, list):
        value = {"uniform": value}
    if isinstance(value, dict):
        if len(value) != 1 or next(iter(value)) not in ("normal", "uniform"):
            raise ValueError(f"expected a table with one key 'normal' or 'uniform', got"
                             f" {sorted(value)!r}; {_FORMS}")
        (key, arg), = value.items()
        if key == "normal":
            sigma, rel = _value(arg, kind)
            if not (math.isfinite(sigma) and sigma >= 0):
                raise ValueError(f"normal: the standard deviation must be >= 0 (got {arg!r})")
            _check_relative(rel, zero_nominal, arg)
            return Spread(dist="normal", relative=rel, sigma=sigma)
        if not isinstance(arg, list) or len(arg) != 2:
            raise ValueError(f"uniform: expected two bounds [lo, hi], got {arg!r}")
        (lo, rel_lo), (hi, rel_hi) = _value(arg[0], kind), _value(arg[1], kind)
        if rel_lo != rel_hi:
            raise ValueError(f"uniform: give both bounds in % or both with a unit, got {arg!r}")
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ValueError(f"uniform: expected finite bounds with lo <= hi, got {arg!r}")
        _check_relative(rel_lo, zero_nominal, arg)
        if rel_lo:
            return Spread(dist="uniform", relative=True, lo=lo, hi=hi)
        return Spread(dist="uniform", relative=False, lo=lo, hi=hi, absolute=True)
    raise ValueError(f"expected a spread, got {value!r}; {_FORMS}")


def _zero_quantity(text: str, kind: str) -> bool:
    try:
        return to_si(text, kind) == 0.0
    except UnitConversionError:
        return False


def _check_relative(rel: bool, zero_nominal: bool, given: Any) -> None:
    if rel and zero_nominal:
        raise ValueError(f"this quantity is nominally 0, so a spread in % means nothing"
                         f" (got {given!r}): give it with a unit")


def _spec(kind: str, *, zero_nominal: bool = False) -> Any:
    def convert(value: Any) -> Any:
        return parse_spread(value, kind, zero_nominal=zero_nominal)

    return Annotated[Spread, BeforeValidator(convert), WithJsonSchema({
        "anyOf": [{"type": "string"}, {"type": "number"}, {"type": "array"},
                  {"type": "object"}],
        "description": f"spread of {UNITS[kind].description} [{UNITS[kind].si}]: \"±5 %\","
                       " \"±2 mm\", { normal = \"3 %\" }, { uniform = [lo, hi] } or 0"})]


def _u(half: float) -> Spread:
    return Spread.model_construct(dist="uniform", relative=True, lo=-half, hi=half)


#: 3S LiPo: 3.3 V (empty) to 4.2 V (full) per cell of a nominal 3.7 V cell.
BATTERY_DEFAULT = Spread.model_construct(
    dist="uniform", relative=True, lo=3.3 / 3.7 - 1.0, hi=4.2 / 3.7 - 1.0)


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True,
                              defer_build=True)


class PartTolerance(_Table):
    """Overrides for one part (``[tolerance.part.<name>]``)."""

    mass: _spec("mass") | None = None
    com_height: _spec("length") | None = None


class Tolerance(_Table):
    """The ``[tolerance]`` table: one spread per physical quantity (module docstring)."""

    mass: _spec("mass") = _u(0.02)
    com_height: _spec("length") = Spread.model_construct(
        dist="uniform", relative=False, lo=-3e-3, hi=3e-3)
    wheel_radius: _spec("length") = Spread.model_construct(
        dist="uniform", relative=False, lo=-5e-4, hi=5e-4)
    resistance: _spec("resistance") = _u(0.10)
    torque_constant: _spec("torque_constant") = _u(0.10)
    back_emf_constant: _spec("back_emf_constant") = _u(0.10)
    gearbox_friction: _spec("rotational_damping") = _u(0.30)
    wheel_friction: _spec("rotational_damping") = _u(0.30)
    battery: _spec("voltage") = BATTERY_DEFAULT
    imu_pitch: _spec("angle", zero_nominal=True) = Spread.model_construct(
        dist="uniform", relative=False, lo=-math.radians(2.0), hi=math.radians(2.0))
    gyro_bias: _spec("angular_velocity", zero_nominal=True) = Spread.model_construct(
        dist="normal", relative=False, sigma=math.radians(0.3))
    part: dict[str, PartTolerance] = Field(default_factory=dict)


_ZERO = Spread.model_construct(dist="uniform", relative=False)


def zero_tolerance() -> Tolerance:
    """Every spread zero: each sampled robot is the nominal one."""
    return Tolerance(**{k: _ZERO for k in Tolerance.model_fields if k != "part"})


# --------------------------------------------------------------------------- sampling
@dataclass(frozen=True)
class Parameter:
    """One sampled quantity: ``name`` (column name), unit (SI), nominal value, spread,
    ``key`` (the ``[tolerance]`` key it came from), ``positive`` (clipped above 0)."""

    name: str
    unit: str
    nominal: float
    spread: Spread
    key: str
    positive: bool


@dataclass(frozen=True, eq=False)
class Samples:
    """``values[j, p]``: parameter ``p`` of run ``runs[j]`` (SI)."""

    parameters: tuple[Parameter, ...]
    runs: np.ndarray
    seed: int
    values: np.ndarray

    def column(self, name: str) -> np.ndarray:
        return self.values[:, [p.name for p in self.parameters].index(name)]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)


def parameters(robot: Any, tol: Tolerance, *, nominal_motor: Any) -> tuple[Parameter, ...]:
    """The sampled quantities of ``robot`` (a :class:`balbot_cli.robot.params.Robot`), in a fixed
    order; ``nominal_motor`` its :class:`balbot_cli.robot.plant.MotorModel`.

    Raises ParameterError naming ``tolerance.part.<name>`` for a part that does not exist.
    """
    names = [p.name for p in robot.body] + [robot.wheel.name, robot.rotor.name]
    for name in tol.part:
        if name not in names:
            raise ParameterError(f"tolerance.part.{name}: no part is named {name!r}; parts:"
                                 f" {', '.join(names)}", key=f"tolerance.part.{name}")
    out: list[Parameter] = []

    def spread(part: str, what: str) -> Spread:
        over = tol.part.get(part)
        value = getattr(over, what) if over is not None else None
        return value if value is not None else getattr(tol, what)

    for p in robot.body:
        out.append(Parameter(f"mass[{p.name}]", "kg", p.mass, spread(p.name, "mass"), "mass",
                             True))
        out.append(Parameter(f"com_height[{p.name}]", "m", p.com[2],
                             spread(p.name, "com_height"), "com_height", False))
    w, r = robot.wheel, robot.rotor
    out.append(Parameter(f"mass[{w.name}]", "kg", w.mass, spread(w.name, "mass"), "mass", True))
    if r.mass > 0:  # a lumped rotor (mass 0, spin inertia only) has neither
        out.append(Parameter(f"mass[{r.name}]", "kg", r.mass, spread(r.name, "mass"), "mass",
                             True))
        out.append(Parameter(f"com_height[{r.name}]", "m", r.com[2],
                             spread(r.name, "com_height"), "com_height", False))
    m = nominal_motor
    out += [
        Parameter("wheel_radius", "m", w.rolling_radius, tol.wheel_radius, "wheel_radius", True),
        Parameter("resistance", "ohm", m.R_a, tol.resistance, "resistance", True),
        Parameter("torque_constant", "N*m/A", m.k_t, tol.torque_constant, "torque_constant",
                  True),
        Parameter("back_emf_constant", "V*s/rad", m.k_e, tol.back_emf_constant,
                  "back_emf_constant", True),
        Parameter("gearbox_friction", "N*m*s/rad", robot.friction.gearbox,
                  tol.gearbox_friction, "gearbox_friction", True),
        Parameter("wheel_friction", "N*m*s/rad", robot.friction.wheel, tol.wheel_friction,
                  "wheel_friction", True),
        Parameter("battery", "V", robot.battery.voltage, tol.battery, "battery", True),
        Parameter("imu_pitch", "rad", 0.0, tol.imu_pitch, "imu_pitch", False),
        Parameter("gyro_bias", "rad/s", 0.0, tol.gyro_bias, "gyro_bias", False),
    ]
    return tuple(out)


def run_streams(seed: int, run: int) -> tuple[np.random.Generator, np.random.Generator]:
    """The parameter and the noise generator of run ``run`` of a batch seeded ``seed``."""
    return (np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(run, 0)))),
            np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(run, 1)))))


def sample(params: tuple[Parameter, ...], seed: int, runs: np.ndarray | range) -> Samples:
    """Draw the parameters of runs ``runs`` (indices >= 0) of the batch seeded ``seed``.

    Each run draws ``P`` standard uniforms then ``P`` standard normals from its own
    parameter stream (:func:`run_streams`), one pair per parameter whatever its spread.
    """
    runs = np.asarray(list(runs) if isinstance(runs, range) else runs, dtype=np.int64)
    n_p = len(params)
    u = np.empty((runs.size, n_p))
    z = np.empty((runs.size, n_p))
    for j, i in enumerate(runs.tolist()):
        ss = np.random.SeedSequence(int(seed), spawn_key=(int(i), 0))
        g = np.random.Generator(np.random.PCG64(ss))
        u[j] = g.random(n_p)
        z[j] = g.standard_normal(n_p)
    values = np.empty((runs.size, n_p))
    for k, p in enumerate(params):
        v = p.spread.draw(p.nominal, u[:, k], z[:, k])
        if p.positive:
            v = np.maximum(v, 1e-6 * abs(p.nominal))
        values[:, k] = v
    return Samples(parameters=params, runs=runs, seed=int(seed), values=values)
