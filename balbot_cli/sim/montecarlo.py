"""Monte Carlo of the simulation: many seeds of the sensor noise on the nominal robot, run
batched (:mod:`balbot_cli.sim.batch`), summarized (what `simulate --runs N` shows)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..chunks import chunk_ranges, map_chunks
from ..errors import OptionError
from ..firmware.controller import (
    LEGACY_FIRMWARE,
    ControllerConfig,
)
from ..robot.plant import PlantParams

if TYPE_CHECKING:
    from pathlib import Path

    from ..design.stages import DesignOptions
    from ..estimate.stage import FilterOptions
    from ..robot.params import ParamsFile, Robot
from .simulate import (
    VECTORIZE_MIN_RUNS,
    SimOptions,
    SimSummary,
    _controller,
    _has_ramps,
    _n_samples,
    resolve_latency,
    sensor_model,
    simulate_batch,
)


# --------------------------------------------------------------------------- Monte Carlo
@dataclass(frozen=True)
class MonteCarloSummary:
    """Statistics of many runs of the same scenario with different noise seeds.

    ``fell``: how many runs fell; ``max_abs_theta``: the worst |theta| of any run [rad];
    ``final_position_mean``/``_std`` [m] over the runs that stayed up;
    ``peak_voltage``: the largest |u| of any run [V]; ``saturated_fraction``: mean over
    runs; ``settling_time_median``/``_max`` [s] over the runs that settled, and
    ``unsettled`` the number of runs that did not (fallen runs included); ``latency`` the
    latency the runs used [s], ``ramps`` whether the set-points were ramped.
    """

    runs: int
    seeds: tuple[int, ...]
    fell: int
    max_abs_theta: float
    final_position_mean: float | None
    final_position_std: float | None
    peak_voltage: float
    saturated_fraction: float
    settling_time_median: float | None
    settling_time_max: float | None
    unsettled: int
    per_run: tuple[SimSummary, ...]
    latency: float = 0.0
    ramps: bool = False


@dataclass(frozen=True, eq=False)
class MonteCarloSetup:
    """What every chunk of a Monte Carlo needs (picklable): the controller, the plant, the
    robot, the scenario, all the ``seeds`` and which engine runs them (``vectorized``: the
    batch engine of :mod:`balbot_cli.sim.batch`; else :func:`simulate_batch`), chosen once
    for the whole batch so that a run's engine does not depend on its chunk."""

    cfg: ControllerConfig
    plant: PlantParams
    robot: Robot
    opts: SimOptions
    seeds: tuple[int, ...]
    vectorized: bool

    @property
    def batch(self) -> int:
        """Runs per engine batch: :func:`~balbot_cli.sim.batch.chunk_runs` (vectorized),
        else :data:`VECTORIZE_MIN_RUNS` (1 below that many runs)."""
        if self.vectorized:
            from .batch import chunk_runs

            return chunk_runs(_n_samples(self.opts.t_end, float(self.cfg.Ts)))
        return VECTORIZE_MIN_RUNS if len(self.seeds) >= VECTORIZE_MIN_RUNS else 1


def plan_monte_carlo(cfg: ControllerConfig, plant: PlantParams, robot: Robot, opts: SimOptions,
                     seeds: Sequence[int]) -> MonteCarloSetup:
    """The :class:`MonteCarloSetup` of ``seeds`` (see :func:`monte_carlo` for the engine)."""
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise OptionError("--runs", "expected at least 1 run")
    vectorized = (opts.plant_model == "nonlinear" and len(seeds) >= VECTORIZE_MIN_RUNS
                  and not opts.yaw_active and cfg.firmware == LEGACY_FIRMWARE)
    return MonteCarloSetup(cfg=cfg, plant=plant, robot=robot, opts=opts, seeds=seeds,
                           vectorized=vectorized)


def monte_carlo_chunk(setup: MonteCarloSetup, start: int, stop: int) -> list[SimSummary]:
    """The summaries of runs ``start .. stop-1`` (seeds ``setup.seeds[start:stop]``), in
    engine batches of at most ``setup.batch`` runs (so a chunk's memory is bounded by
    one batch whatever its size); each run's summary depends on its seed alone."""
    cfg, plant, robot, opts = setup.cfg, setup.plant, setup.robot, setup.opts
    seeds = list(setup.seeds[int(start):int(stop)])
    size = setup.batch
    out: list[SimSummary] = []
    if setup.vectorized:  # the vectorized engine: planar, plain law
        from .batch import BatchPlant, BatchSensors, noise_array, run_batch

        n = _n_samples(opts.t_end, float(cfg.Ts))
        sm = sensor_model(robot, plant)
        for a in range(0, len(seeds), size):
            part = seeds[a:a + size]
            noise = None if opts.ideal_sensors else noise_array(
                [np.random.Generator(np.random.PCG64(s)) for s in part], n)
            res = run_batch(cfg, BatchPlant.from_params(plant, len(part)),
                            BatchSensors.uniform(sm, len(part)), opts, noise=noise,
                            latency=robot.latency)
            out += res.summaries()
        return out
    for a in range(0, len(seeds), size):
        out += simulate_batch(cfg, plant, robot, opts, seeds[a:a + size])
    return out


def summarize(setup: MonteCarloSetup, summaries: Sequence[SimSummary]) -> MonteCarloSummary:
    """The statistics of the runs' ``summaries`` (in the order of ``setup.seeds``)."""
    cfg = setup.cfg
    summaries = list(summaries)
    latency = resolve_latency(setup.opts, setup.robot.latency, float(cfg.Ts))[0]
    up = [s for s in summaries if not s.fell]
    settled = [s.settling_time for s in summaries if s.settling_time is not None]
    final = np.array([s.final_position for s in up])
    return MonteCarloSummary(
        runs=len(summaries), seeds=setup.seeds, fell=len(summaries) - len(up),
        max_abs_theta=max(s.max_abs_theta for s in summaries),
        final_position_mean=float(final.mean()) if up else None,
        final_position_std=float(final.std()) if up else None,
        peak_voltage=max(s.peak_voltage for s in summaries),
        saturated_fraction=float(np.mean([s.saturated_fraction for s in summaries])),
        settling_time_median=float(np.median(settled)) if settled else None,
        settling_time_max=max(settled) if settled else None,
        unsettled=len(summaries) - len(settled), per_run=tuple(summaries), latency=latency,
        ramps=_has_ramps(None if cfg.firmware == LEGACY_FIRMWARE else cfg.firmware))


def monte_carlo(cfg: ControllerConfig, plant: PlantParams, robot: Robot, opts: SimOptions,
                seeds: Sequence[int], *, progress=None, chunk: int | None = None,
                mapper=None) -> MonteCarloSummary:
    """Run the scenario once per seed and aggregate the summaries.

    The nonlinear plant runs in the vectorized engine (:func:`balbot_cli.sim.batch.run_batch`,
    chunks of :func:`~balbot_cli.sim.batch.chunk_runs` runs, each run's noise drawn from
    its own seed exactly as :func:`simulate` draws it, so every summary equals that of
    ``simulate`` with the same seed) when there are at least :data:`VECTORIZE_MIN_RUNS`
    runs (below that one numpy batch costs more than the scalar runs); fewer runs, the
    linear plant model, a run that turns (the vectorized engine is planar) or a controller
    with the exported firmware's configuration (the vectorized engine runs the plain law)
    run through :func:`simulate_batch`.  ``progress``,
    if given, is called with the number of runs finished after each chunk, so the caller can
    show a progress bar.

    ``chunk``: runs per chunk (:func:`monte_carlo_chunk`; default one engine batch, or with
    a ``mapper`` its ``chunk_size(runs, batch)``); ``mapper(fn, shared, ranges, done)`` runs
    the chunks elsewhere (:func:`balbot_cli.analysis.distributed.dask_mapper`), as
    :func:`balbot_cli.design.sweep.run_sweep` describes.  The summary is the same bit for bit
    whatever ``chunk`` and ``mapper``.
    """
    from ..design.sweep import check_chunk

    setup = plan_monte_carlo(cfg, plant, robot, opts, seeds)
    total = len(setup.seeds)
    if chunk is not None:
        check_chunk(chunk)
    size = chunk if chunk is not None else (
        setup.batch if mapper is None else mapper.chunk_size(total, setup.batch))
    parts = map_chunks(monte_carlo_chunk, setup, chunk_ranges(0, total, size), mapper,
                       progress)
    return summarize(setup, [s for part in parts for s in part])


def run_monte_carlo(params: ParamsFile, design_opts: DesignOptions | None, sim_opts: SimOptions,
                    runs: int, *, progress=None, design_file: Path | None = None,
                    filter_opts: FilterOptions | None = None,
                    firmware: bool = False, chunk: int | None = None,
                    mapper=None) -> MonteCarloSummary:
    """Parameter file -> controller -> :func:`monte_carlo` over seeds ``seed .. seed+runs-1``
    (``firmware`` as in :func:`run_simulation`; ``chunk``, ``mapper`` as there)."""
    if isinstance(runs, bool) or not isinstance(runs, int) or not 1 <= runs <= 100_000:
        raise OptionError("--runs", f"expected a whole number of runs from 1 to 100000, got"
                          f" {runs!r}")
    cfg, plant = _controller(params, design_opts, design_file, filter_opts, firmware=firmware)
    seeds = range(sim_opts.seed, sim_opts.seed + runs)
    return monte_carlo(cfg, plant, params.robot, sim_opts, seeds, progress=progress,
                       chunk=chunk, mapper=mapper)
