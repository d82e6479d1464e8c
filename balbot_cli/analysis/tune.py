"""The numbers of ``balbot tune``'s page: a design sweep and every design's curves.

:func:`tune_space` runs one :func:`balbot_cli.design.sweep.run_sweep` over the page's grid
(the default grid around the parameter file's own values, :func:`default_grid`, with the
keys given) and :func:`tune_curves` computes, batched per (Ts, filter order, fc), each
design's curves from the sweep's K and Ki columns, on the same implemented loop the sweep
builds (:func:`balbot_cli.design.loop.implemented_basis`,
:func:`balbot_cli.design.readiness.loop_inputs`, :func:`balbot_cli.design.batch.loop_grid`):
the 0.1 m position step ramped as the firmware ramps it, the 5 deg tilt recovery (with the
commanded voltage), the loop broken at the plant input, the closed-loop poles.  Nothing is
interpolated: the page (:mod:`balbot_cli.render.tune`) shows one row of these arrays per
slider position.  Nothing here renders, prints or writes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import OptionError

__all__ = ["TRACE_POINTS", "BODE_POINTS", "MAX_DESIGNS", "DEFAULT_FACTORS", "DEFAULT_ORDERS",
           "TuneCurves", "TuneSpace", "tune_curves", "tune_space", "default_grid"]

#: Samples kept of each time response (every k-th sample of the 10 s scenarios).
TRACE_POINTS = 201
#: Frequencies of the loop Bode and Nyquist plots (log spaced up to the Nyquist frequency).
BODE_POINTS = 90
#: Designs a page holds at most (about 5 kB each: under 10 MB with Bokeh's 1.7 MB).
MAX_DESIGNS = 1500

#: Default grid: factors of the parameter file's own value per key (``order``: values).
DEFAULT_FACTORS: dict[str, tuple[float, ...]] = {
    "r": (0.1, 0.316, 1.0, 3.16, 10.0),
    "qi": (0.1, 1.0, 10.0),
    "q_gamma": (0.1, 1.0, 10.0),
    "q_theta": (0.1, 1.0, 10.0),
    "fc": (0.5, 0.794, 1.26, 2.0),
}
DEFAULT_ORDERS = (1, 2)


def default_grid(defaults: Mapping[str, float]) -> dict[str, tuple[float, ...]]:
    """The default grid around the file's ``defaults`` (:data:`DEFAULT_FACTORS`, 4
    significant digits; a key whose default is 0 stays 0) and filter orders 1 and 2:
    1,080 designs, R, q_I, q_γ, q_θ and fc on log grids."""
    out: dict[str, tuple[float, ...]] = {}
    for key, factors in DEFAULT_FACTORS.items():
        v = float(defaults[key])
        out[key] = tuple(float(f"{v * f:.4g}") for f in factors) if v > 0 else (v,)
    out["order"] = tuple(float(o) for o in DEFAULT_ORDERS)
    return out


@dataclass(frozen=True, eq=False)
class TuneCurves:
    """The curves of every design of a sweep (rows in the sweep's order; NaN where the
    LQR has no stabilizing solution, and the time responses NaN where the implemented loop
    is unstable).  ``times`` [s] (T, P), one row per distinct Ts: ``t_of`` (N,) indexes it;
    ``step_pos`` [m], ``step_u`` [V], ``tilt_theta`` [deg], ``tilt_u`` [V] (N, P); ``f``
    [Hz] (N, W) and the loop ``L(e^{j 2 pi f Ts})`` broken at the plant input as
    implemented: ``mag`` [dB], ``phase`` [deg] (N, W, unwrapped along f, the first in
    (-360, 0]), ``loop`` (N, W) complex; ``poles`` (N, n) complex (z-plane, largest
    ``|z|`` first, NaN padded)."""

    times: np.ndarray
    t_of: np.ndarray
    step_pos: np.ndarray
    step_u: np.ndarray
    tilt_theta: np.ndarray
    tilt_u: np.ndarray
    f: np.ndarray
    mag: np.ndarray
    phase: np.ndarray
    loop: np.ndarray
    poles: np.ndarray


@dataclass(frozen=True, eq=False)
class TuneSpace:
    """What the tuning page shows: the sweep's ``result``
    (:class:`~balbot_cli.design.sweep.SweepResult`) and its ``curves``."""

    result: Any
    curves: TuneCurves


def tune_space(robot, grid: Mapping[str, Any] | None = None, *, latency: float | None = None,
               result=None) -> TuneSpace:
    """The sweep of the tuning page and every design's curves.

    Parameters
    ----------
    robot : ParamsFile or SweepBase
        The validated parameter file, or its :class:`~balbot_cli.design.sweep.SweepBase`.
    grid : mapping, optional
        Swept key -> values (grid text ``"a,b"``, ``"START:STOP:COUNT[:log]"`` or numbers);
        keys not given take :func:`default_grid`; one value fixes a key.
    latency : float, optional
        Time from the sampling instant to the duty taking effect [s]; default the file's.
    result : SweepResult, optional
        The sweep already run (``grid`` is then ignored).

    Raises
    ------
    OptionError
        ``--<key>: ...`` for a bad grid or one of more than :data:`MAX_DESIGNS` designs;
        ``--latency`` out of range.
    ParameterError
        An unstable tilt filter at a grid point, a bad parameter file.
    """
    from ..design.sweep import GRID_KEYS, Sweep, SweepBase, run_sweep, sweep_base

    base = robot if isinstance(robot, SweepBase) else sweep_base(robot)
    if base.estimator_kind == "kalman":
        from ..errors import no_kalman

        raise no_kalman(base.source, "the tuning page", "it tunes the complementary filter's"
                        " crossover")
    if result is None:
        full: dict[str, Any] = dict(default_grid(base.defaults))
        full.update(grid or {})
        values = _grid_values(full)
        sizes = {k: len(v) for k, v in values.items()}
        total = math.prod(sizes.values())
        if total > MAX_DESIGNS:
            widest = max(sizes, key=lambda k: sizes[k])
            raise OptionError(GRID_KEYS[widest][0] if widest in GRID_KEYS else widest,
                              f"the grid has {total:,} designs: a tuning page holds at most"
                              f" {MAX_DESIGNS:,}")
        result = run_sweep(base, Sweep(grids=values), latency=latency)
    return TuneSpace(result=result, curves=tune_curves(base, result))


def _grid_values(grid: Mapping[str, Any]) -> dict[str, tuple[float, ...]]:
    """``grid`` (key -> grid text or numbers) as values, the CLI's flags in errors."""
    from ..design.sweep import GRID_KEYS, parse_grid

    grids = {}
    for key, values in grid.items():
        if key not in GRID_KEYS:
            raise OptionError("grid", f"unknown key {key!r}: expected one of"
                              f" {', '.join(GRID_KEYS)}")
        option = GRID_KEYS[key][0]
        if isinstance(values, str):
            grids[key] = parse_grid(option, values, integer=bool(GRID_KEYS[key][2]))
        else:
            try:
                grids[key] = tuple(float(v) for v in values)
            except (TypeError, ValueError):
                raise OptionError(option, f"expected numbers, got {values!r}") from None
    return grids


def tune_curves(base, result) -> TuneCurves:
    """The curves of every design of ``result`` (a :class:`~balbot_cli.design.sweep.SweepResult`
    of ``base``, a :class:`~balbot_cli.design.sweep.SweepBase`), from its K and Ki columns.

    Per (Ts, order, fc): the implemented basis once, the closed loop
    ``xi[k+1] = A_cl xi + b_r r`` of :func:`~balbot_cli.design.readiness.loop_inputs` for
    every design, its eigenvalues (the poles), and one batched simulation from two initial
    states (the tilt recovery; a unit wheel-angle set-point as a constant state).  The
    ramped step is ``y[k] = sum_j dr_j y_1[k - j]`` over the ramp's increments ``dr`` (a
    sliding sum of the unit response, as the sweep forms it).
    """
    from ..design import batch as lb
    from ..design.discretize import Discrete, zoh_delayed
    from ..design.loop import implemented_basis, implemented_gains
    from ..design.lqr import feedforward
    from ..design.readiness import loop_inputs, tilt_start
    from ..design.scenarios import STEP, T_END, TILT, ramp

    c = result.columns
    n_all = result.size
    ke_all = np.column_stack([c["Ki"], c["K_gamma"], c["K_theta"], c["K_gamma_dot"],
                              c["K_theta_dot"]])
    good_all = np.all(np.isfinite(ke_all), axis=1)
    all_ts = sorted(set(c["ts"].tolist()))
    n_pts = TRACE_POINTS
    times = np.empty((len(all_ts), n_pts))
    t_of = np.zeros(n_all, dtype=int)
    traces = {k: np.full((n_all, n_pts), np.nan) for k in ("sp", "su", "tt", "tu")}
    f_all = np.full((n_all, BODE_POINTS), np.nan)
    loop_all = np.full((n_all, BODE_POINTS), np.nan + 0j)
    pole_lists: list[tuple[np.ndarray, np.ndarray]] = []
    h = np.array([[1.0, 0.0, 0.0, 0.0]])
    A, B, lat = base.A, base.B, result.latency
    phis, gammas = lb.zoh(A, B, np.array(all_ts))
    r_w = base.wheel_radius
    for j_ts, ts in enumerate(all_ts):
        d = Discrete(Phi=phis[j_ts], Gamma=gammas[j_ts], Ts=float(ts))
        nx, nu = feedforward(d.Phi, d.Gamma, h)
        samples = int(math.ceil(T_END / ts)) + 1
        keep = np.linspace(0, samples - 1, n_pts).round().astype(int)
        times[j_ts] = keep * ts
        ref = np.asarray(ramp(STEP, base.setpoint_speed, float(ts), samples)) / r_w
        inc = np.diff(ref, prepend=0.0)
        nyq = 0.5 / ts
        f = np.geomspace(nyq * 1e-3, nyq, BODE_POINTS)
        w = 2.0 * np.pi * f * ts
        n_w = base.window_samples(float(ts))
        delayed = zoh_delayed(A, B, float(ts), lat) if lat else None
        sel_ts = c["ts"] == ts
        t_of[sel_ts] = j_ts
        for order in sorted(set(c["order"][sel_ts].tolist())):
            for fc in sorted(set(c["fc"][sel_ts].tolist())):
                idx = np.flatnonzero(sel_ts & (c["order"] == order) & (c["fc"] == fc)
                                     & good_all)
                if not idx.size:
                    continue
                tilt = base.tilt_filter(int(order), float(fc), float(ts))
                basis = implemented_basis(d.Phi, d.Gamma, float(ts), tilt, n_w, integral=True,
                                          A=A, B=B, imu_height=base.imu_height,
                                          gravity=base.gravity, wheel_radius=r_w,
                                          latency=lat, delayed=delayed)
                ke = ke_all[idx]
                kl = implemented_gains(basis, ke)
                ff = nu + ke[:, 1:] @ nx
                a_cl, b_r, _, _, c_u, ffv, _, _ = loop_inputs(basis.Phi, basis.Gamma, kl,
                                                              basis.labels, ff, d.Gamma)
                cl = np.linalg.eigvals(a_cl)
                pole_lists.append((idx, cl))
                f_all[idx] = f
                loop_all[idx] = lb.loop_grid(basis.Phi, basis.Gamma, ke, w, basis.M)
                stable = np.max(np.abs(cl), axis=1) < 1.0
                s_idx = idx[stable]
                if not s_idx.size:
                    continue
                size = a_cl.shape[-1]
                big = np.zeros((s_idx.size, size + 1, size + 1))
                big[:, :size, :size] = a_cl[stable]
                big[:, :size, size] = b_r[stable]
                big[:, size, size] = 1.0
                x0 = np.zeros((s_idx.size, size + 1, 2))
                x0[:, :size, 0] = tilt_start(basis.labels, TILT, A, wheel_radius=r_w,
                                             imu_height=base.imu_height, gravity=base.gravity,
                                             sensors=base.sensors)
                x0[:, size, 1] = 1.0  # unit wheel-angle set-point [rad]
                c_out = np.zeros((s_idx.size, 3, size + 1))
                c_out[:, 0, :size] = c_u[stable]
                c_out[:, 0, size] = ffv[stable]
                c_out[:, 1, 1] = 1.0  # theta
                c_out[:, 2, 0] = 1.0  # gamma
                tilt_y, unit = lb.case_outputs(big, c_out, x0, samples, ([0, 1], [0, 2]))
                step = _ramped(unit, inc, keep)
                traces["sp"][s_idx] = r_w * step[:, :, 1]
                traces["su"][s_idx] = step[:, :, 0]
                traces["tt"][s_idx] = np.degrees(tilt_y[:, keep, 1])
                traces["tu"][s_idx] = tilt_y[:, keep, 0]
    width = max((cl.shape[1] for _, cl in pole_lists), default=0)
    poles = np.full((n_all, width), np.nan + 0j)
    for idx, cl in pole_lists:
        order_ = np.argsort(-np.abs(cl), axis=1, kind="stable")
        poles[idx, :cl.shape[1]] = np.take_along_axis(cl, order_, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        mag = 20.0 * np.log10(np.abs(loop_all))
        phase = np.degrees(np.unwrap(np.angle(-loop_all), axis=1)) - 180.0
    return TuneCurves(times=times, t_of=t_of, step_pos=traces["sp"], step_u=traces["su"],
                      tilt_theta=traces["tt"], tilt_u=traces["tu"], f=f_all, mag=mag,
                      phase=phase, loop=loop_all, poles=poles)


def _ramped(unit: np.ndarray, inc: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """``y[k] = sum_j inc[j] unit[:, k - j]`` at the samples ``keep`` (N, len(keep),
    outputs): the response to the ramped set-point, a superposition of shifted unit-step
    responses (``unit`` (N, samples, outputs)), as one product with the (len(keep),
    samples) matrix ``W[m, i] = inc[keep[m] - i]`` (0 where ``i > keep[m]``)."""
    n, samples, outputs = unit.shape
    lag = keep[:, None] - np.arange(samples)[None, :]
    weights = np.where(lag >= 0, np.asarray(inc, float)[np.clip(lag, 0, None)], 0.0)
    # one (len(keep), samples) x (samples, N outputs) product, not N small ones
    flat = np.ascontiguousarray(unit.transpose(1, 0, 2)).reshape(samples, n * outputs)
    return (weights @ flat).reshape(keep.size, n, outputs).transpose(1, 0, 2)
