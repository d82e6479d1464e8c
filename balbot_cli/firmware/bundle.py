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
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from .. import __version__
from ..errors import ExportError, NotReadyError
from .controller import FirmwareConfig

if TYPE_CHECKING:
    from ..design.loop import Verdict
    from ..design.stages import DesignOptions, DesignResult
    from ..estimate.stage import FilterOptions, FilterResult
    from ..robot.params import ParamsFile, Robot

__all__ = ["ExportBundle", "KalmanExport", "kalman_export", "export_bundle", "build_export"]


@dataclass(frozen=True)
class KalmanExport:
    """The steady-state Kalman filter the firmware runs (``[estimator] kind = "kalman"``,
    :class:`balbot_cli.estimate.kalman.KalmanGain`), as plain numbers (SI units).

    The filter's state ``s`` (:attr:`states`, ``n`` of them) is the plant's ``[gamma [rad],
    theta [rad, from the trim], gamma_dot [rad/s], theta_dot [rad/s]]``, then the gyro bias
    [rad/s] (with a gyroscope) and the last period's disturbances, voltage [V] and body
    torque [N m] (with an accelerometer); the measurements (:attr:`outputs`, ``p``) are
    ``enc`` [rad], ``gyro`` [rad/s], ``f_x``, ``f_z`` [m/s^2] of the sensors there are.
    Per sample (:mod:`balbot_cli.estimate.kalman`, "Gain")::

        s[k|k]   = s[k|k-1] + L (y - C s[k|k-1] - D u[k-1-d])
        s[k+1|k] = F s[k|k] + G0 u[k-d] + G1 u[k-d-1],   F = diag(Phi, 1, 0, 0)

    Attributes
    ----------
    states, outputs : tuple of str
    whole : int
        ``d``, whole samples of the latency.
    phi : 16 floats
        ``Phi`` (4, 4) row-major, the plant block of ``F``: the rest of ``F`` is 1 on the
        bias (a random walk) and 0 elsewhere (the disturbances are white), checked when
        the bundle is made.
    g0, g1 : 4 floats
        The plant rows of ``G0``, ``G1`` [per V] (the others are 0, checked).
    C : p * n floats
        ``C`` row-major.
    D : p floats
        ``D`` [per V] (the accelerometer sees the voltage held just before the sample).
    L : n * p floats
        The filter (measurement-update) gain, row-major.
    f_trim : 2 floats
        The accelerometer's body ``(f_x, f_z)`` at rest at the trim [m/s^2], subtracted
        from the raw reading.
    """

    states: tuple[str, ...]
    outputs: tuple[str, ...]
    whole: int
    phi: tuple[float, ...]
    g0: tuple[float, ...]
    g1: tuple[float, ...]
    C: tuple[float, ...]
    D: tuple[float, ...]
    L: tuple[float, ...]
    f_trim: tuple[float, float]

    @property
    def n(self) -> int:
        """The number of filter states."""
        return len(self.states)

    @property
    def p(self) -> int:
        """The number of measurements."""
        return len(self.outputs)

    @property
    def carried(self) -> int:
        """The states carried from one sample to the next (the plant's 4 and the bias): the
        disturbances are 0 in every prediction and their a posteriori values are never used
        (``F`` has zero columns for them), so the C keeps only these."""
        return 4 + (self.bias is not None)

    @property
    def uses_fz(self) -> bool:
        """``f_z`` moves the estimate: its column of ``L`` (on the carried states) has a
        nonzero float32 entry (upright without a trim the linearized ``f_z`` row and its
        gain are 0: the C then does not read it)."""
        if "f_z" not in self.outputs:
            return False
        j = self.outputs.index("f_z")
        return any(struct.unpack("<f", struct.pack("<f", self.L[i * self.p + j]))[0] != 0.0
                   for i in range(self.carried))

    @property
    def bias(self) -> int | None:
        """The index of the gyro bias state (``None`` without a gyroscope)."""
        return self.states.index("gyro_bias") if "gyro_bias" in self.states else None


def kalman_export(gain) -> KalmanExport:
    """The :class:`KalmanExport` of a :class:`balbot_cli.estimate.kalman.KalmanGain`.

    Raises
    ------
    ExportError
        ``F``, ``G0`` or ``G1`` do not have the structure the firmware relies on
        (``F = diag(Phi, 1, 0, 0)``, ``G_i = [Gamma_i; 0]``), a matrix has the wrong shape,
        or the latency is beyond 250 samples.
    """
    import numpy as np

    m = gain.model
    n, p = int(m.n), len(m.outputs)
    F = np.asarray(m.F, dtype=float)
    G0 = np.asarray(m.G0, dtype=float).reshape(-1)
    G1 = np.asarray(m.G1, dtype=float).reshape(-1)
    C = np.asarray(m.C, dtype=float)
    D = np.asarray(m.D, dtype=float).reshape(-1)
    L = np.asarray(gain.L, dtype=float)
    states = tuple(m.states)
    if (F.shape != (n, n) or G0.shape != (n,) or G1.shape != (n,) or C.shape != (p, n)
            or D.shape != (p,) or L.shape != (n, p) or len(states) != n or n < 4
            or tuple(states[:4]) != ("gamma", "theta", "gamma_dot", "theta_dot")):
        raise ExportError(f"kalman: unexpected filter shapes (n = {n}, p = {p})")
    rest = F.copy()
    rest[:4, :4] = 0.0
    expected = np.zeros((n, n))
    if "gyro_bias" in states:
        i_b = states.index("gyro_bias")
        expected[i_b, i_b] = 1.0
    if not (np.array_equal(rest, expected) and not G0[4:].any() and not G1[4:].any()):
        raise ExportError("kalman: the firmware runs F = diag(Phi, 1, 0, 0) and G = [Gamma; 0];"
                          " this filter's F or G differs")
    # what the C relies on to skip the products it need not form (exact: the entries are 0
    # or 1): gamma enters nothing but itself (Phi's first column, the accelerometer rows:
    # the robot is translation invariant), enc = gamma - theta, gyro = theta_dot + bias
    outputs = tuple(m.outputs)
    e = np.eye(n)
    structure = F[0, 0] == 1.0 and not F[1:4, 0].any() and not C[:, 0][1:].any() \
        and outputs[0] == "enc" and np.array_equal(C[0], e[0] - e[1]) and D[0] == 0.0
    if "gyro" in outputs:
        j = outputs.index("gyro")
        structure = structure and np.array_equal(C[j], e[3] + e[states.index("gyro_bias")]) \
            and D[j] == 0.0
    for name in ("f_x", "f_z"):
        if name in outputs and "gyro_bias" in states:
            structure = structure and C[outputs.index(name), states.index("gyro_bias")] == 0.0
    if not structure or outputs not in (("enc", "gyro", "f_x", "f_z"), ("enc", "gyro"),
                                        ("enc", "f_x", "f_z")):
        raise ExportError("kalman: the firmware relies on enc = gamma - theta, gyro ="
                          " theta_dot + bias and on gamma entering only itself; this filter's"
                          " C, D or Phi differ")
    whole = int(m.whole)
    if not 0 <= whole <= 250:
        raise ExportError(f"kalman: the firmware keeps at most 252 past commands (latency of"
                          f" {whole} whole samples)")
    ft = np.asarray(m.f_trim, dtype=float).reshape(-1)
    return KalmanExport(
        states=states, outputs=tuple(m.outputs), whole=whole,
        phi=_floats(F[:4, :4].ravel(), 16, "kalman Phi"), g0=_floats(G0[:4], 4, "kalman G0"),
        g1=_floats(G1[:4], 4, "kalman G1"), C=_floats(C.ravel(), p * n, "kalman C"),
        D=_floats(D, p, "kalman D"), L=_floats(L.ravel(), n * p, "kalman L"),
        f_trim=_floats(ft, 2, "kalman f_trim"))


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
    kalman : KalmanExport or None
        The steady-state Kalman filter that replaces the complementary filter and the
        velocity window (``[estimator] kind = "kalman"``; the C's ``BALBOT_KALMAN``);
        ``None``: the complementary filter (the ``filter_*``, ``cf_*`` and
        ``velocity_window`` fields are then what runs).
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
    kalman: KalmanExport | None = None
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
    if d.get("kalman") is None:  # and a robot with the complementary filter
        d.pop("kalman", None)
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
    The file's estimator (``[estimator] kind``) is what the bundle carries: the
    complementary filter, or the steady-state Kalman filter (:attr:`ExportBundle.kalman`,
    the very gain the Python controller and the verdict run).

    Raises
    ------
    ExportError
        A number is not finite (the generated C would not compile or would lie), or the
        Kalman filter's matrices lack the structure the C relies on (:func:`kalman_export`).
    NotReadyError
        The design is not ready to flash (fragile or unstable as implemented, with the
        latency) and ``force`` is off (an :class:`OptionError` of ``--force``).
    """
    from ..design.stages import build_verdict
    from ..robot.params import kalman_timing_warning
    from .config import controller_config, firmware_config

    params = design_result.model.params
    slow = kalman_timing_warning(params.robot)
    if slow is not None:  # the flashed step is longer than the verdict's latency assumed
        import warnings

        from ..warnings import BalbotWarning

        warnings.warn(f"{params.source}: {slow}", BalbotWarning, stacklevel=2)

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
        kalman=None if cfg.kalman is None else kalman_export(cfg.kalman),
        robot=robot,
    )
    _check_finite(bundle)
    return dataclasses.replace(bundle, design_sha256=design_hash(bundle))


def _check_finite(b: ExportBundle) -> None:
    if b.kalman is not None:
        for name, value in vars(b.kalman).items():
            if isinstance(value, tuple) and not all(
                    math.isfinite(v) for v in value if isinstance(v, float)):
                raise ExportError(f"kalman.{name}: not a finite number; nothing exported")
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
