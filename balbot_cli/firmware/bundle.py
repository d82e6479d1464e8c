"""What the firmware exports contain: one frozen bundle of plain numbers and metadata.

:func:`export_bundle` takes the numbers from :func:`balbot_cli.firmware.config.controller_config`,
i.e. from the very :class:`~balbot_cli.firmware.controller.ControllerConfig` the Python
controller (the specification) runs, so the C header, the JSON file and the
simulation cannot drift apart.  The generators (:mod:`balbot_cli.firmware.c_source`,
:mod:`balbot_cli.firmware.json_export`) only format this bundle; nothing here prints or
writes files.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from .. import __version__
from ..errors import ExportError, NotReadyError, ParameterError
from .controller import FirmwareConfig

if TYPE_CHECKING:
    from ..design.loop import Verdict
    from ..design.stages import DesignOptions, DesignResult
    from ..estimate.stage import FilterOptions, FilterResult
    from ..robot.params import ParamsFile, Robot

__all__ = ["ExportBundle", "export_bundle", "build_export"]


@dataclass(frozen=True)
class ExportBundle:
    """Everything the C and JSON exporters print (SI units, plain Python numbers).

    Attributes
    ----------
    tool_version : str
        ``balbot_cli.__version__``.
    robot_name : str
        ``name`` of the parameter file (untrusted text: escape before printing it).
    part_names : tuple of str
        Names of the body parts, the wheel and the rotor (untrusted text).
    params_sha256 : str
        SHA-256 of the parameter file bytes (hex).
    Ts : float
        Sample period [s]; the plant was discretized by exact ZOH at ``Ts``.
    integral : bool
        The design has integral action (``Ki`` is not ``None``).
    K : tuple of 4 float
        State feedback [V/rad, V/rad, V/(rad/s), V/(rad/s)].
    Ki : float or None
        Integrator gain [V/(rad*sample)]; ``None`` for the nominal design.
    Nx : tuple of 4 float
        State feedforward per rad of wheel-angle set-point.
    Nu : float
        Input feedforward [V/rad].
    anti_windup : bool
        Conditional integration at the voltage limit.
    filter_method : str
        Discretization of the complementary filter pair.
    filter_order : int
        ``n`` in 1..3.
    filter_fc, filter_Tc : float
        Crossover [Hz] and time constant ``1/(2 pi fc)`` [s].
    cf_den, cf_acc_num, cf_gyro_num, cf_incr_num : tuple of float, length n + 1
        Descending powers of ``z``: the shared denominator, the low-pass numerator
        applied to the accelerometer angle (``H(z)``), the high-pass numerator applied
        to the gyro integral (``1 - H(z)``), and the increment filter
        ``D(z) = (1 - H(z)) / (1 - z^-1)`` the estimator realizes.
    velocity_window : int
        ``N_w`` of the real derivative ``(1 - z^-N_w) / (N_w Ts)``.
    counts_per_rev : int
        Encoder counts per MOTOR revolution (after quadrature decoding).
    gear_ratio : float
        Gearbox ratio ``N``.
    rad_per_count_wheel : float
        ``2 pi / (counts_per_rev N)`` [rad per count at the wheel].
    wheel_radius, wheel_distance : float
        ``r`` and ``w`` [m].
    v_max : float
        Voltage limit (battery) [V].
    pwm_bits : int
        PWM resolution.
    pwm_max : int
        Largest duty code (``2^bits - 1`` or ``[pwm] max_code``).
    duty_per_volt : float
        ``pwm_max / v_max`` [1/V].
    yaw_kp : float
        [V/rad].
    yaw_ki : float
        [V/(rad s)].
    imu_axes : tuple of 3 str
        ``[imu] axes``: the body axis each sensor axis points along.
    imu_body_axes : tuple of 3 (int, float)
        For body x, y, z: the sensor axis index and the sign, ``v_b = sign * v_s[index]``.
    gravity : float
        [m/s²] (for the wiring checklist).
    implemented_stable : bool
        The verdict: the loop as implemented (with the estimator) is stable.
    spectral_radius : float
        Largest ``|z|`` of the implemented closed loop.
    forced : bool
        Exported with ``--force`` although not ready to flash (fragile or unstable).
    verdict_level : str
        ``ready``, ``fragile`` or ``unstable`` (:mod:`balbot_cli.design.readiness`).
    failed_floors : tuple of (name, value, limit, unit, kind)
        Each failed floor of a fragile design (:class:`balbot_cli.design.readiness.Floor`).
    latency : float
        The latency the verdict was reached with [s] (``[timing]`` or ``--latency``).
    firmware : FirmwareConfig
        Arming, checks, ramps, bus-voltage range and tilt approximation the firmware runs.
    design_sha256 : str
        SHA-256 of the whole design (every other field of the bundle: parameter-file
        hash, weights' result K/Ki/Nx/Nu, estimator, firmware limits, balbot version).
    theta_trim : float
        The tilt set-point [rad]: the trim tilt of a robot whose centre of mass is off the
        body z axis (:mod:`balbot_cli.robot.plant`); 0 for a centred robot.
    sensors : str
        ``"both"``, ``"gyro"`` (no accelerometer) or ``"accel"`` (no gyroscope): the sensors
        the controller reads (:mod:`balbot_cli.estimate.filters`, "One sensor missing"); the
        C never reads a missing one (``BALBOT_NO_ACCEL``, ``BALBOT_NO_GYRO``).
    """

    tool_version: str
    robot_name: str
    part_names: tuple[str, ...]
    params_sha256: str
    Ts: float
    integral: bool
    K: tuple[float, ...]
    Ki: float | None
    Nx: tuple[float, ...]
    Nu: float
    anti_windup: bool
    filter_method: str
    filter_order: int
    filter_fc: float
    filter_Tc: float
    cf_den: tuple[float, ...]
    cf_acc_num: tuple[float, ...]
    cf_gyro_num: tuple[float, ...]
    cf_incr_num: tuple[float, ...]
    velocity_window: int
    counts_per_rev: int
    gear_ratio: float
    rad_per_count_wheel: float
    wheel_radius: float
    wheel_distance: float
    v_max: float
    pwm_bits: int
    pwm_max: int
    duty_per_volt: float
    yaw_kp: float
    yaw_ki: float
    imu_axes: tuple[str, str, str] = ("x", "y", "z")
    imu_body_axes: tuple[tuple[int, float], ...] = ((0, 1.0), (1, 1.0), (2, 1.0))
    gravity: float = 9.81
    implemented_stable: bool = True
    spectral_radius: float = 0.0
    forced: bool = False
    verdict_level: str = "ready"
    failed_floors: tuple[tuple[str, float, float, str, str], ...] = ()
    latency: float = 0.0
    filter_warnings: tuple[str, ...] = ()
    firmware: FirmwareConfig = field(default_factory=FirmwareConfig)
    design_sha256: str = ""
    theta_trim: float = 0.0
    sensors: str = "both"
    #: the parameter file's robot (the IMU chip and the battery sense of the sketch's
    #: files); covered by ``params_sha256``, so not by the design hash
    robot: Robot | None = field(default=None, compare=False, repr=False)

    @property
    def trim_specific_force(self) -> tuple[float, float]:
        """``(f_x, f_z)`` [m/s²]: the body-axis accelerometer reading at rest at the trim."""
        from ..robot.sensors import rest_specific_force

        return rest_specific_force(self.theta_trim, self.gravity)

    @property
    def vel_gain(self) -> float:
        """``1 / (N_w Ts)`` [1/s], the gain of the real derivative."""
        return 1.0 / (self.velocity_window * self.Ts)

    @property
    def counts_per_rad(self) -> float:
        """Encoder counts per rad of wheel angle (relative to the body)."""
        return self.counts_per_rev * self.gear_ratio / (2.0 * math.pi)

    @property
    def rate_hz(self) -> int | None:
        """The sample rate as an integer [Hz], ``None`` when ``1/Ts`` is not one."""
        hz = round(1.0 / self.Ts)
        return hz if abs(hz * self.Ts - 1.0) < 1e-9 else None

    @property
    def ts_us(self) -> int:
        """The sample period in whole microseconds."""
        return round(self.Ts * 1e6)


def design_hash(bundle: ExportBundle) -> str:
    """SHA-256 over every field of ``bundle`` but the hash itself (canonical JSON, floats
    in ``repr`` precision); no timestamp, so the same design gives the same hash."""
    d = dataclasses.asdict(dataclasses.replace(bundle, robot=None))
    d.pop("design_sha256", None)
    d.pop("robot", None)
    if d.get("theta_trim") == 0.0:  # a centred robot hashes as before the trim existed
        d.pop("theta_trim")
    if d.get("sensors") == "both":  # so does a robot with both sensors
        d.pop("sensors")
    text = json.dumps(d, sort_keys=True, separators=(",", ":"), default=repr)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _floats(values, n: int, what: str) -> tuple[float, ...]:
    out = tuple(float(v) + 0.0 for v in values)  # + 0.0: -0.0 -> 0.0
    if len(out) != n:
        raise ExportError(f"{what}: expected {n} numbers, got {len(out)}")
    return out


def export_bundle(design_result: DesignResult, filter_result: FilterResult, *,
                  anti_windup: bool = True, verdict: Verdict | None = None,
                  force: bool = False, latency: float | None = None) -> ExportBundle:
    """The export of a design and its estimator, with the robot's limits.

    The numbers come from :func:`balbot_cli.firmware.config.controller_config`, the
    configuration the Python :class:`~balbot_cli.firmware.controller.Controller` runs.

    Raises
    ------
    ExportError
        A number is not finite (the generated C would not compile or would lie).
    NotReadyError
        The design is not ready to flash (fragile or unstable as implemented, with the
        latency) and ``force`` is off (an :class:`OptionError` of ``--force``).
    ParameterError
        The file's estimator is the Kalman filter (``[estimator] kind = "kalman"``, key
        ``estimator.kind``): the C has the complementary filter only, and exporting it under
        the Kalman filter's verdict would flash another loop than the one judged.
    """
    from ..design.stages import build_verdict

    params = design_result.model.params
    if params.robot.estimator.kind == "kalman":
        raise ParameterError(
            f"{params.source}: estimator.kind: \"kalman\" has no C export yet (the firmware"
            " runs the complementary filter): use kind = \"complementary\" to export",
            key="estimator.kind", source=params.source)
    from .config import controller_config, firmware_config

    if verdict is None:
        verdict = build_verdict(design_result, filter_result, latency=latency)
    if not verdict.stable and not force:
        raise NotReadyError("refusing to export a controller that is unstable as"
                          f" implemented: {verdict.advice()}; --force exports it anyway (the"
                          " verdict is then stated in the files)")
    level = verdict.level
    failed = () if verdict.readiness is None else tuple(
        (f.name, float(f.value), float(f.limit), f.unit, f.kind)
        for f in verdict.readiness.failed)
    if level == "fragile" and not force:
        raise NotReadyError("refusing to export a design that is not ready to flash:"
                          f" {verdict.readiness.summary()}; --force exports it anyway (the"
                          " verdict and the failed floors are then stated in the files)")

    cfg = controller_config(design_result, filter_result, anti_windup=anti_windup)
    nx = [float(v) for v in cfg.Nx.ravel()]
    if any(abs(a - b) > 1e-12 for a, b in zip(nx, (1.0, 0.0, 0.0, 0.0), strict=True)) \
            or abs(float(cfg.Nu)) > 1e-12:
        raise ExportError(f"the firmware needs a translation-invariant design (Nx = [1, 0, 0,"
                          f" 0], Nu = 0); got Nx = {nx}, Nu = {float(cfg.Nu)!r}")
    if not 1 <= int(cfg.estimator.velocity_window) <= 255:
        raise ExportError("velocity window: the firmware keeps at most 255 samples, got"
                          f" {cfg.estimator.velocity_window}")
    est = cfg.estimator
    f = est.filter
    robot = params.robot
    n = f.order
    cpr = int(robot.encoder.counts_per_rev)
    gear = float(est.gear_ratio)
    bundle = ExportBundle(
        tool_version=__version__,
        robot_name=robot.name,
        part_names=tuple(p.name for p in (*robot.body, robot.wheel, robot.rotor)),
        params_sha256=params.sha256,
        Ts=float(cfg.Ts),
        integral=cfg.Ki is not None,
        K=_floats(cfg.K.ravel(), 4, "K"),
        Ki=None if cfg.Ki is None else float(cfg.Ki) + 0.0,
        Nx=_floats(cfg.Nx.ravel(), 4, "Nx"),
        Nu=float(cfg.Nu) + 0.0,
        anti_windup=bool(cfg.anti_windup),
        filter_method=str(f.method),
        filter_order=int(n),
        filter_fc=float(f.fc),
        filter_Tc=float(f.Tc),
        cf_den=_floats(f.lp_den, n + 1, "filter den"),
        cf_acc_num=_floats(f.lp_num, n + 1, "filter acc_num"),
        cf_gyro_num=_floats(f.hp_num, n + 1, "filter gyro_num"),
        cf_incr_num=_floats(f.hp_incr_num, n + 1, "filter incr_num"),
        velocity_window=int(est.velocity_window),
        counts_per_rev=cpr,
        gear_ratio=gear,
        rad_per_count_wheel=2.0 * math.pi / (cpr * gear),
        wheel_radius=float(est.wheel_radius),
        wheel_distance=float(est.wheel_distance),
        v_max=float(cfg.v_max),
        pwm_bits=int(cfg.pwm_bits),
        pwm_max=int(cfg.max_code),
        duty_per_volt=float(cfg.duty_per_volt),
        yaw_kp=float(cfg.yaw.kp),
        yaw_ki=float(cfg.yaw.ki),
        imu_axes=tuple(robot.imu.axes),
        imu_body_axes=est.body_axes(),
        gravity=float(design_result.model.plant.g),
        implemented_stable=verdict.stable,
        spectral_radius=float(verdict.spectral_radius),
        forced=bool(force and level != "ready"),
        verdict_level=level,
        failed_floors=failed,
        latency=float(verdict.latency),
        filter_warnings=tuple(f.warnings),
        firmware=firmware_config(design_result, cfg),
        theta_trim=float(cfg.theta_trim) + 0.0,
        sensors=str(est.sensors),
        robot=robot,
    )
    _check_finite(bundle)
    return dataclasses.replace(bundle, design_sha256=design_hash(bundle))


def _check_finite(b: ExportBundle) -> None:
    for name, value in vars(b).items():
        values = value if isinstance(value, tuple) else (value,)
        for v in values:
            if isinstance(v, float) and not math.isfinite(v):
                raise ExportError(f"{name}: not a finite number ({v!r}); nothing exported")


def build_export(params_file: ParamsFile, design_opts: DesignOptions,
                 design_file: Path | None = None, filter_opts: FilterOptions | None = None,
                 *, force: bool = False, latency: float | None = None) -> ExportBundle:
    """Design (or load a saved design) and its estimator, as an export bundle.

    Parameters
    ----------
    params_file : ParamsFile
        The validated parameter file.
    design_opts : DesignOptions
        Used when ``design_file`` is ``None``.
    design_file : Path, optional
        A design saved by ``balbot design -o``; refused when its parameter hash
        differs from ``params_file``'s.

    Raises
    ------
    OptionError
        ``--design: ...`` for a missing, foreign or mismatching design file.
    """
    from ..design.designfile import resolve_controller

    design, filt = resolve_controller(params_file, design_opts, design_file, filter_opts)
    return export_bundle(design, filt, force=force, latency=latency)
