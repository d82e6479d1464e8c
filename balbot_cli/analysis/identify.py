"""``balbot identify``: grey-box fit of the parameter file to the robot's own logs.

Two experiments (README, "Identify your robot"); the balancing run is not built yet.

*Wheels off the ground* (``wheels-off``): the robot held, wheels in the air, voltage steps
and a chirp on each motor.  With the body still (theta = 0) balbot's plant
(:mod:`balbot_cli.robot.plant`) leaves one wheel's equation

.. math::  J \\ddot\\varphi = \\frac{N k_t}{R_a} u - \\Big(B + \\frac{N^2 k_t k_e}{R_a}\\Big)
           \\dot\\varphi, \\qquad J = I_w + N^2 I_{rot} + J_{ref}, \\quad B = B_{gearbox} + N^2 B_m

(the rolling friction needs the ground: not seen here).  The voltage of row k is held to
row k + 1 (zero-order hold, the motor's electrical time constant neglected as the plant
does), integrated exactly; the encoder reads ``N cpr / 2 pi`` counts per wheel radian.

*Pendulum swing* (``pendulum``): the robot hanging from its wheels held still, the motors
off (driver asleep: no back-EMF current), the body swinging freely.  With gamma held the
plant's theta equation about the hanging position (theta = pi + phi) is

.. math::  M_{22} \\ddot\\phi = -2 B \\dot\\phi - (m_b l + 2 m_{rot} z_{rot}) g \\sin\\phi,
           \\qquad M_{22} = I_b + m_b l^2 + 2 m_{rot} z_{rot}^2 + 2 (1 - N)^2 I_{rot}

integrated with RK4; the gyroscope's pitch axis (``[imu] axes``) reads phi-dot plus a bias.

*The fit.* ``scipy.optimize.least_squares`` on the simulation error (simulated minus logged
counts or gyro rate) over the candidate parameters in a stated order of preference; a
candidate is freed only if it raises the rank of the Jacobian of the outputs (at the
file's values, columns scaled by each parameter's scale): the data of these experiments
determine two combinations per experiment (wheels-off: the speed per volt and the time
constant; pendulum: the swing frequency and its decay), so the others are held at the
file's value and reported "not determined", never silently moved.  Nuisance parameters
(encoder offsets; the initial angle, rate and gyro bias of each swing) are always free.
The 95 % intervals come from the Jacobian at the optimum, ``cov = s^2 (J^T J)^-1`` with
``s^2`` the residual variance, and Student's t quantile.

Pure: returns values, raises :class:`~balbot_cli.errors.OptionError` keyed by the log.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import OptionError
from ..robot.bodies import robot_bodies
from ..robot.params import ParamsFile
from ..robot.plant import MotorModel, PlantParams, plant_params
from .identify_log import EXPERIMENTS, Log, check_experiment, detect, parse_log

__all__ = ["EXPERIMENTS", "Estimate", "Combination", "IdentifyResult", "identify",
           "simulate_wheels_off", "simulate_pendulum", "wheels_off_log", "pendulum_log",
           "excitation"]

#: relative singular-value floor of the scaled Jacobian: below it a direction is not
#: determined by the data
RANK_TOL = 1e-6


@dataclass(frozen=True)
class Estimate:
    """One physical parameter: the file's value, the estimate and its 95 % interval (SI).

    ``determined`` False: held at the prior (the data do not determine it); ``key`` is the
    parameter file's key it maps to (or a description when no single key holds it).
    """

    name: str
    key: str
    unit: str
    prior: float
    value: float
    low: float
    high: float
    determined: bool
    note: str = ""

    @property
    def change(self) -> float:
        """Relative change from the prior (NaN for a zero prior)."""
        return (self.value - self.prior) / self.prior if self.prior else math.nan


@dataclass(frozen=True)
class Combination:
    """A combination the data determine whatever is held (time constant, frequency)."""

    name: str
    unit: str
    prior: float
    value: float
    low: float
    high: float


@dataclass(frozen=True, eq=False)
class IdentifyResult:
    """What ``balbot identify`` shows and writes."""

    experiment: str
    logs: tuple[str, ...]
    estimates: tuple[Estimate, ...]
    combinations: tuple[Combination, ...]
    nrmse: dict[str, float]
    rank: int
    candidates: int
    samples: int
    residual_std: float
    residual_unit: str
    plant: PlantParams
    notes: tuple[str, ...] = ()
    fitted: dict[str, float] = field(default_factory=dict)
    #: the corrected parameter file (:func:`balbot_cli.analysis.identify_file.corrected_file`)
    corrected: str = ""
    changes: tuple = ()
    unwritten: tuple[str, ...] = ()

    def estimate(self, name: str) -> Estimate:
        return next(e for e in self.estimates if e.name == name)


# --------------------------------------------------------------------------- models
def _side(p: PlantParams) -> tuple[float, float, float]:
    """(J, gain a = N k_t / (R_a J), rate b = (B + N^2 k_t k_e / R_a) / J) of one wheel."""
    m = p.motor
    j = p.I_w + p.N ** 2 * p.I_rot + p.J_ref
    a = p.N * m.k_t / (m.R_a * j)
    b = (p.B + p.N ** 2 * m.k_t * m.k_e / m.R_a) / j
    return j, a, b


def simulate_wheels_off(p: PlantParams, dt: float, u: np.ndarray) -> np.ndarray:
    """Wheel angle relative to the body [rad] at each sample, from rest at 0, with the
    voltage ``u[k]`` held from sample k to k + 1 (exact for the first-order model)."""
    from scipy.signal import lfilter

    _, a, b = _side(p)
    alpha = math.exp(-b * dt)
    w_ss = (a / b) * np.asarray(u, float)
    # omega[k+1] = alpha omega[k] + (1 - alpha) w_ss[k]
    omega = lfilter([0.0, 1.0 - alpha], [1.0, -alpha], w_ss)
    step = w_ss * dt + (omega - w_ss) * (1.0 - alpha) / b
    return np.concatenate(([0.0], np.cumsum(step[:-1])))


def _pendulum_terms(p: PlantParams) -> tuple[float, float, float]:
    """(M22, lever m_b l + 2 m_rot z_rot, damping 2 B) of the swing with the wheels held."""
    return p.m22, p.mlz, 2.0 * p.B


def simulate_pendulum(p: PlantParams, t: np.ndarray, phi0: float, rate0: float,
                      substeps: int = 2) -> np.ndarray:
    """The swing's rate phi-dot [rad/s] at the times ``t`` (uniform), RK4."""
    m22, lever, damp = _pendulum_terms(p)
    k1c, k2c = lever * p.g / m22, damp / m22
    n = len(t)
    h = float(t[1] - t[0]) / substeps
    out = np.empty(n)
    x, v = float(phi0), float(rate0)
    sin = math.sin
    for i in range(n):
        out[i] = v
        for _ in range(substeps):
            a1 = -k1c * sin(x) - k2c * v
            x2, v2 = x + 0.5 * h * v, v + 0.5 * h * a1
            a2 = -k1c * sin(x2) - k2c * v2
            x3, v3 = x + 0.5 * h * v2, v + 0.5 * h * a2
            a3 = -k1c * sin(x3) - k2c * v3
            x4, v4 = x + h * v3, v + h * a3
            a4 = -k1c * sin(x4) - k2c * v4
            x += h / 6 * (v + 2 * v2 + 2 * v3 + v4)
            v += h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    return out


def _counts_per_rad(params: ParamsFile, p: PlantParams) -> float:
    return p.N * params.robot.encoder.counts_per_rev / (2 * math.pi)


def _pitch_axis(params: ParamsFile) -> tuple[str, float]:
    """The gyro column that reads the pitch rate, and its sign."""
    axes = params.robot.imu.axes
    i = next(i for i, a in enumerate(axes) if a[-1] == "y")
    return f"gyro_{'xyz'[i]}", -1.0 if axes[i].startswith("-") else 1.0


# --------------------------------------------------------------------------- generators
def excitation(t: np.ndarray, amplitude: float, *, phase: float = 0.0) -> np.ndarray:
    """A wheels-off excitation: steps of +-amplitude and 0, then a 0.2-3 Hz chirp (the
    sample log's and the tests' input; the firmware's identification mode would play it)."""
    t = np.asarray(t, float)
    span = t[-1] - t[0]
    x = (t - t[0]) / span
    steps = np.select([x < 0.1, x < 0.2, x < 0.3, x < 0.4, x < 0.5],
                      [amplitude, 0.0, -0.6 * amplitude, 0.4 * amplitude, -amplitude], 0.0)
    tc = (t - t[0]) - 0.5 * span
    f0, f1, tt = 0.2, 3.0, 0.5 * span
    chirp = amplitude * 0.8 * np.sin(2 * math.pi * (f0 * tc + (f1 - f0) * tc ** 2 / (2 * tt))
                                     + phase)
    return np.where(x < 0.5, steps, chirp)


def _csv(columns: dict[str, np.ndarray], formats: dict[str, str]) -> str:
    names = list(columns)
    lines = [",".join(names)]
    n = len(next(iter(columns.values())))
    for k in range(n):
        lines.append(",".join(format(columns[c][k], formats.get(c, ".7g")) for c in names))
    return "\n".join(lines) + "\n"


def wheels_off_log(params: ParamsFile, truth: PlantParams, *, duration: float = 8.0,
                   rate: float = 100.0, amplitude: float | None = None,
                   rng: np.random.Generator | None = None) -> str:
    """A wheels-off CSV log simulated for the robot ``truth`` (documented test helper).

    The voltages are PWM-quantized (``[pwm]``, ``[battery] voltage``) and logged as applied;
    the counts are the truth's wheel angle, floored to whole counts from a random start.
    """
    rng = rng or np.random.default_rng(0)
    r = params.robot
    v_bus = r.battery.voltage
    amp = amplitude if amplitude is not None else 0.5 * r.battery.limit
    t = np.arange(int(round(duration * rate)) + 1) / rate
    cols: dict[str, np.ndarray] = {"time [s]": t}
    cpr = _counts_per_rad(params, truth)
    counts = {}
    for side, phase in (("left", 0.0), ("right", 0.7)):
        u = excitation(t, amp, phase=phase)
        u = np.round(u / v_bus * r.pwm.top) * v_bus / r.pwm.top
        cols[f"voltage_{side} [V]"] = u
        counts[side] = np.floor(simulate_wheels_off(truth, 1.0 / rate, u) * cpr
                                + rng.uniform(0, 1))
    cols["counts_left"] = counts["left"]
    cols["counts_right"] = counts["right"]
    return _csv(cols, {"time [s]": ".6f", "counts_left": ".0f", "counts_right": ".0f"})


def pendulum_log(params: ParamsFile, truth: PlantParams, *, duration: float = 8.0,
                 rate: float = 100.0, phi0: float = 0.5, bias: float = 0.01,
                 rng: np.random.Generator | None = None) -> str:
    """A pendulum-swing CSV log simulated for ``truth`` (documented test helper): the
    gyroscope on the sensor axes of ``[imu] axes`` with the file's white noise (noise
    density x sqrt(rate / 2)), a bias, and quantized to its LSB."""
    rng = rng or np.random.default_rng(0)
    imu = params.robot.imu
    t = np.arange(int(round(duration * rate)) + 1) / rate
    rate_true = simulate_pendulum(truth, t, phi0, 0.0, substeps=8)
    gyr = imu.gyroscope
    if gyr is None:  # an accelerometer-only robot: no gyro to log
        raise ValueError("pendulum_log: the robot has no [imu.gyroscope]")
    lsb = gyr.full_scale / 2 ** (gyr.bits - 1)
    sigma = gyr.noise_density * math.sqrt(rate / 2)
    col, sign = _pitch_axis(params)
    cols: dict[str, np.ndarray] = {"time [s]": t}
    for axis in "xyz":
        name = f"gyro_{axis}"
        clean = sign * rate_true + bias if name == col else np.zeros_like(t)
        cols[f"{name} [rad/s]"] = np.round((clean + sigma * rng.standard_normal(t.size))
                                           / lsb) * lsb
    return _csv(cols, {"time [s]": ".6f"})


# --------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class _Param:
    name: str
    key: str
    unit: str
    prior: float
    scale: float
    lower: float
    apply: Callable[[PlantParams, float], PlantParams]


def _motor(p: PlantParams, **changes: float) -> PlantParams:
    return replace(p, motor=replace(p.motor, **changes))


def _wheels_off_params(params: ParamsFile, p: PlantParams) -> list[_Param]:
    m = p.motor
    j, _, _ = _side(p)
    emf = p.N ** 2 * m.k_t * m.k_e / m.R_a
    gear = params.robot.friction.gearbox
    nb = p.N ** 2 * m.B_m
    ratio = m.k_e / m.k_t
    return [
        _Param("gearbox friction", "friction.gearbox", "N*m*s/rad", gear,
               max(gear, 0.2 * emf), 0.0,
               lambda q, v: replace(q, B=v + nb)),
        _Param("torque constant k_t", "motor (k_t, k_e together)", "N*m/A", m.k_t, m.k_t,
               1e-3 * m.k_t, lambda q, v: _motor(q, k_t=v, k_e=v * ratio)),
        _Param("armature resistance R_a", "motor (R_a)", "ohm", m.R_a, m.R_a, 1e-3 * m.R_a,
               lambda q, v: _motor(q, R_a=v)),
        _Param("rotor + wheel inertia J", "rotor/wheel (J = I_w + N^2 I_rot)", "kg*m^2", j, j,
               1e-3 * j, lambda q, v: replace(q, I_rot=(v - q.I_w - q.J_ref) / q.N ** 2)),
    ]


def _pendulum_params(params: ParamsFile, p: PlantParams) -> list[_Param]:
    m22, lever, _ = _pendulum_terms(p)
    w0 = math.sqrt(lever * p.g / m22) if lever > 0 else 1.0
    gear = params.robot.friction.gearbox
    nb = p.N ** 2 * p.motor.B_m
    l_scale = max(abs(p.l), 1e-3)
    return [
        _Param("pitch inertia I_b", "body (Iyy about the body's CoM)", "kg*m^2", p.I_b,
               p.I_b, 1e-3 * p.I_b, lambda q, v: replace(q, I_b=v)),
        _Param("gearbox friction", "friction.gearbox", "N*m*s/rad", gear,
               max(gear, 0.05 * m22 * w0), 0.0, lambda q, v: replace(q, B=v + nb)),
        _Param("CoM height l", "body (com z)", "m", p.l, l_scale, -math.inf,
               lambda q, v: replace(q, l=v)),
    ]


# --------------------------------------------------------------------------- problems
@dataclass
class _Problem:
    """Candidates, nuisance parameters (start, scale) and the residual function."""

    params: list[_Param]
    nuisance0: np.ndarray
    nuisance_scale: np.ndarray
    residuals: Callable[[PlantParams, np.ndarray], np.ndarray]
    channels: Callable[[PlantParams, np.ndarray], dict[str, tuple[np.ndarray, np.ndarray]]]
    unit: str


def _wheels_off_problem(params: ParamsFile, p: PlantParams, logs: list[Log]) -> _Problem:
    cpr = _counts_per_rad(params, p)
    chans = [(log, side) for log in logs for side in ("left", "right")]
    start = np.array([log.columns[f"counts_{s}"][0] for log, s in chans])

    def sim(q: PlantParams, nu: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        out = {}
        for (log, side), c0 in zip(chans, nu, strict=True):
            model = c0 + cpr * simulate_wheels_off(q, log.dt, log.columns[f"voltage_{side}"])
            out[f"{log.name}: counts_{side}"] = (model, log.columns[f"counts_{side}"])
        return out

    def res(q: PlantParams, nu: np.ndarray) -> np.ndarray:
        return np.concatenate([m - y for m, y in sim(q, nu).values()])

    return _Problem(_wheels_off_params(params, p), start + 0.5,
                    np.ones(len(chans)), res, sim, "counts")


def _pendulum_problem(params: ParamsFile, p: PlantParams, logs: list[Log]) -> _Problem:
    col, sign = _pitch_axis(params)
    for log in logs:
        if col not in log.columns:
            axes = params.robot.imu.axes
            raise OptionError(log.name, f"missing column '{col} [rad/s]' (the pitch rate:"
                              f" [imu] axes = {axes} puts the body's y axis on the sensor's"
                              f" {col[-1]})")
    start = []
    for log in logs:
        y = sign * log.columns[col]
        tail = y[int(0.8 * len(y)):]
        bias = float(np.mean(tail))
        angle = np.concatenate(([0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) - bias) * log.dt))
        phi0 = -float(np.mean(angle[int(0.5 * len(angle)):]))
        start += [phi0, float(y[0] - bias), bias]

    def sim(q: PlantParams, nu: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        out = {}
        for i, log in enumerate(logs):
            phi0, rate0, bias = nu[3 * i:3 * i + 3]
            model = sign * (simulate_pendulum(q, log.time, phi0, rate0) + bias)
            out[f"{log.name}: {col}"] = (model, log.columns[col])
        return out

    def res(q: PlantParams, nu: np.ndarray) -> np.ndarray:
        return np.concatenate([m - y for m, y in sim(q, nu).values()])

    return _Problem(_pendulum_params(params, p), np.array(start),
                    np.tile([0.1, 1.0, 0.01], len(logs)), res, sim, "rad/s")


def _combinations(experiment: str, p: PlantParams) -> dict[str, tuple[str, float]]:
    if experiment == "wheels-off":
        _, a, b = _side(p)
        return {"time constant": ("s", 1.0 / b), "speed per volt": ("rad/s/V", a / b)}
    m22, lever, damp = _pendulum_terms(p)
    return {"swing frequency": ("rad/s", math.sqrt(max(lever * p.g / m22, 0.0))),
            "decay rate": ("1/s", damp / (2 * m22)),
            "pitch inertia about the axle": ("kg*m^2", p.I_b + p.m_b * p.l ** 2)}


# --------------------------------------------------------------------------- the fit
def _jacobian(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray) -> np.ndarray:
    """Central differences in the scaled coordinates (steps of 1e-5)."""
    h = 1e-5
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((fun(x + e) - fun(x - e)) / (2 * h))
    return np.column_stack(cols)


def _rank(j: np.ndarray) -> int:
    s = np.linalg.svd(j, compute_uv=False)
    return int(np.sum(s > RANK_TOL * s[0])) if s.size and s[0] > 0 else 0


def identify(params: ParamsFile, logs: Sequence[tuple[str, str]],
             experiment: str | None = None) -> IdentifyResult:
    """Fit the parameter file's physical parameters to the logs of one experiment.

    ``logs``: (name, CSV text) pairs; ``experiment``: ``wheels-off`` or ``pendulum``
    (default: told from the first log's columns).  See the module's docstring.

    Raises
    ------
    OptionError
        ``--experiment`` unknown; a log keyed by its name (columns, units, time, length,
        the wrong experiment).
    """
    from scipy import stats
    from scipy.optimize import least_squares

    if experiment is not None and experiment not in EXPERIMENTS:
        hint = " (the balancing run is not built yet)" if experiment == "balance" else ""
        raise OptionError("--experiment", f"expected one of {', '.join(EXPERIMENTS)}, got"
                          f" {experiment!r}{hint}")
    if not logs:
        raise OptionError("LOG", "give at least one log")
    parsed = [parse_log(name, text) for name, text in logs]
    kind = experiment or detect(parsed[0])
    for log in parsed:
        check_experiment(log, kind)
    p0 = plant_params(params.robot, robot_bodies(params.robot))
    prob = (_wheels_off_problem if kind == "wheels-off" else _pendulum_problem)(
        params, p0, parsed)
    cand = prob.params
    nnu = prob.nuisance0.size

    def plant_of(values: Sequence[float], free: Sequence[int]) -> PlantParams:
        q = p0
        for i, v in zip(free, values, strict=True):
            q = cand[i].apply(q, v)
        return q

    def scaled(free: list[int]) -> Callable[[np.ndarray], np.ndarray]:
        def fun(x: np.ndarray) -> np.ndarray:
            vals = [x[k] * cand[i].scale for k, i in enumerate(free)]
            nu = x[len(free):] * prob.nuisance_scale
            return prob.residuals(plant_of(vals, free), nu)
        return fun

    # which candidates the data determine, in the order of preference
    all_idx = list(range(len(cand)))
    x_all = np.concatenate([[c.prior / c.scale for c in cand],
                            prob.nuisance0 / prob.nuisance_scale])
    j_all = _jacobian(scaled(all_idx), x_all)
    free: list[int] = []
    for i in all_idx:
        trial = free + [i]
        cols = [*trial, *range(len(cand), len(cand) + nnu)]
        if _rank(j_all[:, cols]) == len(cols):
            free = trial
    fun = scaled(free)
    x0 = np.concatenate([[cand[i].prior / cand[i].scale for i in free],
                         prob.nuisance0 / prob.nuisance_scale])
    lower = np.concatenate([[cand[i].lower / cand[i].scale for i in free],
                            np.full(nnu, -np.inf)])
    x0 = np.maximum(x0, lower + 1e-9)
    fit = least_squares(fun, x0, bounds=(lower, np.full_like(lower, np.inf)), x_scale=1.0,
                        method="trf", xtol=1e-10, ftol=1e-10, gtol=1e-10)
    r = fit.fun
    n, k = r.size, x0.size
    dof = max(n - k, 1)
    s2 = float(r @ r) / dof
    jac = _jacobian(fun, fit.x)
    cov = s2 * np.linalg.pinv(jac.T @ jac)
    tq = float(stats.t.ppf(0.975, dof))
    half = tq * np.sqrt(np.maximum(np.diag(cov), 0.0))
    values = [fit.x[kk] * cand[i].scale for kk, i in enumerate(free)]
    q_fit = plant_of(values, free)
    estimates = []
    fitted = {}
    for i, c in enumerate(cand):
        if i in free:
            kk = free.index(i)
            v, hw = fit.x[kk] * c.scale, half[kk] * c.scale
            estimates.append(Estimate(c.name, c.key, c.unit, c.prior, v, v - hw, v + hw, True))
            fitted[c.name] = v
        else:
            estimates.append(Estimate(c.name, c.key, c.unit, c.prior, c.prior, math.nan,
                                      math.nan, False, "not determined: held at the file's"
                                      " value"))
    # the determined combinations, their intervals by the delta method
    base = _combinations(kind, q_fit)
    prior = _combinations(kind, p0)
    combos = []
    for name, (unit, value) in base.items():
        def g(x: np.ndarray, name: str = name) -> float:
            vals = [x[kk] * cand[i].scale for kk, i in enumerate(free)]
            return _combinations(kind, plant_of(vals, free))[name][1]
        grad = np.array([(g(fit.x + e * 1e-6) - g(fit.x - e * 1e-6)) / 2e-6
                         for e in np.eye(k)])
        hw = tq * math.sqrt(max(float(grad @ cov @ grad), 0.0))
        combos.append(Combination(name, unit, prior[name][1], value, value - hw, value + hw))
    nrmse = {}
    for ch, (model, meas) in prob.channels(q_fit, fit.x[len(free):] * prob.nuisance_scale
                                           ).items():
        spread = float(np.ptp(meas)) or 1.0
        nrmse[ch] = float(np.sqrt(np.mean((model - meas) ** 2)) / spread)
    x_opt = np.concatenate([[fitted.get(c.name, c.prior) / c.scale for c in cand],
                            fit.x[len(free):]])
    full_rank = _rank(_jacobian(scaled(all_idx), x_opt))
    notes = []
    held = [e.name for e in estimates if not e.determined]
    if held:
        notes.append(f"the {kind} data determine {len(free)} of {len(cand)} parameters (rank"
                     f" {full_rank - nnu} of {len(cand)}, besides {nnu} nuisance parameters);"
                     " held at the file's value: " + ", ".join(held))
    return IdentifyResult(
        experiment=kind, logs=tuple(name for name, _ in logs), estimates=tuple(estimates),
        combinations=tuple(combos), nrmse=nrmse, rank=full_rank - nnu,
        candidates=len(cand), samples=n, residual_std=math.sqrt(s2),
        residual_unit=prob.unit, plant=q_fit, notes=tuple(notes), fitted=fitted)


# the motor constants of a fitted plant, for the writer
def motor_of(result: IdentifyResult) -> MotorModel:
    return result.plant.motor
