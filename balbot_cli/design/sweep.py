"""Design sweeps: grids of weights and estimator settings -> batched designs -> metrics -> Pareto.

A grid is a comma list (``"100,500,2000"``) or ``START:STOP:COUNT[:log]`` (COUNT points,
ends included, uniform or geometric).  Keys not swept keep the parameter file's defaults.
Every design gets (all in SI units, see :data:`COLUMNS`): ``K``, ``Ki``, the ideal
closed-loop poles (largest ``|z|``, slowest time constant), ideal margins, and for the loop
*as implemented* (plant + estimator + integrator, the command landing the robot's latency
after the sampling instant, :func:`balbot_cli.design.loop.implemented_loop`): stability
(:func:`balbot_cli.design.loop.verdict`'s ``stable``), margins, peak ``|S|`` and the reference
scenarios of :mod:`balbot_cli.design.scenarios` on the linear loop: the 0.1 m position step ramped
at ``[setpoints] speed`` as the firmware ramps it (rise time 10-90 %, overshoot, 2 %
settling time, peak voltage), the 5 deg tilt recovery (2 % settling time, peak voltage) and
the 1 V disturbance from 1 s (peak voltage); the largest motor voltage and ground force /
load of the three.  From those, the ready-to-flash ``verdict`` of
:func:`balbot_cli.design.readiness.readiness` (``ready`` / ``fragile`` / ``unstable``, the same
floors of ``[requirements]``, voltage against the lowest battery voltage) and the floors
that failed (``failed``: :data:`FLOORS` names, ``;``-separated in the CSV).

With ``[design] weights = "continuous"`` every grid point's weights are those of the
continuous-time cost (:mod:`balbot_cli.design.lqr`: Van Loan's sampled-data cost, ``qi`` on
the integral ``Ts x_I`` in rad s, so its unit is 1/(rad*s)^2 instead of the column's
1/(rad*sample)^2); ``Ki`` stays the firmware's gain per unit of the sum.  The cost is
linear in the weights: one Van Loan exponential per sample time and weight, none per
design.

The Pareto front is over (step settling time, peak voltage, -implemented phase margin),
all minimized, among the **ready** designs only: a fragile or unstable design is never on
it.

The numerics are :mod:`balbot_cli.design.batch`: a Python loop runs over the distinct sample
times and filters, never over designs.  The scenarios are one batched simulation of three
responses per design (the tilt recovery, a unit set-point step and a unit disturbance
step); the ramped step is the superposition of shifted unit-step responses (the ramp's
increments), the disturbance the unit response shifted to 1 s.

*Size.* Over 800 lines: the grid options, the batched sweep with its scenario metrics and
verdicts, and reading a saved sweep back field by field (:func:`load_sweep_row`) share the
column tables (:data:`GRID_KEYS`, :data:`COLUMNS`) and the range checks of the grid values.
"""

from __future__ import annotations

import csv
import functools
import io
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..chunks import chunk_ranges, map_chunks
from ..errors import OptionError
from ..robot.sensors import imu_lever
from . import scenarios as _scenarios

__all__ = ["GRID_KEYS", "COLUMNS", "MAX_DESIGNS", "MAX_DESIGNS_YES", "grid_count", "grid_size",
           "check_size", "FLOORS", "REQUIREMENT_KEYS", "parse_grid",
           "Sweep", "SweepResult", "SweepBase", "sweep_base", "run_sweep", "pareto_front",
           "SweepPlan", "SweepChunk", "plan_sweep", "sweep_chunk", "combine_sweep", "check_chunk",
           "SWEEP_BATCH",
           "pareto_brute_force", "load_sweep_row", "STEP_M", "TILT_DEG", "HORIZON_S"]

#: Sweepable keys, their CLI option, unit and whether they are integers.
GRID_KEYS: dict[str, tuple[str, str, bool]] = {
    "r": ("--r", "1/V^2", False),
    "qi": ("--qi", "1/(rad*sample)^2", False),
    "q_gamma": ("--q-gamma", "1/rad^2", False),
    "q_theta": ("--q-theta", "1/rad^2", False),
    "q_gamma_dot": ("--q-gamma-dot", "s^2/rad^2", False),
    "q_theta_dot": ("--q-theta-dot", "s^2/rad^2", False),
    "fc": ("--fc", "Hz", False),
    "order": ("--order", "-", True),
    "ts": ("--ts", "s", False),
}
#: More designs than this need an explicit confirmation (``--yes``).
MAX_DESIGNS = 1_000_000
#: No grid has more designs than this, even with ``--yes`` (memory grows with the designs).
MAX_DESIGNS_YES = 10_000_000
#: The swept weights' range: R in [MIN_R, MAX_WEIGHT], each q in [0, MAX_WEIGHT] (beyond,
#: the Riccati solution over- or underflows in double precision).
MIN_R = 1e-12
MAX_WEIGHT = 1e12
STEP_M = _scenarios.STEP                     # position step [m]
TILT_DEG = math.degrees(_scenarios.TILT)     # initial tilt of the recovery [deg]
HORIZON_S = _scenarios.T_END                 # simulated horizon of the scenarios [s]
_CHUNK = 64         # designs per scenario-simulation batch at 1,001 samples (cache-sized)

#: ``[requirements]`` keys the verdict reads (SI: dB, rad, -, -, -, fraction, -, s).
REQUIREMENT_KEYS = ("gain_margin_down", "gain_margin_up", "phase_margin", "disk_margin",
                    "peak_sensitivity", "voltage_headroom", "friction", "settling_time")
#: The floors of :func:`balbot_cli.design.readiness.readiness`, in its order, by the names the
#: ``failed`` column uses (the requirement each one reads; settling has one per scenario).
FLOORS = ("gain_margin_down", "gain_margin_up", "phase_margin", "disk_margin",
          "peak_sensitivity", "voltage_headroom", "friction", "settling_time_tilt",
          "settling_time_step")
_LEVELS = ("ready", "fragile", "unstable")

#: Per-design columns (name, unit), in CSV order.
COLUMNS: tuple[tuple[str, str], ...] = (
    ("index", "-"),
    *((k, u) for k, (_, u, _) in GRID_KEYS.items()),
    ("K_gamma", "V/rad"), ("K_theta", "V/rad"), ("K_gamma_dot", "V/(rad/s)"),
    ("K_theta_dot", "V/(rad/s)"), ("Ki", "V/(rad*sample)"),
    ("max_abs_z", "-"), ("slowest_tau", "s"),
    ("gain_min", "-"), ("gain_max", "-"), ("phase_margin", "deg"), ("disk_alpha", "-"),
    ("stable_implemented", "-"), ("spectral_radius_implemented", "-"),
    ("gain_min_implemented", "-"), ("gain_max_implemented", "-"),
    ("phase_margin_implemented", "deg"), ("disk_alpha_implemented", "-"),
    ("peak_sensitivity_implemented", "-"),
    ("rise_time", "s"), ("overshoot", "%"), ("settling_time", "s"), ("settling_time_tilt", "s"),
    ("peak_voltage_step", "V"), ("peak_voltage_tilt", "V"), ("peak_voltage_disturbance", "V"),
    ("peak_voltage", "V"), ("traction", "-"), ("verdict", "-"), ("failed", "-"),
    ("pareto", "-"),
)
#: Text columns (the rest are numbers).
_TEXT_COLUMNS = ("verdict", "failed")


# --------------------------------------------------------------------------- grids
#: Grid keys that are quantities: their values take a unit as the same flag of ``design``
#: does (``--ts 5ms,10ms``, ``--fc "0.1 Hz:1 Hz:10:log"``); plain numbers are SI.
GRID_KINDS = {"ts": "time", "fc": "frequency"}


def _grid_number(option: str, token: str, kind: str | None) -> float:
    """One value of a grid: a plain number, or with a unit for a quantity key."""
    try:
        return float(token)
    except ValueError:
        if kind is None or not token or token[0] not in "+-.0123456789":
            raise
    from ..robot.units import to_si

    try:
        return to_si(token, kind)
    except ValueError as exc:
        raise OptionError(option, str(exc)) from None


def parse_grid(option: str, text: str, *, integer: bool = False) -> tuple[float, ...]:
    """Values of one grid option: ``a,b,c`` or ``START:STOP:COUNT[:log]``; for the keys of
    :data:`GRID_KINDS` each value may carry a unit (``"5 ms,10 ms"``).

    Raises
    ------
    OptionError
        Naming ``option``: not numbers, COUNT not an integer >= 1, a log grid with a
        bound <= 0, non-integers for an integer option.
    """
    accepted = "a comma list of numbers or START:STOP:COUNT[:log]"
    kind = GRID_KINDS.get(option.lstrip("-").replace("-", "_"))
    if kind is not None:
        accepted += " (numbers in SI or with a unit)"
    text = str(text).strip()
    if ":" in text:
        parts = [p.strip() for p in text.split(":")]
        if len(parts) not in (3, 4) or (len(parts) == 4 and parts[3] != "log"):
            raise OptionError(option, f"expected {accepted}, got {text!r}")
        try:
            start, stop = (_grid_number(option, parts[0], kind),
                           _grid_number(option, parts[1], kind))
        except OptionError:
            raise  # a unit that is not the key's kind, said as for the single flag
        except ValueError:
            raise OptionError(option, f"expected numbers for START:STOP, got {text!r}") from None
        count = grid_count(option, text)
        if not (math.isfinite(start) and math.isfinite(stop)):
            raise OptionError(option, f"START and STOP must be finite, got {text!r}")
        if len(parts) == 4:
            if start <= 0 or stop <= 0:
                raise OptionError(option, f"a log grid needs START > 0 and STOP > 0, got {text!r}")
            values = np.geomspace(start, stop, count)
        else:
            values = np.linspace(start, stop, count)
        out = [float(v) for v in values]
    else:
        try:
            out = [_grid_number(option, p.strip(), kind) for p in text.split(",")]
        except OptionError:
            raise
        except ValueError:
            raise OptionError(option, f"expected {accepted}, got {text!r}") from None
        if not all(math.isfinite(v) for v in out):
            raise OptionError(option, f"expected finite numbers, got {text!r}")
    if integer:
        if not all(v == int(v) for v in out):
            raise OptionError(option, f"expected integers, got {text!r}")
        out = [int(v) for v in out]
    return tuple(out)


def grid_count(option: str, text: str) -> int:
    """The number of values of one grid option, read from its text before any is made:
    the COUNT of ``START:STOP:COUNT[:log]`` (``1 <= COUNT <= MAX_DESIGNS``, checked here)
    or the length of a comma list.

    Raises
    ------
    OptionError
        Naming ``option``: COUNT not an integer in range.
    """
    text = str(text).strip()
    if ":" not in text:
        return text.count(",") + 1
    parts = [p.strip() for p in text.split(":")]
    if len(parts) < 3:
        raise OptionError(option, "expected a comma list of numbers or START:STOP:COUNT[:log],"
                          f" got {text!r}")
    word = parts[2]
    accepted = f"expected 1 <= COUNT <= {MAX_DESIGNS}"
    if not re.fullmatch(r"[+-]?[0-9]+", word):
        raise OptionError(option, f"COUNT must be an integer >= 1, got {word[:40]!r}"
                          f" ({accepted})")
    if len(word.lstrip("+-").lstrip("0")) > 12:  # no int() of a 4,300-digit COUNT
        raise OptionError(option, f"{accepted}, got {word[:40]}")
    count = int(word)
    if count < 1:
        raise OptionError(option, f"COUNT must be an integer >= 1, got {count} ({accepted})")
    if count > MAX_DESIGNS:
        raise OptionError(option, f"{accepted}, got {count}")
    return count


def grid_size(grids_text: dict[str, str]) -> int:
    """Designs of a grid given as text (key -> option text), from the COUNTs alone."""
    return math.prod(grid_count(GRID_KEYS[k][0], v) for k, v in grids_text.items())


def check_size(size: int, allow_large: bool) -> None:
    """Refuse ``size`` designs: more than :data:`MAX_DESIGNS` without ``allow_large``, more
    than :data:`MAX_DESIGNS_YES` in any case.

    Raises
    ------
    OptionError
        ``--yes``.
    """
    if size > MAX_DESIGNS_YES:
        raise OptionError("--yes", f"the grid has {size:,} designs: expected at most"
                          f" {MAX_DESIGNS_YES:,} (even with --yes)")
    if size > MAX_DESIGNS and not allow_large:
        raise OptionError("--yes", f"the grid has {size:,} designs (> {MAX_DESIGNS:,});"
                          " give --yes to run it anyway")


@dataclass(frozen=True)
class Sweep:
    """The grid: swept keys -> values (other keys take the parameter file's defaults)."""

    grids: dict[str, tuple[float, ...]] = field(default_factory=dict)

    @property
    def size(self) -> int:
        return math.prod(len(v) for v in self.grids.values())


@dataclass(frozen=True, eq=False)
class SweepResult:
    """Per-design ``columns`` (name -> array (N,); ``verdict`` and ``failed`` are text), the
    swept ``grids``, the ``defaults`` of the unswept keys, the ``pareto`` indices, the
    parameter file's own design (``baseline``: column name -> value), the ``latency`` [s]
    the loops were built with, the ``requirements`` (SI) and lowest battery voltage
    ``battery_low`` [V] of the verdict, and the warnings the filters raised."""

    grids: dict[str, tuple[float, ...]]
    defaults: dict[str, float]
    columns: dict[str, np.ndarray]
    pareto: np.ndarray
    baseline: dict[str, float]
    robot: str
    params_sha256: str
    warnings: tuple[str, ...] = ()
    latency: float = 0.0
    requirements: dict[str, float] = field(default_factory=dict)
    battery_low: float = math.nan
    setpoint_speed: float = math.inf
    weights: str = "discrete"

    @property
    def battery_limit(self) -> float:
        """The voltage floor: ``voltage_headroom`` x the lowest battery voltage [V]."""
        return float(self.requirements.get("voltage_headroom", math.nan) * self.battery_low)

    @property
    def size(self) -> int:
        return int(self.columns["index"].size)


@dataclass(frozen=True, eq=False)
class SweepBase:
    """What a sweep reads from a validated parameter file, as plain data (no pydantic): the
    linear model, the defaults of every grid key, the estimator settings and what the
    ready-to-flash verdict reads from the robot: ``latency`` [s] (:attr:`Robot.latency`),
    ``requirements`` (:data:`REQUIREMENT_KEYS`, SI), ``setpoint_speed`` [m/s],
    ``battery_low`` [V] (:func:`balbot_cli.design.readiness.lowest_battery`), ``total_mass`` [kg]
    and ``lever`` [kg m] (``m_b l + 2 m_rot z_rot``, for the ground force).  The CLI caches
    it (``cli_common.load_sweep_base_arg``), so a sweep of a cached file imports no schema.
    ``warnings``: the file's plausibility messages, issued again on a cache hit.
    ``weights``: what the weights weigh (``[design] weights``: ``"discrete"`` or
    ``"continuous"``, :mod:`balbot_cli.design.lqr`); ``sensors``: ``"both"``, ``"gyro"`` or
    ``"accel"`` (the tilt filter of a one-sensor robot, :func:`~balbot_cli.estimate.filters.
    with_sensors`); ``estimator_kind``: ``[estimator] kind``."""

    robot: str
    source: str
    params_sha256: str
    defaults: dict[str, float]
    A: np.ndarray
    B: np.ndarray
    gravity: float
    wheel_radius: float
    imu_height: float
    method: str
    velocity_window: float | int  # a time [s], or samples (int)
    latency: float
    requirements: dict[str, float]
    setpoint_speed: float
    battery_low: float
    total_mass: float
    lever: float
    warnings: tuple[str, ...] = ()
    weights: str = "discrete"
    sensors: str = "both"     # [imu]'s sensor set (robot.sensors.SENSOR_SETS)
    estimator_kind: str = "complementary"

    def window_samples(self, ts: float) -> int:
        """The real derivative's ``N_w`` at ``ts`` (``paramfile.window_samples``)."""
        from ..robot.paramfile import window_samples

        return window_samples(self.velocity_window, ts)

    def tilt_filter(self, order: int, fc: float, ts: float):
        """The complementary tilt filter of ``order`` at ``fc``, ``ts`` with the file's method,
        refused when unstable (as ``pipeline.build_filter`` for a controller)."""
        from ..errors import ParameterError
        from ..estimate.filters import design_complementary, unstable_filter_message

        tilt = design_complementary(order=order, Ts=ts, fc=fc, Tc=None, method=self.method)
        if self.sensors != "both":  # a one-sensor robot: the missing input reads 0
            from ..estimate.filters import with_sensors

            tilt = with_sensors(tilt, self.sensors)
        if not tilt.stable:
            raise ParameterError(
                f"{self.source}: estimator.method: {unstable_filter_message(tilt, ts)}",
                key="estimator.method", source=self.source)
        return tilt

    def to_json(self) -> str:
        return json.dumps({"kind": "balbot-sweep-base", **{
            k: (v.tolist() if isinstance(v, np.ndarray) else list(v) if isinstance(v, tuple)
                else v) for k, v in vars(self).items()}})

    @classmethod
    def from_json(cls, text: str) -> SweepBase:
        """Raises ``ValueError``/``KeyError``/``TypeError`` for text that is not one."""
        d = json.loads(text)
        if not isinstance(d, dict) or d.pop("kind", None) != "balbot-sweep-base":
            raise ValueError("not a sweep base")
        d["A"] = np.array(d["A"], dtype=float)
        d["B"] = np.array(d["B"], dtype=float)
        d["warnings"] = tuple(d["warnings"])
        req = d["requirements"]
        if not isinstance(req, dict) or set(req) != set(REQUIREMENT_KEYS):
            raise ValueError("not a sweep base (requirements)")
        d["requirements"] = {k: float(req[k]) for k in REQUIREMENT_KEYS}
        return cls(**d)


def sweep_base(params) -> SweepBase:
    """The :class:`SweepBase` of a validated :class:`~balbot_cli.robot.params.ParamsFile`."""
    from ..robot.model import build_model
    from ..robot.params import plausibility
    from .readiness import lowest_battery

    model = build_model(params)
    robot, plant = params.robot, model.plant
    req = robot.requirements
    return SweepBase(robot=robot.name, source=params.source, params_sha256=params.sha256,
                     defaults=_defaults(params), A=np.array(model.linear.A, dtype=float),
                     B=np.array(model.linear.B, dtype=float), gravity=float(plant.g),
                     wheel_radius=float(plant.r),
                     imu_height=imu_lever(robot.imu.position, plant.theta_trim),
                     method=str(robot.estimator.method),
                     velocity_window=robot.estimator.velocity_window,
                     latency=float(robot.latency),
                     requirements={k: float(getattr(req, k)) for k in REQUIREMENT_KEYS},
                     setpoint_speed=float(robot.setpoints.speed),
                     battery_low=float(lowest_battery(robot)),
                     total_mass=float(plant.m_b + 2.0 * plant.m_w + 2.0 * plant.m_rot),
                     lever=float(plant.mlz),
                     warnings=tuple(plausibility(robot)),
                     weights=str(robot.design.weights), sensors=robot.imu.sensors,
                     estimator_kind=str(robot.estimator.kind))


# --------------------------------------------------------------------------- Pareto
def pareto_front(objectives: np.ndarray) -> np.ndarray:
    """Indices (ascending) of the non-dominated rows of ``objectives`` (N, k), all minimized.

    Up to 2,000 candidates: every pair at once in one broadcast comparison.  More: rows are
    visited in lexicographic order; a row can only be dominated by one before it, so it is
    compared with the front found so far.  Rows with a NaN are never on the front.
    """
    f = np.asarray(objectives, float)
    ok = np.flatnonzero(np.all(np.isfinite(f), axis=1))
    g = f[ok]
    if ok.size <= 2000:
        # [i, j]: g_j <= g_i in every objective and < in one (one 2-D pass per objective:
        # several times faster than reducing an (N, N, k) array over its short last axis)
        le = np.ones((g.shape[0], g.shape[0]), dtype=bool)
        lt = np.zeros_like(le)
        for col in g.T:
            le &= col[None, :] <= col[:, None]
            lt |= col[None, :] < col[:, None]
        return ok[~np.any(le & lt, axis=1)]
    order = np.lexsort(g.T[::-1])
    front = np.empty(order.size, dtype=int)
    fr = np.empty((order.size, f.shape[1]))
    count = 0
    for i in order:
        p = g[i]
        if count:
            prev = fr[:count]
            if np.any(np.all(prev <= p, axis=1) & np.any(prev < p, axis=1)):
                continue
        front[count], fr[count] = ok[i], p
        count += 1
    return np.sort(front[:count])


def pareto_brute_force(objectives: np.ndarray) -> np.ndarray:
    """The same front by the definition: every pair compared (O(N^2); for tests)."""
    f = np.asarray(objectives, float)
    ok = np.all(np.isfinite(f), axis=1)
    out = []
    for i in np.flatnonzero(ok):
        dom = np.all(f[ok] <= f[i], axis=1) & np.any(f[ok] < f[i], axis=1)
        if not dom.any():
            out.append(int(i))
    return np.array(out, dtype=int)


def _objectives(cols: dict[str, np.ndarray]) -> np.ndarray:
    """(step settling time, peak voltage, -implemented phase margin); NaN rows (never on the
    front) for every design that is not ready."""
    good = cols["verdict"] == "ready"
    f = np.column_stack([cols["settling_time"], cols["peak_voltage"],
                         -cols["phase_margin_implemented"]])
    f[~good] = np.nan
    return f


# --------------------------------------------------------------------------- the sweep
def _defaults(params) -> dict[str, float]:
    from .lqr import bryson_weights

    d, e = params.robot.design, params.robot.estimator
    w = bryson_weights(gamma_max=d.gamma_max, theta_max=d.theta_max, u_max=d.u_max, rho=d.rho,
                       integrator_weight=d.integrator_weight, integral=True)
    return {"r": w.r, "qi": w.qi, "q_gamma": w.q[0], "q_theta": w.q[1], "q_gamma_dot": w.q[2],
            "q_theta_dot": w.q[3], "fc": float(e.crossover), "order": int(e.order),
            "ts": float(d.ts)}


def _check_values(grids: dict[str, tuple[float, ...]]) -> None:
    from .discretize import MAX_TS

    for key, values in grids.items():
        option = GRID_KEYS[key][0]
        for v in values:
            if key == "r" and not v > 0:
                raise OptionError(option, f"expected values > 0, got {v:g}")
            if key == "r" and not MIN_R <= v <= MAX_WEIGHT:
                raise OptionError(option, f"expected values 1e-12 <= R <= 1e12, got {v:g}")
            weight = key in ("qi", "q_gamma", "q_theta", "q_gamma_dot", "q_theta_dot")
            if weight and v < 0:
                raise OptionError(option, f"expected values >= 0, got {v:g}")
            if weight and not v <= MAX_WEIGHT:
                raise OptionError(option, f"expected values 0 <= q <= 1e12, got {v:g}")
            if key == "ts" and not 0 < v <= MAX_TS:
                raise OptionError(option, f"expected sample times 0 < Ts <= {MAX_TS:g} s,"
                                  f" got {v:g}")
            if key == "order" and v not in (1, 2, 3):
                raise OptionError(option, f"expected filter orders 1, 2 or 3, got {v:g}")
            if key == "fc" and not v > 0:
                raise OptionError(option, f"expected crossover frequencies > 0 Hz, got {v:g}")


def _check_latency(base: SweepBase, latency, all_ts) -> float:
    """The latency the loops are built with [s]: ``latency`` (``--latency``) or the file's,
    at most :data:`~balbot_cli.design.discretize.MAX_LATENCY_SAMPLES` periods of every swept Ts
    (:func:`balbot_cli.design.discretize.checked_latency`, the rule of every loop)."""
    from .discretize import checked_latency

    return checked_latency(latency, base.latency, float(min(all_ts)), source=base.source)


@dataclass(frozen=True, eq=False)
class SweepPlan:
    """What every chunk of a sweep needs (picklable, small: the grid axes, not the table):
    the :class:`SweepBase`, the swept ``grids``, the ``keys`` in column order, each key's
    ``axes`` (the swept values or the file's default alone) and the ``latency`` [s] the loops
    are built with.  Row ``i < size`` of the table is the grid point
    ``np.unravel_index(i, shape)`` (the order of ``itertools.product``, the last key
    fastest); row ``size`` is the parameter file's own design (the baseline)."""

    base: SweepBase
    grids: dict[str, tuple[float, ...]]
    keys: tuple[str, ...]
    axes: tuple[tuple[float, ...], ...]
    latency: float

    @property
    def size(self) -> int:
        """Grid points (the baseline row not counted)."""
        return math.prod(len(a) for a in self.axes)

    @property
    def rows(self) -> int:
        """Rows a sweep computes: the grid points and the baseline."""
        return self.size + 1

    def table(self, start: int, stop: int) -> np.ndarray:
        """Rows ``start .. stop-1`` of the design table (m, len(keys))."""
        idx = np.arange(int(start), int(stop))
        out = np.empty((idx.size, len(self.keys)))
        grid = idx < self.size
        pos = np.unravel_index(idx[grid], tuple(len(a) for a in self.axes))
        for j, axis in enumerate(self.axes):
            out[grid, j] = np.asarray(axis, dtype=float)[pos[j]]
            out[~grid, j] = float(self.base.defaults[self.keys[j]])
        return out


@dataclass(frozen=True, eq=False)
class SweepChunk:
    """Rows ``start .. start + len - 1`` of a sweep: the numeric ``columns`` (name -> array
    (m,); the verdict, the failed floors and the front come in :func:`combine_sweep`) and
    the filters' warnings keyed by ``(ts, order, fc)``."""

    start: int
    columns: dict[str, np.ndarray]
    warnings: tuple[tuple[tuple[float, int, float], tuple[str, ...]], ...] = ()


def plan_sweep(params, sweep: Sweep, *, allow_large: bool = False,
               latency: float | None = None) -> SweepPlan:
    """Check the grid and the latency and fix what every chunk needs (no design yet).

    Raises
    ------
    OptionError, ParameterError
        As :func:`run_sweep`.
    """
    base = params if isinstance(params, SweepBase) else sweep_base(params)
    if base.estimator_kind == "kalman":
        from ..errors import no_kalman

        raise no_kalman(base.source, "the sweep", "it sweeps the complementary filter's"
                        " crossover and judges its loop")
    grids = {k: tuple(v) for k, v in sweep.grids.items()}
    _check_values(grids)
    check_size(sweep.size, allow_large)
    keys = tuple(GRID_KEYS)
    axes = tuple(tuple(grids.get(k, (base.defaults[k],))) for k in keys)
    all_ts = sorted({float(v) for v in axes[keys.index("ts")]} | {float(base.defaults["ts"])})
    lat = _check_latency(base, latency, all_ts)
    return SweepPlan(base=base, grids=grids, keys=keys, axes=axes, latency=lat)


def sweep_chunk(plan: SweepPlan, start: int, stop: int,
                progress: Callable[[int], None] | None = None) -> SweepChunk:
    """Design and analyse rows ``start .. stop-1`` of the plan's table (see the module
    docstring); ``progress(done)`` as designs of the chunk are finished.  Each design's
    numbers depend on that design alone, never on the other rows of its chunk (the batched
    steps are per design, the Riccati doubling stops per design), so any chunking gives the
    same columns bit for bit (a test compares)."""
    from . import batch as lb
    from .discretize import Discrete, zoh_delayed
    from .loop import implemented_basis
    from .lqr import augment, feedforward

    base, keys, lat = plan.base, list(plan.keys), plan.latency
    table = plan.table(start, stop)
    col = {k: table[:, i] for i, k in enumerate(keys)}
    n_all = table.shape[0]
    A, B = base.A, base.B
    h = np.array([[1.0, 0.0, 0.0, 0.0]])
    all_ts = np.array(sorted(set(col["ts"].tolist())))  # (np.unique imports numpy.ma)

    out = {name: np.full(n_all, np.nan) for name, _ in COLUMNS
           if name not in _TEXT_COLUMNS and name != "pareto"}
    out["index"] = np.arange(int(start), int(stop), dtype=float)
    for k in keys:
        out[k] = col[k].copy()
    caught: list[tuple[tuple[float, int, float], tuple[str, ...]]] = []
    done = 0
    if n_all == 0:
        return SweepChunk(start=int(start), columns=out)
    phis, gammas = lb.zoh(A, B, all_ts)  # one batched expm for every distinct Ts
    continuous = base.weights == "continuous"
    if continuous:  # Van Loan's cost of each weight alone, every Ts in one batched expm
        unit_costs = _unit_costs(A, B, all_ts)
    for j_ts, ts in enumerate(all_ts):
        sel = np.flatnonzero(col["ts"] == ts)
        d = Discrete(Phi=phis[j_ts], Gamma=gammas[j_ts], Ts=float(ts))
        nx, nu = feedforward(d.Phi, d.Gamma, h)
        phi_e, gamma_e = augment(d.Phi, d.Gamma, h)
        if continuous:
            q_e, n_e, r = _continuous_weights(col, sel, float(ts), unit_costs[j_ts])
            with np.errstate(all="ignore"):
                phi_t, q_t, k0 = lb.remove_cross(phi_e, gamma_e, q_e, n_e, r)
                x, conv = lb.dare(phi_t, gamma_e, q_t, r, strict=False)
                lq = lb.lqr_from_dare(phi_t, gamma_e, q_t, r, x)
            lq = lb.BatchLQR(K=lq.K + k0, S=lq.S, poles=lq.poles, residual=lq.residual)
        else:
            q_e = np.zeros((sel.size, 5, 5))
            for i, k in enumerate(("qi", "q_gamma", "q_theta", "q_gamma_dot",
                                   "q_theta_dot")):
                q_e[:, i, i] = col[k][sel]
            r = col["r"][sel][:, None, None]
            with np.errstate(all="ignore"):
                x, conv = lb.dare(phi_e, gamma_e, q_e, r, strict=False)
                lq = lb.lqr_from_dare(phi_e, gamma_e, q_e, r, x)
        rho = np.max(np.abs(lq.poles), axis=1)
        good = conv & (rho < 1.0) & np.all(np.isfinite(lq.K[:, 0, :]), axis=1)
        ke = lq.K[:, 0, :]
        out["Ki"][sel] = np.where(good, ke[:, 0], np.nan)
        for j, name in enumerate(("K_gamma", "K_theta", "K_gamma_dot", "K_theta_dot")):
            out[name][sel] = np.where(good, ke[:, j + 1], np.nan)
        out["max_abs_z"][sel] = np.where(good, rho, np.nan)
        with np.errstate(divide="ignore"):
            out["slowest_tau"][sel] = np.where(good, -ts / np.log(rho), np.nan)
        g_idx = sel[good]
        if g_idx.size:
            ol = np.linalg.eigvals(phi_e)
            w = lb.frequency_grid()
            m = _margins(lq.poles[good], ol, ts, w,
                         _loop_grid(phi_e, gamma_e, lq.K[good][:, 0, :], w))
            out["gain_min"][g_idx], out["gain_max"][g_idx] = m.gain_min, m.gain_max
            out["phase_margin"][g_idx], out["disk_alpha"][g_idx] = m.phase_deg, m.disk_alpha
        n_w = base.window_samples(float(ts))
        ff = nu + _rows_at(ke[:, 1:], nx)  # u = -K_L xi + (Nu + K Nx) r
        delayed = zoh_delayed(A, B, float(ts), lat) if lat else None  # one per Ts
        for order in sorted(set(col["order"][sel].tolist())):
            for fc in sorted(set(col["fc"][sel].tolist())):
                sub_mask = good & (col["order"][sel] == order) & (col["fc"][sel] == fc)
                if not sub_mask.any():
                    continue
                tilt = base.tilt_filter(int(order), float(fc), float(ts))
                caught.append(((float(ts), int(order), float(fc)), tuple(tilt.warnings)))
                basis = implemented_basis(d.Phi, d.Gamma, float(ts), tilt, n_w,
                                             integral=True, A=A, B=B,
                                             imu_height=base.imu_height,
                                             gravity=base.gravity,
                                             wheel_radius=base.wheel_radius,
                                             latency=lat, delayed=delayed)
                idx = sel[sub_mask]
                kl = _rows_at(ke[sub_mask], basis.M)[:, None, :]  # implemented_gains
                a_cl = basis.Phi[None] - basis.Gamma[None] @ kl
                cl = np.linalg.eigvals(a_cl)
                radius = np.max(np.abs(cl), axis=1)
                stable = radius < 1.0
                out["spectral_radius_implemented"][idx] = radius
                out["stable_implemented"][idx] = stable.astype(float)
                s_idx = idx[stable]
                if s_idx.size:
                    ol = np.linalg.eigvals(basis.Phi)
                    w = lb.frequency_grid()
                    m = _margins(cl[stable], ol, ts, w,
                                 _loop_grid(basis.Phi, basis.Gamma,
                                            ke[sub_mask][stable], w, basis.M),
                                 sensitivity=True)
                    out["gain_min_implemented"][s_idx] = m.gain_min
                    out["gain_max_implemented"][s_idx] = m.gain_max
                    out["phase_margin_implemented"][s_idx] = m.phase_deg
                    out["disk_alpha_implemented"][s_idx] = m.disk_alpha
                    out["peak_sensitivity_implemented"][s_idx] = m.peak_sensitivity
                    _scenario_metrics(out, s_idx, basis, kl[stable], ff[sub_mask][stable],
                                      d.Gamma, float(ts), base)
                done += idx.size
                if progress is not None:
                    progress(min(done, n_all))
        if not good.all():
            done += int((~good).sum())
            if progress is not None:
                progress(min(done, n_all))
    return SweepChunk(start=int(start), columns=out, warnings=tuple(caught))


#: The weights of a continuous-time cost in the order of :func:`_unit_costs`: the four of
#: Q on x, then R on u.
_CONTINUOUS_KEYS = ("q_gamma", "q_theta", "q_gamma_dot", "q_theta_dot", "r")


def _unit_costs(A: np.ndarray, B: np.ndarray, all_ts: np.ndarray) -> np.ndarray:
    """Van Loan's sampled-data cost matrix (5 x 5 on ``[x, u]``) of each weight of
    :data:`_CONTINUOUS_KEYS` alone (a unit on that diagonal entry), at every Ts: (T, 5, 5, 5).
    The cost is linear in the weights, so a design's is the weighted sum of these
    (:func:`_continuous_weights`): one exponential per Ts and weight, none per design."""
    from . import batch as lb

    n_w = len(_CONTINUOUS_KEYS)
    units = np.zeros((n_w, n_w, n_w))
    units[np.arange(n_w), np.arange(n_w), np.arange(n_w)] = 1.0
    ts = np.repeat(np.asarray(all_ts, float), n_w)
    _, _, m = lb.sampled_cost(A, B, np.tile(units, (len(all_ts), 1, 1)), ts)
    return m.reshape(len(all_ts), n_w, n_w, n_w)


def _continuous_weights(col: dict[str, np.ndarray], sel: np.ndarray, ts: float,
                        unit_costs: np.ndarray):
    """``(Q_e, N_e, R_e)`` (m, 5, 5), (m, 5, 1), (m, 1, 1) of the designs ``sel`` at ``ts``
    with continuous-time weights: the problem :func:`balbot_cli.design.lqr.design_lqr` solves
    for ``cost="continuous"`` (Van Loan's ``Q_d``, ``N_d``, ``R_d`` on ``[x, u]``, and
    ``qi Ts^3`` on the firmware's sum ``x_I``).  Elementwise sums over the unit costs, so a
    design's numbers do not depend on the other rows of its chunk."""
    m = np.zeros((sel.size, 5, 5))
    for i, k in enumerate(_CONTINUOUS_KEYS):
        m += col[k][sel][:, None, None] * unit_costs[i][None]
    m = (m + np.swapaxes(m, -1, -2)) / 2.0
    q_e = np.zeros((sel.size, 5, 5))
    q_e[:, 0, 0] = col["qi"][sel] * ts ** 3
    q_e[:, 1:, 1:] = m[:, :4, :4]
    n_e = np.zeros((sel.size, 5, 1))
    n_e[:, 1:, :] = m[:, :4, 4:]
    return q_e, n_e, m[:, 4:, 4:].copy()


#: Rows of a padded product (:func:`_rows_at`): a multiple of every BLAS micro-kernel's
#: block of rows or columns (4, 8 or 16 for double and complex double).
_ROW_BLOCK = 16
#: Rows of one product at most (a multiple of :data:`_ROW_BLOCK`).
_ROW_SPAN = 512


def _rows_at(rows: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``rows @ m``, (N, k) x (k, p) -> (N, p) or (N, k) x (k,) -> (N,), each row the same
    whatever N and its place.  BLAS computes full blocks of rows with one kernel and the
    rows left over with another that rounds differently, so a plain product would give a
    design other last bits in another chunk; with the rows padded (zeros) to a multiple of
    :data:`_ROW_BLOCK` every row goes through the full-block kernel."""
    rows, m = np.asarray(rows), np.asarray(m)
    n = rows.shape[0]
    pad = -n % _ROW_BLOCK
    if pad:
        rows = np.concatenate([rows, np.zeros((pad, *rows.shape[1:]), dtype=rows.dtype)])
    if rows.shape[0] <= _ROW_SPAN:
        return (rows @ m)[:n]
    # spans of a fixed number of rows: BLAS shares out a large product among its threads
    # by rows, and a thread's share could end within a block
    return np.concatenate([rows[i:i + _ROW_SPAN] @ m
                           for i in range(0, rows.shape[0], _ROW_SPAN)])[:n]


def _loop_grid(phi: np.ndarray, gamma: np.ndarray, gains: np.ndarray, w: np.ndarray,
               M: np.ndarray | None = None) -> np.ndarray:
    """:func:`balbot_cli.design.batch.loop_grid`, its last product one design at a time
    (:func:`_rows_at`)."""
    n = phi.shape[0]
    z = np.exp(1j * np.asarray(w, float))
    res = np.linalg.solve(z[:, None, None] * np.eye(n) - phi,
                          np.broadcast_to(np.asarray(gamma, float)[:, :1], (z.size, n, 1)))
    h = res[..., 0] if M is None else res[..., 0] @ np.asarray(M, float).T  # (W, k)
    return _rows_at(np.asarray(gains, float), h.T)


def _margins(poles_cl: np.ndarray, poles_ol: np.ndarray, ts: float, w: np.ndarray,
             grid: np.ndarray, *, sensitivity: bool = False):
    """:func:`balbot_cli.design.batch.margins`, never of a single design: numpy computes a
    column of one element (contiguous) by another loop than a column of several (strided),
    and the two round differently, so a lone design would get other last bits than the
    same design among others.  A lone design goes in twice and comes out once."""
    from . import batch as lb

    if poles_cl.shape[0] != 1:
        return lb.margins(poles_cl, poles_ol, ts, w, grid, sensitivity=sensitivity)
    m = lb.margins(np.concatenate([poles_cl, poles_cl]), poles_ol, ts, w,
                   np.concatenate([grid, grid]), sensitivity=sensitivity)
    return lb.BatchMargins(*(None if v is None else v[:1] for v in
                             (m.gain_min, m.gain_max, m.phase_deg, m.phase_crossover_hz,
                              m.disk_alpha, m.peak_sensitivity)))


def combine_sweep(plan: SweepPlan, chunks: list[SweepChunk]) -> SweepResult:
    """Merge chunks (in any order; together every row once) into the sweep's result: the
    columns in row order, the verdicts, the Pareto front of the grid's ready designs and
    the baseline row.

    Raises
    ------
    ValueError
        The chunks do not cover the rows exactly once (a bug, not bad input).
    """
    chunks = sorted(chunks, key=lambda c: c.start)
    at = 0
    for c in chunks:
        if c.start != at:
            raise ValueError(f"sweep chunks: expected one starting at row {at}, got {c.start}")
        at += int(c.columns["index"].size)
    if at != plan.rows:
        raise ValueError(f"sweep chunks: {at} rows, expected {plan.rows}")
    base = plan.base
    out = {name: np.concatenate([c.columns[name] for c in chunks])
           for name in chunks[0].columns} if len(chunks) > 1 else dict(chunks[0].columns)
    n_all = plan.rows
    out["stable_implemented"] = np.where(np.isnan(out["stable_implemented"]), 0.0,
                                         out["stable_implemented"])
    out["verdict"], out["failed"] = _verdicts(out, base)
    # every filter's warnings once, in the order of (ts, order, fc), as one pass makes them
    caught = [w for _, ws in sorted((kw for c in chunks for kw in c.warnings),
                                    key=lambda kw: kw[0]) for w in ws]
    # the columns in the order of one pass: the numbers (the front among them), then text
    names = [name for name, _ in COLUMNS if name not in _TEXT_COLUMNS] + list(_TEXT_COLUMNS)
    out["pareto"] = np.full(n_all, np.nan)
    grid_cols = {k: out[k][:-1] for k in names}
    pareto = pareto_front(_objectives(grid_cols))
    grid_cols["pareto"] = np.zeros(n_all - 1)
    grid_cols["pareto"][pareto] = 1.0
    baseline = {k: (str(out[k][-1]) if k in _TEXT_COLUMNS else float(out[k][-1]))
                for k in names}
    baseline["pareto"] = math.nan
    grids = plan.grids
    return SweepResult(grids=grids, defaults={k: base.defaults[k] for k in plan.keys
                                              if k not in grids},
                       columns=grid_cols, pareto=pareto, baseline=baseline,
                       robot=base.robot, params_sha256=base.params_sha256,
                       warnings=tuple(dict.fromkeys(caught)), latency=plan.latency,
                       requirements=dict(base.requirements), battery_low=base.battery_low,
                       setpoint_speed=base.setpoint_speed, weights=base.weights)


#: Designs per chunk at most, by default, when a mapper spreads a sweep (a chunk's arrays
#: grow with its designs: about 60 kB per design at the default frequency grid).
SWEEP_BATCH = 4096


def run_sweep(params, sweep: Sweep, *, allow_large: bool = False,
              progress: Callable[[int, int], None] | None = None,
              latency: float | None = None, chunk: int | None = None,
              mapper=None) -> SweepResult:
    """Design, analyse and rank every point of ``sweep`` (see the module docstring).

    ``latency`` [s]: the command lands that long after the sampling instant (``None``: the
    parameter file's ``[timing]``).  ``progress(done, total)`` is called as designs are
    finished.  Designs whose Riccati equation has no stabilizing solution get NaN metrics
    and are not stable (verdict ``unstable``).

    ``chunk``: designs per chunk (:func:`plan_sweep`, :func:`sweep_chunk` over each,
    :func:`combine_sweep`); default all in one, or with a ``mapper`` its
    ``chunk_size(rows, SWEEP_BATCH)``.  ``mapper(fn, shared, ranges, done)`` runs
    ``fn(shared, start, stop)`` for every range and returns the results in the order of the
    ranges, calling ``done(start, stop)`` as each finishes
    (:func:`balbot_cli.analysis.distributed.dask_mapper` spreads them over a Dask cluster).
    The result is the same bit for bit whatever ``chunk`` and ``mapper``.

    Raises
    ------
    OptionError
        A grid value out of range, more than :data:`MAX_DESIGNS` designs without
        ``allow_large``, ``--latency`` negative or longer than 10 sample periods, or
        ``--chunk`` not a whole number >= 1.
    ParameterError
        The file's latency is longer than 10 periods of a swept sample time.
    """
    plan = plan_sweep(params, sweep, allow_large=allow_large, latency=latency)
    n_all = plan.rows
    if chunk is not None:
        check_chunk(chunk)
    if mapper is None and chunk is None:
        inner = None if progress is None else (lambda d: progress(d, n_all))
        return combine_sweep(plan, [sweep_chunk(plan, 0, n_all, inner)])
    size = chunk if chunk is not None else mapper.chunk_size(n_all, SWEEP_BATCH)
    chunks = map_chunks(sweep_chunk, plan, chunk_ranges(0, n_all, size), mapper,
                        None if progress is None else (lambda k: progress(k, n_all)))
    return combine_sweep(plan, chunks)


def check_chunk(chunk: object, option: str = "--chunk") -> int:
    """``chunk`` (runs or designs per chunk) as a whole number >= 1.

    Raises
    ------
    OptionError
        Naming ``option``.
    """
    if isinstance(chunk, bool) or not isinstance(chunk, int) or not 1 <= chunk <= 10**9:
        raise OptionError(option, f"expected a whole number from 1 to 1000000000 (runs or"
                          f" designs per chunk), got {chunk!r}")
    return chunk

def _floor_values(cols: dict[str, np.ndarray], req: dict[str, float], battery_low: float):
    """``(values, ok)`` (9, N) of the :data:`FLOORS` of every design, the numbers and
    comparisons of :func:`balbot_cli.design.readiness.readiness` (NaN fails, as ``Floor.ok``)."""
    g_min, g_max = cols["gain_min_implemented"], cols["gain_max_implemented"]
    with np.errstate(divide="ignore", invalid="ignore"):
        down = np.where(g_min > 0, -20.0 * np.log10(np.where(g_min > 0, g_min, 1.0)), math.inf)
        up = np.where(np.isfinite(g_max), 20.0 * np.log10(np.where(np.isfinite(g_max),
                                                                    g_max, 1.0)), math.inf)

    def settled(t):  # not settled (NaN) fails: inf, as readiness
        return np.where(np.isnan(t), math.inf, t)

    rows = (  # (value, limit, "min" | "max") in FLOORS order
        (down, req["gain_margin_down"], "min"),
        (up, req["gain_margin_up"], "min"),
        (cols["phase_margin_implemented"], math.degrees(req["phase_margin"]), "min"),
        (cols["disk_alpha_implemented"], req["disk_margin"], "min"),
        (cols["peak_sensitivity_implemented"], req["peak_sensitivity"], "max"),
        (cols["peak_voltage"], req["voltage_headroom"] * battery_low, "max"),
        (cols["traction"], req["friction"], "max"),
        (settled(cols["settling_time_tilt"]), req["settling_time"], "max"),
        (settled(cols["settling_time"]), req["settling_time"], "max"),
    )
    values = np.array([v for v, _, _ in rows])
    with np.errstate(invalid="ignore"):
        ok = np.array([(v >= lim) if kind == "min" else (v <= lim) for v, lim, kind in rows])
    return values, ok


def _verdicts(cols: dict[str, np.ndarray], base: SweepBase) -> tuple[np.ndarray, np.ndarray]:
    """``verdict`` (ready / fragile / unstable) and ``failed`` (the failed :data:`FLOORS`,
    ``;``-separated) of every design, without a loop over designs: the failed floors as a
    bit mask, turned into text through a table of every mask."""
    _, ok = _floor_values(cols, base.requirements, base.battery_low)
    stable = cols["stable_implemented"] > 0
    mask = np.zeros(stable.size, dtype=np.int64)
    for bit, row in enumerate(ok):
        mask |= (~row).astype(np.int64) << bit
    mask[~stable] = 0
    names = np.array([";".join(f for b, f in enumerate(FLOORS) if m >> b & 1)
                      for m in range(1 << len(FLOORS))], dtype=object)
    level = np.where(~stable, 2, np.where(mask > 0, 1, 0))
    return np.array(_LEVELS, dtype=object)[level], names[mask]


@functools.lru_cache(maxsize=64)
def _scenario_plan(ts: float, speed: float, wheel_radius: float):
    """``(samples, first, n_full, inc, rest, k_dist)`` of the reference scenarios at ``ts``:
    the firmware's ramp of the step (:func:`balbot_cli.design.scenarios.ramp`, the list the verdict
    uses) as a wheel-angle set-point, 0 before sample ``first`` (the firmware takes the
    command at its slot), then ``n_full`` equal increments ``inc`` and a last one ``rest``
    (the whole step when the speed is infinite); and the disturbance's first sample."""
    from .scenarios import DISTURBANCE_AT, STEP, T_END, ramp

    samples = int(math.ceil(T_END / ts)) + 1
    ref = np.asarray(ramp(STEP, speed, ts, samples)) / wheel_radius
    target = STEP / wheel_radius
    moving = np.flatnonzero(ref != 0.0)
    first = int(moving[0]) if moving.size else samples
    n_full = int(np.count_nonzero(np.abs(ref[first:]) < abs(target)))
    inc = float(ref[first]) if n_full else 0.0
    return (samples, first, n_full, inc, target - n_full * inc,
            int(round(DISTURBANCE_AT / ts)))


def _peaks(u: np.ndarray, a: np.ndarray, level: float, lag: int, c_v: float,
           whole: int = 0):
    """Peak voltage and ground force / load (N,) of one scenario from its first command on:
    ``u`` (N, m) the commands, ``a`` the plant-state part of the force, ``level`` the
    disturbance added to the motor voltage meanwhile.  Over ``[t_k, t_{k+1})`` the motor
    sees the command held before ``t_k``, ``u[k - lag] + level`` (``lag = 1 + d``; 0 +
    ``level`` for ``k < lag``), then the one that lands, ``u[k - d] + level`` (``d`` =
    ``whole`` samples of latency; 0 + ``level`` before); every command lands."""
    m = u.shape[1]
    new = u + level if level else u
    volts = np.abs(new).max(axis=1)
    if level:  # else the held commands are among the landed ones (and 0)
        volts = np.maximum(volts, abs(level))
    force = np.zeros(u.shape[0])
    for shift in (lag, whole):  # the held and the landed command at each t_k
        if shift:
            force = np.maximum(force, np.abs(a[:, :min(shift, m)] + c_v * level).max(axis=1))
        if shift < m:
            force = np.maximum(force, np.abs(a[:, shift:] + c_v * new[:, :m - shift]
                                             ).max(axis=1))
    return volts, force


def _scenario_metrics(out, idx, basis, kl, ff, gamma_plant, ts: float, base: SweepBase) -> None:
    """The reference scenarios (:func:`balbot_cli.design.readiness.scenario_figures`) of the linear
    implemented loops ``kl`` (N, 1, m) around ``basis``, in chunks of designs.

    One batched simulation per chunk, of the closed loop augmented with the set-point and
    the disturbance as constant states, from three initial states: the tilt recovery, a
    unit set-point and a unit disturbance.  The ramped step is
    ``y[k] = sum_j dr_j y_1[k - j]`` (``dr`` the firmware ramp's increments from the sample
    it takes the command: ``J`` equal ones and a last partial one), a sliding sum of the
    unit response; the disturbance is
    the unit response delayed to 1 s.  The voltage the motor sees at ``t_k``: the landed
    command ``u[k]`` and the one held just before, ``u[k-1-d]`` (``d`` whole samples of
    latency), each plus the disturbance.
    """
    from . import batch as lb
    from .readiness import SETTLE_BAND, loop_inputs, tilt_start
    from .scenarios import DISTURBANCE, STEP, TILT

    labels = basis.labels
    a_cl, b_r, b_d, b_dp, c_u, ffv, d_u, _ = loop_inputs(basis.Phi, basis.Gamma, kl, labels,
                                                         ff, gamma_plant)
    size = a_cl.shape[-1]
    whole = sum(1 for s in labels if s.startswith("u[k-"))
    lag = 1 + whole  # u[k-1-d] is held before t_k
    xi_tilt = tilt_start(labels, TILT, base.A, wheel_radius=base.wheel_radius,
                         imu_height=base.imu_height, gravity=base.gravity,
                         sensors=base.sensors)
    r_w = base.wheel_radius
    samples, first, n_full, inc, rest, k_dist = _scenario_plan(
        float(ts), float(base.setpoint_speed), float(r_w))
    t = np.arange(samples) * ts
    # ground force / load per wheel, linear in the plant state and the applied voltage
    load = base.total_mass * base.gravity
    c_x = (base.total_mass * r_w * base.A[2] + base.lever * base.A[3]) / load
    c_v = float((base.total_mass * r_w * base.B[2, 0] + base.lever * base.B[3, 0]) / load)
    chunk = max(4, min(_CHUNK, (_CHUNK * 1001) // samples))
    for lo in range(0, idx.size, chunk):
        sl = slice(lo, lo + chunk)
        n = a_cl[sl].shape[0]
        # xi_a = [xi, r, d, d_prev]: d from the disturbance's first sample on, d_prev its
        # value a sample earlier (what the accelerometer sees at t_k)
        big = np.zeros((n, size + 3, size + 3))
        big[:, :size, :size] = a_cl[sl]
        big[:, :size, size] = b_r[sl]
        big[:, :size, size + 1] = b_d[sl]
        big[:, :size, size + 2] = b_dp[sl]
        big[:, size, size] = big[:, size + 1, size + 1] = 1.0
        big[:, size + 2, size + 1] = 1.0
        x0 = np.zeros((n, size + 3, 3))
        x0[:, :size, 0] = xi_tilt      # released at rest at TILT (readiness.tilt_start)
        x0[:, size, 1] = 1.0           # unit set-point [rad]
        x0[:, size + 1, 2] = 1.0       # unit disturbance [V]
        c_out = np.zeros((n, 4, size + 3))
        c_out[:, 0, :size] = c_u[sl]   # u = c_u xi + ff r + d_u d_prev
        c_out[:, 0, size] = ffv[sl]
        c_out[:, 0, size + 2] = d_u[sl]
        c_out[:, 1, :4] = c_x          # plant-state part of the ground force / load
        c_out[:, 2, 1] = 1.0           # theta
        c_out[:, 3, 0] = 1.0           # gamma
        # per case (n, samples, outputs): tilt (u, a, theta), unit set-point (u, a, gamma),
        # unit disturbance (u, a)
        tilt, unit, unit_d = lb.case_outputs(big, c_out, x0, samples,
                                             ([0, 1, 2], [0, 1, 3], [0, 1]))
        # the ramped step: sum_j dr_j y_1[k - j], a sliding sum of the unit step's response
        # (the ramp's increments dr_j: inc at first .. first + n_full - 1, rest after them)
        m_s = samples - first
        part = unit[:, :m_s]
        ramped = rest * part if n_full == 0 else inc * np.cumsum(part, axis=1)
        if 0 < n_full < m_s:
            ramped[:, n_full:] -= ramped[:, :m_s - n_full].copy()
            ramped[:, n_full:] += rest * part[:, :m_s - n_full]
        step = np.zeros_like(unit)
        step[:, first:] = ramped
        m_d = samples - k_dist  # the disturbance from its first sample on
        cases = ((tilt[:, :, 0], tilt[:, :, 1], 0.0), (step[:, :, 0], step[:, :, 1], 0.0),
                 (DISTURBANCE * unit_d[:, :m_d, 0], DISTURBANCE * unit_d[:, :m_d, 1],
                  DISTURBANCE))
        rows = idx[sl]
        peaks = [_peaks(u, a, level, lag, c_v, whole) for u, a, level in cases]
        for name, (v, _) in zip(("tilt", "step", "disturbance"), peaks, strict=True):
            out[f"peak_voltage_{name}"][rows] = v
        out["peak_voltage"][rows] = np.max([v for v, _ in peaks], axis=0)
        out["traction"][rows] = np.max([f for _, f in peaks], axis=0)
        out["settling_time_tilt"][rows] = _settling(t, tilt[:, :, 2], 0.0, SETTLE_BAND * TILT)
        pos = r_w * step[:, :, 2]
        out["settling_time"][rows] = _settling(t, pos, STEP, SETTLE_BAND * STEP)
        rel = pos / STEP
        above = rel >= 0.9
        i90 = np.argmax(above, axis=1)
        i10 = np.argmax(rel >= 0.1, axis=1)
        out["rise_time"][rows] = np.where(above[np.arange(n), i90], t[i90] - t[i10], np.nan)
        out["overshoot"][rows] = np.maximum(0.0, rel.max(axis=1) - 1.0) * 100.0


def _settling(t: np.ndarray, y: np.ndarray, target: float, band: float) -> np.ndarray:
    """2 % settling times (N,) of ``y`` (N, samples), as ``readiness._settling``: the time
    after the last sample outside the band, 0 when never outside, NaN when the last is."""
    outside = np.abs(y - target) > band
    samples = t.size
    last = samples - 1 - np.argmax(outside[:, ::-1], axis=1)
    any_out = outside.any(axis=1)
    settle = np.where(any_out, t[np.minimum(last + 1, samples - 1)], 0.0)
    return np.where(any_out & (last == samples - 1), np.nan, settle)


# --------------------------------------------------------------------------- output
def _num(v: float) -> float | None:
    v = float(v)
    return v + 0.0 if math.isfinite(v) else None


_INT_COLUMNS = ("index", "order", "stable_implemented", "pareto")


def _fmt(v: float, spec: str) -> str:
    return "-" if not math.isfinite(v) else format(v, spec)


# --------------------------------------------------------------------------- back to a design
def load_sweep_row(path, row: int) -> dict[str, float]:
    """The swept and fixed settings of the design whose ``index`` column is ``row``, from a
    sweep's CSV (``-o``) or JSON.

    Returns ``r, qi, q_gamma, q_theta, q_gamma_dot, q_theta_dot, fc, order, ts``: finite
    numbers (``order`` and ``index`` integers, never coerced), in the ranges a sweep accepts.

    Raises
    ------
    OptionError
        ``--from-sweep``/``--row``: unreadable file, not a sweep (nested deeper than
        :data:`~balbot_cli.fileio.MAX_NESTING`, an over-long CSV cell, a field of the wrong
        type), no design with that index.
    """
    from ..fileio import MAX_NESTING, check_nesting, read_input, short_path

    label = short_path(str(path))

    def bad(why: str) -> OptionError:
        return OptionError("--from-sweep", f"{label}: {why}")

    raw = read_input(path, fail=bad, expected="a `balbot sweep` CSV or JSON file").data
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise bad(f"not a sweep file ({exc})") from None
    rows: list
    if text.lstrip().startswith("{"):
        check_nesting(text, syntax="json", fail=bad, limit=MAX_NESTING)
        try:
            data = json.loads(text)
        except (json.JSONDecodeError, RecursionError) as exc:
            raise bad(f"not a sweep file ({exc})") from None
        if not isinstance(data, dict) or data.get("kind") != "balbot-sweep":
            raise bad("not a `balbot sweep --json` output")
        designs = data.get("designs")
        if not isinstance(designs, list) or not all(isinstance(d, dict) for d in designs):
            raise bad("`designs` must be a list of tables (not a `balbot sweep --json`"
                      " output)")
        rows = designs
        read = _json_field
    else:
        reader = csv.reader(io.StringIO(text))
        try:
            header = [h.split(" [", 1)[0] for h in next(reader)]
            rows = [dict(zip(header, r, strict=False)) for r in reader]
        except StopIteration:
            raise bad("empty file") from None
        except csv.Error as exc:  # a cell over the csv module's 128 kB, a NUL byte, ...
            raise bad(f"not a `balbot sweep -o FILE.csv` output ({exc})") from None
        if any(k not in header for k in (*GRID_KEYS, "index")):
            raise bad(f"not a `balbot sweep -o FILE.csv` output (columns index,"
                      f" {', '.join(GRID_KEYS)} expected)")
        read = _csv_field
    found = [d for d in rows if _index_of(d, read, bad) == row]
    if not found:
        indices = [_index_of(d, read, bad) for d in rows]
        have = (f"{min(indices)}..{max(indices)}" if indices and len(indices) == 1 +
                max(indices) - min(indices) else f"{len(indices)} indices")
        raise OptionError("--row", f"expected a design index"
                          f" {have if indices else '(none: the file has no designs)'}, got"
                          f" {row} (the sweep's `index` column)")
    if len(found) > 1:
        raise bad(f"index {row} appears {len(found)} times (not a `balbot sweep` output)")
    values = {k: read(found[0], k, GRID_KEYS[k][2], bad, row) for k in GRID_KEYS}
    try:
        _check_values({k: (v,) for k, v in values.items()})
    except OptionError as exc:
        raise bad(f"design {row}: {exc}") from None
    return values


def _index_of(d: dict, read, bad) -> int:
    return read(d, "index", True, bad, None)


def _where(key: str, row: int | None) -> str:
    return f"`{key}`" if row is None else f"design {row}: `{key}`"


def _json_field(d: dict, key: str, integer: bool, bad, row: int | None):
    """A JSON field: an int (``integer``; not a bool, not a float) or a finite number."""
    v = d.get(key)
    if integer:
        if isinstance(v, bool) or not isinstance(v, int):
            raise bad(f"{_where(key, row)} must be an integer, got {_short(v)}")
        if abs(v) > 10**15:
            raise bad(f"{_where(key, row)} must be an integer of at most 15 digits,"
                      f" got {_short(v)}")
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise bad(f"{_where(key, row)} must be a number, got {_short(v)}")
    try:
        out = float(v)
    except OverflowError:
        out = math.inf
    if not math.isfinite(out):
        raise bad(f"{_where(key, row)} must be a finite number, got {_short(v)}")
    return out


def _csv_field(d: dict, key: str, integer: bool, bad, row: int | None):
    """A CSV cell: an integer written as one (``integer``) or a finite number."""
    import re

    v = d.get(key)
    if not isinstance(v, str):
        raise bad(f"{_where(key, row)} is missing")
    text = v.strip()
    if integer:
        if not re.fullmatch(r"[+-]?[0-9]{1,15}", text):
            raise bad(f"{_where(key, row)} must be an integer, got {_short(text)}")
        return int(text)
    if len(text) > 40 or not re.fullmatch(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)"
                                          r"(?:[eE][+-]?[0-9]+)?", text):
        raise bad(f"{_where(key, row)} must be a finite number, got {_short(text)}")
    out = float(text)
    if not math.isfinite(out):
        raise bad(f"{_where(key, row)} must be a finite number, got {_short(text)}")
    return out


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."
