"""`balbot simulate`: nonlinear closed-loop run with the robot's sensors and motor limits."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from ...design import scenarios
from ...errors import OptionError
from ..common import (
    DesignFileOpt,
    FcOpt,
    JsonOpt,
    LatencyOpt,
    MethodOpt,
    NoIntegralOpt,
    OrderOpt,
    ParamsArg,
    QFileOpt,
    QiOpt,
    QOpt,
    ROpt,
    TsOpt,
    WeightsOpt,
    check_output,
    design_options,
    dump_json,
    filter_options,
    latency_option,
    load_params_arg,
    quantity_option,
    say_written,
    write_atomic,
)
from ..distributed_options import RunsChunkOpt, SchedulerOpt, cluster_context

#: Largest accepted |--disturbance| [V] (the lab robot's battery gives about 7 V).
MAX_DISTURBANCE = 100.0
#: Largest accepted |--yaw-setpoint| [deg] (one turn) and |--yaw-disturbance| [V].
MAX_YAW_SETPOINT_DEG = 360.0
MAX_YAW_DISTURBANCE = 100.0
_TILT_DEG = round(math.degrees(scenarios.TILT), 9)
_SCENARIO_HELP = "; ".join(f"{s.name}: {s.title}" for s in scenarios.REFERENCE)


def _scenario_base(name: str | None) -> scenarios.Scenario:
    """The scenario ``--scenario`` names (default: the tilt recovery)."""
    if name is None:
        return scenarios.scenario("tilt")
    try:
        return scenarios.scenario(name)
    except KeyError:
        raise OptionError("--scenario", f"I don't know the scenario {name!r}; I know:"
                          f" {', '.join(scenarios.SCENARIO_NAMES)}") from None


def simulate_cmd(
    params: ParamsArg = None,
    q: QOpt = None,
    q_file: QFileOpt = None,
    qi: QiOpt = None,
    r: ROpt = None,
    ts: TsOpt = None,
    no_integral: NoIntegralOpt = False,
    weights: WeightsOpt = None,
    design: DesignFileOpt = None,
    order: OrderOpt = None,
    fc: FcOpt = None,
    method: MethodOpt = None,
    scenario: Annotated[Optional[str], typer.Option(
        "--scenario", metavar="NAME",
        help="Run a reference scenario (the same as report, robust and the ready-to-flash"
        f" verdict): {_SCENARIO_HELP}.  Options given with it override its values.",
        show_default=False)] = None,
    theta0: Annotated[Optional[float], typer.Option(
        "--theta0", metavar="DEG", help="Initial tilt [deg], robot at rest; |theta0| < 90;"
        f" default: {_TILT_DEG:g} (the tilt recovery), 0 (upright) with --setpoint.",
        show_default=False)] = None,
    setpoint: Annotated[Optional[float], typer.Option(
        "--setpoint", metavar="M",
        help="Position command at t = 0 [m], ramped at [setpoints] speed as the firmware"
        " does (a raw step with --raw-step); |setpoint| <= 1000; default 0.",
        show_default=False)] = None,
    disturbance: Annotated[Optional[float], typer.Option(
        "--disturbance", metavar="V",
        help="Constant input voltage disturbance added to the motor voltage [V];"
        f" |V| <= {MAX_DISTURBANCE:g}; default 0.", show_default=False)] = None,
    disturbance_at: Annotated[Optional[float], typer.Option(
        "--disturbance-at", metavar="S", help="When the disturbance starts [s]; default 0.",
        show_default=False)] = None,
    yaw_setpoint: Annotated[Optional[float], typer.Option(
        "--yaw-setpoint", metavar="DEG",
        help="Heading command at t = 0 [deg], positive turning left (the right wheel"
        f" ahead), ramped at [setpoints] yaw_rate; |DEG| <= {MAX_YAW_SETPOINT_DEG:g};"
        " default 0.  The heading runs on the decoupled linear yaw model (balbot model"
        " shows it).", show_default=False)] = None,
    yaw_disturbance: Annotated[float, typer.Option(
        "--yaw-disturbance", metavar="V",
        help="Differential voltage disturbance added to (u_r - u_l)/2 from --disturbance-at"
        f" [V] (positive turns left); |V| <= {MAX_YAW_DISTURBANCE:g}.")] = 0.0,
    t_end: Annotated[Optional[float], typer.Option(
        "--t-end", metavar="S", help="Simulated time [s] (0 < t_end <= 3600); default"
        f" {scenarios.T_END:g}.", show_default=False)] = None,
    seed: Annotated[int, typer.Option(
        "--seed", help="Seed of the sensor noise (>= 0); same seed, same run.")] = 0,
    gyro_bias: Annotated[Optional[str], typer.Option(
        "--gyro-bias", metavar="RATE", help="Gyro bias: rad/s, or with a unit (\"0.3 deg/s\","
        " \"0.3 dps\"); default 0.", show_default=False)] = None,
    gyro_drift: Annotated[Optional[str], typer.Option(
        "--gyro-drift", metavar="RATE/S", help="Gyro drift: rad/s^2, or with a unit"
        " (\"0.01 deg/s^2\"); gyro error = bias + drift * t; default 0.",
        show_default=False)] = None,
    latency: LatencyOpt = None,
    delay: Annotated[bool, typer.Option(
        "--delay", help="One-sample computation delay: the voltage computed at sample k"
        " is applied from sample k+1 (a latency of one sample period, instead of the"
        " robot's; not with --latency).")] = False,
    raw_step: Annotated[bool, typer.Option(
        "--raw-step", help="Run the plain control law instead of the exported firmware:"
        " set-points followed at once (raw steps, no [setpoints] ramps), no arming, sensor"
        " checks or command limits, exact atan2 tilt (the legacy firmware configuration).")
    ] = False,
    ideal_sensors: Annotated[bool, typer.Option(
        "--ideal-sensors", help="No sensor noise and no quantization (IMU, encoders).")
    ] = False,
    runs: Annotated[int, typer.Option(
        "--runs", metavar="N", help="Monte Carlo: N runs with seeds seed..seed+N-1 (with a"
        " progress bar), 1 <= N <= 100000; prints statistics, and -o writes one CSV line per"
        " run.")] = 1,
    scheduler: SchedulerOpt = None,
    chunk: RunsChunkOpt = None,
    as_json: JsonOpt = False,
    output: Annotated[Optional[Path], typer.Option(
        "-o", "--output", metavar="FILE", help="Write the time series (t, states,"
        " estimates, voltages, duty codes; SI units) as CSV to FILE.", show_default=False)
    ] = None,
) -> None:
    """Nonlinear closed-loop simulation: the controller on the robot's real sensors and limits.

    The controller runs as exported (arming, sensor checks, command limits and the
    [setpoints] ramps of the firmware), started armed at t = 0: the robot was held upright
    at the start position through the firmware's settle phase, then put at --theta0 and
    released.  The duty lands the latency after each sample (--latency, default the
    robot's [timing]).  Defaults are the reference scenarios': the 5 deg tilt recovery,
    or with --setpoint the step from upright; --scenario runs one of them.

    Prints a summary (fell, max |theta|, final position, peak voltage, saturation,
    settling time; with a turn the heading metrics and the top-view position; the latency
    and whether the set-points were ramped); --json prints it as JSON in SI units; -o
    writes the time series.  With --runs N, --scheduler runs them on a Dask cluster (in
    chunks of --chunk runs), with the same answer bit for bit.
    """
    from ...render.sim import (
        monte_carlo_to_csv,
        monte_carlo_to_dict,
        render_monte_carlo,
        render_sim,
        sim_to_csv,
        sim_to_dict,
    )
    from ...sim.montecarlo import run_monte_carlo
    from ...sim.simulate import SimOptions, run_simulation

    base = _scenario_base(scenario)
    if setpoint is not None and theta0 is None and scenario is None:
        base = scenarios.scenario("step")  # a step starts upright
    theta0 = math.degrees(base.theta0) if theta0 is None else theta0
    setpoint = base.setpoint if setpoint is None else setpoint
    disturbance = base.disturbance if disturbance is None else disturbance
    disturbance_at = base.disturbance_at if disturbance_at is None else disturbance_at
    yaw_setpoint = math.degrees(base.yaw_setpoint) if yaw_setpoint is None else yaw_setpoint
    t_end = base.t_end if t_end is None else t_end
    lat = latency_option(latency)
    if not math.isfinite(theta0) or abs(theta0) >= 90.0:
        raise OptionError("--theta0", f"expected a tilt with |theta0| < 90 deg, got {theta0:g}")
    if not abs(disturbance) <= MAX_DISTURBANCE:  # NaN too
        raise OptionError("--disturbance", f"expected a voltage with |V| <= {MAX_DISTURBANCE:g},"
                          f" got {disturbance:g}")
    if not abs(yaw_setpoint) <= MAX_YAW_SETPOINT_DEG:  # NaN too
        raise OptionError("--yaw-setpoint", f"expected a heading with |DEG| <="
                          f" {MAX_YAW_SETPOINT_DEG:g}, got {yaw_setpoint:g}")
    if not abs(yaw_disturbance) <= MAX_YAW_DISTURBANCE:
        raise OptionError("--yaw-disturbance", f"expected a voltage with |V| <="
                          f" {MAX_YAW_DISTURBANCE:g}, got {yaw_disturbance:g}")
    sim_opts = SimOptions(theta0=math.radians(theta0), setpoint=setpoint,
                          yaw_setpoint=math.radians(yaw_setpoint),
                          yaw_disturbance=yaw_disturbance,
                          disturbance=disturbance, disturbance_at=disturbance_at, t_end=t_end,
                          seed=seed,
                          gyro_bias=quantity_option("--gyro-bias", gyro_bias,
                                                    "angular_velocity") or 0.0,
                          gyro_drift=quantity_option("--gyro-drift", gyro_drift,
                                                     "angular_acceleration") or 0.0,
                          delay=delay,
                          ideal_sensors=ideal_sensors, latency=lat)
    firmware = not raw_step
    cluster = cluster_context(scheduler, chunk)
    if runs == 1 and (scheduler is not None or chunk is not None):
        raise OptionError("--scheduler" if scheduler is not None else "--chunk",
                          "spreads a Monte Carlo: give --runs N with N > 1")
    inputs = {"PARAMS": params, "--design": design, "--q-file": q_file}
    check_output(output, inputs)
    params_file = load_params_arg(params, design)
    design_opts = design_options(q, qi, r, ts, no_integral, q_file, weights)
    fopts = filter_options(order, fc, method)
    if runs != 1:
        mc_args = dict(design_file=design, filter_opts=fopts, firmware=firmware, chunk=chunk)
        if runs < 1:  # refused before any cluster starts
            run_monte_carlo(params_file, design_opts, sim_opts, runs, **mc_args)
        with cluster as mapper:
            if not sys.stderr.isatty():  # no bar in pipes and logs
                mc = run_monte_carlo(params_file, design_opts, sim_opts, runs, mapper=mapper,
                                     **mc_args)
            else:
                with typer.progressbar(length=runs, label="simulating",
                                       file=sys.stderr) as bar:
                    done = [0]

                    def advance(n: int) -> None:
                        bar.update(n - done[0])
                        done[0] = n

                    mc = run_monte_carlo(params_file, design_opts, sim_opts, runs,
                                         progress=advance, mapper=mapper, **mc_args)
        if output is not None:
            say_written(output, write_atomic(output, monte_carlo_to_csv(mc), inputs=inputs))
        typer.echo(dump_json(monte_carlo_to_dict(mc)) if as_json else render_monte_carlo(mc),
                   nl=False)
        return
    result = run_simulation(params_file, design_opts, sim_opts, design_file=design,
                            filter_opts=fopts, firmware=firmware)
    if output is not None:
        say_written(output, write_atomic(output, sim_to_csv(result), inputs=inputs))
    if as_json:
        typer.echo(dump_json(sim_to_dict(result)), nl=False)
    else:
        typer.echo(render_sim(result), nl=False)
