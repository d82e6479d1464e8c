"""`balbot design`: exact ZOH, discrete LQR with integral action, poles, margins."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ..common import (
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
    params_relative,
    say_written,
    write_atomic,
)
from ._plots import check_plot_dir, write_plot_dir


def design(
    params: ParamsArg = None,
    q: QOpt = None,
    q_file: QFileOpt = None,
    qi: QiOpt = None,
    r: ROpt = None,
    ts: TsOpt = None,
    no_integral: NoIntegralOpt = False,
    weights: WeightsOpt = None,
    order: OrderOpt = None,
    fc: FcOpt = None,
    method: MethodOpt = None,
    latency: LatencyOpt = None,
    as_json: JsonOpt = False,
    output: Annotated[Optional[Path], typer.Option(
        "-o", "--output", help="Save the design (with the parameter file's SHA-256) for"
        " export-gains/report --design.", show_default=False)] = None,
    plot_dir: Annotated[Optional[Path], typer.Option(
        "--plot-dir", metavar="DIR",
        help="Write loop views of the ideal and the implemented loop (Bode with margins,"
             " Nyquist with the disk margin, |S| and |T| with their peaks) and the root locus"
             " over R/10 ... 10 R as SVG files in DIR.", show_default=False)] = None,
    from_sweep: Annotated[Optional[Path], typer.Option(
        "--from-sweep", metavar="FILE", help="Take the weights, Ts and filter settings of"
        " row --row of a `balbot sweep` CSV (-o) or JSON output (the row does not hold the"
        " latency: give the sweep's --latency again).", show_default=False)] = None,
    row: Annotated[Optional[int], typer.Option(
        "--row", help="Design index (the sweep's 'index' column) for --from-sweep.",
        show_default=False)] = None,
    ideal: Annotated[bool, typer.Option(
        "--ideal", help="The verdict of ideal state feedback: the LQR gains on the true"
        " state, no estimator (no [imu] needed), with the latency (--latency or [timing]):"
        " its stability and margins (without a latency: the LQR margins).")] = False,
) -> None:
    """Discrete LQR design: gains K, Ki, Nx, Nu, closed-loop poles and stability margins.

    Control law: u = Nu r - K (x - Nx r) - Ki x_I, x_I[k+1] = x_I[k] + (gamma - r).
    Margins are given for ideal state feedback and for the loop as implemented, with
    the complementary filter, the velocity filter, the encoders and the latency
    (--latency or [timing]) in it.  The verdict every command uses: ready (stable as
    implemented and every [requirements] floor met), fragile (stable, a floor fails: each
    is listed) or unstable.  Peak |S| and |T| (loop broken at the plant input) are given
    for both loops.  The estimator fuses the sensors [imu] has: both, the gyroscope only
    or the accelerometer only (the complementary filter with the missing input at zero).
    Without [imu], --ideal gives the ideal state feedback's verdict (with the latency).
    """
    from ...analysis.views import design_loop, loop_response
    from ...design.designfile import design_file_dict, design_to_dict, margins_to_dict
    from ...design.stages import build_design, build_loop, estimator_verdicts
    from ...estimate.stage import build_filter
    from ...render.design import render_design, render_margins
    from ...render.verdict import verdict_to_dict
    from ...render.views import peaks_to_dict, render_loop_peaks

    inputs = {"PARAMS": params, "--q-file": q_file, "--from-sweep": from_sweep}
    check_output(output, inputs)
    if plot_dir is not None:
        check_plot_dir(plot_dir, "--plot-dir", inputs)
    if ideal:
        from ...errors import OptionError

        clash = [f for f, v in (("--order", order), ("--fc", fc), ("--method", method))
                 if v is not None]
        if clash:
            raise OptionError("--ideal", f"has no estimator: {', '.join(clash)} do not apply")
    if (from_sweep is None) != (row is None):
        from ...errors import OptionError

        raise OptionError("--row" if from_sweep is None else "--from-sweep",
                          "needs --from-sweep FILE" if from_sweep is None else "needs --row N")
    if from_sweep is not None:
        from ...design.sweep import load_sweep_row
        from ...errors import OptionError

        clash = [f for f, v in (("--q", q), ("--q-file", q_file), ("--qi", qi), ("--r", r),
                                ("--ts", ts), ("--order", order), ("--fc", fc),
                                ("--weights", weights))
                 if v is not None]
        if clash or no_integral:
            raise OptionError("--from-sweep", f"cannot be combined with"
                              f" {', '.join(clash or ['--no-integral'])} (the sweep's row fixes"
                              " them)")
        s = load_sweep_row(from_sweep, row)
        q = ",".join(repr(s[k]) for k in ("q_gamma", "q_theta", "q_gamma_dot", "q_theta_dot"))
        qi, r, order = s["qi"], s["r"], s["order"]
        ts, fc = repr(s["ts"]), repr(s["fc"])  # these flags take quantity strings
    params_file = load_params_arg(params)
    if not ideal and params_file.robot.imu_ is None:
        from ...errors import ParameterError

        raise ParameterError(f"{params_file.source}: imu: missing: the loop as implemented"
                             " runs the tilt estimator on the [imu] table (an accelerometer, a"
                             " gyroscope or both); `balbot design --ideal` gives the verdict of"
                             " ideal state feedback without it", key="imu",
                             source=params_file.source)
    result = build_design(params_file, design_options(q, qi, r, ts, no_integral, q_file, weights))
    if ideal:
        _design_ideal(result, latency_option(latency), as_json=as_json, output=output,
                      plot_dir=plot_dir, params=params, inputs=inputs)
        return
    # the loop as the firmware closes it, with the estimator in it
    filt = build_filter(params_file, filter_options(order, fc, method), ts=result.design.Ts)
    lat = latency_option(latency)
    in_use = params_file.robot.estimator.kind
    verdicts = estimator_verdicts(result, filt, latency=lat)  # side by side, same gains
    verdict = verdicts[in_use]
    assert not isinstance(verdict, str)  # the file's own kind is a verdict or refused
    d = result.design
    loops = [loop_response(*design_loop(d), d.Ts, margins=d.margins, label="ideal state feedback")]
    if verdict.stable:
        impl = build_loop(result, filt, latency=lat)
        loops.append(loop_response(impl.Phi, impl.Gamma, impl.K, impl.Ts, margins=verdict.margins,
                                   label="as implemented"))
    if not verdict.stable:
        typer.echo(f"balbot: warning: {verdict.advice()}", err=True)
    elif verdict.level == "fragile":
        typer.echo(f"balbot: warning: {verdict.readiness.summary()}", err=True)
    if output is not None:
        say_written(output, write_atomic(
            output, dump_json(design_file_dict(result, params_relative(params, output))),
            inputs=inputs))
    if plot_dir is not None:
        write_plots(plot_dir, result, loops, inputs)
    if as_json:
        from ...render.verdict import estimators_to_dict, readiness_to_dict

        data = design_to_dict(result.design)
        data["verdict"] = readiness_to_dict(verdict.readiness)
        data["implemented"] = verdict_to_dict(verdict)
        data["margins_implemented"] = (None if verdict.margins is None
                                       else margins_to_dict(verdict.margins))
        data["estimators"] = estimators_to_dict(verdicts, in_use)
        data["sensitivity"] = {"ideal": peaks_to_dict(loops[0]),
                               "implemented": peaks_to_dict(loops[1]) if len(loops) > 1
                               else None}
        if result.theta_trim != 0.0:  # an off-centre CoM: the tilt the controller holds
            fx, fz = result.model.trim_specific_force
            data["trim"] = {"theta": result.theta_trim, "specific_force": {"x": fx, "z": fz}}
        typer.echo(dump_json(data), nl=False)
    else:
        if not verdict.stable:
            typer.echo(unstable_banner(verdict))
        elif verdict.level == "fragile":
            typer.echo(fragile_banner(verdict))
        typer.echo(render_design(result.design, theta_trim=result.theta_trim,
                                 trim_specific_force=result.model.trim_specific_force))
        title = "Margins as implemented (with the estimator in the loop)"
        if verdict.margins is None:
            typer.echo(f"{title}\n{'-' * len(title)}\nnone: the loop as implemented is"
                       f" unstable (largest |z| = {verdict.spectral_radius:.6g})")
        else:
            typer.echo(render_margins(verdict.margins, title))
        if filt.tilt.sensors != "both" and in_use == "complementary":
            from ...render.filter import sensors_note

            typer.echo(sensors_note(filt.tilt))
        typer.echo("\n" + render_loop_peaks(loops))
        from ...render.verdict import render_estimators, render_readiness

        typer.echo("\n" + render_estimators(verdicts, in_use))
        typer.echo("\n" + render_readiness(verdict.readiness))


def _design_ideal(result, latency, *, as_json: bool, output, plot_dir, params,
                  inputs) -> None:
    """`balbot design --ideal`: the gains, and the verdict of ideal state feedback (no
    estimator) with the latency."""
    from ...analysis.views import loop_response
    from ...api import ideal_design
    from ...design.designfile import design_file_dict, design_to_dict, margins_to_dict
    from ...render.design import render_design, render_margins
    from ...render.views import peaks_to_dict, render_loop_peaks

    ideal = ideal_design(result, latency)
    loop, v = ideal.loop, ideal.verdict
    lat = v.latency
    d = result.design
    label = "ideal state feedback" + (f", latency {lat * 1e3:.4g} ms" if lat else "")
    loops = ([loop_response(loop.Phi, loop.Gamma, loop.K, loop.Ts, margins=v.margins,
                            label=label)] if v.stable else [])
    if not v.stable:
        typer.echo(f"balbot: warning: {v.advice()}", err=True)
    if output is not None:
        say_written(output, write_atomic(
            output, dump_json(design_file_dict(result, params_relative(params, output))),
            inputs=inputs))
    if plot_dir is not None and loops:
        write_plots(plot_dir, result, loops, inputs)
    if as_json:
        data = design_to_dict(d)
        data["ideal"] = {"estimator": None, "latency_s": lat, "stable": v.stable,
                         "spectral_radius": v.spectral_radius,
                         "margins": None if v.margins is None else margins_to_dict(v.margins),
                         "sensitivity": peaks_to_dict(loops[0]) if loops else None}
        if result.theta_trim != 0.0:
            fx, fz = result.model.trim_specific_force
            data["trim"] = {"theta": result.theta_trim, "specific_force": {"x": fx, "z": fz}}
        typer.echo(dump_json(data), nl=False)
        return
    typer.echo(render_design(d, theta_trim=result.theta_trim,
                             trim_specific_force=result.model.trim_specific_force))
    title = (f"Verdict of ideal state feedback (no estimator, latency {lat * 1e3:.4g} ms)"
             if lat else "Verdict of ideal state feedback (no estimator, no latency)")
    if v.margins is None:
        typer.echo(f"{title}\n{'-' * len(title)}\nUNSTABLE (largest |z| ="
                   f" {v.spectral_radius:.6g})")
    else:
        typer.echo(f"{render_margins(v.margins, title)}\nstable, largest |z| ="
                   f" {v.spectral_radius:.6g}"
                   + ("" if lat else " (without a latency these are the LQR margins above)"))
        typer.echo("\n" + render_loop_peaks(loops))
    typer.echo("\nNo estimator in this loop: `balbot design` without --ideal closes it with"
               " the tilt estimator on the [imu] sensors (the verdict every other command"
               " uses).")


def write_plots(folder: Path, result, loops, inputs=None) -> None:
    """The loop views and the root locus of a design, as SVG files in ``folder``."""
    from ...analysis.views import root_locus
    from ...render.figures import (
        fig_loop_bode,
        fig_nyquist,
        fig_root_locus,
        fig_sensitivity,
        render,
    )

    rl = root_locus(result.design)
    files = render({"loop_bode.svg": lambda: fig_loop_bode(loops),
                    "loop_nyquist.svg": lambda: fig_nyquist(loops),
                    "loop_sensitivity.svg": lambda: fig_sensitivity(loops),
                    "root_locus.svg": lambda: fig_root_locus(rl)})
    write_plot_dir(folder, files, "--plot-dir", inputs)


def fragile_banner(verdict) -> str:
    """The banner that opens a command's text output for a fragile design."""
    import textwrap

    line = "!" * 78
    r = verdict.readiness
    rows = ["!! FRAGILE: stable as implemented, but not ready to flash"
            f" (latency {r.latency * 1e3:.3g} ms)"]
    for f in r.failed:
        rows += ["!! " + b for b in textwrap.wrap("- " + f.describe(), 74)]
    return "\n".join([line, *rows, line, ""])


def unstable_banner(verdict) -> str:
    """The banner that opens a command's text output when the loop as implemented is unstable."""
    import textwrap

    line = "!" * 78
    body = textwrap.wrap(verdict.advice(), 74)
    return "\n".join([line, "!! UNSTABLE AS IMPLEMENTED", *("!! " + b for b in body), line, ""])
