"""The sweep's cached base (plain data, no pydantic): the same sweep as from the validated
file, byte for byte, and a cache hit that imports no schema."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from balbot_cli.cli.common import load_sweep_base_arg
from balbot_cli.design.sweep import Sweep, SweepBase, parse_grid, run_sweep, sweep_base
from balbot_cli.errors import ParameterError
from balbot_cli.estimate.stage import FilterOptions, build_filter
from balbot_cli.render.sweep import sweep_to_csv
from balbot_cli.robot.model import build_model
from balbot_cli.robot.params import load_params, parse_params
from balbot_cli.warnings import BalbotWarning

ROOT = Path(__file__).resolve().parents[1]
FILES = [None, ROOT / "params" / "balboa_32u4.toml"]
GRID = {"r": parse_grid("--r", "100:3000:4:log"), "fc": parse_grid("--fc", "0.15,0.6"),
        "order": (1, 2)}


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.delenv("BALBOT_NO_CACHE", raising=False)
    monkeypatch.setenv("BALBOT_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.mark.parametrize("path", FILES, ids=["lab", "balboa"])
def test_the_base_is_the_files_model_and_settings(path):
    """Oracle: the model and the estimator as the rest of balbot builds them."""
    params = load_params(path)
    base = sweep_base(params)
    model = build_model(params)
    assert np.array_equal(base.A, model.linear.A) and np.array_equal(base.B, model.linear.B)
    assert (base.gravity, base.wheel_radius) == (model.plant.g, model.plant.r)
    assert base.imu_height == params.robot.imu.position[2]
    for ts in (0.001, 0.004, 0.01, 0.0123, 0.05, 1.0):
        assert base.window_samples(ts) == params.robot.estimator.window_samples(ts), ts
    for order in (1, 2, 3):
        for fc in (0.1, 0.35, 2.0):
            ref = build_filter(params, FilterOptions(order=order, fc=fc), ts=0.01).tilt
            got = base.tilt_filter(order, fc, 0.01)
            assert got == ref, (order, fc)


@pytest.mark.parametrize("path", FILES, ids=["lab", "balboa"])
def test_the_base_holds_what_the_verdict_reads(path):
    """Oracle: the robot as readiness.readiness reads it (the latency of [timing], the
    [requirements] floors, the set-point speed, the lowest battery voltage and the masses
    of the ground force), in SI; and it survives the JSON round trip exactly."""
    from balbot_cli.design.readiness import lowest_battery

    params = load_params(path)
    robot, plant = params.robot, build_model(params).plant
    base = sweep_base(params)
    assert base.latency == robot.latency
    assert base.requirements == {k: getattr(robot.requirements, k) for k in (
        "gain_margin_down", "gain_margin_up", "phase_margin", "disk_margin",
        "peak_sensitivity", "voltage_headroom", "friction", "settling_time")}
    assert base.setpoint_speed == robot.setpoints.speed
    assert base.battery_low == lowest_battery(robot)
    assert base.total_mass == plant.m_b + 2 * plant.m_w + 2 * plant.m_rot
    assert base.lever == plant.m_b * plant.l + 2 * plant.m_rot * plant.z_rot
    again = SweepBase.from_json(base.to_json())
    for k, v in vars(base).items():
        w = getattr(again, k)
        assert (np.array_equal(v, w) if isinstance(v, np.ndarray) else v == w), k


def test_an_unstable_filter_is_refused_as_build_filter_refuses_it():
    text = (ROOT / "params" / "lab_robot.toml").read_text()
    assert 'method = "backward-euler"' in text
    params = parse_params(text.replace('method = "backward-euler"', 'method = "forward-euler"')
                          .encode(), source="fe.toml")
    with pytest.raises(ParameterError) as ref:
        build_filter(params, FilterOptions(order=1, fc=40.0), ts=0.01)
    with pytest.raises(ParameterError) as got:
        sweep_base(params).tilt_filter(1, 40.0, 0.01)
    assert str(got.value) == str(ref.value)


@pytest.mark.parametrize("path", FILES, ids=["lab", "balboa"])
def test_a_cached_base_sweeps_byte_identically(cache, path):
    params = load_params(path)
    fresh = sweep_to_csv(run_sweep(params, Sweep(GRID)))
    first = load_sweep_base_arg(path)   # miss: validates, writes the entry
    assert len(list(cache.glob("sweep-*.json"))) == 1
    second = load_sweep_base_arg(path)  # hit
    for base in (first, second):
        assert sweep_to_csv(run_sweep(base, Sweep(GRID))) == fresh
    assert json.loads(first.to_json()) == json.loads(second.to_json())


def test_a_hit_warns_like_a_parse(cache, tmp_path):
    p = tmp_path / "heavy.toml"
    p.write_text((ROOT / "params" / "lab_robot.toml").read_text().replace(
        'mass = "456 g"', 'mass = "456 kg"'))
    for _ in range(2):  # miss, then hit
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", BalbotWarning)
            base = load_sweep_base_arg(p)
        assert any(str(p) in str(w.message) and "robot mass" in str(w.message)
                   for w in caught)
        assert base.source == str(p)


def _without_requirements() -> str:
    d = json.loads(sweep_base(load_params()).to_json())
    del d["requirements"]["friction"]
    return json.dumps(d)


@pytest.mark.parametrize("text", ["not json", '{"kind": "balbot-sweep-base"}', "[1, 2]",
                                  '{"kind": "other"}', _without_requirements()])
def test_a_corrupt_entry_is_a_miss(cache, text):
    load_sweep_base_arg(None)
    (entry,) = cache.glob("sweep-*.json")
    entry.write_text(text)
    base = load_sweep_base_arg(None)
    assert isinstance(base, SweepBase) and base.robot == "lab-robot"
    assert entry.read_text() != text  # rewritten


def test_an_edited_source_is_another_key(cache, tmp_path):
    p = tmp_path / "r.toml"
    p.write_text((ROOT / "params" / "lab_robot.toml").read_text())
    load_sweep_base_arg(p)
    p.write_text(p.read_text() + "\n# edited\n")
    load_sweep_base_arg(p)
    assert len(list(cache.glob("sweep-*.json"))) == 2


def test_a_cached_sweep_imports_no_schema(tmp_path):
    """A second `balbot sweep` on the same file reads the base from the cache: neither
    pydantic nor balbot's schema module is imported (the point of the cache)."""
    env = {"BALBOT_CACHE_DIR": str(tmp_path / "cache"), "PATH": "/usr/bin:/bin"}
    probe = ("import sys\nfrom balbot_cli.cli.app import main\n"
             "code = main(['sweep', '--r', '100,1000', '-o', sys.argv[1]])\n"
             "print(sorted(m for m in sys.modules if m.split('.')[0] == 'pydantic'"
             " or m in ('balbot_cli.robot.params', 'balbot_cli.robot.tolerance',"
             " 'balbot_cli.analysis.pipeline')))\n"
             "sys.exit(code)\n")
    runs = [subprocess.run([sys.executable, "-c", probe, str(tmp_path / f"s{i}.csv")],
                           capture_output=True, text=True, env=env, cwd=ROOT)
            for i in range(2)]
    assert [r.returncode for r in runs] == [0, 0], [r.stderr for r in runs]
    assert "balbot_cli.robot.params" in runs[0].stdout  # the miss validates the file
    assert runs[1].stdout.strip().splitlines()[-1] == "[]"
    assert (tmp_path / "s0.csv").read_bytes() == (tmp_path / "s1.csv").read_bytes()
