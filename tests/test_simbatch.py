"""The vectorized engine against the scalar reference `simulate` (the oracle), run by run."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli.robot.params import load_params
from balbot_cli.robot.tolerance import run_streams, sample, zero_tolerance
from balbot_cli.sim.batch import BatchPlant, BatchSensors, noise_array, pitch_mounting, run_batch
from balbot_cli.sim.robust import plants_from_samples, prepare
from balbot_cli.sim.simulate import SimOptions, sensor_model, simulate


@pytest.fixture(scope="module")
def nominal(lab):
    setup = prepare(lab, tolerance=zero_tolerance())
    from balbot_cli.robot.model import build_model

    return setup, build_model(lab).plant


SCENARIOS = [
    SimOptions(ideal_sensors=True, t_end=3.0),
    SimOptions(ideal_sensors=True, theta0=0.0, setpoint=0.1, t_end=3.0),
    SimOptions(ideal_sensors=True, theta0=0.0, disturbance=1.5, disturbance_at=0.5, t_end=3.0,
               delay=True),
    SimOptions(ideal_sensors=True, theta0=math.radians(-8.0), quantize_pwm=False, t_end=3.0,
               gyro_bias=0.01, gyro_drift=1e-3),
]


@pytest.mark.parametrize("opts", SCENARIOS)
def test_zero_spread_ideal_sensors_equal_simulate(lab, nominal, opts):
    """All spreads zero: every sampled robot is the nominal one, every run is `simulate`."""
    setup, plant = nominal
    smp = sample(setup.parameters, 0, range(5))
    plants = plants_from_samples(lab.robot, smp)
    sm = sensor_model(lab.robot, plant)
    sens = BatchSensors(model=sm, mounting=pitch_mounting(lab.robot.imu.mounting,
                                                          smp.column("imu_pitch")),
                        r=np.array([p.r for p in plants]), gyro_bias=smp.column("gyro_bias"))
    res = run_batch(setup.cfg, BatchPlant.from_params(plants), sens, opts,
                    v_bus=smp.column("battery"), latency=lab.robot.latency)
    ref = simulate(setup.cfg, plant, lab.robot, opts)  # with the robot's latency
    for j in range(5):
        t, x = res.run(j)
        assert x.shape == ref.x.shape
        assert_close(x, ref.x, rtol=1e-12, atol=1e-12, what=f"run {j}")
        assert_close(t, ref.t, rtol=0.0, atol=1e-15)
    assert res.summaries()[0] == ref.summary


def _scalar(setup, lab, plants, smp, j, opts, noise):
    p = plants[j]
    sm = replace(sensor_model(lab.robot, p),
                 mounting=tuple(tuple(float(v) for v in row) for row in
                                pitch_mounting(lab.robot.imu.mounting,
                                               smp.column("imu_pitch")[j:j + 1])[0]))
    o = replace(opts, gyro_bias=opts.gyro_bias + float(smp.column("gyro_bias")[j]))
    return simulate(setup.cfg, p, lab.robot, o, noise=None if noise is None else noise[:, j],
                    v_bus=float(smp.column("battery")[j]), sensors=sm)


BALBOA = Path(__file__).resolve().parents[1] / "params" / "balboa_32u4.toml"


@pytest.mark.parametrize("seed, robot", [(3, "lab"), (1234, "lab"), (8, "balboa")])
def test_vectorized_equals_scalar_run_by_run_with_noise(lab, seed, robot):
    """Perturbed robots (default spreads), noisy quantized sensors: the same noise draws
    fed to the scalar reference give the same series, run by run (the Balboa preset: a
    lumped rotor, 400 duty codes, a command limit below the bus voltage)."""
    if robot == "balboa":
        lab = load_params(BALBOA)
    setup = prepare(lab, seed=seed)
    runs = range(seed % 7, seed % 7 + 6)
    smp = sample(setup.parameters, seed, runs)
    plants = plants_from_samples(lab.robot, smp)
    opts = SimOptions(t_end=2.0, setpoint=0.05)
    n = round(2.0 / float(setup.cfg.Ts)) + 1
    noise = noise_array([run_streams(seed, i)[1] for i in runs], n)
    sens = BatchSensors(model=sensor_model(lab.robot, plants[0]),
                        mounting=pitch_mounting(lab.robot.imu.mounting, smp.column("imu_pitch")),
                        r=np.array([p.r for p in plants]), gyro_bias=smp.column("gyro_bias"))
    res = run_batch(setup.cfg, BatchPlant.from_params(plants), sens, opts,
                    v_bus=smp.column("battery"), noise=noise, latency=lab.robot.latency)
    sums = res.summaries()
    for j in range(len(runs)):
        ref = _scalar(setup, lab, plants, smp, j, opts, noise)
        _, x = res.run(j)
        assert_close(x, ref.x, rtol=1e-12, atol=1e-12, what=f"run {j}")
        assert_close(res.u_applied[:ref.t.size, j], ref.u_applied, rtol=1e-12, atol=1e-12)
        assert sums[j] == ref.summary


def test_falls_are_recorded_like_the_scalar_path(lab):
    """A battery far too low for a large tilt: the runs fall at the scalar path's sample."""
    setup = prepare(lab, tolerance=zero_tolerance())
    smp = sample(setup.parameters, 0, range(3))
    plants = plants_from_samples(lab.robot, smp)
    opts = SimOptions(theta0=math.radians(25.0), t_end=3.0)
    v_bus = np.array([1.0, 2.0, 11.1])
    noise = noise_array([np.random.Generator(np.random.PCG64(s)) for s in range(3)], 301)
    res = run_batch(setup.cfg, BatchPlant.from_params(plants),
                    BatchSensors.uniform(sensor_model(lab.robot, plants[0]), 3), opts,
                    v_bus=v_bus, noise=noise, latency=lab.robot.latency)
    sums = res.summaries()
    fell = 0
    for j in range(3):
        ref = simulate(setup.cfg, plants[j], lab.robot, opts, noise=noise[:, j],
                       v_bus=float(v_bus[j]))
        assert sums[j] == ref.summary
        assert res.samples[j] == ref.t.size
        fell += ref.summary.fell
    assert fell >= 2  # 1 V and 2 V cannot catch a 25 deg tilt: the test exercises falls


def test_pitch_mounting_reads_the_offset_at_rest():
    """A board glued delta off: upright at rest the accelerometer tilt is delta (closed form)."""
    delta = np.array([-0.05, 0.0, 0.03])
    R = pitch_mounting(((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), delta)
    f_s = R @ np.array([0.0, 0.0, 9.81])
    assert_close(np.arctan2(-f_s[:, 0], f_s[:, 2]), delta, rtol=0.0, atol=1e-15)
    for Rj in R:
        assert_close(Rj @ Rj.T, np.eye(3), rtol=0.0, atol=1e-15)
        assert_close(np.linalg.det(Rj), 1.0, rtol=0.0, atol=1e-15)


def test_batch_needs_noise_unless_ideal(lab, nominal):
    setup, plant = nominal
    with pytest.raises(ValueError, match="noise must have shape"):
        run_batch(setup.cfg, BatchPlant.from_params(plant, 2),
                  BatchSensors.uniform(sensor_model(lab.robot, plant), 2), SimOptions(t_end=0.1))


def test_chunk_size_keeps_the_memory_budget():
    from balbot_cli.sim.batch import MAX_CHUNK, MEMORY_BUDGET, chunk_runs

    assert chunk_runs(1001) == MAX_CHUNK  # 10 s at 100 Hz: 2000 runs are ~200 MB
    n = 360_001  # an hour at 100 Hz
    k = chunk_runs(n)
    assert 1 <= k < MAX_CHUNK and k * n * 97 <= MEMORY_BUDGET < (k + 1) * n * 97
    assert chunk_runs(10 ** 9) == 1


def test_simulate_runs_goes_through_the_engine_and_equals_simulate(lab, nominal):
    """`simulate --runs` (monte_carlo) with enough runs to take the vectorized path: each
    summary equals the scalar `simulate` of the same seed (noise drawn from that seed)."""
    from balbot_cli.sim.montecarlo import monte_carlo
    from balbot_cli.sim.simulate import VECTORIZE_MIN_RUNS

    setup, plant = nominal
    opts = SimOptions(t_end=1.5, setpoint=0.05)
    seeds = list(range(100, 100 + VECTORIZE_MIN_RUNS))
    mc = monte_carlo(setup.cfg, plant, lab.robot, opts, seeds)
    for j in (0, 17, len(seeds) - 1):
        ref = simulate(setup.cfg, plant, lab.robot, replace(opts, seed=seeds[j]))
        assert mc.per_run[j] == ref.summary
