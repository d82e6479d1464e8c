"""Several designs side by side: gains, poles, margins, verdicts, sensitivity peaks, steps.

:func:`build_comparison` takes saved designs (``balbot design -o``) and/or input weights R
to design on the fly, all for one parameter file and one tilt filter; every entry is
judged by the one verdict (:func:`balbot_cli.design.stages.build_verdict`: ready, fragile or
unstable as implemented, with the failed floors) with the robot's latency (``[timing]``, or
``latency``) and simulated in the catalogue's position-step scenario
(:mod:`balbot_cli.design.scenarios`: 0.1 m from upright, the set-point ramped at ``[setpoints]
speed``) on the nonlinear robot with the exported firmware's controller, as ``balbot
simulate --setpoint 0.1 --theta0 0`` runs it, with the same latency.  Nothing here prints or writes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ..design.scenarios import STEP, T_END
from ..robot.params import ParamsFile

__all__ = ["CompareEntry", "Comparison", "build_comparison", "parse_r_list", "STEP"]

# The compared scenario: the catalogue's position step STEP [m] (balbot_cli.design.scenarios; the
# name stays importable from here), ramped at [setpoints] speed, T_END [s].


@dataclass(frozen=True, eq=False)
class CompareEntry:
    label: str
    source: str
    design_result: object
    verdict: object
    loops: tuple  # (ideal, implemented or None) LoopResponse
    step: object  # SimResult of the position step
    latency: float = 0.0  # [s] of the verdict and the step


@dataclass(frozen=True, eq=False)
class Comparison:
    entries: tuple[CompareEntry, ...]
    t_end: float
    ramp_speed: float = float("inf")  # the step's set-point ramp [m/s]


def parse_r_list(text: str) -> list[float]:
    """``"100,500,5000"`` -> floats > 0 (OptionError naming ``--r`` otherwise)."""
    from ..errors import OptionError

    out = []
    for part in text.split(","):
        try:
            r = float(part)
        except ValueError:
            raise OptionError("--r", f"expected input weights R > 0 separated by commas, got"
                              f" {part.strip()!r}") from None
        if not (math.isfinite(r) and r > 0):
            raise OptionError("--r", f"expected input weights R > 0, got {r:g}")
        out.append(r)
    return out


def build_comparison(params: ParamsFile, *, design_files: Sequence[Path] = (),
                     r_values: Sequence[float] = (), filter_opts=None,
                     t_end: float = T_END, latency: float | None = None) -> Comparison:
    """Entries for each saved design, then one per R (the file's other design defaults).

    ``latency`` [s] (``--latency``; ``None``: the robot's ``[timing]``) is in each entry's
    verdict, its loop as implemented and its simulated step.
    """
    from ..design.designfile import load_design_file
    from ..design.stages import (
        DesignOptions,
        build_design,
        build_loop,
        build_verdict,
        loop_latency,
    )
    from ..estimate.stage import FilterOptions, build_filter
    from ..firmware.config import controller_config
    from ..sim.simulate import SimOptions, simulate
    from ..sim.verify import as_exported
    from .views import design_loop, loop_response

    items = [(Path(f).name, f"design file {Path(f).name}", load_design_file(Path(f), params))
             for f in design_files]
    items += [(f"R = {r:g}", "designed with --r", build_design(params, DesignOptions(r=r)))
              for r in r_values]
    entries = []
    for label, source, dr in items:
        d = dr.design
        filt = build_filter(params, filter_opts or FilterOptions(), ts=d.Ts)
        lat = loop_latency(dr, latency)
        verdict = build_verdict(dr, filt, latency=lat)
        ideal = loop_response(*design_loop(d), d.Ts, margins=d.margins, label=label)
        impl = None
        if verdict.stable:
            lp = build_loop(dr, filt, latency=lat)
            impl = loop_response(lp.Phi, lp.Gamma, lp.K, lp.Ts, margins=verdict.margins,
                                 label=f"{label}, as implemented")
        step = simulate(as_exported(dr, controller_config(dr, filt)), dr.model.plant,
                        params.robot, SimOptions(theta0=0.0, setpoint=STEP, t_end=t_end,
                                                 latency=lat))
        entries.append(CompareEntry(label=label, source=source, design_result=dr,
                                    verdict=verdict, loops=(ideal, impl), step=step,
                                    latency=lat))
    return Comparison(entries=tuple(entries), t_end=t_end,
                      ramp_speed=float(params.robot.setpoints.speed))


