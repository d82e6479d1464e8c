"""The estimator stage: the tilt filter options (order, crossover, discretization) in, the
complementary tilt filter and the velocity filter at the design's sample time out
(:class:`FilterResult`), with the properties a discretization loses issued as warnings.

The filter fuses the sensors ``[imu]`` has (:attr:`balbot_cli.robot.params.Imu.sensors`):
a gyro-only or accelerometer-only robot gets the complementary filter with the missing
sensor's input set to zero (``tilt.sensors``; :mod:`balbot_cli.estimate.filters`, "One
sensor missing"), which every user of the filter (the loop as implemented, the controller,
the simulator, the C export) then runs.  Without ``[imu]`` the filter is the pair of both
(a command that runs it names the missing table).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..errors import OptionError, ParameterError
from ..robot.params import ParamsFile
from ..warnings import BalbotWarning

if TYPE_CHECKING:  # heavy or unneeded at import time
    from .filters import ComplementaryFilter, VelocityFilter


# --------------------------------------------------------------------------- estimator
@dataclass(frozen=True)
class FilterOptions:
    """Options of `balbot filter`; ``None`` takes the ``[estimator]`` default."""

    order: int | None = None
    fc: float | None = None
    tc: float | None = None
    method: str | None = None


@dataclass(frozen=True, eq=False)
class FilterResult:
    tilt: ComplementaryFilter
    velocity: VelocityFilter


def build_filter(params: ParamsFile, opts: FilterOptions = FilterOptions(), *,
                 ts: float | None = None, for_controller: bool = True) -> FilterResult:
    """Complementary tilt filter and velocity filter at ``ts`` (default ``[design] ts``).

    Properties the chosen method loses (see
    :func:`~balbot_cli.estimate.filters.design_complementary`) are issued as
    :class:`~balbot_cli.warnings.BalbotWarning`.  With ``for_controller`` (every use
    except the analysis of `balbot filter`) an unstable filter is refused.
    """
    from .filters import (
        design_complementary,
        unstable_filter_message,
        velocity_filter,
        with_sensors,
    )

    e = params.robot.estimator
    ts_from_option = ts is not None and ts != params.robot.design.ts
    ts = params.robot.design.ts if ts is None else ts
    if opts.fc is not None and opts.tc is not None:
        raise OptionError("--fc", "give either --fc or --tc, not both")
    fc_from_file = opts.fc is None and opts.tc is None
    fc = e.crossover if fc_from_file else opts.fc
    try:
        tilt = design_complementary(order=e.order if opts.order is None else opts.order, Ts=ts,
                                    fc=fc, Tc=opts.tc,
                                    method=e.method if opts.method is None else opts.method)
    except OptionError as exc:
        if not (fc_from_file and exc.option == "--fc"):
            raise
        why = f" at --ts {ts:g} s" if ts_from_option else ""
        raise ParameterError(f"{params.source}: estimator.crossover{why}:"
                             f" {str(exc).removeprefix('--fc: ')}",
                             key="estimator.crossover", source=params.source) from None
    if for_controller and not tilt.stable:
        where = "--method" if opts.method else f"{params.source}: estimator.method"
        msg = unstable_filter_message(tilt, ts)
        if opts.method:
            raise OptionError("--method", msg)
        raise ParameterError(f"{where}: {msg}", key="estimator.method", source=params.source)
    for message in tilt.warnings:
        warnings.warn(message, BalbotWarning, stacklevel=2)
    imu = params.robot.imu_
    if imu is not None:
        tilt = with_sensors(tilt, imu.sensors)
    return FilterResult(tilt=tilt, velocity=velocity_filter(e.window_samples(ts), ts))
