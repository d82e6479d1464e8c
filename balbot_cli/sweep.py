"""Design sweeps: grids of weights and estimator settings -> batched designs -> metrics -> Pareto.

A grid is a comma list (``"100,500,2000"``) or ``START:STOP:COUNT[:log]`` (COUNT points,
ends included, uniform or geometric).  Keys not swept keep the parameter file's defaults.
Every design gets (all in SI units, see :data:`COLUMNS`): ``K``, ``Ki``, the ideal
closed-loop poles (largest ``|z|``, slowest time constant), ideal and implemented margins,
the implemented verdict (:func:`balbot_cli.loop.verdict`'s ``stable``), and step metrics of
the linear implemented loop (plant + estimator + integrator): a 0.1 m position step (rise
time 10-90 %, overshoot, 2 % settling time, peak voltage) and a 5 deg tilt recovery (peak
voltage).  The Pareto front is over (settling time, step peak voltage, -implemented phase
margin), all minimized, among the designs stable as implemented that settle.

The numerics are :mod:`balbot_cli.lqr_batch`: a Python loop runs over the distinct sample
times and filters, never over designs.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .errors import OptionError

__all__ = ["GRID_KEYS", "COLUMNS", "MAX_DESIGNS", "parse_grid", "Sweep", "SweepResult",
           "run_sweep", "pareto_front", "pareto_brute_force", "sweep_to_dict", "sweep_to_csv",
           "render_front", "plot_front", "load_sweep_row", "STEP_M", "TILT_DEG", "HORIZON_S"]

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
STEP_M = 0.1        # position step [m]
TILT_DEG = 5.0      # initial tilt of the recovery [deg]
HORIZON_S = 10.0    # simulated horizon of both responses [s]
_CHUNK = 64         # designs per step-simulation batch (cache-sized)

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
    ("rise_time", "s"), ("overshoot", "%"), ("settling_time", "s"),
    ("peak_voltage_step", "V"), ("peak_voltage_tilt", "V"), ("pareto", "-"),
)


# --------------------------------------------------------------------------- grids
def parse_grid(option: str, text: str, *, integer: bool = False) -> tuple[float, ...]:
    """Values of one grid option: ``a,b,c`` or ``START:STOP:COUNT[:log]``.

    Raises
    ------
    OptionError
        Naming ``option``: not numbers, COUNT not an integer >= 1, a log grid with a
        bound <= 0, non-integers for an integer option.
    """
    accepted = "a comma list of numbers or START:STOP:COUNT[:log]"
    text = str(text).strip()
    if ":" in text:
        parts = [p.strip() for p in text.split(":")]
        if len(parts) not in (3, 4) or (len(parts) == 4 and parts[3] != "log"):
            raise OptionError(option, f"expected {accepted}, got {text!r}")
        try:
            start, stop = float(parts[0]), float(parts[1])
        except ValueError:
            raise OptionError(option, f"expected numbers for START:STOP, got {text!r}") from None
        try:
            count = int(parts[2])
        except ValueError:
            raise OptionError(option, f"COUNT must be an integer >= 1, got {parts[2]!r}") from None
        if count <= 0:
            raise OptionError(option, f"COUNT must be an integer >= 1, got {count}")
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
            out = [float(p) for p in text.split(",")]
        except ValueError:
            raise OptionError(option, f"expected {accepted}, got {text!r}") from None
        if not all(math.isfinite(v) for v in out):
            raise OptionError(option, f"expected finite numbers, got {text!r}")
    if integer:
        if not all(v == int(v) for v in out):
            raise OptionError(option, f"expected integers, got {text!r}")
        out = [int(v) for v in out]
    return tuple(out)


@dataclass(frozen=True)
class Sweep:
    """The grid: swept keys -> values (other keys take the parameter file's defaults)."""

    grids: dict[str, tuple[float, ...]] = field(default_factory=dict)

    @property
    def size(self) -> int:
        return math.prod(len(v) for v in self.grids.values())


@dataclass(frozen=True, eq=False)
class SweepResult:
    """Per-design ``columns`` (name -> array (N,)), the swept ``grids``, the ``defaults``
    of the unswept keys, the ``pareto`` indices, the parameter file's own design
    (``baseline``: column name -> value) and the warnings the filters raised."""

    grids: dict[str, tuple[float, ...]]
    defaults: dict[str, float]
    columns: dict[str, np.ndarray]
    pareto: np.ndarray
    baseline: dict[str, float]
    robot: str
    params_sha256: str
    warnings: tuple[str, ...] = ()

    @property
    def size(self) -> int:
        return int(self.columns["index"].size)


@dataclass(frozen=True, eq=False)
class SweepBase:
    """What a sweep reads from a validated parameter file, as plain data (no pydantic): the
    linear model, the defaults of every grid key and the estimator settings.  The CLI caches
    it (``cli_common.load_sweep_base_arg``), so a sweep of a cached file imports no schema.
    ``warnings``: the file's plausibility messages, issued again on a cache hit."""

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
    warnings: tuple[str, ...] = ()

    def window_samples(self, ts: float) -> int:
        """The real derivative's ``N_w`` at ``ts`` (``paramfile.window_samples``)."""
        from .paramfile import window_samples

        return window_samples(self.velocity_window, ts)

    def tilt_filter(self, order: int, fc: float, ts: float):
        """The complementary tilt filter of ``order`` at ``fc``, ``ts`` with the file's method,
        refused when unstable (as ``pipeline.build_filter`` for a controller)."""
        from .errors import ParameterError
        from .estimators import design_complementary, unstable_filter_message

        tilt = design_complementary(order=order, Ts=ts, fc=fc, Tc=None, method=self.method)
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
        return cls(**d)


def sweep_base(params) -> SweepBase:
    """The :class:`SweepBase` of a validated :class:`~balbot_cli.params.ParamsFile`."""
    from .params import plausibility
    from .pipeline import build_model

    model = build_model(params)
    robot, plant = params.robot, model.plant
    return SweepBase(robot=robot.name, source=params.source, params_sha256=params.sha256,
                     defaults=_defaults(params), A=np.array(model.linear.A, dtype=float),
                     B=np.array(model.linear.B, dtype=float), gravity=float(plant.g),
                     wheel_radius=float(plant.r), imu_height=float(robot.imu.position[2]),
                     method=str(robot.estimator.method),
                     velocity_window=robot.estimator.velocity_window,
                     warnings=tuple(plausibility(robot)))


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
    good = cols["stable_implemented"] > 0
    f = np.column_stack([cols["settling_time"], cols["peak_voltage_step"],
                         -cols["phase_margin_implemented"]])
    f[~good] = np.nan
    return f


# --------------------------------------------------------------------------- the sweep
def _defaults(params) -> dict[str, float]:
    from .design import bryson_weights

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
            if key in ("qi", "q_gamma", "q_theta", "q_gamma_dot", "q_theta_dot") and v < 0:
                raise OptionError(option, f"expected values >= 0, got {v:g}")
            if key == "ts" and not 0 < v <= MAX_TS:
                raise OptionError(option, f"expected sample times 0 < Ts <= {MAX_TS:g} s,"
                                  f" got {v:g}")
            if key == "order" and v not in (1, 2, 3):
                raise OptionError(option, f"expected filter orders 1, 2 or 3, got {v:g}")
            if key == "fc" and not v > 0:
                raise OptionError(option, f"expected crossover frequencies > 0 Hz, got {v:g}")


def run_sweep(params, sweep: Sweep, *, allow_large: bool = False,
              progress: Callable[[int, int], None] | None = None) -> SweepResult:
    """Design, analyse and rank every point of ``sweep`` (see the module docstring).

    ``progress(done, total)`` is called as designs are finished.  Designs whose Riccati
    equation has no stabilizing solution get NaN metrics and are not stable.

    Raises
    ------
    OptionError
        A grid value out of range, or more than :data:`MAX_DESIGNS` designs without
        ``allow_large``.
    """
    from . import lqr_batch as lb
    from .design import augment, feedforward
    from .discretize import Discrete

    base = params if isinstance(params, SweepBase) else sweep_base(params)
    grids = {k: tuple(v) for k, v in sweep.grids.items()}
    _check_values(grids)
    if sweep.size > MAX_DESIGNS and not allow_large:
        raise OptionError("--yes", f"the grid has {sweep.size:,} designs (> {MAX_DESIGNS:,});"
                          " give --yes to run it anyway")
    defaults = base.defaults
    keys = list(GRID_KEYS)
    axes = [grids.get(k, (defaults[k],)) for k in keys]
    table = np.array(list(itertools.product(*axes)), dtype=float).reshape(-1, len(keys))
    # the parameter file's own design goes last, through the same path
    table = np.vstack([table, [defaults[k] for k in keys]])
    col = {k: table[:, i] for i, k in enumerate(keys)}
    n_all = table.shape[0]
    A, B = base.A, base.B
    h = np.array([[1.0, 0.0, 0.0, 0.0]])

    out = {name: np.full(n_all, np.nan) for name, _ in COLUMNS}
    out["index"] = np.arange(n_all, dtype=float)
    for k in keys:
        out[k] = col[k].copy()
    caught: list[str] = []
    done = 0
    all_ts = np.array(sorted(set(col["ts"].tolist())))  # (np.unique imports numpy.ma)
    phis, gammas = lb.zoh(A, B, all_ts)  # one batched expm for every distinct Ts
    for j_ts, ts in enumerate(all_ts):
        sel = np.flatnonzero(col["ts"] == ts)
        d = Discrete(Phi=phis[j_ts], Gamma=gammas[j_ts], Ts=float(ts))
        nx, nu = feedforward(d.Phi, d.Gamma, h)
        phi_e, gamma_e = augment(d.Phi, d.Gamma, h)
        q_e = np.zeros((sel.size, 5, 5))
        for i, k in enumerate(("qi", "q_gamma", "q_theta", "q_gamma_dot", "q_theta_dot")):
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
            m = lb.margins(lq.poles[good], ol, ts, w,
                           lb.loop_grid(phi_e, gamma_e, lq.K[good][:, 0, :], w))
            out["gain_min"][g_idx], out["gain_max"][g_idx] = m.gain_min, m.gain_max
            out["phase_margin"][g_idx], out["disk_alpha"][g_idx] = m.phase_deg, m.disk_alpha
        n_w = base.window_samples(float(ts))
        ff = nu + ke[:, 1:] @ nx  # u = -K_L xi + (Nu + K Nx) r
        for order in sorted(set(col["order"][sel].tolist())):
            for fc in sorted(set(col["fc"][sel].tolist())):
                sub_mask = good & (col["order"][sel] == order) & (col["fc"][sel] == fc)
                if not sub_mask.any():
                    continue
                tilt = base.tilt_filter(int(order), float(fc), float(ts))
                caught.extend(tilt.warnings)
                basis = lb.implemented_basis(d.Phi, d.Gamma, float(ts), tilt, n_w,
                                             integral=True, A=A, B=B,
                                             imu_height=base.imu_height,
                                             gravity=base.gravity,
                                             wheel_radius=base.wheel_radius)
                idx = sel[sub_mask]
                kl = lb.implemented_gains(basis, ke[sub_mask])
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
                    m = lb.margins(cl[stable], ol, ts, w,
                                   lb.loop_grid(basis.Phi, basis.Gamma,
                                                ke[sub_mask][stable], w, basis.M))
                    out["gain_min_implemented"][s_idx] = m.gain_min
                    out["gain_max_implemented"][s_idx] = m.gain_max
                    out["phase_margin_implemented"][s_idx] = m.phase_deg
                    out["disk_alpha_implemented"][s_idx] = m.disk_alpha
                    _step_metrics(out, s_idx, a_cl[stable], kl[stable], basis,
                                  ff[sub_mask][stable], float(ts), base.wheel_radius)
                done += idx.size
                if progress is not None:
                    progress(min(done, n_all), n_all)
        if not good.all():
            done += int((~good).sum())
            if progress is not None:
                progress(min(done, n_all), n_all)
    out["stable_implemented"] = np.where(np.isnan(out["stable_implemented"]), 0.0,
                                         out["stable_implemented"])
    grid_cols = {k: v[:-1] for k, v in out.items()}
    pareto = pareto_front(_objectives(grid_cols))
    grid_cols["pareto"] = np.zeros(n_all - 1)
    grid_cols["pareto"][pareto] = 1.0
    baseline = {k: float(v[-1]) for k, v in out.items()}
    baseline["pareto"] = math.nan
    return SweepResult(grids=grids, defaults={k: defaults[k] for k in keys if k not in grids},
                       columns=grid_cols, pareto=pareto, baseline=baseline,
                       robot=base.robot, params_sha256=base.params_sha256,
                       warnings=tuple(dict.fromkeys(caught)))


def _step_metrics(out, idx, a_cl, kl, basis, ff, ts: float, wheel_radius: float) -> None:
    """Position step and tilt recovery of the linear implemented loop, in chunks."""
    from . import lqr_batch as lb

    size = a_cl.shape[-1]
    labels = basis.labels
    i_ta, i_ht0 = labels.index("theta_acc_prev"), labels.index("theta_hat[k-1]")
    n_w = sum(1 for s in labels if s.startswith("theta_hat["))
    i_xi = labels.index("x_I")
    samples = int(math.ceil(HORIZON_S / ts)) + 1
    t = np.arange(samples) * ts
    target = STEP_M
    r_ref = STEP_M / wheel_radius
    theta0 = math.radians(TILT_DEG)
    for lo in range(0, idx.size, _CHUNK):
        sl = slice(lo, lo + _CHUNK)
        n = a_cl[sl].shape[0]
        # augmented with the constant set-point r: xi_a = [xi, r]
        big = np.zeros((n, size + 1, size + 1))
        big[:, :size, :size] = a_cl[sl]
        b_r = basis.Gamma[:, 0][None, :] * ff[sl][:, None]
        b_r[:, i_xi] -= 1.0  # x_I += gamma_hat - r
        big[:, :size, size] = b_r
        big[:, size, size] = 1.0
        x0 = np.zeros((n, size + 1, 2))
        x0[:, size, 0] = r_ref  # position step
        # tilt recovery: at rest at theta0, the estimator settled on it (accelerometer's
        # previous reading theta0, theta_hat history theta0, gamma_hat = gamma - theta +
        # theta_hat = 0), integrator and held voltage 0
        x0[:, 1, 1] = theta0
        x0[:, i_ta, 1] = theta0
        x0[:, i_ht0:i_ht0 + n_w, 1] = theta0
        c_out = np.zeros((n, 2, size + 1))
        c_out[:, 0, 0] = wheel_radius  # position r gamma
        c_out[:, 1, :size] = -kl[sl][:, 0, :]  # u = -K_L xi + ff r
        c_out[:, 1, size] = ff[sl]
        ys = lb.output_responses(big, c_out, x0, samples)  # (n, 2 outputs, 2 cases, samples)
        u = ys[:, 1]
        y = ys[:, 0, 0, :]
        rel = y / target
        i10 = np.argmax(rel >= 0.1, axis=1)
        i90 = np.argmax(rel >= 0.9, axis=1)
        has90 = np.any(rel >= 0.9, axis=1)
        rows = idx[sl]
        out["rise_time"][rows] = np.where(has90, t[i90] - t[i10], np.nan)
        out["overshoot"][rows] = np.maximum(0.0, rel.max(axis=1) - 1.0) * 100.0
        outside = np.abs(y - target) > 0.02 * abs(target)
        last = samples - 1 - np.argmax(outside[:, ::-1], axis=1)
        any_out = outside.any(axis=1)
        settle = np.where(any_out, t[np.minimum(last + 1, samples - 1)], t[0])
        out["settling_time"][rows] = np.where(any_out & (last == samples - 1), np.nan, settle)
        out["peak_voltage_step"][rows] = np.abs(u[:, 0, :]).max(axis=1)
        out["peak_voltage_tilt"][rows] = np.abs(u[:, 1, :]).max(axis=1)


# --------------------------------------------------------------------------- output
def _num(v: float) -> float | None:
    v = float(v)
    return v + 0.0 if math.isfinite(v) else None


def sweep_to_dict(result: SweepResult) -> dict:
    """One JSON object: ``grid``, ``defaults``, ``designs`` (list of dicts, SI units;
    ``null`` for NaN/inf), ``pareto`` (indices), ``baseline`` (the parameter file's design),
    ``units``, ``robot``, ``params_sha256``."""
    names = [n for n, _ in COLUMNS]
    cols = result.columns
    designs = []
    for i in range(result.size):
        row = {n: _num(cols[n][i]) for n in names}
        row["index"] = i
        row["order"] = int(cols["order"][i])
        row["stable_implemented"] = bool(cols["stable_implemented"][i])
        row["pareto"] = bool(cols["pareto"][i])
        designs.append(row)
    base = {n: _num(result.baseline[n]) for n in names if n not in ("index", "pareto")}
    base["order"] = int(result.baseline["order"])
    base["stable_implemented"] = bool(result.baseline["stable_implemented"])
    return {"kind": "balbot-sweep", "robot": result.robot, "params_sha256": result.params_sha256,
            "grid": {k: list(v) for k, v in result.grids.items()}, "defaults": result.defaults,
            "units": dict(COLUMNS), "step": {"position_m": STEP_M, "tilt_deg": TILT_DEG,
                                             "horizon_s": HORIZON_S},
            "designs": designs, "pareto": [int(i) for i in result.pareto], "baseline": base}


_INT_COLUMNS = ("index", "order", "stable_implemented", "pareto")


def _csv_column(name: str, values: np.ndarray) -> list[str]:
    if name in _INT_COLUMNS:
        return [str(v) for v in values.astype(int).tolist()]
    if values.size == 0:
        return []
    # repr of the whole list at once (each float's shortest round-trip repr, as repr(v)),
    # 5x faster than one repr per value; + 0.0: no "-0.0"; NaN is an empty cell
    return ["" if v == "nan" else v for v in repr((values + 0.0).tolist())[1:-1].split(", ")]


def sweep_to_csv(result: SweepResult) -> str:
    """One row per design; the header names each column with its unit, ``name [unit]``.
    Empty cells are NaN (not computed: the design is unstable or never settles)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([f"{n} [{u}]" for n, u in COLUMNS])
    cols = [_csv_column(n, result.columns[n]) for n, _ in COLUMNS]
    w.writerows(zip(*cols, strict=True))
    return buf.getvalue()


def _fmt(v: float, spec: str) -> str:
    return "-" if not math.isfinite(v) else format(v, spec)


def render_front(result: SweepResult, limit: int = 20) -> str:
    """A short text table of the Pareto front (sorted by settling time) and the baseline."""
    from .textfmt import heading, table

    cols = result.columns
    swept = list(result.grids)
    head = ["#", *swept, "settle [s]", "peak V", "PM impl [deg]", "rise [s]", "OS [%]",
            "tilt V"]

    def row(get, label):
        return [label, *(_fmt(get(k), ".4g") for k in swept), _fmt(get("settling_time"), ".3f"),
                _fmt(get("peak_voltage_step"), ".3f"), _fmt(get("phase_margin_implemented"), ".2f"),
                _fmt(get("rise_time"), ".3f"), _fmt(get("overshoot"), ".2f"),
                _fmt(get("peak_voltage_tilt"), ".3f")]

    order = sorted(result.pareto, key=lambda i: (cols["settling_time"][i], i))
    rows = [row(lambda k, i=i: float(cols[k][i]), str(i)) for i in order[:limit]]
    rows.append(row(lambda k: result.baseline[k], "file"))
    n_stable = int(cols["stable_implemented"].sum())
    lines = [heading(f"Pareto front: {len(result.pareto)} of {result.size} designs"
                     f" ({n_stable} stable as implemented)"),
             table(head, rows, align="r" * len(head))]
    if len(order) > limit:
        lines.append(f"({len(order) - limit} more on the front: see --json or -o FILE.csv)")
    lines.append("objectives: 2 % settling time and peak voltage of a 0.1 m step, and the"
                 " implemented phase margin; 'file' is the parameter file's design")
    fixed = ", ".join(f"{k} = {v:.6g}" for k, v in result.defaults.items())
    lines.append(f"not swept: {fixed}")
    return "\n".join(lines) + "\n"


def plot_front(result: SweepResult, fmt: str = "svg") -> bytes:
    """SVG (or ``fmt``, e.g. ``"png"``): settling time vs peak voltage of every stable
    design, coloured by the implemented phase margin, the front drawn over it and the
    parameter file's design marked."""
    from matplotlib import rc_context
    from matplotlib.figure import Figure

    from . import __version__

    cols = result.columns
    ok = (cols["stable_implemented"] > 0) & np.isfinite(cols["settling_time"])
    rc = {"svg.hashsalt": "balbot", "svg.fonttype": "path", "font.size": 10.0, "axes.grid": True,
          "grid.alpha": 0.35}
    with rc_context(rc):
        fig = Figure(figsize=(7.5, 5.2))
        ax = fig.add_subplot(1, 1, 1)
        sc = ax.scatter(cols["settling_time"][ok], cols["peak_voltage_step"][ok], s=12,
                        c=cols["phase_margin_implemented"][ok], cmap="viridis",
                        label=f"stable, settled in {HORIZON_S:g} s ({int(ok.sum())})")
        fig.colorbar(sc, ax=ax, label="implemented phase margin [deg]")
        p = result.pareto[np.argsort(cols["settling_time"][result.pareto], kind="stable")]
        ax.plot(cols["settling_time"][p], cols["peak_voltage_step"][p], "o", mfc="none",
                mec="tab:red", ms=8, mew=1.4, label=f"Pareto front ({p.size})")
        b = result.baseline
        if math.isfinite(b["settling_time"]):
            ax.plot([b["settling_time"]], [b["peak_voltage_step"]], "*", color="black", ms=14,
                    label="parameter file's design")
        ax.set_xlabel("settling time (2 %) of a 0.1 m step [s]")
        ax.set_ylabel("peak voltage of the step [V]")
        swept = ", ".join(f"{k} ({len(v)})" for k, v in result.grids.items()) or "nothing"
        ax.set_title(f"{result.robot}: {result.size} designs, swept {swept}")
        ax.legend(loc="upper right")
        fig.text(0.01, 0.01, "Linear loop as implemented (plant + tilt and velocity estimators"
                 " + integrator), no saturation. Front: non-dominated in (settling time, peak"
                 " voltage, implemented phase margin).", fontsize=7.5, wrap=True)
        fig.subplots_adjust(bottom=0.16)
        buf = io.BytesIO()
        meta = {"Date": None, "Creator": f"balbot {__version__}"} if fmt == "svg" else None
        fig.savefig(buf, format=fmt, metadata=meta)
    return buf.getvalue()


# --------------------------------------------------------------------------- back to a design
def load_sweep_row(path, row: int) -> dict[str, float]:
    """The swept and fixed settings of design ``row`` of a sweep's CSV (``-o``) or JSON.

    Returns ``r, qi, q_gamma, q_theta, q_gamma_dot, q_theta_dot, fc, order, ts``.

    Raises
    ------
    OptionError
        ``--from-sweep``/``--row``: unreadable file, not a sweep, no such row.
    """
    from .fileio import read_input

    label = str(path)
    raw = read_input(path, fail=lambda why: OptionError("--from-sweep", f"{label}: {why}"),
                     expected="a `balbot sweep` CSV or JSON file").data
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise OptionError("--from-sweep", f"{label}: not a sweep file ({exc})") from None
    rows: list[dict]
    if text.lstrip().startswith("{"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise OptionError("--from-sweep", f"{label}: not a sweep file ({exc})") from None
        if not isinstance(data, dict) or data.get("kind") != "balbot-sweep":
            raise OptionError("--from-sweep", f"{label}: not a `balbot sweep --json` output")
        rows = data.get("designs", [])
    else:
        reader = csv.reader(io.StringIO(text))
        try:
            header = [h.split(" [", 1)[0] for h in next(reader)]
        except StopIteration:
            raise OptionError("--from-sweep", f"{label}: empty file") from None
        if any(k not in header for k in GRID_KEYS):
            raise OptionError("--from-sweep", f"{label}: not a `balbot sweep -o FILE.csv` output"
                              f" (columns {', '.join(GRID_KEYS)} expected)")
        rows = [dict(zip(header, r, strict=False)) for r in reader]
    if not 0 <= row < len(rows):
        raise OptionError("--row", f"expected a design index 0..{len(rows) - 1}, got {row}")
    try:
        return {k: (int(float(rows[row][k])) if GRID_KEYS[k][2] else float(rows[row][k]))
                for k in GRID_KEYS}
    except (KeyError, TypeError, ValueError) as exc:
        raise OptionError("--from-sweep", f"{label}: row {row} is incomplete ({exc!r})") from None
