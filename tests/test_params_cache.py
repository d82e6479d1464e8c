"""The CLI's cache of validated parameter files: the same robot as a fresh parse, always."""

from __future__ import annotations

import pickle
import warnings
from pathlib import Path

import pytest

from balbot_cli.cli.common import load_params_arg
from balbot_cli.robot.params import (
    cache_key,
    params_from_cache,
    parse_params,
    read_params,
    robot_to_cache,
)
from balbot_cli.robot.tolerance import Spread
from balbot_cli.warnings import BalbotWarning

ROOT = Path(__file__).resolve().parents[1]
FILES = [None, ROOT / "params" / "lab_robot.toml", ROOT / "params" / "balboa_32u4.toml"]


def _parse(path):
    data, source = read_params(path)
    return parse_params(data, source=source)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.delenv("BALBOT_NO_CACHE", raising=False)
    monkeypatch.setenv("BALBOT_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.mark.parametrize("path", FILES, ids=["embedded", "lab", "balboa"])
def test_a_cached_robot_is_the_fresh_one(cache, path):
    fresh = _parse(path)
    first = load_params_arg(path)           # miss: parses, writes the entry
    assert len(list(cache.glob("params-*.pickle"))) == 1
    second = load_params_arg(path)          # hit
    for got in (first, second):
        assert got.robot == fresh.robot
        assert (got.source, got.sha256, got.text) == (fresh.source, fresh.sha256, fresh.text)
        assert got.robot.model_dump() == fresh.robot.model_dump()


def test_a_hit_warns_like_a_parse(cache, tmp_path):
    p = tmp_path / "heavy.toml"
    p.write_text((ROOT / "params" / "lab_robot.toml").read_text().replace(
        'mass = "456 g"', 'mass = "456 kg"'))
    for _ in range(2):  # miss, then hit
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", BalbotWarning)
            load_params_arg(p)
        assert any("robot mass" in str(w.message) for w in caught)


@pytest.mark.parametrize("blob", [
    b"not a pickle",
    pickle.dumps({"name": "not a robot"}),
    # a pickle that would run a command: the unpickler loads no global but balbot's models
    b"cos\nsystem\n(S'touch /tmp/balbot-pwned'\ntR.",
    pickle.dumps(Spread(dist="uniform", relative=False)),  # a balbot model, not a robot
], ids=["garbage", "dict", "global", "other-model"])
def test_a_corrupt_or_foreign_entry_is_ignored(cache, blob):
    p = ROOT / "params" / "lab_robot.toml"
    data, _ = read_params(p)
    cache.mkdir(parents=True)
    entry = cache / f"params-{cache_key(data)}.pickle"
    entry.write_bytes(blob)
    assert params_from_cache(blob, data, source="x") is None
    assert load_params_arg(p).robot == _parse(p).robot
    assert entry.read_bytes() != blob  # replaced by the valid entry


def test_an_entry_others_can_write_is_not_read(cache):
    p = ROOT / "params" / "lab_robot.toml"
    data, _ = read_params(p)
    load_params_arg(p)  # writes the entry
    entry = cache / f"params-{cache_key(data)}.pickle"
    planted = _parse(ROOT / "params" / "balboa_32u4.toml").robot
    entry.write_bytes(robot_to_cache(planted))
    entry.chmod(0o666)
    assert load_params_arg(p).robot == _parse(p).robot  # not the planted robot
    entry.write_bytes(robot_to_cache(planted))  # (the miss above rewrote the entry)
    entry.chmod(0o600)
    assert load_params_arg(p).robot == planted  # the check above was the permission


def test_an_edited_file_has_another_key(tmp_path):
    data, _ = read_params(None)
    assert cache_key(data) != cache_key(data + b"\n# edited\n")


def test_no_cache_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("BALBOT_NO_CACHE", "1")
    monkeypatch.setenv("BALBOT_CACHE_DIR", str(tmp_path / "cache"))
    load_params_arg(None)
    assert not (tmp_path / "cache").exists()


def test_an_unwritable_cache_is_not_an_error(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.delenv("BALBOT_NO_CACHE", raising=False)
    monkeypatch.setenv("BALBOT_CACHE_DIR", str(blocker / "sub"))  # a file in the way
    assert load_params_arg(None).robot.name == "lab-robot"
