"""The design report: figures, an HTML page and a Markdown summary from pipeline results.

:func:`build_report` computes everything through the pipeline (model, design, tilt
filter) and :mod:`balbot_cli.sim.simulate` (the lab's three scenarios, nonlinear and
linear, and two turning scenarios, :data:`TURN_SCENARIOS`); :func:`render_report` turns
the result into ``{file name: bytes}``: ``report.html`` (inline CSS, figures referenced as
files next to it), ``summary.md`` and the SVG figures :data:`FIGURES` (among them the
top view of every scenario's path).  Nothing here writes to disk.

The only numerics of this module are plotting aids: the frequency responses of the
tilt filters on a grid,

.. math::

    H(e^{j\\omega T_s}) = \\frac{lp(z)}{den(z)}, \\quad
    1 - H(e^{j\\omega T_s}) = \\frac{hp(z)}{den(z)}, \\quad
    \\text{sum} = \\frac{lp(z) + hp(z)}{den(z)}, \\qquad z = e^{j\\omega T_s},

(the two filters share ``den``, so their sum is one fraction), the run of the
:class:`~balbot_cli.estimate.filters.Estimator` on synthetic data (robot at rest, exact
accelerometer, gyro reading a bias or a drift), and the damping/natural-frequency
grid of the z-plane, s-plane lines mapped through :math:`z = e^{s T_s}`.

Reproducible output: matplotlib runs with its default style, ``svg.hashsalt`` fixed,
text as paths, no ``Date`` and a fixed ``Creator`` in the SVG metadata, fixed figure
sizes; the page shows the parameter file's SHA-256 and the tool version, never a date.

*Size.* Over 800 lines: the report's runs (scenarios from the catalogue, robustness,
MuJoCo), its figures and its HTML and Markdown. Open in issue 24: its numerics (the
``build_*`` half) belong below ``render``.
"""

from __future__ import annotations

import html
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import __version__
from ..design.scenarios import Scenario as _Scenario
from ..robot.params import ParamsFile, load_params
from ..robot.plant import STATE_UNITS, STATES

if TYPE_CHECKING:
    from ..design.loop import Verdict
    from ..design.lqr import Design, Margins
    from ..design.stages import DesignOptions, DesignResult
    from ..estimate.filters import ComplementaryFilter
    from ..estimate.stage import FilterOptions, FilterResult
    from ..sim.robust import RobustResult
    from ..sim.simulate import LinearSimResult, SimResult

__all__ = [
    "ORDERS",
    "FIGURES",
    "Scenario",
    "LAB_SCENARIOS",
    "ScenarioRun",
    "BodeData",
    "bode_data",
    "EstimatorErrors",
    "estimator_errors",
    "Report",
    "build_report",
    "render_report",
    "render_figures",
    "figure_makers",
    "render_html",
    "render_summary",
    "report_dirname",
]

#: Complementary filter orders compared in the report.
ORDERS = (1, 2, 3)
#: Sampled robots in the report's robustness section (the lab robot: about 0.5 s).
ROBUST_RUNS = 200
#: Figure files of the report, in page order.
FIGURES = ("fig_plant_bode.svg", "fig_naive.svg", "fig_bode.svg", "fig_bode_orders.svg",
           "fig_estimator.svg", "fig_tradeoff.svg", "fig_poles.svg", "fig_root_locus.svg",
           "fig_loop_bode.svg", "fig_nyquist.svg", "fig_sensitivity.svg", "fig_scenarios.svg",
           "fig_top_view.svg")
#: Gyro bias [rad/s] and drift [rad/s^2] of the estimator-error figure (0.5 deg/s, 0.05 deg/s^2).
GYRO_BIAS = math.radians(0.5)
GYRO_DRIFT = math.radians(0.05)
_DEG = 180.0 / math.pi


# --------------------------------------------------------------------------- scenarios
#: One scenario of the report: the catalogue's :class:`balbot_cli.design.scenarios.Scenario`
#: (``key`` its name, ``title``, ``theta0`` [rad], ``setpoint`` [m], ``disturbance`` [V] from
#: ``disturbance_at`` [s], ``yaw_setpoint`` [rad]).
Scenario = _Scenario


def _catalogue(name: str) -> Scenario:
    from ..design.scenarios import scenario

    return scenario(name)


#: The reference scenarios of :mod:`balbot_cli.design.scenarios` (tilt recovery, ramped position
#: step, voltage disturbance): the same as every other command's.
LAB_SCENARIOS: tuple[Scenario, ...] = tuple(_catalogue(n) for n in ("tilt", "step",
                                                                    "disturbance"))


#: Turning scenarios (nonlinear pitch with the decoupled linear yaw model): the catalogue's
#: turn in place and a drive-and-turn with the catalogue's step.
TURN_SCENARIOS: tuple[Scenario, ...] = (
    _catalogue("turn"),
    Scenario("drive-turn", "0.1 m step with a 45 deg turn", setpoint=0.1,
             yaw_setpoint=math.radians(45.0)),
)


@dataclass(frozen=True, eq=False)
class TurnRun:
    """A turning scenario on the nonlinear robot (heading on the linear yaw model)."""

    scenario: Scenario
    nonlinear: SimResult


@dataclass(frozen=True, eq=False)
class ScenarioRun:
    """A scenario simulated on the nonlinear robot and on the design's linear loop."""

    scenario: Scenario
    nonlinear: SimResult
    linear: LinearSimResult


# --------------------------------------------------------------------------- Bode data
@dataclass(frozen=True, eq=False)
class BodeData:
    """Frequency response of a discrete complementary pair on a grid.

    Attributes
    ----------
    order : int
    fc : float
        Crossover [Hz]; it is one of the grid points (``f[i_fc]``).
    f : ndarray (m,)
        Frequencies [Hz], ``fc/100`` up to the Nyquist frequency ``1/(2 Ts)``.
    H, HP, total : ndarray of complex (m,)
        :math:`H`, :math:`1 - H` and their sum ``(lp + hp)/den`` at :math:`z = e^{j 2\\pi f T_s}`.
    i_fc : int
        Index of ``fc`` in ``f``.
    """

    order: int
    fc: float
    f: np.ndarray
    H: np.ndarray
    HP: np.ndarray
    total: np.ndarray
    i_fc: int


def bode_data(filt: ComplementaryFilter, *, points: int = 600) -> BodeData:
    """:math:`H`, :math:`1 - H` and their sum on a log grid that contains ``fc``."""
    nyq = 0.5 / filt.Ts
    f = np.unique(np.append(np.geomspace(filt.fc / 100.0, nyq, points), filt.fc))
    z = np.exp(2j * np.pi * f * filt.Ts)
    den = np.polyval(np.asarray(filt.lp_den), z)
    lp = np.asarray(filt.lp_num)
    hp = np.asarray(filt.hp_num)
    return BodeData(order=filt.order, fc=filt.fc, f=f, H=np.polyval(lp, z) / den,
                    HP=np.polyval(hp, z) / den, total=np.polyval(lp + hp, z) / den,
                    i_fc=int(np.flatnonzero(f == filt.fc)[0]))


# --------------------------------------------------------------------------- estimator
@dataclass(frozen=True, eq=False)
class EstimatorErrors:
    """Tilt-estimate error of the :class:`~balbot_cli.estimate.filters.Estimator` at rest.

    Attributes
    ----------
    t : ndarray (n,)
        Sample times [s].
    bias, drift : float
        Gyro bias [rad/s] and drift [rad/s^2] of the two experiments.
    filters : tuple of ComplementaryFilter
        Orders 1..3 (same fc, Ts, method).
    bias_error, drift_error : tuple of ndarray (n,)
        :math:`\\hat\\vartheta - \\vartheta` [rad] per order, gyro = ``bias`` / ``drift * t``.
    """

    t: np.ndarray
    bias: float
    drift: float
    filters: tuple[ComplementaryFilter, ...]
    bias_error: tuple[np.ndarray, ...]
    drift_error: tuple[np.ndarray, ...]


def estimator_errors(filters: Sequence[ComplementaryFilter], *, g: float = 9.81,
                     bias: float = GYRO_BIAS, drift: float = GYRO_DRIFT,
                     t_end: float | None = None) -> EstimatorErrors:
    """Run the estimator at rest (``theta = 0``, accelerometer exact) with a gyro error.

    ``t_end`` defaults to ``max(10 s, 30 Tc)`` so that every bounded error has settled
    well below 1e-3 of its final value (the slowest tail is ``(t/Tc)^2 e^{-t/Tc}``).
    """
    from ..estimate.filters import Estimator, EstimatorConfig, Measurements

    f0 = filters[0]
    ts = f0.Ts
    if t_end is None:
        t_end = float(math.ceil(max(10.0, 30.0 * f0.Tc)))
    n = int(round(t_end / ts)) + 1
    t = np.arange(n) * ts
    bias_runs, drift_runs = [], []
    for filt in filters:
        for gyro, out in ((np.full(n, bias), bias_runs), (drift * t, drift_runs)):
            est = Estimator(EstimatorConfig(Ts=ts, filter=filt, velocity_window=1,
                                            gear_ratio=1.0, counts_per_rev=1.0,
                                            wheel_radius=1.0, wheel_distance=1.0))
            est.reset(0.0)
            e = np.empty(n)
            for k, gy in enumerate(gyro.tolist()):
                e[k] = est.step(Measurements.aligned(0, 0, 0.0, g, gy)).theta
            out.append(e)
    return EstimatorErrors(t=t, bias=bias, drift=drift, filters=tuple(filters),
                           bias_error=tuple(bias_runs), drift_error=tuple(drift_runs))


# --------------------------------------------------------------------------- report
@dataclass(frozen=True, eq=False)
class ReportViews:
    """The engineer's views of :mod:`balbot_cli.analysis.views` that the report shows."""

    eom: object           # EomTerms
    tfs: object           # PlantTransferFunctions (voltage input)
    tfs_torque: object    # PlantTransferFunctions (torque input)
    estimator: object     # EstimatorViews
    loops: tuple          # LoopResponse: ideal, then implemented when stable
    locus: object         # RootLocus


@dataclass(frozen=True, eq=False)
class Report:
    """Everything the report shows (see :func:`build_report`)."""

    params: ParamsFile
    design_result: DesignResult
    design_source: str
    filter: FilterResult
    bode: BodeData
    bode_orders: tuple[BodeData, ...]
    estimator: EstimatorErrors
    scenarios: tuple[ScenarioRun, ...]
    tool: str
    verdict: Verdict
    views: ReportViews
    warnings: tuple[str, ...] = ()
    robust: RobustResult | None = None
    mujoco: object | None = None  # balbot_cli.sim.verify.VerifyResult, when MuJoCo is installed
    turns: tuple[TurnRun, ...] = ()
    tune: object | None = None  # balbot_cli.analysis.tune.TuneSpace: the page tune.html
    latency_arg: float | None = None  # the --latency given (the tuning page's, as typed)
    #: the loop as implemented with each estimator (design.stages.estimator_verdicts)
    estimators: dict | None = None

    @property
    def margins_implemented(self) -> Margins | None:
        """Margins of the loop as implemented; ``None`` when it is unstable."""
        return self.verdict.margins

    @property
    def design(self) -> Design:
        return self.design_result.design


def build_report(params_file: ParamsFile | str | Path | None = None,
                 design_opts: DesignOptions | None = None, *,
                 design_file: str | Path | None = None, t_end: float | None = None,
                 scenarios: Sequence[Scenario] = LAB_SCENARIOS,
                 filter_opts: FilterOptions | None = None,
                 robust_runs: int = ROBUST_RUNS,
                 turns: Sequence[Scenario] = TURN_SCENARIOS,
                 mujoco: bool | None = None, latency: float | None = None,
                 tune: bool = True) -> Report:
    """Compute the report of a parameter file.

    Parameters
    ----------
    params_file : ParamsFile, path or None
        A validated parameter file, or a path to load (``None``: the embedded lab robot).
    design_opts : DesignOptions, optional
        Design options (ignored when ``design_file`` is given).
    design_file : path, optional
        A design saved by ``balbot design -o`` for these parameters.
    t_end : float or None
        Simulated time of each scenario [s] (the tables say "not settled within t_end"),
        of the robustness runs and of the MuJoCo runs; default: the catalogue's
        :data:`balbot_cli.design.scenarios.T_END`.
    scenarios : sequence of Scenario
        Default: :data:`LAB_SCENARIOS`.
    filter_opts : FilterOptions, optional
        Tilt filter settings (default: the ``[estimator]`` table).
    robust_runs : int
        Sampled robots of the robustness section (:mod:`balbot_cli.sim.robust`, the 5 deg tilt
        recovery over the ``[tolerance]`` spreads, seed 0); 0 leaves the section out.
    mujoco : bool or None
        The section "Verification in MuJoCo" (:mod:`balbot_cli.sim.verify`: tilt, step and turn
        in the 3D engine against balbot's simulator, and the two linearizations); ``None``:
        when the ``mujoco`` package is installed and the robot gives every moment of inertia.
    turns : sequence of Scenario
        Turning scenarios (default :data:`TURN_SCENARIOS`), simulated when the robot has a
        yaw model (every part's ``Izz``); with the lab scenarios they make the top-view
        figure.

    latency : float or None
        Time from the sampling instant to the duty taking effect [s] (``--latency``);
        default the ``[timing]`` table's.  The verdict, the scenarios (the exported
        firmware's controller, ramps and limits, started armed), the robustness and the
        MuJoCo sections use it.

    Every design is reported, not refused: the verdict (ready, fragile or unstable)
    opens the page in a banner, green only when ready.

    Raises
    ------
    ParameterError, OptionError, DesignError
        From the pipeline, before anything is rendered; a ParameterError keyed
        ``estimator.kind`` for a Kalman robot (the report is the complementary filter's).
    """
    from ..design.designfile import resolve_controller
    from ..design.scenarios import T_END
    from ..design.stages import estimator_verdicts
    from ..estimate.filters import design_complementary, with_sensors
    from ..firmware.config import controller_config
    from ..sim.simulate import SimOptions, simulate, simulate_linear

    t_end = T_END if t_end is None else t_end
    params = params_file if isinstance(params_file, ParamsFile) else load_params(params_file)
    if params.robot.estimator.kind == "kalman":
        from ..errors import no_kalman

        raise no_kalman(params.source, "the report", "its estimator sections, scenarios and"
                        " firmware are the complementary filter's")
    dr, filt = resolve_controller(params, design_opts, design_file, filter_opts)
    if design_file is not None:
        source = f"design file {Path(design_file).name}"
    elif design_opts is None or not design_opts.given():
        source = "parameter-file design defaults"
    else:
        source = "design options"
    d = dr.design
    tilt = filt.tilt
    # every order with the robot's sensors (one missing: that input at zero)
    orders = tuple(tilt if n == tilt.order else
                   with_sensors(design_complementary(order=n, Ts=tilt.Ts, fc=tilt.fc,
                                                     method=tilt.method), tilt.sensors)
                   for n in ORDERS)
    from dataclasses import replace

    from ..design.stages import loop_latency
    from ..firmware.config import firmware_config

    lat = loop_latency(dr, latency)
    cfg = controller_config(dr, filt)
    if params.robot.imu_ is not None and params.robot.battery_ is not None:
        cfg = replace(cfg, firmware=firmware_config(dr, cfg))  # what is flashed
    runs = []
    for sc in scenarios:
        opts = SimOptions(theta0=sc.theta0, setpoint=sc.setpoint, disturbance=sc.disturbance,
                          disturbance_at=sc.disturbance_at, t_end=t_end, latency=lat)
        runs.append(ScenarioRun(
            scenario=sc, nonlinear=simulate(cfg, dr.model.plant, params.robot, opts),
            linear=simulate_linear(d, opts, wheel_radius=dr.model.plant.r)))
    turn_runs = []
    if turns:
        from ..errors import ParameterError
        from ..robot.yaw import yaw_model

        try:
            ym = yaw_model(params.robot, plant=dr.model.plant)
        except ParameterError:
            ym = None
        for sc in turns if ym is not None else ():
            opts = SimOptions(theta0=sc.theta0, setpoint=sc.setpoint,
                              disturbance=sc.disturbance, disturbance_at=sc.disturbance_at,
                              t_end=t_end, yaw_setpoint=sc.yaw_setpoint, latency=lat)
            turn_runs.append(TurnRun(scenario=sc, nonlinear=simulate(
                cfg, dr.model.plant, params.robot, opts, yaw=ym)))
    estimators = estimator_verdicts(dr, filt, latency=lat)  # the Kalman row beside it
    verdict = estimators["complementary"]  # `report` refuses kind = "kalman"
    assert not isinstance(verdict, str)
    robust = None
    if robust_runs and params.robot.battery is not None and params.robot.pwm is not None \
            and params.robot.encoder is not None:
        from ..sim.robust import run_robust

        robust = run_robust(params, design_opts, runs=int(robust_runs), design_file=design_file,
                            filter_opts=filter_opts, scenario="tilt", seed=0, latency=lat,
                            t_end=t_end)
    verified = None
    if mujoco is None:
        import importlib.util

        mujoco = importlib.util.find_spec("mujoco") is not None
    if mujoco:
        from ..errors import ParameterError
        from ..sim.verify import run_verify

        try:
            from dataclasses import replace as _replace

            from ..sim.verify import VerifyOptions

            verified = run_verify(params, design_opts, filter_opts,
                                  _replace(VerifyOptions(), latency=lat, t_end=t_end),
                                  design_file=design_file)
        except ParameterError:  # a lumped robot without Ixx/Izz: the 3D model cannot be built
            verified = None
    space = None
    if tune:  # the interactive page beside the report (balbot tune's default grid)
        from ..analysis.tune import tune_space
        from ..errors import BalbotError

        try:
            space = tune_space(params, None, latency=latency)
        except BalbotError:  # a grid point the page cannot show (an unstable filter)
            space = None
    from ..robot.params import plausibility

    return Report(
        params=params, design_result=dr, design_source=source, filter=filt,
        bode=bode_data(tilt), bode_orders=tuple(bode_data(f) for f in orders),
        estimator=estimator_errors(orders, g=params.robot.gravity), scenarios=tuple(runs),
        tool=f"balbot {__version__}", verdict=verdict,
        views=_views(params, dr, filt, verdict, runs),
        warnings=tuple(plausibility(params.robot, params.text)) + tuple(filt.tilt.warnings),
        robust=robust,
        turns=tuple(turn_runs), mujoco=verified, tune=space, latency_arg=latency,
        estimators=estimators)


def _views(params, dr, filt, verdict, runs) -> ReportViews:
    from ..analysis.views import (
        design_loop,
        eom_terms,
        estimator_views,
        loop_response,
        plant_transfer_functions,
        root_locus,
    )
    from ..design.stages import build_loop

    d = dr.design
    loops = [loop_response(*design_loop(d), d.Ts, margins=d.margins,
                           label="ideal state feedback")]
    if verdict.stable:
        lp = build_loop(dr, filt, latency=verdict.latency)
        loops.append(loop_response(lp.Phi, lp.Gamma, lp.K, lp.Ts, margins=verdict.margins,
                                   label="as implemented"))
    scen = [(run.scenario.title, run.nonlinear.t, run.nonlinear.x,
             run.nonlinear.u_applied + run.nonlinear.disturbance) for run in runs]
    return ReportViews(
        eom=eom_terms(dr.model.plant), tfs=plant_transfer_functions(dr.model.linear, "voltage"),
        tfs_torque=plant_transfer_functions(dr.model.linear, "torque"),
        estimator=estimator_views(params, filt, runs=scen), loops=tuple(loops),
        locus=root_locus(d))


def report_dirname(name: str) -> str:
    """A safe folder name for a robot name: ``[A-Za-z0-9._-]`` only, never empty or dots."""
    safe = re.sub(r"[^A-Za-z0-9._-]+", "-", name).strip("-.")
    return safe[:80] or "robot"


# --------------------------------------------------------------------------- matplotlib
def _new_figure(figsize: tuple[float, float], **adjust):
    """A figure with a fixed layout (see :func:`balbot_cli.render.figures.new_figure`)."""
    from .figures import new_figure

    return new_figure(figsize, **adjust)


def _fig_bode(b: BodeData, method: str):
    fig = _new_figure((10.0, 6.0), hspace=0.12, top=0.93)
    ax_m, ax_p = fig.subplots(2, 1, sharex=True)
    curves = ((b.H, "H (low-pass, accelerometer)", "C0", "-"),
              (b.HP, "1 - H (high-pass, gyro)", "C1", "-"),
              (b.total, "H + (1 - H)", "k", "--"))
    for resp, label, color, ls in curves:
        ax_m.semilogx(b.f, 20.0 * np.log10(np.abs(resp)), color=color, ls=ls, label=label)
        ax_p.semilogx(b.f, np.degrees(np.unwrap(np.angle(resp))), color=color, ls=ls,
                      label=label)
    for ax in (ax_m, ax_p):
        ax.axvline(b.fc, color="0.4", lw=1.0, ls=":")
    ax_m.annotate(f"crossover fc = {b.fc:g} Hz", xy=(b.fc, 0.0), xytext=(6, -28),
                  textcoords="offset points", fontsize=9, color="0.25")
    ax_m.set_ylim(-80.0, 10.0)
    ax_m.set_ylabel("magnitude [dB]")
    ax_m.set_title(f"Complementary tilt filter, order {b.order}, {method}")
    ax_m.legend(loc="lower right")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    ax_p.set_xlim(b.f[0], b.f[-1])
    return fig


def _fig_bode_orders(bodes: Sequence[BodeData], chosen: int):
    fig = _new_figure((10.0, 6.0), top=0.93)
    ax = fig.subplots()
    for i, b in enumerate(bodes):
        mark = " (chosen)" if b.order == chosen else ""
        lw = 2.2 if b.order == chosen else 1.3
        ax.semilogx(b.f, 20.0 * np.log10(np.abs(b.H)), color=f"C{i}", lw=lw,
                    label=f"H, order {b.order}{mark}")
        ax.semilogx(b.f, 20.0 * np.log10(np.abs(b.HP)), color=f"C{i}", lw=lw, ls="--",
                    label=f"1 - H, order {b.order}{mark}")
    fc = bodes[0].fc
    ax.axvline(fc, color="0.4", lw=1.0, ls=":")
    # the label in the empty band above 0 dB, the legend in the empty corner below the
    # high-frequency roll-off: neither covers the other nor a curve
    ax.annotate(f"fc = {fc:g} Hz", xy=(fc, 10.0), xytext=(5, -14), textcoords="offset points",
                fontsize=9, color="0.25")
    ax.set_ylim(-80.0, 10.0)
    ax.set_xlim(bodes[0].f[0], bodes[0].f[-1])
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("magnitude [dB]")
    ax.set_title("Complementary filters of order 1, 2, 3: low-pass H (solid),"
                 " high-pass 1 - H (dashed)")
    ax.legend(loc="lower right", ncols=2)
    return fig


def _nice_steps(lo: float, hi: float) -> list[float]:
    """1-2-5 values in [lo, hi]."""
    out = []
    for e in range(math.floor(math.log10(lo)) - 1, math.ceil(math.log10(hi)) + 1):
        for m in (1.0, 2.0, 5.0):
            v = m * 10.0 ** e
            if lo <= v <= hi:
                out.append(v)
    return out


def _zgrid(ax, ts: float, zetas: Sequence[float], wns: Sequence[float], *,
           label_wn: bool, wn_unit: str, clip: tuple[float, float, float, float] | None = None
           ) -> None:
    """Constant-zeta spirals and constant-wn curves mapped through z = exp(s Ts)."""
    style = {"color": "0.6", "lw": 0.7, "ls": "-", "zorder": 0}
    w = np.linspace(0.0, math.pi / ts, 400)
    for zeta in zetas:
        s = w * (-zeta / math.sqrt(1.0 - zeta * zeta) + 1j)
        z = np.exp(s * ts)
        ax.plot(z.real, z.imag, **style)
        ax.plot(z.real, -z.imag, **style)
    zeta_grid = np.linspace(0.0, 1.0, 200)
    for wn in wns:
        s = wn * (-zeta_grid + 1j * np.sqrt(1.0 - zeta_grid ** 2))
        z = np.exp(s * ts)
        ax.plot(z.real, z.imag, **style)
        ax.plot(z.real, -z.imag, **style)
        if label_wn:
            top = z[0]  # zeta = 0: on the unit circle
            if clip is None or (clip[0] <= top.real <= clip[1] and clip[2] <= top.imag <= clip[3]):
                if wn_unit == "rad/s":  # zoom: label right of the circle, outside the data
                    ax.annotate(f"ωn={wn:g}", xy=(top.real, top.imag), xytext=(3, 0),
                                textcoords="offset points", fontsize=7.5, color="0.35",
                                ha="left", va="center")
                else:
                    ax.annotate(wn_unit.format(wn * ts / math.pi), xy=(top.real, top.imag),
                                fontsize=7.5, color="0.35", ha="center", va="bottom")


def _fig_poles(r: Report):
    d = r.design
    ts = d.Ts
    ol = np.linalg.eigvals(np.asarray(d.Phi))
    cl = np.asarray(d.poles)
    fig = _new_figure((10.0, 5.6), left=0.07, right=0.98, wspace=0.22, top=0.88)
    ax_full, ax_zoom = fig.subplots(1, 2)
    circle = np.exp(1j * np.linspace(0.0, 2.0 * math.pi, 721))
    for ax in (ax_full, ax_zoom):
        ax.plot(circle.real, circle.imag, color="k", lw=1.2, label="unit circle")
        ax.axhline(0.0, color="0.3", lw=0.6)
        ax.axvline(0.0, color="0.3", lw=0.6)
        ax.plot(ol.real, ol.imag, "x", color="C3", ms=10, mew=2.0,
                label="open-loop poles of Phi")
        ax.plot(cl.real, cl.imag, "o", color="C0", ms=8, mfc="none", mew=1.8,
                label="closed-loop poles")
        ax.set_aspect("equal", adjustable="box")
        ax.grid(False)
        ax.set_xlabel("Re z")
        ax.set_ylabel("Im z")
    # full plane: the standard grid, wn in fractions of the Nyquist frequency pi/Ts
    _zgrid(ax_full, ts, [0.1 * k for k in range(1, 10)],
           [k * math.pi / (10.0 * ts) for k in range(1, 11)], label_wn=True,
           wn_unit="{:.1f}π/Ts")
    ax_full.set_xlim(-1.15, 1.15)
    ax_full.set_ylim(-1.15, 1.15)
    ax_full.set_title("z-plane (grid: ζ = 0.1 ... 0.9, ωn = 0.1 ... 1 π/Ts)")
    # zoom near z = 1 where the poles of a fast-sampled plant cluster
    pts = np.concatenate([ol, cl])
    near = pts[np.abs(pts - 1.0) < 0.6]
    span = max(float(np.max(np.abs(near - 1.0))) if near.size else 0.05, 0.01) * 1.4
    lo_x, hi_x = 1.0 - span, 1.0 + span
    lo_y, hi_y = -span, span
    wn_max = span / ts
    zetas = (0.2, 0.4, 0.6, 0.8, 0.9, 0.95)
    _zgrid(ax_zoom, ts, zetas, _nice_steps(wn_max / 12.0, wn_max * 0.95), label_wn=True,
           wn_unit="rad/s", clip=(lo_x, hi_x, lo_y, hi_y))
    for zeta in zetas:  # label each spiral where it leaves the zoom window (upper half)
        wz = span / ts * 0.8
        s = wz * (-zeta + 1j * math.sqrt(1.0 - zeta * zeta))
        z = complex(np.exp(s * ts))
        if lo_x <= z.real <= hi_x and 0.0 <= z.imag <= hi_y:
            ax_zoom.annotate(f"ζ={zeta:g}", xy=(z.real, z.imag), fontsize=7.5, color="0.35",
                             ha="right", va="bottom")
    ax_zoom.set_xlim(lo_x, hi_x)
    ax_zoom.set_ylim(lo_y, hi_y)
    ax_zoom.set_title("zoom near z = 1 (grid: ζ and ωn [rad/s])")
    ax_full.add_patch(_rect(lo_x, lo_y, hi_x - lo_x, hi_y - lo_y))
    ax_zoom.legend(loc="lower left")
    fig.suptitle(f"Poles, Ts = {ts:g} s: open loop (x) and closed loop (o)")
    return fig


def _rect(x, y, w, h):
    from matplotlib.patches import Rectangle

    return Rectangle((x, y), w, h, fill=False, ec="C2", lw=1.2, ls="--")


def _fig_scenarios(r: Report):
    runs = r.scenarios
    fig = _new_figure((11.0, 7.5), left=0.07, right=0.98, top=0.9, bottom=0.08, hspace=0.12,
                      wspace=0.2)
    axes = np.atleast_2d(fig.subplots(3, len(runs), sharex=True, squeeze=False))
    v_bus = r.params.robot.battery.voltage
    for j, run in enumerate(runs):
        nl, li = run.nonlinear, run.linear
        rw = nl.wheel_radius
        a_th, a_pos, a_u = axes[0, j], axes[1, j], axes[2, j]
        a_th.plot(nl.t, nl.x[:, 1] * _DEG, "C0-", label="nonlinear simulation")
        a_th.plot(li.t, li.x[:, 1] * _DEG, "C1--", label="linear, ideal state feedback")
        a_pos.plot(nl.t, rw * nl.x[:, 0], "C0-", label="nonlinear simulation")
        a_pos.plot(li.t, rw * li.x[:, 0], "C1--", label="linear, ideal state feedback")
        a_pos.axhline(run.scenario.setpoint, color="0.5", lw=0.9, ls=":", label="set-point")
        a_u.plot(nl.t, nl.u_applied, "C0-", label="nonlinear simulation")
        a_u.plot(li.t, li.u_applied, "C1--", label="linear, ideal state feedback")
        for v in (v_bus, -v_bus):
            a_u.axhline(v, color="C3", lw=1.0, ls=":")
        a_u.annotate(f"±{v_bus:g} V battery", xy=(1.0, v_bus), xycoords=("axes fraction", "data"),
                     xytext=(-3, -3), textcoords="offset points", ha="right", va="top",
                     fontsize=8, color="C3")
        if run.scenario.disturbance:
            for ax in (a_th, a_pos, a_u):
                ax.axvline(run.scenario.disturbance_at, color="C2", lw=0.9, ls="-.")
            a_u.annotate(f"{run.scenario.disturbance:g} V disturbance",
                         xy=(run.scenario.disturbance_at, 0.55 * v_bus), xytext=(4, 0),
                         textcoords="offset points", fontsize=8, color="C2", va="center")
        a_u.set_ylim(-1.25 * v_bus, 1.25 * v_bus)
        a_th.set_title(run.scenario.title)
        a_u.set_xlabel("time [s]")
        a_u.set_xlim(0.0, float(nl.t[-1]) if nl.t.size > 1 else 1.0)
    axes[0, 0].set_ylabel("tilt θ [deg]")
    axes[1, 0].set_ylabel("position r·γ [m]")
    axes[2, 0].set_ylabel("voltage u [V]")
    axes[0, 0].legend(loc="upper right")
    fig.suptitle("Scenarios: nonlinear simulation with sensors and limits (solid),"
                 " linear closed loop with ideal state feedback (dashed)")
    return fig


def _fig_estimator(e: EstimatorErrors):
    fig = _new_figure((10.0, 6.0), top=0.89, wspace=0.25)
    ax_b, ax_d = fig.subplots(1, 2)
    t = e.t
    for i, filt in enumerate(e.filters):
        c = f"C{i}"
        ax_b.plot(t, e.bias_error[i] * _DEG, color=c, label=f"order {filt.order}")
        ax_d.plot(t, e.drift_error[i] * _DEG, color=c, label=f"order {filt.order}")
        if filt.sensors == "accel":  # no gyroscope: no gyro error, no closed form to draw
            continue
        bias_ss = filt.bias_error
        ax_b.axhline(bias_ss.value * e.bias * _DEG, color=c, ls=":", lw=1.2)
        de = filt.drift_error
        if de.bounded:
            ax_d.axhline(de.value * e.drift * _DEG, color=c, ls=":", lw=1.2)
        elif math.isfinite(de.slope):
            ax_d.plot(t, (de.slope * t + de.offset) * e.drift * _DEG, color=c, ls=":", lw=1.2)
    ax_b.plot([], [], color="0.3", ls=":", label="closed-form steady state")
    ax_d.plot([], [], color="0.3", ls=":", label="closed-form steady state / asymptote")
    f = e.filters[0]
    ax_b.set_title(f"gyro bias {e.bias * _DEG:g} deg/s")
    ax_d.set_title(f"gyro drift {e.drift * _DEG:g} deg/s² (gyro error = drift · t)")
    for ax in (ax_b, ax_d):
        ax.set_xlabel("time [s]")
        ax.set_ylabel("tilt-estimate error [deg]")
        ax.set_xlim(t[0], t[-1])
    ax_b.legend(loc="center right")
    ax_d.legend(loc="center right")
    d_max = max(float(np.max(np.abs(x))) for x in e.drift_error[1:]) * _DEG
    if d_max == 0.0:  # accelerometer only: no gyro error at all
        d_max = 1.0 / 3.0
    top = 3.0 * d_max
    ax_d.set_ylim(-0.1 * d_max, top)  # order 1 grows without bound: keep 2, 3 visible
    for i, filt in enumerate(e.filters):
        err = e.drift_error[i] * _DEG
        if float(np.max(np.abs(err))) > top:
            k = int(np.argmax(np.abs(err) > top))
            ax_d.annotate(f"order {filt.order}: grows without bound\n"
                          f"({_n(float(err[-1]), '.3g')} deg at {_n(float(t[-1]), 'g')} s)",
                          xy=(float(t[k]), top), xytext=(8, -30), textcoords="offset points",
                          fontsize=8.5, color=f"C{i}", arrowprops={"arrowstyle": "->",
                                                                  "color": f"C{i}"})
    fig.suptitle(f"Tilt estimator at rest, accelerometer exact: fc = {f.fc:g} Hz,"
                 f" Ts = {f.Ts:g} s, {f.method}")
    return fig


def render_figures(r: Report) -> dict[str, bytes]:
    """The report's SVG figures, ``{file name: bytes}`` (deterministic)."""
    from . import figures as fg

    makers = figure_makers(r)
    return fg.render({name: makers[name] for name in FIGURES})


def figure_makers(r: Report) -> dict[str, Callable[[], Any]]:
    """``{file name: function returning the matplotlib Figure}`` of the report's figures
    (call them inside :func:`balbot_cli.render.figures.render`'s style to get its look)."""
    from . import figures as fg

    v = r.views
    return {
        "fig_plant_bode.svg": lambda: fg.fig_plant_bode(v.tfs),
        "fig_bode.svg": lambda: _fig_bode(r.bode, r.filter.tilt.method),
        "fig_bode_orders.svg": lambda: _fig_bode_orders(r.bode_orders, r.filter.tilt.order),
        "fig_naive.svg": lambda: fg.fig_naive(v.estimator),
        "fig_tradeoff.svg": lambda: fg.fig_tradeoff(v.estimator.tradeoff),
        "fig_estimator.svg": lambda: _fig_estimator(r.estimator),
        "fig_poles.svg": lambda: _fig_poles(r),
        "fig_root_locus.svg": lambda: fg.fig_root_locus(v.locus),
        "fig_loop_bode.svg": lambda: fg.fig_loop_bode(v.loops),
        "fig_nyquist.svg": lambda: fg.fig_nyquist(v.loops),
        "fig_sensitivity.svg": lambda: fg.fig_sensitivity(v.loops),
        "fig_scenarios.svg": lambda: _fig_scenarios(r),
        "fig_top_view.svg": lambda: fg.fig_top_view(
            [(run.scenario.title, run.nonlinear) for run in (*r.scenarios, *r.turns)]),
    }


# --------------------------------------------------------------------------- numbers
def _n(x: float | None, fmt: str = ".5g") -> str:
    """A number for a table: ``-0`` as ``0``, ``inf`` as ``∞``, ``None`` as ``–``."""
    if x is None:
        return "–"
    x = float(x)
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "∞" if x > 0 else "-∞"
    if abs(x) < 1e-13:
        x = 0.0
    text = format(x, fmt)
    if text.startswith("-") and float(text) == 0.0:  # "-0.0000" after rounding
        text = text[1:]
    return text


def _z(z: complex) -> str:
    im = z.imag
    if abs(im) < 1e-13:
        return _n(z.real, ".6g")
    return f"{_n(z.real, '.6g')} {'-' if im < 0 else '+'} {_n(abs(im), '.6g')}j"


def _db(g: float) -> str:
    if g <= 0.0:
        return "-∞"
    return _n(20.0 * math.log10(g), "+.2f") if math.isfinite(g) else "∞"


# --------------------------------------------------------------------------- parameters
#: The unit column of fields whose schema carries no unit kind: counts, and the velocity
#: window, a time [s] when given as one or a whole number of samples.
_COUNT_UNITS = {
    "velocity_window": lambda v: "samples" if isinstance(v, int) else "s",
    "counts_per_rev": lambda v: "counts/rev",
    "controller_cycles": lambda v: "cycles",
    "bits": lambda v: "bits",
}


def _param_rows(model, prefix: str = "") -> list[tuple[str, str, str]]:
    from pydantic import BaseModel

    from ..robot.params import unit_of
    from ..robot.units import UNITS

    rows: list[tuple[str, str, str]] = []
    for name, info in type(model).model_fields.items():
        value = getattr(model, name)
        # the key as written in the file: the alias where the attribute differs (battery_)
        key = f"{prefix}.{info.alias or name}" if prefix else (info.alias or name)
        if isinstance(value, BaseModel):
            rows += _param_rows(value, key)
            continue
        if isinstance(value, list) and value and isinstance(value[0], BaseModel):
            for i, item in enumerate(value):
                rows += _param_rows(item, f"{key}[{i}]")
            continue
        if value is None:
            continue
        kind = unit_of(info)
        unit = UNITS[kind].si if kind in UNITS else ""
        unit = "" if unit == "dimensionless" else unit
        if name in _COUNT_UNITS and not unit:
            unit = _COUNT_UNITS[name](value)
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, (int, float)):
            text = _n(value, ".6g")
        elif isinstance(value, list):
            text = "[" + ", ".join(v if isinstance(v, str) else _n(v, ".6g")
                                   for v in value) + "]"
        else:
            text = str(value)
        rows.append((key, text, unit))
    return rows


# --------------------------------------------------------------------------- HTML
_CSS = """
.banner { background: #ffebe9; border: 2px solid #cf222e; color: #82071e; padding: 10px 14px;
          margin: 12px 0; border-radius: 6px; }
.banner.ready { background: #dafbe1; border-color: #1a7f37; color: #116329; }
.verdict.ok { color: #116329; } .verdict.bad { color: #82071e; font-weight: bold; }
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; color: #1b1f24;
       max-width: 1100px; margin: 0 auto; padding: 16px 28px 48px; line-height: 1.45;
       font-size: 15px; background: #fff; }
h1 { font-size: 26px; margin: 12px 0 4px; }
h2 { font-size: 20px; margin: 32px 0 8px; padding-bottom: 4px; border-bottom: 2px solid #d0d7de; }
h3 { font-size: 16px; margin: 18px 0 6px; }
table { border-collapse: collapse; margin: 6px 0 14px; font-size: 13.5px; }
th, td { border: 1px solid #d0d7de; padding: 3px 9px; vertical-align: top; }
th { background: #f3f5f7; text-align: left; font-weight: 600; }
td.num { text-align: right; font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace;
         white-space: nowrap; }
table.matrix td { text-align: right; font-family: "DejaVu Sans Mono", Menlo, Consolas,
                  monospace; white-space: nowrap; }
.meta td:first-child, .meta th { white-space: nowrap; }
code, .mono { font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: 13px; }
pre { max-width: 100%; overflow-x: auto; background: #f6f8fa; padding: 8px 10px;
      border-radius: 4px; }
pre.latex { white-space: pre-wrap; overflow-wrap: anywhere; }
.mats { display: flex; flex-wrap: wrap; gap: 8px 36px; align-items: flex-start; }
.mats > div { min-width: 0; }
figure { margin: 18px 0 26px; }
figure img { width: 100%; height: auto; border: 1px solid #e4e7eb; box-sizing: border-box; }
figcaption { font-size: 13.5px; color: #424a53; margin-top: 6px; }
.note { color: #57606a; font-size: 13.5px; }
.bad { color: #b42318; font-weight: 600; }
.ok { color: #1a7f37; }
"""


_NUMERIC = re.compile(r"^[-+(\[±∞–]?\s*[\d.∞(]")


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _table(headers: Sequence[str], rows: Sequence[Sequence[object]], *, num_cols: Sequence[int]
           = (), cls: str = "", caption: str = "") -> str:
    """An HTML table; every cell is escaped (cells are plain text)."""
    head = "".join(f"<th>{_e(h)}</th>" for h in headers)
    body = []
    for row in rows:
        cells = []
        for i, c in enumerate(row):
            attr = ' class="num"' if i in num_cols and _NUMERIC.match(str(c)) else ""
            cells.append(f"<td{attr}>{_e(c)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    cap = f"<caption>{_e(caption)}</caption>" if caption else ""
    c = f' class="{cls}"' if cls else ""
    return f"<table{c}>{cap}<thead><tr>{head}</tr></thead><tbody>" + "".join(body) \
        + "</tbody></table>"


def _matrix_html(name: str, m: np.ndarray, unit: str = "", *, row_labels: Sequence[str] = (),
                 col_labels: Sequence[str] = (), fmt: str = ".6g") -> str:
    m = np.atleast_2d(np.asarray(m, dtype=float))
    rows = []
    if col_labels:
        rows.append("<tr>" + ("<th></th>" if row_labels else "")
                    + "".join(f"<th>{_e(c)}</th>" for c in col_labels) + "</tr>")
    for i, row in enumerate(m):
        lab = f"<th>{_e(row_labels[i])}</th>" if row_labels else ""
        rows.append("<tr>" + lab + "".join(f"<td>{_e(_n(v, fmt))}</td>" for v in row) + "</tr>")
    title = f"{name}" + (f" [{unit}]" if unit else "")
    return f"<div><h3>{_e(title)}</h3><table class=\"matrix\">" + "".join(rows) + "</table></div>"


_SIGNS = (
    "State x = [γ, θ, γ̇, θ̇] = [gamma, theta, gamma_dot, theta_dot] (rad, rad, rad/s, rad/s);"
    " input u = u_a, the armature voltage of both motors [V]; output y = γ.",
    "γ is the common wheel angle (wheel pitch relative to the vertical), θ the body tilt from"
    " the vertical; positive θ tilts the body toward +x, the direction in which positive γ"
    " rolls the robot (position x_v = r γ). A positive voltage drives the wheels forward"
    " (+γ) and pitches the body back (-θ).",
    "Body frame {b}: origin on the wheel axis midway between the wheels, y toward the left"
    " wheel, z toward the body's centre of mass, x by the right-hand rule.",
)


def _html_header(r: Report) -> str:
    p = r.params
    d = r.design
    rows = [
        ("robot", p.robot.name),
        ("parameter file", p.source),
        ("parameter SHA-256", p.sha256),
        ("tool", r.tool),
        ("design", f"{r.design_source}; Ts = {_n(d.Ts, 'g')} s; integral action "
                   f"{'on' if d.integral else 'off'}"),
        ("tilt filter", f"order {r.filter.tilt.order}, {r.filter.tilt.method},"
                        f" fc = {_n(r.filter.tilt.fc, 'g')} Hz"),
    ]
    meta = _table(["item", "value"], rows, cls="meta")
    signs = "".join(f"<li>{_e(s)}</li>" for s in _SIGNS)
    warn = ("" if not r.warnings else "<h3>Warnings</h3><ul class=\"warnings\">"
            + "".join(f"<li>{_e(w)}</li>" for w in r.warnings) + "</ul>")
    return (f"<h1>Design report: {_e(p.robot.name)}</h1>\n{meta}\n{warn}"
            f"<h3>State order and sign conventions</h3><ul>{signs}</ul>")


def _html_parameters(r: Report) -> str:
    groups: dict[str, list[tuple[str, str, str]]] = {}
    for key, value, unit in _param_rows(r.params.robot):
        head, _, rest = key.partition(".")
        group, sub = (head, rest) if rest else ("robot", head)
        groups.setdefault(group, []).append((sub, value, unit))
    tables = []
    for group, rows in groups.items():
        name = next((v for k, v, _ in rows if k == "name"), None)
        # titled as the file writes them: [table], [[array]] per element, bare top-level keys
        array = re.fullmatch(r"(\w+)\[\d+\]", group)
        title = ("top-level keys" if group == "robot"
                 else f"[[{array.group(1)}]]" if array else f"[{group}]")
        title += f" {name}" if name and group != "robot" else ""
        tables.append(f"<div><h3>{_e(title)}</h3>"
                      + _table(["key", "value", "unit"], rows, num_cols=(1,)) + "</div>")
    return ("<h2 id=\"parameters\">Parameters</h2><p class=\"note\">All values of the validated"
            " parameter file in SI units (defaults included), by TOML table.</p>"
            "<div class=\"mats\">" + "".join(tables) + "</div>")


def _html_body(r: Report) -> str:
    bodies = r.design_result.model.bodies
    b = bodies.body
    summary = _table(
        ["quantity", "value", "unit"],
        [("mass", _n(b.mass, ".6g"), "kg"),
         ("centre of mass (x, y, z)", ", ".join(_n(v * 1e3, ".5g") for v in b.com), "mm"),
         ("pitch inertia I_yy about the CoM", _n(b.inertia[1, 1] * 1e3, ".5g"), "g·m²")],
        num_cols=(1,))
    inertia = _matrix_html("inertia about the CoM", b.inertia * 1e3, "g·m²",
                           row_labels=("x", "y", "z"), col_labels=("x", "y", "z"), fmt=".5g")
    part_rows = []
    for part in (*bodies.parts, bodies.wheel, bodies.rotor):
        part_rows.append((part.name, _n(part.mass * 1e3, ".5g"),
                          *(_n(v * 1e3, ".4g") for v in part.com),
                          *(_n(v * 1e3, ".4g") for v in np.diag(part.inertia))))
    parts = _table(["part", "mass [g]", "x [mm]", "y [mm]", "z [mm]", "Ixx [g·m²]",
                    "Iyy [g·m²]", "Izz [g·m²]"], part_rows, num_cols=range(1, 8))
    return ("<h2 id=\"body\">Composite body</h2><p class=\"note\">Chassis, battery and motor"
            " stators (mirrored twins included); wheels and rotors are separate bodies of the"
            " model (one of each pair listed).</p>" + summary + inertia
            + "<h3>Parts (body frame {b}; inertia about each part's CoM)</h3>" + parts)


def _html_model(r: Report) -> str:
    lm = r.design_result.model.linear
    d = r.design
    q = ("γ", "θ")
    xs = ("γ", "θ", "γ̇", "θ̇")
    mats = "".join([
        _matrix_html("M", lm.M, "kg·m²", row_labels=q, col_labels=q),
        _matrix_html("Fv (without back-EMF)", lm.Fv, "N·m·s/rad", row_labels=q, col_labels=q),
        _matrix_html("Fv' (with back-EMF)", lm.Fv_motor, "N·m·s/rad", row_labels=q,
                     col_labels=q),
        _matrix_html("G", lm.G, "N·m/rad", row_labels=q, col_labels=q),
    ])
    ss = "".join([
        _matrix_html("A", lm.A, row_labels=xs, col_labels=xs),
        _matrix_html("B", lm.B, row_labels=xs, col_labels=("u [V]",)),
    ])
    disc = "".join([
        _matrix_html("Φ (Phi)", d.Phi, row_labels=xs, col_labels=xs),
        _matrix_html("Γ (Gamma)", d.Gamma, row_labels=xs, col_labels=("u [V]",)),
    ])
    ol = [(_n(s.real, ".6g"), _n(s.imag, ".6g"), _z(complex(np.exp(s * d.Ts))),
           "unstable" if s.real > 1e-9 else "integrator" if abs(s.real) <= 1e-9 else "stable")
          for s in sorted(np.asarray(lm.poles, complex), key=lambda s: (s.real, s.imag))]
    poles = _table(["Re s [1/s]", "Im s [1/s]", "z = exp(s Ts)", "stability"], ol,
                   num_cols=(0, 1, 2))
    model = r.design_result.model
    trim = ""
    if model.theta_trim:  # an off-centre CoM: the equilibrium the model is linearized at
        fx, fz = model.trim_specific_force
        trim = (f"<p><strong>Trim tilt {_e(_n(math.degrees(model.theta_trim), '.4g'))} deg"
                f"</strong> ({_e(_n(model.theta_trim, '.6g'))} rad): the centre of mass is off"
                " the body z axis, so the robot balances leaning there; the model is"
                " linearized at the trim, θ counts from it, and the controller holds it"
                f" (the accelerometer reads f_x = {_e(_n(fx, '.5g'))}, f_z ="
                f" {_e(_n(fz, '.5g'))} m/s² at rest there).</p>")
    return ("<h2 id=\"model\">Linearized model</h2>" + trim +
            "<p>M q̈ + Fv' q̇ + G q = τ', q = [γ, θ]; state space ẋ = A x + B u with"
            " x = [γ, θ, γ̇, θ̇] (rad, rad/s), u [V].</p>"
            f"<div class=\"mats\">{mats}</div><div class=\"mats\">{ss}</div>"
            f"<h3>Open-loop poles</h3>{poles}"
            f"<h2 id=\"discrete\">Discrete model (exact zero-order hold, Ts = {_e(_n(d.Ts, 'g'))}"
            f" s)</h2><div class=\"mats\">{disc}</div>")


def _gain_rows(d: Design) -> list[tuple[str, str, str]]:
    units = ("V/rad", "V/rad", "V/(rad/s)", "V/(rad/s)")
    rows = [(f"K[{s}]", _n(k, ".6e"), u) for s, k, u in zip(STATES, d.K, units, strict=True)]
    rows.append(("Ki", _n(d.Ki, ".6e") if d.Ki is not None else "– (no integral action)",
                 "V/(rad·sample)"))
    rows += [(f"Nx[{s}]", _n(v, ".6g"), f"{u} per rad of set-point")
             for s, v, u in zip(STATES, d.Nx, STATE_UNITS, strict=True)]
    rows.append(("Nu", _n(d.Nu, ".6g"), "V/rad"))
    return rows


def _pole_rows(d: Design) -> list[tuple[str, ...]]:
    return [(_z(p.z), _n(abs(p.z), ".6f"), _n(p.zeta, ".4f"), _n(p.wn, ".5g"),
             _n(p.wn / (2 * math.pi), ".4g"), _n(p.tau, ".4g")) for p in d.pole_info]


def _margin_cells(m: Margins) -> list[str]:
    pm_at = "" if m.phase_crossover_hz is None else f" at {_n(m.phase_crossover_hz, '.4g')} Hz"
    return [
        f"({_n(m.gain_min, '.4g')}, {_n(m.gain_max, '.4g')}) = ({_db(m.gain_min)},"
        f" {_db(m.gain_max)}) dB",
        f"{_n(m.phase_deg, '.2f')} deg{pm_at}",
        _n(m.disk_alpha, ".4f"),
        f"({_n(m.disk_gain_min, '.4f')}, {_n(m.disk_gain_max, '.4f')}) ="
        f" ({_db(m.disk_gain_min)}, {_db(m.disk_gain_max)}) dB",
        f"±{_n(m.disk_phase_deg, '.2f')} deg",
    ]


_MARGIN_NAMES = ("gain interval", "phase margin", "disk margin α", "disk gain range",
                 "disk phase range")
_MARGIN_HEAD = ["margin", "state feedback (LQR)", "as implemented (with estimator)"]


def _margin_rows(r: Report) -> list[tuple[str, str, str]]:
    implemented = (_margin_cells(r.margins_implemented) if r.margins_implemented is not None
                   else ["none: unstable as implemented"] * len(_MARGIN_NAMES))
    return list(zip(_MARGIN_NAMES, _margin_cells(r.design.margins), implemented, strict=True))


def verdict_text(r: Report) -> str:
    """One sentence: the verdict (ready, fragile with its failed floors, or unstable)."""
    v = r.verdict
    lat = f"latency {v.latency * 1e3:.4g} ms"
    if v.level == "ready":
        return (f"Ready to flash: stable as implemented (estimator and {lat} in the loop),"
                f" largest |z| = {v.spectral_radius:.6g}, every [requirements] floor met.")
    if v.level == "fragile":
        return (f"FRAGILE, not ready to flash: stable as implemented ({lat}, largest |z| ="
                f" {v.spectral_radius:.6g}) but "
                + "; ".join(f.describe() for f in v.readiness.failed) + ".")
    return "UNSTABLE AS IMPLEMENTED: " + v.advice() + "."


def _html_verdict(r: Report) -> str:
    cls = "verdict ok" if r.verdict.level == "ready" else "verdict bad"
    return (f"<p class=\"{cls}\" id=\"verdict\">{_e(verdict_text(r))}</p>"
            + _html_readiness(r) + _html_estimators(r))


def _html_estimators(r: Report) -> str:
    """The same gains judged with each estimator (`balbot design`'s side-by-side table)."""
    if not r.estimators:
        return ""
    rows = []
    for kind, v in r.estimators.items():
        if isinstance(v, str):
            rows.append((kind, "no filter: " + v, "", "", "", ""))
            continue
        name = ("Kalman filter (steady state)" if kind == "kalman" else
                f"complementary (order {v.estimator.order}, {v.estimator.method},"
                f" {v.estimator.fc:.4g} Hz)")
        if v.margins is None:
            rows.append((name, f"unstable (largest |z| = {v.spectral_radius:.6g})", "", "", "",
                         ""))
            continue
        m = v.margins
        down = "∞" if m.gain_min <= 0 else f"{-20 * math.log10(m.gain_min):.3g}"
        up = "∞" if not math.isfinite(m.gain_max) else f"{20 * math.log10(m.gain_max):.3g}"
        peak = next((f.value for f in getattr(v.readiness, "floors", ())
                     if f.name == "peak |S|"), None)
        rows.append((name, v.level, f"−{down} / +{up}",
                     "–" if m.phase_deg is None else f"{m.phase_deg:.3g}",
                     f"{m.disk_alpha:.3g}", "–" if peak is None else f"{peak:.3g}"))
    return ("<p>The same gains with each estimator in the loop as implemented (README, \"The"
            " Kalman filter\"): the firmware runs the complementary filter; the Kalman filter"
            " is judged, not yet exported.</p>"
            + _table(["estimator", "verdict", "gain margins [dB]", "phase [°]", "disk α",
                      "peak |S|"], rows, num_cols=(2, 3, 4, 5)))


def _html_readiness(r: Report) -> str:
    """The floors of ``[requirements]``: value, limit, met or not."""
    rd = r.verdict.readiness
    if rd is None or not rd.floors:
        return ""
    rows = [(f.name, "inf" if f.value == math.inf else f"{f.value:.4g}",
             ("≥ " if f.kind == "min" else "≤ ") + f"{f.limit:.4g}", f.unit,
             "met" if f.ok else "FAILS") for f in rd.floors]
    return ("<p>Ready to flash needs every floor of [requirements] met on the loop as"
            f" implemented with {rd.latency * 1e3:.4g} ms of latency; the voltage floor is a"
            f" fraction of the lowest battery voltage, {rd.battery_low:.4g} V (README,"
            " \"Ready to flash\").</p>"
            + _table(["floor", "value", "limit", "unit", ""], rows, num_cols=(1, 2)))


def _html_design(r: Report) -> str:
    d = r.design
    w = d.weights
    law = ("u = Nu r - K (x - Nx r) - Ki x_I,  x_I[k+1] = x_I[k] + (γ[k] - r[k])" if d.integral
           else "u = Nu r - K (x - Nx r)")
    weights = _table(["weight", "value"], [
        ("Q diagonal (γ, θ, γ̇, θ̇)", ", ".join(_n(v, ".6g") for v in w.q)),
        ("q_I (integrator)", _n(w.qi, ".6g") if w.qi is not None else "–"),
        ("R [1/V²]", _n(w.r, ".6g")),
        *((("weights", "continuous-time cost (Van Loan), Ki/Ts = "
            + _n(d.Ki_continuous, ".6g") + " V/(rad·s)"),)
          if getattr(d, "cost", "discrete") == "continuous" and d.Ki is not None else ())],
        num_cols=(1,))
    return (f"<h2 id=\"gains\">Controller gains</h2><p>Control law: <code>{_e(law)}</code>;"
            f" r is the wheel-angle set-point [rad] = position set-point / wheel radius.</p>"
            + weights + _table(["gain", "value", "unit"], _gain_rows(d), num_cols=(1,))
            + "<h2 id=\"poles\">Closed-loop poles</h2>"
            + _table(["z", "|z|", "damping ζ", "ωn [rad/s]", "ωn [Hz]", "τ [s]"],
                     _pole_rows(d), num_cols=range(6)) + _fig("fig_poles.svg")
            + _html_locus(r)
            + "<h2 id=\"margins\">Stability margins</h2>" + _html_verdict(r)
            + "<p class=\"note\">Loop broken at the"
              " plant input. State feedback: L(z) = K_e (zI - Φ_e)⁻¹ Γ_e, the LQR's own loop."
              " As implemented: the same gains acting on the estimates (complementary tilt"
              " filter, real derivative, encoders; the accelerometer sees the plant's"
              " acceleration), the loop the firmware closes.</p>"
            + _table(_MARGIN_HEAD, _margin_rows(r), num_cols=(1, 2)) + _html_views_design(r))


def _err(filt: ComplementaryFilter, which: str, scale: float) -> str:
    if filt.sensors == "accel":
        return "0 (no gyroscope)"
    e = getattr(filt, which)
    if e.bounded:
        return _n(e.value * scale * _DEG, ".4g")
    if not math.isfinite(e.slope):
        return "unbounded (unstable)"
    return f"grows {_n(e.slope * scale * _DEG, '.4g')} deg/s"


def _html_filter(r: Report) -> str:
    f = r.filter.tilt
    coeff = _table(["polynomial (descending powers of z)", "coefficients"], [
        ("H(z) numerator", ", ".join(_n(v, ".10g") for v in f.lp_num)),
        ("1 - H(z) numerator", ", ".join(_n(v, ".10g") for v in f.hp_num)),
        ("common denominator", ", ".join(_n(v, ".10g") for v in f.lp_den))], num_cols=(1,))
    e = r.estimator
    rows = [(str(g.order), str(g.zeros_at_one), _err(g, "bias_error", e.bias),
             _err(g, "drift_error", e.drift)) for g in e.filters]
    errs = _table(["order", "zeros of 1 - H at z = 1",
                   f"error under {_n(e.bias * _DEG, 'g')} deg/s bias [deg]",
                   f"error under {_n(e.drift * _DEG, 'g')} deg/s² drift [deg]"], rows,
                  num_cols=(0, 1, 2, 3))
    naive, response, tradeoff = _html_estimator_views(r)
    return (f"<h2 id=\"filter\">Tilt estimator</h2><p>Complementary filter order {f.order},"
            f" {_e(f.method)}, fc = {_e(_n(f.fc, 'g'))} Hz (Tc = {_e(_n(f.Tc, '.4g'))} s),"
            f" Ts = {_e(_n(f.Ts, 'g'))} s; velocity filter (1 - z^-{r.filter.velocity.N})"
            f" / ({r.filter.velocity.N} Ts).</p>" + _html_sensors(f) + naive
            + "<h3>Complementary filter coefficients</h3>" + coeff + response
            + "<h3>Steady-state tilt error (closed form)</h3>" + errs + _fig("fig_estimator.svg")
            + tradeoff)


def _html_sensors(f) -> str:
    """The paragraph on a robot with one sensor (both: nothing)."""
    if f.sensors == "gyro":
        return ("<p class=\"note\"><strong>Gyroscope only</strong> (no [imu.accelerometer]):"
                " the filter runs with the accelerometer input at zero, so the tilt estimate is"
                " the gyro integral high-passed by 1 - H(z), a leaky integration leaking at"
                f" fc = {_e(_n(f.fc, 'g'))} Hz. A constant gyro bias leaves the bounded error"
                " of the table below (1/ω<sub>c</sub> per rad/s for the first-order leak), and a"
                " constant tilt is not seen: it leaks away with the time constant Tc. The loop as"
                " implemented, the simulations and the firmware all run this filter; the naive"
                " accelerometer views below describe a sensor this robot does not have.</p>")
    if f.sensors == "accel":
        return ("<p class=\"note\"><strong>Accelerometer only</strong> (no [imu.gyroscope]):"
                " the filter runs with the gyro input at zero, so the tilt estimate is the"
                " accelerometer tilt low-passed by H(z), the robot's own acceleration in it;"
                " the tilt rate is the real derivative of that estimate. No gyro bias or drift"
                " enters (the error table below is 0). The loop as implemented, the"
                " simulations and the firmware all run this filter.</p>")
    return ""


_CAPTIONS = {
    "fig_plant_bode.svg": "Plant transfer functions from u_a: read the right-half-plane zero of"
                          " u_a → γ (dashed), which bounds how fast the position can be"
                          " controlled.",
    "fig_bode.svg": "The discrete complementary pair: H passes the accelerometer below fc,"
                    " 1 − H the integrated gyro above it; their sum is 1 (0 dB, 0°) at every"
                    " frequency.",
    "fig_bode_orders.svg": "Orders 1, 2, 3 at the same fc: higher orders roll off faster but"
                           " overshoot near fc.",
    "fig_naive.svg": "Why neither sensor alone will do: the accelerometer tilt is off by"
                     " degrees whenever the robot accelerates (left), the gyro integral drifts"
                     " without bound under a bias (right).",
    "fig_tradeoff.svg": "How fc is chosen: sensor noise (rises with fc) against the error a"
                        " gyro bias leaves (falls with fc); the circle is the chosen fc, the"
                        " square the least total.",
    "fig_estimator.svg": "The runtime estimator at rest under a gyro bias (left) and drift"
                         " (right): order 1 keeps Tc·b, order 2 rejects the bias, order 3 also"
                         " the drift (dotted: closed forms).",
    "fig_poles.svg": "z-plane: open-loop (×) and closed-loop (o) poles with lines of constant ζ"
                     " and ωn; right: zoom near z = 1 where the poles of a fast-sampled plant"
                     " cluster.",
    "fig_root_locus.svg": "Closed-loop poles as R varies over two decades (colour): a larger R"
                          " moves them toward the open-loop poles and the unstable pole's"
                          " mirror 1/z (slower, gentler); the circles are the chosen R.",
    "fig_loop_bode.svg": "Loop gain L at the plant input, ideal and as implemented: read the"
                         " crossover and the phase and gain margins annotated on it.",
    "fig_nyquist.svg": "Nyquist of L: the curve must encircle −1 once (one unstable pole) and"
                       " stay out of the shaded disks; the disks' size is the disk margin.",
    "fig_sensitivity.svg": "|S| and |T| at the plant input: the peaks (markers) are the"
                           " robustness numbers; |S| above 0 dB means disturbances are"
                           " amplified there.",
    "fig_scenarios.svg": "The lab's three scenarios: nonlinear simulation with sensors, PWM and"
                         " battery limit (solid) against the linear loop with ideal state"
                         " feedback (dashed); dotted red: ± battery voltage.",
    "fig_top_view.svg": "Top view of every scenario's path (x along the initial heading, y to"
                        " the left; equal axes) and the turning scenarios' heading ψ: the"
                        " heading runs on the decoupled linear yaw model.",
}
_ALTS = {
    "fig_plant_bode.svg": "Bode magnitude of u to gamma and u to theta",
    "fig_bode.svg": "Bode magnitude and phase of H, 1 - H and their sum",
    "fig_bode_orders.svg": "Magnitude of H and 1 - H for orders 1 to 3",
    "fig_naive.svg": "Accelerometer-only and gyro-only tilt errors",
    "fig_tradeoff.svg": "Noise rms and bias error against the crossover frequency",
    "fig_estimator.svg": "Tilt-estimate error under gyro bias and drift",
    "fig_poles.svg": "z-plane map of the open-loop and closed-loop poles",
    "fig_root_locus.svg": "Closed-loop poles as the input weight R varies",
    "fig_loop_bode.svg": "Bode diagram of the loop gain at the plant input",
    "fig_nyquist.svg": "Nyquist diagram of the loop gain with the disk margin",
    "fig_sensitivity.svg": "Magnitude of S and T with their peaks",
    "fig_scenarios.svg": "Tilt, position and voltage in the three scenarios",
    "fig_top_view.svg": "Top-view x-y paths of the scenarios and the heading of the turns",
}


def _fig(name: str) -> str:
    i = FIGURES.index(name) + 1
    return (f"<figure><img src=\"{_e(name)}\" alt=\"{_e(_ALTS[name])}\">"
            f"<figcaption>Figure {i}. {_e(_CAPTIONS[name])}</figcaption></figure>")


_PARTS = (
    ("Body", "what the robot is: parts, composite body", ("parameters", "body")),
    ("Model", "Lagrangian EoM, linearization, ZOH, transfer functions",
     ("eom", "model", "discrete", "tfs")),
    ("Estimators", "naive estimators, complementary filter, the choice of fc", ("filter",)),
    ("Design", "LQR gains, poles, root locus over R, margins and loop views",
     ("gains", "poles", "locus", "margins")),
    ("Verification", "the lab's scenarios on the nonlinear robot", ("scenarios",)),
    ("Firmware", "what goes on the robot", ("firmware",)),
    ("Tuning", "sliders over precomputed designs, in the browser", ("tune",)),
)


def _html_contents() -> str:
    items = "".join(f"<li><strong>{_e(name)}</strong>: {_e(what)} ("
                    + ", ".join(f"<a href=\"#{a}\">{_e(a)}</a>" for a in anchors) + ")</li>"
                    for name, what, anchors in _PARTS)
    return ("<p class=\"note\">Sections follow the lab handout: body, model, estimators,"
            f" design, verification, firmware.</p><ol>{items}</ol>")


def _html_eom(r: Report) -> str:
    from .views import eom_latex, render_eom

    e = r.views.eom
    latex = "\n".join(eom_latex(e))
    return ("<h2 id=\"eom\">Nonlinear model</h2><p>The handout's equations of motion with the"
            " numbers of this robot (SI; q = [γ, θ] in rad). The same text comes from"
            " <code>balbot model</code>.</p>"
            f"<pre class=\"mono\">{_e(render_eom(e))}</pre>"
            "<h3>LaTeX</h3><pre class=\"mono latex\">" + _e(latex) + "</pre>")


def _html_tfs(r: Report) -> str:
    from .views import fmt_poly, fmt_root, limit_sentences

    out = ["<h2 id=\"tfs\">Transfer functions and zeros</h2>"]
    for ptf in (r.views.tfs, r.views.tfs_torque):
        m = ptf.model
        rows = []
        for t in ptf.tfs:
            rows.append((f"{m.input_name} → {t.output}",
                         f"{fmt_poly(float(t.num[0]), t.zeros)} / {fmt_poly(1.0, t.poles)}",
                         ", ".join(fmt_root(z, ".5g") + (" (RHP)" if z.real > 0 else "")
                                   for z in t.zeros),
                         ", ".join(fmt_root(z, ".5g") for z in t.poles)))
        what = ("armature voltage u_a [V]" if m.kind == "voltage"
                else "motor torque u = 2τ [N·m], before the motor is folded in")
        out.append(f"<h3>Input: {_e(what)}</h3>" + _table(
            ["transfer function", "G(s) [rad per input unit]", "zeros [rad/s]",
             "poles [rad/s]"], rows))
    for text in limit_sentences(r.views.tfs):
        out.append(f"<p>{_e(' '.join(text.split()))}</p>")
    out.append(_fig("fig_plant_bode.svg"))
    return "".join(out)


def _html_estimator_views(r: Report) -> tuple[str, str, str]:
    """(naive estimators, frequency response, crossover trade-off) of the estimator section."""
    from .views import _g

    ev = r.views.estimator
    acc = _table(["scenario", "max |θ_a − θ| [deg]", "rms [deg]"],
                 [(a.title, _g(a.max_abs * _DEG, ".3g"), _g(a.rms * _DEG, ".3g"))
                  for a in ev.accel_only], num_cols=(1, 2))
    g = ev.gyro_only
    gyro = _table(["after [s]", "error from the bias [deg]", "noise std [deg]"],
                  [(_g(t, "g"), _g(g.bias_error(t) * _DEG, ".3g"),
                    _g(g.noise_std(t) * _DEG, ".3g")) for t in g.times], num_cols=(0, 1, 2))
    to = ev.tradeoff
    i, b = to.i_chosen, to.i_best
    trade = _table(["", "fc [Hz]", "noise rms [deg]", "bias error [deg]", "total [deg]"], [
        (label, _g(to.fc[k], ".3g"), _g(to.noise[k] * _DEG, ".3g"),
         _g(to.bias_err[k] * _DEG, ".3g"), _g(to.total[k] * _DEG, ".3g"))
        for label, k in (("chosen", i), ("least total", b))], num_cols=(1, 2, 3, 4))
    resp = _table(["f [Hz]", "|H| [dB]", "arg H [deg]", "|1 − H| [dB]", "arg (1 − H) [deg]"],
                  [(_g(f, ".4g"), _n(20 * math.log10(abs(h)), ".2f"),
                    _n(math.degrees(np.angle(h)), ".2f"),
                    _n(20 * math.log10(abs(hp)), ".2f") if abs(hp) > 0 else "-∞",
                    _n(math.degrees(np.angle(hp)), ".2f"))
                   for f, h, hp in zip(ev.table.f, ev.table.H, ev.table.HP, strict=True)],
                  num_cols=range(5))
    naive = ("<h3>Naive estimators (handout)</h3><p>Accelerometer only, θ_a = atan2(−f_x, f_z)"
            " from the physical specific force at the IMU (noise-free), in the lab's"
            " scenarios:</p>" + acc
            + f"<p>Gyro only, θ_g = ∫ y_g, under a {_g(g.bias * _DEG, 'g')} deg/s bias and the"
              f" [imu] gyro noise ({_g(g.sigma * _DEG, '.3g')} deg/s rms per sample):</p>"
             + gyro + _fig("fig_naive.svg"))
    response = ("<h3>Frequency response of H and 1 − H</h3>" + resp
                + _fig("fig_bode.svg") + _fig("fig_bode_orders.svg"))
    tradeoff = ("<h3>Choosing the crossover: noise against bias</h3><p class=\"note\">Noise:"
              " stationary rms of the estimate from the [imu] noise densities (per sample"
              f" accelerometer tilt {_g(to.sigma_theta_acc * _DEG, '.3g')} deg, gyro"
              f" {_g(to.sigma_gyro * _DEG, '.3g')} deg/s), exact for the discrete filter."
              f" Bias: the steady error a {_g(to.bias * _DEG, 'g')} deg/s gyro bias leaves"
              " (zero for order ≥ 2). The least total ignores the acceleration contamination"
              " above and the loop's stability, which keep the lab's fc lower.</p>"
            + trade + _fig("fig_tradeoff.svg"))
    return naive, response, tradeoff


def _html_views_design(r: Report) -> str:
    from .views import _g

    rows = [(lr.label, _g(lr.peak_S, ".4g"), _g(20 * math.log10(lr.peak_S), ".2f"),
             _g(lr.f_peak_S, ".4g"), _g(lr.peak_T, ".4g"), _g(20 * math.log10(lr.peak_T), ".2f"),
             _g(lr.f_peak_T, ".4g")) for lr in r.views.loops]
    return ("<h3>Sensitivity peaks</h3>"
            + _table(["loop", "peak |S|", "[dB]", "at [Hz]", "peak |T|", "[dB]", "at [Hz]"],
                     rows, num_cols=range(1, 7))
            + _fig("fig_loop_bode.svg") + _fig("fig_nyquist.svg") + _fig("fig_sensitivity.svg"))


def _html_locus(r: Report) -> str:
    rl = r.views.locus
    return (f"<h2 id=\"locus\">Root locus over R</h2><p>The LQR closed-loop poles for R from"
            f" {_e(_n(rl.r[0], '.3g'))} to {_e(_n(rl.r[-1], '.3g'))} 1/V² (Q and q_I fixed);"
            f" the design uses R = {_e(_n(rl.r_chosen, '.4g'))}. <code>balbot design"
            " --plot-dir DIR</code> draws it for any design; <code>balbot compare --r"
            " R1,R2</code> sets designs side by side.</p>" + _fig("fig_root_locus.svg"))


def _html_firmware(r: Report) -> str:
    d = r.design
    f = r.filter.tilt
    rows = [("balbot export-gains -o gains.h", "K, Ki, Nx, Nu, Ts, the tilt-filter and velocity"
             " coefficients as C macros (or --format json)"),
            ("balbot export-controller -o DIR", "the whole discrete controller in C99 (estimator,"
             " LQR with integral action and anti-windup, yaw PI), the same difference"
             " equations the simulator runs")]
    state = ("stable as implemented: the exporters accept it" if r.verdict.stable else
             "UNSTABLE as implemented: the exporters refuse it unless --force")
    return ("<h2 id=\"firmware\">Firmware</h2>"
            f"<p>This design ({_e(state)}) runs at Ts = {_e(_n(d.Ts, 'g'))} s with an order"
            f" {f.order} {_e(f.method)} tilt filter at {_e(_n(f.fc, 'g'))} Hz and a"
            f" {r.filter.velocity.N}-sample real derivative.</p>"
            + _table(["command", "what it writes"], rows))


def _scenario_rows(r: Report) -> list[tuple[str, ...]]:
    rows = []
    for run in r.scenarios:
        for label, res in (("nonlinear", run.nonlinear), ("linear", run.linear)):
            s = res.summary
            verdict = f"fell at {_n(s.fell_at, '.3g')} s" if s.fell else s.verdict
            st = s.step
            unsettled = f"not settled within {_n(s.t_end, 'g')} s"
            rows.append((
                run.scenario.title, label, verdict, _n(s.max_abs_theta * _DEG, ".3g"),
                _n(s.final_position, ".4f"), _n(s.peak_voltage, ".3g"),
                _n(s.settling_time, ".3g") if s.settling_time is not None else unsettled,
                "–" if st is None or st.rise_time is None else _n(st.rise_time, ".3g"),
                "–" if st is None else _n(st.overshoot, ".3g"),
                "–" if st is None else (_n(st.settling_time, ".3g")
                                        if st.settling_time is not None else unsettled),
                "–" if st is None else _n(st.steady_state_error * 1e3, ".3g")))
    return rows


_SCENARIO_HEAD = ("scenario", "model", "verdict", "max |θ| [deg]", "final position [m]",
                  "peak |u| [V]", "settling time [s]", "rise time [s]", "overshoot [%]",
                  "2 % settling [s]", "steady-state error [mm]")


def _html_scenarios(r: Report) -> str:
    v_bus = r.params.robot.battery.voltage
    t_end = r.scenarios[0].nonlinear.options.t_end if r.scenarios else 0.0
    return ("<h2 id=\"scenarios\">Scenario summary</h2>"
            f"<p class=\"note\">{_e(_n(t_end, 'g'))} s each. Settled: |θ| ≤ 0.5 deg and"
            " position error ≤ max(5 mm, 2 % of the step) from then on. Verdicts as in README"
            " (\"Simulation verdicts\"); step metrics (rise 10–90 %, overshoot, 2 % band,"
            " error at the end) on the position r·γ. Peak |u| is the"
            f" H-bridge voltage (battery {_e(_n(v_bus, 'g'))} V; the linear loop has no"
            " limit).</p>" + _fig("fig_scenarios.svg")
            + _table(_SCENARIO_HEAD, _scenario_rows(r), num_cols=(3, 4, 5, 6, 7, 8, 9, 10))
            + _html_turns(r))


_TURN_HEAD = ("turning scenario", "verdict", "final heading [deg]", "heading error [deg]",
              "yaw settling [s]", "peak |u_Δ| [V]", "final x [mm]", "final y [mm]")


def _turn_rows(r: Report) -> list[tuple[str, ...]]:
    from ..sim.simulate import yaw_metrics

    rows = []
    for run in r.turns:
        s, y = run.nonlinear.summary, yaw_metrics(run.nonlinear)
        rows.append((
            run.scenario.title, f"fell at {_n(s.fell_at, '.3g')} s" if s.fell else s.verdict,
            _n(y.final_heading * _DEG, ".4g"), _n(y.heading_error * _DEG, ".3g"),
            _n(y.settling_time, ".3g") if y.settling_time is not None
            else f"not settled within {_n(s.t_end, 'g')} s",
            _n(y.peak_u_delta, ".3g"), _n(y.final_x * 1e3, ".3g"), _n(y.final_y * 1e3, ".3g")))
    return rows


def _html_turns(r: Report) -> str:
    if not r.turns:
        return ("<p class=\"note\">No turning scenarios: the robot has no yaw model (a part"
                " leaves its Izz out).</p>" + _fig("fig_top_view.svg"))
    return ("<h3 id=\"turns\">Turning</h3><p class=\"note\">Pitch on the nonlinear model,"
            " heading ψ on the decoupled linear yaw model (J ψ'' = −b ψ' + k u_Δ, exact ZOH,"
            " driven by the applied (u_r − u_l)/2); the pitch–yaw coupling of the 3D robot is"
            " neglected (balbot verify --engine mujoco measures it). Yaw settled: |ψ − ψ*| ≤"
            " max(0.5 deg, 2 % of the heading step) from then on.</p>"
            + _fig("fig_top_view.svg")
            + _table(_TURN_HEAD, _turn_rows(r), num_cols=(2, 3, 4, 5, 6, 7)))


def _robust_rows(r: Report) -> list[tuple[str, str]]:
    res = r.robust
    sc = res.scenarios[0]
    rows = [("sampled robots", f"{res.runs} (seed {res.seed}; spreads"
             f" {'from [tolerance]' if res.tolerance_given else 'lab-grade defaults'})"),
            ("fell", f"{100 * sc.fell:.3g} %"), ("unstable (fell, limit cycle, saturated)",
                                                   f"{100 * sc.unstable:.3g} %"),
            ("settled", f"{100 * sc.settled:.3g} %"),
            ("implemented loop unstable (linear check)", f"{100 * res.linear_unstable:.3g} %")]
    names = {"settling_time": ("settling time", 1.0, "s"),
             "peak_voltage": ("peak voltage", 1.0, "V"),
             "max_tilt": ("max tilt", _DEG, "deg")}
    for key, (label, scale, unit) in names.items():
        p = sc.percentiles.get(key)
        if p is not None:
            rows.append((f"{label} p5 / p50 / p95",
                         " / ".join(_n(v * scale, ".3g") for v in p) + f" {unit}"))
    if res.influence:  # what the ranking is by, when no run (or every run) failed
        from .robust import influence_line

        rows.append(influence_line(res))
    return rows


_MUJOCO_HEAD = ("scenario", "max |Δθ| [deg]", "rms |Δθ| [deg]", "max |Δ position| [mm]",
                "max |Δψ| [deg]", "note")


def _mujoco_rows(r: Report) -> list[tuple[str, ...]]:
    rows = []
    for sc in r.mujoco.scenarios:
        a = sc.agreement
        notes = [n for n, on in (("MuJoCo fell", sc.mujoco.fell), ("balbot fell", sc.balbot.fell),
                                 ("wheels slip", abs(sc.mujoco.slip_position) > 1e-3
                                  or abs(sc.mujoco.slip_heading) > math.radians(1.0)))
                 if on]
        rows.append((sc.description, _n(a.theta_max * _DEG, ".3g"),
                     _n(a.theta_rms * _DEG, ".3g"), _n(a.position_max * 1e3, ".3g"),
                     _n(a.psi_max * _DEG, ".3g"), ", ".join(notes) or "–"))
    lin = r.mujoco.linearization
    rows.append(("linearization at upright: max |A, B difference| / max |balbot|",
                 f"pitch A {lin.rel_A:.2g}", f"pitch B {lin.rel_B:.2g}",
                 f"yaw A {lin.rel_A_yaw:.2g}", f"yaw B {lin.rel_B_yaw:.2g}", "–"))
    return rows


def _html_mujoco(r: Report) -> str:
    if r.mujoco is None:
        return ""
    t_end = r.mujoco.options.t_end
    return ("<h2 id=\"mujoco\">Verification in MuJoCo</h2><p class=\"note\">The same"
            " controller (the Python specification of the firmware) closes the loop on a 3D"
            " MuJoCo model of the robot built from the parameter file (wheels rolling on a"
            f" plane with friction, RK4 at 1 ms), {_e(_n(t_end, 'g'))} s per scenario, reading"
            " MuJoCo's accelerometer, gyro and encoders; the differences are against balbot's"
            " own simulator (`balbot verify` for the details and a figure).</p>"
            + _table(_MUJOCO_HEAD, _mujoco_rows(r), num_cols=(1, 2, 3, 4)))


def _html_robust(r: Report) -> str:
    if r.robust is None:
        return ""
    return ("<h2 id=\"robust\">Robustness: the robots you could build</h2><p class=\"note\">"
            "The nominal controller, as flashed, on robots sampled from the parameter file's"
            " tolerances (masses, CoM heights, wheel radius, motor constants, friction, battery"
            " voltage, IMU mounting, gyro bias), each run through the 5 deg tilt recovery on the"
            " nonlinear model with sensors and limits (`balbot robust` for more runs and"
            " scenarios).</p>" + _table(["quantity", "value"], _robust_rows(r), num_cols=(1,)))


def _html_banner(r: Report) -> str:
    level = r.verdict.level
    if level == "ready":
        return (f"<div class=\"banner ready\" role=\"status\"><strong>"
                f"{_e(verdict_text(r))}</strong></div>")
    why = ("The gains below would not hold the robot up" if level == "unstable" else
           "The robot may balance on the bench and fall on a real floor, an empty battery or"
           " a robot a little off its parameters")
    return (f"<div class=\"banner\" role=\"alert\"><strong>{_e(verdict_text(r))}</strong>"
            f" {why}; `balbot export-*` refuses them without --force.</div>")


def render_html(r: Report) -> str:
    """``report.html``: self-contained page, figures referenced by relative file names."""
    title = f"balbot report: {r.params.robot.name}"
    parts = [
        "<!DOCTYPE html>",
        "<html lang=\"en\">",
        "<head>",
        "<meta charset=\"utf-8\">",
        "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">",
        f"<meta name=\"generator\" content=\"{_e(r.tool)}\">",
        f"<title>{_e(title)}</title>",
        f"<style>{_CSS}</style>",
        "</head>",
        "<body>",
        _html_header(r),
        _html_banner(r),
        _html_contents(),
        _html_parameters(r),
        _html_body(r),
        _html_eom(r),
        _html_model(r),
        _html_tfs(r),
        _html_filter(r),
        _html_design(r),
        _html_scenarios(r),
        _html_robust(r),
        _html_mujoco(r),
        _html_firmware(r),
        _html_tune(r),
        f"<p class=\"note\">Generated by {_e(r.tool)} from parameters with SHA-256"
        f" <span class=\"mono\">{_e(r.params.sha256)}</span>.</p>",
        "</body>",
        "</html>",
    ]
    return "\n".join(parts) + "\n"


# --------------------------------------------------------------------------- Markdown
def _md_cell(text: object) -> str:
    return html.escape(str(text), quote=False).replace("|", "\\|").replace("\n", " ")


def _md_table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    lines = ["| " + " | ".join(_md_cell(h) for h in headers) + " |",
             "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def render_summary(r: Report) -> str:
    """``summary.md``: the key numbers in Markdown tables."""
    p, d = r.params, r.design
    b = r.design_result.model.bodies.body
    lm = r.design_result.model.linear
    ol = sorted(np.asarray(lm.poles, complex), key=lambda s: (s.real, s.imag))
    to = r.views.estimator.tradeoff
    out = [
        f"# balbot report: {_md_cell(p.robot.name)}",
        "",
        f"> **{_md_cell(verdict_text(r))}**",
        "",
        f"Parameters SHA-256 `{p.sha256}`, {r.tool}, {r.design_source}, Ts = {_n(d.Ts, 'g')} s."
        " State x = [gamma, theta, gamma_dot, theta_dot] (rad, rad/s), input u [V].",
        "",
        "## Composite body",
        "",
        _md_table(["quantity", "value", "unit"], [
            ("mass", _n(b.mass, ".6g"), "kg"),
            ("CoM (x, y, z)", ", ".join(_n(v * 1e3, ".5g") for v in b.com), "mm"),
            ("inertia diag (Ixx, Iyy, Izz)",
             ", ".join(_n(v * 1e3, ".5g") for v in np.diag(b.inertia)), "g·m²")]),
        "",
        "## Open-loop poles (continuous)",
        "",
        _md_table(["s [1/s]", "z = exp(s Ts)"], [(_z(s), _z(complex(np.exp(s * d.Ts))))
                                                   for s in ol]),
        "",
        "## Transfer functions (input u_a [V])",
        "",
        _md_table(["transfer function", "zeros [rad/s]", "poles [rad/s]"], [
            (f"u_a → {t.output}", ", ".join(_z(z) for z in t.zeros),
             ", ".join(_z(z) for z in t.poles)) for t in r.views.tfs.tfs]),
        "",
        *(f"RHP zero of u_a -> {lim['output']}: +{_n(lim['rhp_zero'], '.4g')} rad/s; position"
          f" bandwidth below about {_n(lim['bandwidth_max'], '.3g')} rad/s; peak |S| >="
          f" {_n(lim['peak_bound'], '.3g')} for a loop on {lim['output']} alone." for lim in
          r.views.tfs.limits()),
        "",
        "## Tilt filter crossover",
        "",
        _md_table(["", "fc [Hz]", "noise rms [deg]", "bias error [deg]", "total [deg]"], [
            (label, _n(to.fc[k], ".3g"), _n(to.noise[k] * _DEG, ".3g"),
             _n(to.bias_err[k] * _DEG, ".3g"), _n(to.total[k] * _DEG, ".3g"))
            for label, k in (("chosen", to.i_chosen), ("least total", to.i_best))]),
        "",
        "## Gains",
        "",
        _md_table(["gain", "value", "unit"], _gain_rows(d)),
        "",
        "## Closed-loop poles",
        "",
        _md_table(["z", "|z|", "zeta", "wn [rad/s]", "wn [Hz]", "tau [s]"], _pole_rows(d)),
        "",
        "## Margins",
        "",
        _md_cell(verdict_text(r)),
        "",
        _md_table(_MARGIN_HEAD, _margin_rows(r)),
        "",
        _md_table(["loop", "peak |S|", "at [Hz]", "peak |T|", "at [Hz]"], [
            (lr.label, _n(lr.peak_S, ".4g"), _n(lr.f_peak_S, ".4g"), _n(lr.peak_T, ".4g"),
             _n(lr.f_peak_T, ".4g")) for lr in r.views.loops]),
        "",
        "## Scenarios",
        "",
        _md_table(_SCENARIO_HEAD, _scenario_rows(r)),
        "",
        *(() if not r.turns else ("## Turning (heading on the linear yaw model)", "",
                                  _md_table(_TURN_HEAD, _turn_rows(r)), "")),
        *(() if r.robust is None else ("## Robustness (5 deg tilt, sampled robots)", "",
                                       _md_table(["quantity", "value"], _robust_rows(r)), "")),
        *(() if r.mujoco is None else ("## Verification in MuJoCo", "",
                                       _md_table(_MUJOCO_HEAD, _mujoco_rows(r)), "")),
        *(() if not r.warnings else ("## Warnings", "", *(f"- {_md_cell(w)}"
                                                         for w in r.warnings), "")),
    ]
    return "\n".join(out)


def _tune_label(r: Report) -> str | None:
    """PARAMS as the tuning page's copied commands give it (``None``: the embedded robot)."""
    source = r.params.source
    return None if source.startswith("<embedded") else source


def _html_tune(r: Report) -> str:
    if r.tune is None:
        return ""
    n = r.tune.result.size
    cmd = "balbot tune" + (f" {_tune_label(r)}" if _tune_label(r) else "") + " -o tune.html"
    return ("<h2 id=\"tune\">Tune in the browser</h2>"
            f"<p><a href=\"tune.html\">tune.html</a> (next to this page) holds {n:,} designs"
            " precomputed around the parameter file's weights and filter (R, q_I, q_γ, q_θ,"
            " fc and the filter order; the grid of <code>balbot tune</code>): move a slider"
            " and that design's step and tilt recovery as implemented, its Bode and Nyquist"
            " plots with the margins, its poles, its verdict and the"
            " <code>balbot design</code> line that saves it are shown at once. Nothing is"
            " interpolated; the page opens from the file, with no server and no network."
            f" The same page: <code>{_e(cmd)}</code>.</p>")


def render_report(report: Report) -> dict[str, bytes]:
    """All files of the report, ``{file name: content}``, deterministic; writes nothing.

    ``report.html`` and ``summary.md`` (UTF-8) and the figures :data:`FIGURES` (SVG).
    """
    files = {"report.html": render_html(report).encode("utf-8"),
             "summary.md": render_summary(report).encode("utf-8")}
    files.update(render_figures(report))
    if report.tune is not None:
        from .tune import tune_page

        page = tune_page(report.tune, params=_tune_label(report),
                         latency=report.latency_arg)
        files["tune.html"] = page.encode("utf-8")
    return files
