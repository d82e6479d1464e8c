"""tools/fuzz.py, the time-boxed campaign of `make fuzz` (issue 31): its classifier on
synthetic results, its option enumeration against `balbot --help`, and a 2-second run."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import fuzz  # noqa: E402

TB = ('Traceback (most recent call last):\n  File "/x/balbot_cli/sim/run.py", line 3, in step\n'
      "OverflowError: math range error\n")


def R(rc: int | None, stderr: str = "", stdout: str = "", **kw: list[str]) -> fuzz.Result:
    return fuzz.Result(rc, stdout, stderr, **kw)


@pytest.mark.parametrize("res, kind", [
    (R(0, "wrote out.csv\n"), "clean"),
    (R(2, "balbot: error: --t-end: must be <= 3600 s, got inf\n"), "clean"),
    (R(2, "balbot: error: wheel.shape.radius: out of range\n"), "clean"),
    (R(130, "interrupted\n"), "clean"),
    (R(1, TB), "traceback"),
    (R(0, "", TB), "traceback"),
    (R(2, TB + "balbot: error: --r: bad\n"), "traceback"),
    (R(2, "balbot: error: --q: bad\nmore\n"), "exit 2 not one line"),
    (R(2, ""), "exit 2 not one line"),
    (R(2, "balbot: error: something went wrong\n"), "exit 2 names no option or key"),
    (R(2, "error: --q: bad\n"), "exit 2 names no option or key"),
    (R(None), "timeout"),
    (R(1, "Killed\n"), "exit status"),
    (R(-9), "exit status"),
    (R(0, "overwrote params.toml\n", changed_inputs=["params.toml"]), "input changed"),
    (R(2, "balbot: error: -o: bad\n", changed_inputs=["params.toml"]), "input changed"),
    (R(2, "balbot: error: -o: bad\n", written_on_error=["out.csv"]), "wrote on error"),
    (R(0, "", written_outside=["home/x"]), "wrote outside the case folder"),
    (R(0, "", replaced_folders=["ro"]), "folder replaced"),
])
def test_classifier(res: fuzz.Result, kind: str) -> None:
    assert fuzz.classify(res, "simulate")[0] == kind


def test_traceback_detail_names_the_exception_and_frame() -> None:
    assert fuzz.classify(R(1, TB))[1] == "OverflowError in run.py:step"


def test_init_may_overwrite_the_file_it_is_told_to() -> None:
    assert fuzz.classify(R(0, "", changed_inputs=["params.toml"]), "init")[0] == "clean"


def test_quoting_keeps_lines_printable() -> None:
    line = fuzz.command_line(["design", "--q", "a\x01b", "-o", "x" * 5000, "--fc", "5 ms"])
    assert line.isprintable() and len(line) < 200
    assert "$'a\\x01b'" in line and "'5 ms'" in line


def test_enumeration_finds_every_command_and_option() -> None:
    out = subprocess.run([*fuzz.balbot_command(), "--help"], capture_output=True, text=True,
                         check=True).stdout
    listed = set(re.findall(r"^  ([a-z][a-z-]+)  ", out.split("Commands:")[1], re.M))
    commands = fuzz.enumerate_commands()
    assert listed and set(commands) == listed
    kinds = {p.opt: p.kind for p in commands["simulate"].params}
    assert kinds["--t-end"] == "number" and kinds["--delay"] == "flag"
    assert "-o" in commands["design"].option("-o").spellings  # type: ignore[union-attr]
    assert commands["design"].option("--output").kind == "path"  # type: ignore[union-attr]
    assert commands["sweep"].option("--r").kind == "grid"  # type: ignore[union-attr]
    assert set(commands["design"].option("--method").choices) >= {"zoh", "tustin"}  # type: ignore[union-attr]


def test_case_list_is_deterministic_for_a_seed() -> None:
    commands = fuzz.enumerate_commands()
    a = [fuzz.make_case(commands, 7, i).argv for i in range(50)]
    b = [fuzz.make_case(commands, 7, i).argv for i in range(50)]
    c = [fuzz.make_case(commands, 8, i).argv for i in range(50)]
    assert a == b and a != c
    assert {x[0] for x in a} >= {"design", "simulate"}
    for argv in a:  # the slow commands keep their cheap options unless fuzzed
        if argv[0] in ("simulate", "robust", "verify"):
            assert "--t-end" in argv
        assert "simavr" not in argv


def test_a_short_campaign_prints_its_clean_fraction(tmp_path: Path) -> None:
    report = tmp_path / "fuzz.json"
    out = subprocess.run([sys.executable, str(ROOT / "tools" / "fuzz.py"), "--seconds", "2",
                          "--seed", "5", "--report", str(report), "--no-shrink"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert re.search(r"^clean: [\d,]+ / [\d,]+ = [\d.]+ %$", out.stdout, re.M), out.stdout
    data = json.loads(report.read_text())
    assert data["seed"] == 5 and data["cases"] >= 1 and 0 <= data["clean"] <= data["cases"]
