"""A saved design names its parameter file (issue 30): commands given `--design` alone read
that file, `compare` takes PARAMS first like every other command, `export-gains` defaults to
the C header.

Oracles: the same command with PARAMS given explicitly (its output byte for byte), the
design file's recorded path against `os.path.relpath`, and exit code 2 with one line for
every refusal.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from balbot_cli.cli.app import main

ROOT = Path(__file__).resolve().parents[1]
BALBOA = ROOT / "params" / "balboa_32u4.toml"


def run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """The Balboa robot (not the default lab robot, so that falling back to the embedded
    file would show) in robots/, its design saved in designs/ (another folder)."""
    base = tmp_path_factory.mktemp("saved")
    (base / "robots").mkdir()
    (base / "designs").mkdir()
    robot = base / "robots" / "balboa.toml"
    shutil.copy(BALBOA, robot)
    design = base / "designs" / "d.json"
    assert main(["design", str(robot), "--r", "20", "-o", str(design)]) == 0
    return base, robot, design


def test_the_design_records_its_parameter_file_relative_to_itself(saved):
    base, robot, design = saved
    data = json.loads(design.read_text())
    assert data["params_file"] == os.path.relpath(robot, design.parent).replace(os.sep, "/")
    assert data["params_file"] == "../robots/balboa.toml"
    assert len(data["params_digest"]) == 64


def test_the_embedded_robot_is_recorded_as_such(tmp_path, capsys):
    design = tmp_path / "lab.json"
    code, _, _ = run(capsys, "design", "--r", "20", "-o", str(design))
    assert code == 0
    assert json.loads(design.read_text())["params_file"] == "<embedded>"
    # --design alone: the lab robot, exactly as with no PARAMS at all
    code, alone, _ = run(capsys, "export-gains", "--design", str(design), "--force")
    assert code == 0
    code, explicit, _ = run(capsys, "export-gains", str(ROOT / "params" / "lab_robot.toml"),
                            "--design", str(design), "--force")
    assert code == 0
    assert "BALBOT_K" in alone and alone == explicit


@pytest.mark.parametrize("command", [["export-gains", "--format", "json"],
                                     ["export-gains"]])
def test_design_alone_reads_the_named_file(saved, capsys, command):
    _, robot, design = saved
    code, alone, err = run(capsys, *command, "--design", str(design), "--force")
    assert code == 0, err
    code, explicit, err = run(capsys, *command, str(robot), "--design", str(design),
                              "--force")
    assert code == 0, err
    assert alone == explicit  # the Balboa's file, not the lab robot's
    assert "balboa" in alone.lower()


def test_the_design_and_its_robot_move_together(saved, tmp_path, capsys):
    base, _, _ = saved
    moved = tmp_path / "moved"
    shutil.copytree(base, moved)
    code, out, err = run(capsys, "export-gains", "--format", "json", "--design",
                         str(moved / "designs" / "d.json"), "--force")
    assert code == 0, err
    assert "balboa" in json.loads(out)["robot"]


def test_a_missing_named_file_is_one_line_naming_it(saved, tmp_path, capsys):
    _, _, design = saved
    lone = tmp_path / "lone.json"
    shutil.copy(design, lone)
    code, out, err = run(capsys, "export-gains", "--design", str(lone), "--force")
    assert code == 2 and out == ""
    assert err.count("\n") == 1
    assert err.startswith("balbot: error: --design: ")
    assert "../robots/balboa.toml" in err and "give the parameter file as PARAMS" in err


def test_a_design_without_a_recorded_file_asks_for_params(saved, tmp_path, capsys):
    _, _, design = saved
    data = json.loads(design.read_text())
    del data["params_file"]
    old = tmp_path / "old.json"
    old.write_text(json.dumps(data))
    code, _, err = run(capsys, "export-gains", "--design", str(old), "--force")
    assert code == 2 and err.count("\n") == 1 and "names no parameter file" in err


def test_a_comment_added_to_the_robot_keeps_the_design(saved, tmp_path, capsys):
    base, robot, design = saved
    copy = tmp_path / "c"
    shutil.copytree(base, copy)
    path = copy / "robots" / "balboa.toml"
    path.write_text(path.read_text() + "\n# wheels replaced, same size\n")
    code, _, err = run(capsys, "export-gains", "--design", str(copy / "designs" / "d.json"),
                       "--force")
    assert code == 0, err


# ------------------------------------------------------------------------ compare
def test_compare_takes_params_first_like_every_command(saved, capsys):
    _, robot, design = saved
    code, positional, err = run(capsys, "compare", str(robot), str(design), "--r", "5",
                                "--json")
    assert code == 0, err
    code, flag, err = run(capsys, "compare", "--params", str(robot), str(design), "--r", "5",
                          "--json")
    assert code == 0, err
    assert positional == flag
    # no PARAMS: the file the first design names (the Balboa), not the lab robot
    code, named, err = run(capsys, "compare", str(design), "--r", "5", "--json")
    assert code == 0, err
    assert named == positional


def test_compare_refuses_params_twice_or_late(saved, capsys):
    _, robot, design = saved
    code, out, err = run(capsys, "compare", str(robot), str(design), "--r", "5", "--params",
                         str(robot))
    assert code == 2 and out == "" and err.startswith("balbot: error: PARAMS: given twice")
    code, out, err = run(capsys, "compare", str(design), str(robot), "--r", "5")
    assert code == 2 and out == "" and "is a parameter file; give it first" in err


def test_export_gains_defaults_to_the_c_header(capsys):
    code, default, err = run(capsys, "export-gains", "--r", "20", "--force")
    assert code == 0, err
    code, c_header, err = run(capsys, "export-gains", "--r", "20", "--force", "--format", "c")
    assert code == 0, err
    assert default == c_header
    assert "static const float BALBOT_K" in default
