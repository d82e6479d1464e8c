"""The command line: exit codes, one-line errors, JSON keys, lazy imports, no partial files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_close

from balbot_cli import __version__
from balbot_cli.cli import main

ROOT = Path(__file__).resolve().parents[1]


def run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_version(capsys):
    assert run(capsys, "--version") == (0, f"balbot {__version__}\n", "")


def test_help_lists_the_commands(capsys):
    code, out, _ = run(capsys, "--help")
    assert code == 0
    for command in ("model", "init", "schema"):
        assert f"  {command}" in out


def test_model_text_has_the_tables(capsys):
    code, out, err = run(capsys, "model")
    assert (code, err) == (0, "")
    for needle in ("Composite body", "mass           1.0555 kg", "Open-loop poles", "unstable",
                   "A =", "B =", "controllable"):
        assert needle in out


def test_model_json_keys_and_values(capsys, lab_model):
    code, out, _ = run(capsys, "model", "--json")
    assert code == 0
    data = json.loads(out)
    for key in ("mass", "com", "inertia"):
        assert key in data["body"]
    for key in ("states", "input", "M", "Fv", "G", "A", "B", "poles"):
        assert key in data["model"]
    assert data["model"]["states"] == ["gamma", "theta", "gamma_dot", "theta_dot"]
    assert data["model"]["input"] == "u_a"
    assert_close(data["model"]["A"], lab_model.linear.A, rtol=1e-15)
    assert np.shape(data["model"]["B"]) == (4, 1)
    assert np.shape(data["body"]["inertia"]) == (3, 3)
    poles = sorted(complex(re, im).real for re, im in data["model"]["poles"])
    assert_close(poles, sorted(lab_model.linear.poles.real), rtol=1e-15)
    assert data["params_sha256"] == lab_model.params.sha256


def test_model_json_is_byte_identical_on_rerun(capsys):
    assert run(capsys, "model", "--json") == run(capsys, "model", "--json")


BROKEN = {
    "syntax.toml": (b'name = "x"\nbody = = 1\n', "TOML syntax error"),
    "empty.toml": (b"", "file is empty"),
    "unknown.toml": (None, "colour: unknown key"),
}


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (b'name = "x"\nbody = = 1\n', "TOML syntax error: Invalid value (at line 2, column 8)"),
        (b"", "file is empty"),
        ("colour = 'red'\n", "colour: unknown key"),
        ("<-mass", "body[0].mass: missing (required key)"),
        ('<mass = "456 g"|mass = "456 mm"', "body[0].mass: '456 mm' has units of mm"),
        ('<mass = "456 g"|mass = -1', "body[0].mass: must be greater than 0 (got -1)"),
        ('<mass = "456 g"|mass = nan', "body[0].mass: must be a finite number (got nan)"),
        ('<mass = "456 g"|mass = inf', "body[0].mass: must be a finite number (got inf)"),
        ('<mass = "456 g"|mass = [1]', "body[0].mass: must be a number or a string with a unit"),
    ],
)
def test_broken_files_get_one_line_and_exit_2(capsys, tmp_path, lab, content, expected):
    if isinstance(content, str) and content.startswith("<-"):
        text = lab.text.replace('mass = "456 g"\n', "", 1)
    elif isinstance(content, str) and content.startswith("<"):
        old, new = content[1:].split("|")
        text = lab.text.replace(old, new, 1)
    elif isinstance(content, str):
        text = content + lab.text
    else:
        text = None
    path = tmp_path / "robot.toml"
    path.write_bytes(content if text is None else text.encode())
    code, out, err = run(capsys, "model", str(path))
    assert code == 2
    assert out == ""
    assert err.count("\n") == 1 and err.startswith(f"balbot: error: {path}: ")
    assert expected in err, err
    assert "Traceback" not in err


def test_missing_file_and_directory(capsys, tmp_path):
    assert run(capsys, "model", str(tmp_path / "no.toml")) == (
        2, "", f"balbot: error: {tmp_path / 'no.toml'}: no such file\n")
    code, _, err = run(capsys, "model", str(tmp_path))
    assert code == 2 and "is a directory" in err


def test_debug_shows_the_traceback(tmp_path):
    from balbot_cli.errors import ParameterError

    with pytest.raises(ParameterError):
        main(["--debug", "model", str(tmp_path / "no.toml")])


def test_unknown_option_is_a_usage_error(capsys):
    code, out, err = run(capsys, "model", "--bogus")
    assert code == 2 and out == ""
    assert err == "balbot: error: No such option: --bogus\n"


def test_init_writes_a_copy_and_refuses_to_overwrite(capsys, tmp_path, lab):
    target = tmp_path / "robot.toml"
    code, _, err = run(capsys, "init", str(target))
    assert code == 0 and target.read_text() == lab.text
    target.write_text("# mine\n")
    code, _, err = run(capsys, "init", str(target))
    assert code == 2 and "exists; use --force" in err
    assert target.read_text() == "# mine\n"
    assert run(capsys, "init", str(target), "--force")[0] == 0
    assert target.read_text() == lab.text
    assert run(capsys, "init", str(tmp_path / "missing" / "r.toml"))[0] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["robot.toml"]  # no temp files left


def test_schema_is_json_schema_of_the_file(capsys, lab):
    code, out, _ = run(capsys, "schema")
    assert code == 0
    schema = json.loads(out)
    assert schema["additionalProperties"] is False
    assert {"name", "body", "wheel", "rotor", "motor"} <= set(schema["required"])


# pint imports the bare `scipy` package (~10 ms) for its compat layer when it exists; the
# costly parts are scipy's submodules, matplotlib and python-control.
HEAVY = ("scipy.linalg", "scipy.signal", "scipy.integrate", "matplotlib", "control")


@pytest.mark.parametrize(("argv", "heavy"), [(["--help"], ("scipy", *HEAVY)),
                                             (["--version"], ("scipy", *HEAVY)),
                                             (["model", "--json"], HEAVY)])
def test_fast_commands_do_not_import_heavy_libraries(argv, heavy):
    code = (
        "import sys; from balbot_cli.cli import main; import io, contextlib\n"
        f"with contextlib.redirect_stdout(io.StringIO()): rc = main({argv!r})\n"
        f"heavy = [m for m in {heavy!r} if m in sys.modules]\n"
        "print(rc, heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout
    assert out.strip() == "0 []"


def test_console_script_end_to_end(tmp_path):
    exe = Path(sys.executable).with_name("balbot")
    if not exe.exists():
        pytest.skip("console script not installed (run through `make test`)")
    done = subprocess.run([exe, "model", str(tmp_path / "x.toml")], capture_output=True,
                          text=True)
    assert done.returncode == 2
    assert done.stderr == f"balbot: error: {tmp_path / 'x.toml'}: no such file\n"
