"""`balbot verify`: the controller closed loop on an independent physics engine (MuJoCo), or
the flashed firmware itself in simavr against balbot's plant (``--engine simavr``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Optional

import typer

from ...design.scenarios import STEP, T_END, TILT, TURN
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
    write_atomic,
)

ENGINES = ("mujoco", "simavr")
SCENARIO_NAMES = ("tilt", "step", "turn")


def verify_cmd(
    params: ParamsArg = None,
    engine: Annotated[str, typer.Option(
        "--engine", help="mujoco: balbot's controller on MuJoCo's 3D robot (pip install"
        " 'balbot[mujoco]'); simavr: the exported sketch built for the 32U4 board, running"
        " in simavr against balbot's plant (avr-gcc, the Arduino core, libsimavr: make"
        " toolchains).")] = "mujoco",
    scenario: Annotated[Optional[list[str]], typer.Option(
        "--scenario", help="tilt, step or turn (repeat for several); default: all three.",
        show_default=False)] = None,
    theta0: Annotated[float, typer.Option(
        "--theta0", metavar="DEG", help="Initial tilt of the tilt scenario [deg], |theta0| <"
        " 30.")] = round(math.degrees(TILT), 12),
    setpoint: Annotated[float, typer.Option(
        "--setpoint", metavar="M", help="Position step of the step scenario [m] (ramped at"
        " [setpoints] speed, as the firmware does).")] = STEP,
    turn: Annotated[float, typer.Option(
        "--turn", metavar="DEG", help="Heading step of the turn scenario [deg], |turn| <="
        " 180.")] = round(math.degrees(TURN), 12),
    t_end: Annotated[float, typer.Option(
        "--t-end", metavar="S", help="Simulated time per scenario [s] (0 < t_end <= 60).")
    ] = T_END,
    timestep: Annotated[float, typer.Option(
        "--timestep", metavar="S", help="MuJoCo time step [s] (a divisor of the sample"
        " time; RK4).")] = 1e-3,
    friction: Annotated[float, typer.Option(
        "--friction", metavar="MU", help="Wheel-floor friction coefficient of the MuJoCo"
        " model (0 < mu <= 10).")] = 1.0,
    quantized: Annotated[bool, typer.Option(
        "--quantized-sensors", help="Quantize the IMU and the encoders (both engines);"
        " default: ideal sensors, so only the physics differs.")] = False,
    latency: LatencyOpt = None,
    q: QOpt = None,
    qi: QiOpt = None,
    r: ROpt = None,
    ts: TsOpt = None,
    no_integral: NoIntegralOpt = False,
    weights: WeightsOpt = None,
    design: DesignFileOpt = None,
    order: OrderOpt = None,
    fc: FcOpt = None,
    method: MethodOpt = None,
    as_json: JsonOpt = False,
    plot: Annotated[Optional[Path], typer.Option(
        "--plot", metavar="FILE.svg", help="Write a figure of theta, position and heading"
        " (MuJoCo against balbot, per scenario) as SVG.", show_default=False)] = None,
) -> None:
    """Run balbot's controller closed loop in MuJoCo (3D, wheel contact) and compare.

    Per scenario: rms and max differences of theta, position and heading between MuJoCo and
    balbot's simulator; and MuJoCo's linearization (A, B of pitch and yaw) against
    balbot's, with the relative difference.  Also the yaw PI and its voltage interaction.
    Both engines apply each duty the latency ([timing] or --latency) after its sample.
    """
    if engine not in ENGINES:
        raise OptionError("--engine", f"I don't know the engine {engine!r}; I know:"
                          f" {', '.join(ENGINES)}")
    if plot is not None and plot.suffix.lower() != ".svg":
        raise OptionError("--plot", f"expected a file name ending in .svg, got {str(plot)!r}")
    # --plot never replaces an input (the parameter file, the design), checked before work
    check_output(plot, {"PARAMS": params, "--design": design}, option="--plot")
    for opt, v in (("--theta0", theta0), ("--setpoint", setpoint), ("--turn", turn),
                   ("--t-end", t_end), ("--timestep", timestep),
                   ("--friction", friction)):
        if not math.isfinite(v):
            raise OptionError(opt, f"expected a finite number, got {v!r}")
    if engine == "simavr":
        _verify_simavr(params, scenario, theta0, setpoint, turn, t_end, latency, q, qi, r, ts,
                       no_integral, design, order, fc, method, as_json, plot, weights)
        return
    names = tuple(scenario) if scenario else SCENARIO_NAMES
    for name in names:
        if name not in SCENARIO_NAMES:
            raise OptionError("--scenario", f"I don't know the scenario {name!r}; I know:"
                              f" {', '.join(SCENARIO_NAMES)}")
    if not 0 < friction <= 10:
        raise OptionError("--friction", f"expected 0 < mu <= 10, got {friction:g}")
    if not 1e-6 <= timestep <= 0.01:
        raise OptionError("--timestep", f"expected 1e-6 s <= timestep <= 0.01 s, got"
                          f" {timestep:g}")
    lat = latency_option(latency)
    try:  # after the options, which are checked whether or not mujoco is installed
        import mujoco  # noqa: F401
    except ImportError:
        raise OptionError("--engine", "mujoco is not installed: pip install"
                          " 'balbot[mujoco]'") from None

    from ...render.verify import render_verify, verify_figure, verify_to_dict
    from ...sim.mjcf import ContactModel
    from ...sim.verify import VerifyOptions, run_verify

    opts = VerifyOptions(scenarios=tuple(dict.fromkeys(names)), theta0=math.radians(theta0),
                         setpoint=setpoint, turn=math.radians(turn), t_end=t_end,
                         timestep=timestep, ideal_sensors=not quantized, latency=lat)
    result = run_verify(load_params_arg(params, design),
                        design_options(q, qi, r, ts, no_integral, weights=weights),
                        filter_options(order, fc, method), opts, design_file=design,
                        contact=ContactModel(friction=friction))
    if plot is not None:
        write_atomic(plot, verify_figure(result), option="--plot")
        typer.echo(f"wrote {plot}", err=True)
    typer.echo(dump_json(verify_to_dict(result)) if as_json else render_verify(result),
               nl=False)


def _verify_simavr(params, scenario, theta0, setpoint, turn, t_end, latency, q, qi, r, ts,
                   no_integral, design, order, fc, method, as_json, plot, weights=None) -> None:
    """``--engine simavr``: the firmware in the loop (one api call, then render)."""
    from ... import api
    from ...render.fil import fil_verify_figure, fil_verify_to_dict, render_fil_verify

    names = tuple(dict.fromkeys(scenario)) if scenario else SCENARIO_NAMES
    opts = {"scenarios": names, "theta0": math.radians(theta0), "setpoint": setpoint,
            "turn": math.radians(turn), "t_end": t_end, "latency": latency_option(latency)}

    def progress(i: int, n: int, name: str) -> None:
        typer.echo(f"[{i + 1}/{n}] {name}: building and running the firmware in simavr",
                   err=True)

    result = api.verify_firmware(load_params_arg(params, design),
                                 design_opts=design_options(q, qi, r, ts, no_integral,
                                                            weights=weights),
                                 filter_opts=filter_options(order, fc, method),
                                 design_file=design, progress=progress, **opts)
    if plot is not None:
        write_atomic(plot, fil_verify_figure(result), option="--plot")
        typer.echo(f"wrote {plot}", err=True)
    typer.echo(dump_json(fil_verify_to_dict(result)) if as_json else render_fil_verify(result),
               nl=False)
