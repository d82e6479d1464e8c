"""One vectorized closed-loop engine: ``m`` runs advance together as numpy arrays.

The same model as :func:`balbot_cli.sim.simulate.simulate` (read its module docstring: sensors,
controller, actuator, RK4 plant), with every per-run quantity an array over the runs:

* **plant**: per-run constants (each run may be a different robot, :class:`BatchPlant`),
  classical RK4 with ``substeps`` steps per ``Ts``, the operations of
  :meth:`balbot_cli.sim.simulate.PlantDynamics.rk4` in the same order;
* **sensors**: at each run's true tilt ``theta + theta_trim`` (:class:`BatchPlant`; the
  controller subtracts its set-point ``cfg.theta_trim``, as
  :func:`~balbot_cli.sim.simulate.simulate` does); the physical specific-force
  accelerometer of :mod:`balbot_cli.robot.sensors`, in
  the sensor axes given by each run's TRUE mounting ``R_sb`` (:class:`BatchSensors`: the
  nominal axes map times a pitch offset ``R_y(delta)``, a board glued ``delta`` off), the
  gyro with a per-run bias, white noise from a pre-drawn array, quantization, encoders;
* **controller**: the nominal controller as flashed (one :class:`ControllerConfig` for all
  runs): estimator (complementary filter in increment form, real derivative; with one
  sensor missing, ``cfg.estimator.sensors``, that input at zero: without an accelerometer
  the tilt input is the constant ``tilt_rest``, without a gyroscope the rate input is 0,
  and the missing sensor's readings are 0 and never read), LQR law,
  saturation at the nominal ``V_max``, conditional-integration anti-windup, PWM duty codes.
  The plain law only (``cfg.firmware`` :data:`~balbot_cli.firmware.controller.LEGACY_FIRMWARE`: no
  arming, sensor checks, fast tilt or set-point ramps); a controller with the exported
  firmware's configuration is refused (:func:`~balbot_cli.sim.simulate.simulate` runs it);
* **latency** as in :func:`~balbot_cli.sim.simulate.simulate` (its module docstring, step 3):
  the duty computed at ``t_k`` takes effect at ``t_k + d Ts + delta``; whole samples go
  through a queue of pending commands, and each period's RK4 is split at ``t_k + delta``
  (:func:`~balbot_cli.sim.simulate.substep_split`); the accelerometer at ``t_k`` sees the
  voltage applied just before it.  ``opts.latency`` or, when it is ``None``, the
  ``latency`` argument of :func:`run_batch` (the robot's, which the engine does not see);
  ``opts.delay`` is one sample period.
  The firmware converts volts to duty codes for the nominal bus voltage
  (``cfg.v_bus``, or ``cfg.v_max``); the H-bridge gives ``duty * V_bus / max_code`` with
  each run's TRUE ``V_bus``.  The yaw PI sees
  ``psi = 0`` exactly in the planar model (both encoders read the same), so its output is
  0 and is not computed: runs that turn (a yaw set-point, yaw disturbance or initial
  heading) are refused, :func:`~balbot_cli.sim.simulate.simulate` integrates the heading.

No Python runs per run and per sample.  A run that falls (``|theta| > 45 deg`` or a
non-finite state) is recorded up to that sample, as :func:`simulate` does, and is then
left to coast with 0 V (its later samples are ignored).  With the same inputs each run's
series equals :func:`simulate`'s (tests: to 1e-12, and run by run with noise).

Chunking: :func:`run_batch` takes any set of runs; the caller (``robust``,
``simulate --runs``) cuts large batches into chunks and draws each run's noise from
its own stream, so a run's result does not depend on the chunk it falls in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..design.scenarios import ramp_at
from ..firmware.controller import LEGACY_FIRMWARE, ControllerConfig
from ..robot.plant import PlantParams
from .simulate import (
    FALL_ANGLE,
    PlantDynamics,
    SensorModel,
    SimOptions,
    SimSummary,
    resolve_latency,
    substep_split,
    summarize,
)

__all__ = ["BatchPlant", "BatchSensors", "BatchResult", "run_batch", "pitch_mounting",
           "noise_array", "chunk_runs", "MEMORY_BUDGET", "MAX_CHUNK"]

#: Memory a chunk may take [bytes] (recorded series and pre-drawn noise) ...
MEMORY_BUDGET = 256 * 2 ** 20
#: ... and at most this many runs (beyond it numpy's per-call cost is amortized anyway).
MAX_CHUNK = 2000
_BYTES_PER_RUN_SAMPLE = 8 * (4 + 2 + 6) + 1  # x, u_applied, u_cmd, noise; saturated


def chunk_runs(samples: int) -> int:
    """Runs per chunk for runs of ``samples`` samples: within :data:`MEMORY_BUDGET`, at
    most :data:`MAX_CHUNK`, at least 1."""
    return max(1, min(MAX_CHUNK, MEMORY_BUDGET // (_BYTES_PER_RUN_SAMPLE * int(samples))))


@dataclass(frozen=True, eq=False)
class BatchPlant:
    """Per-run constants of :meth:`PlantDynamics.accel` (arrays of shape ``(m,)``), and each
    run's trim tilt ``theta_trim`` [rad] (``None``: 0): the state's tilt counts from it and
    the sensors see ``theta + theta_trim`` (:mod:`balbot_cli.sim.simulate`, "Trim")."""

    m11: np.ndarray
    m12_0: np.ndarray
    m22: np.ndarray
    mlz_r: np.ndarray
    mlz_g: np.ndarray
    k_u: np.ndarray
    bw2: np.ndarray
    bb: np.ndarray
    r: np.ndarray
    theta_trim: np.ndarray | None = None

    @property
    def runs(self) -> int:
        return int(self.m11.size)

    @property
    def trim(self) -> np.ndarray:
        """``theta_trim`` as an array ``(m,)`` (zeros when not given)."""
        if self.theta_trim is None:
            return np.zeros(self.runs)
        return np.broadcast_to(np.asarray(self.theta_trim, dtype=float), (self.runs,))

    @classmethod
    def from_params(cls, plants: PlantParams | Sequence[PlantParams], runs: int | None = None
                    ) -> BatchPlant:
        """From one plant (repeated ``runs`` times) or one plant per run, through
        :class:`PlantDynamics` (so the constants are bitwise the scalar path's)."""
        if isinstance(plants, PlantParams):
            plants = [plants] * (1 if runs is None else int(runs))
        dyn = [PlantDynamics(p) for p in plants]

        def col(name: str) -> np.ndarray:
            return np.array([getattr(d, name) for d in dyn], dtype=float)
        return cls(m11=col("m11"), m12_0=col("m12_0"), m22=col("m22"), mlz_r=col("mlz_r"),
                   mlz_g=col("mlz_g"), k_u=col("k_u"), bw2=col("bw2"), bb=col("bb"),
                   r=np.array([p.r for p in plants], dtype=float),
                   theta_trim=np.array([p.theta_trim for p in plants], dtype=float))


def pitch_mounting(R_sb, delta) -> np.ndarray:
    """``R_sb R_y(delta)^T`` for each ``delta`` [rad]: shape ``(m, 3, 3)``.

    A board tilted forward by ``delta`` about y: a body vector ``v_b`` has the
    coordinates ``R_y(delta)^T v_b`` in the tilted board's (nominal) axes, so at rest
    upright the accelerometer reads the tilt ``atan2(-f_x, f_z) = delta``.
    """
    d = np.atleast_1d(np.asarray(delta, dtype=float))
    c, s = np.cos(d), np.sin(d)
    ry_t = np.zeros((d.size, 3, 3))
    ry_t[:, 0, 0] = c
    ry_t[:, 0, 2] = -s
    ry_t[:, 1, 1] = 1.0
    ry_t[:, 2, 0] = s
    ry_t[:, 2, 2] = c
    return np.asarray(R_sb, dtype=float)[None] @ ry_t


@dataclass(frozen=True, eq=False)
class BatchSensors:
    """The true sensors of each run: a :class:`SensorModel` (shared constants) plus
    per-run ``mounting`` ``(m, 3, 3)``, ``r`` wheel radius ``(m,)`` [m] and ``gyro_bias``
    ``(m,)`` [rad/s] (added to ``opts.gyro_bias``)."""

    model: SensorModel
    mounting: np.ndarray
    r: np.ndarray
    gyro_bias: np.ndarray

    @classmethod
    def uniform(cls, model: SensorModel, runs: int) -> BatchSensors:
        """Every run with the sensors of ``model``."""
        return cls(model=model, mounting=np.broadcast_to(np.asarray(model.mounting, float),
                                                         (runs, 3, 3)),
                   r=np.full(runs, float(model.r)), gyro_bias=np.zeros(runs))


@dataclass(frozen=True, eq=False)
class BatchResult:
    """The recorded series of a batch: ``t`` (n,), ``x`` (n, m, 4), ``u_applied``,
    ``u_cmd`` (n, m) [V], ``saturated`` (n, m), ``samples`` (m,) recorded per run,
    ``fell_at`` (m,) [s] (NaN: did not fall), ``setpoint`` [m], ``r`` (m,) [m]."""

    t: np.ndarray
    x: np.ndarray
    u_applied: np.ndarray
    u_cmd: np.ndarray
    saturated: np.ndarray
    samples: np.ndarray
    fell_at: np.ndarray
    setpoint: float
    r: np.ndarray

    def run(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """``(t, x)`` of run ``j`` as :func:`simulate` records them."""
        n = int(self.samples[j])
        return self.t[:n], self.x[:n, j]

    def summaries(self) -> list[SimSummary]:
        """:func:`balbot_cli.sim.simulate.summarize` of each run (once per run, not per sample)."""
        out = []
        for j in range(self.samples.size):
            n = int(self.samples[j])
            fa = float(self.fell_at[j])
            out.append(summarize(self.t[:n], self.x[:n, j], self.u_applied[:n, j],
                                 self.saturated[:n, j], setpoint=self.setpoint,
                                 wheel_radius=float(self.r[j]),
                                 fell_at=None if math.isnan(fa) else fa))
        return out


def noise_array(generators: Sequence[np.random.Generator], n: int) -> np.ndarray:
    """``(n, m, 6)`` standard normals, run ``j``'s from ``generators[j]`` (drawn ``(n, 6)``,
    as :func:`simulate` draws them from its seed)."""
    out = np.empty((n, len(generators), 6))
    for j, g in enumerate(generators):
        out[:, j, :] = g.standard_normal((n, 6))
    return out


def _quantize(v: np.ndarray, lsb: float, bits: int) -> np.ndarray:
    half = float(1 << (bits - 1))
    code = np.floor(v / lsb + 0.5)
    return np.minimum(np.maximum(code, -half), half - 1.0) * lsb


class _KalmanBatch:
    """:class:`balbot_cli.estimate.kalman.KalmanEstimator` over ``m`` runs: its measurements
    and start, on :class:`~balbot_cli.estimate.kalman.FilterArrays` of one row a run."""

    def __init__(self, cfg: ControllerConfig, m: int):
        from ..estimate.kalman import FilterArrays

        assert cfg.kalman is not None
        self.arrays = FilterArrays(cfg.kalman, m)
        self.f_trim = cfg.kalman.model.f_trim
        self.trim = float(cfg.theta_trim)

    def step(self, k: int, enc: np.ndarray, theta_a: np.ndarray, gyro, f_x, f_z):
        """Sample ``k``: ``enc`` the common-mode wheel angle from the counts [rad],
        ``theta_a`` the accelerometer tilt, body-axis ``gyro``, ``f_x``, ``f_z`` (``None``:
        no such sensor); the estimate ``(gamma, true theta, gamma_dot, theta_dot)``."""
        a = self.arrays
        y_enc = enc + self.trim
        if k == 0:  # reset at the first sample's accelerometer tilt; gamma at the counts
            a.prior[:, 1] = theta_a - self.trim
            a.prior[:, 0] = y_enc + a.prior[:, 1]
        rows = [y_enc]
        if gyro is not None:
            rows.append(gyro)
        if f_x is not None:
            rows += [f_x - self.f_trim[0], f_z - self.f_trim[1]]
        a.correct(np.stack(rows, axis=1))
        p = a.post
        return p[:, 0], p[:, 1] + self.trim, p[:, 2], p[:, 3]

    def command(self, u: np.ndarray) -> None:
        """The common-mode command sent (m,): the prediction of the next sample."""
        self.arrays.predict(u)


def run_batch(cfg: ControllerConfig, plant: BatchPlant, sensors: BatchSensors,
              opts: SimOptions, *, v_bus: np.ndarray | float | None = None,
              noise: np.ndarray | None = None, latency: float | None = None) -> BatchResult:
    """Simulate ``m = plant.runs`` runs of the scenario ``opts`` at once.

    Parameters
    ----------
    cfg : ControllerConfig
        The controller as flashed (the same for every run).
    plant, sensors : BatchPlant, BatchSensors
        Each run's true robot.
    opts : SimOptions
        The scenario (``seed`` is not used: the noise comes in ``noise``).
    v_bus : array (m,) or float, optional
        Each run's true battery (bus) voltage [V]; default the nominal bus voltage.
    noise : array (n, m, 6), optional
        Standard-normal draws (accelerometer x, y, z, gyro x, y, z per sample); required
        unless ``opts.ideal_sensors``.
    latency : float, optional
        The robot's latency [s] (:attr:`balbot_cli.robot.params.Robot.latency`), used when
        ``opts.latency`` is ``None`` (as :func:`~balbot_cli.sim.simulate.simulate` uses its
        robot's); ``None``: 0.  At most 10 sample periods.
    """
    if opts.plant_model != "nonlinear":
        raise ValueError("run_batch: only the nonlinear plant is vectorized")
    if opts.yaw_active:
        raise ValueError("run_batch: the vectorized engine is planar (no yaw set-point, yaw"
                         " disturbance or initial heading); use simulate")
    if cfg.firmware != LEGACY_FIRMWARE:
        raise ValueError("run_batch: the vectorized engine runs the plain law (LEGACY_FIRMWARE:"
                         " no arming, checks or set-point ramps); use simulate")
    m = plant.runs
    ts = float(cfg.Ts)
    _, whole, delta = resolve_latency(opts, 0.0 if latency is None else latency, ts)
    parts = substep_split(ts, delta, opts.substeps)
    n = int(math.floor(opts.t_end / ts + 1e-9)) + 1
    ideal = opts.ideal_sensors
    if not ideal and (noise is None or noise.shape != (n, m, 6)):
        raise ValueError(f"run_batch: noise must have shape {(n, m, 6)}")
    sm = sensors.model
    R = np.asarray(sensors.mounting, dtype=float)
    r_s = np.asarray(sensors.r, dtype=float)
    bias = opts.gyro_bias + np.asarray(sensors.gyro_bias, dtype=float)
    drift = float(opts.gyro_drift)
    vb_nom = float(cfg.v_max if cfg.v_bus is None else cfg.v_bus)
    vb = np.full(m, vb_nom) if v_bus is None else np.broadcast_to(
        np.asarray(v_bus, dtype=float), (m,))
    # volts per duty code on the true bus (the scalar path: 1 / duty_per_volt, nominal bus)
    bus_scale = vb / vb_nom
    vpd = (1.0 / cfg.duty_per_volt) * bus_scale

    # controller constants (the nominal controller)
    K = [float(k) for k in np.asarray(cfg.K, dtype=float).ravel()]
    Nx = [float(k) for k in np.asarray(cfg.Nx, dtype=float).ravel()]
    Ki = None if cfg.Ki is None else float(cfg.Ki)
    Nu = float(cfg.Nu)
    vmax = float(cfg.v_max)
    dpv = cfg.duty_per_volt
    max_code = float(cfg.max_code)
    est = cfg.estimator
    a_den, d_num = est.filter.lp_den, est.filter.hp_incr_num
    nf = est.filter.order
    nw = int(est.velocity_window)
    inv_nwts = 1.0 / (nw * ts)
    rad_per_count = 2.0 * math.pi / float(est.counts_per_rev)
    gear = float(est.gear_ratio)
    (ix, sx), (igy, sgy), (iz, sz) = est.body_axes()
    use_acc, use_gyro = est.has_accel, est.has_gyro
    tilt_rest = float(est.tilt_rest)
    kal = _KalmanBatch(cfg, m) if cfg.kalman is not None else None
    x_ref = float(opts.setpoint)
    inv_r = 1.0 / float(cfg.wheel_radius)
    rr = x_ref * inv_r
    ramped = opts.setpoint_rate != math.inf
    aw = cfg.anti_windup

    # plant
    m11, m12_0, m22 = plant.m11, plant.m12_0, plant.m22
    mlz_r, mlz_g, k_u, bw2, bb = plant.mlz_r, plant.mlz_g, plant.k_u, plant.bw2, plant.bb

    def accel(th, gd, td, ku, neg_ku):
        """PlantDynamics.accel with ``ku = k_u u`` and ``-ku`` formed once per period."""
        s = np.sin(th)
        m12 = m12_0 + mlz_r * np.cos(th)
        slip = bb * (gd - td)
        f1 = ku + mlz_r * s * td * td - bw2 * gd - slip
        f2 = neg_ku + slip + mlz_g * s
        det = m11m22 - m12 * m12
        return (m22 * f1 - m12 * f2) / det, (m11 * f2 - m12 * f1) / det

    m11m22 = m11 * m22  # the same product the scalar path forms at every call

    def rk4(g, th, gd, td, ku, nku, h, steps):
        """``steps`` RK4 steps of ``h``, input held (the operations of PlantDynamics.rk4)."""
        h2, h6 = 0.5 * h, h / 6.0
        for _ in range(steps):
            # (the intermediate gammas are not needed: f does not depend on gamma)
            a1, b1 = accel(th, gd, td, ku, nku)
            t2, gd2, td2 = th + h2 * td, gd + h2 * a1, td + h2 * b1
            a2, b2 = accel(t2, gd2, td2, ku, nku)
            t3, gd3, td3 = th + h2 * td2, gd + h2 * a2, td + h2 * b2
            a3, b3 = accel(t3, gd3, td3, ku, nku)
            t4, gd4, td4 = th + h * td3, gd + h * a3, td + h * b3
            a4, b4 = accel(t4, gd4, td4, ku, nku)
            g = g + h6 * (gd + 2.0 * (gd2 + gd3) + gd4)
            th = th + h6 * (td + 2.0 * (td2 + td3) + td4)
            gd = gd + h6 * (a1 + 2.0 * (a2 + a3) + a4)
            td = td + h6 * (b1 + 2.0 * (b2 + b3) + b4)
        return g, th, gd, td

    # recorded series
    xs = np.full((n, m, 4), np.nan)
    u_app_s = np.full((n, m), np.nan)
    u_cmd_s = np.full((n, m), np.nan)
    sat_s = np.zeros((n, m), dtype=bool)
    samples = np.full(m, n, dtype=np.int64)
    fell_at = np.full(m, np.nan)
    alive = np.ones(m, dtype=bool)

    # states
    g = np.zeros(m)
    th = np.full(m, float(opts.theta0))
    gd = np.zeros(m)
    td = np.zeros(m)
    u = np.zeros(m)
    # bridge voltages of the samples k-d-1 .. k-1 (pending commands; 0 V before the start)
    queue = [np.zeros(m) for _ in range(whole + 1)]
    s_tilt = [np.zeros(m) for _ in range(nf)]
    hist_g = [np.zeros(m) for _ in range(nw)]
    hist_t = [np.zeros(m) for _ in range(nw)]
    hidx = 0
    x_i = np.zeros(m)
    prev = np.zeros(m)
    d_from = opts.disturbance_at - 1e-9 * ts
    cpr = sm.counts_per_rad
    a_s, a_l, a_b = sm.acc_sigma, sm.acc_lsb, sm.acc_bits
    g_s, g_l, g_b = sm.gyro_sigma, sm.gyro_lsb, sm.gyro_bits
    imu_x, imu_z, grav = sm.imu_x, sm.imu_z, sm.g
    trim_true = plant.trim                  # each run's trim: the sensors see the true tilt
    trim_set = float(cfg.theta_trim)        # the controller's tilt set-point

    with np.errstate(all="ignore"):
        for k in range(n):
            t = k * ts
            if ramped:  # the firmware's position ramp (SimOptions.setpoint_rate)
                rr = ramp_at(k, x_ref, opts.setpoint_rate, ts) * inv_r
            ku = k_u * u
            gdd, tdd = accel(th, gd, td, ku, -ku)
            xs[k, :, 0] = g
            xs[k, :, 1] = th
            xs[k, :, 2] = gd
            xs[k, :, 3] = td
            finite = (np.isfinite(g) & np.isfinite(th) & np.isfinite(gd) & np.isfinite(td)
                      & np.isfinite(gdd) & np.isfinite(tdd))
            # --- sensors (specific force in body axes, then the true mounting)
            th_b = th + trim_true  # the body's true tilt
            sin_th, cos_th = np.sin(th_b), np.cos(th_b)
            lin = r_s * gdd
            w2 = td * td
            fx = lin * cos_th + imu_z * tdd - imu_x * w2 - grav * sin_th
            fz = lin * sin_th - imu_x * tdd - imu_z * w2 + grav * cos_th
            gy = td + bias + drift * t
            acc = [R[:, i, 0] * fx + R[:, i, 1] * 0.0 + R[:, i, 2] * fz for i in range(3)]
            gyr = [R[:, i, 0] * 0.0 + R[:, i, 1] * gy + R[:, i, 2] * 0.0 for i in range(3)]
            c = cpr * (g - th_b)
            if ideal:
                enc = c
            else:
                enc = np.floor(c)
                nz = noise[k]
                acc = [_quantize(acc[i] + a_s * nz[:, i], a_l, a_b) for i in range(3)]
                gyr = [_quantize(gyr[i] + g_s * nz[:, 3 + i], g_l, g_b) for i in range(3)]
            # --- estimator (nominal axes map; a missing sensor's input at zero)
            if use_acc:
                theta_a = np.arctan2(-(sx * acc[ix]), sz * acc[iz])
            else:  # no accelerometer: the constant tilt_rest stands for its tilt
                theta_a = np.full(m, tilt_rest)
            if kal is not None:  # the Kalman filter (KalmanEstimator, column by column)
                gyro_b = sgy * gyr[igy] if use_gyro else None
                gamma_h, theta_h, gamma_dot_h, theta_dot_h = kal.step(
                    k, enc * (rad_per_count / gear), theta_a, gyro_b,
                    sx * acc[ix] if use_acc else None, sz * acc[iz] if use_acc else None)
            else:
                if k == 0:
                    prev = theta_a.copy()
                gyro_incr = ts * (sgy * gyr[igy]) if use_gyro else np.zeros(m)
                v = gyro_incr - (theta_a - prev)
                prev = theta_a
                y = d_num[0] * v + s_tilt[0]
                for i in range(nf - 1):
                    s_tilt[i] = d_num[i + 1] * v - a_den[i + 1] * y + s_tilt[i + 1]
                s_tilt[nf - 1] = d_num[nf] * v - a_den[nf] * y
                theta_h = theta_a + y
                wheel = enc * rad_per_count / gear + theta_h
                gamma_h = 0.5 * (wheel + wheel)
                if k == 0:
                    for i in range(nw):
                        hist_g[i] = gamma_h
                        hist_t[i] = theta_h
                gamma_dot_h = (gamma_h - hist_g[hidx]) * inv_nwts
                theta_dot_h = (theta_h - hist_t[hidx]) * inv_nwts
                hist_g[hidx] = gamma_h
                hist_t[hidx] = theta_h
                hidx = (hidx + 1) % nw
            # --- control law, saturation, anti-windup
            uc = Nu * rr
            for i, xv in enumerate((gamma_h, theta_h - trim_set, gamma_dot_h, theta_dot_h)):
                uc = uc - K[i] * (xv - Nx[i] * rr)
            if Ki is not None:
                uc = uc - Ki * x_i
            saturated = (uc > vmax) | (uc < -vmax)
            u_sum = np.minimum(np.maximum(uc, -vmax), vmax)
            if Ki is not None:
                err = gamma_h - rr
                hold = saturated & ((-Ki * err) * uc > 0.0) if aw else np.zeros(m, dtype=bool)
                x_i = np.where(hold, x_i, x_i + err)
            if kal is not None:
                kal.command(u_sum)
            # --- PWM and the H-bridge on the true battery
            if opts.quantize_pwm:
                code = np.minimum(np.floor(np.abs(u_sum) * dpv + 0.5), max_code)
                code = np.where(np.isnan(u_sum), 0.0, np.where(u_sum >= 0, code, -code))
                u_new = 0.5 * (code + code) * vpd
            else:
                u_new = 0.5 * (u_sum + u_sum) * bus_scale
            # the latency: the command of sample k-d-1 until t_k + delta, that of k-d after
            queue.append(u_new)
            u_first = queue.pop(0)
            u_a = queue[0]
            dist = opts.disturbance if t >= d_from else 0.0
            # --- record; falls
            rec = alive
            u_app_s[k] = np.where(rec & finite, u_a, np.nan)
            u_cmd_s[k] = np.where(rec & finite, u_sum, np.nan)
            sat_s[k] = rec & finite & saturated
            new_fall = alive & (~finite | (np.abs(th) > FALL_ANGLE))
            if new_fall.any():
                fell_at[new_fall] = t
                samples[new_fall] = k + 1
                alive = alive & ~new_fall
            u = np.where(alive, u_a + dist, 0.0)
            if k == n - 1 or not alive.any():
                if not alive.any():
                    samples = np.minimum(samples, k + 1)
                break
            # --- plant: substeps of RK4, input held (split at t_k + delta with a latency)
            if len(parts) == 2:
                ku = k_u * np.where(alive, u_first + dist, 0.0)
                g, th, gd, td = rk4(g, th, gd, td, ku, -ku, *parts[0])
            ku = k_u * u
            g, th, gd, td = rk4(g, th, gd, td, ku, -ku, *parts[-1])
    # a run that falls records only up to its fall sample; samples after that are NaN
    return BatchResult(t=np.arange(n) * ts, x=xs, u_applied=u_app_s, u_cmd=u_cmd_s,
                       saturated=sat_s, samples=samples, fell_at=fell_at, setpoint=x_ref,
                       r=np.asarray(plant.r, dtype=float))
