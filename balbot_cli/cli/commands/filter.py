"""`balbot filter`: tilt filter, frequency response, naive estimators, the fc trade-off."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ...errors import OptionError
from ..common import (
    FcOpt,
    JsonOpt,
    MethodOpt,
    OrderOpt,
    ParamsArg,
    dump_json,
    filter_options,
    load_params_arg,
    say_written,
    write_atomic,
)


def _freqs(text: str | None, nyquist: float) -> list[float] | None:
    if text is None:
        return None
    out = []
    for part in text.split(","):
        try:
            f = float(part)
        except ValueError:
            raise OptionError("--freq", f"expected frequencies in Hz separated by commas,"
                              f" got {part.strip()!r}") from None
        if not 0 < f <= nyquist:
            raise OptionError("--freq", f"expected 0 < f <= {nyquist:g} Hz (the Nyquist"
                              f" frequency), got {f:g}")
        out.append(f)
    return out


def filter_cmd(
    params: ParamsArg = None,
    order: OrderOpt = None,
    fc: FcOpt = None,
    tc: Annotated[Optional[float], typer.Option(
        "--tc", help="Crossover time constant Tc = 1/(2 pi fc) [s] (instead of --fc).",
        show_default=False)] = None,
    method: MethodOpt = None,
    freq: Annotated[Optional[str], typer.Option(
        "--freq", metavar="F1,F2,...",
        help="Frequencies [Hz] of the H, 1 - H table; default: fc/10, fc/3, fc, 3 fc, 10 fc,"
             " 1 and 10 Hz.", show_default=False)] = None,
    plot: Annotated[Optional[Path], typer.Option(
        "--plot", metavar="FILE.svg",
        help="Write |H|, |1 - H|, their phases and the fc trade-off (chosen fc marked) as"
             " SVG.", show_default=False)] = None,
    as_json: JsonOpt = False,
) -> None:
    """Tilt estimator design: coefficients, zeros at z = 1, bias/drift errors, the frequency
    response of H and 1 - H, the handout's naive estimators (accelerometer only in the
    lab scenarios, gyro only under a bias) and the crossover trade-off (rms error from the
    [imu] noise densities against the error from a gyro bias, as a function of fc)."""
    from ... import fileio
    from ...analysis.views import estimator_views
    from ...estimate.stage import build_filter
    from ...render.filter import render_filter
    from ...render.model import filter_to_json
    from ...render.text import heading
    from ...render.views import (
        render_filter_table,
        render_naive,
        render_tradeoff,
        tradeoff_to_dict,
    )

    inputs = {"PARAMS": params}
    if plot is not None:
        if plot.suffix.lower() != ".svg":
            raise OptionError("--plot", f"expected a file name ending in .svg, got"
                              f" {str(plot)!r}")
        fileio.check_output_file(plot, option="--plot", inputs=inputs)
    params_file = load_params_arg(params)
    # the analysis shows unstable filters too (marked UNSTABLE); the method's lost
    # properties come out as warnings on stderr
    result = build_filter(params_file, filter_options(order, fc, method, tc),
                          for_controller=False)
    freqs = _freqs(freq, 0.5 / result.tilt.Ts)
    views = None
    if result.tilt.stable:
        views = estimator_views(params_file, result, freqs=freqs)
    elif plot is not None:
        raise OptionError("--plot", "the filter is unstable: nothing to plot (lower --fc or"
                          " change --method)")
    if plot is not None:
        from ...render.figures import fig_filter, render

        t = result.tilt
        svg = render({"f": lambda: fig_filter(views, f"Complementary filter, order {t.order},"
                                                     f" {t.method}, Ts = {t.Ts:g} s")})["f"]
        say_written(plot, write_atomic(plot, svg, option="--plot", inputs=inputs))
    if as_json:
        data = filter_to_json(result)
        if views is not None:
            data["response"] = _response_dict(views.table)
            data["naive"] = {
                "accelerometer_only": [{"scenario": a.title, "max_abs_error": a.max_abs,
                                        "rms_error": a.rms} for a in views.accel_only],
                "gyro_only": {"bias": views.gyro_only.bias, "noise_sigma": views.gyro_only.sigma,
                              "times": list(views.gyro_only.times),
                              "bias_error": [float(views.gyro_only.bias_error(t))
                                             for t in views.gyro_only.times],
                              "noise_std": [float(views.gyro_only.noise_std(t))
                                            for t in views.gyro_only.times]}}
            data["tradeoff"] = tradeoff_to_dict(views.tradeoff)
        typer.echo(dump_json(data), nl=False)
        return
    typer.echo(render_filter(result.tilt, result.velocity))
    if views is not None:
        typer.echo("\n".join([
            heading("Frequency response of the discrete pair (z = exp(j 2 pi f Ts))"),
            render_filter_table(views.table), "",
            heading("Naive estimators (handout)"), render_naive(views.accel_only,
                                                                  views.gyro_only), "",
            heading("Crossover trade-off: sensor noise against gyro bias"),
            render_tradeoff(views.tradeoff)]))


def _response_dict(fr) -> dict:
    import numpy as np

    return {"f": [float(f) for f in fr.f],
            "H_abs": [float(v) for v in np.abs(fr.H)],
            "H_phase_deg": [float(v) for v in np.degrees(np.angle(fr.H))],
            "one_minus_H_abs": [float(v) for v in np.abs(fr.HP)],
            "one_minus_H_phase_deg": [float(v) for v in np.degrees(np.angle(fr.HP))]}
