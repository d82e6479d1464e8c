"""The robot parameter file: pydantic v2 schema, TOML loading, unit conversion.

Every table forbids unknown keys; every value is checked (positive masses and
lengths, finite numbers, consistent motor data).  A value may be a plain SI
number or a string with a unit (``"68 mm"``), converted with :mod:`balbot_cli.robot.units`.

Errors are raised as :class:`~balbot_cli.errors.ParameterError` with the dotted
key path, e.g. ``wheel.shape.radius: must be greater than 0 (got -0.034)``.

Frames and conventions (the lab handout): body frame {b} on the wheel axis midway
between the wheels, y toward the left wheel, z toward the body's centre of mass,
x by the right-hand rule.  A part with ``mirror = true`` is the *left* part
(y > 0) and gets a right twin at -y.

*Size.* Over 800 lines: the schema tables (parts, motor, sensors, [timing], [setpoints],
[requirements]), the pickle cache and the error messages; the tables are one pydantic model
and its validators refer to each other.
"""

from __future__ import annotations

import hashlib
import math
import re
import tomllib
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictBool,
    ValidationError,
    model_validator,
)

from ..errors import ParameterError
from ..warnings import BalbotWarning
from .paramfile import (
    DEFAULT_PARAMS_NAME,
    MAX_WINDOW,
    PRESETS,
    default_params_text,
    preset_text,
    read_params,
    window_samples,
)
from .tolerance import Tolerance
from .units import UnitConversionError, parse_ratio, to_si

__all__ = [
    "Robot",
    "Part",
    "Box",
    "Cylinder",
    "Moments",
    "Wheel",
    "Motor",
    "MotorDatasheet",
    "MotorConstantsSpec",
    "ParamsFile",
    "load_params",
    "parse_params",
    "default_params_text",
    "preset_text",
    "PRESETS",
    "plausibility",
    "DEFAULT_PARAMS_NAME",
    "json_schema",
    "unit_of",
    "IMU_CHIPS",
    "ImuChipSpec",
]



# --------------------------------------------------------------------------- quantities
#: Accepted magnitudes (SI) of the body quantities and gravity: (smallest positive, largest
#: |value|).  A positive one (``gt`` >= 0) lies in (lo, hi); any other has ``|value| <= hi``.
#: Bounds far beyond any balancing robot, near enough that no inertia or ratio overflows.
#: (Other kinds are bounded where they are used: ``_derived`` names the key of a value whose
#: derived constant overflows.)
MAGNITUDES: dict[str, tuple[float, float]] = {
    "length": (1e-6, 100.0),
    "mass": (1e-6, 1e4),
    "inertia": (1e-15, 1e4),
    "acceleration": (1e-6, 1e6),  # gravity, accelerometer ranges, set-point acceleration
}


def _g(v: float) -> str:
    """``1e-06`` as ``1e-6``."""
    return f"{v:g}".replace("e-0", "e-").replace("e+0", "e").replace("e+", "e")


def _in_range(kind: str, value: Any, positive: bool) -> Any:
    """``value`` (an SI number) when its magnitude is accepted for ``kind``, else ValueError
    naming the range (non-finite numbers and the sign are left to the field's checks)."""
    if kind not in MAGNITUDES or isinstance(value, bool) or not isinstance(value, (int, float)):
        return value
    from .units import UNITS

    unit = UNITS[kind]
    lo, hi = MAGNITUDES[kind]
    si = "" if unit.si == "dimensionless" else f" {unit.si}"
    try:
        v = float(value)
    except OverflowError:
        v = math.inf
    if isinstance(value, float) and not math.isfinite(value):
        return value
    if positive:
        if v > 0 and not lo < v < hi:
            raise ValueError(f"expected {unit.description} in ({_g(lo)}{si}, {_g(hi)}{si}),"
                             f" got {_g(v)}{si}")
    elif abs(v) > hi:
        raise ValueError(f"expected {unit.description} of magnitude at most {_g(hi)}{si},"
                         f" got {_g(v)}{si}")
    return value


#: How a gear ratio may be written (``ratio=True`` quantities).
_RATIO_SPELLINGS = "a gear ratio is a number (30) or a ratio (\"30:1\" or \"1:30\", both 30)"


def _quantity(kind: str, positive: bool = False, ratio: bool = False):
    """A BeforeValidator that turns a unit string into an SI float (of accepted magnitude);
    with ``ratio``, ``"30:1"`` and ``"1:30"`` too (:func:`~balbot_cli.robot.units.parse_ratio`)."""

    def convert(value: Any) -> Any:
        if isinstance(value, bool):
            raise ValueError("must be a number or a string with a unit, not a boolean")
        written = value
        if isinstance(value, str):
            try:
                reduction = parse_ratio(value) if ratio else None
                value = reduction if reduction is not None else to_si(value, kind)
            except UnitConversionError as exc:
                raise ValueError(f"{exc}; {_RATIO_SPELLINGS}" if ratio else str(exc)) from None
        try:
            return _in_range(kind, value, positive)
        except ValueError as exc:
            from .units import likely_intent

            lo, hi = MAGNITUDES[kind]
            intent = likely_intent(written, kind, lambda v: lo < abs(v) < hi)
            if intent is None:
                raise
            raise ValueError(f'{exc}; did you mean "{intent[0]}"?') from None

    convert.unit_kind = kind  # type: ignore[attr-defined]  # read by unit_of()
    return BeforeValidator(convert)


def Q(kind: str, *, ratio: bool = False, **constraints: Any) -> Any:  # noqa: N802 - a type
    """``Annotated[float, ...]`` for a quantity of ``kind`` with Field constraints
    (``ratio``: a gear ratio, which may also be written ``"30:1"``).

    The SI unit also goes into the JSON Schema (``"unit"``) for editors and readers.
    """
    from .units import UNITS

    positive = "gt" in constraints and constraints["gt"] >= 0
    return Annotated[float, _quantity(kind, positive, ratio),
                     Field(json_schema_extra={"unit": UNITS[kind].si}, **constraints)]


def unit_of(field: Any) -> str | None:
    """The unit kind (a key of :data:`balbot_cli.robot.units.UNITS`) of a schema field or type."""
    import typing

    if isinstance(field, BeforeValidator):
        return getattr(field.func, "unit_kind", None)
    for item in (*getattr(field, "metadata", ()), *getattr(field, "__metadata__", ())):
        kind = unit_of(item)
        if kind:
            return kind
    annotation = getattr(field, "annotation", None)
    for arg in (*typing.get_args(field), *((annotation,) if annotation is not None else ())):
        kind = unit_of(arg)
        if kind:
            return kind
    return None


def _strict_int(value: Any) -> Any:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"must be an integer (got {value!r})")
    return value


Int = Annotated[int, BeforeValidator(_strict_int)]
Length = Q("length")
PosLength = Q("length", gt=0)
Vec3 = Annotated[list[Length], Field(min_length=3, max_length=3)]


class _Table(BaseModel):
    # defer_build: the validators are built on first use, so a command that reads a cached
    # robot (cli_common.load_params_arg) never builds them
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True,
                              populate_by_name=True, defer_build=True)


class KeyedError(ValueError):
    """A validator's error about one key of its table (``subkey`` is relative to it)."""

    def __init__(self, subkey: str, message: str):
        self.subkey = subkey
        self.message = message
        super().__init__(message)


# --------------------------------------------------------------------------- shapes
class Box(_Table):
    """Solid box aligned with the body axes: depth along x, width along y, height along z."""

    type: Literal["box"]
    depth: PosLength = Field(description="extent along x [m]")
    width: PosLength = Field(description="extent along y [m]")
    height: PosLength = Field(description="extent along z [m]")


class Cylinder(_Table):
    """Solid cylinder whose axis is one of the body axes."""

    type: Literal["cylinder"]
    axis: Literal["x", "y", "z"]
    radius: PosLength
    height: PosLength = Field(description="length along the axis [m]")


class Moments(_Table):
    """Explicit principal moments of inertia about the part's CoM, along body axes.

    Either ``moments = [Ixx, Iyy, Izz]``, or the moments one by one: ``Iyy`` (the pitch
    and wheel-spin moment, all the planar model needs) and optionally ``Ixx``, ``Izz``
    (a lumped robot whose published data has the pitch inertia only).  A moment not
    given is unknown (NaN): a command that needs it names the missing key.
    """

    type: Literal["moments"]
    moments: Annotated[list[Q("inertia", gt=0)], Field(min_length=3, max_length=3)] | None = None
    Ixx: Q("inertia", gt=0) | None = None
    Iyy: Q("inertia", gt=0) | None = None
    Izz: Q("inertia", gt=0) | None = None

    @model_validator(mode="after")
    def _triangle(self) -> Moments:
        single = (self.Ixx, self.Iyy, self.Izz)
        if self.moments is None:
            if self.Iyy is None:
                raise KeyedError("Iyy", "missing: give moments = [Ixx, Iyy, Izz] or at least"
                                 " Iyy (the moment about the wheel axis)")
            if None in single:
                return self
            ixx, iyy, izz = single
        elif any(v is not None for v in single):
            raise KeyedError("moments", "give moments = [Ixx, Iyy, Izz] or Ixx/Iyy/Izz, not both")
        else:
            ixx, iyy, izz = self.moments
        for a, b, c, name in ((ixx, iyy, izz, "Izz"), (iyy, izz, ixx, "Ixx"),
                              (izz, ixx, iyy, "Iyy")):
            if a + b < c * (1 - 1e-12):
                raise ValueError(
                    f"principal moments violate the triangle inequality ({name} is larger than"
                    f" the sum of the other two): no rigid body has moments {[ixx, iyy, izz]}"
                )
        return self

    @property
    def principal(self) -> tuple[float, float, float]:
        """(Ixx, Iyy, Izz); NaN for a moment the file does not give."""
        if self.moments is not None:
            return tuple(self.moments)  # type: ignore[return-value]
        return tuple(math.nan if v is None else v for v in (self.Ixx, self.Iyy, self.Izz))


Shape = Annotated[Box | Cylinder | Moments, Field(discriminator="type")]
_SHAPE_TAGS = {"box", "cylinder", "moments"}


# --------------------------------------------------------------------------- parts
class Part(_Table):
    """One rigid part: mass, shape (for its inertia) and CoM position in {b}."""

    name: Annotated[str, Field(min_length=1)]
    mass: Q("mass", gt=0)
    com: Vec3 = Field(description="centre of mass [x, y, z] in the body frame [m]")
    shape: Shape
    mirror: StrictBool = Field(False, description="add the right twin at -y (this is the left)")

    @model_validator(mode="after")
    def _mirror_off_axis(self) -> Part:
        if self.mirror and self.com[1] <= 0:
            raise KeyedError(
                "com", f"mirror = true needs the left part (y > 0), got y = {self.com[1]:g} m"
            )
        return self


class Wheel(Part):
    """The left wheel (mirrored to the right one).  Rolls without slipping."""

    mirror: StrictBool = True
    radius: Q("length", gt=0) | None = Field(
        None, description="rolling radius [m]; defaults to the cylinder radius"
    )

    @model_validator(mode="after")
    def _wheel(self) -> Wheel:
        if not self.mirror:
            raise KeyedError("mirror", "must be true: the planar model has two wheels")
        if self.radius is None and not isinstance(self.shape, Cylinder):
            raise KeyedError("radius", "missing: give the rolling radius when the shape is not"
                             " a cylinder")
        return self

    @property
    def rolling_radius(self) -> float:
        if self.radius is not None:
            return self.radius
        assert isinstance(self.shape, Cylinder)
        return self.shape.radius


class Rotor(Part):
    """The left motor rotor (mirrored), spinning about y.

    A lumped robot whose rotor mass is inside the body gives ``mass = 0`` (or leaves it
    out) and the spin inertia alone: ``inertia = "1.6e-8 kg*m^2"`` instead of a shape.
    """

    name: Annotated[str, Field(min_length=1)] = "motor rotor"
    mass: Q("mass", ge=0) = 0.0
    com: Vec3 | None = Field(None, description="rotor centre of mass [m]; needed when mass > 0")
    shape: Shape | None = None
    inertia: Q("inertia", ge=0) | None = Field(
        None, description="spin inertia about the rotor's own axis (y) [kg*m^2], instead of"
        " a shape; 0 when the file gives the motor's inertia as motor.reflected_inertia")
    mirror: StrictBool = True

    @model_validator(mode="before")
    @classmethod
    def _inertia_only(cls, data: Any) -> Any:
        if isinstance(data, dict) and "inertia" in data and "shape" in data:
            raise KeyedError("inertia", "give the rotor's shape or its inertia, not both")
        return data

    @model_validator(mode="after")
    def _rotor(self) -> Rotor:
        if not self.mirror:
            raise KeyedError("mirror", "must be true: the robot has two motors")
        if self.shape is None and self.inertia is None:
            raise KeyedError("shape", "missing: give the rotor's shape, or its spin inertia"
                             " (inertia = \"1.6e-8 kg*m^2\")")
        if self.com is None and self.mass > 0:
            raise KeyedError("com", "missing (required when the rotor has a mass)")
        if self.inertia == 0 and self.mass > 0:
            raise KeyedError("inertia", "0 is only for a rotor of no mass (the motor's inertia"
                             " given as motor.reflected_inertia); a rotor of mass"
                             f" {self.mass:g} kg has a spin inertia > 0")
        return self

    def _mirror_off_axis(self) -> Rotor:  # type: ignore[override]
        return self  # checked in _rotor_com: the com may be absent for a lumped rotor

    @model_validator(mode="after")
    def _rotor_com(self) -> Rotor:
        if self.com is not None and self.com[1] <= 0:
            raise KeyedError(
                "com", f"mirror = true needs the left part (y > 0), got y = {self.com[1]:g} m")
        return self

    @property
    def position(self) -> tuple[float, float, float]:
        """The rotor's CoM; the axle centre when the file gives none (mass 0)."""
        return tuple(self.com) if self.com is not None else (0.0, 0.0, 0.0)


# --------------------------------------------------------------------------- motor
class MotorDatasheet(_Table):
    """Gearmotor datasheet values.

    ``at`` says where the stall torque and no-load speed are given: ``"gearbox output"``
    (the default, as gearmotor datasheets do) or ``"motor shaft"``.  **The ratio trap:** at
    the gearbox output the values belong to the gearbox *the datasheet describes*; when the
    robot adds gears (the Balboa's 50:1 motor behind 45:21 gears, overall 110), give that
    gearbox's ratio as ``ratio`` (default: ``motor.gear_ratio``), else k_t and k_e come out
    off by the extra ratio.
    """

    nominal_voltage: Q("voltage", gt=0)
    stall_torque: Q("torque", gt=0) = Field(description="where `at` says [N*m]")
    stall_current: Q("current", gt=0)
    no_load_speed: Q("angular_velocity", gt=0) = Field(description="where `at` says [rad/s]")
    no_load_current: Q("current", ge=0)
    at: Literal["gearbox output", "motor shaft"] = Field(
        "gearbox output", description="where stall_torque and no_load_speed are given")
    ratio: Q("dimensionless", ratio=True, gt=0) | None = Field(
        None, description="ratio of the datasheet's own gearbox (at = \"gearbox output\");"
        " default motor.gear_ratio; 50 or \"50:1\"")

    @model_validator(mode="after")
    def _ratio_at_shaft(self) -> MotorDatasheet:
        if self.at == "motor shaft" and self.ratio is not None:
            raise KeyedError("ratio", "only for at = \"gearbox output\" (values at the motor"
                             " shaft need no ratio)")
        return self

    def at_motor_shaft(self, gear_ratio: float) -> tuple[float, float]:
        """(stall torque [N*m], no-load speed [rad/s]) at the motor shaft."""
        if self.at == "motor shaft":
            return self.stall_torque, self.no_load_speed
        n = self.ratio if self.ratio is not None else gear_ratio
        return self.stall_torque / n, self.no_load_speed * n

    @model_validator(mode="after")
    def _currents(self) -> MotorDatasheet:
        if self.no_load_current >= self.stall_current:
            raise KeyedError(
                "no_load_current", f"must be below stall_current ({self.stall_current:g} A),"
                f" got {self.no_load_current:g} A"
            )
        return self


class MotorConstantsSpec(_Table):
    """DC-motor model constants (motor side)."""

    resistance: Q("resistance", gt=0) = Field(description="armature resistance R_a [ohm]")
    torque_constant: Q("torque_constant", gt=0) = Field(description="k_t [N*m/A]")
    back_emf_constant: Q("back_emf_constant", gt=0) = Field(description="k_e [V*s/rad]")
    friction: Q("rotational_damping", ge=0) = Field(
        0.0, description="motor-side viscous friction B_m [N*m*s/rad]")


class Motor(_Table):
    """The DC gearmotor: datasheet values or model constants (exactly one), gear ratio."""

    gear_ratio: Q("dimensionless", ratio=True, gt=0) = Field(
        description="N: rotor turns per wheel turn; 30, \"30:1\" or \"1:30\" (30 either way)")
    datasheet: MotorDatasheet | None = None
    constants: MotorConstantsSpec | None = None
    reflected_inertia: Q("inertia", ge=0) = Field(
        0.0, description="the gearmotor's rotating parts as one inertia at the output shaft,"
        " turning with the shaft's angle relative to the body [kg*m^2] (per motor; the"
        " high-ratio limit of [rotor], as published models write it, e.g. NXTway-GS J_m);"
        " added to [rotor]")

    @model_validator(mode="after")
    def _one_of(self) -> Motor:
        if (self.datasheet is None) == (self.constants is None):
            raise ValueError("give exactly one of [motor.datasheet] or [motor.constants]")
        n = self.gear_ratio
        _derived("N^2", lambda: n * n, {"gear_ratio": n})
        if self.datasheet is not None:
            d = self.datasheet
            keys = {f"datasheet.{k}": getattr(d, k) for k in (
                "nominal_voltage", "stall_torque", "stall_current", "no_load_speed",
                "no_load_current")}
            if d.ratio is not None:
                keys["datasheet.ratio"] = d.ratio
            else:
                keys["gear_ratio"] = n
            tau, omega = d.at_motor_shaft(n)
            r_a = _derived("R_a = U_N / I_s", lambda: d.nominal_voltage / d.stall_current, keys)
            k_t = _derived("k_t", lambda: tau / d.stall_current, keys)
            _derived("k_e", lambda: (d.nominal_voltage - r_a * d.no_load_current) / omega, keys)
            _derived("B_m", lambda: k_t * d.no_load_current / omega, keys, zero_ok=True)
            _derived("k_u = 2 N k_t / R_a", lambda: 2 * n * k_t / r_a, {**keys, "gear_ratio": n})
        else:
            c = self.constants
            keys = {"constants.resistance": c.resistance, "constants.torque_constant":
                    c.torque_constant, "constants.back_emf_constant": c.back_emf_constant,
                    "gear_ratio": n}
            _derived("k_u = 2 N k_t / R_a", lambda: 2 * n * c.torque_constant / c.resistance,
                     keys)
            _derived("2 N^2 k_t k_e / R_a", lambda: 2 * n * n * c.torque_constant
                     * c.back_emf_constant / c.resistance, keys)
        return self


def _derived(name: str, formula, inputs: dict[str, float], *, zero_ok: bool = False) -> float:
    """Evaluate a derived quantity; refuse an overflow/underflow naming the input to blame.

    The input blamed is the one farthest from 1 in order of magnitude (the values that
    overflow or underflow a double are the extreme ones).
    """
    try:
        value = float(formula())
    except (OverflowError, ZeroDivisionError):
        value = math.nan
    if math.isfinite(value) and (value != 0.0 or zero_ok) and abs(value) < 1e150 \
            and (value == 0.0 or abs(value) > 1e-150):
        return value
    key = max(inputs, key=lambda k: abs(math.log10(abs(inputs[k]))) if inputs[k] else 0.0)
    raise KeyedError(key, f"{inputs[key]:g} gives a derived {name} out of range ({value:g}):"
                     " check its magnitude and unit")


class Friction(_Table):
    gearbox: Q("rotational_damping", ge=0) = Field(
        description="load-side gearbox viscous friction per motor [N*m*s/rad]")
    wheel: Q("rotational_damping", ge=0) = Field(
        description="rolling viscous friction per wheel B_w [N*m*s/rad]")


#: the ATmega32U4's analog inputs by their Arduino names (``[battery] sense``)
ANALOG_PINS = tuple(f"A{i}" for i in range(12))
#: the ADC reference of the exported sketch's battery reading (AVcc on a 5 V board) [V]
ADC_REFERENCE = 5.0
#: the battery voltage the divider must stand: ``[battery] voltage`` times this (a charged
#: pack is above its nominal voltage: 4.2 / 3.7 V per LiPo cell, 1.4 / 1.2 V per NiMH cell)
CHARGED_FACTOR = 1.2


class Battery(_Table):
    """The supply of the H-bridge; ``voltage_limit`` caps the command below it.

    ``sense`` and ``divider``: the board measures the battery on that analog pin through a
    divider of ratio ``V_battery / V_pin`` (the Balboa 32U4: A1, 3); without them the
    firmware does not measure it.  ``cutoff``: below it the firmware stops (needs both).
    """

    voltage: Q("voltage", gt=0)
    voltage_limit: Q("voltage", gt=0) | None = Field(
        None, description="largest commanded voltage (firmware cap) [V]; default: voltage")
    sense: Literal[ANALOG_PINS] | None = Field(  # type: ignore[valid-type]
        None, description="analog pin of the board's battery divider, as Arduino names it"
        " (A0..A11 on the ATmega32U4); absent: the battery is not measured")
    divider: Q("dimensionless", gt=1) | None = Field(
        None, description="ratio V_battery / V_pin of that divider (3 on the Balboa 32U4);"
        " the pin must stay below the 5 V ADC reference at 1.2 x voltage")
    cutoff: Q("voltage", gt=0) | None = Field(
        None, description="low-battery cut-off [V]: below it the firmware stops the motors"
        " (needs sense and divider)")

    @model_validator(mode="after")
    def _limit(self) -> Battery:
        if self.voltage_limit is not None and self.voltage_limit > self.voltage:
            raise KeyedError("voltage_limit", f"must be at most battery.voltage"
                             f" ({self.voltage:g} V), got {self.voltage_limit:g} V")
        return self

    @model_validator(mode="after")
    def _sense(self) -> Battery:
        if (self.sense is None) != (self.divider is None):
            missing = "divider" if self.divider is None else "sense"
            raise KeyedError(missing, "missing: battery.sense (the analog pin) and"
                             " battery.divider (V_battery / V_pin) go together")
        if self.cutoff is not None:
            if self.sense is None:
                raise KeyedError("cutoff", "needs battery.sense and battery.divider (the"
                                 " firmware cuts off on the measured voltage)")
            if self.cutoff >= self.voltage:
                raise KeyedError("cutoff", f"must be below battery.voltage ({self.voltage:g}"
                                 f" V), got {self.cutoff:g} V")
        if self.divider is not None:
            pin = CHARGED_FACTOR * self.voltage / self.divider
            if pin > ADC_REFERENCE:
                raise KeyedError(
                    "divider", f"battery.voltage {self.voltage:g} V x {CHARGED_FACTOR:g} /"
                    f" battery.divider {self.divider:g} puts {pin:.4g} V on pin {self.sense},"
                    f" above the {ADC_REFERENCE:g} V ADC reference: the divider must be at"
                    f" least {CHARGED_FACTOR * self.voltage / ADC_REFERENCE:.4g}")
        return self

    @property
    def limit(self) -> float:
        """The largest voltage the controller commands [V]."""
        return self.voltage if self.voltage_limit is None else self.voltage_limit


class Pwm(_Table):
    """Duty-cycle resolution: ``bits`` (codes 0..2^bits - 1) or ``max_code`` (e.g. 400)."""

    bits: Annotated[Int, Field(ge=1, le=16)] | None = None
    max_code: Annotated[Int, Field(ge=1, le=65535)] | None = Field(
        None, description="largest duty code (full voltage), when it is not 2^bits - 1")

    @model_validator(mode="after")
    def _one(self) -> Pwm:
        if self.bits is None and self.max_code is None:
            raise KeyedError("bits", "missing: give bits (codes 0..2^bits - 1) or max_code")
        if self.bits is not None and self.max_code is not None \
                and self.max_code > 2 ** self.bits - 1:
            raise KeyedError("max_code", f"must fit in {self.bits} bits (at most"
                             f" {2 ** self.bits - 1}), got {self.max_code}")
        return self

    @property
    def top(self) -> int:
        """The largest duty code, the one that applies the full voltage."""
        return self.max_code if self.max_code is not None else 2 ** self.bits - 1


class Encoder(_Table):
    counts_per_rev: Annotated[Int, Field(gt=0)] = Field(
        description="counts per MOTOR revolution (after quadrature decoding)")


class Accelerometer(_Table):
    bits: Annotated[Int, Field(ge=2, le=32)]
    full_scale: Q("acceleration", gt=0)
    bandwidth: Q("frequency", gt=0)
    noise_density: Q("accel_noise_density", ge=0)


class Gyroscope(_Table):
    bits: Annotated[Int, Field(ge=2, le=32)]
    full_scale: Q("angular_velocity", gt=0)
    bandwidth: Q("frequency", gt=0)
    noise_density: Q("gyro_noise_density", ge=0)


AXIS_NAMES = ("x", "-x", "y", "-y", "z", "-z")


# --------------------------------------------------------------------------- IMU chips
@dataclass(frozen=True)
class ImuChipSpec:
    """What a parameter file may say about one IMU chip (its datasheet's choices).

    The registers that set them up are in :mod:`balbot_cli.firmware.imu_chips`.
    """

    title: str                        #: maker and part, for messages
    datasheet: str
    addresses: tuple[int, ...]        #: the 7-bit I2C addresses the chip can answer at
    default_address: int
    accel_g: tuple[float, ...]        #: accelerometer full scales [g0], +-
    gyro_dps: tuple[float, ...]       #: gyroscope full scales [deg/s], +-
    rates_hz: tuple[float, ...]       #: output data rates [Hz]
    rates_text: str                   #: the rates as a message lists them
    default_rate_hz: float            #: without [imu] output_rate


#: MPU-6050 DLPF_CFG 0..6 (register CONFIG 0x1A; RM-MPU-6000A-00 rev 4.2, section 4.3):
#: (accelerometer bandwidth [Hz], delay [ms], gyroscope bandwidth [Hz], delay [ms]).  With
#: DLPF_CFG 0 the gyro outputs at 8 kHz, the accelerometer at 1 kHz: not used here.
MPU6050_DLPF = ((260.0, 0.0, 256.0, 0.98), (184.0, 2.0, 188.0, 1.9), (94.0, 3.0, 98.0, 2.8),
                (44.0, 4.9, 42.0, 4.8), (21.0, 8.5, 20.0, 8.3), (10.0, 13.8, 10.0, 13.4),
                (5.0, 19.0, 5.0, 18.6))
_LSM6_RATES = (12.5, 26.0, 52.0, 104.0, 208.0, 416.0, 833.0, 1660.0, 3330.0, 6660.0)

#: ``[imu] chip``: LSM6DS33 (DocID027170), LSM6DSO (DS12140), MPU-6050 (RM-MPU-6000A-00
#: rev 4.2 and PS-MPU-6000A-00 rev 3.4).  The LSM6DS33's gyro runs at most 1.66 kHz (ODR_G
#: 1000): one output_rate sets both sensors, so its accepted rates stop there.
IMU_CHIPS: dict[str, ImuChipSpec] = {
    "lsm6ds33": ImuChipSpec(
        "ST LSM6DS33", "ST LSM6DS33 datasheet DocID027170", (0x6A, 0x6B), 0x6B,
        (2.0, 4.0, 8.0, 16.0), (125.0, 245.0, 500.0, 1000.0, 2000.0), _LSM6_RATES[:8],
        "12.5, 26, 52, 104, 208, 416, 833 or 1660 Hz (ODR_XL, ODR_G)", 208.0),
    "lsm6dso": ImuChipSpec(
        "ST LSM6DSO", "ST LSM6DSO datasheet DS12140", (0x6A, 0x6B), 0x6B,
        (2.0, 4.0, 8.0, 16.0), (125.0, 250.0, 500.0, 1000.0, 2000.0), _LSM6_RATES,
        "12.5, 26, 52, 104, 208, 416, 833, 1660, 3330 or 6660 Hz (ODR_XL, ODR_G)", 208.0),
    "mpu6050": ImuChipSpec(
        "InvenSense MPU-6050", "InvenSense MPU-6000/6050 register map RM-MPU-6000A-00"
        " rev 4.2", (0x68, 0x69), 0x68, (2.0, 4.0, 8.0, 16.0),
        (250.0, 500.0, 1000.0, 2000.0), tuple(1000.0 / (1 + d) for d in range(256)),
        "1 kHz / (1 + SMPLRT_DIV), SMPLRT_DIV 0..255 (1000, 500, 333.333, 250, 200, ...,"
        " 3.90625 Hz)", 1000.0),
}
IMU_CHIP_NAMES = tuple(IMU_CHIPS)
#: standard gravity: the datasheets' g (full scales and sensitivities) [m/s^2]
G0 = 9.80665


def matching(value: float, accepted: tuple[float, ...], rtol: float = 1e-4) -> int | None:
    """Index of the entry of ``accepted`` within ``rtol`` of ``value`` (``None``: none)."""
    for i, a in enumerate(accepted):
        if abs(value - a) <= rtol * abs(a):
            return i
    return None


def _choices(values: tuple[float, ...]) -> str:
    text = [format(v, "g") for v in values]
    return ", ".join(text[:-1]) + " or " + text[-1]


class Imu(_Table):
    """The IMU as it sits on the robot.

    ``axes[i]`` names the body axis that sensor axis ``i`` (x, y, z of the chip) points
    along: ``["x", "y", "z"]`` is a sensor aligned with {b}; ``["-x", "y", "-z"]`` a
    board turned upside down about y.  The map must be a rotation (right-handed).

    ``[imu.accelerometer]`` and ``[imu.gyroscope]`` are each optional, at least one is
    required: a gyro-only robot (the LEGO NXTway-GS) or an accelerometer-only one runs the
    complementary filter with the missing sensor's input at zero (:attr:`sensors`,
    :mod:`balbot_cli.estimate.filters`).  A chip's checks apply to the sensors given.
    """

    # the JSON Schema says it too: one of the two sensor tables at least
    model_config = ConfigDict(**{**_Table.model_config, "json_schema_extra": {
        "anyOf": [{"required": ["accelerometer"]}, {"required": ["gyroscope"]}]}})

    position: Vec3 = Field(description="IMU position in the body frame [m]")
    axes: Annotated[list[Literal["x", "-x", "y", "-y", "z", "-z"]],
                    Field(min_length=3, max_length=3)] = Field(
        default_factory=lambda: ["x", "y", "z"],
        description="body axis along which each sensor axis (x, y, z) points")
    accelerometer: Accelerometer | None = Field(
        None, description="the accelerometer; optional (a gyro-only robot), but [imu] needs"
        " an accelerometer, a gyroscope or both")
    gyroscope: Gyroscope | None = Field(
        None, description="the gyroscope; optional (an accelerometer-only robot), but [imu]"
        " needs an accelerometer, a gyroscope or both")
    output_rate: Q("frequency", gt=0) | None = Field(
        None, description="output data rate of the IMU [Hz]: a sample read at a random"
        " instant is on average 1/(2 rate) old (part of [timing]'s latency)")
    filter_delay: Q("time", ge=0) | None = Field(
        None, description="group delay of the IMU's own low-pass filter [s] (datasheet;"
        " part of [timing]'s latency)")
    chip: Literal[IMU_CHIP_NAMES] | None = Field(  # type: ignore[valid-type]
        None, description="the IMU chip: lsm6ds33, lsm6dso or mpu6050 (the exported"
        " sketch's driver; needed by the arduino and platformio layouts); with a chip the"
        " full scales, bits and output_rate must be settings it has")
    address: Int | None = Field(
        None, json_schema_extra={"enum": [0x68, 0x69, 0x6A, 0x6B]},
        description="7-bit I2C address of the chip; default LSM6DS33/LSM6DSO 0x6B (SA0"
        " high; 0x6A with SA0 low), MPU-6050 0x68 (AD0 low; 0x69 with AD0 high)")

    @model_validator(mode="after")
    def _a_sensor(self) -> Imu:
        if self.accelerometer is None and self.gyroscope is None:
            raise ValueError("needs [imu.accelerometer], [imu.gyroscope] or both (a gyro-only"
                             " or an accelerometer-only robot is accepted; none is not)")
        return self

    @property
    def sensors(self) -> str:
        """``"both"``, ``"gyro"`` (no accelerometer) or ``"accel"`` (no gyroscope):
        :data:`balbot_cli.robot.sensors.SENSOR_SETS`."""
        if self.accelerometer is None:
            return "gyro"
        return "accel" if self.gyroscope is None else "both"

    @model_validator(mode="after")
    def _chip(self) -> Imu:
        if self.chip is None:
            if self.address is not None:
                raise KeyedError("address", "needs imu.chip (one of "
                                 + ", ".join(repr(c) for c in IMU_CHIP_NAMES) + ")")
            return self
        if self.accelerometer is None and self.gyroscope is None:
            return self  # _a_sensor says what is missing
        spec = IMU_CHIPS[self.chip]
        if self.address is not None and self.address not in spec.addresses:
            raise KeyedError("address", f"the {spec.title} answers at "
                             + " or ".join(f"0x{a:02X}" for a in spec.addresses)
                             + f", got {self.address:#04x} ({self.address})")
        acc, gyr = self.accelerometer, self.gyroscope
        for key, sensor in (("accelerometer", acc), ("gyroscope", gyr)):
            if sensor is not None and sensor.bits != 16:
                raise KeyedError(f"{key}.bits", f"the {spec.title} outputs 16-bit codes:"
                                 f" must be 16 (got {sensor.bits})")
        if acc is not None:
            g = acc.full_scale / G0
            if matching(g, spec.accel_g, 1e-6) is None:
                raise KeyedError("accelerometer.full_scale", f"the {spec.title} measures"
                                 f" +-{_choices(spec.accel_g)} g0 (\"8 g0\"), got {g:.6g} g0")
        if gyr is not None:
            dps = math.degrees(gyr.full_scale)
            if matching(dps, spec.gyro_dps, 1e-6) is None:
                raise KeyedError("gyroscope.full_scale", f"the {spec.title} measures"
                                 f" +-{_choices(spec.gyro_dps)} deg/s (\"1000 deg/s\"), got"
                                 f" {dps:.6g} deg/s")
        if self.output_rate is not None and matching(self.output_rate, spec.rates_hz) is None:
            raise KeyedError("output_rate", f"the {spec.title} outputs at {spec.rates_text},"
                             f" got {self.output_rate:.6g} Hz")
        if self.chip == "mpu6050":
            _ = self.dlpf_cfg  # refuses a bandwidth that is not in the table
        return self

    @property
    def dlpf_cfg(self) -> int:
        """The MPU-6050's DLPF_CFG (1..6) for ``accelerometer.bandwidth`` (:data:`MPU6050_DLPF`;
        without an accelerometer, for ``gyroscope.bandwidth``); :class:`KeyedError` for a
        bandwidth not in the table, or a gyroscope bandwidth that is not the one that
        DLPF_CFG gives."""
        if self.accelerometer is None:
            assert self.gyroscope is not None
            gyro_bw = tuple(row[2] for row in MPU6050_DLPF[1:])
            cfg = matching(self.gyroscope.bandwidth, gyro_bw, 1e-6)
            if cfg is None:
                raise KeyedError("gyroscope.bandwidth", "the MPU-6050's low-pass (DLPF_CFG"
                                 f" 1..6) gives the gyro {_choices(gyro_bw)} Hz, got"
                                 f" {self.gyroscope.bandwidth:.6g} Hz (256 Hz, DLPF_CFG 0,"
                                 " runs the gyro at 8 kHz: not supported)")
            return cfg + 1
        accel = tuple(row[0] for row in MPU6050_DLPF[1:])
        cfg = matching(self.accelerometer.bandwidth, accel, 1e-6)
        if cfg is None:
            raise KeyedError("accelerometer.bandwidth", "the MPU-6050's low-pass (DLPF_CFG"
                             f" 1..6) has {_choices(accel)} Hz, got"
                             f" {self.accelerometer.bandwidth:.6g} Hz (260 Hz, DLPF_CFG 0,"
                             " runs the gyro at 8 kHz: not supported)")
        cfg += 1
        if self.gyroscope is None:
            return cfg
        gyro = MPU6050_DLPF[cfg][2]
        if matching(self.gyroscope.bandwidth, (gyro,), 1e-6) is None:
            raise KeyedError("gyroscope.bandwidth", f"the MPU-6050's DLPF_CFG {cfg} (accelerometer"
                             f" {MPU6050_DLPF[cfg][0]:g} Hz) gives the gyro {gyro:g} Hz, got"
                             f" {self.gyroscope.bandwidth:.6g} Hz")
        return cfg

    @property
    def i2c_address(self) -> int | None:
        """``address``, or the chip's default address; ``None`` without a chip."""
        if self.chip is None:
            return None
        return self.address if self.address is not None else IMU_CHIPS[self.chip].default_address

    @model_validator(mode="after")
    def _rotation(self) -> Imu:
        letters = [a[-1] for a in self.axes]
        if sorted(letters) != ["x", "y", "z"]:
            raise KeyedError("axes", "must name each body axis x, y, z once, with an optional"
                             f" '-' (got {self.axes!r})")
        if round(float(_det(self.mounting))) != 1:
            raise KeyedError("axes", f"{self.axes!r} is a mirror image, not a rotation: flip the"
                             " sign of one axis (a real sensor frame is right-handed)")
        return self

    @property
    def mounting(self) -> tuple[tuple[float, float, float], ...]:
        """``R_sb``: rows are the sensor axes in body coordinates (``v_s = R_sb v_b``)."""
        rows = []
        for a in self.axes:
            row = [0.0, 0.0, 0.0]
            row["xyz".index(a[-1])] = -1.0 if a.startswith("-") else 1.0
            rows.append(tuple(row))
        return tuple(rows)


def _det(m) -> float:
    (a, b, c), (d, e, f), (g, h, i) = m
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


class Design(_Table):
    """Defaults for `balbot design`: sample time and Bryson's-rule maxima."""

    ts: Q("time", gt=0) = 0.01
    gamma_max: Q("angle", gt=0) = math.pi / 18
    theta_max: Q("angle", gt=0) = math.pi / 360
    u_max: Q("voltage", gt=0) = 1.0
    rho: Q("dimensionless", gt=0) = 500.0
    integrator_weight: Q("dimensionless", ge=0) = 0.1
    q: list[float] | list[list[float]] | None = Field(
        default=None, description="Q instead of Bryson's rule: the diagonal (4 numbers) or"
        " the symmetric positive semidefinite 4x4 matrix (4 rows of 4) on [gamma, theta,"
        " gamma_dot, theta_dot]")
    weights: Literal["discrete", "continuous"] = Field(
        "discrete", description="what Q, R and integrator_weight weigh: \"discrete\" the"
        " sum over samples of x'Qx + u'Ru (balbot's default), \"continuous\" the integral"
        " over time of the same (a published continuous-time design), mapped exactly to the"
        " sampled-data cost (Van Loan) before the discrete LQR")

    @model_validator(mode="after")
    def _bryson(self) -> Design:
        # Bryson's rule: Q = diag(1/gamma_max^2, 1/theta_max^2, 0, 0), R = rho/u_max^2
        for key in ("gamma_max", "theta_max"):
            v = getattr(self, key)
            _derived(f"Bryson weight 1/{key}^2", lambda v=v: 1.0 / (v * v), {key: v})
        _derived("Bryson weight R = rho/u_max^2", lambda: self.rho / (self.u_max * self.u_max),
                 {"rho": self.rho, "u_max": self.u_max})
        if self.q is not None:
            from ..errors import OptionError
            from .weights import _check_q

            try:
                _check_q(self.q)
            except OptionError as exc:
                raise KeyedError("q", str(exc).removeprefix("--q: ")) from None
        return self

    @model_validator(mode="after")
    def _sample_time(self) -> Design:
        # the file's own key, checked before anything that depends on it (a crossover
        # against Nyquist); the bound is design.discretize.MAX_TS, not imported here
        if self.ts > 1.0:
            raise KeyedError("ts", f"must be at most 1 s (got {self.ts:g} s)")
        return self


class Timing(_Table):
    """When a new duty takes effect after the sampling instant: the loop's latency.

    Either ``latency`` (the whole delay, measured or estimated; it replaces every part,
    the IMU's too), or its parts: the IMU's mean data age ``1 / (2 imu.output_rate)`` and
    ``imu.filter_delay``, ``bus_transfer`` (the sensor read over I2C/SPI) and
    ``controller_cycles / clock`` (the control step).  With none of them the latency is 0
    (the duty lands at the sampling instant).
    """

    latency: Q("time", ge=0) | None = Field(
        None, description="time from the sampling instant to the new duty [s]; instead of"
        " the parts")
    bus_transfer: Q("time", ge=0) | None = Field(
        None, description="time to read the sensors over the bus [s]")
    controller_cycles: Annotated[Int, Field(ge=0, le=10**9)] | None = Field(
        None, description="CPU cycles of one controller step (`make firmware-bench`)")
    clock: Q("frequency", gt=0) | None = Field(None, description="MCU clock [Hz]")

    @model_validator(mode="after")
    def _one_way(self) -> Timing:
        parts = sorted({"bus_transfer", "controller_cycles", "clock"} & self.model_fields_set)
        if self.latency is not None and parts:
            raise KeyedError(parts[0], "give either timing.latency or its parts"
                             " (bus_transfer, controller_cycles, clock), not both")
        if (self.controller_cycles is None) != (self.clock is None):
            raise KeyedError("clock" if self.clock is None else "controller_cycles",
                             "controller_cycles and clock go together (the step takes"
                             " cycles / clock seconds)")
        return self


class Setpoints(_Table):
    """The set-point ramps the firmware applies (and the simulation with it)."""

    speed: Q("speed", gt=0) = Field(0.3, description="position set-point rate limit [m/s]")
    acceleration: Q("acceleration", gt=0) = Field(
        0.5, description="speed command rate limit [m/s^2]")
    yaw_rate: Q("angular_velocity", gt=0) = Field(
        2.0, description="heading set-point rate limit [rad/s]")
    yaw_acceleration: Q("angular_acceleration", gt=0) = Field(
        4.0, description="yaw-rate command rate limit [rad/s^2]")


class Requirements(_Table):
    """Floors a design must meet to be ``ready`` to flash (README, "Ready to flash").

    Margins are those of the loop as implemented (estimator and latency in it), broken at
    the plant input; the scenario figures come from the reference scenarios
    (:mod:`balbot_cli.design.scenarios`) on the linear loop as implemented.
    """

    gain_margin_down: Q("dimensionless", ge=0) = Field(
        3.0, description="the loop must stay stable with the loop gain lowered by this many"
        " dB (lower gain margin) [dB]")
    gain_margin_up: Q("dimensionless", ge=0) = Field(
        3.0, description="... and raised by this many dB (upper gain margin) [dB]")
    phase_margin: Q("angle", ge=0, le=math.pi) = Field(
        math.radians(30.0), description="smallest phase margin [rad]")
    disk_margin: Q("dimensionless", ge=0, le=2) = Field(
        0.3, description="smallest symmetric disk margin alpha")
    peak_sensitivity: Q("dimensionless", ge=1) = Field(
        2.0, description="largest peak |S| of the sensitivity at the plant input")
    voltage_headroom: Q("dimensionless", gt=0, le=1) = Field(
        0.8, description="peak voltage of every reference scenario at most this fraction of"
        " the lowest battery voltage of [tolerance] battery")
    friction: Q("dimensionless", gt=0) = Field(
        0.6, description="wheel-ground friction coefficient: the ground force per wheel in"
        " every reference scenario at most friction x load")
    settling_time: Q("time", gt=0) = Field(
        6.0, description="tilt recovery and position step settle within this time [s]")


def _window(value: Any) -> Any:
    if isinstance(value, bool):
        raise ValueError("must be a time (\"30 ms\") or a whole number of samples, not a boolean")
    if isinstance(value, int):
        if not 1 <= value <= MAX_WINDOW:
            raise ValueError(f"must be from 1 to {MAX_WINDOW} samples (got {value})")
        return value
    if isinstance(value, (str, float)):
        try:
            seconds = to_si(value, "time") if isinstance(value, str) else value
        except UnitConversionError as exc:
            raise ValueError(str(exc)) from None
        if not (math.isfinite(seconds) and 0 < seconds <= 1.0):
            raise ValueError(f"must be a time from 0 to 1 s (got {value!r})")
        return float(seconds)
    raise ValueError("must be a time with a unit (\"30 ms\") or a whole number of samples"
                     f" (got {value!r})")


class Estimator(_Table):
    """Defaults for the tilt estimator and the velocity filter."""

    kind: Literal["complementary", "kalman"] = Field(
        "complementary", description="the state estimator: \"complementary\" (tilt filter"
        " and real derivative) or \"kalman\" (a steady-state Kalman filter on the model)")
    # the Kalman filter's noise model (balbot_cli/estimate/kalman.py KalmanSettings; README,
    # "The Kalman filter"): read for kind = "kalman" and for the side-by-side verdict
    input_noise: Q("voltage_noise_density", ge=0) = Field(
        0.018, description="Kalman: density of the voltage disturbance on the motor input"
        " [V/sqrt(Hz)] (the loop-transfer-recovery lever)")
    torque_noise: Q("torque_noise_density", ge=0) = Field(
        2e-3, description="Kalman: density of a torque disturbance on the body [N*m/sqrt(Hz)]")
    gyro_bias_walk: Q("rate_random_walk", ge=0) = Field(
        1e-4, description="Kalman: random walk of the gyro bias [rad/s/sqrt(s)]")
    accel_noise_scale: Q("dimensionless", gt=0) = Field(
        1.0, description="Kalman: factor on the accelerometer's noise from [imu]")
    gyro_noise_scale: Q("dimensionless", gt=0) = Field(
        1.0, description="Kalman: factor on the gyro's noise from [imu]")
    encoder_noise_scale: Q("dimensionless", gt=0) = Field(
        1.0, description="Kalman: factor on the encoders' quantization noise")
    order: Annotated[Int, Field(ge=1, le=3)] = 1
    crossover: Q("frequency", gt=0) = 0.2
    method: Literal["backward-euler", "tustin", "zoh", "forward-euler"] = "backward-euler"
    velocity_window: Annotated[int | float, BeforeValidator(_window)] = Field(
        default=0.03, json_schema_extra={"anyOf": [
            {"type": "integer", "minimum": 1, "maximum": MAX_WINDOW},
            {"type": "number", "exclusiveMinimum": 0, "maximum": 1.0},
            {"type": "string", "pattern": r"^\s*[-+]?(\d|\.\d)"}]},
        description="span of the real derivative (1 - z^-N)/(N Ts): a time"
        " (\"30 ms\" or 0.03 [s], N = round(window / ts), at most 1 s) or an integer number"
        " of samples N")

    def window_samples(self, ts: float) -> int:
        """The real derivative's ``N_w`` at sample time ``ts`` [s]."""
        return window_samples(self.velocity_window, ts)


class Yaw(_Table):
    """Yaw PI: given gains (differential voltage per rad of yaw error), or specs to design
    them from (``bandwidth``: the loop's crossover frequency; ``damping``: its phase margin
    through the standard second-order loop; see balbot_cli/robot/yaw.py)."""

    kp: Q("voltage_per_angle", ge=0) = 3.3
    ki: Q("voltage_per_angle_time", ge=0) = 0.7
    bandwidth: Q("frequency", gt=0) | None = Field(
        default=None, description="design the PI for this crossover frequency (instead of"
        " kp, ki)")
    damping: Q("dimensionless", gt=0, lt=2) | None = Field(
        default=None, description="damping ratio of the designed yaw loop (with bandwidth;"
        " default 0.7)")

    @model_validator(mode="after")
    def _gains_or_specs(self) -> Yaw:
        if self.bandwidth is None:
            if self.damping is not None:
                raise KeyedError("damping", "needs yaw.bandwidth (the specs design the PI)")
        else:
            given = sorted({"kp", "ki"} & self.model_fields_set)
            if given:
                raise KeyedError(given[0], "give either kp and ki, or bandwidth (and"
                                 " damping) to design them, not both")
        return self


class Robot(_Table):
    """A two-wheeled balancing robot, as described in its parameter file."""

    name: Annotated[str, Field(min_length=1, max_length=200)]
    gravity: Q("acceleration", gt=0) = 9.81
    body: Annotated[list[Part], Field(min_length=1)] = Field(
        description="parts of the robot body (chassis, battery, motor stators, ...)")
    wheel: Wheel
    rotor: Rotor
    motor: Motor
    friction: Friction
    # sections a command may not read (`model`, `design` read none of them): optional here,
    # the properties below name the missing section when a command needs it
    battery_: Battery | None = Field(None, alias="battery")
    pwm_: Pwm | None = Field(None, alias="pwm")
    encoder_: Encoder | None = Field(None, alias="encoder")
    imu_: Imu | None = Field(None, alias="imu")
    design: Design = Design.model_construct()
    estimator: Estimator = Estimator.model_construct()
    yaw: Yaw = Yaw.model_construct()
    tolerance: Tolerance | None = None
    timing: Timing = Timing.model_construct()
    setpoints: Setpoints = Setpoints.model_construct()
    requirements: Requirements = Requirements.model_construct()

    @property
    def latency(self) -> float:
        """The latency [s]: ``[timing] latency``, or the sum of its parts (0 without them)."""
        t = self.timing
        if t.latency is not None:
            return float(t.latency)
        total = 0.0
        if self.imu_ is not None:
            if self.imu_.output_rate is not None:
                total += 0.5 / self.imu_.output_rate
            if self.imu_.filter_delay is not None:
                total += self.imu_.filter_delay
        if t.bus_transfer is not None:
            total += t.bus_transfer
        if t.controller_cycles is not None and t.clock is not None:
            total += t.controller_cycles / t.clock
        return total

    def latency_parts(self) -> list[tuple[str, float]]:
        """``(what, seconds)`` of :attr:`latency` (one row when it is given whole)."""
        t = self.timing
        if t.latency is not None:
            return [("timing.latency", float(t.latency))]
        rows = []
        if self.imu_ is not None and self.imu_.output_rate is not None:
            rows.append(("IMU data age 1/(2 imu.output_rate)", 0.5 / self.imu_.output_rate))
        if self.imu_ is not None and self.imu_.filter_delay is not None:
            rows.append(("imu.filter_delay", float(self.imu_.filter_delay)))
        if t.bus_transfer is not None:
            rows.append(("timing.bus_transfer", float(t.bus_transfer)))
        if t.controller_cycles is not None and t.clock is not None:
            rows.append(("timing.controller_cycles / clock", t.controller_cycles / t.clock))
        return rows

    def _section(self, name: str):
        value = getattr(self, name + "_")
        if value is None:
            raise ParameterError(f"{name}: missing: this command needs the [{name}] table"
                                 f" (see `balbot init --preset lab` for an example)", key=name)
        return value

    @property
    def battery(self) -> Battery:
        return self._section("battery")

    @property
    def pwm(self) -> Pwm:
        return self._section("pwm")

    @property
    def encoder(self) -> Encoder:
        return self._section("encoder")

    @property
    def imu(self) -> Imu:
        return self._section("imu")

    @model_validator(mode="after")
    def _cross_checks(self) -> Robot:
        names = [p.name for p in self.body]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise KeyedError("body", f"part names must be unique, repeated: {', '.join(dup)}")
        mass = sum(p.mass * (2 if p.mirror else 1) for p in self.body)
        z = sum(p.mass * (2 if p.mirror else 1) * p.com[2] for p in self.body) / mass
        if not z > 0:
            raise KeyedError("body", f"the body's centre of mass is at z = {z:.6g} m, not above"
                             " the wheel axle (z > 0): not an inverted pendulum; z points from"
                             " the axle toward the body's centre of mass")
        nyquist = 0.5 / self.design.ts
        if self.estimator.crossover >= nyquist:
            raise KeyedError(
                "estimator.crossover", f"must be below the Nyquist frequency 1/(2 design.ts) ="
                f" {nyquist:g} Hz (got {self.estimator.crossover:g} Hz)"
            )
        return self


# --------------------------------------------------------------------------- plausibility
#: Documented ranges of balancing robots (README, "Plausibility"): outside, a warning.
#: The sketch step with the Kalman filter on an ATmega32U4 (avr-gcc 5.4 -Os, simavr;
#: `verify --engine simavr` less the I2C read): about this many cycles, against 11,000 with
#: the complementary filter.  Exporting a Kalman file on a clock of an 8-bit class (at most
#: 20 MHz) that states fewer is warned about (:func:`kalman_timing_warning`).
KALMAN_AVR_CYCLES = 21_700
KALMAN_AVR_CLOCK = 20e6


def kalman_timing_warning(robot: Robot) -> str | None:
    """The warning for a Kalman robot whose ``[timing]`` states fewer controller cycles than
    the Kalman sketch step takes on an 8-bit board (:data:`KALMAN_AVR_CYCLES`), or ``None``:
    its verdict's latency would be short by the difference over the clock."""
    t = robot.timing
    if robot.estimator.kind != "kalman" or t.controller_cycles is None or t.clock is None \
            or t.clock > KALMAN_AVR_CLOCK or t.controller_cycles >= KALMAN_AVR_CYCLES:
        return None
    short = (KALMAN_AVR_CYCLES - t.controller_cycles) / t.clock
    return (f"timing.controller_cycles: {t.controller_cycles} cycles at {t.clock / 1e6:g} MHz"
            f" is below the ~{KALMAN_AVR_CYCLES:,} an ATmega32U4's sketch step takes with the"
            " Kalman filter (README, \"The Kalman filter in C\"): on such a board the latency"
            f" is {short * 1e3:.2g} ms longer than the verdict assumed; state the measured"
            " step and design again")

PLAUSIBLE: dict[str, tuple[float, float, str]] = {
    "robot mass": (0.05, 100.0, "kg"),
    "wheel radius": (0.005, 0.5, "m"),
    "body CoM height": (0.005, 2.0, "m"),
    "battery voltage": (3.0, 60.0, "V"),
    "gear ratio": (1.0, 1000.0, ""),
}


#: Magnitudes (SI, of a non-zero value) that some small robot may have, per kind: outside, a
#: value is a unit slip (a megaampere for a milliampere, metres for millimetres) and warns,
#: naming the likely intent (:func:`~balbot_cli.robot.units.likely_intent`).  Generous on
#: purpose: a hobby robot's extremes lie well inside.  Dimensionless values are not checked.
PLAUSIBLE_KINDS: dict[str, tuple[float, float]] = {
    "length": (1e-5, 10.0),                  # 10 µm offsets to a 10 m part
    "mass": (1e-5, 100.0),                   # 10 mg to 100 kg
    "time": (1e-7, 1e3),
    "angle": (1e-6, 100.0),
    "angular_velocity": (1e-4, 1e5),         # gyro ranges, rotor speeds up to ~1e6 rpm
    "frequency": (1e-4, 1e10),               # crossovers of 0.1 mHz to GHz clocks
    "voltage": (1e-3, 1e3),
    "current": (1e-5, 1e3),                  # a motor current above a kiloampere is a slip
    "resistance": (1e-2, 1e5),
    "torque": (1e-6, 1e3),
    "torque_constant": (1e-5, 100.0),
    "back_emf_constant": (1e-5, 100.0),
    "rotational_damping": (1e-12, 10.0),
    "acceleration": (1e-3, 1e4),
    "accel_noise_density": (1e-7, 1.0),      # 10 ng/√Hz to 0.1 g/√Hz
    "gyro_noise_density": (1e-8, 0.1),       # 6e-7 dps/√Hz to 6 dps/√Hz
    "inertia": (1e-13, 100.0),
    "angular_acceleration": (1e-4, 1e5),
    "voltage_per_angle": (1e-6, 1e4),
    "speed": (1e-4, 100.0),
    "voltage_per_angle_time": (1e-6, 1e4),
}
#: Narrower ranges for single keys (dotted path, list indices dropped).
PLAUSIBLE_KEYS: dict[str, tuple[float, float]] = {
    "gravity": (0.1, 100.0),
    "timing.clock": (1e4, 1e10),             # 10 kHz to 10 GHz: "16 mHz" meant MHz
}


def _quantities(model: BaseModel, raw: Any, prefix: str = ""
                ) -> list[tuple[str, str, Any, float]]:
    """``(dotted key, kind, value as written, SI value)`` of every quantity of a validated
    table; the written value is taken from ``raw`` (the TOML table), ``None`` when absent."""
    out: list[tuple[str, str, Any, float]] = []
    for name, field in type(model).model_fields.items():
        if name == "tolerance":
            continue  # spreads, not values
        value = getattr(model, name)
        key = field.alias or name
        path = f"{prefix}.{key}" if prefix else key
        written = raw.get(key, raw.get(name)) if isinstance(raw, dict) else None
        kind = unit_of(field)
        if isinstance(value, BaseModel):
            out += _quantities(value, written, path)
        elif isinstance(value, (list, tuple)):
            for i, item in enumerate(value):
                w = written[i] if isinstance(written, list) and i < len(written) else None
                if isinstance(item, BaseModel):
                    out += _quantities(item, w, f"{path}[{i}]")
                elif kind and isinstance(item, float):
                    out.append((f"{path}[{i}]", kind, w, item))
        elif kind and isinstance(value, float):
            out.append((path, kind, written, value))
    return out


def _between(lo: float, hi: float) -> Callable[[float], bool]:
    """Whether a magnitude lies in ``[lo, hi]``."""
    return lambda v: lo <= abs(v) <= hi


def _implausible(key: str, kind: str, written: Any, value: float) -> str | None:
    """The warning for one quantity outside its plausible range, else ``None``."""
    from .units import UNITS, likely_intent

    lo, hi = PLAUSIBLE_KEYS.get(re.sub(r"\[\d+\]", "", key), PLAUSIBLE_KINDS.get(kind, (0, 0)))
    if hi == 0 or value == 0 or not math.isfinite(value) or lo <= abs(value) <= hi:
        return None
    si = UNITS[kind].si
    if written is None or isinstance(written, bool) or not isinstance(written, (str, int, float)):
        written = None  # not in the file as given (a default, or no file): no intent to guess
    shown = f'"{written}"' if isinstance(written, str) else _g(float(value if written is None
                                                                   else written))
    intent = None if written is None else likely_intent(written, kind, _between(lo, hi))
    why = f" ({intent[1]})" if intent and intent[1] else ""
    advice = f'did you mean "{intent[0]}"?' if intent else "check the value and its unit"
    return (f"{key} = {shown} is {_g(value)} {si}{why}, outside {_g(lo)} to {_g(hi)} {si} for"
            f" {UNITS[kind].description} of a small robot; {advice}")


def plausibility(robot: Robot, raw: dict[str, Any] | str | None = None) -> list[str]:
    """Warnings for values outside :data:`PLAUSIBLE`, :data:`PLAUSIBLE_KINDS` or
    :data:`PLAUSIBLE_KEYS`, or axes other than y (never errors).

    ``raw`` is the parameter file (its text or its TOML table): the warnings then quote each
    value as written and its likely intent (``"2800 MA" ... did you mean "2800 mA"?``);
    without it they quote the SI value and guess no intent.
    """
    if isinstance(raw, str):
        try:
            raw = tomllib.loads(raw)
        except (tomllib.TOMLDecodeError, ValueError, RecursionError):
            raw = None
    quantities = _quantities(robot, raw)
    per_key = [m for m in (_implausible(*q) for q in quantities) if m is not None]
    written = {key: (kind, text) for key, kind, text, _ in quantities}
    return _ranges(robot, [m.split(" = ", 1)[0] for m in per_key], written) + per_key


def _ranges(robot: Robot, flagged: list[str], written: dict[str, tuple[str, Any]]
            ) -> list[str]:
    """The robot-level ranges of :data:`PLAUSIBLE` and the wheel and rotor axes.

    A range whose value already has a per-key warning (its key in ``flagged``) is not
    repeated; one whose value is a single key of the file (``written``: key -> (kind, value
    as written)) names its likely intent."""
    from .units import likely_intent

    def count(p):
        return 2 if p.mirror else 1

    body_mass = sum(p.mass * count(p) for p in robot.body)
    values = {
        "robot mass": ("body, wheels and rotors",
                       body_mass + 2 * robot.wheel.mass + 2 * robot.rotor.mass),
        "wheel radius": ("wheel", robot.wheel.rolling_radius),
        "body CoM height": ("body", sum(p.mass * count(p) * p.com[2] for p in robot.body)
                            / body_mass),
        "gear ratio": ("motor.gear_ratio", robot.motor.gear_ratio),
    }
    if robot.battery_ is not None:
        values["battery voltage"] = ("battery.voltage", robot.battery_.voltage)
    source = {"wheel": "wheel.radius" if robot.wheel.radius is not None
              else "wheel.shape.radius", "motor.gear_ratio": "motor.gear_ratio",
              "battery.voltage": "battery.voltage"}
    out = []
    for what, (key, value) in values.items():
        lo, hi, unit = PLAUSIBLE[what]
        if lo <= value <= hi or source.get(key, key) in flagged:
            continue
        intent = None
        kind, text = written.get(source.get(key, ""), ("", None))
        if isinstance(text, (str, int, float)) and not isinstance(text, bool):
            intent = likely_intent(text, kind, _between(lo, hi))
        advice = f'did you mean "{intent[0]}"?' if intent else "check the value and its unit"
        u = f" {unit}" if unit else ""
        out.append(f"{key}: {what} {value:.4g}{u} is outside {lo:g} to {hi:g}{u}, the range"
                   f" of balancing robots: {advice}")
    for key, part in (("wheel", robot.wheel), ("rotor", robot.rotor)):
        if isinstance(part.shape, Cylinder) and part.shape.axis != "y":
            out.append(f"{key}.shape.axis: is {part.shape.axis!r}; a {key} spins about the"
                       " wheel axis y")
    return out


# --------------------------------------------------------------------------- loading
@dataclass(frozen=True)
class ParamsFile:
    """A validated parameter file: the robot, where it came from, its SHA-256."""

    robot: Robot
    source: str
    sha256: str
    text: str


#: ``balbot init --preset NAME``: the embedded parameter files.


def load_params(path: str | Path | None = None) -> ParamsFile:
    """Read and validate a parameter file; ``None`` loads the embedded lab robot.

    Raises
    ------
    ParameterError
        With one line naming the file and the dotted key (or line, for syntax errors).
    """
    data, source = read_params(path)
    return parse_params(data, source=source)


def cache_key(data: bytes) -> str:
    """SHA-256 of the file bytes, of the schema's own source (params, units, tolerance) and
    of the Python and pydantic versions (the layout of a pickled model): a validated robot
    stored under this key is valid for exactly these bytes and this code."""
    import sys

    import pydantic

    from . import tolerance, units

    h = hashlib.sha256(data)
    for mod in (__file__, units.__file__, tolerance.__file__):
        h.update(Path(mod).read_bytes())
    h.update(f"{sys.version}|pydantic {pydantic.VERSION}".encode())
    return h.hexdigest()


def robot_to_cache(robot: Robot) -> bytes:
    """The validated robot as a pickle (read back by :func:`params_from_cache` without
    validating again, so without building the models' validators: ~25 ms a command)."""
    import pickle

    return pickle.dumps(robot, protocol=pickle.HIGHEST_PROTOCOL)


def params_from_cache(blob: bytes, data: bytes, *, source: str) -> ParamsFile | None:
    """A :class:`ParamsFile` from :func:`robot_to_cache` output, or ``None`` if the bytes are
    not a pickled :class:`Robot`.  The unpickler loads balbot's own model classes and
    nothing else (no other global, so no code runs); the plausibility warnings are issued as
    for a fresh parse."""
    import io

    try:
        robot = _model_unpickler()(io.BytesIO(blob)).load()
    except Exception:  # noqa: BLE001 - any unreadable entry is a cache miss
        return None
    if type(robot) is not Robot:
        return None
    text = data.decode("utf-8")
    for message in plausibility(robot, text):
        warnings.warn(f"{source}: {message}", BalbotWarning, stacklevel=2)
    return (ParamsFile(robot=robot, source=source,
                                sha256=hashlib.sha256(data).hexdigest(),
                                text=text))


def _model_unpickler():
    import pickle
    import sys

    class ModelUnpickler(pickle.Unpickler):
        """Only the pydantic models of ``balbot_cli.robot.params`` and
        ``balbot_cli.robot.tolerance`` (the "restricting globals" recipe of the :mod:`pickle`
        documentation)."""

        def find_class(self, module, name):
            if module in ("balbot_cli.robot.params", "balbot_cli.robot.tolerance"):
                obj = getattr(sys.modules.get(module), name, None)
                if isinstance(obj, type) and issubclass(obj, BaseModel):
                    return obj
            raise pickle.UnpicklingError(f"{module}.{name} is not a balbot model")

    return ModelUnpickler


def parse_params(data: bytes, *, source: str = "<string>") -> ParamsFile:
    """Validate parameter-file bytes (UTF-8 TOML)."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParameterError(f"{source}: not UTF-8 text (byte {exc.start})") from None
    if not text.strip():
        raise ParameterError(f"{source}: file is empty, expected a TOML robot description"
                             " (start from `balbot init robot.toml`)")
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{source}: TOML syntax error: {exc}") from None
    except (ValueError, RecursionError) as exc:  # an integer of > 4300 digits, deep nesting
        raise ParameterError(f"{source}: cannot read the TOML ({str(exc).split(';')[0]})"
                             ) from None
    try:
        robot = Robot.model_validate(raw)
    except ValidationError as exc:
        key, message = _first_error(exc)
        raise ParameterError(f"{source}: {key}: {message}", key=key, source=source) from None
    for message in plausibility(robot, raw):
        warnings.warn(f"{source}: {message}", BalbotWarning, stacklevel=2)
    return (ParamsFile(robot=robot, source=source,
                                sha256=hashlib.sha256(data).hexdigest(), text=text))


def json_schema() -> dict:
    """The JSON Schema of the parameter file (for editors validating TOML)."""
    schema = _json_schema_keywords(Robot.model_json_schema(mode="validation"))
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "balbot robot parameter file"
    return schema


#: pydantic's constraint names -> JSON Schema keywords (pydantic writes the raw names where a
#: BeforeValidator stands in front of the constraint, as for the quantities)
_BOUNDS = {"gt": "exclusiveMinimum", "ge": "minimum", "lt": "exclusiveMaximum",
           "le": "maximum"}


def _json_schema_keywords(node: Any) -> Any:
    """Bounds as JSON Schema keywords, and a quantity (a node with a ``unit``) as what the
    file accepts: an SI number within the bounds, or a string with a unit (checked by
    balbot, not by the schema)."""
    if isinstance(node, list):
        return [_json_schema_keywords(v) for v in node]
    if not isinstance(node, dict):
        return node
    out = {_BOUNDS.get(k, k): _json_schema_keywords(v) for k, v in node.items()}
    if "unit" in out and out.get("type") == "number":
        number = {k: out.pop(k) for k in ("type", *_BOUNDS.values()) if k in out}
        out["anyOf"] = [number, {"type": "string", "pattern": r"^\s*[-+]?(\d|\.\d)",
                                 "description": f"a number and a unit, converted to"
                                                f" {out['unit']}"}]
    return out


# --------------------------------------------------------------------------- messages
def _dotted(loc: tuple) -> str:
    out = ""
    prev = None
    for item in loc:
        if isinstance(item, int):
            out += f"[{item}]"
        elif prev == "shape" and item in _SHAPE_TAGS:
            pass  # pydantic adds the union tag to the path; the file has no such key
        elif item in ("function-after", "function-before") or str(item).startswith(
            ("function-", "json-or-python", "lax-or-strict")
        ):
            pass
        else:
            out += ("." if out else "") + str(item)
        prev = item
    return out or "(top level)"


def _accepted_keys(loc: tuple) -> list[str] | None:
    """Keys accepted by the table at ``loc`` (best effort, for unknown-key errors)."""
    fields = _by_key(_model_at(loc))
    return sorted(fields) if fields else None


def _unit_at(loc: tuple) -> str | None:
    """The SI unit of the quantity key at ``loc`` (``None``: a plain number, or not found),
    so that a bound reads ``at most 1 s`` rather than ``at most 1.0``."""
    from .units import UNITS

    if not loc or not isinstance(loc[-1], str):
        return None
    fields = _by_key(_model_at(loc[:-1]))
    field = fields.get(loc[-1]) if fields else None
    kind = unit_of(field) if field is not None else None
    return None if kind in (None, "dimensionless") else UNITS[kind].si


def _model_at(loc: tuple) -> Any:
    """The table model at ``loc`` (``None`` when the path leaves the schema)."""
    model: Any = Robot
    for item in loc:
        if isinstance(item, int):
            continue
        if item in _SHAPE_TAGS:
            model = {"box": Box, "cylinder": Cylinder, "moments": Moments}[item]
            continue
        fields = _by_key(model)
        if fields is None or item not in fields:
            return None
        model = _model_of(fields[item].annotation)
    return model


def _by_key(model: Any) -> dict | None:
    """The model's fields by their key in the file (the alias, where there is one)."""
    fields = getattr(model, "model_fields", None)
    if fields is None:
        return None
    return {(f.alias or name): f for name, f in fields.items()}


def _model_of(annotation: Any) -> Any:
    import typing

    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = _model_of(arg)
        if found is not None:
            return found
    return None


def _closest(word: str, candidates: list[str], cutoff: float) -> str | None:
    import difflib

    found = difflib.get_close_matches(word, candidates, n=1, cutoff=cutoff)
    if not found:  # a case slip ("iyy") is closer than difflib thinks
        found = [c for c in candidates if c.lower() == word.lower()]
    return found[0] if found else None


def _typo(errors: list[dict]) -> tuple[str, str] | None:
    """An unknown key in a table that also misses a key: report the unknown key as a typo."""
    missing: dict[tuple, list[str]] = {}
    for err in errors:
        if err["type"] == "missing":
            missing.setdefault(tuple(err["loc"][:-1]), []).append(str(err["loc"][-1]))
    for err in errors:
        loc = tuple(err["loc"])
        if err["type"] == "extra_forbidden" and loc[:-1] in missing:
            names = missing[loc[:-1]]
            guess = _closest(str(loc[-1]), names, 0.0) or names[0]
            return _dotted(loc), f"unknown key; did you mean {guess!r}?"
    return None


def _first_error(exc: ValidationError) -> tuple[str, str]:
    errors = exc.errors(include_url=False)
    typo = _typo(errors)
    if typo is not None:
        return typo
    err = errors[0]
    loc = tuple(err["loc"])
    kind = err["type"]
    ctx = err.get("ctx") or {}
    got = err.get("input")
    key = _dotted(loc)
    if kind == "extra_forbidden":
        parent = loc[:-1]
        accepted = _accepted_keys(parent)
        hint = f"; accepted here: {', '.join(accepted)}" if accepted else ""
        guess = _closest(str(loc[-1]), accepted, 0.75) if accepted else None
        if guess is not None:
            return key, f"unknown key; did you mean {guess!r}?"
        return key, f"unknown key{hint}"
    if kind == "missing":
        return key, "missing (required key)"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        word = {"greater_than": "greater than", "greater_than_equal": "at least",
                "less_than": "less than", "less_than_equal": "at most"}[kind]
        bound = next(iter(ctx.values())) if ctx else "?"
        unit = _unit_at(loc)
        shown = f"{bound:g} {unit}" if unit and isinstance(bound, float | int) else bound
        return key, f"must be {word} {shown} (got {_show(got)})"
    if kind in ("finite_number",):
        return key, f"must be a finite number (got {_show(got)})"
    if kind in ("float_parsing", "float_type", "int_type", "int_parsing", "int_from_float"):
        return key, f"must be a number or a string with a unit (got {_show(got)})"
    if kind == "too_short" and isinstance(got, list):
        return key, f"must have at least {ctx.get('min_length')} entries (got {len(got)})"
    if kind == "too_long" and isinstance(got, list):
        return key, f"must have at most {ctx.get('max_length')} entries (got {len(got)})"
    if kind in ("too_short", "too_long"):
        return key, f"{err['msg'].lower()} (got {_show(got)})"
    if kind == "literal_error":
        return key, f"must be one of {ctx.get('expected')} (got {_show(got)})"
    if kind == "union_tag_invalid":
        return key, (f"unknown shape type {ctx.get('tag')!r}; accepted: "
                     f"{ctx.get('expected_tags')}")
    if kind == "union_tag_not_found":
        return key, "missing 'type' (one of 'box', 'cylinder', 'moments')"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return key, f"must be a table (got {_show(got)})"
    if kind == "list_type":
        return key, f"must be an array (got {_show(got)})"
    if kind in ("string_type", "bool_type", "bool_parsing"):
        return key, f"{err['msg'].lower()} (got {_show(got)})"
    if kind == "value_error":
        cause = ctx.get("error")
        if isinstance(cause, KeyedError):
            sub = cause.subkey
            return (f"{key}.{sub}" if loc else sub), cause.message
        msg = str(err["msg"])
        msg = msg.removeprefix("Value error, ")
        return key, msg
    return key, f"{err['msg']} (got {_show(got)})"


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
