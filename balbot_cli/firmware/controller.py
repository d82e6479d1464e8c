"""The discrete controller the firmware runs: estimator + LQR with integral action + yaw PI,
hardened for a real robot (arming, fall cut-off, sensor checks, ramps, bus voltage).

This is the single specification of the on-robot controller.  The simulator
drives it, and the C99 reference controller (``balbot export-controller``) is
tested sample by sample against it.  Per sample ``k`` (period ``Ts``):

1. sensor checks on the raw sample (:class:`FirmwareConfig`): a non-finite or
   out-of-range value, an all-zero accelerometer (every ``|f_i| < acc_min``), an
   encoder jump above ``enc_step_max`` counts, or ``stuck_samples`` identical IMU
   samples in a row make the sample BAD (``FAULT_SENSOR``).  A bad sample is not fed to
   the estimator: the last good estimate is held, and the velocity window restarts at the
   next good sample (refilled from its counts and tilt: the rates read 0 and build up over
   ``N_w`` samples, never above the true rate).  More than ``hold_samples`` bad
   samples in a row latch ``FAULT_SENSOR_TIMEOUT`` (motors off); an encoder jump also
   latches ``FAULT_ENCODER`` (motors off: a wrapped 16-bit counter, 65,536 counts, would
   otherwise land in the position error on the next sample);
2. state estimate ``x_hat = [gamma, theta, gamma_dot, theta_dot]`` and yaw ``psi_hat``
   from the raw measurements (:class:`~balbot_cli.estimate.filters.Estimator`; with
   ``fast_tilt`` the accelerometer tilt is the division-free ``s (4 - c) / 3``,
   ``s = -f_x / g``, ``c = f_z / g`` (``theta - theta^5/30 + ...`` for ``|f| = g``); see
   :func:`fast_tilt`);
3. arming (modes ``DISARMED -> ARMING -> ARMED``): with ``arm`` on and no latched
   fault, ``arm_samples`` consecutive good samples with ``|theta| < arm_tilt`` (``theta``
   counted from the tilt set-point ``theta_trim``, here and in the fall limit and the law)
   (the tilt filter restarts at the accelerometer tilt at the first sample of each
   settle run, so that a filter still converging cannot arm a tilted robot),
   ``|theta_dot| < arm_rate`` and body ``f_z >= arm_fz_min`` (not lying on a side, where
   the tilt reads ~0, nor upside down) arm the motors; at arming the integrators restart
   at 0 and (``capture_reference``) the set-points start at the current encoder position
   and heading.  While armed, ``|theta_hat| > fall_limit`` or ``fall_fz_samples`` good
   samples in a row with ``f_z < fall_fz_min`` latch ``FAULT_FALL``.  Latched
   faults clear only when ``arm`` goes off; until then (and whenever not ARMED) all
   voltages and duties are 0 and the integrators are held at 0;
4. set-points in integer arithmetic (:class:`SetpointScales`: ``q`` = 1/256 encoder
   count, :data:`Q_BITS`), so that they do not lose resolution far from the start and
   cost no float operation while a ramp is idle: the forward origin is an integer count
   plus a fraction in ``q``; the error ``counts - origin`` is clamped to +-(2^22 - 1)
   counts before it is scaled (monotonic, within int32); a command is converted to ``q``
   (float32 product, truncated)
   only when it changes (float32 bits), and only one command is looked at per sample, in
   turn ``v_cmd``, ``x_ref``, ``yaw_rate_cmd``, ``psi_cmd`` from the first armed sample (no
   sample pays more than one conversion, nor a conversion and a quarter of the bus
   voltage's Newton step, step 9: a conversion postpones that quarter to the next sample,
   where a changed command waits one sample, its slot not advanced; a change waits at
   most 3 samples, one more for each changed command looked at right after a conversion
   on the way: 3 when one command changes, 7 at worst, every command changing at every
   sample); forward velocity command ``v_cmd`` [m/s] rate-limited by ``ramp_accel`` and
   integrated into the origin; position command ``x_ref`` [m]
   (relative to the origin) rate-limited by ``ramp_speed``.  The same for yaw
   (``yaw_rate_cmd`` [rad/s] by ``yaw_ramp_accel``, ``psi_cmd`` [rad] by
   ``yaw_ramp_rate``).  ``r`` [rad] is the wheel-angle set-point.  Without finite ramps
   (:data:`LEGACY_FIRMWARE`, the simulator) the set-points are plain floats, followed at
   once;
5. common-mode voltage (the handout's law)
   ``u = Nu r - K (x_hat - Nx r) - Ki x_I``, with ``gamma - r`` formed from the
   integer difference of encoder counts, saturated to
   ``u_sum = clip(u, +-v_lim)``; ``v_lim`` is the measured bus voltage (at most ``v_max``),
   a finite positive reading clamped into ``[v_bus_min, v_bus_max]`` (compared in float32;
   outside: ``FAULT_VBUS``; the loop gain stays continuous at the window edges), and
   the nominal ``v_max`` for no reading (0) or a negative, NaN or infinite one
   (``FAULT_VBUS``);
6. integrator ``x_I[k+1] = x_I[k] + (y - r)``, ``y = gamma_hat``, with anti-windup by
   conditional integration: the update is skipped when ``u`` is saturated and the
   update would push ``u`` further into saturation (``-Ki (y - r)`` has the sign of ``u``);
7. differential mode with common-mode priority: yaw PI ``u_d = kp e + ki x_yaw``,
   ``e = psi_ref - psi_hat``, clipped to the headroom ``v_lim - |u_sum|`` (the balance
   voltage is never sacrificed to yaw); ``x_yaw[k+1] = x_yaw[k] + Ts e`` unless the
   clip is active and ``e`` has the sign of ``u_d`` (anti-windup), and
   ``|x_yaw| <= v_max / ki``;
8. ``u_l = u_sum - u_delta``, ``u_r = u_sum + u_delta`` (within +-v_lim by construction);
9. PWM duty codes ``round(u * s)``, round half away from zero (``(floor(2 |u| s) + 1) >> 1``:
   no addition of 0.5), clipped to
   ``+-(2^bits - 1)`` after rounding (the sign of ``u``); ``s = (2^bits - 1) / V_max``
   (nominal) or, with a measured bus voltage, ``s`` tracks ``P / v_bus`` (``P`` the largest
   code) by Newton steps ``s <- s (2 - e)``, ``e = clip((v_bus / P) s, 0.5, 1.5)`` (no
   division; near the fixed point the relative error squares at each step: 12 % off ->
   1.4 % -> 2e-4; the clip makes it converge from any bus step inside the window, where
   ``e (2 - e)`` alone diverges for ``e >= 2``), and ``s`` is kept within
   ``[P / v_bus_max, P / v_bus_min]``.  With the firmware's fixed-point set-points a step
   is four quarters, one float operation each (``t = v_bus / P``; ``e = clip(t s)``;
   ``f = 2 - e``; ``s <- clip(s f)``), one quarter per sample except in a sample that
   converts a command (step 4): that quarter runs the next sample, before any command, so
   a step takes 4 samples, at most 8; else one step per sample.

**One sensor missing** (``[imu]`` without an accelerometer or without a gyroscope,
``config.estimator.sensors``): the estimator runs the complementary filter with that input at
zero (:mod:`balbot_cli.estimate.filters`, "One sensor missing") and nothing reads the missing
sensor: its range, all-zero and stuck checks are left out (step 1 checks the other sensor);
without an accelerometer there is no ``f_z`` attitude check (arming and the fall cut-off use
the tilt estimate alone), and the restart of the tilt filter at each settle run starts it at
``tilt_rest`` (the trim: the robot is held upright while it arms).  The C does the same
(``BALBOT_NO_ACCEL``, ``BALBOT_NO_GYRO``).

Defaults: :data:`LEGACY_FIRMWARE` (every check off, armed from the first sample, no
ramps, set-points relative to encoder zero, exact ``atan2``) so that
:func:`balbot_cli.sim.simulate.simulate` runs the plain law; the only change a simulation
can see is step 7 (yaw clipped to the headroom) when the common mode saturates.
Without integral action (``Ki = None``) step 6 is skipped and ``x_I`` stays 0.

*Size.* Over 800 lines: the controller spec the C mirrors, line for line; split it into
the estimator glue, the fixed-point set-points and the safety checks only together with the
C templates (``templates/balbot_controller.c``), so that the two stay comparable.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from dataclasses import dataclass, field

import numpy as np

from ..estimate.filters import Estimator, EstimatorConfig, Measurements, StateEstimate, YawPI
from ..estimate.kalman import KalmanEstimator, KalmanGain

__all__ = ["ControllerConfig", "ControlOutput", "Controller", "FirmwareConfig",
           "LEGACY_FIRMWARE", "SetpointScales", "Q_BITS", "duty_code", "fast_tilt",
           "tilt_constants", "tilt_error_bound", "MODE_DISARMED", "MODE_ARMING",
           "MODE_ARMED", "FAULT_SENSOR", "FAULT_SENSOR_TIMEOUT", "FAULT_FALL", "FAULT_VBUS",
           "FAULT_ENCODER"]

MODE_DISARMED, MODE_ARMING, MODE_ARMED = 0, 1, 2
#: this sample was rejected (estimate held); not latched
FAULT_SENSOR = 1
#: more than hold_samples bad samples in a row; latched until arm goes off
FAULT_SENSOR_TIMEOUT = 2
#: |theta_hat| > fall_limit while armed; latched until arm goes off
FAULT_FALL = 4
#: measured bus voltage outside [v_bus_min, v_bus_max] (clamped into it) or negative/NaN/inf
#: (nominal used); not latched
FAULT_VBUS = 8
#: an encoder step above enc_step_max (a wrapped 16-bit counter, a glitch): the counts can
#: no longer be trusted as a position; latched until arm goes off
FAULT_ENCODER = 16
_LATCHED = FAULT_SENSOR_TIMEOUT | FAULT_FALL | FAULT_ENCODER
_INF = math.inf

#: fraction bits of the fixed-point set-points: q = 2^-Q_BITS encoder counts
Q_BITS = 8
_Q = 1 << Q_BITS
#: |set-point quantities| in q stay below this (int32 with room for a ramp step)
_Q_LIMIT = 2 ** 30
#: |counts - origin| is clamped to this before the error is formed (2^22 - 1 counts)
_D_LIMIT = 2 ** (30 - Q_BITS) - 1


def tilt_constants(gravity: float) -> tuple[float, float, float]:
    """``(A, B, C)`` of the division-free tilt: ``theta_acc = f_x (f_z A + B)`` for
    ``f_z > 0``, i.e. ``s (4 - c) / 3`` with ``s = -f_x / g``, ``c = f_z / g``
    (``A = 1 / (3 g^2)``, ``B = -4 / (3 g)``); beyond 90 deg (``f_z <= 0``)
    ``theta_acc = sign(-f_x) (4/3 + f_z C)``, ``C = -1 / (3 g)``."""
    g = float(gravity)
    return 1.0 / (3.0 * g * g), -4.0 / (3.0 * g), -1.0 / (3.0 * g)


def fast_tilt(f_x: float, f_z: float, gravity: float) -> float:
    """The accelerometer tilt the firmware's way, without a division or ``atan2``.

    With ``s = -f_x / g`` and ``c = f_z / g`` (body-axis specific force), for ``f_z > 0``
    ``theta_acc = s (4 - c) / 3``.  For a static sensor (``|f| = g``: ``s = sin theta``,
    ``c = cos theta``) that is ``theta - theta^5/30 + theta^7/252 - ...``, an alternating
    series with decreasing terms up to 90 deg, so ``|theta_acc - theta| <= theta^5 / 30``
    (0.01 deg at 20 deg, 0.07 deg at 30 deg, 0.15 deg at 34.4 deg = 0.6 rad), and it rises
    monotonically to 4/3 rad at 90 deg.  Beyond (``f_z <= 0``) it reads
    ``sign(s) (4 - c) / 3``: 4/3 to 5/3 rad, monotonic up to 180 deg (a robot pitched onto
    its face reads past the fall limit).  ``f_x`` is first clamped to ``[-g, g]`` and
    ``f_z`` to ``[-g, 4 g]`` (cheap compares): a shock with ``|f_x| > g`` reads at most
    1 rad (``f_z = g``) and every reading is within 5/3 rad; a still sensor (``|f| = g``)
    is not affected, nor is the scale behaviour below (``f_z`` above ``g`` is kept).
    The tilt alone cannot tell upright from lying on a side (gravity on body y: ``f_x ~ 0``,
    ``f_z ~ 0``): the controller's arming and cut-off also look at ``f_z``
    (:class:`FirmwareConfig` ``arm_fz_min``, ``fall_fz_min``).

    Unlike ``atan2`` it depends on the accelerometer's scale: with gains ``1 + e_x``,
    ``1 + e_z`` on the two axes (see :func:`tilt_error_bound`) the reading moves by
    ``(e_x (4 - c) - e_z (1 + e_x) c) s / 3``, about ``(e_x - e_z / 3) theta``; a common
    scale error ``e`` (``|f| = (1 + e) g``) gives about ``(2/3) e theta``.
    """
    g = float(gravity)
    a, b, c = tilt_constants(g)
    f_x = min(max(f_x, -g), g)  # |f_x| > g (a shock): |s| <= 1, the reading stays bounded
    f_z = min(max(f_z, -g), 4.0 * g)  # 4 - c >= 0 (the firmware rejects |f_z| > 4 g anyway)
    if f_z > 0.0:
        return f_x * (f_z * a + b)
    return math.copysign(4.0 / 3.0 + f_z * c, -f_x)


def tilt_error_bound(theta: float, e_x: float = 0.0, e_z: float = 0.0) -> float:
    """Bound on ``|fast_tilt - theta|`` for ``|theta| <= pi/2`` with accelerometer gains
    ``1 + e_x`` (body x) and ``1 + e_z`` (body z): the static series bound
    ``theta^5 / 30`` plus the exact scale term ``|s| (|e_x| (4 - c) + |e_z| (1 + |e_x|) c)
    / 3`` (``s = sin theta``, ``c = cos theta``)."""
    t = abs(float(theta))
    if t > math.pi / 2:
        raise ValueError("tilt_error_bound: |theta| <= pi/2")
    s, c = math.sin(t), math.cos(t)
    return t ** 5 / 30.0 + s * (abs(e_x) * (4.0 - c) + abs(e_z) * (1.0 + abs(e_x)) * c) / 3.0


def _f32(x: float) -> float:
    """``x`` rounded to float32 (the C's arithmetic for the command conversions)."""
    return struct.unpack("<f", struct.pack("<f", float(x)))[0]


def _f32_bits(x: float) -> int:
    """The float32 bit pattern of ``x`` (what the C compares to see a changed command)."""
    return struct.unpack("<I", struct.pack("<f", float(x)))[0]


#: what a look at a set-point command did (:meth:`_IntSetpoint.take`, the C's balbot_take):
#: unchanged; changed and converted; changed and left for the next look
_LOOK_SAME, _LOOK_TAKE, _LOOK_WAIT = 0, 1, 2


def _trunc_q(x: float) -> int:
    """float -> int32 as the C cast does (toward zero)."""
    return int(x)


@dataclass(frozen=True)
class SetpointScales:
    """The fixed-point set-point constants the C and the Python controller share.

    ``*_q`` are float32 factors from a command to ``q`` (1/256 count; ``v``, ``w`` per
    sample), ``*_step`` integer ramp steps in ``q`` per sample, ``*_max`` the largest
    accepted |command| (``cmd_max`` or the int32 range of the target, whichever is
    smaller; a larger command is clamped to it, a non-finite rate command means 0 and a
    non-finite position or heading command is ignored).
    """

    x_q: float          # q of (enc_l + enc_r) per metre
    v_q: float          # q per sample per (m/s)
    psi_q: float        # q of (enc_r - enc_l) per rad
    w_q: float          # q per sample per (rad/s)
    x_step: int         # position ramp [q per sample]
    v_step: int         # speed ramp [q per sample per sample]
    psi_step: int
    w_step: int
    x_max: float
    v_max: float
    psi_max: float
    w_max: float

    @classmethod
    def for_robot(cls, counts_per_rad: float, wheel_radius: float, wheel_distance: float,
                  Ts: float, fw: FirmwareConfig) -> SetpointScales:
        csum_per_m = 2.0 * float(counts_per_rad) / float(wheel_radius)
        cdiff_per_rad = float(wheel_distance) / float(wheel_radius) * float(counts_per_rad)
        ts = float(Ts)
        x_q = _f32(csum_per_m * _Q)
        v_q = _f32(csum_per_m * ts * _Q)
        psi_q = _f32(cdiff_per_rad * _Q)
        w_q = _f32(cdiff_per_rad * ts * _Q)

        def step(rate: float, per_unit: float) -> int:
            return max(1, round(rate * ts * per_unit))

        def cap(k: float, limit: float) -> float:
            return _f32(min(fw.cmd_max, limit, 0.999 * _Q_LIMIT / k))

        return cls(x_q=x_q, v_q=v_q, psi_q=psi_q, w_q=w_q,
                   x_step=step(fw.ramp_speed, x_q), v_step=step(fw.ramp_accel, v_q),
                   psi_step=step(fw.yaw_ramp_rate, psi_q), w_step=step(fw.yaw_ramp_accel, w_q),
                   x_max=cap(x_q, fw.x_cmd_max), v_max=cap(v_q, fw.v_cmd_max),
                   psi_max=cap(psi_q, fw.psi_cmd_max), w_max=cap(w_q, fw.w_cmd_max))


class _IntSetpoint:
    """One fixed-point set-point pair as the C runs it: an origin (int count ``i`` plus a
    fraction ``f`` in q, 0 <= f < 256) moved by a ramped rate ``rate`` [q per sample], and a
    ramped offset ``off`` [q]; the targets come from the last accepted commands."""

    __slots__ = ("i", "f", "rate", "rate_t", "rate_cmd", "off", "off_t", "off_cmd")

    def __init__(self, origin: int = 0) -> None:
        self.i = int(origin)
        self.f = 0
        self.rate = self.rate_t = self.off = self.off_t = 0
        self.rate_cmd = self.off_cmd = 0.0

    def take(self, which: str, cmd: float, k: float, max_cmd: float, hold: bool = False) -> int:
        """Look at a command (``which``: "rate" or "off"); a changed one (float32 bits, as
        the C) is converted: beyond ``max_cmd`` clamped to it; non-finite: a rate 0 (stop),
        an offset ignored.  ``hold`` (a postponed Newton quarter runs this sample): a changed
        command is left for the next look.  Returns :data:`_LOOK_SAME`, :data:`_LOOK_TAKE`
        or :data:`_LOOK_WAIT`."""
        bits = _f32_bits(cmd)
        if bits == _f32_bits(getattr(self, which + "_cmd")):
            return _LOOK_SAME
        if hold:
            return _LOOK_WAIT
        setattr(self, which + "_cmd", cmd)
        c = _f32(cmd)
        if not math.isfinite(c):
            if which == "rate":
                setattr(self, which + "_t", 0)
            return _LOOK_TAKE
        if abs(c) > max_cmd:
            c = math.copysign(max_cmd, c)
        setattr(self, which + "_t", _trunc_q(_f32(c * k)))
        return _LOOK_TAKE

    def step(self, rate_step: int, off_step: int) -> None:
        if self.rate != self.rate_t:
            self.rate = _ramp(self.rate, self.rate_t, rate_step)
        if self.rate != 0:
            self.f += self.rate
            self.i += self.f >> Q_BITS   # floor, as the C's arithmetic shift
            self.f &= _Q - 1
        if self.off != self.off_t:
            self.off = _ramp(self.off, self.off_t, off_step)

    def error_q(self, counts: float) -> float:
        """``counts - set-point`` in q, with ``counts - i`` clamped to +-(2^22 - 1) counts
        first (the C's int32 range): monotonic in ``counts`` and within +-2^31 q."""
        d = min(max(counts - self.i, -_D_LIMIT), _D_LIMIT)
        return float(d * _Q - self.f - self.off)


@dataclass(frozen=True)
class FirmwareConfig:
    """Arming, safety, set-point ramps and bus-voltage handling (SI units).

    The defaults (:data:`LEGACY_FIRMWARE`) switch everything off; the export uses
    :meth:`for_robot`.  See the module docstring for what each limit does.
    """

    fall_limit: float = _INF          # [rad]
    arm_samples: int = 0              # consecutive settled samples before the motors run
    arm_tilt: float = _INF            # [rad]
    arm_rate: float = _INF            # [rad/s]
    capture_reference: bool = False   # set-points start at the position/heading at arming
    sensor_checks: bool = False
    acc_max: float = _INF             # per axis [m/s^2] (full scale)
    gyro_max: float = _INF            # per axis [rad/s] (full scale)
    acc_min: float = 0.0              # every |f_i| below: implausible (all-zero) [m/s^2]
    cmd_max: float = 1e6              # |command| above: clamped (a NaN/inf rate: 0,
    x_cmd_max: float = 1e6            # per command: |x_cmd| [m], |v_cmd| [m/s],
    v_cmd_max: float = 1e6            #   |psi_cmd| [rad], |yaw_rate_cmd| [rad/s] above:
    psi_cmd_max: float = 1e6          #   a NaN/inf position: ignored; and cmd_max, int32)
    w_cmd_max: float = 1e6
    arm_fz_min: float = -_INF         # arming needs body f_z >= this on every settle sample
    fall_fz_min: float = -_INF        # armed: f_z below it for fall_fz_samples: FAULT_FALL
    fall_fz_samples: int = 0          #   (lying on a side); 0 off
    enc_step_max: int = 2 ** 30       # counts per sample per wheel
    stuck_samples: int = 0            # identical IMU samples in a row that count as bad; 0 off
    hold_samples: int = 0             # bad samples tolerated (estimate held) before disarming
    ramp_speed: float = _INF          # position set-point rate limit [m/s]
    ramp_accel: float = _INF          # velocity command rate limit [m/s^2]
    yaw_ramp_rate: float = _INF       # yaw set-point rate limit [rad/s]
    yaw_ramp_accel: float = _INF      # yaw rate command rate limit [rad/s^2]
    v_bus_min: float = 0.0            # accepted measured bus voltage [V]
    v_bus_max: float = _INF
    fast_tilt: bool = False           # the division-free tilt (fast_tilt) instead of atan2
    gravity: float = 9.81             # g of the fast tilt's constants [m/s^2]

    @classmethod
    def for_robot(cls, v_max: float, gravity: float = 9.81, Ts: float = 0.01, *,
                  gyro_full_scale: float | None = None, top_speed: float | None = None,
                  wheel_distance: float | None = None, setpoints=None,
                  theta_trim: float = 0.0) -> FirmwareConfig:
        """The firmware defaults for a robot with nominal battery voltage ``v_max``.

        ``gyro_full_scale`` [rad/s] (the IMU's configured range): the gyro plausibility
        limit is 1.2 times it (no real reading goes beyond the full scale but for the
        sensitivity tolerance and the LSB rounding: an LSM6DS33 at +-1000 dps reads up to
        1147 dps; a saturated reading passes, a larger one is garbage); ``None``: 34 rad/s.
        ``top_speed`` [m/s] (the export: the steady speed at half the voltage limit, back
        EMF and friction included, :func:`balbot_cli.firmware.config.speed_limit`) caps
        ``|v_cmd|``, and ``2 top_speed / wheel_distance`` caps ``|yaw_rate_cmd|`` (the
        wheels at that speed in opposite directions: the same voltage per wheel);
        ``None``: 5 m/s and 20 rad/s.  A finite rate command beyond its cap is clamped to
        it, a non-finite one means 0 (stop); a position or heading command beyond its cap
        is clamped, a non-finite one ignored.  Position and heading
        commands are moves relative to the origin: ``|x_cmd| <= 20 m``,
        ``|psi_cmd| <= 4 pi`` (two turns); farther goes through ``v_cmd``/``yaw_rate_cmd``.
        Arming needs ``f_z >= 0.9 g cos(arm_tilt)`` on every settle sample (not on a side,
        not upside down); armed, ``f_z < 0.3 g`` (tilted past 72 deg any way, or weightless)
        for 10 samples (0.1 s at 100 Hz) cuts the motors off like a fall.
        ``setpoints`` (the parameter file's ``[setpoints]``: ``speed``, ``acceleration``,
        ``yaw_rate``, ``yaw_acceleration``) are the set-point ramps; ``None``: 0.3 m/s,
        0.5 m/s², 2 rad/s, 4 rad/s² (the table's defaults).  ``theta_trim`` [rad]: the
        trim tilt the robot balances at; the arming tilt and the fall limit count from it,
        and the arming ``f_z`` bound is ``0.9 g cos(arm_tilt + |theta_trim|)``.
        """
        g = float(gravity)
        v_top = 5.0 if top_speed is None else float(top_speed)
        w_top = 20.0 if top_speed is None or not wheel_distance else \
            2.0 * float(top_speed) / float(wheel_distance)
        arm_tilt = 0.1
        ramps = (0.3, 0.5, 2.0, 4.0) if setpoints is None else (
            float(setpoints.speed), float(setpoints.acceleration), float(setpoints.yaw_rate),
            float(setpoints.yaw_acceleration))
        return cls(fall_limit=0.6, arm_samples=max(1, round(0.5 / Ts)), arm_tilt=arm_tilt,
                   arm_rate=0.5, capture_reference=True, sensor_checks=True,
                   acc_max=4.0 * g * 0.999,
                   gyro_max=34.0 if gyro_full_scale is None else 1.2 * float(gyro_full_scale),
                   acc_min=0.25 * g, enc_step_max=2000, stuck_samples=10,
                   hold_samples=5, ramp_speed=ramps[0], ramp_accel=ramps[1],
                   yaw_ramp_rate=ramps[2], yaw_ramp_accel=ramps[3], v_bus_min=0.6 * v_max,
                   v_bus_max=1.4 * v_max,
                   x_cmd_max=20.0, v_cmd_max=v_top, psi_cmd_max=4.0 * math.pi,
                   w_cmd_max=w_top,
                   arm_fz_min=0.9 * g * math.cos(arm_tilt + abs(float(theta_trim))),
                   fall_fz_min=0.3 * g, fall_fz_samples=max(1, round(0.1 / Ts)),
                   fast_tilt=True, gravity=g)

    @property
    def fixed_point(self) -> bool:
        """True when every ramp is finite: the set-points run in the C's integer arithmetic."""
        return all(math.isfinite(v) for v in (self.ramp_speed, self.ramp_accel,
                                              self.yaw_ramp_rate, self.yaw_ramp_accel))

    def tilt_error_bound(self, theta: float | None = None) -> float:
        """Static bound on ``|theta_acc - theta|`` up to ``|theta|`` (default: the fall
        limit, or 90 deg), ``theta^5 / 30``; 0 without the fast tilt (exact atan2)."""
        if not self.fast_tilt:
            return 0.0
        t = min(self.fall_limit, math.pi / 2) if theta is None else float(theta)
        return tilt_error_bound(t)


LEGACY_FIRMWARE = FirmwareConfig()


@dataclass(frozen=True, eq=False)
class ControllerConfig:
    """Gains and limits of the discrete controller (SI units).

    Attributes
    ----------
    Ts : float
        Sample period [s].
    K : ndarray, shape (4,)
        State feedback [V/rad, V/rad, V/(rad/s), V/(rad/s)].
    Ki : float or None
        Integrator gain [V/(rad*sample)]; ``None`` for the nominal design.
    Nx : ndarray, shape (4,)
        State feedforward per rad of set-point.
    Nu : float
        Input feedforward [V/rad].
    v_max : float
        Nominal bus (battery) voltage, the voltage limit without a measurement [V].
    pwm_bits : int
        PWM resolution; duty codes run from ``-(2^bits - 1)`` to ``2^bits - 1``.
    wheel_radius : float
        ``r_w`` [m], converts the position set-point to a wheel-angle set-point.
    estimator : EstimatorConfig
    yaw : YawPI
    anti_windup : bool
        Conditional integration at the voltage limit (default on).
    pwm_max : int or None
        Largest duty code (full bus voltage), e.g. 400 on a Balboa; ``None``: ``2^bits - 1``.
    v_bus : float or None
        Bus (battery) voltage that a full duty applies [V]; ``None``: ``v_max``.  ``v_max``
        is then the command limit (``[battery] voltage_limit``), at most ``v_bus``.
    firmware : FirmwareConfig
        Arming, checks, ramps (default :data:`LEGACY_FIRMWARE`: all off).
    theta_trim : float
        The tilt set-point [rad]: the trim tilt of a robot whose centre of mass is off the
        body z axis (:mod:`balbot_cli.robot.plant`).  The estimator estimates the body's
        true tilt; the law, the arming tilt and the fall limit use the tilt from the trim,
        ``theta_hat - theta_trim``; ``gamma_hat`` (counts plus the true tilt) is unchanged.
    kalman : KalmanGain or None
        The steady-state Kalman filter (``[estimator] kind = "kalman"``,
        :func:`balbot_cli.design.kalman_loop.build_kalman`) that estimates the state in place
        of the complementary filter of ``estimator`` (whose mounting, counts, gear and wheel
        geometry it reads): :class:`balbot_cli.estimate.kalman.KalmanEstimator`.  ``None``:
        the complementary filter.  The C runs the same filter in float32
        (``BALBOT_KALMAN``, :mod:`balbot_cli.firmware.c_source`).
    """

    Ts: float
    K: np.ndarray
    Ki: float | None
    Nx: np.ndarray
    Nu: float
    v_max: float
    pwm_bits: int
    wheel_radius: float
    estimator: EstimatorConfig
    yaw: YawPI
    anti_windup: bool = True
    pwm_max: int | None = None
    v_bus: float | None = None
    firmware: FirmwareConfig = field(default=LEGACY_FIRMWARE)
    theta_trim: float = 0.0
    kalman: KalmanGain | None = None

    @property
    def max_code(self) -> int:
        """Largest duty code: ``pwm_max`` or ``2^bits - 1``."""
        return int(self.pwm_max) if self.pwm_max is not None else 2 ** self.pwm_bits - 1

    @property
    def nominal_v_bus(self) -> float:
        """Bus voltage that a full duty applies when none is measured [V]."""
        return float(self.v_max if self.v_bus is None else self.v_bus)

    @property
    def duty_per_volt(self) -> float:
        """PWM duty codes per volt at the nominal bus voltage: ``max_code / V_bus``."""
        return self.max_code / self.nominal_v_bus

    @property
    def counts_per_rad(self) -> float:
        """Encoder counts per rad of wheel angle relative to the body: ``cpr N / (2 pi)``."""
        e = self.estimator
        return float(e.counts_per_rev) * float(e.gear_ratio) / (2.0 * math.pi)


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """One sample of controller output.

    ``u_l``, ``u_r``: commanded motor voltages [V]; ``duty_l``, ``duty_r``: signed PWM
    codes; ``u_sum`` (saturated common mode), ``u_unsat`` (before saturation),
    ``u_delta`` (yaw, after the headroom clip) [V]; ``x_I`` the integrator state *used*
    in this sample [rad*sample]; ``saturated``: the common mode hit the limit;
    ``mode`` (``MODE_*``), ``fault`` (``FAULT_*`` bits), ``e_gamma`` = ``gamma - r``
    [rad], ``v_lim`` the voltage limit used [V], ``x_yaw`` the yaw integrator used [rad s];
    ``e_psi`` = ``(enc_r - enc_l) - psi_ref`` in counts (``-e / psi_per_count``) and
    ``x_yaw_counts`` = ``-x_yaw / (Ts psi_per_count)``, the C's units.
    """

    u_l: float
    u_r: float
    duty_l: int
    duty_r: int
    u_sum: float
    u_unsat: float
    u_delta: float
    x_I: float
    saturated: bool
    estimate: StateEstimate
    mode: int = MODE_ARMED
    fault: int = 0
    e_gamma: float = 0.0
    v_lim: float = 0.0
    x_yaw: float = 0.0
    e_psi: float = 0.0
    x_yaw_counts: float = 0.0


def duty_code(u: float, duty_per_volt: float, max_code: int) -> int:
    """Signed PWM code for voltage ``u``: round half away from zero, clipped; NaN gives 0.

    ``floor(x + 0.5) = (floor(2 x) + 1) >> 1`` for ``x = |u| s >= 0``: what the C does (the
    doubling is exact, no addition rounds)."""
    if u != u:  # NaN: the motor gets nothing (the C controller does the same)
        return 0
    a2 = abs(u) * (2.0 * duty_per_volt)
    if not a2 >= 0.0:  # a NaN or negative scale: nothing (the controller never has one)
        return 0
    # clipped after rounding, symmetric: |code| <= max_code, the sign of u
    code = max_code if a2 >= 2.0 * max_code else min((math.floor(a2) + 1) >> 1, max_code)
    return int(code) if u >= 0 else -int(code)


def _clamp(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


def _clip(x: float, lim: float) -> float:
    return min(max(x, -lim), lim)


def _same_sign(a: float, b: float) -> bool:
    """``a b > 0`` without forming the product (no underflow; what the C does)."""
    return (a > 0.0 and b > 0.0) or (a < 0.0 and b < 0.0)


def _ramp(y, target, step):
    """``y`` moved toward ``target`` by at most ``step``, landing on it exactly (ints stay
    ints: the firmware's fixed-point set-points, or floats)."""
    d = target - y
    if d > step:
        return y + step
    if d < -step:
        return y - step
    return target


class _FixedPoint:
    """A set-point in count units as an integer plus a float fraction, ``|frac| < 1``."""

    __slots__ = ("i", "f")

    def __init__(self) -> None:
        self.i = 0
        self.f = 0.0

    def add(self, d: float) -> None:
        self.f += d
        if self.f >= 1.0 or self.f <= -1.0:
            n = int(self.f)  # truncation toward zero, as the C (int32_t) cast
            self.i += n
            self.f -= n


class _TiltEstimator(Estimator):
    """The estimator with the firmware's accelerometer tilt (``fast_tilt``)."""

    def __init__(self, config: EstimatorConfig, gravity: float):
        super().__init__(config)
        self._g = float(gravity)

    def accel_tilt(self, meas: Measurements) -> float:
        if not self._accel:
            return self._rest  # no accelerometer: its readings are not read
        fx = self._sx * float(meas.acc[self._ix])
        fz = self._sz * float(meas.acc[self._iz])
        return fast_tilt(fx, fz, self._g)


class Controller:
    """The runtime controller (one instance per robot; not thread-safe)."""

    def __init__(self, config: ControllerConfig):
        self.config = config
        self._K = [float(k) for k in np.asarray(config.K, dtype=float).ravel()]
        self._Nx = [float(n) for n in np.asarray(config.Nx, dtype=float).ravel()]
        if len(self._K) != 4 or len(self._Nx) != 4:
            raise ValueError("K and Nx must have 4 entries (gamma, theta, gamma_dot, theta_dot)")
        self._Ki = None if config.Ki is None else float(config.Ki)
        self._Nu = float(config.Nu)
        self._vmax = float(config.v_max)
        self._duty_per_volt = config.duty_per_volt
        self._max_code = config.max_code
        fw = config.firmware
        self.fw = fw
        est = config.estimator
        cpr = config.counts_per_rad
        self._half_rpc = 0.5 / cpr                # rad of gamma per count of (enc_l + enc_r)
        self._ksum = 2.0 * cpr / float(config.wheel_radius)  # (enc_l + enc_r) counts per m
        self._inv_rw = 1.0 / float(config.wheel_radius)
        self._psi_pc = float(est.wheel_radius) / float(est.wheel_distance) / cpr
        self._kdiff = 1.0 / self._psi_pc          # (enc_r - enc_l) counts per rad of yaw
        self._ts = float(config.Ts)
        self._trim = float(config.theta_trim)
        self._kp = float(config.yaw.kp)
        self._kiy = float(config.yaw.ki)
        self._xyaw_max = self._vmax / self._kiy if self._kiy > 0.0 else 1e30
        self._kalman = config.kalman is not None
        self.estimator: Estimator | KalmanEstimator
        if config.kalman is not None:
            g = float(fw.gravity)
            self.estimator = KalmanEstimator(
                config.kalman, est, theta_trim=float(config.theta_trim),
                tilt=(lambda fx, fz: fast_tilt(fx, fz, g)) if fw.fast_tilt else None)
        else:
            self.estimator = (_TiltEstimator(est, fw.gravity) if fw.fast_tilt
                              else Estimator(est))
        self._fixed = fw.fixed_point
        # the Newton estimate stays within max_code / v for every accepted v (float32, as
        # the C's constants: 2 s there, so the same bits halved)
        self._scale_lo = (_f32(2.0 * self._max_code / fw.v_bus_max) / 2.0
                          if fw.v_bus_max < _INF else 0.0)
        self._scale_hi = (_f32(2.0 * self._max_code / fw.v_bus_min) / 2.0
                          if fw.v_bus_min > 0.0 else _INF)
        # the bus-voltage window in float32 (the C compares float32 bit patterns)
        self._vbus_lo = _f32(fw.v_bus_min)
        self._vbus_hi = _f32(fw.v_bus_max) if fw.v_bus_max < 3.4e38 else _INF
        (_, _), (_, _), (self._iz, self._sz) = est.body_axes()
        self._has_acc, self._has_gyro = est.has_accel, est.has_gyro
        self.scales = (SetpointScales.for_robot(cpr, est.wheel_radius, est.wheel_distance,
                                                config.Ts, fw) if self._fixed else None)
        self.reset()

    def reset(self, theta0: float = 0.0) -> None:
        """Restart: estimator at tilt ``theta0`` [rad], integrators and set-points at 0,
        DISARMED (the next sample with ``arm`` on starts the arming sequence)."""
        self.estimator.reset(theta0)
        self.x_I = 0.0
        self.x_yaw = 0.0
        self.mode = MODE_DISARMED
        self.latched = 0
        self.settle = 0
        self.bad = 0
        self.stuck = 0
        self.prev_imu: tuple | None = None
        self.prev_enc: tuple[int, int] | None = None
        self.last: StateEstimate | None = None
        self.last_cnt: tuple = (0, 0)
        self.scale = self._duty_per_volt  # Newton estimate of (2^bits - 1) / v_bus
        self.fwd = _FixedPoint()    # (enc_l + enc_r) units
        self.yawp = _FixedPoint()   # (enc_r - enc_l) units
        self.off_c = 0.0
        self.yoff_c = 0.0
        self.x_done = self.psi_done = 0.0
        self.v_sp = 0.0
        self.w_sp = 0.0
        self.fwd_q = _IntSetpoint()
        self.yaw_q = _IntSetpoint()
        self.slot = 0
        self.newton_stage = 0
        self.newton_wait = False  # the quarter due was postponed by a command conversion
        self.newton_e = 0.0
        self.f_z = 0.0       # body f_z of the last good sample [m/s^2]
        self.low_fz = 0      # good samples in a row with f_z < fall_fz_min

    # ------------------------------------------------------------------ checks
    def _sample_ok(self, meas: Measurements) -> bool:
        fw = self.fw
        enc = (int(meas.enc_left), int(meas.enc_right))
        # the readings of the sensors the robot has (a missing one's are never read)
        acc = tuple(float(v) for v in meas.acc) if self._has_acc else ()
        gyr = tuple(float(v) for v in meas.gyro) if self._has_gyro else ()
        imu = (*acc, *gyr)
        if not fw.sensor_checks:
            return True
        ok = all(abs(a) <= fw.acc_max for a in acc) \
            and all(abs(g) <= fw.gyro_max for g in gyr)  # NaN compares false
        if acc:
            ok = ok and max(abs(acc[0]), abs(acc[1]), abs(acc[2])) >= fw.acc_min
        if self.prev_enc is not None and (abs(enc[0] - self.prev_enc[0]) > fw.enc_step_max
                                          or abs(enc[1] - self.prev_enc[1]) > fw.enc_step_max):
            ok = False
            self.latched |= FAULT_ENCODER  # the jump would land in the position error
        self.prev_enc = enc
        if fw.stuck_samples > 0:
            bits = struct.pack(f"<{len(imu)}f", *imu) if all(
                abs(v) <= 3e38 for v in imu) else None  # bit patterns, as the C
            same = bits is not None and bits == self.prev_imu
            imu = bits  # type: ignore[assignment]
            self.stuck = min(self.stuck + 1, 255) if same else 0
            self.prev_imu = imu
            ok = ok and self.stuck < fw.stuck_samples
        return ok

    def _restart_tilt(self, est: StateEstimate, meas: Measurements) -> StateEstimate:
        """Restart the tilt filter at this sample's accelerometer tilt (its states at 0:
        ``theta_hat = theta_acc``), as at the first sample of every settle run while arming:
        a filter still converging (order 1 at 0.2 Hz: time constant 0.8 s) must not arm a
        robot held at 12 deg that it reads as 5.6 deg."""
        e = self.estimator
        th = est.theta_acc
        if isinstance(e, KalmanEstimator):
            self.last = est = e.restart(meas, th)
            return est
        for i in range(len(e.s_tilt)):
            e.s_tilt[i] = 0.0
        e.started = False  # and the velocity window (the jump is no motion)
        d = th - est.theta
        est = dataclasses.replace(est, theta=th, gamma=est.gamma + d,
                                  theta_l=est.theta_l + d, theta_r=est.theta_r + d)
        self.last = est
        return est

    def _arm(self, meas: Measurements) -> None:
        """Start of an armed run: integrators at 0, set-points at the current pose."""
        self.x_I = 0.0
        self.x_yaw = 0.0
        self.fwd = _FixedPoint()
        self.yawp = _FixedPoint()
        self.v_sp = 0.0
        self.w_sp = 0.0
        self.off_c = self.yoff_c = 0.0
        self.x_done = self.psi_done = 0.0
        if self.fw.capture_reference:
            self.fwd.i = int(meas.enc_left + meas.enc_right)
            self.yawp.i = int(meas.enc_right - meas.enc_left)
        self.fwd_q = _IntSetpoint(self.fwd.i)
        self.yaw_q = _IntSetpoint(self.yawp.i)
        self.slot = 0

    def arm_now(self, meas: Measurements) -> None:
        """ARMED at once, as the arming sequence ends: integrators at 0 and (with the
        firmware's ``capture_reference``) the set-point origins at this sample's counts."""
        self.mode = MODE_ARMED
        self._arm(meas)

    # ------------------------------------------------------------------ step
    def step(self, meas: Measurements, x_ref: float = 0.0, *, v_cmd: float = 0.0,
             psi_cmd: float = 0.0, yaw_rate_cmd: float = 0.0, v_bus: float | None = None,
             arm: bool = True) -> ControlOutput:
        """Process one sample of raw measurements.

        ``x_ref`` [m] and ``psi_cmd`` [rad]: position and heading commands relative to the
        reference origin; ``v_cmd`` [m/s], ``yaw_rate_cmd`` [rad/s]: velocity commands that
        move the origin; ``v_bus`` [V] the measured bus voltage (``None``: nominal);
        ``arm``: request the motors (off clears latched faults).
        """
        out = self._step(meas, x_ref, v_cmd=v_cmd, psi_cmd=psi_cmd,
                         yaw_rate_cmd=yaw_rate_cmd, v_bus=v_bus, arm=arm)
        if self._kalman:  # the filter predicts with the command sent (0 V: motors off)
            self.estimator.command(out.u_sum)  # type: ignore[union-attr]
        return out

    def _step(self, meas: Measurements, x_ref: float, *, v_cmd: float, psi_cmd: float,
              yaw_rate_cmd: float, v_bus: float | None, arm: bool) -> ControlOutput:
        fw = self.fw
        fault = 0
        ok = self._sample_ok(meas)
        if ok:
            est = self.estimator.step(meas)
            self.last = est
            if self._has_acc:
                self.f_z = f_z = self._sz * float(meas.acc[self._iz])
                self.low_fz = 0 if f_z >= fw.fall_fz_min else min(self.low_fz + 1, 255)
            else:  # no accelerometer: no attitude check (arming, lying on a side)
                self.f_z = _INF
                self.low_fz = 0
            self.last_cnt = (meas.enc_left + meas.enc_right, meas.enc_right - meas.enc_left)
            self.bad = 0
        else:
            fault |= FAULT_SENSOR
            self.bad = min(self.bad + 1, 255)
            # the velocity window restarts from the next good sample (refilled from its
            # counts and tilt): the held samples would otherwise stretch the difference;
            # the Kalman filter predicts across the sample instead
            if isinstance(self.estimator, KalmanEstimator):
                self.estimator.skip()
            else:
                self.estimator.started = False
            est = self.last
            if self.bad > fw.hold_samples:
                self.latched |= FAULT_SENSOR_TIMEOUT
        if est is None:  # no good sample yet: nothing to hold
            est = StateEstimate(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

        # arming and the fall cut-off
        if not arm:
            self.latched = 0
            self.mode = MODE_DISARMED
        elif self.latched:
            self.mode = MODE_DISARMED
        else:
            if self.mode == MODE_DISARMED:
                self.mode = MODE_ARMING
                self.settle = 0
            if self.mode == MODE_ARMING:
                if ok and self.settle == 0 and fw.arm_samples > 0:
                    est = self._restart_tilt(est, meas)
                if ok and abs(est.theta - self._trim) < fw.arm_tilt \
                        and abs(est.theta_dot) < fw.arm_rate \
                        and self.f_z >= fw.arm_fz_min:
                    self.settle = min(self.settle + 1, 65535)
                else:
                    self.settle = 0
                if self.settle >= fw.arm_samples:
                    self.mode = MODE_ARMED
                    self._arm(meas)
            # lying on a side reads theta ~ 0: low_fz (good samples in a row with f_z below
            # fall_fz_min) tells
            if self.mode == MODE_ARMED and (not abs(est.theta - self._trim)  # NaN too
                                            <= fw.fall_limit
                                            or (fw.fall_fz_samples > 0
                                                and self.low_fz >= fw.fall_fz_samples)):
                self.latched |= FAULT_FALL
                self.mode = MODE_DISARMED
        fault |= self.latched

        # bus voltage: a finite positive measurement clamped into the window (compared in
        # float32, as the C), else (None, 0, negative, NaN, inf) the nominal
        vb = _f32(v_bus) if v_bus is not None and 0.0 < v_bus < _INF else None
        if vb is not None:
            if vb < self._vbus_lo:
                vb = self._vbus_lo
                fault |= FAULT_VBUS
            elif vb > self._vbus_hi:
                vb = self._vbus_hi
                fault |= FAULT_VBUS
            v_bus = vb
            v_lim = min(float(v_bus), self._vmax)  # the command limit still holds
        else:
            if v_bus is not None and v_bus != 0.0:  # 0: not measured (NaN != 0: a fault)
                fault |= FAULT_VBUS
            v_lim = self._vmax

        # the set-point command looked at this sample (armed, fixed point: one per sample, in
        # turn v, x, yaw rate, heading), converted when it changed; never a conversion and a
        # Newton quarter in one sample: a conversion postpones the quarter to the next
        # sample, where the quarter has priority and a changed command waits (its slot is not
        # advanced; an unchanged one is passed as usual)
        look = _LOOK_SAME
        if self._fixed and self.mode == MODE_ARMED:
            sc = self.scales
            sp, which, cmd, k, mx = ((self.fwd_q, "rate", v_cmd, sc.v_q, sc.v_max),
                                     (self.fwd_q, "off", x_ref, sc.x_q, sc.x_max),
                                     (self.yaw_q, "rate", yaw_rate_cmd, sc.w_q, sc.w_max),
                                     (self.yaw_q, "off", psi_cmd, sc.psi_q, sc.psi_max)
                                     )[self.slot]
            look = sp.take(which, float(cmd), k, mx, hold=self.newton_wait and vb is not None)
            if look != _LOOK_WAIT:
                self.slot = (self.slot + 1) & 3

        # the duty scale: max_code / v_bus by Newton steps with a measurement, else nominal
        if vb is not None:
            # e = v_bus s / max_code, 1 at the fixed point, clamped to [0.5, 1.5] so that the
            # step converges from any s (e (2 - e) alone diverges for e >= 2: a bus step of
            # ratio >= 2, inside the accepted window); s kept within max_code / v_bus_{max,min}
            if not self._fixed:  # the simulator: one Newton step per sample
                e = _clamp((float(vb) / self._max_code) * self.scale, 0.5, 1.5)
                self.scale = _clamp(self.scale * (2.0 - e), self._scale_lo, self._scale_hi)
            elif look == _LOOK_TAKE:  # the firmware: a converted command postpones the
                self.newton_wait = True  # quarter due (its stage does not advance)
            else:  # one quarter of a step, one float operation each
                if self.newton_stage == 0:
                    self.newton_e = float(vb) / self._max_code
                elif self.newton_stage == 1:
                    self.newton_e = _clamp(self.newton_e * self.scale, 0.5, 1.5)
                elif self.newton_stage == 2:
                    self.newton_e = 2.0 - self.newton_e
                else:
                    self.scale = _clamp(self.scale * self.newton_e, self._scale_lo,
                                        self._scale_hi)
                self.newton_stage = (self.newton_stage + 1) & 3
                self.newton_wait = False
            scale = self.scale
        else:
            self.scale = scale = self._duty_per_volt
            self.newton_stage = 0
            self.newton_wait = False

        # counts of the estimate (held with it); integers on a robot, the simulator's
        # test inputs may be fractional
        cdiff = self.last_cnt[1]

        if self.mode != MODE_ARMED:
            self.x_I = 0.0
            self.x_yaw = 0.0
            return ControlOutput(
                u_l=0.0, u_r=0.0, duty_l=0, duty_r=0, u_sum=0.0, u_unsat=0.0, u_delta=0.0,
                x_I=0.0, saturated=False, estimate=est, mode=self.mode, fault=fault,
                e_gamma=0.0, v_lim=v_lim, x_yaw=0.0)

        ts = self._ts
        theta = est.theta - self._trim  # the tilt from the set-point (the trim)
        if self._fixed:
            # the firmware's integer set-points (q = 1/256 count), exactly as the C
            sc = self.scales
            self.fwd_q.step(sc.v_step, sc.x_step)
            self.yaw_q.step(sc.w_step, sc.psi_step)
            # gamma from the counts: the wheel relative to the body plus the TRUE tilt
            e_gamma = (self.fwd_q.error_q(self.last_cnt[0]) * (self._half_rpc / _Q)
                       + est.theta)
            r = est.gamma - e_gamma
            e_psi = self.yaw_q.error_q(cdiff) / _Q
        else:
            r, e_psi = self._float_setpoints(x_ref, v_cmd, psi_cmd, yaw_rate_cmd, cdiff)
            e_gamma = est.gamma - r
        x = (est.gamma - self._Nx[0] * r, theta - self._Nx[1] * r,
             est.gamma_dot - self._Nx[2] * r, est.theta_dot - self._Nx[3] * r)
        if self._Nx[0] == 1.0:
            x = (e_gamma, *x[1:])  # the C's form (no cancellation far from the origin)
        u = self._Nu * r
        for i in range(4):
            u -= self._K[i] * x[i]
        x_i = self.x_I
        if self._Ki is not None:
            u -= self._Ki * x_i
        saturated = u > v_lim or u < -v_lim
        u_sum = min(max(u, -v_lim), v_lim)
        if self._Ki is not None:
            pushes_further = _same_sign(-self._Ki * e_gamma, u)
            if not (self.config.anti_windup and saturated and pushes_further):
                self.x_I = x_i + e_gamma

        # yaw PI with common-mode priority and anti-windup
        e_y = -e_psi * self._psi_pc
        x_y = self.x_yaw
        u_d_raw = self._kp * e_y + self._kiy * x_y
        head = v_lim - abs(u_sum)
        clipped = abs(u_d_raw) > head
        u_delta = min(max(u_d_raw, -head), head)
        if not (clipped and _same_sign(e_y, u_d_raw)):
            self.x_yaw = min(max(x_y + ts * e_y, -self._xyaw_max), self._xyaw_max)
        u_l = u_sum - u_delta
        u_r = u_sum + u_delta
        return ControlOutput(
            u_l=u_l, u_r=u_r,
            duty_l=duty_code(u_l, scale, self._max_code),
            duty_r=duty_code(u_r, scale, self._max_code),
            u_sum=u_sum, u_unsat=u, u_delta=u_delta, x_I=x_i, saturated=saturated,
            estimate=est, mode=self.mode, fault=fault, e_gamma=e_gamma, v_lim=v_lim,
            x_yaw=x_y, e_psi=e_psi, x_yaw_counts=-x_y / (ts * self._psi_pc))

    def _float_setpoints(self, x_ref: float, v_cmd: float, psi_cmd: float,
                         yaw_rate_cmd: float, cdiff: float) -> tuple[float, float]:
        """Set-points as floats (no finite ramp: the simulator): ``(r [rad], e_psi [counts])``.
        A command is followed at the ramp rate (at once when infinite)."""
        fw = self.fw
        ts = self._ts
        cmax = fw.cmd_max
        v_cmd = _clip(v_cmd, min(cmax, fw.v_cmd_max)) if math.isfinite(v_cmd) else 0.0
        yaw_rate_cmd = (_clip(yaw_rate_cmd, min(cmax, fw.w_cmd_max))
                        if math.isfinite(yaw_rate_cmd) else 0.0)
        x_ref = _clip(x_ref, min(cmax, fw.x_cmd_max)) if math.isfinite(x_ref) else self.x_done
        psi_cmd = (_clip(psi_cmd, min(cmax, fw.psi_cmd_max)) if math.isfinite(psi_cmd)
                   else self.psi_done)
        if v_cmd != self.v_sp:
            self.v_sp = _ramp(self.v_sp, float(v_cmd), fw.ramp_accel * ts)
        if self.v_sp != 0.0:
            self.fwd.add(self.v_sp * (ts * self._ksum))
        if x_ref != self.x_done:
            target = float(x_ref)  # metres here; the C ramps the same in count units
            self.off_c = _ramp(self.off_c, target, fw.ramp_speed * ts)
            if self.off_c == target:
                self.x_done = float(x_ref)
        if yaw_rate_cmd != self.w_sp:
            self.w_sp = _ramp(self.w_sp, float(yaw_rate_cmd), fw.yaw_ramp_accel * ts)
        if self.w_sp != 0.0:
            self.yawp.add(self.w_sp * (ts * self._kdiff))
        if psi_cmd != self.psi_done:
            target = float(psi_cmd) * self._kdiff
            self.yoff_c = _ramp(self.yoff_c, target, fw.yaw_ramp_rate * ts * self._kdiff)
            if self.yoff_c == target:
                self.psi_done = float(psi_cmd)

        # r [rad]: the origin (whole counts + fraction) and the ramped offset
        r = (self.fwd.i + self.fwd.f) * self._half_rpc + self.off_c * self._inv_rw
        e_psi = float(cdiff - self.yawp.i) - (self.yawp.f + self.yoff_c)
        return r, e_psi
